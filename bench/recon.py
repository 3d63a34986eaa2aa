"""Reconstruction bench: our prior-fused ICP against open3d ICP, open3d RGB-D odometry and KISS-ICP.

Two data sets, every method on the same frames and the same depth-derived clouds (ours also
runs its depth filter chain, as `reconstruct` does; its "raw depth" row is without it):

(a) ../shared/data/7scenes-kitchen-a (real Kinect v1, 300 frames, poses = reference).
(b) a simulated roadway from the twins' world (hil_mocks.world + vehicle + kinect_sim): the
    vehicle drives the centreline with track slip and stops, through a featureless span and a
    curve; the wheel odometry is the robot's own (robot.odometry.Odometry) on 100 Hz encoder
    counts (sprocket angles: track travel, which exceeds the ground travel by the slip) and tilt
    readings, with the configured effective gauge — on this soft floor the tracks skid in the
    curve and the odometry over-turns ~12x; ground truth is the vehicle's true pose.

Printed per method: ATE RMSE after rigid (Umeyama, no scale) alignment, RPE (per frame),
and median / p90 time per frame for everything after the depth frame arrives (cloud,
downsampling, normals where the method needs them, registration, map update).

    .venv/bin/python bench/recon.py                 # both, all frames
    .venv/bin/python bench/recon.py --frames 60     # quick
    .venv/bin/python bench/recon.py --only sim --sim-length 62
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"

from tunnelbot.recon.metrics import compare  # noqa: E402
from tunnelbot.recon.pipeline import FrameRegistrar, ReconConfig, RGBDFrame, Sensor, make_prior  # noqa: E402
from tunnelbot.recon.pointcloud import CameraIntrinsics, CloudConfig, depth_to_points, ray_table  # noqa: E402
from tunnelbot.recon.registration import RegistrationConfig  # noqa: E402
from tunnelbot.recon.trajectory import Trajectory, invert  # noqa: E402

IR: dict[int, np.ndarray] = {}
SIM_VERSION = 2


# ---------------------------------------------------------------------------------------------
class Result:
    def __init__(self, name: str, times: np.ndarray, poses: list[np.ndarray], ms: list[float], note: str = ""):
        self.name, self.note = name, note
        self.traj = Trajectory(np.asarray(times, dtype=float), np.asarray(poses))
        self.ms = np.asarray(ms[1:] if len(ms) > 1 else ms)
        self.extra: dict = {}


def _raw_depth(cfg: ReconConfig) -> ReconConfig:
    """``cfg`` registering the depth as it comes (the peers' input), without the MRF chain."""
    return replace(cfg, depth_filter=replace(cfg.depth_filter, registration=False))


def _filter_note(cfg: ReconConfig) -> str:
    return "" if cfg.depth_filter.registration else ", raw depth"


def run_ours(name, frames, sensor, cfg, prior_kind, odometry=None) -> Result:
    prior = make_prior(prior_kind, cfg, odometry)
    T0 = odometry.interpolate(frames[0].timestamp) if (odometry is not None and prior_kind == "odometry") else None
    reg = FrameRegistrar(cfg, sensor, prior, T_world_start=T0)
    ms = []
    for f in frames:
        t0 = time.perf_counter()
        reg.register_frame(f)
        ms.append((time.perf_counter() - t0) * 1e3)
    r = Result(name, reg.times, reg.poses, ms)
    st = reg.stats[1:]
    r.extra = {
        "degenerate": sum(s.degenerate for s in st),
        "gated": sum(s.gated for s in st),
        "parts": {
            k: float(np.median([getattr(s, k) for s in st]))
            for k in ("t_cloud", "t_voxel", "t_prior", "t_icp", "t_map")
        },
        "map_mean": float(np.mean([s.t_map for s in st])),
    }
    return r


def run_o3d_icp(frames, sensor, clouds, T_start, voxel=0.02) -> Result:
    """open3d frame-to-frame point-to-plane ICP on 2 cm voxels, constant-velocity initial guess."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    prev, T, last = None, T_start.copy(), np.eye(4)
    poses, ms = [], []
    for f in frames:
        t0 = time.perf_counter()
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(clouds(f)))
        pcd = pcd.voxel_down_sample(voxel)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=voxel * 2.5, max_nn=20))
        if prev is not None:
            res = reg.registration_icp(
                pcd, prev, voxel * 2.5, last, reg.TransformationEstimationPointToPlane(),
                reg.ICPConvergenceCriteria(max_iteration=30),
            )  # fmt: skip
            last = res.transformation
            T = T @ last
        prev = pcd
        ms.append((time.perf_counter() - t0) * 1e3)
        poses.append(T.copy())
    return Result("open3d ICP f2f pt2plane 2cm", [f.timestamp for f in frames], poses, ms)


def run_o3d_rgbd(frames, sensor, T_start, gray=None) -> Result:
    """open3d RGB-D odometry (hybrid photometric + geometric term), frame to frame."""
    import cv2
    import open3d as o3d

    i = sensor.intrinsics
    K = o3d.camera.PinholeCameraIntrinsic(i.width, i.height, i.fx, i.fy, i.cx, i.cy)
    opt = o3d.pipelines.odometry.OdometryOption()
    jac = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()
    prev, T, last = None, T_start.copy(), np.eye(4)
    poses, ms = [], []
    for f in frames:
        t0 = time.perf_counter()
        g = gray(f) if gray is not None else cv2.cvtColor(f.color, cv2.COLOR_BGR2RGB)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(g)), o3d.geometry.Image(np.ascontiguousarray(f.depth.astype(np.float32))),  # noqa: E501
            depth_scale=1000.0, depth_trunc=4.5, convert_rgb_to_intensity=True,
        )  # fmt: skip
        if prev is not None:
            ok, D, _ = o3d.pipelines.odometry.compute_rgbd_odometry(rgbd, prev, K, last, jac, opt)
            if ok:
                last = D
            T = T @ last  # source = this frame, target = previous: D maps this frame into the previous
        prev = rgbd
        ms.append((time.perf_counter() - t0) * 1e3)
        poses.append(T.copy())
    return Result("open3d RGB-D odometry hybrid", [f.timestamp for f in frames], poses, ms)


def run_kiss(frames, clouds, T_start, voxel=0.05) -> Result:
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.data.deskew = False
    cfg.data.max_range = 5.0
    cfg.data.min_range = 0.3
    cfg.mapping.voxel_size = voxel
    cfg.adaptive_threshold.initial_threshold = 0.2
    cfg.adaptive_threshold.min_motion_th = 0.005
    kiss = KissICP(cfg)
    poses, ms = [], []
    for f in frames:
        t0 = time.perf_counter()
        pts = clouds(f)
        kiss.register_frame(pts, np.zeros(len(pts)))
        ms.append((time.perf_counter() - t0) * 1e3)
        poses.append(T_start @ kiss.last_pose)
    return Result(f"KISS-ICP (voxel {voxel * 100:.0f} cm)", [f.timestamp for f in frames], poses, ms)


def table(title: str, results: list[Result], gt: Trajectory) -> None:
    print(f"\n{title}")
    hdr = f"{'method':40s} {'ATE cm':>8s} {'ATE %dist':>9s} {'RPE mm':>8s} {'RPE mrad':>9s} {'med ms':>7s} {'p90 ms':>7s}  notes"  # noqa: E501
    print(hdr)
    print("-" * len(hdr))
    for r in results:
        e = compare(r.traj, gt)
        ms = r.ms if len(r.ms) else np.array([np.nan])
        pct = 100 * e.ate_rmse_m / e.distance_m if e.distance_m > 0 else float("nan")
        note = r.note
        if r.extra:
            note += f"degenerate {r.extra['degenerate']}, gated {r.extra['gated']}"
        print(
            f"{r.name:40s} {e.ate_rmse_m * 100:8.2f} {pct:9.2f} {e.rpe_trans_m * 1000:8.2f} {e.rpe_rot_rad * 1000:9.2f}"
            f" {np.median(ms):7.1f} {np.percentile(ms, 90):7.1f}  {note}"
        )
    ours = [r for r in results if r.extra]
    for r in ours:
        p = r.extra["parts"]
        print(
            f"  where the time goes ({r.name}): cloud {p['t_cloud']:.1f} + voxel {p['t_voxel']:.1f} + prior {p['t_prior']:.1f}"  # noqa: E501
            f" + ICP {p['t_icp']:.1f} + map update {p['t_map']:.1f} ms (medians; map update mean {r.extra['map_mean']:.1f} ms)"  # noqa: E501
        )
    print(f"  distance travelled (ground truth): {compare(results[0].traj, gt).distance_m:.2f} m, {len(gt)} frames")
    sys.stdout.flush()


# ---------------------------------------------------------------------------------------------
def seven_scenes(args) -> None:
    from tunnelbot.drivers.rgbd_dataset import FrameDirectory

    path = DATA / "7scenes-kitchen-a"
    if not path.exists():
        print(f"(a) skipped: {path} not found")
        return
    ds = FrameDirectory(path, limit=args.frames)
    i = ds.intrinsics
    sensor = Sensor(CameraIntrinsics(width=i.width, height=i.height, fx=i.fx, fy=i.fy, cx=i.cx, cy=i.cy))
    raw = [ds.read(k) for k in ds.indices]
    frames = [RGBDFrame(f.timestamp, f.depth, f.color, f.index) for f in raw]
    gt = Trajectory.from_lists([f.timestamp for f in raw], [f.T_world_camera for f in raw])
    rays = ray_table(sensor.intrinsics)
    cc = CloudConfig()

    def clouds(f):
        return depth_to_points(f.depth, rays, cc, stride=2)

    T0 = gt.poses[0]
    cfg = ReconConfig()
    results = []
    for kind, c in (("constant-velocity", cfg), ("constant-velocity", _raw_depth(cfg)), ("none", cfg)):
        r = run_ours(f"ours, prior {kind}" + _filter_note(c), frames, sensor, c, kind)
        r.traj = r.traj.transformed(T_left=T0)
        results.append(r)
    if "o3d-icp" in args.peers:
        results.append(run_o3d_icp(frames, sensor, clouds, T0))
    if "kiss" in args.peers:
        results.append(run_kiss(frames, clouds, T0, voxel=0.05))
    if "o3d-rgbd" in args.peers:
        results.append(run_o3d_rgbd(frames, sensor, T0))
    table(
        f"(a) 7-Scenes kitchen-a, {len(frames)} frames, 640x480 (no odometry: the odometry prior does not apply)",
        results,
        gt,
    )


# ---------------------------------------------------------------------------------------------
def simulate(args, render: bool = True):
    """Drive the twins' vehicle down the world's roadway; return frames, truth, telemetry, sensor.

    ``render=False`` replays only the physics (same seeds, same truth) to recover the telemetry of a
    sequence cached before it was recorded."""
    from tunnelbot.hil_mocks.kinect_sim import KinectSim
    from tunnelbot.hil_mocks.vehicle import TrackedVehicle, VehicleParams
    from tunnelbot.hil_mocks.world import TunnelWorld, WorldConfig
    from tunnelbot.recon.kinect_geometry import DepthCamera, camera_from, undistort_normalized

    L = args.sim_length
    wcfg = WorldConfig(
        seed=7, length=L + 8.0, curvature=0.03, curve_start=L * 0.72, curve_length=L * 0.2, slope=0.06,
        featureless_start=L * 0.3, featureless_length=max(15.0, L * 0.27), section="arch",
    )  # fmt: skip
    world = TunnelWorld(wcfg)
    # a wet, soft coal floor on a 3.4 degree climb: the tracks slip a few percent (Janosi-Hanamoto)
    params = VehicleParams(traction=0.45, shear_modulus=0.05)
    tilt_rng = np.random.default_rng(11)
    veh = TrackedVehicle(params, world, seed=3, start_s=1.0)
    sim = KinectSim(world, seed=5, color=False)
    di = sim.depth_intrinsics
    cam = camera_from(
        {k: getattr(di, k) for k in ("width", "height", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")},
        DepthCamera,
    )
    intr = CameraIntrinsics(width=di.width, height=di.height, fx=di.fx, fy=di.fy, cx=di.cx, cy=di.cy)

    def undist(u, v):
        return undistort_normalized((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, cam)

    sensor = Sensor(intr, sim.T_base_kinect, ray_table(intr, undist))
    r = params.sprocket_radius
    B_eff = params.track_gauge / params.steering_efficiency  # what the robot's controller and odometry use
    dt, frame_dt = 0.002, 1.0 / args.sim_rate
    frames, truth, telemetry = [], [], []
    t, next_frame, s_end, n_step = 0.0, 0.0, 1.0 + L, 0
    v_cmd = 0.0
    while True:
        T = veh.T_world_base
        s, d = world.project(np.array([T[0, 3]]), np.array([T[1, 3]]))
        s, d = float(s[0]), float(d[0])
        if s >= s_end:
            break
        # stop-and-go: drive 6 s, stop 2 s (scan pauses); accelerate smoothly
        phase = t % 8.0
        v_target = args.sim_speed if phase < 6.0 else 0.0
        v_cmd += np.clip(v_target - v_cmd, -0.8 * dt, 0.8 * dt)
        yaw = math.atan2(T[1, 0], T[0, 0])
        psi = float(world.heading(np.array([s]))[0])
        err = math.atan2(math.sin(psi - yaw), math.cos(psi - yaw))
        w_cmd = v_cmd * (1.5 * err - 0.8 * d) + v_cmd * wcfg.curvature * (wcfg.curve_start <= s <= wcfg.curve_end)
        wl = (v_cmd - w_cmd * B_eff / 2) / r
        wr = (v_cmd + w_cmd * B_eff / 2) / r
        veh.step(dt, wl, wr)
        t += dt
        n_step += 1
        pitch, roll = veh.tilt_reading(tilt_rng)  # drawn every step: the RNG stream (and the cache) stays as it was
        if n_step % 5 == 0:  # 100 Hz telemetry: accumulated sprocket angles (the encoders) and the tilt reading
            telemetry.append((t, veh.sprocket_angle[0], veh.sprocket_angle[1], pitch, roll))
        if t + 1e-9 >= next_frame:
            next_frame += frame_dt
            Tw = veh.T_world_base.copy()
            if render:
                fr = sim.render(Tw, t, color=False)
                IR[len(frames)] = fr.ir  # RGB-D odometry's intensity image
                frames.append(RGBDFrame(t, fr.depth, None, len(frames)))
            else:
                frames.append(RGBDFrame(t, np.zeros((1, 1), np.float32), None, len(frames)))
            truth.append(Tw)
    gt = Trajectory.from_lists([f.timestamp for f in frames], truth)
    return frames, gt, np.array(telemetry), sensor, wcfg, veh


def cached_simulation(args):
    """The simulated sequence, cached (rendering dominates: ~0.5 s per Kinect frame here).

    A sequence cached before the telemetry was recorded gets it from a physics-only replay
    (same seeds: the truth must come out identical, which is checked)."""
    import pickle

    key = f"L{args.sim_length:g}_v{args.sim_speed:g}_r{args.sim_rate:g}_s{SIM_VERSION}"
    path = Path(args.cache) / f"recon-sim-{key}.pkl"
    if path.exists() and not args.no_cache:
        with open(path, "rb") as f:
            data = pickle.load(f)
        IR.update(data.pop("ir"))
        print(f"\n[sim] {path}: cached sequence")
        if "telemetry" not in data:
            t0 = time.perf_counter()
            _, gt, telemetry, *_ = simulate(args, render=False)
            if len(gt) != len(data["gt"]) or np.abs(gt.poses - data["gt"].poses).max() > 1e-9:
                raise SystemExit(f"{path}: the physics replay does not reproduce the cached truth; use --no-cache")
            data["telemetry"] = telemetry
            with open(path, "wb") as f:
                pickle.dump({**data, "ir": dict(IR)}, f)
            print(f"[sim] telemetry recovered by a physics replay in {time.perf_counter() - t0:.0f} s")
        return data
    t0 = time.perf_counter()
    frames, gt, telemetry, sensor, wcfg, veh = simulate(args)
    data = {"frames": frames, "gt": gt, "telemetry": telemetry, "sensor": sensor, "wcfg": wcfg, "slip": veh.slip}
    print(f"\n[sim] {len(frames)} frames at {args.sim_rate:g} Hz rendered in {time.perf_counter() - t0:.0f} s")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump({**data, "ir": dict(IR)}, f)
    return data


def encoder_odometry(telemetry: np.ndarray, T_start: np.ndarray) -> Trajectory:
    """The robot's own odometry (``robot.odometry.Odometry``) on the simulated 100 Hz telemetry.

    Encoder counts are the sprocket angles quantised to the configured counts per sprocket turn;
    the track travel they give exceeds the ground travel by the slip, and the turn is integrated
    with the configured effective gauge (gauge / steering_efficiency) — so in the curve, where
    the soft floor lets the tracks skid, the odometry over-turns, as a real skid-steer's does.
    Pitch/roll come through the odometry's tilt filter (acceleration-compensated)."""
    from tunnelbot.robot.config import load_config
    from tunnelbot.robot.kinematics import TrackKinematics
    from tunnelbot.robot.odometry import Odometry

    g = load_config(ROOT / "configs" / "tunnelbot.yaml").geometry
    ticks_per_turn = g.encoder_ticks_per_rev * g.track_gear_ratio
    odo = Odometry(TrackKinematics.from_geometry(g), 2 * math.pi * g.sprocket_radius / ticks_per_turn)
    odo.set_pose(T_start)
    times, poses = [], []
    if telemetry[0, 0] > 0:  # the counts start at 0 when the vehicle does
        telemetry = np.vstack([[0.0, 0.0, 0.0, *telemetry[0, 3:]], telemetry])
    for t, al, ar, pitch, roll in telemetry:
        us = int(t * 1e6 + 0.5)
        pose = odo.update(
            board_time_us=us, host_rx_ns=us * 1000, left_ticks=int(al / (2 * math.pi) * ticks_per_turn),
            right_ticks=int(ar / (2 * math.pi) * ticks_per_turn), pitch=pitch, roll=roll,
        )  # fmt: skip
        if pose is not None:
            times.append(t)
            poses.append(pose.T_world_base)
    return Trajectory.from_lists(times, poses)


def sim_bench(args) -> None:
    try:
        import tunnelbot.hil_mocks.kinect_sim  # noqa: F401
    except ImportError as err:
        print(f"(b) skipped: {err}")
        return
    data = cached_simulation(args)
    frames, gt, sensor, wcfg = data["frames"], data["gt"], data["sensor"], data["wcfg"]
    odo = encoder_odometry(data["telemetry"], gt.poses[0])
    print(
        f"[sim] truth distance {gt.distance():.1f} m, featureless span"
        f" {wcfg.featureless_span[0]:.1f}..{wcfg.featureless_span[1]:.1f} m"
    )
    if args.frames:
        frames = frames[: args.frames]
        gt = Trajectory(gt.times[: args.frames], gt.poses[: args.frames])
    rays = sensor.ray_table()
    cc = CloudConfig()

    def clouds(f):
        return depth_to_points(f.depth, rays, cc, sensor.T_base_camera, stride=2)

    reg = RegistrationConfig(
        map_voxel=0.05, source_voxel=0.08, keyframe_distance=0.15, final_correspondence=0.05, kernel=0.02
    )
    cfg = ReconConfig(registration=reg)
    T0 = gt.poses[0]
    results = []
    odo_f = Trajectory(odo.times.copy(), odo.poses.copy())
    results.append(Result("wheel odometry alone", odo_f.times, list(odo_f.poses), []))
    for kind, c in (("odometry", cfg), ("odometry", _raw_depth(cfg)), ("constant-velocity", cfg), ("none", cfg)):
        r = run_ours(f"ours, prior {kind}" + _filter_note(c), frames, sensor, c, kind, odometry=odo)
        if kind != "odometry":
            r.traj = r.traj.transformed(T_left=T0)
        results.append(r)
    if "o3d-icp" in args.peers:
        results.append(run_o3d_icp(frames, sensor, clouds, T0, voxel=0.05))
        results[-1].name = "open3d ICP f2f pt2plane 5cm"
    if "kiss" in args.peers:
        results.append(run_kiss(frames, clouds, T0, voxel=0.1))
    if "o3d-rgbd" in args.peers:

        def ir_gray(f):
            ir = IR[f.index]
            g = np.clip(np.sqrt(ir / 65535.0) * 255, 0, 255).astype(np.uint8)
            return np.repeat(g[..., None], 3, axis=2)

        rgbd_sensor = sensor
        r = run_o3d_rgbd(frames, rgbd_sensor, T0 @ sensor.T_base_camera, gray=ir_gray)
        r.traj = r.traj.transformed(T_right=invert(sensor.T_base_camera))
        r.note = "IR as intensity; pinhole (distorted depth) "
        results.append(r)
    table(
        f"(b) simulated roadway: {len(frames)} frames, Kinect v2 512x424 at {args.sim_rate:g} Hz, stop-and-go,"
        f" featureless {wcfg.featureless_length:.0f} m, curve {wcfg.curvature} 1/m",
        results,
        gt,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=None, help="use the first N frames of each data set")
    ap.add_argument("--only", choices=("7scenes", "sim"), default=None)
    ap.add_argument("--peers", default="o3d-icp,kiss,o3d-rgbd", help="comma list of o3d-icp, kiss, o3d-rgbd (or '')")
    ap.add_argument("--sim-length", type=float, default=62.0, help="m of roadway to drive")
    ap.add_argument("--sim-speed", type=float, default=0.4, help="m/s cruise")
    ap.add_argument("--sim-rate", type=float, default=5.0, help="Kinect frames per second used")
    ap.add_argument("--cache", default="/tmp/tunnelbot-bench-cache", help="where the simulated sequence is kept")
    ap.add_argument("--no-cache", action="store_true", help="re-simulate even when cached")
    args = ap.parse_args()
    args.peers = set(p for p in args.peers.split(",") if p)
    print(f"recon bench  (open3d, numpy {np.__version__}; times are per frame on this machine, load as it is)")
    if args.only in (None, "7scenes"):
        seven_scenes(args)
    if args.only in (None, "sim"):
        sim_bench(args)


if __name__ == "__main__":
    main()
