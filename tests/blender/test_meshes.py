"""Meshes in the scene (issue 25, item 1) through F12, against Cycles run in the same `bpy`
module on the same scene: a diffuse plane under a sun, a cube on it casting its shadow, a
slab of absorbing particles above the plane. Cycles renders direct light only (no bounces,
no denoising) and sees no particles (their object has vertices, no faces), so where no
particle is in front or in the way of the sun its image is what the engine must give; where
the slab is in front, the engine's plane is the slab's own transmittance (the engine's render
of the slab alone) times Cycles'; in the slab's shadow exp(-tau) of the sun's path through the
slab, that path's transmittance rendered by a camera looking along it."""
import math
import sys

import bpy
import numpy as np
import pytest

from conftest import ADDON, read_exr_passes, render_multilayer_header
from kernels.image_error import rms_error
from kernels.renderer import Region
from kernels.scene import camera_rays

SUN = math.radians(60)                                  # from the vertical, toward -x
SUN_DIR = np.array([-math.sin(SUN), 0.0, -math.cos(SUN)])
PLANE_Z = -0.5
PLANE, CUBE = 1, 2                                      # pass indices


def principled(name, colour):
    """A Principled BSDF without specular (Specular IOR Level 0): Lambertian in Cycles too."""
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    node = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    node.inputs["Base Color"].default_value = (*colour, 1.0)
    node.inputs["Specular IOR Level"].default_value = 0.0
    return mat


def mesh_object(scene, name, verts, faces, material, index):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    obj = bpy.data.objects.new(name, mesh)
    obj.data.materials.append(material)
    obj.pass_index = index
    scene.collection.objects.link(obj)
    return obj


def ortho_camera(scene, target, direction, scale, name="cam"):
    """An orthographic camera 10 units from ``target`` looking along ``direction``."""
    from mathutils import Vector
    cam = bpy.data.objects.new(name, bpy.data.cameras.new(name))
    cam.data.type, cam.data.ortho_scale, cam.data.clip_end = "ORTHO", scale, 100.0
    d = Vector(direction).normalized()
    cam.location = Vector(target) - 10 * d
    cam.rotation_euler = d.to_track_quat("-Z", "Y" if abs(d.z) > 0.99 else "Z").to_euler()
    scene.collection.objects.link(cam)
    scene.camera = cam
    return cam


@pytest.fixture
def stage(scene):
    """Plane, cube, slab, sun, black world; the engine's and Cycles' settings."""
    h = 10.0
    plane = mesh_object(scene, "plane", [(-h, -h, PLANE_Z), (h, -h, PLANE_Z), (h, h, PLANE_Z), (-h, h, PLANE_Z)],
                        [(0, 1, 2, 3)], principled("grey", (0.8, 0.8, 0.8)), PLANE)
    c, r = np.array([5.0, 0.0, PLANE_Z + 0.25]), 0.25
    corners = [tuple(c + r * np.array([x, y, z])) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    cube = mesh_object(scene, "cube", corners, [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6),
                                                (0, 2, 6, 4), (1, 5, 7, 3)],
                       principled("blue", (0.3, 0.6, 0.9)), CUBE)
    g = np.stack(np.meshgrid(np.arange(40), np.arange(14), np.arange(15), indexing="ij"), -1).reshape(-1, 3) * 0.1
    g[:, :2] -= g[:, :2].mean(0)
    slab_mesh = bpy.data.meshes.new("slab")
    slab_mesh.from_pydata(g.tolist(), [], [])
    slab = bpy.data.objects.new("slab", slab_mesh)
    scene.collection.objects.link(slab)
    s = slab.sph
    s.is_particles, s.phase_attribute, s.support_radius = True, "", 0.26
    m = s.phases.add()
    m.value, m.emission, m.scattering, m.surface_opacity = 0, 0.0, 0.0, 0.0
    m.absorption = 3e-4                                # optical depth about 0.5 through the slab
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.rotation_euler = (0.0, SUN, 0.0)                # local -Z turned toward -x: SUN_DIR
    sun.data.energy, sun.data.angle = 3.0, 0.0
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("black")
    world.color = (0.0, 0.0, 0.0)
    if world.node_tree is not None:
        next(n for n in world.node_tree.nodes if n.type == "BACKGROUND").inputs["Color"].default_value = (0, 0, 0, 1)
    scene.world = world
    scene.render.resolution_x, scene.render.resolution_y = 48, 36
    scene.sph.preset, scene.sph.samples, scene.sph.use_shadows = "REFERENCE", 2, True
    scene.cycles.samples, scene.cycles.use_denoising, scene.cycles.max_bounces = 16, False, 0
    scene.cycles.use_adaptive_sampling, scene.cycles.device = False, "CPU"
    layer = scene.view_layers[0]
    layer.use_pass_z = layer.use_pass_object_index = True
    return {"plane": plane, "cube": cube, "slab": slab, "sun": sun}


def render(scene, tmp_path, name, engine="SPH_STOCHASTIC"):
    """{pass: pixels} of one render (multilayer EXR), row 0 at the bottom."""
    scene.render.engine = engine
    path = str(tmp_path / f"{name}.exr")
    render_multilayer_header(scene, path)
    scene.render.engine = "SPH_STOCHASTIC"
    layer = scene.view_layers[0].name
    out = {k.split(".", 1)[1]: v for k, v in read_exr_passes(path).items() if k.startswith(layer + ".")}
    if "Object Index" in out:                          # Blender 5's name of 4.x's IndexOB
        out["IndexOB"] = out.pop("Object Index")
    return out


def interior(index, value):
    """Pixels of object ``value`` whose 8 neighbours are too (no edge pixels, whose filters differ)."""
    inside = index == value
    core = inside.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            core[1:-1, 1:-1] &= inside[1 + dy:index.shape[0] - 1 + dy, 1 + dx:index.shape[1] - 1 + dx]
    core[[0, -1], :] = core[:, [0, -1]] = False
    return core


def test_plane_and_cube_equal_cycles(stage, scene, tmp_path):
    ortho_camera(scene, (5.0, 0.0, PLANE_Z), (-1.0, 1.0, -1.0), 2.5)
    cycles = render(scene, tmp_path, "cycles", "CYCLES")
    ours = render(scene, tmp_path, "ours")
    index = cycles["IndexOB"]
    for value, least in ((PLANE, 300), (CUBE, 40)):
        core = interior(index, value)
        assert core.sum() >= least
        for ch in range(3):
            want = cycles["Combined"][..., ch][core].mean()
            got = ours["Combined"][..., ch][core].mean()
            print(f"object {value} channel {ch}: engine {got:.4f}, Cycles {want:.4f}, {core.sum()} pixels")
            assert abs(got / want - 1) < 0.03, (value, ch, got, want)
    # the cube's shadow is on the plane in both (direct light only: black)
    shadow = interior(index, PLANE) & (cycles["Combined"][..., 0] < 1e-3)
    assert shadow.sum() >= 10 and ours["Combined"][..., 0][shadow].max() < 0.02


def test_an_object_that_casts_no_shadow_leaves_the_plane_lit_as_in_cycles(stage, scene, tmp_path):
    """The cube with Ray Visibility > Shadow off: where its shadow lay (with it on) the plane is
    lit in Cycles and in the engine alike; the cube itself still shows. A material's Backface
    Culling reaches the engine's material slot."""
    import sys
    from conftest import ADDON
    export = sys.modules[f"{ADDON}.render_engine.mesh_export"]
    ortho_camera(scene, (5.0, 0.0, PLANE_Z), (-1.0, 1.0, -1.0), 2.5)
    shadowed = render(scene, tmp_path, "shadowed", "CYCLES")
    index = shadowed["IndexOB"]
    spot = interior(index, PLANE) & (shadowed["Combined"][..., 0] < 1e-3)
    assert spot.sum() >= 10
    stage["cube"].visible_shadow = False
    cycles = render(scene, tmp_path, "cycles", "CYCLES")["Combined"]
    ours = render(scene, tmp_path, "ours")["Combined"]
    lit = 0.8 * 3.0 / math.pi * math.cos(SUN)
    assert abs(cycles[..., 0][spot].mean() / lit - 1) < 0.03
    assert abs(ours[..., 0][spot].mean() / cycles[..., 0][spot].mean() - 1) < 0.03
    cube = interior(index, CUBE)
    assert abs(ours[..., 2][cube].mean() / cycles[..., 2][cube].mean() - 1) < 0.03
    stage["cube"].data.materials[0].use_backface_culling = True
    mesh, materials, _ = export.export_meshes(bpy.context.evaluated_depsgraph_get())
    tris = mesh.vertices[mesh.triangles]
    cube_slots = np.unique(mesh.materials[np.isclose(tris[..., 0].mean(1), 5.0, atol=0.3)])
    plane_slots = np.unique(mesh.materials[np.abs(tris[..., 0]).max(1) > 9.9])
    assert [(materials[k].cull_backfaces, materials[k].casts_shadow) for k in cube_slots] == [(True, False)]
    assert [(materials[k].cull_backfaces, materials[k].casts_shadow) for k in plane_slots] == [(False, True)]



