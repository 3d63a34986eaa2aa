"""A procedural underground roadway: the world the simulated robot drives in and its sensors see.

Why procedural: tests and the demo need a tunnel whose every number is known (debris volumes,
cross-sections, where the featureless stretch starts) yet which looks like a coal-mine
roadway to ICP, the Kinect and the inspection code. One seed and a handful of parameters
give the same world on every machine.

Geometry
--------
* The **centreline** lies in the horizontal plane: straight, then a circular arc of constant
  ``curvature`` (1/m, positive turns left) from ``curve_start`` for ``curve_length`` metres,
  then straight again. ``s`` is the horizontal arc length along it (m). The floor rises by
  ``tan(slope)`` per metre of ``s`` plus gentle undulations; the floor tilts across by
  ``cross_slope`` (positive: the left side, +d, is higher).
* Path frame at ``s``: origin on the centreline at floor level, ``t`` horizontal along the
  heading, ``n`` horizontal to the left, ``z`` up. A point is ``(s, d, h)``: arc length,
  lateral offset (left positive), height above the centreline floor level.
* **Cross-section**: ``arch`` (vertical walls, half-elliptic roof of rise ``arch_rise``) or
  ``rectangular``. Walls and roof are displaced along their normal by a smooth random field
  of RMS ``wall_roughness`` (sum of random Fourier modes, wavelengths 0.25–2.5 m).
* **Floor** height is an analytic function: centreline level, cross slope, small-scale
  bumps (RMS ``floor_roughness``) and the debris piles. :meth:`TunnelWorld.floor_height`
  evaluates it directly (no ray cast), which keeps the 1 kHz vehicle physics cheap.
* **Debris piles**: raised-cosine elliptic mounds (axes along / across the roadway) whose
  surface is modulated by ``±roughness`` relative relief. Their true volume above the floor
  is computed by **fine numerical integration** (midpoint rule on a 1000 x 1000 grid over
  the footprint, relative error < 1e-5) of the generated height function; the analytic
  volume of the smooth envelope, ``π·H·a·b·(1/2 − 2/π²)``, is given beside it. Heights are
  added vertically to the floor, so the volume above the floor is exactly ∫∫ h dx dy.
* **Supports**: rows every ``support_spacing`` metres of hydraulic props (two vertical
  cylinders carrying a steel crossbar under the roof) or of steel arches following the
  section. None inside the featureless span.
* **Obstacles**: boxes or cylinders standing on the floor.
* **Featureless span**: ``featureless_start`` .. ``+featureless_length``: smooth walls, flat
  floor, no supports, no debris, no obstacles — translation along the axis is unobservable
  for ICP there. The roughness fades in/out over 0.5 m at its ends.
* The tunnel is closed by a wall behind ``s = 0`` and a working face at ``s = length``.

Units: m, rad. World frame: z up; the tunnel starts at the origin heading +x.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ..typed_yaml import from_mapping, load_yaml, param, to_mapping
from .errors import SimError

__all__ = [
    "CLASS_NAMES",
    "DebrisPile",
    "MeshWorld",
    "Obstacle",
    "TunnelWorld",
    "WorldConfig",
    "load_world",
]

#: Surface classes; the ray caster reports them per hit (KinectSim labels, colours).
CLASS_NAMES: tuple[str, ...] = ("none", "wall", "floor", "support", "obstacle", "face")
WALL, FLOOR, SUPPORT, OBSTACLE, FACE = 1, 2, 3, 4, 5

_FADE = 0.5  # m, roughness fades in/out at the ends of the featureless span
_BELOW = 0.15  # m, walls reach this far below the floor so floor and wall always meet


@dataclass(frozen=True, kw_only=True)
class DebrisPile:
    """A heap of broken rock on the floor, centred at arc length ``s`` and lateral ``offset``."""

    s: float = param(unit="m", ge=0.0, doc="arc length of the pile centre")
    offset: float = param(default=0.0, unit="m", ge=-10.0, le=10.0, doc="lateral offset of the centre, left +")
    length: float = param(default=1.2, unit="m", gt=0.05, le=10.0, doc="footprint extent along the roadway")
    width: float = param(default=1.0, unit="m", gt=0.05, le=10.0, doc="footprint extent across the roadway")
    height: float = param(default=0.3, unit="m", gt=0.0, le=3.0, doc="peak height above the floor")
    roughness: float = param(default=0.2, ge=0.0, le=0.5, doc="relative relief of the rock surface")


@dataclass(frozen=True, kw_only=True)
class Obstacle:
    """Something standing on the floor: a box (timber chock, crate) or a cylinder (barrel)."""

    s: float = param(unit="m", ge=0.0)
    offset: float = param(default=0.0, unit="m", ge=-10.0, le=10.0)
    kind: Literal["box", "cylinder"] = "box"
    length: float = param(default=0.4, unit="m", gt=0.01, le=10.0, doc="along the roadway (box) or diameter")
    width: float = param(default=0.4, unit="m", gt=0.01, le=10.0, doc="across the roadway (box only)")
    height: float = param(default=0.4, unit="m", gt=0.01, le=5.0)
    yaw: float = param(default=0.0, unit="rad", ge=-math.pi, le=math.pi, doc="rotation from the roadway axis")


@dataclass(frozen=True, kw_only=True)
class WorldConfig:
    """Parameters of a procedural roadway (load with :func:`load_world`)."""

    seed: int = param(default=0, ge=0, le=2**32 - 1)
    length: float = param(default=60.0, unit="m", ge=3.0, le=2000.0)
    curvature: float = param(default=0.0, unit="1/m", ge=-0.2, le=0.2, doc="of the curved part; + turns left")
    curve_start: float = param(default=0.0, unit="m", ge=0.0)
    curve_length: float | None = param(default=None, unit="m", ge=0.0, doc="default: to the end")
    slope: float = param(default=0.0, unit="rad", ge=-0.5, le=0.5, doc="grade along the axis, + climbs")
    cross_slope: float = param(default=0.0, unit="rad", ge=-0.3, le=0.3, doc="floor tilt across, + left side up")
    undulation: float = param(default=0.05, unit="m", ge=0.0, le=1.0, doc="amplitude of long floor waves")
    floor_roughness: float = param(default=0.01, unit="m", ge=0.0, le=0.2, doc="RMS of small floor bumps")
    section: Literal["arch", "rectangular"] = "arch"
    width: float = param(default=4.0, unit="m", ge=1.0, le=20.0)
    height: float = param(default=3.0, unit="m", ge=1.0, le=15.0, doc="floor to roof crown")
    arch_rise: float | None = param(default=None, unit="m", gt=0.0, doc="roof rise of an arch; default width/3")
    wall_roughness: float = param(default=0.04, unit="m", ge=0.0, le=0.5, doc="RMS wall displacement")
    support_kind: Literal["props", "arches", "none"] = "props"
    support_spacing: float = param(default=1.5, unit="m", gt=0.2, le=100.0)
    support_start: float = param(default=2.0, unit="m", ge=0.0)
    support_offset: float | None = param(default=None, unit="m", gt=0.0, doc="|d| of the props; default W/2-0.4")
    prop_radius: float = param(default=0.09, unit="m", gt=0.01, le=0.5)
    debris: tuple[DebrisPile, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    featureless_start: float | None = param(default=None, unit="m", ge=0.0)
    featureless_length: float = param(default=0.0, unit="m", ge=0.0)
    wall_resolution: float = param(default=0.1, unit="m", ge=0.02, le=1.0, doc="mesh spacing of walls and roof")
    floor_resolution: float = param(default=0.05, unit="m", ge=0.01, le=1.0, doc="mesh spacing of the floor")
    station_spacing: float = param(default=1.0, unit="m", gt=0.05, doc="spacing of truth cross-sections")

    # ---- derived ------------------------------------------------------------------------
    @property
    def rise(self) -> float:
        """Roof rise of the arch (0 for a rectangular section)."""
        if self.section == "rectangular":
            return 0.0
        return self.arch_rise if self.arch_rise is not None else self.width / 3.0

    @property
    def curve_end(self) -> float:
        if self.curvature == 0.0:
            return self.curve_start
        end = self.length if self.curve_length is None else self.curve_start + self.curve_length
        return min(end, self.length)

    @property
    def featureless_span(self) -> tuple[float, float] | None:
        if self.featureless_start is None or self.featureless_length <= 0.0:
            return None
        return (self.featureless_start, self.featureless_start + self.featureless_length)

    @property
    def prop_offset(self) -> float:
        return self.support_offset if self.support_offset is not None else self.width / 2 - 0.4

    def validate(self, fail) -> None:
        if self.rise >= self.height - 0.3:
            fail("arch_rise", f"less than height - 0.3 m ({self.height - 0.3:g} m)", f"{self.rise:g} m")
        if self.curvature != 0.0:
            if abs(1.0 / self.curvature) < self.width:
                fail("curvature", f"a radius of at least the width ({self.width:g} m)", f"{1 / self.curvature:g} m")
            turn = abs(self.curvature) * (self.curve_end - self.curve_start)
            if turn > 0.9 * math.pi:
                fail("curve_length", "a total turn below 0.9*pi rad", f"{turn:.3f} rad")
            if self.curve_start >= self.length:
                fail("curve_start", f"less than length ({self.length:g} m)", f"{self.curve_start:g} m")
        span = self.featureless_span
        if span is not None and span[1] > self.length:
            fail("featureless_length", f"a span ending before length ({self.length:g} m)", f"end at {span[1]:g} m")
        if self.support_kind == "props" and not 0.2 < self.prop_offset < self.width / 2 - self.prop_radius:
            fail(
                "support_offset",
                f"between 0.2 m and width/2 - prop_radius ({self.width / 2 - self.prop_radius:g} m)",
                f"{self.prop_offset:g} m",
            )
        half = self.width / 2
        for i, pile in enumerate(self.debris):
            if pile.s - pile.length / 2 < 0.0 or pile.s + pile.length / 2 > self.length:
                fail(f"debris[{i}].s", f"a footprint inside 0..{self.length:g} m", f"{pile.s:g} m")
            if abs(pile.offset) + pile.width / 2 > half - 0.05:
                fail(f"debris[{i}].offset", f"|offset| + width/2 <= {half - 0.05:g} m", f"{pile.offset:g} m")
            if span is not None and _overlaps(pile.s - pile.length / 2, pile.s + pile.length / 2, *span):
                fail(f"debris[{i}].s", f"outside the featureless span {span[0]:g}..{span[1]:g} m", f"{pile.s:g} m")
        for i, ob in enumerate(self.obstacles):
            r = math.hypot(ob.length, ob.width if ob.kind == "box" else ob.length) / 2
            if not r <= ob.s <= self.length - r:
                fail(f"obstacles[{i}].s", f"a footprint inside 0..{self.length:g} m", f"{ob.s:g} m")
            if abs(ob.offset) + r > half:
                fail(f"obstacles[{i}].offset", f"|offset| + half diagonal <= {half:g} m", f"{ob.offset:g} m")
            if ob.height >= self.height - self.rise:
                fail(f"obstacles[{i}].height", f"below the wall height ({self.height - self.rise:g} m)", f"{ob.height}")
            if span is not None and _overlaps(ob.s - r, ob.s + r, *span):
                fail(f"obstacles[{i}].s", f"outside the featureless span {span[0]:g}..{span[1]:g} m", f"{ob.s:g} m")


def _overlaps(a0: float, a1: float, b0: float, b1: float) -> bool:
    return a0 < b1 and b0 < a1


def load_world(path: str | os.PathLike[str]) -> WorldConfig:
    """Load and validate a world YAML file; a bad file raises one-line :class:`SchemaError`."""
    return load_yaml(WorldConfig, path)


def world_from_mapping(data: Any, *, source: str = "<world>") -> WorldConfig:
    """Build a :class:`WorldConfig` from plain data (e.g. a ``world:`` block of another file)."""
    return from_mapping(WorldConfig, data, source=source)


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Modes:
    """A smooth zero-mean random field of unit RMS: sum of random Fourier modes in 2D."""

    k1: np.ndarray
    k2: np.ndarray
    phase: np.ndarray

    @classmethod
    def make(cls, rng: np.random.Generator, n: int, lam_min: float, lam_max: float) -> _Modes:
        lam = np.exp(rng.uniform(math.log(lam_min), math.log(lam_max), n))
        ang = rng.uniform(0, 2 * math.pi, n)
        k = 2 * math.pi / lam
        return cls(k * np.cos(ang), k * np.sin(ang), rng.uniform(0, 2 * math.pi, n))

    def __call__(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        arg = a[..., None] * self.k1 + b[..., None] * self.k2 + self.phase
        return np.cos(arg).sum(axis=-1) * math.sqrt(2.0 / len(self.k1))


@dataclass(frozen=True, kw_only=True)
class _Pile:
    index: int
    cfg: DebrisPile
    cx: float
    cy: float
    heading: float
    modes: _Modes
    norm: float  # divides the modes so |relief| <= 1

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height above the floor (m) at world x, y; zero outside the footprint."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        dx, dy = x - self.cx, y - self.cy
        a = c * dx + s * dy
        b = -s * dx + c * dy
        return self.local_height(a, b)

    def local_height(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        ra, rb = self.cfg.length / 2, self.cfg.width / 2
        r = np.sqrt((a / ra) ** 2 + (b / rb) ** 2)
        inside = r < 1.0
        out = np.zeros(np.shape(a))
        if np.any(inside):
            ai, bi, ri = a[inside], b[inside], r[inside]
            env = 0.5 * self.cfg.height * (1.0 + np.cos(math.pi * ri))
            relief = self.modes(ai, bi) / self.norm if self.cfg.roughness > 0 else 0.0
            out[inside] = env * (1.0 + self.cfg.roughness * relief)
        return out

    @property
    def envelope_volume(self) -> float:
        """Exact volume of the smooth raised-cosine envelope: π·H·a·b·(1/2 − 2/π²)."""
        return math.pi * self.cfg.height * self.cfg.length / 2 * self.cfg.width / 2 * (0.5 - 2.0 / math.pi**2)

    def integrated_volume(self, n: int = 1000) -> float:
        """Volume above the floor by the midpoint rule on an n x n grid over the footprint."""
        ra, rb = self.cfg.length / 2, self.cfg.width / 2
        da, db = 2 * ra / n, 2 * rb / n
        a = -ra + da * (np.arange(n) + 0.5)
        b = -rb + db * (np.arange(n) + 0.5)
        total = 0.0
        for chunk in np.array_split(np.arange(n), 10):  # bounded memory
            A, B = np.meshgrid(a[chunk], b, indexing="ij")
            total += float(self.local_height(A, B).sum())
        return total * da * db


class TunnelWorld:
    """The roadway as geometry (open3d mesh + RaycastingScene) and as analytic functions.

    Build it from a :class:`WorldConfig`. ``scene`` answers ray casts for the range sensor
    and the Kinect; :meth:`floor_height` is analytic for the vehicle physics; :meth:`truth`
    gives the numbers an evaluation compares against.
    """

    def __init__(self, config: WorldConfig) -> None:
        import open3d as o3d

        self.config = config
        cfg = config
        rng = np.random.default_rng(cfg.seed)
        self._wall_modes = _Modes.make(rng, 48, 0.25, 2.5)
        self._floor_modes = _Modes.make(rng, 16, 0.3, 2.0)
        self._und_phase = rng.uniform(0, 2 * math.pi, 2)
        self._kappa = cfg.curvature
        self._cs, self._ce = cfg.curve_start, cfg.curve_end
        self._tan_slope = math.tan(cfg.slope)
        self._tan_cross = math.tan(cfg.cross_slope)
        # The arc: centre, end point and heading.
        p0 = np.array([self._cs, 0.0])
        if self._kappa != 0.0:
            self._R = 1.0 / self._kappa
            self._C = p0 + np.array([0.0, self._R])
            self._psi_e = self._kappa * (self._ce - self._cs)
            self._Pe = p0 + self._R * np.array([math.sin(self._psi_e), 1 - math.cos(self._psi_e)])
        else:
            self._R = math.inf
            self._C = None
            self._psi_e = 0.0
            self._Pe = p0
        self.piles: list[_Pile] = []
        for i, pc in enumerate(cfg.debris):
            (cx, cy), hd = self._xy_of(np.array([pc.s]), np.array([pc.offset])), self.heading(np.array([pc.s]))[0]
            modes = _Modes.make(np.random.default_rng([cfg.seed, 1000 + i]), 12, 0.08, 0.5)
            # normalise the relief to |max| = 1 over the footprint, so heights stay >= 0 for roughness <= 0.5
            ga, gb = np.meshgrid(
                np.linspace(-pc.length / 2, pc.length / 2, 121), np.linspace(-pc.width / 2, pc.width / 2, 121)
            )
            norm = float(np.abs(modes(ga, gb)).max())
            self.piles.append(
                _Pile(index=i, cfg=pc, cx=float(cx[0]), cy=float(cy[0]), heading=float(hd), modes=modes, norm=norm)
            )
        self._volumes = [p.integrated_volume() for p in self.piles]

        parts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        parts[WALL] = self._shell_mesh()
        parts[FLOOR] = self._floor_mesh()
        parts[FACE] = self._end_faces()
        sup = self._support_mesh()
        if sup is not None:
            parts[SUPPORT] = sup
        obs = self._obstacle_mesh()
        if obs is not None:
            parts[OBSTACLE] = obs
        self._parts = parts
        self.scene = o3d.t.geometry.RaycastingScene()
        #: geometry id in ``scene`` → surface class (index into :data:`CLASS_NAMES`)
        self.geometry_class: dict[int, int] = {}
        for cls, (v, t) in parts.items():
            gid = self.scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
            self.geometry_class[int(gid)] = cls
        lut = np.zeros(max(self.geometry_class) + 2, dtype=np.uint8)
        for gid, cls in self.geometry_class.items():
            lut[gid] = cls
        self._class_lut = lut  # the invalid id (2**32-1) is mapped by clipping to the last slot (0)

    # ---- centreline -------------------------------------------------------------------------
    @property
    def length(self) -> float:
        return self.config.length

    def heading(self, s: np.ndarray | float) -> np.ndarray:
        """Heading (rad, from +x, CCW) of the centreline at arc length ``s``."""
        s = np.asarray(s, dtype=float)
        return self._kappa * np.clip(s - self._cs, 0.0, self._ce - self._cs)

    def _centre_xy(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(s, dtype=float)
        x = s.copy()
        y = np.zeros_like(s)
        if self._kappa != 0.0:
            arc = (s > self._cs) & (s <= self._ce)
            psi = self._kappa * (s[arc] - self._cs)
            x[arc] = self._cs + self._R * np.sin(psi)
            y[arc] = self._R * (1 - np.cos(psi))
            after = s > self._ce
            ds = s[after] - self._ce
            x[after] = self._Pe[0] + ds * math.cos(self._psi_e)
            y[after] = self._Pe[1] + ds * math.sin(self._psi_e)
        return x, y

    def _xy_of(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, y = self._centre_xy(s)
        psi = self.heading(s)
        return x - d * np.sin(psi), y + d * np.cos(psi)

    def _mask(self, s: np.ndarray) -> np.ndarray:
        """1 outside the featureless span, 0 inside, linear fades of _FADE at its ends."""
        s = np.asarray(s, dtype=float)
        span = self.config.featureless_span
        if span is None:
            return np.ones_like(s)
        a, b = span
        inside = np.clip(np.minimum(s - a, b - s) / _FADE, 0.0, 1.0)
        return 1.0 - inside

    def centre_z(self, s: np.ndarray | float) -> np.ndarray:
        """Floor level on the centreline (m): grade plus long undulations."""
        s = np.asarray(s, dtype=float)
        und = self.config.undulation * (
            0.6 * np.sin(2 * math.pi * s / 13.0 + self._und_phase[0])
            + 0.4 * np.sin(2 * math.pi * s / 7.0 + self._und_phase[1])
        )
        return s * self._tan_slope + und * self._mask(s)

    def centerline(self, s: float) -> np.ndarray:
        """``T_world_path`` at arc length ``s``: x along the (sloped) axis, y left, z up-ish; origin at floor level."""
        s = float(np.clip(s, 0.0, self.length))
        x, y = self._centre_xy(np.array([s]))
        psi = float(self.heading(np.array([s]))[0])
        h = 1e-3
        dz = float((self.centre_z(s + h) - self.centre_z(s - h)) / (2 * h))
        t = np.array([math.cos(psi), math.sin(psi), dz])
        t /= np.linalg.norm(t)
        n = np.array([-math.sin(psi), math.cos(psi), 0.0])
        z = np.cross(t, n)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2] = t, n, z
        T[:3, 3] = [x[0], y[0], float(self.centre_z(s))]
        return T

    def route(self, spacing: float = 0.5, *, start: float = 0.0, end: float | None = None) -> np.ndarray:
        """(N, 3) waypoints along the centreline on the floor, every ``spacing`` m of arc length."""
        if spacing <= 0:
            raise SimError(f"route: spacing must be > 0 m, got {spacing}")
        end = self.length if end is None else end
        s = np.arange(start, end + 1e-9, spacing)
        x, y = self._centre_xy(s)
        return np.column_stack([x, y, self.floor_height(x, y)])

    def project(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World x, y → (s, d) path coordinates (closest centreline piece; analytic)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if self._kappa == 0.0:
            return x.copy(), y.copy()
        s1, d1 = x, y
        v0 = x - self._C[0]
        v1 = y - self._C[1]
        rho = np.hypot(v0, v1)
        sg = math.copysign(1.0, self._R)
        nx, ny = -sg * v0 / np.maximum(rho, 1e-12), -sg * v1 / np.maximum(rho, 1e-12)
        psi = np.arctan2(-nx, ny)
        s2 = self._cs + psi / self._kappa
        d2 = self._R - sg * rho
        te = (math.cos(self._psi_e), math.sin(self._psi_e))
        ex, ey = x - self._Pe[0], y - self._Pe[1]
        s3 = self._ce + ex * te[0] + ey * te[1]
        d3 = -ex * te[1] + ey * te[0]
        inf = np.inf
        c1 = np.where(s1 <= self._cs, np.abs(d1), inf)
        c2 = np.where((s2 >= self._cs) & (s2 <= self._ce), np.abs(d2), inf)
        c3 = np.where(s3 >= self._ce, np.abs(d3), inf)
        best = np.argmin(np.stack([c1, c2, c3]), axis=0)
        none = ~np.isfinite(np.minimum(np.minimum(c1, c2), c3))
        # In the wedge outside every piece's range (far from the tunnel): use the nearest end point.
        best = np.where(none & (np.hypot(x - self._cs, y) < np.hypot(ex, ey)), 0, np.where(none, 2, best))
        s = np.choose(best, [s1, s2, s3])
        d = np.choose(best, [d1, d2, d3])
        return s, d

    # ---- floor ---------------------------------------------------------------------------------
    def _floor_base_sd(self, s: np.ndarray, d: np.ndarray) -> np.ndarray:
        bumps = self.config.floor_roughness * self._floor_modes(s, d) * self._mask(s)
        return self.centre_z(s) + d * self._tan_cross + bumps

    def _debris_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        out = np.zeros(np.shape(x))
        for p in self.piles:
            r = max(p.cfg.length, p.cfg.width) / 2
            near = (np.abs(x - p.cx) < r) & (np.abs(y - p.cy) < r)
            if np.any(near):
                out[near] += p.height(x[near], y[near])
        return out

    def floor_height(self, x: np.ndarray | float, y: np.ndarray | float, *, debris: bool = True) -> np.ndarray:
        """Floor height z (m) at world x, y, debris piles included unless ``debris=False``. Analytic."""
        scalar = np.ndim(x) == 0 and np.ndim(y) == 0
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        s, d = self.project(x, y)
        z = self._floor_base_sd(s, d)
        if debris and self.piles:
            z = z + self._debris_xy(x, y)
        return z[0] if scalar else z

    def height_above_floor_level(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cheap, for texturing: (height above the nominal floor line without bumps, debris height) at points (N, 3)."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        s, d = self.project(p[:, 0], p[:, 1])
        h = p[:, 2] - self.centre_z(s) - d * self._tan_cross
        deb = self._debris_xy(p[:, 0], p[:, 1]) if self.piles else np.zeros(len(p))
        return h, deb

    def debris_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height (m) of the debris piles above the floor at world x, y (0 off the piles)."""
        return self._debris_xy(np.asarray(x, dtype=float), np.asarray(y, dtype=float))

    def floor_normal(self, x: np.ndarray | float, y: np.ndarray | float, *, eps: float = 0.01) -> np.ndarray:
        """Unit upward floor normal(s) at world x, y by central differences of :meth:`floor_height`."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        xs = np.concatenate([x + eps, x - eps, x, x])
        ys = np.concatenate([y, y, y + eps, y - eps])
        z = self.floor_height(xs, ys).reshape(4, -1)
        gx = (z[0] - z[1]) / (2 * eps)
        gy = (z[2] - z[3]) / (2 * eps)
        n = np.column_stack([-gx, -gy, np.ones_like(gx)])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return n[0] if n.shape[0] == 1 else n

    # ---- cross-section -------------------------------------------------------------------------
    def _profile(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Nominal section sampled at n points: (u, d, h, nd, nh) from the left wall foot to the right."""
        cfg = self.config
        a = cfg.width / 2
        b = cfg.rise
        hw = cfg.height - b
        lo = -_BELOW - abs(self._tan_cross) * a
        wall = hw - lo
        if b > 0:  # half-ellipse perimeter (Ramanujan) for the parameterisation
            h_ = ((a - b) / (a + b)) ** 2
            roof = math.pi * (a + b) * (1 + 3 * h_ / (10 + math.sqrt(4 - 3 * h_))) / 2
        else:
            roof = 2 * a
        total = 2 * wall + roof
        u = np.linspace(0.0, total, n)
        d = np.empty(n)
        h = np.empty(n)
        nd = np.empty(n)
        nh = np.empty(n)
        left = u <= wall
        d[left], h[left], nd[left], nh[left] = a, lo + u[left], 1.0, 0.0
        right = u >= wall + roof
        d[right], h[right], nd[right], nh[right] = -a, hw + wall + roof - u[right], -1.0, 0.0
        mid = ~left & ~right
        f = (u[mid] - wall) / roof
        if b > 0:
            # uniform in the ellipse angle is close enough to uniform in arc length for meshing
            th = math.pi * f
            d[mid], h[mid] = a * np.cos(th), hw + b * np.sin(th)
            gn = np.column_stack([np.cos(th) / a, np.sin(th) / b])
            gn /= np.linalg.norm(gn, axis=1, keepdims=True)
            nd[mid], nh[mid] = gn[:, 0], gn[:, 1]
        else:
            d[mid], h[mid], nd[mid], nh[mid] = a - 2 * a * f, hw, 0.0, 1.0
        if b == 0:  # rectangular corners: average the normals so the displacement is continuous
            for i in (int(np.searchsorted(u, wall)), int(np.searchsorted(u, wall + roof))):
                i = min(i, n - 1)
                nd[i], nh[i] = nd[i] / math.sqrt(2), 1 / math.sqrt(2)
        return u, d, h, nd, nh

    def _ring(self, s: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Displaced section at stations s: (d, h) arrays of shape (len(s), n)."""
        u, d, h, nd, nh = self._profile(n)
        S = s[:, None]
        rough = self.config.wall_roughness * self._wall_modes(np.broadcast_to(S, (len(s), n)), u[None, :])
        rough = rough * self._mask(s)[:, None]
        return d[None, :] + rough * nd[None, :], h[None, :] + rough * nh[None, :]

    def _ring_points(self, s: np.ndarray, n: int) -> np.ndarray:
        D, H = self._ring(s, n)
        S = np.broadcast_to(s[:, None], D.shape)
        x, y = self._xy_of(S.ravel(), D.ravel())
        z = self.centre_z(S.ravel()) + H.ravel()
        return np.column_stack([x, y, z]).reshape(len(s), n, 3)

    def _n_profile(self) -> int:
        u, *_ = self._profile(8)
        return max(16, (math.ceil(u[-1] / self.config.wall_resolution)) + 1)

    def _shell_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        s = np.linspace(0.0, cfg.length, max(2, (math.ceil(cfg.length / cfg.wall_resolution)) + 1))
        m = self._n_profile()
        pts = self._ring_points(s, m)
        return pts.reshape(-1, 3), _grid_triangles(len(s), m)

    def _floor_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        res = cfg.floor_resolution
        s = np.linspace(0.0, cfg.length, max(2, (math.ceil(cfg.length / res)) + 1))
        half = cfg.width / 2 + 0.2
        d = np.linspace(-half, half, max(2, (math.ceil(2 * half / res)) + 1))
        S, D = np.meshgrid(s, d, indexing="ij")
        x, y = self._xy_of(S.ravel(), D.ravel())
        z = self._floor_base_sd(S.ravel(), D.ravel())
        if self.piles:
            z = z + self._debris_xy(x, y)
        return np.column_stack([x, y, z]), _grid_triangles(len(s), len(d))

    def _end_faces(self) -> tuple[np.ndarray, np.ndarray]:
        m = self._n_profile()
        verts, tris = [], []
        for k, s0 in enumerate((0.0, self.config.length)):
            ring = self._ring_points(np.array([s0]), m)[0]
            T = self.centerline(s0)
            centre = T[:3, 3] + np.array([0, 0, self.config.height / 2])
            base = k * (m + 1)
            verts.append(np.vstack([ring, centre]))
            idx = np.arange(m - 1)
            fan = np.column_stack([np.full(m - 1, base + m), base + idx, base + idx + 1])
            fan = np.vstack([fan, [base + m, base + m - 1, base]])
            tris.append(fan if k == 1 else fan[:, ::-1])
        return np.vstack(verts), np.vstack(tris)

    def _support_stations(self) -> np.ndarray:
        cfg = self.config
        if cfg.support_kind == "none":
            return np.zeros(0)
        s = np.arange(cfg.support_start, cfg.length - 0.5, cfg.support_spacing)
        span = cfg.featureless_span
        if span is not None:
            s = s[(s < span[0] - _FADE) | (s > span[1] + _FADE)]
        return s

    def _roof_h(self, d: float) -> float:
        cfg = self.config
        hw = cfg.height - cfg.rise
        if cfg.rise == 0:
            return cfg.height
        a = cfg.width / 2
        return hw + cfg.rise * math.sqrt(max(0.0, 1 - (d / a) ** 2))

    def _support_mesh(self) -> tuple[np.ndarray, np.ndarray] | None:
        import open3d as o3d

        cfg = self.config
        stations = self._support_stations()
        if len(stations) == 0:
            return None
        meshes = o3d.geometry.TriangleMesh()
        self._supports_truth: list[dict] = []
        if cfg.support_kind == "props":
            off = cfg.prop_offset
            beam_h = 0.16
            beam_top = self._roof_h(off + cfg.prop_radius) - 2 * cfg.wall_roughness - 0.02
            for s0 in stations:
                T = self.centerline(float(s0))
                psi = float(self.heading(s0))
                feet = []
                for side in (1.0, -1.0):
                    (x,), (y,) = self._xy_of(np.array([s0]), np.array([side * off]))
                    z0 = float(self.floor_height(x, y)) - 0.03
                    top = float(self.centre_z(s0)) + beam_top - beam_h
                    cyl = o3d.geometry.TriangleMesh.create_cylinder(cfg.prop_radius, top - z0, resolution=16, split=1)
                    cyl.translate([x, y, (top + z0) / 2])
                    meshes += cyl
                    feet.append([float(x), float(y), z0 + 0.03])
                beam_len = 2 * off + 0.4
                box = o3d.geometry.TriangleMesh.create_box(0.2, beam_len, beam_h)
                box.translate([-0.1, -beam_len / 2, 0.0])
                R = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
                box.rotate(R, center=(0, 0, 0))
                cz = float(self.centre_z(s0)) + beam_top - beam_h
                box.translate([T[0, 3], T[1, 3], cz])
                meshes += box
                self._supports_truth.append(
                    {"s": float(s0), "kind": "props", "feet": feet, "radius": cfg.prop_radius, "beam_z": cz + beam_h}
                )
            v = np.asarray(meshes.vertices)
            t = np.asarray(meshes.triangles)
            return v, t
        # steel arches: a rib 0.12 m wide along s, standing 0.10 m proud of the nominal section
        m = self._n_profile()
        _, d, h, nd, nh = self._profile(m)
        verts, tris = [], []
        base = 0
        for s0 in stations:
            rows = []
            for ds, inset in ((-0.06, 0.10), (0.06, 0.10), (0.06, -0.05), (-0.06, -0.05)):
                dd = d - inset * nd
                hh = h - inset * nh
                ss = np.full(m, s0 + ds)
                x, y = self._xy_of(ss, dd)
                rows.append(np.column_stack([x, y, self.centre_z(ss) + hh]))
            ring = np.stack(rows)  # (4, m, 3): front-inner, back-inner, back-outer, front-outer
            verts.append(ring.reshape(-1, 3))
            for r0 in range(4):
                r1 = (r0 + 1) % 4
                a0 = base + r0 * m + np.arange(m - 1)
                a1 = base + r1 * m + np.arange(m - 1)
                tris.append(np.column_stack([a0, a1, a0 + 1]))
                tris.append(np.column_stack([a0 + 1, a1, a1 + 1]))
            base += 4 * m
            self._supports_truth.append({"s": float(s0), "kind": "arches", "width": 0.12, "depth": 0.15})
        return np.vstack(verts), np.vstack(tris)

    def _obstacle_mesh(self) -> tuple[np.ndarray, np.ndarray] | None:
        import open3d as o3d

        if not self.config.obstacles:
            return None
        meshes = o3d.geometry.TriangleMesh()
        self._obstacle_frames = []
        for ob in self.config.obstacles:
            (x,), (y,) = self._xy_of(np.array([ob.s]), np.array([ob.offset]))
            yaw = float(self.heading(ob.s)) + ob.yaw
            z0 = float(self.floor_height(x, y, debris=False)) - 0.05
            hgt = ob.height + 0.05
            if ob.kind == "box":
                g = o3d.geometry.TriangleMesh.create_box(ob.length, ob.width, hgt)
                g.translate([-ob.length / 2, -ob.width / 2, 0.0])
            else:
                g = o3d.geometry.TriangleMesh.create_cylinder(ob.length / 2, hgt, resolution=24, split=1)
                g.translate([0.0, 0.0, hgt / 2])
            R = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
            g.rotate(R, center=(0, 0, 0))
            g.translate([x, y, z0])
            meshes += g
            self._obstacle_frames.append((float(x), float(y), z0 + 0.05, yaw))
        return np.asarray(meshes.vertices), np.asarray(meshes.triangles)

    # ---- queries -------------------------------------------------------------------------------
    def raycast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances (N,) along unit ``directions`` to the first hit (inf: none) and unit normals (N, 3)."""
        t, n, _ = self.raycast_full(origins, directions)
        return t, n

    def raycast_full(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`raycast`, plus the surface class of each hit (uint8, 0 = none; see :data:`CLASS_NAMES`)."""
        import open3d as o3d

        o = np.asarray(origins, dtype=np.float32).reshape(-1, 3)
        dirs = np.asarray(directions, dtype=np.float32).reshape(-1, 3)
        norm = np.linalg.norm(dirs, axis=1, keepdims=True)
        if np.any(norm == 0):
            raise SimError("raycast: a direction vector has zero length")
        dirs = dirs / norm
        rays = o3d.core.Tensor(np.ascontiguousarray(np.hstack([np.broadcast_to(o, dirs.shape), dirs])))
        # open3d's thread pool costs ~1 ms per call: small batches (range sensor) run on one thread
        ans = self.scene.cast_rays(rays, nthreads=1 if len(dirs) < 4096 else 0)
        t = ans["t_hit"].numpy().astype(np.float64)
        n = ans["primitive_normals"].numpy().astype(np.float64)
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        cls = self._class_lut[np.clip(gid, 0, len(self._class_lut) - 1)]
        return t, n, cls

    def mesh_legacy(self, *, colored: bool = True):
        """The whole world as one ``open3d.geometry.TriangleMesh`` (vertex colours by surface class)."""
        import open3d as o3d

        palette = {WALL: (0.25, 0.24, 0.22), FLOOR: (0.35, 0.31, 0.26), SUPPORT: (0.85, 0.65, 0.1),
                   OBSTACLE: (0.55, 0.35, 0.18), FACE: (0.1, 0.1, 0.1)}  # fmt: skip
        out = o3d.geometry.TriangleMesh()
        for cls, (v, t) in self._parts.items():
            m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t.astype(np.int32)))
            if colored:
                m.paint_uniform_color(palette[cls])
            out += m
        out.compute_vertex_normals()
        return out

    def collides(self, x: np.ndarray, y: np.ndarray, z_top: float | None = None) -> np.ndarray:
        """Which of the points (x, y) lie inside a wall, a prop or an obstacle (footprint test)."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        s, d = self.project(x, y)
        hit = (np.abs(d) > self.config.width / 2 - 1.5 * self.config.wall_roughness) | (s < 0) | (s > self.length)
        feet = self._prop_feet()
        if len(feet):
            near = np.abs(feet[:, 0][None, :] - x[:, None]) < 1.0
            if near.any():
                dist = np.hypot(feet[:, 0][None, :] - x[:, None], feet[:, 1][None, :] - y[:, None])
                hit |= np.any(near & (dist < self.config.prop_radius), axis=1)
        for ob, (ox, oy, _, yaw) in zip(self.config.obstacles, getattr(self, "_obstacle_frames", []), strict=False):
            dx, dy = x - ox, y - oy
            a = math.cos(yaw) * dx + math.sin(yaw) * dy
            b = -math.sin(yaw) * dx + math.cos(yaw) * dy
            if ob.kind == "box":
                hit |= (np.abs(a) < ob.length / 2) & (np.abs(b) < ob.width / 2)
            else:
                hit |= np.hypot(a, b) < ob.length / 2
        return hit

    def _prop_feet(self) -> np.ndarray:
        feet = getattr(self, "_feet_cache", None)
        if feet is None:
            pts = [f[:2] for sup in getattr(self, "_supports_truth", []) if sup["kind"] == "props" for f in sup["feet"]]
            feet = np.array(pts, dtype=float).reshape(-1, 2)
            self._feet_cache = feet
        return feet

    @property
    def debris(self) -> list[dict]:
        """Each pile: index, centre (x, y, floor z), s, offset, true volume above the floor."""
        out = []
        for p, vol in zip(self.piles, self._volumes, strict=True):
            zc = float(self.floor_height(p.cx, p.cy, debris=False))
            out.append(
                {
                    "index": p.index,
                    "s": p.cfg.s,
                    "offset": p.cfg.offset,
                    "centre": [p.cx, p.cy, zc],
                    "length_m": p.cfg.length,
                    "width_m": p.cfg.width,
                    "height_m": p.cfg.height,
                    "heading_rad": p.heading,
                    "volume_m3": vol,
                    "volume_envelope_m3": p.envelope_volume,
                }
            )
        return out

    @property
    def supports(self) -> list[dict]:
        """Each support row: s, kind and (props) the feet positions."""
        return list(getattr(self, "_supports_truth", []))

    @property
    def obstacles(self) -> list[dict]:
        out = []
        for ob, (x, y, z, yaw) in zip(self.config.obstacles, getattr(self, "_obstacle_frames", []), strict=False):
            if ob.kind == "box":
                vol = ob.length * ob.width * ob.height
            else:
                vol = math.pi * (ob.length / 2) ** 2 * ob.height
            out.append(
                {"s": ob.s, "offset": ob.offset, "kind": ob.kind, "centre": [x, y, z], "yaw_rad": yaw,
                 "length_m": ob.length, "width_m": ob.width, "height_m": ob.height, "volume_m3": vol}
            )  # fmt: skip
        return out

    def cross_section(self, s: float, *, n: int = 2000) -> dict:
        """True cross-section at station ``s``: area (m²) above the floor line, width at mid height, height at d=0.

        The generated (rough) wall/roof curve is sampled at ``n`` points and clipped by the
        nominal floor line (cross slope included, small floor bumps and debris excluded);
        ``clear_area_m2`` also subtracts the debris cut by the station plane.
        """
        D, H = self._ring(np.array([float(s)]), n)
        poly = np.column_stack([D[0], H[0]])
        poly = _clip_above(poly, self._tan_cross)
        area = abs(_shoelace(poly))
        mid = self.config.height / 2
        wd = _crossings(poly, 1, mid)
        ht = _crossings(poly, 0, 0.0)
        dd = np.linspace(-self.config.width / 2, self.config.width / 2, 801)
        x, y = self._xy_of(np.full_like(dd, s), dd)
        deb = float(np.trapezoid(self._debris_xy(x, y), dd)) if self.piles else 0.0
        return {
            "s": float(s),
            "area_m2": area,
            "clear_area_m2": area - deb,
            "width_m": float(wd.max() - wd.min()) if len(wd) >= 2 else float("nan"),
            "height_m": float(ht.max()) if len(ht) else float("nan"),
        }

    def truth(self) -> dict:
        """Everything an evaluation needs, as JSON-serialisable plain data."""
        cfg = self.config
        span = cfg.featureless_span
        stations = np.arange(0.0, cfg.length + 1e-9, cfg.station_spacing)
        secs = []
        for s0 in stations:
            sec = self.cross_section(float(s0))
            T = self.centerline(float(s0))
            sec["centre"] = [float(T[0, 3]), float(T[1, 3]), float(T[2, 3])]
            secs.append(sec)
        nominal = self._nominal_area()
        return {
            "format": "tunnelbot-world-truth/1",
            "units": {"length": "m", "area": "m^2", "volume": "m^3", "angle": "rad"},
            "config": to_mapping(cfg),
            "length_m": cfg.length,
            "nominal_section": {
                "shape": cfg.section,
                "width_m": cfg.width,
                "height_m": cfg.height,
                "area_m2": nominal,
            },
            "featureless_span": None if span is None else {"start_s": span[0], "end_s": span[1]},
            "debris": self.debris,
            "debris_volume_method": "midpoint rule on a 1000x1000 grid over each pile footprint (rel. error < 1e-5)",
            "obstacles": self.obstacles,
            "supports": self.supports,
            "stations": secs,
        }

    def _nominal_area(self) -> float:
        cfg = self.config
        return cfg.width * (cfg.height - cfg.rise) + math.pi * cfg.width / 2 * cfg.rise / 2

    def __repr__(self) -> str:
        c = self.config
        return f"TunnelWorld(length={c.length:g} m, section={c.section}, seed={c.seed}, piles={len(self.piles)})"


# ---- small geometry helpers --------------------------------------------------------------------
def _grid_triangles(rows: int, cols: int) -> np.ndarray:
    """Two triangles per cell of a rows x cols vertex grid (row-major), oriented (row+1) x (col+1)."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (r * cols + c).ravel()
    b = a + cols
    return np.vstack([np.column_stack([a, b, a + 1]), np.column_stack([a + 1, b, b + 1])])


def _shoelace(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _clip_above(poly: np.ndarray, slope: float) -> np.ndarray:
    """Sutherland–Hodgman: keep the part of the closed polygon with h >= slope * d."""
    out = []
    n = len(poly)
    f = poly[:, 1] - slope * poly[:, 0]
    for i in range(n):
        j = (i + 1) % n
        pi, pj, fi, fj = poly[i], poly[j], f[i], f[j]
        if fi >= 0:
            out.append(pi)
        if (fi >= 0) != (fj >= 0):
            t = fi / (fi - fj)
            out.append(pi + t * (pj - pi))
    return np.array(out)


def _crossings(poly: np.ndarray, axis: int, value: float) -> np.ndarray:
    """Coordinates (the other axis) where the closed polygon crosses ``axis == value``."""
    a = poly[:, axis] - value
    b = np.roll(a, -1)
    other = poly[:, 1 - axis]
    other_n = np.roll(other, -1)
    m = (a * b < 0) | (a == 0)
    t = np.where(m, a / np.where(a - b == 0, 1, a - b), 0)
    return (other + t * (other_n - other))[m]


def default_world_config(**overrides: Any) -> WorldConfig:
    """The built-in default world with a few overrides, validated as a YAML file would be."""
    data = {k: to_mapping(v) for k, v in overrides.items()}
    return from_mapping(WorldConfig, data, source="<default world>")


class MeshWorld:
    """Any triangle mesh as a world the sensors can see (a scanned site, a test target such as a flat wall).

    ``meshes`` maps a surface class name (one of :data:`CLASS_NAMES`) to an open3d legacy
    ``TriangleMesh``. It offers the ray-casting part of :class:`TunnelWorld`'s interface;
    :meth:`floor_height` casts a ray down (slower than the tunnel's analytic floor).
    """

    def __init__(self, meshes: dict[str, Any]) -> None:
        import open3d as o3d

        self.scene = o3d.t.geometry.RaycastingScene()
        self.geometry_class: dict[int, int] = {}
        self._parts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for name, mesh in meshes.items():
            if name not in CLASS_NAMES[1:]:
                raise SimError(
                    f"mesh world: unknown surface class {name!r}; expected one of {', '.join(CLASS_NAMES[1:])}"
                )
            v = np.asarray(mesh.vertices, dtype=np.float64)
            t = np.asarray(mesh.triangles, dtype=np.int64)
            if len(t) == 0:
                raise SimError(f"mesh world: the {name!r} mesh has no triangles")
            cls = CLASS_NAMES.index(name)
            gid = self.scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
            self.geometry_class[int(gid)] = cls
            self._parts[cls] = (v, t)
        lut = np.zeros(max(self.geometry_class) + 2, dtype=np.uint8)
        for gid, cls in self.geometry_class.items():
            lut[gid] = cls
        self._class_lut = lut

    raycast = TunnelWorld.raycast
    raycast_full = TunnelWorld.raycast_full
    mesh_legacy = TunnelWorld.mesh_legacy

    def floor_height(self, x: np.ndarray | float, y: np.ndarray | float, *, debris: bool = True) -> np.ndarray:
        """Height of the highest surface below z = 1000 m at x, y (NaN where there is none)."""
        scalar = np.ndim(x) == 0 and np.ndim(y) == 0
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        o = np.column_stack([x, y, np.full_like(x, 1000.0)])
        t, _ = self.raycast(o, np.tile([0.0, 0.0, -1.0], (len(x), 1)))
        z = np.where(np.isfinite(t), 1000.0 - t, np.nan)
        return z[0] if scalar else z
