"""What a file's densities say about its kernel support and particle masses.

Solvers that compute density by summation (SPlisHSPlasH, PySPH's SummationDensity, most
H5Part codes) write rho_i = sum_j m_j W(|x_i - x_j|, s) with their own support s and masses
that are constant per fluid. Given the positions and densities, the support that reproduces
them is found by fitting, per phase k, rho_i = M_k n_i(s) with n_i(s) = sum_j w_j W(r_ij, s)
(w_j = the file's mass, or 1 when the file has none): for each candidate s the factor M_k is
the median of rho_i / n_i(s), the misfit the median of |log(M_k n_i(s) / rho_i)| over a
sample of particles (medians: particles near walls whose density counts boundary samples
that are not in the file, and particles just emitted, do not move the fit). The best s is
refined by a parabola through the misfit in log s.

The fit is accepted only when it explains the densities (misfit below ``MAX_MISFIT``) with a
clear minimum (the misfit 20% away is ``SHARPNESS`` times larger): densities integrated by
the continuity equation (DualSPHysics) do not fall at free surfaces and leave the misfit flat,
and then the caller falls back to a spacing rule.

The *particle volume* V makes per-phase masses m = V rho0_k (rho0_k the phase's rest density:
the solver's when the caller knows it, else the phase's median density) reproduce the densities: V = median of rho_i / (rho0_k n_i(s)) over the denser half
of the sample (the bulk). Kernel: the cubic spline (M4) the renderer uses, normalised in 3D;
the fit only needs its shape.

Everything is numpy: a uniform grid of cells one search radius wide, sorted keys and
``searchsorted`` over the 27 cells around each sampled particle.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SAMPLE = 1000                 # particles whose sums are fitted
CANDIDATES = np.geomspace(1.4, 5.5, 41)      # support per mean spacing
MAX_MISFIT = 0.01
SHARPNESS = 3.0
_PAIR_CHUNK = 4_000_000


def cubic_spline(r, support):
    """Monaghan's M4 spline with support ``support`` (= 2h), 3D normalisation."""
    q = np.asarray(r, np.float64) * (1.0 / support)
    outer = np.maximum(1.0 - q, 0.0)
    inner = np.maximum(0.5 - q, 0.0)          # 6q^3 - 6q^2 + 1 = 2(1-q)^3 - 8(1/2-q)^3
    return (8.0 / (np.pi * support ** 3)) * (2.0 * outer * outer * outer - 8.0 * inner * inner * inner)


