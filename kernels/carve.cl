/* Visual-hull carve (paper §3.1; DESIGN.md): occupancy of a voxel grid for many frames.
 *
 * A voxel stays when at least MIN_VIEWS cameras see it (its centre projects inside the
 * image, in front of the camera) and in every one of them its footprint touches the
 * silhouette: the pixel's distance to the nearest silhouette pixel is at most the
 * voxel's projected radius plus a slack (px) for strands the masks miss. A camera whose image does not contain the voxel does not
 * carve it (the paper's rig films one side). Conservative by the footprint, so thin
 * strands between voxel centres are not carved away.
 *
 * Cameras: records of CAM_STRIDE floats, projected by project_point (common.h).
 */
#if !defined(NCAM) || !defined(MIN_VIEWS)
#error "carve.cl needs -D NCAM=<cameras> -D MIN_VIEWS=<views>"
#endif

__kernel void carve_occupancy(__global const float *cams,      /* [NCAM, 24] */
                              __global const uchar *dist,      /* [F, NCAM, H, W] px, <= 255 */
                              const int W, const int H,
                              const float ox, const float oy, const float oz,
                              const float voxel, const float footprint, const float slack,
                              const int nx, const int ny, const int nz,
                              __global uchar *occ)             /* [F, nx, ny, nz] */
{
    const int z = get_global_id(0), y = get_global_id(1), xf = get_global_id(2);
    if (z >= nz || y >= ny) return;
    const int x = xf % nx, f = xf / nx;
    const float3 p = (float3)(ox + ((float)x + 0.5f) * voxel, oy + ((float)y + 0.5f) * voxel,
                              oz + ((float)z + 0.5f) * voxel);
    int views = 0;
    uchar keep = 1;
    for (int j = 0; j < NCAM && keep; ++j) {
        __global const float *c = cams + j * CAM_STRIDE;
        const float3 uvz = project_point(c, p);
        if (uvz.z <= 1e-9f) continue;
        if (uvz.x < -0.5f || uvz.x >= (float)W - 0.5f || uvz.y < -0.5f || uvz.y >= (float)H - 0.5f)
            continue;
        ++views;
        const int px = clamp((int)floor(uvz.x + 0.5f), 0, W - 1);
        const int py = clamp((int)floor(uvz.y + 0.5f), 0, H - 1);
        const float d = (float)dist[(((size_t)f * NCAM + j) * H + py) * W + px];
        if (d > footprint * c[0] / uvz.z + slack) keep = 0;
    }
    occ[(((size_t)f * nx + x) * ny + y) * nz + z] = (keep && views >= MIN_VIEWS) ? 1 : 0;
}
