"""The shared run driver (``scanloc_cli/run.py``) with a pipeline registered by this test.

The dead-reckoning pipeline below is written here, not in scanloc: it integrates ``/odom``
twists and writes nothing itself. Everything it gets — manifest, TUM, covariances, result MCAP,
ground truth, partial results on a truncated log, ``--skip-bad`` accounting, ``scanloc run
--help`` / ``config show`` / ``pipelines`` — comes from the registry and the driver.

The log is a robot on a circle at constant speed and yaw rate, so the integration is exact and
the trajectory is checked against the closed form.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

import formats.logreader as logreader
from formats import records as r
from formats.covariance_io import read_covariances
from formats.errors import DataError
from formats.logwriter import LogWriter
from formats.tum import read_tum
from pipelines import registry
from pipelines.common.rows import Columns
from scanloc_cli.main import cli

V_MPS, OMEGA_RADPS, RATE_HZ, DURATION_S = 0.4, 0.5, 50, 3.0
T0_NS = 1_700_000_000_000_000_000
N = int(DURATION_S * RATE_HZ) + 1


def truth(t_s: np.ndarray, v: float = V_MPS, w: float = OMEGA_RADPS) -> tuple[np.ndarray, ...]:
    """x, y, yaw on the circle of radius v/w through the origin, heading +x at t = 0."""
    yaw = w * t_s
    return v / w * np.sin(yaw), v / w * (1 - np.cos(yaw)), yaw


def quat_yaw(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


# --- the test's own pipeline ------------------------------------------------------------------


@dataclass(frozen=True)
class DeadReckonConfig:
    """sigma_v_mps: 1σ of the speed per sqrt(s), for the covariance's growth."""

    sigma_v_mps: float = 0.05


class DeadReckon:
    """Exact SE(2) integration of the held body twist between odometry stamps."""

    roles_read = ("odom",)

    def __init__(self, ctx: registry.RunContext) -> None:
        self.cfg = ctx.cfg
        self.scale = float(ctx.options["twist_scale"])
        self.cols = Columns({"t_ns": ((), np.int64), "xyz": ((3,), np.float64),
                             "quat_xyzw": ((4,), np.float64), "cov": ((6, 6), np.float64)},
                            ctx.rows)
        self.state = np.zeros(3)  # x, y, yaw
        self.var = 0.0
        self.last: tuple[int, float, float] | None = None

    def feed(self, role: str, t_ns: int, record: Any) -> bool:
        v, w = self.scale * float(record.linear[0]), self.scale * float(record.angular[2])
        if abs(v) > 100:  # the reader rejects NaN; a value only the pipeline knows is wrong
            raise DataError(f"odometry speed {v:g} m/s is not plausible")
        if self.last is not None:
            dt = (t_ns - self.last[0]) * 1e-9
            x, y, yaw = self.state
            v0, w0 = self.last[1], self.last[2]
            self.state = np.array([x + v0 / w0 * (math.sin(yaw + w0 * dt) - math.sin(yaw)),
                                   y - v0 / w0 * (math.cos(yaw + w0 * dt) - math.cos(yaw)),
                                   yaw + w0 * dt])
            self.var += self.cfg.sigma_v_mps ** 2 * dt
        self.last = (t_ns, v, w)
        x, y, yaw = self.state
        self.cols.append_row({"t_ns": t_ns, "xyz": [x, y, 0.0], "quat_xyzw": quat_yaw(yaw),
                              "cov": np.eye(6) * (self.var + 1e-6)})
        return True

    def result(self) -> registry.RunResult:
        if not len(self.cols):
            from formats.errors import PipelineError
            raise PipelineError("dead-reckon: no odometry")
        c = self.cols
        traj = r.Trajectory(t_ns=c.t_ns, xyz=c.xyz, quat_xyzw=c.quat_xyzw, frame_id="world",
                            cov=c.cov, meta={"integrator": "exact arc"})
        return registry.RunResult(trajectories={"dr": traj}, world_frame="world",
                                  counts={"odometry": len(c)}, notes=["dead reckoning only"],
                                  manifest={"integrator": "exact arc"})

    def close(self) -> None:
        pass


SPEC = registry.PipelineSpec(
    name="deadreckon", description="dead reckoning of /odom (a test's pipeline)",
    config=DeadReckonConfig, presets={"default": None},
    requires=(registry.Needs("odometry", ("odom",), "nav_msgs/Odometry"),),
    accepts=("ground_truth",), runner=DeadReckon,
    options=(registry.PipelineOption("--twist-scale", "twist_scale", "Scale the twists.",
                                     default="1.0"),),
    topics_help="/odom (nav_msgs/Odometry) twists")


