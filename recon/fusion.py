"""TSDF fusion with open3d's tensor ``VoxelBlockGrid``: a colored mesh and point cloud.

The legacy ``ScalableTSDFVolume`` returned empty meshes with open3d 0.20 here; the tensor
grid is the maintained path and runs on the CPU device.

open3d's calls hold the GIL from start to end (a frame's integration takes a few hundred
milliseconds, growing the hash map longer), so in a process that also runs a robot's serial
link or any other thread that must answer on time the grid lives in a worker process of its
own (``recon/fusion_worker.py``): :class:`TSDFFusion` sends it the frames and gets the surface
back, and this process's threads keep running while it fuses. The results are the same either
way (the worker runs the same :class:`_Grid`).
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
import weakref
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Literal

import numpy as np

from .errors import ReconError
from .pointcloud import CameraIntrinsics
from .trajectory import invert

__all__ = ["FusionConfig", "TSDFFusion"]

#: Integrations sent to the worker before this process waits for the oldest one's answer: enough
#: to overlap the next frames' depth filtering with fusion, few enough that an error surfaces
#: within a few frames and the socket holds little.
_WINDOW = 4


@dataclass(frozen=True, kw_only=True)
class FusionConfig:
    """Volume parameters: voxel size, depth cut-off, how many frames to skip, and where it runs."""

    voxel_size: float = field(default=0.02, metadata={"unit": "m", "gt": 0.001, "le": 1.0})
    block_resolution: int = field(default=16, metadata={"ge": 4, "le": 32})
    block_count: int = field(
        default=2000,
        metadata={"ge": 100, "le": 2000000,
                  "doc": "initial capacity of the volume's hash map, in blocks; it doubles as the map grows"},
    )  # fmt: skip
    depth_max: float = field(default=4.0, metadata={"unit": "m", "gt": 0.1})
    trunc_voxels: float = field(default=4.0, metadata={"gt": 1.0, "le": 32.0, "doc": "truncation in voxels"})
    every: int = field(default=1, metadata={"ge": 1, "le": 1000, "doc": "integrate every n-th frame"})
    weight_threshold: float = field(
        default=3.0,
        metadata={"ge": 1.0, "le": 1000.0, "doc": "surface kept where at least this many frames saw it"},
    )
    runs_in: Literal["auto", "process", "here"] = field(
        default="auto",
        metadata={"doc": "process: a worker process of its own (open3d holds the GIL while it fuses);"
                         " here: this process; auto: a process when this one runs other threads"},
    )  # fmt: skip

    @property
    def open3d_weight_threshold(self) -> float:
        """open3d keeps voxels whose weight (one per frame that saw them) is strictly above its
        threshold, so "at least N frames" is N - 0.5 there."""
        return math.ceil(self.weight_threshold) - 0.5


class _Grid:
    """The volume itself, in whichever process holds it: plain arrays in, plain arrays out."""

    def __init__(self, K: np.ndarray, config: FusionConfig, color: bool) -> None:
        import open3d as o3d
        import open3d.core as o3c

        self._o3d, self._o3c = o3d, o3c
        self.config = config
        self.color = color
        names = ("tsdf", "weight", "color") if color else ("tsdf", "weight")
        channels = ((1), (1), (3)) if color else ((1), (1))
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=names,
            attr_dtypes=(o3c.float32,) * len(names),
            attr_channels=channels,
            voxel_size=config.voxel_size,
            block_resolution=config.block_resolution,
            block_count=config.block_count,
            device=o3c.Device("CPU:0"),
        )
        self.K_matrix = np.asarray(K, dtype=np.float64)
        self.K = o3c.Tensor(self.K_matrix, o3c.float64)

    def integrate(self, depth_mm: np.ndarray, T_camera_world: np.ndarray, color_bgr: np.ndarray | None) -> None:
        o3d, o3c = self._o3d, self._o3c
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth_mm, dtype=np.float32)))
        ext = o3c.Tensor(np.asarray(T_camera_world, dtype=np.float64), o3c.float64)
        trunc, dmax = self.config.trunc_voxels, self.config.depth_max
        try:
            blocks = self.grid.compute_unique_block_coordinates(depth, self.K, ext, 1000.0, dmax, trunc)
            if self.color and color_bgr is not None:
                rgb = np.ascontiguousarray(color_bgr[..., ::-1], dtype=np.float32) / 255.0
                cimg = o3d.t.geometry.Image(o3c.Tensor(rgb))
                Kc = self.K
                if rgb.shape[:2] != depth_mm.shape:
                    sx, sy = rgb.shape[1] / depth_mm.shape[1], rgb.shape[0] / depth_mm.shape[0]
                    Kc = o3c.Tensor(np.diag([sx, sy, 1.0]) @ self.K_matrix, o3c.float64)
                self.grid.integrate(blocks, depth, cimg, self.K, Kc, ext, 1000.0, dmax, trunc)
            else:
                self.grid.integrate(blocks, depth, self.K, ext, 1000.0, dmax, trunc)
        except RuntimeError as err:  # open3d could not grow its hash map (memory)
            raise ReconError(
                f"TSDF fusion: {err}; the volume could not hold the scene at fusion.voxel_size"
                f" {self.config.voxel_size} m (raise it, or fuse fewer frames)"
            ) from None

    def point_cloud(self) -> dict[str, np.ndarray]:
        try:
            pcd = self.grid.extract_point_cloud(weight_threshold=self.config.open3d_weight_threshold).to_legacy()
        except RuntimeError:  # open3d cannot make a cloud of no points: no surface was seen often enough
            return {"points": np.zeros((0, 3))}
        return {k: np.asarray(getattr(pcd, k)) for k in ("points", "colors", "normals") if getattr(pcd, f"has_{k}")()}

    def mesh(self) -> dict[str, np.ndarray]:
        try:
            mesh = self.grid.extract_triangle_mesh(weight_threshold=self.config.open3d_weight_threshold).to_legacy()
        except RuntimeError:  # no surface (as for the cloud)
            return {"vertices": np.zeros((0, 3)), "triangles": np.zeros((0, 3), dtype=np.int32)}
        mesh.compute_vertex_normals()
        out = {"vertices": np.asarray(mesh.vertices), "triangles": np.asarray(mesh.triangles)}
        for k in ("vertex_colors", "vertex_normals"):
            if getattr(mesh, f"has_{k}")():
                out[k] = np.asarray(getattr(mesh, k))
        return out


class _GridProcess:
    """A :class:`_Grid` in a worker process (``python -m tunnelbot.recon.fusion_worker FD``),
    spoken to over a socket pair with pickled tuples. Integrations are pipelined (at most
    ``_WINDOW`` unanswered); the worker exits when this end closes, so a parent killed by any
    signal leaves no worker behind."""

    def __init__(self, K: np.ndarray, config: FusionConfig, color: bool) -> None:
        ours, theirs = socket.socketpair()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", f"{__package__}.fusion_worker", str(theirs.fileno())],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
            )
        except OSError as err:
            ours.close()
            raise ReconError(f"TSDF fusion: could not start its worker ({err}); set fusion.runs_in: here") from None
        finally:
            theirs.close()
        self.conn = Connection(ours.detach())
        self.pending = 0
        self._finalizer = weakref.finalize(self, _close_worker, self.conn, self.proc)
        self._call("init", K, config, color)

    def _answer(self) -> object:
        try:
            kind, value = self.conn.recv()
        except (EOFError, OSError):
            code = self.proc.wait(10)
            how = f"signal {-code}" if code < 0 else f"exit code {code}"
            raise ReconError(f"TSDF fusion: its worker process (pid {self.proc.pid}) ended with {how}") from None
        if kind == "error":
            raise ReconError(str(value))
        return value

    def _call(self, *msg: object) -> object:
        while self.pending:  # answers come in order: the integrations' first
            self.pending -= 1
            self._answer()
        self._send(msg)
        return self._answer()

    def _send(self, msg: tuple) -> None:
        try:
            self.conn.send(msg)
        except OSError as err:
            while True:  # the worker is gone: its answers left, then the EOF that says how it ended
                self._answer()
                if not self.conn.poll(10):
                    pid = self.proc.pid
                    raise ReconError(f"TSDF fusion: its worker process (pid {pid}) stopped reading ({err})") from None

    def integrate(self, depth_mm: np.ndarray, T_camera_world: np.ndarray, color_bgr: np.ndarray | None) -> None:
        if self.pending >= _WINDOW:
            self.pending -= 1
            self._answer()
        depth = np.ascontiguousarray(depth_mm, dtype=np.float32)
        color = None if color_bgr is None else np.ascontiguousarray(color_bgr)
        self._send(("integrate", depth, np.asarray(T_camera_world, dtype=np.float64), color))
        self.pending += 1

    def point_cloud(self) -> dict[str, np.ndarray]:
        return self._call("point_cloud")  # type: ignore[return-value]

    def mesh(self) -> dict[str, np.ndarray]:
        return self._call("mesh")  # type: ignore[return-value]

    def close(self) -> None:
        self._finalizer()


def _close_worker(conn: Connection, proc: subprocess.Popen) -> None:
    conn.close()  # the worker reads EOF and exits
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class TSDFFusion:
    """Integrates depth (+ color registered to depth, when there is some) at given camera poses."""

    def __init__(self, intrinsics: CameraIntrinsics, config: FusionConfig = FusionConfig(), *, color: bool = True):
        self.config = config
        self.color = color
        self.intrinsics = intrinsics
        self.frames = 0
        where = config.runs_in
        if where == "auto":
            where = "process" if threading.active_count() > 1 else "here"
        #: Where the volume is: "here" or "process" (a worker process of its own).
        self.runs_in = where
        grid = _GridProcess if where == "process" else _Grid
        self._grid: _Grid | _GridProcess = grid(intrinsics.matrix(), config, color)

    def integrate(self, depth_mm: np.ndarray, T_world_camera: np.ndarray, color_bgr: np.ndarray | None = None) -> None:
        """Add one frame; depth in millimetres (0 invalid), pose maps camera to world."""
        self._grid.integrate(depth_mm, invert(T_world_camera), color_bgr if self.color else None)
        self.frames += 1

    def point_cloud(self):
        """Legacy ``open3d.geometry.PointCloud`` of the surface (colored when fused with color)."""
        import open3d as o3d

        arrays = self._grid.point_cloud()
        pcd = o3d.geometry.PointCloud()
        for k, v in arrays.items():
            setattr(pcd, k, o3d.utility.Vector3dVector(v))
        return pcd

    def mesh(self):
        """Legacy ``open3d.geometry.TriangleMesh`` by marching cubes, with vertex normals."""
        import open3d as o3d

        arrays = self._grid.mesh()
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(arrays["vertices"]), o3d.utility.Vector3iVector(arrays["triangles"])
        )
        for k in ("vertex_colors", "vertex_normals"):
            if k in arrays:
                setattr(mesh, k, o3d.utility.Vector3dVector(arrays[k]))
        return mesh

    def close(self) -> None:
        """Free the volume (and end its worker process, if it has one)."""
        if isinstance(self._grid, _GridProcess):
            self._grid.close()
