"""Frames per minute of a time series: an animation render (``-a``, ``farm render``:
``bpy.ops.render.render(animation=True)``) against the sum of its frames rendered one by one.

    .venv313/bin/python benchmarks/bench_series.py [--frames 20] [--count 1000000]
        [--format ply|npz] [--resolution 384 384] [--samples 1] [--preset FAST] [--repeat 2]
        [--file PATH [PATH ...]]

Writes a numbered series (``--count`` particles per file, moving from frame to frame, with a
velocity attribute) to a temporary folder, imports it as a time series into a fresh Blender
session (the extension installed as Blender installs it) and renders it, configurations
interleaved ``--repeat`` times. ``--file`` takes a series of your own solver output instead:
the particle files of its first frame to render (one per series: a solver's fluids), imported
with every default as File > Import does (tools/solver_frame.py: the series, the solver's
meshes, Set Up Scene's camera and sun), ``--frames`` frames from there on:

* ``single frames (sum)``: each frame on its own, as a user renders one frame: nothing cached,
  nothing read or built ahead, ``frame_set`` (the file read) + ``render(write_still=True)``;
  the sum over the frames.
* ``animation``: ``render(animation=True)`` over the range; while a frame renders, the next
  frame's file is read (readers/frames.py) and its grid built (render_engine/next_frame.py,
  forced on: by default it is on only where the device is not the host's CPU) in background
  threads.
* ``animation, read-ahead only``: the next grid is not built ahead (the default on a CPU
  device).
* ``animation, nothing ahead``: neither.

Prints wall and process CPU seconds (PoCL's threads included), frames per minute (wall), the
CPU the machine's other processes used meanwhile, the load and the commit; writes
benchmarks/out/series.csv.
"""
import argparse
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
sys.path.insert(0, str(ROOT / "benchmarks"))
import blender_session  # noqa: E402
from harness import header, load_average, measure, write_csv  # noqa: E402,I001


