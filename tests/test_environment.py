"""The environment the suite needs. These fail, never skip: CI must install what is missing."""
import re
import subprocess
import sys

import pytest


def test_opencl_platform_and_device_present():
    import pyopencl as cl
    devices = [d for p in cl.get_platforms() for d in p.get_devices()]
    assert devices, "no OpenCL device: install pocl-binary-distribution or a GPU driver"


def test_bpy_importable():
    out = subprocess.run([sys.executable, "-c", "import bpy; print(bpy.app.version_string)"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip()


def test_device_choice_by_environment_variable(monkeypatch):
    from kernels.device import OpenCLUnavailable, get_device, list_devices
    first = list_devices()[0]
    monkeypatch.setenv("SPH_OPENCL_DEVICE", f"{first[0]}:{first[1]}")
    assert get_device().name == first[3]
    monkeypatch.setenv("SPH_OPENCL_DEVICE", "no-such-device-xyz")
    try:
        get_device()
    except OpenCLUnavailable as exc:
        assert "no-such-device-xyz" in str(exc) and "Available" in str(exc)
    else:
        raise AssertionError("an unknown device name must raise OpenCLUnavailable")


def test_no_opencl_platform_says_what_to_install(monkeypatch):
    import kernels.device as device
    monkeypatch.setattr(device, "list_devices", lambda: [])
    try:
        device.get_device()
    except device.OpenCLUnavailable as exc:
        assert "No OpenCL platform" in str(exc) and "pocl" in str(exc).lower() and "driver" in str(exc)
    else:
        raise AssertionError("no platform must raise OpenCLUnavailable")


def test_data_larger_than_the_device_is_refused_with_the_sizes(renderer, monkeypatch):
    import numpy as np
    import pytest
    from kernels.renderer import DeviceMemoryError
    from kernels.scene import make_particle_set
    ps = make_particle_set(np.random.default_rng(0).uniform(0, 1, (20000, 3)), 0.1)
    monkeypatch.setattr(type(renderer), "device_memory", lambda self: 1 << 20)   # a 1 MiB device
    with pytest.raises(DeviceMemoryError, match="GiB"):
        renderer.prepare(ps)


def test_a_frame_larger_than_the_device_allows_in_one_buffer_is_refused_with_the_sizes(renderer, blob,
                                                                                        monkeypatch):
    """The output buffers hold a frame's pixels each: one over the device's max_mem_alloc_size
    is refused before it is made, saying what to change (the driver's INVALID_BUFFER_SIZE does not)."""
    import pytest
    from kernels.renderer import DeviceMemoryError, Region
    from kernels.scene import Camera, PhaseMaterial, RenderSettings
    ps, grid = blob
    camera = Camera.look_at((0.8, -4.0, 0.8), (0.8, 0.8, 0.8), aspect=4 / 3)
    materials = [PhaseMaterial((0.2, 0.5, 1.0), 1.0, 1.0)] * 2
    settings = RenderSettings(samples=1, screen_tolerance=0.0)
    # a 40 x 30 frame's colours fit in one buffer (raising=False: before the check, no such limit was read)
    monkeypatch.setattr(type(renderer), "buffer_limit", lambda self: 16 * 40 * 30, raising=False)
    rgba = renderer.render(grid, ps, camera, materials, settings, 40, 30).rgba
    assert rgba.shape == (30, 40, 4)
    with pytest.raises(DeviceMemoryError, match=r"41 x 30 pixel frame needs .* MiB .*Render Region") as refused:
        renderer.render(grid, ps, camera, materials, settings, 41, 30)
    assert "passes" not in str(refused.value)
    with pytest.raises(DeviceMemoryError, match="turn off the render passes"):   # their buffer is the largest
        renderer.render(grid, ps, camera, materials, settings, 40, 30, passes=True)
    # a region of the larger frame fits
    assert renderer.render(grid, ps, camera, materials, settings, 80, 60, region=Region(0, 0, 40, 30)).rgba.any()
    with pytest.raises(DeviceMemoryError, match="MiB"):
        renderer.column_density(grid, ps, camera, 100, 60, settings)           # 4 bytes a pixel
    assert renderer.column_density(grid, ps, camera, 100, 60, settings, region=Region(0, 0, 80, 60)).shape == (60, 80)


def test_automatic_choice_skips_a_device_that_cannot_compile(monkeypatch):
    """A driver may list a device its compiler cannot build for (PyPI's PoCL on a CPU newer
    than its LLVM): the automatic choice takes the next GPU, else CPU, that compiles."""
    import kernels.device as device
    rows = [(0, 0, "Old PoCL", "pthread-cpu", False), (1, 0, "Vendor", "gpu-0", True),
            (2, 0, "New PoCL", "pthread-cpu-2", False)]
    broken = {(0, 0): "error: unknown target CPU 'generic'", (1, 0): "error: no compiler"}
    monkeypatch.setattr(device, "compile_failure", lambda row: broken.get(row[:2], ""))
    assert device._first_that_compiles(rows) == rows[2]
    broken[(2, 0)] = "error: unknown target CPU 'generic'"
    try:
        device._first_that_compiles(rows)
    except device.OpenCLUnavailable as exc:
        text = str(exc)
        assert all(name in text for name in ("pthread-cpu", "gpu-0", "pthread-cpu-2", "no compiler"))
        assert "PoCL >= 3.1" in text and "pocl-opencl-icd" in text
    else:
        raise AssertionError("no compiling device must raise OpenCLUnavailable")


def test_a_chosen_device_that_cannot_compile_is_refused_with_the_reason(monkeypatch):
    import kernels.device as device
    first = device.list_devices()[0]
    monkeypatch.setattr(device, "compile_failure", lambda row: "error: unknown target CPU 'generic'")
    monkeypatch.setenv("SPH_OPENCL_DEVICE", f"{first[0]}:{first[1]}")
    try:
        device.get_device()
    except device.OpenCLUnavailable as exc:
        assert first[3] in str(exc) and "unknown target CPU" in str(exc) and "pocl-opencl-icd" in str(exc)
        assert f"chosen by SPH_OPENCL_DEVICE='{first[0]}:{first[1]}'" in str(exc)
    else:
        raise AssertionError("a device that cannot compile must be refused")
    with pytest.raises(device.OpenCLUnavailable, match=re.escape("chosen by the OpenCL Device preference '")):
        device.get_device(device.device_identity(device.list_devices(), first))


def test_cpu_and_gpu_take_the_first_device_of_their_kind_that_compiles(monkeypatch):
    """SPH_OPENCL_DEVICE=cpu (gpu) is the automatic choice's rule for one kind of device: a CPU
    whose compiler fails here (PyPI's PoCL 3.0 listed before Debian's 3.1) is passed over; when
    none of that kind compiles, each is named with its failure and what chose the kind."""
    import kernels.device as device
    rows = [(0, 0, "Old PoCL", "pthread-cpu", False), (1, 0, "Vendor", "gpu-0", True),
            (1, 1, "Vendor", "gpu-1", True), (2, 0, "New PoCL", "pthread-cpu-2", False)]
    broken = {(0, 0): "error: unknown target CPU 'generic'", (1, 0): "error: no compiler"}
    monkeypatch.setattr(device, "compile_failure", lambda row: broken.get(row[:2], ""))
    monkeypatch.setattr(device, "list_devices", lambda: rows)
    assert device._pick(rows, "cpu") == rows[3]
    assert device._pick(rows, "GPU") == rows[2]
    broken[(3, 0)] = broken[(2, 0)] = "error: unknown target CPU 'generic'"
    monkeypatch.setenv("SPH_OPENCL_DEVICE", "cpu")
    with pytest.raises(device.OpenCLUnavailable) as refused:
        device.get_device()
    text = str(refused.value)
    assert "No usable OpenCL CPU device" in text and "SPH_OPENCL_DEVICE='cpu'" in text
    assert "pthread-cpu (Old PoCL)" in text and "pthread-cpu-2 (New PoCL)" in text and "gpu-0" not in text


def test_a_device_identity_names_the_same_device_in_another_list(monkeypatch, capsys):
    """device_identity (what the OpenCL Device preference saves) of a device whose driver gives
    no hardware id is its name and platform, numbered among identical devices: it finds that
    device wherever another driver moved it; one of two identical devices whose rank is gone
    (the list has one now) stands for its model and renders on the one there, saying so; a
    device whose model is not listed is refused naming it and each device there."""
    import kernels.device as device
    before = [(0, 0, "NVIDIA CUDA", "RTX 4090", True), (0, 1, "NVIDIA CUDA", "RTX 4090", True),
              (1, 0, "Portable Computing Language", "pthread-cpu", False),
              (1, 1, "Portable Computing Language", "pthread-cpu-2", False)]
    identities = [device.device_identity(before, row) for row in before]
    assert identities == ["RTX 4090 (NVIDIA CUDA)", "RTX 4090 (NVIDIA CUDA) #2",
                          "pthread-cpu (Portable Computing Language)", "pthread-cpu-2 (Portable Computing Language)"]
    after = [(0, 0, "Portable Computing Language", "pthread-cpu", False), (1, 0, "NVIDIA CUDA", "RTX 4090", True)]
    assert device._pick(after, identities[2]) == after[0]
    assert device._pick(after, identities[0]) == after[1]
    assert device.identified_device(after, identities[1]) == (after[1], True)
    monkeypatch.setattr(device, "compile_failure", lambda row: "")
    monkeypatch.delenv("SPH_OPENCL_DEVICE", raising=False)
    assert device._chosen_device(after, identities[1], "the preference") == after[1]
    assert "rendering on RTX 4090 (NVIDIA CUDA), of the same model" in capsys.readouterr().err
    monkeypatch.setattr(device, "list_devices", lambda: after)
    with pytest.raises(device.OpenCLUnavailable) as refused:
        device.get_device(identities[3])
    text = str(refused.value)
    assert "the OpenCL Device preference 'pthread-cpu-2 (Portable Computing Language)'" in text
    assert "Available: 0:0 pthread-cpu (Portable Computing Language); 1:0 RTX 4090 (NVIDIA CUDA)" in text


H100 = "NVIDIA H100 80GB HBM3"


def _h100(position: int, bus: int):
    """A list_devices() row of an H100 at PCI bus ``bus`` listed at 0:``position``."""
    return (0, position, "NVIDIA CUDA", H100, True, f"PCI 0000:{bus:02x}:00.0")


def test_identical_gpus_are_told_apart_by_their_hardware_id_in_a_filtered_or_reordered_list():
    """Of two identical GPUs, the one chosen is saved with its PCI address: CUDA_VISIBLE_DEVICES=1
    (the driver lists physical GPU 1 alone, at 0:0) and =1,0 (listed first) still name it (its
    rank among identical devices, "#2", matched nothing in the first and physical GPU 0 in the
    second)."""
    import kernels.device as device
    both = [_h100(0, 0x17), _h100(1, 0x65)]
    saved = device.device_identity(both, both[1])
    assert saved == f"{H100} (NVIDIA CUDA) [PCI 0000:65:00.0]"
    assert device.device_identity(both, both[0]) == f"{H100} (NVIDIA CUDA) [PCI 0000:17:00.0]"
    only_gpu_1 = [_h100(0, 0x65)]
    assert device.identified_device(only_gpu_1, saved) == (only_gpu_1[0], False)
    reordered = [_h100(0, 0x65), _h100(1, 0x17)]
    assert device._pick(reordered, saved) == reordered[0]
    assert device._pick(reordered, device.device_identity(both, both[0])) == reordered[1]


def test_a_farm_task_given_another_gpu_of_the_saved_model_renders_on_that_gpu(monkeypatch, capsys):
    """The preference (a home folder the farm shares) names an H100 the scheduler did not give
    this task: the task renders on the H100 it was given, the one SPH_OPENCL_DEVICE names
    (farm/devices.py sets it where the driver lists more GPUs than the task's), else the one
    listed, with a note; it was refused, and every frame of the task failed. A preferred model
    that is not on the node at all is still refused."""
    import kernels.device as device
    monkeypatch.setattr(device, "compile_failure", lambda row: "")
    workstation = [_h100(0, 0x17), _h100(1, 0x65)]
    saved = device.device_identity(workstation, workstation[1])
    monkeypatch.delenv("SPH_OPENCL_DEVICE", raising=False)
    given = [_h100(0, 0x17)]                             # CUDA_VISIBLE_DEVICES=0: the driver lists GPU 0 alone
    assert device._chosen_device(given, saved, "the preference") == given[0]
    assert f"rendering on {H100} (NVIDIA CUDA) [PCI 0000:17:00.0], of the same model" in capsys.readouterr().err
    node = [_h100(0, 0xb3), _h100(1, 0xca)]              # another node's GPUs, the driver lists them all
    monkeypatch.setenv("SPH_OPENCL_DEVICE", "0:1")       # the scheduler's, by farm/devices.py
    assert device._chosen_device(node, saved, "the preference") == node[1]
    monkeypatch.setenv("SPH_OPENCL_DEVICE", "cpu")       # not a device of the model: the first of it
    assert device._chosen_device(node, saved, "the preference") == node[0]
    a100 = [(0, 0, "NVIDIA CUDA", "NVIDIA A100-SXM4-40GB", True, "PCI 0000:17:00.0")]
    with pytest.raises(device.OpenCLUnavailable, match=re.escape("matches the preference. Available: 0:0 NVIDIA A100")):
        device._chosen_device(a100, saved, "the preference")


def test_an_identity_saved_before_hardware_ids_reads_as_the_device_it_named():
    """"<device> (<platform>)" and " #2", saved before identities held a hardware id, name the
    first and second device of their model as they did, now that the rows have ids."""
    import kernels.device as device
    both = [(1, 0, "Portable Computing Language", "pthread-cpu", False), _h100(0, 0x17), _h100(1, 0x65)]
    assert device.identified_device(both, f"{H100} (NVIDIA CUDA)") == (both[1], False)
    assert device.identified_device(both, f"{H100} (NVIDIA CUDA) #2") == (both[2], False)
    assert device.identified_device(both[:2], f"{H100} (NVIDIA CUDA) #2") == (both[1], True)
    assert device.identified_device(both, "pthread-cpu (Portable Computing Language)") == (both[0], False)
    assert device.identified_device(both, "portable") == (None, False)    # not an identity: part of a name
    assert device._pick(both, "portable") == both[0]


class _FakeDevice:
    """A pyopencl Device listing ``extensions`` that answers the queries ``answers`` holds
    (a CL_DEVICE_* number: its value); pyopencl itself refuses the cl_khr_* ones (2026.1:
    "Device.get_info failed: INVALID_VALUE"), as this does any other."""

    def __init__(self, extensions: str, answers: dict):
        self.extensions = extensions
        self.answers = answers

    def get_info(self, param):
        if param not in self.answers:
            raise RuntimeError("Device.get_info failed: INVALID_VALUE")
        return self.answers[param]


def test_a_device_s_hardware_id_is_its_pci_address_else_its_uuid_where_the_driver_gives_one():
    """hardware_id reads each extension only where the device lists it: NVIDIA's bus and slot
    (device << 3 | function), AMD's topology (signed char fields), cl_khr_pci_bus_info, else
    cl_khr_device_uuid; a query refused (pyopencl refuses the cl_khr_* ones) or an all-zero
    UUID is no id."""
    from types import SimpleNamespace

    import kernels.device as device
    nvidia = _FakeDevice("cl_khr_fp64 cl_khr_pci_bus_info cl_nv_device_attribute_query",
                         {device.PCI_BUS_ID_NV: 0x65, device.PCI_SLOT_ID_NV: (3 << 3) | 1})
    assert device.hardware_id(nvidia) == "PCI 0000:65:03.1"
    nvidia.answers[device.PCI_DOMAIN_ID_NV] = 2
    assert device.hardware_id(nvidia) == "PCI 0002:65:03.1"
    topology = SimpleNamespace(type=device.TOPOLOGY_TYPE_PCIE_AMD, bus=-125, device=0, function=0)
    assert device.hardware_id(_FakeDevice("cl_amd_device_attribute_query", {device.TOPOLOGY_AMD: topology})) \
        == "PCI 0000:83:00.0"
    bus_info = SimpleNamespace(pci_domain=0, pci_bus=0x17, pci_device=0, pci_function=0)
    khr = _FakeDevice("cl_khr_pci_bus_info cl_khr_device_uuid", {device.PCI_BUS_INFO_KHR: bus_info})
    assert device.hardware_id(khr) == "PCI 0000:17:00.0"
    khr.answers = {device.UUID_KHR: list(range(16))}
    assert device.hardware_id(khr) == "UUID 000102030405060708090a0b0c0d0e0f"
    khr.answers = {device.UUID_KHR: [0] * 16}
    assert device.hardware_id(khr) == ""
    assert device.hardware_id(_FakeDevice("cl_khr_fp64", {device.PCI_BUS_ID_NV: 1, device.PCI_SLOT_ID_NV: 0})) == ""
    assert device.hardware_id(_FakeDevice("cl_khr_device_uuid", {})) == ""       # pyopencl refuses the query


def test_the_probe_builds_on_the_chosen_device():
    from kernels.device import compile_failure, get_device, list_devices
    chosen = get_device()
    row = next(r for r in list_devices() if r[3] == chosen.name and r[2] == chosen.platform)
    assert compile_failure(row) == ""


def test_a_failed_compile_check_says_why_and_holds_nothing_of_its_caller(monkeypatch):
    """A device whose compiler fails gets the build log's error line, and the check leaves no
    reference cycle that holds its caller's frame: pyopencl keeps a failed build's error in a
    frame of the error's own traceback, which held the F12 that asked (its render engine and
    exported particles) until the garbage collector ran."""
    import gc
    import weakref

    import kernels.device as device
    chosen = device.get_device()
    row = next(r for r in device.list_devices() if r[3] == chosen.name and r[2] == chosen.platform)
    monkeypatch.setattr(device, "PROBE_SOURCE", "kernel void probe(global float *x) { x[0] = undeclared; }")
    monkeypatch.setattr(device, "_compile_checks", {})

    class CallersData:                  # stands for what the asking frame holds
        pass

    def caller():
        held = CallersData()
        return device.compile_failure(row), weakref.ref(held)

    gc.collect()
    was_enabled = gc.isenabled()
    gc.disable()                        # only reference counts free it
    try:
        why, held = caller()
        assert "undeclared" in why and "error" in why.lower()
        assert held() is None, "a failed compile check keeps its caller's frame alive"
    finally:
        if was_enabled:
            gc.enable()


def test_a_driver_known_to_compute_wrong_sums_is_passed_over(monkeypatch, capsys):
    """Intel's CPU runtime (2026.2.1) gives wrong SPH sums for the render program (benchmarks/
    RESULTS.md): the automatic choice and "cpu" take the next device; named outright it is
    used with a warning; alone it is refused, saying what to install. Intel's GPU drivers are
    other platforms and are not passed over."""
    import kernels.device as device
    intel = (0, 0, "Intel(R) OpenCL", "Intel(R) Core(TM) Ultra 7", False)
    fpga = (1, 0, "Intel(R) FPGA Emulation Platform for OpenCL(TM)", "Intel(R) FPGA Emulation Device", False)
    pocl = (2, 0, "Portable Computing Language", "pthread-cpu", False)
    intel_gpu = (3, 0, "Intel(R) OpenCL Graphics", "Intel(R) Arc(TM) Graphics", True)
    monkeypatch.setattr(device, "compile_failure", lambda row: "")
    assert device.known_wrong(intel) and device.known_wrong(fpga)
    assert not device.known_wrong(pocl) and not device.known_wrong(intel_gpu)
    assert device._first_that_compiles([intel, fpga, pocl]) == pocl
    assert device._first_that_compiles([intel, pocl, intel_gpu]) == intel_gpu
    assert device._pick([intel, pocl], "cpu") == pocl
    assert device._pick([intel, pocl], "intel") == intel         # named outright
    try:
        device._first_that_compiles([intel, fpga])
    except device.OpenCLUnavailable as exc:
        text = str(exc)
        assert "Intel(R) Core(TM) Ultra 7" in text and "wrong SPH sums" in text and "pocl" in text.lower()
    else:
        raise AssertionError("only drivers known to be wrong must raise OpenCLUnavailable")
    # named outright, a real device row standing in for the driver: used, with the warning
    real = device.list_devices()[0]
    monkeypatch.setattr(device, "known_wrong", lambda row: "computes wrong SPH sums" if row[:2] == real[:2] else "")
    monkeypatch.setenv("SPH_OPENCL_DEVICE", f"{real[0]}:{real[1]}")
    assert device.get_device().name == real[3]
    assert "wrong SPH sums" in capsys.readouterr().err
