"""``pipelines.common.frames``: static and dynamic TF edges, interpolated lookups, bad input.

References are built with scipy (``Rotation``, ``Slerp``) and ``np.interp``, independent of
``pipelines.lie``.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from formats import records as r
from formats.errors import DataError
from pipelines.common.frames import STATIC_UNTIL_NS, FrameTree

T0_NS = 1_700_000_000_000_000_000  # a realistic epoch stamp: floats of it would lose 256 ns


def _matrix(rot: Rotation, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rot.as_matrix()
    T[:3, 3] = t
    return T


def _random_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, translation, quat_xyzw) from scipy."""
    rot, t = Rotation.random(random_state=rng), rng.normal(size=3)
    return _matrix(rot, t), t, rot.as_quat()


def _tf(parent: str, child: str, t, q, stamp: int = 5) -> r.Transform:
    return r.Transform(r.Header(stamp, parent), child, np.asarray(t, float), np.asarray(q, float))


def _msg(*transforms: r.Transform) -> r.TFMessage:
    return r.TFMessage(tuple(transforms))


def _rotz(deg: float) -> Rotation:
    return Rotation.from_euler("z", deg, degrees=True)


# --- static tree (the StaticTransforms behaviours) ---------------------------------------------


@pytest.fixture
def tree() -> tuple[FrameTree, dict[str, np.ndarray]]:
    """base_link -> mount -> camera -> optical (3 levels) plus a sibling base_link -> laser.

    Added in two messages, children before parents, to show the order does not matter.
    """
    rng = np.random.default_rng(11)
    edges = [("camera", "optical"), ("mount", "camera"), ("base_link", "mount"),
             ("base_link", "laser")]
    T: dict[str, np.ndarray] = {}
    msgs = []
    for parent, child in edges:
        T[child], t, q = _random_pose(rng)
        msgs.append(_tf(parent, child, t, q))
    tf = FrameTree()
    assert tf.empty
    assert tf.add(_msg(*msgs[:2])) == 2
    assert tf.add(_msg(*msgs[2:]), static=True) == 2
    assert not tf.empty
    return tf, T


def test_lookup_down_a_three_level_chain(tree) -> None:
    tf, T = tree
    expected = T["mount"] @ T["camera"] @ T["optical"]  # T_base_optical
    np.testing.assert_allclose(tf.lookup("base_link", "optical"), expected, atol=1e-12)
    np.testing.assert_allclose(tf.lookup("mount", "optical"), T["camera"] @ T["optical"],
                               atol=1e-12)
    np.testing.assert_allclose(tf.lookup("camera", "optical"), T["optical"], atol=1e-12)
    # a static chain is timeless
    np.testing.assert_allclose(tf.lookup("base_link", "optical", 123), expected, atol=1e-12)


def test_lookup_up_the_chain_is_the_inverse(tree) -> None:
    tf, T = tree
    T_base_optical = T["mount"] @ T["camera"] @ T["optical"]
    np.testing.assert_allclose(tf.lookup("optical", "base_link"), np.linalg.inv(T_base_optical),
                               atol=1e-12)
    np.testing.assert_allclose(tf.lookup("optical", "mount"),
                               np.linalg.inv(T["camera"] @ T["optical"]), atol=1e-12)


def test_lookup_across_branches_and_identity(tree) -> None:
    tf, T = tree
    T_base_optical = T["mount"] @ T["camera"] @ T["optical"]
    expected = np.linalg.inv(T["laser"]) @ T_base_optical  # T_laser_optical
    np.testing.assert_allclose(tf.lookup("laser", "optical"), expected, atol=1e-12)
    np.testing.assert_allclose(tf.lookup("optical", "optical"), np.eye(4), atol=0)
    np.testing.assert_allclose(tf.lookup("base_link", "base_link"), np.eye(4), atol=0)


def test_lookup_of_unconnected_frames_is_none(tree) -> None:
    tf, _ = tree
    assert tf.lookup("base_link", "gps") is None
    assert tf.lookup("world", "optical") is None
    tf.add(_msg(_tf("map", "world", [1, 2, 3], [0, 0, 0, 1])))  # a second, separate tree
    assert tf.lookup("world", "optical") is None
    assert tf.available_until("world", "optical") is None
    assert FrameTree().lookup("a", "b") is None


