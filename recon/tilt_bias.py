"""The tilt sensor's bias from the spots of floor a run stood on facing both ways (look-backs, return trips).

A levelling spin (:mod:`.levelling`) measures the bias on purpose; a run that was not levelled
may still have stood on one spot facing two ways, and this finds the bias from those stands.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .suggestions import Suggestion
from .trajectory import Trajectory

__all__ = ["TiltBias", "TiltBiasConfig", "describe_tilt_bias", "estimate_tilt_bias", "tilt_mount_suggestion"]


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


def tilt_mount_suggestion(info: dict | None) -> Suggestion | None:
    """A removed ``metrics["tilt_bias"]`` estimate as a suggestion: it belongs in the tilt sensor's
    mount, which the robot's odometry takes out of every reading live."""
    if not info or info.get("status") != "removed":
        return None
    return Suggestion(quantity="tilt_sensor_bias", value=(info["pitch_rad"], info["roll_rad"]), unit="rad",
                      evidence=f"{info.get('spots', '?')} spots faced both ways")  # fmt: skip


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
