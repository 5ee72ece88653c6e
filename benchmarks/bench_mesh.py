"""Triangle meshes: BVH build time and traversal rate (kernels/mesh.py, kernels/cl/mesh.cl).

For a tessellated sphere, a tessellated plane and a random triangle soup at 10k, 100k and
1M triangles: the device build the renderer uses (build_device_mesh, cl/mesh_build.cl: its
tree left in device buffers; "device": the first build, the device's mesh BufferPool emptied
before it, every buffer new; "rebuilt": the next one, with the buffers the pool holds then,
the last build's working buffers and those of the trees no longer referenced, as the
renderer's MeshAccelerator rebuilds a changed mesh) against the host build (build_bvh, NumPy) and its upload
(DeviceMesh), in process CPU (PoCL's threads included) and wall seconds with the other
processes' load beside them, interleaved over the meshes and the two builds; then 512 x 512
primary rays of a pinhole camera looking at each mesh through the mesh_trace kernel, on the
tree of each build, closest hit alone and closest hit with the any-hit shadow query of the
same segment, as rays per wall second (the kernel launch with its ray upload and read-back).
Then the cost of meshes in a frame: one Fast frame (one pass) of the 1M-particle demo at
512 x 512 under a sun, without meshes and with a floor quad and a tessellated sphere of each
triangle count, through Renderer.render (the SCENE_MESHES build; the BVH built and uploaded
before, as a static obstacle's is after its first frame). The sphere sits in the fluid (an
obstacle: it hides the fluid behind it, whose rays end early) or behind the fluid as the
camera sees it (its rays march the whole fluid first: the meshes' own cost).

    .venv313/bin/python benchmarks/bench_mesh.py [--repeat 3] [--sizes 10000,100000,1000000]
        [--frame-scale 1.0] [--no-frame]
    .venv313/bin/python benchmarks/bench_mesh.py --f12 [--repeat 3] [--sizes ...] [--keep-grid]
        [--floor-albedo 1.0]

--f12 times what the user waits for instead: whole F12 frames (bpy.ops.render.render) of the
1M demo (bpy.ops.sph.add_demo_dataset, its camera and sun, one pass, Fast, 512 x 512,
transparent film; the add-on enabled as benchmarks/bench_frames.py does it), without meshes
with the floor plane alone, with the floor plane and a UV sphere (bpy.ops.mesh.primitive_uv_sphere_add, 2k segments and
k + 1 rings: 4 k^2 triangles, made once and linked into the scene for its frames) behind the fluid as the camera sees it,
and with the sphere alone (its triangles added to the bare demo frame: "over floor" is then
against the floor alone, read the "added" columns). Per configuration the
first F12 after adding the meshes (their export and the BVH build paid: the engine's kept
trees are dropped before it) and a second F12 (the tree kept, the meshes unchanged); the
configurations interleaved round after round after one untimed warm-up round (kernel
builds), medians. The particle grid is built every frame (a frame of new data, as in
bench_frames.py) unless --keep-grid. Writes benchmarks/out/bench_mesh_f12.csv.

Writes benchmarks/out/bench_mesh_build.csv, bench_mesh_trace.csv and bench_mesh_frame.csv.
"""
from __future__ import annotations

import argparse

import numpy as np
from harness import header, interleaved, load_average, summary, write_csv

from kernels.device import buffer_pool, get_device
from kernels.mesh import (DeviceMesh, MeshMaterial, SceneMeshes, build_bvh, build_device_mesh, make_mesh_set,
                          merge, trace)

CAMERA_PIXELS = 512


