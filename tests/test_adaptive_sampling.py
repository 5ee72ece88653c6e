"""Adaptive sampling and the time limit do what Cycles' documentation says (Render Properties >
Sampling > Noise Threshold, Min Samples, Time Limit), measured as passes per pixel: every pixel
gets Min Samples, a pixel below the Noise Threshold is traced no more (its value is then that of
its passes so far), a noisy one goes on to Samples, the render ends when all have converged or
after the pass that crosses the Time Limit (a fake clock: no wall-clock assertion)."""
import numpy as np
import pytest

from kernels.adaptive import effective_min_samples, effective_threshold, pixel_error, spread_unconverged
from kernels.renderer import ProgressiveRender
from kernels.scene import Camera, PhaseMaterial, RenderSettings, make_particle_set

SPACING = 0.05
SIZE = 24
CAMERA = Camera.look_at((0.1, 0.05, 3), (0.1, 0.05, 0), up=(0, 1, 0), orthographic=True, ortho_scale=1.6)


@pytest.fixture(scope="module")
def block(renderer):
    """A glowing lattice block in the middle of the frame, empty film around it."""
    g = np.stack(np.meshgrid(*[np.arange(20)] * 3, indexing="ij"), -1).reshape(-1, 3) * SPACING
    ps = make_particle_set(g - g.mean(axis=0), 2.5 * SPACING)
    mats = [PhaseMaterial(emission=0.5 * SPACING ** 3, absorption=1.5 * SPACING ** 3)]
    return ps, renderer.prepare(ps), mats


class FakeClock:
    """Seconds that advance by ``tick`` at every reading."""

    def __init__(self, tick):
        self.tick, self.now = tick, -tick

    def __call__(self):
        self.now += self.tick
        return self.now


def run(renderer, block, clock=None, **fields):
    """A render of the block; detail first off unless asked for (it gives the detail pixels
    samples ahead of the passes: tests/test_detail_first.py counts those with these settings)."""
    ps, grid, mats = block
    st = RenderSettings(transparent=True, filter_width=1.5, **{"detail_samples": 1, **fields})
    kwargs = {} if clock is None else {"clock": clock}
    return renderer.render(grid, ps, CAMERA, mats, st, SIZE, SIZE, **kwargs)


def test_cycles_automatic_values():
    """Cycles' integrator: automatic threshold max(0.001, 1 / samples), automatic Min Samples
    ceil(16 / threshold^0.3) (0.1: 32, 0.01: 64, 0.001: 128), at least 4, and the threshold
    compared x 5."""
    assert effective_min_samples(0, 0.1, 4096) == 32
    assert effective_min_samples(0, 0.01, 4096) == 64
    assert effective_min_samples(0, 0.001, 4096) == 128
    assert effective_min_samples(2, 0.01, 4096) == 4 and effective_min_samples(9, 0.01, 4096) == 9
    assert effective_min_samples(9, 0.01, 6) == 6                       # never more than Samples
    assert effective_threshold(0.02, 64) == pytest.approx(0.1)
    assert effective_threshold(0.0, 64) == pytest.approx(5 / 64)
    assert effective_threshold(0.0, 4096) == pytest.approx(0.005)


def test_error_and_its_spread_are_cycles():
    """sum |I - A| / (1e-4 + sqrt(sum I)) over RGB (and alpha with a transparent film); an
    unconverged pixel keeps its 3 x 3 neighbourhood going."""
    i = np.array([[0.25, 0.25, 0.25, 0.5]])
    a = np.array([[0.30, 0.20, 0.25, 0.4]])
    assert pixel_error(i, a, False)[0] == pytest.approx(0.1 / (1e-4 + np.sqrt(0.75)))
    assert pixel_error(i, a, True)[0] == pytest.approx(0.2 / (1e-4 + np.sqrt(1.25)))
    converged = np.ones((5, 6), bool)
    converged[2, 3] = False
    spread = spread_unconverged(converged)
    assert (~spread).sum() == 9 and not spread[1:4, 2:5].any()


def test_noise_threshold_stops_converged_pixels_after_min_samples(renderer, block):
    samples, min_samples = 24, 6
    res = run(renderer, block, samples=samples, use_adaptive_sampling=True, adaptive_threshold=0.01,
              adaptive_min_samples=min_samples)
    counts = res.stats["samples_per_pixel"]
    assert counts.min() == min_samples                    # every pixel gets Min Samples ...
    # ... the empty film (beyond a noisy pixel's neighbours) no more
    empty = spread_unconverged(spread_unconverged(res.rgba[..., 3] == 0))
    assert empty.sum() > 50 and (counts[empty] == min_samples).all()
    assert (counts == samples).sum() > 20                 # the noisy block's pixels go on to Samples
    assert res.passes_done == samples
    # a pixel that stopped keeps the mean of its own passes: those of a plain render of as many
    full = run(renderer, block, samples=min_samples)
    stopped = counts == min_samples
    assert np.allclose(res.rgba[stopped], full.rgba[stopped], atol=1e-6)


