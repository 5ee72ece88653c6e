"""Particle data as it comes from a file or from Blender, before it goes to the device.

This is the one hand-over format between readers, the Blender side and the renderer.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def printable(text) -> str:
    """``text`` as valid Unicode: bytes of a file name that are not UTF-8 (which Python keeps
    as lone surrogates, ``caf\\udce9.ply``) become ``\\xe9``, so Blender names, reports and
    consoles can take it."""
    text = str(text)
    try:
        raw = text.encode("utf-8", "surrogateescape")
    except UnicodeEncodeError:                    # surrogates that are not escaped bytes
        raw = text.encode("utf-8", "backslashreplace")
    return raw.decode("utf-8", "backslashreplace")


class ParticleDataError(ValueError):
    """Raised for particle data that cannot be rendered or imported (with a readable message,
    always printable: see ``printable``)."""

    def __init__(self, message="", *args):
        super().__init__(printable(message), *args)


def holds_whole_numbers(values) -> bool:
    """True for integer (or boolean) arrays and for float arrays whose values are all finite
    whole numbers: such a float attribute can serve as a phase attribute."""
    values = np.asarray(values)
    if values.dtype.kind in "biu":
        return True
    if values.dtype.kind != "f":
        return False
    return bool(np.isfinite(values).all() and np.array_equal(np.rint(values), values))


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
    part_sources:    for data merged from several files (merge_particles): phase value -> the
                     file it came from, so each part's solver conventions can be looked up.
    """

    positions: np.ndarray
    attributes: dict[str, np.ndarray] = field(default_factory=dict)
    phase_attribute: str | None = None
    support_radius: float | None = None
    source: str = ""
    part_sources: dict = field(default_factory=dict)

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
        values = np.asarray(self.attributes[self.phase_attribute])
        return (values if values.ndim == 1 else values[:, 0]).astype(np.int32)   # no reshape(0, -1)


def merge_particles(parts: list[ParticleData], phase_name: str = "phase",
                    warnings: list | None = None, phase_values: list | None = None) -> ParticleData:
    """One ParticleData from several (one per file or series): phase = the part's index (or
    ``phase_values[i]``). Attributes present in every part with the same shape and kind are
    kept, others dropped (with a warning)."""
    if not parts:
        raise ParticleDataError("nothing to merge")
    phase_values = list(range(len(parts))) if phase_values is None else list(phase_values)

    def signature(arr):
        arr = np.asarray(arr)
        return arr.ndim, arr.shape[1:], arr.dtype.kind

    common = {}
    for name, arr in parts[0].attributes.items():
        if all(name in d.attributes and signature(d.attributes[name]) == signature(arr) for d in parts[1:]):
            common[name] = np.concatenate([np.asarray(d.attributes[name]) for d in parts])
    dropped = sorted({n for d in parts for n in d.attributes} - set(common))
    if dropped and warnings is not None:
        warnings.append(f"attributes not in every part (or of different types) dropped: {', '.join(dropped)}")
    if phase_name in common:
        phase_name = f"{phase_name}_part"
    common[phase_name] = np.concatenate([np.full(d.count, v, np.int32) for v, d in zip(phase_values, parts)])
    supports = [d.support_radius for d in parts if d.support_radius]
    positions = np.concatenate([d.positions for d in parts]) if parts else np.zeros((0, 3), np.float32)
    return ParticleData(positions, common, phase_name, max(supports) if supports else None,
                        "; ".join(d.source for d in parts), {v: d.source for v, d in zip(phase_values, parts)})


# Integer attributes solvers use for a particle's identity (DualSPHysics Idp, PySPH gid...).
ID_ATTRIBUTE_NAMES = ("id", "ids", "idp", "pid", "gid", "particle_id", "particleid", "index")


def is_id_name(name: str) -> bool:
    """An identity attribute's name (id, Idp, "Particle ID" ...), whatever its case and spaces."""
    return name.lower().replace(" ", "_") in ID_ATTRIBUTE_NAMES


def sort_by_id(data: ParticleData) -> ParticleData:
    """Particles ordered by their id attribute when one exists (solvers may reorder particles
    every step; a stable order keeps the sampling pattern of a seed stable across frames)."""
    key = next((n for n in data.attributes if is_id_name(n)
                and np.asarray(data.attributes[n]).ndim == 1
                and np.asarray(data.attributes[n]).dtype.kind in "iu"), None)
    if key is None:
        return data
    ids = np.asarray(data.attributes[key])
    if data.count < 2 or np.all(ids[1:] >= ids[:-1]):
        return data
    order = np.argsort(ids, kind="stable")
    return ParticleData(data.positions[order], {n: np.asarray(a)[order] for n, a in data.attributes.items()},
                        data.phase_attribute, data.support_radius, data.source, dict(data.part_sources))
