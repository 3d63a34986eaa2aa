"""Ground truth of a simulated run: what really happened, for evaluating odometry, ICP and volumes.

File format ``tunnelbot-groundtruth/1`` (text, UTF-8, one file per run, usually ``*.gt.csv``)
------------------------------------------------------------------------------------------
Lines starting with ``#`` are the header, then one CSV header row, then one row per sample::

    # format: tunnelbot-groundtruth/1
    # clock: t is simulation time (s) on the twins' clock; host_time_ns is time.monotonic_ns() of the
    #        simulating process when the sample was taken (0 if not recorded). Never mix them.
    # frames: T_world_base, REP-103 (base x forward, y left, z up; world z up)
    # column: t [s] simulation time
    # column: host_time_ns [ns] ...
    # ...   (one "# column: NAME [UNIT] description" line per CSV column, in order)
    # world: {"format": "tunnelbot-world-truth/1", ...}     (TunnelWorld.truth() as one JSON line)
    # meta: {...}                                           (free JSON: seed, vehicle params, ...)
    t,host_time_ns,x,y,z,qx,qy,qz,qw,...
    0.000000,123456789,0.000000,...

Columns (units in brackets)
    t [s], host_time_ns [ns], x y z [m] (base origin in world), qx qy qz qw [1] (orientation of
    base in world, Hamilton, scalar last as in TUM), roll pitch yaw [rad] (R = Rz(yaw)Ry(pitch)Rx(roll)),
    v [m/s] forward speed over ground, omega [rad/s] yaw rate, slip_left slip_right [1]
    (1 − ground speed / track surface speed), sprocket_left sprocket_right [rad] (cumulative
    sprocket angles: encoder truth = angle·gear_ratio·ticks_per_rev/2π), flipper_fl flipper_fr
    flipper_rl flipper_rr [rad], distance [m] path length travelled, path_s [m] arc length of
    the tunnel centreline abreast of the vehicle, blocked [0/1] pushing against an obstacle.

Object volumes and cross-sections are in the ``# world:`` line. :func:`read_ground_truth`
returns columns as numpy arrays plus the parsed header; :meth:`GroundTruth.to_tum` writes a
TUM trajectory (``t x y z qx qy qz qw``) for trajectory-evaluation tools.
"""

from __future__ import annotations

import errno
import fcntl
import io
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import SimError

__all__ = [
    "COLUMNS",
    "FORMAT",
    "GroundTruth",
    "GroundTruthSample",
    "GroundTruthWriter",
    "quat_from_matrix",
    "read_ground_truth",
]

FORMAT = "tunnelbot-groundtruth/1"

#: (name, unit, description) of every CSV column, in file order.
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("t", "s", "simulation time on the twins' clock"),
    ("host_time_ns", "ns", "time.monotonic_ns() of the simulating process (0: not recorded)"),
    ("x", "m", "base origin in world"),
    ("y", "m", "base origin in world"),
    ("z", "m", "base origin in world"),
    ("qx", "1", "orientation of base in world (Hamilton, scalar last)"),
    ("qy", "1", ""),
    ("qz", "1", ""),
    ("qw", "1", ""),
    ("roll", "rad", "R = Rz(yaw) Ry(pitch) Rx(roll); roll > 0 left side up"),
    ("pitch", "rad", "pitch > 0 nose down"),
    ("yaw", "rad", "heading from world +x, CCW"),
    ("v", "m/s", "forward speed over ground"),
    ("omega", "rad/s", "yaw rate"),
    ("slip_left", "1", "1 - ground speed / track surface speed"),
    ("slip_right", "1", ""),
    ("sprocket_left", "rad", "cumulative sprocket angle (encoder truth)"),
    ("sprocket_right", "rad", ""),
    ("flipper_fl", "rad", "front-left arm angle, 0 horizontal outward, + raised"),
    ("flipper_fr", "rad", ""),
    ("flipper_rl", "rad", ""),
    ("flipper_rr", "rad", ""),
    ("distance", "m", "path length travelled"),
    ("path_s", "m", "tunnel centreline arc length abreast of the vehicle"),
    ("blocked", "0/1", "pushing against a wall, prop or obstacle"),
)
_NAMES = tuple(c[0] for c in COLUMNS)


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix, w >= 0 (TUM order, scalar last).

    ``R`` is taken as a rotation (``assume_valid``: not re-orthonormalised, half the cost per
    sample); the vehicle's attitude is one by construction.
    """
    q = Rotation.from_matrix(np.asarray(R, dtype=float)[:3, :3], assume_valid=True).as_quat()
    if q[3] < 0:
        q = -q
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def matrix_from_quat(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """3x3 rotation of a unit quaternion (x, y, z, w).

    The formula itself, not ``Rotation.from_quat``: that normalises first, which would move
    the matrices of a file's 9-digit quaternions by ~1e-9 (their norms are 1 to 9 digits).
    """
    x, y, z, w = qx, qy, qz, qw
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True, kw_only=True)
class GroundTruthSample:
    """The true state of the vehicle at one instant (see the module docstring for units)."""

    t: float
    host_time_ns: int = 0
    T_world_base: np.ndarray = field(repr=False)
    v: float
    omega: float
    slip_left: float
    slip_right: float
    sprocket_left: float
    sprocket_right: float
    flippers: tuple[float, float, float, float]
    pitch: float
    roll: float
    distance: float
    path_s: float
    blocked: bool = False

    @property
    def yaw(self) -> float:
        return math.atan2(self.T_world_base[1, 0], self.T_world_base[0, 0])

    def row(self) -> list[float | int]:
        T = self.T_world_base
        q = quat_from_matrix(T[:3, :3])
        return [self.t, int(self.host_time_ns), float(T[0, 3]), float(T[1, 3]), float(T[2, 3]), *q,
                self.roll, self.pitch, self.yaw, self.v, self.omega, self.slip_left, self.slip_right,
                self.sprocket_left, self.sprocket_right, *self.flippers, self.distance, self.path_s,
                int(self.blocked)]  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (column names as keys)."""
        return dict(zip(_NAMES, self.row(), strict=True))


