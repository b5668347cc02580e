"""WGS-84 conversions against pymap3d (an independent implementation) to < 1 mm."""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest

from pipelines import geodesy
from pipelines.geodesy import LocalTangentPlane

MM = 1e-3


def _points(n: int = 400) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    lat = rng.uniform(-90.0, 90.0, n)
    lon = rng.uniform(-180.0, 180.0, n)
    alt = rng.uniform(-500.0, 20_000.0, n)
    # poles, equator, antimeridian, prime meridian and a satellite altitude
    lat = np.concatenate([lat, [90.0, -90.0, 0.0, 0.0, 89.9999999, -45.0, 50.8466]])
    lon = np.concatenate([lon, [0.0, 123.0, 180.0, -180.0, 179.9999999, 0.0, 4.3528]])
    alt = np.concatenate([alt, [0.0, 100.0, 0.0, -20.0, 5.0, 2.0e7, 60.0]])
    return lat, lon, alt


def test_geodetic_to_ecef_matches_pymap3d() -> None:
    lat, lon, alt = _points()
    ours = geodesy.geodetic_to_ecef(lat, lon, alt)
    ref = np.column_stack(pymap3d.geodetic2ecef(lat, lon, alt))
    assert ours.shape == (lat.size, 3)
    assert np.max(np.abs(ours - ref)) < MM


def test_ecef_to_geodetic_round_trip_and_pymap3d() -> None:
    lat, lon, alt = _points()
    xyz = np.column_stack(pymap3d.geodetic2ecef(lat, lon, alt))
    la, lo, h = geodesy.ecef_to_geodetic(xyz)
    # compare as positions (longitude is arbitrary at the poles, +-180 are one meridian)
    back = geodesy.geodetic_to_ecef(la, lo, h)
    assert np.max(np.linalg.norm(back - xyz, axis=1)) < MM
    assert np.max(np.abs(h - alt)) < MM
    rla, rlo, rh = pymap3d.ecef2geodetic(xyz[:, 0], xyz[:, 1], xyz[:, 2])
    assert np.max(np.abs(h - rh)) < MM
    # 1e-8 deg of latitude is 1 mm on the ground; pymap3d itself drifts by 5e-5 deg at
    # GNSS-satellite heights, so it is the reference only below 100 km
    assert np.max(np.abs(la - lat)) < 1e-8
    terrestrial = alt < 1e5
    assert np.max(np.abs(la - rla)[terrestrial]) < 1e-8
    away_from_pole = np.abs(lat) < 89.0
    dlon = (lo - rlo + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(dlon[away_from_pole])) < 1e-8


@pytest.mark.parametrize("origin", [(50.8466, 4.3528, 60.0), (-33.9, 151.2, 0.0),
                                    (89.99, -179.99, 300.0), (0.0, 180.0, -10.0),
                                    (-90.0, 0.0, 0.0)])
def test_enu_against_pymap3d(origin: tuple[float, float, float]) -> None:
    lat0, lon0, h0 = origin
    ltp = LocalTangentPlane(lat0, lon0, h0)
    rng = np.random.default_rng(11)
    # points within 20 km of the origin, with the antimeridian crossed for lon0 = +-180
    enu_ref = rng.uniform([-20e3, -20e3, -200.0], [20e3, 20e3, 2e3], size=(200, 3))
    lat, lon, alt = pymap3d.enu2geodetic(enu_ref[:, 0], enu_ref[:, 1], enu_ref[:, 2],
                                         lat0, lon0, h0)
    enu = ltp.geodetic_to_enu(lat, lon, alt)
    assert np.max(np.abs(enu - enu_ref)) < MM
    ref = np.column_stack(pymap3d.geodetic2enu(lat, lon, alt, lat0, lon0, h0))
    assert np.max(np.abs(enu - ref)) < MM
    xyz = np.column_stack(pymap3d.geodetic2ecef(lat, lon, alt))
    ref_e = np.column_stack(pymap3d.ecef2enu(xyz[:, 0], xyz[:, 1], xyz[:, 2], lat0, lon0, h0))
    assert np.max(np.abs(ltp.ecef_to_enu(xyz) - ref_e)) < MM
    assert np.max(np.abs(ltp.enu_to_ecef(enu_ref) - xyz)) < MM
    la, lo, h = ltp.enu_to_geodetic(enu_ref)
    assert np.max(np.linalg.norm(geodesy.geodetic_to_ecef(la, lo, h) - xyz, axis=1)) < MM


def test_enu_rotation_is_orthonormal_and_up_is_the_normal() -> None:
    R = geodesy.rotation_enu_ecef(50.8466, 4.3528)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # a point 100 m straight up the ellipsoid normal is at ENU (0, 0, 100)
    ltp = LocalTangentPlane(50.8466, 4.3528, 60.0)
    np.testing.assert_allclose(ltp.geodetic_to_enu(50.8466, 4.3528, 160.0), [0, 0, 100.0],
                               atol=1e-9)


def test_scalar_inputs_and_normal_gravity() -> None:
    xyz = geodesy.geodetic_to_ecef(0.0, 0.0, 0.0)
    np.testing.assert_allclose(xyz, [geodesy.WGS84_A_M, 0.0, 0.0])
    assert geodesy.WGS84_E2 == pytest.approx(6.69437999014e-3, rel=1e-12)
    # published WGS-84 normal gravity: 9.7803253359 at the equator, 9.8321849378 at the poles
    assert float(geodesy.normal_gravity_ms2(0.0)) == pytest.approx(9.7803253359, abs=1e-9)
    assert float(geodesy.normal_gravity_ms2(90.0)) == pytest.approx(9.8321849378, abs=1e-9)
    # free-air gradient about -3.086e-6 s^-2
    dg = float(geodesy.normal_gravity_ms2(45.0, 1000.0) - geodesy.normal_gravity_ms2(45.0, 0.0))
    assert dg == pytest.approx(-3.086e-3, rel=0.01)
