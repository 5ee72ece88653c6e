"""Independent writers for the reader tests and the import benchmark.

Nothing here imports the readers: files are written with meshio, plyfile, h5py, numpy or
as hand-assembled bytes that follow each format's specification (and, where a solver is
named, that solver's own writer), so a reader bug cannot cancel out in a round trip.
All writers are vectorised, so the benchmark can use them for 10^7 particles.
"""
from __future__ import annotations

import base64
import gzip
import struct
import zlib

import numpy as np

# ------------------------------------------------------------------------------ PLY


def write_ply(path, positions, attrs: dict, text=False, byte_order="<", comments=()):
    """plyfile writer: vertex element with x, y, z + one scalar property per 1-D attr."""
    import plyfile
    n = len(positions)
    fields = [("x", positions.dtype), ("y", positions.dtype), ("z", positions.dtype)]
    fields += [(k, np.asarray(v).dtype) for k, v in attrs.items()]
    rec = np.empty(n, dtype=fields)
    rec["x"], rec["y"], rec["z"] = positions[:, 0], positions[:, 1], positions[:, 2]
    for k, v in attrs.items():
        rec[k] = v
    el = plyfile.PlyElement.describe(rec, "vertex")
    plyfile.PlyData([el], text=text, byte_order=byte_order, comments=list(comments)).write(str(path))


# ------------------------------------------------------------------------------ CSV


def write_csv(path, names, columns, delimiter=",", trailing=False, comments=(), fmt="%.9g"):
    """numpy.savetxt with a header line (no '#' prefix) and optional trailing delimiter."""
    table = np.column_stack([np.asarray(c, dtype=np.float64) for c in columns])
    header = delimiter.join(names) + (delimiter if trailing else "")
    fmts = [("%d" if np.asarray(c).dtype.kind in "iu" else fmt) for c in columns]
    with open(path, "w", newline="\n") as f:
        for c in comments:
            f.write(f"# {c}\n")
        f.write(header + "\n")
        np.savetxt(f, table, fmt=fmts, delimiter=delimiter, newline=(delimiter if trailing else "") + "\n")


# ------------------------------------------------------------------------------ legacy VTK

_VTK_TYPE = {"f4": "float", "f8": "double", "i4": "int", "u4": "unsigned_int", "u1": "unsigned_char",
             "i1": "char", "u2": "unsigned_short", "i2": "short", "i8": "vtktypeint64"}


def _vtk_block(arr, binary):
    arr = np.asarray(arr)
    if binary:
        return arr.astype(arr.dtype.newbyteorder(">")).tobytes() + b"\n"
    if arr.dtype.kind == "f":
        flat = arr.reshape(len(arr), -1)
        return ("\n".join(" ".join(repr(float(v)) for v in row) for row in flat) + "\n").encode()
    flat = arr.reshape(len(arr), -1)
    return ("\n".join(" ".join(str(int(v)) for v in row) for row in flat) + "\n").encode()


def write_vtk_polydata(path, positions, arrays, binary=True, style="scalars", vertices=True,
                       version="3.0", title="DualSPHysics particles"):
    """Legacy POLYDATA like DualSPHysics PartVTK: POINTS, VERTICES n 2n, POINT_DATA with
    SCALARS/VECTORS (style 'scalars') or one FIELD FieldData block (style 'field').
    ``arrays``: list of (name, array (n,) or (n, 3))."""
    n = len(positions)
    out = [f"# vtk DataFile Version {version}\n{title}\n{'BINARY' if binary else 'ASCII'}\n"
           "DATASET POLYDATA\n".encode()]
    out.append(f"POINTS {n} {_VTK_TYPE[positions.dtype.str[1:]]}\n".encode())
    out.append(_vtk_block(positions, binary))
    if vertices:
        cells = np.column_stack([np.ones(n, np.int32), np.arange(n, dtype=np.int32)])
        out.append(f"VERTICES {n} {2 * n}\n".encode())
        out.append(_vtk_block(cells, binary))
    out.append(f"POINT_DATA {n}\n".encode())
    if style == "field":
        out.append(f"FIELD FieldData {len(arrays)}\n".encode())
    for name, a in arrays:
        a = np.asarray(a)
        t = _VTK_TYPE[a.dtype.str[1:]]
        k = 1 if a.ndim == 1 else a.shape[1]
        if style == "field":
            out.append(f"{name} {k} {n} {t}\n".encode())
        elif k == 3:
            out.append(f"VECTORS {name} {t}\n".encode())
        else:
            out.append(f"SCALARS {name} {t} {k}\nLOOKUP_TABLE default\n".encode())
        out.append(_vtk_block(a, binary))
    with open(path, "wb") as f:
        f.write(b"".join(out))


