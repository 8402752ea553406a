/* Temporally consistent growth (paper §3.2-3.3, ALGORITHM.md). This file holds the
 * observed 3D orientation o at hair tips (Eq. 1-2); the joint Levenberg-Marquardt
 * segment step joins it here.
 *
 * For a tip P in frame k: the cameras that see P are the visibility bits of its nearest
 * hull-surface voxel; each reads the confidence-weighted doubled-angle average of its
 * orientation map over the disk that the sphere of radius |PP'| = |ld(P)| (at least one
 * pixel) projects to (one pyramid lookup). Its line and the camera centre span a plane
 * with normal n_j; the weight is the mean confidence times the coherence, which is the
 * length of the averaged doubled-angle vector. o is the eigenvector of
 * M = sum_j w_j n_j n_j^T with the smallest eigenvalue, empty with fewer than two cameras
 * or when (l1 - l0) / tr M < DEGENERACY; its sign agrees with the previous direction.
 */
#if !defined(NCAM) || !defined(VIS_T) || !defined(DEGENERACY) || !defined(LEVELS)
#error "grow.cl needs -D NCAM, VIS_T, DEGENERACY, LEVELS"
#endif

typedef struct {
    float ox, oy, oz, voxel;
    int nx, ny, nz, pad;
} grid_t;

inline size_t voxel_index(const grid_t g, const int f, int x, int y, int z)
{
    x = clamp(x, 0, g.nx - 1);
    y = clamp(y, 0, g.ny - 1);
    z = clamp(z, 0, g.nz - 1);
    return (((size_t)f * g.nx + x) * g.ny + y) * g.nz + z;
}

/* Trilinear ld (stored as half) at p, continued past the grid by the distance to it. */
inline float ld_at(__global const half *ld, const grid_t g, const int f, const float3 p)
{
    const float3 c = (p - (float3)(g.ox, g.oy, g.oz)) / g.voxel - 0.5f;
    const float3 cc = clamp(c, (float3)(0.0f), (float3)(g.nx - 1, g.ny - 1, g.nz - 1));
    const float3 fl = floor(cc);
    const int x = (int)fl.x, y = (int)fl.y, z = (int)fl.z;
    const float3 t = cc - fl;
    float v = 0.0f;
    for (int dx = 0; dx < 2; ++dx)
        for (int dy = 0; dy < 2; ++dy)
            for (int dz = 0; dz < 2; ++dz) {
                const float w = (dx ? t.x : 1.0f - t.x) * (dy ? t.y : 1.0f - t.y)
                              * (dz ? t.z : 1.0f - t.z);
                v += w * vload_half(voxel_index(g, f, x + dx, y + dy, z + dz), ld);
            }
    return v - length(c - cc) * g.voxel;
}

__kernel void grow_observe(__global const float4 *points,   /* [N] tips (xyz) */
                           __global const float4 *previous, /* [N] previous directions */
                           __global const int *frames,      /* [N] frame of each tip */
                           const int n,
                           __global const float *cams,      /* [NCAM, CAM_STRIDE] */
                           __global const VIS_T *vis,       /* [F, nx, ny, nz] */
                           __global const half *ld,         /* [F, nx, ny, nz] */
                           const grid_t g,
                           __global const float4 *pyr,      /* all pyramids, float4 cells */
                           __global const int4 *levels,     /* [F * NCAM, LEVELS] */
                           __global float4 *out)            /* [N] (o, cameras used) */
{
    const int i = get_global_id(0);
    if (i >= n) return;
    const float3 P = points[i].xyz;
    const int f = frames[i];
    const float3 c = (P - (float3)(g.ox, g.oy, g.oz)) / g.voxel - 0.5f;
    const VIS_T bits = vis[voxel_index(g, f, (int)floor(c.x + 0.5f), (int)floor(c.y + 0.5f),
                                       (int)floor(c.z + 0.5f))];
    const float rho = fabs(ld_at(ld, g, f, P));
    float m00 = 0.0f, m01 = 0.0f, m02 = 0.0f, m11 = 0.0f, m12 = 0.0f, m22 = 0.0f;
    int used = 0;
    for (int j = 0; j < NCAM; ++j) {
        if (!((bits >> j) & 1)) continue;
        __global const float *cam = cams + j * CAM_STRIDE;
        const float3 uvz = project_point(cam, P);
        if (uvz.z <= 1e-9f || uvz.x < -0.5f || uvz.y < -0.5f ||
            uvz.x >= cam[22] - 0.5f || uvz.y >= cam[23] - 0.5f) continue;
        const float rpx = fmax(rho * cam[0] / uvz.z, 1.0f);
        const float4 a = pyr_disk(pyr, levels + (f * NCAM + j) * LEVELS, LEVELS,
                                  uvz.x, uvz.y, rpx);
        const float w = length(a.xy);          /* mean confidence x coherence */
        if (!(w > 0.0f)) continue;
        const float theta = 0.5f * atan2(a.y, a.x);
        const float3 nj = line_plane_normal(cam, P, theta);
        m00 += w * nj.x * nj.x; m01 += w * nj.x * nj.y; m02 += w * nj.x * nj.z;
        m11 += w * nj.y * nj.y; m12 += w * nj.y * nj.z; m22 += w * nj.z * nj.z;
        ++used;
    }
    float4 result = (float4)(0.0f);
    const float tr = m00 + m11 + m22;
    if (used >= 2 && tr > 0.0f) {
        const float s = 1.0f / tr;  /* scale-free: the eigen-solve works on M / tr M */
        float3 lam;
        float3 o = sym3_smallest(m00 * s, m01 * s, m02 * s, m11 * s, m12 * s, m22 * s, &lam);
        if (lam.y - lam.x >= (float)DEGENERACY) {
            if (dot(o, previous[i].xyz) < 0.0f) o = -o;
            result = (float4)(o, (float)used);
        }
    }
    out[i] = result;
}
