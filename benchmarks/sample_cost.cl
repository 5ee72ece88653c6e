/* Benchmark only (benchmarks/bench_presets.py, SampleCost): what one Reference sample costs,
 * part by part, at given points (the Reference's own sample points, sorted by cell). Built after
 * kernels/cl/common.cl, kernels/cl/render.cl and benchmarks/tight_gather.cl with the renderer's
 * defines, so the loops are the renderer's own:
 *   visit_rows        the cell visits alone: every row of cells around x that meets the support
 *                     (FOR_EACH_SUPPORT_ROW, row_block's two row-index reads), no particle read;
 *   tight_gather      the visits and the reads (the density sum, tight_gather.cl);
 *   reference_sample  the renderer's whole primary sample, every particle read (volume_sample:
 *                     the cell's flags, the per-phase sums, dominant phase, material, colour);
 *   interface_point   one point of the interface search (find_interface's pass: the per-phase
 *                     sums and the density gradients of two phases, sph_sums_gradients).
 * out[q] = (a value that depends on the work, rows visited, rows holding particles, 0). */
kernel void visit_rows(PARTICLE_ARGS, global const float4 *points, uint n, global float4 *out)
{
    uint q = get_global_id(0);
    if (q >= n) return;
    float3 x = points[q].xyz;
    uint rows = 0u, spans = 0u;
    FOR_EACH_SUPPORT_ROW(x, start, end) {
        rows += 1u;
        spans += end - start;
    }
    out[q] = (float4)((float)spans, (float)rows, 0.0f, 0.0f);
}

kernel void reference_sample(PARTICLE_ARGS, global const float4 *materials, global const float4 *tf,
                             global const float4 *points, uint n, global float4 *out)
{
    uint q = get_global_id(0);
    if (q >= n) return;
    Sampler smp = sampler_full();
    smp.density_only = density_only_phases(materials);     /* as render_pass's */
    VolumeSample s = volume_sample(PARTICLE_PASS, materials, tf, &smp, points[q].xyz);
    out[q] = (float4)(s.sigma + s.q.x + s.q.y + s.q.z, (float)smp.accesses, (float)s.phase, 0.0f);
}

kernel void interface_point(PARTICLE_ARGS, global const float4 *points, uint n, global float4 *out)
{
    uint q = get_global_id(0);
    if (q >= n) return;
    float rho[MAX_PHASES], attr[MAX_PHASES], vol[MAX_PHASES];
    float3 ga, gb;
    uint reads = 0u;
    /* the attributes unread, as find_interface's where no transfer function applies */
    sph_sums_gradients(PARTICLE_PASS, points[q].xyz, 0, -1, rho, attr, vol, &ga, &gb, &reads);
    out[q] = (float4)(rho[0] + ga.x + ga.y + ga.z, (float)reads, 0.0f, 0.0f);
}
