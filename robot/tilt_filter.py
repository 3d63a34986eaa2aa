"""How tilt readings become the body's pitch and roll: acceleration compensation, gate, low-pass, mount.

The odometry (:mod:`.odometry`) feeds every telemetry sample through :class:`TiltEstimator`
(configured by :class:`TiltFilter`) and carries the variances it returns in its covariance.

Tilt. The tilt sensor is an accelerometer: it measures the specific force, so at a forward
acceleration ``a_x`` it reads ``pitch_meas = pitch - atan2(a_x, g)`` (REP-103: positive
pitch is nose down, and accelerating tips the gravity vector back) and in a turn
``roll_meas = roll + atan2(v*omega, g)`` (centripetal). Uncorrected, a 0.8 m/s^2 ramp reads
as 0.08 rad of pitch and z drifts by 8 cm per metre driven. The odometry knows the body
acceleration from the tracks, so :class:`TiltFilter` does what an AHRS without a gyro can:

1. ``a_x`` is the track speed (per sample, from the counts) differentiated and low-passed
   with ``accel_time_constant`` (the bandwidth of the sensor's own filter); a raw step
   beyond ``max_accel`` is an encoder/timing artefact (a stale count followed by a double
   one) and is skipped. ``a_y = v * omega`` from the same speeds.
2. The reading is compensated ``pitch_c = pitch_meas + atan2(a_x, g)``, ``roll_c =
   roll_meas - atan2(a_y, g)``; the reading used is the one from when ``a_x`` applies:
   one telemetry period back (the difference of two per-step speeds is centred there) plus
   ``encoder_latency`` (the counts reach the host board over CAN after the tilt sample;
   against the twins the compensated residual is smallest at 10 ms).
3. A gate rejects readings no chassis can produce: an innovation beyond
   ``max_rate * (dt + time_constant) + gate_sigma * sigma`` (a wall contact reads as a
   0.5 rad jump within one sample; ``sigma`` includes the compensation's uncertainty). A rejected run
   longer than ``reacquire_s`` is a real change (lifted, tipped onto a step): the estimate
   jumps to the reading and its variance restarts at the reading's.
4. A first-order low-pass with ``time_constant`` (gain ``alpha = 1 - exp(-dt/tau)``)
   smooths what the compensation leaves (encoder quantisation, timing). Its variance is
   propagated exactly for a fixed gain: ``P <- (1-alpha)^2 (P + q) + alpha^2 R`` with
   ``R = tilt_noise^2 + (compensation_uncertainty * |correction|)^2`` (a large correction
   is trusted less: track slip makes ``a_x`` wrong) and ``q = terrain_noise^2 * |d|``
   (how far the true tilt can wander per metre driven), floored at ``tilt_noise^2`` (the
   sensor's stated accuracy; its bias is not averaged away).

Mount. A tilt sensor reads its own frame's pitch and roll. Mounted off the body's axes
(``sensors.tilt.mount.rpy``, its misalignment: 5 mrad of it reads every slope 5 mrad wrong),
each reading is taken back to the body: the up direction it implies, ``(-sin p, sin r cos p,
cos r cos p)`` in the sensor frame, is rotated by ``R_base_sensor`` and the body's pitch and
roll read off it, before the acceleration compensation. ``reconstruct`` estimates what is
left of that misalignment from the spots the run stood on facing both ways
(``recon.priors.estimate_tilt_bias``) and says what to add to the mount.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["G", "TiltEstimator", "TiltFilter", "tilt_in_base"]

G = 9.80665  # m/s^2, standard gravity (what an accelerometer tilt sensor is calibrated against)


def tilt_in_base(pitch: float, roll: float, R_base_sensor: np.ndarray) -> tuple[float, float]:
    """The body's (pitch, roll) from a tilt sensor's reading of its own, mounted ``R_base_sensor``."""
    sp, cp, sr, cr = math.sin(pitch), math.cos(pitch), math.sin(roll), math.cos(roll)
    R = R_base_sensor
    u = (-sp, sr * cp, cr * cp)  # up, in the sensor frame
    ux = R[0, 0] * u[0] + R[0, 1] * u[1] + R[0, 2] * u[2]
    uy = R[1, 0] * u[0] + R[1, 1] * u[1] + R[1, 2] * u[2]
    uz = R[2, 0] * u[0] + R[2, 1] * u[1] + R[2, 2] * u[2]
    return math.atan2(-ux, math.hypot(uy, uz)), math.atan2(uy, uz)


@dataclass(frozen=True, kw_only=True)
class TiltFilter:
    """How the tilt readings become pitch and roll (see "Tilt" in the module docstring).

    The defaults suit an accelerometer inclinometer on a tracked chassis at up to ~1 m/s;
    :meth:`raw` takes the readings as they are (a sensor that compensates itself).
    """

    compensate: bool = True  # subtract the acceleration the tracks measure
    time_constant: float = 0.05  # s, low-pass of the compensated reading (0: none); lag vs smoothing
    accel_time_constant: float = 0.02  # s, low-pass of the differentiated track speed
    encoder_latency: float = 0.01  # s, the counts reach the host board this much after the tilt sample
    max_accel: float = 9.80665  # m/s^2: beyond 1 g a raw acceleration step is an artefact
    max_rate: float | None = 1.0  # rad/s: fastest real body tilt change (None: no gate)
    gate_sigma: float = 4.0  # the gate's allowance for noise, in standard deviations
    reacquire_s: float = 0.3  # s of consecutive rejections after which the reading is believed
    compensation_uncertainty: float = 0.25  # relative error of the correction (slip, timing)
    terrain_noise: float = 0.05  # rad/sqrt(m): true tilt random walk while driving

    @classmethod
    def raw(cls) -> TiltFilter:
        """Readings taken straight (no compensation, no filter, no gate): the previous behaviour."""
        return cls(compensate=False, time_constant=0.0, encoder_latency=0.0, max_rate=None)


class TiltEstimator:
    """State of the tilt compensation and filter (the covariance lives in the odometry's P)."""

    def __init__(self, cfg: TiltFilter) -> None:
        self.cfg = cfg
        self.value = [0.0, 0.0]  # pitch, roll
        self.known = [False, False]
        self.rejected_since: list[int | None] = [None, None]  # board us a run of rejections began
        self.readings: deque[tuple[int, float | None, float | None]] = deque(maxlen=64)
        self.reset_motion()

    def reset_motion(self) -> None:
        """The counts were re-baselined: the speed history is gone."""
        self._prev: tuple[float, float] | None = None  # (v, dt) of the last step
        self.v = self.omega = 0.0
        self.a_x = 0.0

    def motion(self, v: float, omega: float, dt: float) -> None:
        """One step of the track-derived forward speed (m/s) and yaw rate (rad/s) over ``dt`` s."""
        tc = self.cfg.accel_time_constant
        k = 1.0 if tc <= 0 else 1.0 - math.exp(-dt / tc)
        if self._prev is not None:
            v0, dt0 = self._prev
            a_raw = (v - v0) / (0.5 * (dt + dt0))
            if abs(a_raw) <= self.cfg.max_accel:  # beyond: a stale count then a double one, not motion
                self.a_x += k * (a_raw - self.a_x)
        self._prev = (v, dt)
        self.v += k * (v - self.v)
        self.omega += k * (omega - self.omega)

    def corrections(self) -> tuple[float, float]:
        """(pitch, roll) to add to a reading to remove the acceleration the tracks measure."""
        if not self.cfg.compensate:
            return 0.0, 0.0
        return math.atan2(self.a_x, G), -math.atan2(self.v * self.omega, G)

    def reading(self, board_us: int, pitch: float | None, roll: float | None) -> tuple[float | None, float | None]:
        """The reading taken when the acceleration estimate applies: ``encoder_latency`` + one step before."""
        q = self.readings
        q.append((board_us, pitch, roll))
        if not all(self.known) or not self.cfg.compensate:  # seed the estimate / nothing to align with
            return pitch, roll
        # a_x from two speed steps describes one step period ago, the counts encoder_latency before that
        lag = self.cfg.encoder_latency + (self._prev[1] if self._prev is not None else 0.0)
        target = board_us - lag * 1e6
        best = min(range(len(q)), key=lambda j: abs(q[j][0] - target))
        for _ in range(best):
            q.popleft()
        return q[0][1], q[0][2]
