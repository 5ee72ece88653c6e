"""Estimate the SPH kernel support radius from particle positions alone.

Used when a file does not carry a smoothing length (SPlisHSPlasH, DualSPHysics VTK,
GPUSPH, PLY/CSV exports).

Convention (cubic spline / M4 kernel, the most common one in SPH output):

* ``spacing``  = mean distance from a particle to its nearest neighbour (dp),
* ``h``        = ``SPACING_TO_H`` x spacing = **1.3** x spacing (PySPH's common ``hdx = 1.3``;
  values 1.2 - 1.3 are usual; 1.3 gives a few more neighbours, i.e. a smoother density),
* ``support``  = ``SUPPORT_PER_H`` x h = **2 h**  ->  support = **2.6 x spacing**.

(For reference: SPlisHSPlasH uses support = 4 r = 2 dp, DualSPHysics' Wendland kernel has
support 2 h with h = coefh * sqrt(3) * dp; pass your own ``factor`` to match a solver.)

The nearest-neighbour search is numpy only: particles are hashed into a uniform grid
(integer cell keys, one ``argsort``), each query looks at its 27 neighbouring cells through
``searchsorted`` and a vectorised gather; a query whose nearest neighbour lies farther than
one cell is searched again with a doubled cell size, so every distance is exact.  For more
than ``max_queries`` (50 000) particles a fixed random sample of that many is queried
(against *all* particles), which keeps 10^6 - 10^7 particles well under a second or two.

Coincident particles (distance 0) are ignored: a duplicated particle does not shrink the
spacing.  Robustness: the cell size comes from the box between the 0.1 % and 99.9 %
quantiles of each axis (a particle at 1e6 does not make every cell huge); particles whose
distance exceeds 8 x the median distance are *isolated* and left out of the mean (one far
outlier among 50,000 particles does not raise the spacing 1000x); lone droplets nearer than
that still count, so a few per cent of them raise the mean by a few per cent.  The search
stops 5 s (``TIME_LIMIT_S``) after its first pass; queries still open then count as isolated.
"""
from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from ._particles import ParticleDataError

SPACING_TO_H = 1.3
SUPPORT_PER_H = 2.0
SUPPORT_PER_SPACING = SPACING_TO_H * SUPPORT_PER_H   # 2.6


#: smoothing lengths spanning more than this (95th / 5th percentile) are warned about: one
#: support for every particle smooths the dense ones far more than the solver did
WIDE_H_RATIO = 4.0


