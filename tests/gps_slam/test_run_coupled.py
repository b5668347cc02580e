"""`scanloc run --pipeline gps-slam` on a log with a camera: EKF-I and the visual EKF-SLAM coupled.

One short simulated drive (a third of the outdoor loop, 5 Hz camera) run once with the visual
SLAM and once without; the assertions compare the three solutions against the simulator's truth.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from formats.errors import DataError
from formats.records import CameraInfo, Header
from pipelines.common.frames import FrameTree
from pipelines.gps_slam.coupled import CoupledRun
from pipelines.gps_slam.runconfig import GpsSlamRunConfig
from pipelines.gps_slam.vslam.config import VslamConfig
from scanloc_cli.main import cli

ORIGIN = "50.8466,4.3528,60"


def invoke(*args: Any) -> Any:
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("coupled") / "short.bag"
    res = invoke("-q", "simulate", "outdoor-gps", "--out", path, "--format", "ros1", "--seed", 5,
                 "--set", "camera_rate_hz=5", "--set", "jpeg_quality=70", "--set", "laps=0.3")
    assert res.exit_code == 0, res.output
    return path


@pytest.fixture(scope="module")
def runs(log: Path) -> dict[str, Path]:
    out = {}
    for name, extra in (("coupled", ()), ("alone", ("--set", "vslam.mode=off"))):
        d = log.parent / name
        res = invoke("-q", "run", log, "--pipeline", "gps-slam", "--origin", ORIGIN, "--out", d,
                     "--no-plots", *extra)
        assert res.exit_code == 0, res.output
        out[name] = d
    return out


def tum(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.loadtxt(path, comments="#", ndmin=2)
    return a[:, 0], a[:, 1:4], a[:, 4:8]


def errors(run: Path, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal position error (m), yaw error (rad) and the 3-D position NEES against truth."""
    tg, xg, qg = tum(run / "ground_truth.tum")
    t, x, q = tum(run / f"trajectory_{name}.tum")
    inside = (t >= tg[0]) & (t <= tg[-1])
    t, x, q = t[inside], x[inside], q[inside]
    g = np.column_stack([np.interp(t, tg, xg[:, k]) for k in range(3)])

    def yaw(qq: np.ndarray) -> np.ndarray:  # x y z w
        return np.arctan2(2 * (qq[:, 3] * qq[:, 2] + qq[:, 0] * qq[:, 1]),
                          1 - 2 * (qq[:, 1] ** 2 + qq[:, 2] ** 2))

    yg = np.unwrap(yaw(qg))
    dyaw = (yaw(q) - np.interp(t, tg, yg) + np.pi) % (2 * np.pi) - np.pi
    cov = np.load(run / f"covariance_{name}.npz")["cov"][inside]
    e = x - g
    if name == "fused":  # world-frame x y z first
        Pp = cov[:, :3, :3]
    else:  # body frame, rotation first: rotate the position block to the world
        R = quat_to_matrix(q)
        Pp = R @ cov[:, 3:, 3:] @ R.transpose(0, 2, 1)
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(Pp), e)
    return np.linalg.norm(e[:, :2], axis=1), dyaw, nees


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def test_a_camera_log_gives_three_solutions_and_the_maps(runs: dict[str, Path]) -> None:
    d = runs["coupled"]
    for f in ("trajectory_ekfi.tum", "trajectory_gps.tum", "trajectory_ekfi_coupled.tum",
              "trajectory_fused.tum", "covariance_fused.npz", "track_fused.csv",
              "landmarks.csv", "submaps.csv", "frames.csv", "loop_closures.csv", "landmarks.ply"):
        assert (d / f).is_file(), f
    m = json.loads((d / "manifest.json").read_text())
    assert m["status"] == "complete"
    assert m["parts"] == ["ekf-i", "v-slam"]
    assert m["vslam"]["frames"] > 100 and m["vslam"]["landmarks"] > 50
    assert m["vslam"]["submaps"] >= 2  # Th⁺ = 60 reached at least once in 40 s
    counts = m["counts"]
    assert counts["vslam_observations_matched"] > 10 * m["vslam"]["frames"]
    assert counts["coupled_odometry_averaged_with_vslam"] > 0  # the loop back into EKF-I
    assert not (runs["alone"] / "trajectory_fused.tum").exists()


def test_the_integration_filter_alone_is_not_changed_by_the_coupling(runs: dict[str, Path]) -> None:
    _, a, qa = tum(runs["alone"] / "trajectory_ekfi.tum")
    _, b, qb = tum(runs["coupled"] / "trajectory_ekfi.tum")
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(qa, qb)
    _, c, _ = tum(runs["coupled"] / "trajectory_ekfi_coupled.tum")
    assert np.max(np.abs(c - a)) > 1e-6  # the coupled one did use the V-SLAM's velocity


