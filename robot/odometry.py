"""3D tracked odometry: track encoders + tilt sensor -> SE(3) poses with covariance.

Model. Each telemetry sample gives the accumulated counts of the two track encoders and
the body pitch/roll from the tilt sensor. Over one step the tracks travel ``dl``, ``dr``
(m); the body moves ``d = (dl + dr)/2`` along its own x axis and turns ``d_psi_body =
(dr - dl) / effective_gauge`` about its own z axis. Pitch and roll are taken from the tilt
sensor (absolute, gravity-referenced), yaw is integrated: on a slope a body-z turn changes
the world heading by ``d_psi_body * cos(roll) / cos(pitch)``. The translation integrates
``d`` along the body x axis at the step's mid-heading and mid-pitch (exact for an arc of
constant curvature on a constant slope). ``T_world_base = [Rz(yaw) Ry(pitch) Rx(roll) | p]``
with REP-103 signs (pitch positive nose down, roll positive left side up).

Covariance. 6x6 over ``(x, y, z, roll, pitch, yaw)`` in the world frame (translation in
m, angles in rad). Per step the track distance gets a random-walk variance
``distance_noise^2 * |d|`` and the heading ``turn_noise^2 * |d_psi| + heading_drift^2 *
|d|``, propagated through the motion Jacobian; so it grows with distance and faster with
turning. Roll and pitch are measured every step, so their variance stays at the tilt
sensor's ``tilt_noise^2``.

Robustness. Encoder counts are i32 and wrap at 2^31: deltas are taken modulo 2^32. A board
reset (the link reports a fresh HELLO, or ``board_time`` jumps backwards by more than
``late_tolerance``) restarts the counts at 0: the next sample becomes a new baseline, no
motion is integrated across the reset, and the position covariance is inflated by
``reset_position_var``. A jump larger than the chassis could drive in the elapsed time is a
discontinuity (encoder fault): re-baselined the same way. Missing telemetry costs nothing
but resolution, because the counts are accumulated on the board; it is counted in
``stats.gaps``. A sample that arrives late (board time not after the last one, within
``late_tolerance``) is dropped and counted.

Clock. Poses are stamped in **host monotonic nanoseconds** (``time.monotonic_ns()``), the
clock capture stamps camera frames with. A sample's board time (µs) is mapped to it by
:class:`BoardClock`: ``t_host = board_time * 1000 + offset`` where ``offset`` is the
minimum of ``(host receive time - board_time*1000)`` over a sliding window (the sample
with the least transport delay bounds the offset best; the window follows crystal drift).
The mapping restarts at a board reset. :meth:`Odometry.pose_at` interpolates (slerp for
rotation, linear for translation and covariance) at any host time within the history.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .errors import RobotError
from .kinematics import TrackKinematics

__all__ = [
    "BoardClock",
    "Odometry",
    "OdometryNoise",
    "OdometryStats",
    "Pose",
    "PoseUnavailableError",
    "matrix_to_quat",
    "quat_to_matrix",
    "rpy_to_matrix",
    "slerp",
    "wrap_i32_delta",
]

_TWO32 = 1 << 32
_TWO31 = 1 << 31


class PoseUnavailableError(RobotError):
    """No pose can be given at the requested time (before the first sample, or too far ahead)."""


def wrap_i32_delta(new: int, old: int) -> int:
    """``new - old`` for counters that wrap as signed 32-bit integers."""
    return ((int(new) - int(old) + _TWO31) % _TWO32) - _TWO31


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """3x3 rotation ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix (w >= 0)."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """3x3 rotation of a quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions (shortest path)."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = math.acos(min(1.0, dot))
    s = math.sin(theta)
    return (math.sin((1 - u) * theta) / s) * q0 + (math.sin(u * theta) / s) * q1


@dataclass(frozen=True, kw_only=True)
class OdometryNoise:
    """Growth of the odometry covariance (see the module docstring for the model)."""

    distance_noise: float = 0.03  # m/sqrt(m): track slip along the path
    turn_noise: float = 0.10  # rad/sqrt(rad): skid while turning
    heading_drift: float = 0.01  # rad/sqrt(m): heading error from unequal slip driving straight
    tilt_noise: float = 0.002  # rad: tilt sensor noise (std)
    reset_position_var: float = 0.01  # m^2 added at a board reset (motion during the reset is unseen)


@dataclass
class OdometryStats:
    """Counters a user reads to judge the pose: every anomaly the odometry absorbed."""

    samples: int = 0
    resets: int = 0
    discontinuities: int = 0
    gaps: int = 0
    late: int = 0
    wraps: int = 0


