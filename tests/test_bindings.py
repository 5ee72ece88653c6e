"""Kernel arguments bound by name (kernels/bindings.py) against the kernels' signatures, and
no launch in the tree that passes them by position."""
import ast
import re
from pathlib import Path

import numpy as np
import pytest

from kernels import probes
from kernels.bindings import bind, kernel_arguments, kernel_parameters, launch
from kernels.device import CL_DIR, PROGRAM_SOURCES, build_options, build_program, shared_defines
from kernels.scene import Camera, Light, PhaseMaterial, RenderSettings, make_particle_set


def test_argument_macros_expand_to_the_names_the_host_binds(renderer):
    params = kernel_parameters("render", "render_pass")
    grid = renderer.prepare(make_particle_set(np.random.default_rng(0).uniform(0, 1, (200, 3)), 0.2))
    particle_names = list(grid.particle_values())
    camera_names = list(Camera.look_at((0, -3, 0), (0, 0, 0)).cl_values(np.eye(4)))
    assert params[:len(particle_names)] == tuple(particle_names)          # PARTICLE_ARGS, in order
    at = params.index("cam_origin")
    assert params[at:at + len(camera_names)] == tuple(camera_names)       # CAMERA_ARGS, in order
    assert params[-1] == "aux" and "sampling" in params and len(params) > 30
    assert kernel_parameters("probes", "probe_hg") == ("g", "cos_theta", "n", "out")


def test_a_missing_or_unknown_argument_is_named():
    values = {name: 0 for name in kernel_parameters("render", "evaluate_points")}
    assert len(bind("render", "evaluate_points", values)) == len(values)
    del values["seed"]
    with pytest.raises(TypeError, match=r"missing arguments \['seed'\]"):
        bind("render", "evaluate_points", values)
    with pytest.raises(TypeError, match=r"unknown arguments \['speed'\]"):
        bind("render", "evaluate_points", {**values, "seed": 0, "speed": 1})
    with pytest.raises(KeyError, match="no kernel"):
        kernel_parameters("render", "no_such_kernel")


# ---- every launch by name ------------------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]
KERNEL_DEFINITION = re.compile(r"kernel\s+void\s+(\w+)\s*\(")
# pyopencl's positional entry points: only kernels/bindings.py may call them
POSITIONAL_CALLS = {"set_args", "set_arg", "enqueue_nd_range_kernel", "enqueue_task"}


def tree_files(suffix: str) -> list:
    """The project's files ending in ``suffix`` (no virtual environments, no hidden folders)."""
    return sorted(p for p in ROOT.rglob(f"*{suffix}")
                  if not any(part.startswith(".") or part in ("shared", "node_modules", "__pycache__")
                             for part in p.relative_to(ROOT).parts[:-1]))


def kernel_names() -> set:
    """Every kernel defined in the tree: .cl files and OpenCL sources inside Python strings."""
    names = set()
    for path in tree_files(".cl") + tree_files(".py"):
        names |= set(KERNEL_DEFINITION.findall(path.read_text(errors="replace")))
    return names


def python_functions() -> set:
    """Names of the functions and methods defined in the tree's Python."""
    return {node.name for path in tree_files(".py") for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))}


def is_queue(node) -> bool:
    """Whether an expression reads as a command queue (``q``, ``queue``, ``device.queue``)."""
    name = node.attr if isinstance(node, ast.Attribute) else node.id if isinstance(node, ast.Name) else ""
    return name == "q" or name.endswith("queue")


