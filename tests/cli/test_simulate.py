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



# --- hostile inputs: outputs, names, values, sizes ---------------------------------------------

TINY = ["--duration", "0.3", "--depth-size", "16x12", "--set", "map_density_per_m2=5"]


def _sim(out: Path, *extra: str, scenario: str = "kinect-line") -> object:
    return CliRunner().invoke(cli, ["-q", "simulate", scenario, "--out", str(out),
                                    *(TINY if scenario.startswith("kinect") else ()), *extra])


def _one_error_line(res: object, code: int) -> str:
    out = res.output  # type: ignore[attr-defined]
    assert res.exit_code == code, out  # type: ignore[attr-defined]
    assert "Traceback" not in out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("scanloc: error: "), out
    return lines[0]


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


@pytest.mark.parametrize("name", ["k.mcap", "k.bag", "k"])
def test_existing_log_or_side_file_needs_force(tmp_path: Path, name: str) -> None:
    out = tmp_path / name
    assert _sim(out, "--seed", "1").exit_code == 0
    before = _snapshot(tmp_path)
    line = _one_error_line(_sim(out, "--seed", "2"), 2)
    assert "pass --force" in line and str(out) in line and "k.map.ply" in line
    assert _snapshot(tmp_path) == before  # nothing touched
    # the side file alone is an output too
    (tmp_path / "aside").mkdir()
    out.rename(tmp_path / "aside" / out.name)
    line = _one_error_line(_sim(out, "--seed", "2"), 2)
    assert "k.map.ply" in line and "--force" in line
    assert not out.exists()
    # --force replaces the log (file, or ROS 2 bag folder) and the side file
    res = _sim(tmp_path / "aside" / out.name, "--seed", "2", "--force")
    assert res.exit_code == 0, res.output
    after = _snapshot(tmp_path / "aside")
    assert after != {k.removeprefix("aside/"): v for k, v in before.items()}
    with open_log(tmp_path / "aside" / out.name) as log:
        assert {t.name for t in log.topics} >= {"/mocap/pose", "/camera/depth/image_raw"}


def test_folders_and_mismatched_kinds_are_never_replaced(tmp_path: Path) -> None:
    keep = tmp_path / "data"
    keep.mkdir()
    (keep / "precious.txt").write_text("keep me")
    for extra in ((), ("--force",)):  # a non-empty folder that is not a ROS 2 bag
        line = _one_error_line(_sim(keep, *extra), 2)
        assert "not a ROS 2 bag" in line and str(keep) in line
    assert _snapshot(keep) == {"precious.txt": b"keep me"}
    (tmp_path / "x.map.ply").mkdir()  # a folder where the side file goes
    line = _one_error_line(_sim(tmp_path / "x.mcap", "--force"), 2)
    assert "x.map.ply" in line and "is a folder" in line
    assert not (tmp_path / "x.mcap").exists()
    (tmp_path / "f").write_text("a file where a ROS 2 bag folder goes")
    line = _one_error_line(_sim(tmp_path / "f", "--force"), 2)
    assert "is a file" in line
    assert (tmp_path / "f").read_text().startswith("a file")
    line = _one_error_line(_sim(tmp_path / "f" / "y.mcap"), 2)  # a parent that is a file
    assert "is not a folder" in line
    empty = tmp_path / "empty"
    empty.mkdir()  # an existing empty folder is fine
    res = _sim(empty)
    assert res.exit_code == 0, res.output
    assert (empty / "metadata.yaml").is_file() and (tmp_path / "empty.map.ply").is_file()


@pytest.mark.parametrize("fmt,name,match", [
    ("ros1", "x.mcap", "a ros1 log must be named *.bag"),
    ("mcap", "x.bag", "a mcap log must be named *.mcap"),
    ("mcap", "x", "a mcap log must be named *.mcap, not without a suffix"),
    ("ros2", "x.mcap", "a ros2 bag is a folder"),
    ("ros2", "x.bag", "a ros2 bag is a folder"),
    (None, "x.MCAP", "lower case"),
])
def test_out_suffix_must_agree_with_format(tmp_path: Path, fmt: str | None, name: str,
                                           match: str) -> None:
    args = ["--format", fmt] if fmt else []
    line = _one_error_line(_sim(tmp_path / name, *args), 2)
    assert match in line and "--out" in line
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_format_is_still_inferred_from_the_suffix(tmp_path: Path) -> None:
    for name, fmt in (("a.bag", "ros1"), ("b.mcap", "mcap"), ("c", "ros2")):
        assert _sim(tmp_path / name).exit_code == 0
        with open_log(tmp_path / name) as log:
            assert log.format == fmt


