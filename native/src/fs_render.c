/* The renderer: its life cycle (fs_renderer_create / _destroy, firesmoke.h), camera rays,
 * progressive passes over the pixels on a thread pool, the image layers.
 *
 * One physical model, the radiative transfer equation in a grey medium (docs/theory.md,
 * Eq. 2.1) with extinction sigma_t, scattering sigma_s, a Henyey-Greenstein phase function
 * and an emission source j, solved two ways: the thesis estimators (fs_thesis.c, Shin 2013)
 * or the unbiased reference estimator (fs_reference.c). The medium is in fs_grid.h/.c,
 * its walker in fs_walk.h and its segments in fs_segment.h, the lights in fs_lights.c and
 * their sampling tables in fs_light_tables.c, the surfaces' BVH in fs_bvh.c. A pixel's
 * samples use random streams keyed by (seed, pixel, sample) and the first two Sobol
 * dimensions for the position in the pixel, so images do not depend on the thread count
 * or how the samples are split into passes. Camera rays integrate the medium
 * up to the first surface and add its reflected light times the transmittance (Eq. S.1).
 */
#include <stdio.h>

#include "fs_internal.h"

/* ---------------------------------------------------------------- camera and passes */
typedef struct {
    FsRenderer *r;
    int samples;              /* per pixel, unless per_pixel is given */
    const int32_t *per_pixel; /* or NULL */
} FsPassJob;

/* The camera ray through the image point (px, py), in pixels from the top left corner. */
static void camera_ray(const FsRenderer *r, double px, double py, double o[3], double dir[3]) {
    const FsCamera *c = &r->cam;
    const double aspect = (double)c->width / c->height;
    const double sx = (2.0 * px / c->width - 1.0) * r->tan_half * aspect;
    const double sy = (1.0 - 2.0 * py / c->height) * r->tan_half;
    for (int a = 0; a < 3; ++a) {
        o[a] = c->position[a];
        dir[a] = r->fwd[a] + sx * r->right[a] + sy * r->up[a];
    }
    normalize3(dir);
}

