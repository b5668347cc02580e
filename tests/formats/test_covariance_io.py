"""Covariance files: bit-exact round trip (npz and csv), metadata, deterministic bytes, errors."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from formats.covariance_io import read_covariances, write_covariances
from formats.errors import FileFormatError, UsageError
from formats.records import Trajectory


def trajectory_with_cov(rng: np.random.Generator, n: int = 100) -> Trajectory:
    t_ns = np.sort(rng.choice(2 * 10**18, size=n, replace=False)).astype(np.int64)
    a = rng.normal(size=(n, 6, 6)) * 10.0 ** rng.integers(-8, 3, size=(n, 1, 1))
    cov = a @ a.transpose(0, 2, 1)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return Trajectory(t_ns=t_ns, xyz=rng.normal(size=(n, 3)), quat_xyzw=quat, frame_id="map",
                      cov=cov)


@pytest.mark.parametrize("name", ["cov.npz", "cov.csv"])
def test_round_trip_bit_exact(tmp_path: Path, name: str) -> None:
    traj = trajectory_with_cov(np.random.default_rng(10))
    path = tmp_path / name
    write_covariances(path, traj, extra_meta={"estimate": "iekf"})
    t_ns, cov, meta = read_covariances(path)
    assert t_ns.dtype == np.int64 and cov.dtype == np.float64
    np.testing.assert_array_equal(t_ns, traj.t_ns)
    assert traj.cov is not None
    assert cov.tobytes() == np.ascontiguousarray(traj.cov).tobytes()
    assert meta["state_order"] == ["roll", "pitch", "yaw", "x", "y", "z"]
    assert meta["frame"] == "body"
    assert meta["perturbation"] == "right, body frame: R = R_hat * exp(phi), p = p_hat + R_hat * rho"
    assert meta["units"]["yaw"] == "rad" and meta["units"]["x"] == "m"
    assert meta["count"] == len(traj)
    assert meta["extra"] == {"estimate": "iekf"}


def test_npz_readable_with_plain_numpy(tmp_path: Path) -> None:
    traj = trajectory_with_cov(np.random.default_rng(11), n=3)
    write_covariances(tmp_path / "c.npz", traj)
    with np.load(tmp_path / "c.npz", allow_pickle=False) as npz:
        assert sorted(npz.files) == ["cov", "meta_json", "t_ns"]
        np.testing.assert_array_equal(npz["cov"], traj.cov)


@pytest.mark.parametrize("name", ["cov.npz", "cov.csv"])
def test_bytes_deterministic(tmp_path: Path, name: str) -> None:
    traj = trajectory_with_cov(np.random.default_rng(12), n=20)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    write_covariances(tmp_path / "a" / name, traj)
    write_covariances(tmp_path / "b" / name, traj)
    assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_npz_has_no_wall_clock(tmp_path: Path) -> None:
    write_covariances(tmp_path / "c.npz", trajectory_with_cov(np.random.default_rng(13), n=2))
    with zipfile.ZipFile(tmp_path / "c.npz") as zf:
        assert {info.date_time for info in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}


def test_writer_rejects_bad_values(tmp_path: Path) -> None:
    traj = trajectory_with_cov(np.random.default_rng(14), n=4)
    assert traj.cov is not None
    nan_cov = traj.cov.copy()
    nan_cov[2, 1, 1] = np.inf
    cases = [
        (Trajectory(traj.t_ns, traj.xyz, traj.quat_xyzw), "no covariances"),
        (Trajectory(traj.t_ns, traj.xyz, traj.quat_xyzw, cov=nan_cov), "covariance #2"),
        (Trajectory(traj.t_ns, traj.xyz, traj.quat_xyzw, cov=traj.cov[:, :3, :3]), r"\(N, 6, 6\)"),
        (Trajectory(traj.t_ns[::-1].copy(), traj.xyz, traj.quat_xyzw, cov=traj.cov),
         "does not increase"),
    ]
    for bad, match in cases:
        with pytest.raises(FileFormatError, match=match):
            write_covariances(tmp_path / "c.npz", bad)
    assert list(tmp_path.iterdir()) == []


def _csv(tmp_path: Path) -> Path:
    path = tmp_path / "c.csv"
    write_covariances(path, trajectory_with_cov(np.random.default_rng(15), n=3))
    return path


def _replace_line(path: Path, lineno: int, edit: str) -> None:
    lines = path.read_text().splitlines()
    lines[lineno - 1] = edit.format(line=lines[lineno - 1])
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(("lineno", "edit", "match"), [
    (5, "{line},1.0", "37 columns"),
    (4, "abc" + ",0" * 36, "t_ns 'abc' is not an integer"),
    (6, "9" + ",nan" * 36, "c00 is nan"),
    (6, "1" + ",0" * 36, "does not increase"),
    (2, "# meta: {{not json", "metadata is not JSON"),
    (3, "t_ns,a,b", "column line"),
])
def test_csv_errors_name_file_and_line(tmp_path: Path, lineno: int, edit: str,
                                       match: str) -> None:
    path = _csv(tmp_path)
    _replace_line(path, lineno, edit)
    with pytest.raises(FileFormatError, match=match) as info:
        read_covariances(path)
    assert str(info.value).startswith(f"{path}:{lineno}: ")


def test_npz_errors(tmp_path: Path) -> None:
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(FileFormatError, match=f"{junk}: not a .npz"):
        read_covariances(junk)
    other = tmp_path / "other.npz"
    np.savez(other, t_ns=np.arange(3))
    with pytest.raises(FileFormatError, match="missing arrays"):
        read_covariances(other)
    with pytest.raises(UsageError, match="no such covariance file"):
        read_covariances(tmp_path / "absent.npz")