@dataclass(frozen=True, kw_only=True)
class Pose:
    """One odometry pose; ``t_ns`` is host monotonic ns (see :class:`BoardClock`)."""

    t_ns: int
    T_world_base: np.ndarray
    covariance: np.ndarray  # 6x6 over (x, y, z, roll, pitch, yaw)
    distance: float = 0.0  # m travelled along the path so far
    board_time_us: int | None = None
    v: float = 0.0  # m/s, forward
    omega: float = 0.0  # rad/s, body yaw rate
    extrapolated: bool = False

    @property
    def position(self) -> np.ndarray:
        return self.T_world_base[:3, 3]

    @property
    def yaw(self) -> float:
        R = self.T_world_base
        return math.atan2(R[1, 0], R[0, 0])

    @property
    def pitch(self) -> float:
        return -math.asin(max(-1.0, min(1.0, self.T_world_base[2, 0])))

    @property
    def roll(self) -> float:
        R = self.T_world_base
        return math.atan2(R[2, 1], R[2, 2])


class BoardClock:
    """Board µs -> host monotonic ns, by the minimum observed transport delay over a window.

    ``t_host_ns = board_us * 1000 + offset_ns``; ``offset_ns`` is the minimum of
    ``host_rx_ns - board_us * 1000`` over the last ``window_s`` seconds of samples. Every
    receive happens after sampling, so the minimum is the tightest bound on the true offset;
    the sliding window lets it follow the drift between the two crystals.
    """

    def __init__(self, window_s: float = 10.0) -> None:
        self.window_ns = int(window_s * 1e9)
        self._q: deque[tuple[int, int]] = deque()  # (host_rx_ns, offset) with increasing offsets
        self.offset_ns: int | None = None

    def reset(self) -> None:
        """Forget the mapping (the board restarted its clock)."""
        self._q.clear()
        self.offset_ns = None

    def observe(self, board_us: int, host_rx_ns: int) -> int:
        """Add one (board time, host receive time) pair; returns the sample's host time."""
        off = int(host_rx_ns) - int(board_us) * 1000
        q = self._q
        while q and q[-1][1] >= off:
            q.pop()
        q.append((int(host_rx_ns), off))
        while q[0][0] < host_rx_ns - self.window_ns:
            q.popleft()
        self.offset_ns = q[0][1]
        return self.to_host_ns(board_us)

    def to_host_ns(self, board_us: int) -> int:
        if self.offset_ns is None:
            raise PoseUnavailableError("board clock not mapped yet: no telemetry received")
        return int(board_us) * 1000 + self.offset_ns


@dataclass
class _State:
    p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    P: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    distance: float = 0.0