def test_a_lamp_that_casts_no_shadow_lights_the_plane_behind_the_cube_and_the_slab(stage, scene, tmp_path):
    """The sun with Cast Shadow off: neither the cube's nor the slab's shadow darkens the plane,
    in Cycles and in the engine alike (before, the engine kept both shadows)."""
    ortho_camera(scene, (5.0, 0.0, PLANE_Z), (-1.0, 1.0, -1.0), 2.5)
    shadowed = render(scene, tmp_path, "shadowed", "CYCLES")
    spot = interior(shadowed["IndexOB"], PLANE) & (shadowed["Combined"][..., 0] < 1e-3)
    assert spot.sum() >= 10
    stage["sun"].data.use_shadow = False
    cycles = render(scene, tmp_path, "cycles", "CYCLES")["Combined"]
    ours = render(scene, tmp_path, "ours")["Combined"]
    lit = 0.8 * 3.0 / math.pi * math.cos(SUN)
    assert abs(cycles[..., 0][spot].mean() / lit - 1) < 0.03
    assert abs(ours[..., 0][spot].mean() / cycles[..., 0][spot].mean() - 1) < 0.03
    ortho_camera(scene, (-2.6, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 0.3, "slab shadow")     # the slab's, off
    beside = render(scene, tmp_path, "beside")["Combined"][..., 0].mean()
    assert abs(beside / lit - 1) < 0.03


def test_a_mesh_without_a_material_shades_as_cycles_default_surface(stage, scene, tmp_path):
    """No material: Cycles' default surface, a diffuse grey of 0.8 (the object colour, white by
    default, made it 25 % brighter)."""
    ortho_camera(scene, (5.0, 0.0, PLANE_Z), (-1.0, 1.0, -1.0), 2.5)
    stage["cube"].data.materials.clear()
    stage["cube"].color = (1.0, 1.0, 1.0, 1.0)
    cycles = render(scene, tmp_path, "cycles", "CYCLES")
    ours = render(scene, tmp_path, "ours")["Combined"]
    cube = interior(cycles["IndexOB"], CUBE)
    assert cube.sum() >= 10
    assert abs(ours[..., 0][cube].mean() / cycles["Combined"][..., 0][cube].mean() - 1) < 0.03

@pytest.mark.parametrize("wiring", ["a Cycles output beside an active EEVEE one", "a Cycles output beside an All one",
                                    "a reroute", "a muted link", "a muted shader", "a muted mix shader"])
def test_the_cube_shades_with_the_surface_cycles_picks(stage, scene, tmp_path, wiring):
    """Blender's choice of Material Output (a Cycles one over an All one, never an EEVEE one),
    through reroutes, and no surface where the link or the shader is muted (black): the
    cube's colour is Cycles' own (it was the other output's, the viewport colour, or lit)."""
    ortho_camera(scene, (5.0, 0.0, PLANE_Z), (-1.0, 1.0, -1.0), 2.5)
    mat = stage["cube"].data.materials[0]
    mat.diffuse_color = (1.0, 0.0, 1.0, 1.0)                     # magenta: the viewport colour
    tree = mat.node_tree
    output = next(n for n in tree.nodes if n.type == "OUTPUT_MATERIAL")
    bsdf = output.inputs["Surface"].links[0].from_node
    if wiring.startswith("a Cycles output"):
        other = tree.nodes.new("ShaderNodeBsdfDiffuse")
        other.inputs["Color"].default_value = (0.0, 0.0, 1.0, 1.0)
        output.target = "EEVEE" if "EEVEE" in wiring else "ALL"
        cycles_out = tree.nodes.new("ShaderNodeOutputMaterial")
        cycles_out.target = "CYCLES"
        tree.links.new(other.outputs[0], cycles_out.inputs["Surface"])
        output.is_active_output = True
    elif wiring == "a reroute":
        reroute = tree.nodes.new("NodeReroute")
        tree.links.new(bsdf.outputs[0], reroute.inputs[0])
        tree.links.new(reroute.outputs[0], output.inputs["Surface"])
    elif wiring == "a muted link":
        output.inputs["Surface"].links[0].is_muted = True
    elif wiring == "a muted mix shader":                        # passes its first shader through
        mix, red = tree.nodes.new("ShaderNodeMixShader"), tree.nodes.new("ShaderNodeEmission")
        red.inputs["Color"].default_value = (1.0, 0.0, 0.0, 1.0)
        tree.links.new(bsdf.outputs[0], mix.inputs[1])
        tree.links.new(red.outputs[0], mix.inputs[2])
        tree.links.new(mix.outputs[0], output.inputs["Surface"])
        mix.mute = True
    else:
        bsdf.mute = True
    cycles = render(scene, tmp_path, "cycles", "CYCLES")
    ours = render(scene, tmp_path, "ours")["Combined"]
    cube = interior(cycles["IndexOB"], CUBE)
    assert cube.sum() >= 10
    expect, got = cycles["Combined"][..., :3][cube].mean(0), ours[..., :3][cube].mean(0)
    assert np.abs(got - expect).max() < 0.03 * max(expect.max(), 0.3), (expect, got)


def test_a_meshs_emission_is_in_the_emission_pass_as_in_cycles(stage, scene, tmp_path):
    """Cycles puts an emitting surface's own light in Emission: so does the engine (it was in
    SPH Surface), the light passes still adding up to Combined."""
    ortho_camera(scene, (5.0, 0.0, PLANE_Z), (-1.0, 1.0, -1.0), 2.5)
    bsdf = next(n for n in stage["cube"].data.materials[0].node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Emission Color"].default_value = (1.0, 0.2, 0.1, 1.0)
    bsdf.inputs["Emission Strength"].default_value = 2.0
    layer = scene.view_layers[0]
    layer.use_pass_emit, layer.sph.use_pass_surface = True, True
    emission = "Emission" if bpy.app.version >= (5, 0, 0) else "Emit"
    cycles = render(scene, tmp_path, "cycles", "CYCLES")
    ours = render(scene, tmp_path, "ours")
    cube = interior(cycles["IndexOB"], CUBE)
    assert cube.sum() >= 10
    assert np.allclose(cycles[emission][cube].mean(0), (2.0, 0.4, 0.2), atol=0.02)
    assert np.allclose(ours[emission][cube].mean(0), (2.0, 0.4, 0.2), atol=0.02)
    assert np.abs(ours[emission] + ours["SPH Surface"] - ours["Combined"][..., :3])[cube].max() < 1e-4


def see_through_set(scene, front, alpha: float, layers: int = 1):
    """``layers`` planes of material ``front`` (its Principled Alpha set) at y = 0, 0.1, ...
    before a red emitting wall at y = 2, seen along +y by an orthographic camera; the
    particles out of view (the engine draws meshes only with particles): the planes."""
    from conftest import particle_block
    particle_block(scene, offset=(50.0, 50.0, 50.0))
    next(n for n in front.node_tree.nodes if n.type == "BSDF_PRINCIPLED").inputs["Alpha"].default_value = alpha
    red = bpy.data.materials.new("red")
    if red.node_tree is None:
        red.use_nodes = True
    output = next(n for n in red.node_tree.nodes if n.type == "OUTPUT_MATERIAL")
    emission = red.node_tree.nodes.new("ShaderNodeEmission")
    emission.inputs["Color"].default_value = (1.0, 0.0, 0.0, 1.0)
    red.node_tree.links.new(emission.outputs[0], output.inputs["Surface"])
    square = lambda y: [(-1, y, -1), (1, y, -1), (1, y, 1), (-1, y, 1)]
    planes = [mesh_object(scene, f"front {k}", square(0.1 * k), [(0, 1, 2, 3)], front, 0) for k in range(layers)]
    mesh_object(scene, "wall", square(2.0), [(0, 1, 2, 3)], red, 0)
    ortho_camera(scene, (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 1.0)
    scene.render.resolution_x = scene.render.resolution_y = 16
    return planes


def test_an_opaque_wall_behind_eight_clear_surfaces_is_seen(scene, tmp_path):
    """A camera ray passes MESH_ALPHA_LAYERS surfaces of Alpha < 1, then stops at the next one
    whatever its alpha: eight clear (Alpha 0) planes in front of a red emitting wall show the
    wall (the world showed through it)."""
    see_through_set(scene, principled("clear", (0.0, 0.0, 0.0)), 0.0, layers=8)
    scene.world = scene.world or bpy.data.worlds.new("world")
    scene.world.color = (0.0, 0.3, 0.0)
    if scene.world.node_tree is not None:
        scene.world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.0, 0.3, 0.0, 1.0)
    image = render(scene, tmp_path, "wall")["Combined"]
    assert np.allclose(image[6:10, 6:10, :3], (1.0, 0.0, 0.0), atol=1e-3)


def test_a_holdout_of_alpha_below_one_cuts_that_share_of_what_lies_behind(scene, tmp_path):
    """A holdout plane of Alpha 0.3 before a red emitting wall: 70 % of the wall shows, as in
    Cycles (the holdout cut all of it)."""
    (veil,) = see_through_set(scene, principled("veil", (0.5, 0.5, 0.5)), 0.3)
    veil.is_holdout = True
    scene.render.film_transparent = True
    scene.sph.preset, scene.sph.samples = "REFERENCE", 64
    image = render(scene, tmp_path, "veil")["Combined"]
    assert image[..., 0].mean() == pytest.approx(0.7, abs=0.05)


def test_a_normal_map_on_a_mesh_is_said_to_be_ignored(scene):
    mat = principled("bumpy", (0.5, 0.5, 0.5))
    tree = mat.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    tree.links.new(tree.nodes.new("ShaderNodeNormalMap").outputs[0], bsdf.inputs["Normal"])
    warnings = []
    sys.modules[ADDON + ".render_engine.mesh_export"].mesh_material(mat, False, warnings)
    assert any("Normal input (a normal or bump map) is ignored" in w for w in warnings), warnings


def test_plane_through_the_slab_and_in_its_shadow(stage, scene, tmp_path):
    """Through the slab at x = 1.5 (its sun path passes beside it); in its shadow at x = -2.6
    (beside it, its sun path crossing the whole slab)."""
    results = {}
    for name, x in (("through", 1.5), ("shadow", -2.6)):
        ortho_camera(scene, (x, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 0.3, name)
        cycles = render(scene, tmp_path, f"{name}_cycles", "CYCLES")["Combined"]
        ours = render(scene, tmp_path, name)
        results[name] = (ours, cycles)
    # the slab alone, film transparent: its transmittance 1 - alpha
    stage["plane"].hide_render = stage["cube"].hide_render = True
    scene.render.film_transparent = True
    ortho_camera(scene, (1.5, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 0.3, "alone")
    through_t = 1 - render(scene, tmp_path, "alone")["Combined"][..., 3]
    start = np.array([-2.6, 0.0, PLANE_Z])
    centre = start - ((0.0 - PLANE_Z) + 0.7) / -SUN_DIR[2] * SUN_DIR       # the slab's mid-plane on the path
    ortho_camera(scene, tuple(centre), tuple(SUN_DIR), 0.3, "along")
    path_t = 1 - render(scene, tmp_path, "along")["Combined"][..., 3].mean()

    ours, cycles = results["through"]
    assert 0.4 < through_t.mean() < 0.9
    ratio = ours["Combined"][..., 0].mean() / (through_t * cycles[..., 0]).mean()
    print(f"through the slab: engine / (T x Cycles) = {ratio:.4f}, T = {through_t.mean():.4f}")
    assert abs(ratio - 1) < 0.03, ratio
    ours, cycles = results["shadow"]
    assert 0.1 < path_t < 0.8
    ratio = ours["Combined"][..., 0].mean() / (path_t * cycles[..., 0].mean())
    print(f"slab shadow: engine / (T_path x Cycles) = {ratio:.4f}, T_path = {path_t:.4f}")
    assert abs(ratio - 1) < 0.02, ratio


def test_depth_at_mesh_pixels_is_the_distance_and_holdout_leaves_alpha_zero(stage, scene, tmp_path):
    ortho_camera(scene, (4.0, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 3.0)       # the plane and the cube's top
    passes = render(scene, tmp_path, "depth")
    index = render(scene, tmp_path, "index", "CYCLES")["IndexOB"]
    plane, cube = interior(index, PLANE), interior(index, CUBE)
    assert plane.sum() > 300 and cube.sum() > 10
    np.testing.assert_allclose(passes["Depth"][plane], 10.0, atol=1e-3)
    np.testing.assert_allclose(passes["Depth"][cube], 10.0 - 0.5, atol=1e-3)
    # holdout: the plane cuts a hole; through the slab the volume in front stays
    scene.render.film_transparent = True
    stage["plane"].is_holdout = True
    held = render(scene, tmp_path, "holdout")["Combined"]
    assert np.all(held[..., 3][plane] == 0) and np.all(held[..., :3][plane] == 0)
    assert held[..., 3][cube].min() == 1
    ortho_camera(scene, (1.5, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 0.3, "through")
    through = render(scene, tmp_path, "through_holdout")["Combined"][..., 3]
    stage["plane"].hide_render = stage["cube"].hide_render = True
    alone = render(scene, tmp_path, "alone")["Combined"][..., 3]
    assert 0.1 < alone.mean() < 0.6
    np.testing.assert_allclose(through, alone, atol=1e-5)


def test_modifiers_instances_and_hidden_objects_reach_the_meshes(stage, scene, tmp_path):
    """Export alone (no render): a Subdivision modifier's triangles, a linked duplicate's
    transform, a hidden object left out, a mirrored instance's normals still facing out."""
    import sys
    from conftest import ADDON
    export = sys.modules[f"{ADDON}.render_engine.mesh_export"]
    depsgraph = bpy.context.evaluated_depsgraph_get()
    base, _, _ = export.export_meshes(depsgraph)
    assert len(base) == 2 + 12                                  # plane (a quad) + cube
    cube = stage["cube"]
    cube.modifiers.new("subsurf", "SUBSURF").levels = 1
    twin = bpy.data.objects.new("twin", cube.data)
    twin.location, twin.scale = (0.0, 3.0, 0.0), (-1.0, 1.0, 1.0)
    scene.collection.objects.link(twin)
    stage["plane"].hide_render = True
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    mesh, materials, warnings = export.export_meshes(depsgraph)
    assert len(mesh) == 48 + 12 and not warnings                # 24 quads of the subdivided cube, the twin's 12
    assert len(materials) == 1 and np.allclose(materials[0].albedo, (0.3, 0.6, 0.9))
    tris = mesh.vertices[mesh.triangles]
    twin = tris[..., 1].mean(1) > 1.5
    assert twin.sum() == 12
    assert np.allclose(tris[twin][..., 1].mean(), 3.0, atol=1e-5) and np.allclose(tris[twin][..., 0].mean(), -5.0, atol=1e-5)
    # front (e1 x e2) and the corner normals agree on every triangle, mirrored or not
    front = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    corner = mesh.normals[mesh.triangles[:, 0]]
    assert np.all(np.einsum("ij,ij->i", front, corner) > 0)


def test_the_tree_is_rebuilt_only_when_the_meshes_change(stage, scene, tmp_path):
    import sys
    from conftest import ADDON
    final = sys.modules[f"{ADDON}.render_engine.final"]
    ortho_camera(scene, (5.0, 0.0, PLANE_Z), (-1.0, 1.0, -1.0), 2.5)
    first = render(scene, tmp_path, "first")["Combined"]
    assert final.last_render_stats["mesh_triangles"] == 2 + 12
    stage["sun"].data.energy = 6.0                              # a lamp edit: the same meshes
    lamp = render(scene, tmp_path, "lamp")["Combined"]
    assert final.last_render_stats["mesh_rebuilt"] is False
    assert final.last_render_stats["mesh_export_reused"] is True    # not read again either
    assert final.last_render_stats["mesh_program_built"] is False   # the build's program compiles once
    np.testing.assert_allclose(lamp[..., :3], 2 * first[..., :3], rtol=1e-5, atol=1e-7)
    stage["cube"].location.x += 0.3                             # a moved object: a new tree
    render(scene, tmp_path, "moved")
    assert final.last_render_stats["mesh_rebuilt"] is True
    assert final.last_render_stats["mesh_export_reused"] is False
    stage["cube"].data.vertices[0].co.z += 0.1                   # edited in place: a new tree
    stage["cube"].data.update()
    render(scene, tmp_path, "edited")
    assert final.last_render_stats["mesh_rebuilt"] is True


def test_an_unchanged_scene_reuses_its_export_and_any_edit_reads_the_meshes_again(stage, scene):
    """export_meshes with the last export's cache: an unchanged scene returns the same MeshSet
    (no re-read, no hash); after each edit (a vertex moved in place, a face made flat, a face's
    material, a quad's triangulation, an object moved, an object added) the export equals an
    export without any cache, array for array."""
    import sys
    from conftest import ADDON
    export = sys.modules[f"{ADDON}.render_engine.mesh_export"]
    cache = export.ExportCache()
    cube = stage["cube"]
    cube.data.materials.append(principled("red", (0.9, 0.1, 0.1)))

    def check(expect_reused):
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        last = cache.mesh_set
        got, slots, _ = export.export_meshes(depsgraph, cache)
        want, want_slots, _ = export.export_meshes(depsgraph)
        assert (got is last) is expect_reused
        for a, b in zip((got.vertices, got.triangles, got.materials, got.normals, got.smooth),
                        (want.vertices, want.triangles, want.materials, want.normals, want.smooth)):
            assert np.array_equal(a, b)
        assert slots == want_slots
        return got

    check(False)
    check(True)
    stage["sun"].data.energy = 6.0                              # not a mesh edit
    check(True)
    cube.data.vertices[0].co.z += 0.1                            # in place: the same mesh data
    cube.data.update()
    check(False)
    check(True)
    cube.data.polygons[1].use_smooth = True
    cube.data.update()
    check(False)
    cube.data.polygons[2].material_index = 1
    cube.data.update()
    got = check(False)
    assert len(np.unique(got.materials)) == 3                   # the plane's grey, the cube's blue and red
    # a bent quad and back: positions that differ from the cached ones read the corners again
    plane = stage["plane"].data
    v = plane.vertices[0].co.copy()
    plane.vertices[0].co.z += 1.0
    plane.update()
    check(False)
    plane.vertices[0].co = v
    plane.update()
    check(False)
    cube.location.x += 0.3
    check(False)
    twin = bpy.data.objects.new("twin", cube.data)
    scene.collection.objects.link(twin)
    assert len(check(False)) == 2 + 12 + 12
    check(True)


def test_the_rendered_viewport_draws_the_meshes(stage, scene):
    """The viewport session's image over the lit plane (no particle in view) is Lambert's."""
    import sys
    from conftest import ADDON
    engine = sys.modules[ADDON].render_engine
    viewport = sys.modules[f"{ADDON}.render_engine.viewport"]
    scene_export = sys.modules[f"{ADDON}.render_engine.scene_export"]
    ortho_camera(scene, (3.0, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 0.5)
    renderer = engine.get_renderer(None)
    session = viewport.ViewportSession()
    session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
    assert session.error is None and session.meshes is not None
    settings = engine.render_settings(scene)
    settings.samples, settings.use_adaptive_sampling = 1, False
    cam = scene_export.export_camera(scene, scene.camera)
    for _ in range(50):
        image = session.frame(renderer, settings, cam, 16, 12, key="top")
        if session.converged:
            break
    assert session.converged
    np.testing.assert_allclose(image[..., 0], 0.8 * 3.0 / math.pi * math.cos(SUN), rtol=1e-3)
    session.release()


def public_vtk():
    """The public SPlisHSPlasH run's vtk/ folder (tools/public_data.py says where it lies)."""
    from public_data import public_set
    return public_set() / "vtk"


def _water_look_change(scene, tmp_path, fluid, name):
    """Mean change of the render's colour when the water's emission goes from 0 to 50."""
    row = fluid.sph.phases[0]
    looks = []
    for emission in (0.0, 50.0):
        row.emission = emission
        looks.append(render(scene, tmp_path, f"{name}{emission}")["Combined"])
    return np.abs(looks[1] - looks[0])[..., :3].mean(), looks


def _import_public_run(scene):
    import sys
    from conftest import ADDON
    importer = sys.modules[f"{ADDON}.operators.import_particles"]
    fluid, container, obstacle = importer.import_particles(bpy.context, [str(public_vtk().parent)], set_up_scene=True)
    assert fluid.sph.is_particles and not container.sph.is_particles and len(container.data.polygons) == 12
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    # every pixel traced: one pass's screen sampling (a lattice of 8 px) can miss a 32 x 24
    # frame's water altogether, as its corner rays fall
    scene.sph.preset, scene.sph.samples = "FAST", 1
    scene.sph.preset = "CUSTOM"
    scene.sph.screen_tolerance = 0.0
    return fluid, container, obstacle


def test_solver_boundaries_render_and_hide_the_water_behind_them(scene, tmp_path):
    """The public run's folder imports the fluid with its container (rb_data_0, closed: 8 points,
    12 triangles) and obstacle (tests/blender/test_solver_meshes.py checks the import); with the
    container's Backface Culling turned off, from outside the closed container hides the water:
    a change of the water's look changes the render of the boxed scene by less than 5 % of what
    it changes with the container hidden (what still changes is the kernels' fringe of the
    particles at the walls, which reaches 0.1 outside them)."""
    fluid, container, obstacle = _import_public_run(scene)
    container.active_material.use_backface_culling = False
    change = {}
    for boxed in (True, False):
        container.hide_render = not boxed
        change[boxed], looks = _water_look_change(scene, tmp_path, fluid, f"{boxed}")
        if boxed:
            assert looks[0][..., :3].max() > 0.01            # the lit container
    print(f"water look change: boxed {change[True]:.5f}, open {change[False]:.5f}")
    assert change[False] > 0.01 and change[True] < 0.05 * change[False]


def test_the_imported_container_is_a_cutaway_that_shows_the_water(scene, tmp_path):
    """Imported with the defaults, the container (mapInvert) culls its near walls and casts no
    shadow: the camera sees the water in front of the far walls, so a change of the water's look
    changes the render by more than half of what it changes with the container hidden; the far
    walls still show (the pixels where the water is dark are not all black)."""
    fluid, container, obstacle = _import_public_run(scene)
    boxed, cutaway = _water_look_change(scene, tmp_path, fluid, "cutaway")
    shadowing = {}
    fluid.sph.phases[0].emission = 0.0
    for casts in (True, False):
        container.visible_shadow = casts
        shadowing[casts] = render(scene, tmp_path, f"shadow{casts}")["Combined"]
    container.hide_render = True
    open_, bare = _water_look_change(scene, tmp_path, fluid, "open")
    water = np.abs(bare[1] - bare[0])[..., :3].mean(-1) > 0.05
    lit = {k: v[..., :3][water].mean() for k, v in shadowing.items()}
    print(f"water look change: cutaway {boxed:.5f}, open {open_:.5f}; water {water.sum()} px, "
          f"lid casting {lit[True]:.4f}, not {lit[False]:.4f}, open {bare[0][..., :3][water].mean():.4f}")
    assert open_ > 0.01 and boxed > 0.5 * open_
    assert cutaway[0][..., :3].max() > 0.01
    # behind the water the far walls and floor are lit: the lid, with the default Shadow
    # visibility off, leaves them in the sun; with it on, its shadow darkens them
    assert water.sum() >= 20 and lit[False] > 1.4 * lit[True]     # every pixel traced: 1.65x


def test_cycles_mesh_compositing_equals_cycles_where_no_particle_is_in_front(stage, scene, tmp_path):
    """Add Cycles Mesh Compositing: the composite is Cycles' own render of the meshes where
    nothing is in front, and T x Cycles through the absorbing slab (its premultiplied volume
    adds no light)."""
    from conftest import read_exr, render_to_exr
    ortho_camera(scene, (1.5, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 2.0)   # the slab's edge over the plane
    assert bpy.ops.sph.add_cycles_mesh_compositing() == {"FINISHED"}
    other = bpy.data.scenes[f"{scene.name} (Cycles meshes)"]
    assert other.render.engine == "CYCLES" and scene.sph.use_mesh_holdout and scene.render.film_transparent
    other.cycles.samples, other.cycles.use_denoising, other.cycles.max_bounces = 16, False, 0
    other.cycles.use_adaptive_sampling = False
    composite = render_to_exr(scene, str(tmp_path / "composite.exr"))
    alone = render(scene, tmp_path, "particles")["Combined"]      # the engine's layer, meshes held out
    other.render.image_settings.file_format, other.render.image_settings.color_depth = "OPEN_EXR", "32"
    other.render.filepath = str(tmp_path / "cycles.exr")
    bpy.ops.render.render(write_still=True, scene=other.name)
    cycles = read_exr(str(tmp_path / "cycles.exr"))
    clear = alone[..., 3] == 0
    assert clear.sum() > 100 and (~clear).sum() > 100
    np.testing.assert_allclose(composite[clear], cycles[clear], atol=1e-5)
    veiled = alone[..., 3] > 0.2
    np.testing.assert_allclose(composite[veiled][:, :3], ((1 - alone[..., 3:]) * cycles[..., :3])[veiled], atol=1e-4)


def test_the_cycles_mesh_scene_follows_meshes_and_the_camera_changed_after_the_set_up(stage, scene, tmp_path):
    """After Add Cycles Mesh Compositing, a mesh added to the scene, one taken out of it and
    another active camera show in the Cycles half at the next render (the Cycles scene is
    brought in step as the render starts): the composite is Cycles' render of what the scene
    holds now, from its camera, where no particle is in front; before, the added mesh was held
    out here and missing there (a hole) and the meshes came from the old camera."""
    from conftest import read_exr, render_to_exr
    ortho_camera(scene, (1.5, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 2.0)
    assert bpy.ops.sph.add_cycles_mesh_compositing() == {"FINISHED"}
    other = bpy.data.scenes[f"{scene.name} (Cycles meshes)"]
    other.cycles.samples, other.cycles.use_denoising, other.cycles.max_bounces = 16, False, 0
    other.cycles.use_adaptive_sampling = False
    c, r = np.array([2.2, 0.0, PLANE_Z + 0.2]), 0.2
    corners = [tuple(c + r * np.array([x, y, z])) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    added = mesh_object(scene, "added", corners, [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6),
                                                   (0, 2, 6, 4), (1, 5, 7, 3)], principled("red", (0.9, 0.1, 0.1)), 0)
    scene.collection.objects.unlink(stage["cube"])
    ortho_camera(scene, (1.8, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 2.0, name="moved")
    composite = render_to_exr(scene, str(tmp_path / "composite.exr"))
    assert other.camera == scene.camera and added.name in other.objects and stage["cube"].name not in other.objects
    alone = render(scene, tmp_path, "particles")["Combined"]
    other.render.image_settings.file_format, other.render.image_settings.color_depth = "OPEN_EXR", "32"
    other.render.filepath = str(tmp_path / "cycles.exr")
    bpy.ops.render.render(write_still=True, scene=other.name)
    cycles = read_exr(str(tmp_path / "cycles.exr"))
    clear = alone[..., 3] == 0
    red = clear & (cycles[..., 0] > 2 * cycles[..., 1] + 0.02)        # the added cube, lit
    assert red.sum() > 20
    np.testing.assert_allclose(composite[clear], cycles[clear], atol=1e-5)


def test_what_a_user_put_into_the_cycles_mesh_scene_survives_its_renders(stage, scene, tmp_path):
    """Only what Add Cycles Mesh Compositing linked is unlinked again when the scene no longer
    holds it: a lamp and a collection the user put into the Cycles scene alone stay (unlinked,
    they had no user left and were lost on saving); a point-cloud particle object added later
    is not linked (Cycles would draw its points)."""
    from conftest import render_to_exr
    ortho_camera(scene, (1.5, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 2.0)
    assert bpy.ops.sph.add_cycles_mesh_compositing() == {"FINISHED"}
    other = bpy.data.scenes[f"{scene.name} (Cycles meshes)"]
    other.cycles.samples = 1
    lamp = bpy.data.objects.new("Cycles lamp", bpy.data.lights.new("Cycles lamp", "AREA"))
    other.collection.objects.link(lamp)
    dressing = bpy.data.collections.new("Cycles dressing")
    other.collection.children.link(dressing)
    cloud = bpy.data.objects.new("cloud", bpy.data.pointclouds.new("cloud"))
    cloud.sph.is_particles = True
    scene.collection.objects.link(cloud)
    scene.collection.objects.unlink(stage["cube"])
    with pytest.raises(RuntimeError, match="'cloud' has no vertices"):    # linked or not as the render starts
        render_to_exr(scene, str(tmp_path / "composite.exr"))
    assert lamp.name in other.objects and dressing.name in other.collection.children
    assert cloud.name not in other.objects and stage["cube"].name not in other.objects


def test_a_point_lamp_lights_the_meshes_as_in_cycles(stage, scene, tmp_path):
    """A Point lamp of 100 W half a unit over the cube's top (the sun off): the top reads as in
    Cycles (its inverse-square falloff and Blender's Watt convention)."""
    stage["sun"].data.energy = 0.0
    lamp = bpy.data.objects.new("point", bpy.data.lights.new("point", "POINT"))
    lamp.location = (5.0, 0.0, PLANE_Z + 1.0)
    lamp.data.energy, lamp.data.shadow_soft_size = 100.0, 0.0
    scene.collection.objects.link(lamp)
    ortho_camera(scene, (5.0, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 0.3)          # inside the cube's top
    cycles = render(scene, tmp_path, "cycles", "CYCLES")["Combined"]
    ours = render(scene, tmp_path, "ours")["Combined"]
    for ch in range(3):
        ratio = ours[..., ch].mean() / cycles[..., ch].mean()
        assert abs(ratio - 1) < 0.03, (ch, ratio)
    # under the lamp Lambert's albedo x P / (4 pi r^2) / pi, in both
    assert abs(cycles[..., 0].max() / (0.3 * 100 / (4 * math.pi * 0.25) / math.pi) - 1) < 0.02


@pytest.mark.parametrize("blend", [0.0, 0.4])
def test_a_spot_lamps_cone_lights_the_plane_as_in_cycles(stage, scene, tmp_path, blend):
    """A Spot of 200 W two units over the plane, tilted, its 50-degree cone's edge on the plane
    (sharp, and with Blend 0.4): the lit disc, its soft edge and the dark outside read as in
    Cycles, pixel by pixel."""
    from mathutils import Euler
    stage["sun"].data.energy = 0.0
    lamp = bpy.data.objects.new("spot", bpy.data.lights.new("spot", "SPOT"))
    lamp.location = (-5.0, 0.0, PLANE_Z + 2.0)
    lamp.rotation_euler = Euler((0.0, math.radians(15), 0.0))
    lamp.data.energy, lamp.data.shadow_soft_size = 200.0, 0.0
    lamp.data.spot_size, lamp.data.spot_blend = math.radians(50), blend
    scene.collection.objects.link(lamp)
    ortho_camera(scene, (-5.5, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 3.2)
    scene.sph.samples = 16                                        # the edge pixels' filters converged
    cycles = render(scene, tmp_path, "cycles", "CYCLES")["Combined"][..., 0]
    ours = render(scene, tmp_path, "ours")["Combined"][..., 0]
    peak = cycles.max()
    lit, dark = cycles > 0.5 * peak, cycles < 1e-4
    for _ in range(2):       # dark beyond the pixel filter's reach (1.5 px) of any light Cycles' 16 samples found
        padded = np.pad(dark, 1, constant_values=True)
        dark = dark & padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
    assert lit.mean() > 0.2 and dark.mean() > 0.1                 # the cone's edge in view
    error = np.abs(ours - cycles) / peak
    print(f"spot, blend {blend}: max error {error.max():.3f} of the peak, mean {error.mean():.4f}")
    assert abs(ours[lit].mean() / cycles[lit].mean() - 1) < 0.02
    assert error.mean() < 0.01 and ours[dark].max() < 0.02 * peak
    assert abs((ours > 0.5 * peak).sum() / lit.sum() - 1) < 0.03  # the edge where Cycles has it
    if blend > 0.0:                                               # (a sharp one differs by the filters' noise)
        assert error.max() < 0.06


@pytest.mark.parametrize("shape", ["RECTANGLE", "DISK"])
def test_an_area_lamp_lights_the_plane_and_softens_the_cubes_shadow_as_in_cycles(stage, scene, tmp_path, shape):
    """An Area lamp of 300 W 1.5 units over the plane beside the cube, tilted toward it (a
    1.2 x 0.6 rectangle turned about z, or a disc stretched by its object's scale into an
    ellipse): the plane's light and the cube's penumbra read as in Cycles, pixel by pixel
    (the engine's average of its sampled points against Cycles' own)."""
    from mathutils import Euler
    stage["sun"].data.energy = 0.0
    lamp = bpy.data.objects.new("panel", bpy.data.lights.new("panel", "AREA"))
    lamp.location = (4.2, 0.3, PLANE_Z + 1.5)
    lamp.rotation_euler = Euler((math.radians(10), math.radians(-25), math.radians(30)))
    lamp.data.energy, lamp.data.shape = 300.0, shape
    lamp.data.size, lamp.data.size_y = 1.2, 0.6
    if shape == "DISK":
        lamp.data.size, lamp.scale = 0.8, (1.5, 1.0, 1.0)
    scene.collection.objects.link(lamp)
    ortho_camera(scene, (5.3, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 3.0)
    scene.sph.samples, scene.cycles.samples = 128, 512
    cycles_all = render(scene, tmp_path, "cycles", "CYCLES")
    cycles, index = cycles_all["Combined"][..., 0], cycles_all["IndexOB"]
    ours = render(scene, tmp_path, "ours")["Combined"][..., 0]
    plane = interior(index, PLANE)
    peak = cycles[plane].max()
    stage["cube"].visible_shadow = False
    unshadowed = render(scene, tmp_path, "unshadowed", "CYCLES")["Combined"][..., 0]
    penumbra = plane & (cycles > 0.05 * unshadowed) & (cycles < 0.9 * unshadowed)   # the cube's soft shadow
    error = rms_error(ours / peak, cycles / peak, plane)
    print(f"area {shape}: plane mean ratio {ours[plane].mean() / cycles[plane].mean():.4f}, RMSE {error:.4f} of "
          f"the peak over {plane.sum()} pixels; penumbra {penumbra.sum()} pixels, ratio "
          f"{ours[penumbra].mean() / cycles[penumbra].mean():.4f}")
    assert plane.sum() > 800 and penumbra.sum() > 50
    assert abs(ours[plane].mean() / cycles[plane].mean() - 1) < 0.02
    assert abs(ours[penumbra].mean() / cycles[penumbra].mean() - 1) < 0.03
    assert error < 0.03


@pytest.mark.parametrize("spread", [40.0, 100.0])
def test_an_area_lamps_spread_narrows_its_light_as_in_cycles(stage, scene, tmp_path, spread):
    """A 0.4-wide square Area lamp of 100 W 1.2 units over the plane, tilted 20 degrees, its
    Spread 40 or 100 degrees: the lit patch (the soft-box grid's cone) and its falloff read as
    in Cycles, pixel by pixel, and far less of the plane is lit than without the Spread."""
    from mathutils import Euler
    stage["sun"].data.energy = 0.0
    stage["cube"].hide_render = True
    lamp = bpy.data.objects.new("panel", bpy.data.lights.new("panel", "AREA"))
    lamp.location = (5.0, 0.0, PLANE_Z + 1.2)
    lamp.rotation_euler = Euler((0.0, math.radians(20), 0.0))
    lamp.data.energy, lamp.data.size, lamp.data.spread = 100.0, 0.4, math.radians(spread)
    scene.collection.objects.link(lamp)
    ortho_camera(scene, (5.2, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 3.0)
    scene.sph.samples, scene.cycles.samples = 64, 256
    cycles = render(scene, tmp_path, "cycles", "CYCLES")["Combined"][..., 0]
    ours = render(scene, tmp_path, "ours")["Combined"][..., 0]
    lamp.data.spread = math.pi
    wide = render(scene, tmp_path, "wide", "CYCLES")["Combined"][..., 0]
    peak = cycles.max()
    error = rms_error(ours / peak, cycles / peak)
    lit = cycles > 0.05 * peak
    wide_lit = wide > 0.05 * wide.max()
    print(f"spread {spread:g}: mean ratio {ours.mean() / cycles.mean():.4f}, RMSE {error:.4f} of the peak; lit "
          f"{lit.mean():.1%} of the view (without the Spread {wide_lit.mean():.1%})")
    assert 0.05 < lit.mean() < 0.8 * wide_lit.mean()
    assert abs(ours.mean() / cycles.mean() - 1) < 0.02
    assert error < 0.02


@pytest.mark.parametrize("lamp_kind", ["SUN", "POINT"])
def test_a_lamps_size_softens_the_cubes_shadow_as_in_cycles(stage, scene, tmp_path, lamp_kind):
    """The Sun with an Angle of 12 degrees, or a Point lamp of Radius 0.25 beside the cube:
    the cube's penumbra on the plane reads as in Cycles (the engine's shadow rays toward
    sampled points of the lamp, its light from the lamp's centre: measured 3.5 % and 2.5 %
    darker in the penumbra). With hard shadows (before) the plane's RMSE was 0.085 and 0.026
    of the peak."""
    if lamp_kind == "SUN":
        stage["sun"].data.angle = math.radians(12.0)
    else:
        stage["sun"].data.energy = 0.0
        lamp = bpy.data.objects.new("bulb", bpy.data.lights.new("bulb", "POINT"))
        lamp.location = (6.0, 0.4, PLANE_Z + 1.2)
        lamp.data.energy, lamp.data.shadow_soft_size = 150.0, 0.25
        scene.collection.objects.link(lamp)
    ortho_camera(scene, (4.6, 0.0, PLANE_Z), (0.0, 0.0, -1.0), 2.4)
    scene.sph.samples, scene.cycles.samples = 128, 512
    cycles_all = render(scene, tmp_path, "cycles", "CYCLES")
    cycles, plane = cycles_all["Combined"][..., 0], interior(cycles_all["IndexOB"], PLANE)
    ours = render(scene, tmp_path, "ours")["Combined"][..., 0]
    stage["cube"].visible_shadow = False
    unshadowed = render(scene, tmp_path, "unshadowed", "CYCLES")["Combined"][..., 0]
    penumbra = plane & (cycles > 0.05 * unshadowed) & (cycles < 0.9 * unshadowed)
    peak = cycles[plane].max()
    error = rms_error(ours / peak, cycles / peak, plane)
    print(f"{lamp_kind} of a size: penumbra {penumbra.sum()} pixels, ratio {ours[penumbra].mean() / cycles[penumbra].mean():.4f}; "
          f"plane RMSE {error:.4f} of the peak, mean ratio {ours[plane].mean() / cycles[plane].mean():.4f}")
    assert penumbra.sum() > 40
    assert abs(ours[penumbra].mean() / cycles[penumbra].mean() - 1) < 0.05    # visibility x centre light
    # Cycles' sphere of Radius 0.25 gives this plane 2.4 % less light than its point (radius 0)
    # does, shadows or not (measured); the engine's lamp of a size lights as its point
    assert abs(ours[plane].mean() / cycles[plane].mean() - 1) < (0.01 if lamp_kind == "SUN" else 0.035)
    assert error < 0.02


def grey_world_only(scene, stage):
    """No sun, a world of grey 0.25 (its colour and its Background node, which Cycles uses),
    Cycles at 64 samples: the world alone lights the meshes. No particle shadows: the slab,
    whose vertices Cycles does not draw, would shade the sky of the plane beside it."""
    stage["sun"].data.energy = 0.0
    scene.sph.use_shadows = False
    world = scene.world
    world.color = (0.25, 0.25, 0.25)
    if world.node_tree is not None:
        next(n for n in world.node_tree.nodes if n.type == "BACKGROUND").inputs["Color"].default_value = (0.25, 0.25, 0.25, 1)
    scene.cycles.samples = 64


def test_the_world_lights_an_open_plane_as_in_cycles(stage, scene, tmp_path):
    """A grey world and no sun: a plane that sees sky but for a cube far off reads albedo x the world's radiance,
    in the engine (its ambient term) and in Cycles (the sky's light over the hemisphere)."""
    grey_world_only(scene, stage)
    ortho_camera(scene, (8.0, 5.0, PLANE_Z), (0.0, 0.0, -1.0), 0.5)       # far from the cube and the slab
    cycles = render(scene, tmp_path, "cycles", "CYCLES")["Combined"][..., 0].mean()
    ours = render(scene, tmp_path, "ours")["Combined"][..., 0]
    # the world's light is exact where its sampled direction meets nothing (the control
    # variate, render.cl mesh_world_light): every pixel but the few whose direction met the cube
    # six units off, near the horizon (measured 1 of 1728)
    exact = np.isclose(ours, 0.8 * 0.25, rtol=1e-4)
    assert exact.mean() > 0.99, exact.mean()
    assert abs(ours.mean() / cycles - 1) < 0.03, cycles


def test_collection_instances_and_collection_holdout_reach_the_meshes(stage, scene):
    """An instance of a collection holding the cube shows it again at the instancer's place;
    a collection set to Holdout in the view layer makes its objects' material a holdout, not
    that of their instance by an instancer outside it (Cycles takes the instancer's flags:
    test_ray_visibility.py compares the images)."""
    import sys
    from conftest import ADDON
    export = sys.modules[f"{ADDON}.render_engine.mesh_export"]
    cube = stage["cube"]
    group = bpy.data.collections.new("group")
    scene.collection.children.link(group)
    scene.collection.objects.unlink(cube)
    group.objects.link(cube)
    instancer = bpy.data.objects.new("instancer", None)
    instancer.instance_type, instancer.instance_collection = "COLLECTION", group
    instancer.location = (0.0, 10.0, 0.0)
    scene.collection.objects.link(instancer)
    mesh, materials, _ = export.export_meshes(bpy.context.evaluated_depsgraph_get())
    tris = mesh.vertices[mesh.triangles]
    assert len(mesh) == 2 + 12 + 12
    assert np.isclose(tris[..., 1].max(), 10.25, atol=1e-5)     # the instance, 10 along y
    layer = scene.view_layers[0].layer_collection.children["group"]
    layer.holdout = True
    mesh, materials, _ = export.export_meshes(bpy.context.evaluated_depsgraph_get())
    cubes = np.isclose(tris[..., 0].mean(1), 5.0, atol=0.3)
    cube_slots = np.unique(mesh.materials[cubes & (tris[..., 1].mean(1) < 5.0)])
    instance_slots = np.unique(mesh.materials[cubes & (tris[..., 1].mean(1) > 5.0)])
    plane_slots = np.unique(mesh.materials[np.abs(tris[..., 0]).max(1) > 9.9])
    assert {materials[k].holdout for k in cube_slots} == {True}
    assert {materials[k].holdout for k in np.concatenate([instance_slots, plane_slots])} == {False}


def test_the_fast_attribute_reads_equal_the_loop_triangles(scene):
    """_local_arrays reads corners, materials and smooth flags through the built-in attributes:
    the same values as the loop triangles' properties, on a mesh of mixed smooth and flat faces
    and two material slots, with and without the attributes."""
    import sys
    from conftest import ADDON
    export = sys.modules[f"{ADDON}.render_engine.mesh_export"]
    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6)
    obj = bpy.context.object
    mesh = obj.data
    for k, poly in enumerate(mesh.polygons):
        poly.use_smooth = k % 3 != 0
        poly.material_index = k % 2
    for variant in ("attributes", "defaults", "triangles only"):
        if variant == "defaults":                       # no material_index, no sharp_face
            for name in ("material_index", "sharp_face"):
                if name in mesh.attributes:
                    mesh.attributes.remove(mesh.attributes[name])
        if variant == "triangles only":                 # the corners are not read: each face's own
            import bmesh
            bm = bmesh.new()
            bm.from_mesh(mesh)
            bmesh.ops.triangulate(bm, faces=bm.faces[:], quad_method="BEAUTY")
            bm.to_mesh(mesh)
            bm.free()
            mesh.update()
            assert len(mesh.polygons) == len(mesh.loops) // 3 > 40
        (pos, corner_vert, normals, tris, mat, smooth, _), _ = export._local_arrays(mesh)
        mesh.calc_loop_triangles()
        n = len(mesh.loop_triangles)
        want = {name: np.empty(n * w, dtype) for name, w, dtype in (("loops", 3, np.int32), ("material_index", 1, np.int32),
                                                                     ("use_smooth", 1, bool))}
        for name, arr in want.items():
            mesh.loop_triangles.foreach_get(name, arr)
        assert np.array_equal(tris.ravel(), want["loops"]) and np.array_equal(mat, want["material_index"])
        assert np.array_equal(smooth, want["use_smooth"]), variant
        if variant == "attributes":
            assert smooth.any() and not smooth.all() and set(mat) == {0, 1}
        corner = np.empty(len(mesh.loops), np.int32)
        mesh.loops.foreach_get("vertex_index", corner)
        assert np.array_equal(corner_vert, corner)


def test_the_export_transform_is_the_matrix_product(scene):
    """affine, the export's transform of positions (4 x 4: rotation, scale, shear, translation)
    and of normals (3 x 3), equals the float64 matrix product to float32 rounding; a 3 x 3
    adds no translation."""
    import sys
    from conftest import ADDON
    export = sys.modules[f"{ADDON}.render_engine.mesh_export"]
    rng = np.random.default_rng(3)
    points = rng.normal(0, 10, (1000, 3)).astype(np.float32)
    for _ in range(5):
        m = np.eye(4)
        m[:3, :3] = rng.normal(0, 2, (3, 3))
        m[:3, 3] = rng.normal(0, 100, 3)
        want = points.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
        got = export.affine(points, m)
        assert got.dtype == np.float32 and got.shape == points.shape
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-3)
        linear = export.affine(points, m[:3, :3])
        np.testing.assert_allclose(linear, points.astype(np.float64) @ m[:3, :3].T, rtol=1e-5, atol=1e-4)


def glossy(name, colour, distribution="MULTI_GGX", **inputs):
    """A Principled BSDF of Base Color ``colour`` and the other inputs given by name (the
    node's defaults otherwise: Roughness 0.5, IOR 1.5, Specular IOR Level 0.5, Multiscatter
    GGX)."""
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    node = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    node.inputs["Base Color"].default_value = (*colour, 1.0)
    node.distribution = distribution
    for key, value in inputs.items():
        node.inputs[key].default_value = value
    return mat


# (name, Base Color, inputs): a metal at two roughnesses, a glossy dielectric, the node's
# defaults, a half-metal of another IOR and Specular IOR Level, a metal with the GGX
# distribution, a metal and a dielectric of a coloured Specular Tint
GLOSSY_CASES = (("metal 0.3", (0.9, 0.6, 0.3), {"Metallic": 1.0, "Roughness": 0.3}),
                ("metal 0.6", (0.9, 0.6, 0.3), {"Metallic": 1.0, "Roughness": 0.6}),
                ("dielectric 0.3", (0.2, 0.4, 0.8), {"Roughness": 0.3}),
                ("default", (0.8, 0.8, 0.8), {}),
                ("mixed", (0.2, 0.5, 0.8), {"Metallic": 0.5, "Roughness": 0.4, "IOR": 1.33,
                                            "Specular IOR Level": 0.8}),
                ("metal 0.6 GGX", (0.9, 0.6, 0.3), {"Metallic": 1.0, "Roughness": 0.6, "distribution": "GGX"}),
                ("tinted metal", (0.9, 0.6, 0.3), {"Metallic": 1.0, "Roughness": 0.4,
                                                   "Specular Tint": (0.3, 0.6, 1.0, 1.0)}),
                ("tinted dielectric", (0.2, 0.4, 0.8), {"Roughness": 0.3, "Specular IOR Level": 0.9,
                                                        "Specular Tint": (1.0, 0.4, 0.1, 1.0)}))


def _glossy_errors(scene, stage, tmp_path, cases, view_degrees, peaks=None):
    """{(case, view): (engine mean rgb, Cycles mean rgb)} over the plane's pixels, seen by an
    orthographic camera at ``view_degrees`` from the vertical from the side opposite the sun
    (60: the mirror direction), at y = 5, beside the cube, the slab and their shadows.
    ``peaks`` gets the brightest over the darkest red of Cycles' image per key."""
    out = {}
    peaks = {} if peaks is None else peaks
    for name, colour, inputs in cases:
        stage["plane"].data.materials[0] = glossy(name, colour, **inputs)
        for view in view_degrees:
            a = math.radians(view)
            ortho_camera(scene, (0.0, 5.0, PLANE_Z), (math.sin(a), 0.0, -math.cos(a)), 2.0, f"{name}{view}")
            cycles = render(scene, tmp_path, f"{name}{view}_cycles", "CYCLES")
            ours = render(scene, tmp_path, f"{name}{view}")
            assert np.all(cycles["IndexOB"] == PLANE)
            out[name, view] = ours["Combined"][..., :3].mean((0, 1)), cycles["Combined"][..., :3].mean((0, 1))
            got, want = out[name, view]
            peaks[name, view] = cycles["Combined"][..., 0].max() / cycles["Combined"][..., 0].min()
            print(f"{name}, view {view} deg: engine {np.round(got, 4)}, Cycles {np.round(want, 4)}, "
                  f"error {np.round(got / want - 1, 4)}")
    return out


def test_glossy_planes_under_the_sun_equal_cycles(stage, scene, tmp_path):
    """Metallic and dielectric planes (the Principled BSDF's Roughness, Metallic, IOR and
    Specular IOR Level, Multiscatter GGX and GGX) under the sun, at the mirror direction and
    10 degrees off it: each channel's mean over the plane within 1 % of Cycles' (the issue
    asks 3 %; 0.13 % is the largest error measured, the metal of Roughness 0.3 at its
    mirror peak)."""
    errors = _glossy_errors(scene, stage, tmp_path, GLOSSY_CASES, (60, 50))
    for key, (got, want) in errors.items():
        assert np.all(np.abs(got / want - 1) < 0.01), (key, got, want)
    # the highlight matters: at the mirror direction the metal reads many times a Lambertian plane
    assert errors["metal 0.3", 60][1][0] > 10 * 0.9 * 3.0 / math.pi * math.cos(SUN)


def test_glossy_planes_under_a_grey_world_equal_cycles(stage, scene, tmp_path):
    """The world's light reflected by a metal, the default dielectric and the tinted metal and
    dielectric (the engine's ambient term times the lobes' albedo toward the viewer): within
    1 % of Cycles' (measured at most 0.05 %; Cycles samples the world, 64 samples)."""
    grey_world_only(scene, stage)
    errors = _glossy_errors(scene, stage, tmp_path, [GLOSSY_CASES[k] for k in (0, 3, 6, 7)], (50,))
    for key, (got, want) in errors.items():
        assert np.all(np.abs(got / want - 1) < 0.01), (key, got, want)


def test_glossy_planes_under_a_point_lamp_equal_cycles(stage, scene, tmp_path):
    """A Point lamp of 100 W one unit over the plane (the sun off), the plane seen at 50
    degrees: the highlight moves over the pixels, and their mean stays within 1 % of Cycles'
    for a metal and a dielectric of Roughness 0.3 and the node's defaults."""
    stage["sun"].data.energy = 0.0
    lamp = bpy.data.objects.new("point", bpy.data.lights.new("point", "POINT"))
    lamp.location = (1.0, 5.0, PLANE_Z + 1.0)          # its mirror image at x = -0.19, in view
    lamp.data.energy, lamp.data.shadow_soft_size = 100.0, 0.0
    scene.collection.objects.link(lamp)
    peaks = {}
    errors = _glossy_errors(scene, stage, tmp_path, [GLOSSY_CASES[k] for k in (0, 2, 3)], (50,), peaks)
    for key, (got, want) in errors.items():
        assert np.all(np.abs(got / want - 1) < 0.01), (key, got, want)
    assert peaks["metal 0.3", 50] > 10, peaks                # the highlight lies among the pixels


SHARP = [(f"metal {r}", (0.9, 0.6, 0.3), {"Metallic": 1.0, "Roughness": r}) for r in (0.05, 0.1, 0.2)] + [
    ("dielectric 0.1", (0.2, 0.4, 0.8), {"Roughness": 0.1})]


def _assert_within(errors, limit):
    for key, (got, want) in errors.items():
        assert np.all(np.abs(got / want - 1) < limit), (key, got, want)


def test_sharp_highlights_widen_by_the_lamps_size_as_in_cycles(stage, scene, tmp_path):
    """The Sun's Angle and the Point's Radius widen a sharp highlight as Cycles' average of
    the lobe over the lamp's directions does (the lamps are points for shadows and diffuse
    light). Blender's default Sun Angle (0.526 degrees), at the mirror direction and 10
    degrees off it: within 1 % (measured at most 0.3 %; taken as a point direction, the
    mirror peak of Roughness 0.1 read 13 % too bright, of 0.05 180 %). A Sun of 3 degrees:
    within 7 % (measured 5.8 % at 10 degrees off the mirror; as a point 361 % at the peak of
    0.1). A Point of Radius 0.1 one unit over the plane (4.8 degrees across), its highlight
    among the pixels: within 5 % (measured 3.0 %, the dielectric of Roughness 0.1; as a point
    -14 % for the metal of 0.1). The disc's approximation (the lamp's ellipse of half-vectors
    taken as a disc) is what grows with the lamp."""
    stage["sun"].data.angle = math.radians(0.526)
    _assert_within(_glossy_errors(scene, stage, tmp_path, SHARP, (60, 50)), 0.01)
    stage["sun"].data.angle = math.radians(3.0)
    _assert_within(_glossy_errors(scene, stage, tmp_path, SHARP[1:3], (60, 50)), 0.07)
    stage["sun"].data.energy = 0.0
    lamp = bpy.data.objects.new("point", bpy.data.lights.new("point", "POINT"))
    lamp.location = (1.0, 5.0, PLANE_Z + 1.0)
    lamp.data.energy, lamp.data.shadow_soft_size = 100.0, 0.1
    scene.collection.objects.link(lamp)
    _assert_within(_glossy_errors(scene, stage, tmp_path, SHARP[1:] + [GLOSSY_CASES[0]], (50,)), 0.05)


def test_the_principled_inputs_reach_the_mesh_material_and_the_rest_is_named(stage, scene):
    """Roughness, Metallic, IOR, Specular IOR Level and Tint and the distribution go into the
    slot without a warning; an input the renderer does not shade (Coat, Anisotropic) is named
    in one."""
    import sys
    from conftest import ADDON
    export = sys.modules[f"{ADDON}.render_engine.mesh_export"]
    mat = glossy("shiny", (0.9, 0.6, 0.3), distribution="GGX", Metallic=0.7, Roughness=0.3, IOR=1.33,
                 **{"Specular IOR Level": 0.8})
    stage["plane"].data.materials[0] = mat
    mesh, materials, warnings = export.export_meshes(bpy.context.evaluated_depsgraph_get())
    plane = materials[int(mesh.materials[np.abs(mesh.vertices[mesh.triangles][..., 0]).max(1) > 9.9][0])]
    assert not warnings
    assert (plane.roughness, plane.metallic, plane.specular_ior_level, plane.multiscatter) == pytest.approx(
        (0.3, 0.7, 0.8, False))
    assert plane.ior == pytest.approx(1.33) and np.allclose(plane.albedo, (0.9, 0.6, 0.3))
    node = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    node.inputs["Coat Weight"].default_value = 0.5
    node.inputs["Anisotropic"].default_value = 0.25
    node.inputs["Specular Tint"].default_value = (1.0, 0.5, 0.5, 1.0)
    mesh, materials, warnings = export.export_meshes(bpy.context.evaluated_depsgraph_get())
    assert len(warnings) == 2, warnings
    assert any("'Coat Weight' 0.5 is ignored" in w for w in warnings), warnings
    assert any("'Anisotropic' 0.25 is ignored" in w for w in warnings), warnings
    assert any(np.allclose(m.specular_tint, (1.0, 0.5, 0.5)) for m in materials)


def dof_camera(scene, fstop, focus, blades=0, rotation=0.0, ratio=1.0):
    """A 50 mm camera 3 units over the cube's top looking down, Depth of Field on."""
    cam = bpy.data.objects.new("dof", bpy.data.cameras.new("dof"))
    cam.location = (5.0, 0.0, PLANE_Z + 0.5 + 3.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    dof = cam.data.dof
    dof.use_dof, dof.aperture_fstop, dof.focus_distance = True, fstop, focus
    dof.aperture_blades, dof.aperture_rotation, dof.aperture_ratio = blades, rotation, ratio
    return cam



def test_depth_of_field_blurs_the_cube_as_in_cycles(stage, scene, tmp_path):
    """The cube alone out of focus (film transparent: alpha is the share of the lens that sees
    it): the engine's alpha is Cycles' within their noise, and the blur is wide (many pixels
    partly covered, few without the lens)."""
    stage["plane"].hide_render = True
    scene.render.film_transparent = True
    scene.sph.samples, scene.cycles.samples = 128, 512
    cam = dof_camera(scene, 0.2, 1.0)                     # aperture radius 0.125, blur radius ~6 px
    cycles = render(scene, tmp_path, "cycles", "CYCLES")["Combined"][..., 3]
    ours = render(scene, tmp_path, "ours")["Combined"][..., 3]
    cam.data.dof.use_dof = False
    sharp = render(scene, tmp_path, "sharp")["Combined"][..., 3]
    blur_is_cycles("depth of field", ours, cycles, sharp, wider=5)


def blur_is_cycles(label: str, ours, cycles, sharp, wider: float):
    """Alpha out of focus against Cycles': within their noise (RMSE under 4 on the 8-bit
    scale over the pixels either covers), as many pixels partly covered (and ``wider`` times
    as many as in focus), the same total."""
    partial = lambda a: ((a > 0.05) & (a < 0.95)).sum()
    covered = (cycles > 0.01) | (ours > 0.01)
    error = 255 * rms_error(ours, cycles, covered)
    print(f"{label}: alpha RMSE {error:.2f} (8-bit) over {covered.sum()} pixels; partly covered "
          f"{partial(ours)} (Cycles {partial(cycles)}, sharp {partial(sharp)})")
    assert partial(cycles) > wider * partial(sharp)
    assert abs(partial(ours) / partial(cycles) - 1) < 0.1
    assert abs(ours.sum() / cycles.sum() - 1) < 0.02
    assert error < 4.0


def grown(mask: np.ndarray, r: int) -> np.ndarray:
    """The pixels within r (in x and y) of a pixel of ``mask``."""
    h, w = mask.shape
    padded = np.pad(mask, r)
    return np.any([padded[r + dy:r + dy + h, r + dx:r + dx + w] for dy in range(-r, r + 1) for dx in range(-r, r + 1)],
                  axis=0)


def export_module():
    return sys.modules[f"{ADDON}.render_engine.scene_export"]


def test_depth_of_field_through_a_fisheye_blurs_as_in_cycles(stage, scene, tmp_path):
    """A panoramic camera's lens, as Cycles' (the focus along each ray, the aperture across
    it): the cube seen out of focus through a fisheye has Cycles' alpha within their noise,
    and the blur is wide. Outside the fisheye's image both are opaque black (compared two
    pixels from its rim, which the pixel filters, Cycles' Blackman-Harris and the engine's
    tent, cover differently)."""
    stage["plane"].hide_render = True
    scene.render.film_transparent = True
    scene.render.resolution_x, scene.render.resolution_y = 96, 72
    scene.sph.samples, scene.cycles.samples = 128, 512
    cam = dof_camera(scene, 0.2, 1.0)
    cam.data.type, cam.data.panorama_type, cam.data.fisheye_fov = "PANO", "FISHEYE_EQUIDISTANT", 0.8
    cycles = render(scene, tmp_path, "cycles", "CYCLES")["Combined"][..., 3]
    ours = render(scene, tmp_path, "ours")["Combined"][..., 3]
    cam.data.dof.use_dof = False
    sharp = render(scene, tmp_path, "sharp")["Combined"][..., 3]
    h, w = ours.shape
    _, _, t0, t1, _ = camera_rays(export_module().export_camera(scene, cam), w, h, Region.full(w, h), np.eye(4))
    outside = ~grown((t1 > t0).reshape(h, w), 2)
    assert outside.sum() > 100 and (ours[outside] == 1).all() and (cycles[outside] > 0.99).all()
    window = (slice(h // 2 - 14, h // 2 + 14), slice(w // 2 - 14, w // 2 + 14))     # the cube, blurred
    blur_is_cycles("fisheye depth of field", ours[window], cycles[window], sharp[window], wider=3)


def test_a_small_cubes_bokeh_has_the_apertures_shape_as_in_cycles(stage, scene, tmp_path):
    """A cube 0.1 wide far out of focus draws the aperture: five blades turned by 0.4 rad,
    squeezed by Aperture Ratio 1.6. The engine's spot (alpha over its sum) is nearer Cycles'
    than the engine's own spot with the blades turned half a blade further, and it covers the
    same total."""
    stage["plane"].hide_render = True
    stage["cube"].scale = (0.2, 0.2, 0.2)                  # about the world origin: moved back
    stage["cube"].location = (4.0, 0.0, 0.8 * (PLANE_Z + 0.25))
    scene.render.film_transparent = True
    scene.sph.samples, scene.cycles.samples = 256, 1024
    cam = dof_camera(scene, 0.12, 1.0, blades=5, rotation=0.4, ratio=1.6)     # blur radius ~10 px
    cycles = render(scene, tmp_path, "cycles", "CYCLES")["Combined"][..., 3]
    ours = render(scene, tmp_path, "ours")["Combined"][..., 3]
    cam.data.dof.aperture_rotation = 0.4 + math.pi / 5
    turned = render(scene, tmp_path, "turned")["Combined"][..., 3]
    spot = lambda a: a / a.sum()
    near, far = np.abs(spot(ours) - spot(cycles)).sum(), np.abs(spot(turned) - spot(cycles)).sum()
    print(f"bokeh: L1 to Cycles {near:.3f}, turned half a blade {far:.3f}; covered {(ours > 0.005).sum()} "
          f"pixels (Cycles {(cycles > 0.005).sum()})")
    assert near < 0.75 * far
    assert abs(ours.sum() / cycles.sum() - 1) < 0.03
    assert (cycles > 0.005).sum() > 100                     # a spot, not a point


def test_custom_normals_shade_faces_flagged_flat_too(scene, tmp_path):
    """Custom normals are what Blender and Cycles shade with, whatever a face's smooth flag: a
    flat quad with its normals tilted renders as the same quad set smooth (before, the flat
    one took the plane's normal: 3 % brighter here, Lambert of the wrong normal)."""
    import math
    from conftest import render_to_exr
    ortho_camera(scene, (0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 6.0)
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy, sun.rotation_euler = 3.0, (math.radians(30), math.radians(20), 0.0)
    scene.collection.objects.link(sun)
    from conftest import particle_block
    particle_block(scene, offset=(5.0, 5.0, -3.0))                  # out of view
    quad = mesh_object(scene, "quad", [(-2, -2, 0), (2, -2, 0), (2, 2, 0), (-2, 2, 0)], [(0, 1, 2, 3)],
                       principled("white", (0.8, 0.8, 0.8)), 0)
    tilted = [(math.sin(0.6), 0.0, math.cos(0.6))] * 4
    quad.data.shade_flat()
    quad.data.normals_split_custom_set(tilted)
    flat = render_to_exr(scene, str(tmp_path / "flat.exr"))
    quad.data.shade_smooth()
    quad.data.normals_split_custom_set(tilted)
    smooth = render_to_exr(scene, str(tmp_path / "smooth.exr"))
    centre = (slice(16, 32), slice(24, 40))
    assert flat[centre][..., :3].mean() > 0.3
    np.testing.assert_allclose(flat[centre], smooth[centre], atol=1e-5)
