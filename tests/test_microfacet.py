"""kernels/microfacet.py, the Principled BSDF's lobes on meshes, against independent
integrals: its quadrature of the GGX lobe's albedo equals a brute-force integral of the BRDF
over the lamps' hemisphere; with Multiscatter GGX a white metal reflects all of a white world
(the furnace test Cycles' energy compensation passes) and a white dielectric-over-diffuse
nearly all; Specular IOR Level 0.5 leaves the IOR, 0 removes the lobe."""
import numpy as np
import pytest

from kernels import microfacet


def brute_force_albedo(roughness, mu, fresnel=lambda vh: 1.0, n=1500):
    """int f cos dw over the hemisphere on a midpoint grid in (cos, azimuth)."""
    a2 = roughness ** 4
    c = (np.arange(n) + 0.5) / n
    phi = (np.arange(n) + 0.5) / n * 2 * np.pi
    cl, ph = np.meshgrid(c, phi, indexing="ij")
    sl = np.sqrt(1 - cl ** 2)
    l = np.stack([sl * np.cos(ph), sl * np.sin(ph), cl], -1)
    v = np.array([np.sqrt(1 - mu * mu), 0.0, mu])
    h = l + v
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    g2 = 1 / (1 + microfacet.ggx_lambda(a2, mu) + microfacet.ggx_lambda(a2, cl))
    f = microfacet.ggx_distribution(a2, h[..., 2]) * g2 / (4 * mu * cl) * fresnel(h @ v)
    return float((f * cl).mean() * 2 * np.pi)


@pytest.mark.parametrize("roughness, mu", [(1.0, 1.0), (1.0, 0.3), (0.6, 0.5), (0.5, 0.8)])
def test_the_lobe_albedo_is_the_brdf_integrated_over_the_hemisphere(roughness, mu):
    got = microfacet.lobe_integrals(roughness, 1.5, [mu])
    assert abs(got["E"][0] / brute_force_albedo(roughness, mu) - 1) < 2e-3
    fresnel = lambda vh: microfacet.fresnel_dielectric(vh, 1.5)
    assert abs(got["E_dielectric"][0] / brute_force_albedo(roughness, mu, fresnel) - 1) < 2e-3


def test_the_dielectric_fresnel_is_f0_at_normal_incidence_and_one_at_grazing():
    assert abs(microfacet.fresnel_dielectric(1.0, 1.5) - 0.04) < 1e-12
    assert microfacet.fresnel_dielectric(0.0, 1.5) == pytest.approx(1.0)
    # the rational fit of Fss against 2 int F mu dmu (0.0895 against 0.0918: the fit is that close)
    mu = (np.arange(20000) + 0.5) / 20000
    assert abs(microfacet.fresnel_dielectric_average(1.5) - 2 * (microfacet.fresnel_dielectric(mu, 1.5) * mu).mean()) < 3e-3


def test_specular_ior_level_scales_f0():
    assert microfacet.specular_eta(1.5, 0.5) == 1.5
    assert microfacet.specular_eta(1.5, 0.0) == pytest.approx(1.0)
    assert microfacet.f0_from_ior(microfacet.specular_eta(1.5, 1.0)) == pytest.approx(0.08)


@pytest.mark.parametrize("roughness", [0.3, 0.6, 1.0])
def test_multiscatter_ggx_keeps_a_white_furnace_white(roughness):
    """A white metal under a white world reflects it all at every view; a white dielectric
    over a white diffuse within 3 % (Cycles' estimate of the coat's albedo is not exact);
    single-scattering GGX loses light."""
    for mu in (0.2, 0.5, 0.9):
        metal = microfacet.principled_lobes((1, 1, 1), roughness, metallic=1.0)
        np.testing.assert_allclose(microfacet.reflectance(metal, mu), 1.0, atol=2e-3)
        plastic = microfacet.principled_lobes((1, 1, 1), roughness)
        np.testing.assert_allclose(microfacet.reflectance(plastic, mu), 1.0, atol=0.03)
        single = microfacet.principled_lobes((1, 1, 1), roughness, metallic=1.0, multiscatter=False)
        assert microfacet.reflectance(single, mu)[0] < 0.99


def test_f82_tint_scales_schlick_at_82_degrees():
    """F82-Tint's b makes the metal's Fresnel at cos = 1/7 Schlick's times the tint."""
    f0, tint = np.array([0.9, 0.6, 0.3]), np.array([1.0, 0.5, 0.2])
    b = microfacet.f82_tint_b(f0, tint)
    c = 1 / 7
    schlick = f0 + (1 - f0) * (1 - c) ** 5
    np.testing.assert_allclose(schlick - b * c * (1 - c) ** 6, schlick * tint, rtol=1e-12)


def test_a_tinted_dielectric_at_normal_incidence_reflects_f0_times_the_tint():
    """Near a mirror (Roughness 0.05) seen from above, the coat reflects F0 x tint of a white
    world and the rest reaches the diffuse."""
    lobes = microfacet.principled_lobes((0, 0, 0), 0.05, specular_tint=(1.0, 0.5, 0.0))
    np.testing.assert_allclose(microfacet.reflectance(lobes, 1.0), [0.04, 0.02, 0.0], atol=1e-3)


def brute_force_disc_average(alpha2, t, radius, n=1500):
    x = (np.arange(n) + 0.5) / n * 2 - 1
    gx, gy = np.meshgrid(x, x)
    inside = gx ** 2 + gy ** 2 < 1
    s2 = (t + radius * gx) ** 2 + (radius * gy) ** 2
    slopes = lambda q: alpha2 / (np.pi * (alpha2 + q) ** 2)
    return slopes(s2)[inside].mean() / slopes(t * t)


@pytest.mark.parametrize("roughness", [0.05, 0.1, 0.3])
@pytest.mark.parametrize("radius", [0.0033, 0.02])
def test_the_lamp_disc_average_of_ggx_is_a_brute_force_average(roughness, radius):
    """The quadrature that widens a highlight by a lamp's disc, at the peak, on the disc's
    edge, beside it and far off (where it is skipped), within 0.3 % of a 1500^2-point average
    over the disc."""
    for t in (0.0, 0.5 * radius, radius, 2 * radius, 0.087, 0.3):
        got = microfacet.ggx_disc_ratio(roughness ** 4, t, radius)
        assert abs(got / brute_force_disc_average(roughness ** 4, t, radius) - 1) < 3e-3, (t, got)
