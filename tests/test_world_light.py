"""The world's light on volumes (single scattering of a uniform world radiance, render.cl
in_scattering): the directions of its shadow rays against the Henyey-Greenstein density, the
unshadowed term against its closed form, and the shadowed term's mean over passes against a
NumPy quadrature over directions that shares no code with the device."""
from dataclasses import replace

import numpy as np
import pytest

from kernels.probes import hg_directions
from kernels.reference import _Model
from kernels.renderer import Region
from kernels.scene import Camera, Light, PhaseMaterial, RenderSettings, camera_rays, make_particle_set
from kernels.sph import henyey_greenstein, kernel_support

VIEW = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
WORLD = (0.2, 0.5, 1.0)


def grid_uniforms(n_cos: int = 400, n_phi: int = 64) -> np.ndarray:
    """Midpoints of an n_cos x n_phi grid over [0, 1)^2: a quadrature of the uniforms."""
    a, b = np.meshgrid((np.arange(n_cos) + 0.5) / n_cos, (np.arange(n_phi) + 0.5) / n_phi, indexing="ij")
    return np.stack([a.ravel(), b.ravel()], -1)


@pytest.mark.parametrize("g", [-0.4, 0.0, 0.3, 0.8])
def test_world_shadow_rays_take_the_phase_functions_density(renderer, g):
    l = hg_directions(renderer, g, VIEW, grid_uniforms()).astype(np.float64)
    assert np.allclose(np.linalg.norm(l, axis=1), 1.0, atol=1e-5)
    mu = l @ VIEW
    # the cosine's histogram against 2 pi times the integral of the density over each bin
    edges = np.linspace(-1, 1, 21)
    fine = np.linspace(-1, 1, 20001)
    cdf = np.concatenate([[0], np.cumsum(2 * np.pi * henyey_greenstein(0.5 * (fine[1:] + fine[:-1]), g)
                                         * np.diff(fine))])
    expected = np.diff(np.interp(edges, fine, cdf))
    assert abs(cdf[-1] - 1) < 1e-3
    assert np.abs(np.histogram(mu, edges)[0] / len(mu) - expected).max() < 2e-3
    # the mean direction is g x view (HG's mean cosine is g; the azimuth is uniform about view)
    assert np.allclose(l.mean(axis=0), g * VIEW, atol=2e-3)


