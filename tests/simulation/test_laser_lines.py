"""Physics of the ``laser-lines`` scenario: geometry, noise law, intensity, validity."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from formats.records import JointState, LaserScan
from pipelines.simulation import laser
from pipelines.simulation.laser import LaserSpec


def _scans(log) -> list[LaserScan]:  # type: ignore[no-untyped-def]
    return [rec for topic, _, rec in log.messages if topic == "/scan"]


@pytest.fixture(scope="module")
def clean():  # type: ignore[no-untyped-def]
    log = laser.make(3, 20.0, noise=False)
    return log, _scans(log)


@pytest.fixture(scope="module")
def noisy():  # type: ignore[no-untyped-def]
    log = laser.make(3, 20.0)
    return log, _scans(log)


def _independent_hits(origin: np.ndarray, ang: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Nearest hit by solving origin + r d = a + u (b - a) with numpy.linalg per pair."""
    out = np.full(origin.shape[0], np.inf)
    for i in range(origin.shape[0]):
        d = np.array([math.cos(ang[i]), math.sin(ang[i])])
        for a, b in segs:
            m = np.column_stack([d, a - b])
            if abs(np.linalg.det(m)) < 1e-12:
                continue
            r, u = np.linalg.solve(m, a - origin[i])
            if r > 0 and 0 <= u <= 1:
                out[i] = min(out[i], r)
    return out


def test_noise_free_ranges_hit_the_ground_truth_segments(clean) -> None:  # type: ignore[no-untyped-def]
    log, scans = clean
    model, segs = log.truth["model"], log.truth["segments"]
    hits = 0
    for k in range(0, len(scans), 7):
        ex = model.exact_scan(k)
        r = ex["range_m"]
        d = np.column_stack([np.cos(ex["angle_world_rad"]), np.sin(ex["angle_world_rad"])])
        ok = np.isfinite(r)
        p = ex["origin_xy"][ok] + r[ok, None] * d[ok]
        a, b = segs[ex["segment"][ok], 0], segs[ex["segment"][ok], 1]
        e = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
        off_line = np.abs((p - a)[:, 0] * e[:, 1] - (p - a)[:, 1] * e[:, 0])
        along = np.einsum("ij,ij->i", p - a, e) / np.linalg.norm(b - a, axis=1)
        assert np.all(off_line < 1e-9)
        assert np.all((along > -1e-9) & (along < 1 + 1e-9))
        np.testing.assert_allclose(r, _independent_hits(ex["origin_xy"], ex["angle_world_rad"], segs),
                                   rtol=0, atol=1e-9)
        # the logged float32 ranges are the exact ones wherever they are in the valid span
        valid = ok & (r >= 0.4) & (r <= 2.5) & (ex["cos_incidence"] >= 0.1)
        np.testing.assert_array_equal(scans[k].ranges[valid], r[valid].astype(np.float32))
        hits += int(valid.sum())
    assert hits > 1000


def test_measurement_model_eq20_reproduces_the_ranges(clean) -> None:  # type: ignore[no-untyped-def]
    """The documented (l, r_0, phi_0) and frame mapping make eq. 15-20 exact."""
    log, scans = clean
    model, segs = log.truth["model"], log.truth["segments"]
    l_m, r0, phi0 = log.truth["paper_offsets"]
    theta_p_ros = model.cfg.spec.angles_rad
    checked = 0
    for k in range(0, len(scans), 11):
        ex = model.exact_scan(k)
        for i in np.flatnonzero(np.isfinite(ex["range_m"]))[::5]:
            x, y, yaw = ex["xy_yaw"][i]
            a, b = segs[ex["segment"][i]]
            # segment line in the vehicle frame (ROS axes), then in the paper's (x, z) plane
            c, s = math.cos(yaw), math.sin(yaw)
            def to_v(q, c=c, s=s, x=x, y=y):  # world -> vehicle frame at this pose
                return np.array([c * (q[0] - x) + s * (q[1] - y), -s * (q[0] - x) + c * (q[1] - y)])

            av, bv = to_v(a), to_v(b)
            pa, pb = np.array([-av[1], av[0]]), np.array([-bv[1], bv[0]])
            t = pb - pa
            n = np.array([-t[1], t[0]]) / np.linalg.norm(t)
            rho = float(n @ pa)
            if rho < 0:
                n, rho = -n, -rho
            phi = math.atan2(n[1], n[0])
            theta_h = ex["head_rad"][i]
            alpha = theta_h + theta_p_ros[i] + math.pi / 2  # eq. 19
            beta = theta_h + phi0
            r_hat = (rho - l_m * math.sin(phi) + r0 * math.cos(phi - beta)) / math.cos(phi - alpha)
            assert r_hat == pytest.approx(ex["range_m"][i], abs=1e-9)
            checked += 1
    assert checked > 200


