/* The core's internal state, shared by its files (not part of the public API, firesmoke.h).
 *
 * The renderer (FsRenderer: the scene's grids, lights and tables, the camera, the image
 * accumulators), a camera sample's sampler state (FsSampler), what a ray brings back
 * (FsMarch), and the small vector and sampling helpers every estimator uses. The files,
 * along pbrt-v4's seams (Pharr, Jakob & Humphreys, Physically Based Rendering, 4th ed.):
 *   fs_grid.h/.c    the medium: voxel grid (blocks), majorant bricks, transmittance
 *   fs_walk.h       the one ray walker; fs_segment.h what a segment holds (inline)
 *   fs_lights.c     lamps, fire lights, light selection: the direct light at a point
 *   fs_light_tables.c the importance mixture and the light-sampling tables
 *   fs_thesis.c     the thesis estimators (Shin 2013, Chapter 3)
 *   fs_reference.c  the unbiased reference estimator (collision and light sampling)
 *   fs_cache.c      the lighting cache: photons into a fluence per voxel
 *   fs_cache_read.c what camera rays, the control variate and surfaces read from it
 *   fs_render.c     the renderer's life cycle, camera rays and passes
 */
#ifndef FS_INTERNAL_H
#define FS_INTERNAL_H

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "firesmoke.h"
#include "fs_bvh.h"
#include "fs_grid.h"
#include "fs_platform.h"
#include "fs_sample.h"
#include "fs_segment.h"
#include "fs_walk.h"
#include "fs_cache_sub.h"

/* In-scattering behind a transmittance below this plays Russian roulette (unbiased). At
 * 0.1 it removes a third of the shadow rays on room_fire: samples behind that much smoke
 * carry at most a tenth of the weight of the first ones. Not within FS_NEAR_FIRE voxels
 * of a fire light: the light there is so strong that the roulette's survivors, weighted
 * up by 1 / survival, were nearly all of the image's fireflies (16x the noise on
 * room_fire_small for half the time). */
#define FS_RR_T 0.1
#define FS_NEAR_FIRE 2
/* Reference paths whose weight falls below this play Russian roulette. With soot's albedo
 * (0.25) a path is below it after two or three collisions, whose light is a few per cent
 * of the image: measured on room_fire_small at 100x100, noise^2 x time was 1.5x lower
 * than at 1e-3 (plateau 2e-2 to 5e-2; at 1e-1 the survivors' fireflies win). */
#define FS_RR_BETA 3e-2
/* ... unless its weight times the importance table's light where it is, over the light where
 * the camera ray scattered, is larger than beta / FS_RR_BETA x FS_RR_LIGHT: then it survives
 * with that product over FS_RR_LIGHT (fs_reference.c, roulette_survives). From the camera in
 * the hot layer (IN_SMOKE_CAMERA, 64x64, 256 spp) the noise fell 3.7x for 1.25x the render's
 * time; on the demo's view, whose noise it leaves alone, 1.13x the time. At 0.03 the same
 * noise took 1.17x the time; at 2 the noise was 1.08x, at 8 1.6x. */
#define FS_RR_LIGHT 0.5

