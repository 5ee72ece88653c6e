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


def cube_in_view(scene, rotation=(0.0, 0.0, 0.0)):
    """A unit cube at the origin, the particles out of view (what the views draw is the cube)."""
    from conftest import particle_block
    particle_block(scene, offset=(30.0, 30.0, 30.0))
    bpy.ops.mesh.primitive_cube_add(size=1.0, rotation=rotation)


def facing_camera(scene, name, x=0.0, distance=5.0, active=True):
    """A camera ``distance`` in front of the cube (at -y), looking along +y."""
    cam = bpy.data.objects.new(name, bpy.data.cameras.new(name))
    scene.collection.objects.link(cam)
    cam.location, cam.rotation_euler = (x, -distance, 0.0), (math.pi / 2, 0.0, 0.0)
    if active:
        scene.camera = cam
    return cam


def views_alpha(scene, tmp_path, cycles_samples=1) -> dict:
    """{(engine, "L" / "R"): alpha} of each view, saved as Individual EXR files, rendered by Cycles
    and by this engine (a 64 x 48 transparent film without a pixel filter)."""
    import OpenEXR
    r = scene.render
    r.resolution_x, r.resolution_y, r.film_transparent, r.filter_size = 64, 48, True, 0.0
    settings = r.image_settings
    if hasattr(settings, "media_type"):
        settings.media_type = "IMAGE"
    settings.file_format, settings.color_depth, settings.views_format = "OPEN_EXR", "32", "INDIVIDUAL"
    scene.cycles.samples = cycles_samples
    alpha = {}
    for engine in ("CYCLES", "SPH_STOCHASTIC"):
        r.engine, r.filepath = engine, str(tmp_path / f"{engine}_")
        bpy.ops.render.render(write_still=True)
        for side in "LR":               # (Blender 4.5 loads a view's file as an image of no pixels)
            part = OpenEXR.File(str(tmp_path / f"{engine}__{side}.exr"), separate_channels=True).parts[0]
            alpha[engine, side] = np.asarray(part.channels["A"].pixels)
    return alpha


def camera_per_view(scene):
    """Multi-View with the views L and R, each rendered through the camera named by its suffix."""
    r = scene.render
    r.use_multiview, r.views_format = True, "MULTIVIEW"
    for v in r.views:
        v.use = False
    for side in "LR":
        r.views.new(f"view{side}").camera_suffix = f"_{side}"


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


