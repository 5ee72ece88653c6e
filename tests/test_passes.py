"""The compositor passes (kernels/passes.py): OpenCL against the NumPy reference, against
analytic depths and normals, their sums (mattes to alpha, light passes to Combined), and
their convergence with the sample count like Combined."""
import numpy as np
import pytest

from kernels.image_error import rms_error
from kernels.reference import render_reference
from kernels.scene import Camera, Light, PhaseMaterial, RenderSettings, make_particle_set, sampling_fields
from test_material_model import shell_ball, slab

S = 0.05                                     # lattice spacing of the analytic scenes
SUN = Light("SUN", (1.0, 0.9, 0.8), 2.0, (0.3, 0.2, -1.0))


def two_phase_scene(n=900, seed=5):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-1, 1, (n, 3)) * [1.0, 0.8, 0.6]
    phases = np.where(np.linalg.norm(pos - [0.2, 0, 0], axis=1) < 0.5, 7, 2)
    ps = make_particle_set(pos, 0.45, phases=phases, mass=rng.uniform(0.5, 1.5, n), attribute=pos[:, 2])
    ramp = np.array([[0.1, 0.2, 0.9, 0.4], [0.9, 0.8, 0.2, 1.0]])
    mats = [PhaseMaterial((0.2, 0.5, 1.0), 0.002, 0.003, scattering=0.003, surface_opacity=0.3,
                          surface_color=(0.9, 0.3, 0.2)),
            PhaseMaterial((1.0, 0.4, 0.1), 0.01, 0.02, surface_opacity=0.5, transfer=ramp)]
    return ps, mats


CAMERA = Camera.look_at((3.0, -3.5, 2.0), (0, 0, 0), fov_deg=45, aspect=24 / 18)


@pytest.fixture(scope="module")
def two_phase(renderer):
    ps, mats = two_phase_scene()
    st = RenderSettings(samples=2, seed=3, step_size=0.4, transparent=False, background=(0.1, 0.2, 0.3),
                        single_scattering=True, lights=[SUN])
    res = renderer.render(renderer.prepare(ps), ps, CAMERA, mats, st, 24, 18, passes=True)
    return ps, mats, st, res


def test_every_pass_equals_the_reference(two_phase):
    ps, mats, st, res = two_phase
    ref_rgba, ref = render_reference(ps, CAMERA, mats, st, 24, 18, passes=True)
    assert np.abs(res.rgba - ref_rgba).max() < 1e-3
    for name, value in ref.items():
        scale = max(float(np.abs(value).max()), 1e-6) if name != "depth" else 1.0
        assert np.abs(res.passes[name] - value).max() < 1e-3 * scale, name
    assert (ref["depth"] < 1e29).mean() > 0.2 and (ref["depth"] > 1e29).any()   # hits and misses
    assert ref["surface"].max() > 0.01 and ref["volume_direct"].max() > 0.001 and ref["emission"].max() > 0.01
    assert ref["mattes"][..., 0].max() > 0.1 and ref["mattes"][..., 1].max() > 0.1


def test_light_passes_add_up_to_combined_and_mattes_to_alpha(renderer, two_phase):
    ps, mats, st, res = two_phase
    p = res.passes
    total = p["emission"] + p["volume_direct"] + p["surface"] + p["environment"]
    assert np.abs(total - res.rgba[..., :3]).max() < 1e-4
    clear = RenderSettings(**{**st.__dict__, "transparent": True})
    out = renderer.render(renderer.prepare(ps), ps, CAMERA, mats, clear, 24, 18, passes=True)
    assert np.abs(out.passes["mattes"].sum(axis=-1) - out.rgba[..., 3]).max() < 1e-5
    assert out.passes["mattes"].min() >= 0 and np.abs(out.passes["environment"]).max() == 0
    assert np.abs(out.passes["emission"] + out.passes["volume_direct"] + out.passes["surface"]
                  - out.rgba[..., :3]).max() < 1e-4


