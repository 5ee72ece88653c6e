"""Kernel arguments bound by name. A launch names its values; their order comes from the
kernel's signature in the .cl sources (argument macros such as PARTICLE_ARGS expanded), so a
list of positional arguments cannot drift from the kernel by hand."""
from __future__ import annotations

import functools
import re

from .device import CL_DIR, PROGRAM_SOURCES

_DEFINE = re.compile(r"^#define\s+(\w+_ARGS)\s+((?:.*\\\n)*.*)$", re.M)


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


@functools.lru_cache(maxsize=None)
def kernel_parameters(program: str, kernel: str) -> tuple:
    """The parameter names of ``kernel`` in cl/<program>.cl, in order."""
    source = _source(program)
    macros = {}
    for name, body in _DEFINE.findall(source):
        macros[name] = _names(body, macros)
    match = re.search(rf"kernel\s+void\s+{kernel}\s*\(([^)]*)\)", source)
    if match is None:
        raise KeyError(f"no kernel '{kernel}' in the sources of program '{program}'")
    return tuple(_names(match.group(1), macros))


def bind(program: str, kernel: str, values: dict) -> list:
    """``values`` (name -> argument) in the order of the kernel's parameters; a missing or an
    unknown name is an error that names it."""
    names = kernel_parameters(program, kernel)
    missing = [n for n in names if n not in values]
    unknown = sorted(set(values) - set(names))
    if missing or unknown:
        raise TypeError(f"kernel {kernel}: missing arguments {missing}, unknown arguments {unknown}")
    return [values[n] for n in names]
