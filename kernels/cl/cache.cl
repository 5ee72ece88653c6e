/* The interior cache (kernels/cache.py; read by cached_sums in common.cl): the SPH sums of
 * one phase on a lattice every cache_dims.w grid cells (RenderSettings.cache_cells), where a
 * lattice cell lies in the bulk of that phase. A deliberate approximation, off unless
 * RenderSettings.interior_cache. */

/* Per lattice cell, a candidate: phase + 1 when each of its cache_dims.w^3 grid cells sees only
 * that phase within the support's reach (CELL_ONE_PHASE; all inside the grid), else 0.
 * cache_dims: lattice vertices per axis, .w the lattice's spacing in grid cells. */
kernel void cache_candidates(int4 grid_dims, global const uchar *cell_flags, int4 cache_dims, global uchar *out)
{
    int n = get_global_id(0);
    int nx = cache_dims.x - 1, ny = cache_dims.y - 1, nz = cache_dims.z - 1;
    if (n >= nx * ny * nz) return;
    int cx = n % nx, cy = (n / nx) % ny, cz = n / (nx * ny);
    int phase = -1, s = cache_dims.w;
    for (int dz = 0; dz < s; ++dz)
    for (int dy = 0; dy < s; ++dy)
    for (int dx = 0; dx < s; ++dx) {
        int4 c = (int4)(cx * s + dx, cy * s + dy, cz * s + dz, 0);
        uint f = cell_inside(c, grid_dims) ? cell_flags[cell_linear(c, grid_dims)] : 0u;
        int k = (f & CELL_ONE_PHASE) ? cell_phase_of(f) : -2;
        if (phase == -1) phase = k;
        if (k != phase || k < 0) { out[n] = 0; return; }
    }
    out[n] = (uchar)(phase + 1);
}

/* Per lattice vertex next to candidate cells of one phase k: (rho_k, A_k, V_k, k) at the
 * vertex, every particle read; (0, 0, 0, -1) next to none, or to candidates of two phases. */
kernel void cache_vertices(PARTICLE_ARGS, uint first, uint count, global float4 *out)
{
    if (get_global_id(0) >= count) return;
    int n = (int)(first + get_global_id(0));       /* launched in batches of vertices */
    if (n >= cache_dims.x * cache_dims.y * cache_dims.z) return;
    int vx = n % cache_dims.x, vy = (n / cache_dims.x) % cache_dims.y, vz = n / (cache_dims.x * cache_dims.y);
    int nx = cache_dims.x - 1, ny = cache_dims.y - 1, nz = cache_dims.z - 1;
    int k = -1;
    for (int dz = -1; dz <= 0; ++dz)
    for (int dy = -1; dy <= 0; ++dy)
    for (int dx = -1; dx <= 0; ++dx) {
        int cx = vx + dx, cy = vy + dy, cz = vz + dz;
        if (cx < 0 || cy < 0 || cz < 0 || cx >= nx || cy >= ny || cz >= nz) continue;
        int c = (int)cache_cells[(cz * ny + cy) * nx + cx] - 1;
        if (c >= 0) k = (k == -1 || k == c) ? c : -2;
    }
    if (k < 0) { out[n] = (float4)(0.0f, 0.0f, 0.0f, -1.0f); return; }
    /* shifted by the R3 sequence over n (CACHE_SHIFT_ALPHA): a lattice's density ripple is
     * sampled at all its phases, not at one */
    uint3 r = (uint3)((uint)n * CACHE_SHIFT_ALPHA_X, (uint)n * CACHE_SHIFT_ALPHA_Y, (uint)n * CACHE_SHIFT_ALPHA_Z);
    float3 shift = convert_float3(r >> 8) * (1.0f / 16777216.0f) - 0.5f;
    float3 x = grid_origin.xyz + (float3)((float)vx, (float)vy, (float)vz) * (grid_origin.w * cache_dims.w)
             + shift * grid_origin.w;
    /* each particle's phase tested: the shifted point may lie up to half a grid cell outside
     * the candidate's cells, beyond the reach (CELL_ONE_PHASE) that would make every particle
     * within its support one of phase k, so sph_sums' one-phase path would count another
     * phase's particles as k's */
    out[n] = (float4)(sph_sums_of_phase(PARTICLE_PASS, x, k), (float)k);
}

/* A candidate stays cached when each of its 8 corners holds its phase k at a density of at
 * least `bulk` x the phase's rest density (deep enough inside that the density is flat,
 * away from free surfaces); else it becomes 0 (read or sampled as usual). */
kernel void cache_confirm(int4 cache_dims, global const float4 *values, global const float *rest_density,
                          float bulk, global uchar *cells)
{
    int n = get_global_id(0);
    int nx = cache_dims.x - 1, ny = cache_dims.y - 1, nz = cache_dims.z - 1;
    if (n >= nx * ny * nz) return;
    int k = (int)cells[n] - 1;
    if (k < 0) return;
    int cx = n % nx, cy = (n / nx) % ny, cz = n / (nx * ny);
    float level = bulk * rest_density[k];
    for (int dz = 0; dz <= 1; ++dz)
    for (int dy = 0; dy <= 1; ++dy)
    for (int dx = 0; dx <= 1; ++dx) {
        float4 v = values[((cz + dz) * cache_dims.y + cy + dy) * cache_dims.x + cx + dx];
        if ((int)v.w != k || v.x < level) { cells[n] = 0; return; }
    }
}
