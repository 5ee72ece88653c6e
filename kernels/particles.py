"""Particle data as it comes from a file or from Blender, before it goes to the device.

This is the one hand-over format between readers, the Blender side and the renderer.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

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
    origin:          (x, y, z) the positions are relative to: the file's coordinates are
                     ``positions + origin`` (in float64). (0, 0, 0) unless float64 positions
                     were given whose detail float32 cannot hold (see ``recentring_origin``).
    """

    positions: np.ndarray
    attributes: dict[str, np.ndarray] = field(default_factory=dict)
    phase_attribute: str | None = None
    support_radius: float | None = None
    source: str = ""
    part_sources: dict = field(default_factory=dict)
    origin: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        pos = np.asarray(self.positions)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ParticleDataError(f"{self.source or 'particles'}: positions must be (N, 3), got {pos.shape}")
        shift = float32_origin(pos)
        if shift is None:
            self.positions = np.ascontiguousarray(pos, dtype=np.float32)
        else:
            self.positions = float32_about(pos, shift)
            self.origin = tuple(float(o) for o in np.add(self.origin, shift))
        self.origin = tuple(float(o) for o in self.origin)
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


#: float32 keeps a coordinate x to |x| * 2^-24; positions are recentred when that rounding is
#: more than this share of the particles' spacing (estimated as the largest extent / cbrt(N))
RECENTRE_SHARE = 1e-3
_FLOAT32_ROUNDING = 2.0 ** -24
_CHUNK_ROWS = 1 << 20


def recentring_origin(positions) -> np.ndarray | None:
    """A round float64 origin to subtract from float64 ``positions`` before they are stored as
    float32, or None when float32 holds them well enough as they are. Data far from zero
    (UTM coordinates: x = 5e5 m, y = 4e6 m) with a fine spacing (0.01 m) would collapse onto
    float32's lattice (0.25 m at 4e6). Costs a min and a max per axis."""
    n = len(positions)
    if n < 2:
        return None
    lo, hi = positions.min(axis=0).astype(np.float64), positions.max(axis=0).astype(np.float64)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        return None                                   # said by whoever checks finiteness
    extent = float((hi - lo).max())
    rounding = float(np.maximum(np.abs(lo), np.abs(hi)).max()) * _FLOAT32_ROUNDING
    if extent <= 0 or rounding <= RECENTRE_SHARE * extent / n ** (1 / 3):
        return None
    # the centre rounded to a power of ten no smaller than the extent (500000, 4000000, 10),
    # then to float32, so Blender's float32 object location holds it exactly
    step = 10.0 ** math.ceil(math.log10(extent))
    origin = np.round((lo + hi) / 2 / step) * step
    return origin.astype(np.float32).astype(np.float64)


def float32_origin(positions) -> np.ndarray | None:
    """``recentring_origin`` of float64 ``positions`` (None for float32 ones: they lose nothing
    more). The one rule for the particles (ParticleData) and the meshes read with them
    (readers/meshes.py read_mesh)."""
    positions = np.asarray(positions)
    return recentring_origin(positions) if positions.dtype.kind == "f" and positions.dtype.itemsize > 4 else None


def float32_about(positions, origin) -> np.ndarray:
    """float32 ``positions - origin`` (``origin`` float64), computed in float64 a block of rows at
    a time (no float64 copy of the whole array, float32 ``positions`` too)."""
    out = np.empty(positions.shape, np.float32)
    for start in range(0, len(positions), _CHUNK_ROWS):
        np.subtract(positions[start:start + _CHUNK_ROWS], origin, out=out[start:start + _CHUNK_ROWS],
                    casting="unsafe")
    return out


def positions_about(data: ParticleData, origin) -> np.ndarray:
    """``data``'s positions (float32) relative to ``origin`` instead of its own: the frame of a
    series written into an object whose points are relative to the first file's origin."""
    shift = np.subtract(data.origin, np.asarray(origin, np.float64))
    if not shift.any():
        return data.positions
    return float32_about(data.positions, -shift)          # float64 a block at a time, not a whole copy


def file_positions(data: ParticleData) -> np.ndarray:
    """The positions in the file's coordinates (float64 where ``data`` was recentred)."""
    if not any(data.origin):
        return data.positions
    return data.positions + np.asarray(data.origin, np.float64)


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
    # parts recentred about different origins are joined in the files' coordinates (recentred again)
    same_origin = all(d.origin == parts[0].origin for d in parts)
    positions = np.concatenate([d.positions if same_origin else file_positions(d) for d in parts])
    return ParticleData(positions, common, phase_name, max(supports) if supports else None,
                        "; ".join(d.source for d in parts), {v: d.source for v, d in zip(phase_values, parts)},
                        parts[0].origin if same_origin else (0.0, 0.0, 0.0))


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
    return replace(data, positions=data.positions[order],
                   attributes={n: np.asarray(a)[order] for n, a in data.attributes.items()},
                   part_sources=dict(data.part_sources))
