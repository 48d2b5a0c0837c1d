/* The lighting cache (mode "cache", docs/theory.md "Lighting cache", Eqs. C.1-C.3): the
 * scattered light as a per-frame quantity. Light tracing from every emitter (the emitting
 * voxels by power, the lamps, the world) with an expected track-length estimate of the
 * fluence in each voxel, every scattering order at once; camera rays then integrate
 * j + S with S = sigma_s phi / (4 pi) exactly as emission alone, so scattering adds no
 * Monte-Carlo noise on the camera's side. This file traces the photons (fs_build_cache);
 * fs_cache_read.c turns their sums into what camera rays and surfaces read.
 *
 * References: the expected-value track-length estimator (Spanier & Gelbard 1969; as in
 * Jarosz et al. 2011, "A comprehensive theory of volumetric radiance estimation");
 * quasi-random photons (Keller 1996, "Quasi-Monte Carlo methods in computer graphics: the
 * global illumination problem"), Owen-scrambled Sobol' points (Burley 2020, "Practical
 * hash-based Owen scrambling").
 */
#include "fs_internal.h"

/* The scattered light as a per-frame quantity (docs/theory.md, "Lighting cache"): light
 * tracing from every emitter (the emitting voxels by power, the lamps, the world) with an
 * expected track-length estimate of the fluence in each voxel, every scattering order at
 * once. Each flight deposits w T_in (1 - e^{-tau}) / sigma_t in every voxel it crosses
 * (Eq. C.2: the expected track length, exact for the piecewise-constant voxel), then
 * ends, collides (probability 1 - T along the flight, at a point drawn from sigma_t T) or
 * reaches a surface; at a collision the weight takes the albedo sigma_s / sigma_t and a
 * direction from the phase function, at a surface the triangle's albedo and a cosine
 * direction. Camera rays then integrate j + S with S = sigma_s phi / (4 pi) (Eq. C.1, the
 * in-scattered radiance of an isotropic phase function) exactly as emission alone: no
 * Monte-Carlo noise from scattering on the camera's side.
 *
 * Deposits are added atomically as 64-bit fixed point (a quantum far below any deposit
 * that matters), and integer sums do not depend on the order the threads add in: the
 * cache is the same bits for any thread count. Photon i's numbers depend on (seed, i) alone:
 * its first ones a scrambled Sobol' point, the rest its own stream (FsPhotonDraws).
 *
 * BIASED: phi is each voxel's mean, so S is constant over a voxel (the light's variation
 * inside a voxel is lost, as in the thesis's voxel cache); with g != 0 the phase function's
 * dependence on the view direction is dropped (the isotropic average); noise of the
 * photons stays in the cache (a frozen pattern, not a per-pixel grain; measured after the
 * build, fs_render.c build_cache, which takes more photons where it is above cache_noise). */

#define FS_CACHE_BATCH 1024   /* photons per work item */
#define FS_CACHE_BITS 40      /* fixed point: the largest possible deposit is at most 2^40 quanta */
#define FS_CACHE_RR 0.1       /* Russian roulette below this share of the photon's first weight */
/* The sums per voxel: phi single RGB, phi multiple RGB, the luminance of phi single and
 * multiple from the odd-numbered photons alone, and where there are surfaces the luminance's
 * half-range fluxes (+x, -x, +y, -y, +z, -z: what a surface facing each way receives), of
 * all the photons and of the odd-numbered ones (the surfaces' noise, Eq. C.6). */
#define FS_SUM_ODD 6
#define FS_SUM_FLUX 8
#define FS_SUM_FLUX_ODD 14
#define FS_CACHE_SUMS_BARE 8
#define FS_CACHE_SUMS_LIT 20
#define FS_SUB_MOST_PER_CELL 1 /* the sub-cells in all at most as many as the grid's cells (else fewer cuts), */
#define FS_SUB_MOST_SMALL (1u << 19) /* or 2^19 on small grids: at most 112 bytes a cell more, or 59 MB */

typedef struct {
    FsSeg seg; /* the walker's segment (a cell, or a half cell in trilinear mode) */
    double t_in, len, tau_in, tau;
} FsCacheSeg;

