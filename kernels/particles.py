"""Particle data as it comes from a file or from Blender, before it goes to the device.

This is the one hand-over format between readers, the Blender side and the renderer.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class ParticleDataError(ValueError):
    """Raised for particle data that cannot be rendered or imported (with a readable message)."""


@dataclass
class ParticleData:
    """A set of particles: positions plus named per-particle arrays.

    positions:       (N, 3) float32, in the file's / object's units.
    attributes:      name -> (N,) or (N, k) array (float32, int32, ...), one row per particle.
                     Vectors stay (N, k); the Blender side offers magnitude and components.
    phase_attribute: name of the attribute holding the integer phase, or None (all phase 0).
    support_radius:  kernel support radius read from the file (already converted to the
                     *support* radius with the format's convention), or None if unknown.
    source:          where the data came from (a path), for messages.
    """

    positions: np.ndarray
    attributes: dict[str, np.ndarray] = field(default_factory=dict)
    phase_attribute: str | None = None
    support_radius: float | None = None
    source: str = ""

    def __post_init__(self):
        pos = np.asarray(self.positions)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ParticleDataError(f"{self.source or 'particles'}: positions must be (N, 3), got {pos.shape}")
        self.positions = np.ascontiguousarray(pos, dtype=np.float32)
        n = len(self.positions)
        for name, arr in list(self.attributes.items()):
            arr = np.asarray(arr)
            if arr.shape[:1] != (n,):
                raise ParticleDataError(
                    f"{self.source or 'particles'}: attribute '{name}' has {arr.shape[0] if arr.ndim else 0} "
                    f"rows for {n} particles")
            self.attributes[name] = arr
        if self.phase_attribute is not None and self.phase_attribute not in self.attributes:
            raise ParticleDataError(f"{self.source or 'particles'}: phase attribute '{self.phase_attribute}' not found")

    @property
    def count(self) -> int:
        return len(self.positions)

    def phases(self) -> np.ndarray:
        """Integer phase per particle (int32); zeros when there is no phase attribute."""
        if self.phase_attribute is None:
            return np.zeros(self.count, dtype=np.int32)
        return np.asarray(self.attributes[self.phase_attribute]).reshape(self.count, -1)[:, 0].astype(np.int32)