def write_vtk_splishsplash(path, positions, ids, fields, declared_fields=None, binary=True):
    """Legacy UNSTRUCTURED_GRID like SPlisHSPlasH's VTK exporter (version 4.1): CELLS n 2n,
    CELL_TYPES (1), SCALARS id unsigned_int 1 + LOOKUP_TABLE id_table, FIELD FieldData k."""
    n = len(positions)
    out = [("# vtk DataFile Version 4.1\nSPlisHSPlasH particle data\n"
            f"{'BINARY' if binary else 'ASCII'}\nDATASET UNSTRUCTURED_GRID\n").encode()]
    out.append(f"POINTS {n} float\n".encode() + _vtk_block(positions.astype(np.float32), binary))
    cells = np.column_stack([np.ones(n, np.int32), np.arange(n, dtype=np.int32)])
    out.append(f"CELLS {n} {2 * n}\n".encode() + _vtk_block(cells, binary))
    out.append(f"CELL_TYPES {n}\n".encode() + _vtk_block(np.ones(n, np.int32), binary))
    out.append(f"POINT_DATA {n}\n".encode())
    out.append(b"SCALARS id unsigned_int 1\nLOOKUP_TABLE id_table\n" +
               _vtk_block(np.asarray(ids, np.uint32), binary))
    k = len(fields) if declared_fields is None else declared_fields
    out.append(f"FIELD FieldData {k}\n".encode())
    for name, a in fields:
        a = np.asarray(a)
        comps = 1 if a.ndim == 1 else a.shape[1]
        out.append(f"{name} {comps} {n} {_VTK_TYPE[a.dtype.str[1:]]}\n".encode())
        out.append(_vtk_block(a, binary))
    with open(path, "wb") as f:
        f.write(b"".join(out))


def write_vtk_ugrid_ascii(path, positions, arrays, version="5.1"):
    """Legacy UNSTRUCTURED_GRID ASCII in the VTK 9 (5.1) layout with OFFSETS/CONNECTIVITY,
    a dataset-level FIELD with TIME and a METADATA block after the first array."""
    n = len(positions)
    lines = [f"# vtk DataFile Version {version}", "vtk output", "ASCII", "DATASET UNSTRUCTURED_GRID",
             "FIELD FieldData 1", "TIME 1 1 double", "0.25",
             f"POINTS {n} double"]
    # 9 values per line, as VTK writes
    flat = positions.astype(np.float64).reshape(-1)
    for i in range(0, len(flat), 9):
        lines.append(" ".join(repr(float(v)) for v in flat[i:i + 9]))
    lines.append(f"CELLS {n + 1} {n}")
    lines.append("OFFSETS vtktypeint64")
    lines.append(" ".join(str(i) for i in range(n + 1)))
    lines.append("CONNECTIVITY vtktypeint64")
    lines.append(" ".join(str(i) for i in range(n)))
    lines.append(f"CELL_TYPES {n}")
    lines.append("\n".join("1" for _ in range(n)))
    lines.append(f"POINT_DATA {n}")
    for j, (name, a) in enumerate(arrays):
        a = np.asarray(a)
        t = _VTK_TYPE[a.dtype.str[1:]]
        k = 1 if a.ndim == 1 else a.shape[1]
        lines.append(f"SCALARS {name} {t} {k}")
        lines.append("LOOKUP_TABLE default")
        vals = a.reshape(-1)
        fmt = (lambda v: repr(float(v))) if a.dtype.kind == "f" else (lambda v: str(int(v)))
        for i in range(0, len(vals), 6):
            lines.append(" ".join(fmt(v) for v in vals[i:i + 6]))
        if j == 0:
            lines += ["METADATA", "INFORMATION 1", "NAME L2_NORM_RANGE LOCATION vtkDataArray",
                      "DATA 2 0 1", ""]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------ VTK XML

_XML_TYPE = {"f4": "Float32", "f8": "Float64", "i4": "Int32", "u4": "UInt32", "u1": "UInt8",
             "i1": "Int8", "u2": "UInt16", "i2": "Int16", "i8": "Int64", "u8": "UInt64"}


