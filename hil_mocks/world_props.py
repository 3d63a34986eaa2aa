"""What stands in the roadway: rows of supports (hydraulic props or steel arches) and obstacles.

Why apart: each is a mesh built from the roadway's geometry plus the truth an evaluation
reads (where the props' feet are, an obstacle's pose and volume), and the vehicle's footprint
test against them; none of it changes the walls or the floor.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .world_config import FEATURELESS_FADE, Obstacle, WorldConfig
from .world_section import profile_samples, roof_height, section_profile

if TYPE_CHECKING:
    from .world import TunnelWorld

__all__ = ["Frame", "inside_obstacles", "obstacle_mesh", "obstacle_truth", "support_mesh", "support_stations"]

#: Where an obstacle stands: world x, y, floor z under it (m) and yaw (rad).
Frame = tuple[float, float, float, float]


def support_stations(cfg: WorldConfig) -> np.ndarray:
    """Arc lengths of the support rows: every ``support_spacing`` m, none in or near the featureless span."""
    if cfg.support_kind == "none":
        return np.zeros(0)
    s = np.arange(cfg.support_start, cfg.length - 0.5, cfg.support_spacing)
    span = cfg.featureless_span
    if span is not None:
        s = s[(s < span[0] - FEATURELESS_FADE) | (s > span[1] + FEATURELESS_FADE)]
    return s


def support_mesh(world: TunnelWorld) -> tuple[tuple[np.ndarray, np.ndarray] | None, list[dict]]:
    """The support rows' mesh (None: no supports) and their truth (s, kind, and the props' feet)."""
    import open3d as o3d

    cfg = world.config
    truth: list[dict] = []
    stations = support_stations(cfg)
    if len(stations) == 0:
        return None, truth
    meshes = o3d.geometry.TriangleMesh()
    if cfg.support_kind == "props":
        off = cfg.prop_offset
        beam_h = 0.16
        beam_top = roof_height(cfg, off + cfg.prop_radius) - 2 * cfg.wall_roughness - 0.02
        for s0 in stations:
            T = world.centerline(float(s0))
            psi = float(world.heading(s0))
            feet = []
            for side in (1.0, -1.0):
                (x,), (y,) = world.path.xy_of(np.array([s0]), np.array([side * off]))
                z0 = float(world.floor_height(x, y)) - 0.03
                top = float(world.centre_z(s0)) + beam_top - beam_h
                cyl = o3d.geometry.TriangleMesh.create_cylinder(cfg.prop_radius, top - z0, resolution=16, split=1)
                cyl.translate([x, y, (top + z0) / 2])
                meshes += cyl
                feet.append([float(x), float(y), z0 + 0.03])
            beam_len = 2 * off + 0.4
            box = o3d.geometry.TriangleMesh.create_box(0.2, beam_len, beam_h)
            box.translate([-0.1, -beam_len / 2, 0.0])
            R = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
            box.rotate(R, center=(0, 0, 0))
            cz = float(world.centre_z(s0)) + beam_top - beam_h
            box.translate([T[0, 3], T[1, 3], cz])
            meshes += box
            truth.append(
                {"s": float(s0), "kind": "props", "feet": feet, "radius": cfg.prop_radius, "beam_z": cz + beam_h}
            )
        v = np.asarray(meshes.vertices)
        t = np.asarray(meshes.triangles)
        return (v, t), truth
    # steel arches: a rib 0.12 m wide along s, standing 0.10 m proud of the nominal section
    m = profile_samples(cfg)
    _, d, h, nd, nh = section_profile(cfg, m)
    verts, tris = [], []
    base = 0
    for s0 in stations:
        rows = []
        for ds, inset in ((-0.06, 0.10), (0.06, 0.10), (0.06, -0.05), (-0.06, -0.05)):
            dd = d - inset * nd
            hh = h - inset * nh
            ss = np.full(m, s0 + ds)
            x, y = world.path.xy_of(ss, dd)
            rows.append(np.column_stack([x, y, world.centre_z(ss) + hh]))
        ring = np.stack(rows)  # (4, m, 3): front-inner, back-inner, back-outer, front-outer
        verts.append(ring.reshape(-1, 3))
        for r0 in range(4):
            r1 = (r0 + 1) % 4
            a0 = base + r0 * m + np.arange(m - 1)
            a1 = base + r1 * m + np.arange(m - 1)
            tris.append(np.column_stack([a0, a1, a0 + 1]))
            tris.append(np.column_stack([a0 + 1, a1, a1 + 1]))
        base += 4 * m
        truth.append({"s": float(s0), "kind": "arches", "width": 0.12, "depth": 0.15})
    return (np.vstack(verts), np.vstack(tris)), truth


def obstacle_mesh(world: TunnelWorld) -> tuple[tuple[np.ndarray, np.ndarray] | None, list[Frame]]:
    """The obstacles' mesh (None: no obstacles) and where each stands: (x, y, floor z, yaw)."""
    import open3d as o3d

    frames: list[Frame] = []
    if not world.config.obstacles:
        return None, frames
    meshes = o3d.geometry.TriangleMesh()
    for ob in world.config.obstacles:
        (x,), (y,) = world.path.xy_of(np.array([ob.s]), np.array([ob.offset]))
        yaw = float(world.heading(ob.s)) + ob.yaw
        z0 = float(world.floor_height(x, y, debris=False)) - 0.05
        hgt = ob.height + 0.05
        if ob.kind == "box":
            g = o3d.geometry.TriangleMesh.create_box(ob.length, ob.width, hgt)
            g.translate([-ob.length / 2, -ob.width / 2, 0.0])
        else:
            g = o3d.geometry.TriangleMesh.create_cylinder(ob.length / 2, hgt, resolution=24, split=1)
            g.translate([0.0, 0.0, hgt / 2])
        R = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        g.rotate(R, center=(0, 0, 0))
        g.translate([x, y, z0])
        meshes += g
        frames.append((float(x), float(y), z0 + 0.05, yaw))
    return (np.asarray(meshes.vertices), np.asarray(meshes.triangles)), frames


def obstacle_truth(obstacles: tuple[Obstacle, ...], frames: list[Frame]) -> list[dict]:
    """Each obstacle as the truth reports it: pose, size and volume."""
    out = []
    for ob, (x, y, z, yaw) in zip(obstacles, frames, strict=False):
        if ob.kind == "box":
            vol = ob.length * ob.width * ob.height
        else:
            vol = math.pi * (ob.length / 2) ** 2 * ob.height
        out.append(
            {"s": ob.s, "offset": ob.offset, "kind": ob.kind, "centre": [x, y, z], "yaw_rad": yaw,
             "length_m": ob.length, "width_m": ob.width, "height_m": ob.height, "volume_m3": vol}
        )  # fmt: skip
    return out


def inside_obstacles(obstacles: tuple[Obstacle, ...], frames: list[Frame], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Which of the points (x, y) lie inside an obstacle's footprint."""
    hit = np.zeros(np.shape(x), dtype=bool)
    for ob, (ox, oy, _, yaw) in zip(obstacles, frames, strict=False):
        dx, dy = x - ox, y - oy
        a = math.cos(yaw) * dx + math.sin(yaw) * dy
        b = -math.sin(yaw) * dx + math.cos(yaw) * dy
        if ob.kind == "box":
            hit |= (np.abs(a) < ob.length / 2) & (np.abs(b) < ob.width / 2)
        else:
            hit |= np.hypot(a, b) < ob.length / 2
    return hit
