"""Geo tracks: loss-free CSV, the heading convention, RFC 7946 GeoJSON (checked with the stdlib)."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import re
from datetime import UTC, datetime
from decimal import Decimal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from formats.errors import FileFormatError
from formats.track_io import (
    COLUMNS,
    GeoTrack,
    heading_deg_from_yaw,
    iso_time_ns,
    read_track_csv,
    speed_heading_from_positions,
    speed_heading_from_velocity,
    write_track_csv,
    write_track_geojson,
)
from pipelines.geodesy import LocalTangentPlane

ORIGIN = (48.137154, 11.576124, 519.25)  # a tangent plane in Munich
LTP = LocalTangentPlane(*ORIGIN)
T0 = 1_714_564_800_123_456_789  # 2024-05-01T12:00:00.123456789Z


def geo_track(enu: np.ndarray, t_ns: np.ndarray, name: str = "ekfi",
              rng: np.random.Generator | None = None) -> GeoTrack:
    """A track through ENU points, geodetic coordinates from the test's LocalTangentPlane."""
    lat, lon, h = LTP.enu_to_geodetic(enu)
    rng = rng or np.random.default_rng(0)
    speed, heading = speed_heading_from_positions(t_ns, enu)
    return GeoTrack(t_ns=np.asarray(t_ns, dtype=np.int64), lat_deg=lat, lon_deg=lon, height_m=h,
                    enu=enu, sigma_enu=rng.uniform(0.01, 3.0, size=enu.shape),
                    speed_mps=speed, heading_deg=heading, origin_geodetic=ORIGIN, name=name)


def random_track(n: int, seed: int = 0, name: str = "ekfi") -> GeoTrack:
    rng = np.random.default_rng(seed)
    t_ns = T0 + np.cumsum(rng.integers(1, 10**8, size=n)).astype(np.int64)
    enu = np.cumsum(rng.normal(size=(n, 3)), axis=0) * [3.0, 3.0, 0.1]
    return geo_track(enu, t_ns, name, rng)


def assert_same_track(a: GeoTrack, b: GeoTrack) -> None:
    for f in dataclasses.fields(GeoTrack):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            assert x.tobytes() == y.tobytes(), f.name  # bit for bit, -0.0 included
        else:
            assert x == y and type(x) is type(y), f.name


# --- CSV -------------------------------------------------------------------------------------

def test_csv_round_trip_is_exact(tmp_path: Path) -> None:
    track = random_track(9000)  # > one write chunk
    lat = track.lat_deg.copy()
    lat[:4] = [0.1, -0.0, 5e-324, 89.99999999999999]  # repr edge cases
    track = dataclasses.replace(track, lat_deg=lat, name='ekf "i", ünïcode',
                                origin_geodetic=(0.1 + 0.2, -1e-300, 519.0))
    path = tmp_path / "track_ekfi.csv"
    write_track_csv(path, track)
    back = read_track_csv(path)
    assert_same_track(back, track)

    lines = path.read_text(encoding="utf-8").splitlines()
    header = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    assert lines[header] == ",".join(COLUMNS)
    assert [line.split(": ", 1)[0] for line in lines[:header]][:2] == ["# name",
                                                                       "# origin_geodetic"]
    for line, t in zip(lines[header + 1:header + 200], track.t_ns.tolist()):
        t_field, s_field = line.split(",")[:2]
        assert int(t_field) == t
        assert Decimal(s_field) == Decimal(t) / 10**9  # time_s = t_ns * 1e-9, exactly
    # what a user would do with it
    frame = pd.read_csv(path, comment="#")
    assert tuple(frame.columns) == COLUMNS
    assert frame["t_ns"].dtype == np.int64
    np.testing.assert_array_equal(frame["t_ns"].to_numpy(), track.t_ns)
    np.testing.assert_array_equal(frame["sigma_up_m"].to_numpy(), track.sigma_enu[:, 2])


