"""Geo-referenced tracks (``scanloc run --pipeline gps-slam``): CSV and GeoJSON, atomically.

A :class:`GeoTrack` is an estimated trajectory of the body on the WGS-84 ellipsoid: per sample
the geodetic position, the position in the local east-north-up (ENU) tangent plane at
``origin_geodetic`` with its 1σ per axis, the speed and the heading.

Conventions:

- ``height_m`` is the ellipsoidal height (above the WGS-84 ellipsoid), as in GeoJSON and
  ``sensor_msgs/NavSatFix``; it is not a height above mean sea level;
- ``enu`` and ``sigma_enu`` are metres along east, north, up of the plane tangent at the origin;
- ``heading_deg`` uses the **navigation convention: degrees clockwise from north**, in
  ``[0, 360)``: 0 is north, 90 east, 180 south, 270 west. It is not the ROS / ENU yaw ψ
  (counter-clockwise from east, radians): ``heading = (90° - ψ) mod 360°``
  (:func:`heading_deg_from_yaw`). "North" is the north axis of the tangent plane, which differs
  from the local meridian by the meridian convergence (≈ Δlon · sin(lat), under 0.01° within
  a kilometre of the origin at mid latitudes);
- ``speed_mps`` is what the pipeline reports; :func:`speed_heading_from_velocity` and
  :func:`speed_heading_from_positions` give the horizontal speed over ground and its course.

``track_NAME.csv`` (:func:`write_track_csv`, :func:`read_track_csv`) is loss-free: ``t_ns`` is
the integer, ``time_s`` the same instant as exact decimal seconds (9 decimals, formatted from
the integer), every float the shortest string that round-trips (``repr``). Two ``#`` lines
before the column row hold the track's name and origin (JSON values), so read it with
``pandas.read_csv(path, comment="#")``::

    # name: "ekfi"
    # origin_geodetic: [48.1, 11.5, 520.0]
    # heading_deg: degrees clockwise from north; height_m: above the WGS-84 ellipsoid
    t_ns,time_s,latitude_deg,longitude_deg,height_m,east_m,north_m,up_m,sigma_east_m,...

The GeoJSON file (:func:`write_track_geojson`) is an RFC 7946 ``FeatureCollection`` for map
tools (QGIS, geojson.io, Foxglove): one ``LineString`` per track (``[longitude, latitude,
height]``, 7 decimals of a degree ≈ 1 cm, heights to the millimetre; thinned evenly to at most
10 000 vertices, first and last kept) and optionally one ``Point`` per fix. It is for display:
the CSV has every sample at full precision. Lines crossing the antimeridian are not cut.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from formats.atomic import atomic_write
from formats.errors import FileFormatError, UsageError
from formats.tum import format_stamp_ns, parse_finite_fields, parse_stamp_ns

COLUMNS = ("t_ns", "time_s", "latitude_deg", "longitude_deg", "height_m", "east_m", "north_m",
           "up_m", "sigma_east_m", "sigma_north_m", "sigma_up_m", "speed_mps", "heading_deg")
CONVENTIONS = "heading_deg: degrees clockwise from north; height_m: above the WGS-84 ellipsoid"

GEOJSON_MAX_VERTICES = 10_000
GEOJSON_MAX_POINTS = 10_000
DEGREE_DECIMALS = 7  # 1e-7 degree: 1.1 cm of latitude
HEIGHT_DECIMALS = 3  # millimetres
TIME_S_TOLERANCE_NS = 1_000  # time_s read back may differ from t_ns by this much (float-printed)

CHUNK_ROWS = 4096  # rows formatted at a time when writing (memory flat in track length)

_NAME_LINE = re.compile(r"#\s*name:\s*(.*?)\s*$")
_ORIGIN_LINE = re.compile(r"#\s*origin_geodetic:\s*(.*?)\s*$")


@dataclass(frozen=True)
class GeoTrack:
    """A geo-referenced track of ``N`` samples (see the module doc for the conventions).

    Attributes:
        t_ns: ``(N,)`` int64 stamps, strictly increasing.
        lat_deg, lon_deg: ``(N,)`` WGS-84 geodetic latitude / longitude, degrees.
        height_m: ``(N,)`` ellipsoidal height, m.
        enu: ``(N, 3)`` east, north, up in the tangent plane at ``origin_geodetic``, m.
        sigma_enu: ``(N, 3)`` 1σ of ``enu``, m (>= 0).
        speed_mps: ``(N,)`` speed, m/s.
        heading_deg: ``(N,)`` degrees clockwise from north (0 north, 90 east).
        origin_geodetic: ``(latitude deg, longitude deg, ellipsoidal height m)`` of the ENU origin.
        name: the estimate's name (``"ekfi"``).

    Nothing is checked on construction; every writer checks the values first
    (:func:`validate_track`) and writes nothing when they are bad.
    """

    t_ns: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    height_m: np.ndarray
    enu: np.ndarray
    sigma_enu: np.ndarray
    speed_mps: np.ndarray
    heading_deg: np.ndarray
    origin_geodetic: tuple[float, float, float]
    name: str

    def __len__(self) -> int:
        return int(np.shape(self.t_ns)[0])


# --- heading and speed -----------------------------------------------------------------------

def _wrap_deg(deg: np.ndarray) -> np.ndarray:
    out = np.mod(deg, 360.0) + 0.0  # + 0.0 turns -0.0 into 0.0
    return np.where(out >= 360.0, 0.0, out)  # mod of a tiny negative value rounds to 360.0


def heading_deg_from_yaw(yaw_rad: ArrayLike) -> np.ndarray:
    """Navigation heading (degrees clockwise from north, ``[0, 360)``) from an ENU yaw.

    ``yaw_rad`` is the ROS / ENU yaw: radians counter-clockwise from east (0 east, π/2 north).
    """
    return _wrap_deg(90.0 - np.degrees(np.asarray(yaw_rad, dtype=np.float64)))


def speed_heading_from_velocity(v_enu: ArrayLike, *, min_speed_mps: float = 0.0
                                ) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal speed over ground and its course from ENU velocities ``(N, 3)`` (or ``(N, 2)``).

    Returns:
        ``(N,)`` ``speed_mps = hypot(v_east, v_north)`` and ``(N,)`` ``heading_deg =
        atan2(v_east, v_north)`` in degrees clockwise from north, ``[0, 360)`` (moving north:
        0, east: 90, south: 180, west: 270). A sample at or below ``min_speed_mps`` keeps the
        heading of the last faster sample before it (the first faster one if none is before;
        0 if none is faster), so a stopped track does not snap to north.
    """
    v = np.asarray(v_enu, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] not in (2, 3):
        raise ValueError(f"expected ENU velocities (N, 3) or (N, 2), got {v.shape}")
    speed = np.hypot(v[:, 0], v[:, 1])
    heading = _wrap_deg(np.degrees(np.arctan2(v[:, 0], v[:, 1])))
    moving = speed > min_speed_mps
    if not moving.any():
        return speed, np.zeros_like(heading)
    idx = np.maximum.accumulate(np.where(moving, np.arange(heading.shape[0]), -1))
    idx[idx < 0] = int(np.flatnonzero(moving)[0])  # before the first faster sample
    return speed, heading[idx]


