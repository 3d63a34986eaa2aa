"""Motion priors for registration: wheel odometry, constant velocity, or none.

A prior says where the body moved between two frames and how sure it is: a body-frame
increment ``T_prev_cur`` with a 6x6 covariance in ``(v, w)`` order. Registration uses the
increment as its initial guess and the covariance as a Gaussian factor, so the geometry
decides where it constrains the motion and the prior where it does not.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .errors import InputDataError
from .trajectory import Trajectory, invert, rotation_angle, se3_exp, se3_log

__all__ = [
    "ConstantVelocityConfig",
    "ConstantVelocityPrior",
    "MotionPrior",
    "NoPrior",
    "OdometryNoise",
    "OdometryPrior",
    "PriorIncrement",
    "PriorKind",
    "SlipCalibration",
    "TiltBias",
    "TiltBiasConfig",
    "TurnRatio",
    "describe_pivot_turn",
    "describe_tilt_bias",
    "estimate_tilt_bias",
    "pivot_turn_ratio",
    "steering_hint",
]

PriorKind = Literal["auto", "odometry", "constant-velocity", "none"]
"""``auto``: the wheel odometry when the input carries it, else constant velocity."""


@dataclass(frozen=True)
class PriorIncrement:
    """A predicted body-frame motion and its covariance (None: no information, guess only)."""

    T: np.ndarray  # 4x4, T_prev_cur
    covariance: np.ndarray | None  # 6x6 (v, w)
    #: absolute attitude at t_cur in the world frame (odometry whose roll/pitch come from a tilt sensor):
    #: gravity is observable, so roll and pitch need not drift with the registration
    T_world_abs: np.ndarray | None = None
    tilt_sigma: float | None = None  # rad

    def information(self) -> np.ndarray:
        if self.covariance is None:
            return np.zeros((6, 6))
        return np.linalg.inv(self.covariance)


class MotionPrior(Protocol):
    """Anything that predicts the body motion between two frame times."""

    kind: str

    def increment(self, t_prev: float, t_cur: float, last_increment: np.ndarray | None, last_dt: float | None):
        """The :class:`PriorIncrement` from ``t_prev`` to ``t_cur``."""
        ...


#: rad: an increment that turns more than this is a pivot on the spot; the yaw scale learned on the
#: roadway's curves is neither applied to it nor learned from it (skid-steer slip depends on the turn rate)
PIVOT = 0.5


@dataclass(frozen=True, kw_only=True)
class OdometryNoise:
    """Wheel-odometry error model per increment: grows with distance and with turning.

    Tracks slip mostly along the direction of travel, and skid-steering makes the yaw rate
    the least trustworthy; roll and pitch come from the chassis' contact with the floor.
    """

    along: float = field(default=0.05, metadata={"ge": 0.0, "le": 1.0, "doc": "std per metre travelled (slip)"})
    lateral: float = field(default=0.02, metadata={"ge": 0.0, "le": 1.0, "doc": "std per metre travelled"})
    vertical: float = field(default=0.02, metadata={"ge": 0.0, "le": 1.0, "doc": "std per metre travelled"})
    tilt_per_m: float = field(default=0.01, metadata={"unit": "rad/m", "ge": 0.0, "le": 1.0})
    yaw_per_rad: float = field(default=0.10, metadata={"ge": 0.0, "le": 2.0, "doc": "yaw std per radian turned"})
    yaw_per_m: float = field(default=0.02, metadata={"unit": "rad/m", "ge": 0.0, "le": 1.0})
    trans_per_rad: float = field(
        default=0.02,
        metadata={"unit": "m/rad", "ge": 0.0, "le": 1.0, "doc": "horizontal std per radian turned (a pivot scrubs)"},
    )
    floor_trans: float = field(default=0.002, metadata={"unit": "m", "gt": 0.0, "le": 1.0})
    floor_rot: float = field(default=0.002, metadata={"unit": "rad", "gt": 0.0, "le": 1.0})
    tilt_sigma: float = field(
        default=0.01,
        metadata={"unit": "rad", "ge": 0.0, "le": 1.0, "doc": "absolute roll/pitch std of the odometry (0 = unused)"},
    )

    def covariance(self, T_inc: np.ndarray) -> np.ndarray:
        xi = se3_log(T_inc)
        d = float(np.linalg.norm(xi[:3]))
        th = float(np.linalg.norm(xi[3:]))
        std = np.array(
            [
                self.floor_trans + self.along * d + self.trans_per_rad * th,
                self.floor_trans + self.lateral * d + self.trans_per_rad * th,
                self.floor_trans + self.vertical * d,
                self.floor_rot + self.tilt_per_m * d,
                self.floor_rot + self.tilt_per_m * d,
                self.floor_rot + self.yaw_per_rad * th + self.yaw_per_m * d,
            ]
        )
        return np.diag(std**2)


@dataclass(frozen=True, kw_only=True)
class SlipCalibration:
    """Online calibration of the odometry against ICP where the geometry constrains the motion.

    Tracks slip, so the encoders' travel exceeds the ground travel by a few percent, and a
    skid-steer on a soft floor turns at a fraction of the rate its effective gauge predicts.
    Two scalar Kalman states learn the ratios ``scale = true travel / odometry travel`` and
    ``yaw_scale = true turn / odometry turn`` from frames whose ICP information pins them down.
    """

    enabled: bool = True
    scale_sigma: float = field(default=0.10, metadata={"ge": 0.0, "le": 1.0, "doc": "initial std of the scale"})
    scale_walk: float = field(
        default=0.003, metadata={"unit": "1/sqrt(m)", "ge": 0.0, "le": 1.0, "doc": "scale random walk per metre"}
    )
    yaw_scale_sigma: float = field(default=0.5, metadata={"ge": 0.0, "le": 2.0, "doc": "initial std of the yaw scale"})
    yaw_scale_walk: float = field(
        default=0.05, metadata={"unit": "1/sqrt(rad)", "ge": 0.0, "le": 2.0, "doc": "per radian the odometry turns"}
    )
    gate_sigma: float = field(
        default=4.0, metadata={"gt": 0.0, "doc": "an innovation beyond this inflates the state instead of pulling it"}
    )
    min_scale: float = field(default=0.5, metadata={"gt": 0.0, "le": 1.0})
    max_scale: float = field(default=1.5, metadata={"ge": 1.0})


class _ScalarKalman:
    """``z = x h + noise``: a ratio between two measured increments, with a random walk."""

    def __init__(self, sigma: float, lo: float, hi: float, gate: float):
        self.x, self.P, self.lo, self.hi, self.gate = 1.0, sigma**2, lo, hi, gate
        self.P0 = sigma**2
        self.updates = 0

    def update(self, z: float, h: float, R: float) -> None:
        S = h * h * self.P + R
        y = z - self.x * h
        widen = 0.0
        if y * y > self.gate**2 * S:
            # inconsistent: the state is wrong or the frame is. Weight this frame down (Huber: it moves the
            # state by at most ~gate sigma) and widen the state after it, so consistent frames re-converge fast
            R = max(R, 1e-30) * y * y / (self.gate**2 * S)
            S = h * h * self.P + R
            widen = min((y / h) ** 2 / self.gate**2, self.P0)
        K = self.P * h / S
        self.x = min(self.hi, max(self.lo, self.x + K * y))
        self.P = self.P * (1.0 - K * h) + widen
        self.updates += 1


class OdometryPrior:
    """Increments of a timestamped odometry trajectory ``T_odom_base``, interpolated at frame times.

    ``covariances`` (N, 6, 6), when the source recorded them, are cumulative pose
    covariances; the increment's covariance is then their growth between the two times
    (clipped to the model's floor). Without them the :class:`OdometryNoise` model is used.

    Slip calibration (:class:`SlipCalibration`, on by default). After each registration the
    pipeline calls :meth:`observe` with the estimated increment and the ICP's own information.
    In a frame whose geometry constrains the along-track direction, the ICP marginal variance
    of ``v_x`` is small and the ratio estimated-travel / odometry-travel is a good measurement
    of the slip; in a featureless frame that variance is huge and the state does not move (an
    information-weighted update, not a switch). The prior then hands out the odometry
    increment with its translation multiplied by ``scale`` and its body-z rotation by
    ``yaw_scale``, and its covariance grows by what the two states do not know:
    ``(d * sigma_scale)^2`` along track and ``(theta_z * sigma_yaw_scale)^2`` in yaw. So in the
    featureless span the along-axis motion is slip-corrected odometry; the yaw of an odometry
    that over-turns on a soft floor is trusted only once ICP has confirmed its scale, and a
    yaw innovation beyond ``gate_sigma`` (a prior inconsistent with ICP in a constrained frame)
    widens the state instead of being followed.
    """

    kind = "odometry"

    def __init__(
        self,
        odometry: Trajectory,
        noise: OdometryNoise = OdometryNoise(),
        covariances=None,
        calibration: SlipCalibration | None = SlipCalibration(),
    ):
        if len(odometry) < 2:
            raise InputDataError(f"odometry prior: expected at least 2 timestamped poses, found {len(odometry)}")
        self.odometry = odometry
        self.noise = noise
        self.covariances = None if covariances is None else np.asarray(covariances, dtype=float)
        if self.covariances is not None and self.covariances.shape != (len(odometry), 6, 6):
            raise InputDataError(
                f"odometry prior: expected {len(odometry)} 6x6 covariances, found shape {self.covariances.shape}"
            )
        c = calibration if calibration is not None and calibration.enabled else None
        self.calibration = c
        self.scale = None if c is None else _ScalarKalman(c.scale_sigma, c.min_scale, c.max_scale, c.gate_sigma)
        self.yaw_scale = None if c is None else _ScalarKalman(c.yaw_scale_sigma, 0.0, 2.0, c.gate_sigma)
        self._raw: dict[tuple[float, float], np.ndarray] = {}

    def _at(self, t: float) -> np.ndarray:
        """The odometry pose at ``t`` from its two bracketing samples (100 Hz odometry holds tens of
        thousands of poses: interpolating over all of them costs ~50 ms a call)."""
        times = self.odometry.times
        i = int(np.clip(np.searchsorted(times, t), 1, len(times) - 1))
        if times[0] - 1e-6 <= t <= times[-1] + 1e-6:
            return Trajectory(times[i - 1 : i + 1], self.odometry.poses[i - 1 : i + 1]).interpolate(t)
        return self.odometry.interpolate(t)  # outside the span: its one-line error

    def raw_increment(self, t_prev: float, t_cur: float) -> np.ndarray:
        """The odometry's own ``T_prev_cur`` (uncalibrated)."""
        return invert(self._at(t_prev)) @ self._at(t_cur)

    def increment(self, t_prev, t_cur, last_increment=None, last_dt=None) -> PriorIncrement:
        T = self.raw_increment(t_prev, t_cur)
        cov = self.noise.covariance(T)
        if self.covariances is not None:
            flat = self.covariances.reshape(len(self.odometry), -1).T
            ca = np.array([np.interp(t_prev, self.odometry.times, c) for c in flat])
            cb = np.array([np.interp(t_cur, self.odometry.times, c) for c in flat])
            grow = np.diag((cb - ca).reshape(6, 6))
            cov = np.diag(np.maximum(grow, np.diag(self.noise.covariance(np.eye(4)))))
            if rotation_angle(T) > PIVOT:  # a pivot: the robot's own model undersells its slip
                cov = np.maximum(cov, self.noise.covariance(T))
        if self.scale is not None and self.yaw_scale is not None:
            self._raw = {(t_prev, t_cur): T}
            xi = se3_log(T)
            d, th = float(np.linalg.norm(xi[:3])), float(xi[5])
            rot = Rotation.from_matrix(T[:3, :3]).as_rotvec()
            if abs(rot[2]) <= PIVOT:  # a pivot's slip is not a curve's, and its angle wraps at pi: left raw
                rot[2] *= self.yaw_scale.x
            Tc = np.eye(4)
            Tc[:3, :3] = Rotation.from_rotvec(rot).as_matrix()
            Tc[:3, 3] = T[:3, 3] * self.scale.x
            # the odometry's own noise is on its (scaled) travel; add what the states do not know
            cov = cov.copy()
            cov[0, 0] = cov[0, 0] * self.scale.x**2 + d**2 * self.scale.P
            cov[5, 5] = cov[5, 5] * max(self.yaw_scale.x, 0.1) ** 2 + th**2 * self.yaw_scale.P
            T = Tc
        tilt = self.noise.tilt_sigma or None
        Tb = self._at(t_cur) if tilt else None
        return PriorIncrement(T, cov, T_world_abs=Tb, tilt_sigma=tilt)

    def observe(self, t_prev: float, t_cur: float, T_estimated: np.ndarray, information_icp: np.ndarray) -> None:
        """Learn the slip from one registered increment (body frame) and the ICP information at it."""
        if self.scale is None or self.yaw_scale is None or self.calibration is None:
            return
        T_raw = self._raw.get((t_prev, t_cur))
        if T_raw is None:
            T_raw = self.raw_increment(t_prev, t_cur)
        L = np.asarray(information_icp, dtype=float)
        if not np.any(L):
            return
        cov = np.linalg.inv(L + 1e-9 * max(np.trace(L), 1e-9) * np.eye(6) + np.eye(6) * 1e-6)
        c = self.calibration
        d_raw = float(T_raw[0, 3])
        if abs(d_raw) > 1e-4:
            self.scale.P += c.scale_walk**2 * abs(d_raw)
            self.scale.update(float(T_estimated[0, 3]), d_raw, float(cov[0, 0]))
        th_raw = float(Rotation.from_matrix(T_raw[:3, :3]).as_rotvec()[2])
        if 1e-4 < abs(th_raw) <= PIVOT:
            self.yaw_scale.P += c.yaw_scale_walk**2 * abs(th_raw)
            self.yaw_scale.update(float(Rotation.from_matrix(T_estimated[:3, :3]).as_rotvec()[2]), th_raw,
                                  float(cov[5, 5]))  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class TiltBiasConfig:
    """Finding the tilt sensor's own bias from the places the robot stood on facing two ways.

    An inclinometer mounted 0.5° off reads every slope 0.5° wrong, in the body frame, so
    the error turns with the robot: forward and backward views of the same pile then disagree
    by twice the bias (1–3 cm at 2 m). Standing still on the same spot of floor at two
    headings ``phi`` apart (a look-back pivot, a return trip), the floor's slope seen in the
    body frame turns by ``phi`` while the bias does not, so the two readings separate them:
    ``[pitch, roll] = [[-u^T], [v^T]] s + b`` per stand (``u`` the heading, ``v`` its left, ``s``
    the floor's gradient there): two stands give four equations in ``s`` and ``b``, best
    conditioned at ``phi = pi``, and every stand on the spot joins them in one least-squares
    solve. Each spot is one estimate and the median over the spots is the bias; without any
    (a forward-only run) it is not observable and nothing is changed.

    Why spots and not pairs: a look-back stands three times on its spot (before, facing back,
    after), which makes two pairs sharing the stand facing back. If that stand rested on a
    stone or a sagging flipper arm, both pairs are off by the same amount and agree with each
    other, so their agreement is no evidence. Spots are independent patches of floor, and
    they are what ``min_spots`` counts and ``max_spread`` compares.
    """

    enabled: bool = True
    still_speed: float = field(default=0.01, metadata={"unit": "m/s", "gt": 0.0, "doc": "at most this is standing"})
    still_turn: float = field(
        default=0.05, metadata={"unit": "rad/s", "gt": 0.0, "doc": "a heading creeping in still stands on its spot"}
    )
    window: float = field(default=0.2, metadata={"unit": "s", "gt": 0.0, "doc": "speeds are measured over this"})
    min_still: float = field(default=0.5, metadata={"unit": "s", "gt": 0.0, "doc": "shortest stand used"})
    settle: float = field(
        default=0.25, metadata={"unit": "s", "ge": 0.0, "doc": "start of a stand left out (the tilt filter settling)"}
    )
    max_rocking: float = field(
        default=0.003,
        metadata={"unit": "rad", "gt": 0.0, "doc": "a stand whose tilt wanders more than this (median) is left out"},
    )
    max_distance: float = field(
        default=0.15, metadata={"unit": "m", "gt": 0.0, "doc": "stands this close to a spot's first stand are on it"}
    )
    min_turn: float = field(default=2.0, metadata={"unit": "rad", "gt": 0.0, "le": 3.1416})
    min_spots: int = field(
        default=2, metadata={"ge": 1, "doc": "fewer spots faced both ways: refused (none to check one against)"}
    )
    max_bias: float = field(
        default=0.05, metadata={"unit": "rad", "gt": 0.0, "doc": "an estimate beyond this is refused, not applied"}
    )
    max_spread: float = field(
        default=0.003,
        metadata={"unit": "rad", "gt": 0.0, "doc": "spots disagreeing more (median deviation): refused, not applied"},
    )
    unlevelled_std: float = field(
        default=0.005,
        metadata={"unit": "rad", "ge": 0.0, "le": 0.5,
                  "doc": "a tilt sensor's bias before levelling (1 sigma): the gradient error of a run not levelled"},
    )  # fmt: skip


@dataclass(frozen=True)
class TiltBias:
    """A tilt sensor's bias (rad, the amount its pitch and roll read high) and its evidence."""

    pitch: float
    roll: float
    spots: int  # spots of floor stood on facing (about) opposite ways, one estimate each
    spread: float  # rad, median absolute deviation of the spots' estimates (both axes)

    def refusal(self, config: TiltBiasConfig) -> str | None:
        """Why this estimate should not be applied, or None. A few spots on a rough floor can
        disagree by more than the bias itself (the chassis settles differently at each stand)."""
        if self.spots < config.min_spots:
            return (f"{self.spots} spot(s) faced both ways, {config.min_spots} needed to check them against each"
                    " other (each look-back or return trip stands on one)")  # fmt: skip
        if max(abs(self.pitch), abs(self.roll)) > config.max_bias:
            return f"beyond {1e3 * config.max_bias:.0f} mrad: no mounting error is that large"
        if self.spread > config.max_spread:
            lim = 1e3 * config.max_spread
            return f"its {self.spots} spots disagree by {1e3 * self.spread:.1f} mrad (max {lim:.1f})"
        return None

    def as_dict(self, refused: str | None = None) -> dict:
        """For ``metrics.json``: status "removed", or "refused" with the reason."""
        out = {"status": "refused" if refused else "removed", "pitch_rad": self.pitch, "roll_rad": self.roll,
               "spots": self.spots, "spread_rad": self.spread}  # fmt: skip
        if refused:
            out["reason"] = refused
        return out

    def corrected(self, odometry: Trajectory) -> Trajectory:
        """``odometry`` with the bias taken out of its attitude and its path re-integrated.

        The odometry integrated each step's travel along the biased attitude (the bias times
        the distance went into z); each step's displacement is turned by the same correction
        the attitude gets. Increments within one heading stay what the wheels measured; those
        across a pivot lose the ``2 b d`` the bias put in when it turned with the body.
        """
        P = odometry.poses
        R = P[:, :3, :3]
        ypr = Rotation.from_matrix(R).as_euler("ZYX")  # the readings are pitch and roll: the yaw is the wheels'
        Rc = Rotation.from_euler("ZYX", ypr - [0.0, self.pitch, self.roll]).as_matrix()
        C = Rc @ np.swapaxes(R, 1, 2)  # world-frame correction at each sample
        dp = np.diff(P[:, :3, 3], axis=0)
        Cm = C[:-1]
        p = np.vstack([P[:1, :3, 3], P[:1, :3, 3] + np.cumsum(np.einsum("nij,nj->ni", Cm, dp), axis=0)])
        out = P.copy()
        out[:, :3, :3] = Rc
        out[:, :3, 3] = p
        return Trajectory(odometry.times.copy(), out)


def describe_tilt_bias(info: dict | None) -> tuple[str, str] | None:
    """(what was done, the evidence) of a ``metrics["tilt_bias"]`` entry, for summaries and the report;
    None when no estimate was attempted."""
    if not info:
        return None
    if info["status"] == "not observable":
        return "not observable", "no reversals (a look-back or a return trip gives some)"
    what = "removed" if info["status"] == "removed" else f"not applied ({info.get('reason', 'refused')})"
    # metrics written before the estimate went by spots counted pairs of stands
    n = f"{info['spots']} spots faced both ways" if "spots" in info else f"{info.get('pairs', '?')} pairs of stands"
    return what, f"pitch {1e3 * info['pitch_rad']:+.1f}, roll {1e3 * info['roll_rad']:+.1f} mrad ({n})"


def tilt_mount_hint(info: dict | None) -> str | None:
    """What to do with a removed ``metrics["tilt_bias"]`` estimate: it belongs in the sensor's mount
    (``sensors.tilt.mount.rpy``), which the robot's odometry takes out of every reading live."""
    if not info or info.get("status") != "removed":
        return None
    return (
        f"the tilt sensor reads pitch {info['pitch_rad']:+.4f}, roll {info['roll_rad']:+.4f} rad high: add"
        f" [{info['roll_rad']:+.4f}, {info['pitch_rad']:+.4f}, 0] to sensors.tilt.mount.rpy (roll, pitch, yaw)"
        " in the robot's config (a mount with yaw 0; a yawed one takes Ry(pitch) Rx(roll) in front of its"
        " rotation), and its live odometry no longer carries it"
    )


_Stand = tuple[np.ndarray, float, float, float]  # position, yaw, pitch, roll


def _stands(odometry: Trajectory, c: TiltBiasConfig) -> list[_Stand]:
    """``(position, yaw, pitch, roll)`` of each time the body stood still for ``min_still``."""
    t = odometry.times
    P = odometry.poses
    if len(t) < 3:
        return []
    ypr = Rotation.from_matrix(P[:, :3, :3]).as_euler("ZYX")
    yaw = np.unwrap(ypr[:, 0])
    # speeds over a window, not per sample: a held motor dithers by an encoder tick, and the
    # position loop creeps the heading in for a second after a pivot
    lo = np.clip(np.searchsorted(t, t - c.window / 2), 0, len(t) - 1)
    hi = np.clip(np.searchsorted(t, t + c.window / 2, side="right") - 1, 0, len(t) - 1)
    span = np.maximum(t[hi] - t[lo], 1e-9)
    speed = np.linalg.norm(P[hi, :3, 3] - P[lo, :3, 3], axis=1) / span
    turn = np.abs(yaw[hi] - yaw[lo]) / span
    still = (speed <= c.still_speed) & (turn <= c.still_turn) & (hi > lo)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(np.int8), [0]])))
    out = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):  # still over samples [a, b)
        if t[b - 1] - t[a] < c.min_still:
            continue
        keep = np.arange(a, b)[t[a:b] >= t[a] + c.settle]
        pitch, roll = np.median(ypr[keep, 1]), np.median(ypr[keep, 2])
        rocking = max(np.median(np.abs(ypr[keep, 1] - pitch)), np.median(np.abs(ypr[keep, 2] - roll)))
        if rocking > c.max_rocking:  # the wheels stand, the body does not (a pivot's tracks still hunting)
            continue
        out.append((P[keep, :3, 3].mean(axis=0), float(np.angle(np.exp(1j * ypr[keep, 0]).mean())), float(pitch),
                    float(roll)))  # fmt: skip
    return out


