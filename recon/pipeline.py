"""The reconstruction pipeline: register every frame, optimise the pose graph, fuse, write outputs.

:func:`reconstruct` is the library call the command line, the demo and the benches make. It
registers each frame with :class:`~.registrar.FrameRegistrar` (whose ``register_frame``
reads like the algorithm, KISS-ICP's being the model) and times it; each step is a small
object or function built from a typed, frozen config. ``ReconConfig`` loads from YAML with the
project's schema loader (the CLI does that: this room imports nothing else of ours). Input is
plain data (:mod:`.frames`) — depth in millimetres, optional color, timestamps, optional
odometry and ground truth — so any dataset or recording reader feeds it.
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

from .depth_filter import DepthFilterConfig
from .errors import InputDataError, ReconError
from .frames import Preprocess, ReconInput, RGBDFrame, Sensor, depth_preprocess
from .fusion import FusionConfig, TSDFFusion
from .levelling import LevelStation, level_odometry
from .metrics import compare, survey_errors
from .pivots import pivot_turn_ratio
from .pointcloud import (
    CloudConfig,
)
from .posegraph import LoopClosure, PoseGraphConfig, find_loop_closures, optimise
from .priors import (
    ConstantVelocityConfig,
    ConstantVelocityPrior,
    MotionPrior,
    NoPrior,
    OdometryNoise,
    OdometryPrior,
    PriorKind,
    SlipCalibration,
)
from .registrar import FrameRegistrar, FrameStats
from .registration import RegistrationConfig
from .scale import ScaleConfig, scale_factor, scaled, scene_range
from .tilt_bias import TiltBiasConfig, estimate_tilt_bias
from .trajectory import Trajectory, write_tum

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
    "reconstruct_input",
]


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


def make_prior(
    kind: PriorKind,
    config: ReconConfig,
    odometry: Trajectory | None = None,
    covariances=None,
    source: str = "input",
    *,
    gravity: bool = True,
) -> MotionPrior:
    """The prior named ``kind``; odometry without odometry data is a one-line error. ``gravity``: the
    odometry's attitude is a tilt sensor's (see :class:`~.priors.OdometryPrior`)."""
    if kind == "odometry":
        if odometry is None or len(odometry) < 2:
            raise InputDataError(
                f"{source}: --prior odometry needs timestamped odometry poses, found none"
                " (use --prior constant-velocity or --prior none)"
            )
        return OdometryPrior(odometry, config.odometry_noise, covariances, config.slip_calibration, gravity=gravity)
    if kind == "constant-velocity":
        return ConstantVelocityPrior(config.constant_velocity)
    if kind == "none":
        return NoPrior()
    if kind == "auto":
        return make_prior("odometry" if odometry is not None and len(odometry) >= 2 else "constant-velocity",
                          config, odometry, covariances, source, gravity=gravity)  # fmt: skip
    raise InputDataError(f"prior: expected one of 'odometry', 'constant-velocity', 'none', found {kind!r}")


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
    ground_truth: Trajectory | None = None  # the input's reference, when reconstruct_input() found one


def _median(xs) -> float:
    return float(np.median(xs)) if len(xs) else float("nan")


def _timing(stats: list[FrameStats]) -> dict:
    reg = stats[1:] if len(stats) > 1 else stats
    tot = np.array([s.t_total for s in reg])
    return {
        "registration_median_ms": _median(tot),
        "registration_p90_ms": float(np.percentile(tot, 90)) if len(tot) else float("nan"),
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
    odometry_gravity: bool = True,
) -> ReconResult:
    """Register all frames, optimise the pose graph, and (with ``fuse``) fuse them into a TSDF.

    ``frames`` is called once per pass (registration, then fusion) so frames are read from
    disk twice instead of held in memory. ``ground_truth`` (same body frame as the
    estimate) gives the survey errors and ATE/RPE in ``metrics``. ``levelling``: the levelling
    stations of the run (:mod:`.levelling`); the bias the odometry still carries is taken out of
    it first, and the metrics say whether the gradient was levelled. ``odometry_gravity``: its
    roll and pitch come from a tilt sensor (the robot's do; a dataset's odometry need not).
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
        prior = make_prior(config.prior, config, odometry, odometry_covariances, source, gravity=odometry_gravity)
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
        t0 = time.perf_counter()
        registrar.register_frame(frame)
        registrar.stats[-1].t_total = (time.perf_counter() - t0) * 1e3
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


