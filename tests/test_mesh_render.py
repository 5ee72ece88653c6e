"""Meshes in the renderer (cl/render.cl's SCENE_MESHES variant, kernels/mesh.py SceneMeshes)
against analytic values: a Lambertian plane under a sun reads albedo x E cos / pi, seen
through an absorbing slab it reads the slab's own transmittance times that, in the slab's
shadow exp(-tau) of the sun's path through the slab (the slab's transmittance along that
path, rendered by a camera looking along it); a holdout plane leaves alpha 0 behind the
volume in front of it; Depth at the plane is its distance; meshes block each other's light."""
import numpy as np
import pytest

from kernels.mesh import DeviceMesh, MeshMaterial, SceneMeshes, build_bvh, make_mesh_set, merge
from kernels.scene import Camera, Light, PhaseMaterial, RenderSettings, make_particle_set

S, LAYERS = 0.1, 15
SUN = np.radians(60)                        # from the vertical, the light travelling toward -x
SUN_DIR = np.array([-np.sin(SUN), 0.0, -np.cos(SUN)])
E = 3.0
ALBEDO = 0.8
PLANE_Z = -0.5
LIT = ALBEDO * E / np.pi * np.cos(SUN)      # Lambert, as Cycles' diffuse BSDF


@pytest.fixture(scope="module")
def slab(renderer):
    """A uniform absorbing slab 4 x 1.4 x 1.4 (optical depth 0.5 vertically) above z = 0."""
    g = np.stack(np.meshgrid(np.arange(40), np.arange(14), np.arange(LAYERS), indexing="ij"), -1)
    pos = g.reshape(-1, 3) * S
    pos[:, :2] -= pos[:, :2].mean(0)
    ps = make_particle_set(pos, 2.6 * S)
    return ps, renderer.prepare(ps), PhaseMaterial((1, 1, 1), 0.0, 0.5 * S ** 3 / (LAYERS * S))


def quad(z, half=5.0, x0=0.0, y0=0.0):
    return make_mesh_set([[x0 - half, y0 - half, z], [x0 + half, y0 - half, z], [x0 + half, y0 + half, z],
                          [x0 - half, y0 + half, z]], [[0, 1, 2], [0, 2, 3]])


def scene_meshes(renderer, mesh, materials):
    return SceneMeshes(DeviceMesh(renderer.device, build_bvh(mesh)), materials)


def settings(**kw):
    base = dict(step_size=0.25, samples=2, transparent=True, min_transmittance=0.0, shadows=True,
                lights=[Light("SUN", (1, 1, 1), E, tuple(SUN_DIR))], background=(0, 0, 0), ambient=(0, 0, 0))
    return RenderSettings(**{**base, **kw})