def estimate_tilt_bias(odometry: Trajectory, config: TiltBiasConfig = TiltBiasConfig()) -> TiltBias | None:
    """The tilt sensor's bias from the spots of floor stood on at headings ``min_turn`` or more
    apart (see :class:`TiltBiasConfig`); None when there is no such spot. Fewer than
    ``min_spots`` give an estimate that :meth:`TiltBias.refusal` refuses, so the report can
    still show what it was."""
    est = [_spot_bias(spot) for spot in _spots(_stands(odometry, config), config)]
    if not est:
        return None
    E = np.array(est)
    b = np.median(E, axis=0)
    spread = float(np.median(np.abs(E - b)))
    return TiltBias(float(b[0]), float(b[1]), len(E), spread)


def _spots(stands: list[_Stand], c: TiltBiasConfig) -> list[list[_Stand]]:
    """The stands grouped by spot, each spot faced at least two ways ``min_turn`` apart.

    A spot is the stands within ``max_distance`` of its first (in time) stand still unclaimed:
    at most ``2 max_distance`` across, so a run that stood often cannot chain metres of floor
    into one slope.
    """
    if len(stands) < 2:
        return []
    xy = np.array([s[0][:2] for s in stands])
    tree = cKDTree(xy)  # a long mission stands thousands of times
    free = np.ones(len(stands), dtype=bool)
    out = []
    for i in range(len(stands)):
        if not free[i]:
            continue
        members = [j for j in sorted(tree.query_ball_point(xy[i], c.max_distance)) if free[j]]
        free[members] = False
        yaw = np.array([stands[j][1] for j in members])
        if np.abs(np.angle(np.exp(1j * (yaw[:, None] - yaw[None, :])))).max() >= c.min_turn:
            out.append([stands[j] for j in members])
    return out


