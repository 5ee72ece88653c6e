/* The BVH build on the device (kernels/mesh.py build_device_mesh): Karras' LBVH (HPG 2012), built bottom-up.
 *
 * Built after common.cl and mesh.cl. Defines from the host (kernels/constants.py):
 * MESH_LEAF_SIZE, MESH_BUILD_GROUP. The steps, one launch each, the host between them only
 * for the bounds' last reduction, the sort of the codes (NumPy's sort of 64-bit keys: a
 * millisecond for 100k triangles, less than a device radix sort's launches would cost here)
 * and the count of the reached slots:
 *   mesh_build_prepare   per triangle its box, whether it is kept, and per work-group the
 *                        kept centres' bounds and count;
 *   mesh_build_morton    per triangle the 30-bit Morton code of its box centre (left-out
 *                        ones 0xFFFFFFFF, so that the sort puts them last);
 *   mesh_build_tree      per leaf up the tree (Apetrei's bottom-up form of Karras' hierarchy:
 *                        each node's parent from its range's common prefixes with its
 *                        neighbours, ties broken by the index), the second of two siblings to
 *                        arrive (an atomic swap per inner node) merging their boxes;
 *   mesh_build_gather    per triangle in the tree's order its rows;
 *   mesh_build_compact   the slots the links reach moved together and their boxes padded.
 *
 * The layout is the one mesh_traverse reads (mesh.cl's header): a node's two children lie at
 * adjacent slots, those of the inner node split after sorted key p at 1 + 2 p and 2 + 2 p,
 * the root at slot 0; a node whose
 * range holds at most MESH_LEAF_SIZE triangles is a leaf of them. The slots under such a leaf
 * are written but no link reaches them (2 n - 1 slots for n triangles, about a third of them
 * reached with leaves of 4) until mesh_build_compact leaves them out. */
#pragma OPENCL FP_CONTRACT OFF      /* the cross product and the centres as the host rounds them */

/* e1 x e2 with every product rounded (no fused multiply-add, which mesh.cl's mesh_cross, built
 * before the pragma, may use): of a triangle with two equal edges it is exactly 0, as on the
 * host, whose test of the area it must repeat. */
