"""Does Blender's compositor Denoise node (Open Image Denoise, in the bpy module) turn a Fast
render into a Quality one? F12 renders through the engine, RMSE and time for Fast, Fast +
Denoise, Quality, Quality + Denoise and Reference, on the demo and a multi-phase dam break.

    .venv313/bin/python benchmarks/bench_denoise.py [--samples 1 4] [--scenes demo dambreak]
        [--truth-samples 64] [--scale 1.0]

Every configuration is rendered by ``bpy.ops.render.render`` in background mode, the image
written as a float EXR and read back. "+ Denoise" is the same render with the tree the Add
Denoise Compositing operator builds (Render Layers -> Denoise with Denoising Albedo and
Denoising Normal -> output), so it pays for the passes variant of the kernel as well as for
the denoiser. RMSE: 8-bit display scale (linear RGB clipped to [0, 1] x 255) against the
REFERENCE preset with ``--truth-samples`` samples, over the pixels the data covers (truth alpha
> 0.01 with a transparent film: kernels/image_error.py through benchmarks/harness.py). Time: wall seconds of the whole F12 (export,
grid, passes, compositing), median of ``--repeat`` runs after a warm-up; "denoise s" is the
difference to the same render without compositing.

Scenes: the built-in demo (300,000 particles, 320 x 240, its camera, sun and looks) and the
dam break of benchmarks/scenes.py (water, oil and walls, 300,000 particles, 384 x 216).
Writes benchmarks/out/denoise.csv and benchmarks/denoise_side_by_side.png (the demo: Fast,
Fast + Denoise, Quality, Reference).
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
sys.path.insert(0, str(ROOT / "benchmarks"))
import blender_session  # noqa: E402
from harness import code_state, covered_rmse, load_average, write_csv  # noqa: E402,I001

blender_session.prepare_user_resources()                 # before bpy
import bpy  # noqa: E402

PICTURE = ROOT / "benchmarks" / "denoise_side_by_side.png"


def addon():
    return sys.modules[blender_session.ADDON]


def new_scene(width, height):
    bpy.ops.wm.read_homefile(use_empty=True)
    if blender_session.ADDON not in bpy.context.preferences.addons:
        blender_session.enable_extension()
    scene = bpy.context.scene
    scene.render.engine = "SPH_STOCHASTIC"
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = width, height, 100
    scene.render.film_transparent = True                 # alpha: the covered pixels of the image error
    scene.world = None                                   # black background
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):
        settings.media_type = "IMAGE"
    settings.file_format, settings.color_depth = "OPEN_EXR", "32"
    return scene


def demo_scene(scale):
    scene = new_scene(int(320 * math.sqrt(scale)), int(240 * math.sqrt(scale)))
    bpy.ops.sph.add_demo_dataset(count=int(300_000 * scale))
    return scene


def dambreak_scene(scale):
    """bench_presets' dam break as a Blender object: phases with the benchmark's materials
    (coefficients per unit length at the bulk density: density scale = spacing^3)."""
    from mathutils import Vector

    from scenes import dambreak_scene as make
    from kernels.material import MATERIAL_FIELDS
    from kernels.particles import ParticleData
    ps, mats, cam, _ = make(scale)
    scene = new_scene(int(384 * math.sqrt(scale)), int(216 * math.sqrt(scale)))
    spacing = ps.support_radius / 2.0
    data = ParticleData(ps.positions, {"phase": ps.phase_slot.astype(np.int32)}, "phase", ps.support_radius)
    obj, _ = addon().operators.particle_object.create_particle_object(
        bpy.context, data, "Dam break", ps.support_radius, density_scale=spacing ** 3,
        phase_names={0: "Water", 1: "Oil", 2: "Walls"})
    for row, m in zip(obj.sph.phases, mats):
        for f in MATERIAL_FIELDS:
            value = getattr(m, f.name)
            setattr(row, f.name, value / spacing ** 3 if f.per_density else value)
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.location = Vector(cam.origin)
    camera.rotation_euler = Vector(cam.forward).to_track_quat("-Z", "Y").to_euler()
    camera.data.angle = 2 * math.atan(0.5 * np.linalg.norm(cam.frame_u))      # the wider side's field of view
    bpy.context.collection.objects.link(camera)
    scene.camera = camera
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.rotation_euler = (0.6, 0.2, 0.8)
    bpy.context.collection.objects.link(sun)
    return scene


SCENES = {"demo": demo_scene, "dambreak": dambreak_scene}


def set_compositing(scene, denoise: bool):
    """Denoise on: the operator's tree (made once); off: compositing off, passes off."""
    if denoise:
        addon().operators.compositing.add_denoise_compositing(scene, bpy.context.view_layer)
    else:
        bpy.context.view_layer.sph.denoising_store_passes = False
        scene.render.use_compositing = False


