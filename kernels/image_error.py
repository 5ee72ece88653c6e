"""The project's image error (README, *Measuring*): RMSE on the 8-bit display scale over the
pixels the data covers, so that empty background does not dilute it."""
from __future__ import annotations

import numpy as np

# A pixel the data covers: the reference's opacity above this (with a transparent film).
COVERED_ALPHA = 0.01


def covered_rmse(img: np.ndarray, ref: np.ndarray) -> float:
    """RMSE (0-255) of img's colour against ref's, clipped to the display range, over the pixels
    where ref's alpha exceeds COVERED_ALPHA (0 where none does)."""
    mask = ref[..., 3] > COVERED_ALPHA
    d = (np.clip(img[..., :3], 0, 1) - np.clip(ref[..., :3], 0, 1))[mask] * 255.0
    return float(np.sqrt(np.mean(d ** 2))) if mask.any() else 0.0