def test_a_republished_transform_replaces_the_old_one(tree) -> None:
    tf, T = tree
    T_new, t, q = _random_pose(np.random.default_rng(3))
    tf.add(_msg(_tf("camera", "optical", t, q)))
    np.testing.assert_allclose(tf.lookup("camera", "optical"), T_new, atol=1e-12)
    np.testing.assert_allclose(tf.lookup("base_link", "optical"),
                               T["mount"] @ T["camera"] @ T_new, atol=1e-12)


def test_frames_and_static_availability(tree) -> None:
    tf, _ = tree
    assert tf.frames() == {"base_link", "mount", "camera", "optical", "laser"}
    assert tf.available_until("laser", "optical") == STATIC_UNTIL_NS
    assert tf.available_until("gps", "optical") is None


# --- dynamic edges -----------------------------------------------------------------------------


def _walk(rng: np.random.Generator, n: int) -> tuple[np.ndarray, Rotation, np.ndarray]:
    """``n`` irregular stamps (10-100 ms apart) with a rotation random walk and translations."""
    gaps = rng.integers(10_000_000, 100_000_000, n)
    stamps = T0_NS + rng.integers(0, 50_000_000) + np.cumsum(gaps)
    steps = Rotation.from_rotvec(rng.normal(scale=0.4, size=(n, 3)))
    rots = [Rotation.random(random_state=rng)]
    for k in range(1, n):
        rots.append(rots[-1] * steps[k])
    return stamps, Rotation.concatenate(rots), rng.normal(size=(n, 3))


@pytest.fixture
def robot() -> tuple[FrameTree, dict]:
    """odom -> base_link (dynamic), base_link -> head (dynamic), head -> laser (static).

    The two dynamic edges have their own stamps; messages are fed in overall time order.
    """
    rng = np.random.default_rng(7)
    edges = {"base_link": ("odom", *_walk(rng, 60)), "head": ("base_link", *_walk(rng, 45))}
    tf = FrameTree()
    T_hl, t, q = _random_pose(rng)
    tf.add(_msg(_tf("head", "laser", t, q)))
    feed = sorted((int(s), child, k) for child, e in edges.items() for k, s in enumerate(e[1]))
    for stamp, child, k in feed:
        parent, _, rots, xyz = edges[child]
        assert tf.add(_msg(_tf(parent, child, xyz[k], rots[k].as_quat(), stamp)), static=False) == 1
    return tf, {"edges": edges, "T_hl": T_hl}


def _reference(edge: tuple, t_ns: int) -> np.ndarray:
    """``T_parent_child(t)`` with scipy's Slerp and np.interp (times relative to the first)."""
    _, stamps, rots, xyz = edge
    rel, x = (stamps - stamps[0]).astype(float), float(t_ns - stamps[0])
    rot = Slerp(rel, rots)([x])[0]
    return _matrix(rot, np.array([np.interp(x, rel, xyz[:, k]) for k in range(3)]))


def test_interpolation_along_a_mixed_chain_matches_scipy(robot) -> None:
    tf, ref = robot
    e_b, e_h = ref["edges"]["base_link"], ref["edges"]["head"]
    lo, hi = max(e_b[1][0], e_h[1][0]), min(e_b[1][-1], e_h[1][-1])
    times = np.random.default_rng(1).integers(lo, hi, 50)
    assert not set(times.tolist()) & (set(e_b[1].tolist()) | set(e_h[1].tolist()))  # all between
    for t in times.tolist():
        expected = _reference(e_b, t) @ _reference(e_h, t) @ ref["T_hl"]  # T_odom_laser
        np.testing.assert_allclose(tf.lookup("odom", "laser", t), expected, atol=1e-12, rtol=0)
        np.testing.assert_allclose(tf.lookup("laser", "odom", t), np.linalg.inv(expected),
                                   atol=1e-12, rtol=0)
        np.testing.assert_allclose(tf.lookup("base_link", "laser", t),
                                   _reference(e_h, t) @ ref["T_hl"], atol=1e-12, rtol=0)


