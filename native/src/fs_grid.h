/* The medium's grid and its one walker.
 *
 * FsGrid is the scene's participating medium: extinction sigma_t and scattering sigma_s
 * (1/m), the emission source j (W/(m3 sr), RGB interleaved) and the solid flags, float32,
 * one value per cell, at the cell's centre. Its cells are held as blocks (FsBlock): dense
 * boxes of one lattice (the grid's corner lo and spacing d; a block's cell (0, 0, 0) is
 * the lattice's cell `offset`), disjoint, each in C order [i][j][k] (x slowest), stored one
 * block after the other: cell (i, j, k) of block b has the storage index b->base + (i n_y
 * + j) n_z + k, and every per-cell array of the core (the medium here, the lights' and the
 * caches' tables) is indexed by it. An ordinary grid is one block at offset 0, whose
 * storage index is the C-order index of before; a case whose fires stand far apart (FDS
 * meshes in groups, fds.grid.lattice_blocks) is one block per group, and the space
 * between them costs nothing.
 *
 * Why blocks and not a table of bricks: a brick table (a pool of 8^3 bricks behind an
 * index per brick) would put an indirection into every step of the walker and into every
 * one of trilinear interpolation's eight lookups, on dense cases too (or two layouts, one
 * for each); blocks keep the walker's inner loop, its strides and the interpolation exactly
 * those of the dense grid, so dense images keep their bits and speed (the hot loops are
 * specialised for one block without empty bricks, g->skip_empty 0, where no block
 * transition is compiled in and the grid's own corner and sizes are read), and a ray pays
 * for the blocks only where it passes from one block to the next. What they do not save is
 * empty space inside a block (the box of a group of touching meshes; the library crops
 * each block to its smoke and fire first, scene.scene_from_sparse), and a ray finds its
 * blocks by testing every block's box (fine for the tens of groups of a study; thousands
 * would want a tree over them).
 *
 * Each block is a grid of its own: interpolation, the cache's slopes and the brick table
 * stop at its faces (what a block gives is what it gives rendered alone); lattice cells
 * (ijk counted from the grid's corner) name cells across blocks, for the neighbourhoods of
 * the fire lights (fs_cell_index, fs_cell_coords, voxel_at).
 *
 * Between the centres the medium is either
 *   FS_INTERP_NEAREST    piecewise constant, the value of the cell (FDS's own cells), or
 *   FS_INTERP_TRILINEAR  the trilinear interpolation of the eight nearest centres, clamped
 *                        to the edge values beyond the outer centres (as PBRT's grid medium,
 *                        Mitsuba's gridvolume and Cycles); solid cells stay whole cells.
 *
 * The walker (FsWalk, fs_walk_begin / fs_walk_next) turns a ray into segments over which
 * the medium is known in closed form, as pbrt-v4's majorant iterators hand out segments
 * with a bound (Section 11.4): an 8^3 brick with nothing in it is one segment of majorant 0
 * (empty space skipped hierarchically, bricks then cells), every other cell one segment
 * whose sigma_t is its bound and its value at once in nearest mode. In trilinear mode the
 * cells walked are half cells (the cells and the interpolation cells between the centres
 * cut each other there), so over every segment the field is one trilinear polynomial:
 * cubic along the ray, its optical depth integrated exactly by Simpson's rule (Eq. M.2 of
 * docs/theory.md). The estimators therefore need no null collisions: transmittance and
 * free flight are exact in both modes (a majorant, the largest of a segment's eight
 * centres, would only be needed for delta tracking). Camera rays, shadow rays, the
 * reference estimator's free flight and the planner's visibility test all use this walker.
 * With several blocks it walks them in the order the ray enters them, and the space
 * before and between them is one segment without a cell each (as an empty brick), so the
 * segments still cover the ray from its start to the last block.
 * 3D-DDA after Amanatides & Woo (1987); the boundary guard (start a hair inside, end a hair
 * short, never step backwards) after NanoVDB's HDDA.
 */
#ifndef FS_GRID_H
#define FS_GRID_H

#include <float.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "firesmoke.h"

/* The walker's step is inlined into every loop that walks (left to the compiler, it is
 * split and half called, which sends the walker's state through memory: 1.5x slower). */
#if defined(_MSC_VER)
#define FS_ALWAYS_INLINE static __forceinline
#define FS_NOINLINE static __declspec(noinline)
#elif defined(__GNUC__)
#define FS_ALWAYS_INLINE static inline __attribute__((always_inline))
#define FS_NOINLINE static __attribute__((noinline, unused))
#else
#define FS_ALWAYS_INLINE static inline
#define FS_NOINLINE static
#endif

#define FS_BRICK_LOG2 3
#define FS_BRICK (1 << FS_BRICK_LOG2)
/* BIASED: the one optical-depth cut-off. A ray (camera, shadow or path segment) stops once
 * its optical depth passes 16.118, a transmittance of 1e-7: what lies behind adds at most
 * 1e-7 of the light that reached the same point unattenuated. */
#define FS_TAU_MAX 16.118
#define FS_T_MIN 1e-7 /* exp(-FS_TAU_MAX): the same cut-off on a transmittance */
#define FS_SIGMA_SOLID 1e30f /* extinction stored in solid cells (nearest mode) */
#define FS_NO_VOXEL ((size_t)-1)

