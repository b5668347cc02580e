"""``scanloc simulate`` through click's CliRunner, read back with the real log reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from formats.logreader import open_log
from formats.pointcloud_io import read_ply
from pipelines.simulation import indoor
from scanloc_cli.main import cli

SMALL = ["--depth-size", "32x24", "--set", "map_density_per_m2=20"]


def _run(*args: str) -> object:
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def test_list_describes_every_indoor_scenario() -> None:
    res = _run("simulate", "--list")
    assert res.exit_code == 0
    for name in ("kinect-line", "kinect-circle", "kinect-corridor"):
        assert f"{name}:" in res.output
    assert "7880 counts/m" in res.output and "1.43e-3 z^2" in res.output


def test_unknown_scenario_is_a_usage_error_listing_scenarios(tmp_path: Path) -> None:
    res = _run("simulate", "nope", "--out", str(tmp_path / "x.mcap"))
    assert res.exit_code == 2
    assert "unknown scenario 'nope'" in res.output and "kinect-line" in res.output
    assert not (tmp_path / "x.mcap").exists()


def test_bad_option_is_a_usage_error(tmp_path: Path) -> None:
    res = _run("simulate", "kinect-line", "--out", str(tmp_path / "x.mcap"), "--set", "bogus=1")
    assert res.exit_code == 2 and "unknown option 'bogus'" in res.output
    res = _run("simulate", "kinect-line", "--out", str(tmp_path / "x.mcap"), "--depth-size", "9")
    assert res.exit_code == 2 and "expected WxH" in res.output


@pytest.mark.parametrize("fmt,name", [("mcap", "k.mcap"), ("ros1", "k.bag"), ("ros2", "k")])
def test_writes_log_and_map_that_read_back(tmp_path: Path, fmt: str, name: str) -> None:
    out = tmp_path / name
    res = _run("-q", "simulate", "kinect-line", "--out", str(out), "--seed", "4",
               "--duration", "1.0", *SMALL)
    assert res.exit_code == 0, res.output
    ply = tmp_path / "k.map.ply"
    pts, nrm = read_ply(ply)
    truth = indoor.make_line(4, 1.0, depth_size="32x24", map_density_per_m2=20)
    np.testing.assert_allclose(pts, truth.side_files[".map.ply"].points, atol=1e-5)
    last_depth = [rec for t, _, rec in truth.messages if t == "/camera/depth/image_raw"][-1]
    with open_log(out) as log:
        topics = {t.name: t.count for t in log.topics}
        assert topics == {"/tf_static": 1, "/camera/depth/camera_info": 11,
                          "/camera/depth/image_raw": 11, "/wheel_encoders": 51, "/odom": 51,
                          "/mocap/pose": 121}
        roles = {"depth": "/camera/depth/image_raw", "gt": "/mocap/pose"}
        last = {}
        for m in log.messages(roles):
            last[m.topic] = m.record
    motion = truth.truth["motion"]
    xyz, _ = motion.pose(np.array([1.0]))
    np.testing.assert_allclose(last["/mocap/pose"].position, xyz[0], atol=1e-12)
    depth = last["/camera/depth/image_raw"].depth_m
    assert depth.shape == (24, 32) and np.isfinite(depth).mean() > 0.5
    # 16UC1 millimetres on the wire: the read-back depth is the simulated one to 0.5 mm
    np.testing.assert_array_equal(np.isnan(depth), np.isnan(last_depth.depth_m))
    np.testing.assert_allclose(depth, last_depth.depth_m, atol=5e-4 + 1e-6, equal_nan=True)


def test_points_option_and_determinism(tmp_path: Path) -> None:
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    for path, seed in ((a, "1"), (b, "1"), (c, "2")):
        res = _run("-q", "simulate", "kinect-corridor", "--out", str(path), "--seed", seed,
                   "--duration", "0.5", "--depth-as", "points", *SMALL)
        assert res.exit_code == 0, res.output
    assert a.read_bytes() == b.read_bytes()
    assert (tmp_path / "a.map.ply").read_bytes() == (tmp_path / "b.map.ply").read_bytes()
    assert a.read_bytes() != c.read_bytes()
    with open_log(a) as log:
        names = {t.name: t.msgtype for t in log.topics}
        assert names["/camera/depth/points"] == "sensor_msgs/msg/PointCloud2"
        clouds = [m.record for m in log.messages({"pts": "/camera/depth/points"})]
    assert len(clouds) == 6 and clouds[0].organized and clouds[0].xyz.shape == (24, 32, 3)
