"""The reconstruction pipeline: register every frame, optimise the pose graph, fuse, write outputs.

:class:`FrameRegistrar` reads like the algorithm (KISS-ICP's ``register_frame`` is the
model): preprocess → cloud → voxelize → prior increment → fused ICP → map update. Each
step is a small object or function built from a typed, frozen config; ``ReconConfig``
loads from YAML with the project's schema loader (the CLI does that: this room imports
nothing else of ours). Input is plain data — depth in millimetres, optional color,
timestamps, optional odometry and ground truth — so any dataset or recording reader
feeds it.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .depth_filter import DepthFilterConfig, DepthPreprocessor
from .errors import InputDataError, ReconError
from .fusion import FusionConfig, TSDFFusion
from .levelling import LevelStation, level_odometry
from .metrics import compare, survey_errors
from .pointcloud import (
    CameraIntrinsics,
    Cloud,
    CloudConfig,
    depth_to_cloud,
    depth_to_points,
    fill_pinholes,
    ray_table,
    voxel_downsample,
)
from .posegraph import LoopClosure, PoseGraphConfig, find_loop_closures, optimise
from .priors import (
    PIVOT,
    ConstantVelocityConfig,
    ConstantVelocityPrior,
    MotionPrior,
    NoPrior,
    OdometryNoise,
    OdometryPrior,
    PriorKind,
    SlipCalibration,
    TiltBiasConfig,
    estimate_tilt_bias,
    pivot_turn_ratio,
)
from .registration import LocalMap, RegistrationConfig, RegistrationResult, register
from .scale import ScaleConfig, scale_factor, scaled, scene_range
from .trajectory import Trajectory, invert, rotation_angle, write_tum

log = logging.getLogger(__name__)

__all__ = [
    "FrameRegistrar",
    "RGBDFrame",
    "ReconConfig",
    "ReconResult",
    "Sensor",
    "depth_preprocess",
    "fuse_frames",
    "make_prior",
    "reconstruct",
]


Preprocess = Callable[[np.ndarray, "np.ndarray | None"], np.ndarray]
"""``preprocess(depth_mm, color) -> depth_mm``: depth filters plug in here, before the cloud."""


class _MillimetreFilter:
    """:class:`~.depth_filter.DepthPreprocessor` (metres) as a :data:`Preprocess` (millimetres), timed.

    ``use_color``: guide the MRF by the frame's colour. Only fusion frames carry colour
    registered to their depth (a recording's are registered for fusion; a frame directory's,
    such as 7-Scenes', need not be), so registration filters on depth alone.
    """

    def __init__(self, config: DepthFilterConfig, intrinsics: CameraIntrinsics, *, use_color: bool):
        i = intrinsics
        self.chain = DepthPreprocessor(i.fx, i.fy, i.cx, i.cy, config)
        self.use_color = use_color
        self.ms: list[float] = []

    def __call__(self, depth_mm: np.ndarray, color: np.ndarray | None) -> np.ndarray:
        t0 = time.perf_counter()
        if not self.use_color or (color is not None and color.shape[:2] != depth_mm.shape):
            color = None  # the MRF then weighs depth jumps alone
        out = self.chain(np.asarray(depth_mm, dtype=np.float32) * np.float32(0.001), color) * np.float32(1000.0)
        self.ms.append((time.perf_counter() - t0) * 1e3)
        return out


def depth_preprocess(config: DepthFilterConfig, intrinsics: CameraIntrinsics, stage: str) -> Preprocess | None:
    """The configured depth filter chain as a :data:`Preprocess` for ``stage`` ("registration" or
    "fusion"), or None when the config does not filter that stage."""
    if stage not in ("registration", "fusion"):
        raise ValueError(f"depth_preprocess: stage must be 'registration' or 'fusion', got {stage!r}")
    return _MillimetreFilter(config, intrinsics, use_color=stage == "fusion") if getattr(config, stage) else None


@dataclass(frozen=True, kw_only=True)
class ReconConfig:
    """Everything the reconstruction can be told (YAML: ``tunnelbot reconstruct --config FILE``)."""

    prior: PriorKind = "auto"  # the odometry when the input carries it (it is what keeps ICP honest), else CV
    cloud: CloudConfig = field(default_factory=CloudConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    odometry_noise: OdometryNoise = field(default_factory=OdometryNoise)
    slip_calibration: SlipCalibration = field(default_factory=SlipCalibration)
    tilt_bias: TiltBiasConfig = field(default_factory=TiltBiasConfig)
    constant_velocity: ConstantVelocityConfig = field(default_factory=ConstantVelocityConfig)
    pose_graph: PoseGraphConfig = field(default_factory=PoseGraphConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    depth_filter: DepthFilterConfig = field(default_factory=DepthFilterConfig)
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    samples: int = field(default=3, metadata={"ge": 0, "le": 100, "doc": "input frames saved as PNG"})


@dataclass(frozen=True)
class RGBDFrame:
    """One input frame in the project's units."""

    timestamp: float  # s
    depth: np.ndarray  # (H, W) float32 mm, 0 invalid
    color: np.ndarray | None = None  # (H, W, 3) uint8 BGR registered to depth, or None
    index: int = 0


@dataclass(frozen=True)
class Sensor:
    """The depth camera: intrinsics, where it sits on the body, and (optionally) undistorted rays."""

    intrinsics: CameraIntrinsics
    T_base_camera: np.ndarray = field(default_factory=lambda: np.eye(4))
    rays: np.ndarray | None = None  # (H, W, 3) z = 1 rays; pinhole when None

    def ray_table(self) -> np.ndarray:
        if self.rays is None:
            return ray_table(self.intrinsics)
        if self.rays.shape != (self.intrinsics.height, self.intrinsics.width, 3):
            raise InputDataError(
                f"ray table: expected ({self.intrinsics.height}, {self.intrinsics.width}, 3), found {self.rays.shape}"
            )
        return self.rays.astype(np.float32)


def make_prior(
    kind: PriorKind, config: ReconConfig, odometry: Trajectory | None = None, covariances=None, source: str = "input"
) -> MotionPrior:
    """The prior named ``kind``; odometry without odometry data is a one-line error."""
    if kind == "odometry":
        if odometry is None or len(odometry) < 2:
            raise InputDataError(
                f"{source}: --prior odometry needs timestamped odometry poses, found none"
                " (use --prior constant-velocity or --prior none)"
            )
        return OdometryPrior(odometry, config.odometry_noise, covariances, config.slip_calibration)
    if kind == "constant-velocity":
        return ConstantVelocityPrior(config.constant_velocity)
    if kind == "none":
        return NoPrior()
    if kind == "auto":
        return make_prior("odometry" if odometry is not None and len(odometry) >= 2 else "constant-velocity",
                          config, odometry, covariances, source)  # fmt: skip
    raise InputDataError(f"prior: expected one of 'odometry', 'constant-velocity', 'none', found {kind!r}")


@dataclass
class FrameStats:
    """Per-frame bookkeeping (times in ms)."""

    t_cloud: float = 0.0
    t_voxel: float = 0.0
    t_prior: float = 0.0
    t_icp: float = 0.0
    t_map: float = 0.0
    t_total: float = 0.0
    degenerate: bool = False
    n_unconstrained: int = 0
    gated: bool = False
    keyframe: bool = False
    correspondences: int = 0
    rmse: float = float("nan")


class FrameRegistrar:
    """Registers frames one at a time against a local map, seeded and steadied by the prior."""

    def __init__(
        self,
        config: ReconConfig,
        sensor: Sensor,
        prior: MotionPrior,
        *,
        preprocess: Preprocess | None = None,
        T_world_start: np.ndarray | None = None,
    ):
        self.config = config
        self.sensor = sensor
        self.prior = prior
        # the hook given, else the configured filter chain (None: raw depth)
        self.preprocess = (
            preprocess
            if preprocess is not None
            else depth_preprocess(config.depth_filter, sensor.intrinsics, "registration")
        )
        self.rays = sensor.ray_table()
        reg = config.registration
        self.map = LocalMap(reg.map_voxel, reg.map_radius, reg.max_map_points, reg.map_store_points)
        self.T_start = np.eye(4) if T_world_start is None else np.asarray(T_world_start, dtype=float)
        self.times: list[float] = []
        self.poses: list[np.ndarray] = []
        self.informations: list[np.ndarray] = []  # increment k -> k+1
        self.stats: list[FrameStats] = []
        self.results: list[RegistrationResult | None] = []
        self.keyframes: list[tuple[int, float, Cloud]] = []
        self._last_kf: np.ndarray | None = None
        self._turned_away: list[bool] = []  # per frame: facing away from the last keyframe by a pivot

    def cloud(self, frame: RGBDFrame) -> Cloud:
        """Body-frame cloud with normals of one frame (after the preprocessing hook)."""
        depth = frame.depth
        if self.preprocess is not None:
            depth = self.preprocess(depth, frame.color)
        return depth_to_cloud(depth, self.rays, self.config.cloud, self.sensor.T_base_camera)

    def register_frame(self, frame: RGBDFrame) -> np.ndarray:
        """The frame's ``T_world_base``; updates the local map when the frame is a keyframe."""
        reg = self.config.registration
        st = FrameStats()
        t0 = time.perf_counter()
        depth = frame.depth
        if self.config.cloud.fill_pinholes:
            depth = fill_pinholes(depth, self.config.cloud.max_edge_ratio)
        depth = depth if self.preprocess is None else self.preprocess(depth, frame.color)
        pts = depth_to_points(depth, self.rays, self.config.cloud, self.sensor.T_base_camera,
                              stride=self.config.cloud.source_stride)  # fmt: skip
        t1 = time.perf_counter()
        if len(pts) < reg.min_correspondences:
            raise InputDataError(
                f"frame {frame.index} (t={frame.timestamp:.3f} s): expected a depth image with valid pixels in"
                f" [{self.config.cloud.min_depth}, {self.config.cloud.max_depth}] m, found {len(pts)} usable points"
            )
        source = voxel_downsample(pts, reg.source_voxel)
        if len(source) > reg.max_source_points:
            source = source[np.linspace(0, len(source) - 1, reg.max_source_points).astype(np.int64)]
        t2 = time.perf_counter()
        result: RegistrationResult | None = None
        if not self.poses:
            T = self.T_start.copy()
            t3 = t4 = t2
        else:
            last_inc = last_dt = None
            if len(self.poses) >= 2:
                last_inc = invert(self.poses[-2]) @ self.poses[-1]
                last_dt = self.times[-1] - self.times[-2]
            j = len(self.poses) - 1
            inc = self.prior.increment(self.times[j], frame.timestamp, last_inc, last_dt)
            if rotation_angle(inc.T) > PIVOT:  # a pivot since the last frame: is there a better frame to predict from?
                j = self._reference(frame.timestamp)
                if j != len(self.poses) - 1:
                    inc = self.prior.increment(self.times[j], frame.timestamp, last_inc, last_dt)
            self.map.focus_on(self._view_point(self.poses[j] @ inc.T))
            t3 = time.perf_counter()
            result = register(source, self.map, self.poses[j], inc, reg)
            T = result.T_world_base
            observe = getattr(self.prior, "observe", None)
            if observe is not None and not result.gated and not result.yaw_searched:  # calibrate where ICP sees
                observe(self.times[j], frame.timestamp, invert(self.poses[j]) @ T, result.information_icp)
            t4 = time.perf_counter()
            self.informations.append(np.linalg.inv(result.covariance))  # of the increment from frame j
            st.gated = result.gated
            st.correspondences = result.correspondences
            st.rmse = result.rmse
            if result.degeneracy is not None:
                st.degenerate = result.degeneracy.degenerate
                st.n_unconstrained = result.degeneracy.n_unconstrained
        key = self._last_kf is None
        turned_away = False
        if not key:
            D = invert(self._last_kf) @ T
            ang = rotation_angle(D)
            key = np.linalg.norm(D[:3, 3]) > reg.keyframe_distance or ang > reg.keyframe_angle
            # a look-back: pivoted away from the last keyframe without leaving it. Registered against the map
            # from the other side, to a fraction of a degree; its cloud would become what the next look-back
            # matches (the same side seen again) instead of the map, and the errors would add up. A pivot at a
            # junction that drives on makes keyframes again once it is look_back_reach away.
            turned_away = bool(ang > PIVOT and np.linalg.norm(D[:3, 3]) < reg.look_back_reach)
            key = key and not turned_away
        if key:
            cloud = depth_to_cloud(depth, self.rays, self.config.cloud, self.sensor.T_base_camera)
            self.map.add(cloud.transformed(T), T[:3, 3], self._view_point(T))
            self._last_kf = T.copy()
            _, kidx = voxel_downsample(cloud.points, reg.map_voxel * 1.5, return_index=True)
            self.keyframes.append((len(self.poses), frame.timestamp, cloud.subset(kidx)))
        t5 = time.perf_counter()
        st.keyframe = bool(key)
        self._turned_away.append(turned_away)
        st.t_cloud, st.t_voxel = (t1 - t0) * 1e3, (t2 - t1) * 1e3
        st.t_prior, st.t_icp, st.t_map = (t3 - t2) * 1e3, (t4 - t3) * 1e3, (t5 - t4) * 1e3
        st.t_total = (t5 - t0) * 1e3
        self.times.append(frame.timestamp)
        self.poses.append(T)
        self.stats.append(st)
        self.results.append(result)
        return T

    def _reference(self, t: float, window: int = 12) -> int:
        """Index of the frame to predict from: the last, unless the wheels turned far since it (a pivot).

        WHY: after a look-back (pivot, scan, pivot back) the wheels' yaw error of the two pivots
        largely cancels, so the frame before the look-back predicts the next forward frame to
        a fraction of a degree, where the look-back frame (registered to ~0.2 degrees at best)
        plus a pivot of odometry would be degrees off. Odometry priors only (they have
        ``raw_increment``).
        """
        raw = getattr(self.prior, "raw_increment", None)
        last = len(self.poses) - 1
        if raw is None or last < 1:
            return last
        best, a_best = last, rotation_angle(raw(self.times[last], t))
        for k in range(last - 1, max(-1, last - window), -1):
            if self._turned_away[k]:
                continue  # a look-back frame: predicting from it would chain look-backs together
            a = rotation_angle(raw(self.times[k], t))
            if a < a_best:
                best, a_best = k, a
        return best if a_best <= PIVOT else last

    def _view_point(self, T_world_base: np.ndarray) -> np.ndarray:
        """Where the camera looks: ``map_focus`` along its optical axis (the local map's focus)."""
        T = T_world_base @ self.sensor.T_base_camera
        return T[:3, 3] + self.config.registration.map_focus * T[:3, 2]

    def trajectory(self) -> Trajectory:
        return Trajectory(np.array(self.times), np.array(self.poses))


@dataclass
class ReconResult:
    """What a reconstruction produced (the output directory holds the same)."""

    before: Trajectory
    after: Trajectory
    loops: list[LoopClosure]
    stats: list[FrameStats]
    metrics: dict
    fusion: TSDFFusion | None = None
    odometry: Trajectory | None = None  # the odometry as the prior used it (levelled), when there was one
    config: ReconConfig | None = None  # the configuration as used: scene lengths scaled (see recon.scale)


def _median(xs) -> float:
    return float(np.median(xs)) if len(xs) else float("nan")


def _timing(stats: list[FrameStats]) -> dict:
    reg = stats[1:] if len(stats) > 1 else stats
    tot = np.array([s.t_total for s in reg])
    return {
        "registration_median_ms": _median(tot),
        "registration_p90_ms": float(np.percentile(tot, 90)) if len(tot) else float("nan"),
        "cloud_median_ms": _median([s.t_cloud for s in reg]),
        "voxel_median_ms": _median([s.t_voxel for s in reg]),
        "prior_median_ms": _median([s.t_prior for s in reg]),
        "icp_median_ms": _median([s.t_icp for s in reg]),
        "map_update_median_ms": _median([s.t_map for s in reg]),
        "map_update_mean_ms": float(np.mean([s.t_map for s in reg])) if reg else float("nan"),
    }


def _depth_filter_info(preprocess: Preprocess | None, config: DepthFilterConfig, *, custom: bool, fused: bool) -> dict:
    """What the metrics say of the depth filter: where it ran (``fused``: this call fuses the
    map; a caller fusing on its own sets ``fusion`` when it does), and its time per registered frame."""
    if custom:
        return {"registration": "custom hook", "fusion": "custom hook" if fused else False, "median_ms": None}
    ms = getattr(preprocess, "ms", None)
    return {
        "registration": config.registration,
        "fusion": config.fusion and fused,
        "median_ms": _median(ms) if ms else None,
    }


def reconstruct(
    frames: Callable[[], Iterable[RGBDFrame]],
    sensor: Sensor,
    config: ReconConfig = ReconConfig(),
    *,
    prior: MotionPrior | None = None,
    odometry: Trajectory | None = None,
    odometry_covariances=None,
    ground_truth: Trajectory | None = None,
    preprocess: Preprocess | None = None,
    fuse: bool = True,
    progress: Callable[[Iterable], Iterable] | None = None,
    source: str = "input",
    levelling: Sequence[LevelStation] | None = None,
) -> ReconResult:
    """Register all frames, optimise the pose graph, and (with ``fuse``) fuse them into a TSDF.

    ``frames`` is called once per pass (registration, then fusion) so frames are read from
    disk twice instead of held in memory. ``ground_truth`` (same body frame as the
    estimate) gives the survey errors and ATE/RPE in ``metrics``. ``levelling``: the levelling
    stations of the run (:mod:`.levelling`); the bias the odometry still carries is taken out of
    it first, and the metrics say whether the gradient was levelled.
    """
    if config.prior == "auto":
        has_odometry = odometry is not None and len(odometry) >= 2
        config = replace(config, prior="odometry" if has_odometry else "constant-velocity")
    levelling_info = None
    if odometry is not None:
        levelling_info = _levelling_info(levelling or (), config.tilt_bias, odometry)
        odometry = level_odometry(odometry, levelling or ())
    # the tilt sensor's bias: None (not estimated: disabled, or no odometry prior), else its status
    odometry_raw, tilt_bias_info = odometry, None
    # a run levelled by spins knows its bias better than the look-backs' spots can tell it (the spin's own
    # spot would be counted among them): the look-back estimate is for runs that were not levelled
    if (
        prior is None
        and config.prior == "odometry"
        and odometry is not None
        and config.tilt_bias.enabled
        and not levelling
    ):
        tb = estimate_tilt_bias(odometry, config.tilt_bias)
        why = None if tb is None else tb.refusal(config.tilt_bias)
        if tb is None:
            tilt_bias_info = {"status": "not observable"}
        elif why:
            log.warning("%s: tilt bias estimate (pitch %+.1f, roll %+.1f mrad) not applied: %s",
                        source, 1e3 * tb.pitch, 1e3 * tb.roll, why)  # fmt: skip
            tilt_bias_info = tb.as_dict(refused=why)
        else:
            log.info(
                "%s: tilt sensor bias pitch %+.1f, roll %+.1f mrad (%d spots faced both ways, spread %.1f mrad)"
                " removed",
                source, 1e3 * tb.pitch, 1e3 * tb.roll, tb.spots, 1e3 * tb.spread,
            )  # fmt: skip
            tilt_bias_info = tb.as_dict()
            odometry = tb.corrected(odometry)
    if prior is None:
        prior = make_prior(config.prior, config, odometry, odometry_covariances, source)
    T0 = None
    if odometry is not None and prior.kind == "odometry":
        T0 = odometry.interpolate(odometry.times[0])
    it = iter(frames())
    first = next(it, None)
    scene = None if first is None else scene_range(first.depth, config.cloud.min_depth, config.cloud.max_depth)
    factor = scale_factor(config.scale, scene)
    config = scaled(config, factor)  # the scene's lengths follow its range (see recon.scale)
    if first is not None:
        it = itertools.chain([first], it)
    registrar = FrameRegistrar(config, sensor, prior, preprocess=preprocess, T_world_start=T0)
    if progress is not None:
        it = progress(it)
    outside_odometry = 0
    for frame in it:
        if registrar.poses and frame.timestamp <= registrar.times[-1]:
            raise InputDataError(
                f"{source}: frame {frame.index}: expected timestamps increasing, found {frame.timestamp:.6f} s"
                f" after {registrar.times[-1]:.6f} s"
            )
        if (
            odometry is not None
            and prior.kind == "odometry"
            and not (odometry.times[0] - 1e-6 <= frame.timestamp <= odometry.times[-1] + 1e-6)
        ):
            # a frame taken before the first (or after the last) odometry sample has no prior:
            # leave it out rather than extrapolate the wheels (said in the metrics and the log)
            outside_odometry += 1
            continue
        if odometry is not None and prior.kind == "odometry" and not registrar.poses:
            registrar.T_start = odometry.interpolate(frame.timestamp)
        registrar.register_frame(frame)
    if not registrar.poses:
        raise InputDataError(f"{source}: expected at least one frame, found none")
    before = registrar.trajectory()
    loops = find_loop_closures(registrar.keyframes, before.poses, config.registration, config.pose_graph)
    after_poses = optimise(before.poses, registrar.informations, loops, config.pose_graph)
    after = Trajectory(before.times.copy(), after_poses)
    stats = registrar.stats
    metrics: dict = {
        "frames": len(before),
        "prior": prior.kind,
        "distance_travelled_m": after.distance(),
        "keyframes": len(registrar.keyframes),
        "loop_closures": len(loops),
        "degenerate_frames": int(sum(s.degenerate for s in stats)),
        "gated_frames": int(sum(s.gated for s in stats)),
        "frames_outside_odometry": outside_odometry,
        "timing": _timing(stats),
        "tilt_bias": tilt_bias_info,
        "levelling": levelling_info,
        "scale": {"scene_range_m": scene, "factor": factor, "reference_range_m": config.scale.reference_range},
        "depth_filter": _depth_filter_info(
            registrar.preprocess, config.depth_filter, custom=preprocess is not None, fused=fuse
        ),
    }
    if odometry is not None and prior.kind == "odometry":
        # the pivots as registered against the odometry's count: the skid-steer's slip at the pivot's rate
        turn = pivot_turn_ratio(odometry, after, reliable=[not (s.gated or s.degenerate) for s in stats])
        metrics["pivot_turn"] = None if turn is None else turn.as_dict()
    if ground_truth is not None:
        metrics.update(truth_metrics(before, after, ground_truth, odometry_raw))
    fusion = None
    if fuse:
        if preprocess is None:  # a hook given is used for both stages; else the config says
            preprocess = depth_preprocess(config.depth_filter, sensor.intrinsics, "fusion")
        fusion = fuse_frames(frames(), after, sensor, config, preprocess, source=source)
    return ReconResult(before=before, after=after, loops=loops, stats=stats, metrics=metrics, fusion=fusion,
                       odometry=odometry_raw, config=config)  # fmt: skip


def _levelling_info(stations: Sequence[LevelStation], config: TiltBiasConfig, odometry: Trajectory) -> dict:
    """``metrics["levelling"]``: the stations used, or "not levelled" with the gradient error the tilt
    sensor's bias could put in (its spread before levelling, times the distance)."""
    if stations:
        return {"status": "levelled", "stations": [s.as_dict() for s in stations]}
    dist = odometry.distance()
    return {"status": "not levelled", "possible_gradient_error_mm_per_m": 1e3 * config.unlevelled_std,
            "possible_height_error_m": config.unlevelled_std * dist}  # fmt: skip


def fuse_frames(
    frames: Iterable[RGBDFrame],
    trajectory: Trajectory,
    sensor: Sensor,
    config: ReconConfig,
    preprocess: Preprocess | None = None,
    *,
    source: str = "frames",
) -> TSDFFusion:
    """The TSDF map of ``frames`` at their poses in ``trajectory`` (every ``fusion.every``-th
    registered frame), each depth through ``preprocess`` first.

    Colour is fused only where it has the depth's size. Colour of another size is another
    camera's image (a 1080p Kinect v2 frame beside its 512x424 depth), and projecting it
    through the depth's intrinsics would paint the map with the wrong pixels: such frames are
    filtered and fused on their depth alone, and a warning after the loop says how many.
    """
    fusion = TSDFFusion(sensor.intrinsics, config.fusion, color=True)
    fused, unregistered, sizes = 0, 0, ""
    for k, (frame, T_world_base) in enumerate(registered_frames(frames, trajectory)):
        if k % config.fusion.every:
            continue
        color = frame.color
        if color is not None and color.shape[:2] != frame.depth.shape[:2]:
            if not unregistered:
                (ch, cw), (dh, dw) = color.shape[:2], frame.depth.shape[:2]
                sizes = f"{cw}x{ch} colour beside {dw}x{dh} depth"
            unregistered += 1
            color = None
        depth = frame.depth if preprocess is None else preprocess(frame.depth, color)
        fusion.integrate(depth, T_world_base @ sensor.T_base_camera, color)
        fused += 1
    if unregistered:
        log.warning("%s: %d of %d fused frames had %s (not registered to it): fused without colour",
                    source, unregistered, fused, sizes)  # fmt: skip
    return fusion


def truth_metrics(
    before: Trajectory, after: Trajectory, ground_truth: Trajectory, odometry: Trajectory | None = None
) -> dict:
    """The trajectory before and after the pose graph (and the wheels alone) against the ground
    truth: tied at the start station as a surveyor reads it (``survey``, :func:`~.metrics.survey_errors`)
    and, beside it, the aligned ATE/RPE. A run too short to compare is still a map: the reason goes
    into ``ground_truth_not_compared`` instead of failing the reconstruction."""
    out: dict = {}
    try:
        err_before = compare(before, ground_truth)
        err_after = compare(after, ground_truth)
    except InputDataError as err:
        return {"ground_truth_not_compared": str(err)}
    out.update(err_after.as_dict())
    out["ate_aligned"] = "rigid 6-DoF alignment (Umeyama): rotates a steady drift away; see survey"
    out["survey"] = survey_errors(after, ground_truth).as_dict()
    out["distance_travelled_m"] = err_after.distance_m
    out["before_pose_graph"] = {**err_before.as_dict(), "survey": survey_errors(before, ground_truth).as_dict()}
    if odometry is not None:
        try:
            out["odometry"] = {
                **compare(odometry, ground_truth).as_dict(),
                "survey": survey_errors(odometry, ground_truth).as_dict(),
            }
        except InputDataError as err:
            out["odometry_not_compared"] = str(err)
    return out


def registered_frames(frames: Iterable[RGBDFrame], trajectory: Trajectory) -> Iterable[tuple[RGBDFrame, np.ndarray]]:
    """The frames that have a pose in ``trajectory`` (matched by timestamp), with that pose.

    Registration may leave frames out (no odometry at their time), so a second pass over
    the input pairs frames and poses by time, not by position."""
    by_time = {float(t): P for t, P in zip(trajectory.times, trajectory.poses, strict=True)}
    for frame in frames:
        pose = by_time.get(float(frame.timestamp))
        if pose is not None:
            yield frame, pose


def write_outputs(
    out_dir: str | os.PathLike[str],
    result: ReconResult,
    *,
    odometry: Trajectory | None = None,
    ground_truth: Trajectory | None = None,
    samples: Iterable[RGBDFrame] = (),
    truth: dict | None = None,
) -> Path:
    """The reconstruction output directory (see the interfaces: map.ply, mesh.ply, *.tum, metrics.json, samples/)."""
    import cv2
    import open3d as o3d

    out = Path(out_dir)
    try:
        (out / "samples").mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ReconError(f"{out}: expected a writable output directory, found {err.strerror or err}") from None
    write_tum(out / "trajectory.tum", result.after)
    write_tum(out / "trajectory_before.tum", result.before)
    if odometry is not None:
        write_tum(out / "odometry.tum", odometry)
    if ground_truth is not None:
        write_tum(out / "groundtruth.tum", ground_truth)
    if result.fusion is not None:
        pcd = result.fusion.point_cloud()
        mesh = result.fusion.mesh()
        if not o3d.io.write_point_cloud(str(out / "map.ply"), pcd):
            raise ReconError(f"{out / 'map.ply'}: open3d could not write the point cloud")
        if not o3d.io.write_triangle_mesh(str(out / "mesh.ply"), mesh):
            raise ReconError(f"{out / 'mesh.ply'}: open3d could not write the mesh")
        result.metrics["map_points"] = len(pcd.points)
        result.metrics["mesh_triangles"] = len(mesh.triangles)
    for frame in samples:
        stem = out / "samples" / f"frame-{frame.index:06d}"
        cv2.imwrite(str(stem) + ".depth.png", np.clip(frame.depth, 0, 65535).astype(np.uint16))
        if frame.color is not None:
            cv2.imwrite(str(stem) + ".color.png", frame.color)
    if truth is not None:
        (out / "truth.json").write_text(json.dumps(truth, indent=2, default=float), encoding="utf-8")
    (out / "metrics.json").write_text(json.dumps(result.metrics, indent=2, default=float), encoding="utf-8")
    return out
