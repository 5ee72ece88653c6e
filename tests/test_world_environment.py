"""The world's equirectangular Environment Texture (kernels/environment.py): where directions
land in the image, its mean over the sphere, and the backdrop the renderer composites."""
import numpy as np

from kernels.environment import Environment, block_mean
from kernels.renderer import Region, environment_backdrop
from kernels.scene import Camera, PhaseMaterial, RenderSettings, camera_rays, make_particle_set


def labelled(h=8, w=16) -> np.ndarray:
    """Each texel's value encodes its column and row: (column, row, 1)."""
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    return np.stack([cols, rows, np.ones_like(cols)], -1).astype(np.float32)


def test_directions_land_where_cycles_puts_them():
    """+X at the image's centre, +Y a quarter to the left, -Y a quarter to the right, the
    zenith on the top row (rows bottom first), the nadir on the bottom one; texel centres are
    read exactly and halfway between two columns is their mean; the columns wrap around."""
    env = Environment(labelled())
    at = lambda *d: env.radiance(np.array([d], float))[0]
    # +X: u = 0.5, the boundary between columns 7 and 8; the horizon: between rows 3 and 4
    assert np.allclose(at(1, 0, 0), (7.5, 3.5, 1))
    assert np.allclose(at(0, 1, 0), (3.5, 3.5, 1))
    assert np.allclose(at(0, -1, 0), (11.5, 3.5, 1))
    assert np.allclose(at(0, 0, 1)[1], 7) and np.allclose(at(0, 0, -1)[1], 0)
    # -X: u = 0 (or 1), halfway between the last column and the first
    assert np.allclose(at(-1, -1e-7, 0)[0], 0.5 * (15 + 0))
    # a texel's centre: column 2 (u = 2.5 / 16), row 5 (v = 5.5 / 8)
    phi, theta = (0.5 - 2.5 / 16) * 2 * np.pi, (1 - 5.5 / 8) * np.pi
    assert np.allclose(at(np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)), (2, 5, 1),
                       atol=1e-4)


def test_rotation_and_strength():
    env = Environment(labelled(), strength=2.0, rotation=np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], float))
    # the world's +X is the texture's -Y
    assert np.allclose(env.radiance(np.array([[1.0, 0, 0]]))[0], 2 * np.array([11.5, 3.5, 1]))


def test_the_mean_is_over_the_sphere_not_the_image():
    """A smooth image's mean over the sphere, each row weighted by its band's solid angle,
    equals the Monte Carlo mean of its lookups over uniform directions (a bright polar cap
    counts for little, the equator for much)."""
    h, w = 64, 128
    v = (np.arange(h) + 0.5) / h
    u = (np.arange(w) + 0.5) / w
    polar = np.pi * (1 - v)[:, None] + 0 * u
    pixels = np.stack([np.cos(polar) ** 2 + 0 * u, 1 + 0.5 * np.sin(2 * np.pi * u) + 0 * v[:, None],
                       np.exp(-3 * np.sin(polar))], -1).astype(np.float32)
    env = Environment(pixels, strength=1.5)
    d = np.random.default_rng(0).normal(size=(1_600_000, 3))
    mc = env.radiance(d).mean(axis=0)
    assert np.allclose(env.mean_radiance(), mc, rtol=4e-3)
    # the analytic means over the sphere: <cos^2> = 1/3, <1 + sin> = 1
    assert np.allclose(env.mean_radiance()[:2], 1.5 * np.array([1 / 3, 1.0]), rtol=2e-3)
    assert not np.allclose(env.mean_radiance(), 1.5 * pixels.mean(axis=(0, 1)), rtol=0.05)


def test_the_backdrop_is_the_environment_behind_the_particles():
    """With the film opaque, every pixel shows the environment along its camera ray times the
    transmittance left, and so does the Environment pass."""
    rng = np.random.default_rng(1)
    ps = make_particle_set(rng.uniform(-0.3, 0.3, (800, 3)), 0.15)
    env = Environment(labelled(), strength=0.1)
    cam = Camera.look_at((2.0, -1.5, 0.8), (0, 0, 0), fov_deg=70, aspect=1.5)
    settings = RenderSettings(background=tuple(env.mean_radiance()), environment=env)
    from kernels.renderer import Renderer
    renderer = Renderer()
    grid = renderer.prepare(ps)
    mats = [PhaseMaterial((0.9, 0.6, 0.2), emission=0.0, absorption=0.05)]     # absorbs only: black
    result = renderer.render(grid, ps, cam, mats, settings, 24, 16, passes=True)
    rgba, p = result.rgba, result.passes
    plain = renderer.render(grid, ps, cam, mats, RenderSettings(transparent=True), 24, 16).rgba
    behind = env.radiance(camera_rays(cam, 24, 16, Region.full(24, 16), np.eye(4))[1]).reshape(16, 24, 3)
    transmittance = 1 - plain[..., 3:]
    assert transmittance.min() < 0.5 < transmittance.max()
    assert np.allclose(rgba[..., :3], behind * transmittance, atol=1e-5)
    assert np.allclose(environment_backdrop(settings, cam, 24, 16, Region.full(24, 16)), behind)
    # the Environment pass is that backdrop: the light passes still add up to Combined
    assert np.allclose(p["environment"], behind * transmittance, atol=1e-5)
    assert np.allclose(p["emission"] + p["volume_direct"] + p["surface"] + p["environment"], rgba[..., :3],
                       atol=1e-5)


def test_block_means_of_a_wide_image():
    """What a wide HDRI is kept as (render_engine/world.py): each block's mean, the partial last
    blocks over what they hold, and nearly the same mean over the sphere."""
    rng = np.random.default_rng(2)
    px = rng.uniform(0, 1, (9, 14, 3)).astype(np.float32)
    small = block_mean(px, 4)
    assert small.shape == (3, 4, 3)
    assert np.allclose(small[0, 0], px[:4, :4].mean(axis=(0, 1)))
    assert np.allclose(small[2, 3], px[8:, 12:].mean(axis=(0, 1)))
    smooth = Environment(np.repeat(np.repeat(px, 4, axis=0), 4, axis=1))
    assert np.allclose(Environment(block_mean(smooth.pixels, 4)).mean_radiance(), smooth.mean_radiance(), rtol=1e-6)
