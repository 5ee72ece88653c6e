"""Adaptive sampling with Cycles' meaning (Render Properties > Sampling: Noise Threshold, Min
Samples, Time Limit): after Min Samples passes, a pixel whose error estimate is below the
Noise Threshold stops being traced; the render ends when every pixel has, when Samples passes
are done, or after the pass that crosses the Time Limit.

The error is Cycles' (film_adaptive_sampling_convergence_check): the difference between the
mean of all of a pixel's samples, I, and the mean of every other one (a half buffer), A,
summed over the colour channels and normalised by the square root of the mean's brightness:
``sum |I - A| / (1e-4 + sqrt(sum I))``. With a transparent film the alpha channel counts too
(a dark volume over nothing changes only its coverage). As in Cycles, a pixel that has not
converged keeps its neighbours from converging (one pixel each side, in x and y), and the
threshold the user sets is multiplied by 5 (Cycles' factor that keeps the scale it had).

Detail first (RenderSettings.detail_samples, detail_tolerance; on in every preset): in a render
of several samples, the pixels where the first pass found detail, a neighbour more than the
tolerance apart in display levels (``detail_pixels``: edges of meshes and of the data, droplets
and thin sheets under the pixel filter), get their next samples at once, in the first pass,
and skip the passes whose samples they already have. Every pixel's samples stay the first of
its sequence (the passes' stratified filter offsets and jitter, kernels/cl/render.cl), so a
render that runs to its Samples gives the same image, sample for sample; only the images on the
way are cleaner sooner: on real solver output the first pass's error lies almost wholly in a
few per cent of the pixels (docs/sampling.md)."""
from __future__ import annotations

import math

import numpy as np

from .screen import display_planes

# Cycles' scale factor of the Noise Threshold (integrator.cpp get_adaptive_sampling)
THRESHOLD_SCALE = 5.0
# The fewest samples before a pixel may stop (Cycles: at least 4)
MIN_SAMPLES_FLOOR = 4


def effective_threshold(threshold: float, samples: int) -> float:
    """The threshold the error is compared with: the user's, or Cycles' automatic one (0:
    max(0.001, 1 / samples)), times THRESHOLD_SCALE."""
    t = threshold if threshold > 0.0 else max(0.001, 1.0 / max(int(samples), 1))
    return THRESHOLD_SCALE * t


def effective_min_samples(min_samples: int, threshold: float, samples: int) -> int:
    """Passes every pixel gets before it may stop: the user's Min Samples (at least 4), or
    Cycles' automatic value for 0, ceil(16 / threshold^0.3) (threshold 0.1: 32, 0.01: 64),
    and never more than Samples."""
    if int(min_samples) > 0:
        n = max(MIN_SAMPLES_FLOOR, int(min_samples))
    else:
        t = threshold if threshold > 0.0 else max(0.001, 1.0 / max(int(samples), 1))
        n = max(MIN_SAMPLES_FLOOR, int(math.ceil(16.0 / t ** 0.3)))
    return min(n, int(samples))


def pixel_error(mean_all: np.ndarray, mean_half: np.ndarray, with_alpha: bool) -> np.ndarray:
    """Cycles' per-pixel error from (..., 4) RGBA means of all samples and of the half buffer."""
    channels = 4 if with_alpha else 3
    difference = np.abs(mean_all[..., :channels] - mean_half[..., :channels]).sum(axis=-1)
    brightness = np.maximum(mean_all[..., :channels], 0.0).sum(axis=-1)
    return difference / (1e-4 + np.sqrt(brightness))


def spread_unconverged(converged: np.ndarray) -> np.ndarray:
    """``converged`` with every pixel next to an unconverged one (in x, then in y: the 3 x 3
    block) unconverged too, as Cycles' filter_x / filter_y passes do."""
    open_ = ~converged
    x = open_.copy()
    x[:, 1:] |= open_[:, :-1]
    x[:, :-1] |= open_[:, 1:]
    y = x.copy()
    y[1:, :] |= x[:-1, :]
    y[:-1, :] |= x[1:, :]
    return ~y


def detail_pixels(rgb: np.ndarray, transmittance: np.ndarray, tolerance: float) -> np.ndarray:
    """Pixels (h, w) whose display levels (kernels/screen.py display_levels: colour and opacity)
    differ from one of their eight neighbours' by more than ``tolerance`` in some channel: both
    sides of every such step, so an edge gets its samples on the pixels that straddle it."""
    # channel planes: the differences' maximum over the channels is then one of whole planes
    # (over the last axis of (h, w, 4) it took two thirds of the time, 40 ms at 640 x 360)
    levels = display_planes(rgb, transmittance)
    _, h, w = levels.shape
    detail = np.zeros((h, w), bool)
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):         # each neighbour pair once
        first = slice(0, h - dy), slice(max(0, -dx), w - max(0, dx))      # a pixel ...
        second = slice(dy, h), slice(max(0, dx), w - max(0, -dx))        # ... and its neighbour
        step = levels[(slice(None), *first)] - levels[(slice(None), *second)]
        np.abs(step, out=step)
        over = step.max(axis=0) > tolerance
        detail[first] |= over
        detail[second] |= over
    return detail