def test_passes_leave_combined_unchanged(renderer, two_phase):
    ps, mats, st, res = two_phase
    plain = renderer.render(renderer.prepare(ps), ps, CAMERA, mats, st, 24, 18)
    assert plain.passes is None
    assert np.abs(plain.rgba - res.rgba).max() < 1e-6


def test_albedo_of_a_one_colour_phase_is_that_colour(renderer):
    colour = (0.7, 0.3, 0.1)
    ps = make_particle_set(slab(16, 6, S), 2.5 * S)
    rho0 = 1 / S ** 3
    mat = PhaseMaterial(colour, 5.0 / rho0, 30.0 / rho0, surface_opacity=0.4, surface_color=colour)
    cam = Camera.look_at((0.1, 0.05, 2), (0.1, 0.05, 0), up=(0, 1, 0), orthographic=True, ortho_scale=1.2)
    out = renderer.render(renderer.prepare(ps), ps, cam, [mat], RenderSettings(samples=2, transparent=True),
                          16, 16, passes=True)
    alpha = out.rgba[..., 3]
    assert (alpha > 0.99).sum() > 20 and (alpha < 0.01).sum() > 20          # covered and empty pixels
    assert np.abs(out.passes["albedo"] - alpha[..., None] * np.array(colour)).max() < 1e-5


def test_depth_of_a_slab_front_face_surface_and_volume(renderer):
    """Orthographic view down onto a slab whose top layer lies at z_top: its free surface (half
    the rest density) is at z_top + S / 2. An opaque surface puts the depth there; an
    absorbing volume (kappa rho0 = 1 / 0.1) reaches opacity 0.5 ln 2 / (kappa rho0) below it."""
    nz = 6
    ps = make_particle_set(slab(20, nz, S), 2.5 * S)
    grid = renderer.prepare(ps)
    face = (nz - 1) * S + S / 2
    cam = Camera.look_at((0, 0, 3), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=0.5)
    rho0 = 1 / S ** 3
    st = RenderSettings(samples=4, transparent=True, bisection_steps=8, step_size=0.25)
    surface = renderer.render(grid, ps, cam, [PhaseMaterial(emission=0.0, absorption=0.0, surface_opacity=1.0)],
                              st, 8, 8, passes=True).passes
    assert np.abs(surface["depth"] - (3 - face)).max() < 0.05 * grid.support
    assert np.degrees(np.arccos(np.clip(surface["normal"][..., 2], -1, 1))).max() < 2.0       # +z, up
    volume = renderer.render(grid, ps, cam, [PhaseMaterial(emission=0.0, absorption=10.0 / rho0)],
                             st, 8, 8, passes=True).passes
    assert np.abs(volume["depth"] - (3 - face + np.log(2) / 10.0)).max() < 0.01 + 0.05 * grid.support
    assert volume["normal"][..., 2].min() > 0.9            # -grad rho inside the slab: up, noisier
    far = renderer.render(grid, ps, Camera.look_at((0, 0, 3), (0, 0, 0), up=(0, 1, 0), orthographic=True,
                                                   ortho_scale=0.5, clip_end=7.0),
                          [PhaseMaterial(emission=0.0, absorption=0.01 / rho0)], st, 4, 4, passes=True).passes
    assert np.all(far["depth"] == 7.0) and np.abs(far["normal"]).max() == 0   # opacity never reaches 0.5


