"""``scanloc run --pipeline gps-slam`` (part 1, EKF-I) end to end on simulated outdoor logs written
by the real writers, checked against the simulator's exact truth."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from formats import records as r
from formats.logwriter import LogWriter
from formats.track_io import read_track_csv
from formats.tum import read_tum
from pipelines.simulation import outdoor
from scanloc_cli.main import cli

ORIGIN = "50.8466,4.3528,60"  # the simulator's ENU origin (its ground truth's frame)
DURATION_S = 70.0
OUTAGE = (40.0, 10.0)  # the simulated log's own outage: no fixes at all in 40-50 s


def scanloc(*args: Any) -> Any:
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.fixture(scope="module")
def sim() -> list[tuple[str, int, Any]]:
    log = outdoor.make(3, DURATION_S, camera_rate_hz=0.1, gps_outage_start_s=OUTAGE[0],
                       gps_outage_s=OUTAGE[1])
    return [m for m in log.messages if not m[0].startswith("/camera")]


def write(path: Path, msgs: list[tuple[str, int, Any]]) -> Path:
    with LogWriter(path, "mcap") as w:
        for topic, t, rec in msgs:
            w.write(topic, rec, t)
    return path


@pytest.fixture(scope="module")
def log(sim, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write(tmp_path_factory.mktemp("gps") / "outdoor.mcap", sim)


def run_ok(log: Path, out: Path, *args: Any) -> dict[str, Any]:
    res = scanloc("run", log, "--pipeline", "gps-slam", "--origin", ORIGIN, "--out", out, *args)
    assert res.exit_code == 0, res.output
    return json.loads((out / "manifest.json").read_text())


def horizontal_errors(traj_path: Path, gt_path: Path) -> tuple[np.ndarray, np.ndarray]:
    est, gt = read_tum(traj_path), read_tum(gt_path)
    inside = (est.t_ns >= gt.t_ns[0]) & (est.t_ns <= gt.t_ns[-1])
    t = est.t_ns[inside]
    truth = np.column_stack([np.interp(t, gt.t_ns, gt.xyz[:, k]) for k in range(2)])
    return t, np.linalg.norm(est.xyz[inside, :2] - truth, axis=1)


@pytest.fixture(scope="module")
def run(log: Path) -> Path:
    out = log.parent / "out"
    run_ok(log, out, "--no-plots")
    return out


def test_ekfi_beats_gps_alone_and_writes_every_output(run: Path) -> None:
    m = json.loads((run / "manifest.json").read_text())
    assert m["pipeline"] == "gps-slam" and m["status"] == "complete" and m["parts"] == ["ekf-i"]
    assert m["origin_geodetic"] == [50.8466, 4.3528, 60.0] and m["imu"] is True
    assert sorted(m["outputs"]) == sorted(p.name for p in run.iterdir())
    _, e_ekf = horizontal_errors(run / "trajectory_ekfi.tum", run / "ground_truth.tum")
    _, e_gps = horizontal_errors(run / "trajectory_gps.tum", run / "ground_truth.tum")
    rms_ekf, rms_gps = np.sqrt(np.mean(e_ekf ** 2)), np.sqrt(np.mean(e_gps ** 2))
    assert rms_ekf < rms_gps < 5.0, (rms_ekf, rms_gps)
    assert m["counts"]["fixes_used"] > 0.9 * m["counts"]["fixes"]
    track = read_track_csv(run / "track_ekfi.csv")
    ekfi = read_tum(run / "trajectory_ekfi.tum")
    assert np.array_equal(track.t_ns, ekfi.t_ns) and np.allclose(track.enu, ekfi.xyz)
    doc = json.loads((run / "track_ekfi.geojson").read_text())
    kinds = [f["geometry"]["type"] for f in doc["features"]]
    assert doc["type"] == "FeatureCollection" and kinds.count("LineString") == 1
    lon, lat = doc["features"][0]["geometry"]["coordinates"][0][:2]
    assert abs(lat - 50.8466) < 1e-3 and abs(lon - 4.3528) < 1e-3  # RFC 7946: lon, lat
    with (run / "result.mcap").open("rb") as f:
        fixes = [msg for _, ch, _, msg in make_reader(f, decoder_factories=[DecoderFactory()])
                 .iter_decoded_messages() if ch.topic == "/scanloc/ekfi/fix"]
    assert len(fixes) == len(ekfi) and abs(fixes[0].latitude - 50.8466) < 1e-3


def test_the_outage_error_stays_bounded(run: Path) -> None:
    """Through the log's 10 s outage the filter dead-reckons on IMU and wheels."""
    t, e = horizontal_errors(run / "trajectory_ekfi.tum", run / "ground_truth.tum")
    t_s = (t - t[0]) * 1e-9
    during = (t_s >= OUTAGE[0]) & (t_s < OUTAGE[0] + OUTAGE[1])
    before = (t_s >= OUTAGE[0] - 1) & (t_s < OUTAGE[0])
    growth = e[during].max() - e[before].mean()
    assert growth < 1.0, growth