def test_noise_law_follows_the_repeatability_table() -> None:
    spec = LaserSpec()
    table = {0.5: 0.1e-2, 1.0: 0.4e-2, 1.5: 2.4e-2, 2.0: 7.6e-2}  # 3 sigma, Pears 2000 Table A.1
    for r, three_sigma in table.items():
        assert float(spec.range_sigma_m(r)) == pytest.approx(three_sigma / 3, rel=0.25)
    r = np.linspace(0.4, 2.5, 200)
    assert np.all(np.diff(spec.range_sigma_m(r)) > 0)


def test_noise_statistics_match_the_model(noisy) -> None:  # type: ignore[no-untyped-def]
    log, scans = noisy
    model, spec = log.truth["model"], log.truth["config"].spec
    res, rr = [], []
    for k, scan in enumerate(scans):
        ex = model.exact_scan(k)
        ok = np.isfinite(scan.ranges)
        # exclude the edges of the valid span where out-of-range draws are cut off
        ok &= (ex["range_m"] > 0.45) & (ex["range_m"] < 2.3)
        sig = spec.range_sigma_m(ex["range_m"][ok], ex["cos_incidence"][ok])
        res.append((scan.ranges[ok].astype(float) - ex["range_m"][ok]) / sig)
        rr.append(ex["range_m"][ok])
    z, r = np.concatenate(res), np.concatenate(rr)
    assert z.size > 10_000
    assert abs(z.mean()) < 0.05
    assert z.std() == pytest.approx(1.0, rel=0.05)
    for lo, hi in ((0.45, 0.9), (0.9, 1.4), (1.4, 1.9), (1.9, 2.3)):
        sel = (r >= lo) & (r < hi)
        assert sel.sum() > 500
        assert z[sel].std() == pytest.approx(1.0, rel=0.1)
    assert np.mean(np.abs(z) < 3) == pytest.approx(0.9973, abs=0.01)


def test_intensity_falls_with_range_and_maps_back_to_sigma(noisy) -> None:  # type: ignore[no-untyped-def]
    log, scans = noisy
    model, spec = log.truth["model"], log.truth["config"].spec
    r_all, i_all = [], []
    for k in range(0, len(scans), 3):
        ex, scan = model.exact_scan(k), scans[k]
        ok = np.isfinite(scan.ranges)
        np.testing.assert_allclose(
            spec.sigma_from_intensity(ex["range_m"][ok], scan.intensities[ok]),
            spec.range_sigma_m(ex["range_m"][ok], ex["cos_incidence"][ok]), rtol=1e-6)
        assert np.all(scan.intensities[~ok] == 0)
        head_on = ok & (ex["cos_incidence"] > 0.98)
        r_all.append(ex["range_m"][head_on])
        i_all.append(scan.intensities[head_on])
    r, inten = np.concatenate(r_all), np.concatenate(i_all)
    order = np.argsort(r)
    assert r.size > 500 and np.ptp(r) > 1.0
    # at (nearly) normal incidence the intensity decreases with range: tiny violations
    # only from the 2 % cos spread
    assert np.all(np.diff(inten[order]) < 0.03 * spec.intensity_max)
    assert np.corrcoef(r, inten)[0, 1] < -0.9
    # and with incidence at a fixed range
    assert float(spec.intensity(1.0, 0.5)) == pytest.approx(0.5 * float(spec.intensity(1.0, 1.0)))


