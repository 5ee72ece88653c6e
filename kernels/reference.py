"""Slow NumPy reference renderer: brute force over all particles, no grid, float64.

It follows the same ray-marching rules as ``cl/render.cl`` (same rays, jitter, compositing)
but evaluates every SPH sum over every particle, so the grid, the sorting and the OpenCL
code are checked against something that shares none of them. Small inputs only.
"""
from __future__ import annotations

import numpy as np

from .device import MAX_PHASES
from .grid import grid_layout
from .renderer import Region, Renderer
from .scene import Camera, ParticleSet, PhaseMaterial, RenderSettings, pack_materials
from .sph import kernel_functions, kernel_support, rng_key, rng_uniform


def camera_rays(camera: Camera, width: int, height: int, region: Region, local_from_world: np.ndarray):
    """Per-pixel local origins, local directions and (t0, t1) clip ranges, as render.cl."""
    ys, xs = np.mgrid[region.y:region.y + region.h, region.x:region.x + region.w]
    u = (xs + 0.5) / width
    v = (ys + 0.5) / height
    fwd = camera.forward / np.linalg.norm(camera.forward)
    p = camera.frame_corner + u[..., None] * camera.frame_u + v[..., None] * camera.frame_v
    if camera.orthographic:
        o = p - ((p - camera.origin) @ fwd)[..., None] * fwd
        d = np.broadcast_to(fwd, p.shape)
        t0 = np.full(u.shape, camera.clip_start)
        t1 = np.full(u.shape, min(camera.clip_end, 3e38))
    else:
        o = np.broadcast_to(camera.origin, p.shape)
        d = p - camera.origin
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        c = d @ fwd
        t0, t1 = camera.clip_start / c, min(camera.clip_end, 3e38) / c
    m = local_from_world
    o_l = o @ m[:3, :3].T + m[:3, 3]
    d_l = d @ m[:3, :3].T
    pixel = (ys * width + xs).astype(np.uint32)
    return o_l.reshape(-1, 3), d_l.reshape(-1, 3), t0.reshape(-1), t1.reshape(-1), pixel.reshape(-1)


def clip_box(o, d, lo, hi, t0, t1):
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        a = (lo - o) * inv
        b = (hi - o) * inv
    tmin = np.fmax.reduce(np.fmin(a, b), axis=1)
    tmax = np.fmin.reduce(np.fmax(a, b), axis=1)
    return np.fmax(tmin, t0), np.fmin(tmax, t1)


def densities(particles: ParticleSet, support: float, kernel: str, x: np.ndarray):
    """Per-phase densities (n, MAX_PHASES) at points x by brute force."""
    w_fn, _ = kernel_functions(kernel)
    pos = particles.positions.astype(np.float64)
    rho = np.zeros((len(x), MAX_PHASES))
    for start in range(0, len(x), 256):
        r = np.linalg.norm(x[start:start + 256, None, :] - pos[None], axis=-1)
        w = w_fn(r, support) * particles.mass[None, :]
        for k in range(len(particles.phase_values)):
            rho[start:start + 256, k] = w[:, particles.phase_slot == k].sum(axis=1)
    return rho


def density_gradients(particles: ParticleSet, support: float, kernel: str, x: np.ndarray, slot: int):
    """grad rho(slot, x) by brute force: (n, 3)."""
    _, dw_fn = kernel_functions(kernel)
    sel = particles.phase_slot == slot
    pos = particles.positions[sel].astype(np.float64)
    m = particles.mass[sel]
    d = x[:, None, :] - pos[None]
    r = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.where(r[..., None] > 0, (m * dw_fn(r, support))[..., None] * d / r[..., None], 0.0)
    return g.sum(axis=1)