def test_csv_writer_checks_like_write_tum(tmp_path: Path) -> None:
    track = random_track(5)
    path = tmp_path / "t.csv"
    nan = track.enu.copy()
    nan[3, 1] = np.nan
    bad = {
        "sample #3: enu is not finite": dataclasses.replace(track, enu=nan),
        r"expected sigma_enu \(5, 3\)": dataclasses.replace(track, sigma_enu=np.zeros((5, 2))),
        "t_ns must be integer": dataclasses.replace(track, t_ns=track.t_ns.astype(float)),
        "sample #2: stamp .* does not increase": dataclasses.replace(
            track, t_ns=track.t_ns[[0, 1, 1, 3, 4]]),
        "no samples": dataclasses.replace(
            track, **{f: getattr(track, f)[:0] for f in ("t_ns", "lat_deg", "lon_deg", "height_m",
                                                         "enu", "sigma_enu", "speed_mps",
                                                         "heading_deg")}),
        "sigma_enu is negative": dataclasses.replace(track, sigma_enu=-track.sigma_enu),
        "latitude .* outside": dataclasses.replace(track, lat_deg=track.lat_deg + 90.0),
        "origin_geodetic": dataclasses.replace(track, origin_geodetic=(math.nan, 0.0, 0.0)),
        "non-empty string": dataclasses.replace(track, name=""),
    }
    for reason, value in bad.items():
        with pytest.raises(FileFormatError, match=reason):
            write_track_csv(path, value)
    assert list(tmp_path.iterdir()) == []  # nothing written, no temporary left


def test_csv_reader_names_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    write_track_csv(path, random_track(4))
    good = path.read_text()
    lines = good.splitlines()
    header = lines.index(",".join(COLUMNS))

    def broken(fix) -> str:
        ls = list(lines)
        fix(ls)
        path.write_text("\n".join(ls) + "\n")
        with pytest.raises(FileFormatError) as err:
            read_track_csv(path)
        return str(err.value)

    def set_cell(row: int, col: int, value: str):
        def fix(ls: list[str]) -> None:
            cells = ls[header + 1 + row].split(",")
            cells[col] = value
            ls[header + 1 + row] = ",".join(cells)
        return fix

    assert broken(set_cell(2, 5, "nan")) == (f"{path}:{header + 4}: east_m is nan, "
                                             "expected a finite number")
    assert "t_ns 'x' is not an integer" in broken(set_cell(0, 0, "x"))
    assert "time_s 1.0 disagrees" in broken(set_cell(1, 1, "1.0"))
    assert "columns must be" in broken(lambda ls: ls.__setitem__(header, "t_ns,time_s"))
    assert "no '# origin_geodetic" in broken(lambda ls: ls.pop(1))
    assert "NaN is not a finite number" in broken(
        lambda ls: ls.__setitem__(1, "# origin_geodetic: [NaN, 1.0, 2.0]"))
    assert "does not increase" in broken(lambda ls: ls.__setitem__(header + 2, ls[header + 1]))
    path.write_text(good)
    read_track_csv(path)


# --- heading convention ----------------------------------------------------------------------

@pytest.mark.parametrize(("direction", "heading"), [
    ((0.0, 1.0), 0.0), ((1.0, 0.0), 90.0), ((0.0, -1.0), 180.0), ((-1.0, 0.0), 270.0),
    ((1.0, 1.0), 45.0), ((-1.0, 1.0), 315.0),
])
def test_heading_is_degrees_clockwise_from_north(direction, heading, tmp_path: Path) -> None:
    n = 50
    t_ns = T0 + np.arange(n, dtype=np.int64) * 100_000_000  # 10 Hz
    enu = np.zeros((n, 3))
    enu[:, :2] = np.outer(np.arange(n) * 0.2, direction)  # 2 m/s along each axis moved
    track = geo_track(enu, t_ns)
    np.testing.assert_allclose(track.heading_deg, heading, atol=1e-9)
    np.testing.assert_allclose(track.speed_mps, 2.0 * np.hypot(*direction), rtol=1e-9)
    # and it survives the file
    write_track_csv(tmp_path / "t.csv", track)
    np.testing.assert_array_equal(read_track_csv(tmp_path / "t.csv").heading_deg,
                                  track.heading_deg)
    # the geodetic positions agree: moving north raises the latitude, east the longitude
    # (moving east along the tangent plane also lowers the latitude a little: the Earth curves)
    if direction[1]:
        assert np.sign(track.lat_deg[-1] - track.lat_deg[0]) == np.sign(direction[1])
    if direction[0]:
        assert np.sign(track.lon_deg[-1] - track.lon_deg[0]) == np.sign(direction[0])


