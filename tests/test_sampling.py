"""Stochastic particle selection (paper section 4): unbiased, stratified, importance-driven."""
import numpy as np
import pytest

from kernels import probes
from kernels.demo import make_demo
from kernels.image_error import rms_error
from kernels.scene import Camera, PhaseMaterial, RenderSettings


def test_p_one_is_the_reference_bit_for_bit(renderer, blob):
    ps, grid = blob
    cam = Camera.look_at((0.75, -3, 0.9), (0.75, 0.75, 0.75), fov_deg=40)
    mats = [PhaseMaterial((0.2, 0.5, 1), 1e-3, 1e-3), PhaseMaterial((1, 0.3, 0.1), 3e-3, 3e-3)]
    ref = renderer.render(grid, ps, cam, mats, RenderSettings(seed=2), 24, 24)
    one = renderer.render(grid, ps, cam, mats, RenderSettings(seed=2, p_min=1, p_max=1), 24, 24)
    preset = renderer.render(grid, ps, cam, mats, RenderSettings.preset("REFERENCE", seed=2), 24, 24)
    assert np.array_equal(ref.rgba, one.rgba) and np.array_equal(ref.rgba, preset.rgba)
    fast = renderer.render(grid, ps, cam, mats, RenderSettings.preset("FAST", seed=2), 24, 24)
    assert not np.array_equal(ref.rgba, fast.rgba)
    # (a small blob is mostly free surface and interface, where every particle is read)
    assert fast.stats["particle_accesses"] < 0.97 * ref.stats["particle_accesses"]


def test_sampled_densities_are_unbiased_error_falls_like_one_over_sqrt_k(renderer, blob):
    ps, grid = blob
    x = np.random.default_rng(1).uniform(0.2, 1.3, (400, 3))
    exact = renderer.evaluate(grid, x)[0].astype(np.float64)
    draws = np.stack([renderer.evaluate(grid, x, p_range=(0.15, 0.15), seed=9, pass_index=k)[0]
                      for k in range(64)]).astype(np.float64)
    errors = {1: rms_error(draws[0], exact)}
    for k in (4, 16, 64):
        mean = draws[:k].mean(axis=0)
        errors[k] = rms_error(mean, exact)
    assert errors[1] > errors[4] > errors[16] > errors[64]
    assert 1.4 < errors[4] / errors[16] < 2.9 and 1.4 < errors[16] / errors[64] < 2.9    # ~2 each
    assert errors[64] < errors[1] / 5                                                     # ~1/8
    # no bias: the signed error of the 64-draw mean, averaged over all points and phases,
    # is within a few standard errors of zero
    signed = draws.mean(axis=0) - exact
    assert abs(signed.mean()) < 4 * signed.std() / np.sqrt(signed.size)


def test_column_density_mean_over_seeds_converges(renderer, blob):
    ps, grid = blob
    cam = Camera.look_at((0.75, 0.75, 5), (0.75, 0.75, 0), up=(0, 1, 0), orthographic=True, ortho_scale=1.8)
    # every pass has its own jitter: the reference is the p = 1 mean over the same passes
    exact = renderer.column_density(grid, ps, cam, 16, 16, passes=32).astype(np.float64)
    s = RenderSettings(p_min=0.1, p_max=0.1)
    draws = np.stack([renderer.column_density(grid, ps, cam, 16, 16, s, pass_index=k) for k in range(32)])
    e1 = rms_error(draws[0], renderer.column_density(grid, ps, cam, 16, 16))
    e32 = rms_error(draws.mean(axis=0), exact)
    assert e32 < e1 / 3.5                          # ~ 1/sqrt(32) = 0.18
    assert e32 < 0.02 * exact.max()


@pytest.mark.parametrize("count,p", [(10, 0.05), (10, 0.37), (23, 0.5), (40, 0.9)])
def test_each_particle_of_a_row_is_taken_with_probability_p(renderer, count, p):
    picks = probes.row_selection(renderer, count, p, items=64, passes=400, seed=3)
    first, stride, taken = picks[..., 0], picks[..., 1], picks[..., 2].astype(int)
    assert np.allclose(stride, 1 / p) and np.all((first >= 0) & (first < stride))
    n = p * count
    assert set(np.unique(taken)) <= {int(np.floor(n)), int(np.floor(n)) + 1}    # systematic: floor or ceil
    assert abs(taken.mean() - n) < 0.05 * n + 0.02
    hits = np.zeros(count)
    for f, s in zip(first.ravel(), stride.ravel()):
        hits[np.floor(np.arange(f, count, s)).astype(int)] += 1
    freq = hits / first.size
    sigma = np.sqrt(p * (1 - p) / first.size) + 1e-9
    assert np.all(np.abs(freq - p) < 5 * sigma + 0.01)


