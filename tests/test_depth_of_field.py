"""Depth of field (kernels/scene.py Lens, render.cl camera_ray): the passes' lens points, the
aperture's shapes, the thin-lens render against the NumPy reference and against the analytic
blur of an opaque edge, and the footprint's margin for the blur."""
import numpy as np
import pytest

import kernels.renderer as renderer_module
from kernels.constants import FOOTPRINT_LINES
from kernels.image_error import rms_error
from kernels.mesh import DeviceMesh, MeshMaterial, SceneMeshes, build_bvh, make_mesh_set
from kernels.reference import render_reference
from kernels.renderer import Region
from kernels.scene import (Camera, Lens, RenderSettings, aperture_points, camera_rays, clip_box, filter_uniforms,
                           footprint_lines, lens_uniforms, make_particle_set)
from test_footprint import outside
from test_reference_renderer import MATERIALS, two_phase_scene


def test_a_pixels_lens_points_form_a_net_and_each_pass_is_uniform_over_seeds():
    """Over 16 passes each pixel's points put one in every elementary interval of area 1/16
    (16 x 1, 8 x 2, ..., 1 x 16 strata); in one pass a point is uniform over seeds; and the
    points are paired with the filter's in another order (their x uncorrelated over passes)."""
    pixels = np.arange(500)
    u = np.stack([lens_uniforms(pixels, k, seed=3) for k in range(16)])          # (pass, pixel, 2)
    for bits_x in range(5):
        cell = np.floor(u[..., 0] * 2 ** bits_x) * 2 ** (4 - bits_x) + np.floor(u[..., 1] * 2 ** (4 - bits_x))
        assert all(np.array_equal(np.sort(cell[:, p]), np.arange(16)) for p in range(len(pixels)))
    over_seeds = np.stack([lens_uniforms(np.array([77]), 5, s)[0] for s in range(4000)])
    assert np.allclose(over_seeds.mean(0), 0.5, atol=0.015)
    assert np.allclose(over_seeds.var(0), 1 / 12, atol=0.005)
    f = np.stack([filter_uniforms(pixels, k, 3) for k in range(16)])
    corr = [np.corrcoef(u[:, p, 0], f[:, p, 0])[0, 1] for p in range(len(pixels))]
    assert abs(np.mean(corr)) < 0.03 and np.std(corr) > 0.15      # paired at random, per pixel


@pytest.mark.parametrize("blades", [0, 3, 5, 8])
def test_aperture_points_cover_the_aperture_uniformly(blades):
    """The disc, or the regular polygon inscribed in the unit circle turned by the rotation:
    every point inside, none denser than another (second moment and the share inside the
    inscribed circle as the shape's area says); the ratio squeezes x."""
    u = np.random.default_rng(blades).random((200_000, 2))
    rotation = 0.4
    p = aperture_points(u, Lens(1.0, 1.0, blades, rotation))
    r2 = (p ** 2).sum(1)
    if blades < 3:
        assert r2.max() <= 1 + 1e-9
        assert abs(r2.mean() - 0.5) < 0.004
        assert abs((r2 < 0.25).mean() - 0.25) < 0.004
    else:
        n = blades
        apothem = np.cos(np.pi / n)
        normals = rotation + 2 * np.pi * np.arange(n) / n       # each side's outward normal
        reach = p @ np.stack([np.cos(normals), np.sin(normals)])
        assert reach.max() <= apothem + 1e-9                    # inside every side
        assert abs(r2.mean() - (1 + 2 * apothem ** 2) / 6) < 0.004
        area = 0.5 * n * np.sin(2 * np.pi / n)
        assert abs((r2 < apothem ** 2).mean() - np.pi * apothem ** 2 / area) < 0.005
        assert reach.max() > apothem - 0.01                     # and reaching each side
    squeezed = aperture_points(u[:1000], Lens(1.0, 1.0, blades, rotation, ratio=2.0))
    assert np.allclose(squeezed, p[:1000] * [0.5, 1.0])


@pytest.mark.parametrize("orthographic", [False, True])
def test_thin_lens_render_equals_reference(renderer, orthographic):
    """The particles out of focus: the device's lens rays are the NumPy reference's (their own
    thin-lens geometry), and the blur changes the image."""
    ps = two_phase_scene()
    if orthographic:
        lens = Lens(0.25, 3.0, blades=6, rotation=0.5, ratio=1.6)
        cam = Camera.look_at((3.0, -3.5, 2.0), (0, 0, 0), orthographic=True, ortho_scale=3.5, aspect=40 / 30)
    else:
        lens = Lens(0.3, 2.5)
        cam = Camera.look_at((3.0, -3.5, 2.0), (0, 0, 0), fov_deg=45, aspect=40 / 30)
    settings = RenderSettings(samples=2, seed=3, step_size=0.4, transparent=True)
    grid = renderer.prepare(ps)
    pinhole = renderer.render(grid, ps, cam, MATERIALS, settings, 40, 30).rgba
    cam.lens = lens
    ours = renderer.render(grid, ps, cam, MATERIALS, settings, 40, 30).rgba
    ref = render_reference(ps, cam, MATERIALS, settings, 40, 30)
    assert rms_error(ours, ref) < 1e-3
    assert rms_error(ours, pinhole) > 0.02


