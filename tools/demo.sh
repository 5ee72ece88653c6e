#!/usr/bin/env bash
# Sets up .venv313 and renders the built-in demo through Blender (background mode) to demo.png.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup_env.sh demo
.venv313/bin/python tools/render_demo.py --output demo.png "$@"