/* One dense box of the grid's cells (see the top of this file). */
typedef struct FsBlock {
    int n[3];              /* cells per axis */
    int offset[3];         /* its cell (0, 0, 0) is the lattice's cell offset */
    size_t base, n_voxels; /* storage index of its cell (0, 0, 0), and its cells */
    double lo[3], hi[3];   /* its box (m): the grid's lo + offset d, and lo + n d */
    int nb[3];             /* bricks per axis */
    uint8_t *brick_active; /* 1 where the brick (trilinear: or a cell next to it) holds anything */
    uint64_t empty_bricks;
    int ni[3];             /* the renderer's importance cells over the block (fs_lights.c), per axis */
    size_t imp_base;       /* and the number of its first one */
} FsBlock;

typedef struct FsGrid {
    int n[3];            /* lattice cells per axis: the box from lo to the far corner of every block */
    size_t n_voxels;     /* cells stored: the blocks' */
    double lo[3], d[3], hi[3], inv_d[3]; /* the lattice's corner, spacing, the box's far corner (m) */
    int interpolation;                   /* FS_INTERP_* */
    float *sigma_t, *sigma_s, *emission; /* per stored cell; emission may be NULL */
    uint8_t *emits; /* 1 where j may be nonzero in the cell (trilinear: a neighbour emits): one byte to test */
    uint8_t *solid; /* 1 in solid cells, or NULL */
    int n_blocks;
    FsBlock *blocks;
    uint64_t empty_bricks, total_bricks; /* over all blocks */
    int skip_empty;                      /* a walk may meet empty space: empty bricks, or the gaps between blocks */
    uint64_t bytes;                      /* what the grid holds (its arrays and brick tables) */
} FsGrid;

/* One segment of a ray: ray parameters [ta, tb] (m along a unit direction), the cell (or
 * FS_NO_VOXEL for empty space, where nothing is), its block, and the walk cell in the
 * block (in trilinear mode the half cell, which names the interpolation cell:
 * fs_seg_trilinear). */
typedef struct {
    double ta, tb;
    size_t v;
    int c[3];
    const FsBlock *b;
} FsSeg;

/* Storage index of block b's cell (i, j, k). */
static inline size_t fs_block_index(const FsBlock *b, int i, int j, int k) {
    return b->base + ((size_t)i * (size_t)b->n[1] + (size_t)j) * (size_t)b->n[2] + (size_t)k;
}

/* The block holding lattice cell ijk, or NULL. */
static inline const FsBlock *fs_block_of_cell(const FsGrid *g, const int ijk[3]) {
    for (int k = 0; k < g->n_blocks; ++k) {
        const FsBlock *b = &g->blocks[k];
        if ((unsigned)(ijk[0] - b->offset[0]) < (unsigned)b->n[0] && (unsigned)(ijk[1] - b->offset[1]) < (unsigned)b->n[1] &&
            (unsigned)(ijk[2] - b->offset[2]) < (unsigned)b->n[2])
            return b;
    }
    return NULL;
}

/* The one accessor from lattice cells to storage: the index of lattice cell ijk, or
 * FS_NO_VOXEL where no block holds it. */
static inline size_t fs_cell_index(const FsGrid *g, const int ijk[3]) {
    const FsBlock *b = fs_block_of_cell(g, ijk);
    return b ? fs_block_index(b, ijk[0] - b->offset[0], ijk[1] - b->offset[1], ijk[2] - b->offset[2]) : FS_NO_VOXEL;
}

/* The lattice cell of stored cell v (< n_voxels), and its block. */
static inline const FsBlock *fs_cell_coords(const FsGrid *g, size_t v, int ijk[3]) {
    if (g->n_blocks == 1) { /* the grid (offset 0) */
        ijk[0] = (int)(v / ((size_t)g->n[1] * g->n[2]));
        ijk[1] = (int)((v / g->n[2]) % g->n[1]);
        ijk[2] = (int)(v % g->n[2]);
        return g->blocks;
    }
    int lo = 0, hi = g->n_blocks - 1; /* the last block whose base is at most v */
    while (lo < hi) {
        int mid = (lo + hi + 1) / 2;
        if (g->blocks[mid].base <= v) lo = mid;
        else hi = mid - 1;
    }
    const FsBlock *b = &g->blocks[lo];
    size_t local = v - b->base;
    ijk[0] = b->offset[0] + (int)(local / ((size_t)b->n[1] * b->n[2]));
    ijk[1] = b->offset[1] + (int)((local / b->n[2]) % b->n[1]);
    ijk[2] = b->offset[2] + (int)(local % b->n[2]);
    return b;
}

/* Cell containing p (lattice ijk and storage index) and its block (*block, if not NULL),
 * clamped to the block holding it or, where none does, to the nearest block (one block:
 * clamped to the grid; callers stay inside the box). */
static inline size_t fs_voxel_at(const FsGrid *g, const double p[3], int ijk[3], const FsBlock **block) {
    if (g->n_blocks == 1) { /* the grid: offset 0, the lattice's size; floor is truncation from 0 up */
        if (block) *block = &g->blocks[0];
        for (int a = 0; a < 3; ++a) {
            double x = (p[a] - g->lo[a]) * g->inv_d[a];
            ijk[a] = x >= 0.0 ? (x < (double)g->n[a] ? (int)x : g->n[a] - 1) : 0; /* NaN: 0 */
        }
        return ((size_t)ijk[0] * (size_t)g->n[1] + (size_t)ijk[1]) * (size_t)g->n[2] + (size_t)ijk[2];
    }
    for (int a = 0; a < 3; ++a) {
        double x = floor((p[a] - g->lo[a]) * g->inv_d[a]);
        ijk[a] = !(x >= -1.0) ? -1 : x > (double)g->n[a] ? g->n[a] : (int)x; /* in int's range (NaN: -1) */
    }
    const FsBlock *best = &g->blocks[0];
    {
        double best_d2 = DBL_MAX;
        for (int k = 0; k < g->n_blocks; ++k) {
            const FsBlock *b = &g->blocks[k];
            double d2 = 0.0;
            for (int a = 0; a < 3; ++a) {
                int below = b->offset[a] - ijk[a], above = ijk[a] - (b->offset[a] + b->n[a] - 1);
                int out = below > 0 ? below : above > 0 ? above : 0;
                d2 += (double)out * out;
            }
            if (d2 < best_d2) { best_d2 = d2; best = b; }
        }
    }
    if (block) *block = best;
    for (int a = 0; a < 3; ++a) {
        int c = ijk[a] - best->offset[a];
        c = c < 0 ? 0 : c >= best->n[a] ? best->n[a] - 1 : c;
        ijk[a] = best->offset[a] + c;
    }
    return fs_block_index(best, ijk[0] - best->offset[0], ijk[1] - best->offset[1], ijk[2] - best->offset[2]);
}

