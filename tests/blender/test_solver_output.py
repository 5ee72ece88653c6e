"""Solver output as a new user imports it (issue 13): files written by independent writers
following SPlisHSPlasH's, DualSPHysics', PySPH's and H5Part conventions (tests/fixtures_writers.py)
give the right up axis, support radius, masses and densities, distinct phase looks, and a scene
whose camera sees every particle of every frame."""
import json
import os
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

from conftest import ADDON, render_to_exr

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import fixtures_writers as fw  # noqa: E402

R = 0.025                      # SPlisHSPlasH particleRadius
SPLISH_SUPPORT = 4 * R


def addon():
    return sys.modules[ADDON]


def import_function():
    return addon().operators.import_particles.import_particles


def active():
    return bpy.context.view_layer.objects.active


def splish_output(tmp_path, counts=(12, 12, 12), frames=1, fluid="Fluid", fmt="bgeo", scene=False,
                  origin=(0.0, 0.0, 0.0), gravitation=(0.0, -9.81, 0.0), seed=0):
    """<out>/partio/ParticleData_<fluid>_<n>.bgeo (or <out>/vtk/....vtk) as SPlisHSPlasH writes
    them (id, velocity, density; no mass), optionally with <out>/scene/<name>.json."""
    out = tmp_path / "output" / "DoubleDamBreak"
    folder = out / ("partio" if fmt == "bgeo" else "vtk")
    folder.mkdir(parents=True, exist_ok=True)
    if scene:
        fw.write_splishsplash_scene(str(out), "DoubleDamBreak", R, gravitation)
    paths, states = [], []
    for k in range(frames):
        shift = np.array(origin) + np.array([0.01 * k, -0.015 * k, 0.0])     # the block falls and moves
        pos, rho = fw.splishsplash_state(counts, R, origin=shift, seed=seed + k)
        ids = np.arange(len(pos), dtype=np.int32)
        vel = np.zeros((len(pos), 3), np.float32)
        path = folder / f"ParticleData_{fluid}_{k + 1}.{fmt}"
        if fmt == "bgeo":
            fw.write_bgeo(str(path), pos, [("id", 1, ids), ("velocity", 5, vel), ("density", 0, rho)],
                          compress=True)
        else:
            fw.write_vtk_splishsplash(str(path), pos.astype(np.float32), ids,
                                      [("velocity", vel), ("density", rho.astype(np.float32))])
        paths.append(str(path))
        states.append((pos, rho))
    return paths, states


def dualsphysics_output(tmp_path, dp=0.02, coefh=1.2, with_case=True):
    """<case>_out/particles/PartFluid_0000.vtk (Idp, Vel, Rhop, Type: continuity density, no
    mass) and <case>_out/<case>.xml as GenCase writes it."""
    out = tmp_path / "CaseDambreak_out"
    (out / "particles").mkdir(parents=True)
    h = fw.write_dualsphysics_case(str(out / "CaseDambreak.xml"), dp, coefh) if with_case else None
    pos = fw.jittered_block((14, 10, 8), dp, jitter=0.0).astype(np.float32)
    n = len(pos)
    rng = np.random.default_rng(3)
    rho = (1000.0 * (1 + rng.normal(0, 0.002, n))).astype(np.float32)
    path = out / "particles" / "PartFluid_0000.vtk"
    fw.write_vtk_polydata(str(path), pos, [("Idp", np.arange(n, dtype=np.uint32)), ("Vel", np.zeros((n, 3), np.float32)),
                                           ("Rhop", rho), ("Type", np.full(n, 3, np.uint8))])
    return str(path), h


# ---------------------------------------------------------------------------------------
# item 1: up axis

@pytest.mark.parametrize("case, axis, reason", [
    ("splish_bgeo", "Y", "SPlisHSPlasH"), ("splish_vtk", "Y", "SPlisHSPlasH"),
    ("houdini_bgeo", "Y", "BGEO"), ("dualsphysics", "Z", "gravity"), ("npz", "Z", "no Y-up"),
    ("splish_z_gravity", "Z", "gravity (0, 0, -9.81)")])
def test_up_axis_is_chosen_per_format_with_its_reason(scene, tmp_path, case, axis, reason):
    if case == "splish_bgeo":
        path = splish_output(tmp_path, (4, 4, 4))[0][0]
    elif case == "splish_vtk":
        path = splish_output(tmp_path, (4, 4, 4), fmt="vtk")[0][0]
        os.rename(path, tmp_path / "particles.vtk")      # recognised by its VTK title alone
        path = str(tmp_path / "particles.vtk")
    elif case == "houdini_bgeo":
        path = str(tmp_path / "sim.bgeo")
        fw.write_bgeo(path, fw.jittered_block((4, 4, 4), 0.1), [])
    elif case == "dualsphysics":
        path = dualsphysics_output(tmp_path)[0]
    elif case == "npz":
        path = str(tmp_path / "p.npz")
        np.savez(path, positions=fw.jittered_block((4, 4, 4), 0.1))
    else:
        path = splish_output(tmp_path, (4, 4, 4), scene=True, gravitation=(0, 0, -9.81))[0][0]
    notes = []
    obj = import_function()(bpy.context, [path], notes=notes)
    assert (obj.rotation_euler[0] != 0) == (axis == "Y")
    assert any(f"{axis} up (" in n and reason in n for n in notes), notes
    # through the operator (default AUTO) and forced
    bpy.ops.sph.import_particles(filepath=path, set_up_scene=False)
    assert tuple(active().rotation_euler) == tuple(obj.rotation_euler)
    bpy.ops.sph.import_particles(filepath=path, up_axis="Z", set_up_scene=False)
    assert tuple(active().rotation_euler) == (0.0, 0.0, 0.0)


# ---------------------------------------------------------------------------------------
# item 2: support radius, per solver convention

def h5part_summation(tmp_path, dx=0.02, hdx=1.2):
    """An H5Part step of a code with the cubic spline (support 2h, h = hdx dx), summation
    density and constant masses, h not written."""
    pos = fw.jittered_block((12, 12, 12), dx, seed=4)
    mass = 1000.0 * dx ** 3
    support = 2 * hdx * dx
    rho = fw.summation_density(pos, mass, support)
    path = str(tmp_path / "run.h5part")
    fw.write_h5part(path, {0: {"x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2], "mass": np.full(len(pos), mass),
                               "rho": rho}})
    return path, support


