"""DC motor model: voltage → current → torque → speed, through a gearbox, with an encoder.

Six motors are stepped together as one :class:`MotorBank` (numpy arrays of six) because the
simulation steps them a thousand times a second and per-motor Python objects would cost more
than the physics. Each motor is an ordinary brushed DC motor:

* electrical: ``L di/dt = V - R i - k_e ω`` solved exactly over a step for the current ω
  (the electrical time constant L/R is shorter than the 1 ms step, so explicit Euler would
  blow up), then clamped to the driver's current limit (the H-bridge chops above it);
* mechanical: ``J dω/dt = k_t i - b ω - τ_out / N - friction``, integrated at the velocity
  level with stick-slip: a shaft at rest stays at rest (exactly, no creep) until the net torque
  beats its breakaway (``static_friction`` at the shaft plus the output's own, e.g. a track's
  rolling resistance); a turning shaft feels the lower kinetic (Coulomb) friction, which can stop
  it within a step but never reverse it;
* gearbox of ratio N (motor turns per output turn). The mesh loses power in whichever direction
  it flows: the motor driving the load sees ``τ_out / (N η)``; a load overhauling the motor
  (gravity lowering an arm, a grade pushing the tracks) reaches the shaft as ``τ_out η_b / N``
  with the backdrive efficiency ``η_b``. A worm stage is self-locking (``η_b = 0``): no load
  turns it, and a motor stalled at its current limit against a load holds still. Load inertia
  at the output (e.g. the vehicle's mass reflected through the sprocket) appears as J_load / N²;
* quadrature encoder on the motor shaft: ``floor(θ · ticks_per_rev / 2π)`` counts.

All quantities are SI and in the motor's own sense of rotation; the board that wired the
motor inverted is the one that flips signs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import SimError

__all__ = ["MotorBank", "MotorParams", "flipper_motor", "track_motor"]


@dataclass(frozen=True, kw_only=True)
class MotorParams:
    """One brushed DC motor with its gearbox and encoder (SI units)."""

    resistance: float = 0.30  # Ω, winding
    inductance: float = 1.0e-4  # H
    torque_constant: float = 0.0573  # N·m/A, equal to the back-EMF constant in V·s/rad
    rotor_inertia: float = 5.0e-5  # kg·m² at the motor shaft
    viscous_friction: float = 1.0e-5  # N·m·s/rad at the motor shaft
    coulomb_friction: float = 0.01  # N·m at the motor shaft, kinetic
    static_friction: float = 0.02  # N·m at the motor shaft, breakaway from rest (>= coulomb_friction)
    gear_ratio: float = 28.0  # motor turns per output turn
    gear_efficiency: float = 0.85  # motor driving the load
    backdrive_efficiency: float = 0.8  # load overhauling the motor; 0: self-locking (worm)
    load_inertia: float = 0.0  # kg·m² at the output shaft
    ticks_per_rev: int = 2048  # quadrature counts per motor turn
    max_current: float = 20.0  # A, the driver's current limit

    def __post_init__(self) -> None:
        for name in ("resistance", "torque_constant", "rotor_inertia", "gear_ratio", "max_current"):
            if not getattr(self, name) > 0:
                raise SimError(f"motor parameter {name}: expected a positive number, found {getattr(self, name)!r}")
        if not 0 < self.gear_efficiency <= 1:
            raise SimError(f"motor parameter gear_efficiency: expected (0, 1], found {self.gear_efficiency!r}")
        if not 0 <= self.backdrive_efficiency <= self.gear_efficiency:
            raise SimError(
                f"motor parameter backdrive_efficiency: expected [0, gear_efficiency {self.gear_efficiency:g}], "
                f"found {self.backdrive_efficiency!r}"
            )
        if not 0 <= self.coulomb_friction <= self.static_friction:
            raise SimError(
                f"motor parameter static_friction: expected >= coulomb_friction {self.coulomb_friction!r} >= 0, "
                f"found {self.static_friction!r}"
            )
        if self.ticks_per_rev < 1:
            raise SimError(f"motor parameter ticks_per_rev: expected >= 1, found {self.ticks_per_rev!r}")

    @property
    def inertia(self) -> float:
        """Total inertia seen at the motor shaft (kg·m²)."""
        return self.rotor_inertia + self.load_inertia / self.gear_ratio**2

    def no_load_speed(self, voltage: float) -> float:
        """Steady motor speed (rad/s) at ``voltage`` with no load, viscous friction included."""
        k = self.torque_constant
        w = (k * voltage) / (self.resistance * self.viscous_friction + k * k)
        # Coulomb friction costs a constant current: subtract its share of the speed.
        dw = self.coulomb_friction * self.resistance / (self.resistance * self.viscous_friction + k * k)
        return math.copysign(max(abs(w) - dw, 0.0), w)

    def steady_current(self, speed: float, output_load: float = 0.0) -> float:
        """Current (A) that holds ``speed`` (motor rad/s) against ``output_load`` (N·m at the output)."""
        overhauled = output_load * speed < 0  # the load pushes along the motion: the backdrive efficiency applies
        mesh = self.backdrive_efficiency if overhauled else 1.0 / self.gear_efficiency
        tau = output_load * mesh / self.gear_ratio + self.viscous_friction * speed
        tau += math.copysign(self.coulomb_friction, speed) if speed else 0.0
        return tau / self.torque_constant


def track_motor(*, gear_ratio: float = 28.0, ticks_per_rev: int = 2048, max_current: float = 20.0,
                load_inertia: float = 0.0) -> MotorParams:  # fmt: skip
    """A 24 V track drive: about 4000 rpm no-load, 80 A stall (limited by the driver).

    A planetary gearbox: it backdrives (a steep enough grade rolls an unpowered chassis down),
    with a breakaway twice its running friction.
    """
    return MotorParams(
        resistance=0.30,
        inductance=1.0e-4,
        torque_constant=0.0573,
        rotor_inertia=5.0e-5,
        viscous_friction=1.0e-5,
        coulomb_friction=0.01,
        static_friction=0.02,
        gear_ratio=gear_ratio,
        gear_efficiency=0.85,
        backdrive_efficiency=0.8,
        load_inertia=load_inertia,
        ticks_per_rev=ticks_per_rev,
        max_current=max_current,
    )


def flipper_motor(*, gear_ratio: float = 160.0, ticks_per_rev: int = 2048, max_current: float = 8.0,
                  load_inertia: float = 0.05) -> MotorParams:  # fmt: skip
    """A 24 V flipper drive: about 6000 rpm no-load through a worm-and-spur reduction.

    The worm stage is self-locking: the arm's weight and the body resting on it cannot turn the
    motor, so an unpowered arm stays where it is and an arm stalled at the current limit holds.
    """
    return MotorParams(
        resistance=1.0,
        inductance=2.0e-4,
        torque_constant=0.038,
        rotor_inertia=2.0e-5,
        viscous_friction=5.0e-6,
        coulomb_friction=0.005,
        static_friction=0.01,
        gear_ratio=gear_ratio,
        gear_efficiency=0.6,
        backdrive_efficiency=0.0,
        load_inertia=load_inertia,
        ticks_per_rev=ticks_per_rev,
        max_current=max_current,
    )


class MotorBank:
    """Several DC motors stepped together (one vectorized update per physics step)."""

    def __init__(self, params: Sequence[MotorParams]) -> None:
        if not params:
            raise SimError("MotorBank needs at least one motor")
        self.params = tuple(params)
        p = self.params

        def arr(name: str) -> np.ndarray:
            return np.array([getattr(m, name) for m in p], dtype=np.float64)

        self.R = arr("resistance")
        self.L = arr("inductance")
        self.k = arr("torque_constant")
        self.b = arr("viscous_friction")
        self.tc = arr("coulomb_friction")
        self.ts = arr("static_friction")
        self.N = arr("gear_ratio")
        self.eta = arr("gear_efficiency")
        self.eta_b = arr("backdrive_efficiency")
        self.J = np.array([m.inertia for m in p])
        self.i_max = arr("max_current")
        self.ticks_per_rad = np.array([m.ticks_per_rev / (2 * math.pi) for m in p])
        self._decay_dt: float | None = None
        self._decay = np.zeros(len(p))
        # state
        self.current = np.zeros(len(p))  # A
        self.speed = np.zeros(len(p))  # rad/s at the motor shaft
        self.angle = np.zeros(len(p))  # rad at the motor shaft (unwrapped, the encoder's truth)
        self.voltage = np.zeros(len(p))  # V applied last step
        self.counts = np.zeros(len(p), dtype=np.int64)  # encoder counts after the last step

    def __len__(self) -> int:
        return len(self.params)

    def step(self, dt: float, voltage: np.ndarray, output_load: np.ndarray | None = None,
             output_friction: np.ndarray | None = None,
             output_breakaway: np.ndarray | None = None) -> None:  # fmt: skip
        """Advance ``dt`` seconds with ``voltage`` (V) applied.

        ``output_load`` is a signed torque at the output shaft that opposes positive rotation
        (gravity on a slope). ``output_friction`` is a non-negative torque at the output that
        opposes whatever motion there is (rolling resistance): it can stop the shaft but not
        reverse it; ``output_breakaway`` (>= it; default: the same) is what it holds at rest.
        """
        n = len(self.params)
        if self._decay_dt != dt:
            self._decay = np.where(self.L > 0, np.exp(-self.R * dt / np.maximum(self.L, 1e-12)), 0.0)
            self._decay_dt = dt
            self._per_motor = list(
                zip(self.R.tolist(), self.k.tolist(), self.b.tolist(), self.tc.tolist(), self.ts.tolist(),
                    self.N.tolist(), self.eta.tolist(), self.eta_b.tolist(), (dt / self.J).tolist(),
                    self._decay.tolist(), self.i_max.tolist(), self.ticks_per_rad.tolist(), strict=True)
            )  # fmt: skip
        # Six motors: scalar Python is several times faster than numpy's per-call overhead on arrays of six.
        volts = [float(x) for x in voltage]
        loads = [0.0] * n if output_load is None else [float(x) for x in output_load]
        fks = [0.0] * n if output_friction is None else [abs(float(x)) for x in output_friction]
        fss = fks if output_breakaway is None else [abs(float(x)) for x in output_breakaway]
        currents, speeds, angles = self.current.tolist(), self.speed.tolist(), self.angle.tolist()
        counts = [0] * n
        for j, (R, k, b, tc, ts, N, eta, eta_b, dt_J, decay, i_max, tpr) in enumerate(self._per_motor):
            w = speeds[j]
            i_ss = (volts[j] - k * w) / R
            i = i_ss + (currents[j] - i_ss) * decay
            i = i_max if i > i_max else (-i_max if i < -i_max else i)
            currents[j] = i
            drive = k * i - b * w
            load, fk = loads[j], fks[j]
            if w > 0.0 or w < 0.0:
                # turning: kinetic friction against the motion; it can stop the shaft (stick), never reverse it
                d = 1.0 if w > 0.0 else -1.0
                tau = load + d * fk
                refl = (tau * eta_b if tau * d < 0.0 else tau / eta) / N
                w_new = w + dt_J * (drive - refl - d * tc)
                if w_new * d <= 0.0:
                    w_new = 0.0
            else:
                # at rest: it breaks away only where the net torque beats the static friction (one way at most)
                fs = max(fss[j], fk)
                tau = load + fs  # moving up: the output's friction opposes it
                up = drive - (tau / eta if tau > 0.0 else tau * eta_b) / N - ts
                tau = load - fs
                down = drive - (tau / eta if tau < 0.0 else tau * eta_b) / N + ts
                w_new = dt_J * up if up > 0.0 else (dt_J * down if down < 0.0 else 0.0)
            a = angles[j] + 0.5 * (w + w_new) * dt
            angles[j] = a
            speeds[j] = w_new
            counts[j] = math.floor(a * tpr)
        self.voltage = np.array(volts)
        self.current = np.array(currents)
        self.speed = np.array(speeds)
        self.angle = np.array(angles)
        self.counts = np.array(counts, dtype=np.int64)

    # -- read-outs -----------------------------------------------------------------------
    @property
    def output_speed(self) -> np.ndarray:
        """Output-shaft speed (rad/s, after the gearbox)."""
        return self.speed / self.N

    @property
    def output_angle(self) -> np.ndarray:
        """Output-shaft angle (rad, after the gearbox)."""
        return self.angle / self.N

    @property
    def encoder_counts(self) -> np.ndarray:
        """Quadrature counts of each motor's encoder (int64, not wrapped)."""
        return self.counts

    def set_output_angle(self, index: int, angle: float) -> None:
        """Place a motor's output at ``angle`` (rad), e.g. a flipper arm's homed position at start."""
        self.angle[index] = angle * self.N[index]
        self.counts = np.floor(self.angle * self.ticks_per_rad).astype(np.int64)
