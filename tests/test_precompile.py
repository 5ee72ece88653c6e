"""Issue 26, finding 10: a first render compiled kernels inside its passes (PoCL compiles a
kernel for each work-group size at its first launch: 4.6 s in pass 1, 5.9 s in pass 2 of the
README's demo). Every program and launch variant the passes use is built before the first
pass, and that time is reported apart from the render's."""
import numpy as np
import pytest
import pyopencl as cl

from kernels import device
from kernels import renderer as renderer_module
from kernels.renderer import Renderer
from kernels.scene import Camera, PhaseMaterial, RenderSettings

MATERIALS = [PhaseMaterial((0.2, 0.5, 1), 1e-3, 2e-3), PhaseMaterial((1, 0.3, 0.1), 3e-3, 3e-3, surface_opacity=0.6)]
CAMERA = Camera.look_at((0.75, -3, 0.9), (0.75, 0.75, 0.75), fov_deg=40)


@pytest.fixture
def launches(monkeypatch):
    """Every launch of render_pass outside warm_up: (warm already, programs built so far,
    work-group size); and the warm_up launches' sizes."""
    seen, warmed, inside = [], [], [False]
    real_warm_up, real_call, real_enqueue = renderer_module.warm_up, cl.Kernel.__call__, cl.enqueue_nd_range_kernel

    def warm_up(dev, program, kernel, local_size, args):
        inside[0] = True
        try:
            launched = real_warm_up(dev, program, kernel, local_size, args)
        finally:
            inside[0] = False
        if launched:
            warmed.append(tuple(local_size))
        return launched

    def record(kernel, local_size):
        if kernel.function_name == "render_pass" and not inside[0]:
            program = kernel.get_info(cl.kernel_info.PROGRAM)
            seen.append((device.is_warm(program, "render_pass", local_size), device.build_count, tuple(local_size)))

    def call(kernel, queue, global_size, local_size, *args, **kwargs):
        record(kernel, local_size)
        return real_call(kernel, queue, global_size, local_size, *args, **kwargs)

    def enqueue(queue, kernel, global_size, local_size, *args, **kwargs):
        record(kernel, local_size)
        return real_enqueue(queue, kernel, global_size, local_size, *args, **kwargs)

    monkeypatch.setattr(renderer_module, "warm_up", warm_up)
    monkeypatch.setattr(cl.Kernel, "__call__", call)
    monkeypatch.setattr(cl, "enqueue_nd_range_kernel", enqueue)
    return seen, warmed


def test_the_passes_build_nothing_and_launch_only_warm_variants(renderer, blob, launches):
    ps, _ = blob
    # a define of its own: programs this process has not built yet, as on a first run
    fresh = Renderer(renderer.device, defines={"SPH_PRECOMPILE_TEST": 1})
    grid = fresh.prepare(ps)
    seen, warmed = launches
    try:
        settings = RenderSettings(samples=3, screen_tolerance=8.0, screen_stride=4, interior_cache=True)
        assert fresh.needs_compile(grid, settings)
        before = device.build_count
        announced = []
        result = fresh.render(grid, ps, CAMERA, MATERIALS, settings, 40, 32,
                              compiling=lambda: announced.append(device.build_count))
        assert announced == [before]                     # said once, before anything was built
        after = device.build_count
        assert after == before + 1                       # the cache's (prepare built render.cl)
        g = renderer._group(fresh._grid_program(grid).render_pass, grid)
        assert sorted(warmed) == sorted([(g * g,), (g, g)])   # pass 1's pixel lists, the later tiles
        # the passes: both kinds launched, every launch warm, no program built meanwhile
        assert {s[2] for s in seen} == {(g * g,), (g, g)}
        assert all(warm for warm, _, _ in seen) and {n for _, n, _ in seen} == {after}
        assert result.passes_done == 3
        stats = result.stats
        assert stats["builds"] > 0 and stats["render_start"] >= stats["compile_end"]
        # a second render of the same kind: nothing to build, nothing to warm, nothing said
        seen.clear()
        again = fresh.render(grid, ps, CAMERA, MATERIALS, settings, 40, 32, compiling=lambda: announced.append(0))
        assert len(announced) == 1 and len(warmed) == 2 and device.build_count == after
        assert again.stats["builds"] == 0 and all(warm for warm, _, _ in seen)
        assert not fresh.needs_compile(grid, settings)
    finally:
        grid.release()


def test_one_pass_without_screen_sampling_warms_only_the_tile_variant(renderer, blob, launches):
    ps, _ = blob
    fresh = Renderer(renderer.device, defines={"SPH_PRECOMPILE_TEST": 2})
    grid = fresh.prepare(ps)
    seen, warmed = launches
    try:
        fresh.render(grid, ps, CAMERA, MATERIALS, RenderSettings(samples=1, screen_tolerance=0.0), 24, 24)
        g = renderer._group(fresh._grid_program(grid).render_pass, grid)
        assert warmed == [(g, g)] and {s[2] for s in seen} == {(g, g)} and all(s[0] for s in seen)
    finally:
        grid.release()


def test_warm_up_launches_write_nothing(renderer, blob):
    """The empty region the warm-up launches use: every work-item returns before writing."""
    ps, grid = blob
    fresh = Renderer(renderer.device, defines={"SPH_PRECOMPILE_TEST": 3})
    image = fresh.render(grid, ps, CAMERA, MATERIALS, RenderSettings(samples=2, screen_tolerance=8.0,
                                                                     screen_stride=4, seed=5), 24, 20)
    reference = renderer.render(grid, ps, CAMERA, MATERIALS, RenderSettings(samples=2, screen_tolerance=8.0,
                                                                            screen_stride=4, seed=5), 24, 20)
    np.testing.assert_array_equal(image.rgba, reference.rgba)
