"""``scanloc run --pipeline icp`` end to end on short simulated logs written by the real writers.

Accuracy bounds here are sanity checks (a broken pipeline misses them by far), not the tuned
numbers of the evaluation.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from evo.tools import file_interface
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from formats.covariance_io import read_covariances
from formats.encode import encode_record
from formats.logreader import open_log
from formats.logwriter import LogWriter
from formats.manifest import strip_volatile
from formats.tum import read_tum
from pipelines.simulation import indoor
from scanloc_cli.main import cli
from scanloc_cli.simulate import simulate_to, write_side_file

SMALL = {"depth_size": "160x120", "map_density_per_m2": "300"}
DEPTH = "/camera/depth/image_raw"
Message = tuple[str, int, Any]

DIAG_COLUMNS = (
    ["t_ns", "filter", "used", "map_version", "map_points", "n_candidates", "n_kept",
     "n_rejected_distance", "n_rejected_normal", "residual_rms_m", "iterations"]
    + [f"eig_A_{k}" for k in range(6)]
    + [f"sigma_{n}" for n in ("roll", "pitch", "yaw", "x", "y", "z")]
    + ["degenerate", "n_unobservable", "n_weak"])


def scanloc(*args: str | Path) -> Any:
    return CliRunner().invoke(cli, [str(a) for a in args])


def run_ok(log: Path, out: Path, *args: str | Path) -> dict[str, Any]:
    """Run the icp pipeline, expect success, return the manifest."""
    res = scanloc("run", log, "--pipeline", "icp", "--out", out, *args)
    assert res.exit_code == 0, res.output
    return json.loads((out / "manifest.json").read_text())


def position_yaw_errors(out: Path, name: str = "iekf") -> tuple[np.ndarray, np.ndarray]:
    """Per-pose position error (m) and yaw error (rad) against ``ground_truth.tum``."""
    est, gt = read_tum(out / f"trajectory_{name}.tum"), read_tum(out / "ground_truth.tum")
    idx = np.searchsorted(gt.t_ns, est.t_ns)
    assert np.array_equal(gt.t_ns[idx], est.t_ns)  # scans fall on mocap stamps
    d_pos = np.linalg.norm(est.xyz - gt.xyz[idx], axis=1)
    rel = Rotation.from_quat(gt.quat_xyzw[idx]).inv() * Rotation.from_quat(est.quat_xyzw)
    return d_pos, np.abs(rel.as_euler("ZYX")[:, 0])


def write_log(path: Path, messages: Iterable[Message], fmt: str = "mcap", **kw: Any) -> Path:
    with LogWriter(path, fmt, **kw) as w:
        for topic, t_ns, rec in messages:
            w.write(topic, rec, t_ns)
    return path


def file_bytes(folder: Path, skip: Iterable[str] = ()) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name not in skip}


# --- fixtures ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def line_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 s of ``kinect-line`` as MCAP, with ``line.map.ply`` beside it (``scanloc simulate``)."""
    log = tmp_path_factory.mktemp("line") / "line.mcap"
    simulate_to("kinect-line", log, fmt="mcap", seed=1, duration_s=3.0, options=dict(SMALL))
    return log


@pytest.fixture(scope="module")
def line_run(line_log: Path) -> tuple[Path, list[warnings.WarningMessage]]:
    """Both filters, plots on (PNG and PDF): the output folder and the warnings the run raised."""
    out = line_log.parent / "out"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run_ok(line_log, out, "--plot-pdf")
    return out, list(caught)


@pytest.fixture(scope="module")
def short_sim() -> tuple[list[Message], Any]:
    """1.5 s of ``kinect-line`` (seed 2) as a message list and its map, for hand-made logs."""
    log = indoor.make_line(2, 1.5, **SMALL)
    return list(log.messages), log.side_files[".map.ply"]


@pytest.fixture(scope="module")
def short_dir(tmp_path_factory: pytest.TempPathFactory, short_sim) -> Path:
    d = tmp_path_factory.mktemp("short")
    write_side_file(d / "map.ply", short_sim[1])
    return d


@pytest.fixture(scope="module")
def short_mcap(short_dir: Path, short_sim) -> Path:
    return write_log(short_dir / "short.mcap", short_sim[0])


@pytest.fixture(scope="module")
def short_iekf(short_mcap: Path, short_dir: Path) -> Path:
    """``--filter iekf`` on the short MCAP log."""
    out = short_dir / "out_iekf"
    run_ok(short_mcap, out, "--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply")
    return out


# --- end to end on kinect-line -----------------------------------------------------------------


def test_every_documented_output_is_written(line_run) -> None:
    out, caught = line_run
    expected = {"config.toml", "manifest.json", "result.mcap", "ground_truth.tum",
                "icp_diagnostics.csv", "icp_diagnostics.npz"}
    expected |= {f"{kind}_{name}.{ext}" for name in ("iekf", "mekf")
                 for kind, ext in (("trajectory", "tum"), ("covariance", "npz"), ("gains", "npz"))}
    expected |= {f"plots/{stem}.{ext}" for stem in ("trajectories_xy", "xyz_time", "rpy_time",
                                                     "gains_yaw_x_y", "icp_diagnostics")
                 for ext in ("png", "pdf")}
    on_disk = set(file_bytes(out))
    assert expected <= on_disk
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["outputs"]) == on_disk  # the manifest lists exactly what is there
    for name in on_disk:
        assert (out / name).stat().st_size > 0, name
    assert not [w for w in caught if issubclass(w.category, UserWarning)], \
        [str(w.message) for w in caught]


