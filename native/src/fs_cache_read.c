/* Reading the lighting cache (mode "cache", docs/theory.md "Lighting cache", Eqs. C.3-C.5):
 * after fs_cache.c's photons, the fluence per voxel becomes the rows the camera rays read
 * (phi linear in each voxel, limited slopes: fs_cache_linearise), the camera march of
 * j + sigma_s phi / 4pi in both interpolation modes (fs_march_cached, Eq. C.3), the value
 * at a point for the control variate of mode "cache_unbiased" (fs_cache_phi_at, Eq. C.4),
 * and the surfaces' irradiance from the photons' half-range fluxes (fs_shade_surface_cached,
 * Eq. C.5; fs_shade_surface_noise, the same from the halves' difference, Eq. C.6).
 *
 * References: the limited linear reconstruction inside a cell (van Leer 1979); half-range
 * fluxes, the two-stream (Schuster-Schwarzschild) split of the radiance by the sign of each
 * direction cosine, which replaced the P1 (first-moment) reconstruction (docs/theory.md).
 */
#include "fs_internal.h"

static inline double minmod(double a, double b) { return a * b <= 0 ? 0.0 : fabs(a) < fabs(b) ? a : b; }

/* The light the surfaces read (Eq. C.5): per cell the fluence phi / 4pi of every order
 * (RGB) and the six half-range fluxes / 4pi of the luminance; 0 in solid cells. And the
 * same rows with the even-numbered photons' fluxes less the odd ones' (all less twice the
 * odd), the field of the surfaces' own noise that Eq. C.6 reads as the medium's. */
#define FS_SURFACE_ROW 9
static int cache_surface_light(FsRenderer *r) {
    const FsGrid *g = &r->grid;
    float *out = (float *)calloc(FS_SURFACE_ROW * g->n_voxels, sizeof(float));
    float *noise = (float *)calloc(FS_SURFACE_ROW * g->n_voxels, sizeof(float));
    if (!out || !noise) { free(out); free(noise); return -1; }
    FS_FOR_RUN_CELLS(g, rs, v) {
        if (fs_cell_solid(g, v)) continue;
        float *row = out + FS_SURFACE_ROW * v, *row_noise = noise + FS_SURFACE_ROW * v;
        const float *flux = r->cache_flux + 12 * v;
        for (int c = 0; c < 3; ++c)
            row[c] = row_noise[c] = r->cache_single[3 * v + c] + r->cache_multiple[3 * v + c];
        for (int c = 0; c < 6; ++c) {
            row[3 + c] = flux[c];
            row_noise[3 + c] = flux[c] - 2.0f * flux[6 + c];
        }
    }
    r->cache_surface = out;
    r->cache_surface_noise = noise;
    return 0;
}

/* The luminance of order f (0 single, 1 multiple) beside sub-cell sc of refined cell c
 * (block coordinates) along axis a on `side`, and the distance (m) from the sub-cell's
 * centre to where it is taken: the next sub-cell, in this cell or a refined neighbour, or
 * else the neighbour cell's mean at its centre. 0 past the block's edge. */
static int sub_neighbour(const FsRenderer *r, const FsBlock *b, const int c[3], const int sc[3], int a, int side,
                         int f, double *value, double *dist) {
    const int R = r->cache_refine;
    const double h = r->grid.d[a] / R;
    int s2[3] = {sc[0], sc[1], sc[2]}, n[3] = {c[0], c[1], c[2]};
    s2[a] += side;
    size_t v = fs_block_index(b, c[0], c[1], c[2]);
    if (s2[a] < 0 || s2[a] >= R) {
        n[a] += side;
        if (n[a] < 0 || n[a] >= b->n[a]) return 0;
        v = fs_block_index(b, n[0], n[1], n[2]);
        if (fs_sub_first(r, v) < 0) {
            *value = fs_luminance((f ? r->cache_multiple : r->cache_single) + 3 * v);
            *dist = 0.5 * (h + r->grid.d[a]);
            return 1;
        }
        s2[a] = side > 0 ? 0 : R - 1;
    }
    const size_t u = (size_t)fs_sub_first(r, v) + (size_t)((s2[0] * R + s2[1]) * R + s2[2]);
    *value = r->cache_sub_phi[FS_SUB_SUMS * u + f];
    *dist = h;
    return 1;
}

