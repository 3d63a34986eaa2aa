"""The demo's summary: the mission, the accuracy against the twins' ground truth, debris and
sections against the world's truth (``demo.json``), and the lines ``tunnelbot demo`` prints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..recon.debris import match_debris

__all__ = ["format_summary", "summarise"]


def _debris_rows(found: list[dict], truth: list[dict], radius: float = 0.8) -> list[dict]:
    """Measured floor objects (``measurements.json``) against the true debris piles, one row per pile."""
    rows = []
    pairs = match_debris([o.get("centre") for o in found], [t["centre"] for t in truth], radius)
    for t, pair in zip(truth, pairs, strict=True):
        row = {"s_m": t.get("s"), "true_volume_m3": t["volume_m3"], "measured_volume_m3": None, "error_percent": None}
        if pair is not None:
            best, bd = pair
            o = found[best]
            v = float(o["volume_m3"])
            row.update(measured_volume_m3=v, error_percent=100.0 * (v / t["volume_m3"] - 1.0), offset_m=bd)
            row.update(sigma_m3=o.get("volume_sigma_m3"), unseen_fraction=o.get("unseen_fraction"))
            row.update(filled_volume_m3=o.get("filled_volume_m3"))
            row.update(map_s_m=o.get("s"))  # along the map's axis, the report's s (0 where the robot started)
        rows.append(row)
    return rows


def _section_errors(sections: list[dict], truth: dict) -> dict:
    """Measured cross-section areas against the world's truth at the same stations."""
    from ..recon.report import truth_section

    rows = []
    for sec in sections:
        t = truth_section(truth, sec["centre"])
        if t is not None and t.get("area_m2"):
            rows.append((t["s"], 100.0 * (sec["area_m2"] / t["area_m2"] - 1.0), sec.get("coverage")))  # world s
    if not rows:
        return {"stations": 0, "median_abs_error_percent": None, "worst_error_percent": None, "worst_at_s_m": None}
    err = np.array([r[1] for r in rows])
    k = int(np.argmax(np.abs(err)))
    return {
        "stations": len(rows),
        "median_abs_error_percent": float(np.median(np.abs(err))),
        "worst_error_percent": float(err[k]),
        "worst_at_s_m": float(rows[k][0]),
        "per_station": [{"s_m": s, "area_error_percent": e, "coverage": c} for s, e, c in rows],
    }


def summarise(out: Path, result, truth: dict, timings: dict, tilt_bias: tuple[float, float] | None = None) -> dict:
    """``demo.json``: the capture's ``result``, the reconstruction's metrics and measurements in ``out``
    against the world's ``truth``, and the ``timings``."""
    metrics = json.loads((out / "metrics.json").read_text())
    meas_path = out / "measurements.json"
    meas = json.loads(meas_path.read_text()) if meas_path.exists() else {}
    found = meas.get("floor_objects") or []
    debris = _debris_rows(found, truth.get("debris", []))
    sections = _section_errors(meas.get("sections") or [], truth)
    odo = metrics.get("odometry") or {}
    return {
        "mission": {
            "route_length_m": result.route_length_m,
            "progress_m": result.progress_m,
            "distance_driven_m": result.distance_m,
            "completed": result.completed,
            "ended_by": result.ended_by,
            "end_message": result.end_message,
            "frames": result.frames,
            "stops": result.stations,
            "look_backs": result.look_backs,
            "safety_events": result.safety_events,
            "board_faults_cleared": result.faults_cleared,
            "link": result.link,
            "recording_bytes": result.bytes,
        },
        "accuracy": {
            "ate_rmse_m": metrics.get("ate_rmse_m"),
            "ate_max_m": metrics.get("ate_max_m"),
            "rpe_trans_m": metrics.get("rpe_trans_m"),
            "odometry_ate_rmse_m": odo.get("ate_rmse_m"),
            "survey": metrics.get("survey"),
            "levelling": metrics.get("levelling"),
            "odometry_survey": odo.get("survey"),
            "degenerate_frames": metrics.get("degenerate_frames"),
            "distance_m": metrics.get("distance_travelled_m"),
            "tilt_bias": metrics.get("tilt_bias"),
            "tilt_bias_true_rad": None if tilt_bias is None else list(tilt_bias),
            "pivot_turn": metrics.get("pivot_turn"),
            "pivot_turn_true": _true_pivot_turn(out),
        },
        "debris": debris,
        "sections": sections,
        "timings_s": timings,
        "files": sorted(p.name for p in out.iterdir()),
    }


def _true_pivot_turn(out: Path) -> dict | None:
    """The pivots' true turn per odometry turn: the twin's ground truth at the frames in place of
    the registered poses (what ``metrics["pivot_turn"]`` estimates). Over every pivot between two
    frames: the estimate leaves out those with a frame the geometry did not pin down."""
    from ..recon.pivots import pivot_turn_ratio
    from ..recon.trajectory import read_tum

    if not ((out / "odometry.tum").is_file() and (out / "groundtruth.tum").is_file()):
        return None
    turn = pivot_turn_ratio(read_tum(out / "odometry.tum"), read_tum(out / "groundtruth.tum"))
    return None if turn is None else turn.as_dict()