def reconstruct_input(
    inp: ReconInput,
    config: ReconConfig = ReconConfig(),
    *,
    fuse: bool = True,
    progress: Callable[[Iterable, str], Iterable] | None = None,
) -> tuple[ReconResult, list[RGBDFrame]]:
    """The whole reconstruction of an opened input (``drivers.recon_input``): register, optimise, compare
    with its ground truth when it has one, fuse the frames meant for fusion; returns the result and the
    sample frames (``config.samples``) for the output directory. What the command line, the demo and the
    benches call. ``progress(iterable, "registering" | "fusing")`` may wrap the frame streams."""
    if config.prior == "odometry" and inp.odometry is None:
        raise InputDataError(
            f"{inp.name}: --prior odometry needs wheel odometry, but this input has none"
            " (use --prior constant-velocity or --prior none)"
        )
    n = config.samples
    pick = set(np.linspace(0, max(0, inp.count - 1), n).astype(int).tolist()) if n else set()
    samples: list[RGBDFrame] = []

    def first_pass() -> Iterable[RGBDFrame]:
        for k, f in enumerate(inp.frames()):
            if k in pick:
                samples.append(f)
            yield f

    result = reconstruct(
        first_pass,
        inp.sensor,
        config,
        odometry=inp.odometry,
        odometry_covariances=inp.odometry_covariances,
        fuse=False,
        progress=None if progress is None else (lambda it: progress(it, "registering")),
        source=inp.name,
        levelling=inp.levelling,
        odometry_gravity=inp.odometry_gravity,
    )
    gt = inp.ground_truth()
    result.ground_truth = gt
    if gt is not None:
        result.metrics.update(truth_metrics(result.before, result.after, gt, result.odometry))
        if "ground_truth_not_compared" in result.metrics:
            log.warning(
                "%s: not compared with the ground truth: %s", inp.name, result.metrics["ground_truth_not_compared"]
            )
        if "odometry_not_compared" in result.metrics:
            log.info("odometry not comparable with the ground truth: %s", result.metrics["odometry_not_compared"])
    if fuse:
        used = result.config or config  # scene lengths scaled to the input (recon.scale)
        preprocess = depth_preprocess(used.depth_filter, inp.sensor.intrinsics, "fusion")
        it = inp.frames(fusion=True)
        if progress is not None:
            it = progress(it, "fusing")
        result.fusion = fuse_frames(it, result.after, inp.sensor, used, preprocess, source=inp.name)
        result.metrics["depth_filter"]["fusion"] = preprocess is not None
    damage = inp.damage() if inp.damage is not None else None
    if damage and (damage["damaged_chunks"] or damage["missing_files"]):
        result.metrics["recording_damage"] = damage  # the reader warned once per chunk as it found them
        log.warning(
            "%s: reconstructed without %d frame(s) lost in %d damaged chunk(s)%s (listed in metrics.json)",
            inp.name,
            damage["damaged_frames"],
            len(damage["damaged_chunks"]),
            f" and {len(damage['missing_files'])} missing file(s)" if damage["missing_files"] else "",
        )
    if result.metrics.get("frames_outside_odometry"):
        log.warning(
            "%s: %d frame(s) outside the odometry's time span were left out (no prior to register them with)",
            inp.name,
            result.metrics["frames_outside_odometry"],
        )
    return result, samples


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
        if len(pcd.points) == 0:  # open3d cannot write an empty cloud; the trajectory is still worth having
            log.warning("%s: the map is empty (no surface was seen by fusion.weight_threshold frames):"
                        " no map.ply or mesh.ply written", out)  # fmt: skip
            result.metrics["map_points"] = 0
            pcd = None
    if result.fusion is not None and pcd is not None:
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