@pytest.mark.parametrize("projection, values", [("EQUIRECTANGULAR", (-2.5, 4.5, -1.2, 2.2)),
                                               ("FISHEYE_EQUIDISTANT", (1.4, 0.0, 0.0, 0.0))])
def test_a_panoramic_thin_lens_is_cycles_and_renders_as_the_reference(renderer, projection, values):
    """A panoramic camera's lens, as Cycles': every lens ray passes through its pinhole ray's
    point at the focus distance along it, from a point of the aperture across the pinhole
    ray, the aperture's x along the camera's right as far as it can be; the device's render
    is the NumPy reference's, and the blur changes the image."""
    ps = two_phase_scene()
    cam = Camera.look_at((3.0, -3.5, 2.0), (0, 0, 0), fov_deg=45, aspect=40 / 30)
    cam.panorama, cam.panorama_values = projection, values
    pinhole = camera_rays(cam, 40, 30, Region.full(40, 30), np.eye(4))
    cam.lens = Lens(0.3, 4.0, blades=5, rotation=0.3)
    u = np.random.default_rng(3).uniform(0, 1, (40 * 30, 2))
    on_lens = aperture_points(u, cam.lens)
    o, d, t0, t1, _ = camera_rays(cam, 40, 30, Region.full(40, 30), np.eye(4), on_lens=on_lens)
    traced = pinhole[3] > pinhole[2]
    assert traced.mean() > 0.5 and np.array_equal(traced, t1 > t0)
    focus = pinhole[0] + 4.0 * pinhole[1]
    along = ((focus - o) * d).sum(1)
    assert np.allclose(o + along[:, None] * d, focus, atol=1e-9)             # through the focus point
    offset = o - pinhole[0]
    assert np.allclose((offset * pinhole[1]).sum(1), 0.0, atol=1e-9)         # across the pinhole ray
    assert np.allclose(np.linalg.norm(offset, axis=1), 0.3 * np.linalg.norm(on_lens, axis=1))
    right = cam.frame_u / np.linalg.norm(cam.frame_u)
    x_axis = right - (pinhole[1] @ right)[:, None] * pinhole[1]
    x_axis /= np.linalg.norm(x_axis, axis=1, keepdims=True)
    assert np.allclose((offset * x_axis).sum(1), 0.3 * on_lens[:, 0], atol=1e-9)
    settings = RenderSettings(samples=2, seed=3, step_size=0.4, transparent=True)
    grid = renderer.prepare(ps)
    ours = renderer.render(grid, ps, cam, MATERIALS, settings, 40, 30).rgba
    ref = render_reference(ps, cam, MATERIALS, settings, 40, 30)
    cam.lens = Lens()
    sharp = renderer.render(grid, ps, cam, MATERIALS, settings, 40, 30).rgba
    assert rms_error(ours, ref) < 1e-3
    assert np.abs(ours - sharp).max() > 0.05


def disc_share(s):
    """The share of the unit disc on the far side of a line at signed distance -s from its centre."""
    s = np.clip(s, -1.0, 1.0)
    return 1.0 - (np.arccos(s) - s * np.sqrt(1.0 - s * s)) / np.pi


@pytest.mark.parametrize("orthographic", [False, True])
def test_an_opaque_edge_blurs_as_the_thin_lens_says(renderer, orthographic):
    """An opaque half-plane x > 0 at depth z facing the camera, the focus at F, no pixel filter:
    a ray from aperture point a crosses depth z at x_e + a_x (1 - z / F), x_e where the pixel's
    pinhole ray does, so a pixel's alpha is the share of the disc beyond -x_e / (R |1 - z / F|)
    (both cameras). 64 passes of the lens sequence against that curve."""
    W, H, z, focus, radius = 96, 8, 10.0, 6.0, 0.3
    ps = make_particle_set(np.random.default_rng(0).uniform(-0.1, 0.1, (50, 3)) + [0.0, 0.0, 40.0], 0.05)
    quad = make_mesh_set([[0, 0, -5], [5, 0, -5], [5, 0, 5], [0, 0, 5]], [[0, 1, 2], [0, 2, 3]])
    meshes = SceneMeshes(DeviceMesh(renderer.device, build_bvh(quad)), [MeshMaterial()])
    half_width = 1.5                                    # of the view at depth z
    cam = Camera.look_at((0.0, -z, 0.0), (0.0, 0.0, 0.0), fov_deg=np.degrees(2 * np.arctan(half_width / z)),
                         aspect=W / H, orthographic=orthographic, ortho_scale=2 * half_width)
    cam.lens = Lens(radius, focus)
    settings = RenderSettings(samples=64, seed=1, filter_width=0.0, transparent=True)
    alpha = renderer.render(renderer.prepare(ps), ps, cam, [MATERIALS[0]], settings, W, H, meshes=meshes).rgba[..., 3]
    x_e = half_width * (2 * (np.arange(W) + 0.5) / W - 1)
    want = disc_share(x_e / (radius * abs(1 - z / focus)))
    got = alpha.mean(0)
    print(f"edge profile: max error {np.abs(got - want).max():.4f}, mean {np.abs(got - want).mean():.4f}")
    assert ((want > 0.05) & (want < 0.95)).sum() >= 8          # the blur spans pixels
    assert np.abs(got - want).max() < 0.03
    assert np.abs(got - want).mean() < 0.005
    assert np.allclose(alpha, alpha[:1], atol=0.08)            # rows alike: the edge is vertical


