"""The boxes' outlines on the screen (kernels/scene.py footprint_lines), which render.cl uses to
end the pixels whose rays all miss the particles' box and the meshes' without tracing them."""
import numpy as np
import pytest

import kernels.renderer as renderer_module
from kernels.constants import FILTER_TENT_WIDTH, FOOTPRINT_LINES
from kernels.renderer import Region
from kernels.scene import (Camera, PhaseMaterial, RenderSettings, camera_rays, clip_box, footprint_lines,
                           make_particle_set)

W, H = 64, 48


def outside(lines, reach):
    """(H, W) pixels whose filter footprint lies outside a half-plane (render.cl footprint_meets)."""
    ys, xs = np.mgrid[0:H, 0:W] + 0.5
    a, b, c, ab = (np.asarray(lines, np.float64)[:, i, None, None] for i in range(4))
    assert np.allclose(ab, np.abs(a) + np.abs(b))
    return ((a * xs + b * ys + c + reach * ab) < 0).any(axis=0)


def hits(cam, matrix, lo, hi, offsets):
    """(H, W) pixels of which a ray at one of ``offsets`` (pixel units from the centre) meets the box."""
    hit = np.zeros((H, W), bool)
    for off in offsets:
        at = np.broadcast_to(0.5 + np.asarray(off, np.float64), (W * H, 2))
        o, d, t0, t1, _ = camera_rays(cam, W, H, Region.full(W, H), np.linalg.inv(matrix), in_pixel=at)
        t0, t1 = clip_box(o, d, lo, hi, t0, t1)
        hit |= (t0 < t1).reshape(H, W)
    return hit


def rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    m = np.eye(4)
    m[:3, :3] = q * [1.4, 0.8, 1.1]
    m[:3, 3] = (0.2, -0.1, 0.3)
    return m


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("orthographic", [False, True])
def test_no_ray_that_meets_the_box_is_outside_and_most_misses_are(seed, orthographic):
    """Rays at the footprint's corners and centre of every pixel: none that meets the box lies
    outside the lines, and the lines leave out most pixels whose rays all miss it."""
    matrix = rotation(seed)
    lo, hi = np.array([-0.5, -0.3, -0.2]), np.array([0.4, 0.3, 0.2])
    cam = Camera.look_at((2.5, -3.0, 1.5), (0.1, 0.0, 0.2), fov_deg=40, aspect=W / H,
                         orthographic=orthographic, ortho_scale=3.0)
    reach = 0.5 * FILTER_TENT_WIDTH * 1.5
    lines = footprint_lines(cam, matrix, lo, hi, W, H)
    assert lines.shape == (FOOTPRINT_LINES, 4) and lines.dtype == np.float32
    corners = [(0, 0), (-reach, -reach), (reach, -reach), (-reach, reach), (reach, reach)]
    hit = hits(cam, matrix, lo, hi, corners)
    out = outside(lines, reach)
    assert 0.05 < hit.mean() < 0.7                  # the box is in view, not filling it
    assert not (hit & out).any()
    assert out.sum() > 0.8 * (~hit).sum()           # the outline is tight: the hull, not a rectangle


def test_a_camera_inside_the_box_or_beside_it_excludes_nothing():
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    # inside; beside, half the corners behind the camera's plane
    for eye, target in (((0.0, 0.0, 0.0), (3.0, 0.2, 0.1)), ((1.5, 0.0, 0.0), (1.5, 3.0, 0.1))):
        cam = Camera.look_at(eye, target, fov_deg=50, aspect=W / H)
        lines = footprint_lines(cam, np.eye(4), lo, hi, W, H)
        assert np.array_equal(lines, np.tile([0.0, 0.0, 1.0, 0.0], (FOOTPRINT_LINES, 1)))
        assert not outside(lines, 1.0).any()


@pytest.mark.parametrize("orthographic", [False, True])
def test_a_box_behind_the_camera_leaves_out_every_pixel(orthographic):
    """A box wholly behind the camera's plane: no ray meets it, and every pixel is left out."""
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    cam = Camera.look_at((0.0, 0.0, 3.0), (0.0, 0.0, 10.0), up=(0, 1, 0), fov_deg=50, aspect=W / H,
                         orthographic=orthographic, ortho_scale=3.0)
    lines = footprint_lines(cam, np.eye(4), lo, hi, W, H)
    assert not hits(cam, np.eye(4), lo, hi, [(-0.5, -0.5), (0.5, 0.5), (0.0, 0.0)]).any()
    assert outside(lines, 2.0).all()
    # a corner in front of the camera's plane: the outline rule, here nothing left out
    near = footprint_lines(cam, np.eye(4), lo, hi + [0.0, 0.0, 2.5], W, H)
    assert not outside(near, 1.0).all()
    if orthographic:        # a clip start behind the camera's plane (an orthographic viewport's)
        cam.clip_start = -5.0
        assert hits(cam, np.eye(4), lo, hi, [(0.0, 0.0)]).any()
        assert not outside(footprint_lines(cam, np.eye(4), lo, hi, W, H), 1.0).all()