def _stop_counts(events: list[str]) -> str:
    counts: dict[str, int] = {}
    for e in events:
        parts = e.split()
        if len(parts) > 1 and parts[0] == "STOP":
            key = parts[1].rstrip(":")
            counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{k} x{n}" for k, n in sorted(counts.items(), key=lambda kv: -kv[1])) or "none"


def _survey_lines(a: dict) -> list[str]:
    """The trajectory tied at the start station, as a surveyor reads it, and the wheels' beside it."""
    from ..recon.metrics import describe_survey

    out = []
    if (s := describe_survey(a.get("survey"))) is not None:
        out.append(f"  trajectory  tied at the start station: {s}")
    if (s := describe_survey(a.get("odometry_survey"))) is not None:
        out.append(f"  wheels      alone: {s}")
    return out


def format_summary(summary: dict, out: Path) -> str:
    """The demo's final summary as text."""
    from .capture import describe_link

    m, a, t = summary["mission"], summary["accuracy"], summary["timings_s"]

    def cm(x) -> str:
        return "-" if x is None else f"{100 * x:.1f} cm"

    lines = [
        f"demo finished in {t['total_s']:.0f} s (twins {t['twins_start_s']:.0f} s, capture {t['capture_s']:.0f} s,"
        f" reconstruction {t['reconstruct_s']:.0f} s, report {t['report_s']:.0f} s)",
        f"  mission     {m['distance_driven_m']:.1f} m driven of a {m['route_length_m']:.1f} m route,"
        f" {m['frames']} frames at {m['stops']} stops"
        + (f" ({m['look_backs']} looking back)" if m.get("look_backs") else "")
        + f"; {m['end_message']}",
        f"  safety      stops: {_stop_counts(m['safety_events'])}; {m['board_faults_cleared']} board fault(s) cleared",
        *([f"  link        {link}"] if (link := describe_link(m.get("link"))) else []),
        *_survey_lines(a),
        f"  aligned     ATE {cm(a['ate_rmse_m'])} RMSE (max {cm(a['ate_max_m'])}) over {a['distance_m'] or 0:.1f} m"
        f" after a fitted 6-DoF alignment; wheel odometry alone {cm(a['odometry_ate_rmse_m'])};"
        f" {a['degenerate_frames']} degenerate frame(s)",
    ]
    from ..recon.levelling import describe_levelling
    from ..recon.pivots import describe_pivot_turn
    from ..recon.tilt_bias import describe_tilt_bias

    tb, tb_true = describe_tilt_bias(a.get("tilt_bias")), a.get("tilt_bias_true_rad")
    if (lv := describe_levelling(a.get("levelling"))) is not None:
        true = "" if tb_true is None else f"; the twin's: {1e3 * tb_true[0]:+.1f}, {1e3 * tb_true[1]:+.1f} mrad"
        lines.append(f"  levelling   {lv}{true}")
    if tb is not None:
        true = "" if tb_true is None else f"; the twin's: {1e3 * tb_true[0]:+.1f}, {1e3 * tb_true[1]:+.1f} mrad"
        lines.append(f"  tilt        sensor bias {tb[0]}: {tb[1]}{true}")
    if (pt := describe_pivot_turn(a.get("pivot_turn"))) is not None:
        tt = a.get("pivot_turn_true")
        lines.append(f"  pivots      turned {pt}" + ("" if not tt else f"; the twin's: {tt['ratio']:.4f}"))
    for i, d in enumerate(summary["debris"]):
        if d["measured_volume_m3"] is None:
            lines.append(
                f"  debris {i + 1}    true {d['true_volume_m3']:.3f} m³ at world s={d['s_m']:.1f} m: not found"
            )
        else:
            lines.append(
                f"  debris {i + 1}    measured {d['measured_volume_m3']:.3f} m³, true {d['true_volume_m3']:.3f} m³"
                f" ({d['error_percent']:+.1f} %) at world s={d['s_m']:.1f} m"
                + (f" (report s={d['map_s_m']:.1f} m)" if d.get("map_s_m") is not None else "")
                + (
                    f", {100 * d['unseen_fraction']:.0f} % of its area unseen"
                    f" ({100 * d['filled_volume_m3'] / d['measured_volume_m3']:.0f} % of the volume filled in)"
                    if d.get("unseen_fraction") and d.get("filled_volume_m3") is not None and d["measured_volume_m3"]
                    else ""
                )
            )
    sec = summary.get("sections") or {}
    if sec.get("stations"):
        lines.append(
            f"  sections    {sec['stations']} stations against the truth: area error median"
            f" {sec['median_abs_error_percent']:.1f} %, worst {sec['worst_error_percent']:+.1f} %"
            f" at world s={sec['worst_at_s_m']:.1f} m"
        )
    lines.append(f"  report      {out / 'report.html'}")
    return "\n".join(lines)
