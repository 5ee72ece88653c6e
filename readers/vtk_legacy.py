"""Legacy VTK files (``# vtk DataFile Version 2.0 ... 5.1``), ASCII and BINARY.

Own parser (numpy ``frombuffer`` on big-endian blocks, ``fromstring`` on ASCII blocks),
because meshio rejects several files SPH solvers really write.  meshio is only tried for
dataset kinds this parser does not handle (RECTILINEAR_GRID, STRUCTURED_POINTS).

What the solvers write:

* DualSPHysics ``PartVTK`` / ``Part_XXXX.vtk``: ``DATASET POLYDATA``, ``POINTS n float``,
  ``VERTICES n 2n`` (one vertex cell per particle), ``POINT_DATA n`` with the arrays
  ``Idp`` (unsigned_int), ``Vel`` (3 x float), ``Rhop`` (float), ``Type``, ``Mk``
  (unsigned char / short) ... as ``SCALARS``/``VECTORS`` or as a ``FIELD FieldData k`` block.
* SPlisHSPlasH ``ParticleData_<fluid>_<frame>.vtk``: version 4.1, BINARY,
  ``DATASET UNSTRUCTURED_GRID``, ``CELLS n 2n`` + ``CELL_TYPES n`` (all 1 = VTK_VERTEX),
  ``POINT_DATA n``, ``SCALARS id unsigned_int 1`` with ``LOOKUP_TABLE id_table`` (a table
  name that is never defined), then ``FIELD FieldData k`` with one array per exported
  attribute (``velocity 3 n float``, ``density 1 n float`` ...).  ``k`` counts attributes
  the exporter then skipped, so a FIELD block may end (at end of file) before ``k`` arrays;
  that is accepted with a warning.  SPlisHSPlasH writes no smoothing length; density 0 marks
  particles just emitted (left as read).
* VTK 9 writers (version 5.1): cells as ``OFFSETS``/``CONNECTIVITY`` blocks and
  ``METADATA`` blocks after arrays; both are skipped.

Parsing rules: binary data are big-endian and follow their header line's newline directly;
cells are only counted by kind (``metadata["cell_counts"]``; ``read(..., cells=True)`` decodes
them for readers/meshes.py); ``CELL_DATA`` arrays are skipped; ``POINT_DATA n``
must match ``POINTS n``; array names are unescaped (``%20`` -> space).  Dataset-level
``FIELD`` arrays with one value (``TIME``, ``support_radius``, ``h``) become metadata /
support radius.  An array of an unknown data type is skipped with a warning (in BINARY
files the parser re-synchronises at the next section keyword).
"""
from __future__ import annotations

import re

import numpy as np

from ._particles import ParticleDataError
from ._common import (RawParticles, add_cell_counts, cell_counts, read_bytes, fail, native, parse_floats,
                      field_data_metadata, unique_name)
from .budget import check_declared, check_file_size

EXTENSIONS = (".vtk",)
MAGIC = b"# vtk DataFile"

_TYPES = {
    "unsigned_char": "u1", "char": "i1", "signed_char": "i1", "unsigned_short": "u2",
    "short": "i2", "unsigned_int": "u4", "int": "i4", "unsigned_long": "u8", "long": "i8",
    "float": "f4", "double": "f8", "vtkidtype": "i4", "vtktypeint64": "i8",
    "vtktypeuint64": "u8", "vtktypeint32": "i4", "vtktypeuint32": "u4", "vtktypeint16": "i2",
    "vtktypeuint16": "u2", "vtktypeint8": "i1", "vtktypeuint8": "u1", "vtktypefloat32": "f4",
    "vtktypefloat64": "f8", "bit": "bit",
}
_SECTIONS = (b"SCALARS", b"VECTORS", b"NORMALS", b"TENSORS", b"FIELD", b"POINT_DATA",
             b"CELL_DATA", b"METADATA", b"TEXTURE_COORDINATES", b"COLOR_SCALARS",
             b"LOOKUP_TABLE", b"POINTS", b"CELLS", b"CELL_TYPES", b"VERTICES")
