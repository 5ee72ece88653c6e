"""Triangle meshes (kernels/mesh.py, cl/mesh.cl): the BVH's traversal against brute force.

The reference shares no code with the kernel: every ray against every triangle in float64,
through the triangle's plane and the signs of the point's three edge functions (not
Moller-Trumbore). A ray within a relative 1e-5 of a triangle's edge is ambiguous (the kernel
overlaps edges by 1e-6 on purpose, and float32 rounds): there the kernel may answer either
way, and the tests count such rays to keep them rare. Hit distances agree within 1e-5 of
the larger of t and the origin's distance to the triangle's first corner (in units of the
direction's length): float32 rounds o - v0 to that scale, so a hit close to an origin far
from the triangle's corner cannot be closer in single precision.
"""
import numpy as np
import pytest

from kernels.constants import MESH_STACK_SIZE
from kernels.mesh import (LEAF_SIZE, DeviceMesh, MeshAccelerator, MeshError, _pad, build_bvh, build_device_mesh,
                          empty_mesh_set, make_mesh_set, merge, trace)

EDGE = 1e-5          # barycentric margin below which a hit is ambiguous
T_REL = 1e-5         # relative tolerance of hit distances


@pytest.fixture(scope="module")
def device(renderer):
    return renderer.device


@pytest.fixture(params=["host", "device"])
def build(request, device):
    """The tree of a mesh set on the device, built by the host (build_bvh, then uploaded) or
    on the device (build_device_mesh, the renderer's): the traversal tests run on both."""
    if request.param == "host":
        return lambda mesh: DeviceMesh(device, build_bvh(mesh))
    return lambda mesh: build_device_mesh(device, mesh)


def soup(rng, n, spread=1.0, size=0.15):
    """n random triangles around random centres in a cube of half-width `spread`."""
    centres = rng.uniform(-spread, spread, (n, 1, 3))
    return make_mesh_set((centres + rng.normal(0, size, (n, 3, 3))).reshape(-1, 3),
                         np.arange(3 * n).reshape(-1, 3), materials=rng.integers(0, 5, n))


def brute_force(mesh, o, d, t0, t1):
    """(t, margin) per ray and triangle in float64: t where the ray meets the triangle's
    plane (inf where parallel or outside [t0, t1]) and the smallest normalised edge
    function (barycentric coordinate) of the point there, negative outside."""
    o, d = np.asarray(o, np.float64), np.asarray(d, np.float64)
    t0 = np.broadcast_to(np.asarray(t0, np.float64), (len(o),))[:, None]
    t1 = np.broadcast_to(np.asarray(t1, np.float64), (len(o),))[:, None]
    p = mesh.vertices.astype(np.float64)[mesh.triangles]              # (T, 3 corners, 3)
    if len(p) == 0:
        return np.full((len(o), 0), np.inf), np.full((len(o), 0), -1.0)
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    n = np.cross(b - a, c - a)                                        # (T, 3)
    nn = (n * n).sum(1)
    denom = d @ n.T                                                   # (R, T)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((a * n).sum(1)[None] - o @ n.T) / denom
        x = o[:, None, :] + t[..., None] * d[:, None, :]              # (R, T, 3)
        lam = [((np.cross(q - pp, x - pp)) * n).sum(-1) / nn for pp, q in ((b, c), (c, a), (a, b))]
    margin = np.minimum(np.minimum(lam[0], lam[1]), lam[2])
    ok = (denom != 0) & (nn > 0) & np.isfinite(t) & (t >= t0) & (t <= t1)
    return np.where(ok, t, np.inf), np.where(ok, margin, -1.0)


def check_against_brute_force(mesh, got, o, d, t0, t1):
    """Asserts the kernel's closest hits and any-hit answers equal brute force; returns the
    number of ambiguous rays."""
    t, margin = brute_force(mesh, o, d, t0, t1)
    sure = np.where(margin >= EDGE, t, np.inf).min(1) if t.shape[1] else np.full(len(o), np.inf)
    loose = np.where(margin >= -EDGE, t, np.inf).min(1) if t.shape[1] else np.full(len(o), np.inf)
    hit = got.ids >= 0
    ambiguous = (np.isfinite(loose) & ~np.isfinite(sure)) | (np.isfinite(sure) & (loose < sure * (1 - T_REL)))
    clear = ~ambiguous
    # every ray brute force hits surely, the kernel hits, and every ray no triangle comes
    # near, it misses
    assert np.array_equal(hit[clear], np.isfinite(sure)[clear]), "hit or miss differs"
    # the distance is the closest one, and the triangle is hit there (a tie between
    # overlapping triangles may name either)
    rows = np.flatnonzero(hit & clear)
    v0 = mesh.vertices.astype(np.float64)[mesh.triangles[got.ids[rows], 0]]
    scale = np.maximum(sure[rows], np.linalg.norm(o[rows] - v0, axis=1) / np.linalg.norm(d[rows], axis=1))
    assert np.all(np.abs(got.t[rows] - sure[rows]) <= T_REL * scale), "hit distance differs"
    own_t, own_margin = t[rows, got.ids[rows]], margin[rows, got.ids[rows]]
    assert np.all(own_margin >= -EDGE)
    assert np.all(np.abs(own_t - sure[rows]) <= T_REL * scale), "the named triangle is not the closest"
    # the barycentrics point at the hit: v0 + u e1 + v e2 = o + t d
    p = mesh.vertices.astype(np.float64)[mesh.triangles[got.ids[rows]]]
    at = p[:, 0] + got.u[rows, None] * (p[:, 1] - p[:, 0]) + got.v[rows, None] * (p[:, 2] - p[:, 0])
    ray_at = o[rows] + got.t[rows, None] * d[rows]
    extent = np.abs(p).max(axis=(1, 2)) + np.abs(ray_at).max(1)
    assert np.all(np.abs(at - ray_at).max(1) <= 1e-5 * extent)
    # any-hit: blocked exactly where some triangle lies on the segment
    assert np.array_equal(got.blocked[clear].astype(bool), np.isfinite(sure)[clear]), "shadow test differs"
    assert np.all(got.ids[~hit] == -1) and np.all(got.t[~hit] == -1)
    return int(ambiguous.sum())


