#!/usr/bin/env bash
# Installs Debian's SLURM daemons and client (the slurm-wlm packages slurmctld, slurmd,
# slurm-client) and munge when they are missing: the cluster tests start a one-node SLURM
# cluster on localhost (tools/slurm_cluster.py). Installing needs root; without it this fails
# and says what to install.
set -euo pipefail
PACKAGES="slurmctld slurmd slurm-client munge"
missing=""
for program in munged slurmctld slurmd sbatch squeue scancel scontrol sinfo; do
  command -v "$program" >/dev/null 2>&1 || [ -x "/usr/sbin/$program" ] || missing="$missing $program"
done
[ -z "$missing" ] && exit 0
bash "$(dirname "$0")/apt_install.sh" "SLURM/munge programs missing:$missing" $PACKAGES
