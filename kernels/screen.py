"""Adaptive screen sampling: trace rays on a coarse lattice of pixels, and more only where the
image varies (after Hochstetter, Orthmann and Kolb, "Adaptive Sampling for On-The-Fly Ray
Casting of Particle-based Fluids", HPG 2016: the lateral half of their idea, in our own form).

A pass traces the pixels of a lattice of ``stride`` pixels (plus the region's first and last
rows and columns). Each block between four traced corners whose display levels
(``display_levels``) differ by at most ``tolerance`` is filled by bilinear interpolation of
the corners; any other block is split at its middle and its five new corners traced. Where the
block's own interpolation foretold those within the tolerance (``_predicted``), it is a
gradient at its scale and its halves are filled from their corners; otherwise each half is
treated like the block, and so on down to single pixels. The second test spares the ramps
that exceed the tolerance across a block (a soft free surface, an opacity ramp, a lit
gradient) their descent to single pixels, so a lower tolerance keeps edges sharp for fewer
rays than the corner test alone. A block whose corners lie on one side of a straight edge of a
piecewise-constant image lies wholly on that side, so such images are rebuilt exactly where
their steps exceed twice the tolerance (a block the edge crosses has a side whose ends differ
by the step, and the interpolation misses that side's midpoint by half of it); smooth gradients
are rebuilt to within the tolerance. What the corners do not see is lost: a feature narrower
than the lattice that falls between four agreeing corners (a droplet) is interpolated over, and
a step of up to twice the tolerance may be smoothed. That is the approximation, an explicit setting
(RenderSettings.screen_tolerance, 0 = every pixel traced) whose error bench_presets.py
measures.

Only a render's first pass samples adaptively (``pass_tolerance``): the passes after it trace
every pixel, so a render of many passes converges to the traced image. ``lattice_offset``
shifts the lattice with the seed (and the pass), so renders of other seeds interpolate other
blocks. A pixel's value depends
only on (pixel, pass, seed), never on the list it is traced in, and a tile works on the whole
blocks that touch it: the image does not depend on the tiling.

Pure NumPy: ``refine`` gets a ``trace(indices) -> (display, payload)`` callback, which may
instead return a function that waits for them (a launch still running on the device): refine
fills the blocks already decided meanwhile; or, given a ``fill`` callback (the renderer's, on
the device), hands it every decided block of the tile once, whose pixels must be these fills'.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Callable

import numpy as np

# Lattice strides the setting allows (powers of two, so the passes' offsets tile the lattice).
SCREEN_STRIDES = (2, 4, 8)


def _bayer(n: int) -> np.ndarray:
    """n x n ordered-dither matrix (n a power of two): the order in which passes visit the
    offsets, each new offset far from the ones before."""
    m = np.zeros((1, 1), np.int64)
    while m.shape[0] < n:
        m = np.block([[4 * m, 4 * m + 2], [4 * m + 3, 4 * m + 1]])
    return m


def display_levels(rgb: np.ndarray, transmittance: np.ndarray) -> np.ndarray:
    """What the tolerance compares, in 0-255 display levels: the colour as shown (over the
    background, or premultiplied with a transparent film), sRGB-encoded so that the finer steps
    of dark tones count, and above 1 another 255 levels per doubling (a highlight of 8 beside
    one of 1.5 is no smooth block: the view transform, the compositor and the mean of passes
    see the difference, though both display as white); and the opacity 1 - T, linear, with
    either film, so an edge of the data against a background of its own colour still splits
    its blocks."""
    c = np.maximum(rgb, 0.0)
    low = np.minimum(c, 1.0)
    srgb = np.where(low <= 0.0031308, 12.92 * low, 1.055 * np.power(low, 1 / 2.4) - 0.055)
    srgb = srgb + np.log2(np.maximum(c, 1.0))
    opacity = np.clip(1.0 - transmittance, 0.0, 1.0)[..., None]
    return (255.0 * np.concatenate([srgb, opacity], axis=-1)).astype(np.float32)


# display_levels looked up (display_planes): a table of its own values at the squares of
# evenly spaced points up to LEVELS_TABLE_TOP times white, so the steep sRGB toe is finely
# sampled; between two entries it is within 0.1 level
LEVELS_TABLE_TOP = 256.0
LEVELS_TABLE_SIZE = 1 << 16


@lru_cache(maxsize=1)
def _levels_table() -> np.ndarray:
    root = np.linspace(0.0, np.sqrt(LEVELS_TABLE_TOP), LEVELS_TABLE_SIZE)
    colour = np.repeat((root * root)[:, None], 3, axis=1).astype(np.float32)
    return display_levels(colour, np.ones(LEVELS_TABLE_SIZE, np.float32))[:, 0].copy()


def display_planes(rgb: np.ndarray, transmittance: np.ndarray) -> np.ndarray:
    """display_levels of a whole image as (4, ...) channel planes, the colour's looked up in a
    table of display_levels (LEVELS_TABLE_*: within 0.1 level, values beyond its top taken
    at it): a third of the time of the power function on every channel."""
    table = _levels_table()
    scale = (LEVELS_TABLE_SIZE - 1) / np.sqrt(LEVELS_TABLE_TOP)
    planes = np.empty((4,) + rgb.shape[:-1], np.float32)
    for k in range(3):
        root = np.sqrt(np.clip(rgb[..., k], 0.0, LEVELS_TABLE_TOP))
        root *= scale
        root += 0.5
        np.take(table, root.astype(np.int32), out=planes[k])
    opacity = np.clip(1.0 - transmittance, 0.0, 1.0)
    np.multiply(opacity, 255.0, out=planes[3])
    return planes


def pass_tolerance(tolerance: float, pass_index: int) -> float:
    """The tolerance of pass ``pass_index`` (0 first): the setting's for the first pass, 0 (every
    pixel traced) for the others. A render's first pass is its preview (the viewport's first
    frame, a one-sample animation); the mean of many passes would keep the interpolation's
    error, which averaging does not remove, and at a tolerance shrinking with the passes it
    would pay the lists' host work for nearly every pixel (the Blender demo, Quality x16: 4.0 s
    at the tolerance / sqrt(pass), 2.9 s tracing every pixel)."""
    return float(tolerance) if int(pass_index) == 0 else 0.0


def lattice_offset(stride: int, pass_index: int, seed: int) -> tuple[int, int]:
    """(ox, oy) of the lattice for this pass: every offset once in ``stride``^2 passes."""
    k = (int(pass_index) + int(seed)) % (stride * stride)
    oy, ox = np.argwhere(_bayer(stride) == k)[0]
    return int(ox), int(oy)


def lattice_lines(size: int, stride: int, offset: int) -> np.ndarray:
    """Lattice coordinates along one axis of a region ``size`` pixels long: offset + k stride,
    and the region's first and last pixel (so every pixel lies in a block)."""
    lines = set(range(offset % stride, size, stride)) | {0, size - 1}
    return np.array(sorted(lines), np.int64)


