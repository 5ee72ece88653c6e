/* Benchmark only (benchmarks/bench_presets.py): the tightest gather over the renderer's grid,
 * the density sum at given points, sorted by cell, with no shading, phases or sampling, to
 * compare the renderer's particle reads per second with. Built after kernels/cl/common.cl.
 * out[q] = (density, reads, reads inside the support). */
kernel void tight_gather(PARTICLE_ARGS, global const float4 *points, uint n, global float4 *out)
{
    uint q = get_global_id(0);
    if (q >= n) return;
    float3 x = points[q].xyz;
    float inv_h = SPH_Q_PER_R / support, sigma = sph_sigma(support);
    float sum = 0.0f;
    uint reads = 0u, inside = 0u;
    FOR_EACH_SUPPORT_ROW(x, start, end) {
        reads += end - start;
        for (uint i = start; i < end; ++i) {
            float4 pm = pos_mass[i];
            float3 d = pm.xyz - x;
            float r2 = dot3(d, d);
            inside += r2 < support * support;
            sum += pm.w * sph_w_scaled(sqrt(r2) * inv_h, sigma);
        }
    }
    out[q] = (float4)(sum, (float)reads, (float)inside, 0.0f);
}
