"""VTK XML files: ``.vtu`` (UnstructuredGrid), ``.vtp`` (PolyData), ``.vts`` (StructuredGrid).

Own parser (``xml.etree`` for the header, numpy ``frombuffer`` for the data): meshio has no
VTP reader at all and builds cell arrays nobody needs for particles, so one parser serves
VTU and VTP alike.  ``Points`` and ``PointData`` of each ``Piece`` are read (pieces are
concatenated); of the cells only their kinds are counted (``metadata["cell_counts"]``: a file
of surface cells is a mesh, readers/meshes.py), and ``read(..., cells=True)`` decodes them.

Encodings (all of those VTK writes):

* ``format="ascii"``: whitespace-separated numbers inside the DataArray.
* ``format="binary"``: base64 inside the DataArray; uncompressed = ``[nbytes][data]``,
  compressed = ``[nblocks][blocksize][lastblocksize][csize_1..n]`` + compressed blocks.
  Header and data may be one base64 stream or two (VTK writes the header separately);
  both are accepted.
* ``format="appended"`` + ``<AppendedData encoding="raw">_...``: the same layouts as raw
  bytes at ``offset`` after the ``_``; ``encoding="base64"``: per-array base64 text.
* ``header_type`` UInt32 (default) or UInt64; ``byte_order`` LittleEndian / BigEndian;
  ``compressor`` vtkZLibDataCompressor or vtkLZMADataCompressor (stdlib); LZ4 needs the
  ``lz4`` package, which is not bundled: such files are rejected with a message.

What the solvers write: GPUSPH (``PART_00000.vtp``; older versions ``.vtu``) appended raw,
UInt32 headers, native byte order, ``Position`` as Float64 x 3, ``Velocity``, ``Pressure``,
``Density``, ``Mass``, ``Part type`` (UInt8), ``Part flags``, ``Fluid number`` (UInt8, only
with several fluids), ``Part id`` ...; GPUSPH files end in ``</AppendedData>`` only after
the data, so the parser does not rely on a closing tag.  ParaView / meshio write inline
binary (optionally zlib) or appended data.

``FieldData`` arrays with one value (``TimeValue``, ``support_radius``, ``h``) become
metadata / support radius.  DataArrays of type String, Bit or unknown types are skipped with
a warning.
"""
from __future__ import annotations

import base64
import binascii
import bisect
import lzma
import re
import warnings as _warnings
import xml.etree.ElementTree as ET
import zlib

import numpy as np

from ._particles import ParticleDataError
from ._common import (RawParticles, add_cell_counts, cell_counts, read_bytes, fail, native, parse_floats,
                      field_data_metadata, unique_name)
from .budget import check_declared, check_file_size

EXTENSIONS = (".vtu", ".vtp", ".vts")

_TYPES = {"Int8": "i1", "UInt8": "u1", "Int16": "i2", "UInt16": "u2", "Int32": "i4",
          "UInt32": "u4", "Int64": "i8", "UInt64": "u8", "Float32": "f4", "Float64": "f8"}
_DATASETS = ("UnstructuredGrid", "PolyData", "StructuredGrid")
# VTK writes a few dozen elements; millions of tiny ones only inflate the parsed tree
MAX_XML_ELEMENTS = 100_000
# bytes of XML handed to the parser at a time (parse_xml)
_FEED_BYTES = 1 << 16


def looks_like(head: bytes) -> bool:
    h = head.lstrip()
    return h.startswith(b"<?xml") and b"<VTKFile" in head or h.startswith(b"<VTKFile")


