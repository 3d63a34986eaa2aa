"""Tracked-vehicle physics on the tunnel floor: tracks with slip, flippers, 3D body pose, tilt and range sensors.

Why this model: the odometry, the safety supervisor and the DC-motor twins need a vehicle whose
tracks slip the way real ones do (more when turning hard or pulling hard), whose body pitches
and rolls over the real floor, and which is cheap enough to step at 1 kHz in Python faster
than real time. The planar kinematics are integrated every step with scalar maths; the body's
contact with the floor is solved every ``contact_period`` (5 ms) from the analytic floor
height; the range sensor ray-casts at most every ``range_period`` (10 ms).

Frames and sign conventions (REP-103)
-------------------------------------
* ``base``: origin at the centre of the track contact patch, on the bottom plane of the
  tracks; x forward, y left, z up. ``T_world_base`` maps base points into the world.
* Attitude is yaw-pitch-roll, ``R = Rz(yaw) Ry(pitch) Rx(roll)``: pitch > 0 is **nose down**,
  roll > 0 is **left side up** (right-hand rules about y and x).
* Flipper angle 0: arm horizontal, pointing away from the body (front arms forward, rear arms
  back); positive raises the tip, negative lowers it (−90° points down and lifts the body).
  Order everywhere: (front_left, front_right, rear_left, rear_right). Arms pivot at the
  sprocket axles, x = ±track_length/2, height = sprocket_radius.
* Sprocket speeds (rad/s, after the gearbox) are positive for forward travel on both sides.

Slip model
----------
1. **Longitudinal (traction) slip**, Janosi–Hanamoto shear: a track of contact length L on a
   floor of shear modulus K delivers ``F = μN·(1 − K/(iL)·(1 − exp(−iL/K)))`` at slip ratio
   ``i``. The force each track must deliver is grade + rolling resistance + inertia (shared)
   ± the skid-steer turning resistance ``M_r = μ_t·W·L/4`` (divided by the gauge); the
   normal load N per track includes lateral load transfer on a roll. Inverting gives ``i``:
   the track's ground speed is ``r·ω·(1 − i)`` when driving, ``r·ω·(1 + i)`` when braking.
   Slip therefore grows with load (slope, acceleration, turning).
2. **Turning (ICR) slip**: the tracks' instantaneous centres of rotation lie outside the
   tracks, ``y_ICR = ±B/(2η)``; the yaw rate is ``η·(u_R − u_L)/B``. ``η`` falls with the
   turn rate: ``η = η_ref − turn_slip_gain·(|ω_ideal| − ref_turn_rate)``, clipped to
   ``[min_steering_efficiency, 1]``. ``η_ref`` is calibrated at construction so that an in-place
   turn at ``ref_turn_rate`` on a flat floor has a total turn efficiency (ICR × traction) equal
   to ``steering_efficiency`` — the number the robot config calls measured.
3. Reported slip per track: ``1 − (ground speed of the track line)/(track surface speed)``.

   The turning resistance is Coulomb friction regularised by the lateral sliding speed at the
   track ends (``slide_speed``), and slip may slow a turn but never reverse it.

At rest
-------
Rolling resistance is friction, not a load: the motors get it from :meth:`TrackedVehicle.rolling_friction`
(while rolling, the share of F above; from rest, ``rolling_breakaway`` of the weight), and it
stops a track but never drives it. With the gearboxes' own static friction (``motor.py``) an
unpowered chassis stays exactly where it is on grades up to about the breakaway (0.06 by
default) whatever its mass, and rolls back on steeper ones; the grade, the turning resistance and
the inertia stay signed loads (:meth:`TrackedVehicle.load_torque`).

Bounds the tests hold the model to (flat floor, default parameters): straight drive
0.5–1 m/s: ``v/(r·ω)`` in [0.98, 1.0], yaw rate < 1e-3 rad/s; in-place turn at an ideal
1 rad/s: yaw rate / ideal in [0.75, 0.85] (0.80 nominal); turn efficiency falls as the turn
rate rises; any arc (0.1–1 m/s, |ideal turn| 0.05–0.8 rad/s): yaw rate / ideal in [0.5, 1]
and speed in [0.9 v, v]; on a 0.2 rad grade the climbing slip exceeds the flat one and
stays below 0.1.

Not simulated: tipping over (the pose is the static rest pose on the floor), sideways sliding
on cross slopes, dynamics of the body on its suspension (the pose is low-pass filtered with
``pose_time_constant`` instead). Collisions with walls, props and obstacles stop the body
(the tracks then spin in place at full slip and the load torque rises to the traction limit).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from itertools import combinations
from typing import TYPE_CHECKING

import numpy as np

from ..typed_yaml import from_mapping, param
from .errors import SimError

if TYPE_CHECKING:
    from .groundtruth import GroundTruthSample
    from .world import TunnelWorld

__all__ = ["FLIPPER_NAMES", "TrackedVehicle", "VehicleParams"]

G = 9.80665
FLIPPER_NAMES = ("front_left", "front_right", "rear_left", "rear_right")


@dataclass(frozen=True, kw_only=True)
class VehicleParams:
    """Mechanics and sensors of the tracked chassis (defaults = configs/tunnelbot.yaml)."""

    track_gauge: float = param(default=0.50, unit="m", gt=0.05, le=3.0)
    steering_efficiency: float = param(default=0.80, gt=0.1, le=1.0, doc="total turn efficiency at ref_turn_rate")
    ref_turn_rate: float = param(default=1.0, unit="rad/s", gt=0.0, le=10.0)
    turn_slip_gain: float = param(default=0.05, unit="s/rad", ge=0.0, le=1.0, doc="η loss per rad/s of turn rate")
    min_steering_efficiency: float = param(default=0.4, gt=0.05, le=1.0)
    sprocket_radius: float = param(default=0.085, unit="m", gt=0.005, le=0.5)
    track_length: float = param(default=0.65, unit="m", gt=0.05, le=5.0, doc="ground contact of one track")
    flipper_length: float = param(default=0.30, unit="m", gt=0.01, le=2.0, doc="pivot to tip")
    flipper_tip_radius: float = param(default=0.04, unit="m", ge=0.0, le=0.5)
    flipper_min_angle: float = param(default=-1.5708, unit="rad", ge=-math.pi, le=math.pi)
    flipper_max_angle: float = param(default=1.5708, unit="rad", ge=-math.pi, le=math.pi)
    flipper_mass: float = param(default=3.0, unit="kg", ge=0.0, le=200.0)
    body_length: float = param(default=0.80, unit="m", gt=0.05, le=5.0)
    body_width: float = param(default=0.60, unit="m", gt=0.05, le=5.0)
    body_height: float = param(default=0.30, unit="m", gt=0.02, le=3.0)
    cg_height: float = param(default=0.20, unit="m", ge=0.0, le=2.0, doc="centre of mass above the track bottom")
    mass: float = param(default=65.0, unit="kg", gt=0.1, le=5000.0)
    traction: float = param(default=0.7, gt=0.05, le=2.0, doc="μ: peak tractive force / normal load")
    shear_modulus: float = param(default=0.008, unit="m", gt=1e-4, le=1.0, doc="Janosi–Hanamoto K (rubber on rock)")
    rolling_resistance: float = param(default=0.04, ge=0.0, le=0.5, doc="rolling force / normal load")
    rolling_breakaway: float = param(
        default=0.06, ge=0.0, le=0.5, doc="force / normal load to set a track at rest rolling (>= rolling_resistance)"
    )
    turning_friction: float = param(default=0.3, ge=0.0, le=2.0, doc="μ_t of the skid-steer resistance moment")
    slide_speed: float = param(default=0.02, unit="m/s", gt=1e-4, le=1.0, doc="regularises Coulomb friction")
    contact_period: float = param(default=0.005, unit="s", gt=0.0, le=0.1)
    pose_time_constant: float = param(default=0.02, unit="s", ge=0.0, le=1.0)
    tilt_noise_std: float = param(default=0.002, unit="rad", ge=0.0, le=0.5)
    tilt_bias_std: float = param(default=0.005, unit="rad", ge=0.0, le=0.5, doc="per-vehicle bias drawn from seed")
    tilt_accel_coupling: bool = param(default=True, doc="accelerometer tilt sees linear acceleration")
    range_xyz: tuple[float, float, float] = param(default=(0.40, 0.0, 0.20), unit="m", ge=-5.0, le=5.0)
    range_rpy: tuple[float, float, float] = param(default=(0.0, 0.0, 0.0), unit="rad", ge=-7.0, le=7.0)
    range_min: float = param(default=0.05, unit="m", ge=0.0, le=10.0)
    range_max: float = param(default=8.0, unit="m", gt=0.0, le=100.0)
    range_noise_std: float = param(default=0.01, unit="m", ge=0.0, le=1.0)
    range_period: float = param(default=0.01, unit="s", gt=0.0, le=1.0, doc="ray cast at most this often")
    range_dropout: float = param(default=0.0, ge=0.0, le=1.0, doc="probability a reading is missing")

    def validate(self, fail) -> None:
        if self.flipper_min_angle >= self.flipper_max_angle:
            fail(
                "flipper_min_angle",
                f"below flipper_max_angle ({self.flipper_max_angle:g})",
                f"{self.flipper_min_angle:g}",
            )
        if self.range_min >= self.range_max:
            fail("range_min", f"below range_max ({self.range_max:g} m)", f"{self.range_min:g} m")
        if self.rolling_breakaway < self.rolling_resistance:
            fail("rolling_breakaway", f">= rolling_resistance ({self.rolling_resistance:g})",
                 f"{self.rolling_breakaway:g}")  # fmt: skip
        if self.min_steering_efficiency > self.steering_efficiency:
            fail("min_steering_efficiency", f"<= steering_efficiency ({self.steering_efficiency:g})",
                 f"{self.min_steering_efficiency:g}")  # fmt: skip

    @classmethod
    def from_config(cls, geometry: object, **overrides: object) -> VehicleParams:
        """Take every field this class shares by name with ``geometry`` (e.g. the robot config's geometry)."""
        data = {}
        for name in cls.__dataclass_fields__:
            if hasattr(geometry, name):
                data[name] = getattr(geometry, name)
        data.update(overrides)
        return from_mapping(cls, data, source="vehicle params")


def _rot(yaw: float, pitch: float, roll: float) -> np.ndarray:
    cy, sy, cp, sp, cr, sr = (
        math.cos(yaw),
        math.sin(yaw),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(roll),
        math.sin(roll),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


class TrackedVehicle:
    """The chassis on the floor of a :class:`~.world.TunnelWorld`; step it at a fixed rate (1 kHz)."""

    def __init__(self, params: VehicleParams, world: TunnelWorld, *, seed: int, start_s: float = 0.0,
                 start_offset: float = 0.0) -> None:  # fmt: skip
        self.params = p = params
        self.world = world
        self._rng = np.random.default_rng([seed, 0x7E41C1E])
        self.tilt_bias = (float(self._rng.normal(0, p.tilt_bias_std)), float(self._rng.normal(0, p.tilt_bias_std)))
        # Janosi–Hanamoto table: traction ratio τ = F/(μN) as a function of slip i
        i = np.linspace(0.0, 1.0, 4001) ** 2
        with np.errstate(invalid="ignore", divide="ignore"):
            x = i * p.track_length / p.shear_modulus
            tau = np.where(i > 0, 1 - (1 - np.exp(-x)) / x, 0.0)
        self._jh_tau = tau.tolist()
        self._jh_i = i.tolist()
        self._tau_max = float(tau[-1])
        # body-frame contact points: 5 along each track bottom, then 2 per flipper (mid, tip)
        L, B = p.track_length, p.track_gauge
        xs = np.linspace(-L / 2, L / 2, 5)
        self._track_pts = np.array([[x, side * B / 2, 0.0] for side in (1, -1) for x in xs])
        self._flippers = (0.0, 0.0, 0.0, 0.0)
        self.flipper_at_limit = (False, False, False, False)
        self._triples = np.array(list(combinations(range(len(self._track_pts) + 8), 3)))
        # calibrate the ICR efficiency so the total flat in-place efficiency at ref_turn_rate equals the config's
        i_turn = self._slip_of(self._turn_force_ratio())
        self._eta_ref = min(1.0, p.steering_efficiency / max(1e-6, 1.0 - i_turn))
        # state
        if not 0.0 <= start_s <= world.length:
            raise SimError(f"vehicle start_s {start_s:g} m is outside the tunnel (0..{world.length:g} m)")
        T = world.centerline(start_s)
        self._yaw = float(world.heading(start_s))
        self._x = float(T[0, 3] - start_offset * math.sin(self._yaw))
        self._y = float(T[1, 3] + start_offset * math.cos(self._yaw))
        self._z = float(world.floor_height(self._x, self._y))
        self._pitch = 0.0
        self._roll = 0.0
        self.time = 0.0
        self.v = 0.0
        self.omega = 0.0
        self.accel = 0.0
        self.body_accel = 0.0
        self._vt_prev = 0.0
        self.distance_travelled = 0.0
        self.sprocket_angle = [0.0, 0.0]
        self.sprocket_speed = (0.0, 0.0)
        self.slip = (0.0, 0.0)
        self.blocked = False
        self._load = (0.0, 0.0)
        self._rolling = self._breakaway = (0.0, 0.0)
        self._flipper_load = (0.0, 0.0, 0.0, 0.0)
        self._next_contact = 0.0
        self._range_t = -math.inf
        self._range_true: float | None = None
        self._last_free = (self._x, self._y, self._yaw)
        self._target = self._solve_pose(iterations=8)
        self._z, self._pitch, self._roll = self._target[:3]
        self._T_base_range = np.eye(4)
        self._T_base_range[:3, :3] = _rot(p.range_rpy[2], p.range_rpy[1], p.range_rpy[0])
        self._T_base_range[:3, 3] = p.range_xyz
        if self.world.collides(*self._footprint_xy(self._x, self._y, self._yaw)).any():
            raise SimError(f"vehicle start pose at s={start_s:g} m, offset {start_offset:g} m collides with the world")

    # ---- pose ---------------------------------------------------------------------------------
    @property
    def pitch(self) -> float:
        return self._pitch

    @property
    def roll(self) -> float:
        return self._roll

    @property
    def yaw(self) -> float:
        return self._yaw

    @property
    def flipper_angles(self) -> tuple[float, float, float, float]:
        return self._flippers

    @property
    def T_world_base(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = _rot(self._yaw, self._pitch, self._roll)
        T[:3, 3] = (self._x, self._y, self._z)
        return T

    @property
    def path_s(self) -> float:
        """Arc length of the tunnel centreline abreast of the vehicle."""
        s, _ = self.world.project(np.array([self._x]), np.array([self._y]))
        return float(s[0])

    def _flipper_pts(self) -> np.ndarray:
        p = self.params
        L, B, r, l_, rt = p.track_length, p.track_gauge, p.sprocket_radius, p.flipper_length, p.flipper_tip_radius
        out = []
        for k, a in enumerate(self._flippers):
            sx = 1.0 if k < 2 else -1.0
            sy = 1.0 if k % 2 == 0 else -1.0
            tip = np.array([sx * (L / 2 + l_ * math.cos(a)), sy * B / 2, r + l_ * math.sin(a) - rt])
            base = np.array([sx * L / 2, sy * B / 2, 0.0])
            out.append(0.5 * (base + tip))
            out.append(tip)
        return np.array(out)

    def _contact_points(self) -> np.ndarray:
        return np.vstack([self._track_pts, self._flipper_pts()])

    def _solve_pose(self, iterations: int = 2) -> tuple[float, float, float, np.ndarray]:
        """Static rest pose (z, pitch, roll) on the floor: lowest centre of mass with all contacts above the floor.

        A small linear programme per iteration (linearised about the current attitude): its
        optimum is a vertex where three contact points touch, found by testing every triple.
        """
        pts = self._contact_points()
        cg = np.array([0.0, 0.0, self.params.cg_height])
        z, th, ph = self._z, self._pitch, self._roll
        active = np.zeros(len(pts), dtype=bool)
        for _ in range(iterations):
            R = _rot(self._yaw, th, ph)
            w = pts @ R.T
            terr = self.world.floor_height(self._x + w[:, 0], self._y + w[:, 1])
            st, ct, sp, cp = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
            x, y, zz = pts[:, 0], pts[:, 1], pts[:, 2]
            h0 = -st * x + ct * sp * y + ct * cp * zz
            A = -ct * x - st * sp * y - st * cp * zz
            Bc = ct * cp * y - ct * sp * zz
            c = terr - h0
            # every triple (i, j, k) of contacts: solve [1 A B][z dθ dφ]^T = c by Cramer's rule
            i, j, k = self._triples.T
            a1, a2, a3 = A[i], A[j], A[k]
            b1, b2, b3 = Bc[i], Bc[j], Bc[k]
            c1, c2, c3 = c[i], c[j], c[k]
            det = (a2 * b3 - a3 * b2) - (a1 * b3 - a3 * b1) + (a1 * b2 - a2 * b1)
            ok = np.abs(det) > 1e-9
            dsafe = np.where(ok, det, 1.0)
            z_ = (c1 * (a2 * b3 - a3 * b2) - a1 * (c2 * b3 - c3 * b2) + b1 * (c2 * a3 - c3 * a2)) / dsafe
            th_ = ((c2 * b3 - c3 * b2) - (c1 * b3 - c3 * b1) + (c1 * b2 - c2 * b1)) / dsafe
            ph_ = ((a2 * c3 - a3 * c2) - (a1 * c3 - a3 * c1) + (a1 * c2 - a2 * c1)) / dsafe
            sol = np.column_stack([z_, th_, ph_])
            lhs = sol[:, :1] + sol[:, 1:2] * A[None, :] + sol[:, 2:3] * Bc[None, :]
            feas = ok & np.all(lhs >= c[None, :] - 1e-7, axis=1)
            if not np.any(feas):
                break
            hc0 = -st * cg[0] + ct * cp * cg[2]
            Ac = -ct * cg[0] - st * cp * cg[2]
            Bcg = -ct * sp * cg[2]
            obj = sol[:, 0] + Ac * sol[:, 1] + Bcg * sol[:, 2] + hc0
            obj[~feas] = np.inf
            best = int(np.argmin(obj))
            dz, dth, dph = sol[best]
            dth = float(np.clip(dth, -0.15, 0.15))
            dph = float(np.clip(dph, -0.15, 0.15))
            z, th, ph = float(dz), th + dth, ph + dph
            lhs_best = z + dth * A + dph * Bc
            active = np.abs(lhs_best - c) < 1e-4
            if abs(dth) < 1e-7 and abs(dph) < 1e-7:
                break
        return z, th, ph, active

    def _footprint_xy(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        hx, hy = p.body_length / 2, p.body_width / 2
        bx = np.array([hx, hx, -hx, -hx, hx, -hx, 0.0, 0.0])
        by = np.array([hy, -hy, hy, -hy, 0.0, 0.0, hy, -hy])
        c, s = math.cos(yaw) * math.cos(self._pitch), math.sin(yaw) * math.cos(self._pitch)
        return x + c * bx - math.sin(yaw) * by, y + s * bx + math.cos(yaw) * by

    # ---- slip ---------------------------------------------------------------------------------
    def _slip_of(self, tau: float) -> float:
        """Janosi–Hanamoto slip ratio for a traction ratio |τ| (1 when beyond the peak)."""
        t = abs(tau)
        if t >= self._tau_max:
            return 1.0
        k = bisect.bisect_left(self._jh_tau, t)
        if k <= 0:
            return 0.0
        t0, t1 = self._jh_tau[k - 1], self._jh_tau[k]
        i0, i1 = self._jh_i[k - 1], self._jh_i[k]
        return i0 + (i1 - i0) * (t - t0) / (t1 - t0 if t1 > t0 else 1.0)

    def _turn_force_ratio(self) -> float:
        p = self.params
        W = p.mass * G
        Mr = p.turning_friction * W * p.track_length / 4
        return (Mr / p.track_gauge) / (p.traction * W / 2)

    def steering_eta(self, omega_ideal: float) -> float:
        """ICR turn efficiency η at an ideal (no-slip) turn rate."""
        p = self.params
        eta = self._eta_ref - p.turn_slip_gain * (abs(omega_ideal) - p.ref_turn_rate)
        return min(1.0, max(p.min_steering_efficiency, eta))

    # ---- stepping -----------------------------------------------------------------------------
    def step(self, dt: float, omega_left: float, omega_right: float,
             flipper_angles: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)) -> None:  # fmt: skip
        """Advance by ``dt`` seconds with sprocket speeds (rad/s) and the flipper arms' actual angles (rad)."""
        if not dt > 0.0:
            raise SimError(f"vehicle step: dt must be > 0 s, got {dt}")
        p = self.params
        lo, hi = p.flipper_min_angle, p.flipper_max_angle
        fl = tuple(min(hi, max(lo, float(a))) for a in flipper_angles)
        self.flipper_at_limit = tuple(a <= lo or a >= hi for a in fl)  # type: ignore[assignment]
        self._flippers = fl  # type: ignore[assignment]
        r, B = p.sprocket_radius, p.track_gauge
        self.sprocket_angle[0] += omega_left * dt
        self.sprocket_angle[1] += omega_right * dt
        self.sprocket_speed = (omega_left, omega_right)
        vl_t, vr_t = r * omega_left, r * omega_right
        # loads
        cth, sth, cph, sph = math.cos(self._pitch), math.sin(self._pitch), math.cos(self._roll), math.sin(self._roll)
        W = p.mass * G * cth * cph
        transfer = p.mass * G * cth * sph * p.cg_height / B
        n_l = max(0.0, W / 2 - transfer)
        n_r = max(0.0, W / 2 + transfer)
        v_sign = math.tanh((vl_t + vr_t) / 0.02)
        # grade and inertia are signed loads; rolling resistance is friction (held at rest: rolling_friction)
        F_signed = p.mass * self.accel - p.mass * G * sth
        F = F_signed + p.rolling_resistance * W * v_sign  # what the tracks deliver while rolling: sets their slip
        w_ideal = (vr_t - vl_t) / B
        # Coulomb turning resistance, regularised by the lateral sliding speed at the track ends (L/4·ω)
        Mr = p.turning_friction * W * p.track_length / 4 * math.tanh(w_ideal * p.track_length / 4 / p.slide_speed)
        f_l = F / 2 - Mr / B
        f_r = F / 2 + Mr / B
        load_l = F_signed / 2 - Mr / B
        load_r = F_signed / 2 + Mr / B
        cap_l, cap_r = p.traction * n_l, p.traction * n_r
        if self.blocked:
            if abs(vl_t) > 1e-9:
                f_l = load_l = cap_l * math.copysign(1.0, vl_t)
            if abs(vr_t) > 1e-9:
                f_r = load_r = cap_r * math.copysign(1.0, vr_t)
        u_l = self._ground_speed(vl_t, f_l, cap_l)
        u_r = self._ground_speed(vr_t, f_r, cap_r)
        self._load = (max(-cap_l, min(cap_l, load_l)) * r, max(-cap_r, min(cap_r, load_r)) * r)
        # the rolling part of F as friction on each track (the force the slip above is computed for); at rest
        # the breakaway holds each track
        rolling = 0.5 * p.rolling_resistance * W * abs(v_sign) * r
        breakaway = 0.5 * p.rolling_breakaway * W * r
        self._rolling = (rolling, rolling)
        self._breakaway = (breakaway, breakaway)
        # resistance is reactive: slip can slow a turn but never reverse or speed it up
        d_t, d_g = vr_t - vl_t, u_r - u_l
        if d_t * d_g < 0 or abs(d_g) > abs(d_t):
            mean = 0.5 * (u_l + u_r)
            d_g = 0.0 if d_t * d_g < 0 else d_t
            u_l, u_r = mean - d_g / 2, mean + d_g / 2
        v = 0.5 * (u_l + u_r)
        w_g = (u_r - u_l) / B
        omega = self.steering_eta(w_g) * w_g
        # integrate the plane pose
        nx = self._x + v * cth * math.cos(self._yaw) * dt
        ny = self._y + v * cth * math.sin(self._yaw) * dt
        nyaw = self._yaw + omega * cph / max(0.2, cth) * dt
        self.time += dt
        if self.blocked:
            v = omega = 0.0
        else:
            self._x, self._y, self._yaw = nx, ny, nyaw
        # inertia enters the slip through the (filtered) acceleration of the tracks, the input: using the
        # slip-affected body speed here would close an algebraic loop and oscillate
        vt = 0.5 * (vl_t + vr_t)
        k = min(1.0, dt / 0.02)
        self.accel += k * ((vt - self._vt_prev) / dt - self.accel)
        self._vt_prev = vt
        self.body_accel = (v - self.v) / dt
        self.v, self.omega = v, omega
        self.distance_travelled += abs(v) * dt
        self.slip = (self._slip_report(vl_t, v - omega * B / 2), self._slip_report(vr_t, v + omega * B / 2))
        if self.time + 1e-12 >= self._next_contact:
            self._contact_update(p.contact_period if self._next_contact > 0 else dt, vl_t, vr_t)
            self._next_contact = self.time + p.contact_period

    def _ground_speed(self, v_track: float, force: float, cap: float) -> float:
        if self.blocked:
            return 0.0
        if abs(v_track) < 1e-12 or cap <= 0:
            return 0.0
        i = self._slip_of(force / cap)
        if force * v_track >= 0:
            return v_track * (1.0 - i)
        return v_track * (1.0 + i)

    @staticmethod
    def _slip_report(v_track: float, v_ground: float) -> float:
        if abs(v_track) < 1e-6:
            return 0.0
        return 1.0 - v_ground / v_track

    def _contact_update(self, dt_c: float, vl_t: float, vr_t: float) -> None:
        # collisions: revert to the last free pose and hold there while pushing into the obstacle
        hit = bool(self.world.collides(*self._footprint_xy(self._x, self._y, self._yaw)).any())
        if hit:
            self._x, self._y, self._yaw = self._last_free
            # released when the commanded motion no longer pushes into the obstacle
            probe_t = 0.05
            v_cmd = 0.5 * (vl_t + vr_t)
            w_cmd = (vr_t - vl_t) / self.params.track_gauge
            px = self._x + v_cmd * probe_t * math.cos(self._yaw)
            py = self._y + v_cmd * probe_t * math.sin(self._yaw)
            self.blocked = bool(self.world.collides(*self._footprint_xy(px, py, self._yaw + w_cmd * probe_t)).any())
        else:
            if self.blocked:
                v_cmd = 0.5 * (vl_t + vr_t)
                w_cmd = (vr_t - vl_t) / self.params.track_gauge
                px = self._x + v_cmd * 0.05 * math.cos(self._yaw)
                py = self._y + v_cmd * 0.05 * math.sin(self._yaw)
                self.blocked = bool(self.world.collides(*self._footprint_xy(px, py, self._yaw + w_cmd * 0.05)).any())
            self._last_free = (self._x, self._y, self._yaw)
        z, th, ph, active = self._solve_pose(iterations=1)  # warm-started: converges over successive updates
        tc = self.params.pose_time_constant
        a = 1.0 if tc <= 0 else 1.0 - math.exp(-dt_c / tc)
        self._z += a * (z - self._z)
        self._pitch += a * (th - self._pitch)
        self._roll += a * (ph - self._roll)
        self._update_flipper_load(active)

    def _update_flipper_load(self, active: np.ndarray) -> None:
        p = self.params
        n_act = max(1, int(active.sum()))
        share = p.mass * G * math.cos(self._pitch) * math.cos(self._roll) / n_act
        nt = len(self._track_pts)
        out = []
        for k, a in enumerate(self._flippers):
            arm = p.flipper_mass * G * 0.5 * p.flipper_length * math.cos(a)  # gravity on the arm pulls it down
            ground = 0.0
            for j, frac in ((nt + 2 * k, 0.5), (nt + 2 * k + 1, 1.0)):
                if active[j]:
                    ground += share * frac * p.flipper_length * math.cos(a)  # floor pushes the arm up
            out.append(arm - ground)
        self._flipper_load = tuple(out)  # type: ignore[assignment]

    # ---- loads and sensors --------------------------------------------------------------------
    def load_torque(self) -> tuple[float, float]:
        """Signed torque (N·m) the ground applies at each sprocket, positive opposing forward rotation.

        Grade, turning resistance, the traction limit when blocked, and the body's inertia
        ``m·accel/2·r`` (``accel``: the filtered acceleration of the tracks). A motor model
        stepping at 1 ms is stabler with the inertia in its own J: subtract
        ``0.5·mass·sprocket_radius·accel`` from this and add :meth:`sprocket_inertia` to J.
        Rolling resistance is not in it: it opposes whatever motion there is and holds a track
        at rest, so it is :meth:`rolling_friction`.
        """
        return self._load

    def rolling_friction(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Rolling resistance (N·m, >= 0) at the (left, right) sprocket: (while rolling, breakaway from rest).

        Coulomb friction, not a load: it stops a track but never drives it, so an unpowered
        chassis stays put on a grade whose pull is below the breakaway (plus the gearboxes'
        own friction) instead of creeping down it.
        """
        return self._rolling, self._breakaway

    def sprocket_inertia(self) -> float:
        """Vehicle inertia reflected to one sprocket (kg·m²): half the mass at the sprocket radius.

        Add it to the drivetrain inertia in the motor model (and take the inertial part out of
        :meth:`load_torque`), which keeps the motor/vehicle loop stable at a 1 ms step.
        """
        return 0.5 * self.params.mass * self.params.sprocket_radius**2

    def flipper_load_torque(self) -> tuple[float, float, float, float]:
        """Torque (N·m) at each flipper joint opposing a positive (raising) rotation: arm weight minus floor support."""
        return self._flipper_load

    def tilt_true(self) -> tuple[float, float]:
        return self._pitch, self._roll

    def tilt_reading(self, rng: np.random.Generator) -> tuple[float, float]:
        """Tilt sensor (pitch, roll) in rad: truth + fixed bias + white noise (+ acceleration if coupled)."""
        p = self.params
        pitch = self._pitch + self.tilt_bias[0] + rng.normal(0.0, p.tilt_noise_std)
        roll = self._roll + self.tilt_bias[1] + rng.normal(0.0, p.tilt_noise_std)
        if p.tilt_accel_coupling:
            pitch -= self.accel / G
            roll += self.v * self.omega / G
        return float(pitch), float(roll)

    def range_true(self) -> float | None:
        """True distance (m) from the range sensor along its axis to the world; None beyond max range."""
        if self.time - self._range_t >= self.params.range_period or self._range_t > self.time:
            T = self.T_world_base @ self._T_base_range
            t, _ = self.world.raycast(T[:3, 3][None, :], T[:3, 0][None, :])
            d = float(t[0])
            self._range_true = d if math.isfinite(d) and d <= self.params.range_max else None
            self._range_t = self.time
        return self._range_true

    def range_reading(self, rng: np.random.Generator) -> float | None:
        """Range sensor reading (m) with noise; None when nothing is in range or on a dropout.

        Closer than ``range_min`` saturates at ``range_min`` (a safe reading for a stop check).
        """
        p = self.params
        d = self.range_true()
        if d is None or (p.range_dropout > 0 and rng.random() < p.range_dropout):
            return None
        d = d + rng.normal(0.0, p.range_noise_std)
        if d > p.range_max:
            return None
        return float(max(p.range_min, d))

    def truth_sample(self, host_time_ns: int = 0) -> GroundTruthSample:
        """The current true state as a :class:`~.groundtruth.GroundTruthSample`."""
        from .groundtruth import GroundTruthSample

        T = self.T_world_base
        return GroundTruthSample(
            t=self.time,
            host_time_ns=host_time_ns,
            T_world_base=T,
            v=self.v,
            omega=self.omega,
            slip_left=self.slip[0],
            slip_right=self.slip[1],
            sprocket_left=self.sprocket_angle[0],
            sprocket_right=self.sprocket_angle[1],
            flippers=self._flippers,
            pitch=self._pitch,
            roll=self._roll,
            distance=self.distance_travelled,
            path_s=self.path_s,
            blocked=self.blocked,
        )