static inline size_t voxel_at(const FsGrid *g, const double p[3], int ijk[3]) { return fs_voxel_at(g, p, ijk, NULL); }

/* voxel_at, or with several blocks FS_NO_VOXEL where p lies in none of their (closed) boxes;
 * one block: callers test the grid's box themselves, as before. */
static inline size_t fs_voxel_in_block(const FsGrid *g, const double p[3], int ijk[3]) {
    size_t v = voxel_at(g, p, ijk);
    if (g->n_blocks == 1) return v;
    const FsBlock *b = fs_block_of_cell(g, ijk);
    for (int a = 0; a < 3; ++a)
        if (!(p[a] >= b->lo[a] && p[a] <= b->hi[a])) return FS_NO_VOXEL;
    return v;
}

/* Ray against an axis-aligned box; safe for direction components of 0 and -0.0. */
static inline int box_hit(const double lo[3], const double hi[3], const double o[3], const double dir[3], double *t0,
                          double *t1) {
    double a = 0.0, b = DBL_MAX;
    for (int k = 0; k < 3; ++k) {
        if (dir[k] == 0.0) {
            if (o[k] < lo[k] || o[k] > hi[k]) return 0;
            continue;
        }
        double inv = 1.0 / dir[k];
        double ta = (lo[k] - o[k]) * inv, tb = (hi[k] - o[k]) * inv;
        if (ta > tb) { double t = ta; ta = tb; tb = t; }
        if (ta > a) a = ta;
        if (tb < b) b = tb;
        if (a > b) return 0;
    }
    *t0 = a;
    *t1 = b;
    return 1;
}

/* Integral of exp(-sigma_t s) for s in [0, len]: the emission weight of a homogeneous
 * segment (its series for tiny optical depths, where 1 - e^-x loses digits). */
static inline double transmittance_integral(double st, double len) {
    double tau = st * len;
    return tau > 1e-4 ? -expm1(-tau) / st : len * (1.0 - 0.5 * tau);
}

/* ---------------------------------------------------------------- the walker */
/* Per-axis state in scalars, not arrays indexed by the axis, so it stays in registers (an
 * array indexed by the chosen axis costs a store-to-load round trip per cell). Cells are
 * walk cells of the block being walked: its cells, or half cells in trilinear mode
 * (shift 1). */
typedef struct {
    double tx, ty, tz, dx, dy, dz; /* next boundary and spacing along each axis (ray parameter) */
    long sx, sy, sz;               /* signed storage-index strides, 0 along axes the ray does not move on */
    int stx, sty, stz, ix, iy, iz; /* step (+-1, 0) and walk cell */
    unsigned nx, ny, nz;           /* walk cells per axis */
    int shift;                     /* log2 of walk cells per grid cell */
    size_t idx;                    /* storage index of the walk cell's grid cell */
    int in_empty;                  /* the walk cell's brick is empty */
    double t, tend, tlast;         /* where the walk is, where it ends in this block, tend less the end's guard (m) */
    int done;                      /* this block's walk is over */
    const FsBlock *blk;            /* the block walked */
    int block;                     /* its number (-1 before the first), and where the ray entered it: */
    double block_t;                /* the blocks are walked in the order of (block_t, block) */
    double t_first, t_last;        /* the whole walk's span (m) */
} FsWalk;

static inline int fs_brick_empty(const FsBlock *b, int bi, int bj, int bk) {
    return b->empty_bricks && !b->brick_active[((size_t)bi * (size_t)b->nb[1] + (size_t)bj) * (size_t)b->nb[2] +
                                               (size_t)bk];
}

FS_ALWAYS_INLINE void fs_walk_locate(const FsGrid *g, const double o[3], const double dir[3], const int cell[3],
                                     double t_from, FsWalk *w) {
    const FsBlock *b = w->blk;
    const double cell_scale = w->shift ? 0.5 : 1.0; /* walk cell / grid cell, exact */
    /* Each axis spelled out (no arrays of pointers into w), so w stays in registers. */
#define FS_WALK_AXIS(A, TN, DT, IC, STEP)                                                              \
    do {                                                                                               \
        w->IC = cell[A];                                                                               \
        if (w->STEP != 0) {                                                                            \
            double inv = 1.0 / dir[A], dw = g->d[A] * cell_scale;                                      \
            w->DT = dw * fabs(inv);                                                                    \
            w->TN = (b->lo[A] + (cell[A] + (dir[A] > 0)) * dw - o[A]) * inv;                           \
            if (w->TN < t_from) w->TN = t_from; /* round-off: the boundary is never behind the walk */ \
        } else {                                                                                       \
            w->DT = w->TN = DBL_MAX;                                                                   \
        }                                                                                              \
    } while (0)
    FS_WALK_AXIS(0, tx, dx, ix, stx);
    FS_WALK_AXIS(1, ty, dy, iy, sty);
    FS_WALK_AXIS(2, tz, dz, iz, stz);
#undef FS_WALK_AXIS
    const int sh = w->shift;
    w->idx = fs_block_index(b, cell[0] >> sh, cell[1] >> sh, cell[2] >> sh);
    const int bs = FS_BRICK_LOG2 + sh;
    w->in_empty = fs_brick_empty(b, cell[0] >> bs, cell[1] >> bs, cell[2] >> bs);
}