class _Ctx:
    def __init__(self, path, root, appended, appended_encoding, ascii_values: dict):
        self.path = path
        self.ascii_values = ascii_values        # ASCII DataArray element -> its numbers (parse_xml)
        order = root.get("byte_order", "LittleEndian")
        self.bo = ">" if order == "BigEndian" else "<"
        ht = root.get("header_type", "UInt32")
        if ht not in ("UInt32", "UInt64"):
            fail(path, f"unsupported header_type {ht!r}")
        self.hdt = np.dtype(self.bo + ("u4" if ht == "UInt32" else "u8"))
        comp = root.get("compressor")
        self.compressor = comp
        if comp in (None, "", "vtkZLibDataCompressor", "vtkLZMADataCompressor"):
            pass
        elif comp == "vtkLZ4DataCompressor":
            try:
                import lz4.block  # noqa: F401  (not bundled; works where installed)
                self._lz4 = lz4.block
            except ImportError:
                fail(path, "LZ4-compressed VTK XML needs the 'lz4' package, which is not "
                           "bundled; re-save with zlib compression or none")
        else:
            fail(path, f"unknown compressor {comp!r}")
        self.appended = appended
        self.appended_encoding = appended_encoding

    # -- raw byte layouts ---------------------------------------------------------------
    def _blocks(self, buf, pos: int, what: str, expect: int | None) -> bytes:
        """The decompressed bytes of a block-compressed array whose header is at ``pos``.
        The header's sizes are checked against ``expect`` (the bytes the point count says,
        None when unknown) and the budget before anything is inflated, and no block may
        inflate past the size its header gives."""
        hs = self.hdt.itemsize
        self._need(buf, pos, 3 * hs, what)
        nb, bsize, lsize = (int(v) for v in np.frombuffer(buf, self.hdt, 3, pos))
        declared = bsize * (nb - 1) + (lsize if lsize else bsize) if nb else 0
        if expect is not None and declared != expect:
            fail(self.path, f"wrong counts: {what}: the compression header declares {declared} "
                            f"bytes, the point count needs {expect}")
        check_declared(self.path, f"{what} (compression header)", declared)
        self._need(buf, pos, (3 + nb) * hs, what)
        csizes = np.frombuffer(buf, self.hdt, nb, pos + 3 * hs).astype(np.int64)
        p = pos + (3 + nb) * hs
        total = int(csizes.sum())
        self._need(buf, p, total, what)
        out = bytearray()                       # writable, so frombuffer arrays are too
        for k, cs in enumerate(csizes):
            cs = int(cs)
            size = lsize if k == nb - 1 and lsize else bsize
            block = self._decomp(buf[p:p + cs], size)
            if len(block) != size:
                fail(self.path, f"{what}: block {k} decompressed to {len(block)} bytes, header says {size}")
            out += block
            p += cs
        return out

    def _decomp(self, b: bytes, size: int) -> bytes:
        """One block, inflated to at most ``size`` + 1 bytes (one more shows an overflow)."""
        try:
            if self.compressor == "vtkZLibDataCompressor":
                return zlib.decompressobj().decompress(b, size + 1)
            if self.compressor == "vtkLZMADataCompressor":
                return lzma.LZMADecompressor().decompress(b, max_length=size + 1)
            return self._lz4.decompress(b, uncompressed_size=size)  # pragma: no cover
        except (zlib.error, lzma.LZMAError) as e:
            fail(self.path, f"compressed data are corrupt ({self.compressor}): {e}")
        except Exception as e:  # noqa: BLE001 - lz4's own error types  # pragma: no cover
            fail(self.path, f"compressed data are corrupt ({self.compressor}): {e}")

    def _need(self, buf, pos, n, what):
        if pos + n > len(buf):
            fail(self.path, f"file is truncated: {what} needs {n} bytes at offset {pos}, "
                            f"data holds {max(len(buf) - pos, 0)}")

    def check_extent(self, buf, pos: int, what: str, room: int | None = None):
        """Fail when the raw appended block at ``pos`` runs past the end of the data. ``room``:
        the bytes to the next block, which an uncompressed block's header may overstate (as
        GPUSPH's does: raw_array)."""
        hs = self.hdt.itemsize
        if pos < 0:
            fail(self.path, f"{what}: negative offset")
        if self.compressor:
            self._need(buf, pos, 3 * hs, what)
            nb = int(np.frombuffer(buf, self.hdt, 1, pos)[0])
            self._need(buf, pos, (3 + nb) * hs, what)
            total = int(np.frombuffer(buf, self.hdt, nb, pos + 3 * hs).astype(np.int64).sum())
            self._need(buf, pos + (3 + nb) * hs, total, what)
        else:
            self._need(buf, pos, hs, what)
            nbytes = int(np.frombuffer(buf, self.hdt, 1, pos)[0])
            self._need(buf, pos + hs, nbytes if room is None else min(nbytes, room - hs), what)

    def raw_array(self, buf, pos: int, what: str, expect: int | None = None) -> bytes:
        if self.compressor:
            return self._blocks(buf, pos, what, expect)
        hs = self.hdt.itemsize
        self._need(buf, pos, hs, what)
        nbytes = int(np.frombuffer(buf, self.hdt, 1, pos)[0])
        if expect is not None:
            # GPUSPH's VTKWriter writes the header of its 3-vector arrays (Position, Velocity)
            # as the bytes of 4-vectors while it writes 3; VTK reads what the count needs
            nbytes = min(nbytes, expect)
        self._need(buf, pos + hs, nbytes, what)
        return buf[pos + hs:pos + hs + nbytes]

    # -- base64 -------------------------------------------------------------------------
    def b64_array(self, text: bytes, what: str, expect: int | None = None) -> bytes:
        hs = self.hdt.itemsize
        if self.compressor:
            first = _b64(text[:4 * hs], self.path, what)          # 3 header words, no padding
            if len(first) < 3 * hs:
                fail(self.path, f"file is truncated: {what} base64 header")
            nb = int(np.frombuffer(first, self.hdt, 1)[0])
            hbytes = (3 + nb) * hs
            head, rest = _b64_two_part(text, hbytes, self.path, what,
                                       lambda h: int(np.frombuffer(h, self.hdt, nb, 3 * hs)
                                                     .astype(np.int64).sum()))
            return self._blocks(head + rest, 0, what, expect)
        head, body = _b64_two_part(text, hs, self.path, what,
                                   lambda h: int(np.frombuffer(h, self.hdt, 1)[0]))
        return body