@pytest.fixture(autouse=True)
def deadreckon():
    registry.register(SPEC)
    yield
    registry.PIPELINES.pop(SPEC.name, None)


# --- logs --------------------------------------------------------------------------------------


def circle_messages(bad_index: int | None = None) -> list[tuple[str, int, Any]]:
    """Odometry and mocap at 50 Hz, and 20 kB filler images of random (incompressible) bytes, so
    an MCAP has many chunks."""
    msgs = []
    rng = np.random.default_rng(0)
    t_s = np.arange(N) / RATE_HZ
    xs, ys, yaws = truth(t_s)
    cov = np.eye(6) * 1e-4
    for i, t in enumerate(t_s):
        t_ns = T0_NS + int(round(t * 1e9))
        v = 1e6 if i == bad_index else V_MPS
        msgs.append(("/odom", t_ns, r.Odometry(
            r.Header(t_ns, "odom"), "base_link", np.zeros(3), np.array([0, 0, 0, 1.0]), cov,
            np.array([v, 0.0, 0.0]), np.array([0.0, 0.0, OMEGA_RADPS]), cov)))
        msgs.append(("/mocap/pose", t_ns, r.Pose(r.Header(t_ns, "world"),
                                                 np.array([xs[i], ys[i], 0.0]), quat_yaw(yaws[i]))))
        msgs.append(("/camera/image/compressed", t_ns,
                     r.CompressedImage(r.Header(t_ns, "cam"), "raw", rng.bytes(20_000))))
    return msgs


def write_log(path: Path, msgs: list[tuple[str, int, Any]], fmt: str = "mcap") -> Path:
    with LogWriter(path, fmt) as w:
        for topic, t_ns, rec in msgs:
            w.write(topic, rec, t_ns)
    return path


@pytest.fixture(scope="module")
def circle_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log(tmp_path_factory.mktemp("circle") / "circle.mcap", circle_messages())


def scanloc(*args: Any) -> Any:
    return CliRunner().invoke(cli, [str(a) for a in args])


def run_dr(log: Path, out: Path, *args: Any, code: int = 0) -> Any:
    res = scanloc("run", log, "--pipeline", "deadreckon", "--out", out, "--no-plots", *args)
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    return res


# --- what the driver writes for any pipeline ------------------------------------------------


