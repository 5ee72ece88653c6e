"""Data far from zero (UTM coordinates) keeps its detail: float64 positions that float32 cannot
hold are recentred about a round origin (kernels/particles.py recentring_origin)."""
from __future__ import annotations

import json
import os
import sys

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from kernels.particles import ParticleData, file_positions, merge_particles, positions_about  # noqa: E402
from readers import estimate_support_radius, meshes, read_particles  # noqa: E402

import fixtures_writers as fw  # noqa: E402  (tools/, on the path by conftest.py)

SPACING = 0.01
UTM = np.array([5e5, 4e6, 10.0])


def lattice(offset, n=20):
    return fw.lattice(offset, n, SPACING)


def test_a_csv_at_utm_coordinates_keeps_every_particle_apart(tmp_path):
    file = lattice(UTM)
    data = read_particles(fw.write_csv_positions(tmp_path / "utm.csv", file), warnings=[])
    assert data.origin == (5e5, 4e6, 10.0)                       # round, and exact in float32
    assert len(np.unique(data.positions, axis=0)) == len(file)    # was 280 positions of 8,000
    np.testing.assert_allclose(file_positions(data), file, atol=1e-6)
    assert abs(estimate_support_radius(data.positions) - 2.6 * SPACING) < 1e-3


def test_data_near_zero_is_not_recentred(tmp_path):
    data = read_particles(fw.write_csv_positions(tmp_path / "near.csv", lattice((3.0, -2.0, 1.0))), warnings=[])
    assert data.origin == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(data.positions, lattice((3.0, -2.0, 1.0)), atol=1e-6)


def test_a_frame_with_another_origin_is_written_about_the_first_ones():
    first, later = ParticleData(lattice(UTM)), ParticleData(lattice(UTM + (7.3, 0.0, 0.0)))
    assert first.origin != later.origin
    about_first = positions_about(later, first.origin)
    np.testing.assert_allclose(about_first.astype(np.float64) + first.origin, lattice(UTM + (7.3, 0.0, 0.0)),
                               atol=1e-5)
    assert positions_about(first, first.origin) is first.positions


def test_parts_with_their_own_origins_merge_in_the_files_coordinates():
    merged = merge_particles([ParticleData(lattice(UTM, 4)), ParticleData(lattice(UTM + (30.0, 0, 0), 4))])
    expect = np.concatenate([lattice(UTM, 4), lattice(UTM + (30.0, 0, 0), 4)])
    np.testing.assert_allclose(file_positions(merged), expect, atol=1e-5)
    assert len(np.unique(merged.positions, axis=0)) == len(expect)


# ---------------------------------------------------------------------------------------
# meshes and boundary samples beside such particles

def double_box(path, centre, half=0.3):
    """A VTK mesh of a box with double vertices (meshio writes them as given)."""
    vertices, triangles = fw.cube_mesh(centre=centre, half=half)
    fw.write_meshio_mesh(path, vertices, [("triangle", triangles)], file_format="vtk")
    return str(path), vertices


def test_a_mesh_read_about_the_particles_origin_keeps_its_detail(tmp_path):
    path, vertices = double_box(tmp_path / "box.vtk", UTM + 0.013)
    mesh = meshes.read_mesh(path, origin=UTM)
    assert mesh.origin == tuple(UTM)
    np.testing.assert_allclose(mesh.vertices.astype(np.float64) + UTM, vertices, atol=1e-6)   # was 0.25 m off
    np.testing.assert_allclose(meshes.load_mesh(path, UTM).vertices, mesh.vertices)
    assert meshes.load_mesh(path).origin == (0.0, 0.0, 0.0)          # a frame read about another origin


def test_a_far_mesh_alone_is_recentred_as_particles_are(tmp_path):
    path, vertices = double_box(tmp_path / "box.vtk", UTM + 0.013)
    mesh = meshes.read_mesh(path)
    assert mesh.origin == (5e5, 4e6, 10.0)
    np.testing.assert_allclose(mesh.vertices.astype(np.float64) + mesh.origin, vertices, atol=1e-6)
    near, _ = double_box(tmp_path / "near.vtk", (1.0, 2.0, 3.0))
    assert meshes.read_mesh(near).origin == (0.0, 0.0, 0.0)


def test_boundary_samples_placed_far_from_zero_keep_their_detail(tmp_path):
    out = tmp_path / "out"
    (out / "scene").mkdir(parents=True)
    (out / "Cache").mkdir()
    body = {"geometryFile": "../models/Box.obj", "translation": list(UTM), "scale": [1, 1, 1],
            "rotationAxis": [0, 0, 1], "rotationAngle": 0.0, "isWall": True, "mapInvert": True}
    (out / "scene" / "run.json").write_text(json.dumps({"Configuration": {"particleRadius": 0.005},
                                                        "RigidBodies": [body]}))
    local = lattice((0.0, 0.0, 0.0), 6).astype(np.float32)
    path = out / "Cache" / "Box_sb_0.005_1_1_1_m1.bgeo"
    fw.write_bgeo(str(path), local, [])
    data = read_particles(str(path), warnings=[])
    assert data.origin == tuple(UTM)
    assert len(np.unique(data.positions, axis=0)) == len(local)    # were 0.25 m slabs
    np.testing.assert_allclose(file_positions(data), local + UTM, atol=1e-5)
