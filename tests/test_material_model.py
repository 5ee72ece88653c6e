"""The multi-phase material model (paper section 3.3): interfaces, Blinn-Phong surfaces,
lights, transfer functions, pre-integration; OpenCL against the NumPy reference."""
import numpy as np
import pytest

from kernels import probes
from kernels.image_error import rms_error
from kernels.reference import render_reference
from kernels.scene import Camera, Light, PhaseMaterial, RenderSettings, make_particle_set
from kernels.transfer import integrate_segment, preintegration_tables, resample_table, PI_SIZE


def fibonacci_sphere(n):
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)


def shell_ball(radius_cells, s, outer_cells=0, box_cells=0):
    """Concentric shells of spacing s at radii (k + 0.5) s: phase 1 inside radius R = K s,
    phase 0 in the shells beyond up to R + outer s, then a lattice of phase 0 filling the box."""
    R = radius_cells * s
    pts, phase = [np.zeros((1, 3))], [1]
    for k in range(radius_cells + outer_cells):
        r = (k + 0.5) * s
        shell = fibonacci_sphere(max(1, int(round(4 * np.pi * r * r / s ** 2)))) * r
        pts.append(shell)
        phase += [1 if r < R else 0] * len(shell)
    pos, phase = np.concatenate(pts), np.array(phase)
    if box_cells:
        half = (radius_cells + box_cells) * s
        g = np.arange(-half, half + s / 2, s)
        lat = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        lat = lat[np.linalg.norm(lat, axis=1) > R + (outer_cells + 0.5) * s]
        pos, phase = np.concatenate([pos, lat]), np.concatenate([phase, np.zeros(len(lat), int)])
    return pos, phase, R


def ball_rays(renderer, bracket):
    """A ball (phase 1) in a box of phase 0, rays into it, and for each the renderer's samples
    (every `bracket` supports) that bracket the entry into the ball, with the exact entry."""
    s = 0.05
    pos, phase, R = shell_ball(8, s, outer_cells=4, box_cells=7)
    ps = make_particle_set(pos, 2.5 * s, phases=phase)
    grid = renderer.prepare(ps)
    H = grid.support
    rng = np.random.default_rng(0)
    offsets = rng.uniform(-0.65, 0.65, (200, 2)) * R
    offsets = offsets[np.linalg.norm(offsets, axis=1) < 0.65 * R]          # away from the rim
    o = np.column_stack([offsets, np.full(len(offsets), -(R + 6 * s))])
    d = np.tile([0.0, 0.0, 1.0], (len(o), 1))
    ts = np.arange(0, 2 * (R + 6 * s), bracket * H)
    phases = np.stack([renderer.evaluate(grid, o + t * d)[0][:, :2].argmax(axis=1) for t in ts], 1)
    first = (phases == 1).argmax(axis=1)
    t_exact = (R + 6 * s) - np.sqrt(R ** 2 - (offsets ** 2).sum(axis=1))
    return grid, o, d, ts[first - 1], ts[first], t_exact, (o + t_exact[:, None] * d) / R


def test_interface_and_normals_of_a_ball_in_a_box(renderer):
    grid, o, d, t_a, t_b, t_exact, n_exact = ball_rays(renderer, 0.5)
    x, t_s, n = probes.interfaces(renderer, grid, o, d, t_a, t_b, target_slot=1, steps=2)
    assert np.abs(t_s - t_exact).max() < 0.1 * grid.support
    angle = np.degrees(np.arccos(np.clip((n * n_exact).sum(axis=1), -1, 1)))
    assert angle.max() < 5.0


@pytest.mark.parametrize("bracket, steps, tolerance", [(0.5, 0, 0.08), (1.5, 1, 0.25), (1.5, 2, 0.06)])
def test_interface_search_beats_bisection(renderer, bracket, steps, tolerance):
    """False position from the segment's exact ends, then a Newton step from the last point
    read: within `tolerance` supports of the ball, where bisection's midpoint may be off by
    bracket / 2^(steps + 1) supports (0.25, 0.375 and 0.19)."""
    assert bracket / 2 ** (steps + 1) > tolerance
    grid, o, d, t_a, t_b, t_exact, n_exact = ball_rays(renderer, bracket)
    x, t_s, n = probes.interfaces(renderer, grid, o, d, t_a, t_b, target_slot=1, steps=steps)
    assert np.abs(t_s - t_exact).max() < tolerance * grid.support
    angle = np.degrees(np.arccos(np.clip((n * n_exact).sum(axis=1), -1, 1)))
    assert angle.max() < 5.0


