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
    T_depth_color``) at ``color_scale`` of full resolution (default 0.5, i.e. 960x540) and
    upsampled bilinearly to 1920x1080 (``color_scale=1`` renders every pixel). Surfaces carry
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

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import SimError
from .world import CLASS_NAMES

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
        for _ in range(50):
            r2 = x * x + y * y
            rad = 1 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
            dx = 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
            dy = self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
            x = (xd - dx) / rad
            y = (yd - dy) / rad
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
    """Smooth 3D value noise in [0, 1] (trilinear on a periodic random lattice) for procedural texture."""

    def __init__(self, rng: np.random.Generator, n: int = 48) -> None:
        self.n = n
        self.grid = rng.random((n, n, n)).astype(np.float32)

    def __call__(self, p: np.ndarray, freq: float) -> np.ndarray:
        from scipy.ndimage import map_coordinates

        q = (p * freq).T % self.n
        return map_coordinates(self.grid, q, order=1, mode="grid-wrap")

    def fbm(self, p: np.ndarray, base_freq: float, octaves: int = 3) -> np.ndarray:
        total = np.zeros(len(p), dtype=np.float32)
        amp, norm, f = 1.0, 0.0, base_freq
        for k in range(octaves):
            total += amp * self(p + 17.3 * k, f)
            norm += amp
            amp *= 0.5
            f *= 2.7
        return total / norm


