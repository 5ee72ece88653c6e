"""Issue 27: the time-to-clean benchmark measures a user's own solver output
(`benchmarks/bench_clean.py --file`), imported as File > Import > SPH Particles imports it. Runs
the benchmark in its own process at a tiny resolution (its figures are not the point here,
what it imported and measured is), its CSVs in a folder of the test's own."""
import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))
from public_data import public_set  # noqa: E402

BENCH = ROOT / "benchmarks" / "bench_clean.py"
FLUID = 115_128


def run_bench(tmp_path, *files):
    out = tmp_path / "out"
    cmd = [sys.executable, str(BENCH), "--resolution", "96", "54", "--passes", "2", "--reference-passes", "2",
           "--truth-passes", "2", "--denoise-passes"]
    for paths in files:
        cmd += ["--file", *map(str, paths)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=900,
                         env={**os.environ, "SPH_BENCH_OUT": str(out)})
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    read = lambda name: list(csv.DictReader(open(out / name)))
    return run.stdout, read("clean_curves.csv"), read("clean_summary.csv")


def test_files_of_a_frame_are_imported_and_measured(tmp_path):
    public = public_set()
    # the public frame twice, as the solver wrote it (BGEO, and the same points as legacy VTK),
    # and its fluid split into two files: one scene of a phase per file
    fluid = np.load(public / "npz" / "frame_0002.npz")
    keep = fluid["phase"] == 0
    pos, rho = fluid["position"][keep], fluid["density"][keep]
    left = pos[:, 0] < np.median(pos[:, 0])
    halves = []
    for name, part in (("left", left), ("right", ~left)):
        path = tmp_path / f"{name}.npz"
        np.savez(path, positions=pos[part], density=rho[part], support_radius=fluid["support_radius"])
        halves.append(path)
    stdout, curves, summary = run_bench(tmp_path, [public / "partio" / "ParticleData_Fluid_2.bgeo"],
                                        [public / "vtk" / "ParticleData_Fluid_2.vtk"], halves)
    scenes = ["ParticleData_Fluid_2", "ParticleData_Fluid_2_", "left"]
    assert [r["scene"] for r in summary if r["config"] == "best"] == scenes
    for name in scenes:
        assert {int(r["particles"]) for r in curves if r["scene"] == name} == {FLUID}
    # only the data's own: its two formats give the same images, so the same errors
    rmse = {name: [float(r["rmse"]) for r in curves if r["scene"] == name] for name in scenes}
    assert rmse["ParticleData_Fluid_2"] == rmse["ParticleData_Fluid_2_"]
    assert len(rmse["left"]) == len(rmse["ParticleData_Fluid_2"])
    # the engine's own line for the split scene: two phases, its particles all there
    assert f"{FLUID} particles, 2 phases" in stdout
    assert f"{FLUID} particles, 1 phases" in stdout
    # the solver's container and obstacle came with the BGEO, as with the default import
    assert "rb_data_0: mesh of 12 triangles" in stdout


def test_a_missing_file_is_named(tmp_path):
    missing = tmp_path / "ParticleData_Fluid_9.bgeo"
    run = subprocess.run([sys.executable, str(BENCH), "--file", str(missing)], capture_output=True, text=True,
                         timeout=300, env={**os.environ, "SPH_BENCH_OUT": str(tmp_path / "out")})
    assert run.returncode != 0
    assert str(missing) in run.stderr
    assert not (tmp_path / "out").exists()
