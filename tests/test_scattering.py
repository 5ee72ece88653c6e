"""Single scattering with volumetric shadows (paper eq. 1-3, section 4.3)."""
import numpy as np
import pytest

from kernels import probes
from kernels.image_error import rms_error
from kernels.reference import render_reference
from kernels.scene import Camera, Light, PhaseMaterial, RenderSettings, make_particle_set
from kernels.sph import henyey_greenstein


@pytest.mark.parametrize("g", [-0.8, 0.0, 0.5, 0.9])
def test_henyey_greenstein_is_normalised_with_mean_cosine_g(renderer, g):
    mu = np.linspace(-1, 1, 400001)
    trap = np.trapezoid if hasattr(np, "trapezoid") else np.trapz
    for f in (probes.hg(renderer, g, mu).astype(np.float64), henyey_greenstein(mu, g)):
        assert trap(2 * np.pi * f, mu) == pytest.approx(1.0, abs=1e-3)
        assert trap(2 * np.pi * f * mu, mu) == pytest.approx(g, abs=1e-3)


def block(lo, hi, s):
    axes = [np.arange(a, b + s / 2, s) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def shadow_scene(with_slab=True):
    """A thin scattering cloud (phase 0) under an absorbing slab (phase 1), sun from above."""
    s = 0.05
    cloud = block((-0.3, -0.3, -0.3), (0.3, 0.3, 0.3), s)
    slab = block((-0.6, -0.6, 0.7), (0.6, 0.6, 0.9), s)               # 5 layers thick
    pos = np.concatenate([cloud, slab]) if with_slab else cloud
    phase = np.concatenate([np.zeros(len(cloud), int), np.ones(len(slab) if with_slab else 0, int)])
    ps = make_particle_set(pos, 2.5 * s, phases=phase if with_slab else None)
    rho0 = 1 / s ** 3
    kappa_slab = 0.8 / (rho0 * 5 * s)                                   # slab optical depth 0.8
    mats = [PhaseMaterial(emission=0.0, absorption=0.0, scattering=0.02 / rho0, anisotropy=0.3),
            PhaseMaterial(emission=0.0, absorption=kappa_slab, visible=True)]
    return ps, mats, 0.8


SIDE = Camera.look_at((0, -4, 0), (0, 0, 0), orthographic=True, ortho_scale=0.5)   # slab out of view


def test_absorbing_slab_shadows_the_lit_region_by_its_optical_depth(renderer):
    sun = Light("SUN", (1, 1, 1), 3.0, (0.0, 0.0, -1.0))
    results = {}
    for with_slab in (True, False):
        ps, mats, tau = shadow_scene(with_slab)
        grid = renderer.prepare(ps)
        st = RenderSettings(lights=[sun], single_scattering=True, shadows=True, shadow_sampling_factor=1.0,
                            shadow_step=0.5, transparent=True, ambient=(0, 0, 0), step_size=0.25)
        results[with_slab] = renderer.render(grid, ps, SIDE, mats[:len(ps.phase_values)], st, 8, 8).rgba
    lit, unshadowed = results[True][2:6, 2:6, 0], results[False][2:6, 2:6, 0]
    assert unshadowed.min() > 0
    assert np.allclose(lit / unshadowed, np.exp(-tau), rtol=0.02)


def test_scattering_off_or_shadows_off_change_what_they_should(renderer):
    ps, mats, tau = shadow_scene(True)
    grid = renderer.prepare(ps)
    sun = Light("SUN", (1, 1, 1), 3.0, (0.0, 0.0, -1.0))
    base = dict(lights=[sun], transparent=True, ambient=(0, 0, 0), shadow_sampling_factor=1.0)
    off = renderer.render(grid, ps, SIDE, mats, RenderSettings(**base), 8, 8)
    no_shadow = renderer.render(grid, ps, SIDE, mats, RenderSettings(single_scattering=True, **base), 8, 8)
    shadowed = renderer.render(grid, ps, SIDE, mats, RenderSettings(single_scattering=True, shadows=True, **base), 8, 8)
    assert off.rgba[..., :3].max() == 0                                 # no emission, no scattering
    assert no_shadow.stats["shadow_accesses"] == 0 < shadowed.stats["shadow_accesses"]
    assert shadowed.rgba[..., 0].sum() < 0.6 * no_shadow.rgba[..., 0].sum()


@pytest.mark.parametrize("world, shadows", [((0.0, 0.0, 0.0), True), ((0.02, 0.02, 0.04), False)])
def test_scattering_and_shadows_equal_the_reference(renderer, world, shadows):
    """The lamps' in-scattering and shadows under a black world, and the world lighting the
    surfaces and the volumes unshadowed (the reference does not sample the world's shadow
    rays: tests/test_world_light.py compares their averages)."""
    rng = np.random.default_rng(8)
    pos = rng.uniform(-1, 1, (1200, 3)) * [1.0, 0.8, 0.6]
    phases = np.where(np.linalg.norm(pos - [0.2, 0, 0.1], axis=1) < 0.45, 1, 0)
    ps = make_particle_set(pos, 0.45, phases=phases, attribute=(pos[:, 0] + 1) / 2)
    mats = [PhaseMaterial((0.2, 0.5, 1.0), 0.01, 0.05, scattering=0.15, anisotropy=0.4,
                          transfer=np.array([[0.3, 0.6, 1, 0.5], [1, 1, 0.2, 1.0]])),
            PhaseMaterial((1.0, 0.4, 0.1), 0.02, 0.3, scattering=0.2, anisotropy=-0.3, surface_opacity=0.6,
                          surface_color=(0.9, 0.3, 0.1), specular_color=(1, 1, 1), shininess=40)]
    lights = [Light("SUN", (1, 0.9, 0.8), 2.0, (-0.4, 0.3, -1)), Light("POINT", (0.6, 0.7, 1), 60.0, (1.5, -2.5, 2))]
    cam = Camera.look_at((3.0, -3.5, 2.0), (0, 0, 0), fov_deg=45, aspect=32 / 24)
    st = RenderSettings(seed=2, step_size=0.4, transparent=True, lights=lights, ambient=world,
                        single_scattering=True, shadows=shadows, shadow_sampling_factor=1.0, shadow_step=1.5)
    grid = renderer.prepare(ps)
    ours = renderer.render(grid, ps, cam, mats, st, 32, 24).rgba
    ref = render_reference(ps, cam, mats, st, 32, 24)
    assert ref[..., :3].max() > 0.05
    assert rms_error(ours, ref) < 1e-3


def test_shadow_factor_one_with_p_one_is_unsampled_and_smaller_factors_are_unbiased(renderer):
    ps, mats, tau = shadow_scene(True)
    grid = renderer.prepare(ps)
    sun = Light("SUN", (1, 1, 1), 1.0, (0.0, 0.0, -1.0))
    st = RenderSettings(shadow_step=0.5)
    pts = np.random.default_rng(3).uniform(-0.25, 0.25, (300, 3))
    exact, acc_full = probes.shadow_depth(renderer, grid, ps, mats, sun, pts, st)
    again, _ = probes.shadow_depth(renderer, grid, ps, mats, sun, pts, st, factor=1.0, pass_index=5)
    assert np.array_equal(exact, again)                                  # p = 1: no randomness
    assert np.allclose(exact, tau + np.median(exact - tau), atol=0.05)   # the slab's depth (+ the cloud's)
    draws, accs = zip(*[probes.shadow_depth(renderer, grid, ps, mats, sun, pts, st, factor=0.1, pass_index=k)
                        for k in range(64)])
    draws = np.array(draws, np.float64)
    assert np.mean(accs) < 0.2 * acc_full.mean()                         # fewer shadow-ray accesses
    err = {k: rms_error(draws[:k].mean(axis=0), exact) for k in (1, 4, 16, 64)}
    assert err[1] > err[4] > err[16] > err[64] and err[64] < err[1] / 5
    signed = draws.mean(axis=0) - exact
    assert abs(signed.mean()) < 4 * signed.std() / np.sqrt(signed.size)


def test_bad_shadow_settings_are_rejected(renderer):
    for bad in (dict(shadow_sampling_factor=0.0), dict(shadow_sampling_factor=1.5), dict(shadow_step=0.0)):
        with pytest.raises(ValueError, match="shadow"):
            RenderSettings(**bad).validate()