@pytest.mark.parametrize("orthographic", [False, True])
def test_no_lens_ray_that_meets_the_box_is_outside_the_footprint(orthographic):
    """Rays from the aperture's rim and centre through the filter's corners: none that meets
    the box lies outside the lines widened by the blur, which still leave out most misses."""
    W, H = 64, 48
    lo, hi = np.array([-0.5, -0.3, -0.2]), np.array([0.4, 0.3, 0.2])
    cam = Camera.look_at((2.5, -3.0, 1.5), (0.1, 0.0, 0.2), fov_deg=40, aspect=W / H,
                         orthographic=orthographic, ortho_scale=3.0)
    cam.lens = Lens(0.12, 2.0, ratio=0.7)
    reach = 0.75
    rim = [(np.cos(t) / 0.7, np.sin(t)) for t in np.linspace(0, 2 * np.pi, 16, endpoint=False)] + [(0.0, 0.0)]
    hit = np.zeros((H, W), bool)
    for corner in [(-reach, -reach), (reach, -reach), (-reach, reach), (reach, reach)]:
        for a in rim:
            at = np.broadcast_to(0.5 + np.asarray(corner), (W * H, 2))
            o, d, t0, t1, _ = camera_rays(cam, W, H, Region.full(W, H), np.eye(4), in_pixel=at,
                                          on_lens=np.broadcast_to(a, (W * H, 2)))
            t0, t1 = clip_box(o, d, lo, hi, t0, t1)
            hit |= (t0 < t1).reshape(H, W)
    lines = footprint_lines(cam, np.eye(4), lo, hi, W, H)
    out = outside(lines, reach)
    pinhole = Camera(**{**cam.__dict__, "lens": Lens()})
    assert not (hit & out).any()
    assert (hit & outside(footprint_lines(pinhole, np.eye(4), lo, hi, W, H), reach)).any()   # the blur needs the margin
    assert out.sum() > 0.6 * (~hit).sum()


def test_pixels_left_out_with_a_lens_render_as_traced(renderer, monkeypatch):
    """Out of focus, the same image bit for bit as with lines that leave out nothing."""
    W, H = 64, 48
    ps = make_particle_set(np.random.default_rng(3).uniform(-0.3, 0.3, (600, 3)), 0.2)
    cam = Camera.look_at((2.5, -3.0, 1.5), (0.0, 0.0, 0.0), fov_deg=40, aspect=W / H)
    cam.lens = Lens(0.2, 1.5, blades=5)
    settings = RenderSettings(samples=2, seed=2, filter_width=1.5, transparent=True)
    grid = renderer.prepare(ps)
    culled = renderer.render(grid, ps, cam, [MATERIALS[0]], settings, W, H)
    monkeypatch.setattr(renderer_module, "footprint_lines",
                        lambda *a: np.tile(np.float32([0.0, 0.0, 1.0, 0.0]), (FOOTPRINT_LINES, 1)))
    traced = renderer.render(grid, ps, cam, [MATERIALS[0]], settings, W, H)
    assert culled.rgba[..., 3].max() > 0.1
    assert np.array_equal(culled.rgba, traced.rgba)



def test_the_shift_xor_sobol_is_the_direction_number_sobol():
    """render.cl sobol_y's five shift-XOR steps (mirrored by kernels/scene.py, which the lens
    sequence uses) equal Sobol's second dimension from its direction numbers, for indices with
    all 32 bits (a shuffled pass index)."""
    from kernels.scene import _sobol_y_bits, sobol_2d
    index = np.random.default_rng(5).integers(0, 2 ** 32, 2000, dtype=np.uint64).astype(np.uint32)
    index[:64] = np.arange(64)
    assert np.array_equal(_sobol_y_bits(index), np.array([sobol_2d(int(i))[1] for i in index], np.uint32))