def random_rays(rng, n, spread=1.5):
    o = rng.uniform(-spread, spread, (n, 3))
    d = rng.normal(size=(n, 3))
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("n_triangles", [1, 7, 300, 3000])
def test_closest_and_any_hit_equal_brute_force_on_random_soups(device, build, seed, n_triangles):
    rng = np.random.default_rng(seed * 100 + n_triangles)
    mesh = soup(rng, n_triangles, size=0.15 if n_triangles < 3000 else 0.05)
    dm = build(mesh)
    n_rays = 1500
    o, d = random_rays(rng, n_rays)            # most start inside the soup's boxes
    t0 = np.zeros(n_rays)
    t1 = np.full(n_rays, np.inf)
    # a third of the rays are finite segments: shadow rays between two points
    seg = rng.random(n_rays) < 0.35
    t0[seg] = rng.uniform(0, 0.5, seg.sum())
    t1[seg] = t0[seg] + rng.uniform(0.05, 2.0, seg.sum())
    got = trace(dm, o, d, t0, t1)
    ambiguous = check_against_brute_force(mesh, got, o, d, t0, t1)
    assert ambiguous <= n_rays // 100
    assert 0 < (got.ids >= 0).sum() or n_triangles < 10      # the soups are hit, not all missed
    if n_triangles >= 300:
        assert (got.ids >= 0).sum() >= 100 and (got.blocked == 1).any() and (got.blocked == 0).any()


