"""Issue 11, rendering: a dense cell, far outliers and tiny supports never make a frame
endless or stop Esc: the grid build stays O(n) per radix pass and polls cancel, the grid
covers the occupied region, and every launch is short (cancel seen within 0.5 s)."""
from __future__ import annotations

import time

import numpy as np
import pytest

from grid_checks import check_cells
from kernels.demo import make_demo
from kernels.grid import Cancelled, build_grid
from kernels.scene import Camera, PhaseMaterial, RenderSettings, make_particle_set

CANCEL_S = 0.5
MATERIALS = [PhaseMaterial((0.2, 0.5, 1.0), 1.0, 1.0)]
QUALITY = dict(p_min=0.1, p_max=0.8)


class Polls:
    """A cancel callback that records when it was polled and says yes after ``after`` s."""

    def __init__(self, after: float | None = None):
        self.times, self.deadline = [], None if after is None else time.perf_counter() + after

    def __call__(self):
        self.times.append(time.perf_counter())
        return self.deadline is not None and self.times[-1] >= self.deadline

    def longest_gap(self, start, end):
        return float(np.diff([start, *self.times, end]).max())


@pytest.fixture(scope="module")
def warm(renderer):
    """Programs built once (the driver's compile is no launch)."""
    ps = make_particle_set(np.random.default_rng(0).uniform(0, 1, (500, 3)), 0.2)
    grid = renderer.prepare(ps)
    renderer.render(grid, ps, front_camera(ps.positions), MATERIALS, RenderSettings(**QUALITY), 16, 16)
    grid.release()
    return renderer


@pytest.fixture(scope="module")
def demo():
    return make_demo(50_000).positions


def front_camera(pos):
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    c = 0.5 * (lo + hi)
    return Camera.look_at(eye=c + np.array([0.0, -1.6, 0.3]) * (hi - lo).max(), target=c, fov_deg=40, aspect=1)


def render_seconds(renderer, positions, support, camera, size=128, runs=3):
    """Best-of-``runs`` time of one Quality pass (the machine is shared), and the grid."""
    ps = make_particle_set(positions, support)
    grid = renderer.prepare(ps)
    cam = camera
    best = np.inf
    for _ in range(runs):
        t0 = time.perf_counter()
        renderer.render(grid, ps, cam, MATERIALS, RenderSettings(**QUALITY), size, size)
        best = min(best, time.perf_counter() - t0)
    return best, grid


def cancelled_render(renderer, positions, support, camera, after=1.0, size=128):
    """(latency from the cancel request to the return, longest gap between polls, the
    result, None when the cancel came during the preparation) of a long render cancelled
    ``after`` s into it (preparation included)."""
    ps = make_particle_set(positions, support)
    polls = Polls(after)
    t0 = time.perf_counter()
    try:
        grid = renderer.prepare(ps, cancel=polls)
    except Cancelled:                     # a slow (loaded, cold) machine: cancelled while preparing
        end = time.perf_counter()
        return end - polls.deadline, polls.longest_gap(t0, end), None
    try:
        result = renderer.render(grid, ps, camera, MATERIALS,
                                 RenderSettings(samples=10_000, **QUALITY), size, size, cancel=polls)
    finally:
        grid.release()
    end = time.perf_counter()
    return end - polls.deadline, polls.longest_gap(t0, end), result


# ------------------------------------------------------------------------------ dense cell


def test_dense_cell_builds_quickly_in_index_order_and_polls_cancel(warm):
    """10^6 particles in one cell (support 0.1, all within 1e-4) among 10^4 others, in
    random index order: the build took 21 s in grid_sort_cells; now well under 2 s, with
    the order by (slice, original index) kept and cancel polled between the steps."""
    rng = np.random.default_rng(1)
    # the grid starts at -1.1 (the corner particle minus the support): cells 0.05 wide put
    # the cube [0.02, 0.0201]^3 well inside one
    pos = np.r_[rng.uniform(0.02, 0.0201, (10**6, 3)), rng.uniform(-1, 1, (10**4, 3)), [[-1.0, -1.0, -1.0]]]
    pos = pos[rng.permutation(len(pos))]
    ps = make_particle_set(pos, 0.1)
    polls = Polls()
    t0 = time.perf_counter()
    grid = build_grid(warm.device, ps, 0.1, cancel=polls)
    seconds = time.perf_counter() - t0
    try:
        print(f"10^6 in one cell: grid built in {seconds:.3f} s ({grid.timings_ms}), {len(polls.times)} polls, "
              f"longest gap {polls.longest_gap(t0, t0 + seconds):.3f} s")
        assert seconds < 2.0
        assert len(polls.times) >= 6 and polls.longest_gap(t0, t0 + seconds) < CANCEL_S
        counts = check_cells(grid, ps.positions)
        assert counts.max() >= 10**6 and grid.max_cell_count == counts.max()
    finally:
        grid.release()


def test_cancel_stops_the_grid_build_and_frees_it(warm):
    pos = np.random.default_rng(2).uniform(0, 1e-4, (10**6, 3))
    ps = make_particle_set(pos, 0.1)
    polls = Polls(after=0.0)
    with pytest.raises(Cancelled):
        build_grid(warm.device, ps, 0.1, cancel=polls)
    assert time.perf_counter() - polls.deadline < CANCEL_S
    with pytest.raises(Cancelled):                    # a render's preparation too
        warm.prepare(ps, cancel=Polls(after=0.0))


