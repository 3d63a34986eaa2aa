"""The inspection report: one HTML page with PNG figures, built from a reconstruction output directory.

Reads (see the reconstruction output contract): ``map.ply`` (colored points), ``trajectory.tum``,
``trajectory_before.tum``, ``odometry.tum``, ``groundtruth.tum``, ``metrics.json``,
``samples/*.png|jpg`` and ``truth.json``. Every input but the map or a trajectory is optional:
a missing one leaves its section out with a note. Writes ``measurements.json``,
``figures/*.png`` and ``report.html`` (into the same directory unless told otherwise).
"""

from __future__ import annotations

import html
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from . import enhance
from .axis import frame_coords
from .debris import FloorObject, match_debris
from .depth_filter import MRFDenoiser, describe_depth_filter
from .errors import InputDataError, ReconError
from .levelling import describe_levelling
from .measure import MeasureConfig, TunnelMeasurements, measure_tunnel
from .metrics import describe_survey
from .pivots import describe_pivot_turn
from .tilt_bias import describe_tilt_bias
from .trajectory import read_tum

__all__ = ["ReportInputs", "build_report", "read_recon_dir"]

log = logging.getLogger(__name__)

TRAJ_FILES = {
    "trajectory.tum": "final",
    "trajectory_before.tum": "before pose graph",
    "odometry.tum": "odometry prior",
    "groundtruth.tum": "ground truth",
}


def _tum_rows(path: Path) -> np.ndarray:
    """A TUM trajectory as (N, 8) rows ``t x y z qx qy qz qw`` (the project's one reader, strict); no poses: (0, 8)."""
    from scipy.spatial.transform import Rotation

    if not any(s.strip() and not s.lstrip().startswith("#") for s in path.read_text(encoding="utf-8").splitlines()):
        return np.zeros((0, 8))
    tr = read_tum(path)
    return np.column_stack([tr.times, tr.positions, Rotation.from_matrix(tr.poses[:, :3, :3]).as_quat()])


