"""``scanloc info`` through click's runner and one real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from formats import records as r
from formats.logwriter import LogWriter
from scanloc_cli.main import cli


def _log(path, n=11):
    q = np.array([0, 0, 0, 1.0])
    with LogWriter(path, "mcap") as w:
        for i in range(n):  # 10 Hz odometry and two pose topics
            t = 1_000_000_000 + i * 100_000_000
            w.write("/odom", r.Odometry(r.Header(t, "odom"), "base", np.zeros(3), q, np.eye(6),
                                        np.zeros(3), np.zeros(3), np.eye(6)))
            w.write("/mocap/pose", r.Pose(r.Header(t, "world"), np.zeros(3), q))
            w.write("/goal", r.Pose(r.Header(t, "world"), np.zeros(3), q))
    return path


def test_info_table_and_json(tmp_path):
    p = _log(tmp_path / "a.mcap")
    res = CliRunner().invoke(cli, ["info", str(p)])
    assert res.exit_code == 0, res.output
    assert "/odom" in res.output and "nav_msgs/msg/Odometry" in res.output
    assert "10.00" in res.output  # rate
    res = CliRunner().invoke(cli, ["info", str(p), "--json"])
    doc = json.loads(res.output)
    odom = next(t for t in doc["topics"] if t["name"] == "/odom")
    assert odom == {"name": "/odom", "type": "nav_msgs/msg/Odometry", "count": 11,
                    "rate_hz": 10.0, "first_log_ns": 1_000_000_000,
                    "last_log_ns": 2_000_000_000, "duration_s": 1.0}
    assert doc["format"] == "mcap" and doc["message_count"] == 33
    assert doc["roles"]["odom"]["topic"] == "/odom"
    assert doc["roles"]["ground_truth"]["topic"] == "/mocap/pose"  # named like mocap
    assert doc["roles"]["imu"]["topic"] is None


def test_info_ambiguity_is_a_note_and_override_applies(tmp_path):
    p = tmp_path / "b.mcap"
    q = np.array([0, 0, 0, 1.0])
    with LogWriter(p, "mcap") as w:
        for name in ("/a/pose", "/b/pose"):
            w.write(name, r.Pose(r.Header(5, "world"), np.zeros(3), q))
    res = CliRunner().invoke(cli, ["info", str(p)])
    assert res.exit_code == 0
    assert "ambiguous: /a/pose, /b/pose; choose with --topic ground_truth=/name" in res.output
    res = CliRunner().invoke(cli, ["info", str(p), "--json", "--topic", "ground_truth=/b/pose"])
    assert json.loads(res.output)["roles"]["ground_truth"]["topic"] == "/b/pose"


def test_info_errors_exit_codes(tmp_path):
    runner = CliRunner()
    res = runner.invoke(cli, ["info", str(tmp_path / "missing.bag")])
    assert res.exit_code == 2 and "no such file or directory" in res.output
    (tmp_path / "t.txt").write_text("not a log")
    assert runner.invoke(cli, ["info", str(tmp_path / "t.txt")]).exit_code == 2
    res = runner.invoke(cli, ["info", str(tmp_path / "t.txt"), "--topic", "odom"])
    assert res.exit_code == 2 and "expected ROLE=/topic" in res.output
    p = _log(tmp_path / "c.mcap", n=2000)
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    res = runner.invoke(cli, ["info", str(p)])
    assert res.exit_code == 3 and str(p) in res.output


def test_info_subprocess(tmp_path):
    good = _log(tmp_path / "good.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(good.read_bytes()[:200])
    cmd = [sys.executable, "-m", "scanloc_cli.main", "info"]
    ok = subprocess.run([*cmd, str(good)], capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and "/mocap/pose" in ok.stdout
    for path, code in ((tmp_path / "nope", 2), (bad, 3)):
        res = subprocess.run([*cmd, str(path)], capture_output=True, text=True, timeout=120)
        assert res.returncode == code, res.stderr
        assert "Traceback" not in res.stderr
        lines = [ln for ln in res.stderr.splitlines() if ln.startswith("scanloc: error:")]
        assert len(lines) == 1 and str(path) in lines[0]


CONTAINERS = [("mcap", {}, "k.mcap"), ("ros1", {}, "k.bag"),
              ("ros2", {"ros2_storage": "mcap"}, "k2"), ("ros2", {"ros2_storage": "sqlite3"}, "k2")]


def _corrupt_depth_log(path, fmt, kw, n=20):
    """Clouds and depth images whose sizes disagree with their data, plus an unknown type."""
    from formats.encode import encode_record

    cloud = r.PointCloud(r.Header(0, "cam"), 8, 8, {k: np.ones((8, 8), np.float32)
                                                    for k in "xyz"}, True)
    depth = r.DepthImage(r.Header(0, "cam"), "16UC1", np.ones((8, 8), np.float32))
    with LogWriter(path, fmt, **kw) as w:
        for i in range(n):
            t = 2_000_000_000 + i * 50_000_000
            _, img = encode_record(r.DepthImage(r.Header(t, "cam"), "16UC1", depth.depth_m))
            img["height"] = 9  # declares more rows than the data holds
            w.write_fields("/camera/depth/image_raw", "sensor_msgs/msg/Image", img, t)
            _, pts = encode_record(r.PointCloud(r.Header(t, "cam"), 8, 8, cloud.fields, True))
            pts["row_step"] = 7  # disagrees with the data
            w.write_fields("/camera/depth/points", "sensor_msgs/msg/PointCloud2", pts, t)
            w.write_fields("/chatter", "std_msgs/msg/String", {"data": f"{i}"}, t)
    return path


@pytest.mark.parametrize("fmt,kw,name", CONTAINERS, ids=["mcap", "ros1", "ros2-mcap",
                                                         "ros2-sqlite3"])
def test_info_does_not_decode_payloads(tmp_path, monkeypatch, fmt, kw, name):
    """Corrupt payloads do not matter to info: it reads indexes, plus one peeked message."""
    import formats.logreader as logreader

    p = _corrupt_depth_log(tmp_path / name, fmt, kw)
    decoded: list[str] = []
    real = logreader.decode

    def counting(msgtype, msg):
        decoded.append(msgtype)
        return real(msgtype, msg)

    monkeypatch.setattr(logreader, "decode", counting)
    res = CliRunner().invoke(cli, ["info", str(p), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    got = {t["name"]: (t["type"], t["count"], t["first_log_ns"], t["last_log_ns"])
           for t in doc["topics"]}
    span = (2_000_000_000, 2_950_000_000)
    assert got == {"/camera/depth/image_raw": ("sensor_msgs/msg/Image", 20, *span),
                   "/camera/depth/points": ("sensor_msgs/msg/PointCloud2", 20, *span),
                   "/chatter": ("std_msgs/msg/String", 20, *span)}
    # only the first depth image is peeked (its encoding decides depth_image vs image)
    assert decoded == ["sensor_msgs/msg/Image"]
    assert doc["roles"]["depth_points"]["topic"] == "/camera/depth/points"
    assert doc["roles"]["depth_image"]["topic"] == "/camera/depth/image_raw"


FAULT = """
import sys
from pathlib import Path
import formats.logreader as logreader
from scanloc_cli.main import cli

