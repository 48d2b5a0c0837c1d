/* The medium's grid: building it from the scene's arrays, its majorant bricks, and the
 * transmittance of shadow rays through it (Shin 2013, Algorithm 5 line 3; docs/theory.md
 * Eq. M.2). The grid's layout is described in fs_grid.h; the walker is inline in fs_walk.h
 * and what a segment holds in fs_segment.h, where their descriptions are.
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
    for (int k = 0; k < g->n_blocks && g->blocks; ++k) free(g->blocks[k].brick_active);
    free(g->blocks);
    memset(g, 0, sizeof(*g));
}

/* The scene's cells as blocks: its own, or the one block of a plain grid (in *one). */
static const FsBlockDesc *scene_blocks(const FsSceneDesc *sc, FsBlockDesc *one, int *count) {
    if (sc->n_blocks > 0) {
        *count = sc->n_blocks;
        return sc->blocks;
    }
    memset(one, 0, sizeof(*one));
    one->n[0] = sc->nx;
    one->n[1] = sc->ny;
    one->n[2] = sc->nz;
    one->sigma_t = sc->sigma_t;
    one->sigma_s = sc->sigma_s;
    one->emission = sc->emission;
    one->solid = sc->solid;
    one->gradient = sc->gradient;
    one->light_index = sc->light_index;
    *count = 1;
    return one;
}

/* Marks block b's bricks that hold anything: extinction, emission or a solid cell, in the
 * brick or, in trilinear mode, in a cell of the block next to it (whose value the
 * interpolation spreads half a cell into the brick). */
static void mark_bricks(FsGrid *g, FsBlock *b) {
    const int reach = g->interpolation == FS_INTERP_TRILINEAR ? 1 : 0;
    for (int i = 0; i < b->n[0]; ++i)
        for (int j = 0; j < b->n[1]; ++j)
            for (int k = 0; k < b->n[2]; ++k) {
                size_t v = fs_block_index(b, i, j, k);
                int active = g->sigma_t[v] > 0 || (g->solid && g->solid[v]) || (g->emits && g->emits[v]);
                if (!active) continue;
                for (int bi = (i - reach) >> FS_BRICK_LOG2; bi <= (i + reach) >> FS_BRICK_LOG2; ++bi)
                    for (int bj = (j - reach) >> FS_BRICK_LOG2; bj <= (j + reach) >> FS_BRICK_LOG2; ++bj)
                        for (int bk = (k - reach) >> FS_BRICK_LOG2; bk <= (k + reach) >> FS_BRICK_LOG2; ++bk)
                            if (bi >= 0 && bj >= 0 && bk >= 0 && bi < b->nb[0] && bj < b->nb[1] && bk < b->nb[2])
                                b->brick_active[((size_t)bi * b->nb[1] + bj) * b->nb[2] + bk] = 1;
            }
}

/* j may be nonzero in a cell of block b when it or one of its 26 neighbours in the block
 * emits (trilinear mode); own is scratch of the block's cells. */
static void spread_emits(FsGrid *g, const FsBlock *b, uint8_t *own) {
    memcpy(own, g->emits + b->base, b->n_voxels);
    for (int i = 0; i < b->n[0]; ++i)
        for (int j = 0; j < b->n[1]; ++j)
            for (int k = 0; k < b->n[2]; ++k) {
                if (!own[fs_block_index(b, i, j, k) - b->base]) continue;
                for (int x = i - 1; x <= i + 1; ++x)
                    for (int y = j - 1; y <= j + 1; ++y)
                        for (int z = k - 1; z <= k + 1; ++z)
                            if (x >= 0 && y >= 0 && z >= 0 && x < b->n[0] && y < b->n[1] && z < b->n[2])
                                g->emits[fs_block_index(b, x, y, z)] = 1;
            }
}

/* The blocks' boxes on the lattice: sizes >= 1, offsets >= 0, all within FS_MAX_LATTICE
 * cells, no two sharing a cell. 0, or -1 with err written. */
