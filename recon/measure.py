"""Numbers an inspection crew wants from the map: floor, axis, cross-sections, debris volumes, clearance.

Input is the reconstructed map as plain numpy points (N, 3) in a world frame whose ``up``
direction is known (REP-103 worlds: +z). Everything is computed from points, so the fused
map, a dense sample of a mesh and a single back-projected depth frame all work.

* floor: RANSAC plane with its normal near ``up`` and (almost) nothing below it.
* axis: a smoothed centreline polyline — from the robot path when given, otherwise from the
  centroids of the map cut along its principal horizontal direction.
* cross-sections every ``spacing`` metres: a thin slab across the axis; local floor line
  (cross slope, grade), roof profile as the highest surface per lateral bin, the boundary seen
  from the middle of the section as the outer surface per angle (props, beams and what lies on
  the floor stand in front of it), holes of the slab bridged from the map up to ``window``
  along the axis; area above the floor line (excavated, and clear of debris), width at mid
  height, height at the middle between the walls — the definitions the simulated world's
  truth uses — and the coverage: how much of the boundary the slab saw itself.
* debris: a height map over the floor plane (the 001 source's depth-map volume idea: Σ height
  × cell area), objects found against a coarse floor, each integrated over its footprint
  against the floor under it predicted by kriging from the visible floor around it (the
  floor's bumps continue under a pile; a plane through the ring misses them). :func:`volume_from_depth` does the
  same from one depth frame (pinhole back-projection) as a per-frame check.
* clearance: per station, the lowest overhead point over a driving corridor and the nearest
  structure (props, walls, obstacles) left and right of the axis.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np
from scipy import ndimage

from .errors import InputDataError, ReconError

__all__ = [
    "Centerline",
    "Clearance",
    "FloorObject",
    "MeasureConfig",
    "PileGrid",
    "Plane",
    "Section",
    "TunnelMeasurements",
    "centerline",
    "clearance",
    "cross_sections",
    "debris_piles",
    "depth_to_points",
    "fit_floor",
    "measure_tunnel",
    "volume_from_depth",
]


class MeasurementError(ReconError):
    """The map does not contain what a measurement needs (no floor, too few points, ...)."""


def _points(points: np.ndarray, name: str = "points", minimum: int = 10) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputDataError(f"{name}: expected an (N, 3) array of map points in metres, got shape {p.shape}")
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < minimum:
        raise MeasurementError(f"{name}: expected at least {minimum} finite points, got {len(p)}")
    return p


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise InputDataError(f"up: expected a non-zero 3-vector, got {v.tolist()}")
    return v / n


# ---------------------------------------------------------------------------- floor


@dataclass(frozen=True, kw_only=True)
class Plane:
    """n·p + offset = 0 with unit ``normal`` pointing up: :meth:`height` is the signed height above it."""

    normal: np.ndarray
    offset: float

    def height(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(p) @ self.normal + self.offset

    def basis(self) -> tuple[np.ndarray, np.ndarray]:
        """Two orthonormal in-plane directions (e1, e2) with e1 × e2 = normal."""
        n = self.normal
        a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = a - (a @ n) * n
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(n, e1)

    def to_dict(self) -> dict:
        return {"normal": [float(x) for x in self.normal], "offset": float(self.offset)}


def _plane_from(p: np.ndarray, up: np.ndarray) -> Plane:
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[-1]
    if n @ up < 0:
        n = -n
    return Plane(normal=n, offset=float(-n @ c))


def _canonical(p: np.ndarray) -> np.ndarray:
    """``p`` in lexicographic order (z, then y, then x: ``np.lexsort``'s), as given when it already is
    (``measure_tunnel`` orders the map once and hands it on; a sort of 10^6 points costs 0.2 s)."""
    if len(p) > 1:
        dx, dy, dz = np.diff(p, axis=0).T
        if not np.all((dz > 0) | ((dz == 0) & ((dy > 0) | ((dy == 0) & (dx >= 0))))):
            return p[np.lexsort(p.T)]
    return p


def fit_floor(
    points: np.ndarray,
    up=(0.0, 0.0, 1.0),
    *,
    max_tilt: float = np.deg2rad(35.0),
    threshold: float = 0.03,
    iterations: int = 300,
    max_below: float = 0.03,
    min_support: float = 0.05,
    seed: int = 0,
) -> Plane:
    """The floor plane: RANSAC over planes tilted < ``max_tilt`` from ``up`` that leave at most
    ``max_below`` of the points under them (so a flat roof cannot win), refined by least squares.

    The points are put in a canonical order first: RANSAC samples by index, and the same map
    written in another order (open3d's TSDF extraction order varies run to run) must give the
    same plane, or every height above it, and each debris volume, moves by ~1 %."""
    p = _canonical(_points(points))
    up = _unit(up)
    rng = np.random.default_rng(seed)
    sub = p if len(p) <= 30_000 else p[rng.choice(len(p), 30_000, replace=False)]  # scoring sample
    h = sub @ up
    low = sub[h <= np.quantile(h, 0.35)]
    best, best_score, tri_of_best = None, -1, None
    cos_tilt = np.cos(max_tilt)
    for _ in range(iterations):
        tri = low[rng.choice(len(low), 3, replace=False)]
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        nn = np.linalg.norm(n)
        if nn < 1e-9:
            continue
        n /= nn
        if n @ up < 0:
            n = -n
        if n @ up < cos_tilt:
            continue
        d = sub @ n - n @ tri[0]
        if np.mean(d < -threshold) > max_below:
            continue
        score = int(np.count_nonzero(np.abs(d) < threshold))
        if score > best_score:
            best, best_score, tri_of_best = (n, d), score, tri[0]
    if best is not None and best_score < min_support * len(sub):
        best = None
    if best is None:
        raise MeasurementError(
            f"floor: found no plane within {np.rad2deg(max_tilt):.0f}° of up={up.tolist()} with "
            f"{min_support:.0%} of the points on it and < {max_below:.0%} below it; is `up` right for this map?"
        )
    n, _ = best
    d = p @ n - n @ tri_of_best
    inl = p[np.abs(d) < threshold]
    plane = _plane_from(inl, up)
    r = plane.height(inl)
    return _plane_from(inl[np.abs(r) < threshold * 0.66], up)


# ---------------------------------------------------------------------------- axis


@dataclass(frozen=True, kw_only=True)
class Centerline:
    """A polyline on the floor: arc length ``s`` (K,), positions (K, 3), unit tangents (K, 3) along the floor."""

    s: np.ndarray
    xyz: np.ndarray
    tangent: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and unit tangent at arc length ``s`` (linear interpolation)."""
        p = np.array([np.interp(s, self.s, self.xyz[:, k]) for k in range(3)])
        t = np.array([np.interp(s, self.s, self.tangent[:, k]) for k in range(3)])
        return p, t / np.linalg.norm(t)


def _resample(poly: np.ndarray, floor: Plane, step: float, smooth: float) -> Centerline:
    n = floor.normal
    q = poly - np.outer(floor.height(poly), n)  # onto the floor plane
    seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])
    q = q[keep]
    if len(q) < 2:
        raise MeasurementError("centerline: the path/map spans less than 2 distinct points along the floor")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))])
    if s[-1] < step:
        raise MeasurementError(f"centerline: the path/map is {s[-1]:.2f} m long, shorter than one step ({step} m)")
    ss = np.arange(0.0, s[-1] + 1e-9, step)
    xyz = np.column_stack([np.interp(ss, s, q[:, k]) for k in range(3)])
    if smooth > 0 and len(ss) > 3:
        # pad by point reflection about the ends so smoothing does not pull the ends inward
        k = min(len(xyz) - 1, int(np.ceil(3 * smooth / step)))
        pad = np.vstack([2 * xyz[0] - xyz[k:0:-1], xyz, 2 * xyz[-1] - xyz[-2 : -k - 2 : -1]])
        xyz = ndimage.gaussian_filter1d(pad, smooth / step, axis=0, mode="nearest")[k : k + len(xyz)]
    t = np.gradient(xyz, axis=0)
    t -= np.outer(t @ n, n)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    s2 = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
    return Centerline(s=s2, xyz=xyz, tangent=t)