def test_gps_outage_flag_drops_and_keeps_the_fixes(log: Path, tmp_path: Path) -> None:
    m = run_ok(log, tmp_path / "o", "--no-plots", "--gps-outage", "55:5", "--gps-outage", "20:4")
    dropped = read_tum(tmp_path / "o" / "gps_dropped.tum")
    assert m["counts"]["fixes_dropped_outage"] == len(dropped) == 45  # 5 Hz: 20 + 25 fixes
    assert m["gps_outages_s"] == [[20.0, 4.0], [55.0, 5.0]]
    t_s = (dropped.t_ns - read_tum(tmp_path / "o" / "ground_truth.tum").t_ns[0]) * 1e-9
    assert np.all(((t_s >= 20) & (t_s < 24)) | ((t_s >= 55) & (t_s < 60)))


def _edit_fix(rec: r.NavSatFix, **kw: Any) -> r.NavSatFix:
    import dataclasses

    return dataclasses.replace(rec, **kw)


def test_fixes_without_position_or_covariance_are_counted(sim, tmp_path: Path) -> None:
    msgs, k = [], 0
    for topic, t, rec in sim:
        if topic == "/gps/fix":
            if k == 20:
                rec = _edit_fix(rec, latitude_deg=float("nan"))
            elif k == 21:
                rec = _edit_fix(rec, status=-1)
            elif k in (0, 22):  # the first one starts the filter: counted the same way
                rec = _edit_fix(rec, position_cov_type=0, position_cov=np.zeros((3, 3)))
            k += 1
        msgs.append((topic, t, rec))
    m = run_ok(write(tmp_path / "bad.mcap", msgs), tmp_path / "o", "--no-plots")
    c = m["counts"]
    assert c["fixes_not_finite"] == 1 and c["fixes_no_fix"] == 1
    assert c["fixes_fallback_covariance"] == 2 and m["status"] == "complete"


@pytest.mark.parametrize("drop,note", [
    ("/imu/data", "dead-reckons on the odometry"),
    ("/wheel_encoders", None),
])
def test_without_imu_or_without_encoders(sim, tmp_path: Path, drop: str, note: str | None) -> None:
    msgs = [m for m in sim if m[0] != drop and not (drop == "/wheel_encoders" and m[0] == "/odom")]
    m = run_ok(write(tmp_path / "part.mcap", msgs), tmp_path / "o", "--no-plots")
    if note:
        assert any(note in n for n in m["notes"]) and m["imu"] is False
    else:
        assert m["odometry_source"] == "none"
    _, e = horizontal_errors(tmp_path / "o" / "trajectory_ekfi.tum",
                             tmp_path / "o" / "ground_truth.tum")
    assert np.sqrt(np.mean(e ** 2)) < 6.0


def test_fixes_that_arrive_before_the_imu(sim, tmp_path: Path) -> None:
    t0 = sim[0][1]
    msgs = [m for m in sim if not (m[0] == "/imu/data" and m[1] < t0 + 2_000_000_000)]
    m = run_ok(write(tmp_path / "late_imu.mcap", msgs), tmp_path / "o", "--no-plots")
    assert m["status"] == "complete" and m["counts"]["imu_samples"] > 0


