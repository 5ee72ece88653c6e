"""Round-trip tests for readers: fixture files come from independent writers
(tests/fixtures_writers.py: meshio, plyfile, h5py, numpy, spec-following bytes)."""
from __future__ import annotations

import gzip
import os
import sys
import warnings as _warnings
import zlib

import numpy as np
import pytest

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(_HERE)
for _p in (_ROOT, _HERE):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import fixtures_writers as fw  # noqa: E402

from kernels.particles import ParticleData, ParticleDataError  # noqa: E402
from readers import (SUPPORTED_EXTENSIONS, ReaderWarning, detect_format,  # noqa: E402
                     estimate_support_radius, find_sequence, guess_phase_attribute,
                     read_particles, read_particles_ex)

N = 257


@pytest.fixture()
def sample():
    rng = np.random.default_rng(42)
    pos = rng.uniform(-1, 2, (N, 3)).astype(np.float32)
    vel = rng.normal(0, 1, (N, 3)).astype(np.float32)
    rho = rng.uniform(990, 1010, N).astype(np.float32)
    rho[:5] = 0.0                                   # SPlisHSPlasH "newly emitted"
    typ = rng.integers(0, 3, N).astype(np.int32)
    idp = np.arange(N, dtype=np.uint32) * 7
    return dict(pos=pos, vel=vel, rho=rho, typ=typ, idp=idp)


def _read(path, **kw):
    w = []
    d = read_particles(path, warnings=w, **kw)
    assert isinstance(d, ParticleData)
    assert d.source == str(path)
    return d, w


# ----------------------------------------------------------------------------------- PLY

@pytest.mark.parametrize("text,bo", [(True, "="), (False, "<"), (False, ">")])
def test_ply(tmp_path, sample, text, bo):
    p = tmp_path / "particles.ply"
    s = sample
    fw.write_ply(p, s["pos"], {"vx": s["vel"][:, 0], "vy": s["vel"][:, 1], "vz": s["vel"][:, 2],
                               "density": s["rho"], "type": s["typ"]},
                 text=text, byte_order=bo, comments=["support_radius 0.125"])
    d, w = _read(p)
    if text:
        np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6)
    else:
        np.testing.assert_array_equal(d.positions, s["pos"])
    np.testing.assert_allclose(d.attributes["v"], s["vel"], rtol=1e-6)
    np.testing.assert_allclose(d.attributes["density"], s["rho"], rtol=1e-6)
    assert d.phase_attribute == "type"
    np.testing.assert_array_equal(d.phases(), s["typ"])
    assert d.support_radius == pytest.approx(0.125)
    assert d.attributes["v"].dtype.isnative


# ----------------------------------------------------------------------------------- CSV

def test_csv_comma(tmp_path, sample):
    s = sample
    p = tmp_path / "out.csv"
    fw.write_csv(p, ["x", "y", "z", "vx", "vy", "vz", "rho", "ptype"],
                 [s["pos"][:, 0], s["pos"][:, 1], s["pos"][:, 2], s["vel"][:, 0], s["vel"][:, 1],
                  s["vel"][:, 2], s["rho"], s["typ"]], delimiter=",", comments=["h = 0.05"])
    d, w = _read(p)
    np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(d.attributes["v"], s["vel"], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(d.attributes["rho"], s["rho"], rtol=1e-6)
    assert d.attributes["ptype"].dtype == np.int32
    assert d.phase_attribute == "ptype"
    np.testing.assert_array_equal(d.phases(), s["typ"])
    assert d.support_radius == pytest.approx(0.1)


def test_csv_dualsphysics_semicolon(tmp_path, sample):
    s = sample
    p = tmp_path / "PartFluid_0003.csv"
    names = ["Pos.x [m]", "Pos.y [m]", "Pos.z [m]", "Idp", "Vel.x [m/s]", "Vel.y [m/s]",
             "Vel.z [m/s]", "Rhop [kg/m^3]", "Type", "Mk"]
    mk = (s["typ"] + 10).astype(np.int32)
    fw.write_csv(p, names, [s["pos"][:, 0], s["pos"][:, 1], s["pos"][:, 2], s["idp"],
                            s["vel"][:, 0], s["vel"][:, 1], s["vel"][:, 2], s["rho"], s["typ"], mk],
                 delimiter=";", trailing=True)
    r = read_particles_ex(p)
    d = r.data
    np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(d.attributes["Vel"], s["vel"], rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(d.attributes["Idp"], s["idp"])
    np.testing.assert_allclose(d.attributes["Rhop"], s["rho"], rtol=1e-6)
    # DualSPHysics' Type, its bodies and fluids told apart by Mk (tests/test_solver_kinds.py)
    assert d.phase_attribute == "phase"
    np.testing.assert_array_equal(d.phases(), s["typ"] + 16 * mk)
    assert r.phase_names == {160: "fixed boundary", 177: "moving boundary", 194: "floating rigid body"}
    np.testing.assert_array_equal(d.attributes["Mk"], mk)
    assert r.metadata["units"]["Vel"] == "m/s"
    assert r.metadata["delimiter"] == ";"


@pytest.mark.parametrize("delim", ["\t", " "])
def test_txt_tab_and_whitespace(tmp_path, sample, delim):
    s = sample
    p = tmp_path / "dump.txt"
    fw.write_csv(p, ["x", "y", "z", "phase"], [s["pos"][:, 0], s["pos"][:, 1], s["pos"][:, 2], s["typ"]],
                 delimiter=delim)
    d, _ = _read(p)
    np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(d.phases(), s["typ"])


def test_csv_decimal_comma_and_text_column(tmp_path):
    p = tmp_path / "euro.csv"
    p.write_text("x;y;z;name;rho\n1,5;2,0;3,25;a;1000,5\n4,0;5,5;6,0;b;999,0\n")
    d, w = _read(p)
    np.testing.assert_allclose(d.positions, [[1.5, 2.0, 3.25], [4.0, 5.5, 6.0]])
    assert "name" not in d.attributes
    assert any("name" in m and "not numeric" in m for m in w)
    np.testing.assert_allclose(d.attributes["rho"], [1000.5, 999.0])


def test_csv_header_only_is_zero_particles(tmp_path):
    p = tmp_path / "empty_frame.csv"
    p.write_text("x,y,z,rho\n")
    d, w = _read(p)
    assert d.count == 0
    assert any("0 particles" in m for m in w)


# ----------------------------------------------------------------------------------- legacy VTK

@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("style", ["scalars", "field"])
def test_vtk_polydata_dualsphysics(tmp_path, sample, binary, style):
    s = sample
    p = tmp_path / "Part_0000.vtk"
    mk = (s["typ"] + 1).astype(np.uint8)
    fw.write_vtk_polydata(p, s["pos"], [("Idp", s["idp"]), ("Vel", s["vel"]), ("Rhop", s["rho"]),
                                        ("Type", s["typ"].astype(np.uint8)), ("Mk", mk)],
                          binary=binary, style=style)
    d, w = _read(p)
    assert not w
    if binary:
        np.testing.assert_array_equal(d.positions, s["pos"])
        np.testing.assert_array_equal(d.attributes["Vel"], s["vel"])
        np.testing.assert_array_equal(d.attributes["Rhop"], s["rho"])
    else:
        np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6)
        np.testing.assert_allclose(d.attributes["Vel"], s["vel"], rtol=1e-6)
        np.testing.assert_allclose(d.attributes["Rhop"], s["rho"], rtol=1e-6)
    np.testing.assert_array_equal(d.attributes["Idp"], s["idp"])
    # DualSPHysics' Type, its bodies and fluids told apart by Mk (tests/test_solver_kinds.py)
    assert d.phase_attribute == "phase"
    np.testing.assert_array_equal(d.phases(), s["typ"] + 16 * mk)
    np.testing.assert_array_equal(d.attributes["Mk"], mk)


@pytest.mark.parametrize("binary", [True, False])
def test_vtk_unstructured_splishsplash(tmp_path, sample, binary):
    s = sample
    p = tmp_path / "ParticleData_Fluid_7.vtk"
    # the exporter declares one more field than it writes (an attribute of unsupported type)
    fw.write_vtk_splishsplash(p, s["pos"], s["idp"], [("velocity", s["vel"]), ("density", s["rho"])],
                              declared_fields=3, binary=binary)
    d, w = _read(p)
    tol = {} if binary else {"rtol": 1e-6}
    (np.testing.assert_array_equal if binary else np.testing.assert_allclose)(d.positions, s["pos"], **tol)
    np.testing.assert_array_equal(d.attributes["id"], s["idp"])
    (np.testing.assert_array_equal if binary else np.testing.assert_allclose)(
        d.attributes["velocity"], s["vel"], **tol)
    np.testing.assert_array_equal(d.attributes["density"][:5], 0.0)    # left as read
    assert d.support_radius is None
    assert d.phase_attribute is None
    assert any("declares 3 arrays" in m for m in w)


def test_vtk_ascii_unstructured_51(tmp_path, sample):
    s = sample
    p = tmp_path / "grid.vtk"
    fw.write_vtk_ugrid_ascii(p, s["pos"], [("rho", s["rho"]), ("material", s["typ"]), ("vel", s["vel"])])
    r = read_particles_ex(p)
    d = r.data
    np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6)
    np.testing.assert_allclose(d.attributes["rho"], s["rho"], rtol=1e-6)
    np.testing.assert_allclose(d.attributes["vel"], s["vel"], rtol=1e-6)
    assert d.phase_attribute == "material"
    assert r.metadata["time"] == pytest.approx(0.25)


