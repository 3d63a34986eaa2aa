"""The host firmware's decisions as functions: what it clamps, why it refuses, what each slave is told.

Why apart from :mod:`.host_board`: these are the rules of the spec (parameter ranges, the
NACK a refused frame earns, target limits, the wiring inversion), free of the board's
state, clocks and ports, so they read as the spec does and can be checked one at a time;
the board's state machine calls them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..firmware_protocol import codec
from ..firmware_protocol import messages as m

if TYPE_CHECKING:
    from .host_board import HostSettings

__all__ = [
    "F32_LIMITS",
    "FORWARDED",
    "PARAMS",
    "PARAM_LIMITS",
    "READ_ONLY",
    "clamp_targets",
    "drives_forward",
    "motor_index",
    "refusal",
    "slave_commands",
]

P = m.ParamId
A = m.AckFlags
N = m.NackCode
OFF, VEL, POS = m.ControlMode.OFF, m.ControlMode.VELOCITY, m.ControlMode.POSITION

#: the spec's parameter table by id
PARAMS = {P[name.upper()]: ps for name, ps in m.SPEC.parameters.items()}
#: Accepted range of each host parameter (SI units, the spec's); SET_PARAM outside it is NACKed bad_value.
PARAM_LIMITS: dict[int, tuple[float, float]] = {pid: ps.range for pid, ps in PARAMS.items()}
#: the same bounds as float32, as the value on the wire is: the bound itself is accepted
F32_LIMITS = {pid: (codec.round_f32(lo), codec.round_f32(hi)) for pid, (lo, hi) in PARAM_LIMITS.items()}
READ_ONLY = frozenset(pid for pid, ps in PARAMS.items() if ps.read_only)
#: which motor kinds' slaves each forwarded parameter goes to (SLAVE_PARAM_SET)
_FORWARD_KINDS = {"track": {"track"}, "flipper": {"flipper"}, "all": {"track", "flipper"}}
FORWARDED = {pid: _FORWARD_KINDS[ps.forwarded_to] for pid, ps in PARAMS.items() if ps.forwarded_to != "none"}

_BOARD_ONLY = frozenset(c.MSG_ID for c in m.MESSAGES_BY_ID.values() if c.DIRECTION == "board_to_pc")
_PARAM_IDS = frozenset({m.GetParam.MSG_ID, m.SetParam.MSG_ID})
#: a target beyond a limit by more than this share of it is clamped and flagged (the limit is float32)
_LIMIT_SLACK = 1e-6


def refusal(r: codec.Rejected) -> m.NackCode:
    """The NACK code that says why a frame with a good CRC was refused (ESTOP and answers aside)."""
    if r.reason == "unknown_id" or r.msg_id in _BOARD_ONLY:
        return N.UNKNOWN_MESSAGE
    if r.reason == "bad_length":
        return N.BAD_LENGTH
    if r.reason == "bad_version":
        return N.SPEC_MISMATCH
    if r.msg_id in _PARAM_IDS and r.field == "param":
        return N.UNKNOWN_PARAM
    return N.BAD_VALUE


def clamp_targets(msg: m.MotorTargets, params: dict[int, float]) -> tuple[list[int], list[float], int]:
    """MOTOR_TARGETS within the board's limits: (modes, targets, ACK flags naming what was clamped).

    Track speeds to ``max_track_speed``; flipper angles to the read-only angle limits and
    flipper speeds to ``max_flipper_speed``. Robot frame, spec order (two tracks, four flippers).
    """
    flags = 0
    vmax = params[P.MAX_TRACK_SPEED]
    fmax = params[P.MAX_FLIPPER_SPEED]
    lo, hi = params[P.FLIPPER_MIN_ANGLE], params[P.FLIPPER_MAX_ANGLE]
    modes = [int(x) for x in msg.track_mode] + [int(x) for x in msg.flipper_mode]
    targets = []
    for mode, v in zip(msg.track_mode, msg.track_velocity, strict=True):
        if int(mode) == VEL and _beyond(abs(v), vmax):
            flags |= A.TRACK_SPEED_LIMITED
        targets.append(max(-vmax, min(vmax, v)))
    for mode, value in zip(msg.flipper_mode, msg.flipper_target, strict=True):
        if int(mode) == POS:
            if _beyond(value, hi) or _beyond(-value, -lo):
                flags |= A.FLIPPER_ANGLE_LIMITED
            targets.append(max(lo, min(hi, value)))
        else:
            if int(mode) == VEL and _beyond(abs(value), fmax):
                flags |= A.FLIPPER_SPEED_LIMITED
            targets.append(max(-fmax, min(fmax, value)))
    return modes, targets, flags


def drives_forward(modes: list[int], targets: list[float]) -> bool:
    """The tracks are commanded forward on the whole (mean target > 0): what the range stop holds."""
    left = targets[0] if modes[0] == VEL else 0.0
    right = targets[1] if modes[1] == VEL else 0.0
    return left + right > 1e-3


def motor_index(settings: HostSettings, sid: int, ch: int) -> int | None:
    """Which motor (spec order) is wired to channel ``ch`` of slave ``sid`` (None: none)."""
    for i in range(6):
        if settings.motor_slave[i] == sid and settings.motor_channel[i] == ch:
            return i
    return None


def slave_commands(
    settings: HostSettings, modes: list[int], targets: list[float], *, valid: bool, estop: bool
) -> dict[int, list]:
    """SLAVE_TARGETS per slave id: [[mode, mode], [target, target]] by channel, in the motors' own direction.

    Without valid targets, or under the e-stop, every target is zero (tracks held at 0 m/s,
    flippers holding their angle); each motor's wiring inversion is applied here.
    """
    per_slave: dict[int, list] = {sid: [[OFF, OFF], [0.0, 0.0]] for sid in settings.slave_ids}
    for i in range(6):
        sid, ch = settings.motor_slave[i], settings.motor_channel[i]
        if sid not in per_slave:
            continue
        mode = modes[i] if not estop else (VEL if modes[i] != OFF else OFF)
        target = targets[i] if (valid and not estop) else 0.0
        if settings.motor_inverted[i]:
            target = -target
        per_slave[sid][0][ch] = int(mode)
        per_slave[sid][1][ch] = max(-5.0, min(5.0, target))
    return per_slave


def _beyond(value: float, limit: float) -> bool:
    """``value`` exceeds ``limit`` by more than float32 rounding of the limit could explain."""
    return value - limit > _LIMIT_SLACK * max(1.0, abs(limit))
