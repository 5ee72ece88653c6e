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


def camera_path(shift, angle_deg=0.0):
    """The orthographic CAMERA's matrices at the frame, at open and at close: translated by
    -shift / 2 and +shift / 2 (world units) and turned about its view axis by -angle / 2 and
    +angle / 2."""
    def pose(f):
        m = np.eye(4)
        a = np.radians(angle_deg) * f
        m[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
        m[:3, 3] = np.asarray(shift, np.float64) * f + np.asarray(CAMERA.origin, np.float64)
        return m
    return pose(0.0), pose(-0.5), pose(0.5)


def test_one_pass_of_a_moving_camera_is_the_camera_at_its_time(renderer):
    """With the camera moving (its path turned and shifted) and the particles still, one pass
    is the render from the camera where it stands at that pass's time (Motion.camera_at: at
    the shutter's ends its poses there, between them the interpolated pose), bit for bit."""
    ps = blob()
    grid = renderer.prepare(ps)
    settings = RenderSettings(samples=1, seed=3, transparent=True)
    motion = Motion.from_shutter(None, 1.0, "CENTER", camera_path=camera_path([0.5, 0.2, 0.0], 20.0))
    t = motion.time(0, 3)
    at = motion.camera_at(CAMERA, t)
    assert np.allclose(at.origin, np.asarray(CAMERA.origin) + t * np.array([0.5, 0.2, 0.0]))
    turned = np.degrees(np.arctan2(np.cross(CAMERA.frame_u, at.frame_u)[2], np.dot(CAMERA.frame_u, at.frame_u)))
    assert turned == pytest.approx(20.0 * t, abs=1e-6)
    assert np.allclose(motion.camera_at(CAMERA, -0.5).origin, np.asarray(CAMERA.origin) - [0.25, 0.1, 0.0])
    blurred = renderer.render(grid, ps, CAMERA, MATS, settings, 24, 24, motion=motion).rgba
    there = renderer.render(grid, ps, at, MATS, settings, 24, 24).rgba
    assert np.array_equal(blurred, there)


def test_a_panning_camera_blurs_a_still_blob_by_the_shutters_box(renderer):
    """The camera moving along x by D over the frame (shutter s, centred), the blob still: on
    the screen the blob moves by -D s, so its spread along x grows by D^2 s^2 / 12 and its
    total and centroid stay."""
    ps = blob(n=1500)
    grid = renderer.prepare(ps)
    settings = RenderSettings(samples=32, seed=1, transparent=True, step_size=0.3)
    D, s = 0.8, 1.0
    panning = Motion.from_shutter(None, s, "CENTER", camera_path=camera_path([D, 0.0, 0.0]))
    still = renderer.render(grid, ps, CAMERA, MATS, settings, 64, 64).rgba[..., 3].astype(np.float64)
    blurred = renderer.render(grid, ps, CAMERA, MATS, settings, 64, 64, motion=panning).rgba[..., 3].astype(np.float64)
    x = (np.arange(64) + 0.5) / 64 * 2.0 - 1.0
    profile = lambda alpha: alpha.sum(axis=0)
    moments = lambda p: (p.sum(), (p * x).sum() / p.sum(), (p * (x - (p * x).sum() / p.sum()) ** 2).sum() / p.sum())
    (t0, m0, v0), (t1, m1, v1) = moments(profile(still)), moments(profile(blurred))
    assert abs(t1 - t0) < 0.01 * t0 and abs(m1 - m0) < 0.01
    assert v1 - v0 == pytest.approx(D ** 2 * s ** 2 / 12, rel=0.02)


def test_a_turning_cameras_backdrop_is_the_environment_swept_over_the_shutter(renderer):
    """Film opaque, an Environment Texture (six bright bands round the horizon) and a camera
    looking at the horizon and turning 30 degrees about z over the shutter: where nothing
    covers the background each pixel reads the mean of the texture along its ray over the
    shutter (a NumPy mean over 256 times, within 1 %), not the still camera's texel."""
    from kernels.environment import Environment
    from kernels.renderer import environment_backdrop
    from kernels.tiling import Region
    u = (np.arange(64) + 0.5) / 64
    pixels = np.repeat(np.stack([0.2 + 0.8 * (0.5 + 0.5 * np.cos(12 * np.pi * u))] * 3, -1)[None], 32, axis=0)
    env = Environment(pixels.astype(np.float32))
    camera = Camera.look_at((0, 0, 0), (1, 0, 0), up=(0, 0, 1), fov_deg=60.0)
    def pose(f):
        a = np.radians(30.0) * f
        m = np.eye(4)
        m[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
        return m
    motion = Motion.from_shutter(None, 1.0, "CENTER", camera_path=(pose(0.0), pose(-0.5), pose(0.5)))
    ps = blob()
    ps = make_particle_set(ps.positions + np.array([0.0, 0.0, 40.0]), 0.12)     # out of view
    settings = RenderSettings(samples=1, seed=0, transparent=False, background=tuple(env.mean_radiance()),
                              environment=env, filter_width=0.0)
    rgb = renderer.render(renderer.prepare(ps), ps, camera, MATS, settings, 32, 16, motion=motion).rgba[..., :3]
    region = Region(0, 0, 32, 16)
    swept = np.mean([environment_backdrop(settings, motion.camera_at(camera, t), 32, 16, region)
                     for t in (np.arange(256) + 0.5) / 256 - 0.5], axis=0)
    still = environment_backdrop(settings, camera, 32, 16, region)
    assert np.abs(swept - still).max() > 0.1                    # the sweep matters here
    np.testing.assert_allclose(rgb, swept, rtol=0.01)


def test_a_pass_draws_the_meshes_where_they_stand_at_its_time(renderer):
    """A black quad sliding along x over the shutter in front of the emitting blob: one pass
    is the render with the quad moved to that pass's time (MeshMotion.at), bit for bit; over 32
    passes a pixel keeps the blob's light for the share of the shutter the quad leaves it
    uncovered, (x + s/2) / s across the slide s."""
    from kernels.mesh import DeviceMesh, MeshMaterial, SceneMeshes, build_bvh, make_mesh_set
    from kernels.motion import MeshMotion
    ps = blob()
    grid = renderer.prepare(ps)
    quad = make_mesh_set([[-2.0, -2.0, 1.0], [0.0, -2.0, 1.0], [0.0, 2.0, 1.0], [-2.0, 2.0, 1.0]],
                         [[0, 1, 2], [0, 2, 3]])
    black = [MeshMaterial((0.0, 0.0, 0.0))]
    meshes = SceneMeshes(DeviceMesh(renderer.device, build_bvh(quad)), black)
    slide = np.array([0.6, 0.0, 0.0], np.float32)
    motion = Motion.from_shutter(None, 1.0, "CENTER", meshes=MeshMotion(quad, quad.vertices - slide / 2,
                                                                        quad.vertices + slide / 2))
    settings = RenderSettings(samples=1, seed=4, transparent=True)
    blurred = renderer.render(grid, ps, CAMERA, MATS, settings, 24, 24, meshes=meshes, motion=motion).rgba
    f = motion.fraction(motion.time(0, 4))
    there = SceneMeshes(DeviceMesh(renderer.device, build_bvh(motion.meshes.at(f))), black)
    still = renderer.render(grid, ps, CAMERA, MATS, settings, 24, 24, meshes=there).rgba
    assert np.array_equal(blurred, still)
    many = RenderSettings(samples=32, seed=4, transparent=True)
    swept = renderer.render(grid, ps, CAMERA, MATS, many, 64, 64, meshes=meshes, motion=motion).rgba
    free = renderer.render(grid, ps, CAMERA, MATS, many, 64, 64).rgba
    x = (np.arange(64) + 0.5) / 64 * 2.0 - 1.0
    lit = free[32, :, 0] > 0.05 * free[32, :, 0].max()
    share = swept[32, :, 0][lit] / free[32, :, 0][lit]
    want = np.clip((x[lit] + 0.3) / 0.6, 0.0, 1.0)
    assert np.abs(share - want).max() < 0.08           # 32 passes, stratified over the shutter
    assert ((want > 0.1) & (want < 0.9)).sum() >= 10


def test_a_turning_mesh_keeps_its_shape_between_the_shutters_ends():
    """A quad turning 90 degrees about z over the shutter: posed, its corners at mid-shutter
    lie 45 degrees on at their own distance from the axis (the slerped pose), its normals
    turned with it; on the straight line between the ends they would lie at cos 45 of it."""
    from kernels.mesh import make_mesh_set
    from kernels.motion import MeshMotion
    corners = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], np.float32)
    quad = make_mesh_set(corners, [[0, 1, 2]], normals=np.tile([[1.0, 0.0, 0.0]], (3, 1)))
    def turn(deg):
        a = np.radians(deg)
        m = np.eye(4)
        m[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
        return m
    opens, closes = corners @ turn(-45)[:3, :3].T, corners @ turn(45)[:3, :3].T
    straight = MeshMotion(quad, opens, closes)
    posed = MeshMotion(quad, opens, closes, ((0, 3, turn(-45), turn(45)),))
    np.testing.assert_allclose(np.linalg.norm(straight.at(0.5).vertices, axis=1), np.cos(np.radians(45)), atol=1e-6)
    mid = posed.at(0.5)
    np.testing.assert_allclose(mid.vertices, corners, atol=1e-6)          # the frame's pose at mid-shutter
    quarter = posed.at(0.75)
    np.testing.assert_allclose(quarter.vertices, corners @ turn(22.5)[:3, :3].T, atol=1e-6)
    np.testing.assert_allclose(quarter.normals, np.tile(turn(22.5)[:3, 0], (3, 1)), atol=1e-6)
    np.testing.assert_allclose(posed.at(0.0).vertices, opens, atol=1e-6)


def test_a_column_density_pass_is_the_particles_and_camera_at_its_time(renderer):
    """Column density under motion blur (particles and camera moving): pass k is the column
    of the particles moved to pass k's time seen from the camera there, bit for bit, as the
    render's pass k; several passes are the mean of those passes."""
    ps = blob()
    grid = renderer.prepare(ps)
    settings = RenderSettings(seed=2)
    motion = Motion.from_shutter(np.tile([[0.6, 0.1, 0.0]], (ps.count, 1)), 1.0, "START",
                                 camera_path=camera_path([0.3, 0.0, 0.0], 15.0))
    singles = []
    for k in (0, 1, 2):
        t = motion.time(k, 2)
        moved = motion.moved(ps, t)
        blurred = renderer.column_density(grid, ps, CAMERA, 24, 24, settings, pass_index=k, motion=motion)
        there = renderer.column_density(renderer.prepare(moved), moved, motion.camera_at(CAMERA, t), 24, 24,
                                        settings, pass_index=k)
        assert np.array_equal(blurred, there)
        singles.append(blurred)
    still = renderer.column_density(grid, ps, CAMERA, 24, 24, settings)
    assert np.abs(singles[0] - still).max() > 0.1 * still.max()
    three = renderer.column_density(grid, ps, CAMERA, 24, 24, settings, passes=3, motion=motion)
    assert np.allclose(three, np.mean(singles, axis=0), rtol=1e-5, atol=1e-6 * still.max())
