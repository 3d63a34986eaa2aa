"""Depth preprocessing before registration and fusion: masks for unreliable pixels and an MRF denoiser.

Kinect depth is noisy (a few mm, growing with range), smears depth discontinuities into
"flying pixels" between foreground and background, and is unreliable at grazing incidence.
The primary source filters depth with a Markov random field on the 8-connected pixel grid
before reconstruction; this module does that as a Gaussian MRF with robust, color-guided
edge weights, solved by a few Jacobi (parallel ICM / mean-field) sweeps. Every function
takes plain arrays: depth in metres (float32, 0 = invalid) and intrinsics as numbers.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import cv2
import numpy as np

from .errors import InputDataError

__all__ = [
    "DepthFilterConfig",
    "DepthPreprocessor",
    "MRFDenoiser",
    "bilateral_filter",
    "describe_depth_filter",
    "flying_pixel_mask",
    "incidence_angle",
    "incidence_mask",
    "mrf_denoise",
    "preprocess_depth",
    "range_mask",
]

# The four edge directions of the 8-connected grid; each undirected edge is stored once,
# at its first endpoint (row, col) -> (row + dr, col + dc).
_EDGES = ((0, 1), (1, 0), (1, 1), (1, -1))


@dataclass(frozen=True, kw_only=True)
class DepthFilterConfig:
    """Parameters of :class:`DepthPreprocessor` (metres, radians). Defaults suit a Kinect v2 in a roadway.

    ``registration`` and ``fusion`` are what reconstruction reads (YAML key ``depth_filter``):
    where it runs the chain. On demo recordings of the simulated roadway, filtering the frames
    that are registered cut the trajectory error by a quarter to a third (and let the degeneracy
    check see the featureless stretch that pixel noise had hidden) for 7.5 ms a frame
    (flying-pixel mask ~2.5, MRF ~5); on real 7-Scenes frames it lowered the RPE and kept the
    ATE, and on a 62 m continuous simulated drive the ATE came out 14 % higher (README).
    Filtering the depth that is fused as well left the cross-sections as they were and made
    pile volumes 1–4 points worse, with more of each pile unseen (TSDF fusion already averages
    every voxel over the frames that saw it), so it is off. The incidence mask is off too: a
    roadway's floor, which every measurement stands on, is seen at 70–85°.
    """

    registration: bool = field(default=True, metadata={"doc": "filter every frame before it is registered"})
    fusion: bool = field(default=False, metadata={"doc": "filter the depth fused into the map as well"})
    min_range: float = field(default=0.5, metadata={"unit": "m", "ge": 0.0, "doc": "Kinect v2 near limit"})
    max_range: float = field(
        default=8.0,
        metadata={"unit": "m", "gt": 0.0, "doc": "beyond this phase unwrapping and noise make depth useless"},
    )
    max_incidence: float = field(
        default=float(np.pi / 2),
        metadata={
            "unit": "rad",
            "gt": 0.0,
            "le": float(np.pi / 2),
            "doc": "mask surfaces seen more grazing than this (pi/2: none)",
        },
    )
    flying_angle: float = field(
        default=float(np.deg2rad(12.0)),
        metadata={
            "unit": "rad",
            "ge": 0.0,
            "lt": float(np.pi / 2),
            "doc": "a neighbour segment this close to the ray is a jump (0: keep all)",
        },
    )
    mrf: bool = True
    mrf_lambda: float = field(default=4.0, metadata={"ge": 0.0, "doc": "smoothness weight relative to the data term"})
    mrf_iterations: int = field(default=4, metadata={"ge": 0, "le": 100})
    mrf_sigma_depth: float = field(
        default=0.004, metadata={"unit": "m", "gt": 0.0, "doc": "noise at 1 m; scales with z^2"}
    )
    mrf_sigma_color: float = field(default=12.0, metadata={"gt": 0.0, "doc": "8-bit grey levels"})

    def validate(self, fail) -> None:
        """Cross-field check for the YAML loader (``fail(key, expected, found)``)."""
        if self.min_range >= self.max_range:
            fail("min_range", f"less than max_range ({self.max_range:g} m)", f"{self.min_range:g} m")


def _check_depth(depth: np.ndarray, name: str = "depth") -> np.ndarray:
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.size == 0:
        raise InputDataError(f"{name}: expected a 2-D depth image (H, W) in metres, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise InputDataError(
            f"{name}: expected float depth in metres (0 = invalid), got dtype {depth.dtype}; "
            "divide millimetre images by 1000"
        )
    d = depth.astype(np.float32, copy=True)
    d[~np.isfinite(d)] = 0.0
    return d


def range_mask(depth: np.ndarray, min_range: float = 0.5, max_range: float = 8.0) -> np.ndarray:
    """True where depth is inside the sensor's trustworthy range."""
    return _in_range(_check_depth(depth), min_range, max_range)


