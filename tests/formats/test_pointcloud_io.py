"""PLY/PCD map files: round trips, ASCII/binary variants, Open3D as the independent reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from formats.errors import DataError, UsageError
from formats.pointcloud_io import ply_bytes, read_map, read_pcd, read_ply, write_ply


def _cloud(n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-5, 5, size=(n, 3))
    nrm = rng.normal(size=(n, 3))
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def test_binary_ply_round_trip_and_open3d_agrees(tmp_path: Path) -> None:
    pts, nrm = _cloud()
    path = tmp_path / "map.ply"
    write_ply(path, pts, nrm)
    got_p, got_n = read_ply(path)
    np.testing.assert_allclose(got_p, pts, atol=1e-6)
    assert got_n is not None
    np.testing.assert_allclose(got_n, nrm, atol=1e-6)
    pcd = o3d.io.read_point_cloud(str(path))
    np.testing.assert_allclose(np.asarray(pcd.points), got_p, atol=1e-12)
    np.testing.assert_allclose(np.asarray(pcd.normals), got_n, atol=1e-12)
    assert ply_bytes(pts, nrm) == path.read_bytes()  # deterministic bytes


@pytest.mark.parametrize("ascii_", [True, False])
def test_reads_open3d_ply_and_pcd(tmp_path: Path, ascii_: bool) -> None:
    pts, nrm = _cloud(50)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.normals = o3d.utility.Vector3dVector(nrm)
    for suffix in (".ply", ".pcd"):
        path = tmp_path / f"m{suffix}"
        assert o3d.io.write_point_cloud(str(path), pcd, write_ascii=ascii_)
        got_p, got_n = read_map(path)
        tol = 1e-5 if ascii_ else 1e-6
        np.testing.assert_allclose(got_p, pts, rtol=tol, atol=tol)
        assert got_n is not None
        np.testing.assert_allclose(got_n, nrm, rtol=tol, atol=tol)


def test_ascii_ply_without_normals_and_big_endian(tmp_path: Path) -> None:
    path = tmp_path / "a.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
                    "property float y\nproperty float z\nproperty uchar red\nend_header\n"
                    "1 2 3 255\n4 5 6 0\n")
    p, n = read_ply(path)
    np.testing.assert_array_equal(p, [[1, 2, 3], [4, 5, 6]])
    assert n is None
    big = tmp_path / "b.ply"
    big.write_bytes(b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty double x\n"
                    b"property double y\nproperty double z\nend_header\n"
                    + np.array([1.5, -2.0, 3.25], ">f8").tobytes())
    np.testing.assert_array_equal(read_ply(big)[0], [[1.5, -2.0, 3.25]])


def test_bad_files_raise_named_errors(tmp_path: Path) -> None:
    pts, nrm = _cloud(10)
    path = tmp_path / "t.ply"
    path.write_bytes(ply_bytes(pts, nrm)[:-5])
    with pytest.raises(DataError, match=r"t\.ply: truncated: 10 vertices need 240 bytes"):
        read_ply(path)
    (tmp_path / "x.ply").write_bytes(b"not a ply")
    with pytest.raises(DataError, match="not a PLY"):
        read_ply(tmp_path / "x.ply")
    (tmp_path / "c.pcd").write_text("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                                   "POINTS 1\nDATA binary_compressed\n")
    with pytest.raises(DataError, match="binary_compressed"):
        read_pcd(tmp_path / "c.pcd")
    with pytest.raises(UsageError, match="no such file"):
        read_ply(tmp_path / "missing.ply")
    with pytest.raises(UsageError, match="unknown map format"):
        read_map(tmp_path / "m.xyz")


HEAD = b"ply\nformat ascii 1.0\n"
XYZ = b"property float x\nproperty float y\nproperty float z\nend_header\n"


@pytest.mark.parametrize("header,fragment", [
    (HEAD + b"element vertex many\n" + XYZ, r"t\.ply:3: point count 'many' is not a whole number"),
    (HEAD + b"element vertex -5\n" + XYZ, r"t\.ply:3: point count -5 outside"),
    (HEAD + b"element vertex 10000000000000\n" + XYZ, r"t\.ply:3: point count 10000000000000"),
    (HEAD + b"element vertex\n" + XYZ, r"t\.ply:3: PLY header line 'element vertex' lacks words"),
    (HEAD + b"element vertex 1\nproperty float\n" + XYZ, r"t\.ply:4: PLY header line"),
])
def test_bad_ply_headers_name_the_file_and_line(tmp_path: Path, header: bytes,
                                                fragment: str) -> None:
    path = tmp_path / "t.ply"
    path.write_bytes(header + b"1 2 3\n")
    with pytest.raises(DataError, match=fragment):
        read_ply(path)


def test_a_ply_of_zero_vertices_reads_as_empty(tmp_path: Path) -> None:
    path = tmp_path / "t.ply"
    path.write_bytes(HEAD + b"element vertex 0\n" + XYZ)
    pts, nrm = read_ply(path)
    assert pts.shape == (0, 3) and nrm is None


def test_pcd_point_count_is_checked(tmp_path: Path) -> None:
    path = tmp_path / "c.pcd"
    path.write_text("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS -1\nDATA ascii\n")
    with pytest.raises(DataError, match=r"c\.pcd: POINTS: point count -1 outside"):
        read_pcd(path)
