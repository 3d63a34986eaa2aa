"""A simulated Kinect v2: depth, IR and color images ray-cast from the tunnel world at the robot's true pose.

Why: the capture, preprocessing and reconstruction code must meet the defects of the real
sensor — noise that grows with range and incidence, flying pixels on depth edges, holes,
lens distortion, a color camera offset from the depth camera, and the harsh lighting of a
mine roadway lit only by the robot's own lamp — with ground truth beside every frame.

Depth (512x424, float32 mm, 0 = invalid)
    Each pixel's ray is the **undistorted** direction of that distorted pixel (Brown–Conrady
    k1 k2 k3 p1 p2 with the depth intrinsics, inverted iteratively), so the image carries
    the lens distortion that undistortion must remove. Per frame:

    * lateral noise: each ray is jittered by ``lateral_px`` pixels (Gaussian, both axes);
    * axial noise (Fankhauser et al. 2015, Kinect v2): σz[mm] = 1.5 − 0.5z + 0.3z² +
      0.1·z^1.5·θ²/(π/2 − θ)², z the depth in m and θ the incidence angle between the ray
      and the surface normal; scaled by ``axial_scale``;
    * invalid (0) where there is no hit, z outside ``[min_depth, max_depth]`` (0.5–4.5 m),
      θ above ``max_incidence``, with a dropout probability that ramps from
      ``grazing_start`` to ``max_incidence``, and where the IR amplitude is below ``min_ir``;
    * flying pixels: a pixel whose 4-neighbour depth differs by more than
      ``edge_threshold``·z becomes, with probability ``flying_pixel_prob``, a mix of the two
      depths (uniform fraction 0.2–0.8), as the phase mixing of a time-of-flight pixel does.

IR (512x424, float32, 0..65535)
    Active illumination from the camera: ``ir_gain``·ρ_ir·cosθ/z² with shot-like noise.

Color (1920x1080x3 uint8, **BGR**)
    Rendered by ray casting from the color camera (``T_world_color = T_world_depth @
    T_depth_color``) at ``color_scale`` of full resolution (default 1/3, i.e. 640x360, cast
    in the same batch as the depth rays) and upsampled bilinearly to 1920x1080
    (``color_scale=1`` renders every pixel). Surfaces carry
    procedural albedo: coal seam with rock strata and stone-dust patches on the walls, dusty
    floor, rock debris, yellow props, wooden obstacles (3D value noise in world coordinates,
    so it stays put as the camera moves). The only light is the robot's lamp: a spot with
    a cone and soft edge, inverse-square falloff and Lambert shading, plus a faint ambient,
    fixed exposure, vignetting, sensor noise, gamma and 8-bit clipping — near walls burn
    out, the far roadway sinks into black. No shadows (the lamp sits beside the lens).

Labels (512x424 uint8)
    The surface class per depth pixel (:data:`~.world.CLASS_NAMES`), as ground truth.

Frames: ``T_base_kinect`` is the depth camera's optical frame in ``base`` (z forward, x
right, y down); ``T_depth_color`` maps color-optical points into the depth frame.
"""

from __future__ import annotations

import functools
import math
import threading
import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import SimError
from .world_raycast import CLASS_NAMES

__all__ = [
    "DEFAULT_COLOR_INTRINSICS",
    "DEFAULT_DEPTH_INTRINSICS",
    "DEFAULT_T_DEPTH_COLOR",
    "Intrinsics",
    "KinectNoise",
    "KinectSim",
    "Lamp",
    "SimKinectFrame",
    "axial_sigma_mm",
]

_WALL, _FLOOR, _SUPPORT, _OBSTACLE, _FACE = (
    CLASS_NAMES.index(n) for n in ("wall", "floor", "support", "obstacle", "face")
)