def _in_range(d: np.ndarray, min_range: float, max_range: float) -> np.ndarray:
    return (d >= min_range) & (d <= max_range)


def flying_pixel_mask(depth: np.ndarray, fx: float, fy: float, angle: float = np.deg2rad(12.0)) -> np.ndarray:
    """True at flying pixels: jumps to BOTH opposite neighbours along some grid line.

    A segment between neighbouring points that makes less than ``angle`` with the viewing
    ray is a depth jump (|Δz| > z/f·cot(angle)). The interpolated pixels that a ToF camera
    leaves between foreground and background jump on both sides, and so do isolated spikes;
    a real edge pixel has a continuous neighbour on its own surface, so edges are kept.
    An invalid neighbour (0) never causes a flag, and the one-pixel image border is never
    flagged (it has no opposite neighbours). One compiled pass over the frame (numba): as
    whole-array calls it was 16 passes and 5 ms of a 512x424 frame's memory traffic.
    """
    return _flying(_check_depth(depth), fx, fy, angle)


def _flying(d: np.ndarray, fx: float, fy: float, angle: float) -> np.ndarray:
    """:func:`flying_pixel_mask` of depth already through :func:`_check_depth` (float32, 0 invalid)."""
    fly = np.zeros(d.shape, bool)
    if d.shape[0] >= 3 and d.shape[1] >= 3:
        cot = 1.0 / np.tan(angle)
        k = np.array([np.hypot(dc / fx, dr / fy) * cot for dr, dc in _EDGES], np.float32)
        _flying_kernel()(d, k, fly)
    return fly


@functools.cache
def _flying_kernel():
    """The flying-pixel test's compiled loop (numba imported and compiled on first use)."""
    from numba import njit

    @njit(cache=True, nogil=True)
    def flying(d, k, fly):  # pragma: no cover - compiled
        h, w = d.shape
        for r in range(1, h - 1):
            for c in range(1, w - 1):
                z = d[r, c]
                if not z > 0:
                    continue
                flag = False
                for e in range(4):
                    # _EDGES, written out: read from an array, the offsets cost 1.5x the time here
                    dr, dc = (0, 1) if e == 0 else (1, 0) if e == 1 else (1, 1) if e == 2 else (1, -1)
                    a = d[r + dr, c + dc]
                    b = d[r - dr, c - dc]
                    if a > 0 and b > 0 and min(abs(a - z), abs(b - z)) > z * k[e]:
                        flag = True
                fly[r, c] = flag

    return flying


