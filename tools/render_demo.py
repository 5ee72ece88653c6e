"""Render the built-in demo with the SPH Stochastic engine through Blender in background mode.

    .venv313/bin/python tools/render_demo.py --output demo.png [--count 300000] [--samples 4]
"""
import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_session  # noqa: E402

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("--output", default="demo.png")
parser.add_argument("--count", type=int, default=300_000, help="particles (approximate)")
parser.add_argument("--samples", type=int, default=4)
parser.add_argument("--resolution", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
args = parser.parse_args()

blender_session.prepare_user_resources()
import bpy  # noqa: E402

blender_session.enable_extension()
bpy.ops.wm.read_homefile(use_empty=True)
scene = bpy.context.scene
t0 = time.perf_counter()
bpy.ops.sph.add_demo_dataset(count=args.count)
print(f"demo dataset generated in {time.perf_counter() - t0:.2f} s")
scene.render.engine = "SPH_STOCHASTIC"
scene.render.resolution_x, scene.render.resolution_y = args.resolution
scene.render.resolution_percentage = 100
scene.sph.samples = args.samples
scene.render.image_settings.file_format = "PNG"
scene.render.filepath = str(Path(args.output).resolve())
bpy.ops.render.render(write_still=True)
stats = sys.modules[blender_session.ADDON].render_engine.last_render_stats
print(f"Rendered {stats['particles']:,} particles, {stats['phases']} phases, "
      f"{stats['resolution'][0]}x{stats['resolution'][1]} px, preprocessing {stats['preprocess_ms']:.1f} ms"
      f"{' (with compiling its kernels, first run only)' if stats.get('preprocess_compiled') else ''}, "
      f"render {stats['render_s']:.2f} s on {stats['device']}"
      f"{', kernels compiled in %.1f s (first run only)' % stats['compile_s'] if stats.get('compile_s', 0) >= 0.05 else ''}"
      f" -> {args.output}")
