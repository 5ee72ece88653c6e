"""Meshes solvers write beside their particles: boundaries, containers, obstacles, rigid bodies.

    from readers import meshes

    meshes.classify("vtk/rb_data_0_1.vtk")            # "MESH"
    mesh = meshes.read_mesh("vtk/rb_data_0_1.vtk")    # MeshData: vertices (N, 3), triangles (M, 3)
    meshes.meshes_beside(["vtk/ParticleData_Fluid_2.vtk"])   # [FileSequence of each body]

What is a mesh (``classify``):

* VTK legacy ``.vtk``, ``.vtu``, ``.vtp``: a file holding surface cells (triangles, quads,
  polygons, triangle strips, of POLYDATA or an unstructured grid) is a mesh ("MESH", read here);
  a file of vertex cells or of none is particles (SPlisHSPlasH and DualSPHysics write one
  vertex cell per particle); a file of volume cells only (tetrahedra ...) is refused.
* ``.stl``, ``.obj``, and ``.ply`` files with faces: "BLENDER", read by Blender's own importers
  (scene_data/mesh_object.py); a ``.ply`` of vertices only is particles.

Solvers' conventions (``meshes_beside``):

* SPlisHSPlasH writes ``<out>/vtk/rb_data_<body>_<frame>.vtk`` (VTK 4.2, BINARY, unstructured
  grid of triangles, title "SPlisHSPlasH mesh data") in world coordinates, Y up like its
  particles; static bodies only at the first frame (``_1``), moving ones every frame. Their
  particles are in ``<out>/partio`` or ``<out>/vtk``: both folders are searched.
* Other solvers have no naming convention for their solids (DualSPHysics' are exported as STL
  or VTK under names the user picks): importing a folder (``folder_contents``) takes every mesh
  in it, one series per name pattern.

Every problem raises ParticleDataError naming the file; no Blender import here.
"""
from __future__ import annotations

import os
import re
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from . import SUPPORTED_EXTENSIONS, bi4, phantom, vtk_legacy, vtk_xml
from ._particles import ParticleDataError, float32_about, float32_origin, printable
from .sequence import FileSequence, find_sequence, split_extension

#: files only Blender's importers read (a PLY also when it has faces)
BLENDER_EXTENSIONS = (".stl", ".obj", ".ply")
#: every extension an import may meet (particles and meshes)
ALL_EXTENSIONS = tuple(sorted(set(SUPPORTED_EXTENSIONS) | set(BLENDER_EXTENSIONS)))
MESH, BLENDER, PARTICLES, PROBES = "MESH", "BLENDER", "PARTICLES", "PROBES"
#: GPUSPH's wave gauges (VTKWriter::write_WaveGage, listed in VTUinp.pvd as 'WaveGages'): a
#: vertex per gauge, no point data; probes, not matter
GPUSPH_WAVE_GAGES = re.compile(r"^WaveGage_\d+\.vtu$")
_VTK_EXTENSIONS = {".vtk": vtk_legacy, ".vtu": vtk_xml, ".vtp": vtk_xml}
# the SPlisHSPlasH output folders particles are written to; rb_data_* lie in "vtk"
SPLISH_FOLDERS = ("vtk", "partio")
SPLISH_MESH_PREFIX = "rb_data_"         # rb_data_<body>_<frame>.vtk
_SPLISH_BODY = re.compile(r"^rb_data_(\d+)_(\d+)\.vtk$", re.I)
# a folder scan leaves ``.txt`` out: solvers write their logs as .txt (SPlisHSPlasH's
# scene/SPH_log.txt); a text table is read when it is selected itself
FOLDER_SKIP = (".txt",)


@dataclass
class MeshData:
    """A triangle mesh as read: ``vertices`` (N, 3) float32, the file's coordinates less
    ``origin`` (as ParticleData's positions: (0, 0, 0) unless recentred), ``triangles`` (M, 3)
    int32 vertex indices, ``source`` the path, ``metadata`` the reader's (title ...)."""
    vertices: np.ndarray
    triangles: np.ndarray
    source: str = ""
    metadata: dict = field(default_factory=dict)
    origin: tuple = (0.0, 0.0, 0.0)


def _extension(path) -> str:
    return split_extension(os.path.basename(os.fspath(path)), ALL_EXTENSIONS)[1].lower()


