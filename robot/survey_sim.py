"""A stop-and-scan survey of a demo world, simulated faster than real time, for the accuracy benches.

The demo drives the twins in real time through the boards, the CAN bus and the serial link:
right for proving the stack, too slow to measure accuracy over eight seeds and 100 m roadways.
This drives the same vehicle physics (``hil_mocks.vehicle``) on the same worlds
(``robot.demo_twins.demo_world``) with the same pieces the robot uses — the odometry
(``robot.odometry.Odometry`` on 100 Hz encoder counts and tilt readings), the drive controller,
the route follower, the braking to each station, the levelling spin (``robot.levelling.level``)
— and renders the Kinect frames at the stations (``hil_mocks.kinect_sim``). What it leaves out is
timing: the link, the boards' motor loops and the camera's delivery.

    from .survey_sim import simulate_survey
    s = simulate_survey(24.0, seed=3)      # frames, odometry, truth, levelling stations

``bench/survey.py`` measures survey accuracy on it; the levelling spin's tests run on it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from ..hil_mocks.kinect_sim import KinectSim
from ..hil_mocks.vehicle import TrackedVehicle, VehicleParams
from ..hil_mocks.world import TunnelWorld
from ..hil_mocks.world_config import WorldConfig
from ..recon.kinect_geometry import DepthCamera, camera_from, undistort_normalized
from ..recon.levelling import LevelStation
from ..recon.pipeline import RGBDFrame, Sensor
from ..recon.pointcloud import CameraIntrinsics, ray_table
from ..recon.trajectory import Trajectory
from ..typed_yaml import from_mapping
from .config import load_config
from .demo_twins import FLIPPERS_RAISED, demo_world
from .drive import DriveController, RouteFollower, wrap_angle
from .kinematics import TrackKinematics
from .levelling import level
from .mission import slow_on_the_same_arc
from .odometry import Odometry, OdometryNoise
from .route import Levelling, route_from_centreline

PHYSICS_DT = 0.002  # s
TELEMETRY_EVERY = 5  # physics steps: 100 Hz telemetry, as the host board sends it
CONTROL_EVERY = 10  # physics steps: the robot's 50 Hz control loop


@dataclass
class Survey:
    """What a simulated survey recorded, as plain data for ``recon.pipeline.reconstruct``."""

    frames: list[RGBDFrame]
    truth: Trajectory  # T_world_base at the frames
    odometry: Trajectory  # the robot's odometry (100 Hz), anchored at the true start pose
    levelling: list[LevelStation]
    tilt_bias: tuple[float, float]  # the twin's tilt sensor bias (pitch, roll), rad
    sensor: Sensor
    world: dict  # the world map (demo_world)
    world_truth: dict
    seconds: float  # wall time the simulation took
    sim_seconds: float
    notes: list[str] = field(default_factory=list)
    spin_frames: list[int] = field(default_factory=list)  # indices of the frames taken at levelling stands


class _Sim:
    """The vehicle, its odometry and its controller, stepped on the simulation clock."""

    def __init__(self, world: TunnelWorld, seed: int, config) -> None:
        g = config.geometry
        self.config = config
        self.vehicle = TrackedVehicle(VehicleParams.from_config(g), world, seed=seed, start_s=1.0)
        self.kin = TrackKinematics.from_geometry(g)
        self.ticks_per_turn = g.encoder_ticks_per_rev * g.track_gear_ratio
        self.r = g.sprocket_radius
        self.odometry = Odometry(
            self.kin,
            g.metres_per_tick,
            history=400_000,
            noise=OdometryNoise(tilt_noise=config.sensors.tilt.noise_std),
            max_speed=max(2 * config.limits.max_track_speed, 1.0),
            tilt_mount=config.sensors.tilt.mount.matrix()[:3, :3],
        )  # the robot's own (robot.py)
        self.controller = DriveController(self.kin, config.limits)
        self.rng = np.random.default_rng([seed, 0x5E45])
        self.t = 0.0
        self.n = 0
        self.left = self.right = 0.0  # track speed commands (m/s)
        self.flippers = FLIPPERS_RAISED
        self.odometry.set_pose(self.vehicle.T_world_base)

    def clock_ns(self) -> int:
        return round(self.t * 1e9)

    def step(self) -> None:
        self.vehicle.step(PHYSICS_DT, self.left / self.r, self.right / self.r, self.flippers)
        self.t += PHYSICS_DT
        self.n += 1
        pitch, roll = self.vehicle.tilt_reading(self.rng)
        if self.n % TELEMETRY_EVERY == 0:
            us = round(self.t * 1e6)
            a = self.vehicle.sprocket_angle
            self.odometry.update(board_time_us=us, host_rx_ns=us * 1000,
                                 left_ticks=int(a[0] / (2 * math.pi) * self.ticks_per_turn),
                                 right_ticks=int(a[1] / (2 * math.pi) * self.ticks_per_turn),
                                 pitch=pitch, roll=roll)  # fmt: skip
        if self.n % CONTROL_EVERY == 0:
            cmd = self.controller.step(CONTROL_EVERY * PHYSICS_DT)
            self.left, self.right = cmd.left, cmd.right

    def run(self, seconds: float) -> None:
        for _ in range(max(1, round(seconds / PHYSICS_DT))):
            self.step()

    def pose(self):
        while self.odometry.latest() is None:
            self.step()
        return self.odometry.latest()

    def settle(self, timeout: float = 5.0) -> None:
        """Until the odometry reports standstill for 0.3 s (the capture's rule)."""
        self.controller.stop()
        still, end = 0.0, self.t + timeout
        while self.t < end:
            self.run(0.01)
            p = self.pose()
            still = still + 0.01 if abs(p.v) < 0.01 and abs(p.omega) < 0.02 else 0.0
            if still >= 0.3:
                return

    def turn(self, angle: float, rate: float = 0.6, tolerance: float = 0.01) -> str | None:
        """Pivot by ``angle`` as the odometry measures it (the capture's pivot)."""
        last = self.pose().yaw
        turned, end = 0.0, self.t + 10.0 + 3.0 * abs(angle) / rate
        while self.t < end:
            yaw = self.pose().yaw
            turned += wrap_angle(yaw - last)
            last = yaw
            err = angle - turned
            if abs(err) <= tolerance:
                self.controller.stop()
                return None
            self.controller.request(0.0, math.copysign(min(rate, max(0.1, 2.0 * abs(err))), err))
            self.run(CONTROL_EVERY * PHYSICS_DT)
        self.controller.stop()
        return f"pivot of {angle:+.2f} rad reached only {turned:+.2f} rad"


def simulate_survey(
    length: float = 24.0,
    seed: int = 1,
    *,
    spacing: float = 0.5,
    frames_per_scan: int = 2,
    speed: float = 0.5,
    levelling: Levelling | None = Levelling(),
    levelling_turns: tuple[float, ...] | None = None,
    world_map: dict | None = None,
    color: bool = False,
    progress: Callable[[str], None] | None = None,
) -> Survey:
    """Drive the demo route of ``demo_world(length, seed)`` (or ``world_map``), levelling at the start and
    every ``levelling.every`` m (None: no spin), stop-and-scanning every ``spacing`` m."""
    t_wall = time.perf_counter()
    config = load_config()
    wmap = world_map if world_map is not None else demo_world(length, seed)
    world = TunnelWorld(from_mapping(WorldConfig, wmap, source="demo world"))
    sim = _Sim(world, seed, config)
    camera = KinectSim(world, T_base_kinect=config.sensors.kinect.matrix(), seed=seed, color=color)
    T0 = sim.vehicle.T_world_base
    yaw0 = math.atan2(T0[1, 0], T0[0, 0])
    route = route_from_centreline(world.route(0.25), start_xy_yaw=(float(T0[0, 3]), float(T0[1, 3]), yaw0),
                                  start_z=float(T0[2, 3]), spacing=0.5, end_margin=1.0, speed=speed,
                                  capture="stop-and-scan", scan_spacing=spacing, flippers=FLIPPERS_RAISED)  # fmt: skip
    lim = config.limits
    follower = RouteFollower(route.points, max_v=min(speed, lim.max_linear_speed), max_omega=lim.max_angular_speed,
                             lookahead=0.5, tolerance=0.15)  # fmt: skip
    stations = route.stations(spacing)
    frames: list[RGBDFrame] = []
    truth: list[np.ndarray] = []
    level_stations: list[LevelStation] = []
    notes: list[str] = []

    spin_frames: list[int] = []

    def grab(n: int, levelling: bool = False) -> None:
        sim.run(1 / 30)  # the frame exposed while braking is dropped (the capture's skip_frames)
        for _ in range(n):
            sim.run(1 / 30)
            T = sim.vehicle.T_world_base.copy()
            fr = camera.render(T, sim.t, color=color)
            if levelling:
                spin_frames.append(len(frames))
            frames.append(RGBDFrame(sim.t, fr.depth, fr.color if color else None, len(frames)))
            truth.append(T)

    def scan() -> None:
        sim.settle()
        grab(frames_per_scan)

    def spin(s: float) -> None:
        if levelling is None:
            return
        sim.settle()
        out = level(sim.odometry, levelling, turn=sim.turn, settle=sim.settle, wait=sim.run, clock=sim.clock_ns,
                    scan=lambda k: grab(1, levelling=True), turns=levelling_turns)  # fmt: skip
        if out.applied and out.station is not None:
            level_stations.append(out.station)
        else:
            notes.append(f"at {s:.1f} m: {out.why}")

    spin(0.0)
    next_level = math.inf if levelling is None or levelling.every is None else levelling.every
    k = 0
    scan()
    k = 1
    decel = 0.8 * lim.max_linear_accel
    while True:
        p = sim.pose()
        v, w, done = follower.command(p.position[0], p.position[1], p.yaw)
        if k < len(stations) and (done or follower.progress >= stations[k] - 1e-6):
            scan()
            if follower.progress >= next_level - 1e-6 and not done:
                spin(follower.progress)
                next_level = follower.progress + (levelling.every or math.inf)
            k += 1
            if progress is not None and k % 20 == 0:
                progress(f"  {follower.progress:.0f}/{route.length:.0f} m, {len(frames)} frames, sim {sim.t:.0f} s")
            continue
        if done or sim.t > 60 + 6 * route.length / speed:
            break
        r = sim.vehicle.range_reading(sim.rng)
        if r is not None and r < lim.stop_distance(max(p.v, 0.0)) and p.v > 0:  # the supervisor's range stop
            notes.append(f"route ended at {follower.progress:.1f} m of {route.length:.1f} m: obstacle {r:.2f} m ahead")
            scan()
            break
        if k < len(stations):
            to_go = float(stations[k]) - follower.progress
            v, w = slow_on_the_same_arc(v, w, max(0.05, math.sqrt(2.0 * decel * max(0.0, to_go))))
        sim.controller.request(v, w)
        sim.run(CONTROL_EVERY * PHYSICS_DT)
    hist = sim.odometry.history()
    odo = Trajectory.from_lists([h.t_ns * 1e-9 for h in hist], [h.T_world_base for h in hist])
    di = camera.depth_intrinsics
    cam = camera_from({k: getattr(di, k) for k in ("width", "height", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2",
                                                    "k3")}, DepthCamera)  # fmt: skip
    intr = CameraIntrinsics(width=di.width, height=di.height, fx=di.fx, fy=di.fy, cx=di.cx, cy=di.cy)
    rays = ray_table(intr, lambda u, v: undistort_normalized((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, cam))
    return Survey(
        frames=frames,
        truth=Trajectory.from_lists([f.timestamp for f in frames], truth),
        odometry=odo,
        levelling=level_stations,
        tilt_bias=tuple(sim.vehicle.tilt_bias),
        sensor=Sensor(intr, camera.T_base_kinect, rays),
        world=wmap,
        world_truth=world.truth(),
        seconds=time.perf_counter() - t_wall,
        sim_seconds=sim.t,
        notes=notes,
        spin_frames=spin_frames,
    )


def with_levelling(levelling: Levelling | None, **changes) -> Levelling | None:
    return None if levelling is None else replace(levelling, **changes)
