/* The lighting cache (mode "cache", docs/theory.md "Lighting cache", Eqs. C.1-C.3): the
 * scattered light as a per-frame quantity. Light tracing from every emitter (the emitting
 * voxels by power, the lamps, the world) with an expected track-length estimate of the
 * fluence in each voxel, every scattering order at once; camera rays then integrate
 * j + S with S = sigma_s phi / (4 pi) exactly as emission alone, so scattering adds no
 * Monte-Carlo noise on the camera's side.
 *
 * References: the expected-value track-length estimator (Spanier & Gelbard 1969; as in
 * Jarosz et al. 2011, "A comprehensive theory of volumetric radiance estimation"); the
 * limited linear reconstruction inside a cell (van Leer 1979).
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
 * cache is the same bits for any thread count. Photon i draws from its own stream (seed, i).
 *
 * BIASED: phi is each voxel's mean, so S is constant over a voxel (the light's variation
 * inside a voxel is lost, as in the thesis's voxel cache); with g != 0 the phase function's
 * dependence on the view direction is dropped (the isotropic average); noise of the
 * photons stays in the cache (a frozen pattern, not a per-pixel grain). */

#define FS_CACHE_BATCH 1024   /* photons per work item */
#define FS_CACHE_BITS 40      /* fixed point: the largest possible deposit is at most 2^40 quanta */
#define FS_CACHE_RR 0.1       /* Russian roulette below this share of the photon's first weight */
#define FS_CACHE_SUMS 9       /* per voxel: phi single RGB, phi multiple RGB, the flux vector of the luminance */

typedef struct {
    FsSeg seg; /* the walker's segment (a cell, or a half cell in trilinear mode) */
    double t_in, len, tau_in, tau;
} FsCacheSeg;

typedef struct {
    FsRenderer *r;
    volatile long long *acc;  /* FS_CACHE_SUMS per voxel (single RGB, multiple RGB, the luminance's flux
                               * vector) in quanta, added atomically */
    FsCacheSeg **segs;        /* per thread: one flight's voxels */
    size_t max_segs;
    double quantum;           /* W m per quantum */
    double *source_cdf;       /* fire, lamps..., world: cumulative luminance power */
    double *source_rgb;       /* their RGB power (W; the sun's per unit of its irradiance's area) */
    int n_sources;
    double radius, centre[3]; /* the grid's bounding sphere, for the sun and the world */
    uint64_t photons;
} FsCacheJob;

static inline double lum3(const double c[3]) { return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]; }

static void sample_sphere(FsRng *rng, double w[3]) {
    double z = 1.0 - 2.0 * fs_rng_float(rng), phi = 2.0 * FS_PI * fs_rng_float(rng);
    double s = sqrt(fmax(0.0, 1.0 - z * z));
    w[0] = s * cos(phi), w[1] = s * sin(phi), w[2] = z;
}

/* A uniform point on the disc of radius R perpendicular to w through c. */
static void sample_disc(FsRng *rng, const double c[3], const double w[3], double R, double out[3]) {
    double b1[3], b2[3];
    basis_from(w, b1, b2);
    double rad = R * sqrt(fs_rng_float(rng)), phi = 2.0 * FS_PI * fs_rng_float(rng);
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
        return lum3(rgb_out);
    }
    if (r->world) {
        /* every direction through the disc of the bounding sphere: 4 pi x pi R^2 x L */
        double k = 4.0 * FS_PI * FS_PI * job->radius * job->radius;
        for (int a = 0; a < 3; ++a) rgb_out[a] = k * r->s.background[a];
        return lum3(rgb_out);
    }
    return 0.0;
}

/* Integer additions commute, so the threads' atomic adds give the same sum in any order. */
static inline void cache_deposit(volatile long long *acc, size_t v, int order, const double w[3], const double dir[3],
                                 double track, double quantum) {
    volatile long long *cell = acc + FS_CACHE_SUMS * v;
    for (int a = 0; a < 3; ++a) {
        long long q = llround(w[a] * track / quantum);
        if (q) fs_atomic_add64(cell + (order ? 3 : 0) + a, q);
    }
    /* the net flux F = \int L w dw (of the luminance), every order: the surfaces' irradiance */
    const double l = lum3(w) * track / quantum;
    for (int a = 0; a < 3; ++a) {
        long long q = llround(l * dir[a]);
        if (q) fs_atomic_add64(cell + 6 + a, q);
    }
}

