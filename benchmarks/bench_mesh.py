"""Triangle meshes: BVH build time and traversal rate (kernels/mesh.py, kernels/cl/mesh.cl).

For a tessellated sphere, a tessellated plane and a random triangle soup at 10k, 100k and
1M triangles: the host build (build_bvh, NumPy) and the upload (DeviceMesh), in process CPU
and wall seconds with the other processes' load beside them, interleaved over the meshes;
then 512 x 512 primary rays of a pinhole camera looking at each mesh through the mesh_trace
kernel, closest hit alone and closest hit with the any-hit shadow query of the same
segment, as rays per wall second (the kernel launch with its ray upload and read-back).

    .venv313/bin/python benchmarks/bench_mesh.py [--repeat 3] [--sizes 10000,100000,1000000]

Writes benchmarks/out/bench_mesh_build.csv and bench_mesh_trace.csv.
"""
from __future__ import annotations

import argparse

import numpy as np
from harness import header, interleaved, load_average, summary, write_csv

from kernels.device import get_device
from kernels.mesh import DeviceMesh, build_bvh, make_mesh_set, trace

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


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", default="10000,100000,1000000")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    device = get_device()
    print(header(device.label))
    meshes = {f"{shape} {n}": make(n) for n in sizes for shape, make in SHAPES.items()}

    bvhs = {}
    def build(name, seed):
        bvhs[name] = build_bvh(meshes[name])
    builds = interleaved(meshes, args.repeat, build)
    def upload(name, seed):
        DeviceMesh(device, bvhs[name])
        device.queue.finish()
    uploads = interleaved(meshes, args.repeat, upload)
    rows = []
    print(f"\n{'mesh':16} {'triangles':>9} {'nodes':>8} {'depth':>5} {'MB':>6} "
          f"{'build cpu s':>11} {'build wall s':>12} {'upload wall s':>13} {'other cores':>11}")
    for name in meshes:
        b, u, bvh = summary(builds[name]), summary(uploads[name]), bvhs[name]
        row = {"mesh": name, "triangles": len(meshes[name]), "in_tree": bvh.n_triangles,
               "nodes": len(bvh.links), "depth": bvh.depth, "split": bvh.split, "mb": bvh.nbytes / 2 ** 20,
               "build_cpu_s": b["cpu_s"], "build_wall_s": b["wall_s"], "build_wall_min_s": b["wall_s_min"],
               "upload_wall_s": u["wall_s"], "foreign_cores": b["foreign_cores"], "load1": b["load1"]}
        rows.append(row)
        print(f"{name:16} {row['triangles']:9d} {row['nodes']:8d} {row['depth']:5d} {row['mb']:6.1f} "
              f"{b['cpu_s']:11.3f} {b['wall_s']:12.3f} {u['wall_s']:13.3f} {b['foreign_cores']:11.2f}")
    write_csv("bench_mesh_build.csv", rows)

    device_meshes = {name: DeviceMesh(device, bvh) for name, bvh in bvhs.items()}
    rays = {name: camera_rays(mesh) for name, mesh in meshes.items()}
    n_rays = CAMERA_PIXELS ** 2
    for name in meshes:                                  # the program builds at the first launch
        trace(device_meshes[name], *rays[name], occlusion=True)
    configs = [f"{name}|{mode}" for name in meshes for mode in ("closest", "closest+shadow")]
    hit_share = {}
    def run(config, seed):
        name, mode = config.split("|")
        got = trace(device_meshes[name], *rays[name], occlusion=mode != "closest")
        hit_share[name] = float((got.ids >= 0).mean())
    traces = interleaved(configs, args.repeat, run)
    rows = []
    print(f"\n{n_rays} primary rays ({CAMERA_PIXELS} x {CAMERA_PIXELS})")
    print(f"{'mesh':16} {'mode':15} {'hit':>5} {'wall s':>7} {'cpu s':>7} {'Mrays/s wall':>12} {'other cores':>11}")
    for config in configs:
        name, mode = config.split("|")
        s = summary(traces[config])
        row = {"mesh": name, "mode": mode, "rays": n_rays, "hit_share": hit_share[name],
               "wall_s": s["wall_s"], "cpu_s": s["cpu_s"], "mrays_per_s": n_rays / s["wall_s"] / 1e6,
               "foreign_cores": s["foreign_cores"], "load1": s["load1"]}
        rows.append(row)
        print(f"{name:16} {mode:15} {row['hit_share']:5.2f} {s['wall_s']:7.3f} {s['cpu_s']:7.3f} "
              f"{row['mrays_per_s']:12.2f} {s['foreign_cores']:11.2f}")
    write_csv("bench_mesh_trace.csv", rows)
    print(load_average())


if __name__ == "__main__":
    main()
