"""Issue 27: an animation render builds frame N+1's grid while frame N renders
(render_engine/next_frame.py). The prepared grid is used only when the frame's export is bit
for bit the particles it was built from: the frames are bit-identical to a render that builds
every grid itself, and a particle moved after the file was loaded makes the frame build its own.
Counted through particle_cache.counters."""
import sys

import bpy
import numpy as np
import pytest

from conftest import ADDON, read_exr
from test_import_series import importer, imported_series, write_fluid_series
from conftest import add_camera

FRAMES = 4


def module(name):
    return sys.modules[f"{ADDON}.{name}"]


def counts():
    return dict(module("render_engine.particle_cache").counters)


@pytest.fixture
def series(scene, tmp_path):
    obj, _ = imported_series(scene, tmp_path, FRAMES)
    engine = module("render_engine")
    module("render_engine.particle_cache").reset_counters()
    yield obj
    module("render_engine.next_frame").PREPARE_AHEAD = None
    engine.final_grids.release()


def render_animation(scene, folder, ahead):
    module("render_engine.next_frame").PREPARE_AHEAD = ahead
    module("render_engine").final_grids.release()
    module("render_engine.particle_cache").reset_counters()
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = str(folder / "f_")
    bpy.ops.render.render(animation=True)
    return [read_exr(scene.render.frame_path(frame=f)) for f in range(1, FRAMES + 1)], counts()


def test_animation_uses_the_grids_prepared_ahead_and_renders_the_same_frames(scene, series, tmp_path):
    ahead, c = render_animation(scene, tmp_path / "a", True)
    # frame 1 builds its grid; each later frame's was built while the one before rendered
    assert c["grids_ahead"] == FRAMES - 1 and c["grids_ahead_used"] == FRAMES - 1
    assert c["grid_builds"] == 1
    assert module("render_engine").last_render_stats["grid_prepared_ahead"]
    assert module("render_engine.next_frame").pipeline.job is None      # nothing left past the end

    own, c = render_animation(scene, tmp_path / "b", False)
    assert c["grids_ahead"] == 0 and c["grid_builds"] == FRAMES
    for a, b in zip(ahead, own):
        assert np.array_equal(a, b)                             # bit-identical frames
    assert not np.array_equal(ahead[1], ahead[2])               # the frames differ


def test_a_particle_moved_after_the_file_was_loaded_invalidates_the_prepared_grid(scene, series, tmp_path):
    def move(scene_, *_):
        if scene_.frame_current == 3:                           # after the series handler loaded it
            series.data.vertices[7].co.z += 0.05
            series.data.update()
    bpy.app.handlers.frame_change_post.append(move)
    try:
        ahead, c = render_animation(scene, tmp_path / "a", True)
        assert c["grids_ahead"] == FRAMES - 1 and c["grids_ahead_used"] == FRAMES - 2
        assert c["grid_builds"] == 2                            # frame 1 and the moved frame 3
        own, _ = render_animation(scene, tmp_path / "b", False)
    finally:
        bpy.app.handlers.frame_change_post.remove(move)
    for a, b in zip(ahead, own):
        assert np.array_equal(a, b)


def test_the_prediction_is_the_export_of_the_frame(scene, series):
    next_frame = module("render_engine.next_frame")
    frames = module("readers.frames")
    scene.frame_set(2)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    exported = module("render_engine.scene_export").export_particles(depsgraph)
    obj = next(o for o in module("render_engine.scene_export").sph_objects(depsgraph))
    path = series.sph_source.loaded_path
    predicted = next_frame.predicted_particles(next_frame._snapshot(obj), frames.load_frame(path))
    assert module("render_engine.particle_cache").same_grid_input(predicted, exported.particles)
    scene.frame_set(1)
    assert next_frame.next_file(scene, depsgraph)[1] == (path,)  # what frame 1 prepares
    scene.frame_set(FRAMES)
    assert next_frame.next_file(scene, bpy.context.evaluated_depsgraph_get()) is None    # the last frame


def test_by_default_only_a_device_that_is_not_the_host_cpu_prepares_ahead(scene, series, tmp_path):
    _, c = render_animation(scene, tmp_path / "a", None)
    on_host = module("render_engine").get_renderer(None).device.runs_on_host
    assert c["grids_ahead"] == (0 if on_host else FRAMES - 1)
    assert c["grid_builds"] == (FRAMES if on_host else 1)