def test_exact_stamp_latest_and_outside_the_stamps(robot) -> None:
    tf, ref = robot
    _, stamps, rots, xyz = ref["edges"]["base_link"]
    for k in (0, 17, len(stamps) - 1):
        np.testing.assert_allclose(tf.lookup("odom", "base_link", int(stamps[k])),
                                   _matrix(rots[k], xyz[k]), atol=1e-12, rtol=0)
    np.testing.assert_allclose(tf.lookup("odom", "base_link"), _matrix(rots[-1], xyz[-1]),
                               atol=1e-12, rtol=0)  # None = newest sample
    assert tf.lookup("odom", "base_link", int(stamps[0]) - 1) is None
    assert tf.lookup("odom", "base_link", int(stamps[-1]) + 1) is None
    # only the chain's edges count: head -> laser is static, so any time works
    np.testing.assert_allclose(tf.lookup("head", "laser", 0), ref["T_hl"], atol=1e-12)
    # and the chain odom <- laser fails once either dynamic edge is out of its stamps
    assert tf.lookup("odom", "laser", int(ref["edges"]["head"][1][-1]) + 1) is None


def test_available_until_is_the_oldest_newest_stamp(robot) -> None:
    tf, ref = robot
    newest_b, newest_h = (int(ref["edges"][c][1][-1]) for c in ("base_link", "head"))
    assert newest_b != newest_h
    assert tf.available_until("odom", "laser") == min(newest_b, newest_h)
    assert tf.available_until("laser", "odom") == min(newest_b, newest_h)
    assert tf.available_until("odom", "base_link") == newest_b
    assert tf.available_until("head", "laser") == STATIC_UNTIL_NS
    until = tf.available_until("odom", "laser")
    assert tf.lookup("odom", "laser", until) is not None
    assert tf.lookup("odom", "laser", until + 1) is None


def test_describe_says_why(robot) -> None:
    tf, ref = robot
    msg = tf.describe("odom", "gps")
    assert "'gps'" in msg and "unknown" in msg and "base_link" in msg and "laser" in msg
    assert "'odom'" not in msg.split(":", 1)[1].split("known frames")[0]  # odom is known
    tf.add(_msg(_tf("map", "world", [0, 0, 0], [0, 0, 0, 1])))
    assert "disconnected" in tf.describe("world", "laser")
    _, stamps, _, _ = ref["edges"]["head"]
    late = int(stamps[-1]) + 2_000_000_000
    msg = tf.describe("odom", "laser", late)
    assert "'base_link' -> 'head'" in msg and str(int(stamps[-1])) in msg and "after" in msg
    assert "can be looked up" in tf.describe("odom", "laser", int(stamps[3]))


def test_duplicate_stamps_keep_the_first() -> None:
    tf = FrameTree()
    assert tf.add(_msg(_tf("odom", "base", [1, 0, 0], [0, 0, 0, 1], 100)), static=False) == 1
    assert tf.add(_msg(_tf("odom", "base", [5, 5, 5], _rotz(90).as_quat(), 100)), static=False) == 0
    np.testing.assert_allclose(tf.lookup("odom", "base", 100), _matrix(_rotz(0), [1, 0, 0]),
                               atol=1e-15)
    assert tf.stamps("base").tolist() == [100]


