"""Pinhole rendering of textured planar landmark patches, encoded as JPEG.

A :class:`Patch` is a rectangle ``centre + a u + b v`` (``a, b`` in [-1, 1]) carrying a
random high-contrast grey texture fixed per seed, so SIFT finds blobs and corners that
are re-detected frame to frame. Patches are drawn far to near (painter's algorithm),
front side only, over a smooth sky/ground background that holds no features itself.
Projection is the ideal pinhole ``u = fx X/Z + cx, v = fy Y/Z + cy`` in the optical
frame (x right, y down, z forward); no distortion (``plumb_bob`` with D = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from formats.records import CameraInfo, Header

# camera optical axes in base_link: x_cam = -y_base, y_cam = -z_base, z_cam = x_base
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of an undistorted pinhole camera (pixels)."""

    width: int = 320
    height: int = 240
    fx: float = 277.0
    fy: float = 277.0
    cx: float = 159.5
    cy: float = 119.5

    @classmethod
    def with_hfov(cls, width: int, height: int, hfov_deg: float) -> PinholeCamera:
        f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
        return cls(width, height, f, f, (width - 1) / 2, (height - 1) / 2)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """``(N, 3)`` optical-frame points (m) to ``(N, 2)`` pixel coordinates."""
        z = p_cam[:, 2]
        return np.column_stack([self.fx * p_cam[:, 0] / z + self.cx, self.fy * p_cam[:, 1] / z + self.cy])

    def info(self, stamp_ns: int, frame_id: str) -> CameraInfo:
        P = np.hstack([self.K, np.zeros((3, 1))])
        return CameraInfo(Header(stamp_ns, frame_id), self.height, self.width, "plumb_bob",
                          np.zeros(5), self.K, np.eye(3), P)


@dataclass(frozen=True)
class Patch:
    """A textured rectangle: ``centre`` ``(3,)``, half-edge vectors ``u``, ``v`` ``(3,)`` (m).

    ``u`` maps to texture columns (left to right), ``v`` to rows (top to bottom); the
    visible side is the one ``u x v`` points to.
    """

    centre: np.ndarray
    u: np.ndarray
    v: np.ndarray
    texture: np.ndarray  # (S, S) uint8

    @property
    def corners(self) -> np.ndarray:
        """``(4, 3)`` corners matching texture corners (0,0), (S,0), (S,S), (0,S)."""
        c, u, v = self.centre, self.u, self.v
        return np.stack([c - u - v, c + u - v, c + u + v, c - u + v])

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n)


def random_texture(rng: np.random.Generator, size: int = 96) -> np.ndarray:
    """High-contrast grey texture: random filled rectangles and ellipses, dark border."""
    tex = np.full((size, size), int(rng.integers(90, 170)), np.uint8)
    for _ in range(int(rng.integers(18, 28))):
        grey = int(rng.choice([rng.integers(0, 60), rng.integers(195, 256)]))
        cx, cy = (int(a) for a in rng.integers(8, size - 8, 2))
        ax, ay = (int(a) for a in rng.integers(3, size // 6, 2))
        if rng.random() < 0.5:
            cv2.rectangle(tex, (cx - ax, cy - ay), (cx + ax, cy + ay), grey, -1)
        else:
            cv2.ellipse(tex, (cx, cy), (ax, ay), float(rng.uniform(0, 180)), 0, 360, grey, -1)
    cv2.rectangle(tex, (0, 0), (size - 1, size - 1), 20, 3)
    return tex


def background(cam: PinholeCamera) -> np.ndarray:
    """Smooth sky (bright, vertical gradient) over uniform grey ground, horizon at ``cy``."""
    rows = np.arange(cam.height, dtype=float)[:, None]
    sky = 235.0 - 40.0 * rows / max(cam.cy, 1.0)
    img = np.where(rows < cam.cy, sky, 110.0) * np.ones((1, cam.width))
    return img.astype(np.float32)


def render(cam: PinholeCamera, R_world_cam: np.ndarray, p_world_cam: np.ndarray,
           patches: list[Patch], base: np.ndarray | None = None,
           near_m: float = 0.5, far_m: float = 120.0) -> np.ndarray:
    """Greyscale image ``(H, W)`` uint8 of ``patches`` seen by the camera.

    Args:
        cam: intrinsics.
        R_world_cam: ``(3, 3)`` optical-frame axes in the world.
        p_world_cam: ``(3,)`` optical centre in the world, metres.
        patches: landmarks; a patch is drawn if all four corners are between
            ``near_m`` and ``far_m`` in front of the camera and its front faces the camera.
        base: background ``(H, W)`` float32 (default :func:`background`).
    """
    img = (background(cam) if base is None else base).copy()
    todo = []
    for patch in patches:
        if patch.normal @ (p_world_cam - patch.centre) <= 0.0:
            continue  # back side
        pc = (patch.corners - p_world_cam) @ R_world_cam  # (4, 3) in the optical frame
        if np.any(pc[:, 2] < near_m) or np.any(pc[:, 2] > far_m):
            continue
        uv = cam.project(pc)
        if uv[:, 0].max() < 0 or uv[:, 0].min() > cam.width - 1 or \
                uv[:, 1].max() < 0 or uv[:, 1].min() > cam.height - 1:
            continue
        todo.append((float(np.linalg.norm(patch.centre - p_world_cam)), uv, patch.texture))
    for _, uv, tex in sorted(todo, key=lambda item: -item[0]):
        _draw(img, uv, tex)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _draw(img: np.ndarray, uv: np.ndarray, tex: np.ndarray) -> None:
    """Warp ``tex`` onto the quad ``uv`` (pixel centres) and alpha-blend it into ``img``."""
    h, w = img.shape
    x0, y0 = (max(int(np.floor(a)) - 1, 0) for a in uv.min(axis=0))
    x1, y1 = (int(np.ceil(a)) + 2 for a in uv.max(axis=0))
    x1, y1 = min(x1, w), min(y1, h)
    if x1 <= x0 or y1 <= y0:
        return
    # pick a pyramid level whose texel size is close to one pixel (crude mip-mapping)
    edge_px = float(np.max(np.linalg.norm(np.diff(np.vstack([uv, uv[:1]]), axis=0), axis=1)))
    t = tex
    while t.shape[0] > 2 * edge_px and t.shape[0] > 8:
        t = cv2.pyrDown(t)
    s = float(t.shape[0])
    # texel (i, j) covers [i, i+1) x [j, j+1): texture corners at 0 and s map to the quad
    src = np.array([[0, 0], [s, 0], [s, s], [0, s]], np.float32) - 0.5
    H = cv2.getPerspectiveTransform(src, (uv - [x0, y0]).astype(np.float32))
    size = (x1 - x0, y1 - y0)
    warped = cv2.warpPerspective(t.astype(np.float32), H, size, flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REPLICATE)
    alpha = cv2.warpPerspective(np.ones(t.shape, np.float32), H, size, flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    roi = img[y0:y1, x0:x1]
    roi += alpha * (warped - roi)


def encode_jpeg(img: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of a greyscale image (OpenCV's encoder is deterministic)."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - only on an OpenCV without JPEG support
        raise RuntimeError("OpenCV could not encode JPEG")
    return buf.tobytes()