def test_the_driver_writes_every_shared_output(circle_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    res = run_dr(circle_log, out)
    assert "dr: 151 poses" in res.output and "note: dead reckoning only" in res.output
    est = read_tum(out / "trajectory_dr.tum")
    t_s = (est.t_ns - T0_NS) * 1e-9
    x, y, _ = truth(t_s)
    np.testing.assert_allclose(est.xyz[:, 0], x, atol=1e-9)  # the closed form, exactly
    np.testing.assert_allclose(est.xyz[:, 1], y, atol=1e-9)
    t_cov, cov, meta = read_covariances(out / "covariance_dr.npz")
    assert np.array_equal(t_cov, est.t_ns) and cov.shape == (N, 6, 6)
    assert meta["extra"] == {"integrator": "exact arc"}
    gt = read_tum(out / "ground_truth.tum")
    assert len(gt) == N and np.allclose(gt.xyz, est.xyz, atol=1e-9)
    with (out / "result.mcap").open("rb") as f:
        poses = [m for _, ch, m, _ in make_reader(f, decoder_factories=[DecoderFactory()])
                 .iter_decoded_messages() if ch.topic == "/scanloc/dr/pose"]
    assert len(poses) == N
    assert "sigma_v_mps = 0.05" in (out / "config.toml").read_text()
    m = json.loads((out / "manifest.json").read_text())
    assert m["pipeline"] == "deadreckon" and m["status"] == "complete"
    assert m["integrator"] == "exact arc" and m["counts"] == {"odometry": N}
    assert m["roles"] == {"odom": "/odom", "ground_truth": "/mocap/pose"}
    assert m["roles_read"] == ["ground_truth", "odom"]
    assert m["topics"]["/odom"]["read"] == m["topics"]["/odom"]["used"] == N
    assert "/camera/image/compressed" not in m["topics"]  # not the pipeline's: not read
    assert sorted(m["outputs"]) == sorted(p.name for p in out.iterdir())


def test_the_pipelines_own_option_and_config(circle_log: Path, tmp_path: Path) -> None:
    run_dr(circle_log, tmp_path / "o", "--twist-scale", "0.5", "--set", "sigma_v_mps=0.1")
    est = read_tum(tmp_path / "o" / "trajectory_dr.tum")
    x, y, _ = truth((est.t_ns - T0_NS) * 1e-9, V_MPS / 2, OMEGA_RADPS / 2)
    np.testing.assert_allclose(est.xyz[:, 0], x, atol=1e-9)
    np.testing.assert_allclose(est.xyz[:, 1], y, atol=1e-9)
    _, cov, _ = read_covariances(tmp_path / "o" / "covariance_dr.npz")
    assert cov[-1, 0, 0] == pytest.approx(0.1 ** 2 * DURATION_S + 1e-6)


def test_another_pipelines_option_is_a_usage_error(circle_log: Path, tmp_path: Path) -> None:
    res = run_dr(circle_log, tmp_path / "o", "--map-from-first-scan", code=2)
    assert "--map-from-first-scan is an option of --pipeline icp, not of deadreckon" in res.output
    res = scanloc("run", circle_log, "--pipeline", "icp", "--out", tmp_path / "o",
                  "--twist-scale", "2")
    assert res.exit_code == 2 and "--twist-scale is an option of --pipeline deadreckon" in res.output
    assert not (tmp_path / "o").exists()


def test_a_missing_required_role_leaves_no_output_folder(tmp_path: Path) -> None:
    log = write_log(tmp_path / "noodom.mcap", [m for m in circle_messages() if m[0] != "/odom"])
    res = run_dr(log, tmp_path / "o", code=2)
    assert "no odometry topic: need nav_msgs/Odometry; use --topic odom=/name" in res.output
    assert not (tmp_path / "o").exists()


def test_truncated_log_gives_a_partial_result(circle_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    data = circle_log.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "o"
    res = run_dr(cut, out, code=3)
    assert res.output.count("scanloc: error:") == 1 and "cut.mcap" in res.output
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "partial" and "cut.mcap" in m["error"]
    est = read_tum(out / "trajectory_dr.tum")
    assert 10 < len(est) < N
    x, _, _ = truth((est.t_ns - T0_NS) * 1e-9)
    np.testing.assert_allclose(est.xyz[:, 0], x, atol=1e-9)  # what was read is right
    assert not list(out.glob(".scanloc-spool-*"))
    # --skip-bad finishes with the readable part: exit 0, but not "complete"
    res = run_dr(cut, tmp_path / "skip", "--skip-bad")
    m = json.loads((tmp_path / "skip" / "manifest.json").read_text())
    assert m["status"] == "degraded" and m["error"] is None and m["read_error"]
    assert any(d.startswith("reading stopped at an unreadable part of the log") for d in m["degraded"])
    assert "warning: reading stopped at an unreadable part" in res.output
    assert len(read_tum(tmp_path / "skip" / "trajectory_dr.tum")) == len(est)


def test_a_data_error_from_the_pipeline_stops_or_is_skipped(tmp_path: Path) -> None:
    log = write_log(tmp_path / "fast.mcap", circle_messages(bad_index=40))
    res = run_dr(log, tmp_path / "stop", code=3)
    assert "topic /odom message #40: odometry speed 1e+06 m/s is not plausible" in res.output
    m = json.loads((tmp_path / "stop" / "manifest.json").read_text())
    assert m["status"] == "partial" and len(read_tum(tmp_path / "stop" / "trajectory_dr.tum")) == 40
    run_dr(log, tmp_path / "skip", "--skip-bad")
    m = json.loads((tmp_path / "skip" / "manifest.json").read_text())
    st = m["topics"]["/odom"]
    assert m["status"] == "complete" and st["bad"] == 1 and st["used"] == st["read"] - 1 == N - 1
    assert len(read_tum(tmp_path / "skip" / "trajectory_dr.tum")) == N - 1


def test_help_config_and_listing_come_from_the_registry(tmp_path: Path, circle_log: Path) -> None:
    text = scanloc("run", "--help").output
    assert "deadreckon: dead reckoning of /odom (a test's pipeline)." in text
    assert "[deadreckon] Scale the twists." in text and "[icp]" in text
    assert "--pipeline [" in text and "|deadreckon]" in text
    res = scanloc("config", "show", "deadreckon")
    assert res.exit_code == 0 and res.output == "sigma_v_mps = 0.05\n"
    res = scanloc("pipelines", "deadreckon", "--json", "--log", circle_log)
    doc = json.loads(res.output)
    assert doc["topics"] == {"odom": "/odom", "ground_truth": "/mocap/pose"} and doc["runnable"]
    res = scanloc("run", circle_log, "--pipeline", "nope", "--out", tmp_path / "o")
    assert res.exit_code == 2 and "'nope' is not a pipeline; choose from icp, " in res.output
    assert "deadreckon" in res.output.splitlines()[-1]


@pytest.mark.parametrize("pipeline,args", [
    ("deadreckon", []),
    ("icp", ["--filter", "iekf", "--map",
             Path(__file__).resolve().parents[2] / "sample_logs" / "kinect-line.map.ply"]),
])
def test_the_log_is_opened_once(monkeypatch: pytest.MonkeyPatch, circle_log: Path,
                                tmp_path: Path, pipeline: str, args: list[Any]) -> None:
    opened: list[Path] = []
    init = logreader.Log.__init__

    def counting(self: Any, path: Path, **kw: Any) -> None:
        opened.append(path)
        init(self, path, **kw)

    monkeypatch.setattr(logreader.Log, "__init__", counting)
    log = circle_log if pipeline == "deadreckon" else \
        Path(__file__).resolve().parents[2] / "sample_logs" / "kinect-line.mcap"
    res = scanloc("run", log, "--pipeline", pipeline, "--out", tmp_path / "o", "--no-plots", *args)
    assert res.exit_code == 0, res.output
    assert opened == [log]


# --- the output folder: replaced as a whole, never destroyed -----------------------------------


def test_a_rerun_replaces_the_earlier_run_as_a_whole(circle_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    run_dr(circle_log, out)
    (out / "trajectory_stale.tum").write_text("# an earlier run's file\n")
    run_dr(circle_log, out)
    assert not (out / "trajectory_stale.tum").exists()
    m = json.loads((out / "manifest.json").read_text())
    assert sorted(m["outputs"]) == sorted(p.name for p in out.iterdir())
    assert [p.name for p in tmp_path.iterdir()] == ["o"]  # no staging folder left beside it


def test_a_run_that_writes_nothing_leaves_the_folder_as_it_was(circle_log: Path,
                                                                tmp_path: Path) -> None:
    out = tmp_path / "o"
    run_dr(circle_log, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    log = write_log(tmp_path / "noodom.mcap", [m for m in circle_messages() if m[0] != "/odom"])
    run_dr(log, out, code=2)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["noodom.mcap", "o"]


def test_a_folder_that_is_not_a_run_is_replaced_only_with_force(circle_log: Path,
                                                                 tmp_path: Path) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes\n")
    res = run_dr(circle_log, out, code=2)
    assert "not empty and not an earlier scanloc run" in res.output and "--force" in res.output
    assert (out / "notes.txt").read_text() == "my notes\n"
    run_dr(circle_log, out, "--force")
    assert not (out / "notes.txt").exists() and (out / "trajectory_dr.tum").exists()


def test_an_output_folder_holding_an_input_is_refused(circle_log: Path, tmp_path: Path) -> None:
    log = tmp_path / "in" / "circle.mcap"
    log.parent.mkdir()
    log.write_bytes(circle_log.read_bytes())
    res = run_dr(log, tmp_path / "in", "--force", code=2)
    assert "holds the input" in res.output and log.exists()
    res = run_dr(log, tmp_path / "a_file.txt", code=2) if (tmp_path / "a_file.txt").write_text("x") \
        else None
    assert res is not None and "is a file" in res.output


def test_a_writer_error_names_the_output_folder_not_the_staging_one(circle_log: Path,
                                                                     tmp_path: Path) -> None:
    """The pipeline's writer fails on a file it writes: the one-line error names that file under
    ``--out`` (the hidden staging folder is gone when the user reads it), and nothing is left."""
    from dataclasses import replace

    from formats.errors import FileFormatError

    def failing_writer(out_dir: Path, *_: Any, **__: Any) -> Any:
        raise FileFormatError(Path(out_dir) / "dr_extra.csv", "no rows to write")

    registry.register(replace(SPEC, name="deadreckon-w", writer=failing_writer))
    try:
        out = tmp_path / "o"
        res = scanloc("run", circle_log, "--pipeline", "deadreckon-w", "--out", out, "--no-plots")
    finally:
        registry.PIPELINES.pop("deadreckon-w", None)
    assert res.exit_code == 3 and "Traceback" not in res.output
    assert f"{out / 'dr_extra.csv'}: no rows to write" in res.output, res.output
    assert ".scanloc-" not in res.output
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