def test_trajectories_read_back_with_ours_and_evo(line_run, line_log: Path) -> None:
    out, _ = line_run
    with open_log(line_log) as log:
        depth_stamps = [m.t_ns for m in log.messages({"depth_image": DEPTH})]
    for name in ("iekf", "mekf"):
        path = out / f"trajectory_{name}.tum"
        ours = read_tum(path)
        assert ours.frame_id == "world" and ours.meta["filter"] == name
        assert ours.meta["odometry"] == "wheel_encoders"
        assert ours.t_ns.tolist() == depth_stamps  # one posterior pose per scan
        evo = file_interface.read_tum_trajectory_file(str(path))
        np.testing.assert_allclose(evo.timestamps, ours.t_ns * 1e-9, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(evo.positions_xyz, ours.xyz)
        np.testing.assert_array_equal(evo.orientations_quat_wxyz, ours.quat_xyzw[:, [3, 0, 1, 2]])
        np.testing.assert_allclose(np.linalg.norm(ours.quat_xyzw, axis=1), 1.0, atol=1e-12)


def test_covariances_match_poses_and_are_spd(line_run) -> None:
    out, _ = line_run
    for name in ("iekf", "mekf"):
        t_ns, cov, meta = read_covariances(out / f"covariance_{name}.npz")
        traj = read_tum(out / f"trajectory_{name}.tum")
        np.testing.assert_array_equal(t_ns, traj.t_ns)
        assert cov.shape == (len(traj), 6, 6)
        np.testing.assert_array_equal(cov, cov.transpose(0, 2, 1))
        assert np.linalg.eigvalsh(cov).min() > 0
        assert meta["state_order"] == ["roll", "pitch", "yaw", "x", "y", "z"]
        assert meta["frame"] == "body" and meta["extra"]["filter"] == name


def test_gains_and_diagnostics_shapes(line_run) -> None:
    out, _ = line_run
    manifest = json.loads((out / "manifest.json").read_text())
    counts = manifest["counts"]
    for name in ("iekf", "mekf"):
        g = np.load(out / f"gains_{name}.npz")
        m = g["t_ns"].shape[0]
        assert m == counts["scans_used"] > 0
        assert g["K"].shape == (m, 6, 6) and g["P"].shape == (m, 6, 6)
        assert g["innovation"].shape == (m, 6) and g["correction"].shape == (m, 6)
        assert np.isfinite(g["K"]).all()
        assert set(g["t_ns"]) <= set(read_tum(out / f"trajectory_{name}.tum").t_ns)
        # an update applies its gain to its innovation
        np.testing.assert_allclose(np.einsum("mij,mj->mi", g["K"], g["innovation"]),
                                   g["correction"], rtol=1e-9, atol=1e-12)
        assert json.loads(str(g["meta_json"]))["filter"] == name
    csv = pd.read_csv(out / "icp_diagnostics.csv")
    assert list(csv.columns) == DIAG_COLUMNS
    assert len(csv) == counts["scans"]
    assert set(csv["filter"]) == {"iekf"}  # shared pre-alignment: the IEKF's prediction
    assert csv["used"].sum() == counts["scans_used"]
    assert (csv["n_kept"] + csv["n_rejected_distance"] + csv["n_rejected_normal"]
            <= csv["n_candidates"]).all()
    eig = csv[[f"eig_A_{k}" for k in range(6)]].to_numpy()
    assert (np.diff(eig, axis=1) >= 0).all() and (eig > 0).all()
    npz = np.load(out / "icp_diagnostics.npz")
    n = len(csv)
    assert npz["t_ns"].tolist() == csv["t_ns"].tolist()
    assert npz["cov_body"].shape == (n, 6, 6) and npz["eigenvalues_A"].shape == (n, 6)
    np.testing.assert_allclose(np.sqrt(np.diagonal(npz["cov_body"], axis1=1, axis2=2)),
                               csv[[c for c in DIAG_COLUMNS if c.startswith("sigma_")]].to_numpy(),
                               rtol=1e-12)
    assert npz["degenerate"].tolist() == csv["degenerate"].astype(bool).tolist()


def test_result_mcap_decodes_with_mcap_ros2(line_run) -> None:
    out, _ = line_run
    with open(out / "result.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = [(ch.topic, m) for _, ch, _, m in reader.iter_decoded_messages()]
    for name in ("iekf", "mekf"):
        traj = read_tum(out / f"trajectory_{name}.tum")
        poses = [m for topic, m in msgs if topic == f"/scanloc/{name}/pose"]
        assert len(poses) == len(traj)
        for m, t, xyz in zip(poses, traj.t_ns, traj.xyz):
            assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t
            assert m.header.frame_id == "world"
            p = m.pose.pose.position
            assert [p.x, p.y, p.z] == xyz.tolist()
            assert np.all(np.diag(np.reshape(m.pose.covariance, (6, 6))) > 0)
        paths = [m for topic, m in msgs if topic == f"/scanloc/{name}/path"]
        assert len(paths) == 1 and len(paths[0].poses) == len(traj)


def test_manifest_counts_topics_and_config(line_run, line_log: Path) -> None:
    out, _ = line_run
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "complete" and m["error"] is None and m["read_error"] is None
    assert m["pipeline"] == "icp" and m["filters"] == ["iekf", "mekf"]
    assert m["odometry_source"] == "wheel_encoders" and m["notes"] == []
    assert m["input"]["sha256"] == hashlib.sha256(line_log.read_bytes()).hexdigest()
    assert Path(m["map"]["source"]) == line_log.with_name("line.map.ply")
    with open_log(line_log) as log:
        in_log = {t.name: t.count for t in log.topics}
    n_scans = in_log[DEPTH]
    assert m["counts"]["scans"] == n_scans and m["counts"]["scans_used"] == n_scans
    assert len(read_tum(out / "trajectory_iekf.tum")) == n_scans
    # /odom is not read when the wheel encoders are the odometry source
    assert set(m["topics"]) == set(in_log) - {"/odom"}
    for topic, st in m["topics"].items():
        assert st["read"] == st["used"] == in_log[topic], topic
        assert st["bad"] == st["duplicates"] == st["out_of_order"] == 0
    assert m["totals"]["read"] == sum(in_log[t] for t in m["topics"])
    shown = scanloc("config", "show", "icp", "--format", "json")
    assert shown.exit_code == 0
    assert m["config"] == json.loads(shown.output)


def test_iekf_tracks_ground_truth(line_run) -> None:
    out, _ = line_run
    gt = read_tum(out / "ground_truth.tum")
    assert np.ptp(gt.xyz[:, 0]) > 0.2  # the robot moved
    for name in ("iekf", "mekf"):
        d_pos, d_yaw = position_yaw_errors(out, name)
        assert d_pos.max() < 0.03, (name, d_pos.max())
        assert np.degrees(d_yaw.max()) < 1.0, (name, np.degrees(d_yaw.max()))


def test_two_runs_are_byte_identical(line_run, line_log: Path) -> None:
    out, _ = line_run
    again = line_log.parent / "again"
    m2 = run_ok(line_log, again, "--plot-pdf")
    m1 = json.loads((out / "manifest.json").read_text())
    assert file_bytes(again, skip={"manifest.json"}) == file_bytes(out, skip={"manifest.json"})
    assert strip_volatile(m1) == strip_volatile(m2)


def test_noise_free_log_gives_sub_centimetre_error(tmp_path: Path) -> None:
    log = tmp_path / "clean.mcap"
    simulate_to("kinect-line", log, fmt="mcap", seed=1, duration_s=3.0, options=dict(
        SMALL, sigma_q_per_m="0", disparity_step_per_m="0", slip_std="0", scale_std="0"))
    run_ok(log, tmp_path / "out", "--filter", "iekf", "--no-plots")
    d_pos, d_yaw = position_yaw_errors(tmp_path / "out")
    assert d_pos.max() < 0.01 and np.degrees(d_yaw.max()) < 0.3


# --- variants of the short log -----------------------------------------------------------------


@pytest.mark.parametrize("fmt,name,kw", [("ros1", "short.bag", {}),
                                         ("ros2", "short2", {"ros2_storage": "sqlite3"})])
def test_same_result_in_every_container(short_sim, short_dir: Path, short_iekf: Path,
                                        fmt: str, name: str, kw: dict) -> None:
    log = write_log(short_dir / name, short_sim[0], fmt, **kw)
    out = short_dir / f"out_{fmt}"
    run_ok(log, out, "--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply")
    same = ("trajectory_iekf.tum", "covariance_iekf.npz", "gains_iekf.npz", "icp_diagnostics.csv",
            "ground_truth.tum")
    for f in same:
        assert (out / f).read_bytes() == (short_iekf / f).read_bytes(), f


def test_compressed_depth_gives_the_raw_depth_s_result(short_sim, short_dir: Path,
                                                     short_iekf: Path) -> None:
    """The depth recorded through image_transport's compressedDepth (PNG and RVL frames
    alternating, as a real bag has one or the other) instead of raw: 16UC1 is lossless, so
    the run is the raw run to the byte."""
    from formats import compressed_depth

    k = 0

    def transported(msgs: Iterable[Message]) -> Iterable[Message]:
        nonlocal k
        for topic, t_ns, rec in msgs:
            if topic == "/camera/depth/image_raw":
                topic, rec = f"{topic}/compressedDepth", compressed_depth.encode(
                    rec, ("png", "rvl")[k % 2])
                k += 1
            yield topic, t_ns, rec

    log = write_log(short_dir / "short_compressed_depth.mcap", transported(short_sim[0]))
    assert k > 10
    out = short_dir / "out_compressed_depth"
    m = run_ok(log, out, "--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply")
    assert m["roles"]["depth_image"] == "/camera/depth/image_raw/compressedDepth"
    for f in ("trajectory_iekf.tum", "covariance_iekf.npz", "icp_diagnostics.csv"):
        assert (out / f).read_bytes() == (short_iekf / f).read_bytes(), f


def test_filter_iekf_writes_only_iekf_files(short_iekf: Path) -> None:
    m = json.loads((short_iekf / "manifest.json").read_text())
    assert m["filters"] == ["iekf"]
    names = set(file_bytes(short_iekf))
    assert {"trajectory_iekf.tum", "covariance_iekf.npz", "gains_iekf.npz"} <= names
    assert not [n for n in names if "mekf" in n] and not [n for n in names if n.startswith("plots")]
    with open(short_iekf / "result.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert topics == {"/scanloc/iekf/pose", "/scanloc/iekf/path"}


def test_map_from_first_scan(short_mcap: Path, short_dir: Path) -> None:
    out = short_dir / "out_first"
    m = run_ok(short_mcap, out, "--map-from-first-scan", "--filter", "iekf", "--no-plots")
    assert m["map"] == {"source": "first scan"}
    assert m["counts"]["map_versions"] >= 1
    diag = pd.read_csv(out / "icp_diagnostics.csv")
    assert diag["used"].iloc[0] == 0 and diag["map_version"].iloc[0] == 0  # it built the map
    assert m["counts"]["scans_used"] == m["counts"]["scans"] - 1
    d_pos, _ = position_yaw_errors(out)
    assert d_pos.max() < 0.03


def test_paper_preset_in_manifest_and_iterations(short_mcap: Path, short_dir: Path) -> None:
    out = short_dir / "out_paper"
    m = run_ok(short_mcap, out, "--preset", "paper", "--filter", "iekf", "--no-plots",
               "--map", short_dir / "map.ply")
    icp = m["config"]["icp"]
    assert icp["max_iterations"] == 25
    assert icp["stop_rotation_rad"] is None and icp["stop_translation_m"] is None
    assert icp["n_pairs"] == 3000 and icp["sampling"] == "normal_space"
    diag = pd.read_csv(out / "icp_diagnostics.csv")
    assert (diag.loc[diag["used"] == 1, "iterations"] == 25).all()  # no early stop


def test_log_without_odometry_runs_constant_velocity(short_sim, short_dir: Path) -> None:
    msgs = [m for m in short_sim[0] if m[0] not in ("/odom", "/wheel_encoders")]
    log = write_log(short_dir / "handheld.mcap", msgs)
    out = short_dir / "out_handheld"
    m = run_ok(log, out, "--no-plots", "--map", short_dir / "map.ply")
    assert m["odometry_source"] == "none"
    assert any(n.startswith("no odometry: constant-velocity prediction") for n in m["notes"])
    assert m["counts"]["odometry_steps"] == 0
    for name in ("iekf", "mekf"):
        assert read_tum(out / f"trajectory_{name}.tum").meta["odometry"] == "none"
        assert position_yaw_errors(out, name)[0].max() < 0.03


def test_depth_as_organized_cloud_matches_depth_image(tmp_path: Path, short_dir: Path,
                                                      short_iekf: Path) -> None:
    log = indoor.make_line(2, 1.5, **SMALL, depth_as="points")
    msgs = list(log.messages)
    assert "/camera/depth/points" in {t for t, _, _ in msgs} and DEPTH not in {t for t, _, _ in msgs}
    path = write_log(tmp_path / "points.mcap", msgs)
    m = run_ok(path, tmp_path / "out", "--filter", "iekf", "--no-plots", "--map",
               short_dir / "map.ply")
    assert m["roles"]["depth_points"] == "/camera/depth/points" and "depth_image" not in m["roles"]
    pts, img = read_tum(tmp_path / "out" / "trajectory_iekf.tum"), read_tum(short_iekf / "trajectory_iekf.tum")
    np.testing.assert_array_equal(pts.t_ns, img.t_ns)
    # float32 cloud coordinates vs millimetre depth: the two inputs differ by quantisation only
    assert np.linalg.norm(pts.xyz - img.xyz, axis=1).max() < 0.01
    assert position_yaw_errors(tmp_path / "out")[0].max() < 0.03


# --- bad input ---------------------------------------------------------------------------------


def one_line_error(res: Any, code: int, *fragments: str) -> str:
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("scanloc: error: ")]
    assert len(errors) == 1, res.output
    for frag in fragments:
        assert frag in errors[0], (frag, errors[0])
    return errors[0]


def _corrupt_depth(messages: list[Message], index: int) -> Callable[[LogWriter], None]:
    """Write ``messages`` with depth image #index's data cut short (declared size unchanged)."""
    def write(w: LogWriter) -> None:
        k = 0
        for topic, t_ns, rec in messages:
            if topic == DEPTH:
                if k == index:
                    msgtype, fields = encode_record(rec)
                    fields["data"] = fields["data"][: len(fields["data"]) // 2]
                    w.write_fields(topic, msgtype, fields, t_ns)
                    k += 1
                    continue
                k += 1
            w.write(topic, rec, t_ns)
    return write


@pytest.fixture(scope="module")
def corrupt_log(short_sim, short_dir: Path) -> Path:
    path = short_dir / "corrupt.mcap"
    with LogWriter(path, "mcap") as w:
        _corrupt_depth(short_sim[0], 12)(w)
    return path


def test_missing_log_path_is_one_line(tmp_path: Path) -> None:
    res = scanloc("run", tmp_path / "nope.mcap", "--pipeline", "icp", "--out", tmp_path / "o")
    one_line_error(res, 2, "nope.mcap", "no such file")
    (tmp_path / "notes.mcap").write_text("not a log\n")
    res = scanloc("run", tmp_path / "notes.mcap", "--pipeline", "icp", "--out", tmp_path / "o")
    one_line_error(res, 2, "notes.mcap", "unknown log format")
    assert not (tmp_path / "o").exists()


def test_no_map_given_and_none_beside_the_log(short_mcap: Path, tmp_path: Path) -> None:
    lone = shutil.copy(short_mcap, tmp_path / "lone.mcap")
    res = scanloc("run", lone, "--pipeline", "icp", "--out", tmp_path / "o")
    one_line_error(res, 2, "lone.mcap", "no map given", "--map-from-first-scan", "lone.map.ply")
    assert not (tmp_path / "o").exists()


def test_map_and_map_from_first_scan_exclude_each_other(short_mcap: Path, short_dir: Path,
                                                        tmp_path: Path) -> None:
    res = scanloc("run", short_mcap, "--pipeline", "icp", "--out", tmp_path / "o",
                  "--map", short_dir / "map.ply", "--map-from-first-scan")
    one_line_error(res, 2, "--map and --map-from-first-scan")


def test_unknown_config_keys(short_mcap: Path, short_dir: Path, tmp_path: Path) -> None:
    base = ["run", short_mcap, "--pipeline", "icp", "--out", tmp_path / "o",
            "--map", short_dir / "map.ply"]
    one_line_error(scanloc(*base, "--set", "icp.n_pair=10"), 2, "unknown config key 'icp.n_pair'")
    (tmp_path / "c.yaml").write_text("icp:\n  delta_m: 0.02\nfilter_kind: iekf\n")
    one_line_error(scanloc(*base, "--config", tmp_path / "c.yaml"), 2,
                   "unknown config key 'filter_kind'")
    assert not (tmp_path / "o").exists()


def test_log_without_depth_topic(short_sim, short_dir: Path, tmp_path: Path) -> None:
    log = write_log(tmp_path / "nodepth.mcap", [m for m in short_sim[0] if "depth" not in m[0]])
    res = scanloc("run", log, "--pipeline", "icp", "--out", tmp_path / "o",
                  "--map", short_dir / "map.ply")
    one_line_error(res, 2, "nodepth.mcap", "no depth topic", "PointCloud2", "16UC1/32FC1 Image",
                   "CameraInfo")
    assert not (tmp_path / "o").exists()  # inputs checked before the output folder is made
    no_info = write_log(tmp_path / "noinfo.mcap",
                        [m for m in short_sim[0] if m[0] != "/camera/depth/camera_info"])
    res = scanloc("run", no_info, "--pipeline", "icp", "--out", tmp_path / "o2",
                  "--map", short_dir / "map.ply")
    one_line_error(res, 2, DEPTH, "has no CameraInfo topic", "camera_intrinsics=[fx,fy,cx,cy]")
    assert not (tmp_path / "o2").exists()


def test_camera_intrinsics_stand_in_for_a_missing_or_uncalibrated_camera_info(
        short_sim, short_dir: Path, short_mcap: Path, tmp_path: Path) -> None:
    """A log recorded without its camera_info, or with an all-zero K (an uncalibrated driver):
    ``camera_intrinsics`` gives fx, fy, cx, cy, and the run equals the one on the CameraInfo."""
    import dataclasses

    info = next(rec for topic, _, rec in short_sim[0] if topic == "/camera/depth/camera_info")
    K = info.K
    given = "camera_intrinsics=[" + ",".join(
        repr(float(v)) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])) + "]"
    args = ("--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply")
    no_info = write_log(tmp_path / "noinfo.mcap",
                        [m for m in short_sim[0] if m[0] != "/camera/depth/camera_info"])
    zero_k = write_log(tmp_path / "zerok.mcap", [
        (topic, t, dataclasses.replace(rec, K=np.zeros((3, 3))))
        if topic == "/camera/depth/camera_info" else (topic, t, rec)
        for topic, t, rec in short_sim[0]])
    res = scanloc("run", zero_k, "--pipeline", "icp", "--out", tmp_path / "bad", *args)
    # found when the held first frame is replayed at the first ground-truth pose: named as the
    # depth frame it is, not as that pose
    one_line_error(res, 3, f"topic {DEPTH}: the message stamped", "non-positive focal lengths")
    assert "/mocap/pose" not in res.output
    run_ok(short_mcap, tmp_path / "plain", *args)
    plain = read_tum(tmp_path / "plain" / "trajectory_iekf.tum").xyz
    for name, log in (("noinfo", no_info), ("zerok", zero_k)):
        m = run_ok(log, tmp_path / name, *args, "--set", given)
        assert m["status"] == "complete" and any("from camera_intrinsics" in n for n in m["notes"])
        np.testing.assert_array_equal(read_tum(tmp_path / name / "trajectory_iekf.tum").xyz, plain)
    res = scanloc("run", no_info, "--pipeline", "icp", "--out", tmp_path / "neg", *args,
                  "--set", "camera_intrinsics=[0,525,319.5,239.5]")
    one_line_error(res, 2, "camera_intrinsics", "fx and fy must be > 0")
    # only the first CameraInfo uncalibrated, --skip-bad: the held first frame is the one counted
    first_zero = write_log(tmp_path / "firstzero.mcap", _replace_nth(
        short_sim[0], "/camera/depth/camera_info", 0,
        lambda rec: dataclasses.replace(rec, K=np.zeros((3, 3)))))
    m = run_ok(first_zero, tmp_path / "skip", *args, "--skip-bad")
    assert m["status"] == "complete" and m["topics"][DEPTH]["bad"] == 1
    assert m["topics"]["/mocap/pose"]["bad"] == 0
    assert m["counts"]["scans"] == len([1 for tp, _, _ in short_sim[0] if tp == DEPTH]) - 1


def _run_truncated(short_mcap: Path, short_dir: Path, tmp_path: Path) -> Path:
    """Run on the first 60 % of the short MCAP's bytes; expect a one-line data error."""
    cut = tmp_path / "cut.mcap"
    data = short_mcap.read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])
    res = scanloc("run", cut, "--pipeline", "icp", "--out", tmp_path / "o", "--no-plots",
                  "--map", short_dir / "map.ply")
    one_line_error(res, 3, "cut.mcap")
    return tmp_path / "o"


