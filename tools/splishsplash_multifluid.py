"""Real solver output of the kind users bring: a SPlisHSPlasH dam break of three fluids (rest
densities 1000, 500, 250) in a closed box, which collapse, splash, mix and spray, run headless
with SPlisHSPlasH's own Python bindings (PyPI `pysplishsplash`). The benchmarks measure its
frames like the public set (`benchmarks/bench_clean.py --file <out>/partio/ParticleData_*_35.bgeo`;
benchmarks/RESULTS.md has the runs). Nothing here is imported by the add-on or the tests.

Set up once (the bindings' wheels are for CPython 3.11; on Debian 12 their import segfaults
unless the system's libGLdispatch, package libgl1, is preloaded):

    python3.11 -m venv --copies .venv-sim && .venv-sim/bin/pip install pysplishsplash==2.19.0
    LD_PRELOAD=/lib/x86_64-linux-gnu/libGLdispatch.so.0 nice -n 19 \\
        .venv-sim/bin/python tools/splishsplash_multifluid.py OUT [--radius 0.017] [--stop 1.5]

OUT gets the solver's tree: partio/ParticleData_{heavy,medium,light}_<frame>.bgeo (density,
velocity), vtk/rb_data_0_1.vtk (the box), the scene in scene/. 25 frames per second, frame k at
(k - 1) / 25 s; at the default radius 0.017 (support 0.068) 125,125 particles (55,000 + 55,000 +
15,125), about 6 minutes to 1.5 s on 2 cores. Frame 35 (1.36 s): the medium fluid has hit the
far wall, the heavy one runs under it, the light one is spray. The run is multi-threaded: a
rerun gives the same scene, not the same bits. Past about 1.75 s this setup has been seen to
blow up (no multiphase correction at a 4:1 density ratio): the default stop stays before it.
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from splishsplash_shipped import run_scene, shipped_file

FLUIDS = (("heavy", 1000.0, (-1.95, 0.02, -0.95), (-1.05, 1.40, 0.95)),     # a column at the left end
          ("medium", 500.0, (1.05, 0.02, -0.95), (1.95, 1.40, 0.95)),       # one at the right end
          ("light", 250.0, (-0.95, 0.02, -0.95), (0.95, 0.22, 0.95)))       # a shallow pool between


def scene(radius: float, box_obj: str) -> dict:
    """The shipped DamBreakModel.json's container (its UnitBox, volume-map boundary, DFSPH, CFL)
    scaled to a 4 x 3 x 2 box (inside x [-2, 2], y [0, 3], z [-1, 1], Y up), one material and
    fluid block per fluid, partio and rigid-body VTK export."""
    return {
        "Configuration": {
            "particleRadius": radius, "numberOfStepsPerRenderUpdate": 4, "simulationMethod": 4,
            "gravitation": [0, -9.81, 0], "timeStepSize": 0.001, "cflMethod": 1, "cflFactor": 1,
            "cflMaxTimeStepSize": 0.005, "boundaryHandlingMethod": 2, "enablePartioExport": True,
            "enableRigidBodyVTKExport": True, "particleAttributes": "density;velocity", "dataExportFPS": 25,
            "DFSPH": {"minIterations": 2, "maxIterations": 100, "maxError": 0.05, "maxIterationsV": 100,
                      "maxErrorV": 0.1, "enableDivergenceSolver": True}},
        "Materials": [{"id": name, "density0": rho0, "viscosityMethod": 1,
                       "Standard viscosity": {"viscosity": 0.01}} for name, rho0, _, _ in FLUIDS],
        "RigidBodies": [{"geometryFile": box_obj, "translation": [0, 1.5, 0], "rotationAxis": [1, 0, 0],
                         "rotationAngle": 0, "scale": [4, 3, 2], "isDynamic": False, "isWall": True,
                         "mapInvert": True, "mapThickness": 0.0, "mapResolution": [40, 30, 20]}],
        "FluidBlocks": [{"id": name, "denseMode": 0, "start": list(lo), "end": list(hi)}
                        for name, _, lo, hi in FLUIDS],
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--radius", type=float, default=0.017, help="particle radius, m (support = 4 x radius)")
    ap.add_argument("--stop", type=float, default=1.5, help="simulated seconds")
    args = ap.parse_args(argv)
    (args.out / "scene").mkdir(parents=True, exist_ok=True)
    box = args.out / "scene" / "UnitBox.obj"
    shutil.copyfile(shipped_file("models/UnitBox.obj"), box)
    path = args.out / "scene" / "MultiFluidDamBreak.json"
    path.write_text(json.dumps(scene(args.radius, box.name), indent=2))
    run_scene(path, args.out, args.stop)


if __name__ == "__main__":
    main()
