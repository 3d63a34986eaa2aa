"""Kinect v2 depth undistortion and depth-to-color registration, as libfreenect2 does it.

libfreenect2's ``Registration`` (``registration.cpp``) does three things this module
reproduces in numpy, so they run on any recorded frame, not only on a live device:

1. **Undistortion** of the depth image: for every pixel of an ideal pinhole image with the
   IR camera's fx, fy, cx, cy, the Brown-Conrady model (k1 k2 k3 radial, p1 p2
   tangential) gives the position in the raw image; the nearest raw pixel's depth is
   taken (nearest neighbour: depth must not be blended across edges).
2. **Depth-to-color mapping** of every undistorted pixel with depth z to a color pixel.
   Two models: the *factory* model libfreenect2 uses with the device's
   ``ColorCameraParams`` (a cubic polynomial at the reference depth ``shift_d`` plus the
   ``shift_m / z`` baseline term, for the raw mirrored images), and the *rigid* model
   (pinhole + distortion for both cameras and ``T_depth_color``, as iai_kinect2 and our
   robot config describe the pair).
3. **Occlusion filter**: each depth point writes its z into a window of ±2 columns and
   ±1 row around its color pixel (a z-buffer at color resolution, libfreenect2's
   "bigdepth"); a point whose z is more than 1% behind the nearest z in its window is
   hidden from the color camera and gets no color.

Units: depth images in millimetres (as the Kinect delivers them, 0 = invalid);
``T_depth_color`` in metres (maps color-frame points into the depth frame). Parameters
are plain dataclasses; :func:`camera_from` builds them from any object or mapping with
the same field names (a driver's calibration, the robot config, an imported file), since
this package imports nothing else of ours.

Pixel convention: integer pixel index = pixel centre (OpenCV's). libfreenect2 uses the
same convention for its maps (``getPointXYZ`` alone adds 0.5). Points of an undistorted
image come from :func:`recon.pointcloud.depth_to_points` with a pinhole ``ray_table``, the
project's one back-projection.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, TypeVar

import cv2
import numpy as np

from .errors import InputDataError

__all__ = [
    "ColorCamera",
    "DepthCamera",
    "FactoryColorParams",
    "Registration",
    "RegistrationResult",
    "camera_from",
    "distort_normalized",
    "distort_pixels",
    "mirror_camera",
    "undistort_normalized",
    "undistort_pixels",
]

T = TypeVar("T")

DEPTH_Q = 0.01  # libfreenect2's scaling of depth pixel offsets in the factory polynomial
COLOR_Q = 0.002199  # and of color pixels


@dataclass(frozen=True, kw_only=True)
class DepthCamera:
    """The IR/depth camera: pinhole (pixels) and Brown-Conrady distortion."""

    width: int = 512
    height: int = 424
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """OpenCV order (k1, k2, p1, p2, k3)."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])


@dataclass(frozen=True, kw_only=True)
class ColorCamera(DepthCamera):
    """The color camera (same model; 1920x1080 on a Kinect v2)."""

    width: int = 1920
    height: int = 1080


@dataclass(frozen=True, kw_only=True)
class FactoryColorParams:
    """libfreenect2 ``ColorCameraParams``: the device's own depth-to-color model (raw images)."""

    fx: float
    fy: float
    cx: float
    cy: float
    shift_d: float
    shift_m: float
    mx_x3y0: float
    mx_x0y3: float
    mx_x2y1: float
    mx_x1y2: float
    mx_x2y0: float
    mx_x0y2: float
    mx_x1y1: float
    mx_x1y0: float
    mx_x0y1: float
    mx_x0y0: float
    my_x3y0: float
    my_x0y3: float
    my_x2y1: float
    my_x1y2: float
    my_x2y0: float
    my_x0y2: float
    my_x1y1: float
    my_x1y0: float
    my_x0y1: float
    my_x0y0: float


