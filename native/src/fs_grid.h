/* The medium's grid: its cells, held as blocks, and the accessors from lattice cells and
 * points to storage.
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
 * Around it, each a header of its own and every hot function inline there (the compiler
 * must see them to specialise the hot loops):
 *   fs_walk.h     the one walker: a ray into segments, bricks and blocks crossed
 *   fs_segment.h  the medium along one segment: interpolation, optical depth (Eq. M.2),
 *                 emission (Eq. M.3)
 * fs_grid.c builds the grid and holds the shadow rays' transmittance and the planner's
 * visibility test.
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
    int ni[3];             /* the renderer's importance cells over the block (fs_light_tables.c), per axis */
    size_t imp_base;       /* and the number of its first one */
} FsBlock;

/* A run of cells next to each other in storage: block `block`'s cells (i, j, k ..
 * k + len - 1), storage indices v .. v + len - 1. The grid's runs (fs_runs_next) cover
 * exactly the cells of its bricks that hold anything, whole rows along z where a block has
 * no empty brick, so a loop over every cell that may matter (the lighting cache's) touches
 * nothing of empty space and costs no table. */
typedef struct {
    size_t v;
    int block, i, j, k, len;
} FsCellRun;

typedef struct {
    FsCellRun run;     /* the current run */
    int block, i, j, k; /* where the next one is looked for */
} FsRuns;

/* The k (block coordinates) of the run's cell v. */
static inline int fs_run_k(const FsCellRun *run, size_t v) { return run->k + (int)(v - run->v); }

/* For every storage index v of the grid's runs (its block's cell rs.run.i, rs.run.j,
 * fs_run_k(&rs.run, v); rs declared by the loop); `break` leaves only the run. */
#define FS_FOR_RUN_CELLS(g, rs, v)                                                                                    \
    for (FsRuns rs = {{0, 0, 0, 0, 0, 0}, 0, 0, 0, 0}; fs_runs_next((g), &rs);)                                       \
    for (size_t v = rs.run.v; v < rs.run.v + (size_t)rs.run.len; ++v)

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

/* Whether cell v is solid (nearest mode keeps FS_SIGMA_SOLID in sigma_t, so the one load
 * that the optical depth needs also answers this). */
FS_ALWAYS_INLINE int fs_cell_solid_sh(const FsGrid *g, size_t v, const int trilinear) {
    if (!trilinear) return g->sigma_t[v] >= FS_SIGMA_SOLID;
    return g->solid && g->solid[v];
}

static inline int fs_cell_solid(const FsGrid *g, size_t v) {
    return fs_cell_solid_sh(g, v, g->interpolation == FS_INTERP_TRILINEAR);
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
/* The next run of g's cells after rs (FS_FOR_RUN_CELLS); 0 after the last. */
int fs_runs_next(const FsGrid *g, FsRuns *rs);
double fs_grid_transmittance(const FsGrid *g, const double o[3], const double dir[3], double dist);
void fs_grid_segments_blocked(const FsGrid *g, const double origin[3], const double *points, size_t n_points,
                              uint8_t *blocked);

#endif