def parametric_mesh(surface, nu: int, nv: int, wrap_u: bool):
    """The surface (u, v) -> (..., 3) points on an nu x nv grid of quads, two triangles a
    quad; with wrap_u the last column joins the first (a closed ring). Vertex normals: the
    normalised points for the sphere, +z for the plane (set by the caller)."""
    u = np.arange(nu + (0 if wrap_u else 1)) / nu
    v = np.arange(nv + 1) / nv
    uu, vv = np.meshgrid(u, v, indexing="ij")
    points = surface(uu, vv).reshape(-1, 3)
    cols = len(v)
    i = np.arange(nu)[:, None]
    j = np.arange(nv)[None, :]
    i1 = (i + 1) % len(u)
    a, b, c, d = i * cols + j, i1 * cols + j, i1 * cols + j + 1, i * cols + j + 1
    quads = np.stack([a, b, c, d], -1).reshape(-1, 4)
    return points, np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def sphere(n_triangles: int):
    k = max(2, int(round(np.sqrt(n_triangles / 4))))
    def surface(u, v):
        phi, theta = 2 * np.pi * u, np.pi * v
        return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    points, tris = parametric_mesh(surface, 2 * k, k, wrap_u=True)
    return make_mesh_set(points, tris, normals=points)


def plane(n_triangles: int):
    k = max(1, int(round(np.sqrt(n_triangles / 2))))
    points, tris = parametric_mesh(lambda u, v: np.stack([2 * u - 1, 2 * v - 1, 0 * u], -1), k, k, wrap_u=False)
    return make_mesh_set(points, tris)


def soup(n_triangles: int):
    """Random triangles in the unit cube, each about as large as a cell of the cube cut into
    n cells, so that a primary ray meets a few dozen of them."""
    rng = np.random.default_rng(1)
    size = 0.5 * n_triangles ** (-1 / 3)
    centres = rng.uniform(-1, 1, (n_triangles, 1, 3))
    return make_mesh_set((centres + rng.normal(0, size, (n_triangles, 3, 3))).reshape(-1, 3),
                         np.arange(3 * n_triangles).reshape(-1, 3))


SHAPES = {"sphere": sphere, "plane": plane, "soup": soup}


