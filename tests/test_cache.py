"""The interior cache (kernels/cache.py): a deliberate approximation of the sampled presets.
Its lattice values are the exact SPH sums at their (shifted) points; it covers the bulk of a
phase only (no lattice cell touches a free surface or an interface); interpolating it changes a
Reference render by a bounded amount; it reads no particle where it applies; and it never touches
what must stay exact (the Reference preset, the Column Density pass)."""
import dataclasses

import numpy as np
import pytest

from kernels.cache import CACHE_BULK, build_interior_cache, lattice_dims, read_cache, vertex_points
from kernels.scene import PRESETS, Camera, PhaseMaterial, RenderSettings, make_particle_set, preset_fields

S = 0.05


def lattice(n, offset=(0, 0, 0)):
    g = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1).reshape(-1, 3) * S
    return g + np.asarray(offset) * S


@pytest.fixture(scope="module")
def two_phases(renderer):
    """Two phases side by side in a 40 x 20 x 20 lattice block (support 2.5 spacings)."""
    pos = lattice((40, 20, 20))
    phases = (pos[:, 0] >= 20 * S).astype(int)
    ps = make_particle_set(pos - pos.mean(axis=0), 2.5 * S, phases=phases)
    grid = renderer.prepare(ps)
    build_interior_cache(grid, renderer.program_defines(grid.kernel))
    return ps, grid


# the presets' spacings (Quality 2, Fast 3): the lattice tests hold at each
SPACINGS = sorted({f["cache_cells"] for f in PRESETS.values()})


def at_spacing(renderer, grid, cells):
    """The grid's cache rebuilt every ``cells`` grid cells (the module's grid is shared)."""
    build_interior_cache(grid, renderer.program_defines(grid.kernel), cells)
    assert int(grid.cache_dims[3]) == cells
    return grid


def cache_arrays(renderer, grid):
    return read_cache(grid)