def test_a_farm_render_prepares_the_frames_it_renders_and_not_those_it_skips(scene, series, tmp_path):
    blend, outputs = module("farm.blend"), module("farm.outputs")
    module("render_engine.next_frame").PREPARE_AHEAD = True
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(tmp_path / "render" / "f_")
    path = str(tmp_path / "series.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    assert blend.render_frames(path, "3", log=lambda _: None) == []        # frame 3 done earlier
    module("render_engine").final_grids.release()
    module("render_engine.particle_cache").reset_counters()
    assert blend.render_frames(path, "1-4", log=lambda _: None) == []      # python -m <package>.farm render
    c = counts()
    # frame 1 builds its own, 1 prepares 2 and 2 prepares 4: frame 3 is skipped, not prepared
    assert c["grids_ahead"] == 2 and c["grids_ahead_used"] == 2 and c["grid_builds"] == 1
    assert all(outputs.frame_state(str(tmp_path / "render" / f"f_{f:04d}.png")) == outputs.DONE for f in range(1, 5))


def test_no_grid_is_prepared_ahead_where_two_do_not_fit_the_device(scene, series, tmp_path, monkeypatch):
    engine = module("render_engine")
    renderer = engine.get_renderer(None)
    bpy.ops.render.render()                                     # a grid of this series, to size
    grid = engine.final_grids.grid
    need = (grid.count * renderer.BYTES_PER_PARTICLE
            + int(np.prod(grid.dims[:3].astype(np.int64))) * renderer.BYTES_PER_CELL)
    monkeypatch.setattr(type(renderer), "device_memory", lambda self: int(1.5 * need / 0.9))   # one fits
    _, c = render_animation(scene, tmp_path / "a", True)
    assert c["grids_ahead"] == 0 and c["grid_builds"] == FRAMES


@pytest.fixture
def fluids(scene, tmp_path):
    """Three fluids, one series each (a solver's output), imported together: one object, a
    phase per series, FRAMES frames; a gap in the third series at frame 3."""
    paths = [write_fluid_series(tmp_path, name, [700] * FRAMES, (0.3 + 0.45 * k, 0.0, 0.3), 11 + k)[0]
             for k, name in enumerate(("Water", "Oil", "Honey"))]
    scene.frame_start, scene.frame_end = 1, FRAMES
    scene.frame_set(1)
    obj = importer()(bpy.context, [p[0] for p in paths])
    assert obj.sph_source.series_count == 3
    add_camera(scene)
    module("render_engine.particle_cache").reset_counters()
    yield obj, paths
    module("render_engine.next_frame").PREPARE_AHEAD = None
    module("render_engine").final_grids.release()


def test_merged_series_are_predicted_as_the_series_handler_merges_them(scene, fluids, tmp_path):
    obj, paths = fluids
    next_frame = module("render_engine.next_frame")
    scene.frame_set(2)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    exported = module("render_engine.scene_export").export_particles(depsgraph)
    evaluated = next(iter(module("render_engine.scene_export").sph_objects(depsgraph)))
    files = tuple(p[1] for p in paths)
    predicted = next_frame.predicted_particles(next_frame._snapshot(evaluated), next_frame.frame_data(files, "AUTO"))
    assert module("render_engine.particle_cache").same_grid_input(predicted, exported.particles)
    assert len(set(exported.particles.phase_values)) == 3

    ahead, c = render_animation(scene, tmp_path / "a", True)
    assert c["grids_ahead"] == FRAMES - 1 and c["grids_ahead_used"] == FRAMES - 1 and c["grid_builds"] == 1
    own, _ = render_animation(scene, tmp_path / "b", False)
    for a, b in zip(ahead, own):
        assert np.array_equal(a, b)                             # bit-identical frames


def test_a_gap_in_one_series_is_not_prepared_ahead(scene, fluids, tmp_path):
    import os
    obj, paths = fluids
    # Honey has no file at frame 3, a gap of its numbering (a listed file it cannot read fails the frame)
    os.remove(paths[2][2])
    files = obj.sph_source.files
    files.remove(next(k for k, f in enumerate(files) if os.path.basename(f.path) == os.path.basename(paths[2][2])))
    ahead, c = render_animation(scene, tmp_path / "a", True)
    assert c["grids_ahead"] == FRAMES - 2 and c["grids_ahead_used"] == FRAMES - 2
    own, _ = render_animation(scene, tmp_path / "b", False)
    for a, b in zip(ahead, own):
        assert np.array_equal(a, b)


def test_a_series_whose_files_give_their_support_uses_the_grids_prepared_ahead(scene, tmp_path):
    """Support From Each File: the prediction takes the next file's support, as the frame's
    export does, in the property's single precision (it took the frame before's, then the
    file's double: every grid built ahead was dropped, each frame built its own), and renders
    the frames a cold render gives."""
    import fixtures_writers as fw
    rng = np.random.default_rng(4)
    base = rng.normal(0, 1, (3000, 3))
    for k, size in enumerate((1.0, 0.8, 0.6, 0.5)):
        p = base * size
        h = (rng.uniform(0.1, 0.2, 3000) * size).astype(np.float32)       # its mean not a float32
        fw.write_phantom_dump(tmp_path / f"cloud_{k:05d}", {"x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "h": h},
                              {"hfact": 1.2, "massoftype": [1e-5], "time": float(k)})
    assert bpy.ops.sph.import_particles(filepath=str(tmp_path / "cloud_00000")) == {"FINISHED"}
    assert bpy.context.active_object.sph_source.support_per_file
    scene.frame_start, scene.frame_end = 1, FRAMES
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    scene.sph.samples = 1
    try:
        scene.frame_set(1)
        ahead, c = render_animation(scene, tmp_path / "ahead", True)
        assert c["grids_ahead"] == FRAMES - 1 and c["grids_ahead_used"] == FRAMES - 1 and c["grid_builds"] == 1
        scene.frame_set(1)
        cold, _ = render_animation(scene, tmp_path / "cold", False)
        assert all(np.array_equal(a, b) for a, b in zip(ahead, cold))
    finally:
        module("render_engine.next_frame").PREPARE_AHEAD = None
        module("render_engine").final_grids.release()
