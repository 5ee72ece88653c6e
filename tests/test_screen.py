"""Adaptive screen sampling (kernels/screen.py): what it rebuilds exactly, what it loses, that
the image does not depend on the tiling, and its error against tracing every pixel."""
import numpy as np
import pytest

from kernels.image_error import covered_rmse
from kernels.renderer import ProgressiveRender, Renderer
from kernels.scene import Camera, PhaseMaterial, RenderSettings
from kernels.screen import SCREEN_STRIDES, display_levels, lattice_offset, pass_tolerance, refine

H, W = 45, 61


def tracer(image):
    """A trace callback over a known image; records how many pixels it was asked for."""
    flat = image.reshape(-1, image.shape[-1]).astype(np.float32)
    calls = []

    def trace(indices):
        assert len(np.unique(indices)) == len(indices)       # no pixel traced twice per tile
        calls.append(len(indices))
        return flat[indices], flat[indices]
    return trace, calls


def test_a_piecewise_constant_image_with_a_straight_edge_is_rebuilt_exactly():
    yy, xx = np.mgrid[0:H, 0:W]
    image = np.where((3 * xx + 5 * yy > 170)[..., None], 200.0, 40.0) * np.ones(3)
    for stride in SCREEN_STRIDES:
        trace, calls = tracer(image)
        values, traced, n = refine(trace, W, H, (0, 0, W, H), stride, (1, 2), 4.0)
        assert np.array_equal(values, image)
        assert n == sum(calls) == traced.sum()
        # the edge's blocks are traced, the rest only at the lattice
        assert traced.mean() < {2: 0.45, 4: 0.25, 8: 0.2}[stride]


def test_a_gradient_within_the_tolerance_costs_only_the_lattice():
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    image = np.stack([0.5 * xx + 0.25 * yy, 100 - 0.3 * yy], -1)
    trace, _ = tracer(image)
    values, traced, _ = refine(trace, W, H, (0, 0, W, H), 4, (0, 0), 3.0)
    np.testing.assert_allclose(values, image, atol=1e-4)          # bilinear rebuilds it
    lattice = np.zeros((H, W), bool)
    lattice[np.ix_(sorted({*range(0, H, 4), H - 1}), sorted({*range(0, W, 4), W - 1}))] = True
    assert np.array_equal(traced, lattice)


def test_a_ramp_steeper_than_the_tolerance_stops_at_the_halves_of_its_blocks():
    """A linear ramp that differs across every lattice block by far more than the tolerance:
    the corner test splits each block once, its interpolation foretells the five new corners
    exactly, so the halves are filled from their corners: only the lattice and the blocks'
    midpoints are traced (the corner test alone would trace every pixel), and the image is
    the ramp."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    image = np.stack([6.0 * xx + 2.0 * yy, 50 + 3.0 * yy], -1)     # 32 levels across a block
    trace, _ = tracer(image)
    values, traced, _ = refine(trace, W, H, (0, 0, W, H), 8, (0, 0), 4.0)
    np.testing.assert_allclose(values, image, atol=1e-3)
    rows, cols = sorted({*range(0, H, 4), H - 1, *range(0, H - 1, 8)}), sorted({*range(0, W, 4), W - 1})
    halves = np.zeros((H, W), bool)
    halves[np.ix_(rows, cols)] = True
    # the blocks along the last row and column are narrower: their midpoints lie elsewhere
    inner = (slice(0, 40), slice(0, 56))
    assert np.array_equal(traced[inner], halves[inner])
    assert traced.sum() < 0.4 * H * W


def test_curvature_beyond_the_tolerance_refines_until_the_halves_are_foretold():
    """A parabola f = x^2: a block of side s misses its midpoint by s^2 / 4, so blocks of 8
    (16 levels) are split further, those of 4 (4 levels) are foretold within 4 and their halves
    of 2 interpolated, each within s^2 / 4 = 1 level of the curve."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    image = np.stack([xx ** 2, 0 * yy], -1)
    trace, _ = tracer(image)
    values, traced, _ = refine(trace, W, H, (0, 0, W, H), 8, (0, 0), 4.0)
    assert np.abs(values - image).max() <= 1.0 + 1e-3
    assert not traced[:, 1::2][:40].any()          # no odd column traced: halves of 2 interpolated
    assert traced[0, ::2].all()                     # every even one on the lattice's rows


def test_a_step_beyond_twice_the_tolerance_is_never_smoothed():
    """An edge of step 2 x tolerance + 1 through blocks of every size: each split block has a
    side whose ends differ by the step, whose midpoint the interpolation misses by half of it,
    so no block across the edge is filled: the image is rebuilt exactly."""
    yy, xx = np.mgrid[0:H, 0:W]
    tolerance = 10.0
    image = np.where((7 * xx + 3 * yy > 200)[..., None], 40.0 + 2 * tolerance + 1, 40.0) * np.ones(2)
    trace, _ = tracer(image)
    values, _, _ = refine(trace, W, H, (0, 0, W, H), 8, (1, 2), tolerance)
    np.testing.assert_array_equal(values, image.astype(np.float32))