struct FsRenderer {
    FsSettings s;
    FsCamera cam;
    FsGrid grid;          /* the medium */
    float *gradient;
    int32_t *light_index;
    float *lights;
    int n_lights;
    double *light_cdf; /* cumulative luminance of the lights, for FS_SELECT_POWER */
    int32_t *light_of_voxel; /* FS_SELECT_IMPORTANCE: the light in each voxel, -1 none */
    float *imp_cdf;          /* FS_SELECT_IMPORTANCE: per cell of FS_IMP^3 voxels (FsBlock.ni), cumulative
                              * importance; NULL: no table (too big) */
    uint8_t *near_fire;      /* 1 within FS_NEAR_FIRE voxels of a fire light: no Russian roulette there */
    float *placement;
    int n_placement;
    FsLamp *lamps;
    int n_lamps;
    FsBvh *bvh;           /* the surfaces, or NULL */
    float *albedo;        /* per triangle, linear RGB diffuse reflectance */
    int world;            /* the background radiance is nonzero: it lights smoke and surfaces */
    int any_scattering;   /* some voxel has sigma_s > 0 */
    float *emit_pdf;      /* per voxel: NEE pdf per volume, power / (total power x voxel volume) */
    size_t *emit_voxel;   /* emitting voxels, and their cumulative power */
    double *emit_cdf;
    size_t n_emit;
    volatile long *cache_state;  /* voxel cache: 0 empty, 1 being written, 2 ready */
    float *cache_value;
    volatile long long cache_lookups, cache_hits;
    double right[3], up[3], fwd[3], tan_half;
    double *accum[FS_LAYER_COUNT];
    uint32_t *pixel_samples; /* camera samples so far, per pixel (adaptive passes differ) */
    double *pixel_seconds;   /* wall time spent on each pixel's samples */
    double *pixel_lum2;      /* the sum of the squared luminance of each pixel's combined samples */
    uint64_t samples;        /* the fewest of them */
    FsStats stats;
    volatile long cancel;    /* fs_renderer_cancel: while set, a pass's threads stop (fs_cancelled) */
    float *cache_single, *cache_multiple; /* cache mode: phi / (4 pi) per voxel, W/(m2 sr) RGB, by order */
    float *cache_lin;        /* cache mode: phi/4pi and its slopes per voxel (fs_cache_linearise), read by camera rays */
    float *cache_flux;       /* cache mode with surfaces, while building: the six half-range fluxes / 4pi of the
                              * luminance per voxel (+x, -x, +y, -y, +z, -z), then the odd photons' six */
    float *cache_half;       /* cache mode, while building: phi / 4pi's luminance (single, multiple) from half the photons */
    /* cache mode, finer cells near the fire (cache_refine; fs_cache_sub.h): per cell its first sub-cell + 1, or 0
     * (fs_sub_first) */
    int32_t *cache_sub_of;
    int cache_refine;        /* sub-cells per axis of a refined cell (1: none) */
    size_t cache_n_sub;      /* sub-cells in all */
    float *cache_sub_phi;    /* while building: per sub-cell the luminance of phi / 4pi single and multiple, and the half's two */
    float *cache_sub_lin;    /* per sub-cell, cache_lin's row: read by camera rays and fs_cache_phi_at */
    float *cache_surface;    /* cache mode with surfaces: phi / 4pi (RGB) and the six half-range fluxes / 4pi per
                              * voxel, for the surfaces' irradiance (Eq. C.5) */
    float *cache_surface_noise; /* the same rows with the even less the odd photons' fluxes, until the noise is measured */
    /* the last build's noise measurement, ray by ray (fs_renderer_cache_probes); nx 0 before a build */
    float cache_probe[FS_PROBE_SIDE * FS_PROBE_SIDE * FS_PROBE_FLOATS];
    int cache_probe_nx, cache_probe_ny;
};

typedef struct {
    FsRng rng;
    uint32_t light_counter; /* van der Corput index for light selection (Section 3.3.3) */
    uint32_t place_counter; /* van der Corput index for voxel placement (Section 3.3.3) */
    float light_rotation;   /* Cranley-Patterson rotation of that sequence, per sample */
    uint64_t cache_lookups, cache_hits;
    struct FsSegment *segments; /* reference mode: scratch for one ray's voxel segments */
    size_t max_segments;
} FsSampler;

/* One cell's segment of a reference-mode ray, recorded for collision sampling: start ta
 * and length (m), optical depth tau, extinction st (the cell's, or the mean tau / len in
 * trilinear mode), scattering ss (the cell's, or at the segment's middle), the
 * transmittance to it. */
typedef struct FsSegment {
    double ta, len, tau, st, ss, T_in;
    FsSeg seg; /* the walker's segment it is part of */
    double light;  /* the cell's estimate of the light arriving there */
    double weight; /* the segment's share of the guided density: light sigma_s \int T */
} FsSegment;

/* ---------------------------------------------------------------- vector helpers */
/* Cancel is asked inside the loops whose count a setting can make huge (directions,
 * lights per step, in-scattering samples, path vertices, samples per pixel), so any pass
 * stops within a few shadow rays of work; the pixel being rendered keeps what it had. */
static inline int fs_cancelled(const FsRenderer *r) { return fs_atomic_load((volatile long *)&r->cancel) != 0; }

static inline double dot3(const double a[3], const double b[3]) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
static inline void normalize3(double a[3]) {
    double l = sqrt(dot3(a, a));
    if (l > 0) { a[0] /= l; a[1] /= l; a[2] /= l; }
}
static inline void cross3(const double a[3], const double b[3], double out[3]) {
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}
static inline float frac1(float x) { return x - floorf(x); }

/* Orthonormal basis with b3 = pivot (Section 3.4: basis1 = p x a, basis2 = basis1 x p). */
static inline void basis_from(const double p[3], double b1[3], double b2[3]) {
    double a[3] = {1, 0, 0};
    if (fabs(p[0]) > 0.9) { a[0] = 0; a[1] = 1; }
    cross3(p, a, b1);
    normalize3(b1);
    cross3(b1, p, b2);
}

