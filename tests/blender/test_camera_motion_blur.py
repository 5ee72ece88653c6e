"""Render › Motion Blur of a moving camera (render_engine/final.py _shutter_poses: the scene
evaluated at the shutter's open and close; kernels/motion.py camera_at): a cube's edges blur
as Cycles' do in the same bpy, a still camera leaves the frame unblurred, and the frame's own
particles are kept while the scene is evaluated at the shutter's subframes."""
import bpy
import numpy as np

from conftest import ADDON, particle_block, render_to_exr
from kernels.image_error import rms_error
from test_meshes import mesh_object, principled


def moving_camera_scene(scene, travel=0.4):
    """A unit cube seen by an orthographic camera that moves along x by ``travel`` over each
    frame (linear keys at frames 1 and 3), rendered at frame 2; the particles far below."""
    particle_block(scene, offset=(0.0, 0.0, -50.0))
    corners = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
    mesh_object(scene, "cube", corners, [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4),
                                         (1, 5, 7, 3)], principled("grey", (0.8, 0.8, 0.8)), 1)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.data.type, cam.data.ortho_scale, cam.data.clip_end = "ORTHO", 3.0, 100.0
    scene.collection.objects.link(cam)
    scene.camera = cam
    keyed_along_x(cam, (0.0, 0.0, 10.0), travel)
    frame_two_at_48x32(scene)
    return cam


def keyed_along_x(obj, at, travel):
    """Linear location keys at frames 1 and 3, ``travel`` along x a frame about ``at``."""
    for frame, x in ((1, -travel), (3, travel)):
        obj.location = (at[0] + x, at[1], at[2])
        obj.keyframe_insert("location", frame=frame)
    action = obj.animation_data.action
    curves = action.fcurves if hasattr(action, "fcurves") else [c for layer in action.layers for strip in layer.strips
                                                                  for bag in strip.channelbags for c in bag.fcurves]
    for curve in curves:
        for key in curve.keyframe_points:
            key.interpolation = "LINEAR"


def frame_two_at_48x32(scene):
    """Frame 2, 48 x 32 transparent, the Reference at 32 passes against Cycles' 64 samples."""
    scene.frame_set(2)
    scene.render.resolution_x, scene.render.resolution_y = 48, 32
    scene.render.film_transparent = True
    scene.sph.preset, scene.sph.samples = "REFERENCE", 32
    scene.cycles.samples, scene.cycles.use_denoising, scene.cycles.device = 64, False, "CPU"
    scene.cycles.use_adaptive_sampling = False


def alpha(scene, tmp_path, name, engine="SPH_STOCHASTIC"):
    scene.render.engine = engine
    out = render_to_exr(scene, str(tmp_path / f"{name}.exr"))[..., 3].astype(np.float64)
    scene.render.engine = "SPH_STOCHASTIC"
    return out


def test_a_moving_cameras_blur_is_cycles(scene, tmp_path):
    """The camera moves 0.4 units (6.4 pixels) over the shutter of one frame: the cube's left
    and right edges spread over that width in both engines; its coverage matches Cycles'
    many times closer than the unblurred frame does."""
    moving_camera_scene(scene)
    sharp = alpha(scene, tmp_path, "sharp")
    scene.render.use_motion_blur, scene.render.motion_blur_shutter = True, 1.0
    ours = alpha(scene, tmp_path, "ours")
    cycles = alpha(scene, tmp_path, "cycles", "CYCLES")
    row = ours[16]
    ramp = np.count_nonzero((row > 0.05) & (row < 0.95))
    print(f"alpha RMSE against Cycles: blurred {rms_error(ours, cycles):.4f}, sharp {rms_error(sharp, cycles):.4f}; "
          f"pixels in the ramps of a row {ramp} (sharp {np.count_nonzero((sharp[16] > 0.05) & (sharp[16] < 0.95))})")
    assert ramp >= 10                                   # two edges of about 6 pixels each
    assert rms_error(ours, cycles) < 0.04                                # measured 0.027
    assert rms_error(ours, cycles) < 0.4 * rms_error(sharp, cycles)      # measured 0.25


def test_a_still_camera_and_the_frames_particles_stay_as_they_are(scene, tmp_path, monkeypatch):
    """With Motion Blur on and nothing moving the frame is the unblurred one bit for bit, and
    the frame changes of the shutter's evaluation (RenderEngine.frame_set) do not reach the
    sequence handler (series.holding_frame): it looks at the sequence objects no more often
    than in the frame without blur, and the scene is back at its frame."""
    cam = moving_camera_scene(scene, travel=0.0)
    series = __import__(f"{ADDON}.scene_data.series", fromlist=["sequence_objects"])
    looks = []
    original = series.sequence_objects
    monkeypatch.setattr(series, "sequence_objects", lambda *a, **k: looks.append(1) or original(*a, **k))
    sharp = alpha(scene, tmp_path, "sharp")
    without = len(looks)
    scene.render.use_motion_blur, scene.render.motion_blur_shutter = True, 1.0
    assert np.array_equal(alpha(scene, tmp_path, "blurred"), sharp)
    assert len(looks) - without == without
    assert scene.frame_current == 2 and abs(cam.location.x) < 1e-9
    # unheld, the shutter's open, close and the way back to the frame would each reach it
    from contextlib import nullcontext
    before = len(looks)
    monkeypatch.setattr(series, "holding_frame", nullcontext)
    alpha(scene, tmp_path, "unheld")
    assert len(looks) - before >= without + 3


def test_a_camera_without_animation_is_not_evaluated_at_the_shutter(scene, tmp_path, monkeypatch):
    """No keys, drivers, constraints or animated parent: the shutter's evaluation (three
    depsgraph updates) is skipped; a keyed parent makes the camera move again."""
    from contextlib import contextmanager
    cam = moving_camera_scene(scene, travel=0.0)
    cam.animation_data_clear()
    series = __import__(f"{ADDON}.scene_data.series", fromlist=["holding_frame"])
    entered = []
    original = series.holding_frame

    @contextmanager
    def counted():
        entered.append(1)
        with original():
            yield
    monkeypatch.setattr(series, "holding_frame", counted)
    scene.render.use_motion_blur = True
    alpha(scene, tmp_path, "static")
    assert not entered
    rig = bpy.data.objects.new("rig", None)
    scene.collection.objects.link(rig)
    cam.parent = rig
    rig.keyframe_insert("location", frame=1)
    alpha(scene, tmp_path, "parented")
    assert entered == [1]
