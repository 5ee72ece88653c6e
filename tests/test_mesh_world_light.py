"""The world's light on meshes (cl/render.cl mesh_world_light) against analytic values and
NumPy quadratures: a plane under an unblocked uniform world reads reflectance x the world
without noise; beside a black wall it reads the share of the sky the wall leaves, the
view factor (1 + d / sqrt(d^2 + H^2)) / 2; under an Environment Texture it reads the
texture's directions (a sky above a dark ground, rotated by a Mapping), a glossy metal the
texture through its GGX lobe, a mirror the texture's value along the mirror direction; with
Shadows the particles shade it. The device's texture lookup is Environment.radiance's."""
import numpy as np
import pytest

from kernels import microfacet
from kernels.environment import Environment
from kernels.mesh import DeviceMesh, MeshMaterial, SceneMeshes, build_bvh, make_mesh_set, merge
from kernels.scene import Camera, PhaseMaterial, RenderSettings, camera_rays, make_particle_set
from kernels.tiling import Region

SKY, GROUND = np.array([0.9, 0.6, 0.3]), np.array([0.05, 0.1, 0.2])
ALBEDO = 0.8


@pytest.fixture(scope="module")
def far_blob(renderer):
    """Particles that neither show nor block: a clear blob far from the meshes."""
    g = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.1
    ps = make_particle_set(g + 500.0, 0.26)
    return ps, renderer.prepare(ps), PhaseMaterial((1, 1, 1), 0.0, 0.0)


def quad(corners, slot=0):
    return make_mesh_set(corners, [[0, 1, 2], [0, 2, 3]], [slot, slot])


def floor(half=200.0, slot=0):
    return quad([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], slot)


def meshes_of(renderer, parts, materials):
    return SceneMeshes(DeviceMesh(renderer.device, build_bvh(merge(parts))), materials)