def fail(self):
    raise {exc}

logreader.Log.topics = property(fail)
cli(sys.argv[1:], prog_name="scanloc")
"""


def test_info_subprocess_internal_error_and_interrupt(tmp_path):
    """Exit 1 (a bug) and 130 (Ctrl-C): one line on stderr; --debug shows a bug's traceback."""
    good = _log(tmp_path / "good.mcap", n=2)
    for exc, code, text in (("ZeroDivisionError('boom')", 1,
                             "scanloc: internal error: ZeroDivisionError: boom (rerun with "
                             "--debug for the traceback)"),
                            ("KeyboardInterrupt()", 130, "scanloc: interrupted")):
        script = FAULT.format(exc=exc)
        res = subprocess.run([sys.executable, "-c", script, "info", str(good)],
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == code, res.stderr
        assert res.stderr.strip() == text
    dbg = subprocess.run([sys.executable, "-c", FAULT.format(exc="ZeroDivisionError('boom')"),
                          "--debug", "info", str(good)], capture_output=True, text=True,
                         timeout=120)
    assert dbg.returncode == 1 and "Traceback" in dbg.stderr and "ZeroDivisionError" in dbg.stderr


def test_debug_interrupt_keeps_exit_130_and_shows_the_traceback(tmp_path):
    good = _log(tmp_path / "good.mcap", n=2)
    res = subprocess.run([sys.executable, "-c", FAULT.format(exc="KeyboardInterrupt()"),
                          "--debug", "info", str(good)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 130 and "Traceback" in res.stderr and "KeyboardInterrupt" in res.stderr


def test_info_on_a_cut_sqlite3_bag_exits_3(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    with LogWriter(bag, "ros2", ros2_storage="sqlite3") as w:
        for i in range(50):
            w.write("/mocap/pose", r.Pose(r.Header(1000 + i, "world"), np.zeros(3),
                                          np.array([0, 0, 0, 1.0])))
    db = next(bag.glob("*.db3"))
    db.write_bytes(db.read_bytes()[:-7])
    res = CliRunner().invoke(cli, ["info", str(bag)])
    assert res.exit_code == 3 and "/mocap/pose" in res.output  # the table, then the error
    assert res.output.strip().splitlines()[-1].startswith("scanloc: error: ")
    assert "cut short" in res.output
