#!/usr/bin/env bash
# Creates (or refreshes) the virtual environments:
#   setup_env.sh demo   .venv313: Python 3.13 + bpy 5.3.0 (newest Blender) + pyopencl + PoCL
#   setup_env.sh test   .venv313 with the test tools and references as well, and
#                       .venv311: Python 3.11 + bpy 4.5 LTS, for the Blender-side tests
# Re-running is cheap: an environment is reinstalled only when its requirements changed.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python() {  # find_python 3.13 -> path of an interpreter of that version
  local want=$1 cand
  for cand in "python$want" $(ls -d "$(pyenv root 2>/dev/null || echo /nonexistent)"/versions/"$want"*/bin/python3 2>/dev/null) \
              /usr/bin/python"$want" /usr/local/bin/python"$want"; do
    if "$cand" -c "import sys; sys.exit(0 if '%d.%d' % sys.version_info[:2] == '$want' else 1)" 2>/dev/null; then
      echo "$cand"; return 0
    fi
  done
  echo "error: Python $want not found (install it, e.g. with pyenv or your package manager)" >&2
  return 1
}

stamp_of() {  # a requirements file and the ones it includes with -r
  cat "$@" tools/requirements-demo.txt 2>/dev/null | sha256sum | cut -c1-16
}

make_venv() {  # make_venv DIR PYVERSION REQUIREMENTS [ALSO-SATISFIED-BY]
  local dir=$1 ver=$2 req=$3 stamp
  stamp=$(stamp_of "$req")
  local have
  have=$(cat "$dir/.requirements-stamp" 2>/dev/null || true)
  if [ -x "$dir/bin/python" ] && { [ "$have" = "$stamp" ] || { [ -n "${4:-}" ] && [ "$have" = "$(stamp_of "$4")" ]; }; }; then
    return 0
  fi
  echo "Setting up $dir (Python $ver) from $req ..."
  [ -x "$dir/bin/python" ] || "$(find_python "$ver")" -m venv "$dir"
  "$dir/bin/python" -m pip install --quiet --upgrade pip >/dev/null
  "$dir/bin/python" -m pip install --quiet -r "$req"
  echo "$stamp" > "$dir/.requirements-stamp"
}

mode=${1:-demo}
case "$mode" in
  demo) make_venv .venv313 3.13 tools/requirements-demo.txt tools/requirements-dev.txt ;;
  test) make_venv .venv313 3.13 tools/requirements-dev.txt
        make_venv .venv311 3.11 tools/requirements-lts.txt ;;
  *) echo "usage: setup_env.sh [demo|test]" >&2; exit 2 ;;
esac
# Fail early, with the reason, if OpenCL or Blender cannot be used; an OpenCL device that
# lists but cannot compile (PyPI's PoCL on a CPU newer than its LLVM) gets Debian's PoCL.
pythons=".venv313/bin/python"
[ "$mode" = "test" ] && pythons="$pythons .venv311/bin/python"
bash tools/install_pocl.sh $pythons
.venv313/bin/python -c "import bpy; print('Blender:', bpy.app.version_string)"
if [ "$mode" = "test" ]; then
  .venv311/bin/python -c "import bpy; print('Blender LTS:', bpy.app.version_string)"
fi
