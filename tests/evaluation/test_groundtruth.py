"""Ground-truth readers on real-format files: Motive CSV, KITTI, EuRoC, TUM, log topics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from formats.errors import DataError, FileFormatError, UsageError
from formats.groundtruth import read_ground_truth, sniff_format
from formats.logwriter import LogWriter
from formats.records import Header, Odometry, Pose, TFMessage, Trajectory, Transform
from formats.tum import write_tum
from tests.evaluation.conftest import make_traj

MOTIVE_META = ("Format Version,1.23,Take Name,Take 2024-03-05 02.11.07 PM,Take Notes,,"
               "Capture Frame Rate,120.000000,Export Frame Rate,120.000000,"
               "Capture Start Time,2024-03-05 02.11.07.512 PM,Total Frames in Take,{n},"
               "Total Exported Frames,{n},Rotation Type,{rot},Length Units,{units},"
               "Coordinate Space,Global")


def write_motive(path: Path, traj: Trajectory, *, units: str = "Meters", rot: str = "Quaternion",
                 lost: tuple[int, ...] = (), second_body: bool = False) -> None:
    """A Motive 2.x export: metadata, blank, Type/Name/ID, Rotation/Position, Frame rows."""
    scale = {"Meters": 1.0, "Millimeters": 1000.0}[units]
    bodies = ["robot"] + (["wand"] if second_body else [])
    types, names, ids, comps, axes = [",Type"], [",Name"], [",ID"], [","], ["Frame,Time (Seconds)"]
    for k, b in enumerate(bodies):
        types += ["Rigid Body"] * 8
        names += [b] * 8
        ids += [str(k + 1)] * 8
        comps += ["Rotation"] * 4 + ["Position"] * 3 + ["Mean Marker Error"]
        axes += ["X", "Y", "Z", "W", "X", "Y", "Z", ""]
    types += ["Rigid Body Marker"] * 3
    names += ["robot:Marker1"] * 3
    ids += ["1"] * 3
    comps += ["Position"] * 3
    axes += ["X", "Y", "Z"]
    lines = [MOTIVE_META.format(n=len(traj), rot=rot, units=units), "",
             ",".join(types), ",".join(names), ",".join(ids), ",".join(comps), ",".join(axes)]
    for i in range(len(traj)):
        t_s = (traj.t_ns[i] - traj.t_ns[0]) / 1e9
        cells = [str(i), f"{t_s:.6f}"]
        for _ in bodies:
            if i in lost:
                cells += [""] * 8
            else:
                q, p = traj.quat_xyzw[i], traj.xyz[i] * scale
                cells += [repr(float(v)) for v in (*q, *p)] + ["0.000412"]
        cells += ["0.1", "0.2", "0.3"]
        lines.append(",".join(cells))
    path.write_text("\r\n".join(lines) + "\r\n")


@pytest.fixture
def traj() -> Trajectory:
    t = make_traj(n=240, rate_hz=120.0, t0_ns=0)
    return t


@pytest.mark.parametrize("units", ["Meters", "Millimeters"])
def test_motive_csv(tmp_path: Path, traj: Trajectory, units: str) -> None:
    path = tmp_path / "take.csv"
    write_motive(path, traj, units=units, lost=(5, 6, 100))
    assert sniff_format(path) == "motive"
    got = read_ground_truth(path, start_ns=10**9)
    keep = np.setdiff1d(np.arange(len(traj)), [5, 6, 100])
    assert len(got) == len(keep)
    np.testing.assert_array_equal(got.t_ns, np.round(traj.t_ns[keep] / 1e3).astype(np.int64)
                                  * 1000 + 10**9)  # 6 decimals of seconds
    np.testing.assert_allclose(got.xyz, traj.xyz[keep], atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(got.quat_xyzw * traj.quat_xyzw[keep], axis=1)),
                               1.0, atol=1e-12)
    assert got.meta["rigid_body"] == "robot"


def test_motive_body_choice_and_y_up(tmp_path: Path, traj: Trajectory) -> None:
    path = tmp_path / "take.csv"
    write_motive(path, traj, second_body=True)
    with pytest.raises(UsageError, match="several rigid bodies .*robot, wand"):
        read_ground_truth(path)
    with pytest.raises(UsageError, match="no rigid body 'cup'"):
        read_ground_truth(path, body="cup")
    zup = read_ground_truth(path, body="robot", y_up=True)
    np.testing.assert_allclose(zup.xyz, traj.xyz[:, [0, 2, 1]] * [1, -1, 1], atol=1e-12)


def test_motive_rejects_euler_export_and_bad_rows(tmp_path: Path, traj: Trajectory) -> None:
    path = tmp_path / "take.csv"
    write_motive(path, traj, rot="XYZ")
    with pytest.raises(FileFormatError, match="Rotation Type is 'XYZ'"):
        read_ground_truth(path)
    write_motive(path, traj)
    lines = path.read_text().splitlines()
    lines[20] = lines[20].rsplit(",", 15)[0]  # a truncated row
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError, match=r"take.csv:21: expected \d+ cells"):
        read_ground_truth(path)


def test_csv_that_is_not_motive(tmp_path: Path) -> None:
    path = tmp_path / "other.csv"
    path.write_text("time,x,y\n0.1,2,3\n")
    with pytest.raises(FileFormatError, match="neither an OptiTrack Motive export"):
        read_ground_truth(path)


def test_kitti_with_times_and_rate(tmp_path: Path, traj: Trajectory) -> None:
    R = Rotation.from_quat(traj.quat_xyzw).as_matrix()
    M = np.concatenate([R, traj.xyz[:, :, None]], axis=2).reshape(-1, 12)
    poses = tmp_path / "00.txt"
    poses.write_text("\n".join(" ".join(f"{v:.12e}" for v in row) for row in M) + "\n")
    times = tmp_path / "times.txt"
    times.write_text("\n".join(f"{t / 1e9:.6e}" for t in traj.t_ns) + "\n")
    got = read_ground_truth(poses, times=times)
    np.testing.assert_allclose(got.xyz, traj.xyz, atol=1e-11)
    np.testing.assert_allclose(got.t_ns, traj.t_ns, atol=1000)
    by_rate = read_ground_truth(poses, rate_hz=120.0)
    assert by_rate.t_ns[120] == 10**9
    with pytest.raises(UsageError, match="--gt-times"):
        read_ground_truth(poses)
    poses.write_text(poses.read_text() + "1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(FileFormatError, match=r"00.txt:241: KITTI rows need 12 numbers .*, got 11"):
        read_ground_truth(poses, rate_hz=10.0, fmt="kitti")


def test_euroc(tmp_path: Path, traj: Trajectory) -> None:
    folder = tmp_path / "MH_01" / "mav0" / "state_groundtruth_estimate0"
    folder.mkdir(parents=True)
    head = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
            "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
            "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
            "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]")
    rows = [head]
    t0 = 1403636579758555392
    for i in range(len(traj)):
        q = traj.quat_xyzw[i]
        vals = [*traj.xyz[i], q[3], q[0], q[1], q[2]] + [0.0] * 9
        rows.append(f"{t0 + int(traj.t_ns[i])}," + ",".join(repr(float(v)) for v in vals))
    (folder / "data.csv").write_text("\n".join(rows) + "\n")
    got = read_ground_truth(tmp_path / "MH_01")
    assert got.t_ns[0] == t0
    np.testing.assert_allclose(got.xyz, traj.xyz, atol=1e-15)
    np.testing.assert_allclose(got.quat_xyzw, traj.quat_xyzw, atol=1e-15)
    (folder / "data.csv").write_text("\n".join(rows[:5] + [rows[5] + ",1.0"]) + "\n")
    with pytest.raises(FileFormatError, match="data.csv:6: expected 17 columns"):
        read_ground_truth(folder / "data.csv")


def _pose(t_ns: int, p: np.ndarray, q: np.ndarray) -> Pose:
    return Pose(header=Header(stamp_ns=int(t_ns), frame_id="mocap"), position=p, quat_xyzw=q)


@pytest.mark.parametrize("fmt", ["mcap", "ros1", "ros2"])
def test_log_topics(tmp_path: Path, traj: Trajectory, fmt: str) -> None:
    path = tmp_path / ("run.bag" if fmt == "ros1" else "run.mcap" if fmt == "mcap" else "run")
    sub = Trajectory(t_ns=traj.t_ns[:30] + 10**9, xyz=traj.xyz[:30], quat_xyzw=traj.quat_xyzw[:30])
    with LogWriter(path, fmt) as w:
        for i in range(len(sub)):
            h = Header(stamp_ns=int(sub.t_ns[i]), frame_id="world")
            w.write("/mocap/robot/pose", _pose(sub.t_ns[i], sub.xyz[i], sub.quat_xyzw[i]))
            w.write("/tf", TFMessage(transforms=(
                Transform(h, "base_link", sub.xyz[i], sub.quat_xyzw[i]),)))
            w.write("/odom", Odometry(h, "base_link", sub.xyz[i] + 1.0, sub.quat_xyzw[i],
                                      np.eye(6) * 0.01, np.zeros(3), np.zeros(3), np.eye(6)))
    got = read_ground_truth(f"{path}:/mocap/robot/pose")
    np.testing.assert_array_equal(got.t_ns, sub.t_ns)
    np.testing.assert_allclose(got.xyz, sub.xyz)
    auto = read_ground_truth(path)  # the ground_truth role, found by name
    np.testing.assert_array_equal(auto.t_ns, sub.t_ns)
    tf = read_ground_truth(path, topic="/tf", child_frame="base_link")
    np.testing.assert_allclose(tf.xyz, sub.xyz)
    odom = read_ground_truth(path, topic="/odom")
    np.testing.assert_allclose(odom.xyz, sub.xyz + 1.0)
    assert odom.cov is not None and odom.cov_frame == "world"
    with pytest.raises(UsageError, match="no topic /nope"):
        read_ground_truth(path, topic="/nope")


def _write_tum_text(path: Path, rows: list[str]) -> Path:
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize(("rows", "match"), [
    ([], "empty file"),
    (["1.0 0 0 0 0 0 0 1"], "1 pose, need at least 2"),
    (["2.0 0 0 0 0 0 0 1", "1.0 0 0 0 0 0 0 1"], "out of order"),
    (["1.0 0 0 0 0 0 0 1", "2.0 nan 0 0 0 0 0 1"], "non-finite|NaN|nan"),
    (["1.0 0 0 0 0 0 0 1", "2.0 0 0 0 0 0 1"], "columns"),
])
def test_bad_tum_ground_truth(tmp_path: Path, rows: list[str], match: str) -> None:
    with pytest.raises((DataError, FileFormatError), match=match):
        read_ground_truth(_write_tum_text(tmp_path / "gt.txt", rows))


def test_tum_round_trip(tmp_path: Path, traj: Trajectory) -> None:
    write_tum(tmp_path / "gt.tum", traj)
    got = read_ground_truth(tmp_path / "gt.tum")
    np.testing.assert_array_equal(got.t_ns, traj.t_ns)


@pytest.mark.parametrize("bad", ["inf", "nan", "1e30"])
def test_kitti_times_that_are_no_stamps_name_the_line(tmp_path, bad) -> None:
    from formats.errors import FileFormatError
    from formats.groundtruth import read_kitti

    poses = tmp_path / "poses.txt"
    poses.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 3)
    times = tmp_path / "times.txt"
    times.write_text(f"0.0\n0.1\n{bad}\n")
    with pytest.raises(FileFormatError, match=r"times\.txt:3: stamp"):
        read_kitti(poses, times=times)