/* A coordinate along axis a of a point emitted by cell c: uniform in the cell (nearest),
 * or from the cell's trilinear basis function, the tent of half-width d about its centre
 * (the sum of two uniforms), whose part beyond an outer centre of its block is the clamped edge value:
 * uniform between that centre and the grid's face (the same mass, d / 2). Exact: the
 * trilinear emission field is the sum of each cell's j times its basis function. */
static double emission_point(const FsGrid *g, const FsBlock *b, int c, int a, FsRng *rng) {
    const double lo = g->lo[a], d = g->d[a];
    if (g->interpolation != FS_INTERP_TRILINEAR) return lo + (c + fs_rng_float(rng)) * d;
    double x = fs_rng_float(rng) + fs_rng_float(rng) - 1.0; /* the tent on [-1, 1] */
    /* the clamped edges are the cell's block's (the interpolation stays within a block) */
    if (c == b->offset[a] && x < 0.0) x = -0.5 * fs_rng_float(rng);
    if (c == b->offset[a] + b->n[a] - 1 && x > 0.0) x = 0.5 * fs_rng_float(rng);
    return lo + (c + 0.5 + x) * d;
}

/* One photon: its source, then flights until it leaves, is absorbed or dies by roulette. */
static void cache_photon(const FsCacheJob *job, uint64_t index, volatile long long *acc, FsCacheSeg *segs) {
    const FsRenderer *r = job->r;
    FsRng rng;
    fs_rng_seed(&rng, r->s.seed ^ 0xcace5eedu, (uint32_t)index, (uint32_t)(index >> 32));
    /* the source, by luminance power */
    double total = job->source_cdf[job->n_sources - 1], u = fs_rng_float(&rng) * total;
    int s = 0;
    while (s < job->n_sources - 1 && job->source_cdf[s] <= u) ++s;
    double pmf = (job->source_cdf[s] - (s ? job->source_cdf[s - 1] : 0.0)) / total;
    double o[3], dir[3], w[3];
    const double *power = job->source_rgb + 3 * s;
    const double per_photon = 1.0 / ((double)job->photons * pmf);
    if (s == 0) {
        /* an emitting voxel by luminance, a uniform point in it, a uniform direction */
        double ue = fs_rng_float(&rng) * r->emit_cdf[r->n_emit - 1];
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
                double c = 1.0 - fs_rng_float(&rng) * (1.0 - lamp->cos_outer);
                double sn = sqrt(fmax(0.0, 1.0 - c * c)), phi = 2.0 * FS_PI * fs_rng_float(&rng);
                double b1[3], b2[3];
                basis_from(axis, b1, b2);
                for (int a = 0; a < 3; ++a) dir[a] = c * axis[a] + sn * (cos(phi) * b1[a] + sin(phi) * b2[a]);
                if (c < lamp->cos_inner && lamp->cos_inner > lamp->cos_outer) {
                    double x = (c - lamp->cos_outer) / (lamp->cos_inner - lamp->cos_outer);
                    falloff = x * x * (3.0 - 2.0 * x);
                }
            } else {
                cosine_direction(&rng, axis, dir); /* area: I0 cos theta, so weight pi I0 */
            }
        }
        for (int a = 0; a < 3; ++a) w[a] = falloff * power[a] * per_photon;
    } else {
        /* the world: a direction, and a point on the bounding sphere's disc across it */
        sample_sphere(&rng, dir);
        sample_disc(&rng, job->centre, dir, job->radius, o);
        for (int a = 0; a < 3; ++a) { o[a] -= 1.01 * job->radius * dir[a]; w[a] = power[a] * per_photon; }
    }
    const double w_first = lum3(w) > 0 ? lum3(w) : 1.0;
    for (int order = 0; order < r->s.max_depth && !fs_cancelled(r); ++order) {
        double t0, t1;
        int tri = -1;
        double t_surf = DBL_MAX;
        if (r->bvh) {
            double th;
            tri = fs_bvh_closest(r->bvh, o, dir, DBL_MAX, &th);
            if (tri >= 0) t_surf = th;
        }
        size_t n_seg = 0;
        double tau = 0.0;
        int absorbed = 0;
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
                    cache_deposit(acc, v, order > 0, w, dir, exp(-tau) * transmittance_integral(tau_seg / len, len),
                                  job->quantum);
                    if (tau_seg > 0) {
                        segs[n_seg++] = (FsCacheSeg){seg, seg.ta, len, tau, tau_seg};
                        tau += tau_seg;
                        if (tau > FS_TAU_MAX) break;
                    }
                }
            }
        }
        double T = tau > FS_TAU_MAX ? 0.0 : exp(-tau);
        /* the event at the end of this flight: a collision, the surface, or gone */
        double uc = fs_rng_float(&rng);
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
            fs_sample_hg(r->s.g, fs_rng_float(&rng), fs_rng_float(&rng), local);
            double nd[3];
            to_world(local, dir, nd);
            for (int a = 0; a < 3; ++a) dir[a] = nd[a];
        } else if (!absorbed && tri >= 0 && t_surf < DBL_MAX) {
            double p[3], n[3];
            surface_point(r, o, dir, t_surf, tri, p, n);
            const float *rho = r->albedo + 3 * (size_t)tri;
            for (int a = 0; a < 3; ++a) { o[a] = p[a]; w[a] *= rho[a]; }
            /* Lambertian: a cosine direction about the normal facing the photon, weight x albedo */
            cosine_direction(&rng, n, dir);
        } else {
            return;
        }
        /* Russian roulette on the weight (unbiased: survivors carry 1 / q) */
        double l = lum3(w);
        if (!(l > 0)) return;
        if (l < FS_CACHE_RR * w_first) {
            double q = l / (FS_CACHE_RR * w_first);
            if (fs_rng_float(&rng) >= q) return;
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

/* Builds r->cache_single and r->cache_multiple (W/(m3 sr) per voxel, RGB). 0: built,
 * 1: cancelled (nothing kept), -1: out of memory. */
int fs_build_cache(FsRenderer *r) {
    const size_t n = r->grid.n_voxels;
    int threads = r->s.threads > 0 ? r->s.threads : fs_cpu_count();
    FsCacheJob job;
    memset(&job, 0, sizeof(job));
    job.r = r;
    job.photons = (uint64_t)r->s.cache_photons;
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
    job.acc = (volatile long long *)calloc(FS_CACHE_SUMS * n, sizeof(long long));
    job.segs = (FsCacheSeg **)calloc((size_t)threads, sizeof(FsCacheSeg *));
    float *single = (float *)calloc(3 * n, sizeof(float)), *multiple = (float *)calloc(3 * n, sizeof(float));
    float *flux = (float *)calloc(3 * n, sizeof(float));
    if (!job.source_cdf || !job.source_rgb || !job.acc || !job.segs || !single || !multiple || !flux) goto done;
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
    for (size_t v = 0; v < n; ++v) {
        for (int a = 0; a < FS_CACHE_SUMS; ++a) {
            float value = (float)(k * (double)job.acc[FS_CACHE_SUMS * v + a]);
            if (a < 3) single[3 * v + a] = value;
            else if (a < 6) multiple[3 * v + a - 3] = value;
            else flux[3 * v + a - 6] = value;
        }
    }
keep:
    r->cache_single = single;
    r->cache_multiple = multiple;
    r->cache_flux = flux;
    single = multiple = flux = NULL;
    status = 0;
done:
    free(single);
    free(multiple);
    free(flux);
    for (int t = 0; t < threads && job.segs; ++t) free(job.segs[t]);
    free((void *)job.acc);
    free(job.segs);
    free(job.source_cdf);
    free(job.source_rgb);
    return status;
}

static inline double minmod(double a, double b) { return a * b <= 0 ? 0.0 : fabs(a) < fabs(b) ? a : b; }

/* The light the surfaces read (Eq. C.5): per cell the fluence phi / 4pi of every order
 * (RGB) and the net flux / 4pi of the luminance; 0 in solid cells. */
static int cache_surface_light(FsRenderer *r) {
    const FsGrid *g = &r->grid;
    const size_t n = g->n_voxels;
    float *out = (float *)calloc(6 * n, sizeof(float));
    if (!out) return -1;
    for (size_t v = 0; v < n; ++v) {
        if (fs_cell_solid(g, v)) continue;
        for (int c = 0; c < 3; ++c) {
            out[6 * v + c] = r->cache_single[3 * v + c] + r->cache_multiple[3 * v + c];
            out[6 * v + 3 + c] = r->cache_flux[3 * v + c];
        }
    }
    r->cache_surface = out;
    return 0;
}

/* After the build: per voxel, for the single and the multiple orders, phi / (4 pi) (RGB)
 * at the centre and the relative slope of its luminance per metre, the minmod of the
 * one-sided differences: a limited, mean-preserving linear reconstruction, flat at a peak
 * or a trough, so never below zero inside the voxel (|slope| <= 2 / h). BIASED: the colour
 * is constant over a voxel. 12 floats per voxel; the camera rays read nothing else, and
 * S = sigma_s phi / (4 pi) is formed where they read it (sigma_s the cell's, or
 * interpolated in trilinear mode). In nearest mode only voxels that scatter are read. */
int fs_cache_linearise(FsRenderer *r) {
    const size_t n = r->grid.n_voxels;
    const int every_cell = r->grid.interpolation == FS_INTERP_TRILINEAR;
    float *lin = (float *)calloc(12 * n, sizeof(float));
    if (!lin) return -1;
    for (int blk = 0; blk < r->grid.n_blocks; ++blk) { /* each block's cells: slopes within the block */
    const FsBlock *b = &r->grid.blocks[blk];
    const long stride[3] = {(long)b->n[1] * b->n[2], b->n[2], 1};
    for (int i = 0; i < b->n[0]; ++i)
        for (int j = 0; j < b->n[1]; ++j)
            for (int k = 0; k < b->n[2]; ++k) {
                size_t v = fs_block_index(b, i, j, k);
                if (!every_cell && !(r->grid.sigma_s[v] > 0)) continue;
                int ijk[3] = {i, j, k};
                const float *fields[2] = {r->cache_single, r->cache_multiple};
                for (int f = 0; f < 2; ++f) {
                    const float *phi = fields[f];
                    float *row = lin + 12 * v + 6 * f;
                    double here = fs_luminance(phi + 3 * v);
                    for (int c = 0; c < 3; ++c) row[c] = phi[3 * v + c];
                    for (int a = 0; a < 3; ++a) {
                        double slope = 0.0;
                        if (here > 0 && ijk[a] > 0 && ijk[a] < b->n[a] - 1) {
                            double up = fs_luminance(phi + 3 * (v + stride[a])), down = fs_luminance(phi + 3 * (v - stride[a]));
                            slope = minmod(up - here, here - down) * r->grid.inv_d[a] / here;
                        }
                        row[3 + a] = (float)slope;
                    }
                }
            }
    }
    r->cache_lin = lin;
    if (r->bvh && cache_surface_light(r)) return -1;
    /* the camera rays, the control variate and the surfaces read only the rows and that */
    free(r->cache_single);
    free(r->cache_multiple);
    free(r->cache_flux);
    r->cache_single = r->cache_multiple = r->cache_flux = NULL;
    return 0;
}

/* The cached phi / (4 pi) (W/(m2 sr), RGB, single and multiple orders) at p in cell v, the
 * function the camera march integrates against sigma_s T (linear about the cell's centre).
 * The control variate of mode "cache_unbiased" subtracts it at a collision (docs/theory.md,
 * Eq. C.4). */
void fs_cache_phi_at(const FsRenderer *r, size_t v, const double p[3], double single[3], double multiple[3]) {
    const FsGrid *g = &r->grid;
    for (int a = 0; a < 3; ++a) single[a] = multiple[a] = 0.0;
    if (!r->cache_lin) return;
    int ijk[3];
    fs_cell_coords(g, v, ijk);
    double rel[3];
    for (int a = 0; a < 3; ++a) rel[a] = p[a] - (g->lo[a] + (ijk[a] + 0.5) * g->d[a]);
    const float *row = r->cache_lin + 12 * v;
    const double f1 = 1.0 + row[3] * rel[0] + row[4] * rel[1] + row[5] * rel[2];
    const double f2 = 1.0 + row[9] * rel[0] + row[10] * rel[1] + row[11] * rel[2];
    for (int c = 0; c < 3; ++c) {
        single[c] = f1 * row[c];
        multiple[c] = f2 * row[6 + c];
    }
}

/* What a cached march hands back: its three integrals and the transmittance (0 past the
 * optical-depth cut-off or a solid, whose tau is infinite). */
static inline void march_result(const double e[3], const double s1[3], const double s2[3], double tau, FsMarch *out) {
    for (int a = 0; a < 3; ++a) {
        out->emission[a] = e[a];
        out->single[a] = s1[a];
        out->multiple[a] = s2[a];
    }
    out->transmittance = tau > FS_TAU_MAX ? 0.0 : exp(-tau);
}

/* A camera ray in cache mode: the emission j and the cached in-scattering S (single and
 * multiple orders) integrated exactly voxel by voxel against the transmittance (Eq. C.3),
 * in the emission-absorption walker. S is linear in each voxel about its mean (limited
 * slopes): from the entry point S(s) = A + B s, and \int_0^len e^{-st s} (A + B s) ds =
 * A I0 + B I1 with I0 = (1 - e^{-x}) / st, I1 = (1 - e^{-x} (1 + x)) / st^2, x = st len. */
FS_ALWAYS_INLINE void march_cached_k(const FsRenderer *r, const double o[3], const double dir[3], double t0,
                                     double t1, int with_emission, FsMarch *out, const int skip) {
    const FsGrid *g = &r->grid;
    FsWalk w;
    FsSeg seg;
    fs_walk_begin(g, o, dir, t0, t1, &w);
    const float *sigma_s = g->sigma_s, *emission = with_emission && r->s.emission ? g->emission : NULL;
    const float *lin = r->cache_lin;
    double tau = 0.0, T = 1.0, e[3] = {0, 0, 0}, s1[3] = {0, 0, 0}, s2[3] = {0, 0, 0};
    for (;;) {
        const int ci = w.ix, cj = w.iy, ck = w.iz; /* the cell the next segment is in (nearest: walk cells) */
        if (!fs_walk_next_k(g, o, dir, &w, &seg, 0, skip)) break;
        if (seg.v == FS_NO_VOXEL) continue;
        const size_t v = seg.v;
        const double st = g->sigma_t[v];
        if (st >= FS_SIGMA_SOLID) {
            out->blocked = 1;
            tau = INFINITY;
            break;
        }
        const double len = seg.tb - seg.ta, x = st * len, ex = exp(-x);
        const double I0 = transmittance_integral(st, len); /* the one segment-emission integral */
        if (emission && g->emits[v])
            for (int a = 0; a < 3; ++a) e[a] += T * I0 * emission[3 * v + a];
        if (lin && sigma_s[v] > 0.0f) {
            const double I1 = x > 1e-2 ? (1.0 - ex * (1.0 + x)) / (st * st) : len * len * (0.5 - x / 3.0);
            /* the entry point from the cell's centre */
            const double rx = o[0] + seg.ta * dir[0] - (seg.b->lo[0] + (ci + 0.5) * g->d[0]);
            const double ry = o[1] + seg.ta * dir[1] - (seg.b->lo[1] + (cj + 0.5) * g->d[1]);
            const double rz = o[2] + seg.ta * dir[2] - (seg.b->lo[2] + (ck + 0.5) * g->d[2]);
            const float *row = lin + 12 * v;
            /* S(s) = S (1 + g.(rel + s dir)) with S = sigma_s phi / (4 pi): A = S (1 + g.rel), B = S g.dir */
            const double Ts = T * sigma_s[v];
            const double a1 = Ts * (I0 * (1.0 + row[3] * rx + row[4] * ry + row[5] * rz) +
                                   I1 * (row[3] * dir[0] + row[4] * dir[1] + row[5] * dir[2]));
            const double a2 = Ts * (I0 * (1.0 + row[9] * rx + row[10] * ry + row[11] * rz) +
                                   I1 * (row[9] * dir[0] + row[10] * dir[1] + row[11] * dir[2]));
            for (int c = 0; c < 3; ++c) {
                s1[c] += a1 * row[c];
                s2[c] += a2 * row[6 + c];
            }
        }
        tau += x;
        T *= ex;
        if (tau > FS_TAU_MAX) break;
    }
    march_result(e, s1, s2, tau, out);
}

/* A surface's reflected radiance in cache mode (Eq. S.2) from the photons: the incident
 * irradiance on a surface of normal n (facing the camera) by the P1 (first-moment)
 * reconstruction of the radiance in the medium cell in front of it,
 *   E = phi / 4 - F . n / 2   (Eq. C.5),
 * with phi the cell's fluence (every order, linear in the cell) and F its net flux (the
 * photons' tracks times their directions), so L_r = rho E / pi = rho (phi/4pi) (1 - 2 F.n
 * / phi) with the colour of phi. Every light the photons carry (fire, lamps, world, other
 * surfaces) and no Monte-Carlo noise. BIASED: the cells' light, linear in angle (exact for
 * an isotropic field and for light crossing a cell evenly; a beam straight onto the
 * surface reads 3/4 of it), clamped to [0, 4] phi/4pi (at most a collimated beam), and
 * blended between the cells' centres and over a cell along the surface. */
/* The irradiance factor phi (1 - 2 F.n / phi) (RGB) at q, blended trilinearly between
 * the eight cells' centres about it, cells without light (behind the surface, where no
 * photon goes, or solid) left out and the weights renormalised; the weight found. */
static double surface_light_at(const FsRenderer *r, const double q[3], const double n[3], double e[3]) {
    const FsGrid *g = &r->grid;
    double w[3];
    int c0[3];
    for (int a = 0; a < 3; ++a) {
        double x = (q[a] - g->lo[a]) * g->inv_d[a] - 0.5;
        c0[a] = (int)floor(x);
        w[a] = x - c0[a];
    }
    double wsum = 0.0;
    e[0] = e[1] = e[2] = 0.0;
    for (int c = 0; c < 8; ++c) {
        int ijk[3] = {c0[0] + ((c >> 2) & 1), c0[1] + ((c >> 1) & 1), c0[2] + (c & 1)};
        double wc = 1.0;
        for (int a = 0; a < 3; ++a) {
            if (ijk[a] < 0) ijk[a] = 0;
            if (ijk[a] >= g->n[a]) ijk[a] = g->n[a] - 1;
            wc *= ((c >> (2 - a)) & 1) ? w[a] : 1.0 - w[a];
        }
        if (!(wc > 0)) continue;
        const size_t v = fs_cell_index(g, ijk);
        if (v == FS_NO_VOXEL) continue; /* between blocks: no cell, no light */
        const float *light = r->cache_surface + 6 * v;
        const double phi[3] = {light[0], light[1], light[2]};
        const double lum = lum3(phi);
        if (!(lum > 0)) continue;
        double factor = 1.0 - 2.0 * (light[3] * n[0] + light[4] * n[1] + light[5] * n[2]) / lum;
        factor = factor < 0.0 ? 0.0 : factor > 4.0 ? 4.0 : factor;
        for (int a = 0; a < 3; ++a) e[a] += wc * phi[a] * factor;
        wsum += wc;
    }
    return wsum;
}

void fs_shade_surface_cached(const FsRenderer *r, const double p[3], const double n[3], int tri, double out[3]) {
    const FsGrid *g = &r->grid;
    out[0] = out[1] = out[2] = 0.0;
    if (!r->cache_surface) return;
    /* Half a cell in front of the surface (the light that reaches it), averaged over the
     * surface's plane with a tent of a cell's half-width on a 3x3 lattice: a surface shows
     * its cells' light directly, not integrated along a ray as the smoke's, so the photons'
     * noise would show there as blotches of a cell's size. Only along the surface: deeper
     * cells hold the room's light, not the wall's. */
    const double h = fmin(g->d[0], fmin(g->d[1], g->d[2]));
    double t1[3], t2[3];
    basis_from(n, t1, t2);
    double e[3] = {0, 0, 0}, wsum = 0.0;
    for (int i = -1; i <= 1; ++i)
        for (int j = -1; j <= 1; ++j) {
            double q[3], eq[3];
            int inside = 1;
            for (int a = 0; a < 3; ++a) {
                q[a] = p[a] + 0.5 * h * n[a] + h * (i * t1[a] + j * t2[a]);
                inside &= q[a] >= g->lo[a] && q[a] <= g->hi[a];
            }
            if (!inside) continue; /* outside the grid: no photon's light there */
            const double tent = (i ? 1.0 : 2.0) * (j ? 1.0 : 2.0);
            const double wq = surface_light_at(r, q, n, eq);
            if (!(wq > 0)) continue;
            for (int a = 0; a < 3; ++a) e[a] += tent * eq[a] / wq;
            wsum += tent;
        }
    if (!(wsum > 0)) return;
    const float *rho = r->albedo + 3 * (size_t)tri;
    for (int a = 0; a < 3; ++a) out[a] = rho[a] * e[a] / wsum;
}

/* The same in trilinear mode, over the walker's half cells, where T, sigma_s and j vary
 * along the segment (tau cubic, Eq. M.2): the integrals of T (j + sigma_s phi / (4 pi))
 * by 4-point Gauss-Legendre on each half cell (error far below the cache's own, and the
 * same function the control variate evaluates at collisions, so its mean stays zero to
 * that error), the optical depth at each node exact. */
#define FS_GL_N 2
static const double FS_GL_X[FS_GL_N] = {-0.5773502691896258, 0.5773502691896258};
static const double FS_GL_W[FS_GL_N] = {1.0, 1.0};

/* The eight centres of the interpolation cell of half-cell segment sg, for a field with
 * `stride` floats per cell (component comp), and the trilinear weights at o + ta dir and
 * o + (ta + len) dir: within a half cell the weights are linear in t (the clamped region
 * beyond the outer centres included), so every value along the segment is a blend of
 * these eight with weights wa + (wb - wa) s / len. */
static void segment_corners(const FsGrid *g, const FsSeg *sg, const double o[3], const double dir[3], double ta,
                            double len, size_t corner[8], double wa[3], double wb[3]) {
    const FsCells b = fs_seg_cells(g, sg, g->n_blocks > 1); /* the segment's block */
    size_t base = b.base;
    long off[3];
    for (int a = 0; a < 3; ++a) {
        int c0 = (sg->c[a] + 1) / 2 - 1;
        int i0 = c0 < 0 ? 0 : c0, i1 = c0 + 1 >= b.n[a] ? b.n[a] - 1 : c0 + 1;
        long stride = a == 0 ? (long)b.n[1] * b.n[2] : a == 1 ? (long)b.n[2] : 1;
        base += (size_t)i0 * (size_t)stride;
        off[a] = (long)(i1 - i0) * stride;
        double x0 = b.lo[a] + (c0 + 0.5) * g->d[a];
        double xa = (o[a] + ta * dir[a] - x0) * g->inv_d[a], xb = (o[a] + (ta + len) * dir[a] - x0) * g->inv_d[a];
        wa[a] = xa < 0.0 ? 0.0 : xa > 1.0 ? 1.0 : xa;
        wb[a] = xb < 0.0 ? 0.0 : xb > 1.0 ? 1.0 : xb;
    }
    for (int c = 0; c < 8; ++c)
        corner[c] = (size_t)((long)base + ((c >> 2) & 1) * off[0] + ((c >> 1) & 1) * off[1] + (c & 1) * off[2]);
}

static inline double blend_at(const double v[8], const double wa[3], const double wb[3], double f) {
    const double w[3] = {wa[0] + (wb[0] - wa[0]) * f, wa[1] + (wb[1] - wa[1]) * f, wa[2] + (wb[2] - wa[2]) * f};
    return fs_trilerp(v, w);
}

FS_NOINLINE void march_cached_trilinear(const FsRenderer *r, const double o[3], const double dir[3], double t0,
                                        double t1, int with_emission, FsMarch *out) {
    const FsGrid *g = &r->grid;
    FsWalk w;
    FsSeg seg;
    fs_walk_begin(g, o, dir, t0, t1, &w);
    const float *emission = with_emission && r->s.emission ? g->emission : NULL;
    double tau = 0.0, e[3] = {0, 0, 0}, s1[3] = {0, 0, 0}, s2[3] = {0, 0, 0};
    while (fs_walk_next(g, o, dir, &w, &seg)) {
        if (seg.v == FS_NO_VOXEL) continue;
        const size_t v = seg.v;
        if (fs_cell_solid(g, v)) {
            out->blocked = 1;
            tau = INFINITY;
            break;
        }
        const double len = seg.tb - seg.ta;
        size_t corner[8];
        double wa[3], wb[3], st8[8], ss8[8], j8[3][8];
        segment_corners(g, &seg, o, dir, seg.ta, len, corner, wa, wb);
        for (int c = 0; c < 8; ++c) { st8[c] = g->sigma_t[corner[c]]; ss8[c] = g->sigma_s[corner[c]]; }
        const int emits = emission && g->emits[v];
        if (emits)
            for (int c = 0; c < 8; ++c)
                for (int a = 0; a < 3; ++a) j8[a][c] = emission[3 * corner[c] + a];
        const float *row = r->cache_lin + 12 * v;
        /* the cell's centre, for the cache's linear phi */
        double centre[3];
        const FsCells cells = fs_seg_cells(g, &seg, g->n_blocks > 1);
        for (int a = 0; a < 3; ++a) centre[a] = cells.lo[a] + ((seg.c[a] >> 1) + 0.5) * g->d[a];
        const double st0 = fs_trilerp(st8, wa);
        int scatters = 0;
        for (int c = 0; c < 8; ++c) scatters |= ss8[c] > 0;
        for (int q = 0; q < FS_GL_N && (emits || scatters); ++q) {
            const double f = 0.5 * (1.0 + FS_GL_X[q]), s_q = f * len, t = seg.ta + s_q;
            /* Eq. M.2 over [0, s_q]: Simpson's rule, exact for the cubic */
            const double tau_q = s_q * (st0 + 4.0 * blend_at(st8, wa, wb, 0.5 * f) + blend_at(st8, wa, wb, f)) / 6.0;
            const double wT = 0.5 * len * FS_GL_W[q] * exp(-tau - tau_q);
            if (emits)
                for (int a = 0; a < 3; ++a) e[a] += wT * blend_at(j8[a], wa, wb, f);
            const double ss = blend_at(ss8, wa, wb, f);
            if (ss > 0) {
                const double rel[3] = {o[0] + t * dir[0] - centre[0], o[1] + t * dir[1] - centre[1],
                                       o[2] + t * dir[2] - centre[2]};
                const double f1 = wT * ss * (1.0 + row[3] * rel[0] + row[4] * rel[1] + row[5] * rel[2]);
                const double f2 = wT * ss * (1.0 + row[9] * rel[0] + row[10] * rel[1] + row[11] * rel[2]);
                for (int c = 0; c < 3; ++c) {
                    s1[c] += f1 * row[c];
                    s2[c] += f2 * row[6 + c];
                }
            }
        }
        tau += len * (st0 + 4.0 * blend_at(st8, wa, wb, 0.5) + fs_trilerp(st8, wb)) / 6.0;
        if (tau > FS_TAU_MAX) break;
    }
    march_result(e, s1, s2, tau, out);
}

/* One copy with empty-brick skipping and one without, each out of line (the walker keeps
 * its registers). */
FS_NOINLINE void march_cached_skip(const FsRenderer *r, const double o[3], const double dir[3], double t0, double t1,
                                   int with_emission, FsMarch *out) {
    march_cached_k(r, o, dir, t0, t1, with_emission, out, 1);
}
FS_NOINLINE void march_cached_dense(const FsRenderer *r, const double o[3], const double dir[3], double t0, double t1,
                                    int with_emission, FsMarch *out) {
    march_cached_k(r, o, dir, t0, t1, with_emission, out, 0);
}

void fs_march_cached(const FsRenderer *r, const double o[3], const double dir[3], double t_max, int with_emission,
                     FsMarch *out) {
    memset(out, 0, sizeof(*out));
    out->transmittance = 1.0;
    double t0, t1;
    if (!box_hit(r->grid.lo, r->grid.hi, o, dir, &t0, &t1)) return;
    if (t0 < 0) t0 = 0;
    if (t1 > t_max) t1 = t_max;
    if (t1 <= t0) return;
    if (r->grid.interpolation == FS_INTERP_TRILINEAR) march_cached_trilinear(r, o, dir, t0, t1, with_emission, out);
    else if (r->grid.skip_empty) march_cached_skip(r, o, dir, t0, t1, with_emission, out);
    else march_cached_dense(r, o, dir, t0, t1, with_emission, out);
}