class GroundTruthWriter:
    """Writes ``tunnelbot-groundtruth/1`` files; a context manager. Rows are flushed every ``flush_every`` samples.

    The writer holds an exclusive advisory lock (``flock``) on the file while it is open: a second
    writer on the same path (two simulations given one ``--ground-truth``) is refused before it
    truncates a byte, instead of interleaving two runs into one file.
    """

    def __init__(self, path: str | os.PathLike[str], *, world_truth: dict | None = None,
                 meta: dict | None = None, flush_every: int = 100) -> None:  # fmt: skip
        self.path = Path(path)
        self._f: io.TextIOBase | None = _open_locked(self.path)
        f = self._f
        f.write(f"# format: {FORMAT}\n")
        f.write("# clock: t is simulation time (s) on the twins' clock; host_time_ns is time.monotonic_ns() "
                "of the simulating process (0 if not recorded)\n")  # fmt: skip
        f.write("# frames: T_world_base, REP-103 (base x forward, y left, z up; world z up)\n")
        for name, unit, doc in COLUMNS:
            f.write(f"# column: {name} [{unit}] {doc}".rstrip() + "\n")
        f.write("# world: " + json.dumps(world_truth if world_truth is not None else {}, separators=(",", ":")) + "\n")
        f.write("# meta: " + json.dumps(meta or {}, separators=(",", ":"), default=_json_default) + "\n")
        f.write(",".join(_NAMES) + "\n")
        f.flush()  # a reader (or a second writer, refused) sees whose file it is at once
        self._n = 0
        self._flush_every = max(1, flush_every)

    def write(self, sample: GroundTruthSample) -> None:
        if self._f is None:
            raise SimError(f"ground truth: {self.path} is closed")
        vals = sample.row()
        self._f.write(",".join(_fmt(v) for v in vals) + "\n")
        self._n += 1
        if self._n % self._flush_every == 0:
            self._f.flush()

    @property
    def count(self) -> int:
        return self._n

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> GroundTruthWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _open_locked(path: Path) -> io.TextIOBase:
    """``path`` opened for writing, emptied only once this process holds its lock."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as err:
        raise SimError(f"ground truth: cannot write {path}: {err.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise SimError(
            f"ground truth: {path} is being written by another simulation; give each its own --ground-truth file"
        ) from None
    try:
        os.ftruncate(fd, 0)
    except OSError as err:  # a FIFO or a character device cannot be emptied: write to it as it is
        if err.errno not in (errno.EINVAL, errno.ESPIPE):
            os.close(fd)
            raise SimError(f"ground truth: cannot write {path}: {err.strerror}") from None
    return open(fd, "w", encoding="utf-8", newline="\n")


def _fmt(v: float | int) -> str:
    if isinstance(v, int):
        return str(v)
    return f"{v:.9g}"


def _json_default(o: object) -> object:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


@dataclass(frozen=True)
class GroundTruth:
    """A ground-truth file read back: ``columns[name]`` numpy arrays, the world truth and meta."""

    path: Path
    columns: dict[str, np.ndarray]
    world: dict
    meta: dict
    units: dict[str, str]

    def __len__(self) -> int:
        return len(self.columns["t"])

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise SimError(
                f"ground truth {self.path}: no column {name!r}; columns: {', '.join(self.columns)}"
            ) from None

    def poses(self) -> np.ndarray:
        """(N, 4, 4) T_world_base."""
        c = self.columns
        out = np.tile(np.eye(4), (len(self), 1, 1))
        for k in range(len(self)):
            out[k, :3, :3] = matrix_from_quat(c["qx"][k], c["qy"][k], c["qz"][k], c["qw"][k])
        out[:, 0, 3], out[:, 1, 3], out[:, 2, 3] = c["x"], c["y"], c["z"]
        return out

    def pose_at(self, t: float) -> np.ndarray:
        """T_world_base at simulation time t (linear in position, nearest sample in rotation)."""
        ts = self.columns["t"]
        if len(ts) == 0 or not ts[0] <= t <= ts[-1]:
            span = f"{ts[0]:g}..{ts[-1]:g} s" if len(ts) else "an empty file"
            raise SimError(f"ground truth {self.path}: t={t:g} s outside {span}")
        k = int(np.clip(np.searchsorted(ts, t), 1, len(ts) - 1))
        a = (t - ts[k - 1]) / max(1e-12, ts[k] - ts[k - 1])
        c = self.columns
        j = k if a >= 0.5 else k - 1
        T = np.eye(4)
        T[:3, :3] = matrix_from_quat(c["qx"][j], c["qy"][j], c["qz"][j], c["qw"][j])
        for i, n in enumerate("xyz"):
            T[i, 3] = (1 - a) * c[n][k - 1] + a * c[n][k]
        return T

    def to_tum(self, path: str | os.PathLike[str]) -> None:
        """Write ``t x y z qx qy qz qw`` (TUM RGB-D trajectory format), t in simulation seconds."""
        c = self.columns
        arr = np.column_stack([c[n] for n in ("t", "x", "y", "z", "qx", "qy", "qz", "qw")])
        np.savetxt(path, arr, fmt="%.9f", header="t x y z qx qy qz qw  (T_world_base, simulation time)")


def read_ground_truth(path: str | os.PathLike[str]) -> GroundTruth:
    """Read a ``tunnelbot-groundtruth/1`` file; a malformed file raises :class:`SimError` naming the line."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise SimError(f"ground truth: cannot read {p}: {err.strerror}") from None
    lines = text.splitlines()
    world: dict = {}
    meta: dict = {}
    units: dict[str, str] = {}
    fmt = None
    k = 0
    while k < len(lines) and lines[k].startswith("#"):
        body = lines[k][1:].strip()
        key, _, val = body.partition(":")
        val = val.strip()
        try:
            if key == "format":
                fmt = val
            elif key == "world":
                world = json.loads(val)
            elif key == "meta":
                meta = json.loads(val)
            elif key == "column":
                name, _, rest = val.partition(" ")
                units[name] = rest[1 : rest.find("]")] if rest.startswith("[") else ""
        except json.JSONDecodeError as err:
            raise SimError(f"ground truth {p}: line {k + 1}: bad JSON in '# {key}:' ({err.msg})") from None
        k += 1
    if fmt != FORMAT:
        raise SimError(f"ground truth {p}: expected '# format: {FORMAT}' in the header, found {fmt!r}")
    if k >= len(lines):
        raise SimError(f"ground truth {p}: no CSV header row after the '#' lines")
    names = lines[k].split(",")
    rows = []
    for j, line in enumerate(lines[k + 1 :], start=k + 2):
        if not line.strip():
            continue
        parts = line.split(",")
        if len(parts) != len(names):
            if j == len(lines):  # a run killed mid-write leaves a partial last line
                break
            raise SimError(f"ground truth {p}: line {j}: expected {len(names)} values, found {len(parts)}")
        try:
            rows.append([int(x) if n == "host_time_ns" else float(x) for n, x in zip(names, parts, strict=True)])
        except ValueError:
            raise SimError(f"ground truth {p}: line {j}: not a number in {line[:60]!r}") from None
    cols = {}
    for i, n in enumerate(names):
        dtype = np.int64 if n == "host_time_ns" else float
        cols[n] = np.array([r[i] for r in rows], dtype=dtype)
    return GroundTruth(path=p, columns=cols, world=world, meta=meta, units=units)