#define FS_MAX_LATTICE (1 << 28) /* cells per axis: twice that many half cells still fit an int */
static int check_blocks(const FsBlockDesc *bd, int n_blocks, int named, char *err, size_t err_len) {
    for (int k = 0; k < n_blocks; ++k)
        for (int a = 0; a < 3; ++a) {
            if (bd[k].n[a] < 1) {
                if (named) snprintf(err, err_len, "block %d: grid dimension %d is %d, must be >= 1", k, a, bd[k].n[a]);
                else snprintf(err, err_len, "grid dimension %d is %d, must be >= 1", a, bd[k].n[a]);
                return -1;
            }
            if (bd[k].offset[a] < 0 || bd[k].n[a] > FS_MAX_LATTICE || bd[k].offset[a] > FS_MAX_LATTICE - bd[k].n[a]) {
                snprintf(err, err_len, "block %d: offset %d and size %d on axis %d must be >= 0 and end within %d cells",
                         k, bd[k].offset[a], bd[k].n[a], a, FS_MAX_LATTICE);
                return -1;
            }
        }
    for (int k = 0; k < n_blocks; ++k)
        for (int m = k + 1; m < n_blocks; ++m) {
            int overlap = 1;
            for (int a = 0; a < 3; ++a)
                overlap &= bd[k].offset[a] < bd[m].offset[a] + bd[m].n[a] && bd[m].offset[a] < bd[k].offset[a] + bd[k].n[a];
            if (overlap) {
                snprintf(err, err_len, "blocks %d and %d overlap (blocks must not share cells)", k, m);
                return -1;
            }
        }
    return 0;
}