def render_reference(particles: ParticleSet, camera: Camera, materials: list[PhaseMaterial],
                     settings: RenderSettings, width: int, height: int, region: Region | None = None):
    """RGBA (h, w, 4) by the rules of render_pass, brute force."""
    region = region or Region.full(width, height)
    support = kernel_support(settings.kernel, particles.support_radius)
    _, _, box_lo, box_hi = grid_layout(particles.positions, support)
    table = pack_materials(materials).astype(np.float64)
    emit = table[0::2]
    absorb, visible = table[1::2, 0], table[1::2, 1] > 0.5
    o, d, t0, t1 = camera_rays(camera, width, height, region, np.linalg.inv(particles.local_to_world))[:4]
    pixel = camera_rays(camera, width, height, region, np.eye(4))[4]
    t0, t1 = clip_box(o, d, box_lo[:3].astype(np.float64), box_hi[:3].astype(np.float64), t0, t1)
    dt = settings.step_size * support / np.linalg.norm(d, axis=1)
    accum = np.zeros((len(o), 4))
    for p in range(settings.samples):
        jitter = rng_uniform(rng_key(pixel, p, settings.seed), 0).astype(np.float64)
        radiance = np.zeros((len(o), 3))
        trans = np.ones(len(o))
        prev_phase = np.full(len(o), -1)
        prev_sigma = np.zeros(len(o))
        prev_q = np.zeros((len(o), 3))
        t_prev = t0.copy()
        alive = t0 < t1
        step = 0
        while alive.any():
            ti = t0 + (step + jitter) * dt
            alive &= ti < t1
            idx = np.nonzero(alive)[0]
            if len(idx) == 0:
                break
            rho = densities(particles, support, settings.kernel, o[idx] + ti[idx, None] * d[idx])
            rho_max = rho.max(axis=1)
            phase = np.where(rho_max > 0, rho.argmax(axis=1), -1)
            vis = (phase >= 0) & visible[np.maximum(phase, 0)]
            sigma = np.where(vis, absorb[np.maximum(phase, 0)] * rho_max, 0.0)
            q = np.where(vis[:, None], emit[np.maximum(phase, 0), :3] * (emit[np.maximum(phase, 0), 3] * rho_max)[:, None], 0.0)
            seg = ti[idx] - t_prev[idx]
            same = phase == prev_phase[idx]
            rad, tr = radiance[idx], trans[idx]
            # homogeneous: trapezoid; phase change: old phase half, new phase half
            s1 = np.where(same, 0.5 * (prev_sigma[idx] + sigma), prev_sigma[idx])
            q1 = np.where(same[:, None], 0.5 * (prev_q[idx] + q), prev_q[idx])
            l1 = np.where(same, seg, 0.5 * seg)
            rad, tr = _composite(s1, q1, l1, rad, tr)
            l2 = np.where(same, 0.0, 0.5 * seg)
            rad, tr = _composite(sigma, q, l2, rad, tr)
            radiance[idx], trans[idx] = rad, tr
            prev_phase[idx], prev_sigma[idx], prev_q[idx], t_prev[idx] = phase, sigma, q, ti[idx]
            alive[idx[tr < settings.min_transmittance]] = False
            step += 1
        accum[:, :3] += radiance
        accum[:, 3] += trans
    rgba = Renderer._combine(accum.reshape(region.h, region.w, 4).astype(np.float32), settings.samples, settings)
    return rgba


def _composite(sigma, q, length, radiance, trans):
    tau = sigma * length
    a = np.exp(-tau)
    with np.errstate(invalid="ignore", divide="ignore"):
        seg = np.where((tau > 1e-6)[:, None], q * ((1 - a) / np.where(sigma > 0, sigma, 1))[:, None], q * length[:, None])
    return radiance + trans[:, None] * seg, trans * a


def column_density_reference(particles: ParticleSet, camera: Camera, width: int, height: int,
                             settings: RenderSettings | None = None, phase_slot: int = -1):
    """Column density (h, w) by the rules of the column_density kernel, brute force."""
    settings = settings or RenderSettings()
    region = Region.full(width, height)
    support = kernel_support(settings.kernel, particles.support_radius)
    _, _, box_lo, box_hi = grid_layout(particles.positions, support)
    o, d, t0, t1, _ = camera_rays(camera, width, height, region, np.linalg.inv(particles.local_to_world))
    pixel = camera_rays(camera, width, height, region, np.eye(4))[4]
    t0, t1 = clip_box(o, d, box_lo[:3].astype(np.float64), box_hi[:3].astype(np.float64), t0, t1)
    dt = settings.column_step * support / np.linalg.norm(d, axis=1)
    jitter = rng_uniform(rng_key(pixel, 0, settings.seed), 0).astype(np.float64)
    total = np.zeros(len(o))
    step = 0
    while True:
        ti = t0 + (step + jitter) * dt
        idx = np.nonzero(ti < t1)[0]
        if len(idx) == 0:
            break
        rho = densities(particles, support, settings.kernel, o[idx] + ti[idx, None] * d[idx])
        total[idx] += (rho.sum(axis=1) if phase_slot < 0 else rho[:, phase_slot]) * dt[idx]
        step += 1
    return total.reshape(height, width)