/* The share of a sub-cell's noise variance that its shrinking counts (cache_sub_shrink). The
 * rule below with all of it (1) is the least squared error per sub-cell; a camera ray
 * crosses several sub-cells of a cell, where their noise partly cancels and a structure
 * shrunk away does not, so the image asks for less. Measured on the demo's view and
 * room_fire at 15 s, 2^16 to 2^20 photons: 0.5 was never worse than no shrinking, 1 was
 * at 2^18 on room_fire (docs/theory.md). */
#define FS_SUB_SHRINK_VARIANCE 0.5

/* Each refined cell's sub-cells, per order, shrunk towards the cell's own linear
 * reconstruction (its row of cache_lin at the sub-cell's centre) where they differ from it
 * by little against their noise: value = lin + s (raw - lin), s = max(0, 1 - var / (raw -
 * lin)^2) (the positive-part shrinkage rule). var is the sub-cell's noise variance, k raw
 * with k pooled over the cell's sub-cells from the two halves of the photons (var(raw) =
 * var(even - odd), and a track-length tally's variance grows as its mean); then the cell's
 * sum is restored (scaled back to the raw sum), so its mean is its own photons'. The odd
 * half is carried along so that even - odd is s times what it was: the noise measurement
 * (C.6) sees the shrunk cache's noise. */
static void cache_sub_shrink(FsRenderer *r) {
    const FsGrid *g = &r->grid;
    const int R = r->cache_refine, n = R * R * R;
    FS_FOR_RUN_CELLS(g, rs, v) {
        const long first = fs_sub_first(r, v);
        if (first < 0) continue;
        const float *row = r->cache_lin + 12 * v;
        float *phi = r->cache_sub_phi + FS_SUB_SUMS * (size_t)first;
        for (int f = 0; f < 2; ++f) {
            double d2 = 0.0, raw_sum = 0.0, new_sum = 0.0;
            for (int i = 0; i < n; ++i) {
                const double raw = phi[FS_SUB_SUMS * i + f], diff = raw - 2.0 * phi[FS_SUB_SUMS * i + 2 + f];
                d2 += diff * diff;
                raw_sum += raw;
            }
            if (!(raw_sum > 0)) continue;
            const double k = FS_SUB_SHRINK_VARIANCE * d2 / raw_sum, centre = fs_luminance(row + 6 * f);
            for (int i = 0; i < n; ++i) {
                const int sc[3] = {i / (R * R), (i / R) % R, i % R};
                double lin = 1.0;
                for (int a = 0; a < 3; ++a) lin += row[6 * f + 3 + a] * ((sc[a] + 0.5) / R - 0.5) * g->d[a];
                lin *= centre;
                float *raw = phi + FS_SUB_SUMS * i + f, *odd = phi + FS_SUB_SUMS * i + 2 + f;
                const double delta = *raw - lin, var = k * *raw;
                const double s = delta * delta > var ? 1.0 - var / (delta * delta) : 0.0;
                const double value = lin + s * delta, diff = s * (*raw - 2.0 * *odd);
                *raw = (float)value;
                *odd = (float)(0.5 * (value - diff));
                new_sum += value;
            }
            if (new_sum > 0) {
                const double back = raw_sum / new_sum;
                for (int i = 0; i < n; ++i) {
                    phi[FS_SUB_SUMS * i + f] = (float)(phi[FS_SUB_SUMS * i + f] * back);
                    phi[FS_SUB_SUMS * i + 2 + f] = (float)(phi[FS_SUB_SUMS * i + 2 + f] * back);
                }
            }
        }
    }
}

