"""Levelling: the tilt sensor's bias from a two-face reading at a station, and taking it out of the odometry.

A forward-only run cannot tell a constant tilt-sensor bias from a slope: the bias adds a
constant to every reading whatever the robot does, and the map's gradient comes out as the
bias (10 mrad of it is 10 mm of height per metre). A surveyor cancels such an error by reading
an instrument in two faces; the robot does the same by standing on one spot at several
headings. The floor's gradient ``s`` seen in the body frame turns with the robot and the bias
``b`` does not, so each stand at heading ``psi`` reads::

    pitch = -u(psi) . s + b_pitch        u = (cos psi, sin psi)     (REP-103: nose down positive)
    roll  =  v(psi) . s + b_roll         v = (-sin psi, cos psi)

Two headings half a turn apart separate the four unknowns; more stands (the default spin
stands at 0, 90, 180, 90 and 0 degrees) over-determine them, and the residual says whether the
chassis rested the same way each time (a stone under one track, a flipper on the floor).

A run may level more than once (sensors drift with temperature). Each station measures the
bias still in the readings at that time; the robot applies what it measured from then on, and
:func:`level_odometry` takes out of a recorded odometry what the robot did not: the bias,
interpolated linearly in time between stations, minus what was applied live.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InputDataError
from .trajectory import Trajectory

__all__ = ["LevelStation", "Stand", "level_odometry", "solve_station", "tilt_still_carried"]


@dataclass(frozen=True)
class Stand:
    """One standstill: heading (rad, world yaw by the wheels) and the median tilt read (rad)."""

    yaw: float
    pitch: float
    roll: float


@dataclass(frozen=True, kw_only=True)
class LevelStation:
    """A levelling station's result.

    ``pitch``/``roll``: the bias the readings carried there (rad, the amount they read high),
    ``slope_x``/``slope_y``: the floor's gradient there (world), ``residual``: RMS misfit of the
    stands (rad), ``applied``: the total bias the robot took out of its readings from ``t`` on
    (None: not applied live, e.g. a station solved after the run).
    """

    t: float  # s, on the odometry's clock
    pitch: float
    roll: float
    slope_x: float
    slope_y: float
    residual: float
    stands: int
    applied_pitch: float | None = None
    applied_roll: float | None = None

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d: dict) -> LevelStation:
        try:
            return cls(**{k: (None if d.get(k) is None else float(d[k])) if k.startswith("applied") else
                          (int(d[k]) if k == "stands" else float(d[k])) for k in cls.__dataclass_fields__})  # fmt: skip
        except (KeyError, TypeError, ValueError) as err:
            raise InputDataError(f"levelling station: expected {list(cls.__dataclass_fields__)}, found {d!r}") from err


def solve_station(stands: Sequence[Stand], t: float = 0.0) -> LevelStation:
    """The bias and the floor's gradient from the stands on one spot (least squares, see the module).

    Needs headings that see the gradient from opposite sides (at least 135 degrees apart; half a
    turn is best conditioned): otherwise the bias and the slope cannot be told apart.
    """
    if len(stands) < 2:
        raise InputDataError(f"levelling: expected at least 2 stands at different headings, found {len(stands)}")
    yaw = np.array([s.yaw for s in stands])
    spread = np.abs(np.angle(np.exp(1j * (yaw[:, None] - yaw[None, :])))).max()
    if spread < 0.75 * np.pi:
        raise InputDataError(
            f"levelling: the stands' headings span {np.degrees(spread):.0f} deg; at least 135 deg apart are"
            " needed to tell the sensor's bias from the floor's slope"
        )
    A, y = [], []
    for s in stands:
        c, n = np.cos(s.yaw), np.sin(s.yaw)
        A += [[-c, -n, 1.0, 0.0], [-n, c, 0.0, 1.0]]
        y += [s.pitch, s.roll]
    A, y = np.array(A), np.array(y)
    x = np.linalg.lstsq(A, y, rcond=None)[0]
    r = y - A @ x
    dof = max(1, len(y) - 4)
    residual = float(np.sqrt(np.sum(r * r) / dof)) if len(y) > 4 else 0.0
    return LevelStation(t=t, pitch=float(x[2]), roll=float(x[3]), slope_x=float(x[0]), slope_y=float(x[1]),
                        residual=residual, stands=len(stands))  # fmt: skip


def tilt_still_carried(times: np.ndarray, stations: Sequence[LevelStation]) -> np.ndarray:
    """(N, 2) pitch, roll bias a recorded odometry still carries at ``times``.

    The true bias is each station's total (its measurement plus what was applied when it was
    measured), interpolated linearly in time between stations and held before the first and
    after the last; the robot took out, from each station on, that station's ``applied`` total.
    """
    times = np.asarray(times, dtype=float)
    if not stations:
        return np.zeros((len(times), 2))
    st = sorted(stations, key=lambda s: s.t)
    true, applied_at = [], []
    current = np.zeros(2)  # what the readings had taken out of them when the station measured
    for s in st:
        true.append(np.array([s.pitch, s.roll]) + current)
        if s.applied_pitch is not None:
            current = np.array([s.applied_pitch, s.applied_roll or 0.0])
        applied_at.append(current.copy())
    ts, true = np.array([s.t for s in st]), np.array(true)
    truth = np.column_stack([np.interp(times, ts, true[:, k]) for k in range(2)])
    applied = np.zeros((len(times), 2))
    for s, a in zip(st, applied_at, strict=True):
        applied[times >= s.t] = a
    return truth - applied


def level_odometry(odometry: Trajectory, stations: Sequence[LevelStation]) -> Trajectory:
    """``odometry`` with the tilt bias it still carries (:func:`tilt_still_carried`) taken out of its
    attitude, and its path re-integrated: each step's displacement turns with its attitude's
    correction (the odometry integrated the travel along the biased attitude, so the bias times
    the distance went into the height)."""
    if not stations:
        return odometry
    P = odometry.poses
    R = P[:, :3, :3]
    ypr = Rotation.from_matrix(R).as_euler("ZYX")  # pitch and roll are the readings: the yaw is the wheels'
    carried = tilt_still_carried(odometry.times, stations)
    Rc = Rotation.from_euler("ZYX", np.column_stack([ypr[:, 0], ypr[:, 1] - carried[:, 0],
                                                     ypr[:, 2] - carried[:, 1]])).as_matrix()  # fmt: skip
    C = Rc @ np.swapaxes(R, 1, 2)  # the world-frame correction at each sample
    dp = np.diff(P[:, :3, 3], axis=0)
    p = np.vstack([P[:1, :3, 3], P[:1, :3, 3] + np.cumsum(np.einsum("nij,nj->ni", C[:-1], dp), axis=0)])
    out = P.copy()
    out[:, :3, :3] = Rc
    out[:, :3, 3] = p
    return Trajectory(odometry.times.copy(), out)
