"""Issue 27: an animation render of a time series reads frame N+1's files in the background
while frame N renders; the frame change then only hands the arrays over. Counted through the
frame cache (readers/frames.py cache_info: misses are reads a frame change waited for)."""
import sys

import bpy
import numpy as np

from conftest import ADDON, add_camera, read_exr
from test_import_series import importer, write_fluid_series

FRAMES = 4


def frames_module():
    return sys.modules[ADDON + ".readers.frames"]


def series(scene, tmp_path, n=1500):
    paths, data = write_fluid_series(tmp_path, "Fluid", [n] * FRAMES, (0.3, 0.0, 0.3), 11)
    scene.frame_start, scene.frame_end = 1, FRAMES
    scene.frame_set(1)
    obj = importer()(bpy.context, [paths[0]])
    add_camera(scene)
    return obj, data


def points(obj):
    buf = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", buf)
    return buf.reshape(-1, 3)


def delta(before):
    now = frames_module().cache_info()
    return {k: now[k] - before[k] for k in ("hits", "misses", "read_ahead")}


def render_animation(scene, folder):
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = str(folder / "f_")
    bpy.ops.render.render(animation=True)
    return [read_exr(scene.render.frame_path(frame=f)) for f in range(1, FRAMES + 1)]


def test_animation_frames_come_from_the_read_ahead_and_match_a_render_without_it(scene, tmp_path):
    frames = frames_module()
    obj, _ = series(scene, tmp_path)
    try:
        frames.READ_AHEAD = True
        scene.frame_set(1)
        frames.wait_for_read_ahead()
        before = frames.cache_info()
        with_read_ahead = render_animation(scene, tmp_path / "a")
        frames.wait_for_read_ahead()
        d = delta(before)
        # no frame change waited for a read (Blender goes back to frame 1 at the end: a hit too)
        assert d["misses"] == 0 and d["hits"] >= FRAMES - 1 and d["read_ahead"] >= FRAMES - 2

        frames.READ_AHEAD = False
        frames.clear_cache()
        scene.frame_set(1)
        before = frames.cache_info()
        without = render_animation(scene, tmp_path / "b")
        d = delta(before)
        assert d["misses"] >= FRAMES - 1 and d["read_ahead"] == 0
    finally:
        frames.READ_AHEAD = True
    for a, b in zip(with_read_ahead, without):
        assert np.array_equal(a, b)                            # bit-identical frames
    assert not np.array_equal(with_read_ahead[0], with_read_ahead[1])     # the frames differ


def test_a_jump_past_the_guess_reads_the_right_frame(scene, tmp_path):
    frames = frames_module()
    obj, data = series(scene, tmp_path)
    scene.frame_set(1)                     # reads frame 2 ahead
    frames.wait_for_read_ahead()
    before = frames.cache_info()
    scene.frame_set(4)                     # not the guess: read now
    d = delta(before)
    assert d["misses"] == 1
    assert np.array_equal(points(obj), data[3])
    frames.wait_for_read_ahead()
    before = frames.cache_info()
    scene.frame_set(2)                     # the earlier guess is still good
    assert delta(before)["misses"] == 0
    assert np.array_equal(points(obj), data[1])


def test_the_read_ahead_follows_the_scene_frame_step(scene, tmp_path):
    frames = frames_module()
    obj, data = series(scene, tmp_path)
    scene.frame_step = 2                   # an animation render shows 1, 3, ...
    frames.clear_cache()
    scene.frame_set(2)
    scene.frame_set(1)
    frames.wait_for_read_ahead()
    before = frames.cache_info()
    scene.frame_set(3)
    assert delta(before)["misses"] == 0
    assert np.array_equal(points(obj), data[2])
