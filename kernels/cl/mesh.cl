/* Triangle meshes: closest-hit and any-hit traversal of the BVH that kernels/mesh.py builds.
 *
 * Built after common.cl (minf, maxf, dot3). Compile-time define set by the host
 * (kernels/constants.py): MESH_STACK_SIZE, the traversal stack's depth; the host refuses a
 * tree deeper than it (kernels/mesh.py), so the stack cannot overflow.
 *
 * Layout (docs/meshes.md): node i has bounds mesh_nodes[2i] (lo) and mesh_nodes[2i + 1] (hi)
 * and links mesh_links[i] = (first, count): count >= 0 is a leaf of the triangles
 * first .. first + count - 1, count < 0 an inner node whose children are first and first + 1.
 * Node 0 is the root; an empty mesh set is a root leaf of no triangles. Triangle j (in the
 * tree's order) is mesh_triangles[3j .. 3j + 2] = (v0, e1 = v1 - v0, e2 = v2 - v0), its
 * shading normals at the corners mesh_normals[3j .. 3j + 2], its material slot
 * mesh_materials[j] and its index in the caller's mesh set mesh_ids[j]. */
#define MESH_ARGS \
    global const float4 *mesh_nodes, global const int2 *mesh_links, \
    global const float4 *mesh_triangles, global const float4 *mesh_normals, \
    global const int *mesh_materials, global const int *mesh_ids
#define MESH_PASS mesh_nodes, mesh_links, mesh_triangles, mesh_normals, mesh_materials, mesh_ids
/* The renderer's meshes: the tree and the material table mesh_shading, MESH_SHADING_STRIDE
 * float4 per material slot (kernels/mesh.py pack_mesh_materials): (albedo rgb, alpha),
 * (emission rgb, holdout), (culls back faces 0/1, casts shadows 0/1, 0, 0). */
#define MESH_SCENE_ARGS MESH_ARGS, global const float4 *mesh_shading
#define MESH_SCENE_PASS MESH_PASS, mesh_shading

/* Barycentric slack of the triangle test: a ray through an edge shared by two triangles
 * hits both instead of slipping between them when the two tests round differently (the
 * edge's vector is v1 - v0 in one and v0 - v1 or a different corner's difference in the
 * other). Relative to the triangle's size, so the overlap is a millionth of a triangle. */
#define MESH_EDGE_SLACK 1e-6f
/* The exit distance of a box grows by this factor: the slab test's rounding (a few ulp of
 * each product, divisions of 2.5 ulp on some devices) must not cull a box whose triangle a
 * ray hits at the box's face. */
#define MESH_BOX_SLACK 1.000001f
/* A zero direction component is replaced by this much, with its sign, before its inverse is
 * taken: 1 / 0 = inf would make (face - origin) * inf NaN for an origin on a box's face. */
#define MESH_TINY_DIRECTION 1e-30f