def test_the_empty_set_and_degenerate_triangles_hit_nothing(device, build):
    rng = np.random.default_rng(5)
    o, d = random_rays(rng, 200)
    for mesh in (empty_mesh_set(),
                 make_mesh_set(np.zeros((3, 3)), [[0, 1, 2]]),                    # a point
                 make_mesh_set([[0, 0, 0], [1, 1, 1], [2, 2, 2]], [[0, 1, 2]]),   # a line
                 make_mesh_set([[np.nan, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])):
        dm = build(mesh)
        assert dm.n_triangles == 0 and dm.depth == 0
        got = trace(dm, o, d)
        assert np.all(got.ids == -1) and np.all(got.blocked == 0) and np.all(got.t == -1)
    assert trace(build(empty_mesh_set()), np.zeros((0, 3)), np.zeros((0, 3))).t.shape == (0,)


def test_a_single_triangle_is_hit_where_it_lies(device, build):
    mesh = make_mesh_set([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], materials=[3])
    xy = np.random.default_rng(1).uniform(-0.5, 1.5, (500, 2))
    o = np.column_stack([xy, np.full(500, 2.0)])
    d = np.tile([0.0, 0.0, -1.0], (500, 1))                  # along -z: two zero components
    got = trace(build(mesh), o, d)
    inside = (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy.sum(1) <= 1)
    edge = np.minimum(np.minimum(xy[:, 0], xy[:, 1]), 1 - xy.sum(1))
    clear = np.abs(edge) > 1e-5
    assert np.array_equal((got.ids == 0)[clear], inside[clear])
    assert np.allclose(got.t[inside], 2.0, rtol=1e-6)
    assert np.allclose(got.u[inside], xy[inside, 0], atol=1e-6)
    assert np.allclose(got.v[inside], xy[inside, 1], atol=1e-6)
    assert np.all(got.materials[inside] == 3) and np.allclose(np.abs(got.normals[inside, 2]), 1)
    # a segment that ends before the plane, or starts behind it, is not blocked
    short = trace(build(mesh), o, d, 0.0, 1.99)
    behind = trace(build(mesh), o, d, 2.01, 5.0)
    assert np.all(short.blocked == 0) and np.all(behind.blocked == 0) and np.all(short.ids == -1)


@pytest.mark.parametrize("size", [1e-12, 1e10])
def test_tiny_and_huge_triangles_are_kept_and_hit(device, build, size):
    """A squared area of 1e-48 or 1e40 leaves float32's range, the triangle itself does not:
    the build must not drop it as degenerate."""
    mesh = make_mesh_set(np.array([[0, 0, 0], [size, 0, 0], [0, size, 0]]), [[0, 1, 2]])
    dm = build(mesh)
    assert dm.n_triangles == 1
    assert np.allclose(dm.download().normals.reshape(-1, 3, 4)[0, :, :3], [0, 0, 1])
    got = trace(dm, [[0.25 * size, 0.25 * size, size]], [[0, 0, -1]])
    assert got.ids[0] == 0 and got.blocked[0] == 1 and np.isclose(got.t[0], size, rtol=1e-6)


def test_coplanar_and_overlapping_triangles(device, build):
    """Many triangles in one plane (z = 0.25), some of them copies: every ray down the z axis
    hits at the plane's distance, on a triangle that holds the point."""
    rng = np.random.default_rng(8)
    n = 400
    corners = np.concatenate([rng.uniform(-1, 1, (n, 3, 2)), np.full((n, 3, 1), 0.25)], axis=2)
    corners[n // 2:] = corners[: n - n // 2]                 # half are exact copies
    mesh = make_mesh_set(corners.reshape(-1, 3), np.arange(3 * n).reshape(-1, 3))
    dm = build(mesh)
    o = np.column_stack([rng.uniform(-1, 1, (2000, 2)), np.full(2000, 3.0)])
    d = np.tile([0.0, 0.0, -2.0], (2000, 1))                 # not unit length: t is in units of d
    got = trace(dm, o, d)
    assert check_against_brute_force(mesh, got, o, d, 0.0, np.inf) <= 20
    hit = got.ids >= 0
    assert hit.mean() > 0.5 and np.allclose(got.t[hit], 1.375, rtol=1e-6)
    # rays in the plane itself are parallel to every triangle: no hit
    flat = trace(dm, np.column_stack([o[:, :2], np.full(2000, 0.25)]), np.tile([1.0, 0.0, 0.0], (2000, 1)))
    assert np.all(flat.ids == -1)


def test_rays_along_the_axes_through_an_axis_aligned_grid(device, build):
    """A box's six faces tessellated into squares: flat node boxes, and rays along the axes
    (two zero direction components), some starting inside the box, some on its faces."""
    mesh = box_mesh(8)
    dm = build(mesh)
    rng = np.random.default_rng(3)
    rays_o, rays_d = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            o = rng.uniform(-0.99, 0.99, (300, 3))
            o[:150, axis] = -sign * 3.0                      # from outside, through both faces
            o[150:180, (axis + 1) % 3] = sign                # inside, in the plane of a face
            o[180:210, (axis + 2) % 3] = -sign               # (an edge of the face ahead)
            d = np.zeros((300, 3))
            d[:, axis] = sign
            rays_o.append(o)
            rays_d.append(d)
    o, d = np.concatenate(rays_o), np.concatenate(rays_d)
    got = trace(dm, o, d)
    on_edges = 6 * 60                                        # ambiguous by construction
    assert check_against_brute_force(mesh, got, o, d, 0.0, np.inf) <= on_edges + len(o) // 100
    assert np.all(got.ids >= 0)                              # a closed box: every ray hits
    axis = np.abs(d).argmax(1)
    exit_at = 1.0 - o[np.arange(len(o)), axis] * d[np.arange(len(o)), axis]
    inside = np.abs(o[np.arange(len(o)), axis]) < 1
    assert np.allclose(got.t[inside], exit_at[inside], rtol=1e-6, atol=1e-6)
    assert np.allclose(got.t[~inside], 2.0, rtol=1e-6)


def box_mesh(k):
    """The cube [-1, 1]^3, each face a k x k grid of squares cut into two triangles."""
    g = np.linspace(-1, 1, k + 1)
    u, v = np.meshgrid(g, g, indexing="ij")
    verts, tris = [], []
    for axis in range(3):
        for side in (-1.0, 1.0):
            p = np.zeros((k + 1, k + 1, 3))
            p[..., axis] = side
            p[..., (axis + 1) % 3], p[..., (axis + 2) % 3] = u, v
            base = sum(len(x) for x in verts)
            idx = np.arange((k + 1) ** 2).reshape(k + 1, k + 1) + base
            a, b, c, e = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
            tris.append(np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                                        np.stack([a, c, e], -1).reshape(-1, 3)]))
            verts.append(p.reshape(-1, 3))
    return make_mesh_set(np.concatenate(verts), np.concatenate(tris))


def sphere_mesh(k):
    """A UV sphere of radius 1: k rings, 2 k segments, with vertex normals (smooth)."""
    theta = np.linspace(0, np.pi, k + 1)
    phi = np.linspace(0, 2 * np.pi, 2 * k, endpoint=False)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    v = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    v[np.abs(v) < 1e-12] = 0.0                      # sin(pi) is 1e-16: the south pole one point
    idx = np.arange((k + 1) * 2 * k).reshape(k + 1, 2 * k)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, e = idx[1:], np.roll(idx[1:], -1, axis=1)
    tris = np.concatenate([np.stack([a, c, e], -1).reshape(-1, 3), np.stack([a, e, b], -1).reshape(-1, 3)])
    return make_mesh_set(v, tris, normals=v)        # the poles' rings give zero-area triangles


