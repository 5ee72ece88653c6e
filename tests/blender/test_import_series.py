"""Several series as one multi-phase time series; particles reordered by the solver."""
import os
import sys

import bpy
import numpy as np
import pytest

from conftest import ADDON, add_camera, render_to_exr


def importer():
    return sys.modules[ADDON + ".operators.import_particles"].import_particles


def write_fluid_series(tmp_path, name, counts, offset, seed):
    """A SPlisHSPlasH-like series: positions and velocity, no phase attribute."""
    rng = np.random.default_rng(seed)
    paths, data = [], []
    for k, n in enumerate(counts):
        pos = (rng.uniform(0, 0.4, (n, 3)) + offset).astype(np.float32)
        vel = rng.normal(0, 1, (n, 3)).astype(np.float32)
        p = tmp_path / f"ParticleData_{name}_{k + 1}.npz"
        np.savez(p, x=pos[:, 0], y=pos[:, 1], z=pos[:, 2], velocity=vel)
        paths.append(str(p))
        data.append(pos)
    return paths, data


def points(obj):
    n = len(obj.data.vertices)
    buf = np.empty(n * 3, np.float32)
    obj.data.vertices.foreach_get("co", buf)
    phase = np.empty(n, np.int32)
    if n:
        obj.data.attributes[obj.sph.phase_attribute].data.foreach_get("value", phase)
    return buf.reshape(n, 3), phase


def test_two_series_become_one_object_with_one_phase_per_series(scene, tmp_path):
    fluid_a, pos_a = write_fluid_series(tmp_path, "Fluid", [100, 120, 140], (0, 0, 0), 1)
    fluid_b, pos_b = write_fluid_series(tmp_path, "Air", [50, 40, 30], (0.5, 0, 0), 2)
    scene.frame_start = 1
    scene.frame_set(1)
    before = (len(bpy.data.objects), len(bpy.data.meshes))
    obj = importer()(bpy.context, [fluid_a[0], fluid_b[0]])
    assert (len(bpy.data.objects), len(bpy.data.meshes)) == (before[0] + 1, before[1] + 1)
    assert obj.sph_source.series_count == 2 and obj.sph_source.is_sequence
    assert sorted(m.value for m in obj.sph.phases) == [0, 1]
    for frame in (1, 2, 3, 2):
        scene.frame_set(frame)
        pos, phase = points(obj)
        k = frame - 1
        expect = np.concatenate([pos_a[k], pos_b[k]])
        assert len(pos) == len(expect)
        np.testing.assert_array_equal(pos, expect)
        assert (phase == 0).sum() == len(pos_a[k]) and (phase == 1).sum() == len(pos_b[k])
    # one series missing a frame: the other still shows, no exception
    import os
    os.remove(fluid_b[2])
    scene.frame_set(3)
    pos, phase = points(obj)
    assert len(pos) == len(pos_a[2]) and np.all(phase == 0)


def test_multi_series_renders_two_phases(scene, tmp_path):
    fluid_a, _ = write_fluid_series(tmp_path, "Fluid", [400, 400], (0, 0, 0), 3)
    fluid_b, _ = write_fluid_series(tmp_path, "Air", [400, 400], (0.5, 0, 0), 4)
    obj = importer()(bpy.context, [fluid_a[0], fluid_b[0]])
    obj.sph.support_radius = 0.12
    add_camera(scene, (0.45, -2.5, 0.2))
    bpy.context.view_layer.update()
    img = render_to_exr(scene, str(tmp_path / "two.exr"))
    assert np.isfinite(img).all()
    stats = sys.modules[ADDON].render_engine.last_render_stats
    assert stats["phases"] == 2 and stats["particles"] == 800


def test_particles_reordered_by_the_solver_are_sorted_by_id(scene, tmp_path):
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 1, (200, 3)).astype(np.float32)
    ids = np.arange(200, dtype=np.int32)
    paths = []
    for k in range(2):
        order = rng.permutation(200)
        p = tmp_path / f"Part_{k:04d}.npz"
        np.savez(p, x=pos[order, 0], y=pos[order, 1], z=pos[order, 2], Idp=ids[order])
        paths.append(str(p))
    scene.frame_start = 1
    scene.frame_set(1)
    obj = importer()(bpy.context, [paths[0]])
    for frame in (1, 2):
        scene.frame_set(frame)
        n = len(obj.data.vertices)
        buf = np.empty(n * 3, np.float32)
        obj.data.vertices.foreach_get("co", buf)
        np.testing.assert_array_equal(buf.reshape(n, 3), pos)      # same order every frame


def test_next_frame_is_read_ahead_in_the_background(scene, tmp_path):
    sequence = sys.modules[ADDON + ".readers.frames"]
    paths, _ = write_fluid_series(tmp_path, "Fluid", [3000, 3000, 3000], (0, 0, 0), 5)
    scene.frame_start = 1
    scene.frame_set(1)
    sequence.clear_cache()
    obj = importer()(bpy.context, [paths[0]])
    scene.frame_set(2)                      # frame 2 read now; frame 3 is read ahead
    sequence.wait_for_read_ahead()
    misses = sequence.cache_info()["misses"]
    scene.frame_set(3)
    assert sequence.cache_info()["misses"] == misses       # served from the cache
    assert len(obj.data.vertices) == 3000


