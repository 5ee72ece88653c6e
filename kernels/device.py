"""OpenCL device selection and a cache of built programs.

Device choice, in order: an explicit ``preference`` argument (the add-on preference), the
environment variable ``SPH_OPENCL_DEVICE``, else the first GPU of any platform, else the first
CPU, else anything, whose compiler builds a trivial kernel (``compile_failure``: a driver may
list a device it cannot compile for, as PyPI's PoCL on a CPU newer than its LLVM) and that is not
a driver known to compute wrong results (``known_wrong``: Intel's CPU runtime, or a device one of
whose programs failed kernels/self_check.py in this process). A preference
is ``"gpu"`` or ``"cpu"`` (the first device of that kind that the automatic choice would take),
``"P:D"`` (platform and device index), a device's ``device_identity`` (what the add-on
preference saves: its PCI address or UUID where the driver gives one) or a case-insensitive
part of the device or platform name. A device chosen so that is not present, or cannot
compile, is refused naming what chose it; one named by its identity whose model is present
(a scheduler gave the process other GPUs of it) renders on one of those (identified_device).

Contexts and programs live at module level: Blender frees the RenderEngine after every frame,
so anything kept on it would be rebuilt each frame.
"""
from __future__ import annotations

import functools
import os
import re
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import material
from .constants import CL_CONSTANTS, MAX_PHASES  # noqa: F401  (MAX_PHASES: kept importable here)

CL_DIR = Path(__file__).resolve().parent / "cl"
ENV_DEVICE = "SPH_OPENCL_DEVICE"
#: what chose a device, in the messages of get_device (the preference, else the variable)
PREFERENCE_CHOICE = "the OpenCL Device preference '{}' (Preferences > Add-ons > SPH Stochastic)"
ENV_CHOICE = f"{ENV_DEVICE}='{{}}'"
UNFORCE_HINT = ("With the preference at Automatic and SPH_OPENCL_DEVICE unset, the add-on takes the first device "
                "that compiles.")

INSTALL_HINT = (
    "Install an OpenCL driver: your GPU vendor's driver (NVIDIA, AMD, Intel, Apple ship one), "
    "or a CPU runtime such as PoCL ('pip install pocl-binary-distribution' in the Python that "
    "runs Blender, or 'apt install pocl-opencl-icd' on Debian/Ubuntu)."
)
# PoCL from PyPI (3.0, LLVM 14) asks its compiler for the host CPU; on a CPU newer than that
# LLVM (AMD Zen 5) the answer is "generic", which its compiler refuses: every build fails.
NEWER_POCL_HINT = (
    "A compiler that reports an unknown target CPU is older than this CPU (PoCL from PyPI "
    "is PoCL 3.0 with LLVM 14, which does not know AMD Zen 5): install PoCL >= 3.1 ('apt "
    "install pocl-opencl-icd' on Debian/Ubuntu) or your CPU or GPU vendor's OpenCL driver; "
    "the add-on then uses the first device that compiles."
)
# Drivers whose results for the add-on's kernels are known to be wrong: (platform name starts
# with, the reason). Intel's CPU runtime (intel-opencl-rt 2026.2.1 from PyPI, on this add-on's
# render program: benchmarks/RESULTS.md) gives some work-items of work-groups of 16 or more a
# particle the support does not reach (tests/test_sph_kernels.py's volume integral 5.8
# instead of 1), from run to run in other work-items: a wrong image, not an error. Its FPGA
# emulator is the same compiler. Only CPU and accelerator devices: Intel's GPU drivers are
# other platforms ("Intel(R) OpenCL Graphics", "... HD Graphics") and GPU devices.
KNOWN_WRONG = (
    ("Intel(R) OpenCL", "Intel's CPU OpenCL runtime computes wrong SPH sums for these kernels "
                        "(work-groups of 16 or more)"),
    ("Intel(R) FPGA Emulation", "Intel's FPGA emulator (the CPU runtime's compiler) computes wrong "
                                "SPH sums for these kernels (work-groups of 16 or more)"),
)
RIGHT_DRIVERS = ("PoCL on the CPU ('pip install pocl-binary-distribution' in the Python that runs Blender, "
                 "or 'apt install pocl-opencl-icd' on Debian/Ubuntu) or a GPU driver")
