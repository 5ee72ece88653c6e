"""The built-in demo dataset: an air bubble rising in a water column over a solid floor.

Three phases on a jittered lattice (0 water, 1 air, 2 solid floor), unit mass and density as
in the paper, and the potential-flow velocity field of a sphere rising through still water
(uniform inside the bubble). Generated, never downloaded.
"""
from __future__ import annotations

import numpy as np

from .particles import ParticleData

WATER, AIR, SOLID = 0, 1, 2
PHASE_NAMES = {WATER: "Water", AIR: "Air", SOLID: "Solid"}

# domain (metres): water column 1 x 1 x 1.4 over a floor 3 particle layers thick
COLUMN = np.array([1.0, 1.0, 1.4])
BUBBLE_CENTRE = np.array([0.5, 0.5, 0.45])
BUBBLE_RADIUS = 0.2
RISE_SPEED = 0.3
SUPPORT_PER_SPACING = 2.5       # cubic-spline support radius in lattice spacings (h = 1.25 s)


def demo_spacing(count: int) -> float:
    """Lattice spacing that gives about ``count`` particles in total."""
    if count < 100:
        raise ValueError(f"the demo needs at least 100 particles, got {count}")
    # water column + 3 floor layers: volume ~ area * (height + 3 s); solve approximately
    s = (np.prod(COLUMN) / count) ** (1 / 3)
    for _ in range(4):
        s = (COLUMN[0] * COLUMN[1] * (COLUMN[2] + 3 * s) / count) ** (1 / 3)
    return float(s)


def bubble_velocity(pos: np.ndarray) -> np.ndarray:
    """Potential flow around a sphere rising at RISE_SPEED; uniform rise inside it."""
    r_vec = pos - BUBBLE_CENTRE
    r = np.linalg.norm(r_vec, axis=1, keepdims=True)
    up = np.array([0.0, 0.0, 1.0])
    inside = r[:, 0] < BUBBLE_RADIUS
    r_safe = np.maximum(r, 1e-9)
    r_hat = r_vec / r_safe
    cos_t = r_hat @ up
    a3 = (BUBBLE_RADIUS / r_safe) ** 3
    # u = U a^3 / (2 r^3) (3 (U_hat . r_hat) r_hat - U_hat)
    vel = RISE_SPEED * 0.5 * a3 * (3 * cos_t[:, None] * r_hat - up)
    vel[inside] = RISE_SPEED * up
    return vel.astype(np.float32)


def make_demo(count: int = 300_000, seed: int = 0) -> ParticleData:
    """The demo as ParticleData with attributes phase (int32), velocity (N, 3), speed."""
    s = demo_spacing(count)
    rng = np.random.default_rng(seed)
    nx, ny = int(round(COLUMN[0] / s)), int(round(COLUMN[1] / s))
    nz_water = int(round(COLUMN[2] / s))
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(-3, nz_water), indexing="ij")
    lattice = (np.stack([ix, iy, iz], -1).reshape(-1, 3) + 0.5) * s
    pos = lattice + rng.uniform(-0.1, 0.1, lattice.shape) * s
    phase = np.full(len(pos), WATER, np.int32)
    phase[lattice[:, 2] < 0] = SOLID
    phase[np.linalg.norm(lattice - BUBBLE_CENTRE, axis=1) < BUBBLE_RADIUS] = AIR
    pos[phase == SOLID] = lattice[phase == SOLID]          # walls sit on the lattice
    vel = bubble_velocity(pos)
    vel[phase == SOLID] = 0
    return ParticleData(
        positions=pos.astype(np.float32),
        attributes={"phase": phase, "velocity": vel, "speed": np.linalg.norm(vel, axis=1)},
        phase_attribute="phase",
        support_radius=SUPPORT_PER_SPACING * s,
        source="built-in demo")
