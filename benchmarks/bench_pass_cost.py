"""What every frame and every pass pays whatever the preset (issue 27, goal 2): cold F12 frames
(`bpy.ops.render.render`) of the public set (bench_clean.py's obstacle scene: the default
import with its container and obstacle), one pass and N passes, Reference and Fast, with the
camera as imported and turned half a turn about its vertical axis (every ray misses the data
and the meshes: what no sampler can save).

    .venv313/bin/python benchmarks/bench_pass_cost.py [--rounds 3] [--passes 8] [--resolution 640 360]

Per configuration, medians over the interleaved rounds of process CPU seconds
(time.process_time, PoCL's threads counted; bench_clean.Frames takes its own per-pass images
off the clock): the frame of one pass, the frame of N, a further pass ((N - 1 pass) / (N - 1)),
and before the first pass (the one-pass frame less a further pass: export, grid, importance,
cache, set-up). Fast's one-pass frame samples the screen adaptively (an F12 of one sample
does), so its "before the first pass" is only indicative. Prints the load and the other
processes' cores during the frames.
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_clean as bc  # noqa: E402  (prepares Blender's user resources before bpy)
from harness import header, load_average  # noqa: E402,I001

import bpy  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--passes", type=int, default=8)
    ap.add_argument("--resolution", type=int, nargs=2, default=[640, 360])
    args = ap.parse_args(argv)
    bc.blender_session.enable_extension()
    r = bc.addon_module("render_engine").get_renderer(None)
    print(header(f"{r.device.label}; Blender {bpy.app.version_string}"), flush=True)
    scene = bc.obstacle_scene()
    with tempfile.TemporaryDirectory() as tmp:
        frames = bc.Frames(scene, *args.resolution, tmp)
        frames.render("FAST", 1, 99)                       # warm-up: the kernels compiled
        runs, foreign = {}, []
        for _ in range(args.rounds):
            for away in (False, True):
                scene.camera.rotation_euler[2] += math.pi if away else 0.0
                for preset in ("REFERENCE", "FAST"):
                    for n in (1, args.passes):
                        run = frames.render(preset, n, 0)
                        runs.setdefault((away, preset, n), []).append(run["cpu"])
                        foreign.append(run["foreign"])
                scene.camera.rotation_euler[2] -= math.pi if away else 0.0
    print(f"{args.rounds} rounds, {args.resolution[0]}x{args.resolution[1]}; other processes "
          f"{statistics.median(foreign):.2f} cores (median); {load_average()}")
    print(f"{'camera':<8} {'preset':<10} {'1 pass':>8} {f'{args.passes} passes':>9} {'a pass':>8} {'before it':>10}")
    for away in (False, True):
        for preset in ("REFERENCE", "FAST"):
            one = statistics.median(runs[(away, preset, 1)])
            many = statistics.median(runs[(away, preset, args.passes)])
            per = (many - one) / (args.passes - 1)
            print(f"{'away' if away else 'in view':<8} {preset.title():<10} {one:>8.3f} {many:>9.3f} {per:>8.4f} "
                  f"{one - per:>10.3f}")


if __name__ == "__main__":
    main()