def pysph_dump(tmp_path, dx=0.02, hdx=1.3):
    pos = fw.jittered_block((8, 8, 8), dx, seed=5)
    n = len(pos)
    path = str(tmp_path / "dam_break_100.hdf5")
    fw.write_pysph(path, {"fluid": {"x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2], "h": np.full(n, hdx * dx),
                                    "m": np.full(n, 1000 * dx ** 3), "rho": np.full(n, 1000.0)}})
    return path, 2 * hdx * dx


@pytest.mark.parametrize("case", ["splish_scene", "splish_bgeo", "splish_vtk", "dualsphysics_case",
                                  "pysph", "h5part"])
def test_support_radius_matches_the_solvers_own_value(scene, tmp_path, case):
    if case.startswith("splish"):
        fmt = "vtk" if case == "splish_vtk" else "bgeo"
        path, expected = splish_output(tmp_path, fmt=fmt, scene=case == "splish_scene")[0][0], SPLISH_SUPPORT
        source = "from file: 4 x particleRadius" if case == "splish_scene" else "estimated from densities"
    elif case == "dualsphysics_case":
        path, h = dualsphysics_output(tmp_path)
        expected, source = 2 * h, "from file: 2 x h"
    elif case == "pysph":
        (path, expected), source = pysph_dump(tmp_path), "from file"
    else:
        (path, expected), source = h5part_summation(tmp_path), "estimated from densities"
    assert bpy.ops.sph.import_particles(filepath=path, set_up_scene=False) == {"FINISHED"}
    obj = active()
    assert obj.sph.support_radius == pytest.approx(expected, rel=0.05)
    assert obj.sph.support_source.startswith(source), obj.sph.support_source
    if source.startswith("from file"):
        assert obj.sph.support_radius == pytest.approx(expected, rel=1e-6)


def test_the_spacing_rule_is_the_last_resort_and_follows_the_solver(scene, tmp_path):
    path, _ = dualsphysics_output(tmp_path, dp=0.02, with_case=False)      # no case file, continuity density
    obj = import_function()(bpy.context, [path])
    assert obj.sph.support_source.startswith("from spacing") and "DualSPHysics" in obj.sph.support_source
    assert obj.sph.support_radius == pytest.approx(2 * np.sqrt(3) * 0.02, rel=1e-3)    # lattice: spacing = dp


# ---------------------------------------------------------------------------------------
# item 3: density used, masses derived, NaN masses

def test_file_density_is_used_and_masses_reproduce_it(scene, tmp_path):
    paths, states = splish_output(tmp_path, counts=(12, 12, 12))
    assert bpy.ops.sph.import_particles(filepath=paths[0], set_up_scene=False) == {"FINISHED"}
    obj = active()
    pos, rho = states[0]
    s = obj.sph
    assert (s.density_attribute, s.mass_attribute) == ("density", "")
    assert s.particle_volume == pytest.approx(0.8 * (2 * R) ** 3 * 1000 / np.median(rho), rel=0.05)
    # the renderer's SPH density at the particles equals the file's (bulk and free surface)
    exported = addon().render_engine.scene_export.export_particles(bpy.context.evaluated_depsgraph_get())
    ps = exported.particles
    renderer = addon().render_engine.get_renderer(None)
    grid = renderer.prepare(ps, "CUBIC_SPLINE")
    density = renderer.evaluate(grid, ps.positions, gradients=False)[0][:, 0]
    np.testing.assert_allclose(np.median(density / rho), 1.0, rtol=0.02)
    inside = np.all((pos > pos.min(0) + 3 * R * 2) & (pos < pos.max(0) - 3 * R * 2), axis=1)
    assert np.abs(density[inside] / rho[inside] - 1).max() < 0.05


def test_nan_masses_are_treated_like_bad_densities(scene, tmp_path):
    fluid = fw.jittered_block((8, 8, 8), 0.02, seed=6)
    wall = fw.jittered_block((8, 8, 2), 0.02, origin=(0, 0, -0.04), seed=7)
    pos = np.concatenate([fluid, wall])
    mass = np.concatenate([np.full(len(fluid), 0.008), np.full(len(wall), np.nan)])     # boundary: NaN
    kind = np.repeat([0, 1], [len(fluid), len(wall)]).astype(np.int32)
    path = str(tmp_path / "dam.h5part")
    fw.write_h5part(path, {0: {"x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2], "mass": mass,
                               "rho": np.full(len(pos), 1000.0), "type": kind}})
    assert bpy.ops.sph.import_particles(filepath=path) == {"FINISHED"}
    exported = addon().render_engine.scene_export.export_particles(bpy.context.evaluated_depsgraph_get())
    masses = exported.particles.mass
    assert np.isfinite(masses).all() and np.allclose(masses, 0.008)   # the wall has none: the overall median
    assert any("NaN" in w for w in exported.warnings)
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    img = render_to_exr(scene, str(tmp_path / "nan.exr"))
    assert np.isfinite(img).all() and addon().render_engine.last_render_stats["particles"] == len(pos)


def three_fluids(tmp_path, materials=None, frames=3, emitted=70):
    """Three SPlisHSPlasH fluid series in one output folder (Fluid1..Fluid3, ``materials``:
    {fluid: density0}, default 1000 each); Fluid3 is emitted: its first frame holds ``emitted``
    particles with density 0, as SPlisHSPlasH writes just-emitted particles. Returns the
    first files and {fluid: [(positions, density) per frame]}."""
    rest = materials or {f"Fluid{k}": 1000.0 for k in (1, 2, 3)}
    out = tmp_path / "output" / "ThreeFluids"
    folder = out / "partio"
    folder.mkdir(parents=True)
    if materials:
        fw.write_splishsplash_scene(str(out), "ThreeFluids", R, materials=materials)
    firsts, states = [], {}
    for k, fluid in enumerate(rest):
        states[fluid] = []
        for f in range(frames):
            pos, rho = fw.splishsplash_state((8, 8, 8), R, rest[fluid], origin=(0.6 * k, 0.0, 0.0), seed=10 * k + f)
            if k == 2 and f == 0:
                pos, rho = pos[:emitted], np.zeros(emitted)
            path = folder / f"ParticleData_{fluid}_{f + 1}.bgeo"
            fw.write_bgeo(str(path), pos, [("id", 1, np.arange(len(pos), dtype=np.int32)),
                                           ("density", 0, rho)], compress=True)
            states[fluid].append((pos, rho))
            if f == 0:
                firsts.append(str(path))
    return firsts, states


def exported_masses_and_densities(scene):
    """Per phase value: (masses, densities) the renderer receives for the current frame."""
    ps = addon().render_engine.scene_export.export_particles(bpy.context.evaluated_depsgraph_get()).particles
    rho = ps.mass / ps.attr_weight[:, 1]                     # attr_weight[:, 1] = m / rho
    return {v: (ps.mass[ps.phase_slot == k], rho[ps.phase_slot == k]) for k, v in enumerate(ps.phase_values)}, ps