def _ply_faces(path) -> int:
    """Faces a PLY header declares (0 when it declares none)."""
    faces = 0
    with open(path, "rb") as f:
        for _ in range(10_000):
            line = f.readline()
            if not line:
                break
            tok = line.split()
            if tok[:2] == [b"element", b"face"] and len(tok) == 3:
                try:
                    faces = int(tok[2])
                except ValueError:
                    pass
            if tok[:1] == [b"end_header"]:
                break
    return faces


def classify(path) -> str:
    """MESH (read here), BLENDER (Blender's importers), PARTICLES or PROBES (GPUSPH's wave
    gauges, left out); see the module docstring. Raises ParticleDataError for a missing file, a
    VTK file the readers refuse, or one of volume cells only."""
    path = os.fspath(path)
    if GPUSPH_WAVE_GAGES.match(os.path.basename(path)):
        return PROBES
    ext = _extension(path)
    if ext in (".stl", ".obj"):
        _check(path)
        return BLENDER
    if ext == ".ply":
        _check(path)
        return BLENDER if _ply_faces(path) > 0 else PARTICLES
    if ext not in _VTK_EXTENSIONS:
        return PARTICLES
    _check(path)
    counts = _read_vtk(path, cells=False).metadata.get("cell_counts") or {}
    if counts.get("surface", 0):
        return MESH
    if counts.get("volume", 0) and not counts.get("vertex", 0):
        raise ParticleDataError(f"{printable(path)}: holds {counts['volume']:,} volume cells (tetrahedra, "
                                "hexahedra ...) and no surface: only surface meshes (triangles, quads, "
                                "polygons) and particles are imported")
    return PARTICLES


def _check(path):
    if not os.path.exists(path):
        raise ParticleDataError(f"{printable(path)}: no such file")
    if not os.path.isfile(path):
        raise ParticleDataError(f"{printable(path)}: not a regular file")
    if os.path.getsize(path) == 0:
        raise ParticleDataError(f"{printable(path)}: file is empty (0 bytes)")


def _read_vtk(path, cells: bool):
    from . import detect_format
    fmt = detect_format(path)                 # magic bytes: a .vtk that is not VTK is refused
    module = {"vtk": vtk_legacy, "vtk_xml": vtk_xml}.get(fmt)
    if module is None:
        raise ParticleDataError(f"{printable(path)}: the content is {fmt}, not VTK")
    try:
        return module.read(path, [], cells=cells)
    except ParticleDataError as e:
        if printable(path) in str(e):
            raise
        raise ParticleDataError(f"{printable(path)}: {e}") from e
    except MemoryError as e:
        raise ParticleDataError(f"{printable(path)}: not enough memory to read the mesh") from e
    except Exception as e:  # noqa: BLE001 - whatever a parser raised, named with the file
        raise ParticleDataError(f"{printable(path)}: cannot read the VTK file: {type(e).__name__}: {e}") from e


# ---------------------------------------------------------------------------------------
# cells -> triangles

def _fan(size: int) -> np.ndarray:
    return np.array([(0, i, i + 1) for i in range(1, size - 1)], np.int64).reshape(-1, 3)


def _strip(size: int) -> np.ndarray:
    # every other triangle of a strip is flipped so that all keep the first one's orientation
    return np.array([(i, i + 1, i + 2) if i % 2 == 0 else (i + 1, i, i + 2) for i in range(size - 2)],
                    np.int64).reshape(-1, 3)


# VTK cell type -> the triangles of a cell of n points (local indices); VTK_PIXEL's points run
# in x-then-y order, not around the square
_TRIANGULATE = {5: _fan, 7: _fan, 9: _fan, 6: _strip,
                8: lambda n: np.array([(0, 1, 3), (0, 3, 2)], np.int64) if n == 4 else np.zeros((0, 3), np.int64)}