def top_camera(x, height=10.0):
    return Camera.look_at((x, 0, height), (x, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=0.2)


def render(renderer, slab, camera, meshes=None, passes=False, **kw):
    ps, grid, mat = slab
    return renderer.render(grid, ps, camera, [mat], settings(**kw), 4, 4, meshes=meshes, passes=passes)


def test_a_lit_plane_reads_albedo_times_irradiance_over_pi(renderer, slab):
    meshes = scene_meshes(renderer, quad(PLANE_Z), [MeshMaterial((ALBEDO, ALBEDO / 2, 0.0))])
    rgba = render(renderer, slab, top_camera(3.0), meshes).rgba
    np.testing.assert_allclose(rgba[..., 0], LIT, rtol=1e-4)
    np.testing.assert_allclose(rgba[..., 1], LIT / 2, rtol=1e-4)
    assert np.all(rgba[..., 2] == 0) and np.all(rgba[..., 3] == 1)


def test_a_plane_through_the_slab_is_its_transmittance_times_the_plane(renderer, slab):
    """Under the slab at x = 1.5 the camera looks through it; the sun's path from there
    passes beside the slab (no shadow)."""
    meshes = scene_meshes(renderer, quad(PLANE_Z), [MeshMaterial((ALBEDO,) * 3)])
    camera = top_camera(1.5)
    with_plane = render(renderer, slab, camera, meshes).rgba
    slab_alone = render(renderer, slab, camera).rgba
    transmittance = 1 - slab_alone[..., 3]
    assert 0.5 < transmittance.mean() < 0.7                       # exp(-0.5), the slab's depth
    np.testing.assert_allclose(with_plane[..., 0], transmittance * LIT, rtol=0.01)
    assert np.all(with_plane[..., 3] == 1)


def test_the_slab_shadow_on_a_plane_is_exp_minus_tau_of_the_sun_path(renderer, slab):
    """At x = -2.6 the plane lies beside the slab, and its path to the sun crosses the whole
    slab (tau 0.5 / cos 60 = 1)."""
    meshes = scene_meshes(renderer, quad(PLANE_Z), [MeshMaterial((ALBEDO,) * 3)])
    shadowed = render(renderer, slab, top_camera(-2.6), meshes).rgba[..., 0].mean()
    start = np.array([-2.6, 0.0, PLANE_Z])
    t_in = (0.0 - PLANE_Z) / -SUN_DIR[2]                         # where the path reaches z = 0
    centre = start - (t_in + 0.7 / -SUN_DIR[2]) * SUN_DIR       # the slab's mid-plane on the path
    along = Camera.look_at(centre - 10 * SUN_DIR, centre, up=(0, 1, 0), orthographic=True, ortho_scale=0.2)
    path_transmittance = 1 - render(renderer, slab, along).rgba[..., 3].mean()
    assert 0.3 < path_transmittance < 0.45                       # exp(-1)
    assert abs(shadowed / (LIT * path_transmittance) - 1) < 0.02


def test_meshes_shadow_meshes_whatever_the_particle_shadows_setting(renderer, slab):
    """A small quad half a unit toward the sun from the plane's point (3, 0) puts it in shadow:
    black with no ambient light, with the particles' Shadows on or off. Seen from -y, so the
    camera ray passes beside the quad and the slab."""
    blocker = np.array([3.0, 0.0, PLANE_Z]) - 0.5 * SUN_DIR
    mesh = merge([quad(PLANE_Z), quad(blocker[2], 0.2, blocker[0], 0.0)])
    meshes = scene_meshes(renderer, mesh, [MeshMaterial((ALBEDO,) * 3)])
    spot = np.array([3.0, 0.0, PLANE_Z])
    camera = Camera.look_at(spot + 10 * np.array([0.0, -1.0, 1.0]) / np.sqrt(2), spot, up=(0, 0, 1),
                            orthographic=True, ortho_scale=0.05)
    for shadows in (True, False):
        rgba = render(renderer, slab, camera, meshes, shadows=shadows).rgba
        assert rgba[..., :3].max() == 0 and np.all(rgba[..., 3] == 1)
    open_sky = scene_meshes(renderer, quad(PLANE_Z), [MeshMaterial((ALBEDO,) * 3)])
    np.testing.assert_allclose(render(renderer, slab, camera, open_sky).rgba[..., 0], LIT, rtol=1e-4)


def test_a_holdout_plane_leaves_alpha_zero_behind_the_volume_in_front(renderer, slab):
    meshes = scene_meshes(renderer, quad(PLANE_Z), [MeshMaterial((ALBEDO,) * 3, holdout=True)])
    bare = render(renderer, slab, top_camera(3.0), meshes).rgba
    assert np.all(bare == 0)
    through = render(renderer, slab, top_camera(1.5), meshes).rgba
    slab_alone = render(renderer, slab, top_camera(1.5)).rgba
    np.testing.assert_array_equal(through[..., 3], slab_alone[..., 3])
    assert through[..., :3].max() == 0 and 0.3 < through[..., 3].mean() < 0.5


def test_depth_at_the_plane_is_its_distance_and_normal_faces_the_camera(renderer, slab):
    meshes = scene_meshes(renderer, quad(PLANE_Z), [MeshMaterial((ALBEDO,) * 3)])
    for x in (3.0, 1.5):                        # beside the slab, and through it (opacity < 0.5)
        passes = render(renderer, slab, top_camera(x), meshes, passes=True).passes
        np.testing.assert_allclose(passes["depth"], 10.0 - PLANE_Z, atol=1e-3)
        np.testing.assert_allclose(passes["normal"].reshape(-1, 3), [[0, 0, 1]] * 16, atol=1e-6)
    # beside the slab the denoising albedo is the plane's, its normal faces the camera (-z in
    # camera space, as a volume's)
    passes = render(renderer, slab, top_camera(3.0), meshes, passes=True).passes
    np.testing.assert_allclose(passes["albedo"].reshape(-1, 3), [[ALBEDO] * 3] * 16, rtol=1e-6)
    np.testing.assert_allclose(passes["denoising_normal"].reshape(-1, 3), [[0, 0, -1]] * 16, atol=1e-6)
    np.testing.assert_allclose(passes["surface"][..., 0], LIT, rtol=1e-4)


def test_alpha_lets_a_share_of_the_camera_and_shadow_rays_through(renderer, slab):
    """A lit plane of Alpha 0.25 over a lit one: the passes' mean tends to 0.25 x the upper
    plane's shading plus 0.75 x the lower one's, which gets 0.75 of the sun through the upper
    (a transparent shadow, as Cycles); an emitting lower plane shows 0.75 x its emission
    (colour channels apart)."""
    upper = quad(PLANE_Z + 0.1)
    mesh = merge([quad(PLANE_Z), make_mesh_set(upper.vertices, upper.triangles, materials=[1, 1])])
    meshes = scene_meshes(renderer, mesh, [MeshMaterial((ALBEDO, 0, 0), emission=(0, 0, 0.5)),
                                           MeshMaterial((0, ALBEDO, 0), alpha=0.25)])
    rgba = render(renderer, slab, top_camera(3.0), meshes, samples=64).rgba
    assert abs(rgba[..., 1].mean() / (0.25 * LIT) - 1) < 0.1
    assert abs(rgba[..., 0].mean() / (0.75 * 0.75 * LIT) - 1) < 0.1
    assert abs(rgba[..., 2].mean() / (0.75 * 0.5) - 1) < 0.05
    assert np.all(rgba[..., 3] == 1)


def test_meshes_block_the_sun_of_the_volume_single_scattering(renderer, slab):
    """A roof over the scattering slab leaves it dark with Shadows on (its shadow rays blocked);
    with Shadows off no shadow ray is traced and the roof changes nothing."""
    ps, grid, _ = slab
    scatter = PhaseMaterial((1, 1, 1), 0.0, 0.0, scattering=0.5 * S ** 3 / (LAYERS * S))
    roof = scene_meshes(renderer, quad(3.0, half=20.0), [MeshMaterial((ALBEDO,) * 3)])
    side = Camera.look_at((0.0, -10.0, 0.7), (0.0, 0.0, 0.7), up=(0, 0, 1), orthographic=True, ortho_scale=0.4)
    for shadows in (True, False):
        st = settings(single_scattering=True, shadows=shadows)
        open_sky = renderer.render(grid, ps, side, [scatter], st, 4, 4).rgba
        roofed = renderer.render(grid, ps, side, [scatter], settings(single_scattering=True, shadows=shadows),
                                 4, 4, meshes=roof).rgba
        assert open_sky[..., 0].min() > 0.01
        if shadows:
            assert roofed[..., :3].max() == 0
        else:
            np.testing.assert_array_equal(roofed, open_sky)


def bottom_camera(x, depth=10.0):
    return Camera.look_at((x, 0, -depth), (x, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=0.2)


def test_a_plane_whose_material_culls_back_faces_is_invisible_from_its_back(renderer, slab):
    """quad's winding faces +z: from above the camera sees its front, lit as always; from below
    its back, which a culling material lets the camera rays through (Blender's Backface
    Culling) and a two-sided one stops (alpha 1, unlit from below)."""
    culled = scene_meshes(renderer, quad(PLANE_Z), [MeshMaterial((ALBEDO,) * 3, cull_backfaces=True)])
    two_sided = scene_meshes(renderer, quad(PLANE_Z), [MeshMaterial((ALBEDO,) * 3)])
    front = render(renderer, slab, top_camera(3.0), culled).rgba
    np.testing.assert_allclose(front[..., 0], LIT, rtol=1e-4)
    assert np.all(front[..., 3] == 1)
    assert np.all(render(renderer, slab, bottom_camera(3.0), culled).rgba == 0)
    assert np.all(render(renderer, slab, bottom_camera(3.0), two_sided).rgba[..., 3] == 1)
    # culling is the camera's: from below through the culled plane the slab shows as without it
    np.testing.assert_array_equal(render(renderer, slab, bottom_camera(1.5), culled).rgba,
                                  render(renderer, slab, bottom_camera(1.5)).rgba)


def _shadow_scene(renderer, blocker_material):
    blocker = np.array([3.0, 0.0, PLANE_Z]) - 0.5 * SUN_DIR
    mesh = merge([quad(PLANE_Z), make_mesh_set(quad(blocker[2], 0.2, blocker[0], 0.0).vertices,
                                               [[0, 1, 2], [0, 2, 3]], materials=[1, 1])])
    spot = np.array([3.0, 0.0, PLANE_Z])
    camera = Camera.look_at(spot + 10 * np.array([0.0, -1.0, 1.0]) / np.sqrt(2), spot, up=(0, 0, 1),
                            orthographic=True, ortho_scale=0.05)
    return scene_meshes(renderer, mesh, [MeshMaterial((ALBEDO,) * 3), blocker_material]), camera


def test_a_surface_that_casts_no_shadow_leaves_the_sun_through(renderer, slab):
    """The blocker of test_meshes_shadow_meshes_whatever_the_particle_shadows_setting: with
    casts_shadow False (Shadow ray visibility off) the spot it shadowed is lit as in the open;
    a culling blocker still shadows it (culling is for camera rays only)."""
    hidden, camera = _shadow_scene(renderer, MeshMaterial((ALBEDO,) * 3, casts_shadow=False))
    np.testing.assert_allclose(render(renderer, slab, camera, hidden).rgba[..., 0], LIT, rtol=1e-4)
    culled, camera = _shadow_scene(renderer, MeshMaterial((ALBEDO,) * 3, cull_backfaces=True))
    assert render(renderer, slab, camera, culled).rgba[..., :3].max() == 0


def test_a_roof_that_casts_no_shadow_leaves_the_volume_lit(renderer, slab):
    ps, grid, _ = slab
    scatter = PhaseMaterial((1, 1, 1), 0.0, 0.0, scattering=0.5 * S ** 3 / (LAYERS * S))
    roof = scene_meshes(renderer, quad(3.0, half=20.0), [MeshMaterial((ALBEDO,) * 3, casts_shadow=False)])
    side = Camera.look_at((0.0, -10.0, 0.7), (0.0, 0.0, 0.7), up=(0, 0, 1), orthographic=True, ortho_scale=0.4)
    st = settings(single_scattering=True, shadows=True)
    open_sky = renderer.render(grid, ps, side, [scatter], st, 4, 4).rgba
    roofed = renderer.render(grid, ps, side, [scatter], st, 4, 4, meshes=roof).rgba
    assert open_sky[..., 0].min() > 0.01
    np.testing.assert_allclose(roofed, open_sky, rtol=1e-5, atol=1e-6)


GLOSSY = (MeshMaterial((0.9, 0.6, 0.3), roughness=0.3, metallic=1.0),
          MeshMaterial((0.9, 0.6, 0.3), roughness=0.6, metallic=1.0, multiscatter=False),
          MeshMaterial((ALBEDO,) * 3, roughness=0.3, specular_ior_level=0.5),
          MeshMaterial((0.2, 0.5, 0.8), roughness=0.5, metallic=0.4, ior=1.45, specular_ior_level=0.8),
          MeshMaterial((0.9, 0.6, 0.3), roughness=0.4, metallic=0.6, specular_ior_level=0.5,
                       specular_tint=(0.3, 0.6, 1.0)),
          MeshMaterial((ALBEDO,) * 3, roughness=0.01, specular_ior_level=0.5))       # a mirror: no lamp


@pytest.mark.parametrize("view_degrees", [50, 60])
@pytest.mark.parametrize("sun_size", [0.0, 0.02])
@pytest.mark.parametrize("material", GLOSSY, ids=["metal0.3", "metal0.6ggx", "dielectric0.3", "mixed", "tinted",
                                                  "mirror"])
def test_glossy_planes_are_the_numpy_model_of_the_principled_lobes(renderer, slab, material, sun_size, view_degrees):
    """A plane under the sun (a point direction, and a disc of 0.02 rad) and a grey world,
    seen from the sun's side opposite at 60 degrees from the vertical (the mirror direction)
    and at 50: every pixel reads kernels/microfacet.py's NumPy evaluation of the same lobes,
    ambient x reflectance + the lamp's radiance."""
    from kernels import microfacet
    view_angle = np.radians(view_degrees)
    travel = np.array([np.sin(view_angle), 0.0, -np.cos(view_angle)])
    spot = np.array([8.0, 0.0, PLANE_Z])                  # beyond the slab's x, its shadow and view
    camera = Camera.look_at(spot - 10 * travel, spot, up=(0, 0, 1), orthographic=True, ortho_scale=0.2)
    meshes = scene_meshes(renderer, quad(PLANE_Z, half=20.0), [material])
    ambient = (0.25, 0.25, 0.25)
    sun = Light("SUN", (1, 1, 1), E, tuple(SUN_DIR), sun_size)
    rgba = render(renderer, slab, camera, meshes, ambient=ambient, lights=[sun]).rgba
    lobes = material.lobes()
    n, v = np.array([0.0, 0.0, 1.0]), -travel
    want = (microfacet.lamp_radiance(lobes, n, v, -SUN_DIR, (E, E, E), 0.5 * sun_size)
            + 0.25 * microfacet.reflectance(lobes, n @ v))
    lambert = (1 - material.metallic) * np.asarray(material.albedo) * (E / np.pi * np.cos(SUN) + 0.25)
    print(f"plane: {rgba[..., :3].mean((0, 1))}, model {want}, Lambert alone {lambert}")
    np.testing.assert_allclose(rgba[..., :3].reshape(-1, 3), np.tile(want, (16, 1)), rtol=2e-4)
