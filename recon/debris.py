"""Debris and other objects on the floor: their volumes above it, and matching them with a known truth.

A height map over the floor plane (the 001 source's depth-map volume idea: Σ height × cell
area); objects are found against a coarse floor, each integrated over its footprint against
the floor under it predicted by kriging from the visible floor around it (the floor's bumps
continue under a pile; a plane through the ring misses them). :func:`volume_from_depth` does
the same from one depth frame as a per-frame check. :func:`match_debris` pairs what was found
with the piles a world's truth holds, the one way the demo, the report and the benches do it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage

from .axis import Centerline, frame_coords
from .errors import InputDataError
from .floor import MeasurementError, Plane, map_points
from .pointcloud import CameraIntrinsics, CloudConfig, depth_to_points, ray_table

__all__ = ["FloorObject", "PileGrid", "debris_piles", "match_debris", "volume_from_depth"]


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
    p = map_points(points)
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
            s_arr, l_arr, _ = frame_coords(world[None, :], floor, line)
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
    d = np.asarray(depth)
    if d.ndim != 2:
        raise InputDataError(f"depth: expected a 2-D depth image in metres, got shape {d.shape}")
    rays = ray_table(CameraIntrinsics(width=d.shape[1], height=d.shape[0], fx=fx, fy=fy, cx=cx, cy=cy))
    every = CloudConfig(min_depth=0.0, max_depth=np.inf)  # every finite depth > 0
    pts = depth_to_points(d, rays, every, stride=1, scale=1.0)
    return debris_piles(pts, floor_in_camera, cell=cell, min_height=min_height)


def match_debris(
    found: Sequence[Sequence[float] | None], truth: Sequence[Sequence[float] | None], radius: float = 0.8
) -> list[tuple[int, float] | None]:
    """Pair found floor objects with true piles by the horizontal (x, y) distance of their centres.

    Each true centre in turn takes the nearest found centre not taken yet within ``radius`` m:
    per true pile, ``(index into found, distance m)``, or None when nothing was found there.
    WHY one matcher: the demo's summary, the report's table and the benches must agree on
    which pile was found; a centre of None matches nothing.
    """
    taken: set[int] = set()
    out: list[tuple[int, float] | None] = []
    for c in truth:
        best, bd = None, radius
        if c is not None:
            for i, o in enumerate(found):
                if i in taken or o is None:
                    continue
                d = math.hypot(o[0] - c[0], o[1] - c[1])
                if d < bd:
                    best, bd = i, d
        if best is None:
            out.append(None)
        else:
            taken.add(best)
            out.append((best, bd))
    return out
