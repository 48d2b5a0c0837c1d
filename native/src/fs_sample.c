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
