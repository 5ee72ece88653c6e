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
if [ "$EUID" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  for python in $failing; do probe "$python" || true; done
  echo "error: no OpenCL device here compiles kernels; install as root: apt-get install $PACKAGES (or a vendor's OpenCL driver)" >&2
  exit 1
fi
echo "No OpenCL device compiles kernels for$failing; installing $PACKAGES ..."
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends $PACKAGES >/dev/null
for python in $failing; do probe "$python"; done
