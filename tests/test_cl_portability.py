"""What the kernels need of a driver beyond what PoCL checks (the suite runs on PoCL only;
docs/testing.md): functions every OpenCL C compiler can call, and work-groups every driver
allows."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

CL_DIR = Path(__file__).resolve().parents[1] / "kernels" / "cl"
# the largest work-group every OpenCL 1.2 driver of ours allows (Apple, AMD ROCm and most Intel
# GPUs stop at 256; NVIDIA at 1024, or fewer for a kernel with many registers)
PORTABLE_GROUP = 256


def test_no_function_is_a_bare_inline_definition():
    """OpenCL C follows C99: a function declared ``inline`` without ``static`` is an inline
    definition only, no callable copy is emitted, and a call the compiler does not inline is
    left to a symbol that does not exist (AMD ROCm: "unsupported call to function"; clang at
    -O2 left 12 in the render program). PoCL and Intel build with GNU89 semantics and hid it.
    Functions are plain (external) definitions, or ALWAYS_INLINE's static inline ones."""
    bare = [f"{path.name}:{n}: {line.strip()[:60]}" for path in sorted(CL_DIR.glob("*.cl"))
            for n, line in enumerate(path.read_text().splitlines(), 1)
            if re.match(r"\s*(__)?inline\b", line) or re.match(r"\s*#define\s+\w+\s+.*(?<!static )\binline\b", line)]
    assert bare == []


def test_no_launch_asks_for_more_than_a_portable_work_group(renderer, monkeypatch):
    """Every launch of a render with meshes, its grid and the meshes' BVH built on the device
    asks for work-groups of at most PORTABLE_GROUP items (the BVH build asked for 1024, which
    such drivers refuse: every render with meshes failed there)."""
    import pyopencl as cl

    from kernels.mesh import DeviceMesh, MeshMaterial, SceneMeshes, build_device_mesh, make_mesh_set
    from kernels.scene import Camera, PhaseMaterial, RenderSettings, make_particle_set
    asked = []
    enqueue = cl.enqueue_nd_range_kernel

    def recording(queue, kernel, global_size, local_size, *args, **kwargs):
        asked.append((kernel.function_name, None if local_size is None else int(np.prod(local_size))))
        return enqueue(queue, kernel, global_size, local_size, *args, **kwargs)
    monkeypatch.setattr(cl, "enqueue_nd_range_kernel", recording)
    rng = np.random.default_rng(2)
    ps = make_particle_set(rng.uniform(-1, 1, (3000, 3)), 0.3)
    grid = renderer.prepare(ps)
    centres = rng.uniform(-1.5, 1.5, (3000, 1, 3))
    mesh = make_mesh_set((centres + rng.normal(0, 0.05, (3000, 3, 3))).reshape(-1, 3),
                         np.arange(9000).reshape(-1, 3))
    device_mesh = build_device_mesh(renderer.device, mesh)
    assert isinstance(device_mesh, DeviceMesh)
    meshes = SceneMeshes(device_mesh, [MeshMaterial()])
    camera = Camera.look_at((0, -5, 1), (0, 0, 0), fov_deg=40, aspect=1.0)
    renderer.render(grid, ps, camera, [PhaseMaterial((1, 1, 1), 0.1, 0.3)], RenderSettings(samples=1), 24, 24,
                    meshes=meshes)
    names = {name for name, _ in asked}
    assert {"mesh_build_morton", "mesh_build_tree", "mesh_build_gather", "mesh_build_compact", "render_pass",
            "grid_cells"} <= names
    too_big = sorted({(name, size) for name, size in asked if size is not None and size > PORTABLE_GROUP})
    assert too_big == []
