"""camera_info is the depth camera's CameraInfo, image_info the colour camera's."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from formats import records as r
from formats.errors import TopicError
from formats.logreader import open_log
from formats.logwriter import LogWriter
from formats.roles import assign_all, camera_namespace

DEPTH = "/camera/depth/image_raw"
DEPTH_INFO = "/camera/depth/camera_info"
COLOR = "/camera/color/image_raw"
COLOR_INFO = "/camera/color/camera_info"
BOTH = ["camera_info", "image_info"]


def _info(frame: str) -> r.CameraInfo:
    K = np.array([[525.0, 0, 2.5], [0, 525.0, 2.0], [0, 0, 1]])
    return r.CameraInfo(r.Header(1_000, frame), 4, 5, "plumb_bob", np.zeros(5), K, np.eye(3),
                        np.hstack([K, np.zeros((3, 1))]))


def _depth() -> r.DepthImage:
    return r.DepthImage(r.Header(1_000, "depth"), "16UC1", np.full((4, 5), 1.5, np.float32))


def _rgb() -> r.Image:
    return r.Image(r.Header(1_000, "color"), "rgb8", np.zeros((4, 5, 3), np.uint8))


def _log(path, topics: dict[str, object]):
    with LogWriter(path, "mcap") as w:
        for topic, rec in topics.items():
            w.write(topic, rec, t_ns=1_000)
    return path


@pytest.fixture
def rgbd(tmp_path):
    """A RealSense-like log: depth and colour image, each with its CameraInfo."""
    return _log(tmp_path / "rgbd.mcap", {DEPTH: _depth(), DEPTH_INFO: _info("depth"),
                                         COLOR: _rgb(), COLOR_INFO: _info("color")})


def test_namespaces() -> None:
    assert camera_namespace(COLOR) == "/camera/color"
    assert camera_namespace("/camera/image_raw/compressed") == "/camera"
    assert camera_namespace("/camera/depth/image_raw/compressedDepth") == "/camera/depth"
    assert camera_namespace("/image") == ""


def test_depth_and_colour_each_get_their_own_info(rgbd) -> None:
    with open_log(rgbd) as log:
        roles = log.resolve_roles(["depth_image", "image", *BOTH])
        assert roles == {"depth_image": DEPTH, "image": COLOR, "camera_info": DEPTH_INFO,
                         "image_info": COLOR_INFO}
        # the info roles follow their images even when those are not requested
        assert log.resolve_roles(["camera_info"]) == {"camera_info": DEPTH_INFO}
        assert log.resolve_roles(["image_info"]) == {"image_info": COLOR_INFO}
        assert log.resolve_roles([], optional=["image_info", "camera_info"]) == {
            "image_info": COLOR_INFO, "camera_info": DEPTH_INFO}
        got = assign_all(log, {}, ["image_info", "camera_info"])
    assert list(got) == ["image_info", "camera_info"]
    assert "same namespace as depth_image" in got["camera_info"].note
    assert "same namespace as image" in got["image_info"].note


def test_kinect_style_names(tmp_path) -> None:
    path = _log(tmp_path / "k.mcap", {"/camera/depth/image": _depth(),
                                      "/camera/depth/camera_info": _info("depth"),
                                      "/camera/rgb/image_color": _rgb(),
                                      "/camera/rgb/camera_info": _info("rgb")})
    with open_log(path) as log:
        assert log.resolve_roles(BOTH) == {"camera_info": "/camera/depth/camera_info",
                                           "image_info": "/camera/rgb/camera_info"}


def test_colour_camera_only_gives_image_info_and_no_camera_info(tmp_path) -> None:
    path = _log(tmp_path / "c.mcap", {COLOR: _rgb(), COLOR_INFO: _info("color")})
    with open_log(path) as log:
        assert log.resolve_roles([], optional=BOTH) == {"image_info": COLOR_INFO}
        with pytest.raises(TopicError, match=r"role camera_info: no CameraInfo of the "
                                             r"depth_image camera.*/camera/color/camera_info"):
            log.resolve_roles(["camera_info"])
        a = assign_all(log, {})["camera_info"]
    assert a.topic is None and a.candidates == ()


def test_outdoor_compressed_camera_info_is_the_image_camera_s(tmp_path) -> None:
    """The outdoor-gps layout: /camera/image_raw/compressed + /camera/camera_info."""
    path = _log(tmp_path / "o.mcap", {
        "/camera/image_raw/compressed": r.CompressedImage(r.Header(1_000, "cam"), "jpeg",
                                                          bytes(10)),
        "/camera/camera_info": _info("cam")})
    with open_log(path) as log:
        assert log.resolve_roles([], optional=["image", *BOTH]) == {
            "image": "/camera/image_raw/compressed", "image_info": "/camera/camera_info"}


def test_depth_camera_only(tmp_path) -> None:
    path = _log(tmp_path / "d.mcap", {DEPTH: _depth(), DEPTH_INFO: _info("depth")})
    with open_log(path) as log:
        assert log.resolve_roles([], optional=BOTH) == {"camera_info": DEPTH_INFO}
    # a lone CameraInfo of no recognisable camera still serves the depth image
    path = _log(tmp_path / "d2.mcap", {"/depth": _depth(), "/info": _info("depth")})
    with open_log(path) as log:
        assert log.resolve_roles([], optional=BOTH) == {"camera_info": "/info"}


def test_overrides_still_win(rgbd) -> None:
    swapped = {"camera_info": COLOR_INFO, "image_info": DEPTH_INFO}
    with open_log(rgbd, topic_overrides=swapped) as log:
        assert log.resolve_roles(BOTH) == swapped
        assert assign_all(log, log.topic_overrides, BOTH)["camera_info"].note == "set by --topic"
    with (open_log(rgbd, topic_overrides={"camera_info": DEPTH}) as log,
          pytest.raises(TopicError, match="type sensor_msgs/msg/Image, expected "
                                          "sensor_msgs/msg/CameraInfo")):
        log.resolve_roles(["camera_info"])


def test_info_command_lists_both(rgbd) -> None:
    from scanloc_cli.main import cli

    res = CliRunner().invoke(cli, ["info", str(rgbd), "--json"])
    assert res.exit_code == 0, res.output
    roles = json.loads(res.output)["roles"]
    assert roles["camera_info"]["topic"] == DEPTH_INFO
    assert roles["image_info"]["topic"] == COLOR_INFO
    res = CliRunner().invoke(cli, ["info", str(rgbd)])
    assert res.exit_code == 0
    line = next(ln for ln in res.output.splitlines() if ln.strip().startswith("image_info"))
    assert COLOR_INFO in line
