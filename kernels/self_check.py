"""A known-answer check of every render and interior-cache program a device builds.

Why: a driver that miscompiles the kernels gives a wrong image, not an error. Intel's CPU
runtime (2026.2.1) gets the SPH sums of some work-items of work-groups of 16 or more wrong, in
the render program only (device.KNOWN_WRONG, benchmarks/RESULTS.md); a driver nobody has tried
may have a fault of its own. So once per process, right after it is built, each render.cl
program evaluates the SPH densities, attribute sums and density gradients of a small
two-phase cloud at CHECK_POINTS points, in work-groups of ITEM_GROUP (fewer where the driver
allows fewer), against the NumPy brute force of kernels/reference.py (no grid, float64:
nothing shared with the device code). The interior cache's program (cache.cl, Fast's and
Quality's) is checked likewise at its first use (Renderer.cache_defines): the cached sums at
the lattice vertices of a bulk block against reference.sums at the vertices' points.

A program that fails: the device is recorded as failed (device.record_check_failure), and
CheckFailed is raised, so the frame ends on an error that says why, and the next render's
automatic choice takes another device. A device named outright (the add-on preference's
device, SPH_OPENCL_DEVICE) is used anyway, with a warning, so a driver can still be tried.

What it covers: the program's own compilation (a miscompile moves with the program's code) of
the SPH sums at points, with the grid's neighbour walk, both phase paths and the per-particle
supports of the variant, the attribute sums, and the cache's vertex sums (not which cells it
covers: a cell left out is read as usual). Not the rest of a frame's render_pass (the march,
the shading); the suite does that on a driver (docs/testing.md, "Checking an OpenCL driver").
"""
from __future__ import annotations

import functools
import sys
import threading

import numpy as np

from . import device as devices
from .bindings import ITEM_GROUP

CHECK_POINTS = 16 * ITEM_GROUP          # 16 work-groups: every item of a group is compared
CHECK_SEED = 20261225
# A miscompile is off by whole particles' weights (Intel's runtime: 0 where 364 is right, or
# the kernel's sigma where 0 is); float32 sums over a few dozen particles are good to ~1e-6
# of the largest.
DENSITY_TOLERANCE = 1e-3
CACHE_VERTICES = 256                    # cached vertices compared, at most (spread over the block)
GRADIENT_TOLERANCE = 1e-2

_lock = threading.Lock()      # guards the tables; each program's check holds its own lock
_checked: dict = {}          # id(program) -> (program, failure or ""), so an id is not reused
_checking: dict = {}         # id(program) -> the lock its check holds (another program's waits for none)
_warned: set = set()


class CheckFailed(devices.OpenCLUnavailable):
    """A program failed the check on a device chosen automatically (an OpenCLUnavailable:
    every caller reports it as an error)."""


def check_cloud(kernel: str, per_particle_support: bool):
    """The check's particles: a lattice block of phase 0 beside a cloud of phase 1 that reaches
    into it (cells of one phase and of two), masses, densities and an attribute that differ
    per particle, supports 0.25-0.35 when per particle."""
    from .scene import make_particle_set
    rng = np.random.default_rng(CHECK_SEED)
    axis = np.linspace(-0.6, 0.1, 6)
    block = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    cloud = rng.uniform(-0.2, 0.8, (100, 3))
    positions = np.concatenate([block, cloud])
    phases = np.r_[np.zeros(len(block), np.int32), np.ones(len(cloud), np.int32)]
    supports = rng.uniform(0.25, 0.35, len(positions)) if per_particle_support else None
    # masses, densities and an attribute that differ per particle: the sums' weights are read
    return make_particle_set(positions, 0.3, phases, mass=rng.uniform(0.8, 1.2, len(positions)),
                             density=rng.uniform(900, 1100, len(positions)),
                             attribute=rng.uniform(-1, 2, len(positions)), supports=supports)


def _grid(renderer, particles, kernel: str):
    """The check particles' grid, built as Renderer.prepare builds one but without its rest
    densities (they would evaluate with a render program, the one being checked)."""
    from .grid import build_grid
    from .sph import kernel_support
    return build_grid(renderer.device, particles, kernel_support(kernel, particles.support_radius), kernel)


def _wrong(got, right, axis=None):
    """Where ``got`` is off ``right`` by more than DENSITY_TOLERANCE of the value and of the
    largest (over ``axis``)."""
    return np.abs(got - right) > DENSITY_TOLERANCE * (np.abs(right) + np.abs(right).max(axis=axis))


def sums_failure(renderer, program, kernel: str, per_particle_support: bool) -> str:
    """What ``program`` (render.cl built for ``kernel`` and the support layout) computes wrong
    at the check's points, "" when nothing."""
    particles = check_cloud(kernel, per_particle_support)
    grid = _grid(renderer, particles, kernel)
    try:
        points, rho_right, attr_right, grad_right = _known_answers(kernel, per_particle_support, grid)
        rho, attr, grad = renderer.evaluate(grid, points, program=program, fixed_groups=True)
    finally:
        grid.release()
    for what, got, right in (("SPH densities", rho, rho_right), ("attribute sums", attr, attr_right)):
        wrong = _wrong(got, right)
        if wrong.any():
            point, slot = np.argwhere(wrong)[0]
            return (f"{int(wrong.any(axis=1).sum())} of {CHECK_POINTS} {what} wrong (point {point}, "
                    f"phase {slot}: {got[point, slot]:.4g} where {right[point, slot]:.4g} is right)")
    slots = grad_right.shape[1]
    wrong = np.abs(grad[:, :slots] - grad_right) > GRADIENT_TOLERANCE * np.abs(grad_right).max(axis=(0, 2))[:, None]
    if wrong.any():
        point, slot, _ = np.argwhere(wrong)[0]
        return (f"{int(wrong.any(axis=(1, 2)).sum())} of {CHECK_POINTS} density gradients wrong (point {point}, "
                f"phase {slot}: {np.round(grad[point, slot], 4).tolist()} where "
                f"{np.round(grad_right[point, slot], 4).tolist()} is right)")
    return ""