int fs_grid_build(FsGrid *g, const FsSceneDesc *sc, int interpolation, uint64_t *negative_sigma_s, char *err,
                  size_t err_len) {
    memset(g, 0, sizeof(*g));
    g->interpolation = interpolation;
    FsBlockDesc one;
    int n_blocks;
    const FsBlockDesc *bd = scene_blocks(sc, &one, &n_blocks);
    if (sc->n_blocks < 0 || (sc->n_blocks > 0 && !sc->blocks)) {
        snprintf(err, err_len, "n_blocks is %d without blocks", sc->n_blocks);
        return -1;
    }
    if (sc->n_blocks > 0 && (sc->sigma_t || sc->sigma_s || sc->emission || sc->solid || sc->gradient ||
                             sc->light_index)) {
        snprintf(err, err_len, "the cells come either as one grid or as blocks, not both");
        return -1;
    }
    if (check_blocks(bd, n_blocks, sc->n_blocks > 0, err, err_len)) return -1;
    for (int a = 0; a < 3; ++a) {
        if (!(sc->spacing[a] > 0) || !isfinite(sc->spacing[a]) || !isfinite(sc->min_corner[a])) {
            snprintf(err, err_len, "grid spacing and corner must be finite, spacing > 0");
            return -1;
        }
        g->lo[a] = sc->min_corner[a];
        g->d[a] = sc->spacing[a];
        g->inv_d[a] = 1.0 / g->d[a];
    }
    size_t n = 0;
    int any_emission = 0, any_solid = 0;
    for (int k = 0; k < n_blocks; ++k) {
        size_t cells = (size_t)bd[k].n[0] * bd[k].n[1] * bd[k].n[2];
        if (n + cells < n) { snprintf(err, err_len, "the blocks hold too many cells"); return -1; }
        n += cells;
        any_emission |= bd[k].emission != NULL;
        any_solid |= bd[k].solid != NULL;
        for (int a = 0; a < 3; ++a)
            if (bd[k].offset[a] + bd[k].n[a] > g->n[a]) g->n[a] = bd[k].offset[a] + bd[k].n[a];
    }
    if (n_blocks == 1) { /* one block is the grid: its corner the lattice's (fs_seg_cells, fs_voxel_at) */
        one = bd[0];
        for (int a = 0; a < 3; ++a) {
            g->lo[a] += one.offset[a] * g->d[a];
            g->n[a] = one.n[a];
            one.offset[a] = 0;
        }
        bd = &one;
    }
    for (int a = 0; a < 3; ++a) g->hi[a] = g->lo[a] + g->d[a] * g->n[a];
    g->n_voxels = n;
    g->n_blocks = n_blocks;
    g->blocks = (FsBlock *)calloc((size_t)n_blocks, sizeof(FsBlock));
    g->sigma_t = (float *)malloc((n ? n : 1) * sizeof(float));
    g->sigma_s = (float *)malloc((n ? n : 1) * sizeof(float));
    if (!g->blocks || !g->sigma_t || !g->sigma_s) goto oom;
    if (any_emission && !(g->emission = (float *)calloc(3 * n, sizeof(float)))) goto oom;
    if (any_emission && !(g->emits = (uint8_t *)calloc(n, 1))) goto oom;
    if (any_solid && !(g->solid = (uint8_t *)calloc(n, 1))) goto oom;
    size_t base = 0, largest = 0;
    for (int k = 0; k < n_blocks; ++k) {
        FsBlock *b = &g->blocks[k];
        const FsBlockDesc *d = &bd[k];
        for (int a = 0; a < 3; ++a) {
            b->n[a] = d->n[a];
            b->offset[a] = d->offset[a];
            b->lo[a] = g->lo[a] + d->offset[a] * g->d[a];
            b->hi[a] = b->lo[a] + g->d[a] * b->n[a];
        }
        b->base = base;
        b->n_voxels = (size_t)b->n[0] * b->n[1] * b->n[2];
        base += b->n_voxels;
        if (b->n_voxels > largest) largest = b->n_voxels;
        float *st_out = g->sigma_t + b->base, *ss_out = g->sigma_s + b->base;
        for (size_t v = 0; v < b->n_voxels; ++v) {
            float st = d->sigma_t ? d->sigma_t[v] : 0.0f;
            st = st > 0 ? st : 0.0f;
            float ss = d->sigma_s ? d->sigma_s[v] : 0.0f;
            if (ss < 0) { ss = 0; ++*negative_sigma_s; } /* FDS extinction < absorption */
            if (ss > st) ss = st; /* albedo at most 1 */
            st_out[v] = st;
            ss_out[v] = ss;
        }
        if (d->emission) {
            float *em = g->emission + 3 * b->base;
            uint8_t *emits = g->emits + b->base;
            for (size_t v = 0; v < 3 * b->n_voxels; ++v) em[v] = d->emission[v] > 0 ? d->emission[v] : 0.0f;
            for (size_t v = 0; v < b->n_voxels; ++v) emits[v] = em[3 * v] > 0 || em[3 * v + 1] > 0 || em[3 * v + 2] > 0;
        }
        if (d->solid) {
            for (size_t v = 0; v < b->n_voxels; ++v) {
                size_t gv = b->base + v;
                g->solid[gv] = d->solid[v] >= 0.5f;
                if (!g->solid[gv]) continue;
                /* Nothing in a solid: the interpolation next to it sees clear gas there, and in
                 * nearest mode the extinction marks it for the hot loops. */
                g->sigma_t[gv] = interpolation == FS_INTERP_TRILINEAR ? 0.0f : FS_SIGMA_SOLID;
                g->sigma_s[gv] = 0.0f;
                if (g->emission && interpolation == FS_INTERP_TRILINEAR)
                    g->emission[3 * gv] = g->emission[3 * gv + 1] = g->emission[3 * gv + 2] = 0.0f;
            }
        }
    }
    if (g->emits && interpolation == FS_INTERP_TRILINEAR) {
        uint8_t *own = (uint8_t *)malloc(largest ? largest : 1);
        if (!own) goto oom;
        for (int k = 0; k < n_blocks; ++k) spread_emits(g, &g->blocks[k], own);
        free(own);
    }
    g->bytes = n * (2 * sizeof(float) + (g->emission ? 3 * sizeof(float) + 1 : 0) + (g->solid ? 1 : 0)) +
               (size_t)n_blocks * sizeof(FsBlock);
    for (int k = 0; k < n_blocks; ++k) {
        FsBlock *b = &g->blocks[k];
        for (int a = 0; a < 3; ++a) b->nb[a] = (b->n[a] + FS_BRICK - 1) / FS_BRICK;
        size_t nbricks = (size_t)b->nb[0] * b->nb[1] * b->nb[2];
        if (!(b->brick_active = (uint8_t *)calloc(nbricks, 1))) goto oom;
        mark_bricks(g, b);
        for (size_t i = 0; i < nbricks; ++i) b->empty_bricks += !b->brick_active[i];
        g->empty_bricks += b->empty_bricks;
        g->total_bricks += nbricks;
        g->bytes += nbricks;
    }
    g->skip_empty = g->empty_bricks > 0 || n_blocks > 1;
    return 0;
oom:
    snprintf(err, err_len, "out of memory for %zu voxels", n);
    fs_grid_free(g);
    return -1;
}

