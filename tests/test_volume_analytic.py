"""Analytic volume cases: a uniform slab's transmittance."""
import numpy as np
import pytest

from kernels.scene import Camera, PhaseMaterial, RenderSettings, make_particle_set


def lattice(nx, ny, nz, spacing):
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1)
    return g.reshape(-1, 3).astype(np.float64) * spacing


@pytest.mark.parametrize("kernel", ["CUBIC_SPLINE", "EPANECHNIKOV"])
def test_slab_transmittance_is_beer_lambert(renderer, kernel):
    s, layers = 0.1, 30
    pos = lattice(14, 14, layers, s)
    pos[:, :2] -= pos[:, :2].mean(axis=0)
    support = 2.6 * s if kernel == "CUBIC_SPLINE" else 5.0 * s   # Epanechnikov gets h = support/2
    ps = make_particle_set(pos, support)
    grid = renderer.prepare(ps, kernel)
    rho0 = 1.0 / s ** 3                      # m = 1 per lattice cell
    L = layers * s
    kappa = 1.2 / (rho0 * L)                 # optical depth 1.2
    cam = Camera.look_at((0, 0, 10), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=0.2)
    settings = RenderSettings(step_size=0.25, kernel=kernel, samples=4, transparent=True, min_transmittance=0)
    res = renderer.render(grid, ps, cam, [PhaseMaterial((1, 1, 1), 0.0, kappa)], settings, 5, 5)
    transmittance = 1 - res.rgba[..., 3]
    expected = np.exp(-kappa * rho0 * L)
    assert np.all(np.abs(transmittance / expected - 1) < 0.01)
    assert res.rgba[..., :3].max() == 0      # no emission


def test_emission_only_slab_radiance_is_column_integral(renderer):
    """With absorption ~0 the radiance is emission * integral of rho."""
    s, layers = 0.1, 20
    pos = lattice(14, 14, layers, s)
    pos[:, :2] -= pos[:, :2].mean(axis=0)
    ps = make_particle_set(pos, 2.6 * s)
    grid = renderer.prepare(ps)
    cam = Camera.look_at((0, 0, 10), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=0.2)
    e = 1e-3
    res = renderer.render(grid, ps, cam, [PhaseMaterial((1, 0.5, 0.25), e, 0.0)],
                          RenderSettings(step_size=0.25, transparent=True), 4, 4)
    expected = e * layers * s / s ** 3
    assert np.allclose(res.rgba[..., 0], expected, rtol=0.01)
    assert np.allclose(res.rgba[..., 1], 0.5 * expected, rtol=0.01)


def test_volume_interfaces_at_the_first_guess_stay_within_their_bound(renderer):
    """Fast and Quality split a segment between two phases drawn without a surface at the first
    guess from its ends (locate_volume_interfaces False: no point read). Through two stacked
    slabs of optical depth 0.3 and 1.5 the transmittance stays within 1 % of the one with every
    interface located (measured: 0.3 %), which is itself Beer-Lambert's within 5 % (3 % above it:
    near the interface only the dominant phase's extinction is taken), and the searches' reads
    are gone (9 % of the frame's)."""
    s, layers = 0.1, 15
    pos = lattice(14, 14, 2 * layers, s)
    pos[:, :2] -= pos[:, :2].mean(axis=0)
    phases = (pos[:, 2] >= layers * s - 1e-9).astype(int)
    ps = make_particle_set(pos, 2.6 * s, phases)
    grid = renderer.prepare(ps)
    rho0, L = 1.0 / s ** 3, layers * s
    mats = [PhaseMaterial((1, 1, 1), 0.0, 0.3 / (rho0 * L)), PhaseMaterial((1, 1, 1), 0.0, 1.5 / (rho0 * L))]
    cam = Camera.look_at((0, 0, 10), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=0.2)
    located, guessed = (
        renderer.render(grid, ps, cam, mats, RenderSettings(
            step_size=0.25, coarse_step=3, samples=16, transparent=True, min_transmittance=0, filter_width=0.0,
            locate_volume_interfaces=locate), 5, 5)
        for locate in (True, False))
    t_located, t_guessed = (1 - r.rgba[..., 3] for r in (located, guessed))
    assert np.all(np.abs(t_located / np.exp(-1.8) - 1) < 0.05)
    assert np.all(np.abs(t_guessed / t_located - 1) < 0.01)
    assert guessed.stats["particle_accesses"] < 0.95 * located.stats["particle_accesses"]
