"""Spot and Area lamps (kernels/scene.py Light, render.cl light_at): a Spot's cone through
volumes, surfaces and shadows as the NumPy reference renders it; an Area lamp's sampled
irradiance averages to a quadrature of its radiance over its area, and a tiny one lights as a
Point lamp of four times its power. (Both against Cycles: tests/blender/test_meshes.py.)"""
from dataclasses import replace

import numpy as np
import pytest

from kernels import probes
from kernels.image_error import rms_error
from kernels.reference import render_reference
from kernels.scene import Camera, Light, PhaseMaterial, RenderSettings, make_particle_set, spread_falloff

POWER = 100.0


def lit_scene():
    """Two phases of random particles, scattering volumes and a surface, and a camera on them;
    shadows and single scattering on, no ambient light."""
    rng = np.random.default_rng(4)
    pos = rng.uniform(-1, 1, (1500, 3)) * [1.0, 0.8, 0.6]
    phases = np.where(np.linalg.norm(pos - [0.2, 0, 0], axis=1) < 0.5, 7, 2)
    ps = make_particle_set(pos, 0.45, phases=phases)
    mats = [PhaseMaterial((0.2, 0.5, 1.0), 0.0, 0.05, scattering=0.3, anisotropy=0.3),
            PhaseMaterial((1.0, 0.4, 0.1), 0.0, 0.3, scattering=0.2, surface_opacity=0.8,
                          surface_color=(0.9, 0.3, 0.1), specular_color=(1, 1, 1), shininess=40)]
    cam = Camera.look_at((3.0, -3.5, 2.0), (0, 0, 0), fov_deg=45, aspect=32 / 24)
    st = RenderSettings(seed=2, step_size=0.4, transparent=True, ambient=(0, 0, 0),
                        single_scattering=True, shadows=True, shadow_sampling_factor=1.0, shadow_step=1.5)
    return ps, mats, cam, st


def test_a_spot_lamps_cone_lights_surfaces_and_volumes_as_the_reference(renderer):
    """A Spot whose cone's soft edge crosses the particles: the device equals the NumPy
    reference, and the cone leaves part of the object unlit (against the same lamp as a Point)."""
    ps, mats, cam, st = lit_scene()
    spot = Light("SPOT", (1, 0.9, 0.8), 300.0, (0.5, -0.5, 3.0), axis=(-0.1, 0.1, -1.0),
                 spot_size=np.radians(40), spot_blend=0.4)
    st = replace(st, lights=[spot])
    grid = renderer.prepare(ps)
    ours = renderer.render(grid, ps, cam, mats, st, 32, 24).rgba
    ref = render_reference(ps, cam, mats, st, 32, 24)
    point = renderer.render(grid, ps, cam, mats, replace(st, lights=[replace(spot, kind="POINT")]), 32, 24).rgba
    assert ref[..., :3].max() > 0.05
    assert rms_error(ours, ref) < 1e-3
    lit = ours[..., :3].sum(-1) > 0.5 * point[..., :3].sum(-1) + 1e-6
    covered = point[..., :3].sum(-1) > 0.02
    assert 0.1 < lit[covered].mean() < 0.9                     # the cone's edge in view


def tilted_lamp(round_shape: bool, spread: float = np.pi) -> Light:
    """A 0.8 x 0.5 lamp at (0, 0, 2), turned 20 degrees about x: it faces down and a little +y."""
    a = np.radians(20)
    u = np.array([0.4, 0.0, 0.0])
    v = 0.25 * np.array([0.0, np.cos(a), np.sin(a)])
    return Light("AREA", (1.0, 1.0, 1.0), POWER, (0.0, 0.0, 2.0), half_u=tuple(u), half_v=tuple(v), round=round_shape,
                 spread=spread)


def quadrature(light: Light, point, normal, n=400):
    """Irradiance at ``point`` on a surface of ``normal``: the lamp's radiance P / (pi area)
    integrated over its area (midpoint rule, cos at both ends over r^2), one side emitting,
    narrowed by its spread (kernels/scene.py spread_falloff, Cycles' soft-box grid)."""
    a, b = np.meshgrid((np.arange(n) + 0.5) / n * 2 - 1, (np.arange(n) + 0.5) / n * 2 - 1, indexing="ij")
    inside = (a * a + b * b <= 1.0) if light.round else np.ones_like(a, bool)
    u, v = np.asarray(light.half_u), np.asarray(light.half_v)
    y = np.asarray(light.vector) + a[inside, None] * u + b[inside, None] * v
    emits = -np.cross(u, v) / np.linalg.norm(np.cross(u, v))
    to = y - point
    r2 = (to ** 2).sum(1)
    l = to / np.sqrt(r2)[:, None]
    cos_lamp = np.maximum(-(l @ emits), 0.0)
    inverse_tan, gain = spread_falloff(light.spread)
    tan_lamp = np.sqrt(np.maximum(1.0 - cos_lamp ** 2, 0.0)) / np.maximum(cos_lamp, 1e-30)
    cos_lamp = cos_lamp * gain * np.maximum(1.0 - tan_lamp * inverse_tan, 0.0)
    cos_surface = np.maximum(l @ normal, 0.0)
    d_area = 4 * np.linalg.norm(np.cross(u, v)) / n ** 2
    return POWER / (np.pi * light.area) * float((cos_lamp * cos_surface / r2).sum() * d_area)


