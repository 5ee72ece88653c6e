"""What an edit costs in the Rendered viewport: ViewportSession.update (view_update) after a
phase colour edit, a lamp edit and an object move, against a full export and grid build (what
every edit cost before the particles were reused, and what a real particle change costs), and
the first redraw after it (view_draw's ViewportSession.frame: the new progressive render and
its first slice, through the scene camera at --view pixels, the viewport's settings): the two
together are what the UI waits for before it shows the edit.

    .venv313/bin/python benchmarks/bench_viewport_edit.py [--count 5000000] [--repeat 3] [--f12] [--background]

--background: the session as the engine makes it, a new grid and its interior cache built on
the worker thread: the UI waits for ``view_update`` only (the export), and the first redraw's
time is until the new grid's first image (the build included), the last image shown meanwhile.

The demo data set of ``--count`` particles; updates are driven from a depsgraph update handler
as Blender calls view_update (``depsgraph.updates`` valid), the colour edit tagged as Blender's
UI tags it (geometry, transform). Prints the median CPU and wall seconds of each kind of update
and the exports / grid builds they made (particle_cache.counters); writes
benchmarks/out/viewport_edit.csv.
"""
import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
sys.path.insert(0, str(ROOT / "benchmarks"))
import blender_session  # noqa: E402
from harness import header, load_average, write_csv  # noqa: E402,I001


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=5_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--f12", action="store_true", help="also whole F12 frames after a colour edit")
    ap.add_argument("--background", action="store_true",
                    help="the engine's session: a new grid builds on the worker (the first redraw waits for it)")
    ap.add_argument("--view", type=int, nargs=2, default=[480, 270],
                    help="the viewport's rendered pixels (a 960 x 540 view at Viewport Resolution 0.5)")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")

    blender_session.prepare_user_resources()
    import bpy
    blender_session.enable_extension()
    addon = sys.modules[blender_session.ADDON]
    viewport = sys.modules[blender_session.ADDON + ".render_engine.viewport"]
    cache = sys.modules[blender_session.ADDON + ".render_engine.particle_cache"]
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "SPH_STOCHASTIC"
    print(load_average())
    bpy.ops.sph.add_demo_dataset(count=args.count)
    obj = next(o for o in scene.objects if o.sph.is_particles)
    sun = next(o for o in scene.objects if o.type == "LIGHT")
    n = len(obj.data.vertices)
    renderer = addon.render_engine.get_renderer(None)
    session = viewport.ViewportSession(background=args.background)
    timed = []

    final = sys.modules[blender_session.ADDON + ".render_engine.final"]
    export = sys.modules[blender_session.ADDON + ".render_engine.scene_export"]
    view_w, view_h = args.view

    def first_redraw(scene):
        """view_draw's render after an update: the settings as view_draw makes them, a new
        job (the update stopped the last one), its first slice and image."""
        settings = final.render_settings(scene)
        settings.samples = scene.sph.viewport_samples
        settings.use_adaptive_sampling, settings.time_limit = False, 0.0
        camera = export.export_camera(scene, scene.camera)
        c0, w0 = time.process_time(), time.perf_counter()
        while True:          # with --background, redraws show the last image until the grid is there
            image = session.frame(renderer, settings, camera, view_w, view_h, key=("edit", len(timed)))
            if session.building is None:
                break
            time.sleep(0.001)
        assert image is not None, session.error
        return time.process_time() - c0, time.perf_counter() - w0

    def handler(scene, depsgraph):
        before = dict(cache.counters)
        c0, w0 = time.process_time(), time.perf_counter()
        settings = final.render_settings(scene)          # as view_update passes it
        session.update(depsgraph, renderer, scene.sph,
                       cache_cells=int(settings.cache_cells) if settings.interior_cache else None)
        update = (time.process_time() - c0, time.perf_counter() - w0)
        assert session.error is None, session.error
        timed.append((*update, {k: cache.counters[k] - before[k] for k in before}, first_redraw(scene)))

    def colour(k):
        obj.sph.phases[k % len(obj.sph.phases)].color = (0.2 + 0.1 * k, 0.5, 0.3)
        obj.update_tag(refresh={"OBJECT", "DATA", "TIME"})      # as the UI tags it

    def lamp(k):
        sun.data.energy = 2.0 + k

    def move(k):
        obj.location.x = 0.01 * (k + 1)

    def full(k):
        session.release()                       # nothing kept: what every edit cost before

    edits = {"full export + grid (before)": full, "phase colour": colour, "lamp": lamp, "object move": move}
    rows = {name: [] for name in edits}
    bpy.app.handlers.depsgraph_update_post.append(handler)
    try:
        colour(0)                                   # the first update: export and grid
        bpy.context.view_layer.update()
        for k in range(args.repeat):
            for name, edit in edits.items():
                edit(k)
                if name == "full export + grid (before)":
                    obj.update_tag(refresh={"OBJECT", "DATA", "TIME"})
                bpy.context.view_layer.update()
                rows[name].append(timed[-1])
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(handler)
        session.release()

    print(header(renderer.device.label))
    print(f"demo data set, {n:,} particles, preset {scene.sph.preset}; ViewportSession.update per edit, then "
          f"the first redraw at {view_w} x {view_h} (its slice {viewport.DRAW_BUDGET_S} s), medians of {args.repeat}")
    print(f"{'edit':<30} {'CPU s':>8} {'wall s':>8} {'exports':>8} {'grids':>6} {'checks':>7} "
          f"{'redraw CPU':>11} {'redraw wall':>12} {'edit to image, wall':>19}")
    out = []
    for name, runs in rows.items():
        cpu = statistics.median(r[0] for r in runs)
        wall = statistics.median(r[1] for r in runs)
        draw_cpu = statistics.median(r[3][0] for r in runs)
        draw_wall = statistics.median(r[3][1] for r in runs)
        shown = statistics.median(r[1] + r[3][1] for r in runs)
        c = runs[-1][2]
        print(f"{name:<30} {cpu:>8.3f} {wall:>8.3f} {c['exports']:>8} {c['grid_builds']:>6} {c['geometry_checks']:>7} "
              f"{draw_cpu:>11.3f} {draw_wall:>12.3f} {shown:>19.3f}")
        out.append({"edit": name, "particles": n, "cpu_s": round(cpu, 4), "wall_s": round(wall, 4),
                    "exports": c["exports"], "grid_builds": c["grid_builds"], "geometry_checks": c["geometry_checks"],
                    "redraw_cpu_s": round(draw_cpu, 4), "redraw_wall_s": round(draw_wall, 4),
                    "edit_to_image_wall_s": round(shown, 4)})
    if args.f12:
        def show():                                  # the viewport shows the particles: its grid and cache
            session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
            first_redraw(scene)
        out += f12_edits(bpy, scene, obj, addon.render_engine, args.repeat, show, session.release)
    print(load_average())
    write_csv("viewport_edit.csv", out)


