"""Issue 11, imports: files that declare or decompress to far more than they hold are read
within the import memory budget or refused (naming the file, the declared size and the
budget) before anything big is allocated; links out of an HDF5 file are never followed."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
import tracemalloc

import numpy as np
import pytest

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(_HERE)
for _p in (_ROOT, _HERE):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import hostile_files as hf  # noqa: E402

from kernels.particles import ParticleDataError  # noqa: E402
from readers import budget, delimited, read_particles  # noqa: E402

BUDGET = 1 << 30          # the tests' budget: machine-independent refusals


@pytest.fixture(autouse=True)
def one_gib_budget(monkeypatch):
    monkeypatch.delenv(budget.ENV_BUDGET, raising=False)
    budget.set_memory_budget(nbytes=BUDGET)
    yield
    budget.set_memory_budget()


def peak_while(fn):
    """(result or exception, peak bytes numpy and Python allocated while fn ran)."""
    tracemalloc.start()
    try:
        try:
            out = fn()
        except ParticleDataError as e:
            out = e
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


OVER_BUDGET = ": {} of data declared; reading it needs about {}, more than the import memory budget of 1.1 GB"


@pytest.mark.parametrize("case, reason", [
    ("vtu_zlib_declared", "the compression header declares 1073741824 bytes, the point count needs 120"),
    ("npz_member", "the array headers (1 arrays)" + OVER_BUDGET.format("4.2 GB", "12.6 GB")),
    ("h5part_unwritten", "dataset '/Step#0/x' declares 400,000,000 values ((400000000,)) but none were written"),
    ("structured_points", "DATASET STRUCTURED_POINTS (its DIMENSIONS and counts)"
                          + OVER_BUDGET.format("8.2 GB", "24.7 GB")),
    ("csv_commas_header", "5,000,001 fields in line 1; particle files have at most 4,096"),
])
def test_bombs_are_refused_before_allocating(tmp_path, case, reason):
    write, ext = hf.BOMBS[case]
    path = write(str(tmp_path / f"bomb{ext}"))
    err, peak = peak_while(lambda: read_particles(path))
    assert isinstance(err, ParticleDataError), err
    msg = str(err)
    print(f"{case}: {os.path.getsize(path):,} bytes, peak {peak / 2**20:.1f} MiB: {msg}")
    assert msg.startswith(path) and reason in msg
    assert peak < 64 << 20, f"{case}: {peak / 2**20:.0f} MiB allocated before refusing"


def test_gzip_bgeo_reads_only_what_its_header_declares(tmp_path):
    """90 trailing members of 64 MiB zeros (a 6 MB file, 5.6 GiB inflated): the 10 points
    are read, the members after them are never inflated."""
    path = hf.bomb_gzip_bgeo(str(tmp_path / "bomb.bgeo"))
    data, peak = peak_while(lambda: read_particles(path))
    assert data.count == 10
    np.testing.assert_array_equal(data.positions, hf.small_particles())
    assert peak < 32 << 20, f"{peak / 2**20:.0f} MiB"


def test_vtu_block_cannot_inflate_past_its_header(tmp_path):
    """A block header that agrees with NumberOfPoints (120 bytes) over a zlib stream of
    1 GiB zeros: inflation stops at the declared size."""
    path = hf.bomb_vtu_zlib(str(tmp_path / "bomb.vtu"), honest_header=True)
    err, peak = peak_while(lambda: read_particles(path))
    assert isinstance(err, ParticleDataError) and path in str(err)
    assert "block 0 decompressed to 121 bytes, header says 120" in str(err)
    assert peak < 32 << 20


def test_csv_row_of_commas_after_the_header_is_a_clear_error(tmp_path):
    path = hf.bomb_csv_commas(str(tmp_path / "rows.csv"), as_header=False)
    err, peak = peak_while(lambda: read_particles(path))
    assert isinstance(err, ParticleDataError)
    assert f"{path}: row 3 of the data" in str(err) and "has 5000000 fields, the header has 3" in str(err)
    assert peak < 128 << 20


def write_csv_table(path, kind: str, rows: int = 20_000):
    """A table of x, y, z, density, pressure that the CSV reader takes by ``kind``'s path: ``fast``
    (one text parse), ``one_empty_field``, ``decimal_comma`` (';' and ',', an Excel export),
    ``text_column`` (a column of words, skipped); returns (path, the values written)."""
    values = np.random.default_rng(0).uniform(0, 1, (rows, 5))
    sep = ";" if kind == "decimal_comma" else ","
    lines = [sep.join(f"{v:.7f}" for v in row) for row in values]
    header = sep.join(["x", "y", "z", "density", "pressure"])
    if kind == "decimal_comma":
        lines = [line.replace(".", ",") for line in lines]
    if kind == "one_empty_field":
        lines[rows // 2] = "0.5,0.5,0.5,,1.0"
        values[rows // 2] = (0.5, 0.5, 0.5, np.nan, 1.0)
    if kind == "text_column":
        header, lines = header + ",phase", [line + ",water" for line in lines]
    with open(path, "w") as f:
        f.write("\n".join([header] + lines) + "\n")
    return path, values


@pytest.mark.parametrize("kind", ["fast", "one_empty_field", "decimal_comma", "text_column"])
def test_a_csv_reads_within_the_budget_its_text_was_checked_against(tmp_path, kind):
    """Every path of the CSV reader keeps to the memory the budget check counted for its text
    (delimited.text_cost): a file with one empty field, decimal commas or a text column took
    ~2.3x it (a Python string per field of the whole table), the fast path 1.1x (the file's bytes
    and text kept throughout), so a file that passed the check was read beyond the budget. At a
    budget of the cost the file reads, below it it is refused, naming the file."""
    path, values = write_csv_table(str(tmp_path / f"{kind}.csv"), kind)
    with open(path, "rb") as f:
        text = f.read()
    cost = delimited.text_cost(len(text), text.count(b"\n") + 1)
    budget.set_memory_budget(nbytes=cost)
    data, peak = peak_while(lambda: read_particles(path))
    assert not isinstance(data, ParticleDataError), data
    assert data.count == len(values)
    assert np.allclose(data.positions + np.asarray(data.origin), values[:, :3], atol=1e-6)
    assert np.allclose(data.attributes["density"], values[:, 3], atol=1e-6, equal_nan=True)
    assert peak <= cost, f"{peak:,} bytes allocated reading a table whose check counted {cost:,}"
    budget.set_memory_budget(nbytes=cost - 1)
    refusal = peak_while(lambda: read_particles(path))[0]
    assert isinstance(refusal, ParticleDataError)
    assert str(refusal).startswith(f"{path}: the text ({len(text):,} bytes") and "import memory budget" in str(refusal)


def write_ascii_vtp(path, points: int = 40_000):
    """PolyData with ASCII Points and a density (what ParaView's ASCII export writes)."""
    rng = np.random.default_rng(1)
    positions, density = rng.uniform(0, 1, (points, 3)), rng.uniform(900, 1100, points)
    with open(path, "w") as f:
        f.write(f'<?xml version="1.0"?>\n<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian">'
                f'<PolyData><Piece NumberOfPoints="{points}" NumberOfVerts="0"><PointData>'
                '<DataArray type="Float32" Name="density" format="ascii">\n')
        np.savetxt(f, density, fmt="%.4f")
        f.write('</DataArray></PointData><Points><DataArray type="Float32" NumberOfComponents="3" format="ascii">\n')
        np.savetxt(f, positions, fmt="%.7f")
        f.write("</DataArray></Points></Piece></PolyData></VTKFile>\n")
    return path, positions, density


def test_an_ascii_vtk_xml_file_reads_within_the_budget_its_size_was_checked_against(tmp_path):
    """An ASCII VTU/VTP reads within the file-size copies its check counts (budget.WORKING_COPIES):
    its DataArrays' text was held as the file's bytes, a copy of them, the tree's text, an encoded
    copy and the parsed values (2.4x the check; it is now parsed as the XML parser hands it over).
    At a budget of the check the file reads, below it it is refused, naming the file."""
    path, positions, density = write_ascii_vtp(str(tmp_path / "ascii.vtp"))
    cost = os.path.getsize(path) * budget.WORKING_COPIES
    budget.set_memory_budget(nbytes=cost)
    data, peak = peak_while(lambda: read_particles(path))
    assert not isinstance(data, ParticleDataError), data
    assert np.allclose(data.positions, positions, atol=1e-6)
    assert np.allclose(data.attributes["density"], density, atol=1e-3)
    assert peak <= cost, f"{peak:,} bytes allocated reading a file whose check counted {cost:,}"
    budget.set_memory_budget(nbytes=cost - 1)
    refusal = peak_while(lambda: read_particles(path))[0]
    assert isinstance(refusal, ParticleDataError)
    assert str(refusal).startswith(f"{path}: the file: ") and "import memory budget" in str(refusal)


def test_budget_setting_and_environment(monkeypatch, tmp_path):
    """The budget follows the setting; the environment variable wins; a file within the
    budget reads."""
    path = hf.bomb_npz(str(tmp_path / "b.npz"), rows=1000, body=12000)
    assert read_particles(path).count == 1000
    budget.set_memory_budget(nbytes=10_000)
    with pytest.raises(ParticleDataError, match="budget of 10.0 kB"):
        read_particles(path)
    monkeypatch.setenv(budget.ENV_BUDGET, "1M")
    assert budget.memory_budget() == 1 << 20
    assert read_particles(path).count == 1000
    monkeypatch.delenv(budget.ENV_BUDGET)
    budget.set_memory_budget(fraction=0.5)
    assert budget.memory_budget() == budget.physical_memory() // 2


def test_a_refusal_names_where_the_budget_came_from_and_a_bad_variable_is_refused(monkeypatch, tmp_path):
    """SPH_IMPORT_MEMORY_BUDGET wins over the preference: a refusal under it names it (it named
    the preference, whose change then changed nothing); a value that is not a size (1e3, abc)
    refuses the read naming the variable and the value (it was ignored without a word)."""
    path = hf.bomb_npz(str(tmp_path / "b.npz"), rows=1000, body=12000)
    budget.set_memory_budget(fraction=1e-9)
    with pytest.raises(ParticleDataError, match=re.escape(f"({budget.PREFERENCE_HINT})")):
        read_particles(path)
    monkeypatch.setenv(budget.ENV_BUDGET, "10K")
    with pytest.raises(ParticleDataError, match=re.escape(f"budget of 10.2 kB ({budget.ENV_BUDGET}=10K, which wins")):
        read_particles(path)
    for bad in ("1e3", "abc"):
        monkeypatch.setenv(budget.ENV_BUDGET, bad)
        with pytest.raises(ParticleDataError, match=re.escape(f"{budget.ENV_BUDGET}='{bad}' is not a size")):
            read_particles(path)


def test_positions_beyond_float32_are_refused(tmp_path):
    path = str(tmp_path / "far.npz")
    pos = np.zeros((4, 3))
    pos[2, 1] = 1e40
    np.savez(path, positions=pos)
    with pytest.raises(ParticleDataError, match=r"far.npz: 1 of 4 particles have positions beyond 3.4"):
        read_particles(path)


# ------------------------------------------------------------------------------ absurd settings


@pytest.mark.parametrize("case", sorted(hf.ABSURD))
def test_absurd_supports_are_refused_naming_the_file(tmp_path, case):
    """Issue 26: a scalar support radius of 1e30 imported as is; positions near the float32
    maximum gave an estimated support of 6e37."""
    from readers import frames, guess_scales
    write, reason = hf.ABSURD[case]
    path = write(str(tmp_path / f"{case}.npz"))
    result = frames.decode(path, "AUTO", [])
    with pytest.raises(ParticleDataError) as err:
        guess_scales(result.data, 0.0, result.metadata)
    assert str(err.value).startswith(f"{path}: ") and reason in str(err.value), err.value


def test_a_given_support_is_checked_too_and_a_sane_one_overrides_the_file(tmp_path):
    from readers import frames, guess_scales
    path = hf.absurd_support_npz(str(tmp_path / "slip.npz"))
    result = frames.decode(path, "AUTO", [])
    with pytest.raises(ParticleDataError, match=r"slip.npz: support radius 1e\+30 \(given\) .* give a smaller"):
        guess_scales(result.data, 1e30, result.metadata)
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ParticleDataError, match="is not a positive finite number"):
            guess_scales(result.data, bad, result.metadata)
    assert guess_scales(result.data, 0.05, result.metadata).support_radius == 0.05


