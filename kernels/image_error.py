"""The project's image error (README, *Measuring*): RMSE on the 8-bit display scale over the
pixels the data covers, so that empty background does not dilute it; and the root mean square
difference it is built on, which every other comparison of arrays uses (the one RMSE of the
tree)."""
from __future__ import annotations

import numpy as np

# A pixel the data covers: the reference's opacity above this (with a transparent film).
COVERED_ALPHA = 0.01


def rms_error(values, reference=0.0, mask=None) -> float:
    """Root mean square of values - reference (float64), over the elements where ``mask``
    holds (a boolean array indexing both, broadcast as NumPy does); 0 where none does."""
    d = np.asarray(values, np.float64) - np.asarray(reference, np.float64)
    if mask is not None:
        d = d[np.broadcast_to(mask, d.shape[:np.ndim(mask)])]
    return float(np.sqrt(np.mean(d ** 2))) if d.size else 0.0


def covered_rmse(img: np.ndarray, ref: np.ndarray) -> float:
    """RMSE (0-255) of img's colour against ref's, clipped to the display range, over the pixels
    where ref's alpha exceeds COVERED_ALPHA (0 where none does)."""
    mask = ref[..., 3] > COVERED_ALPHA
    return 255.0 * rms_error(np.clip(img[..., :3], 0, 1), np.clip(ref[..., :3], 0, 1), mask)
