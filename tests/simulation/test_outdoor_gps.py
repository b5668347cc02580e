"""Physics of the ``outdoor-gps`` scenario: GPS noise and outage, IMU, encoders, camera."""

from __future__ import annotations

import cv2
import numpy as np
import pymap3d
import pytest

from pipelines.simulation import outdoor
from pipelines.simulation.camera import Patch, PinholeCamera, render

NS = 1_000_000_000


def _collect(log, topics: set[str]) -> dict[str, list]:  # type: ignore[no-untyped-def]
    out: dict[str, list] = {t: [] for t in topics}
    for topic, _t, rec in log.messages:
        if topic in out:
            out[topic].append(rec)
    return out


@pytest.fixture(scope="module")
def gps_log():  # type: ignore[no-untyped-def]
    # the GPS stream alone (no camera) over the full two laps
    log = outdoor.make(4, None, camera_rate_hz=0.1)
    return log, _collect(log, {"/gps/fix"})["/gps/fix"]


def test_gps_fixes_match_truth_within_the_configured_noise(gps_log) -> None:  # type: ignore[no-untyped-def]
    log, fixes = gps_log
    model, cfg = log.truth["model"], log.truth["config"]
    t_ns, bias, white, outage = model.gps_fix_errors()
    keep = ~outage
    stamps = np.array([f.header.stamp_ns for f in fixes])
    np.testing.assert_array_equal(stamps, t_ns[keep])
    lat = np.array([f.latitude_deg for f in fixes])
    lon = np.array([f.longitude_deg for f in fixes])
    alt = np.array([f.altitude_m for f in fixes])
    # back to the local frame with an independent implementation
    enu = np.column_stack(pymap3d.geodetic2enu(lat, lon, alt, cfg.lat0_deg, cfg.lon0_deg, cfg.alt0_m))
    truth = model.state(stamps)
    err = enu - np.column_stack([truth["xy"], np.zeros(len(stamps))])
    sigma, b = np.asarray(cfg.gps_sigma_m), bias[keep]
    # the error is exactly bias + white noise
    np.testing.assert_allclose(err, b + white[keep], atol=1e-3)
    assert np.mean(np.all(np.abs(err) <= 4 * sigma + np.abs(b), axis=1)) >= 0.99
    resid = err - b
    np.testing.assert_allclose(resid.std(axis=0), sigma, rtol=0.15)
    assert np.all(np.abs(resid.mean(axis=0)) < 4 * sigma / np.sqrt(len(resid)))
    # total error of the order of the seed's "GPS alone: 3.6 m"
    assert 0.5 < np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1))) < 8.0
    f = fixes[0]
    assert f.position_cov_type == 2 and f.status == 0
    np.testing.assert_allclose(np.diag(f.position_cov), sigma**2 + np.asarray(cfg.gps_bias_sigma_m) ** 2)


def test_gps_bias_is_first_order_gauss_markov(gps_log) -> None:  # type: ignore[no-untyped-def]
    log, _ = gps_log
    cfg = log.truth["config"]
    _, bias, _, _ = log.truth["model"].gps_fix_errors()
    phi = np.exp(-1.0 / (cfg.gps_rate_hz * cfg.gps_bias_tau_s))
    for axis in range(3):
        x0, x1 = bias[:-1, axis], bias[1:, axis]
        slope = float(x0 @ x1 / (x0 @ x0))
        assert slope == pytest.approx(phi, abs=2e-3)
        drive = x1 - phi * x0
        assert drive.std() == pytest.approx(cfg.gps_bias_sigma_m[axis] * np.sqrt(1 - phi**2), rel=0.1)


@pytest.mark.parametrize("start_s", [10.0, 90.0])
def test_no_fixes_inside_the_outage(start_s: float) -> None:
    log = outdoor.make(1, 150.0, camera_rate_hz=0.1, gps_outage_start_s=start_s)
    fixes = _collect(log, {"/gps/fix"})["/gps/fix"]
    t = (np.array([f.header.stamp_ns for f in fixes]) - log.truth["start_ns"]) / NS
    assert not np.any((t >= start_s) & (t < start_s + 30.0))
    gaps = np.diff(t)
    assert gaps.max() == pytest.approx(30.2, abs=1e-6)  # 30 s + one 0.2 s period
    assert len(fixes) == 150 * 5 - 30 * 5


