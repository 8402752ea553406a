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

#endif