def write_vtk_xml(path, positions, arrays, kind="PolyData", encoding="appended-raw",
                  compressor=None, header_type="UInt32", byte_order="<", block_size=4096,
                  field_data=None, joint_base64=False, quote="'", extra_arrays_xml="",
                  verts=True, gpusph_headers=False):
    """Hand-written VTK XML (.vtp / .vtu) following the VTK file-format spec.

    encoding: 'ascii', 'binary' (inline base64), 'appended-raw', 'appended-base64'.
    compressor: None or 'zlib' (vtkZLibDataCompressor, blocks of ``block_size`` bytes).
    joint_base64: encode header and data as one base64 stream (meshio style) instead of
    two (VTK style).  GPUSPH writes kind='PolyData', appended-raw, UInt32, native order,
    and (``gpusph_headers``) the block header of its 3-vectors as 4-vectors' bytes (its
    VTKWriter's append_local_data(T const*, name_xyz, name_w) counts sizeof(double4) a point).
    """
    n = len(positions)
    bo = ">" if byte_order == ">" else "<"
    hdt = np.dtype(bo + ("u4" if header_type == "UInt32" else "u8"))
    q = quote
    appended = []
    offset = [0]

    def payload(a):
        a = np.asarray(a)
        raw = a.astype(a.dtype.newbyteorder(bo)).tobytes()
        if compressor is None:
            # GPUSPH states 3 x sizeof(a 4-vector) a point: 4x the 3-vector's bytes it writes
            stated = len(raw) * 4 if gpusph_headers and a.ndim == 2 and a.shape[1] == 3 else len(raw)
            return np.array([stated], hdt).tobytes(), raw
        blocks = [raw[i:i + block_size] for i in range(0, len(raw), block_size)] or [b""]
        comp = [zlib.compress(b) for b in blocks]
        last = len(raw) % block_size
        head = np.array([len(blocks), block_size, last] + [len(c) for c in comp], hdt).tobytes()
        return head, b"".join(comp)

    def data_array(name, a, ncomp):
        a = np.asarray(a)
        t = _XML_TYPE[a.dtype.str[1:]]
        attrs = f"type={q}{t}{q} Name={q}{name}{q} NumberOfComponents={q}{ncomp}{q}"
        if encoding == "ascii":
            vals = " ".join(repr(float(v)) if a.dtype.kind == "f" else str(int(v)) for v in a.reshape(-1))
            return f"<DataArray {attrs} format={q}ascii{q}>\n{vals}\n</DataArray>\n"
        head, body = payload(a)
        if encoding == "binary":
            if joint_base64:
                txt = base64.b64encode(head + body).decode()
            else:
                txt = base64.b64encode(head).decode() + base64.b64encode(body).decode()
            return f"<DataArray {attrs} format={q}binary{q}>\n{txt}\n</DataArray>\n"
        if encoding == "appended-raw":
            chunk = head + body
        else:
            chunk = (base64.b64encode(head + body) if joint_base64 else
                     base64.b64encode(head) + base64.b64encode(body))
        s = f"<DataArray {attrs} format={q}appended{q} offset={q}{offset[0]}{q}/>\n"
        appended.append(chunk)
        offset[0] += len(chunk)
        return s

    comp_attr = f" compressor={q}vtkZLibDataCompressor{q}" if compressor else ""
    x = [f"<?xml version={q}1.0{q}?>\n",
         f"<VTKFile type={q}{kind}{q} version={q}1.0{q} byte_order={q}"
         f"{'BigEndian' if bo == '>' else 'LittleEndian'}{q} header_type={q}{header_type}{q}{comp_attr}>\n",
         f"<{kind}>\n"]
    if field_data:
        x.append("<FieldData>\n")
        for name, val in field_data.items():
            a = np.array([val], np.float64)
            x.append(data_array(name, a, 1).replace("<DataArray ", f"<DataArray NumberOfTuples={q}1{q} ", 1))
        x.append("</FieldData>\n")
    if kind == "PolyData":
        x.append(f"<Piece NumberOfPoints={q}{n}{q} NumberOfVerts={q}{n if verts else 0}{q}>\n")
    else:
        x.append(f"<Piece NumberOfPoints={q}{n}{q} NumberOfCells={q}{n}{q}>\n")
    x.append("<Points>\n" + data_array("Position", positions, 3) + "</Points>\n")
    x.append(f"<PointData Scalars={q}Pressure{q} Vectors={q}Velocity{q}>\n")
    for name, a in arrays:
        a = np.asarray(a)
        x.append(data_array(name, a, 1 if a.ndim == 1 else a.shape[1]))
    x.append(extra_arrays_xml)
    x.append("</PointData>\n")
    if kind == "PolyData" and verts:
        x.append("<Verts>\n" + data_array("connectivity", np.arange(n, dtype=np.uint32), 1) +
                 data_array("offsets", np.arange(1, n + 1, dtype=np.uint32), 1) + "</Verts>\n")
    elif kind == "UnstructuredGrid":
        x.append("<Cells>\n" + data_array("connectivity", np.arange(n, dtype=np.int32), 1) +
                 data_array("offsets", np.arange(1, n + 1, dtype=np.int32), 1) +
                 data_array("types", np.ones(n, np.uint8), 1) + "</Cells>\n")
    x.append("</Piece>\n")
    x.append(f"</{kind}>\n")
    out = "".join(x).encode()
    if appended:
        enc = "raw" if encoding == "appended-raw" else "base64"
        out += f" <AppendedData encoding={q}{enc}{q}>\n_".encode() + b"".join(appended)
        out += b"\n </AppendedData>\n"
    out += b"</VTKFile>\n"
    with open(path, "wb") as f:
        f.write(out)


def write_meshio(path, positions, point_data, file_format=None, binary=True, compression=None,
                 field_data=None):
    """meshio writer: points + one vertex cell per point + point data."""
    import meshio
    n = len(positions)
    mesh = meshio.Mesh(positions, [("vertex", np.arange(n).reshape(-1, 1))],
                       point_data=point_data, field_data=field_data or {})
    kw = {}
    if file_format == "vtu":
        kw = {"binary": binary, "compression": compression}
    elif file_format == "vtk":
        kw = {"binary": binary}
    meshio.write(str(path), mesh, file_format=file_format, **kw)


def write_meshio_mesh(path, points, cells, file_format=None, binary=True, compression=None):
    """meshio writer of a mesh: ``cells`` = [(meshio cell type, (k, n) indices)]."""
    import meshio
    kw = {"binary": binary, "compression": compression} if file_format == "vtu" else {"binary": binary}
    meshio.write(str(path), meshio.Mesh(points, cells), file_format=file_format, **kw)