def imported_series(scene, tmp_path, frames: int):
    """A numbered fluid series of ``frames`` files of 1500 particles imported as a user does,
    the scene's frame range set to it at frame 1, a camera added and the kept grid released
    (the animation tests' starting point)."""
    paths, data = write_fluid_series(tmp_path, "Fluid", [1500] * frames, (0.3, 0.0, 0.3), 5)
    scene.frame_start, scene.frame_end = 1, frames
    scene.frame_set(1)
    obj = importer()(bpy.context, [paths[0]])
    add_camera(scene)
    sys.modules[f"{ADDON}.render_engine"].final_grids.release()
    return obj, data


def write_numbered(folder, numbers, width=5, n=300):
    """npz files ``run_<number>.npz`` (zero-padded to ``width``), file k's particles at x = k."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    paths = []
    for k, number in enumerate(numbers):
        pos = rng.uniform(0, 0.5, (n, 3)).astype(np.float32) + np.float32([k, 0, 0])
        paths.append(folder / f"run_{number:0{width}d}.npz")
        np.savez(paths[-1], positions=pos)
    return [str(p) for p in paths]


def test_files_numbered_by_irregular_iteration_counts_are_one_frame_each(scene, tmp_path):
    """PySPH numbers its dumps by iteration (an adaptive time step's output times and a final
    dump): 0, 200, 370, 543 are four frames, not 544 of which 540 are empty."""
    paths = write_numbered(tmp_path, [0, 200, 370, 543])
    warnings = []
    obj = importer()(bpy.context, [paths[0]], warnings=warnings)
    seq = obj.sph_source
    assert [f.number for f in seq.files] == [0, 1, 2, 3] and seq.number_step == 1
    assert any("numbered irregularly (0, 200, 370, 543)" in w for w in warnings)
    for frame in range(1, 5):
        scene.frame_set(frame)
        xyz = np.empty(len(obj.data.vertices) * 3, np.float32)
        obj.data.vertices.foreach_get("co", xyz)
        assert len(xyz) == 900 and xyz[0::3].min() >= frame - 1   # file k's particles at x = k


def test_a_final_dump_off_the_step_is_its_own_frame(scene, tmp_path):
    """PySPH dumps every pfreq-th iteration and once more at the last one: 0, 100, ..., 1000, then
    1050. The step stays 100 (the numbers' gcd, 50, left every other frame empty), the final dump
    is the frame after 1000's, and a file missing from the regular part is still an empty frame."""
    numbers = [n for n in range(0, 1001, 100) if n != 300] + [1050]
    paths = write_numbered(tmp_path, numbers)
    warnings = []
    obj = importer()(bpy.context, [paths[0]], warnings=warnings)
    seq = obj.sph_source
    assert seq.number_step == 100 and sys.modules[f"{ADDON}.scene_data.series"].frame_range(seq) == (1, 12)
    assert any("_01050.npz: its number 1050 is off the series' step of 100" in w for w in warnings)
    shown = []
    for frame in range(1, 13):
        scene.frame_set(frame)
        xyz = np.empty(len(obj.data.vertices) * 3, np.float32)
        obj.data.vertices.foreach_get("co", xyz)
        shown.append(int(xyz[0::3].min()) if len(xyz) else None)        # file k's particles at x = k
    assert shown == [0, 1, 2, None, 3, 4, 5, 6, 7, 8, 9, 10]


def test_a_regular_series_with_a_gap_keeps_its_empty_frames(scene, tmp_path):
    paths = write_numbered(tmp_path, [0, 10, 20, 50, 60])
    obj = importer()(bpy.context, [paths[0]])
    assert [f.number for f in obj.sph_source.files] == [0, 10, 20, 50, 60]
    assert obj.sph_source.number_step == 10


def test_of_two_files_with_one_number_the_one_written_as_the_picked_file_is_shown(scene, tmp_path):
    padded = write_numbered(tmp_path, [0, 1, 2], width=4)
    np.savez(tmp_path / "run_1.npz", positions=np.full((5, 3), 9.0, np.float32))   # the same number, unpadded
    obj = importer()(bpy.context, [padded[0]])
    assert [os.path.basename(f.path) for f in obj.sph_source.files] == ["run_0000.npz", "run_0001.npz",
                                                                         "run_0002.npz"]


def test_a_folder_import_leaves_out_a_table_that_is_not_particles(scene, tmp_path):
    """PySPH writes profile_info.csv (rank, level, function, calls, time) beside its output."""
    write_numbered(tmp_path, [0, 100, 200])
    (tmp_path / "profile_info.csv").write_text("rank,level,function,calls,time\n0,0,integrate,10,1.5\n")
    warnings = []
    obj = importer()(bpy.context, [str(tmp_path)], warnings=warnings)
    assert len(obj.sph_source.files) == 3
    assert any("profile_info.csv" in w and "left out of the folder's import" in w for w in warnings)
    with pytest.raises(Exception, match="no position columns"):         # picked itself: refused
        importer()(bpy.context, [str(tmp_path / "profile_info.csv")])


def test_motion_blur_spans_the_files_a_scene_frame_advances(scene, tmp_path):
    """Velocity in units per second over a scene frame: with the series' Frame Step 2 a scene
    frame is two files' time, so the particles move twice as far over the shutter."""
    paths, _ = write_fluid_series(tmp_path, "Fluid", [200] * 4, (0.0, 0.0, 0.0), 8)
    obj = importer()(bpy.context, [paths[0]])
    export = sys.modules[f"{ADDON}.render_engine.scene_export"].export_particles
    fps = scene.render.fps / scene.render.fps_base
    step_one = export(bpy.context.evaluated_depsgraph_get(), motion=True).displacement
    velocity = np.load(paths[0])["velocity"]
    np.testing.assert_allclose(step_one, velocity / fps, rtol=1e-6)
    obj.sph_source.frame_step = 2
    step_two = export(bpy.context.evaluated_depsgraph_get(), motion=True).displacement
    np.testing.assert_allclose(step_two, 2 * step_one, rtol=1e-6)


def test_a_binding_edit_shows_the_file_of_the_frame_at_once(scene, tmp_path):
    """Frame Offset, Frame Step and Start Frame change which file the frame shows: the mesh (and
    so the viewport and the panel's Now: line) follows at once, not at the next frame change."""
    paths = write_numbered(tmp_path, range(6), width=4)
    obj = importer()(bpy.context, [paths[0]])
    seq = obj.sph_source
    scene.frame_set(seq.frame_start + 5)
    assert os.path.basename(seq.loaded_path) == "run_0005.npz"
    seq.frame_offset = 3
    assert os.path.basename(seq.loaded_path) == "run_0002.npz"
    xyz = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", xyz)
    assert 2 <= xyz[0::3].min() < 3                                  # file 2's particles, at x = 2
    seq.frame_offset, seq.frame_step = 0, 2
    assert os.path.basename(seq.loaded_path) == "run_0005.npz"      # (5 x 2) past the last: the last
    seq.frame_start = scene.frame_current
    assert os.path.basename(seq.loaded_path) == "run_0000.npz"


def test_phases_that_appear_later_get_their_rows_and_keep_their_mattes(scene, tmp_path):
    """Frame 1 holds phase 1, frame 2 phases 0 and 1, frame 3 phases 0, 1, 2 (an inflow that
    starts later): the import gives every phase its row (it read frame 1's only, the others
    rendered grey, unsaid), and Phase Matte N holds one phase in every frame (matte 1 was
    phase 1 in frame 1 and phase 0 after)."""
    from conftest import read_exr_passes, render_multilayer_header
    g = (np.arange(10) + 0.5) / 10
    lattice = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    held = {1: [1], 2: [0, 1], 3: [0, 1, 2]}
    for frame, values in held.items():
        band = np.minimum((lattice[:, 0] * len(values)).astype(int), len(values) - 1)
        np.savez(tmp_path / f"part_{frame}.npz", x=lattice[:, 0], y=lattice[:, 1], z=lattice[:, 2],
                 phase=np.asarray(values)[band].astype(np.int32))
    scene.frame_set(1)
    notes = []
    obj = importer()(bpy.context, [str(tmp_path / "part_1.npz")], notes=notes)
    assert sorted(m.value for m in obj.sph.phases) == [0, 1, 2]
    assert any("phases 0, 2 appear in later files (first in part_2.npz)" in n for n in notes), notes
    add_camera(scene)
    scene.render.film_transparent = True
    layer = scene.view_layers[0]
    layer.sph.use_pass_phase_mattes = True
    seen = {}
    for frame in held:
        scene.frame_set(frame)
        render_multilayer_header(scene, str(tmp_path / f"mattes_{frame}.exr"))
        exr = read_exr_passes(str(tmp_path / f"mattes_{frame}.exr"))
        seen[frame] = [float(exr[f"{layer.name}.Phase Matte {k}"].max()) > 0.05 for k in (1, 2, 3)]
    assert seen == {1: [False, True, False], 2: [True, True, False], 3: [True, True, True]}


def test_a_file_bound_off_its_name_s_number_is_described_so(scene, tmp_path):
    """A final dump off the step is stored at the number the binding gives it (one step past
    its neighbour, 400 for _350): the property's tooltip says what it holds, the name says the
    file's own (the Source panel shows the names)."""
    paths = write_numbered(tmp_path, [0, 100, 200, 300, 350])
    seq = importer()(bpy.context, [paths[0]]).sph_source
    last = seq.files[-1]
    assert last.number == 400 and last.path.endswith("run_00350.npz")
    tooltip = type(last).bl_rna.properties["number"].description
    assert "Frame number in the file name" not in tooltip
    assert "off the series' step" in tooltip and "rank" in tooltip
