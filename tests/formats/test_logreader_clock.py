"""Header stamps on another clock (``formats.logreader.ClockCheck``): a topic whose stamps are
far from the others' against the recording time stops the read naming both topics; latency,
sim time, latched and TF messages pass."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formats import records as r
from formats.errors import LogFormatError
from formats.logreader import MAX_CLOCK_SKEW_S, open_log
from formats.logwriter import LogWriter

T0 = 1_700_000_000 * 10**9  # recording (log) time of the first message, ns
S = 10**9


def _imu(stamp_ns: int) -> r.Imu:
    return r.Imu(r.Header(stamp_ns, "imu"), np.array([0.0, 0.0, 0.0, 1.0]), -np.ones((3, 3)),
                 np.zeros(3), np.zeros((3, 3)), np.array([0.0, 0.0, 9.81]), np.zeros((3, 3)))


def _pose(stamp_ns: int) -> r.Pose:
    return r.Pose(r.Header(stamp_ns, "world"), np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))


def _tf(stamp_ns: int) -> r.TFMessage:
    return r.TFMessage((r.Transform(r.Header(stamp_ns, "base_link"), "imu", np.zeros(3),
                                    np.array([0.0, 0.0, 0.0, 1.0])),))


def _write(path: Path, imu_offset_ns: int, pose_offset_ns: int = 50_000_000,
           extra: tuple = (), t0: int = T0) -> Path:
    with LogWriter(path, "mcap") as w:
        for k in range(20):  # 10 Hz, 2 s
            t = t0 + k * S // 10
            w.write("/imu", _imu(t + imu_offset_ns), t)
            w.write("/pose", _pose(t - pose_offset_ns), t + 1)  # stamped 50 ms before arrival
        for topic, rec, t in extra:
            w.write(topic, rec, t)
    return path


def _read(path: Path, **kw) -> list:
    with open_log(path, **kw) as log:
        return list(log.messages({"imu": "/imu", "ground_truth": "/pose", "tf": "/tf",
                                  "camera_info": "/latched"} if "extra" in path.name else
                                 {"imu": "/imu", "ground_truth": "/pose"}))


def test_a_topic_on_a_device_clock_stops_the_read_naming_both_topics(tmp_path: Path) -> None:
    path = _write(tmp_path / "device.mcap", imu_offset_ns=1_000 * S - T0)  # a clock from 1000 s
    with pytest.raises(LogFormatError, match=r"topic /(imu|pose): header stamps .* where topic "
                                             r"/(imu|pose)'s are .*different clocks.*"
                                             r"--time-source log") as exc:
        _read(path)
    assert "/imu" in str(exc.value) and "/pose" in str(exc.value)
    assert len(_read(path, time_source="log")) == 40  # by recording time: every message


@pytest.mark.parametrize("offset_s", [0.0, 0.3, MAX_CLOCK_SKEW_S - 1.0, -(MAX_CLOCK_SKEW_S - 1)])
def test_latency_within_the_bound_passes(tmp_path: Path, offset_s: float) -> None:
    path = _write(tmp_path / "late.mcap", imu_offset_ns=int(offset_s * S))
    assert len(_read(path)) == 40


def test_sim_time_latched_and_tf_messages_pass(tmp_path: Path) -> None:
    years = 3 * 365 * 86_400 * S
    sim = _write(tmp_path / "sim.mcap", imu_offset_ns=-years, pose_offset_ns=years)
    assert len(_read(sim)) == 40  # every topic re-stamped alike (sim time)
    old = T0 - 86_400 * S  # stamped a day before the recording
    info = r.CameraInfo(r.Header(old, "cam"), 2, 3, "plumb_bob", np.zeros(5), np.eye(3),
                        np.eye(3), np.zeros((3, 4)))
    extra = _write(tmp_path / "extra.mcap", imu_offset_ns=0, extra=(
        ("/latched", info, T0),  # one latched message with an old stamp
        *((("/tf", _tf(old + k), T0 + k * S // 10)) for k in range(5)),  # TF stamped long ago
    ))
    assert len(_read(extra)) == 40 + 1 + 5


def _read_all(path: Path) -> tuple[list, dict]:
    with open_log(path) as log:
        msgs = list(log.messages({"imu": "/imu", "ground_truth": "/pose"}))
        return msgs, {t: s.as_dict() for t, s in log.stats.items()}


def test_a_topic_stamped_in_gps_time_is_moved_back_to_utc(tmp_path: Path, caplog) -> None:
    # 2023: GPS − UTC = 18 s; a GNSS driver stamping in GPS time leads the recording by 18 s
    path = _write(tmp_path / "gps.mcap", imu_offset_ns=18 * S - 20_000_000)  # 20 ms latency
    with caplog.at_level("WARNING"):
        msgs, stats = _read_all(path)
    assert len(msgs) == 40
    imu = [m for m in msgs if m.topic == "/imu"]
    assert all(m.t_ns == m.log_ns - 20_000_000 for m in imu)  # on the recording clock again
    assert stats["/imu"]["gps_time"] == 20 and stats["/pose"]["gps_time"] == 0
    assert "stamped in GPS time" in caplog.text and "moved back by 18 s" in caplog.text
    # merged by header time: each imu message (20 ms latency) after its pose (50 ms)
    assert [m.topic for m in msgs[:4]] == ["/pose", "/imu", "/pose", "/imu"]


def test_the_leap_seconds_of_the_logs_date_and_nothing_else_count_as_gps_time(
        tmp_path: Path) -> None:
    from formats import logreader

    assert logreader.gps_utc_offset_s(T0) == 18
    assert logreader.gps_utc_offset_s(1_451_606_400 * S) == 17  # 2016-01-01
    assert logreader.gps_utc_offset_s(0) == 0
    # a log recorded in 2016 (17 s) whose fixes lead by 17 s
    path = _write(tmp_path / "gps2016.mcap", imu_offset_ns=17 * S, t0=1_460_000_000 * S)
    msgs, stats = _read_all(path)
    assert stats["/imu"]["gps_time"] == 20
    assert all(m.t_ns == m.log_ns for m in msgs if m.topic == "/imu")
    # a PTP-synced device left in TAI (GPS + 19 s): 37 s ahead in 2023
    msgs, stats = _read_all(_write(tmp_path / "tai.mcap", imu_offset_ns=37 * S))
    assert stats["/imu"]["gps_time"] == 20
    assert all(m.t_ns == m.log_ns for m in msgs if m.topic == "/imu")
    # 25 s ahead, or 18 s behind, is no leap-second count: another clock
    for off in (25 * S, -18 * S):
        with pytest.raises(LogFormatError, match="different clocks"):
            _read_all(_write(tmp_path / f"other{off}.mcap", imu_offset_ns=off))