class KinectSim:
    """Renders :class:`SimKinectFrame` s of a world from the robot's pose (see the module docstring)."""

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
        color_scale: float = 0.5,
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
        self._rng = np.random.default_rng([seed, 0x4B1])
        self._tex = _ValueNoise(np.random.default_rng([seed, 0x7E7]))
        self._sequence = 0
        x, y, ok = self.depth_intrinsics.pixel_rays()
        self._dx, self._dy, self._dok = x, y, ok
        ci = self.color_intrinsics.scaled(color_scale)
        self._color_render_intr = ci
        cx_, cy_, cok = ci.pixel_rays()
        d = np.column_stack([cx_, cy_, np.ones_like(cx_)])
        self._color_dirs = d / np.linalg.norm(d, axis=1, keepdims=True)
        self._color_ok = cok
        v, u = np.mgrid[0 : ci.height, 0 : ci.width]
        rr = ((u - ci.cx) / ci.width) ** 2 + ((v - ci.cy) / ci.height) ** 2
        self._vignette = (1.0 - self.lamp.vignetting * np.clip(rr / 0.5, 0, 1)).ravel().astype(np.float32)
        self._gamma_lut = np.round((np.arange(4096) / 4095.0) ** (1 / 2.2) * 255.0).astype(np.int16)
        L = self.lamp
        c, s = math.cos(L.pitch_down), math.sin(L.pitch_down)
        self._lamp_pos_b = np.array(L.xyz, dtype=float)
        self._lamp_dir_b = np.array([c, 0.0, -s])

    # ---- public -------------------------------------------------------------------------------
    def render(self, T_world_base: np.ndarray, t: float, *, color: bool | None = None) -> SimKinectFrame:
        """One frame seen from body pose ``T_world_base`` at simulation time ``t`` (s)."""
        T_wb = _check_T(T_world_base, "T_world_base")
        T_wd = T_wb @ self.T_base_kinect
        depth, ir, labels = self._render_depth(T_wd)
        want_color = self.render_color if color is None else color
        img = self._render_color(T_wb, T_wd @ self.T_depth_color) if want_color else None
        self._sequence += 1
        return SimKinectFrame(depth=depth, ir=ir, color=img, time=float(t), sequence=self._sequence, labels=labels,
                              T_world_base=T_wb.copy(), T_world_depth=T_wd)  # fmt: skip

    # ---- depth and IR -------------------------------------------------------------------------
    def _render_depth(self, T_wd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        intr, nz = self.depth_intrinsics, self.noise
        h, w = intr.height, intr.width
        rng = self._rng
        x, y = self._dx, self._dy
        if nz.lateral_px > 0:
            x = x + (nz.lateral_px / intr.fx) * rng.standard_normal(x.shape, dtype=np.float32)
            y = y + (nz.lateral_px / intr.fy) * rng.standard_normal(y.shape, dtype=np.float32)
        d_cam = np.column_stack([x, y, np.ones_like(x)])
        d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
        d_w = d_cam @ T_wd[:3, :3].T
        t, n, cls = self.world.raycast_full(np.broadcast_to(T_wd[:3, 3], d_w.shape), d_w)
        hit = np.isfinite(t) & self._dok
        z = np.where(hit, t * d_cam[:, 2], 0.0)
        cos_i = np.abs(np.einsum("ij,ij->i", n, d_w))
        theta = np.arccos(np.clip(cos_i, 0.0, 1.0))
        pts = T_wd[:3, 3] + d_w * np.where(hit, t, 0.0)[:, None]
        albedo = self._albedo(pts, cls, hit, octaves=1)
        rho_ir = np.clip(0.8 * albedo.mean(axis=1) + 0.04, 0.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            amp = np.where(hit, nz.ir_gain * rho_ir * cos_i / np.maximum(t, 1e-3) ** 2, 0.0)
        if nz.ir_noise > 0:
            amp = amp + rng.standard_normal(amp.shape, dtype=np.float32) * nz.ir_noise * np.sqrt(np.maximum(amp, 0.0))
        ir = np.clip(amp, 0.0, 65535.0).astype(np.float32)
        valid = hit & (z >= nz.min_depth) & (z <= nz.max_depth) & (theta <= nz.max_incidence) & (ir >= nz.min_ir)
        if nz.max_incidence > nz.grazing_start:
            p_drop = np.clip((theta - nz.grazing_start) / (nz.max_incidence - nz.grazing_start), 0.0, 1.0)
            valid &= rng.random(p_drop.shape) >= p_drop
        if nz.axial_scale > 0:
            sigma_m = nz.axial_scale * axial_sigma_mm(z, theta) * 1e-3
            z = z + rng.standard_normal(z.shape, dtype=np.float32) * sigma_m
        z_img = np.where(valid, z, 0.0).reshape(h, w)
        if nz.flying_pixel_prob > 0:
            z_img = self._flying_pixels(z_img, rng)
        labels = np.where(hit, cls, 0).astype(np.uint8).reshape(h, w)
        return (z_img * 1000.0).astype(np.float32), ir.reshape(h, w), labels

    def _flying_pixels(self, z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        nz = self.noise
        best = np.zeros_like(z)
        gap = np.zeros_like(z)
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            nb = np.zeros_like(z)
            ys = slice(max(dy, 0), z.shape[0] + min(dy, 0))
            yd = slice(max(-dy, 0), z.shape[0] + min(-dy, 0))
            xs = slice(max(dx, 0), z.shape[1] + min(dx, 0))
            xd = slice(max(-dx, 0), z.shape[1] + min(-dx, 0))
            nb[yd, xd] = z[ys, xs]
            diff = np.where((nb > 0) & (z > 0), np.abs(nb - z), 0.0)
            take = diff > gap
            gap = np.where(take, diff, gap)
            best = np.where(take, nb, best)
        edge = (gap > nz.edge_threshold * z) & (z > 0)
        fly = edge & (rng.random(z.shape) < nz.flying_pixel_prob)
        frac = rng.uniform(0.2, 0.8, z.shape)
        return np.where(fly, z + frac * (best - z), z)

    # ---- texture ------------------------------------------------------------------------------
    def _albedo(self, pts: np.ndarray, cls: np.ndarray, hit: np.ndarray, octaves: int = 2) -> np.ndarray:
        """Linear RGB albedo (N, 3) of the hit points, by surface class with procedural texture."""
        out = np.zeros((len(pts), 3), dtype=np.float32)
        idx = np.flatnonzero(hit)
        if len(idx) == 0:
            return out
        p = pts[idx].astype(np.float32)
        c = cls[idx]
        fine = self._tex.fbm(p, 6.0, octaves=octaves)
        z_rel, deb = self._surface_height(pts[idx], c)
        vals = np.zeros((len(idx), 3), dtype=np.float32)
        m = (c == _WALL) | (c == _FACE)
        if np.any(m):
            h = z_rel[m]
            coarse = self._tex(p[m] + 101.0, 0.8)
            band = np.sin(2 * math.pi * (h + 0.15 * coarse) / 0.9)
            rock = (h < 0.5) | (h > 2.3) | (band > 0.85)  # floor and roof strata, thin partings in the seam
            coal = np.array([0.045, 0.045, 0.05], dtype=np.float32)
            stone = np.array([0.30, 0.28, 0.25], dtype=np.float32)
            base = np.where(rock[:, None], stone, coal)
            dust = (coarse > 0.62)[:, None]  # stone-dust patches sprayed on the walls
            base = np.where(dust, np.array([0.55, 0.55, 0.52], dtype=np.float32), base)
            vals[m] = base * (0.55 + 0.9 * fine[m])[:, None]
        m = c == _FLOOR
        if np.any(m):
            w = np.clip((deb[m] - 0.01) / 0.04, 0.0, 1.0)[:, None].astype(np.float32)  # debris: broken rock
            dusty = np.array([0.24, 0.21, 0.17], dtype=np.float32) * (0.7 + 0.6 * fine[m])[:, None]
            broken = np.array([0.20, 0.19, 0.18], dtype=np.float32) * (0.2 + 1.6 * fine[m] ** 2)[:, None]
            vals[m] = (1 - w) * dusty + w * broken
        m = c == _SUPPORT
        if np.any(m):
            vals[m] = np.array([0.65, 0.48, 0.06], dtype=np.float32) * (0.75 + 0.5 * fine[m])[:, None]
        m = c == _OBSTACLE
        if np.any(m):
            grain = 0.5 + 0.5 * np.sin(40.0 * (p[m, 0] + p[m, 1]) + 6 * fine[m])
            vals[m] = np.array([0.36, 0.22, 0.10], dtype=np.float32) * (0.7 + 0.4 * grain)[:, None]
        out[idx] = vals
        return out

    def _surface_height(self, pts: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(height above the floor line on walls, debris height on the floor) for texture.

        Worlds without a floor model (e.g. a MeshWorld) give 1 m and 0.
        """
        h, deb = np.ones(len(pts)), np.zeros(len(pts))
        f = getattr(self.world, "height_above_floor_level", None)
        if f is None:
            return h, deb
        m = (c == _WALL) | (c == _FACE)
        if np.any(m):
            h[m] = f(pts[m])[0]
        m = c == _FLOOR
        if np.any(m):
            deb[m] = self.world.debris_height(pts[m, 0], pts[m, 1])
        return h, deb

    # ---- color --------------------------------------------------------------------------------
    def _render_color(self, T_wb: np.ndarray, T_wc: np.ndarray) -> np.ndarray:
        import cv2

        ci, L, rng = self._color_render_intr, self.lamp, self._rng
        d_w = self._color_dirs @ T_wc[:3, :3].T
        t, n, cls = self.world.raycast_full(np.broadcast_to(T_wc[:3, 3], d_w.shape), d_w)
        hit = np.isfinite(t) & self._color_ok
        pts = T_wc[:3, 3] + d_w * np.where(hit, t, 0.0)[:, None]
        albedo = self._albedo(pts, cls, hit)
        lamp_p = (T_wb[:3, :3] @ self._lamp_pos_b + T_wb[:3, 3]).astype(np.float32)
        lamp_d = (T_wb[:3, :3] @ self._lamp_dir_b).astype(np.float32)
        to_l = lamp_p - pts.astype(np.float32)
        dist2 = np.maximum(np.einsum("ij,ij->i", to_l, to_l), np.float32(0.0025))
        inv = 1.0 / np.sqrt(dist2)
        n32 = n.astype(np.float32)
        facing = np.einsum("ij,ij->i", n32, d_w.astype(np.float32)) > 0
        lam = np.einsum("ij,ij->i", n32, to_l) * inv
        lambert = np.clip(np.where(facing, -lam, lam), 0.0, 1.0)  # normals turned to face the viewer
        cos_off = -(to_l @ lamp_d) * inv
        c_in, c_out = math.cos(L.half_angle - L.edge / 2), math.cos(L.half_angle + L.edge / 2)
        spot = np.clip((cos_off - c_out) / (c_in - c_out), 0.0, 1.0)
        spot = spot * spot * (3 - 2 * spot)  # smoothstep edge
        irr = (L.intensity * spot * lambert / dist2 + L.ambient) * self._vignette
        lin = (L.exposure * albedo) * np.where(hit, irr, 0.0).astype(np.float32)[:, None]
        # shot noise (relative, per pixel), gamma by look-up table, read noise in 8 bits
        lin *= 1.0 + 0.03 * rng.standard_normal(len(lin), dtype=np.float32)[:, None]
        q = (np.clip(lin, 0.0, 1.0) * 4095.0).astype(np.int16)
        srgb = self._gamma_lut[q]
        srgb += (L.noise_dn * rng.standard_normal(srgb.shape, dtype=np.float32)).astype(np.int16)
        rgb = np.clip(srgb, 0, 255).astype(np.uint8).reshape(ci.height, ci.width, 3)
        bgr = np.ascontiguousarray(rgb[:, :, ::-1])
        full = self.color_intrinsics
        if (ci.width, ci.height) != (full.width, full.height):
            bgr = cv2.resize(bgr, (full.width, full.height), interpolation=cv2.INTER_LINEAR)
        return bgr

    def __repr__(self) -> str:
        d = self.depth_intrinsics
        return f"KinectSim(depth {d.width}x{d.height}, color_scale={self.color_scale})"


def _check_T(T: Any, name: str) -> np.ndarray:
    a = np.asarray(T, dtype=float)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise SimError(f"kinect sim: {name} must be a finite 4x4 transform, got shape {a.shape}")
    if not np.allclose(a[:3, :3] @ a[:3, :3].T, np.eye(3), atol=1e-4) or not np.allclose(a[3], [0, 0, 0, 1]):
        raise SimError(f"kinect sim: {name} is not a rigid transform (rotation not orthonormal)")
    return a


def _default_T_base_kinect() -> np.ndarray:
    """The shipped config's mount: xyz (0.30, 0, 0.45), rpy (-pi/2, 0, -pi/2) — level, looking ahead."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = [0.30, 0.0, 0.45]
    return T
