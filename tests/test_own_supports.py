"""Particles with their own support radii (objects of one simulation with different supports,
kernels/scene.py make_particle_set(supports=...)) take other code paths in every preset: each
particle's kernel parameters from the grid build (grid_particle_kernels), per particle in the
sums, the interior cache and the coarse steps. Supports that differ only in the sixth digit
must render as the one support does, for every preset and both kernels: with Epanechnikov's
kernel the grid once gave every particle the cubic spline's parameters (half the reach)."""
import numpy as np
import pytest

from kernels.image_error import rms_error
from kernels.scene import Camera, PhaseMaterial, RenderSettings, make_particle_set, preset_fields
from kernels.sph import KERNELS

SPACING, N = 0.05, 20
CAMERA = Camera.look_at((1.2, -1.5, 0.9), (0, 0, 0), fov_deg=40, aspect=1.0)
MATERIALS = [PhaseMaterial((0.8, 0.3, 0.2), 0.0, 0.9 / N * SPACING ** 2, surface_opacity=0.5),
             PhaseMaterial((0.2, 0.5, 0.9), 0.0, 1.5 / N * SPACING ** 2, surface_opacity=0.5)]


@pytest.fixture(scope="module")
def block():
    """A jittered lattice block of two phases (a bulk for the interior cache, free surfaces and
    an interface between the phases)."""
    g = np.stack(np.meshgrid(*[np.arange(N)] * 3, indexing="ij"), -1).reshape(-1, 3) * SPACING
    g = g - g.mean(axis=0) + np.random.default_rng(0).normal(0, 0.1 * SPACING, g.shape)
    return g, (g[:, 0] > 0).astype(int)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("preset", ["REFERENCE", "QUALITY", "FAST"])
def test_nearly_equal_own_supports_render_as_one_support(renderer, block, kernel, preset):
    positions, phases = block
    one = make_particle_set(positions, 2 * SPACING, phases)
    own = make_particle_set(positions, 2 * SPACING, phases,
                            supports=np.where(np.arange(len(positions)) % 2, 1.0, 1 - 1e-6) * 2 * SPACING)
    assert own.supports is not None and one.supports is None
    images = []
    for ps in (one, own):
        grid = renderer.prepare(ps, kernel)
        assert grid.per_particle_support == (ps is own)
        try:
            images.append(renderer.render(grid, ps, CAMERA, MATERIALS,
                                          RenderSettings(transparent=True, seed=3, **preset_fields(preset)), 48, 48).rgba)
        finally:
            grid.release()
    assert images[0][..., 3].mean() > 0.3                     # the block covers the frame's middle
    assert 255 * rms_error(images[0], images[1]) < 0.05
