"""Do the sampling presets pay? Time and error of every preset against the simple alternatives,
on three synthetic scenes and the public real set, the Reference's particle reads against the
tightest gather, and where the Reference's time goes.

    .venv313/bin/python benchmarks/bench_presets.py [--repeat 3] [--gather-rounds 9]
        [--profile-rounds 5] [--scenes demo dambreak wendland obstacle] [--scale 1.0]
        [--file PATH [PATH ...]]

Scenes (benchmarks/scenes.py describes them; --scale multiplies particle counts and pixels,
for quick runs): demo (1M particles, 512 x 512), dambreak (300k, 512 x 288), wendland (200k,
384 x 384; about 180 particles inside a bulk sample's support) and obstacle (the public
SPlisHSPlasH frame shared/data/obstacle_akinci, its 115,128 fluid particles read as the
importer's defaults do, 640 x 360; the real set keeps its particles under --scale). --file:
a frame of your own solver output, its particle files read as the importer reads them
(scenes.frame_scene: its scales and up axis, a phase per file, its looks, its camera framing),
named after the first file; given alone, only these; --file again for another.

Configurations: the FAST, QUALITY and REFERENCE presets; uniform sampling p_min = p_max = u;
the Reference (every particle) at step sizes 0.5, 1, 1.5, 2 supports; and the Reference with
the interior cache (kernels/cache.py: the error of that approximation alone); the Reference
with Fast's and with Quality's adaptive screen sampling (kernels/screen.py: that approximation
alone), and Fast and Quality tracing every pixel (what the particle sampling gives by
itself). "traced" is the share of the frame's pixels whose rays were traced. The cache is
built once per grid before the timed renders (its time is printed, and the speedups with its
build counted in a one-pass frame beside the others). Every render is
one pass; the repeats go round-robin over the configurations (seeds 0..repeat-1); each
configuration's RMSE is against the REFERENCE render with the same seed at the default step
0.5, on the 8-bit display scale over the pixels the data covers (Reference alpha > 0.01 with a
transparent film). Speedups are ratios of median process CPU time (PoCL's threads count),
measured in the same run; "wall" is the ratio of median wall times. The Pareto front of
(CPU time, RMSE) over all configurations is printed; a preset on it is dominated by no alternative.

Jensen gap: on a uniform lattice block, the measured brightening of the rendered transmittance
by Fast's and Quality's particle selection and the gap T Var(tau) / 2 that an unbiased optical
depth predicts.

Tight gather: the Reference's own primary sample points (300,000 drawn from all the frame's
rays and steps, kept in the cells the renderer samples, CELL_NEAR; see TightGather), sorted by cell, through a
kernel that only sums the density over the same rows (benchmarks/tight_gather.cl). After the
configurations, --gather-rounds further Reference renders (seeds 0, 1, ...) are each timed
between gather launches just before and just after them (each side at least a quarter of the
render's CPU time: both rates from the same stretch of this shared machine); the Reference's
particle reads per CPU second over the gather's are printed for each round and as their
median, with the cores the machine's other processes used meanwhile (the largest of the three
measurements) and the share of the gather's reads that land inside the support.

Where the Reference's time goes (profile_reference, a table over all scenes at the end): from a
counting build of render.cl (COUNTER_PATCHES, benchmark only) the samples per ray (SPH
evaluations of the primary march, per ray through the data), the reads per sample and the
interface searches' share of the reads; from kernels that run the renderer's own loops at the
tight gather's points (benchmarks/sample_cost.cl) the CPU nanoseconds of a sample's cell visits
alone, its reads and its phases and shading, and of an interface-search read; the frame's CPU
time split into those counts times those costs, the render's order of the samples (the gather
over the frame's own samples in that order against sorted by cell, RenderOrder), the host
thread, and the rest (the march between samples, compositing, surface shading). --profile-rounds interleaved rounds.
Writes benchmarks/out/presets.csv, presets_profile.csv and presets_pareto.png (time against
error, the fronts drawn).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from harness import code_state, covered_rmse, interleaved, load_average, measure, pyplot, save_figure, with_foreign_load, write_csv  # noqa: E402,I001
from scenes import SCENES, frame_scene, lattice  # noqa: E402
from solver_frame import named_frames  # noqa: E402
from kernels.cache import build_interior_cache  # noqa: E402
from kernels.constants import CACHE_CELLS  # noqa: E402
from kernels.renderer import Renderer  # noqa: E402
from kernels.scene import (PRESETS, Camera, PhaseMaterial, RenderSettings, camera_rays, clip_box,  # noqa: E402
                           make_particle_set, preset_fields)
from kernels.tiling import Region  # noqa: E402

UNIFORM = (0.1, 0.3)
SCREEN_FIELDS = ("screen_tolerance", "screen_stride")
REFERENCE_STEPS = (1.0, 1.5, 2.0)


# ---- measurement -----------------------------------------------------------------------------

def configurations():
    out = {name: preset_fields(name) for name in PRESETS}
    for u in UNIFORM:
        out[f"uniform {u:g}"] = dict(p_min=u, p_max=u)
    for step in REFERENCE_STEPS:
        out[f"reference step {step:g}"] = dict(preset_fields("REFERENCE"), step_size=step)
    out["reference + cache"] = dict(preset_fields("REFERENCE"), interior_cache=True)   # the approximation alone
    for name in ("FAST", "QUALITY"):
        screen = {k: PRESETS[name][k] for k in SCREEN_FIELDS}
        # the screen sampling alone, and the presets without it (the particle sampling's share)
        out[f"reference + {name.lower()} screen"] = dict(preset_fields("REFERENCE"), **screen)
        out[f"{name} every pixel"] = dict(preset_fields(name), screen_tolerance=0.0)
    return out


def render_once(r, grid, ps, mats, cam, size, fields, seed):
    """(result, process CPU s, wall s) of one one-pass render."""
    st = RenderSettings(samples=1, seed=seed, transparent=True, **fields)
    run = measure(lambda: r.render(grid, ps, cam, mats, st, *size))
    return run.value, run.cpu_s, run.wall_s


def spacing(fields) -> int:
    """The interior cache's lattice spacing a configuration renders with (its preset's)."""
    return int(fields.get("cache_cells", CACHE_CELLS))


def measure_configurations(r, grids, ps, mats, cam, size, repeat):
    """Rows of every configuration (medians over the round-robin repeats). ``grids``: one grid
    per cache spacing, its cache built (a grid keeps one cache: the round-robin would rebuild
    it inside the timed renders at every change of spacing)."""
    configs = configurations()
    render_once(r, grids[CACHE_CELLS], ps, mats, cam, (16, 16), configs["REFERENCE"], 0)   # warm-up: build
    runs = {name: [] for name in configs}
    for seed in range(repeat):                                                   # round-robin
        ref = None
        for name, fields in configs.items():
            res, cpu, wall = render_once(r, grids[spacing(fields)], ps, mats, cam, size, fields, seed)
            if name == "REFERENCE":
                ref = res.rgba
            runs[name].append((res, cpu, wall))
        for name in configs:
            res = runs[name][-1][0]
            runs[name][-1] = (covered_rmse(res.rgba, ref), *runs[name][-1][1:], res.stats["particle_accesses"],
                              res.stats["pixels_traced"] / (size[0] * size[1]))
    rows = []
    for name, rr in runs.items():
        rows.append({"config": name, "cpu_s": statistics.median(x[1] for x in rr),
                     "wall_s": statistics.median(x[2] for x in rr), "rmse": float(np.mean([x[0] for x in rr])),
                     "macc": statistics.median(x[3] for x in rr) / 1e6,
                     "traced": statistics.median(x[4] for x in rr)})
    ref = next(x for x in rows if x["config"] == "REFERENCE")
    for x in rows:
        x["speedup"] = ref["cpu_s"] / x["cpu_s"]
        x["wall_speedup"] = ref["wall_s"] / x["wall_s"]
    front = pareto(rows)
    for x in rows:
        x["pareto"] = x["config"] in front
    return rows


def gather_rounds(r, grid, ps, mats, cam, size, gather, rounds):
    """Per round (seeds 0..rounds-1): the Reference's particle reads per CPU second over the
    tight gather's, the gather timed just before and just after that Reference render, each
    side for at least a quarter of the render's CPU time, so both rates come from the same
    stretch of this shared machine (a single short gather beside a render several times as
    long left the ratio to whichever moment it fell on); and the cores the machine's other
    processes used meanwhile. Returns [(ratio, Reference reads / cpu-s, gather reads / cpu-s,
    foreign cores)]."""
    fields = configurations()["REFERENCE"]
    _, budget, _ = render_once(r, grid, ps, mats, cam, size, fields, 0)          # the render's length

    def gathers(seconds):
        launches, cpu = 0, 0.0
        while launches == 0 or cpu < seconds:
            cpu += gather.time()
            launches += 1
        return launches, cpu

    out = []
    for seed in range(rounds):
        (n0, c0), load0, _, _ = with_foreign_load(lambda: gathers(0.25 * budget))
        (res, cpu, _), load, _, _ = with_foreign_load(lambda: render_once(r, grid, ps, mats, cam, size, fields, seed))
        (n1, c1), load1, _, _ = with_foreign_load(lambda: gathers(0.25 * cpu))
        rate, gather_rate = res.stats["particle_accesses"] / cpu, gather.reads * (n0 + n1) / (c0 + c1)
        out.append((rate / gather_rate, rate, gather_rate, max(load0, load, load1)))
        budget = cpu
    return out


def pareto(rows):
    """Configurations no other one beats on both CPU time and RMSE."""
    return {a["config"] for a in rows
            if not any(b["cpu_s"] <= a["cpu_s"] and b["rmse"] <= a["rmse"] and
                       (b["cpu_s"] < a["cpu_s"] or b["rmse"] < a["rmse"]) for b in rows)}


class TightGather:
    """The tightest gather over the renderer's grid (benchmarks/tight_gather.cl: the density
    sum at given points, sorted by cell, with no shading, phases or sampling) at the Reference's
    own primary sample points: points drawn uniformly from all (ray, step) pairs of the frame's
    rays, clipped to the grid's box, every ``step`` supports from a jittered start, as render.cl
    places them, and kept where the renderer samples: in cells flagged CELL_NEAR (it steps over
    the others), so the gather pays, as the Reference does, for the points whose rows hold no
    particle (on sparse data a few per cent of the samples: ``n_without_reads`` of the ``n``).
    Not modelled: the early stop at min transmittance and the interface searches' extra
    points. ``time()`` runs it once and gives its CPU seconds (gather_rounds calls it before
    and after each of its Reference renders)."""

    def __init__(self, r, grid, ps, cam, size, step=0.5, n_points=300_000, seed=0):
        import pyopencl as cl
        from kernels.constants import CELL_NEAR
        from kernels.device import build_options, shared_defines, upload_points
        src = (ROOT / "kernels" / "cl" / "common.cl").read_text() + (ROOT / "benchmarks" / "tight_gather.cl").read_text()
        # the renderer's own defines (constants, material accessors, kernel), so only the loop differs
        defines = shared_defines(r.program_defines(grid.kernel, grid.per_particle_support))
        self.kernel = cl.Kernel(cl.Program(r.device.context, src).build(options=build_options(defines)), "tight_gather")
        self.queue, self.grid = r.device.queue, grid
        pts = reference_sample_points(grid, ps, cam, size, step, n_points, np.random.default_rng(seed))
        c = np.floor((pts - grid.origin[:3]) / grid.origin[3]).astype(np.int64)
        order = np.lexsort((c[:, 0], c[:, 1], c[:, 2]))
        pts, c = pts[order], c[order]
        dims = grid.dims[:3].astype(np.int64)
        inside = np.all((c >= 0) & (c < dims), axis=1)
        flags = grid.download()["cell_flags"]
        cell = np.where(inside, (c[:, 2] * dims[1] + c[:, 1]) * dims[0] + c[:, 0], 0)
        near = inside & ((flags[cell] & CELL_NEAR) != 0)          # the renderer samples only these
        self.out = cl.Buffer(r.device.context, cl.mem_flags.WRITE_ONLY, 16 * max(int(near.sum()), 1))
        self.points = upload_points(r.device, pts[near])
        self.n = int(near.sum())
        out = self._read(self._run(self.points, self.n), self.n)
        self.reads, self.inside = float(out[:, 1].sum()), float(out[:, 2].sum())
        self.n_without_reads = int((out[:, 1] == 0).sum())

    def _run(self, points, n):
        from kernels.bindings import launch
        launch(self.kernel, self.queue, (n,), None, **self.grid.particle_values(), points=points, n=np.uint32(n),
               out=self.out)
        self.queue.finish()
        return self.out

    def _read(self, buf, n):
        import pyopencl as cl
        out = np.empty((n, 4), np.float32)
        cl.enqueue_copy(self.queue, out, buf)
        return out

    def time(self) -> float:
        """CPU seconds of one launch over the points (nothing read back)."""
        c0 = time.process_time()
        self._run(self.points, self.n)
        return time.process_time() - c0


class SampleCost:
    """What one Reference sample costs, part by part (benchmarks/sample_cost.cl), at the tight
    gather's points: the cell visits alone (visit_rows), visits and reads (tight_gather) and
    the renderer's whole primary sample (reference_sample: volume_sample with every particle
    read), and one point of the interface search (interface_point: sums and gradients).
    ``time(name)`` runs one kernel once over the points and gives its CPU seconds."""

    KERNELS = ("visit_rows", "tight_gather", "reference_sample", "interface_point")

    def __init__(self, r, grid, mats, gather):
        import pyopencl as cl
        from kernels.device import build_options, shared_defines
        from kernels.scene import pack_materials, pack_transfer_functions, resolve_materials
        parts = [ROOT / "kernels" / "cl" / "common.cl", ROOT / "kernels" / "cl" / "render.cl",
                 ROOT / "benchmarks" / "tight_gather.cl", ROOT / "benchmarks" / "sample_cost.cl"]
        defines = shared_defines(r.program_defines(grid.kernel, grid.per_particle_support))
        prog = cl.Program(r.device.context, "\n".join(p.read_text() for p in parts)).build(
            options=build_options(defines))
        self.kernels = {name: cl.Kernel(prog, name) for name in self.KERNELS}
        mats = resolve_materials(mats, grid.rest_density)
        mf = cl.mem_flags
        upload = lambda a: cl.Buffer(r.device.context, mf.READ_ONLY | mf.COPY_HOST_PTR,  # noqa: E731
                                     hostbuf=np.ascontiguousarray(a, np.float32))
        self.tables = [upload(pack_materials(mats, free_surface_level=RenderSettings().free_surface_level)),
                       upload(pack_transfer_functions(mats))]
        self.queue, self.grid, self.gather = r.device.queue, grid, gather
        self.reads = {}                             # each kernel's reads at the points
        for name in ("reference_sample", "interface_point"):
            out = np.empty((gather.n, 4), np.float32)
            self._run(name)
            cl.enqueue_copy(self.queue, out, gather.out)
            self.reads[name] = float(out[:, 1].sum())

    def _run(self, name):
        from kernels.bindings import launch
        g = self.gather
        extra = dict(zip(("materials", "tf"), self.tables)) if name == "reference_sample" else {}
        launch(self.kernels[name], self.queue, (g.n,), None, **self.grid.particle_values(), **extra, points=g.points,
               n=np.uint32(g.n), out=g.out)
        self.queue.finish()

    def time(self, name) -> float:
        c0 = time.process_time()
        self._run(name)
        return time.process_time() - c0


# The Reference's counters (benchmark-only build of render.cl, CountingRenderer): the primary
# samples' reads stay in accesses[0], the samples (sph_densities calls) replace the shadow reads
# in accesses[1] (the scenes have no lights), the interface searches' and surfaces' reads and
# the number of interfaces replace the debug pair.
COUNTER_PATCHES = (
    (r"(\n\s*uint lit_accesses = 0u;\n)", r"\1    uint iface_reads = 0u, n_iface = 0u;\n"),
    (r"(Interface is = find_interface\(PARTICLE_PASS, materials, o, d, t_prev, ti, &prev, &cur,\s*steps, )&smp\.accesses\);",
     r"++n_iface; \1&iface_reads);"),
    (r"(&is, &ray, )&smp\.accesses\);", r"\1&iface_reads);"),
    (r"accesses\[2 \* idx \+ 1\] = lit_accesses;", "accesses[2 * idx + 1] = smp.sample_index;"),
    (r"debug\[idx\] = debug_sum\.z > 0\.0f \? debug_sum\.xy / debug_sum\.z : \(float2\)\(0\.0f\);",
     "debug[idx] = (float2)((float)iface_reads, (float)n_iface);"),
)


def counting_renderer(r, grid):
    """A Renderer on r's device whose render.cl counts (COUNTER_PATCHES): built once from a
    patched copy of kernels/cl (under a define of its own, so the device's program cache keeps
    it apart from the real build). Raises if render.cl no longer has the lines it counts at."""
    import re
    import shutil
    import tempfile

    import kernels.device as device
    counting = Renderer(device=r.device, defines={**r.defines, "BENCH_COUNTERS": 1})
    with tempfile.TemporaryDirectory() as tmp:
        for f in device.CL_DIR.glob("*.cl"):
            shutil.copy(f, tmp)
        src = (device.CL_DIR / "render.cl").read_text()
        for pattern, repl in COUNTER_PATCHES:
            src, n = re.subn(pattern, repl, src)
            if n != 1:
                raise RuntimeError(f"bench_presets COUNTER_PATCHES: {pattern!r} matched {n} times in render.cl")
        (Path(tmp) / "render.cl").write_text(src)
        real, device.CL_DIR = device.CL_DIR, Path(tmp)
        try:
            counting._program(grid.kernel, grid.per_particle_support)
        finally:
            device.CL_DIR = real
    return counting


def profile_reference(r, grid, ps, mats, cam, size, gather, repeat):
    """Where the Reference's time goes on one scene: its counters (samples per ray, reads per
    sample, the interface searches' reads) from one counting render (seed 0), and the cost of
    each part of a sample and of an interface-search read (SampleCost, at the Reference's own
    sample points) and the frame, timed interleaved over ``repeat`` rounds. The frame's shares
    are the counts times those costs; the host's share is the CPU time of the thread that calls
    the render (tiling, launches, reading back: PoCL's worker threads run the kernels); the
    render order's is what the gather's visits and reads cost more when fed the frame's own
    samples in the order the render meets them (RenderOrder) than sorted by cell, times the
    samples; the rest (the march between samples, compositing, the surfaces' shading) is what
    remains of the frame's CPU time."""
    fields = configurations()["REFERENCE"]
    res = counting_renderer(r, grid).render(grid, ps, cam, mats, RenderSettings(samples=1, seed=0, transparent=True,
                                                                                **fields), *size)
    rays = int((res.rgba[..., 3] > 0).sum())
    samples, reads = res.stats["shadow_accesses"], res.stats["particle_accesses"]
    iface_reads, interfaces = float(res.importance.sum()), float(res.probability.sum())
    cost = SampleCost(r, grid, mats, gather)
    order = RenderOrder(r, grid, ps, cam, size, gather)
    host = []

    def run(name, seed):
        if name in SampleCost.KERNELS:
            return cost.time(name)
        if name in RenderOrder.ORDERS:
            return order.time(name)
        t0 = time.thread_time()
        cpu_s = render_once(r, grid, ps, mats, cam, size, fields, seed)[1]
        host.append(time.thread_time() - t0)
        return cpu_s

    for name in SampleCost.KERNELS:
        cost.time(name)                                                  # warm-up
    for name in RenderOrder.ORDERS:
        order.time(name)
    runs = interleaved(("frame", *SampleCost.KERNELS, *RenderOrder.ORDERS), repeat, run)
    cpu = {name: statistics.median(x.value for x in rr) for name, rr in runs.items()}
    per = {name: cpu[name] / gather.n for name in SampleCost.KERNELS}    # CPU s per sample point
    frame = cpu["frame"]
    search = iface_reads * cpu["interface_point"] / max(cost.reads["interface_point"], 1.0)
    sample_s = per["reference_sample"] * samples
    order_factor = cpu["render order"] / cpu["sorted"]
    order_s = max(order_factor - 1.0, 0.0) * per["tight_gather"] * samples
    host_s = statistics.median(host)
    return {"rays": rays, "samples_per_ray": samples / max(rays, 1), "reads_per_sample": reads / max(samples, 1),
            "gather_reads_per_point": gather.reads / gather.n,
            "sample_reads_per_point": cost.reads["reference_sample"] / gather.n,
            "interfaces_per_ray": interfaces / max(rays, 1), "interface_reads_share": iface_reads / max(reads + iface_reads, 1),
            "visit_ns": 1e9 * per["visit_rows"], "read_ns": 1e9 * max(per["tight_gather"] - per["visit_rows"], 0.0),
            "shade_ns": 1e9 * max(per["reference_sample"] - per["tight_gather"], 0.0),
            "sample_ns": 1e9 * per["reference_sample"], "frame_cpu_s": frame,
            "share_visits": per["visit_rows"] * samples / frame,
            "share_reads": max(per["tight_gather"] - per["visit_rows"], 0.0) * samples / frame,
            "share_shading": max(per["reference_sample"] - per["tight_gather"], 0.0) * samples / frame,
            "share_search": search / frame, "order_factor": order_factor, "share_order": order_s / frame,
            "share_host": host_s / frame, "share_rest": max(frame - sample_s - search - order_s - host_s, 0.0) / frame}


class RenderOrder:
    """The tight gather over the frame's own primary samples in the cells the renderer samples
    (every ray's, of whole 8 x 8 pixel groups drawn at random up to ``max_points``), once in the
    order the render meets them (group by group, pixel by pixel within a group, each ray front
    to back) and once sorted by cell as TightGather's: ``time(order)`` gives one launch's CPU
    seconds. Their ratio is what the render's order costs the visits and reads."""

    ORDERS = ("render order", "sorted")

    def __init__(self, r, grid, ps, cam, size, gather, step=0.5, max_points=1_000_000, seed=1):
        import pyopencl as cl
        from kernels.constants import CELL_NEAR
        from kernels.device import upload_points
        w, h = size
        o, d, t0, t1, _ = camera_rays(cam, w, h, Region.full(w, h), np.linalg.inv(ps.local_to_world))
        t0, t1 = clip_box(o, d, grid.box_lo[:3].astype(np.float64), grid.box_hi[:3].astype(np.float64), t0, t1)
        rng = np.random.default_rng(seed)
        dt = step * grid.support / np.linalg.norm(d, axis=1)
        jitter = rng.uniform(0, 1, len(o))
        steps = np.maximum(np.ceil((t1 - t0) / dt - jitter), 0).astype(np.int64)
        px = np.arange(len(o))
        group = (px // w // 8) * (-(-w // 8)) + px % w // 8
        by_group = np.argsort(group, kind="stable")             # pixel order within each group
        bounds = np.searchsorted(group[by_group], np.arange(group.max() + 2))
        flags = grid.download()["cell_flags"]
        dims = grid.dims[:3].astype(np.int64)
        chunks, total = [], 0
        for g in rng.permutation(group.max() + 1):               # whole groups until enough points
            rays = by_group[bounds[g]:bounds[g + 1]]
            ray = np.repeat(rays, steps[rays])
            if len(ray) == 0:
                continue
            k = np.arange(len(ray)) - np.repeat(np.cumsum(steps[rays]) - steps[rays], steps[rays])
            pts = o[ray] + (t0[ray] + (k + jitter[ray]) * dt[ray])[:, None] * d[ray]
            c = np.floor((pts - grid.origin[:3]) / grid.origin[3]).astype(np.int64)
            inside = np.all((c >= 0) & (c < dims), axis=1)
            cell = np.where(inside, (c[:, 2] * dims[1] + c[:, 1]) * dims[0] + c[:, 0], 0)
            near = inside & ((flags[cell] & CELL_NEAR) != 0)
            chunks.append((pts[near], cell[near]))
            total += int(near.sum())
            if total >= max_points:
                break
        pts, cell = np.concatenate([p for p, _ in chunks]), np.concatenate([c for _, c in chunks])
        self.n, self.gather = len(pts), gather
        self.points = {"render order": upload_points(r.device, pts),
                       "sorted": upload_points(r.device, pts[np.argsort(cell, kind="stable")])}
        self.out = cl.Buffer(r.device.context, cl.mem_flags.WRITE_ONLY, 16 * max(self.n, 1))

    def time(self, name) -> float:
        from kernels.bindings import launch
        g = self.gather
        c0 = time.process_time()
        launch(g.kernel, g.queue, (self.n,), None, **g.grid.particle_values(), points=self.points[name],
               n=np.uint32(self.n), out=self.out)
        g.queue.finish()
        return time.process_time() - c0


def reference_sample_points(grid, ps, cam, size, step, n_points, rng):
    """(n_points, 3) local points drawn uniformly from the primary samples of the frame's rays
    (see TightGather)."""
    w, h = size
    o, d, t0, t1, _ = camera_rays(cam, w, h, Region.full(w, h), np.linalg.inv(ps.local_to_world))
    t0, t1 = clip_box(o, d, grid.box_lo[:3].astype(np.float64), grid.box_hi[:3].astype(np.float64), t0, t1)
    dt = step * grid.support / np.linalg.norm(d, axis=1)
    jitter = rng.uniform(0, 1, len(o))
    steps = np.maximum(np.ceil((t1 - t0) / dt - jitter), 0).astype(np.int64)    # samples of each ray
    ray = rng.choice(len(o), n_points, p=steps / steps.sum())
    k = np.floor(rng.uniform(0, 1, n_points) * steps[ray])
    t = t0[ray] + (k + jitter[ray]) * dt[ray]
    return o[ray] + t[:, None] * d[ray]


def plot_fronts(all_rows, title):
    """presets_pareto.png: per scene, CPU time against RMSE of every configuration (the paper's
    Figures 7 and 8 as time / error), the presets marked, the Pareto front of the issue's
    alternatives (presets, uniform sampling, the Reference's steps) and of all rows drawn."""
    plt = pyplot()
    if plt is None:
        return
    import matplotlib.ticker
    scenes = list(dict.fromkeys(x["scene"] for x in all_rows))
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.6 * len(scenes), 4.8), squeeze=False)
    for ax, scene in zip(axes[0], scenes):
        rows = [x for x in all_rows if x["scene"] == scene]
        issue = [x for x in rows if x["config"] in PRESETS or x["config"].startswith(("uniform", "reference step"))]
        for subset, style, label in ((rows, "k:", "front of all rows"), (issue, "r-", "front of the issue's alternatives")):
            on_front = pareto(subset)
            front = sorted((x for x in subset if x["config"] in on_front), key=lambda x: x["cpu_s"])
            ax.step([x["cpu_s"] for x in front], [x["rmse"] for x in front], style, where="post", lw=1, label=label)
        for x in rows:
            preset = x["config"] in PRESETS
            ax.scatter(x["cpu_s"], x["rmse"], s=40 if preset else 16, c="r" if preset else "C0", zorder=3)
            ax.annotate(x["config"], (x["cpu_s"], x["rmse"]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set(xscale="log", xlabel="CPU seconds per frame (one pass)", ylabel="RMSE (8-bit, covered pixels)",
               title=f"{scene}: {rows[0]['particles']:,} particles")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1, 2, 5)))
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, "presets_pareto.png", dpi=100)


