"""PLY point clouds (ASCII, binary little- and big-endian), read with ``plyfile``.

Conventions:

* The particles are the ``vertex`` element (else the first element that has x, y, z).
* ``x, y, z`` are the positions; every other scalar property is an attribute.  Component
  triples are grouped into one (N, 3) attribute: ``vx, vy, vz -> v``, ``nx, ny, nz -> n``,
  ``velocity_x ... -> velocity``.
* List properties (faces, variable-length lists on the vertex element) are skipped with a
  warning.
* A support radius can be given in a header comment or obj_info line:
  ``comment support_radius 0.02`` (as is) or ``comment h 0.01`` (support = 2 h).
* Binary data keep their exact values; big-endian data are converted to native order.

Speed: binary files are memory-mapped by plyfile (``mmap=True``) and copied out once.
plyfile parses ASCII bodies line by line in Python, so ASCII files whose first element is
the vertex element with scalar properties only (the usual point-cloud layout) are parsed
here with one vectorised ``fromstring``; anything else goes through plyfile.
"""
from __future__ import annotations

import os
import warnings as _warnings

import numpy as np

from ._common import (RawParticles, columns_to_particles, fail, parse_floats,
                      scalar_hints_from_lines, support_from_scalars)
from .budget import check_attribute_count, check_declared

EXTENSIONS = (".ply",)
MAGIC = b"ply"

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}