def test_bad_options_and_a_log_without_a_valid_fix(log: Path, sim, tmp_path: Path) -> None:
    base = ["run", log, "--pipeline", "gps-slam", "--out", tmp_path / "o"]
    res = scanloc(*base, "--origin", "50.8,abc")
    assert res.exit_code == 2 and "--origin '50.8,abc': expected LAT,LON,ALT" in res.output
    res = scanloc(*base, "--gps-outage", "10")
    assert res.exit_code == 2 and "--gps-outage '10': expected START:DURATION" in res.output
    nofix = [(tp, t, _edit_fix(rec, status=-1) if tp == "/gps/fix" else rec) for tp, t, rec in sim]
    res = scanloc("run", write(tmp_path / "nofix.mcap", nofix), "--pipeline", "gps-slam",
                  "--out", tmp_path / "o2")
    assert res.exit_code == 3 and "no valid GPS fix to start from" in res.output
    assert not (tmp_path / "o").exists() and not (tmp_path / "o2").exists()


def _rotated_imu(sim, keep_tf: bool, seq: str = "zx",
                 angles_deg: tuple[float, ...] = (90, 180)) -> list[tuple[str, int, Any]]:
    """The IMU mounted rotated against base_link (its data in its own frame): by default upside
    down and turned 90°; ``keep_tf``: the log's transform says so."""
    from scipy.spatial.transform import Rotation

    R_bi = Rotation.from_euler(seq, list(angles_deg), degrees=True)
    out = []
    for topic, t, rec in sim:
        if topic == "/imu/data":
            rec = r.Imu(rec.header, rec.quat_xyzw, rec.orientation_cov,
                        R_bi.inv().apply(rec.angular_velocity), rec.angular_velocity_cov,
                        R_bi.inv().apply(rec.linear_acceleration), rec.linear_acceleration_cov)
        if topic == "/tf_static":
            if not keep_tf:
                continue
            rec = r.TFMessage(tuple(
                r.Transform(tf.header, tf.child_frame_id, tf.translation,
                            R_bi.as_quat() if tf.child_frame_id == "imu_link" else tf.quat_xyzw)
                for tf in rec.transforms))
        out.append((topic, t, rec))
    return out


def test_an_imu_rotated_against_the_body_uses_its_transform_or_is_flagged(
        sim, run: Path, tmp_path: Path) -> None:
    m = run_ok(write(tmp_path / "rot.mcap", _rotated_imu(sim, True)), tmp_path / "tf", "--no-plots")
    _, e = horizontal_errors(tmp_path / "tf" / "trajectory_ekfi.tum", tmp_path / "tf" / "ground_truth.tum")
    _, e0 = horizontal_errors(run / "trajectory_ekfi.tum", run / "ground_truth.tum")
    assert m["status"] == "complete"
    assert abs(np.sqrt(np.mean(e ** 2)) - np.sqrt(np.mean(e0 ** 2))) < 0.05  # as if aligned
    res = scanloc("run", write(tmp_path / "rot_notf.mcap", _rotated_imu(sim, False)),
                  "--pipeline", "gps-slam", "--origin", ORIGIN, "--no-plots",
                  "--out", tmp_path / "notf")
    assert res.exit_code == 0
    tilt = re.search(r"warning: the IMU's gravity is (\d+)° off its z axis", res.output)
    assert tilt is not None and int(tilt.group(1)) > 170, res.output
    m = json.loads((tmp_path / "notf" / "manifest.json").read_text())
    assert m["status"] == "degraded" and any("mounted rotated" in d for d in m["degraded"])
    # the same IMU stamped in base_link (a driver's frame_id left at its default): flagged too
    stamped = [(topic, t, dataclasses.replace(
        rec, header=dataclasses.replace(rec.header, frame_id="base_link")))
        if topic == "/imu/data" else (topic, t, rec) for topic, t, rec in _rotated_imu(sim, False)]
    m = run_ok(write(tmp_path / "rot_bl.mcap", stamped), tmp_path / "bl", "--no-plots")
    assert m["status"] == "degraded"
    assert any("stamped in base_link" in d and "mounted rotated" in d for d in m["degraded"])