def test_out_of_order_stamps_are_inserted_in_order() -> None:
    tf = FrameTree()
    s = 1_000_000_000
    for k in (0, 2, 1, 4, 3):
        tf.add(_msg(_tf("odom", "base", [k, 0, 0], _rotz(10 * k).as_quat(), T0_NS + k * s)),
               static=False)
    assert tf.stamps("base").tolist() == [T0_NS + k * s for k in range(5)]
    for k in range(4):  # midpoints interpolate between the right neighbours
        np.testing.assert_allclose(tf.lookup("odom", "base", T0_NS + k * s + s // 2),
                                   _matrix(_rotz(10 * k + 5), [k + 0.5, 0, 0]), atol=1e-12)


def test_pruning_bounds_memory_and_keeps_the_window() -> None:
    tf, dt = FrameTree(cache_s=30.0), 100_000_000  # 10 000 samples at 10 Hz over 1000 s
    for k in range(10_000):
        tf.add(_msg(_tf("odom", "base", [0.1 * k, 0, 0], _rotz(0.5 * k).as_quat(), T0_NS + k * dt)),
               static=False)
        if k % 997 == 0:
            assert len(tf.stamps("base")) <= 302
    stamps = tf.stamps("base")
    assert 300 <= len(stamps) <= 302
    assert stamps[-1] == T0_NS + 9_999 * dt and stamps[-1] - stamps[0] <= 30_100_000_000
    t = int(stamps[-1]) - 30_000_000_000 + dt // 2  # just inside the window: interpolates
    k = (t - T0_NS) / dt
    np.testing.assert_allclose(tf.lookup("odom", "base", t),
                               _matrix(_rotz(0.5 * k), [0.1 * k, 0, 0]), atol=1e-9)
    assert tf.lookup("odom", "base", int(stamps[-1]) - 100_000_000_000) is None  # pruned
    # a late stamp older than the window is dropped, one inside it is kept
    assert tf.add(_msg(_tf("odom", "base", [0, 0, 0], [0, 0, 0, 1], T0_NS + 5 * dt)),
                  static=False) == 0
    assert tf.add(_msg(_tf("odom", "base", [0, 0, 0], [0, 0, 0, 1], int(stamps[-1]) - 1)),
                  static=False) == 1


@pytest.mark.parametrize("q1", [-_rotz(40).as_quat(), _rotz(40).as_quat()], ids=["-q", "q"])
def test_slerp_takes_the_short_way_whatever_the_quaternion_sign(q1) -> None:
    tf = FrameTree()
    tf.add(_msg(_tf("odom", "base", [0, 0, 0], [0, 0, 0, 1], 0),
                _tf("odom", "base", [0, 0, 0], q1, 1000)), static=False)
    np.testing.assert_allclose(tf.lookup("odom", "base", 500)[:3, :3], _rotz(20).as_matrix(),
                               atol=1e-12)


def test_slerp_across_180_degrees() -> None:
    tf = FrameTree()  # 170° -> -170° is 20° the short way, through 180°, not 340° through 0°
    tf.add(_msg(_tf("odom", "base", [0, 0, 0], _rotz(170).as_quat(), 0),
                _tf("odom", "base", [0, 0, 0], _rotz(-170).as_quat(), 1000)), static=False)
    np.testing.assert_allclose(tf.lookup("odom", "base", 500)[:3, :3], _rotz(180).as_matrix(),
                               atol=1e-12)
    np.testing.assert_allclose(tf.lookup("odom", "base", 250)[:3, :3], _rotz(175).as_matrix(),
                               atol=1e-12)


# --- validation --------------------------------------------------------------------------------


def test_four_decimal_quaternions_are_normalised() -> None:
    rng = np.random.default_rng(5)
    tf = FrameTree()
    for k in range(20):
        q = np.round(Rotation.random(random_state=rng).as_quat(), 4)
        tf.add(_msg(_tf("base", f"s{k}", [0, 0, 0], q)))
        R = tf.lookup("base", f"s{k}")[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12, rtol=0)
        np.testing.assert_allclose(R, Rotation.from_quat(q).as_matrix(), atol=1e-12, rtol=0)
    off = np.array([0.0, 0.0, 0.0, 1.0009])  # norm within 1e-3: accepted
    tf.add(_msg(_tf("base", "off", [0, 0, 0], off)))
    np.testing.assert_allclose(tf.lookup("base", "off"), np.eye(4), atol=1e-12)


BAD = {
    "nan translation": (_tf("base", "cam", [0, np.nan, 0], [0, 0, 0, 1]), "cam", "nan"),
    "inf quaternion": (_tf("base", "cam", [0, 0, 0], [0, np.inf, 0, 1]), "cam", "inf"),
    "nan quaternion": (_tf("base", "cam", [0, 0, 0], [np.nan, 0, 0, 1]), "cam", "nan"),
    "zero quaternion": (_tf("base", "cam", [0, 0, 0], [0, 0, 0, 0]), "cam", "norm 0"),
    "norm 1.01": (_tf("base", "cam", [0, 0, 0], [0, 0, 0, 1.01]), "cam", "1.01"),
    "empty child": (_tf("base", "", [0, 0, 0], [0, 0, 0, 1]), "base", "empty child"),
    "empty parent": (_tf("", "cam", [0, 0, 0], [0, 0, 0, 1]), "cam", "empty parent"),
    "self parent": (_tf("cam", "cam", [0, 0, 0], [0, 0, 0, 1]), "cam", "own parent"),
    "loop": (_tf("laser", "odom", [0, 0, 0], [0, 0, 0, 1]), "loop", "'odom' -> 'laser'"),
}


def _state(tf: FrameTree) -> tuple:
    return (tf.frames(), tf.stamps("base_link").tolist(), tf.lookup("odom", "laser").tolist())


@pytest.mark.parametrize("static", [True, False], ids=["static", "dynamic"])
@pytest.mark.parametrize("case", list(BAD))
def test_bad_transforms_raise_and_change_nothing(robot, case: str, static: bool) -> None:
    tf, _ = robot
    bad, child, value = BAD[case]
    before = _state(tf)
    good = _tf("laser", "newframe", [1, 2, 3], [0, 0, 0, 1], T0_NS + 10**12)
    latest = _tf("odom", "base_link", [9, 9, 9], [0, 0, 0, 1], T0_NS + 10**12)
    with pytest.raises(DataError, match=f"(?i){child}.*{value}"):
        tf.add(_msg(good, latest, bad) if not static else _msg(good, bad), static=static)
    assert _state(tf) == before


def test_re_parenting_a_dynamic_child_raises(robot) -> None:
    tf, _ = robot
    before = _state(tf)
    with pytest.raises(DataError, match="'base_link'.*'odom'.*'map'"):
        tf.add(_msg(_tf("odom", "base_link", [0, 0, 0], [0, 0, 0, 1], T0_NS + 10**12),
                    _tf("map", "base_link", [0, 0, 0], [0, 0, 0, 1], T0_NS + 10**12)),
               static=False)
    with pytest.raises(DataError, match="'base_link'.*'odom'.*'map'"):
        tf.add(_msg(_tf("map", "base_link", [0, 0, 0], [0, 0, 0, 1], T0_NS + 10**12)),
               static=False)
    assert _state(tf) == before


def test_a_child_cannot_be_both_static_and_dynamic(robot) -> None:
    tf, _ = robot
    before = _state(tf)
    with pytest.raises(DataError, match="'laser'.*static.*dynamic"):
        tf.add(_msg(_tf("head", "laser", [0, 0, 0], [0, 0, 0, 1], T0_NS)), static=False)
    with pytest.raises(DataError, match="'head'.*static.*dynamic"):
        tf.add(_msg(_tf("base_link", "head", [0, 0, 0], [0, 0, 0, 1])), static=True)
    assert _state(tf) == before


def test_cache_must_be_positive() -> None:
    with pytest.raises(ValueError, match="cache_s"):
        FrameTree(cache_s=0.0)


def test_a_leading_slash_is_dropped_as_tf2_does() -> None:
    """ROS 1 logs write ``/base_link``, ``/openni_depth_optical_frame``: stored and looked up
    without the slash, so either spelling finds the transform."""
    q = Rotation.from_euler("z", 0.3).as_quat()
    tree = FrameTree()
    tree.add(_msg(_tf("/base_link", "/openni_depth_optical_frame", [0.1, 0.0, 0.3], q)), static=True)
    assert tree.frames() == {"base_link", "openni_depth_optical_frame"}
    T = tree.lookup("base_link", "/openni_depth_optical_frame")
    assert T is not None
    np.testing.assert_allclose(T, tree.lookup("/base_link", "openni_depth_optical_frame"))
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.0, 0.3])
    assert tree.available_until("base_link", "/openni_depth_optical_frame") is not None
    assert "unknown frame 'camera'" in tree.describe("/base_link", "/camera")
