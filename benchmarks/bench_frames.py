"""Whole F12 frames as a user waits for them: where the time of `bpy.ops.render.render` goes.

    .venv313/bin/python benchmarks/bench_frames.py [--sizes 1000000 5000000 10000000]
        [--resolution 512 512] [--seeds 3] [--presets FAST QUALITY REFERENCE] [--look MATERIALS]
        [--file PATH [PATH ...]] [--samples N] [--motion-blur SHUTTER] [--world GREY [--world-mean]] [--scattering]

For each size: the demo (`bpy.ops.sph.add_demo_dataset`, its own camera, sun and looks), one
pass, transparent film, the add-on enabled as tests/blender/conftest.py does it. After one
warm-up frame (kernel compilation), the presets are rendered interleaved, seed after seed,
each an F12 (`bpy.ops.render.render`). --file adds a frame of your own solver output, its
files imported with every default and shown at their frame (tools/solver_frame.py: their
series, a phase per series, the solver's meshes, the importer's camera, sun and looks; --sizes
none to time only it; --file again for another). Per frame, process CPU time (time.process_time, which
counts PoCL's threads) and wall time of the whole frame and of its stages, timed by wrapping
the functions the engine calls (nothing in the add-on is changed):

    export      render_engine/scene_export.py: particles, lights, camera
    grid        kernels/grid.py build_grid (upload, cells, sort, gather, flags)
    importance  kernels/grid.py build_importance
    rest        Renderer._rest_densities (the rest density per phase)
    cache       kernels/cache.py build_interior_cache (Fast, Quality)
    passes      Renderer.render less the cache: the passes of the stochastic renderer
    write       FinalRender._write: the pixels into Blender's render result
    other       the rest of the frame (Blender's own work around the engine, settings, ...)

Every frame builds its grid (as the first F12 of a frame of data does: the engine's kept
grid, render_engine/final.py final_grids, is released before each frame); --keep-grid times
frames that reuse it instead (an edit of a material, lamp or camera between F12s).

Medians over the seeds; "outside" is the share of the frame outside the passes. RMSE (8-bit,
covered pixels, kernels/image_error.py) of Fast and Quality against the Reference of the same
seed, from the rgba the engine writes. The load average and the commit are printed beside the
table; rows are also written to benchmarks/out/frames.csv.
"""
from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import blender_session  # noqa: E402
from solver_frame import import_frame, named_frames  # noqa: E402

OUT = ROOT / "benchmarks" / "out"
STAGES = ("export", "grid", "importance", "rest", "cache", "passes", "write", "other")


def commit() -> str:
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return head + ("+dirty" if dirty else "")


class StageClock:
    """CPU and wall seconds per stage of the current frame, from wrappers around the engine's
    functions; nested stages (the cache inside Renderer.render) are taken out of the outer one."""

    def __init__(self):
        self.cpu, self.wall, self._stack = {}, {}, []

    def reset(self):
        self.cpu, self.wall = {s: 0.0 for s in STAGES}, {s: 0.0 for s in STAGES}

    def wrap(self, stage: str, fn):
        clock = self

        def timed(*args, **kwargs):
            c0, w0 = time.process_time(), time.perf_counter()
            clock._stack.append([0.0, 0.0])            # time of nested stages
            try:
                return fn(*args, **kwargs)
            finally:
                inner_c, inner_w = clock._stack.pop()
                dc, dw = time.process_time() - c0, time.perf_counter() - w0
                clock.cpu[stage] += dc - inner_c
                clock.wall[stage] += dw - inner_w
                if clock._stack:
                    clock._stack[-1][0] += dc
                    clock._stack[-1][1] += dw
        return timed


def instrument(clock: StageClock, image: dict):
    """Wrap the engine's stages in the add-on as Blender loaded it."""
    pkg = blender_session.ADDON
    final = sys.modules[f"{pkg}.render_engine.final"]
    renderer = sys.modules[f"{pkg}.kernels.renderer"]
    for name in ("export_particles", "export_lights", "export_camera"):
        setattr(final, name, clock.wrap("export", getattr(final, name)))
    renderer.build_grid = clock.wrap("grid", renderer.build_grid)
    renderer.build_importance = clock.wrap("importance", renderer.build_importance)
    renderer.build_interior_cache = clock.wrap("cache", renderer.build_interior_cache)
    R = renderer.Renderer
    R._rest_densities = clock.wrap("rest", R._rest_densities)
    R.render = clock.wrap("passes", R.render)
    write = final.FinalRender._write

    def keep(self, rgba, extra):
        image["rgba"] = np.array(rgba, np.float32, copy=True)
        return write(self, rgba, extra)
    final.FinalRender._write = clock.wrap("write", keep)