def test_a_rotated_imu_without_tf_is_fixed_by_imu_xyz_rpy(sim, run: Path, tmp_path: Path) -> None:
    """``--set imu_xyz_rpy=[...]`` (the ZYX angles of the mount) gives the aligned result; with
    ``imu_extrinsic=tf`` the missing transform is a one-line error."""
    from scipy.spatial.transform import Rotation

    log = write(tmp_path / "rot_notf.mcap", _rotated_imu(sim, False))
    # the mount of _rotated_imu as the ZYX angles a user reads off a drawing (R = Rz Ry Rx)
    yaw, pitch, roll = Rotation.from_euler("zx", [90, 180], degrees=True).as_euler("ZYX")
    rpy = f"[0, 0, 0, {float(roll)!r}, {float(pitch)!r}, {float(yaw)!r}]"
    m = run_ok(log, tmp_path / "cfg", "--no-plots", "--set", f"imu_xyz_rpy={rpy}")
    assert m["status"] == "complete", m["degraded"]
    assert any("imu_xyz_rpy" in n for n in m["notes"])
    _, e = horizontal_errors(tmp_path / "cfg" / "trajectory_ekfi.tum",
                             tmp_path / "cfg" / "ground_truth.tum")
    _, e0 = horizontal_errors(run / "trajectory_ekfi.tum", run / "ground_truth.tum")
    assert abs(np.sqrt(np.mean(e ** 2)) - np.sqrt(np.mean(e0 ** 2))) < 0.05
    res = scanloc("run", log, "--pipeline", "gps-slam", "--origin", ORIGIN, "--no-plots",
                  "--set", "imu_extrinsic=tf", "--out", tmp_path / "tf")
    assert res.exit_code == 3 and "no transform base_link -> imu_link" in res.output
    res = scanloc("run", log, "--pipeline", "gps-slam", "--no-plots",
                  "--set", "imu_extrinsic=config", "--out", tmp_path / "c")
    assert res.exit_code == 2 and "imu_xyz_rpy" in res.output


@pytest.mark.parametrize("yaw_deg", [90.0, -35.0])
def test_an_imu_turned_about_z_without_its_transform_stops_the_run_naming_the_fix(
        sim, run: Path, tmp_path: Path, yaw_deg: float) -> None:
    """Gravity does not see a turn about z. The IMU's horizontal force against the wheel
    odometry's acceleration does: without a transform the run stops (exit 2) with the angle and
    the ``imu_xyz_rpy`` that fixes it, and with that setting it matches the aligned run."""
    log = write(tmp_path / "yaw.mcap", _rotated_imu(sim, False, "z", (yaw_deg,)))
    res = scanloc("run", log, "--pipeline", "gps-slam", "--origin", ORIGIN, "--no-plots",
                  "--out", tmp_path / "stop")
    assert res.exit_code == 2, res.output
    got = re.search(r"turned ([+-]\d+)° about z .*set imu_xyz_rpy=(\[[^\]]*\])", res.output)
    assert got is not None, res.output
    assert abs(float(got.group(1)) - yaw_deg) <= 3.0
    m = run_ok(log, tmp_path / "fixed", "--no-plots", "--set", f"imu_xyz_rpy={got.group(2)}")
    assert m["status"] == "complete", m["degraded"]
    assert any(n.startswith("IMU yaw against the wheel odometry: ") for n in m["notes"])
    _, e = horizontal_errors(tmp_path / "fixed" / "trajectory_ekfi.tum",
                             tmp_path / "fixed" / "ground_truth.tum")
    _, e0 = horizontal_errors(run / "trajectory_ekfi.tum", run / "ground_truth.tum")
    assert abs(np.sqrt(np.mean(e ** 2)) - np.sqrt(np.mean(e0 ** 2))) < 0.05
    # the check off: the run goes on, and is far off (what the check is for)
    m = run_ok(log, tmp_path / "off", "--no-plots", "--set", "imu_yaw_check_deg=none")
    _, e1 = horizontal_errors(tmp_path / "off" / "trajectory_ekfi.tum",
                              tmp_path / "off" / "ground_truth.tum")
    assert np.sqrt(np.mean(e1 ** 2)) > 2 * np.sqrt(np.mean(e0 ** 2))


