"""The stochastic sampling is unbiased where the paper's estimator is: every linear quantity
(optical depth, column density) averages over seeds to the Reference value within a few
standard errors; transmittance, exp() of such a sum, may only be brighter, by about the
Jensen gap T Var(tau) / 2; single-scattered light with sampled shadow rays stays within 2 %.
Each test also runs a deliberately biased variant (weights |row| / taken instead of 1 / p;
phases of sampled samples from their own noisy sums; the old shadow factor 0.1) and checks
that the same criterion rejects it."""
import numpy as np
import pytest

from kernels import probes
from kernels.image_error import rms_error
from kernels.renderer import Renderer
from kernels.scene import (PRESETS, Camera, Light, PhaseMaterial, RenderSettings, make_particle_set, preset_fields,
                           sampling_fields)

SPACING = 0.05
SEEDS = 24
# the presets' particle selection (their coarser steps are approximations, measured by
# benchmarks/bench_presets.py), and a custom one; compared with the Reference at the same step
SAMPLED = {"FAST": sampling_fields("FAST"), "QUALITY": sampling_fields("QUALITY"),
           "CUSTOM": dict(p_min=0.2, p_max=0.5, row_stride=16.0)}
REFERENCE = preset_fields("REFERENCE")


def lattice_block(n=20, s=SPACING):
    g = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3) * s
    return g - g.mean(axis=0)


@pytest.fixture(scope="module")
def block(renderer):
    """A uniform lattice block (free surfaces on every side, bulk inside), absorbing only."""
    ps = make_particle_set(lattice_block(), 2.5 * SPACING)
    rho0 = 1 / SPACING ** 3
    mats = [PhaseMaterial(emission=0.0, absorption=1.5 / rho0)]      # tau ~ 1.5 through the block
    return ps, renderer.prepare(ps), mats


@pytest.fixture(scope="module")
def biased():
    return Renderer(defines={"SAMPLER_BIASED_WEIGHTS": 1})


@pytest.fixture(scope="module")
def biased_phases():
    return Renderer(defines={"SAMPLER_BIASED_PHASES": 1})


CAMERA = Camera.look_at((0.1, 0.05, 3), (0.1, 0.05, 0), up=(0, 1, 0), orthographic=True, ortho_scale=1.2)


def z_score(draws, reference):
    """Mean signed error over seeds and pixels, in standard errors of the seed means."""
    per_seed = (np.asarray(draws, np.float64) - np.asarray(reference, np.float64)).reshape(len(draws), -1).mean(axis=1)
    return per_seed.mean() / (per_seed.std(ddof=1) / np.sqrt(len(per_seed)))


@pytest.mark.parametrize("preset", sorted(SAMPLED))
def test_shadow_ray_optical_depth_is_unbiased(renderer, biased, block, preset):
    ps, grid, mats = block
    sun = Light("SUN", (1, 1, 1), 1.0, (0.3, 0.2, -1.0))
    pts = np.random.default_rng(5).uniform(-0.45, 0.45, (200, 3))
    st = RenderSettings(shadow_step=1.0)
    p = (SAMPLED[preset]["p_min"], SAMPLED[preset]["p_max"])
    exact, _ = probes.shadow_depth(renderer, grid, ps, mats, sun, pts, st)
    draws = [probes.shadow_depth(renderer, grid, ps, mats, sun, pts, st, p_range=p, pass_index=k)[0]
             for k in range(SEEDS)]
    assert abs(z_score(draws, exact)) < 2.5
    bgrid = biased.prepare(ps)
    wrong = [probes.shadow_depth(biased, bgrid, ps, mats, sun, pts, st, p_range=p, pass_index=k)[0]
             for k in range(SEEDS)]
    assert abs(z_score(wrong, exact)) > 4