@pytest.mark.parametrize("binary", [True, False])
def test_vtk_written_by_meshio(tmp_path, sample, binary):
    s = sample
    p = tmp_path / "meshio.vtk"
    fw.write_meshio(p, s["pos"], {"Vel": s["vel"], "Rhop": s["rho"], "Type": s["typ"]},
                    file_format="vtk", binary=binary)
    d, _ = _read(p)
    np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6)
    np.testing.assert_allclose(d.attributes["Vel"], s["vel"], rtol=1e-6)
    np.testing.assert_array_equal(d.phases(), s["typ"])


def test_vtk_dataset_field_support(tmp_path, sample):
    s = sample
    p = tmp_path / "with_support.vtk"
    fw.write_vtk_polydata(p, s["pos"], [("Rhop", s["rho"])], binary=True)
    raw = p.read_bytes().replace(b"DATASET POLYDATA\n",
                                 b"DATASET POLYDATA\nFIELD FieldData 1\nsupport_radius 1 1 double\n"
                                 + np.array([0.03], ">f8").tobytes() + b"\n")
    p.write_bytes(raw)
    d, _ = _read(p)
    assert d.support_radius == pytest.approx(0.03)


# ----------------------------------------------------------------------------------- VTU / VTP

@pytest.mark.parametrize("binary,compression", [(False, None), (True, None), (True, "zlib")])
def test_vtu_meshio(tmp_path, sample, binary, compression):
    s = sample
    p = tmp_path / "PART_00001.vtu"
    fw.write_meshio(p, s["pos"].astype(np.float64), {"Velocity": s["vel"], "Density": s["rho"],
                                                     "Part type": s["typ"]},
                    file_format="vtu", binary=binary, compression=compression)
    d, w = _read(p)
    if binary:
        np.testing.assert_array_equal(d.positions, s["pos"])
        np.testing.assert_array_equal(d.attributes["Velocity"], s["vel"])
    else:
        np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6)
        np.testing.assert_allclose(d.attributes["Velocity"], s["vel"], rtol=1e-6)
    assert d.phase_attribute == "Part type"
    np.testing.assert_array_equal(d.phases(), s["typ"])


@pytest.mark.parametrize("kind", ["PolyData", "UnstructuredGrid"])
@pytest.mark.parametrize("encoding,compressor,header,bo,joint", [
    ("appended-raw", None, "UInt32", "<", False),        # GPUSPH
    ("appended-raw", None, "UInt64", ">", False),
    ("appended-raw", "zlib", "UInt64", "<", False),
    ("appended-base64", None, "UInt32", "<", False),
    ("appended-base64", "zlib", "UInt32", "<", True),
    ("binary", None, "UInt32", "<", False),
    ("binary", None, "UInt64", "<", True),
    ("binary", "zlib", "UInt32", ">", False),
    ("ascii", None, "UInt32", "<", False),
])
def test_vtk_xml_encodings(tmp_path, sample, kind, encoding, compressor, header, bo, joint):
    s = sample
    ext = ".vtp" if kind == "PolyData" else ".vtu"
    p = tmp_path / f"PART_00002{ext}"
    fluid = (s["typ"] % 2).astype(np.uint8)
    fw.write_vtk_xml(p, s["pos"].astype(np.float64),
                     [("Pressure", s["rho"] * 2), ("Velocity", s["vel"]), ("Density", s["rho"]),
                      ("Part type", s["typ"].astype(np.uint8)), ("Fluid number", fluid),
                      ("Part id", s["idp"])],
                     kind=kind, encoding=encoding, compressor=compressor, header_type=header,
                     byte_order=bo, joint_base64=joint, block_size=1000,
                     field_data={"TimeValue": 1.5, "support_radius": 0.07})
    r = read_particles_ex(p)
    d = r.data
    exact = encoding != "ascii"
    cmp = np.testing.assert_array_equal if exact else (lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6))
    cmp(d.positions, s["pos"])
    cmp(d.attributes["Velocity"], s["vel"])
    cmp(d.attributes["Density"], s["rho"])
    np.testing.assert_array_equal(d.attributes["Part id"], s["idp"])
    np.testing.assert_array_equal(d.attributes["Fluid number"], fluid)
    # GPUSPH's arrays: its fluids (Part type 0) told apart by Fluid number (tests/test_solver_kinds.py)
    assert d.phase_attribute == "phase"
    np.testing.assert_array_equal(d.phases(), np.where(s["typ"] == 0, 16 * fluid, s["typ"]))
    assert d.support_radius == pytest.approx(0.07)
    assert r.metadata["time"] == pytest.approx(1.5)
    assert all(a.dtype.isnative for a in d.attributes.values())