@pytest.mark.parametrize("round_shape, spread", [(False, np.pi), (True, np.pi), (False, np.radians(70))])
def test_the_sampled_irradiance_averages_to_the_quadrature(renderer, round_shape, spread):
    """Points below, beside, far below and behind the lamp, on surfaces facing up or tilted:
    the mean over 64 x 64 stratified uniforms of the device's irradiance x cos at the surface
    equals the quadrature within 0.5 % (nothing behind the lamp), with and without a Spread."""
    light = tilted_lamp(round_shape, spread)
    cases = [((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)), ((1.5, -0.5, 0.5), (-0.5, 0.2, 1.0)),
             ((0.2, 0.3, -6.0), (0.0, 0.0, 1.0)), ((0.0, 0.5, 1.7), (0.0, 0.3, 1.0))]
    k = 64
    g = (np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="ij"), -1).reshape(-1, 2) + 0.5) / k
    for point, normal in cases:
        normal = np.asarray(normal) / np.linalg.norm(normal)
        l, _, e = probes.light_samples(renderer, light, np.tile(point, (len(g), 1)), g)
        got = float((e[:, 0] * np.maximum(l @ normal, 0.0)).mean())
        want = quadrature(light, np.asarray(point, np.float64), normal)
        assert got == pytest.approx(want, rel=5e-3, abs=1e-9), (point, got, want)
    _, _, e = probes.light_samples(renderer, light, np.tile((0.0, -0.5, 2.5), (len(g), 1)), g)
    assert e.max() == 0.0                                         # behind the lamp: dark


@pytest.mark.parametrize("degrees", [1.0, 30.0, 90.0, 150.0, 179.0, 180.0])
def test_a_spread_keeps_the_lamps_power(degrees):
    """Spread narrows the light into a cone of half its angle and keeps its power: the
    falloff x gain integrated over the hemisphere with Lambert's cosine (a fine quadrature in
    theta) is pi, as without a Spread, and nothing leaves beyond half the Spread."""
    inverse_tan, gain = spread_falloff(np.radians(degrees))
    theta = (np.arange(200_000) + 0.5) / 200_000 * 0.5 * np.pi
    falloff = np.maximum(1.0 - np.tan(theta) * inverse_tan, 0.0) * gain
    power = float((falloff * np.cos(theta) * np.sin(theta)).sum() * 2 * np.pi * (0.5 * np.pi / len(theta)))
    assert power == pytest.approx(np.pi, rel=2e-3)
    assert falloff[theta > np.radians(0.5 * degrees) + 1e-9].max(initial=0.0) == 0.0


