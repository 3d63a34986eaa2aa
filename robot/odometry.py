"""3D tracked odometry: track encoders + tilt sensor -> SE(3) poses with covariance.

Model. Each telemetry sample gives the accumulated counts of the two track encoders and
the body pitch/roll from the tilt sensor. Over one step the tracks travel ``dl``, ``dr``
(m); the body moves ``d = (dl + dr)/2`` along its own x axis and turns ``d_psi_body =
(dr - dl) / effective_gauge`` about its own z axis. Pitch and roll come from the tilt
sensor through :class:`TiltFilter` (below), yaw is integrated: on a slope a body-z turn
changes the world heading by ``d_psi_body * cos(roll) / cos(pitch)``. The translation integrates
``d`` along the body x axis at the step's mid-heading and mid-pitch (exact for an arc of
constant curvature on a constant slope). ``T_world_base = [Rz(yaw) Ry(pitch) Rx(roll) | p]``
with REP-103 signs (pitch positive nose down, roll positive left side up).

Covariance. 6x6 over ``(x, y, z, roll, pitch, yaw)`` in the world frame (translation in
m, angles in rad). Per step the track distance gets a random-walk variance
``distance_noise^2 * |d|`` and the heading ``turn_noise^2 * |d_psi| + heading_drift^2 *
|d|``, propagated through the motion Jacobian; so it grows with distance and faster with
turning. Roll and pitch are the tilt filter's estimates: their variance and their
correlation with the position are carried through the fixed-gain update (:mod:`.tilt_filter`), so a
pitch error that persists (lag, an uncompensated acceleration) shows up in the z variance.

Tilt. Pitch and roll are the tilt sensor's readings less the acceleration the tracks measure,
gated and low-passed, taken back to the body through the sensor's mount: see :mod:`.tilt_filter`.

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
rotation, :func:`~robot.pose.interpolate_rotation`; linear for translation and covariance) at
any host time within the history.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np

from .config import rpy_xyz_to_matrix
from .errors import RobotError
from .kinematics import TrackKinematics
from .pose import Pose, PoseUnavailableError, extrapolate_pose, interpolate_pose
from .tilt_filter import TiltEstimator, TiltFilter, tilt_in_base

__all__ = [
    "BoardClock",
    "Odometry",
    "OdometryNoise",
    "OdometryStats",
    "rpy_to_matrix",
    "wrap_i32_delta",
]

_TWO32 = 1 << 32
_TWO31 = 1 << 31
_PITCH, _ROLL = 4, 3  # their rows in the covariance


def wrap_i32_delta(new: int, old: int) -> int:
    """``new - old`` for counters that wrap as signed 32-bit integers."""
    return ((int(new) - int(old) + _TWO31) % _TWO32) - _TWO31


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """3x3 rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` (the rotation block of the config's mount transform)."""
    return np.ascontiguousarray(rpy_xyz_to_matrix((0.0, 0.0, 0.0), (roll, pitch, yaw))[:3, :3])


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
    tilt_rejected: int = 0  # tilt readings refused by the plausibility gate (wall contact, bump)
    tilt_reacquired: int = 0  # times a long rejected run was accepted as a real tilt change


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
        tilt: TiltFilter | None = None,
        tilt_mount: np.ndarray | None = None,
    ) -> None:
        """``tilt``: how tilt readings become pitch and roll (default :class:`TiltFilter`);
        ``tilt_mount``: the sensor's ``R_base_sensor`` (3x3; None: on the body's axes)."""
        self.kin = kinematics
        self.metres_per_tick = float(metres_per_tick)
        self.noise = noise or OdometryNoise()
        self.max_speed = max_speed
        self.late_tolerance_us = int(late_tolerance_s * 1e6)
        self.clock = clock or BoardClock()
        self.stats = OdometryStats()
        self.tilt = tilt or TiltFilter()
        self._tilt = TiltEstimator(self.tilt)
        R = None if tilt_mount is None else np.array(tilt_mount, dtype=float)
        if R is not None and (
            R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0
        ):
            raise ValueError(f"odometry: tilt_mount must be a 3x3 rotation, got {R.tolist()}")
        self._R_base_tilt = None if R is None or np.allclose(R, np.eye(3)) else R
        self._tilt_bias = (0.0, 0.0)  # (pitch, roll) rad the body tilt still reads high (levelling)
        self._lock = threading.Lock()
        self._st = _State(yaw=initial_yaw)
        self._st.P[3, 3] = self._st.P[4, 4] = self.noise.tilt_noise**2
        self._last_ticks: tuple[int, int] | None = None
        self._last_board_us: int | None = None
        self._pending_reset = False
        self._dt_typ_us: float | None = None
        # WHY tuples: 60 000 Pose objects would all be tracked by the cyclic garbage collector, and
        # a full collection walks them holding the GIL, which the heartbeat thread waits out; a
        # tuple of numbers and arrays is untracked after its first collection
        self._times: deque[int] = deque(maxlen=history)
        self._poses: deque[tuple] = deque(maxlen=history)
        self._latest: Pose | None = None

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
        if pitch is not None and roll is not None:
            pitch, roll = self.body_tilt(pitch, roll)
        with self._lock:
            return self._update(board_time_us, host_rx_ns, left_ticks, right_ticks, pitch, roll)

    def body_tilt(self, pitch: float, roll: float) -> tuple[float, float]:
        """A tilt reading (the sensor's own pitch, roll) as the body's: through the sensor's mount,
        less the bias a levelling measured (:meth:`set_tilt_bias`)."""
        if self._R_base_tilt is not None:
            pitch, roll = tilt_in_base(pitch, roll, self._R_base_tilt)
        bp, br = self._tilt_bias
        return pitch - bp, roll - br

    @property
    def tilt_bias(self) -> tuple[float, float]:
        """(pitch, roll) rad taken out of every body tilt reading (0, 0 until a levelling sets it)."""
        return self._tilt_bias

    def set_tilt_bias(self, pitch: float, roll: float) -> None:
        """Take ``pitch``/``roll`` (rad, the amount the body tilt reads high) out of every reading from
        now on: what a levelling spin measured (``recon.levelling``). The past is not re-integrated;
        the recording says when it changed, and ``reconstruct`` takes the rest out."""
        if not (math.isfinite(pitch) and math.isfinite(roll)) or max(abs(pitch), abs(roll)) > 0.2:
            raise RobotError(f"tilt bias pitch {pitch}, roll {roll} rad: expected finite values within 0.2 rad")
        with self._lock:
            self._tilt_bias = (float(pitch), float(roll))

    def _rebaseline(self, P: np.ndarray, count_reset: bool) -> None:
        self._last_ticks = None
        self._tilt.reset_motion()
        if count_reset:
            self.stats.resets += 1
            self.clock.reset()
            self._tilt.readings.clear()  # their board times belong to the old clock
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
        v = omega = 0.0
        step: tuple[float, float] | None = None
        dt = 0.0 if dt_us is None else max(dt_us, 1) * 1e-6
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
                step = self.kin.displacement(dl, dr)
                v, omega = step[0] / dt, step[1] / dt
                self._tilt.motion(v, omega, dt)
        plans = self._tilt_plans(board_us, pitch, roll, abs(step[0]) if step else 0.0, dt)
        new_pitch, new_roll = plans[0][0], plans[1][0]
        if step is not None:
            self._integrate(step[0], step[1], new_pitch, new_roll)
        for (_value, accept, alpha, R, q), idx in zip(plans, (_PITCH, _ROLL), strict=True):
            self._tilt_covariance(idx, accept, alpha, R, q)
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
        self._poses.append(_pack(pose))
        self._latest = pose
        return pose

    def _tilt_plans(
        self, board_us: int, pitch: float | None, roll: float | None, dist: float, dt: float
    ) -> list[tuple[float, bool | None, float, float, float]]:
        """Per angle (pitch, roll): ``(new value, accept, gain, R, q)`` for :meth:`_tilt_covariance`.

        ``accept`` is True (filtered in), False (rejected: predicted only), None (no reading)
        or the string ``"snap"`` (first reading, or re-acquired after a long rejected run).
        """
        cfg, est, n = self.tilt, self._tilt, self.noise
        r0 = n.tilt_noise**2
        readings = est.reading(board_us, pitch, roll)
        corrections = est.corrections()
        alpha = 1.0 if cfg.time_constant <= 0 else 1.0 - math.exp(-dt / cfg.time_constant)
        q = cfg.terrain_noise**2 * dist
        out = []
        for k, idx in enumerate((_PITCH, _ROLL)):
            meas, corr = readings[k], corrections[k]
            if meas is None:
                out.append((est.value[k], None, 0.0, r0, q))
                continue
            z = float(meas) + corr
            R = r0 + (cfg.compensation_uncertainty * corr) ** 2
            if not est.known[k]:
                est.known[k], est.value[k] = True, z
                out.append((z, "snap", 1.0, R, q))
                continue
            innov = math.atan2(math.sin(z - est.value[k]), math.cos(z - est.value[k]))
            ok = True
            if cfg.max_rate is not None:
                sigma = math.sqrt(max(self._st.P[idx, idx], 0.0) + q + R)
                ok = abs(innov) <= cfg.max_rate * (dt + cfg.time_constant) + cfg.gate_sigma * sigma
            if ok:
                est.rejected_since[k] = None
                est.value[k] += alpha * innov
                out.append((est.value[k], True, alpha, R, q))
                continue
            self.stats.tilt_rejected += 1
            since = est.rejected_since[k]
            if since is None:
                est.rejected_since[k] = board_us
            elif board_us - since >= cfg.reacquire_s * 1e6:  # held that long: the body really moved
                self.stats.tilt_reacquired += 1
                est.rejected_since[k] = None
                est.value[k] = z
                out.append((z, "snap", 1.0, R, q))
                continue
            out.append((est.value[k], False, 0.0, R, q))
        return out

    def _tilt_covariance(self, idx: int, accept, alpha: float, R: float, q: float) -> None:
        """Fixed-gain update of one tilt angle's row/column of P (see "Tilt" in the module docstring)."""
        P = self._st.P
        P[idx, idx] += q
        if accept == "snap":
            P[idx, :] = P[:, idx] = 0.0
            P[idx, idx] = R
        elif accept:
            P[idx, :] *= 1.0 - alpha
            P[:, idx] *= 1.0 - alpha
            P[idx, idx] += alpha**2 * R
        P[idx, idx] = max(P[idx, idx], self.noise.tilt_noise**2)  # never better than the sensor's accuracy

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
        Gm = np.zeros((6, 2))
        Gm[0:3, 0] = u
        Gm[5, 1] = 1.0
        Q = np.diag([n.distance_noise**2 * abs(d), n.turn_noise**2 * abs(dpsi) + n.heading_drift**2 * abs(d)])
        P = F @ st.P @ F.T + Gm @ Q @ Gm.T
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
            return self._latest

    def history(self) -> list[Pose]:
        """All poses kept (oldest first)."""
        with self._lock:
            kept = list(self._poses)
        return [_unpack(p) for p in kept]

    def between(self, t0_ns: int, t1_ns: int) -> list[Pose]:
        """The poses kept with ``t0_ns <= t_ns <= t1_ns`` (oldest first)."""
        with self._lock:
            times = list(self._times)
            i, j = bisect.bisect_left(times, t0_ns), bisect.bisect_right(times, t1_ns)
            kept = list(self._poses)[i:j]
        return [_unpack(p) for p in kept]

    def set_pose(self, T_world_base: np.ndarray) -> None:
        """Re-anchor the odometry (e.g. start of a route); covariance restarts at zero."""
        T = np.asarray(T_world_base, dtype=float)
        with self._lock:
            st = self._st
            st.p = T[:3, 3].copy()
            st.yaw = math.atan2(T[1, 0], T[0, 0])
            tilt_var = st.P[3, 3], st.P[4, 4]  # pitch and roll stay the tilt filter's
            st.P = np.zeros((6, 6))
            st.P[3, 3], st.P[4, 4] = tilt_var

    def pose_at(self, t_ns: int, *, max_extrapolation_s: float = 0.05) -> Pose:
        """The pose at host monotonic time ``t_ns``, interpolated between telemetry samples.

        Past the newest sample it extrapolates at constant twist for at most
        ``max_extrapolation_s``; before the oldest kept sample, or further ahead, it raises
        :class:`PoseUnavailableError`.
        """
        with self._lock:
            if self._latest is None:
                raise PoseUnavailableError("no odometry yet: no telemetry received from the host board")
            times = self._times
            t_ns = int(t_ns)
            if t_ns < times[0]:
                raise PoseUnavailableError(
                    f"time {t_ns} ns is {(times[0] - t_ns) / 1e6:.1f} ms before the oldest odometry sample"
                )
            if t_ns >= times[-1]:
                last = self._latest
                ahead = (t_ns - times[-1]) * 1e-9
                if ahead > max_extrapolation_s:
                    raise PoseUnavailableError(
                        f"time {t_ns} ns is {ahead * 1e3:.1f} ms after the newest odometry sample "
                        f"(limit {max_extrapolation_s * 1e3:.0f} ms): telemetry stalled?"
                    )
                if ahead == 0:
                    return last
                return extrapolate_pose(last, ahead, t_ns)
            i = bisect.bisect_right(times, t_ns)  # times[i-1] <= t < times[i]
            a, b = _unpack(self._poses[i - 1]), _unpack(self._poses[i])
        u = (t_ns - a.t_ns) / (b.t_ns - a.t_ns)
        return interpolate_pose(a, b, u, t_ns)


_POSE_FIELDS = tuple(f.name for f in fields(Pose))


def _pack(p: Pose) -> tuple:
    """A pose as a plain tuple (what the history keeps; see ``Odometry.__init__``)."""
    return tuple(getattr(p, k) for k in _POSE_FIELDS)


def _unpack(t: tuple) -> Pose:
    return Pose(**dict(zip(_POSE_FIELDS, t, strict=True)))