float3 mesh_build_cross(float3 a, float3 b)
{
    return (float3)(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

/* The builtins' inline forms (common.cl: minf3, maxf3, absf3, finitef; three loads for a
 * vload3) give the builtins' bits for the values the build passes: finite boxes of kept
 * triangles, and a sign of zero that differs is padded to the same face by mesh_build_pad and
 * quantised to the same Morton cell. */
float3 mesh_build_vertex(global const float *xyz, int k)
{
    return (float3)(xyz[3 * k], xyz[3 * k + 1], xyz[3 * k + 2]);
}

/* Triangle i's corners. */
void mesh_build_corners(global const float *vertices, global const int *corners, int i,
                               float3 *a, float3 *b, float3 *c)
{
    *a = mesh_build_vertex(vertices, corners[3 * i]);
    *b = mesh_build_vertex(vertices, corners[3 * i + 1]);
    *c = mesh_build_vertex(vertices, corners[3 * i + 2]);
}

/* Box faces moved out by 2^-22 of their coordinate (at least two ulp) and 1e-20, as the host's
 * mesh._pad: a ray that starts on a face and runs along it lies strictly inside the slab. */
float3 mesh_build_pad(float3 x, float outward)
{
    return x + outward * (absf3(x) * 0x1p-22f + 1e-20f);
}

/* A triangle is kept where its corners are finite and it has an area: the cross product of
 * its edges finite and not zero (the host's float64 squared area of the same float32 cross
 * product is finite and positive exactly then). Its box lo and hi, w of lo 1 where kept. */
kernel void mesh_build_prepare(global const float *vertices, global const int *corners, int n_triangles,
                               global float4 *tri_lo, global float4 *tri_hi, global float4 *partial_bounds)
{
    local float4 lo_l[MESH_BUILD_GROUP], hi_l[MESH_BUILD_GROUP];
    int i = get_global_id(0), l = get_local_id(0);
    float4 clo = (float4)(INFINITY, INFINITY, INFINITY, 0.0f);
    float4 chi = (float4)(-INFINITY, -INFINITY, -INFINITY, 0.0f);
    if (i < n_triangles) {
        float3 a, b, c;
        mesh_build_corners(vertices, corners, i, &a, &b, &c);
        float3 x = mesh_build_cross(b - a, c - a);
        int kept = finitef(x.x) && finitef(x.y) && finitef(x.z)
                   && (x.x != 0.0f || x.y != 0.0f || x.z != 0.0f)
                   && finitef(a.x) && finitef(a.y) && finitef(a.z);
        float3 lo = minf3(minf3(a, b), c), hi = maxf3(maxf3(a, b), c);
        tri_lo[i] = (float4)(lo, kept ? 1.0f : 0.0f);
        tri_hi[i] = (float4)(hi, 0.0f);
        if (kept) {
            float3 centre = 0.5f * (lo + hi);
            clo = (float4)(centre, 1.0f);
            chi = (float4)(centre, 0.0f);
        }
    }
    lo_l[l] = clo;
    hi_l[l] = chi;
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int s = MESH_BUILD_GROUP / 2; s > 0; s >>= 1) {
        if (l < s) {
            lo_l[l] = (float4)(minf3(lo_l[l].xyz, lo_l[l + s].xyz), lo_l[l].w + lo_l[l + s].w);
            hi_l[l] = (float4)(maxf3(hi_l[l].xyz, hi_l[l + s].xyz), 0.0f);
        }
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    if (l == 0) {
        partial_bounds[2 * get_group_id(0)] = lo_l[0];
        partial_bounds[2 * get_group_id(0) + 1] = hi_l[0];
    }
}

/* The 10 low bits of x moved to every third bit. */
uint mesh_build_spread(uint x)
{
    x &= 0x3FFu;
    x = (x | (x << 16)) & 0x030000FFu;
    x = (x | (x << 8)) & 0x0300F00Fu;
    x = (x | (x << 4)) & 0x030C30C3u;
    x = (x | (x << 2)) & 0x09249249u;
    return x;
}

/* Box centres quantised to 2^10 cells per axis of the kept centres' box (origin, scale:
 * 1024 / extent, 0 for an axis of no extent), as mesh.morton_codes on the host. */
kernel void mesh_build_morton(global const float4 *tri_lo, global const float4 *tri_hi, int n_triangles,
                              float4 origin, float4 scale, global uint *codes)
{
    int i = get_global_id(0);
    if (i >= n_triangles) return;
    float4 lo = tri_lo[i];
    if (lo.w == 0.0f) {
        codes[i] = 0xFFFFFFFFu;
        return;
    }
    float3 centre = 0.5f * (lo.xyz + tri_hi[i].xyz);
    /* clamped to the cells' range, then truncated: the bits of convert_int3_sat_rtz and a clamp */
    float3 x = (centre - origin.xyz) * scale.xyz;
    x = x > 0.0f ? x : 0.0f;
    int3 q = convert_int3(x < 1023.0f ? x : 1023.0f);
    codes[i] = (mesh_build_spread((uint)q.x) << 2) | (mesh_build_spread((uint)q.y) << 1)
               | mesh_build_spread((uint)q.z);
}

/* Whether the sorted keys (code, index) at i and i + 1 share a longer common prefix than
 * those at j and j + 1 (the index breaks ties between equal codes, so that every key differs
 * from the next): whether the highest set bit of the first pair's 64-bit XOR lies below the
 * second's (x < y and x < x ^ y), the comparison of Karras' prefix lengths without a clz. */
ulong mesh_build_xor(global const uint *codes, int i)
{
    return ((ulong)(codes[i] ^ codes[i + 1]) << 32) | (uint)(i ^ (i + 1));
}

int mesh_build_longer_prefix(global const uint *codes, int i, int j)
{
    ulong x = mesh_build_xor(codes, i), y = mesh_build_xor(codes, j);
    return x < y && x < (x ^ y);
}

/* The hierarchy and its boxes in one pass from the leaves up (Apetrei 2014, "Fast and simple
 * agglomerative LBVH construction": the tree of Karras' split, each node's parent found from
 * its range alone). A node of the range [l, r] is a child of the inner node whose split lies at
 * the end of its range that shares the longer prefix with its neighbour: r (it is the left
 * child) or l - 1 (the right child); inner node p's children sit at slots 1 + 2 p and 2 + 2 p,
 * the root at slot 0. Each node writes its box (unpadded, with its triangle count and height
 * as ints in w: mesh_build_compact pads the reached ones, so that the two thirds no link
 * reaches are written once, not twice) and its link at its slot, then swaps the far end of
 * its range into the parent's cell of far_ends: the first child to arrive finds -1 there and
 * stops, the second finds its sibling's end, merges its sibling's box and goes on as the
 * parent. A node of at most MESH_LEAF_SIZE triangles is a leaf of them (height 0), else an
 * inner node one higher than its higher child: the root's height is the depth; inner[p] says
 * which the node split after key p is (its children's slots are reached). */
/* A sibling's box corners and height, as its work-item stored them before its fence and swap
 * (mesh_build_tree). On a GPU (MESH_ATOMIC_READS, set by kernels/mesh.py for devices other than
 * the host's CPU) read through atomics: an atomic reaches the one copy every work-item shares,
 * where a plain, even volatile, load may be served from the reading compute unit's cache with
 * a stale box (OpenCL 1.2 promises no visibility between the work-items of one launch beyond
 * atomics). A CPU's caches are coherent: there the volatile loads see the stores, at a fraction
 * of the atomics' cost. */
void mesh_build_load_node(global float4 *box_lo, global float4 *box_hi, int slot, float3 *lo, float3 *hi, int *height)
{
#if MESH_ATOMIC_READS
    volatile global uint *l = (volatile global uint *)(box_lo + slot), *h = (volatile global uint *)(box_hi + slot);
    *lo = (float3)(as_float(atomic_or(l, 0u)), as_float(atomic_or(l + 1, 0u)), as_float(atomic_or(l + 2, 0u)));
    *hi = (float3)(as_float(atomic_or(h, 0u)), as_float(atomic_or(h + 1, 0u)), as_float(atomic_or(h + 2, 0u)));
    *height = (int)atomic_or(h + 3, 0u);
#else
    volatile global float4 *l = box_lo, *h = box_hi;
    float4 a = l[slot], b = h[slot];
    *lo = a.xyz;
    *hi = b.xyz;
    *height = as_int(b.w);
#endif
}

kernel void mesh_build_tree(global const float4 *tri_lo, global const float4 *tri_hi, global const uint *codes,
                            global const int *order, int n_leaves, global int *far_ends,
                            global float4 *box_lo, global float4 *box_hi, global int2 *links, global int *inner)
{
    int k = get_global_id(0), n = n_leaves;
    if (k >= n) return;
    int id = order[k];
    float3 lo = tri_lo[id].xyz, hi = tri_hi[id].xyz;
    int l = k, r = k, split = -1, height = 0;
    for (;;) {
        int size = r - l + 1, parent, slot;
        if (size == n) {
            parent = -1;
            slot = 0;
        } else {
            int right = r == n - 1 || (l != 0 && mesh_build_longer_prefix(codes, l - 1, r));
            parent = right ? l - 1 : r;
            slot = 1 + 2 * parent + right;
        }
        box_lo[slot] = (float4)(lo, as_float(size));
        box_hi[slot] = (float4)(hi, as_float(height));
        links[slot] = size <= MESH_LEAF_SIZE ? (int2)(l, size) : (int2)(1 + 2 * split, -1);
        if (split >= 0) inner[split] = size > MESH_LEAF_SIZE;
        if (parent < 0) return;
        mem_fence(CLK_GLOBAL_MEM_FENCE);            /* the box before the swap */
        int far = atomic_xchg(&far_ends[parent], slot & 1 ? l : r);
        if (far < 0) return;                        /* the sibling is not done: it goes on */
        mem_fence(CLK_GLOBAL_MEM_FENCE);
        float3 slo, shi;
        int sibling_height;
        mesh_build_load_node(box_lo, box_hi, slot & 1 ? slot + 1 : slot - 1, &slo, &shi, &sibling_height);
        lo = minf3(lo, slo);
        hi = maxf3(hi, shi);
        if (slot & 1) r = far; else l = far;        /* a left child's sibling holds the right end */
        split = parent;
        height = r - l + 1 <= MESH_LEAF_SIZE ? 0 : maxi(height, sibling_height) + 1;
    }
}

/* A vertex normal made unit where it is used and not zero, else the plane's. */
float3 mesh_build_unit(float3 n, float3 plane, int use)
{
    float len2 = dot3(n, n);
    return use && len2 != 0.0f ? n * rsqrt(len2) : plane;
}

/* The rows of the k-th triangle in the tree's order, order[k] in the mesh set's: (v0, e1, e2),
 * the shading normals at the corners (a smooth triangle's vertex normals normalised, a zero
 * one replaced by the plane's; else the plane's normal), the material slot and its index in
 * the set. Written in the tree's order, one after the other, read where order points: on a
 * tessellated surface, whose triangles near in the tree are near in the set, a third faster
 * than reading in the set's order and writing scattered (on a random soup, whose rows lie
 * anywhere, a third slower: a tenth of its build). */
kernel void mesh_build_gather(global const float *vertices, global const int *corners,
                              global const float *vertex_normals, global const uchar *smooth,
                              global const int *materials, global const int *order, int n_kept,
                              int has_normals, global float4 *mesh_triangles, global float4 *mesh_normals,
                              global int *mesh_materials, global int *mesh_ids)
{
    int k = get_global_id(0);
    if (k >= n_kept) return;
    int id = order[k];
    float3 a, b, c;
    mesh_build_corners(vertices, corners, id, &a, &b, &c);
    float3 e1 = b - a, e2 = c - a;
    mesh_triangles[3 * k] = (float4)(a, 0.0f);
    mesh_triangles[3 * k + 1] = (float4)(e1, 0.0f);
    mesh_triangles[3 * k + 2] = (float4)(e2, 0.0f);
    float3 x = mesh_build_cross(e1, e2);
    /* scaled to its largest component first: the squares of a huge one would overflow */
    float3 m = absf3(x);
    x /= m.x > m.y ? (m.x > m.z ? m.x : m.z) : (m.y > m.z ? m.y : m.z);
    float3 plane = x * rsqrt(dot3(x, x));
    /* loaded whether used or not, no branch (where the mesh has no normals the host passes the
     * vertices here, so that every load is in bounds) */
    int3 v = (int3)(corners[3 * id], corners[3 * id + 1], corners[3 * id + 2]);
    int use = has_normals && smooth[id];
    float3 n0 = mesh_build_unit(mesh_build_vertex(vertex_normals, v.x), plane, use);
    float3 n1 = mesh_build_unit(mesh_build_vertex(vertex_normals, v.y), plane, use);
    float3 n2 = mesh_build_unit(mesh_build_vertex(vertex_normals, v.z), plane, use);
    mesh_normals[3 * k] = (float4)(n0, 0.0f);
    mesh_normals[3 * k + 1] = (float4)(n1, 0.0f);
    mesh_normals[3 * k + 2] = (float4)(n2, 0.0f);
    mesh_materials[k] = materials[id];
    mesh_ids[k] = id;
}

/* The reached slots moved together (mesh_build_compact): the children of the inner node split
 * after key p (inner[p] set) from slots 1 + 2 p, 2 + 2 p to 1 + 2 rank[p], 2 + 2 rank[p]
 * (rank: the inner nodes' prefix count), their links to inner nodes renumbered likewise, their
 * boxes padded; the root with them. Without it two thirds of the slots (those under the
 * leaves) lay between the reached ones and the traversal of a 1M-triangle tree ran up to a
 * quarter slower. */
void mesh_build_move(global const float4 *box_lo, global const float4 *box_hi, global const int2 *links,
                            global const int *rank, int from, int to, global float4 *mesh_nodes,
                            global int2 *mesh_links)
{
    int2 link = links[from];
    if (link.y < 0) link.x = 1 + 2 * rank[(link.x - 1) >> 1];
    mesh_links[to] = link;
    mesh_nodes[2 * to] = (float4)(mesh_build_pad(box_lo[from].xyz, -1.0f), 0.0f);
    mesh_nodes[2 * to + 1] = (float4)(mesh_build_pad(box_hi[from].xyz, 1.0f), 0.0f);
}

kernel void mesh_build_compact(global const float4 *box_lo, global const float4 *box_hi, global const int2 *links,
                               global const int *inner, global const int *rank, int n_inner,
                               global float4 *mesh_nodes, global int2 *mesh_links)
{
    int p = get_global_id(0);
    if (p == 0) mesh_build_move(box_lo, box_hi, links, rank, 0, 0, mesh_nodes, mesh_links);
    if (p >= n_inner || !inner[p]) return;
    int q = rank[p];
    mesh_build_move(box_lo, box_hi, links, rank, 1 + 2 * p, 1 + 2 * q, mesh_nodes, mesh_links);
    mesh_build_move(box_lo, box_hi, links, rank, 2 + 2 * p, 2 + 2 * q, mesh_nodes, mesh_links);
}