def write_splishsplash_rigid_body(path, vertices, triangles):
    """``rb_data_<body>_<frame>.vtk`` as SPlisHSPlasH's RigidBodyExporter_VTK writes it: VTK 4.2,
    BINARY (big-endian), an unstructured grid of POINTS float, CELLS ``3 a b c`` and CELL_TYPES 5,
    each block's data followed by a newline (reproduces the public obstacle set's files)."""
    v = np.asarray(vertices, ">f4")
    t = np.asarray(triangles, ">i4")
    cells = np.concatenate([np.full((len(t), 1), 3), t], axis=1).astype(">i4")   # concatenate drops the byte order
    with open(path, "wb") as f:
        f.write(b"# vtk DataFile Version 4.2\nSPlisHSPlasH mesh data\nBINARY\nDATASET UNSTRUCTURED_GRID\n")
        f.write(f"POINTS {len(v)} float\n".encode() + v.tobytes() + b"\n")
        f.write(f"CELLS {len(t)} {cells.size}\n".encode() + cells.tobytes() + b"\n")
        f.write(f"CELL_TYPES {len(t)}\n".encode() + np.full(len(t), 5, ">i4").tobytes() + b"\n")


def cube_mesh(centre=(0.0, 0.0, 0.0), half=0.5):
    """(8 vertices, 12 outward triangles) of an axis-aligned cube."""
    c = np.asarray(centre, np.float64)
    v = np.array([(x, y, z) for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], np.float64) * half + c
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    t = np.array([tri for a, b, c_, d in quads for tri in ((a, b, c_), (a, c_, d))], np.int64)
    return v, t


# ------------------------------------------------------------------------------ BGEO

def _hstr(s: str) -> bytes:
    b = s.encode()
    return struct.pack(">H", len(b)) + b


def write_bgeo(path, positions, attrs, compress=False, strings=None, w=None):
    """Classic Houdini BGEO V5 as partio's writeBGEO lays it out (big-endian):
    header, point attribute definitions, point records (P x,y,z,w + attribute words),
    one particle-system primitive, the 0x00 0xff trailer.

    attrs: list of (name, houdini_type, array) with type 0 float, 1 int, 5 vector,
    4 index (int indices; table from ``strings[name]``) or any other code (written as
    4-byte words, to exercise the reader's skip path).
    """
    n = len(positions)
    strings = strings or {}
    out = [struct.pack(">4sc9i", b"Bgeo", b"V", 5, n, 1, 0, 0, len(attrs), 0, 1, 0)]
    fields = [("P", ">f4", (4,))]
    for i, (name, htype, a) in enumerate(attrs):
        a = np.asarray(a)
        size = 1 if a.ndim == 1 else a.shape[1]
        out.append(_hstr(name) + struct.pack(">Hi", size, htype))
        if htype == 4:
            table = strings.get(name, [])
            out.append(struct.pack(">i", len(table)) + b"".join(_hstr(s) for s in table))
        else:
            out.append(b"\0" * (4 * size))
        code = ">i4" if htype in (1, 4) else ">f4" if htype in (0, 5) else ">u4"
        fields.append((f"a{i}", code, (size,)))
    rec = np.empty(n, dtype=fields)
    rec["P"][:, :3] = positions
    rec["P"][:, 3] = 1.0 if w is None else w
    for i, (name, htype, a) in enumerate(attrs):
        rec[f"a{i}"] = np.asarray(a).reshape(n, -1)
    out.append(rec.tobytes())
    # primitive attribute "generator" (index) + the particle system primitive
    out.append(_hstr("generator") + struct.pack(">Hi", 1, 4) + struct.pack(">i", 1) + _hstr("papi"))
    out.append(struct.pack(">ii", 0x8000, n))
    idx = np.arange(n, dtype=">i4" if n > (1 << 16) else ">u2")
    out.append(idx.tobytes())
    out.append(struct.pack(">i", 0))
    out.append(b"\x00\xff")
    data = b"".join(out)
    if compress:
        data = gzip.compress(data, compresslevel=1)
    with open(path, "wb") as f:
        f.write(data)


# ------------------------------------------------------------------------------ HDF5 / NPZ

def write_h5part(path, steps: dict, file_attrs=None):
    """H5Part: Step#N groups with one 1-D dataset per quantity. steps: N -> {name: array}."""
    import h5py
    with h5py.File(path, "w") as f:
        for k, v in (file_attrs or {}).items():
            f.attrs[k] = v
        for s, data in steps.items():
            g = f.create_group(f"Step#{s}")
            g.attrs["TimeStep"] = s
            g.attrs["time"] = 0.1 * s
            for name, a in data.items():
                g.create_dataset(name, data=a)


def write_pysph(path, arrays: dict, t=0.5, unstored=()):
    """PySPH dump layout (pysph.solver.utils, HDFOutput): particles/<name>/arrays/<prop>, each
    dataset with its attributes (``stored`` True), the props of ``unstored`` as the empty
    datasets marked ``stored`` False that PySPH writes for every prop it did not save, and the
    solver_data attributes."""
    import h5py
    with h5py.File(path, "w") as f:
        sd = f.create_group("solver_data")
        sd.attrs["t"] = t
        sd.attrs["dt"] = 1e-4
        sd.attrs["count"] = 100
        pg = f.create_group("particles")
        for name, props in arrays.items():
            g = pg.create_group(name)
            ag = g.create_group("arrays")
            g.create_group("constants")
            for k in sorted({*props, *unstored}):
                ds = ag.create_dataset(k, data=props[k] if k in props else np.zeros(0))
                ds.attrs.update(data="None", default=0, name=k, stored=k in props, stride=1, type="double")


