"""The logged camera as the visual SLAM sees it: an ideal pinhole after distortion removal.

Keypoints are detected on the raw image and their pixel coordinates undistorted with OpenCV
(``cv2.undistortPoints`` with ``P = K``), so everything downstream works in the ideal pinhole
``u = f_x X/Z + c_x``, ``v = f_y Y/Z + c_y`` of eq. 12-13 (the paper's o_x, o_y, f), in the optical
frame (x right, y down, z forward; REP 103). The extrinsic is the optical frame in ``base_link``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from formats.errors import DataError
from formats.records import CameraInfo

# distortion models OpenCV's undistortPoints understands (sensor_msgs/CameraInfo names)
DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant", "")


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics (pixels), distortion and the extrinsic ``base_link <- optical``.

    Attributes:
        K: ``(3, 3)`` camera matrix of the raw image.
        D: distortion coefficients (``plumb_bob``/``rational_polynomial``: k1 k2 p1 p2 [k3 ...];
            ``equidistant``: k1..k4); zeros when the image is already rectified.
        R_body_cam: ``(3, 3)`` rotation, optical-frame axes expressed in ``base_link``.
        t_body_cam: ``(3,)`` optical-frame origin in ``base_link`` (m).
    """

    K: np.ndarray
    D: np.ndarray
    width: int
    height: int
    distortion_model: str = "plumb_bob"
    R_body_cam: np.ndarray = field(default_factory=lambda: np.eye(3))
    t_body_cam: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def from_info(cls, info: CameraInfo, R_body_cam: np.ndarray,
                  t_body_cam: np.ndarray) -> CameraModel:
        """Build from a ``sensor_msgs/CameraInfo``.

        Raises:
            DataError: ``K`` is not a finite pinhole matrix with positive focal lengths, the
                image size is not positive, or the distortion model is one OpenCV cannot invert.
        """
        K = np.asarray(info.K, dtype=float).reshape(3, 3)
        D = np.asarray(info.D, dtype=float).ravel()
        model = info.distortion_model or ""
        where = f"CameraInfo ({info.header.frame_id or 'no frame'})"
        if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0):
            raise DataError(f"{where}: K has no positive finite focal length: {K.tolist()} "
                            "(an uncalibrated camera? set vslam.camera_intrinsics=[fx, fy, cx, "
                            "cy])")
        if info.width <= 0 or info.height <= 0:
            raise DataError(f"{where}: image size {info.width}x{info.height} is not positive")
        if model not in DISTORTION_MODELS:
            raise DataError(f"{where}: distortion model {model!r} is not one of "
                             f"{', '.join(m for m in DISTORTION_MODELS if m)}")
        if not np.all(np.isfinite(D)):
            raise DataError(f"{where}: distortion coefficients are not finite: {D.tolist()}")
        return cls(K, D, int(info.width), int(info.height), model or "plumb_bob",
                   np.asarray(R_body_cam, float), np.asarray(t_body_cam, float))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def distorted(self) -> bool:
        return bool(np.any(self.D != 0.0))

    def undistort(self, px: np.ndarray) -> np.ndarray:
        """``(N, 2)`` raw pixel coordinates -> ``(N, 2)`` ideal pinhole pixels (same ``K``)."""
        px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
        if not self.distorted or len(px) == 0:
            return px.copy()
        import cv2  # heavy import kept local

        pts = px.reshape(-1, 1, 2)
        if self.distortion_model == "equidistant":
            out = cv2.fisheye.undistortPoints(pts, self.K, self.D[:4], P=self.K)
        else:
            out = cv2.undistortPoints(pts, self.K, self.D, P=self.K)
        return out.reshape(-1, 2).astype(np.float64)

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """``(N, 3)`` optical-frame points (m, z > 0) -> ``(N, 2)`` ideal pinhole pixels."""
        p = np.asarray(p_cam, dtype=float).reshape(-1, 3)
        return np.column_stack([self.fx * p[:, 0] / p[:, 2] + self.cx,
                                self.fy * p[:, 1] / p[:, 2] + self.cy])

    def ray(self, uv: np.ndarray) -> np.ndarray:
        """``(N, 2)`` ideal pixels -> ``(N, 3)`` optical-frame unit bearing vectors."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        d = np.column_stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy,
                             np.ones(len(uv))])
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def inside(self, uv: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Which ``(N, 2)`` pixels fall in the image, ``margin_px`` from its border."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        return ((uv[:, 0] >= margin_px) & (uv[:, 0] <= self.width - 1 - margin_px)
                & (uv[:, 1] >= margin_px) & (uv[:, 1] <= self.height - 1 - margin_px))