@pytest.mark.parametrize("value", [np.inf, np.nan])
def test_a_non_finite_support_in_the_file_is_ignored_with_a_warning(tmp_path, value):
    from readers import frames, guess_scales
    path = hf.non_finite_support_npz(str(tmp_path / "nf.npz"), value)
    warnings = []
    result = frames.decode(path, "AUTO", warnings)
    s = guess_scales(result.data, 0.0, result.metadata)
    assert s.support_source.startswith("from spacing")
    assert 0 < s.support_radius < 1
    assert any(w.startswith(f"{path}: support radius {value!r} from the file (scalar 'support_radius') ignored")
               for w in warnings), warnings


def test_small_data_keeps_supports_a_few_times_its_extent():
    """Two particles: the spacing rule gives 2.6 x their distance, within the limit; a file's
    support beyond 4 x the extent is refused; one particle has no extent to compare with."""
    from kernels.particles import ParticleData
    from readers import guess_scales
    from readers.support import MAX_SUPPORT_PER_EXTENT
    pair = ParticleData(np.array([[0, 0, 0], [0.1, 0, 0]], np.float32), source="pair.csv")
    assert guess_scales(pair).support_radius == pytest.approx(0.26, rel=1e-6)
    pair.support_radius = 0.1 * MAX_SUPPORT_PER_EXTENT * 0.99
    assert guess_scales(pair).support_radius == pytest.approx(0.396)
    pair.support_radius = 0.1 * MAX_SUPPORT_PER_EXTENT * 1.01
    with pytest.raises(ParticleDataError, match="^pair.csv: support radius 0.404 .from file. is not small"):
        guess_scales(pair)


