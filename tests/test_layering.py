"""The layering of the add-on, read from the imports of every module (ast, nothing runs):

* ``kernels`` and ``readers`` are Blender-free: no bpy-family module, no Blender-side
  package; ``kernels`` is the bottom layer (it imports no ``readers`` either);
* ``scene_data`` is the Blender-side API: it imports no operator, panel, render engine,
  handler or farm module (they call it), and no ``properties``: it reads and writes the
  settings through Blender's data (``obj.sph``);
* ``properties`` (the property definitions) sit on ``scene_data``, whose functions their
  callbacks call, and import no other Blender-side part; nothing but the add-on's
  ``__init__`` (which registers them) imports them: no function lives there for others;
* ``panels`` draw settings: they import nothing of ``kernels``, ``readers`` or ``operators``;
* ``operators`` do not reach into the render engine or the panels;
* ``handlers`` and ``farm`` call ``scene_data``, never ``operators`` or ``panels``.

An import is seen in every spelling: relative (``from ..operators import x``), by the
package's name (``import sph_stochastic.operators``, ``from sph_stochastic import operators``,
``from bl_ext.<repository>.sph_stochastic.operators import x``) and through
``importlib.import_module`` / ``__import__`` with a literal or ``__package__``-based name. An
import by the package's name also runs the add-on's own ``__init__`` (bpy): it counts as an
import of the add-on root.
"""
import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOT_ADDON = {"tests", "tools", "benchmarks"}
BLENDER_FREE = {"kernels", "readers"}
# Blender's own modules (bundled with Blender or the bpy wheel)
BPY_MODULES = {"bpy", "bpy_extras", "bpy_types", "_bpy", "mathutils", "gpu", "gpu_extras", "bl_ui",
               "bl_operators", "bl_math", "bl_app_override", "bl_keymap_utils", "bmesh", "blf", "bgl",
               "aud", "idprop", "imbuf", "freestyle", "addon_utils", "rna_prop_ui", "nodeitems_utils"}
ADDON_ROOT = "addon"           # the add-on's own __init__.py
# the add-on's package name: the extension id (Blender imports it as bl_ext.<repository>.<id>)
PACKAGE = tomllib.loads((ROOT / "blender_manifest.toml").read_text())["id"]
IMPORT_FUNCTIONS = {"import_module", "__import__"}


def units():
    """The add-on's parts: its packages and the modules beside its __init__.py."""
    found = {p.name for p in ROOT.iterdir() if p.is_dir() and (p / "__init__.py").exists()} - NOT_ADDON
    return found | {p.stem for p in ROOT.glob("*.py") if p.stem != "__init__"}


def forbidden(unit: str, all_units) -> set:
    blender_side = set(all_units) - BLENDER_FREE | {ADDON_ROOT}
    return {
        "kernels": blender_side | {"bpy", "readers"},
        "readers": blender_side | {"bpy"},
        "properties": blender_side - {"properties", "scene_data"},
        "scene_data": {"operators", "panels", "render_engine", "handlers", "farm", ADDON_ROOT},
        "panels": {"kernels", "readers", "operators"},
        "operators": {"render_engine", "panels"},
        "handlers": {"operators", "panels"},
        "farm": {"operators", "panels"},
    }.get(unit, set()) | ({"properties"} if unit not in (ADDON_ROOT, "properties") else set())


def absolute_parts(name: str):
    """The parts inside the add-on of an absolute module name that reaches it by its package
    name (``sph_stochastic.x``, ``bl_ext.<repository>.sph_stochastic.x``), else None."""
    parts = name.split(".")
    if parts[0] == PACKAGE:
        return parts[1:]
    if parts[0] == "bl_ext" and len(parts) >= 3 and parts[2] == PACKAGE:
        return parts[3:]
    return None


def relative_parts(package: list, level: int, module: str | None) -> list:
    """The parts (from the add-on root) of ``from <level dots><module> import``."""
    base = package[:len(package) - (level - 1)] if level > 1 else package
    return base + (module.split(".") if module else [])


