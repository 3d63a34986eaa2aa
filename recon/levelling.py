"""Levelling: the tilt sensor's bias from a two-face reading at a station, and taking it out of the odometry.

A forward-only run cannot tell a constant tilt-sensor bias from a slope: the bias adds a
constant to every reading whatever the robot does, and the map's gradient comes out as the
bias (10 mrad of it is 10 mm of height per metre). A surveyor cancels such an error by reading
an instrument in two faces; the robot does the same by standing on one spot at several
headings. What the floor does to the reading turns with the robot, the bias does not::

    pitch(psi) = b_pitch + (what the floor under the footprint does at heading psi)
    roll(psi)  = b_roll  + ...

A plane floor would make the floor's part the first harmonic of the heading (``-u(psi) . s``
in pitch, ``v(psi) . s`` in roll, ``s`` the gradient); a real one, under a chassis resting on a
few contact points, adds the second and higher harmonics, differently in pitch and in roll.
Stands at evenly spread headings cancel them: the default spin stands at eight headings 45
degrees apart going round and again coming back (:func:`solve_station`, :func:`repeatability`). On
the twins' rough floors what remains is the floor's higher harmonics, a mrad or two.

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

__all__ = [
    "LevelStation",
    "Stand",
    "consistent_stands",
    "describe_levelling",
    "level_odometry",
    "repeatability",
    "solve_station",
    "tilt_still_carried",
]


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
    stands: int  # used in the solve
    repeat: float | None = None  # rad: tilt difference of the stands repeated at one heading (see repeatability)
    dropped: int = 0  # headings left out: the chassis rested two ways there (see consistent_stands)
    applied_pitch: float | None = None
    applied_roll: float | None = None

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d: dict) -> LevelStation:
        try:
            return cls(**{k: (None if d.get(k) is None else float(d[k])) if k in ("applied_pitch", "applied_roll",
                          "repeat") else int(d.get(k, 0)) if k in ("stands", "dropped") else float(d[k])
                          for k in cls.__dataclass_fields__})  # fmt: skip
        except (KeyError, TypeError, ValueError) as err:
            raise InputDataError(f"levelling station: expected {list(cls.__dataclass_fields__)}, found {d!r}") from err


def _harmonics(yaw: np.ndarray, order: int) -> np.ndarray:
    """Columns 1, cos psi, sin psi (, cos 2psi, sin 2psi): a reading as a function of the heading."""
    cols = [np.ones_like(yaw)]
    for k in range(1, order + 1):
        cols += [np.cos(k * yaw), np.sin(k * yaw)]
    return np.column_stack(cols)


def _distinct(yaws: np.ndarray, tol: float = 0.2) -> int:
    """Headings more than ``tol`` rad apart from each other."""
    kept: list[float] = []
    for y in yaws:
        if all(abs(np.angle(np.exp(1j * (y - k)))) > tol for k in kept):
            kept.append(float(y))
    return len(kept)


def solve_station(stands: Sequence[Stand], t: float = 0.0) -> LevelStation:
    """The bias from the stands on one spot: each axis's readings as a function of the heading, fitted
    by harmonics, whose constant term is the bias.

    Why not one plane for both axes (``pitch = -u.s + b``, ``roll = v.s + b``): a chassis on a real
    floor does not see the floor as a plane. It rests on a few contact points, and the long
    footprint averages the floor differently along than across, so pitch and roll respond to
    the same patch of floor with different gains, and the curvature of a roadway's floor shows
    up at twice the heading's frequency. Fitted per axis with the first harmonic (the slope) and,
    with five headings or more, the second (curvature and the footprint's shape), evenly spread
    headings cancel both and leave the bias. ``slope_x``/``slope_y`` report the first harmonic
    of the pitch; ``residual`` is the RMS misfit, and stands repeated at one heading say how
    repeatably the chassis rests (see :class:`LevelStation`).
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
    distinct = _distinct(yaw)
    order = 2 if distinct >= 5 else 1 if distinct >= 3 else 0
    A = _harmonics(yaw, order)
    if order == 0:  # two opposite headings: the first harmonic is what their mean cancels
        A = np.column_stack([np.ones_like(yaw), np.cos(yaw)])
    y = np.column_stack([[s.pitch for s in stands], [s.roll for s in stands]])
    x = np.linalg.lstsq(A, y, rcond=None)[0]
    r = y - A @ x
    dof = len(stands) - A.shape[1]
    residual = float(np.sqrt(np.sum(r * r) / (2 * dof))) if dof > 0 else 0.0
    sx, sy = (-x[1, 0], -x[2, 0]) if order >= 1 else (-x[1, 0], 0.0)
    return LevelStation(t=t, pitch=float(x[0, 0]), roll=float(x[0, 1]), slope_x=float(sx), slope_y=float(sy),
                        residual=residual, stands=len(stands))  # fmt: skip


def consistent_stands(stands: Sequence[Stand], max_repeat: float, tol: float = 0.2) -> tuple[list[Stand], int]:
    """The stands at headings where the chassis rested the same way each time, and how many headings
    were left out. A rigid chassis on an uneven floor can rest two ways facing one way (it rocks
    onto one diagonal pair of contacts or the other, like a four-legged table): such a heading's
    readings are a coin toss, and its stands would pull the bias by the rocking's half."""
    groups: list[list[Stand]] = []
    for s in stands:
        for g in groups:
            if abs(np.angle(np.exp(1j * (s.yaw - g[0].yaw)))) <= tol:
                g.append(s)
                break
        else:
            groups.append([s])
    kept: list[Stand] = []
    dropped = 0
    for g in groups:
        spread = max(max(s.pitch for s in g) - min(s.pitch for s in g), max(s.roll for s in g) - min(s.roll for s in g))
        if spread > max_repeat:
            dropped += 1
        else:
            kept += g
    return kept, dropped


def repeatability(stands: Sequence[Stand], tol: float = 0.2) -> float | None:
    """rad: the largest difference in tilt between two stands at the same heading (within ``tol``),
    i.e. how differently the chassis rested on the same floor facing the same way; None when no
    heading was stood at twice."""
    worst = None
    for i in range(len(stands)):
        for j in range(i + 1, len(stands)):
            if abs(np.angle(np.exp(1j * (stands[i].yaw - stands[j].yaw)))) <= tol:
                d = max(abs(stands[i].pitch - stands[j].pitch), abs(stands[i].roll - stands[j].roll))
                worst = d if worst is None else max(worst, d)
    return worst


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


def describe_levelling(info: dict | None) -> str | None:
    """One phrase of a ``metrics["levelling"]`` entry, for summaries and the report."""
    if not info:
        return None
    if info.get("status") != "levelled":
        g = info.get("possible_gradient_error_mm_per_m", 0.0)
        dz = 100 * info.get("possible_height_error_m", 0.0)
        return f"gradient not levelled: the tilt sensor's bias may put up to +-{g:.1f} mm/m in it (+-{dz:.1f} cm here)"
    st = [LevelStation.from_dict(s) for s in info.get("stations", [])]
    parts = []
    for s in st:
        p = s.applied_pitch if s.applied_pitch is not None else s.pitch
        r = s.applied_roll if s.applied_roll is not None else s.roll
        parts.append(f"pitch {1e3 * p:+.1f}, roll {1e3 * r:+.1f} mrad")
    return f"levelled at {len(st)} station(s): the tilt sensor read " + "; ".join(parts) + " high"
