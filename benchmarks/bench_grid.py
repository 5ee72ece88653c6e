"""Grid build (the renderer's only preprocessing) for the demo dataset at several sizes.

    .venv313/bin/python benchmarks/bench_grid.py [--sizes 100000 1000000 3000000] [--repeat 5]

Prints a table (median of --repeat builds after one warm-up) and writes benchmarks/out/grid.csv.
The upload of the particle arrays is timed separately from the device work (count, scan,
scatter, per-cell sort, gather, neighbourhood and interior flags); the importance grid and the
per-phase rest-density estimate, the rest of the per-frame preprocessing, are shown beside it.
"""
import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from harness import header, write_csv  # noqa: E402,I001
from kernels.demo import make_demo  # noqa: E402
from kernels.renderer import Renderer  # noqa: E402
from kernels.scene import make_particle_set  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000, 3_000_000])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    renderer = Renderer()
    rows = []
    print(header(renderer.device.label))
    print(f"{'particles':>12} {'cells':>10} {'upload ms':>10} {'grid ms':>10} {'Mparticles/s':>13} "
          f"{'importance ms':>14} {'rest density ms':>16}")
    for n in args.sizes:
        data = make_demo(n)
        ps = make_particle_set(data.positions, data.support_radius, data.phases())
        renderer.prepare(ps)                                   # warm-up: program build
        runs = [renderer.prepare(ps) for _ in range(args.repeat)]
        med = {k: statistics.median(g.timings_ms[k] for g in runs) for k in runs[0].timings_ms}
        up, grid = med["upload"], med["grid"]
        rows.append({"particles": ps.count, "cells": runs[0].n_cells, "upload_ms": up, "grid_ms": grid,
                     "importance_ms": med["importance"], "rest_density_ms": med["rest_density"]})
        print(f"{ps.count:>12,} {runs[0].n_cells:>10,} {up:>10.1f} {grid:>10.1f} {ps.count / grid / 1e3:>13.1f} "
              f"{med['importance']:>14.1f} {med['rest_density']:>16.1f}")
    write_csv("grid.csv", rows)


if __name__ == "__main__":
    main()
