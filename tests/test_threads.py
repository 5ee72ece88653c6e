"""Two threads on one OpenCL context: an animation render builds the next frame's grid in a
worker on its own queue while the main thread renders (render_engine/next_frame.py). Each
thread gets its own kernel objects (setting arguments is not thread-safe), and what the two
build side by side is bit for bit what each builds alone."""
import threading

import numpy as np
import pyopencl as cl

from kernels.device import build_program
from kernels.renderer import Renderer
from kernels.scene import make_particle_set


def test_each_thread_gets_its_own_kernel_objects(renderer):
    prog = build_program(renderer.device, "grid")
    here = prog.grid_cells
    assert prog.grid_cells is here                     # reused within a thread
    there = []
    t = threading.Thread(target=lambda: there.extend([prog.grid_cells, prog.grid_cells]))
    t.start()
    t.join()
    assert there[0] is there[1] and there[0] is not here
    assert there[0].function_name == here.function_name == "grid_cells"


def _read(device, grid):
    out = {}
    for name in ("pos_mass", "sorted_index", "cell_rows", "importance"):
        buf = getattr(grid, name)
        host = np.empty(buf.size, np.uint8)
        cl.enqueue_copy(device.queue, host, buf)
        out[name] = host
    device.queue.finish()
    return out, grid.rest_density


def test_grids_built_side_by_side_on_two_queues_equal_grids_built_alone(renderer):
    rng = np.random.default_rng(3)
    sets = [make_particle_set(rng.uniform(0, 1, (40_000, 3)), 0.05, phases=rng.integers(0, 2, 40_000))
            for _ in range(2)]
    alone = []
    for ps in sets:
        grid = renderer.prepare(ps)
        alone.append(_read(renderer.device, grid))
        grid.release()
    main = renderer.device
    worker = Renderer(device=main.with_own_queue())
    built = {}

    def build(r, k):
        for _ in range(3):                                 # several rounds, so the builds overlap
            g = r.prepare(sets[k])
            built.setdefault(k, []).append(_read(r.device, g))
            g.release()
    threads = [threading.Thread(target=build, args=(renderer, 0)), threading.Thread(target=build, args=(worker, 1))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in (0, 1):
        assert len(built[k]) == 3
        for buffers, rest in built[k]:
            assert all(np.array_equal(buffers[name], alone[k][0][name]) for name in buffers)
            assert np.array_equal(rest, alone[k][1])
