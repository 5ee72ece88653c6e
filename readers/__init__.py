"""Readers for the particle files SPH solvers write, behind one dispatcher.

    from readers import read_particles, find_sequence, estimate_support_radius

    data = read_particles("out/Part_0042.vtk")            # -> ParticleData
    frames = find_sequence("out/Part_0042.vtk")           # all Part_NNNN.vtk, by number
    frames.frames, frames.missing                         # frame numbers, gaps
    r = read_particles_ex("run.h5part", step=-1)          # -> ReadResult (data + warnings,
                                                          #    phase names, metadata)

Formats (one module each; details and solver conventions in the module docstrings):

====================  =====================================  ============================
module                files                                   written by
====================  =====================================  ============================
``ply``               .ply ASCII / binary LE / BE (plyfile)   exporters, Houdini, Blender
``delimited``         .csv .txt (``,`` ``;`` tab whitespace)  DualSPHysics, PySPH tools
``vtk_legacy``        .vtk legacy ASCII / BINARY              DualSPHysics, SPlisHSPlasH
``vtk_xml``           .vtu .vtp .vts (raw/base64/zlib/lzma)   GPUSPH, ParaView, meshio
``bgeo``              .bgeo (plain or gzip) .bhclassic        SPlisHSPlasH (partio), Houdini
``hdf5``              .h5 .hdf5 .h5part (h5py)                H5Part codes, PySPH, Phantom
``npz``               .npz .npy                               numpy scripts
``phantom``           native dumps (``disc_00010``, no ext.)  Phantom, sphNG (tagged)
``bi4``               .bi4 (JBinaryData, ``Part_0000.bi4``)   DualSPHysics
====================  =====================================  ============================

The format is chosen by magic bytes first (``ply``, ``# vtk DataFile``, ``<VTKFile``,
``\\x89HDF``, ``PK``, ``Bgeo``, gzip ``1f 8b`` holding ``Bgeo``, Phantom's capture pattern,
``#FileJBD``) and by the extension only for text tables; ``format=`` forces a reader.

Errors: every problem with a file (missing, a directory, 0 bytes, wrong magic, truncated,
wrong counts, non-finite positions, parser failures) raises :class:`ParticleDataError`
with the path and the reason; no other exception type escapes ``read_particles``.

Limits: what a file declares (counts, shapes, block and grid sizes) is checked against the
import memory budget before anything is allocated or inflated (``readers.budget``: a fraction
of RAM, ``set_memory_budget``, ``SPH_IMPORT_MEMORY_BUDGET``); HDF5 links out of the file and
non-regular files are never opened.

Warnings (an attribute of an unknown type skipped, a 2-D file, a step argument ignored,
0 particles ...): ``read_particles(..., warnings=my_list)`` appends them to ``my_list``;
without a list they are issued as :class:`ReaderWarning` through the ``warnings`` module.
``read_particles_ex`` returns them in ``ReadResult.warnings``.

Phase: ``phase_attribute=None`` guesses it from the attribute names
(:func:`guess_phase_attribute`, integer-valued 1-D attributes only), ``""`` means "no phase"
(all 0), a name must exist.  Support radius: the file's own value (see each module:
``h`` arrays -> 2 x mean(h), support scalars), else ``None``;
:func:`estimate_support_radius` derives one from the positions (2.6 x mean spacing).

Empty data: a well-formed file that declares 0 particles (a header-only table, an H5Part
step or VTK piece with no points: an emitter's first frames) gives an empty ParticleData
and a warning; a file with no content at all (0 bytes, only whitespace or comments) is an
error.

Density: files may hold density 0 (SPlisHSPlasH marks freshly emitted particles that way) or
no density; the data are left as read.
"""
from __future__ import annotations

import os
import warnings as _warnings
from dataclasses import dataclass, field

import numpy as np

