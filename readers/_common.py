"""Shared pieces of the particle readers: the intermediate result, errors, column grouping.

Every format module exposes ``read(path, warnings, **options) -> RawParticles``.  The
dispatcher in ``readers`` turns a ``RawParticles`` into a :class:`ParticleData`
(non-finite position check, support radius from an ``h`` array, phase attribute).

Readers raise :class:`ParticleDataError` for anything wrong with the file; the dispatcher
wraps any other exception a parser library throws, so callers only ever see
``ParticleDataError``.  Problems that do not stop the import (an attribute of a type we do
not understand, a column of text, arrays of the wrong length) are appended as plain strings
to the ``warnings`` list the dispatcher hands in.
"""
from __future__ import annotations

import os
import re
import warnings as _warnings
from dataclasses import dataclass, field

import numpy as np

from ._particles import ParticleDataError
from .support import SUPPORT_PER_H


@dataclass
class RawParticles:
    """What a format module returns: particle arrays plus what the file said about them.

    positions:       (N, 3) array (any float type, any byte order: the dispatcher converts).
    attributes:      name -> (N,) or (N, k) array, native byte order.
    support_radius:  support radius carried by the file (already converted), or None.
    phase_attribute: the attribute the format itself defines as phase (PySPH: ``phase``),
                     or None to let the dispatcher guess from the names.
    phase_names:     phase value -> name, where the file names its phases (PySPH arrays).
    metadata:        anything else worth keeping (time, steps, units, string tables).
    cells:           ``[(types, offsets, connectivity)]`` of the file's cells (VTK cell type
                     codes, start of each cell in ``connectivity`` plus the end, point indices
                     into ``positions``), one entry per block or piece; only filled for
                     ``read(..., cells=True)`` (readers/meshes.py), else None.
    """

    positions: np.ndarray
    attributes: dict = field(default_factory=dict)
    support_radius: float | None = None
    phase_attribute: str | None = None
    phase_names: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    cells: list | None = None


def fail(path, message: str):
    """Raise ParticleDataError naming the file."""
    raise ParticleDataError(f"{path}: {message}")


def read_bytes(path) -> bytearray:
    """The whole file in a *writable* buffer (``readinto``, no extra copy), so arrays made
    with ``np.frombuffer`` on it are writable like those of every other reader."""
    size = os.path.getsize(path)
    buf = bytearray(size)
    view = memoryview(buf)
    got = 0
    with open(path, "rb") as f:
        while got < size:
            n = f.readinto(view[got:])
            if not n:
                break
            got += n
        extra = f.read()                 # the file grew while we read it
    view.release()
    if got < size:
        del buf[got:]
    if extra:
        buf += extra
    return buf


def native(arr: np.ndarray) -> np.ndarray:
    """The array in native byte order (a copy only when it is not native already)."""
    arr = np.asarray(arr)
    if arr.dtype.byteorder not in ("=", "|") and not arr.dtype.isnative:
        return arr.astype(arr.dtype.newbyteorder("="))
    return arr


def parse_floats(text, count: int | None = None, dtype=np.float64) -> np.ndarray:
    """Whitespace-separated numbers from ``text`` (str or bytes), vectorised.

    Returns whatever could be parsed; the caller compares the length with what it expects.
    """
    if isinstance(text, (bytearray, memoryview)):
        text = bytes(text)
    if not text.strip():                # np.fromstring reads blank text as [-1.0]
        return np.zeros(0, dtype)
    with _warnings.catch_warnings():
        _warnings.simplefilter("ignore")
        try:
            arr = np.fromstring(text, dtype=dtype, sep=" ", count=-1 if count is None else count)
        except ValueError:
            # numpy >= 2.x may raise instead of warning on unparsable trailing data; retry the
            # slow way so the caller can report how many values were found.
            toks = text.split()
            good = []
            for t in toks:
                try:
                    good.append(float(t))
                except ValueError:
                    break
            arr = np.asarray(good, dtype=dtype)
    return arr


# --------------------------------------------------------------------------------------
# Support radius hints carried as scalars (field data, HDF5 attributes, comments).

#: scalar names that hold the kernel *support* radius directly
SUPPORT_NAMES = ("support_radius", "supportradius", "support", "kernel_radius", "kernelradius",
                 "kernel_support", "kernelsupport", "compact_support", "compactsupport")
#: scalar or per-particle names that hold the smoothing length h (support = 2 h, cubic spline)
SMOOTHING_NAMES = ("h", "smoothing_length", "smoothinglength", "hsml", "smoothing_len")


def unique_name(name: str, taken) -> str:
    """``name``, or ``name_1``, ``name_2``... when files repeat an array name."""
    base, k = name, 1
    while name in taken:
        name = f"{base}_{k}"
        k += 1
    return name