def slab(nx, nz, s):
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(nx), np.arange(nz), indexing="ij"), -1).reshape(-1, 3) * s
    g[:, :2] -= g[:, :2].mean(axis=0)
    return g


OPAQUE_WHITE = PhaseMaterial(emission=0.0, absorption=0.0, surface_opacity=1.0, surface_color=(1, 1, 1),
                             specular_color=(0, 0, 0))
TOP_VIEW = Camera.look_at((0, 0, 5), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=0.3)


def test_blinn_phong_diffuse_follows_the_cosine(renderer):
    s = 0.05
    ps = make_particle_set(slab(20, 6, s), 2.5 * s)
    grid = renderer.prepare(ps)
    values = {}
    for deg in (0, 60):
        a = np.radians(deg)
        sun = Light("SUN", (1, 1, 1), 1.0, (np.sin(a), 0.0, -np.cos(a)))
        st = RenderSettings(lights=[sun], ambient=(0, 0, 0), transparent=True, bisection_steps=4)
        img = renderer.render(grid, ps, TOP_VIEW, [OPAQUE_WHITE], st, 9, 9).rgba
        assert np.allclose(img[..., 3], 1.0)                                # opaque surface
        values[deg] = img[3:6, 3:6, 0].mean()
    assert values[0] == pytest.approx(1 / np.pi, rel=0.02)                  # Lambert: E / pi
    assert values[60] / values[0] == pytest.approx(np.cos(np.radians(60)), rel=0.02)


def test_specular_highlight_sits_where_the_half_vector_meets_the_normal(renderer):
    s = 0.04
    pos, phase, R = shell_ball(10, s)
    ps = make_particle_set(pos, 2.5 * s)                                     # one phase: a ball
    grid = renderer.prepare(ps)
    light_from = np.array([np.sin(np.radians(40)), 0.0, np.cos(np.radians(40))])
    mat = PhaseMaterial(emission=0, absorption=0, surface_opacity=1, surface_color=(0, 0, 0),
                        specular_color=(1, 1, 1), shininess=400)
    n_px, scale = 81, 2.4 * R
    cam = Camera.look_at((0, 0, 5), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=scale)
    st = RenderSettings(lights=[Light("SUN", (1, 1, 1), 1.0, -light_from)], ambient=(0, 0, 0),
                        transparent=True, bisection_steps=4)
    img = renderer.render(grid, ps, cam, [mat], st, n_px, n_px).rgba[..., 0]
    h = light_from + [0, 0, 1]
    h /= np.linalg.norm(h)
    expect = R * h[:2]                                                       # image position of the normal h
    y, x = np.unravel_index(np.argmax(img), img.shape)
    found = (np.array([x, y]) + 0.5) / n_px * scale - scale / 2
    assert np.linalg.norm(found - expect) < 2 * scale / n_px


