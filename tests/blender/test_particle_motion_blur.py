"""Render › Motion Blur of the particles through Blender: the velocity attribute, its unit and
scale and the scene's frame rate give each particle's motion over a frame; the Shutter and
its Position the times the passes render them at (kernels/motion.py; its statistics are
tests/test_motion_blur.py's)."""
from types import SimpleNamespace

import bpy
import numpy as np

from conftest import ADDON, add_camera, particle_block, read_exr_passes, render_multilayer_header, render_to_exr


def moving_block(scene, velocity=(0.9, 0.0, 0.3)):
    obj, m = particle_block(scene)
    m.emission, m.absorption = 1.0, 1.0
    attr = obj.data.attributes.new("velocity", "FLOAT_VECTOR", "POINT")
    attr.data.foreach_set("vector", np.tile(np.asarray(velocity, np.float32), len(obj.data.vertices)))
    add_camera(scene)
    scene.render.film_transparent = True
    scene.sph.preset, scene.sph.samples, scene.sph.seed = "REFERENCE", 1, 2
    scene.render.fps, scene.render.fps_base = 24, 1.0
    return obj


def rgba(scene, tmp_path, name):
    return render_to_exr(scene, str(tmp_path / f"{name}.exr")).astype(np.float64)


def move_to_first_pass_time(scene, obj, displacement):
    """Moves obj's vertices by displacement (one frame's) x the time of the shutter (the
    scene's) that a render's first pass renders at (its seed's), and turns motion blur off:
    the still frame of what that pass saw. Returns the time."""
    motion = __import__(f"{ADDON}.kernels.motion", fromlist=["Motion"])
    r = scene.render
    t = motion.Motion.from_shutter(displacement[None], r.motion_blur_shutter, r.motion_blur_position).time(0, scene.sph.seed)
    pos = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", pos)
    obj.data.vertices.foreach_set("co", (pos.reshape(-1, 3) + np.float32(t) * displacement).ravel())
    obj.data.update()
    r.use_motion_blur = False
    return t


def test_a_pass_renders_the_particles_at_its_time_of_the_shutter(scene, tmp_path):
    """One pass with the shutter open from the frame (Start, 0.8 frames): the particles moved
    by velocity x scale / fps x the pass's time, exactly."""
    obj = moving_block(scene)
    obj.sph.velocity_unit, obj.sph.velocity_scale = "SECOND", 2.0
    scene.render.use_motion_blur, scene.render.motion_blur_shutter = True, 0.8
    scene.render.motion_blur_position = "START"
    blurred = rgba(scene, tmp_path, "blurred")
    t = move_to_first_pass_time(scene, obj, np.asarray((0.9, 0.0, 0.3), np.float32) * np.float32(2.0 / 24))
    assert 0.05 < t < 0.75
    there = rgba(scene, tmp_path, "there")
    np.testing.assert_array_equal(blurred, there)


def column_density(scene, tmp_path, name):
    path = str(tmp_path / f"{name}.exr")
    render_multilayer_header(scene, path)
    return next(v for k, v in read_exr_passes(path).items() if k.endswith(".Column Density"))


def test_the_column_density_pass_is_blurred_as_the_image(scene, tmp_path):
    """The Column Density pass under motion blur: its pass is the column of the particles
    where the image's pass renders them (moved to its time of the shutter), exactly, and not
    the column of the particles at the frame."""
    obj = moving_block(scene, velocity=(6.0, 0.0, 0.0))
    scene.sph.use_pass_column_density = True
    still = column_density(scene, tmp_path, "still")
    scene.render.use_motion_blur, scene.render.motion_blur_shutter = True, 0.8
    scene.render.motion_blur_position = "START"
    blurred = column_density(scene, tmp_path, "blurred")
    move_to_first_pass_time(scene, obj, np.asarray((6.0, 0.0, 0.0), np.float32) * np.float32(1.0 / 24))
    there = column_density(scene, tmp_path, "there")
    assert blurred.max() > 0
    np.testing.assert_array_equal(blurred, there)
    assert np.abs(blurred - still).max() > 0.1 * still.max()


