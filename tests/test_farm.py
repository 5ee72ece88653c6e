"""The Blender-free parts of farm rendering: frame lists, complete outputs, the scheduler's
GPU, the batch script (run by bash with stand-in programs) and resubmitting missing frames."""
import os
import stat
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

from farm import FarmError, jobs, outputs, slurm
from farm.devices import scheduler_device
from farm.frames import blender_cli_frames, format_frames, parse_frames, task_ranges

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import slurm_cluster  # noqa: E402


def test_frame_lists_and_task_ranges():
    assert parse_frames("1-200") == list(range(1, 201))
    assert parse_frames("1-3, 5,7-8,3") == [1, 2, 3, 5, 7, 8]
    assert parse_frames("-2-1") == [-2, -1, 0, 1]
    assert format_frames([1, 2, 3, 5, 7, 8]) == "1-3,5,7-8"
    assert task_ranges(range(1, 201), 10)[:2] == [(1, 10), (11, 20)] and len(task_ranges(range(1, 201), 10)) == 20
    assert task_ranges([1, 2, 3, 5, 7, 8], 2) == [(1, 2), (3, 3), (5, 5), (7, 8)]   # ranges never span a gap


def test_the_frames_of_a_blender_command_line():
    scene = range(1, 101)                            # -f does not change the scene's range
    assert blender_cli_frames(["blender", "-b", "s.blend", "-f", "3,5..7"], scene) == [3, 5, 6, 7]
    assert blender_cli_frames(["blender", "-b", "s.blend", "-s", "2", "-e", "4", "-a"], range(2, 5)) == [2, 3, 4]
    assert blender_cli_frames(["blender", "-b", "s.blend", "--render-frame", "+2"], scene) is None
    assert blender_cli_frames(["blender", "-b", "s.blend", "--python", "x.py"], scene) == []


@pytest.mark.parametrize("spec, message", [("5-1", "the range 5-1 has no frames"), ("", "no frames to render"),
                                           (" , ", "no frames to render"), ("1-a", "'1-a' is not a frame")])
def test_bad_frame_lists_are_refused(spec, message):
    with pytest.raises(FarmError, match=message):
        parse_frames(spec)


