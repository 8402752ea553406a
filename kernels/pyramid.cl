/* The orientation pyramid of one image (see common.h): seed level 0 from the maps,
 * then each level as the 2x2 mean of the one below; and a lookup kernel that reads
 * disk averages, as the growth stage will. */

__kernel void pyramid_seed(__global const float *theta, __global const float *confidence,
                           const int n, __global float4 *level0)
{
    const int i = get_global_id(0);
    if (i >= n) return;
    const float w = confidence[i], a = 2.0f * theta[i];
    level0[i] = (float4)(w * cos(a), w * sin(a), w, 0.0f);
}

__kernel void pyramid_reduce(__global float4 *pyr, const int src_off, const int sw,
                             const int sh, const int dst_off, const int dw, const int dh)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= dw || y >= dh) return;
    /* cells past an odd edge repeat the edge, so every mean is over four cells */
    const int x0 = min(2 * x, sw - 1), x1 = min(2 * x + 1, sw - 1);
    const int y0 = min(2 * y, sh - 1), y1 = min(2 * y + 1, sh - 1);
    __global const float4 *src = pyr + src_off;
    pyr[dst_off + y * dw + x] = 0.25f * (src[y0 * sw + x0] + src[y0 * sw + x1]
                                       + src[y1 * sw + x0] + src[y1 * sw + x1]);
}

__kernel void pyramid_lookup(__global const float4 *pyr, __global const int4 *level_info,
                             const int levels, __global const float4 *queries, /* u, v, rho */
                             const int n, __global float4 *out)
{
    const int i = get_global_id(0);
    if (i >= n) return;
    const float4 q = queries[i];
    out[i] = pyr_disk(pyr, level_info, levels, q.x, q.y, q.z);
}