def test_pixels_left_out_render_as_traced(renderer, monkeypatch):
    """The same image bit for bit as with lines that leave out nothing, with the pixel filter
    and a render border, where the lines leave out most of the frame."""
    rng = np.random.default_rng(3)
    ps = make_particle_set(rng.uniform(-0.4, 0.4, (600, 3)) * [1.0, 0.6, 0.5], 0.2, local_to_world=rotation(1))
    cam = Camera.look_at((2.5, -3.0, 1.5), (0.0, 0.0, 0.0), fov_deg=45, aspect=W / H)
    mats = [PhaseMaterial((0.3, 0.5, 0.9), 0.2, 0.6)]
    settings = RenderSettings(samples=2, seed=2, filter_width=1.5, transparent=True)
    grid = renderer.prepare(ps)
    region = Region(4, 2, W - 10, H - 6)
    lines = footprint_lines(cam, ps.local_to_world, grid.box_lo, grid.box_hi, W, H)
    assert outside(lines, 0.5 * FILTER_TENT_WIDTH * 1.5).mean() > 0.4
    culled = renderer.render(grid, ps, cam, mats, settings, W, H, region=region)
    monkeypatch.setattr(renderer_module, "footprint_lines",
                        lambda *a: np.tile(np.float32([0.0, 0.0, 1.0, 0.0]), (FOOTPRINT_LINES, 1)))
    traced = renderer.render(grid, ps, cam, mats, settings, W, H, region=region)
    assert culled.rgba[..., 3].max() > 0.3
    assert np.array_equal(culled.rgba, traced.rgba)
    assert np.array_equal(culled.importance, traced.importance)
    assert culled.stats["particle_accesses"] == traced.stats["particle_accesses"]


def test_meshes_beside_the_particles_render_as_traced(renderer, monkeypatch):
    """With meshes, the pixels outside both outlines (the particles' box and the meshes' tree
    root) are left out: the same image bit for bit as tracing every pixel, the meshes drawn
    where the particles' box is not, and most of the frame still left out."""
    from kernels.mesh import DeviceMesh, MeshMaterial, SceneMeshes, build_bvh, make_mesh_set
    from kernels.scene import Light
    rng = np.random.default_rng(5)
    ps = make_particle_set(rng.uniform(-0.3, 0.3, (500, 3)), 0.2)
    # a quad beside the particles, outside their box's outline
    quad = make_mesh_set([[0.9, -0.2, -0.2], [1.3, -0.2, -0.2], [1.3, 0.2, 0.2], [0.9, 0.2, 0.2]], [[0, 1, 2], [0, 2, 3]])
    meshes = SceneMeshes(DeviceMesh(renderer.device, build_bvh(quad)), [MeshMaterial((0.7, 0.6, 0.5))])
    cam = Camera.look_at((0.4, -6.0, 0.5), (0.4, 0.0, 0.0), fov_deg=30, aspect=W / H)
    mats = [PhaseMaterial((0.3, 0.5, 0.9), 0.2, 0.6)]
    settings = RenderSettings(samples=2, seed=4, filter_width=1.5, transparent=True,
                              lights=[Light("SUN", (1, 1, 1), 3.0, (0.3, -0.5, 0.8))])
    grid = renderer.prepare(ps)
    box = footprint_lines(cam, ps.local_to_world, grid.box_lo, grid.box_hi, W, H)
    root = build_bvh(quad).nodes[:2, :3]
    mesh_box = footprint_lines(cam, np.eye(4), root[0], root[1], W, H)
    reach = 0.5 * FILTER_TENT_WIDTH * 1.5
    assert (outside(box, reach) & outside(mesh_box, reach)).mean() > 0.5
    culled = renderer.render(grid, ps, cam, mats, settings, W, H, meshes=meshes)
    monkeypatch.setattr(renderer_module, "footprint_lines",
                        lambda *a: np.tile(np.float32([0.0, 0.0, 1.0, 0.0]), (FOOTPRINT_LINES, 1)))
    traced = renderer.render(grid, ps, cam, mats, settings, W, H, meshes=meshes)
    drawn = culled.rgba[..., 3] > 0.5
    assert (drawn & outside(box, reach)).sum() > 20           # the quad, where the particles' box is not
    assert np.array_equal(culled.rgba, traced.rgba)
    assert culled.stats["particle_accesses"] == traced.stats["particle_accesses"]