from ._particles import ParticleData, ParticleDataError, holds_whole_numbers, printable
from . import bgeo, bi4, budget, delimited, hdf5, npz, phantom, ply, solvers, vtk_legacy, vtk_xml  # noqa: F401 (budget: API)
from ._common import RawParticles, is_smoothing_name, native, normalise_name, unique_name
from .guess import (DENSITY_NAMES, MASS_NAMES, PHASE_ATTRIBUTE_NAMES, Scales, complete_rest_densities,
                    guess_phase_attribute, guess_scales)
from .sequence import FileSequence, frame_number, split_extension
from .sequence import find_sequence as _find_sequence
from .support import (SPACING_TO_H, SUPPORT_PER_H, SUPPORT_PER_SPACING, Spacing, estimate_support_radius,
                      mean_spacing, nearest_neighbour_distances, spacing_estimate, support_from_h,
                      warn_wide_h)

__all__ = [
    "read_particles", "read_particles_ex", "ReadResult", "ReaderWarning", "detect_format",
    "SUPPORTED_EXTENSIONS", "FORMATS", "guess_phase_attribute", "PHASE_ATTRIBUTE_NAMES",
    "MASS_NAMES", "DENSITY_NAMES", "guess_scales", "complete_rest_densities", "Scales", "normalise_name",
    "find_sequence", "FileSequence", "frame_number", "split_extension", "estimate_support_radius",
    "mean_spacing", "spacing_estimate", "Spacing", "nearest_neighbour_distances", "SPACING_TO_H", "SUPPORT_PER_H",
    "SUPPORT_PER_SPACING", "support_from_h", "ParticleDataError",
]

#: format name -> module
FORMATS = {
    "ply": ply, "csv": delimited, "vtk": vtk_legacy, "vtk_xml": vtk_xml, "bgeo": bgeo,
    "hdf5": hdf5, "npz": npz, "phantom": phantom, "bi4": bi4,
}
_ALIASES = {"txt": "csv", "vtu": "vtk_xml", "vtp": "vtk_xml", "vts": "vtk_xml",
            "h5": "hdf5", "h5part": "hdf5", "npy": "npz", "bhclassic": "bgeo"}

#: every extension some reader takes (lower case, compound ones such as ".bgeo.gz" included)
SUPPORTED_EXTENSIONS = tuple(sorted({e for m in FORMATS.values() for e in m.EXTENSIONS}))

_EXT_FORMAT = {e: name for name, m in FORMATS.items() for e in m.EXTENSIONS}
_FLOAT32_MAX = float(np.finfo(np.float32).max)


class ReaderWarning(UserWarning):
    """A problem in a particle file that did not stop the import."""


@dataclass
class ReadResult:
    """Everything ``read_particles_ex`` learned from a file.

    data:        the ParticleData.
    warnings:    messages about things skipped or assumed.
    phase_names: phase value -> name where the file names its phases (PySPH arrays).
    metadata:    format details: ``format``, ``time``, ``steps``/``step`` (H5Part), ``units``,
                 ``support_radius_source``, string tables (BGEO) ...
    """

    data: ParticleData
    warnings: list = field(default_factory=list)
    phase_names: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------
# format detection

def _head(path, n=1024) -> bytes:
    with open(path, "rb") as f:
        return f.read(n)


def _hdf5_userblock(path, size) -> bool:
    off = 512
    with open(path, "rb") as f:
        while off + 8 <= size and off <= 1 << 20:
            f.seek(off)
            if f.read(8) == hdf5.MAGIC:
                return True
            off *= 2
    return False


def _ext_format(path):
    name = os.path.basename(os.fspath(path)).lower()
    for ext in sorted(_EXT_FORMAT, key=len, reverse=True):
        if name.endswith(ext):
            return _EXT_FORMAT[ext], ext
    return None, os.path.splitext(name)[1]


