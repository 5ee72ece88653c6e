"""The Principled BSDF's specular lobes on meshes, with Cycles' conventions (Principled v2,
Blender 4.x and 5.x), on the host with NumPy: the per-material rows cl/mesh.cl shades with,
and a NumPy evaluation of the same model for the tests.

The model, as Cycles' Principled BSDF builds its closures (svm closure.h, bsdf_microfacet.h):

- Metallic m: a GGX lobe of weight m whose Fresnel is Schlick's with F0 = Base Color (the
  F82-Tint model with a white Specular Tint, whose extra term is then zero); the rest is
  weighted 1 - m.
- Dielectric: a GGX lobe with the real dielectric Fresnel of the index eta, where Specular
  IOR Level scales F0 = ((IOR - 1) / (IOR + 1))^2 by 2 x level (0.5 leaves it; 0 removes the
  lobe) and eta is the index of that F0; under it the Lambertian Base Color, weighted by
  1 - (the lobe's estimated albedo toward the viewer) (closure_layering_weight).
- GGX with alpha = Roughness^2, the height-correlated Smith G2 = 1 / (1 + L(v) + L(l)).
- Multiscatter GGX (the node's default distribution): each lobe's single-scattering value
  times 1 + Fms (1 - E(mu)) / E(mu), E the lobe's albedo with F = 1 toward the viewer (mu its
  cosine), Fms = Fss E_avg / (1 - Fss (1 - E_avg)) the multiple-bounce Fresnel of Kulla and
  Conty (2017), Fss the lobe's hemispherical-average Fresnel, E_avg = 2 int E(mu) mu dmu.
  The diffuse under the dielectric then takes 1 - E(mu) (1 + Fms (1 - E) / E) x F_est, with
  F_est = F0 + (1 - F0) s(mu), s the mean of the Fresnel's normalised rise over the visible
  normals (Cycles' ggx_gen_schlick_ior_s table). With the GGX distribution the factors are 1
  and the diffuse takes 1 - F_est.

Cycles reads E, E_avg and s from tables it precomputed by Monte Carlo over a grid of
roughness and mu; here they are integrated per material at its own roughness (a quadrature
over the GGX normal distribution), at MESH_SPECULAR_MU_NODES cosines of the view that the
kernel interpolates linearly, as Cycles does its tables.
"""
from __future__ import annotations

import functools

import numpy as np

from .constants import MESH_SINGULAR_ALPHA2, MESH_SPECULAR_MU_NODES

#: the view cosine of the first node (mu = 0 would divide by zero; the kernel clamps to it)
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
    """Per view cosine mu (array) the GGX lobe's integrals over the lamps' hemisphere:
    ``E`` its albedo with F = 1, ``E_schlick`` with F = (1 - v.h)^5, ``E_dielectric`` with
    the dielectric Fresnel of eta; ``s`` the mean of (F(v.h) - F0) / (1 - F0) over the
    visible normals (for F_est); every one single scattering, counting only reflections above
    the surface."""
    alpha2 = float(roughness) ** 4
    h = _normals(alpha2)
    mu = np.atleast_1d(np.asarray(mu, np.float64))
    out = {k: np.zeros(len(mu)) for k in ("E", "E_schlick", "E_dielectric", "s")}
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
        out["E"][i] = w.mean()
        out["E_schlick"][i] = (w * (1.0 - np.clip(vh, 0.0, 1.0)) ** 5).mean()
        out["E_dielectric"][i] = (w * fresnel).mean()
        out["s"][i] = (w_visible * rise).mean()
    return out


def average_albedo(roughness: float, n: int = 64) -> float:
    """E_avg = 2 int E(mu) mu dmu (midpoints in mu)."""
    mu = (np.arange(n) + 0.5) / n
    return float(2.0 * (lobe_integrals(roughness, 1.5, mu)["E"] * mu).mean())


def multiple_bounce_fresnel(f_average, e_average: float):
    """Fms = Fss E_avg / (1 - Fss (1 - E_avg))."""
    f = np.asarray(f_average, np.float64)
    return f * e_average / (1.0 - f * (1.0 - e_average))


