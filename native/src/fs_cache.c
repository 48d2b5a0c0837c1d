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

typedef struct {
    size_t v;
    double t_in, len, tau_in, tau;
} FsCacheSeg;

typedef struct {
    FsRenderer *r;
    volatile long long *acc;  /* 6 per voxel (single RGB, multiple RGB) in quanta, added atomically */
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
static inline void cache_deposit(volatile long long *acc, size_t v, int order, const double w[3], double track,
                                 double quantum) {
    volatile long long *cell = acc + 6 * v + (order ? 3 : 0);
    for (int a = 0; a < 3; ++a) {
        long long q = llround(w[a] * track / quantum);
        if (q) fs_atomic_add64(cell + a, q);
    }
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
        fs_cell_coords(&r->grid, v, ijk);
        for (int a = 0; a < 3; ++a) o[a] = r->grid.lo[a] + (ijk[a] + fs_rng_float(&rng)) * r->grid.d[a];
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
                    double st = r->grid.sigma_t[v], len = seg.tb - seg.ta;
                    /* Eq. C.2: the expected track length in this voxel (also where nothing
                     * scatters: the fluence is smooth there and camera rays interpolate it) */
                    cache_deposit(acc, v, order > 0, w, exp(-tau) * transmittance_integral(st, len), job->quantum);
                    if (st > 0) {
                        segs[n_seg++] = (FsCacheSeg){v, seg.ta, len, tau, st * len};
                        tau += st * len;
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
            double st = r->grid.sigma_t[sg->v];
            double t = sg->t_in + fmin(fmax((tau_c - sg->tau_in) / st, 0.0), sg->len);
            double albedo = st > 0 ? r->grid.sigma_s[sg->v] / st : 0.0;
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
    job.max_segs = (size_t)r->grid.n[0] + r->grid.n[1] + r->grid.n[2] + 4;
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
    job.acc = (volatile long long *)calloc(6 * n, sizeof(long long));
    job.segs = (FsCacheSeg **)calloc((size_t)threads, sizeof(FsCacheSeg *));
    float *single = (float *)calloc(3 * n, sizeof(float)), *multiple = (float *)calloc(3 * n, sizeof(float));
    if (!job.source_cdf || !job.source_rgb || !job.acc || !job.segs || !single || !multiple) goto done;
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
        for (int a = 0; a < 6; ++a) {
            float value = (float)(k * (double)job.acc[6 * v + a]);
            if (a < 3) single[3 * v + a] = value; else multiple[3 * v + a - 3] = value;
        }
    }
keep:
    r->cache_single = single;
    r->cache_multiple = multiple;
    single = multiple = NULL;
    status = 0;
done:
    free(single);
    free(multiple);
    for (int t = 0; t < threads && job.segs; ++t) free(job.segs[t]);
    free((void *)job.acc);
    free(job.segs);
    free(job.source_cdf);
    free(job.source_rgb);
    return status;
}

static inline double minmod(double a, double b) { return a * b <= 0 ? 0.0 : fabs(a) < fabs(b) ? a : b; }

/* After the build: per voxel that scatters, for the single and the multiple orders, S =
 * sigma_s phi / (4 pi) (RGB) at the centre and the relative slope of its luminance per
 * metre, the minmod of the one-sided differences: a limited, mean-preserving linear
 * reconstruction, flat at a peak or a trough, so never below zero inside the voxel
 * (|slope| <= 2 / h). BIASED: the colour is constant over a voxel. 12 floats per voxel;
 * the camera rays read nothing else. */
int fs_cache_linearise(FsRenderer *r) {
    const size_t n = r->grid.n_voxels;
    float *lin = (float *)calloc(12 * n, sizeof(float));
    if (!lin) return -1;
    for (int blk = 0; blk < r->grid.n_blocks; ++blk) { /* each block's cells: slopes within the block */
    const FsBlock *b = &r->grid.blocks[blk];
    const long stride[3] = {(long)b->n[1] * b->n[2], b->n[2], 1};
    for (int i = 0; i < b->n[0]; ++i)
        for (int j = 0; j < b->n[1]; ++j)
            for (int k = 0; k < b->n[2]; ++k) {
                size_t v = fs_block_index(b, i, j, k);
                const double ss = r->grid.sigma_s[v];
                if (!(ss > 0)) continue;
                int ijk[3] = {i, j, k};
                const float *fields[2] = {r->cache_single, r->cache_multiple};
                for (int f = 0; f < 2; ++f) {
                    const float *phi = fields[f];
                    float *row = lin + 12 * v + 6 * f;
                    double here = fs_luminance(phi + 3 * v);
                    for (int c = 0; c < 3; ++c) row[c] = (float)(ss * phi[3 * v + c]);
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
    return 0;
}

/* A camera ray in cache mode: the emission j and the cached in-scattering S (single and
 * multiple orders) integrated exactly voxel by voxel against the transmittance (Eq. C.3),
 * in the emission-absorption walker. S is linear in each voxel about its mean (limited
 * slopes): from the entry point S(s) = A + B s, and \int_0^len e^{-st s} (A + B s) ds =
 * A I0 + B I1 with I0 = (1 - e^{-x}) / st, I1 = (1 - e^{-x} (1 + x)) / st^2, x = st len. */
FS_ALWAYS_INLINE void march_cached_k(const FsRenderer *r, const double o[3], const double dir[3], double t0,
                                     double t1, FsMarch *out, const int skip) {
    const FsGrid *g = &r->grid;
    FsWalk w;
    FsSeg seg;
    fs_walk_begin(g, o, dir, t0, t1, &w);
    const float *sigma_s = g->sigma_s, *emission = r->s.emission ? g->emission : NULL;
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
            /* S(s) = S (1 + g.(rel + s dir)): A = S (1 + g.rel), B = S g.dir */
            const double a1 = T * (I0 * (1.0 + row[3] * rx + row[4] * ry + row[5] * rz) +
                                   I1 * (row[3] * dir[0] + row[4] * dir[1] + row[5] * dir[2]));
            const double a2 = T * (I0 * (1.0 + row[9] * rx + row[10] * ry + row[11] * rz) +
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
    for (int a = 0; a < 3; ++a) {
        out->emission[a] = e[a];
        out->single[a] = s1[a];
        out->multiple[a] = s2[a];
    }
    out->transmittance = tau > FS_TAU_MAX ? 0.0 : exp(-tau);
}

/* One copy with empty-brick skipping and one without, each out of line (the walker keeps
 * its registers). */
FS_NOINLINE void march_cached_skip(const FsRenderer *r, const double o[3], const double dir[3], double t0, double t1,
                                   FsMarch *out) {
    march_cached_k(r, o, dir, t0, t1, out, 1);
}
FS_NOINLINE void march_cached_dense(const FsRenderer *r, const double o[3], const double dir[3], double t0, double t1,
                                    FsMarch *out) {
    march_cached_k(r, o, dir, t0, t1, out, 0);
}

void fs_march_cached(const FsRenderer *r, const double o[3], const double dir[3], double t_max, FsMarch *out) {
    memset(out, 0, sizeof(*out));
    out->transmittance = 1.0;
    double t0, t1;
    if (!box_hit(r->grid.lo, r->grid.hi, o, dir, &t0, &t1)) return;
    if (t0 < 0) t0 = 0;
    if (t1 > t_max) t1 = t_max;
    if (t1 <= t0) return;
    if (r->grid.skip_empty) march_cached_skip(r, o, dir, t0, t1, out);
    else march_cached_dense(r, o, dir, t0, t1, out);
}