def test_tolerance_zero_on_noise_traces_every_pixel():
    image = np.random.default_rng(1).uniform(0, 255, (H, W, 4))
    trace, _ = tracer(image)
    values, traced, _ = refine(trace, W, H, (0, 0, W, H), 8, (3, 5), 0.0)
    assert traced.all() and np.array_equal(values, image.astype(np.float32))


def test_a_feature_between_agreeing_corners_is_lost():
    """The approximation's known failure: a dot narrower than the lattice, away from its
    lines, is interpolated over."""
    image = np.full((H, W, 3), 50.0)
    image[10, 10] = 250.0                                   # inside the block (8..12) x (8..12)
    trace, _ = tracer(image)
    values, traced, _ = refine(trace, W, H, (0, 0, W, H), 4, (0, 0), 8.0)
    assert not traced[10, 10] and values[10, 10, 0] == pytest.approx(50.0)


def test_tiles_give_the_whole_frame_s_values():
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:H, 0:W]
    image = np.stack([np.sin(xx / 5.0) * 60 + 100, (xx * yy % 17) * 3.0, np.where(xx > yy, 200.0, 20.0)], -1)
    image += rng.normal(0, 2, image.shape)
    for offset in ((0, 0), (3, 1)):
        whole, traced_whole, _ = refine(tracer(image)[0], W, H, (0, 0, W, H), 4, offset, 6.0)
        for tile in ((0, 0, 16, 8), (16, 8, 24, 16), (40, 24, 21, 21), (7, 3, 1, 1)):
            x, y, w, h = tile
            part, traced, _ = refine(tracer(image)[0], W, H, tile, 4, offset, 6.0)
            assert np.array_equal(part, whole[y:y + h, x:x + w])
            assert np.array_equal(traced, traced_whole[y:y + h, x:x + w])


def test_a_deferred_trace_gives_the_same_values_one_launch_at_a_time():
    """A trace that returns a function to wait for its values (the renderer's launches): the
    same image, and refine collects each launch before it asks for the next (the renderer
    reuses its buffers)."""
    rng = np.random.default_rng(4)
    yy, xx = np.mgrid[0:H, 0:W]
    image = np.stack([np.where(xx + 2 * yy > 50, 220.0, 30.0), rng.normal(100, 3, (H, W))], -1)
    direct, traced_direct, n_direct = refine(tracer(image)[0], W, H, (0, 0, W, H), 8, (2, 1), 5.0)
    trace, _ = tracer(image)
    pending = []

    def deferred(indices):
        assert not pending, "a launch was asked for before the last one was collected"
        pending.append(trace(indices))
        return lambda: pending.pop()
    values, traced, n = refine(deferred, W, H, (0, 0, W, H), 8, (2, 1), 5.0)
    assert np.array_equal(values, direct) and np.array_equal(traced, traced_direct) and n == n_direct
    assert not pending


def test_regions_one_pixel_high_or_wide():
    for h, w in ((1, 9), (9, 1), (1, 1), (2, 2)):
        image = np.random.default_rng(h * 10 + w).uniform(0, 255, (h, w, 2))
        values, traced, _ = refine(tracer(image)[0], w, h, (0, 0, w, h), 8, (5, 2), 1e-3)
        assert np.array_equal(values, image.astype(np.float32))


def test_the_passes_shift_the_lattice_through_every_offset():
    for stride in SCREEN_STRIDES:
        seen = {lattice_offset(stride, p, seed=11) for p in range(stride * stride)}
        assert seen == {(x, y) for x in range(stride) for y in range(stride)}
    # consecutive passes are far apart (ordered dither), not neighbours
    a, b = lattice_offset(4, 0, 0), lattice_offset(4, 1, 0)
    assert max(abs(a[0] - b[0]), abs(a[1] - b[1])) >= 2


def test_only_the_first_pass_interpolates():
    assert pass_tolerance(8.0, 0) == 8.0
    assert pass_tolerance(8.0, 1) == pass_tolerance(8.0, 63) == 0.0


def test_display_levels_encode_dark_tones_finely_and_the_opacity():
    rgb = np.array([[0.0, 0.002, 0.18], [1.0, 2.0, -1.0]], np.float32)
    levels = display_levels(rgb, np.array([0.0, 0.5], np.float32))
    assert levels[0, 2] == pytest.approx(117.65, abs=0.05)      # sRGB of mid grey 0.18
    assert levels[0, 1] == pytest.approx(255 * 12.92 * 0.002, abs=1e-3)
    np.testing.assert_allclose(levels[:, 3], [255, 127.5])       # opacity 1 - T
    np.testing.assert_allclose(levels[1, :3], [255, 510, 0])      # 2.0: one doubling above white
    highlights = display_levels(np.array([[8.0, 8.0, 8.0], [1.5, 1.5, 1.5]], np.float32), np.zeros(2, np.float32))
    assert highlights[0, 0] - highlights[1, 0] > 500