def specular_rows(base_color, roughness: float, metallic: float, eta: float, multiscatter: bool):
    """What cl/mesh.cl needs of a material's lobes: (constants, rows) with constants a dict of
    ``alpha2`` (alpha^2), ``metal_fms`` (rgb), ``dielectric_fms``, and rows
    (MESH_SPECULAR_MU_NODES, 4) = (E, E_schlick, E_dielectric, the diffuse's weight) at
    mu_nodes(). Without a dielectric lobe (eta 1) E_dielectric is 0 and the diffuse weighs 1."""
    roughness = float(np.clip(roughness, 0.0, 1.0))
    base = np.clip(np.asarray(base_color, np.float64)[:3], 0.0, 1.0)
    mu = mu_nodes()
    if eta == 1.0 and metallic <= 0.0:
        # Lambertian: no lobe, the diffuse unweighted (nothing to integrate)
        rows = np.tile([1.0, 0.0, 0.0, 1.0], (len(mu), 1))
        return {"alpha2": roughness ** 4, "metal_fms": np.zeros(3), "dielectric_fms": 0.0}, rows
    has_dielectric = eta != 1.0
    integrals, e_average = _integrals(roughness, float(eta) if has_dielectric else 1.5, bool(multiscatter))
    e = integrals["E"]
    missing = (1.0 - e) / np.maximum(e, 1e-6)
    metal_fms = multiple_bounce_fresnel(base + (1.0 - base) / 21.0, e_average) if multiscatter else np.zeros(3)
    dielectric_fms = 0.0
    diffuse = np.ones(len(mu))
    e_dielectric = np.zeros(len(mu))
    if has_dielectric:
        e_dielectric = integrals["E_dielectric"]
        f0 = float(f0_from_ior(eta))
        estimate = f0 + (1.0 - f0) * integrals["s"]
        if multiscatter:
            dielectric_fms = float(multiple_bounce_fresnel(fresnel_dielectric_average(eta), e_average))
            estimate = estimate * e * (1.0 + dielectric_fms * missing)
        diffuse = np.clip(1.0 - estimate, 0.0, 1.0)
    rows = np.stack([e, integrals["E_schlick"], e_dielectric, diffuse], axis=1)
    return {"alpha2": roughness ** 4, "metal_fms": metal_fms, "dielectric_fms": dielectric_fms}, rows


@functools.lru_cache(maxsize=256)
def _integrals(roughness: float, eta: float, multiscatter: bool):
    """(lobe_integrals at mu_nodes(), E_avg or 1 without multiscatter), kept per roughness and
    index: a frame's materials are packed anew each frame, and these take a tenth of a second
    of CPU per material; nothing else of the material enters them."""
    return lobe_integrals(roughness, eta, mu_nodes()), (average_albedo(roughness) if multiscatter else 1.0)


def _at_view(rows: np.ndarray, mu: float) -> np.ndarray:
    """The rows at view cosine mu, linearly between the nodes (as the kernel reads them)."""
    x = np.clip(mu, 0.0, 1.0) * (len(rows) - 1)
    k = min(int(x), len(rows) - 2)
    return rows[k] + (x - k) * (rows[k + 1] - rows[k])


def reflectance(base_color, metallic, eta, constants, rows, mu: float, multiscatter: bool) -> np.ndarray:
    """rgb: the share of a uniform white world's light the surface reflects toward a viewer
    at cosine mu (its ambient factor and its albedo pass)."""
    base = np.clip(np.asarray(base_color, np.float64)[:3], 0.0, 1.0)
    e, e_schlick, e_dielectric, diffuse = _at_view(rows, mu)
    missing = (1.0 - e) / max(e, 1e-6) if multiscatter else 0.0
    metal = (base * e + (1.0 - base) * e_schlick) * (1.0 + constants["metal_fms"] * missing)
    dielectric = e_dielectric * (1.0 + constants["dielectric_fms"] * missing)
    return metallic * metal + (1.0 - metallic) * (diffuse * base + dielectric)


def lamp_radiance(base_color, metallic, eta, constants, rows, n, v, l, irradiance, multiscatter: bool):
    """rgb radiance toward unit direction v of a surface of unit normal n lit from unit
    direction l by ``irradiance`` (rgb, normal incidence): the lobes and the diffuse as the
    module docstring says, the NumPy twin of cl/mesh.cl mesh_lamp_radiance."""
    n, v, l = (np.asarray(a, np.float64) for a in (n, v, l))
    base = np.clip(np.asarray(base_color, np.float64)[:3], 0.0, 1.0)
    mu, cos_l = float(n @ v), float(n @ l)
    if cos_l <= 0.0:
        return np.zeros(3)
    row = _at_view(rows, mu)
    e, diffuse = row[0], row[3]
    out = (1.0 - metallic) * diffuse * base / np.pi * cos_l
    alpha2 = constants["alpha2"]
    if alpha2 > MESH_SINGULAR_ALPHA2 and mu > 0.0:
        h = v + l
        h /= np.linalg.norm(h)
        vh = max(float(v @ h), 0.0)
        g2 = 1.0 / (1.0 + ggx_lambda(alpha2, mu) + ggx_lambda(alpha2, cos_l))
        lobe = ggx_distribution(alpha2, float(n @ h)) * g2 / (4.0 * mu)      # x cos_l / cos_l
        missing = (1.0 - e) / max(e, 1e-6) if multiscatter else 0.0
        schlick = base + (1.0 - base) * (1.0 - vh) ** 5
        out = out + metallic * lobe * schlick * (1.0 + constants["metal_fms"] * missing)
        if eta != 1.0:
            out = out + (1.0 - metallic) * lobe * float(fresnel_dielectric(vh, eta)) * (
                1.0 + constants["dielectric_fms"] * missing)
    return out * np.asarray(irradiance, np.float64)