typedef struct {
    FsRenderer *r;
    volatile long long *acc;  /* sums per voxel (FS_SUM_*) in quanta, added atomically */
    int sums;                 /* FS_CACHE_SUMS_LIT with surfaces, else FS_CACHE_SUMS_BARE */
    FsCacheSeg **segs;        /* per thread: one flight's voxels */
    size_t max_segs;
    double quantum;           /* W m per quantum */
    double *source_cdf;       /* fire, lamps..., world: cumulative luminance power */
    double *source_rgb;       /* their RGB power (W; the sun's per unit of its irradiance's area) */
    int n_sources;
    double radius, centre[3]; /* the grid's bounding sphere, for the sun and the world */
    uint64_t photons;
    volatile long long *acc_sub; /* FS_SUB_SUMS per sub-cell of the refined cells, or NULL */
    uint32_t sobol[FS_SOBOL_DIMS][32]; /* the photons' first draws (FsPhotonDraws) */
    uint32_t scramble[2][FS_SOBOL_DIMS]; /* their Owen scrambling's seed, per half and dimension */
} FsCacheJob;

/* A photon's random numbers. Its first FS_SOBOL_DIMS draws (the source, the point and the
 * direction it leaves in, its first collisions and scatterings) are a Sobol' point's,
 * Owen-scrambled per dimension; the rest come from its own PCG stream. The even- and
 * odd-numbered photons are two independent scramblings of the points 0 .. N/2 - 1 (photon
 * i is point i / 2 of half i % 2), so the two halves stay independent estimates and their
 * difference still measures the whole cache's noise (Eq. C.6). Each point is uniform, so
 * the cache's mean is the same; the points fill the emitters and directions evenly, which
 * is what lowers the frozen noise. */
typedef struct {
    FsRng rng;
    const uint32_t (*v)[32];
    const uint32_t *scramble; /* the half's seeds, one per dimension */
    uint32_t index;
    int dim;
} FsPhotonDraws;

static inline double photon_u(FsPhotonDraws *p) {
    if (p->dim < FS_SOBOL_DIMS) {
        const uint32_t x = fs_owen_scramble(fs_sobol(p->v[p->dim], p->index), p->scramble[p->dim]);
        ++p->dim;
        return fs_u32_to_unit(x);
    }
    return fs_rng_float(&p->rng);
}

/* The cells cut finer (fs_cache_sub.h): where the light changes fast, in and beside the
 * fire (a cell that emits or has a face neighbour that does) where something scatters.
 * Sets r->cache_sub_of and r->cache_n_sub; nothing at cache_refine 1. -1: out of memory. */
static int choose_refined(FsRenderer *r) {
    const FsGrid *g = &r->grid;
    const int R = r->s.cache_refine;
    free(r->cache_sub_of);
    r->cache_sub_of = NULL;
    r->cache_refine = R;
    r->cache_n_sub = 0;
    if (R <= 1 || !g->emits) return 0;
    /* 0 where a cell is not cut: calloc's untouched pages cost nothing in empty space */
    int32_t *sub_of = (int32_t *)calloc(g->n_voxels, sizeof(int32_t));
    if (!sub_of) return -1;
    size_t slots = 0;
    FS_FOR_RUN_CELLS(g, rs, v) {
        const FsBlock *b = &g->blocks[rs.run.block];
        int near = g->emits[v];
        const int c[3] = {rs.run.i, rs.run.j, fs_run_k(&rs.run, v)};
        for (int a = 0; a < 3 && !near; ++a)
            for (int side = -1; side <= 1 && !near; side += 2) {
                int n[3] = {c[0], c[1], c[2]};
                n[a] += side;
                if (n[a] >= 0 && n[a] < b->n[a]) near = g->emits[fs_block_index(b, n[0], n[1], n[2])];
            }
        if (near && g->sigma_s[v] > 0 && !fs_cell_solid(g, v) && slots + (size_t)R * R * R < (size_t)INT32_MAX) {
            sub_of[v] = (int32_t)slots + 1;
            slots += (size_t)R * R * R;
        }
    }
    /* bounded memory (48 bytes a sub-cell while building, 112 while its noise is measured): at most
     * FS_SUB_MOST_PER_CELL sub-cells per cell of the grid, or FS_SUB_MOST_SMALL, else fewer
     * cuts per axis */
    const size_t refined = slots / ((size_t)R * R * R), per_cell = FS_SUB_MOST_PER_CELL * g->n_voxels;
    const size_t most = per_cell > FS_SUB_MOST_SMALL ? per_cell : FS_SUB_MOST_SMALL;
    int fit = R;
    while (fit > 1 && refined * fit * fit * fit > most) --fit;
    if (fit != R) {
        FS_FOR_RUN_CELLS(g, rs, v) {
            if (sub_of[v]) sub_of[v] = (int32_t)((sub_of[v] - 1) / (R * R * R) * (fit * fit * fit)) + 1;
        }
        r->cache_refine = fit;
        slots = refined * fit * fit * fit;
        if (fit == 1) { free(sub_of); sub_of = NULL; slots = 0; }
    }
    r->cache_sub_of = sub_of;
    r->cache_n_sub = slots;
    return 0;
}