float3 mesh_cross(float3 a, float3 b)
{
    return (float3)(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

float3 mesh_inverse_direction(float3 d)
{
    float3 s = (float3)(fabs(d.x) < MESH_TINY_DIRECTION ? copysign(MESH_TINY_DIRECTION, d.x) : d.x,
                        fabs(d.y) < MESH_TINY_DIRECTION ? copysign(MESH_TINY_DIRECTION, d.y) : d.y,
                        fabs(d.z) < MESH_TINY_DIRECTION ? copysign(MESH_TINY_DIRECTION, d.z) : d.z);
    return (float3)(1.0f / s.x, 1.0f / s.y, 1.0f / s.z);
}

/* Whether the ray o + t d, t in [t0, t1], meets node's box; *t_enter is where it enters
 * (at least t0). NaN in the ray fails every comparison: no hit, and the loop still ends. */
int mesh_box(global const float4 *mesh_nodes, int node, float3 o, float3 inv_d,
                    float t0, float t1, float *t_enter)
{
    float3 a = (mesh_nodes[2 * node].xyz - o) * inv_d;
    float3 b = (mesh_nodes[2 * node + 1].xyz - o) * inv_d;
    float tn = maxf(maxf(minf(a.x, b.x), minf(a.y, b.y)), maxf(minf(a.z, b.z), t0));
    float tf = minf(minf(maxf(a.x, b.x), maxf(a.y, b.y)), maxf(a.z, b.z));
    tf = minf(tf + fabs(tf) * (MESH_BOX_SLACK - 1.0f), t1);
    *t_enter = tn;
    return tn <= tf;
}

/* Moller-Trumbore, two-sided: 1 and (t, u, v) where the ray meets triangle j at t in
 * [t0, t1]; the hit point is v0 + u e1 + v e2. A zero determinant (the ray in the
 * triangle's plane, or a triangle of no area) is no hit. */
int mesh_triangle(global const float4 *mesh_triangles, int j, float3 o, float3 d,
                         float t0, float t1, float *t, float *u, float *v)
{
    float3 v0 = mesh_triangles[3 * j].xyz, e1 = mesh_triangles[3 * j + 1].xyz;
    float3 e2 = mesh_triangles[3 * j + 2].xyz;
    float3 p = mesh_cross(d, e2);
    float det = dot3(e1, p);
    if (det == 0.0f) return 0;
    float inv = 1.0f / det;
    float3 s = o - v0;
    float uu = dot3(s, p) * inv;
    float3 q = mesh_cross(s, e1);
    float vv = dot3(d, q) * inv;
    float tt = dot3(e2, q) * inv;
    if (!(uu >= -MESH_EDGE_SLACK && vv >= -MESH_EDGE_SLACK && uu + vv <= 1.0f + MESH_EDGE_SLACK
          && tt >= t0 && tt <= t1)) return 0;
    *t = tt; *u = uu; *v = vv;
    return 1;
}

/* The traversal both queries share: with `any` set it returns at the first hit (shadow
 * rays), else it keeps the closest. Near child first; the far child waits on the stack with
 * its entry distance and is dropped when a closer hit has been found meanwhile. Returns the
 * hit triangle's index in the tree's order, or -1. A material table `shading` (mesh_shading;
 * 0: every surface opaque, two-sided and casting shadows) applies the materials' ray
 * visibility. With `any` (a shadow ray) a surface that casts no shadow (the object's Shadow
 * ray visibility off) is passed, and one of Alpha a < 1 blocks with probability a, drawn per
 * triangle from `key`: a shadow ray's visibility then averages to the product of (1 - a) over
 * the surfaces it crosses, Cycles' transparent shadow. Without `any` (a camera ray) a
 * triangle whose material culls back faces is passed where its front (the winding's side,
 * e1 x e2) faces away from the ray's origin, as Blender's viewport with Backface Culling. */
int mesh_traverse(MESH_ARGS, global const float4 *shading, uint key, float3 o, float3 d,
                         float t0, float t1, int any, float *t_hit, float *u_hit, float *v_hit)
{
    int stack_node[MESH_STACK_SIZE];
    float stack_t[MESH_STACK_SIZE];
    int sp = 0, hit = -1, node = 0;
    float3 inv_d = mesh_inverse_direction(d);
    float t_root;
    if (!mesh_box(mesh_nodes, 0, o, inv_d, t0, t1, &t_root)) return -1;
    for (;;) {
        int2 link = mesh_links[node];
        if (link.y < 0) {
            int c = link.x;
            float ta, tb;
            int ha = mesh_box(mesh_nodes, c, o, inv_d, t0, t1, &ta);
            int hb = mesh_box(mesh_nodes, c + 1, o, inv_d, t0, t1, &tb);
            if (ha && hb) {
                int near_b = tb < ta;
                stack_node[sp] = near_b ? c : c + 1;
                stack_t[sp] = near_b ? ta : tb;
                sp++;
                node = near_b ? c + 1 : c;
                continue;
            }
            if (ha || hb) { node = ha ? c : c + 1; continue; }
        } else {
            for (int j = link.x; j < link.x + link.y; j++) {
                float t, u, v;
                if (mesh_triangle(mesh_triangles, j, o, d, t0, t1, &t, &u, &v)) {
                    if (shading != 0) {
                        int slot = MESH_SHADING_STRIDE * mesh_materials[j];
                        float4 vis = shading[slot + 2];
                        if (any) {
                            if (vis.y < 0.5f) continue;                                  /* casts no shadow */
                            float a = shading[slot].w;
                            if (a < 1.0f && rng_uniform(key, (uint)j) >= a) continue;   /* let through */
                        } else if (vis.x > 0.5f
                                   && dot3(mesh_cross(mesh_triangles[3 * j + 1].xyz, mesh_triangles[3 * j + 2].xyz), d) > 0.0f) {
                            continue;                                                    /* a culled back face */
                        }
                    }
                    hit = j; t1 = t; *t_hit = t; *u_hit = u; *v_hit = v;
                    if (any) return hit;
                }
            }
        }
        /* pop the nearest waiting node that may still hold a closer hit */
        for (;;) {
            if (sp == 0) return hit;
            sp--;
            if (stack_t[sp] <= t1) break;
        }
        node = stack_node[sp];
    }
}

/* The closest triangle the ray o + t d meets for t in [t0, t1]: its index in the tree's
 * order (for mesh_materials, mesh_normals, mesh_ids) and t with the barycentrics (u, v) of
 * the hit, or -1 where it meets none (t, u, v then unchanged). d need not be unit length. */
int mesh_closest_hit(MESH_ARGS, float3 o, float3 d, float t0, float t1,
                            float *t, float *u, float *v)
{
    return mesh_traverse(MESH_PASS, (global const float4 *)0, 0u, o, d, t0, t1, 0, t, u, v);
}

/* Whether any triangle blocks the segment o + t d, t in [t0, t1] (shadow rays). */
int mesh_occluded(MESH_ARGS, float3 o, float3 d, float t0, float t1)
{
    float t, u, v;
    return mesh_traverse(MESH_PASS, (global const float4 *)0, 0u, o, d, t0, t1, 1, &t, &u, &v) >= 0;
}

/* The closest triangle a camera ray meets, with the materials' back-face culling
 * (mesh_traverse) */
int mesh_closest_visible_hit(MESH_SCENE_ARGS, float3 o, float3 d, float t0, float t1,
                                    float *t, float *u, float *v)
{
    return mesh_traverse(MESH_PASS, mesh_shading, 0u, o, d, t0, t1, 0, t, u, v);
}

/* Whether a shadow ray is blocked: surfaces of Alpha < 1 block by chance (mesh_traverse),
 * drawn from `key`; surfaces that cast no shadow never */
int mesh_occluded_alpha(MESH_SCENE_ARGS, float3 o, float3 d, float t0, float t1, uint key)
{
    float t, u, v;
    return mesh_traverse(MESH_PASS, mesh_shading, key, o, d, t0, t1, 1, &t, &u, &v) >= 0;
}

/* The unit normal of triangle j's plane, facing the side e1 x e2 points to (the winding's
 * front). */
float3 mesh_geometric_normal(global const float4 *mesh_triangles, int j)
{
    return normalize(mesh_cross(mesh_triangles[3 * j + 1].xyz, mesh_triangles[3 * j + 2].xyz));
}

/* The shading normal at barycentrics (u, v) of triangle j: its corner normals interpolated
 * (a flat-shaded triangle has its geometric normal at every corner, so the same code serves
 * both). */
float3 mesh_shading_normal(global const float4 *mesh_normals, int j, float u, float v)
{
    float3 n = (1.0f - u - v) * mesh_normals[3 * j].xyz + u * mesh_normals[3 * j + 1].xyz
               + v * mesh_normals[3 * j + 2].xyz;
    return normalize(n);
}

float4 mesh_albedo_alpha(global const float4 *mesh_shading, int slot)
{
    return mesh_shading[MESH_SHADING_STRIDE * slot];
}

/* (emission rgb, holdout 0/1) */
float4 mesh_emission_holdout(global const float4 *mesh_shading, int slot)
{
    return mesh_shading[MESH_SHADING_STRIDE * slot + 1];
}

/* A mesh material seen by one viewer: the Principled BSDF's lobes with Cycles' conventions
 * (kernels/microfacet.py says which; its rows hold what does not depend on the lamps, the
 * layout constants.py's MESH_SHADING_STRIDE lists), read at the view cosine mu, linearly
 * between the MESH_SPECULAR_MU_NODES nodes from 0 to 1, as Cycles reads its albedo tables. */
typedef struct {
    float3 base;                  /* Base Color: the diffuse albedo and the metal's F0 */
    float metallic, alpha2, eta;  /* GGX alpha^2; eta 1: no dielectric lobe */
    float f0_exact;               /* the exact Fresnel's F0, where the dielectric's rise starts */
    float3 dielectric_f0;         /* F0 x Specular Tint */
    float3 metal_b;               /* F82-Tint's b */
    float3 metal_gain;            /* Multiscatter GGX: 1 + Fms (1 - E(mu)) / E(mu) (1 with GGX) */
    float3 dielectric_gain;
    float diffuse;                /* the diffuse's weight under the dielectric */
    float3 reflectance;           /* the share of a uniform white world's light toward the viewer */
} MeshSurface;

MeshSurface mesh_surface(global const float4 *mesh_shading, int slot, float mu)
{
    global const float4 *m = mesh_shading + MESH_SHADING_STRIDE * slot;
    MeshSurface s;
    s.base = m[0].xyz;
    s.alpha2 = m[2].z;
    s.metallic = m[2].w;
    s.eta = m[3].w;
    s.f0_exact = m[4].w;
    s.metal_b = m[5].xyz;
    s.dielectric_f0 = m[6].xyz;
    float x = clamp(mu, 0.0f, 1.0f) * (float)(MESH_SPECULAR_MU_NODES - 1);
    int k = min((int)x, MESH_SPECULAR_MU_NODES - 2);
    float f = x - (float)k;
    float4 node = mix(m[MESH_SHADING_HEAD + k], m[MESH_SHADING_HEAD + k + 1], f);  /* reflectance, diffuse */
    global const float *missing = (global const float *)(m + MESH_SHADING_HEAD + MESH_SPECULAR_MU_NODES);
    float miss = mix(missing[k], missing[k + 1], f);
    s.metal_gain = 1.0f + m[3].xyz * miss;
    s.dielectric_gain = 1.0f + m[4].xyz * miss;
    s.diffuse = node.w;
    s.reflectance = node.xyz;
    return s;
}

/* Unpolarised Fresnel reflectance of a smooth dielectric of relative index eta at incidence
 * cosine c (1 on total internal reflection) */
float mesh_fresnel_dielectric(float c, float eta)
{
    float g2 = eta * eta - 1.0f + c * c;
    if (g2 <= 0.0f) return 1.0f;
    float g = sqrt(g2);
    float a = (g - c) / (g + c), b = (c * (g + c) - 1.0f) / (c * (g - c) + 1.0f);
    return 0.5f * a * a * (1.0f + b * b);
}

/* Smith's Lambda of GGX at a direction of cosine c to the normal */
float mesh_ggx_lambda(float alpha2, float c)
{
    float c2 = fmax(c * c, 1e-30f);
    return 0.5f * (sqrt(1.0f + alpha2 * fmax(1.0f / c2 - 1.0f, 0.0f)) - 1.0f);
}

constant float mesh_lamp_nodes[MESH_LAMP_QUADRATURE] = MESH_LAMP_NODES;
constant float mesh_lamp_weights[MESH_LAMP_QUADRATURE] = MESH_LAMP_WEIGHTS;

/* GGX's distribution of slopes, P(s) = alpha^2 / (pi (alpha^2 + s^2)^2), averaged over the
 * disc of radius R centred at slope distance t from the normal, over P(t): the full disc of
 * radius R - t around the normal where t < R (its mass (R - t)^2 / (alpha^2 + (R - t)^2)) and
 * the rings from |t - R| to t + R, each with the share of its circle inside the disc,
 * integrated by Gauss-Legendre in the lobe's cumulative u = r^2 / (alpha^2 + r^2) (smooth
 * there however sharp the lobe); 1 where the disc changes D by less than about 0.2 %
 * (MESH_LAMP_NEGLIGIBLE_AREA, MESH_LAMP_FAR). */
float mesh_ggx_disc_ratio(float alpha2, float t, float R)
{
    if (R * R < MESH_LAMP_NEGLIGIBLE_AREA * alpha2 || t > MESH_LAMP_FAR * R) return 1.0f;
    float inner = fmax(R - t, 0.0f), r0 = fabs(t - R), r1 = t + R;
    float mass = inner * inner / (alpha2 + inner * inner);
    float u0 = r0 * r0 / (alpha2 + r0 * r0), u1 = r1 * r1 / (alpha2 + r1 * r1);
    float half_width = 0.5f * (u1 - u0), mid = 0.5f * (u1 + u0);
    if (half_width > 0.0f && t > 0.0f) {
        float rings = 0.0f;
        for (int k = 0; k < MESH_LAMP_QUADRATURE; ++k) {
            float u = mid + half_width * mesh_lamp_nodes[k];
            float r2 = alpha2 * u / fmax(1.0f - u, 1e-30f);
            float c = (r2 + t * t - R * R) / (2.0f * sqrt(r2) * t);
            rings += mesh_lamp_weights[k] * acos(clamp(c, -1.0f, 1.0f));
        }
        mass += half_width * rings / PI_F;
    }
    float q = alpha2 + t * t;
    return mass * q * q / (R * R * alpha2);
}

/* Radiance toward unit direction v of surface s with unit normal n lit from unit direction
 * l by irradiance e (normal incidence) at visibility `visible`: the diffuse base / pi x e cos
 * (a Lambertian plane under a sun of strength E reads albedo E / pi, as Cycles), plus the
 * GGX lobes D G2 F / (4 mu) x e (height-correlated Smith G2; F82-Tint's Fresnel of F0 = base
 * for the metal, the dielectric's rise from F0 x tint to 1), each times its multiscatter
 * gain. A lamp of angular radius `spread` (the Sun's disc, the Point's sphere) widens D, as
 * Cycles averages the lobe over the lamp's directions: they cover an ellipse of half-vector
 * angles a = spread / 2 by b = spread / (2 v.h), over which D's peak averages to
 * 1 / (pi sqrt((alpha^2 + a^2) (alpha^2 + b^2))); D is averaged over the disc whose peak
 * average is that (its radius^2 sqrt((alpha^2 + a^2) (alpha^2 + b^2)) - alpha^2: the ellipse's
 * area for a sharp lobe, its second moment for a broad one; mesh_ggx_disc_ratio). A lobe as smooth as a mirror reflects no lamp
 * (as Cycles: only sampled rays could see it). */
float3 mesh_lamp_radiance(const MeshSurface *s, float3 n, float3 v, float3 l, float3 e, float spread,
                                 float visible)
{
    float cos_l = dot(n, l);
    if (cos_l <= 0.0f) return (float3)(0.0f);
    float3 c = ((1.0f - s->metallic) * s->diffuse * (cos_l / PI_F)) * s->base;
    float mu = dot(n, v);
    if (s->alpha2 > MESH_SINGULAR_ALPHA2 && mu > 0.0f && (s->metallic > 0.0f || s->eta != 1.0f)) {
        float3 h = normalize(v + l);
        float vh = fmax(dot(v, h), 0.0f), nh = dot(n, h);
        float t = 1.0f + (s->alpha2 - 1.0f) * nh * nh;
        float lobe = s->alpha2 / (PI_F * t * t)
                     / (4.0f * mu * (1.0f + mesh_ggx_lambda(s->alpha2, mu) + mesh_ggx_lambda(s->alpha2, cos_l)));
        if (spread > 0.0f) {
            float a = 0.5f * spread, b = a / fmax(vh, 1e-6f);
            float radius = sqrt(sqrt((s->alpha2 + a * a) * (s->alpha2 + b * b)) - s->alpha2);
            lobe *= mesh_ggx_disc_ratio(s->alpha2, sqrt(fmax(1.0f - nh * nh, 0.0f)) / fmax(nh, 1e-6f), radius);
        }
        float f1 = 1.0f - vh, f2 = f1 * f1, f5 = f2 * f2 * f1;
        float3 metal = clamp(s->base + (1.0f - s->base) * f5 - s->metal_b * (vh * f5 * f1), 0.0f, 1.0f);
        c += (s->metallic * lobe) * metal * s->metal_gain;
        if (s->eta != 1.0f) {
            float rise = clamp((mesh_fresnel_dielectric(vh, s->eta) - s->f0_exact) / (1.0f - s->f0_exact), 0.0f, 1.0f);
            c += ((1.0f - s->metallic) * lobe) * mix(s->dielectric_f0, (float3)(1.0f), rise) * s->dielectric_gain;
        }
    }
    return c * e * visible;
}

/* Traces rays for the tests and the benchmark: ray i starts at origins[i].xyz, runs along
 * directions[i].xyz for t in [origins[i].w, directions[i].w]. hits[i] = (t, u, v, 0) of the
 * closest hit (t = -1 where none), ids[i] = (the hit triangle's index in the mesh set or -1,
 * whether any-hit traversal finds the segment blocked) when `occlusion` is set, else
 * (index, -1); surfaces[i] = (shading normal, material slot) at the hit. */
kernel void mesh_trace(MESH_ARGS, global const float4 *origins, global const float4 *directions,
                       int n_rays, int occlusion, global float4 *hits, global int2 *ids,
                       global float4 *surfaces)
{
    int i = get_global_id(0);
    if (i >= n_rays) return;
    float4 o = origins[i], d = directions[i];
    float t = 0.0f, u = 0.0f, v = 0.0f;
    int j = mesh_closest_hit(MESH_PASS, o.xyz, d.xyz, o.w, d.w, &t, &u, &v);
    hits[i] = (float4)(j >= 0 ? t : -1.0f, u, v, 0.0f);
    int blocked = occlusion ? mesh_occluded(MESH_PASS, o.xyz, d.xyz, o.w, d.w) : -1;
    ids[i] = (int2)(j >= 0 ? mesh_ids[j] : -1, blocked);
    surfaces[i] = j >= 0 ? (float4)(mesh_shading_normal(mesh_normals, j, u, v), (float)mesh_materials[j])
                         : (float4)(0.0f, 0.0f, 0.0f, -1.0f);
}