def test_no_ray_slips_through_shared_edges_and_vertices(device, build):
    """From inside a closed sphere, rays aimed exactly at every vertex and every edge's
    midpoint must all hit: a shared edge is not a gap."""
    mesh = sphere_mesh(24)
    dm = build(mesh)
    p = mesh.vertices.astype(np.float64)
    tri = mesh.triangles
    targets = np.concatenate([p, 0.5 * (p[tri[:, 0]] + p[tri[:, 1]]), 0.5 * (p[tri[:, 1]] + p[tri[:, 2]]),
                              0.5 * (p[tri[:, 2]] + p[tri[:, 0]])])
    for origin in ((0, 0, 0), (0.3, -0.2, 0.1)):
        o = np.tile(origin, (len(targets), 1))
        got = trace(dm, o, targets - o)
        assert np.all(got.ids >= 0), f"{(got.ids < 0).sum()} of {len(o)} rays leaked"
        assert np.allclose(got.t, 1.0, atol=1e-3)      # the target lies on the surface
    # and from outside, every ray at the sphere's centre hits it once in front
    rng = np.random.default_rng(0)
    o = rng.normal(size=(2000, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    got = trace(dm, o, -o)
    assert np.all(got.ids >= 0) and np.allclose(got.t, 2.0 / 3.0, atol=3e-3)


def test_shading_normals_and_material_slots_follow_the_hit_triangle(device, build):
    """Smooth triangles interpolate the vertex normals, flat ones use their plane's."""
    sphere = sphere_mesh(16)
    flat = make_mesh_set(sphere.vertices + np.float32(3), sphere.triangles, materials=np.full(len(sphere), 2))
    both = merge([sphere, flat])
    assert len(both) == 2 * len(sphere) and both.triangles.max() == 2 * len(sphere.vertices) - 1
    dm = build(both)
    rng = np.random.default_rng(2)
    dirs = rng.normal(size=(1000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    smooth = trace(dm, np.zeros((1000, 3)), dirs)
    assert np.all(smooth.ids < len(sphere)) and np.all(smooth.materials == 0)
    # on a smooth unit sphere the interpolated normal is close to the radial direction
    hit_point = dirs * smooth.t[:, None]
    assert np.all(np.einsum("ij,ij->i", smooth.normals, hit_point / np.linalg.norm(hit_point, axis=1, keepdims=True)) > 0.99)
    assert np.allclose(np.linalg.norm(smooth.normals, axis=1), 1, atol=1e-5)
    faceted = trace(dm, np.full((1000, 3), 3.0), dirs)
    assert np.all(faceted.ids >= len(sphere)) and np.all(faceted.materials == 2)
    p = both.vertices.astype(np.float64)[both.triangles[faceted.ids]]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", faceted.normals, n)), 1, atol=1e-5)


def leaf_depths(bvh):
    """Depth of every node, walked from the root over the links (independently of the
    builder's levels)."""
    depth = np.full(len(bvh.links), -1)
    depth[0], frontier = 0, np.array([0])
    while len(frontier):
        inner = frontier[bvh.links[frontier, 1] < 0]
        kids = np.concatenate([bvh.links[inner, 0], bvh.links[inner, 0] + 1])
        assert np.all(depth[kids] == -1), "a node is reached twice"
        depth[kids] = np.concatenate([depth[inner], depth[inner]]) + 1
        frontier = kids
    return depth


@pytest.mark.parametrize("make", [lambda r: soup(r, 5000), lambda r: sphere_mesh(40), lambda r: box_mesh(20),
                                  lambda r: soup(r, 2000, spread=1e-3, size=1e-4)])
def test_bvh_invariants(make):
    mesh = make(np.random.default_rng(11))
    bvh = build_bvh(mesh)
    links, lo, hi = bvh.links, bvh.nodes[0::2, :3], bvh.nodes[1::2, :3]
    depth = leaf_depths(bvh)
    assert np.all(depth >= 0), "a node no link reaches"
    assert depth.max() == bvh.depth <= MESH_STACK_SIZE
    leaf = links[:, 1] >= 0
    # the leaves partition the tree's triangles: each is referenced exactly once
    refs = np.concatenate([np.arange(f, f + c) for f, c in links[leaf]])
    assert np.array_equal(np.sort(refs), np.arange(bvh.n_triangles))
    assert np.all(links[leaf, 1] <= LEAF_SIZE) and np.all(links[leaf, 1] >= 1)
    # every triangle of area is in the tree once, the degenerate ones not at all
    p = mesh.vertices.astype(np.float64)[mesh.triangles]
    has_area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1) > 0
    assert np.array_equal(np.sort(bvh.ids), np.flatnonzero(has_area))
    # children inside their parents, triangles inside their leaves
    inner = np.flatnonzero(~leaf)
    for c in (links[inner, 0], links[inner, 0] + 1):
        assert np.all(lo[c] >= lo[inner]) and np.all(hi[c] <= hi[inner])
    tri = bvh.triangles.reshape(-1, 3, 4)[:, :, :3].astype(np.float64)
    corners = np.stack([tri[:, 0], tri[:, 0] + tri[:, 1], tri[:, 0] + tri[:, 2]], 1)
    owner = np.repeat(np.flatnonzero(leaf), links[leaf, 1])[np.argsort(refs)]
    assert np.all(p[bvh.ids] >= lo[owner][:, None]) and np.all(p[bvh.ids] <= hi[owner][:, None])
    assert np.allclose(corners, p[bvh.ids], atol=1e-6)       # v0 + e1, v0 + e2 rebuild the corners
    # and tight: a leaf's box is its triangles' (padded), an inner node's its children's (the
    # padding is monotonic, so it commutes with min and max), no larger
    c32 = mesh.vertices[mesh.triangles[bvh.ids]]             # (T, 3, 3) float32, tree order
    leaves = np.flatnonzero(leaf)
    leaves = leaves[np.argsort(links[leaves, 0])]            # in their triangles' order, for reduceat
    starts = links[leaves, 0]
    np.testing.assert_array_equal(lo[leaves], _pad(np.minimum.reduceat(c32.min(1), starts), -1.0))
    np.testing.assert_array_equal(hi[leaves], _pad(np.maximum.reduceat(c32.max(1), starts), 1.0))
    c = links[inner, 0]
    np.testing.assert_array_equal(lo[inner], np.minimum(lo[c], lo[c + 1]))
    np.testing.assert_array_equal(hi[inner], np.maximum(hi[c], hi[c + 1]))


def reachable(links):
    """Depth of every node the links reach from the root (-1 elsewhere), asserting that none
    is reached twice."""
    depth = np.full(len(links), -1)
    depth[0], frontier = 0, np.array([0])
    while len(frontier):
        inner = frontier[links[frontier, 1] < 0]
        kids = np.concatenate([links[inner, 0], links[inner, 0] + 1])
        assert np.all(kids < len(links)) and np.all(depth[kids] == -1), "a node is reached twice"
        depth[kids] = np.concatenate([depth[inner], depth[inner]]) + 1
        frontier = kids
    return depth


def check_device_tree(mesh, dm):
    """The tree build_device_mesh left on the device, read back and checked from the links
    alone: every kept triangle in exactly one leaf reached from the root, none left out that
    has an area and finite corners, no degenerate one in, leaves of 1..LEAF_SIZE, the depth
    the one stated, boxes enclosing their triangles and children and tight (a leaf's box is
    its triangles' padded as the host pads, within an ulp; an inner node's its children's)."""
    bvh = dm.download()
    links, lo, hi = bvh.links, bvh.nodes[0::2, :3], bvh.nodes[1::2, :3]
    depth = reachable(links)
    assert np.all(depth >= 0), "a node no link reaches"
    live = depth >= 0
    leaf = live & (links[:, 1] >= 0)
    inner = np.flatnonzero(live & (links[:, 1] < 0))
    assert depth.max() == dm.depth <= MESH_STACK_SIZE
    refs = np.concatenate([np.arange(f, f + c) for f, c in links[leaf]])
    assert np.array_equal(np.sort(refs), np.arange(dm.n_triangles)), "a triangle in no leaf or in two"
    assert np.all(links[leaf, 1] >= 1) and np.all(links[leaf, 1] <= LEAF_SIZE)
    p = mesh.vertices.astype(np.float64)[mesh.triangles]
    with np.errstate(invalid="ignore", over="ignore"):
        area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    kept = np.flatnonzero(np.isfinite(area) & (area > 0) & np.isfinite(p).all(axis=(1, 2)))
    ids = bvh.ids[:dm.n_triangles]
    assert np.array_equal(np.sort(ids), kept)
    np.testing.assert_array_equal(bvh.materials[:dm.n_triangles], mesh.materials[ids])
    tri = bvh.triangles.reshape(-1, 3, 4)[:dm.n_triangles, :, :3].astype(np.float64)
    assert np.allclose(np.stack([tri[:, 0], tri[:, 0] + tri[:, 1], tri[:, 0] + tri[:, 2]], 1), p[ids],
                       atol=1e-6 * (1 + np.abs(p[ids]).max()))
    for c in (links[inner, 0], links[inner, 0] + 1):
        assert np.all(lo[c] >= lo[inner]) and np.all(hi[c] <= hi[inner])
    owner = np.repeat(np.flatnonzero(leaf), links[leaf, 1])[np.argsort(refs)]
    assert np.all(p[ids] > lo[owner][:, None]) and np.all(p[ids] < hi[owner][:, None]), "a corner outside its leaf"
    c32 = mesh.vertices[mesh.triangles[ids]]
    leaves = np.flatnonzero(leaf)
    leaves = leaves[np.argsort(links[leaves, 0])]
    tight_lo = _pad(np.minimum.reduceat(c32.min(1), links[leaves, 0]), -1.0)
    tight_hi = _pad(np.maximum.reduceat(c32.max(1), links[leaves, 0]), 1.0)
    assert np.all(lo[leaves] <= np.nextafter(tight_lo, np.inf)) and np.all(lo[leaves] >= np.nextafter(tight_lo, -np.inf))
    assert np.all(hi[leaves] >= np.nextafter(tight_hi, -np.inf)) and np.all(hi[leaves] <= np.nextafter(tight_hi, np.inf))
    c = links[inner, 0]
    np.testing.assert_array_equal(lo[inner], np.minimum(lo[c], lo[c + 1]))
    np.testing.assert_array_equal(hi[inner], np.maximum(hi[c], hi[c + 1]))
    return bvh


def degenerate_sets():
    rng = np.random.default_rng(12)
    one = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    same = np.tile(one, (50, 1))                                   # 50 copies: one centre, one code
    cell = (rng.uniform(0, 1e-4, (300, 1, 3)) + rng.normal(0, 1e-5, (300, 3, 3))).reshape(-1, 3)
    cell = np.concatenate([cell, [[5, 5, 5], [6, 5, 5], [5, 6, 5]]])   # 300 in one Morton cell, one far away
    nan = soup(rng, 200).vertices.copy()
    nan[rng.choice(len(nan), 40, replace=False), rng.integers(0, 3, 40)] = np.nan
    inf = soup(rng, 100).vertices.copy()
    inf[::7, 1] = np.inf
    flat = soup(rng, 100).vertices.copy()
    flat[3::9] = flat[1::9][:len(flat[3::9])]                      # some triangles of no area
    sets = {f"{k} triangles": make_mesh_set(np.tile(one, (k, 1)) + np.arange(k).repeat(3)[:, None],
                                            np.arange(3 * k).reshape(-1, 3)) for k in (1, 2, 3, 4, 5)}
    sets.update({
        "coincident": make_mesh_set(same, np.arange(150).reshape(-1, 3)),
        "one Morton cell": make_mesh_set(cell, np.arange(len(cell)).reshape(-1, 3)),
        "NaN corners": make_mesh_set(nan, np.arange(len(nan)).reshape(-1, 3), rng.integers(0, 3, 200)),
        "infinite corners": make_mesh_set(inf, np.arange(len(inf)).reshape(-1, 3)),
        "no-area triangles": make_mesh_set(flat, np.arange(len(flat)).reshape(-1, 3)),
        "one kept of three": make_mesh_set([[0, 0, 0], [1, 0, 0], [0, 1, 0], [np.nan, 0, 0], [2, 2, 2]],
                                           [[0, 1, 2], [3, 1, 2], [4, 4, 4]]),
        "soup": soup(rng, 5000), "sphere": sphere_mesh(40), "box": box_mesh(20),
        "tiny": soup(rng, 2000, spread=1e-3, size=1e-4),
        "flat plane": make_mesh_set(np.column_stack([rng.uniform(-1, 1, (900, 2)), np.zeros(900)]),
                                    np.arange(900).reshape(-1, 3)),
    })
    return sets


DEGENERATE = degenerate_sets()


@pytest.fixture(params=["volatile reads", "atomic reads"])
def sibling_reads(request, monkeypatch):
    """Both ways mesh_build_tree reads a sibling's box: the host CPU's volatile loads, and the
    atomics it uses on a GPU (MESH_ATOMIC_READS), here too."""
    import kernels.mesh
    if request.param == "atomic reads":
        monkeypatch.setattr(kernels.mesh, "mesh_build_defines", lambda device: {"MESH_ATOMIC_READS": 1})
    return request.param


@pytest.mark.parametrize("name", list(DEGENERATE))
@pytest.mark.filterwarnings("error::RuntimeWarning")        # non-finite corners are expected input
def test_device_built_trees_are_valid_and_traced_as_brute_force(device, name, sibling_reads):
    mesh = DEGENERATE[name]
    dm = build_device_mesh(device, mesh)
    assert dm.bvh is None and dm.split == "lbvh"                    # built on the device, not by the host
    check_device_tree(mesh, dm)
    host = build_bvh(mesh)
    assert dm.n_triangles == host.n_triangles
    rng = np.random.default_rng(len(mesh))
    lo, hi = np.nanmin(np.where(np.isfinite(mesh.vertices), mesh.vertices, np.nan), 0), \
        np.nanmax(np.where(np.isfinite(mesh.vertices), mesh.vertices, np.nan), 0)
    o = rng.uniform(lo - (hi - lo), hi + (hi - lo), (600, 3))
    d = rng.uniform(lo, hi, (600, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = trace(dm, o, d)
    finite = np.isfinite(mesh.vertices[mesh.triangles]).all(axis=(1, 2))
    reference = make_mesh_set(mesh.vertices, mesh.triangles[finite], mesh.materials[finite])
    got = type(got)(got.t, got.u, got.v, np.where(got.ids >= 0, np.cumsum(finite)[np.maximum(got.ids, 0)] - 1, -1),
                    got.blocked, got.normals, got.materials)
    assert check_against_brute_force(reference, got, o, d, 0.0, np.inf) <= 30
    assert np.array_equal(got.ids >= 0, trace(DeviceMesh(device, host), o, d).ids >= 0)


def _fill_held(device, pool, byte):
    import pyopencl as cl
    for held in pool._held.values():                         # every byte of every held buffer
        for buf, _ in held:
            cl.enqueue_fill_buffer(device.queue, buf, np.uint8(byte), 0, buf.size)
    device.queue.finish()


def test_device_builds_reusing_the_pools_buffers_stay_valid(device):
    """Each build takes the device's mesh BufferPool's buffers: larger ones from a larger set
    hold stale slots, counters and orders, which must not leak into the next tree."""
    from kernels.device import buffer_pool
    pool = buffer_pool(device, "mesh")
    rng = np.random.default_rng(13)
    for n in (3000, 300, 7, 1, 3000):
        mesh = soup(rng, n, size=0.15 if n < 3000 else 0.05)
        _fill_held(device, pool, 0xA5)
        dm = build_device_mesh(device, mesh)
        check_device_tree(mesh, dm)
        o, d = random_rays(rng, 500)
        assert check_against_brute_force(mesh, trace(dm, o, d), o, d, 0.0, np.inf) <= 5


def test_a_tree_built_into_reused_buffers_holding_garbage_equals_one_built_into_new_ones(device):
    """The working buffers go back to the pool at the build's end and a tree's own when the
    last reference to it goes; the next build takes them, whatever they hold (here 0xA5 and
    0xFF in every byte), and builds the same tree, bit for bit, as into new buffers."""
    import gc

    from kernels.device import buffer_pool
    pool = buffer_pool(device, "mesh")
    rng = np.random.default_rng(21)
    mesh = merge([sphere_mesh(30), soup(rng, 2000, size=0.05)])
    pool.clear()
    fresh = build_device_mesh(device, mesh)
    working = pool.held_bytes()
    assert working > 16 * len(mesh)                          # its working buffers were given back
    fresh_arrays = fresh.download()
    tree_bytes = fresh.nbytes
    del fresh
    gc.collect()
    assert pool.held_bytes() >= working + tree_bytes          # and the tree's, once it was dropped
    for byte in (0xA5, 0xFF):
        _fill_held(device, pool, byte)
        held = {buf.int_ptr for h in pool._held.values() for buf, _ in h}
        again = build_device_mesh(device, mesh)
        assert {buf.int_ptr for buf in again.mesh_values().values()} <= held   # the tree in reused buffers
        got = again.download()
        for name in ("nodes", "links", "triangles", "normals", "materials", "ids"):
            assert np.array_equal(getattr(got, name).view(np.uint8), getattr(fresh_arrays, name).view(np.uint8)), name
        assert (got.depth, again.n_nodes) == (fresh_arrays.depth, len(fresh_arrays.links))
        del again
        gc.collect()


def test_a_tree_still_referenced_keeps_its_buffers(device):
    """A tree a render may still hold (its SceneMeshes) is not built over by the next build."""
    rng = np.random.default_rng(22)
    mesh = soup(rng, 1500, size=0.05)
    first = build_device_mesh(device, mesh)
    before = first.download()
    other = build_device_mesh(device, soup(rng, 1500, size=0.05))
    mine = {buf.int_ptr for buf in first.mesh_values().values()}
    assert not mine & {buf.int_ptr for buf in other.mesh_values().values()}
    after = first.download()
    for name in ("nodes", "links", "triangles", "normals", "materials", "ids"):
        assert np.array_equal(getattr(after, name), getattr(before, name)), name


def test_the_accelerators_rebuild_takes_the_last_trees_buffers_and_clearing_frees_them(device):
    """A changed mesh set's build writes into the buffers of the accelerator's last tree where
    nothing else holds that tree (it is dropped before the build); a dropped accelerator's
    tree goes back to the pool, which clear_buffer_pools (the add-on disabled) frees."""
    import gc

    from kernels.device import buffer_pool, clear_buffer_pools
    pool = buffer_pool(device, "mesh")
    pool.clear()
    rng = np.random.default_rng(23)
    acc = MeshAccelerator(device)
    first = acc.update(soup(rng, 1200, size=0.05))
    rows = {first.mesh_values()[k].int_ptr for k in ("mesh_triangles", "mesh_normals")}
    del first
    moved = soup(rng, 1200, size=0.05)
    second = acc.update(moved)
    assert acc.builds == 2
    assert {second.mesh_values()[k].int_ptr for k in ("mesh_triangles", "mesh_normals")} == rows
    check_device_tree(moved, second)
    o, d = random_rays(rng, 300)
    assert check_against_brute_force(moved, trace(second, o, d), o, d, 0.0, np.inf) <= 3
    held, tree = pool.held_bytes(), second.nbytes
    del second, acc
    gc.collect()
    assert pool.held_bytes() >= held + tree
    clear_buffer_pools()
    assert pool.held_bytes() == 0


def test_a_device_tree_too_deep_for_the_stack_is_the_hosts(device, monkeypatch):
    from kernels import mesh as mesh_module
    mesh = soup(np.random.default_rng(4), 1000)
    assert build_device_mesh(device, mesh).depth > 8
    monkeypatch.setattr(mesh_module, "MESH_STACK_SIZE", 8)
    dm = build_device_mesh(device, mesh)
    assert dm.bvh is not None and dm.split == "median" and dm.depth == 8


def test_a_tree_too_deep_for_the_stack_is_split_at_medians_or_refused(device):
    rng = np.random.default_rng(4)
    mesh = soup(rng, 1000)
    morton = build_bvh(mesh)
    assert morton.split == "morton" and morton.depth > 8
    median = build_bvh(mesh, max_depth=8)                   # 1000 / 4 leaves: 8 levels of halving
    assert median.split == "median" and median.depth == 8 == leaf_depths(median).max()
    o, d = random_rays(rng, 1000)
    got = trace(DeviceMesh(device, median), o, d)
    assert check_against_brute_force(mesh, got, o, d, 0.0, np.inf) <= 10
    with pytest.raises(MeshError, match="traversal stack"):
        build_bvh(mesh, max_depth=7)


def test_the_accelerator_rebuilds_only_when_the_meshes_change(device):
    rng = np.random.default_rng(6)
    mesh = soup(rng, 100)
    acc = MeshAccelerator(device)
    first = acc.update(mesh)
    same = make_mesh_set(mesh.vertices.copy(), mesh.triangles.copy(), mesh.materials.copy())
    assert acc.update(same) is first and acc.builds == 1
    moved = make_mesh_set(mesh.vertices + np.float32(0.5), mesh.triangles, mesh.materials)
    assert acc.update(moved) is not first and acc.builds == 2
    o, d = random_rays(rng, 300)
    got = trace(acc.update(moved), o, d)
    assert check_against_brute_force(moved, got, o, d, 0.0, np.inf) <= 3


def test_the_accelerator_compares_a_mesh_set_only_when_it_is_another_object(device, monkeypatch):
    """The same MeshSet object again (an export that found nothing changed) is not looked at;
    an equal copy is compared and finds the tree it has; a set that differs in any array
    (or holds a NaN) is built again."""
    from kernels import mesh as mesh_module
    compared = []
    same_content = mesh_module.MeshSet.same_content
    monkeypatch.setattr(mesh_module.MeshSet, "same_content", lambda self, other: compared.append(1) or same_content(self, other))
    rng = np.random.default_rng(7)
    mesh = make_mesh_set(rng.normal(size=(150, 3)), np.arange(150).reshape(-1, 3), rng.integers(0, 2, 50),
                         rng.normal(size=(150, 3)), rng.random(50) < 0.5)
    acc = MeshAccelerator(device)
    first = acc.update(mesh)
    assert len(compared) == 0 and acc.builds == 1              # nothing to compare with yet
    assert acc.update(mesh) is first and acc.update(mesh) is first and len(compared) == 0
    copy = make_mesh_set(mesh.vertices.copy(), mesh.triangles.copy(), mesh.materials.copy(), mesh.normals.copy(),
                         mesh.smooth.copy())
    assert acc.update(copy) is first and len(compared) == 1 and acc.builds == 1
    edits = {"materials": lambda m: m.materials.__setitem__(3, 1 - m.materials[3]),
             "smooth": lambda m: m.smooth.__setitem__(4, not m.smooth[4]),
             "normals": lambda m: m.normals.__setitem__((5, 0), m.normals[5, 0] + 1),
             "vertices": lambda m: m.vertices.__setitem__((6, 2), np.nan)}
    for name, edit in edits.items():
        other = make_mesh_set(mesh.vertices.copy(), mesh.triangles.copy(), mesh.materials.copy(), mesh.normals.copy(),
                              mesh.smooth.copy())
        edit(other)
        builds = acc.builds
        acc.update(other)
        assert acc.builds == builds + 1, name
    flat = make_mesh_set(mesh.vertices, mesh.triangles, mesh.materials)   # no normals
    builds = acc.builds
    acc.update(flat)
    assert acc.builds == builds + 1


def test_bad_mesh_input_is_named():
    with pytest.raises(MeshError, match=r"indices must lie in 0\.\.2"):
        make_mesh_set(np.zeros((3, 3)), [[0, 1, 3]])
    with pytest.raises(MeshError, match="2 material slots for 1 triangles"):
        make_mesh_set(np.zeros((3, 3)), [[0, 1, 2]], materials=[0, 1])
    with pytest.raises(MeshError, match="vertex normals"):
        make_mesh_set(np.zeros((3, 3)), [[0, 1, 2]], normals=np.zeros((2, 3)))
    with pytest.raises(MeshError, match="integers"):
        make_mesh_set(np.zeros((3, 3)), [[0.0, 1.0, 2.0]])
    with pytest.raises(MeshError, match="smooth triangles need"):
        make_mesh_set(np.zeros((3, 3)), [[0, 1, 2]], smooth=[True])