static void render_row(void *context, int row, int thread) {
    (void)thread;
    FsPassJob *job = (FsPassJob *)context;
    FsRenderer *r = job->r;
    const FsCamera *c = &r->cam;
    uint64_t lookups = 0, hits = 0;
    /* A ray crosses at most nx + ny + nz cells (twice as many half cells in trilinear mode). */
    const int shift = r->grid.interpolation == FS_INTERP_TRILINEAR ? 1 : 0;
    size_t max_segments = (((size_t)r->grid.n[0] + r->grid.n[1] + r->grid.n[2]) << shift) + 4;
    const int path_traced = r->s.mode == FS_MODE_REFERENCE || r->s.mode == FS_MODE_CACHE_UNBIASED;
    FsSegment *segments = path_traced ? (FsSegment *)malloc(max_segments * sizeof(FsSegment)) : NULL;
    for (int x = 0; x < c->width; ++x) {
        if (fs_cancelled(r)) break; /* cancelled: this pixel and the rest keep what they had */
        uint32_t pixel = (uint32_t)(row * c->width + x);
        const int count = job->per_pixel ? job->per_pixel[pixel] : job->samples;
        const uint32_t first = r->pixel_samples[pixel];
        const double started = count > 0 ? fs_seconds() : 0.0;
        uint32_t scramble_x = fs_hash32(r->s.seed * 0x68bc21ebu ^ fs_hash32(pixel * 2u + 1u));
        uint32_t scramble_y = fs_hash32(r->s.seed * 0x02e5be93u ^ fs_hash32(pixel * 2u + 2u));
        double sum[FS_LAYER_COUNT][4], lum2 = 0.0;
        memset(sum, 0, sizeof(sum));
        for (int si = 0; si < count && !fs_cancelled(r); ++si) {
            uint32_t sample = first + (uint32_t)si;
            FsSampler sp;
            sp.segments = segments;
            sp.max_segments = segments ? max_segments : 0;
            fs_rng_seed(&sp.rng, r->s.seed, pixel, sample);
            /* Each camera sample walks the sequences from index 0, decorrelated by a
             * random rotation, so the lights picked along one ray stay stratified. */
            sp.light_counter = 0;
            sp.place_counter = 0;
            sp.light_rotation = fs_rng_float(&sp.rng);
            sp.cache_lookups = sp.cache_hits = 0;
            /* Pixel position: the (0,2)-sequence (first two Sobol dimensions) with a
             * random digital shift per pixel: stratified in every elementary interval. */
            float jx = fs_u32_to_unit(fs_van_der_corput(sample) ^ scramble_x);
            float jy = fs_u32_to_unit(fs_sobol2(sample) ^ scramble_y);
            double dir[3], o[3];
            camera_ray(r, x + jx, row + jy, o, dir);
            FsMarch m;
            if (path_traced) {
                fs_trace_reference(r, &sp, o, dir, &m);
            } else {
                int tri = -1;
                const double t_surf = r->bvh ? surface_distance(r, o, dir, &tri) : DBL_MAX;
                if (r->s.mode == FS_MODE_CACHE)
                    fs_march_cached(r, o, dir, t_surf, 1, &m);
                else
                    fs_march_thesis(r, &sp, o, dir, 0, t_surf, &m);
                if (tri >= 0 && !m.blocked) {
                    /* Eq. S.1: the medium up to the surface, then its light times the
                     * transmittance to it; behind it nothing (transmittance 0, alpha 1). */
                    m.surface_hit = 1;
                    m.depth_m = t_surf;
                    if (m.transmittance > 0.0) {
                        double p[3], n[3], ls[3];
                        surface_point(r, o, dir, t_surf, tri, p, n);
                        if (r->s.mode == FS_MODE_CACHE && r->cache_surface)
                            fs_shade_surface_cached(r, p, n, tri, ls); /* the photons' light (Eq. C.5) */
                        else
                            fs_shade_surface_thesis(r, &sp, p, n, dir, tri, ls);
                        for (int a = 0; a < 3; ++a) m.surface[a] = m.transmittance * ls[a];
                    }
                    m.blocked = 1;
                    m.transmittance = 0.0;
                }
            }
            double bg = m.blocked ? 0.0 : m.transmittance, total[3];
            for (int a = 0; a < 3; ++a) {
                total[a] = m.emission[a] + m.single[a] + m.multiple[a] + bg * r->s.background[a];
                if (r->bvh) total[a] += m.surface[a]; /* without surfaces, the sum's bits as before */
                sum[FS_LAYER_COMBINED][a] += total[a];
                sum[FS_LAYER_TRANSMITTANCE][a] += m.transmittance;
                sum[FS_LAYER_EMISSION][a] += m.emission[a];
                sum[FS_LAYER_SINGLE][a] += m.single[a];
                sum[FS_LAYER_MULTIPLE][a] += m.multiple[a];
                sum[FS_LAYER_SURFACE][a] += m.surface[a];
            }
            const double lum = fs_luminance_rgb(total);
            lum2 += lum * lum;
            lookups += sp.cache_lookups;
            hits += sp.cache_hits;
            sum[FS_LAYER_COMBINED][3] += 1.0 - m.transmittance; /* 1 on a surface: transmittance 0 there */
            for (int l = 1; l < FS_LAYER_COUNT; ++l)
                if (l != FS_LAYER_DEPTH) sum[l][3] += 1.0;
            if (m.surface_hit) {
                /* depth: the distance summed over the samples that hit, and their count */
                for (int a = 0; a < 3; ++a) sum[FS_LAYER_DEPTH][a] += m.depth_m;
                sum[FS_LAYER_DEPTH][3] += 1.0;
            }
        }
        if (fs_cancelled(r)) break; /* cut off inside this pixel: it keeps what it had */
        size_t base = 4 * (size_t)pixel;
        for (int l = 0; l < FS_LAYER_COUNT; ++l)
            for (int a = 0; a < 4; ++a) r->accum[l][base + a] += sum[l][a];
        r->pixel_lum2[pixel] += lum2;
        r->pixel_samples[pixel] = first + (uint32_t)count;
        if (count > 0) r->pixel_seconds[pixel] += fs_seconds() - started;
    }
    free(segments);
    if (lookups) {
        fs_atomic_add64(&r->cache_lookups, (long long)lookups);
        fs_atomic_add64(&r->cache_hits, (long long)hits);
    }
}


/* The lighting cache's own noise in this camera's image (Eq. C.6), relative to the image (as the
 * relative L2 errors of the accuracy report): sqrt(sum D^2 / sum L^2) over a lattice of
 * rays through pixel centres, D the cached light's noise along the ray (the march of the
 * halves' difference, fs_cache_noise_rows, whose variance is the cache's) and L the ray's
 * whole light (emission, cached scattering, the world behind, or the surface it ends on);
 * on a surface D also holds the surface's light from the halves' difference of the
 * half-range fluxes (Eq. C.5), read as the surface's light is. 0 where nothing is seen. */
