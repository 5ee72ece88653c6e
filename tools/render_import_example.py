"""The README's first render of solver output: a three-fluid double dam break written the way
SPlisHSPlasH writes it (``<out>/partio/ParticleData_<fluid>_<n>.bgeo``, density by summation,
no mass, Y up, the scene file in ``<out>/scene/``, the tank's boundary samples as
``rb_particle_data_0_1.bgeo``), imported with one operator call and rendered with the
defaults it sets up.

    .venv313/bin/python tools/render_import_example.py --output docs/first_render.png
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import blender_session  # noqa: E402
import fixtures_writers as fw  # noqa: E402

R = 0.01                                    # particleRadius; support 4 R
FLUIDS = {                                  # name: (lower corner, particle counts, rest density)
    "Water": ((0.04, 0.0, 0.04), (18, 30, 24), 1000.0),
    "Oil": ((1.12, 0.0, 0.04), (18, 30, 24), 800.0),
    "Honey": ((0.5, 0.0, 0.04), (28, 6, 24), 1400.0),
}


def summation_densities(blocks):
    """SPlisHSPlasH's density of every fluid particle: rho0_i V sum_j W_ij over all fluids."""
    from scipy.spatial import cKDTree
    pos = np.concatenate([p for p, _ in blocks])
    rest = np.concatenate([np.full(len(p), r) for p, r in blocks])
    volume = 0.8 * (2 * R) ** 3
    tree = cKDTree(pos)
    pairs = tree.sparse_distance_matrix(tree, 4 * R, output_type="coo_matrix")
    sums = np.bincount(pairs.row, fw.m4_kernel(pairs.data, 4 * R), len(pos))
    sums += fw.m4_kernel(0.0, 4 * R)                       # the particle itself
    rho = rest * volume * sums
    out, start = [], 0
    for p, _ in blocks:
        out.append(rho[start:start + len(p)])
        start += len(p)
    return out


def write_example(out: Path, frames: int = 6):
    partio = out / "partio"
    partio.mkdir(parents=True, exist_ok=True)
    fw.write_splishsplash_scene(str(out), "DoubleDamBreak", R)
    base = {name: fw.jittered_block(counts, 2 * R, corner, seed=k) for k, (name, (corner, counts, _))
            in enumerate(FLUIDS.items())}
    for frame in range(1, frames + 1):
        slump = 1.0 - 0.06 * (frame - 1)                  # the columns fall and spread
        blocks = []
        for name, (_, _, rest) in FLUIDS.items():
            p = base[name].copy()
            centre = p[:, 0].mean()
            p[:, 0] = 0.8 + (p[:, 0] - 0.8) * (2 - slump) if name != "Honey" else centre + (p[:, 0] - centre) * (2 - slump)
            p[:, 1] *= slump
            blocks.append((p, rest))
        for (name, _), (p, _), rho in zip(FLUIDS.items(), blocks, summation_densities(blocks)):
            n = len(p)
            fw.write_bgeo(str(partio / f"ParticleData_{name}_{frame}.bgeo"), p,
                          [("id", 1, np.arange(n, dtype=np.int32)), ("velocity", 5, np.zeros((n, 3))),
                           ("density", 0, rho)], compress=True)
    # the tank: floor and back wall as boundary samples (one file: static boundary)
    floor = fw.jittered_block((82, 1, 32), 2 * R, (-0.01, -2 * R, -0.01), jitter=0.0)
    back = fw.jittered_block((82, 24, 1), 2 * R, (-0.01, 0.0, -2 * R), jitter=0.0)
    fw.write_bgeo(str(partio / "rb_particle_data_0_1.bgeo"), np.concatenate([floor, back]), [])
    return [partio / f"ParticleData_{name}_1.bgeo" for name in FLUIDS] + [partio / "rb_particle_data_0_1.bgeo"]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", default="first_render.png")
    parser.add_argument("--data", default="/tmp/sph_import_example/output/DoubleDamBreak")
    parser.add_argument("--resolution", type=int, nargs=2, default=(800, 450), metavar=("W", "H"))
    args = parser.parse_args()
    files = write_example(Path(args.data))
    blender_session.prepare_user_resources()
    import bpy
    blender_session.enable_extension()
    bpy.ops.wm.read_homefile(use_factory_startup=True)    # a new user's scene: cube, lamp, camera
    t0 = time.perf_counter()
    bpy.ops.sph.import_particles(directory=str(files[0].parent), files=[{"name": f.name} for f in files])
    print(f"imported in {time.perf_counter() - t0:.2f} s")
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = args.resolution
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(Path(args.output).resolve())
    bpy.ops.render.render(write_still=True)
    for obj in scene.objects:
        if obj.type == "MESH":
            print(f"{obj.name}: support radius {obj.sph.support_radius:.4g} ({obj.sph.support_source}), "
                  f"particle volume {obj.sph.particle_volume:.4g}")


if __name__ == "__main__":
    main()
