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

Where the parts live: the parameters and their checks in :mod:`.world_config`, the
centreline in :mod:`.world_path`, the section profile in :mod:`.world_section`, the random
relief and the debris piles in :mod:`.world_relief`, supports and obstacles in
:mod:`.world_props`, meshes and ray casts in :mod:`.world_raycast`; this module assembles them.
"""

from __future__ import annotations

import math

import numpy as np

from ..typed_yaml import to_mapping
from .errors import SimError
from .world_config import FEATURELESS_FADE, WorldConfig
from .world_path import Centreline
from .world_props import inside_obstacles, obstacle_mesh, obstacle_truth, support_mesh
from .world_raycast import FACE, FLOOR, OBSTACLE, SUPPORT, WALL, RaycastWorld
from .world_relief import FourierField, Pile, piles_height
from .world_section import clip_above, crossings, grid_triangles, profile_samples, section_profile, shoelace

__all__ = ["TunnelWorld"]


class TunnelWorld(RaycastWorld):
    """The roadway as geometry (open3d mesh + RaycastingScene) and as analytic functions.

    Build it from a :class:`~.world_config.WorldConfig`. ``scene`` answers ray casts for the
    range sensor and the Kinect; :meth:`floor_height` is analytic for the vehicle physics;
    :meth:`truth` gives the numbers an evaluation compares against.
    """

    def __init__(self, config: WorldConfig) -> None:
        self.config = cfg = config
        rng = np.random.default_rng(cfg.seed)
        self._wall_modes = FourierField.make(rng, 48, 0.25, 2.5)
        self._floor_modes = FourierField.make(rng, 16, 0.3, 2.0)
        self._und_phase = rng.uniform(0, 2 * math.pi, 2)
        self._tan_slope = math.tan(cfg.slope)
        self._tan_cross = math.tan(cfg.cross_slope)
        #: the centreline: path coordinates (s, d) ↔ world x, y
        self.path = Centreline.of(cfg)
        self.piles: list[Pile] = []
        for i, pc in enumerate(cfg.debris):
            (cx, cy), hd = self.path.xy_of(np.array([pc.s]), np.array([pc.offset])), self.heading(np.array([pc.s]))[0]
            self.piles.append(Pile.make(i, pc, seed=cfg.seed, cx=float(cx[0]), cy=float(cy[0]), heading=float(hd)))
        self._volumes = [p.integrated_volume() for p in self.piles]

        parts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        parts[WALL] = self._shell_mesh()
        parts[FLOOR] = self._floor_mesh()
        parts[FACE] = self._end_faces()
        sup, self._supports_truth = support_mesh(self)
        if sup is not None:
            parts[SUPPORT] = sup
        obs, self._obstacle_frames = obstacle_mesh(self)
        if obs is not None:
            parts[OBSTACLE] = obs
        self._feet_cache: np.ndarray | None = None
        super().__init__(parts)

    # ---- centreline -------------------------------------------------------------------------
    @property
    def length(self) -> float:
        return self.config.length

    def heading(self, s: np.ndarray | float) -> np.ndarray:
        """Heading (rad, from +x, CCW) of the centreline at arc length ``s``."""
        return self.path.heading(s)

    def project(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World x, y → (s, d) path coordinates (closest centreline piece; analytic)."""
        return self.path.project(x, y)

    def _mask(self, s: np.ndarray) -> np.ndarray:
        """1 outside the featureless span, 0 inside, linear fades of FEATURELESS_FADE at its ends."""
        s = np.asarray(s, dtype=float)
        span = self.config.featureless_span
        if span is None:
            return np.ones_like(s)
        a, b = span
        inside = np.clip(np.minimum(s - a, b - s) / FEATURELESS_FADE, 0.0, 1.0)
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
        x, y = self.path.centre_xy(np.array([s]))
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
        x, y = self.path.centre_xy(s)
        return np.column_stack([x, y, self.floor_height(x, y)])

    # ---- floor ---------------------------------------------------------------------------------
    def _floor_base_sd(self, s: np.ndarray, d: np.ndarray) -> np.ndarray:
        bumps = self.config.floor_roughness * self._floor_modes(s, d) * self._mask(s)
        return self.centre_z(s) + d * self._tan_cross + bumps

    def floor_height(self, x: np.ndarray | float, y: np.ndarray | float, *, debris: bool = True) -> np.ndarray:
        """Floor height z (m) at world x, y, debris piles included unless ``debris=False``. Analytic."""
        scalar = np.ndim(x) == 0 and np.ndim(y) == 0
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        s, d = self.project(x, y)
        z = self._floor_base_sd(s, d)
        if debris and self.piles:
            z = z + piles_height(self.piles, x, y)
        return z[0] if scalar else z

    def height_above_floor_level(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cheap, for texturing: (height above the nominal floor line without bumps, debris height) at points (N, 3)."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        s, d = self.project(p[:, 0], p[:, 1])
        h = p[:, 2] - self.centre_z(s) - d * self._tan_cross
        deb = piles_height(self.piles, p[:, 0], p[:, 1]) if self.piles else np.zeros(len(p))
        return h, deb

    def debris_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height (m) of the debris piles above the floor at world x, y (0 off the piles)."""
        return piles_height(self.piles, np.asarray(x, dtype=float), np.asarray(y, dtype=float))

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

    # ---- walls, floor and end faces ---------------------------------------------------------
    def _ring(self, s: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Displaced section at stations s: (d, h) arrays of shape (len(s), n)."""
        u, d, h, nd, nh = section_profile(self.config, n)
        S = s[:, None]
        rough = self.config.wall_roughness * self._wall_modes(np.broadcast_to(S, (len(s), n)), u[None, :])
        rough = rough * self._mask(s)[:, None]
        return d[None, :] + rough * nd[None, :], h[None, :] + rough * nh[None, :]

    def _ring_points(self, s: np.ndarray, n: int) -> np.ndarray:
        D, H = self._ring(s, n)
        S = np.broadcast_to(s[:, None], D.shape)
        x, y = self.path.xy_of(S.ravel(), D.ravel())
        z = self.centre_z(S.ravel()) + H.ravel()
        return np.column_stack([x, y, z]).reshape(len(s), n, 3)

    def _shell_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        s = np.linspace(0.0, cfg.length, max(2, (math.ceil(cfg.length / cfg.wall_resolution)) + 1))
        m = profile_samples(self.config)
        pts = self._ring_points(s, m)
        return pts.reshape(-1, 3), grid_triangles(len(s), m)

    def _floor_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        res = cfg.floor_resolution
        s = np.linspace(0.0, cfg.length, max(2, (math.ceil(cfg.length / res)) + 1))
        half = cfg.width / 2 + 0.2
        d = np.linspace(-half, half, max(2, (math.ceil(2 * half / res)) + 1))
        S, D = np.meshgrid(s, d, indexing="ij")
        x, y = self.path.xy_of(S.ravel(), D.ravel())
        z = self._floor_base_sd(S.ravel(), D.ravel())
        if self.piles:
            z = z + piles_height(self.piles, x, y)
        return np.column_stack([x, y, z]), grid_triangles(len(s), len(d))

    def _end_faces(self) -> tuple[np.ndarray, np.ndarray]:
        m = profile_samples(self.config)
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

    # ---- queries -------------------------------------------------------------------------------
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
        hit |= inside_obstacles(self.config.obstacles, self._obstacle_frames, x, y)
        return hit

    def _prop_feet(self) -> np.ndarray:
        feet = self._feet_cache
        if feet is None:
            pts = [f[:2] for sup in self._supports_truth if sup["kind"] == "props" for f in sup["feet"]]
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
        return list(self._supports_truth)

    @property
    def obstacles(self) -> list[dict]:
        """Each obstacle: s, offset, kind, centre (x, y, floor z), yaw, size and volume."""
        return obstacle_truth(self.config.obstacles, self._obstacle_frames)

    def cross_section(self, s: float, *, n: int = 2000) -> dict:
        """True cross-section at station ``s``: area (m²) above the floor line, width at mid height, height at d=0.

        The generated (rough) wall/roof curve is sampled at ``n`` points and clipped by the
        nominal floor line (cross slope included, small floor bumps and debris excluded);
        ``clear_area_m2`` also subtracts the debris cut by the station plane.
        """
        D, H = self._ring(np.array([float(s)]), n)
        poly = np.column_stack([D[0], H[0]])
        poly = clip_above(poly, self._tan_cross)
        area = abs(shoelace(poly))
        mid = self.config.height / 2
        wd = crossings(poly, 1, mid)
        ht = crossings(poly, 0, 0.0)
        dd = np.linspace(-self.config.width / 2, self.config.width / 2, 801)
        x, y = self.path.xy_of(np.full_like(dd, s), dd)
        deb = float(np.trapezoid(piles_height(self.piles, x, y), dd)) if self.piles else 0.0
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