def _dynamic_name(call: ast.Call):
    """(module name, level) of importlib.import_module / __import__ with a name the code
    spells out: a literal ("x.y", ".y" with __package__), or f"{__package__}.y"."""
    func = call.func
    name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
    if name not in IMPORT_FUNCTIONS or not call.args:
        return None
    arg = call.args[0]
    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
        text = arg.value
    elif (isinstance(arg, ast.JoinedStr) and len(arg.values) == 2
          and isinstance(arg.values[0], ast.FormattedValue)
          and isinstance(arg.values[0].value, ast.Name) and arg.values[0].value.id == "__package__"
          and isinstance(arg.values[1], ast.Constant)):
        text = arg.values[1].value                # f"{__package__}.x": relative, one level
        return (text[1:] if text.startswith(".") else text), 1
    else:
        return None
    level = len(text) - len(text.lstrip("."))
    return text[level:], level


def imported_modules(source: str, relpath: str):
    """Every module a file at ``relpath`` (from the add-on root) imports, as (parts inside the
    add-on, or None for a module outside it; the absolute name; by the package's name)."""
    package = list(Path(relpath).parent.parts)        # the package the module belongs to
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield _absolute(alias.name)
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            parts, name, by_package = _absolute(node.module)
            if parts == []:                            # from sph_stochastic import a, b
                for alias in node.names:
                    yield [alias.name], name, True
            else:
                yield parts, name, by_package
        elif isinstance(node, ast.ImportFrom):
            parts = relative_parts(package, node.level, node.module)
            if node.module:
                yield parts, None, False
            else:                                      # from . import a, b
                for alias in node.names:
                    yield parts + [alias.name], None, False
        elif isinstance(node, ast.Call) and (found := _dynamic_name(node)) is not None:
            module, level = found
            yield (relative_parts(package, level, module or None), None, False) if level else _absolute(module)


def _absolute(name: str):
    parts = absolute_parts(name)
    return parts, name, parts is not None


def imported_units(source: str, relpath: str, all_units) -> set:
    """The parts (or "bpy") a module at ``relpath`` (from the add-on root) imports."""
    found = set()
    for parts, name, by_package in imported_modules(source, relpath):
        if by_package:
            found.add(ADDON_ROOT)                      # the package's __init__ runs first
        if parts is None:
            top = name.split(".")[0]
            if top in BPY_MODULES:
                found.add("bpy")
            elif top in all_units:                     # tests and tools put the root on sys.path
                found.add(top)
        elif not parts:
            found.add(ADDON_ROOT)
        elif parts[0] in all_units:
            found.add(parts[0])
    return found


def unit_of(relpath: Path) -> str:
    return relpath.parts[0] if len(relpath.parts) > 1 else (
        ADDON_ROOT if relpath.stem == "__init__" else relpath.stem)


def violations(files, all_units):
    """[(file, forbidden part it imports)] for ``files``: (relative path, source) pairs."""
    out = []
    for relpath, source in files:
        unit = unit_of(Path(relpath))
        bad = imported_units(source, relpath, all_units) & forbidden(unit, all_units)
        out += [(str(relpath), b) for b in sorted(bad)]
    return out


def addon_files():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if rel.parts[0] not in NOT_ADDON and not rel.parts[0].startswith("."):
            yield str(rel), path.read_text()


def test_no_forbidden_import_edge():
    all_units = units()
    assert {"kernels", "readers", "panels", "operators", "render_engine", "properties", "scene_data",
            "handlers", "farm"} <= all_units
    files = list(addon_files())
    assert len(files) > 30
    assert violations(files, all_units) == []


