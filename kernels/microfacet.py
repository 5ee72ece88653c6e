"""The Principled BSDF's specular lobes on meshes, with Cycles' conventions (Principled v2,
Blender 4.x and 5.x), on the host with NumPy: the per-material rows cl/mesh.cl shades with,
and a NumPy evaluation of the same model for the tests.

The model, as Cycles' Principled BSDF builds its closures (svm closure.h, bsdf_microfacet.h):

- Metallic m: a GGX lobe of weight m with the F82-Tint Fresnel: Schlick's of F0 = Base Color
  less b cos (1 - cos)^6, b set so that at cos = 1/7 (about 82 degrees) it is Schlick's times
  Specular Tint (b = 0 for a white tint); the rest is weighted 1 - m.
- Dielectric: a GGX lobe of the index eta, where Specular IOR Level scales
  F0 = ((IOR - 1) / (IOR + 1))^2 by 2 x level (0.5 leaves it; 0 removes the lobe) and eta is
  the index of that F0; its Fresnel rises from F0 x Specular Tint to 1 as the exact dielectric
  Fresnel of eta rises from F0 to 1 (the exact one for a white tint); under it the Lambertian
  Base Color, weighted by 1 - (the lobe's estimated albedo toward the viewer, its largest
  channel) (closure_layering_weight).
- GGX with alpha = Roughness^2, the height-correlated Smith G2 = 1 / (1 + L(v) + L(l)).
- Multiscatter GGX (the node's default distribution): each lobe's single-scattering value
  times 1 + Fms (1 - E(mu)) / E(mu), E the lobe's albedo with F = 1 toward the viewer (mu its
  cosine), Fms = Fss E_avg / (1 - Fss (1 - E_avg)) the multiple-bounce Fresnel of Kulla and
  Conty (2017), Fss the lobe's hemispherical-average Fresnel, E_avg = 2 int E(mu) mu dmu.
  (The metal's Fss is F0 + (1 - F0) / 21 - b / 126; the dielectric's the tinted rise at the
  exact Fresnel's average.) The diffuse under the dielectric then takes
  1 - E(mu) (1 + Fms (1 - E) / E) x F_est, with F_est = F0 x tint + (1 - F0 x tint) s(mu), s
  the mean of the Fresnel's normalised rise over the visible normals (Cycles'
  ggx_gen_schlick_ior_s table). With the GGX distribution the factors are 1 and the diffuse
  takes 1 - F_est.

Cycles reads E, E_avg and s from tables it precomputed by Monte Carlo over a grid of
roughness and mu; here they are integrated at the material's own roughness and index (a
quadrature over the GGX normal distribution), at MESH_SPECULAR_MU_NODES cosines of the view
that the kernel interpolates linearly, as Cycles does its tables. The same integrals give the
material's reflectance under a uniform world toward each view (the ambient term; for a tinted
metal without the clamp of its Fresnel to [0, 1], which only a strong tint reaches, at grazing
half-vectors).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .constants import (MESH_LAMP_FAR, MESH_LAMP_NEGLIGIBLE_AREA, MESH_LAMP_NODES, MESH_LAMP_WEIGHTS,
                        MESH_SINGULAR_ALPHA2, MESH_SPECULAR_MU_NODES)

#: the view cosine the first node is integrated at (mu = 0 would divide by zero)
MU_MIN = 1e-3
#: quadrature of the GGX normals: midpoints in the distribution's cumulative (u) and azimuth
QUADRATURE_U, QUADRATURE_PHI = 256, 96


def mu_nodes() -> np.ndarray:
    """The view cosines of a material's rows: MESH_SPECULAR_MU_NODES evenly from 0 to 1 (the
    first clamped to MU_MIN)."""
    return np.maximum(np.linspace(0.0, 1.0, MESH_SPECULAR_MU_NODES), MU_MIN)


def f0_from_ior(ior):
    return ((np.asarray(ior, np.float64) - 1.0) / (np.asarray(ior, np.float64) + 1.0)) ** 2


def ior_from_f0(f0):
    s = np.sqrt(np.clip(f0, 0.0, 0.99))
    return (1.0 + s) / (1.0 - s)


def specular_eta(ior: float, specular_ior_level: float) -> float:
    """The dielectric lobe's index: IOR, or where Specular IOR Level is not 0.5 the index of
    F0(IOR) x 2 level (inverted again for IOR < 1). 1.0: no lobe (level 0)."""
    ior = max(float(ior), 1e-5)
    level = max(float(specular_ior_level), 0.0)
    if level == 0.5:
        return ior
    eta = float(ior_from_f0(f0_from_ior(ior) * 2.0 * level))
    return 1.0 / eta if ior < 1.0 else eta


def fresnel_dielectric(cos_i, eta):
    """Unpolarised Fresnel reflectance of a smooth dielectric interface of relative index eta
    at incidence cosine cos_i (1 on total internal reflection)."""
    c = np.abs(np.asarray(cos_i, np.float64))
    g2 = eta * eta - 1.0 + c * c
    g = np.sqrt(np.maximum(g2, 0.0))
    a = (g - c) / np.maximum(g + c, 1e-30)
    b = (c * (g + c) - 1.0) / np.maximum(c * (g - c) + 1.0, 1e-30)
    return np.where(g2 <= 0.0, 1.0, 0.5 * a * a * (1.0 + b * b))


def fresnel_dielectric_average(eta: float) -> float:
    """Fss of a dielectric: 2 int F(mu) mu dmu, by the rational fits of Kulla and Conty
    (Revisiting Physically Based Shading at Imageworks, 2017), as Cycles evaluates it."""
    if eta < 1.0:
        return 0.997118 + eta * (0.1014 - eta * (0.965241 + eta * 0.130607))
    return (eta - 1.0) / (4.08567 + 1.00071 * eta)


def ggx_lambda(alpha2, cos):
    cos2 = np.maximum(np.asarray(cos, np.float64) ** 2, 1e-30)
    return 0.5 * (np.sqrt(1.0 + alpha2 * np.maximum(1.0 / cos2 - 1.0, 0.0)) - 1.0)


def ggx_distribution(alpha2, cos_h):
    return alpha2 / (np.pi * (1.0 + (alpha2 - 1.0) * np.asarray(cos_h, np.float64) ** 2) ** 2)


def _normals(alpha2: float):
    """Unit normals (N, 3) at the quadrature's nodes, distributed as D(h) cos(h): every node
    weighs 1 / N in an integral over D cos."""
    u = (np.arange(QUADRATURE_U) + 0.5) / QUADRATURE_U
    phi = (np.arange(QUADRATURE_PHI) + 0.5) / QUADRATURE_PHI * 2.0 * np.pi
    tan2 = alpha2 * u / (1.0 - u)
    cos_t = 1.0 / np.sqrt(1.0 + tan2)
    sin_t = np.sqrt(np.maximum(1.0 - cos_t ** 2, 0.0))
    ct, st = np.repeat(cos_t, len(phi)), np.repeat(sin_t, len(phi))
    p = np.tile(phi, len(u))
    return np.stack([st * np.cos(p), st * np.sin(p), ct], axis=1)


def lobe_integrals(roughness: float, eta: float, mu) -> dict:
    """Per view cosine mu (array) the GGX lobe's integrals over the lamps' hemisphere, single
    scattering, counting only reflections above the surface: ``E`` its albedo with F = 1,
    ``E_schlick`` with F = (1 - v.h)^5, ``E_f82`` with F = v.h (1 - v.h)^6 (the F82-Tint term),
    ``E_rise`` with F = (F(v.h) - F0) / (1 - F0) (F the exact dielectric Fresnel of eta, F0 its
    value at normal incidence), ``E_dielectric`` with F itself; ``s`` the mean of that rise over
    the visible normals (Cycles' estimate of the dielectric's albedo, F_est)."""
    alpha2 = float(roughness) ** 4
    h = _normals(alpha2)
    mu = np.atleast_1d(np.asarray(mu, np.float64))
    out = {k: np.zeros(len(mu)) for k in ("E", "E_schlick", "E_f82", "E_rise", "E_dielectric", "s")}
    f0 = float(f0_from_ior(eta))
    for i, m in enumerate(mu):
        v = np.array([np.sqrt(max(1.0 - m * m, 0.0)), 0.0, m])
        vh = h @ v
        cos_l = 2.0 * vh * h[:, 2] - m
        valid = (vh > 0.0) & (cos_l > 0.0)
        lam_v = ggx_lambda(alpha2, m)
        g2 = 1.0 / (1.0 + lam_v + ggx_lambda(alpha2, np.where(valid, cos_l, 1.0)))
        # f cos_l dw_l = D G2 / (4 mu) x 4 (v.h) dw_h, integrated against D cos(h) dw_h
        w = np.where(valid, g2 * vh / (m * h[:, 2]), 0.0)
        # the visible normals' density over D cos(h): G1(v) (v.h) / (mu cos(h))
        w_visible = np.where(valid, vh / ((1.0 + lam_v) * m * h[:, 2]), 0.0)
        fresnel = fresnel_dielectric(vh, eta)
        rise = np.clip((fresnel - f0) / (1.0 - f0), 0.0, 1.0) if f0 < 1.0 else np.ones_like(vh)
        c = np.clip(vh, 0.0, 1.0)
        out["E"][i] = w.mean()
        out["E_schlick"][i] = (w * (1.0 - c) ** 5).mean()
        out["E_f82"][i] = (w * c * (1.0 - c) ** 6).mean()
        out["E_rise"][i] = (w * rise).mean()
        out["E_dielectric"][i] = (w * fresnel).mean()
        out["s"][i] = (w_visible * rise).mean()
    return out


def multiple_bounce_fresnel(f_average, e_average: float):
    """Fms = Fss E_avg / (1 - Fss (1 - E_avg))."""
    f = np.asarray(f_average, np.float64)
    return f * e_average / (1.0 - f * (1.0 - e_average))


def f82_tint_b(f0, tint):
    """The F82-Tint model's b: Schlick's F(1/7) x (1 - tint) x 7 / (6/7)^6, so that
    F(1/7) = Schlick's F(1/7) x tint (Kutz et al., Novel aspects of the Adobe Standard
    Material, 2021)."""
    f = 6.0 / 7.0
    schlick = f0 + (1.0 - f0) * f ** 5
    return schlick * (7.0 / f ** 6) * (1.0 - np.asarray(tint, np.float64))


@dataclass(frozen=True)
class Lobes:
    """A material's lobes as cl/mesh.cl reads them (kernels/mesh.py pack_mesh_materials):
    base (rgb, the diffuse albedo and the metal's F0), metallic, alpha2 (GGX alpha^2),
    eta (the dielectric's index, 1: no lobe), f0_exact (the exact Fresnel's value at normal
    incidence, where the dielectric's rise starts), dielectric_f0 (rgb, F0 x Specular Tint),
    metal_b (rgb, F82-Tint's b), metal_fms and dielectric_fms (rgb, the multiple-bounce
    Fresnel; 0 with GGX), and per view cosine node (MESH_SPECULAR_MU_NODES, 5):
    the reflectance under a uniform white world (rgb), the diffuse's weight, and the
    multiscatter's (1 - E) / E (0 with GGX)."""
    base: np.ndarray
    metallic: float
    alpha2: float
    eta: float
    f0_exact: float
    dielectric_f0: np.ndarray
    metal_b: np.ndarray
    metal_fms: np.ndarray
    dielectric_fms: np.ndarray
    nodes: np.ndarray


def principled_lobes(base_color, roughness: float = 0.5, metallic: float = 0.0, ior: float = 1.5,
                     specular_ior_level: float = 0.5, specular_tint=(1.0, 1.0, 1.0),
                     multiscatter: bool = True) -> Lobes:
    """The Lobes of a Principled BSDF's inputs (the module docstring says how)."""
    roughness = float(np.clip(roughness, 0.0, 1.0))
    metallic = float(np.clip(metallic, 0.0, 1.0))
    base = np.clip(np.asarray(base_color, np.float64)[:3], 0.0, 1.0)
    tint = np.maximum(np.asarray(specular_tint, np.float64)[:3], 0.0)
    eta = specular_eta(ior, specular_ior_level)
    has_dielectric = eta != 1.0
    n = MESH_SPECULAR_MU_NODES
    zero = np.zeros(3)
    if not has_dielectric and metallic <= 0.0:
        # Lambertian: no lobe, the diffuse unweighted (nothing to integrate)
        nodes = np.tile(np.r_[base, 1.0, 0.0], (n, 1))
        return Lobes(base, 0.0, roughness ** 4, 1.0, 0.0, zero, zero, zero, zero, nodes)
    integrals, e_average = _integrals(roughness, float(eta) if has_dielectric else 1.5, bool(multiscatter))
    e = integrals["E"]
    missing = (1.0 - e) / np.maximum(e, 1e-6) if multiscatter else np.zeros(n)
    metal_b = zero if np.all(tint >= 1.0) else f82_tint_b(base, np.minimum(tint, 1.0))
    metal_fms = zero
    if multiscatter:
        metal_fms = multiple_bounce_fresnel(base + (1.0 - base) / 21.0 - metal_b / 126.0, e_average)
    metal = ((base * e[:, None] + (1.0 - base) * integrals["E_schlick"][:, None] - metal_b * integrals["E_f82"][:, None])
             * (1.0 + metal_fms * missing[:, None]))
    f0_exact = float(f0_from_ior(eta)) if has_dielectric else 0.0
    dielectric_f0 = np.clip(f0_exact * tint, 0.0, 1.0) if has_dielectric else zero
    dielectric_fms = zero
    diffuse = np.ones(n)
    coat = np.zeros((n, 3))
    if has_dielectric:
        if multiscatter:
            rise = np.clip((fresnel_dielectric_average(eta) - f0_exact) / (1.0 - f0_exact), 0.0, 1.0)
            dielectric_fms = multiple_bounce_fresnel(dielectric_f0 + (1.0 - dielectric_f0) * rise, e_average)
        gain = 1.0 + dielectric_fms * missing[:, None]
        # the exact rise from F0 x tint to 1: F0 x tint x (E - E_rise) + E_rise
        coat = (dielectric_f0 * (e - integrals["E_rise"])[:, None] + integrals["E_rise"][:, None]) * gain
        estimate = dielectric_f0 + (1.0 - dielectric_f0) * integrals["s"][:, None]
        if multiscatter:
            estimate = estimate * e[:, None] * gain
        diffuse = np.clip(1.0 - estimate.max(axis=1), 0.0, 1.0)
    reflectance = metallic * metal + (1.0 - metallic) * (diffuse[:, None] * base + coat)
    nodes = np.concatenate([reflectance, diffuse[:, None], missing[:, None]], axis=1)
    return Lobes(base, metallic, roughness ** 4, float(eta), f0_exact, dielectric_f0, metal_b, metal_fms,
                 dielectric_fms, nodes)


@functools.lru_cache(maxsize=256)
def _integrals(roughness: float, eta: float, multiscatter: bool):
    """(lobe_integrals at mu_nodes(), E_avg or 1 without multiscatter), kept per roughness and
    index: a frame's materials are packed anew each frame, and these take 0.05 s of CPU per
    material; nothing else of the material enters them. E_avg = 2 int E(mu) mu dmu by the
    trapezoid rule over the nodes (within 4e-4 of 256 midpoints)."""
    integrals = lobe_integrals(roughness, eta, mu_nodes())
    if not multiscatter:
        return integrals, 1.0
    y = integrals["E"] * np.linspace(0.0, 1.0, MESH_SPECULAR_MU_NODES)
    return integrals, float(2.0 * (y.sum() - 0.5 * (y[0] + y[-1])) / (MESH_SPECULAR_MU_NODES - 1))


def _at_view(nodes: np.ndarray, mu: float) -> np.ndarray:
    """The nodes' values at view cosine mu, linearly between them (as the kernel reads them)."""
    x = np.clip(mu, 0.0, 1.0) * (len(nodes) - 1)
    k = min(int(x), len(nodes) - 2)
    return nodes[k] + (x - k) * (nodes[k + 1] - nodes[k])


def reflectance(lobes: Lobes, mu: float) -> np.ndarray:
    """rgb: the share of a uniform white world's light the surface reflects toward a viewer
    at cosine mu (its ambient factor and its albedo pass)."""
    return _at_view(lobes.nodes, mu)[:3]


def ggx_disc_ratio(alpha2: float, t: float, radius: float) -> float:
    """GGX's slope distribution averaged over the disc of ``radius`` centred at slope
    distance t from the normal, over its value at t (cl/mesh.cl mesh_ggx_disc_ratio's twin:
    the inner disc's mass in closed form, the rings the disc cuts by Gauss-Legendre at
    MESH_LAMP_NODES in the lobe's cumulative; 1 where the disc is negligible)."""
    if radius * radius < MESH_LAMP_NEGLIGIBLE_AREA * alpha2 or t > MESH_LAMP_FAR * radius:
        return 1.0
    inner = max(radius - t, 0.0)
    mass = inner * inner / (alpha2 + inner * inner)
    r0, r1 = abs(t - radius), t + radius
    u0, u1 = r0 * r0 / (alpha2 + r0 * r0), r1 * r1 / (alpha2 + r1 * r1)
    half, mid = 0.5 * (u1 - u0), 0.5 * (u1 + u0)
    if half > 0.0 and t > 0.0:
        u = mid + half * np.asarray(MESH_LAMP_NODES)
        r2 = alpha2 * u / np.maximum(1.0 - u, 1e-30)
        c = np.clip((r2 + t * t - radius * radius) / (2.0 * np.sqrt(r2) * t), -1.0, 1.0)
        mass += half * float(np.dot(MESH_LAMP_WEIGHTS, np.arccos(c))) / np.pi
    return mass * (alpha2 + t * t) ** 2 / (radius * radius * alpha2)


def lamp_radiance(lobes: Lobes, n, v, l, irradiance, spread: float = 0.0) -> np.ndarray:
    """rgb radiance toward unit direction v of a surface of unit normal n lit from unit
    direction l by ``irradiance`` (rgb, normal incidence) from a lamp of angular radius
    ``spread``: the lobes and the diffuse as the module docstring says, D averaged over the
    lamp's disc as cl/mesh.cl mesh_lamp_radiance says; its NumPy twin."""
    n, v, l = (np.asarray(a, np.float64) for a in (n, v, l))
    mu, cos_l = float(n @ v), float(n @ l)
    if cos_l <= 0.0:
        return np.zeros(3)
    node = _at_view(lobes.nodes, mu)
    diffuse, missing = node[3], node[4]
    out = (1.0 - lobes.metallic) * diffuse * lobes.base / np.pi * cos_l
    alpha2 = lobes.alpha2
    if alpha2 > MESH_SINGULAR_ALPHA2 and mu > 0.0:
        h = v + l
        h /= np.linalg.norm(h)
        vh = max(float(v @ h), 0.0)
        g2 = 1.0 / (1.0 + ggx_lambda(alpha2, mu) + ggx_lambda(alpha2, cos_l))
        nh = float(n @ h)
        lobe = ggx_distribution(alpha2, nh) * g2 / (4.0 * mu)      # x cos_l / cos_l
        if spread > 0.0:
            a = 0.5 * spread
            b = a / max(vh, 1e-6)
            radius = np.sqrt(np.sqrt((alpha2 + a * a) * (alpha2 + b * b)) - alpha2)
            lobe *= ggx_disc_ratio(alpha2, np.sqrt(max(1.0 - nh * nh, 0.0)) / max(nh, 1e-6), radius)
        s = 1.0 - vh
        metal = np.clip(lobes.base + (1.0 - lobes.base) * s ** 5 - lobes.metal_b * vh * s ** 6, 0.0, 1.0)
        out = out + lobes.metallic * lobe * metal * (1.0 + lobes.metal_fms * missing)
        if lobes.eta != 1.0:
            rise = float(np.clip((fresnel_dielectric(vh, lobes.eta) - lobes.f0_exact) / (1.0 - lobes.f0_exact), 0.0, 1.0))
            fresnel = lobes.dielectric_f0 + (1.0 - lobes.dielectric_f0) * rise
            out = out + (1.0 - lobes.metallic) * lobe * fresnel * (1.0 + lobes.dielectric_fms * missing)
    return out * np.asarray(irradiance, np.float64)