def jensen_gap(r, seeds=16):
    """Uniform lattice block (free surfaces all round, bulk inside), absorbing only, camera through
    it: per preset's particle selection, the measured mean brightening of the rendered
    transmittance against the Reference (same seeds, same step) and the predicted Jensen gap
    T Var(tau) / 2 from the spread of the sampled optical depths."""
    s = 0.05
    g = np.stack(np.meshgrid(*[np.arange(20)] * 3, indexing="ij"), -1).reshape(-1, 3) * s
    ps = make_particle_set(g - g.mean(axis=0), 2.5 * s)
    grid = r.prepare(ps)
    mats = [PhaseMaterial(emission=0.0, absorption=1.5 * s ** 3)]
    cam = Camera.look_at((0.1, 0.05, 3), (0.1, 0.05, 0), up=(0, 1, 0), orthographic=True, ortho_scale=1.2)

    def transmittance(fields):
        return np.array([1 - r.render(grid, ps, cam, mats, RenderSettings(transparent=True, seed=k, **fields),
                                      24, 24).rgba[..., 3] for k in range(seeds)], np.float64)
    ref = transmittance({})
    covered = ref.mean(axis=0) < 0.95
    rows = []
    for name in ("FAST", "QUALITY"):
        t = transmittance({k: PRESETS[name][k] for k in ("p_min", "p_max", "row_stride")})
        dtau = -np.log(np.maximum(t, 1e-6)) + np.log(np.maximum(ref, 1e-6))
        per_seed = (t - ref)[:, covered].mean(axis=1)
        rows.append((name, per_seed.mean(), per_seed.std(ddof=1) / np.sqrt(seeds),
                     float(np.mean((ref * dtau.var(axis=0, ddof=1) / 2)[:, covered])), dtau[:, covered].mean()))
    return rows