def test_gpusph_vector_headers_that_state_four_components_are_read_as_vtk_reads_them(tmp_path, sample):
    """GPUSPH's VTKWriter states its Position and Velocity blocks as 4-vectors' bytes (4x what
    follows; the offsets are right): VTK and ParaView read what the point count needs, and so
    do we; a file cut short is still refused."""
    s = sample
    p = tmp_path / "PART_00000.vtp"
    fw.write_vtk_xml(p, s["pos"].astype(np.float64), [("Velocity", s["vel"]), ("Density", s["rho"]),
                                                      ("Part type", s["typ"].astype(np.uint8))],
                     gpusph_headers=True)
    d = read_particles_ex(p).data
    np.testing.assert_array_equal(d.positions, s["pos"])
    np.testing.assert_array_equal(d.attributes["Velocity"], s["vel"])
    np.testing.assert_array_equal(d.attributes["Density"], s["rho"])
    cut = tmp_path / "PART_00001.vtp"
    cut.write_bytes(p.read_bytes()[:len(p.read_bytes()) // 2])
    with pytest.raises(ParticleDataError, match="truncated"):
        read_particles_ex(cut)


def test_vtp_unknown_type_skipped(tmp_path, sample):
    s = sample
    p = tmp_path / "strings.vtp"
    fw.write_vtk_xml(p, s["pos"], [("Density", s["rho"])], encoding="ascii",
                     extra_arrays_xml="<DataArray type='String' Name='label' format='ascii'>"
                                      "97 0</DataArray>\n")
    d, w = _read(p)
    assert "label" not in d.attributes
    assert any("label" in m and "String" in m for m in w)
    # the same warnings arrive as ReaderWarning without a list
    with pytest.warns(ReaderWarning, match="label"):
        read_particles(p)


# ----------------------------------------------------------------------------------- BGEO

@pytest.mark.parametrize("compress,name", [(False, "plain.bgeo"), (True, "ParticleData_Fluid_1.bgeo"),
                                           (True, "frame_0001.bgeo.gz")])
def test_bgeo(tmp_path, sample, compress, name):
    s = sample
    p = tmp_path / name
    labels = (s["typ"] % 2).astype(np.int32)
    fw.write_bgeo(p, s["pos"], [("velocity", 5, s["vel"]), ("id", 1, s["idp"].astype(np.int32)),
                                ("density", 0, s["rho"]), ("phase", 1, s["typ"]),
                                ("group", 4, labels), ("odd", 9, np.zeros(N, np.uint32))],
                  compress=compress, strings={"group": ["water", "oil"]})
    r = read_particles_ex(p)
    d = r.data
    np.testing.assert_array_equal(d.positions, s["pos"])
    np.testing.assert_array_equal(d.attributes["velocity"], s["vel"])
    np.testing.assert_array_equal(d.attributes["id"], s["idp"].astype(np.int32))
    np.testing.assert_array_equal(d.attributes["density"], s["rho"])
    np.testing.assert_array_equal(d.attributes["group"], labels)
    assert r.metadata["strings"]["group"] == ["water", "oil"]
    assert r.metadata["compressed"] is compress
    assert d.phase_attribute == "phase"
    np.testing.assert_array_equal(d.phases(), s["typ"])
    assert "odd" not in d.attributes
    assert any("odd" in m and "unknown Houdini type 9" in m for m in r.warnings)
    assert detect_format(p) == "bgeo"


# ----------------------------------------------------------------------------------- HDF5

def test_h5part_steps(tmp_path, sample):
    s = sample
    p = tmp_path / "run.h5part"
    steps = {}
    for k in (0, 5, 10):
        steps[k] = {"x": s["pos"][:, 0] + k, "y": s["pos"][:, 1], "z": s["pos"][:, 2],
                    "vx": s["vel"][:, 0], "vy": s["vel"][:, 1], "vz": s["vel"][:, 2],
                    "id": s["idp"], "h": np.full(N, 0.02 + 0.001 * k), "type": s["typ"]}
    fw.write_h5part(p, steps)
    r = read_particles_ex(p)
    assert r.metadata["steps"] == [0, 5, 10] and r.metadata["step"] == 0
    np.testing.assert_array_equal(r.data.positions, s["pos"])
    np.testing.assert_array_equal(r.data.attributes["v"], s["vel"])
    assert r.data.support_radius == pytest.approx(0.04)
    assert r.data.phase_attribute == "type"
    r5 = read_particles_ex(p, step=5)
    np.testing.assert_allclose(r5.data.positions[:, 0], s["pos"][:, 0] + 5)
    assert r5.metadata["time"] == pytest.approx(0.5)
    rl = read_particles_ex(p, step=-1)
    assert rl.metadata["step"] == 10
    assert rl.data.support_radius == pytest.approx(2 * 0.03)
    with pytest.raises(ParticleDataError, match="no Step#3.*0, 5, 10"):
        read_particles(p, step=3)


def test_pysph_layout(tmp_path, sample):
    s = sample
    p = tmp_path / "dam_break_100.hdf5"
    nf, nb = 200, N - 200
    fluid = {"x": s["pos"][:nf, 0].astype(np.float64), "y": s["pos"][:nf, 1].astype(np.float64),
             "z": s["pos"][:nf, 2].astype(np.float64), "u": s["vel"][:nf, 0], "v": s["vel"][:nf, 1],
             "w": s["vel"][:nf, 2], "rho": s["rho"][:nf],
             "h": np.full(nf, 0.013), "tag": np.zeros(nf, np.int32),
             "gradv": np.arange(nf * 9, dtype=np.float64)}
    solid = {"x": s["pos"][nf:, 0].astype(np.float64), "y": s["pos"][nf:, 1].astype(np.float64),
             "z": s["pos"][nf:, 2].astype(np.float64), "rho": s["rho"][nf:],
             "h": np.full(nb, 0.013), "tag": np.zeros(nb, np.int32)}
    fw.write_pysph(p, {"fluid": fluid, "solid": solid}, t=0.75, unstored=("arho", "au", "x0"))
    r = read_particles_ex(p)
    d = r.data
    np.testing.assert_array_equal(d.positions, s["pos"])
    assert d.phase_attribute == "phase"
    assert r.phase_names == {0: "fluid", 1: "solid"}
    np.testing.assert_array_equal(d.phases(), np.r_[np.zeros(nf), np.ones(nb)])
    np.testing.assert_array_equal(d.attributes["rho"], s["rho"])
    # u, v, w: the velocity vector (motion blur's attribute), the walls' filled with 0
    assert "u" not in d.attributes and d.attributes["velocity"].shape == (N, 3)
    np.testing.assert_array_equal(d.attributes["velocity"][:nf], s["vel"][:nf])
    np.testing.assert_array_equal(d.attributes["velocity"][nf:], 0.0)
    assert d.attributes["gradv"].shape == (N, 9)
    assert d.support_radius == pytest.approx(0.026)
    assert r.metadata["time"] == pytest.approx(0.75)
    # one line per array for the props it lacks; nothing about the props PySPH did not store
    assert [m.split(": ", 1)[1] for m in r.warnings] == [
        "PySPH array 'solid' has no props gradv, u, v, w: filled with 0"]



def test_a_pysph_2d_run_is_read_with_z_0_and_said_to_be_2d(tmp_path):
    p = tmp_path / "sedov_00050.hdf5"
    xy = np.random.default_rng(4).uniform(0, 1, (40, 2))
    fw.write_pysph(p, {"fluid": {"x": xy[:, 0], "y": xy[:, 1], "h": np.full(40, 0.05), "m": np.ones(40)}})
    r = read_particles_ex(p)
    np.testing.assert_array_equal(r.data.positions[:, 2], 0.0)
    assert any("PySPH array fluid has no z: read as 2-D particles with z = 0" in w for w in r.warnings)

def test_per_particle_smoothing_lengths_of_a_wide_range_are_said_for_pysph_and_tables(tmp_path):
    """An adaptive-h PySPH run (h 0.02 in its fine region, 0.12 in its coarse one) and a table
    with an h column: one support radius, 2 x mean(h), is said to smooth the fine region more
    than the solver (only Phantom's dumps said it, as the README promises for all); an even h
    says nothing."""
    rng = np.random.default_rng(6)
    xyz = rng.uniform(0, 1, (400, 3))
    h = np.where(xyz[:, 0] < 0.5, 0.02, 0.12)
    fw.write_pysph(tmp_path / "adaptive_00010.hdf5", {"fluid": {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                                                                "h": h, "m": np.ones(400)}})
    np.savetxt(tmp_path / "table.csv", np.column_stack([xyz, h]), delimiter=",", header="x,y,z,h", comments="")
    fw.write_pysph(tmp_path / "even_00010.hdf5", {"fluid": {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                                                            "h": np.full(400, 0.05), "m": np.ones(400)}})
    for name, solver in (("adaptive_00010.hdf5", "PySPH"), ("table.csv", "the solver")):
        r = read_particles_ex(tmp_path / name)
        said = [w for w in r.warnings if "smoothing lengths span" in w]
        assert len(said) == 1 and f"smoother than in {solver}" in said[0], r.warnings
        assert r.data.support_radius == pytest.approx(2 * h.mean(), rel=1e-5)
    assert not any("smoothing lengths span" in w for w in read_particles_ex(tmp_path / "even_00010.hdf5").warnings)
    gappy = h.copy()
    gappy[::7] = np.nan                                 # unset smoothing lengths: left out, as of the support
    fw.write_pysph(tmp_path / "gappy_00010.hdf5", {"fluid": {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                                                             "h": gappy, "m": np.ones(400)}})
    assert any("smoothing lengths span" in w for w in read_particles_ex(tmp_path / "gappy_00010.hdf5").warnings)


def test_hdf5_generic_and_phantom(tmp_path, sample):
    s = sample
    p = tmp_path / "generic.h5"
    fw.write_hdf5_positions(p, s["pos"], {"velocity": s["vel"], "material": s["typ"]})
    d, _ = _read(p)
    np.testing.assert_array_equal(d.positions, s["pos"])
    np.testing.assert_array_equal(d.attributes["velocity"], s["vel"])
    assert d.phase_attribute == "material"
    import h5py
    q = tmp_path / "phantom_00010.h5"
    with h5py.File(q, "w") as f:
        f.create_group("header").attrs["time"] = 3.0
        g = f.create_group("particles")
        g["xyz"] = s["pos"].astype(np.float64)
        g["h"] = np.full(N, 0.1, np.float32)
        g["itype"] = s["typ"].astype(np.int8)
        g["vxyz"] = s["vel"]
    r = read_particles_ex(q)
    np.testing.assert_array_equal(r.data.positions, s["pos"])
    assert r.data.phase_attribute == "itype"
    assert r.data.support_radius == pytest.approx(0.2)
    assert r.metadata["format"] == "phantom-hdf5" and r.metadata["time"] == 3.0


# ----------------------------------------------------------------------------------- NPZ

@pytest.mark.parametrize("layout", ["xyz", "positions", "compressed"])
def test_npz(tmp_path, sample, layout):
    s = sample
    p = tmp_path / "frame_3.npz"
    if layout == "xyz":
        np.savez(p, x=s["pos"][:, 0], y=s["pos"][:, 1], z=s["pos"][:, 2], vel=s["vel"], rho=s["rho"],
                 tag=s["typ"], h=np.float64(0.05), other=np.arange(3))
    elif layout == "positions":
        np.savez(p, positions=s["pos"], vel=s["vel"], rho=s["rho"], tag=s["typ"], h=np.float64(0.05),
                 other=np.arange(3))
    else:
        np.savez_compressed(p, pos=s["pos"], vel=s["vel"], rho=s["rho"], tag=s["typ"],
                            support_radius=np.float64(0.1), other=np.arange(3))
    d, w = _read(p)
    np.testing.assert_array_equal(d.positions, s["pos"])
    np.testing.assert_array_equal(d.attributes["vel"], s["vel"])
    np.testing.assert_array_equal(d.attributes["rho"], s["rho"])
    assert d.phase_attribute == "tag"
    assert d.support_radius == pytest.approx(0.1)
    assert "other" not in d.attributes and any("other" in m for m in w)


def test_npz_object_array_skipped(tmp_path, sample):
    p = tmp_path / "obj.npz"
    np.savez(p, positions=sample["pos"], names=np.array([{"a": 1}], dtype=object))
    d, w = _read(p)
    assert d.count == N and any("names" in m for m in w)


# ----------------------------------------------------------------------------------- sequences

def test_find_sequence_padded_with_gap(tmp_path):
    for i in list(range(0, 5)) + [7, 8]:
        (tmp_path / f"Part_{i:04d}.vtk").write_text("x")
    (tmp_path / "Part_0003_extra.vtk").write_text("x")
    (tmp_path / "Part_0004.csv").write_text("x")
    (tmp_path / "Other_0001.vtk").write_text("x")
    seq = find_sequence(tmp_path / "Part_0002.vtk")
    assert seq.frames == [0, 1, 2, 3, 4, 7, 8]
    assert seq.missing == [5, 6]
    assert [os.path.basename(x) for x in seq] == [f"Part_{i:04d}.vtk" for i in seq.frames]
    assert all(isinstance(x, str) for x in seq)


def test_find_sequence_unpadded(tmp_path):
    for i in (1, 2, 3, 10, 11, 100):
        (tmp_path / f"ParticleData_Fluid_{i}.bgeo").write_text("x")
    for i in (12, 3, 7):
        (tmp_path / f"out_{i}.h5").write_text("x")
    (tmp_path / "frame_0009.bgeo.gz").write_text("x")
    (tmp_path / "frame_0010.bgeo.gz").write_text("x")
    seq = find_sequence(str(tmp_path / "ParticleData_Fluid_10.bgeo"))
    assert seq.frames == [1, 2, 3, 10, 11, 100]
    assert seq[-1].endswith("ParticleData_Fluid_100.bgeo")
    h5 = find_sequence(tmp_path / "out_12.h5")
    assert h5.frames == [3, 7, 12] and h5.missing == [4, 5, 6, 8, 9, 10, 11]
    gz = find_sequence(tmp_path / "frame_0010.bgeo.gz")
    assert gz.frames == [9, 10]
    single = find_sequence(_touch(tmp_path / "mesh.ply"))
    assert list(single) == [str(tmp_path / "mesh.ply")]
    with pytest.raises(ParticleDataError):
        find_sequence(tmp_path / "nope_1.vtk")
    with pytest.raises(ParticleDataError, match="directory"):
        find_sequence(tmp_path)


def _touch(p):
    p.write_text("x")
    return p


# ----------------------------------------------------------------------------------- support radius

def test_support_radius_on_jittered_lattice():
    rng = np.random.default_rng(3)
    a = 0.02
    g = np.arange(40) * a
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pos = pos + rng.uniform(-0.05 * a, 0.05 * a, pos.shape)
    rng.shuffle(pos)
    sr = estimate_support_radius(pos)
    assert sr == pytest.approx(2.6 * a, rel=0.10)
    # a second lattice block far away does not change the spacing
    two = np.r_[pos, pos + 100.0]
    assert estimate_support_radius(two) == pytest.approx(sr, rel=0.02)
    # planar (2-D) data and duplicates
    flat = pos[np.abs(pos[:, 2]) < 0.5 * a].copy()
    assert estimate_support_radius(np.r_[flat, flat[:50]]) == pytest.approx(2.6 * a, rel=0.10)
    with pytest.raises(ParticleDataError):
        estimate_support_radius(np.zeros((1, 3)))
    with pytest.raises(ParticleDataError):
        estimate_support_radius(np.zeros((10, 3)))


def test_support_radius_exact_nn_against_brute_force():
    from readers import nearest_neighbour_distances
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 1, (1500, 3))
    pts[:200] *= 0.01                                # a dense cluster in a large box
    d = nearest_neighbour_distances(pts, max_queries=None)
    dd = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1))
    dd[dd == 0] = np.inf
    np.testing.assert_allclose(d, dd.min(axis=1), rtol=1e-12)