static void sample_sphere(FsPhotonDraws *rng, double w[3]) {
    double z = 1.0 - 2.0 * photon_u(rng), phi = 2.0 * FS_PI * photon_u(rng);
    double s = sqrt(fmax(0.0, 1.0 - z * z));
    w[0] = s * cos(phi), w[1] = s * sin(phi), w[2] = z;
}

/* A uniform point on the disc of radius R perpendicular to w through c. */
static void sample_disc(FsPhotonDraws *rng, const double c[3], const double w[3], double R, double out[3]) {
    double b1[3], b2[3];
    basis_from(w, b1, b2);
    double rad = R * sqrt(photon_u(rng)), phi = 2.0 * FS_PI * photon_u(rng);
    for (int a = 0; a < 3; ++a) out[a] = c[a] + rad * (cos(phi) * b1[a] + sin(phi) * b2[a]);
}

/* Luminance power (W) of source s: the fire (s = 0), lamp s - 1, the world (last). The
 * share of photons each gets; the photon's weight corrects for it, so any positive
 * share is unbiased and these only set the noise. */
static double cache_source_power(const FsCacheJob *job, int s, double rgb_out[3]) {
    const FsRenderer *r = job->r;
    double volume = r->grid.d[0] * r->grid.d[1] * r->grid.d[2];
    rgb_out[0] = rgb_out[1] = rgb_out[2] = 0.0;
    if (s == 0) {
        /* 4 pi j V per voxel; emit_cdf sums each voxel's luminance of j */
        if (r->n_emit == 0) return 0.0;
        for (size_t e = 0; e < r->n_emit; ++e)
            for (int a = 0; a < 3; ++a) rgb_out[a] += 4.0 * FS_PI * volume * r->grid.emission[3 * r->emit_voxel[e] + a];
        return 4.0 * FS_PI * volume * r->emit_cdf[r->n_emit - 1];
    }
    if (s <= r->n_lamps) {
        const FsLamp *lamp = &r->lamps[s - 1];
        double solid_angle = 4.0 * FS_PI;
        if (lamp->type == FS_LAMP_SPOT) solid_angle = 2.0 * FS_PI * (1.0 - lamp->cos_outer);
        else if (lamp->type == FS_LAMP_AREA) solid_angle = FS_PI; /* integral of cos over the hemisphere */
        else if (lamp->type == FS_LAMP_SUN) solid_angle = FS_PI * job->radius * job->radius; /* an area */
        for (int a = 0; a < 3; ++a) rgb_out[a] = solid_angle * lamp->rgb[a];
        return fs_luminance_rgb(rgb_out);
    }
    if (r->world) {
        /* every direction through the disc of the bounding sphere: 4 pi x pi R^2 x L */
        double k = 4.0 * FS_PI * FS_PI * job->radius * job->radius;
        for (int a = 0; a < 3; ++a) rgb_out[a] = k * r->s.background[a];
        return fs_luminance_rgb(rgb_out);
    }
    return 0.0;
}

/* The nearest number of quanta: llround, inline (a deposit is never near 2^63). */
static inline long long to_quanta(double x) { return (long long)(x >= 0.0 ? x + 0.5 : x - 0.5); }

/* A photon's weight in quanta per metre of track: RGB and its luminance. */
typedef struct {
    double rgb[3], lum;
} FsWeightQ;

/* The deposits of one track length (m) in voxel v: phi of the order's RGB (single at 0,
 * multiple at 3); for the odd-numbered photons, the order's luminance (FS_SUM_ODD); with
 * surfaces, the half-range fluxes H = \int L max(0, +-w_a) dw of the luminance (every order;
 * FS_SUM_FLUX, two per axis, the one the direction's sign picks), the irradiance of a
 * surface facing the other way (Eq. C.5). Integer additions commute, so the threads'
 * atomic adds give the same sum in any order. */
