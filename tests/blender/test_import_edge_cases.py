"""Issue 11, clear errors: zero- and one-point files, file names that are not UTF-8, series
numbers beyond 32 bits, every refusal naming the file and leaving bpy.data as it was."""
import os
import re
import sys

import bpy
import numpy as np
import pytest

from conftest import ADDON


def import_function():
    return sys.modules[ADDON].operators.import_particles.import_particles


def data_counts():
    return len(bpy.data.objects), len(bpy.data.meshes)


def write_ply(path, n, header_count=None):
    """ASCII PLY of n points (header_count: what the header declares)."""
    pts = np.random.default_rng(0).uniform(0, 1, (n, 3))
    with open(path, "wb") as f:
        f.write(f"ply\nformat ascii 1.0\nelement vertex {n if header_count is None else header_count}\n"
                "property float x\nproperty float y\nproperty float z\nend_header\n".encode())
        f.write("".join(f"{x} {y} {z}\n" for x, y, z in pts).encode())
    return path


@pytest.mark.parametrize("n", [0, 1])
def test_zero_and_one_point_files_import_as_objects_with_a_warning(scene, tmp_path, n):
    """A PLY with `element vertex 0` imports as an empty object, not a KeyError 'position'
    (one point: one vertex), whose support radius keeps the default, with a warning naming
    the file."""
    path = write_ply(str(tmp_path / f"p{n}.ply"), n)
    warnings = []
    obj = import_function()(bpy.context, [path], warnings=warnings)
    assert len(obj.data.vertices) == n
    assert obj.sph.is_particles and obj.sph.support_radius == pytest.approx(0.1)   # the default
    assert any(w.startswith(f"{path}: need at least 2 particles") and "keeps its default" in w
               for w in warnings), warnings
    assert bpy.ops.sph.import_particles(filepath=path) == {"FINISHED"}


def test_series_starting_empty_takes_its_support_from_a_later_frame(scene, tmp_path):
    """An emitter's first frames hold no particles: the support radius comes from the first
    frame that has some."""
    write_ply(str(tmp_path / "emit_0.ply"), 0)
    write_ply(str(tmp_path / "emit_1.ply"), 0)
    pts = np.stack(np.meshgrid(*[np.arange(6) * 0.05] * 3, indexing="ij"), -1).reshape(-1, 3)
    with open(tmp_path / "emit_2.ply", "w") as f:
        f.write(f"ply\nformat ascii 1.0\nelement vertex {len(pts)}\nproperty float x\nproperty float y\n"
                "property float z\nend_header\n" + "".join(f"{x} {y} {z}\n" for x, y, z in pts))
    obj = import_function()(bpy.context, [str(tmp_path / "emit_0.ply")])
    assert len(obj.data.vertices) == 0 and obj.sph_source.is_sequence
    assert obj.sph.support_radius == pytest.approx(2.6 * 0.05, rel=1e-3)