KNOWN_WRONG_HINT = f"Use {RIGHT_DRIVERS}."
CHECK_FAILED_HINT = (f"Update its driver, or use another: {RIGHT_DRIVERS}. To use this device anyway, choose "
                     f"it by name (the add-on's preferences > OpenCL Device, or SPH_OPENCL_DEVICE).")
# The smallest program a device must build to be used: its compiler works for this host.
PROBE_SOURCE = "__kernel void probe(__global float *x) { x[get_global_id(0)] *= 2.0f; }"


class OpenCLUnavailable(RuntimeError):
    """No usable OpenCL platform or device (message says what to install)."""


def _import_cl():
    try:
        import pyopencl as cl
    except ImportError as exc:  # the extension bundles pyopencl; this means a broken install
        raise OpenCLUnavailable(f"pyopencl cannot be imported ({exc}). {INSTALL_HINT}") from exc
    return cl


def list_devices():
    """All (platform index, device index, platform name, device name, is_gpu, hardware id): the
    hardware id is hardware_id's ("" where the driver gives none)."""
    cl = _import_cl()
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        platforms = []
    found = []
    for pi, platform in enumerate(platforms):
        try:
            devices = platform.get_devices()
        except cl.Error:
            continue
        for di, dev in enumerate(devices):
            found.append((pi, di, platform.name.strip(), dev.name.strip(),
                          bool(dev.type & cl.device_type.GPU), hardware_id(dev)))
    return found


# OpenCL queries of a device's place in the machine, by the extension that offers each
PCI_BUS_INFO_KHR, UUID_KHR = 0x410F, 0x106A                 # cl_khr_pci_bus_info, cl_khr_device_uuid
PCI_BUS_ID_NV, PCI_SLOT_ID_NV, PCI_DOMAIN_ID_NV = 0x4008, 0x4009, 0x400A    # cl_nv_device_attribute_query
TOPOLOGY_AMD, TOPOLOGY_TYPE_PCIE_AMD = 0x4037, 1              # cl_amd_device_attribute_query


def hardware_id(dev) -> str:
    """What tells a pyopencl device from an identical one whatever the list's order: its PCI
    address, "PCI dddd:bb:dd.f", else its UUID, "UUID <32 hex digits>"; "" where its driver
    gives neither (a CPU). The address first: NVIDIA's and AMD's own extensions give it through
    pyopencl, which (2026.1) refuses the cl_khr_* queries itself, so a later pyopencl reading
    cl_khr_pci_bus_info finds the same address, not a new identity."""
    extensions = set((_info(dev, "extensions") or "").split())
    address = _pci_address(dev, extensions)
    if address:
        return f"PCI {address}"
    uuid = _info(dev, UUID_KHR) if "cl_khr_device_uuid" in extensions else None
    try:
        digits = bytes(bytearray(uuid)).hex() if uuid is not None else ""
    except (TypeError, ValueError):         # a type this pyopencl gives that is not 16 bytes
        digits = ""
    return f"UUID {digits}" if len(digits) == 32 and digits.strip("0") else ""


def _info(dev, param):
    """``dev.get_info(param)`` (an attribute name or a raw CL_DEVICE_* number), None when the
    driver or pyopencl refuses it."""
    try:
        return getattr(dev, param) if isinstance(param, str) else dev.get_info(param)
    except Exception:  # noqa: BLE001 - pyopencl's LogicError, or its own refusal of a query it does not know
        return None


def _pci_address(dev, extensions) -> str:
    """"dddd:bb:dd.f" of the device by cl_khr_pci_bus_info, else NVIDIA's or AMD's query
    (their domain 0 where the driver does not say), "" when none answers."""
    if "cl_khr_pci_bus_info" in extensions:
        info = _info(dev, PCI_BUS_INFO_KHR)
        fields = [getattr(info, f"pci_{part}", None) for part in ("domain", "bus", "device", "function")]
        if all(isinstance(field, int) for field in fields):
            return "{:04x}:{:02x}:{:02x}.{:x}".format(*fields)
    if "cl_nv_device_attribute_query" in extensions:
        bus, slot = _info(dev, PCI_BUS_ID_NV), _info(dev, PCI_SLOT_ID_NV)
        if isinstance(bus, int) and isinstance(slot, int):
            domain = _info(dev, PCI_DOMAIN_ID_NV)
            return f"{domain if isinstance(domain, int) else 0:04x}:{bus:02x}:{slot >> 3:02x}.{slot & 7:x}"
    if "cl_amd_device_attribute_query" in extensions:
        topology = _info(dev, TOPOLOGY_AMD)
        if getattr(topology, "type", None) == TOPOLOGY_TYPE_PCIE_AMD:     # cl_char fields: signed
            return f"0000:{topology.bus & 0xFF:02x}:{topology.device & 0xFF:02x}.{topology.function & 0xFF:x}"
    return ""


