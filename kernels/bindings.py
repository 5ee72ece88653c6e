"""Kernel arguments bound by name. A launch names its values; their order comes from the
kernel's signature in its OpenCL source (argument macros such as PARTICLE_ARGS expanded), so a
list of thirty positional arguments can no longer drift from the kernel by hand: a missing or
an unknown name is an error that names it. Every launch goes through ``launch`` (or, for a
kernel object whose arguments stay set between launches, ``set_arguments`` and ``relaunch``);
tests/test_bindings.py refuses positional ones."""
from __future__ import annotations

import functools
import re

from .device import CL_DIR, PROGRAM_SOURCES

_DEFINE = re.compile(r"^#define\s+(\w+_ARGS)\s+((?:.*\\\n)*.*)$", re.M)
_COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)
_KERNEL = re.compile(r"kernel\s+void\s+(\w+)\s*\(")


def _source(program: str) -> str:
    parts = ("common", *PROGRAM_SOURCES.get(program, (program,)))
    return "\n".join((CL_DIR / f"{part}.cl").read_text() for part in parts)


def _names(declarations: str, macros: dict) -> list:
    """Parameter names of a comma-separated declaration list, *_ARGS macros expanded."""
    out = []
    for decl in declarations.replace("\\\n", " ").split(","):
        decl = decl.strip()
        if decl in macros:
            out += macros[decl]
        elif decl:
            out.append(re.findall(r"\w+", decl)[-1])
    return out


@functools.lru_cache(maxsize=64)
def signature(source: str, kernel: str) -> tuple:
    """The parameter names of ``kernel`` in the OpenCL ``source``, in order."""
    source = _COMMENT.sub(" ", source)
    macros = {}
    for name, body in _DEFINE.findall(source):
        macros[name] = _names(body, macros)
    match = re.search(rf"kernel\s+void\s+{kernel}\s*\(([^)]*)\)", source)
    if match is None:
        raise KeyError(f"no kernel '{kernel}' in the source")
    return tuple(_names(match.group(1), macros))


def kernel_parameters(program: str, kernel: str) -> tuple:
    """The parameter names of ``kernel`` in cl/<program>.cl, in order."""
    try:
        return signature(_source(program), kernel)
    except KeyError:
        raise KeyError(f"no kernel '{kernel}' in the sources of program '{program}'") from None


@functools.lru_cache(maxsize=None)
def _program_defining(kernel: str) -> str:
    """The program of kernels/cl whose own file defines ``kernel``."""
    for path in sorted(CL_DIR.glob("*.cl")):
        if kernel in _KERNEL.findall(_COMMENT.sub(" ", path.read_text())):
            return path.stem
    raise KeyError(f"no kernel '{kernel}' in {CL_DIR}")


def kernel_arguments(kernel) -> tuple:
    """The parameter names of the built pyopencl ``kernel``: from the source its program was
    built from (the driver keeps it), else (a program made from a binary) from kernels/cl.
    Kept on the kernel object, which device.Program reuses across launches."""
    names = getattr(kernel, "_sph_parameter_names", None)
    if names is None:
        import pyopencl as cl
        name = kernel.function_name
        source = kernel.get_info(cl.kernel_info.PROGRAM).get_info(cl.program_info.SOURCE)
        names = signature(source, name) if source.strip() else kernel_parameters(_program_defining(name), name)
        if len(names) != kernel.num_args:
            raise TypeError(f"kernel {name}: the source declares {len(names)} arguments, the driver {kernel.num_args}")
        kernel._sph_parameter_names = names
    return names


def order(kernel: str, names: tuple, values: dict) -> list:
    """``values`` (name -> argument) in the order ``names``; a missing or an unknown name is
    an error that names it."""
    missing = [n for n in names if n not in values]
    unknown = sorted(set(values) - set(names))
    if missing or unknown:
        raise TypeError(f"kernel {kernel}: missing arguments {missing}, unknown arguments {unknown}")
    return [values[n] for n in names]


def bind(program: str, kernel: str, values: dict) -> list:
    """``values`` in the order of the parameters of ``kernel`` in cl/<program>.cl."""
    return order(kernel, kernel_parameters(program, kernel), values)


def set_arguments(kernel, /, **values):
    """Set every argument of the pyopencl ``kernel`` by name."""
    kernel.set_args(*order(kernel.function_name, kernel_arguments(kernel), values))


def set_argument(kernel, name: str, value):
    """Set one argument of ``kernel`` by name (the others stay as they were set)."""
    names = kernel_arguments(kernel)
    if name not in names:
        raise TypeError(f"kernel {kernel.function_name}: unknown argument {name!r}")
    kernel.set_arg(names.index(name), value)


def launch(kernel, queue, global_size, local_size, /, **values):
    """Enqueue ``kernel`` over ``global_size`` work-items (work-groups of ``local_size``, None:
    the driver's choice) with every argument given by name; returns the event."""
    import pyopencl as cl
    set_arguments(kernel, **values)
    return cl.enqueue_nd_range_kernel(queue, kernel, global_size, local_size)


# Work-items per work-group of the launches whose size follows the data (grid, importance,
# interior cache: particles, cells, lines, vertices). Given explicitly: PoCL compiles a kernel
# for each work-group size it picks, and it picks by the launch's size, so with the driver's
# choice every frame of another particle or cell count paid a compilation per kernel (the
# grid of the 1M demo with one particle fewer took 0.13 CPU s, 0.32 s wall longer).
ITEM_GROUP = 64


def work_items(kernel, queue, n: int) -> tuple:
    """(global, local) sizes for ``kernel`` over n work-items (at least one), rounded up to
    whole work-groups of ITEM_GROUP (or of the most the driver allows for the kernel): the
    kernel must skip the items past its own count."""
    local = getattr(kernel, "_sph_item_group", None)
    if local is None:
        import pyopencl as cl
        limit = kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, queue.device)
        local = kernel._sph_item_group = int(min(ITEM_GROUP, limit))
    return ((max(int(n), 1) + local - 1) // local * local,), (local,)


def relaunch(kernel, queue, global_size, local_size, /):
    """Enqueue ``kernel`` with the arguments ``set_arguments`` and ``set_argument`` set."""
    import pyopencl as cl
    return cl.enqueue_nd_range_kernel(queue, kernel, global_size, local_size)
