"""Detail first (kernels/adaptive.py): in a render of several samples the pixels where the first
pass found detail get their first Detail Samples samples in the first pass, the very samples the
passes of those indices would have given them, and skip those passes; so the final image (and
every compositor pass) is the plain render's bit for bit, and only the images on the way differ.
Measured as counts of samples per pixel and as exact equalities, no wall clock."""
import numpy as np
import pytest

from kernels.adaptive import detail_pixels
from kernels.screen import LEVELS_TABLE_TOP, display_levels, display_planes
from kernels.renderer import ProgressiveRender
from kernels.scene import Camera, PhaseMaterial, RenderSettings, make_particle_set

SPACING = 0.05
SIZE = 32
CAMERA = Camera.look_at((0.1, 0.05, 3), (0.1, 0.05, 0), up=(0, 1, 0), orthographic=True, ortho_scale=1.6)


@pytest.fixture(scope="module")
def block(renderer):
    """A glowing lattice block in the middle of the frame, empty film around it: its outline is
    detail under the pixel filter."""
    g = np.stack(np.meshgrid(*[np.arange(20)] * 3, indexing="ij"), -1).reshape(-1, 3) * SPACING
    ps = make_particle_set(g - g.mean(axis=0), 2.5 * SPACING)
    mats = [PhaseMaterial(emission=0.5 * SPACING ** 3, absorption=1.5 * SPACING ** 3)]
    return ps, renderer.prepare(ps), mats


def settings(**fields):
    return RenderSettings(transparent=True, filter_width=1.5, **fields)


def render(renderer, block, passes=False, **fields):
    ps, grid, mats = block
    return renderer.render(grid, ps, CAMERA, mats, settings(**fields), SIZE, SIZE, passes=passes)


def first_passes(renderer, block, n, **fields):
    """(counts, image) after each of the first n passes of a progressive render."""
    ps, grid, mats = block
    job = ProgressiveRender(renderer, grid, ps, CAMERA, mats, settings(**fields), SIZE, SIZE)
    try:
        out = []
        for _ in range(n):
            job.step(float("inf"), stop_after_pass=True)
            out.append((job.counts.copy(), job.image()))
        return out
    finally:
        job.release()


def test_a_step_over_the_tolerance_marks_both_sides():
    """Colour and opacity steps above the tolerance mark the pixels on both sides (diagonal
    neighbours included); a step at the tolerance, or a flat image, marks none."""
    rgb = np.zeros((6, 7, 3), np.float32)
    t = np.ones((6, 7), np.float32)
    assert not detail_pixels(rgb, t, 16.0).any()
    t[2, 3] = 0.0                                       # one opaque pixel on empty film
    marked = detail_pixels(rgb, t, 16.0)
    assert marked.sum() == 9 and marked[1:4, 2:5].all()
    t[:] = 1.0
    rgb[:, 4:] = 0.5                                    # a colour edge between columns 3 and 4
    marked = detail_pixels(rgb, t, 16.0)
    assert marked[:, 3:5].all() and marked.sum() == 12
    levels_apart = 255 * (1.055 * 0.5 ** (1 / 2.4) - 0.055)    # 188 display levels
    assert not detail_pixels(rgb, t, levels_apart + 0.5).any()


def test_looked_up_levels_are_display_levels():
    """The table of display_planes is within 0.1 level of display_levels, in the sRGB toe, over
    the range and above white; beyond its top a value counts as the top."""
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(0, 0.01, 50000), rng.uniform(0, 1, 50000),
                        rng.uniform(1, LEVELS_TABLE_TOP, 50000)]).astype(np.float32)
    rgb = np.stack([x, x[::-1], np.roll(x, 7)], axis=-1)
    t = rng.uniform(0, 1, len(x)).astype(np.float32)
    planes = display_planes(rgb, t)
    assert planes.shape == (4, len(x))
    assert np.abs(np.moveaxis(planes, 0, -1) - display_levels(rgb, t)).max() < 0.1
    top = display_levels(np.full((1, 3), LEVELS_TABLE_TOP, np.float32), np.ones(1, np.float32))[0, 0]
    assert display_planes(np.full((1, 3), 4 * LEVELS_TABLE_TOP, np.float32), np.ones(1, np.float32))[0, 0] == top


