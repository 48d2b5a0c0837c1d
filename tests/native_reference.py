"""A slow, independent Python/numpy implementation of the thesis-mode estimator, for
comparing the C core sample for sample on tiny images.

It mirrors only what decides the numbers: the random streams (lowbias32 hash and PCG32,
keyed by seed, pixel and sample), the pixel positions (first two Sobol dimensions with
a per-pixel digital shift), the camera, and the estimator (exact per-voxel emission,
stratified in-scattering samples from all fire lights with inverse-square falloff and
the HG phase). The voxel walk and the transmittance are written independently (by
sorting the ray's crossings of every grid plane), not ported from the C code.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

M32 = 0xFFFFFFFF
M64 = 0xFFFFFFFFFFFFFFFF


def hash32(x: int) -> int:
    x &= M32
    x ^= x >> 16
    x = (x * 0x7FEB352D) & M32
    x ^= x >> 15
    x = (x * 0x846CA68B) & M32
    x ^= x >> 16
    return x


class Pcg32:
    def __init__(self, seed: int, pixel: int, sample: int):
        a = hash32(seed ^ hash32(pixel + 0x9E3779B9))
        b = hash32(sample ^ hash32(a + 0x85EBCA6B))
        self.state = 0
        self.inc = ((((a << 32) | b) << 1) | 1) & M64
        self.next_u32()
        self.state = (self.state + ((b << 32) | a)) & M64
        self.next_u32()

    def next_u32(self) -> int:
        old = self.state
        self.state = (old * 6364136223846793005 + self.inc) & M64
        xorshifted = (((old >> 18) ^ old) >> 27) & M32
        rot = old >> 59
        return ((xorshifted >> rot) | (xorshifted << ((-rot) & 31))) & M32

    def next_float(self) -> float:
        return np.float32((self.next_u32() >> 8) * (1.0 / 16777216.0))


def van_der_corput(i: int) -> int:
    return int(f"{i & M32:032b}"[::-1], 2)


def sobol2(i: int) -> int:
    r, v = 0, 1 << 31
    while i:
        if i & 1:
            r ^= v
        i >>= 1
        v ^= v >> 1
    return r


def unit(v: int) -> float:
    return np.float32((v >> 8) * (1.0 / 16777216.0))


def hg(g: float, cos_theta: float) -> float:
    denom = max(1.0 + g * g - 2.0 * g * cos_theta, 1e-12)
    return (1.0 - g * g) / (4.0 * math.pi * denom * math.sqrt(denom))


def segments(lo, d, n, o, w, t0, t1):
    """Voxel segments of the ray o + t w, t in [t0, t1]: (voxel index triple, ta, tb)."""
    ts = [t0, t1]
    for a in range(3):
        if w[a] != 0:
            planes = lo[a] + d[a] * np.arange(n[a] + 1)
            t = (planes - o[a]) / w[a]
            ts.extend(t[(t > t0) & (t < t1)])
    ts = np.unique(ts)
    out = []
    for ta, tb in itertools.pairwise(ts):
        mid = o + 0.5 * (ta + tb) * w
        ijk = tuple(int(min(max(math.floor((mid[a] - lo[a]) / d[a]), 0), n[a] - 1)) for a in range(3))
        out.append((ijk, ta, tb))
    return out


def box(lo, hi, o, w):
    t0, t1 = 0.0, math.inf
    for a in range(3):
        if w[a] == 0:
            if not lo[a] <= o[a] <= hi[a]:
                return None
            continue
        ta, tb = (lo[a] - o[a]) / w[a], (hi[a] - o[a]) / w[a]
        ta, tb = min(ta, tb), max(ta, tb)
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 > t1:
            return None
    return t0, t1


def render(sigma_t, sigma_s, emission, lights, lo, d, camera, step, g, seed, samples):
    n = sigma_t.shape
    lo = np.asarray(lo, float)
    d = np.asarray(d, float)
    hi = lo + d * np.asarray(n)
    width, height = camera["width"], camera["height"]
    fwd = np.asarray(camera["forward"], float)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, camera["up"])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    tan_half = math.tan(0.5 * np.float32(camera["fov_y"]))
    o = np.asarray(camera["position"], float)
    image = np.zeros((height, width, 3))

    def transmittance(p, w, dist):
        tau = 0.0
        hit = box(lo, hi, p, w)
        if hit is None:
            return 1.0
        for ijk, ta, tb in segments(lo, d, n, p, w, hit[0], min(hit[1], dist)):
            tau += sigma_t[ijk] * (tb - ta)
        return math.exp(-tau)

    for row in range(height):
        for x in range(width):
            pixel = row * width + x
            sx_s = hash32((seed * 0x68BC21EB) ^ hash32(pixel * 2 + 1))
            sy_s = hash32((seed * 0x02E5BE93) ^ hash32(pixel * 2 + 2))
            total = np.zeros(3)
            for sample in range(samples):
                rng = Pcg32(seed, pixel, sample)
                rng.next_float()  # the light-sequence rotation, unused with all lights
                jx, jy = unit(van_der_corput(sample) ^ sx_s), unit(sobol2(sample) ^ sy_s)
                sx = (2.0 * (x + jx) / width - 1.0) * tan_half * (width / height)
                sy = (1.0 - 2.0 * (row + jy) / height) * tan_half
                w = fwd + sx * right + sy * up
                w /= np.linalg.norm(w)
                hit = box(lo, hi, o, w)
                if hit is None:
                    continue
                t0, t1 = max(hit[0], 0.0), hit[1]
                offset = rng.next_float()
                T = 1.0
                for ijk, ta, tb in segments(lo, d, n, o, w, t0, t1):
                    st, ss, length = float(sigma_t[ijk]), float(sigma_s[ijk]), tb - ta
                    seg = (1 - math.exp(-st * length)) / st if st > 0 else length
                    total += T * seg * emission[ijk]
                    k = max(0, math.ceil((ta - t0) / step - offset))
                    while t0 + (k + offset) * step < tb:
                        t = t0 + (k + offset) * step
                        k += 1
                        if t < ta or ss <= 0:
                            continue
                        p = o + t * w
                        t_here = T * math.exp(-st * (t - ta))
                        assert t_here >= 0.1, "keep the test scene thin: no Russian roulette (FS_RR_T)"
                        for light in lights:
                            wi = light[:3] - p
                            dist = np.linalg.norm(wi)
                            wi /= dist
                            d2 = max(dist * dist, light[6] ** 2 / 3)
                            tr = transmittance(p, wi, dist)
                            total += t_here * ss * step * hg(g, float(wi @ w)) * tr / d2 * light[3:6]
                    T *= math.exp(-st * length)
            image[row, x] = total / samples
    return image