def render(scene, preset, samples, denoise, path):
    """Wall seconds of one F12 and the written image (h, w, 4), row 0 at the bottom."""
    scene.sph.preset, scene.sph.samples = preset, samples
    set_compositing(scene, denoise)
    scene.render.filepath = path
    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    wall = time.perf_counter() - t0
    img = bpy.data.images.load(path)
    try:
        px = np.empty(img.size[0] * img.size[1] * 4, np.float32)
        img.pixels.foreach_get(px)
        return wall, px.reshape(img.size[1], img.size[0], 4)
    finally:
        bpy.data.images.remove(img)


def configurations(samples):
    out = []
    for n in samples:
        for preset in ("FAST", "QUALITY"):
            out += [(f"{preset.title()} x{n}", preset, n, False), (f"{preset.title()} x{n} + Denoise", preset, n, True)]
        out.append((f"Reference x{n}", "REFERENCE", n, False))
    return out


def measure(scene, samples, truth_samples, repeat, tmp):
    _, truth = render(scene, "REFERENCE", truth_samples, False, f"{tmp}/truth.exr")
    render(scene, "FAST", 1, True, f"{tmp}/warm.exr")                     # warm-up: both kernel builds
    rows, images = [], {}
    for name, preset, n, denoise in configurations(samples):
        runs = [render(scene, preset, n, denoise, f"{tmp}/{preset}{n}{denoise}.exr") for _ in range(repeat)]
        images[name] = runs[-1][1]
        rows.append({"config": name, "preset": preset, "samples": n, "denoise": denoise,
                     "wall_s": statistics.median(r[0] for r in runs), "rmse": covered_rmse(runs[-1][1], truth)})
    by_name = {r["config"]: r for r in rows}
    for r in rows:
        r["denoise_s"] = r["wall_s"] - by_name[r["config"].replace(" + Denoise", "")]["wall_s"] if r["denoise"] else 0.0
    images["Reference (truth)"] = truth
    return rows, images


def side_by_side(images, names, path):
    from PIL import Image

    def srgb(x):
        x = np.clip(x[..., :3], 0, 1)
        return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)

    tiles = [srgb(images[n])[::-1] for n in names]
    h, w = tiles[0].shape[:2]
    y0, y1, x0, x1 = int(0.04 * h), int(0.96 * h), int(0.27 * w), int(0.73 * w)     # the data, not the black
    strip = np.concatenate([t[y0:y1, x0:x1] for t in tiles], axis=1)
    Image.fromarray((strip * 255 + 0.5).astype(np.uint8)).save(path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--truth-samples", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--filter-size", type=float, default=None,
                    help="Film > Filter Size in pixels (default: Blender's, 1.5; 0: rays through pixel centres, "
                         "no antialiasing, and the picture is not rewritten)")
    args = ap.parse_args(argv)
    blender_session.enable_extension()
    r = addon().render_engine.get_renderer(None)
    print(f"device: {r.device.label}; Blender {bpy.app.version_string}; code {code_state()}; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"load before: {load_average()}")
    all_rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.scenes:
            scene = SCENES[name](args.scale)
            if args.filter_size is not None:
                scene.render.filter_size = args.filter_size
            count = sum(len(o.data.vertices) for o in scene.objects if o.type == "MESH")
            rows, images = measure(scene, args.samples, args.truth_samples, args.repeat, tmp)
            w, h = scene.render.resolution_x, scene.render.resolution_y
            print(f"\n=== {name}: {count:,} particles, {w}x{h}, filter size {scene.render.filter_size:g} px, "
                  f"RMSE against Reference x{args.truth_samples} ===")
            print(f"{'configuration':>26} {'wall s':>7} {'denoise s':>9} {'RMSE':>6}")
            for x in rows:
                print(f"{x['config']:>26} {x['wall_s']:>7.2f} {x['denoise_s']:>9.2f} {x['rmse']:>6.2f}")
                x.update(scene=name, particles=count, width=w, height=h)
            all_rows += rows
            if name == "demo" and args.filter_size is None:
                n = min(args.samples)
                side_by_side(images, [f"Fast x{n}", f"Fast x{n} + Denoise", f"Quality x{n}", "Reference (truth)"],
                             PICTURE)
                print(f"wrote {PICTURE} (Fast x{n}, Fast x{n} + Denoise, Quality x{n}, Reference x{args.truth_samples})")
    print(f"load after: {load_average()}")
    write_csv("denoise.csv", all_rows)


if __name__ == "__main__":
    main()
