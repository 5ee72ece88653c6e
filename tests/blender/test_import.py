"""File > Import > SPH Particles and time series inside Blender: files written with
independent writers (numpy, meshio, plyfile, h5py) come back as the same points, phases and
attributes; bad files leave bpy.data untouched; a numbered series follows the frame (F12,
animation renders, save and reopen, gaps, changing counts, the frame cache)."""
import os
import shutil
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

from conftest import ADDON, add_camera, enable_addon, read_exr, render_to_exr


def addon_module():
    return sys.modules[ADDON]


def import_function():
    return addon_module().operators.import_particles.import_particles


def series_module():
    return addon_module().scene_data.series


def frames_module():
    return addon_module().readers.frames


# ---------------------------------------------------------------------------------------
# writers (independent of our readers) and read-back helpers

def sample(n, seed):
    rng = np.random.default_rng(seed)
    return dict(pos=rng.uniform(0, 1, (n, 3)).astype(np.float32),
                vel=rng.normal(size=(n, 3)).astype(np.float32),
                phase=(np.arange(n) % 3).astype(np.int32),
                rho=rng.uniform(900, 1100, n).astype(np.float32))


def write_npz(path, s):
    np.savez(path, positions=s["pos"], velocity=s["vel"], phase=s["phase"], density=s["rho"])


def write_vtu(path, s):
    import meshio
    n = len(s["pos"])
    meshio.write(str(path), meshio.Mesh(s["pos"], [("vertex", np.arange(n).reshape(-1, 1))],
                                        point_data={"velocity": s["vel"], "phase": s["phase"], "density": s["rho"]}))


def write_ply(path, s):
    import plyfile
    n = len(s["pos"])
    v = np.empty(n, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("vx", "f4"), ("vy", "f4"),
                           ("vz", "f4"), ("phase", "i4"), ("density", "f4")])
    for i, k in enumerate("xyz"):
        v[k] = s["pos"][:, i]
        v["v" + k] = s["vel"][:, i]
    v["phase"], v["density"] = s["phase"], s["rho"]
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")], text=False).write(str(path))


def write_h5(path, s):
    import h5py
    with h5py.File(path, "w") as f:
        for i, k in enumerate("xyz"):
            f[k] = s["pos"][:, i]
        f["velocity"], f["type"], f["rho"] = s["vel"], s["phase"], s["rho"]


