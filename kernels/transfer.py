"""Pre-integrated transfer functions (Engel, Kraus, Ertl 2001) for homogeneous ray segments.

For each phase with a transfer function, a PI_SIZE x PI_SIZE table over the normalised
attribute at the front and back of a segment holds the segment's premultiplied colour and
opacity, integrated finely for the fixed step length at the phase's rest density, with the
attribute varying linearly along the segment. The kernel corrects a table entry for the
segment's actual density and length x ratio r = rho L / (rho_rest L_table) with
alpha' = 1 - (1 - alpha)^r, colour' = colour alpha' / alpha: exact for the table's density and
length, and for any density where the attribute is constant along the segment.
"""
from __future__ import annotations

import hashlib

import numpy as np

from .constants import MAX_PHASES, PI_SIZE, TF_SIZE
from .scene import PhaseMaterial, resample_table


def tf_eval(table: np.ndarray, t: np.ndarray) -> np.ndarray:
    """RGBA of a TF_SIZE table (or one table per point) at t in [0, 1], linear interpolation
    (as tf_lookup in render.cl)."""
    x = np.clip(t, 0, 1) * (TF_SIZE - 1)
    i0 = np.minimum(np.floor(x).astype(int), TF_SIZE - 2)
    f = (x - i0)[..., None]
    if table.ndim == 3:                     # one table per point: (n, TF_SIZE, 4)
        rows = np.arange(len(table))
        return table[rows, i0] * (1 - f) + table[rows, i0 + 1] * f
    return table[i0] * (1 - f) + table[i0 + 1] * f


def segment_coefficients(m: PhaseMaterial, table: np.ndarray, t: np.ndarray, rho: np.ndarray):
    """Extinction (n,) and emission (n, 3) per unit length at attribute t, density rho."""
    rgba = tf_eval(table, t)
    opacity = rgba[..., 3] if m.tf_volume_opacity else np.ones_like(t)
    colour = rgba[..., :3] if m.tf_volume_color else np.broadcast_to(np.asarray(m.color[:3], float), rgba[..., :3].shape)
    sigma = (m.absorption + m.scattering) * opacity * rho
    q = colour * (m.emission * opacity * rho)[..., None]
    return sigma, q


def integrate_segment(m: PhaseMaterial, table: np.ndarray, t_front, t_back, length: float, substeps: int = 64):
    """Premultiplied colour (…, 3) and opacity (…) of segments with t varying linearly from
    t_front to t_back over ``length`` at the rest density, by fine sub-stepping."""
    t_front, t_back = np.broadcast_arrays(np.asarray(t_front, float), np.asarray(t_back, float))
    colour = np.zeros(t_front.shape + (3,))
    trans = np.ones(t_front.shape)
    h = length / substeps
    for k in range(substeps):
        s = (k + 0.5) / substeps
        sigma, q = segment_coefficients(m, table, t_front + (t_back - t_front) * s,
                                        np.full(t_front.shape, m.rest_density))
        a = np.exp(-sigma * h)
        with np.errstate(invalid="ignore", divide="ignore"):
            seg = np.where((sigma * h > 1e-6)[..., None], q * ((1 - a) / np.where(sigma > 0, sigma, 1))[..., None], q * h)
        colour += trans[..., None] * seg
        trans *= a
    return colour, 1 - trans


def preintegration_tables(materials: list[PhaseMaterial], segment_length: float,
                          max_phases: int = MAX_PHASES) -> np.ndarray:
    """(max_phases * PI_SIZE * PI_SIZE, 4) float32 tables (rgb premultiplied, alpha); zeros
    for phases without a transfer function."""
    out = np.zeros((max_phases, PI_SIZE, PI_SIZE, 4), np.float32)
    grid = np.linspace(0, 1, PI_SIZE)
    tf, tb = np.meshgrid(grid, grid, indexing="ij")
    for k, m in enumerate(materials[:max_phases]):
        if m.transfer is None:
            continue
        colour, alpha = integrate_segment(m, resample_table(m.transfer), tf, tb, segment_length)
        out[k, ..., :3] = colour
        out[k, ..., 3] = alpha
    return out.reshape(-1, 4)


_cache: dict = {}


def cached_preintegration(materials: list[PhaseMaterial], segment_length: float) -> np.ndarray:
    """preintegration_tables, rebuilt only when a transfer function, a coefficient or the
    step changes."""
    h = hashlib.sha1(np.float64(segment_length).tobytes())
    for m in materials:
        if m.transfer is not None:
            h.update(np.ascontiguousarray(m.transfer, np.float32).tobytes())
            h.update(np.array([m.absorption, m.scattering, m.emission, m.rest_density, *m.color[:3],
                               m.tf_volume_color, m.tf_volume_opacity], np.float64).tobytes())
        else:
            h.update(b"-")
    key = h.hexdigest()
    if key not in _cache:
        if len(_cache) > 16:
            _cache.clear()
        _cache[key] = preintegration_tables(materials, segment_length)
    return _cache[key]