def test_the_camera_improves_the_heading_and_keeps_the_position(runs: dict[str, Path]) -> None:
    e_i, yaw_i, _ = errors(runs["coupled"], "ekfi")
    e_f, yaw_f, nees = errors(runs["coupled"], "fused")
    # measured: yaw RMS 1.8° fused against 4.0° EKF-I; horizontal RMS 2.3 against 2.6 m
    assert rms(yaw_f) < 0.8 * rms(yaw_i)
    assert rms(e_f) < rms(e_i) + 0.3
    # measured position ANEES 3.9 (3 expected, correlation-aware 95 % interval about [1.1, 5.7])
    assert 0.5 < float(np.mean(nees)) < 8.0


def test_vslam_on_without_a_camera_is_a_usage_error(tmp_path: Path) -> None:
    log = tmp_path / "nocam.bag"
    res = invoke("-q", "simulate", "outdoor-gps", "--out", log, "--format", "ros1",
                 "--set", "camera_rate_hz=0.001", "--set", "laps=0.05")
    assert res.exit_code == 0, res.output
    res = invoke("-q", "run", log, "--pipeline", "gps-slam", "--origin", ORIGIN, "--out",
                 tmp_path / "o", "--no-plots", "--topic", "image=/nonexistent",
                 "--set", "vslam.mode=on")
    assert res.exit_code == 2
    assert "image" in res.output and "Traceback" not in res.output


def _info(frame: str = "camera_optical_frame") -> CameraInfo:
    K = np.array([[277.0, 0.0, 159.5], [0.0, 277.0, 119.5], [0.0, 0.0, 1.0]])
    return CameraInfo(Header(0, frame), 240, 320, "plumb_bob", np.zeros(5), K, np.eye(3),
                      np.hstack([K, np.zeros((3, 1))]))


def test_a_camera_without_a_transform_is_taken_forward_and_the_run_degraded() -> None:
    run = CoupledRun(GpsSlamRunConfig(), roles={"gps": "/gps/fix", "image": "/i",
                                                "image_info": "/ii"}, frames=FrameTree())
    run._info = _info()
    cam = run._camera("camera_optical_frame")
    np.testing.assert_allclose(cam.R_body_cam @ np.array([0.0, 0.0, 1.0]), [1.0, 0.0, 0.0])
    assert run.degraded and "camera_optical_frame" in run.degraded[0]
    run.close()


def test_a_camera_stamped_in_its_body_frame_is_a_degraded_run() -> None:
    """Images stamped in ``camera_link`` (x forward, z up), not its optical frame: TF links it,
    but its z axis points up, so the camera would look at the sky; the run says so. The same
    frame named optical, or a forward optical frame, passes."""
    from formats import records as r

    def run_with(child: str, quat_xyzw: list[float]) -> CoupledRun:
        frames = FrameTree()
        frames.add(r.TFMessage((r.Transform(r.Header(0, "base_link"), child, np.zeros(3),
                                            np.array(quat_xyzw)),)), static=True)
        run = CoupledRun(GpsSlamRunConfig(), roles={"gps": "/gps/fix", "image": "/i",
                                                    "image_info": "/ii"}, frames=frames)
        run._info = _info()
        run._camera(child)
        run.close()
        return run

    body = run_with("camera_link", [0.0, 0.0, 0.0, 1.0])
    assert len(body.degraded) == 1 and "camera_link has its z axis up" in body.degraded[0]
    assert "vslam.camera_xyz_rpy" in body.degraded[0]
    assert run_with("camera_optical_frame", [0.0, 0.0, 0.0, 1.0]).degraded == []  # named optical
    forward = [-0.5, 0.5, -0.5, 0.5]  # optical z along body x (REP 103 camera -> optical)
    assert run_with("camera_link", forward).degraded == []


def test_camera_extrinsic_tf_without_a_transform_stops_with_the_link_named() -> None:
    cfg = replace(GpsSlamRunConfig(), vslam=VslamConfig(camera_extrinsic="tf"))
    run = CoupledRun(cfg, roles={"gps": "/gps/fix"}, frames=FrameTree())
    run._info = _info()
    with pytest.raises(DataError, match="base_link -> camera_optical_frame"):
        run._camera("camera_optical_frame")
    run.close()


def test_sift_runs_on_a_reduced_image_for_a_large_camera_unless_set() -> None:
    from pipelines.gps_slam.vslam.camera import CameraModel
    from pipelines.gps_slam.vslam.config import auto_pyramid_level
    from pipelines.gps_slam.vslam.slam import VisualSlam

    assert [auto_pyramid_level(w) for w in (320, 400, 401, 640, 1280)] == [0, 0, 1, 1, 2]
    K = np.array([[554.0, 0.0, 319.5], [0.0, 554.0, 239.5], [0.0, 0.0, 1.0]])
    cam = CameraModel(K, np.zeros(5), 640, 480)
    auto = VisualSlam(VslamConfig(), cam, np.ones(3), 100.0)
    fixed = VisualSlam(VslamConfig(pyramid_level=0), cam, np.ones(3), 100.0)
    assert auto.frontend.cfg.pyramid_level == 1 and fixed.frontend.cfg.pyramid_level == 0