class Odometry:
    """Integrates telemetry into poses; thread-safe (fed by a reader thread, read by others)."""

    def __init__(
        self,
        kinematics: TrackKinematics,
        metres_per_tick: float,
        *,
        noise: OdometryNoise | None = None,
        max_speed: float = 5.0,
        history: int = 60_000,
        late_tolerance_s: float = 1.0,
        clock: BoardClock | None = None,
        initial_yaw: float = 0.0,
    ) -> None:
        self.kin = kinematics
        self.metres_per_tick = float(metres_per_tick)
        self.noise = noise or OdometryNoise()
        self.max_speed = max_speed
        self.late_tolerance_us = int(late_tolerance_s * 1e6)
        self.clock = clock or BoardClock()
        self.stats = OdometryStats()
        self._lock = threading.Lock()
        self._st = _State(yaw=initial_yaw)
        self._st.P[3, 3] = self._st.P[4, 4] = self.noise.tilt_noise**2
        self._last_ticks: tuple[int, int] | None = None
        self._last_board_us: int | None = None
        self._pending_reset = False
        self._dt_typ_us: float | None = None
        self._times: deque[int] = deque(maxlen=history)
        self._poses: deque[Pose] = deque(maxlen=history)

    # -- feeding -----------------------------------------------------------------------
    def notify_reset(self) -> None:
        """The board restarted (a HELLO arrived): counts and board clock restart at 0."""
        with self._lock:
            self._pending_reset = True

    def update(
        self,
        *,
        board_time_us: int,
        host_rx_ns: int,
        left_ticks: int,
        right_ticks: int,
        pitch: float | None = None,
        roll: float | None = None,
    ) -> Pose | None:
        """Integrate one telemetry sample; returns the new pose (None when the sample was dropped)."""
        with self._lock:
            return self._update(board_time_us, host_rx_ns, left_ticks, right_ticks, pitch, roll)

    def _rebaseline(self, P: np.ndarray, count_reset: bool) -> None:
        self._last_ticks = None
        if count_reset:
            self.stats.resets += 1
            self.clock.reset()
        P[0, 0] += self.noise.reset_position_var
        P[1, 1] += self.noise.reset_position_var

    def _update(self, board_us, host_rx_ns, lt, rt, pitch, roll) -> Pose | None:
        st = self._st
        board_us = int(board_us)
        if self._pending_reset:
            self._pending_reset = False
            self._rebaseline(st.P, count_reset=True)
            self._last_board_us = None
        elif self._last_board_us is not None and board_us <= self._last_board_us:
            if self._last_board_us - board_us <= self.late_tolerance_us:
                self.stats.late += 1
                return None
            self._rebaseline(st.P, count_reset=True)  # the board clock restarted: a reset we were not told about
            self._last_board_us = None
        t_ns = self.clock.observe(board_us, host_rx_ns)
        dt_us = None if self._last_board_us is None else board_us - self._last_board_us
        if dt_us is not None:
            # typical period: follows a faster rate at once, a slower one slowly; a step well beyond it is a gap
            if self._dt_typ_us is None or dt_us < self._dt_typ_us:
                self._dt_typ_us = float(dt_us)
            elif dt_us > 2.5 * self._dt_typ_us:
                self.stats.gaps += 1
            else:
                self._dt_typ_us += 0.01 * (dt_us - self._dt_typ_us)
        new_pitch = st.pitch if pitch is None else float(pitch)
        new_roll = st.roll if roll is None else float(roll)
        v = omega = 0.0
        if self._last_ticks is not None and dt_us is not None:
            dl_t = wrap_i32_delta(lt, self._last_ticks[0])
            dr_t = wrap_i32_delta(rt, self._last_ticks[1])
            if abs(int(lt) - int(self._last_ticks[0])) > _TWO31 or abs(int(rt) - int(self._last_ticks[1])) > _TWO31:
                self.stats.wraps += 1
            dl, dr = dl_t * self.metres_per_tick, dr_t * self.metres_per_tick
            limit = self.max_speed * 2 * dt_us * 1e-6 + 0.05
            if max(abs(dl), abs(dr)) > limit:
                self.stats.discontinuities += 1
                self._rebaseline(st.P, count_reset=False)
            else:
                d, dpsi_body = self.kin.displacement(dl, dr)
                self._integrate(d, dpsi_body, new_pitch, new_roll)
                dt = max(dt_us, 1) * 1e-6
                v, omega = d / dt, dpsi_body / dt
        st.pitch, st.roll = new_pitch, new_roll
        self._last_ticks = (int(lt), int(rt))
        self._last_board_us = board_us
        self.stats.samples += 1
        pose = Pose(
            t_ns=t_ns,
            T_world_base=self._matrix(),
            covariance=st.P.copy(),
            distance=st.distance,
            board_time_us=board_us,
            v=v,
            omega=omega,
        )
        if self._times and t_ns <= self._times[-1]:
            # a clock re-map (reset) can step host time back by the transport delay; keep the history monotonic
            t_ns = self._times[-1] + 1
            pose = Pose(**{**pose.__dict__, "t_ns": t_ns})
        self._times.append(t_ns)
        self._poses.append(pose)
        return pose

    def _integrate(self, d: float, dpsi_body: float, new_pitch: float, new_roll: float) -> None:
        st = self._st
        n = self.noise
        cos_p = max(math.cos(st.pitch), 0.05)
        dpsi = dpsi_body * math.cos(st.roll) / cos_p
        psi_m = st.yaw + 0.5 * dpsi
        th_m = 0.5 * (st.pitch + new_pitch)
        cpsi, spsi, cth, sth = math.cos(psi_m), math.sin(psi_m), math.cos(th_m), math.sin(th_m)
        u = np.array([cpsi * cth, spsi * cth, -sth])
        F = np.eye(6)
        F[0:3, 5] = d * np.array([-spsi * cth, cpsi * cth, 0.0])
        F[0:3, 4] = d * np.array([-cpsi * sth, -spsi * sth, -cth])
        G = np.zeros((6, 2))
        G[0:3, 0] = u
        G[5, 1] = 1.0
        Q = np.diag([n.distance_noise**2 * abs(d), n.turn_noise**2 * abs(dpsi) + n.heading_drift**2 * abs(d)])
        P = F @ st.P @ F.T + G @ Q @ G.T
        # roll and pitch are measured by the tilt sensor every step
        P[3, :] = P[:, 3] = 0.0
        P[4, :] = P[:, 4] = 0.0
        P[3, 3] = P[4, 4] = n.tilt_noise**2
        st.P = 0.5 * (P + P.T)
        st.p = st.p + d * u
        st.yaw = math.atan2(math.sin(st.yaw + dpsi), math.cos(st.yaw + dpsi))
        st.distance += abs(d)

    def _matrix(self) -> np.ndarray:
        st = self._st
        T = np.eye(4)
        T[:3, :3] = rpy_to_matrix(st.roll, st.pitch, st.yaw)
        T[:3, 3] = st.p
        return T

    # -- reading -----------------------------------------------------------------------
    def latest(self) -> Pose | None:
        """The newest pose (None before the first sample)."""
        with self._lock:
            return self._poses[-1] if self._poses else None

    def history(self) -> list[Pose]:
        """All poses kept (oldest first)."""
        with self._lock:
            return list(self._poses)

    def set_pose(self, T_world_base: np.ndarray) -> None:
        """Re-anchor the odometry (e.g. start of a route); covariance restarts at zero."""
        T = np.asarray(T_world_base, dtype=float)
        with self._lock:
            st = self._st
            st.p = T[:3, 3].copy()
            st.yaw = math.atan2(T[1, 0], T[0, 0])
            st.P = np.zeros((6, 6))
            st.P[3, 3] = st.P[4, 4] = self.noise.tilt_noise**2

    def pose_at(self, t_ns: int, *, max_extrapolation_s: float = 0.05) -> Pose:
        """The pose at host monotonic time ``t_ns``, interpolated between telemetry samples.

        Past the newest sample it extrapolates at constant twist for at most
        ``max_extrapolation_s``; before the oldest kept sample, or further ahead, it raises
        :class:`PoseUnavailableError`.
        """
        with self._lock:
            if not self._poses:
                raise PoseUnavailableError("no odometry yet: no telemetry received from the host board")
            times = self._times
            t_ns = int(t_ns)
            if t_ns < times[0]:
                raise PoseUnavailableError(
                    f"time {t_ns} ns is {(times[0] - t_ns) / 1e6:.1f} ms before the oldest odometry sample"
                )
            if t_ns >= times[-1]:
                last = self._poses[-1]
                ahead = (t_ns - times[-1]) * 1e-9
                if ahead > max_extrapolation_s:
                    raise PoseUnavailableError(
                        f"time {t_ns} ns is {ahead * 1e3:.1f} ms after the newest odometry sample "
                        f"(limit {max_extrapolation_s * 1e3:.0f} ms): telemetry stalled?"
                    )
                if ahead == 0:
                    return last
                return _extrapolate(last, ahead, t_ns)
            i = bisect.bisect_right(times, t_ns)  # times[i-1] <= t < times[i]
            a, b = self._poses[i - 1], self._poses[i]
        u = (t_ns - a.t_ns) / (b.t_ns - a.t_ns)
        return _interpolate(a, b, u, t_ns)