def _extend(line: Centerline, points: np.ndarray, step: float, most: float = 4.0, reach: float = 3.0) -> Centerline:
    """The path's axis carried straight on past either end over the map seen from there (the
    camera looks up to ~4.5 m ahead of the last stop): up to ``most`` m, counting only points
    within ``reach`` m of the carried-on line, so another leg of the roadway does not pull it."""
    ends = []
    for xyz, t in ((line.xyz[0], -line.tangent[0]), (line.xyz[-1], line.tangent[-1])):
        d = points - xyz
        along = d @ t
        side = np.linalg.norm(d - np.outer(along, t), axis=1)
        ahead = along[(along > 0) & (side < reach)]
        n = int(np.ceil(min(float(ahead.max()) if len(ahead) else 0.0, most) / step))
        ends.append(xyz + np.outer(np.arange(1, n + 1) * step, t))
    if not len(ends[0]) and not len(ends[1]):
        return line
    xyz = np.vstack([ends[0][::-1], line.xyz, ends[1]])
    tangent = np.vstack(
        [np.repeat(line.tangent[:1], len(ends[0]), 0), line.tangent, np.repeat(line.tangent[-1:], len(ends[1]), 0)]
    )
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
    return Centerline(s=s, xyz=xyz, tangent=tangent)


