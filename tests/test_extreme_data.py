"""Issue 11, rendering: a dense cell, far outliers and tiny supports never make a frame
endless or stop Esc: the grid build stays O(n) per radix pass and polls cancel between
bounded steps, the grid covers the occupied region, and every launch is short.

No test here reads the host's clock: on a shared, loaded machine a duration says nothing
about the code. They count what the code controls: the kernel launches and their work-items
between two cancel polls, a poll before every tile, nothing launched after a poll said
cancel, and the particle reads of each tile. Tiles are sized from the time launches take, so
the renders run on a simulated clock (``DeviceClock``: a launch takes its reads and ray steps
at fixed rates): the same tiles on every machine, and a tile's simulated time bounds its
reads. Wall-clock latencies belong to benchmarks/, not to these tests."""
from __future__ import annotations

import numpy as np
import pytest

import kernels.cache
import kernels.grid
import kernels.renderer
from grid_checks import check_cells
from kernels.constants import RADIX_BITS, RADIX_BLOCK, SCAN_CHUNK, X_SLICES
from kernels.demo import make_demo
from kernels.grid import SMALL_CELL, Cancelled, build_grid
from kernels.renderer import LAUNCH_READS, ProgressiveRender
from kernels.scene import Camera, PhaseMaterial, RenderSettings, make_particle_set
from kernels.tiling import TARGET_LAUNCH_S

MATERIALS = [PhaseMaterial((0.2, 0.5, 1.0), 1.0, 1.0)]
QUALITY = dict(p_min=0.1, p_max=0.8)
# The simulated device: a slow CPU's rates (PoCL on two cores reads about 10^8 particles/s)
READS_PER_S = 2e7
STEPS_PER_S = 2e6
LAUNCH_OVERHEAD_S = 1e-3
# The longest a launch may take on it: Esc is seen within this (the old wall-clock bound).
LAUNCH_S = 0.5
# Work per work-item of the grid's kernels that loop over a chunk (grid.cl); the others do O(1).
CHUNKED = {"scan_chunk_sums": SCAN_CHUNK, "scan_chunks": SCAN_CHUNK, "grid_max_count": SCAN_CHUNK,
           "radix_count": RADIX_BLOCK, "radix_scatter": RADIX_BLOCK}


class Events:
    """What the code did, in order: ("poll", answer), ("launch", kernel, work-items, values)
    and ("tile", reads, simulated seconds)."""

    def __init__(self):
        self.log = []

    def of(self, kind):
        return [e for e in self.log if e[0] == kind]

    def between_polls(self, kind):
        """The events of ``kind`` in each stretch between two polls (before the first, after the last)."""
        stretches = [[]]
        for e in self.log:
            if e[0] == "poll":
                stretches.append([])
            elif e[0] == kind:
                stretches[-1].append(e)
        return stretches

    def after_cancel(self):
        """Everything launched after the first poll that answered yes."""
        yes = next(i for i, e in enumerate(self.log) if e == ("poll", True))
        return [e for e in self.log[yes + 1:] if e[0] in ("launch", "tile")]


class Polls:
    """A cancel callback that logs its calls and answers yes once ``tiles`` tiles are done
    (or from its call number ``call``; neither: never)."""

    def __init__(self, events: Events, call: int | None = None, tiles: int | None = None):
        self.events, self.call, self.tiles, self.calls = events, call, tiles, 0

    def __call__(self):
        yes = ((self.call is not None and self.calls >= self.call)
               or (self.tiles is not None and len(self.events.of("tile")) >= self.tiles))
        self.calls += 1
        self.events.log.append(("poll", yes))
        return yes


class DeviceClock:
    """kernels.renderer's clock, simulated: it moves only when a tile is launched, by
    LAUNCH_OVERHEAD_S + the tile's particle reads / READS_PER_S + its rays' predicted steps
    / STEPS_PER_S."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        return self.now


@pytest.fixture
def events(monkeypatch):
    """Every kernel launch of the grid, cache and renderer logged, and the renderer's tiles
    on the simulated clock."""
    log = Events()

    def logged(module, name):
        original = getattr(module, name)

        def launch(kernel, queue, global_size, local_size, /, **values):
            log.log.append(("launch", kernel.function_name, int(np.prod(global_size)), values))
            return original(kernel, queue, global_size, local_size, **values)
        monkeypatch.setattr(module, name, launch)

    for module in (kernels.grid, kernels.cache, kernels.renderer):
        logged(module, "launch")
    clock = DeviceClock()
    monkeypatch.setattr(kernels.renderer, "time", clock)
    tile_launch = ProgressiveRender._launch

    def timed(job, tile):
        before = int(job.accesses.sum())
        tile_launch(job, tile)
        reads = int(job.accesses.sum()) - before
        y0, x0 = tile.y - job.region.y, tile.x - job.region.x
        steps = float(job.predicted_cost[y0:y0 + tile.h, x0:x0 + tile.w].sum())
        seconds = LAUNCH_OVERHEAD_S + reads / READS_PER_S + steps / STEPS_PER_S
        clock.now += seconds
        log.log.append(("tile", reads, seconds))
    monkeypatch.setattr(ProgressiveRender, "_launch", timed)
    return log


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


def launch_work(event) -> int:
    """Work-items x the work each does, of a grid launch."""
    _, kernel, items, _ = event
    return items * CHUNKED.get(kernel, 1)


def assert_grid_build_polls_between_bounded_steps(events: Events, grid):
    """Between two polls the grid's launches do O(n + cells) work: at most a few passes over
    the particles and the cells; a dense cell is never sorted by the per-cell insertion sort,
    whose work grows with the square of the cell's count."""
    units = grid.count + grid.n_cells + 1
    launched = [e for e in events.of("launch") if e[1].startswith(("grid_", "radix_", "scan_", "box_"))]
    assert launched
    if grid.max_cell_count > SMALL_CELL:
        assert "grid_sort_cells" not in {e[1] for e in launched}
    stretches = events.between_polls("launch")
    worst = max(sum(launch_work(e) for e in stretch) for stretch in stretches)
    assert worst <= 6 * units, (worst, units)
    return stretches


