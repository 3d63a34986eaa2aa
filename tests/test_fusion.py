"""TSDF fusion: the weight threshold counts the frames that saw a surface."""

from __future__ import annotations

import numpy as np
import pytest
from tunnelbot.recon.fusion import FusionConfig, TSDFFusion
from tunnelbot.recon.pointcloud import CameraIntrinsics

K = CameraIntrinsics(width=128, height=96, fx=100.0, fy=100.0, cx=64.0, cy=48.0)


def _slanted_wall() -> np.ndarray:
    """Depth (mm) of a plane 1.5-1.9 m away, slanted so that it crosses voxel planes."""
    _, u = np.mgrid[0 : K.height, 0 : K.width]
    return (1500.0 + 3.0 * u).astype(np.float32)


@pytest.mark.parametrize("need", [1, 2, 3])
def test_a_surface_is_kept_once_at_least_weight_threshold_frames_saw_it(need):
    f = TSDFFusion(K, FusionConfig(weight_threshold=float(need), block_count=2000), color=False)
    counts = []
    for _ in range(need):
        f.integrate(_slanted_wall(), np.eye(4))
        counts.append(_count_or_zero(f))
    assert all(c == 0 for c in counts[:-1]) and counts[-1] > 0, counts
    pts = np.asarray(f.point_cloud().points)
    assert len(pts) > 500
    # the points lie on the wall: z = 1.5 + 3 mm per pixel column, x = (u - cx) z / fx
    u = pts[:, 0] / pts[:, 2] * K.fx + K.cx
    assert np.median(np.abs(pts[:, 2] - (1.5 + 0.003 * u))) < 0.01


def _count_or_zero(f: TSDFFusion) -> int:
    try:
        return len(f.point_cloud().points)
    except RuntimeError:  # open3d cannot build a cloud of no points
        return 0


def test_a_weight_threshold_below_one_frame_is_refused_with_the_key(tmp_path):
    from tunnelbot.recon.pipeline import ReconConfig
    from tunnelbot.typed_yaml import SchemaError, load_yaml

    bad = tmp_path / "recon.yaml"
    bad.write_text("fusion:\n  weight_threshold: 0.5\n")
    with pytest.raises(SchemaError, match="weight_threshold"):
        load_yaml(ReconConfig, bad)
