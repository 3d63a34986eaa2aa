"""Cross-sections of the roadway every ``spacing`` metres along its axis.

Each is a thin slab across the axis: the local floor line (cross slope, grade), the roof
profile as the highest surface per lateral bin, the boundary seen from the middle of the
section as the outer surface per angle (props, beams and what lies on the floor stand in
front of it), holes of the slab bridged from the map up to ``window`` along the axis; area
above the floor line (excavated, and clear of debris), width at mid height, height at the
middle between the walls — the definitions the simulated world's truth uses — and the
coverage: how much of the boundary the slab saw itself.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np
from scipy import ndimage

from .axis import Centerline, frame_coords
from .errors import InputDataError
from .floor import Plane, map_points

__all__ = ["Section", "cross_sections"]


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
    p = map_points(points)
    s, lat, h = coords if coords is not None else frame_coords(p, floor, line)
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