def write_hdf5_positions(path, positions, attrs: dict):
    import h5py
    with h5py.File(path, "w") as f:
        f.create_dataset("positions", data=positions)
        for k, v in attrs.items():
            f.create_dataset(k, data=v)


# ------------------------------------------------------------------------------ Phantom

def _fortran_record(payload: bytes, order: str) -> bytes:
    """One Fortran unformatted record: the payload framed by its 4-byte length."""
    mark = struct.pack(order + "i", len(payload))
    return mark + payload + mark


def write_phantom_dump(path, particles: dict, header: dict, sinks: dict | None = None, order="<",
                       int_size=4, real_size=8, mpi_blocks=1, file_id="FT:Phantom:fixture", mhd: dict | None = None):
    """A Phantom native dump by Phantom's docs/dumpfile.rst: capture pattern, 100-character
    file id, the 8-type global header, then ``mpi_blocks`` x (particle block, sink block).
    ``particles``/``sinks``: tag -> array (int8 -> int*1, int32 -> int*4, float32 -> real*4,
    float64 -> the default real when it is 8 bytes, else real*8), split evenly over the MPI
    blocks (sinks repeated in each, as Phantom writes them). ``header``: tag -> int, float or
    a list of them (arrays repeat their tag); ints are written as default integers and floats
    as default reals; the block headers' counts are default integers (Phantom's read_block_header).
    ``mhd``: tag -> per-particle array written as Phantom's MHD runs do, in a fourth array length
    after an empty third one.
    Also the writer of the sarracen-free edge cases (byte order, kinds)."""
    it, rt = f"{order}i{int_size}", f"{order}f{real_size}"
    out = [_fortran_record(np.array([60769], it).tobytes() + np.array([60878.0], rt).tobytes()
                           + np.array([60878, 1, 690706], it).tobytes(), order),
           _fortran_record(file_id.ljust(100).encode("ascii"), order)]
    ints = {k: v for k, v in header.items() if isinstance(np.ravel(v)[0], (int, np.integer))}
    reals = {k: v for k, v in header.items() if k not in ints}
    for k in range(8):
        group = ints if k == 0 else reals if k == 5 else {}
        tags = [t for t, v in group.items() for _ in np.ravel(v)]
        out.append(_fortran_record(struct.pack(order + "i", len(tags)), order))
        if tags:
            values = np.concatenate([np.ravel(v) for v in group.values()]).astype(it if k == 0 else rt)
            out.append(_fortran_record("".join(t.ljust(16) for t in tags).encode("ascii"), order))
            out.append(_fortran_record(values.tobytes(), order))

    def kind(a):
        a = np.asarray(a)
        if a.dtype == np.int8:
            return 1, np.dtype(order + "i1")
        if a.dtype.kind in "iu":
            return 3, np.dtype(order + "i4")
        if a.dtype == np.float32 and real_size != 4:
            return 6, np.dtype(order + "f4")
        if a.dtype == np.float32 or real_size == 8:
            return 5, np.dtype(rt)
        return 7, np.dtype(order + "f8")

    sinks = sinks or {}
    lengths = 4 if mhd else 2
    out.append(_fortran_record(struct.pack(order + "i", lengths * mpi_blocks), order))
    n = len(next(iter(particles.values())))
    cuts = np.linspace(0, n, mpi_blocks + 1).astype(int)
    for b in range(mpi_blocks):
        blocks = [{t: np.asarray(a)[cuts[b]:cuts[b + 1]] for t, a in particles.items()},
                  {t: np.asarray(a) for t, a in sinks.items()}]
        if mhd:
            blocks += [{}, {t: np.asarray(a)[cuts[b]:cuts[b + 1]] for t, a in mhd.items()}]
        for arrays in blocks:
            nums = np.zeros(8, np.int64)
            for a in arrays.values():
                nums[kind(a)[0]] += 1
            length = len(next(iter(arrays.values()))) if arrays else 0
            out.append(_fortran_record(struct.pack(order + "q", length) + nums.astype(it).tobytes(), order))
        for arrays in blocks:
            for k in range(8):
                for t, a in arrays.items():
                    code, dtype = kind(a)
                    if code == k:
                        out.append(_fortran_record(t.ljust(16).encode("ascii"), order))
                        out.append(_fortran_record(np.asarray(a).astype(dtype).tobytes(), order))
    with open(path, "wb") as f:
        f.write(b"".join(out))


# ------------------------------------------------------------------------------ DualSPHysics bi4

#: JBinaryData's type codes (JBinaryData.h TpData) and how each is packed (struct)
_JBD_PACK = {2: "i", 3: "b", 4: "B", 5: "h", 6: "H", 7: "i", 8: "I", 9: "q", 10: "Q", 11: "f", 12: "d",
             20: "3i", 21: "3I", 22: "3f", 23: "3d"}
_JBD_NUMPY = {3: "i1", 4: "u1", 5: "i2", 6: "u2", 7: "i4", 8: "u4", 9: "i8", 10: "u8", 11: "f4", 12: "f8",
              20: "i4", 21: "u4", 22: "f4", 23: "f8"}


