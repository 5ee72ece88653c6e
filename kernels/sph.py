"""NumPy versions of the SPH kernels and the random-number hash of ``cl/common.cl``.

Used by the reference renderer and by tests. The kernels are written here in r and H, as the
literature states them; ``cl/common.cl`` evaluates the same functions in q = r SPH_Q_PER_R / H,
without a branch per particle: two independent writings of one kernel (the
images of the two renderers agree, tests/test_reference_renderer.py, and the device's kernel
integrates to one and its gradient matches finite differences, tests/test_sph_kernels.py).
The support radius ``H`` is the distance beyond which a kernel is zero: the cubic spline has
h = H/2 (support 2h), Epanechnikov h = H/2 and support h, i.e. half the cubic's support for
the same smoothing length (see ``kernel_support``).
"""
from __future__ import annotations

import numpy as np

KERNELS = ("CUBIC_SPLINE", "EPANECHNIKOV")


def kernel_support(kernel: str, support_radius: float) -> float:
    """Support of ``kernel`` for a dataset whose cubic-spline support radius is given.

    Datasets carry one smoothing length h (stored as the cubic spline's support 2h). The
    Epanechnikov kernel with the same h reaches only h, so it touches about 1/8 of the
    particles: the paper's cheaper, less smooth option.
    """
    if kernel == "CUBIC_SPLINE":
        return float(support_radius)
    if kernel == "EPANECHNIKOV":
        return 0.5 * float(support_radius)
    raise ValueError(f"unknown kernel '{kernel}', expected one of {KERNELS}")


def w_cubic(r, H):
    h = 0.5 * H
    q = np.asarray(r, dtype=np.float64) / h
    sigma = 1.0 / (np.pi * h ** 3)
    return np.where(q < 1.0, sigma * (1.0 - 1.5 * q ** 2 + 0.75 * q ** 3),
                    np.where(q < 2.0, sigma * 0.25 * np.clip(2.0 - q, 0, None) ** 3, 0.0))


def dw_cubic(r, H):
    h = 0.5 * H
    q = np.asarray(r, dtype=np.float64) / h
    sigma = 1.0 / (np.pi * h ** 3)
    return np.where(q < 1.0, sigma * (-3.0 * q + 2.25 * q ** 2) / h,
                    np.where(q < 2.0, -0.75 * sigma * np.clip(2.0 - q, 0, None) ** 2 / h, 0.0))


def w_epan(r, H):
    q = np.asarray(r, dtype=np.float64) / H
    return np.where(q < 1.0, 15.0 / (8.0 * np.pi * H ** 3) * (1.0 - q ** 2), 0.0)


def dw_epan(r, H):
    q = np.asarray(r, dtype=np.float64) / H
    return np.where(q < 1.0, 15.0 / (8.0 * np.pi * H ** 3) * (-2.0 * q / H), 0.0)


def kernel_functions(kernel: str):
    """(W, dW/dr) of a kernel, both taking (r, support)."""
    return {"CUBIC_SPLINE": (w_cubic, dw_cubic), "EPANECHNIKOV": (w_epan, dw_epan)}[kernel]


def henyey_greenstein(cos_theta, g):
    """Henyey-Greenstein phase function, normalised over the sphere (as in common.cl)."""
    cos_theta, g = np.asarray(cos_theta, np.float64), np.asarray(g, np.float64)
    d = 1 + g * g - 2 * g * cos_theta
    return (1 - g * g) / (4 * np.pi * d * np.sqrt(d))


# ---- random numbers, bit-identical to cl/common.cl ------------------------------------

def hash_u32(x):
    x = np.asarray(x, dtype=np.uint32).copy()
    with np.errstate(over="ignore"):
        x ^= x >> np.uint32(16)
        x *= np.uint32(0x7FEB352D)
        x ^= x >> np.uint32(15)
        x *= np.uint32(0x846CA68B)
        x ^= x >> np.uint32(16)
    return x


def rng_key(pixel, pass_index, seed):
    return hash_u32(np.asarray(pixel, np.uint32) ^ hash_u32(np.uint32(pass_index) ^ hash_u32(np.uint32(seed))))


def rng_uniform(key, stream):
    with np.errstate(over="ignore"):
        k = np.asarray(key, np.uint32) + np.uint32(0x9E3779B9) * np.uint32(stream + 1)
    return (hash_u32(k) >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / 16777216.0)
