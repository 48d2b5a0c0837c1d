/* The medium's grid: transmittance along a ray through the voxels.
 *
 * The grid is the scene's participating medium: extinction sigma_t and scattering sigma_s
 * (1/m) and the emission source j (W/(m3 sr), RGB), dense float32 in C order [i][j][k],
 * values at cell centres (firesmoke.h). Solid voxels carry FS_SIGMA_SOLID in sigma_t.
 * References: Amanatides & Woo 1987 (3D-DDA); pbrt-v4 Section 11.4 (grid media and their
 * majorant grids); Shin 2013, Algorithm 5 (shadow-ray transmittance).
 */
#include "fs_grid.h"

/* Transmittance from o along dir over distance dist (Algorithm 5 line 3, exact for the
 * piecewise-constant grid); 0 if a solid voxel is in the way. The hot loop of every
 * shadow ray, so it is a tight 3D-DDA of its own rather than dda_next. */

/* The same, and 0 if a surface is in the way (tested after the grid, which is cheaper to
 * walk than the BVH and often already gives 0). */
double fs_transmittance(const FsRenderer *r, const double o_in[3], const double dir[3], double dist) {
    double T = fs_transmittance_grid(r, o_in, dir, dist);
    if (T > 0.0 && r->bvh && fs_bvh_occluded(r->bvh, o_in, dir, dist)) return 0.0;
    return T;
}

double fs_transmittance_grid(const FsRenderer *r, const double o_in[3], const double dir[3], double dist) {
    double o[3] = {o_in[0], o_in[1], o_in[2]};
    double t = 0.0;
    int inside = 1;
    for (int a = 0; a < 3; ++a) inside &= o[a] >= r->lo[a] && o[a] <= r->hi[a];
    if (!inside) {
        double t0, t1;
        if (!box_hit(r->lo, r->hi, o, dir, &t0, &t1) || t0 >= dist) return 1.0;
        t = t0;
    }
    double p[3] = {o[0] + t * dir[0], o[1] + t * dir[1], o[2] + t * dir[2]};
    FsWalk w;
    walk_begin(r, o, dir, p, &w);
    /* Solid voxels carry FS_SIGMA_SOLID in sigma_t (set at creation), so one load per
     * voxel serves both the optical depth and the occlusion test. */
    const float *sigma_t = r->sigma_t;
    const float fdist = (float)dist;
    float ft = (float)t, tau = 0.0f;
    for (;;) {
        const float st = sigma_t[w.idx];
        if (st >= FS_SIGMA_SOLID) return 0.0;
        int axis;
        float te = walk_exit(&w, &axis);
        if (te >= fdist) {
            if (fdist > ft) tau += st * (fdist - ft);
            break;
        }
        if (te > ft) tau += st * (te - ft);
        if (tau > 80.0f) break;
        ft = te;
        if (!walk_step(&w, axis)) break;
    }
    return tau > 80.0f ? 0.0 : (double)expf(-tau);
}