static double cache_image_noise(FsRenderer *r, const float *noise_rows, const float *sub_noise_rows) {
    const int nx = r->cam.width < FS_PROBE_SIDE ? r->cam.width : FS_PROBE_SIDE;
    const int ny = r->cam.height < FS_PROBE_SIDE ? r->cam.height : FS_PROBE_SIDE;
    double noise2 = 0.0, light2 = 0.0;
    float *rows = r->cache_lin, *sub_rows = r->cache_sub_lin;
    for (int j = 0; j < ny; ++j)
        for (int i = 0; i < nx; ++i) {
            double o[3], dir[3];
            camera_ray(r, (i + 0.5) * r->cam.width / nx, (j + 0.5) * r->cam.height / ny, o, dir);
            int tri = -1;
            const double t_surf = r->bvh ? surface_distance(r, o, dir, &tri) : DBL_MAX;
            FsMarch m, d;
            fs_march_cached(r, o, dir, t_surf, 1, &m);
            r->cache_lin = (float *)noise_rows; /* the same march over the noise field */
            r->cache_sub_lin = (float *)sub_noise_rows;
            fs_march_cached(r, o, dir, t_surf, 0, &d);
            r->cache_lin = rows;
            r->cache_sub_lin = sub_rows;
            const double bg = m.blocked || tri >= 0 ? 0.0 : m.transmittance;
            double light[3], n = d.single[0] + d.multiple[0];
            for (int a = 0; a < 3; ++a) light[a] = m.emission[a] + m.single[a] + m.multiple[a] + bg * r->s.background[a];
            if (tri >= 0 && !m.blocked && m.transmittance > 0.0 && r->cache_surface_noise) {
                double p[3], normal[3], ls[3];
                surface_point(r, o, dir, t_surf, tri, p, normal);
                fs_shade_surface_cached(r, p, normal, tri, ls);
                for (int a = 0; a < 3; ++a) light[a] += m.transmittance * ls[a];
                n += m.transmittance * fs_shade_surface_noise(r, p, normal, tri);
            }
            const double l = fs_luminance_rgb(light);
            noise2 += n * n;
            light2 += l * l;
            float *probe = r->cache_probe + (size_t)FS_PROBE_FLOATS * (j * nx + i);
            probe[0] = (float)n;
            for (int a = 0; a < 3; ++a) probe[1 + a] = (float)light[a];
        }
    r->cache_probe_nx = nx;
    r->cache_probe_ny = ny;
    return light2 > 0 ? sqrt(noise2 / light2) : 0.0;
}

/* Builds the lighting cache from cache_photons photons, measures its noise in this
 * camera's image and, above cache_noise, builds it once more from the photons that the
 * noise's 1 / sqrt(photons) asks for (at most FS_CACHE_GROWTH times as many). 0: built,
 * 1: cancelled or out of memory (nothing kept). */
static int build_cache(FsRenderer *r) {
    const double started = fs_seconds();
    uint64_t photons = (uint64_t)r->s.cache_photons;
    const uint64_t most = photons * FS_CACHE_GROWTH;
    for (;;) {
        r->cache_probe_nx = r->cache_probe_ny = 0; /* nothing measured until this build is */
        int status = fs_build_cache(r, photons);
        if (status == 0 && fs_cache_linearise(r)) status = -1;
        float *sub_noise_rows = NULL;
        float *noise_rows = status == 0 ? fs_cache_noise_rows(r, &sub_noise_rows) : NULL; /* frees the halves */
        if (status != 0) {
            fs_cache_free(r); /* nothing half built is kept: the next pass builds it afresh */
            return 1;
        }
        const double noise = noise_rows ? cache_image_noise(r, noise_rows, sub_noise_rows) : 0.0;
        free(noise_rows);
        free(sub_noise_rows);
        free(r->cache_surface_noise); /* measured: the surfaces read only their light from here on */
        r->cache_surface_noise = NULL;
        r->stats.cache_photons = photons;
        r->stats.cache_noise = noise;
        r->stats.cache_build_seconds = fs_seconds() - started;
        const double target = r->s.cache_noise;
        if (!(target > 0) || noise <= target || photons >= most || fs_cancelled(r)) return fs_cancelled(r) ? 1 : 0;
        /* noise falls as 1 / sqrt(photons): the count for the target, a power of two */
        double wanted = (double)photons * (noise / target) * (noise / target);
        uint64_t next = photons;
        while ((double)next < wanted && next < most) next *= 2;
        if (next > most) next = most;
        fs_cache_free(r);
        photons = next;
    }
}

