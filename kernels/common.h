/* hairocl shared OpenCL C header: vector math and sampling helpers used by every
 * stage. OpenCL C 1.2, float32, no extensions. The host prepends this file to each
 * stage's .cl source, so a program cache key covers both. */
#ifndef HAIROCL_COMMON_H
#define HAIROCL_COMMON_H

#define HAIROCL_PI 3.14159265358979323846f

/* Rows of a row-major 3x3 matrix stored as 9 floats. */
inline float3 mat3_mul(__global const float *m, float3 v)
{
    return (float3)(m[0] * v.x + m[1] * v.y + m[2] * v.z,
                    m[3] * v.x + m[4] * v.y + m[5] * v.z,
                    m[6] * v.x + m[7] * v.y + m[8] * v.z);
}

/* Wrap an angle into [0, pi): strand lines are undirected in the image. */
inline float wrap_pi(float a)
{
    a = fmod(a, HAIROCL_PI);
    if (a < 0.0f) a += HAIROCL_PI;
    if (a >= HAIROCL_PI) a -= HAIROCL_PI;
    return a;
}

/* Clamp-to-edge pixel fetch from a row-major float image of size w x h. */
inline float fetch_clamped(__global const float *img, int w, int h, int x, int y)
{
    x = clamp(x, 0, w - 1);
    y = clamp(y, 0, h - 1);
    return img[y * w + x];
}

/* Orientation pyramid: per image, levels of float4 (w cos 2theta, w sin 2theta, w, 0),
 * each level the 2x2 mean of the one below, stored one after another. level_info holds
 * per level (offset in float4s, width, height, 0). A disk of radius rho pixels is read as
 * one trilinear lookup at the level whose footprint has the disk's spread: a bilinear read
 * of 2^L-pixel box means is a box*tent of variance 4^L/4 per axis, the disk's is rho^2/4,
 * so 2^L = rho.
 */
inline float4 pyr_bilinear(__global const float4 *pyr, const int4 info, float u, float v)
{
    const int w = info.y, h = info.z;
    u = clamp(u, 0.0f, (float)(w - 1));
    v = clamp(v, 0.0f, (float)(h - 1));
    const int x0 = min((int)floor(u), w - 1), y0 = min((int)floor(v), h - 1);
    const int x1 = min(x0 + 1, w - 1), y1 = min(y0 + 1, h - 1);
    const float fx = u - (float)x0, fy = v - (float)y0;
    __global const float4 *b = pyr + info.x;
    return mix(mix(b[y0 * w + x0], b[y0 * w + x1], fx),
               mix(b[y1 * w + x0], b[y1 * w + x1], fx), fy);
}

inline float4 pyr_disk(__global const float4 *pyr, __global const int4 *level_info,
                       const int levels, const float u, const float v, const float rho)
{
    float L = log2(fmax(rho, 1.0f));
    L = clamp(L, 0.0f, (float)(levels - 1));
    const int l0 = (int)floor(L), l1 = min(l0 + 1, levels - 1);
    const float f = L - (float)l0;
    const float s0 = 1.0f / (float)(1 << l0), s1 = 1.0f / (float)(1 << l1);
    const float4 a = pyr_bilinear(pyr, level_info[l0], (u + 0.5f) * s0 - 0.5f, (v + 0.5f) * s0 - 0.5f);
    const float4 b = pyr_bilinear(pyr, level_info[l1], (u + 0.5f) * s1 - 0.5f, (v + 0.5f) * s1 - 0.5f);
    return mix(a, b, f);
}

#endif
