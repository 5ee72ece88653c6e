"""What the compositor passes cost: render time with the passes off (the default kernel build)
and on (the RENDER_PASSES build: pass bookkeeping, the gradient at the depth point, the
read-back of 27 floats per pixel), on the demo, through kernels (no Blender).

    .venv313/bin/python benchmarks/bench_passes.py [--count 300000] [--size 320 240] [--repeat 5]

Every render is one pass; the repeats go round-robin over the configurations (seeds
0..repeat-1); medians of wall and process CPU time. Run it on another checkout
(``--root /path/to/checkout``) to time that checkout's kernels with the passes off.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=300_000)
    ap.add_argument("--size", type=int, nargs=2, default=[320, 240])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1],
                    help="checkout whose kernels are timed (default: this one)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(args.root))
    from kernels.demo import make_demo                  # before harness, which puts this
    from kernels.renderer import Renderer               # checkout first on the path
    from kernels.scene import PRESETS, RenderSettings, make_particle_set
    try:
        from kernels.scene import preset_fields
    except ImportError:                                 # checkouts from before preset_fields
        preset_fields = lambda name: PRESETS[name]      # noqa: E731
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from harness import header, interleaved, summary
    from scenes import demo_camera, demo_materials

    has_passes = "passes" in Renderer.render.__code__.co_varnames
    data = make_demo(args.count)
    ps = make_particle_set(data.positions, data.support_radius, data.phases(), attribute=data.attributes["speed"])
    r = Renderer()
    grid = r.prepare(ps)
    w, h = args.size
    cam, mats = demo_camera(w, h), demo_materials(args.count)
    configs = [(preset, passes) for preset in PRESETS for passes in ((False, True) if has_passes else (False,))]
    names = {f"{preset} {'on' if passes else 'off'}": (preset, passes) for preset, passes in configs}

    def run(name, seed):
        preset, passes = names[name]
        st = RenderSettings(samples=1, seed=seed, **preset_fields(preset))
        r.render(grid, ps, cam, mats, st, w, h, **({"passes": True} if passes else {}))

    med = {names[k]: summary(v) for k, v in interleaved(names, args.repeat, run, warmup=True).items()}
    print(header(r.device.label))
    print(f"{ps.count:,} particles, {w}x{h}, kernels of {args.root}; medians of {args.repeat}")
    print(f"{'preset':>10} {'passes':>6} {'wall s':>7} {'cpu s':>7} {'wall vs off':>11} {'cpu vs off':>10}")
    for preset, passes in configs:
        on, off = med[(preset, passes)], med[(preset, False)]
        print(f"{preset:>10} {'on' if passes else 'off':>6} {on['wall_s']:>7.3f} {on['cpu_s']:>7.3f} "
              f"{on['wall_s'] / off['wall_s'] - 1:>+11.1%} {on['cpu_s'] / off['cpu_s'] - 1:>+10.1%}")


if __name__ == "__main__":
    main()