def test_truncated_log_is_a_data_error(short_mcap: Path, short_dir: Path, tmp_path: Path) -> None:
    _run_truncated(short_mcap, short_dir, tmp_path)


def test_truncated_log_writes_a_partial_result(tmp_path: Path) -> None:
    """A recording cut short (no MCAP footer/summary): the chunks before the cut are localized,
    written with status partial, and the run still ends with a one-line data error."""
    sample = Path(__file__).resolve().parents[2] / "sample_logs"
    cut = tmp_path / "cut.mcap"
    data = (sample / "kinect-line.mcap").read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])
    out = tmp_path / "o"
    res = scanloc("run", cut, "--pipeline", "icp", "--filter", "iekf", "--out", out,
                  "--no-plots", "--map", sample / "kinect-line.map.ply")
    one_line_error(res, 3, "cut.mcap")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "partial" and "cut.mcap" in manifest["error"]
    n = len(read_tum(out / "trajectory_iekf.tum"))
    assert 10 < n < 141  # some scans before the cut, not the whole 14 s log


def test_corrupt_depth_message_writes_a_partial_result(corrupt_log: Path, short_dir: Path,
                                                       short_iekf: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    res = scanloc("run", corrupt_log, "--pipeline", "icp", "--filter", "iekf", "--out", out,
                  "--no-plots", "--map", short_dir / "map.ply")
    line = one_line_error(res, 3, "corrupt.mcap", f"topic {DEPTH} message #12")
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "partial" and m["error"] in line
    part = (out / "trajectory_iekf.tum").read_text().splitlines()
    full = (short_iekf / "trajectory_iekf.tum").read_text().splitlines()
    n_header = sum(ln.startswith("#") for ln in full)
    assert len(part) == n_header + 12  # every scan before #12 (the reorder window is flushed)
    assert part == full[: len(part)]  # what was processed equals the complete run's start
    t_ns, _, _ = read_covariances(out / "covariance_iekf.npz")
    assert len(t_ns) == len(part) - n_header


def test_skip_bad_counts_the_corrupt_message(corrupt_log: Path, short_dir: Path,
                                             short_iekf: Path, tmp_path: Path) -> None:
    m = run_ok(corrupt_log, tmp_path / "o", "--skip-bad", "--filter", "iekf", "--no-plots",
               "--map", short_dir / "map.ply")
    full = json.loads((short_iekf / "manifest.json").read_text())
    st = m["topics"][DEPTH]
    assert m["status"] == "complete"
    assert st["bad"] == 1 and st["read"] == full["topics"][DEPTH]["read"]
    assert st["used"] == st["read"] - 1 and m["totals"]["bad"] == 1
    assert m["counts"]["scans"] == full["counts"]["scans"] - 1
    assert len(read_tum(tmp_path / "o" / "trajectory_iekf.tum")) == full["counts"]["scans"] - 1


def test_subprocess_data_error_is_one_line(corrupt_log: Path, short_dir: Path,
                                           tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "scanloc_cli.main", "run", str(corrupt_log), "--pipeline", "icp",
         "--out", str(tmp_path / "o"), "--no-plots", "--map", str(short_dir / "map.ply")],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("scanloc: error: ")
    assert f"topic {DEPTH} message #12" in proc.stderr and "Traceback" not in proc.stderr
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["status"] == "partial"


def test_subprocess_usage_error_is_one_line(short_mcap: Path, tmp_path: Path) -> None:
    lone = shutil.copy(short_mcap, tmp_path / "lone.mcap")
    proc = subprocess.run(
        [sys.executable, "-m", "scanloc_cli.main", "run", str(lone), "--pipeline", "icp",
         "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "no map given" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("search,recovers", [(True, True), (False, False)])
def test_large_initial_heading_error_needs_the_yaw_search(line_log: Path, tmp_path: Path,
                                                          search: bool, recovers: bool) -> None:
    """Started 90° off with a matching yaw σ: with the yaw-hypothesis search the IEKF locks on
    at the first scan; pre-aligning ICP with the wrong prediction only, the first scan leaves it
    tens of degrees off (whether and when it finds its way back depends on the points the
    scans happen to sample: README, robustness)."""
    out = tmp_path / "o"
    extra = () if search else ("--set", "yaw_search_sigma_deg=none")
    m = run_ok(line_log, out, "--filter", "iekf", "--no-plots", "--set", "initial_yaw_error_deg=90",
               "--set", "initial_sigma_yaw_rad=1.5708", *extra)
    assert m["config"]["initial_yaw_error_deg"] == 90.0
    d_pos, d_yaw = position_yaw_errors(out)
    if recovers:
        assert d_yaw.max() < np.deg2rad(1.0) and d_pos.max() < 0.03
    else:
        assert d_yaw[0] > np.deg2rad(10.0)


def _gyro_messages(messages: list, bias_radps: float = 0.0, frame: str = "base_link",
                   R_body_imu: np.ndarray | None = None) -> list:
    """``/imu/data`` at the mocap rate: body rates by differencing the true attitude, and
    gravity; given in ``frame``, mounted ``R_body_imu`` in the body."""
    from formats import records as rec_t

    R = np.eye(3) if R_body_imu is None else R_body_imu
    mocap = [(t, r) for topic, t, r in messages if topic == "/mocap/pose"]
    out = []
    for (t0, a), (t1, b) in zip(mocap, mocap[1:]):
        rel = Rotation.from_quat(a.quat_xyzw).inv() * Rotation.from_quat(b.quat_xyzw)
        w = rel.as_rotvec() / ((t1 - t0) * 1e-9) + np.array([0.0, 0.0, bias_radps])
        out.append(("/imu/data", t1, rec_t.Imu(rec_t.Header(t1, frame), np.array([0, 0, 0, 1.0]),
                                               np.diag([-1.0, 0, 0]), R.T @ w, np.eye(3) * 1e-6,
                                               R.T @ np.array([0, 0, 9.81]), np.eye(3) * 1e-3)))
    return out


def test_imu_gyro_replaces_the_odometry_yaw_rate(short_sim, short_dir: Path, tmp_path: Path) -> None:
    base = [m for m in short_sim[0] if m[0] != "/wheel_encoders"]  # /odom twist gives mu
    good = write_log(tmp_path / "imu.mcap", sorted(base + _gyro_messages(short_sim[0]), key=lambda m: m[1]))
    bad = write_log(tmp_path / "bad.mcap",
                    sorted(base + _gyro_messages(short_sim[0], bias_radps=0.5), key=lambda m: m[1]))
    noimu = write_log(tmp_path / "noimu.mcap", base)
    args = ("--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply")
    m = run_ok(good, tmp_path / "good", *args)
    assert m["roles"]["imu"] == "/imu/data" and m["odometry_source"] == "odom"
    n_imu = sum(1 for t, _, _ in _gyro_messages(short_sim[0]))
    assert m["topics"]["/imu/data"]["used"] == n_imu
    assert position_yaw_errors(tmp_path / "good")[0].max() < 0.03
    run_ok(bad, tmp_path / "bad", *args)
    run_ok(bad, tmp_path / "off", *args, "--set", "use_imu_gyro=false")
    run_ok(noimu, tmp_path / "none", *args)
    traj = {k: read_tum(tmp_path / k / "trajectory_iekf.tum").xyz for k in ("good", "bad", "off", "none")}
    assert np.abs(traj["bad"] - traj["good"]).max() > 1e-3  # a biased gyro changes the result
    np.testing.assert_array_equal(traj["off"], traj["none"])  # use_imu_gyro=false ignores it


def test_an_imu_whose_gyro_reads_zero_keeps_the_odometry_rate(short_sim, short_dir: Path,
                                                              tmp_path: Path) -> None:
    """An accelerometer-only Imu topic (a RealSense ``accel/sample`` chosen for the imu role):
    its angular_velocity is exactly 0 in every sample. Its zeros must not replace the odometry's
    turn rate: the run equals the one without an IMU, with a note. A gyro that reads 0 only at
    first (still, a driver's deadband) is used from its first non-zero sample on."""
    from formats import records as r

    base = [m for m in short_sim[0] if m[0] != "/wheel_encoders"]
    gyro = _gyro_messages(short_sim[0])
    zeros = [(topic, t, r.Imu(rec.header, rec.quat_xyzw, rec.orientation_cov, np.zeros(3),
                              rec.angular_velocity_cov, rec.linear_acceleration,
                              rec.linear_acceleration_cov)) for topic, t, rec in gyro]
    late = zeros[:10] + gyro[10:]  # still at first, then turning
    args = ("--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply")
    logs = {"zeros": zeros, "none": [], "late": late, "gyro": gyro}
    m = {k: run_ok(write_log(tmp_path / f"{k}.mcap", sorted(base + imu, key=lambda x: x[1])),
                   tmp_path / k, *args) for k, imu in logs.items()}
    xyz = {k: read_tum(tmp_path / k / "trajectory_iekf.tum").xyz for k in logs}
    np.testing.assert_array_equal(xyz["zeros"], xyz["none"])
    assert m["zeros"]["counts"]["gyro_samples_zero"] == len(zeros)
    assert any("exactly 0 in all its" in n and "--topic imu=" in n for n in m["zeros"]["notes"])
    first = next(k for k, (_, _, rec) in enumerate(late) if np.any(rec.angular_velocity != 0))
    assert first >= 10 and m["late"]["counts"]["gyro_samples_zero"] == first < len(late)
    assert not any("exactly 0" in n for n in m["late"]["notes"])
    assert np.abs(xyz["late"] - xyz["none"]).max() > 1e-5  # its gyro was used
    assert np.abs(xyz["late"] - xyz["gyro"]).max() < 0.01


def test_an_imu_mounted_rotated_is_read_through_tf_or_left_out(short_sim, short_dir: Path,
                                                              tmp_path: Path) -> None:
    """An IMU upside down in ``imu_link``: through its TF (or ``imu_xyz_rpy``) the run equals the
    run with an aligned IMU; without either, its gravity says it is rotated, so its gyro is not
    used (the run equals the one without an IMU) and a note says why. An IMU turned only about
    z keeps its gravity on z and is taken as aligned, with a note."""
    from formats import records as r

    flip = Rotation.from_euler("x", np.pi)
    base = [m for m in short_sim[0] if m[0] != "/wheel_encoders"]

    def log(name: str, imu: list, tf_quat: np.ndarray | None = None) -> Path:
        msgs = list(base)
        if tf_quat is not None:
            msgs = [(topic, t, r.TFMessage((*rec.transforms, r.Transform(
                rec.transforms[0].header, "imu_link", np.zeros(3), tf_quat))))
                if topic == "/tf_static" else (topic, t, rec) for topic, t, rec in msgs]
        return write_log(tmp_path / f"{name}.mcap", sorted(msgs + imu, key=lambda m: m[1]))

    flipped = _gyro_messages(short_sim[0], frame="imu_link", R_body_imu=flip.as_matrix())
    args = ("--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply")
    runs = {"aligned": (log("aligned", _gyro_messages(short_sim[0])), ()),
            "tf": (log("tf", flipped, flip.as_quat()), ()),
            "config": (log("config", flipped), ("--set", f"imu_xyz_rpy=[0, 0, 0, {np.pi!r}, 0, 0]")),
            "unknown": (log("unknown", flipped), ()),
            "none": (log("none", []), ()),
            "yawed": (log("yawed", _gyro_messages(short_sim[0], frame="imu_link", R_body_imu=Rotation
                                                  .from_euler("z", np.pi / 2).as_matrix())), ())}
    m = {k: run_ok(path, tmp_path / k, *args, *extra) for k, (path, extra) in runs.items()}
    xyz = {k: read_tum(tmp_path / k / "trajectory_iekf.tum").xyz for k in runs}
    assert np.abs(xyz["aligned"] - xyz["none"]).max() > 1e-5  # the gyro matters in this log
    np.testing.assert_allclose(xyz["tf"], xyz["aligned"], atol=1e-9)
    np.testing.assert_allclose(xyz["config"], xyz["aligned"], atol=1e-9)
    np.testing.assert_allclose(xyz["yawed"], xyz["aligned"], atol=1e-3)  # x/y rates swapped only
    np.testing.assert_array_equal(xyz["unknown"], xyz["none"])
    assert m["unknown"]["counts"]["gyro_samples_not_used"] == len(flipped)
    assert any("gravity is 180° off its z axis" in n and "not used" in n for n in m["unknown"]["notes"])
    assert any("taken as aligned" in n for n in m["yawed"]["notes"])
    assert m["tf"]["counts"]["gyro_samples_not_used"] == 0 and m["tf"]["status"] == "complete"
    # stamped in base_link but upside down (a driver's frame_id left at its default): left out
    mislabelled = log("mislabelled", _gyro_messages(short_sim[0], R_body_imu=flip.as_matrix()))
    m_bl = run_ok(mislabelled, tmp_path / "mislabelled", *args)
    assert m_bl["counts"]["gyro_samples_not_used"] == len(flipped)
    assert any("stamped in base_link" in n for n in m_bl["notes"])


def test_wheel_positions_in_radians_need_kappa1_set(short_sim, short_dir: Path,
                                                   tmp_path: Path) -> None:
    """Wheel joints in radians (what a ros_control joint state controller publishes) read as
    counts with the default κ1 would make the robot seem to stand still: a one-line error
    naming the key; with κ1 = 1 / wheel radius the run equals the one on the counts."""
    import dataclasses

    radius = 0.05
    per_rad = 7880.0 * radius  # counts per radian of a wheel of this radius
    rad = [(topic, t, dataclasses.replace(rec, position=rec.position / per_rad))
           if topic == "/wheel_encoders" else (topic, t, rec) for topic, t, rec in short_sim[0]]
    log = write_log(tmp_path / "rad.mcap", rad)
    args = ("--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply")
    res = scanloc("run", log, "--pipeline", "icp", *args, "--out", tmp_path / "bad")
    assert res.exit_code == 2, res.output
    assert "not whole counts" in res.output and "icp.kappa1_counts_per_m=1/(wheel radius" in res.output
    assert len(res.output.strip().splitlines()) == 1 and not (tmp_path / "bad").exists()
    run_ok(log, tmp_path / "rad", *args, "--set", f"icp.kappa1_counts_per_m={1.0 / radius!r}")
    run_ok(write_log(tmp_path / "counts.mcap", short_sim[0]), tmp_path / "counts", *args)
    np.testing.assert_allclose(read_tum(tmp_path / "rad" / "trajectory_iekf.tum").xyz,
                               read_tum(tmp_path / "counts" / "trajectory_iekf.tum").xyz, atol=1e-9)


def test_a_skid_steer_joint_state_averages_each_side(short_sim, short_dir: Path,
                                                    tmp_path: Path) -> None:
    """A ``/joint_states`` with front and rear wheels per side and an arm joint: each side's
    wheels are averaged and the arm is not a wheel, so the run equals the two-wheel one."""
    import dataclasses

    def four(rec: Any) -> Any:
        left, right = rec.position
        pos = np.array([3.0, left - 2.0, left + 2.0, right + 5.0, right - 5.0])  # ±slip per wheel
        return dataclasses.replace(rec, name=("left_arm_joint", "front_left_wheel", "rear_left_wheel",
                                              "front_right_wheel", "rear_right_wheel"),
                                   position=pos, velocity=np.zeros(5), effort=np.zeros(5))

    msgs = [(topic, t, four(rec)) if topic == "/wheel_encoders" else (topic, t, rec)
            for topic, t, rec in short_sim[0]]
    args = ("--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply")
    run_ok(write_log(tmp_path / "four.mcap", msgs), tmp_path / "four", *args)
    run_ok(write_log(tmp_path / "two.mcap", short_sim[0]), tmp_path / "two", *args)
    np.testing.assert_array_equal(read_tum(tmp_path / "four" / "trajectory_iekf.tum").xyz,
                                  read_tum(tmp_path / "two" / "trajectory_iekf.tum").xyz)


def test_ros1_frame_ids_with_a_leading_slash_are_read_as_tf2_reads_them(short_sim, short_dir: Path,
                                                                        tmp_path: Path) -> None:
    """Every frame id written ``/base_link``, ``/camera_depth_optical_frame`` (old ROS 1 logs):
    the extrinsic is found through TF as without the slash, and the run equals the plain one."""
    import dataclasses

    def slashed(rec: Any) -> Any:
        if hasattr(rec, "transforms"):
            return dataclasses.replace(rec, transforms=tuple(dataclasses.replace(
                t, header=dataclasses.replace(t.header, frame_id="/" + t.header.frame_id),
                child_frame_id="/" + t.child_frame_id) for t in rec.transforms))
        if getattr(rec, "header", None) is not None and rec.header.frame_id:
            return dataclasses.replace(rec, header=dataclasses.replace(
                rec.header, frame_id="/" + rec.header.frame_id))
        return rec

    args = ("--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply")
    m = run_ok(write_log(tmp_path / "slash.mcap", [(tp, t, slashed(rec)) for tp, t, rec in short_sim[0]]),
               tmp_path / "slash", *args)
    run_ok(write_log(tmp_path / "plain.mcap", short_sim[0]), tmp_path / "plain", *args)
    assert m["status"] == "complete" and not any("camera_xyz_rpy" in n for n in m["notes"])
    np.testing.assert_array_equal(read_tum(tmp_path / "slash" / "trajectory_iekf.tum").xyz,
                                  read_tum(tmp_path / "plain" / "trajectory_iekf.tum").xyz)


def test_nan_in_tf_static_is_a_data_error_not_a_silent_fallback(short_sim, short_dir: Path,
                                                                  tmp_path: Path) -> None:
    from formats import records as r

    def poisoned(rec: Any) -> Any:
        t = rec.transforms[0]
        return r.TFMessage((r.Transform(t.header, t.child_frame_id,
                                        np.array([np.nan, 0.0, 0.3]), t.quat_xyzw),))

    log = write_log(tmp_path / "nan_tf.mcap", [
        (topic, t, poisoned(rec) if topic == "/tf_static" else rec) for topic, t, rec in short_sim[0]])
    base = ["run", log, "--pipeline", "icp", "--filter", "iekf", "--no-plots",
            "--map", short_dir / "map.ply"]
    line = one_line_error(scanloc(*base, "--out", tmp_path / "o"), 3, "topic /tf_static message #0")
    assert "nan" in line.lower()
    m = run_ok(log, tmp_path / "skip", "--skip-bad", "--filter", "iekf", "--no-plots",
               "--map", short_dir / "map.ply")
    assert m["topics"]["/tf_static"]["bad"] == 1 and m["topics"]["/tf_static"]["used"] == 0
    assert any("no transform base_link -> camera_depth_optical_frame" in n for n in m["notes"])


SAMPLE = Path(__file__).resolve().parents[2] / "sample_logs"
GOLDEN = Path(__file__).resolve().parents[1] / "golden"


def _cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else the platform's processor string."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def test_sample_log_trajectories_equal_the_golden_files(tmp_path: Path) -> None:
    """The ICP trajectories on ``sample_logs/kinect-line.mcap`` are the ones the pipeline wrote
    before the shared run driver (``tests/golden/``): byte for byte when the numeric libraries
    and the CPU model are those that wrote the golden files (another CPU may round a last bit of
    libm and SIMD paths differently), else to 1e-9."""
    import importlib.metadata as md

    out = tmp_path / "o"
    run_ok(SAMPLE / "kinect-line.mcap", out, "--no-plots")
    versions = json.loads((GOLDEN / "versions.json").read_text())
    cpu = versions.pop("cpu", None)
    same_libs = all(md.version(k) == v for k, v in versions.items()) and cpu == _cpu_model()
    for name in ("iekf", "mekf"):
        golden = GOLDEN / "kinect-line" / f"trajectory_{name}.tum"
        if same_libs:
            assert (out / golden.name).read_bytes() == golden.read_bytes()
        a, b = read_tum(out / golden.name), read_tum(golden)
        np.testing.assert_array_equal(a.t_ns, b.t_ns)
        np.testing.assert_allclose(a.xyz, b.xyz, atol=1e-9)
        np.testing.assert_allclose(a.quat_xyzw, b.quat_xyzw, atol=1e-9)


def test_a_filter_iekf_rerun_leaves_no_mekf_file(short_mcap: Path, short_dir: Path,
                                                 tmp_path: Path) -> None:
    out = tmp_path / "o"
    run_ok(short_mcap, out, "--no-plots", "--map", short_dir / "map.ply")
    assert (out / "trajectory_mekf.tum").exists()
    m = run_ok(short_mcap, out, "--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply")
    assert not list(out.glob("*mekf*")) and m["filters"] == ["iekf"]
    assert sorted(m["outputs"]) == sorted(p.name for p in out.iterdir())


def test_depth_without_any_valid_pixel_is_a_failed_run_not_a_success(short_sim, short_dir: Path,
                                                                      tmp_path: Path) -> None:
    from formats import records as r

    def blank(rec: Any) -> Any:
        return r.DepthImage(rec.header, rec.encoding, np.full_like(rec.depth_m, np.nan))

    log = write_log(tmp_path / "blank.mcap", [
        (topic, t, blank(rec) if topic == DEPTH else rec) for topic, t, rec in short_sim[0]])
    out = tmp_path / "o"
    res = scanloc("run", log, "--pipeline", "icp", "--filter", "iekf", "--no-plots", "--out", out,
                  "--map", short_dir / "map.ply")
    one_line_error(res, 3, "none of the", "scans gave ICP a measurement")
    m = json.loads((out / "manifest.json").read_text())  # written for inspection
    assert m["status"] == "degraded" and "none of the" in m["error"]
    assert m["counts"]["scans"] > 0 and m["counts"]["scans_used"] == 0


def test_tf_without_the_camera_frame_is_a_degraded_run(short_sim, short_dir: Path,
                                                       tmp_path: Path) -> None:
    from formats import records as r

    def other(rec: Any) -> Any:
        t = rec.transforms[0]
        return r.TFMessage((r.Transform(t.header, "some_other_frame", t.translation, t.quat_xyzw),))

    log = write_log(tmp_path / "tf.mcap", [
        (topic, t, other(rec) if topic == "/tf_static" else rec) for topic, t, rec in short_sim[0]])
    res = scanloc("run", log, "--pipeline", "icp", "--filter", "iekf", "--no-plots",
                  "--out", tmp_path / "o", "--map", short_dir / "map.ply")
    assert res.exit_code == 0, res.output
    assert "warning: the log's TF has no transform base_link -> camera_depth_optical_frame and " \
        "camera_xyz_rpy is left at its default" in res.output
    m = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert m["status"] == "degraded" and len(m["degraded"]) == 1 and m["error"] is None


def test_scans_stamped_in_the_camera_body_frame_are_named_as_the_cause(short_sim, short_dir: Path,
                                                                   tmp_path: Path) -> None:
    """Depth stamped in ``camera_link`` (x forward, z up: the camera's body frame, as drivers
    misconfigured publish it) rather than its optical frame: TF links it, but its z axis points
    up, so depth along z looks at the ceiling and no scan matches the map. The run fails (exit 3)
    and its warning says why."""
    import dataclasses

    from formats import records as r

    def body_frame(rec: Any) -> Any:
        t = rec.transforms[0]
        return r.TFMessage((r.Transform(t.header, "camera_link", t.translation,
                                        np.array([0.0, 0.0, 0.0, 1.0])),))

    msgs = []
    for topic, t, rec in short_sim[0]:
        if topic == "/tf_static":
            rec = body_frame(rec)
        elif topic.startswith("/camera/depth"):
            rec = dataclasses.replace(rec, header=dataclasses.replace(rec.header, frame_id="camera_link"))
        msgs.append((topic, t, rec))
    res = scanloc("run", write_log(tmp_path / "cl.mcap", msgs), "--pipeline", "icp", "--filter",
                  "iekf", "--no-plots", "--out", tmp_path / "o", "--map", short_dir / "map.ply")
    assert res.exit_code == 3, res.output
    assert "warning: the images' frame camera_link has its z axis up in base_link" in res.output
    assert "none of the 16 scans gave ICP a measurement" in res.output
    m = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert m["status"] == "degraded" and m["error"]
    assert any("camera_link has its z axis up" in d and "optical frame" in d for d in m["degraded"])


@pytest.mark.parametrize("delay_s", [0.3, 1.0, 1.7])
def test_sigterm_writes_a_partial_result_and_leaves_no_process_or_file(
        tmp_path: Path, delay_s: float) -> None:
    """What CI systems and ``timeout`` send: handled like Ctrl-C (exit 143), wherever it lands.

    Before the run loop deferred the signal to the next message, about half the instants hit the
    compiled ICP kernel (exit 1, ``SystemError``) or the scan worker's bookkeeping (a hang)."""
    import os
    import signal
    import time

    out = tmp_path / "o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "scanloc_cli.main", "run", str(SAMPLE / "kinect-circle"),
         "--pipeline", "icp", "--no-plots", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(tmp_path.glob(".o.scanloc-*/.scanloc-spool-*/*")):
        time.sleep(0.05)  # wait until scans are being localized
    time.sleep(delay_s)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)  # returns only when every holder of the pipes is gone
    assert proc.returncode == 143, err
    assert "scanloc: terminated" in err and "Traceback" not in err
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "partial"
    assert 0 < len(read_tum(out / "trajectory_iekf.tum")) < 351
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]
    assert not list(out.glob(".scanloc-spool-*"))
    with pytest.raises(ProcessLookupError):
        os.killpg(proc.pid, 0)  # no process of the run's group is left (the scan worker)


def test_maps_too_small_or_with_bad_values(short_mcap: Path, short_sim, tmp_path: Path) -> None:
    from formats.pointcloud_io import write_ply

    ply = short_sim[1]
    base = ["run", short_mcap, "--pipeline", "icp", "--filter", "iekf", "--no-plots"]
    write_ply(tmp_path / "tiny.ply", ply.points[:3], ply.normals[:3])
    one_line_error(scanloc(*base, "--out", tmp_path / "o", "--map", tmp_path / "tiny.ply"), 3,
                   "tiny.ply: 3 usable map points (of 3); ICP needs at least min_pairs=30")
    assert not (tmp_path / "o").exists()
    pts = ply.points.copy()
    pts[:5] = np.nan
    write_ply(tmp_path / "nan.ply", pts, np.zeros_like(pts))  # NaN points and zero normals
    m = run_ok(short_mcap, tmp_path / "o2", "--filter", "iekf", "--no-plots",
               "--map", tmp_path / "nan.ply")
    assert m["map"]["points_not_finite"] == 5 and m["map"]["normals"].startswith("estimated")
    assert m["status"] == "complete" and m["counts"]["scans_used"] == m["counts"]["scans"]


def _replace_nth(messages: list[Message], topic: str, n: int, fn: Callable[[Any], Any]) -> list[Message]:
    out, k = [], 0
    for tp, t, rec in messages:
        if tp == topic:
            rec = fn(rec) if k == n else rec
            k += 1
        out.append((tp, t, rec))
    return out


def _zero_quaternion(rec: Any) -> Any:
    from formats import records as r
    return r.Pose(rec.header, rec.position, np.zeros(4))


def _huge_counts(rec: Any) -> Any:
    from formats import records as r
    return r.JointState(rec.header, rec.name, rec.position * 0 + 1e300, rec.velocity, rec.effort)


@pytest.mark.parametrize("topic,n,fn,fragment", [
    ("/mocap/pose", 5, _zero_quaternion, "is not a pose"),
    ("/wheel_encoders", 20, _huge_counts, "wheel encoder rate"),
])
def test_a_bad_sample_stops_the_run_or_is_skipped_and_counted(
        short_sim, short_dir: Path, tmp_path: Path, topic: str, n: int, fn: Any,
        fragment: str) -> None:
    log = write_log(tmp_path / "bad.mcap", _replace_nth(short_sim[0], topic, n, fn))
    args = ["--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply"]
    res = scanloc("run", log, "--pipeline", "icp", "--out", tmp_path / "o", *args)
    one_line_error(res, 3, f"topic {topic} message #{n}", fragment)
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["status"] == "partial"
    m = run_ok(log, tmp_path / "skip", "--skip-bad", *args)
    assert m["status"] == "complete" and m["topics"][topic]["bad"] == 1
    assert m["counts"]["scans_used"] == m["counts"]["scans"] > 0


def test_a_colour_image_as_depth_is_a_data_error(short_sim, short_dir: Path, tmp_path: Path) -> None:
    from formats import records as r

    msgs = list(short_sim[0])
    for topic, t, rec in list(msgs):
        if topic == DEPTH:
            msgs.append(("/camera/color/image_raw", t,
                         r.Image(rec.header, "rgb8", np.zeros((*rec.depth_m.shape, 3), np.uint8))))
    log = write_log(tmp_path / "rgb.mcap", sorted(msgs, key=lambda m: m[1]))
    res = scanloc("run", log, "--pipeline", "icp", "--out", tmp_path / "o", "--no-plots",
                  "--map", short_dir / "map.ply", "--topic", "depth_image=/camera/color/image_raw")
    one_line_error(res, 3, "/camera/color/image_raw message #0", "holds rgb8 images")


def test_odometry_with_an_all_zero_twist_drives_the_icp_run_from_its_poses(
        short_sim, short_dir: Path, short_mcap: Path, tmp_path: Path) -> None:
    """``--set odometry=odom`` on a log whose Odometry fills only the pose: the twist from
    consecutive poses gives the run the one on the published twists, within the few millimetres
    by which an interval's mean and a held instantaneous twist differ at 50 Hz."""
    import dataclasses

    zeroed = write_log(tmp_path / "pose_only.mcap", [
        (topic, t, dataclasses.replace(rec, linear=np.zeros(3), angular=np.zeros(3)))
        if topic == "/odom" else (topic, t, rec) for topic, t, rec in short_sim[0]])
    args = ("--filter", "iekf", "--no-plots", "--map", short_dir / "map.ply",
            "--set", "odometry=odom", "--set", "use_imu_gyro=false")
    m = run_ok(zeroed, tmp_path / "pose", *args)
    run_ok(short_mcap, tmp_path / "twist", *args)
    assert m["counts"]["odometry_twist_from_pose"] > 0
    assert any("all-zero twist while their pose moved" in n for n in m["notes"])
    ours = read_tum(tmp_path / "pose" / "trajectory_iekf.tum").xyz
    ref = read_tum(tmp_path / "twist" / "trajectory_iekf.tum").xyz
    assert np.abs(ours - ref).max() < 3e-3
    d_pos, _ = position_yaw_errors(tmp_path / "pose")
    assert d_pos.max() < 0.02
