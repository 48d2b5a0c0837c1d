/* Samplers of the core (Shin 2013, Section 3.4; Pharr & Humphreys, PBRT).
 *
 * - van der Corput and the second Sobol dimension, as 32-bit integers (the first two
 *   dimensions of the Sobol sequence; tests compare them with scipy.stats.qmc.Sobol).
 * - Henyey-Greenstein sampling by the inverse CDF. The thesis's Eq. 3.14 prints
 *   mu = (1/2g)(1 + g^2 - (1 - g^2)/(1 + g s)); the inverse of the HG CDF has that last
 *   term squared, mu = (1/2g)(1 + g^2 - ((1 - g^2)/(1 + g s))^2), s = 2u - 1 (Eq. 3.15).
 *   The squared form is what is implemented (docs/theory.md); the chi-squared test
 *   against the pdf of Eq. 3.19 is what decides.
 */
#include <math.h>

#include "firesmoke.h"
#include "fs_sample.h"

void fs_ball_from(FsRng *rng, double out[3]) {
    double q[3];
    for (int tries = 0; tries < 64; ++tries) {
        for (int a = 0; a < 3; ++a) q[a] = 2.0 * fs_rng_float(rng) - 1.0;
        if (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] <= 1.0) break;
    }
    for (int a = 0; a < 3; ++a) out[a] = q[a];
}

void fs_sample_ball(uint32_t seed, uint32_t stream, uint32_t index, float out[3]) {
    FsRng rng;
    fs_rng_seed(&rng, seed, stream, index);
    double q[3];
    fs_ball_from(&rng, q);
    for (int a = 0; a < 3; ++a) out[a] = (float)q[a];
}

int fs_select_light(uint32_t counter, float rotation, int n) {
    float u = fs_u32_to_unit(fs_van_der_corput(counter)) + rotation;
    u -= floorf(u);
    int l = (int)(u * n);
    return l >= n ? n - 1 : l;
}

uint32_t fs_van_der_corput(uint32_t i) {
    i = (i << 16) | (i >> 16);
    i = ((i & 0x00ff00ffu) << 8) | ((i & 0xff00ff00u) >> 8);
    i = ((i & 0x0f0f0f0fu) << 4) | ((i & 0xf0f0f0f0u) >> 4);
    i = ((i & 0x33333333u) << 2) | ((i & 0xccccccccu) >> 2);
    i = ((i & 0x55555555u) << 1) | ((i & 0xaaaaaaaau) >> 1);
    return i;
}

uint32_t fs_sobol2(uint32_t i) {
    uint32_t r = 0;
    for (uint32_t v = 1u << 31; i; i >>= 1, v ^= v >> 1)
        if (i & 1u) r ^= v;
    return r;
}

/* Sobol' points (Joe & Kuo 2008, the direction numbers of new-joe-kuo-6.21201, the table
 * scipy.stats.qmc.Sobol uses): per dimension its primitive polynomial's bits (the leading
 * and trailing ones included; dimension 0 is the van der Corput sequence) and the initial
 * m_k. */
static const struct {
    uint32_t poly, m[6];
} SOBOL_PARAMS[FS_SOBOL_DIMS] = {
    {1, {1}},           {3, {1}},           {7, {1, 3}},          {11, {1, 3, 1}},
    {13, {1, 1, 1}},    {19, {1, 1, 3, 3}}, {25, {1, 3, 5, 13}},  {37, {1, 1, 5, 5, 17}},
    {41, {1, 1, 5, 5, 5}}, {47, {1, 1, 7, 11, 19}}, {55, {1, 1, 5, 1, 1}}, {59, {1, 1, 1, 3, 11}},
    {61, {1, 3, 5, 5, 31}}, {67, {1, 3, 3, 9, 7, 49}}, {91, {1, 1, 1, 15, 21, 21}}, {97, {1, 3, 1, 13, 27, 49}},
};

void fs_sobol_matrices(uint32_t v[FS_SOBOL_DIMS][32]) {
    for (int d = 0; d < FS_SOBOL_DIMS; ++d) {
        const uint32_t poly = SOBOL_PARAMS[d].poly;
        int s = 0; /* the polynomial's degree */
        while (poly >> (s + 1)) ++s;
        uint32_t m[32];
        for (int k = 0; k < 32; ++k) {
            if (d == 0 || k < s) {
                m[k] = d == 0 ? 1u : SOBOL_PARAMS[d].m[k];
                continue;
            }
            /* m_k = 2 a_1 m_{k-1} ^ 4 a_2 m_{k-2} ^ ... ^ 2^s m_{k-s} ^ m_{k-s} (Bratley & Fox 1988) */
            m[k] = m[k - s] ^ (m[k - s] << s);
            for (int j = 1; j < s; ++j)
                if ((poly >> (s - j)) & 1u) m[k] ^= m[k - j] << j;
        }
        for (int k = 0; k < 32; ++k) v[d][k] = m[k] << (31 - k);
    }
}

uint32_t fs_sobol(const uint32_t v[32], uint32_t index) {
    uint32_t x = 0;
    for (int k = 0; index; index >>= 1, ++k)
        if (index & 1u) x ^= v[k];
    return x;
}

uint32_t fs_owen_scramble(uint32_t x, uint32_t seed) {
    /* base-2 Owen scrambling as a hash of the reversed bits (Burley 2020; this hash is
     * Vegdahl's, as in Cycles' reversed_bit_owen): every point stays uniform, the net stays
     * a net */
    x = fs_van_der_corput(x);
    x ^= x * 0x3d20adeau;
    x += seed;
    x *= (seed >> 16) | 1u;
    x ^= x * 0x05526c56u;
    x ^= x * 0x53a22864u;
    return fs_van_der_corput(x);
}

float fs_hg_pdf(float g, float cos_theta) {
    /* Eq. 3.19 is the pdf in mu = cos(theta); per solid angle it is divided by 2 pi. */
    double denom = 1.0 + (double)g * g - 2.0 * g * cos_theta;
    if (denom < 1e-12) denom = 1e-12;
    return (float)((1.0 - (double)g * g) / (4.0 * FS_PI * denom * sqrt(denom)));
}

void fs_sample_hg(float g, float u, float v, float out[3]) {
    double s = 2.0 * u - 1.0; /* Eq. 3.15 */
    double mu;
    if (fabs(g) < 1e-3) {
        mu = s; /* the g -> 0 limit; Eq. 3.14 divides by g */
    } else {
        double q = (1.0 - (double)g * g) / (1.0 + g * s);
        mu = (1.0 + (double)g * g - q * q) / (2.0 * g); /* Eq. 3.14, squared */
    }
    if (mu > 1.0) mu = 1.0;
    if (mu < -1.0) mu = -1.0;
    double sin_theta = sqrt(fmax(0.0, 1.0 - mu * mu));
    double phi = 2.0 * FS_PI * v;
    out[0] = (float)(sin_theta * cos(phi)); /* Eq. 3.16 */
    out[1] = (float)(sin_theta * sin(phi)); /* Eq. 3.17 */
    out[2] = (float)mu;                     /* Eq. 3.18 */
}