# (platform index, device index) -> what a render or interior-cache program computed wrong on
# it in this process (kernels/self_check.py)
_failed_checks: dict[tuple, str] = {}


def known_wrong(device_row) -> str:
    """Why the list_devices() row's driver is known to compute wrong results (KNOWN_WRONG, or
    its failed self-check), "" for any other: the automatic choice and "gpu" / "cpu" pass it
    over; a device named outright (its name or "P:D") is still used, with a warning (to check
    a newer driver)."""
    failed = _failed_checks.get(tuple(device_row[:2]))
    if failed:
        return f"failed the add-on's self-check: {failed}"
    if device_row[4]:
        return ""
    return next((why for start, why in KNOWN_WRONG if device_row[2].startswith(start)), "")


def record_check_failure(device: "Device", why: str):
    """``device`` computed ``why`` wrong (kernels/self_check.py): passed over from now on."""
    _failed_checks[device.key] = why


def check_failure(device: "Device") -> str:
    """What ``device`` computed wrong in this process's self-checks, "" when nothing."""
    return _failed_checks.get(device.key, "")


def names_a_device(preference: str | None = None) -> bool:
    """Whether get_device(preference) takes a device by its name or "P:D" (the preference, else
    SPH_OPENCL_DEVICE), not automatically or as "gpu" / "cpu"."""
    pref = (preference or "").strip() or os.environ.get(ENV_DEVICE, "").strip()
    return bool(pref) and pref.lower() not in ("gpu", "cpu")


def device_model(row) -> str:
    """"<device> (<platform>)" of a list_devices() row: what identical devices share."""
    return f"{row[3]} ({row[2]})"


def _row_hardware_id(row) -> str:
    return row[5] if len(row) > 5 else ""


def device_identity(devices, row) -> str:
    """The name of the list_devices() row that stays with its device when ``devices`` changes
    (a driver installed or removed, OCL_ICD_VENDORS, CUDA_VISIBLE_DEVICES), which its position
    "P:D" does not: "<device> (<platform>) [<hardware id>]"; without a hardware id (a CPU, a
    driver that gives none) "<device> (<platform>)", " #n" for the n-th of identical devices of
    a platform, a rank that a filtered or reordered list moves. The OpenCL Device preference
    saves it, as Cycles saves a device's id."""
    key = (device_model(row), _row_hardware_id(row))
    earlier = sum(1 for d in devices if (device_model(d), _row_hardware_id(d)) == key and d[:2] < row[:2])
    return key[0] + (f" [{key[1]}]" if key[1] else "") + (f" #{earlier + 1}" if earlier else "")


_IDENTITY = re.compile(r"^(?P<model>.*\))(?: \[(?P<hardware>[^\]]*)\])?(?: #(?P<rank>\d+))?$")


def identified_device(devices, identity: str):
    """``(row, stand_in)``: the row of ``devices`` a device_identity names, ``stand_in`` False;
    an identity saved before hardware ids ("<device> (<platform>)", " #n") names the n-th of
    its model, as it did then. When its device is not here but others of its model are (a
    scheduler's CUDA_VISIBLE_DEVICES gave this process other GPUs of it: a farm task's), the
    first of them, ``stand_in`` True: the same model renders the same images. (None, False)
    when no device of its model is here, or ``identity`` is not one."""
    wanted = identity.strip()
    exact = next((d for d in devices if device_identity(devices, d).lower() == wanted.lower()), None)
    parsed = None if exact else _IDENTITY.match(wanted)
    if exact or not parsed:
        return exact, False
    of_model = [d for d in devices if device_model(d).lower() == parsed["model"].lower()]
    rank = int(parsed["rank"] or 1)
    if of_model and parsed["hardware"] is None and rank <= len(of_model):
        return of_model[rank - 1], False
    return (of_model[0], True) if of_model else (None, False)