static inline void to_world(const float local[3], const double pivot[3], double out[3]) {
    double b1[3], b2[3];
    basis_from(pivot, b1, b2);
    for (int a = 0; a < 3; ++a) out[a] = local[0] * b1[a] + local[1] * b2[a] + local[2] * pivot[a];
    normalize3(out);
}

static inline double hg_phase(double g, double cos_theta) { return fs_hg_pdf((float)g, (float)cos_theta); }

/* First index whose cumulative weight exceeds u times the total (n >= 1). */
static inline size_t cdf_search(const double *cdf, size_t n, double u) {
    size_t lo = 0, hi = n - 1;
    double target = u * cdf[n - 1];
    while (lo < hi) {
        size_t mid = (lo + hi) / 2;
        if (cdf[mid] > target) hi = mid;
        else lo = mid + 1;
    }
    return lo;
}

/* ---------------------------------------------------------------- light sources */
/* Distance along o + t dir to the first surface (DBL_MAX if none), and its triangle (-1). */
static inline double surface_distance(const FsRenderer *r, const double o[3], const double dir[3], int *tri) {
    double t = DBL_MAX;
    int hit = r->bvh ? fs_bvh_closest(r->bvh, o, dir, DBL_MAX, &t) : -1;
    if (tri) *tri = hit;
    return hit >= 0 ? t : DBL_MAX;
}

/* A direction about n with density cos / pi (Malley's method: a uniform point in the
 * unit disc lifted to the hemisphere). */
static inline void cosine_direction_uv(double u, double v, const double n[3], double out[3]) {
    double phi = 2.0 * FS_PI * v, rad = sqrt(u);
    float local[3] = {(float)(rad * cos(phi)), (float)(rad * sin(phi)), (float)sqrt(1.0 - u)};
    to_world(local, n, out);
}

static inline void cosine_direction(FsRng *rng, const double n[3], double out[3]) {
    double u = fs_rng_float(rng);
    cosine_direction_uv(u, fs_rng_float(rng), n, out);
}

static inline void sample_cosine(FsSampler *sp, const double n[3], double out[3]) { cosine_direction(&sp->rng, n, out); }

/* What a point does with light arriving from wi (pointing to the light): in the medium
 * the phase function towards -dir; on a surface with the normal n (facing the viewer)
 * the Lambertian cosine lobe max(0, n.wi) / pi, which times the albedo is f cos (Eq. S.2). */
static inline double response(double g, const double dir[3], const double *normal, const double wi[3]) {
    if (normal) {
        double c = dot3(normal, wi);
        return c > 0.0 ? c / FS_PI : 0.0;
    }
    return hg_phase(g, dot3(wi, dir)); /* light travels -wi, scatters to -dir */
}


static inline double power_heuristic(double pa, double pb) {
    double a = pa * pa, b = pb * pb;
    return a + b > 0 ? a / (a + b) : 0.0;
}

#define FS_IMP_LOG2 2
#define FS_IMP (1 << FS_IMP_LOG2)
#define FS_IMP_NEAR 0.5
#define FS_IMP_POWER 0.05
#define FS_IMP_MAX_ENTRIES ((size_t)1 << 25) /* cells x lights in the table: at most 128 MiB */

/* Luminance Y of linear sRGB (Rec. 709): the one measure of a light's power. */
static inline double fs_luminance(const float rgb[3]) { return 0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]; }
static inline double fs_luminance_rgb(const double rgb[3]) { return 0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]; }

/* The first sub-cell of cell v in the lighting cache's finer cells, or -1 where v is not cut. */
static inline long fs_sub_first(const FsRenderer *r, size_t v) {
    return r->cache_sub_of ? (long)r->cache_sub_of[v] - 1 : -1;
}

/* The importance table's row (cumulative over the lights) of the cell holding lattice cell
 * ijk of block b: each block has cells of its own, from its cell (0, 0, 0). */
static inline const float *importance_row_in(const FsRenderer *r, const FsBlock *b, const int ijk[3]) {
    const int i = ijk[0] - b->offset[0], j = ijk[1] - b->offset[1], k = ijk[2] - b->offset[2];
    size_t cell = b->imp_base + ((size_t)((i >> FS_IMP_LOG2) * b->ni[1] + (j >> FS_IMP_LOG2)) * b->ni[2] +
                                 (k >> FS_IMP_LOG2));
    return r->imp_cdf + cell * (size_t)r->n_lights;
}

/* The same for lattice cell ijk, which a block holds. */
static inline const float *importance_row(const FsRenderer *r, const int ijk[3]) {
    return importance_row_in(r, fs_block_of_cell(&r->grid, ijk), ijk);
}