def test_guess_scales_from_masses_densities_and_spacing():
    from readers import guess_scales
    a = 0.05
    g = np.arange(12) * a
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)
    n = len(pos)
    rho = np.full(n, 1000.0, np.float32)
    rho[:10] = 0.0                                         # just emitted: not counted
    with_both = ParticleData(pos, {"Mass": np.full(n, 0.1), "Rhop": rho}, support_radius=0.3)
    s = guess_scales(with_both)
    assert (s.mass_attribute, s.density_attribute) == ("Mass", "Rhop")
    assert s.density_scale == pytest.approx(1e-3) and s.support_radius == pytest.approx(0.3)
    assert guess_scales(with_both, 0.2).support_radius == pytest.approx(0.2)     # given wins
    no_density = ParticleData(pos, {"m": np.full(n, 2.0), "density": np.zeros(n)})
    s = guess_scales(no_density)
    # the density attribute stays (its values become valid in later frames); the scale from masses
    assert s.mass_attribute == "m" and s.density_attribute == "density"
    assert s.density_scale == pytest.approx(a ** 3 / 2.0, rel=1e-4)
    assert s.support_radius == pytest.approx(2.6 * a, rel=1e-4)                  # estimated
    s = guess_scales(ParticleData(pos))
    assert (s.mass_attribute, s.density_attribute) == ("", "") and s.density_scale == pytest.approx(a ** 3, rel=1e-4)
    with pytest.raises(ParticleDataError):
        guess_scales(ParticleData(pos[:1]))