def normalise_name(name: str) -> str:
    """An attribute or scalar name for matching: lower case without spaces, underscores,
    dashes and dots ("Fluid number", "fluidNumber" and "fluid_number" are one name)."""
    return re.sub(r"[\s_\-\.]+", "", str(name)).lower()


_SUPPORT_NORM = {normalise_name(n) for n in SUPPORT_NAMES}
_SMOOTH_NORM = {normalise_name(n) for n in SMOOTHING_NAMES}


def support_from_scalars(scalars: dict) -> tuple[float | None, str | None]:
    """Support radius from scalar hints ``name -> value``: a support scalar as is, an h scalar x2."""
    for kind in ("support", "h"):
        for name, value in scalars.items():
            n = normalise_name(name)
            if (kind == "support" and n in _SUPPORT_NORM) or (kind == "h" and n in _SMOOTH_NORM):
                try:
                    v = float(np.asarray(value, dtype=np.float64).reshape(-1)[0])
                except (TypeError, ValueError, IndexError):
                    continue
                if not np.isfinite(v):      # said, but meaningless: the reader warns and ignores it
                    return v, f"scalar '{name}'"
                if v > 0:
                    if kind == "support":
                        return v, f"scalar '{name}'"
                    return SUPPORT_PER_H * v, f"{SUPPORT_PER_H:g} x scalar '{name}'"
    return None, None


def field_data_metadata(meta: dict, field_scalars: dict, label: str) -> float | None:
    """Record a file's field data (time, the scalars, where the support radius came from) in
    ``meta``; returns the support radius the scalars give, or None."""
    support, src = support_from_scalars(field_scalars)
    for k, v in field_scalars.items():
        if k.lower() in ("time", "timevalue", "time_value"):
            meta["time"] = v
    if field_scalars:
        meta["field_data"] = field_scalars
    if src:
        meta["support_radius_source"] = f"{label} {src}"
    return support


def is_smoothing_name(name: str) -> bool:
    return normalise_name(name) in _SMOOTH_NORM


_HINT_RE = re.compile(r"^\s*[#%/]*\s*([A-Za-z_][\w .\-]*?)\s*(?:=|:|\s)\s*([-+0-9.eE]+)\s*$")


def scalar_hints_from_lines(lines) -> dict:
    """``key value`` / ``key: value`` / ``key = value`` pairs from comment lines."""
    out = {}
    for line in lines:
        m = _HINT_RE.match(str(line))
        if m:
            try:
                out[m.group(1).strip()] = float(m.group(2))
            except ValueError:
                pass
    return out


# --------------------------------------------------------------------------------------
# Column names -> positions + attributes (CSV, PLY, NPZ, HDF5 arrays of scalars).

_UNIT_RE = re.compile(r"^(.*?)\s*[\[\(]([^\]\)]*)[\]\)]\s*$")
_COMP_LETTER_RE = re.compile(r"^(.*?)([._:\- ]?)([xyzXYZ])$")
_COMP_DIGIT_RE = re.compile(r"^(.*?)([._:\-\[ ])([0-2])\]?$")

#: names (lower case) of a 3-component group that means "the particle position"
POSITION_GROUPS = ("", "pos", "position", "positions", "points", "point", "coords",
                   "coordinates", "coord", "xyz", "r", "location", "loc")


def split_unit(name: str) -> tuple[str, str | None]:
    """``"Vel.x [m/s]" -> ("Vel.x", "m/s")``; names without a unit come back unchanged."""
    name = str(name).strip().strip('"').strip("'").strip()
    m = _UNIT_RE.match(name)
    if m and m.group(1):
        return m.group(1).strip(), m.group(2).strip()
    return name, None


def _component(name: str):
    """(base, separator, component index) when ``name`` looks like one component of a vector."""
    m = _COMP_LETTER_RE.match(name)
    if m:
        base, sep, c = m.groups()
        if base == "" and sep:
            return None
        return base, sep, "xyz".index(c.lower()), "letter" if c.islower() else "LETTER"
    m = _COMP_DIGIT_RE.match(name)
    if m and m.group(1):
        base, sep, c = m.groups()
        return base, sep, int(c), "digit"
    return None


