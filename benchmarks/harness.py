"""The benchmarks' one measuring kit: the image error, timing, the machine's load, the commit,
interleaved repetition with medians, CSV and plots. Every benchmark imports it; tests import
nothing of benchmarks/ (tests/test_benchmark_layering.py).

API (stable; new benchmarks build on it):

    from harness import ROOT, OUT                 # checkout root, benchmarks/out/
    covered_rmse(img, ref) -> float               # THE image error (kernels/image_error.py):
                                                  #   8-bit RMSE over ref's covered pixels
                                                  #   (alpha > COVERED_ALPHA, transparent film)
    measure(fn) -> Run                            # Run(value, cpu_s, wall_s, foreign_cores, load1)
                                                  #   cpu_s = time.process_time() (PoCL's threads
                                                  #   count), foreign_cores = CPU the machine's
                                                  #   other processes used meanwhile, in cores
    with_foreign_load(fn, slack_ticks=3)          # (fn(), foreign cores, own CPU s, wall s)
    wait_quiet(max_foreign=0.3, max_wait_s=3.0)   # wait until the others leave the CPU; seconds waited
    interleaved(names, repeat, run, warmup=False) # {name: [Run per seed]}: run(name, seed) -> value,
                                                  #   rounds seed 0..repeat-1, every name once a
                                                  #   round (a slow spell spreads over all)
    summary(runs) -> dict                         # medians: cpu_s, wall_s (+ min/max), foreign_cores,
                                                  #   load1, n
    load_average() -> str                         # the `uptime` line, print it before and after
    code_state() -> str                           # the short commit (+ " + uncommitted changes in kernels/")
    provenance() -> dict                          # commit, utc, load1/5/15: stamp into CSV rows
    header(device_label="") -> str                # one line: device, commit, date, load
    write_csv(name, rows, stamp=True)             # benchmarks/out/<name>, provenance columns added
    pyplot() -> matplotlib.pyplot | None          # Agg backend; None (and a note) without matplotlib
    save_figure(fig, name) -> Path                # benchmarks/out/<name>, closes the figure

Scenes (what is measured) live in benchmarks/scenes.py.
"""
from __future__ import annotations

import csv
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

ROOT = Path(__file__).resolve().parents[1]
for _path in (ROOT, ROOT / "tools"):           # the add-on's packages; tools/ (fixtures, public data)
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

from kernels.image_error import COVERED_ALPHA, covered_rmse  # noqa: E402,F401  (re-exported)

OUT = ROOT / "benchmarks" / "out"

__all__ = ["ROOT", "OUT", "COVERED_ALPHA", "covered_rmse", "Run", "measure", "with_foreign_load", "foreign_now",
           "wait_quiet", "interleaved", "summary", "load_average", "code_state", "provenance", "header",
           "write_csv", "pyplot", "save_figure"]


# ---- the machine's load ---------------------------------------------------------------------

def _busy_jiffies() -> int:
    """Busy CPU time of the whole machine (all processes, steal included), in clock ticks."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:9]]
    return v[0] + v[1] + v[2] + v[5] + v[6] + v[7]     # user nice system irq softirq steal


def with_foreign_load(run: Callable[[], Any], slack_ticks: int = 3):
    """(run(), cores the machine's other processes used meanwhile, this process's CPU seconds,
    wall seconds). /proc/stat and os.times() count in whole clock ticks: ``slack_ticks`` of the
    machine's busy time are not counted. Without /proc/stat (not Linux) the foreign load is 0."""
    try:
        busy0 = _busy_jiffies()
    except OSError:
        busy0 = None
    own0, c0, t0 = os.times(), time.process_time(), time.perf_counter()
    out = run()
    wall = time.perf_counter() - t0
    mine = time.process_time() - c0
    own1 = os.times()
    if busy0 is None:
        return out, 0.0, mine, wall
    ticks_mine = (own1.user - own0.user) + (own1.system - own0.system)
    busy = (_busy_jiffies() - busy0 - slack_ticks) / os.sysconf("SC_CLK_TCK")
    return out, max(0.0, busy - ticks_mine) / max(wall, 1e-6), mine, wall


def foreign_now(window_s: float = 0.2) -> float:
    """Cores the other processes use, over a short window (one tick of slack in it)."""
    return with_foreign_load(lambda: time.sleep(window_s), slack_ticks=1)[1]