def _pick(devices, preference: str):
    """The row ``preference`` names, None when none; "gpu" / "cpu" raise OpenCLUnavailable when
    every device of that kind cannot compile or computes wrong (the automatic choice's rule)."""
    pref = preference.strip().lower()
    if not pref:
        return None
    if pref in ("gpu", "cpu"):
        of_kind = [d for d in devices if d[4] == (pref == "gpu")]
        return _first_that_compiles(of_kind, f"OpenCL {pref.upper()} device") if of_kind else None
    if ":" in pref:
        p, _, dv = pref.partition(":")
        if p.isdigit() and dv.isdigit():
            return next((d for d in devices if d[0] == int(p) and d[1] == int(dv)), None)
    identified, _ = identified_device(devices, pref)
    return identified or next((d for d in devices if pref in d[3].lower() or pref in d[2].lower()), None)


_compile_checks: dict[tuple, str] = {}


def compile_failure(device_row) -> str:
    """Why the list_devices() row's compiler cannot build PROBE_SOURCE ("" when it can),
    checked once per process: a driver can list a device whose compiler fails on this host."""
    key = device_row[:2]
    if key not in _compile_checks:
        cl = _import_cl()
        found = []

        def probe():
            try:
                dev = cl.get_platforms()[key[0]].get_devices()[key[1]]
                cl.Program(cl.Context([dev]), PROBE_SOURCE).build()
                found.append("")
            except cl.Error as exc:
                lines = [ln.strip() for ln in str(exc).splitlines() if "error" in ln.lower()]
                found.append((lines[-1] if lines else str(exc).strip().splitlines()[0])[:200])
            except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
                found.append(exc)
        # on a thread of its own: pyopencl keeps a failed build's error in a local of a frame
        # of the error's own traceback, a cycle that holds that frame's callers until the
        # garbage collector runs; called here, those were the F12's (its engine, its
        # exported particles): Blender, seeing the engine still held, freed its data first,
        # and the engine's late __del__ failed on it
        worker = threading.Thread(target=probe, name="sph-compile-probe", daemon=True)
        worker.start()
        worker.join()
        if isinstance(found[0], BaseException):
            raise found[0]
        _compile_checks[key] = found[0]
    return _compile_checks[key]


def _first_that_compiles(devices, what: str = "OpenCL device"):
    """The first GPU, else CPU, else other device whose compiler works and that is not known
    to compute wrong; OpenCLUnavailable naming each device and its failure when none is."""
    ordered = ([d for d in devices if d[4]] + [d for d in devices if not d[4]])
    for row in ordered:
        if not known_wrong(row) and not compile_failure(row):
            return row
    failures = [known_wrong(row) or compile_failure(row) for row in ordered]
    listed = "; ".join(f"{row[3]} ({row[2]}): {why}" for row, why in zip(ordered, failures))
    raise OpenCLUnavailable(f"No usable {what} here (each cannot compile kernels or computes them "
                            f"wrong): {listed}. {_hint_for(failures)}")


def _hint_for(failures) -> str:
    if any(why.startswith("failed the add-on's self-check") for why in failures):
        return CHECK_FAILED_HINT
    if any("unknown target cpu" in why.lower() for why in failures):
        return NEWER_POCL_HINT
    if any(why in (reason for _, reason in KNOWN_WRONG) for why in failures):
        return KNOWN_WRONG_HINT
    return INSTALL_HINT


@dataclass
class Device:
    """An OpenCL context with one queue on one device."""
    context: object
    queue: object
    name: str
    platform: str
    key: tuple                  # (platform index, device index) of list_devices(): its self-check record

    @property
    def label(self) -> str:
        return f"{self.name} ({self.platform})"

    def with_own_queue(self) -> "Device":
        """The same device and context with a queue of its own (a worker thread's: its
        commands wait for none of the other thread's)."""
        import pyopencl as cl
        return Device(self.context, cl.CommandQueue(self.context), self.name, self.platform, self.key)

    @property
    def runs_on_host(self) -> bool:
        """Whether the device is the host's CPU (CL_DEVICE_TYPE_CPU): its kernels run on the
        cores the host's own threads need."""
        import pyopencl as cl
        return bool(self.context.devices[0].type & cl.device_type.CPU)


_lock = threading.Lock()
_devices: dict[tuple, Device] = {}
_programs: dict[tuple, object] = {}
#: (program, kernel name, local size) launched once by warm_up: drivers may compile a kernel
#: for a work-group size only at its first launch (PoCL does, seconds each), so a render
#: launches every variant its passes use before the first pass and keeps that out of its time
_warm: set = set()
#: programs this process has built (each one a compile by the driver); tests count them
build_count = 0


