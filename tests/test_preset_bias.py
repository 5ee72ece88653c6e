"""The presets' approximations stay small (issue 27, goal 4): on a uniform lattice block
(optical depth 0.9 through it, support 2 spacings, free surfaces all round), each preset's mean
transmittance in the block's middle is within 0.5 % (Quality) and 1.0 % (Fast) of the
Reference's beyond the Jensen gap that the preset's own noise predicts (T Var(tau) / 2: an
unbiased optical depth makes exp(-tau) brighter by that much, tests/test_unbiased.py). The
march's first and last segments used to end at the box's faces, which weighted the samples
there by less than a step (a density ramp within a coarse step of the faces came out thin),
and the interior cache took a lattice's density ripple at one phase on every vertex (Fast
+3.7 %, Quality +1.3 %)."""
import numpy as np
import pytest

from kernels.scene import Camera, PhaseMaterial, RenderSettings, make_particle_set, preset_fields

SPACING = 0.05
N = 20
SEEDS = 32
SIZE = 32
TOLERANCE = {"FAST": 0.010, "QUALITY": 0.005}
CAMERA = Camera.look_at((0.013, 0.007, 3), (0.013, 0.007, 0), up=(0, 1, 0), orthographic=True, ortho_scale=1.2)


@pytest.fixture(scope="module")
def block(renderer):
    g = np.stack(np.meshgrid(*[np.arange(N)] * 3, indexing="ij"), -1).reshape(-1, 3) * SPACING
    ps = make_particle_set(g - g.mean(axis=0), 2.0 * SPACING)
    mats = [PhaseMaterial(emission=0.0, absorption=0.9 / (N * SPACING) * SPACING ** 3)]
    return ps, renderer.prepare(ps), mats


def transmittances(renderer, block, preset):
    ps, grid, mats = block
    return np.array([1.0 - renderer.render(grid, ps, CAMERA, mats,
                                           RenderSettings(transparent=True, seed=k, **preset_fields(preset)),
                                           SIZE, SIZE).rgba[..., 3] for k in range(SEEDS)], np.float64)


@pytest.fixture(scope="module")
def reference(renderer, block):
    return transmittances(renderer, block, "REFERENCE")


def middle():
    """The middle 0.4 of the block's 1.0 (pixels 0.0375 wide)."""
    m = np.zeros((SIZE, SIZE), bool)
    c, h = SIZE // 2, int(round(0.2 / (1.2 / SIZE)))
    m[c - h:c + h, c - h:c + h] = True
    return m


@pytest.mark.parametrize("preset", ["FAST", "QUALITY"])
def test_preset_transmittance_in_the_block_is_the_references_beyond_the_jensen_gap(renderer, block, reference,
                                                                                 preset):
    mid = middle()
    t_ref = reference[:, mid].mean()
    assert abs(t_ref - np.exp(-0.9)) < 0.01 * np.exp(-0.9)      # the Reference itself: the analytic value
    ours = transmittances(renderer, block, preset)
    tau_err = -np.log(np.maximum(ours, 1e-6)) + np.log(np.maximum(reference, 1e-6))
    gap = np.mean((reference * tau_err.var(axis=0, ddof=1) / 2)[:, mid]) / t_ref
    per_seed = (ours - reference)[:, mid].mean(axis=1) / t_ref
    se = per_seed.std(ddof=1) / np.sqrt(SEEDS)
    excess = per_seed.mean() - gap
    assert se < TOLERANCE[preset] / 2, se                  # the measurement can tell
    assert abs(excess) <= TOLERANCE[preset], (excess, gap, se)


@pytest.mark.parametrize("coarse", [2, 3, 8])
def test_a_coarse_march_alone_is_unbiased(renderer, block, reference, coarse):
    """Every particle read, only the march coarsened: its trapezoids over a uniformly shifted
    grid that starts and ends a step outside the box integrate the block's optical depth
    without bias whatever the step (ending at the faces instead: +1.4, +4.3 and +23 % for
    coarse steps 2, 3 and 8), up to the Jensen gap of the march's own jitter."""
    fields = {**preset_fields("REFERENCE"), "coarse_step": coarse}
    ps, grid, mats = block
    ours = np.array([1.0 - renderer.render(grid, ps, CAMERA, mats, RenderSettings(transparent=True, seed=k, **fields),
                                           SIZE, SIZE).rgba[..., 3] for k in range(SEEDS)], np.float64)
    mid = middle()
    t_ref = reference[:, mid].mean()
    tau = -np.log(np.maximum(ours, 1e-6))
    gap = np.mean((ours * tau.var(axis=0, ddof=1) / 2)[:, mid]) / t_ref
    excess = ours[:, mid].mean() / t_ref - 1.0 - gap
    assert abs(excess) < 0.003, (excess, gap)


@pytest.mark.parametrize("coarse", [2, 3])
def test_a_coarse_march_samples_on_the_same_seed_references_grid(renderer, coarse):
    """Goal 4 compares a preset's image with the same-seed Reference's: the coarse march starts
    on the Reference's jitter plus whole base steps, so where it marches base steps (across a
    drawn surface) it brackets the surface as the Reference does, and a lit surface's
    highlights match pass for pass (measured RMSE 0.75 / 0.59 for coarse steps 2 / 3; with the
    jitter scaled by the coarse step 3.5 / 3.2)."""
    from kernels.image_error import covered_rmse
    from kernels.scene import Light
    rng = np.random.default_rng(3)
    g = np.stack(np.meshgrid(*[np.arange(16)] * 3, indexing="ij"), -1).reshape(-1, 3) * SPACING
    ps = make_particle_set(g - g.mean(axis=0) + rng.normal(0, 0.2 * SPACING, g.shape), 2.0 * SPACING)
    s3 = SPACING ** 3
    mats = [PhaseMaterial((0.3, 0.6, 0.9), emission=0.5 * s3, absorption=2.0 * s3, surface_opacity=0.35,
                          shininess=64.0, specular_color=(0.6, 0.6, 0.6), surface_color=(0.3, 0.6, 0.9))]
    grid = renderer.prepare(ps)
    cam = Camera.look_at((1.2, -1.5, 1.0), (0, 0, 0), up=(0, 0, 1), fov_deg=40, aspect=1.0)
    sun = [Light("SUN", (1, 1, 1), 3.0, (-0.4, 0.3, -0.85))]
    errors = []
    for seed in range(4):
        ref = renderer.render(grid, ps, cam, mats, RenderSettings.preset("REFERENCE", transparent=True, seed=seed,
                                                                         lights=sun), 64, 64).rgba
        ours = renderer.render(grid, ps, cam, mats, RenderSettings(**{**preset_fields("REFERENCE"), "coarse_step": coarse},
                                                                   transparent=True, seed=seed, lights=sun), 64, 64).rgba
        assert not np.array_equal(ours, ref)                 # the coarse steps are taken
        errors.append(covered_rmse(ours, ref))
    assert np.mean(errors) < 1.5, errors