static int renderer_pass(FsRenderer *r, int samples, const int32_t *per_pixel) {
    if ((r->s.mode == FS_MODE_CACHE || r->s.mode == FS_MODE_CACHE_UNBIASED) && r->s.single_scattering &&
        !r->cache_lin) {
        /* the first pass builds the lighting cache (cancel leaves it unbuilt) */
        if (build_cache(r)) return 1;
    }
    FsPassJob job = {r, samples, per_pixel};
    int threads = r->s.threads > 0 ? r->s.threads : fs_cpu_count();
    fs_parallel_for(r->cam.height, threads, render_row, &job);
    size_t n = (size_t)r->cam.width * r->cam.height;
    uint32_t fewest = r->pixel_samples[0];
    double total = 0.0;
    for (size_t i = 0; i < n; ++i) {
        if (r->pixel_samples[i] < fewest) fewest = r->pixel_samples[i];
        total += r->pixel_samples[i];
    }
    r->samples = fewest;
    r->stats.samples = r->samples;
    r->stats.samples_mean = total / (double)n;
    r->stats.cache_lookups = (uint64_t)r->cache_lookups;
    r->stats.cache_hits = (uint64_t)r->cache_hits;
    return fs_atomic_load(&r->cancel) ? 1 : 0;
}

void fs_renderer_cancel(FsRenderer *r, int cancel) { fs_atomic_store(&r->cancel, cancel ? 1 : 0); }

int fs_renderer_pass(FsRenderer *r, int samples) { return samples > 0 ? renderer_pass(r, samples, NULL) : 0; }

int fs_renderer_pass_pixels(FsRenderer *r, const int32_t *samples_per_pixel) {
    return renderer_pass(r, 0, samples_per_pixel);
}

#define FS_DEPTH_NONE 1e10 /* depth where no sample hit a surface, as Blender's Z of the background */

/* Each pixel's mean over its own samples (a pixel without samples reads 0). Depth: the
 * mean over the samples that hit a surface, and the share of samples that did. */
void fs_renderer_read(const FsRenderer *r, int layer, float *out) {
    size_t n = (size_t)r->cam.width * r->cam.height;
    if (layer == FS_LAYER_DEPTH) {
        for (size_t p = 0; p < n; ++p) {
            const double *acc = r->accum[layer] + 4 * p;
            double depth = acc[3] > 0 ? acc[0] / acc[3] : FS_DEPTH_NONE;
            for (int a = 0; a < 3; ++a) out[4 * p + a] = (float)depth;
            out[4 * p + 3] = r->pixel_samples[p] ? (float)(acc[3] / r->pixel_samples[p]) : 0.0f;
        }
        return;
    }
    for (size_t p = 0; p < n; ++p) {
        double inv = r->pixel_samples[p] ? 1.0 / (double)r->pixel_samples[p] : 0.0;
        for (int a = 0; a < 4; ++a) out[4 * p + a] = (float)(r->accum[layer][4 * p + a] * inv);
    }
}

void fs_renderer_read_seconds(const FsRenderer *r, float *out) {
    size_t n = (size_t)r->cam.width * r->cam.height;
    for (size_t p = 0; p < n; ++p) out[p] = (float)r->pixel_seconds[p];
}

void fs_renderer_read_variance(const FsRenderer *r, float *out) {
    size_t n = (size_t)r->cam.width * r->cam.height;
    for (size_t p = 0; p < n; ++p) {
        const double count = r->pixel_samples[p];
        if (count < 2) { out[p] = 0.0f; continue; }
        const double mean = fs_luminance_rgb(r->accum[FS_LAYER_COMBINED] + 4 * p) / count;
        const double var = (r->pixel_lum2[p] - count * mean * mean) / (count - 1.0);
        out[p] = var > 0 ? (float)var : 0.0f; /* rounding can take a constant pixel's below 0 */
    }
}