def _window(lines: np.ndarray, start: int, stop: int) -> tuple[int, int]:
    """The lattice lines around the blocks that own pixels start..stop-1 (see _fill): the last
    at or before start, the first after stop - 1 (the last line, where none is)."""
    lo = lines[np.searchsorted(lines, start, "right") - 1]
    hi = lines[min(np.searchsorted(lines, stop - 1, "right"), len(lines) - 1)]
    return int(lo), int(hi)


Traced = tuple[np.ndarray, np.ndarray]                  # (display, payload) of traced pixels


def refine(trace: Callable[[np.ndarray], Traced | Callable[[], Traced]], region_w: int, region_h: int,
           tile: tuple[int, int, int, int], stride: int, offset: tuple[int, int], tolerance: float,
           fill: Callable | None = None):
    """Adaptive sampling of the pixels ``tile`` = (x, y, w, h) of a region_w x region_h region.

    ``trace(indices)`` traces the region pixels ``y * region_w + x`` (int64, unique) and returns
    (display (n, C) values the tolerance compares, payload (n, P) float values to fill in), or a
    function of no arguments that waits for them and returns them.
    ``fill(payload, blocks, last)``, where given, fills the window's pixels from its traced
    ``payload`` (wh, ww, P) once every block is decided (blocks (n, 4) int32 (y0, y1, x0, x1)
    rows, all levels'; last: the region's last row and column in the window) and returns
    (values (wh, ww, P), filled (wh, ww) bool), the values of ``fill_blocks``' NumPy fills bit
    for bit (the renderer's fills on the device, one launch per tile instead of the host's
    per-size NumPy calls at every level).
    Returns (payload (h, w, P) of the tile, traced (h, w) bool: the pixels traced, the others
    interpolated, number of pixels traced (the window around the tile included))."""
    tx, ty, tw, th = tile
    xs, ys = lattice_lines(region_w, stride, offset[0]), lattice_lines(region_h, stride, offset[1])
    wx0, wx1 = _window(xs, tx, tx + tw)
    wy0, wy1 = _window(ys, ty, ty + th)
    ww, wh = wx1 - wx0 + 1, wy1 - wy0 + 1
    xs = xs[(xs >= wx0) & (xs <= wx1)] - wx0
    ys = ys[(ys >= wy0) & (ys <= wy1)] - wy0

    last = (region_h - 1 - wy0, region_w - 1 - wx0)     # the region's last row and column
    traced = np.zeros((wh, ww), bool)
    filled = np.zeros((wh, ww), bool) if fill is None else None
    display = payload = out = None                      # traced values; the pixels' values
    n_traced = 0

    def trace_points(py: np.ndarray, px: np.ndarray) -> Callable[[], None]:
        """Start tracing the corners (py, px) not traced yet; the function returned stores
        their values once they are there."""
        wanted = np.zeros(wh * ww, bool)               # a mask, not np.unique: no sort, same order
        wanted[py * ww + px] = True
        local = np.flatnonzero(wanted & ~traced.ravel())
        if not len(local):
            return lambda: None
        ly, lx = np.divmod(local, ww)
        result = trace((ly + wy0) * region_w + (lx + wx0))

        def store():
            nonlocal display, payload, out, n_traced
            d, p = result() if callable(result) else result
            if display is None:
                display = np.zeros((wh, ww, d.shape[1]), np.float32)
                payload = np.zeros((wh, ww, p.shape[1]), np.float32)
                out = np.zeros_like(payload) if fill is None else None
            display.reshape(-1, d.shape[1])[local] = d        # flat indices: one per pixel
            payload.reshape(-1, p.shape[1])[local] = p
            traced.reshape(-1)[local] = True
            n_traced += len(local)
        return store

    # level 0: the blocks between consecutive lattice lines (a line, where the region is one
    # pixel high or wide)
    iy = (ys[:-1], ys[1:]) if len(ys) > 1 else (ys, ys)
    ix = (xs[:-1], xs[1:]) if len(xs) > 1 else (xs, xs)
    y0, x0 = (a.ravel() for a in np.meshgrid(iy[0], ix[0], indexing="ij"))
    y1, x1 = (a.ravel() for a in np.meshgrid(iy[1], ix[1], indexing="ij"))
    trace_points(np.concatenate([y0, y0, y1, y1]), np.concatenate([x0, x1, x0, x1]))()

    decided = []                                        # the blocks done, for ``fill``

    def finish(blocks):
        if fill is None:
            _fill(out, payload, filled, *blocks, last)
        else:
            decided.append(np.stack(blocks, axis=1))

    while len(y0):
        flat = display.reshape(-1, display.shape[2])
        corners = np.stack([flat[y0 * ww + x0], flat[y0 * ww + x1], flat[y1 * ww + x0], flat[y1 * ww + x1]])
        spread = (corners.max(axis=0) - corners.min(axis=0)).max(axis=1)
        leaf = (y1 - y0 <= 1) & (x1 - x0 <= 1)         # every pixel of it is a corner
        done = leaf | (spread <= tolerance)
        split = ~done
        parents = (y0[split], y1[split], x0[split], x1[split])
        *children, parent = _split(*parents)
        # the split blocks' new corners are traced while the finished blocks are filled: those
        # read only their own corners, all traced before, none of them a new corner
        store = trace_points(np.concatenate([children[0], children[0], children[1], children[1]]),
                             np.concatenate([children[2], children[3], children[2], children[3]]))
        finish((y0[done], y1[done], x0[done], x1[done]))
        store()
        # a parent whose own interpolation foretold its new corners is smooth at its scale:
        # its halves are filled from their corners (all traced now), the others go on
        smooth = _predicted(flat, ww, corners[:, split], *parents, tolerance)[parent]
        if smooth.any():
            finish(tuple(a[smooth] for a in children))
        y0, y1, x0, x1 = (a[~smooth] for a in children)
    if fill is not None:
        out, filled = fill(payload, np.concatenate(decided).astype(np.int32), last)

    sy, sx = slice(ty - wy0, ty - wy0 + th), slice(tx - wx0, tx - wx0 + tw)
    assert filled[sy, sx].all(), "adaptive screen sampling left pixels without a value"
    return out[sy, sx], traced[sy, sx], n_traced


