#!/usr/bin/env bash
# apt_install.sh WHAT PACKAGE [PACKAGE ...]: installs Debian packages that a set-up script found
# missing (WHAT says what is missing, for the messages). Installing needs root and apt-get;
# without them this fails and says what to install.
set -euo pipefail
what=$1; shift
if [ "$EUID" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  echo "error: $what; install as root: apt-get install $*" >&2
  exit 1
fi
echo "Installing $* ($what) ..."
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "$@" >/dev/null
