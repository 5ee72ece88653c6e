"""Boundary and rigid-body meshes that solvers write as legacy VTK (readers/vtk_legacy.py
read_mesh, holds_surface): polygons, strips, quads and unstructured-grid surface cells become
triangles; point clouds are left to the particle readers; bad files fail naming the file."""
from pathlib import Path

import numpy as np
import pytest

from kernels.particles import ParticleDataError
from readers import vtk_legacy

ROOT = Path(__file__).resolve().parents[1]
PUBLIC = next((p / "shared" / "data" / "obstacle_akinci" / "vtk" for p in ROOT.parents
               if (p / "shared" / "data" / "obstacle_akinci" / "vtk").is_dir()), None)

POLYDATA = """# vtk DataFile Version 3.0
a quad, a triangle and a strip
ASCII
DATASET POLYDATA
POINTS 6 float
0 0 0  1 0 0  1 1 0  0 1 0  2 0 0  2 1 0
POLYGONS 2 9
4 0 1 2 3
3 1 4 5
TRIANGLE_STRIPS 1 5
4 1 4 2 5
POINT_DATA 6
SCALARS ignored float 1
LOOKUP_TABLE default
0 0 0 0 0 0
"""


def write(tmp_path, text, name="m.vtk"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_polygons_and_strips_become_triangles(tmp_path):
    path = write(tmp_path, POLYDATA)
    assert vtk_legacy.holds_surface(path)
    points, tris, meta = vtk_legacy.read_mesh(path)
    assert points.shape == (6, 3) and meta["title"] == "a quad, a triangle and a strip"
    assert tris.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 4, 2], [2, 4, 5]]
    # the quad's two triangles cover it: areas 0.5 each
    areas = 0.5 * np.linalg.norm(np.cross(points[tris[:, 1]] - points[tris[:, 0]], points[tris[:, 2]] - points[tris[:, 0]]), axis=1)
    assert np.allclose(areas, 0.5)


def test_the_public_splishsplash_container_is_a_closed_box():
    points, tris, meta = vtk_legacy.read_mesh(PUBLIC / "rb_data_0_1.vtk")
    assert points.shape == (8, 3) and tris.shape == (12, 3) and meta["title"].startswith("SPlisHSPlasH")
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)                       # every edge shared by two triangles: closed
    assert not vtk_legacy.holds_surface(PUBLIC / "ParticleData_Fluid_2.vtk")      # vertex cells


@pytest.mark.parametrize("text, match", [
    (POLYDATA.replace("POLYGONS 2 9\n4 0 1 2 3\n3 1 4 5\nTRIANGLE_STRIPS 1 5\n4 1 4 2 5\n", "VERTICES 1 2\n1 0\n"),
     "holds no triangles"),
    (POLYDATA.replace("3 1 4 5", "3 1 4 9"), r"cell indices 0\.\.9 outside the 6 points"),
    (POLYDATA.replace("DATASET POLYDATA", "DATASET STRUCTURED_POINTS"), "holds no triangle mesh"),
    (POLYDATA.replace("POLYGONS 2 9\n4 0 1 2 3\n3 1 4 5", "POLYGONS 3 13\n4 0 1 2 3\n3 1 4 5"),
     "POLYGONS: expected 13 values, the lines hold 17"),
])
def test_bad_mesh_files_are_named(tmp_path, text, match):
    path = write(tmp_path, text)
    with pytest.raises(ParticleDataError, match=match) as e:
        vtk_legacy.read_mesh(path)
    assert path in str(e.value)


VTU = """<?xml version="1.0"?>
<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian">
  <UnstructuredGrid>
    <Piece NumberOfPoints="5" NumberOfCells="3">
      <Points><DataArray type="Float32" NumberOfComponents="3" format="ascii">
        0 0 0  1 0 0  1 1 0  0 1 0  0 0 1</DataArray></Points>
      <Cells>
        <DataArray type="Int32" Name="connectivity" format="ascii">0 1 2 3  0 1 4  4</DataArray>
        <DataArray type="Int32" Name="offsets" format="ascii">4 7 8</DataArray>
        <DataArray type="UInt8" Name="types" format="ascii">9 5 1</DataArray>
      </Cells>
    </Piece>
  </UnstructuredGrid>
</VTKFile>
"""

VTP = VTU.replace("UnstructuredGrid", "PolyData").replace('NumberOfCells="3"', 'NumberOfPolys="2"').replace(
    "<Cells>", "<Polys>").replace("</Cells>", "</Polys>").replace("0 1 2 3  0 1 4  4", "0 1 2 3  0 1 4").replace(
    "4 7 8", "4 7").replace('        <DataArray type="UInt8" Name="types" format="ascii">9 5 1</DataArray>\n', "")


@pytest.mark.parametrize("name, text", [("m.vtu", VTU), ("m.vtp", VTP)])
def test_vtk_xml_surface_cells_become_triangles(tmp_path, name, text):
    """A quad and a triangle (and, in the VTU, a vertex cell left out)."""
    from readers import surfaces
    path = write(tmp_path, text, name)
    assert surfaces.holds_surface(path)
    points, tris, _ = surfaces.read_mesh(path)
    assert points.shape == (5, 3) and tris.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 4]]
    particles = write(tmp_path, VTU.replace("9 5 1", "1 1 1"), "p.vtu")
    assert not surfaces.holds_surface(particles)
    with pytest.raises(ParticleDataError, match="p.vtu: holds no triangles"):
        surfaces.read_mesh(particles)
