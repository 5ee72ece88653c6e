"""Stochastic particle sampling on the demo dataset: the paper's Table 1, Figures 7 and 8, and
the Geometry Nodes Points to Volume + Cycles path a Blender user has today.

    .venv313/bin/python benchmarks/bench_sampling.py [--sizes 300000 2000000] [--resolution 320 240]
        [--repeat 3] [--quick] [--no-cycles] [--voxels 1024]

For each size, from the demo operator's camera, with the demo looks (operators/demo.py):

1. Table 1: preprocessing (grid, importance) and, for the FAST, QUALITY and REFERENCE presets,
   frame time, particle accesses and RMSE against the REFERENCE render.
2. Figure 7(a): frame time against particle accesses over the (p_min, p_max) sweep, with the
   least-squares line and its R^2.
3. Figure 7(b, c): frame time and RMSE over the p_min x p_max grid (p_min <= p_max).
4. Figure 8: equal time: QUALITY against uniform sampling p_min = p_max = u, u found by
   bisection until the frame time is within 10 % of QUALITY's.
5. (--cycles, on by default) Points to Volume + Principled Volume + Cycles (CPU), via
   benchmarks/cycles_compare.py in a subprocess: preprocessing and frame time next to ours.
6. Preset recommendations from the sweep: FAST = the lowest RMSE with frame time <= 1/5 of the
   reference; QUALITY = the cheapest configuration with RMSE <= --quality-rmse.

Frame times are medians of --repeat renders of one pass (samples = 1) after a warm-up render.
Repeat k uses seed k for the test render *and* for its reference, so the ray-marching jitter is
the same and the RMSE measures only the error of the stochastic particle selection (as the
paper's "compared to the rendering without stochastic sampling"); the RMSE is the mean over the
repeats. RMSE is on the 8-bit display scale: linear RGB (premultiplied over the background)
clipped to [0, 1] and scaled by 255, no view transform.

Writes CSV and PNG into benchmarks/out/ (the plots need matplotlib; the tables do not).
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from harness import (OUT, ROOT, code_state, covered_rmse, pyplot, save_figure, wait_quiet,  # noqa: E402,I001
                     with_foreign_load, write_csv)
from scenes import demo_camera, demo_materials  # noqa: E402
from kernels.demo import demo_spacing, make_demo  # noqa: E402
from kernels.scene import PRESETS, PhaseMaterial, RenderSettings, make_particle_set  # noqa: E402


def _pr(name):
    """(p_min, p_max) of a preset (this benchmark sweeps the selection probabilities only)."""
    return PRESETS[name]["p_min"], PRESETS[name]["p_max"]
P_MIN_GRID = [0.005, 0.02, 0.05, 0.1, 0.2]
P_MAX_GRID = [0.1, 0.2, 0.4, 0.6, 0.8, 1.0]
QUICK_P_MIN = [0.02, 0.1]
QUICK_P_MAX = [0.2, 0.8]
RMSE_NOTE = ("RMSE: 8-bit display scale 0-255 (linear RGB clipped to [0, 1] x 255, no view transform) over the "
             "pixels the data covers (transparent film, Reference alpha > 0.01), against the REFERENCE (p = 1) "
             "render with the same seed, mean over the repeats")


# ---- scene ---------------------------------------------------------------------------------

# Issue "single scattering": scattering coefficients (per unit length at rest density) and HG g
# of the demo phases, and the sun the demo operator adds (the direction its light travels).
SCATTERING = {0: (1.0, 0.3), 1: (2.0, 0.0), 2: (0.0, 0.0)}
SUN_DIRECTION = (-0.4, 0.6, -1.0)


def scattering_materials(count: int) -> list[PhaseMaterial]:
    from dataclasses import replace
    s3 = demo_spacing(count) ** 3
    return [replace(m, scattering=SCATTERING[k][0] * s3, anisotropy=SCATTERING[k][1])
            for k, m in enumerate(demo_materials(count))]


def scattering_section(renderer, grid, ps, n, width, height, repeat, max_foreign, max_wait) -> list[dict]:
    """Rows "Quality + scattering" and "Reference + scattering": single scattering with
    volumetric shadows from one sun, shadow-ray factor 0.1 (the default)."""
    from kernels.scene import Light
    bench = Bench(renderer, grid, ps, scattering_materials(n), demo_camera(width, height), width, height, repeat,
                  max_foreign=max_foreign, max_wait_s=max_wait, single_scattering=True, shadows=True,
                  lights=[Light("SUN", (1, 1, 1), 3.0, SUN_DIRECTION)])
    rows = bench.measure_many([_pr("QUALITY"), _pr("REFERENCE")])
    print(f"\n-- Single scattering + shadows (sun, shadow factor {RenderSettings().shadow_sampling_factor}), "
          f"{ps.count:,} particles; RMSE against Reference + scattering, same seed --")
    print(f"{'':>24} {'frame s':>8} {'cpu s':>6} {'Macc':>7} {'shadow Macc':>11} {'RMSE':>6}")
    out = []
    for name, r in zip(("Quality + scattering", "Reference + scattering"), rows):
        print(f"{name:>24} {r['frame_s']:>8.3f} {r['cpu_s']:>6.2f} {r['accesses'] / 1e6:>7.1f} "
              f"{r['shadow_accesses'] / 1e6:>11.1f} {r['rmse']:>6.2f}")
        out.append({"particles": ps.count, "settings": name, **{k: v for k, v in r.items() if k != "image"}})
    return out


# ---- measurements --------------------------------------------------------------------------

class Bench:
    """Renders of one particle set at one resolution; REFERENCE images cached per seed.

    Each render records its wall time, this process's CPU time (the OpenCL CPU device runs in
    our threads) and the CPU the *other* processes on the machine used meanwhile, in cores.
    Before each render it waits (at most ``max_wait_s``) until the others use at most
    ``max_foreign`` cores, and a render during which they used more is redone (at most
    ``retries`` times): on a shared 2-core machine a test run elsewhere doubles a wall time.
    The CPU time is the robust measure then: it hardly changes under contention."""

    def __init__(self, renderer, grid, ps, materials, camera, width, height, repeat,
                 max_foreign=0.3, retries=1, max_wait_s=15.0, **settings):
        self.r, self.grid, self.ps, self.mats, self.cam = renderer, grid, ps, materials, camera
        self.settings = settings                   # further RenderSettings fields
        self.w, self.h, self.repeat = width, height, repeat
        self.max_foreign, self.retries, self.max_wait_s = max_foreign, retries, max_wait_s
        self.refs, self.cache, self.runs = {}, {}, {}
        self.redone = 0
        self.waited_s = 0.0
        self.renders = 0

    def wait_quiet(self):
        self.waited_s += wait_quiet(self.max_foreign, self.max_wait_s)

    def render(self, p_min, p_max, seed):
        for attempt in range(self.retries + 1):
            self.wait_quiet()
            res, foreign, mine, wall = with_foreign_load(lambda: self.r.render(
                self.grid, self.ps, self.cam, self.mats,
                RenderSettings(p_min=p_min, p_max=p_max, samples=1, seed=seed, transparent=True,
                               **self.settings), self.w, self.h))
            res.stats.update(cpu_s=mine, foreign_cores=foreign, attempts=attempt + 1)
            self.renders += 1
            if foreign <= self.max_foreign:
                break
            self.redone += 1
        return res

    def reference(self, seed):
        if seed not in self.refs:
            self.refs[seed] = self.render(1.0, 1.0, seed)
        return self.refs[seed]

    @staticmethod
    def key(p_min, p_max):
        return (round(p_min, 6), round(p_max, 6))

    def measure_many(self, configs) -> list[dict]:
        """Median timings and mean RMSE of each (p_min, p_max); the repeats go round-robin over
        the configurations, so a slow spell of the machine is spread over all of them."""
        todo = [self.key(*c) for c in configs if self.key(*c) not in self.cache]
        todo = list(dict.fromkeys(todo))
        t0 = time.perf_counter()
        for seed in range(self.repeat):
            ref = self.reference(seed)
            print(f"  [repeat {seed + 1}/{self.repeat} of {len(todo)} configurations, "
                  f"{time.perf_counter() - t0:.0f} s]", flush=True)
            for key in todo:
                res = ref if key == (1.0, 1.0) else self.render(*key, seed)
                self.runs.setdefault(key, []).append((res, covered_rmse(res.rgba, ref.rgba)))
        for key in todo:
            runs = self.runs.pop(key)
            st = [r.stats for r, _ in runs]
            times = [s["render_s"] for s in st]
            self.cache[key] = {
                "p_min": key[0], "p_max": key[1], "frame_s": statistics.median(times),
                "frame_s_min": min(times), "frame_s_max": max(times),
                "cpu_s": statistics.median(s["cpu_s"] for s in st),
                "foreign_cores": statistics.median(s["foreign_cores"] for s in st),
                "accesses": int(statistics.median(s["particle_accesses"] for s in st)),
                "shadow_accesses": int(statistics.median(s.get("shadow_accesses", 0) for s in st)),
                "rmse": float(np.mean([e for _, e in runs])), "image": runs[-1][0].rgba}
        return [self.cache[self.key(*c)] for c in configs]

    def measure(self, p_min, p_max) -> dict:
        return self.measure_many([(p_min, p_max)])[0]


def linear_fit(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    slope, icpt = np.polyfit(x, y, 1)
    pred = slope * x + icpt
    ss_res, ss_tot = float(np.sum((y - pred) ** 2)), float(np.sum((y - y.mean()) ** 2))
    return float(slope), float(icpt), (1.0 - ss_res / ss_tot) if ss_tot > 0 else float("nan")


def equal_time_uniform(bench: Bench, target_s: float, tol=0.10, max_iter=8):
    """Bisection on u in (0, 1] for uniform sampling (p_min = p_max = u) whose median frame
    time is within tol of target_s. Returns (row, iterations, trace)."""
    lo, hi = 0.0, 1.0
    best, trace = None, []
    for it in range(1, max_iter + 1):
        u = 0.5 * (lo + hi)
        row = bench.measure(u, u)
        trace.append((u, row["frame_s"]))
        if best is None or abs(row["frame_s"] - target_s) < abs(best["frame_s"] - target_s):
            best = row
        if abs(row["frame_s"] - target_s) <= tol * target_s:
            return row, it, trace
        if row["frame_s"] > target_s:
            hi = u
        else:
            lo = u
    return best, max_iter, trace


def recommend(sweep: list[dict], ref_s: float, quality_rmse: float):
    """FAST: lowest RMSE among frame time <= ref/5 (fastest if none); QUALITY: cheapest with
    RMSE <= quality_rmse (lowest RMSE if none)."""
    fast_pool = [r for r in sweep if r["frame_s"] <= ref_s / 5]
    fast = min(fast_pool, key=lambda r: r["rmse"]) if fast_pool else min(sweep, key=lambda r: r["frame_s"])
    q_pool = [r for r in sweep if r["rmse"] <= quality_rmse]
    quality = min(q_pool, key=lambda r: r["frame_s"]) if q_pool else min(sweep, key=lambda r: r["rmse"])
    return fast, quality


# ---- Cycles --------------------------------------------------------------------------------

def _rss_gib(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 2 ** 20
    except OSError:
        pass
    return 0.0


def run_cycles(count, voxels, resolution, samples, timeout_s, mem_limit_gib, tag):
    """benchmarks/cycles_compare.py in a subprocess, killed (by its pid) past timeout_s or
    mem_limit_gib of resident memory. Returns (result dict or None, reason)."""
    OUT.mkdir(parents=True, exist_ok=True)
    js, exr = OUT / f"cycles_{tag}.json", OUT / f"cycles_{tag}.exr"
    js.unlink(missing_ok=True)
    cmd = [sys.executable, str(ROOT / "benchmarks" / "cycles_compare.py"), "--count", str(count),
           "--voxels", str(voxels), "--resolution", *map(str, resolution), "--samples", str(samples),
           "--json", str(js), "--exr", str(exr)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    log, peak, reason = [], [0.0], None
    reader = threading.Thread(target=lambda: log.extend(proc.stdout), daemon=True)
    reader.start()
    while proc.poll() is None:
        peak[0] = max(peak[0], _rss_gib(proc.pid))
        if peak[0] > mem_limit_gib:
            reason = f"over {mem_limit_gib:.0f} GiB resident memory"
        elif time.perf_counter() - t0 > timeout_s:
            reason = f"over {timeout_s:.0f} s"
        if reason:
            proc.kill()
            proc.wait()
            break
        time.sleep(0.2)
    reader.join(timeout=5)
    wall = time.perf_counter() - t0
    if reason is None and proc.returncode != 0:
        reason = f"exit status {proc.returncode}: {''.join(log[-5:]).strip()}"
    if reason is not None:
        return None, reason
    res = json.loads(js.read_text())
    res["wall_s"] = wall
    res["peak_rss_gib_watched"] = peak[0]
    return res, None


def load_exr(path):
    """Linear RGBA (h, w, 4), row 0 at the bottom, through bpy (in a subprocess: no bpy here)."""
    code = ("import bpy, numpy as np, sys; im = bpy.data.images.load(sys.argv[1]); "
            "a = np.empty(im.size[0] * im.size[1] * 4, np.float32); im.pixels.foreach_get(a); "
            "np.save(sys.argv[2], a.reshape(im.size[1], im.size[0], 4))")
    npy = str(path) + ".npy"
    subprocess.run([sys.executable, "-c", code, str(path), npy], check=True, capture_output=True, timeout=120)
    return np.load(npy)


# ---- output --------------------------------------------------------------------------------

def plot_size(n, sweep, fit, images, width, height, suffix="", plots=True, points=None):
    """sampling_<n><suffix>.png: Figure 7 (a, b, c); sampling_images_<n>.png: the images."""
    plt = pyplot()
    if plt is None:
        return
    if plots:
        fig, ax = plt.subplots(1, 3, figsize=(16, 4.6))
        points = points or sweep
        acc = np.array([r["accesses"] for r in points]) / 1e6
        t = np.array([r["frame_s"] for r in points])
        ax[0].scatter(acc, t, s=14)
        xs = np.linspace(0, acc.max() * 1.05, 10)
        ax[0].plot(xs, fit[0] * 1e6 * xs + fit[1], "r-", lw=1,
                   label=f"t = {fit[0] * 1e9:.3f} s/Gacc x + {fit[1]:.3f} s, R² = {fit[2]:.3f}")
        ax[0].set(xlabel="particle accesses (millions)", ylabel="frame time (s)",
                  title=f"(a) {n:,} particles {suffix.strip('_')}")
        ax[0].set_ylim(bottom=0)
        ax[0].legend(fontsize=8)
        pmins = sorted({r["p_min"] for r in sweep})
        pmaxs = sorted({r["p_max"] for r in sweep})
        for k, (key, title) in enumerate([("frame_s", "(b) frame time (s)"), ("rmse", "(c) RMSE (0-255)")]):
            m = np.full((len(pmins), len(pmaxs)), np.nan)
            for r in sweep:
                m[pmins.index(r["p_min"]), pmaxs.index(r["p_max"])] = r[key]
            im = ax[k + 1].imshow(m, origin="lower", cmap="viridis", aspect="auto")
            for i in range(len(pmins)):
                for j in range(len(pmaxs)):
                    if np.isfinite(m[i, j]):
                        ax[k + 1].text(j, i, f"{m[i, j]:.3g}", ha="center", va="center", fontsize=7, color="w")
            ax[k + 1].set(xticks=range(len(pmaxs)), xticklabels=pmaxs, yticks=range(len(pmins)),
                          yticklabels=pmins, xlabel="p_max", ylabel="p_min", title=title)
            fig.colorbar(im, ax=ax[k + 1])
        fig.tight_layout()
        save_figure(fig, f"sampling_{n}{suffix}.png")
    if images:
        fig, ax = plt.subplots(1, len(images), figsize=(3.3 * len(images), 3.3 * height / width + 0.6))
        for a, (title, img) in zip(np.atleast_1d(ax), images):
            a.imshow(np.clip(img[::-1, :, :3], 0, 1) ** (1 / 2.2))     # rough display gamma
            a.set_title(title, fontsize=8)
            a.axis("off")
        fig.tight_layout()
        save_figure(fig, f"sampling_images_{n}.png")


# ---- main ----------------------------------------------------------------------------------

def section(bench: Bench, label: str, n_particles: int, pre: dict, p_mins, p_maxs, quality_rmse: float,
            equal_time: bool = True):
    """Table 1, Figure 7 and (optionally) Figure 8 for one Bench; prints, returns the rows."""
    names = list(PRESETS)
    sweep_cfg = [(pmn, pmx) for pmn in p_mins for pmx in p_maxs if pmn <= pmx]
    rows = bench.measure_many([_pr(k) for k in names] + sweep_cfg)
    presets = dict(zip(names, rows[:len(names)]))
    ref = presets["REFERENCE"]
    tag = {"particles": n_particles, "settings": label}

    print(f"\n-- Table 1 [{label}] ({n_particles:,} particles; frame = median wall s, cpu = median CPU s of "
          f"this process, Macc = particle accesses / 1e6, RMSE on 0-255) --")
    print(f"{'particles':>10} {'upload ms':>9} {'grid ms':>8} {'import. ms':>10} | "
          + " | ".join(f"{name:>9} {'frame s':>7} {'cpu s':>6} {'Macc':>6} {'RMSE':>5}" for name in presets))
    print(f"{n_particles:>10,} {pre.get('upload', 0):>9.1f} {pre.get('grid', 0):>8.1f} "
          f"{pre.get('importance', 0):>10.1f} | "
          + " | ".join(f"{'':>9} {r['frame_s']:>7.3f} {r['cpu_s']:>6.2f} {r['accesses'] / 1e6:>6.1f} {r['rmse']:>5.2f}"
                       for r in presets.values()))
    table1 = [{**tag, "preset": name, "p_min": r["p_min"], "p_max": r["p_max"], "upload_ms": pre.get("upload"),
               "grid_ms": pre.get("grid"), "importance_ms": pre.get("importance"), "frame_s": r["frame_s"],
               "frame_s_min": r["frame_s_min"], "frame_s_max": r["frame_s_max"], "cpu_s": r["cpu_s"],
               "foreign_cores": r["foreign_cores"], "accesses": r["accesses"], "rmse": r["rmse"],
               "ref_fraction": r["frame_s"] / ref["frame_s"]} for name, r in presets.items()]

    sweep = [{**tag, **row} for row in rows[len(names):]]
    print(f"\n-- Figure 7(b, c) [{label}]: median frame time s / RMSE over p_min (rows) x p_max (columns), "
          f"{n_particles:,} particles, reference {ref['frame_s']:.3f} s --")
    print(f"{'p_min':>7} | " + " ".join(f"{pmx:>13}" for pmx in p_maxs))
    for pmn in p_mins:
        cells = []
        for pmx in p_maxs:
            r = bench.cache.get(bench.key(pmn, pmx))
            cells.append(f"{r['frame_s']:>6.3f}/{r['rmse']:>6.2f}" if r and pmn <= pmx else f"{'-':>13}")
        print(f"{pmn:>7} | " + " ".join(cells))
    pts = list({bench.key(r["p_min"], r["p_max"]): r for r in rows}.values())
    fit = linear_fit([r["accesses"] for r in pts], [r["frame_s"] for r in pts])
    fit_cpu = linear_fit([r["accesses"] for r in pts], [r["cpu_s"] for r in pts])
    print(f"\n-- Figure 7(a) [{label}], {n_particles:,} particles, {len(pts)} configurations (sweep + presets) --")
    print(f"frame time = {fit[0] * 1e9:.3f} s per 10^9 accesses x accesses + {fit[1]:.3f} s, R^2 = {fit[2]:.4f}")
    print(f"CPU time   = {fit_cpu[0] * 1e9:.3f} s per 10^9 accesses x accesses + {fit_cpu[1]:.3f} s, "
          f"R^2 = {fit_cpu[2]:.4f}")
    fits = [{**tag, "y": "frame_s", "slope_s_per_gacc": fit[0] * 1e9, "intercept_s": fit[1], "r2": fit[2]},
            {**tag, "y": "cpu_s", "slope_s_per_gacc": fit_cpu[0] * 1e9, "intercept_s": fit_cpu[1], "r2": fit_cpu[2]}]

    eq_rows, uni = [], None
    q = presets["QUALITY"]
    if equal_time:
        uni, iters, trace = equal_time_uniform(bench, q["frame_s"])
        within = abs(uni["frame_s"] - q["frame_s"]) <= 0.10 * q["frame_s"]
        print(f"\n-- Figure 8 [{label}]: equal time, {n_particles:,} particles --")
        print("bisection trace (u, median s): " + ", ".join(f"({u:.4f}, {t:.3f})" for u, t in trace))
        print(f"{'':>24} {'p_min':>7} {'p_max':>7} {'frame s':>8} {'cpu s':>6} {'Macc':>7} {'RMSE':>6}")
        for name, r in (("QUALITY (non-uniform)", q), ("uniform", uni)):
            print(f"{name:>24} {r['p_min']:>7.4f} {r['p_max']:>7.4f} {r['frame_s']:>8.3f} {r['cpu_s']:>6.2f} "
                  f"{r['accesses'] / 1e6:>7.1f} {r['rmse']:>6.2f}")
        if not within:
            print(f"(no u within 10 % after {iters} bisection steps; the closest is shown)")
        eq_rows = [{**tag, "method": "non-uniform (QUALITY)", **{k: v for k, v in q.items() if k != "image"}},
                   {**tag, "method": "uniform", "bisection_steps": iters, "within_10pct": within,
                    **{k: v for k, v in uni.items() if k != "image"}}]

    fast_r, qual_r = recommend([r for r in sweep], ref["frame_s"], quality_rmse)
    print(f"\n-- preset recommendation [{label}], {n_particles:,} particles (reference {ref['frame_s']:.3f} s) --")
    rec = []
    for name, r in (("FAST (min RMSE, frame <= ref/5)", fast_r),
                    (f"QUALITY (min frame, RMSE <= {quality_rmse:g})", qual_r)):
        print(f"{name:>40}: p_min {r['p_min']}, p_max {r['p_max']}: {r['frame_s']:.3f} s "
              f"(1/{ref['frame_s'] / r['frame_s']:.1f} of the reference), RMSE {r['rmse']:.2f}")
        rec.append({**tag, "preset": name.split()[0], "p_min": r["p_min"], "p_max": r["p_max"],
                    "frame_s": r["frame_s"], "ref_fraction": r["frame_s"] / ref["frame_s"], "rmse": r["rmse"]})
    fastest = min(sweep, key=lambda r: r["frame_s"])
    print(f"{'fastest in the sweep':>40}: p_min {fastest['p_min']}, p_max {fastest['p_max']}: "
          f"{fastest['frame_s']:.3f} s (1/{ref['frame_s'] / fastest['frame_s']:.1f}), RMSE {fastest['rmse']:.2f}")
    return dict(pts=pts, presets=presets, ref=ref, sweep=sweep, table1=table1, fit=fit, fits=fits, eq=eq_rows, uni=uni,
                rec=rec)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[300_000, 2_000_000])
    ap.add_argument("--resolution", type=int, nargs=2, default=[320, 240], metavar=("W", "H"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="small smoke run: 20k particles, 96x72, 2x2 sweep, "
                                                         "1 repeat, 64 voxels")
    ap.add_argument("--cycles", action=argparse.BooleanOptionalAction, default=True,
                    help="Points to Volume + Cycles comparison (--no-cycles to skip)")
    ap.add_argument("--voxels", type=int, nargs="+", default=[1024, 512, 256],
                    help="voxel counts along the longest side to try for Cycles, largest first: the first "
                         "that finishes within --cycles-timeout and --cycles-mem is used")
    ap.add_argument("--cycles-samples", type=int, default=16)
    ap.add_argument("--cycles-timeout", type=float, default=300.0, help="seconds per Cycles attempt")
    ap.add_argument("--cycles-mem", type=float, default=16.0, help="GiB resident memory per Cycles attempt")
    ap.add_argument("--quality-rmse", type=float, default=4.0, help="RMSE bound for the QUALITY recommendation")
    ap.add_argument("--p-min", type=float, nargs="+", default=None)
    ap.add_argument("--p-max", type=float, nargs="+", default=None)
    ap.add_argument("--no-interface-diagnostic", dest="diagnostic", action="store_false",
                    help="skip the second, smaller sweep with bisection_steps = 0 (no interface search)")
    ap.add_argument("--diag-p-max", type=float, nargs="+", default=[0.2, 0.8],
                    help="p_max values of the bisection_steps = 0 sweep (its p_min values are --p-min's)")
    ap.add_argument("--code-label", default=None,
                    help="what code is measured, for the header (default: git HEAD of this checkout)")
    ap.add_argument("--max-foreign", type=float, default=0.3,
                    help="wait before / redo a render when other processes use more than this many cores")
    ap.add_argument("--max-wait", type=float, default=3.0, help="seconds to wait for a quiet machine per render")
    args = ap.parse_args(argv)
    p_mins, p_maxs = args.p_min or P_MIN_GRID, args.p_max or P_MAX_GRID
    if args.quick:
        args.sizes, args.resolution, args.repeat = [20_000], [96, 72], 1
        p_mins, p_maxs = args.p_min or QUICK_P_MIN, args.p_max or QUICK_P_MAX
        args.voxels = [64]
    width, height = args.resolution

    from kernels.renderer import Renderer
    renderer = Renderer()
    default_bisection = RenderSettings().bisection_steps
    print(f"device: {renderer.device.label}; code {args.code_label or code_state()}; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"resolution {width}x{height}; {args.repeat} repeats (seeds 0..{args.repeat - 1}), 1 pass each; "
          f"presets {PRESETS}; default RenderSettings (bisection_steps {default_bisection}), demo looks, "
          f"demo camera")
    print(RMSE_NOTE)
    t_all = time.perf_counter()
    out = {k: [] for k in ("table1", "sweep", "eq", "rec", "fits", "cycles", "scattering")}
    for n in args.sizes:
        print(f"\n=== demo dataset, {n:,} particles requested ===", flush=True)
        data = make_demo(n)
        ps = make_particle_set(data.positions, data.support_radius, data.phases(),
                               attribute=data.attributes["speed"])
        renderer.prepare(ps)                                           # warm-up: program build
        grids = [renderer.prepare(ps) for _ in range(max(3, args.repeat))]
        pre = {k: statistics.median(g.timings_ms[k] for g in grids) for k in grids[0].timings_ms}
        grid = grids[-1]
        del grids[:-1]
        common = (renderer, grid, ps, demo_materials(n), demo_camera(width, height), width, height, args.repeat)
        bench = Bench(*common, max_foreign=args.max_foreign, max_wait_s=args.max_wait)
        bench.render(*_pr("FAST"), 999)                            # warm-up: render program
        label = f"default (bisection_steps {default_bisection})"
        res = section(bench, label, ps.count, pre, p_mins, p_maxs, args.quality_rmse)
        ref, q, uni = res["ref"], res["presets"]["QUALITY"], res["uni"]
        for k in ("table1", "sweep", "eq", "rec", "fits"):
            out[k] += res[k]
        images = [(f"REFERENCE {ref['frame_s']:.2f} s", ref["image"]),
                  (f"QUALITY {q['frame_s']:.2f} s RMSE {q['rmse']:.1f}", q["image"]),
                  (f"uniform u={uni['p_min']:.3f} {uni['frame_s']:.2f} s RMSE {uni['rmse']:.1f}", uni["image"]),
                  (f"FAST {res['presets']['FAST']['frame_s']:.2f} s RMSE {res['presets']['FAST']['rmse']:.1f}",
                   res["presets"]["FAST"]["image"])]
        print(f"({bench.renders} renders; {bench.redone} redone and {bench.waited_s:.0f} s waited because other "
              f"processes used the CPU)")
        plot_size(ps.count, res["sweep"], res["fit"], images, width, height, suffix="", points=res["pts"])
        sweep_main = res["sweep"]

        out["scattering"] += scattering_section(renderer, grid, ps, n, width, height, args.repeat,
                                                args.max_foreign, args.max_wait)

        if args.diagnostic:
            print("\n[diagnostic: the same with bisection_steps = 0. The interface search reads every particle "
                  "(p = 1); noisy densities at low p make the dominant phase flip near interfaces and free "
                  "surfaces, so low p triggers more searches and confirmations]", flush=True)
            diag = Bench(*common, max_foreign=args.max_foreign, max_wait_s=args.max_wait, bisection_steps=0)
            res0 = section(diag, "bisection_steps 0", ps.count, pre, p_mins,
                           p_maxs if args.quick else args.diag_p_max, args.quality_rmse, equal_time=True)
            for k in ("table1", "sweep", "eq", "rec", "fits"):
                out[k] += res0[k]
            print(f"({diag.renders} renders; {diag.redone} redone and {diag.waited_s:.0f} s waited because other "
                  f"processes used the CPU)")
            plot_size(ps.count, res0["sweep"], res0["fit"], [], width, height, suffix="_bisection0",
                      points=res0["pts"])
            diag = None

        if args.cycles:
            out["cycles"].append(cycles_section(args, n, ps.count, width, height, pre, ref, q, images))
            plot_size(ps.count, sweep_main, res["fit"], images, width, height, suffix="", plots=False)
        bench = None
        print(f"(elapsed {time.perf_counter() - t_all:.0f} s)", flush=True)

    write_csv("sampling_table1.csv", out["table1"])
    write_csv("sampling_sweep.csv", out["sweep"])
    write_csv("sampling_fits.csv", out["fits"])
    write_csv("sampling_equal_time.csv", out["eq"])
    write_csv("sampling_presets.csv", out["rec"])
    write_csv("sampling_cycles.csv", out["cycles"])
    write_csv("sampling_scattering.csv", out["scattering"])
    print(f"total {time.perf_counter() - t_all:.0f} s")


def cycles_section(args, n, count, width, height, pre, ref, q, images) -> dict:
    print(f"\n-- Points to Volume + Cycles (CPU), {count:,} particles --", flush=True)
    tried, res = [], None
    for vox in args.voxels:
        t0 = time.perf_counter()
        res, why = run_cycles(n, vox, (width, height), args.cycles_samples, args.cycles_timeout,
                              args.cycles_mem, f"{n}_{vox}")
        if res is not None:
            break
        tried.append(f"{vox} voxels: {why} (gave up after {time.perf_counter() - t0:.0f} s)")
        print(f"  {tried[-1]}", flush=True)
    if res is None:
        print("  no voxel resolution finished")
        return {"particles": count, "voxels": None, "note": "; ".join(tried)}
    try:
        cimg = load_exr(res["exr"])
        c_rmse = covered_rmse(cimg, ref["image"]) if cimg.shape == ref["image"].shape else float("nan")
        images.append((f"Cycles {res['voxels']} vox {res['render_s']:.1f} s RMSE {c_rmse:.1f}", cimg))
    except Exception as exc:   # noqa: BLE001 - the image is a bonus, the timings are the point
        print(f"  (could not read the Cycles image: {exc})")
        c_rmse = float("nan")
    ours_pre = (pre["grid"] + pre["importance"]) / 1e3
    print(f"  voxels along the longest side: {res['voxels']}"
          + (" (the largest that finished; see above)" if tried else " (the target, it fit)")
          + f"; voxel size {res['voxel_size']:.5f}, Points to Volume radius {res['radius']:.5f} (= spacing), "
            f"density 1; Cycles {args.cycles_samples} samples, CPU, no denoising, adaptive sampling off")
    print(f"  {'':>30} {'preprocess s':>12} {'frame s':>9} {'peak GiB':>9} {'RMSE':>6}")
    print(f"  {'ours, REFERENCE (p = 1)':>30} {ours_pre:>12.3f} {ref['frame_s']:>9.3f} {'':>9} {0.0:>6.2f}")
    print(f"  {'ours, QUALITY':>30} {ours_pre:>12.3f} {q['frame_s']:>9.3f} {'':>9} {q['rmse']:>6.2f}")
    label = f"Cycles, {res['voxels']} voxels"
    print(f"  {label:>30} {res['preprocess_s']:>12.3f} {res['render_s']:>9.3f} {res['peak_rss_gib']:>9.2f} "
          f"{c_rmse:>6.2f}")
    print("  (ours: grid + importance; Cycles preprocess: evaluated_depsgraph_get() + update() after adding the "
          "Points to Volume modifiers; Cycles frame: bpy.ops.render.render, scene sync included; its RMSE is "
          "against our REFERENCE, a different discretisation, so it is only indicative)")
    return {"particles": count, "voxels": res["voxels"], "voxel_size": res["voxel_size"], "radius": res["radius"],
            "samples": args.cycles_samples, "preprocess_s": res["preprocess_s"], "render_s": res["render_s"],
            "peak_rss_gib": res["peak_rss_gib"], "rmse_vs_ours": c_rmse, "ours_preprocess_s": ours_pre,
            "ours_reference_s": ref["frame_s"], "ours_quality_s": q["frame_s"], "note": "; ".join(tried)}


if __name__ == "__main__":
    main()
