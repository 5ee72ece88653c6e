"""The path a Blender user has today: Points to Volume (Geometry Nodes) + Principled Volume + Cycles.

    .venv313/bin/python benchmarks/cycles_compare.py --count 300000 --voxels 1024 [--json out.json]

Runs Blender as a Python module (bpy, background mode), builds the demo dataset as one mesh
object per phase (the vertices are the particles), gives each a Geometry Nodes modifier
(Points to Volume, density 1, radius = the lattice spacing, voxel size = longest side of the
dataset / --voxels, so --voxels voxels along the longest side) and a Principled Volume material
with the demo looks (pure emission-absorption: scattering colour black, absorption colour black,
density = absorption per unit length, emission strength = emission x the grid's density), then
renders with Cycles on the CPU from the demo camera. Measures:

  * preprocessing: ``bpy.context.evaluated_depsgraph_get()`` + ``depsgraph.update()`` after
    adding the modifiers (the Points to Volume evaluation);
  * the Cycles frame time of ``bpy.ops.render.render()`` (includes Cycles' scene sync, i.e. the
    NanoVDB conversion of the grids, which Blender redoes for every frame of an animation);
  * peak resident memory of the process.

Prints one JSON object (and writes it to --json); saves the image as linear OpenEXR (--exr) so
the caller can compute the RMSE against our reference (transparent film, as the error's
covered pixels need). Called by bench_sampling.py --cycles
in a subprocess so its memory is returned afterwards.
"""
import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from scenes import BACKGROUND, CAMERA_LENS_MM, CAMERA_LOCATION, CAMERA_SENSOR_MM, CAMERA_TARGET, demo_looks  # noqa: E402,I001
from kernels.demo import PHASE_NAMES, demo_spacing, make_demo  # noqa: E402


def peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20   # KiB on Linux