def _interpolate(a: Pose, b: Pose, u: float, t_ns: int) -> Pose:
    T = np.eye(4)
    q = slerp(matrix_to_quat(a.T_world_base[:3, :3]), matrix_to_quat(b.T_world_base[:3, :3]), u)
    T[:3, :3] = quat_to_matrix(q)
    T[:3, 3] = (1 - u) * a.T_world_base[:3, 3] + u * b.T_world_base[:3, 3]
    bt = None
    if a.board_time_us is not None and b.board_time_us is not None:
        bt = round(a.board_time_us + u * (b.board_time_us - a.board_time_us))
    return Pose(
        t_ns=t_ns,
        T_world_base=T,
        covariance=(1 - u) * a.covariance + u * b.covariance,
        distance=(1 - u) * a.distance + u * b.distance,
        board_time_us=bt,
        v=(1 - u) * a.v + u * b.v,
        omega=(1 - u) * a.omega + u * b.omega,
    )


def _extrapolate(last: Pose, dt: float, t_ns: int) -> Pose:
    R = last.T_world_base[:3, :3]
    dyaw = last.omega * dt
    c, s = math.cos(dyaw), math.sin(dyaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = R @ Rz
    T[:3, 3] = last.T_world_base[:3, 3] + R[:, 0] * last.v * dt
    return Pose(
        t_ns=t_ns,
        T_world_base=T,
        covariance=last.covariance,
        distance=last.distance + abs(last.v) * dt,
        board_time_us=None if last.board_time_us is None else last.board_time_us + round(dt * 1e6),
        v=last.v,
        omega=last.omega,
        extrapolated=True,
    )
