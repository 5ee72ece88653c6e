"""``python -m <add-on package>.farm COMMAND``: render, submit, status, resubmit.

    render BLEND [--frames 1-200] [--output DIR]     render the frames not done yet (a node runs this)
    submit BLEND [--frames ...] [--output DIR] [--chunk 10] [--partition P] [--time 01:00:00]
                 [--gpus-per-task 1] [--cpus-per-task 2] [--account A] [--mem 16G]
                 [--max-running N] [--runner python|blender] [--program PATH] [--dry-run]
    status BLEND                                     per-frame progress and each array task's state
    resubmit BLEND                                   submit again the frames a finished task left missing

The package runs with Blender as a Python module (``pip install bpy``); ``render`` is the same as
``blender -b BLEND -E SPH_STOCHASTIC -s A -e B -a`` with Overwrite off and Placeholders on.
"""
import argparse
import sys

from ..kernels.device import OpenCLUnavailable
from . import FarmError, jobs, slurm


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"python -m {__package__}", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render frames of a .blend that are not done yet")
    r.add_argument("blend")
    r.add_argument("--frames", help="e.g. 1-200 or 1-10,20 (default: the scene's frame range at its Frame Step)")
    r.add_argument("--frame-step", type=int, default=1, help="with --frames: render every this many frames "
                   "of each range (1)")
    r.add_argument("--output", help="output folder (default: the scene's output path)")
    s = sub.add_parser("submit", help="submit a .blend's frames to SLURM as a job array")
    s.add_argument("blend")
    s.add_argument("--frames")
    s.add_argument("--output", help="output folder the nodes share (default: the scene's output path, "
                                    "which must lie in the project folder)")
    d = slurm.SlurmOptions()
    s.add_argument("--chunk", type=int, default=d.chunk, help=f"frames per array task ({d.chunk})")
    s.add_argument("--partition", default=d.partition)
    s.add_argument("--time", default=d.time, help=f"time limit per task ({d.time})")
    s.add_argument("--gpus-per-task", type=int, default=d.gpus_per_task)
    s.add_argument("--cpus-per-task", type=int, default=d.cpus_per_task)
    s.add_argument("--account", default=d.account)
    s.add_argument("--mem", default=d.mem)
    s.add_argument("--max-running", type=int, default=d.max_running, help="array tasks running at once")
    s.add_argument("--job-name", default=d.job_name)
    s.add_argument("--runner", choices=slurm.RUNNERS,
                   help="what renders on the nodes: this Python with the bpy module, or a Blender "
                        "executable with the extension installed (default: what runs this command)")
    s.add_argument("--program", help="that Python or Blender executable on the nodes")
    s.add_argument("--dry-run", action="store_true", help="print the batch script, submit nothing")
    for name in ("status", "resubmit"):
        q = sub.add_parser(name)
        q.add_argument("blend")
    return p


def _submit(args) -> int:
    from . import blend
    options = slurm.SlurmOptions(chunk=args.chunk, partition=args.partition, time=args.time,
                                 gpus_per_task=args.gpus_per_task, cpus_per_task=args.cpus_per_task,
                                 account=args.account, mem=args.mem, max_running=args.max_running,
                                 job_name=args.job_name)
    if not args.dry_run:
        slurm.require("sbatch")
    scene = blend.open_blend(args.blend)
    job = blend.plan_job(scene, blend.saved_blend_path(), args.frames, args.output, options,
                         args.runner, args.program)
    if args.dry_run:
        print(jobs.batch_script_of(job))
        return 0
    submission = jobs.submit(job)
    print(f"Submitted SLURM job {submission.job_id}: {len(job.frames)} frames in "
          f"{len(submission.ranges)} array tasks -> {job.output_dir} (script {submission.script})")
    return 0


def _resubmit(args) -> int:
    job = jobs.load(args.blend)
    submission = jobs.resubmit(job)
    if submission is None:
        print(jobs.status_text(job, jobs.frame_report(job)))
        print("Nothing to resubmit.")
        return 0
    frames = sum(b - a + 1 for a, b in submission.ranges)
    print(f"Resubmitted {frames} missing frames as SLURM job {submission.job_id} "
          f"({len(submission.ranges)} array tasks)")
    return 0


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "render":
            from . import blend
            missing = blend.render_frames(args.blend, args.frames, args.output, frame_step=args.frame_step)
            if missing:
                from .frames import format_frames
                print(f"SPH farm: error: {'frame' if len(missing) == 1 else 'frames'} {format_frames(missing)} "
                      f"{'was' if len(missing) == 1 else 'were'} not written", file=sys.stderr)
                return 1
            return 0
        if args.command == "submit":
            return _submit(args)
        if args.command == "status":
            job = jobs.load(args.blend)
            print(jobs.status_text(job, jobs.frame_report(job)))
            return 0
        return _resubmit(args)
    except FarmError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except OpenCLUnavailable as exc:        # no usable device on this node
        print(f"error: {exc}", file=sys.stderr)
        return 1
