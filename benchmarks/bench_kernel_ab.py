"""The Reference frame's CPU time with this checkout's kernels against another commit's, both
built and rendered in one process, interleaved (A B B A rounds), so that a change of render.cl
or common.cl is measured against its base on the same stretch of this shared machine.

    .venv313/bin/python benchmarks/bench_kernel_ab.py --base main [--rounds 12] [--scene obstacle]
        [--preset REFERENCE] [--scale 1.0]

The base's kernels/cl is taken from git (``git archive``) into a temporary folder; its render
program is built from there (a define AB_SIDE keeps the two builds apart in the program
cache), everything else (the grid build, the screen fills, the host) from this checkout; an
argument this checkout's host passes that the base's kernel does not take is left out of its
launches (kernel arguments are bound by name, kernels/bindings.py). Each round
renders one one-pass frame per side with the same seed (seeds 0, 1, ...); the images of the
two sides are compared for every seed (bit-identical, or their RMSE on the 8-bit scale,
kernels/image_error.py). Printed: the median process CPU time (PoCL's threads count) and wall
time of each side, the ratio of the medians, the paired per-round ratios with their spread,
the particle reads of each side, and the cores the machine's other processes used.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from harness import code_state, covered_rmse, load_average, measure  # noqa: E402,I001
from scenes import SCENES  # noqa: E402
from kernels import bindings, device as kernel_device  # noqa: E402
from kernels.renderer import Renderer  # noqa: E402
from kernels.scene import PRESETS, RenderSettings, preset_fields  # noqa: E402


def base_cl_dir(commit: str, into: Path) -> Path:
    """``commit``'s kernels/cl, extracted under ``into``."""
    data = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "kernels/cl"], check=True,
                          capture_output=True).stdout
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(into, filter="data")
    return into / "kernels" / "cl"


_order = bindings.order


def _order_known(kernel, names, values):
    """bindings.order without the arguments the kernel does not declare (the base's kernels
    predate an argument this checkout's host passes); a missing one is still an error."""
    return _order(kernel, names, {k: v for k, v in values.items() if k in names})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="main", help="the commit whose kernels/cl is side A")
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--scene", default="obstacle", choices=list(SCENES))
    ap.add_argument("--preset", default="REFERENCE", choices=list(PRESETS))
    ap.add_argument("--scale", type=float, default=1.0)
    args = ap.parse_args(argv)
    bindings.order = _order_known
    ps, mats, cam, size = SCENES[args.scene](args.scale)
    sides = {"base": Renderer(defines={"AB_SIDE": 0}), "new": Renderer(defines={"AB_SIDE": 1})}
    print(f"device: {sides['new'].device.label}; code {code_state()} against {args.base}; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"load before: {load_average()}")
    grid = sides["new"].prepare(ps)
    fields = preset_fields(args.preset)

    def render(name, seed, w=size[0], h=size[1]):
        st = RenderSettings(samples=1, seed=seed, transparent=True, **fields)
        return sides[name].render(grid, ps, cam, mats, st, w, h)

    with tempfile.TemporaryDirectory() as tmp:
        here = kernel_device.CL_DIR
        kernel_device.CL_DIR = base_cl_dir(args.base, Path(tmp))
        try:
            render("base", 0)                       # build and warm the base's program from its sources
        finally:
            kernel_device.CL_DIR = here
        render("new", 0)
    runs = {name: [] for name in sides}
    images = {}
    for seed in range(args.rounds):
        order = ("base", "new") if seed % 2 == 0 else ("new", "base")
        for name in order:
            run = measure(lambda: render(name, seed))
            runs[name].append(run)
            images[name] = run.value
        a, b = images["base"], images["new"]
        same = np.array_equal(a.rgba, b.rgba)
        rmse = 0.0 if same else covered_rmse(b.rgba, a.rgba)
        print(f"round {seed}: base {runs['base'][-1].cpu_s:.3f} cpu s, new {runs['new'][-1].cpu_s:.3f} "
              f"(x{runs['new'][-1].cpu_s / runs['base'][-1].cpu_s:.3f}); images "
              f"{'identical' if same else f'differ, RMSE {rmse:.4f}, max {np.abs(a.rgba - b.rgba).max():.2e}'}; "
              f"reads {a.stats['particle_accesses']:,} / {b.stats['particle_accesses']:,}; other processes "
              f"{max(runs['base'][-1].foreign_cores, runs['new'][-1].foreign_cores):.2f} cores")
    med = {name: statistics.median(r.cpu_s for r in rr) for name, rr in runs.items()}
    wall = {name: statistics.median(r.wall_s for r in rr) for name, rr in runs.items()}
    paired = sorted(n.cpu_s / b.cpu_s for n, b in zip(runs["new"], runs["base"]))
    q = len(paired) // 4
    print(f"{args.scene} {args.preset}, {args.rounds} rounds: base {med['base']:.3f} cpu s ({wall['base']:.3f} wall), "
          f"new {med['new']:.3f} cpu s ({wall['new']:.3f} wall); new / base {med['new'] / med['base']:.3f} "
          f"(paired rounds: median {statistics.median(paired):.3f}, quartiles {paired[q]:.3f}-{paired[-1 - q]:.3f}, "
          f"range {paired[0]:.3f}-{paired[-1]:.3f}); other processes median "
          f"{statistics.median(max(a.foreign_cores, b.foreign_cores) for a, b in zip(runs['base'], runs['new'])):.2f} cores")
    print(f"load after: {load_average()}")


if __name__ == "__main__":
    main()