/* The mixture at one point: its near lights, its cell's table row, and the shares. */
typedef struct {
    int ijk[3];              /* the point's lattice cell */
    int n_near, near_id[27];
    double near_w[27], near_total;
    const float *cdf;
    double cell_total, share_near, share_cell, share_power;
} FsMixture;

/* ---------------------------------------------------------------- thesis marcher */
/* A direction wi with density p(wi . dir), the phase function of the medium. */
static inline void sample_direction(const FsRenderer *r, FsSampler *sp, const double dir[3], double out[3]) {
    float local[3];
    fs_sample_hg(r->s.g, fs_rng_float(&sp->rng), fs_rng_float(&sp->rng), local);
    to_world(local, dir, out);
}

typedef struct {
    double emission[3], single[3], multiple[3];
    double surface[3];    /* light reflected by the first surface hit, times the transmittance to it */
    double transmittance;
    int blocked;
    int surface_hit;      /* the ray ended on a surface (at depth_m metres) */
    double depth_m;
} FsMarch;


/* The hit point o + t dir of a ray on triangle tri, pushed off the surface to the side
 * the ray came from, and the normal on that side. */
static inline void surface_point(const FsRenderer *r, const double o[3], const double dir[3], double t, int tri,
                                 double p[3],
                          double n[3]) {
    fs_bvh_normal(r->bvh, tri, dir, n);
    for (int a = 0; a < 3; ++a) p[a] = o[a] + t * dir[a];
    double eps = fs_bvh_offset(p);
    for (int a = 0; a < 3; ++a) p[a] += eps * n[a];
}

/* ---------------------------------------------------------------- across the files */
/* fs_grid.c */
double fs_transmittance_grid(const FsRenderer *r, const double o_in[3], const double dir[3], double dist);
double fs_transmittance(const FsRenderer *r, const double o_in[3], const double dir[3], double dist);
/* fs_lights.c */
void fs_lamps_inscatter(const FsRenderer *r, const double p[3], const double dir[3], double out[3], double g,
                        const double *normal);
int fs_light_voxel(const FsRenderer *r, int l, size_t *v, int ijk[3]);
void fs_inscatter_direct(const FsRenderer *r, FsSampler *sp, size_t v, const double p[3], const double dir[3],
                         double g, int selection, const double *normal, double out[3]);
/* fs_light_tables.c */
void fs_mixture_begin(const FsRenderer *r, const double p[3], FsMixture *c);
int fs_mixture_pick_light(const FsRenderer *r, const FsMixture *c, double u);
double fs_mixture_light_pmf(const FsMixture *c, int l);
int fs_build_near_fire(FsRenderer *r);
int fs_build_importance(FsRenderer *r, char *err, size_t err_len);
int fs_build_light_cdf(FsRenderer *r);
int fs_build_emitters(FsRenderer *r);
double fs_nee_pmf(const FsRenderer *r, const FsMixture *c, size_t v);
size_t fs_nee_pick(const FsRenderer *r, const FsMixture *c, double u);
/* fs_thesis.c */
void fs_shade_surface_thesis(const FsRenderer *r, FsSampler *sp, const double p[3], const double n[3],
                             const double dir[3], int tri, double out[3]);
void fs_march_thesis(const FsRenderer *r, FsSampler *sp, const double o[3], const double dir[3], int depth,
                     double t_max, FsMarch *out);
/* fs_cache.c, fs_cache_read.c: the lighting cache. Build: 0, 1 cancelled (nothing kept), -1 out of memory. */
int fs_build_cache(FsRenderer *r, uint64_t photons);
int fs_cache_linearise(FsRenderer *r);
float *fs_cache_noise_rows(FsRenderer *r, float **sub_rows);
void fs_cache_free(FsRenderer *r);
void fs_march_cached(const FsRenderer *r, const double o[3], const double dir[3], double t_max, int with_emission,
                     FsMarch *out);
void fs_shade_surface_cached(const FsRenderer *r, const double p[3], const double n[3], int tri, double out[3]);
/* The luminance of the same from the even less the odd photons (the surfaces' noise, Eq. C.6). */
double fs_shade_surface_noise(const FsRenderer *r, const double p[3], const double n[3], int tri);
void fs_cache_phi_at(const FsRenderer *r, size_t v, const double p[3], double single[3], double multiple[3]);
/* fs_reference.c */
void fs_trace_reference(const FsRenderer *r, FsSampler *sp, const double o_in[3], const double d_in[3],
                        FsMarch *out);

#endif
