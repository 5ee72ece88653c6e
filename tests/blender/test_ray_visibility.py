"""What the view layer's collection flags and Object › Visibility do to meshes and particle
objects, compared with Cycles in the same scene: an instance takes its instancer's Holdout
and Indirect Only (Cycles' rule), an Indirect Only mesh is not seen by the camera, a particle
object hidden from the camera is left out (and what is not read of a particle object's
visibility is said); Blender's View Layer and Visibility panels show with this engine."""
import math
import sys

import bmesh
import bpy
import numpy as np
import pytest

from conftest import ADDON, particle_block, render_to_exr

# the image's columns of the three cubes of the scene (80 px wide)
COLUMNS = {"cube": slice(27, 37), "instanced by E_M": slice(44, 55), "instanced by E_H": slice(66, 78)}


def cube(name, location, collection, size=0.8):
    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=size)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(name, mesh)
    obj.location = location
    collection.objects.link(obj)
    return obj


@pytest.fixture
def instancing(scene):
    """The particles on the left; the cube in collection M; an Empty E_M instancing M; an
    Empty E_H in collection H instancing a cube of a collection in no scene."""
    block, row = particle_block(scene, offset=(-2.6, -0.5, 0.0))
    row.emission, row.absorption = 1.0, 8.0
    collections = {}
    for name in ("M", "H"):
        collections[name] = bpy.data.collections.new(name)
        scene.collection.children.link(collections[name])
    cube("Cube", (-0.3, 0.5, 0.5), collections["M"])
    elsewhere = bpy.data.collections.new("src")
    cube("Cube2", (0.0, 0.0, 0.0), elsewhere)
    for name, owner, instanced, location in (("E_M", scene.collection, collections["M"], (1.1, 0.0, 0.0)),
                                             ("E_H", collections["H"], elsewhere, (2.3, 0.5, 0.5))):
        empty = bpy.data.objects.new(name, None)
        empty.instance_type, empty.instance_collection, empty.location = "COLLECTION", instanced, location
        owner.objects.link(empty)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.location, cam.rotation_euler = (0.2, -7.0, 0.5), (math.pi / 2, 0.0, 0.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    r = scene.render
    r.resolution_x, r.resolution_y, r.film_transparent = 80, 60, True
    scene.sph.samples, scene.cycles.samples = 2, 4
    return block


def coverage(scene, tmp_path, engine):
    scene.render.engine = engine
    alpha = render_to_exr(scene, str(tmp_path / f"{engine}.exr"))[..., 3]
    return {k: round(float(alpha[:, c].max()), 1) for k, c in COLUMNS.items()}


@pytest.mark.parametrize("flag, collection", [("indirect_only", "M"), ("holdout", "M"), ("holdout", "H")])
def test_collection_flags_reach_meshes_and_instances_as_in_cycles(scene, tmp_path, instancing, flag, collection):
    """M Indirect Only: the cube is hidden (it was drawn), its instance by E_M (outside M) is
    not; M Holdout: the cube is held out, not E_M's instance (it was, by its source's name);
    H Holdout: what E_H instances is held out (it was drawn)."""
    setattr(bpy.context.view_layer.layer_collection.children[collection], flag, True)
    ours, cycles = coverage(scene, tmp_path, "SPH_STOCHASTIC"), coverage(scene, tmp_path, "CYCLES")
    assert ours == cycles
    assert sorted(set(cycles.values())) == [0.0, 1.0]


@pytest.mark.parametrize("hide", ["camera", "indirect only"])
def test_particles_no_camera_ray_sees_are_left_out_and_said(scene, tmp_path, instancing, hide):
    scene.render.engine = "SPH_STOCHASTIC"
    scene_export = sys.modules[ADDON + ".render_engine.scene_export"]
    shown = scene_export.export_particles(bpy.context.evaluated_depsgraph_get()).particles.count
    if hide == "camera":
        instancing.visible_camera = False
    else:
        fluid = bpy.data.collections.new("fluid")
        scene.collection.children.link(fluid)
        fluid.objects.link(instancing)
        scene.collection.objects.unlink(instancing)
        bpy.context.view_layer.layer_collection.children["fluid"].indirect_only = True
    with pytest.raises(scene_export.EmptyFrame, match="hidden from the camera"):
        scene_export.export_particles(bpy.context.evaluated_depsgraph_get())
    assert shown == 1000


def test_a_held_out_particle_object_is_said_to_render_as_usual(scene, instancing):
    scene_export = sys.modules[ADDON + ".render_engine.scene_export"]
    scene.render.engine = "SPH_STOCHASTIC"
    instancing.is_holdout = True
    exported = scene_export.export_particles(bpy.context.evaluated_depsgraph_get())
    assert exported.particles.count == 1000
    assert any("Holdout" in w and "not read" in w for w in exported.warnings)


def test_blenders_view_layer_and_visibility_panels_show_with_this_engine(scene, instancing):
    scene.render.engine = "SPH_STOCHASTIC"
    bpy.context.view_layer.objects.active = instancing
    from types import SimpleNamespace
    ctx = SimpleNamespace(engine="SPH_STOCHASTIC", object=instancing, scene=scene, view_layer=bpy.context.view_layer)
    assert bpy.types.VIEWLAYER_PT_layer.poll(ctx)                 # Use for Rendering, Render Single Layer
    assert bpy.types.OBJECT_PT_visibility.poll(ctx)
    assert bpy.types.OBJECT_PT_sph_ray_visibility.poll(ctx)
    assert bpy.types.OBJECT_PT_sph_ray_visibility.bl_parent_id == "OBJECT_PT_visibility"