def test_heading_from_yaw_and_wrapping() -> None:
    # ENU yaw (counter-clockwise from east) -> navigation heading
    yaw = np.radians([0.0, 90.0, 180.0, -90.0, 45.0, 90.0 + 1e-14])
    np.testing.assert_allclose(heading_deg_from_yaw(yaw), [90.0, 0.0, 270.0, 180.0, 45.0, 0.0],
                               atol=1e-9)
    h = heading_deg_from_yaw(yaw)
    assert np.all((h >= 0.0) & (h < 360.0))
    _, tiny = speed_heading_from_velocity(np.array([[-1e-300, 1.0, 0.0], [0.0, 1.0, 0.0]]))
    assert tiny.tolist() == [0.0, 0.0] and not np.signbit(tiny).any()  # never 360 or -0


def test_a_stopped_track_keeps_its_heading() -> None:
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -1.0, 0.0],
                  [0.0, 0.0, 5.0]])  # climbing straight up is not moving over ground
    speed, heading = speed_heading_from_velocity(v)
    assert speed.tolist() == [0.0, 1.0, 0.0, 1.0, 0.0]
    assert heading.tolist() == [90.0, 90.0, 90.0, 180.0, 180.0]
    assert speed_heading_from_velocity(np.zeros((3, 3)))[1].tolist() == [0.0, 0.0, 0.0]


# --- GeoJSON ---------------------------------------------------------------------------------

NUMBER = re.compile(r"-?(?:0|[1-9]\d*)(?:\.\d+)?(?:[eE][+-]?\d+)?")
PLAIN_COORD = re.compile(r"-?(?:0|[1-9]\d*)(?:\.\d{1,7})?")  # plain decimal, <= 7 decimals


def _no_constants(token: str) -> None:
    raise AssertionError(f"{token} is not valid JSON (RFC 8259) and not allowed in GeoJSON")


def load_geojson(path: Path) -> dict:
    raw = path.read_bytes()
    assert not raw.startswith(b"\xef\xbb\xbf")  # RFC 7946 section 11: no byte order mark
    return json.loads(raw.decode("utf-8"), parse_constant=_no_constants)


def check_position(pos: object) -> list[float]:
    """RFC 7946 3.1.1: two or three numbers, longitude first, WGS-84 degrees."""
    assert isinstance(pos, list) and len(pos) in (2, 3), pos
    for v in pos:
        assert isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    lon, lat = pos[0], pos[1]
    assert -180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0, pos
    return pos


def check_rfc7946(doc: dict) -> list[dict]:
    """The structure rules of RFC 7946 this writer must follow; returns the features."""
    assert doc["type"] == "FeatureCollection"
    assert "crs" not in doc  # removed by RFC 7946 (WGS-84 only)
    assert isinstance(doc["features"], list)
    for feature in doc["features"]:
        assert feature["type"] == "Feature"
        assert "properties" in feature and isinstance(feature["properties"], (dict, type(None)))
        geometry = feature["geometry"]
        kind, coords = geometry["type"], geometry["coordinates"]
        if kind == "Point":
            check_position(coords)
        elif kind == "LineString":
            assert isinstance(coords, list) and len(coords) >= 2  # 3.1.4: two or more positions
            for pos in coords:
                check_position(pos)
        else:
            raise AssertionError(f"unexpected geometry {kind}")
    return doc["features"]


