"""A camera's Depth of Field reaches the engine as Cycles reads it (the render itself is
compared with Cycles in test_meshes.py): the aperture from the focal length and F-Stop, the
focus distance along the view to a Focus Object or its bone, the blades and ratio; the
rendered viewport uses it when looking through the camera only."""
import math
import sys

import bpy
import numpy as np
import pytest

from conftest import ADDON


def scene_export():
    return sys.modules[ADDON + ".render_engine.scene_export"]


@pytest.fixture
def camera(scene):
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.location = (1.0, -2.0, 3.0)
    cam.rotation_euler = (math.radians(60), 0.0, math.radians(20))
    scene.collection.objects.link(cam)
    scene.camera = cam
    bpy.context.view_layer.update()                   # its matrix_world
    return cam


def test_without_depth_of_field_the_camera_is_a_pinhole(scene, camera):
    camera.data.dof.aperture_fstop = 1.0
    assert scene_export().export_camera(scene, camera).lens.radius == 0.0


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_the_aperture_and_shape_are_cycles(scene, camera, kind):
    data = camera.data
    data.type, data.lens = kind, 85.0
    dof = data.dof
    dof.use_dof, dof.aperture_fstop, dof.focus_distance = True, 2.8, 7.5
    dof.aperture_blades, dof.aperture_rotation, dof.aperture_ratio = 6, 0.3, 1.5
    lens = scene_export().export_camera(scene, camera).lens
    radius = 1 / (2 * 2.8) if kind == "ORTHO" else 0.085 / (2 * 2.8)
    assert lens.radius == pytest.approx(radius, rel=1e-6)
    assert (lens.focus_distance, lens.blades) == (pytest.approx(7.5), 6)
    assert (lens.rotation, lens.ratio) == (pytest.approx(0.3), pytest.approx(1.5))


def test_the_focus_is_the_depth_of_the_focus_object_or_its_bone(scene, camera):
    """Along the view axis (not the straight distance), to the object's origin or to the head
    of its Focus Bone."""
    from mathutils import Vector
    camera.data.dof.use_dof = True
    view = camera.matrix_world.to_3x3() @ Vector((0.0, 0.0, -1.0))
    side = camera.matrix_world.to_3x3() @ Vector((1.0, 0.0, 0.0))
    rig = bpy.data.objects.new("rig", bpy.data.armatures.new("rig"))
    scene.collection.objects.link(rig)
    rig.location = camera.location + 4.0 * view + 3.0 * side
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    bone = rig.data.edit_bones.new("focus")
    bone.head = rig.matrix_world.inverted().to_3x3() @ (2.0 * view)       # 2 further along the view
    bone.tail = bone.head + Vector((0.0, 0.0, 0.5))
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.update()
    camera.data.dof.focus_object = rig
    assert scene_export().export_camera(scene, camera).lens.focus_distance == pytest.approx(4.0, abs=1e-4)
    camera.data.dof.focus_subtarget = "focus"
    assert scene_export().export_camera(scene, camera).lens.focus_distance == pytest.approx(6.0, abs=1e-4)


class _View:
    def __init__(self, cam, perspective):
        depsgraph = bpy.context.evaluated_depsgraph_get()
        self.view_matrix = cam.matrix_world.inverted()
        self.window_matrix = cam.calc_matrix_camera(depsgraph, x=64, y=48)
        self.is_perspective, self.view_perspective = True, perspective


def test_the_viewport_has_the_lens_through_the_camera_only(scene, camera):
    viewport = sys.modules[ADDON + ".render_engine.viewport"]
    camera.data.dof.use_dof, camera.data.dof.aperture_fstop = True, 4.0
    through = viewport.view_camera(scene, _View(camera, "CAMERA"))
    assert through.lens == scene_export().export_camera(scene, camera).lens and through.lens.radius > 0
    assert viewport.view_camera(scene, _View(camera, "PERSP")).lens.radius == 0.0
    assert np.allclose(through.origin, camera.location)