def camera_from(obj: Any, cls: type[T]) -> T:
    """``cls`` built from a mapping or any object with the same field names (extra ones ignored)."""
    if isinstance(obj, cls):
        return obj
    kwargs = {}
    for f in fields(cls):  # type: ignore[arg-type]
        if isinstance(obj, dict):
            present, value = f.name in obj, obj.get(f.name)
        else:
            present, value = hasattr(obj, f.name), getattr(obj, f.name, None)
        if present and value is not None:
            kwargs[f.name] = value
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise InputDataError(f"{cls.__name__}: incomplete camera parameters ({err})") from None


def mirror_camera(cam: DepthCamera) -> DepthCamera:
    """The same camera described for horizontally flipped images (cx → W-1-cx, p2 → -p2)."""
    return type(cam)(
        width=cam.width,
        height=cam.height,
        fx=cam.fx,
        fy=cam.fy,
        cx=cam.width - 1 - cam.cx,
        cy=cam.cy,
        k1=cam.k1,
        k2=cam.k2,
        p1=cam.p1,
        p2=-cam.p2,
        k3=cam.k3,
    )


# -- the distortion model -------------------------------------------------------------
def distort_normalized(x: np.ndarray, y: np.ndarray, cam: DepthCamera) -> tuple[np.ndarray, np.ndarray]:
    """Brown-Conrady on normalized image coordinates (libfreenect2's and OpenCV's 5-term model)."""
    x2, y2 = x * x, y * y
    r2 = x2 + y2
    xy2 = 2.0 * x * y
    kr = 1.0 + ((cam.k3 * r2 + cam.k2) * r2 + cam.k1) * r2
    xd = x * kr + cam.p2 * (r2 + 2.0 * x2) + cam.p1 * xy2
    yd = y * kr + cam.p1 * (r2 + 2.0 * y2) + cam.p2 * xy2
    return xd, yd


def distort_pixels(u: np.ndarray, v: np.ndarray, cam: DepthCamera) -> tuple[np.ndarray, np.ndarray]:
    """Where an ideal pinhole pixel (u, v) lies in the raw, distorted image."""
    xd, yd = distort_normalized((np.asarray(u) - cam.cx) / cam.fx, (np.asarray(v) - cam.cy) / cam.fy, cam)
    return cam.fx * xd + cam.cx, cam.fy * yd + cam.cy