def setup_scene(bpy, source, look: str, width: int, height: int, args=None):
    """The demo of ``source`` particles (an int), or the frame of the files ``source`` (a list);
    ``args``: the run's --samples, --motion-blur, --world and --scattering."""
    bpy.ops.wm.read_homefile(use_empty=True)
    if blender_session.ADDON not in bpy.context.preferences.addons:
        blender_session.enable_extension()
    if isinstance(source, int):
        bpy.ops.sph.add_demo_dataset(count=source, look=look)
    else:
        import_frame(source)
    sc = bpy.context.scene
    sc.render.engine = "SPH_STOCHASTIC"
    sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = width, height, 100
    sc.render.film_transparent = True
    sc.sph.samples = 1
    if args is not None:
        sc.sph.samples = args.samples
        sc.render.use_motion_blur = args.motion_blur > 0          # the demo's particles carry velocity
        sc.render.motion_blur_shutter = max(args.motion_blur, 0.01)
        sc.sph.use_single_scattering = sc.sph.use_shadows = args.scattering
        if args.scattering:                 # the looks absorb only: each phase scatters as much
            for obj in sc.objects:
                for m in (obj.sph.phases if obj.sph.is_particles else ()):
                    m.scattering = m.absorption
        if args.world is not None:
            world = sc.world or bpy.data.worlds.new("bench")
            sc.world, world.color = world, (args.world,) * 3
            bg = next((n for n in world.node_tree.nodes if n.type == "BACKGROUND"), None) \
                if world.node_tree is not None else None
            if bg is not None:
                bg.inputs["Color"].default_value = (args.world,) * 3 + (1.0,)
                bg.inputs["Strength"].default_value = 1.0
        sc.sph.use_world_sampling = not args.world_mean
    return sc, sum(len(o.data.vertices) for o in sc.objects if o.type == "MESH" and o.sph.is_particles)


def frame(bpy, clock, image, sc, preset: str, seed: int, keep_grid: bool = False) -> dict:
    sc.sph.preset, sc.sph.seed = preset, seed
    if not keep_grid:                     # a frame of new data: nothing kept from the last one
        sys.modules[f"{blender_session.ADDON}.render_engine.final"].final_grids.release()
    clock.reset()
    image.clear()
    c0, w0 = time.process_time(), time.perf_counter()
    bpy.ops.render.render()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    if "rgba" not in image:
        raise RuntimeError(f"{preset} seed {seed}: the engine wrote no image")
    clock.cpu["other"] = cpu - sum(clock.cpu.values())
    clock.wall["other"] = wall - sum(clock.wall.values())
    return {"preset": preset, "seed": seed, "cpu": cpu, "wall": wall, "rgba": image["rgba"],
            **{f"cpu_{s}": clock.cpu[s] for s in STAGES}, **{f"wall_{s}": clock.wall[s] for s in STAGES}}


def measure(bpy, clock, image, source, args) -> list[dict]:
    from kernels.image_error import covered_rmse
    t = time.perf_counter()
    sc, n = setup_scene(bpy, source, args.look, *args.resolution, args)
    what = f"demo count={source:,}, look {args.look}" if isinstance(source, int) else ", ".join(map(str, source))
    print(f"\n{n:,} particles ({what}), scene built in {time.perf_counter() - t:.1f} s", flush=True)
    frame(bpy, clock, image, sc, args.presets[0], 99)          # warm-up: kernels compiled
    rows = []
    for seed in range(args.seeds):
        by_preset = {}
        for preset in args.presets:
            r = frame(bpy, clock, image, sc, preset, seed, args.keep_grid)
            by_preset[preset] = r
            print(f"  {preset:<9} seed {seed}: cpu {r['cpu']:.2f} s, wall {r['wall']:.2f} s "
                  f"(passes {r['wall_passes']:.2f} s)", flush=True)
        ref = by_preset.get("REFERENCE")
        for r in by_preset.values():
            r["rmse"] = covered_rmse(r["rgba"], ref["rgba"]) if ref is not None else float("nan")
            r["particles"] = n
            del r["rgba"]
            rows.append(r)
    return rows


def median(rows, key):
    return statistics.median(r[key] for r in rows)


