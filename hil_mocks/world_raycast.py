"""What the sensors see of a world: triangle meshes by surface class, and ray casts against them.

Why apart from the roadway: the range sensor and the simulated Kinect need only this — first
hits, normals and the surface class of each hit — so any triangle mesh can be a world
(:class:`MeshWorld`: a scanned site, a flat test wall), and :class:`~.world.TunnelWorld` is
one that builds its meshes procedurally.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import SimError

__all__ = ["CLASS_NAMES", "MeshWorld", "RaycastWorld"]

#: Surface classes; the ray caster reports them per hit (KinectSim labels, colours).
CLASS_NAMES: tuple[str, ...] = ("none", "wall", "floor", "support", "obstacle", "face")
WALL, FLOOR, SUPPORT, OBSTACLE, FACE = 1, 2, 3, 4, 5


class RaycastWorld:
    """Meshes ``parts`` (surface class → (vertices (V, 3), triangles (T, 3))) in one open3d RaycastingScene."""

    def __init__(self, parts: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
        import open3d as o3d

        self._parts = parts
        self.scene = o3d.t.geometry.RaycastingScene()
        #: geometry id in ``scene`` → surface class (index into :data:`CLASS_NAMES`)
        self.geometry_class: dict[int, int] = {}
        for cls, (v, t) in parts.items():
            gid = self.scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
            self.geometry_class[int(gid)] = cls
        lut = np.zeros(max(self.geometry_class) + 2, dtype=np.uint8)
        for gid, cls in self.geometry_class.items():
            lut[gid] = cls
        self._class_lut = lut  # the invalid id (2**32-1) is mapped by clipping to the last slot (0)

    def raycast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances (N,) along unit ``directions`` to the first hit (inf: none) and unit normals (N, 3)."""
        t, n, _ = self.raycast_full(origins, directions)
        return t, n

    def raycast_full(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`raycast`, plus the surface class of each hit (uint8, 0 = none; see :data:`CLASS_NAMES`)."""
        import open3d as o3d

        o = np.asarray(origins, dtype=np.float32).reshape(-1, 3)
        dirs = np.asarray(directions, dtype=np.float32).reshape(-1, 3)
        norm = np.linalg.norm(dirs, axis=1, keepdims=True)
        if np.any(norm == 0):
            raise SimError("raycast: a direction vector has zero length")
        dirs = dirs / norm
        rays = o3d.core.Tensor(np.ascontiguousarray(np.hstack([np.broadcast_to(o, dirs.shape), dirs])))
        # open3d's thread pool costs ~1 ms per call: small batches (range sensor) run on one thread
        ans = self.scene.cast_rays(rays, nthreads=1 if len(dirs) < 4096 else 0)
        t = ans["t_hit"].numpy().astype(np.float64)
        n = ans["primitive_normals"].numpy().astype(np.float64)
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        cls = self._class_lut[np.clip(gid, 0, len(self._class_lut) - 1)]
        return t, n, cls

    def mesh_legacy(self, *, colored: bool = True):
        """The whole world as one ``open3d.geometry.TriangleMesh`` (vertex colours by surface class)."""
        import open3d as o3d

        palette = {WALL: (0.25, 0.24, 0.22), FLOOR: (0.35, 0.31, 0.26), SUPPORT: (0.85, 0.65, 0.1),
                   OBSTACLE: (0.55, 0.35, 0.18), FACE: (0.1, 0.1, 0.1)}  # fmt: skip
        out = o3d.geometry.TriangleMesh()
        for cls, (v, t) in self._parts.items():
            m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t.astype(np.int32)))
            if colored:
                m.paint_uniform_color(palette[cls])
            out += m
        out.compute_vertex_normals()
        return out


class MeshWorld(RaycastWorld):
    """Any triangle mesh as a world the sensors can see (a scanned site, a test target such as a flat wall).

    ``meshes`` maps a surface class name (one of :data:`CLASS_NAMES`) to an open3d legacy
    ``TriangleMesh``. It offers the ray-casting part of :class:`~.world.TunnelWorld`'s
    interface; :meth:`floor_height` casts a ray down (slower than the tunnel's analytic floor).
    """

    def __init__(self, meshes: dict[str, Any]) -> None:
        parts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for name, mesh in meshes.items():
            if name not in CLASS_NAMES[1:]:
                raise SimError(
                    f"mesh world: unknown surface class {name!r}; expected one of {', '.join(CLASS_NAMES[1:])}"
                )
            v = np.asarray(mesh.vertices, dtype=np.float64)
            t = np.asarray(mesh.triangles, dtype=np.int64)
            if len(t) == 0:
                raise SimError(f"mesh world: the {name!r} mesh has no triangles")
            parts[CLASS_NAMES.index(name)] = (v, t)
        super().__init__(parts)

    def floor_height(self, x: np.ndarray | float, y: np.ndarray | float, *, debris: bool = True) -> np.ndarray:
        """Height of the highest surface below z = 1000 m at x, y (NaN where there is none)."""
        scalar = np.ndim(x) == 0 and np.ndim(y) == 0
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        o = np.column_stack([x, y, np.full_like(x, 1000.0)])
        t, _ = self.raycast(o, np.tile([0.0, 0.0, -1.0], (len(x), 1)))
        z = np.where(np.isfinite(t), 1000.0 - t, np.nan)
        return z[0] if scalar else z