def test_work_group_shares_the_start_shifted_by_the_local_index(renderer):
    picks = probes.row_selection(renderer, 1000, 0.1, items=64, passes=4, local_size=16)
    u = picks[..., 0] / picks[..., 1]                    # start as a fraction of the stride
    golden = 0.61803398875
    for group in range(4):
        g = u[:, group * 16:(group + 1) * 16]
        shift = (g - g[:, :1] - golden * np.arange(16)) % 1.0
        assert np.all(np.minimum(shift, 1 - shift) < 1e-3)     # one value per group, golden-ratio steps
    assert len(np.unique(np.round(u[0, ::16], 4))) == 4        # groups differ


def test_debug_views_show_importance_and_probability(renderer, blob):
    ps, grid = blob
    cam = Camera.look_at((0.75, -3, 0.9), (0.75, 0.75, 0.75), fov_deg=40)
    mats = [PhaseMaterial((0.2, 0.5, 1), 1e-3, 1e-3), PhaseMaterial((1, 0.3, 0.1), 3e-3, 3e-3)]
    s = RenderSettings(p_min=0.05, p_max=0.6)
    res = renderer.render(grid, ps, cam, mats, s, 24, 24)
    seen = res.rgba[..., 3] > 0
    covered = res.importance > 0
    assert covered.any()
    assert np.all((res.importance >= 0) & (res.importance <= 1))
    # sampled samples (interior cells) use p_min..p_max, the others read every particle (p = 1)
    assert np.all(res.probability[covered] >= 0.05 - 1e-6) and np.all(res.probability <= 1 + 1e-6)
    assert (res.probability[covered] < 0.6 + 1e-6).any()
    assert res.importance.max() == pytest.approx(1.0, abs=0.05)   # the two-phase interface / surface
    assert np.all(res.importance[~seen] == 0)


def test_a_render_without_debug_values_is_the_same_image_and_carries_none(renderer, blob):
    """debug_values=False (an F12 that shows no sampling-debug pass) reads back no debug values:
    the same image bit for bit, the same particle reads, no importance or probability."""
    ps, grid = blob
    cam = Camera.look_at((0.75, -3, 0.9), (0.75, 0.75, 0.75), fov_deg=40)
    mats = [PhaseMaterial((0.2, 0.5, 1), 1e-3, 1e-3), PhaseMaterial((1, 0.3, 0.1), 3e-3, 3e-3)]
    s = RenderSettings(samples=3, seed=4, p_min=0.05, p_max=0.6)
    with_debug = renderer.render(grid, ps, cam, mats, s, 24, 24)
    without = renderer.render(grid, ps, cam, mats, s, 24, 24, debug_values=False)
    assert np.array_equal(with_debug.rgba, without.rgba)
    assert with_debug.stats["particle_accesses"] == without.stats["particle_accesses"] > 0
    assert with_debug.importance is not None and with_debug.importance.max() > 0
    assert without.importance is None and without.probability is None


@pytest.mark.parametrize("screen_tolerance", [0.0, 6.0])
def test_progressive_steps_end_in_the_same_image_as_one_render(renderer, blob, screen_tolerance):
    """Tiles of one step each end in the image of one render, with and without adaptive
    screen sampling (whose blocks cross the tiles' edges)."""
    from kernels.renderer import ProgressiveRender
    ps, grid = blob
    cam = Camera.look_at((0.75, -3, 0.9), (0.75, 0.75, 0.75), fov_deg=40)
    mats = [PhaseMaterial((0.2, 0.5, 1), 1e-3, 1e-3), PhaseMaterial((1, 0.3, 0.1), 3e-3, 3e-3)]
    st = RenderSettings(samples=3, seed=7, p_min=0.1, p_max=0.8, screen_tolerance=screen_tolerance)
    whole = renderer.render(grid, ps, cam, mats, st, 40, 30).rgba
    job = ProgressiveRender(renderer, grid, ps, cam, mats, st, 40, 30)
    steps, partial_seen = 0, False
    while not job.done:
        job.step(0.0)                                   # one tile per step
        steps += 1
        img = job.image()
        partial_seen |= bool((job.counts == 0).any() and (job.counts > 0).any())
        assert np.isfinite(img).all()
    assert steps > 3 and partial_seen
    assert np.array_equal(job.result().rgba, whole)     # tiling does not change the image
    job.release()