def camera_rays(mesh, pixels: int = CAMERA_PIXELS, fov_deg: float = 40.0):
    """Rays of a pinhole camera looking at the mesh's centre from a diagonal direction, the
    mesh's largest extent filling the frame."""
    lo, hi = mesh.vertices.min(0).astype(np.float64), mesh.vertices.max(0).astype(np.float64)
    centre, radius = 0.5 * (lo + hi), 0.5 * (hi - lo).max()
    forward = -np.array([0.4, -1.0, 0.7]) / np.linalg.norm([0.4, -1.0, 0.7])
    eye = centre - forward * radius / np.tan(np.radians(fov_deg / 2))
    right = np.cross(forward, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    s = np.tan(np.radians(fov_deg / 2)) * ((np.arange(pixels) + 0.5) / pixels * 2 - 1)
    x, y = np.meshgrid(s, -s)
    d = forward + x[..., None] * right + y[..., None] * up
    return np.broadcast_to(eye, d.shape).reshape(-1, 3), d.reshape(-1, 3)


PLACES = {"in the fluid": (0.5, 0.5, 0.3), "behind the fluid": (-0.5, 1.5, 0.4)}


def obstacle(n_triangles: int, centre):
    """The frame benchmark's meshes: a sphere of n triangles (radius 0.25) at ``centre`` and a
    floor quad under the demo, below its particles' reach (z = -0.06: the demo's lowest
    particles lie at -0.028 with a support of 0.028), so that it hides none of them."""
    ball = sphere(n_triangles)
    z = -0.06
    floor = make_mesh_set([[-2, -2, z], [3, -2, z], [3, 3, z], [-2, 3, z]], [[0, 1, 2], [0, 2, 3]])
    ball = make_mesh_set(ball.vertices * 0.25 + np.array(centre, np.float32), ball.triangles,
                         normals=ball.normals)
    return merge([ball, floor])


def frame_costs(device, sizes, repeat, scale, every_pixel=False):
    """The frame costs (see the docstring); ``every_pixel``: Fast without its screen sampling,
    whose first pass traces fewer pixels where the image is smoother (a floor instead of the
    background) and so hides the meshes' own cost per ray."""
    from kernels.renderer import Renderer
    from kernels.scene import Light, RenderSettings, preset_fields
    from scenes import demo_scene
    r = Renderer(device)
    ps, mats, cam, size = demo_scene(scale)
    grid = r.prepare(ps)
    sun = Light("SUN", (1, 1, 1), 3.0, (0.3, 0.4, -1.0))
    meshes = {"none": None}
    for place, centre in PLACES.items():
        for n in sizes:
            mesh = obstacle(n, centre)
            meshes[f"{len(mesh)} {place}"] = SceneMeshes(build_device_mesh(device, mesh),
                                                         [MeshMaterial((0.8, 0.8, 0.8))])
    fields = dict(preset_fields("FAST"), **({"screen_tolerance": 0.0} if every_pixel else {}))
    settings = lambda seed: RenderSettings(samples=1, seed=seed, transparent=True, lights=[sun], **fields)
    stats = {}

    def frame(name, seed):
        stats[name] = r.render(grid, ps, cam, mats, settings(seed), *size, meshes=meshes[name]).stats
    frames = interleaved(meshes, repeat, frame, warmup=True)
    base = summary(frames["none"])
    rows = []
    print(f"\nFast{' every pixel' if every_pixel else ''} frame of the demo ({ps.count:,} particles, "
          f"{size[0]} x {size[1]}, one pass, a sun)")
    print(f"{'triangles, sphere':26} {'wall s':>7} {'cpu s':>7} {'added wall':>10} {'added cpu':>9} "
          f"{'particle reads':>14} {'pixels traced':>13} {'other cores':>11}")
    for name in meshes:
        s = summary(frames[name])
        row = {"meshes": name, "particles": ps.count, "width": size[0], "height": size[1], "wall_s": s["wall_s"],
               "cpu_s": s["cpu_s"], "added_wall": s["wall_s"] / base["wall_s"] - 1,
               "added_cpu": s["cpu_s"] / base["cpu_s"] - 1, "particle_accesses": stats[name]["particle_accesses"],
               "pixels_traced": stats[name]["pixels_traced"], "foreign_cores": s["foreign_cores"], "load1": s["load1"]}
        row["preset"] = "FAST every pixel" if every_pixel else "FAST"
        rows.append(row)
        print(f"{name:26} {s['wall_s']:7.3f} {s['cpu_s']:7.3f} {100 * row['added_wall']:9.1f}% "
              f"{100 * row['added_cpu']:8.1f}% {row['particle_accesses']:14,d} {row['pixels_traced']:13,d} "
              f"{s['foreign_cores']:11.2f}")
    return rows


def f12_costs(sizes, repeat, keep_grid=False, floor_albedo=1.0):
    """The --f12 frames (see the docstring): rows of the table, printed and returned."""
    import sys
    import time

    import blender_session
    from harness import measure
    blender_session.prepare_user_resources()
    import bpy
    blender_session.enable_extension()
    final = sys.modules[f"{blender_session.ADDON}.render_engine.final"]
    from bench_frames import setup_scene
    t = time.perf_counter()
    sc, n_particles = setup_scene(bpy, 1_000_000, "MATERIALS", CAMERA_PIXELS, CAMERA_PIXELS)
    sc.sph.preset = "FAST"
    fluid = next(o for o in sc.objects if o.sph.is_particles)
    from mathutils import Vector
    corners = [fluid.matrix_world @ Vector(c) for c in fluid.bound_box]
    lo = Vector([min(c[i] for c in corners) for i in range(3)])
    hi = Vector([max(c[i] for c in corners) for i in range(3)])
    centre, half = (lo + hi) / 2, (hi - lo).length / 2
    away = (centre - sc.camera.matrix_world.translation).normalized()
    radius = 0.25
    behind = centre + away * (half + radius + 0.05)       # past the fluid's bounding sphere
    print(f"{n_particles:,} particles, scene built in {time.perf_counter() - t:.1f} s; sphere at "
          f"{tuple(round(x, 2) for x in behind)}", flush=True)
    # the meshes made once (a 1M-triangle UV sphere takes Blender minutes), then linked into
    # the scene and unlinked again round after round: a new object a frame, the same geometry
    bpy.ops.mesh.primitive_plane_add(size=6.0, location=(centre.x, centre.y, lo.z - 0.06))
    floor = bpy.context.active_object                  # under the particles' reach: hides none
    # no material: shaded with the object colour, white by default (under the demo's sun a
    # radiance of 2.6, above display white: the screen sampling counts the floor seen through
    # the water's varying depth as structure there, 255 levels a doubling)
    floor.color = (floor_albedo, floor_albedo, floor_albedo, 1.0)
    balls = {}
    for n in sizes:
        k = max(2, int(round(np.sqrt(n / 4))))
        t = time.perf_counter()
        bpy.ops.mesh.primitive_uv_sphere_add(segments=2 * k, ring_count=k + 1, radius=radius, location=behind)
        balls[n] = bpy.context.active_object
        print(f"UV sphere {2 * k} x {k + 1} made in {time.perf_counter() - t:.1f} s", flush=True)
    made = [floor, *balls.values()]
    for obj in made:
        sc.collection.objects.unlink(obj)

    def set_meshes(config):
        with_floor, n = config
        for obj in made:
            if obj.name in sc.collection.objects:
                sc.collection.objects.unlink(obj)
        if with_floor:
            sc.collection.objects.link(floor)
        if n:
            sc.collection.objects.link(balls[n])

    def f12():
        if not keep_grid:
            final.final_grids.release()
        bpy.ops.render.render()
        return dict(final.last_render_stats)

    # (floor, sphere triangles) per configuration. "2 (floor)": the floor plane alone, what the
    # floor itself costs the frame (the screen sampling, the rays that end on it) apart from the
    # sphere's triangles; "... alone": the sphere without the floor, its triangles added to the
    # bare demo frame
    triangles = {n: 4 * max(2, int(round(np.sqrt(n / 4)))) ** 2 for n in sizes}
    configs = {"none": (False, None), "2 (floor)": (True, None),
               **{f"{triangles[n] + 2:,}": (True, n) for n in sizes},
               **{f"{triangles[n]:,} alone": (False, n) for n in sizes}}
    runs = {(name, kind): [] for name in configs for kind in ("first", "kept")}
    for rnd in range(repeat + 1):                         # round 0: the warm-up, untimed
        for name, config in configs.items():
            set_meshes(config)
            sc.sph.seed = rnd
            final._mesh_accelerators.clear()              # the first F12 after adding them
            for kind in ("first", "kept"):
                r = measure(f12)
                if config != (False, None) and r.value.get("mesh_rebuilt") != (kind == "first"):
                    raise RuntimeError(f"{name} {kind}: mesh_rebuilt {r.value.get('mesh_rebuilt')}")
                if rnd:
                    runs[name, kind].append(r)
                print(f"  round {rnd} {name:>10} {kind:5}: cpu {r.cpu_s:.2f} s, wall {r.wall_s:.2f} s, "
                      f"triangles {r.value.get('mesh_triangles', 0):,}, export {r.value.get('mesh_export_s', 0):.3f} s, "
                      f"build {r.value.get('mesh_build_s', 0):.3f} s, pixels {r.value.get('pixels_traced', 0):,}, "
                      f"reads {r.value.get('particle_accesses', 0):,} + {r.value.get('shadow_accesses', 0):,} lit, "
                      f"other cores {r.foreign_cores:.2f}", flush=True)
    set_meshes((False, None))
    base = {kind: summary(runs["none", kind]) for kind in ("first", "kept")}
    floor_only = {kind: summary(runs["2 (floor)", kind]) for kind in ("first", "kept")}
    rows = []
    print(f"\nWhole F12 frames: Fast, {n_particles:,} particles, {CAMERA_PIXELS} x {CAMERA_PIXELS}, one pass, "
          f"grid {'kept' if keep_grid else 'built every frame'}, floor albedo {floor_albedo:g}, medians of {repeat}")
    print(f"{'triangles':>10} {'frame':6} {'cpu s':>6} {'wall s':>6} {'added cpu':>9} {'added wall':>10} "
          f"{'over floor cpu':>14} {'export s':>8} {'build s':>7} {'pixels':>7} {'reads M':>7} {'lit M':>6} {'other cores':>11}")
    for (name, kind), rs in runs.items():
        s, b = summary(rs), base[kind]
        med = lambda key: float(np.median([r.value.get(key, 0.0) for r in rs]))
        row = {"triangles": name, "frame": kind, "particles": n_particles, "cpu_s": s["cpu_s"], "wall_s": s["wall_s"],
               "added_cpu": s["cpu_s"] / b["cpu_s"] - 1, "added_wall": s["wall_s"] / b["wall_s"] - 1,
               "added_cpu_over_floor": s["cpu_s"] / floor_only[kind]["cpu_s"] - 1,
               "added_wall_over_floor": s["wall_s"] / floor_only[kind]["wall_s"] - 1,
               "mesh_export_s": med("mesh_export_s"), "mesh_build_s": med("mesh_build_s"),
               "pixels_traced": med("pixels_traced"), "particle_accesses": med("particle_accesses"),
               "shadow_accesses": med("shadow_accesses"),
               "foreign_cores": s["foreign_cores"], "load1": s["load1"], "keep_grid": keep_grid,
               "floor_albedo": floor_albedo}
        rows.append(row)
        print(f"{name:>10} {kind:6} {s['cpu_s']:6.2f} {s['wall_s']:6.2f} {100 * row['added_cpu']:8.1f}% "
              f"{100 * row['added_wall']:9.1f}% {100 * row['added_cpu_over_floor']:13.1f}% {row['mesh_export_s']:8.3f} {row['mesh_build_s']:7.3f} "
              f"{row['pixels_traced']:7.0f} {row['particle_accesses'] / 1e6:7.2f} {row['shadow_accesses'] / 1e6:6.2f} "
              f"{s['foreign_cores']:11.2f}")
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", default="10000,100000,1000000")
    ap.add_argument("--frame-scale", type=float, default=1.0, help="scale of the demo frame (1: 1M particles)")
    ap.add_argument("--no-frame", action="store_true", help="build and traversal only")
    ap.add_argument("--frame-only", action="store_true", help="the frame costs only")
    ap.add_argument("--f12", action="store_true", help="whole F12 frames through bpy.ops.render.render")
    ap.add_argument("--keep-grid", action="store_true", help="--f12: the particle grid kept between frames")
    ap.add_argument("--floor-albedo", type=float, default=1.0,
                    help="--f12: the floor's object colour (grey; 1: Blender's default white)")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    if args.f12:
        print(header())
        write_csv("bench_mesh_f12.csv", f12_costs(sizes, args.repeat, args.keep_grid, args.floor_albedo))
        print(load_average())
        return
    device = get_device()
    print(header(device.label))
    if not args.no_frame:
        write_csv("bench_mesh_frame.csv", frame_costs(device, sizes, args.repeat, args.frame_scale)
                  + frame_costs(device, sizes, args.repeat, args.frame_scale, every_pixel=True))
    if args.frame_only:
        return
    meshes = {f"{shape} {n}": make(n) for n in sizes for shape, make in SHAPES.items()}

    bvhs, device_meshes = {}, {}
    builders = ("device", "rebuilt", "host")
    pool = buffer_pool(device, "mesh")
    def build(config, seed):
        name, builder = config.split("|")
        if builder == "device":                         # every buffer new: the first build
            device_meshes[config] = build_device_mesh(device, meshes[name])     # waits for the queue
        elif builder == "rebuilt":                      # the pool's buffers, as a rebuild finds them
            build_device_mesh(device, meshes[name])
        else:
            bvhs[name] = build_bvh(meshes[name])
            # the next configuration is the next mesh's first device build: the pool emptied
            # here, in the host build's time (a few buffers freed), not in the device build's
            pool.clear()
    build_configs = [f"{name}|{builder}" for name in meshes for builder in builders]
    builds = interleaved(build_configs, args.repeat, build, warmup=True)   # the program's build
    def upload(name, seed):
        DeviceMesh(device, bvhs[name])
        device.queue.finish()
    uploads = interleaved(meshes, args.repeat, upload)
    rows = []
    print(f"\n{'mesh':16} {'triangles':>9} {'build':7} {'nodes':>8} {'depth':>5} {'MB':>6} "
          f"{'build cpu s':>11} {'build wall s':>12} {'+upload wall s':>14} {'other cores':>11}")
    for name in meshes:
        for builder in builders:
            b = summary(builds[f"{name}|{builder}"])
            if builder != "host":
                dm = device_meshes[f"{name}|device"]
                n_nodes, depth, mb = dm.n_nodes, dm.depth, dm.nbytes / 2 ** 20
                up = {"wall_s": 0.0}
            else:
                bvh = bvhs[name]
                n_nodes, depth, mb, up = len(bvh.links), bvh.depth, bvh.nbytes / 2 ** 20, summary(uploads[name])
            row = {"mesh": name, "triangles": len(meshes[name]), "build": builder, "nodes": n_nodes, "depth": depth,
                   "mb": mb, "build_cpu_s": b["cpu_s"], "build_wall_s": b["wall_s"], "build_wall_min_s": b["wall_s_min"],
                   "upload_wall_s": up["wall_s"], "foreign_cores": b["foreign_cores"], "load1": b["load1"]}
            rows.append(row)
            print(f"{name:16} {row['triangles']:9d} {builder:7} {n_nodes:8d} {depth:5d} {mb:6.1f} "
                  f"{b['cpu_s']:11.4f} {b['wall_s']:12.4f} {up['wall_s']:14.4f} {b['foreign_cores']:11.2f}")
    write_csv("bench_mesh_build.csv", rows)

    for name, bvh in bvhs.items():
        device_meshes[f"{name}|host"] = DeviceMesh(device, bvh)
    rays = {name: camera_rays(mesh) for name, mesh in meshes.items()}
    n_rays = CAMERA_PIXELS ** 2
    for config in device_meshes:                         # the program builds at the first launch
        trace(device_meshes[config], *rays[config.split("|")[0]], occlusion=True)
    configs = [f"{name}|{builder}|{mode}" for name in meshes for builder in ("device", "host")
               for mode in ("closest", "closest+shadow")]
    hit_share = {}
    def run(config, seed):
        name, builder, mode = config.split("|")
        got = trace(device_meshes[f"{name}|{builder}"], *rays[name], occlusion=mode != "closest")
        hit_share[name] = float((got.ids >= 0).mean())
    traces = interleaved(configs, args.repeat, run)
    rows = []
    print(f"\n{n_rays} primary rays ({CAMERA_PIXELS} x {CAMERA_PIXELS})")
    print(f"{'mesh':16} {'tree':6} {'mode':15} {'hit':>5} {'wall s':>7} {'cpu s':>7} {'Mrays/s wall':>12} "
          f"{'other cores':>11}")
    for config in configs:
        name, builder, mode = config.split("|")
        s = summary(traces[config])
        row = {"mesh": name, "tree": builder, "mode": mode, "rays": n_rays, "hit_share": hit_share[name],
               "wall_s": s["wall_s"], "cpu_s": s["cpu_s"], "mrays_per_s": n_rays / s["wall_s"] / 1e6,
               "foreign_cores": s["foreign_cores"], "load1": s["load1"]}
        rows.append(row)
        print(f"{name:16} {builder:6} {mode:15} {row['hit_share']:5.2f} {s['wall_s']:7.3f} {s['cpu_s']:7.3f} "
              f"{row['mrays_per_s']:12.2f} {s['foreign_cores']:11.2f}")
    write_csv("bench_mesh_trace.csv", rows)
    print(load_average())


if __name__ == "__main__":
    main()
