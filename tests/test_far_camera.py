"""A scene far from the world origin renders as the same scene near it: positions, supports,
camera and clip distances times s, coefficients / s (the same optical depths). The device
works in float32, so what it gets must stay precise relative to the scene's size: the image
plane lies a unit from the eye, which at an eye 1e7 away was below the eye's precision (every
pixel one ray, the image distorted at 1e6 and empty at 1e7)."""
import numpy as np
import pytest

from kernels.image_error import rms_error
from kernels.scene import Camera, Lens, PhaseMaterial, RenderSettings, make_particle_set

FAR = 1e7
W, H = 32, 24
SETTINGS = RenderSettings(samples=1, p_min=1, p_max=1, transparent=True, filter_width=0.0, detail_samples=1)


def block(scale):
    """A jittered 10^3 lattice of side `scale` centred at (0.5, 0.5, 0.5) `scale`, of constant density."""
    g = (np.arange(10) + 0.5) / 10
    cube = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    cube += np.random.default_rng(0).uniform(-0.01, 0.01, cube.shape)
    return make_particle_set(cube * scale, 0.25 * scale, mass=np.full(len(cube), scale ** 3 / len(cube)))


def camera(scale, orthographic=False, lens=False):
    centre = np.full(3, 0.5 * scale)
    cam = Camera.look_at(centre + np.array([0.0, -5.0, 0.8]) * scale, centre, fov_deg=20, aspect=W / H,
                         orthographic=orthographic, ortho_scale=1.6 * scale,
                         clip_start=0.01 * scale, clip_end=100 * scale)
    if lens:
        cam.lens = Lens(radius=0.05 * scale, focus_distance=3.0 * scale)
    return cam


def render(renderer, scale, **kind):
    particles = block(scale)
    grid = renderer.prepare(particles)
    try:
        materials = [PhaseMaterial((0.2, 0.5, 1.0), 0.5 / scale, 0.5 / scale)]
        return renderer.render(grid, particles, camera(scale, **kind), materials, SETTINGS, W, H).rgba
    finally:
        grid.release()


@pytest.mark.parametrize("kind", [{}, {"orthographic": True}, {"lens": True}],
                         ids=["perspective", "orthographic", "depth-of-field"])
def test_a_scene_1e7_from_the_origin_renders_as_at_the_origin(renderer, kind):
    near, far = render(renderer, 1.0, **kind), render(renderer, FAR, **kind)
    assert 0.05 < near[..., 3].mean() < 0.6                   # a block in the frame, not all of it
    assert abs(far[..., 3].mean() - near[..., 3].mean()) < 2e-3
    assert rms_error(far, near) < 5e-3


def test_column_density_1e7_from_the_origin_is_the_scaled_one(renderer):
    """The column density (density x world length) of the far scene is `FAR` x the near one's."""
    columns = []
    for scale in (1.0, FAR):
        particles = block(scale)
        grid = renderer.prepare(particles)
        columns.append(renderer.column_density(grid, particles, camera(scale), W, H, SETTINGS) / scale)
        grid.release()
    near, far = columns
    assert near.max() > 0.5
    assert rms_error(far, near) < 1e-3 * near.max()