@pytest.mark.parametrize("args,match", [
    (["--duration", "inf"], "'--duration': 'inf' is not a finite number"),
    (["--duration", "nan"], "'--duration': 'nan' is not a finite number"),
    (["--duration", "0"], "'--duration'"),
    (["--duration", "-2"], "'--duration'"),
    (["--seed", "-1"], "'--seed'"),
    (["--set", "slip_std=-1"], "option slip_std=-1: must be >= 0"),
    (["--set", "scale_std=-0.1"], "option scale_std=-0.1: must be >= 0"),
    (["--set", "sigma_q_per_m=nan"], "option sigma_q_per_m=nan: must be a finite number"),
    (["--set", "disparity_step_per_m=-1e-3"], "disparity_step_per_m"),
    (["--set", "odom_rate_hz=inf"], "option odom_rate_hz=inf: must be a finite number"),
    (["--set", "depth_rate_hz=0"], "option depth_rate_hz=0: must be in (0, 1e+09]"),
    (["--set", "map_density_per_m2=-5"], "map_density_per_m2"),
    (["--set", "counts_per_m=nan"], "counts_per_m"),
])
def test_bad_values_are_refused_naming_the_key(tmp_path: Path, args: list[str],
                                               match: str) -> None:
    line = _one_error_line(_sim(tmp_path / "x.mcap", *args), 2)
    assert match in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("scenario,args,match", [
    ("outdoor-gps", ["--set", "gps_sigma_m=1,-1,1"], "option gps_sigma_m=1,-1,1: must be >= 0"),
    ("outdoor-gps", ["--set", "wheel_slip_std=-0.01"], "wheel_slip_std"),
    ("outdoor-gps", ["--set", "imu_rate_hz=nan"], "imu_rate_hz=nan"),
    ("outdoor-gps", ["--set", "laps=-1"], "option laps=-1: must be > 0"),
    ("outdoor-gps", ["--seed", "-1"], "'--seed'"),
    ("laser-lines", ["--set", "odom_sigma_w_rads=-1"], "odom_sigma_w_rads"),
    ("laser-lines", ["--set", "head_rate_deg_s=nan"], "head_rate_deg_s"),
    ("laser-lines", ["--set", "mocap_rate_hz=-120"], "mocap_rate_hz"),
])
def test_bad_values_of_the_other_scenarios(tmp_path: Path, scenario: str, args: list[str],
                                           match: str) -> None:
    line = _one_error_line(_sim(tmp_path / "x.mcap", *args, scenario=scenario), 2)
    assert match in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("scenario,args,match", [
    ("kinect-line", ["--set", "depth_size=100000x100000"],
     "a frame of 10,000,000,000 pixels would need ~2.3 TiB"),
    ("kinect-line", ["--set", "mocap_rate_hz=1e9"],
     "the log would hold 14,000,001,686 messages (/mocap/pose: 14,000,000,001"),
    ("kinect-line", ["--set", "depth_size=2048x2048", "--duration", "1000"],
     "the log would need ~78.2 GiB of messages (/camera/depth/image_raw: 10,001 of 8.0 MiB"),
    ("kinect-corridor", ["--set", "map_density_per_m2=1e6"],
     "the map would hold 141,600,000 points"),
    ("outdoor-gps", ["--set", "imu_rate_hz=1e6"], "/imu/data: 242,000,000"),
    ("outdoor-gps", ["--set", "landmark_spacing_m=0.01"], "30,000 landmarks"),
    ("laser-lines", ["--duration", "1e6"], "/mocap/pose: 120,000,000"),
])
def test_oversized_logs_are_refused_up_front_with_their_size(
        tmp_path: Path, scenario: str, args: list[str], match: str) -> None:
    import time

    t0 = time.perf_counter()
    res = CliRunner().invoke(cli, ["simulate", scenario, "--out", str(tmp_path / "x.mcap"),
                                   *args])
    line = _one_error_line(res, 2)
    assert time.perf_counter() - t0 < 20  # refused before any work (was: MemoryError, OOM kill)
    assert match in line, line
    assert "limit" in line
    assert list(tmp_path.iterdir()) == []