def f12_edits(bpy, scene, obj, engine, repeat, show, hide):
    """Whole F12 frames (one pass, 256 x 256) after a phase colour edit: the grid kept from the
    frame before; the F12's grid released while the Rendered viewport shows the same particles
    (the F12 takes the viewport's grid: render_engine/particle_cache.py); and the same frame
    with nothing kept anywhere (what every frame cost before)."""
    import tempfile
    scene.render.resolution_x = scene.render.resolution_y = 256
    scene.render.resolution_percentage = 100
    scene.sph.samples = 1
    before = "F12 after a colour edit, nothing kept (before)"
    after_viewport = "F12 after a colour edit, the viewport's grid"
    runs = {before: [], after_viewport: [], "F12 after a colour edit": []}
    with tempfile.TemporaryDirectory() as tmp:
        scene.render.filepath = tmp + "/f12.png"
        bpy.ops.render.render(write_still=True)                 # programs built, grid kept
        for k in range(repeat):
            for name in runs:
                obj.sph.phases[0].color = (0.1 * k, 0.4, 0.6)
                if name == after_viewport:                     # the viewport showed these particles
                    show()
                if name in (before, after_viewport):
                    engine.final_grids.release()
                c0, w0 = time.process_time(), time.perf_counter()
                bpy.ops.render.render(write_still=True)
                runs[name].append((time.process_time() - c0, time.perf_counter() - w0,
                                   engine.last_render_stats.get("grid_reused")))
                hide()
    rows = []
    for name, rs in runs.items():
        cpu, wall = statistics.median(r[0] for r in rs), statistics.median(r[1] for r in rs)
        print(f"{name:<48} CPU {cpu:>7.3f} s, wall {wall:>7.3f} s, grid reused: {rs[-1][2]}")
        rows.append({"edit": name, "particles": len(obj.data.vertices), "cpu_s": round(cpu, 4),
                     "wall_s": round(wall, 4), "grid_reused": rs[-1][2]})
    return rows


if __name__ == "__main__":
    main()