def _predicted(flat: np.ndarray, width: int, corners: np.ndarray, y0, y1, x0, x1, tolerance: float) -> np.ndarray:
    """Whether the bilinear interpolation of each block's ``corners`` (4, n, C: (y0, x0), (y0,
    x1), (y1, x0), (y1, x1)) foretells its five new corners (_split's midpoints, traced, their
    display levels in ``flat``, a window ``width`` pixels wide) within ``tolerance`` in every
    channel: the block is a gradient, not an edge or a feature, down to its halves' size."""
    ym, xm = _midlines(y0, y1, x0, x1)
    fy = ((ym - y0) / np.maximum(y1 - y0, 1)).astype(np.float32)[:, None]
    fx = ((xm - x0) / np.maximum(x1 - x0, 1)).astype(np.float32)[:, None]
    c00, c01, c10, c11 = corners
    bottom, top = c00 + fx * (c01 - c00), c10 + fx * (c11 - c10)         # along x at y0, y1
    left, right = c00 + fy * (c10 - c00), c01 + fy * (c11 - c01)         # along y at x0, x1
    centre = bottom + fy * (top - bottom)
    worst = np.zeros(len(y0), np.float32)
    for (py, px), guess in (((y0, xm), bottom), ((y1, xm), top), ((ym, x0), left), ((ym, x1), right),
                            ((ym, xm), centre)):
        worst = np.maximum(worst, np.abs(flat[py * width + px] - guess).max(axis=1))
    return worst <= tolerance


