"""The cost of the Principled BSDF's specular lobes on meshes (kernels/microfacet.py,
cl/mesh.cl mesh_lamp_radiance): a plane filling a 512 x 512 image, every pixel a mesh hit
shaded under a sun and a grey world (the particles, a small slab, out of view and out of the
sun's way), rendered through Renderer.render (the SCENE_MESHES build, the BVH uploaded
before), for a Lambertian material (Specular IOR Level 0), the Principled defaults (a
dielectric of Roughness 0.5) and metals of Roughness 0.3 and 0.1, under a point-direction sun
and (the metals) under a sun of Blender's default Angle, whose disc the highlight of 0.1 is
averaged over (0.3's is not: the disc changes it by under 0.2 %); configurations interleaved round after round after
one untimed warm-up round, medians of process CPU and wall seconds with the load beside them.
This is the worst case for the lobes' share: no volume to march, two triangles to traverse.
Also the host's cost of a material's lobes (their integrals for a new roughness and index).

    .venv313/bin/python benchmarks/bench_mesh_shading.py [--repeat 5] [--samples 4]

Without kernels/microfacet.py (the code before the lobes) the materials are all Lambertian and
only that row is measured: run it on both checkouts, alternately, to compare them.
Writes benchmarks/out/bench_mesh_shading.csv.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from harness import header, interleaved, load_average, summary, write_csv

from kernels.mesh import DeviceMesh, MeshMaterial, SceneMeshes, build_bvh, make_mesh_set
from kernels.renderer import Renderer
from kernels.scene import Camera, Light, PhaseMaterial, RenderSettings, make_particle_set


def materials() -> dict:
    out = {"lambert": MeshMaterial((0.8, 0.8, 0.8))}
    if "specular_ior_level" in MeshMaterial.__dataclass_fields__:
        out["dielectric (defaults)"] = MeshMaterial((0.8, 0.8, 0.8), specular_ior_level=0.5)
        out["metal 0.3"] = MeshMaterial((0.9, 0.6, 0.3), roughness=0.3, metallic=1.0)
        out["metal 0.1"] = MeshMaterial((0.9, 0.6, 0.3), roughness=0.1, metallic=1.0)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--samples", type=int, default=4)
    args = ap.parse_args()
    r = Renderer()
    print(header(r.device.name if hasattr(r.device, "name") else ""))
    print(load_average())
    g = np.stack(np.meshgrid(np.arange(10), np.arange(10), np.arange(5), indexing="ij"), -1).reshape(-1, 3) * 0.1
    ps = make_particle_set(g, 0.26)
    grid = r.prepare(ps)
    mat = PhaseMaterial((1, 1, 1), 0.0, 1e-3)
    h = 50.0
    plane = make_mesh_set([[-h, -h, -0.5], [h, -h, -0.5], [h, h, -0.5], [-h, h, -0.5]], [[0, 1, 2], [0, 2, 3]])
    device_mesh = DeviceMesh(r.device, build_bvh(plane))
    scenes = {name: SceneMeshes(device_mesh, [m]) for name, m in materials().items()}
    sized = "size" in Light.__dataclass_fields__
    if sized:          # the highlight averaged over Blender's default Sun Angle (skipped for 0.3: negligible)
        scenes["metal 0.3, sun 0.526 deg"] = scenes["metal 0.3"]
        scenes["metal 0.1, sun 0.526 deg"] = scenes["metal 0.1"]
    view = np.radians(50)
    travel = np.array([np.sin(view), 0.0, -np.cos(view)])
    spot = np.array([20.0, 0.0, -0.5])
    cam = Camera.look_at(spot - 10 * travel, spot, up=(0, 0, 1), orthographic=True, ortho_scale=4.0)
    sun_dir = (-np.sin(np.radians(60)), 0.0, -np.cos(np.radians(60)))
    sun = Light("SUN", (1, 1, 1), 3.0, sun_dir)
    settings = lambda seed, light: RenderSettings(samples=args.samples, seed=seed, transparent=True, lights=[light],
                                                  ambient=(0.25, 0.25, 0.25), shadows=True, step_size=0.25)

    def frame(name, seed):
        light = Light("SUN", (1, 1, 1), 3.0, sun_dir, np.radians(0.526)) if "sun" in name else sun
        return r.render(grid, ps, cam, [mat], settings(seed, light), 512, 512,
                        meshes=scenes[name]).rgba[..., 0].mean()
    runs = interleaved(scenes, args.repeat, frame, warmup=True)
    base = summary(runs["lambert"])
    rows = []
    print(f"\n512 x 512, {args.samples} passes, every pixel a mesh hit under a sun and a grey world")
    print(f"{'material':24} {'wall s':>7} {'cpu s':>7} {'cpu / lambert':>13} {'other cores':>11} {'mean red':>9}")
    for name, rs in runs.items():
        s = summary(rs)
        rows.append({"material": name, "samples": args.samples, "wall_s": s["wall_s"], "cpu_s": s["cpu_s"],
                     "cpu_ratio": s["cpu_s"] / base["cpu_s"], "foreign_cores": s["foreign_cores"],
                     "load1": s["load1"]})
        print(f"{name:24} {s['wall_s']:7.3f} {s['cpu_s']:7.3f} {s['cpu_s'] / base['cpu_s']:13.3f} "
              f"{s['foreign_cores']:11.2f} {rs[0].value:9.4f}")
    try:
        from kernels import microfacet
    except ImportError:
        microfacet = None
    if microfacet is not None:
        cpu = []
        for k in range(args.repeat):
            c0 = time.process_time()
            microfacet.principled_lobes((0.5, 0.5, 0.5), 0.3 + 0.01 * k + 1e-4 * time.time() % 1e-3, 1.0)
            cpu.append(time.process_time() - c0)
        print(f"\nlobes of a new roughness and index (host, NumPy): median {np.median(cpu):.3f} s CPU")
    print(load_average())
    write_csv("bench_mesh_shading.csv", rows)


if __name__ == "__main__":
    main()
