"""The interior cache: a deliberate approximation for the sampled presets
(RenderSettings.interior_cache). Deep inside one phase (each grid cell of a lattice cell sees
only that phase within reach, CELL_ONE_PHASE, and every corner holds at least CACHE_BULK of
its rest density) the SPH sums are smooth; the cache holds them every
RenderSettings.cache_cells grid cells (a preset's spacing; constants.CACHE_CELLS by default)
(each vertex's taken at a point shifted within half a grid cell, constants.CACHE_SHIFT_ALPHA),
computed once per grid with every particle read, and samples there interpolate them
(common.cl cached_sums) instead of reading particles: no reads and no noise in the bulk,
at the cost of the interpolation error (measured in tests/test_cache.py and
benchmarks/bench_presets.py). Built on first use per grid; its time is in
``grid.timings_ms['interior_cache']``."""
from __future__ import annotations

import time

import numpy as np

from .bindings import launch, work_items
from .constants import CACHE_CELLS, MAX_PHASES, R3
from .device import build_program
from .grid import GridParticles, poll

# A lattice cell is cached where each corner's density is at least this share of its phase's
# rest density: deep enough inside the phase that the density is flat (a free surface's
# density falls from the rest density to 0 over about one support).
CACHE_BULK = 0.85


def lattice_dims(grid: GridParticles, cells: int = CACHE_CELLS) -> np.ndarray:
    """The kernels' cache_dims of a lattice every ``cells`` grid cells over the grid (int32[4]):
    vertices per axis, .w the spacing in grid cells (cache.cl and common.cl cache_lookup read it
    there, so one compiled program serves every spacing)."""
    cells = int(cells)
    if cells < 1:
        raise ValueError(f"the interior cache's spacing must be at least 1 grid cell, got {cells}")
    per_axis = -(-grid.dims[:3].astype(np.int64) // cells)
    return np.array([*(per_axis + 1), cells], np.int32)


def vertex_points(grid: GridParticles, idx: np.ndarray) -> np.ndarray:
    """Where lattice vertices ``idx`` of the grid's cache take their sums (local space, float64):
    shifted within +-half a grid cell by the R3 sequence over the vertex index, an evaluation
    of cache.cl's shift in float64 (tests/test_cache.py and kernels/self_check.py compare the
    device's values at these points with sums computed elsewhere)."""
    dims = grid.cache_dims[:3].astype(np.int64)
    idx = np.asarray(idx, np.int64)
    v = np.stack([idx % dims[0], idx // dims[0] % dims[1], idx // (dims[0] * dims[1])], -1)
    shift = np.stack([(idx * R3 ** -k) % 1.0 for k in (1, 2, 3)], -1) - 0.5
    return grid.origin[:3].astype(np.float64) + (v * int(grid.cache_dims[3]) + shift) * float(grid.origin[3])


def read_cache(grid: GridParticles) -> tuple:
    """The grid's cache as host arrays: the vertices' (rho_k, A_k, V_k, k) (n, 4) and the
    lattice cells' phase + 1 (0: not cached)."""
    import pyopencl as cl
    dims = grid.cache_dims[:3].astype(np.int64)
    values = np.empty((int(np.prod(dims)), 4), np.float32)
    cells = np.empty(int(np.prod(dims - 1)), np.uint8)
    q = grid.device.queue
    cl.enqueue_copy(q, values, grid.cache_values)
    cl.enqueue_copy(q, cells, grid.cache_cells)
    q.finish()
    return values, cells


# Particle reads one launch of the cache build may make, about: launches stay well inside
# a GPU driver's watchdog (seconds) even for 10^8 particles or a dense cell.
CACHE_LAUNCH_READS = 1 << 26


def vertices_per_launch(grid: GridParticles) -> int:
    """Lattice vertices per launch: each reads at most the (2 reach + 1)^2 rows of up to
    2 reach + 1 cells around it, each cell at most as full as the densest."""
    side = 2 * int(grid.dims[3]) + 1
    per_vertex = side ** 3 * max(int(grid.max_cell_count), 1)
    return int(np.clip(CACHE_LAUNCH_READS // per_vertex, 256, 1 << 20))


def _launch(kernel, device, n: int, **values):
    """``kernel`` over n work-items in fixed work-groups (bindings.work_items), by name."""
    launch(kernel, device.queue, *work_items(kernel, device.queue, n), **values)


def build_interior_cache(grid: GridParticles, defines: dict, cells: int = CACHE_CELLS, cancel=None) -> dict:
    """Build the cache of ``grid`` every ``cells`` grid cells (RenderSettings.cache_cells); a
    no-op when it is built at that spacing. The grid keeps a cache per spacing it was built at
    (a kept grid rendered with another preset switches to that preset's, built once).
    ``defines``: the render program's (the grid's kernel and support layout), so the cached
    sums are the renderer's own. ``cancel()`` is polled after each batch of vertices (the
    viewport's worker: an edit that changes the particles waits for the build to stop):
    Cancelled is raised, the grid keeps the cache it had. Returns the cache's kernel arguments
    (GridParticles.cache_arguments) as it made them current."""
    with grid.cache_building:              # one build or switch of this grid's cache at a time
        _build_or_switch(grid, defines, int(cells), cancel)
        return grid.cache_arguments()


def _build_or_switch(grid: GridParticles, defines: dict, cells: int, cancel=None):
    import pyopencl as cl

    if grid.cache_built and int(grid.cache_dims[3]) == cells:
        return
    if cells in grid.spare_caches:
        grid.use_cache(*grid.spare_caches.pop(cells))
        return
    device = grid.device
    ctx, q, mf = device.context, device.queue, cl.mem_flags
    prog = build_program(device, "cache", defines)        # compiled once per process, not timed
    t0 = time.perf_counter()
    dims = lattice_dims(grid, cells)
    n_cells = int(np.prod(dims[:3].astype(np.int64) - 1))
    n_vertices = int(np.prod(dims[:3].astype(np.int64)))
    cells = cl.Buffer(ctx, mf.READ_WRITE, max(n_cells, 1))
    values = cl.Buffer(ctx, mf.READ_WRITE, 16 * max(n_vertices, 1))
    rest_density = np.ones(MAX_PHASES, np.float32)        # per slot (Renderer.prepare measures it)
    if grid.rest_density is not None:
        measured = np.asarray(grid.rest_density[:MAX_PHASES], np.float32)
        rest_density[:len(measured)] = measured
    rest = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=rest_density)
    try:
        _launch(prog.cache_candidates, device, n_cells, grid_dims=grid.dims, cell_flags=grid.cell_flags,
                cache_dims=dims, out=cells)
        args = dict(grid.particle_values(), cache_cells=cells, cache_dims=dims)
        batch = vertices_per_launch(grid)
        for first in range(0, n_vertices, batch):
            count = min(batch, n_vertices - first)
            _launch(prog.cache_vertices, device, count, **args, first=np.uint32(first), count=np.uint32(count),
                    out=values)
            if cancel is not None:         # waited for, so that nothing runs on buffers given back
                q.finish()
                poll(cancel)
        _launch(prog.cache_confirm, device, n_cells, cache_dims=dims, values=values, rest_density=rest,
                bulk=np.float32(CACHE_BULK), cells=cells)
        q.finish()
    except BaseException:
        cells.release()
        values.release()
        raise
    finally:
        rest.release()
    grid.use_cache(values, cells, dims)
    grid.timings_ms["interior_cache"] = 1e3 * (time.perf_counter() - t0)
