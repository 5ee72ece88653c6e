"""Time to a clean frame, as a user waits for it (issue 27, goal 2): RMSE over passes and CPU
seconds of whole F12 frames (`bpy.ops.render.render`) against a converged render, for Reference,
Quality and Fast, each also with the add-on's Denoise compositing.

    .venv313/bin/python benchmarks/bench_clean.py [--scenes obstacle demo] [--resolution 640 360]
        [--passes 16] [--reference-passes 32] [--denoise-passes 1 2 4 8 16] [--truth-passes 64]
        [--file PATH [PATH ...]] [--depth-of-field FSTOP] [--area-lamp SIZE] [--independent-passes]

Scenes, made as a user makes them (the add-on enabled as tests/blender/conftest.py does it):

  obstacle  the public SPlisHSPlasH frame (benchmarks/scenes.PUBLIC_SET, its 115,128 fluid
            particles): File > Import > SPH Particles with every default
            (bpy.ops.sph.import_particles: support, density scale, Y up, the importer's look,
            Set Up Scene's camera and sun)
  demo      bpy.ops.sph.add_demo_dataset(count=1,000,000): its own camera, sun and looks
  dambreak  benchmarks/scenes.py's synthetic dam break (two fluids in a tank of wall particles,
            support 2 spacings, 230k particles at --synthetic-scale 1), and
  wendland  its Wendland column (support 3.5 spacings, a speed attribute): each written to an
            .npz (positions, phase, speed, support_radius) and imported with every default as
            the public set is (the importer's looks, Set Up Scene's camera and sun)
  --file    your own solver output: the particle files of one frame (a solver's fluids: one
            file each), imported as the public set is, with every default (tools/solver_frame.py:
            their series, a phase per series, the solver's meshes), the scene at their frame.
            Named after the first file. Given alone, only these are measured (with --scenes,
            those too); --file again for another scene.

Film: the resolution given, Blender's default Filter Size (1.5 px), transparent (the image
error's covered pixels). Every frame is cold as a user's first F12 after an import: the kept
grid is released before it (the export, grid, importance and interior cache are paid), after
one untimed warm-up frame of each kernel variant (compilation, first run only).

- The converged render ("truth"): Reference, --truth-passes passes, seed 1000.
- Reference, Quality, Fast: one F12 each with --passes (Reference --reference-passes) passes,
  seed 0; the image the engine shows after every pass is taken with the process CPU time since
  the F12 began (time.process_time, which counts PoCL's and Blender's threads): the curve is
  what a user sees, pass after pass, and when.
- + Denoise: the compositor runs at the end of a frame, so one F12 per --denoise-passes count,
  the composited image written as a float EXR and read back.
- + 1 sample: each preset's one-sample F12 (Samples 1), seed 0: for Fast and Quality the one
  render whose first pass samples the screen adaptively (an F12 of several samples traces
  every pixel), a point of its own beside the curves; the Reference's soonest clean image is
  the sooner of its two.
- , detail off (--detail-off): Reference, Quality and Fast as above with Detail Samples 1 (the
  passes in their plain order, kernels/adaptive.py): what detail first gains, printed beside
  the rest and left out of "best".

RMSE: kernels/image_error.py (8-bit, covered pixels of the truth) through benchmarks/harness.py.
Clean: RMSE <= 3. Per configuration the first measured point at or below it (passes, CPU s);
"best x" is the Reference's CPU seconds to clean over the best other configuration's (a lower
bound where the Reference does not get clean). Also the RMSE of one-sample F12s of Fast and
Quality against the Reference's of the same seed (goal 4: <= 8 / <= 3).

Writes benchmarks/out/clean_curves.csv (one row per point), benchmarks/out/clean_summary.csv and
benchmarks/out/clean_<scene>.png (RMSE over passes and over CPU seconds, log-log, as the paper's
Figure 8); with --independent-passes (render.cl's INDEPENDENT_PASSES build: each pass's filter
offset, march jitter, lens and Area lamp points drawn independently, truth included)
the same with "_independent" in the names; with --depth-of-field FSTOP (the camera's Depth of
Field on, focused on the middle of the particles' box) with "_dof"; with --area-lamp SIZE (the
Sun replaced by a square Area lamp giving the box's middle the same irradiance) with "_area".
The load (uptime, and the cores other processes used during each frame) and the commit are
printed and stamped into the CSVs.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
sys.path.insert(0, str(ROOT / "benchmarks"))
import blender_session  # noqa: E402
from harness import (covered_rmse, header, load_average, pyplot, save_figure,  # noqa: E402,I001
                     with_foreign_load, write_csv)
from scenes import PUBLIC_FLUID, PUBLIC_SET, dambreak_scene, wendland_scene  # noqa: E402
from solver_frame import import_frame, named_frames  # noqa: E402

blender_session.prepare_user_resources()                 # before bpy
import bpy  # noqa: E402

CLEAN = 3.0
TRUTH_SEED = 1000
PRESETS = ("REFERENCE", "QUALITY", "FAST")


def addon_module(name):
    return sys.modules[f"{blender_session.ADDON}.{name}"]


def new_scene():
    bpy.ops.wm.read_homefile(use_empty=True)
    if blender_session.ADDON not in bpy.context.preferences.addons:
        blender_session.enable_extension()
    return bpy.context.scene


def obstacle_scene():
    scene = new_scene()
    path = str(PUBLIC_SET / PUBLIC_FLUID)
    if bpy.ops.sph.import_particles(filepath=path) != {"FINISHED"}:
        raise RuntimeError(f"{path}: the import failed")
    return scene


def file_scene(paths):
    scene = new_scene()
    import_frame(paths)
    return scene


def demo_scene():
    scene = new_scene()
    bpy.ops.sph.add_demo_dataset(count=1_000_000)
    return scene


def synthetic_scene(make, name, scale, tmp):
    """A synthetic scene of benchmarks/scenes.py as a solver's file: its particles, phases
    and attribute in an .npz beside the support radius, imported as the public set is."""
    scene = new_scene()
    particles = make(scale)[0]
    path = Path(tmp) / f"{name}.npz"
    np.savez(path, positions=particles.positions.astype(np.float32),
             phase=particles.phase_slot.astype(np.int32), speed=particles.attr_value.astype(np.float32),
             support_radius=np.float64(particles.support_radius))
    if bpy.ops.sph.import_particles(filepath=str(path)) != {"FINISHED"}:
        raise RuntimeError(f"{path}: the import failed")
    return scene


SCENES = {"obstacle": lambda args, tmp: obstacle_scene(),
          "demo": lambda args, tmp: demo_scene(),
          "dambreak": lambda args, tmp: synthetic_scene(dambreak_scene, "dambreak", args.synthetic_scale, tmp),
          "wendland": lambda args, tmp: synthetic_scene(wendland_scene, "wendland", args.synthetic_scale, tmp)}


class Frames:
    """F12 frames of one scene: the image after every pass, with the CPU time since the F12
    began, and the result the engine writes. The engine shows its image in progress only every
    DISPLAY_INTERVAL_S (render_engine/final.py), so the bench makes each pass's image itself,
    by wrapping ProgressiveRender.step, and takes the CPU time that costs (and its copy of the
    result) off the frame's clock: the points are what the frame cost up to that pass (nothing
    in the add-on changes)."""

    def __init__(self, scene, width, height, tmp):
        self.scene, self.tmp = scene, tmp
        r = scene.render
        r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
        r.film_transparent = True
        settings = r.image_settings
        if hasattr(settings, "media_type"):
            settings.media_type = "IMAGE"
        settings.file_format, settings.color_depth = "OPEN_EXR", "32"
        self.final = addon_module("render_engine.final")
        write = self.final.FinalRender._write
        job_class = addon_module("kernels.renderer").ProgressiveRender
        step = job_class.step
        self.shots, self.written, self.c0, self.own = [], None, 0.0, 0.0
        self.detail_default = scene.sph.detail_samples
        frames = self

        def off_the_clock(c):                    # the bench's own work since process time c
            dc = time.process_time() - c
            frames.c0 += dc
            frames.own += dc

        def keep(engine_frame, rgba, extra):     # the last one written is the result
            c = time.process_time()
            frames.written = (c - frames.c0, np.array(rgba, np.float32, copy=True))
            off_the_clock(c)
            return write(engine_frame, rgba, extra)

        def each_pass(job, *args, **kwargs):
            before = job.passes_done
            out = step(job, *args, **kwargs)
            if job.passes_done > before and not job.done:
                c = time.process_time()
                frames.shots.append((c - frames.c0, job.image()))
                off_the_clock(c)
            return out
        self.final.FinalRender._write = keep
        job_class.step = each_pass

    def set_denoise(self, denoise: bool):
        if denoise:
            addon_module("operators.compositing").add_denoise_compositing(self.scene, bpy.context.view_layer)
        else:
            bpy.context.view_layer.sph.denoising_store_passes = False
            self.scene.render.use_compositing = False

    def render(self, preset, samples, seed, denoise=False, adaptive=None, detail=None):
        """One cold F12: {shots: [(cpu s, rgba)] per pass, image: the written EXR, cpu, wall,
        foreign cores}. adaptive: (Noise Threshold, Min Samples) of adaptive sampling, None: off;
        detail: Detail Samples (None: the add-on's default)."""
        sc = self.scene
        sc.sph.preset, sc.sph.samples, sc.sph.seed = preset, samples, seed
        sc.sph.detail_samples = self.detail_default if detail is None else detail
        sc.sph.use_adaptive_sampling = adaptive is not None
        if adaptive is not None:
            sc.sph.adaptive_threshold, sc.sph.adaptive_min_samples = adaptive
        self.set_denoise(denoise)
        self.final.final_grids.release()               # a cold frame: export, grid, cache paid
        path = f"{self.tmp}/frame.exr"
        sc.render.filepath = path
        self.shots, self.written, self.own = [], None, 0.0

        def f12():
            self.c0 = time.process_time()
            bpy.ops.render.render(write_still=True)
        _, foreign, cpu, wall = with_foreign_load(f12)
        self.shots.append(self.written)
        cpu -= self.own                                # the frame's, without the bench's images
        stats = dict(addon_module("render_engine.final").last_render_stats)
        if stats.get("passes_done") != samples and adaptive is None:
            raise RuntimeError(f"{preset} x{samples}: {stats.get('passes_done')} passes done")
        img = bpy.data.images.load(path)
        try:
            px = np.empty(img.size[0] * img.size[1] * 4, np.float32)
            img.pixels.foreach_get(px)
            image = px.reshape(img.size[1], img.size[0], 4)
        finally:
            bpy.data.images.remove(img)
        return {"shots": self.shots, "image": image, "cpu": cpu, "wall": wall, "foreign": foreign,
                "accesses": stats.get("particle_accesses", 0), "stats": stats}


# the configurations that are the Reference (the baseline of "x sooner")
REFERENCE_CONFIGS = ("Reference", "Reference + 1 sample")
# the label's end of a configuration with detail first off (Detail Samples 1): what the
# setting gains, beside the rest, not a candidate for the soonest clean frame
DETAIL_OFF = ", detail off"


def focus_on_particles(scene, fstop, resolution) -> str:
    """Turn the scene camera's Depth of Field on at ``fstop``, focused at the depth along the
    view of the middle of the particles' box; says how wide the blur gets (pixels of radius
    at the box's nearest and farthest depths)."""
    from mathutils import Vector
    cam = scene.camera
    points = particle_box(scene)
    view = cam.matrix_world.to_3x3().normalized() @ Vector((0.0, 0.0, -1.0))
    depths = [(p - cam.matrix_world.translation).dot(view) for p in points]
    dof = cam.data.dof
    dof.use_dof, dof.aperture_fstop, dof.focus_distance = True, fstop, 0.5 * (min(depths) + max(depths))
    camera = addon_module("render_engine.scene_export").export_camera(scene, cam)
    near, far = max(min(depths), cam.data.clip_start), max(depths)
    blur = camera.blur_pixels(near, far, *resolution)
    return (f"depth of field F/{fstop:g} (aperture radius {camera.lens.radius:.3g}) focused at "
            f"{dof.focus_distance:.3g}, "
            f"depths {near:.3g}-{far:.3g}: blur radius up to {blur:.1f} px")


def particle_box(scene):
    """The world corners of the particle objects' bounding boxes."""
    from mathutils import Vector
    bpy.context.view_layer.update()
    return [o.matrix_world @ Vector(c) for o in scene.objects if o.type == "MESH" and o.sph.is_particles
            for c in o.bound_box]


def sun_to_area_lamp(scene, size) -> str:
    """Replace the scene's Sun by a square Area lamp ``size`` x the particles' box diagonal
    wide, as far from the box's middle toward the sun, facing the middle, whose irradiance
    there, Power / (pi distance^2) (radiance Power / (pi area), Blender's), is the Sun's."""
    import math
    from mathutils import Vector
    sun = next(o for o in scene.objects if o.type == "LIGHT" and o.data.type == "SUN")
    points = particle_box(scene)
    middle = sum(points, Vector()) / len(points)
    diagonal = max((p - q).length for p in points for q in points)
    toward = -(sun.matrix_world.to_3x3() @ Vector((0.0, 0.0, -1.0))).normalized()
    distance = size * diagonal
    lamp = bpy.data.objects.new("area", bpy.data.lights.new("area", "AREA"))
    lamp.location = middle + distance * toward
    lamp.rotation_euler = (-toward).to_track_quat("-Z", "Y").to_euler()
    lamp.data.size, lamp.data.energy = size * diagonal, math.pi * distance ** 2 * sun.data.energy
    lamp.data.color = sun.data.color
    scene.collection.objects.link(lamp)
    bpy.data.objects.remove(sun)
    return f"an Area lamp {lamp.data.size:.3g} wide {distance:.3g} from the middle, {lamp.data.energy:.3g} W"


def first_clean(points):
    """(passes, cpu s) of the first point at or below CLEAN, else None."""
    return next(((n, c) for n, c, e in points if e <= CLEAN), None)


def measure_scene(name, args, tmp):
    scene = SCENES[name](args, tmp) if name in SCENES else file_scene(args.files[name])
    count = sum(len(o.data.vertices) for o in scene.objects if o.type == "MESH" and o.sph.is_particles)
    frames = Frames(scene, *args.resolution, tmp)
    lens = f", {focus_on_particles(scene, args.depth_of_field, args.resolution)}" if args.depth_of_field else ""
    lamp = f", {sun_to_area_lamp(scene, args.area_lamp)}" if args.area_lamp else ""
    print(f"\n=== {name}: {count:,} particles, {args.resolution[0]}x{args.resolution[1]}, filter size "
          f"{scene.render.filter_size:g} px{lens}{lamp}; {load_average()}", flush=True)
    for denoise in (False, True):                      # warm-up: both kernel variants compiled
        frames.render("FAST", 1, 99, denoise)
    t = time.perf_counter()
    truth_run = frames.render("REFERENCE", args.truth_passes, TRUTH_SEED)
    truth = truth_run["image"]
    # the engine's rgba and the written EXR are the same pixels (orientation, no view transform)
    exr_vs_engine = float(np.abs(truth_run["shots"][-1][1] - truth).max())
    if exr_vs_engine > 1e-5:
        raise RuntimeError(f"the EXR differs from the engine's image by {exr_vs_engine}")
    print(f"  truth: Reference x{args.truth_passes}, {truth_run['cpu']:.1f} CPU s, {truth_run['wall']:.1f} s "
          f"wall ({time.perf_counter() - t:.0f} s), covered pixels {(truth[..., 3] > 0.01).mean():.1%}", flush=True)
    rows, curves = [], {}
    progressive = [(p.title(), p, None, None) for p in PRESETS]
    if args.adaptive:
        progressive += [(p.title() + " + Adaptive", p, (args.adaptive[0], int(args.adaptive[1])), None)
                        for p in PRESETS]
    if args.detail_off:
        progressive += [(p.title() + DETAIL_OFF, p, None, 1) for p in PRESETS]
    for label, preset, adaptive, detail in progressive:
        n = args.reference_passes if preset == "REFERENCE" else args.passes
        run = frames.render(preset, n, 0, adaptive=adaptive, detail=detail)
        # one image per pass: in progress, then the result
        shots = run["shots"]
        pts = [(i + 1, c, covered_rmse(img, truth)) for i, (c, img) in enumerate(shots)]
        curves[label] = pts
        for p, c, e in pts:
            rows.append({"scene": name, "config": label, "preset": preset, "denoise": False,
                         "adaptive": "" if adaptive is None else f"{adaptive[0]:g}/{adaptive[1]}", "passes": p,
                         "cpu_s": c, "rmse": e, "frame_cpu_s": run["cpu"], "frame_wall_s": run["wall"],
                         "foreign_cores": run["foreign"], "reads_per_pass": run["accesses"] / n})
        print(f"  {label:<18} x{n}: frame {run['cpu']:.1f} CPU s, {run['wall']:.1f} s wall, other processes "
              f"{run['foreign']:.2f} cores, {run['accesses'] / n / 1e6:.1f} M particle reads per pass; "
              f"first pass at {shots[0][0]:.2f} CPU s ({run['stats'].get('detail_pixels', 0):,} pixels with "
              f"their detail samples in it); RMSE " + " ".join(f"{p}:{e:.2f}" for p, _, e in pts
                                                               if p & (p - 1) == 0), flush=True)
    for preset in PRESETS if args.denoise_passes else ():
        label = preset.title() + " + Denoise"
        pts = []
        for n in args.denoise_passes:
            run = frames.render(preset, n, 0, denoise=True)
            e = covered_rmse(run["image"], truth)
            pts.append((n, run["cpu"], e))
            rows.append({"scene": name, "config": label, "preset": preset, "denoise": True, "passes": n,
                         "cpu_s": run["cpu"], "rmse": e, "frame_cpu_s": run["cpu"], "frame_wall_s": run["wall"],
                         "foreign_cores": run["foreign"]})
        curves[label] = pts
        print(f"  {label:<18}: " + " ".join(f"{n}:{e:.2f} ({c:.1f} s)" for n, c, e in pts), flush=True)
    # one-sample F12s, with the presets' screen sampling (which an F12 of several samples does
    # not use): goal 4's one pass against the Reference's of the same seed, and each preset's
    # own point against the truth (a user's F12 at Samples 1: clean or not; the Reference's
    # too, which may come sooner than the first pass of its F12 of several)
    one = {p: frames.render(p, 1, 0) for p in PRESETS}
    same_seed = {p: covered_rmse(one[p]["image"], one["REFERENCE"]["image"]) for p in ("QUALITY", "FAST")}
    for preset in PRESETS:
        run = one[preset]
        label = preset.title() + " + 1 sample"
        e = covered_rmse(run["image"], truth)
        curves[label] = [(1, run["cpu"], e)]
        rows.append({"scene": name, "config": label, "preset": preset, "denoise": False, "passes": 1,
                     "cpu_s": run["cpu"], "rmse": e, "frame_cpu_s": run["cpu"], "frame_wall_s": run["wall"],
                     "foreign_cores": run["foreign"], "reads_per_pass": run["accesses"]})
        print(f"  {label:<18}: {run['cpu']:.2f} CPU s, RMSE {e:.2f} ({run['stats'].get('pixels_traced', 0):,} "
              "pixels traced)", flush=True)
    for r in rows:
        r.update(particles=count, width=args.resolution[0], height=args.resolution[1],
                 independent_passes=args.independent_passes, depth_of_field=args.depth_of_field or 0.0,
                 area_lamp=args.area_lamp or 0.0,
                 truth_passes=args.truth_passes, truth_cpu_s=truth_run["cpu"])
    return rows, curves, same_seed, count


def summarise(name, curves, same_seed, count, args):
    clean = {label: first_clean(pts) for label, pts in curves.items()}
    # the Reference's soonest clean image: of its F12 of several passes or of its one-sample F12
    refs = [clean[k] for k in REFERENCE_CONFIGS if clean.get(k) is not None]
    ref = min(refs, key=lambda c: c[1]) if refs else None
    ref_cpu = ref[1] if ref else curves["Reference"][-1][1]
    others = {k: v for k, v in clean.items() if k not in REFERENCE_CONFIGS and v is not None
              and not k.endswith(DETAIL_OFF)}
    best = min(others, key=lambda k: others[k][1]) if others else None
    ratio = ref_cpu / others[best][1] if best else float("nan")
    lines = [f"{name}: {count:,} particles, {args.resolution[0]}x{args.resolution[1]}, filter 1.5 px, "
             f"truth Reference x{args.truth_passes} seed {TRUTH_SEED}",
             f"{'configuration':<20} {'RMSE@1':>7} {'@4':>6} {'@16':>6} {'last':>6} {'clean at':>18}"]
    summary = []
    for label, pts in curves.items():
        at = {p: e for p, _, e in pts}
        c = clean[label]
        cell = f"{c[0]} passes {c[1]:.1f} s" if c else f"not in {pts[-1][0]} ({pts[-1][1]:.1f} s)"
        lines.append(f"{label:<20} {at.get(1, np.nan):>7.2f} {at.get(4, np.nan):>6.2f} {at.get(16, np.nan):>6.2f} "
                     f"{pts[-1][2]:>6.2f} {cell:>18}")
        summary.append({"scene": name, "config": label, "clean_passes": c[0] if c else "",
                        "clean_cpu_s": c[1] if c else "", "last_passes": pts[-1][0], "last_rmse": pts[-1][2],
                        "rmse_1": at.get(1, ""), "rmse_4": at.get(4, ""), "rmse_16": at.get(16, "")})
    bound = "" if ref else " (at least: the Reference is not clean)"
    lines.append(f"best: {best} {'%.1fx' % ratio if best else 'none clean'} sooner (CPU) than the Reference{bound}; "
                 f"Reference clean within 16 passes: {bool(ref and ref[0] <= 16)}")
    for label in (k for k in curves if k.endswith(DETAIL_OFF)):
        plain = label.removesuffix(DETAIL_OFF)
        on, off = clean.get(plain), clean[label]
        if on and off:
            lines.append(f"detail first: {plain} clean at {on[0]} passes {on[1]:.2f} s, "
                         f"off {off[0]} passes {off[1]:.2f} s: {off[1] / on[1]:.2f}x sooner")
    lines.append(f"one pass against the same-seed Reference: Quality RMSE {same_seed['QUALITY']:.2f} (<= 3), "
                 f"Fast {same_seed['FAST']:.2f} (<= 8)")
    summary.append({"scene": name, "config": "best", "clean_cpu_s": others[best][1] if best else "",
                    "best": best or "", "x_reference": ratio, "reference_clean_16": bool(ref and ref[0] <= 16),
                    "same_seed_quality": same_seed["QUALITY"], "same_seed_fast": same_seed["FAST"]})
    return "\n".join(lines), summary


def plot(name, curves, count, args):
    plt = pyplot()
    if plt is None:
        return
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    colours = {"Reference": "k", "Quality": "tab:blue", "Fast": "tab:orange"}
    for label, pts in curves.items():
        base = label.split(" + ")[0].removesuffix(DETAIL_OFF)
        one = "1 sample" in label                      # a point: the one-sample F12
        ls = ("--" if "Denoise" in label else "-." if "Adaptive" in label else ":" if label.endswith(DETAIL_OFF)
              else "-")
        style = dict(color=colours[base], ls=ls,
                     marker="o" if "Denoise" in label else "*" if one else None, ms=9 if one else 3, label=label)
        axes[0].plot([p for p, _, _ in pts], [e for _, _, e in pts], **style)
        axes[1].plot([c for _, c, _ in pts], [e for _, _, e in pts], **style)
    for ax, xl in zip(axes, ("passes", "CPU seconds of the F12 frame")):
        ax.set_xscale("log", base=2 if xl == "passes" else 10)
        if xl != "passes":                             # a decade or less: label 0.3, 0.5, 2, ... plainly
            ax.xaxis.set_major_formatter(plt.FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_formatter(plt.FuncFormatter(lambda v, _: f"{v:g}" if f"{v:g}"[0] in "25" else ""))
        ax.set_yscale("log")
        ax.axhline(CLEAN, color="grey", lw=0.8, ls=":")
        ax.set_xlabel(xl)
        ax.set_ylabel("RMSE (8-bit, covered pixels)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{name}: {count:,} particles, {args.resolution[0]}x{args.resolution[1]}, against Reference "
                 f"x{args.truth_passes} (clean: RMSE <= {CLEAN:g})", fontsize=10)
    fig.tight_layout()
    save_figure(fig, f"clean_{name}.png")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", choices=list(SCENES),
                    help="the built-in scenes to measure (default: all of them, none when --file is given)")
    ap.add_argument("--file", nargs="+", action="append", default=[], metavar="PATH",
                    help="a scene of your own: the particle files of one frame, imported with every default "
                         "and shown at their frame; repeat for more scenes")
    ap.add_argument("--synthetic-scale", type=float, default=1.0,
                    help="particle-count scale of the dambreak and wendland scenes (1: 230k / 200k)")
    ap.add_argument("--resolution", type=int, nargs=2, default=[640, 360])
    ap.add_argument("--passes", type=int, default=16)
    ap.add_argument("--reference-passes", type=int, default=32)
    ap.add_argument("--denoise-passes", type=int, nargs="*", default=[1, 2, 4, 8, 16],
                    help="pass counts of the + Denoise frames (none: no Denoise configuration)")
    ap.add_argument("--truth-passes", type=int, default=64)
    ap.add_argument("--adaptive", type=float, nargs=2, metavar=("THRESHOLD", "MIN_SAMPLES"),
                    help="also Reference, Quality and Fast with adaptive sampling at this Noise Threshold "
                         "and Min Samples (Cycles' meaning, kernels/adaptive.py)")
    ap.add_argument("--detail-off", action="store_true",
                    help="also Reference, Quality and Fast with detail first off (Detail Samples 1): what "
                         "the setting gains")
    ap.add_argument("--depth-of-field", type=float, metavar="FSTOP",
                    help="the scene camera's Depth of Field on at this F-Stop, focused on the middle of the "
                         "particles' box (its depth along the view): time to clean out of focus")
    ap.add_argument("--area-lamp", type=float, metavar="SIZE",
                    help="the scene's Sun replaced by a square Area lamp SIZE x the particles' box diagonal wide, "
                         "that far from the box's middle toward the sun, facing it, giving it the Sun's irradiance: "
                         "time to clean under soft light")
    ap.add_argument("--independent-passes", action="store_true",
                    help="render.cl's INDEPENDENT_PASSES variant: every pass draws its filter offset, march "
                         "jitter, lens point and Area lamps' points independently (what the passes did before "
                         "their sequences)")
    args = ap.parse_args(argv)
    try:
        args.files = named_frames(args.file, taken=SCENES)
    except ValueError as exc:
        ap.error(str(exc))
    if args.scenes is None:
        args.scenes = [] if args.files else list(SCENES)
    blender_session.enable_extension()
    r = addon_module("render_engine").get_renderer(None)
    if args.independent_passes:
        r.defines = {**r.defines, "INDEPENDENT_PASSES": 1}
    print(header(f"{r.device.label}; Blender {bpy.app.version_string}"), flush=True)
    all_rows, all_summary, texts = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for name in [*args.scenes, *args.files]:
            rows, curves, same_seed, count = measure_scene(name, args, tmp)
            text, summary = summarise(name, curves, same_seed, count, args)
            print("\n" + text, flush=True)
            texts.append(text)
            all_rows += rows
            all_summary += summary
            tag = ("_independent" if args.independent_passes else "") + ("_dof" if args.depth_of_field else "") + \
                  ("_area" if args.area_lamp else "")
            plot(name + tag, curves, count, args)
            write_csv(f"clean_curves{tag}.csv", all_rows)      # after every scene: a cut run keeps its data
            write_csv(f"clean_summary{tag}.csv", all_summary)
    print(f"\nload after: {load_average()}")
    print("\n\n".join(texts))


if __name__ == "__main__":
    main()