def _jbd_string(text, order) -> bytes:
    raw = text if isinstance(text, bytes) else text.encode("latin-1")
    return struct.pack(order + "I", len(raw)) + raw


def _jbd_item(item: dict, order: str, wide: bool) -> bytes:
    """One item as JBinaryData::WriteItem lays it out: its definition (framed by its length),
    the values, the arrays (each a framed definition and its data), the items.
    ``item``: {"name", "values": [(name, code, value)], "arrays": [(name, code, array)], "items"}."""
    values = [_jbd_string("\nVALUES", order), struct.pack(order + "I", len(item.get("values", ())))]
    for name, code, value in item.get("values", ()):
        values.append(_jbd_string(name, order) + struct.pack(order + "i", code))
        packed = (_jbd_string(value, order) if code == 1
                  else struct.pack(order + _JBD_PACK[code], *np.ravel([int(value)] if code == 2 else value)))
        values.append(packed)
    values = b"".join(values)
    arrays = item.get("arrays", ())
    definition = (_jbd_string("\nITEM\n", order) + _jbd_string(item["name"], order)
                  + struct.pack(order + "ii", 0, 0) + _jbd_string("%.7E", order) + _jbd_string("%.15E", order)
                  + struct.pack(order + "III", len(arrays), len(item.get("items", ())), len(values)))
    out = [struct.pack(order + "I", len(definition)), definition, values]
    size_format = order + ("Q" if wide else "I")
    for name, code, array in arrays:
        data = np.ascontiguousarray(array, dtype=order + _JBD_NUMPY[code]).tobytes()
        count = len(array)
        head = (_jbd_string("\nARRAY", order) + _jbd_string(name, order) + struct.pack(order + "ii", 0, code)
                + struct.pack(size_format, count) + struct.pack(size_format, len(data)))
        out += [struct.pack(order + "I", len(head)), head, data]
    out += [_jbd_item(sub, order, wide) for sub in item.get("items", ())]
    return b"".join(out)


def write_jbd(path, root: dict, file_code: str, order="<", wide=False):
    """A JBinaryData file (DualSPHysics' JBinaryData.cpp): the 64-byte head (the title
    ``#FileJBD <code>`` padded to 58 characters, a newline, a 0; the byte order, +10 with 64-bit
    sizes; the 64-bit flag; 2 unused bytes), then the root item (``_jbd_item``)."""
    title = f"#FileJBD {file_code}"[:58].ljust(58).encode("latin-1") + b"\n\x00"
    head = title + bytes([(1 if order == ">" else 0) + (10 if wide else 0), 1 if wide else 0, 0, 0])
    with open(path, "wb") as f:
        f.write(head + _jbd_item(root, order, wide))


def _dualsphysics_case_values(case_name, counts, dp, h, rhop0, mass_bound, mass_fluid, lo, hi, piece, pieces):
    """The root values JPartDataBi4::ConfigBasic/ConfigParticles/ConfigCtes/ConfigSimMap write."""
    nfixed, nmoving, nfloat, nfluid = counts
    return [("Piece", 8, piece), ("Npiece", 8, pieces), ("RunCode", 1, "00000000"), ("Date", 1, "???"),
            ("AppName", 1, "DualSPHysics5 fixture"), ("CaseName", 1, case_name), ("Data2d", 2, False),
            ("Data2dPosY", 12, 0.0), ("MapPosMin", 23, lo), ("MapPosMax", 23, hi), ("PeriMode", 7, 0),
            ("PeriXinc", 23, (0, 0, 0)), ("PeriYinc", 23, (0, 0, 0)), ("PeriZinc", 23, (0, 0, 0)),
            ("AxisDiv", 7, 0), ("CaseNp", 10, sum(counts)), ("CaseNfixed", 10, nfixed),
            ("CaseNmoving", 10, nmoving), ("CaseNfloat", 10, nfloat), ("CaseNfluid", 10, nfluid),
            ("CasePosMin", 23, lo), ("CasePosMax", 23, hi), ("NpDynamic", 2, False), ("ReuseIds", 2, False),
            ("Dp", 12, dp), ("H", 12, h), ("B", 12, 1e5), ("Rhop0", 12, rhop0), ("Gamma", 12, 7.0),
            ("MassBound", 12, mass_bound), ("MassFluid", 12, mass_fluid), ("Symmetry", 2, False),
            ("Splitting", 2, False)]