def triangulate(path, types, offsets, connectivity, npoints: int) -> np.ndarray:
    """(M, 3) triangles of the surface cells (triangles, quads, pixels, polygons as fans, strips);
    vertex and line cells are left out. Raises for indices outside the points."""
    types = np.asarray(types, np.int64)
    offsets = np.asarray(offsets, np.int64)
    connectivity = np.asarray(connectivity, np.int64)
    if len(offsets) != len(types) + 1 or (len(offsets) and (offsets[0] < 0 or offsets[-1] > len(connectivity)
                                                            or (np.diff(offsets) < 0).any())):
        raise ParticleDataError(f"{printable(path)}: cell offsets do not fit the {len(connectivity)} point "
                                "indices of the connectivity")
    sizes = np.diff(offsets)
    out = []
    surface = np.isin(types, list(_TRIANGULATE))
    for code, size in sorted({(int(t), int(s)) for t, s in zip(types[surface], sizes[surface])}):
        pattern = _TRIANGULATE[code](size)
        if not len(pattern):
            continue
        starts = offsets[:-1][(types == code) & (sizes == size)]
        out.append(connectivity[starts[:, None, None] + pattern[None]].reshape(-1, 3))
    triangles = np.concatenate(out) if out else np.zeros((0, 3), np.int64)
    if len(triangles) and (triangles.min() < 0 or triangles.max() >= npoints):
        bad = int(np.count_nonzero((triangles < 0) | (triangles >= npoints)))
        raise ParticleDataError(f"{printable(path)}: {bad} triangle corner(s) index points outside the "
                                f"file's {npoints:,} points")
    return triangles


def facing(data: MeshData, point) -> MeshData:
    """``data`` with every triangle wound so that its normal faces ``point`` (GPUSPH's walls,
    planes cut to the domain box around the fluid: facing the fluid, as a container's, so the
    culled back faces of the near walls let a camera outside see in)."""
    v, t = data.vertices, data.triangles.copy()
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    away = np.einsum("ij,ij->i", np.cross(b - a, c - a), np.asarray(point, np.float64) - (a + b + c) / 3) < 0
    t[away, 1], t[away, 2] = data.triangles[away, 2], data.triangles[away, 1]
    return MeshData(v, t, data.source, dict(data.metadata), data.origin)


#: GPUSPH's VTKWriter writes its walls (planes cut to the domain box) as PLANES.vtu
GPUSPH_PLANES = re.compile(r"^PLANES.*\.vtu$")


def read_mesh(path, origin=None) -> MeshData:
    """The triangle mesh of a VTK legacy / VTU / VTP file of surface cells, its vertices
    relative to ``origin`` (the particles' beside it, subtracted in float64 so that float32
    keeps the detail at UTM coordinates); None: the mesh's own, as for particles
    (kernels/particles.py float32_origin: (0, 0, 0) unless double vertices are far from zero)."""
    path = os.fspath(path)
    if _extension(path) not in _VTK_EXTENSIONS:
        raise ParticleDataError(f"{printable(path)}: not a VTK mesh file (.vtk, .vtu, .vtp); STL, OBJ and "
                                "PLY meshes are read by Blender's importers")
    _check(path)
    raw = _read_vtk(path, cells=True)
    vertices = np.asarray(raw.positions)
    if not np.isfinite(vertices).all():
        bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
        raise ParticleDataError(f"{printable(path)}: {bad} of {len(vertices)} mesh points are not finite")
    parts = [triangulate(path, t, o, c, len(vertices)) for t, o, c in raw.cells or []]
    triangles = np.concatenate(parts) if parts else np.zeros((0, 3), np.int64)
    if not len(triangles):
        raise ParticleDataError(f"{printable(path)}: holds no surface cells (triangles, quads, polygons): "
                                "not a mesh")
    if origin is None:
        origin = float32_origin(vertices)
    origin = (0.0, 0.0, 0.0) if origin is None else tuple(float(c) for c in origin)
    return MeshData(float32_about(vertices, origin), triangles.astype(np.int32), path, dict(raw.metadata), origin)


# a moving body's frames are read on every frame change; the last few stay decoded
_CACHE: OrderedDict = OrderedDict()
CACHE_ENTRIES = 16


def load_mesh(path, origin=(0.0, 0.0, 0.0)) -> MeshData:
    """``read_mesh`` about ``origin`` (the mesh object's, sph_source.origin) through a small
    cache keyed by path, size, modification time and origin."""
    path = os.fspath(path)
    try:
        st = os.stat(path)
    except OSError:
        raise ParticleDataError(f"{printable(path)}: no such file") from None
    origin = tuple(float(c) for c in origin)
    key = (path, st.st_size, st.st_mtime_ns, origin)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    mesh = read_mesh(path, origin)
    _CACHE[key] = mesh
    while len(_CACHE) > CACHE_ENTRIES:
        _CACHE.popitem(last=False)
    return mesh


# ---------------------------------------------------------------------------------------
# which files of a folder are what