@pytest.mark.parametrize("projection", ["EQUIRECTANGULAR", "FISHEYE_EQUIDISTANT", "FISHEYE_EQUISOLID"])
def test_panoramic_rays_go_where_cycles_looks(scene, tmp_path, projection):
    """Inside a sphere of radius 10, a turned panoramic camera (a cropped longitude and
    latitude range, a fisheye's field of view and lens): every pixel's ray, as the engine
    makes it for the camera Blender exports, points where Cycles' Position pass says its ray
    met the sphere, within 0.05 degrees; pixels outside a fisheye's circle have no ray there
    and none here."""
    import OpenEXR
    from kernels.renderer import Region
    from kernels.scene import camera_rays
    bpy.ops.mesh.primitive_uv_sphere_add(radius=10.0, segments=128, ring_count=64)
    cam = bpy.data.objects.new("pano", bpy.data.cameras.new("pano"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.location, cam.rotation_euler = (0.3, -0.2, 0.1), (0.4, 0.2, 0.7)
    data = cam.data
    data.type, data.panorama_type = "PANO", projection
    data.longitude_min, data.longitude_max, data.latitude_min, data.latitude_max = -2.5, 2.0, -1.2, 1.0
    data.fisheye_fov, data.fisheye_lens = 2.8, 10.5
    scene.render.engine, scene.render.filter_size = "CYCLES", 0.0
    scene.cycles.samples = 1
    scene.view_layers[0].use_pass_position = True
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):
        settings.media_type = "MULTI_LAYER_IMAGE"
    else:
        settings.file_format = "OPEN_EXR_MULTILAYER"
    scene.render.filepath = str(tmp_path / "pano.exr")
    bpy.ops.render.render(write_still=True)
    channels = {}
    for part in OpenEXR.File(str(tmp_path / "pano.exr"), separate_channels=True).parts:
        channels.update({k: np.asarray(c.pixels, np.float64)[::-1] for k, c in part.channels.items()})
    position = np.stack([channels[k] for k in sorted(channels) if ".Position." in k], -1)
    scene.render.engine = "SPH_STOCHASTIC"
    camera = scene_export().export_camera(scene, cam)
    w, h = scene.render.resolution_x, scene.render.resolution_y
    o, d, t0, t1, _ = camera_rays(camera, w, h, Region.full(w, h), np.eye(4))
    to = position.reshape(-1, 3) - np.array(cam.matrix_world.translation)
    met = np.linalg.norm(to, axis=1) > 5.0                      # Cycles' ray met the sphere
    traced = t1 > t0
    # a pixel centre on an equidistant fisheye's rim (radius 1 to float rounding) goes either way
    ys, xs = np.mgrid[0:h, 0:w]
    rim = np.abs(np.hypot(2 * (xs + 0.5) / w - 1, 2 * (ys + 0.5) / h - 1) - 1).ravel() < 1e-4
    if projection != "FISHEYE_EQUIDISTANT":
        rim[:] = False
    both = met & traced
    angle = np.degrees(np.arccos(np.clip((d[both] * to[both]).sum(1) / np.linalg.norm(to[both], axis=1), -1, 1)))
    print(f"{projection}: {met.sum()} rays, largest angle to Cycles' {angle.max():.4f} degrees, "
          f"{rim.sum()} pixels on the rim")
    assert met.mean() > 0.3 and np.array_equal(met[~rim], traced[~rim])
    assert angle.max() < 0.05


def test_an_f12_through_an_equirectangular_camera_sees_all_around(scene, tmp_path, capfd):
    """The demo's particles around a full equirectangular camera at their middle: F12 renders
    them in every direction (coverage across the whole panorama); a Mirror Ball camera gives
    an error naming the supported projections, and an empty frame, not a crash."""
    from conftest import render_to_exr
    from test_engine import failed_render_image
    bpy.ops.sph.add_demo_dataset(count=20000)
    cam = scene.camera
    particles = next(o for o in scene.objects if o.type == "MESH" and o.sph.is_particles)
    corners = [particles.matrix_world @ __import__("mathutils").Vector(c) for c in particles.bound_box]
    cam.location = sum(corners, __import__("mathutils").Vector()) / 8
    cam.data.type, cam.data.panorama_type = "PANO", "EQUIRECTANGULAR"
    scene.render.film_transparent = True
    scene.render.resolution_x, scene.render.resolution_y = 64, 32
    alpha = render_to_exr(scene, str(tmp_path / "pano.exr"))[..., 3]
    assert (alpha > 0.5).mean() > 0.9                                 # inside the fluid: everywhere
    assert (alpha > 0.5).any(axis=0).all() and (alpha > 0.5).any(axis=1).all()
    cam.data.panorama_type = "MIRRORBALL"
    img = failed_render_image(scene, str(tmp_path / "ball.exr"), "SPH Stochastic")
    assert "panorama type MIRRORBALL is not supported (use Equirectangular, Fisheye Equidistant" in capfd.readouterr().out
    assert np.abs(img).max() == 0


@pytest.mark.parametrize("fit, size, expect", [("AUTO", (64, 48), (36.0, 27.0)), ("AUTO", (48, 64), (27.0, 36.0)),
                                               ("HORIZONTAL", (64, 48), (36.0, 27.0)),
                                               ("VERTICAL", (64, 48), (32.0, 24.0))])
def test_an_equisolid_fisheyes_sensor_follows_its_fit(scene, camera, fit, size, expect):
    """Sensor 36 x 24 mm: Auto fits the width to the frame's longer side, Horizontal the width
    to the frame's width and Vertical the height to its height (Cycles' rule)."""
    camera.data.type, camera.data.panorama_type, camera.data.sensor_fit = "PANO", "FISHEYE_EQUISOLID", fit
    camera.data.sensor_width, camera.data.sensor_height = 36.0, 24.0
    scene.render.resolution_x, scene.render.resolution_y = size
    values = scene_export().export_camera(scene, camera).panorama_values
    assert values[2:] == pytest.approx(expect)


@pytest.mark.parametrize("convergence", ["OFFAXIS", "PARALLEL", "TOE"])
def test_stereo_views_each_render_from_their_own_eye_as_cycles(scene, tmp_path, convergence):
    """Stereo 3D: each view from its eye's pose and shift (RenderEngine.camera_model_matrix and
    camera_shift_x), as Cycles renders them: a cube's silhouette in the left and the right
    image where Cycles has it (the right view was empty)."""
    cube_in_view(scene)
    stereo = facing_camera(scene, "eyes").data.stereo
    stereo.convergence_mode, stereo.interocular_distance, stereo.convergence_distance = convergence, 0.8, 4.0
    scene.render.use_multiview, scene.render.views_format = True, "STEREO_3D"
    alpha = {key: a > 0.5 for key, a in views_alpha(scene, tmp_path).items()}
    for eye in "LR":
        assert alpha["CYCLES", eye].sum() > 100
        assert (alpha["CYCLES", eye] != alpha["SPH_STOCHASTIC", eye]).sum() <= 0.02 * alpha["CYCLES", eye].sum(), eye
    apart = (alpha["CYCLES", "L"] != alpha["CYCLES", "R"]).sum()
    assert apart > 20 and (alpha["SPH_STOCHASTIC", "L"] != alpha["SPH_STOCHASTIC", "R"]).sum() > 0.5 * apart


@pytest.mark.parametrize("size", [1.5, 3.0])
def test_the_pixel_filter_spreads_an_edge_as_cycles_does(scene, tmp_path, size):
    """Film › Filter Size: a cube's edges are as soft as Cycles' Blackman-Harris filter of the
    same width makes them (Cycles' filter spans twice the width; ours spanned it once, its
    edges as sharp as Cycles' at half the size), measured on the alpha of a transparent film."""
    from conftest import read_exr
    cube_in_view(scene, rotation=(0.0, 0.0, 0.3))
    facing_camera(scene, "cam", distance=4.0)
    r = scene.render
    r.resolution_x, r.resolution_y, r.film_transparent = 48, 36, True
    r.filter_size, scene.cycles.filter_width = size, size
    r.image_settings.file_format = "OPEN_EXR"
    scene.cycles.samples, scene.sph.samples = 256, 64
    alpha = {}
    for engine in ("CYCLES", "SPH_STOCHASTIC"):
        r.engine, r.filepath = engine, str(tmp_path / f"{engine}.exr")
        bpy.ops.render.render(write_still=True)
        alpha[engine] = read_exr(r.filepath)[..., 3]
    edge = (alpha["CYCLES"] > 0.02) & (alpha["CYCLES"] < 0.98)        # the pixels the filter blends
    assert edge.sum() > 40
    assert np.abs(alpha["CYCLES"] - alpha["SPH_STOCHASTIC"])[edge].mean() < 0.04


def test_multi_view_renders_each_view_through_its_own_camera_as_cycles(scene, tmp_path):
    """Multi-View: a view renders from the camera named by its suffix (cam_L, cam_R), with
    that camera's pose and lens, as Cycles does (the right view had the left camera's lens)."""
    cube_in_view(scene)
    for side, lens, x in (("L", 35.0, -0.3), ("R", 90.0, 0.4)):
        facing_camera(scene, f"cam_{side}", x, active=False).data.lens = lens
    scene.camera = bpy.data.objects["cam_L"]
    camera_per_view(scene)
    alpha = {key: a > 0.5 for key, a in views_alpha(scene, tmp_path).items()}
    assert alpha["CYCLES", "R"].sum() > 4 * alpha["CYCLES", "L"].sum() > 200     # the long lens: a bigger cube
    for side in "LR":
        differ = (alpha["CYCLES", side] != alpha["SPH_STOCHASTIC", side]).sum()
        assert differ <= 0.02 * alpha["CYCLES", side].sum(), side


def test_multi_view_motion_blur_follows_each_views_own_camera_as_cycles(scene, tmp_path):
    """Multi-View with Motion Blur: the right view's camera moves over the shutter, the left
    (the scene camera) stands still: Cycles blurs the right view only, and so does the engine
    (every view took the scene camera's motion: the right view came out sharp)."""
    cube_in_view(scene)
    for side, x in (("L", -0.3), ("R", 0.3)):
        facing_camera(scene, f"cam_{side}", x, active=False)
    moving = bpy.data.objects["cam_R"]
    for frame, x in ((1, -0.7), (3, 1.3)):                     # 1 unit a frame along x
        moving.location.x = x
        moving.keyframe_insert("location", index=0, frame=frame)
    scene.camera = bpy.data.objects["cam_L"]
    scene.frame_set(2)
    scene.render.use_motion_blur, scene.render.motion_blur_shutter = True, 1.0
    camera_per_view(scene)
    scene.sph.samples = 32
    blurred = {key: int(((a > 0.05) & (a < 0.95)).sum()) for key, a in views_alpha(scene, tmp_path, 32).items()}
    for engine in ("CYCLES", "SPH_STOCHASTIC"):
        assert blurred[engine, "R"] > 3 * blurred[engine, "L"], (engine, blurred)
    assert abs(blurred["SPH_STOCHASTIC", "R"] / blurred["CYCLES", "R"] - 1) < 0.25, blurred


def test_a_scaled_orthographic_camera_frames_what_cycles_frames(scene, tmp_path):
    """Cycles takes the camera's pose without its object's scale: an orthographic camera
    scaled x2 frames its Orthographic Scale, not twice it (the cube came out a quarter)."""
    from conftest import read_exr
    cube_in_view(scene)
    cam = facing_camera(scene, "ortho")
    cam.scale = (2.0, 2.0, 2.0)
    cam.data.type, cam.data.ortho_scale = "ORTHO", 3.0
    r = scene.render
    r.resolution_x, r.resolution_y, r.film_transparent, r.filter_size = 64, 48, True, 0.0
    r.image_settings.file_format = "OPEN_EXR"
    scene.cycles.samples = 1
    alpha = {}
    for engine in ("CYCLES", "SPH_STOCHASTIC"):
        r.engine, r.filepath = engine, str(tmp_path / f"{engine}.exr")
        bpy.ops.render.render(write_still=True)
        alpha[engine] = read_exr(r.filepath)[..., 3] > 0.5
    assert alpha["CYCLES"].sum() > 300
    assert np.array_equal(alpha["CYCLES"], alpha["SPH_STOCHASTIC"])


def test_a_camera_far_from_the_origin_keeps_its_frame(scene, camera):
    """The frame's corners are found from the eye in float64: mathutils' float32 put a frame a
    unit from an eye 5e7 out on the eye's own float32 grid (4 units), every pixel one ray."""
    near = scene_export().export_camera(scene, camera)
    camera.location = (1.0e7, -5.0e7, 3.0e7)
    bpy.context.view_layer.update()
    far = scene_export().export_camera(scene, camera)
    assert np.allclose(far.frame_corner - far.origin, near.frame_corner - near.origin, atol=1e-6)
    assert np.allclose(far.frame_u, near.frame_u, atol=1e-6) and np.allclose(far.frame_v, near.frame_v, atol=1e-6)


def test_a_scene_1e7_from_the_origin_renders_as_at_the_origin(scene, tmp_path):
    """The particle block, the camera and its clip range 10^7 times as far and as large (the
    coefficients 10^-7 times: the same optical depth) give the same image (it was empty)."""
    from conftest import add_camera, particle_block, render_to_exr
    scene.render.film_transparent = True
    block, phase = particle_block(scene, offset=(-0.5, -0.5, -0.5))
    camera = add_camera(scene)
    images = []
    for scale in (1.0, 1e7):
        block.scale = (scale,) * 3
        camera.location = (0.0, -5.0 * scale, 0.3 * scale)
        camera.data.clip_start, camera.data.clip_end = 0.01 * scale, 100 * scale
        phase.emission = phase.absorption = 1.0 / scale
        images.append(render_to_exr(scene, str(tmp_path / f"far_{scale:g}.exr")))
    near, far = images
    assert near[..., 3].mean() > 0.02
    assert np.abs(far - near).max() < 1e-3
