"""Topic roles: which topic of a log feeds which input of scanloc.

A role accepts some message types; when several topics qualify, one tie-break
rule picks a single preferred topic, otherwise the role is ambiguous and the
error lists the candidates (``--topic ROLE=/name`` settles it).

=============== ======================================== ==================================
role            accepts                                  tie-break among several candidates
=============== ======================================== ==================================
depth_points    PointCloud2                              name contains ``depth``
depth_image     Image with encoding 16UC1 / 32FC1        name contains ``depth``
                (peek); CompressedImage of the
                compressedDepth transport (its format,
                or named ``…/compressedDepth``)
camera_info     CameraInfo of the depth camera: not in   same namespace as depth_image,
                the image's namespace nor named only     then name contains ``depth``
                ``color`` / ``rgb``; without a
                depth_image, only if named ``depth``
image           Image (colour/mono encoding, peek),      name contains ``color`` / ``rgb``
                CompressedImage not of compressedDepth
image_info      CameraInfo of the image camera: not in   same namespace as image,
                depth_image's namespace nor named only   then name contains ``color`` /
                ``depth``; without an image, only if     ``rgb``
                named ``color`` / ``rgb``
odom            Odometry not named like ground truth     name contains ``odom``
twist           TwistStamped                             name contains ``vel`` / ``twist``
imu             Imu                                      name contains ``imu``
gps             NavSatFix                                name contains ``gps`` / ``fix``
gnss_raw        scanloc_msgs/GnssEpoch (raw pseudo-      name contains ``gnss`` / ``gps`` /
                ranges, ``formats.custom_msgs``)         ``raw``
scan            LaserScan                                name contains ``scan``
wheel_encoders  JointState whose topic or joint names    name contains ``wheel``
                mention ``wheel`` (peek)
head_joints     JointState that is not wheel_encoders    name contains ``head`` / ``sensor``
ground_truth    PoseStamped, PoseWithCovarianceStamped,  named like ground truth
                TransformStamped; Odometry / Path only
                if named like ground truth
tf              TFMessage not named ``*tf_static``       name is ``/tf``
tf_static       TFMessage named ``*tf_static``           name is ``/tf_static``
=============== ======================================== ==================================

Before the name tie-break, a candidate ``<stream>/<transport>`` (``compressed``,
``compressedDepth``, ``theora``, ``zstd``) gives way to ``<stream>`` itself when that is a
candidate too: one camera recorded raw and compressed is the raw stream.

A camera's namespace is its topic minus the last component (``/camera/color/image_raw``
-> ``/camera/color``; a compressed transport suffix is dropped first, so
``/camera/image_raw/compressed`` -> ``/camera``). The CameraInfo in a camera's
namespace is that camera's; the other camera's CameraInfo is never taken, even when it
is the only one. ``camera_info`` and ``image_info`` follow ``depth_image`` and
``image``, which :func:`assign_all` assigns first (also when they are not requested).

"Named like ground truth": a path component or word ``mocap``, ``ground_truth``,
``groundtruth``, ``gt``, ``vicon``, ``optitrack``.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from formats import records as r
from formats.errors import TopicError
from formats.poses import POSE_MSGTYPES

PC2 = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
ODOM = "nav_msgs/msg/Odometry"
JOINTS = "sensor_msgs/msg/JointState"
TF = "tf2_msgs/msg/TFMessage"
PATH = "nav_msgs/msg/Path"
GT_NAMED_ONLY = (ODOM, PATH)  # ground truth only when named like it; TF has its own roles
GROUND_TRUTH_TYPES = tuple(mt for mt in POSE_MSGTYPES if mt != TF)
INFO_ROLES = {"camera_info": ("depth_image", "image"), "image_info": ("image", "depth_image")}
"""Info role -> (the image role it belongs to, the other camera's image role)."""
_TRANSPORTS = ("compressed", "compresseddepth", "theora", "zstd")

_GT = re.compile(r"(^|[/_\-])(mocap|ground_?truth|gt|vicon|optitrack)($|[/_\-])")


class _Log(Protocol):
    path: Any

    @property
    def topics(self) -> Sequence[Any]: ...

    def peek(self, topic: str) -> Any | None: ...


def gt_named(topic: str) -> bool:
    return bool(_GT.search(topic.lower()))


def _has(*words: str) -> Callable[[str], bool]:
    return lambda topic: any(w in topic.lower() for w in words)


@dataclass(frozen=True)
class Role:
    """How a role picks its topic."""

    name: str
    msgtypes: tuple[str, ...]
    prefer: Callable[[str], bool]
    accept: Callable[[_Log, str, str], bool] = lambda log, topic, msgtype: True


def _is_depth(log: _Log, topic: str, msgtype: str) -> bool:
    rec = log.peek(topic)
    if isinstance(rec, r.DepthImage):  # also a compressedDepth CompressedImage, decoded
        return True
    if msgtype == COMPRESSED:  # undecodable first message: by the transport's topic name
        return rec is None and topic.lower().endswith("/compresseddepth")
    return rec is None and "depth" in topic.lower()


def _is_wheel(log: _Log, topic: str, msgtype: str) -> bool:
    if "wheel" in topic.lower():
        return True
    rec = log.peek(topic)
    return isinstance(rec, r.JointState) and any("wheel" in n.lower() for n in rec.name)


ROLES: dict[str, Role] = {role.name: role for role in (
    Role("depth_points", (PC2,), _has("depth")),
    Role("depth_image", (IMAGE, COMPRESSED), _has("depth"), _is_depth),
    Role("camera_info", (INFO,), _has("depth")),
    Role("image", (IMAGE, COMPRESSED), _has("color", "rgb"),
         lambda log, t, mt: not _is_depth(log, t, mt)),
    Role("image_info", (INFO,), _has("color", "rgb")),
    Role("odom", (ODOM,), _has("odom"), lambda log, t, mt: not gt_named(t)),
    Role("twist", ("geometry_msgs/msg/TwistStamped",), _has("vel", "twist")),
    Role("imu", ("sensor_msgs/msg/Imu",), _has("imu")),
    Role("gps", ("sensor_msgs/msg/NavSatFix",), _has("gps", "fix")),
    Role("gnss_raw", ("scanloc_msgs/msg/GnssEpoch",), _has("gnss", "gps", "raw")),
    Role("scan", ("sensor_msgs/msg/LaserScan",), _has("scan")),
    Role("wheel_encoders", (JOINTS,), _has("wheel"), _is_wheel),
    Role("head_joints", (JOINTS,), _has("head", "sensor"),
         lambda log, t, mt: not _is_wheel(log, t, mt)),
    Role("ground_truth", GROUND_TRUTH_TYPES, gt_named,
         lambda log, t, mt: mt not in GT_NAMED_ONLY or gt_named(t)),
    Role("tf", (TF,), lambda t: t == "/tf", lambda log, t, mt: not t.endswith("tf_static")),
    Role("tf_static", (TF,), lambda t: t == "/tf_static",
         lambda log, t, mt: t.endswith("tf_static")),
)}


@dataclass(frozen=True)
class Assignment:
    """Outcome for one role: ``topic`` (or ``None``), all candidates, and a note."""

    role: str
    topic: str | None
    candidates: tuple[str, ...]
    note: str = ""


def _transport_stream(topic: str) -> str | None:
    """``<stream>`` of a ``<stream>/<transport>`` topic (``…/image_raw/compressed``), else None."""
    head, _, last = topic.rpartition("/")
    return head if head and last.lower() in _TRANSPORTS else None


def _without_transports(cands: tuple[str, ...]) -> tuple[str, ...]:
    """``cands`` less every ``<stream>/<transport>`` whose ``<stream>`` is a candidate too: a
    recorder that kept ``image_raw`` and ``image_raw/compressed`` holds one camera, and the
    raw stream is lossless and needs no decompression."""
    present = set(cands)
    return tuple(t for t in cands if _transport_stream(t) not in present)


def _namespace(topic: str) -> str:
    return topic.rsplit("/", 1)[0]


def camera_namespace(topic: str) -> str:
    """Namespace of an image topic: without a transport suffix, then its last component."""
    return _namespace(_transport_stream(topic) or topic)


_CAMERA_WORDS = {"depth_image": ("depth",), "image": ("color", "rgb")}


def _assign_info(role: Role, cands: tuple[str, ...], chosen: Mapping[str, str]) -> Assignment:
    """``camera_info`` / ``image_info``: the CameraInfo of one camera (see the module table)."""
    mine_role, other_role = INFO_ROLES[role.name]
    mine, other = chosen.get(mine_role), chosen.get(other_role)
    mine_ns = camera_namespace(mine) if mine else None
    other_ns = camera_namespace(other) if other else None
    mine_named, other_named = _has(*_CAMERA_WORDS[mine_role]), _has(*_CAMERA_WORDS[other_role])

    def others(t: str) -> bool:  # the other camera's info
        ns = _namespace(t)
        if ns == mine_ns:
            return False
        return ns == other_ns or (other_named(t) and not mine_named(t))

    own = tuple(t for t in cands if not others(t) and (mine is not None or mine_named(t)))
    if not own:
        if not cands:
            return Assignment(role.name, None, (), f"no topic of type {INFO}")
        why = (f"no {mine_role} topic and none named {' / '.join(_CAMERA_WORDS[mine_role])}"
               if mine is None else f"all belong to {other_role} {other}" if other
               else f"all named {' / '.join(_CAMERA_WORDS[other_role])}")
        return Assignment(role.name, None, (), f"no CameraInfo of the {mine_role} camera: "
                          f"{why} (CameraInfo topics: {', '.join(cands)})")
    same = [t for t in own if _namespace(t) == mine_ns]
    if len(same) == 1:
        note = f"same namespace as {mine_role} {mine}" if len(cands) > 1 else ""
        return Assignment(role.name, same[0], own, note)
    if len(own) == 1:
        note = f"the only CameraInfo not of the {other_role} camera" if len(cands) > 1 else ""
        return Assignment(role.name, own[0], own, note)
    preferred = [t for t in own if role.prefer(t)]
    if len(preferred) == 1:
        return Assignment(role.name, preferred[0], own,
                          f"picked among {len(own)} candidates by name")
    return Assignment(role.name, None, own,
                      f"ambiguous: {', '.join(own)}; choose with --topic {role.name}=/name")


def assign(log: _Log, role_name: str, overrides: Mapping[str, str],
           chosen: Mapping[str, str] | None = None) -> Assignment:
    """Find the topic of one role without raising (``info`` shows the notes).

    ``chosen`` holds roles already assigned: ``camera_info`` and ``image_info`` pick the
    CameraInfo of ``depth_image`` and ``image`` (without them, only by name).
    """
    role = ROLES.get(role_name)
    if role is None:
        return Assignment(role_name, None, (), f"unknown role (known: {', '.join(ROLES)})")
    types = {t.name: t.msgtype for t in log.topics}
    if role_name in overrides:
        topic = overrides[role_name]
        if topic not in types:
            return Assignment(role_name, None, (topic,), f"--topic {role_name}={topic}: "
                              f"no such topic (log has {', '.join(sorted(types)) or 'none'})")
        if types[topic] not in role.msgtypes:
            return Assignment(role_name, None, (topic,), f"--topic {role_name}={topic}: type "
                              f"{types[topic]}, expected {' or '.join(role.msgtypes)}")
        return Assignment(role_name, topic, (topic,), "set by --topic")
    cands = tuple(t for t, mt in sorted(types.items())
                  if mt in role.msgtypes and role.accept(log, t, mt))
    if role_name in INFO_ROLES:
        return _assign_info(role, cands, chosen or {})
    if len(cands) <= 1:
        return Assignment(role_name, cands[0] if cands else None, cands,
                          "" if cands else f"no topic of type {' or '.join(role.msgtypes)}")
    raw = _without_transports(cands)
    if len(raw) == 1:
        return Assignment(role_name, raw[0], cands,
                          f"the raw stream {raw[0]}, not its transports")
    preferred = [t for t in raw if role.prefer(t)]
    if len(preferred) == 1:
        return Assignment(role_name, preferred[0], cands,
                          f"picked among {len(cands)} candidates by name")
    return Assignment(role_name, None, cands,
                      f"ambiguous: {', '.join(cands)}; choose with --topic {role_name}=/name")


def assign_all(log: _Log, overrides: Mapping[str, str],
               roles: Sequence[str] = tuple(ROLES)) -> dict[str, Assignment]:
    """Assignments for ``roles``.

    ``depth_image`` and ``image`` go first (assigned even when not requested, when an
    info role is) so ``camera_info`` and ``image_info`` can follow them.
    """
    cameras = [k for k in ("depth_image", "image")
               if k in roles or any(i in roles for i in INFO_ROLES)]
    order = [*cameras, *(k for k in roles if k not in cameras)]
    chosen: dict[str, str] = {}
    out: dict[str, Assignment] = {}
    for name in order:
        a = assign(log, name, overrides, chosen)
        if a.topic is not None:
            chosen[name] = a.topic
        out[name] = a
    return {name: out[name] for name in roles}


def resolve_roles(log: _Log, required: Sequence[str], optional: Sequence[str],
                  overrides: Mapping[str, str]) -> dict[str, str]:
    """Role -> topic for the required roles and the optional roles that are present.

    Raises:
        TopicError: a required role is missing, any requested role is ambiguous,
            or an override names an unknown role or topic or a topic of the wrong type.
    """
    unknown = [k for k in (*overrides, *required, *optional) if k not in ROLES]
    if unknown:
        raise TopicError(f"{log.path}: unknown role {unknown[0]!r} "
                         f"(known: {', '.join(ROLES)})")
    wanted = list(dict.fromkeys([*required, *optional, *overrides]))
    result = assign_all(log, overrides, wanted)
    out: dict[str, str] = {}
    for name, a in result.items():
        if a.topic is not None:
            out[name] = a.topic
        elif name in overrides or len(a.candidates) > 1 or name in required:
            raise TopicError(f"{log.path}: role {name}: {a.note}")
    return out