def print_profiles(profiles):
    """The Reference's time on every scene side by side (profile_reference)."""
    if not profiles:
        return
    print("\n=== Where the Reference's time goes (one pass; counters of seed 0, CPU-time medians of interleaved "
          "rounds) ===")
    rows = [("particles", "particles", "{:,}"), ("rays through data", "rays", "{:,}"),
            ("samples per ray", "samples_per_ray", "{:.1f}"), ("reads per sample", "reads_per_sample", "{:.1f}"),
            ("interfaces per ray", "interfaces_per_ray", "{:.2f}"),
            ("interface + surface reads", "interface_reads_share", "{:.0%}"),
            ("ns per sample: cell visits", "visit_ns", "{:.0f}"), ("  + reads", "read_ns", "{:.0f}"),
            ("  + phases, shading", "shade_ns", "{:.0f}"), ("  = whole sample", "sample_ns", "{:.0f}"),
            ("frame CPU s", "frame_cpu_s", "{:.2f}"), ("frame: cell visits", "share_visits", "{:.0%}"),
            ("frame: reads", "share_reads", "{:.0%}"), ("frame: phases, shading", "share_shading", "{:.0%}"),
            ("frame: interface search", "share_search", "{:.0%}"),
            ("frame: render order", "share_order", "{:.0%}"),
            ("frame: host thread", "share_host", "{:.0%}"),
            ("frame: rest (march, surfaces...)", "share_rest", "{:.0%}"),
            ("gather render order / sorted", "order_factor", "{:.2f}"),
            ("gather reads per point", "gather_reads_per_point", "{:.1f}"),
            ("Reference M reads / cpu-s", "reference_reads_per_cpu_s", "{:.1f}", 1e-6),
            ("tight gather M reads / cpu-s", "gather_reads_per_cpu_s", "{:.1f}", 1e-6),
            ("Reference / tight gather", "reference_over_gather", "{:.0%}")]
    print(f"{'':>30} " + " ".join(f"{p['scene']:>10}" for p in profiles))
    for label, key, fmt, *scale in rows:
        print(f"{label:>30} " + " ".join(f"{fmt.format(p[key] * (scale[0] if scale else 1)):>10}" for p in profiles))
    print("(samples: SPH evaluations of the primary march; rays: pixels with alpha > 0; ns per sample at the "
          "Reference's own sample points (benchmarks/sample_cost.cl); the frame's shares: samples x those costs, "
          "the interface search = its reads x the cost of a read of an interface point there, the render order = "
          "the gather's extra cost in the render's order over sorted, the host = the calling thread's CPU time, "
          "the rest the remainder: the march between samples, compositing, surface shading)")


