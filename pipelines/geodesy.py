"""WGS-84 geodesy: geodetic <-> ECEF <-> local east-north-up (ENU) tangent plane.

The local frame ``G`` of Berrabah et al. 2011 (section 2) is a plane tangent
to the ellipsoid at an origin with known geodetic coordinates: X east, Y north, Z up.
Everything here is pure, vectorised numpy; angles are degrees at the API, metres
everywhere else. Arrays broadcast: scalars give scalars (0-d), ``(N,)`` inputs give
``(N,)`` outputs and ``(..., 3)`` stacks of points give ``(..., 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

WGS84_A_M = 6378137.0  # semi-major axis a
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared, 6.69437999014e-3
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)  # semi-minor axis
WGS84_GM_M3_S2 = 3.986004418e14
WGS84_OMEGA_RAD_S = 7.292115e-5  # Earth rotation rate

_GAMMA_E_MS2 = 9.7803253359  # normal gravity at the equator
_SOMIGLIANA_K = 0.00193185265241  # (b gamma_p) / (a gamma_e) - 1


def prime_vertical_radius_m(lat_deg: ArrayLike) -> np.ndarray:
    """N = a / sqrt(1 - e^2 sin^2 phi): distance from the surface to the Z axis along the normal."""
    s = np.sin(np.radians(lat_deg))
    return WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s * s)


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> np.ndarray:
    """Geodetic latitude, longitude (degrees) and ellipsoidal height (m) to ECEF.

    Returns:
        ``(..., 3)`` ECEF coordinates in metres (broadcast shape of the inputs + 3).
    """
    lat = np.radians(lat_deg)
    lon = np.radians(lon_deg)
    h = np.asarray(alt_m, dtype=float)
    n = prime_vertical_radius_m(lat_deg)
    # Berrabah et al. 2011, eq. 1
    x = (n + h) * np.cos(lat) * np.cos(lon)
    y = (n + h) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * np.sin(lat)
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(xyz_ecef_m: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF ``(..., 3)`` metres to (latitude deg, longitude deg, ellipsoidal height m).

    Bowring's parametric-latitude iteration; four steps reach machine precision
    for any point outside a few km of the Earth's centre, poles included.
    """
    xyz = np.asarray(xyz_ecef_m, dtype=float)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    ep2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared
    beta = np.arctan2(z, (1.0 - WGS84_F) * p)  # parametric latitude, first guess
    for _ in range(4):
        lat = np.arctan2(z + ep2 * WGS84_B_M * np.sin(beta) ** 3,
                         p - WGS84_E2 * WGS84_A_M * np.cos(beta) ** 3)
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
    s, c = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * s * s)
    # stable at the poles and the equator alike (no division by cos or sin)
    h = p * c + z * s - n * (1.0 - WGS84_E2 * s * s)
    return np.degrees(lat), np.degrees(lon), h


def rotation_enu_ecef(lat0_deg: float, lon0_deg: float) -> np.ndarray:
    """``(3, 3)`` rotation taking ECEF vectors to ENU at the origin (Berrabah et al. 2011, eq. 2)."""
    la, lo = np.radians(lat0_deg), np.radians(lon0_deg)
    sla, cla, slo, clo = np.sin(la), np.cos(la), np.sin(lo), np.cos(lo)
    return np.array([
        [-slo, clo, 0.0],
        [-sla * clo, -sla * slo, cla],
        [cla * clo, cla * slo, sla],
    ])


def normal_gravity_ms2(lat_deg: ArrayLike, alt_m: ArrayLike = 0.0) -> np.ndarray:
    """WGS-84 normal gravity magnitude (m/s^2): Somigliana's formula with free-air reduction."""
    s2 = np.sin(np.radians(lat_deg)) ** 2
    g0 = _GAMMA_E_MS2 * (1.0 + _SOMIGLIANA_K * s2) / np.sqrt(1.0 - WGS84_E2 * s2)
    h = np.asarray(alt_m, dtype=float)
    m = WGS84_OMEGA_RAD_S**2 * WGS84_A_M**2 * WGS84_B_M / WGS84_GM_M3_S2
    # second-order free-air term (NIMA TR8350.2, eq. 4-3)
    return g0 * (1.0 - 2.0 / WGS84_A_M * (1.0 + WGS84_F + m - 2.0 * WGS84_F * s2) * h
                 + 3.0 / WGS84_A_M**2 * h * h)


@dataclass(frozen=True)
class LocalTangentPlane:
    """The ENU frame ``G`` tangent to the WGS-84 ellipsoid at a geodetic origin.

    Attributes:
        lat0_deg: origin latitude, degrees north.
        lon0_deg: origin longitude, degrees east.
        alt0_m: origin ellipsoidal height, metres.
    """

    lat0_deg: float
    lon0_deg: float
    alt0_m: float = 0.0

    @property
    def R_enu_ecef(self) -> np.ndarray:
        return rotation_enu_ecef(self.lat0_deg, self.lon0_deg)

    @property
    def origin_ecef_m(self) -> np.ndarray:
        return geodetic_to_ecef(self.lat0_deg, self.lon0_deg, self.alt0_m)

    def ecef_to_enu(self, xyz_ecef_m: ArrayLike) -> np.ndarray:
        """ECEF ``(..., 3)`` to ENU ``(..., 3)`` metres (Berrabah et al. 2011, eq. 2)."""
        d = np.asarray(xyz_ecef_m, dtype=float) - self.origin_ecef_m
        return d @ self.R_enu_ecef.T

    def enu_to_ecef(self, xyz_enu_m: ArrayLike) -> np.ndarray:
        """ENU ``(..., 3)`` to ECEF ``(..., 3)`` metres."""
        return np.asarray(xyz_enu_m, dtype=float) @ self.R_enu_ecef + self.origin_ecef_m

    def geodetic_to_enu(self, lat_deg: ArrayLike, lon_deg: ArrayLike,
                        alt_m: ArrayLike) -> np.ndarray:
        """Geodetic (deg, deg, m) to ENU ``(..., 3)`` metres."""
        return self.ecef_to_enu(geodetic_to_ecef(lat_deg, lon_deg, alt_m))

    def enu_to_geodetic(self, xyz_enu_m: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ENU ``(..., 3)`` metres to (latitude deg, longitude deg, height m)."""
        return ecef_to_geodetic(self.enu_to_ecef(xyz_enu_m))
