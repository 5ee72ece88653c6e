"""Issue 27: a frame of a user's own solver output is imported as File > Import > SPH Particles
imports it (tools/solver_frame.py, what `benchmarks/bench_clean.py --file` measures): exactly
the files given, a phase per file, the solver's meshes beside them, bad input named."""
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

from conftest import ADDON, enable_addon, render_to_exr

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))
from public_data import public_set  # noqa: E402
from solver_frame import frame_files_problem, frame_name, import_frame  # noqa: E402

FLUID = 115_128


def fresh_scene():
    bpy.ops.wm.read_homefile(use_empty=True)
    if ADDON not in bpy.context.preferences.addons:
        enable_addon()
    return bpy.context.scene


def particle_objects(scene):
    return [o for o in scene.objects if o.type == "MESH" and o.sph.is_particles]


def small_f12(scene, path):
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = 64, 36, 100
    r.film_transparent = True
    scene.sph.preset, scene.sph.samples = "FAST", 1
    return render_to_exr(scene, path)


def test_a_solver_frame_comes_with_its_meshes_and_renders_as_its_other_format(addon, tmp_path):
    public = public_set()
    images = []
    for path in (public / "partio" / "ParticleData_Fluid_2.bgeo", public / "vtk" / "ParticleData_Fluid_2.vtk"):
        scene = fresh_scene()
        import_frame([path])
        objs = particle_objects(scene)
        assert [len(o.data.vertices) for o in objs] == [FLUID]
        assert len(objs[0].sph.phases) == 1
        # the container and the obstacle the solver wrote beside the particles
        assert sorted(o.name for o in scene.objects if o.type == "MESH" and not o.sph.is_particles) == \
            ["rb_data_0", "rb_data_1"]
        assert scene.render.engine == "SPH_STOCHASTIC" and scene.camera is not None    # Set Up Scene's
        images.append(small_f12(scene, str(tmp_path / f"{path.suffix[1:]}.exr")))
    assert (images[0][..., 3] > 0.01).mean() > 0.05
    np.testing.assert_array_equal(images[0], images[1])        # the same points: the same image


def test_several_files_of_a_frame_are_one_object_of_a_phase_each(addon, tmp_path):
    fluid = np.load(public_set() / "npz" / "frame_0002.npz")
    keep = fluid["phase"] == 0
    pos, rho = fluid["position"][keep], fluid["density"][keep]
    left = pos[:, 0] < np.median(pos[:, 0])
    paths = []
    for name, part in (("left_7", left), ("right_7", ~left)):
        paths.append(tmp_path / f"{name}.npz")
        np.savez(paths[-1], positions=pos[part], density=rho[part], support_radius=fluid["support_radius"])
    # numbered siblings of another frame, which Time Series would bring in
    np.savez(tmp_path / "left_8.npz", positions=pos[left] + 0.1, density=rho[left],
             support_radius=fluid["support_radius"])
    scene = fresh_scene()
    import_frame(paths)
    objs = particle_objects(scene)
    assert len(objs) == 1 and len(objs[0].data.vertices) == FLUID
    assert len(objs[0].sph.phases) == 2
    # exactly the files given: not left_8, the next frame of left_7's series
    assert sorted(Path(bpy.path.abspath(f.path)).name for f in objs[0].sph_source.files) == ["left_7.npz", "right_7.npz"]
    assert frame_name(paths) == "left_7"


def test_bad_frame_files_are_named_and_import_nothing(addon, tmp_path):
    missing = tmp_path / "ParticleData_Fluid_9.bgeo"
    assert str(missing) in frame_files_problem([missing])
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x.npz").write_bytes(b"")
    (tmp_path / "y.npz").write_bytes(b"")
    assert "one folder" in frame_files_problem([tmp_path / "a" / "x.npz", tmp_path / "y.npz"])
    assert frame_files_problem([]) == "no file given"
    scene = fresh_scene()
    with pytest.raises(ValueError, match="not a file"):
        import_frame([missing])
    with pytest.raises(RuntimeError, match="y.npz"):           # the importer refuses an empty file
        import_frame([tmp_path / "y.npz"])
    assert particle_objects(scene) == []