# ----------------------------------------------------------------------------------- phases

def test_guess_phase_attribute():
    assert guess_phase_attribute(["x", "Vel", "Rhop", "Type", "Mk"]) == "Type"
    assert guess_phase_attribute(["velocity", "density", "Fluid number"]) == "Fluid number"
    assert guess_phase_attribute(["fluidNumber", "tag"]) == "fluidNumber"
    assert guess_phase_attribute(["rho", "Mk"]) == "Mk"
    assert guess_phase_attribute(["rho", "material", "tag"]) == "material"
    assert guess_phase_attribute(["itype", "h"]) == "itype"
    assert guess_phase_attribute(["rho", "vel"]) is None


def test_phase_attribute_argument(tmp_path, sample):
    s = sample
    p = tmp_path / "p.npz"
    np.savez(p, positions=s["pos"], type=s["typ"], mat=(s["typ"] + 1), rho=s["rho"])
    assert read_particles(p).phase_attribute == "type"
    assert read_particles(p, "mat").phase_attribute == "mat"
    assert read_particles(p, "").phase_attribute is None
    with pytest.raises(ParticleDataError, match="'nope' not in the file"):
        read_particles(p, "nope")
    q = tmp_path / "q.npz"
    np.savez(q, positions=s["pos"], type=s["rho"])          # non-integer "type"
    w = []
    assert read_particles(q, warnings=w).phase_attribute is None
    assert any("non-integer" in m for m in w)


# ----------------------------------------------------------------------------------- bad files

def _write_all_formats(tmp_path, s):
    """One valid file per format (binary where the format has one)."""
    files = {}
    files["ply"] = tmp_path / "a.ply"
    fw.write_ply(files["ply"], s["pos"], {"density": s["rho"]})
    files["csv"] = tmp_path / "a.csv"
    fw.write_csv(files["csv"], ["x", "y", "z", "rho"], [s["pos"][:, 0], s["pos"][:, 1], s["pos"][:, 2], s["rho"]])
    files["vtk"] = tmp_path / "a.vtk"
    fw.write_vtk_polydata(files["vtk"], s["pos"], [("Rhop", s["rho"]), ("Vel", s["vel"])])
    files["vtu"] = tmp_path / "a.vtu"
    fw.write_vtk_xml(files["vtu"], s["pos"], [("Density", s["rho"])], kind="UnstructuredGrid")
    files["vtp"] = tmp_path / "a.vtp"
    fw.write_vtk_xml(files["vtp"], s["pos"], [("Density", s["rho"])], encoding="binary", compressor="zlib")
    files["bgeo"] = tmp_path / "a.bgeo"
    fw.write_bgeo(files["bgeo"], s["pos"], [("density", 0, s["rho"])])
    files["bgeo.gz"] = tmp_path / "b.bgeo"
    fw.write_bgeo(files["bgeo.gz"], s["pos"], [("density", 0, s["rho"])], compress=True)
    files["h5"] = tmp_path / "a.h5part"
    fw.write_h5part(files["h5"], {0: {"x": s["pos"][:, 0], "y": s["pos"][:, 1], "z": s["pos"][:, 2]}})
    files["npz"] = tmp_path / "a.npz"
    np.savez(files["npz"], positions=s["pos"], rho=s["rho"])
    return files


def test_all_valid_files_read(tmp_path, sample):
    for kind, p in _write_all_formats(tmp_path, sample).items():
        d, _ = _read(p)
        np.testing.assert_allclose(d.positions, sample["pos"], rtol=1e-6, err_msg=kind)


@pytest.mark.parametrize("kind", ["ply", "vtk", "vtu", "vtp", "bgeo", "bgeo.gz", "h5", "npz", "csv"])
def test_truncated(tmp_path, sample, kind):
    p = _write_all_formats(tmp_path, sample)[kind]
    raw = p.read_bytes()
    for frac in (0.5, 0.9):
        p.write_bytes(raw[: int(len(raw) * frac)])
        if kind == "csv":
            # a text table cut mid-row: the last row has too few fields
            p.write_bytes(raw[: int(len(raw) * frac)].rsplit(b",", 1)[0])
        with pytest.raises(ParticleDataError) as e:
            read_particles(p)
        assert str(p) in str(e.value)


@pytest.mark.parametrize("ext", [".ply", ".vtk", ".vtu", ".vtp", ".bgeo", ".h5", ".npz"])
def test_wrong_magic(tmp_path, ext):
    p = tmp_path / f"garbage{ext}"
    p.write_bytes(b"\x01\x02\x03garbage that is no particle file\x00" * 10)
    with pytest.raises(ParticleDataError, match="magic|not a"):
        read_particles(p)


def test_unknown_format(tmp_path):
    p = tmp_path / "blob.bin"
    p.write_bytes(b"\x00\x01\x02\x03" * 20)
    with pytest.raises(ParticleDataError, match="unknown file format"):
        read_particles(p)
    g = tmp_path / "x.csv.gz"
    g.write_bytes(gzip.compress(b"x,y,z\n1,2,3\n"))
    with pytest.raises(ParticleDataError, match="gzip"):
        read_particles(g)


def test_wrong_counts(tmp_path, sample):
    s = sample
    # legacy VTK: POINT_DATA differs from POINTS
    p = tmp_path / "counts.vtk"
    fw.write_vtk_polydata(p, s["pos"], [("Rhop", s["rho"])], binary=False)
    p.write_bytes(p.read_bytes().replace(f"POINT_DATA {N}".encode(), f"POINT_DATA {N - 1}".encode()))
    with pytest.raises(ParticleDataError, match="wrong counts"):
        read_particles(p)
    # VTU: NumberOfPoints larger than the arrays
    q = tmp_path / "counts.vtu"
    fw.write_vtk_xml(q, s["pos"], [("Density", s["rho"])], kind="UnstructuredGrid", encoding="binary")
    q.write_bytes(q.read_bytes().replace(f"NumberOfPoints='{N}'".encode(), f"NumberOfPoints='{N + 3}'".encode()))
    with pytest.raises(ParticleDataError, match="wrong counts"):
        read_particles(q)
    # BGEO: header claims more points than stored
    b = tmp_path / "counts.bgeo"
    fw.write_bgeo(b, s["pos"][:10], [("density", 0, s["rho"][:10])])
    raw = bytearray(b.read_bytes())
    raw[9:13] = (10_000).to_bytes(4, "big")
    b.write_bytes(bytes(raw))
    with pytest.raises(ParticleDataError, match="truncated"):
        read_particles(b)
    # PLY: header declares more vertices than the body has
    y = tmp_path / "counts.ply"
    fw.write_ply(y, s["pos"], {"density": s["rho"]}, text=True)
    y.write_bytes(y.read_bytes().replace(f"element vertex {N}".encode(), f"element vertex {N + 5}".encode()))
    with pytest.raises(ParticleDataError):
        read_particles(y)
    # CSV: a ragged row
    c = tmp_path / "ragged.csv"
    c.write_text("x,y,z,rho\n1,2,3,4\n5,6,7\n8,9,10,11\n")
    with pytest.raises(ParticleDataError, match="row 2.*3 fields"):
        read_particles(c)
    # HDF5: x, y, z of different lengths
    h = tmp_path / "ragged.h5"
    fw.write_h5part(h, {0: {"x": np.zeros(5), "y": np.zeros(4), "z": np.zeros(5)}})
    with pytest.raises(ParticleDataError):
        read_particles(h)


@pytest.mark.parametrize("kind", ["ply", "csv", "vtk", "vtu", "bgeo", "h5", "npz"])
def test_nan_positions(tmp_path, sample, kind):
    s = dict(sample)
    pos = s["pos"].copy()
    pos[[3, 10, 11], 1] = np.nan
    pos[20, 0] = np.inf
    s["pos"] = pos
    p = _write_all_formats(tmp_path, s)[kind]
    with pytest.raises(ParticleDataError, match=r"4 of 257 particles have non-finite positions"):
        read_particles(p)


