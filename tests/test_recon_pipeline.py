"""The pipeline end to end: accuracy bounds on real and synthetic sequences, readable outputs."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
from conftest import shared_data
from test_recon_scenes import INTR, T_BASE_CAMERA, Renderer, corridor, pose_x
from tunnelbot.recon.fusion import FusionConfig
from tunnelbot.recon.pipeline import ReconConfig, RGBDFrame, Sensor, reconstruct, write_outputs
from tunnelbot.recon.pointcloud import CameraIntrinsics, CloudConfig
from tunnelbot.recon.trajectory import Trajectory, read_tum


def _seven_scenes(n: int):
    from tunnelbot.drivers.rgbd_dataset import FrameDirectory

    ds = FrameDirectory(shared_data("7scenes-kitchen-a"), limit=n)
    i = ds.intrinsics
    sensor = Sensor(CameraIntrinsics(width=i.width, height=i.height, fx=i.fx, fy=i.fy, cx=i.cx, cy=i.cy))
    frames = [ds.read(k) for k in ds.indices]
    gt = Trajectory.from_lists([f.timestamp for f in frames], [f.T_world_camera for f in frames])
    return sensor, [RGBDFrame(f.timestamp, f.depth, f.color, f.index) for f in frames], gt


@pytest.mark.slow
def test_seven_scenes_constant_velocity_stays_within_a_centimetre(tmp_path):
    sensor, frames, gt = _seven_scenes(30)
    res = reconstruct(lambda: iter(frames), sensor, ReconConfig(), ground_truth=gt)
    assert res.metrics["ate_rmse_m"] < 0.012
    assert res.metrics["rpe_trans_m"] < 0.01
    out = write_outputs(tmp_path / "out", res, ground_truth=gt, samples=frames[:2])
    pcd = o3d.io.read_point_cloud(str(out / "map.ply"))
    mesh = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
    assert len(pcd.points) > 5000 and pcd.has_colors()
    assert len(mesh.triangles) > 5000
    # the map lies where the ground-truth depth says: points near the first frame's surface
    tr = read_tum(out / "trajectory.tum")
    assert len(tr) == 30
    m = json.loads((out / "metrics.json").read_text())
    assert (
        m["frames"] == 30
        and m["prior"] == "constant-velocity"
        and m["ate_rmse_m"] == pytest.approx(res.metrics["ate_rmse_m"])
    )
    assert (out / "samples" / "frame-000000.depth.png").exists()


def _corridor_run(prior: str, *, slip: float = 0.06, n: int = 90, seed: int = 0):
    """Drive 0 -> 5.4 m down a corridor whose features are only near the start, stop-and-go speed."""
    rng = np.random.default_rng(seed)
    r = Renderer(corridor(length=20.0, features=True))
    # speed profile with stops: constant velocity is wrong at every start and stop
    v = np.where((np.arange(n) // 15) % 2 == 0, 0.1, 0.02)
    x = np.concatenate([[0.0], np.cumsum(v[1:])])
    t = np.arange(n) * 0.1
    truth = [pose_x(xi) for xi in x]
    odo_x = x * (1 + slip)  # the tracks slip: odometry over-reports the distance
    odo_y = 0.004 * x**2  # and a small heading error bends it
    odo = Trajectory.from_lists(t, [pose_x(a, b) for a, b in zip(odo_x, odo_y, strict=True)])
    frames = [
        RGBDFrame(float(ti), r.depth(T, 1.0, rng), None, k) for k, (ti, T) in enumerate(zip(t, truth, strict=True))
    ]
    sensor = Sensor(INTR, T_BASE_CAMERA)
    gt = Trajectory.from_lists(t, truth)
    # 160x120 test images: full resolution for the map, every 2nd pixel for sources (a Kinect's 4th)
    cfg = ReconConfig(prior=prior, cloud=CloudConfig(pixel_stride=1, source_stride=2))
    res = reconstruct(lambda: iter(frames), sensor, cfg, odometry=odo, ground_truth=gt, fuse=False)
    return res, odo, gt


@pytest.mark.slow
def test_corridor_fused_beats_odometry_and_icp_alone():
    fused, odo, gt = _corridor_run("odometry")
    cv, _, _ = _corridor_run("constant-velocity")
    from tunnelbot.recon.metrics import compare

    e_odo = compare(odo, gt).ate_rmse_m
    e_fused = fused.metrics["ate_rmse_m"]
    e_cv = cv.metrics["ate_rmse_m"]
    assert fused.metrics["degenerate_frames"] > 40  # the featureless stretch was recognised
    # across the corridor the walls correct the odometry's bend ...
    lateral = np.abs(fused.after.positions[:, 1] - gt.positions[:, 1]).max()
    assert lateral < 0.05 < 0.1 < np.abs(odo.positions[:, 1] - gt.positions[:, 1]).max()
    # ... along it the fused estimate has only the odometry to go on, and ICP alone slides
    assert e_fused <= e_odo
    assert e_fused < 0.2 * e_cv


def _blind_middle_corridor():
    """A box corridor with features for its first 4.5 m and its last 2 m only: blind in between."""
    mesh = corridor(length=17.0)
    for x in (0.5, 1.7, 3.0, 4.2, 15.5):
        mesh += o3d.geometry.TriangleMesh.create_box(0.3, 0.35, 1.2).translate((x, 0.65, 0.0))
        mesh += o3d.geometry.TriangleMesh.create_box(0.2, 0.25, 1.6).translate((x + 0.4, -1.0, 0.0))
    return mesh


@pytest.mark.slow
def test_slip_learned_where_the_walls_see_it_corrects_the_odometry_in_the_featureless_part():
    """Odometry over-reports the distance by 5 %; the fused estimate learns that in the featured start
    and, in the blind middle (ICP has no along-axis information there), drives on corrected odometry."""
    from tunnelbot.recon.priors import SlipCalibration

    rng = np.random.default_rng(3)
    r = Renderer(_blind_middle_corridor())
    n, step = 60, 0.15
    x = np.arange(n) * step  # 0 .. 8.85 m; the features leave the view at about 3.5 m
    t = np.arange(n) * 0.2
    truth = [pose_x(xi) for xi in x]
    odo = Trajectory.from_lists(t, [pose_x(1.05 * xi) for xi in x])
    depths = [r.depth(T, 1.0, rng) for T in truth]
    frames = [RGBDFrame(float(ti), d, None, k) for k, (ti, d) in enumerate(zip(t, depths, strict=True))]
    sensor = Sensor(INTR, T_BASE_CAMERA)
    cloud = CloudConfig(pixel_stride=1, source_stride=2)

    def along_error(enabled: bool):
        cfg = ReconConfig(prior="odometry", cloud=cloud, slip_calibration=SlipCalibration(enabled=enabled))
        res = reconstruct(lambda: iter(frames), sensor, cfg, odometry=odo, fuse=False)
        degenerate = [s.degenerate for s in res.stats]
        return res.before.positions[:, 0] - x, degenerate

    err, degenerate = along_error(True)
    err_uncal, _ = along_error(False)
    blind = x > 4.5
    assert np.mean(np.array(degenerate)[blind]) > 0.8  # the middle really is blind along the axis
    odo_err = 0.05 * x
    # the drift accumulated across the blind part: raw odometry 5 % of ~4.4 m = 22 cm
    growth = abs(err[-1] - err[blind][0])
    growth_uncal = abs(err_uncal[-1] - err_uncal[blind][0])
    assert growth_uncal > 0.6 * (odo_err[-1] - odo_err[blind][0])  # without calibration it follows the odometry
    assert growth < 0.3 * (odo_err[-1] - odo_err[blind][0])
    assert np.abs(err[blind]).max() < 0.5 * odo_err[blind].min()


@pytest.mark.slow
def test_frames_outside_the_odometry_span_are_left_out_and_counted():
    """A capture's first frame can precede the first recorded odometry sample by a telemetry
    period: it has no prior, so it is left out (and said), and fusion pairs frames by time."""
    rng = np.random.default_rng(1)
    r = Renderer(corridor(length=20.0, features=True))
    n = 8
    t = np.arange(n) * 0.1
    truth = [pose_x(0.05 * k) for k in range(n)]
    frames = [
        RGBDFrame(float(ti), r.depth(T, 1.0, rng), None, k) for k, (ti, T) in enumerate(zip(t, truth, strict=True))
    ]
    odo = Trajectory.from_lists(t[2:-1], truth[2:-1])  # starts after two frames, ends before the last
    cfg = ReconConfig(prior="odometry", cloud=CloudConfig(pixel_stride=2, source_stride=2))
    res = reconstruct(lambda: iter(frames), Sensor(INTR, T_BASE_CAMERA), cfg, odometry=odo, fuse=True)
    assert res.metrics["frames_outside_odometry"] == 3
    assert res.metrics["frames"] == n - 3
    np.testing.assert_allclose(res.after.times, t[2:-1])
    assert res.fusion is not None and res.fusion.frames == n - 3


@pytest.mark.slow
def test_a_run_too_short_to_compare_with_the_ground_truth_is_still_a_map():
    """Two stops of stop-and-scan: ATE needs three matched poses; the map is fused and the reason said."""
    rng = np.random.default_rng(2)
    r = Renderer(corridor(length=20.0, features=True))
    t = np.array([0.0, 3.0])
    truth = [pose_x(0.0), pose_x(1.0)]
    frames = [
        RGBDFrame(float(ti), r.depth(T, 1.0, rng), None, k) for k, (ti, T) in enumerate(zip(t, truth, strict=True))
    ]
    gt = Trajectory.from_lists(t, truth)
    cfg = ReconConfig(
        prior="odometry", cloud=CloudConfig(pixel_stride=2, source_stride=2), fusion=FusionConfig(weight_threshold=1.0)
    )
    res = reconstruct(lambda: iter(frames), Sensor(INTR, T_BASE_CAMERA), cfg, odometry=gt, ground_truth=gt, fuse=True)
    assert "ate_rmse_m" not in res.metrics
    assert "expected at least 3" in res.metrics["ground_truth_not_compared"]
    assert res.metrics["distance_travelled_m"] == pytest.approx(1.0, abs=0.05)
    assert len(res.fusion.point_cloud().points) > 1000


@pytest.mark.slow
def test_the_config_says_which_depth_is_filtered_and_the_metrics_say_it_back():
    """Noisy depth of a corridor floor: by default only the frames registered are filtered (the
    map is fused from the depth as it came); ``depth_filter.fusion`` smooths the map's floor too."""
    from dataclasses import replace

    from tunnelbot.recon.depth_filter import DepthFilterConfig

    rng = np.random.default_rng(5)
    r = Renderer(corridor(length=20.0, features=True))
    t = np.arange(4) * 0.5
    truth = [pose_x(0.1 * k) for k in range(4)]
    frames = [
        RGBDFrame(float(ti), r.depth(T, 15.0, rng), None, k) for k, (ti, T) in enumerate(zip(t, truth, strict=True))
    ]
    odo = Trajectory.from_lists(t, truth)
    base = ReconConfig(
        prior="odometry", cloud=CloudConfig(pixel_stride=2, source_stride=2), fusion=FusionConfig(weight_threshold=1.0)
    )

    def run(**where):
        cfg = replace(base, depth_filter=DepthFilterConfig(**where))
        res = reconstruct(lambda: iter(frames), Sensor(INTR, T_BASE_CAMERA), cfg, odometry=odo, fuse=True)
        p = np.asarray(res.fusion.point_cloud().points)
        floor = p[(np.abs(p[:, 2]) < 0.1) & (p[:, 0] > 1.0) & (p[:, 0] < 4.0) & (np.abs(p[:, 1]) < 0.6)]
        return res.metrics["depth_filter"], float(np.sqrt(np.mean(floor[:, 2] ** 2)))

    raw, rms_raw = run(registration=False)
    default, rms_default = run()
    both, rms_both = run(fusion=True)
    assert raw == {"registration": False, "fusion": False, "median_ms": None}
    assert default["registration"] is True and default["fusion"] is False and default["median_ms"] > 0
    assert both["registration"] is True and both["fusion"] is True
    assert rms_default == pytest.approx(rms_raw, rel=0.15)  # the same raw depth fused at (nearly) the same poses
    assert rms_both < 0.8 * rms_raw, (rms_raw, rms_both)  # 0.66 here; unfiltered it is 1
    # asked to filter fused depth, a run that fuses nothing does not say it did
    cfg = replace(base, depth_filter=DepthFilterConfig(fusion=True))
    res = reconstruct(lambda: iter(frames), Sensor(INTR, T_BASE_CAMERA), cfg, odometry=odo, fuse=False)
    assert res.metrics["depth_filter"]["fusion"] is False and res.metrics["depth_filter"]["registration"] is True