def png_bytes(width=4, height=3) -> bytes:
    """A valid RGB PNG, written here from the specification."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    rows = b"".join(b"\x00" + bytes(range(width * 3)) for _ in range(height))
    return (outputs.PNG_SIGNATURE + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def test_a_frame_is_done_only_when_its_image_is_complete(tmp_path):
    png, bmp, jpeg = png_bytes(), b"BM" + struct.pack("<I", 30) + bytes(24), b"\xff\xd8\xff\xe0" + bytes(20) + b"\xff\xd9"
    for name, data in (("f.png", png), ("f.bmp", bmp), ("f.jpg", jpeg), ("f.tif", b"II*\x00" + bytes(8))):
        (tmp_path / name).write_bytes(data)
        assert outputs.frame_state(tmp_path / name) == outputs.DONE, name
        if name != "f.tif":                          # formats whose end is checked
            (tmp_path / name).write_bytes(data[:-1])
            assert outputs.frame_state(tmp_path / name) == outputs.INCOMPLETE, name
    (tmp_path / "placeholder.png").write_bytes(b"")
    assert outputs.frame_state(tmp_path / "placeholder.png") == outputs.INCOMPLETE
    assert outputs.frame_state(tmp_path / "none.png") == outputs.MISSING


NVIDIA = [(0, 0, "NVIDIA CUDA", "A100", True), (0, 1, "NVIDIA CUDA", "A100", True),
          (1, 0, "Portable Computing Language", "cpu-x86", False)]


def test_the_scheduler_picks_the_gpu():
    assert scheduler_device({}, NVIDIA) is None                                        # automatic
    assert scheduler_device({"SPH_OPENCL_DEVICE": "cpu", "CUDA_VISIBLE_DEVICES": "1"}, NVIDIA) is None
    # the driver shows both GPUs: the variable's index selects one
    assert scheduler_device({"CUDA_VISIBLE_DEVICES": "1"}, NVIDIA) == ("0:1", "CUDA_VISIBLE_DEVICES=1")
    # the driver shows only the allocated GPU (SLURM's cgroups): it is the first
    assert scheduler_device({"CUDA_VISIBLE_DEVICES": "3"}, NVIDIA[1:])[0] == "0:1"
    assert scheduler_device({"CUDA_VISIBLE_DEVICES": "GPU-8f3a"}, NVIDIA)[0] == "0:0"
    assert scheduler_device({"SLURM_LOCALID": "3"}, NVIDIA) == ("0:1", "SLURM_LOCALID=3")
    amd = NVIDIA + [(2, 0, "AMD Accelerated Parallel Processing", "gfx90a", True)]
    assert scheduler_device({"ROCR_VISIBLE_DEVICES": "0"}, amd)[0] == "2:0"
    assert scheduler_device({"SLURM_LOCALID": "1"}, NVIDIA[2:]) is None               # no GPU: automatic


def stand_in(path, body="") -> str:
    """An executable that records its arguments and PYTHONPATH (one per line) in ``path``.args."""
    path.write_text(f'#!/bin/bash\nprintf "%s\\n" "$@" > "{path}.args"\necho "PYTHONPATH=$PYTHONPATH" >> "{path}.args"\n{body}')
    path.chmod(path.stat().st_mode | stat.S_IEXEC)
    return str(path)


def run_task(tmp_path, script: str, task: int):
    (tmp_path / "job.sbatch").write_text(script)
    subprocess.run(["bash", str(tmp_path / "job.sbatch")], check=True, capture_output=True,
                   env={**os.environ, "SLURM_ARRAY_TASK_ID": str(task), "SLURM_ARRAY_JOB_ID": "7"})


def test_batch_script_runs_each_task_s_frames(tmp_path):
    python, blender = stand_in(tmp_path / "python"), stand_in(tmp_path / "blender")
    options = slurm.SlurmOptions(chunk=2, partition="gpu", account="proj42", max_running=2)
    ranges = task_ranges(range(1, 7), options.chunk)
    header = lambda s: [line for line in s.splitlines() if line.startswith("#SBATCH")]   # noqa: E731
    blend, out = "/data/my project/scene.blend", "/data/my project/render"
    script = slurm.batch_script(ranges, options, slurm.render_command(
        "python", python, blend, out, "frame_", "/opt/ext/sph_stochastic"), "/logs/%A_%a.log", "/data", "sph-scene")
    assert header(script) == ["#SBATCH --job-name=sph-scene", "#SBATCH --array=0-2%2", "#SBATCH --output=/logs/%A_%a.log",
                              "#SBATCH --chdir=/data", "#SBATCH --time=01:00:00", "#SBATCH --ntasks=1",
                              "#SBATCH --cpus-per-task=2", "#SBATCH --partition=gpu", "#SBATCH --account=proj42",
                              "#SBATCH --gpus-per-task=1"]
    run_task(tmp_path, script, 1)
    assert (tmp_path / "python.args").read_text().splitlines() == [
        "-m", "sph_stochastic.farm", "render", blend, "--frames", "3-4", "--frame-step", "1", "--output", out,
        "PYTHONPATH=/opt/ext"]
    script = slurm.batch_script(ranges, slurm.SlurmOptions(gpus_per_task=0), slurm.render_command(
        "blender", blender, blend, out, "frame_"), "/logs/%A_%a.log", "/data", "sph-scene")
    assert "--gpus-per-task" not in script
    run_task(tmp_path, script, 2)
    assert (tmp_path / "blender.args").read_text().splitlines()[:-1] == [
        "-b", blend, "-o", out + "/frame_", "-E", "SPH_STOCHASTIC", "--python-expr",
        slurm.SKIP_EXISTING + "; bpy.context.scene.frame_step = 1", "-s", "5", "-e", "6", "-a"]


def test_a_scene_s_frame_step_gives_tasks_of_chunk_frames_each(tmp_path):
    """Frames 1-99 at Frame Step 2 in chunks of 10: 5 tasks of 10 frames (first, first + 2, ...),
    not 50 tasks of one frame; each task's command renders its range at the step."""
    frames = list(range(1, 100, 2))
    assert task_ranges(frames, 10, 2) == [(1, 19), (21, 39), (41, 59), (61, 79), (81, 99)]
    # frame numbers (no times): at step 2 a task's range never spans the missing frame 7
    assert task_ranges([1, 3, 5, 9, 11], 2, 2) == [(1, 3), (5, 5), (9, 11)]
    assert parse_frames("21-39", 2) == list(range(21, 40, 2))
    python, blender = stand_in(tmp_path / "python"), stand_in(tmp_path / "blender")
    ranges = task_ranges(frames, 10, 2)
    script = slurm.batch_script(ranges, slurm.SlurmOptions(), slurm.render_command(
        "python", python, "/d/s.blend", "/d/r", "f_", "/opt/ext/sph_stochastic", 2), "/logs/%A_%a.log", "/d", "s")
    assert "#SBATCH --array=0-4" in script
    run_task(tmp_path, script, 1)
    assert (tmp_path / "python.args").read_text().splitlines()[4:8] == ["--frames", "21-39", "--frame-step", "2"]
    script = slurm.batch_script(ranges, slurm.SlurmOptions(), slurm.render_command(
        "blender", blender, "/d/s.blend", "/d/r", "f_", frame_step=2), "/logs/%A_%a.log", "/d", "s")
    run_task(tmp_path, script, 4)
    args = (tmp_path / "blender.args").read_text().splitlines()
    assert args[args.index("--python-expr") + 1].endswith("bpy.context.scene.frame_step = 2")
    assert args[args.index("-s") + 1:args.index("-a")] == ["81", "-e", "99"]


