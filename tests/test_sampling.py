"""Stochastic particle selection (paper section 4): unbiased, stratified, importance-driven."""
import numpy as np
import pytest

from kernels.demo import make_demo
from kernels.scene import Camera, PhaseMaterial, RenderSettings, make_particle_set


@pytest.fixture(scope="module")
def blob(renderer):
    rng = np.random.default_rng(4)
    g = np.stack(np.meshgrid(*[np.arange(16)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.1
    pos = g + rng.normal(0, 0.01, g.shape)
    ps = make_particle_set(pos, 0.3, phases=(pos[:, 0] > 0.8).astype(int))
    return ps, renderer.prepare(ps)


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
    assert fast.stats["particle_accesses"] < 0.8 * ref.stats["particle_accesses"]


def test_sampled_densities_are_unbiased_error_falls_like_one_over_sqrt_k(renderer, blob):
    ps, grid = blob
    x = np.random.default_rng(1).uniform(0.2, 1.3, (400, 3))
    exact = renderer.evaluate(grid, x)[0].astype(np.float64)
    draws = np.stack([renderer.evaluate(grid, x, p_range=(0.15, 0.15), seed=9, pass_index=k)[0]
                      for k in range(64)]).astype(np.float64)
    errors = {1: np.sqrt(np.mean((draws[0] - exact) ** 2))}
    for k in (4, 16, 64):
        mean = draws[:k].mean(axis=0)
        errors[k] = np.sqrt(np.mean((mean - exact) ** 2))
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
    exact = renderer.column_density(grid, ps, cam, 16, 16).astype(np.float64)
    s = RenderSettings(p_min=0.1, p_max=0.1)
    draws = np.stack([renderer.column_density(grid, ps, cam, 16, 16, s, pass_index=k) for k in range(32)])
    e1 = np.sqrt(np.mean((draws[0] - exact) ** 2))
    e32 = np.sqrt(np.mean((draws.mean(axis=0) - exact) ** 2))
    assert e32 < e1 / 3.5                          # ~ 1/sqrt(32) = 0.18
    assert e32 < 0.02 * exact.max()


@pytest.mark.parametrize("count,p", [(10, 0.05), (10, 0.37), (23, 0.5), (40, 0.9)])
def test_each_particle_of_a_cell_is_taken_with_probability_n_over_count(renderer, count, p):
    blocks = renderer.probe_cell_blocks(count, (p, p), items=64, passes=400, seed=3)
    offsets, takes = blocks[..., 0].astype(int), blocks[..., 1].astype(int)
    n = p * count
    assert set(np.unique(takes)) <= {int(np.floor(n)), int(np.floor(n)) + 1}
    assert abs(takes.mean() - n) < 0.05 * n + 0.02
    taken = np.zeros(count)
    for o, t in zip(offsets.ravel(), takes.ravel()):
        taken[(o + np.arange(t)) % count] += 1          # a contiguous block, wrapping
    freq = taken / takes.size
    sigma = np.sqrt(p * (1 - p) / takes.size) + 1e-9
    assert np.all(np.abs(freq - p) < 5 * sigma + 0.01)


def test_work_group_shares_the_offset_plus_local_index(renderer):
    blocks = renderer.probe_cell_blocks(1000, (0.1, 0.1), items=64, passes=4, local_size=16)
    offsets = blocks[..., 0].astype(int)
    for group in range(4):
        o = offsets[:, group * 16:(group + 1) * 16]
        assert np.all((o - o[:, :1]) % 1000 == np.arange(16))   # consecutive within a group


def cell_index(grid, point):
    c = np.floor((np.asarray(point) - grid.origin[:3]) / grid.origin[3]).astype(int)
    return (c[2] * grid.dims[1] + c[1]) * grid.dims[0] + c[0], c


def test_importance_grid_values(renderer):
    s = 0.05
    g = np.stack(np.meshgrid(*[np.arange(20)] * 3, indexing="ij"), -1).reshape(-1, 3) * s
    phases = np.zeros(len(g), int)
    phases[np.argmin(np.linalg.norm(g - 0.55, axis=1))] = 1       # one foreign particle, mid-cell
    ps = make_particle_set(g, 0.1, phases=phases, attribute=np.zeros(len(g)))
    no_dilation = renderer.prepare(ps, importance_iterations=0)
    imp0 = no_dilation.download()["importance"]
    counts = no_dilation.download()["cell_count"]
    centre, c = cell_index(no_dilation, g[phases == 1][0])
    assert imp0[centre] == 1.0                                     # mixed phases
    assert np.all(imp0[counts == 0] == 0)                          # empty
    homogeneous, _ = cell_index(no_dilation, [0.25, 0.25, 0.25])
    assert imp0[homogeneous] == pytest.approx(1 / 32)              # constant attribute: 2^0 / N_bins

    dilated = renderer.prepare(ps, importance_iterations=1)
    imp1 = dilated.download()["importance"].reshape(dilated.dims[2], dilated.dims[1], dilated.dims[0])
    cz, cy, cx = c[2], c[1], c[0]
    assert np.all(imp1[cz - 1:cz + 2, cy - 1:cy + 2, cx - 1:cx + 2] == 1.0)   # 3x3x3 = support reach
    assert imp1[cz, cy, cx + 2] < 1.0 and imp1[cz + 2, cy, cx] < 1.0
    # free surface: cells at the block's boundary see mostly empty neighbours
    corner, cc = cell_index(dilated, g.min(axis=0))
    assert dilated.download()["importance"][corner] == 1.0
    assert np.all(imp1.reshape(-1)[dilated.download()["cell_count"] == 0] == 0)
    assert "importance" in dilated.timings_ms


def test_entropy_grows_with_attribute_variation(renderer):
    s = 0.05
    g = np.stack(np.meshgrid(*[np.arange(20)] * 3, indexing="ij"), -1).reshape(-1, 3) * s
    attr = np.where(g[:, 0] < 0.5, 1.0, np.random.default_rng(0).uniform(0, 1, len(g)))
    grid = renderer.prepare(make_particle_set(g, 0.1, attribute=attr), importance_iterations=0)
    imp = grid.download()["importance"]
    calm, _ = cell_index(grid, [0.2, 0.5, 0.5])
    busy, _ = cell_index(grid, [0.8, 0.5, 0.5])
    assert imp[busy] > 5 * imp[calm]


def test_rmse_falls_from_fast_to_quality_to_reference(renderer):
    data = make_demo(60_000)
    ps = make_particle_set(data.positions, data.support_radius, data.phases())
    grid = renderer.prepare(ps)
    s3 = (data.support_radius / 2.5) ** 3
    mats = [PhaseMaterial((0.1, 0.35, 0.8), 1.0 * s3, 1.5 * s3), PhaseMaterial((1, 0.3, 0.1), 8 * s3, 8 * s3),
            PhaseMaterial((0.5, 0.5, 0.5), 25 * s3, 25 * s3)]
    cam = Camera.look_at((2.2, -1.8, 1.6), (0.5, 0.5, 0.6), fov_deg=50, aspect=1.25)
    out = {}
    for name in ("FAST", "QUALITY", "REFERENCE"):
        out[name] = renderer.render(grid, ps, cam, mats, RenderSettings.preset(name, samples=1, seed=1), 50, 40)
    ref = out["REFERENCE"].rgba
    rmse = {k: float(np.sqrt(np.mean((v.rgba - ref) ** 2))) * 255 for k, v in out.items()}
    acc = {k: v.stats["particle_accesses"] for k, v in out.items()}
    assert rmse["FAST"] > rmse["QUALITY"] > rmse["REFERENCE"] == 0
    assert acc["FAST"] < acc["QUALITY"] < acc["REFERENCE"]


@pytest.mark.parametrize("p_min,p_max", [(0.5, 0.2), (-0.1, 0.5), (0.2, 1.5), (0.0, 0.0)])
def test_bad_probabilities_are_rejected(renderer, blob, p_min, p_max):
    ps, grid = blob
    with pytest.raises(ValueError, match="p_"):
        renderer.render(grid, ps, Camera.look_at((0, -3, 0), (0, 0, 0)), [], RenderSettings(p_min=p_min, p_max=p_max), 4, 4)
    with pytest.raises(ValueError):
        renderer.evaluate(grid, np.zeros((1, 3)), p_range=(p_min, p_max))


def test_zero_samples_are_rejected(renderer, blob):
    ps, grid = blob
    with pytest.raises(ValueError, match="samples"):
        renderer.render(grid, ps, Camera.look_at((0, -3, 0), (0, 0, 0)), [], RenderSettings(samples=0), 4, 4)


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
    assert np.all(res.probability[covered] >= 0.05 - 1e-6) and np.all(res.probability <= 0.6 + 1e-6)
    assert res.importance.max() == pytest.approx(1.0, abs=0.05)   # the two-phase interface / surface
    assert np.all(res.importance[~seen] == 0)


def test_progressive_steps_end_in_the_same_image_as_one_render(renderer, blob):
    from kernels.renderer import ProgressiveRender
    ps, grid = blob
    cam = Camera.look_at((0.75, -3, 0.9), (0.75, 0.75, 0.75), fov_deg=40)
    mats = [PhaseMaterial((0.2, 0.5, 1), 1e-3, 1e-3), PhaseMaterial((1, 0.3, 0.1), 3e-3, 3e-3)]
    st = RenderSettings(samples=3, seed=7, p_min=0.1, p_max=0.8)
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