@pytest.mark.parametrize("preset", sorted(SAMPLED))
def test_column_density_is_unbiased_and_averages_over_passes(renderer, biased, block, preset):
    ps, grid, _ = block
    # the selection's bias along fixed rays: through the pixels' centres (no pixel filter)
    s, full = RenderSettings(**SAMPLED[preset], filter_width=0.0), RenderSettings(filter_width=0.0)
    exact = renderer.column_density(grid, ps, CAMERA, 12, 12, full, passes=SEEDS)   # p = 1, the same jitters
    draws = [renderer.column_density(grid, ps, CAMERA, 12, 12, s, pass_index=k) for k in range(SEEDS)]
    assert (exact > 0).mean() > 0.5
    assert np.allclose(np.mean(draws, axis=0), renderer.column_density(grid, ps, CAMERA, 12, 12, s, passes=SEEDS),
                       rtol=1e-5)                                     # passes average like the render's
    ref_draws = [renderer.column_density(grid, ps, CAMERA, 12, 12, full, pass_index=k) for k in range(SEEDS)]
    assert abs(z_score(draws, ref_draws)) < 2.5
    err = lambda k: rms_error(np.mean(draws[:k], axis=0), exact)
    assert err(SEEDS) < err(1) / 3                                    # ~ 1 / sqrt(24) = 0.2
    # |row| / taken weights are biased where rows are read sparsely: K = 16 makes that plain
    bgrid = biased.prepare(ps)
    sparse = RenderSettings(**dict(SAMPLED[preset], row_stride=16.0), filter_width=0.0)
    wrong = [biased.column_density(bgrid, ps, CAMERA, 12, 12, sparse, pass_index=k) for k in range(SEEDS)]
    assert abs(z_score(wrong, ref_draws)) > 4


def transmittances(r, grid, ps, mats, fields, seeds=SEEDS):
    out = []
    for seed in range(seeds):
        st = RenderSettings(transparent=True, seed=seed, **fields)
        out.append(1.0 - r.render(grid, ps, CAMERA, mats, st, 12, 12).rgba[..., 3].astype(np.float64))
    return np.array(out)


@pytest.mark.parametrize("surface", [0.0, 0.3], ids=["volume", "drawn surface"])
@pytest.mark.parametrize("preset", sorted(SAMPLED))
def test_rendered_transmittance_is_brighter_only_by_the_jensen_gap(renderer, biased_phases, block, preset, surface):
    """Without a surface the block's fading edge is sampled too (its phase comes from the grid);
    with one, every particle is read near the free surface, so the surface lies where the
    Reference's does, and taking the phase from the sampled sums (biased_phases) is caught."""
    ps, grid, _ = block
    mats = [PhaseMaterial(emission=0.0, absorption=1.5 * SPACING ** 3, surface_opacity=surface)]
    fields = SAMPLED[preset]
    ref = transmittances(renderer, grid, ps, mats, REFERENCE)
    ours = transmittances(renderer, grid, ps, mats, fields)
    covered = ref.mean(axis=0) < 0.95
    assert covered.sum() > 50
    tau_err = -np.log(np.maximum(ours, 1e-6)) + np.log(np.maximum(ref, 1e-6))
    gap = np.mean((ref * tau_err.var(axis=0, ddof=1) / 2)[:, covered])       # predicted E[T] - T
    diff = (ours - ref)[:, covered].mean(axis=1)                               # per seed
    se = diff.std(ddof=1) / np.sqrt(len(diff))
    assert -2.5 * se <= diff.mean() <= gap + 2.5 * se, (diff.mean(), gap, se)
    if not surface:
        return      # no decision depends on a volume's own sampled value: nothing to select on
    wrong = transmittances(biased_phases, biased_phases.prepare(ps), ps, mats, fields)
    wdiff = (wrong - ref)[:, covered].mean(axis=1)
    wse = wdiff.std(ddof=1) / np.sqrt(len(wdiff))
    assert not (-2.5 * wse <= wdiff.mean() <= gap + 2.5 * wse)           # the selection bias is caught


def slab_scene():
    """A scattering cloud under a homogeneous absorbing slab (optical depth 0.8), sun above."""
    s = SPACING
    axes = lambda lo, hi: [np.arange(a, b + s / 2, s) for a, b in zip(lo, hi)]
    grid_of = lambda lo, hi: np.stack(np.meshgrid(*axes(lo, hi), indexing="ij"), -1).reshape(-1, 3)
    cloud, slab = grid_of((-0.3,) * 3, (0.3,) * 3), grid_of((-0.6, -0.6, 0.7), (0.6, 0.6, 0.9))
    ps = make_particle_set(np.concatenate([cloud, slab]), 2.5 * s,
                           phases=np.r_[np.zeros(len(cloud), int), np.ones(len(slab), int)])
    rho0 = 1 / s ** 3
    mats = [PhaseMaterial(emission=0.0, absorption=0.0, scattering=0.02 / rho0, anisotropy=0.3),
            PhaseMaterial(emission=0.0, absorption=0.8 / (rho0 * 5 * s))]
    return ps, mats