def speed_heading_from_positions(t_ns: ArrayLike, enu: ArrayLike, *, min_speed_mps: float = 0.0
                                 ) -> tuple[np.ndarray, np.ndarray]:
    """Speed over ground and course of a track from its ENU positions ``(N, 3)``.

    Velocities are central differences in time (one-sided at the ends, ``numpy.gradient``);
    see :func:`speed_heading_from_velocity`. A single sample gives speed 0 and heading 0.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    p = np.asarray(enu, dtype=np.float64)
    if t.shape[0] < 2:
        return np.zeros(t.shape[0]), np.zeros(t.shape[0])
    t_s = (t - t[0]) * 1e-9  # relative: keeps the sub-microsecond steps of epoch stamps
    v = np.gradient(p[:, :2], t_s, axis=0)
    return speed_heading_from_velocity(v, min_speed_mps=min_speed_mps)


# --- validation --------------------------------------------------------------------------------

def validate_track(track: GeoTrack, where: object = "<track>") -> GeoTrack:
    """The track with its arrays as contiguous int64 / float64, after checking every value.

    Raises:
        FileFormatError: (naming ``where``) the shapes disagree, ``t_ns`` is not integer, there
            is no sample, a value is NaN/inf, a latitude or longitude is out of range, a σ is
            negative, the stamps do not strictly increase, or the origin or name is bad: the
            checks of ``write_tum``, so that a written file reads back.
    """
    t_ns = np.asarray(track.t_ns)
    if t_ns.ndim != 1:
        raise FileFormatError(where, f"track {track.name!r}: expected t_ns (N,), got {t_ns.shape}")
    n = t_ns.shape[0]
    if not np.issubdtype(t_ns.dtype, np.integer):
        raise FileFormatError(where, f"track {track.name!r}: t_ns must be integer nanoseconds, "
                              f"got dtype {t_ns.dtype}")
    fields: dict[str, np.ndarray] = {}
    for field, shape in (("lat_deg", (n,)), ("lon_deg", (n,)), ("height_m", (n,)),
                         ("enu", (n, 3)), ("sigma_enu", (n, 3)), ("speed_mps", (n,)),
                         ("heading_deg", (n,))):
        arr = np.asarray(getattr(track, field))
        if arr.shape != shape:
            raise FileFormatError(where, f"track {track.name!r}: expected {field} {shape} for "
                                  f"N = {n} stamps, got {arr.shape}")
        if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise FileFormatError(where, f"track {track.name!r}: {field} must be numbers, "
                                  f"got dtype {arr.dtype}")
        arr = np.ascontiguousarray(arr, dtype=np.float64)
        ok = np.isfinite(arr)
        bad = np.flatnonzero(~(ok.all(axis=1) if ok.ndim == 2 else ok))
        if bad.size:
            raise FileFormatError(where, f"track {track.name!r}: sample #{int(bad[0])}: "
                                  f"{field} is not finite")
        fields[field] = arr
    if not isinstance(track.name, str) or not track.name:
        raise FileFormatError(where, f"track name must be a non-empty string, got {track.name!r}")
    if n == 0:
        raise FileFormatError(where, f"track {track.name!r}: no samples to write")
    _check_lat_lon(fields["lat_deg"], fields["lon_deg"], where, f"track {track.name!r}")
    bad = np.flatnonzero((fields["sigma_enu"] < 0).any(axis=1))
    if bad.size:
        raise FileFormatError(where, f"track {track.name!r}: sample #{int(bad[0])}: "
                              "sigma_enu is negative")
    steps = np.flatnonzero(np.diff(t_ns.astype(np.int64)) <= 0)
    if steps.size:
        i = int(steps[0]) + 1
        raise FileFormatError(where, f"track {track.name!r}: sample #{i}: stamp {int(t_ns[i])} "
                              f"ns does not increase (previous {int(t_ns[i - 1])} ns)")
    origin = _check_origin(track.origin_geodetic, where, track.name)
    return dataclasses.replace(track, t_ns=np.ascontiguousarray(t_ns, dtype=np.int64),
                               origin_geodetic=origin, **fields)


def _check_lat_lon(lat: np.ndarray, lon: np.ndarray, where: object, what: str) -> None:
    bad = np.flatnonzero((np.abs(lat) > 90.0) | (np.abs(lon) > 180.0))
    if bad.size:
        i = int(bad[0])
        raise FileFormatError(where, f"{what}: sample #{i}: latitude {lat[i]!r} / longitude "
                              f"{lon[i]!r} deg outside [-90, 90] / [-180, 180]")


def _check_origin(origin: object, where: object, name: str) -> tuple[float, float, float]:
    try:
        lat, lon, h = (float(v) for v in origin)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise FileFormatError(where, f"track {name!r}: origin_geodetic must be (latitude deg, "
                              f"longitude deg, height m), got {origin!r}") from None
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(h)
            and abs(lat) <= 90.0 and abs(lon) <= 180.0):
        raise FileFormatError(where, f"track {name!r}: origin_geodetic {origin!r} is not a finite "
                              "latitude in [-90, 90] and longitude in [-180, 180]")
    return (lat, lon, h)


# --- CSV -------------------------------------------------------------------------------------

def _csv_chunks(track: GeoTrack) -> Iterator[str]:
    yield (f"# name: {json.dumps(track.name)}\n"
           f"# origin_geodetic: {json.dumps(list(track.origin_geodetic))}\n"
           f"# {CONVENTIONS}\n" + ",".join(COLUMNS) + "\n")
    n = len(track)
    for a in range(0, n, CHUNK_ROWS):
        sl = slice(a, a + CHUNK_ROWS)
        floats = np.column_stack([track.lat_deg[sl], track.lon_deg[sl], track.height_m[sl],
                                  track.enu[sl], track.sigma_enu[sl], track.speed_mps[sl],
                                  track.heading_deg[sl]]).tolist()
        # repr(float) is the shortest string that round-trips exactly
        yield "".join(f"{t},{format_stamp_ns(t)}," + ",".join(map(repr, row)) + "\n"
                      for t, row in zip(track.t_ns[sl].tolist(), floats))


def write_track_csv(path: str | os.PathLike[str], track: GeoTrack) -> None:
    """Write ``track`` as ``track_NAME.csv`` (module doc), atomically, a chunk of rows at a time.

    Raises:
        FileFormatError: A value is bad (:func:`validate_track`); nothing is written.
        UsageError: The file cannot be created.
    """
    track = validate_track(track, path)
    with atomic_write(path, "w") as f:
        for chunk in _csv_chunks(track):
            f.write(chunk)


def read_track_csv(path: str | os.PathLike[str]) -> GeoTrack:
    """Read a file of :func:`write_track_csv`: bit-identical arrays, name and origin.

    Raises:
        FileFormatError: Missing name or origin line, other columns, a bad or non-finite value,
            ``time_s`` disagreeing with ``t_ns`` by more than 1 µs, stamps not strictly
            increasing, or no row; the message names the file and line.
        UsageError: The file cannot be read.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as err:
        raise FileFormatError(path, f"not UTF-8 text ({err.reason})") from err
    except OSError as err:
        raise UsageError(f"{path}: cannot read: {err.strerror}") from err
    name: str | None = None
    origin: tuple[float, float, float] | None = None
    header_seen = False
    stamps: list[int] = []
    rows: list[list[float]] = []
    lines: list[int] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            if not header_seen and (m := _NAME_LINE.fullmatch(line)):
                name = _json_value(m.group(1), path, lineno)
                if not isinstance(name, str) or not name:
                    raise FileFormatError(path, f"name must be a non-empty JSON string, got "
                                          f"{m.group(1)}", line=lineno)
            elif not header_seen and (m := _ORIGIN_LINE.fullmatch(line)):
                value = _json_value(m.group(1), path, lineno)
                if not (isinstance(value, list) and len(value) == 3 and all(
                        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
                    raise FileFormatError(path, "origin_geodetic must be [latitude, longitude, "
                                          f"height], got {m.group(1)}", line=lineno)
                origin = _check_origin(value, f"{path}:{lineno}", name or "")
            continue
        fields = [c.strip() for c in line.split(",")]
        if not header_seen:
            if tuple(fields) != COLUMNS:
                raise FileFormatError(path, f"columns must be {','.join(COLUMNS)}; got {line}",
                                      line=lineno)
            header_seen = True
            continue
        if len(fields) != len(COLUMNS):
            raise FileFormatError(path, f"rows need {len(COLUMNS)} columns, got {len(fields)}",
                                  line=lineno)
        stamps.append(_parse_row_stamp(fields[0], fields[1], path, lineno))
        rows.append(parse_finite_fields(COLUMNS[2:], fields[2:], path, lineno))
        lines.append(lineno)
    if name is None:
        raise FileFormatError(path, "no '# name: \"...\"' line before the columns")
    if origin is None:
        raise FileFormatError(path, "no '# origin_geodetic: [lat, lon, height]' line before "
                              "the columns")
    if not header_seen:
        raise FileFormatError(path, "no column row")
    if not rows:
        raise FileFormatError(path, "no samples (no row after the column row)")
    t_ns = np.array(stamps, dtype=np.int64)
    steps = np.flatnonzero(np.diff(t_ns) <= 0)
    if steps.size:
        i = int(steps[0]) + 1
        raise FileFormatError(path, f"t_ns {stamps[i]} does not increase (previous row, line "
                              f"{lines[i - 1]}: {stamps[i - 1]})", line=lines[i])
    v = np.array(rows, dtype=np.float64)
    track = GeoTrack(t_ns=t_ns, lat_deg=v[:, 0], lon_deg=v[:, 1], height_m=v[:, 2],
                     enu=v[:, 3:6], sigma_enu=v[:, 6:9], speed_mps=v[:, 9],
                     heading_deg=v[:, 10], origin_geodetic=origin, name=name)
    return validate_track(track, path)  # ranges and σ >= 0, as the writer checked


def _reject_constant(token: str) -> Any:
    raise ValueError(f"{token} is not a finite number")


def _json_value(text: str, path: Path, lineno: int) -> Any:
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except ValueError as err:
        raise FileFormatError(path, f"not a JSON value: {text} ({err})", line=lineno) from None


def _parse_row_stamp(t_field: str, s_field: str, path: Path, lineno: int) -> int:
    try:
        t = int(t_field)
    except ValueError:
        raise FileFormatError(path, f"t_ns {t_field!r} is not an integer", line=lineno) from None
    if not -(2**63) <= t < 2**63:
        raise FileFormatError(path, f"t_ns {t_field} is outside the int64 range", line=lineno)
    try:
        s_ns = parse_stamp_ns(s_field)
    except (ValueError, OverflowError):
        raise FileFormatError(path, f"time_s {s_field!r} is not a finite number",
                              line=lineno) from None
    if abs(s_ns - t) > TIME_S_TOLERANCE_NS:
        raise FileFormatError(path, f"time_s {s_field} disagrees with t_ns {t}", line=lineno)
    return t


# --- GeoJSON ---------------------------------------------------------------------------------

def thin_indices(n: int, max_n: int) -> np.ndarray:
    """Indices of at most ``max_n`` (>= 2) of ``n`` samples, evenly spread, first and last kept."""
    if n <= max_n:
        return np.arange(n, dtype=np.int64)
    return np.unique(np.linspace(0, n - 1, max_n).round().astype(np.int64))


def iso_time_ns(t_ns: int) -> str:
    """UTC ISO 8601 / RFC 3339 time of a nanosecond stamp (``2024-05-01T12:00:00.000000001Z``)."""
    sec, frac = divmod(int(t_ns), 1_000_000_000)
    when = datetime(1970, 1, 1, tzinfo=UTC) + timedelta(seconds=sec)
    return f"{when:%Y-%m-%dT%H:%M:%S}.{frac:09d}Z"


def _fixed(x: float, decimals: int) -> str:
    """``x`` with at most ``decimals`` decimals, plain notation (no exponent), no ``-0``."""
    s = f"{x:.{decimals}f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _position(lon: float, lat: float, h: float) -> str:
    return (f"[{_fixed(lon, DEGREE_DECIMALS)},{_fixed(lat, DEGREE_DECIMALS)},"
            f"{_fixed(h, HEIGHT_DECIMALS)}]")


def _feature(geometry_type: str, coordinates: str, properties: Mapping[str, Any]) -> str:
    return ('{"type":"Feature","geometry":{"type":"' + geometry_type + '","coordinates":'
            + coordinates + '},"properties":'
            + json.dumps(properties, allow_nan=False, separators=(",", ":")) + "}")


PointSet = tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike]


def _validated_points(name: object, value: PointSet, where: object
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if not isinstance(name, str) or not name:
        raise FileFormatError(where, f"point set names must be non-empty strings, got {name!r}")
    try:
        lat, lon, h, t = value
    except (TypeError, ValueError):
        raise FileFormatError(where, f"points {name!r}: expected (lat_deg, lon_deg, height_m, "
                              "t_ns) arrays") from None
    t = np.asarray(t)
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer):
        raise FileFormatError(where, f"points {name!r}: t_ns must be (N,) integer nanoseconds, "
                              f"got {t.shape} {t.dtype}")
    arrays = []
    for field, arr in (("lat_deg", lat), ("lon_deg", lon), ("height_m", h)):
        arr = np.asarray(arr)
        if arr.shape != t.shape or not (np.issubdtype(arr.dtype, np.floating)
                                        or np.issubdtype(arr.dtype, np.integer)):
            raise FileFormatError(where, f"points {name!r}: expected {field} {t.shape} numbers, "
                                  f"got {arr.shape} {arr.dtype}")
        arr = arr.astype(np.float64)
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise FileFormatError(where, f"points {name!r}: point #{int(bad[0])}: {field} is "
                                  "not finite")
        arrays.append(arr)
    _check_lat_lon(arrays[0], arrays[1], where, f"points {name!r}")
    return arrays[0], arrays[1], arrays[2], t.astype(np.int64)


_TRACK_KEYS = ("name", "kind", "start_time", "end_time", "start_t_ns", "end_t_ns", "n_samples",
               "n_vertices", "origin_geodetic")
_POINT_KEYS = ("name", "kind", "time", "t_ns", "index")


def write_track_geojson(path: str | os.PathLike[str], tracks: Sequence[GeoTrack],
                        points: Mapping[str, PointSet] | None = None,
                        properties: Mapping[str, Any] | None = None, *,
                        max_vertices: int = GEOJSON_MAX_VERTICES,
                        max_points: int = GEOJSON_MAX_POINTS) -> None:
    """Write tracks (and e.g. the GPS fixes) as an RFC 7946 ``FeatureCollection``, atomically.

    Features, in this order:

    - per track a ``LineString`` (a ``Point`` for a one-sample track: a LineString needs two
      positions) of ``[longitude, latitude, height]`` (7 / 7 / 3 decimals), thinned evenly to
      ``max_vertices``, first and last sample kept; properties ``name``, ``kind: "track"``,
      ``start_time`` / ``end_time`` (UTC ISO 8601 to the nanosecond), ``start_t_ns`` /
      ``end_t_ns``, ``n_samples``, ``n_vertices`` and ``origin_geodetic``
      (``{"latitude_deg", "longitude_deg", "height_m"}``);
    - per entry of ``points`` (set name -> ``(lat_deg, lon_deg, height_m, t_ns)`` arrays of
      equal length), a ``Point`` per point, thinned evenly to ``max_points`` per set, first and
      last kept; properties ``name`` (the set's), ``kind: "point"``, ``time``, ``t_ns`` and
      ``index`` (in the arrays given).

    ``properties`` (JSON values, e.g. ``{"pipeline": "gps-slam"}``) are added to every feature.
    Integer ``t_ns`` above 2**53 lose their last digits in JavaScript readers; ``time`` is exact.

    Raises:
        FileFormatError: A track (:func:`validate_track`) or point set holds bad values.
        ValueError: ``properties`` reuse a key scanloc writes, are not JSON (or hold NaN/inf),
            or ``max_vertices`` / ``max_points`` < 2.
        UsageError: The file cannot be created.
    """
    if max_vertices < 2 or max_points < 2:
        raise ValueError(f"max_vertices and max_points must be >= 2, got {max_vertices}, "
                         f"{max_points}")
    extra = dict(properties or {})
    clash = sorted(set(extra) & {*_TRACK_KEYS, *_POINT_KEYS})
    if clash:
        raise ValueError(f"properties {clash} are written by scanloc; use other keys")
    json.dumps(extra, allow_nan=False)  # not JSON: fail before anything is written
    checked = [validate_track(t, path) for t in tracks]
    sets = {name: _validated_points(name, value, path) for name, value in (points or {}).items()}
    with atomic_write(path, "w") as f:
        f.write('{"type":"FeatureCollection","features":[')
        sep = "\n"
        for track in checked:
            f.write(sep + _track_feature(track, extra, max_vertices))
            sep = ",\n"
        for name, (lat, lon, h, t) in sets.items():
            for i in thin_indices(t.shape[0], max_points).tolist():
                props = {"name": name, "kind": "point", "time": iso_time_ns(int(t[i])),
                         "t_ns": int(t[i]), "index": i, **extra}
                f.write(sep + _feature("Point", _position(lon[i], lat[i], h[i]), props))
                sep = ",\n"
        f.write("\n]}\n")


def _track_feature(track: GeoTrack, extra: Mapping[str, Any], max_vertices: int) -> str:
    n = len(track)
    keep = thin_indices(n, max_vertices)
    lat0, lon0, h0 = track.origin_geodetic
    t0, t1 = int(track.t_ns[0]), int(track.t_ns[-1])
    props = {"name": track.name, "kind": "track", "start_time": iso_time_ns(t0),
             "end_time": iso_time_ns(t1), "start_t_ns": t0, "end_t_ns": t1, "n_samples": n,
             "n_vertices": int(keep.shape[0]),
             "origin_geodetic": {"latitude_deg": lat0, "longitude_deg": lon0, "height_m": h0},
             **extra}
    verts = [_position(lo, la, h) for lo, la, h in zip(track.lon_deg[keep].tolist(),
                                                       track.lat_deg[keep].tolist(),
                                                       track.height_m[keep].tolist())]
    if n == 1:
        return _feature("Point", verts[0], props)
    return _feature("LineString", "[" + ",".join(verts) + "]", props)


__all__ = ["COLUMNS", "GEOJSON_MAX_POINTS", "GEOJSON_MAX_VERTICES", "GeoTrack",
           "heading_deg_from_yaw", "iso_time_ns", "read_track_csv", "speed_heading_from_positions",
           "speed_heading_from_velocity", "thin_indices", "validate_track", "write_track_csv",
           "write_track_geojson"]
