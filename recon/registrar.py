"""One frame at a time: ``register_frame`` reads as the algorithm, each step a small method.

KISS-ICP's ``register_frame`` is the model: preprocess, pick what to predict from, the prior's
increment, align against the local map, let the prior learn, offer a keyframe, update the map,
record. Timing is the caller's (``pipeline.reconstruct`` times each call); the registrar keeps
only what the algorithm needs and what the metrics report.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputDataError
from .frames import Preprocess, RGBDFrame, Sensor, depth_preprocess
from .pointcloud import Cloud, depth_to_cloud, depth_to_points, fill_pinholes, voxel_downsample
from .priors import PIVOT, MotionPrior, PriorIncrement
from .registration import LocalMap, RegistrationResult, register
from .trajectory import Trajectory, invert, rotation_angle

__all__ = ["FrameRegistrar", "FrameStats"]


@dataclass
class FrameStats:
    """What one frame's registration found (``t_total``: ms, set by the caller that timed it)."""

    t_total: float = 0.0
    degenerate: bool = False
    n_unconstrained: int = 0
    gated: bool = False
    keyframe: bool = False
    correspondences: int = 0
    rmse: float = float("nan")


class FrameRegistrar:
    """Registers frames one at a time against a local map, seeded and steadied by the prior.

    ``config`` is a ``pipeline.ReconConfig`` (its ``cloud``, ``registration`` and
    ``depth_filter`` sections are read).
    """

    def __init__(
        self,
        config,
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
        self.informations: list[np.ndarray] = []  # of each increment, from its reference frame
        self.stats: list[FrameStats] = []
        self.results: list[RegistrationResult | None] = []
        self.keyframes: list[tuple[int, float, Cloud]] = []
        self._last_kf: np.ndarray | None = None
        self._turned_away: list[bool] = []  # per frame: facing away from the last keyframe by a pivot

    # -- the algorithm ---------------------------------------------------------------------
    def register_frame(self, frame: RGBDFrame) -> np.ndarray:
        """The frame's ``T_world_base``; updates the local map when the frame is a keyframe."""
        depth, source = self.prepare(frame)
        if not self.poses:
            return self.record(frame, self.T_start.copy(), None, depth)
        j = self.reference(frame.timestamp)
        inc = self.predict(j, frame.timestamp)
        result = self.align(source, j, inc)
        self.learn(j, frame.timestamp, result)
        return self.record(frame, result.T_world_base, result, depth, reference=j)

    # -- the steps -------------------------------------------------------------------------
    def prepare(self, frame: RGBDFrame) -> tuple[np.ndarray, np.ndarray]:
        """(depth as filtered, the registration's source points: body frame, voxelized, capped)."""
        cc, reg = self.config.cloud, self.config.registration
        depth = frame.depth
        if cc.fill_pinholes:
            depth = fill_pinholes(depth, cc.max_edge_ratio)
        if self.preprocess is not None:
            depth = self.preprocess(depth, frame.color)
        pts = depth_to_points(depth, self.rays, cc, self.sensor.T_base_camera, stride=cc.source_stride)
        if len(pts) < reg.min_correspondences:
            raise InputDataError(
                f"frame {frame.index} (t={frame.timestamp:.3f} s): expected a depth image with valid pixels in"
                f" [{cc.min_depth}, {cc.max_depth}] m, found {len(pts)} usable points"
            )
        source = voxel_downsample(pts, reg.source_voxel)
        if len(source) > reg.max_source_points:
            source = source[np.linspace(0, len(source) - 1, reg.max_source_points).astype(np.int64)]
        return depth, source

    def predict(self, j: int, t: float) -> PriorIncrement:
        """The prior's increment from frame ``j`` to time ``t`` (the last increment for a CV prior)."""
        last_inc = last_dt = None
        if len(self.poses) >= 2:
            last_inc = invert(self.poses[-2]) @ self.poses[-1]
            last_dt = self.times[-1] - self.times[-2]
        return self.prior.increment(self.times[j], t, last_inc, last_dt)

    def reference(self, t: float, window: int = 12) -> int:
        """Index of the frame to predict from: the last, unless the wheels turned far since it (a pivot).

        WHY: after a look-back (pivot, scan, pivot back) the wheels' yaw error of the two pivots
        largely cancels, so the frame before the look-back predicts the next forward frame to
        a fraction of a degree, where the look-back frame (registered to ~0.2 degrees at best)
        plus a pivot of odometry would be degrees off. Only a prior that measures its motion can
        tell a pivot (``raw_increment``).
        """
        last = len(self.poses) - 1
        inc = self.prior.raw_increment(self.times[last], t) if last >= 1 else None
        if inc is None or rotation_angle(inc) <= PIVOT:
            return last
        best, a_best = last, rotation_angle(inc)
        for k in range(last - 1, max(-1, last - window), -1):
            if self._turned_away[k]:
                continue  # a look-back frame: predicting from it would chain look-backs together
            inc = self.prior.raw_increment(self.times[k], t)
            a = rotation_angle(inc) if inc is not None else np.inf
            if a < a_best:
                best, a_best = k, a
        return best if a_best <= PIVOT else last

    def align(self, source: np.ndarray, j: int, inc: PriorIncrement) -> RegistrationResult:
        """Point-to-plane ICP against the local map around where the camera will look, fused with the prior."""
        self.map.focus_on(self.view_point(self.poses[j] @ inc.T))
        return register(source, self.map, self.poses[j], inc, self.config.registration)

    def learn(self, j: int, t: float, result: RegistrationResult) -> None:
        """Let the prior calibrate itself where the geometry pinned the motion down."""
        if not result.gated and not result.yaw_searched:
            self.prior.observe(self.times[j], t, invert(self.poses[j]) @ result.T_world_base, result.information_icp)

    def offer_keyframe(self, T: np.ndarray) -> tuple[bool, bool]:
        """(keyframe, turned away): a keyframe when the robot moved or turned far enough since the last.

        A look-back — pivoted away from the last keyframe without leaving it — is registered against
        the map from the other side, to a fraction of a degree; its cloud would become what the next
        look-back matches (the same side seen again) instead of the map, and the errors would add up,
        so it is not a keyframe. A pivot at a junction that drives on makes keyframes again once it
        is ``look_back_reach`` away.
        """
        if self._last_kf is None:
            return True, False
        reg = self.config.registration
        D = invert(self._last_kf) @ T
        ang, dist = rotation_angle(D), float(np.linalg.norm(D[:3, 3]))
        turned_away = bool(ang > PIVOT and dist < reg.look_back_reach)
        key = (dist > reg.keyframe_distance or ang > reg.keyframe_angle) and not turned_away
        return key, turned_away

    def update_map(self, depth: np.ndarray, t: float, T: np.ndarray) -> None:
        """Add a keyframe's cloud (with normals) to the local map, and keep a thinned copy for loop closure."""
        cc, reg = self.config.cloud, self.config.registration
        cloud = depth_to_cloud(depth, self.rays, cc, self.sensor.T_base_camera)
        self.map.add(cloud.transformed(T), T[:3, 3], self.view_point(T))
        self._last_kf = T.copy()
        _, kidx = voxel_downsample(cloud.points, reg.map_voxel * 1.5, return_index=True)
        self.keyframes.append((len(self.poses), t, cloud.subset(kidx)))

    def record(
        self,
        frame: RGBDFrame,
        T: np.ndarray,
        result: RegistrationResult | None,
        depth: np.ndarray,
        *,
        reference: int | None = None,
    ) -> np.ndarray:
        """Offer the keyframe, update the map, and keep the pose, its increment's information and the stats."""
        st = FrameStats()
        key, turned_away = self.offer_keyframe(T)
        if key:
            self.update_map(depth, frame.timestamp, T)
        if result is not None:
            self.informations.append(np.linalg.inv(result.covariance))  # of the increment from the reference
            st.gated, st.correspondences, st.rmse = result.gated, result.correspondences, result.rmse
            if result.degeneracy is not None:
                st.degenerate = result.degeneracy.degenerate
                st.n_unconstrained = result.degeneracy.n_unconstrained
        st.keyframe = bool(key)
        self._turned_away.append(turned_away)
        self.times.append(frame.timestamp)
        self.poses.append(T)
        self.stats.append(st)
        self.results.append(result)
        return T

    # -- helpers ---------------------------------------------------------------------------
    def cloud(self, frame: RGBDFrame) -> Cloud:
        """Body-frame cloud with normals of one frame (after the preprocessing hook)."""
        depth, _ = self.prepare(frame)
        return depth_to_cloud(depth, self.rays, self.config.cloud, self.sensor.T_base_camera)

    def view_point(self, T_world_base: np.ndarray) -> np.ndarray:
        """Where the camera looks: ``map_focus`` along its optical axis (the local map's focus)."""
        T = T_world_base @ self.sensor.T_base_camera
        return T[:3, 3] + self.config.registration.map_focus * T[:3, 2]

    def trajectory(self) -> Trajectory:
        return Trajectory(np.array(self.times), np.array(self.poses))
