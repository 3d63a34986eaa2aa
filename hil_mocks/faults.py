"""Fault injection: what goes wrong, when, and how often, for one simulation run.

A plan is a list of faults, from YAML (validated by ``typed_yaml``, so a bad
key fails at start with one line naming it) or built in Python::

    faults:
      - {kind: serial_drop, probability: 0.01}               # 1 % of bytes to the PC lost
      - {kind: serial_flip, start: 2.0, duration: 1.0, probability: 0.001, direction: both}
      - {kind: latency_spike, start: 3.0, duration: 0.5, probability: 0.2, latency: 0.05}
      - {kind: pty_hangup, start: 5.0, duration: 1.0}        # cable pulled for 1 s, then replugged
      - {kind: board_reset, start: 8.0}                      # host loses its state, says HELLO again
      - {kind: encoder_stuck, motor: left_track, start: 1.0, duration: 2.0}
      - {kind: encoder_noise, motor: 3, std: 4.0}            # ticks
      - {kind: slave_silent, slave: 2, start: 1.0, duration: 0.5}
      - {kind: slave_bus_off, slave: 1, start: 4.0, duration: 0.3}
      - {kind: sensor_dropout, sensor: range, probability: 0.3, start: 0.0, duration: 10.0}

Times are simulation seconds (``start`` from the start of the run; :meth:`Simulation.inject`
counts from now). ``duration`` null means until the end of the run (for ``board_reset`` it is
the time the board stays silent before it boots again; for ``pty_hangup`` how long the cable
stays out, null = never back). ``probability`` is per byte for the serial byte faults, per
frame for latency spikes, per sample for sensor dropouts, and per occurrence (decided once, from
the run's seed) for the event faults.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..typed_yaml import from_mapping, load_yaml, param, to_mapping

__all__ = [
    "BYTE_KINDS",
    "EVENT_KINDS",
    "MOTOR_NAMES",
    "Fault",
    "FaultPlan",
    "FaultSchedule",
    "load_faults",
]

FaultKind = Literal[
    "serial_drop",
    "serial_flip",
    "serial_insert",
    "latency_spike",
    "pty_hangup",
    "board_reset",
    "encoder_stuck",
    "encoder_noise",
    "slave_silent",
    "slave_bus_off",
    "sensor_dropout",
]
MotorName = Literal[
    "left_track",
    "right_track",
    "front_left_flipper",
    "front_right_flipper",
    "rear_left_flipper",
    "rear_right_flipper",
]
MOTOR_NAMES: tuple[str, ...] = MotorName.__args__  # type: ignore[attr-defined]

BYTE_KINDS = frozenset({"serial_drop", "serial_flip", "serial_insert"})
#: faults that happen once, at ``start`` (with ``duration`` as down time)
EVENT_KINDS = frozenset({"pty_hangup", "board_reset", "slave_bus_off"})

# which optional keys each kind uses; anything else given is a mistake worth naming
_USES: dict[str, frozenset[str]] = {
    "serial_drop": frozenset({"probability", "direction"}),
    "serial_flip": frozenset({"probability", "direction"}),
    "serial_insert": frozenset({"probability", "direction"}),
    "latency_spike": frozenset({"probability", "latency"}),
    "pty_hangup": frozenset({"probability"}),
    "board_reset": frozenset({"probability"}),
    "encoder_stuck": frozenset({"motor"}),
    "encoder_noise": frozenset({"motor", "std"}),
    "slave_silent": frozenset({"slave"}),
    "slave_bus_off": frozenset({"slave", "probability"}),
    "sensor_dropout": frozenset({"sensor", "probability"}),
}
_REQUIRED: dict[str, tuple[str, ...]] = {
    "encoder_stuck": ("motor",),
    "encoder_noise": ("motor", "std"),
    "slave_silent": ("slave",),
    "slave_bus_off": ("slave",),
    "sensor_dropout": ("sensor",),
    "latency_spike": ("latency",),
}
_DEFAULTS = {"probability": 1.0, "direction": "to_pc", "latency": None, "motor": None, "std": None, "slave": None,
             "sensor": None}  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class Fault:
    """One fault: a kind, a time window and the kind's own parameters."""

    kind: FaultKind
    start: float = param(default=0.0, unit="s", ge=0.0, doc="simulation time it begins")
    duration: float | None = param(default=None, unit="s", gt=0.0, doc="how long; null = to the end of the run")
    probability: float = param(default=1.0, ge=0.0, le=1.0, doc="per byte / frame / sample / occurrence")
    direction: Literal["to_pc", "to_board", "both"] = "to_pc"
    latency: float | None = param(default=None, unit="s", gt=0.0, le=10.0, doc="extra delay of a spiked frame")
    motor: MotorName | int | None = param(default=None, ge=0, le=5, doc="motor name or index 0-5")  # noqa: RUF009
    std: float | None = param(default=None, unit="ticks", gt=0.0, le=1e6, doc="encoder noise standard deviation")
    slave: int | None = param(default=None, ge=1, le=15, doc="slave board id")
    sensor: Literal["tilt", "range"] | None = None

    def validate(self, fail) -> None:
        uses = _USES[self.kind]
        for key, default in _DEFAULTS.items():
            if key not in uses and getattr(self, key) != default:
                fail(key, f"no {key!r} for kind {self.kind!r} (it takes {', '.join(sorted(uses)) or 'no options'})",
                     repr(getattr(self, key)))  # fmt: skip
        for key in _REQUIRED.get(self.kind, ()):
            if getattr(self, key) is None:
                fail(key, f"a value: kind {self.kind!r} needs {key!r}", "nothing")

    @property
    def motor_index(self) -> int | None:
        if self.motor is None:
            return None
        return self.motor if isinstance(self.motor, int) else MOTOR_NAMES.index(self.motor)

    @property
    def end(self) -> float:
        return float("inf") if self.duration is None else self.start + self.duration

    def active(self, t: float) -> bool:
        return self.start <= t < self.end

    def shifted(self, dt: float) -> Fault:
        """The same fault starting ``dt`` seconds later (``Simulation.inject`` counts from now)."""
        from dataclasses import replace

        return replace(self, start=self.start + dt)


