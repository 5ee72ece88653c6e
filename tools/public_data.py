"""Where the public SPlisHSPlasH run (``shared/data/obstacle_akinci``: a fluid frame, its
boundary samples, the container and obstacle meshes and the scene file) lies, for the tests and
the benchmarks alike: ``$SPH_PUBLIC_SET``, else ``shared/data/obstacle_akinci`` beside the
checkout or beside a folder above it."""
from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RELATIVE = Path("shared") / "data" / "obstacle_akinci"


def public_set() -> Path:
    """The run's folder; FileNotFoundError naming every place looked at when there is none
    (a test that needs it fails, saying where to put it or which variable to set)."""
    if os.environ.get("SPH_PUBLIC_SET"):
        places = [Path(os.environ["SPH_PUBLIC_SET"])]
    else:
        places = [p / RELATIVE for p in ROOT.parents]
    for place in places:
        if place.is_dir():
            return place
    raise FileNotFoundError("the public SPlisHSPlasH run obstacle_akinci is not at "
                            + ", ".join(map(str, places)) + " (set SPH_PUBLIC_SET to its folder)")