/* The walk of o + t dir through block b over [t0, t1] (inside the block's box, t0 < t1 or
 * nothing). The boundary guard, a hair at either end: the first cell is the one 1e-9 of
 * the span past t0, so a ray starting on a cell face starts in the cell it enters; and a
 * cell entered within 1e-6 of the span of t1 is not entered (the last segment runs on to
 * t1), so a ray that ends on a cell face ends in the cell it leaves. The end's hair is
 * wider: the faces it meets there are those of surfaces on solid cells (obstructions),
 * whose float32 corners are 1e-8 relative off the cell faces computed in double. */
FS_ALWAYS_INLINE void fs_walk_begin_block(const FsGrid *g, const FsBlock *b, const double o[3], const double dir[3],
                                          double t0, double t1, FsWalk *w) {
    w->shift = g->interpolation == FS_INTERP_TRILINEAR ? 1 : 0;
    w->blk = b;
    const int scale = 1 << w->shift;
    w->tlast = t1 - 1e-6 * (t1 - t0);
    double tmid = t0 + 1e-9 * (t1 - t0);
    int cell[3];
    for (int a = 0; a < 3; ++a) {
        int c = (int)floor((o[a] + tmid * dir[a] - b->lo[a]) * g->inv_d[a] * scale);
        int nw = b->n[a] * scale;
        cell[a] = c < 0 ? 0 : c >= nw ? nw - 1 : c;
    }
    w->stx = dir[0] > 0 ? 1 : dir[0] < 0 ? -1 : 0;
    w->sty = dir[1] > 0 ? 1 : dir[1] < 0 ? -1 : 0;
    w->stz = dir[2] > 0 ? 1 : dir[2] < 0 ? -1 : 0;
    w->sx = w->stx * (long)b->n[1] * b->n[2];
    w->sy = w->sty * (long)b->n[2];
    w->sz = w->stz;
    w->nx = (unsigned)(b->n[0] * scale);
    w->ny = (unsigned)(b->n[1] * scale);
    w->nz = (unsigned)(b->n[2] * scale);
    fs_walk_locate(g, o, dir, cell, t0, w);
    w->t = t0;
    w->tend = t1;
    w->done = !(t0 < t1);
}

/* The next block along the ray after block `after` entered at after_t (-1: before the
 * first), in the order of (entry, number) within [t_first, t_last]: its number (-1: none)
 * and its span. Out of line: it runs once per block a ray meets. */
typedef struct {
    int block;
    double ta, tb;
} FsBlockHit;

FS_NOINLINE FsBlockHit fs_next_block(const FsGrid *g, const double o[3], const double dir[3], int after,
                                     double after_t, double t_first, double t_last) {
    FsBlockHit best = {-1, DBL_MAX, DBL_MAX};
    for (int k = 0; k < g->n_blocks; ++k) {
        double ta, tb;
        if (!box_hit(g->blocks[k].lo, g->blocks[k].hi, o, dir, &ta, &tb)) continue;
        if (ta < t_first) ta = t_first;
        if (tb > t_last) tb = t_last;
        if (!(tb > ta)) continue;
        if (ta < after_t || (ta == after_t && k <= after)) continue; /* walked already */
        if (ta < best.ta) best = (FsBlockHit){k, ta, tb};
    }
    return best;
}

/* The walk of o + t dir over [t0, t1] (inside the grid's box, t0 < t1 or nothing): one
 * block's walk, or, with several, the first block's walk is started by fs_walk_next. The
 * first block's walk is begun either way (with several, only to be replaced): one path for
 * the compiler, so the loops specialised for one block keep their state in registers
 * (with a branch here their trilinear walk took 4% more instructions). */
static inline void fs_walk_begin(const FsGrid *g, const double o[3], const double dir[3], double t0, double t1,
                                 FsWalk *w) {
    w->t_first = t0;
    w->t_last = t1;
    w->block = 0;
    w->block_t = t0;
    fs_walk_begin_block(g, &g->blocks[0], o, dir, t0, t1, w);
    if (g->n_blocks > 1) { /* the next call finds the first block the ray enters */
        w->block = -1;
        w->block_t = -DBL_MAX;
        w->t = t0;
        w->in_empty = 0;
        w->done = 1;
    }
}

/* The walk of the next block the ray enters after block `after` (entered at after_t), from
 * where the walk is (t_now) on: *found 0 when none is left, else *start where the ray
 * enters it. Out of line and by value, so the loops that inline the walker carry only a
 * call for it (their walk stays in registers: its address is never taken). */