def optional_independent_check(path: Path) -> None:
    """If the geojson or shapely packages happen to be installed, they must accept the file."""
    if importlib.util.find_spec("geojson") is not None:
        import geojson

        obj = geojson.loads(path.read_text())
        assert obj.is_valid, obj.errors()
    if importlib.util.find_spec("shapely") is not None:
        from shapely.geometry import shape

        for feature in load_geojson(path)["features"]:
            assert shape(feature["geometry"]).is_valid


def test_geojson_structure_and_coordinate_order(tmp_path: Path) -> None:
    n = 300
    s = np.linspace(0.0, 2 * np.pi, n)
    enu = np.column_stack([400.0 * np.sin(s), 250.0 * (1 - np.cos(s)) - 100.0, 3.0 * s])
    t_ns = T0 + np.arange(n, dtype=np.int64) * 200_000_000
    fused = geo_track(enu, t_ns, "ekfi")
    other = geo_track(enu[::3] + [5.0, -5.0, 0.0], t_ns[::3], "ekf_loose")
    fix_enu = enu[::10] + np.random.default_rng(1).normal(scale=2.0, size=(len(enu[::10]), 3))
    fix_lat, fix_lon, fix_h = LTP.enu_to_geodetic(fix_enu)
    path = tmp_path / "tracks.geojson"
    write_track_geojson(path, [fused, other], {"gps_fix": (fix_lat, fix_lon, fix_h, t_ns[::10])},
                        properties={"pipeline": "gps-slam"})

    text = path.read_text()
    features = check_rfc7946(load_geojson(path))
    optional_independent_check(path)
    # every number in a geometry is a plain decimal with at most 7 decimals
    for feature in features:
        coords = json.dumps(feature["geometry"]["coordinates"])
        assert "e" not in coords.lower()
    for raw_coords in re.findall(r'"coordinates":(\[[^"]*\])', text):
        for number in NUMBER.findall(raw_coords):
            assert PLAIN_COORD.fullmatch(number), number

    tracks = [f for f in features if f["properties"]["kind"] == "track"]
    fixes = [f for f in features if f["properties"]["kind"] == "point"]
    assert [f["properties"]["name"] for f in tracks] == ["ekfi", "ekf_loose"]
    assert [f["geometry"]["type"] for f in tracks] == ["LineString", "LineString"]
    assert len(fixes) == len(t_ns[::10]) and all(f["geometry"]["type"] == "Point" for f in fixes)

    for feature, track in zip(tracks, (fused, other)):
        coords = np.array(feature["geometry"]["coordinates"])
        assert coords.shape == (len(track), 3)
        # [lon, lat, height]: the LineString's vertices are the test's own ENU points
        lat, lon, h = LTP.enu_to_geodetic(track.enu)
        np.testing.assert_allclose(coords[:, 0], lon, rtol=0, atol=1e-7)
        np.testing.assert_allclose(coords[:, 1], lat, rtol=0, atol=1e-7)
        np.testing.assert_allclose(coords[:, 2], h, rtol=0, atol=1e-3)
        props = feature["properties"]
        assert props["start_time"] == iso_time_ns(int(track.t_ns[0]))
        assert props["end_time"] == iso_time_ns(int(track.t_ns[-1]))
        assert (props["start_t_ns"], props["end_t_ns"]) == (int(track.t_ns[0]),
                                                            int(track.t_ns[-1]))
        assert props["n_samples"] == props["n_vertices"] == len(track)
        assert props["origin_geodetic"] == {"latitude_deg": ORIGIN[0],
                                            "longitude_deg": ORIGIN[1], "height_m": ORIGIN[2]}
        assert props["pipeline"] == "gps-slam"
    assert tracks[0]["properties"]["start_time"] == "2024-05-01T12:00:00.123456789Z"
    for i, feature in enumerate(fixes):
        lon, lat, h = feature["geometry"]["coordinates"]
        assert abs(lat - fix_lat[i]) <= 1e-7 and abs(lon - fix_lon[i]) <= 1e-7
        props = feature["properties"]
        assert props["name"] == "gps_fix" and props["t_ns"] == t_ns[10 * i]
        assert props["index"] == i and props["pipeline"] == "gps-slam"


