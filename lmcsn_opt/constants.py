"""Physical constants and dB helpers (SI units throughout).

References: CODATA 2018 (c, k_B); WGS 84 (NIMA TR8350.2) for the Earth
ellipsoid, mu and J2; TR 38.811 section 6.6.2 uses a mean Earth radius of
6371 km in its slant-range formula.
"""

from __future__ import annotations

import numpy as np

SPEED_OF_LIGHT_MPS = 299_792_458.0
BOLTZMANN_J_PER_K = 1.380_649e-23
BOLTZMANN_DBW_PER_K_HZ = 10.0 * np.log10(BOLTZMANN_J_PER_K)  # -228.599 dBW/K/Hz

# WGS 84
EARTH_EQUATORIAL_RADIUS_M = 6_378_137.0
EARTH_FLATTENING = 1.0 / 298.257_223_563
EARTH_ECCENTRICITY_SQ = EARTH_FLATTENING * (2.0 - EARTH_FLATTENING)
EARTH_MU_M3_PER_S2 = 3.986_004_418e14
EARTH_J2 = 1.082_629_989_05e-3
EARTH_ROTATION_RAD_PER_S = 7.292_115e-5

# Mean radius used by TR 38.811 eq. 6.6-3 (slant range)
EARTH_MEAN_RADIUS_M = 6_371_000.0


def db_to_lin(x_db):
    """Power ratio from decibels."""
    return np.power(10.0, np.asarray(x_db, dtype=float) / 10.0)


def lin_to_db(x_lin):
    """Decibels from a power ratio (0 maps to -inf without a warning)."""
    x = np.asarray(x_lin, dtype=float)
    with np.errstate(divide="ignore"):
        return 10.0 * np.log10(x)