def _spot_bias(spot: list[_Stand]) -> np.ndarray:
    """(pitch, roll) bias from one spot's stands: least squares in the floor's gradient and the bias."""
    rows, rhs = [], []
    for _, y, pitch, roll in spot:
        u, v = (np.cos(y), np.sin(y)), (-np.sin(y), np.cos(y))
        rows += [[-u[0], -u[1], 1.0, 0.0], [v[0], v[1], 0.0, 1.0]]
        rhs += [pitch, roll]
    return np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0][2:]


@dataclass(frozen=True)
class TurnRatio:
    """How far the robot really turned in its pivots on the spot, per radian its odometry counted.

    A skid-steer's tracks slip sideways as it turns, and by how much depends on the turn rate
    and the floor: the config's ``geometry.steering_efficiency`` is right at one rate. Each
    pivot between two registered frames measures it at the pivot's rate: registered turn /
    odometry turn. The median over the pivots is the ratio; ``sigma`` its standard error (from
    the median absolute deviation; None below 3 pivots).
    """

    ratio: float
    sigma: float | None
    pivots: int

    def as_dict(self) -> dict:
        return {"ratio": self.ratio, "sigma": self.sigma, "pivots": self.pivots}


#: rad: a frame-to-frame turn of at least this (by the odometry) is a pivot for :func:`pivot_turn_ratio`
PIVOT_MEASURED = 1.0
#: m: an odometry step that turns about a point this close to the body's origin turns on the spot
PIVOT_RADIUS = 0.1