def test_out_of_range_samples_are_invalid_per_rep117(noisy) -> None:  # type: ignore[no-untyped-def]
    log, scans = noisy
    model = log.truth["model"]
    far = 0
    for k, scan in enumerate(scans):
        ex = model.exact_scan(k)
        fin = np.isfinite(scan.ranges)
        assert np.all((scan.ranges[fin] >= 0.4) & (scan.ranges[fin] <= 2.5))
        sig = 0.3  # far above the noise at 2.5 m (2.6 cm)
        beyond = ~np.isfinite(ex["range_m"]) | (ex["range_m"] > 2.5 + sig)
        assert np.all(np.isposinf(scan.ranges[beyond]))
        assert np.all(np.isneginf(scan.ranges[ex["range_m"] < 0.4 - 0.01]))
        grazing = np.isfinite(ex["range_m"]) & (ex["cos_incidence"] < 0.1) & (ex["range_m"] < 2.4)
        assert np.all(np.isnan(scan.ranges[grazing]))
        far += int(beyond.sum())
    assert far > 1000


def test_scan_and_head_fields(noisy) -> None:  # type: ignore[no-untyped-def]
    log, scans = noisy
    s = scans[0]
    assert s.ranges.shape == (256,) and s.ranges.dtype == np.float32
    assert s.time_increment == pytest.approx(1 / 2560)
    assert s.angle_max - s.angle_min == pytest.approx(math.radians(40))
    assert s.scan_time == pytest.approx(1 / 9.8)
    assert len(scans) == 196  # 9.8 Hz over 20 s
    stamps = np.array([sc.header.stamp_ns for sc in scans])
    assert np.allclose(np.diff(stamps), 1e9 / 9.8, atol=1)
    log2 = laser.make(3, 20.0, noise=False)
    head = [rec for topic, _, rec in log2.messages if topic == "/sensor_head/joint_states"]
    assert all(isinstance(h, JointState) and h.name == ("sensor_head",) for h in head)
    pos = np.array([h.position[0] for h in head])
    assert pos.max() <= math.pi / 2 + 1e-12 and pos.min() >= -math.pi / 2 - 1e-12
    assert pos.max() > math.radians(85) and pos.min() < math.radians(-85)
    # sweep rate 20 deg/s between samples 20 ms apart
    assert np.max(np.abs(np.diff(pos))) == pytest.approx(math.radians(20) * 0.02, rel=1e-6)


def test_truth_pose_integrates_the_commanded_speeds() -> None:
    log = laser.make(0, 20.0, noise=False)
    pose_at = log.truth["pose_at"]
    t = log.truth["start_ns"] + np.arange(0, 20_001, 1) * 1_000_000  # 1 ms steps
    xyth = pose_at(t)
    step = np.linalg.norm(np.diff(xyth[:, :2], axis=0), axis=1)
    assert step.sum() == pytest.approx(0.10 * 20.0, rel=1e-6)
    assert xyth[-1, 2] == pytest.approx(0.06 * 8 - 0.04 * 6, abs=1e-12)
    odom = [rec for topic, _, rec in laser.make(0, 20.0).messages if topic == "/odom"]
    assert np.linalg.norm(odom[-1].position[:2] - xyth[-1, :2]) < 0.05


def test_determinism_and_side_file() -> None:
    def stream(seed: int) -> list[tuple[str, int, bytes]]:
        out = []
        for topic, t, rec in laser.make(seed, 2.0).messages:
            blob = rec.ranges.tobytes() if topic == "/scan" else repr(rec).encode()
            out.append((topic, t, blob))
        return out

    a, b, c = stream(5), stream(5), stream(6)
    assert a == b
    assert a != c
    log = laser.make(5, 1.0)
    side = json.loads(json.dumps(log.side_files[".segments.json"]))
    got = np.array([[s["start_m"], s["end_m"]] for s in side["segments"]])
    np.testing.assert_array_equal(got, log.truth["segments"])
    assert any(s["name"].startswith("ridge") for s in side["segments"])


def test_unknown_option_is_a_usage_error() -> None:
    from formats.errors import UsageError

    with pytest.raises(UsageError, match="unknown option"):
        laser.make(0, 1.0, scan_hz=5)


def test_text_options_are_converted() -> None:
    log = laser.make(0, 1.0, head_rate_deg_s="10", noise="0")
    cfg = log.truth["config"]
    assert cfg.mount.head_rate_rads == pytest.approx(math.radians(10)) and cfg.noise is False