static inline void cache_deposit(volatile long long *acc, int sums, size_t v, int order, const FsWeightQ *wq,
                                 const double dir[3], double track, int odd) {
    volatile long long *cell = acc + (size_t)sums * v;
    for (int a = 0; a < 3; ++a) {
        const long long q = to_quanta(wq->rgb[a] * track);
        if (q) fs_atomic_add64(cell + (order ? 3 : 0) + a, q);
    }
    const double l = wq->lum * track;
    /* one half of the photons apart: the two halves' difference is the cache's own noise
     * (fs_cache_noise_rows), measured rather than modelled */
    if (odd) {
        const long long q = to_quanta(l);
        if (q) fs_atomic_add64(cell + FS_SUM_ODD + (order ? 1 : 0), q);
    }
    if (sums > FS_SUM_FLUX)
        for (int a = 0; a < 3; ++a) {
            const long long q = to_quanta(l * fabs(dir[a]));
            if (!q) continue;
            const int bin = 2 * a + (dir[a] < 0.0);
            fs_atomic_add64(cell + FS_SUM_FLUX + bin, q);
            if (odd) fs_atomic_add64(cell + FS_SUM_FLUX_ODD + bin, q);
        }
}

/* A flight's chord [ta, tb] through refined cell v (its walker segment seg, extinction st,
 * transmittance T_in to it): the expected track length in each sub-cell it crosses
 * (Eq. C.2, piece by piece of the cell's one medium; in trilinear mode of the half cell's
 * mean extinction, as the cell's own deposit), the transmittance carried from piece to
 * piece (one expm1 a piece). */
static void deposit_sub(const FsCacheJob *job, size_t v, const FsSeg *seg, const double o[3], const double dir[3],
                        double T_in, double st, int order, const FsWeightQ *wq, int odd) {
    const FsRenderer *r = job->r;
    double lo[3];
    fs_seg_cell_lo(&r->grid, seg, lo);
    FsSubWalk sw;
    fs_sub_begin(lo, r->grid.d, r->cache_refine, o, dir, seg->ta, seg->tb, &sw);
    double sa, sb, T = T_in;
    int index;
    volatile long long *first = job->acc_sub + FS_SUB_SUMS * (size_t)fs_sub_first(r, v);
    while (fs_sub_next(&sw, &sa, &sb, &index)) {
        const double len = sb - sa, x = st * len, em = expm1(-x);
        const long long q = to_quanta(wq->lum * T * transmittance_integral_em(x, len, em));
        if (q) {
            volatile long long *row = first + FS_SUB_SUMS * (size_t)index;
            fs_atomic_add64(row + order, q);
            if (odd) fs_atomic_add64(row + 2 + order, q);
        }
        T *= 1.0 + em;
    }
}

/* A coordinate along axis a of a point emitted by cell c: uniform in the cell (nearest),
 * or from the cell's trilinear basis function, the tent of half-width d about its centre
 * (the sum of two uniforms), whose part beyond an outer centre of its block is the clamped edge value:
 * uniform between that centre and the grid's face (the same mass, d / 2). Exact: the
 * trilinear emission field is the sum of each cell's j times its basis function. */
static double emission_point(const FsGrid *g, const FsBlock *b, int c, int a, FsPhotonDraws *rng) {
    const double lo = g->lo[a], d = g->d[a];
    if (g->interpolation != FS_INTERP_TRILINEAR) return lo + (c + photon_u(rng)) * d;
    double x = photon_u(rng) + photon_u(rng) - 1.0; /* the tent on [-1, 1] */
    /* the clamped edges are the cell's block's (the interpolation stays within a block) */
    if (c == b->offset[a] && x < 0.0) x = -0.5 * photon_u(rng);
    if (c == b->offset[a] + b->n[a] - 1 && x > 0.0) x = 0.5 * photon_u(rng);
    return lo + (c + 0.5 + x) * d;
}