def test_the_lattice_spacing_reaches_the_kernels_in_cache_dims_w(renderer, two_phases):
    _, grid = two_phases
    for cells in SPACINGS:
        dims = lattice_dims(grid, cells)
        assert dims[3] == cells and np.array_equal(dims[:3], -(-grid.dims[:3] // cells) + 1)
    assert SPACINGS == [2, 3] and PRESETS["FAST"]["cache_cells"] == 3 and PRESETS["QUALITY"]["cache_cells"] == 2
    assert RenderSettings().cache_cells == 2                    # the default (Custom, the kernels API)
    with pytest.raises(ValueError, match="cache_cells"):
        RenderSettings(cache_cells=0).validate()


@pytest.mark.parametrize("cells", SPACINGS)
def test_vertex_shifts_spread_over_a_grid_cell(renderer, two_phases, cells):
    """The shifts sample a lattice's density ripple at all its phases: uniform over +-half a
    cell per axis (mean 0, variance 1/12), not one offset for all."""
    grid = at_spacing(renderer, two_phases[1], cells)
    idx = np.arange(int(np.prod(grid.cache_dims[:3])))
    dims = grid.cache_dims[:3]
    v = np.stack([idx % dims[0], idx // dims[0] % dims[1], idx // (dims[0] * dims[1])], -1)
    shift = (vertex_points(grid, idx) - grid.origin[:3]) / grid.origin[3] - v * cells
    assert np.all(np.abs(shift) <= 0.5 + 1e-9)
    assert np.all(np.abs(shift.mean(axis=0)) < 0.03) and np.allclose(shift.var(axis=0), 1 / 12, rtol=0.05)


@pytest.mark.parametrize("spacing", SPACINGS)
def test_lattice_values_are_the_exact_sums(renderer, two_phases, spacing):
    grid = at_spacing(renderer, two_phases[1], spacing)
    values, cells = cache_arrays(renderer, grid)
    assert np.array_equal(grid.cache_dims, lattice_dims(grid, spacing))
    used = np.flatnonzero(values[:, 3] >= 0)
    assert len(used) > 100
    k = values[used, 3].astype(int)
    rho, attr, _ = renderer.evaluate(grid, vertex_points(grid, used), gradients=False)
    rows = np.arange(len(used))
    assert np.allclose(values[used, 0], rho[rows, k], rtol=1e-5, atol=1e-3)
    assert np.allclose(values[used, 1], attr[rows, k], rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("spacing", SPACINGS)
def test_only_the_bulk_of_one_phase_is_cached(renderer, two_phases, spacing):
    ps, grid = two_phases
    grid = at_spacing(renderer, grid, spacing)
    values, cells = cache_arrays(renderer, grid)
    dims = grid.cache_dims[:3] - 1
    cached = np.flatnonzero(cells > 0)
    assert len(cached) > 20 / (spacing / 2) ** 3              # the bulk of each phase
    assert set(np.unique(cells[cached])) == {1, 2}
    # every corner of a cached lattice cell is its phase's bulk, and no particle of another
    # phase lies within a support of any point of it
    c = np.stack([cached % dims[0], cached // dims[0] % dims[1], cached // (dims[0] * dims[1])], -1)
    w = grid.origin[3] * spacing
    lo = grid.origin[:3] + c * w
    rest = grid.rest_density
    for corner in range(8):
        d = np.array([(corner >> a) & 1 for a in range(3)])
        v = values[(((c[:, 2] + d[2]) * grid.cache_dims[1] + c[:, 1] + d[1]) * grid.cache_dims[0] + c[:, 0] + d[0])]
        k = cells[cached] - 1
        assert np.all(v[:, 3] == k) and np.all(v[:, 0] >= CACHE_BULK * rest[k] - 1e-6)
    pos, ph = ps.positions, ps.phase_slot
    for box, k in zip(lo, cells[cached] - 1):
        gap = np.maximum(np.maximum(box - pos, pos - (box + w)), 0.0)       # distance to the cell's box
        near = np.linalg.norm(gap, axis=1) < grid.support
        assert near.any() and np.all(ph[near] == k)
    # and the free surface's band is not cached: no cached cell within a support of the box's faces
    box_lo, box_hi = pos.min(axis=0), pos.max(axis=0)
    assert np.all(lo >= box_lo + 0.5 * grid.support - 1e-6) and np.all(lo + w <= box_hi - 0.5 * grid.support + 1e-6)


def render_pair(renderer, grid, ps, mats, fields, seeds=4):
    cam = Camera.look_at((0.05, 0.02, 3), (0.05, 0.02, 0), up=(0, 1, 0), orthographic=True, ortho_scale=2.2)
    out = {}
    for cache in (False, True):
        out[cache] = np.array([renderer.render(grid, ps, cam, mats, RenderSettings(
            transparent=True, seed=k, **{**fields, "interior_cache": cache}), 32, 16) for k in range(seeds)], object)
    return out


@pytest.mark.parametrize("surface", [0.0, 0.3], ids=["volumes", "drawn surfaces"])
def test_interpolating_the_cache_is_a_bounded_approximation(renderer, two_phases, surface):
    """Also with drawn surfaces, where only the cached bulk skips the full reads: the surfaces
    stay where the Reference finds them."""
    ps, grid = two_phases
    mats = [PhaseMaterial((0.2, 0.4, 1.0), emission=1.0 * S ** 3, absorption=1.0 * S ** 3, surface_opacity=surface),
            PhaseMaterial((1.0, 0.5, 0.1), emission=2.0 * S ** 3, absorption=2.0 * S ** 3, surface_opacity=surface)]
    ref = preset_fields("REFERENCE")
    runs = render_pair(renderer, grid, ps, mats, ref)
    exact = np.mean([r.rgba for r in runs[False]], axis=0)
    cached = np.mean([r.rgba for r in runs[True]], axis=0)
    reads = lambda rr: np.mean([r.stats["particle_accesses"] for r in rr])
    assert reads(runs[True]) < 0.8 * reads(runs[False])        # the bulk reads nothing
    covered = exact[..., 3] > 0.01
    assert covered.sum() > 100
    diff = np.abs(cached - exact)[covered]
    assert diff.max() < 0.005 and diff.mean() < 0.0005           # the interpolation error (measured 9e-4, 1e-4)
    assert diff.max() > 0                                        # and it is an approximation


def test_reference_preset_and_column_density_stay_exact(renderer, two_phases):
    ps, grid = two_phases
    assert PRESETS["REFERENCE"]["interior_cache"] is False
    assert PRESETS["FAST"]["interior_cache"] and PRESETS["QUALITY"]["interior_cache"]
    cam = Camera.look_at((0.05, 0.02, 3), (0.05, 0.02, 0), up=(0, 1, 0), orthographic=True, ortho_scale=2.2)
    plain = renderer.column_density(grid, ps, cam, 24, 12, RenderSettings(p_min=0.2, p_max=0.5))
    cached = renderer.column_density(grid, ps, cam, 24, 12, RenderSettings(p_min=0.2, p_max=0.5,
                                                                           interior_cache=True))
    assert np.array_equal(plain, cached)


def test_cache_is_built_once_per_grid_and_spacing_and_released_with_it(renderer):
    """A kept grid keeps a cache per spacing: a render at a spacing it has reuses it, one with
    another preset's spacing (Fast 3, Quality 2) builds that once, a switch back reuses the
    first, and the images are those of a fresh grid."""
    ps = make_particle_set(lattice((16, 16, 16)), 2.5 * S)
    grid = renderer.prepare(ps)
    assert not grid.cache_built and int(grid.cache_dims[0]) == 0
    cam = Camera.look_at((0.4, 0.4, 3), (0.4, 0.4, 0.4), up=(0, 1, 0), orthographic=True, ortho_scale=1.2)
    mats = [PhaseMaterial(emission=1.0 * S ** 3, absorption=1.0 * S ** 3)]
    fast, quality = (RenderSettings(transparent=True, seed=3, **preset_fields(p)) for p in ("FAST", "QUALITY"))
    image = lambda g, st: renderer.render(g, ps, cam, mats, st, 24, 24).rgba

    def fresh(st):
        g = renderer.prepare(ps)
        try:
            return image(g, st), int(g.cache_dims[3])
        finally:
            g.release()

    first_fast = image(grid, fast)
    assert grid.cache_built and "interior_cache" in grid.timings_ms and int(grid.cache_dims[3]) == 3
    first = grid.cache_values
    assert np.array_equal(image(grid, fast), first_fast) and grid.cache_values is first    # not rebuilt
    kept_quality = image(grid, quality)
    assert grid.cache_values is not first and int(grid.cache_dims[3]) == 2                 # rebuilt at 2
    assert np.array_equal(grid.cache_dims, lattice_dims(grid, 2))
    fresh_quality, fresh_cells = fresh(quality)
    assert fresh_cells == 2 and np.array_equal(kept_quality, fresh_quality)
    second = grid.cache_values
    assert set(grid.spare_caches) == {3}
    again_fast = image(grid, fast)
    assert int(grid.cache_dims[3]) == 3 and np.array_equal(again_fast, first_fast)
    assert grid.cache_values is first and set(grid.spare_caches) == {2}                     # switched back
    assert np.array_equal(image(grid, quality), kept_quality) and grid.cache_values is second
    # and the spacing is the kernels' own: Fast's fields at 2 give another image
    assert not np.array_equal(first_fast, image(grid, dataclasses.replace(fast, cache_cells=2)))
    grid.release()
    assert grid.cache_values is None and not grid.cache_built and not grid.spare_caches


def test_a_render_keeps_its_cache_when_the_grid_switches_spacing_meanwhile(renderer):
    """The F12 and a Rendered viewport may share one grid (render_engine/particle_cache.py):
    when the other switches the grid's cache to another preset's spacing between two of this
    render's passes, this render goes on with the cache it began with (its image that of a
    render with no switch, bit for bit), and the three cache arguments it passes belong together."""
    from kernels.renderer import ProgressiveRender
    ps = make_particle_set(lattice((16, 16, 16)), 2.5 * S)
    cam = Camera.look_at((0.4, 0.4, 3), (0.4, 0.4, 0.4), up=(0, 1, 0), orthographic=True, ortho_scale=1.2)
    mats = [PhaseMaterial(emission=1.0 * S ** 3, absorption=1.0 * S ** 3)]
    fast = RenderSettings(transparent=True, seed=3, samples=3, **preset_fields("FAST"))
    defines = renderer.program_defines("CUBIC_SPLINE")

    def passes(switch):
        grid = renderer.prepare(ps)
        job = ProgressiveRender(renderer, grid, ps, cam, mats, fast, 24, 24)
        try:
            job.step(1e9, stop_after_pass=True)
            if switch:                               # the viewport, now in Quality, on its thread
                build_interior_cache(grid, defines, PRESETS["QUALITY"]["cache_cells"])
                assert int(grid.cache_dims[3]) == PRESETS["QUALITY"]["cache_cells"]
            pinned = job._kernel_values(job.region, 0)
            while not job.done:
                job.step(1e9)
            return job.image(), pinned
        finally:
            job.release()
            grid.release()

    plain, _ = passes(False)
    switched, args = passes(True)
    assert np.array_equal(switched, plain)
    assert int(args["cache_dims"][3]) == PRESETS["FAST"]["cache_cells"]


def test_the_build_is_launched_in_bounded_batches(renderer, monkeypatch):
    """Many small launches give the same cache as one (a GPU watchdog bounds a launch)."""
    import kernels.cache as cache
    ps = make_particle_set(lattice((16, 16, 16)), 2.5 * S)
    one, many = renderer.prepare(ps), renderer.prepare(ps)
    defines = renderer.program_defines(one.kernel)
    cache.build_interior_cache(one, defines)
    real = cache.vertices_per_launch(one)
    assert real >= 256
    one.max_cell_count *= 1000                      # a dense cell: smaller batches
    assert cache.vertices_per_launch(one) < real
    monkeypatch.setattr(cache, "vertices_per_launch", lambda grid: 7)
    cache.build_interior_cache(many, defines)
    a, b = cache_arrays(renderer, one), cache_arrays(renderer, many)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_a_cancelled_build_stops_between_batches_and_keeps_the_cache_it_had(renderer, monkeypatch):
    """The Rendered viewport's worker cancels a cache build that a newer edit supersedes: it
    stops after the batch in progress (Cancelled), the grid keeps the cache it had, and a
    later build gives the cache of an uncancelled one, bit for bit."""
    import kernels.cache as cache
    from kernels.grid import Cancelled
    ps = make_particle_set(lattice((16, 16, 16)), 2.5 * S)
    grid, plain = renderer.prepare(ps), renderer.prepare(ps)
    defines = renderer.program_defines(grid.kernel)
    monkeypatch.setattr(cache, "vertices_per_launch", lambda g: 7)
    polls = []
    with pytest.raises(Cancelled):
        cache.build_interior_cache(grid, defines, cancel=lambda: polls.append(1) or len(polls) >= 2)
    assert len(polls) == 2 and not grid.cache_built            # after the second batch
    cache.build_interior_cache(grid, defines)
    cache.build_interior_cache(plain, defines)
    a, b = cache_arrays(renderer, grid), cache_arrays(renderer, plain)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert len(grid.spare_caches) == 0


def test_esc_during_a_renders_cache_build_stops_it_between_batches(renderer, monkeypatch):
    """An F12's interior cache is built at the render's start, with the render's cancel polled
    between its batches (it was built whole before the first Esc was seen: seconds for large
    data): the render raises Cancelled, as one cancelled while its grid is built; the grid keeps
    no half cache, and the next render builds it whole, its image that of an uncancelled one."""
    import kernels.cache as cache
    from kernels.grid import Cancelled
    ps = make_particle_set(lattice((16, 16, 16)), 2.5 * S)
    cam = Camera.look_at((0.4, 0.4, 3), (0.4, 0.4, 0.4), up=(0, 1, 0), orthographic=True, ortho_scale=1.2)
    mats = [PhaseMaterial(emission=1.0 * S ** 3, absorption=1.0 * S ** 3)]
    fast = RenderSettings(transparent=True, seed=3, samples=2, **preset_fields("FAST"))
    monkeypatch.setattr(cache, "vertices_per_launch", lambda g: 64)
    grid, plain = renderer.prepare(ps), renderer.prepare(ps)
    polls = []
    try:
        with pytest.raises(Cancelled):
            renderer.render(grid, ps, cam, mats, fast, 24, 24, cancel=lambda: polls.append(1) or len(polls) >= 3)
        assert len(polls) == 3 and not grid.cache_built               # after the cache's third batch
        again = renderer.render(grid, ps, cam, mats, fast, 24, 24, cancel=lambda: False)
        reference = renderer.render(plain, ps, cam, mats, fast, 24, 24)
        assert grid.cache_built and not again.cancelled and again.passes_done == 2
        assert np.array_equal(again.rgba, reference.rgba)
    finally:
        grid.release()
        plain.release()