def write_dualsphysics_bi4(directory, cpart, ids, pos, vel, rhop, counts, dp=0.02, coefh=1.2, rhop0=1000.0,
                           time=0.0, double=False, pieces=1, order="<", wide=False, extra=(),
                           case_name="CaseFixture", head=None):
    """``<directory>/Part_<cpart>.bi4`` as DualSPHysics writes it (JPartDataBi4::SaveFilePart):
    the case values (counts = (CaseNfixed, CaseNmoving, CaseNfloat, CaseNfluid); h = coefh
    sqrt(3) dp, masses rhop0 dp^3), item PART_<cpart> with TimeStep and Npok and the arrays Idp,
    Pos (Posd with ``double``), Vel, Rhop, then ``extra`` [(name, type code, array)]. ``pieces``
    > 1: Part_p<kk>_<cpart>.bi4, one per piece, the particles split in order. ``head``: also
    Part_Head.ibi4 (JPartDataHead::SaveFile) with {"gravity": (x, y, z), "mk_blocks":
    [(type name, mk, mktype, count)]} (default one block per non-empty kind). Returns the
    Part file paths."""
    import os
    h = coefh * np.sqrt(3.0) * dp
    mass = rhop0 * dp ** 3
    pos = np.asarray(pos)
    lo, hi = tuple(pos.min(axis=0) - 2 * h), tuple(pos.max(axis=0) + 2 * h)
    cuts = np.linspace(0, len(ids), pieces + 1).astype(int)
    paths = []
    for k in range(pieces):
        s = slice(cuts[k], cuts[k + 1])
        arrays = [("Idp", 8, np.asarray(ids)[s]), ("Posd" if double else "Pos", 23 if double else 22, pos[s]),
                  ("Vel", 22, np.asarray(vel)[s]), ("Rhop", 11, np.asarray(rhop)[s])]
        arrays += [(name, code, np.asarray(a)[s]) for name, code, a in extra]
        part = {"name": f"PART_{cpart:04d}",
                "values": [("Cpart", 8, cpart), ("TimeStep", 12, time), ("Npok", 8, cuts[k + 1] - cuts[k]),
                           ("Nout", 8, 0), ("Step", 8, 10 * cpart), ("RunTime", 12, 0.0),
                           ("DomainMin", 23, lo), ("DomainMax", 23, hi), ("NpTotal", 10, len(ids))],
                "arrays": arrays}
        root = {"name": "JPartDataBi4", "values": _dualsphysics_case_values(
            case_name, counts, dp, h, rhop0, mass, mass, lo, hi, k, pieces), "items": [part]}
        name = f"Part_p{k:02d}_{cpart:04d}.bi4" if pieces > 1 else f"Part_{cpart:04d}.bi4"
        paths.append(os.path.join(str(directory), name))
        write_jbd(paths[-1], root, "JPartDataBi4", order, wide)
    if head is not None:
        blocks = head.get("mk_blocks") or [(kind, k, k, c) for k, (kind, c) in enumerate(
            zip(("Fixed", "Moving", "Floating", "Fluid"), counts)) if c]
        mk = {"name": "MkBlocks", "values": [("Count", 8, len(blocks))],
              "items": [{"name": f"MkBlock_{k:03d}", "values": [("Type", 1, t), ("Mk", 8, m), ("MkType", 8, mt),
                                                                 ("Count", 8, c)]}
                        for k, (t, m, mt, c) in enumerate(blocks)]}
        values = [("FmtVersion", 8, 180423), ("AppName", 1, "DualSPHysics5 fixture"), ("Date", 1, "???"),
                  ("RunCode", 1, "00000000"), ("CaseName", 1, head.get("case_name", case_name)),
                  ("Data2d", 2, False), ("Data2dPosY", 12, 0.0), ("Npiece", 8, pieces), ("FirstPart", 8, 0),
                  ("CasePosMin", 23, lo), ("CasePosMax", 23, hi), ("NpDynamic", 2, False), ("ReuseIds", 2, False),
                  ("MapPosMin", 23, lo), ("MapPosMax", 23, hi), ("PeriMode", 7, 0), ("PeriXinc", 23, (0, 0, 0)),
                  ("PeriYinc", 23, (0, 0, 0)), ("PeriZinc", 23, (0, 0, 0)), ("ViscoType", 8, 1),
                  ("ViscoValue", 11, 0.01), ("ViscoBoundFactor", 11, 1.0), ("Symmetry", 2, False),
                  ("Splitting", 2, False), ("Dp", 12, dp), ("H", 12, h), ("B", 12, 1e5), ("Gamma", 12, 7.0),
                  ("RhopZero", 12, rhop0), ("MassBound", 12, mass), ("MassFluid", 12, mass),
                  ("Gravity", 22, head.get("gravity", (0.0, 0.0, -9.81))), ("CaseNp", 10, sum(counts)),
                  ("CaseNfixed", 10, counts[0]), ("CaseNmoving", 10, counts[1]), ("CaseNfloat", 10, counts[2]),
                  ("CaseNfluid", 10, counts[3])]
        write_jbd(os.path.join(str(directory), "Part_Head.ibi4"),
                  {"name": "JPartDataHead", "values": values, "items": [mk]}, "JPartDataHead", order, wide)
    return paths


# ------------------------------------------------------------------------------ solver runs
# Particle states and the files SPH solvers write around them, following each solver's
# published conventions (kernels written out here, not taken from the add-on).

