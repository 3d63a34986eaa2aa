"""The levelling spin on the robot: stand at several headings, solve the tilt sensor's bias, apply it live.

The geometry and the solve are :mod:`recon.levelling`'s (plain data, also used by
``reconstruct``); this module drives the spin and feeds the result back into the odometry, so
the live pose, the frame poses recorded and the map's gradient no longer carry the bias.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..recon.errors import InputDataError
from ..recon.levelling import LevelStation, Stand, consistent_stands, repeatability, solve_station
from .odometry import Odometry
from .pose import Pose
from .route import Levelling

__all__ = ["LEVELLING_TURNS", "LevellingOutcome", "level", "stand_from"]

log = logging.getLogger(__name__)

#: rad: the pivots of a levelling spin, in order: eight headings 45 degrees apart (0, 45, ..., 315) and
#: back the same way (270, ..., 0). Evenly spread headings cancel what the floor does to the reading
#: (its slope and, with five or more, its curvature and the footprint's shape: see recon.levelling).
#: Every pivot going round is matched by an identical one coming back, so the pivots' slip (a
#: skid-steer turns a few percent more than its wheels count, by an amount that depends on the
#: pivot's rate profile) cancels and the robot faces the route again; the stands coming back repeat
#: those going round (how repeatably the chassis rests).
LEVELLING_TURNS = (0.0, *([math.pi / 4] * 7), *([-math.pi / 4] * 7))

#: rad: a stand whose tilt wanders more than this (median deviation) is not standing still
MAX_ROCKING = 0.003


@dataclass(frozen=True)
class LevellingOutcome:
    """What a spin gave: the station solved (None when it could not be), whether its bias was
    applied to the odometry, and why not (refused, or a pivot that did not finish)."""

    station: LevelStation | None
    applied: bool
    why: str | None = None
    turn_failed: bool = False


def stand_from(poses: list[Pose]) -> Stand | None:
    """The heading and median tilt of the odometry poses of one standstill; None when the body rocked."""
    if len(poses) < 3:
        return None
    ypr = np.array([_ypr(p.T_world_base) for p in poses])
    pitch, roll = float(np.median(ypr[:, 1])), float(np.median(ypr[:, 2]))
    rocking = max(float(np.median(np.abs(ypr[:, 1] - pitch))), float(np.median(np.abs(ypr[:, 2] - roll))))
    if rocking > MAX_ROCKING:
        return None
    yaw = float(np.angle(np.exp(1j * ypr[:, 0]).mean()))
    return Stand(yaw=yaw, pitch=pitch, roll=roll)


def _ypr(T: np.ndarray) -> tuple[float, float, float]:
    """Yaw, pitch, roll of ``Rz(yaw) Ry(pitch) Rx(roll)`` (the odometry's own convention)."""
    R = T[:3, :3]
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    return math.atan2(R[1, 0], R[0, 0]), pitch, math.atan2(R[2, 1], R[2, 2])


def level(
    odometry: Odometry,
    options: Levelling,
    *,
    turn: Callable[[float], str | None],
    settle: Callable[[], None],
    wait: Callable[[float], None] = time.sleep,
    clock: Callable[[], int] | None = None,
    scan: Callable[[int], None] | None = None,
    turns: tuple[float, ...] | None = None,
) -> LevellingOutcome:
    """Spin on the spot (:data:`LEVELLING_TURNS`), read the tilt at each heading, solve, and apply.

    ``turn(angle)`` pivots by ``angle`` rad and returns why it could not (None when done);
    ``settle()`` waits until the robot stands; ``wait(s)`` is the real time's unless a simulation
    steps its own. The stand's readings are the poses the odometry stamped while ``wait`` ran, by
    its own clock (``clock()``, ns; default: its latest pose's stamp): a board whose clock runs
    slower than the PC's (a loaded twin, a drifting crystal) would leave a wall-clock window empty.
    The bias found is added to what the odometry already takes out (:meth:`Odometry.set_tilt_bias`),
    unless the stands disagree by more than ``options.max_residual`` or it exceeds
    ``options.max_bias``: then nothing changes and ``why`` says so.
    """
    stands: list[Stand] = []
    t_mid: list[int] = []
    plan = LEVELLING_TURNS if turns is None else turns

    def now() -> int:
        if clock is not None:
            return clock()
        p = odometry.latest()
        return 0 if p is None else p.t_ns

    for k, angle in enumerate(plan):
        if angle:
            why = turn(angle)
            if why is not None:
                return LevellingOutcome(None, False, f"levelling spin stopped: {why}", turn_failed=True)
        settle()
        t0 = now()
        wait(options.stand)
        t1 = now()
        poses = odometry.between(t0, t1)
        s = stand_from(poses)
        if scan is not None:  # a frame at each heading: reconstruct refines the bias with the registered attitudes
            scan(k)
        if s is not None:
            stands.append(s)
            t_mid.append((t0 + t1) // 2)
    kept, dropped = consistent_stands(stands, options.max_residual)
    try:
        station = solve_station(kept, t=1e-9 * float(np.median(t_mid or [0])))
    except InputDataError as err:
        rocked = f" ({dropped} heading(s) where the chassis rested two ways were left out)" if dropped else ""
        return LevellingOutcome(None, False, f"not levelled: {err}{rocked}")
    station = LevelStation(**{**station.as_dict(), "repeat": repeatability(kept), "dropped": dropped})
    bp, br = odometry.tilt_bias
    total = (bp + station.pitch, br + station.roll)
    if max(abs(total[0]), abs(total[1])) > options.max_bias:
        why = (f"not levelled: a bias of pitch {1e3 * total[0]:+.1f}, roll {1e3 * total[1]:+.1f} mrad is beyond"
               f" {1e3 * options.max_bias:.0f} mrad (no mounting error is that large: check the sensor)")  # fmt: skip
        return LevellingOutcome(station, False, why)
    odometry.set_tilt_bias(*total)
    station = LevelStation(**{**station.as_dict(), "applied_pitch": total[0], "applied_roll": total[1]})
    log.info("levelled: tilt sensor reads pitch %+.1f, roll %+.1f mrad high (%d stands, misfit %.2f mrad)",
             1e3 * total[0], 1e3 * total[1], station.stands, 1e3 * station.residual)  # fmt: skip
    return LevellingOutcome(station, True)
