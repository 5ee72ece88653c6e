#!/usr/bin/env bash
# Makes sure an OpenCL device here compiles kernels: install_pocl.sh PYTHON [PYTHON ...] probes
# kernels.device.get_device() in each interpreter. PoCL from PyPI (3.0, LLVM 14) lists the CPU
# but cannot compile for one newer than its LLVM (AMD Zen 5: "unknown target CPU 'generic'");
# then Debian's PoCL (pocl-opencl-icd, 3.1, LLVM 15) is installed, which the same ICD loader
# finds, and the probe is repeated. Installing needs root; without it this fails and says what
# to install.
set -euo pipefail
cd "$(dirname "$0")/.."
PACKAGES="pocl-opencl-icd"
probe() {  # probe PYTHON: prints the device, or the reason none compiles, and its exit status
  "$1" -c "import sys; sys.path.insert(0, '.'); from kernels.device import get_device; print('OpenCL:', get_device().label)"
}
failing=""
for python in "$@"; do probe "$python" 2>/dev/null || failing="$failing $python"; done
[ -z "$failing" ] && exit 0
bash tools/apt_install.sh "no OpenCL device compiles kernels for$failing" $PACKAGES || {
  for python in $failing; do probe "$python" || true; done      # the drivers' reasons
  exit 1
}
for python in $failing; do probe "$python"; done