def centerline(
    points: np.ndarray, floor: Plane, *, path: np.ndarray | None = None, step: float = 0.25, smooth: float = 1.0
) -> Centerline:
    """The tunnel axis on the floor. With ``path`` (the robot's positions, (M, 3)) it is the smoothed
    path, carried straight on over the map seen past its ends; otherwise the map is cut every
    ``step`` along its principal horizontal direction and the cut centroids (midway between the
    walls of a closed section) are joined. Without a path, a
    tunnel that turns more than ~60° over its length is not followed well."""
    p = _points(points)
    if path is not None:
        # a stop-and-scan run has one pose per stop: two are enough to lay the axis along
        return _extend(_resample(_points(path, "path", minimum=2), floor, step, smooth), p, step)
    e1, e2 = floor.basis()
    uv = np.column_stack([p @ e1, p @ e2])
    c = uv.mean(axis=0)
    _, _, vt = np.linalg.svd(uv[:: max(1, len(uv) // 100_000)] - c, full_matrices=False)
    a = vt[0] if vt[0][np.argmax(np.abs(vt[0]))] > 0 else -vt[0]  # SVD's sign is arbitrary: along +e1 or +e2
    t = (uv - c) @ a
    lo, hi = np.quantile(t, [0.001, 0.999])
    edges = np.arange(lo, hi + step, step)
    idx = np.digitize(t, edges) - 1
    inr = (idx >= 0) & (idx < len(edges) - 1)
    idx, uvr = idx[inr], uv[inr]
    nb = len(edges) - 1
    cnt = np.bincount(idx, minlength=nb)
    cu = np.bincount(idx, weights=uvr[:, 0], minlength=nb)
    cv = np.bincount(idx, weights=uvr[:, 1], minlength=nb)
    ok = cnt > 20
    cu, cv = cu[ok] / cnt[ok], cv[ok] / cnt[ok]
    poly = np.outer(cu, e1) + np.outer(cv, e2) - floor.offset * floor.normal
    return _resample(poly, floor, step, smooth)


def _frame_coords(p: np.ndarray, floor: Plane, line: Centerline) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc length s, lateral offset lat (left +) and height h above the floor plane of each point."""
    n = floor.normal
    h = floor.height(p)
    q = p - np.outer(h, n)
    # nearest polyline vertex (the polyline is dense: step ≤ 0.25 m) by a KD-tree
    from scipy.spatial import cKDTree

    _, k = cKDTree(line.xyz).query(q)
    rel = q - line.xyz[k]
    t = line.tangent[k]
    s = line.s[k] + np.sum(rel * t, axis=1)
    left = np.cross(n, t)
    lat = np.sum(rel * left, axis=1)
    return s, lat, h


# ---------------------------------------------------------------------------- sections


@dataclass(frozen=True, kw_only=True)
class Section:
    """One cross-section: s along the axis, and the profile in (lateral, height above local floor)."""

    s: float
    width_m: float
    height_m: float
    area_m2: float  # excavated: to the rock, above the floor line, through debris on the floor
    clear_area_m2: float  # free: what the debris and blocks on the floor leave
    centre_offset_m: float  # lateral offset of the middle between the walls from the axis
    n_points: int  # map points in the slab itself
    coverage: float = 1.0  # share of the rock boundary (by angle) seen in the slab; the rest bridged from ±window
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)  # world point on the axis at the floor
    lateral: np.ndarray = field(repr=False)  # bin centres (m)
    roof: np.ndarray = field(repr=False)  # highest point per bin above the local floor line (m)
    floor_line: tuple[float, float] = (0.0, 0.0)  # local floor: height above the floor plane = a + b·lateral
    boundary: np.ndarray | None = field(default=None, repr=False)  # (K, 2) lateral, height: the area's polygon

    def to_dict(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k not in ("lateral", "roof", "boundary")}
        d["profile"] = {"lateral_m": np.round(self.lateral, 4).tolist(), "roof_m": np.round(self.roof, 4).tolist()}
        return d


def _local_outer(
    idx: np.ndarray, val: np.ndarray, ds: np.ndarray, nb: int, *, thickness: float, window: float, reach: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per bin, the outer surface at the station: (value, seen within the slab).

    WHY not the outermost point of a thin slab: a fused map has holes (the roof above a support
    beam, a wall behind a prop, a patch seen from one stop only), and where the slab has a hole
    the outermost point it holds is the obstruction, not the rock. So the points of a wider
    ``window`` along the axis take part: per bin and per ``thickness``-long piece of the window,
    the points within 5 cm of that piece's outermost one (the slab's surface, not what stands in
    front of it), among them those within ``reach`` of the window's outermost (the rock, not a
    beam 0.7 m in front of it); their mean weighted by a Gaussian in the distance to the station
    (σ = thickness/2). A slab with data decides alone; a hole is bridged by its nearest pieces.
    """
    npc = max(1, int(np.ceil(2 * window / thickness)))
    piece = np.clip(((ds + window) / (2 * window) * npc).astype(np.int64), 0, npc - 1)
    key = idx * npc + piece
    top_piece = np.full(nb * npc, -np.inf)
    np.maximum.at(top_piece, key, val)
    top = top_piece.reshape(nb, npc).max(axis=1)
    cand = (val > top_piece[key] - 0.05) & (val > top[idx] - reach)
    sig = 0.5 * thickness
    w = np.exp(-0.5 * (ds[cand] / sig) ** 2) + 1e-300
    num = np.bincount(idx[cand], weights=w * val[cand], minlength=nb)
    den = np.bincount(idx[cand], weights=w, minlength=nb)
    near = np.bincount(idx[cand & (np.abs(ds) <= thickness / 2)], minlength=nb) > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(den > 0, num / den, np.nan)
    return out, near


def _section(
    s0: float, ds: np.ndarray, lat: np.ndarray, h: np.ndarray, *, bin_width: float, thickness: float, window: float
) -> Section | None:
    """One station from the points within ``window`` of it (``ds``: their distance along the axis)."""
    slab = np.abs(ds) <= thickness / 2
    if slab.sum() < 50 and len(ds) < 200:
        return None
    # local floor h = a + b lat + c ds (cross slope, grade, floor waves): low points, positive
    # outliers dropped (the middle 80 % of the width only: walls reach below the floor in fused maps)
    l10, l90 = np.quantile(lat, [0.1, 0.9])
    h5 = np.quantile(h, 0.05)
    sel = (h < h5 + 0.15) & (lat > l10) & (lat < l90)
    if sel.sum() < 10:
        return None
    A = np.column_stack([np.ones(sel.sum()), lat[sel], ds[sel]])
    hh = h[sel]
    coef = np.linalg.lstsq(A, hh, rcond=None)[0]
    for _ in range(5):
        r = hh - A @ coef
        keep = np.abs(r) < max(0.01, 2.0 * np.std(r))
        if keep.sum() < 10:
            break
        A, hh = A[keep], hh[keep]
        coef = np.linalg.lstsq(A, hh, rcond=None)[0]
    hf = h - (coef[0] + coef[1] * lat + coef[2] * ds)
    if np.quantile(hf, 0.999) <= 0.2:
        return None
    # roof profile: per lateral bin, the highest surface at the station (walls: the points above
    # the floor band; the floor beyond the walls, as fused maps have, is not part of the section)
    up = hf > 0.1
    if up.sum() < 20:
        return None
    lo, hi = float(lat[up].min()), float(lat[up].max())
    nb = max(2, int(np.ceil((hi - lo) / bin_width)))
    edges = np.linspace(lo, hi, nb + 1)
    idx = np.clip(np.digitize(lat[up], edges) - 1, 0, nb - 1)
    roof, _ = _local_outer(idx, hf[up], ds[up], nb, thickness=thickness, window=window, reach=0.25)
    ok = np.isfinite(roof)
    centres = 0.5 * (edges[:-1] + edges[1:])
    roof = np.interp(centres, centres[ok], roof[ok])
    roof = np.maximum(ndimage.median_filter(roof, size=7, mode="nearest"), 0.0)
    H = float(roof.max())
    # the walls at mid height give the centre to look around from
    band = up & (np.abs(hf - H / 2) < max(0.05, 0.02 * H))
    lc = 0.5 * (float(lat[band].min()) + float(lat[band].max())) if band.sum() >= 2 else 0.5 * (lo + hi)
    area, clear, boundary, coverage = _polar_area(lat, hf, ds, lc, 0.5 * H, thickness=thickness, window=window)
    if boundary is None:
        return None
    wd = _crossings_at(boundary, 1, 0.5 * H)
    wl, wr = (float(wd.min()), float(wd.max())) if len(wd) >= 2 else (lo, hi)
    mid = 0.5 * (wl + wr)
    ht = _crossings_at(boundary, 0, mid)
    return Section(
        s=float(s0),
        width_m=wr - wl,
        height_m=float(ht.max()) if len(ht) else H,
        area_m2=area,
        clear_area_m2=clear,
        centre_offset_m=mid,
        n_points=int(slab.sum()),
        coverage=coverage,
        lateral=centres,
        roof=roof,
        floor_line=(float(coef[0]), float(coef[1])),
        boundary=boundary,
    )


def _crossings_at(poly: np.ndarray, axis: int, value: float) -> np.ndarray:
    """Where the closed polygon ``poly`` (K, 2) crosses ``poly[:, axis] == value``: the other coordinate."""
    a = poly[:, axis] - value
    b = np.roll(a, -1)
    k = np.nonzero((a <= 0) != (b <= 0))[0]
    o = 1 - axis
    p, q = poly[k, o], np.roll(poly[:, o], -1)[k]
    t = a[k] / (a[k] - b[k])
    return p + t * (q - p)


def _polar_area(
    lat: np.ndarray,
    hf: np.ndarray,
    ds: np.ndarray,
    lc: float,
    hc: float,
    *,
    thickness: float,
    window: float,
    nbins: int = 360,
) -> tuple[float, float, np.ndarray | None, float]:
    """Areas above the floor line (hf = 0) inside the section boundary seen from (lc, hc):
    excavated (to the rock, through what lies on the floor) and clear (what is free), the
    clear boundary polygon, and the share of the rock boundary (by angle) the slab itself saw.

    The boundary radius per angular bin is the outer surface at the station (:func:`_local_outer`,
    so props in front of the wall, a beam under the roof and the holes of a fused map do not
    pull it in); rays pointing down end on the floor line. A rough wall is followed, not
    enveloped, which a column-by-column integral would do.
    """
    dl, dh = lat - lc, hf - hc
    th = np.arctan2(dh, dl)
    r = np.hypot(dl, dh)
    idx = np.clip(((th + np.pi) / (2 * np.pi) * nbins).astype(np.int64), 0, nbins - 1)
    # floor points count only between the walls (fused maps run the floor under them); with
    # them, props in front of the lower corners do not cut the corners off
    low = (hf > 0.05) & (hf < 0.3)
    wl, wr = (lat[low].min(), lat[low].max()) if low.sum() >= 2 else (-np.inf, np.inf)
    above = (hf > 0.03) | ((hf > -0.03) & (lat > wl) & (lat < wr))
    rb, near = _local_outer(idx[above], r[above], ds[above], nbins, thickness=thickness, window=window, reach=0.25)
    tc = -np.pi + (np.arange(nbins) + 0.5) * 2 * np.pi / nbins
    with np.errstate(divide="ignore", invalid="ignore"):
        r_floor = np.where(np.sin(tc) < 0, hc / -np.sin(tc), np.inf)
    r_all = np.where(np.isfinite(rb), np.minimum(rb, r_floor), np.nan)
    ok = np.isfinite(r_all)
    if ok.sum() < 8:
        return float("nan"), float("nan"), None, 0.0
    r_all = np.interp(tc, tc[ok], r_all[ok], period=2 * np.pi)
    # an isolated short bin is a support seen where the rock behind it has no points: drop it
    r_all = ndimage.median_filter(r_all, size=7, mode="wrap")
    on_floor = r_all >= r_floor - 0.02
    r_all = np.minimum(r_all, r_floor)
    # the excavated section ignores what lies on the floor between the walls (debris, blocks):
    # rays that meet the floor line inside the walls' feet end there
    bh = hc + r_all * np.sin(tc)
    bl = lc + r_all * np.cos(tc)
    feet = (bh > 0.05) & (bh < 0.5)
    r_rock = r_all
    if feet.sum() >= 2:
        xf = lc + r_floor * np.cos(tc)
        inside = (np.sin(tc) < 0) & (xf > bl[feet].min()) & (xf < bl[feet].max())
        r_rock = np.where(inside, r_floor, r_all)
    ring = lambda r: 0.5 * np.sum(r * np.roll(r, -1)) * np.sin(2 * np.pi / nbins)  # noqa: E731
    rock = ~on_floor
    coverage = float(np.mean(near[rock])) if rock.any() else 0.0
    return float(ring(r_rock)), float(ring(r_all)), np.column_stack([bl, bh]), coverage


def cross_sections(
    points: np.ndarray,
    floor: Plane,
    line: Centerline,
    *,
    spacing: float = 1.0,
    thickness: float = 0.05,
    window: float = 0.5,
    min_coverage: float = 0.25,
    bin_width: float = 0.02,
    start: float = 0.0,
    coords: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> list[Section]:
    """Sections every ``spacing`` m from ``start`` along the axis (stations with too few points are skipped).

    Each is the slab ``thickness`` thick at its station; points up to ``window`` away along the
    axis bridge the slab's holes (see :func:`_local_outer`), and ``Section.coverage`` says how
    much of the boundary the slab saw itself; a station whose slab saw less than
    ``min_coverage`` of it (behind the first view, past the last), or where the map ends within
    half a window (the face, the far end of the scans), is not measured.
    """
    if spacing <= 0 or thickness <= 0 or window < thickness / 2:
        raise InputDataError(
            f"cross_sections: expected spacing > 0, thickness > 0 and window >= thickness/2, "
            f"got {spacing}, {thickness}, {window}"
        )
    p = _points(points)
    s, lat, h = coords if coords is not None else _frame_coords(p, floor, line)
    out = []
    order = np.argsort(s)
    ss = s[order]
    for s0 in np.arange(start, line.length + 1e-9, spacing):
        i0, i1 = np.searchsorted(ss, [s0 - window, s0 + window])
        if i1 - i0 < 10 or ss[i0] > s0 - window / 2 or ss[i1 - 1] < s0 + window / 2:
            continue  # the map ends inside this station's window (e.g. at the face): no section
        k = order[i0:i1]
        sec = _section(float(s0), s[k] - s0, lat[k], h[k], bin_width=bin_width, thickness=thickness, window=window)
        if sec is not None and sec.coverage >= min_coverage:
            c, _ = line.at(float(s0))
            out.append(replace(sec, centre=(float(c[0]), float(c[1]), float(c[2]))))
    return out


# ---------------------------------------------------------------------------- debris


@dataclass(frozen=True, kw_only=True)
class FloorObject:
    """Something standing on the floor (a debris pile, a fallen block): its volume above the floor."""

    index: int
    centre: tuple[float, float, float]  # world, on the floor under the object
    volume_m3: float
    footprint_m2: float  # where it stands > 2 cm above the estimated floor
    max_height_m: float
    volume_sigma_m3: float | None = None  # 1σ from the floor hidden under it (None: plane fallback)
    unseen_fraction: float = 0.0  # of its footprint grown by 0.2 m, what no frame saw (a pile's back): filled
    filled_volume_m3: float = 0.0  # of volume_m3, what those filled cells hold: guessed, not measured
    s: float | None = None  # along the axis, when an axis is known
    offset: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True, kw_only=True, eq=False)
class PileGrid:
    """The height-map cells behind one :class:`FloorObject`'s volume (``debris_piles(grids=...)``).

    WHY: a volume is one number; benches with a known world split its error into the floor
    under the pile, the seen surface, the filled unseen cells and what lies outside the
    region. Heights (m) are above the map's floor plane; cell (i, j) is centred at
    ``origin + (i + ½, j + ½)·cell`` in the plane's (e1, e2) coordinates.
    """

    index: int  # of the FloorObject
    plane: Plane
    origin: np.ndarray  # (2,) in-plane coordinates of cell (0, 0)'s corner, m
    cell: float
    height: np.ndarray  # mean map height per cell, NaN where no point fell (or a wall/prop)
    filled: np.ndarray  # the heights integrated: unseen cells take their nearest seen neighbour's
    floor: np.ndarray  # the floor under the object (kriged), plane elsewhere
    footprint: np.ndarray  # bool: cells min_height above the floor, the object proper
    region: np.ndarray  # bool: the footprint grown by 0.2 m, what the volume sums over

    def world_points(self, heights: np.ndarray | None = None) -> np.ndarray:
        """World points (*grid shape*, 3) of the cell centres at ``heights`` (default: on the plane)."""
        e1, e2 = self.plane.basis()
        ii, jj = np.indices(self.height.shape)
        u = self.origin[0] + (ii + 0.5) * self.cell
        v = self.origin[1] + (jj + 0.5) * self.cell
        h = np.zeros(u.shape) if heights is None else np.asarray(heights, dtype=float)
        n = self.plane.normal
        return u[..., None] * e1 + v[..., None] * e2 + (h - self.plane.offset)[..., None] * n


def _heightmap(uv: np.ndarray, h: np.ndarray, cell: float):
    lo = uv.min(axis=0) - 2 * cell
    ij = np.floor((uv - lo) / cell).astype(np.int64)
    shape = tuple(int(x) + 3 for x in ij.max(axis=0))
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    size = shape[0] * shape[1]
    cnt = np.bincount(flat, minlength=size).reshape(shape)
    sm = np.bincount(flat, weights=h, minlength=size).reshape(shape)
    hmin = np.full(size, np.inf)
    hmax = np.full(size, -np.inf)
    np.minimum.at(hmin, flat, h)
    np.maximum.at(hmax, flat, h)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(cnt > 0, sm / np.maximum(cnt, 1), np.nan)
    return lo, mean, cnt, hmin.reshape(shape), hmax.reshape(shape)


def _floor_under(
    H: np.ndarray,
    floor_cells: np.ndarray,
    comp: np.ndarray,
    region: np.ndarray,
    cell: float,
    *,
    method: str = "kriging",
    ring_out: float = 0.45,
    cond_out: float = 0.8,
    fit_out: float = 1.5,
    max_fit: int = 1500,
) -> tuple[np.ndarray, float | None]:
    """The floor height under an object, and the 1σ of the volume error it implies (m³).

    WHY a σ: a real (and the simulated) roadway floor has bumps of ~1 cm over 0.3–2 m, and
    the part hidden under a pile is what its volume is measured against, yet no map sees it.
    ``method="plane"``: least-squares plane through the floor ring ``ring_out`` around the
    object. ``method="kriging"``: universal kriging (linear trend, exponential covariance)
    from the floor within ``cond_out``. Either way the floor's covariance (sill, correlation
    length, nugget) is estimated from the map's own visible floor within ``fit_out`` of the
    object, and σ is the error standard deviation of Σ floor over the footprint for that
    estimator's weights. σ is None when there is too little floor to estimate the covariance.
    """
    from scipy.linalg import cho_factor, cho_solve
    from scipy.optimize import curve_fit

    ii, jj = np.indices(H.shape)
    dist = ndimage.distance_transform_edt(~comp) * cell
    ring = floor_cells & (dist < ring_out)
    if ring.sum() < 6:
        ring = floor_cells & (dist < cond_out)
    cond = floor_cells & (dist < cond_out) if method == "kriging" else ring
    fit = floor_cells & (dist < fit_out)
    Xr = np.column_stack([ii[region], jj[region]]) * cell
    Fr = np.column_stack([np.ones(len(Xr)), Xr])
    Xc = np.column_stack([ii[cond], jj[cond]]) * cell
    zc = H[cond]
    F = np.column_stack([np.ones(len(Xc)), Xc])

    # the plane (also the fallback and the fill outside the footprint), with two outlier passes
    keep = np.ones(len(zc), bool)
    coef = np.linalg.lstsq(F, zc, rcond=None)[0]
    for _ in range(2):
        res = zc - F @ coef
        keep = np.abs(res) < max(0.01, 2.5 * np.std(res))
        coef = np.linalg.lstsq(F[keep], zc[keep], rcond=None)[0]
    base = coef[0] + coef[1] * ii * cell + coef[2] * jj * cell

    # covariance of the floor's residual to a plane, from its semivariogram
    cov_ok = fit.sum() >= 60
    if cov_ok:
        X = np.column_stack([ii[fit], jj[fit]]) * cell
        z = H[fit]
        A = np.column_stack([np.ones(len(X)), X])
        r = z - A @ np.linalg.lstsq(A, z, rcond=None)[0]
        k = np.random.default_rng(0).choice(len(X), min(len(X), max_fit), replace=False)
        D = np.linalg.norm(X[k, None] - X[None, k], axis=2).ravel()
        G = (0.5 * (r[k, None] - r[None, k]) ** 2).ravel()
        edges = np.arange(cell, fit_out, cell)
        bi = np.digitize(D, edges)
        cnt = np.bincount(bi, minlength=len(edges) + 1)[1:-1]
        gam = np.bincount(bi, weights=G, minlength=len(edges) + 1)[1:-1] / np.maximum(cnt, 1)
        hc = 0.5 * (edges[1:] + edges[:-1])
        ok = cnt >= 50
        var = float(np.var(r))
        cov_ok = ok.sum() >= 5 and var > 0
    if cov_ok:
        try:
            (sill, L, nug), _ = curve_fit(
                lambda h, sill, L, nug: nug + sill * (1.0 - np.exp(-h / L)),
                hc[ok],
                gam[ok],
                p0=[var, 0.3, 0.05 * var],
                bounds=([0, cell, 0], [4 * var, 3.0, 2 * var]),
            )
        except (RuntimeError, ValueError):
            cov_ok = False
    if not cov_ok:
        return base, None
    nug = max(nug, 1e-4 * sill, 1e-12)

    def cov(a, b):
        return sill * np.exp(-np.linalg.norm(a[:, None] - b[None], axis=2) / L)

    kr_one = cov(Xc, Xr).sum(axis=1)  # Σ over the footprint of cov(cond cell, footprint cell)
    K = cov(Xc, Xc) + nug * np.eye(len(Xc))
    if method == "kriging":
        cf = cho_factor(K)
        KiF = cho_solve(cf, F)
        B = np.linalg.solve(F.T @ KiF, KiF.T)  # trend estimate: beta = B @ zc
        beta = B @ zc
        w = cho_solve(cf, zc - F @ beta)
        base[region] = Fr @ beta + cov(Xr, Xc) @ w
        # footprint sum = lam @ zc with lam = (Fr B + k_rc K^-1 (I - F B))^T 1; F^T lam = Fr^T 1
        ki = cho_solve(cf, kr_one)
        lam = B.T @ Fr.sum(axis=0) + ki - B.T @ (F.T @ ki)
    elif method == "plane":
        Fk = F[keep]
        lam = np.zeros(len(zc))
        lam[keep] = Fk @ np.linalg.solve(Fk.T @ Fk, Fr.sum(axis=0))
    else:
        raise InputDataError(f"debris: floor method must be 'plane' or 'kriging', got {method!r}")
    v = float(cov(Xr, Xr).sum()) - 2.0 * float(lam @ kr_one) + float(lam @ K @ lam)
    return base, float(np.sqrt(max(v, 0.0)) * cell * cell)


def debris_piles(
    points: np.ndarray,
    floor: Plane,
    *,
    line: Centerline | None = None,
    cell: float = 0.05,
    min_height: float = 0.05,
    min_footprint: float = 0.05,
    max_height: float = 1.5,
    tall_spread: float = 0.25,
    floor_method: str = "kriging",
    grids: list[PileGrid] | None = None,
) -> list[FloorObject]:
    """Objects on the floor and their volumes (m³) above it.

    Height map over the floor plane (mean height of the points below ``max_height`` per
    ``cell``); cells whose points span more than ``tall_spread`` are walls/props and are left
    out. Objects are cells ``min_height`` above a coarse floor (0.5 m block floor, grey-opened
    over 2.5 m so piles vanish from it). Each object's volume is Σ (height − local floor) ×
    cell² over its footprint grown by 0.2 m (so the thin rim under the threshold counts),
    with the local floor under it kriged from the visible floor around it (:func:`_floor_under`;
    its 1σ is ``volume_sigma_m3``); empty cells inside take their nearest neighbour's height
    (``unseen_fraction`` says how much of the grown footprint that is, ``filled_volume_m3`` how much
    of the volume they hold: the nearest seen cell is usually higher, so this part tends to be
    too large, while the unseen rim beyond the grown footprint is left out). An object must stand
    ``min_height`` above that local floor over at least ``min_footprint``: a broad floor bump
    that only rises above the coarse floor is not one. Pass a list as ``grids`` to get each
    object's cells as a :class:`PileGrid`.
    """
    p = _points(points)
    h = floor.height(p)
    sel = (h > -0.3) & (h < max_height)
    if sel.sum() < 10:
        raise MeasurementError("debris: fewer than 10 map points near the floor")
    e1, e2 = floor.basis()
    q = p[sel]
    uv = np.column_stack([q @ e1, q @ e2])
    lo, hm, cnt, hmin, hmax = _heightmap(uv, h[sel], cell)
    tall = ndimage.binary_dilation((hmax - hmin) > tall_spread, iterations=2)
    valid = (cnt > 0) & ~tall
    # coarse floor: 0.5 m blocks, low percentile, grey opening over 2.5 m, back to cells
    b = max(1, round(0.5 / cell))
    H = np.where(valid, hm, np.nan)
    pad = (-H.shape[0] % b, -H.shape[1] % b)
    Hb = np.pad(H, ((0, pad[0]), (0, pad[1])), constant_values=np.nan)
    blocks = (
        Hb.reshape(Hb.shape[0] // b, b, Hb.shape[1] // b, b)
        .transpose(0, 2, 1, 3)
        .reshape(Hb.shape[0] // b, Hb.shape[1] // b, -1)
    )
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            bf = np.nanpercentile(blocks, 30, axis=2)
    bok = np.isfinite(bf)
    if not bok.any():
        raise MeasurementError("debris: no floor cells found in the map")
    ind = ndimage.distance_transform_edt(~bok, return_distances=False, return_indices=True)
    bf = bf[tuple(ind)]
    bf = ndimage.grey_opening(bf, size=(5, 5))
    coarse = np.kron(bf, np.ones((b, b)))[: H.shape[0], : H.shape[1]]
    coarse = ndimage.uniform_filter(coarse, size=b)
    cand = valid & (H - coarse > min_height)
    labels, _ = ndimage.label(cand, structure=np.ones((3, 3)))
    grow = max(1, round(0.2 / cell))
    ring_out = max(grow + 1, round(0.45 / cell))
    # fill empty cells (occlusions) from their nearest valid neighbour for the integration
    ind = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    Hf = np.where(valid, H, H[tuple(ind)]) if valid.any() else H
    out: list[FloorObject] = []
    objs = ndimage.find_objects(labels)
    ii, jj = np.indices(H.shape)
    for lab, sl in enumerate(objs, start=1):
        if sl is None:
            continue
        comp = labels == lab
        if comp.sum() * cell * cell < min_footprint:
            continue
        region = ndimage.binary_dilation(comp, iterations=grow) & ~tall
        ring = ndimage.binary_dilation(comp, iterations=ring_out) & ~ndimage.binary_dilation(comp, iterations=grow)
        ring &= valid & ~cand
        if ring.sum() < 6:
            continue
        floor_cells = valid & ~ndimage.binary_dilation(cand, iterations=grow)
        base, sigma = _floor_under(H, floor_cells, comp, region, cell, method=floor_method)
        rel = Hf - base
        if np.count_nonzero(rel[comp] >= min_height) * cell * cell < min_footprint:
            continue  # a floor bump the coarse floor did not follow: not min_height above the floor around it
        vol = float(np.sum(rel[region]) * cell * cell)
        w = np.clip(rel[comp], 0, None)
        ci = float(np.sum(ii[comp] * w) / max(w.sum(), 1e-12))
        cj = float(np.sum(jj[comp] * w) / max(w.sum(), 1e-12))
        uvc = lo + (np.array([ci, cj]) + 0.5) * cell
        zc = float(base[round(ci), round(cj)])
        world = uvc[0] * e1 + uvc[1] * e2 + (zc - floor.offset) * floor.normal
        s_ax = off = None
        if line is not None:
            s_arr, l_arr, _ = _frame_coords(world[None, :], floor, line)
            s_ax, off = float(s_arr[0]), float(l_arr[0])
        if grids is not None:
            grids.append(
                PileGrid(
                    index=len(out),
                    plane=floor,
                    origin=lo,
                    cell=cell,
                    height=H,
                    filled=Hf,
                    floor=base,
                    footprint=comp,
                    region=region,
                )
            )
        out.append(
            FloorObject(
                index=len(out),
                centre=(float(world[0]), float(world[1]), float(world[2])),
                volume_m3=vol,
                volume_sigma_m3=sigma,
                footprint_m2=float(np.count_nonzero(region & (rel > 0.02)) * cell * cell),
                max_height_m=float(rel[comp].max()),
                unseen_fraction=float(np.count_nonzero(region & ~valid) / max(1, np.count_nonzero(region))),
                filled_volume_m3=float(np.sum(rel[region & ~valid]) * cell * cell),
                s=s_ax,
                offset=off,
            )
        )
    return out


def depth_to_points(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Pinhole back-projection of a depth image (metres, 0 = invalid) to camera-frame points (N, 3)."""
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise InputDataError(f"depth: expected a 2-D depth image in metres, got shape {d.shape}")
    v, u = np.nonzero(np.isfinite(d) & (d > 0))
    z = d[v, u]
    return np.column_stack([(u - cx) / fx * z, (v - cy) / fy * z, z])


def volume_from_depth(
    depth: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    floor_in_camera: Plane,
    *,
    cell: float = 0.02,
    min_height: float = 0.03,
) -> list[FloorObject]:
    """Per-frame check: objects and volumes above the floor seen in ONE depth frame.

    The depth map is back-projected with the pinhole model and integrated as a height map
    over the given floor plane (in the camera frame, normal pointing up, away from the floor).
    A single view only sees the near side of a pile: the hidden back side is filled from the
    nearest visible cells, so expect an over- or under-estimate that the fused map avoids.
    """
    pts = depth_to_points(depth, fx, fy, cx, cy)
    return debris_piles(pts, floor_in_camera, cell=cell, min_height=min_height)


# ---------------------------------------------------------------------------- clearance


@dataclass(frozen=True, kw_only=True)
class Clearance:
    """Per station: lowest overhead point over the corridor, nearest structure left and right of the axis."""

    s: np.ndarray
    overhead_m: np.ndarray  # nan where nothing was seen overhead
    left_m: np.ndarray
    right_m: np.ndarray

    def summary(self) -> dict:
        def worst(a):
            if not np.isfinite(a).any():
                return {"min_m": None, "at_s_m": None}
            k = int(np.nanargmin(a))
            return {"min_m": float(a[k]), "at_s_m": float(self.s[k])}

        return {"overhead": worst(self.overhead_m), "left": worst(self.left_m), "right": worst(self.right_m)}


def clearance(
    points: np.ndarray,
    floor: Plane,
    line: Centerline,
    *,
    spacing: float = 0.25,
    corridor_width: float = 1.0,
    body_height: float = 1.2,
    end_margin: float = 0.25,
    coords: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> Clearance:
    """Clearance to the roof supports, props and walls along the axis.

    Overhead: the lowest point higher than ``body_height`` within ±corridor/2 of the axis
    (roof, arch sets, hanging cables). Left/right: the nearest point between 0.1 m and
    ``body_height`` above the floor, measured laterally from the axis (props, walls, blocks).
    Stations within ``end_margin`` of either end of the map along the axis are NaN: there the
    map ends across the axis (the face, the far end of the scans), which is not a clearance.
    """
    p = _points(points)
    s, lat, h = coords if coords is not None else _frame_coords(p, floor, line)
    stations = np.arange(0.0, line.length + 1e-9, spacing)
    k = np.clip(np.round(s / spacing).astype(np.int64), 0, len(stations) - 1)
    inside = np.abs(s - stations[k]) <= spacing / 2
    over = inside & (np.abs(lat) <= corridor_width / 2) & (h > body_height)
    side = inside & (h > 0.1) & (h < body_height)
    n = len(stations)
    oh = np.full(n, np.inf)
    np.minimum.at(oh, k[over], h[over])
    lm = np.full(n, np.inf)
    np.minimum.at(lm, k[side & (lat > 0)], lat[side & (lat > 0)])
    rm = np.full(n, np.inf)
    np.minimum.at(rm, k[side & (lat < 0)], -lat[side & (lat < 0)])
    ends = (stations < s.min() + end_margin) | (stations > s.max() - end_margin)
    fix = lambda a: np.where(np.isfinite(a) & ~ends, a, np.nan)  # noqa: E731
    return Clearance(s=stations, overhead_m=fix(oh), left_m=fix(lm), right_m=fix(rm))


# ---------------------------------------------------------------------------- all together


@dataclass(frozen=True, kw_only=True)
class MeasureConfig:
    """Settings of :func:`measure_tunnel`."""

    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    section_spacing: float = 1.0
    section_thickness: float = 0.05
    section_window: float = 0.5  # m along the axis that may bridge a slab's holes
    cell: float = 0.05
    corridor_width: float = 1.0
    body_height: float = 1.2


@dataclass(frozen=True, kw_only=True)
class TunnelMeasurements:
    floor: Plane
    line: Centerline
    sections: list[Section]
    objects: list[FloorObject]
    clearance: Clearance

    def to_dict(self) -> dict:
        return {
            "format": "tunnelbot-measurements/1",
            "units": {"length": "m", "area": "m^2", "volume": "m^3"},
            "floor": self.floor.to_dict(),
            "axis_length_m": self.line.length,
            "sections": [s.to_dict() for s in self.sections],
            "floor_objects": [o.to_dict() for o in self.objects],
            "clearance": {
                **self.clearance.summary(),
                "s_m": np.round(self.clearance.s, 3).tolist(),
                "overhead_m": [None if not np.isfinite(x) else round(float(x), 4) for x in self.clearance.overhead_m],
                "left_m": [None if not np.isfinite(x) else round(float(x), 4) for x in self.clearance.left_m],
                "right_m": [None if not np.isfinite(x) else round(float(x), 4) for x in self.clearance.right_m],
            },
        }


def measure_tunnel(
    points: np.ndarray, *, path: np.ndarray | None = None, config: MeasureConfig | None = None
) -> TunnelMeasurements:
    """Floor, axis, sections, floor objects and clearance of a map (points (N, 3), metres)."""
    cfg = config or MeasureConfig()
    p = _canonical(_points(points, "map"))  # the same map in any point order gives the same numbers
    floor = fit_floor(p, cfg.up)
    line = centerline(p, floor, path=path)
    coords = _frame_coords(p, floor, line)
    secs = cross_sections(
        p,
        floor,
        line,
        spacing=cfg.section_spacing,
        thickness=cfg.section_thickness,
        window=cfg.section_window,
        coords=coords,
    )
    objs = debris_piles(p, floor, line=line, cell=cfg.cell)
    clr = clearance(p, floor, line, corridor_width=cfg.corridor_width, body_height=cfg.body_height, coords=coords)
    return TunnelMeasurements(floor=floor, line=line, sections=secs, objects=objs, clearance=clr)