def _unwrapped_yaw(traj: Trajectory) -> np.ndarray:
    return np.unwrap(Rotation.from_matrix(traj.poses[:, :3, :3]).as_euler("ZYX")[:, 0])


def pivot_turn_ratio(
    odometry: Trajectory,
    registered: Trajectory,
    *,
    reliable: Sequence[bool] | np.ndarray | None = None,
    min_turn: float = PIVOT_MEASURED,
    on_the_spot: float = 0.9,
) -> TurnRatio | None:
    """The pivots' registered turn per odometry turn (see :class:`TurnRatio`); None without pivots.

    A pivot is a pair of consecutive registered frames between which the odometry (its dense
    samples, unwrapped, so a half turn is not confused with its negative) turned ``min_turn`` or
    more, ``on_the_spot`` of it on the spot (samples turning about a point within
    ``PIVOT_RADIUS``): a curve or a junction driven through between two sparse frames turns at
    another rate and slips differently. The registered turn is taken on the same branch as the
    odometry's. ``reliable`` (one per registered frame) leaves out pairs with a frame at either
    end the geometry did not pin down (there the registered pose is the prior's, and the ratio
    would come out 1 whatever the tracks did).
    """
    t = registered.times
    if reliable is not None and len(reliable) != len(t):
        raise ValueError(f"pivot_turn_ratio: {len(reliable)} reliability flags for {len(t)} registered frames")
    if len(t) < 2 or len(odometry) < 2:
        return None
    yaw = _unwrapped_yaw(odometry)
    dy = np.abs(np.diff(yaw))
    ds = np.linalg.norm(np.diff(odometry.poses[:, :3, 3], axis=0), axis=1)
    spot = np.concatenate([[0.0], np.cumsum(np.where(ds <= PIVOT_RADIUS * dy, dy, 0.0))])
    turned = np.concatenate([[0.0], np.cumsum(dy)])
    at = lambda c: np.diff(np.interp(t, odometry.times, c))  # noqa: E731  (per pair of frames)
    inside = (t >= odometry.times[0]) & (t <= odometry.times[-1])
    d_odo = at(yaw)
    d_reg = np.diff(_unwrapped_yaw(registered))
    d_reg = d_reg + 2 * np.pi * np.round((d_odo - d_reg) / (2 * np.pi))
    use = (np.abs(d_odo) >= min_turn) & (at(spot) >= on_the_spot * at(turned)) & inside[1:] & inside[:-1]
    if reliable is not None:
        ok = np.asarray(reliable, dtype=bool)
        use &= ok[1:] & ok[:-1]  # both ends: a look-back left at its prior spoils the pivot there and back
    if not use.any():
        return None
    r = d_reg[use] / d_odo[use]
    med = float(np.median(r))
    sigma = float(1.4826 * np.median(np.abs(r - med)) * 1.2533 / np.sqrt(len(r))) if len(r) >= 3 else None
    return TurnRatio(med, sigma, len(r))


