"""The SPH kernels, as the device evaluates them: normalised, with the right gradient."""
import numpy as np
import pytest

from kernels.scene import make_particle_set
from kernels.sph import kernel_functions, kernel_support

KERNELS = ["CUBIC_SPLINE", "EPANECHNIKOV"]


@pytest.mark.parametrize("kernel", KERNELS)
def test_numpy_kernel_radial_integral_is_one(kernel):
    w, _ = kernel_functions(kernel)
    H = kernel_support(kernel, 0.8)
    r = np.linspace(0, H, 200001)
    integral = np.trapezoid(4 * np.pi * r ** 2 * w(r, H), r) if hasattr(np, "trapezoid") else \
        np.trapz(4 * np.pi * r ** 2 * w(r, H), r)
    assert abs(integral - 1) < 1e-3


@pytest.mark.parametrize("kernel", KERNELS)
def test_device_kernel_volume_integral_is_one(renderer, kernel):
    """One particle of unit mass: its density field, summed over a fine 3D lattice, is 1."""
    support_radius = 1.0
    ps = make_particle_set(np.zeros((1, 3)), support_radius)
    grid = renderer.prepare(ps, kernel)
    H = grid.support
    n = 64
    axis = (np.arange(n) + 0.5) / n * 2 * H - H
    pts = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    rho, _, _ = renderer.evaluate(grid, pts)
    integral = rho[:, 0].astype(np.float64).sum() * (2 * H / n) ** 3
    assert abs(integral - 1) < 1e-3


@pytest.mark.parametrize("kernel", KERNELS)
def test_device_gradient_matches_finite_difference(renderer, kernel):
    rng = np.random.default_rng(3)
    pos = rng.uniform(-0.5, 0.5, (40, 3))
    ps = make_particle_set(pos, 0.9)
    grid = renderer.prepare(ps, kernel)
    x = rng.uniform(-0.4, 0.4, (30, 3))
    _, _, grad = renderer.evaluate(grid, x)
    eps = 1e-3
    fd = np.zeros((len(x), 3))
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = eps
        hi = renderer.evaluate(grid, x + e)[0][:, 0].astype(np.float64)
        lo = renderer.evaluate(grid, x - e)[0][:, 0].astype(np.float64)
        fd[:, axis] = (hi - lo) / (2 * eps)
    # Epanechnikov's slope jumps at the support edge: judge points away from that kink
    r = np.linalg.norm(x[:, None] - pos[None], axis=-1)
    smooth = (np.abs(r - grid.support) > 5 * eps).all(axis=1)
    assert smooth.sum() >= 10
    scale = np.abs(fd).max()
    assert np.abs(grad[smooth, 0] - fd[smooth]).max() < 2e-3 * scale


def test_epanechnikov_support_is_half_the_cubic():
    assert kernel_support("EPANECHNIKOV", 2.0) == 1.0
    assert kernel_support("CUBIC_SPLINE", 2.0) == 2.0
    with pytest.raises(ValueError):
        kernel_support("GAUSS", 1.0)