def test_the_final_image_and_passes_are_the_plain_renders(renderer, block):
    with_detail = render(renderer, block, passes=True, samples=6, detail_samples=4)
    plain = render(renderer, block, passes=True, samples=6, detail_samples=1)
    assert with_detail.stats["detail_pixels"] > 20 and plain.stats["detail_pixels"] == 0
    assert np.array_equal(with_detail.rgba, plain.rgba)
    assert all(np.array_equal(with_detail.passes[k], plain.passes[k]) for k in plain.passes)
    assert (with_detail.stats["samples_per_pixel"] == 6).all()


def test_detail_pixels_hold_their_first_samples_after_the_first_pass(renderer, block):
    """After pass 1 a detail pixel is the plain 4-sample render's pixel, every other pixel the
    one-sample render's; pass 2 traces only the others; after pass 4 all have 4 again."""
    shots = first_passes(renderer, block, 4, samples=8, detail_samples=4)
    counts, image = shots[0]
    detail = counts == 4
    assert detail.sum() > 20 and (counts[~detail] == 1).all()
    four = render(renderer, block, samples=4, detail_samples=1).rgba
    one = render(renderer, block, samples=1).rgba
    assert np.array_equal(image[detail], four[detail]) and np.array_equal(image[~detail], one[~detail])
    assert (shots[1][0][detail] == 4).all() and (shots[1][0][~detail] == 2).all()
    assert (shots[3][0] == 4).all()
    assert np.array_equal(shots[3][1], four)


def test_detail_samples_never_exceed_samples(renderer, block):
    """Samples 2 gives a detail pixel 2 in the first pass; Samples 1 moves nothing (no pass
    follows to take samples from), nor does Samples 2 after a screen-sampled first pass."""
    counts, _ = first_passes(renderer, block, 1, samples=2, detail_samples=8)[0]
    assert counts.max() == 2 and (counts == 2).sum() > 20
    res = render(renderer, block, samples=1, detail_samples=8)
    assert res.stats["detail_pixels"] == 0 and (res.stats["samples_per_pixel"] == 1).all()
    res = render(renderer, block, samples=2, detail_samples=8, screen_tolerance=8.0)
    assert res.stats["detail_pixels"] == 0 and (res.stats["samples_per_pixel"] == 2).all()


def test_after_a_screen_sampled_first_pass_the_second_decides(renderer, block):
    """A first pass that samples the screen (the viewport's presets) has interpolated pixels
    without a sample of their own: the detail pixels get theirs after the second, the first
    traced pass, and the render still ends as the plain one does."""
    fields = dict(samples=6, screen_tolerance=8.0, screen_stride=4)
    shots = first_passes(renderer, block, 2, detail_samples=4, **fields)
    assert (shots[0][0] == 1).all()
    counts = shots[1][0]
    detail = counts == 4
    assert detail.sum() > 20 and (counts[~detail] == 2).all()
    plain = first_passes(renderer, block, 4, detail_samples=1, **fields)
    assert np.array_equal(shots[1][1][detail], plain[3][1][detail])
    assert np.array_equal(render(renderer, block, detail_samples=4, **fields).rgba,
                          render(renderer, block, detail_samples=1, **fields).rgba)


def test_adaptive_sampling_and_time_limit_count_detail_samples(renderer, block):
    """Every pixel still gets Min Samples and at most Samples; a render ended after its second
    pass keeps the detail pixels' four samples."""
    res = render(renderer, block, samples=12, detail_samples=4, use_adaptive_sampling=True,
                 adaptive_threshold=0.01, adaptive_min_samples=4)
    counts = res.stats["samples_per_pixel"]
    assert counts.min() == 4 and counts.max() == 12
    ticks = iter(np.arange(0.0, 100.0, 0.3))
    ps, grid, mats = block
    res = renderer.render(grid, ps, CAMERA, mats, settings(samples=16, detail_samples=4, time_limit=0.5),
                          SIZE, SIZE, clock=lambda: float(next(ticks)))
    counts = res.stats["samples_per_pixel"]
    assert res.passes_done == 2 and set(np.unique(counts)) == {2, 4}


