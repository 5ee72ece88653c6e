"""Shared fixtures. The repository root goes on sys.path so `import kernels` works as in scripts."""
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


@pytest.fixture(scope="session")
def renderer():
    # No skip when OpenCL is missing: CI must install it, so a missing runtime fails here.
    from kernels.renderer import Renderer
    return Renderer()
