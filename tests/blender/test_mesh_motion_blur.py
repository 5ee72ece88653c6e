"""Render › Motion Blur of meshes (render_engine/final.py _mesh_motion, kernels/motion.py
MeshMotion): a solver body read per frame moves by its neighbour frames' files, an animated
object by its poses at the shutter's open and close; each pass draws them where they stand
then. Against Cycles for an animated cube; by the shutter box's spread for a solver body."""
import bpy
import numpy as np

from conftest import ADDON, particle_block, render_to_exr
from kernels.image_error import rms_error
from test_camera_motion_blur import frame_two_at_48x32, keyed_along_x
from test_meshes import mesh_object, principled
from test_solver_meshes import import_function, moving_body_output


def series_module():
    return __import__(f"{ADDON}.scene_data.series", fromlist=["mesh_motion"])


def test_a_solver_bodys_motion_is_its_neighbour_files_difference(scene, tmp_path):
    """The cube moving 0.1 in file x per file number: at a frame inside the series its motion
    is the central difference of its neighbours (0.1 per frame), at the last the one side's;
    the static container has none."""
    out, _ = moving_body_output(tmp_path)
    scene.frame_start = 1
    _, static, moving = import_function()(bpy.context, [str(out / "partio" / "ParticleData_Fluid_2.bgeo")],
                                          set_up_scene=True)
    series = series_module()
    for frame in (2, 3):
        scene.frame_set(frame)
        motion = series.mesh_motion(moving, frame, len(moving.data.vertices))
        np.testing.assert_allclose(motion, np.tile([0.1, 0.0, 0.0], (8, 1)), atol=1e-6)
    assert series.mesh_motion(static, 2, len(static.data.vertices)) is None
    assert series.mesh_motion(moving, 2, 7) is None                 # not the frame's points


def alpha_profile(scene, tmp_path, name):
    a = render_to_exr(scene, str(tmp_path / f"{name}.exr"))[..., 3].astype(np.float64)
    return a


def moments(alpha, x):
    p = alpha.sum(axis=0)
    mean = (p * x).sum() / p.sum()
    return p.sum(), mean, (p * (x - mean) ** 2).sum() / p.sum()


def test_a_solver_body_blurs_by_its_motion_over_the_shutter(scene, tmp_path):
    """Seen from above, the body's coverage keeps its total and centre and its spread along
    its motion grows by the shutter box's variance (0.1 a frame, shutter 1: 0.1^2 / 12)."""
    out, _ = moving_body_output(tmp_path)
    scene.frame_start = 1
    fluid, static, moving = import_function()(bpy.context, [str(out / "partio" / "ParticleData_Fluid_2.bgeo")],
                                              set_up_scene=True)
    static.hide_render = True
    fluid.location.x += 50.0                                 # the particles out of view
    scene.frame_set(2)
    cam = bpy.data.objects.new("top", bpy.data.cameras.new("top"))
    cam.data.type, cam.data.ortho_scale, cam.data.clip_end = "ORTHO", 1.0, 100.0
    cam.location = (0.3, -0.5, 10.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.render.resolution_x = scene.render.resolution_y = 64
    scene.render.film_transparent = True
    scene.sph.preset, scene.sph.samples = "REFERENCE", 32
    x = 0.3 + ((np.arange(64) + 0.5) / 64 - 0.5) * 1.0
    sharp = alpha_profile(scene, tmp_path, "sharp")
    scene.render.use_motion_blur, scene.render.motion_blur_shutter = True, 1.0
    blurred = alpha_profile(scene, tmp_path, "blurred")
    (t0, m0, v0), (t1, m1, v1) = moments(sharp, x), moments(blurred, x)
    print(f"total {t0:.2f} -> {t1:.2f}, centre {m0:.4f} -> {m1:.4f}, variance {v0:.6f} -> {v1:.6f} "
          f"(+{v1 - v0:.6f}, box {0.1 ** 2 / 12:.6f})")
    assert abs(t1 - t0) < 0.01 * t0 and abs(m1 - m0) < 0.005
    assert abs((v1 - v0) / (0.1 ** 2 / 12) - 1) < 0.1


def test_an_animated_cube_blurs_as_in_cycles(scene, tmp_path):
    """A cube keyed to move 0.4 along x a frame (linear keys), a still camera: its edges
    blur over 6.4 pixels in both engines, and its coverage matches Cycles' many times closer
    than the unblurred frame does."""
    particle_block(scene, offset=(0.0, 0.0, -50.0))
    corners = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
    cube = mesh_object(scene, "cube", corners, [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6),
                                                (0, 2, 6, 4), (1, 5, 7, 3)], principled("grey", (0.8, 0.8, 0.8)), 1)
    keyed_along_x(cube, (0.0, 0.0, 0.0), 0.4)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.data.type, cam.data.ortho_scale, cam.data.clip_end = "ORTHO", 3.0, 100.0
    cam.location = (0.0, 0.0, 10.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    frame_two_at_48x32(scene)
    sharp = alpha_profile(scene, tmp_path, "sharp")
    scene.render.use_motion_blur, scene.render.motion_blur_shutter = True, 1.0
    ours = alpha_profile(scene, tmp_path, "ours")
    scene.render.engine = "CYCLES"
    cycles = alpha_profile(scene, tmp_path, "cycles")
    scene.render.engine = "SPH_STOCHASTIC"
    ramp = np.count_nonzero((ours[16] > 0.05) & (ours[16] < 0.95))
    print(f"alpha RMSE against Cycles: blurred {rms_error(ours, cycles):.4f}, sharp {rms_error(sharp, cycles):.4f}; "
          f"ramp pixels {ramp}")
    assert ramp >= 10
    assert rms_error(ours, cycles) < 0.04
    assert rms_error(ours, cycles) < 0.4 * rms_error(sharp, cycles)