@pytest.mark.parametrize("ext", SUPPORTED_EXTENSIONS)
def test_zero_byte_file(tmp_path, ext):
    p = tmp_path / f"empty{ext}"
    p.write_bytes(b"")
    with pytest.raises(ParticleDataError, match="empty"):
        read_particles(p)


@pytest.mark.parametrize("content", [b"   \n\n  \t\n", b"# only a comment\n"])
def test_empty_text_file(tmp_path, content):
    p = tmp_path / "blank.csv"
    p.write_bytes(content)
    with pytest.raises(ParticleDataError, match="no data|only comment"):
        read_particles(p)


def test_directory_and_missing(tmp_path):
    d = tmp_path / "frames.vtk"
    d.mkdir()
    with pytest.raises(ParticleDataError, match="directory"):
        read_particles(d)
    with pytest.raises(ParticleDataError, match="no such file"):
        read_particles(tmp_path / "missing.ply")


def test_vtk_unknown_type_skipped(tmp_path, sample):
    s = sample
    p = tmp_path / "unknown_type.vtk"
    fw.write_vtk_polydata(p, s["pos"], [("Rhop", s["rho"]), ("Vel", s["vel"])], binary=True)
    raw = p.read_bytes().replace(b"SCALARS Rhop float", b"SCALARS Rhop quaternion")
    p.write_bytes(raw)
    d, w = _read(p)
    assert "Rhop" not in d.attributes
    np.testing.assert_array_equal(d.attributes["Vel"], s["vel"])
    assert any("Rhop" in m and "quaternion" in m for m in w)


# Each format's damage comes from a seed fixed by its name (crc32: the same in every process,
# unlike hash(), which PYTHONHASHSEED changes), shown in the test id so a failure replays.
FUZZ_KINDS = ["ply", "vtk", "vtu", "vtp", "bgeo", "bgeo.gz", "h5", "npz", "csv"]
FUZZ_SEEDS = {kind: zlib.crc32(kind.encode()) for kind in FUZZ_KINDS}


@pytest.mark.parametrize("kind, seed", FUZZ_SEEDS.items(), ids=[f"{k}-seed{s}" for k, s in FUZZ_SEEDS.items()])
def test_corrupted_bytes_raise_only_particle_data_error(tmp_path, sample, kind, seed):
    """Random byte damage either reads or raises ParticleDataError, never anything else."""
    small = {k: (v[:40] if hasattr(v, "__len__") else v) for k, v in sample.items()}
    p = _write_all_formats(tmp_path, small)[kind]
    raw = bytearray(p.read_bytes())
    rng = np.random.default_rng(seed)
    for trial in range(25):
        bad = bytearray(raw)
        for i in rng.integers(0, len(bad), size=int(rng.integers(1, 8))):
            bad[i] = int(rng.integers(0, 256))
        if trial % 5 == 0:
            bad = bad[: int(rng.integers(1, len(bad)))]
        p.write_bytes(bytes(bad))
        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore")
            try:
                read_particles(p)
            except ParticleDataError:
                pass
            except Exception as exc:                  # the seed and trial replay it
                raise AssertionError(f"{kind}, seed {seed}, trial {trial}: {type(exc).__name__}: {exc}") from exc


# ----------------------------------------------------------------------------------- more layouts

def test_ply_lists_and_faces_go_through_plyfile(tmp_path, sample):
    import plyfile
    s = sample
    n = 20
    vert = np.empty(n, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("nbrs", "O"), ("phase", "u1")])
    vert["x"], vert["y"], vert["z"] = s["pos"][:n, 0], s["pos"][:n, 1], s["pos"][:n, 2]
    vert["phase"] = s["typ"][:n]
    for i in range(n):
        vert["nbrs"][i] = np.arange(i % 3 + 1, dtype=np.int32)
    face = np.empty(2, dtype=[("vertex_indices", "O")])
    face["vertex_indices"][0] = np.array([0, 1, 2], np.int32)
    face["vertex_indices"][1] = np.array([2, 3, 4], np.int32)
    for text in (True, False):
        p = tmp_path / f"lists_{text}.ply"
        plyfile.PlyData([plyfile.PlyElement.describe(vert, "vertex"),
                         plyfile.PlyElement.describe(face, "face")], text=text).write(str(p))
        d, w = _read(p)
        np.testing.assert_allclose(d.positions, s["pos"][:n], rtol=1e-6)
        np.testing.assert_array_equal(d.phases(), s["typ"][:n])
        assert any("list property 'nbrs'" in m for m in w)


def test_ply_ascii_crlf(tmp_path, sample):
    s = sample
    p = tmp_path / "crlf.ply"
    fw.write_ply(p, s["pos"][:30], {"density": s["rho"][:30]}, text=True)
    p.write_bytes(p.read_bytes().replace(b"\n", b"\r\n"))
    d, _ = _read(p)
    np.testing.assert_allclose(d.positions, s["pos"][:30], rtol=1e-6)
    np.testing.assert_allclose(d.attributes["density"], s["rho"][:30], rtol=1e-6)


def test_csv_paraview_points_and_comment_header(tmp_path, sample):
    s = sample
    p = tmp_path / "paraview.csv"
    fw.write_csv(p, ['"Points:0"', '"Points:1"', '"Points:2"', '"Velocity:0"', '"Velocity:1"',
                     '"Velocity:2"', '"Density"'],
                 [s["pos"][:, 0], s["pos"][:, 1], s["pos"][:, 2], s["vel"][:, 0], s["vel"][:, 1],
                  s["vel"][:, 2], s["rho"]])
    d, _ = _read(p)
    np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(d.attributes["Velocity"], s["vel"], rtol=1e-6, atol=1e-7)
    q = tmp_path / "commented.txt"
    body = "\n".join(f"{a:.9g} {b:.9g} {c:.9g} {r:.9g}" for (a, b, c), r in zip(s["pos"], s["rho"]))
    q.write_text("# generated by a solver\n# x y z rho\n" + body + "\n")
    d, _ = _read(q)
    np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(d.attributes["rho"], s["rho"], rtol=1e-6)


def test_vtk_ascii_cell_data_and_dataset_field(tmp_path):
    p = tmp_path / "cells.vtk"
    p.write_text("# vtk DataFile Version 2.0\nhand written\nASCII\n\nDATASET POLYDATA\n"
                 "POINTS 4 float\n0 0 0  1 0 0\n0 1 0\n0 0 1\n"
                 "VERTICES 4 8\n1 0\n1 1\n1 2\n1 3\n"
                 "POINT_DATA 4\nSCALARS phase int\nLOOKUP_TABLE default\n0 1 1 2\n"
                 "NORMALS n float\n1 0 0 0 1 0 0 0 1 1 1 1\n"
                 "CELL_DATA 4\nSCALARS cellval float 1\nLOOKUP_TABLE default\n9 9 9 9\n"
                 "FIELD more 1\nextra 1 4 float\n1 2 3 4\n")
    d, w = _read(p)
    np.testing.assert_array_equal(d.positions, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    np.testing.assert_array_equal(d.phases(), [0, 1, 1, 2])
    assert d.attributes["n"].shape == (4, 3)
    assert "cellval" not in d.attributes and "extra" not in d.attributes


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_paraviews_information_keys_inside_a_data_array_are_not_its_data(tmp_path, sample, encoding):
    """ParaView writes <InformationKey> ranges (L2_NORM_RANGE) inside a vector DataArray, before
    its numbers: they are the keys' text, not data (ASCII read them as 4 more values, "holds 124
    values"; inline base64 as a truncated header)."""
    s = sample
    plain, keyed = tmp_path / "plain.vtu", tmp_path / "keyed.vtu"
    fw.write_vtk_xml(plain, s["pos"].astype(np.float64), [("Velocity", s["vel"])], kind="UnstructuredGrid",
                     encoding=encoding)
    keys = ('<InformationKey name="L2_NORM_RANGE" location="vtkDataArray" length="2">'
            '<Value index="0">0.18</Value><Value index="1">1.41</Value></InformationKey>\n')
    xml = plain.read_text()
    for name in ("Name='Velocity'", "Name='Position'"):
        at = xml.index(">", xml.index(name)) + 1            # right after the DataArray's start tag
        xml = xml[:at] + keys + xml[at:]
    keyed.write_text(xml)
    a, b = read_particles_ex(plain).data, read_particles_ex(keyed).data
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.attributes["Velocity"], b.attributes["Velocity"])