@pytest.mark.parametrize("with_scene", [True, False])
def test_a_fluid_emitted_with_zero_densities_keeps_every_fluids_densities(scene, tmp_path, with_scene):
    materials = {"Fluid1": 1000.0, "Fluid2": 800.0, "Fluid3": 1200.0} if with_scene else None
    firsts, states = three_fluids(tmp_path, materials)
    notes = []
    obj = import_function()(bpy.context, firsts, notes=notes)
    s = obj.sph
    assert (s.density_attribute, s.mass_attribute) == ("density", "")
    rows = {m.value: m.rest_density for m in s.phases}
    if with_scene:                                           # the solver's density0, per fluid
        assert rows == {0: 1000.0, 1: 800.0, 2: 1200.0}
        assert any("density0 of 'Fluid3'" in n for n in notes), notes
    else:                                # Fluid3's from its second frame, the others' their own
        assert rows[2] == pytest.approx(np.median(states["Fluid3"][1][1]), rel=1e-6)
        assert rows[0] == pytest.approx(np.median(states["Fluid1"][0][1]), rel=1e-6)
    per_phase, ps = exported_masses_and_densities(scene)
    assert ps.count == 2 * 512 + 70
    for value, fluid in enumerate(("Fluid1", "Fluid2", "Fluid3")):
        mass, rho = per_phase[value]
        assert np.allclose(mass, rows[value] * s.particle_volume, rtol=1e-5)   # constant per fluid
        if fluid != "Fluid3":                               # every particle its own file density
            np.testing.assert_allclose(rho, states[fluid][0][1], rtol=1e-5)
    # the emitted particles: no density of their own yet, their fluid's rest density
    np.testing.assert_allclose(per_phase[2][1], rows[2], rtol=1e-5)
    # masses as the solver made them: density0 x 0.8 (2r)^3 (the fixture's convention); without
    # the scene file the volume is relative to the median densities, the masses are the same
    for value, rho0 in enumerate((materials or {}).values() or (1000.0,) * 3):
        assert np.median(per_phase[value][0]) == pytest.approx(rho0 * 0.8 * (2 * R) ** 3, rel=0.03)
    if with_scene:
        assert s.particle_volume == pytest.approx(0.8 * (2 * R) ** 3, rel=0.03)
    # the renderer's SPH density at Fluid2's particles is the file's (column densities follow)
    renderer = addon().render_engine.get_renderer(None)
    grid = renderer.prepare(ps, "CUBIC_SPLINE")
    try:
        fluid2 = ps.positions[ps.phase_slot == 1]
        density = renderer.evaluate(grid, fluid2, gradients=False)[0][:, 1]
    finally:
        grid.release()
    np.testing.assert_allclose(np.median(density / states["Fluid2"][0][1]), 1.0, rtol=0.02)
    # a later frame: Fluid3's particles now carry their own densities
    scene.frame_set(scene.frame_current + 1)
    per_phase, _ = exported_masses_and_densities(scene)
    np.testing.assert_allclose(per_phase[2][1], states["Fluid3"][1][1], rtol=1e-5)
    assert np.allclose(per_phase[2][0], rows[2] * s.particle_volume, rtol=1e-5)


def test_masses_come_from_the_solvers_rest_density_and_volume(scene, tmp_path):
    """No valid density in the first frame of any fluid: the scene file's density0 and
    SPlisHSPlasH's particle volume (2r)^3 (the convention of the obstacle_akinci run)."""
    out = tmp_path / "output" / "Emitter"
    (out / "partio").mkdir(parents=True)
    fw.write_splishsplash_scene(str(out), "Emitter", R, materials={"Water": 997.0})
    pos = fw.jittered_block((5, 5, 5), 2 * R, seed=3)
    path = str(out / "partio" / "ParticleData_Water_1.bgeo")
    fw.write_bgeo(path, pos, [("density", 0, np.zeros(len(pos)))], compress=True)
    obj = import_function()(bpy.context, [path])
    assert obj.sph.density_attribute == "density"
    assert obj.sph.particle_volume == pytest.approx((2 * R) ** 3, rel=1e-6)
    assert obj.sph.phases[0].rest_density == 997.0
    per_phase, _ = exported_masses_and_densities(scene)
    np.testing.assert_allclose(per_phase[0][0], 997.0 * (2 * R) ** 3, rtol=1e-5)
    np.testing.assert_allclose(per_phase[0][1], 997.0, rtol=1e-5)


# ---------------------------------------------------------------------------------------
# item 4: distinct phase looks, the transfer-function chooser, robust ranges

def test_phases_get_distinct_colour_blind_safe_looks_and_solids_look_solid(scene, tmp_path):
    a = splish_output(tmp_path, (5, 5, 5), frames=2, fluid="Fluid1")[0]
    b = splish_output(tmp_path, (5, 5, 5), frames=2, fluid="Fluid2", origin=(0.4, 0, 0))[0]
    wall = str(Path(a[0]).parent / "rb_particle_data_0_1.bgeo")
    fw.write_bgeo(wall, fw.jittered_block((10, 1, 10), 0.05), [])
    wall2 = str(Path(a[0]).parent / "rb_particle_data_0_2.bgeo")
    fw.write_bgeo(wall2, fw.jittered_block((10, 1, 10), 0.05), [])
    assert bpy.ops.sph.import_particles(directory=str(Path(a[0]).parent),
                                        files=[{"name": os.path.basename(p)} for p in (a[0], b[0], wall)]) == {"FINISHED"}
    obj = active()
    rows = sorted(obj.sph.phases, key=lambda m: m.value)
    assert [m.name for m in rows] == ["ParticleData_Fluid1", "ParticleData_Fluid2", "rb_particle_data_0"]
    fluids, solid = rows[:2], rows[2]
    colours = [tuple(round(c, 4) for c in m.color) for m in fluids]
    assert len(set(colours)) == 2 and all(max(c) - min(c) > 0.2 for c in colours)   # coloured, distinct
    assert all(m.surface_opacity > 0 and m.absorption > 0 for m in fluids)             # a visible surface
    assert solid.surface_opacity == 1.0 and solid.absorption == 0 and solid.emission == 0
    assert all(m.tf_range == "PERCENTILES" for m in rows)