def jittered_block(counts, spacing, origin=(0.0, 0.0, 0.0), jitter=0.04, seed=0):
    """A block of particles on a lattice of ``spacing`` with Gaussian jitter (a fluid at rest
    after a few steps): (n, 3) float64."""
    rng = np.random.default_rng(seed)
    axes = [np.arange(c) * spacing + o for c, o in zip(counts, origin)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return grid + rng.normal(0.0, jitter * spacing, grid.shape)


def m4_kernel(r, support):
    """The cubic spline as SPlisHSPlasH's CubicKernel and PySPH's CubicSpline define it, with
    support radius ``support`` (= 2h): k = 8 / (pi s^3), q = r / s,
    k (6q^3 - 6q^2 + 1) for q <= 1/2, 2k (1 - q)^3 for q <= 1."""
    q = np.asarray(r, np.float64) / support
    k = 8.0 / (np.pi * support ** 3)
    return np.where(q <= 0.5, k * (6 * q ** 3 - 6 * q ** 2 + 1), np.where(q <= 1.0, 2 * k * (1 - q) ** 3, 0.0))


def summation_density(positions, masses, support, chunk=512):
    """rho_i = sum_j m_j W(|x_i - x_j|, support), brute force over all pairs."""
    pos = np.asarray(positions, np.float64)
    m = np.broadcast_to(np.asarray(masses, np.float64), (len(pos),))
    out = np.empty(len(pos))
    for s in range(0, len(pos), chunk):
        d = np.linalg.norm(pos[s:s + chunk, None, :] - pos[None, :, :], axis=2)
        out[s:s + chunk] = (m[None, :] * m4_kernel(d, support)).sum(axis=1)
    return out


def splishsplash_state(counts, particle_radius, rest_density=1000.0, origin=(0.0, 0.0, 0.0), seed=0,
                       volume_factor=0.8):
    """(positions, density) of a SPlisHSPlasH fluid block: particles 2r apart (its fluid-block
    sampling), volume V = volume_factor (2r)^3 (0.8 in FluidModel::initMasses of the 2.16
    sources; 1 in the 2.19 run of /work/shared/data/obstacle_akinci), mass rho0 V, density by
    summation with the support radius 4r (Simulation::setParticleRadius)."""
    diam = 2.0 * particle_radius
    pos = jittered_block(counts, diam, origin, seed=seed)
    mass = rest_density * volume_factor * diam ** 3
    return pos, summation_density(pos, mass, 4.0 * particle_radius)


def write_splishsplash_scene(out_dir, name, particle_radius=None, gravitation=(0.0, -9.81, 0.0),
                             materials=None):
    """The scene file SPlisHSPlasH copies to <output>/scene/<name>.json (doc/file_format.md);
    ``materials``: {fluid id: density0}, one ``Materials`` entry and one fluid block each."""
    import json
    import os
    config = {"timeStepSize": 0.001, "numberOfStepsPerRenderUpdate": 2, "simulationMethod": 4,
              "gravitation": list(gravitation), "enablePartioExport": True,
              "particleAttributes": "velocity;density"}
    if particle_radius is not None:
        config["particleRadius"] = particle_radius
    scene = {"Configuration": config,
             "FluidBlocks": [{"denseMode": 0, "start": [0.0, 0.0, 0.0], "end": [1.0, 1.0, 1.0]}]}
    if materials:
        scene["Materials"] = [{"id": fluid, "density0": rho0, "viscosityMethod": 1}
                              for fluid, rho0 in materials.items()]
        scene["FluidBlocks"] = [{"id": fluid, "denseMode": 0, "start": [2.0 * k, 0.0, 0.0],
                                 "end": [2.0 * k + 1.0, 1.0, 1.0]} for k, fluid in enumerate(materials)]
    os.makedirs(os.path.join(out_dir, "scene"), exist_ok=True)
    path = os.path.join(out_dir, "scene", f"{name}.json")
    with open(path, "w") as f:
        json.dump(scene, f, indent=4)
    return path


def write_dualsphysics_case(path, dp, coefh=1.0, rhop0=1000.0, gravity=(0.0, 0.0, -9.81), with_h=True):
    """The case file GenCase writes to <case>_out/<case>.xml: the definition (dp, coefh) and
    the computed constants (h = coefh sqrt(3 dp^2), massfluid = rhop0 dp^3)."""
    h = coefh * np.sqrt(3.0 * dp * dp)
    g = 'x="%g" y="%g" z="%g"' % tuple(gravity)
    constants = (f'<constants><gravity {g} /><dp value="{dp}" />'
                 + (f'<h value="{h:.10g}" />' if with_h else "")
                 + f'<rhop0 value="{rhop0}" /><massfluid value="{rhop0 * dp ** 3:.10g}" /></constants>')
    text = (f'<?xml version="1.0" encoding="UTF-8" ?>\n<case app="GenCase">\n<casedef><constantsdef>'
            f'<gravity {g} /><rhop0 value="{rhop0}" /><coefh value="{coefh}" /></constantsdef>'
            f'<geometry><definition dp="{dp}" /></geometry></casedef>\n'
            f'<execution><parameters><parameter key="Kernel" value="2" /></parameters>{constants}'
            '</execution>\n</case>\n')
    with open(path, "w") as f:
        f.write(text)
    return h


def lattice(offset, n: int, spacing: float):
    """An n^3 cubic lattice of ``spacing`` (float64) from ``offset``: data far from zero keeps
    its detail only in double precision (tests of coordinates like UTM's)."""
    grid = np.stack(np.meshgrid(*[np.arange(n) * spacing] * 3, indexing="ij"), -1).reshape(-1, 3)
    return grid + np.asarray(offset, np.float64)


def write_csv_positions(path, positions):
    """x, y, z columns with six decimals, as a table export writes them; the path as a string."""
    np.savetxt(path, positions, delimiter=",", header="x,y,z", comments="", fmt="%.6f")
    return str(path)