def describe_pivot_turn(info: dict | None) -> str | None:
    """A ``metrics["pivot_turn"]`` entry as one phrase for summaries and the report."""
    if not info:
        return None
    pm = "" if info.get("sigma") is None else f" ± {info['sigma']:.4f}"
    return f"{info['ratio']:.4f}{pm} × what the odometry counted ({info['pivots']} pivot(s))"


def steering_hint(info: dict | None, steering_efficiency: float | None = None) -> str | None:
    """What to change in the robot's config so the live odometry counts pivots as they turned;
    None when the pivots agree with it (within 0.5 %, or within 3 sigma) or there is too little
    evidence (under 3 pivots)."""
    if not info or info.get("sigma") is None or info["pivots"] < 3:
        return None
    k, sg = info["ratio"], info["sigma"]
    if abs(k - 1.0) <= max(0.005, 3.0 * sg):
        return None
    how = f"multiply geometry.steering_efficiency by {k:.4f}"
    if steering_efficiency is not None:
        new = steering_efficiency * k
        if new > 1.0:  # no track turns faster than a no-slip one: the gauge is what is off
            how = f"set geometry.steering_efficiency to 1 and divide geometry.track_gauge by {new:.4f}"
        else:
            how += f" ({steering_efficiency:.4f} → {new:.4f})"
    return (
        f"the pivots turned {k:.4f} × what the odometry counted ({info['pivots']} pivots): {how} in the robot's"
        " config for its live odometry to count pivots at this rate right (curves, at other rates, slip differently)"
    )


