"""Is the IMU turned about z against the body? Its horizontal specific force against the wheel
odometry's acceleration.

Gravity tells an IMU's tilt (the runner's start check) but not its yaw: an IMU mounted turned
about its z axis in a log without its transform is taken as aligned, its forward acceleration
is read as sideways, and the strapdown goes wrong without a word (the ``outdoor-gps`` sample cut
to 90 s: 0.94 m horizontal RMS with the IMU as mounted, 7.9 m turned by 30°, 125 m by 90°).

The check. For a robot on wheels the body acceleration in its own axes is ``a = (dv/dt, v ω)``
(forward, centripetal) from the odometry's V and ω. Over windows of :data:`WINDOW_S` the mean
horizontal specific force ``f`` of the IMU (after the extrinsic in use) is paired with ``a``;
with both sets centred (a constant tilt's gravity leak drops out), the rotation ψ about z that
best maps ``f`` onto ``a`` is the 2-D Procrustes angle ``atan2(Σ f × a, Σ f · a)``, and
``r = Σ (R(ψ) f) · a / √(Σ|f|² Σ|a|²)`` says how well they agree. The check decides once the
windows of motion hold :data:`DECIDE_S` of driving with an RMS centred acceleration of at least
:data:`MIN_RMS_MPS2` (else it waits, up to :data:`GIVE_UP_S`): ψ beyond the limit with r ≥
:data:`MIN_AGREEMENT` is an IMU turned by ψ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WINDOW_S = 0.5  # one (f, a) pair per window of odometry time
MIN_SPEED_MPS = 0.05  # windows of a robot at rest carry no acceleration: left out
DECIDE_S = 20.0  # seconds of windows of motion before a verdict
MIN_RMS_MPS2 = 0.1  # centred odometry acceleration needed for one (m/s², RMS over the windows)
GIVE_UP_S = 300.0  # seconds of motion after which a log that never accelerated is let be
MIN_AGREEMENT = 0.5  # r of the rotated IMU force against the odometry's acceleration


@dataclass(frozen=True)
class ImuYaw:
    """The verdict: ψ (deg, IMU axes turned counter-clockwise about the body z axis), r, the
    seconds of motion it used and the RMS centred acceleration (m/s²)."""

    yaw_deg: float
    agreement: float
    seconds: float
    rms_accel_mps2: float


class ImuYawCheck:
    """Feed it the IMU's body-frame specific force and the odometry's (V, ω) in message order;
    :attr:`result` is set once it has decided (``None`` before, and for a log that never
    accelerated enough)."""

    def __init__(self) -> None:
        self.result: ImuYaw | None = None
        self.done = False
        self._f_sum = np.zeros(2)
        self._n_f = 0
        self._start: tuple[int, float] | None = None  # (t_ns, V) at the window's start
        self._vw_sum = 0.0
        self._speed_sum = 0.0
        self._n_tw = 0
        self._f: list[np.ndarray] = []
        self._a: list[np.ndarray] = []

    def imu(self, f_body: np.ndarray) -> None:
        if not self.done and self._start is not None:
            self._f_sum += f_body[:2]
            self._n_f += 1

    def twist(self, t_ns: int, v_mps: float, w_radps: float) -> None:
        if self.done:
            return
        if self._start is None:
            self._open(t_ns, v_mps)
            return
        self._vw_sum += v_mps * w_radps
        self._speed_sum += abs(v_mps)
        self._n_tw += 1
        dt = (t_ns - self._start[0]) * 1e-9
        if dt < WINDOW_S:
            return
        if self._n_f and self._speed_sum / self._n_tw >= MIN_SPEED_MPS:
            self._f.append(self._f_sum / self._n_f)
            self._a.append(np.array([(v_mps - self._start[1]) / dt, self._vw_sum / self._n_tw]))
        self._open(t_ns, v_mps)
        self._decide()

    def _open(self, t_ns: int, v_mps: float) -> None:
        self._start = (t_ns, v_mps)
        self._f_sum = np.zeros(2)
        self._n_f = 0
        self._vw_sum = self._speed_sum = 0.0
        self._n_tw = 0

    def _decide(self) -> None:
        seconds = len(self._a) * WINDOW_S
        if seconds < DECIDE_S:
            return
        F = np.array(self._f)
        A = np.array(self._a)
        F = F - F.mean(axis=0)
        A = A - A.mean(axis=0)
        rms = float(np.sqrt(np.mean(np.sum(A * A, axis=1))))
        if rms < MIN_RMS_MPS2:
            self.done = seconds >= GIVE_UP_S
            return
        cross = float(np.sum(F[:, 0] * A[:, 1] - F[:, 1] * A[:, 0]))
        dot = float(np.sum(F[:, 0] * A[:, 0] + F[:, 1] * A[:, 1]))
        psi = math.atan2(cross, dot)
        norm = math.sqrt(float(np.sum(F * F)) * float(np.sum(A * A)))
        agreement = math.hypot(cross, dot) / norm if norm > 0 else 0.0
        self.result = ImuYaw(math.degrees(psi), agreement, seconds, rms)
        self.done = True

    def turned(self, limit_deg: float) -> ImuYaw | None:
        """The verdict when it says the IMU is turned by more than ``limit_deg``, else None."""
        res = self.result
        if res is None or res.agreement < MIN_AGREEMENT or abs(res.yaw_deg) <= limit_deg:
            return None
        return res