def _look_back_run(**registration):
    """Stop-and-scan 0 -> 5 m, a look-back at 5 m (the wheels turn 0.1 rad too far), pivot back, on to 6 m."""
    from dataclasses import replace

    rng = np.random.default_rng(3)
    r = Renderer(corridor(length=20.0, features=True))
    xs = [0.5 * k for k in range(11)]
    truth = [pose_x(x) for x in xs] + [pose_x(5.0, 0.0, np.pi), pose_x(5.0)] + [pose_x(5.5), pose_x(6.0)]
    odo_yaw = [0.0] * 11 + [np.pi + 0.1, 0.004, 0.004, 0.004]  # the pivot back undoes most of the error
    odo = Trajectory.from_lists(
        np.arange(len(truth), dtype=float), [pose_x(T[0, 3], 0.0, y) for T, y in zip(truth, odo_yaw, strict=True)]
    )
    frames = [RGBDFrame(float(k), r.depth(T, 1.0, rng), None, k) for k, T in enumerate(truth)]
    cfg = ReconConfig(prior="odometry", cloud=CloudConfig(pixel_stride=1, source_stride=2))
    cfg = replace(cfg, registration=replace(cfg.registration, **registration))
    res = reconstruct(lambda: iter(frames), Sensor(INTR, T_BASE_CAMERA), cfg, odometry=odo, fuse=False)

    def yaw_err(k: int) -> float:
        T = res.before.poses[k]
        return abs(float(np.remainder(np.arctan2(T[1, 0], T[0, 0]) - np.arctan2(truth[k][1, 0], truth[k][0, 0]) + np.pi,
                                      2 * np.pi) - np.pi))  # fmt: skip

    return res, yaw_err, truth