def test_vtk_xml_two_pieces(tmp_path):
    p = tmp_path / "pieces.vtu"
    piece = ("<Piece NumberOfPoints='{n}' NumberOfCells='0'><Points>"
             "<DataArray type='Float32' NumberOfComponents='3' format='ascii'>{pts}</DataArray></Points>"
             "<PointData><DataArray type='Int32' Name='type' format='ascii'>{typ}</DataArray>"
             "{extra}</PointData></Piece>")
    xml = ("<?xml version='1.0'?><VTKFile type='UnstructuredGrid' version='0.1'><UnstructuredGrid>"
           + piece.format(n=2, pts="0 0 0 1 1 1", typ="0 0",
                          extra="<DataArray type='Float32' Name='only_here' format='ascii'>5 5</DataArray>")
           + piece.format(n=1, pts="2 2 2", typ="1", extra="")
           + "</UnstructuredGrid></VTKFile>")
    p.write_text(xml)
    r = read_particles_ex(p)
    np.testing.assert_array_equal(r.data.positions, [[0, 0, 0], [1, 1, 1], [2, 2, 2]])
    np.testing.assert_array_equal(r.data.phases(), [0, 0, 1])
    assert "only_here" not in r.data.attributes and any("only_here" in m for m in r.warnings)


def test_forced_format_and_extension_mismatch(tmp_path, sample):
    s = sample
    p = tmp_path / "really_ply.vtk"
    fw.write_ply(p, s["pos"], {"density": s["rho"]})
    d, w = _read(p)
    np.testing.assert_array_equal(d.positions, s["pos"])
    assert any("extension says .vtk" in m for m in w)
    q = tmp_path / "table.dat"
    fw.write_csv(q, ["x", "y", "z"], [s["pos"][:, 0], s["pos"][:, 1], s["pos"][:, 2]])
    d, _ = _read(q, format="csv")
    np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6, atol=1e-7)
    d, _ = _read(q)                                    # unknown extension, text: tried as table
    assert d.count == N
    with pytest.raises(ParticleDataError, match="unknown format"):
        read_particles(q, format="xyzzy")


def test_h5part_root_support_attribute_and_step_ignored(tmp_path, sample):
    s = sample
    p = tmp_path / "sr.h5"
    fw.write_h5part(p, {2: {"x": s["pos"][:, 0], "y": s["pos"][:, 1], "z": s["pos"][:, 2]}},
                    file_attrs={"support_radius": 0.3})
    assert read_particles(p).support_radius == pytest.approx(0.3)
    q = tmp_path / "plain.h5"
    fw.write_hdf5_positions(q, s["pos"], {})
    w = []
    read_particles(q, step=4, warnings=w)
    assert any("step=4 ignored" in m for m in w)


def test_pysph_npz_rejected_without_unpickling(tmp_path, sample):
    p = tmp_path / "pysph_out_10.npz"
    np.savez(p, version=2, particles=np.array({"fluid": {"x": sample["pos"][:, 0]}}, dtype=object),
             solver_data=np.array({"t": 0.1}, dtype=object))
    with pytest.raises(ParticleDataError, match="PySPH .npz"):
        read_particles(p)


def test_two_d_csv(tmp_path):
    p = tmp_path / "flat.csv"
    p.write_text("x,y,rho\n0,0,1\n1,0,1\n0,1,1\n")
    d, w = _read(p)
    np.testing.assert_array_equal(d.positions[:, 2], 0)
    assert any("2-D" in m for m in w)


def test_vtk_rectilinear_grid_through_meshio(tmp_path):
    p = tmp_path / "rect.vtk"
    p.write_text("# vtk DataFile Version 3.0\nrect\nASCII\nDATASET RECTILINEAR_GRID\nDIMENSIONS 2 2 1\n"
                 "X_COORDINATES 2 float\n0 1\nY_COORDINATES 2 float\n0 2\nZ_COORDINATES 1 float\n5\n"
                 "POINT_DATA 4\nSCALARS type int 1\nLOOKUP_TABLE default\n0 1 2 3\n")
    d, w = _read(p)
    np.testing.assert_array_equal(d.positions, [[0, 0, 5], [1, 0, 5], [0, 2, 5], [1, 2, 5]])
    np.testing.assert_array_equal(d.phases(), [0, 1, 2, 3])
    assert any("meshio" in m for m in w)


