"""The device's BufferPool: a grid build takes the buffers a released grid and the last build's
scratch gave back, whatever they hold, and builds the same grid as into new buffers."""
import numpy as np

from kernels.demo import make_demo
from kernels.device import BufferPool, buffer_pool
from kernels.scene import make_particle_set


def test_size_classes_round_up_by_at_most_a_sixteenth():
    sizes = np.unique(np.geomspace(1, 1e9, 4000).astype(np.int64))
    for n in sizes:
        c = BufferPool.size_class(int(n))
        assert n <= c <= n + n / 16 and BufferPool.size_class(c) == c


def test_a_given_buffer_is_taken_again_and_freed_after_a_build_that_left_it(renderer):
    pool, q = BufferPool(renderer.device.context), renderer.device.queue
    a = pool.take(1000, q)
    pool.give(a)
    pool.begin_build()
    assert pool.take(1010, q).int_ptr == a.int_ptr              # same size class (1024): the same buffer
    b, c = pool.take(5000, q), pool.take(100, q)
    pool.give(b)                                             # given during the build: kept after it
    pool.end_build()
    assert pool.held_bytes() == b.size
    pool.give(c)
    pool.begin_build()
    pool.end_build()                                         # neither taken by this build: freed
    assert pool.held_bytes() == 0


def test_a_taken_buffers_tail_is_zeroed_unless_its_user_reads_none_of_it(renderer):
    """take zeroes the bytes of the size class past those asked for (no byte depends on the
    buffer's last user); the mesh build, which reads none of them, asks it not to."""
    import pyopencl as cl
    pool, q = BufferPool(renderer.device.context), renderer.device.queue
    size = BufferPool.size_class(1000)
    assert size > 1000
    for zero_tail, expect in ((True, 0), (False, 0xA5)):
        buf = pool.take(size, q)
        cl.enqueue_fill_buffer(q, buf, np.uint8(0xA5), 0, size)
        pool.give(buf)
        again = pool.take(1000, q, zero_tail=zero_tail)
        assert again.int_ptr == buf.int_ptr
        got = np.empty(size, np.uint8)
        cl.enqueue_copy(q, got, again)
        assert np.all(got[:1000] == 0xA5) and np.all(got[1000:] == expect), zero_tail
        pool.give(again)
    pool.clear()


def _grid(renderer, ps):
    g = renderer.prepare(ps)
    host = {k: v.copy() for k, v in g.download().items()}
    g.release()
    return host


def test_a_grid_built_into_reused_buffers_holding_garbage_equals_one_built_into_new_ones(renderer):
    import pyopencl as cl
    pool = buffer_pool(renderer.device)
    d = make_demo(20_000, seed=4)
    ps = make_particle_set(d.positions, d.support_radius, d.phases())
    pool.clear()
    fresh = _grid(renderer, ps)
    assert pool.held_bytes() > 16 * ps.count                 # its buffers were given back
    q = renderer.device.queue
    for held in pool._held.values():                         # every byte of every held buffer 0xA5
        for buf, _ in held:
            cl.enqueue_fill_buffer(q, buf, np.uint8(0xA5), 0, buf.size)
    q.finish()
    reused = _grid(renderer, ps)
    assert fresh.keys() == reused.keys()
    for k in fresh:
        assert np.array_equal(fresh[k], reused[k]), k


def test_clearing_the_pools_frees_what_they_hold(renderer):
    from kernels.device import clear_buffer_pools
    pool = buffer_pool(renderer.device)
    pool.give(pool.take(4096, renderer.device.queue))
    assert pool.held_bytes() >= 4096
    clear_buffer_pools()
    assert pool.held_bytes() == 0


def test_a_released_grid_gives_the_pool_only_buffers_a_kernel_may_write(renderer):
    """The pool hands its buffers to kernels that write them: a read-only buffer among them
    (the grid's one-element particle_kernel placeholder was one) is undefined behaviour on a
    driver that enforces the flag."""
    import pyopencl as cl
    pool = buffer_pool(renderer.device)
    pool.clear()
    for supports in (None, np.linspace(0.08, 0.12, 2000)):
        pos = np.random.default_rng(0).uniform(0, 1, (2000, 3))
        ps = make_particle_set(pos, 0.1, supports=supports) if supports is not None else make_particle_set(pos, 0.1)
        assert (ps.supports is None) == (supports is None)
        renderer.prepare(ps).release()
        with pool._lock:
            held = [buf for items in pool._held.values() for buf, _ in items]
        assert held
        for buf in held:
            flags = buf.get_info(cl.mem_info.FLAGS)
            assert flags & cl.mem_flags.READ_WRITE and not flags & (cl.mem_flags.READ_ONLY | cl.mem_flags.WRITE_ONLY)
        pool.clear()