def _b64(text: bytes, path, what) -> bytes:
    try:
        return base64.b64decode(text)
    except (binascii.Error, ValueError) as e:
        fail(path, f"{what}: invalid base64 data ({e})")


def _b64_two_part(text: bytes, n1: int, path, what, n2_of):
    """Decode ``n1`` header bytes and the ``n2_of(header)`` bytes after them, whether the
    writer encoded them as one base64 stream or as two."""
    c1 = -(-n1 // 3) * 4
    part1 = bytes(text[:c1])
    first = _b64(part1, path, what)         # the header's groups: its bytes either way
    head = first[:n1]
    if len(head) < n1:
        fail(path, f"file is truncated: {what} base64 header")
    n2 = n2_of(head)
    # two streams: the header's own padded to a whole group (it decodes to n1 bytes, no more;
    # one stream of a header and 1-2 bytes of data ends in padding within the same group:
    # "AQAAAAA=" is 4 bytes of header and 1 of data); a header of whole groups reads either way
    if n1 % 3 == 0 or (b"=" in part1 and len(first) <= n1):
        body = _b64(text[c1:c1 + -(-n2 // 3) * 4], path, what)[:n2]
    else:
        body = _b64(text[:-(-(n1 + n2) // 3) * 4], path, what)[n1:n1 + n2]
    if len(body) < n2:
        fail(path, f"file is truncated: {what} has {len(body)} of {n2} bytes")
    return head, body


def _split_appended(path, data: bytes):
    """(xml bytes, appended buffer or None, encoding)."""
    idx = data.find(b"<AppendedData")
    if idx < 0:
        return data, None, None
    tag_end = data.find(b">", idx)
    if tag_end < 0:
        fail(path, "truncated <AppendedData> tag")
    tag = data[idx:tag_end].decode("latin-1")
    m = re.search(r"encoding\s*=\s*[\"']([^\"']+)[\"']", tag)
    enc = m.group(1) if m else "raw"
    us = data.find(b"_", tag_end)
    if us < 0:
        fail(path, "appended data has no '_' start marker")
    xml = data[:idx] + b"</VTKFile>"
    if enc == "raw":
        return xml, memoryview(data)[us + 1:], "raw"
    end = data.find(b"</AppendedData", us)
    text = data[us + 1:end if end >= 0 else len(data)]
    return xml, text, enc


class _AsciiValues:
    """The numbers of one ASCII DataArray, parsed as the XML parser hands its text over, a chunk
    at a time: its text is never held whole (nor its tree text, nor a bytes copy), so an ASCII
    file reads within the file-size copies that check_file_size counts, as a binary one does.
    Parsing stops at the first field that is not a number (the array then holds fewer values
    than its count says, which _array reports)."""

    CHUNK_CHARS = 1 << 16            # expat hands a line at a time: ~10x its text in str objects

    def __init__(self, code: str):
        self.parse_dtype = np.float64 if code[0] == "f" else np.int64
        self.dtype = np.dtype(code)
        self.pending, self.size, self.parts, self.stopped = [], 0, [], False

    def feed(self, text: str):
        if self.stopped:
            return
        self.pending.append(text)
        self.size += len(text)
        if self.size >= self.CHUNK_CHARS:
            self._flush(final=False)

    def _flush(self, final: bool):
        text = "".join(self.pending)
        cut = len(text) if final else max(text.rfind(" "), text.rfind("\n"), text.rfind("\t"), 0)
        head, tail = text[:cut], text[cut:]
        self.pending, self.size = [tail], len(tail)
        if not head or head.isspace():
            return
        with _warnings.catch_warnings():
            _warnings.simplefilter("error")          # numpy 1.x warns where 2.x raises
            try:
                values = np.fromstring(head, dtype=self.parse_dtype, sep=" ")
            except (DeprecationWarning, ValueError):
                values, self.stopped = parse_floats(head, dtype=self.parse_dtype), True
        self.parts.append(values.astype(self.dtype))

    def values(self) -> np.ndarray:
        self._flush(final=True)
        return np.concatenate(self.parts) if self.parts else np.zeros(0, self.dtype)


class _CountingBuilder(ET.TreeBuilder):
    """A tree builder that refuses documents of more than MAX_XML_ELEMENTS elements and parses
    the text of ASCII DataArrays as it comes (``ascii_values``: element -> numbers). Elements
    inside a DataArray (ParaView's <InformationKey> ranges before the numbers) keep their own
    text: only the DataArray's is its data."""

    def __init__(self, path):
        super().__init__()
        self.path, self.count = path, 0
        self.ascii_values, self._ascii, self._ascii_element, self._inside = {}, None, None, 0

    def start(self, tag, attrs):
        self.count += 1
        if self.count > MAX_XML_ELEMENTS:
            fail(self.path, f"more than {MAX_XML_ELEMENTS:,} XML elements: not a VTK file's header")
        element = super().start(tag, attrs)
        if self._ascii is not None:               # an element inside the ASCII DataArray
            self._inside += 1
            return element
        code = _TYPES.get(attrs.get("type", ""))
        if tag == "DataArray" and attrs.get("format", "ascii") == "ascii" and code is not None:
            self._ascii, self._ascii_element = _AsciiValues(code), element
        return element

    def data(self, text):
        if self._ascii is not None and not self._inside:
            self._ascii.feed(text)
        else:
            super().data(text)

    def end(self, tag):
        if self._inside:
            self._inside -= 1
        elif tag == "DataArray" and self._ascii is not None:
            self.ascii_values[self._ascii_element] = self._ascii.values()
            self._ascii = None
        return super().end(tag)


def parse_xml(path, xml, ascii_values: dict | None = None):
    """The element tree of a VTK XML document (at most MAX_XML_ELEMENTS elements), or
    ParticleDataError naming ``path``. ``xml`` is fed a slice at a time (no copy of it whole);
    the numbers of its ASCII DataArrays go to ``ascii_values`` (element -> array) instead of
    their text to the tree."""
    builder = _CountingBuilder(path)
    parser = ET.XMLParser(target=builder)
    view = memoryview(xml)
    try:
        for start in range(0, len(view), _FEED_BYTES):
            parser.feed(bytes(view[start:start + _FEED_BYTES]))
        root = parser.close()
    except ET.ParseError as e:
        fail(path, f"malformed or truncated XML: {e}")
    finally:
        view.release()
    if ascii_values is not None:
        ascii_values.update(builder.ascii_values)
    return root


def _piece_points(path, piece, pi: int, kind: str) -> int:
    """NumberOfPoints of a piece (a StructuredGrid's from its Extent)."""
    try:
        npts = int(piece.get("NumberOfPoints", ""))
    except ValueError:
        if kind != "StructuredGrid":
            fail(path, f"Piece {pi} has no NumberOfPoints")
        try:
            ext = [int(v) for v in piece.get("Extent", "0 0 0 0 0 0").split()]
            npts = (ext[1] - ext[0] + 1) * (ext[3] - ext[2] + 1) * (ext[5] - ext[4] + 1)
        except (ValueError, IndexError):
            fail(path, f"Piece {pi}: bad Extent {piece.get('Extent')!r}")
    if npts < 0:
        fail(path, f"Piece {pi}: negative NumberOfPoints")
    return npts


def _declared_bytes(path, pieces, kind: str) -> int:
    """Bytes the pieces' point counts and DataArray types declare for points and point data."""
    total = 0
    for pi, piece in enumerate(pieces):
        npts = _piece_points(path, piece, pi, kind)
        arrays = [da for group in ("Points", "PointData") for el in piece.findall(group)
                  for da in el.findall("DataArray")]
        for da in arrays:
            code = _TYPES.get(da.get("type", ""))
            try:
                ncomp = max(int(da.get("NumberOfComponents", "1")), 1)
            except ValueError:
                ncomp = 1
            total += npts * ncomp * (np.dtype(code).itemsize if code else 0)
    return total


# PolyData's cell blocks and the VTK cell type each holds
_POLY_BLOCKS = (("Verts", "NumberOfVerts", 2), ("Lines", "NumberOfLines", 4),
                ("Strips", "NumberOfStrips", 6), ("Polys", "NumberOfPolys", 7))


def _count(piece, attribute: str) -> int:
    try:
        return max(int(piece.get(attribute, "0")), 0)
    except ValueError:
        return 0


def _cell_array(ctx, block, name: str, pi: int, warnings: list):
    da = next((d for d in block.findall("DataArray") if d.get("Name") == name), None)
    if da is None:
        fail(ctx.path, f"Piece {pi}: <{block.tag}> has no '{name}' array")
    arr = _array(ctx, da, None, warnings, f"Piece {pi} {block.tag} {name}")
    if arr is None:
        fail(ctx.path, f"Piece {pi}: {block.tag} {name} of unsupported type {da.get('type')!r}")
    return np.asarray(arr, np.int64).reshape(-1)


def _piece_cells(ctx, piece, pi: int, kind: str, first_point: int, keep: bool, warnings: list):
    """(cell counts, [(types, offsets, connectivity)]) of one piece; the blocks only when
    ``keep`` (their point indices shifted by the points of the pieces before)."""
    counts, blocks = add_cell_counts(None, {}), []
    if kind == "UnstructuredGrid":
        cells = piece.find("Cells")
        if _count(piece, "NumberOfCells") == 0 or cells is None:
            return counts, blocks
        types = _cell_array(ctx, cells, "types", pi, warnings)
        parts = [(types, cells)]
    elif kind == "PolyData":
        parts = []
        for tag, attribute, code in _POLY_BLOCKS:
            n, block = _count(piece, attribute), piece.find(tag)
            if n and block is not None:
                parts.append((np.full(n, code, np.int64), block))
    else:
        return counts, blocks
    for types, block in parts:
        counts = add_cell_counts(counts, cell_counts(types))
        if not keep:
            continue
        ends = _cell_array(ctx, block, "offsets", pi, warnings)
        connectivity = _cell_array(ctx, block, "connectivity", pi, warnings)
        if len(ends) != len(types):
            fail(ctx.path, f"wrong counts: Piece {pi} {block.tag} has {len(ends)} offsets for {len(types)} cells")
        blocks.append((types, np.concatenate([[0], ends]), connectivity + first_point))
    return counts, blocks


def read(path, warnings: list, cells: bool = False, **_options) -> RawParticles:
    """The file's points and point data; ``cells=True`` decodes the cells too."""
    check_file_size(path)
    data = read_bytes(path)
    if not looks_like(data[:1024]):
        fail(path, "not a VTK XML file (no <VTKFile> element)")
    xml, appended, enc = _split_appended(path, data)
    ascii_values = {}
    root = parse_xml(path, xml, ascii_values)
    del xml, data                   # kept by ``appended`` where its arrays are read from it
    if root.tag != "VTKFile":
        fail(path, f"root element is <{root.tag}>, not <VTKFile>")
    kind = root.get("type", "")
    if kind.startswith("P") and kind[1:] in _DATASETS:
        fail(path, f"parallel VTK file ({kind}): open one of its piece files instead")
    if kind not in _DATASETS:
        fail(path, f"VTK XML type {kind!r} holds no particles (supported: {', '.join(_DATASETS)})")
    ds = root.find(kind)
    if ds is None:
        fail(path, f"no <{kind}> element")
    ctx = _Ctx(path, root, appended, enc, ascii_values)
    if appended is not None and enc not in ("raw", "base64"):
        fail(path, f"unknown AppendedData encoding {enc!r}")
    if appended is not None and enc == "raw":
        # a file cut short (still being written) loses its last arrays: check them all,
        # including the cell arrays we do not otherwise read
        offsets = {}
        for da in root.iter("DataArray"):
            if da.get("format") == "appended":
                try:
                    offsets[da] = int(da.get("offset", ""))
                except ValueError:
                    fail(path, f"DataArray '{da.get('Name')}' without a valid offset")
        starts = sorted(set(offsets.values()))
        for da, off in offsets.items():
            later = starts[bisect.bisect_right(starts, off):]
            ctx.check_extent(appended, off, f"DataArray '{da.get('Name')}'", later[0] - off if later else None)

    meta = {"format": "vtp" if kind == "PolyData" else "vtu" if kind == "UnstructuredGrid" else "vts",
            "vtk_type": kind, "byte_order": root.get("byte_order", "LittleEndian"),
            "compressor": ctx.compressor}
    field_scalars = {}
    fd = ds.find("FieldData")
    if fd is not None:
        for da in fd.findall("DataArray"):
            try:
                arr = _array(ctx, da, None, warnings, "FieldData")
            except ParticleDataError:
                warnings.append(f"{path}: unreadable FieldData array '{da.get('Name')}' skipped")
                continue
            if arr is not None and arr.size == 1:
                field_scalars[da.get("Name", "")] = float(arr.reshape(-1)[0])

    pieces = ds.findall("Piece")
    if not pieces:
        fail(path, f"<{kind}> has no <Piece>")
    check_declared(path, f"NumberOfPoints of its {len(pieces)} piece(s)", _declared_bytes(path, pieces, kind))
    all_pos, all_attrs, order = [], [], []
    counts, blocks, first_point = add_cell_counts(None, {}), [], 0
    for pi, piece in enumerate(pieces):
        npts = _piece_points(path, piece, pi, kind)
        piece_counts, piece_blocks = _piece_cells(ctx, piece, pi, kind, first_point, cells, warnings)
        counts = add_cell_counts(counts, piece_counts)
        blocks += piece_blocks
        first_point += npts
        pts = piece.find("Points")
        if pts is None or pts.find("DataArray") is None:
            if npts == 0:
                all_pos.append(np.zeros((0, 3), np.float32))
                all_attrs.append({})
                continue
            fail(path, f"Piece {pi} has no <Points> data")
        pda = pts.find("DataArray")
        p = _array(ctx, pda, npts, warnings, f"Piece {pi} Points")
        if p is None:
            fail(path, f"Piece {pi}: points of unsupported type {pda.get('type')!r}")
        if p.ndim != 2 or p.shape[1] != 3:
            fail(path, f"Piece {pi}: points have {p.shape[1] if p.ndim == 2 else 1} components, need 3")
        all_pos.append(p)
        attrs = {}
        pd = piece.find("PointData")
        if pd is not None:
            for da in pd.findall("DataArray"):
                name = da.get("Name") or f"array{len(attrs)}"
                arr = _array(ctx, da, npts, warnings, f"PointData '{name}'")
                if arr is None:
                    continue
                name = unique_name(name, attrs)
                attrs[name] = arr
                if pi == 0:
                    order.append(name)
        all_attrs.append(attrs)

    positions = np.concatenate(all_pos) if len(all_pos) > 1 else all_pos[0]
    attributes = {}
    if len(all_attrs) == 1:
        attributes = all_attrs[0]
    else:
        names = [n for n in order if all(n in a for a in all_attrs)]
        for n in set().union(*[set(a) for a in all_attrs]) - set(names):
            warnings.append(f"{path}: PointData '{n}' missing from some pieces: skipped")
        for n in names:
            parts = [a[n] for a in all_attrs]
            if len({(p.shape[1:], p.dtype) for p in parts}) != 1:
                warnings.append(f"{path}: PointData '{n}' differs in shape/type between pieces: skipped")
                continue
            attributes[n] = np.concatenate(parts)
        meta["pieces"] = len(all_attrs)
    meta["cell_counts"] = counts
    support = field_data_metadata(meta, field_scalars, "FieldData")
    return RawParticles(positions=positions, attributes=attributes, support_radius=support,
                        metadata=meta, cells=blocks if cells else None)


def _array(ctx: _Ctx, da, npts: int | None, warnings: list, what: str):
    """Decode one DataArray into (n,) or (n, k); None (with a warning) for unsupported types."""
    path = ctx.path
    vtype = da.get("type", "")
    name = da.get("Name", "")
    code = _TYPES.get(vtype)
    if code is None:
        warnings.append(f"{path}: skipped DataArray '{name}' of unsupported type {vtype!r}")
        return None
    try:
        ncomp = int(da.get("NumberOfComponents", "1"))
    except ValueError:
        fail(path, f"{what}: bad NumberOfComponents")
    if ncomp < 1:
        fail(path, f"{what}: bad NumberOfComponents {ncomp}")
    fmt = da.get("format", "ascii")
    dt = np.dtype(ctx.bo + code)
    expect = None if npts is None else npts * ncomp * dt.itemsize     # bytes the count says
    if fmt == "ascii":
        arr = ctx.ascii_values[da]                  # parsed with the XML (_AsciiValues)
    elif fmt == "binary":
        # its own text: before its first child and after each (ParaView's <InformationKey>s)
        own = (da.text or "") + "".join(child.tail or "" for child in da)
        text = b"".join(own.encode("ascii", "replace").split())
        arr = np.frombuffer(ctx.b64_array(text, what, expect), dt)
    elif fmt == "appended":
        if ctx.appended is None:
            fail(path, f"{what}: format='appended' but the file has no <AppendedData>")
        try:
            off = int(da.get("offset", ""))
        except ValueError:
            fail(path, f"{what}: appended DataArray without a valid offset")
        if off < 0 or off > len(ctx.appended):
            fail(path, f"file is truncated: {what} offset {off} is past the end of the "
                       f"appended data ({len(ctx.appended)} bytes)")
        if ctx.appended_encoding == "raw":
            raw = ctx.raw_array(ctx.appended, off, what, expect)
        else:
            raw = ctx.b64_array(memoryview(ctx.appended)[off:], what, expect)
        nbytes = len(raw) - len(raw) % dt.itemsize
        arr = np.frombuffer(raw, dt, nbytes // dt.itemsize)
    else:
        fail(path, f"{what}: unknown DataArray format {fmt!r}")
    arr = native(arr)
    if not arr.flags.writeable:                 # a view of decoded base64 bytes
        arr = arr.copy()
    if npts is None:
        return arr if ncomp == 1 else arr.reshape(-1, ncomp)
    if arr.size != npts * ncomp:
        fail(path, f"wrong counts: {what} holds {arr.size} values, expected {npts} points x "
                   f"{ncomp} components = {npts * ncomp}")
    return arr if ncomp == 1 else arr.reshape(npts, ncomp)