/* One photon: its source, then flights until it leaves, is absorbed or dies by roulette. */
static void cache_photon(const FsCacheJob *job, uint64_t index, volatile long long *acc, FsCacheSeg *segs) {
    const FsRenderer *r = job->r;
    FsPhotonDraws rng = {.v = job->sobol, .scramble = job->scramble[index & 1], .index = (uint32_t)(index >> 1)};
    fs_rng_seed(&rng.rng, r->s.seed ^ 0xcace5eedu, (uint32_t)index, (uint32_t)(index >> 32));
    /* the source, by luminance power */
    double total = job->source_cdf[job->n_sources - 1], u = photon_u(&rng) * total;
    int s = 0;
    while (s < job->n_sources - 1 && job->source_cdf[s] <= u) ++s;
    double pmf = (job->source_cdf[s] - (s ? job->source_cdf[s - 1] : 0.0)) / total;
    double o[3], dir[3], w[3];
    const double *power = job->source_rgb + 3 * s;
    const double per_photon = 1.0 / ((double)job->photons * pmf);
    if (s == 0) {
        /* an emitting voxel by luminance, a uniform point in it, a uniform direction */
        double ue = photon_u(&rng) * r->emit_cdf[r->n_emit - 1];
        size_t e = cdf_search(r->emit_cdf, r->n_emit, ue / r->emit_cdf[r->n_emit - 1]);
        size_t v = r->emit_voxel[e];
        double y = r->emit_cdf[e] - (e ? r->emit_cdf[e - 1] : 0.0);
        int ijk[3];
        const FsBlock *blk = fs_cell_coords(&r->grid, v, ijk);
        for (int a = 0; a < 3; ++a) o[a] = emission_point(&r->grid, blk, ijk[a], a, &rng);
        sample_sphere(&rng, dir);
        /* weight: this voxel's 4 pi j V over (photons x pmf of the fire x pmf of the voxel) */
        double fire_lum = r->emit_cdf[r->n_emit - 1];
        const double volume = r->grid.d[0] * r->grid.d[1] * r->grid.d[2];
        for (int a = 0; a < 3; ++a) w[a] = 4.0 * FS_PI * volume * r->grid.emission[3 * v + a] * fire_lum / y * per_photon;
    } else if (s <= r->n_lamps) {
        const FsLamp *lamp = &r->lamps[s - 1];
        double axis[3] = {lamp->direction[0], lamp->direction[1], lamp->direction[2]};
        normalize3(axis);
        double falloff = 1.0;
        if (lamp->type == FS_LAMP_SUN) {
            sample_disc(&rng, job->centre, axis, job->radius, o);
            for (int a = 0; a < 3; ++a) { o[a] -= 1.01 * job->radius * axis[a]; dir[a] = axis[a]; }
        } else {
            for (int a = 0; a < 3; ++a) o[a] = lamp->position[a];
            if (lamp->type == FS_LAMP_POINT) {
                sample_sphere(&rng, dir);
            } else if (lamp->type == FS_LAMP_SPOT) {
                /* uniform in the cone, the blend as a weight (as lamps_inscatter) */
                double c = 1.0 - photon_u(&rng) * (1.0 - lamp->cos_outer);
                double sn = sqrt(fmax(0.0, 1.0 - c * c)), phi = 2.0 * FS_PI * photon_u(&rng);
                double b1[3], b2[3];
                basis_from(axis, b1, b2);
                for (int a = 0; a < 3; ++a) dir[a] = c * axis[a] + sn * (cos(phi) * b1[a] + sin(phi) * b2[a]);
                if (c < lamp->cos_inner && lamp->cos_inner > lamp->cos_outer) {
                    double x = (c - lamp->cos_outer) / (lamp->cos_inner - lamp->cos_outer);
                    falloff = x * x * (3.0 - 2.0 * x);
                }
            } else {
                const double radial = photon_u(&rng); /* area: I0 cos theta, so weight pi I0 */
                cosine_direction_uv(radial, photon_u(&rng), axis, dir);
            }
        }
        for (int a = 0; a < 3; ++a) w[a] = falloff * power[a] * per_photon;
    } else {
        /* the world: a direction, and a point on the bounding sphere's disc across it */
        sample_sphere(&rng, dir);
        sample_disc(&rng, job->centre, dir, job->radius, o);
        for (int a = 0; a < 3; ++a) { o[a] -= 1.01 * job->radius * dir[a]; w[a] = power[a] * per_photon; }
    }
    const double w_first = fs_luminance_rgb(w) > 0 ? fs_luminance_rgb(w) : 1.0;
    /* flight k is the light after k scatterings; the camera's read scatters it once more: a
     * path of k + 2 segments, within max_depth as the reference estimator counts them */
    for (int order = 0; order + 2 <= r->s.max_depth && !fs_cancelled(r); ++order) {
        double t0, t1;
        int tri = -1;
        double t_surf = DBL_MAX;
        if (r->bvh) {
            double th;
            tri = fs_bvh_closest(r->bvh, o, dir, DBL_MAX, &th);
            if (tri >= 0) t_surf = th;
        }
        size_t n_seg = 0;
        double tau = 0.0, T_in = 1.0; /* T_in = e^{-tau}, carried from voxel to voxel */
        int absorbed = 0;
        FsWeightQ wq = {{w[0] / job->quantum, w[1] / job->quantum, w[2] / job->quantum},
                        fs_luminance_rgb(w) / job->quantum};
        if (box_hit(r->grid.lo, r->grid.hi, o, dir, &t0, &t1) && t1 > (t0 > 0 ? t0 : 0)) {
            if (t0 < 0) t0 = 0;
            if (t1 > t_surf) t1 = t_surf;
            if (t1 > t0) {
                FsWalk walk;
                FsSeg seg;
                fs_walk_begin(&r->grid, o, dir, t0, t1, &walk);
                while (n_seg < job->max_segs && fs_walk_next(&r->grid, o, dir, &walk, &seg)) {
                    if (seg.v == FS_NO_VOXEL) continue; /* an empty brick: nothing there scatters */
                    const size_t v = seg.v;
                    if (fs_cell_solid(&r->grid, v)) { absorbed = 1; break; }
                    const double len = seg.tb - seg.ta, tau_seg = fs_segment_tau(&r->grid, &seg, o, dir, seg.ta, len);
                    /* Eq. C.2: the expected track length in this voxel (also where nothing
                     * scatters: the fluence is smooth there and camera rays interpolate it).
                     * BIASED in trilinear mode: the half cell's mean extinction (second order
                     * in its variation across a half cell). */
                    const double em = expm1(-tau_seg);
                    cache_deposit(acc, job->sums, v, order > 0, &wq, dir,
                                  T_in * transmittance_integral_em(tau_seg, len, em), (int)(index & 1));
                    if (job->acc_sub && fs_sub_first(r, v) >= 0)
                        deposit_sub(job, v, &seg, o, dir, T_in, tau_seg / len, order > 0, &wq, (int)(index & 1));
                    if (tau_seg > 0) {
                        segs[n_seg++] = (FsCacheSeg){seg, seg.ta, len, tau, tau_seg};
                        tau += tau_seg;
                        T_in *= 1.0 + em;
                        if (tau > FS_TAU_MAX) break;
                    }
                }
            }
        }
        double T = tau > FS_TAU_MAX ? 0.0 : exp(-tau);
        /* the event at the end of this flight: a collision, the surface, or gone */
        double uc = photon_u(&rng);
        if (uc < 1.0 - T && n_seg > 0) {
            /* a collision at the optical depth -ln(1 - uc) (uc < 1 - T: inside the flight) */
            double tau_c = -log1p(-uc);
            size_t k = 0;
            while (k + 1 < n_seg && segs[k].tau_in + segs[k].tau < tau_c) ++k;
            const FsCacheSeg *sg = &segs[k];
            /* the point, by the segment's mean extinction (exact in nearest mode) */
            double st = r->grid.interpolation == FS_INTERP_TRILINEAR ? sg->tau / sg->len : r->grid.sigma_t[sg->seg.v];
            double t = sg->t_in + fmin(fmax((tau_c - sg->tau_in) / st, 0.0), sg->len);
            double st_here = fs_seg_value(&r->grid, r->grid.sigma_t, 1, 0, &sg->seg, o, dir, t);
            double albedo = st_here > 0 ? fs_seg_value(&r->grid, r->grid.sigma_s, 1, 0, &sg->seg, o, dir, t) / st_here
                                        : 0.0;
            if (albedo > 1.0) albedo = 1.0;
            if (!(albedo > 0)) return;
            for (int a = 0; a < 3; ++a) { o[a] += t * dir[a]; w[a] *= albedo; }
            float local[3];
            const float cosine_draw = (float)photon_u(&rng); /* two statements: the draws' order is fixed */
            fs_sample_hg(r->s.g, cosine_draw, (float)photon_u(&rng), local);
            double nd[3];
            to_world(local, dir, nd);
            for (int a = 0; a < 3; ++a) dir[a] = nd[a];
        } else if (!absorbed && tri >= 0 && t_surf < DBL_MAX) {
            double p[3], n[3];
            surface_point(r, o, dir, t_surf, tri, p, n);
            const float *rho = r->albedo + 3 * (size_t)tri;
            for (int a = 0; a < 3; ++a) { o[a] = p[a]; w[a] *= rho[a]; }
            /* Lambertian: a cosine direction about the normal facing the photon, weight x albedo */
            const double radial = photon_u(&rng);
            cosine_direction_uv(radial, photon_u(&rng), n, dir);
        } else {
            return;
        }
        /* Russian roulette on the weight (unbiased: survivors carry 1 / q) */
        double l = fs_luminance_rgb(w);
        if (!(l > 0)) return;
        if (l < FS_CACHE_RR * w_first) {
            double q = l / (FS_CACHE_RR * w_first);
            if (photon_u(&rng) >= q) return;
            for (int a = 0; a < 3; ++a) w[a] /= q;
        }
    }
}