def test_the_check_sees_each_kind_of_forbidden_edge():
    all_units = units()
    cases = [
        ("kernels/scene.py", "import bpy", ["bpy"]),
        ("kernels/scene.py", "def f():\n    from mathutils import Vector", ["bpy"]),
        ("kernels/scene.py", "from ..readers import frames", ["readers"]),
        ("readers/ply.py", "from ..properties import resolve_attribute", ["properties"]),
        ("readers/ply.py", "from .. import operators", ["operators"]),
        ("panels/__init__.py", "from ..kernels.device import MAX_PHASES", ["kernels"]),
        ("operators/demo.py", "from ..render_engine import ENGINE_ID", ["render_engine"]),
        ("operators/demo.py", "from .. import panels", ["panels"]),
        # panels -> operators, in every spelling
        ("panels/__init__.py", "from ..operators.phases import scan_phases", ["operators"]),
        ("panels/__init__.py", "from .. import operators", ["operators"]),
        ("panels/__init__.py", "def draw():\n    from ..operators import series", ["operators"]),
        ("panels/__init__.py", f"import {PACKAGE}.operators.series", ["operators"]),
        ("panels/__init__.py", f"from {PACKAGE} import operators", ["operators"]),
        ("panels/__init__.py", f"from {PACKAGE} import properties, operators", ["operators", "properties"]),
        ("panels/__init__.py", f"from bl_ext.user_default.{PACKAGE}.operators import phases", ["operators"]),
        ("panels/__init__.py", f"from bl_ext.some_repository.{PACKAGE} import operators", ["operators"]),
        ("panels/__init__.py", f"import importlib\nimportlib.import_module('{PACKAGE}.operators')",
         ["operators"]),
        ("panels/__init__.py", "import importlib\nimportlib.import_module('..operators', __package__)",
         ["operators"]),
        ("handlers.py", "__import__(f'{__package__}.operators')", ["operators"]),
        # handlers and the farm call scene_data, not operators
        ("handlers.py", "from .operators import series", ["operators"]),
        ("handlers.py", f"from {PACKAGE}.operators import series", ["operators"]),
        ("farm/blend.py", "from ..operators.series import absolute_path", ["operators"]),
        ("farm/ui.py", f"import bl_ext.user_default.{PACKAGE}.operators", ["operators"]),
        # scene_data and properties lie below the operators, panels and the engine
        ("scene_data/series.py", "from ..operators import import_particles", ["operators"]),
        ("scene_data/phases.py", "from ..panels import OBJECT_PT_sph_phases", ["panels"]),
        ("scene_data/phases.py", "from ..render_engine import scene_export", ["render_engine"]),
        ("properties.py", "from . import operators", ["operators"]),
        ("properties.py", "from .render_engine import ENGINE_ID", ["render_engine"]),
        # nothing calls into the property definitions; the API below them does not import them
        ("scene_data/phases.py", "from ..properties import attribute_choices", ["properties"]),
        ("render_engine/scene_export.py", "def f():\n    from ..properties import RANGE_PERCENTILES",
         ["properties"]),
        ("panels/__init__.py", f"from {PACKAGE}.properties import resolve_attribute", ["properties"]),
        ("operators/demo.py", "from ..properties import ENGINE_ID", ["properties"]),
        ("farm/blend.py", "from .. import properties", ["properties"]),
        # an import by the package's name runs the add-on's __init__ (and bpy): not Blender-free
        ("kernels/scene.py", f"import {PACKAGE}.readers", [ADDON_ROOT, "readers"]),
        ("readers/ply.py", f"from {PACKAGE}.kernels.particles import ParticleData", [ADDON_ROOT]),
        ("kernels/scene.py", f"import {PACKAGE}", [ADDON_ROOT]),
    ]
    for relpath, source, edges in cases:
        assert violations([(relpath, source)], all_units) == [(relpath, e) for e in edges], source
    allowed = [("readers/_particles.py", "from ..kernels.particles import ParticleData"),
               ("readers/_particles.py", "from kernels.particles import ParticleData"),
               ("scene_data/series.py", "from ..readers import frames\nimport bpy"),
               ("properties.py", "from .scene_data.attributes import transfer_choices"),
               ("__init__.py", "from . import properties, scene_data"),
               ("panels/__init__.py", "from ..scene_data.phases import stored_scan"),
               ("panels/__init__.py", f"from {PACKAGE}.scene_data import series"),
               ("panels/__init__.py", "import other_package.operators"),
               ("panels/__init__.py", "__import__(f'{__package__}.operators')"),   # panels.operators
               ("operators/phases.py", "from ..scene_data.phases import scan_phases"),
               ("handlers.py", "from .scene_data import series"),
               ("farm/blend.py", "from ..scene_data.series import absolute_path"),
               ("kernels/grid.py", "from .device import build_program\nimport pyopencl")]
    assert violations(allowed, all_units) == []