def report(rows_by_size, args, load_before, load_after, at_commit):
    extras = "".join([f", motion blur shutter {args.motion_blur:g}" if args.motion_blur > 0 else "",
                      ", single scattering and shadows" if args.scattering else "",
                      f", world {args.world:g}" if args.world is not None else "",
                      " (its mean: World Sampling off)" if args.world is not None and args.world_mean else ""])
    lines = [f"commit {at_commit}, {args.resolution[0]}x{args.resolution[1]}, {args.samples} pass"
             f"{'es' if args.samples > 1 else ''}, transparent film{extras}, "
             f"look {args.look}, grid {'kept' if args.keep_grid else 'built every frame'}, "
             f"medians of {args.seeds} seeds; load average before "
             f"{load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}, after "
             f"{load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f}"]
    head = (f"{'scene':>20} {'preset':<9} {'':>4} {'frame':>6} " +
            " ".join(f"{s:>7}" for s in STAGES) + f" {'outside':>7} {'xRef':>5} {'RMSE':>5}")
    lines.append(head)
    for label, rows in rows_by_size.items():
        for preset in args.presets:
            sel = [r for r in rows if r["preset"] == preset]
            ref = [r for r in rows if r["preset"] == "REFERENCE"]
            for kind in ("cpu", "wall"):
                total = median(sel, kind)
                stages = " ".join(f"{median(sel, f'{kind}_{s}'):>7.3f}" for s in STAGES)
                outside = 1.0 - median(sel, f"{kind}_passes") / total
                ratio = median(ref, kind) / total if ref else float("nan")
                rmse = median(sel, "rmse")
                lines.append(f"{label:>20} {preset:<9} {kind:>4} {total:>6.2f} {stages} {100 * outside:>6.0f}% "
                             f"{ratio:>5.2f} {rmse:>5.2f}")
    text = "\n".join(lines)
    print("\n" + text)
    return text


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", default=["1000000", "5000000", "10000000"],
                    help="demo particle counts (none: no demo)")
    ap.add_argument("--resolution", type=int, nargs=2, default=[512, 512])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--presets", nargs="+", default=["FAST", "QUALITY", "REFERENCE"])
    ap.add_argument("--look", default="MATERIALS", choices=["VOLUME", "MATERIALS", "SPEED"])
    ap.add_argument("--samples", type=int, default=1, help="passes per frame")
    ap.add_argument("--motion-blur", type=float, default=0.0, metavar="SHUTTER",
                    help="Render > Motion Blur with this shutter (frames; 0: off); a grid per pass")
    ap.add_argument("--world", type=float, default=None, metavar="GREY",
                    help="a world of this grey (with --scattering it lights the volumes)")
    ap.add_argument("--world-mean", action="store_true",
                    help="with --world: SPH Lighting › World Sampling off (its mean, unblocked)")
    ap.add_argument("--scattering", action="store_true",
                    help="Single Scattering and Shadows on, each phase scattering as much as it absorbs")
    ap.add_argument("--keep-grid", action="store_true",
                    help="reuse the grid between frames (an edit that leaves the particles alone)")
    ap.add_argument("--file", nargs="+", action="append", default=[], metavar="PATH",
                    help="a frame of your own: its particle files, imported with every default and shown at "
                         "their frame; repeat for more")
    ap.add_argument("--csv", default=str(OUT / "frames.csv"))
    args = ap.parse_args()
    if args.seeds < 1 or args.samples < 1:
        ap.error("--seeds and --samples must be at least 1")
    sizes = [] if args.sizes == ["none"] else [int(v) for v in args.sizes]
    try:
        files = named_frames(args.file)
    except ValueError as exc:
        ap.error(str(exc))

    blender_session.prepare_user_resources()
    import bpy
    blender_session.enable_extension()
    sys.path.insert(0, str(ROOT))
    clock, image = StageClock(), {}
    instrument(clock, image)
    load_before, at_commit = os.getloadavg(), commit()       # before the run: edits during it do not count
    rows_by_size = {}
    for name, source in [*((None, n) for n in sizes), *files.items()]:
        rows = measure(bpy, clock, image, source, args)
        label = name or f"{rows[0]['particles']:,}"
        for r in rows:
            r["scene"] = label
        rows_by_size[label] = rows
    text = report(rows_by_size, args, load_before, os.getloadavg(), at_commit)
    OUT.mkdir(parents=True, exist_ok=True)
    all_rows = [r for rows in rows_by_size.values() for r in rows]
    with open(args.csv, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(all_rows[0]))
        w.writeheader()
        w.writerows(all_rows)
    (OUT / "frames.txt").write_text(text + "\n")


if __name__ == "__main__":
    main()
