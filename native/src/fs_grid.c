/* The medium's grid: building it from the scene's arrays, its majorant bricks, and the
 * transmittance of shadow rays through it (Shin 2013, Algorithm 5 line 3; docs/theory.md
 * Eq. M.2). The walker itself is inline in fs_grid.h, where its description is.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fs_internal.h"

void fs_grid_free(FsGrid *g) {
    free(g->sigma_t);
    free(g->sigma_s);
    free(g->emission);
    free(g->emits);
    free(g->solid);
    free(g->brick_active);
    memset(g, 0, sizeof(*g));
}

/* Marks the bricks that hold anything: extinction, emission or a solid cell, in the brick
 * or, in trilinear mode, in a cell next to it (whose value the interpolation spreads half a
 * cell into the brick). */
static void mark_bricks(FsGrid *g) {
    const int reach = g->interpolation == FS_INTERP_TRILINEAR ? 1 : 0;
    for (int i = 0; i < g->n[0]; ++i)
        for (int j = 0; j < g->n[1]; ++j)
            for (int k = 0; k < g->n[2]; ++k) {
                size_t v = vindex(g, i, j, k);
                int active = g->sigma_t[v] > 0 || (g->solid && g->solid[v]) || (g->emits && g->emits[v]);
                if (!active) continue;
                for (int bi = (i - reach) >> FS_BRICK_LOG2; bi <= (i + reach) >> FS_BRICK_LOG2; ++bi)
                    for (int bj = (j - reach) >> FS_BRICK_LOG2; bj <= (j + reach) >> FS_BRICK_LOG2; ++bj)
                        for (int bk = (k - reach) >> FS_BRICK_LOG2; bk <= (k + reach) >> FS_BRICK_LOG2; ++bk)
                            if (bi >= 0 && bj >= 0 && bk >= 0 && bi < g->nb[0] && bj < g->nb[1] && bk < g->nb[2])
                                g->brick_active[((size_t)bi * g->nb[1] + bj) * g->nb[2] + bk] = 1;
            }
}

int fs_grid_build(FsGrid *g, const FsSceneDesc *sc, int interpolation, uint64_t *negative_sigma_s, char *err,
                  size_t err_len) {
    memset(g, 0, sizeof(*g));
    int dims[3] = {sc->nx, sc->ny, sc->nz};
    g->interpolation = interpolation;
    for (int a = 0; a < 3; ++a) {
        if (dims[a] < 1) { snprintf(err, err_len, "grid dimension %d is %d, must be >= 1", a, dims[a]); return -1; }
        if (!(sc->spacing[a] > 0) || !isfinite(sc->spacing[a]) || !isfinite(sc->min_corner[a])) {
            snprintf(err, err_len, "grid spacing and corner must be finite, spacing > 0");
            return -1;
        }
        g->n[a] = dims[a];
        g->lo[a] = sc->min_corner[a];
        g->d[a] = sc->spacing[a];
        g->hi[a] = g->lo[a] + g->d[a] * g->n[a];
        g->inv_d[a] = 1.0 / g->d[a];
    }
    size_t n = (size_t)g->n[0] * g->n[1] * g->n[2];
    g->n_voxels = n;
    g->sigma_t = (float *)malloc(n * sizeof(float));
    g->sigma_s = (float *)malloc(n * sizeof(float));
    if (!g->sigma_t || !g->sigma_s) goto oom;
    for (size_t v = 0; v < n; ++v) {
        float st = sc->sigma_t ? sc->sigma_t[v] : 0.0f;
        st = st > 0 ? st : 0.0f;
        float ss = sc->sigma_s ? sc->sigma_s[v] : 0.0f;
        if (ss < 0) { ss = 0; ++*negative_sigma_s; } /* FDS extinction < absorption */
        if (ss > st) ss = st; /* albedo at most 1 */
        g->sigma_t[v] = st;
        g->sigma_s[v] = ss;
    }
    if (sc->emission) {
        if (!(g->emission = (float *)malloc(3 * n * sizeof(float)))) goto oom;
        for (size_t v = 0; v < 3 * n; ++v) g->emission[v] = sc->emission[v] > 0 ? sc->emission[v] : 0.0f;
        if (!(g->emits = (uint8_t *)malloc(n))) goto oom;
        for (size_t v = 0; v < n; ++v)
            g->emits[v] = g->emission[3 * v] > 0 || g->emission[3 * v + 1] > 0 || g->emission[3 * v + 2] > 0;
    }
    if (sc->solid) {
        if (!(g->solid = (uint8_t *)malloc(n))) goto oom;
        for (size_t v = 0; v < n; ++v) {
            g->solid[v] = sc->solid[v] >= 0.5f;
            if (!g->solid[v]) continue;
            /* Nothing in a solid: the interpolation next to it sees clear gas there, and in
             * nearest mode the extinction marks it for the hot loops. */
            g->sigma_t[v] = interpolation == FS_INTERP_TRILINEAR ? 0.0f : FS_SIGMA_SOLID;
            g->sigma_s[v] = 0.0f;
            if (g->emission && interpolation == FS_INTERP_TRILINEAR)
                g->emission[3 * v] = g->emission[3 * v + 1] = g->emission[3 * v + 2] = 0.0f;
        }
    }
    if (g->emits && interpolation == FS_INTERP_TRILINEAR) {
        /* j may be nonzero in a cell when it or one of its 26 neighbours emits */
        uint8_t *own = (uint8_t *)malloc(n);
        if (!own) goto oom;
        memcpy(own, g->emits, n);
        for (int i = 0; i < g->n[0]; ++i)
            for (int j = 0; j < g->n[1]; ++j)
                for (int k = 0; k < g->n[2]; ++k) {
                    if (!own[vindex(g, i, j, k)]) continue;
                    for (int a = i - 1; a <= i + 1; ++a)
                        for (int b = j - 1; b <= j + 1; ++b)
                            for (int c = k - 1; c <= k + 1; ++c)
                                if (a >= 0 && b >= 0 && c >= 0 && a < g->n[0] && b < g->n[1] && c < g->n[2])
                                    g->emits[vindex(g, a, b, c)] = 1;
                }
        free(own);
    }
    for (int a = 0; a < 3; ++a) g->nb[a] = (g->n[a] + FS_BRICK - 1) / FS_BRICK;
    size_t nbricks = (size_t)g->nb[0] * g->nb[1] * g->nb[2];
    if (!(g->brick_active = (uint8_t *)calloc(nbricks, 1))) goto oom;
    mark_bricks(g);
    for (size_t b = 0; b < nbricks; ++b) g->empty_bricks += !g->brick_active[b];
    return 0;
oom:
    snprintf(err, err_len, "out of memory for %zu voxels", n);
    fs_grid_free(g);
    return -1;
}

