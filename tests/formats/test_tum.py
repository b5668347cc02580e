"""TUM trajectories: loss-free round trip, interoperability with evo, one-line errors."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from evo.core.trajectory import PoseTrajectory3D
from evo.tools import file_interface

from formats.errors import DataError, FileFormatError
from formats.records import Trajectory
from formats.tum import format_stamp_ns, parse_stamp_ns, read_tum, write_tum


def random_trajectory(rng: np.random.Generator, n: int = 200) -> Trajectory:
    t_ns = np.sort(rng.choice(2 * 10**18, size=n, replace=False)).astype(np.int64)
    t_ns[0] = 0
    t_ns[-1] = 2 * 10**18
    xyz = rng.normal(scale=10.0 ** rng.integers(-6, 6, size=(n, 1)), size=(n, 3))
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return Trajectory(t_ns=t_ns, xyz=xyz, quat_xyzw=quat, frame_id="odom",
                      meta={"estimate": "iekf", "pipeline": "icp"})


def test_round_trip_is_bit_exact(tmp_path: Path) -> None:
    traj = random_trajectory(np.random.default_rng(0))
    path = tmp_path / "traj.tum"
    write_tum(path, traj)
    back = read_tum(path)
    assert back.t_ns.dtype == np.int64
    np.testing.assert_array_equal(back.t_ns, traj.t_ns)
    assert back.xyz.tobytes() == traj.xyz.tobytes()
    assert back.quat_xyzw.tobytes() == traj.quat_xyzw.tobytes()
    assert back.frame_id == "odom"
    assert back.meta == traj.meta


def test_write_is_deterministic(tmp_path: Path) -> None:
    traj = random_trajectory(np.random.default_rng(1))
    write_tum(tmp_path / "a.tum", traj)
    write_tum(tmp_path / "b.tum", traj)
    assert (tmp_path / "a.tum").read_bytes() == (tmp_path / "b.tum").read_bytes()


def test_text_handle_round_trip() -> None:
    traj = random_trajectory(np.random.default_rng(2), n=5)
    buf = io.StringIO()
    write_tum(buf, traj)
    buf.seek(0)
    np.testing.assert_array_equal(read_tum(buf).t_ns, traj.t_ns)


@pytest.mark.parametrize(("t_ns", "text"), [
    (0, "0.000000000"), (1, "0.000000001"), (1_500_000_000, "1.500000000"),
    (2 * 10**18, "2000000000.000000000"), (-1, "-0.000000001"),
    (1_403_636_579_763_555_527, "1403636579.763555527"),
])
def test_stamp_text_from_integer(t_ns: int, text: str) -> None:
    assert format_stamp_ns(t_ns) == text
    assert parse_stamp_ns(text) == t_ns


@pytest.mark.parametrize(("text", "t_ns"), [
    ("1.5e9", 1_500_000_000 * 10**9), ("1.403636579763555527e+09", 1_403_636_579_763_555_527),
    ("1e-9", 1), ("7", 7 * 10**9), (".25", 250_000_000), ("1.", 10**9),
    ("1.0000000005", 10**9), ("1.0000000015", 10**9 + 2), ("1.00000000051", 10**9 + 1),
    ("+2.5E-1", 250_000_000),
])
def test_stamp_parsed_exactly_from_decimal(text: str, t_ns: int) -> None:
    assert parse_stamp_ns(text) == t_ns


def test_evo_reads_our_file(tmp_path: Path) -> None:
    traj = random_trajectory(np.random.default_rng(3))
    path = tmp_path / "ours.tum"
    write_tum(path, traj)
    evo_traj = file_interface.read_tum_trajectory_file(str(path))
    expected_s = np.array([float(format_stamp_ns(int(t))) for t in traj.t_ns])
    np.testing.assert_array_equal(evo_traj.timestamps, expected_s)
    np.testing.assert_array_equal(evo_traj.positions_xyz, traj.xyz)
    np.testing.assert_array_equal(evo_traj.orientations_quat_wxyz,
                                  np.roll(traj.quat_xyzw, 1, axis=1))


def test_we_read_evo_written_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    n = 50
    # Stamps that are exact in both binary and decimal, so the expected ns are known exactly.
    ticks = np.sort(rng.choice(10**6, size=n, replace=False))
    stamps_s = 1_700_000_000 + ticks * 0.125
    xyz = rng.normal(size=(n, 3))
    quat_wxyz = rng.normal(size=(n, 4))
    quat_wxyz /= np.linalg.norm(quat_wxyz, axis=1, keepdims=True)
    path = tmp_path / "evo.tum"
    file_interface.write_tum_trajectory_file(str(path), PoseTrajectory3D(
        positions_xyz=xyz, orientations_quat_wxyz=quat_wxyz, timestamps=stamps_s))
    assert "e+09" in path.read_text().split()[0]  # evo writes scientific notation
    back = read_tum(path)
    np.testing.assert_array_equal(back.t_ns, 1_700_000_000 * 10**9 + ticks * 125_000_000)
    np.testing.assert_allclose(back.xyz, xyz, rtol=1e-15, atol=0)
    np.testing.assert_allclose(back.quat_xyzw, np.roll(quat_wxyz, -1, axis=1), rtol=0, atol=1e-15)


def test_comments_blank_lines_and_commas_accepted(tmp_path: Path) -> None:
    path = tmp_path / "t.tum"
    path.write_text("# a comment\n\n1.0 0 0 0 0 0 0 1  # inline\n2.0,1,2,3,0,0,0,1\n")
    back = read_tum(path)
    np.testing.assert_array_equal(back.t_ns, [10**9, 2 * 10**9])
    np.testing.assert_array_equal(back.xyz[1], [1, 2, 3])


def test_quaternion_normalised_within_tolerance(tmp_path: Path) -> None:
    path = tmp_path / "t.tum"
    path.write_text("1 0 0 0 0 0 0 1.0000005\n2 0 0 0 0 0 0.6 0.8\n")
    back = read_tum(path)
    np.testing.assert_allclose(np.linalg.norm(back.quat_xyzw, axis=1), 1.0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(back.quat_xyzw[1], [0, 0, 0.6, 0.8])  # kept as written


GOOD = "1.0 0 0 0 0 0 0 1\n"


@pytest.mark.parametrize(("body", "line", "match"), [
    (GOOD + "2.0 0 0 0 0 0 1\n", 2, "8 columns.*got 7"),
    (GOOD + "2.0 0 0 0 0 0 0 1 5\n", 2, "8 columns.*got 9"),
    (GOOD + "2.0 0 zero 0 0 0 0 1\n", 2, "ty 'zero' is not a number"),
    (GOOD + "2.0 0 0 nan 0 0 0 1\n", 2, "tz is nan"),
    (GOOD + "inf 0 0 0 0 0 0 1\n", 2, "timestamp is inf"),
    (GOOD + "2s 0 0 0 0 0 0 1\n", 2, "timestamp '2s' is not a number"),
    ("# header\n" + GOOD + "2.0 0 0 0 0 0 0 1.1\n", 3, "quaternion norm 1.1"),
    (GOOD + "3.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1\n", 3, "out of order"),
    (GOOD + "1.000000000 0 0 0 0 0 0 1\n", 2, "duplicated"),
    (GOOD + "1e30 0 0 0 0 0 0 1\n", 2, "outside the int64"),
])
def test_bad_rows_name_file_and_line(tmp_path: Path, body: str, line: int, match: str) -> None:
    path = tmp_path / "bad.tum"
    path.write_text(body)
    with pytest.raises(FileFormatError, match=match) as info:
        read_tum(path)
    assert str(info.value).startswith(f"{path}:{line}: ")
    assert "\n" not in str(info.value)
    assert isinstance(info.value, DataError)


@pytest.mark.parametrize("body", ["", "# only a header\n\n"])
def test_empty_file_is_error(tmp_path: Path, body: str) -> None:
    path = tmp_path / "empty.tum"
    path.write_text(body)
    with pytest.raises(FileFormatError, match=f"{path}: no poses"):
        read_tum(path)


def test_writer_refuses_what_reader_would_reject(tmp_path: Path) -> None:
    good = random_trajectory(np.random.default_rng(5), n=4)
    nan_xyz = good.xyz.copy()
    nan_xyz[2, 1] = np.nan
    cases = [
        (Trajectory(good.t_ns, nan_xyz, good.quat_xyzw), "pose #2: xyz is not finite"),
        (Trajectory(good.t_ns[::-1].copy(), good.xyz, good.quat_xyzw), "does not increase"),
        (Trajectory(good.t_ns.astype(float), good.xyz, good.quat_xyzw), "integer nanoseconds"),
        (Trajectory(good.t_ns, good.xyz, good.quat_xyzw * 2), "quaternion norm 2"),
        (Trajectory(good.t_ns, good.xyz[:3], good.quat_xyzw), "expected t_ns"),
    ]
    for traj, match in cases:
        with pytest.raises(FileFormatError, match=match):
            write_tum(tmp_path / "x.tum", traj)
    assert list(tmp_path.iterdir()) == []
