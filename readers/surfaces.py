"""Triangle meshes that solvers write beside their particles (boundaries, rigid bodies), by
file type: legacy VTK (vtk_legacy.read_mesh) and VTK XML unstructured grids and polydata
(vtk_xml.read_mesh). ``holds_surface`` tells such a file from a particle file of the same
type by its cells; ``read_mesh`` gives (vertices (V, 3), triangles (T, 3), metadata)."""
from __future__ import annotations

import os

from . import vtk_legacy, vtk_xml

MODULES = {".vtk": vtk_legacy, ".vtu": vtk_xml, ".vtp": vtk_xml}
EXTENSIONS = tuple(MODULES)


def _module(path):
    return MODULES.get(os.path.splitext(os.fspath(path))[1].lower())


def holds_surface(path) -> bool:
    """Whether the regular file ``path`` holds surface cells (never opens a named pipe or a
    device: its read could block; the particle readers refuse those by name)."""
    module = _module(path)
    return module is not None and os.path.isfile(path) and module.holds_surface(path)


def read_mesh(path):
    module = _module(path)
    if module is None:
        from ._common import fail
        fail(path, f"not a mesh file this add-on reads ({', '.join(EXTENSIONS)})")
    return module.read_mesh(path)