def test_depth_and_normals_of_a_sphere(renderer):
    pos, _, R = shell_ball(8, S)
    ps = make_particle_set(pos, 2.5 * S)
    grid = renderer.prepare(ps)
    cam = Camera.look_at((0, 0, 3), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=2.2 * R)
    # rays through the pixels' centres (no pixel filter), where the exact values are computed
    st = RenderSettings(samples=2, transparent=True, bisection_steps=8, filter_width=0.0)
    p = renderer.render(grid, ps, cam, [PhaseMaterial(emission=0.0, absorption=0.0, surface_opacity=1.0)],
                        st, 24, 24, passes=True).passes
    u = (np.arange(24) + 0.5) / 24 * 2.2 * R - 1.1 * R
    x, y = np.meshgrid(u, u)
    inner = np.hypot(x, y) < 0.8 * R
    z = np.sqrt(np.maximum(R ** 2 - x ** 2 - y ** 2, 0))
    assert inner.sum() > 200
    assert np.abs(p["depth"] - (3 - z))[inner].max() < 0.1 * grid.support
    exact = np.stack([x, y, z], -1) / R
    angle = np.degrees(np.arccos(np.clip((p["normal"] * exact).sum(-1), -1, 1)))
    assert angle[inner].max() < 5.0
    assert np.all(p["depth"][np.hypot(x, y) > 1.2 * R] > 1e29)                 # misses: the far clip


def lattice_two_phase():
    """A jittered lattice block with a ball of a second phase: SPH-like densities, so the
    sampler's interior cells hold their phase as the Reference does."""
    rng = np.random.default_rng(3)
    g = np.stack(np.meshgrid(np.arange(20), np.arange(14), np.arange(14), indexing="ij"), -1).reshape(-1, 3) * S
    g = g - g.mean(axis=0) + rng.uniform(-0.1, 0.1, g.shape) * S
    phase = (np.linalg.norm(g - [0.1, 0, 0], axis=1) < 0.22).astype(int)
    rho0 = 1 / S ** 3
    ramp = np.array([[0.1, 0.2, 0.9, 0.4], [0.9, 0.8, 0.2, 1.0]])
    mats = [PhaseMaterial((0.2, 0.5, 1.0), 1.0 / rho0, 1.5 / rho0, scattering=0.5 / rho0, surface_opacity=0.3,
                          surface_color=(0.9, 0.3, 0.2)),
            PhaseMaterial((1.0, 0.4, 0.1), 4.0 / rho0, 6.0 / rho0, surface_opacity=0.5, transfer=ramp)]
    return make_particle_set(g, 2.5 * S, phases=phase, attribute=g[:, 2]), mats


def test_every_pass_converges_at_least_like_one_over_sqrt_samples(renderer):
    """Quality-sampled passes averaged over N samples: their noise (against the same
    selection's 64-sample mean) falls at least like 1 / sqrt(N) (faster where the stratified
    pixel offsets decide it, as the depth at edges: 17x from 1 to 16 samples), and that mean lies near the
    Reference's (p = 1, 64 samples, other jitters): its distance, the selection's bias (the
    passes are nonlinear in the sampled sums, as the image is), is below the noise of one sample.
    Over opaque pixels: where the opacity is near 0.5 the depth mixes hits and the far clip."""
    ps, mats = lattice_two_phase()
    grid = renderer.prepare(ps)
    cam = Camera.look_at((1.5, -1.8, 1.0), (0, 0, 0), fov_deg=40, aspect=24 / 18, clip_end=10.0)
    common = dict(step_size=0.4, transparent=True, single_scattering=True, lights=[SUN])

    def passes(samples, seed, **fields):
        st = RenderSettings(samples=samples, seed=seed, **fields, **common)
        return renderer.render(grid, ps, cam, mats, st, 24, 18, passes=True).passes

    quality = sampling_fields("QUALITY")                # its selection, at the Reference's step
    reference, converged = passes(64, 100), passes(64, 200, **quality)
    hit = reference["mattes"].sum(axis=-1) > 0.8         # opaque: every sample reaches opacity 0.5
    assert hit.sum() > 40
    runs = {n: [passes(n, seed, **quality) for seed in seeds] for n, seeds in ((1, range(4)), (16, range(2)))}
    for name in reference:
        if name == "environment":                      # zero with a transparent film
            continue
        rms = lambda a, b: rms_error(a, b, hit)
        noise = {n: rms_error([rms(r[name], converged[name]) for r in rs]) for n, rs in runs.items()}
        assert 0 < noise[16] < noise[1] / 2.5, (name, noise)        # 1 / sqrt(16) = 0.25
        assert rms(converged[name], reference[name]) < noise[1], name