@dataclass(frozen=True, kw_only=True)
class Intrinsics:
    """Pinhole + Brown–Conrady distortion (OpenCV order k1 k2 p1 p2 k3); pixel centres at integer coordinates."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    @classmethod
    def coerce(cls, obj: Any, where: str) -> Intrinsics:
        """From an Intrinsics, a mapping, or any object with these attributes (e.g. the robot config's)."""
        if isinstance(obj, Intrinsics):
            return obj
        out = {}
        for name in ("width", "height", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"):
            alt = {"width": "w", "height": "h"}.get(name)
            if isinstance(obj, Mapping):
                val = obj.get(name, obj.get(alt) if alt else None)
            else:
                val = getattr(obj, name, getattr(obj, alt, None) if alt else None)
            if val is None:
                if name in ("width", "height", "fx", "fy", "cx", "cy"):
                    raise SimError(f"kinect sim: {where} intrinsics lack {name!r}")
                val = 0.0
            out[name] = int(val) if name in ("width", "height") else float(val)
        return cls(**out)

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> tuple[float, float, float, float, float]:
        return (self.k1, self.k2, self.p1, self.p2, self.k3)

    def scaled(self, s: float) -> Intrinsics:
        """The same camera sampled at ``s`` times the resolution."""
        return Intrinsics(width=round(self.width * s), height=round(self.height * s), fx=self.fx * s, fy=self.fy * s,
                          cx=(self.cx + 0.5) * s - 0.5, cy=(self.cy + 0.5) * s - 0.5, k1=self.k1, k2=self.k2,
                          p1=self.p1, p2=self.p2, k3=self.k3)  # fmt: skip

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised undistorted → normalised distorted coordinates."""
        r2 = x * x + y * y
        rad = 1 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xd = x * rad + 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
        yd = y * rad + self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
        return xd, yd

    def pixel_rays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Undistorted normalised (x, y) of every pixel, row-major (h*w,), and a validity mask.

        Inverts :meth:`distort` by fixed-point iteration (as OpenCV's undistortPoints) and
        keeps pixels whose re-distortion lands within 1e-3 px.
        """
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        xd = ((u - self.cx) / self.fx).ravel()
        yd = ((v - self.cy) / self.fy).ravel()
        x, y = xd.copy(), yd.copy()
        with np.errstate(all="ignore"):
            for _ in range(50):
                r2 = x * x + y * y
                rad = 1 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
                dx = 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
                dy = self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
                xn = (xd - dx) / rad
                yn = (yd - dy) / rad
                step = np.nanmax(np.abs(xn - x) + np.abs(yn - y), initial=0.0)
                x, y = xn, yn
                if step < 1e-13:  # converged everywhere (non-converging pixels are rejected below)
                    break
        xr, yr = self.distort(x, y)
        err = np.hypot((xr - xd) * self.fx, (yr - yd) * self.fy)
        ok = np.isfinite(err) & (err < 1e-3)
        return x, y, ok


#: Depth camera of the shipped robot config (primary source, Table 1).
DEFAULT_DEPTH_INTRINSICS = Intrinsics(width=512, height=424, fx=364.785, fy=365.491, cx=257.812, cy=207.425,
                                      k1=-0.0410451, k2=0.271151, p1=0.0, p2=0.0, k3=-0.0874618)  # fmt: skip
#: Color camera of the shipped robot config (typical Kinect v2 values).
DEFAULT_COLOR_INTRINSICS = Intrinsics(width=1920, height=1080, fx=1081.37, fy=1081.37, cx=959.5, cy=539.5)


def _default_T_depth_color() -> np.ndarray:
    R = np.array([[0.99999980, -0.00035939, -0.00051254],
                  [0.00035967, 0.99999978, 0.00054950],
                  [0.00051235, -0.00054968, 0.99999972]])  # fmt: skip
    U, _, Vt = np.linalg.svd(R)
    T = np.eye(4)
    T[:3, :3] = U @ Vt
    T[:3, 3] = [0.02504, 0.00179, 0.00229]
    return T


#: Color-to-depth extrinsics of the shipped robot config (p_depth = R p_color + t).
DEFAULT_T_DEPTH_COLOR = _default_T_depth_color()


@dataclass(frozen=True, kw_only=True)
class KinectNoise:
    """Depth-sensor defects; every field can be set to 0 (or the scale to 0) to switch it off."""

    axial_scale: float = 1.0  # multiplies the Fankhauser σz
    lateral_px: float = 0.5  # std of the per-pixel ray jitter, pixels
    min_depth: float = 0.5  # m
    max_depth: float = 4.5  # m
    max_incidence: float = math.radians(85.0)  # rad; beyond: invalid
    grazing_start: float = math.radians(75.0)  # rad; dropout ramps from here to max_incidence
    edge_threshold: float = 0.04  # relative depth jump marking a depth edge
    flying_pixel_prob: float = 0.6
    min_ir: float = 12.0  # IR amplitude below which the depth is invalid
    ir_gain: float = 6000.0  # amplitude of an albedo-1 surface at 1 m, head-on
    ir_noise: float = 1.0  # std = ir_noise * sqrt(amplitude)


@dataclass(frozen=True, kw_only=True)
class Lamp:
    """The robot's work lamp (a spot light) in the body frame, looking along its +x axis."""

    xyz: tuple[float, float, float] = (0.35, 0.0, 0.55)
    pitch_down: float = math.radians(10.0)  # tilts the beam toward the floor
    half_angle: float = math.radians(35.0)  # cone half-angle to the soft edge
    edge: float = math.radians(12.0)  # width of the soft edge
    intensity: float = 1.0  # irradiance head-on at 1 m (relative units)
    ambient: float = 0.002
    exposure: float = 12.0  # sensor gain: pixel value (linear, 0..1) = exposure * albedo * irradiance
    noise_dn: float = 2.0  # 8-bit read noise std
    vignetting: float = 0.35  # relative darkening in the corners


def axial_sigma_mm(z_m: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Kinect v2 axial noise σz (mm) at depth z (m) and incidence θ (rad), Fankhauser et al. 2015."""
    z = np.asarray(z_m, dtype=float)
    th = np.clip(np.asarray(theta, dtype=float), 0.0, math.pi / 2 - 1e-3)
    return 1.5 - 0.5 * z + 0.3 * z**2 + 0.1 * z**1.5 * th**2 / (math.pi / 2 - th) ** 2


@dataclass(frozen=True, kw_only=True)
class SimKinectFrame:
    """One rendered frame; ``time`` is the simulation time (s) it was rendered for."""

    depth: np.ndarray  # (424, 512) float32 mm, 0 = invalid
    ir: np.ndarray  # (424, 512) float32
    color: np.ndarray | None  # (1080, 1920, 3) uint8 BGR
    time: float
    sequence: int
    labels: np.ndarray = field(repr=False)  # (424, 512) uint8 surface class
    T_world_base: np.ndarray = field(repr=False)
    T_world_depth: np.ndarray = field(repr=False)


class _ValueNoise:
    """Smooth 3D value noise in [0, 1] (trilinear on a periodic random lattice) for procedural texture.

    Evaluated in float32 by eight gathers from a wrap-padded flat copy of the lattice — the
    values of scipy's ``map_coordinates(order=1, mode="grid-wrap")`` at a fraction of its cost.
    """

    def __init__(self, rng: np.random.Generator, n: int = 64) -> None:
        if n & (n - 1):
            raise ValueError(f"value noise lattice size must be a power of two, got {n}")
        self.n = n
        self.grid = rng.random((n, n, n)).astype(np.float32)
        self._m = n + 1
        self._flat = np.pad(self.grid, ((0, 1), (0, 1), (0, 1)), mode="wrap").ravel()

    def __call__(self, p: np.ndarray, freq: float) -> np.ndarray:
        q = np.asarray(p, dtype=np.float32) * np.float32(freq)
        fl = np.floor(q)
        f = q - fl
        i = fl.astype(np.int32)
        i &= self.n - 1  # periodic lattice: a power of two wraps with a mask (float mod is ~100x slower)
        m, g = self._m, self._flat
        base = (i[:, 0] * m + i[:, 1]) * m + i[:, 2]
        fx, fy, fz = f[:, 0], f[:, 1], np.ascontiguousarray(f[:, 2])

        def edge(off: int) -> np.ndarray:  # lerp along the lattice's third axis
            a = g.take(base + off)
            return a + fz * (g.take(base + (off + 1)) - a)

        c00, c01, c10, c11 = edge(0), edge(m), edge(m * m), edge(m * m + m)
        c0 = c00 + fy * (c01 - c00)
        c1 = c10 + fy * (c11 - c10)
        return c0 + fx * (c1 - c0)

    def fbm(self, p: np.ndarray, base_freq: float, octaves: int = 3) -> np.ndarray:
        p = np.asarray(p, dtype=np.float32)
        total = np.zeros(len(p), dtype=np.float32)
        amp, norm, f = 1.0, 0.0, base_freq
        for k in range(octaves):
            total += np.float32(amp) * self(p + np.float32(17.3 * k), f)
            norm += amp
            amp *= 0.5
            f *= 2.7
        return total / np.float32(norm)


# Albedo palette (linear RGB) and per-class texture contrast: albedo = colour * (a0 + a1 * fine noise).
_COAL, _STONE, _DUST, _DUSTY_FLOOR, _BROKEN_ROCK, _PROP_YELLOW, _WOOD = range(1, 8)
_PALETTE = np.array([[0.0, 0.0, 0.0], [0.045, 0.045, 0.05], [0.30, 0.28, 0.25], [0.55, 0.55, 0.52],
                     [0.24, 0.21, 0.17], [0.20, 0.19, 0.18], [0.65, 0.48, 0.06], [0.36, 0.22, 0.10]],
                    dtype=np.float32)  # fmt: skip
_CLASS_COLOUR = np.zeros(256, dtype=np.intp)
_CLASS_A0 = np.zeros(256, dtype=np.float32)
_CLASS_A1 = np.zeros(256, dtype=np.float32)
for _c, _col, _a0, _a1 in ((_WALL, _COAL, 0.55, 0.9), (_FACE, _COAL, 0.55, 0.9), (_FLOOR, _DUSTY_FLOOR, 0.7, 0.6),
                           (_SUPPORT, _PROP_YELLOW, 0.75, 0.5), (_OBSTACLE, _WOOD, 0.7, 0.0)):  # fmt: skip
    _CLASS_COLOUR[_c], _CLASS_A0[_c], _CLASS_A1[_c] = _col, _a0, _a1

#: Triangles with a longer edge (m) are textured per pixel, not from the corner tables (walls: ~0.12 m, floor ~0.07 m).
_MAX_TABLE_EDGE = 0.3
#: Per (world, texture seed): the smooth texture attributes at every triangle corner (see KinectSim._tri_tables).
_TRI_TABLE_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@functools.lru_cache(maxsize=8)
def _ray_table(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel of ``intr`` (row-major): undistorted normalised x, y, the unit ray (N, 3) and validity; float32.

    The distortion inversion is the expensive part and is constant per intrinsics, so it is
    done once per process and shared by every renderer (arrays are read-only).
    """
    x, y, ok = intr.pixel_rays()
    x = np.where(ok, x, 0.0)
    y = np.where(ok, y, 0.0)
    inv = 1.0 / np.sqrt(x * x + y * y + 1.0)
    d = np.column_stack([x * inv, y * inv, inv]).astype(np.float32)
    out = (x.astype(np.float32), y.astype(np.float32), d, ok)
    for a in out:
        a.setflags(write=False)
    return out


class KinectSim:
    """Renders :class:`SimKinectFrame` s of a world from the robot's pose (see the module docstring).

    Speed: one batched ``cast_rays`` per frame for the depth and the color rays together
    (open3d's thread pool, all cores); per-pixel ray tables computed once per intrinsics;
    float32 throughout; the texture's smooth terms (height above the floor line, debris
    height, coarse noise) and the IR reflectance are evaluated once per mesh vertex and
    interpolated at the hits with the ray caster's barycentric coordinates (large triangles
    are textured per pixel); only the color's fine noise is evaluated per pixel; the color is
    shaded on a second thread while the depth is. Worlds without a ``scene``/mesh parts take
    the slower per-pixel path through ``raycast_full``.
    """

    def __init__(
        self,
        world: Any,
        *,
        T_base_kinect: np.ndarray | None = None,
        depth_intrinsics: Any = None,
        color_intrinsics: Any = None,
        T_depth_color: np.ndarray | None = None,
        seed: int = 0,
        noise: KinectNoise | None = None,
        lamp: Lamp | None = None,
        color: bool = True,
        color_scale: float = 1 / 3,
    ) -> None:
        if not hasattr(world, "raycast_full"):
            raise SimError(f"kinect sim: world {type(world).__name__} cannot be ray-cast (no raycast_full)")
        self.world = world
        if T_base_kinect is None:
            T_base_kinect = _default_T_base_kinect()
        self.T_base_kinect = _check_T(T_base_kinect, "T_base_kinect")
        self.depth_intrinsics = Intrinsics.coerce(depth_intrinsics or DEFAULT_DEPTH_INTRINSICS, "depth")
        self.color_intrinsics = Intrinsics.coerce(color_intrinsics or DEFAULT_COLOR_INTRINSICS, "color")
        self.T_depth_color = _check_T(
            DEFAULT_T_DEPTH_COLOR if T_depth_color is None else T_depth_color, "T_depth_color"
        )
        self.noise = noise or KinectNoise()
        self.lamp = lamp or Lamp()
        self.render_color = color
        if not 0.05 <= color_scale <= 1.0:
            raise SimError(f"kinect sim: color_scale must be in 0.05..1, got {color_scale}")
        self.color_scale = color_scale
        self._seed = seed
        self._rng = np.random.default_rng([seed, 0x4B1])  # depth and IR
        self._rng_color = np.random.default_rng([seed, 0xC01])  # its own stream: color is shaded in parallel
        self._tex = _ValueNoise(np.random.default_rng([seed, 0x7E7]))
        self._sequence = 0
        self._lock = threading.Lock()
        self._dx, self._dy, self._dcam, self._dok = _ray_table(self.depth_intrinsics)
        ci = self.color_intrinsics.scaled(color_scale)
        self._color_render_intr = ci
        _, _, self._color_dirs, self._color_ok = _ray_table(ci)
        v, u = np.mgrid[0 : ci.height, 0 : ci.width]
        rr = ((u - ci.cx) / ci.width) ** 2 + ((v - ci.cy) / ci.height) ** 2
        self._vignette = (1.0 - self.lamp.vignetting * np.clip(rr / 0.5, 0, 1)).ravel().astype(np.float32)
        self._gamma_lut = np.round((np.arange(4096) / 4095.0) ** (1 / 2.2) * 255.0).astype(np.int16)
        self._read_noise_lut = _gaussian_dn_lut(self.lamp.noise_dn)
        L = self.lamp
        c, s = math.cos(L.pitch_down), math.sin(L.pitch_down)
        self._lamp_pos_b = np.array(L.xyz, dtype=float)
        self._lamp_dir_b = np.array([c, 0.0, -s])
        # direct access to the world's RaycastingScene when it has one (TunnelWorld, MeshWorld)
        self._scene = getattr(world, "scene", None)
        gclass = getattr(world, "geometry_class", None)
        if self._scene is None or not hasattr(self._scene, "cast_rays") or not gclass:
            self._scene = None
        else:
            lut = np.zeros(max(gclass) + 2, dtype=np.uint8)
            for gid, cls in gclass.items():
                lut[gid] = cls
            self._class_lut = lut  # the invalid id (2**32-1) is clipped to the last slot (0)
        self._tri = self._tri_tables() if self._scene is not None else None
        self._rays = np.empty((len(self._dcam) + len(self._color_dirs), 6), dtype=np.float32)

    # ---- public -------------------------------------------------------------------------------
    def render(self, T_world_base: np.ndarray, t: float, *, color: bool | None = None) -> SimKinectFrame:
        """One frame seen from body pose ``T_world_base`` at simulation time ``t`` (s)."""
        T_wb = _check_T(T_world_base, "T_world_base")
        T_wd = T_wb @ self.T_base_kinect
        want_color = self.render_color if color is None else color
        T_wc = T_wd @ self.T_depth_color if want_color else None
        with self._lock:  # the ray buffer and the RNG are shared state
            d_cam = self._depth_dirs()
            nd = len(d_cam)
            n_rays = nd + (len(self._color_dirs) if want_color else 0)
            rays = self._rays[:n_rays]
            rays[:nd, :3] = T_wd[:3, 3]
            rays[:nd, 3:] = dw_depth = _rotate(d_cam, T_wd)  # (contiguous copies for the shading below)
            if T_wc is not None:
                rays[nd:, :3] = T_wc[:3, 3]
                rays[nd:, 3:] = dw_color = _rotate(self._color_dirs, T_wc)
            hits = self._cast(rays)
            img = None
            if T_wc is not None:  # shade color on a second core meanwhile (numpy releases the GIL)
                box: dict[str, Any] = {}

                def shade_color() -> None:
                    try:
                        box["img"] = self._render_color(T_wb, T_wc, dw_color, hits.part(nd, n_rays))
                    except BaseException as e:  # re-raised in the caller's thread
                        box["err"] = e

                worker = threading.Thread(target=shade_color, name="kinect-sim-color", daemon=True)
                worker.start()
            try:
                depth, ir, labels = self._render_depth(T_wd, d_cam, dw_depth, hits.part(0, nd))
            finally:
                if T_wc is not None:
                    worker.join()
            if T_wc is not None:
                if "err" in box:
                    raise box["err"]
                img = box["img"]
            self._sequence += 1
            seq = self._sequence
        return SimKinectFrame(depth=depth, ir=ir, color=img, time=float(t), sequence=seq, labels=labels,
                              T_world_base=T_wb.copy(), T_world_depth=T_wd)  # fmt: skip

    # ---- ray casting --------------------------------------------------------------------------
    def _depth_dirs(self) -> np.ndarray:
        """Unit depth rays in the camera frame (N, 3) float32, jittered by the lateral noise."""
        nz, intr = self.noise, self.depth_intrinsics
        if nz.lateral_px <= 0:
            return self._dcam
        n = len(self._dx)
        rng = self._rng
        x = self._dx + np.float32(nz.lateral_px / intr.fx) * rng.standard_normal(n, dtype=np.float32)
        y = self._dy + np.float32(nz.lateral_px / intr.fy) * rng.standard_normal(n, dtype=np.float32)
        inv = 1.0 / np.sqrt(x * x + y * y + np.float32(1.0))
        d = np.empty((n, 3), dtype=np.float32)
        np.multiply(x, inv, out=d[:, 0])
        np.multiply(y, inv, out=d[:, 1])
        d[:, 2] = inv
        return d

    def _cast(self, rays: np.ndarray) -> _Hits:
        """First hits of unit rays (N, 6) float32: one ``cast_rays`` on the world's scene, or its raycast_full."""
        if self._scene is None:
            t, n, cls = self.world.raycast_full(rays[:, :3], rays[:, 3:])
            return _Hits(t.astype(np.float32), n.astype(np.float32), np.asarray(cls, dtype=np.uint8), None, None, None)
        import open3d as o3d

        ans = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=1 if len(rays) < 4096 else 0)
        gid = ans["geometry_ids"].numpy()
        cls = self._class_lut[np.minimum(gid, len(self._class_lut) - 1)]
        row = u = v = None
        if self._tri is not None:
            offs = self._tri[0]
            hit = cls > 0
            row = np.where(hit, offs[np.minimum(gid, len(offs) - 1)] + ans["primitive_ids"].numpy(), 0)
            uv = ans["primitive_uvs"].numpy()
            u, v = np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])
        return _Hits(ans["t_hit"].numpy(), ans["primitive_normals"].numpy(), cls, row, u, v)

    # ---- depth and IR -------------------------------------------------------------------------
    def _render_depth(
        self, T_wd: np.ndarray, d_cam: np.ndarray, d_w: np.ndarray, hits: _Hits
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        intr, nz = self.depth_intrinsics, self.noise
        h, w = intr.height, intr.width
        rng = self._rng
        f32 = np.float32
        hit = np.isfinite(hits.t) & self._dok
        t = np.where(hit, hits.t, f32(0.0))
        z = t * d_cam[:, 2]
        cos_i = np.abs(np.einsum("ij,ij->i", hits.n, d_w))
        np.minimum(cos_i, f32(1.0), out=cos_i)
        theta = np.arccos(cos_i)
        cls = np.where(hit, hits.cls, 0).astype(np.uint8)
        if hits.row is None:
            pts = T_wd[:3, 3].astype(f32) + d_w * t[:, None]
            rho_ir = self._ir_reflectance(self._albedo(pts, cls, *self._attrs(hits, pts, cls), octaves=1))
        else:  # interpolated from the triangle corners: the IR texture (1 octave) is smooth at mesh scale
            rho_ir = _barycentric(self._tri[1][2], hits)
            big = np.flatnonzero(self._tri[2].take(hits.row) & hit)
            if len(big):  # large triangles: textured at the hit
                p = T_wd[:3, 3].astype(f32) + d_w[big] * t[big, None]
                direct = self._smooth_attrs(p, cls[big])
                rho_ir[big] = self._ir_reflectance(self._albedo(p, cls[big], direct[:, 0], direct[:, 1], octaves=1))
        amp = np.where(hit, f32(nz.ir_gain) * rho_ir * cos_i / np.maximum(t, f32(1e-3)) ** 2, f32(0.0))
        if nz.ir_noise > 0:
            amp += rng.standard_normal(amp.shape, dtype=f32) * f32(nz.ir_noise) * np.sqrt(amp)
        ir = np.clip(amp, 0.0, 65535.0)
        valid = hit & (z >= nz.min_depth) & (z <= nz.max_depth) & (theta <= nz.max_incidence) & (ir >= nz.min_ir)
        if nz.max_incidence > nz.grazing_start:
            g = np.flatnonzero(valid & (theta > nz.grazing_start))
            p_drop = (theta[g] - f32(nz.grazing_start)) / f32(nz.max_incidence - nz.grazing_start)
            valid[g[rng.random(len(g), dtype=f32) < p_drop]] = False
        if nz.axial_scale > 0:
            th = np.minimum(theta, f32(math.pi / 2 - 1e-3))
            r = th / (f32(math.pi / 2) - th)
            sigma_mm = f32(1.5) + z * (f32(-0.5) + f32(0.3) * z) + f32(0.1) * z * np.sqrt(z) * r * r
            z = z + rng.standard_normal(z.shape, dtype=f32) * (f32(nz.axial_scale * 1e-3) * sigma_mm)
        z_img = np.where(valid, z, f32(0.0)).reshape(h, w)
        if nz.flying_pixel_prob > 0:
            z_img = self._flying_pixels(z_img, rng)
        return z_img * f32(1000.0), ir.reshape(h, w), cls.reshape(h, w)

    def _flying_pixels(self, z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Mix depth-edge pixels with the neighbour across the edge (the largest jump to a valid 4-neighbour)."""
        nz = self.noise
        f32 = np.float32
        h, w = z.shape
        zp = np.pad(z, 1)  # zero (invalid) outside the image
        offsets = ((0, 1), (0, -1), (1, 0), (-1, 0))
        gap = np.zeros_like(z)
        for dy, dx in offsets:
            nb = zp[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            np.maximum(gap, np.where(nb > 0, np.abs(nb - z), f32(0.0)), out=gap)
        e = np.flatnonzero((gap > f32(nz.edge_threshold) * z) & (z > 0))
        fly = e[rng.random(len(e), dtype=f32) < nz.flying_pixel_prob]
        out = z.copy().ravel()
        if len(fly):  # the neighbour with that jump (the first in ``offsets`` on ties)
            r, c = np.divmod(fly, w)
            nbv = np.stack([zp[r + 1 + dy, c + 1 + dx] for dy, dx in offsets])
            jump = np.where(nbv > 0, np.abs(nbv - out[fly]), f32(0.0))
            best = np.take_along_axis(nbv, jump.argmax(axis=0)[None], axis=0)[0]
            frac = rng.uniform(0.2, 0.8, len(fly)).astype(f32)
            out[fly] += frac * (best - out[fly])
        return out.reshape(z.shape)

    # ---- texture ------------------------------------------------------------------------------
    def _smooth_attrs(self, pts: np.ndarray, cls: np.ndarray) -> np.ndarray:
        """(N, 2) float32 texture terms that vary slowly over a triangle.

        Column 0: height above the nominal floor line on walls/faces (1 m in worlds without a
        floor model, e.g. a MeshWorld), debris height on the floor; column 1: the coarse
        noise on walls/faces (strata waviness, stone-dust patches).
        """
        out = np.zeros((len(pts), 2), dtype=np.float32)
        wall = np.flatnonzero((cls == _WALL) | (cls == _FACE))
        floor = np.flatnonzero(cls == _FLOOR)
        f = getattr(self.world, "height_above_floor_level", None)
        if f is None:
            out[wall, 0] = 1.0
        else:
            if len(wall):
                out[wall, 0] = f(pts[wall])[0]
            if len(floor):
                out[floor, 0] = self.world.debris_height(pts[floor, 0], pts[floor, 1])
        if len(wall):
            out[wall, 1] = self._tex(pts[wall] + 101.0, 0.8)
        return out

    def _tri_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Per-triangle-corner texture tables, or None.

        Returns (row offset per geometry id, (3, 3, T) float32 planes): for the quantities
        [height / debris term, coarse noise, IR reflectance] the value at corner 0 and its
        steps to corners 1 and 2, each a contiguous column, so that a hit's value is
        ``p[0][row] + u * p[1][row] + v * p[2][row]``, and per triangle whether it is too large
        for that (an edge over :data:`_MAX_TABLE_EDGE`: end faces, long beams, obstacles; their
        hits are textured per pixel). Built once per world and texture seed
        from the world's mesh parts; None when the world does not expose them (then everything
        is evaluated per pixel, more slowly).
        """
        parts = getattr(self.world, "_parts", None)
        gclass = getattr(self.world, "geometry_class", None)
        if not isinstance(parts, Mapping) or not gclass or any(c not in parts for c in gclass.values()):
            return None
        try:
            per_world = _TRI_TABLE_CACHE.setdefault(self.world, {})
        except TypeError:  # not weak-referenceable: no cache
            per_world = {}
        if self._seed in per_world:
            return per_world[self._seed]
        offs = np.zeros(max(gclass) + 2, dtype=np.int64)
        corner_vals, big, off = [], [], 0
        for gid in sorted(gclass):
            cls = gclass[gid]
            v, tri = parts[cls]
            v = np.asarray(v, dtype=np.float32)
            c = np.full(len(v), cls, dtype=np.uint8)
            attrs = self._smooth_attrs(v, c)
            rho = self._ir_reflectance(self._albedo(v, c, attrs[:, 0], attrs[:, 1], octaves=1))
            per_vertex = np.stack([attrs[:, 0], attrs[:, 1], rho])  # (3, V)
            tri = np.asarray(tri, dtype=np.intp)
            corner_vals.append(per_vertex[:, tri])  # (3, T_g, 3)
            e = np.linalg.norm(v[tri] - v[np.roll(tri, 1, axis=1)], axis=2).max(axis=1)
            big.append(e > _MAX_TABLE_EDGE)
            offs[gid] = off
            off += len(tri)
        cv = np.concatenate(corner_vals, axis=1)
        c0 = cv[:, :, 0]
        planes = np.ascontiguousarray(np.stack([c0, cv[:, :, 1] - c0, cv[:, :, 2] - c0], axis=1), dtype=np.float32)
        out = (offs, planes, np.concatenate(big))
        per_world[self._seed] = out
        return out

    def _attrs(self, hits: _Hits, pts: np.ndarray, cls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Smooth texture terms (height/debris term, coarse noise) at the hits: interpolated, or direct."""
        if hits.row is None:
            a = self._smooth_attrs(pts, cls)
            return a[:, 0], a[:, 1]
        planes = self._tri[1]
        a, coarse = _barycentric(planes[0], hits), _barycentric(planes[1], hits)
        big = np.flatnonzero(self._tri[2].take(hits.row) & (cls > 0))
        if len(big):  # large triangles: evaluated at the hit
            direct = self._smooth_attrs(pts[big], cls[big])
            a[big], coarse[big] = direct[:, 0], direct[:, 1]
        return a, coarse

    @staticmethod
    def _ir_reflectance(albedo: np.ndarray) -> np.ndarray:
        """Near-infrared reflectance (N,) from the visible albedo (N, 3): dark coal stays dark, with a floor."""
        return np.clip(np.float32(0.8 / 3) * albedo.sum(axis=1) + np.float32(0.04), 0.0, 1.0)

    def _albedo(
        self, pts: np.ndarray, cls: np.ndarray, a: np.ndarray, coarse: np.ndarray, octaves: int = 2
    ) -> np.ndarray:
        """Linear RGB albedo (N, 3) float32 of the hit points by surface class with procedural texture (0: no hit).

        Walls: coal seam with rock strata (floor/roof rock and thin partings) and stone-dust
        patches; floor: dusty, broken rock on the debris piles; props: yellow; obstacles: wood grain.
        """
        f32 = np.float32
        fine = self._tex.fbm(pts, 6.0, octaves=octaves)
        wall = (cls == _WALL) | (cls == _FACE)
        band = np.sin(f32(2 * math.pi / 0.9) * (a + f32(0.15) * coarse))
        rock = (a < 0.5) | (a > 2.3) | (band > 0.85)
        colour = np.where(wall & (coarse > 0.62), _DUST, np.where(wall & rock, _STONE, _CLASS_COLOUR[cls]))
        out = _PALETTE[colour] * (_CLASS_A0[cls] + _CLASS_A1[cls] * fine)[:, None]
        fl = np.flatnonzero(cls == _FLOOR)
        if len(fl):  # debris: broken rock where the pile rises above ~1 cm
            wgt = np.clip((a[fl] - f32(0.01)) / f32(0.04), 0.0, 1.0)[:, None]
            broken = _PALETTE[_BROKEN_ROCK] * (f32(0.2) + f32(1.6) * fine[fl] ** 2)[:, None]
            out[fl] += wgt * (broken - out[fl])
        ob = np.flatnonzero(cls == _OBSTACLE)
        if len(ob):
            grain = 0.5 + 0.5 * np.sin(40.0 * (pts[ob, 0] + pts[ob, 1]) + 6 * fine[ob])
            out[ob] = _PALETTE[_WOOD] * (0.7 + 0.4 * grain).astype(f32)[:, None]
        return out

    # ---- color --------------------------------------------------------------------------------
    def _render_color(self, T_wb: np.ndarray, T_wc: np.ndarray, d_w: np.ndarray, hits: _Hits) -> np.ndarray:
        import cv2

        ci, L, rng = self._color_render_intr, self.lamp, self._rng_color
        f32 = np.float32
        hit = np.isfinite(hits.t) & self._color_ok
        t = np.where(hit, hits.t, f32(0.0))
        pts = T_wc[:3, 3].astype(f32) + d_w * t[:, None]
        cls = np.where(hit, hits.cls, 0).astype(np.uint8)
        albedo = self._albedo(pts, cls, *self._attrs(hits, pts, cls), octaves=2)
        lamp_p = (T_wb[:3, :3] @ self._lamp_pos_b + T_wb[:3, 3]).astype(f32)
        lamp_d = (T_wb[:3, :3] @ self._lamp_dir_b).astype(f32)
        to_l = lamp_p - pts
        dist2 = np.maximum(np.einsum("ij,ij->i", to_l, to_l), f32(0.0025))
        inv = 1.0 / np.sqrt(dist2)
        n = hits.n
        facing = np.einsum("ij,ij->i", n, d_w) > 0
        lam = np.einsum("ij,ij->i", n, to_l) * inv
        lambert = np.clip(np.where(facing, -lam, lam), 0.0, 1.0)  # normals turned to face the viewer
        cos_off = -np.einsum("ij,j->i", to_l, lamp_d) * inv
        c_in, c_out = math.cos(L.half_angle - L.edge / 2), math.cos(L.half_angle + L.edge / 2)
        spot = np.clip((cos_off - f32(c_out)) * f32(1.0 / (c_in - c_out)), 0.0, 1.0)
        spot = spot * spot * (3 - 2 * spot)  # smoothstep edge
        irr = (f32(L.intensity) * spot * lambert / dist2 + f32(L.ambient)) * self._vignette
        # exposure, shot noise (relative, per pixel), gamma by look-up table, read noise in 8 bits
        gain = np.where(hit, f32(L.exposure) * irr * (1 + f32(0.03) * rng.standard_normal(len(irr), dtype=f32)), 0)
        lin = albedo[:, ::-1] * gain[:, None]  # BGR
        q = (np.clip(lin, 0.0, 1.0) * f32(4095.0)).astype(np.int16)
        srgb = self._gamma_lut[q]
        srgb += self._read_noise_lut.take(rng.integers(0, 1 << 16, srgb.shape, dtype=np.uint16))
        bgr = np.clip(srgb, 0, 255).astype(np.uint8).reshape(ci.height, ci.width, 3)
        full = self.color_intrinsics
        if (ci.width, ci.height) != (full.width, full.height):
            bgr = cv2.resize(bgr, (full.width, full.height), interpolation=cv2.INTER_LINEAR)
        return bgr

    def __repr__(self) -> str:
        d = self.depth_intrinsics
        return f"KinectSim(depth {d.width}x{d.height}, color_scale={self.color_scale:.3g})"


@dataclass(frozen=True)
class _Hits:
    """One ray cast's answers (float32); ``row``/``uv`` index the triangle-corner table when there is one."""

    t: np.ndarray
    n: np.ndarray
    cls: np.ndarray
    row: np.ndarray | None
    u: np.ndarray | None
    v: np.ndarray | None

    def part(self, a: int, b: int) -> _Hits:
        def sl(x: np.ndarray | None) -> np.ndarray | None:
            return None if x is None else x[a:b]

        return _Hits(t=self.t[a:b], n=self.n[a:b], cls=self.cls[a:b], row=sl(self.row), u=sl(self.u), v=sl(self.v))


def _barycentric(plane: np.ndarray, hits: _Hits) -> np.ndarray:
    """A quantity at the hits from its (3, T) plane form; Embree's (u, v) weight corners 1 and 2."""
    r = hits.row
    return plane[0].take(r) + hits.u * plane[1].take(r) + hits.v * plane[2].take(r)


def _gaussian_dn_lut(sigma_dn: float) -> np.ndarray:
    """Read noise in whole DN (truncated toward 0) at the 65536 quantiles of N(0, sigma_dn²).

    Indexed by uniform 16-bit integers it samples the same integer distribution as
    ``int(sigma * standard_normal())`` (tails to ±4.3σ) at a quarter of the cost.
    """
    from scipy.special import ndtri

    return np.trunc(sigma_dn * ndtri((np.arange(1 << 16) + 0.5) / (1 << 16))).astype(np.int16)


def _rotate(d: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Directions (N, 3) float32 rotated by T's rotation.

    Not ``d @ R.T``: a transposed 3x3 sends numpy to multithreaded BLAS, which on a loaded
    2-core machine costs ~50x more than this single pass.
    """
    import cv2

    return cv2.transform(np.ascontiguousarray(d).reshape(-1, 1, 3), T[:3, :3].astype(np.float32)).reshape(-1, 3)


def _check_T(T: Any, name: str) -> np.ndarray:
    a = np.asarray(T, dtype=float)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise SimError(f"kinect sim: {name} must be a finite 4x4 transform, got shape {a.shape}")
    if not np.allclose(a[:3, :3] @ a[:3, :3].T, np.eye(3), atol=1e-4) or not np.allclose(a[3], [0, 0, 0, 1]):
        raise SimError(f"kinect sim: {name} is not a rigid transform (rotation not orthonormal)")
    return a


def _default_T_base_kinect() -> np.ndarray:
    """A level mount looking ahead: xyz (0.30, 0, 0.45), rpy (-pi/2, 0, -pi/2). The shipped config
    pitches it up 12° (roll -1.3614); :class:`~.simulation.Simulation` passes that mount in."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = [0.30, 0.0, 0.45]
    return T