@dataclass(frozen=True, kw_only=True)
class ConstantVelocityConfig:
    """How far the motion may depart from the last velocity in one frame (std at 30 Hz)."""

    sigma_trans: float = field(default=0.03, metadata={"unit": "m", "gt": 0.0, "le": 10.0})
    sigma_rot: float = field(default=0.03, metadata={"unit": "rad", "gt": 0.0, "le": 3.2})
    nominal_dt: float = field(default=1 / 30, metadata={"unit": "s", "gt": 0.0})


class ConstantVelocityPrior:
    """KISS-ICP's prior: the last estimated increment repeated (scaled to the time step)."""

    kind = "constant-velocity"

    def __init__(self, config: ConstantVelocityConfig = ConstantVelocityConfig()):
        self.config = config

    def increment(self, t_prev, t_cur, last_increment=None, last_dt=None) -> PriorIncrement:
        dt = max(t_cur - t_prev, 1e-6)
        if last_increment is None or not last_dt:
            T = np.eye(4)
        else:
            T = se3_exp(se3_log(last_increment) * (dt / last_dt))
        k = max(dt / self.config.nominal_dt, 1e-3)
        std = np.r_[[self.config.sigma_trans * k] * 3, [self.config.sigma_rot * k] * 3]
        return PriorIncrement(T, np.diag(std**2))


class NoPrior:
    """No motion information: start from the last pose and let the geometry decide alone."""

    kind = "none"

    def increment(self, t_prev, t_cur, last_increment=None, last_dt=None) -> PriorIncrement:
        return PriorIncrement(np.eye(4), None)
