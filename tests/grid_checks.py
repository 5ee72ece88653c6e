"""What every grid must satisfy, checked on the host from its downloaded arrays (tests)."""
from __future__ import annotations

import numpy as np

from kernels.constants import SLICE_BITS, SLICE_MASK, SLICED_CELL_MAX, X_SLICES

# Host and device round the position in cells differently near a slice boundary: a particle
# this close to one (in slices) may sit on either side.
BOUNDARY = 1e-3


def check_cells(grid, positions):
    """Every cell one block of particles, each in its cell; within a cell ordered by x-slice,
    then by original index (deterministic: the order atomics were served in does not show);
    the row index (cell_rows) counts each cell's particles in the slices below and above each
    slice. Returns the per-cell counts."""
    host = grid.download()
    counts, starts, order = host["cell_count"], host["cell_start"], host["sorted_index"]
    inside = int(counts.sum())
    assert inside + grid.outside == len(positions)
    assert np.array_equal(starts, np.concatenate([[0], np.cumsum(counts)]))
    assert np.array_equal(np.sort(order), np.arange(len(positions)))
    u = (positions[order[:inside]] - grid.origin[:3]) / grid.origin[3]
    c = np.floor(u).astype(np.int64)
    lin = (c[:, 2] * grid.dims[1] + c[:, 1]) * grid.dims[0] + c[:, 0]
    cell_of_slot = np.repeat(np.arange(grid.n_cells), counts)
    assert np.array_equal(lin, cell_of_slot)
    s = (u[:, 0] - c[:, 0]) * X_SLICES
    slice_of = np.clip(np.floor(s), 0, X_SLICES - 1).astype(np.int64)
    near = np.abs(s - np.round(s)) < BOUNDARY
    same_cell = cell_of_slot[1:] == cell_of_slot[:-1]
    ds, di = np.diff(slice_of), np.diff(order[:inside].astype(np.int64))
    sure = same_cell & ~near[1:] & ~near[:-1]
    assert np.all(((ds > 0) | ((ds == 0) & (di > 0)))[sure])
    rows = host["cell_rows"].astype(np.int64)
    assert np.array_equal(rows[:-1, 1], counts) and rows[-1, 1] == 0
    nibble = lambda packed, k: (packed >> (SLICE_BITS * k)) & SLICE_MASK
    below = np.stack([nibble(rows[:-1, 2], k) for k in range(X_SLICES)], 1)    # in slices < s
    above = np.stack([nibble(rows[1:, 3], k) for k in range(X_SLICES)], 1)     # in slices > s
    expect = np.zeros((grid.n_cells, X_SLICES), np.int64)
    for k in range(X_SLICES):
        expect[:, k] = np.bincount(cell_of_slot, weights=slice_of < k, minlength=grid.n_cells)
    dense = counts > SLICED_CELL_MAX
    assert not below[dense].any() and not above[dense].any()            # read whole
    unsure = np.bincount(cell_of_slot, weights=near, minlength=grid.n_cells) > 0
    ok = ~dense & ~unsure
    assert np.array_equal(below[ok], expect[ok])
    assert np.array_equal(above[ok][:, :-1], counts[ok, None] - expect[ok][:, 1:])
    assert not above[:, -1].any()
    return counts