def test_hdf5_external_link_to_a_named_pipe_is_not_followed(tmp_path):
    """Opening the pipe would block forever: the read runs in a subprocess with a timeout."""
    path = hf.hdf5_external_link_to_pipe(str(tmp_path / "ext.h5part"), str(tmp_path / "pipe"))
    script = textwrap.dedent(f"""
        import sys, warnings
        sys.path.insert(0, {_ROOT!r})
        from readers import read_particles, ParticleDataError
        w = []
        print(read_particles({path!r}, warnings=w).count, w)
        try:
            read_particles({path!r}, step=1)
        except ParticleDataError as e:
            print(e)
        try:
            read_particles({str(tmp_path / "pipe")!r})
        except ParticleDataError as e:
            print(e)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("20 ") and "external link '/Step#0/vx' not followed" in lines[0]
    assert lines[1] == f"{path}: Step#1 is a link to another place, not a group of this file"
    assert lines[2] == f"{tmp_path / 'pipe'}: not a regular file"


# ------------------------------------------------------------------------------ spacing


def lattice(n=50_000, a=0.03, seed=0):
    side = int(np.ceil(n ** (1 / 3)))
    g = np.arange(side) * a
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)[:n]
    return pos + np.random.default_rng(seed).uniform(-0.1 * a, 0.1 * a, pos.shape)


@pytest.mark.parametrize("outliers", ["one at 1e6", "one at 6e29", "500 scattered over 1e6"])
def test_spacing_ignores_far_outliers_with_bounded_work(outliers, monkeypatch):
    """50,000 points plus far outliers: the spacing is the clean points' (a naive estimate is
    1000x too large at 1e6 and gives support 1e26 at 6e29). The work is counted, not timed: the
    search builds a few grids (not one per doubling up to the outlier's distance) and searches
    only the outliers directly, and no time limit is involved in the answer."""
    from readers import support
    pos = lattice()
    clean = support.spacing_estimate(pos, time_limit=None)
    far = {"one at 1e6": [[1e6, 0, 0]], "one at 6e29": [[6e29, 0, 0]],
           "500 scattered over 1e6": np.random.default_rng(1).uniform(-1e6, 1e6, (500, 3))}[outliers]
    grids, brute_queries = [], []
    grid, brute = support._grid, support._nearest_brute_force
    monkeypatch.setattr(support, "_grid", lambda *a: grids.append(1) or grid(*a))
    monkeypatch.setattr(support, "_nearest_brute_force", lambda p, q: brute_queries.append(len(q)) or brute(p, q))
    est = support.spacing_estimate(np.r_[pos, far], time_limit=None)
    print(f"{outliers}: {len(grids)} grids, {sum(brute_queries)} direct queries, spacing {est.mean:.5f} "
          f"(clean {clean.mean:.5f}), {est.isolated} isolated of {est.queries}")
    assert est.mean == pytest.approx(clean.mean, rel=0.01)
    assert 1 <= est.isolated <= len(far) and not est.timed_out
    # grids: the first, then a few doublings before the few left over are searched directly
    # (doubling up to an outlier at 1e6 would take 25 grids, at 6e29 over 100); each direct
    # query costs N pairs, so only the outliers may take one
    assert len(grids) <= 10
    assert sum(brute_queries) <= len(far)


def test_spacing_time_limit_keeps_the_first_pass():
    """With no time at all after the first pass, the estimate is that pass's: still the
    spacing of the bulk, the unresolved queries counted as isolated."""
    from readers.support import spacing_estimate
    pos = np.r_[lattice(), np.random.default_rng(1).uniform(-1e6, 1e6, (5000, 3))]
    est = spacing_estimate(pos, time_limit=0.0)
    assert est.mean == pytest.approx(spacing_estimate(lattice()).mean, rel=0.01)
    assert est.timed_out and est.isolated > 0


def test_guess_scales_names_the_file_and_flags_isolated_particles():
    from kernels.particles import ParticleData
    from readers import guess_scales
    warnings = []
    data = ParticleData(np.r_[lattice(2000), [[1e6, 0, 0]]].astype(np.float32), source="/runs/a.ply")
    s = guess_scales(data, warnings=warnings)
    clean = guess_scales(ParticleData(lattice(2000).astype(np.float32)))
    assert s.support_radius == pytest.approx(clean.support_radius, rel=0.01)
    assert warnings == ["/runs/a.ply: 1 of the 2001 particles sampled are isolated (nearest neighbour "
                        "beyond 8 x the median distance, e.g. far outliers) and were left out of the "
                        "spacing estimate"]
    with pytest.raises(ParticleDataError, match=r"^/runs/b.csv: need at least 2 particles to estimate "
                                                 r"a spacing, got 0$"):
        guess_scales(ParticleData(np.zeros((0, 3)), source="/runs/b.csv"))
