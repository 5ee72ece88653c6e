"""Test probes: single steps of the renderer run on the device (the sampler's row selection,
the interface search, the phase function, the shadow optical depth, the grid's neighbour
sets), for tests. The kernels are in cl/probes.cl; nothing in a render uses them."""
from __future__ import annotations

import numpy as np

from .bindings import launch
from .device import build_program, upload_points
from .grid import GridParticles
from .renderer import Renderer, _local_from_world, _sampling
from .scene import (ParticleSet, RenderSettings, pack_lights, pack_materials, pack_transfer_functions,
                    resolve_materials)


def _program(renderer: Renderer, kernel: str, per_particle_support: bool = False):
    return build_program(renderer.device, "probes", renderer.program_defines(kernel, per_particle_support))


def neighbour_fingerprints(renderer: Renderer, grid: GridParticles, points_local: np.ndarray) -> np.ndarray:
    """(n, 4) uint32: count, sum and xor of the original indices of the particles within
    the support of each point, found through the grid, and the particles read to find them
    (for tests)."""
    import pyopencl as cl

    n = len(points_local)
    ctx, q = renderer.device.context, renderer.device.queue
    pbuf = upload_points(renderer.device, points_local)
    out = np.empty((n, 4), np.uint32)
    obuf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
    launch(_program(renderer, "CUBIC_SPLINE").grid_neighbour_fingerprint, q, (n,), None, **grid.particle_values(),
           sorted_index=grid.sorted_index, queries=pbuf, n_queries=np.uint32(n), result=obuf)
    cl.enqueue_copy(q, out, obuf)
    q.finish()
    return out


def row_selection(renderer: Renderer, count: int, p: float, items: int = 64, passes: int = 256, seed: int = 0,
                        local_size: int = 16) -> np.ndarray:
    """(passes, items, 3) float32 (first, stride, taken) of the systematic samples the sampler
    takes from one row of ``count`` particles, for work-groups of ``local_size`` (for tests)."""
    import pyopencl as cl

    out = np.empty((passes, items, 4), np.float32)
    buf = cl.Buffer(renderer.device.context, cl.mem_flags.WRITE_ONLY, out.nbytes)
    launch(_program(renderer, "CUBIC_SPLINE").probe_row_selection, renderer.device.queue, (items, passes),
           (local_size, 1), p=np.float32(p), count=np.uint32(count), seed=np.uint32(seed), out=buf)
    cl.enqueue_copy(renderer.device.queue, out, buf)
    renderer.device.queue.finish()
    return out[..., :3]

def interfaces(renderer: Renderer, grid: GridParticles, origins, directions, t_a, t_b, target_slot: int,
                     steps: int = 2, materials=(), free_surface_level: float = 0.5):
    """Interface points (n, 3), parameters (n,) and shading normals (n, 3) that the renderer's
    bisection finds between t_a and t_b on rays (local space), entering ``target_slot``."""
    import pyopencl as cl

    n = len(origins)
    o = np.zeros((n, 4), np.float32)
    d = np.zeros((n, 4), np.float32)
    o[:, :3], o[:, 3] = origins, t_a
    d[:, :3], d[:, 3] = directions, t_b
    ctx, q = renderer.device.context, renderer.device.queue
    mf = cl.mem_flags
    bo = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=o)
    bd = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=d)
    out = np.empty((n, 2, 4), np.float32)
    bout = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    table = pack_materials(resolve_materials(list(materials), grid.rest_density),
                           free_surface_level=free_surface_level)
    bm = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=table)
    launch(_program(renderer, grid.kernel, grid.per_particle_support).probe_interfaces, q, (n,), None,
           **grid.particle_values(), materials=bm, origins=bo, directions=bd, n_rays=np.uint32(n),
           target_phase=np.int32(target_slot), steps=np.int32(steps), out=bout)
    cl.enqueue_copy(q, out, bout)
    q.finish()
    return out[:, 0, :3], out[:, 0, 3], out[:, 1, :3]


def hg(renderer: Renderer, g: float, cos_theta) -> np.ndarray:
    """The device's Henyey-Greenstein phase function at cos_theta (for tests)."""
    import pyopencl as cl

    c = np.ascontiguousarray(cos_theta, np.float32)
    ctx, q = renderer.device.context, renderer.device.queue
    bc = cl.Buffer(ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=c)
    out = np.empty_like(c)
    bo = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
    launch(_program(renderer, "CUBIC_SPLINE").probe_hg, q, (len(c),), None, g=np.float32(g), cos_theta=bc,
           n=np.uint32(len(c)), out=bo)
    cl.enqueue_copy(q, out, bo)
    q.finish()
    return out