def test_motion_blur_widens_along_the_motion_and_needs_a_velocity(scene, tmp_path, capfd):
    """Sixteen passes over a shutter of a frame: the block's opacity spreads along its motion
    (x, across the image) and not across it; without a velocity attribute the frame is the
    unblurred one, and the report says why."""
    obj = moving_block(scene, velocity=(12.0, 0.0, 0.0))       # half a unit over the frame
    scene.sph.samples = 16
    still = rgba(scene, tmp_path, "still")[..., 3]
    scene.render.use_motion_blur, scene.render.motion_blur_shutter = True, 1.0
    blurred = rgba(scene, tmp_path, "blurred")[..., 3]
    wide = lambda alpha, axis: np.count_nonzero(alpha.max(axis=axis) > 0.02)
    assert wide(blurred, 0) > wide(still, 0) + 3                  # columns: along x
    assert abs(wide(blurred, 1) - wide(still, 1)) <= 1           # rows: across it
    assert abs(blurred.sum() - still.sum()) < 0.02 * still.sum()
    obj.sph.velocity_attribute = "vel"
    capfd.readouterr()
    unmoved = rgba(scene, tmp_path, "unmoved")[..., 3]
    assert "not motion blurred" in capfd.readouterr().out
    np.testing.assert_array_equal(unmoved, still)


class _Layout:
    """Records the properties a panel draws."""

    def __init__(self, log):
        self.log, self.use_property_split, self.active = log, False, True

    def column(self, **_):
        return self

    def label(self, **_):
        pass

    def prop(self, data, name, **_):
        assert hasattr(data, name), name
        self.log.append(name)


def test_the_motion_blur_settings_are_shown_for_this_engine(scene):
    """Cycles' and EEVEE's Motion Blur panels show only for their engines: SPH Motion Blur
    draws the scene's own settings (the toggle in its header, Position and Shutter)."""
    panel = bpy.types.RENDER_PT_sph_motion_blur
    scene.render.engine = "SPH_STOCHASTIC"
    assert panel.poll(SimpleNamespace(engine=scene.render.engine))
    log = []
    context = SimpleNamespace(scene=scene)
    panel.draw_header(SimpleNamespace(layout=_Layout(log)), context)
    panel.draw(SimpleNamespace(layout=_Layout(log)), context)
    assert log == ["use_motion_blur", "motion_blur_position", "motion_blur_shutter"]


def test_motion_that_is_not_blurred_is_said(scene, tmp_path, capfd):
    """A particle object's keyed transform and a mesh's keyed shape keys move over the shutter
    but are not blurred here (Cycles blurs both): the render says so, once each; a still scene
    says nothing."""
    obj = moving_block(scene)
    scene.render.use_motion_blur = True
    rgba(scene, tmp_path, "still")
    assert "is not motion blurred here" not in capfd.readouterr().out
    obj.keyframe_insert("location", frame=1)
    obj.location.x += 0.5
    obj.keyframe_insert("location", frame=3)
    cube = bpy.data.objects.new("cube", bpy.data.meshes.new("cube"))
    cube.data.from_pydata([(2, 2, 0), (3, 2, 0), (3, 3, 0)], [], [(0, 1, 2)])
    scene.collection.objects.link(cube)
    cube.shape_key_add(name="Basis")
    key = cube.shape_key_add(name="moved")
    key.value = 0.0
    key.keyframe_insert("value", frame=1)
    key.value = 1.0
    key.keyframe_insert("value", frame=3)
    scene.frame_set(2)
    rgba(scene, tmp_path, "moving")
    out = capfd.readouterr().out
    assert "object 'block': its animated transform is not motion blurred here" in out
    assert "object 'cube': its shape keys' deformation is not motion blurred here" in out