def positional_launches(source: str, kernels: set, may_set_args: bool, functions: set = frozenset()) -> list:
    """(line, call) of each launch in a Python module that does not go through
    bindings.launch: a kernel object called (``prog.grid_cells(q, ...)``; where a Python
    function has the kernel's name, as Renderer.column_density, only a call on a queue), or
    pyopencl's positional argument setters and enqueues (outside kernels/bindings.py)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Attribute):
            continue
        name = node.func.attr
        kernel_call = name in kernels and (name not in functions or (node.args and is_queue(node.args[0])))
        if kernel_call or (name in POSITIONAL_CALLS and not may_set_args):
            found.append((node.lineno, ast.unparse(node)[:80]))
    return found


def test_the_scan_finds_positional_launches():
    kernels = {"grid_cells", "render_pass", "column_density"}
    bad = ("prog.grid_cells(q, (n,), None, positions, n)\n"
           "k.set_args(*values)\n"
           "cl.enqueue_nd_range_kernel(q, k, (8,), None)\n"
           "prog.column_density(device.queue, (8, 8), None, *args)\n")
    assert [line for line, _ in positional_launches(bad, kernels, False, {"column_density"})] == [1, 2, 3, 4]
    good = ("launch(prog.grid_cells, q, (n,), None, positions=positions, n=n)\n"
            "group = renderer._group(prog.render_pass, grid)\n"
            "renderer.column_density(grid, ps, cam, 16, 16)\n")
    assert positional_launches(good, kernels, False, {"column_density"}) == []
    assert {"render_pass", "grid_cells", "tight_gather", "read_fields"} <= kernel_names()


def test_no_module_launches_a_kernel_positionally():
    kernels, functions = kernel_names(), python_functions()
    bindings = ROOT / "kernels" / "bindings.py"
    found = {str(path.relative_to(ROOT)): hits for path in tree_files(".py")
             if (hits := positional_launches(path.read_text(), kernels, path == bindings, functions))}
    assert found == {}


@pytest.fixture
def positional_calls_refused(monkeypatch):
    """Calling a pyopencl kernel object (positional arguments) raises while the fixture is on."""
    import pyopencl as cl

    def refuse(kernel, *args, **kwargs):
        raise AssertionError(f"kernel {kernel.function_name} launched positionally")
    monkeypatch.setattr(cl.Kernel, "__call__", refuse)


def test_every_step_of_a_render_launches_by_name(renderer, positional_calls_refused):
    """Grid (both sorts, per-particle supports), importance, rest densities, interior cache,
    tiled and adaptive passes, column densities, point evaluation and probes, all with
    positional kernel calls refused."""
    rng = np.random.default_rng(1)
    pos = np.concatenate([rng.uniform(0, 1, (800, 3)), rng.normal(0.5, 1e-3, (200, 3)), [[40.0, 40.0, 40.0]]])
    dense = make_particle_set(pos, 0.2, phases=(pos[:, 0] > 0.5).astype(int), supports=rng.uniform(0.15, 0.2, len(pos)))
    cam = Camera.look_at((0.5, -2.5, 0.5), (0.5, 0.5, 0.5))
    sun = Light("SUN", (1, 1, 1), 1.0, (0.0, 0.0, -1.0))
    mats = [PhaseMaterial(emission=1.0, absorption=1.0), PhaseMaterial((1, 0.5, 0.2), emission=1.0, absorption=2.0)]
    for ps in (make_particle_set(rng.uniform(0, 1, (500, 3)), 0.2), dense):
        grid = renderer.prepare(ps)
        for preset in ("FAST", "REFERENCE"):          # adaptive pixel lists, then whole tiles
            rgba = renderer.render(grid, ps, cam, mats, RenderSettings.preset(preset, lights=[sun], shadows=True),
                                   16, 12, passes=True).rgba
            assert rgba[..., 3].max() > 0
        assert renderer.column_density(grid, ps, cam, 16, 12).max() > 0
        assert renderer.evaluate(grid, pos[:20])[0].max() > 0
        assert probes.neighbour_fingerprints(renderer, grid, pos[:20])[:, 0].max() > 0
        probes.interfaces(renderer, grid, pos[:4] - 1, np.tile([1.0, 0, 0], (4, 1)), np.zeros(4), np.ones(4), 1)
        probes.shadow_depth(renderer, grid, ps, mats, sun, pos[:4], RenderSettings())
        grid.release()
    probes.hg(renderer, 0.3, np.linspace(-1, 1, 5))
    probes.row_selection(renderer, 100, 0.5, passes=2)


def test_a_positional_or_misnamed_launch_is_refused(renderer, positional_calls_refused):
    import pyopencl as cl
    prog = build_program(renderer.device, "grid")
    q = renderer.device.queue
    out = cl.Buffer(renderer.device.context, cl.mem_flags.READ_WRITE, 16)
    with pytest.raises(AssertionError, match="grid_iota launched positionally"):
        getattr(prog, "grid_iota")(q, (4,), None, np.uint32(4), out)       # hidden from the scan above
    with pytest.raises(TypeError):
        launch(prog.grid_iota, q, (4,), None, np.uint32(4), out)          # noqa: the refusal is the test
    with pytest.raises(TypeError, match=r"missing arguments \['values'\], unknown arguments \['valuez'\]"):
        launch(prog.grid_iota, q, (4,), None, n=np.uint32(4), valuez=out)
    launch(prog.grid_iota, q, (4,), None, n=np.uint32(4), values=out)
    got = np.empty(4, np.uint32)
    cl.enqueue_copy(q, got, out)
    assert got.tolist() == [0, 1, 2, 3]


@pytest.mark.parametrize("program", ["grid", "importance", "cache", "probes"])
def test_parsed_signatures_match_the_compilers(renderer, program):
    """The names launch binds are those the OpenCL compiler reports (-cl-kernel-arg-info),
    for every kernel of every program (probes is built with render.cl: its kernels too)."""
    import pyopencl as cl
    defines = shared_defines(renderer.program_defines("CUBIC_SPLINE") if program in ("cache", "probes") else None)
    source = "\n".join((CL_DIR / f"{part}.cl").read_text() for part in ("common", *PROGRAM_SOURCES.get(program, (program,))))
    built = cl.Program(renderer.device.context, source).build(options=build_options(defines) + ["-cl-kernel-arg-info"])
    kernels = built.all_kernels()
    assert len(kernels) >= 3
    for kernel in kernels:
        compiler = tuple(kernel.get_arg_info(i, cl.kernel_arg_info.NAME) for i in range(kernel.num_args))
        assert kernel_arguments(kernel) == compiler, kernel.function_name
        assert kernel_parameters(program, kernel.function_name) == compiler