def test_noise_threshold_extremes(renderer, block):
    """A threshold no noisy pixel reaches traces every pixel the data covers Samples times
    (the empty film, error 0, stops at Min Samples); one everything reaches ends the render at
    Min Samples (all pixels converged)."""
    res = run(renderer, block, samples=8, use_adaptive_sampling=True, adaptive_threshold=1e-7,
              adaptive_min_samples=4)
    counts = res.stats["samples_per_pixel"]
    assert (counts[res.rgba[..., 3] > 0] == 8).all() and counts.min() == 4
    res = run(renderer, block, samples=32, use_adaptive_sampling=True, adaptive_threshold=1.0,
              adaptive_min_samples=5)
    assert res.passes_done == 5 and (res.stats["samples_per_pixel"] == 5).all() and res.stats["stopped_early"]


def test_time_limit_ends_the_render_after_the_pass_that_crosses_it(renderer, block):
    """A clock 0.3 s further at every reading (one at the start, one after each pass): a 1 s
    limit is crossed after the 4th pass (1.2 s), which every pixel completes."""
    res = run(renderer, block, FakeClock(0.3), samples=16, time_limit=1.0)
    assert res.passes_done == 4 and (res.stats["samples_per_pixel"] == 4).all()
    res = run(renderer, block, FakeClock(0.3), samples=6, time_limit=0.0)   # 0: no limit
    assert res.passes_done == 6
    res = run(renderer, block, FakeClock(0.3), samples=3, time_limit=100.0)   # Samples first
    assert res.passes_done == 3
    # with adaptive sampling the limit still ends it, Min Samples or not
    res = run(renderer, block, FakeClock(0.3), samples=16, time_limit=0.5, use_adaptive_sampling=True,
              adaptive_threshold=1e-7, adaptive_min_samples=4)
    assert res.passes_done == 2 and (res.stats["samples_per_pixel"] == 2).all() and res.stats["stopped_early"]


def test_progressive_render_of_a_region_with_adaptive_sampling(renderer, block):
    """A render border: counts and values only inside it, pixels listed in frame coordinates."""
    from kernels.tiling import Region
    ps, grid, mats = block
    st = RenderSettings(transparent=True, samples=10, use_adaptive_sampling=True, adaptive_threshold=0.01,
                        adaptive_min_samples=4, detail_samples=1)
    region = Region(5, 3, 14, 17)
    job = ProgressiveRender(renderer, grid, ps, CAMERA, mats, st, SIZE, SIZE, region)
    try:
        while not job.done:
            job.step(float("inf"))
        res = job.result()
    finally:
        job.release()
    full = run(renderer, block, samples=10, use_adaptive_sampling=True, adaptive_threshold=0.01,
               adaptive_min_samples=4)
    counts = res.stats["samples_per_pixel"]
    assert counts.shape == (17, 14) and counts.min() >= 4 and counts.max() == 10
    same = counts == full.stats["samples_per_pixel"][3:20, 5:19]
    assert same.mean() > 0.8
    assert np.allclose(res.rgba[same], full.rgba[3:20, 5:19][same], atol=1e-6)


def test_half_buffer_holds_each_pixels_odd_samples(renderer, block):
    """The half buffer (Cycles' A) is the sum of each pixel's 1st, 3rd, 5th ... samples, before
    pixels stop (one parity for all) and after (each its own), checked against every pass's
    values from a plain render (a pixel's value depends only on pixel, pass and seed)."""
    ps, grid, mats = block
    fields = dict(transparent=True, filter_width=1.5, samples=12, detail_samples=1)
    adaptive = ProgressiveRender(renderer, grid, ps, CAMERA, mats,
                                 RenderSettings(**fields, use_adaptive_sampling=True, adaptive_threshold=0.01,
                                                adaptive_min_samples=4), SIZE, SIZE)
    plain = ProgressiveRender(renderer, grid, ps, CAMERA, mats, RenderSettings(**fields), SIZE, SIZE)
    try:
        expected = np.zeros((SIZE, SIZE, 4))
        counts = np.zeros((SIZE, SIZE), int)
        while not adaptive.done:
            traced = adaptive.active.copy()
            before = plain.accum.astype(np.float64)
            plain.step(float("inf"), stop_after_pass=True)
            values = plain.accum - before                           # this pass's values, every pixel
            odd = traced & (counts % 2 == 0)
            expected[odd] += values[odd]
            counts += traced
            adaptive.step(float("inf"), stop_after_pass=True)
        assert (adaptive.counts == counts).all()
        assert counts.min() == 4 and counts.max() == 12 and len(np.unique(counts)) > 2
        assert np.allclose(adaptive.half, expected, atol=1e-5)
    finally:
        adaptive.release()
        plain.release()
