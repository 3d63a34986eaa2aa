"""Reconstruction bench: our prior-fused ICP against open3d ICP, open3d RGB-D odometry and KISS-ICP.

Every method on the same frames and the same depth-derived clouds (ours also runs its depth
filter chain, as `reconstruct` does; its "raw depth" row is without it). Ours runs with ONE
configuration, the defaults, everywhere: the scene's lengths follow its range (recon.scale).

(a1) ../shared/data/7scenes-kitchen-a (real Kinect v1, 300 frames, poses = reference).
(a2) the same, every 10th frame, with a simulated wheel odometry (the reference's increments,
     translation x1.03, 1 cm and 0.5 deg RMS noise a step), from frame 0 and from frame 5.
(a3) the same scene at 0.4 times its size (depth and reference scaled: 0.4-1.2 m views), every
     2nd frame, behind a grid of one-pixel depth holes every 4th row and column.
(b) a simulated roadway from the twins' world (hil_mocks.world + vehicle + kinect_sim): the
    vehicle drives the centreline with track slip and stops, through a featureless span and a
    curve; the wheel odometry is the robot's own (robot.odometry.Odometry) on 100 Hz encoder
    counts (sprocket angles: track travel, which exceeds the ground travel by the slip) and tilt
    readings, with the configured effective gauge — on this soft floor the tracks skid in the
    curve and the odometry over-turns ~12x; ground truth is the vehicle's true pose.

Printed per method: ATE RMSE after a fitted rigid (Umeyama, no scale) alignment, named as
aligned, RPE (per frame); for the roadway also what a surveyor reads, tied at the start station
(end error, % of distance, height, 10 m segment error); and median / p90 time per frame for
everything after the depth frame arrives (cloud, downsampling, normals where the method needs
them, registration, map update).

    .venv/bin/python bench/recon.py                 # both, all frames
    .venv/bin/python bench/recon.py --frames 60     # quick
    .venv/bin/python bench/recon.py --only sim --sim-length 62
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"

from tunnelbot.recon.metrics import compare, survey_errors  # noqa: E402
from tunnelbot.recon.pipeline import ReconConfig, RGBDFrame, Sensor, reconstruct  # noqa: E402
from tunnelbot.recon.pointcloud import CameraIntrinsics, CloudConfig, depth_to_points, ray_table  # noqa: E402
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


def run_ours(name, frames, sensor, cfg, prior_kind, odometry=None, levelling=None) -> Result:
    """Ours through the library call ``reconstruct`` (what the command line runs), without fusion."""
    res = reconstruct(lambda: iter(frames), sensor, replace(cfg, prior=prior_kind), odometry=odometry,
                      levelling=levelling, fuse=False, source=name)  # fmt: skip
    tr = res.after
    r = Result(name, tr.times, list(tr.poses), [s.t_total for s in res.stats])
    st = res.stats[1:]
    sc = res.metrics.get("scale") or {}
    r.extra = {
        "degenerate": sum(s.degenerate for s in st),
        "gated": sum(s.gated for s in st),
        "scale": sc.get("factor"),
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


def table(title: str, results: list[Result], gt: Trajectory, *, survey: bool = False) -> None:
    """ATE after a fitted 6-DoF alignment (named as aligned) and RPE; with ``survey`` also the errors a
    surveyor reads, tied at the start station (end error, % of distance, height, 10 m segments)."""
    print(f"\n{title}")
    hdr = (f"{'method':44s} {'ATE cm':>7s} {'ATE %d':>6s} {'RPE mm':>7s} {'RPE mrad':>8s}"
           + (f" {'end cm':>7s} {'end %':>6s} {'dz cm':>6s} {'10m %':>6s}" if survey else "")
           + f" {'med ms':>7s} {'p90 ms':>7s}  notes")  # fmt: skip
    print(hdr)
    print("-" * len(hdr))
    for r in results:
        e = compare(r.traj, gt)
        ms = r.ms if len(r.ms) else np.array([np.nan])
        pct = 100 * e.ate_rmse_m / e.distance_m if e.distance_m > 0 else float("nan")
        note = r.note
        if r.extra:
            note += f"degenerate {r.extra['degenerate']}, gated {r.extra['gated']}"
            if r.extra.get("scale") is not None:
                note += f", lengths x{r.extra['scale']:.2f}"
        cols = ""
        if survey:
            s = survey_errors(r.traj, gt)
            seg = s.segment(10.0)
            seg_t = f"{seg.translation_percent:6.2f}" if seg is not None else f"{'-':>6s}"
            cols = (f" {100 * s.end_error_m:7.2f} {s.end_error_percent or 0:6.2f} {100 * s.end_height_error_m:+6.1f}"
                    f" {seg_t}")  # fmt: skip
        print(
            f"{r.name:44s} {e.ate_rmse_m * 100:7.2f} {pct:6.2f} {e.rpe_trans_m * 1000:7.2f} {e.rpe_rot_rad * 1000:8.2f}"
            f"{cols} {np.median(ms):7.1f} {np.percentile(ms, 90):7.1f}  {note}"
        )
    print(f"  distance travelled (ground truth): {compare(results[0].traj, gt).distance_m:.2f} m, {len(gt)} frames")
    sys.stdout.flush()


# ---------------------------------------------------------------------------------------------
def simulated_odometry(gt: Trajectory, seed: int, *, scale: float = 1.03, trans: float = 0.01, rot_deg: float = 0.5):
    """A wheel odometry made from the reference: its increments with the translation x ``scale`` and
    ``trans`` m / ``rot_deg`` deg RMS of noise per step (the survey-accuracy issue's model)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    P = gt.poses
    T, out = P[0].copy(), [P[0].copy()]
    for a, b in itertools.pairwise(P):
        d = invert(a) @ b
        d[:3, 3] *= scale
        n = np.eye(4)
        n[:3, :3] = Rotation.from_rotvec(rng.normal(0, np.radians(rot_deg) / np.sqrt(3), 3)).as_matrix()
        n[:3, 3] = rng.normal(0, trans / np.sqrt(3), 3)
        T = T @ d @ n
        out.append(T.copy())
    return Trajectory(gt.times.copy(), np.array(out))


def _scene(raw, step: int = 1, offset: int = 0, depth_scale: float = 1.0, holes: int = 0):
    """Frames and reference of a 7-Scenes sequence, thinned, and scaled (a scene ``depth_scale`` times the
    size: depth and the reference's translations) with a grid of one-pixel holes every ``holes`` pixels."""
    sel = raw[offset::step]
    frames = []
    for f in sel:
        d = f.depth * np.float32(depth_scale)
        if holes:
            d = d.copy()
            d[::holes, :] = 0
            d[:, ::holes] = 0
        frames.append(RGBDFrame(f.timestamp, d, f.color, f.index))
    P = np.array([f.T_world_camera for f in sel])
    P[:, :3, 3] *= depth_scale
    return frames, Trajectory(np.array([f.timestamp for f in sel]), P)


def _peers(args, results, frames, sensor, T0, *, voxel: float, kiss_voxel: float) -> None:
    rays = ray_table(sensor.intrinsics)
    cc = CloudConfig(min_depth=0.05)

    def clouds(f):
        return depth_to_points(f.depth, rays, cc, stride=2)

    if "o3d-icp" in args.peers:
        results.append(run_o3d_icp(frames, sensor, clouds, T0, voxel=voxel))
        results[-1].name = f"open3d ICP f2f pt2plane {voxel * 100:g} cm"
    if "kiss" in args.peers:
        results.append(run_kiss(frames, clouds, T0, voxel=kiss_voxel))
    if "o3d-rgbd" in args.peers:
        results.append(run_o3d_rgbd(frames, sensor, T0))


def seven_scenes(args) -> None:
    """(a) 7-Scenes kitchen-a with the defaults: every frame; every 10th with a simulated wheel odometry;
    and the same scene at 0.4 times its size (0.4-1.2 m views) behind a grid of one-pixel depth holes."""
    from tunnelbot.drivers.rgbd_dataset import FrameDirectory

    path = DATA / "7scenes-kitchen-a"
    if not path.exists():
        print(f"(a) skipped: {path} not found")
        return
    ds = FrameDirectory(path, limit=args.frames)
    i = ds.intrinsics
    sensor = Sensor(CameraIntrinsics(width=i.width, height=i.height, fx=i.fx, fy=i.fy, cx=i.cx, cy=i.cy))
    raw = [ds.read(k) for k in ds.indices]
    cfg = ReconConfig()

    frames, gt = _scene(raw)
    T0 = gt.poses[0]
    results = []
    for kind, c in (("auto", cfg), ("auto", _raw_depth(cfg)), ("none", cfg)):
        r = run_ours(f"ours, defaults, prior {kind}" + _filter_note(c), frames, sensor, c, kind)
        r.traj = r.traj.transformed(T_left=T0)
        results.append(r)
    _peers(args, results, frames, sensor, T0, voxel=0.02, kiss_voxel=0.05)
    table(f"(a1) 7-Scenes kitchen-a, {len(frames)} frames, 640x480, no odometry (target: ours <= 2.3 cm)", results, gt)

    for offset, seed in ((0, 0), (5, 1)):
        frames, gt = _scene(raw, step=10, offset=offset)
        odo = simulated_odometry(gt, seed)
        T0 = gt.poses[0]
        results = [Result("simulated wheel odometry alone", odo.times, list(odo.poses), [])]
        results.append(run_ours("ours, defaults, prior auto (the odometry)", frames, sensor, cfg, "auto", odo))
        r = run_ours("ours, defaults, prior constant-velocity", frames, sensor, cfg, "constant-velocity")
        r.traj = r.traj.transformed(T_left=T0)
        results.append(r)
        _peers(args, results, frames, sensor, T0, voxel=0.02, kiss_voxel=0.05)
        table(f"(a2) 7-Scenes kitchen-a every 10th frame from {offset} ({len(frames)}), simulated odometry"
              f" (x1.03, 1 cm + 0.5 deg a step, seed {seed}); target: ours <= 1.2 cm and <= the odometry",
              results, gt)  # fmt: skip

    frames, gt = _scene(raw, step=2, depth_scale=0.4, holes=4)
    T0 = gt.poses[0]
    results = [run_ours("ours, defaults, prior auto", frames, sensor, cfg, "auto")]
    results[0].traj = results[0].traj.transformed(T_left=T0)
    _peers(args, results, frames, sensor, T0, voxel=0.008, kiss_voxel=0.02)
    table(f"(a3) close range: kitchen-a at 0.4 x its size (0.4-1.2 m views), every 2nd frame ({len(frames)}),"
          " one-pixel holes every 4th row and column; same defaults (peers' voxels set by hand for this scale)",
          results, gt)  # fmt: skip


# ---------------------------------------------------------------------------------------------
def simulate(args, render: bool = True):
    """Drive the twins' vehicle down the world's roadway; return frames, truth, telemetry, sensor.

    ``render=False`` replays only the physics (same seeds, same truth) to recover the telemetry of a
    sequence cached before it was recorded."""
    from tunnelbot.hil_mocks.kinect_sim import KinectSim
    from tunnelbot.hil_mocks.vehicle import TrackedVehicle, VehicleParams
    from tunnelbot.hil_mocks.world import TunnelWorld
    from tunnelbot.hil_mocks.world_config import WorldConfig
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

    cfg = ReconConfig()  # the defaults, as for every other scene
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
        f" featureless {wcfg.featureless_length:.0f} m, curve {wcfg.curvature} 1/m (defaults)",
        results,
        gt,
        survey=True,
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