def _midlines(y0, y1, x0, x1):
    """Where each block is split: the middle row and column of a side longer than one pixel,
    else the side's far end (y1 or x1: no split along it)."""
    return (np.where(y1 - y0 > 1, (y0 + y1) // 2, y1), np.where(x1 - x0 > 1, (x0 + x1) // 2, x1))


def _split(y0, y1, x0, x1):
    """The halves of each block along each side longer than one pixel (two or four blocks):
    (y0, y1, x0, x1, the index of each half's block)."""
    split_y, split_x = y1 - y0 > 1, x1 - x0 > 1
    ym, xm = _midlines(y0, y1, x0, x1)
    block = np.arange(len(y0))
    parts = ((y0, ym, x0, xm, block, np.ones_like(split_y)), (y0, ym, xm, x1, block, split_x),
             (ym, y1, x0, xm, block, split_y), (ym, y1, xm, x1, block, split_y & split_x))
    keep = np.concatenate([p[5] for p in parts])
    return tuple(np.concatenate([p[k] for p in parts])[keep] for k in range(5))


def _fill(out, payload, filled, y0, y1, x0, x1, last):
    """Bilinear interpolation of each block's four traced corners into the pixels it owns,
    blocks of one size at a time (a handful of sizes: the lattice's and its halves). A block
    owns its pixels up to, not including, its top row and right column (those of the region's
    last row and column excepted), so every pixel has one owner, which any tile around the
    pixel sees: a pixel's value never depends on the tile, nor on whether a neighbouring
    block's split traced it. At a corner the weights are exactly 0 and 1: the traced value."""
    h, w = y1 - y0, x1 - x0
    # the window's pixels, and their flat indices (y * width + x): one index per pixel, where
    # a pair of broadcast row and column indices costs more per element
    width, channels = out.shape[1], out.shape[2]
    flat_out, flat_filled, flat_payload = out.reshape(-1, channels), filled.reshape(-1), payload.reshape(-1, channels)
    # the blocks of each size, in size order, from one stable sort (each block's index ascending
    # within its size): a handful of NumPy calls per size, not a scan of every block per size
    size = h * (int(w.max(initial=0)) + 1) + w
    order = np.argsort(size, kind="stable")
    starts = np.flatnonzero(np.diff(size[order], prepend=-1))
    for k in np.split(order, starts[1:]) if len(order) else ():
        bh, bw = int(h[k[0]]), int(w[k[0]])
        ny, nx = max(bh, 1), max(bw, 1)            # owned rows and columns (a side of 0: its one)
        fy, gy = _weights(bh)                      # fy and 1 - fy, (1, bh + 1, 1)
        fx, gx = _weights(bw)
        first = y0[k] * width + x0[k]                                # each block's bottom left pixel
        c00, c01, c10, c11 = (flat_payload[first + d] for d in (0, bw, bh * width, bh * width + bw))
        # along x on the bottom and top rows, then along y, element by element (no BLAS, whose
        # sums may round differently for another number of blocks: a tile's pixels equal the
        # frame's bit for bit); weights 0 and 1 at the corners give the traced values
        bottom = gx * c00[:, None] + fx * c01[:, None]                                # (n, bw+1, P)
        top = gx * c10[:, None] + fx * c11[:, None]
        value = gy[:, :ny, :, None] * bottom[:, None, :nx]
        value += fy[:, :ny, :, None] * top[:, None, :nx]
        # every block owns its pixels short of its top row and right column ...
        _put(flat_out, flat_filled, (first[:, None] + _block_pixels(ny, nx, width)[None, :]).reshape(-1),
             value.reshape(-1, channels))
        # ... and those on the region's last row or column, that row or column too
        t = np.flatnonzero(y1[k] == last[0]) if bh > 0 else np.zeros(0, np.int64)
        r = np.flatnonzero(x1[k] == last[1]) if bw > 0 else np.zeros(0, np.int64)
        if not len(t) and not len(r):               # most blocks: inside the region
            continue
        cr = np.intersect1d(t, r)
        right = gy[:, :ny] * c01[r][:, None] + fy[:, :ny] * c11[r][:, None]              # (n, ny, P)
        _put(flat_out, flat_filled, (first[t, None] + bh * width + np.arange(nx)[None, :]).reshape(-1),
             top[t][:, :nx].reshape(-1, channels))
        _put(flat_out, flat_filled, (first[r, None] + bw + np.arange(ny)[None, :] * width).reshape(-1),
             right.reshape(-1, channels))
        _put(flat_out, flat_filled, first[cr] + bh * width + bw, c11[cr])


def fill_blocks(payload: np.ndarray, blocks: np.ndarray, last: tuple[int, int]):
    """The NumPy fills of ``refine``'s ``fill``: (values, filled) of a window's ``payload``
    from its decided blocks (n, 4) (y0, y1, x0, x1) (what a device fill must equal)."""
    out = np.zeros_like(payload)
    filled = np.zeros(payload.shape[:2], bool)
    _fill(out, payload, filled, *(blocks[:, k].astype(np.int64) for k in range(4)), last)
    return out, filled


def side_weights(max_side: int) -> np.ndarray:
    """The fills' weights f = i / side (_weights) of every side 0..max_side, as a table
    (max_side + 1, max_side + 1) float32: row side, column i (0 past the side)."""
    table = np.zeros((max_side + 1, max_side + 1), np.float32)
    for side in range(max_side + 1):
        table[side, :side + 1] = _weights(side)[0].ravel()
    return table


@lru_cache(maxsize=None)
def _weights(side: int):
    """Interpolation weights along a block side of ``side`` pixels: f = i / side (float64
    division, then float32; one pixel for a side of 0) and 1 - f (in float32), each (1, side + 1,
    1), read only (cached: every fill of a pass uses the same few sides)."""
    f = (np.arange(side + 1) / max(side, 1)).astype(np.float32)[None, :, None]
    g = 1 - f
    f.flags.writeable = g.flags.writeable = False
    return f, g


@lru_cache(maxsize=64)
def _block_pixels(ny: int, nx: int, width: int) -> np.ndarray:
    """Flat offsets of a block's ny x nx owned pixels from its first, in a window ``width``
    pixels wide (read only, cached)."""
    block = (np.arange(ny)[:, None] * width + np.arange(nx)[None, :]).reshape(-1)
    block.flags.writeable = False
    return block


def _put(flat_out, flat_filled, pixels, value):
    """Pixels (flat indices) of the window get their values and are marked filled."""
    flat_out[pixels] = value
    flat_filled[pixels] = True
