"""Memory over a long animation render: RSS after every frame of a time series. Shared by
benchmarks/bench_animation_memory.py (the table) and tests/blender/test_animation_memory.py
(which runs this file in a process of its own, so nothing of the test session counts).

    .venv313/bin/python tools/animation_memory.py [--frames 100] [--count 50000]
        [--resolution 96 72] --json out.json

Writes a numbered series (``--count`` particles per file, NPZ, the particles moving from
frame to frame so every frame is a new file's data), imports it into a fresh Blender session
(the extension installed the way Blender installs it), renders the whole frame range with
``bpy.ops.render.render(animation=True)`` and records the process's resident set size after
each frame (a ``render_post`` handler). ``record`` returns the RSS per frame, the seconds per
frame, the growth from frame 10 to the last frame (the first frames build programs and fill
the frame cache) and the frame cache's state at the end; ``--json`` writes them.
"""
import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_session  # noqa: E402

WARM_FRAMES = 10


def rss_bytes() -> int:
    """Resident set size now (Linux /proc; elsewhere the peak, which only grows)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        import resource
        scale = 1 if sys.platform == "darwin" else 1024
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale


def write_series(directory: Path, frames: int, count: int):
    import numpy as np
    rng = np.random.default_rng(0)
    side = round(count ** (1 / 3))
    g = (np.arange(side) + 0.5) / side
    base = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    for k in range(frames):
        pos = base + 0.01 * np.sin(0.1 * k + 7 * base[:, ::-1]) + rng.normal(0, 1e-3, base.shape)
        np.savez(directory / f"part_{k:04d}.npz", positions=pos.astype(np.float32),
                 velocity=rng.normal(0, 1, base.shape).astype(np.float32))


def arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--count", type=int, default=50_000)
    ap.add_argument("--resolution", type=int, nargs=2, default=(96, 72))
    ap.add_argument("--json", default=None, help="write the numbers here")
    return ap


def record(args) -> dict:
    """Render args.frames frames of a written series in this process (it imports bpy)."""
    blender_session.prepare_user_resources()
    import bpy
    blender_session.enable_extension()
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "SPH_STOCHASTIC"
    scene.render.resolution_x, scene.render.resolution_y = args.resolution
    scene.render.resolution_percentage = 100
    scene.sph.samples = 1
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_series(tmp, args.frames, args.count)
        bpy.ops.sph.import_particles(filepath=str(tmp / "part_0000.npz"))
        cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
        cam.location, cam.rotation_euler = (0.5, -2.5, 0.5), (1.5708, 0, 0)
        scene.collection.objects.link(cam)
        scene.camera = cam
        scene.frame_start, scene.frame_end = 1, args.frames
        scene.render.image_settings.file_format = "PNG"
        scene.render.filepath = str(tmp / "frame_")
        rss, times = [], []
        t_frame = [time.perf_counter()]

        def after_frame(*_args):
            rss.append(rss_bytes())
            now = time.perf_counter()
            times.append(now - t_frame[0])
            t_frame[0] = now

        bpy.app.handlers.render_post.append(after_frame)
        bpy.ops.render.render(animation=True)
        bpy.app.handlers.render_post.remove(after_frame)
        frames_module = sys.modules[blender_session.ADDON].readers.frames
        cache = frames_module.cache_info()

    mib = [r / 2**20 for r in rss]
    warm = mib[min(WARM_FRAMES, len(mib)) - 1]
    result = {"rss_mib": mib, "seconds": times, "growth": (mib[-1] - warm) / warm, "cache": cache}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f)
    return result


def main():
    ap = arguments(argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter))
    result = record(ap.parse_args())
    print(f"RSS growth {100 * result['growth']:+.2f} %, frame cache {result['cache']['entries']} entries")


def print_table(args, result):
    mib, times, cache = result["rss_mib"], result["seconds"], result["cache"]
    warm = mib[min(WARM_FRAMES, len(mib)) - 1]
    growth = result["growth"]
    print(f"{args.frames} frames of {args.count:,} particles at {args.resolution[0]}x{args.resolution[1]} px; "
          f"frame cache at the end: {cache['entries']} entries, {cache['bytes'] / 2**20:.1f} MiB")
    print(f"{'frame':>6} {'RSS MiB':>9} {'s':>6}")
    for k, (m, t) in enumerate(zip(mib, times), start=1):
        if k <= 3 or k % 10 == 0 or k == len(mib):
            print(f"{k:>6} {m:>9.1f} {t:>6.2f}")
    print(f"RSS growth from frame {WARM_FRAMES} to frame {len(mib)}: {100 * growth:+.2f} % "
          f"({mib[-1] - warm:+.1f} MiB); peak {max(mib):.1f} MiB")


if __name__ == "__main__":
    main()