def test_settings_are_validated():
    with pytest.raises(ValueError, match="detail_samples"):
        RenderSettings(detail_samples=0).validate()
    with pytest.raises(ValueError, match="detail_tolerance"):
        RenderSettings(detail_tolerance=300.0).validate()


def test_sparse_passes_list_pixels_block_by_block():
    """A tile's pixels in block order: a permutation whose first group x group entries are the
    first block's, each block's rows in turn (a partial block at the edge included)."""
    from kernels.renderer import block_order
    order = block_order(10, 19, 8)
    assert sorted(order) == list(range(190))
    y, x = np.divmod(order, 19)
    assert (y[:64] < 8).all() and (x[:64] < 8).all() and list(x[:8]) == list(range(8)) and (y[:8] == 0).all()
    assert (x[64:128] >= 8).all() and (x[64:128] < 16).all()
    assert (x[128:152] >= 16).all() and (y[152:] >= 8).all()


def test_detail_samples_come_in_short_launches(renderer, block):
    """The detail stage is traced in launches sized to TARGET_LAUNCH_S by the pixels' predicted
    cost, each its own step (a viewport redraw or a cancel check between them): predicted dear,
    the pixels come one work-group at a time; the render still ends as the plain one."""
    ps, grid, mats = block
    job = ProgressiveRender(renderer, grid, ps, CAMERA, mats, settings(samples=4, detail_samples=4), SIZE, SIZE)
    job.detail_rate = 1e9                              # every pixel predicted to take ages
    try:
        while not job.detail_found:
            job.step(0.0)
        launches = 1                                   # the step that found them began them
        while job.detail_queue is not None:
            job.step(0.0)
            launches += 1
        per_launch = job.group * job.group
        assert job.detail_count > per_launch and launches == -(-job.detail_count // per_launch)
        while not job.done:
            job.step(float("inf"))
        image = job.result().rgba
    finally:
        job.release()
    assert np.array_equal(image, render(renderer, block, samples=4, detail_samples=1).rgba)


def test_a_render_border_moves_its_own_pixels(renderer, block):
    """A render border (Region): the detail pixels are the region's, listed in frame
    coordinates; the region's image is the plain render's and the full frame's there."""
    from kernels.tiling import Region
    ps, grid, mats = block
    region = Region(5, 3, 14, 17)
    images = {}
    for detail in (4, 1):
        job = ProgressiveRender(renderer, grid, ps, CAMERA, mats, settings(samples=4, detail_samples=detail),
                                SIZE, SIZE, region)
        try:
            job.step(float("inf"), stop_after_pass=True)
            counts = job.counts.copy()
            while not job.done:
                job.step(float("inf"))
            images[detail] = job.result().rgba
        finally:
            job.release()
        assert counts.shape == (17, 14)
        assert (counts == 4).any() if detail == 4 else (counts == 1).all()
    assert np.array_equal(images[4], images[1])
    full = render(renderer, block, samples=4, detail_samples=4).rgba
    assert np.array_equal(images[4], full[3:20, 5:19])


def test_a_border_of_a_few_pixels_takes_every_sample(renderer, block):
    """A render border smaller than a detail pixel's samples (2 x 2 pixels, Detail Samples 32):
    the launch holds them all, the render ends as the plain one."""
    from kernels.tiling import Region
    ps, grid, mats = block
    out = {}
    for detail in (32, 1):
        job = ProgressiveRender(renderer, grid, ps, CAMERA, mats, settings(samples=32, detail_samples=detail,
                                                                          detail_tolerance=0.0),
                                SIZE, SIZE, Region(9, 9, 2, 2))
        try:
            while not job.done:
                job.step(float("inf"))
            out[detail] = job.result()
        finally:
            job.release()
    assert out[32].stats["detail_pixels"] > 0
    assert np.array_equal(out[32].rgba, out[1].rgba)