/* The refined cells' sub-cells as cache_lin's rows: phi / 4pi (the sub-cell's luminance in
 * its cell's colour) and the relative slope of its luminance per metre, the minmod of the
 * one-sided slopes (as fs_cache_linearise, with the distances to the neighbours, which may
 * be sub-cells or cells). -1: out of memory. */
static int cache_sub_linearise(FsRenderer *r) {
    if (!r->cache_sub_phi || !r->cache_n_sub) return 0;
    cache_sub_shrink(r);
    const FsGrid *g = &r->grid;
    const int R = r->cache_refine;
    float *lin = (float *)calloc(12 * r->cache_n_sub, sizeof(float));
    if (!lin) return -1;
    FS_FOR_RUN_CELLS(g, rs, v) {
        const long first = fs_sub_first(r, v);
        if (first < 0) continue;
        const FsBlock *b = &g->blocks[rs.run.block];
        const int c[3] = {rs.run.i, rs.run.j, fs_run_k(&rs.run, v)};
        for (int index = 0; index < R * R * R; ++index) {
            const int sc[3] = {index / (R * R), (index / R) % R, index % R};
            const size_t u = (size_t)first + (size_t)index;
            for (int f = 0; f < 2; ++f) {
                /* the sub-cell's luminance in its cell's colour */
                const float *cell = (f ? r->cache_multiple : r->cache_single) + 3 * v;
                const double here = r->cache_sub_phi[FS_SUB_SUMS * u + f], whole = fs_luminance(cell);
                float *row = lin + 12 * u + 6 * f;
                for (int a = 0; a < 3; ++a) row[a] = whole > 0 ? (float)(cell[a] * (here / whole)) : 0.0f;
                for (int a = 0; a < 3; ++a) {
                    double up, d_up, down, d_down, slope = 0.0;
                    if (here > 0 && sub_neighbour(r, b, c, sc, a, 1, f, &up, &d_up) &&
                        sub_neighbour(r, b, c, sc, a, -1, f, &down, &d_down))
                        slope = minmod((up - here) / d_up, (here - down) / d_down) / here;
                    row[3 + a] = (float)slope;
                }
            }
        }
    }
    r->cache_sub_lin = lin;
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
    FS_FOR_RUN_CELLS(&r->grid, rs, v) { /* each block's cells: slopes within the block */
        if (!every_cell && !(r->grid.sigma_s[v] > 0)) continue;
        const FsBlock *b = &r->grid.blocks[rs.run.block];
        const long stride[3] = {(long)b->n[1] * b->n[2], b->n[2], 1};
        const int ijk[3] = {rs.run.i, rs.run.j, fs_run_k(&rs.run, v)};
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
    r->cache_lin = lin;
    if (cache_sub_linearise(r)) return -1;
    if (r->bvh && cache_surface_light(r)) return -1;
    /* the camera rays, the control variate and the surfaces read only the rows and that */
    free(r->cache_single);
    free(r->cache_multiple);
    free(r->cache_flux);
    r->cache_single = r->cache_multiple = r->cache_flux = NULL;
    return 0;
}

/* The cache's own noise as a field camera rays can integrate: rows in cache_lin's layout
 * whose first channel of each order is the luminance of the even-numbered photons' share
 * of phi/4pi less the odd-numbered photons' share (sums of independent deposits of half
 * the photons each: the difference's mean is zero and its variance the whole cache's, in
 * every cell and for every integral of the cells), with the whole cache's slopes, so that
 * the camera march applies to it the very linear reconstruction it applies to phi. Frees
 * r->cache_half; NULL if it is not there or memory is short. The refined cells' sub-cells
 * likewise into *sub_rows (NULL where there are none). */
float *fs_cache_noise_rows(FsRenderer *r, float **sub_rows) {
    float *half = r->cache_half;
    r->cache_half = NULL;
    *sub_rows = NULL;
    if (r->cache_sub_lin && r->cache_sub_phi && (*sub_rows = (float *)calloc(12 * r->cache_n_sub, sizeof(float))))
        for (size_t u = 0; u < r->cache_n_sub; ++u)
            for (int f = 0; f < 2; ++f) {
                const float *lin = r->cache_sub_lin + 12 * u;
                const double odd = r->cache_sub_phi[FS_SUB_SUMS * u + 2 + f];
                (*sub_rows)[12 * u + 6 * f] = (float)(fs_luminance(lin + 6 * f) - 2.0 * odd);
                for (int a = 0; a < 3; ++a) (*sub_rows)[12 * u + 6 * f + 3 + a] = lin[6 * f + 3 + a];
            }
    free(r->cache_sub_phi);
    r->cache_sub_phi = NULL;
    if (!half || !r->cache_lin) { free(half); return NULL; }
    const FsGrid *g = &r->grid;
    float *rows = (float *)calloc(12 * g->n_voxels, sizeof(float));
    if (rows)
        FS_FOR_RUN_CELLS(g, rs, v) {
            const float *lin = r->cache_lin + 12 * v;
            float *row = rows + 12 * v;
            for (int f = 0; f < 2; ++f) {
                /* the whole is even + odd (the halves' sums), so even - odd = whole - 2 odd */
                row[6 * f] = (float)(fs_luminance(lin + 6 * f) - 2.0 * half[2 * v + f]);
                for (int a = 0; a < 3; ++a) row[6 * f + 3 + a] = lin[6 * f + 3 + a];
            }
        }
    free(half);
    return rows;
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
    if (r->cache_sub_lin && fs_sub_first(r, v) >= 0) { /* the sub-cell p is in, linear about its centre */
        const int R = r->cache_refine;
        int sc[3];
        for (int a = 0; a < 3; ++a) {
            const double h = g->d[a] / R, x = rel[a] + 0.5 * g->d[a];
            sc[a] = (int)floor(x / h);
            sc[a] = sc[a] < 0 ? 0 : sc[a] > R - 1 ? R - 1 : sc[a];
            rel[a] = x - (sc[a] + 0.5) * h;
        }
        row = r->cache_sub_lin + 12 * ((size_t)fs_sub_first(r, v) + (size_t)((sc[0] * R + sc[1]) * R + sc[2]));
    }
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

/* The integrals of Eq. C.3 over a piece of length len (m) of extinction st whose
 * transmittance ex = e^{-st len} is already formed: I0 = (1 - ex) / st (transmittance_integral
 * from that exp: one exp per piece, not two; 1 - ex loses at most 1e-12 relative for
 * x > 1e-4) and I1 = (1 - ex (1 + x)) / st^2, with their series where x = st len is small. */
static inline void piece_integrals(double st, double len, double ex, double *I0, double *I1) {
    const double x = st * len, inv_st = x > 1e-4 ? 1.0 / st : 0.0;
    *I0 = x > 1e-4 ? (1.0 - ex) * inv_st : len * (1.0 - 0.5 * x);
    *I1 = x > 1e-2 ? (1.0 - ex * (1.0 + x)) * inv_st * inv_st : len * len * (0.5 - x / 3.0);
}

/* Eq. C.3 on one piece of a cell: the cached in-scattering, linear about the row's centre,
 * S(s) = S (1 + g.(rel + s dir)) with S = sigma_s phi / (4 pi), so A = S (1 + g.rel) and
 * B = S g.dir, against the transmittance; Ts the transmittance to the piece times sigma_s,
 * I0 and I1 the piece's integrals, rel its entry point from the row's centre. */
static inline void scatter_linear(const float *row, double Ts, double I0, double I1, const double rel[3],
                                  const double dir[3], double s1[3], double s2[3]) {
    const double a1 = Ts * (I0 * (1.0 + row[3] * rel[0] + row[4] * rel[1] + row[5] * rel[2]) +
                           I1 * (row[3] * dir[0] + row[4] * dir[1] + row[5] * dir[2]));
    const double a2 = Ts * (I0 * (1.0 + row[9] * rel[0] + row[10] * rel[1] + row[11] * rel[2]) +
                           I1 * (row[9] * dir[0] + row[10] * dir[1] + row[11] * dir[2]));
    for (int c = 0; c < 3; ++c) {
        s1[c] += a1 * row[c];
        s2[c] += a2 * row[6 + c];
    }
}

/* A refined cell's segment (extinction st, Ts the transmittance to it times sigma_s) piece
 * by piece of its sub-cells, each linear about its centre; the transmittance carried from
 * piece to piece (one exp a piece). */
FS_NOINLINE void scatter_sub(const FsRenderer *r, size_t first, const FsSeg *seg, const double o[3],
                             const double dir[3], double st, double Ts, double s1[3], double s2[3]) {
    const FsGrid *g = &r->grid;
    const int R = r->cache_refine;
    double lo[3], h[3];
    fs_seg_cell_lo(g, seg, lo);
    for (int a = 0; a < 3; ++a) h[a] = g->d[a] / R;
    FsSubWalk sw;
    fs_sub_begin(lo, g->d, R, o, dir, seg->ta, seg->tb, &sw);
    double sa, sb, T = Ts;
    int index;
    while (fs_sub_next(&sw, &sa, &sb, &index)) {
        const double len = sb - sa, ex = exp(-st * len);
        double I0, I1;
        piece_integrals(st, len, ex, &I0, &I1);
        const int sc[3] = {index / (R * R), (index / R) % R, index % R};
        double rel[3];
        for (int a = 0; a < 3; ++a) rel[a] = o[a] + sa * dir[a] - (lo[a] + (sc[a] + 0.5) * h[a]);
        scatter_linear(r->cache_sub_lin + 12 * (first + (size_t)index), T, I0, I1, rel, dir, s1, s2);
        T *= ex;
    }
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
    const int32_t *sub_of = r->cache_sub_lin ? r->cache_sub_of : NULL;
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
        double I0, I1;
        piece_integrals(st, len, ex, &I0, &I1);
        if (emission && g->emits[v])
            for (int a = 0; a < 3; ++a) e[a] += T * I0 * emission[3 * v + a];
        if (lin && sigma_s[v] > 0.0f) {
            if (sub_of && sub_of[v]) {
                scatter_sub(r, (size_t)sub_of[v] - 1, &seg, o, dir, st, T * sigma_s[v], s1, s2);
            } else {
                /* the entry point from the cell's centre */
                const double rel[3] = {o[0] + seg.ta * dir[0] - (seg.b->lo[0] + (ci + 0.5) * g->d[0]),
                                       o[1] + seg.ta * dir[1] - (seg.b->lo[1] + (cj + 0.5) * g->d[1]),
                                       o[2] + seg.ta * dir[2] - (seg.b->lo[2] + (ck + 0.5) * g->d[2])};
                scatter_linear(lin + 12 * v, T * sigma_s[v], I0, I1, rel, dir, s1, s2);
            }
        }
        tau += x;
        T *= ex;
        if (tau > FS_TAU_MAX) break;
    }
    march_result(e, s1, s2, tau, out);
}

/* A surface's reflected radiance in cache mode (Eq. S.2) from the photons: the incident
 * irradiance on a surface of normal n (facing the camera) from the half-range fluxes of the
 * medium cell in front of it, H_a+- = \int L max(0, +-w_a) dw, the light crossing it in
 * each direction along each axis (the photons' tracks times |w_a|, by the sign of w_a):
 *   E = sum_a n_a^2 H_a(towards the surface)   (Eq. C.5),
 * exact for a surface facing along an axis (FDS's obstructions and walls) whatever the
 * light's directions where it does not change along the surface within a cell (beside the
 * flame it does: docs/theory.md), and for any n in isotropic light (H = phi / 4); the light the
 * surface sends back (moving away from it) is not counted. L_r = rho E / pi, with the colour
 * of phi: every light the photons carry (fire, lamps, world, other surfaces) and no Monte-
 * Carlo noise. BIASED: the cell's light over its volume rather than at the surface, blended
 * between the cells' centres and over a cell along the surface; for a tilted surface the
 * weights n_a^2 (a beam along an axis onto a surface at 45 degrees reads 0.71 of its
 * irradiance, 0.5 with this weighting). */
/* The irradiance factor (4 E / phi) phi (RGB) at q, blended trilinearly between the eight
 * cells' centres about it, cells without light (behind the surface, where no photon goes,
 * or solid) left out and the weights renormalised; the weight found. */
static double surface_light_at(const FsRenderer *r, const float *rows, int clamp, const double q[3],
                               const double n[3], double e[3]) {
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
        const float *light = rows + FS_SURFACE_ROW * v;
        const double phi[3] = {light[0], light[1], light[2]};
        const double lum = fs_luminance_rgb(phi);
        if (!(lum > 0)) continue;
        /* light reaching a surface facing +a moves along -a: the second of the axis's pair */
        double incident = 0.0;
        for (int a = 0; a < 3; ++a) incident += n[a] * n[a] * light[3 + 2 * a + (n[a] > 0.0)];
        double factor = 4.0 * incident / lum; /* 1 in isotropic light, 4 for a beam onto the surface */
        if (clamp) factor = factor < 0.0 ? 0.0 : factor > 4.0 ? 4.0 : factor; /* (the noise field is signed) */
        for (int a = 0; a < 3; ++a) e[a] += wc * phi[a] * factor;
        wsum += wc;
    }
    return wsum;
}

