"""Motion blur (kernels/motion.py): each pass renders the particles at its time of the shutter.
The times are uniform over seeds and stratified over passes; still particles render as without
motion blur; one pass is the particles at its time; the blur of a moving blob has the mean
and spread that the shutter's box convolution gives."""
import numpy as np
import pytest

from kernels.motion import Motion, shutter_fraction
from kernels.scene import Camera, PhaseMaterial, RenderSettings, make_particle_set


def test_pass_times_are_uniform_over_seeds_and_stratified_over_passes():
    m = Motion.from_shutter(np.zeros((1, 3)), 0.5, "CENTER")
    assert m.shutter == (-0.25, 0.25)
    assert Motion.from_shutter(np.zeros((1, 3)), 0.5, "START").shutter == (0.0, 0.5)
    assert Motion.from_shutter(np.zeros((1, 3)), 0.5, "END").shutter == (-0.5, 0.0)
    seeds = 4096
    for i in (0, 1, 6):
        t = np.array([m.time(i, s) for s in range(seeds)])
        assert t.min() >= -0.25 and t.max() <= 0.25
        se_mean, se_var = 0.5 / np.sqrt(12 * seeds), 0.5 ** 2 / 12 * 2 / np.sqrt(seeds)
        assert abs(t.mean()) < 4 * se_mean
        assert abs(t.var() - 0.5 ** 2 / 12) < 4 * se_var
    for seed in (0, 7):
        for k in (1, 2, 3, 4):
            # the first 2^k passes: the points i / 2^k of the (circular) shutter, shifted
            fractions = np.array([shutter_fraction(i, seed) for i in range(2 ** k)])
            offset = ((fractions - fractions.min()) * 2 ** k) % 2 ** k
            assert np.allclose(np.sort(offset), np.arange(2 ** k), atol=1e-6)


def blob(n=600, seed=2):
    rng = np.random.default_rng(seed)
    pos = rng.normal(0, 0.12, (n, 3))
    return make_particle_set(pos, 0.12)


CAMERA = Camera.look_at((0, 0, 3), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=2.0, clip_start=0.1,
                        clip_end=10)
MATS = [PhaseMaterial((1.0, 0.8, 0.6), emission=1.0, absorption=1.0)]


@pytest.mark.parametrize("preset", ["REFERENCE", "FAST"])
def test_still_particles_render_as_without_motion_blur(renderer, preset):
    ps = blob()
    grid = renderer.prepare(ps)
    settings = RenderSettings.preset(preset, samples=3, seed=5, transparent=True)
    still = renderer.render(grid, ps, CAMERA, MATS, settings, 24, 24).rgba
    blurred = renderer.render(grid, ps, CAMERA, MATS, settings, 24, 24,
                              motion=Motion.from_shutter(np.zeros((ps.count, 3)), 0.5)).rgba
    assert np.array_equal(still, blurred)


def test_one_pass_renders_the_particles_at_its_time(renderer):
    ps = blob()
    grid = renderer.prepare(ps)
    settings = RenderSettings(samples=1, seed=2, transparent=True)
    motion = Motion.from_shutter(np.tile([[0.6, 0.1, 0.0]], (ps.count, 1)), 1.0, "START")
    t = motion.time(0, 2)
    assert 0.05 < t < 0.95
    moved = motion.moved(ps, t)
    assert np.allclose(moved.positions - ps.positions, t * np.array([0.6, 0.1, 0.0]), atol=1e-6)
    blurred = renderer.render(grid, ps, CAMERA, MATS, settings, 24, 24, motion=motion).rgba
    there = renderer.render(renderer.prepare(moved), moved, CAMERA, MATS, settings, 24, 24).rgba
    assert np.array_equal(blurred, there)


def test_the_blur_is_the_shutters_box_over_the_motion(renderer):
    """A blob moving along x by D a frame, shutter s centred: over the passes its opacity keeps
    its total and its centroid, and its spread along x grows by D^2 s^2 / 12 (the variance of
    the box of width D s it is convolved with); across x nothing changes."""
    ps = blob(n=1500)
    grid = renderer.prepare(ps)
    settings = RenderSettings(samples=32, seed=1, transparent=True, step_size=0.3)
    D, s = 0.8, 1.0
    motion = Motion.from_shutter(np.tile([[D, 0.0, 0.0]], (ps.count, 1)), s, "CENTER")
    still = renderer.render(grid, ps, CAMERA, MATS, settings, 64, 64).rgba[..., 3].astype(np.float64)
    blurred = renderer.render(grid, ps, CAMERA, MATS, settings, 64, 64, motion=motion).rgba[..., 3].astype(np.float64)
    x = (np.arange(64) + 0.5) / 64 * 2.0 - 1.0                 # world x of the columns

    def moments(alpha, axis):
        profile = alpha.sum(axis=axis)
        total = profile.sum()
        mean = (profile * x).sum() / total
        return total, mean, (profile * (x - mean) ** 2).sum() / total
    (t0, m0, v0), (t1, m1, v1) = moments(still, 0), moments(blurred, 0)     # along x (columns)
    assert abs(t1 - t0) < 0.01 * t0
    assert abs(m1 - m0) < 0.01
    assert v1 - v0 == pytest.approx(D ** 2 * s ** 2 / 12, rel=0.02)          # measured 0.1 %
    (_, _, w0), (_, _, w1) = moments(still, 1), moments(blurred, 1)         # along y (rows)
    assert w1 == pytest.approx(w0, rel=0.03)