def write_series(directory: Path, frames: int, count: int, fmt: str) -> Path:
    """``frames`` files of ``count`` particles (a jittered lattice in the unit cube, moving);
    the first file's path."""
    import numpy as np
    from fixtures_writers import write_ply
    rng = np.random.default_rng(0)
    side = round(count ** (1 / 3))
    g = (np.arange(side) + 0.5) / side
    base = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    for k in range(frames):
        pos = (base + 0.02 * np.sin(0.3 * k + 7 * base[:, ::-1]) + rng.normal(0, 1e-3, base.shape)).astype(np.float32)
        vel = rng.normal(0, 1, base.shape).astype(np.float32)
        path = directory / f"part_{k:04d}.{fmt}"
        if fmt == "npz":
            np.savez(path, positions=pos, velocity=vel)
        else:
            write_ply(path, pos, {"vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2]})
    return directory / f"part_0000.{fmt}"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--count", type=int, default=1_000_000)
    ap.add_argument("--format", choices=("ply", "npz"), default="ply")
    ap.add_argument("--resolution", type=int, nargs=2, default=(384, 384))
    ap.add_argument("--samples", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--preset", default="FAST")
    ap.add_argument("--file", nargs="+", type=Path, metavar="PATH",
                    help="the particle files of the first frame of your own series (instead of the written one)")
    args = ap.parse_args()
    if args.repeat < 1 or args.frames < 1:
        ap.error("--repeat and --frames must be at least 1")

    blender_session.prepare_user_resources()
    import bpy
    blender_session.enable_extension()
    addon = sys.modules[blender_session.ADDON]
    frames_module = addon.readers.frames
    engine = addon.render_engine
    next_frame = sys.modules[blender_session.ADDON + ".render_engine.next_frame"]
    cache = sys.modules[blender_session.ADDON + ".render_engine.particle_cache"]
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    print(load_average())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.file:
            from solver_frame import import_frame
            import_frame(args.file)                        # the importer's scene, at the files' frame
            start = scene.frame_current
            frames = min(args.frames, scene.frame_end - start + 1)
            if frames < args.frames:
                print(f"the series has {frames} frames from {start} on (--frames {args.frames})")
            args.frames = frames
            what = f"{', '.join(p.name for p in args.file)} and the {frames - 1} frames after"
        else:
            first = write_series(tmp, args.frames, args.count, args.format)
            bpy.ops.sph.import_particles(filepath=str(first))
            cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
            cam.location, cam.rotation_euler = (0.5, -2.2, 0.5), (1.5708, 0, 0)
            scene.collection.objects.link(cam)
            scene.camera = cam
            start = next(o for o in scene.objects if o.sph.is_particles).sph_source.frame_start
            what = args.format.upper()
        scene.frame_start, scene.frame_end = start, start + args.frames - 1
        scene.render.engine = "SPH_STOCHASTIC"
        scene.render.resolution_x, scene.render.resolution_y = args.resolution
        scene.render.resolution_percentage = 100
        scene.render.film_transparent = True
        scene.sph.samples = args.samples
        scene.sph.preset = args.preset
        scene.render.image_settings.file_format = "PNG"
        n = sum(len(o.data.vertices) for o in scene.objects if o.type == "MESH" and o.sph.is_particles)

        def cold(read_ahead: bool, grid_ahead: bool):
            frames_module.wait_for_read_ahead()
            next_frame.pipeline.discard()
            frames_module.clear_cache()
            engine.final_grids.release()
            frames_module.READ_AHEAD, next_frame.PREPARE_AHEAD = read_ahead, grid_ahead
            cache.reset_counters()

        def single_frames():
            cold(False, False)
            for f in range(scene.frame_start, scene.frame_end + 1):
                frames_module.clear_cache()
                engine.final_grids.release()
                scene.render.filepath = str(tmp / "single" / f"f_{f:04d}.png")
                scene.frame_set(f)
                bpy.ops.render.render(write_still=True)
            return cache.counters["grids_ahead_used"]

        def animation(read_ahead: bool, grid_ahead: bool):
            def run():
                cold(read_ahead, grid_ahead)
                scene.frame_set(scene.frame_start - 1)     # the first frame is loaded by the render
                scene.render.filepath = str(tmp / f"anim_{read_ahead:d}{grid_ahead:d}" / "f_")
                bpy.ops.render.render(animation=True)
                return cache.counters["grids_ahead_used"]
            return run

        configs = {"single frames (sum)": single_frames, "animation": animation(True, True),
                   "animation, read-ahead only": animation(True, False),
                   "animation, nothing ahead": animation(False, False)}
        cold(False, False)                                   # programs built before timing
        scene.frame_set(scene.frame_start)
        scene.render.filepath = str(tmp / "warm.png")
        bpy.ops.render.render(write_still=True)
        runs = {name: [] for name in configs}
        for _ in range(args.repeat):
            for name, fn in configs.items():
                runs[name].append(measure(fn))
        frames_module.READ_AHEAD, next_frame.PREPARE_AHEAD = True, None

    device = engine.get_renderer(None).device
    print(header(device.label) + f"; the device {'is' if device.runs_on_host else 'is not'} the host's CPU")
    print(f"{args.frames} frames of {n:,} particles (the first; {what}), {args.resolution[0]}x{args.resolution[1]} px, "
          f"{args.samples} pass(es), transparent film; medians of {args.repeat} interleaved runs")
    print(f"{'configuration':<28} {'wall s':>8} {'CPU s':>8} {'s/frame':>8} {'frames/min':>11} {'others cores':>13} "
          f"{'grids ahead':>12}")
    rows = []
    for name, rs in runs.items():
        wall = statistics.median(r.wall_s for r in rs)
        cpu = statistics.median(r.cpu_s for r in rs)
        fpm = 60 * args.frames / wall
        foreign = statistics.median(r.foreign_cores for r in rs)
        ahead = min(r.value for r in rs)               # grids built ahead and used, of the frames
        print(f"{name:<28} {wall:>8.2f} {cpu:>8.2f} {wall / args.frames:>8.3f} {fpm:>11.2f} {foreign:>13.2f} "
              f"{ahead:>7}/{args.frames}")
        rows.append({"configuration": name, "frames": args.frames, "particles": n, "format": what,
                     "width": args.resolution[0], "height": args.resolution[1], "samples": args.samples,
                     "wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "frames_per_minute": round(fpm, 3),
                     "foreign_cores": round(foreign, 2), "grids_ahead_used": ahead, "runs": len(rs)})
    base = rows[0]["wall_s"]
    for r in rows[1:]:
        print(f"{r['configuration']}: {base / r['wall_s']:.2f}x the frames per minute of single frames")
    print(load_average())
    write_csv("series.csv", rows)


if __name__ == "__main__":
    main()
