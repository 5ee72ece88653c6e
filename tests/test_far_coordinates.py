"""Data far from zero (UTM coordinates) keeps its detail: float64 positions that float32 cannot
hold are recentred about a round origin (kernels/particles.py recentring_origin)."""
from __future__ import annotations

import os
import sys

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from kernels.particles import ParticleData, file_positions, merge_particles, positions_about  # noqa: E402
from readers import estimate_support_radius, read_particles  # noqa: E402

SPACING = 0.01
UTM = np.array([5e5, 4e6, 10.0])


def lattice(offset, n=20):
    grid = np.stack(np.meshgrid(*[np.arange(n) * SPACING] * 3, indexing="ij"), -1).reshape(-1, 3)
    return grid + np.asarray(offset, np.float64)


def write_csv(path, positions):
    np.savetxt(path, positions, delimiter=",", header="x,y,z", comments="", fmt="%.6f")
    return str(path)


def test_a_csv_at_utm_coordinates_keeps_every_particle_apart(tmp_path):
    file = lattice(UTM)
    data = read_particles(write_csv(tmp_path / "utm.csv", file), warnings=[])
    assert data.origin == (5e5, 4e6, 10.0)                       # round, and exact in float32
    assert len(np.unique(data.positions, axis=0)) == len(file)    # was 280 positions of 8,000
    np.testing.assert_allclose(file_positions(data), file, atol=1e-6)
    assert abs(estimate_support_radius(data.positions) - 2.6 * SPACING) < 1e-3


def test_data_near_zero_is_not_recentred(tmp_path):
    data = read_particles(write_csv(tmp_path / "near.csv", lattice((3.0, -2.0, 1.0))), warnings=[])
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
