"""Motion blur: each pass renders the particles where they are at one time of the shutter,
x + displacement x t (t in frames from the frame's own time, the displacement a frame's worth
of velocity), so the passes average over the shutter.

A pass's time is a base-2 radical inverse of its index, shifted per seed (Cranley-Patterson):
over seeds every pass's time is uniform over the shutter (the passes' mean is unbiased for the
shutter's), and the first 2^k passes take one time in each 1/2^k of it, so a render stopped
early (adaptive sampling, a time limit) has still sampled it evenly. Every pass builds the
grid (and interior cache) of its time: the particles are sorted anew, the camera's rays and the
meshes stay as they are.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .scene import ParticleSet
from .sph import hash_u32

# the seed's shift of the shutter times comes from its own hash stream
SHUTTER_SALT = 0x5bd1e995


@dataclass
class Motion:
    """Per-particle displacement over one frame (local units, (N, 3)) and the shutter, the
    times [open, close] in frames from the frame's time (Blender's Shutter and Position:
    Center (-s/2, s/2), Start (0, s), End (-s, 0))."""
    displacement: np.ndarray
    shutter: tuple
    importance: tuple = (32, 1)     # the grids' importance bins and dilations (Renderer.prepare)

    def __post_init__(self):
        d = np.ascontiguousarray(self.displacement, np.float32)
        if d.ndim != 2 or d.shape[1] != 3:
            raise ValueError(f"a displacement per particle is (N, 3), got {d.shape}")
        if not np.isfinite(d).all():
            raise ValueError("the particles' displacements must be finite")
        self.displacement = d
        a, b = map(float, self.shutter)
        if not b >= a:
            raise ValueError(f"the shutter closes before it opens: {self.shutter}")
        self.shutter = (a, b)

    @staticmethod
    def from_shutter(displacement: np.ndarray, length: float, position: str = "CENTER",
                     importance: tuple = (32, 1)) -> "Motion":
        """Blender's Motion Blur Shutter (frames) and Position."""
        opens = {"CENTER": -0.5 * length, "START": 0.0, "END": -length}[position]
        return Motion(displacement, (opens, opens + length), importance)

    def time(self, pass_index: int, seed: int) -> float:
        """The time (frames) pass ``pass_index`` renders the particles at."""
        a, b = self.shutter
        return a + (b - a) * shutter_fraction(pass_index, seed)

    def moved(self, particles: ParticleSet, t: float) -> ParticleSet:
        """The particles at time ``t``."""
        positions = particles.positions + np.float32(t) * self.displacement
        return replace(particles, positions=positions.astype(np.float32, copy=False))

    def reach(self) -> tuple:
        """(lo, hi) (3,) of the displacements over the shutter, per axis: what the particles'
        box grows by."""
        a, b = self.shutter
        ends = np.stack([self.displacement * a, self.displacement * b])
        return ends.min(axis=(0, 1)), ends.max(axis=(0, 1))


def radical_inverse(i: int) -> float:
    """The base-2 radical inverse of i (its bits mirrored about the binary point)."""
    i = int(i) & 0xFFFFFFFF
    i = ((i >> 1) & 0x55555555) | ((i & 0x55555555) << 1)
    i = ((i >> 2) & 0x33333333) | ((i & 0x33333333) << 2)
    i = ((i >> 4) & 0x0F0F0F0F) | ((i & 0x0F0F0F0F) << 4)
    i = ((i >> 8) & 0x00FF00FF) | ((i & 0x00FF00FF) << 8)
    i = ((i >> 16) | (i << 16)) & 0xFFFFFFFF
    return i / 2.0 ** 32


def shutter_fraction(pass_index: int, seed: int) -> float:
    """Where in the shutter (0..1) pass ``pass_index`` of seed ``seed`` lies."""
    shift = int(hash_u32(np.uint32((int(seed) ^ SHUTTER_SALT) & 0xFFFFFFFF))) / 2.0 ** 32
    return (radical_inverse(pass_index) + shift) % 1.0