/* The bytes the renderer holds for the grid's cells: the medium and every per-cell table. */
static uint64_t grid_bytes(const FsRenderer *r) {
    const size_t n = r->grid.n_voxels;
    uint64_t bytes = r->grid.bytes;
#define FS_HELD(p, per_cell) (bytes += (p) ? (uint64_t)n * (per_cell) : 0)
    FS_HELD(r->gradient, 3 * sizeof(float));
    FS_HELD(r->light_index, sizeof(int32_t));
    FS_HELD(r->light_of_voxel, sizeof(int32_t));
    FS_HELD(r->near_fire, 1);
    FS_HELD(r->emit_pdf, sizeof(float));
    FS_HELD(r->cache_state, sizeof(long));
    FS_HELD(r->cache_value, 3 * sizeof(float));
    FS_HELD(r->cache_single, 3 * sizeof(float));
    FS_HELD(r->cache_multiple, 3 * sizeof(float));
    FS_HELD(r->cache_lin, 12 * sizeof(float));
    FS_HELD(r->cache_sub_of, sizeof(int32_t));
    bytes += r->cache_sub_lin ? r->cache_n_sub * 12 * sizeof(float) : 0;
#undef FS_HELD
    bytes += (uint64_t)r->n_emit * (sizeof(size_t) + sizeof(double)); /* the emitting voxels' list */
    if (r->imp_cdf) {
        size_t cells = 0;
        for (int k = 0; k < r->grid.n_blocks; ++k)
            cells += (size_t)r->grid.blocks[k].ni[0] * r->grid.blocks[k].ni[1] * r->grid.blocks[k].ni[2];
        bytes += (uint64_t)cells * (size_t)r->n_lights * sizeof(float);
    }
    return bytes;
}

int fs_renderer_cache_light_at(const FsRenderer *r, const float *points, size_t n, float *out) {
    if (!r->cache_lin) return -1;
    const FsGrid *g = &r->grid;
    for (size_t i = 0; i < n; ++i) {
        const double p[3] = {points[3 * i], points[3 * i + 1], points[3 * i + 2]};
        double single[3] = {0, 0, 0}, multiple[3] = {0, 0, 0};
        int ijk[3], inside = 1;
        for (int a = 0; a < 3; ++a) inside &= p[a] >= g->lo[a] && p[a] < g->hi[a];
        const size_t v = inside ? fs_voxel_in_block(g, p, ijk) : FS_NO_VOXEL;
        if (v != FS_NO_VOXEL && !fs_cell_solid(g, v)) fs_cache_phi_at(r, v, p, single, multiple);
        for (int a = 0; a < 3; ++a) {
            out[6 * i + a] = (float)single[a];
            out[6 * i + 3 + a] = (float)multiple[a];
        }
    }
    return 0;
}

const float *fs_renderer_cache_probes(const FsRenderer *r, int *nx, int *ny) {
    *nx = r->cache_probe_nx;
    *ny = r->cache_probe_ny;
    return r->cache_probe_nx > 0 ? r->cache_probe : NULL;
}

FsStats fs_renderer_stats(const FsRenderer *r) {
    FsStats s = r->stats;
    s.grid_blocks = (uint64_t)r->grid.n_blocks;
    s.grid_cells = (uint64_t)r->grid.n_voxels;
    s.grid_bytes = grid_bytes(r);
    return s;
}

/* ---------------------------------------------------------------- creation */
static void *copy_array(const void *src, size_t bytes) {
    if (!src || !bytes) return NULL;
    void *dst = malloc(bytes);
    if (dst) memcpy(dst, src, bytes);
    return dst;
}

void fs_renderer_destroy(FsRenderer *r) {
    if (!r) return;
    fs_grid_free(&r->grid);
    free(r->gradient);
    free(r->light_index);
    free(r->lights);
    free(r->light_cdf);
    free(r->light_of_voxel);
    free(r->imp_cdf);
    free(r->near_fire);
    free(r->placement);
    free(r->lamps);
    fs_bvh_destroy(r->bvh);
    free(r->albedo);
    free(r->emit_pdf);
    free(r->emit_voxel);
    free(r->emit_cdf);
    free((void *)r->cache_state);
    free(r->cache_value);
    fs_cache_free(r);
    for (int l = 0; l < FS_LAYER_COUNT; ++l) free(r->accum[l]);
    free(r->pixel_samples);
    free(r->pixel_seconds);
    free(r->pixel_lum2);
    free(r);
}