static void shade_surface(const FsRenderer *r, const float *rows, int clamp, const double p[3], const double n[3],
                          int tri, double out[3]) {
    const FsGrid *g = &r->grid;
    out[0] = out[1] = out[2] = 0.0;
    if (!rows) return;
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
            const double wq = surface_light_at(r, rows, clamp, q, n, eq);
            if (!(wq > 0)) continue;
            for (int a = 0; a < 3; ++a) e[a] += tent * eq[a] / wq;
            wsum += tent;
        }
    if (!(wsum > 0)) return;
    const float *rho = r->albedo + 3 * (size_t)tri;
    for (int a = 0; a < 3; ++a) out[a] = rho[a] * e[a] / wsum;
}

void fs_shade_surface_cached(const FsRenderer *r, const double p[3], const double n[3], int tri, double out[3]) {
    shade_surface(r, r->cache_surface, 1, p, n, tri, out);
}

double fs_shade_surface_noise(const FsRenderer *r, const double p[3], const double n[3], int tri) {
    double out[3];
    shade_surface(r, r->cache_surface_noise, 0, p, n, tri, out);
    return fs_luminance_rgb(out);
}

/* The same in trilinear mode, over the walker's half cells, where T, sigma_s and j vary
 * along the segment (tau cubic, Eq. M.2): the integrals of T (j + sigma_s phi / (4 pi))
 * by 2-point Gauss-Legendre on each half cell (error far below the cache's own, and the
 * same function the control variate evaluates at collisions, so its mean stays zero to
 * that error), the optical depth at each node exact. */