def columns_to_particles(path, columns, warnings: list, units: dict | None = None):
    """Positions + attributes from named 1-D columns (in file order).

    Columns ``x, y, z`` (any case) or a group ``<p>.x/.y/.z`` (also ``_x``, ``x`` suffix,
    ``:0/:1/:2``, ``[0]``) whose base is one of POSITION_GROUPS give the positions.  Every
    other complete 3-component group becomes one (N, 3) attribute named by its base
    (``Vel.x, Vel.y, Vel.z -> Vel``); the rest stay scalar attributes.  Units in brackets are
    stripped from the names and returned in ``units``.  With only ``x, y`` the particles are
    taken as 2-D (z = 0, with a warning).

    Returns ``(positions (N, 3), attributes dict)``.
    """
    units = {} if units is None else units
    cleaned = []
    seen = set()
    for raw_name, arr in columns:
        name, unit = split_unit(raw_name)
        if not name:
            name = "column"
        base_name, k = name, 1
        while name in seen:
            name = f"{base_name}_{k}"
            k += 1
        seen.add(name)
        if unit:
            units[name] = unit
        cleaned.append((name, np.asarray(arr)))

    names = [n for n, _ in cleaned]
    arrays = dict(cleaned)
    groups: dict = {}
    for n in names:
        c = _component(n)
        if c is None:
            continue
        base, sep, idx, kind = c
        groups.setdefault((base, sep, kind), {})
        if idx in groups[(base, sep, kind)]:
            groups[(base, sep, kind)][idx] = None     # duplicate component: not a clean group
        else:
            groups[(base, sep, kind)][idx] = n
    complete = {k: [v[0], v[1], v[2]] for k, v in groups.items()
                if set(v) == {0, 1, 2} and None not in v.values()}

    positions = None
    used = set()
    # plain x, y, z first, then named position groups in POSITION_GROUPS order
    by_base = {}
    for (base, sep, kind), members in complete.items():
        # Houdini's "P" counts, lower-case "p" (H5Part's momentum px, py, pz) does not
        by_base.setdefault("P" if base == "P" else base.lower(), []).append(members)
    for pbase in POSITION_GROUPS + ("P",):
        if pbase in by_base:
            members = by_base[pbase][0]
            positions = np.column_stack([arrays[m] for m in members])
            used.update(members)
            if units.get(members[0]):
                units["positions"] = units[members[0]]
            break
    if positions is None:
        lower = {n.lower(): n for n in names}
        if "x" in lower and "y" in lower and "z" not in lower:
            xs, ys = arrays[lower["x"]], arrays[lower["y"]]
            positions = np.column_stack([xs, ys, np.zeros(len(xs), dtype=np.asarray(xs).dtype)])
            used.update((lower["x"], lower["y"]))
            warnings.append(f"{path}: only x and y columns found: read as 2-D particles with z = 0")
        else:
            fail(path, "no position columns found (expected x, y, z or pos.x/pos.y/pos.z ...); "
                       f"columns are: {', '.join(names) or '(none)'}")

    attributes = {}
    for (base, sep, kind), members in complete.items():
        if set(members) & used:
            continue
        if base in arrays and base not in members:     # a scalar column with the same name
            continue
        dts = {arrays[m].dtype for m in members}
        if len(dts) != 1:
            continue
        attributes[base] = np.column_stack([arrays[m] for m in members])
        if units.get(members[0]):
            units[base] = units[members[0]]
        used.update(members)
    ordered = {}
    for n in names:                       # keep file order for the remaining columns
        if n in used:
            for (base, sep, kind), members in complete.items():
                if members[0] == n and base in attributes:
                    ordered[base] = attributes[base]
            continue
        ordered[n] = arrays[n]
    return positions, ordered


# ---------------------------------------------------------------------------------------
# cells (VTK cell type codes): which files are meshes, not particles

#: VTK cell type -> its dimension (0 vertices, 1 lines, 2 surfaces, 3 volumes); types not listed
#: (quadratic and higher-order cells) count as volumes when their code says 3-D, see below
VTK_CELL_DIMENSION = {1: 0, 2: 0, 3: 1, 4: 1, 5: 2, 6: 2, 7: 2, 8: 2, 9: 2, 10: 3, 11: 3, 12: 3, 13: 3,
                      14: 3, 15: 3, 16: 3, 21: 1, 22: 2, 23: 2, 24: 3, 25: 3, 26: 3, 28: 2, 30: 2,
                      34: 2, 35: 1, 36: 2, 37: 2, 42: 3, 69: 2, 70: 2}
_CELL_KINDS = ("vertex", "line", "surface", "volume")


def cell_counts(types) -> dict:
    """{"vertex", "line", "surface", "volume": number of cells} of an array of VTK cell types
    (unknown codes count as volume: they are no vertex a particle file would use)."""
    types = np.asarray(types).reshape(-1)
    codes, counts = np.unique(types, return_counts=True)
    out = dict.fromkeys(_CELL_KINDS, 0)
    for code, count in zip(codes.tolist(), counts.tolist()):
        out[_CELL_KINDS[VTK_CELL_DIMENSION.get(int(code), 3)]] += int(count)
    return out


def add_cell_counts(total: dict | None, more: dict) -> dict:
    total = dict.fromkeys(_CELL_KINDS, 0) if total is None else total
    for k in _CELL_KINDS:
        total[k] += more.get(k, 0)
    return total