@dataclass(frozen=True, kw_only=True)
class FaultPlan:
    """Every fault of a run (the top level of a fault YAML file)."""

    faults: tuple[Fault, ...] = field(default=())

    @classmethod
    def of(cls, *faults: Fault) -> FaultPlan:
        return cls(faults=tuple(faults))

    @classmethod
    def from_dict(cls, data: object, source: str = "<faults>") -> FaultPlan:
        return from_mapping(cls, data, source=source)


def load_faults(path: str | os.PathLike[str]) -> FaultPlan:
    """Read a fault plan; a :class:`~tunnelbot.typed_yaml.SchemaError` names a bad key."""
    return load_yaml(FaultPlan, path)


class FaultSchedule:
    """A plan at run time: which faults are active now, and the dice they roll.

    Deterministic for a seed: each fault has its own random stream, so adding one fault to a
    plan does not change what the others do.
    """

    def __init__(self, plan: FaultPlan | Iterable[Fault] | None = None, *, seed: int = 0) -> None:
        faults = plan.faults if isinstance(plan, FaultPlan) else tuple(plan or ())
        self._seed = seed
        self._faults: list[Fault] = []
        self._rngs: list[np.random.Generator] = []
        self._fired: list[bool] = []
        self._skip: list[bool] = []
        self._kinds: set[str] = set()
        for f in faults:
            self.add(f)

    def add(self, fault: Fault) -> None:
        """Schedule ``fault`` (validated like a YAML entry: a SchemaError names a bad key)."""
        fault = from_mapping(Fault, to_mapping(fault), source=f"fault {fault.kind!r}")
        rng = np.random.default_rng([self._seed, len(self._faults), 0x5EED])
        self._faults.append(fault)
        self._rngs.append(rng)
        self._fired.append(False)
        # event faults with probability < 1 happen or not, decided once per run
        self._skip.append(fault.kind in EVENT_KINDS and rng.random() >= fault.probability)
        self._kinds.add(fault.kind)

    @property
    def faults(self) -> tuple[Fault, ...]:
        return tuple(self._faults)

    def active(self, kind: str, t: float) -> list[tuple[Fault, np.random.Generator]]:
        """Faults of ``kind`` whose window contains ``t``."""
        if kind not in self._kinds:  # the common case, called on every physics step
            return []
        return [
            (f, r)
            for f, r, skip in zip(self._faults, self._rngs, self._skip, strict=True)
            if f.kind == kind and not skip and f.active(t)
        ]

    def due_events(self, t: float) -> list[Fault]:
        """Event faults whose start has passed and that have not fired yet (each fires once)."""
        out = []
        for i, f in enumerate(self._faults):
            if f.kind in EVENT_KINDS and not self._fired[i] and t >= f.start:
                self._fired[i] = True
                if not self._skip[i]:
                    out.append(f)
        return out

    def has(self, kind: str) -> bool:
        return any(f.kind == kind for f in self._faults)

    # -- serial byte faults (called from the pty thread with the current sim time) ----------
    def mangle(self, data: bytes, t: float, direction: str) -> bytes:
        """Apply the active drop / flip / insert faults for ``direction`` ("to_pc" or "to_board")."""
        for kind in ("serial_drop", "serial_flip", "serial_insert"):
            for f, rng in self.active(kind, t):
                if f.direction not in (direction, "both") or not data:
                    continue
                hits = rng.random(len(data)) < f.probability
                if not hits.any():
                    continue
                buf = np.frombuffer(data, dtype=np.uint8)
                if kind == "serial_drop":
                    buf = buf[~hits]
                elif kind == "serial_flip":
                    buf = buf.copy()
                    bits = rng.integers(0, 8, size=int(hits.sum()), dtype=np.uint8)
                    buf[hits] ^= np.left_shift(np.uint8(1), bits)
                else:
                    idx = np.flatnonzero(hits)
                    extra = rng.integers(0, 256, size=len(idx), dtype=np.uint8)
                    buf = np.insert(buf, idx, extra)
                data = buf.tobytes()
        return data

    def extra_latency(self, t: float) -> float:
        """Extra delay of the frame being sent now (sum of active spikes that fire)."""
        extra = 0.0
        for f, rng in self.active("latency_spike", t):
            if rng.random() < f.probability:
                extra += f.latency or 0.0
        return extra

    def dropout(self, sensor: str, t: float) -> bool:
        """Whether ``sensor``'s sample now is lost."""
        return any(f.sensor == sensor and rng.random() < f.probability for f, rng in self.active("sensor_dropout", t))

    def encoder_stuck(self, motor: int, t: float) -> bool:
        return any(f.motor_index == motor for f, _ in self.active("encoder_stuck", t))

    def encoder_noise(self, motor: int, t: float) -> float:
        """Noise (ticks) to add to ``motor``'s count read now."""
        total = 0.0
        for f, rng in self.active("encoder_noise", t):
            if f.motor_index == motor:
                total += float(rng.normal(0.0, f.std or 0.0))
        return total

    def slave_silent(self, slave: int, t: float) -> bool:
        return any(f.slave == slave for f, _ in self.active("slave_silent", t))
