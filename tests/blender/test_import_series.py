"""Several series as one multi-phase time series; particles reordered by the solver."""
import sys

import bpy
import numpy as np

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
