"""The interior cache's lattice spacing per preset (RenderSettings.cache_cells: Fast 3 grid
cells, Quality 2, Custom the default) from the Blender side: render_settings() carries it, the
next frame's grid is built ahead at the frame's spacing (so the frame does not rebuild it), and
a kept grid rendered with Fast, then Quality, then Fast builds each spacing's cache once."""
import sys

import bpy
import pytest

from conftest import ADDON
from test_import_series import imported_series

FRAMES = 3


def module(name):
    return sys.modules[f"{ADDON}.{name}"]


@pytest.fixture
def builds(monkeypatch):
    """Every build_interior_cache call: (spacing asked, spacing the grid's cache had, built
    ahead, whether it built a cache: not the one it had or one kept at another spacing)."""
    cache = module("kernels.cache")
    real, calls = cache.build_interior_cache, []

    def recording(grid, defines, cells=cache.CACHE_CELLS, cancel=None):
        import inspect
        import threading
        if any(frame.filename.endswith("self_check.py") for frame in inspect.stack()[1:3]):
            return real(grid, defines, cells, cancel)      # a cold process's device check, not a frame's
        had = int(grid.cache_dims[3])
        kept = [grid.cache_values] + [values for values, _, _ in grid.spare_caches.values()]
        made = real(grid, defines, cells, cancel)
        built = all(grid.cache_values is not values for values in kept)
        calls.append((int(cells), had, threading.current_thread().name.startswith("sph-next"), built))
        return made

    monkeypatch.setattr(cache, "build_interior_cache", recording)
    monkeypatch.setattr(module("kernels.renderer"), "build_interior_cache", recording)
    return calls


@pytest.fixture
def series(scene, tmp_path):
    obj, _ = imported_series(scene, tmp_path, FRAMES)
    engine = module("render_engine")
    yield obj
    module("render_engine.next_frame").PREPARE_AHEAD = None
    engine.final_grids.release()


def test_each_preset_carries_its_spacing(scene):
    from kernels.constants import CACHE_CELLS
    final = module("render_engine.final")
    expect = {"FAST": 3, "QUALITY": 2, "REFERENCE": 2, "CUSTOM": CACHE_CELLS}
    for preset, cells in expect.items():
        scene.sph.preset = preset
        assert final.render_settings(scene).cache_cells == cells
    assert CACHE_CELLS == 2


def test_the_next_frame_is_built_ahead_at_the_frames_spacing(scene, series, tmp_path, builds):
    scene.sph.preset = "FAST"
    module("render_engine.next_frame").PREPARE_AHEAD = True
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.filepath = str(tmp_path / "f_")
    bpy.ops.render.render(animation=True)
    ahead = [c for c in builds if c[2]]
    assert len(ahead) == FRAMES - 1 and all(c[:2] == (3, 0) for c in ahead)     # fresh grids, at 3
    frames = [c for c in builds if not c[2]]
    assert frames[0][:2] == (3, 0)                               # frame 1 builds its own
    assert all(c[:2] == (3, 3) for c in frames[1:])              # later frames find theirs built


def test_a_kept_grid_builds_each_presets_cache_once(scene, series, tmp_path, builds):
    module("render_engine.next_frame").PREPARE_AHEAD = False
    scene.render.filepath = str(tmp_path / "still.png")
    for preset in ("FAST", "FAST", "QUALITY", "FAST", "QUALITY"):
        scene.sph.preset = preset
        bpy.ops.render.render(write_still=True)
    # one grid throughout (each call finds the spacing the one before used): built at 3, kept,
    # built at 2, switched back to 3's, then to 2's
    assert [(c[0], c[1], c[3]) for c in builds] == [(3, 0, True), (3, 3, False), (2, 3, True), (3, 2, False),
                                                    (2, 3, False)]