def hg_directions(renderer: Renderer, g: float, view, uniforms) -> np.ndarray:
    """(n, 3) directions toward the light that a volume sample's world shadow ray takes for
    each pair of uniforms, about the unit camera direction ``view`` (for tests)."""
    import pyopencl as cl

    u = np.ascontiguousarray(np.reshape(uniforms, (-1, 2)), np.float32)
    ctx, q = renderer.device.context, renderer.device.queue
    bu = cl.Buffer(ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=u)
    out = np.empty((len(u), 4), np.float32)
    bo = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
    launch(_program(renderer, "CUBIC_SPLINE").probe_hg_direction, q, (len(u),), None, g=np.float32(g),
           view=np.array([*view, 0.0], np.float32), uniforms=bu, n=np.uint32(len(u)), out=bo)
    cl.enqueue_copy(q, out, bo)
    q.finish()
    return out[:, :3]


def shadow_depth(renderer: Renderer, grid: GridParticles, particles: ParticleSet, materials, light, points_world,
                       settings: RenderSettings, p_range=(1.0, 1.0), factor: float = 1.0,
                       pass_index: int = 0):
    """Optical depth along shadow rays from world points toward ``light`` and the particles
    each ray read, sampled as a volume's shadow ray with p x factor (for tests)."""
    import pyopencl as cl

    ctx, q = renderer.device.context, renderer.device.queue
    mf = cl.mem_flags
    upload = lambda a: cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, np.float32))
    local_from_world = _local_from_world(particles)
    points_local = np.asarray(points_world) @ local_from_world[:3, :3].T + local_from_world[:3, 3]
    mats = resolve_materials(materials, grid.rest_density)
    bufs = [upload(pack_materials(mats, free_surface_level=settings.free_surface_level)),
            upload(pack_transfer_functions(mats))]
    n = len(points_world)
    out = np.empty(n, np.float32)
    acc = np.empty(n, np.uint32)
    bo, ba = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes), cl.Buffer(ctx, mf.WRITE_ONLY, acc.nbytes)
    m = local_from_world.astype(np.float32)
    launch(_program(renderer, grid.kernel, grid.per_particle_support).probe_shadow_depth, q, (n,), None,
           **grid.particle_values(), materials=bufs[0], tf=bufs[1], box_lo=grid.box_lo, box_hi=grid.box_hi,
           m0=m[0], m1=m[1], m2=m[2], lights=upload(pack_lights([light])),
           points_local=upload_points(renderer.device, points_local),
           points_world=upload_points(renderer.device, points_world), n=np.uint32(n),
           sampling=_sampling(p_range, settings.row_stride), factor=np.float32(factor),
           step_local=np.float32(settings.step_size * grid.support * settings.shadow_step),
           seed=np.uint32(settings.seed), pass_index=np.uint32(pass_index), out=bo, accesses=ba)
    cl.enqueue_copy(q, out, bo)
    cl.enqueue_copy(q, acc, ba)
    q.finish()
    return out, acc


def light_samples(renderer: Renderer, light, points_world, uniforms):
    """The device's light_at of ``light`` at world points, each with its pair of uniforms (an
    Area lamp's point): (n, 3) directions toward it, (n,) distances, (n, 3) irradiances on a
    surface facing it (for tests)."""
    import pyopencl as cl

    ctx, q = renderer.device.context, renderer.device.queue
    mf = cl.mem_flags
    n = len(points_world)
    upload = lambda a: cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, np.float32))
    direction, irradiance = np.empty((n, 4), np.float32), np.empty((n, 4), np.float32)
    bd, be = (cl.Buffer(ctx, mf.WRITE_ONLY, a.nbytes) for a in (direction, irradiance))
    launch(_program(renderer, "CUBIC_SPLINE").probe_light, q, (n,), None, lights=upload(pack_lights([light])),
           points_world=upload_points(renderer.device, points_world), uniforms=upload(np.reshape(uniforms, (n, 2))),
           n=np.uint32(n), direction=bd, irradiance=be)
    cl.enqueue_copy(q, direction, bd)
    cl.enqueue_copy(q, irradiance, be)
    q.finish()
    return direction[:, :3], direction[:, 3], irradiance[:, :3]