static void cache_batch(void *context, int batch, int thread) {
    FsCacheJob *job = (FsCacheJob *)context;
    uint64_t first = (uint64_t)batch * FS_CACHE_BATCH, last = first + FS_CACHE_BATCH;
    if (last > job->photons) last = job->photons;
    for (uint64_t i = first; i < last && !fs_cancelled(job->r); ++i) cache_photon(job, i, job->acc, job->segs[thread]);
}

/* Builds r->cache_single and r->cache_multiple (W/(m3 sr) per voxel, RGB) from `photons`
 * photons, and r->cache_half (per voxel the luminance of both orders from the odd-numbered
 * photons alone, same units). 0: built, 1: cancelled (nothing kept), -1: out of memory. */
int fs_build_cache(FsRenderer *r, uint64_t photons) {
    const size_t n = r->grid.n_voxels;
    int threads = r->s.threads > 0 ? r->s.threads : fs_cpu_count();
    FsCacheJob job;
    memset(&job, 0, sizeof(job));
    job.r = r;
    job.photons = photons;
    fs_sobol_matrices(job.sobol);
    for (uint32_t half = 0; half < 2; ++half) {
        const uint32_t base = fs_hash32(r->s.seed ^ 0x50b01u ^ fs_hash32(half));
        for (uint32_t d = 0; d < FS_SOBOL_DIMS; ++d) job.scramble[half][d] = fs_hash32(base ^ fs_hash32(d + 0x9e3779b9u));
    }
    /* a flight crosses at most nx + ny + nz cells (twice as many half cells in trilinear mode) */
    job.max_segs = (((size_t)r->grid.n[0] + r->grid.n[1] + r->grid.n[2]) << (r->grid.interpolation == FS_INTERP_TRILINEAR)) + 4;
    job.n_sources = r->n_lamps + 2;
    double diag2 = 0.0;
    for (int a = 0; a < 3; ++a) {
        job.centre[a] = 0.5 * (r->grid.lo[a] + r->grid.hi[a]);
        diag2 += (r->grid.hi[a] - r->grid.lo[a]) * (r->grid.hi[a] - r->grid.lo[a]);
    }
    job.radius = 0.5 * sqrt(diag2);
    int status = -1;
    job.source_cdf = (double *)malloc((size_t)job.n_sources * sizeof(double));
    job.source_rgb = (double *)malloc(3 * (size_t)job.n_sources * sizeof(double));
    job.sums = r->bvh ? FS_CACHE_SUMS_LIT : FS_CACHE_SUMS_BARE; /* no surfaces, no fluxes to read */
    job.acc = (volatile long long *)calloc((size_t)job.sums * n, sizeof(long long));
    job.segs = (FsCacheSeg **)calloc((size_t)threads, sizeof(FsCacheSeg *));
    float *single = (float *)calloc(3 * n, sizeof(float)), *multiple = (float *)calloc(3 * n, sizeof(float));
    float *flux = r->bvh ? (float *)calloc(12 * n, sizeof(float)) : NULL, *half = (float *)calloc(2 * n, sizeof(float));
    float *sub_phi = NULL;
    if (!job.source_cdf || !job.source_rgb || !job.acc || !job.segs || !single || !multiple || (r->bvh && !flux) ||
        !half)
        goto done;
    if (choose_refined(r)) goto done;
    if (r->cache_n_sub) {
        job.acc_sub = (volatile long long *)calloc(FS_SUB_SUMS * r->cache_n_sub, sizeof(long long));
        sub_phi = (float *)calloc(FS_SUB_SUMS * r->cache_n_sub, sizeof(float));
        if (!job.acc_sub || !sub_phi) goto done;
    }
    double total = 0.0, largest = 0.0, rgb[3];
    for (int s = 0; s < job.n_sources; ++s) {
        double p = cache_source_power(&job, s, rgb);
        for (int a = 0; a < 3; ++a) job.source_rgb[3 * s + a] = rgb[a];
        total += p > 0 ? p : 0.0;
        job.source_cdf[s] = total;
        for (int a = 0; a < 3; ++a) largest = fmax(largest, rgb[a]);
    }
    if (!(total > 0)) { /* nothing shines: nothing scatters */
        status = 0;
        goto keep;
    }
    /* The largest deposit: a photon's weight (at most about the brightest source's power,
     * times the share roulette leaves it, over its pmf) times the longest chord of a voxel. */
    double chord = sqrt(r->grid.d[0] * r->grid.d[0] + r->grid.d[1] * r->grid.d[1] + r->grid.d[2] * r->grid.d[2]);
    double w_max = 0.0;
    for (int s = 0; s < job.n_sources; ++s) {
        double p = job.source_cdf[s] - (s ? job.source_cdf[s - 1] : 0.0);
        if (p > 0) w_max = fmax(w_max, largest / (p / total) / (double)job.photons);
    }
    /* a fire voxel's colour can exceed its luminance share: bound by the reddest voxel */
    double ratio = 1.0;
    for (size_t e = 0; e < r->n_emit; ++e) {
        size_t v = r->emit_voxel[e];
        double y = r->emit_cdf[e] - (e ? r->emit_cdf[e - 1] : 0.0);
        for (int a = 0; a < 3; ++a) if (y > 0) ratio = fmax(ratio, r->grid.emission[3 * v + a] / y);
    }
    /* 2^bits quanta for the largest deposit, and room in 63 bits for 16 such deposits per
     * photon in one voxel: fewer bits when the photons are many. */
    int bits = 59 - (int)ceil(log2((double)job.photons + 1.0));
    if (bits > FS_CACHE_BITS) bits = FS_CACHE_BITS;
    job.quantum = w_max * ratio * 4.0 * chord / ldexp(1.0, bits);
    for (int t = 0; t < threads; ++t)
        if (!(job.segs[t] = (FsCacheSeg *)malloc(job.max_segs * sizeof(FsCacheSeg)))) goto done;
    int batches = (int)((job.photons + FS_CACHE_BATCH - 1) / FS_CACHE_BATCH);
    fs_parallel_for(batches, threads, cache_batch, &job);
    if (fs_cancelled(r)) { status = 1; goto done; }
    /* phi / (4 pi) per voxel, phi = the deposits / V; S = sigma_s phi / (4 pi) (Eq. C.1) is
     * formed along the camera ray, where phi is interpolated */
    const double volume = r->grid.d[0] * r->grid.d[1] * r->grid.d[2];
    const double k = job.quantum / (4.0 * FS_PI * volume);
    FS_FOR_RUN_CELLS(&r->grid, rs, v) { /* photons deposit nowhere else; the rest stays untouched zero pages */
        const volatile long long *sums = job.acc + (size_t)job.sums * v;
        for (int a = 0; a < job.sums; ++a) {
            float value = (float)(k * (double)sums[a]);
            if (a < 3) single[3 * v + a] = value;
            else if (a < FS_SUM_ODD) multiple[3 * v + a - 3] = value;
            else if (a < FS_SUM_FLUX) half[2 * v + a - FS_SUM_ODD] = value;
            else flux[12 * v + a - FS_SUM_FLUX] = value; /* all the photons' six, then the odd ones' */
        }
    }
    /* the sub-cells: r^3 times the density of their cell's share */
    const double k_sub = k * r->cache_refine * r->cache_refine * r->cache_refine;
    for (size_t u = 0; u < r->cache_n_sub; ++u) {
        const volatile long long *sums = job.acc_sub + FS_SUB_SUMS * u;
        for (int a = 0; a < FS_SUB_SUMS; ++a) sub_phi[FS_SUB_SUMS * u + a] = (float)(k_sub * (double)sums[a]);
    }
    r->cache_sub_phi = sub_phi;
    sub_phi = NULL;
keep:
    r->cache_single = single;
    r->cache_multiple = multiple;
    r->cache_flux = flux;
    r->cache_half = half;
    single = multiple = flux = half = NULL;
    status = 0;
done:
    free(single);
    free(multiple);
    free(flux);
    free(half);
    free(sub_phi);
    for (int t = 0; t < threads && job.segs; ++t) free(job.segs[t]);
    free((void *)job.acc);
    free((void *)job.acc_sub);
    free(job.segs);
    free(job.source_cdf);
    free(job.source_rgb);
    return status;
}