def _ascii_fast(path, warnings):
    """(columns, comments) for an ASCII PLY whose first element is a list-free 'vertex';
    None when the file needs plyfile."""
    with open(path, "rb") as f:
        head = f.read(65536)
        if b"format ascii" not in head.split(b"end_header", 1)[0]:
            return None
        data = head + f.read()
    end = data.find(b"end_header")
    if end < 0:
        return None
    body = data.find(b"\n", end)
    if body < 0:
        return None
    try:
        header = data[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        return None
    if len(header) < 2 or header[1].split()[:2] != ["format", "ascii"]:
        return None
    comments, elements = [], []
    for line in header[2:]:
        tok = line.split()
        if not tok:
            continue
        if tok[0] in ("comment", "obj_info"):
            comments.append(line.split(None, 1)[1] if len(tok) > 1 else "")
        elif tok[0] == "element" and len(tok) == 3:
            elements.append([tok[1], int(tok[2]), []])
        elif tok[0] == "property" and elements:
            if tok[1] == "list" or len(tok) != 3 or tok[1] not in _PLY_TYPES:
                elements[-1][2].append(None)
            else:
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
        else:
            return None
    if not elements or elements[0][0] != "vertex" or None in elements[0][2] or not elements[0][2]:
        return None
    _, count, props = elements[0]
    start = body + 1
    # the end of `count` lines, found with a vectorised newline search
    buf = np.frombuffer(data, np.uint8, len(data) - start, start)
    nl = np.flatnonzero(buf == 10)
    if len(nl) >= count:
        stop = start + (int(nl[count - 1]) if count else 0)
    elif len(nl) == count - 1 and data[start:].strip():
        stop = len(data)                     # last line without a newline
    else:
        return None
    vals = parse_floats(data[start:stop]) if count else np.zeros(0)
    if vals.size != count * len(props):
        return None
    table = vals.reshape(count, len(props))
    columns = [(name, table[:, k].astype(code)) for k, (name, code) in enumerate(props)]
    return columns, comments


_MAX_HEADER = 1 << 20


def _check_header(path):
    """Check what the header declares before plyfile allocates it: every element's rows
    (scalar properties at their size, a list at least its count) against the budget and,
    as at least one byte per binary value or two characters per ASCII value, against the
    size of the file."""
    with open(path, "rb") as f:
        head = f.read(_MAX_HEADER)
    end = head.find(b"end_header")
    if end < 0:
        return                                        # plyfile reports the broken header
    size = os.path.getsize(path)
    text = head[:end].decode("latin-1").splitlines()
    binary = any(line.split()[:2] in (["format", "binary_little_endian"], ["format", "binary_big_endian"])
                 for line in text)
    elements = []                                     # [name, count, bytes per row, values per row]
    for line in text:
        tok = line.split()
        if tok[:1] == ["element"] and len(tok) == 3:
            try:
                elements.append([tok[1], int(tok[2]), 0, 0])
            except ValueError:
                return
        elif tok[:1] == ["property"] and elements and len(tok) >= 3:
            code = _PLY_TYPES.get(tok[2] if tok[1] == "list" else tok[1])
            elements[-1][2] += np.dtype(code).itemsize if code else 1
            elements[-1][3] += 1
    props = sum(e[3] for e in elements)
    check_attribute_count(path, props, "properties in the PLY header")
    declared = sum(max(e[1], 0) * e[2] for e in elements)
    check_declared(path, "the PLY header (" + ", ".join(f"{e[1]:,} {e[0]}" for e in elements) + ")",
                   declared)
    least = sum(max(e[1], 0) * e[3] * (1 if binary else 2) for e in elements)
    if least > size - end:
        fail(path, f"file is truncated: the header declares "
                   + ", ".join(f"{e[1]:,} {e[0]}" for e in elements)
                   + f", at least {least:,} bytes of data, the file has {size - end:,} after the header")


def read(path, warnings: list, **_options) -> RawParticles:
    _check_header(path)
    fast = _ascii_fast(path, warnings)
    if fast is not None:
        columns, comments = fast
        return _result(path, columns, comments, warnings, "ascii")
    try:
        import plyfile
    except ImportError as e:  # pragma: no cover - bundled wheel missing
        fail(path, f"reading PLY needs the 'plyfile' package ({e})")
    try:
        with open(path, "rb") as f, _warnings.catch_warnings():
            _warnings.simplefilter("ignore")          # plyfile/loadtxt chatter on odd lists
            ply = plyfile.PlyData.read(f, mmap=True)
    except (plyfile.PlyHeaderParseError, plyfile.PlyElementParseError) as e:
        fail(path, f"invalid or truncated PLY file: {e}")
    except UnicodeDecodeError:
        fail(path, "corrupt PLY header (non-ASCII bytes before end_header)")
    except (ValueError, EOFError, MemoryError) as e:
        fail(path, f"invalid or truncated PLY file: {type(e).__name__}: {e}")

    element = None
    for el in ply.elements:
        if el.name == "vertex":
            element = el
            break
    if element is None:
        for el in ply.elements:
            if {"x", "y", "z"} <= {p.name for p in el.properties}:
                element = el
                break
    if element is None:
        fail(path, "PLY file has no 'vertex' element (elements: "
                   f"{', '.join(e.name for e in ply.elements) or 'none'})")

    data = element.data
    columns = []
    for prop in element.properties:
        if isinstance(prop, plyfile.PlyListProperty):
            warnings.append(f"{path}: skipped list property '{prop.name}' of element '{element.name}'")
            continue
        # copy out of the memory map (native order), so no view keeps the file mapped
        a = np.asarray(data[prop.name])
        columns.append((prop.name, a.astype(a.dtype.newbyteorder("="), copy=True)))
    if len(data) != element.count:
        fail(path, f"PLY header declares {element.count} vertices, read {len(data)}")
    kind = "ascii" if ply.text else ("binary_big_endian" if ply.byte_order == ">"
                                     else "binary_little_endian")
    comments = list(ply.comments) + list(ply.obj_info)
    del ply, data, element
    return _result(path, columns, comments, warnings, kind)


def _result(path, columns, comments, warnings, kind) -> RawParticles:
    units: dict = {}
    positions, attributes = columns_to_particles(path, columns, warnings, units)
    hints = scalar_hints_from_lines(comments)
    support, src = support_from_scalars(hints)
    meta = {"format": "ply", "ply_format": kind}
    if src:
        meta["support_radius_source"] = f"PLY comment: {src}"
    if units:
        meta["units"] = units
    return RawParticles(positions=positions, attributes=attributes, support_radius=support,
                        metadata=meta)


def has_faces(path) -> bool:
    """Whether a PLY file's header declares a face element with faces (a mesh: the importer
    hands it to Blender's PLY importer instead of reading its vertices as particles). Reads
    the header only; False for anything that is not a readable PLY header (a named pipe or
    a device is never opened: a read could block)."""
    if not os.path.isfile(path):
        return False
    try:
        with open(path, "rb") as f:
            head = f.read(65536)
    except OSError:
        return False
    if not head.startswith(MAGIC):
        return False
    end = head.find(b"end_header")
    for line in head[:end if end >= 0 else len(head)].splitlines():
        words = line.split()
        if len(words) == 3 and words[0] == b"element" and words[1] == b"face":
            try:
                return int(words[2]) > 0
            except ValueError:
                return False
    return False
