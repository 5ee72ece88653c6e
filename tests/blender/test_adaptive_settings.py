"""Cycles' adaptive sampling settings in the add-on: drawn in the render panel (Noise
Threshold with its checkbox, Min Samples, Time Limit), translated by render_settings(), and an
F12 render obeys them (counts of passes, no wall-clock assertion); detail first's settings
likewise, and its F12 image is the plain one's."""
import sys
from types import SimpleNamespace

import bpy
import numpy as np

from conftest import ADDON


class _Layout:
    """Records the properties a panel draws (enough of UILayout for the render panel)."""

    def __init__(self, log):
        self.log = log
        self.use_property_split = self.use_property_decorate = self.active = self.enabled = False

    def column(self, **_):
        return self

    row = box = column

    def label(self, **_):
        pass

    def operator(self, *_, **__):
        pass

    def prop(self, data, name, **_):
        assert hasattr(data, name), name
        self.log.append(name)


def test_the_settings_are_drawn_and_reach_the_renderer(scene):
    log = []
    bpy.types.RENDER_PT_sph_sampling.draw(SimpleNamespace(layout=_Layout(log)), SimpleNamespace(scene=scene))
    assert {"use_adaptive_sampling", "adaptive_threshold", "adaptive_min_samples", "time_limit"} <= set(log)
    final = sys.modules[ADDON].render_engine.final
    st = final.render_settings(scene)
    assert not st.use_adaptive_sampling and st.time_limit == 0.0          # off by default, as in Cycles
    s = scene.sph
    s.use_adaptive_sampling, s.adaptive_threshold, s.adaptive_min_samples, s.time_limit = True, 0.05, 7, 12.5
    for preset in ("FAST", "QUALITY", "REFERENCE", "CUSTOM"):
        s.preset = preset
        st = final.render_settings(scene)
        assert st.use_adaptive_sampling and st.adaptive_min_samples == 7
        assert abs(st.adaptive_threshold - 0.05) < 1e-7 and st.time_limit == 12.5


def test_f12_stops_where_the_settings_say(scene):
    final = sys.modules[ADDON].render_engine.final
    bpy.ops.sph.add_demo_dataset(count=20000)
    s = scene.sph
    s.preset, s.samples = "REFERENCE", 12
    s.use_adaptive_sampling, s.adaptive_threshold, s.adaptive_min_samples = True, 1.0, 4
    bpy.ops.render.render()
    counts = final.last_render_stats["samples_per_pixel"]
    assert final.last_render_stats["passes_done"] == 4 and np.all(counts == 4)      # all converged at once
    s.adaptive_threshold = 0.0005
    bpy.ops.render.render()
    counts = final.last_render_stats["samples_per_pixel"]
    assert counts.min() == 4 and counts.max() == 12 and final.last_render_stats["passes_done"] == 12
    # a limit far below one pass's time: the first pass completes, nothing after it
    s.use_adaptive_sampling, s.time_limit = False, 1e-6
    bpy.ops.render.render()
    assert final.last_render_stats["passes_done"] == 1


def test_detail_first_is_drawn_reaches_the_renderer_and_keeps_the_image(scene, tmp_image):
    """Detail Samples and Detail Tolerance (default 4 and 24, every preset) are drawn and reach
    the renderer; an F12 of several samples gives the same image with it as without."""
    from conftest import render_to_exr
    log = []
    bpy.types.RENDER_PT_sph_sampling.draw(SimpleNamespace(layout=_Layout(log)), SimpleNamespace(scene=scene))
    assert {"detail_samples", "detail_tolerance"} <= set(log)
    final = sys.modules[ADDON].render_engine.final
    s = scene.sph
    assert (s.detail_samples, s.detail_tolerance) == (4, 24.0)
    s.detail_samples, s.detail_tolerance = 8, 24.5
    for preset in ("FAST", "QUALITY", "REFERENCE", "CUSTOM"):
        s.preset = preset
        st = final.render_settings(scene)
        assert st.detail_samples == 8 and st.detail_tolerance == 24.5
    bpy.ops.sph.add_demo_dataset(count=20000)
    scene.render.film_transparent = True
    s.preset, s.samples, s.detail_samples, s.detail_tolerance = "QUALITY", 4, 4, 24.0
    with_detail = render_to_exr(scene, tmp_image)
    assert final.last_render_stats["detail_pixels"] > 0
    s.detail_samples = 1
    plain = render_to_exr(scene, tmp_image)
    assert final.last_render_stats["detail_pixels"] == 0
    assert np.array_equal(with_detail, plain)