@functools.lru_cache(maxsize=8)
def _known_answers_of(kernel: str, per_particle_support: bool, box: tuple, support: float):
    from .reference import density_gradients, sums
    particles = check_cloud(kernel, per_particle_support)
    lo, hi = np.array(box[:3]), np.array(box[3:])
    points = np.random.default_rng(CHECK_SEED + 1).uniform(lo, hi, (CHECK_POINTS, 3))
    grads = [density_gradients(particles, support, kernel, points, k) for k in range(len(particles.phase_values))]
    rho, attr, _ = sums(particles, support, kernel, points)
    return points, rho, attr, np.stack(grads, axis=1)


def _known_answers(kernel: str, per_particle_support: bool, grid):
    """(points over the grid's box, their densities and attribute sums (n, MAX_PHASES) each and
    density gradients (n, phases, 3)) by brute force: once per kernel and support layout (every
    program of one shares them)."""
    box = tuple(float(v) for v in (*grid.box_lo[:3], *grid.box_hi[:3]))
    return _known_answers_of(kernel, per_particle_support, box, float(grid.support))


def bulk_block(kernel: str, per_particle_support: bool):
    """The cache check's particles: a jittered 12^3 lattice, support 2.5 spacings, two phases
    side by side (each with a bulk the interior cache covers), masses and an attribute that
    differ per particle, supports 0.12-0.13 when per particle."""
    from .scene import make_particle_set
    rng = np.random.default_rng(CHECK_SEED + 2)
    spacing = 0.05
    g = np.stack(np.meshgrid(*[np.arange(12)] * 3, indexing="ij"), -1).reshape(-1, 3) * spacing
    g = g + rng.normal(0, 0.05 * spacing, g.shape)
    supports = rng.uniform(0.12, 0.13, len(g)) if per_particle_support else None
    return make_particle_set(g, 2.5 * spacing, (g[:, 0] > 0.29).astype(int), mass=rng.uniform(0.9, 1.1, len(g)),
                             attribute=rng.uniform(0, 3, len(g)), supports=supports)


def cache_failure(renderer, defines: dict, kernel: str, per_particle_support: bool) -> str:
    """What cache.cl built with ``defines`` caches wrong at the lattice vertices of the bulk
    block (every 2 grid cells), against reference.sums at the vertices' points; "" when
    nothing. A vertex left out of the cache is not wrong (its samples read particles)."""
    from .cache import build_interior_cache, read_cache, vertex_points
    from .reference import sums

    particles = bulk_block(kernel, per_particle_support)
    grid = _grid(renderer, particles, kernel)
    try:
        build_interior_cache(grid, defines, 2)
        values, _ = read_cache(grid)
        used = np.flatnonzero(values[:, 3] >= 0)
        used = used[::-(-len(used) // CACHE_VERTICES)] if len(used) else used   # the brute force stays small
        points = vertex_points(grid, used)
    finally:
        grid.release()
    if not len(used):
        return ""
    slot = values[used, 3].astype(int)
    rows = np.arange(len(used))
    right = np.stack([s[rows, slot] for s in sums(particles, grid.support, kernel, points)], 1)
    wrong = _wrong(values[used, :3], right, axis=0).any(axis=1)
    if wrong.any():
        first = int(np.flatnonzero(wrong)[0])
        return (f"{int(wrong.sum())} of {len(used)} interior cache values wrong (vertex {used[first]}, phase "
                f"{slot[first]}: density {values[used[first], 0]:.4g} where {right[first, 0]:.4g} is right)")
    return ""


def ensure_checked(renderer, program, kernel: str, per_particle_support: bool, defines: dict | None = None):
    """Check ``program`` once per process (see the module docstring): a render program's SPH
    sums, or with ``defines`` the interior cache's program built with them. Raises CheckFailed
    when it fails on a device chosen automatically, warns when on a device named outright."""
    key = id(program)
    entry = _checked.get(key)
    if entry is None or entry[0] is not program:
        with _lock:
            own = _checking.setdefault(key, threading.Lock())
        with own:                            # one check of this program; a second caller waits for it
            entry = _checked.get(key)
            if entry is None or entry[0] is not program:
                failure = (sums_failure(renderer, program, kernel, per_particle_support) if defines is None
                           else cache_failure(renderer, defines, kernel, per_particle_support))
                with _lock:
                    entry = _checked[key] = (program, failure)
                    _checking.pop(key, None)
    failure = entry[1]
    if not failure:
        return
    dev = renderer.device
    devices.record_check_failure(dev, failure)       # the automatic choice passes it over from now on
    if renderer.named:
        if key not in _warned:
            _warned.add(key)
            print(f"SPH Stochastic: warning: the chosen OpenCL device {dev.label} failed the add-on's "
                  f"self-check: {failure}; its images may be wrong.", file=sys.stderr)
        return
    raise CheckFailed(f"The OpenCL device {dev.label} failed the add-on's self-check: {failure}. Its images "
                      f"would be wrong, so it is not used: the next render takes another device, if there "
                      f"is one. {devices.CHECK_FAILED_HINT}")


def forget():
    """Forget every check (device.forget_programs: the programs are built again)."""
    with _lock:
        _checked.clear()
        _checking.clear()
        _warned.clear()