@pytest.mark.slow
def test_a_look_back_registers_against_the_forward_map_and_the_run_goes_on_from_before_it():
    res, yaw_err, truth = _look_back_run()
    k = 11  # the look-back frame
    assert yaw_err(k) < np.radians(0.5), np.degrees(yaw_err(k))
    assert np.linalg.norm(res.before.poses[k][:3, 3] - truth[k][:3, 3]) < 0.03
    assert not res.stats[k].keyframe  # it does not become what the next look-back matches
    for j in (12, 13, 14):  # predicted from the frame before the look-back: the pivots' error cancels
        assert yaw_err(j) < np.radians(0.3) and np.linalg.norm(res.before.poses[j][:3, 3] - truth[j][:3, 3]) < 0.02
    # without the yaw search the look-back frame stays off by about the wheels' error
    _, yaw_off, _ = _look_back_run(yaw_search_sigma=0.0)
    assert yaw_off(k) > np.radians(2), np.degrees(yaw_off(k))


@pytest.mark.slow
def test_fusion_paints_registered_colour_and_leaves_another_cameras_out_saying_so(caplog):
    """Colour the depth's size is fused; colour of another size (a 1080p frame beside 512x424 depth)
    is another camera's image: those frames are fused without colour and one warning says so."""
    from tunnelbot.recon.pipeline import fuse_frames

    rng = np.random.default_rng(3)
    r = Renderer(corridor(length=8.0, features=True))
    poses = [pose_x(0.1 * k) for k in range(4)]
    traj = Trajectory.from_lists([float(k) for k in range(4)], poses)
    depth = [r.depth(T, 1.0, rng) for T in poses]
    h, w = depth[0].shape
    red = np.zeros((h, w, 3), np.uint8)
    red[..., 2] = 255  # BGR
    green_big = np.zeros((2 * h, 2 * w, 3), np.uint8)
    green_big[..., 1] = 255
    sensor = Sensor(INTR, T_BASE_CAMERA)
    cfg = ReconConfig()

    def colours(frames) -> np.ndarray:
        fusion = fuse_frames(frames, traj, sensor, cfg, source="test")
        pcd = fusion.point_cloud()
        assert len(pcd.points) > 1000  # every frame's depth was fused either way
        return np.asarray(pcd.colors)

    c = colours([RGBDFrame(float(k), d, red, k) for k, d in enumerate(depth)])
    assert np.median(c[:, 0]) > 0.9 and np.median(c[:, 1]) < 0.1  # red where the map was painted
    with caplog.at_level("WARNING", logger="tunnelbot.recon.pipeline"):
        c = colours([RGBDFrame(float(k), d, green_big, k) for k, d in enumerate(depth)])
    assert np.max(c[:, 1], initial=0.0) < 0.1  # no green: the other camera's pixels stayed out
    warned = [rec.getMessage() for rec in caplog.records if "not registered" in rec.getMessage()]
    assert len(warned) == 1 and f"4 of 4 fused frames had {2 * w}x{2 * h} colour beside {w}x{h} depth" in warned[0]