def test_a_transform_that_disagrees_with_the_imus_yaw_marks_the_run_degraded(
        sim, tmp_path: Path) -> None:
    msgs = _rotated_imu(sim, False, "z", (60.0,))
    tf = [(topic, t, rec) for topic, t, rec in sim if topic == "/tf_static"]
    m = run_ok(write(tmp_path / "tfwrong.mcap", msgs + tf), tmp_path / "w",
               "--no-plots")  # the log's transform: the IMU aligned; its data: turned 60°
    assert m["status"] == "degraded"
    said = [re.search(r"turned ([+-]\d+)° about z", d) for d in m["degraded"]
            if "against the IMU pose in use" in d]
    assert said and said[0] is not None and abs(float(said[0].group(1)) - 60.0) <= 3.0


def _start_of(gt_path: Path) -> tuple[str, float, np.ndarray]:
    """``--origin`` at the truth's first position, its heading (deg) and that position (ENU)."""
    from pipelines.geodesy import LocalTangentPlane

    gt = read_tum(gt_path)
    p0 = gt.xyz[0]
    q = gt.quat_xyzw[0]
    yaw = np.degrees(np.arctan2(2 * (q[3] * q[2] + q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2)))
    lat, lon, h = LocalTangentPlane(*map(float, ORIGIN.split(","))).enu_to_geodetic(p0)
    return f"{float(lat):.9f},{float(lon):.9f},{float(h):.4f}", float(yaw), p0