def wait_quiet(max_foreign: float = 0.3, max_wait_s: float = 3.0) -> float:
    """Wait (up to max_wait_s) until the other processes use at most max_foreign cores; the
    seconds waited. On a shared 2-core machine a test run elsewhere doubles a wall time."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < max_wait_s and foreign_now() > max_foreign:
        pass
    return time.perf_counter() - t0


def _loadavg() -> tuple[float, float, float]:
    try:
        return os.getloadavg()
    except OSError:
        return (float("nan"),) * 3


def load_average() -> str:
    """The machine's `uptime` line (load averages), printed beside every timing."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "load average: " + ", ".join(f"{x:.2f}" for x in _loadavg())


# ---- timing -----------------------------------------------------------------------------------

@dataclass
class Run:
    """One timed call: its value, process CPU seconds, wall seconds, the cores the machine's
    other processes used meanwhile, and the 1-minute load average after it."""
    value: Any
    cpu_s: float
    wall_s: float
    foreign_cores: float
    load1: float


def measure(fn: Callable[[], Any]) -> Run:
    value, foreign, cpu, wall = with_foreign_load(fn)
    return Run(value, cpu, wall, foreign, _loadavg()[0])


def interleaved(names: Iterable[str], repeat: int, run: Callable[[str, int], Any],
                warmup: bool = False) -> dict[str, list[Run]]:
    """Each name's Runs of run(name, seed) for seeds 0..repeat-1, the rounds going over every
    name in turn so that a slow spell of the shared machine spreads over all of them; with
    ``warmup`` one untimed round (seed 0) first (kernel builds happen at the first launch)."""
    names = list(names)
    if repeat < 1:
        raise ValueError("repeat must be at least 1 (a median of no runs)")
    if warmup:
        for name in names:
            run(name, 0)
    out: dict[str, list[Run]] = {name: [] for name in names}
    for seed in range(repeat):
        for name in names:
            out[name].append(measure(lambda: run(name, seed)))
    return out


def summary(runs: list[Run]) -> dict:
    """Medians of a configuration's Runs (and the spread of the wall time)."""
    walls = [r.wall_s for r in runs]
    return {"cpu_s": statistics.median(r.cpu_s for r in runs), "wall_s": statistics.median(walls),
            "wall_s_min": min(walls), "wall_s_max": max(walls),
            "foreign_cores": statistics.median(r.foreign_cores for r in runs),
            "load1": statistics.median(r.load1 for r in runs), "n": len(runs)}


# ---- provenance -------------------------------------------------------------------------------

def _git(*args) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True,
                          timeout=10).stdout.strip()


def code_state() -> str:
    """HEAD commit and whether kernels/ differs from it (the measured code)."""
    try:
        head = _git("rev-parse", "--short", "HEAD")
        dirty = _git("status", "--porcelain", "--", "kernels")
        return f"{head or 'unknown'}{' + uncommitted changes in kernels/' if dirty else ''}"
    except (OSError, subprocess.SubprocessError):
        return "not a git checkout"


def provenance() -> dict:
    load = _loadavg()
    return {"commit": code_state(), "utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
            "load1": load[0], "load5": load[1], "load15": load[2]}


def header(device_label: str = "") -> str:
    dev = f"device: {device_label}; " if device_label else ""
    return f"{dev}code {code_state()}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; {load_average()}"


# ---- output -----------------------------------------------------------------------------------

def write_csv(name: str, rows: list[dict], stamp: bool = True) -> Path | None:
    """benchmarks/out/<name>: one row a dict (an "image" key is left out), the union of the
    rows' keys as columns; with ``stamp`` the commit, date and load of provenance() added where
    a row does not hold them already."""
    if not rows:
        return None
    OUT.mkdir(parents=True, exist_ok=True)
    extra = provenance() if stamp else {}
    rows = [{**row, **{k: v for k, v in extra.items() if k not in row}} for row in rows]
    keys = list(dict.fromkeys(k for row in rows for k in row if k != "image"))
    path = OUT / name
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {path}")
    return path


def pyplot():
    """matplotlib.pyplot on the Agg backend, or None (with a note) where it is not installed."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no plots (pip install matplotlib)")
        return None
    return plt


def save_figure(fig, name: str, dpi: int = 110) -> Path:
    import matplotlib.pyplot as plt
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / name
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    print(f"wrote {path}")
    return path