def mean_scattered(r, grid, ps, mats, fields, seeds=32):
    sun = Light("SUN", (1, 1, 1), 3.0, (0.0, 0.0, -1.0))
    side = Camera.look_at((0, -4, 0), (0, 0, 0), orthographic=True, ortho_scale=0.5)
    vals = []
    for seed in range(seeds):
        # fixed rays (no pixel filter): the spread over seeds is the shadow estimator's alone
        st = RenderSettings(lights=[sun], single_scattering=True, shadows=True, transparent=True,
                            ambient=(0, 0, 0), seed=seed, filter_width=0.0, **fields)
        vals.append(r.render(grid, ps, side, mats, st, 8, 8).rgba[2:6, 2:6, 0].mean())
    vals = np.array(vals, np.float64)
    return vals.mean(), vals.std(ddof=1) / np.sqrt(len(vals))


@pytest.fixture(scope="module")
def slab(renderer):
    ps, mats = slab_scene()
    grid = renderer.prepare(ps)
    return ps, grid, mats, mean_scattered(renderer, grid, ps, mats, REFERENCE, seeds=8)


@pytest.mark.parametrize("preset", ["FAST", "QUALITY"])
def test_single_scattering_through_a_sampled_shadow_is_within_two_percent(renderer, slab, preset):
    ps, grid, mats, (ref, _) = slab
    mean, se = mean_scattered(renderer, grid, ps, mats, preset_fields(preset))      # the whole preset
    assert abs(mean / ref - 1) < 0.02 + 2 * se / ref
    # the old default (shadow rays at a tenth of the probability) is too bright: the same
    # criterion rejects it (every pixel traced, so that all 16 pixels' shadows count)
    old, old_se = mean_scattered(renderer, grid, ps, mats, dict(preset_fields(preset), shadow_sampling_factor=0.1,
                                                                screen_tolerance=0.0), seeds=32)
    assert old / ref - 1 > 0.02 + 2 * old_se / ref


def test_reference_shadow_rays_read_every_particle(renderer, slab):
    ps, grid, mats, _ = slab
    sun = Light("SUN", (1, 1, 1), 1.0, (0.0, 0.0, -1.0))
    pts = np.random.default_rng(2).uniform(-0.2, 0.2, (50, 3))
    st = RenderSettings.preset("REFERENCE")
    full, acc_full = probes.shadow_depth(renderer, grid, ps, mats, sun, pts, st)
    preset, acc_preset = probes.shadow_depth(renderer, grid, ps, mats, sun, pts, st,
                                                     p_range=(st.p_min, st.p_max), factor=st.shadow_sampling_factor)
    assert np.array_equal(full, preset) and np.array_equal(acc_full, acc_preset)


def test_interior_steps_are_a_bounded_approximation(renderer, block):
    ps, grid, mats = block
    ref = transmittances(renderer, grid, ps, mats, REFERENCE, seeds=4)
    for k, bound in ((2, 0.01), (4, 0.02)):
        coarse = transmittances(renderer, grid, ps, mats, dict(REFERENCE, interior_step=k), seeds=4)
        assert not np.array_equal(coarse, ref)                       # it does take the larger steps
        assert np.abs(coarse.mean(axis=0) - ref.mean(axis=0)).max() < bound


def test_the_edge_of_a_volume_is_sampled_and_near_a_drawn_surface_every_particle_is_read(renderer, block):
    """The band near the block's free surface: sampled when the phase draws no surface (the
    grid gives its phase), read in full when it does (where the surface lies must not depend
    on sampling noise)."""
    ps, grid, _ = block
    reads = {}
    for surface in (0.0, 0.3):
        mats = [PhaseMaterial(emission=0.0, absorption=1.5 * SPACING ** 3, surface_opacity=surface)]
        for name, fields in (("sampled", SAMPLED["QUALITY"]), ("reference", REFERENCE)):
            st = RenderSettings(transparent=True, **fields)
            reads[surface, name] = renderer.render(grid, ps, CAMERA, mats, st, 12, 12).stats["particle_accesses"]
    # sampled reads: the volume's edge is sampled too; with a surface the edge reads everything
    assert reads[0.0, "sampled"] < 0.8 * reads[0.3, "sampled"]
    band_full = reads[0.3, "sampled"] - reads[0.0, "sampled"]
    assert band_full > 0.3 * reads[0.3, "reference"]         # measured 0.48
