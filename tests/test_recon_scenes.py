"""Synthetic scenes rendered to depth images (open3d ray casting), shared by the recon tests.

A long box corridor (walls, floor, roof, nothing else) is the textbook degenerate case:
translation along its axis changes no residual. A corner of three planes constrains all
six directions. Both are rendered from a camera on a body whose x axis points along the
corridor, through the robot's optical-frame mount, so the tests exercise the same frames
as the robot.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
from tunnelbot.recon.pointcloud import CameraIntrinsics, ray_table

INTR = CameraIntrinsics(width=160, height=120, fx=110.0, fy=110.0, cx=79.5, cy=59.5)

#: optical (z forward, x right, y down) -> base (x forward, y left, z up), 0.4 m above the floor
T_BASE_CAMERA = np.array([[0.0, 0.0, 1.0, 0.30], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.40], [0.0, 0.0, 0.0, 1.0]])


def _box(x0, x1, y0, y1, z0, z1) -> o3d.geometry.TriangleMesh:
    m = o3d.geometry.TriangleMesh.create_box(x1 - x0, y1 - y0, z1 - z0)
    m.translate((x0, y0, z0))
    return m


def corridor(length: float = 40.0, width: float = 2.0, height: float = 2.0, features: bool = False):
    """Mesh of a box corridor along +x from x = -2 (open on no side); optional boxes at both ends."""
    t = 0.1
    parts = [
        _box(-2, length, -width / 2, width / 2, -t, 0),  # floor
        _box(-2, length, -width / 2, width / 2, height, height + t),  # roof
        _box(-2, length, -width / 2 - t, -width / 2, 0, height),  # right wall
        _box(-2, length, width / 2, width / 2 + t, 0, height),  # left wall
        _box(-2 - t, -2, -width / 2, width / 2, 0, height),  # back end
        _box(length, length + t, -width / 2, width / 2, 0, height),  # far end
    ]
    if features:
        for x in (0.5, 1.7, 3.0, length - 4.0, length - 2.5):
            parts.append(_box(x, x + 0.3, width / 2 - 0.35, width / 2, 0, 1.2))
            parts.append(_box(x + 0.4, x + 0.6, -width / 2, -width / 2 + 0.25, 0, 1.6))
    mesh = parts[0]
    for p in parts[1:]:
        mesh += p
    return mesh


def corner():
    """Three orthogonal walls meeting 3 m ahead of the origin (floor, a left and a front wall)."""
    return _box(-1, 3, -2, 2, -0.1, 0) + _box(3, 3.1, -2, 2, 0, 2.5) + _box(-1, 3, 1.0, 1.1, 0, 2.5)


class Renderer:
    """Depth images (float32 mm, 0 = no hit) of a mesh from body poses."""

    def __init__(self, mesh: o3d.geometry.TriangleMesh, intr: CameraIntrinsics = INTR, T_base_camera=T_BASE_CAMERA):
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        self.intr = intr
        self.T_bc = T_base_camera
        self.rays = ray_table(intr).reshape(-1, 3).astype(np.float64)

    def depth(self, T_world_base: np.ndarray, noise_mm: float = 0.0, rng=None) -> np.ndarray:
        T = T_world_base @ self.T_bc
        d = self.rays / np.linalg.norm(self.rays, axis=1, keepdims=True)
        dirs = d @ T[:3, :3].T
        orig = np.broadcast_to(T[:3, 3], dirs.shape)
        rays = o3d.core.Tensor(np.hstack([orig, dirs]).astype(np.float32))
        t = self.scene.cast_rays(rays)["t_hit"].numpy()
        z = t * d[:, 2] * 1000.0
        z[~np.isfinite(z)] = 0.0
        if noise_mm and rng is not None:
            z = np.where(z > 0, z + rng.normal(0, noise_mm, z.shape), 0.0)
        return z.reshape(self.intr.height, self.intr.width).astype(np.float32)


def pose_x(x: float, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (x, y, 0.0)
    return T


def test_renderer_sees_the_corridor_walls_at_the_right_depth():
    r = Renderer(corridor())
    d = r.depth(pose_x(0.0))
    assert (d > 0).mean() > 0.99
    # the optical centre ray looks along the axis at 0.4 m height: it hits the far end wall at x = 40
    assert d[59:61, 79:81].mean() == pytest.approx((40.0 - 0.30) * 1000.0, rel=1e-3)