def _robust_gradients(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """∂z/∂u and ∂z/∂v from one-sided differences, each side picked with the smaller change.

    Central differences across a discontinuity would give both edge pixels a grazing
    normal; the smoother side keeps an edge pixel on its own surface.
    """
    h, w = d.shape
    zu = np.zeros_like(d)
    zv = np.zeros_like(d)
    if w > 1:
        fwd = d[:, 1:] - d[:, :-1]  # fwd[:, i] = z[i+1] - z[i]
        zu[:, :-1] = fwd
        zu[:, -1] = fwd[:, -1]
        back = zu[:, 1:]  # backward difference at columns 1.. is fwd[:, i-1]
        np.copyto(back, fwd, where=np.abs(fwd) < np.abs(back))
    if h > 1:
        fwd = d[1:, :] - d[:-1, :]
        zv[:-1, :] = fwd
        zv[-1, :] = fwd[-1, :]
        back = zv[1:, :]
        np.copyto(back, fwd, where=np.abs(fwd) < np.abs(back))
    return zu, zv


def incidence_angle(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Angle (rad) between each pixel's viewing ray and its surface normal; nan where invalid.

    For P = z(u,v)·r(u,v), r = ((u−cx)/fx, (v−cy)/fy, 1), the normal is
    n ∝ (−fx z_u, −fy z_v, z + (u−cx) z_u + (v−cy) z_v) and n·r = z, so cos θ = z / (|n| |r|):
    no 3-D points are needed.
    """
    d = _check_depth(depth)
    h, w = d.shape
    zu, zv = _robust_gradients(d)
    du = (np.arange(w, dtype=np.float32) - np.float32(cx))[None, :]
    dv = (np.arange(h, dtype=np.float32) - np.float32(cy))[:, None]
    nz = d + du * zu + dv * zv
    n2 = (np.float32(fx) * zu) ** 2 + (np.float32(fy) * zv) ** 2 + nz * nz
    r2 = 1.0 + (du / np.float32(fx)) ** 2 + (dv / np.float32(fy)) ** 2
    cos = d / np.sqrt(n2 * r2 + np.float32(1e-20))
    ang = np.arccos(np.clip(cos, 0.0, 1.0)).astype(np.float32)
    ang[d <= 0] = np.nan
    return ang


def incidence_mask(
    depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, max_angle: float = np.deg2rad(80.0)
) -> np.ndarray:
    """True where the surface is seen at less than ``max_angle`` from its normal."""
    ang = incidence_angle(depth, fx, fy, cx, cy)
    return np.nan_to_num(ang, nan=np.pi) <= max_angle


def _gray8(color: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray | None:
    if color is None:
        return None
    c = np.asarray(color)
    if c.shape[:2] != shape:
        raise InputDataError(
            f"color: expected the color image registered to the depth image, shape {shape}, got {c.shape[:2]}"
        )
    if c.dtype != np.uint8:
        c = np.clip(c, 0, 255).astype(np.uint8)
    if c.ndim == 3:
        c = cv2.cvtColor(c, cv2.COLOR_BGR2GRAY)
    return c


class MRFDenoiser:
    """Edge-preserving MRF denoiser on the 8-connected grid, with its work buffers kept between frames.

    Energy: Σ_i (x_i − d_i)² + λ Σ_(ij) w_ij (x_i − x_j)², with
    w_ij = g(ΔG_ij) · g(ΔI_ij / σ_color) / ‖Δp_ij‖ and g(t) = 1 / (1 + t²) (Cauchy / Lorentzian: the
    robust pairwise term after one reweighting). ΔI is the registered grey level (when a color
    image is given); ΔG = Δ(1/(σ_depth z)) ≈ Δz / (σ_depth z²) is the depth jump in noise units
    (Kinect noise grows ~z²), taken on a 3x3 median guide. Edges across discontinuities get ~0
    weight, so no smoothing leaks across them. With the weights fixed, each pixel's conditional
    mode is the weighted mean of its observation and its neighbours; ``iterations`` parallel
    sweeps of that (Jacobi = synchronous ICM on a Gaussian MRF) approach the MAP estimate.
    Invalid pixels (0, NaN, ±inf, negative) have no data term and no edges, and come out 0.

    Why compiled (numba): each step is a few flops per byte, so written as whole-array calls the
    filter is ~80 passes over the frame and its time is memory traffic (12-14 ms a frame on a
    2.6 GHz Xeon whose caches are shared). One loop per sweep, over arrays padded by a pixel so it
    has no branches to keep it from vectorising, does the same arithmetic in a third of that.
    The kernels compile on first use (~5 s) and are cached on disk beside this module.
    Why a class: a frame is 0.2 M pixels, and allocating fresh arrays costs page faults; the
    buffers here are reused for every frame of one size.
    """

    def __init__(
        self,
        *,
        lam: float = 4.0,
        iterations: int = 4,
        sigma_depth: float = 0.004,
        sigma_color: float = 12.0,
    ):
        if lam < 0 or iterations < 0 or sigma_depth <= 0 or sigma_color <= 0:
            raise InputDataError(
                f"MRF parameters: expected lam >= 0, iterations >= 0, sigma_depth > 0, sigma_color > 0; got "
                f"lam={lam}, iterations={iterations}, sigma_depth={sigma_depth}, sigma_color={sigma_color}"
            )
        self.lam, self.iterations = float(lam), int(iterations)
        self.sigma_depth, self.sigma_color = float(sigma_depth), float(sigma_color)
        levels = np.arange(256, dtype=np.float32) / np.float32(sigma_color)
        self._lut = (1.0 / (1.0 + levels * levels)).astype(np.float32)
        self._shape: tuple[int, int] | None = None
        self._no_color = np.zeros((1, 1), np.uint8)

    def _allocate(self, h: int, w: int) -> None:
        f = np.float32
        self._shape = (h, w)
        self._d = np.empty((h, w), f)  # the sanitised observation, then its median
        self._med = np.empty((h, w), f)
        # padded by one pixel on every side: (observation, guide G, 1 / Σ weights, two sweep buffers).
        # The kernel writes every interior cell each frame; the border (and a weight with no second
        # endpoint) keeps what it is given here: 0, and G = 1e6 (no edge reaches outside).
        self._pad = np.zeros((5, h + 2, w + 2), f)
        self._pad[1] = 1e6
        self._w = np.zeros((4, h + 2, w + 2), f)  # the four edge directions' weights (see _EDGES)

    def __call__(self, depth: np.ndarray, color: np.ndarray | None = None) -> np.ndarray:
        """Denoise one depth image (metres, 0 = invalid); ``color`` (BGR or grey) must be registered to it."""
        d0 = np.asarray(depth)
        if d0.ndim != 2 or d0.size == 0 or not np.issubdtype(d0.dtype, np.floating):
            _check_depth(d0)  # raises the explanatory error
        h, w = d0.shape
        if self._shape != (h, w):
            self._allocate(h, w)
        g8 = _gray8(color, (h, w))
        _mrf_kernels()[0](np.ascontiguousarray(d0, dtype=np.float32), self._d)  # one compiled signature
        cv2.medianBlur(self._d, 3, dst=self._med)
        out = np.empty((h, w), np.float32)
        _mrf_kernels()[1](
            self._d, self._med, self._no_color if g8 is None else np.ascontiguousarray(g8), g8 is not None,
            self._lut, self.lam, self.sigma_depth, self.iterations, self._pad, self._w, out,
        )  # fmt: skip
        return out


@functools.cache
def _mrf_kernels():
    """The MRF's compiled loops (numba imported and compiled on first use, not at import)."""
    from numba import njit

    @njit(cache=True, nogil=True)
    def sanitise(d0, d):  # pragma: no cover - compiled
        h, w = d0.shape
        for r in range(h):
            for c in range(w):
                v = d0[r, c]
                d[r, c] = v if v > 0 and v < np.inf else np.float32(0.0)

    @njit(cache=True, nogil=True)
    def solve(d, med, g8, has_color, lut, lam, sigma_depth, iterations, pad, W, out):  # pragma: no cover
        h, w = d.shape
        D, G, den, P, Q = pad[0], pad[1], pad[2], pad[3], pad[4]
        inv_s = np.float32(1.0 / sigma_depth)
        agree = np.float32(3.0 * sigma_depth)
        one = np.float32(1.0)
        for r in range(h):
            for c in range(w):
                v = d[r, c]
                if v > 0:
                    D[r + 1, c + 1] = v
                    # guide: the median where it agrees with the pixel (noise does not cut edges), the
                    # pixel itself where it does not (object corners, where the median is the other surface)
                    m = med[r, c]
                    if not abs(m - v) < agree * v * v:
                        m = v
                    G[r + 1, c + 1] = inv_s / max(m, np.float32(0.3))
                else:  # no data term, and every edge to it has ~0 weight
                    D[r + 1, c + 1] = 0.0
                    G[r + 1, c + 1] = np.float32(1e6)
        l0, l1 = np.float32(lam), np.float32(lam / np.sqrt(2.0))
        W0, W1, W2, W3 = W[0], W[1], W[2], W[3]  # (0, 1), (1, 0), (1, 1), (1, -1), at the first endpoint
        for r in range(1, h + 1):
            for c in range(1, w + 1):
                ga = G[r, c]
                if c < w:
                    q = ga - G[r, c + 1]
                    W0[r, c] = l0 / (one + q * q)
                if r < h:
                    q = ga - G[r + 1, c]
                    W1[r, c] = l0 / (one + q * q)
                    if c < w:
                        q = ga - G[r + 1, c + 1]
                        W2[r, c] = l1 / (one + q * q)
                    if c > 1:
                        q = ga - G[r + 1, c - 1]
                        W3[r, c] = l1 / (one + q * q)
        if has_color:
            for r in range(h):
                for c in range(w):
                    a = np.int32(g8[r, c])
                    if c + 1 < w:
                        W0[r + 1, c + 1] *= lut[abs(a - np.int32(g8[r, c + 1]))]
                    if r + 1 < h:
                        W1[r + 1, c + 1] *= lut[abs(a - np.int32(g8[r + 1, c]))]
                        if c + 1 < w:
                            W2[r + 1, c + 1] *= lut[abs(a - np.int32(g8[r + 1, c + 1]))]
                        if c >= 1:
                            W3[r + 1, c + 1] *= lut[abs(a - np.int32(g8[r + 1, c - 1]))]
        for r in range(1, h + 1):
            for c in range(1, w + 1):
                s = (one if D[r, c] > 0 else np.float32(0.0)) + W0[r, c] + W0[r, c - 1] + W1[r, c] + W1[r - 1, c]
                s += W2[r, c] + W2[r - 1, c - 1] + W3[r, c] + W3[r - 1, c + 1]
                den[r, c] = one / max(s, np.float32(1e-12))
        P[:] = D
        for _ in range(iterations):
            for r in range(1, h + 1):  # the border of P and W is 0: no branches in this loop
                for c in range(1, w + 1):
                    s = D[r, c] + W0[r, c] * P[r, c + 1] + W0[r, c - 1] * P[r, c - 1]
                    s += W1[r, c] * P[r + 1, c] + W1[r - 1, c] * P[r - 1, c]
                    s += W2[r, c] * P[r + 1, c + 1] + W2[r - 1, c - 1] * P[r - 1, c - 1]
                    s += W3[r, c] * P[r + 1, c - 1] + W3[r - 1, c + 1] * P[r - 1, c + 1]
                    Q[r, c] = s * den[r, c]
            P, Q = Q, P
        for r in range(h):
            for c in range(w):
                out[r, c] = P[r + 1, c + 1] if d[r, c] > 0 else np.float32(0.0)

    return sanitise, solve


def mrf_denoise(
    depth: np.ndarray,
    color: np.ndarray | None = None,
    *,
    lam: float = 4.0,
    iterations: int = 4,
    sigma_depth: float = 0.004,
    sigma_color: float = 12.0,
) -> np.ndarray:
    """One-shot :class:`MRFDenoiser` (for a stream of frames keep one denoiser: it reuses its buffers)."""
    return MRFDenoiser(lam=lam, iterations=iterations, sigma_depth=sigma_depth, sigma_color=sigma_color)(depth, color)


def bilateral_filter(depth: np.ndarray, *, diameter: int = 5, sigma_depth: float = 0.03, sigma_space: float = 2.0):
    """OpenCV's bilateral filter on depth (metres): the baseline the MRF is compared with.

    Invalid pixels (0) are far from any valid depth in the range kernel so they barely mix;
    they are set back to 0 afterwards.
    """
    d = _check_depth(depth)
    out = cv2.bilateralFilter(d, diameter, sigma_depth, sigma_space)
    out[d <= 0] = 0.0
    return out


class DepthPreprocessor:
    """The whole chain, one frame after another: range mask, flying pixels, incidence mask, then the MRF.

    Masks first, so the MRF neither averages a flying pixel into an edge nor spreads a grazing
    surface's noise to its neighbours. One instance keeps the MRF's buffers for every frame
    (a fresh denoiser per frame costs ~5 ms of allocation at 512x424).
    """

    def __init__(self, fx: float, fy: float, cx: float, cy: float, config: DepthFilterConfig | None = None):
        self.fx, self.fy, self.cx, self.cy = float(fx), float(fy), float(cx), float(cy)
        self.config = cfg = config or DepthFilterConfig()
        self._mrf = (
            MRFDenoiser(
                lam=cfg.mrf_lambda,
                iterations=cfg.mrf_iterations,
                sigma_depth=cfg.mrf_sigma_depth,
                sigma_color=cfg.mrf_sigma_color,
            )
            if cfg.mrf
            else None
        )

    def __call__(self, depth: np.ndarray, color: np.ndarray | None = None) -> np.ndarray:
        """Filtered depth (metres in, metres out, 0 = invalid); ``color`` registered to it, or None."""
        cfg = self.config
        d = _check_depth(depth)  # a float32 copy, sanitised once for the whole chain: the caller's frame is kept
        d[~_in_range(d, cfg.min_range, cfg.max_range)] = 0.0
        if cfg.flying_angle > 0:
            d[_flying(d, self.fx, self.fy, cfg.flying_angle)] = 0.0
        if cfg.max_incidence < np.pi / 2:
            d[~incidence_mask(d, self.fx, self.fy, self.cx, self.cy, cfg.max_incidence)] = 0.0
        if self._mrf is not None:
            d = self._mrf(d, color)
        return d


def describe_depth_filter(info: dict | None) -> str | None:
    """One phrase for ``metrics.json["depth_filter"]`` (the report and reconstruct's summary line):
    where the chain ran and its time per registered frame; None for runs from before it was recorded."""
    if not isinstance(info, dict):
        return None
    reg, fus = info.get("registration"), info.get("fusion")
    if reg == "custom hook":
        return "a preprocessing hook of the caller's"
    where = [name for name, on in (("registered", reg), ("fused", fus)) if on is True]
    if not where:
        return "off (raw depth)"
    ms = info.get("median_ms")
    return "on the frames " + " and ".join(where) + (f", {ms:.1f} ms/frame" if isinstance(ms, (int, float)) else "")


def preprocess_depth(
    depth: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    color: np.ndarray | None = None,
    config: DepthFilterConfig | None = None,
) -> np.ndarray:
    """One frame through :class:`DepthPreprocessor` (for a stream, keep one preprocessor instead).

    The default config has no incidence mask (``max_incidence`` pi/2); pass one to mask grazing
    surfaces (the bench's "chain" row uses 80°)."""
    return DepthPreprocessor(fx, fy, cx, cy, config)(depth, color)