def test_noise_free_imu_integrates_to_the_trajectory() -> None:
    log = outdoor.make(2, 80.0, noise=False, camera_rate_hz=0.1)
    model = log.truth["model"]
    imu = _collect(log, {"/imu/data"})["/imu/data"]
    t = np.array([m.header.stamp_ns for m in imu])
    gyro = np.array([m.angular_velocity for m in imu])
    acc = np.array([m.linear_acceleration for m in imu])
    assert imu[0].orientation_cov[0, 0] == -1.0
    np.testing.assert_allclose(acc[0], [0, 0, model.g_ms2], atol=1e-12)  # at rest: +g on z
    assert model.g_ms2 == pytest.approx(9.8110, abs=5e-4)  # normal gravity at 50.85 N, 60 m
    dt = np.diff(t) / NS
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (gyro[1:, 2] + gyro[:-1, 2]) * dt)])
    c, s = np.cos(yaw), np.sin(yaw)
    a_w = np.column_stack([c * acc[:, 0] - s * acc[:, 1], s * acc[:, 0] + c * acc[:, 1]])
    assert np.all(np.abs(acc[:, 2] - model.g_ms2) < 1e-12)
    vel = np.vstack([[0, 0], np.cumsum(0.5 * (a_w[1:] + a_w[:-1]) * dt[:, None], axis=0)])
    pos = np.vstack([[0, 0], np.cumsum(0.5 * (vel[1:] + vel[:-1]) * dt[:, None], axis=0)])
    truth = model.state(t)
    yaw_err = np.abs(np.angle(np.exp(1j * (yaw - truth["yaw"]))))
    assert yaw_err.max() < 1e-5
    speed = np.linalg.norm(vel, axis=1)
    assert np.max(np.abs(speed - truth["v"])) < 1e-3
    # 200 m of dead reckoning by double integration of 100 Hz samples
    assert np.max(np.linalg.norm(pos - truth["xy"], axis=1)) < 0.05


def test_encoders_reproduce_distance_and_heading() -> None:
    for noise in (False, True):
        log = outdoor.make(3, 60.0, noise=noise, camera_rate_hz=0.1)
        cfg, model = log.truth["config"], log.truth["model"]
        got = _collect(log, {"/wheel_encoders", "/odom"})
        enc = got["/wheel_encoders"]
        assert enc[0].name == ("left_wheel", "right_wheel")
        t = np.array([m.header.stamp_ns for m in enc])
        counts = np.array([m.position for m in enc])
        assert np.all(counts == np.floor(counts))
        dist = model.wheel_distance(t)
        st = model.state(t)
        s_enc = counts.mean(axis=1) / cfg.encoder_counts_per_m
        dyaw_enc = (counts[:, 1] - counts[:, 0]) / (cfg.encoder_counts_per_m * cfg.track_width_m)
        if not noise:
            assert np.max(np.abs(counts / cfg.encoder_counts_per_m - dist)) <= 1 / cfg.encoder_counts_per_m
            assert np.max(np.abs(s_enc - st["s"])) <= 1 / cfg.encoder_counts_per_m
            assert np.max(np.abs(dyaw_enc - st["yaw"])) < 2 / (cfg.encoder_counts_per_m * cfg.track_width_m)
        else:
            # slip (1 % per interval) and a 0.05 % scale error per wheel
            assert s_enc[-1] == pytest.approx(st["s"][-1], rel=0.01)
        odom = got["/odom"][-1]
        drift = np.linalg.norm(odom.position[:2] - st["xy"][-1])
        assert drift < (0.05 if not noise else 0.1 * st["s"][-1])