def test_missing_sbatch_is_named(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(FarmError, match="'sbatch' not found on PATH: submit from a SLURM login node"):
        slurm.require("sbatch")


def test_status_and_resubmission_of_missing_frames(tmp_path):
    render = tmp_path / "render"
    render.mkdir()
    job = jobs.RenderJob(blend=str(tmp_path / "scene.blend"), output_dir=str(render), output_name="f_",
                         frames=list(range(1, 7)), paths={str(f): str(render / f"f_{f:04d}.png") for f in range(1, 7)},
                         runner="python", program="/usr/bin/python3", package_dir="/opt/ext/sph_stochastic",
                         options=slurm.SlurmOptions(chunk=2, gpus_per_task=0).as_dict(),
                         submissions=[jobs.Submission("7", [[1, 2], [3, 4], [5, 6]], "s.sbatch", "")])
    for frame in (1, 2, 5):
        (render / f"f_{frame:04d}.png").write_bytes(png_bytes())
    (render / "f_0003.png").write_bytes(png_bytes()[:-5])     # task 1 was killed writing frame 3
    (render / "f_0006.png").write_bytes(b"")                   # task 2 is rendering frame 6
    queue = {("7", 2): ("RUNNING", "node1")}
    report = jobs.frame_report(job, queue)
    assert [r.state for r in report] == ["done", "done", "failed", "failed", "done", "rendering"]
    assert [r.task for r in report] == ["7_0", "7_0", "7_1", "7_1", "7_2", "7_2"]
    text = jobs.status_text(job, report, ({("7", 1): "CANCELLED 0:15"}, ""))
    assert "6 frames -> " in text and "3 done, 1 rendering, 0 queued, 2 failed" in text
    assert "  failed: 3-4" in text and "task 7_1 frames 3-4: CANCELLED 0:15, 0/2 done" in text
    assert "task 7_2 frames 5-6: RUNNING, 1/2 done" in text

    sbatch = stand_in(tmp_path / "sbatch", "echo '8;cluster'")
    submission = jobs.resubmit(job, sbatch=sbatch, queue=queue)
    assert submission.job_id == "8" and submission.ranges == [[3, 4]]
    assert open(submission.script).read().count("FIRSTS=(3)") == 1
    assert (tmp_path / "sbatch.args").read_text().splitlines()[:2] == ["--parsable", submission.script]
    again = jobs.load(job.blend)                               # the manifest keeps both jobs
    assert [s.job_id for s in again.submissions] == ["7", "8"] and again.frames == job.frames
    queue[("8", 0)] = ("PENDING", "(Priority)")
    assert jobs.resubmit(again, sbatch=sbatch, queue=queue) is None      # frames 3-4 are queued again
    assert [r.state for r in jobs.frame_report(again, queue)][2:4] == ["queued", "queued"]


def test_a_failed_sbatch_leaves_nothing_behind(tmp_path):
    job = jobs.RenderJob(blend=str(tmp_path / "scene.blend"), output_dir=str(tmp_path), output_name="",
                         frames=[1], paths={"1": str(tmp_path / "0001.png")}, runner="python",
                         program="python3", package_dir="/opt/ext/sph_stochastic", options={})
    sbatch = stand_in(tmp_path / "sbatch", "echo 'sbatch: error: invalid partition specified: gpu' >&2; exit 1")
    with pytest.raises(FarmError, match="invalid partition specified"):
        jobs.submit(job, sbatch=sbatch)
    assert not os.path.exists(job.farm_dir)


def test_the_local_cluster_says_what_to_install_and_that_it_needs_root(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")            # sbatch, squeue, ... (in /usr/bin) not found
    problem = slurm_cluster.requirements_problem()
    assert "sbatch" in problem and "apt-get install -y slurmctld slurmd slurm-client munge" in problem
    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    assert "must run as root" in slurm_cluster.requirements_problem()
    with pytest.raises(slurm_cluster.ClusterError, match="must run as root"):
        slurm_cluster.LocalCluster("/nonexistent/state").start()