def test_a_tiny_area_lamp_lights_as_a_point_lamp_of_four_times_its_power(renderer):
    """A 2 mm lamp 20 units away, facing the particles: radiance P / (pi area) seen at
    cos ~ 1 is irradiance P / (pi r^2), a Point lamp's of power 4 P, through scattering
    volumes, a surface and shadows (the images within the lamp's cosine over the object)."""
    ps, mats, cam, st = lit_scene()
    where = np.array([4.0, -8.0, 17.0])
    facing = -where / np.linalg.norm(where)                       # its -Z toward the particles
    u = np.cross(facing, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(u, facing)                                        # u x v = -facing: emits along facing
    tiny = Light("AREA", (1, 0.9, 0.8), 5000.0, tuple(where), half_u=tuple(1e-3 * u), half_v=tuple(1e-3 * v))
    st = replace(st, lights=[tiny])
    grid = renderer.prepare(ps)
    area = renderer.render(grid, ps, cam, mats, st, 32, 24).rgba
    point = Light("POINT", (1, 0.9, 0.8), 4 * 5000.0, tuple(where))
    as_point = renderer.render(grid, ps, cam, mats, replace(st, lights=[point]), 32, 24).rgba
    assert as_point[..., :3].max() > 0.05
    assert rms_error(area, as_point) < 2e-3
    flipped = replace(tiny, half_v=tuple(-1e-3 * v))              # facing away: no light at all
    dark = renderer.render(grid, ps, cam, mats, replace(st, lights=[flipped]), 32, 24).rgba
    assert dark[..., :3].max() == 0.0


def test_an_area_lamps_points_are_stratified_across_passes(renderer):
    """A plane half in the soft shadow of a floating square under a wide Area lamp: 16 passes
    come out nearer a 256-pass render with the lamp's shuffled Sobol points than with points
    drawn independently in every pass (render.cl INDEPENDENT_PASSES), and both average to it."""
    from kernels.mesh import DeviceMesh, MeshMaterial, SceneMeshes, build_bvh, make_mesh_set
    ps = make_particle_set(np.random.default_rng(0).uniform(-0.1, 0.1, (50, 3)) + [0.0, 0.0, 40.0], 0.05)
    quads = make_mesh_set([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0],
                           [-0.4, -0.4, 0.6], [0.4, -0.4, 0.6], [0.4, 0.4, 0.6], [-0.4, 0.4, 0.6]],
                          [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    meshes = SceneMeshes(DeviceMesh(renderer.device, build_bvh(quads)), [MeshMaterial()])
    lamp = Light("AREA", (1, 1, 1), 200.0, (0.3, 0.0, 2.0), half_u=(0.6, 0.0, 0.0), half_v=(0.0, 0.6, 0.0))
    cam = Camera.look_at((0.0, 0.0, 10.0), (0.0, 0.0, 0.0), up=(0, 1, 0), orthographic=True, ortho_scale=3.0,
                         aspect=48 / 36)
    st = RenderSettings(filter_width=0.0, lights=[lamp], ambient=(0, 0, 0), shadows=True)
    grid = renderer.prepare(ps)
    frame = lambda **kw: renderer.render(grid, ps, cam, [PhaseMaterial()], replace(st, **kw), 48, 36,
                                         meshes=meshes).rgba[..., 0]
    truth = frame(samples=256, seed=7)
    stratified = frame(samples=16, seed=0)
    defines = renderer.defines
    renderer.defines = {**defines, "INDEPENDENT_PASSES": 1}
    try:
        independent = frame(samples=16, seed=0)
    finally:
        renderer.defines = defines
    penumbra = (truth > 0.1 * truth.max()) & (truth < 0.9 * truth.max())
    # image errors against the 256-pass render (RMSE of radiance), not times
    rmse_stratified = rms_error(stratified, truth, penumbra)
    rmse_independent = rms_error(independent, truth, penumbra)
    print(f"area lamp, 16 passes: penumbra RMSE stratified {rmse_stratified:.4f}, independent "
          f"{rmse_independent:.4f} ({penumbra.sum()} pixels)")
    assert penumbra.sum() > 200
    assert rmse_stratified < 0.6 * rmse_independent
    for image in (stratified, independent):
        assert abs(image[penumbra].mean() / truth[penumbra].mean() - 1) < 0.02


def disc_share(s):
    """The share of the unit disc on the far side of a line at signed distance -s from its centre."""
    s = np.clip(s, -1.0, 1.0)
    return 1.0 - (np.arccos(s) - s * np.sqrt(1.0 - s * s)) / np.pi


def test_a_suns_angle_softens_a_shadow_edge_as_its_disc_says(renderer):
    """A Sun straight down with an Angle of 12 degrees, an opaque half-plane x < 0 at height h
    over a plane: at x on the plane the share of the sun's disc in view is that of a disc of
    radius h tan(6 degrees) beyond -x, so the light there is the disc's share of the full
    light (64 passes of the lamp's points against that curve), and without an Angle the edge
    is sharp."""
    from kernels.mesh import DeviceMesh, MeshMaterial, SceneMeshes, build_bvh, make_mesh_set
    W, H, h, angle = 96, 8, 0.8, np.radians(12.0)
    ps = make_particle_set(np.random.default_rng(0).uniform(-0.1, 0.1, (50, 3)) + [30.0, 30.0, -40.0], 0.05)   # out of view and light
    quads = make_mesh_set([[-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0],
                           [-4, -4, h], [0, -4, h], [0, 4, h], [-4, 4, h]], [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    meshes = SceneMeshes(DeviceMesh(renderer.device, build_bvh(quads)), [MeshMaterial()])
    cam = Camera.look_at((0.0, 0.0, 0.5 * h), (0.0, 0.0, 0.0), up=(0, 1, 0), orthographic=True,
                         ortho_scale=0.6, aspect=W / H)            # below the occluder, above the plane
    sun = Light("SUN", (1, 1, 1), 3.0, (0.0, 0.0, -1.0), angle)
    st = RenderSettings(samples=64, filter_width=0.0, lights=[sun], ambient=(0, 0, 0), shadows=True)
    grid = renderer.prepare(ps)
    red = lambda settings: renderer.render(grid, ps, cam, [PhaseMaterial()], settings, W, H, meshes=meshes).rgba[..., 0]
    soft, sharp = red(st), red(replace(st, lights=[replace(sun, size=0.0)], samples=1))
    full = sharp.max()
    x = 0.3 * (2 * (np.arange(W) + 0.5) / W - 1)
    want = disc_share(x / (h * np.tan(0.5 * angle)))
    got = soft.mean(0) / full
    print(f"sun penumbra: max error {np.abs(got - want).max():.4f}, mean {np.abs(got - want).mean():.4f}")
    assert ((want > 0.05) & (want < 0.95)).sum() >= 20
    assert np.abs(got - want).max() < 0.04 and np.abs(got - want).mean() < 0.01
    assert set(np.round(np.unique(sharp / full), 6)) <= {0.0, 1.0}           # no Angle: a sharp edge