def detect_format(path) -> str:
    """Format name (a key of FORMATS) from the magic bytes, else the extension.

    Raises ParticleDataError when the file cannot be a particle file we read.
    """
    path = os.fspath(path)
    _check_file(path)
    head = _head(path)
    by_ext, ext = _ext_format(path)
    if head.startswith(ply.MAGIC) and head[3:4] in (b"\n", b"\r"):
        return "ply"
    if head.startswith(vtk_legacy.MAGIC):
        return "vtk"
    if vtk_xml.looks_like(head):
        return "vtk_xml"
    if head.startswith(hdf5.MAGIC):
        return "hdf5"
    if head.startswith(npz.MAGIC) or head.startswith(b"PK\x05\x06") or head.startswith(npz.NPY_MAGIC):
        return "npz"
    if phantom.looks_like(head):
        return "phantom"
    if bi4.looks_like(head):
        return "bi4"
    if head.startswith(bgeo.MAGIC) or head.startswith(b"\x7fNSJb"):
        return "bgeo"
    if head.startswith(bgeo.GZIP_MAGIC):
        if bgeo.is_gzip_bgeo(head):
            return "bgeo"
        raise ParticleDataError(f"{path}: gzip-compressed file whose content is not BGEO "
                                "(only gzip-compressed BGEO is read; decompress other files first)")
    if by_ext == "hdf5" and _hdf5_userblock(path, os.path.getsize(path)):
        return "hdf5"
    if by_ext == "csv":
        if b"\x00" in head:
            raise ParticleDataError(f"{path}: binary data in a {ext} file (not a text table)")
        return "csv"
    if by_ext is not None:
        expected = {"ply": "'ply'", "vtk": "'# vtk DataFile'", "vtk_xml": "'<?xml'/'<VTKFile'",
                    "hdf5": "the HDF5 signature", "npz": "'PK' (zip) or '\\x93NUMPY'",
                    "bgeo": "'Bgeo' or gzip", "bi4": repr(bi4.MAGIC.decode())}[by_ext]
        raise ParticleDataError(f"{path}: wrong magic bytes for a {ext} file: starts with "
                                f"{head[:16]!r}, expected {expected}")
    if head and b"\x00" not in head:
        try:
            head.decode("utf-8")
            return "csv"
        except UnicodeDecodeError:
            pass
    raise ParticleDataError(f"{path}: unknown file format (extension {ext or 'none'!r}, first bytes "
                            f"{head[:16]!r}); supported: {', '.join(SUPPORTED_EXTENSIONS)}")


def _check_file(path):
    if not os.path.exists(path):
        raise ParticleDataError(f"{path}: no such file")
    if os.path.isdir(path):
        raise ParticleDataError(f"{path}: is a directory, not a particle file")
    if not os.path.isfile(path):
        raise ParticleDataError(f"{path}: not a regular file")
    try:
        size = os.path.getsize(path)
    except OSError as e:
        raise ParticleDataError(f"{path}: cannot stat: {e}") from e
    if size == 0:
        raise ParticleDataError(f"{path}: file is empty (0 bytes)")


# ---------------------------------------------------------------------------------------
# reading

def read_particles_ex(path, phase_attribute: str | None = None, *, step: int | None = None,
                      format: str | None = None) -> ReadResult:
    """Read one particle file; see the package docstring for the conventions.

    phase_attribute: None = guess from the names, "" = no phase, else that attribute.
    step:            H5Part step number (``Step#<step>``; negative counts from the end;
                     default the first); ignored (with a warning) by single-step formats.
    format:          force a reader: one of FORMATS (or txt, vtu, vtp, h5, h5part, npy).
    """
    path = os.fspath(path)
    warnings: list = []
    fmt = None
    try:
        if format is not None:
            _check_file(path)
            fmt = _ALIASES.get(format.lower().lstrip("."), format.lower().lstrip("."))
            if fmt not in FORMATS:
                raise ParticleDataError(f"{path}: unknown format {format!r} "
                                        f"(known: {', '.join(FORMATS)})")
        else:
            fmt = detect_format(path)
        by_ext, ext = _ext_format(path)
        if format is None and by_ext is not None and by_ext != fmt:
            warnings.append(f"{path}: the extension says {ext} but the content is {fmt}; read as {fmt}")
        raw = FORMATS[fmt].read(path, warnings, step=step)
        return _finish(path, raw, phase_attribute, warnings)
    except ParticleDataError as e:
        msg = str(e)
        if printable(path) not in msg:               # messages are printable (see printable)
            raise ParticleDataError(f"{path}: {msg}") from e
        raise
    except MemoryError as e:
        raise ParticleDataError(f"{path}: not enough memory to read the {fmt or ''} file") from e
    except Exception as e:  # noqa: BLE001 - wrap whatever a parser library raised
        raise ParticleDataError(f"{path}: cannot read {fmt or 'the'} file: "
                                f"{type(e).__name__}: {e}") from e


