"""Screen sampling's fills on the device (render.cl screen_fill, ProgressiveRender._fill_blocks):
the pixels of kernels/screen.py's NumPy fills bit for bit, for every stride, lattice offset,
tile (the region's last row and column included), one-pixel regions and many channels; and a
render through them is the image the host's fills give."""
import numpy as np
import pytest

import kernels.renderer as renderer_module
from kernels.renderer import ProgressiveRender
from kernels.scene import Camera, PhaseMaterial, RenderSettings
from kernels.screen import SCREEN_STRIDES, fill_blocks, refine


@pytest.fixture(scope="module")
def job(renderer, blob):
    ps, grid = blob
    cam = Camera.look_at((0.75, -3, 0.9), (0.75, 0.75, 0.75), fov_deg=40)
    st = RenderSettings(seed=1, transparent=True, screen_tolerance=8.0)
    job = ProgressiveRender(renderer, grid, ps, cam, [PhaseMaterial((0.2, 0.5, 1), 1e-3, 2e-3)] * 2, st, 40, 30)
    yield job
    job.release()


def traced_image(h, w, channels, seed):
    """A trace callback over a random image of smooth patches and edges (so that blocks of
    every size are interpolated), values of many magnitudes; display = payload's first 4."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.where(((xx // 7 + yy // 5) % 3 == 0)[..., None], 200.0, 0.3 * xx[..., None] + 0.2 * yy[..., None])
    image = (base * rng.uniform(0.5, 1.5, channels) + rng.normal(0, 0.3, (h, w, channels))).astype(np.float32)
    image[..., -1] *= 1e-3                                         # a small channel: other exponents
    flat = image.reshape(-1, channels)
    return lambda idx: (flat[idx, :4], flat[idx])


def bits(a):
    return np.ascontiguousarray(a).view(np.uint32)


@pytest.mark.parametrize("stride", SCREEN_STRIDES)
def test_device_fills_equal_the_host_fills_bit_for_bit(job, stride):
    h, w = 37, 53
    tiles = [(0, 0, w, h), (8, 8, 24, 16), (w - 13, h - 11, 13, 11), (0, h - 1, w, 1), (w - 1, 0, 1, h)]
    n_interpolated = 0
    for k, tile in enumerate(tiles):
        for offset in ((0, 0), (stride - 1, stride // 2), (1 % stride, 0)):
            trace = traced_image(h, w, 7, seed=100 * stride + k)
            host, traced_h, n_h = refine(trace, w, h, tile, stride, offset, 6.0)
            device, traced_d, n_d = refine(trace, w, h, tile, stride, offset, 6.0, fill=job._fill_blocks)
            assert np.array_equal(bits(device), bits(host)), (tile, offset)
            assert np.array_equal(traced_d, traced_h) and n_d == n_h
            n_interpolated += int((~traced_h).sum())
    assert n_interpolated > 1000                      # the fills did interpolate, not only copy corners


def test_one_pixel_regions_on_the_device(job):
    for h, w in ((1, 9), (9, 1), (1, 1), (2, 2)):
        image = np.random.default_rng(h * 10 + w).uniform(0, 255, (h, w, 5)).astype(np.float32)
        flat = image.reshape(-1, 5)
        values, _, _ = refine(lambda idx: (flat[idx, :4], flat[idx]), w, h, (0, 0, w, h), 8, (5, 2), 1e-3,
                              fill=job._fill_blocks)
        assert np.array_equal(values, image)


def test_a_render_through_the_device_fills_is_the_host_fills_image(renderer, blob, monkeypatch):
    ps, grid = blob
    cam = Camera.look_at((0.75, -3, 0.9), (0.75, 0.75, 0.75), fov_deg=40)
    mats = [PhaseMaterial((0.2, 0.5, 1), 1e-3, 2e-3), PhaseMaterial((1, 0.3, 0.1), 3e-3, 3e-3, surface_opacity=0.6)]
    st = RenderSettings(seed=2, p_min=0.1, p_max=0.8, transparent=True, screen_tolerance=8.0)
    device = renderer.render(grid, ps, cam, mats, st, 61, 45)
    calls = []

    def on_host(self, payload, blocks, last):
        calls.append(len(blocks))
        return fill_blocks(payload, blocks, last)
    monkeypatch.setattr(renderer_module.ProgressiveRender, "_fill_blocks", on_host)
    host = renderer.render(grid, ps, cam, mats, st, 61, 45)
    assert calls and sum(calls) > 50                   # the host path was the one taken
    assert np.array_equal(bits(device.rgba), bits(host.rgba))
