"""``scanloc eval`` end to end: table, JSON, plots, bounds, and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from formats.covariance_io import write_covariances
from formats.tum import write_tum
from scanloc_cli.main import cli
from tests.evaluation.conftest import make_traj, perturb, transform


@pytest.fixture
def run_dir(tmp_path: Path) -> tuple[Path, Path]:
    """A ground-truth TUM file and an output folder with two filters (one with covariances)."""
    gt = make_traj(n=300)
    write_tum(tmp_path / "gt.tum", gt)
    out = tmp_path / "out"
    out.mkdir()
    iekf = perturb(gt, seed=1, sigma_m=0.02, sigma_rad=0.01)
    write_tum(out / "trajectory_iekf.tum", iekf)
    cov = np.tile(np.diag([0.01**2] * 3 + [0.02**2] * 3), (len(gt), 1, 1))
    write_covariances(out / "covariance_iekf.npz", replace(iekf, cov=cov))
    mekf = transform(perturb(gt, seed=2, sigma_m=0.05, sigma_rad=0.02),
                     Rotation.from_euler("z", 0.3), np.array([1.0, 0.0, 0.0]))
    write_tum(out / "trajectory_mekf.tum", mekf)
    return tmp_path / "gt.tum", out


def invoke(*args: str | Path) -> object:
    return CliRunner().invoke(cli, ["eval", *map(str, args)])


def test_folder_table_json_plots(run_dir: tuple[Path, Path], tmp_path: Path) -> None:
    gt, out = run_dir
    res = invoke(out, "--gt", gt, "--align", "se3", "--json", tmp_path / "r.json",
                 "--plot", tmp_path / "plots", "--delta", "0.5", "--delta-unit", "s")
    assert res.exit_code == 0, res.output
    assert "APE trans rmse [m]  (align se3)" in res.output
    assert "ANEES [-]  (align none)" in res.output
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["format"] == "scanloc.eval"
    names = [e["name"] for e in doc["estimates"]]
    assert names == ["iekf", "mekf"]
    iekf, mekf = doc["estimates"]
    assert iekf["metrics"]["nees_consistent"] == 1
    assert "anees" not in mekf["metrics"]
    assert mekf["alignment"]["kind"] == "se3"
    R = np.array(mekf["alignment"]["R_gt_est"])
    np.testing.assert_allclose(R, Rotation.from_euler("z", -0.3).as_matrix(), atol=0.03)
    assert 0.02 < mekf["metrics"]["ape_trans_rmse"] < 0.2
    for stem in ("trajectories_xy", "xyz_time", "rpy_time", "ape_time", "rpe_box",
                 "ape_map_iekf", "errors_3sigma_iekf", "nees_iekf"):
        for ext in ("png", "pdf"):
            assert (tmp_path / "plots" / f"{stem}.{ext}").stat().st_size > 1000


def test_fail_above(run_dir: tuple[Path, Path]) -> None:
    gt, out = run_dir
    ok = invoke(out, "--gt", gt, "--align", "se3", "--fail-above", "ape_trans_rmse=1.0")
    assert ok.exit_code == 0, ok.output
    bad = invoke(out / "trajectory_mekf.tum", out / "trajectory_iekf.tum", "--gt", gt,
                 "--align", "se3", "--fail-above", "ape_trans_rmse=0.05",
                 "--fail-above", "anees=100")
    assert bad.exit_code == 4
    err = bad.output.splitlines()
    assert "mekf: ape_trans_rmse = " in bad.output and "> 0.05 (align se3)" in bad.output
    assert "mekf: anees not computed" in bad.output  # no covariances: a bound cannot pass
    assert not any("iekf: ape_trans" in line for line in err)
    unknown = invoke(out, "--gt", gt, "--fail-above", "ape_rmse=1")
    assert unknown.exit_code == 2 and "unknown metric 'ape_rmse'" in unknown.output


def test_estimate_offset_flag(tmp_path: Path) -> None:
    gt = make_traj(n=1500, rate_hz=100.0)
    est = replace(gt, t_ns=gt.t_ns[200:1200] - 250_000_000, xyz=gt.xyz[200:1200],
                  quat_xyzw=gt.quat_xyzw[200:1200])
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "est.tum", est)
    res = invoke(tmp_path / "est.tum", "--gt", tmp_path / "gt.tum", "--estimate-offset",
                 "--json", tmp_path / "r.json")
    assert res.exit_code == 0, res.output
    m = json.loads((tmp_path / "r.json").read_text())["estimates"][0]["metrics"]
    assert m["time_offset_s"] == pytest.approx(0.25, abs=1e-3)
    assert m["ape_trans_rmse"] < 1e-3
    both = invoke(tmp_path / "est.tum", "--gt", tmp_path / "gt.tum", "--estimate-offset",
                  "--t-offset", "0.1")
    assert both.exit_code == 2


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[list[str], int, str]]:
    gt = make_traj(n=100)
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "late.tum", replace(gt, t_ns=gt.t_ns + 10**12))
    (tmp_path / "empty.tum").write_text("")
    (tmp_path / "one.tum").write_text("1.0 0 0 0 0 0 0 1\n")
    (tmp_path / "unsorted.tum").write_text("2.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n")
    (tmp_path / "nan.tum").write_text("1.0 0 0 0 0 0 0 1\n2.0 nan 0 0 0 0 0 1\n")
    (tmp_path / "cols.tum").write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n")
    (tmp_path / "notmotive.csv").write_text("a,b,c\n1,2,3\n")
    g = str(tmp_path / "gt.tum")
    return {
        "empty": ([str(tmp_path / "empty.tum"), "--gt", g], 3, "empty"),
        "single": ([str(tmp_path / "one.tum"), "--gt", g], 3, "need at least 2"),
        "no overlap": ([str(tmp_path / "late.tum"), "--gt", g], 3, "0 poses associated"),
        "unsorted": ([str(tmp_path / "unsorted.tum"), "--gt", g], 3, "out of order"),
        "nan": ([str(tmp_path / "nan.tum"), "--gt", g], 3, "finite"),
        "columns": ([str(tmp_path / "cols.tum"), "--gt", g], 3, "8 columns"),
        "not motive": ([g, "--gt", str(tmp_path / "notmotive.csv")], 3, "Motive"),
        "missing": ([str(tmp_path / "nope.tum"), "--gt", g], 2, "no such"),
        "bad align": ([g, "--gt", g, "--align", "affine"], 2, "affine"),
    }


@pytest.mark.parametrize("case", ["empty", "single", "no overlap", "unsorted", "nan", "columns",
                                  "not motive", "missing", "bad align"])
def test_bad_input_one_line(tmp_path: Path, case: str) -> None:
    args, code, match = _bad_inputs(tmp_path)[case]
    res = CliRunner().invoke(cli, ["eval", *args])
    assert res.exit_code == code, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert "Traceback" not in res.output
    if code == 3:
        assert len(lines) == 1 and lines[0].startswith("scanloc: error: "), res.output
    assert match in res.output


def test_subprocess_exit_codes(tmp_path: Path) -> None:
    args, code, match = _bad_inputs(tmp_path)["unsorted"]
    proc = subprocess.run([sys.executable, "-m", "scanloc_cli.main", "eval", *args],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == code
    assert proc.stderr.count("\n") == 1 and match in proc.stderr
    assert "Traceback" not in proc.stderr
