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
    The surface class per depth pixel (:data:`~.world_raycast.CLASS_NAMES`), as ground truth.

Frames: ``T_base_kinect`` is the depth camera's optical frame in ``base`` (z forward, x
right, y down); ``T_depth_color`` maps color-optical points into the depth frame.

The cameras' geometry (intrinsics, distortion, the shipped calibration) is in
:mod:`.kinect_camera`, the surfaces' texture in :mod:`.kinect_texture`.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import SimError
from .kinect_camera import (
    DEFAULT_COLOR_INTRINSICS,
    DEFAULT_DEPTH_INTRINSICS,
    DEFAULT_T_DEPTH_COLOR,
    Intrinsics,
    check_T,
    default_T_base_kinect,
    ray_table,
    rotate,
)
from .kinect_texture import SurfaceTexture

__all__ = ["KinectNoise", "KinectSim", "Lamp", "SimKinectFrame", "axial_sigma_mm"]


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
            T_base_kinect = default_T_base_kinect()
        self.T_base_kinect = check_T(T_base_kinect, "T_base_kinect")
        self.depth_intrinsics = Intrinsics.coerce(depth_intrinsics or DEFAULT_DEPTH_INTRINSICS, "depth")
        self.color_intrinsics = Intrinsics.coerce(color_intrinsics or DEFAULT_COLOR_INTRINSICS, "color")
        self.T_depth_color = check_T(DEFAULT_T_DEPTH_COLOR if T_depth_color is None else T_depth_color, "T_depth_color")
        self.noise = noise or KinectNoise()
        self.lamp = lamp or Lamp()
        self.render_color = color
        if not 0.05 <= color_scale <= 1.0:
            raise SimError(f"kinect sim: color_scale must be in 0.05..1, got {color_scale}")
        self.color_scale = color_scale
        self._rng = np.random.default_rng([seed, 0x4B1])  # depth and IR
        self._rng_color = np.random.default_rng([seed, 0xC01])  # its own stream: color is shaded in parallel
        #: the surfaces' procedural albedo and IR reflectance (fixed per world and seed)
        self.texture = SurfaceTexture(world, seed)
        self._sequence = 0
        self._lock = threading.Lock()
        self._dx, self._dy, self._dcam, self._dok = ray_table(self.depth_intrinsics)
        ci = self.color_intrinsics.scaled(color_scale)
        self._color_render_intr = ci
        _, _, self._color_dirs, self._color_ok = ray_table(ci)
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
        self._tri = self.texture.corner_tables() if self._scene is not None else None
        self._rays = np.empty((len(self._dcam) + len(self._color_dirs), 6), dtype=np.float32)

    # ---- public -------------------------------------------------------------------------------
    def render(self, T_world_base: np.ndarray, t: float, *, color: bool | None = None) -> SimKinectFrame:
        """One frame seen from body pose ``T_world_base`` at simulation time ``t`` (s)."""
        T_wb = check_T(T_world_base, "T_world_base")
        T_wd = T_wb @ self.T_base_kinect
        want_color = self.render_color if color is None else color
        T_wc = T_wd @ self.T_depth_color if want_color else None
        with self._lock:  # the ray buffer and the RNG are shared state
            d_cam = self._depth_dirs()
            nd = len(d_cam)
            n_rays = nd + (len(self._color_dirs) if want_color else 0)
            rays = self._rays[:n_rays]
            rays[:nd, :3] = T_wd[:3, 3]
            rays[:nd, 3:] = dw_depth = rotate(d_cam, T_wd)  # (contiguous copies for the shading below)
            if T_wc is not None:
                rays[nd:, :3] = T_wc[:3, 3]
                rays[nd:, 3:] = dw_color = rotate(self._color_dirs, T_wc)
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
            rho_ir = self.texture.ir_reflectance(self.texture.albedo(pts, cls, *self._attrs(hits, pts, cls), octaves=1))
        else:  # interpolated from the triangle corners: the IR texture (1 octave) is smooth at mesh scale
            rho_ir = _barycentric(self._tri[1][2], hits)
            big = np.flatnonzero(self._tri[2].take(hits.row) & hit)
            if len(big):  # large triangles: textured at the hit
                p = T_wd[:3, 3].astype(f32) + d_w[big] * t[big, None]
                direct = self.texture.smooth_attrs(p, cls[big])
                albedo = self.texture.albedo(p, cls[big], direct[:, 0], direct[:, 1], octaves=1)
                rho_ir[big] = self.texture.ir_reflectance(albedo)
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
    def _attrs(self, hits: _Hits, pts: np.ndarray, cls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Smooth texture terms (height/debris term, coarse noise) at the hits: interpolated, or direct."""
        if hits.row is None:
            a = self.texture.smooth_attrs(pts, cls)
            return a[:, 0], a[:, 1]
        planes = self._tri[1]
        a, coarse = _barycentric(planes[0], hits), _barycentric(planes[1], hits)
        big = np.flatnonzero(self._tri[2].take(hits.row) & (cls > 0))
        if len(big):  # large triangles: evaluated at the hit
            direct = self.texture.smooth_attrs(pts[big], cls[big])
            a[big], coarse[big] = direct[:, 0], direct[:, 1]
        return a, coarse

    # ---- color --------------------------------------------------------------------------------
    def _render_color(self, T_wb: np.ndarray, T_wc: np.ndarray, d_w: np.ndarray, hits: _Hits) -> np.ndarray:
        import cv2

        ci, L, rng = self._color_render_intr, self.lamp, self._rng_color
        f32 = np.float32
        hit = np.isfinite(hits.t) & self._color_ok
        t = np.where(hit, hits.t, f32(0.0))
        pts = T_wc[:3, 3].astype(f32) + d_w * t[:, None]
        cls = np.where(hit, hits.cls, 0).astype(np.uint8)
        albedo = self.texture.albedo(pts, cls, *self._attrs(hits, pts, cls), octaves=2)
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
