"""The import memory budget: how much memory reading one particle file may take.

A file's header says how much it holds (point counts, array shapes, block sizes, grid
dimensions); a hostile or broken file can declare far more than it contains (a 3 KB HDF5
file with never-written datasets of 4e8 values) or decompress to far more than its size
(gzip, zlib, zip members of zeros). Every reader therefore checks what a file *declares*
against the budget before it allocates or decompresses anything, and refuses with a
message naming the file, the declared size and the budget.

The budget is a fraction of the machine's physical memory (``DEFAULT_FRACTION``; the
add-on preference *Import Memory Budget* sets it in Blender), or a byte count set with
``set_memory_budget(nbytes=...)`` or the environment variable ``SPH_IMPORT_MEMORY_BUDGET``
(bytes, or with a K/M/G suffix: ``512M``), which wins over both; a value of it that is not
a size refuses every read, naming it. A refusal names where its budget came from.

Decoded arrays are copied a few times on their way into Blender (byte order, ordering by
id, derived magnitudes), so a declared size counts ``WORKING_COPIES`` times.
"""
from __future__ import annotations

import os
import re

from ._particles import ParticleDataError

DEFAULT_FRACTION = 0.25
ENV_BUDGET = "SPH_IMPORT_MEMORY_BUDGET"
WORKING_COPIES = 3
#: a table or file with more attributes than this is not particle data (and each attribute
#: becomes a Blender attribute): refused before its columns are split
MAX_ATTRIBUTES = 4096
PREFERENCE_HINT = "Preferences > Add-ons > SPH Stochastic > Import Memory Budget"

_setting = {"fraction": DEFAULT_FRACTION, "bytes": None}


def physical_memory() -> int:
    """Bytes of physical memory (8 GiB when the platform does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        pass
    try:                                               # Windows
        import ctypes

        class _Status(ctypes.Structure):
            _fields_ = [("length", ctypes.c_ulong), ("load", ctypes.c_ulong),
                        ("total", ctypes.c_ulonglong), ("avail", ctypes.c_ulonglong),
                        ("page_total", ctypes.c_ulonglong), ("page_avail", ctypes.c_ulonglong),
                        ("virtual_total", ctypes.c_ulonglong), ("virtual_avail", ctypes.c_ulonglong),
                        ("extended", ctypes.c_ulonglong)]
        status = _Status()
        status.length = ctypes.sizeof(_Status)
        if ctypes.windll.kernel32.GlobalMemoryStatusEx(ctypes.byref(status)):
            return int(status.total)
    except Exception:  # noqa: BLE001 - any platform without either API
        pass
    return 8 << 30


def parse_size(text: str) -> int:
    """``"512M"`` -> 536870912; plain digits are bytes. Raises ValueError."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d*)?)\s*([kKmMgGtT]?)i?[bB]?\s*", str(text))
    if not m:
        raise ValueError(f"not a size: {text!r} (bytes, or a number with K, M, G or T)")
    scale = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}[m.group(2).lower()]
    return int(float(m.group(1)) * scale)


def set_memory_budget(fraction: float | None = None, nbytes: int | None = None):
    """The budget as a fraction of physical memory, or (``nbytes``) a byte count; with
    neither, back to the default fraction."""
    if fraction is not None and not 0.0 < fraction <= 1.0:
        raise ValueError(f"memory budget fraction must lie in (0, 1], got {fraction}")
    _setting["fraction"] = DEFAULT_FRACTION if fraction is None else float(fraction)
    _setting["bytes"] = None if nbytes is None else max(1, int(nbytes))


def _environment_budget() -> int | None:
    """SPH_IMPORT_MEMORY_BUDGET in bytes, None when unset; ParticleDataError naming the variable
    and its value when it is not a size (ignored, reads would keep to a budget other than the one meant)."""
    env = os.environ.get(ENV_BUDGET, "").strip()
    if not env:
        return None
    try:
        return max(1, parse_size(env))
    except ValueError:
        raise ParticleDataError(f"{ENV_BUDGET}={env!r} is not a size: bytes, or a number with K, M, G or T "
                                f"(512M); set it so, or unset it for {PREFERENCE_HINT}") from None


def memory_budget() -> int:
    """The budget in bytes now (environment variable, else byte count, else fraction)."""
    env = _environment_budget()
    if env is not None:
        return env
    if _setting["bytes"] is not None:
        return _setting["bytes"]
    return int(_setting["fraction"] * physical_memory())


def budget_source() -> str:
    """Where memory_budget() comes from, as a refusal names it: what to change to read more."""
    if _environment_budget() is not None:
        return f"{ENV_BUDGET}={os.environ[ENV_BUDGET].strip()}, which wins over {PREFERENCE_HINT}"
    if _setting["bytes"] is not None:
        return "readers.budget.set_memory_budget(nbytes=...)"
    return PREFERENCE_HINT


def format_bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{int(n)} bytes"


def check_declared(path, what: str, nbytes: float, copies: int = WORKING_COPIES):
    """Raise ParticleDataError when reading ``nbytes`` declared by ``what`` of the file (times
    the working copies) would exceed the budget; call it before allocating."""
    budget = memory_budget()
    need = float(nbytes) * copies
    if need > budget:
        raise ParticleDataError(
            f"{path}: {what}: {format_bytes(float(nbytes))} of data declared; reading it needs "
            f"about {format_bytes(need)}, more than the import memory budget of "
            f"{format_bytes(budget)} ({budget_source()})")


def check_file_size(path, copies: int = WORKING_COPIES) -> int:
    """The file's size, checked as declared data (for readers that read the whole file)."""
    size = os.path.getsize(path)
    check_declared(path, "the file", size, copies)
    return size


def check_attribute_count(path, count: int, what: str = "attributes"):
    if count > MAX_ATTRIBUTES:
        raise ParticleDataError(f"{path}: {count:,} {what}; particle files have at most "
                                f"{MAX_ATTRIBUTES:,} (not read)")