def test_transfer_function_colours_along_a_linear_attribute(renderer):
    s = 0.05
    pos = slab(24, 8, s)
    t_true = (pos[:, 0] - pos[:, 0].min()) / np.ptp(pos[:, 0])
    ramp = np.array([[1, 0, 0, 1], [0, 0, 1, 1]], float)                     # red -> blue
    mat = PhaseMaterial(emission=1e-3, absorption=0.0, transfer=ramp, tf_volume_color=True,
                        tf_volume_opacity=False, rest_density=1 / s ** 3)
    ps = make_particle_set(pos, 2.5 * s, attribute=t_true)
    grid = renderer.prepare(ps)
    n_px, scale = 40, 1.2
    cam = Camera.look_at((0, 0, 5), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=scale)
    img = renderer.render(grid, ps, cam, [mat], RenderSettings(transparent=True, step_size=0.25), n_px, n_px).rgba
    xs = (np.arange(n_px) + 0.5) / n_px * scale - scale / 2
    inner = np.abs(xs) < 0.4 * np.ptp(pos[:, 0])
    row = img[n_px // 2, inner]
    blue_share = row[:, 2] / (row[:, 0] + row[:, 2])
    expect = (xs[inner] - pos[:, 0].min()) / np.ptp(pos[:, 0])
    assert np.abs(blue_share - expect).max() < 0.02
    assert row[:, 1].max() < 1e-6


def test_preintegration_table_equals_fine_substepping():
    ramp = np.array([[0.1, 0.2, 1, 0.05], [1, 1, 0, 0.9], [1, 0, 0, 0.1], [0, 1, 0, 1]], float)
    m = PhaseMaterial(color=(1, 1, 1), emission=2.0, absorption=3.0, scattering=1.0, transfer=ramp, rest_density=1.0)
    table = preintegration_tables([m], 0.2).reshape(-1, PI_SIZE, PI_SIZE, 4)[0]
    i, j = 17, 50
    colour, alpha = integrate_segment(m, resample_table(ramp), i / (PI_SIZE - 1), j / (PI_SIZE - 1), 0.2, substeps=2000)
    assert np.allclose(table[i, j, :3], colour, rtol=2e-3) and table[i, j, 3] == pytest.approx(alpha, rel=2e-3)


def test_preintegrated_coarse_steps_match_fine_substepping(renderer):
    s = 0.05
    pos, _, R = shell_ball(9, s)
    ps = make_particle_set(pos, 2.5 * s, attribute=np.clip(np.linalg.norm(pos, axis=1) / R, 0, 1))
    grid = renderer.prepare(ps)
    ramp = np.zeros((16, 4))
    ramp[:, :3] = np.linspace([0.2, 0.4, 1.0], [1.0, 0.3, 0.1], 16)
    ramp[:, 3] = 0.05
    ramp[6:9, 3] = 1.0                                                        # an opaque band mid-radius
    mat = PhaseMaterial(emission=3e-4, absorption=3e-4, transfer=ramp, rest_density=1 / s ** 3)
    cam = Camera.look_at((0, -3, 0.4), (0, 0, 0), fov_deg=25)
    fine = renderer.render(grid, ps, cam, [mat], RenderSettings(step_size=0.05, samples=2, transparent=True), 32, 32).rgba
    coarse = renderer.render(grid, ps, cam, [mat], RenderSettings(step_size=0.8, samples=2, transparent=True), 32, 32).rgba
    assert fine[..., 3].max() > 0.3
    rmse = rms_error(coarse, fine)
    assert rmse < 0.01 * fine.max()


def test_surfaces_lights_and_transfer_functions_equal_the_reference(renderer):
    rng = np.random.default_rng(5)
    pos = rng.uniform(-1, 1, (1400, 3)) * [1.0, 0.8, 0.6]
    phases = np.where(np.linalg.norm(pos - [0.2, 0, 0], axis=1) < 0.5, 7, 2)
    attr = (pos[:, 2] + 0.6) / 1.2
    ps = make_particle_set(pos, 0.45, phases=phases, attribute=attr, mass=rng.uniform(0.5, 1.5, len(pos)))
    ramp = np.array([[0, 0.5, 1, 0.2], [1, 1, 0, 1.0]], float)
    mats = [PhaseMaterial((0.2, 0.5, 1.0), 0.02, 0.06, surface_opacity=0.3, surface_color=(0.2, 0.6, 0.9),
                          specular_color=(0.5, 0.5, 0.5), shininess=20, transfer=ramp, rest_density=60.0),
            PhaseMaterial((1.0, 0.4, 0.1), 0.08, 0.25, surface_opacity=0.9, surface_color=(0.9, 0.2, 0.1),
                          specular_color=(1, 1, 1), shininess=60, transfer=ramp, tf_volume_color=False,
                          tf_surface_color=True, tf_surface_opacity=True, rest_density=60.0)]
    lights = [Light("SUN", (1, 0.9, 0.8), 2.0, (-0.3, 0.5, -1)), Light("POINT", (0.6, 0.7, 1), 80.0, (2, -3, 2))]
    cam = Camera.look_at((3.0, -3.5, 2.0), (0, 0, 0), fov_deg=45, aspect=40 / 30)
    st = RenderSettings(samples=1, seed=3, step_size=0.4, transparent=True, lights=lights, ambient=(0.05, 0.05, 0.1))
    grid = renderer.prepare(ps)
    ours = renderer.render(grid, ps, cam, mats, st, 40, 30).rgba
    ref = render_reference(ps, cam, mats, st, 40, 30)
    assert ref[..., :3].max() > 0.1
    assert rms_error(ours, ref) < 1e-3


def test_bad_transfer_tables_and_lights_are_rejected():
    from kernels.scene import pack_lights
    with pytest.raises(ValueError, match="RGBA"):
        resample_table(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="one of SUN, POINT, SPOT"):
        pack_lights([Light("LASER")])
    with pytest.raises(ValueError, match="at most"):
        pack_lights([Light()] * 9)


def test_coarse_steps_do_not_jump_a_thin_wall(renderer):
    """A wall of two particle layers (one support thick) crossed face-on: samples every 1.5
    supports jump it on some rays; coarse steps that march the steps between where a thin
    feature may hide (render.cl may_hide) find it on every ray, at the same coarse spacing."""
    s = 0.05
    ps = make_particle_set(slab(24, 2, s), 2 * s)
    grid = renderer.prepare(ps)
    alpha = {}
    for name, fields in {"coarse": dict(coarse_step=3, step_size=0.5),
                         "plain": dict(coarse_step=1, step_size=1.5)}.items():
        st = RenderSettings(samples=1, transparent=True, **fields)
        alpha[name] = renderer.render(grid, ps, TOP_VIEW, [OPAQUE_WHITE], st, 32, 32).rgba[..., 3]
    assert alpha["coarse"].min() > 0.99
    assert alpha["plain"].mean() < 0.9


def test_coarse_steps_do_not_jump_a_thin_wall_between_two_labels(renderer):
    """A thin opaque wall (two particle layers) under a faint water block, seen from above
    through the water: a coarse step's ends may read water and outside, the wall between them
    (a third phase, as a floor's rim seen through water). Coarse steps march the steps between
    where a point between lies near a phase other than the two ends' (render.cl may_hide), so
    every ray finds the wall; a rule that tests only ends of one label lets about a quarter of
    the rays through."""
    s = 0.05
    water = slab(24, 6, s) + (0, 0, 2 * s)
    ps = make_particle_set(np.concatenate([water, slab(24, 2, s)]), 2 * s, np.r_[np.zeros(len(water), int),
                                                                                   np.ones(24 * 24 * 2, int)])
    faint_water = PhaseMaterial(emission=0.0, absorption=0.5 * s ** 3, surface_opacity=0.2)
    grid = renderer.prepare(ps)
    alpha = {}
    for name, fields in {"coarse": dict(coarse_step=3, step_size=0.5),
                         "plain": dict(coarse_step=1, step_size=1.5)}.items():
        st = RenderSettings(samples=1, transparent=True, **fields)
        alpha[name] = renderer.render(grid, ps, TOP_VIEW, [faint_water, OPAQUE_WHITE], st, 32, 32).rgba[..., 3]
    assert alpha["coarse"].min() > 0.99
    assert alpha["plain"].mean() < 0.9        # the wall is thin enough to be jumped


def test_coarse_steps_cover_a_slab_edge_as_the_base_steps_do(renderer):
    """A ray grazing the edge of an opaque slab crosses its surface on a chord that may lie in
    cells without particles (the surface rounds the edge off half a support beyond them):
    outside, coarse steps march the steps between within a cell of particles
    (CELL_SURFACE_REACH), so the edge's coverage, averaged over seeds, is the base step's."""
    s = 0.05
    ps = make_particle_set(slab(16, 2, s), 2 * s)
    grid = renderer.prepare(ps)
    # down onto a corner at about 40 degrees: the rays through the side faces' rims graze the edges
    edge_on = Camera.look_at((3.0, -3.0, 3.0), (0.35, -0.35, 0.025), up=(0, 0, 1), orthographic=True, ortho_scale=0.3)
    cover = {}
    for name, coarse in (("coarse", 3), ("base", 1)):
        a = [renderer.render(grid, ps, edge_on, [OPAQUE_WHITE],
                             RenderSettings(samples=1, seed=seed, transparent=True, coarse_step=coarse), 48, 48).rgba[..., 3]
             for seed in range(16)]
        cover[name] = np.mean(a, axis=0)
    partial = (cover["base"] > 0.02) & (cover["base"] < 0.98)      # the edge's rows
    assert partial.sum() > 20
    # counting only cells that hold particles (not their neighbours) covers about half as much here
    assert abs(cover["coarse"][partial].sum() / cover["base"][partial].sum() - 1) < 0.1


def test_the_pixel_filter_antialiases_an_edge_to_the_tent_filtered_coverage(renderer):
    """The passes' rays pass through their pixels at offsets drawn from the pixel filter, a
    tent FILTER_TENT_WIDTH x the film's Filter Size wide (render.cl camera_ray), so the mean of
    many passes at an opaque slab's slanted edge is the coverage of the rays through the pixel
    centres at 8x the resolution, filtered by that tent (computed here by convolution); the
    centres alone (Filter Size 0) are far off."""
    from kernels.constants import FILTER_TENT_WIDTH
    s, n, sup, size = 0.05, 16, 8, 2.0
    width = FILTER_TENT_WIDTH * size
    turn = np.radians(20.0)
    rot = np.array([[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0], [0, 0, 1]])
    ps = make_particle_set(slab(16, 2, s) @ rot.T, 2 * s)
    grid = renderer.prepare(ps)
    view = Camera.look_at((0.36, 0.0, 5), (0.36, 0.0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=0.2)
    alpha = lambda res, **f: renderer.render(grid, ps, view, [OPAQUE_WHITE], RenderSettings(transparent=True, **f),
                                             res, res).rgba[..., 3].astype(np.float64)
    filtered = alpha(n, samples=512, filter_width=size)
    centres = alpha(n, samples=16, filter_width=0.0)
    fine = alpha(n * sup, samples=16, filter_width=0.0)      # 16 passes: the steps' jitter averaged
    # the tent filter around each coarse pixel's centre, over the fine pixels' centres
    fine_x = (np.arange(n * sup) + 0.5) / sup                      # in coarse pixels
    dist = np.abs(fine_x[None, :] - (np.arange(n) + 0.5)[:, None])
    tent = np.maximum(1 - dist / (0.5 * width), 0)
    tent /= tent.sum(axis=1, keepdims=True)
    expected = tent @ fine @ tent.T
    edge = (expected > 0.05) & (expected < 0.95)
    edge[[0, -1], :] = edge[:, [0, -1]] = False      # the tent of a border pixel reaches past the fine image
    assert edge.sum() >= 8
    rms = lambda a: rms_error(a, expected, edge)
    print(f"edge pixels {edge.sum()}, RMS filtered {rms(filtered):.3f}, centres {rms(centres):.3f}")
    assert rms(filtered) < 0.03                      # 512 passes: ~0.02 of noise at most
    assert rms(centres) > 0.15


def test_the_pixel_filter_is_as_spread_as_cycles_blackman_harris():
    """The host's copy of camera_ray's filter sampling (the NumPy reference uses it): a tent of
    total width w has offsets within w / 2, mean 0, variance w^2 / 24; the pixel filter's
    offsets at Filter Size 1.5 have the standard deviation of Cycles' default pixel filter, a
    Blackman-Harris window twice the Filter Size wide (film.cpp doubles it), 0.416 pixels."""
    from kernels.scene import filter_offsets, tent_offset
    u = (np.arange(100_000) + 0.5) / 100_000
    off = tent_offset(u, 1.5).astype(np.float64)
    assert np.abs(off).max() <= 0.75 and abs(off.mean()) < 1e-4
    assert abs(off.var() / (1.5 ** 2 / 24) - 1) < 1e-3
    x = np.linspace(-1.5, 1.5, 10_001)
    t = x / 3.0 + 0.5
    bh = 0.35875 - 0.48829 * np.cos(2 * np.pi * t) + 0.14128 * np.cos(4 * np.pi * t) - 0.01168 * np.cos(6 * np.pi * t)
    bh_std = np.sqrt((bh * x * x).sum() / bh.sum())
    xy = filter_offsets(np.arange(200_000), 3, 7, 1.5) - 0.5
    assert xy.shape == (200_000, 2) and abs(xy.mean()) < 2e-3
    assert np.allclose(xy.std(axis=0), bh_std, rtol=0.01) and abs(bh_std - 0.4155) < 1e-3
    assert np.all(filter_offsets(np.arange(10), 0, 0, 0.0) == 0.5)


@pytest.mark.parametrize("preset", ["FAST", "QUALITY"])
def test_the_sampled_presets_do_not_see_through_a_plate_without_bulk(renderer, preset):
    """A plate of two particle layers, a phase without bulk (as walls often are): its typical
    neighbourhood count is a plate's, which the cells next to its surface reach too; unless
    grid_flags also asks for a neighbourhood at most half empty, those cells pass for interior,
    samples there take the plate's phase from the grid, no surface is found, and Fast and
    Quality see through the opaque plate."""
    from kernels.scene import preset_fields
    s = 0.05
    ps = make_particle_set(slab(24, 2, s), 2 * s)
    grid = renderer.prepare(ps)
    for seed in range(4):
        st = RenderSettings(samples=1, seed=seed, transparent=True, **preset_fields(preset))
        alpha = renderer.render(grid, ps, TOP_VIEW, [OPAQUE_WHITE], st, 32, 32).rgba[..., 3]
        assert alpha.min() > 0.99
