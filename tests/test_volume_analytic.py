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