def test_id_attributes_come_last_and_percentile_ranges_ignore_an_outlier(scene, tmp_path):
    paths = splish_output(tmp_path, (4, 4, 4))[0]
    obj = import_function()(bpy.context, paths[:1])
    choices = [c[2] for c in addon().scene_data.attributes.attribute_choices(obj.data)]
    assert choices[-1] == "id" and choices[0] != "id"
    values = np.concatenate([np.linspace(0, 1, 999), [1e6]])
    auto_range = addon().render_engine.scene_export.auto_range
    assert auto_range(values, "AUTO")[1] == 1e6
    lo, hi = auto_range(values, "PERCENTILES")
    assert lo == pytest.approx(0.01, abs=2e-3) and hi == pytest.approx(0.99, abs=2e-3)


# ---------------------------------------------------------------------------------------
# items 5 and 6: scene set-up, per-frame gap count, relative paths

def _all_inside(scene, objects, states):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector
    bpy.context.view_layer.update()
    for obj, frames_of_obj in zip(objects, states):
        m = obj.matrix_world
        for pos in frames_of_obj:
            for p in pos[:: max(1, len(pos) // 400)].tolist() + [pos.min(0).tolist(), pos.max(0).tolist()]:
                v = world_to_camera_view(scene, scene.camera, m @ Vector(p))
                if not (0 <= v.x <= 1 and 0 <= v.y <= 1 and v.z > 0):
                    return False
    return True


def test_set_up_scene_renders_the_series_framed_and_lit(scene, tmp_path):
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.frame_start, scene.frame_end = 1, 250
    series_paths, states = [], []
    for k, name in enumerate(("Fluid1", "Fluid2", "Fluid3")):
        paths, st = splish_output(tmp_path, (4, 4, 4), frames=6, fluid=name, origin=(0.3 * k, 0, 0))
        series_paths.append(paths[0])
        states.append([p for p, _ in st])
    assert bpy.ops.sph.import_particles(directory=os.path.dirname(series_paths[0]),
                                        files=[{"name": os.path.basename(p)} for p in series_paths]) == {"FINISHED"}
    obj = active()
    assert scene.render.engine == "SPH_STOCHASTIC"
    assert (scene.frame_start, scene.frame_end) == (1, 6)
    assert any(o.type == "LIGHT" and o.data.type == "SUN" for o in scene.objects)
    every_frame = [np.concatenate([states[s][k] for s in range(3)]) for k in range(6)]
    assert _all_inside(scene, [obj], [every_frame])
    assert addon().scene_data.series.missing_steps(obj.sph_source) == (0, 0)    # 18 files, 6 frames
    # View > Frame SPH Data on a scene whose camera looks away
    scene.camera.location = (50, 50, 50)
    assert not _all_inside(scene, [obj], [every_frame])
    assert bpy.ops.sph.frame_data() == {"FINISHED"}
    assert _all_inside(scene, [obj], [every_frame])


def _npz_series(folder, name, count, origin):
    """``count`` files of a 6 x 6 x 6 block of particles at ``origin``; their positions."""
    folder.mkdir(parents=True, exist_ok=True)
    pos = (np.stack(np.meshgrid(*[np.arange(6)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.05
           + np.float32(origin)).astype(np.float32)
    for k in range(1, count + 1):
        np.savez(folder / f"{name}_{k:04d}.npz", positions=pos)
    return str(folder / f"{name}_0001.npz"), pos


def test_set_up_scene_beside_a_series_keeps_its_frames_and_frames_both(scene, tmp_path):
    """A second import with Set Up Scene: the range still covers the first, longer series (it
    was cut to the new one's 1 - 3) and the camera frames both objects (it framed the new one alone)."""
    fluid_path, fluid_pos = _npz_series(tmp_path / "fluid", "fluid", 20, (0, 0, 0))
    tracer_path, tracer_pos = _npz_series(tmp_path / "tracer", "tracer", 3, (3.0, 0, 0))
    fluid = import_function()(bpy.context, [fluid_path], set_up_scene=True)
    assert (scene.frame_start, scene.frame_end) == (1, 20)            # the first import: its series
    tracer = import_function()(bpy.context, [tracer_path], set_up_scene=True)
    assert (scene.frame_start, scene.frame_end) == (1, 20)
    assert _all_inside(scene, [fluid, tracer], [[fluid_pos], [tracer_pos]])


@pytest.mark.parametrize("hidden_by", ["object", "collection"])
def test_set_up_scene_beside_a_series_hidden_from_render_takes_in_neither_its_frames_nor_its_box(
        scene, tmp_path, hidden_by):
    """What the render does not show sets neither the frame range nor the framing (the range
    took in the hidden series' 20 frames while the camera left it out)."""
    fluid_path, fluid_pos = _npz_series(tmp_path / "fluid", "fluid", 20, (0, 0, 0))
    tracer_path, tracer_pos = _npz_series(tmp_path / "tracer", "tracer", 3, (3.0, 0, 0))
    fluid = import_function()(bpy.context, [fluid_path], set_up_scene=True)
    if hidden_by == "object":
        fluid.hide_render = True
    else:                                           # Disable in Renders on the collection it is in
        held = bpy.data.collections.new("held")
        scene.collection.children.link(held)
        held.objects.link(fluid)
        scene.collection.objects.unlink(fluid)
        held.hide_render = True
    tracer = import_function()(bpy.context, [tracer_path], set_up_scene=True)
    assert (scene.frame_start, scene.frame_end) == (1, 3)
    assert _all_inside(scene, [tracer], [[tracer_pos]])
    assert not _all_inside(scene, [fluid], [[fluid_pos]])      # framed on the tracer alone, 3 m beside


@pytest.mark.parametrize("fps, expected", [(30, (30, 1.0)), (None, (25, 1.0)), (12.5, (13, 13 / 12.5))])
def test_set_up_scene_plays_a_series_at_the_solvers_output_rate(scene, tmp_path, fps, expected):
    """SPlisHSPlasH writes its files dataExportFPS a simulated second (25 where the scene file
    sets none): Set Up Scene plays them at that rate (playback in real time; motion blur's
    velocity per frame is velocity / frame rate), fps / fps_base for a rate that is no integer.
    Without a scene file the scene's frame rate stays."""
    scene.render.fps, scene.render.fps_base = 24, 1.0
    paths, _ = splish_output(tmp_path, (4, 4, 4), frames=3, scene=True)
    scene_file = tmp_path / "output" / "DoubleDamBreak" / "scene" / "DoubleDamBreak.json"
    data = json.loads(scene_file.read_text())
    if fps is not None:
        data["Configuration"]["dataExportFPS"] = fps
    scene_file.write_text(json.dumps(data))
    import_function()(bpy.context, paths[:1], set_up_scene=True)
    assert scene.render.fps == expected[0] and scene.render.fps_base == pytest.approx(expected[1])
    assert scene.render.fps / scene.render.fps_base == pytest.approx(fps or 25)
    scene.render.fps = 24
    other, _ = splish_output(tmp_path / "bare", (4, 4, 4), frames=3)
    import_function()(bpy.context, other[:1], set_up_scene=True)
    assert scene.render.fps == 24


def test_gaps_are_counted_per_frame_not_per_file(scene, tmp_path):
    firsts = []
    for k, name in enumerate(("A", "B", "C")):
        paths, _ = splish_output(tmp_path, (3, 3, 3), frames=6, fluid=name, origin=(0.2 * k, 0, 0))
        firsts.append(paths)
    os.remove(firsts[1][3])                     # series B lacks frame 4
    for s in range(3):                          # no series has frame 5
        os.remove(firsts[s][4])
    obj = import_function()(bpy.context, [p[0] for p in firsts])
    assert addon().scene_data.series.missing_steps(obj.sph_source) == (1, 1)


def test_saved_paths_are_relative_so_the_project_folder_can_move(scene, tmp_path):
    project = tmp_path / "project"
    paths, states = splish_output(project, (3, 3, 3), frames=2)
    obj = import_function()(bpy.context, paths[:1])
    name = obj.name
    bpy.ops.wm.save_as_mainfile(filepath=str(project / "render.blend"))
    moved = tmp_path / "elsewhere"
    os.rename(project, moved)
    bpy.ops.wm.open_mainfile(filepath=str(moved / "render.blend"))
    if ADDON not in bpy.context.preferences.addons:
        from conftest import enable_addon
        enable_addon()
    obj = bpy.data.objects[name]
    assert all(f.path.startswith("//") for f in obj.sph_source.files)
    bpy.context.scene.frame_set(2)
    n = len(obj.data.vertices)
    co = np.empty(3 * n, np.float32)
    obj.data.vertices.foreach_get("co", co)
    np.testing.assert_allclose(co.reshape(n, 3), states[1][0], rtol=1e-6)


# ---------------------------------------------------------------------------------------
# item 7: background progress lines

def test_background_render_prints_a_line_per_pass(scene, tmp_path, capfd):
    assert bpy.app.background
    bpy.ops.sph.add_demo_dataset(count=3000)
    scene.sph.samples = 3
    scene.frame_set(4)
    render_to_exr(scene, str(tmp_path / "p.exr"))
    lines = [ln for ln in capfd.readouterr().out.splitlines() if "| Pass " in ln]
    assert [ln.split("| Pass ")[1].split(" ")[0] for ln in lines] == ["1/3", "2/3", "3/3"]
    assert all("Frame 4" in ln and "Elapsed" in ln and "Remaining" in ln for ln in lines)
    assert lines[-1].endswith("Remaining 00:00.00")
    clock = sys.modules[ADDON + ".render_engine.progress"].clock
    assert (clock(65.25), clock(3725.5)) == ("01:05.25", "01:02:05.50")


# ---------------------------------------------------------------------------------------
# Phantom's native dumps (readers/phantom.py)

def phantom_run(tmp_path, n=3000, frames=3):
    """disc_00000 ... as Phantom names its dumps (no extension): a gas and dust disc and a sink;
    (the smoothing lengths, the types)."""
    rng = np.random.default_rng(8)
    r, phi = rng.uniform(0.5, 2.0, n), rng.uniform(0, 2 * np.pi, n)
    h = (0.08 * r).astype(np.float32)
    itype = np.where(np.arange(n) < 2 * n // 3, 1, 7).astype(np.int8)
    for k in range(frames):
        fw.write_phantom_dump(tmp_path / f"disc_{k:05d}",
                              {"x": r * np.cos(phi + 0.1 * k), "y": r * np.sin(phi + 0.1 * k),
                               "z": rng.normal(0, 0.05, n), "h": h, "itype": itype},
                              {"hfact": 1.2, "massoftype": [1e-6, 0, 0, 0, 0, 0, 2e-7], "time": 0.1 * k},
                              {"x": np.zeros(1), "y": np.zeros(1), "z": np.zeros(1), "m": np.ones(1)})
    (tmp_path / "disc01.ev").write_text("# time ekin\n0 1\n")
    return h, itype


def test_a_phantom_run_imports_as_a_series_of_gas_and_dust_and_renders(scene, tmp_path):
    n = 3000
    h, _ = phantom_run(tmp_path, n)
    path = str(tmp_path / "disc_00001")
    assert bpy.ops.sph.import_particles(filepath=path) == {"FINISHED"}
    obj = active()
    s = obj.sph
    assert [m.name for m in s.phases] == ["gas", "dust"]
    assert all(m.surface_opacity == 0 and m.absorption > 0 for m in s.phases)   # no free surface: volumes
    assert (s.mass_attribute, s.density_attribute) == ("mass", "density")
    assert tuple(obj.rotation_euler) == (0.0, 0.0, 0.0)                  # Z up
    assert s.support_radius == pytest.approx(2 * float(np.mean(h)), rel=1e-6)
    assert s.support_source.startswith("from file: 2 x mean(h) (Phantom M4 kernel)"), s.support_source
    assert (scene.frame_start, scene.frame_end) == (1, 3)
    assert len(obj.data.vertices) == n                                   # the sink is not a particle
    scene.render.film_transparent = True
    img = render_to_exr(scene, str(tmp_path / "disc.exr"))
    assert (img[..., 3] > 0.01).mean() > 0.05                            # the disc is in the frame



def test_a_disc_whose_few_particles_flew_far_is_framed_as_a_disc(scene, tmp_path):
    """Set Up Scene frames where the matter is: 0.2 % of a disc's particles ejected 10-30 disc
    radii away left it a dot of a few pixels in the frame."""
    rng = np.random.default_rng(5)
    n = 20000
    r, phi = np.sqrt(rng.uniform(1, 100, n)), rng.uniform(0, 2 * np.pi, n)
    x, y, z = r * np.cos(phi), r * np.sin(phi), rng.normal(0, 0.3, n)
    far = rng.choice(n, 40, replace=False)
    out, angle = rng.uniform(100, 300, 40), rng.uniform(0, 2 * np.pi, 40)
    x[far], y[far], z[far] = out * np.cos(angle), out * np.sin(angle), rng.normal(0, 5, 40)
    fw.write_phantom_dump(tmp_path / "disc_00000", {"x": x, "y": y, "z": z, "h": np.full(n, 0.3, np.float32)},
                          {"hfact": 1.2, "massoftype": [1e-6]})
    assert bpy.ops.sph.import_particles(filepath=str(tmp_path / "disc_00000"), as_sequence=False) == {"FINISHED"}
    scene.render.film_transparent = True
    img = render_to_exr(scene, str(tmp_path / "disc.exr"))
    assert (img[..., 3] > 0.01).mean() > 0.15


def test_a_collapsing_phantom_cloud_gets_each_dumps_own_support(scene, tmp_path):
    """Each Phantom dump carries its own h: a series takes each frame's support from its dump
    (a cloud whose h shrinks 10x kept the first dump's, its column density 43 % low)."""
    rng = np.random.default_rng(4)
    base = rng.normal(0, 1, (2000, 3))
    for k, size in enumerate((1.0, 0.3, 0.1)):
        p = base * size
        fw.write_phantom_dump(tmp_path / f"cloud_{k:05d}",
                              {"x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "h": np.full(2000, 0.15 * size, np.float32)},
                              {"hfact": 1.2, "massoftype": [1e-5], "time": float(k)})
    assert bpy.ops.sph.import_particles(filepath=str(tmp_path / "cloud_00000")) == {"FINISHED"}
    obj = active()
    assert obj.sph_source.support_per_file
    supports = []
    for frame in (1, 2, 3, 1):
        scene.frame_set(frame)
        supports.append(round(obj.sph.support_radius, 6))
    assert supports == [0.3, 0.09, 0.03, 0.3]
    obj.sph_source.support_per_file = False                  # the user's own radius stays
    obj.sph.support_radius = 0.2
    scene.frame_set(2)
    assert obj.sph.support_radius == pytest.approx(0.2)


def test_what_every_frame_of_a_series_holds_is_said_once(scene, tmp_path, capfd):
    import warnings
    frames = addon().readers.frames
    phantom_run(tmp_path, n=500, frames=4)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert bpy.ops.sph.import_particles(filepath=str(tmp_path / "disc_00000")) == {"FINISHED"}
    # Set Up Scene reads every frame to frame the camera: it says nothing of each file
    assert not [w for w in caught if "sink particle" in str(w.message)]
    read_ahead = frames.READ_AHEAD
    frames.READ_AHEAD = False
    try:
        frames.clear_cache()
        capfd.readouterr()
        for frame in (1, 2, 3, 4):                       # every frame decoded while it is shown
            scene.frame_set(frame)
        printed = capfd.readouterr().out
    finally:
        frames.READ_AHEAD = read_ahead
    assert printed.count("sink particle") == 1 and "disc_00001" in printed     # the first frame that has it


# ---------------------------------------------------------------------------------------
# a solver's particle kinds (readers/solvers.py SOLVER_KINDS)

def gpusph_run(tmp_path, frames=3, dp=0.05):
    """PART_00000.vtp ... as GPUSPH's VTKWriter writes a two-fluid dam break: Part type (0
    fluid, 1 boundary, 3 test point), Part flags, Fluid number, Part id; the test points'
    Density NaN. (fluid 0 count, fluid 1 count, boundary count)."""
    water = fw.jittered_block((8, 8, 6), dp, origin=(0.05, 0.05, 0.05), seed=1)
    oil = fw.jittered_block((6, 8, 6), dp, origin=(0.5, 0.05, 0.05), seed=2)
    floor = fw.jittered_block((20, 12, 1), dp, origin=(0.0, 0.0, 0.0), jitter=0.0)
    probes = np.array([[0.3, 0.2, 0.1], [0.6, 0.2, 0.1]])
    for k in range(frames):
        pos = np.concatenate([water + [0.02 * k, 0, 0], oil, floor, probes])
        kind = np.concatenate([np.zeros(len(water) + len(oil)), np.ones(len(floor)), np.full(2, 3)]).astype(np.uint8)
        fluid = np.concatenate([np.zeros(len(water)), np.ones(len(oil)), np.zeros(len(floor) + 2)]).astype(np.uint8)
        n = len(pos)
        fw.write_vtk_xml(str(tmp_path / f"PART_{k:05d}.vtp"), pos,
                         [("Pressure", np.zeros(n, np.float32)), ("Velocity", np.zeros((n, 3), np.float32)),
                          ("Density", np.where(kind == 3, np.nan, np.where(fluid == 1, 900.0, 1000.0)).astype(np.float32)),
                          ("Mass", np.full(n, 1000.0 * dp ** 3, np.float32)), ("Part type", kind),
                          ("Part flags", np.zeros(n, np.uint16)), ("Fluid number", fluid),
                          ("Part id", np.arange(n, dtype=np.uint32))], gpusph_headers=True)
    return len(water), len(oil), len(floor)


def write_wave_gages(path, gauges):
    """WaveGage_<n>.vtu as GPUSPH's VTKWriter::write_WaveGage writes it: ascii, a vertex cell per
    gauge, no point data."""
    n = len(gauges)
    ints = lambda values: "\t".join(str(v) for v in values)
    path.write_text("<?xml version='1.0'?>\n<VTKFile type='UnstructuredGrid'  version='0.1'  "
                    "byte_order='LittleEndian'>\n <UnstructuredGrid>\n"
                    f"  <Piece NumberOfPoints='{n}' NumberOfCells='{n}'>\n   <Points>\n"
                    "\t<DataArray type='Float32' NumberOfComponents='3' format='ascii'>\n"
                    + "\t".join(f"{x}\t{y}\t{z}" for x, y, z in gauges) + "\n\t</DataArray>\n   </Points>\n"
                    "   <Cells>\n\t<DataArray type='Int32' Name='connectivity' format='ascii'>\n"
                    f"{ints(range(n))}\n\t</DataArray>\n"
                    "\t<DataArray type='Int32' Name='offsets' format='ascii'>\n"
                    f"{ints(range(1, n + 1))}\n\t</DataArray>\n"
                    "\t<DataArray type='Int32' Name='types' format='ascii'>\n"
                    f"{ints([1] * n)}\n\t</DataArray>\n   </Cells>\n  </Piece>\n </UnstructuredGrid>\n</VTKFile>\n")


def test_a_gpusph_two_fluid_run_gets_a_phase_per_fluid_and_a_solid_floor(scene, tmp_path):
    water, oil, floor = gpusph_run(tmp_path)
    assert bpy.ops.sph.import_particles(filepath=str(tmp_path / "PART_00000.vtp")) == {"FINISHED"}
    obj = active()
    s = obj.sph
    assert s.phase_attribute == "phase"
    rows = sorted(s.phases, key=lambda m: m.value)
    assert [(m.value, m.name) for m in rows] == [(0, "fluid 0"), (1, "boundary"), (16, "fluid 1")]
    fluid0, wall, fluid1 = rows
    assert wall.surface_opacity == 1.0 and wall.absorption == 0              # the floor is a solid
    assert fluid0.absorption > 0 and fluid1.absorption > 0
    assert tuple(fluid0.color) != tuple(fluid1.color)                        # two fluids, two colours
    assert len(obj.data.vertices) == water + oil + floor                     # the probes are not matter
    assert (scene.frame_start, scene.frame_end) == (1, 3)
    assert s.support_source.startswith("from spacing"), s.support_source
    assert "GPUSPH" in s.support_source
    scene.frame_set(3)                                                       # a later frame: the same phases
    values = np.zeros(len(obj.data.vertices), np.int32)
    obj.data.attributes["phase"].data.foreach_get("value", values)
    assert np.bincount(values, minlength=17)[[0, 1, 16]].tolist() == [water, floor, oil]
    scene.render.film_transparent = True
    img = render_to_exr(scene, str(tmp_path / "gpusph.exr"))
    assert (img[..., 3] > 0.01).mean() > 0.05


def gpusph_collection(tmp_path, frames=3, missing=False):
    """GPUSPH's VTUinp.pvd beside its particles: a Planes (PLANES.vtu, the walls as quads), a
    Particles and a WaveGages data set (two gauges far from the fluid) per written time."""
    quads = np.array([[0, 1, 2, 3], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])
    corners = np.array([[x, y, z] for z in (0, 0.6) for x, y in ((0, 0), (1, 0), (1, 0.6), (0, 0.6))], float)
    fw.write_meshio_mesh(str(tmp_path / "PLANES.vtu"), corners, [("quad", quads)])
    entries = []
    for k in range(frames + int(missing)):
        entries.append(f"  <DataSet timestep='{0.1 * k:g}' group='0' name='Planes' file='PLANES.vtu'/>")
        entries.append(f"  <DataSet timestep='{0.1 * k:g}' group='1' name='Particles' file='PART_{k:05d}.vtp'/>")
        if k < frames:
            write_wave_gages(tmp_path / f"WaveGage_{k:05d}.vtu", [(0.2, 0.3, 0.4), (3.0, 0.3, 0.4)])
            entries.append(f"  <DataSet timestep='{0.1 * k:g}' group='2' name='WaveGages' "
                           f"file='WaveGage_{k:05d}.vtu'/>")
    path = tmp_path / "VTUinp.pvd"
    path.write_text("<?xml version='1.0'?>\n<VTKFile type='Collection' version='0.1'>\n <Collection>\n"
                    + "\n".join(entries) + "\n </Collection>\n</VTKFile>\n")
    return str(path)


def test_a_gpusph_collection_imports_its_particle_series_in_its_walls(scene, tmp_path):
    water, oil, floor = gpusph_run(tmp_path)
    objects = set(bpy.data.objects)
    assert bpy.ops.sph.import_particles(filepath=gpusph_collection(tmp_path)) == {"FINISHED"}
    new = [o for o in bpy.data.objects if o not in objects and o.type == "MESH"]
    (obj,) = [o for o in new if o.sph.is_particles]          # the wave gauges are probes, not matter
    assert len(obj.sph_source.files) == 3 and (scene.frame_start, scene.frame_end) == (1, 3)
    assert sorted(m.name for m in obj.sph.phases) == ["boundary", "fluid 0", "fluid 1"]
    assert len(obj.data.vertices) == water + oil + floor
    # the planes: a container whose every face looks at the fluid, its back faces culled
    (walls,) = [o for o in new if not o.sph.is_particles]
    assert walls.data.materials[0].use_backface_culling and not walls.visible_shadow
    pos = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", pos)
    centre = pos.reshape(-1, 3).mean(0)
    for poly in walls.data.polygons:
        assert np.dot(np.array(poly.normal), centre - np.array(poly.center)) > 0
    # a camera at the side sees the fluid through the near wall
    cam = scene.camera
    cam.location, cam.rotation_euler = (0.5, -4.0, 0.2), (np.pi / 2, 0.0, 0.0)
    scene.render.resolution_x = scene.render.resolution_y = 32
    scene.render.film_transparent = True
    middle = (slice(12, 20), slice(12, 20))
    seen = render_to_exr(scene, str(tmp_path / "in.exr"))[middle][..., :3]
    walls.data.materials[0].use_backface_culling = False
    closed = render_to_exr(scene, str(tmp_path / "closed.exr"))[middle][..., :3]
    assert np.abs(seen - closed).mean() > 0.05           # culling off, the near wall; on, what it holds


def test_a_collection_listing_a_missing_file_changes_nothing(scene, tmp_path):
    gpusph_run(tmp_path)
    before = set(bpy.data.objects)
    with pytest.raises(RuntimeError, match=r"VTUinp\.pvd: 1 of the 8 files it lists are not there"):
        bpy.ops.sph.import_particles(filepath=gpusph_collection(tmp_path, missing=True))
    assert set(bpy.data.objects) == before


# DualSPHysics' native output (readers/bi4.py)

def dualsphysics_bi4_run(tmp_path, frames=3, dp=0.02, coefh=1.2):
    """<case>_out/data/Part_0000.bi4 ... and Part_Head.ibi4 as DualSPHysics writes them: a floor
    of fixed boundary particles (ids first) under a block of water, gravity along -Y (a case
    set up Y-up), the particles in a shuffled order as the solver saves them."""
    data = tmp_path / "CaseTank_out" / "data"
    data.mkdir(parents=True)
    floor = fw.jittered_block((16, 1, 12), dp, origin=(-2 * dp, -dp, -2 * dp), jitter=0.0)
    water = fw.jittered_block((12, 10, 8), dp, origin=(0.0, 0.0, 0.0), jitter=0.0)
    counts = (len(floor), 0, 0, len(water))
    rng = np.random.default_rng(4)
    order = rng.permutation(sum(counts))
    ids = order.astype(np.uint32)
    rest = np.concatenate([floor, water])
    rho = (1000.0 * (1 + rng.normal(0, 0.002, len(ids)))).astype(np.float32)
    for k in range(frames):
        pos = rest.copy()
        pos[len(floor):, 1] -= 0.002 * k                          # the water settles
        fw.write_dualsphysics_bi4(data, k, ids, pos[order].astype(np.float32), np.zeros((len(ids), 3), np.float32),
                                  rho, counts, dp, coefh, time=0.05 * k, head={"gravity": (0.0, -9.81, 0.0)})
    return data, counts, coefh * np.sqrt(3.0) * dp


def test_a_dualsphysics_bi4_run_imports_as_a_series_of_walls_and_water_and_renders(scene, tmp_path):
    data, counts, h = dualsphysics_bi4_run(tmp_path)
    notes = []
    obj = import_function()(bpy.context, [str(data / "Part_0001.bi4")], notes=notes)
    s = obj.sph
    assert [m.name for m in s.phases] == ["fixed boundary", "fluid"]
    walls, water = s.phases
    assert walls.surface_opacity == 1.0 and walls.absorption == 0.0         # solid: the boundary look
    assert water.absorption > 0 and water.surface_opacity > 0
    assert (s.mass_attribute, s.density_attribute) == ("mass", "Rhop")
    assert s.support_radius == pytest.approx(2 * h, rel=1e-6)               # 2 x H from the file
    assert s.support_source.startswith("from file: 2 x H"), s.support_source
    assert obj.rotation_euler[0] != 0                                      # Y up: gravity along -Y
    assert any("Y up (" in n and "Part_Head.ibi4" in n for n in notes), notes
    assert len(obj.data.vertices) == sum(counts)
    assert bpy.ops.sph.import_particles(filepath=str(data / "Part_0000.bi4")) == {"FINISHED"}
    obj = active()
    assert (scene.frame_start, scene.frame_end) == (1, 3)
    scene.render.film_transparent = True
    img = render_to_exr(scene, str(tmp_path / "tank.exr"))
    assert (img[..., 3] > 0.01).mean() > 0.05                              # the tank is in the frame


# ---------------------------------------------------------------------------------------
# containers of boundary particles are cut away (scene_data/looks.py cut_away_containers)

def tank_and_water(dp=0.05):
    """An open tank of boundary particles (walls and floor 2 thick) around a block of water,
    and a plate standing in it."""
    box = fw.jittered_block((24, 16, 12), dp, origin=(-0.1, -0.1, -0.1), jitter=0.0)
    inside = ((box[:, 0] > 0.0) & (box[:, 0] < 1.0) & (box[:, 1] > 0.0) & (box[:, 1] < 0.6) & (box[:, 2] > 0.0))
    water = fw.jittered_block((18, 10, 6), dp, origin=(0.04, 0.04, 0.04), jitter=0.0)
    plate = fw.jittered_block((2, 10, 9), dp, origin=(0.5, 0.04, 0.04), jitter=0.0)
    return box[~inside], water[~((water[:, 0] > 0.45) & (water[:, 0] < 0.65))], plate


def test_a_tank_of_boundary_particles_is_cut_away_and_its_obstacle_drawn(scene, tmp_path):
    walls, water, plate = tank_and_water()
    out = tmp_path / "partio"
    out.mkdir()
    names = {"ParticleData_Fluid_1.bgeo": water, "rb_particle_data_0_1.bgeo": walls, "rb_particle_data_1_1.bgeo": plate}
    for name, pos in names.items():
        fw.write_bgeo(str(out / name), pos, [])
    notes = []
    objs = import_function()(bpy.context, [str(out / n) for n in names], up_axis="Z", notes=notes)
    phase = {o.name: o.sph.phases[0] for o in objs}                  # one object per file, one phase each
    assert phase["rb_particle_data_0_1"].cutaway and phase["rb_particle_data_0_1"].surface_opacity == 1.0
    assert not phase["rb_particle_data_1_1"].cutaway                 # the plate is an obstacle: drawn
    assert not phase["ParticleData_Fluid_1"].cutaway
    assert any("rb_particle_data_0" in n and "cut away" in n for n in notes), notes


def test_a_dualsphysics_tank_is_seen_into(scene, tmp_path):
    """PartVTK's Type 0 walls around Type 3 water, one object: the walls' near side is cut away
    in the render: a camera at the side sees the water's colour, not the grey wall."""
    walls, water, _ = tank_and_water()
    pos = np.concatenate([walls, water]).astype(np.float32)
    typ = np.concatenate([np.zeros(len(walls)), np.full(len(water), 3)]).astype(np.uint8)
    path = tmp_path / "PartAll_0000.vtk"
    fw.write_vtk_polydata(str(path), pos, [("Idp", np.arange(len(pos), dtype=np.uint32)), ("Type", typ),
                                           ("Rhop", np.full(len(pos), 1000.0, np.float32))])
    obj = import_function()(bpy.context, [str(path)], set_up_scene=True)
    walls_row, water_row = sorted(obj.sph.phases, key=lambda m: m.value)
    assert walls_row.name == "fixed boundary" and walls_row.cutaway
    cam = bpy.context.scene.camera
    cam.location, cam.rotation_euler = (0.45, -3.0, 0.12), (np.pi / 2, 0.0, 0.0)   # the tank's side, low
    scene.render.resolution_x = scene.render.resolution_y = 32
    scene.render.film_transparent = True
    seen = render_to_exr(scene, str(tmp_path / "cut.exr"))[12:20, 12:20, :3].mean((0, 1))
    walls_row.cutaway = False
    wall = render_to_exr(scene, str(tmp_path / "wall.exr"))[12:20, 12:20, :3].mean((0, 1))
    assert abs(wall[0] - wall[2]) < 0.05 * wall.max()                               # grey
    assert seen[2] > 1.5 * seen[0], (seen, wall)                                     # the water's colour


def test_a_dualsphysics_tank_is_cut_away_and_the_obstacle_in_it_drawn(scene, tmp_path):
    """One PartVTK file: the tank (fixed, Mk 11), a plate in it (fixed, Mk 12), the water
    (Mk 1): the bodies are phases of their own, the tank's cut away, the plate's drawn."""
    walls, water, plate = tank_and_water()
    pos = np.concatenate([walls, plate, water]).astype(np.float32)
    typ = np.concatenate([np.zeros(len(walls) + len(plate)), np.full(len(water), 3)]).astype(np.uint8)
    mk = np.concatenate([np.full(len(walls), 11), np.full(len(plate), 12), np.full(len(water), 1)]).astype(np.uint16)
    path = tmp_path / "PartAll_0000.vtk"
    fw.write_vtk_polydata(str(path), pos, [("Idp", np.arange(len(pos), dtype=np.uint32)), ("Type", typ), ("Mk", mk),
                                           ("Rhop", np.full(len(pos), 1000.0, np.float32))])
    obj = import_function()(bpy.context, [str(path)])
    rows = {m.name: m for m in obj.sph.phases}
    assert set(rows) == {"fixed boundary Mk 11", "fixed boundary Mk 12", "fluid"}
    assert rows["fixed boundary Mk 11"].cutaway and not rows["fixed boundary Mk 12"].cutaway
    assert rows["fixed boundary Mk 12"].surface_opacity == 1.0                       # a solid, drawn