def assert_tiles_polled_and_short(events: Events):
    """A poll before every tile, nothing launched after the poll that said cancel, and no
    tile longer than LAUNCH_S on the simulated device."""
    tiles = events.of("tile")
    assert len(tiles) >= 2
    assert all(len(stretch) <= 1 for stretch in events.between_polls("tile"))
    assert events.after_cancel() == []
    longest = max(seconds for *_, seconds in tiles)
    assert longest <= LAUNCH_S, longest
    return tiles


def cancelled_render(renderer, events, positions, support, camera, tiles=8, size=128):
    """A long render (10,000 passes) whose cancel callback says yes after ``tiles`` tiles;
    the grid is prepared with the same callback. Returns the result and the grid's densest
    cell."""
    ps = make_particle_set(positions, support)
    polls = Polls(events, tiles=tiles)
    grid = renderer.prepare(ps, cancel=polls)
    densest = grid.max_cell_count
    try:
        result = renderer.render(grid, ps, camera, MATERIALS,
                                 RenderSettings(samples=10_000, **QUALITY), size, size, cancel=polls)
    finally:
        grid.release()
    return result, densest


def assert_rest_density_probes_bounded(events: Events, densest: int):
    """The preparation's density probes read at most about LAUNCH_READS particles per launch
    (a batch of points, each reading at most the densest cell's rows), a poll before each."""
    probes = [e for e in events.of("launch") if e[1] == "evaluate_points"]
    assert probes
    assert all(int(e[3]["n_points"]) * densest <= max(LAUNCH_READS, densest) for e in probes)
    assert all(len([e for e in s if e[1] == "evaluate_points"]) <= 1 for s in events.between_polls("launch"))


# ------------------------------------------------------------------------------ dense cell