def series_in(directory, exclude=()) -> list:
    """One FileSequence per numbered series (or single file) of the data files in
    ``directory`` (particle and mesh extensions), sorted by name; ``exclude``: paths whose
    series are left out. A DualSPHysics MPI run's later pieces (``Part_p01_0000.bi4``) are no
    series of their own: the first piece's file reads them."""
    try:
        names = sorted(os.listdir(directory))
    except OSError as e:
        raise ParticleDataError(f"{printable(directory)}: cannot list the folder: {e}") from e
    excluded = {os.path.normpath(os.path.abspath(p)) for p in exclude}
    out, covered = [], set()
    for name in names:
        path = os.path.normpath(os.path.abspath(os.path.join(directory, name)))
        ext = _extension(name)
        if path in covered or ext in FOLDER_SKIP or not os.path.isfile(path):
            continue
        if ext not in ALL_EXTENSIONS and not (ext == "" and phantom.is_dump(path)):
            continue
        if bi4.is_later_piece(name):                   # read with the part's first piece
            continue
        seq = find_sequence(path, ALL_EXTENSIONS)
        seq = FileSequence([os.path.normpath(os.path.abspath(p)) for p in seq], seq.frames, seq.pattern)
        covered.update(seq)
        if not excluded.intersection(seq):
            out.append(seq)
    return out


def _splishsplash_mesh_folder(path) -> str | None:
    """``<out>/vtk`` of a SPlisHSPlasH particle file in ``<out>/vtk`` or ``<out>/partio``."""
    here = os.path.dirname(os.path.abspath(os.fspath(path)))
    if os.path.basename(here).lower() not in SPLISH_FOLDERS:
        return None
    folder = os.path.join(os.path.dirname(here), "vtk")
    return folder if os.path.isdir(folder) else None


def meshes_beside(particle_paths) -> list:
    """[(FileSequence, kind)] of the bodies SPlisHSPlasH wrote for the particle files
    ``particle_paths``: ``rb_data_<body>_<frame>.vtk`` in their folder and in ``<out>/vtk``, one
    series per body, by body number. Only names of that convention are looked at (a particle
    import never reads the other files of its folder); a folder import takes every mesh
    (``folder_contents``)."""
    folders = []
    for p in particle_paths:
        for folder in (_splishsplash_mesh_folder(p), os.path.dirname(os.path.abspath(os.fspath(p)))):
            if folder is not None and os.path.normpath(folder) not in folders:
                folders.append(os.path.normpath(folder))
    bodies = {}
    for folder in folders:
        try:
            names = os.listdir(folder)
        except OSError:
            continue
        for name in names:
            match = _SPLISH_BODY.match(name)
            path = os.path.join(folder, name)
            if match and os.path.isfile(path):
                key = (folder, int(match.group(1)))
                bodies.setdefault(key, []).append((int(match.group(2)), path))
    found = []
    for key in sorted(bodies):
        files = sorted(bodies[key])
        seq = FileSequence([p for _, p in files], [n for n, _ in files],
                           (key[0], f"{SPLISH_MESH_PREFIX}{key[1]}_", "", ".vtk"))
        kind = classify(seq[0])
        if kind != PARTICLES:
            found.append((seq, kind))
    return found


def folder_contents(directory, with_meshes: bool = True) -> tuple[list, list]:
    """(particle series, [(mesh series, kind)]) of a solver output folder: its own data files,
    else those of its ``vtk`` / ``partio`` sub-folder (SPlisHSPlasH's ``<out>``), plus the
    meshes beside those particles (``with_meshes``; without it, meshes only when the folder
    holds nothing else)."""
    directory = os.fspath(directory)
    for folder in [directory] + [os.path.join(directory, s) for s in SPLISH_FOLDERS]:
        if not os.path.isdir(folder):
            continue
        particles, found = [], []
        for seq in series_in(folder):
            kind = classify(seq[0])
            (particles.append(seq) if kind == PARTICLES else found.append((seq, kind)))
        if folder != directory and not particles:
            continue                  # <out>/vtk of rb_data_* only: the particles are in partio
        if not (particles or found):
            continue
        if particles and not with_meshes:
            return particles, []
        if particles:
            found += meshes_beside([s[0] for s in particles])
        return particles, _unique(found)
    raise ParticleDataError(f"{printable(directory)}: the folder holds no particle or mesh files "
                            f"({', '.join(ALL_EXTENSIONS)})")


def _unique(found):
    out, seen = [], set()
    for seq, kind in found:
        if seq[0] not in seen:
            seen.add(seq[0])
            out.append((seq, kind))
    return out
