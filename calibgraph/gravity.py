"""Local gravity magnitude from latitude and height.

WGS-84 normal gravity on the ellipsoid (Somigliana's closed formula) with the free-air
correction to second order in height: NIMA TR8350.2, "Department of Defense World Geodetic
System 1984", 3rd ed., eqs. 4-1 and 4-3.
"""

from __future__ import annotations

import math

_GAMMA_E = 9.7803253359  # normal gravity at the equator, m/s^2
_K = 0.00193185265241  # Somigliana's constant
_E2 = 0.00669437999013  # first eccentricity squared
_A = 6378137.0  # semi-major axis, m
_F = 1.0 / 298.257223563  # flattening
_M = 0.00344978650684  # omega^2 a^2 b / GM


def normal_gravity(latitude_deg: float, height_m: float = 0.0) -> float:
    """Magnitude of normal gravity (m/s^2) at geodetic latitude and height above the ellipsoid."""
    s2 = math.sin(math.radians(latitude_deg)) ** 2
    gamma = _GAMMA_E * (1.0 + _K * s2) / math.sqrt(1.0 - _E2 * s2)
    h = height_m
    return gamma * (1.0 - 2.0 / _A * (1.0 + _F + _M - 2.0 * _F * s2) * h + 3.0 / _A**2 * h * h)
