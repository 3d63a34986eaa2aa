"""The inspection report renders from a reconstruction directory; missing optional inputs leave notes."""

from __future__ import annotations

import json
import math
import re

import cv2
import numpy as np
import open3d as o3d
import pytest
from conftest import run_cli
from test_enhance import mine_lit
from test_measure import arch_tunnel


def write_recon(d, *, full=True):
    d.mkdir(parents=True, exist_ok=True)
    r, h = 0.6, 0.4
    pts = arch_tunnel(length=8.0, density=1500, cone=(4.0, 0.6, r, h), rng=np.random.default_rng(7))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(np.clip(0.3 + 0.2 * pts[:, 2:3] / 3.0, 0, 1).repeat(3, axis=1))
    o3d.io.write_point_cloud(str(d / "map.ply"), pc)
    t = np.arange(0, 7.0, 0.1)
    traj = np.column_stack([t, 0.5 + t, np.zeros_like(t), np.full_like(t, 0.3), 0 * t, 0 * t, 0 * t, 1 + 0 * t])
    np.savetxt(d / "trajectory.tum", traj)
    if full:
        gt = traj.copy()
        gt[:, 2] += 0.02 * np.sin(t)
        np.savetxt(d / "groundtruth.tum", gt)
        (d / "metrics.json").write_text(
            json.dumps(
                {
                    "frames": 70,
                    "ate_rmse_m": 0.014,
                    "timing": {"icp_ms": 9.5},
                    "prior": "odometry",
                    "tilt_bias": {
                        "status": "removed",
                        "pitch_rad": 0.0042,
                        "roll_rad": -0.0017,
                        "spots": 3,
                        "spread_rad": 0.001,
                    },
                    "depth_filter": {"registration": True, "fusion": False, "median_ms": 10.94},
                    "pivot_turn": {"ratio": 1.0183, "sigma": 0.0002, "pivots": 12},
                }
            )
        )
        from test_measure import AREA

        stations = [{"s": x, "centre": [x, 0.0, 0.0], "area_m2": AREA} for x in (1.0, 3.0, 5.0)]  # not every one
        (d / "truth.json").write_text(
            json.dumps(
                {"debris": [{"centre": [4.0, 0.6, 0.0], "volume_m3": math.pi * r * r * h / 3}], "stations": stations}
            )
        )
        (d / "samples").mkdir()
        cv2.imwrite(str(d / "samples" / "frame-000000.color.png"), mine_lit())
        depth = np.full((120, 160), 2000, np.uint16)
        depth[40:80, 60:100] = 1500
        cv2.imwrite(str(d / "samples" / "frame-000000.depth.png"), depth)
    return d


def check_figures(html_path):
    html = html_path.read_text()
    figs = re.findall(r'<img src="([^"]+)"', html)
    for f in figs:
        img = cv2.imread(str(html_path.parent / f), cv2.IMREAD_COLOR)
        assert img is not None, f"{f} is not a readable PNG"
        assert min(img.shape[:2]) > 200
        assert img.std() > 10, f"{f} is blank"
        # more than background and text: at least a few distinct colours
        assert len(np.unique(img.reshape(-1, 3)[::37], axis=0)) > 20
    for table in re.findall(r"<table>(.*?)</table>", html, flags=re.S):
        rows = re.findall(r"<tr>(.*?)</tr>", table, flags=re.S)
        widths = {len(re.findall(r"<t[hd]>", row)) for row in rows}
        assert len(widths) == 1, f"a table's rows differ in width {widths}: {table[:300]}"
    return html, figs


@pytest.mark.slow
def test_report_renders_every_section(tmp_path):
    d = write_recon(tmp_path / "recon")
    res = run_cli("report", str(d))
    assert res.returncode == 0, res.stderr
    html, figs = check_figures(d / "report.html")
    names = {f.split("/")[-1] for f in figs}
    assert {"aerial.png", "trajectory.png", "sections.png", "clearance.png", "enhancement.png",
            "depth_filter.png"} <= names  # fmt: skip
    m = json.loads((d / "measurements.json").read_text())
    vols = [o["volume_m3"] for o in m["floor_objects"]]
    assert len(vols) == 1 and vols[0] == pytest.approx(math.pi * 0.36 * 0.4 / 3, rel=0.06)
    assert "true volume" in html and "entropy" in html and "ate_rmse_m" in html
    assert "tilt sensor bias removed" in html and "pitch +4.2, roll -1.7 mrad (3 spots faced both ways)" in html
    assert "on the frames registered, 10.9 ms/frame" in html
    assert "pivots turned" in html and "1.0183 ± 0.0002 × what the odometry counted (12 pivot(s))" in html


@pytest.mark.slow
def test_report_with_only_map_and_trajectory_notes_what_is_missing(tmp_path):
    d = write_recon(tmp_path / "recon", full=False)
    out = tmp_path / "out"
    res = run_cli("report", str(d), "--out", str(out))
    assert res.returncode == 0, res.stderr
    html, figs = check_figures(out / "report.html")
    assert "no groundtruth.tum" in html and "no metrics.json" in html and "no color samples" in html
    assert len(figs) >= 3


@pytest.mark.slow
def test_not_a_reconstruction_is_one_line(tmp_path):
    res = run_cli("report", str(tmp_path))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "not a reconstruction output directory" in lines[0]
    res = run_cli("report", str(tmp_path / "nope"))
    assert res.returncode == 2 and "not a directory" in res.stderr
    res = run_cli("report", str(write_recon(tmp_path / "r", full=False)), "--up", "0,1")
    assert res.returncode == 2 and "--up" in res.stderr
