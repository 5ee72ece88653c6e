"""Column density against sarracen (independent SPH analysis package, exact column kernel)."""
import numpy as np
import pandas as pd
import pytest
import sarracen

from kernels.scene import Camera, RenderSettings, make_particle_set


@pytest.fixture(scope="module")
def blob():
    rng = np.random.default_rng(21)
    # a jittered lattice ball plus a denser off-centre clump: varied columns
    g = np.stack(np.meshgrid(*[np.linspace(-0.9, 0.9, 19)] * 3, indexing="ij"), -1).reshape(-1, 3)
    g = g[np.linalg.norm(g, axis=1) < 0.9]
    g += rng.normal(0, 0.01, g.shape)
    clump = rng.normal([0.3, -0.2, 0.1], 0.12, (1500, 3))
    pos = np.concatenate([g, clump])
    mass = np.concatenate([np.full(len(g), 1.0), np.full(len(clump), 0.4)])
    return pos, mass


@pytest.mark.parametrize("view", ["z", "x"])
def test_column_density_matches_sarracen(renderer, blob, view):
    pos, mass = blob
    h = 0.11                      # smoothing length; our support radius is 2h (M4 spline)
    if view == "x":               # look along -x: image axes (y, z)
        pos = pos[:, [1, 2, 0]]
    ps = make_particle_set(pos, 2 * h, mass=mass)
    grid = renderer.prepare(ps)
    n = 48
    cam = Camera.look_at((0, 0, 10), (0, 0, 0), up=(0, 1, 0), orthographic=True, ortho_scale=2.4)
    # sarracen's map holds the columns through the pixels' centres: our rays there (no pixel filter)
    ours = renderer.column_density(grid, ps, cam, n, n, RenderSettings(filter_width=0.0)).astype(np.float64)

    df = pd.DataFrame({"x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2], "h": h, "m": mass, "rho": 1.0})
    sdf = sarracen.SarracenDataFrame(df, params={"mass": None})
    ref = sarracen.interpolate.interpolate_3d_proj(
        sdf, "rho", x="x", y="y", x_pixels=n, y_pixels=n, xlim=(-1.2, 1.2), ylim=(-1.2, 1.2),
        dens_weight=False, normalize=False, backend="cpu", integral_samples=2000)
    # sum m/rho * rho * W_col = sum m W_col: the column density
    assert ref.max() > 1.0
    rel_l2 = np.linalg.norm(ours - ref) / np.linalg.norm(ref)
    print(f"relative L2 vs sarracen ({view}): {rel_l2:.2e}")
    assert rel_l2 < 0.02, rel_l2
