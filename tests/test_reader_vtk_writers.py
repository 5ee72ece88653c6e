"""The VTK readers on files VTK's own writers made (tests/fixtures/vtk_writers/README.md says
how), and on the string arrays of legacy files as vtkDataWriter encodes them."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from readers import read_particles, read_particles_ex  # noqa: E402
from readers._common import parse_floats  # noqa: E402

WRITTEN_BY_VTK = Path(__file__).parent / "fixtures" / "vtk_writers"


@pytest.mark.parametrize("name", ["one_particle_binary.vtp", "one_particle_appended64.vtp"])
def test_base64_arrays_of_one_byte_in_one_stream_with_their_header(name):
    """VTK writes a 4-byte header and a 1-byte array as one base64 stream ("AQAAAAA="): its
    padding lies in the header's characters, and the array was read from the next array's
    characters (Type 1 and Mk 24 instead of 0 and 5) or refused as truncated."""
    d = read_particles(WRITTEN_BY_VTK / name, warnings=[])
    np.testing.assert_array_equal(d.positions, [[1.0, 2.0, 3.0]])
    assert d.attributes["Type"].tolist() == [0] and d.attributes["Mk"].tolist() == [5]


def test_an_empty_ascii_file_is_an_empty_frame():
    """An emitter's first frame: no points, empty ASCII arrays (blank text, which NumPy's
    parser read as one value -1)."""
    warnings = []
    d = read_particles(WRITTEN_BY_VTK / "empty_ascii.vtu", warnings=warnings)
    assert d.positions.shape == (0, 3)
    assert any("0 particles" in w for w in warnings)
    assert parse_floats(b"\n   ").size == 0 and parse_floats("").size == 0


@pytest.mark.parametrize("name", ["string_field_ascii.vtk", "string_field_binary.vtk"])
def test_a_string_array_is_stepped_over_and_the_arrays_after_it_read(name):
    """A string array (a case name, labels) is skipped with a warning; the numeric arrays
    after it in the same FIELD block and the dataset's TimeValue are read, not lost."""
    r = read_particles_ex(WRITTEN_BY_VTK / name)
    np.testing.assert_array_equal(r.data.positions, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(r.data.attributes["Rhop"], [1000, 1001, 1002])
    assert "label" not in r.data.attributes and r.metadata.get("time") == 0.5
    assert sum("of strings" in w for w in r.warnings) == 2


def _binary_string(s: bytes) -> bytes:
    """One string as vtkDataWriter writes it in a BINARY file: a big-endian length whose top two
    bits give its size (11: 1 byte, 10: 2, 01: 4), then the bytes."""
    n = len(s)
    if n < 1 << 6:
        return bytes([0xC0 | n]) + s
    if n < 1 << 14:
        return (0x8000 | n).to_bytes(2, "big") + s
    return (0x40000000 | n).to_bytes(4, "big") + s


def test_binary_strings_of_every_length_header(tmp_path):
    """Strings of 0, 3, 100 and 20,000 bytes (one-, two- and four-byte lengths) before a float
    array: the float array is read whole."""
    labels = [b"", b"abc", b"x" * 100, b"y" * 20_000]
    body = (b"# vtk DataFile Version 4.2\nstrings\nBINARY\nDATASET POLYDATA\nPOINTS 4 float\n"
            + np.arange(12, dtype=">f4").tobytes() + b"\nPOINT_DATA 4\nFIELD FieldData 2\n"
            + b"label 1 4 string\n" + b"".join(_binary_string(s) for s in labels)
            + b"\nRhop 1 4 float\n" + np.array([1, 2, 3, 4], ">f4").tobytes() + b"\n")
    path = tmp_path / "strings.vtk"
    path.write_bytes(body)
    d = read_particles(path, warnings=[])
    np.testing.assert_array_equal(d.attributes["Rhop"], [1, 2, 3, 4])
    np.testing.assert_array_equal(d.positions.ravel(), np.arange(12))


def test_a_truncated_string_array_names_the_file(tmp_path):
    body = (b"# vtk DataFile Version 4.2\nstrings\nBINARY\nDATASET POLYDATA\nPOINTS 1 float\n"
            + np.zeros(3, ">f4").tobytes() + b"\nPOINT_DATA 1\nFIELD FieldData 1\nlabel 1 1 string\n"
            + bytes([0xC0 | 40]) + b"short")
    path = tmp_path / "cut.vtk"
    path.write_bytes(body)
    from kernels.particles import ParticleDataError
    with pytest.raises(ParticleDataError, match="cut.vtk.*truncated"):
        read_particles(path, warnings=[])
