"""How far the pivots on the spot really turned, per radian the odometry counted (the skid-steer's slip).

A skid-steer's tracks slip sideways as it turns, by an amount that depends on the turn rate and
the floor: the robot's ``steering_efficiency`` is right at one rate. Each pivot between two
registered frames measures it at the pivot's rate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .suggestions import Suggestion
from .trajectory import Trajectory

__all__ = ["PIVOT_MEASURED", "PIVOT_RADIUS", "TurnRatio", "describe_pivot_turn", "pivot_turn_ratio",
           "steering_suggestion"]  # fmt: skip


@dataclass(frozen=True)
class TurnRatio:
    """How far the robot really turned in its pivots on the spot, per radian its odometry counted.

    A skid-steer's tracks slip sideways as it turns, and by how much depends on the turn rate
    and the floor: the robot's steering efficiency is right at one rate. Each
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


def steering_suggestion(info: dict | None) -> Suggestion | None:
    """The pivots' measured turn ratio as a suggestion; None when the pivots agree with the odometry
    (within 0.5 %, or within 3 sigma) or there is too little evidence (under 3 pivots)."""
    if not info or info.get("sigma") is None or info["pivots"] < 3:
        return None
    k, sg = info["ratio"], info["sigma"]
    if abs(k - 1.0) <= max(0.005, 3.0 * sg):
        return None
    return Suggestion(quantity="pivot_turn_ratio", value=(k,), unit="",
                      evidence=f"{info['pivots']} pivots, sigma {sg:.4f}")  # fmt: skip