def test_iso_times_are_utc() -> None:
    t = T0
    iso = iso_time_ns(t)
    assert iso.endswith("Z") and iso[-11:-1] == f".{t % 10**9:09d}"
    when = datetime.strptime(iso[:19], "%Y-%m-%dT%H:%M:%S").replace(tzinfo=UTC)
    assert int(when.timestamp()) == t // 10**9
    assert iso_time_ns(0) == "1970-01-01T00:00:00.000000000Z"
    assert iso_time_ns(-1) == "1969-12-31T23:59:59.999999999Z"


def test_geojson_thinning_keeps_first_and_last(tmp_path: Path) -> None:
    n = 9999 * 3 + 1  # 10 000 vertices exactly 3 samples apart
    t_ns = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    enu = np.column_stack([np.arange(n) * 0.05, np.zeros(n), np.zeros(n)])  # 1 km east
    track = geo_track(enu, t_ns)
    points = (track.lat_deg, track.lon_deg, track.height_m, track.t_ns)
    path = tmp_path / "t.geojson"
    write_track_geojson(path, [track], {"fix": points})
    features = check_rfc7946(load_geojson(path))
    line = features[0]
    coords = np.array(line["geometry"]["coordinates"])
    assert len(coords) == line["properties"]["n_vertices"] == 10_000
    assert line["properties"]["n_samples"] == n
    np.testing.assert_allclose(coords[[0, -1], 0], track.lon_deg[[0, -1]], rtol=0, atol=1e-7)
    assert line["properties"]["end_time"] == iso_time_ns(int(t_ns[-1]))
    idx = [f["properties"]["index"] for f in features[1:]]
    assert len(idx) == 10_000 and idx[0] == 0 and idx[-1] == n - 1
    assert set(np.diff(idx).tolist()) == {3}  # evenly spread

    # a length not evenly divisible: still <= max, first and last, nearly even steps
    write_track_geojson(path, [track], {"fix": points}, max_vertices=777, max_points=500)
    features = check_rfc7946(load_geojson(path))
    coords = np.array(features[0]["geometry"]["coordinates"])
    assert len(coords) == 777
    np.testing.assert_allclose(coords[[0, -1], 0], track.lon_deg[[0, -1]], rtol=0, atol=1e-7)
    idx = np.array([f["properties"]["index"] for f in features[1:]])
    assert len(idx) == 500 and idx[0] == 0 and idx[-1] == n - 1
    step = (n - 1) / 499
    assert np.diff(idx).min() >= math.floor(step) and np.diff(idx).max() <= math.ceil(step)


def test_geojson_edge_cases(tmp_path: Path) -> None:
    path = tmp_path / "t.geojson"
    one = random_track(1)
    write_track_geojson(path, [one])
    (feature,) = check_rfc7946(load_geojson(path))
    assert feature["geometry"]["type"] == "Point"  # a LineString needs two positions
    assert feature["properties"]["start_time"] == feature["properties"]["end_time"]

    write_track_geojson(path, [])
    assert load_geojson(path) == {"type": "FeatureCollection", "features": []}

    path.unlink()
    track = random_track(5)
    with pytest.raises(ValueError, match="written by scanloc"):
        write_track_geojson(path, [track], properties={"name": "x"})
    with pytest.raises(ValueError, match="Out of range float values"):
        write_track_geojson(path, [track], properties={"rms": math.nan})
    with pytest.raises(FileFormatError, match="point #1: height_m is not finite"):
        write_track_geojson(path, [track], {"fix": ([1.0, 2.0], [3.0, 4.0], [0.0, math.inf],
                                                    np.array([1, 2]))})
    with pytest.raises(FileFormatError, match="longitude .* outside"):
        write_track_geojson(path, [dataclasses.replace(track, lon_deg=track.lon_deg + 360.0)])
    assert list(tmp_path.iterdir()) == []
