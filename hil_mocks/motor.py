"""DC motor model: voltage → current → torque → speed, through a gearbox, with an encoder.

Six motors are stepped together as one :class:`MotorBank` (numpy arrays of six) because the
simulation steps them a thousand times a second and per-motor Python objects would cost more
than the physics. Each motor is an ordinary brushed DC motor:

* electrical: ``L di/dt = V - R i - k_e ω`` solved exactly over a step for the current ω
  (the electrical time constant L/R is shorter than the 1 ms step, so explicit Euler would
  blow up), then clamped to the driver's current limit (the H-bridge chops above it);
* mechanical: ``J dω/dt = k_t i - b ω - τ_load / (N η)`` with Coulomb friction that can stop
  the shaft but never reverse it (so a motor at rest stays at rest below breakaway torque);
* gearbox of ratio N (motor turns per output turn) and efficiency η; load inertia at the
  output (e.g. the vehicle's mass reflected through the sprocket) appears as J_load / N²;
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
    coulomb_friction: float = 0.01  # N·m at the motor shaft
    gear_ratio: float = 28.0  # motor turns per output turn
    gear_efficiency: float = 0.85
    load_inertia: float = 0.0  # kg·m² at the output shaft
    ticks_per_rev: int = 2048  # quadrature counts per motor turn
    max_current: float = 20.0  # A, the driver's current limit

    def __post_init__(self) -> None:
        for name in ("resistance", "torque_constant", "rotor_inertia", "gear_ratio", "max_current"):
            if not getattr(self, name) > 0:
                raise SimError(f"motor parameter {name}: expected a positive number, found {getattr(self, name)!r}")
        if not 0 < self.gear_efficiency <= 1:
            raise SimError(f"motor parameter gear_efficiency: expected (0, 1], found {self.gear_efficiency!r}")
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
        tau = output_load / (self.gear_ratio * self.gear_efficiency) + self.viscous_friction * speed
        tau += math.copysign(self.coulomb_friction, speed) if speed else 0.0
        return tau / self.torque_constant


def track_motor(*, gear_ratio: float = 28.0, ticks_per_rev: int = 2048, max_current: float = 20.0,
                load_inertia: float = 0.0) -> MotorParams:  # fmt: skip
    """A 24 V track drive: about 4000 rpm no-load, 80 A stall (limited by the driver)."""
    return MotorParams(
        resistance=0.30,
        inductance=1.0e-4,
        torque_constant=0.0573,
        rotor_inertia=5.0e-5,
        viscous_friction=1.0e-5,
        coulomb_friction=0.01,
        gear_ratio=gear_ratio,
        gear_efficiency=0.85,
        load_inertia=load_inertia,
        ticks_per_rev=ticks_per_rev,
        max_current=max_current,
    )


def flipper_motor(*, gear_ratio: float = 160.0, ticks_per_rev: int = 2048, max_current: float = 8.0,
                  load_inertia: float = 0.05) -> MotorParams:  # fmt: skip
    """A 24 V flipper drive: about 6000 rpm no-load through a worm-and-spur reduction."""
    return MotorParams(
        resistance=1.0,
        inductance=2.0e-4,
        torque_constant=0.038,
        rotor_inertia=2.0e-5,
        viscous_friction=5.0e-6,
        coulomb_friction=0.005,
        gear_ratio=gear_ratio,
        gear_efficiency=0.6,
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
        self.N = arr("gear_ratio")
        self.eta = arr("gear_efficiency")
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
             output_friction: np.ndarray | None = None) -> None:  # fmt: skip
        """Advance ``dt`` seconds with ``voltage`` (V) applied.

        ``output_load`` is a signed torque at the output shaft that opposes positive rotation
        (gravity on a slope). ``output_friction`` is a non-negative torque at the output that
        opposes whatever motion there is (rolling resistance, skid friction): it can stop the
        shaft but not reverse it.
        """
        if self._decay_dt != dt:
            self._decay = np.where(self.L > 0, np.exp(-self.R * dt / np.maximum(self.L, 1e-12)), 0.0)
            self._decay_dt = dt
        v = np.asarray(voltage, dtype=np.float64)
        self.voltage = v
        w = self.speed
        i_ss = (v - self.k * w) / self.R
        i = i_ss + (self.current - i_ss) * self._decay
        np.clip(i, -self.i_max, self.i_max, out=i)
        self.current = i
        gear = self.N * self.eta
        torque = self.k * i - self.b * w
        if output_load is not None:
            torque = torque - np.asarray(output_load) / gear
        w_new = w + dt * torque / self.J
        friction = self.tc
        if output_friction is not None:
            friction = friction + np.abs(np.asarray(output_friction)) / gear
        dw = dt * friction / self.J
        w_new = np.where(np.abs(w_new) <= dw, 0.0, w_new - np.sign(w_new) * dw)
        self.angle = self.angle + 0.5 * (w + w_new) * dt
        self.speed = w_new
        self.counts = np.floor(self.angle * self.ticks_per_rad).astype(np.int64)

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
