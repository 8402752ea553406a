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

/* Camera record (CAM_STRIDE floats): fx fy cx cy skew k1 k2 p1 p2 k3 R[9] t[3] width height. */
#define CAM_STRIDE 24

/* Pixel coordinates (OpenCV model with distortion) and camera depth of a world point;
 * depth <= 0 (and far-off pixels) for a point behind the camera. */
inline float3 project_point(__global const float *c, const float3 p)
{
    const float3 pc = (float3)(c[10] * p.x + c[11] * p.y + c[12] * p.z + c[19],
                               c[13] * p.x + c[14] * p.y + c[15] * p.z + c[20],
                               c[16] * p.x + c[17] * p.y + c[18] * p.z + c[21]);
    if (pc.z <= 1e-9f) return (float3)(-1e9f, -1e9f, pc.z);
    const float xn = pc.x / pc.z, yn = pc.y / pc.z;
    const float r2 = xn * xn + yn * yn;
    const float radial = 1.0f + r2 * (c[5] + r2 * (c[6] + r2 * c[9]));
    const float xd = xn * radial + 2.0f * c[7] * xn * yn + c[8] * (r2 + 2.0f * xn * xn);
    const float yd = yn * radial + c[7] * (r2 + 2.0f * yn * yn) + 2.0f * c[8] * xn * yn;
    return (float3)(c[0] * xd + c[4] * yd + c[2], c[1] * yd + c[3], pc.z);
}

/* J^T e_perp, J the projection's Jacobian at p (distortion included, pixels per metre),
 * e_perp = (-sin theta, cos theta) the normal of the image line through the projection of
 * p with angle theta: the gradient of the point's signed pixel distance from that line.
 * Its direction is the normal of the plane through the camera centre and the line. */
inline float3 line_plane_gradient(__global const float *c, const float3 p, const float theta)
{
    const float3 pc = (float3)(c[10] * p.x + c[11] * p.y + c[12] * p.z + c[19],
                               c[13] * p.x + c[14] * p.y + c[15] * p.z + c[20],
                               c[16] * p.x + c[17] * p.y + c[18] * p.z + c[21]);
    const float iz = 1.0f / pc.z;
    const float xn = pc.x * iz, yn = pc.y * iz;
    const float k1 = c[5], k2 = c[6], p1 = c[7], p2 = c[8], k3 = c[9];
    const float r2 = xn * xn + yn * yn;
    const float rad = 1.0f + r2 * (k1 + r2 * (k2 + r2 * k3));
    const float drad = k1 + r2 * (2.0f * k2 + 3.0f * k3 * r2);      /* d rad / d r2 */
    const float dxx = rad + 2.0f * xn * xn * drad + 2.0f * p1 * yn + 6.0f * p2 * xn;
    const float dxy = 2.0f * xn * yn * drad + 2.0f * p1 * xn + 2.0f * p2 * yn;
    const float dyx = dxy;
    const float dyy = rad + 2.0f * yn * yn * drad + 6.0f * p1 * yn + 2.0f * p2 * xn;
    /* e_perp in pixels, through A^T = [[fx, 0], [skew, fy]] and the distortion's Jacobian */
    const float ex = -sin(theta), ey = cos(theta);
    const float ax = c[0] * ex, ay = c[4] * ex + c[1] * ey;
    const float gx = dxx * ax + dyx * ay, gy = dxy * ax + dyy * ay;   /* Dd^T A^T e */
    /* d(xn, yn)/d pc = (1/z) [[1, 0, -xn], [0, 1, -yn]], then R^T */
    const float3 q = (float3)(gx * iz, gy * iz, -(gx * xn + gy * yn) * iz);
    const float3 n = (float3)(c[10] * q.x + c[13] * q.y + c[16] * q.z,
                              c[11] * q.x + c[14] * q.y + c[17] * q.z,
                              c[12] * q.x + c[15] * q.y + c[18] * q.z);
    return n;
}

/* The unit normal of the plane through the camera centre whose image is the line through
 * the projection of p with angle theta (see line_plane_gradient). */
inline float3 line_plane_normal(__global const float *c, const float3 p, const float theta)
{
    return normalize(line_plane_gradient(c, p, theta));
}

/* Eigenvalues l0 <= l1 <= l2 of a symmetric 3x3 matrix (trigonometric method) and the
 * unit eigenvector of l0 (cross products of two rows of M - l0 I, the best pair). */
inline float3 sym3_smallest(const float a00, const float a01, const float a02,
                            const float a11, const float a12, const float a22, float3 *lambda)
{
    const float p1 = a01 * a01 + a02 * a02 + a12 * a12;
    const float q = (a00 + a11 + a22) / 3.0f;
    const float p2 = (a00 - q) * (a00 - q) + (a11 - q) * (a11 - q) + (a22 - q) * (a22 - q) + 2.0f * p1;
    const float p = sqrt(p2 / 6.0f);
    float l0, l1, l2;
    if (p < 1e-30f) {
        l0 = l1 = l2 = q;
    } else {
        const float ip = 1.0f / p;
        const float b00 = (a00 - q) * ip, b11 = (a11 - q) * ip, b22 = (a22 - q) * ip;
        const float b01 = a01 * ip, b02 = a02 * ip, b12 = a12 * ip;
        const float detb = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02)
                         + b02 * (b01 * b12 - b11 * b02);
        const float r = clamp(0.5f * detb, -1.0f, 1.0f);
        const float phi = acos(r) / 3.0f;
        l2 = q + 2.0f * p * cos(phi);
        l0 = q + 2.0f * p * cos(phi + 2.0943951f);
        l1 = 3.0f * q - l0 - l2;
    }
    *lambda = (float3)(l0, l1, l2);
    const float3 r0 = (float3)(a00 - l0, a01, a02);
    const float3 r1 = (float3)(a01, a11 - l0, a12);
    const float3 r2 = (float3)(a02, a12, a22 - l0);
    const float3 c01 = cross(r0, r1), c02 = cross(r0, r2), c12 = cross(r1, r2);
    const float d01 = dot(c01, c01), d02 = dot(c02, c02), d12 = dot(c12, c12);
    float3 v = c01;
    float dm = d01;
    if (d02 > dm) { v = c02; dm = d02; }
    if (d12 > dm) { v = c12; dm = d12; }
    return dm > 0.0f ? v * rsqrt(dm) : (float3)(0.0f, 0.0f, 1.0f);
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
