"""A file a series lists that cannot be read (cut short, deleted, a disk not mounted) fails the
final render of its frame, so an animation or the farm never writes a blank frame for data
that is there (docs/farm.md: a frame the engine reports an error for is not written); a gap of
the numbering, and the viewport, still show an empty frame with a warning."""
import os
import sys

import bpy
import numpy as np
import pytest

from conftest import ADDON, add_camera


def importer():
    return sys.modules[ADDON + ".operators.import_particles"].import_particles


def series(folder, numbers, n=300):
    rng = np.random.default_rng(5)
    paths = []
    for k, number in enumerate(numbers):
        paths.append(folder / f"run_{number:04d}.npz")
        np.savez(paths[-1], positions=rng.uniform(0, 0.5, (n, 3)).astype(np.float32))
    return [str(p) for p in paths]


@pytest.fixture
def run(scene, tmp_path):
    paths = series(tmp_path, [0, 1, 2, 4])                  # number 3 is a gap
    obj = importer()(bpy.context, [paths[0]])
    add_camera(scene)
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    scene.render.image_settings.file_format = "PNG"
    return obj, paths


def render_frame(scene, frame, path):
    scene.frame_set(frame)
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)


@pytest.mark.parametrize("damage", ["cut short", "deleted"])
def test_an_unreadable_file_fails_its_frame_and_writes_nothing(scene, tmp_path, run, damage):
    obj, paths = run
    if damage == "deleted":
        os.remove(paths[1])
    else:
        data = open(paths[1], "rb").read()
        open(paths[1], "wb").write(data[:len(data) // 3])
    scene.frame_set(2)
    assert len(obj.data.vertices) == 0                     # the viewport's empty frame, with its warning
    out = tmp_path / "frame2.png"
    with pytest.raises(RuntimeError, match="run_0001.npz.*the frame is not rendered"):
        render_frame(scene, 2, out)
    assert not out.exists()
    render_frame(scene, 1, tmp_path / "frame1.png")        # the other frames render
    assert (tmp_path / "frame1.png").exists()


def test_a_gap_of_the_numbering_still_renders_an_empty_frame(scene, tmp_path, run):
    render_frame(scene, 4, tmp_path / "gap.png")           # number 3: no file at all
    assert (tmp_path / "gap.png").exists()


def test_the_frame_renders_again_once_its_file_is_readable(scene, tmp_path, run):
    obj, paths = run
    data = open(paths[1], "rb").read()
    open(paths[1], "wb").write(data[:100])
    with pytest.raises(RuntimeError):
        render_frame(scene, 2, tmp_path / "bad.png")
    open(paths[1], "wb").write(data)                       # the disk came back
    render_frame(scene, 2, tmp_path / "good.png")
    assert (tmp_path / "good.png").exists() and len(obj.data.vertices) == 300


def test_a_series_shown_through_a_collection_instance_fails_its_frame_too(scene, tmp_path, run):
    """The series' collection excluded from the view layer and instanced by an Empty (the usual
    way to place an instance): its unread file fails the frame as the object's own would (the
    check looked at the view layer's objects only, and a blank frame was written)."""
    obj, paths = run
    source = bpy.data.collections.new("source")
    scene.collection.children.link(source)
    for collection in list(obj.users_collection):
        collection.objects.unlink(obj)
    source.objects.link(obj)
    bpy.context.view_layer.layer_collection.children["source"].exclude = True
    empty = bpy.data.objects.new("placed", None)
    empty.instance_type, empty.instance_collection = "COLLECTION", source
    scene.collection.objects.link(empty)
    data = open(paths[1], "rb").read()
    open(paths[1], "wb").write(data[:len(data) // 3])
    with pytest.raises(RuntimeError, match="run_0001.npz"):
        render_frame(scene, 2, tmp_path / "frame2.png")
    assert not (tmp_path / "frame2.png").exists()
