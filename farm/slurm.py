"""SLURM: the job-array batch script and the client commands (sbatch, squeue, sacct)."""
from __future__ import annotations

import os
import shlex
import shutil
import subprocess
from dataclasses import asdict, dataclass

from . import FarmError

# what renders one task's frames, FIRST and LAST filled in by the script (see batch_script)
RUNNERS = ("python", "blender")
# Overwrite off and Placeholders on, whatever the .blend says, as farm render does: a rerun
# renders only what is missing (the add-on's render_init handler redoes stale placeholders)
SKIP_EXISTING = "import bpy; r = bpy.context.scene.render; r.use_overwrite = False; r.use_placeholder = True"


@dataclass
class SlurmOptions:
    chunk: int = 10                 # frames per array task
    partition: str = ""             # "" = the cluster's default partition
    time: str = "01:00:00"          # time limit of one task
    gpus_per_task: int = 1          # the renderer runs on one OpenCL GPU; 0 for CPU nodes
    cpus_per_task: int = 2          # reading the particle files and the read-ahead thread
    account: str = ""               # "" = the user's default account
    mem: str = ""                   # memory per task ("16G"); "" = the partition's default
    max_running: int = 0            # array tasks running at once (sbatch --array=...%N); 0 = no limit
    job_name: str = ""              # "" = sph-<blend name>

    def as_dict(self) -> dict:
        return asdict(self)

    def sbatch_lines(self) -> list[str]:
        lines = [f"--time={self.time}", "--ntasks=1", f"--cpus-per-task={self.cpus_per_task}"]
        if self.partition:
            lines.append(f"--partition={self.partition}")
        if self.account:
            lines.append(f"--account={self.account}")
        if self.gpus_per_task:
            lines.append(f"--gpus-per-task={self.gpus_per_task}")
        if self.mem:
            lines.append(f"--mem={self.mem}")
        return lines


def render_command(runner: str, program: str, blend: str, output_dir: str, output_name: str,
                   package_dir: str = "", frame_step: int = 1) -> str:
    """The shell command one task runs for frames "$FIRST" to "$LAST", ``frame_step`` apart."""
    q = shlex.quote
    step = max(1, int(frame_step))
    if runner == "blender":
        # the extension is installed on the nodes; arguments act in order: -o and the skip
        # settings (and the job's step, whatever the .blend saved) before -a, which renders
        expr = f"{SKIP_EXISTING}; bpy.context.scene.frame_step = {step}"
        return (f'{q(program)} -b {q(blend)} -o {q(os.path.join(output_dir, output_name))} '
                f'-E SPH_STOCHASTIC --python-expr {q(expr)} -s "$FIRST" -e "$LAST" -a')
    if runner == "python":
        parent, package = os.path.split(os.path.normpath(package_dir))
        return (f'PYTHONPATH={q(parent)}${{PYTHONPATH:+:$PYTHONPATH}} {q(program)} -m {package}.farm render '
                f'{q(blend)} --frames "$FIRST-$LAST" --frame-step {step} --output {q(output_dir)}')
    raise FarmError(f"unknown runner '{runner}' (choose one of {', '.join(RUNNERS)})")


def batch_script(ranges, options: SlurmOptions, command: str, log_pattern: str, workdir: str,
                 job_name: str) -> str:
    """A job array with one task per ``(first, last)`` range."""
    if not ranges:
        raise FarmError("no frames to submit")
    array = f"0-{len(ranges) - 1}" + (f"%{options.max_running}" if options.max_running else "")
    header = [f"--job-name={job_name}", f"--array={array}", f"--output={log_pattern}",
              f"--chdir={workdir}", *options.sbatch_lines()]
    firsts = " ".join(str(a) for a, _ in ranges)
    lasts = " ".join(str(b) for _, b in ranges)
    return "\n".join([
        "#!/bin/bash",
        "# written by the SPH Stochastic add-on (farm submit): one array task per frame range",
        *(f"#SBATCH {line}" for line in header),
        "set -euo pipefail",
        f"FIRSTS=({firsts})",
        f"LASTS=({lasts})",
        'FIRST=${FIRSTS[$SLURM_ARRAY_TASK_ID]}',
        'LAST=${LASTS[$SLURM_ARRAY_TASK_ID]}',
        'echo "SPH farm: job ${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID} renders frames $FIRST-$LAST on $(hostname)"',
        command,
        "",
    ])


def require(program: str = "sbatch") -> str:
    """The path of a SLURM client program, or FarmError saying what to install."""
    path = shutil.which(program)
    if path is None:
        raise FarmError(f"'{program}' not found on PATH: submit from a SLURM login node (or "
                        "install the SLURM client, e.g. 'apt-get install slurm-client', configured "
                        "for your cluster)")
    return path


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise FarmError(f"{' '.join(cmd)}: {exc}") from exc


def sbatch(script_path: str, program: str = "sbatch") -> str:
    """Submit a batch script; the job id."""
    r = _run([require(program), "--parsable", script_path])
    if r.returncode != 0:
        raise FarmError(f"sbatch {script_path} failed: {r.stderr.strip() or r.stdout.strip()}")
    return r.stdout.strip().split(";")[0]


def queue_states(job_ids) -> dict[tuple[str, int], tuple[str, str]]:
    """``{(array job id, task index): (state, node or reason)}`` of the tasks still queued or
    running, from squeue (a task that has ended is absent)."""
    ids = set(map(str, job_ids))
    if not ids:
        return {}
    r = _run([require("squeue"), "-h", "-r", "-o", "%F|%K|%T|%R"])
    if r.returncode != 0:
        raise FarmError(f"squeue failed: {r.stderr.strip()}")
    states = {}
    for line in r.stdout.splitlines():
        parts = line.split("|")
        if len(parts) == 4 and parts[0] in ids and parts[1].isdigit():
            states[(parts[0], int(parts[1]))] = (parts[2], parts[3])
    return states


def accounting_states(job_ids) -> tuple[dict[tuple[str, int], str], str]:
    """``({(job id, task index): "COMPLETED 0:0"}, note)`` from sacct; the note says why
    there is nothing (e.g. accounting disabled on this cluster)."""
    ids = [str(j) for j in job_ids]
    if not ids or shutil.which("sacct") is None:
        return {}, "sacct not found"
    r = _run(["sacct", "-n", "-P", "-X", "-j", ",".join(ids), "-o", "JobID,State,ExitCode"])
    if r.returncode != 0:
        return {}, f"sacct: {r.stderr.strip() or r.stdout.strip()}"
    states = {}
    for line in r.stdout.splitlines():
        parts = line.split("|")
        job, _, task = parts[0].partition("_")
        if len(parts) == 3 and task.isdigit():
            states[(job, int(task))] = f"{parts[1]} {parts[2]}"
    return states, ""