def scene_builders(args) -> list:
    """(name, builder(scale)) of the scenes to measure: --scenes (all when neither they nor --file
    are given), then each --file frame (named after its first file, made unique)."""
    scenes = args.scenes if args.scenes is not None else ([] if args.file else list(SCENES))
    out = [(name, SCENES[name]) for name in scenes]
    for name, paths in named_frames(args.file, taken=scenes).items():
        out.append((name, lambda scale, paths=paths: frame_scene(paths, scale)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--gather-rounds", type=int, default=9,
                    help="Reference renders bracketed by tight-gather launches, for the reads-per-second ratio")
    ap.add_argument("--profile-rounds", type=int, default=5,
                    help="interleaved rounds of the Reference's time split (frames and per-sample kernels)")
    ap.add_argument("--scenes", nargs="+", choices=list(SCENES), help="default: all, none when --file is given")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--file", nargs="+", action="append", default=[], metavar="PATH",
                    help="a frame of your own: its particle files (a phase per file); repeat for more")
    args = ap.parse_args(argv)
    if min(args.repeat, args.gather_rounds, args.profile_rounds) < 1:
        ap.error("--repeat, --gather-rounds and --profile-rounds must be at least 1")
    try:
        builders = scene_builders(args)
    except ValueError as exc:
        ap.error(str(exc))
    r = Renderer()
    print(f"device: {r.device.label}; code {code_state()}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"load before: {load_average()}")
    print(f"presets: {PRESETS}")
    all_rows, profiles = [], []
    for name, make in builders:
        ps, mats, cam, size = make(args.scale)
        grid = r.prepare(ps)
        defines = r.program_defines(grid.kernel, grid.per_particle_support)
        warm = r.prepare(make_particle_set(lattice((0, 0, 0), (0.3, 0.3, 0.3), 0.05, None), 0.125))
        build_interior_cache(warm, defines)      # the driver compiles at the first launch: not the build's time
        warm.release()
        grids, cache_cpus, cache_mss = {CACHE_CELLS: grid}, {}, {}
        for cells in sorted({spacing(f) for f in configurations().values()}):
            g = grids.setdefault(cells, r.prepare(ps))
            c0 = time.process_time()
            build_interior_cache(g, defines, cells)
            cache_cpus[cells], cache_mss[cells] = time.process_time() - c0, g.timings_ms["interior_cache"]
        rows = measure_configurations(r, grids, ps, mats, cam, size, args.repeat)
        for cells, g in grids.items():
            if g is not grid:
                g.release()
        ref = next(x for x in rows if x["config"] == "REFERENCE")
        gather = TightGather(r, grid, ps, cam, size)
        gather.time()                                                  # warm-up
        rounds = gather_rounds(r, grid, ps, mats, cam, size, gather, args.gather_rounds)
        ratio, ref_rate, reads_per_s = (statistics.median(x[i] for x in rounds) for i in range(3))
        inside = gather.inside / gather.reads
        prof = profile_reference(r, grid, ps, mats, cam, size, gather, args.profile_rounds)
        profiles.append({"scene": name, "particles": ps.count, "reference_over_gather": ratio,
                         "reference_reads_per_cpu_s": ref_rate, "gather_reads_per_cpu_s": reads_per_s, **prof})
        cache_ms = cache_mss[CACHE_CELLS]
        builds = ", ".join(f"every {c} cells {cache_mss[c]:.0f} ms ({cache_cpus[c]:.2f} cpu s)" for c in sorted(cache_mss))
        print(f"\n=== {name}: {ps.count:,} particles, {size[0]}x{size[1]}, support {grid.support:.4g}, "
              f"preprocessing {sum(grid.timings_ms.values()) - cache_ms:.0f} ms + interior cache {builds}, "
              f"once per frame ===")
        print(f"{'configuration':>26} {'cpu s':>7} {'wall s':>7} {'Macc':>8} {'traced':>7} {'RMSE':>6} {'speedup':>8}"
              f" {'wall':>7}  Pareto  speedup with the cache's build in one pass")
        ref_cpu = ref["cpu_s"]
        for x in rows:
            fields = configurations()[x["config"]]
            cached = fields.get("interior_cache", False)
            x["speedup_with_cache_build"] = (ref_cpu / (x["cpu_s"] + cache_cpus[spacing(fields)]) if cached
                                             else x["speedup"])
            mark = '*' if x['pareto'] else (' ' if cached else '')
            with_build = f"       {x['speedup_with_cache_build']:.2f}x" if cached else ""
            print(f"{x['config']:>26} {x['cpu_s']:>7.2f} {x['wall_s']:>7.2f} {x['macc']:>8.1f} {x['traced']:>7.0%} "
                  f"{x['rmse']:>6.2f} {x['speedup']:>7.2f}x {x['wall_speedup']:>6.2f}x  {mark}{with_build}")
        print(f"Reference reads {ref_rate / 1e6:.1f} M/cpu-s, tight gather {reads_per_s / 1e6:.1f} M/cpu-s at "
              f"{gather.n:,} of the Reference's sample points ({gather.n_without_reads:,} of them reading no particle; "
              f"medians of {len(rounds)} bracketed rounds); "
              f"Reference / gather in each round {' '.join(f'{x[0]:.0%}' for x in rounds)}, median {ratio:.0%} "
              f"(other processes meanwhile: {' '.join(f'{x[3]:.2f}' for x in rounds)} cores); "
              f"reads inside the support {inside:.0%}")
        print_profiles(profiles[-1:])
        for x in rows:
            cells = spacing(configurations()[x["config"]])
            x.update(scene=name, particles=ps.count, tight_reads_per_cpu_s=reads_per_s, inside_share=inside,
                     reference_over_gather=ratio, cache_cells=cells, cache_build_ms=cache_mss[cells],
                     cache_build_cpu_s=cache_cpus[cells])
        all_rows += rows
        grid = None
    print_profiles(profiles)
    print("\n=== Jensen gap: uniform lattice block, transmittance against the Reference (same seeds and step) ===")
    print(f"{'selection':>10} {'measured E[T]-T':>16} {'+-SE':>8} {'predicted T Var(tau)/2':>23} {'mean tau error':>15}")
    for name, measured, se, predicted, dtau in jensen_gap(r):
        print(f"{name:>10} {measured:>16.5f} {se:>8.5f} {predicted:>23.5f} {dtau:>15.5f}")
    print(f"load after: {load_average()}")
    write_csv("presets.csv", all_rows)
    write_csv("presets_profile.csv", profiles)
    plot_fronts(all_rows, f"bench_presets.py, code {code_state()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}\n"
                          f"{r.device.label}")


if __name__ == "__main__":
    main()