def _chosen_device(devices, pref: str, chosen_by: str):
    """The row ``pref`` names (see _pick), refused naming ``chosen_by`` (what set ``pref``) and
    the devices here when it matches none or cannot compile; warned about when it computes wrong.
    A device of an identity absent here while its model is listed: one of those, said."""
    try:
        chosen = _pick(devices, pref)
    except OpenCLUnavailable as exc:        # "gpu" / "cpu": no device of that kind is usable
        raise OpenCLUnavailable(f"{exc} (chosen by {chosen_by}; {UNFORCE_HINT})") from None
    if chosen is None:
        names = "; ".join(f"{d[0]}:{d[1]} {device_identity(devices, d)}"
                          + (f" ({known_wrong(d)})" if known_wrong(d) else "") for d in devices)
        raise OpenCLUnavailable(f"No OpenCL device here matches {chosen_by}. Available: {names}. {UNFORCE_HINT}")
    if identified_device(devices, pref)[1]:
        chosen = _scheduled_stand_in(devices, chosen)
        print(f"SPH Stochastic: the device of {chosen_by} is not here; rendering on "
              f"{device_identity(devices, chosen)}, of the same model", file=sys.stderr)
    why = compile_failure(chosen)
    if why:
        raise OpenCLUnavailable(f"The OpenCL device {chosen[3]} ({chosen[2]}), chosen by {chosen_by}, cannot "
                                f"compile kernels: {why}. {_hint_for([why])} {UNFORCE_HINT}")
    wrong = known_wrong(chosen)
    if wrong:
        print(f"SPH Stochastic: warning: the OpenCL device {chosen[3]} ({chosen[2]}), chosen by {chosen_by}: "
              f"{wrong}; its images may be wrong. {_hint_for([wrong])}", file=sys.stderr)
    return chosen


def _scheduled_stand_in(devices, stand_in):
    """The device of ``stand_in``'s model to render on in place of an absent chosen one: the one
    SPH_OPENCL_DEVICE names when of that model (farm/devices.py sets it to the GPU the scheduler
    gave the task, where a driver lists more than that GPU), else ``stand_in``."""
    scheduled = _pick(devices, os.environ.get(ENV_DEVICE, "")) if names_a_device("") else None    # not gpu / cpu
    return scheduled if scheduled is not None and device_model(scheduled) == device_model(stand_in) else stand_in


def get_device(preference: str | None = None) -> Device:
    """The shared Device for a preference (see module docstring); raises OpenCLUnavailable."""
    cl = _import_cl()
    devices = list_devices()
    if not devices:
        raise OpenCLUnavailable(f"No OpenCL platform or device was found. {INSTALL_HINT}")
    chosen = None
    for pref, chosen_by in ((preference or "", PREFERENCE_CHOICE), (os.environ.get(ENV_DEVICE, ""), ENV_CHOICE)):
        if pref.strip():
            chosen = _chosen_device(devices, pref, chosen_by.format(pref.strip()))
            break
    if chosen is None:
        chosen = _first_that_compiles(devices)
    key = chosen[:2]
    with _lock:
        if key not in _devices:
            dev = cl.get_platforms()[chosen[0]].get_devices()[chosen[1]]
            ctx = cl.Context([dev])
            _devices[key] = Device(ctx, cl.CommandQueue(ctx), chosen[3], chosen[2], tuple(key))
        return _devices[key]


