"""GNSS fixes in the local ENU frame: validation, covariance, outage windows (Berrabah et al. 2011,
§2: the local tangent plane G at the initial position, eq. 1–2 through ``pipelines.geodesy``).

A ``sensor_msgs/NavSatFix`` becomes a :class:`Fix` (ENU position, 3×3 ENU covariance) or is
rejected with a reason that the runner counts:

==================== =========================================================================
``no_fix``           ``status < 0`` (STATUS_NO_FIX)
``not_finite``       latitude or longitude NaN / inf (real drivers publish NaN without a
                     fix)
``bad_covariance``   a reported covariance that is finite but not positive definite
==================== =========================================================================

``position_covariance_type`` 0 (unknown) — or a reported covariance that is all zero or holds
NaN — takes the configured fallback σ (east, north, up) instead (counted); 1 (approximated),
2 (diagonal known) and 3 (known) are used as reported (ENU m², the order the ROS message
defines).

A fix whose latitude and longitude are finite but whose altitude is not is a **2-D fix** (gpsd
and the receivers' own 2-D mode publish NaN there): it is placed on the frame's reference height,
``horizontal_only`` is set and only east and north are measured (:attr:`Fix.axes`). Its
covariance is the reported horizontal block (the up variance is NaN on such fixes) or the
fallback's, with :data:`UNKNOWN_HEIGHT_SIGMA_M` written for up; the runner counts them
(``fixes_2d``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from formats import records as r
from formats.errors import UsageError
from pipelines.geodesy import LocalTangentPlane

REJECT_REASONS = ("no_fix", "not_finite", "bad_covariance")
UNKNOWN_HEIGHT_SIGMA_M = 1.0e3  # the up σ a 2-D fix is written with: it says nothing of the height


@dataclass(frozen=True)
class Fix:
    """A usable fix: ``enu`` (3,) m in the run's local frame, ``cov_enu`` (3, 3) m²."""

    t_ns: int
    enu: np.ndarray
    cov_enu: np.ndarray
    lat_deg: float
    lon_deg: float
    height_m: float
    cov_reported: bool  # False: the configured fallback was used
    clock_bias_m: float = math.nan  # a single-point solution's receiver clock bias (raw epochs)
    horizontal_only: bool = False  # a 2-D fix: ``enu[2]`` is the reference height, not measured

    @property
    def axes(self) -> tuple[int, ...]:
        """The ENU axes the fix measures: (0, 1) for a 2-D fix, else (0, 1, 2)."""
        return (0, 1) if self.horizontal_only else (0, 1, 2)


def fix_position(fix: r.NavSatFix) -> tuple[float, float, float] | str:
    """``(lat, lon, height)`` of a fix that has one (height NaN: a 2-D fix), else its reject
    reason."""
    if fix.status < 0:
        return "no_fix"
    lat, lon = fix.latitude_deg, fix.longitude_deg
    if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > 90 or abs(lon) > 180:
        return "not_finite"
    return lat, lon, fix.altitude_m if math.isfinite(fix.altitude_m) else math.nan


def fix_covariance(fix: r.NavSatFix, fallback_sigma_m: Sequence[float],
                   horizontal_only: bool = False) -> tuple[np.ndarray, bool] | str:
    """The fix's ENU covariance and whether it was reported (else the fallback), or a reason.
    ``horizontal_only`` (a 2-D fix): only the east–north block is read and checked; up gets
    :data:`UNKNOWN_HEIGHT_SIGMA_M`, uncorrelated."""
    k = 2 if horizontal_only else 3
    cov = np.asarray(fix.position_cov, dtype=np.float64).reshape(3, 3)[:k, :k]
    reported = fix.position_cov_type != 0 and bool(np.all(np.isfinite(cov))) and bool(np.any(cov))
    if reported:
        cov = 0.5 * (cov + cov.T)
        if np.min(np.linalg.eigvalsh(cov)) <= 0:
            return "bad_covariance"
    else:
        cov = np.diag(np.square(np.asarray(fallback_sigma_m, dtype=np.float64)[:k]))
    if horizontal_only:
        full = np.diag([0.0, 0.0, UNKNOWN_HEIGHT_SIGMA_M ** 2])
        full[:2, :2] = cov
        cov = full
    return cov, reported


def to_fix(record: r.NavSatFix, t_ns: int, ltp: LocalTangentPlane,
           fallback_sigma_m: Sequence[float]) -> Fix | str:
    """A NavSatFix in the run's ENU frame, or the reason it cannot be used."""
    lla = fix_position(record)
    if isinstance(lla, str):
        return lla
    flat = not math.isfinite(lla[2])
    cov = fix_covariance(record, fallback_sigma_m, horizontal_only=flat)
    if isinstance(cov, str):
        return cov
    if flat:  # on the frame's reference height: east and north are what is measured
        lla = (lla[0], lla[1], ltp.alt0_m)
    enu = np.asarray(ltp.geodetic_to_enu(*lla), dtype=np.float64).reshape(3)
    return Fix(t_ns, enu, cov[0], *lla, cov_reported=cov[1], horizontal_only=flat)


def parse_origin(text: str) -> tuple[float, float, float]:
    """``--origin LAT,LON,ALT`` (degrees, degrees, metres above the ellipsoid)."""
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"--origin {text!r}: expected LAT,LON,ALT (deg, deg, m)") from None
    if not (abs(lat) <= 90 and abs(lon) <= 180 and math.isfinite(alt) and abs(alt) < 1e5):
        raise UsageError(f"--origin {text!r}: latitude within ±90°, longitude within ±180°, "
                         "altitude within ±100 km")
    return lat, lon, alt


def parse_outages(specs: Sequence[str]) -> list[tuple[float, float]]:
    """``--gps-outage START:DURATION`` values (s from the log start), sorted, non-overlapping."""
    out = []
    for text in specs:
        try:
            start, duration = (float(v) for v in text.split(":"))
        except ValueError:
            raise UsageError(f"--gps-outage {text!r}: expected START:DURATION in seconds from "
                             "the log start, e.g. 90:30") from None
        if not (math.isfinite(start) and math.isfinite(duration) and start >= 0 and duration > 0):
            raise UsageError(f"--gps-outage {text!r}: START >= 0 and DURATION > 0, finite")
        out.append((start, duration))
    out.sort()
    for (s0, d0), (s1, _) in zip(out, out[1:]):
        if s1 < s0 + d0:
            raise UsageError(f"--gps-outage windows {s0:g}:{d0:g} and {s1:g}:… overlap")
    return out


class OutageWindows:
    """Outage windows in log time: ``inside(t_ns)`` once the log start is known."""

    def __init__(self, windows_s: Sequence[tuple[float, float]]) -> None:
        self.windows_s = list(windows_s)
        self.t0_ns: int | None = None

    def start(self, t0_ns: int) -> None:
        if self.t0_ns is None:
            self.t0_ns = int(t0_ns)

    def inside(self, t_ns: int) -> bool:
        if self.t0_ns is None or not self.windows_s:
            return False
        t = (t_ns - self.t0_ns) * 1e-9
        return any(s <= t < s + d for s, d in self.windows_s)

    def absolute_ns(self) -> list[tuple[int, int]]:
        """The windows as ``(start_ns, end_ns)`` (after :meth:`start`)."""
        t0 = self.t0_ns or 0
        return [(t0 + int(round(s * 1e9)), t0 + int(round((s + d) * 1e9)))
                for s, d in self.windows_s]
