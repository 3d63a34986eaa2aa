"""TSDF fusion with open3d's tensor ``VoxelBlockGrid``: a colored mesh and point cloud.

The legacy ``ScalableTSDFVolume`` returned empty meshes with open3d 0.20 here; the tensor
grid is the maintained path and runs on the CPU device.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ReconError
from .pointcloud import CameraIntrinsics
from .trajectory import invert

__all__ = ["FusionConfig", "TSDFFusion"]


@dataclass(frozen=True, kw_only=True)
class FusionConfig:
    """Volume parameters: voxel size, depth cut-off, and how many frames to skip."""

    voxel_size: float = field(default=0.02, metadata={"unit": "m", "gt": 0.001, "le": 1.0})
    block_resolution: int = field(default=16, metadata={"ge": 4, "le": 32})
    block_count: int = field(default=40000, metadata={"ge": 100, "le": 2000000})
    depth_max: float = field(default=4.0, metadata={"unit": "m", "gt": 0.1})
    trunc_voxels: float = field(default=4.0, metadata={"gt": 1.0, "le": 32.0, "doc": "truncation in voxels"})
    every: int = field(default=1, metadata={"ge": 1, "le": 1000, "doc": "integrate every n-th frame"})
    weight_threshold: float = field(
        default=3.0,
        metadata={"ge": 1.0, "le": 1000.0, "doc": "surface kept where at least this many frames saw it"},
    )

    @property
    def open3d_weight_threshold(self) -> float:
        """open3d keeps voxels whose weight (one per frame that saw them) is strictly above its
        threshold, so "at least N frames" is N - 0.5 there."""
        return math.ceil(self.weight_threshold) - 0.5


class TSDFFusion:
    """Integrates depth (+ color registered to depth, when there is some) at given camera poses."""

    def __init__(self, intrinsics: CameraIntrinsics, config: FusionConfig = FusionConfig(), *, color: bool = True):
        import open3d as o3d
        import open3d.core as o3c

        self._o3d, self._o3c = o3d, o3c
        self.config = config
        self.color = color
        names = ("tsdf", "weight", "color") if color else ("tsdf", "weight")
        dtypes = (o3c.float32,) * len(names)
        channels = ((1), (1), (3)) if color else ((1), (1))
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=names,
            attr_dtypes=dtypes,
            attr_channels=channels,
            voxel_size=config.voxel_size,
            block_resolution=config.block_resolution,
            block_count=config.block_count,
            device=o3c.Device("CPU:0"),
        )
        self.K = o3c.Tensor(intrinsics.matrix(), o3c.float64)
        self.intrinsics = intrinsics
        self.frames = 0

    def integrate(self, depth_mm: np.ndarray, T_world_camera: np.ndarray, color_bgr: np.ndarray | None = None) -> None:
        """Add one frame; depth in millimetres (0 invalid), pose maps camera to world."""
        o3d, o3c = self._o3d, self._o3c
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth_mm, dtype=np.float32)))
        ext = o3c.Tensor(invert(T_world_camera), o3c.float64)
        trunc = self.config.trunc_voxels
        try:
            dmax = self.config.depth_max
            blocks = self.grid.compute_unique_block_coordinates(depth, self.K, ext, 1000.0, dmax, trunc)
            if self.color and color_bgr is not None:
                rgb = np.ascontiguousarray(color_bgr[..., ::-1], dtype=np.float32) / 255.0
                cimg = o3d.t.geometry.Image(o3c.Tensor(rgb))
                Kc = self.K
                if rgb.shape[:2] != depth_mm.shape:
                    sx, sy = rgb.shape[1] / depth_mm.shape[1], rgb.shape[0] / depth_mm.shape[0]
                    Kc = o3c.Tensor(np.diag([sx, sy, 1.0]) @ self.intrinsics.matrix(), o3c.float64)
                self.grid.integrate(blocks, depth, cimg, self.K, Kc, ext, 1000.0, self.config.depth_max, trunc)
            else:
                self.grid.integrate(blocks, depth, self.K, ext, 1000.0, self.config.depth_max, trunc)
        except RuntimeError as err:  # open3d's hash map is full: the volume is too small for the scene
            raise ReconError(
                f"TSDF fusion: {err}; raise fusion.block_count (now {self.config.block_count})"
                f" or fusion.voxel_size (now {self.config.voxel_size} m)"
            ) from None
        self.frames += 1

    def point_cloud(self):
        """Legacy ``open3d.geometry.PointCloud`` of the surface (colored when fused with color)."""
        return self.grid.extract_point_cloud(weight_threshold=self.config.open3d_weight_threshold).to_legacy()

    def mesh(self):
        """Legacy ``open3d.geometry.TriangleMesh`` by marching cubes, with vertex normals."""
        mesh = self.grid.extract_triangle_mesh(weight_threshold=self.config.open3d_weight_threshold).to_legacy()
        mesh.compute_vertex_normals()
        return mesh