/* Transmittance from o along dir over distance dist through the grid (Algorithm 5 line 3,
 * Eq. M.2: exact in either interpolation); 0 if a solid cell is in the way. The hot loop of
 * every shadow ray: specialised for each case of the grid (FS_GRID_DISPATCH). */
FS_ALWAYS_INLINE double grid_transmittance_k(const FsGrid *g, const double o[3], const double dir[3], double t0,
                                             double t1, const int sh, const int skip) {
    FsWalk w;
    FsSeg s;
    fs_walk_begin(g, o, dir, t0, t1, &w);
    double tau = 0.0;
    while (fs_walk_next_k(g, o, dir, &w, &s, sh, skip)) {
        if (s.v == FS_NO_VOXEL) continue;
        if (fs_cell_solid_sh(g, s.v, sh)) return 0.0;
        tau += fs_segment_tau_sh(g, &s, o, dir, s.ta, s.tb - s.ta, sh);
        if (tau > FS_TAU_MAX) return 0.0;
    }
    return exp(-tau);
}

double fs_grid_transmittance(const FsGrid *g, const double o[3], const double dir[3], double dist) {
    double t0, t1;
    if (!box_hit(g->lo, g->hi, o, dir, &t0, &t1) || t0 >= dist) return 1.0;
    if (t1 > dist) t1 = dist;
    if (!(t1 > t0)) return 1.0;
    return FS_GRID_DISPATCH(g, grid_transmittance_k, g, o, dir, t0, t1);
}

double fs_transmittance_grid(const FsRenderer *r, const double o[3], const double dir[3], double dist) {
    return fs_grid_transmittance(&r->grid, o, dir, dist);
}

/* The same, and 0 if a surface is in the way (tested after the grid, which is cheaper to
 * walk than the BVH and often already gives 0). */
double fs_transmittance(const FsRenderer *r, const double o[3], const double dir[3], double dist) {
    double T = fs_grid_transmittance(&r->grid, o, dir, dist);
    if (T > 0.0 && r->bvh && fs_bvh_occluded(r->bvh, o, dir, dist)) return 0.0;
    return T;
}

/* The planner's visibility test: for each point, whether the segment from origin to it
 * crosses a solid cell other than the point's own (the cell the point lies in). */
