"""Scheduler overhead: the frames of the demo series rendered by one local process (what
``blender -b -a`` does) against the same frames as a SLURM job array on a local one-node
cluster (tools/slurm_cluster.py, needs root and SLURM: bash tools/install_slurm.sh).

    .venv313/bin/python benchmarks/bench_farm.py [--frames 6] [--count 3000] [--resolution 64 48]
                                                 [--samples 1] [--repeat 3]

Prints the median wall time of each way (local: the process start to its end; cluster: from
``farm submit`` to the last task leaving the queue) and the frames' own render time.
"""
import argparse
import importlib
import os
import re
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
sys.path.insert(0, str(ROOT / "benchmarks"))
import blender_session  # noqa: E402
import slurm_cluster  # noqa: E402
from harness import header, load_average, write_csv  # noqa: E402,I001

RENDER_TIME = re.compile(r"render ([0-9.]+) s, \d+/\d+ passes")


def wait_until_ended(slurm, job_id, timeout=600):
    deadline = time.monotonic() + timeout
    while slurm.queue_states([job_id]):
        if time.monotonic() > deadline:
            raise SystemExit(f"job {job_id} did not end within {timeout} s")
        time.sleep(0.05)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--count", type=int, default=3000)
    ap.add_argument("--resolution", type=int, nargs=2, default=(64, 48))
    ap.add_argument("--samples", type=int, default=1)
    ap.add_argument("--chunks", type=int, nargs="+", default=[2, 6], help="frames per array task")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    user = blender_session.prepare_user_resources()
    import farm_demo                       # imports bpy: after the user folder is set
    blender_session.enable_extension()
    slurm = importlib.import_module(blender_session.ADDON + ".farm.slurm")
    work = Path(tempfile.mkdtemp(prefix="sph-bench-farm-"))
    blend = farm_demo.build_project(str(work / "project"), blender_session.ADDON, frames=args.frames,
                                    count=args.count, resolution=tuple(args.resolution), samples=args.samples)
    cluster = slurm_cluster.LocalCluster(work / "slurm")
    cluster.start()
    os.environ.update(cluster.env())
    try:
        # interleaved, so that other load on the machine falls on every way alike
        times = {"local": []} | {chunk: [] for chunk in args.chunks}
        render_s = []
        for k in range(args.repeat):
            t0 = time.perf_counter()
            r = farm_demo.run_farm(user, "render", blend, "--output", work / f"local{k}", timeout=1800)
            times["local"].append(time.perf_counter() - t0)
            assert r.returncode == 0, r.stdout + r.stderr
            render_s.append(sum(map(float, RENDER_TIME.findall(r.stdout))))
            for chunk in args.chunks:
                t0 = time.perf_counter()
                r = farm_demo.run_farm(user, "submit", blend, "--output", work / f"c{chunk}_{k}", "--chunk", chunk,
                                       "--gpus-per-task", 0, "--cpus-per-task", 1)
                assert r.returncode == 0, r.stdout + r.stderr
                wait_until_ended(slurm, re.search(r"Submitted SLURM job (\d+)", r.stdout).group(1))
                times[chunk].append(time.perf_counter() - t0)
        rows = [("local, one process (-a)", times["local"])]
        for chunk in args.chunks:
            tasks = -(-args.frames // chunk)
            rows.append((f"SLURM, {tasks} task{'s' * (tasks > 1)} x {min(chunk, args.frames)} frames", times[chunk]))
    finally:
        cluster.stop()
        shutil.rmtree(work, ignore_errors=True)
        shutil.rmtree(user, ignore_errors=True)
    print(header())
    print(f"{args.frames} frames of the demo series, {args.count:,} particles, {args.resolution[0]}x"
          f"{args.resolution[1]} px, {args.samples} samples; frames' own render time {statistics.median(render_s):.2f} s; "
          f"one node, 2 CPUs, 1 CPU per task; medians of {args.repeat}")
    for name, times in rows:
        print(f"  {name:<32} {statistics.median(times):6.2f} s   (runs: {', '.join(f'{t:.2f}' for t in times)})")
    print(f"load after: {load_average()}")
    write_csv("farm.csv", [{"way": name, "wall_s": statistics.median(times), "runs": len(times),
                            "render_s": statistics.median(render_s)} for name, times in rows])


if __name__ == "__main__":
    main()