def _writers():
    """The spec-following writers of the reader tests (tests/fixtures_writers.py)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import fixtures_writers
    return fixtures_writers


def write_vtk(path, s):                                   # DualSPHysics-style legacy POLYDATA, binary
    _writers().write_vtk_polydata(path, s["pos"], [("Vel", s["vel"]), ("Type", s["phase"]), ("Rhop", s["rho"])])


def write_vtp(path, s):                                   # VTK XML PolyData, appended raw
    _writers().write_vtk_xml(path, s["pos"], [("velocity", s["vel"]), ("phase", s["phase"]),
                                              ("density", s["rho"])], kind="PolyData")


def write_bgeo(path, s):                                  # Houdini/partio BGEO, gzip as SPlisHSPlasH writes it
    _writers().write_bgeo(path, s["pos"], [("v", 5, s["vel"]), ("phase", 1, s["phase"]), ("density", 0, s["rho"])],
                          compress=True)


def write_csv(path, s):
    cols = [s["pos"][:, 0], s["pos"][:, 1], s["pos"][:, 2], s["phase"], s["rho"]]
    _writers().write_csv(path, ["x", "y", "z", "phase", "density"], cols)


# format -> (writer, names the attributes get: velocity, phase, density)
FORMATS = {
    "npz": (write_npz, ("velocity", "phase", "density")),
    "vtu": (write_vtu, ("velocity", "phase", "density")),
    "ply": (write_ply, ("v", "phase", "density")),
    "h5": (write_h5, ("velocity", "type", "rho")),
    "vtk": (write_vtk, ("Vel", "Type", "Rhop")),
    "vtp": (write_vtp, ("velocity", "phase", "density")),
    "bgeo": (write_bgeo, ("v", "phase", "density")),
    "csv": (write_csv, (None, "phase", "density")),
}


def positions(obj):
    n = len(obj.data.vertices)
    buf = np.empty(n * 3, np.float32)
    obj.data.vertices.foreach_get("co", buf)
    return buf.reshape(n, 3)


def attribute(obj, name):
    attr = obj.data.attributes[name]
    n = len(attr.data)
    if attr.data_type == "FLOAT_VECTOR":
        buf = np.empty(n * 3, np.float32)
        attr.data.foreach_get("vector", buf)
        return buf.reshape(n, 3)
    buf = np.empty(n, np.int32 if attr.data_type == "INT" else np.float32)
    attr.data.foreach_get("value", buf)
    return buf


def point_attributes(obj):
    return {a.name: a.data_type for a in obj.data.attributes
            if a.domain == "POINT" and not a.name.startswith(".")}


def settings_of(obj):
    s = obj.sph
    return (s.is_particles, s.phase_attribute, round(s.support_radius, 6), round(s.density_scale, 9),
            s.mass_attribute, s.density_attribute, sorted((m.value, m.name) for m in s.phases),
            [(f.path, f.number) for f in obj.sph_source.files], obj.sph_source.is_sequence)


def write_series(tmp_path, counts, numbers=None, prefix="Part_", seed=0):
    """npz files prefix0000.npz ... (one per count), each with its own points."""
    numbers = list(range(len(counts))) if numbers is None else numbers
    paths, samples = [], []
    for k, (num, n) in enumerate(zip(numbers, counts)):
        s = sample(n, seed + k)
        p = tmp_path / f"{prefix}{num:04d}.npz"
        write_npz(p, s)
        paths.append(str(p))
        samples.append(s)
    return paths, samples


def our_import_menu_entries():
    funcs = getattr(bpy.types.TOPBAR_MT_file_import.draw, "_draw_funcs", [])
    return [f.__name__ for f in funcs if "sph_stochastic" in getattr(f, "__module__", "")]


def counts():
    return len(bpy.data.objects), len(bpy.data.meshes)


# ---------------------------------------------------------------------------------------
# registration

def test_import_operator_menu_and_file_handler_are_registered(scene):
    assert hasattr(bpy.types, "SPH_OT_import_particles")
    handler = getattr(bpy.types, "SPH_FH_import_particles")
    assert handler.bl_import_operator == "sph.import_particles"
    assert ".vtu" in handler.bl_file_extensions and ".ply" in handler.bl_file_extensions
    assert "menu_func_import" in our_import_menu_entries()
    props = bpy.ops.sph.import_particles.get_rna_type().properties
    assert "*.vtu" in props["filter_glob"].default and "*.h5part" in props["filter_glob"].default
    # Blender's file browser cuts each pattern at 15 characters (BLI_path_extension_check_glob)
    import fnmatch
    patterns = props["filter_glob"].default.split(";")
    assert max(map(len, patterns)) <= 15
    assert any(fnmatch.fnmatch("disc_00010", p) for p in patterns)       # Phantom's dumps, no extension
    assert any(fnmatch.fnmatch("Part_0000.bi4", p) for p in patterns)    # DualSPHysics' native output
    assert not any(fnmatch.fnmatch("Part_Head.ibi4", p) for p in patterns)
    assert hasattr(bpy.types.Object, "sph_source")
    handlers = [h.__name__ for h in bpy.app.handlers.frame_change_pre]
    assert handlers.count("sph_sequence_frame_change") == 1
    assert [h.__name__ for h in bpy.app.handlers.load_post].count("sph_sequence_load_post") == 1


def _drop(directory, name):
    """What dropping a file on the 3D viewport calls; the objects it made."""
    window = bpy.context.window_manager.windows[0]
    area = next(a for a in window.screen.areas if a.type == "VIEW_3D")
    region = next(r for r in area.regions if r.type == "WINDOW")
    before = set(bpy.data.objects)
    with bpy.context.temp_override(window=window, area=area, region=region):
        bpy.ops.wm.drop_import_file(directory=str(directory), files=[{"name": name}])
    return [o for o in bpy.data.objects if o not in before and o.sph.is_particles]


def test_dropped_compound_extensions_and_collections_import(scene, tmp_path, capfd):
    """Blender's FileHandler matches a file's last extension only: a Houdini-style .bgeo.gz
    and a ParaView .pvd collection were dropped silently. A .gz of another kind reaches the
    importer, which refuses it naming the file."""
    s = sample(200, 4)
    write_bgeo(tmp_path / "fluid.0001.bgeo.gz", s)
    write_npz(tmp_path / "p0.npz", s)
    (tmp_path / "run.pvd").write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">'
                                      '<Collection><DataSet timestep="0" part="0" file="p0.npz"/>'
                                      '</Collection></VTKFile>\n')
    (tmp_path / "table.csv.gz").write_bytes(__import__("gzip").compress(b"x,y,z\n0,0,0\n1,1,1\n"))
    for name in ("fluid.0001.bgeo.gz", "run.pvd"):
        made = _drop(tmp_path, name)
        assert len(made) == 1 and len(made[0].data.vertices) == 200, name
    capfd.readouterr()
    assert _drop(tmp_path, "table.csv.gz") == []
    assert "table.csv.gz: gzip-compressed file whose content is not BGEO" in "".join(capfd.readouterr())


# ---------------------------------------------------------------------------------------
# one file, every writer

@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_imported_data_equals_what_was_written(scene, tmp_path, fmt):
    writer, (vel_name, phase_name, rho_name) = FORMATS[fmt]
    s = sample(200, 5)
    path = str(tmp_path / f"particles.{fmt}")
    writer(path, s)
    assert bpy.ops.sph.import_particles(filepath=path) == {"FINISHED"}
    obj = bpy.context.view_layer.objects.active
    assert obj.name == "particles" and obj.sph.is_particles
    text = fmt == "csv"                                   # text: equal to the printed precision
    check = (lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6)) if text else np.testing.assert_array_equal
    check(positions(obj), s["pos"])
    if vel_name:
        check(attribute(obj, vel_name), s["vel"])
    np.testing.assert_array_equal(attribute(obj, phase_name), s["phase"])
    check(attribute(obj, rho_name), s["rho"])
    assert obj.sph.phase_attribute == phase_name
    assert sorted(m.value for m in obj.sph.phases) == [0, 1, 2]
    if vel_name:                                          # derived magnitude next to the vector
        assert point_attributes(obj)[vel_name] == "FLOAT_VECTOR"
        np.testing.assert_allclose(attribute(obj, f"{vel_name}_magnitude"), np.linalg.norm(s["vel"], axis=1),
                                   rtol=1e-6)
    assert [f.path for f in obj.sph_source.files] == [path] and not obj.sph_source.is_sequence
    # no h in the file: estimated from the spacing (2.6 x mean nearest-neighbour distance)
    from readers import estimate_support_radius
    assert obj.sph.support_radius == pytest.approx(estimate_support_radius(positions(obj)), rel=1e-5)

    # the Python function gives the same object
    other = import_function()(bpy.context, [path])
    assert other is not obj
    np.testing.assert_array_equal(positions(other), positions(obj))
    assert point_attributes(other) == point_attributes(obj)
    for name in point_attributes(obj):
        np.testing.assert_array_equal(attribute(other, name), attribute(obj, name))
    assert settings_of(other) == settings_of(obj)


def test_phase_options_support_radius_scale_and_up_axis(scene, tmp_path):
    s = sample(100, 1)
    path = str(tmp_path / "p.npz")
    np.savez(path, positions=s["pos"], kind=s["phase"], h=np.float32(0.04))
    bpy.ops.sph.import_particles(filepath=path, phase_attribute="NONE")
    obj = bpy.context.view_layer.objects.active
    assert obj.sph.phase_attribute == "" and [m.value for m in obj.sph.phases] == [0]
    assert obj.sph.support_radius == pytest.approx(0.08)          # 2 h from the file
    bpy.ops.sph.import_particles(filepath=path)                     # AUTO guesses 'kind'
    assert bpy.context.view_layer.objects.active.sph.phase_attribute == "kind"
    bpy.ops.sph.import_particles(filepath=path, phase_attribute="kind", support_radius=0.3,
                                 scale=2.0, up_axis="Y")
    obj = bpy.context.view_layer.objects.active
    assert obj.sph.phase_attribute == "kind" and obj.sph.support_radius == pytest.approx(0.3)
    np.testing.assert_array_equal(positions(obj), s["pos"])        # points keep file units
    bpy.context.view_layer.update()
    world = np.array(obj.matrix_world) @ np.array([0.0, 1.0, 0.0, 1.0])
    np.testing.assert_allclose(world[:3], [0, 0, 2], atol=1e-6)    # file Y up -> Blender Z up
    with pytest.raises(RuntimeError, match="not in the file"):
        bpy.ops.sph.import_particles(filepath=path, phase_attribute="nope")


def test_several_files_per_file_phase_become_one_object(scene, tmp_path):
    a, b = sample(120, 2), sample(80, 3)
    pa, pb = str(tmp_path / "fluid.npz"), str(tmp_path / "boundary.vtu")
    write_npz(pa, a)
    write_vtu(pb, b)
    before = len(bpy.data.objects)
    bpy.ops.sph.import_particles(directory=str(tmp_path), files=[{"name": "fluid.npz"}, {"name": "boundary.vtu"}],
                                 phase_attribute="PER_FILE", set_up_scene=False)
    assert len(bpy.data.objects) == before + 1
    obj = bpy.context.view_layer.objects.active
    np.testing.assert_array_equal(positions(obj), np.concatenate([a["pos"], b["pos"]]))
    phase = attribute(obj, obj.sph.phase_attribute)
    np.testing.assert_array_equal(phase, np.repeat([0, 1], [120, 80]))
    assert sorted((m.value, m.name) for m in obj.sph.phases) == [(0, "fluid.npz"), (1, "boundary.vtu")]
    np.testing.assert_array_equal(attribute(obj, "velocity"), np.concatenate([a["vel"], b["vel"]]))
    assert [f.path for f in obj.sph_source.files] == [pa, pb]
    # without PER_FILE: one object per file
    result = import_function()(bpy.context, [pa, pb])
    assert isinstance(result, list) and [len(o.data.vertices) for o in result] == [120, 80]


def test_density_scale_is_count_independent(scene, tmp_path):
    for n_side in (10, 20):                          # lattice: bulk SPH density 1 / spacing^3
        d = 1.0 / n_side
        g = (np.arange(n_side) + 0.5) * d
        pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        path = str(tmp_path / f"lattice{n_side}.npz")
        np.savez(path, positions=pos)
        obj = import_function()(bpy.context, [path], as_sequence=False)
        assert obj.sph.density_scale == pytest.approx(d ** 3, rel=1e-4)
        assert obj.sph.mass_attribute == "" and obj.sph.density_attribute == ""
    s = sample(100, 4)
    path = str(tmp_path / "with_mass.npz")
    np.savez(path, positions=s["pos"], mass=np.full(100, 0.5, np.float32), rho=s["rho"])
    obj = import_function()(bpy.context, [path])
    assert (obj.sph.mass_attribute, obj.sph.density_attribute) == ("mass", "rho")
    assert obj.sph.density_scale == pytest.approx(1 / np.median(s["rho"]), rel=1e-5)


# ---------------------------------------------------------------------------------------
# bad files

def _bad_file(tmp_path, case):
    if case == "truncated":
        p = tmp_path / "trunc.npz"
        write_npz(p, sample(500, 0))
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 2])
    elif case == "wrong magic":
        p = tmp_path / "magic.ply"
        p.write_bytes(b"this is not a ply file\n" * 10)
    elif case == "0-byte":
        p = tmp_path / "empty.vtu"
        p.write_bytes(b"")
    elif case == "directory":
        p = tmp_path / "adir"
        p.mkdir()
    elif case == "nan":
        p = tmp_path / "nan.npz"
        s = sample(50, 0)
        s["pos"][7, 1] = np.nan
        write_npz(p, s)
    elif case == "missing":
        p = tmp_path / "missing.npz"
    elif case == "wrong counts":                        # header says 200 points, 150 follow
        p = tmp_path / "counts.vtk"
        s = sample(200, 1)
        write_vtk(p, s)
        data = p.read_bytes()
        p.write_bytes(data.replace(b"POINTS 200 float", b"POINTS 260 float", 1))
    elif case == "empty":                               # a header and nothing else
        p = tmp_path / "empty.csv"
        p.write_text("# no particles here\n\n")
    return str(p)


BAD = ["truncated", "wrong magic", "0-byte", "directory", "nan", "missing", "wrong counts", "empty"]


@pytest.mark.parametrize("case", BAD)
def test_bad_file_cancels_and_leaves_bpy_data_unchanged(scene, tmp_path, case):
    path = _bad_file(tmp_path, case)
    before = counts()
    with pytest.raises(RuntimeError, match="SPH import"):
        bpy.ops.sph.import_particles(filepath=path)
    assert counts() == before
    with pytest.raises(addon_module().kernels.particles.ParticleDataError):
        import_function()(bpy.context, [path])
    assert counts() == before


def test_one_bad_file_among_several_imports_nothing(scene, tmp_path):
    good = str(tmp_path / "good.npz")
    write_npz(good, sample(50, 1))
    bad = _bad_file(tmp_path, "truncated")
    before = counts()
    for phase in ("AUTO", "PER_FILE"):
        with pytest.raises(RuntimeError):
            bpy.ops.sph.import_particles(directory=str(tmp_path), phase_attribute=phase,
                                         files=[{"name": "good.npz"}, {"name": os.path.basename(bad)}])
        assert counts() == before


# ---------------------------------------------------------------------------------------
# time series

def test_series_follows_the_frame_and_the_particle_count_may_change(scene, tmp_path):
    paths, samples = write_series(tmp_path, [150, 220, 90])
    scene.frame_start, scene.frame_end = 5, 7
    scene.frame_set(5)
    before = len(bpy.data.objects)
    bpy.ops.sph.import_particles(filepath=paths[1], set_up_scene=False)   # any file of the series
    assert len(bpy.data.objects) == before + 1
    obj = bpy.context.view_layer.objects.active
    seq = obj.sph_source
    assert seq.is_sequence and [f.path for f in seq.files] == paths and seq.frame_start == 5
    assert series_module().frame_range(seq) == (5, 7)
    for k, s in enumerate(samples):
        scene.frame_set(5 + k)
        np.testing.assert_array_equal(positions(obj), s["pos"])
        np.testing.assert_array_equal(attribute(obj, "velocity"), s["vel"])
        np.testing.assert_allclose(attribute(obj, "velocity_magnitude"), np.linalg.norm(s["vel"], axis=1), rtol=1e-6)
    scene.frame_set(20)                                           # after the end: the last file is held
    assert len(obj.data.vertices) == 90
    seq.frame_offset = 1
    scene.frame_set(6)
    np.testing.assert_array_equal(positions(obj), samples[0]["pos"])
    seq.frame_offset, seq.frame_step = 0, 2
    scene.frame_set(6)
    np.testing.assert_array_equal(positions(obj), samples[2]["pos"])


def test_equal_counts_reuse_the_buffers(scene, tmp_path):
    paths, samples = write_series(tmp_path, [100, 100, 100], prefix="eq_")
    obj = import_function()(bpy.context, [paths[0]])
    mesh = obj.data
    for k, s in enumerate(samples):
        scene.frame_set(scene.frame_start + k)
        assert obj.data == mesh
        np.testing.assert_array_equal(positions(obj), s["pos"])
    sphere = frames_module().load_frame(paths[0])
    assert addon_module().scene_data.particle_object.write_frame(mesh, sphere) is True                 # same layout: foreach_set in place
    np.testing.assert_array_equal(positions(obj), samples[0]["pos"])


def test_frame_cache_avoids_reading_again(scene, tmp_path):
    seq = frames_module()
    paths, _ = write_series(tmp_path, [60, 70, 80], prefix="c_")
    seq.clear_cache()
    obj = import_function()(bpy.context, [paths[0]])
    for k in range(3):
        scene.frame_set(scene.frame_start + k)
    misses = seq.cache_info()["misses"]
    for k in (1, 0, 2, 1):
        scene.frame_set(scene.frame_start + k)
    info = seq.cache_info()
    assert info["misses"] == misses and info["hits"] >= 4 and info["entries"] == 3
    assert len(obj.data.vertices) == 70
    seq.set_cache_limit(0)
    try:
        assert seq.cache_info()["entries"] == 0
    finally:
        seq.set_cache_limit(seq.DEFAULT_CACHE_LIMIT)


def test_gap_and_deleted_file_give_empty_frames_without_exception(scene, tmp_path, capfd):
    # numbers 0, 1, 3: step 1, number 2 missing (0, 2, 4 would be a series with step 2, no gap)
    paths, samples = write_series(tmp_path, [50, 60, 70], numbers=[0, 1, 3], prefix="gap_")
    scene.frame_start = 1
    scene.frame_set(1)
    obj = import_function()(bpy.context, [paths[0]])
    assert series_module().frame_range(obj.sph_source) == (1, 4)
    scene.frame_set(2)
    assert len(obj.data.vertices) == 60
    scene.frame_set(3)                                            # file number 2 does not exist
    assert len(obj.data.vertices) == 0
    assert "gap" in capfd.readouterr().out
    scene.frame_set(4)
    np.testing.assert_array_equal(positions(obj), samples[2]["pos"])
    os.remove(paths[1])
    frames_module().clear_cache()
    scene.frame_set(2)                                            # deleted after the import
    assert len(obj.data.vertices) == 0
    assert "no such file" in capfd.readouterr().out
    with open(paths[2], "wb") as f:                               # corrupted after the import
        f.write(b"PK\x03\x04 broken")
    scene.frame_set(4)
    assert len(obj.data.vertices) == 0
    assert "empty frame" in capfd.readouterr().out


def test_gap_frame_renders_an_empty_image(scene, tmp_path, capfd):
    paths, _ = write_series(tmp_path, [50, 60, 70], numbers=[0, 1, 3], prefix="gapr_")
    add_camera(scene)
    scene.render.film_transparent = True
    import_function()(bpy.context, [paths[0]])
    scene.frame_set(scene.frame_start + 2)
    img = render_to_exr(scene, str(tmp_path / "gap.exr"))        # a warning, not an error
    assert np.isfinite(img).all() and np.abs(img).max() == 0     # the empty (transparent) frame
    assert "empty frame" in capfd.readouterr().out


def _three_frame_scene(scene, tmp_path):
    paths, samples = write_series(tmp_path, [300, 500, 800], prefix="r_", seed=10)
    add_camera(scene)
    scene.frame_start, scene.frame_end = 1, 3
    scene.frame_set(1)
    obj = import_function()(bpy.context, [paths[0]])
    obj.sph.support_radius = 0.15                     # the same kernel for all three frames
    return obj, paths, samples


def test_each_frame_of_a_series_renders_differently(scene, tmp_path):
    _three_frame_scene(scene, tmp_path)
    images = []
    for f in (1, 2, 3):
        scene.frame_set(f)
        img = render_to_exr(scene, str(tmp_path / f"frame{f}.exr"))
        assert np.isfinite(img).all() and np.ptp(img[..., :3]) > 1e-3
        images.append(img)
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.abs(images[i] - images[j]).max() > 1e-3


def test_animation_render_writes_three_different_frames(scene, tmp_path):
    _three_frame_scene(scene, tmp_path)
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(tmp_path / "anim_")
    bpy.ops.render.render(animation=True)
    files = sorted(p for p in os.listdir(tmp_path) if p.startswith("anim_") and p.endswith(".png"))
    assert files == ["anim_0001.png", "anim_0002.png", "anim_0003.png"]
    pixels = []
    for name in files:
        img = bpy.data.images.load(str(tmp_path / name))
        px = np.empty(img.size[0] * img.size[1] * 4, np.float32)
        img.pixels.foreach_get(px)
        bpy.data.images.remove(img)
        pixels.append(px)
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.abs(pixels[i] - pixels[j]).max() > 0


def test_saved_blend_keeps_the_binding(scene, tmp_path):
    obj, paths, samples = _three_frame_scene(scene, tmp_path)
    name = obj.name
    scene.frame_set(2)
    blend = str(tmp_path / "series.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    changed = sample(42, 99)                          # the file of frame 2 changes on disk
    write_npz(paths[1], changed)
    bpy.ops.wm.open_mainfile(filepath=blend)
    if ADDON not in bpy.context.preferences.addons:
        enable_addon()
    sc = bpy.context.scene
    obj = bpy.data.objects[name]
    assert obj.sph_source.is_sequence        # saved relative to the .blend, as Blender saves images
    assert [f.path for f in obj.sph_source.files] == ["//" + os.path.basename(p) for p in paths]
    assert [series_module().absolute_path(f.path) for f in obj.sph_source.files] == paths
    np.testing.assert_array_equal(positions(obj), changed["pos"])   # load_post reloaded frame 2
    sc.frame_set(3)
    np.testing.assert_array_equal(positions(obj), samples[2]["pos"])
    sc.frame_set(1)
    np.testing.assert_array_equal(positions(obj), samples[0]["pos"])


def test_blend_saved_before_the_rename_opens_with_its_binding(addon, tmp_path):
    """fixtures/pre_rename_series.blend was saved by the add-on before Object.sph_sequence
    became Object.sph_source (fixtures/make_pre_rename_blend.py): opening it migrates the
    binding, and the series follows the frame."""
    shutil.copytree(Path(__file__).parent / "fixtures", tmp_path / "old")
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "old" / "pre_rename_series.blend"))
    if ADDON not in bpy.context.preferences.addons:
        enable_addon()
    obj = bpy.data.objects["Part"]
    stores = [obj] + ([obj.bl_system_properties_get()] if hasattr(obj, "bl_system_properties_get") else [])
    assert not any(g is not None and "sph_sequence" in g.keys() for g in stores)   # the old data is gone
    src = obj.sph_source
    assert src.version == addon_module().versioning.SOURCE_VERSION == 1
    assert [(f.path, f.number) for f in src.files] == [(f"//series/Part_{k:04d}.csv", k) for k in range(3)]
    assert src.is_sequence and src.frame_offset == 1 and src.series_count == 1
    sc = bpy.context.scene
    assert sc.frame_current == 1 and len(obj.data.vertices) == 10      # before the first step: file 0
    for frame, count in ((3, 12), (4, 14), (2, 10)):                   # offset 1: frame 2 shows file 0
        sc.frame_set(frame)
        assert len(obj.data.vertices) == count, frame
    blend = str(tmp_path / "old" / "resaved.blend")                    # saved again: the new layout
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    bpy.ops.wm.open_mainfile(filepath=blend)
    obj = bpy.data.objects["Part"]
    assert obj.sph_source.version == 1 and len(obj.sph_source.files) == 3 and len(obj.data.vertices) == 10



def test_save_copy_leaves_the_open_file_and_its_paths_as_they_were(scene, tmp_path):
    """File › Save Copy writes the copy's paths relative to the copy; the open file stays where it
    is, so its own relative paths must stay (they were rewritten for the copy and lost)."""
    obj, paths, _ = _three_frame_scene(scene, tmp_path)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "project.blend"))
    ours = [f.path for f in obj.sph_source.files]
    assert ours == ["//" + os.path.basename(p) for p in paths]
    (tmp_path / "backup" / "2026").mkdir(parents=True)
    copy = str(tmp_path / "backup" / "2026" / "copy.blend")
    bpy.ops.wm.save_as_mainfile(filepath=copy, copy=True)
    assert bpy.data.filepath == str(tmp_path / "project.blend")
    assert [f.path for f in obj.sph_source.files] == ours
    scene.frame_set(2)
    assert len(obj.data.vertices) == 500                        # frame 2's file still found
    name = obj.name
    bpy.ops.wm.open_mainfile(filepath=copy)                     # the copy's paths are the copy's
    assert [f.path for f in bpy.data.objects[name].sph_source.files] == [
        "//../../" + os.path.basename(p) for p in paths]


def test_save_as_elsewhere_rebases_relative_paths_whatever_the_preference(scene, tmp_path):
    """Default Relative Paths says how new paths are stored; a relative path must follow a Save As
    into another folder either way, as Blender remaps its images."""
    obj, paths, _ = _three_frame_scene(scene, tmp_path)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "project.blend"))
    prefs = bpy.context.preferences.filepaths
    saved = prefs.use_relative_paths
    prefs.use_relative_paths = False
    try:
        (tmp_path / "shots").mkdir()
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shots" / "shot.blend"))
    finally:
        prefs.use_relative_paths = saved
    assert [f.path for f in obj.sph_source.files] == ["//../" + os.path.basename(p) for p in paths]
    scene.frame_set(3)
    assert len(obj.data.vertices) == 800


def _library_with_a_series(scene, tmp_path):
    """A series imported in assets/library.blend (its paths saved relative to it), then a new
    file saved in another folder: (object name, the series' files, the new file)."""
    folder = tmp_path / "assets"
    folder.mkdir()
    obj, paths, _ = _three_frame_scene(scene, folder)
    name = obj.name
    bpy.ops.wm.save_as_mainfile(filepath=str(folder / "library.blend"))
    bpy.ops.wm.read_homefile(use_empty=True)
    if ADDON not in bpy.context.preferences.addons:
        enable_addon()
    (tmp_path / "shots" / "one").mkdir(parents=True)
    shot = str(tmp_path / "shots" / "one" / "shot.blend")
    bpy.ops.wm.save_as_mainfile(filepath=shot)
    return name, paths, str(folder / "library.blend")


def test_an_appended_series_finds_its_files_from_the_new_file(scene, tmp_path):
    """Blender rebases its own relative paths on append; the series' are rebased too."""
    name, paths, library = _library_with_a_series(scene, tmp_path)
    bpy.ops.wm.append(filepath=f"{library}/Object/{name}", directory=f"{library}/Object/", filename=name)
    obj = bpy.data.objects[name]
    assert obj.library is None
    assert [series_module().absolute_path(f.path) for f in obj.sph_source.files] == paths
    assert obj.sph_source.files[0].path.startswith("//../../assets/")
    bpy.context.scene.frame_set(2)
    assert len(obj.data.vertices) == 500


def test_a_linked_series_says_it_cannot_follow_the_frames(scene, tmp_path, capfd):
    name, paths, library = _library_with_a_series(scene, tmp_path)
    bpy.ops.wm.link(filepath=f"{library}/Object/{name}", directory=f"{library}/Object/", filename=name)
    obj = bpy.data.objects[name, library] if (name, library) in bpy.data.objects else \
        next(o for o in bpy.data.objects if o.name == name)
    assert obj.library is not None
    saved = len(obj.data.vertices)
    warning = series_module().update_object(obj, 2)
    assert "is linked from" in warning and "append the object instead" in warning
    assert len(obj.data.vertices) == saved                       # nothing written into linked data
    # its paths are its library's: they resolve against the library file, not this one
    files, _ = series_module().files_for_frame(obj.sph_source, 2)
    assert files == [paths[1]]

def test_density_zero_particles_render_finite(scene, tmp_path):
    s = sample(600, 7)
    rho = s["rho"].copy()
    rho[::3] = 0.0                                    # just-emitted particles
    mass = np.full(600, 1000.0 / 600, np.float32)     # consistent with rho ~ 1000 in a unit cube
    path = str(tmp_path / "zeros.npz")
    np.savez(path, positions=s["pos"], mass=mass, density=rho)
    add_camera(scene)
    obj = import_function()(bpy.context, [path])
    assert obj.sph.density_attribute == "density" and np.isfinite(obj.sph.density_scale)
    img = render_to_exr(scene, str(tmp_path / "zeros.exr"))
    assert np.isfinite(img).all() and np.ptp(img[..., :3]) > 1e-3
    path = str(tmp_path / "all_zero.npz")             # no valid density at all
    np.savez(path, positions=s["pos"], mass=mass, density=np.zeros(600, np.float32))
    bpy.data.objects.remove(obj)
    obj = import_function()(bpy.context, [path])
    assert np.isfinite(obj.sph.density_scale) and obj.sph.density_scale > 0
    img = render_to_exr(scene, str(tmp_path / "all_zero.exr"))
    assert np.isfinite(img).all()


def test_disable_removes_the_sequence_binding_and_handlers(scene):
    import addon_utils
    addon_utils.disable(ADDON, default_set=True, handle_error=None)
    try:
        assert not hasattr(bpy.types.Object, "sph_source")
        assert not hasattr(bpy.types, "SPH_OT_import_particles")
        assert not hasattr(bpy.types, "SPH_FH_import_particles")
        assert not hasattr(bpy.types, "OBJECT_PT_sph_source")
        names = [h.__name__ for h in bpy.app.handlers.frame_change_pre + bpy.app.handlers.load_post]
        assert "sph_sequence_frame_change" not in names and "sph_sequence_load_post" not in names
        assert not our_import_menu_entries()
    finally:
        enable_addon()
    assert hasattr(bpy.types.Object, "sph_source")
    assert [h.__name__ for h in bpy.app.handlers.frame_change_pre].count("sph_sequence_frame_change") == 1


def test_numbering_step_several_selected_files_and_two_series(scene, tmp_path):
    paths, samples = write_series(tmp_path, [40, 50, 60], numbers=[0, 10, 20], prefix="s10_")
    scene.frame_start = 1
    scene.frame_set(1)
    names = [{"name": os.path.basename(p)} for p in paths[1:]]
    before = len(bpy.data.objects)
    bpy.ops.sph.import_particles(directory=str(tmp_path), files=names, set_up_scene=False)   # one series
    assert len(bpy.data.objects) == before + 1
    obj = bpy.context.view_layer.objects.active
    seq = obj.sph_source
    assert obj.name == "s10" and seq.number_step == 10 and [f.number for f in seq.files] == [0, 10, 20]
    assert series_module().frame_range(seq) == (1, 3)           # no gaps: numbers step by 10
    for k, s in enumerate(samples):
        scene.frame_set(1 + k)
        np.testing.assert_array_equal(positions(obj), s["pos"])
    other, _ = write_series(tmp_path, [30, 35], prefix="other_")
    result = import_function()(bpy.context, [paths[0], other[0]])
    assert isinstance(result, list) and [len(o.sph_source.files) for o in result] == [3, 2]
    static = import_function()(bpy.context, [paths[0]], as_sequence=False)
    assert not static.sph_source.is_sequence and len(static.sph_source.files) == 1


class _Layout:
    """Records what a panel draws (enough of UILayout for our panels)."""

    def __init__(self, log):
        self.log = log
        self.use_property_split = self.use_property_decorate = self.active = False

    def column(self, **_):
        return self

    row = box = column

    def label(self, text="", **_):
        self.log.append(("label", text))

    def prop(self, data, name, **_):
        assert hasattr(data, name), name
        self.log.append(("prop", name))


def test_source_panel_draws_files_frame_range_offset_and_step(scene, tmp_path):
    from types import SimpleNamespace
    panel = bpy.types.OBJECT_PT_sph_source
    assert panel.bl_parent_id == "OBJECT_PT_sph_particles"
    paths, _ = write_series(tmp_path, [20, 20, 20], numbers=[0, 1, 3], prefix="pn_")
    obj = import_function()(bpy.context, [paths[0]])
    log = []
    panel.draw(SimpleNamespace(layout=_Layout(log)), SimpleNamespace(object=obj, scene=scene))
    labels = " | ".join(t for k, t in log if k == "label")
    assert "3 files: pn_0000.npz ... pn_0003.npz" in labels and "1 missing" in labels
    start, end = series_module().frame_range(obj.sph_source)
    assert f"Frames {start} - {end}" in labels
    assert {"frame_offset", "frame_step", "frame_start"} <= {n for k, n in log if k == "prop"}
    static = import_function()(bpy.context, [paths[0]], as_sequence=False)
    log.clear()
    panel.draw(SimpleNamespace(layout=_Layout(log)), SimpleNamespace(object=static, scene=scene))
    assert ("label", "pn_0000.npz") in log