def neighbour_pairs(positions, queries, radius):
    """(query index into ``queries``, particle index, distance) of every particle within
    ``radius`` of each query point (the query particle itself included, at distance 0)."""
    pos = np.asarray(positions, np.float64)
    lo = pos.min(axis=0)
    cells = np.floor((pos - lo) / radius).astype(np.int64) + 1
    dims = cells.max(axis=0) + 2
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    offsets = np.array([(a * dims[1] + b) * dims[2] + c for a in (-1, 0, 1) for b in (-1, 0, 1)
                        for c in (-1, 0, 1)], np.int64)
    q = np.asarray(queries)
    owners, others, dists = [], [], []
    per_query = max(1, len(pos) * 27 // max(1, int(np.prod(dims))))
    step = max(1, _PAIR_CHUNK // per_query)
    for s in range(0, len(q), step):
        chunk = q[s:s + step]
        near = keys[chunk][:, None] + offsets[None, :]
        start = np.searchsorted(sorted_keys, near, side="left").ravel()
        count = np.searchsorted(sorted_keys, near, side="right").ravel() - start
        owner = np.repeat(np.repeat(np.arange(len(chunk)), 27), count)
        first = np.repeat(start - np.concatenate(([0], np.cumsum(count)[:-1])), count)
        candidate = order[np.arange(int(count.sum())) + first]
        d = np.linalg.norm(pos[candidate] - pos[chunk][owner], axis=1)
        keep = d < radius
        owners.append(owner[keep] + s)
        others.append(candidate[keep])
        dists.append(d[keep])
    return np.concatenate(owners), np.concatenate(others), np.concatenate(dists)


@dataclass
class DensityFit:
    support: float | None       # None when the densities do not determine it
    volume: float | None        # particle volume at that support
    misfit: float               # median |log| misfit at the best support
    sharpness: float            # misfit 20% away / misfit at the best support


class _Sums:
    """Kernel sums n_i(s) at a sample of particles, for any support up to ``radius``."""

    def __init__(self, positions, density, phases, masses, radius, seed=0, rest=None):
        density = np.asarray(density, np.float64).reshape(-1)
        valid = np.flatnonzero(np.isfinite(density) & (density > 0))
        rng = np.random.default_rng(seed)
        self.queries = np.sort(rng.choice(valid, min(SAMPLE, len(valid)), replace=False))
        owner, other, dist = neighbour_pairs(positions, self.queries, radius)
        by_distance = np.argsort(dist, kind="stable")       # a support's pairs are a prefix
        self.owner, other, self.dist = owner[by_distance], other[by_distance], dist[by_distance]
        w = np.ones(len(density)) if masses is None else np.asarray(masses, np.float64).reshape(-1)
        good = np.isfinite(w) & (w > 0)
        w = np.where(good, w, np.median(w[good]) if good.any() else 1.0)
        self.weight = w[other]
        self.rho = density[self.queries]
        phases = np.zeros(len(density), np.int64) if phases is None else np.asarray(phases).reshape(-1)
        self.phase = phases[self.queries]
        self.rest = np.empty(len(self.queries))
        for k in np.unique(self.phase):
            sel = phases == k
            ok = sel & np.isfinite(density) & (density > 0)
            known = (rest or {}).get(int(k), 0.0)
            self.rest[self.phase == k] = known if known > 0 else np.median(density[ok])

    def n(self, support):
        inside = np.searchsorted(self.dist, support)
        w = self.weight[:inside] * cubic_spline(self.dist[:inside], support)
        return np.bincount(self.owner[:inside], w, minlength=len(self.queries))

    def misfit(self, support) -> float:
        n = self.n(support)
        ratio = self.rho / n
        fitted = np.empty_like(ratio)
        for k in np.unique(self.phase):
            sel = self.phase == k
            fitted[sel] = np.median(ratio[sel]) * n[sel]
        return float(np.median(np.abs(np.log(fitted / self.rho))))

    def volume(self, support) -> float:
        n = self.n(support)
        bulk = n >= np.median(n)
        return float(np.median(self.rho[bulk] / (self.rest[bulk] * n[bulk])))


def _parabola_minimum(x, y, k) -> float:
    """The minimum of the parabola through points k-1, k, k+1 (x[k] at the ends)."""
    if k == 0 or k == len(x) - 1:
        return float(x[k])
    (x0, x1, x2), (y0, y1, y2) = x[k - 1:k + 2], y[k - 1:k + 2]
    denom = (x0 - x1) * (x0 - x2) * (x1 - x2)
    a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / denom
    b = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / denom
    return float(x[k]) if a <= 0 else float(np.clip(-b / (2 * a), x0, x2))


def fit_support(positions, density, spacing, phases=None, masses=None, rest=None) -> DensityFit:
    """The support (and particle volume) that reproduce the file's densities, or support None
    when they do not determine one (module docstring). ``spacing``: mean particle spacing;
    ``rest``: {phase value: rest density} the volume is relative to (else the medians)."""
    sums = _Sums(positions, density, phases, masses, CANDIDATES[-1] * spacing * 1.21, rest=rest)
    if len(sums.queries) < 50:
        return DensityFit(None, None, float("inf"), 0.0)
    supports = CANDIDATES * spacing
    misfits = np.array([sums.misfit(s) for s in supports])
    k = int(np.argmin(misfits))
    best = float(np.exp(_parabola_minimum(np.log(supports), misfits, k)))
    misfit = sums.misfit(best)
    away = min(sums.misfit(best * 1.2), sums.misfit(best / 1.2))
    sharpness = away / max(misfit, 1e-12)
    inside = 0 < k < len(supports) - 1
    if not (inside and misfit < MAX_MISFIT and sharpness > SHARPNESS):
        return DensityFit(None, None, misfit, sharpness)
    return DensityFit(best, sums.volume(best), misfit, sharpness)


def particle_volume(positions, density, support, phases=None, rest=None) -> float | None:
    """V such that masses V x the phase's rest density (``rest``: {phase value: density}, else
    its median density) reproduce the bulk densities at kernel support ``support``; None
    without valid densities."""
    density = np.asarray(density, np.float64).reshape(-1)
    if not (np.isfinite(density) & (density > 0)).any() or not support > 0:
        return None
    sums = _Sums(positions, density, phases, None, support * 1.01, rest=rest)
    return sums.volume(support)
