"""The tiler (kernels/tiling.py): tiles cover the region once, and their size follows the
time they take, within bounds that keep every launch short."""
import numpy as np
import pytest

from kernels.tiling import RATE_MEMORY, RATE_MIN_S, SHORT_GROWTH_MAX, TARGET_LAUNCH_S, Region, Tiler


def tiles_of(tiler, seconds_per_cost):
    """All tiles, each recorded as taking ``seconds_per_cost(tile) * its cost`` seconds."""
    out = []
    while (t := tiler.next_tile()) is not None:
        out.append(t)
        c = tiler.cost(t.x - tiler.region.x, t.y - tiler.region.y, t.w, t.h)
        tiler.record(t, seconds_per_cost(t) * c)
    return out


def test_tiles_cover_the_region_once():
    region = Region(5, 3, 100, 70)
    cost = np.random.default_rng(0).uniform(1, 50, (70, 100))
    seen = np.zeros((70, 100), int)
    for t in tiles_of(Tiler(region, 8, cost), lambda t: 1e-5):
        assert t.x >= region.x and t.y >= region.y
        seen[t.y - 3:t.y - 3 + t.h, t.x - 5:t.x - 5 + t.w] += 1
    assert (seen == 1).all()


def test_short_tiles_grow_by_the_time_they_leave_at_most_eightfold():
    """A tile far below RATE_MIN_S is mostly fixed cost: the next may cost up to
    TARGET_LAUNCH_S / its time more, never more than SHORT_GROWTH_MAX times."""
    tiler = Tiler(Region(0, 0, 4096, 4096), 8, np.ones((4096, 4096)))
    first = tiler.target
    tile = tiler.next_tile()
    tiler.record(tile, 1e-4)                                # 1000x below the target: capped
    assert tiler.target == pytest.approx(SHORT_GROWTH_MAX * first)
    before = tiler.target
    tile = tiler.next_tile()
    cost = tiler.cost(tile.x, tile.y, tile.w, tile.h)
    seconds = RATE_MIN_S * 0.9                              # short, but only 5.6x below the target
    tiler.record(tile, seconds)
    assert tiler.target == pytest.approx(TARGET_LAUNCH_S / seconds * max(before, cost))


def test_a_measured_rate_bounds_the_tiles_and_long_tiles_grow_at_most_twofold():
    tiler = Tiler(Region(0, 0, 2048, 2048), 8, np.ones((2048, 2048)))
    tile = tiler.next_tile()
    cost = tiler.cost(tile.x, tile.y, tile.w, tile.h)
    tiler.record(tile, 0.05)                                # a real rate: cost / 0.05 s
    assert tiler.target == pytest.approx(2 * cost)          # 2x, below the rate's 0.1 s worth
    rate = cost / 0.05
    times = []
    for t in tiles_of(tiler, lambda t: 1 / rate):
        times.append(tiler.cost(t.x, t.y, t.w, t.h) / rate)
    assert max(times) <= TARGET_LAUNCH_S * 1.0001           # no tile beyond the target at that rate
    assert np.median(times) > 0.5 * TARGET_LAUNCH_S         # and they are not needlessly small


def test_fast_tiles_reach_the_target_in_few_launches():
    """Launches of 1 ms each (all fixed cost): a 1024 x 1024 region takes a handful of tiles,
    not the fifteen of one doubling per tile."""
    tiler = Tiler(Region(0, 0, 1024, 1024), 8, np.ones((1024, 1024)))
    n = 0
    while (t := tiler.next_tile()) is not None:
        tiler.record(t, 1e-3)
        n += 1
    assert n <= 6


def test_one_held_up_launch_sizes_only_the_next_few_tiles():
    """The first tile (one work-group) is held up 30 ms by a busy machine, every other one runs
    at the device's real rate: the tiles after RATE_MEMORY more measured ones are sized by that
    rate again (before, the slowest rate ever kept the whole pass in tiles of a few groups)."""
    tiler = Tiler(Region(0, 0, 1024, 1024), 8, np.ones((1024, 1024)))
    rate = 1024 * 1024 / 0.6                                # the frame's rays take 0.6 s
    first = tiler.next_tile()
    tiler.record(first, 0.03)                               # 64 rays in 30 ms: 1000x too slow
    assert tiler.slowest < rate / 100
    times = [tiler.cost(t.x, t.y, t.w, t.h) / rate for t in tiles_of(tiler, lambda t: 1 / rate)]
    assert max(times) <= TARGET_LAUNCH_S * 1.0001
    assert len(times) <= 16                                  # 0.6 s in 0.1 s tiles, and the regrowth
    assert np.median(times[RATE_MEMORY + 2:]) > 0.5 * TARGET_LAUNCH_S
