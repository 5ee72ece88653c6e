"""Farm rendering inside Blender: `-a` with No Overwrite and Placeholders renders again what a
killed task left incomplete and skips finished frames; images Blender writes are recognised as
complete, and cut short as incomplete; bad input to *Submit to SLURM* is refused before
anything is written or submitted."""
import importlib
import os

import bpy
import numpy as np
import pytest

from conftest import ADDON, enable_addon, read_exr


def farm_module(name):
    return importlib.import_module(f"{ADDON}.farm.{name}")


def demo_scene(scene, tmp_path, frames=3):
    bpy.ops.sph.add_demo_dataset(count=2000)
    scene.frame_start, scene.frame_end = 1, frames
    scene.render.filepath = str(tmp_path / "render" / "frame_")
    scene.render.image_settings.file_format = "OPEN_EXR"
    return [scene.render.frame_path(frame=f) for f in range(1, frames + 1)]


def test_animation_render_redoes_incomplete_frames_and_skips_finished_ones(scene, tmp_path):
    outputs = farm_module("outputs")
    paths = demo_scene(scene, tmp_path)
    scene.frame_end = 1
    bpy.ops.render.render(animation=True)                     # frame 1 finished earlier
    reference = read_exr(paths[0])
    finished = os.stat(paths[0])
    open(paths[1], "wb").close()                              # frame 2: a killed task's placeholder
    with open(paths[0], "rb") as f, open(paths[2], "wb") as g:
        g.write(f.read()[:-100])                              # frame 3: written half-way
    scene.frame_end = 3
    exec(farm_module("slurm").SKIP_EXISTING)                  # what a blender -b task runs before -a
    assert (scene.render.use_overwrite, scene.render.use_placeholder) == (False, True)
    bpy.ops.render.render(animation=True)
    after = os.stat(paths[0])
    assert (after.st_ino, after.st_mtime_ns) == (finished.st_ino, finished.st_mtime_ns)   # skipped
    assert [outputs.frame_state(p) for p in paths] == [outputs.DONE] * 3
    assert np.array_equal(read_exr(paths[2]), reference)      # the demo is static: same pixels


def test_frames_the_engine_cannot_render_stay_missing_and_a_rerun_renders_them(scene, tmp_path):
    blend = farm_module("blend")
    demo_scene(scene, tmp_path, frames=2)
    bpy.data.objects["SPH Demo"].sph.support_radius = 0          # the engine reports an error
    _, path = saved_project(tmp_path)
    log = []
    assert blend.render_frames(path, "1-2", log=log.append) == [1, 2]     # farm render exits 1
    assert any("the support radius must be positive" in line for line in log)
    assert not os.path.exists(tmp_path / "render" / "frame_0001.exr")      # no background image
    bpy.data.objects["SPH Demo"].sph.support_radius = 0.05
    bpy.ops.wm.save_mainfile()
    assert blend.render_frames(path, "1-2", log=log.append) == []


@pytest.mark.parametrize("settings", [dict(file_format="PNG", color_depth="16"), dict(file_format="JPEG"),
                                      dict(file_format="OPEN_EXR", exr_codec="ZIP"),
                                      dict(file_format="OPEN_EXR", exr_codec="PIZ"),
                                      dict(file_format="OPEN_EXR", exr_codec="NONE"),
                                      dict(file_format="OPEN_EXR_MULTILAYER", exr_codec="DWAA")])