void fs_grid_segments_blocked(const FsGrid *g, const double origin[3], const double *points, size_t n_points,
                              uint8_t *blocked) {
    for (size_t i = 0; i < n_points; ++i) {
        const double *q = points + 3 * i;
        double dir[3] = {q[0] - origin[0], q[1] - origin[1], q[2] - origin[2]};
        double len = sqrt(dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]);
        blocked[i] = 0;
        if (!(len > 0.0) || !g->solid) continue;
        for (int a = 0; a < 3; ++a) dir[a] /= len;
        size_t own = FS_NO_VOXEL;
        int inside = 1, ijk[3];
        for (int a = 0; a < 3; ++a) inside &= q[a] >= g->lo[a] && q[a] < g->hi[a];
        if (inside) own = voxel_at(g, q, ijk);
        double t0, t1;
        if (!box_hit(g->lo, g->hi, origin, dir, &t0, &t1) || t0 >= len) continue;
        if (t1 > len) t1 = len;
        if (!(t1 > t0)) continue;
        FsWalk w;
        FsSeg s;
        fs_walk_begin(g, origin, dir, t0, t1, &w);
        while (fs_walk_next(g, origin, dir, &w, &s))
            if (s.v != FS_NO_VOXEL && s.v != own && s.tb > s.ta && fs_cell_solid(g, s.v)) { blocked[i] = 1; break; }
    }
}

/* A grid of its own for the binding's walker queries (visibility, optical depths): the
 * given extinction (or none) and solid cells, nothing else. */
static int grid_of(FsGrid *g, int nx, int ny, int nz, const float min_corner[3], const float spacing[3],
                   const float *sigma_t, const float *solid, int interpolation, char *err, size_t err_len) {
    FsSceneDesc sc;
    memset(&sc, 0, sizeof(sc));
    sc.nx = nx;
    sc.ny = ny;
    sc.nz = nz;
    for (int a = 0; a < 3; ++a) {
        sc.min_corner[a] = min_corner[a];
        sc.spacing[a] = spacing[a];
    }
    sc.sigma_t = sigma_t;
    sc.solid = solid;
    uint64_t clamped = 0;
    return fs_grid_build(g, &sc, interpolation, &clamped, err, err_len);
}

int fs_segments_blocked(int nx, int ny, int nz, const float min_corner[3], const float spacing[3], const float *solid,
                        const float origin[3], const float *points, size_t n_points, uint8_t *blocked, char *err,
                        size_t err_len) {
    FsGrid g;
    if (grid_of(&g, nx, ny, nz, min_corner, spacing, NULL, solid, FS_INTERP_NEAREST, err, err_len)) return -1;
    double *p = (double *)malloc((n_points ? n_points : 1) * 3 * sizeof(double));
    if (!p) {
        snprintf(err, err_len, "out of memory for %zu points", n_points);
        fs_grid_free(&g);
        return -1;
    }
    for (size_t i = 0; i < 3 * n_points; ++i) p[i] = points[i];
    double o[3] = {origin[0], origin[1], origin[2]};
    fs_grid_segments_blocked(&g, o, p, n_points, blocked);
    free(p);
    fs_grid_free(&g);
    return 0;
}

int fs_optical_depths(int nx, int ny, int nz, const float min_corner[3], const float spacing[3], const float *sigma_t,
                      const float *solid, int interpolation, const float *rays, size_t n_rays, double *tau, char *err,
                      size_t err_len) {
    FsGrid g;
    if (grid_of(&g, nx, ny, nz, min_corner, spacing, sigma_t, solid, interpolation, err, err_len)) return -1;
    for (size_t i = 0; i < n_rays; ++i) {
        const float *r = rays + 6 * i;
        double o[3] = {r[0], r[1], r[2]}, d[3] = {r[3], r[4], r[5]}, t0, t1;
        tau[i] = 0.0;
        if (!box_hit(g.lo, g.hi, o, d, &t0, &t1) || !(t1 > t0)) continue;
        FsWalk w;
        FsSeg s;
        fs_walk_begin(&g, o, d, t0, t1, &w);
        while (fs_walk_next(&g, o, d, &w, &s)) {
            if (s.v == FS_NO_VOXEL) continue;
            if (fs_cell_solid(&g, s.v)) { tau[i] = INFINITY; break; }
            tau[i] += fs_segment_tau(&g, &s, o, d, s.ta, s.tb - s.ta);
        }
    }
    fs_grid_free(&g);
    return 0;
}
