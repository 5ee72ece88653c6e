"""Grid build (the renderer's only preprocessing) for the demo dataset at several sizes.

    .venv313/bin/python benchmarks/bench_grid.py [--sizes 100000 1000000 3000000] [--repeat 5]

Prints a table (median of --repeat builds after one warm-up) and writes benchmarks/out/grid.csv.
--vary-count: build k (1..repeat) drops the first k particles, so every build has a particle
count the kernels were not launched with before, as each frame of a real simulation may (a
driver that compiles per work-group size, as PoCL does, shows it here); "prepare cpu ms" is
the process CPU time of the whole Renderer.prepare.
The upload of the particle arrays is timed separately from the device work (count, scan,
scatter, per-cell sort, gather, neighbourhood and interior flags); the importance grid and the
per-phase rest-density estimate, the rest of the per-frame preprocessing, are shown beside it.
--stages: a diagnosis of where the build's time goes: every kernel launch of kernels/grid.py is
waited for and timed, and a second table gives each kernel's median ms per build (waiting
after each launch removes the overlap of host and device work, so the sum exceeds "grid ms").
"""
import argparse
import collections
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from harness import header, write_csv  # noqa: E402,I001
import kernels.grid as grid_module  # noqa: E402
from kernels.demo import make_demo  # noqa: E402
from kernels.renderer import Renderer  # noqa: E402
from kernels.scene import make_particle_set  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000, 3_000_000])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--vary-count", action="store_true", help="a new particle count for every build")
    ap.add_argument("--stages", action="store_true", help="time every grid kernel (diagnosis)")
    args = ap.parse_args()
    stage_ms = time_each_launch() if args.stages else None
    renderer = Renderer()
    rows = []
    print(header(renderer.device.label))
    print(f"{'particles':>12} {'cells':>10} {'upload ms':>10} {'grid ms':>10} {'Mparticles/s':>13} "
          f"{'importance ms':>14} {'rest density ms':>16} {'prepare cpu ms':>15}")
    for n in args.sizes:
        data = make_demo(n)
        ps = make_particle_set(data.positions, data.support_radius, data.phases())
        renderer.prepare(ps).release()                         # warm-up: program build
        runs, cpu, stages = [], [], []
        for k in range(1, args.repeat + 1):
            if stage_ms is not None:
                stage_ms.clear()
            drop = k if args.vary_count else 0
            part = make_particle_set(data.positions[drop:], data.support_radius, data.phases()[drop:]) \
                if drop else ps
            c0 = time.process_time()
            grid = renderer.prepare(part)
            cpu.append(1e3 * (time.process_time() - c0))
            runs.append(grid)
            grid.release()
            if stage_ms is not None:
                stages.append(dict(stage_ms))
        med = {k: statistics.median(g.timings_ms[k] for g in runs) for k in runs[0].timings_ms}
        up, grid = med["upload"], med["grid"]
        rows.append({"particles": ps.count, "cells": runs[0].n_cells, "upload_ms": up, "grid_ms": grid,
                     "importance_ms": med["importance"], "rest_density_ms": med["rest_density"],
                     "prepare_cpu_ms": statistics.median(cpu), "vary_count": args.vary_count})
        print(f"{ps.count:>12,} {runs[0].n_cells:>10,} {up:>10.1f} {grid:>10.1f} {ps.count / grid / 1e3:>13.1f} "
              f"{med['importance']:>14.1f} {med['rest_density']:>16.1f} {statistics.median(cpu):>15.1f}")
        if stages:
            print_stages(stages)
    write_csv("grid.csv", rows)


def time_each_launch():
    """Wraps kernels.grid._launch so that each launch is waited for; returns the dict that sums
    each kernel's ms (cleared by the caller before each build)."""
    stage_ms = collections.defaultdict(float)
    launch = grid_module._launch

    def timed(kernel, q, n, /, **values):
        t0 = time.perf_counter()
        event = launch(kernel, q, n, **values)
        q.finish()
        stage_ms[kernel.function_name] += 1e3 * (time.perf_counter() - t0)
        return event

    grid_module._launch = timed
    return stage_ms


def print_stages(stages):
    """Each kernel's median ms per build, largest first."""
    names = sorted({k for s in stages for k in s}, key=lambda k: -statistics.median(s.get(k, 0) for s in stages))
    for name in names:
        print(f"{'':>12} {name:<28} {statistics.median(s.get(name, 0.0) for s in stages):>8.1f} ms")


if __name__ == "__main__":
    main()
