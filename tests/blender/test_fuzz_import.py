"""Fuzz suite (issue 11): hundreds of malformed and hostile particle files, generated from
the format specifications and independent writers (tests/hostile_files.py), imported through
the operator in a separate Blender process (fuzz_worker.py) so that a segfault or an abort is
seen, with a per-file time limit and the import memory budget set low. Done when: 0 crashes,
0 hangs, 0 exceptions other than the operator's report, 0 partial imports, 0 imports whose
peak memory exceeds the budget, and every refusal names the file."""
import json
import os
import select
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import hostile_files as hf  # noqa: E402

WORKER = Path(__file__).resolve().parent / "fuzz_worker.py"
MUTATIONS = 1500
PER_FILE_S = 60.0                 # a hang, not a latency: thousands of times what an import takes, so a loaded machine does not look hung
BUDGET = 64 << 20                 # the workers' import memory budget (SPH_IMPORT_MEMORY_BUDGET)
STARTUP_S = 120.0


def printable(text):
    return os.fsencode(text).decode("utf-8", "backslashreplace")


class Worker:
    """The worker process: one path in, one FUZZ line out."""

    def __init__(self):
        env = dict(os.environ, SPH_IMPORT_MEMORY_BUDGET=str(BUDGET), PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, env=env)
        self.buffer = b""

    def ask(self, path, timeout):
        """The worker's result dict, "hang" or ("crash", return code)."""
        self.proc.stdin.write(os.fsencode(path).hex().encode() + b"\n")
        self.proc.stdin.flush()
        deadline = time.monotonic() + timeout
        while True:
            while b"\n" in self.buffer:
                line, self.buffer = self.buffer.split(b"\n", 1)
                if line.startswith(b"FUZZ "):
                    return json.loads(line[5:])
            left = deadline - time.monotonic()
            if left <= 0:
                return "hang"
            ready, _, _ = select.select([self.proc.stdout], [], [], left)
            if ready:
                chunk = os.read(self.proc.stdout.fileno(), 1 << 16)
                if not chunk:
                    return ("crash", self.proc.wait())
                self.buffer += chunk

    def stop(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def cases(directory: Path):
    """[(label, path, expect)]: expect FINISHED, CANCELLED or None (either)."""
    seeds = hf.valid_files(directory)
    out = [(f"valid {name}", path, "FINISHED") for name, path in seeds]
    for name, (write, ext) in hf.BOMBS.items():
        path = write(str(directory / f"bomb_{name}{ext}"))
        out.append((f"bomb {name}", path, "FINISHED" if name == "gzip_bgeo_trailing_members" else "CANCELLED"))
    out.append(("HDF5 external link to a named pipe",
                hf.hdf5_external_link_to_pipe(str(directory / "ext_link.h5part"), str(directory / "pipe")),
                "FINISHED"))
    pipe = str(directory / "pipe.ply")
    os.mkfifo(pipe)
    out.append(("a named pipe", pipe, "CANCELLED"))
    raw = os.path.join(os.fsencode(str(directory)), b"caf\xe9 \xff.ply")
    with open(raw, "wb") as f, open(seeds[0][1], "rb") as src:
        f.write(src.read())
    out.append(("a file name that is not UTF-8", os.fsdecode(raw), "FINISHED"))
    empty = directory / "empty.vtk"
    empty.write_bytes(b"")
    out.append(("an empty file", str(empty), "CANCELLED"))
    out += [(f"mutated {label}", path, None) for label, path in hf.mutations(directory, seeds, MUTATIONS)]
    return out


def run_all(todo):
    results, worker = [], None
    try:
        for label, path, expect in todo:
            if worker is None:
                worker = Worker()
                first = worker.ask(todo[0][1], STARTUP_S)          # start-up: bpy and the add-on
                assert isinstance(first, dict), f"the worker did not start: {first}"
            got = worker.ask(path, PER_FILE_S)
            if not isinstance(got, dict):
                worker.stop()
                worker = None
            results.append((label, path, expect, got))
    finally:
        if worker is not None:
            worker.stop()
    return results


def test_hostile_files_never_crash_hang_half_import_or_overspend(tmp_path):
    t0 = time.perf_counter()
    todo = cases(tmp_path)
    results = run_all(todo)
    seconds = time.perf_counter() - t0
    crashes = [(label, got) for label, _, _, got in results if isinstance(got, tuple)]
    hangs = [label for label, _, _, got in results if got == "hang"]
    done = [(label, path, expect, got) for label, path, expect, got in results if isinstance(got, dict)]
    raised = [(label, got["message"]) for label, _, _, got in done if got["outcome"] == "RAISED"]
    partial = [label for label, _, _, got in done if got["partial"]]
    over = [(label, got["peak_bytes"]) for label, _, _, got in done if got["peak_bytes"] > BUDGET]
    unnamed = [(label, got["message"]) for label, path, _, got in done
               if got["outcome"] == "CANCELLED" and printable(path) not in got["message"]]
    tracebacks = [(label, got["message"]) for label, _, _, got in done if "Traceback" in got["message"]]
    unexpected = [(label, got["outcome"], got["message"]) for label, _, expect, got in done
                  if expect is not None and got["outcome"] != expect]
    outcomes = {k: sum(got["outcome"] == k for _, _, _, got in done) for k in ("FINISHED", "CANCELLED", "RAISED")}
    print(f"{len(results)} files in {seconds:.1f} s: {outcomes}, {len(crashes)} crashes, {len(hangs)} hangs; "
          f"slowest import {max(got['seconds'] for *_, got in done):.2f} s, largest peak "
          f"{max(got['peak_bytes'] for *_, got in done) / 2**20:.1f} MiB (budget {BUDGET / 2**20:.0f} MiB)")
    assert len(results) >= 450
    assert crashes == [] and hangs == [] and raised == []
    assert partial == [] and over == [] and unnamed == [] and tracebacks == []
    assert unexpected == []
    valid = [got for label, _, expect, got in done if label.startswith("valid")]
    assert all(got["vertices"] == 40 and got["objects"] == 1 for got in valid), valid
    assert outcomes["CANCELLED"] > 100 and outcomes["FINISHED"] > 50     # the mutations do both
    assert np.isfinite(seconds)