int fs_renderer_set_camera(FsRenderer *r, const FsCamera *cam, char *err, size_t err_len) {
    if (cam->width < 1 || cam->height < 1) { snprintf(err, err_len, "image size must be at least 1x1"); return -1; }
    if (!(cam->fov_y > 0 && cam->fov_y < 3.1)) { snprintf(err, err_len, "fov_y must be in (0, 3.1) radians"); return -1; }
    /* Camera basis: forward, right = forward x up, up = right x forward. */
    double fwd[3], up[3], right[3];
    for (int a = 0; a < 3; ++a) { fwd[a] = cam->forward[a]; up[a] = cam->up[a]; }
    normalize3(fwd);
    if (dot3(fwd, fwd) < 0.5) { snprintf(err, err_len, "camera forward vector is zero"); return -1; }
    cross3(fwd, up, right);
    if (dot3(right, right) < 1e-12) { snprintf(err, err_len, "camera up vector is parallel to forward"); return -1; }
    normalize3(right);
    cross3(right, fwd, up);
    const size_t npix = 4 * (size_t)cam->width * cam->height;
    if (!r->pixel_samples || cam->width != r->cam.width || cam->height != r->cam.height) {
        double *accum[FS_LAYER_COUNT] = {NULL};
        uint32_t *samples = (uint32_t *)calloc(npix / 4, sizeof(uint32_t));
        double *seconds = (double *)calloc(npix / 4, sizeof(double));
        double *lum2 = (double *)calloc(npix / 4, sizeof(double));
        int ok = samples && seconds && lum2;
        for (int l = 0; l < FS_LAYER_COUNT && ok; ++l) ok = (accum[l] = (double *)malloc(npix * sizeof(double))) != NULL;
        if (!ok) {
            for (int l = 0; l < FS_LAYER_COUNT; ++l) free(accum[l]);
            free(samples);
            free(seconds);
            free(lum2);
            snprintf(err, err_len, "out of memory for the image");
            return -1;
        }
        for (int l = 0; l < FS_LAYER_COUNT; ++l) { free(r->accum[l]); r->accum[l] = accum[l]; }
        free(r->pixel_samples);
        free(r->pixel_seconds);
        free(r->pixel_lum2);
        r->pixel_samples = samples;
        r->pixel_seconds = seconds;
        r->pixel_lum2 = lum2;
    } else {
        memset(r->pixel_samples, 0, npix / 4 * sizeof(uint32_t));
        memset(r->pixel_seconds, 0, npix / 4 * sizeof(double));
        memset(r->pixel_lum2, 0, npix / 4 * sizeof(double));
    }
    /* Written rather than left to calloc's lazy zero pages: the first pass would otherwise
     * pay a page fault (and, with threads, a TLB shootdown) per 4 KiB. */
    for (int l = 0; l < FS_LAYER_COUNT; ++l) memset(r->accum[l], 0, npix * sizeof(double));
    r->cam = *cam;
    for (int a = 0; a < 3; ++a) { r->fwd[a] = fwd[a]; r->up[a] = up[a]; r->right[a] = right[a]; }
    r->tan_half = tan(0.5 * cam->fov_y);
    r->samples = 0;
    r->stats.samples = 0;
    r->stats.samples_mean = 0.0;
    return 0;
}

#define FAIL(...) do { snprintf(err, err_len, __VA_ARGS__); fs_renderer_destroy(r); return NULL; } while (0)