def test_dense_cell_render_is_cancelled_quickly(warm):
    """Every sample near the cell reads 10^6 particles: work-groups shrink so one launch
    stays short, and preparation polls cancel between its batches of probes."""
    pos = np.random.default_rng(3).uniform(0, 1e-3, (10**6, 3))
    cam = Camera.look_at(eye=(0.0005, -0.5, 0.0005), target=(0.0005, 0, 0.0005), fov_deg=40, aspect=1)
    # PoCL compiles a kernel anew for each work-group size it is launched with, and this grid
    # makes them small: one tiny render first, so no gap below includes that compile
    ps = make_particle_set(pos, 0.1)
    grid = warm.prepare(ps)
    warm.render(grid, ps, cam, MATERIALS, RenderSettings(samples=1, **QUALITY), 4, 4)
    grid.release()
    latency, gap, result = cancelled_render(warm, pos, 0.1, cam, after=1.5, size=32)
    print(f"dense cell render: cancel latency {latency:.3f} s, longest gap {gap:.3f} s")
    assert (result is None or result.cancelled) and latency < CANCEL_S and gap < CANCEL_S


# ------------------------------------------------------------------------------ outliers


@pytest.mark.parametrize("far", [1e6, 6e29])
def test_far_outlier_costs_nothing_and_is_left_out_of_the_grid(warm, demo, far):
    """50,000 particles plus one at 1e6 (support 0.08): cells were 9,900 wide and a tile
    took 28 s; the grid is the one without the outlier, which is counted, not drawn."""
    cam = front_camera(demo)
    clean_s, clean = render_seconds(warm, demo, 0.08, cam)
    with_s, grid = render_seconds(warm, np.r_[demo, [[far, 0.0, 0.0]]].astype(np.float32), 0.08, cam)
    try:
        print(f"outlier at {far:g}: frame {with_s:.3f} s vs {clean_s:.3f} s without, "
              f"cells {grid.n_cells:,} vs {clean.n_cells:,}")
        assert grid.outside == 1 and clean.outside == 0
        assert np.array_equal(grid.dims, clean.dims) and grid.origin[3] == clean.origin[3]
        assert with_s < 2.0 * clean_s
    finally:
        grid.release()
        clean.release()
    latency, gap, result = cancelled_render(warm, np.r_[demo, [[far, 0.0, 0.0]]].astype(np.float32), 0.08, cam)
    print(f"outlier at {far:g}: cancel latency {latency:.3f} s, longest gap {gap:.3f} s")
    assert (result is None or result.cancelled) and latency < CANCEL_S and gap < CANCEL_S


def test_outliers_in_the_tail_of_a_big_bulk_stay_in_the_grid(warm, demo):
    """The grid leaves out only what lies beyond the widest gaps: with a support so small
    that cells must grow anyway, the bulk's own 0.1 % tails stay in."""
    grid = warm.prepare(make_particle_set(demo, 1e-4))
    try:
        assert grid.outside == 0
        check_cells(grid, demo)
    finally:
        grid.release()


# ------------------------------------------------------------------------------ tiny supports


def test_support_far_too_small_is_refused_with_the_numbers(warm, demo):
    """Support 1e-7 on data 2 wide: 4e7 steps per ray, 10-21 s between polls before."""
    ps = make_particle_set(demo, 1e-7)
    t0 = time.perf_counter()
    grid = warm.prepare(ps)
    try:
        with pytest.raises(ValueError, match=r"the support radius 1e-07 is too small for the data, which span "
                                             r"2: a ray would take up to 40,0\d\d,\d\d\d steps \(at most 65,536\)"):
            warm.render(grid, ps, front_camera(demo), MATERIALS, RenderSettings(), 64, 64)
    finally:
        grid.release()
    assert time.perf_counter() - t0 < 2.0


def test_small_support_within_the_limit_keeps_launches_short(warm, demo):
    """Support 1e-4 (34,000 steps per ray, cells grown to 0.011): slow frames, short launches."""
    latency, gap, result = cancelled_render(warm, demo, 1e-4, front_camera(demo), after=1.5)
    print(f"support 1e-4: cancel latency {latency:.3f} s, longest gap {gap:.3f} s")
    assert (result is None or result.cancelled) and latency < CANCEL_S and gap < CANCEL_S


def test_both_orderings_give_the_same_grid(warm, demo, monkeypatch):
    """Small cells are ordered by a per-cell insertion sort, dense ones by the radix sort of
    (cell, index) keys: on the same data both give the same arrays."""
    import kernels.grid as grid_module
    ps = make_particle_set(demo, 0.08)
    fast = build_grid(warm.device, ps, 0.08)
    monkeypatch.setattr(grid_module, "SMALL_CELL", 0)            # every cell "dense"
    radix = build_grid(warm.device, ps, 0.08)
    try:
        assert 0 < fast.max_cell_count <= 64
        a, b = fast.download(), radix.download()
        for name in a:
            assert np.array_equal(a[name], b[name]), name
        check_cells(fast, ps.positions)
    finally:
        fast.release()
        radix.release()
