"""Shared fixtures. The repository root goes on sys.path so `import kernels` works as in scripts."""
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
# tools/: helpers the tests share with the benchmarks (fixtures_writers), never benchmarks/ itself
if str(ROOT / "tools") not in sys.path:
    sys.path.insert(0, str(ROOT / "tools"))


@pytest.fixture(scope="session")
def renderer():
    # No skip when OpenCL is missing: CI must install it, so a missing runtime fails here.
    from kernels.renderer import Renderer
    return Renderer()


@pytest.fixture(scope="session")
def blob(renderer):
    """A jittered 16^3 lattice cut into two phases along x, gridded: (ParticleSet, grid)."""
    import numpy as np
    from kernels.scene import make_particle_set
    rng = np.random.default_rng(4)
    g = np.stack(np.meshgrid(*[np.arange(16)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.1
    pos = g + rng.normal(0, 0.01, g.shape)
    ps = make_particle_set(pos, 0.3, phases=(pos[:, 0] > 0.8).astype(int))
    return ps, renderer.prepare(ps)