int fs_runs_next(const FsGrid *g, FsRuns *rs) {
    while (rs->block < g->n_blocks) {
        const FsBlock *b = &g->blocks[rs->block];
        if (rs->i >= b->n[0]) {
            ++rs->block;
            rs->i = rs->j = rs->k = 0;
            continue;
        }
        if (rs->k >= b->n[2]) {
            rs->k = 0;
            if (++rs->j >= b->n[1]) rs->j = 0, ++rs->i;
            continue;
        }
        /* the row's bricks along z: skip the empty ones, then take the active ones that follow */
        const uint8_t *bricks = b->brick_active + ((size_t)(rs->i >> FS_BRICK_LOG2) * b->nb[1] + (rs->j >> FS_BRICK_LOG2)) * b->nb[2];
        if (b->empty_bricks && !bricks[rs->k >> FS_BRICK_LOG2]) {
            rs->k = ((rs->k >> FS_BRICK_LOG2) + 1) << FS_BRICK_LOG2;
            continue;
        }
        int end = b->n[2];
        if (b->empty_bricks)
            for (end = rs->k; end < b->n[2] && bricks[end >> FS_BRICK_LOG2];) end = ((end >> FS_BRICK_LOG2) + 1) << FS_BRICK_LOG2;
        if (end > b->n[2]) end = b->n[2];
        rs->run = (FsCellRun){fs_block_index(b, rs->i, rs->j, rs->k), rs->block, rs->i, rs->j, rs->k, end - rs->k};
        rs->k = end;
        return 1;
    }
    return 0;
}

void *fs_grid_gather(const FsGrid *g, const FsSceneDesc *sc, size_t field, size_t cell_bytes, int fill, int *oom) {
    FsBlockDesc one;
    int n_blocks, any = 0;
    const FsBlockDesc *bd = scene_blocks(sc, &one, &n_blocks);
    *oom = 0;
    for (int k = 0; k < n_blocks; ++k) any |= *(const void *const *)((const char *)&bd[k] + field) != NULL;
    if (!any || !g->n_voxels) return NULL;
    char *out = (char *)malloc(g->n_voxels * cell_bytes);
    if (!out) { *oom = 1; return NULL; }
    for (int k = 0; k < n_blocks; ++k) {
        const void *src = *(const void *const *)((const char *)&bd[k] + field);
        char *dst = out + g->blocks[k].base * cell_bytes;
        if (src) memcpy(dst, src, g->blocks[k].n_voxels * cell_bytes);
        else memset(dst, fill, g->blocks[k].n_voxels * cell_bytes);
    }
    return out;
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
        tau += fs_segment_tau_sh(g, &s, o, dir, s.ta, s.tb - s.ta, sh, skip);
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
        if (inside) own = fs_voxel_in_block(g, q, ijk);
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