# ---- through the renderer ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def scene(blob):
    """The blob of two phases: a volume, and a fluid that draws a surface."""
    ps, grid = blob
    mats = [PhaseMaterial((0.2, 0.5, 1), 1e-3, 2e-3),
            PhaseMaterial((1, 0.3, 0.1), 3e-3, 3e-3, surface_opacity=0.6)]
    cam = Camera.look_at((0.75, -3, 0.9), (0.75, 0.75, 0.75), fov_deg=40)
    return ps, grid, mats, cam


def test_a_listed_pixel_equals_the_same_pixel_of_a_full_launch(renderer, scene):
    ps, grid, mats, cam = scene
    st = RenderSettings(seed=3, p_min=0.1, p_max=0.8, transparent=True)
    full = renderer.render(grid, ps, cam, mats, st, 40, 30)
    job = ProgressiveRender(renderer, grid, ps, cam, mats, RenderSettings(**{**st.__dict__, "screen_tolerance": 8.0}),
                            40, 30)
    picks = np.random.default_rng(0).choice(40 * 30, 97, replace=False)
    _, values = job._trace_list(np.sort(picks))()
    job.release()
    y, x = np.divmod(np.sort(picks), 40)
    assert np.array_equal(Renderer._combine(values[:, :4], 1, st), full.rgba[y, x])


def test_a_render_border_gets_the_full_frame_s_pixels(renderer, scene):
    """The lattice is the frame's: a border (not aligned to it) traces the corners its blocks
    need outside it, and its pixels equal the full frame's."""
    from kernels.tiling import Region
    ps, grid, mats, cam = scene
    st = RenderSettings(samples=2, seed=5, screen_tolerance=6.0, screen_stride=4)
    full = renderer.render(grid, ps, cam, mats, st, 64, 48).rgba
    part = renderer.render(grid, ps, cam, mats, st, 64, 48, region=Region(13, 7, 30, 33)).rgba
    assert np.array_equal(part, full[7:40, 13:43])


def test_the_reference_with_screen_sampling_is_close_and_traces_fewer_rays(renderer, scene):
    ps, grid, mats, cam = scene
    for samples in (1, 16):
        ref = renderer.render(grid, ps, cam, mats, RenderSettings(samples=samples, transparent=True), 96, 72)
        res = renderer.render(grid, ps, cam, mats, RenderSettings(samples=samples, transparent=True,
                                                                  screen_tolerance=8.0, screen_stride=4), 96, 72)
        traced = res.stats["pixels_traced"] / (96 * 72 * samples)
        error = covered_rmse(res.rgba, ref.rgba)
        assert error < 2.0
        if samples == 1:
            # a mottled surface and soft edges in 96 x 72 pixels: most blocks split, not all
            assert traced < 0.8 and res.stats["particle_accesses"] < 0.7 * ref.stats["particle_accesses"]
            one_pass, one_pass_traced = error, traced
    # the passes after the first trace every pixel, so the interpolated pass weighs 1/16: what
    # is left of the count after 15 whole passes is a first pass like the one above (not to the
    # pixel: the tiles' sizes follow the measured launch times, and a block corner at a tile's
    # edge is traced again by the next tile)
    first = res.stats["pixels_traced"] - 15 * 96 * 72
    assert first == pytest.approx(one_pass_traced * 96 * 72, rel=0.05)
    assert error < one_pass / 8


def test_the_passes_are_interpolated_with_the_colour(renderer, scene):
    """emission + volume_direct + surface + environment is Combined's colour, also where the
    pixels were interpolated (the identity is linear)."""
    ps, grid, mats, cam = scene
    st = RenderSettings(seed=1, screen_tolerance=8.0, screen_stride=8, background=(0.2, 0.3, 0.4))
    res = renderer.render(grid, ps, cam, mats, st, 64, 48, passes=True)
    assert res.stats["pixels_traced"] < 0.8 * 64 * 48
    p = res.passes
    total = p["emission"] + p["volume_direct"] + p["surface"] + p["environment"]
    np.testing.assert_allclose(total, res.rgba[..., :3], atol=2e-5)
    np.testing.assert_allclose(p["mattes"].sum(axis=-1), 1 - p["environment"][..., 0] / 0.2, atol=2e-5)


def test_bad_screen_settings_are_refused():
    for fields in (dict(screen_tolerance=-1.0), dict(screen_tolerance=300.0), dict(screen_stride=3)):
        with pytest.raises(ValueError, match="screen_"):
            RenderSettings(**fields).validate()
