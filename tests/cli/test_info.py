"""``scanloc info`` through click's runner and one real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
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