def sky_environment(rows=64, columns=128, rotation=np.eye(3)):
    """SKY above the horizon, GROUND below (rows bottom first)."""
    pixels = np.empty((rows, columns, 3), np.float32)
    pixels[: rows // 2], pixels[rows // 2:] = GROUND, SKY
    return Environment(pixels, 1.0, rotation)


def render(renderer, scene, camera, meshes, passes, size=8, environment=None, **kw):
    ps, grid, mat = scene
    ambient = kw.pop("ambient", None)
    if environment is not None:
        ambient = tuple(environment.mean_radiance())     # as render_engine/world.py gives it
    base = dict(samples=passes, transparent=True, min_transmittance=0.0, background=(0, 0, 0))
    settings = RenderSettings(**{**base, **kw}, ambient=ambient, environment=environment)
    return renderer.render(grid, ps, camera, [mat], settings, size, size, meshes=meshes).rgba


def looking_along(travel, at=(0.0, 0.0, 0.0), scale=0.01):
    travel = np.asarray(travel, np.float64) / np.linalg.norm(travel)
    at = np.asarray(at, np.float64)
    up = (0, 1, 0) if abs(travel[2]) > 0.99 else (0, 0, 1)
    return Camera.look_at(at - 5 * travel, at, up=up, orthographic=True, ortho_scale=scale)


def test_the_device_lookup_is_the_environment_s(renderer, far_blob):
    """world_radiance on the device, seen in a mirror floor of reflectance 1 (it reflects the
    texture along each pixel's mirror direction, without noise), equals Environment.radiance
    there: a random texture, strength 2, turned 90 degrees about z."""
    rng = np.random.default_rng(3)
    pixels = rng.uniform(0.1, 1.0, (16, 32, 3)).astype(np.float32)
    rotation = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    env = Environment(pixels, 2.0, rotation)
    mirror = MeshMaterial((1.0, 1.0, 1.0), roughness=0.0, metallic=1.0)
    camera = Camera.look_at((0.3, 0.2, 3), (0, 0, 0), up=(0, 1, 0), fov_deg=90.0)
    rgba = render(renderer, far_blob, camera, meshes_of(renderer, [floor()], [mirror]), 1, size=16,
                  environment=env, filter_width=0.0)
    _, d, _, _, pixel = camera_rays(camera, 16, 16, Region(0, 0, 16, 16), np.eye(4))
    reflected = d * np.array([1.0, 1.0, -1.0])
    np.testing.assert_allclose(rgba[..., :3].reshape(-1, 3)[pixel], env.radiance(reflected), rtol=2e-3)


@pytest.mark.parametrize("material", [MeshMaterial((ALBEDO,) * 3),
                                      MeshMaterial((ALBEDO, 0.5, 0.2), roughness=0.3, specular_ior_level=0.5),
                                      MeshMaterial((0.9, 0.7, 0.4), roughness=0.2, metallic=1.0)],
                         ids=["diffuse", "dielectric", "metal"])
def test_an_unblocked_uniform_world_is_reflectance_times_it_without_noise(renderer, far_blob, material):
    """Nothing blocks the world: the sampled term is 0 in every pass (its control variate is
    the whole light), so every pixel of one pass reads the lobes' reflectance x the world."""
    world = (0.3, 0.5, 0.7)
    view = np.radians(40.0)
    camera = looking_along([np.sin(view), 0.0, -np.cos(view)])
    rgba = render(renderer, far_blob, camera, meshes_of(renderer, [floor()], [material]), 1, ambient=world)
    want = microfacet.reflectance(material.lobes(), np.cos(view)) * world
    np.testing.assert_allclose(rgba[..., :3].reshape(-1, 3), np.tile(want, (64, 1)), rtol=1e-4)


def test_a_black_wall_leaves_the_floor_its_view_factor_of_the_sky(renderer, far_blob):
    """A diffuse floor at distance d from a black wall of height H (long in y) sees the
    uniform world over 1 - F of its cosine-weighted hemisphere, F the wall's view factor
    (1 - d / sqrt(d^2 + H^2)) / 2: the mean over passes reads albedo x world x
    (1 + d / sqrt(d^2 + H^2)) / 2 within 3 standard errors (256 seeds' one-pass means)."""
    d, height, world = 0.5, 1.0, 0.6
    wall = quad([[0, -200, 0], [0, 200, 0], [0, 200, height], [0, -200, height]], slot=1)
    meshes = meshes_of(renderer, [floor(), wall], [MeshMaterial((ALBEDO,) * 3), MeshMaterial((0.0,) * 3)])
    passes = 256
    per_pass = [render(renderer, far_blob, looking_along([0, 0, -1], (-d, 0, 0)), meshes, 1, seed=s,
                       ambient=(world,) * 3)[..., 0].mean() for s in range(passes)]
    want = ALBEDO * world * (1 + d / np.hypot(d, height)) / 2
    got, se = np.mean(per_pass), np.std(per_pass, ddof=1) / np.sqrt(passes)
    print(f"floor {got:.5f} +- {se:.5f}, view factor {want:.5f}, unblocked {ALBEDO * world:.5f}")
    assert abs(got - want) < 3 * se + 1e-4
    assert se < 0.02 * want
    # World Sampling off: the mean from every side, unblocked and without noise
    plain = render(renderer, far_blob, looking_along([0, 0, -1], (-d, 0, 0)), meshes, 1, ambient=(world,) * 3,
                   world_sampling=False)
    np.testing.assert_allclose(plain[..., 0], ALBEDO * world, rtol=1e-5)


def seed_mean(renderer, scene, camera, meshes, seeds, **kw):
    """The mean rgb over ``seeds`` one-pass renders and its standard error."""
    per_seed = np.array([render(renderer, scene, camera, meshes, 1, seed=s, **kw)[..., :3].mean((0, 1))
                         for s in range(seeds)])
    return per_seed.mean(0), per_seed.std(0, ddof=1) / np.sqrt(seeds)


def test_a_floor_under_a_sky_reads_the_sky_not_the_texture_s_mean(renderer, far_blob):
    """A floor facing up under SKY above the horizon and GROUND below reads albedo x SKY,
    where the texture's mean (what lit it before) is half that and half the ground: drawn
    from its cosine lobe alone every direction lies in the sky (exact in every pass), with
    the texture's share of the draws too in the mean over seeds (within 3 standard errors);
    turned upside down by a Mapping it reads the ground."""
    from dataclasses import replace
    meshes = meshes_of(renderer, [floor()], [MeshMaterial((ALBEDO,) * 3)])
    camera = looking_along([0, 0, -1])
    lobe_only = replace(sky_environment(), importance=False)
    up = render(renderer, far_blob, camera, meshes, 1, environment=lobe_only)
    np.testing.assert_allclose(up[..., :3].reshape(-1, 3), np.tile(ALBEDO * SKY, (64, 1)), rtol=3e-3)
    got, se = seed_mean(renderer, far_blob, camera, meshes, 64, environment=sky_environment())
    assert np.all(np.abs(got - ALBEDO * SKY) < 3 * se + 1e-4), (got, se)
    flipped = np.diag([1.0, -1.0, -1.0])                  # 180 degrees about x
    down = render(renderer, far_blob, camera, meshes, 1, environment=replace(lobe_only, rotation=flipped))
    np.testing.assert_allclose(down[..., :3].reshape(-1, 3), np.tile(ALBEDO * GROUND, (64, 1)), rtol=3e-3)


def test_a_tilted_plane_sees_sky_and_ground_by_their_view_factors(renderer, far_blob):
    """A diffuse plane tilted by theta sees the sky over (1 + cos theta) / 2 of its
    cosine-weighted hemisphere and the ground over the rest: the mean over seeds reads
    albedo x (SKY (1 + cos) / 2 + GROUND (1 - cos) / 2) within 3 standard errors."""
    theta = np.radians(60.0)
    n = np.array([np.sin(theta), 0.0, np.cos(theta)])
    u, v = np.array([np.cos(theta), 0.0, -np.sin(theta)]), np.array([0.0, 1.0, 0.0])
    plane = quad([10 * (-u - v), 10 * (u - v), 10 * (u + v), 10 * (-u + v)])
    meshes = meshes_of(renderer, [plane], [MeshMaterial((ALBEDO,) * 3)])
    got, se = seed_mean(renderer, far_blob, looking_along(-n), meshes, 128, environment=sky_environment())
    want = ALBEDO * (SKY * (1 + np.cos(theta)) / 2 + GROUND * (1 - np.cos(theta)) / 2)
    print(f"tilted plane {got} +- {se}, view factors {want}")
    assert np.all(np.abs(got - want) < 3 * se + 1e-4) and np.all(se < 0.02 * want)


def sun_environment(rows=256, columns=512):
    """A smooth sky with a broad bright lobe toward SUN_TOWARD: 0.2 + 4 max(0, d.s)^16."""
    polar = np.pi * (1.0 - (np.arange(rows) + 0.5) / rows)          # rows bottom first
    azimuth = 2 * np.pi * (0.5 - (np.arange(columns) + 0.5) / columns)
    p, a = np.meshgrid(polar, azimuth, indexing="ij")
    d = np.stack([np.sin(p) * np.cos(a), np.sin(p) * np.sin(a), np.cos(p)], -1)
    lobe = 0.2 + 4.0 * np.maximum(d @ SUN_TOWARD, 0.0) ** 16
    return Environment(np.repeat(lobe[..., None], 3, axis=2).astype(np.float32) * np.array([1.0, 0.9, 0.8],
                                                                                           np.float32))


SUN_TOWARD = np.array([-np.sin(np.radians(45.0)), 0.0, np.cos(np.radians(45.0))])


def test_a_glossy_metal_reflects_the_texture_through_its_lobe(renderer, far_blob):
    """A metal plane of roughness 0.3 seen at 45 degrees, opposite the texture's bright lobe
    (toward its mirror direction): the mean over seeds is kernels/microfacet.py's lobes
    integrated against the texture over a fine grid of directions, within 3 standard errors
    (and 2 %); far from the mean-lit value it had before."""
    material = MeshMaterial((0.9, 0.8, 0.6), roughness=0.3, metallic=1.0)
    env = sun_environment()
    view = SUN_TOWARD * np.array([1.0, 1.0, -1.0])        # the camera's travel: the lobe's mirror
    meshes = meshes_of(renderer, [floor()], [material])
    got, se = seed_mean(renderer, far_blob, looking_along(view), meshes, 256, environment=env)
    # the quadrature: cell centres of a (polar, azimuth) grid of the upper hemisphere
    k = 720
    polar = (np.arange(k // 4) + 0.5) * (np.pi / 2) / (k // 4)
    azimuth = (np.arange(k) + 0.5) * 2 * np.pi / k
    p, a = np.meshgrid(polar, azimuth, indexing="ij")
    dirs = np.stack([np.sin(p) * np.cos(a), np.sin(p) * np.sin(a), np.cos(p)], -1).reshape(-1, 3)
    solid = (np.sin(p) * (np.pi / 2) / (k // 4) * (2 * np.pi / k)).reshape(-1)
    radiance = env.radiance(dirs)
    lobes, n, v = material.lobes(), np.array([0.0, 0.0, 1.0]), -view / np.linalg.norm(view)
    f_cos = np.array([microfacet.lamp_radiance(lobes, n, v, l, (1, 1, 1)) for l in dirs])
    want = (f_cos * radiance * solid[:, None]).sum(0)
    mean_lit = microfacet.reflectance(lobes, n @ v) * env.mean_radiance()
    print(f"metal {got} +- {se}, quadrature {want}, lit by the mean {mean_lit}")
    assert np.all(np.abs(got - want) < 3 * se + 1e-4) and np.all(np.abs(got - want) < 0.02 * want)
    assert np.all(got > 1.5 * mean_lit)


def test_a_mirror_reflects_what_lies_along_its_mirror_direction(renderer, far_blob):
    """A metal mirror (roughness 0) reads its reflectance x the texture along the mirror
    direction in every pass, and 0 where a black roof blocks that direction."""
    material = MeshMaterial((0.9, 0.8, 0.6), roughness=0.0, metallic=1.0)
    env = sun_environment()
    view = np.radians(50.0)
    travel = np.array([np.sin(view), 0.0, -np.cos(view)])
    mirror_dir = travel * np.array([1.0, 1.0, -1.0])
    meshes = meshes_of(renderer, [floor()], [material])
    rgba = render(renderer, far_blob, looking_along(travel), meshes, 1, environment=env)
    want = microfacet.reflectance(material.lobes(), np.cos(view)) * env.radiance(mirror_dir[None])[0]
    np.testing.assert_allclose(rgba[..., :3].reshape(-1, 3), np.tile(want, (64, 1)), rtol=3e-3)
    roof = quad([[0.5, -9, 0.5], [9, -9, 0.5], [9, 9, 0.5], [0.5, 9, 0.5]], slot=1)
    roofed = meshes_of(renderer, [floor(), roof], [material, MeshMaterial((0.0,) * 3)])
    blocked = render(renderer, far_blob, looking_along(travel), roofed, 1, environment=env)
    np.testing.assert_allclose(blocked[..., :3], 0.0, atol=1e-6)


def test_with_shadows_the_particles_shade_the_world_on_a_floor_beneath_them(renderer):
    """A wide absorbing slab (vertical optical depth 1) above a diffuse floor under a uniform
    world: with Shadows the floor beneath its middle reads albedo x world x the cosine-weighted
    transmittance exp(-1 / cos) of the slab (2 E_3(1) = 0.2194 for an endless slab; the
    directions that leave through its sides bound the value from above, a NumPy quadrature),
    within 3 standard errors; without Shadows it reads the unblocked albedo x world."""
    spacing, layers, tau, world = 0.1, 3, 1.0, 0.5
    g = np.stack(np.meshgrid(np.arange(100), np.arange(100), np.arange(layers), indexing="ij"), -1)
    pos = g.reshape(-1, 3) * spacing
    pos[:, :2] -= pos[:, :2].mean(0)
    ps = make_particle_set(pos + np.array([0.0, 0.0, 0.5]), 2.6 * spacing)
    slab = ps, renderer.prepare(ps), PhaseMaterial((1, 1, 1), 0.0, tau * spacing ** 3 / (layers * spacing))
    meshes = meshes_of(renderer, [floor()], [MeshMaterial((ALBEDO,) * 3)])
    camera = looking_along([0, 0, -1], (0, 0, 0), scale=0.01)
    # the camera looks down through the slab: its own transmittance divides out
    seen = render(renderer, slab, camera, None, 1, ambient=(0.0,) * 3)[..., 3].mean()
    got, se = seed_mean(renderer, slab, camera, meshes, 128, ambient=(world,) * 3, shadows=True)
    through = got[0] / (1 - seen)
    # quadrature over the upper hemisphere: exp(-tau / cos) where the ray leaves through the
    # slab's top (its half width 5 at the height of its mid-plane, 0.6), 1 elsewhere
    polar = (np.arange(4000) + 0.5) * (np.pi / 2) / 4000
    weight = 2 * np.sin(polar) * np.cos(polar) * (np.pi / 2) / 4000          # cosine-weighted
    inside = np.tan(polar) * 0.6 < 5.0
    upper = np.sum(weight * np.where(inside, np.exp(-tau / np.cos(polar)), 1.0))
    endless = np.sum(weight * np.exp(-tau / np.cos(polar)))
    lo, hi = ALBEDO * world * endless, ALBEDO * world * upper
    print(f"floor {through:.5f} +- {se[0] / (1 - seen):.5f}, endless slab {lo:.5f}, with its sides open {hi:.5f}")
    assert lo - 3 * se[0] < through < hi + 3 * se[0]
    plain = render(renderer, slab, camera, meshes, 1, ambient=(world,) * 3)[..., 0].mean() / (1 - seen)
    assert abs(plain - ALBEDO * world) < 1e-3 * ALBEDO * world


def small_sun_environment(rows=32, columns=64, sun_row=24, sun_column=40):
    """A dim sky (0.1) with a 2 x 2 texel sun 400 times as bright, 34 degrees above the
    horizon: most of the light in 0.2 % of the sphere."""
    pixels = np.full((rows, columns, 3), 0.1, np.float32)
    pixels[sun_row:sun_row + 2, sun_column:sun_column + 2] = (40.0, 36.0, 30.0)
    return Environment(pixels)


def hemisphere_quadrature(env, normal, k=1440):
    """The cosine-weighted integral / pi of env.radiance over the hemisphere about ``normal``
    (cell centres of a polar x azimuth grid)."""
    polar = (np.arange(k // 4) + 0.5) * (np.pi / 2) / (k // 4)
    azimuth = (np.arange(k) + 0.5) * 2 * np.pi / k
    p, a = np.meshgrid(polar, azimuth, indexing="ij")
    dirs = np.stack([np.sin(p) * np.cos(a), np.sin(p) * np.sin(a), np.cos(p)], -1).reshape(-1, 3)
    weight = (np.sin(p) * np.cos(p) * (np.pi / 2) / (k // 4) * (2 * np.pi / k)).reshape(-1) / np.pi
    assert np.allclose(normal, (0, 0, 1))
    return (env.radiance(dirs) * weight[:, None]).sum(0)


def test_a_small_sun_in_the_texture_is_found_by_its_own_distribution(renderer, far_blob):
    """A diffuse floor under a small bright sun: the mean over seeds is the hemisphere's
    quadrature within 3 standard errors with the texture's share of draws following its
    texels, and with the lobe alone; the former's spread over seeds is well under half the
    latter's (measured 0.30: the lobe seldom meets the sun)."""
    from dataclasses import replace
    env = small_sun_environment()
    meshes = meshes_of(renderer, [floor()], [MeshMaterial((ALBEDO,) * 3)])
    camera = looking_along([0, 0, -1])
    want = ALBEDO * hemisphere_quadrature(env, (0, 0, 1))
    sampled, se_sampled = seed_mean(renderer, far_blob, camera, meshes, 64, environment=env)
    lobe, se_lobe = seed_mean(renderer, far_blob, camera, meshes, 64, environment=replace(env, importance=False))
    print(f"floor {sampled} +- {se_sampled} (lobe alone {lobe} +- {se_lobe}), quadrature {want}")
    assert np.all(np.abs(sampled - want) < 3 * se_sampled + 1e-4)
    assert np.all(np.abs(lobe - want) < 3 * se_lobe + 1e-4)
    assert np.all(se_sampled < 0.45 * se_lobe)