def test_csv_with_preamble_lines(tmp_path, sample):
    s = sample
    p = tmp_path / "Dambreak_0001.csv"
    rows = "\n".join(f"{a:.9g};{b:.9g};{c:.9g};{r:.9g};{t};" for (a, b, c), r, t in
                     zip(s["pos"], s["rho"], s["typ"]))
    p.write_text("Case:CaseDambreak;\nNpart:257;\nsupport_radius: 0.04\n"
                 "Pos.x [m];Pos.y [m];Pos.z [m];Rhop [kg/m^3];Type;\n" + rows + "\n")
    d, w = _read(p)
    np.testing.assert_allclose(d.positions, s["pos"], rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(d.phases(), s["typ"])
    assert d.support_radius == pytest.approx(0.04)


def test_arrays_are_writable_and_native(tmp_path, sample):
    s = dict(sample)
    files = _write_all_formats(tmp_path, s)
    p = tmp_path / "u8.vtk"
    fw.write_vtk_polydata(p, s["pos"], [("Type", s["typ"].astype(np.uint8))], binary=True)
    files["vtk_u8"] = p
    q = tmp_path / "native.vtu"
    fw.write_vtk_xml(q, s["pos"], [("Type", s["typ"].astype(np.uint8)), ("Density", s["rho"])],
                     kind="UnstructuredGrid")
    files["vtu_native"] = q
    for kind, path in files.items():
        d, _ = _read(path)
        assert d.positions.flags.writeable and d.positions.dtype == np.float32, kind
        for name, a in d.attributes.items():
            assert a.flags.writeable, (kind, name)
            assert a.dtype.isnative, (kind, name)


# ---------------------------------------------------------------------------------------
# rest densities and masses of solver output (issue 26, finding 8)

def _splish_frame(folder, name, pos, rho):
    path = str(folder / name)
    fw.write_bgeo(path, pos, [("id", 1, np.arange(len(pos), dtype=np.int32)), ("density", 0, rho)], compress=True)
    result = frames_module().decode(path, "AUTO", [])
    return result.data, result.metadata


def frames_module():
    from readers import frames
    return frames


def test_splishsplash_rest_densities_and_volume_come_from_its_scene_file(tmp_path):
    from readers import guess_scales
    r = 0.02
    out = tmp_path / "out"
    (out / "partio").mkdir(parents=True)
    fw.write_splishsplash_scene(str(out), "Scene", r, materials={"Water": 997.0})
    pos = fw.jittered_block((6, 6, 6), 2 * r, seed=1)
    # just emitted: no valid density anywhere in the frame
    data, metadata = _splish_frame(out / "partio", "ParticleData_Water_1.bgeo", pos, np.zeros(len(pos)))
    s = guess_scales(data, 0.0, metadata)
    assert (s.density_attribute, s.mass_attribute) == ("density", "")
    assert s.rest_densities == {0: 997.0} and "density0 of 'Water'" in s.rest_source
    assert s.particle_volume == pytest.approx((2 * r) ** 3, rel=1e-9)         # SPlisHSPlasH's (2r)^3
    assert s.density_scale == pytest.approx(1 / 997.0)
    # a fluid without a material entry: the solver's default density0
    data, metadata = _splish_frame(out / "partio", "ParticleData_Oil_1.bgeo", pos, np.zeros(len(pos)))
    s = guess_scales(data, 0.0, metadata)
    assert s.rest_densities == {0: 1000.0} and "default density0" in s.rest_source
    # valid densities: the volume is fitted relative to density0 (the writer's 0.8 (2r)^3)
    pos, rho = fw.splishsplash_state((8, 8, 8), r, 997.0, seed=2)
    data, metadata = _splish_frame(out / "partio", "ParticleData_Water_2.bgeo", pos, rho)
    s = guess_scales(data, 0.0, metadata)
    assert s.rest_densities == {0: 997.0}
    assert s.particle_volume == pytest.approx(0.8 * (2 * r) ** 3, rel=0.03)


def test_splishsplash_scene_is_the_one_that_defines_the_fluid(tmp_path):
    """Several scene files in <out>/scene (another scene run into the same output, a copy of a
    shipped one): the one whose fluids include the file's is read, whatever the names' order;
    of several that do, or where none does, the one written last."""
    import os

    from readers.solvers import recognise
    out = tmp_path / "out"
    (out / "partio").mkdir(parents=True)
    shipped = fw.write_splishsplash_scene(str(out), "A_shipped", 0.025, materials={"Fluid": 1000.0})
    ours = fw.write_splishsplash_scene(str(out), "B_ours", 0.017, materials={"heavy": 1000.0, "light": 250.0})
    os.utime(ours, (1e9, 1e9))                                        # older than the shipped copy
    config = recognise(str(out / "partio" / "ParticleData_light_35.bgeo")).config
    assert config.path == ours and config.support_radius == pytest.approx(4 * 0.017)
    assert config.rest_density(str(out / "partio" / "ParticleData_light_35.bgeo"))[0] == 250.0
    # a fluid no scene file names (and a mesh, which names none): the newest, the shipped copy here
    assert recognise(str(out / "partio" / "ParticleData_Oil_1.bgeo")).config.path == shipped
    # two that name it: the newer
    newer = fw.write_splishsplash_scene(str(out), "C_rerun", 0.02, materials={"light": 300.0})
    os.utime(newer, (2e9, 2e9))
    assert recognise(str(out / "partio" / "ParticleData_light_35.bgeo")).config.path == newer


def test_merged_fluid_files_take_each_fluids_density0_and_the_scene_files_support(tmp_path):
    """A solver's fluids of one frame merged a phase per file (Time Series off, several files):
    each phase's rest density is its own fluid's density0 (a spray fluid's median density is
    far below it), and the support comes from the scene file, as for one file alone."""
    from kernels.particles import merge_particles
    from readers import guess_scales
    r = 0.02
    out = tmp_path / "out"
    (out / "partio").mkdir(parents=True)
    fw.write_splishsplash_scene(str(out), "Scene", r, materials={"heavy": 1000.0, "light": 250.0})
    heavy_pos, heavy_rho = fw.splishsplash_state((8, 8, 8), r, 1000.0, seed=5)
    light_pos, light_rho = fw.splishsplash_state((8, 8, 4), r, 250.0, origin=(1.0, 0.0, 0.0), seed=6)
    light_rho[: len(light_rho) * 2 // 3] *= 0.4                      # mostly spray
    parts = [_splish_frame(out / "partio", f"ParticleData_{name}_7.bgeo", pos, rho)[0]
             for name, pos, rho in (("heavy", heavy_pos, heavy_rho), ("light", light_pos, light_rho))]
    merged = merge_particles(parts)
    s = guess_scales(merged, 0.0, {})
    assert s.rest_densities == {0: 1000.0, 1: 250.0}
    assert "density0 of 'light'" in s.rest_source
    assert s.support_radius == pytest.approx(4 * r) and "Scene.json" in s.support_source
    assert s.conventions.up_axis == "Y" and "Scene.json" in s.conventions.up_reason
    # a fluid the scene does not name: the solver's default density0, as for one file
    other = _splish_frame(out / "partio", "ParticleData_Oil_7.bgeo", light_pos, light_rho)[0]
    assert guess_scales(merge_particles([parts[0], other]), 0.0, {}).rest_densities == {0: 1000.0, 1: 1000.0}
    # files of no solver: each phase's median, as before
    plain = [ParticleData(p.positions, dict(p.attributes), None, None, str(tmp_path / f"p{k}.bgeo"))
             for k, p in enumerate(parts)]
    rest = guess_scales(merge_particles(plain), 4 * r, {}).rest_densities
    assert rest[1] == pytest.approx(float(np.median(light_rho)))


def test_a_phase_without_valid_densities_takes_its_rest_density_from_later_frames(tmp_path):
    from readers import complete_rest_densities, guess_scales
    r = 0.02
    (tmp_path / "partio").mkdir()
    first = fw.jittered_block((3, 3, 8), 2 * r, seed=3)[:70]
    data, metadata = _splish_frame(tmp_path / "partio", "ParticleData_Jet_1.bgeo", first, np.zeros(70))
    support = 4 * r
    s = guess_scales(data, support, metadata)
    assert s.density_attribute == "density" and not s.rest_densities and s.particle_volume == 0
    pos, rho = fw.splishsplash_state((8, 8, 8), r, 1000.0, seed=4)
    later, _ = _splish_frame(tmp_path / "partio", "ParticleData_Jet_2.bgeo", pos, rho)
    read = []

    def frames():
        for d in (later, later):
            read.append(d)
            yield d
    done = complete_rest_densities(s, data, frames())
    assert len(read) == 1                                    # stops at the first frame that says
    assert done.rest_densities == {0: pytest.approx(float(np.median(rho)))}
    assert "ParticleData_Jet_2" in done.rest_source
    # the masses V x rest reproduce the solver's: 1000 x 0.8 (2r)^3
    assert done.particle_volume * done.rest_densities[0] == pytest.approx(1000 * 0.8 * (2 * r) ** 3, rel=0.03)
    assert done.density_scale == pytest.approx(1 / float(np.median(rho)))
    # nothing missing: the scales stay as they are, no frame is read
    assert complete_rest_densities(done, data, iter(())) is done


def test_splishsplash_rigid_bodies_come_from_its_scene_file(tmp_path):
    """RigidBodies in the scene file's order (body k is rb_data_<k>_*): colour clamped, a bad
    colour None, an entry that is no object still holding its index; the public run's container
    (body 0) is a wall the fluid fills."""
    import json

    from readers.solvers import recognise, splishsplash_body
    from public_data import public_set
    public = str(public_set() / "vtk" / "rb_data_0_1.vtk")
    body = splishsplash_body(public, recognise(public).config)
    assert (body.index, body.is_wall, body.map_invert) == (0, True, True)
    assert body.color == (0.1, 0.4, 0.6, 1.0)
    (tmp_path / "scene").mkdir()
    (tmp_path / "vtk").mkdir()
    (tmp_path / "scene" / "s.json").write_text(json.dumps({
        "Configuration": {"particleRadius": 0.01},
        "RigidBodies": [{"color": [2, 0.5, -1]}, "junk", {"color": "red", "mapInvert": 1}]}))
    path = str(tmp_path / "vtk" / "rb_data_2_1.vtk")
    config = recognise(path).config
    assert [b.color for b in config.rigid_bodies] == [(1.0, 0.5, 0.0, 1.0), None, None]
    assert splishsplash_body(path, config).map_invert is False     # 1 is not JSON's true
    assert splishsplash_body(str(tmp_path / "vtk" / "rb_data_3_1.vtk"), config) is None
    assert splishsplash_body(str(tmp_path / "vtk" / "ParticleData_F_1.vtk"), config) is None
