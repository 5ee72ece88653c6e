#!/usr/bin/env bash
# Sets up both environments and runs the whole test suite:
#   Blender 5.3 / Python 3.13: every test (kernels, readers, Blender side, manifest)
#   Blender 4.5 LTS / Python 3.11: the Blender-side, reader and hostile-file tests
# The farm tests start a local one-node SLURM cluster: tools/install_slurm.sh installs it.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup_env.sh test
status=0
# the cluster tests need SLURM and munge; without them those tests fail, saying what to install
bash tools/install_slurm.sh || status=1
echo "== Blender 5.3 (Python 3.13): whole suite"
.venv313/bin/python -m pytest tests -q "$@" || status=1
echo "== Blender 4.5 LTS (Python 3.11): Blender-side tests"
.venv311/bin/python -m pytest tests/blender tests/test_readers.py tests/test_hostile_files.py tests/test_manifest.py tests/test_build_lock.py -q "$@" || status=1
exit $status