FsRenderer *fs_renderer_create(const FsSceneDesc *sc, const FsCamera *cam, const FsSettings *set, char *err,
                               size_t err_len) {
    FsRenderer *r = (FsRenderer *)calloc(1, sizeof(FsRenderer));
    if (!r) { snprintf(err, err_len, "out of memory"); return NULL; }
    r->s = *set;
    r->cam = *cam;
    if (fs_grid_build(&r->grid, sc, set->interpolation, &r->stats.negative_sigma_s, err, err_len)) {
        fs_renderer_destroy(r);
        return NULL;
    }
    if (!(set->step_m > 0) || !isfinite(set->step_m)) FAIL("step_m must be > 0");
    const size_t n = r->grid.n_voxels;
    for (size_t v = 0; v < n; ++v) r->any_scattering |= r->grid.sigma_s[v] > 0;
    int oom = 0; /* per-cell inputs in the grid's storage order (one grid: a copy) */
    r->gradient = (float *)fs_grid_gather(&r->grid, sc, offsetof(FsBlockDesc, gradient), 3 * sizeof(float), 0, &oom);
    if (oom) FAIL("out of memory");
    r->light_index = (int32_t *)fs_grid_gather(&r->grid, sc, offsetof(FsBlockDesc, light_index), sizeof(int32_t), 0xff,
                                               &oom);
    if (oom) FAIL("out of memory");
    r->n_lights = sc->n_lights;
    if (sc->n_lights > 0 && !(r->lights = (float *)copy_array(sc->lights, 7 * (size_t)sc->n_lights * sizeof(float))))
        FAIL("out of memory for %d lights", sc->n_lights);
    if (r->n_lights > 0) {
        if (fs_build_light_cdf(r)) FAIL("out of memory for %d lights", r->n_lights);
        if ((set->light_selection == FS_SELECT_POWER || set->light_selection == FS_SELECT_IMPORTANCE) &&
            !(r->light_cdf[r->n_lights - 1] > 0))
            FAIL("power-weighted and importance light selection need lights with power > 0");
    }
    r->n_placement = sc->n_placement;
    if (sc->n_placement > 0 &&
        !(r->placement = (float *)copy_array(sc->placement, 3 * (size_t)sc->n_placement * sizeof(float))))
        FAIL("out of memory");
    r->n_lamps = sc->n_lamps;
    if (sc->n_lamps > 0 && !(r->lamps = (FsLamp *)copy_array(sc->lamps, (size_t)sc->n_lamps * sizeof(FsLamp))))
        FAIL("out of memory");
    if (sc->n_triangles < 0 || (sc->n_triangles > 0 && (!sc->triangles || !sc->triangle_albedo)))
        FAIL("triangles need their vertices and albedo");
    if (sc->n_triangles > 0) {
        /* Built before the importance table, whose shadow rays it blocks. */
        for (size_t t = 0; t < 9 * (size_t)sc->n_triangles; ++t)
            if (!isfinite(sc->triangles[t])) FAIL("triangle %zu has a non-finite vertex", t / 9);
        for (size_t t = 0; t < 3 * (size_t)sc->n_triangles; ++t)
            if (!(sc->triangle_albedo[t] >= 0.0f && sc->triangle_albedo[t] <= 1.0f))
                FAIL("triangle %zu has an albedo outside [0, 1]", t / 3);
        r->albedo = (float *)copy_array(sc->triangle_albedo, 3 * (size_t)sc->n_triangles * sizeof(float));
        r->bvh = fs_bvh_build(sc->triangles, sc->n_triangles);
        if (!r->albedo || !r->bvh) FAIL("out of memory for %d triangles", sc->n_triangles);
    }
    r->world = set->background[0] > 0 || set->background[1] > 0 || set->background[2] > 0;
    r->stats.total_bricks = r->grid.total_bricks;
    if (set->voxel_cache) {
        r->cache_state = (volatile long *)calloc(n, sizeof(long));
        r->cache_value = (float *)calloc(3 * n, sizeof(float));
        if (!r->cache_state || !r->cache_value) FAIL("out of memory for the voxel cache");
    }
    if (fs_build_emitters(r)) FAIL("out of memory for the emitting voxels");
    r->stats.empty_bricks = r->grid.empty_bricks;
    if (fs_renderer_set_camera(r, cam, err, err_len)) {
        fs_renderer_destroy(r);
        return NULL;
    }
    /* Tables the in-scattering samples use: none when nothing scatters light. */
    /* Surfaces are lit by the fire lights whatever the medium settings. */
    /* (The lighting cache scatters and lights its surfaces by its photons: it needs the
     * tables only for surfaces without a cache, single scattering off.) */
    const int scatters = r->n_lights > 0 && (r->s.mode == FS_MODE_CACHE ? r->bvh != NULL && !r->s.single_scattering
                                             : r->s.single_scattering || r->s.ms_directions > 0 || r->bvh);
    if (scatters && fs_build_near_fire(r)) FAIL("out of memory for the fire-light neighbourhood map");
    /* The reference mode uses the importance table's per-cell light for its collisions. */
    const int wants_table = (scatters && r->s.light_selection == FS_SELECT_IMPORTANCE) ||
                            ((r->s.mode == FS_MODE_REFERENCE || r->s.mode == FS_MODE_CACHE_UNBIASED) && r->n_lights > 0);
    if (wants_table && fs_build_importance(r, err, err_len)) {
        fs_renderer_destroy(r);
        return NULL;
    }
    return r;
}