class BufferPool:
    """Read-write device buffers kept for reuse: a buffer a build releases (its scratch, or the
    last frame's grid when it is dropped) is taken again by the next build that asks for the
    same size class instead of being freed. Why: on a CPU device a fresh buffer is memory the
    OS maps and zeroes page by page at its first write, inside the kernel that first writes it
    (PoCL: a trivial kernel writing a new 40 MB buffer 32-34 ms, one written before 10-11 ms;
    a grid build of 10M particles writes ~0.8 GB of buffers). Sizes round up to one of 16 steps
    per power of two (at most 1/16 unused), so slightly different particle or cell counts, an
    animation's frames, share them. ``end_build`` frees what was held before the build began
    and stayed unused through it (sizes that changed), so at most one build's buffers are held between builds; a
    buffer's contents are whatever its last user left (no kernel may read before it writes).
    Thread-safe: an animation builds the next frame's grid in a worker while the UI thread
    releases the last one (render_engine/next_frame.py)."""

    def __init__(self, context):
        self.context = context
        self._lock = threading.Lock()
        self._held: dict[int, list] = {}       # size -> [(buffer, generation it was given in)]
        self._generation = 0

    @staticmethod
    def size_class(nbytes: int) -> int:
        nbytes = max(int(nbytes), 1)
        step = 1 << max(nbytes.bit_length() - 5, 0)
        return -(-nbytes // step) * step

    def take(self, nbytes: int, queue, zero_tail: bool = True):
        """A READ_WRITE buffer of at least ``nbytes``: its first ``nbytes`` undefined, the rest of
        its size class zeroed on ``queue`` (so that no byte of it depends on its last user),
        unless not ``zero_tail`` (a user that reads no byte past the ``nbytes`` it writes: a
        fill costs a command, tens of microseconds on PoCL)."""
        import pyopencl as cl
        nbytes = max(int(nbytes), 1)
        size = self.size_class(nbytes)
        buf = None
        with self._lock:
            held = self._held.get(size)
            if held:
                buf = held.pop()[0]
        if buf is None:
            try:
                buf = cl.Buffer(self.context, cl.mem_flags.READ_WRITE, size)
            except (cl.MemoryError, cl.LogicError, cl.RuntimeError):
                self.clear()                    # what the pool holds may be what is missing
                buf = cl.Buffer(self.context, cl.mem_flags.READ_WRITE, size)
        if size > nbytes and zero_tail:
            cl.enqueue_fill_buffer(queue, buf, np.uint8(0), nbytes, size - nbytes)
        return buf

    def give(self, buf):
        """Keep ``buf`` (no longer used by its owner) for a later ``take``."""
        with self._lock:
            self._held.setdefault(int(buf.size), []).append((buf, self._generation))

    def begin_build(self):
        """A build starts: what is held now may be taken by it, and is freed at its end if not."""
        with self._lock:
            self._generation += 1

    def end_build(self):
        """Free the buffers held since before the build that ends now and not taken by it."""
        with self._lock:
            start = self._generation
            stale = [b for held in self._held.values() for b, g in held if g < start]
            self._held = {s: kept for s, held in self._held.items()
                          if (kept := [(b, g) for b, g in held if g >= start])}
        for buf in stale:
            buf.release()

    def held_bytes(self) -> int:
        with self._lock:
            return sum(s * len(h) for s, h in self._held.items())

    def clear(self):
        """Free every held buffer."""
        with self._lock:
            held, self._held = self._held, {}
        for items in held.values():
            for buf, _ in items:
                buf.release()


_pools: dict[tuple, BufferPool] = {}


def clear_buffer_pools():
    """Free what every device's BufferPools hold (the add-on is being disabled)."""
    with _lock:
        pools = list(_pools.values())
    for pool in pools:
        pool.clear()


def buffer_pool(device: "Device", user: str = "grid") -> BufferPool:
    """The device's BufferPool for ``user`` (one per context and user, like its programs):
    "grid" the particle grid's builds, "mesh" the BVH's (kernels/mesh.py). Apart, because a
    build frees at its end what its pool held unused: a grid build every frame would free the
    BVH build's buffers between two BVH builds."""
    with _lock:
        key = (id(device.context), user)
        if key not in _pools:
            _pools[key] = BufferPool(device.context)
        return _pools[key]


class Program:
    """A built program whose kernels are created once and reused (creating a kernel object
    per launch is expensive on some drivers), one kernel object per thread: setting a kernel's
    arguments is the one OpenCL call that is not thread-safe (OpenCL 1.2, appendix A.2), and
    two threads may launch the same kernel (an animation builds the next frame's grid in a
    worker, render_engine/next_frame.py; the UI's viewport and an F12 render run on two)."""

    def __init__(self, program):
        self.program = program
        self._kernels = {}

    def __getattr__(self, name):
        kernels = self.__dict__["_kernels"]
        key = (threading.get_ident(), name)
        kernel = kernels.get(key)
        if kernel is None:
            import pyopencl as cl
            kernel = kernels.setdefault(key, cl.Kernel(self.__dict__["program"], name))
        return kernel


def shared_defines(defines: dict | None = None) -> dict:
    """The defines every program is built with: the host/device constants and the material
    table's accessors (kernels/constants.py, kernels/material.py), then ``defines``."""
    return {**CL_CONSTANTS, **material.cl_defines(), **(defines or {})}


def build_options(defines: dict) -> list:
    # -cl-std=CL1.2: the kernels must build on every vendor's driver (Apple stops at 1.2).
    # The driver splits options at spaces: a define's value must have none.
    for k, v in defines.items():
        if " " in f"{k}{v}":
            raise ValueError(f"OpenCL define {k}={v} contains a space")
    return ["-cl-std=CL1.2"] + [f"-D{k}={v}" for k, v in sorted(defines.items())]


def upload_points(device: Device, points) -> object:
    """Points (n, 3) as a read-only buffer of n float4 (w = 0), the layout the kernels' point
    arguments take."""
    cl = _import_cl()
    pts = np.zeros((len(points), 4), np.float32)
    pts[:, :3] = points
    return cl.Buffer(device.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=pts)


# The sources of a program after common.cl, when it is more than cl/<name>.cl.
# render.cl's render_pass takes the meshes' buffers (cl/mesh.cl's MESH_SCENE_ARGS)
PROGRAM_SOURCES = {"render": ("mesh", "render"), "probes": ("mesh", "render", "probes"),
                   "mesh_build": ("mesh", "mesh_build")}


def build_program(device: Device, name: str, defines: dict | None = None) -> Program:
    """Program ``cl/<name>.cl`` (or PROGRAM_SOURCES[name]) built after ``cl/common.cl`` with
    ``shared_defines(defines)``, cached per device and defines."""
    cl = _import_cl()
    key = _program_key(device, name, defines)
    with _lock:
        prog = _programs.get(key)
        if prog is None:
            defines = shared_defines(defines)      # only for a build: a frame asks for programs often
            parts = ("common", *PROGRAM_SOURCES.get(name, (name,)))
            source = "\n".join((CL_DIR / f"{part}.cl").read_text() for part in parts)
            prog = Program(cl.Program(device.context, source).build(options=build_options(defines)))
            _programs[key] = prog
            global build_count
            build_count += 1
        return prog


def _program_key(device: Device, name: str, defines: dict) -> tuple:
    return (id(device.context), name, _defines_key(tuple(sorted((defines or {}).items()))))


@functools.lru_cache(maxsize=256)
def _defines_key(own: tuple) -> tuple:
    """The sorted items of shared_defines(dict(own)): a frame looks up its programs a dozen
    times, and merging and sorting the hundred shared defines each time took ~3 ms of it."""
    return tuple(sorted(shared_defines(dict(own)).items()))


def has_program(device: Device, name: str, defines: dict | None = None) -> bool:
    """Whether build_program(device, name, defines) is built already in this process."""
    return _program_key(device, name, defines) in _programs


def forget_programs():
    """Drop the built programs, warm launches, self-checks and their failures (the next render
    builds and checks them again, as a new process would; tests use it)."""
    from . import self_check
    with _lock:
        _programs.clear()
        _warm.clear()
        _defines_key.cache_clear()
        _failed_checks.clear()
    self_check.forget()


def _variant(program, kernel_name: str, local_size) -> tuple:
    """Key of a kernel variant: the OpenCL program's handle (the same for every kernel object
    made from it), the kernel's name, the work-group size."""
    return (program.int_ptr, kernel_name, tuple(int(n) for n in local_size))


def is_warm(program, kernel_name: str, local_size) -> bool:
    """Whether ``kernel_name`` of ``program`` (a Program or a pyopencl Program) has been
    launched with work-groups of ``local_size`` by warm_up."""
    return _variant(getattr(program, "program", program), kernel_name, local_size) in _warm


def warm_up(device: Device, program: Program, kernel, local_size, values: dict) -> bool:
    """Launch ``kernel`` (of ``program``) once over one work-group of ``local_size`` with the
    named argument ``values``, which must make it write nothing (an empty region), unless that
    variant is warm already; waits for it. Returns whether it launched."""
    from .bindings import launch                 # bindings reads the sources this module names
    name = kernel.function_name
    if is_warm(program, name, local_size):
        return False
    launch(kernel, device.queue, tuple(local_size), tuple(local_size), **values)
    device.queue.finish()
    with _lock:
        _warm.add(_variant(program.program, name, local_size))
    return True
