"""Messages that hold a pose: the one definition every layer uses.

==================================== ===================== =========== ============
message type                         record                child frame covariance
==================================== ===================== =========== ============
geometry_msgs/msg/PoseStamped        :class:`Pose`         ``""``      none
geometry_msgs/msg/PoseWithCov...     :class:`PoseWith...`  ``""``      ``cov``
geometry_msgs/msg/TransformStamped   :class:`Transform`    child       none
nav_msgs/msg/Odometry                :class:`Odometry`     child       ``pose_cov``
nav_msgs/msg/Path                    :class:`Path`         ``""``      none
tf2_msgs/msg/TFMessage               :class:`TFMessage`    child       none
==================================== ===================== =========== ============

A Path holds one pose per entry, each with its own header; an entry stamped 0 (or with
an empty frame) takes the Path header's stamp (frame). A TFMessage holds one pose per
transform. Covariances are ``(6, 6)`` in ROS order x y z rx ry rz, in the parent frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formats import records as r
from formats.errors import DataError, UsageError

POSE_RECORDS: dict[type, str] = {
    r.Pose: "geometry_msgs/msg/PoseStamped",
    r.PoseWithCovariance: "geometry_msgs/msg/PoseWithCovarianceStamped",
    r.Transform: "geometry_msgs/msg/TransformStamped",
    r.Odometry: "nav_msgs/msg/Odometry",
    r.Path: "nav_msgs/msg/Path",
    r.TFMessage: "tf2_msgs/msg/TFMessage",
}
"""Record type -> the ROS 2 style message type it is decoded from."""

POSE_MSGTYPES: tuple[str, ...] = tuple(POSE_RECORDS.values())
"""ROS 2 style names of the message types that hold a pose."""

_NEEDED = ("PoseStamped, PoseWithCovarianceStamped, TransformStamped, Odometry, Path "
           "or TFMessage")


@dataclass(frozen=True, slots=True)
class StampedPose:
    """One pose held by a message: ``T_parent_child`` at ``stamp_ns``.

    ``child`` is ``""`` for message types without a child frame (PoseStamped, Path).
    ``cov`` is ``(6, 6)`` (ROS order x y z rx ry rz, parent frame) or ``None`` when the
    message type carries none.
    """

    stamp_ns: int
    parent: str
    child: str
    xyz: np.ndarray  # (3,)
    quat_xyzw: np.ndarray  # (4,)
    cov: np.ndarray | None = None  # (6, 6)


def _vec(a: np.ndarray, n: int) -> np.ndarray:
    return np.array(a, dtype=np.float64).reshape(n)


def _stamped(stamp_ns: int, parent: str, child: str, xyz: np.ndarray, quat: np.ndarray,
             cov: np.ndarray | None = None) -> StampedPose:
    return StampedPose(int(stamp_ns), parent, child, _vec(xyz, 3), _vec(quat, 4),
                       None if cov is None else np.array(cov, dtype=np.float64).reshape(6, 6))


def _no_pose(record: object) -> UsageError:
    return UsageError(f"{type(record).__name__} messages hold no pose (need {_NEEDED})")


def holds_pose(record: object) -> bool:
    """Whether ``record`` is of a message type that holds poses (see the module table).

    Decided by type: an empty Path or TFMessage is a pose message holding no pose.
    """
    return type(record) in POSE_RECORDS


def poses_of(record: object) -> list[StampedPose]:
    """Every pose a decoded record holds, in message order.

    Raises:
        UsageError: the record's type holds no pose (the message names the type).
    """
    match record:
        case r.Pose():
            return [_stamped(record.header.stamp_ns, record.header.frame_id, "",
                             record.position, record.quat_xyzw)]
        case r.PoseWithCovariance():
            return [_stamped(record.header.stamp_ns, record.header.frame_id, "",
                             record.position, record.quat_xyzw, record.cov)]
        case r.Transform():
            return [_stamped(record.header.stamp_ns, record.header.frame_id,
                             record.child_frame_id, record.translation, record.quat_xyzw)]
        case r.Odometry():
            return [_stamped(record.header.stamp_ns, record.header.frame_id,
                             record.child_frame_id, record.position, record.quat_xyzw,
                             record.pose_cov)]
        case r.TFMessage():
            return [pose for tf in record.transforms for pose in poses_of(tf)]
        case r.Path():
            h = record.header
            return [_stamped(p.header.stamp_ns or h.stamp_ns, p.header.frame_id or h.frame_id,
                             "", p.position, p.quat_xyzw) for p in record.poses]
    raise _no_pose(record)


def quat_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of a quaternion ``(4,)`` xyzw, normalised first.

    Raises:
        DataError: the quaternion is zero or not finite.
    """
    q = np.asarray(quat_xyzw, dtype=np.float64).reshape(4)
    n = float(np.linalg.norm(q))
    if not np.isfinite(n) or n == 0.0:
        raise DataError(f"quaternion must be finite and non-zero, got {q.tolist()}")
    x, y, z, w = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_of(pose: StampedPose) -> np.ndarray:
    """``(4, 4)`` homogeneous ``T_parent_child`` of one pose."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(pose.quat_xyzw)
    T[:3, 3] = pose.xyz
    return T


def pose_matrix(record: object) -> np.ndarray:
    """``(4, 4)`` pose of a record holding one pose, or the last pose of a Path.

    One pose: PoseStamped, PoseWithCovarianceStamped, TransformStamped, Odometry.

    Raises:
        UsageError: a TFMessage (take one of its transforms), an empty Path, or a record
            that holds no pose.
        DataError: a zero or non-finite quaternion.
    """
    if isinstance(record, r.TFMessage):
        raise UsageError(f"TFMessage holds {len(record.transforms)} transforms, not one pose; "
                         "take the matrix of one of its transforms")
    poses = poses_of(record)
    if not poses:
        raise UsageError(f"{type(record).__name__} holds no poses (empty)")
    return matrix_of(poses[-1])
