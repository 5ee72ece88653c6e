"""Run one of the scenes SPlisHSPlasH's Python bindings ship (PyPI `pysplishsplash`:
`DamBreakWithObjects`, `DoubleDamBreakWithSphere`, `Emitter`, ...) headless, with partio and
rigid-body VTK export on, for real solver output with the solver's own obstacles: floating
bodies written as `vtk/rb_data_<body>_<frame>.vtk` every frame. The benchmarks take it with
`--file` (benchmarks/bench_series.py, bench_clean.py, bench_frames.py); benchmarks/RESULTS.md
has the runs. Nothing here is imported by the add-on or the tests.

Set up as for tools/splishsplash_multifluid.py (CPython 3.11 venv, libGLdispatch preloaded):

    LD_PRELOAD=/lib/x86_64-linux-gnu/libGLdispatch.so.0 nice -n 19 \\
        .venv-sim/bin/python tools/splishsplash_shipped.py DamBreakWithObjects OUT [--stop 2.0]

OUT gets partio/ParticleData_<fluid>_<frame>.bgeo (density, velocity), vtk/rb_data_*.vtk and
the scene (its model paths made absolute) in scene/; 25 frames per second. DamBreakWithObjects
(24,389 particles, a tank and a sphere, a cylinder and a torus floating) takes about a minute
for 2 s on 2 cores.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def shipped_file(relative: str) -> Path:
    """A file of the bindings' example data (``data/Scenes/<name>.json``, ``data/models/...``)."""
    import pysplishsplash
    here = Path(pysplishsplash.__file__).resolve().parent
    for place in (here, *here.parents[:4]):
        for found in place.glob(f"**/data/{relative}"):
            return found
    raise FileNotFoundError(f"no data/{relative} near {here}: is pysplishsplash installed?")


def run_scene(path: Path, out: Path, stop: float):
    """Simulate the scene file ``path`` to ``stop`` seconds, its output in ``out``."""
    import pysplishsplash as sph
    base = sph.Exec.SimulatorBase()
    base.init(sceneFile=str(path), useGui=False, outputDir=str(out), stopAt=stop, initialPause=False)
    base.run()
    print(f"wrote {out / 'partio'} ({len(os.listdir(out / 'partio'))} files)")


def exporting(scene: dict, source: Path) -> dict:
    """``scene`` with partio and rigid-body VTK export at 25 fps and its geometry files found
    from anywhere (they are relative to the shipped scene's folder)."""
    scene["Configuration"].update({"enablePartioExport": True, "enableRigidBodyVTKExport": True,
                                   "particleAttributes": "density;velocity", "dataExportFPS": 25})
    for body in scene.get("RigidBodies", []):
        if "geometryFile" in body:
            body["geometryFile"] = str((source.parent / body["geometryFile"]).resolve())
    return scene


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", help="a shipped scene's name, e.g. DamBreakWithObjects")
    ap.add_argument("out", type=Path)
    ap.add_argument("--stop", type=float, default=2.0, help="simulated seconds")
    args = ap.parse_args(argv)
    source = shipped_file(f"Scenes/{args.scene}.json")
    (args.out / "scene").mkdir(parents=True, exist_ok=True)
    path = args.out / "scene" / source.name
    path.write_text(json.dumps(exporting(json.loads(source.read_text()), source), indent=1))
    run_scene(path, args.out, args.stop)


if __name__ == "__main__":
    main()