def test_without_gps_the_camera_and_the_odometry_carry_the_run(runs: dict[str, Path],
                                                                log: Path) -> None:
    """``gnss=none`` on the camera log (its GPS ignored), started at the truth's first pose: the
    V-SLAM runs on EKF-I's dead reckoning; both stay within metres of the truth, and nothing
    is written for the GPS."""
    from pipelines.geodesy import LocalTangentPlane

    tg, xg, qg = tum(runs["alone"] / "ground_truth.tum")
    yaw0 = float(np.degrees(np.arctan2(2 * (qg[0, 3] * qg[0, 2] + qg[0, 0] * qg[0, 1]),
                                       1 - 2 * (qg[0, 1] ** 2 + qg[0, 2] ** 2))))
    lat, lon, h = LocalTangentPlane(*map(float, ORIGIN.split(","))).enu_to_geodetic(xg[0])
    d = log.parent / "nogps"
    res = invoke("-q", "run", log, "--pipeline", "gps-slam", "--set", "gnss=none",
                 "--origin", f"{float(lat):.9f},{float(lon):.9f},{float(h):.4f}",
                 "--set", f"initial_yaw_deg={yaw0}", "--out", d, "--no-plots")
    assert res.exit_code == 0, res.output
    m = json.loads((d / "manifest.json").read_text())
    assert m["status"] == "complete" and m["parts"] == ["ekf-i", "v-slam"]
    assert m["vslam"]["frames"] > 100 and "vslam_fixes_used" not in m["counts"]
    assert not (d / "trajectory_gps.tum").exists()
    out = {}
    for name in ("ekfi", "fused"):
        t, x, q = tum(d / f"trajectory_{name}.tum")
        inside = (t >= tg[0]) & (t <= tg[-1])
        g = np.column_stack([np.interp(t[inside], tg, xg[:, k]) for k in range(2)])
        e = np.linalg.norm(x[inside, :2] + xg[0, :2] - g, axis=1)
        out[name] = e
    # measured: RMS 0.87 m EKF-I, 3.1 m fused (its position rides on the coupled EKF-I's
    # speed; docs/gps-slam-vslam.md, "Known limitations"); a wrong origin or heading is tens
    assert rms(out["ekfi"]) < 2.0 and rms(out["fused"]) < 6.0


def _without_camera_info(log: Path, out: Path) -> tuple[Path, list[float]]:
    """The log rewritten without its CameraInfo topic (a recording that left it out), and that
    topic's fx, fy, cx, cy."""
    from formats.logreader import open_log
    from formats.logwriter import LogWriter

    k = None
    with open_log(log, time_source="log") as lg, LogWriter(out, "mcap") as w:
        for m in lg.messages({f"r{i}": t.name for i, t in enumerate(lg.topics)}):
            if isinstance(m.record, CameraInfo):
                K = np.asarray(m.record.K).reshape(3, 3)
                k = [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
                continue
            w.write(m.topic, m.record, m.log_ns)
    assert k is not None
    return out, [float(x) for x in k]


def test_images_without_camera_info_run_the_vslam_only_with_camera_intrinsics(
        log: Path, runs: dict[str, Path], tmp_path: Path) -> None:
    bare, k = _without_camera_info(log, tmp_path / "noinfo.mcap")
    res = invoke("-q", "run", bare, "--pipeline", "gps-slam", "--origin", ORIGIN, "--out",
                 tmp_path / "off", "--no-plots")
    assert res.exit_code == 0, res.output
    m = json.loads((tmp_path / "off" / "manifest.json").read_text())
    assert any("no CameraInfo topic" in n and "vslam.camera_intrinsics" in n for n in m["notes"])
    assert not (tmp_path / "off" / "trajectory_fused.tum").exists()
    res = invoke("-q", "run", bare, "--pipeline", "gps-slam", "--origin", ORIGIN, "--out",
                 tmp_path / "on", "--no-plots", "--set", f"vslam.camera_intrinsics={k}")
    assert res.exit_code == 0, res.output
    m = json.loads((tmp_path / "on" / "manifest.json").read_text())
    assert any("from vslam.camera_intrinsics" in n for n in m["notes"])
    # the simulated camera has no distortion: the same camera model, the same fused solution
    _, x, _ = tum(tmp_path / "on" / "trajectory_fused.tum")
    _, x0, _ = tum(runs["coupled"] / "trajectory_fused.tum")
    assert x.shape == x0.shape and np.max(np.abs(x - x0)) < 1e-6


def test_an_uncalibrated_camera_info_names_camera_intrinsics() -> None:
    from pipelines.gps_slam.vslam.camera import CameraModel

    info = replace(_info(), K=np.zeros((3, 3)))
    with pytest.raises(DataError, match=r"vslam\.camera_intrinsics"):
        CameraModel.from_info(info, np.eye(3), np.zeros(3))
    with pytest.raises(Exception, match="fx and fy must be > 0"):
        VslamConfig(camera_intrinsics=(0.0, 277.0, 159.5, 119.5))