@dataclass
class ReportInputs:
    """What was found in a reconstruction directory (None / empty where absent)."""

    root: Path
    points: np.ndarray | None = None
    colors: np.ndarray | None = None
    trajectories: dict[str, np.ndarray] = field(default_factory=dict)
    metrics: dict | None = None
    truth: dict | None = None
    color_samples: list[Path] = field(default_factory=list)
    depth_samples: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def read_recon_dir(root: str | Path) -> ReportInputs:
    """Collect the inputs; raise a one-line ReconError if ``root`` is not a reconstruction at all."""
    root = Path(root)
    if not root.is_dir():
        raise InputDataError(f"{root}: not a directory; expected a reconstruction output directory")
    if not (root / "map.ply").exists() and not (root / "trajectory.tum").exists():
        raise InputDataError(
            f"{root}: not a reconstruction output directory: expected map.ply or trajectory.tum "
            "(as written by `tunnelbot reconstruct`)"
        )
    ins = ReportInputs(root=root)
    if (root / "map.ply").exists():
        import open3d as o3d

        pc = o3d.io.read_point_cloud(str(root / "map.ply"))
        pts = np.asarray(pc.points)
        if len(pts) == 0:
            ins.notes.append("map.ply has no points: map figures and measurements are omitted.")
        else:
            ins.points = pts
            ins.colors = np.asarray(pc.colors) if pc.has_colors() else None
    else:
        ins.notes.append("no map.ply: the aerial view, cross-sections and debris volumes are omitted.")
    for name, label in TRAJ_FILES.items():
        p = root / name
        if p.exists():
            t = _tum_rows(p)
            if len(t):
                ins.trajectories[label] = t
    if "ground truth" not in ins.trajectories:
        ins.notes.append("no groundtruth.tum: the trajectory is shown without ground truth.")
    for name in ("metrics.json", "truth.json"):
        p = root / name
        if p.exists():
            try:
                setattr(ins, name.split(".")[0], json.loads(p.read_text()))
            except json.JSONDecodeError as err:
                raise InputDataError(f"{p}: expected JSON: {err}") from err
    if ins.metrics is None:
        ins.notes.append("no metrics.json: the run's metrics table is omitted.")
    samples = root / "samples"
    if samples.is_dir():
        files = sorted(p for p in samples.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        ins.depth_samples = [p for p in files if "depth" in p.name.lower()]
        ins.color_samples = [p for p in files if p not in ins.depth_samples]
    if not ins.color_samples:
        ins.notes.append("no color samples in samples/: the image-enhancement comparison is omitted.")
    return ins


# ---------------------------------------------------------------------------- figures


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return path


def _fig_aerial(ins: ReportInputs, m: TunnelMeasurements | None, path: Path, cell: float = 0.03) -> Path:
    """Top view of the map (the primary source's Fig. 8(d)): color from above, height as a shaded inset."""
    plt = _plt()
    p = ins.points
    if m is not None:
        e1, e2 = m.floor.basis()
        h = m.floor.height(p)
    else:
        e1, e2 = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
        h = p[:, 2] - np.quantile(p[:, 2], 0.02)
    uv = np.column_stack([p @ e1, p @ e2])
    lo = uv.min(axis=0)
    ij = np.floor((uv - lo) / cell).astype(np.int64)
    shape = tuple(ij.max(axis=0) + 1)
    # keep what an observer looking down sees below the roof: the floor, piles, props (h < 1.8 m)
    below = h < min(1.8, np.quantile(h, 0.9))
    flat = ij[below, 0] * shape[1] + ij[below, 1]
    hmap = np.full(shape[0] * shape[1], np.nan)
    order = np.argsort(h[below])
    hmap[flat[order]] = h[below][order]  # the highest point below the cut wins
    hmap = hmap.reshape(shape)
    extent = [lo[1], lo[1] + shape[1] * cell, lo[0], lo[0] + shape[0] * cell]
    span = np.ptp(uv, axis=0)
    wide = span[0] > span[1]
    fig, ax = plt.subplots(figsize=(12, 4.5) if wide else (6, 10))
    img = hmap.T if wide else hmap
    ext = [extent[2], extent[3], extent[0], extent[1]] if wide else extent
    im = ax.imshow(img, origin="lower", extent=ext, cmap="terrain", interpolation="nearest", vmin=-0.05,
                   vmax=max(0.5, float(np.nanquantile(hmap, 0.99))))  # fmt: skip
    fig.colorbar(im, ax=ax, label="height above floor (m)", shrink=0.8)
    proj = (lambda q: (q @ e1, q @ e2)) if wide else (lambda q: (q @ e2, q @ e1))
    styles = {"final": "r-", "ground truth": "k--", "odometry prior": "b:", "before pose graph": "m-."}
    for label, t in ins.trajectories.items():
        a, b = proj(t[:, 1:4])
        ax.plot(a, b, styles.get(label, "-"), lw=1.2, label=f"trajectory ({label})")
    if m is not None:
        for o in m.objects:
            a, b = proj(np.asarray(o.centre))
            ax.annotate(f"#{o.index}: {o.volume_m3:.3f} m³", (a, b), color="k", fontsize=8,
                        xytext=(5, 8), textcoords="offset points",
                        bbox={"boxstyle": "round", "fc": "w", "alpha": 0.7})  # fmt: skip
    ax.set_xlabel("floor-plane axis 1 (m)" if wide else "floor-plane axis 2 (m)")
    ax.set_ylabel("floor-plane axis 2 (m)" if wide else "floor-plane axis 1 (m)")
    ax.set_title("Aerial view of the map (below the roof; colour = height above the fitted floor)")
    ax.set_aspect("equal")
    if ins.trajectories:
        ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def _fig_trajectory(ins: ReportInputs, path: Path) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    styles = {"final": "r-", "ground truth": "k--", "odometry prior": "b:", "before pose graph": "m-."}
    for label, t in ins.trajectories.items():
        axes[0].plot(t[:, 1], t[:, 2], styles.get(label, "-"), label=label)
        axes[1].plot(t[:, 0] - t[0, 0], t[:, 3], styles.get(label, "-"), label=label)
    axes[0].set_aspect("equal", adjustable="datalim")
    axes[0].set_xlabel("x (m)")
    axes[0].set_ylabel("y (m)")
    axes[0].set_title("Trajectory, top view")
    axes[1].set_xlabel("time (s)")
    axes[1].set_ylabel("z (m)")
    axes[1].set_title("Height over time")
    gt = ins.trajectories.get("ground truth")
    fin = ins.trajectories.get("final")
    if gt is not None and fin is not None and len(gt) > 1:
        # position error at the final trajectory's timestamps (nearest ground-truth sample)
        k = np.clip(np.searchsorted(gt[:, 0], fin[:, 0]), 0, len(gt) - 1)
        err = np.linalg.norm(fin[:, 1:4] - gt[k, 1:4], axis=1)
        ax2 = axes[1].twinx()
        ax2.plot(fin[:, 0] - fin[0, 0], err, "g-", lw=0.8, alpha=0.7)
        ax2.set_ylabel("position error vs ground truth (m)", color="g")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return _save(fig, path)


#: m: a measured section is compared with a true station only this close to it
TRUTH_STATION_RADIUS = 0.15


def truth_section(truth: dict | None, centre, *, max_offset: float = TRUTH_STATION_RADIUS) -> dict | None:
    """The world truth's station nearest to a measured section's ``centre``.

    None without truth, or when no true station lies within ``max_offset`` m (the rough walls
    of two stations 0.5 m apart differ by more than the error being measured)."""
    if not truth or not truth.get("stations"):
        return None
    st = truth["stations"]
    c = np.array([s["centre"][:2] for s in st])
    dist = np.linalg.norm(c - np.asarray(centre[:2]), axis=1)
    k = int(np.argmin(dist))
    return st[k] if dist[k] <= max_offset else None


def _fig_sections(ins: ReportInputs, m: TunnelMeasurements, path: Path, coords) -> Path:
    plt = _plt()
    secs = m.sections
    pick = [secs[i] for i in np.unique(np.linspace(0, len(secs) - 1, min(6, len(secs))).astype(int))]
    rows = math.ceil(len(pick) / 3)
    fig = plt.figure(figsize=(14, 3.6 * rows + 3.2))
    gs = fig.add_gridspec(rows + 1, 3, height_ratios=[3.6] * rows + [3.0])
    s, lat, h = coords
    for i, sec in enumerate(pick):
        ax = fig.add_subplot(gs[i // 3, i % 3])
        k = np.abs(s - sec.s) < 0.05
        a, b = sec.floor_line
        ax.plot(lat[k], h[k] - (a + b * lat[k]), ".", ms=1.5, color="0.55", label="map points (±5 cm)")
        if sec.boundary is not None:
            bd = np.vstack([sec.boundary, sec.boundary[:1]])
            ax.fill(bd[:, 0], bd[:, 1], color="tab:red", alpha=0.12)
            ax.plot(bd[:, 0], bd[:, 1], "r-", lw=1.3, label="section boundary (area)")
        ax.axhline(0, color="saddlebrown", lw=1, label="local floor line")
        ax.set_aspect("equal")
        t = (f"s = {sec.s:.1f} m   W {sec.width_m:.2f} m   H {sec.height_m:.2f} m   A {sec.area_m2:.2f} m²"
             f"   seen {100 * sec.coverage:.0f} %")  # fmt: skip
        tr = truth_section(ins.truth, sec.centre)
        if tr is not None:
            t += f"\n(true A {tr['area_m2']:.2f} m², W {tr['width_m']:.2f}, H {tr['height_m']:.2f})"
        ax.set_title(t, fontsize=9)
        ax.set_xlabel("lateral, left + (m)")
        ax.set_ylabel("height above floor (m)")
        if i == 0:
            ax.legend(fontsize=7, loc="lower center")
    ax = fig.add_subplot(gs[rows, :])
    ss = [x.s for x in secs]
    ax.plot(ss, [x.area_m2 for x in secs], "o-", label="area (m²)")
    ax.set_ylabel("area (m²)")
    ax.set_xlabel("distance along the axis (m)")
    ax2 = ax.twinx()
    ax2.plot(ss, [x.width_m for x in secs], "s--", color="tab:green", ms=3, label="width (m)")
    ax2.plot(ss, [x.height_m for x in secs], "^--", color="tab:orange", ms=3, label="height (m)")
    ax2.set_ylabel("width, height (m)")
    if ins.truth and ins.truth.get("stations"):
        tr = [(x.s, truth_section(ins.truth, x.centre)) for x in secs]
        tr = [(s, t["area_m2"]) for s, t in tr if t is not None]
        if tr:
            ax.plot(*zip(*tr, strict=True), "k:", label="true area")
    ax.legend(loc="lower left", fontsize=8)
    ax2.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title("Cross-sections along the axis")
    fig.tight_layout()
    return _save(fig, path)


def _fig_clearance(m: TunnelMeasurements, path: Path) -> Path:
    plt = _plt()
    c = m.clearance
    fig, ax = plt.subplots(figsize=(12, 3.5))
    ax.plot(c.s, c.overhead_m, "-", label="overhead (lowest point over the corridor)")
    ax.plot(c.s, c.left_m, "-", label="left (nearest structure)")
    ax.plot(c.s, c.right_m, "-", label="right (nearest structure)")
    ax.set_xlabel("distance along the axis (m)")
    ax.set_ylabel("clearance (m)")
    ax.set_title("Clearance to roof supports, props and walls")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _read_color(p: Path) -> np.ndarray | None:
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    return img


def _fig_enhancement(color: np.ndarray, path: Path) -> tuple[Path, dict]:
    plt = _plt()
    if max(color.shape[:2]) > 960:  # a 1080p Kinect v2 frame: half size is plenty for the figure
        color = cv2.resize(color, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    outs = {"original": color, **{k: f(color) for k, f in enhance.METHODS.items()}}
    meas = {k: enhance.measure(v).to_dict() for k, v in outs.items()}
    fig, axes = plt.subplots(2, 4, figsize=(16, 6.5), gridspec_kw={"height_ratios": [3, 1.3]})
    for ax, (k, v) in zip(axes[0], outs.items(), strict=True):
        ax.imshow(cv2.cvtColor(v, cv2.COLOR_BGR2RGB))
        ax.set_title(f"{k}\nmean {meas[k]['mean']:.1f}  entropy {meas[k]['entropy']:.2f} bit", fontsize=10)
        ax.axis("off")
    for ax, (k, v) in zip(axes[1], outs.items(), strict=True):
        g = cv2.cvtColor(v, cv2.COLOR_BGR2GRAY)
        ax.hist(g.ravel(), bins=64, range=(0, 255), color="0.3")
        ax.set_yticks([])
        ax.set_xlabel(f"grey level ({k})", fontsize=8)
    fig.tight_layout()
    return _save(fig, path), meas


def _fig_depth(depth_path: Path, path: Path) -> Path | None:
    d = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
    if d is None or d.ndim != 2:
        return None
    d = d.astype(np.float32)
    d[d >= 65535] = 0
    d = d / 1000.0 if d.max() > 20 else d  # millimetres in 16-bit PNGs
    out = MRFDenoiser()(d)
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    v = d[d > 0]
    lo, hi = np.quantile(v, [0.02, 0.98]) if v.size else (0, 1)
    for ax, img, t in ((axes[0], d, "raw depth"), (axes[1], out, "MRF-filtered depth")):
        im = ax.imshow(np.where(img > 0, img, np.nan), cmap="viridis", vmin=lo, vmax=hi)
        ax.set_title(t)
        ax.axis("off")
    fig.colorbar(im, ax=axes[:2], label="depth (m)", shrink=0.8)
    diff = np.where(d > 0, (out - d) * 1000, np.nan)
    im2 = axes[2].imshow(diff, cmap="coolwarm", vmin=-10, vmax=10)
    axes[2].set_title("filtered − raw (mm)")
    axes[2].axis("off")
    fig.colorbar(im2, ax=axes[2], shrink=0.8)
    return _save(fig, path)


# ---------------------------------------------------------------------------- html


def _table(rows: list[list], header: list[str]) -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)) and len(v) > 6:
        return f"[{len(v)} values]"
    return str(v)


def _flatten(d: dict, prefix: str = "") -> list[list]:
    rows = []
    for k, v in d.items():
        if isinstance(v, dict):
            rows += _flatten(v, f"{prefix}{k}.")
        else:
            rows.append([f"{prefix}{k}", _fmt(v)])
    return rows


def _debris_rows(objs: list[FloorObject], truth: dict | None) -> list[list]:
    """The debris table: each found object (with the true pile or obstacle it matched), then what was not found."""
    rows = []
    true = []
    if truth:
        true = [("debris", d) for d in truth.get("debris", [])] + [("obstacle", o) for o in truth.get("obstacles", [])]
    pairs = match_debris([o.centre for o in objs], [t.get("centre") or t.get("position") for _, t in true], radius=0.6)
    truth_of = {p[0]: i for i, p in enumerate(pairs) if p is not None}  # found index -> true index
    for k, o in enumerate(objs):
        best = truth_of.get(k)
        filled = 100 * o.filled_volume_m3 / max(o.volume_m3, 1e-12)
        row = [o.index, f"{o.centre[0]:.2f}, {o.centre[1]:.2f}", "" if o.s is None else f"{o.s:.2f}",
               f"{o.footprint_m2:.2f}", f"{o.max_height_m:.2f}", f"{o.volume_m3:.4f}",
               "" if o.volume_sigma_m3 is None else f"{o.volume_sigma_m3:.4f}",
               f"{100 * o.unseen_fraction:.0f} % / {filled:.0f} %"]  # fmt: skip
        if best is not None:
            kind, t = true[best]
            tv = t.get("volume_m3")
            row += [kind, "" if tv is None else f"{tv:.4f}", "" if not tv else f"{100 * (o.volume_m3 / tv - 1):+.1f} %"]
        elif truth:
            row += ["(no match)", "", ""]
        rows.append(row)
    for (kind, t), p in zip(true, pairs, strict=True):
        if p is None:
            c = t.get("centre") or t.get("position") or [float("nan")] * 2
            rows.append(
                [
                    "—",
                    f"{c[0]:.2f}, {c[1]:.2f}",
                    "",
                    "",
                    "",
                    "not found",
                    "",
                    "",
                    kind,
                    f"{t.get('volume_m3', 0):.4f}",
                    "",
                ]
            )
    return rows


CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1200px;color:#222}
h1{border-bottom:3px solid #c90;padding-bottom:.2em} h2{margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
td,th{border:1px solid #bbb;padding:.25em .6em;text-align:right}
th{background:#f3eee0} td:first-child{text-align:left} img{max-width:100%;border:1px solid #ddd;margin:.4em 0}
.note{color:#865;font-style:italic}
.kpi{display:inline-block;margin:.3em 1.2em .3em 0;padding:.5em .9em;background:#f6f3ea;
border-radius:6px} .kpi b{display:block;font-size:1.4em}
"""


def build_report(
    recon_dir: str | Path,
    *,
    out_dir: str | Path | None = None,
    config: MeasureConfig | None = None,
    max_points: int = 3_000_000,
) -> Path:
    """Measure the map, draw the figures and write ``report.html``; returns its path."""
    ins = read_recon_dir(recon_dir)
    out = Path(out_dir) if out_dir is not None else ins.root
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    cfg = config or MeasureConfig()
    parts: list[str] = []
    kpis: list[tuple[str, str]] = []
    m = None
    coords = None
    if ins.points is not None:
        pts = ins.points
        if len(pts) > max_points:
            pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
        path_xyz = None
        for key in ("final", "ground truth"):
            t = ins.trajectories.get(key)
            if t is not None and len(t) >= 2 and np.ptp(t[:, 1:4], axis=0).max() > 1.0:
                path_xyz = t[:, 1:4]
                break
        try:
            m = measure_tunnel(pts, path=path_xyz, config=cfg)
            coords = frame_coords(pts, m.floor, m.line)
            ins.points = pts
        except ReconError as err:
            ins.notes.append(f"measurements not possible on this map: {err}")
            m = None
    if m is not None:
        (out / "measurements.json").write_text(json.dumps(m.to_dict(), indent=1))
        areas = [s.area_m2 for s in m.sections]
        kpis += [("axis length", f"{m.line.length:.1f} m"), ("sections", str(len(m.sections)))]
        if areas:
            kpis.append(("median section area", f"{np.median(areas):.2f} m²"))
        kpis.append(("floor objects", f"{len(m.objects)} ({sum(o.volume_m3 for o in m.objects):.3f} m³)"))
        oh = m.clearance.summary()["overhead"]
        if oh["min_m"] is not None:
            kpis.append(("min overhead clearance", f"{oh['min_m']:.2f} m at s={oh['at_s_m']:.1f} m"))
    if ins.metrics:
        if (s := describe_survey(ins.metrics.get("survey"))) is not None:
            kpis.append(("trajectory tied at the start station", s))
        if (s := describe_survey((ins.metrics.get("odometry") or {}).get("survey"))) is not None:
            kpis.append(("wheel odometry alone, tied at the start", s))
        for k, label, unit in (("ate_rmse_m", "aligned ATE RMSE (6-DoF fit)", "m"),
                               ("distance_travelled_m", "distance", "m"), ("frames", "frames", "")):  # fmt: skip
            v = ins.metrics.get(k)
            if isinstance(v, (int, float)):
                kpis.append((label, f"{v:.3g} {unit}".strip()))
        if (lv := describe_levelling(ins.metrics.get("levelling"))) is not None:
            kpis.append(("levelling", lv))
        tb = describe_tilt_bias(ins.metrics.get("tilt_bias"))
        if tb is not None:
            kpis.append((f"tilt sensor bias {tb[0]}", tb[1]))
        pt = describe_pivot_turn(ins.metrics.get("pivot_turn"))
        if pt is not None:
            kpis.append(("pivots turned", pt))
        dfd = describe_depth_filter(ins.metrics.get("depth_filter"))
        if dfd is not None:
            kpis.append(("depth filter", dfd))

    def img(p: Path | None, alt: str) -> str:
        if p is None:
            return ""
        return f'<img src="{html.escape(str(p.relative_to(out)))}" alt="{html.escape(alt)}">'

    if ins.points is not None:
        parts.append("<h2>Aerial view</h2>" + img(_fig_aerial(ins, m, figdir / "aerial.png"), "aerial view"))
    if ins.trajectories:
        parts.append("<h2>Trajectory</h2>" + img(_fig_trajectory(ins, figdir / "trajectory.png"), "trajectory"))
    if m is not None and m.sections:
        rows = []
        for s in m.sections:
            tr = truth_section(ins.truth, s.centre)
            row = [f"{s.s:.1f}", f"{s.width_m:.3f}", f"{s.height_m:.3f}", f"{s.area_m2:.3f}", f"{s.clear_area_m2:.3f}",
                   f"{100 * s.coverage:.0f} %" + (" (bridged)" if s.coverage < 0.5 else "")]  # fmt: skip
            if tr is not None:
                row += [f"{tr['area_m2']:.3f}", f"{100 * (s.area_m2 / tr['area_m2'] - 1):+.1f} %"]
            elif ins.truth and ins.truth.get("stations"):
                row += ["—", f"no true station within {TRUTH_STATION_RADIUS:g} m"]
            rows.append(row)
        hdr = ["s (m)", "width (m)", "height (m)", "area (m²)", "clear area (m²)", "seen in slab"] + (
            ["true area (m²)", "area error"] if ins.truth and ins.truth.get("stations") else []
        )
        parts.append(
            "<h2>Cross-sections</h2><p>Every "
            f"{cfg.section_spacing:g} m along the axis; width at mid height, height at the middle between "
            "the walls, area above the local floor line to the rock (debris on the floor included) and clear "
            f"of it. <i>Seen in slab</i>: the share of the boundary the ±{100 * cfg.section_thickness / 2:g} cm "
            f"slab saw itself; the rest is bridged from the map up to ±{cfg.section_window:g} m along the axis "
            "(holes behind supports, patches seen from no stop).</p>"
            + img(_fig_sections(ins, m, figdir / "sections.png", coords), "cross-sections")
            + _table(rows, hdr)
        )
        parts.append("<h2>Clearance</h2>" + img(_fig_clearance(m, figdir / "clearance.png"), "clearance")
                     + _table([[k, _fmt(v["min_m"]), _fmt(v["at_s_m"])] for k, v in m.clearance.summary().items()],
                              ["side", "minimum (m)", "at s (m)"]))  # fmt: skip
    if m is not None:
        hdr = ["#", "centre x, y (m)", "s along the map axis (m)", "footprint (m²)", "max height (m)", "volume (m³)",
               "±1σ floor (m³)", "unseen area / volume"]  # fmt: skip
        if ins.truth:
            hdr += ["truth", "true volume (m³)", "error"]
        rows = _debris_rows(m.objects, ins.truth)
        parts.append(
            "<h2>Debris and objects on the floor</h2><p>Volume above the fitted floor: Σ height × cell area over "
            f"a {cfg.cell * 100:g} cm height map of the fused map. ±1σ is the uncertainty of the floor hidden under "
            "the object (kriged from the floor around it); <em>unseen</em> is the part of its area (grown by "
            "0.2 m) no frame saw (a forward-looking camera never sees the back of a pile), filled from the "
            "nearest seen cell, and the part of the volume those cells hold: "
            "that much of the volume is guessed, not measured, and ±1σ does not cover it.</p>"
            + (_table(rows, hdr) if rows else "<p>No objects found on the floor.</p>")
        )
    if ins.color_samples:
        color = _read_color(ins.color_samples[0])
        if color is not None:
            p, meas = _fig_enhancement(color, figdir / "enhancement.png")
            rows = [[k, f"{v['mean']:.1f}", f"{v['entropy']:.3f}", f"{v['noise']:.2f}"] for k, v in meas.items()]
            parts.append(
                f"<h2>Image enhancement</h2><p>Sample {html.escape(ins.color_samples[0].name)}; the primary source's "
                "measures: mean pixel value (brightness) and entropy (information), plus the noise level.</p>"
                + img(p, "enhancement")
                + _table(rows, ["method", "mean", "entropy (bit)", "noise σ (grey levels)"])
            )
    if ins.depth_samples:
        p = _fig_depth(ins.depth_samples[0], figdir / "depth_filter.png")
        if p is not None:
            parts.append("<h2>Depth filtering</h2>" + img(p, "depth filter"))
    if ins.metrics:
        parts.append("<h2>Run metrics</h2>" + _table(_flatten(ins.metrics), ["metric", "value"]))
    notes = "".join(f'<p class="note">{html.escape(n)}</p>' for n in ins.notes)
    kpi = "".join(f'<span class="kpi">{html.escape(k)}<b>{html.escape(v)}</b></span>' for k, v in kpis)
    page = (
        f"<!doctype html><html><head><meta charset='utf-8'><title>Tunnel inspection report — "
        f"{html.escape(ins.root.name)}</title><style>{CSS}</style></head><body>"
        f"<h1>Tunnel inspection report</h1><p>Reconstruction: <code>{html.escape(str(ins.root))}</code></p>"
        f"{kpi}{notes}{''.join(parts)}</body></html>"
    )
    dst = out / "report.html"
    dst.write_text(page, encoding="utf-8")
    return dst
