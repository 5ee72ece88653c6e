/* Data importance p_i per grid cell (section 4.1.2, eq. 11-13), then max-dilation.
 * MAX_IMPORTANCE_BINS is a define from kernels/constants.py. */

/* 0 for an empty cell, 1 where phases mix, else the normalised entropy 2^H / N_bins of the
 * visualised attribute's histogram over the attribute's global range. */
kernel void importance_cells(uint n_cells, global const uint4 *cell_rows, global const uchar *phase,
                             global const float *attr_value, float2 attr_range, int n_bins, global float *importance)
{
    uint cell = get_global_id(0);
    if (cell >= n_cells) return;
    uint count = ROW_COUNT(cell_rows[cell]), start = ROW_START(cell_rows[cell]);
    if (count == 0) { importance[cell] = 0.0f; return; }
    uchar first = phase[start];
    for (uint i = start + 1; i < start + count; ++i)
        if (phase[i] != first) { importance[cell] = 1.0f; return; }
    float span = attr_range.y - attr_range.x;
    /* one value for every particle (no visualised attribute): one bin, entropy 0, without
     * the histogram (what it would give: exp2(0) / n_bins) */
    if (!(span > 0.0f)) { importance[cell] = clamp(1.0f / (float)n_bins, 0.0f, 1.0f); return; }
    uint hist[MAX_IMPORTANCE_BINS];
    for (int b = 0; b < n_bins; ++b) hist[b] = 0;
    float scale = n_bins / span;
    for (uint i = start; i < start + count; ++i) {
        int b = (int)((attr_value[i] - attr_range.x) * scale);
        hist[clamp(b, 0, n_bins - 1)]++;
    }
    float entropy = 0.0f;
    for (int b = 0; b < n_bins; ++b) {
        if (hist[b] == 0) continue;
        float h = (float)hist[b] / (float)count;
        entropy -= h * log2(h);
    }
    importance[cell] = clamp(exp2(entropy) / (float)n_bins, 0.0f, 1.0f);
}

/* What importance_cells, one max-dilation and importance_finish give where every particle
 * has one attribute value (importance_cells' one bin: 1 / n_bins), in one pass: 0 for an empty
 * cell, 1 on a free surface, else 1 where a cell of mixed phases lies within reach (the
 * dilation's window: CELL_MIXED_NEAR, from the grid build's neighbourhood filter over the
 * same window) and 1 / n_bins where none does. */
kernel void importance_uniform(int4 grid_dims, global const uint4 *cell_rows, global const uchar *cell_flags,
                               int n_bins, global float *importance)
{
    int cell = get_global_id(0);
    if (cell >= grid_dims.x * grid_dims.y * grid_dims.z) return;
    uchar f = cell_flags[cell];
    float p = clamp(1.0f / (float)n_bins, 0.0f, 1.0f);      /* importance_cells' expression */
    if (ROW_COUNT(cell_rows[cell]) == 0) p = 0.0f;
    else if (f & CELL_FREE_SURFACE) p = 1.0f;
    else if (!(f & CELL_ONE_PHASE) && (f & CELL_MIXED_NEAR)) p = 1.0f;
    importance[cell] = p;
}

/* One axis of the separable max-dilation over the cells within `reach` cells (the support's
 * neighbourhood); outside the grid is empty (0). One work-item per line of cells along the
 * axis (common.cl grid_line); at the nominal reach of 2 the window is five named registers
 * shifted along the line, as grid.cl box_stats does. */
kernel void importance_max_axis(int4 grid_dims, int axis, int reach, global const float *src, global float *dst)
{
    int base, stride, length;
    if (!grid_line(get_global_id(0), grid_dims, axis, &base, &stride, &length)) return;
    if (reach == 2) {                               /* cells i - 2 .. i + 2: a, b, c, d, e */
        float a = 0.0f, b = 0.0f, c = src[base];
        float d = length > 1 ? src[base + stride] : 0.0f, e = length > 2 ? src[base + 2 * stride] : 0.0f;
        for (int i = 0; i < length; ++i) {
            dst[base + i * stride] = fmax(fmax(fmax(a, b), fmax(c, d)), e);
            a = b; b = c; c = d; d = e;
            e = i + 3 < length ? src[base + (i + 3) * stride] : 0.0f;
        }
        return;
    }
    for (int i = 0; i < length; ++i) {
        float m = 0.0f;
        for (int k = max(i - reach, 0); k <= min(i + reach, length - 1); ++k) m = fmax(m, src[base + k * stride]);
        dst[base + i * stride] = m;
    }
}

/* End of one dilation step: a non-empty cell with more than half of its neighbourhood empty
 * may lie on a free surface and gets 1 (CELL_FREE_SURFACE, set by the grid build); empty
 * cells stay 0: they hold nothing to sample. */
kernel void importance_finish(uint n_cells, global const uint4 *cell_rows, global const uchar *cell_flags,
                              global float *importance)
{
    uint cell = get_global_id(0);
    if (cell >= n_cells) return;
    if (ROW_COUNT(cell_rows[cell]) == 0) importance[cell] = 0.0f;
    else if (cell_flags[cell] & CELL_FREE_SURFACE) importance[cell] = 1.0f;
}