def test_projected_patch_lands_where_the_pinhole_model_says() -> None:
    cam = PinholeCamera.with_hfov(320, 240, 60.0)
    R_world_cam = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looking +x
    p_cam = np.array([0.0, 0.0, 1.2])
    # a white patch on black: the image is its pixel coverage times 255
    patch = Patch(np.array([12.0, 1.5, 2.0]), np.array([-0.2, 1.0, 0.0]) * 1.2,
                  np.array([0.0, 0.0, -0.9]), np.full((64, 64), 255, np.uint8))
    cover = render(cam, R_world_cam, p_cam, [patch], base=np.zeros((240, 320), np.float32))
    cover = cover.astype(float) / 255.0
    # independent projection: x_cam = -y_world, y_cam = -(z_world - 1.2), z_cam = x_world
    X = patch.corners
    uv = np.column_stack([cam.fx * -X[:, 1] / X[:, 0] + cam.cx,
                          cam.fy * -(X[:, 2] - 1.2) / X[:, 0] + cam.cy])
    x, y = uv[:, 0], uv[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = 0.5 * cross.sum()
    cx = ((x + np.roll(x, -1)) * cross).sum() / (6 * area)
    cy = ((y + np.roll(y, -1)) * cross).sum() / (6 * area)
    assert abs(area) > 2000  # a large patch, about 60 x 45 px
    assert cover.sum() == pytest.approx(abs(area), rel=0.01)
    ys, xs = np.mgrid[0:240, 0:320]
    assert (cover * xs).sum() / cover.sum() == pytest.approx(cx, abs=0.1)
    assert (cover * ys).sum() / cover.sum() == pytest.approx(cy, abs=0.1)
    # the patch centre (12 m ahead, 1.5 m left, 0.8 m up) is inside, where the formula says
    u_c = cam.fx * -1.5 / 12.0 + cam.cx
    v_c = cam.fy * -0.8 / 12.0 + cam.cy
    assert cover[int(round(v_c)), int(round(u_c))] == 1.0


def test_sift_features_match_with_epipolar_geometry_of_the_true_motion() -> None:
    log = outdoor.make(5, 30.0)
    model = log.truth["model"]
    frames = [(t, rec) for topic, t, rec in log.messages if topic == "/camera/image_raw/compressed"]
    sift = cv2.SIFT_create()
    K = model.cfg.camera.K
    inlier_counts = []
    for k in (100, 200, 280):  # moving at 2.5 m/s, 0.25 m between frames
        (t0, a), (t1, b) = frames[k], frames[k + 1]
        ia = cv2.imdecode(np.frombuffer(a.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        ib = cv2.imdecode(np.frombuffer(b.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        assert ia.shape == (240, 320)
        ka, da = sift.detectAndCompute(ia, None)
        kb, db = sift.detectAndCompute(ib, None)
        assert len(ka) > 50 and len(kb) > 50
        pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
        good = [m for m, n in pairs if m.distance < 0.75 * n.distance]
        pa = np.float64([ka[m.queryIdx].pt for m in good])
        pb = np.float64([kb[m.trainIdx].pt for m in good])
        F, inl = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, 1.0, 0.999)
        inl = inl.ravel().astype(bool)
        inlier_counts.append(int(inl.sum()))
        assert inl.sum() >= 30 and inl.mean() > 0.7
        # epipolar distance of the matches under the TRUE relative pose
        R, p = model.camera_pose(np.array([t0, t1]))
        R_ab = R[0].T @ R[1]  # frame b in frame a
        t_ab = R[0].T @ (p[1] - p[0])
        tx = np.array([[0, -t_ab[2], t_ab[1]], [t_ab[2], 0, -t_ab[0]], [-t_ab[1], t_ab[0], 0]])
        E = R_ab.T @ tx  # x_b^T E x_a = 0 with x_a = R_ab x_b + t_ab
        F_true = np.linalg.inv(K).T @ E @ np.linalg.inv(K)
        ha = np.column_stack([pa[inl], np.ones(inl.sum())])
        hb = np.column_stack([pb[inl], np.ones(inl.sum())])
        lines = ha @ F_true.T  # epipolar lines in b
        d = np.abs(np.sum(lines * hb, axis=1)) / np.linalg.norm(lines[:, :2], axis=1)
        assert np.median(d) < 0.5 and np.mean(d < 1.5) > 0.9
    assert min(inlier_counts) >= 30


def test_camera_info_and_first_pose_is_the_enu_origin() -> None:
    log = outdoor.make(0, 1.0)
    got = _collect(log, {"/camera/camera_info", "/mocap/pose", "/tf_static"})
    ci = got["/camera/camera_info"][0]
    assert (ci.width, ci.height) == (320, 240)
    assert ci.K[0, 0] == pytest.approx(160 / np.tan(np.radians(30)))
    first = got["/mocap/pose"][0]
    np.testing.assert_allclose(first.position, 0.0, atol=1e-12)
    assert first.header.frame_id == "world"
    children = {tr.child_frame_id for tr in got["/tf_static"][0].transforms}
    assert {"imu_link", "gps", "camera_optical_frame"} <= children


def test_determinism() -> None:
    def stream(seed: int) -> list[tuple[str, int, bytes]]:
        out = []
        for topic, t, rec in outdoor.make(seed, 3.0).messages:
            out.append((topic, t, rec.data if hasattr(rec, "data") else repr(rec).encode()))
        return out

    a, b, c = stream(9), stream(9), stream(10)
    assert a == b
    assert a != c
    # textures differ too, not only the noise
    ta = outdoor.make(9, 1.0).truth["model"].landmarks[0].texture
    tc = outdoor.make(10, 1.0).truth["model"].landmarks[0].texture
    assert not np.array_equal(ta, tc)


def test_text_options_from_the_command_line_are_converted() -> None:
    from formats.errors import ConfigError

    log = outdoor.make(0, 1.0, camera_rate_hz="5", gps_sigma_m="2,2,3", noise="false")
    cfg = log.truth["config"]
    assert cfg.camera_rate_hz == 5.0 and cfg.gps_sigma_m == (2.0, 2.0, 3.0) and cfg.noise is False
    with pytest.raises(ConfigError, match="gps_sigma_m"):
        outdoor.make(0, 1.0, gps_sigma_m="2,2")
    with pytest.raises(ConfigError, match="unknown option"):
        outdoor.make(0, 1.0, camera_fps=5)