def read_particles(path, phase_attribute: str | None = None, *, step: int | None = None,
                   format: str | None = None, warnings: list | None = None) -> ParticleData:
    """Read one particle file into a ParticleData (see ``read_particles_ex``).

    warnings: a list that receives the reader's warning messages; when None they are
    issued as ReaderWarning through Python's warnings module.
    """
    result = read_particles_ex(path, phase_attribute, step=step, format=format)
    if warnings is not None:
        warnings.extend(result.warnings)
    else:
        for w in result.warnings:
            _warnings.warn(w, ReaderWarning, stacklevel=2)
    return result.data


def _finish(path, raw: RawParticles, phase_attribute, warnings: list) -> ReadResult:
    pos = np.asarray(raw.positions)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ParticleDataError(f"{path}: positions must be (N, 3), got {pos.shape}")
    n = len(pos)
    if pos.dtype.kind not in "fiu":
        raise ParticleDataError(f"{path}: positions of type {pos.dtype} are not numeric")
    if pos.dtype.kind == "f" and not np.isfinite(pos).all():
        bad = int(n - np.count_nonzero(np.isfinite(pos).all(axis=1)))
        if bad:
            raise ParticleDataError(f"{path}: {bad} of {n} particles have non-finite positions "
                                    "(NaN or inf)")
    if pos.dtype.kind == "f" and n and np.abs(pos).max() > _FLOAT32_MAX:
        bad = int(np.count_nonzero((np.abs(pos) > _FLOAT32_MAX).any(axis=1)))
        raise ParticleDataError(f"{path}: {bad} of {n} particles have positions beyond "
                                f"{_FLOAT32_MAX:.3g}, the float32 range the particles are stored in")
    if n == 0:
        warnings.append(f"{path}: the file holds 0 particles")

    attributes = {}
    for name, arr in raw.attributes.items():
        arr = native(np.asarray(arr))
        if arr.ndim == 0 or arr.shape[0] != n:
            warnings.append(f"{path}: attribute '{name}' has shape {arr.shape} for {n} particles: skipped")
            continue
        if arr.ndim > 2:
            arr = arr.reshape(n, -1)
        attributes[str(name)] = arr
    metadata = dict(raw.metadata)

    support = raw.support_radius
    if support is not None and not (np.isfinite(support) and support > 0):
        said = metadata.pop("support_radius_source", "")
        warnings.append(f"{path}: support radius {support!r} from the file{f' ({said})' if said else ''} "
                        "ignored (not a positive finite number); it is estimated instead")
        support = None
    if support is None:
        for name, arr in attributes.items():
            if is_smoothing_name(name) and arr.ndim == 1 and arr.dtype.kind in "fiu" and n:
                support = support_from_h(arr)
                if support is not None:
                    metadata.setdefault("support_radius_source", f"{SUPPORT_PER_H:g} x mean('{name}')")
                    warn_wide_h(path, arr, support, warnings)
                    break
    if support is not None:
        support = float(support)

    if phase_attribute == "":
        phase = None
    elif phase_attribute is not None:
        if phase_attribute not in attributes:
            raise ParticleDataError(f"{path}: phase attribute '{phase_attribute}' not in the file "
                                    f"(attributes: {', '.join(attributes) or 'none'})")
        phase = phase_attribute
    elif raw.phase_attribute is not None and raw.phase_attribute in attributes:
        phase = raw.phase_attribute
    else:
        candidates = [k for k, a in attributes.items() if (a.ndim == 1 or a.shape[1] == 1)]
        phase = None
        while candidates:
            cand = guess_phase_attribute(candidates)
            if cand is None:
                break
            if holds_whole_numbers(attributes[cand].reshape(n)):
                phase = cand
                break
            warnings.append(f"{path}: '{cand}' looks like a phase attribute but holds non-integer "
                            "values: not used as phase")
            candidates.remove(cand)

    placed = solvers.placed_boundary_samples(path, pos, warnings)
    if placed is not None:
        copies, pos = len(placed[0]), placed[1]
        attributes = {name: np.concatenate([arr] * copies) for name, arr in attributes.items()}
    phase_names = dict(raw.phase_names)
    kinds = solvers.particle_kinds(attributes, phase)
    if kinds is not None:
        pos, attributes, phase, phase_names = _solver_kinds(path, kinds, pos, attributes, phase_attribute is None,
                                                            warnings)
    metadata.setdefault("format", None)
    data = ParticleData(positions=pos, attributes=attributes, phase_attribute=phase,
                        support_radius=support, source=path)
    return ReadResult(data=data, warnings=warnings, phase_names=phase_names, metadata=metadata)