#define FS_GL_N 2
static const double FS_GL_X[FS_GL_N] = {-0.5773502691896258, 0.5773502691896258};
static const double FS_GL_W[FS_GL_N] = {1.0, 1.0};

/* fs_seg_corners (the same corners and end weights the optical depth uses), as the storage
 * indices of the eight centres. */
static void segment_corners(const FsGrid *g, const FsSeg *sg, const double o[3], const double dir[3], double ta,
                            double len, size_t corner[8], double wa[3], double wb[3]) {
    FsCorners k;
    fs_seg_corners(g, sg, o, dir, ta, len, g->n_blocks > 1, &k, wa, wb, NULL);
    for (int c = 0; c < 8; ++c) corner[c] = fs_corner_index(&k, c);
}

static inline double blend_at(const double v[8], const double wa[3], const double wb[3], double f) {
    const double w[3] = {wa[0] + (wb[0] - wa[0]) * f, wa[1] + (wb[1] - wa[1]) * f, wa[2] + (wb[2] - wa[2]) * f};
    return fs_trilerp(v, w);
}

FS_NOINLINE void march_cached_trilinear(const FsRenderer *r, const double o[3], const double dir[3], double t0,
                                        double t1, int with_emission, FsMarch *out) {
    const FsGrid *g = &r->grid;
    FsWalk w;
    FsSeg seg = {0};
    fs_walk_begin(g, o, dir, t0, t1, &w);
    const float *emission = with_emission && r->s.emission ? g->emission : NULL;
    const int32_t *sub_of = r->cache_sub_lin ? r->cache_sub_of : NULL;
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
        /* the cell's lower corner, for the cache's linear phi about its centre */
        double lo[3];
        fs_seg_cell_lo(g, &seg, lo);
        const double st0 = fs_trilerp(st8, wa);
        int scatters = 0;
        for (int c = 0; c < 8; ++c) scatters |= ss8[c] > 0;
        /* The half cell whole, or in a refined cell piece by piece of its sub-cells (each linear
         * about its own centre, the function fs_cache_phi_at reads at a collision), with the
         * nodes on each piece: phi jumps between sub-cells. */
        const int R = sub_of && sub_of[v] ? r->cache_refine : 1;
        FsSubWalk sw = {0};
        if (R > 1) fs_sub_begin(lo, g->d, R, o, dir, seg.ta, seg.tb, &sw);
        double pa = seg.ta, pb = seg.tb;
        int index = 0, whole = 1;
        while ((emits || scatters) && (R > 1 ? fs_sub_next(&sw, &pa, &pb, &index) : whole--)) {
            const int sc[3] = {index / (R * R), (index / R) % R, index % R};
            const float *row = R > 1 ? r->cache_sub_lin + 12 * ((size_t)sub_of[v] - 1 + (size_t)index)
                                     : r->cache_lin + 12 * v;
            double centre[3];
            for (int a = 0; a < 3; ++a) centre[a] = lo[a] + (sc[a] + 0.5) * g->d[a] / R;
            for (int q = 0; q < FS_GL_N; ++q) {
                const double t = pa + 0.5 * (1.0 + FS_GL_X[q]) * (pb - pa), s_q = t - seg.ta, f = s_q / len;
                /* Eq. M.2 over [0, s_q]: Simpson's rule, exact for the cubic */
                const double tau_q = s_q * (st0 + 4.0 * blend_at(st8, wa, wb, 0.5 * f) + blend_at(st8, wa, wb, f)) / 6.0;
                const double wT = 0.5 * (pb - pa) * FS_GL_W[q] * exp(-tau - tau_q);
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

/* Frees the lighting cache, built or half built: the next pass builds it again. */
void fs_cache_free(FsRenderer *r) {
    free(r->cache_single);
    free(r->cache_multiple);
    free(r->cache_flux);
    free(r->cache_half);
    free(r->cache_lin);
    free(r->cache_surface);
    free(r->cache_surface_noise);
    free(r->cache_sub_of);
    free(r->cache_sub_phi);
    free(r->cache_sub_lin);
    r->cache_single = r->cache_multiple = r->cache_flux = r->cache_half = r->cache_lin = NULL;
    r->cache_surface = r->cache_surface_noise = NULL;
    r->cache_sub_of = NULL;
    r->cache_sub_phi = r->cache_sub_lin = NULL;
    r->cache_n_sub = 0;
}