def undistort_normalized(
    xd: np.ndarray, yd: np.ndarray, cam: DepthCamera, *, iterations: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`distort_normalized` by fixed-point iteration (OpenCV's method)."""
    xd = np.asarray(xd, dtype=float)
    yd = np.asarray(yd, dtype=float)
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        x2, y2 = x * x, y * y
        r2 = x2 + y2
        kr = 1.0 + ((cam.k3 * r2 + cam.k2) * r2 + cam.k1) * r2
        dx = cam.p2 * (r2 + 2.0 * x2) + 2.0 * cam.p1 * x * y
        dy = cam.p1 * (r2 + 2.0 * y2) + 2.0 * cam.p2 * x * y
        x = (xd - dx) / kr
        y = (yd - dy) / kr
    return x, y


def undistort_pixels(ud: np.ndarray, vd: np.ndarray, cam: DepthCamera) -> tuple[np.ndarray, np.ndarray]:
    """The ideal pinhole pixel whose distorted position is (ud, vd)."""
    x, y = undistort_normalized((np.asarray(ud) - cam.cx) / cam.fx, (np.asarray(vd) - cam.cy) / cam.fy, cam)
    return cam.fx * x + cam.cx, cam.fy * y + cam.cy


# -- registration ---------------------------------------------------------------------
@dataclass(frozen=True)
class RegistrationResult:
    """What :meth:`Registration.apply` returns (all in the depth image's orientation).

    ``undistorted``: (H, W) float32 mm, 0 invalid. ``registered``: (H, W, 3) uint8 color of
    each depth pixel, 0 where it has none (invalid, outside the color image, occluded).
    ``color_index``: (H, W) int64 flat index into the color image (row * Wc + col) each
    depth pixel maps to (occluded ones included), -1 if invalid or outside.
    ``occluded``: (H, W) bool, removed by the filter. ``bigdepth``: (Hc, Wc) float32
    mm, the filter's z-buffer (0 where no depth point reached), or None.
    """

    undistorted: np.ndarray
    registered: np.ndarray | None
    color_index: np.ndarray
    occluded: np.ndarray
    bigdepth: np.ndarray | None


class Registration:
    """libfreenect2-equivalent undistortion and depth-to-color registration.

    Rigid model: ``Registration(depth, color=..., T_depth_color=...)``. Factory model:
    ``Registration(depth, factory=...)`` with the device's parameters; libfreenect2 reports
    them for its raw mirrored images, so with ``factory_mirrored=True`` (what our
    freenect2 backend delivers: flipped images, depth intrinsics for flipped images) the
    images are flipped around the computation. ``depth_shift`` (m) is added to valid
    depths, as the robot config's ``kinect_calibration.depth_shift``.
    """

    filter_width_half = 2
    filter_height_half = 1
    filter_tolerance = 0.01

    def __init__(
        self,
        depth: Any,
        color: Any | None = None,
        *,
        T_depth_color: np.ndarray | None = None,
        factory: Any | None = None,
        factory_mirrored: bool = True,
        depth_shift: float = 0.0,
    ) -> None:
        self.depth = camera_from(depth, DepthCamera)
        self.depth_shift_mm = 1000.0 * float(depth_shift)
        self.factory = camera_from(factory, FactoryColorParams) if factory is not None else None
        self.flip = self.factory is not None and factory_mirrored
        # the maps are computed in the orientation of the parameters
        self._dcam = mirror_camera(self.depth) if self.flip else self.depth
        if self.factory is None:
            if color is None or T_depth_color is None:
                raise InputDataError(
                    "Registration: give color intrinsics and T_depth_color (rigid model) or factory parameters"
                )
            self.color = camera_from(color, ColorCamera)
            T = np.asarray(T_depth_color, dtype=np.float64)
            if T.shape != (4, 4):
                raise InputDataError(f"Registration: T_depth_color must be 4x4, got {T.shape}")
            self.T_color_depth = np.linalg.inv(T)
        else:
            self.color = ColorCamera(fx=self.factory.fx, fy=self.factory.fy, cx=self.factory.cx, cy=self.factory.cy)
            self.T_color_depth = None
        h, w = self._dcam.height, self._dcam.width
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        # 1. undistortion map: undistorted pixel -> flat index of the nearest raw pixel, -1 outside
        ud, vd = distort_pixels(u, v, self._dcam)
        iu = np.floor(ud + 0.5).astype(np.int64)
        iv = np.floor(vd + 0.5).astype(np.int64)
        inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        self._distort_map = np.where(inside, iv * w + iu, -1)
        # 2. depth-independent part of the depth-to-color mapping
        if self.factory is not None:
            c = self.factory
            mx = (u - self._dcam.cx) * DEPTH_Q
            my = (v - self._dcam.cy) * DEPTH_Q
            wx = (
                mx**3 * c.mx_x3y0 + my**3 * c.mx_x0y3 + mx * mx * my * c.mx_x2y1 + my * my * mx * c.mx_x1y2
                + mx * mx * c.mx_x2y0 + my * my * c.mx_x0y2 + mx * my * c.mx_x1y1
                + mx * c.mx_x1y0 + my * c.mx_x0y1 + c.mx_x0y0
            )  # fmt: skip
            wy = (
                mx**3 * c.my_x3y0 + my**3 * c.my_x0y3 + mx * mx * my * c.my_x2y1 + my * my * mx * c.my_x1y2
                + mx * mx * c.my_x2y0 + my * my * c.my_x0y2 + mx * my * c.my_x1y1
                + mx * c.my_x1y0 + my * c.my_x0y1 + c.my_x0y0
            )  # fmt: skip
            self._map_x = wx / (c.fx * COLOR_Q) - c.shift_m / c.shift_d
            self._map_yi = np.trunc(wy / COLOR_Q + c.cy + 0.5).astype(np.int64)
        else:
            # rotated viewing ray of each undistorted pixel: P_color = z * (R ray) + t
            ray = np.stack(((u - self.depth.cx) / self.depth.fx, (v - self.depth.cy) / self.depth.fy, np.ones_like(u)))
            self._rot_ray = (self.T_color_depth[:3, :3] @ ray.reshape(3, -1)).copy()

    @classmethod
    def from_calibration(cls, cal: Any) -> Registration:
        """From any calibration object: a camera's (``depth``, ``color``, ``T_depth_color``,
        ``factory_color``, ``mirrored_factory``) or the robot config's ``kinect_calibration``
        (``depth``, ``color``, ``R_depth_color``, ``t_depth_color``, ``depth_shift``).

        The device's factory parameters win when present (that is what libfreenect2 would use).
        """

        def get(name: str) -> Any:
            return cal.get(name) if isinstance(cal, dict) else getattr(cal, name, None)

        factory = get("factory_color")
        shift = float(get("depth_shift") or 0.0)
        if factory is not None:
            mirrored = get("mirrored_factory")
            return cls(get("depth"), factory=factory, factory_mirrored=True if mirrored is None else bool(mirrored),
                       depth_shift=shift)  # fmt: skip
        T = get("T_depth_color")
        if callable(T):
            T = T()
        if T is None and get("R_depth_color") is not None:
            T = np.eye(4)
            T[:3, :3] = np.asarray(get("R_depth_color"), dtype=np.float64).reshape(3, 3)
            T[:3, 3] = np.asarray(get("t_depth_color"), dtype=np.float64)
        if get("color") is None or T is None:
            raise InputDataError("Registration: the calibration has no color camera or color-depth extrinsics")
        return cls(get("depth"), get("color"), T_depth_color=T, depth_shift=shift)

    # -- steps ------------------------------------------------------------------------
    def _oriented(self, img: np.ndarray | None) -> np.ndarray | None:
        return None if img is None else (img[:, ::-1] if self.flip else img)

    def undistort(self, depth_mm: np.ndarray) -> np.ndarray:
        """Undistorted depth (mm, 0 invalid) in the input's orientation."""
        out = self._undistort(self._checked(depth_mm))
        return np.ascontiguousarray(out[:, ::-1]) if self.flip else out

    def _checked(self, depth_mm: np.ndarray) -> np.ndarray:
        d = np.asarray(depth_mm)
        if d.shape != (self.depth.height, self.depth.width):
            raise InputDataError(
                f"Registration: depth image is {d.shape[1]}x{d.shape[0]}, its camera is"
                f" {self.depth.width}x{self.depth.height}"
            )
        return self._oriented(d)  # type: ignore[return-value]

    def _undistort(self, d: np.ndarray) -> np.ndarray:
        flat = np.ascontiguousarray(d, dtype=np.float32).ravel()
        m = self._distort_map
        out = np.where(m >= 0, flat[np.maximum(m, 0)], 0.0).astype(np.float32)
        out[~(out > 0)] = 0.0  # NaN and negatives are invalid too
        if self.depth_shift_mm:
            valid = out > 0
            out[valid] += self.depth_shift_mm
            out[out < 0] = 0.0
        return out

    def color_pixels(self, undistorted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integer color pixel (col, row) of each undistorted depth pixel (-1 where none)."""
        z = undistorted.ravel()
        sel = np.flatnonzero(z > 0)
        zv = z[sel].astype(np.float64)
        if self.factory is not None:
            c = self.factory
            rx = (self._map_x.ravel()[sel] + c.shift_m / zv) * c.fx + (c.cx + 0.5)
            cols = np.trunc(rx).astype(np.int64)  # C's (int) cast, as libfreenect2
            rows = self._map_yi.ravel()[sel]
            ok = np.ones(sel.size, dtype=bool)
        else:
            zm = zv * 1e-3
            t = self.T_color_depth[:3, 3]
            r = self._rot_ray
            Z = r[2, sel] * zm + t[2]
            ok = Z > 1e-6
            inv = 1.0 / np.where(ok, Z, 1.0)
            xd, yd = distort_normalized((r[0, sel] * zm + t[0]) * inv, (r[1, sel] * zm + t[1]) * inv, self.color)
            cols = np.floor(self.color.fx * xd + (self.color.cx + 0.5)).astype(np.int64)
            rows = np.floor(self.color.fy * yd + (self.color.cy + 0.5)).astype(np.int64)
        ok &= (cols >= 0) & (cols < self.color.width) & (rows >= 0) & (rows < self.color.height)
        out_c = np.full(z.size, -1, dtype=np.int64)
        out_r = np.full(z.size, -1, dtype=np.int64)
        out_c[sel[ok]] = cols[ok]
        out_r[sel[ok]] = rows[ok]
        return out_c.reshape(undistorted.shape), out_r.reshape(undistorted.shape)

    def apply(
        self,
        depth_mm: np.ndarray,
        color: np.ndarray | None = None,
        *,
        enable_filter: bool = True,
        bigdepth: bool = False,
    ) -> RegistrationResult:
        """Undistort ``depth_mm`` and give each depth pixel its color pixel (and color, if given)."""
        und = self._undistort(self._checked(depth_mm))
        cols, rows = self.color_pixels(und)
        hc, wc = self.color.height, self.color.width
        has = cols >= 0
        index = np.where(has, rows * wc + cols, -1)
        occluded = np.zeros(und.shape, dtype=bool)
        zbuf = None
        if enable_filter or bigdepth:
            # z-buffer at color resolution: per-pixel nearest z, then the min over the
            # ±filter_height_half x ±filter_width_half window = each point's window write
            zmin = np.full(hc * wc, np.inf, dtype=np.float32)
            np.minimum.at(zmin, index[has], und[has])
            kernel = np.ones((2 * self.filter_height_half + 1, 2 * self.filter_width_half + 1), np.uint8)
            zbuf = cv2.erode(zmin.reshape(hc, wc), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=float(np.inf))
            if enable_filter:
                zwin = zbuf.ravel()[np.maximum(index, 0)]
                z = np.where(has, und, 1.0)
                occluded = has & ((z - zwin) / z > self.filter_tolerance)
        keep = has & ~occluded
        registered = None
        if color is not None:
            col = np.asarray(color)
            if col.shape[:2] != (hc, wc):
                raise InputDataError(
                    f"Registration: color image is {col.shape[1]}x{col.shape[0]}, its camera is {wc}x{hc}"
                )
            col = self._oriented(col)
            flat = np.ascontiguousarray(col).reshape(hc * wc, -1)
            registered = np.zeros((*und.shape, flat.shape[1]), dtype=col.dtype)
            registered[keep] = flat[index[keep]]
        big = None
        if bigdepth and zbuf is not None:
            big = np.where(np.isfinite(zbuf), zbuf, 0.0).astype(np.float32)
        index = np.where(keep | occluded, index, -1)
        if self.flip:
            und, index, occluded = und[:, ::-1], index[:, ::-1], occluded[:, ::-1]
            if registered is not None:
                registered = registered[:, ::-1]
            if big is not None:
                big = big[:, ::-1]
            # flat indices refer to the raw color image: re-express them for the flipped one
            index = np.where(index >= 0, (index // wc) * wc + (wc - 1 - index % wc), -1)
        return RegistrationResult(
            undistorted=np.ascontiguousarray(und),
            registered=None if registered is None else np.ascontiguousarray(registered),
            color_index=np.ascontiguousarray(index),
            occluded=np.ascontiguousarray(occluded),
            bigdepth=None if big is None else np.ascontiguousarray(big),
        )