def _whole_numbers(values):
    """A one-value-per-particle attribute of whole numbers, else None."""
    return values if values is not None and values.ndim == 1 and holds_whole_numbers(values) else None


def _solver_kinds(path, kinds, pos, attributes: dict, split: bool, warnings: list):
    """A solver's particle kinds as the phases (readers/solvers.py SOLVER_KINDS): its probes
    left out, each kind named, and with ``split`` (the phase guessed) each of its fluids and
    bodies a phase of its own in a ``phase`` attribute (the kind attribute alone would make one
    phase of a multi-fluid run, and of a tank and the obstacle in it). (positions, attributes,
    phase attribute, phase value -> name)."""
    kind = attributes[kinds.attribute].reshape(len(pos))
    probes = np.isin(kind, kinds.probes)
    if probes.any():
        keep = ~probes
        left = ", ".join(kinds.names[int(v)] for v in np.unique(kind[probes]))
        warnings.append(f"{path}: {int(probes.sum())} {kinds.solver} {left} particles (probes, not matter) left out")
        pos, kind = pos[keep], kind[keep]
        attributes = {name: arr[keep] for name, arr in attributes.items()}
    by, bodies = (_whole_numbers(attributes.get(name)) if split and name else None
                  for name in (kinds.fluids_by, kinds.bodies_by))
    values, names = solvers.kind_phases(kinds, kind, by, bodies, warnings)
    if by is None and bodies is None:
        return pos, attributes, kinds.attribute, names
    phase = unique_name("phase", attributes)
    attributes[phase] = values.astype(np.int32)
    return pos, attributes, phase, names


# ---------------------------------------------------------------------------------------
# sequences

def find_sequence(path) -> FileSequence:
    """All files of the numbered series that ``path`` belongs to, sorted by frame number.

    ``Part_0000.vtk ... Part_0199.vtk``, ``ParticleData_Fluid_1.bgeo ... _250.bgeo`` (unpadded
    numbers sort numerically), ``out_12.h5``.  The number is the last digit run before the
    extension (compound extensions such as ``.bgeo.gz`` are recognised).  The result is a
    list of str paths with ``.frames`` (frame numbers) and ``.missing`` (gaps).
    """
    return _find_sequence(path, SUPPORTED_EXTENSIONS)
