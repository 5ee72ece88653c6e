"""The passes' sample sequence (render.cl ld_uniform, kernels/scene.py filter_offsets and
step_jitter): each pass's filter offset follows the pixel filter exactly, a pixel's passes cover
it stratified (far more evenly than independent draws), and every pass's value is uniform over
seeds, which is what keeps the estimators unbiased (tests/test_unbiased.py)."""
import numpy as np

from kernels.constants import FILTER_TENT_WIDTH
from kernels.scene import filter_offsets, step_jitter, tent_offset

WIDTH = 1.5
TENT = FILTER_TENT_WIDTH * WIDTH
TENT_MEAN, TENT_STD = 0.0, TENT / np.sqrt(24.0)        # a tent of total width w: variance w^2 / 24


def offsets_over_passes(pixels, passes, seed=0):
    """(passes, pixels, 2) offsets from the pixel centre."""
    return np.stack([filter_offsets(pixels, k, seed, WIDTH) - 0.5 for k in range(passes)])


def test_each_pixels_passes_cover_the_filters_distribution():
    """16 passes of one pixel: their mean and spread are the filter's, to within a fraction of
    what 16 independent draws scatter by."""
    xy = offsets_over_passes(np.arange(2000), 16)
    mean_err = np.abs(xy.mean(axis=0) - TENT_MEAN)                       # (pixels, 2)
    std_err = np.abs(xy.std(axis=0) / TENT_STD - 1)
    # independent draws: the mean scatters by TENT_STD / 4 = 0.054 px, the spread by ~18 %
    assert np.median(mean_err) < 0.1 * TENT_STD / 4, np.median(mean_err)
    assert np.percentile(mean_err, 99) < 0.35 * TENT_STD / 4
    assert np.median(std_err) < 0.05 and np.percentile(std_err, 99) < 0.15
    # every offset lies inside the tent
    assert np.abs(xy).max() <= TENT / 2


def test_the_offsets_of_a_pass_over_pixels_follow_the_filter():
    """One pass over many pixels (and one pixel over many seeds): the tent's mean, spread and
    quartiles, as independent draws would give."""
    xy = filter_offsets(np.arange(200_000), 5, 3, WIDTH) - 0.5
    assert np.abs(xy.mean(axis=0)).max() < 3e-3
    assert np.allclose(xy.std(axis=0), TENT_STD, rtol=0.01)
    quartiles = tent_offset(np.array([0.25, 0.5, 0.75]), TENT)
    assert np.allclose(np.percentile(xy, [25, 50, 75], axis=0).T, quartiles, atol=4e-3)
    over_seeds = np.stack([filter_offsets(np.array([1234]), 7, s, WIDTH)[0] - 0.5 for s in range(4000)])
    assert np.abs(over_seeds.mean(axis=0)).max() < 4 * TENT_STD / np.sqrt(4000)
    assert np.allclose(over_seeds.std(axis=0), TENT_STD, rtol=0.05)


def test_march_jitter_is_stratified_and_uniform_over_seeds():
    """The jitter of a pixel's passes: uniform in [0, 1) over seeds in every pass, and within
    one pixel n passes put one value in each of n strata's neighbourhood (a golden-ratio
    sequence: gaps between sorted values take at most three sizes, all below 2 / n)."""
    u = np.stack([step_jitter(np.array([77]), 3, s)[0] for s in range(4000)])
    assert u.min() >= 0 and u.max() < 1
    assert abs(u.mean() - 0.5) < 4 * np.sqrt(1 / 12 / 4000)
    assert np.allclose(np.histogram(u, 10, (0, 1))[0] / 400, 1, atol=0.2)
    for n in (8, 16, 64):
        per_pass = np.sort(np.stack([step_jitter(np.arange(500), k, 9) for k in range(n)]), axis=0)
        gaps = np.diff(np.vstack([per_pass, per_pass[:1] + 1]), axis=0)       # cyclic gaps
        assert gaps.max() < 2.0 / n


def test_pixels_and_seeds_get_their_own_rotations():
    """Neighbouring pixels and seeds do not share a sequence (that would turn noise into a
    pattern): their first offsets are uncorrelated."""
    a = filter_offsets(np.arange(10_000), 0, 0, WIDTH)[:, 0]
    b = filter_offsets(np.arange(1, 10_001), 0, 0, WIDTH)[:, 0]
    c = filter_offsets(np.arange(10_000), 0, 1, WIDTH)[:, 0]
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.05 and abs(np.corrcoef(a, c)[0, 1]) < 0.05
    assert abs(np.corrcoef(step_jitter(np.arange(10_000), 0, 0), a)[0, 1]) < 0.05