def test_file_name_that_is_not_utf8_imports(scene, tmp_path):
    """bytes caf\\xe9.ply made bpy.data.meshes.new raise a TypeError."""
    raw = os.path.join(os.fsencode(str(tmp_path)), b"caf\xe9.ply")
    write_ply(raw, 20)
    path = os.fsdecode(raw)
    obj = import_function()(bpy.context, [path])
    assert obj.name == "caf\\xe9" and len(obj.data.vertices) == 20
    assert obj.sph_source.files[0].path == path            # the path itself is kept exactly
    bad = os.fsdecode(os.path.join(os.fsencode(str(tmp_path)), b"caf\xe9_bad.ply"))
    with open(bad, "wb") as f:
        f.write(b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n1\n")
    before = data_counts()
    with pytest.raises(RuntimeError, match=re.escape("caf\\xe9_bad.ply: invalid or truncated PLY")):
        bpy.ops.sph.import_particles(filepath=bad, as_sequence=False)
    assert data_counts() == before


def test_a_series_whose_file_names_are_not_utf8_imports_and_shows_in_its_panel(scene, tmp_path):
    """b'caf\\xe9_1.ply', b'caf\\xe9_2.ply': the import failed on the loaded file's property (a
    TypeError, nothing made); the frames load each file, the Source panel's labels are text
    Blender takes (valid UTF-8)."""
    from types import SimpleNamespace
    paths = []
    for k, n in ((1, 20), (2, 30)):
        raw = os.path.join(os.fsencode(str(tmp_path)), b"caf\xe9_%d.ply" % k)
        write_ply(raw, n)
        paths.append(os.fsdecode(raw))
    assert bpy.ops.sph.import_particles(filepath=paths[0], set_up_scene=False) == {"FINISHED"}
    obj = bpy.context.view_layer.objects.active
    assert [f.path for f in obj.sph_source.files] == paths
    for frame, n in ((2, 30), (1, 20)):
        scene.frame_set(frame)
        assert len(obj.data.vertices) == n and obj.sph_source.loaded_path == paths[frame - 1]
    labels = []
    layout = SimpleNamespace(column=lambda **_: layout, prop=lambda *a, **_: None,
                             label=lambda text="", **_: labels.append(text))
    bpy.types.OBJECT_PT_sph_source.draw(SimpleNamespace(layout=layout), SimpleNamespace(object=obj, scene=scene))
    assert "Now: caf\\xe9_1.ply" in labels
    for text in labels:
        text.encode("utf-8")


def test_series_numbers_beyond_32_bits_are_refused_clearly(scene, tmp_path):
    for number in (4294967296, 4294967297):
        write_ply(str(tmp_path / f"run_{number}.ply"), 10)
    path = str(tmp_path / "run_4294967296.ply")
    before = data_counts()
    with pytest.raises(RuntimeError, match=r"run_4294967297.ply: file number 4,294,967,297 is too large "
                                           r"for a time series \(at most 2,147,483,647\)"):
        bpy.ops.sph.import_particles(filepath=path)
    assert data_counts() == before
    assert bpy.ops.sph.import_particles(filepath=path, as_sequence=False) == {"FINISHED"}


def test_refusals_name_the_file(scene, tmp_path):
    """Errors after reading (a header declaring more vertices than the file holds, a
    spacing from coincident points) name the file."""
    truncated = write_ply(str(tmp_path / "short.ply"), 3, header_count=5)
    same = str(tmp_path / "same.npz")
    np.savez(same, positions=np.zeros((5, 3), np.float32))
    for path in (truncated,):
        with pytest.raises(RuntimeError, match=f"SPH import: {path}: "):
            bpy.ops.sph.import_particles(filepath=path)
    warnings = []
    obj = import_function()(bpy.context, [same], warnings=warnings)
    assert len(obj.data.vertices) == 5
    assert any(w.startswith(f"{same}: all 5 particles are at the same position") for w in warnings), warnings


def test_memory_budget_preference_refuses_files_declaring_more(scene, tmp_path, monkeypatch):
    """Preferences > Add-ons > SPH Stochastic > Import Memory Budget: a file whose header
    declares more than the budget allows is refused naming the file, the size and the budget."""
    budget = sys.modules[ADDON].readers.budget
    monkeypatch.delenv(budget.ENV_BUDGET, raising=False)
    prefs = bpy.context.preferences.addons[ADDON].preferences
    assert prefs.import_memory_budget == pytest.approx(budget.DEFAULT_FRACTION)
    path = str(tmp_path / "big.npz")
    np.savez(path, positions=np.random.default_rng(0).uniform(0, 1, (200_000, 3)).astype(np.float32))
    try:
        prefs.import_memory_budget = 0.02
        assert budget.memory_budget() == pytest.approx(0.02 * budget.physical_memory(), rel=1e-6)
        monkeypatch.setenv(budget.ENV_BUDGET, "4M")         # 2.4 MB declared x 3 copies > 4 MiB
        before = data_counts()
        with pytest.raises(RuntimeError, match=re.escape(f"{path}: the array headers (1 arrays): 2.4 MB of data "
                                                         "declared; reading it needs about 7.2 MB, more than "
                                                         "the import memory budget of 4.2 MB")):
            bpy.ops.sph.import_particles(filepath=path)
        assert data_counts() == before
        monkeypatch.delenv(budget.ENV_BUDGET)
        assert bpy.ops.sph.import_particles(filepath=path) == {"FINISHED"}
    finally:
        prefs.import_memory_budget = budget.DEFAULT_FRACTION


def test_device_preference_offers_automatic_and_each_opencl_device_as_the_renders_read_it(scene):
    """Preferences > OpenCL Device: its items come from scene_data.preferences.device_choices;
    each device, an item "<platform>:<device>", is saved as its device_identity, the string
    kernels.device.get_device takes. A listed device whose compiler fails here (PyPI's PoCL on
    a CPU newer than its LLVM) says so in its item, and choosing it is refused with the reason;
    one known to compute wrong results (kernels/device.py known_wrong) says that in its item."""
    addon = sys.modules[ADDON]
    device = addon.kernels.device
    prefs = bpy.context.preferences.addons[ADDON].preferences
    devices = device.list_devices()
    assert devices, "no OpenCL device (PoCL) found"
    labels = {key: label for key, label, _ in addon.scene_data.preferences.device_choices()}
    try:
        for row in devices:
            p, d, _, name = row[:4]
            prefs.device = f"{p}:{d}"
            assert prefs.device == f"{p}:{d}"
            identity = device.device_identity(devices, row)
            assert addon.scene_data.preferences.device_preference(bpy.context) == identity
            if device.compile_failure(row):
                assert labels[f"{p}:{d}"] == f"{name} (cannot compile)"
                with pytest.raises(device.OpenCLUnavailable, match="cannot compile"):
                    device.get_device(f"{p}:{d}")
            elif device.known_wrong(row):                # Intel's CPU runtime, a failed self-check
                assert labels[f"{p}:{d}"] == f"{name} (wrong results)"
            else:
                assert labels[f"{p}:{d}"] == name
                assert device.get_device(f"{p}:{d}").name == name
        with pytest.raises(TypeError):
            prefs.device = f"{len(devices) + 7}:0"              # no such item
        prefs.device = "AUTO"
        assert addon.scene_data.preferences.device_preference(bpy.context) is None
    finally:
        prefs.device = "AUTO"


def fake_devices(monkeypatch, listed: list):
    """The device list ``listed`` (changed in place by the caller), every device compiling, no
    SPH_OPENCL_DEVICE: (kernels.device, scene_data.preferences, the add-on's preferences)."""
    addon = sys.modules[ADDON]
    device = addon.kernels.device
    monkeypatch.setattr(device, "list_devices", lambda: listed)
    monkeypatch.setattr(device, "compile_failure", lambda row: "")
    monkeypatch.setattr(device, "known_wrong", lambda row: "")
    monkeypatch.delenv(device.ENV_DEVICE, raising=False)
    return device, addon.scene_data.preferences, bpy.context.preferences.addons[ADDON].preferences


def test_the_device_preference_stays_with_its_device_when_the_device_list_changes(scene, monkeypatch):
    """The OpenCL Device preference is saved by the device's name and platform: a list whose
    devices moved (another driver installed, OCL_ICD_VENDORS, CUDA_VISIBLE_DEVICES) still
    renders on it (Blender saved the dynamic enum's position, which then named another device);
    a saved device no longer listed is an item naming it, and the render is refused naming it
    and the devices there are. A preference saved as a position (before) is read as the device
    at that position and saved as its identity."""
    listed = [(0, 0, "Vendor GPU", "gpu-a", True), (0, 1, "Vendor GPU", "gpu-b", True),
              (1, 0, "Portable Computing Language", "pthread-cpu", False)]
    device, preferences, prefs = fake_devices(monkeypatch, listed)
    try:
        prefs.device = "1:0"
        assert preferences.device_preference(bpy.context) == "pthread-cpu (Portable Computing Language)"
        listed[:] = [(0, 0, "Portable Computing Language", "pthread-cpu", False),
                     (1, 0, "Vendor GPU", "gpu-a", True), (1, 1, "Vendor GPU", "gpu-b", True)]
        assert prefs.device == "0:0"
        assert device._pick(listed, preferences.device_preference(bpy.context)) == listed[0]
        prefs.device = "1:1"
        listed[:] = [(0, 0, "Vendor GPU", "gpu-a", True)]     # gpu-b is gone
        assert prefs.device == preferences.MISSING_DEVICE
        labels = {key: label for key, label, _ in preferences.device_choices(prefs)}
        assert labels[preferences.MISSING_DEVICE] == "gpu-b (Vendor GPU) (not present)"
        with pytest.raises(device.OpenCLUnavailable) as refused:
            device.get_device(preferences.device_preference(bpy.context))
        assert all(part in str(refused.value) for part in ("'gpu-b (Vendor GPU)'", "OpenCL Device preference",
                                                            "Available: 0:0 gpu-a (Vendor GPU)"))
        prefs.device_identity = ""                       # saved by the add-on before identities:
        listed[:] = [(0, 0, "Vendor GPU", "gpu-a", True), (0, 1, "Vendor GPU", "gpu-b", True)]
        groups = sys.modules[f"{ADDON}.versioning"].stored_groups(prefs)
        groups[0]["device"] = 2                          # the enum's item 2: 0:1
        assert prefs.device == "0:1" and prefs.device_identity == "gpu-b (Vendor GPU)"
        assert all("device" not in group.keys() for group in groups)
    finally:
        prefs.device_identity = ""


def test_the_device_preference_of_one_of_two_identical_gpus_follows_its_pci_address(scene, monkeypatch):
    """Of two identical GPUs, the preference saves the chosen one's PCI address: CUDA_VISIBLE_DEVICES
    reordering the list keeps it (its rank "#2" named the other GPU). One saved before ids ("#2")
    reads as it did and is saved with the id. A saved GPU not listed whose model is (a farm task
    given another GPU of it) is an item saying the renders use that one, and they do."""
    gpu = lambda position, bus: (0, position, "NVIDIA CUDA", "H100", True, f"PCI 0000:{bus:02x}:00.0")
    listed = [gpu(0, 0x17), gpu(1, 0x65)]
    device, preferences, prefs = fake_devices(monkeypatch, listed)
    try:
        prefs.device = "0:1"
        assert prefs.device_identity == "H100 (NVIDIA CUDA) [PCI 0000:65:00.0]"
        listed[:] = [gpu(0, 0x65), gpu(1, 0x17)]          # CUDA_VISIBLE_DEVICES=1,0
        assert prefs.device == "0:0"
        prefs.device_identity = "H100 (NVIDIA CUDA) #2"   # saved before ids: the second H100 listed
        listed[:] = [gpu(0, 0x17), gpu(1, 0x65)]
        assert prefs.device == "0:1" and prefs.device_identity == "H100 (NVIDIA CUDA) [PCI 0000:65:00.0]"
        listed[:] = [gpu(0, 0xb3)]                        # a farm task given another H100
        assert prefs.device == preferences.MISSING_DEVICE
        descriptions = {key: text for key, _, text in preferences.device_choices(prefs)}
        assert "renders use H100 (NVIDIA CUDA) [PCI 0000:b3:00.0], of the same model" in \
            descriptions[preferences.MISSING_DEVICE]
        chosen = device._chosen_device(listed, preferences.device_preference(bpy.context), "the preference")
        assert chosen == listed[0]
    finally:
        prefs.device_identity = ""


def test_absurd_supports_are_refused_and_nothing_is_imported(scene, tmp_path):
    """Issue 26: a scalar support radius of 1e30 and positions near the float32 maximum
    imported silently; now the import is cancelled with an error naming the file, alone or
    beside a good file, and bpy.data keeps no object, mesh, camera or light of it."""
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    import hostile_files as hf
    good = str(tmp_path / "good.npz")
    np.savez(good, positions=hf.small_particles(200, seed=5))
    every = ("objects", "meshes", "cameras", "lights", "textures")
    for case, (write, reason) in sorted(hf.ABSURD.items()):
        path = write(str(tmp_path / f"{case}.npz"))
        before = {name: len(getattr(bpy.data, name)) for name in every}
        with pytest.raises(RuntimeError, match=re.escape(f"SPH import: {path}: ") + ".*" + re.escape(reason)):
            bpy.ops.sph.import_particles(filepath=path)            # Set Up Scene on (the default)
        with pytest.raises(RuntimeError, match=re.escape(path)):
            bpy.ops.sph.import_particles(directory=str(tmp_path), phase_attribute="PER_FILE", as_sequence=False,
                                         files=[{"name": "good.npz"}, {"name": os.path.basename(path)}])
        assert {name: len(getattr(bpy.data, name)) for name in every} == before, case
    # a sane Support Radius given in the options imports the 1e30 file
    path = str(tmp_path / "support_1e30.npz")
    assert bpy.ops.sph.import_particles(filepath=path, support_radius=0.2, set_up_scene=False) == {"FINISHED"}
    assert bpy.context.view_layer.objects.active.sph.support_radius == pytest.approx(0.2)