def test_blender_images_are_complete_and_cut_short_incomplete(scene, tmp_path, settings):
    outputs = farm_module("outputs")
    bpy.ops.sph.add_demo_dataset(count=2000)
    image = scene.render.image_settings
    if settings["file_format"] == "OPEN_EXR_MULTILAYER" and hasattr(image, "media_type"):   # Blender 5
        image.media_type = "MULTI_LAYER_IMAGE"
    else:
        image.file_format = settings["file_format"]
    for key, value in settings.items():
        if key != "file_format":
            setattr(image, key, value)
    path = str(tmp_path / "frame")
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    (path,) = [str(tmp_path / n) for n in os.listdir(tmp_path)]
    data = open(path, "rb").read()
    assert outputs.frame_state(path) == outputs.DONE
    for size in (0, 40, len(data) // 2, len(data) - 1):
        with open(path, "wb") as f:
            f.write(data[:size])
        assert outputs.frame_state(path) == outputs.INCOMPLETE, size


def test_a_stereo_frame_is_done_when_each_eyes_file_is(scene, tmp_path):
    """Stereo 3D saved as Individual files writes frame_0001_L and _R: the farm renders,
    reports and resumes by them (it looked for frame_0001 only: every frame "not written",
    failed, resubmitted forever; an eye's stale placeholder made Blender skip the frame)."""
    blend, jobs, outputs = farm_module("blend"), farm_module("jobs"), farm_module("outputs")
    demo_scene(scene, tmp_path, frames=2)
    scene.render.use_multiview, scene.render.views_format = True, "STEREO_3D"
    scene.render.image_settings.views_format = "INDIVIDUAL"
    scene.render.filepath = "//render/frame_"                 # in the project: what a farm needs
    project, path = saved_project(tmp_path)
    eyes = {f: [str(project / "render" / f"frame_{f:04d}_{e}.exr") for e in "LR"] for f in (1, 2)}
    os.makedirs(project / "render", exist_ok=True)
    open(eyes[2][0], "wb").close()                          # a killed task's placeholders
    open(eyes[2][1], "wb").close()
    assert blend.render_frames(path, "1-2", log=[].append) == []
    assert all(outputs.frame_state(p) == outputs.DONE for f in (1, 2) for p in eyes[f])
    job = blend.plan_job(blend.open_blend(path), path, "1-2")
    assert job.paths == {str(f): eyes[f] for f in (1, 2)}
    job.submissions.append(jobs.Submission("7", [[1, 2]], "x.sbatch", "now"))
    report = jobs.frame_report(job, queue={})
    assert [r.state for r in report] == ["done", "done"] and jobs.missing_frames(report) == []
    os.remove(eyes[1][1])                                   # one eye lost: the frame is not done
    assert jobs.missing_frames(jobs.frame_report(job, queue={})) == [1]


def saved_project(tmp_path, name="scene.blend"):
    project = tmp_path / "project"
    project.mkdir(exist_ok=True)
    blend = str(project / name)
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    return project, blend


def import_series(folder, frames=3):
    """A 3-file series in ``folder``, imported as a time series (absolute paths, as the importer stores them)."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    for k in range(1, frames + 1):
        np.savez(folder / f"part_{k}.npz", positions=rng.uniform(0, 1, (500, 3)).astype(np.float32))
    importer = importlib.import_module(f"{ADDON}.operators.import_particles").import_particles
    return importer(bpy.context, [str(folder / "part_1.npz")], as_sequence=True)


def submit_error(**kwargs) -> str:
    with pytest.raises(RuntimeError) as info:
        bpy.ops.sph.submit_slurm(gpus_per_task=0, **kwargs)
    return str(info.value)


def test_an_unsaved_blend_is_refused(scene, tmp_path):
    bpy.ops.sph.add_demo_dataset(count=2000)
    assert "the .blend is not saved: save it inside the project folder first" in submit_error()
    assert not any(tmp_path.iterdir())


def test_unsaved_changes_are_refused(scene, tmp_path):
    saved_project(tmp_path)
    scene.frame_end = 77
    bpy.ops.ed.undo_push(message="edit")           # what an edit in the UI does; it marks the file dirty
    with pytest.raises(importlib.import_module(f"{ADDON}.farm").FarmError, match="has unsaved changes: save it first"):
        farm_module("blend").saved_blend_path(check_unsaved=True)


def test_sources_outside_the_project_and_an_empty_range_are_refused_together(scene, tmp_path):
    bpy.ops.sph.add_demo_dataset(count=2000)
    obj = import_series(tmp_path / "elsewhere")
    scene.render.filepath = "//render/"
    project, blend = saved_project(tmp_path)
    message = submit_error(frames="10-2")
    assert "frames '10-2': the range 10-2 has no frames" in message
    outside = os.path.join(str(tmp_path / "elsewhere"), "part_1.npz")
    assert f"object '{obj.name}': source file {outside} is outside the project folder {project}" in message
    assert not (project / ".sph_farm").exists()


def test_relative_sources_inside_the_project_are_accepted(scene, tmp_path):
    bpy.ops.sph.add_demo_dataset(count=2000)
    project = tmp_path / "project"
    obj = import_series(project / "data")
    project, blend = saved_project(tmp_path)
    for f in obj.sph_source.files:
        f.path = bpy.path.relpath(f.path)                  # "//data/part_1.npz"
    assert obj.sph_source.files[0].path.startswith("//data")
    scene.render.filepath = "//render/f_"
    job = farm_module("blend").plan_job(scene, blend, "2-3")
    assert job.frames == [2, 3] and job.output_dir == str(project / "render")
    assert job.path_of(3) == str(project / "render" / "f_0003.png")
    os.remove(project / "data" / "part_2.npz")
    with pytest.raises(importlib.import_module(f"{ADDON}.farm").FarmError, match="part_2.npz does not exist"):
        farm_module("blend").plan_job(scene, blend, "2-3")


def test_output_outside_the_project_and_missing_sbatch_are_refused(scene, tmp_path, monkeypatch):
    bpy.ops.sph.add_demo_dataset(count=2000)
    scene.render.filepath = str(tmp_path / "elsewhere" / "frame_")
    project, _ = saved_project(tmp_path)
    assert f"the output folder {tmp_path / 'elsewhere'} is outside the project folder" in submit_error()
    monkeypatch.setenv("PATH", "/nonexistent")
    assert "'sbatch' not found on PATH" in submit_error(output=str(project / "render"))
    assert not (project / ".sph_farm").exists() and not (project / "render").exists()


def test_submit_is_in_the_render_menu_and_disabling_removes_it(scene):
    import addon_utils
    ui = farm_module("ui")
    assert ui.menu_func in bpy.types.TOPBAR_MT_render._dyn_ui_initialize()
    addon_utils.disable(ADDON, default_set=True, handle_error=None)
    try:
        assert not hasattr(bpy.types, "SPH_OT_submit_slurm")
        names = [h.__name__ for h in bpy.app.handlers.render_init + bpy.app.handlers.render_write]
        assert "sph_farm_render_init" not in names and "sph_farm_render_write" not in names
        assert not any(getattr(f, "__name__", "") == "menu_func" and "farm" in getattr(f, "__module__", "")
                       for f in bpy.types.TOPBAR_MT_render._dyn_ui_initialize())
    finally:
        enable_addon()
    assert [h.__name__ for h in bpy.app.handlers.render_init].count("sph_farm_render_init") == 1


@pytest.mark.parametrize("command", [["render"], ["submit", "--dry-run"]])
def test_a_file_blender_cannot_open_is_an_error_naming_it_and_the_task_ends(scene, tmp_path, command):
    """A farm task given a text file named .blend, or a .blend cut short, reports it on one line
    and exits 1 (on 4.5 an uncaught error skipped the process's forced exit, and the task hung
    in bpy's exit handlers until the cluster's time limit)."""
    import subprocess
    import sys
    package = tmp_path / "path"
    package.mkdir()
    (package / "sph_stochastic").symlink_to(os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    demo_scene(scene, tmp_path)
    whole = tmp_path / "whole.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(whole), copy=True)
    cut, text = tmp_path / "cut.blend", tmp_path / "notes.blend"
    cut.write_bytes(whole.read_bytes()[:4096])
    text.write_text("not a blend\n")
    for bad in (text, cut):
        run = subprocess.run([sys.executable, "-m", "sph_stochastic.farm", *command, str(bad)],
                             capture_output=True, text=True, timeout=120,
                             env={**os.environ, "PYTHONPATH": str(package)})
        assert run.returncode == 1, run.stderr[-2000:]
        assert f"error: {bad}: not a .blend this Blender can open" in run.stderr
        assert "Traceback" not in run.stderr


def test_a_frame_the_engine_refuses_leaves_the_frames_after_it_rendered(scene, tmp_path):
    """Blender's animation ends at the frame whose render reported an error: farm render goes
    on after it, so only that frame stays missing (and a rerun or resubmit is not stuck there)."""
    blend = farm_module("blend")
    folder = tmp_path / "project" / "data"
    folder.mkdir(parents=True)
    rng = np.random.default_rng(2)
    for k in range(1, 5):                         # part_2: a fractional phase, which the export refuses
        np.savez(folder / f"part_{k}.npz", positions=rng.uniform(0, 1, (500, 3)).astype(np.float32),
                 phase=np.full(500, 0.5 if k == 2 else 0.0, np.float32))
    importer = importlib.import_module(f"{ADDON}.operators.import_particles").import_particles
    obj = importer(bpy.context, [str(folder / "part_1.npz")], as_sequence=True)
    obj.sph.phase_attribute = "phase"
    importlib.import_module(f"{ADDON}.operators.scene_setup").set_up_scene(bpy.context, [obj])
    scene.frame_start, scene.frame_end = 1, 4
    scene.render.filepath = "//render/f_"
    _, path = saved_project(tmp_path)
    log = []
    assert blend.render_frames(path, log=log.append) == [2]
    assert any(line.startswith("SPH farm: frame 2:") and "non-integer" in line for line in log)


def test_farm_frames_follow_the_scene_frame_step(scene, tmp_path):
    """`blender -b -a` renders the scene's range at its Frame Step; so do farm render and submit."""
    blend = farm_module("blend")
    demo_scene(scene, tmp_path, frames=5)
    scene.frame_step = 2
    scene.render.filepath = "//render/frame_"
    _, path = saved_project(tmp_path)
    paths = [scene.render.frame_path(frame=f) for f in range(1, 6)]
    job = blend.plan_job(scene, path)
    assert job.frames == [1, 3, 5] and job.frame_step == 2
    assert farm_module("frames").task_ranges(job.frames, job.slurm_options.chunk, job.frame_step) == [(1, 5)]
    assert blend.render_frames(path, log=lambda _: None) == []
    assert [os.path.exists(p) for p in paths] == [True, False, True, False, True]


def test_a_project_started_from_the_general_template_can_be_submitted(scene, tmp_path):
    """File › New › General links Blender's bundled brush assets (datafiles/assets): every
    node's Blender has them, so they are not sources the project must hold."""
    bpy.ops.wm.read_homefile()
    if ADDON not in bpy.context.preferences.addons:
        enable_addon()
    sc = bpy.context.scene
    bundled = [p for p in bpy.utils.blend_paths(absolute=True) if "datafiles" in p]
    assert bundled                                              # what the template links
    bpy.ops.sph.add_demo_dataset(count=2000)
    sc.render.filepath = "//render/f_"
    _, path = saved_project(tmp_path)
    job = farm_module("blend").plan_job(sc, path, "1-2")
    assert job.frames == [1, 2]
    assert farm_module("blend").source_files() == []            # the demo's particles are in the .blend


def test_a_frame_whose_file_is_cut_short_stays_missing_not_blank(scene, tmp_path):
    """A particle file the series lists but cannot read (half written, a disk not mounted on the
    node) fails its frame: farm render returns it as missing, so status and resubmit see it (it
    was written as the background and counted done)."""
    blend = farm_module("blend")
    folder = tmp_path / "project" / "data"
    obj = import_series(folder, frames=4)
    importlib.import_module(f"{ADDON}.operators.scene_setup").set_up_scene(bpy.context, [obj])
    scene.frame_start, scene.frame_end = 1, 4
    scene.render.filepath = "//render/f_"
    _, path = saved_project(tmp_path)
    data = (folder / "part_3.npz").read_bytes()
    (folder / "part_3.npz").write_bytes(data[:len(data) // 2])
    log = []
    assert blend.render_frames(path, log=log.append) == [3]
    assert any(line.startswith("SPH farm: frame 3:") and "part_3.npz" in line for line in log)