FS_NOINLINE FsWalk fs_walk_of_next_block(const FsGrid *g, const double o[3], const double dir[3], int after,
                                         double after_t, double t_now, double t_first, double t_last, double *start,
                                         int *found) {
    FsWalk w;
    memset(&w, 0, sizeof(w));
    FsBlockHit h = fs_next_block(g, o, dir, after, after_t, t_first, t_last);
    *found = h.block >= 0;
    if (!*found) return w;
    *start = h.ta > t_now ? h.ta : t_now; /* never backwards */
    w.t_first = t_first;
    w.t_last = t_last;
    w.block = h.block;
    w.block_t = h.ta;
    fs_walk_begin_block(g, &g->blocks[h.block], o, dir, *start, h.tb, &w);
    return w;
}

/* Past the end of a block's walk, with several blocks: the segment without a cell from
 * where the walk is to where the ray enters the next block (none left: 0), and that
 * block's walk begun. The walk cell is then that of the segment after it, as within a
 * block, so a caller may read it before asking for the segment. */
FS_ALWAYS_INLINE int fs_walk_to_next_block(const FsGrid *g, const double o[3], const double dir[3], FsWalk *w,
                                           FsSeg *s) {
    double start = 0.0;
    int found = 0;
    FsWalk next = fs_walk_of_next_block(g, o, dir, w->block, w->block_t, w->t, w->t_first, w->t_last, &start, &found);
    if (!found) return 0;
    s->ta = w->t;
    s->tb = start;
    s->v = FS_NO_VOXEL;
    *w = next;
    return 1;
}

/* Past an empty brick: the segment [t, exit of the brick] with no cell, and the walk moved
 * to the first cell beyond it (the exit axis's cell is set, not looked up, so round-off
 * can never land the walk back in the brick). */
FS_ALWAYS_INLINE void fs_walk_skip_brick(const FsGrid *g, const double o[3], const double dir[3], FsWalk *w,
                                      FsSeg *s) {
    const FsBlock *blk = w->blk;
    const int sh = w->shift, bs = FS_BRICK_LOG2 + sh;
    int cell[3] = {w->ix, w->iy, w->iz}, stp[3] = {w->stx, w->sty, w->stz};
    unsigned nw[3] = {w->nx, w->ny, w->nz};
    double te[3];
    for (int a = 0; a < 3; ++a) {
        if (stp[a] == 0) { te[a] = DBL_MAX; continue; }
        int b = cell[a] >> bs;
        int edge = stp[a] > 0 ? (b + 1) << bs : b << bs; /* walk-cell boundary index */
        if (edge > (int)nw[a]) edge = (int)nw[a];
        te[a] = (blk->lo[a] + edge * (g->d[a] / (1 << sh)) - o[a]) / dir[a];
    }
    int axis = te[0] < te[1] ? (te[0] < te[2] ? 0 : 2) : (te[1] < te[2] ? 1 : 2);
    double exit = te[axis] < w->tlast ? te[axis] : w->tend;
    if (exit < w->t) exit = w->t; /* round-off never steps backwards */
    s->ta = w->t;
    s->tb = exit;
    s->v = FS_NO_VOXEL;
    w->t = exit;
    if (exit >= w->tend) { w->done = 1; return; }
    int b = cell[axis] >> bs;
    int next = stp[axis] > 0 ? (b + 1) << bs : (b << bs) - 1;
    if (next < 0 || next >= (int)nw[axis]) { w->done = 1; return; }
    for (int a = 0; a < 3; ++a) {
        if (a == axis) { cell[a] = next; continue; }
        /* the other axes: where the ray is, kept within the brick it leaves (round-off) */
        int c = (int)floor((o[a] + exit * dir[a] - blk->lo[a]) * g->inv_d[a] * (1 << sh));
        int b0 = (cell[a] >> bs) << bs, b1 = b0 + (1 << bs) - 1;
        if (b1 >= (int)nw[a]) b1 = (int)nw[a] - 1;
        cell[a] = c < b0 ? b0 : c > b1 ? b1 : c;
    }
    fs_walk_locate(g, o, dir, cell, exit, w);
}

/* The next segment, 0 when the ray has left [t0, t1] or the grid. sh is w->shift and skip
 * whether a walk may meet empty space (g->skip_empty: empty bricks, or several blocks):
 * constants where the hot loops are specialised for each case (fs_walk_next below asks),
 * so that what does not apply folds away (one dense block without empty bricks walks as
 * the dense grid always did). */
FS_ALWAYS_INLINE int fs_walk_next_k(const FsGrid *g, const double o[3], const double dir[3], FsWalk *w, FsSeg *s,
                                    const int sh, const int skip) {
    if (w->done) return skip && g->n_blocks > 1 && fs_walk_to_next_block(g, o, dir, w, s);
    if (skip && w->in_empty) {
        fs_walk_skip_brick(g, o, dir, w, s);
        return 1;
    }
    /* Ties go y before x when tx == ty, z before y when ty == tz, as they always did. */
    double tn;
    int axis;
    if (w->tx < w->ty) {
        if (w->tx < w->tz) { tn = w->tx; axis = 0; }
        else { tn = w->tz; axis = 2; }
    } else if (w->ty < w->tz) {
        tn = w->ty; axis = 1;
    } else {
        tn = w->tz; axis = 2;
    }
    /* Never backwards: each axis's next boundary only grows and the walk starts with them
     * at or past its start (fs_walk_locate), so their least, and exit, never fall below t. */
    double exit = tn < w->tlast ? tn : w->tend;
    s->ta = w->t;
    s->tb = exit;
    s->v = w->idx;
    s->c[0] = w->ix;
    s->c[1] = w->iy;
    s->c[2] = w->iz;
    s->b = w->blk;
    w->t = exit;
    if (exit >= w->tend) {
        w->done = 1;
        return 1;
    }
    /* Into the next cell: the grid cell and the brick change only when the walk cell's
     * index crosses theirs. */
    const int bs = FS_BRICK_LOG2 + sh;
#define FS_WALK_STEP(IC, STEP, N, TN, DT, S)                                                   \
    do {                                                                                       \
        int c0 = w->IC, c1 = c0 + w->STEP;                                                     \
        if ((unsigned)c1 >= w->N) { w->done = 1; break; }                                      \
        w->IC = c1;                                                                            \
        if ((c0 >> sh) != (c1 >> sh)) w->idx = (size_t)((long)w->idx + w->S);                 \
        if (skip && (c0 >> bs) != (c1 >> bs)) w->in_empty = fs_brick_empty(w->blk, w->ix >> bs, w->iy >> bs, w->iz >> bs); \
        w->TN += w->DT;                                                                        \
    } while (0)
    if (axis == 0) FS_WALK_STEP(ix, stx, nx, tx, dx, sx);
    else if (axis == 1) FS_WALK_STEP(iy, sty, ny, ty, dy, sy);
    else FS_WALK_STEP(iz, stz, nz, tz, dz, sz);
#undef FS_WALK_STEP
    return 1;
}