_RESYNC = re.compile(rb"\n(?:" + b"|".join(_SECTIONS) + rb")[ \r\n]")
_CELL_KEYS = {"VERTICES", "LINES", "POLYGONS", "TRIANGLE_STRIPS", "CELLS"}
# the VTK cell type each POLYDATA cell block holds (CELLS take theirs from CELL_TYPES)
_POLYDATA_TYPES = {"VERTICES": 2, "LINES": 4, "POLYGONS": 7, "TRIANGLE_STRIPS": 6}


# what _parse's read_array gives for a string array it stepped over (not numbers: nothing stored)
STEPPED_OVER = object()


class Unsupported(Exception):
    """A valid legacy file of a kind this parser leaves to meshio."""


def _unescape(name: str) -> str:
    return re.sub(r"%([0-9A-Fa-f]{2})", lambda m: chr(int(m.group(1), 16)), name)


class _Reader:
    def __init__(self, path, data: bytes, warnings: list):
        self.path = path
        self.data = data
        self.pos = 0
        self.binary = False
        self.warnings = warnings

    # -- lines -------------------------------------------------------------------------
    def _skip_ws(self):
        data, n = self.data, len(self.data)
        p = self.pos
        while p < n and data[p] in b" \t\r\n":
            p += 1
        self.pos = p

    def raw_line(self) -> str | None:
        if self.pos >= len(self.data):
            return None
        end = self.data.find(b"\n", self.pos)
        if end < 0:
            end = len(self.data)
        line = self.data[self.pos:end].decode("latin-1").rstrip("\r")
        self.pos = end + 1
        return line

    def line(self) -> str | None:
        """Next non-blank line (stripped), or None at the end of the file."""
        self._skip_ws()
        line = self.raw_line()
        return None if line is None else line.strip()

    def peek_word(self) -> str:
        p = self.pos
        data, n = self.data, len(self.data)
        while p < n and data[p] in b" \t\r\n":
            p += 1
        m = re.match(rb"[A-Za-z_]+", data[p:p + 32])
        return m.group(0).decode("ascii").upper() if m else ""

    # -- values ------------------------------------------------------------------------
    def values(self, count: int, vtk_type: str, what: str) -> np.ndarray:
        code = _TYPES.get(vtk_type.lower())
        if code is None:
            raise KeyError(vtk_type)
        if count < 0:
            fail(self.path, f"negative count in {what}")
        if self.binary:
            if code == "bit":
                nbytes = (count + 7) // 8
                self._need(nbytes, what)
                bits = np.unpackbits(np.frombuffer(self.data, np.uint8, nbytes, self.pos))[:count]
                self.pos += nbytes
                return bits.astype(np.uint8)
            dt = np.dtype(">" + code)
            nbytes = count * dt.itemsize
            self._need(nbytes, what)
            arr = np.frombuffer(self.data, dt, count, self.pos)
            self.pos += nbytes
            return native(arr)
        return self._ascii_values(count, code, what)

    def _need(self, nbytes: int, what: str):
        have = len(self.data) - self.pos
        if nbytes > have:
            fail(self.path, f"file is truncated: {what} needs {nbytes} bytes of binary data, "
                            f"only {max(have, 0)} left")

    def _ascii_values(self, count: int, code: str, what: str) -> np.ndarray:
        if count == 0:
            return np.zeros(0, dtype=np.float64 if code in ("f4", "f8") else np.int64)
        self._skip_ws()
        data, start = self.data, self.pos
        eol = data.find(b"\n", start)
        eol = len(data) if eol < 0 else eol
        per_line = max(1, len(data[start:eol].split()))
        nlines = -(-count // per_line)
        # find the end of nlines lines with a vectorised newline search
        window = max(4096, (eol - start + 1) * nlines * 2)
        end = None
        while True:
            chunk = np.frombuffer(data, np.uint8, min(len(data) - start, window), start)
            nl = np.flatnonzero(chunk == 10)
            if len(nl) >= nlines:
                end = start + int(nl[nlines - 1])
                break
            if start + window >= len(data):
                end = len(data)
                break
            window *= 2
        vals = parse_floats(data[start:end])
        if vals.size != count:
            # irregular line breaks: count tokens the slow way
            toks = []
            p = start
            while len(toks) < count and p < len(data):
                e = data.find(b"\n", p)
                e = len(data) if e < 0 else e
                toks.extend(data[p:e].split())
                p = e + 1
            if len(toks) < count:
                fail(self.path, f"file is truncated: {what} needs {count} values, found {len(toks)}")
            if len(toks) > count:
                fail(self.path, f"{what}: expected {count} values, the lines hold {len(toks)}")
            vals = parse_floats(b" ".join(toks))
            if vals.size != count:
                fail(self.path, f"{what}: non-numeric value among the {count} values")
            end = p - 1
        self.pos = min(end + 1, len(data))
        if code in ("f4", "f8"):
            return vals
        return vals.astype(np.int64)

    def skip_strings(self, count: int, what: str):
        """Step over ``count`` values of a string array as VTK writes them: in ASCII one per
        line (an empty string an empty line); in BINARY each after a big-endian length whose
        first byte's top two bits say its size (3: the low 6 bits of 1 byte, 2: 14 of 2, 1: 30
        of 4, 0: 8 bytes), vtkDataWriter's encoding."""
        for _ in range(count):
            if not self.binary:
                if self.raw_line() is None:
                    fail(self.path, f"file is truncated: {what} needs {count} strings")
                continue
            self._need(1, what)
            size = {3: 1, 2: 2, 1: 4, 0: 8}[self.data[self.pos] >> 6]
            self._need(size, what)
            length = int.from_bytes(self.data[self.pos:self.pos + size], "big")
            if size < 8:
                length &= (1 << (8 * size - 2)) - 1
            self.pos += size
            self._need(length, what)
            self.pos += length

    def skip_to_section(self):
        m = _RESYNC.search(self.data, self.pos)
        self.pos = m.start() + 1 if m else len(self.data)


def read(path, warnings: list, cells: bool = False, **_options) -> RawParticles:
    """The file's points and point data; ``cells=True`` decodes the cells too
    (``RawParticles.cells``, for readers/meshes.py). ``metadata["cell_counts"]`` always says how
    many vertex, line, surface and volume cells the file holds."""
    check_file_size(path)
    data = read_bytes(path)
    try:
        return _parse(path, data, warnings, cells)
    except Unsupported as e:
        check_declared(path, f"DATASET {str(e).split()[-1]} (its DIMENSIONS and counts)",
                       _meshio_declared_bytes(data))
        return _read_meshio(path, warnings, str(e))


_COUNT_LINES = re.compile(rb"^[ \t]*(DIMENSIONS|POINTS|POINT_DATA|CELL_DATA|[XYZ]_COORDINATES)"
                          rb"[ \t]+(\d+)(?:[ \t]+(\d+)[ \t]+(\d+))?", re.M | re.I)


def _meshio_declared_bytes(data: bytes) -> int:
    """Bytes of the points (3 float64 each, as meshio builds them) of the largest count any
    header line declares, for the dataset kinds left to meshio: a 111-byte STRUCTURED_POINTS
    file can declare DIMENSIONS 700 700 700."""
    largest = 0
    for m in _COUNT_LINES.finditer(data):
        numbers = [int(g) for g in m.groups()[1:] if g is not None]
        largest = max(largest, int(np.prod(numbers, dtype=np.float64)))
    return largest * 8 * 3


def _flat_cells(path, flat: np.ndarray, n: int, what: str):
    """(offsets, connectivity) of the legacy layout ``k i_1 .. i_k`` per cell."""
    flat = np.asarray(flat, np.int64)
    if n == 0:
        return np.zeros(1, np.int64), np.zeros(0, np.int64)
    k = int(flat[0]) if len(flat) else -1
    if k >= 0 and len(flat) == n * (k + 1) and (flat[::k + 1] == k).all():     # one cell size
        return np.arange(n + 1, dtype=np.int64) * k, flat.reshape(n, k + 1)[:, 1:].reshape(-1)
    starts, p = np.empty(n, np.int64), 0
    for c in range(n):                        # mixed sizes: walk the counts
        if p >= len(flat) or flat[p] < 0:
            fail(path, f"{what}: cell {c} runs past the {len(flat)} values the block declares")
        starts[c] = p
        p += int(flat[p]) + 1
    if p != len(flat):
        fail(path, f"{what}: the {n} cells use {p} values, the block declares {len(flat)}")
    sizes = flat[starts]
    keep = np.ones(len(flat), bool)
    keep[starts] = False
    return np.concatenate([[0], np.cumsum(sizes)]), flat[keep]


def _parse(path, data: bytes, warnings: list, keep_cells: bool = False) -> RawParticles:
    r = _Reader(path, data, warnings)
    first = r.raw_line()
    if first is None or not first.startswith("# vtk DataFile"):
        fail(path, "not a legacy VTK file (first line must start with '# vtk DataFile')")
    version = first.split("Version")[-1].strip() if "Version" in first else "?"
    title = r.raw_line()
    if title is None:
        fail(path, "file is truncated after the first line")
    fmt = r.line()
    if fmt is None:
        fail(path, "file is truncated: no ASCII/BINARY line")
    if fmt.upper() == "BINARY":
        r.binary = True
    elif fmt.upper() != "ASCII":
        fail(path, f"third line must be ASCII or BINARY, got {fmt[:40]!r}")

    positions = None
    npoints = None
    section = None            # None, "point", "cell"
    section_n = 0
    attributes: dict = {}
    field_scalars: dict = {}
    dataset = None
    counts = None             # cells per dimension (metadata "cell_counts")
    blocks = []               # [types, offsets, connectivity] per cell block (keep_cells)

    def add(name, arr, ncomp):
        name = _unescape(name)
        arr = arr.reshape(-1, ncomp) if ncomp > 1 else arr
        if section != "point":
            return
        attributes[unique_name(name, attributes)] = arr

    def need_section(kw):
        if section is None:
            fail(path, f"{kw} outside POINT_DATA / CELL_DATA")

    def read_array(kw, name, vtk_type, count, ncomp):
        """The values; STEPPED_OVER for a string array (the arrays after it are read), None
        for one of an unknown type (skipped to the next section's keyword)."""
        if vtk_type.lower() in ("string", "utf8_string"):
            r.skip_strings(count * ncomp, f"{kw} '{_unescape(name)}'")
            warnings.append(f"{path}: skipped {kw} '{_unescape(name)}' of strings")
            return STEPPED_OVER
        try:
            return r.values(count * ncomp, vtk_type, f"{kw} '{_unescape(name)}'")
        except KeyError:
            warnings.append(f"{path}: skipped {kw} '{_unescape(name)}' of unknown type '{vtk_type}'")
            r.skip_to_section()
            return None

    while True:
        line = r.line()
        if line is None:
            break
        tok = line.split()
        kw = tok[0].upper()
        try:
            if kw == "DATASET":
                dataset = tok[1].upper() if len(tok) > 1 else ""
                if dataset not in ("POLYDATA", "UNSTRUCTURED_GRID", "STRUCTURED_GRID"):
                    raise Unsupported(f"DATASET {dataset}")
            elif kw == "POINTS":
                npoints = int(tok[1])
                vals = r.values(npoints * 3, tok[2], "POINTS")
                positions = vals.reshape(npoints, 3)
            elif kw in ("DIMENSIONS", "ORIGIN", "SPACING", "ASPECT_RATIO"):
                pass
            elif kw in _CELL_KEYS:
                n, size = int(tok[1]), int(tok[2])
                if r.peek_word() == "OFFSETS":           # version 5.1 layout: n = cells + 1
                    off = r.line().split()
                    offsets = r.values(n, off[1] if len(off) > 1 else "vtktypeint64", f"{kw} OFFSETS")
                    con = r.line()
                    if con is None or not con.upper().startswith("CONNECTIVITY"):
                        fail(path, f"{kw}: OFFSETS not followed by CONNECTIVITY")
                    con = con.split()
                    connectivity = r.values(size, con[1] if len(con) > 1 else "vtktypeint64", f"{kw} CONNECTIVITY")
                    ncells = max(n - 1, 0)
                    cells = (np.asarray(offsets, np.int64), np.asarray(connectivity, np.int64)) if keep_cells else None
                else:
                    flat = r.values(size, "int", kw)
                    ncells = n
                    cells = _flat_cells(path, flat, n, kw) if keep_cells else None
                if kw in _POLYDATA_TYPES:
                    one = cell_counts([_POLYDATA_TYPES[kw]])
                    counts = add_cell_counts(counts, {k: v * ncells for k, v in one.items()})
                    if cells is not None:
                        blocks.append([np.full(ncells, _POLYDATA_TYPES[kw], np.int64), *cells])
                elif cells is not None:
                    blocks.append([None, *cells])          # types follow in CELL_TYPES
            elif kw == "CELL_TYPES":
                types = r.values(int(tok[1]), "int", "CELL_TYPES")
                counts = add_cell_counts(counts, cell_counts(types))
                pending = [b for b in blocks if b[0] is None]
                if pending:
                    if len(pending[0][1]) - 1 != len(types):
                        fail(path, f"wrong counts: CELL_TYPES {len(types)} for {len(pending[0][1]) - 1} CELLS")
                    pending[0][0] = np.asarray(types, np.int64)
            elif kw in ("POINT_DATA", "CELL_DATA"):
                section = "point" if kw == "POINT_DATA" else "cell"
                section_n = int(tok[1])
                if section == "point":
                    if npoints is None:
                        fail(path, "POINT_DATA before POINTS")
                    if section_n != npoints:
                        fail(path, f"wrong counts: POINT_DATA {section_n} but POINTS {npoints}")
            elif kw == "SCALARS":
                need_section(kw)
                name, vtk_type = tok[1], tok[2]
                ncomp = int(tok[3]) if len(tok) > 3 else 1
                if r.peek_word() == "LOOKUP_TABLE":
                    r.line()
                arr = read_array(kw, name, vtk_type, section_n, ncomp)
                if isinstance(arr, np.ndarray):
                    add(name, arr, ncomp)
            elif kw == "LOOKUP_TABLE":               # a table definition: name size
                size = int(tok[2]) if len(tok) > 2 else 0
                r.values(size * 4, "unsigned_char" if r.binary else "float", "LOOKUP_TABLE")
            elif kw == "COLOR_SCALARS":
                need_section(kw)
                nv = int(tok[2])
                arr = r.values(section_n * nv, "unsigned_char" if r.binary else "float", kw)
                add(tok[1], arr, nv)
            elif kw in ("VECTORS", "NORMALS"):
                need_section(kw)
                arr = read_array(kw, tok[1], tok[2], section_n, 3)
                if isinstance(arr, np.ndarray):
                    add(tok[1], arr, 3)
            elif kw in ("TENSORS", "TENSORS6"):
                need_section(kw)
                nc = 9 if kw == "TENSORS" else 6
                arr = read_array(kw, tok[1], tok[2], section_n, nc)
                if isinstance(arr, np.ndarray):
                    add(tok[1], arr, nc)
            elif kw == "TEXTURE_COORDINATES":
                need_section(kw)
                dim = int(tok[2])
                arr = read_array(kw, tok[1], tok[3], section_n, dim)
                if isinstance(arr, np.ndarray):
                    add(tok[1], arr, dim)
            elif kw == "FIELD":
                narrays = int(tok[2])
                for k in range(narrays):
                    head = r.line()
                    if head is None:
                        warnings.append(f"{path}: FIELD '{tok[1]}' declares {narrays} arrays, "
                                        f"the file ends after {k}")
                        break
                    h = head.split()
                    if h[0].upper() == "NULL_ARRAY":
                        continue
                    if h[0].upper() == "METADATA":
                        _skip_metadata(r)
                        head = r.line()
                        if head is None:
                            break
                        h = head.split()
                    if len(h) < 4:
                        fail(path, f"bad FIELD array header {head[:60]!r}")
                    aname, ncomp, ntup, atype = h[0], int(h[1]), int(h[2]), h[3]
                    arr = read_array("FIELD array", aname, atype, ntup, ncomp)
                    if arr is STEPPED_OVER:
                        continue                      # the next array follows it
                    if arr is None:
                        break
                    if section is None:               # dataset-level field data
                        if arr.size == 1:
                            field_scalars[_unescape(aname)] = float(arr[0])
                        continue
                    if ntup != section_n:
                        if section == "point":
                            fail(path, f"wrong counts: FIELD array '{_unescape(aname)}' has "
                                       f"{ntup} tuples for {section_n} points")
                        continue
                    add(aname, arr, ncomp)
            elif kw == "METADATA":
                _skip_metadata(r)
            else:
                fail(path, f"unexpected line {line[:60]!r}")
        except ParticleDataError:
            raise
        except KeyError as e:
            fail(path, f"unknown data type {e.args[0]!r} in line {line[:60]!r}")
        except (IndexError, ValueError) as e:
            fail(path, f"malformed line {line[:60]!r}: {e}")

    if positions is None:
        if dataset is None:
            fail(path, "no DATASET / POINTS section")
        fail(path, "no POINTS section")
    meta = {"format": "vtk", "vtk_version": version, "vtk_encoding": fmt.upper(),
            "dataset": dataset, "title": title.strip(), "cell_counts": add_cell_counts(counts, {})}
    support = field_data_metadata(meta, field_scalars, "field data")
    if keep_cells and any(b[0] is None for b in blocks):
        fail(path, "CELLS without CELL_TYPES")
    return RawParticles(positions=positions, attributes=attributes, support_radius=support,
                        metadata=meta, cells=[tuple(b) for b in blocks] if keep_cells else None)


def _skip_metadata(r: _Reader):
    """A METADATA block ends with an empty line."""
    while True:
        line = r.raw_line()
        if line is None or not line.strip():
            return


def _read_meshio(path, warnings, why: str) -> RawParticles:
    try:
        import meshio
    except ImportError:  # pragma: no cover
        fail(path, f"legacy VTK {why} is not supported (and meshio is not available)")
    try:
        mesh = meshio.vtk.read(path)
    except (Exception, SystemExit) as e:  # meshio raises many types (meshio.read even exits)
        fail(path, f"legacy VTK {why}: not supported by the built-in parser, meshio failed: {e}")
    warnings.append(f"{path}: {why} read through meshio")
    attrs = {}
    for k, v in mesh.point_data.items():
        v = native(np.asarray(v))
        attrs[k] = v.reshape(len(v)) if v.ndim == 2 and v.shape[1] == 1 else v
    return RawParticles(positions=np.asarray(mesh.points)[:, :3] if mesh.points.shape[1] >= 3
                        else np.c_[mesh.points, np.zeros((len(mesh.points), 3 - mesh.points.shape[1]))],
                        attributes=attrs, metadata={"format": "vtk", "reader": "meshio"})