def warn_wide_h(path, h, support: float, warnings: list, solver: str = "the solver"):
    """A warning when per-particle smoothing lengths ``h`` span more than WIDE_H_RATIO: the
    render's one support radius (2 x mean(h)) smooths the dense regions more than ``solver``."""
    h = np.asarray(h, np.float64).reshape(-1)
    h = h[np.isfinite(h) & (h > 0)]                   # the values the support is the mean of
    if len(h) < 2 or support is None:
        return
    lo, hi = np.percentile(h[::max(1, len(h) // 100_000)], [5, 95])     # a spread: a sample tells it
    if lo > 0 and hi / lo > WIDE_H_RATIO:
        warnings.append(f"{path}: the smoothing lengths span {lo:.3g} to {hi:.3g} (5th-95th percentile); "
                        f"the render uses one support radius, {support:.4g} (2 x mean(h)), for every "
                        f"particle, so dense regions are smoother than in {solver}")


def support_from_h(h) -> float | None:
    """The support radius of smoothing lengths h (one or per particle): SUPPORT_PER_H x the
    mean of the finite, positive values; None when there are none."""
    h = np.asarray(h, dtype=np.float64).reshape(-1)
    h = h[np.isfinite(h) & (h > 0)]
    return SUPPORT_PER_H * float(h.mean()) if len(h) else None

_OFFSETS = np.array([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)],
                    dtype=np.int64)
_PAIR_BUDGET = 2_000_000          # candidate pairs evaluated per chunk
_BRUTE_FORCE_PAIRS = 50_000_000   # queries x particles searched directly instead of by grids
#: the part of the data on each side of each axis left out of the box the cell size comes from
ROBUST_QUANTILE = 1e-3
#: a nearest-neighbour distance above this many times the median is an isolated particle
#: (a far outlier, a lone droplet far from the rest): left out of the mean spacing
ISOLATED_FACTOR = 8.0
#: seconds the search may take; queries still open then count as isolated
TIME_LIMIT_S = 5.0


class Spacing(NamedTuple):
    """A spacing estimate: the mean nearest-neighbour distance of the queried particles that
    are not isolated, how many were queried, how many were isolated (left out) and whether
    the time limit stopped the search."""
    mean: float
    queries: int
    isolated: int
    timed_out: bool


_HALF_WINDOW = 1 << 20            # cells on each side of the centre with keys of their own
_OFFSETS_KEY = (_OFFSETS[:, 0] << 42) + (_OFFSETS[:, 1] << 21) + _OFFSETS[:, 2]


def _grid(pos: np.ndarray, centre: np.ndarray, cell: float):
    """Cell keys of a grid of ``cell`` around ``centre``: 21 bits per axis, so 2^21 cells
    per axis have keys of their own and cells beyond are clipped into the window's border
    layers (clipping never separates two points within one cell of each other, so every
    search below stays exact, and far outliers cannot overflow the keys)."""
    c = np.floor((pos - centre) / cell)
    ci = np.clip(c, 2 - _HALF_WINDOW, _HALF_WINDOW - 2).astype(np.int64) + _HALF_WINDOW
    key = (ci[:, 0] << 42) | (ci[:, 1] << 21) | ci[:, 2]
    order = np.argsort(key, kind="stable")
    return key, order, key[order], _OFFSETS_KEY


def _window_occupancy(pos: np.ndarray, centre: np.ndarray, cell: float) -> float:
    """Occupancy of the cells inside the key window: particles clipped into its border
    layers (far outliers) crowd there whatever the cell, so they do not count."""
    c = np.floor((pos - centre) / cell)
    inside = pos[(np.abs(c) < _HALF_WINDOW - 2).all(axis=1)]
    return _occupancy(_grid(inside, centre, cell)[2]) if len(inside) else 0.0


def _occupancy(skey: np.ndarray) -> float:
    """Mean number of particles in the cell of a particle (sum c^2 / N)."""
    if len(skey) == 0:
        return 0.0
    edges = np.flatnonzero(np.diff(skey)) + 1
    counts = np.diff(np.concatenate(([0], edges, [len(skey)]))).astype(np.float64)
    return float((counts * counts).sum() / len(skey))


def _nearest(pos, q, key, order, skey, offs, occupancy, deadline=None):
    """Distance from each particle index in ``q`` to its nearest non-coincident particle among
    those in the 27 cells around it (inf when there is none, or when ``deadline`` passed)."""
    out = np.full(len(q), np.inf)
    per_query = max(1.0, 27.0 * occupancy)
    step = max(1, int(_PAIR_BUDGET / per_query))
    for s in range(0, len(q), step):
        if deadline is not None and time.perf_counter() > deadline:
            break
        qs = q[s:s + step]
        m = len(qs)
        nk = key[qs][:, None] + offs[None, :]
        start = np.searchsorted(skey, nk, side="left").ravel()
        end = np.searchsorted(skey, nk, side="right").ravel()
        cnt = end - start
        total = int(cnt.sum())
        csum = np.cumsum(cnt)
        within = np.arange(total, dtype=np.int64) - np.repeat(csum - cnt, cnt)
        cand = order[np.repeat(start, cnt) + within]
        per_q = cnt.reshape(m, 27).sum(axis=1)          # >= 1: the particle itself
        owner = np.repeat(np.arange(m), per_q)
        d = pos[cand] - pos[qs][owner]
        d2 = np.einsum("ij,ij->i", d, d)
        d2[d2 == 0.0] = np.inf
        starts = np.concatenate(([0], np.cumsum(per_q)[:-1]))
        out[s:s + m] = np.sqrt(np.minimum.reduceat(d2, starts))
    return out


def _nearest_brute_force(pos, q):
    """Exact nearest non-coincident distances of the particles ``q`` against all."""
    out = np.empty(len(q))
    step = max(1, _PAIR_BUDGET // max(len(pos), 1))
    for s in range(0, len(q), step):
        d = pos[None, :, :] - pos[q[s:s + step], None, :]
        d2 = np.einsum("ijk,ijk->ij", d, d)
        d2[d2 == 0.0] = np.inf
        out[s:s + step] = np.sqrt(d2.min(axis=1))
    return out


def _robust_box(pos: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """The box between the ROBUST_QUANTILE and 1 - ROBUST_QUANTILE quantiles of each axis (of
    a sample of at most 200,000 particles): far outliers do not inflate it."""
    sample = pos if len(pos) <= 200_000 else pos[rng.choice(len(pos), 200_000, replace=False)]
    lo, hi = np.quantile(sample, [ROBUST_QUANTILE, 1.0 - ROBUST_QUANTILE], axis=0)
    return lo, hi


def nearest_neighbour_distances(positions, max_queries: int | None = 50_000, seed: int = 0,
                                time_limit: float | None = TIME_LIMIT_S, source: str = ""):
    """Exact nearest-neighbour distances for all particles, or for a fixed random sample of
    ``max_queries`` of them (``None``: all).  Coincident particles are skipped; a query the
    ``time_limit`` (seconds, None: none) leaves open gets inf."""
    return _search(positions, max_queries, seed, time_limit, source)[0]


def _search(positions, max_queries, seed, time_limit, source):
    """(distances of the queries, whether the time limit stopped the search)."""
    label = f"{source}: " if source else ""
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ParticleDataError(f"{label}positions must be (N, 3), got {pos.shape}")
    n = len(pos)
    if n < 2:
        raise ParticleDataError(f"{label}need at least 2 particles to estimate a spacing, got {n}")
    if not np.isfinite(pos).all():
        raise ParticleDataError(f"{label}{int((~np.isfinite(pos).all(axis=1)).sum())} particles have "
                                "non-finite positions")
    rng = np.random.default_rng(seed)
    span = float((pos.max(axis=0) - pos.min(axis=0)).max())
    if span == 0.0:
        raise ParticleDataError(f"{label}all {n} particles are at the same position")
    lo, hi = _robust_box(pos, rng)
    ext = hi - lo
    robust_span = float(ext.max())
    if robust_span == 0.0:                           # most particles coincide: use the whole box
        lo, hi = pos.min(axis=0), pos.max(axis=0)
        ext, robust_span = hi - lo, span
    centre = 0.5 * (lo + hi)
    flat = ext > robust_span * 1e-9
    ndim = int(flat.sum())
    inside = int(np.count_nonzero(((pos >= lo) & (pos <= hi)).all(axis=1)))
    cell = 1.25 * float(np.prod(ext[flat]) / max(inside, 1)) ** (1.0 / ndim)
    floor = robust_span * 2.0 ** -40                 # coincident particles cannot shrink it forever

    if max_queries is None or n <= max_queries:
        q = np.arange(n)
    else:
        q = np.sort(rng.choice(n, size=int(max_queries), replace=False))

    # shrink the cell while particles crowd (clustered data in a large box), judged on a
    # sample: a cell of c particles holds about c m / n of m sampled ones
    sample = pos if n <= 200_000 else pos[rng.choice(n, 200_000, replace=False)]
    for _ in range(24):
        occ = 1.0 + (_window_occupancy(sample, centre, cell) - 1.0) * n / len(sample)
        if occ <= 16.0 or cell <= floor:
            break
        cell = max(cell * (4.0 / occ) ** (1.0 / ndim), floor)
    key, order, skey, offs = _grid(pos, centre, cell)
    occ = _occupancy(skey)
    # the time limit counts from here: the first grid is always built and searched
    deadline = None if time_limit is None else time.perf_counter() + time_limit

    dist = np.full(len(q), np.inf)
    todo = np.arange(len(q))
    timed_out = False
    while len(todo):
        if len(todo) * n <= _BRUTE_FORCE_PAIRS:        # a few isolated particles: search directly
            dist[todo] = _nearest_brute_force(pos, q[todo])
            break
        d = _nearest(pos, q[todo], key, order, skey, offs, occ, deadline if len(todo) < len(q) else None)
        ok = d <= cell
        dist[todo[ok]] = d[ok]
        if cell >= 2.0 * span:                       # 27 cells hold every particle
            dist[todo[~ok]] = d[~ok]
            break
        todo = todo[~ok]
        if len(todo) and deadline is not None and time.perf_counter() > deadline:
            timed_out = True                         # the rest stay inf: isolated
            break
        if len(todo):
            cell *= 2.0
            key, order, skey, offs = _grid(pos, centre, cell)
            occ = _occupancy(skey)
    return dist, timed_out


def spacing_estimate(positions, max_queries: int | None = 50_000, seed: int = 0,
                     time_limit: float | None = TIME_LIMIT_S, source: str = "") -> Spacing:
    """The mean nearest-neighbour distance of (a sample of) the particles, isolated ones left
    out: those whose distance exceeds ISOLATED_FACTOR x the median (the median is not moved
    by a few far outliers, the mean of the rest is the spacing of the bulk)."""
    d, timed_out = _search(positions, max_queries, seed, time_limit, source)
    finite = d[np.isfinite(d)]
    if len(finite) == 0:
        raise ParticleDataError(f"{source + ': ' if source else ''}no two distinct particle positions")
    kept = finite[finite <= ISOLATED_FACTOR * np.median(finite)]
    return Spacing(float(kept.mean()), len(d), len(d) - len(kept), timed_out)


def mean_spacing(positions, max_queries: int | None = 50_000, seed: int = 0, source: str = "") -> float:
    """Mean nearest-neighbour distance of the particles that are not isolated (module docstring)."""
    return spacing_estimate(positions, max_queries=max_queries, seed=seed, source=source).mean


def estimate_support_radius(positions, factor: float = SUPPORT_PER_SPACING,
                            max_queries: int | None = 50_000, source: str = "") -> float:
    """Kernel support radius = ``factor`` x mean nearest-neighbour spacing.

    The default factor 2.6 is the cubic spline's support 2 h with h = 1.3 x spacing.
    Raises ParticleDataError for fewer than two distinct, finite positions.
    """
    return float(factor) * mean_spacing(positions, max_queries=max_queries, source=source)


#: a support radius may be at most this many times the diagonal of the data's bounding box:
#: the estimate from the spacing of two particles is 2.6 x their distance, while a support
#: that reaches far beyond the data makes every particle a neighbour of every other (the
#: grid collapses to one cell) and is a unit or typing slip
MAX_SUPPORT_PER_EXTENT = 4.0
#: the largest extent plus support the renderer's single-precision arithmetic takes: it
#: squares distances up to the support and spans of the box, and float32 squares overflow
#: at 1.8e19
MAX_SPAN = 1e18


class UnusableSupport(ParticleDataError):
    """The support radius (or the data's extent) makes no sense for a render: not the lack of
    particles an emitter's first frames have, which an importer may skip past."""


def check_support(positions, support, source: str = "", said: str = "") -> None:
    """Refuse (UnusableSupport naming ``source``) a support radius that is not a positive
    finite number, that is not small against the data's extent (``MAX_SUPPORT_PER_EXTENT``),
    or data whose extent and support overflow the renderer's float32 distances
    (``MAX_SPAN``). ``said``: where the support came from ("given", "from file: ...")."""
    where = f"{source}: " if source else ""
    origin = f" ({said})" if said else ""
    advice = ("give a smaller Support Radius in the import options" if said == "given" else
              "give the Support Radius in the import options")
    if not (np.isfinite(support) and support > 0):
        raise UnusableSupport(f"{where}support radius {support!r}{origin} is not a positive finite number: "
                                f"{advice}")
    pos = np.asarray(positions)
    if len(pos) == 0:
        return
    lo, hi = pos.min(axis=0).astype(np.float64), pos.max(axis=0).astype(np.float64)
    extent = float(np.linalg.norm(hi - lo))
    reach = float(np.abs(np.r_[lo, hi]).max())
    if not np.isfinite(extent) or max(extent, reach) > MAX_SPAN:
        raise UnusableSupport(
            f"{where}the particles reach {reach:.3g} and span {extent:.3g}: beyond {MAX_SPAN:.0e}, where the "
            "renderer's single-precision distances overflow; convert the data to a smaller unit")
    if support > MAX_SUPPORT_PER_EXTENT * extent and (extent > 0 or support > MAX_SPAN):
        raise UnusableSupport(
            f"{where}support radius {support:.3g}{origin} is not small against the data's extent "
            f"{extent:.3g} (its bounding box diagonal; at most {MAX_SUPPORT_PER_EXTENT:g} x that): {advice}")