FS_ALWAYS_INLINE int fs_walk_next(const FsGrid *g, const double o[3], const double dir[3], FsWalk *w, FsSeg *s) {
    return w->shift ? fs_walk_next_k(g, o, dir, w, s, 1, 1) : fs_walk_next_k(g, o, dir, w, s, 0, 1);
}

/* Four out-of-line copies NAME_00 .. NAME_11 of the inline void function NAME_k, one for each
 * case of the grid (sh, skip: skip_empty, empty bricks or several blocks), and the call of
 * the right one. */
#define FS_UNPAREN(...) __VA_ARGS__
#define FS_GRID_CASES(NAME, PARAMS, ARGS)                                               \
    FS_NOINLINE void NAME##_00 PARAMS { NAME##_k(FS_UNPAREN ARGS, 0, 0); }              \
    FS_NOINLINE void NAME##_01 PARAMS { NAME##_k(FS_UNPAREN ARGS, 0, 1); }              \
    FS_NOINLINE void NAME##_10 PARAMS { NAME##_k(FS_UNPAREN ARGS, 1, 0); }              \
    FS_NOINLINE void NAME##_11 PARAMS { NAME##_k(FS_UNPAREN ARGS, 1, 1); }
#define FS_GRID_CALL(g, NAME, ARGS)                                                     \
    ((g)->interpolation == FS_INTERP_TRILINEAR ? ((g)->skip_empty ? NAME##_11 ARGS : NAME##_10 ARGS) \
                                               : ((g)->skip_empty ? NAME##_01 ARGS : NAME##_00 ARGS))

/* Calls F(..., sh, skip) with both as constants, for the grid's case. */
#define FS_GRID_DISPATCH(g, F, ...)                                                          \
    ((g)->interpolation == FS_INTERP_TRILINEAR ? ((g)->skip_empty ? F(__VA_ARGS__, 1, 1) : F(__VA_ARGS__, 1, 0)) \
                                               : ((g)->skip_empty ? F(__VA_ARGS__, 0, 1) : F(__VA_ARGS__, 0, 0)))

/* Whether cell v is solid (nearest mode keeps FS_SIGMA_SOLID in sigma_t, so the one load
 * that the optical depth needs also answers this). */
FS_ALWAYS_INLINE int fs_cell_solid_sh(const FsGrid *g, size_t v, const int trilinear) {
    if (!trilinear) return g->sigma_t[v] >= FS_SIGMA_SOLID;
    return g->solid && g->solid[v];
}

static inline int fs_cell_solid(const FsGrid *g, size_t v) {
    return fs_cell_solid_sh(g, v, g->interpolation == FS_INTERP_TRILINEAR);
}

/* ---------------------------------------------------------------- values along a segment */
/* The trilinear blend of the eight values v[4i + 2j + k] (i, j, k the corners along x, y, z)
 * with weights w. */
static inline double fs_trilerp(const double v[8], const double w[3]) {
    double c00 = v[0] + (v[1] - v[0]) * w[2], c01 = v[2] + (v[3] - v[2]) * w[2];
    double c10 = v[4] + (v[5] - v[4]) * w[2], c11 = v[6] + (v[7] - v[6]) * w[2];
    double c0 = c00 + (c01 - c00) * w[1], c1 = c10 + (c11 - c10) * w[1];
    return c0 + (c1 - c0) * w[0];
}

/* Where a segment's cells lie: its block's corner, sizes and first storage index. `blocks`
 * says whether the grid may hold several blocks; with one (normalised to offset 0 by
 * fs_grid_build) the block is the grid, whose own corner and sizes the hot loops
 * specialised for it read as they always did, without going through the segment. */
typedef struct {
    const double *lo;
    const int *n;
    size_t base;
} FsCells;

FS_ALWAYS_INLINE FsCells fs_seg_cells(const FsGrid *g, const FsSeg *s, const int blocks) {
    FsCells c;
    if (!blocks) {
        c.lo = g->lo;
        c.n = g->n;
        c.base = 0;
    } else {
        c.lo = s->b->lo;
        c.n = s->b->n;
        c.base = s->b->base;
    }
    return c;
}

/* Trilinear interpolation of a per-cell field f (stride floats per cell, component comp) at
 * p within segment s: the segment's half cell lies in one interpolation cell, between the
 * centres c0 and c0 + 1 on each axis with c0 = (c + 1) / 2 - 1 for half cell c (clamped to
 * the segment's block: beyond its outer centres the edge value), so no search is needed. */
static inline double fs_seg_trilinear(const FsGrid *g, const float *f, int stride, int comp, const FsSeg *s,
                                      const double p[3]) {
    const FsCells b = fs_seg_cells(g, s, g->n_blocks > 1);
    int i0[3], i1[3];
    double w[3];
    for (int a = 0; a < 3; ++a) {
        int c0 = (s->c[a] + 1) / 2 - 1;
        double x = (p[a] - b.lo[a]) * g->inv_d[a] - 0.5 - c0;
        w[a] = x < 0.0 ? 0.0 : x > 1.0 ? 1.0 : x;
        i0[a] = c0 < 0 ? 0 : c0;
        i1[a] = c0 + 1 >= b.n[a] ? b.n[a] - 1 : c0 + 1;
    }
#define FS_AT(I, J, K)                                                                                              \
    ((double)f[(b.base + ((size_t)I[0] * (size_t)b.n[1] + (size_t)J[1]) * (size_t)b.n[2] + (size_t)K[2]) *            \
                   (size_t)stride +                                                                                  \
               (size_t)comp])
    double c00 = FS_AT(i0, i0, i0) * (1 - w[2]) + FS_AT(i0, i0, i1) * w[2];
    double c01 = FS_AT(i0, i1, i0) * (1 - w[2]) + FS_AT(i0, i1, i1) * w[2];
    double c10 = FS_AT(i1, i0, i0) * (1 - w[2]) + FS_AT(i1, i0, i1) * w[2];
    double c11 = FS_AT(i1, i1, i0) * (1 - w[2]) + FS_AT(i1, i1, i1) * w[2];
#undef FS_AT
    double c0 = c00 * (1 - w[1]) + c01 * w[1], c1 = c10 * (1 - w[1]) + c11 * w[1];
    return c0 * (1 - w[0]) + c1 * w[0];
}

/* The same for an RGB field (three floats per cell), the weights found once. */
static inline void fs_seg_trilinear_rgb_k(const FsGrid *g, const float *f, const FsSeg *s, const double p[3],
                                          double out[3], const int blocks) {
    const FsCells b = fs_seg_cells(g, s, blocks);
    double w[3];
    size_t base = b.base;
    long off[3];
    for (int a = 0; a < 3; ++a) {
        int c0 = (s->c[a] + 1) / 2 - 1;
        double x = (p[a] - b.lo[a]) * g->inv_d[a] - 0.5 - c0;
        w[a] = x < 0.0 ? 0.0 : x > 1.0 ? 1.0 : x;
        int i0 = c0 < 0 ? 0 : c0, i1 = c0 + 1 >= b.n[a] ? b.n[a] - 1 : c0 + 1;
        long stride = a == 0 ? (long)b.n[1] * b.n[2] : a == 1 ? (long)b.n[2] : 1;
        base += (size_t)i0 * (size_t)stride;
        off[a] = (long)(i1 - i0) * stride;
    }
    for (int comp = 0; comp < 3; ++comp) {
        double v[8];
        for (int c = 0; c < 8; ++c)
            v[c] = f[3 * (size_t)((long)base + ((c >> 2) & 1) * off[0] + ((c >> 1) & 1) * off[1] + (c & 1) * off[2]) +
                     (size_t)comp];
        out[comp] = fs_trilerp(v, w);
    }
}

/* A field's value at o + t dir within segment s: the cell's own (nearest) or interpolated. */
static inline double fs_seg_value(const FsGrid *g, const float *f, int stride, int comp, const FsSeg *s,
                                  const double o[3], const double dir[3], double t) {
    if (g->interpolation != FS_INTERP_TRILINEAR) return (double)f[s->v * (size_t)stride + (size_t)comp];
    double p[3] = {o[0] + t * dir[0], o[1] + t * dir[1], o[2] + t * dir[2]};
    return fs_seg_trilinear(g, f, stride, comp, s, p);
}

/* Eq. M.2: the optical depth of sigma_t over [ta, ta + len] within segment s: sigma_t len
 * in nearest mode; in trilinear mode Simpson's rule, exact for the cubic that the
 * trilinear field is along a ray within one interpolation cell. */
/* The trilinear optical depth: the eight centres loaded once, the weights at both ends
 * (linear in t, so the middle's are their mean). */
static inline double fs_segment_tau_trilinear(const FsGrid *g, const FsSeg *s, const double o[3], const double dir[3],
                                              double ta, double len, const int blocks) {
    const FsCells b = fs_seg_cells(g, s, blocks);
    double v[8], wa[3], wb[3], wm[3];
    long off[3];
    size_t base = b.base;
    const double tb = ta + len;
    for (int a = 0; a < 3; ++a) {
        int c0 = (s->c[a] + 1) / 2 - 1;
        int i0 = c0 < 0 ? 0 : c0, i1 = c0 + 1 >= b.n[a] ? b.n[a] - 1 : c0 + 1;
        long stride = a == 0 ? (long)b.n[1] * b.n[2] : a == 1 ? (long)b.n[2] : 1;
        base += (size_t)i0 * (size_t)stride;
        off[a] = (long)(i1 - i0) * stride;
        double x0 = b.lo[a] + (c0 + 0.5) * g->d[a];
        double xa = (o[a] + ta * dir[a] - x0) * g->inv_d[a], xb = (o[a] + tb * dir[a] - x0) * g->inv_d[a];
        wa[a] = xa < 0.0 ? 0.0 : xa > 1.0 ? 1.0 : xa;
        wb[a] = xb < 0.0 ? 0.0 : xb > 1.0 ? 1.0 : xb;
        wm[a] = 0.5 * (wa[a] + wb[a]);
    }
    for (int c = 0; c < 8; ++c)
        v[c] = g->sigma_t[(size_t)((long)base + ((c >> 2) & 1) * off[0] + ((c >> 1) & 1) * off[1] + (c & 1) * off[2])];
    return len * (fs_trilerp(v, wa) + 4.0 * fs_trilerp(v, wm) + fs_trilerp(v, wb)) / 6.0;
}

/* trilinear and blocks (whether the grid may hold several blocks: the walk's skip) as
 * constants where the hot loops are specialised. */
FS_ALWAYS_INLINE double fs_segment_tau_sh(const FsGrid *g, const FsSeg *s, const double o[3], const double dir[3],
                                          double ta, double len, const int trilinear, const int blocks) {
    if (!trilinear) return (double)g->sigma_t[s->v] * len;
    return fs_segment_tau_trilinear(g, s, o, dir, ta, len, blocks);
}

static inline double fs_segment_tau(const FsGrid *g, const FsSeg *s, const double o[3], const double dir[3], double ta,
                                    double len) {
    return fs_segment_tau_sh(g, s, o, dir, ta, len, g->interpolation == FS_INTERP_TRILINEAR, g->n_blocks > 1);
}

/* Eq. M.3: the emission a segment sends to its start, \int T(ta, t) j(t) dt over [ta, ta + len]
 * with T(ta, t) = exp(-tau(ta, t)) and tau = the segment's optical depth, times T_in, the
 * transmittance up to ta. Nearest mode: exact,
 * j (1 - e^{-tau}) / sigma_t. Trilinear mode: one point t drawn from the exponential of
 * the segment's mean extinction tau / len with u in [0, 1) (inversion), weighted by
 * T(ta, t) j(t) / pdf(t): unbiased for u uniform, and exact whatever u when sigma_t and j
 * are constant on the segment. */
static inline void fs_segment_emission_trilinear(const FsGrid *g, const FsSeg *sg, const double o[3],
                                                 const double dir[3], double ta, double len, double tau, double u,
                                                 double T_in, double out[3], const int blocks) {
    out[0] = out[1] = out[2] = 0.0;
    if (!(len > 0.0)) return;
    double s, pdf; /* distance from ta, and its density */
    if (tau > 1e-6) {
        /* s = -log(1 - u q) / mean with q = 1 - e^{-tau}, so e^{-mean s} = 1 - u q */
        double mean = tau / len, q = -expm1(-tau), e_s = 1.0 - u * q;
        s = -log1p(-u * q) / mean;
        if (s > len) s = len;
        pdf = mean * e_s / q;
    } else {
        s = u * len;
        pdf = 1.0 / len;
    }
    double t = ta + s, j[3];
    double T = exp(-fs_segment_tau_sh(g, sg, o, dir, ta, s, 1, blocks));
    double p[3] = {o[0] + t * dir[0], o[1] + t * dir[1], o[2] + t * dir[2]};
    fs_seg_trilinear_rgb_k(g, g->emission, sg, p, j, blocks);
    const double w = T_in * T / pdf;
    for (int a = 0; a < 3; ++a) out[a] = w * j[a];
}

/* The nearest case inline at every caller, the trilinear one where the compiler sees fit. */
FS_ALWAYS_INLINE void fs_segment_emission_sh(const FsGrid *g, const FsSeg *sg, const double o[3], const double dir[3],
                                             double ta, double len, double tau, double u, double T_in, double out[3],
                                             const int trilinear, const int blocks) {
    if (!trilinear) {
        const float *j = g->emission + 3 * sg->v;
        double w = transmittance_integral(g->sigma_t[sg->v], len);
        for (int a = 0; a < 3; ++a) out[a] = T_in * w * j[a];
        return;
    }
    fs_segment_emission_trilinear(g, sg, o, dir, ta, len, tau, u, T_in, out, blocks);
}

FS_ALWAYS_INLINE void fs_segment_emission(const FsGrid *g, const FsSeg *s, const double o[3], const double dir[3],
                                       double ta, double len, double tau, double u, double T_in, double out[3]) {
    fs_segment_emission_sh(g, s, o, dir, ta, len, tau, u, T_in, out, g->interpolation == FS_INTERP_TRILINEAR,
                           g->n_blocks > 1);
}

/* ---------------------------------------------------------------- fs_grid.c */
/* Copies the scene's grids (one grid, or its blocks) into g, clamped (sigma_t >= 0, 0 <=
 * sigma_s <= sigma_t, j >= 0) and with the solid cells marked; counts the clamped sigma_s.
 * 0, or -1 with err written. */
int fs_grid_build(FsGrid *g, const FsSceneDesc *sc, int interpolation, uint64_t *negative_sigma_s, char *err,
                  size_t err_len);
/* A per-cell input of the scene in g's storage order (the blocks' arrays one after another):
 * the FsBlockDesc member at offsetof `field` (a pointer), cell_bytes a cell; blocks without
 * it are filled with the byte `fill`. NULL when no block has it, or (*oom set) out of memory. */
void *fs_grid_gather(const FsGrid *g, const FsSceneDesc *sc, size_t field, size_t cell_bytes, int fill, int *oom);
void fs_grid_free(FsGrid *g);
double fs_grid_transmittance(const FsGrid *g, const double o[3], const double dir[3], double dist);
void fs_grid_segments_blocked(const FsGrid *g, const double origin[3], const double *points, size_t n_points,
                              uint8_t *blocked);

#endif
