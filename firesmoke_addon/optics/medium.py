"""Optical coefficients of the smoke (visible light), from the FDS fields.

FDS's SOOT EXTINCTION COEFFICIENT is the visible extinction of soot (mass extinction
coefficient x soot density), so it is sigma_t in every model. FDS's ABSORPTION
COEFFICIENT is the grey-gas absorption of its radiation solver (infrared, gas and soot),
not a visible property. The scattering coefficient therefore needs a model:

- "soot" (default): sigma_s = albedo x sigma_t with the visible single-scattering albedo of
  soot, 0.25 by default (reported around 0.2-0.3 for flame soot; Bond & Bergstrom 2006,
  Aerosol Sci. Technol. 40:27). Physically based, and the default for that reason.
- "thesis": sigma_s = extinction - absorption (Eq. 3.3), negatives clamped to 0 by the core
  and counted. Mixes the visible extinction with an infrared absorption; on room_fire_small
  at t = 12 s it gives a median albedo near 0.9.
- "thesis_constant": sigma_s = 7.8 m2/g x soot density (Mulholland & Choi), as the thesis
  compares in its Fig. 5.9.
"""

from __future__ import annotations

import numpy as np

SOOT_ALBEDO = 0.25
MULHOLLAND_CHOI_SCATTERING_M2_KG = 7800.0


def coefficients(extinction_per_m: np.ndarray, absorption_per_m: np.ndarray | None = None,
                 soot_kg_m3: np.ndarray | None = None, model: str = "soot",
                 albedo: float = SOOT_ALBEDO) -> tuple[np.ndarray, np.ndarray]:
    """(sigma_t, sigma_s) in 1/m, float32, for the chosen scattering model."""
    sigma_t = np.maximum(np.asarray(extinction_per_m, dtype=np.float32), 0.0)
    if model == "soot":
        if not 0.0 <= albedo <= 1.0:
            raise ValueError(f"albedo {albedo} is not in [0, 1]")
        sigma_s = sigma_t * np.float32(albedo)
    elif model == "thesis":
        if absorption_per_m is None:
            raise ValueError("the thesis model needs the absorption coefficient")
        sigma_s = (sigma_t - np.asarray(absorption_per_m, dtype=np.float32)).astype(np.float32)
    elif model == "thesis_constant":
        if soot_kg_m3 is None:
            raise ValueError("the constant-coefficient model needs the soot density")
        sigma_s = (MULHOLLAND_CHOI_SCATTERING_M2_KG * np.asarray(soot_kg_m3, dtype=np.float32)).astype(np.float32)
    else:
        raise ValueError(f"medium model {model!r} is not 'soot', 'thesis' or 'thesis_constant'")
    return np.ascontiguousarray(sigma_t), np.ascontiguousarray(sigma_s)
