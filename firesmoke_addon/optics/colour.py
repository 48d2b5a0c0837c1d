"""Fire colour from temperature (Shin 2013, Section 3.3.1), as linear sRGB of unit luminance.

Two ways:
- `locus_rgb`: the Planckian locus by approximation, as the thesis does. Krystek (1985)
  gives CIE 1960 (u, v) for 1000 K <= T < 1667 K (Eq. 3.7); Kang et al. (2002: Kang, Moon,
  Hong, Lee, Cho and Kim; the thesis's reference [25] lists it under Kim) give CIE 1931
  (x, y) by cubic fits for 1667 K <= T <= 25000 K (Eq. 3.10; colour-science's
  CCT_to_xy_Kang2002). (u, v) -> (x, y) by the inverse of Eq. 3.8. Fast: a few polynomials.
- `planck_rgb`: Planck's law integrated against the CIE 1931 2-degree colour matching
  functions, 380-780 nm every 5 nm (cie1931.py).

The thesis's Eq. 3.10 prints 0.2343580e6 where Kang et al. (and colour-science) have
0.2343589e6, and -2.1070379e6 / T^2 in the 4000-25000 K polynomial for x where they have
+2.1070379e6 / T^2 (with the printed sign x(6500 K) would be 0.214, not 0.3135, and x would
jump by 0.26 at 4000 K); the published values are used. Its Eq. 3.9 (x = -6uv / (4v(4v - 2 - uv))) is
not the inverse of its Eq. 3.8;
the inverse is x = 3u / (2u - 8v + 4), y = 2v / (2u - 8v + 4) (docs/theory.md), and that
is what is used. Chromaticity -> XYZ with Y = 1 -> linear sRGB (IEC 61966-2-1, D65);
components outside the sRGB gamut (T below about 1100 K) are clipped at 0 and the
colour rescaled to Y = 1.
"""

from __future__ import annotations

import numpy as np

from .cie1931 import WAVELENGTHS_NM, XYZ_BAR

XYZ_TO_LINEAR_SRGB = np.array([[3.2406, -1.5372, -0.4986],
                               [-0.9689, 1.8758, 0.0415],
                               [0.0557, -0.2040, 1.0570]])
LUMINANCE_WEIGHTS = np.array([0.2126, 0.7152, 0.0722])  # Y of linear sRGB
PLANCK_C1 = 3.741771852e-16   # 2 pi h c^2, W m2
PLANCK_C2 = 1.438776877e-2    # h c / k, m K
T_MIN_K, T_KRYSTEK_MAX_K, T_MAX_K = 1000.0, 1667.0, 25000.0


def krystek_uv(temperature_k):
    """Eq. 3.7: CIE 1960 (u, v) of the Planckian locus (Krystek 1985)."""
    t = np.asarray(temperature_k, dtype=np.float64)
    u = (0.860117757 + 1.54118254e-4 * t + 1.28641212e-7 * t * t) / (1.0 + 8.42420235e-4 * t + 7.08145163e-7 * t * t)
    v = (0.317398726 + 4.22806245e-5 * t + 4.20481691e-8 * t * t) / (1.0 - 2.89741816e-5 * t + 1.61456053e-7 * t * t)
    return u, v


def kang_xy(temperature_k):
    """Eq. 3.10: CIE 1931 (x, y) of the Planckian locus (Kang et al. 2002), 1667-25000 K,
    with Kang et al.'s +2.1070379e6 / T^2 where the thesis prints a minus."""
    t = np.asarray(temperature_k, dtype=np.float64)
    x = np.where(t < 4000.0,
                 -0.2661239e9 / t**3 - 0.2343589e6 / t**2 + 0.8776956e3 / t + 0.179910,
                 -3.0258469e9 / t**3 + 2.1070379e6 / t**2 + 0.2226347e3 / t + 0.240390)
    y = np.where(t < 2222.0, -1.1063814 * x**3 - 1.34811020 * x**2 + 2.18555832 * x - 0.20219683,
                 np.where(t < 4000.0, -0.9549476 * x**3 - 1.37418593 * x**2 + 2.09137015 * x - 0.16748867,
                          3.0817580 * x**3 - 5.87338670 * x**2 + 3.75112997 * x - 0.37001483))
    return x, y


def uv_to_xy(u, v):
    """Inverse of Eq. 3.8 (CIE 1960 UCS to CIE 1931 chromaticity)."""
    d = 2.0 * u - 8.0 * v + 4.0
    return 3.0 * u / d, 2.0 * v / d


def xy_to_uv(x, y):
    """Eq. 3.8."""
    d = 12.0 * y - 2.0 * x + 3.0
    return 4.0 * x / d, 6.0 * y / d


def locus_xy(temperature_k):
    """Chromaticity of the Planckian locus by the thesis's piecewise approximation."""
    t = np.clip(np.asarray(temperature_k, dtype=np.float64), T_MIN_K, T_MAX_K)
    xk, yk = uv_to_xy(*krystek_uv(t))
    xm, ym = kang_xy(np.maximum(t, T_KRYSTEK_MAX_K))
    low = t < T_KRYSTEK_MAX_K
    return np.where(low, xk, xm), np.where(low, yk, ym)


def xy_to_rgb(x, y):
    """Linear sRGB of chromaticity (x, y), negative (out-of-gamut) parts clipped, scaled
    to luminance Y = 1 so that luminance carries the emitted power exactly."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    xyz = np.stack([x / y, np.ones_like(x), (1.0 - x - y) / y], axis=-1)
    # Explicit sums, not `@`: a BLAS call would wake OpenBLAS threads that then spin
    # beside the render threads.
    rgb = np.clip((xyz[..., None, :] * XYZ_TO_LINEAR_SRGB).sum(axis=-1), 0.0, None)
    return rgb / (rgb * LUMINANCE_WEIGHTS).sum(axis=-1, keepdims=True)


def locus_rgb(temperature_k) -> np.ndarray:
    """Fire colour by the Planckian-locus approximation (Eqs. 3.7-3.10), shape (..., 3)."""
    return xy_to_rgb(*locus_xy(temperature_k))


def planck_xyz(temperature_k) -> np.ndarray:
    """CIE XYZ of a blackbody (arbitrary scale) by Planck's law and the CIE 1931 functions."""
    t = np.asarray(temperature_k, dtype=np.float64)[..., None]
    lam = np.asarray(WAVELENGTHS_NM, dtype=np.float64) * 1e-9
    spectral = PLANCK_C1 / lam**5 / np.expm1(PLANCK_C2 / (lam * t))
    return (spectral[..., :, None] * np.asarray(XYZ_BAR)).sum(axis=-2)


def planck_xy(temperature_k):
    xyz = planck_xyz(temperature_k)
    s = xyz.sum(axis=-1)
    return xyz[..., 0] / s, xyz[..., 1] / s


def planck_rgb(temperature_k) -> np.ndarray:
    """Fire colour by Planck's law against the CIE 1931 functions, shape (..., 3)."""
    return xy_to_rgb(*planck_xy(temperature_k))