def test_dense_cell_builds_in_bounded_steps_in_index_order_and_polls_cancel(warm, events):
    """10^6 particles in one cell (support 0.1, all within 1e-4) among 10^4 others, in
    random index order: the cell is too dense for the per-cell insertion sort, so its keys
    are radix sorted, with a poll after every pass and between the steps (Esc is seen
    within bounded work), and the order by (slice, original index) is kept."""
    rng = np.random.default_rng(1)
    # the grid starts at -1.1 (the corner particle minus the support): cells 0.05 wide put
    # the cube [0.02, 0.0201]^3 well inside one
    pos = np.r_[rng.uniform(0.02, 0.0201, (10**6, 3)), rng.uniform(-1, 1, (10**4, 3)), [[-1.0, -1.0, -1.0]]]
    pos = pos[rng.permutation(len(pos))]
    ps = make_particle_set(pos, 0.1)
    grid = build_grid(warm.device, ps, 0.1, cancel=Polls(events))
    try:
        stretches = assert_grid_build_polls_between_bounded_steps(events, grid)
        passes = -(-int(grid.n_cells * X_SLICES).bit_length() // RADIX_BITS)
        scatters = [e for e in events.of("launch") if e[1] == "radix_scatter"]
        assert len(scatters) == passes
        assert all(sum(e[1] == "radix_scatter" for e in s) <= 1 for s in stretches)   # a poll after each pass
        print(f"10^6 in one cell: {len(events.of('poll'))} polls, {len(events.of('launch'))} launches, "
              f"{passes} radix passes, at most {max(map(len, stretches))} launches between polls")
        counts = check_cells(grid, ps.positions)
        assert counts.max() >= 10**6 and grid.max_cell_count == counts.max()
    finally:
        grid.release()


def polls_of_a_build(device, ps, support):
    events = Events()
    build_grid(device, ps, support, cancel=Polls(events)).release()
    return len(events.of("poll"))


@pytest.mark.parametrize("dense", [True, False], ids=["radix sort", "insertion sort"])
def test_cancel_at_any_poll_stops_the_grid_build_at_once(warm, events, dense):
    """Whichever poll says cancel, Cancelled is raised and no kernel is launched after it."""
    rng = np.random.default_rng(2)
    pos = rng.uniform(0, 1e-4, (10**5, 3)) if dense else rng.uniform(0, 1, (10**4, 3))
    ps = make_particle_set(pos, 0.1)
    polls = polls_of_a_build(warm.device, ps, 0.1)
    assert polls >= (10 if dense else 6)
    for call in range(polls):
        events.log.clear()
        with pytest.raises(Cancelled):
            build_grid(warm.device, ps, 0.1, cancel=Polls(events, call=call))
        assert events.after_cancel() == [], call
    events.log.clear()
    with pytest.raises(Cancelled):                    # a render's preparation too
        warm.prepare(ps, cancel=Polls(events, call=0))
    assert events.after_cancel() == [] and events.of("launch") == []


def test_dense_cell_render_polls_before_every_short_tile(warm, events):
    """Every sample near the cell reads 10^6 particles: work-groups shrink so one launch
    stays short, and preparation polls cancel between its batches of probes."""
    pos = np.random.default_rng(3).uniform(0, 1e-3, (10**6, 3))
    cam = Camera.look_at(eye=(0.0005, -0.5, 0.0005), target=(0.0005, 0, 0.0005), fov_deg=40, aspect=1)
    result, densest = cancelled_render(warm, events, pos, 0.1, cam, tiles=6, size=32)
    assert result.cancelled and densest >= 10**5
    tiles = assert_tiles_polled_and_short(events)
    assert_rest_density_probes_bounded(events, densest)
    print(f"dense cell render: {len(tiles)} tiles, at most {max(r for _, r, _ in tiles):,} reads "
          f"({max(s for *_, s in tiles):.3f} s simulated) per tile")


# ------------------------------------------------------------------------------ outliers


def quality_render(renderer, positions, support, camera, size=128):
    ps = make_particle_set(positions, support)
    grid = renderer.prepare(ps)
    return renderer.render(grid, ps, camera, MATERIALS, RenderSettings(**QUALITY), size, size), grid


@pytest.mark.parametrize("far", [1e6, 6e29])
def test_far_outlier_costs_nothing_and_is_left_out_of_the_grid(warm, demo, far, events):
    """50,000 particles plus one at 1e6 or 6e29 (support 0.08): a grid stretched to reach
    the outlier would have cells many thousand supports wide, each sample reading every
    particle. The grid is the one without the outlier, which is counted, not drawn; the
    frame reads what it reads without it, and its render stops at the poll that says
    cancel."""
    cam = front_camera(demo)
    clean, clean_grid = quality_render(warm, demo, 0.08, cam)
    with_far, grid = quality_render(warm, np.r_[demo, [[far, 0.0, 0.0]]].astype(np.float32), 0.08, cam)
    try:
        print(f"outlier at {far:g}: {with_far.stats['particle_accesses']:,} reads vs "
              f"{clean.stats['particle_accesses']:,} without, cells {grid.n_cells:,} vs {clean_grid.n_cells:,}")
        assert grid.outside == 1 and clean_grid.outside == 0
        assert np.array_equal(grid.dims, clean_grid.dims) and grid.origin[3] == clean_grid.origin[3]
        assert grid.max_cell_count == clean_grid.max_cell_count
        # the outlier shifts the cells' alignment (the box reaches down to its y = 0), which
        # moves the reads by some per cent either way; cells 9,900 wide read every particle
        assert with_far.stats["particle_accesses"] <= 1.25 * clean.stats["particle_accesses"]
    finally:
        grid.release()
        clean_grid.release()
    events.log.clear()
    result, _ = cancelled_render(warm, events, np.r_[demo, [[far, 0.0, 0.0]]].astype(np.float32), 0.08, cam)
    assert result.cancelled
    assert_tiles_polled_and_short(events)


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


def test_support_far_too_small_is_refused_with_the_numbers_before_any_ray(warm, demo, events):
    """Support 1e-7 on data 2 wide: 4e7 steps per ray, too many for any launch between two
    polls to stay short. Refused with the numbers (the support, the data's span, the steps against
    the limit) before a single ray is traced: no launch at all."""
    ps = make_particle_set(demo, 1e-7)
    grid = warm.prepare(ps)
    try:
        events.log.clear()
        with pytest.raises(ValueError, match=r"the support radius 1e-07 is too small for the data, which span "
                                             r"2: a ray would take up to 40,0\d\d,\d\d\d steps \(at most 65,536\)"):
            warm.render(grid, ps, front_camera(demo), MATERIALS, RenderSettings(), 64, 64)
        assert events.log == []
    finally:
        grid.release()


def test_small_support_within_the_limit_keeps_launches_short(warm, demo, events):
    """Support 1e-4 (34,000 steps per ray, within the limit; cells grown to 0.011): the
    frame is slow, but tiles stay short on the simulated device and a poll comes before
    each, so Esc stops it."""
    result, _ = cancelled_render(warm, events, demo, 1e-4, front_camera(demo), tiles=6)
    assert result.cancelled
    tiles = assert_tiles_polled_and_short(events)
    print(f"support 1e-4: {len(tiles)} tiles, at most {max(s for *_, s in tiles):.3f} s simulated per tile")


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