def slab(n=(12, 12, 4), spacing=0.1, seed=3):
    """A jittered lattice slab, wide in x and y and thin in z, around the origin."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1).reshape(-1, 3)
    pos = (g - (np.array(n) - 1) / 2) * spacing + rng.uniform(-0.01, 0.01, g.shape)
    return make_particle_set(pos, 2.5 * spacing)


# scattering only (no emission), so the world is the only light
MEDIUM = PhaseMaterial(emission=0.0, absorption=0.003, scattering=0.009, anisotropy=0.6)
CAMERA = Camera.look_at((0.05, 0.03, 3.0), (0.05, 0.03, 0.0), up=(0, 1, 0), orthographic=True,
                        ortho_scale=0.8, clip_start=0.1, clip_end=10.0)


def world_settings(**kw) -> RenderSettings:
    return RenderSettings(**{"samples": 1, "seed": 0, "step_size": 0.25, "transparent": True,
                             "background": WORLD, "single_scattering": True, "filter_width": 0.0, **kw})


def test_unshadowed_world_light_is_the_albedo_times_the_opacity(renderer):
    """Without shadows the phase function integrates to 1: every sample gains kappa_s L_world,
    so a scattering-only medium of one albedo shows L_world x albedo x its opacity, pixel for
    pixel, whatever its density along the ray; with the world's light on volumes off (or a
    black world) it is black."""
    ps = slab()
    grid = renderer.prepare(ps)
    rgba = renderer.render(grid, ps, CAMERA, [MEDIUM], world_settings(), 8, 8).rgba.astype(np.float64)
    albedo = MEDIUM.scattering / (MEDIUM.scattering + MEDIUM.absorption)
    assert rgba[..., 3].min() > 0.5                       # the slab fills the frame
    assert np.allclose(rgba[..., :3], np.array(WORLD) * albedo * rgba[..., 3:], rtol=2e-3, atol=1e-5)
    dark = renderer.render(grid, ps, CAMERA, [MEDIUM], world_settings(background=(0.0, 0.0, 0.0)), 8, 8).rgba
    assert np.abs(dark[..., :3]).max() == 0.0
    off = renderer.render(grid, ps, CAMERA, [MEDIUM], world_settings(world_volume_light=False), 8, 8).rgba
    assert np.abs(off[..., :3]).max() == 0.0 and np.array_equal(off[..., 3], rgba[..., 3].astype(np.float32))


def test_beside_a_lamp_the_worlds_shadow_rays_are_cast_by_its_share_and_stay_unbiased(renderer):
    """Shadowed, where the world is a small share of the unshadowed light its ray is cast with
    probability share / WORLD_RAY_FULL_SHARE and weighted by the inverse (Russian roulette):
    over seeds lamp + world averages to the lamp's frame plus the world's (the lamp's own ray
    has its own salt and sequence, and every particle is read, so the lamp's frame is the same
    in both), while beside a bright sun a dim world casts far fewer rays than alone."""
    ps = slab()
    grid = renderer.prepare(ps)
    sun = [Light("SUN", (1.0, 0.9, 0.8), 20.0, (0.4, 0.2, -1.0))]
    dim = (0.002, 0.005, 0.01)

    def frames(**kw):
        out = [renderer.render(grid, ps, CAMERA, [MEDIUM], world_settings(shadows=True, seed=seed, samples=4, **kw),
                               8, 8) for seed in range(24)]
        return np.array([r.rgba[..., :3].mean() for r in out]), sum(r.stats["shadow_accesses"] for r in out)
    both, both_reads = frames(lights=sun, background=dim)
    lamp, lamp_reads = frames(lights=sun, background=(0.0, 0.0, 0.0))
    world, world_reads = frames(background=dim)
    assert lamp.mean() > 20 * world.mean() > 0.0
    added = both - lamp                                     # per seed: the frame's mean
    se = np.hypot(added.std(ddof=1), world.std(ddof=1)) / np.sqrt(len(added))
    assert abs(added.mean() - world.mean()) < 3 * se        # measured 0.98 +- 0.05 of the world's
    assert se < 0.1 * world.mean()
    assert both_reads - lamp_reads < 0.2 * world_reads      # measured 0.09: cast with p = share / 0.25


def quadrature_frame(ps, settings, pixels_world, view=(0.0, 0.0, -1.0), n_dirs=160):
    """The expected radiance of rays straight down (-z) through ``pixels_world`` (x, y):
    sigma and kappa_s from the NumPy reference's brute-force SPH sums on a fine lattice
    (trilinear between its points), the camera ray and each shadow ray integrated in fine steps,
    and the phase-weighted mean transmittance toward the world over a Fibonacci sphere of
    ``n_dirs`` directions weighted by the Henyey-Greenstein density about ``view`` (the
    rays' travel direction)."""
    support = kernel_support(settings.kernel, ps.support_radius)
    model = _Model(ps, [MEDIUM], settings, support, 1.0)
    lo, hi = model.box
    axes = [np.linspace(lo[a], hi[a], int(np.ceil((hi[a] - lo[a]) / 0.02)) + 1) for a in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    s = model.sample(pts)
    sigma = s["sigma"].reshape([len(a) for a in axes])
    scatter = s["scatter"].reshape(sigma.shape)

    def trilinear(field, x):
        f = np.stack([np.interp(x[:, a], axes[a], np.arange(len(axes[a]))) for a in range(3)], -1)
        i = np.minimum(np.floor(f).astype(int), np.array(field.shape) - 2)
        w = f - i
        out = 0.0
        for corner in np.ndindex(2, 2, 2):
            c = np.array(corner)
            out = out + field[tuple((i + c).T)] * np.prod(np.where(c, w, 1 - w), axis=1)
        inside = np.all((x >= lo) & (x <= hi), axis=1)
        return np.where(inside, out, 0.0)

    k = np.arange(n_dirs) + 0.5
    cos_p, phi = 1 - 2 * k / n_dirs, np.pi * (1 + 5 ** 0.5) * k
    dirs = np.stack([np.sqrt(1 - cos_p ** 2) * np.cos(phi), np.sqrt(1 - cos_p ** 2) * np.sin(phi), cos_p], -1)
    weights = henyey_greenstein(dirs @ np.asarray(view), MEDIUM.anisotropy)
    weights /= weights.sum()
    h, h_shadow = 0.01, 0.02
    reach = np.arange(0.5 * h_shadow, np.linalg.norm(hi - lo), h_shadow)
    out = []
    for x, y in pixels_world:
        ts = np.arange(0.5 * h, hi[2] - lo[2], h)
        points = np.stack([np.full_like(ts, x), np.full_like(ts, y), hi[2] - ts], -1)
        sig, sca = trilinear(sigma, points), trilinear(scatter, points)
        shadow_pts = points[:, None, None, :] + reach[None, None, :, None] * dirs[None, :, None, :]
        tau = trilinear(sigma, shadow_pts.reshape(-1, 3)).reshape(len(ts), n_dirs, len(reach)).sum(-1) * h_shadow
        mean_t = np.exp(-tau) @ weights
        t_cam = np.exp(-np.concatenate([[0.0], np.cumsum(sig * h)[:-1]]))
        with np.errstate(invalid="ignore", divide="ignore"):
            seg = np.where(sig > 0, (1 - np.exp(-sig * h)) / sig, h)
        out.append(np.sum(t_cam * seg * sca * mean_t) * np.array(WORLD))
    return np.array(out)


def test_shadowed_world_light_averages_to_the_quadrature(renderer):
    """The shadow ray toward a direction drawn with the phase function estimates the
    phase-weighted mean transmittance out of the box: over seeds the frame averages to the
    quadrature's radiance (within 2 % and 3 standard errors; the camera ray's step is 0.1
    support, where the march's own discretisation is 0.3 % over the frame, 4 % at 0.25), and
    not to the quadrature of
    the phase function turned around (the forward-scattering medium near the slab's top
    face sees the bright world above it one way round, the slab below it the other)."""
    ps = slab()
    grid = renderer.prepare(ps)
    settings = world_settings(shadows=True, shadow_sampling_factor=1.0, samples=16, step_size=0.1)
    frames = np.array([renderer.render(grid, ps, CAMERA, [MEDIUM], replace(settings, seed=seed), 4, 4).rgba
                       for seed in range(8)], np.float64).reshape(8, 16, 4)
    origins = camera_rays(CAMERA, 4, 4, Region.full(4, 4), np.eye(4))[0]
    pick = [5, 10, 3, 13]
    expected = quadrature_frame(ps, settings, origins[pick, :2])
    turned = quadrature_frame(ps, settings, origins[pick, :2], view=(0.0, 0.0, 1.0))
    ours = frames[:, pick, :3]
    mean, se = ours.mean(axis=0), ours.std(axis=0, ddof=1) / np.sqrt(len(ours))
    assert np.all(np.abs(mean - expected) <= 0.02 * expected + 3 * se)
    assert np.all(np.abs(mean - turned) > 0.1 * expected)


def two_tone_environment(rows=64, columns=128):
    """An Environment Texture: a dim blue sky above the horizon, a bright warm ground below."""
    from kernels.environment import Environment
    pixels = np.empty((rows, columns, 3), np.float32)
    pixels[: rows // 2], pixels[rows // 2:] = (1.0, 0.7, 0.3), (0.2, 0.3, 0.5)
    return Environment(pixels)


def test_an_environment_texture_lights_volumes_through_the_phase_function(renderer):
    """Unshadowed under a texture (ground below, sky above), an isotropic medium reads the
    texture's mean over the sphere x albedo x opacity, pixel for pixel without noise; a
    forward-scattering one (g = 0.6, the camera looking down) reads mostly the ground behind
    it: its mean over seeds is the quadrature of HG(l.d, g) L(l) over the sphere within 3
    standard errors, far from the mean."""
    env = two_tone_environment()
    ps = slab()
    grid = renderer.prepare(ps)
    albedo = MEDIUM.scattering / (MEDIUM.scattering + MEDIUM.absorption)
    settings = world_settings(background=tuple(env.mean_radiance()), environment=env)
    isotropic = replace(MEDIUM, anisotropy=0.0)
    rgba = renderer.render(grid, ps, CAMERA, [isotropic], settings, 8, 8).rgba.astype(np.float64)
    assert np.allclose(rgba[..., :3], env.mean_radiance() * albedo * rgba[..., 3:], rtol=2e-3, atol=1e-5)
    seeds = 64
    lit = np.array([(lambda px: (px[..., :3] / px[..., 3:]).mean((0, 1)))(
        renderer.render(grid, ps, CAMERA, [MEDIUM], replace(settings, seed=s), 8, 8).rgba.astype(np.float64))
        for s in range(seeds)]) / albedo
    got, se = lit.mean(0), lit.std(0, ddof=1) / np.sqrt(seeds)
    mu = (np.arange(20000) + 0.5) / 20000 * 2 - 1                  # cos(l, travel), travel -z
    weight = 2 * np.pi * henyey_greenstein(mu, MEDIUM.anisotropy) * (2 / 20000)
    below = weight[mu > 0].sum()                                     # toward the ground
    want = below * np.array([1.0, 0.7, 0.3]) + (1 - below) * np.array([0.2, 0.3, 0.5])
    print(f"forward scattering {got} +- {se}, quadrature {want}, the texture's mean {env.mean_radiance()}")
    assert abs(weight.sum() - 1) < 1e-3
    assert np.all(np.abs(got - want) < 3 * se + 1e-4)
    assert np.all(np.abs(got - env.mean_radiance()) > 10 * se)


def test_an_environment_texture_lights_particle_surfaces_from_their_side(renderer):
    """An opaque particle surface under the texture: the slab's top (its normal up) reads its
    diffuse colour x the sky above it, where the texture's mean lit it before; seen from below,
    its underside reads the ground. Its directions drawn from the cosine lobe alone, in every
    pass (each lies on the normal's side); the texture's share drawn from its own distribution,
    in the mean over seeds within 3 standard errors."""
    env = replace(two_tone_environment(), importance=False)
    ps = slab()
    grid = renderer.prepare(ps)
    surface = PhaseMaterial(emission=0.0, absorption=1e-5, surface_opacity=1.0, surface_color=(0.8, 0.6, 0.4))
    settings = world_settings(background=tuple(env.mean_radiance()), environment=env, single_scattering=False)
    below = Camera.look_at((0.05, 0.03, -3.0), (0.05, 0.03, 0.0), up=(0, 1, 0), orthographic=True,
                           ortho_scale=0.4, clip_start=0.1, clip_end=10.0)
    for camera, side in ((CAMERA, (0.2, 0.3, 0.5)), (below, (1.0, 0.7, 0.3))):
        rgba = renderer.render(grid, ps, camera, [surface], settings, 8, 8).rgba.astype(np.float64)
        middle = rgba[2:6, 2:6]
        assert np.all(middle[..., 3] > 0.999)
        np.testing.assert_allclose(middle[..., :3].reshape(-1, 3), np.tile(np.multiply((0.8, 0.6, 0.4), side), (16, 1)),
                                   rtol=1e-3)
    sampled = replace(settings, environment=two_tone_environment())
    per_seed = np.array([renderer.render(grid, ps, CAMERA, [surface], replace(sampled, seed=s), 8, 8).rgba[2:6, 2:6, :3]
                         .mean((0, 1)) for s in range(64)])
    got, se = per_seed.mean(0), per_seed.std(0, ddof=1) / 8.0
    want = np.multiply((0.8, 0.6, 0.4), (0.2, 0.3, 0.5))
    assert np.all(np.abs(got - want) < 3 * se + 1e-5), (got, se, want)