def test_a_log_without_gps_needs_gnss_none_and_then_dead_reckons_from_origin(
        sim, run: Path, tmp_path: Path) -> None:
    """No fix and no raw epoch in the log: ``auto`` stops with the way out named; ``gnss=none``
    without ``--origin`` is a usage error; with both (the origin and heading at the truth's
    start) the run starts exactly there and dead-reckons on the IMU and the wheels: within
    5 m of the truth after 70 s and 175 m (3.5 m measured; 18.8 m before the gyro bias was
    aligned against the odometry's yaw rate: the drive starts on a curve), its covariance
    growing instead of bounded, and no GPS trajectory written."""
    path = write(tmp_path / "nogps.mcap", [m for m in sim if not m[0].startswith("/gps")])
    res = scanloc("run", path, "--pipeline", "gps-slam", "--origin", ORIGIN, "--out",
                  tmp_path / "a")
    assert res.exit_code == 2 and "no gps topic" in res.output and "gnss=none" in res.output
    res = scanloc("run", path, "--pipeline", "gps-slam", "--set", "gnss=none", "--out",
                  tmp_path / "b")
    assert res.exit_code == 2 and "gnss=none needs --origin" in res.output
    bare = write(tmp_path / "bare.mcap", [m for m in sim if m[0] in ("/gps/fix", "/mocap/pose")])
    res = scanloc("run", bare, "--pipeline", "gps-slam", "--set", "gnss=none", "--origin",
                  ORIGIN, "--out", tmp_path / "d")
    assert res.exit_code == 2 and "needs an IMU or odometry" in res.output
    assert not (tmp_path / "d").exists()
    origin, yaw0, p0 = _start_of(run / "ground_truth.tum")
    out = tmp_path / "c"
    res = scanloc("run", path, "--pipeline", "gps-slam", "--set", "gnss=none", "--origin", origin,
                  "--set", f"initial_yaw_deg={yaw0}", "--out", out, "--no-plots")
    assert res.exit_code == 0, res.output
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "complete" and any("gnss=none" in n for n in m["notes"])
    assert "fixes" not in m["counts"] and not (out / "trajectory_gps.tum").exists()
    est = read_tum(out / "trajectory_ekfi.tum")
    np.testing.assert_allclose(est.xyz[0], 0.0, atol=0.05)  # the start is the origin
    gt = read_tum(out / "ground_truth.tum")
    truth = np.column_stack([np.interp(est.t_ns, gt.t_ns, gt.xyz[:, k]) for k in range(2)])
    err = np.linalg.norm(est.xyz[:, :2] + p0[:2] - truth, axis=1)
    assert err[0] < 0.05 and err[-1] < 5.0, (err[0], err[-1])
    track = read_track_csv(out / "track_ekfi.csv")  # geo-referenced from --origin
    np.testing.assert_allclose(track.origin_geodetic, [float(v) for v in origin.split(",")])
    np.testing.assert_allclose(track.enu, est.xyz, atol=1e-6)
    P = np.load(out / "covariance_ekfi.npz")["cov"]
    assert np.trace(P[-1, 3:5, 3:5]) > 10 * np.trace(P[len(P) // 10, 3:5, 3:5])


def _rms(out: Path) -> float:
    _, e = horizontal_errors(out / "trajectory_ekfi.tum", out / "ground_truth.tum")
    return float(np.sqrt(np.mean(e ** 2)))


@pytest.mark.parametrize("origin", [True, False])
def test_2d_fixes_with_a_nan_altitude_update_east_and_north(sim, run: Path, tmp_path: Path,
                                                             origin: bool) -> None:
    """gpsd and receivers in 2-D mode publish NaN altitude (and a NaN up variance): such fixes
    are used horizontally, not rejected, and the horizontal track is as good as with 3-D fixes."""
    msgs = []
    for topic, t, rec in sim:
        if topic == "/gps/fix":
            cov = np.array(rec.position_cov, dtype=np.float64).reshape(3, 3)
            cov[2, :] = cov[:, 2] = np.nan
            rec = _edit_fix(rec, altitude_m=float("nan"), position_cov=cov)
        msgs.append((topic, t, rec))
    log = write(tmp_path / "flat.mcap", msgs)
    out = tmp_path / "o"
    if origin:
        m = run_ok(log, out, "--no-plots")
    else:
        res = scanloc("run", log, "--pipeline", "gps-slam", "--out", out, "--no-plots")
        assert res.exit_code == 0, res.output
        m = json.loads((out / "manifest.json").read_text())
        assert any("2-D" in n and "--origin" in n for n in m["notes"])
    c, ref = m["counts"], json.loads((run / "manifest.json").read_text())["counts"]
    assert c["fixes_2d"] == c["fixes"] and c.get("fixes_not_finite", 0) == 0
    assert c["fixes_used"] > 0.9 * c["fixes"] and m["status"] == "complete"
    if origin:  # the ground truth is in the same frame only when the origin is given
        assert _rms(out) < 1.2 * _rms(run) + 0.1, (_rms(out), _rms(run))
        gps = read_tum(out / "trajectory_gps.tum")
        assert np.allclose(gps.xyz[:, 2], 0.0, atol=0.01)  # placed on the frame's height
    assert ref["fixes_used"] > 0.9 * ref["fixes"]


def test_a_wheel_that_counts_backwards_stops_the_run_and_wheel_signs_reads_it(
        sim, run: Path, tmp_path: Path) -> None:
    """The right side's counts negated (a mirrored motor): the robot seems to spin in place, a
    one-line error names ``wheel_signs``; with ``wheel_signs=[1, -1]`` the run is the plain one."""
    msgs = [(topic, t, _edit_fix(rec, position=rec.position * np.array([1.0, -1.0])))
            if topic == "/wheel_encoders" else (topic, t, rec) for topic, t, rec in sim]
    log = write(tmp_path / "mirrored.mcap", msgs)
    res = scanloc("run", log, "--pipeline", "gps-slam", "--origin", ORIGIN, "--no-plots",
                  "--out", tmp_path / "bad")
    assert res.exit_code == 2, res.output
    assert "turned opposite ways" in res.output and "wheel_signs=[1, -1]" in res.output
    assert len(res.output.strip().splitlines()) == 1
    run_ok(log, tmp_path / "ok", "--no-plots", "--set", "wheel_signs=[1, -1]")
    np.testing.assert_array_equal(read_tum(tmp_path / "ok" / "trajectory_ekfi.tum").xyz,
                                  read_tum(run / "trajectory_ekfi.tum").xyz)


def _accelerations(sim, f) -> list[tuple[str, int, Any]]:
    return [(topic, t, dataclasses.replace(rec, linear_acceleration=f(rec)))
            if topic == "/imu/data" else (topic, t, rec) for topic, t, rec in sim]


def test_an_imu_that_reports_in_g_is_read_as_g_and_a_gravity_free_one_is_refused(
        sim, run: Path, tmp_path: Path) -> None:
    """A driver that reports linear_acceleration in g (|f| ≈ 1 at rest) is taken as g with a
    note, and the run is the plain one; a gravity-free topic stops the run naming the key;
    an explicit unit is taken as said."""
    in_g = write(tmp_path / "g.mcap", _accelerations(
        sim, lambda rec: np.asarray(rec.linear_acceleration) / 9.80665))
    m = run_ok(in_g, tmp_path / "g", "--no-plots")
    assert any("taken as g" in n for n in m["notes"])
    np.testing.assert_allclose(read_tum(tmp_path / "g" / "trajectory_ekfi.tum").xyz,
                               read_tum(run / "trajectory_ekfi.tum").xyz, atol=1e-6)
    plain = json.loads((run / "manifest.json").read_text())
    assert not any("taken as g" in n for n in plain["notes"])

    free = write(tmp_path / "free.mcap", _accelerations(
        sim, lambda rec: np.asarray(rec.linear_acceleration) - np.array([0.0, 0.0, 9.81])))
    res = scanloc("run", free, "--pipeline", "gps-slam", "--origin", ORIGIN, "--no-plots",
                  "--out", tmp_path / "bad")
    assert res.exit_code == 2, res.output
    assert len(res.output.strip().splitlines()) == 1
    assert "no gravity in it" in res.output and "imu_accel_unit" in res.output
    assert "--topic imu=" in res.output and not (tmp_path / "bad").exists()
    m = run_ok(in_g, tmp_path / "said", "--no-plots", "--set", "imu_accel_unit=g")
    assert not any("taken as g" in n for n in m["notes"])  # said, not guessed
    np.testing.assert_array_equal(read_tum(tmp_path / "said" / "trajectory_ekfi.tum").xyz,
                                  read_tum(tmp_path / "g" / "trajectory_ekfi.tum").xyz)


def test_one_input_stamped_a_year_ahead_stops_or_is_skipped(sim, tmp_path: Path) -> None:
    """A header-stamp glitch: one IMU message a year late (it had the strapdown integrate the
    year in 50 ms steps: the run hung). Now a data error naming it, with the partial result;
    --skip-bad skips it and the run equals the clean one."""
    imu = next(topic for topic, _, rec in sim if isinstance(rec, r.Imu))
    year_ns = 365 * 86_400 * 10**9
    msgs, done = [], False
    for topic, t, rec in sim:
        if topic == imu and not done and t > sim[0][1] + 20 * 10**9:
            rec = dataclasses.replace(rec, header=dataclasses.replace(
                rec.header, stamp_ns=rec.header.stamp_ns + year_ns))
            done = True
        msgs.append((topic, t, rec))
    log = write(tmp_path / "glitch.mcap", msgs)
    res = scanloc("run", log, "--pipeline", "gps-slam", "--origin", ORIGIN, "--no-plots",
                  "--out", tmp_path / "stop")
    assert res.exit_code == 3 and "Traceback" not in res.output
    assert "after the filter's time; inputs more than 60 s apart are not integrated" in res.output
    assert json.loads((tmp_path / "stop" / "manifest.json").read_text())["status"] == "partial"
    m = run_ok(log, tmp_path / "skip", "--no-plots", "--skip-bad")
    assert m["topics"][imu]["bad"] == 1
    clean = read_tum(tmp_path / "skip" / "trajectory_ekfi.tum")
    assert clean.t_ns[-1] - clean.t_ns[0] < 2 * DURATION_S * 1e9