def build_node_group(bpy, voxel_size: float, radius: float, material):
    ng = bpy.data.node_groups.new(f"SPH Points to Volume {material.name}", "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    n_in = ng.nodes.new("NodeGroupInput")
    n_out = ng.nodes.new("NodeGroupOutput")
    p2v = ng.nodes.new("GeometryNodePointsToVolume")
    p2v.inputs["Density"].default_value = 1.0
    p2v.inputs["Resolution Mode"].default_value = "Size"
    p2v.inputs["Voxel Size"].default_value = voxel_size
    p2v.inputs["Radius"].default_value = radius
    set_mat = ng.nodes.new("GeometryNodeSetMaterial")
    set_mat.inputs["Material"].default_value = material
    ng.links.new(n_in.outputs[0], p2v.inputs["Points"])
    ng.links.new(p2v.outputs["Volume"], set_mat.inputs["Geometry"])
    ng.links.new(set_mat.outputs["Geometry"], n_out.inputs[0])
    return ng


def build_material(bpy, name, color, emission, absorption):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:      # Blender < 5: node trees only with use_nodes
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    pv = nt.nodes.new("ShaderNodeVolumePrincipled")
    pv.inputs["Color"].default_value = (0, 0, 0, 1)              # no scattering
    pv.inputs["Absorption Color"].default_value = (0, 0, 0, 1)   # absorb all wavelengths
    pv.inputs["Density"].default_value = absorption               # x the "density" grid
    pv.inputs["Emission Color"].default_value = (*color, 1)
    # emission is not scaled by the density grid in Cycles: drive it by the grid explicitly,
    # otherwise the whole bounding volume glows
    attr = nt.nodes.new("ShaderNodeAttribute")
    attr.attribute_name = "density"
    mul = nt.nodes.new("ShaderNodeMath")
    mul.operation = "MULTIPLY"
    mul.inputs[1].default_value = emission
    nt.links.new(attr.outputs["Fac"], mul.inputs[0])
    nt.links.new(mul.outputs[0], pv.inputs["Emission Strength"])
    nt.links.new(pv.outputs[0], out.inputs["Volume"])
    return mat


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=300_000)
    ap.add_argument("--voxels", type=int, default=1024, help="voxels along the longest side of the dataset")
    ap.add_argument("--resolution", type=int, nargs=2, default=[320, 240])
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--threads", type=int, default=0, help="Cycles threads (0: all cores)")
    ap.add_argument("--skip-render", action="store_true", help="only the Points to Volume evaluation")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--exr", type=Path)
    args = ap.parse_args(argv)

    import bpy

    result = {"particles": None, "voxels": args.voxels, "samples": args.samples,
              "resolution": list(args.resolution), "blender": bpy.app.version_string}
    t0 = time.perf_counter()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    data = make_demo(args.count)
    spacing = demo_spacing(args.count)
    phases = data.phases()
    result["particles"] = int(len(phases))
    lo, hi = data.positions.min(0), data.positions.max(0)
    # the volume reaches one radius beyond the outermost particles
    longest = float((hi - lo).max() + 2 * spacing)
    voxel_size = longest / args.voxels
    result.update(spacing=spacing, radius=spacing, voxel_size=voxel_size, longest_side=longest)

    objects = []
    for phase, (color, emission, absorption) in demo_looks().items():
        pos = data.positions[phases == phase]
        if not len(pos):
            continue
        name = PHASE_NAMES.get(phase, str(phase))
        mesh = bpy.data.meshes.new(f"SPH {name}")
        mesh.vertices.add(len(pos))
        mesh.vertices.foreach_set("co", pos.astype(np.float32).ravel())
        mesh.update()
        obj = bpy.data.objects.new(f"SPH {name}", mesh)
        scene.collection.objects.link(obj)
        objects.append((obj, build_material(bpy, f"SPH {name}", color, emission, absorption)))
    result["mesh_s"] = time.perf_counter() - t0

    # camera, world, render settings as the demo operator's
    from mathutils import Vector
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.location = CAMERA_LOCATION
    cam.rotation_euler = (Vector(CAMERA_TARGET) - cam.location).to_track_quat("-Z", "Y").to_euler()
    cam.data.lens = CAMERA_LENS_MM
    cam.data.sensor_width = CAMERA_SENSOR_MM
    cam.data.sensor_fit = "AUTO"
    cam.data.clip_end = 100
    scene.collection.objects.link(cam)
    scene.camera = cam
    world = bpy.data.worlds.new("World")
    if world.node_tree is None:
        world.use_nodes = True
    wnt = world.node_tree
    bg = wnt.nodes.get("Background") or wnt.nodes.new("ShaderNodeBackground")
    wout = next((nd for nd in wnt.nodes if nd.bl_idname == "ShaderNodeOutputWorld"), None) \
        or wnt.nodes.new("ShaderNodeOutputWorld")
    wnt.links.new(bg.outputs["Background"], wout.inputs["Surface"])
    bg.inputs["Color"].default_value = (*BACKGROUND, 1)
    bg.inputs["Strength"].default_value = 1.0
    scene.world = world
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.samples
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = args.resolution
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True      # alpha: the covered pixels of the image error
    scene.view_settings.view_transform = "Standard"
    if args.threads:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = args.threads

    # ---- preprocessing: the Points to Volume evaluation ----
    bpy.context.evaluated_depsgraph_get().update()
    t0 = time.perf_counter()
    for obj, mat in objects:
        mod = obj.modifiers.new("Points to Volume", "NODES")
        mod.node_group = build_node_group(bpy, voxel_size, spacing, mat)
    dg = bpy.context.evaluated_depsgraph_get()
    dg.update()
    result["preprocess_s"] = time.perf_counter() - t0
    result["rss_after_preprocess_gib"] = peak_rss_gib()
    print(f"points to volume: {result['preprocess_s']:.2f} s, voxel size {voxel_size:.5f}, "
          f"peak RSS {result['rss_after_preprocess_gib']:.2f} GiB", file=sys.stderr, flush=True)

    if not args.skip_render:
        exr = args.exr or Path(f"/tmp/cycles_{args.count}_{args.voxels}.exr")
        scene.render.image_settings.file_format = "OPEN_EXR"
        scene.render.image_settings.color_depth = "32"
        scene.render.filepath = str(exr)
        t0 = time.perf_counter()
        bpy.ops.render.render(write_still=True)
        result["render_s"] = time.perf_counter() - t0
        result["exr"] = str(exr)
        result["rss_after_render_gib"] = peak_rss_gib()
    result["peak_rss_gib"] = peak_rss_gib()
    text = json.dumps(result)
    if args.json:
        args.json.write_text(text)
    print(text, flush=True)


if __name__ == "__main__":
    main()
