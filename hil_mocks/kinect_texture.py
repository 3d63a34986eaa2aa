"""What the roadway looks like to the Kinect: procedural albedo and near-infrared reflectance by surface class.

Why apart from the renderer: the texture is a property of the world and the texture seed,
not of a frame — value noise in world coordinates (it stays put as the camera moves), a
palette per surface class, and its smooth terms tabulated once per triangle corner — while
:mod:`.kinect_sim` ray-casts, lights and adds the sensor's defects.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping
from typing import Any

import numpy as np

from .world_raycast import CLASS_NAMES

__all__ = ["SurfaceTexture", "ValueNoise"]

_WALL, _FLOOR, _SUPPORT, _OBSTACLE, _FACE = (
    CLASS_NAMES.index(n) for n in ("wall", "floor", "support", "obstacle", "face")
)


class ValueNoise:
    """Smooth 3D value noise in [0, 1] (trilinear on a periodic random lattice) for procedural texture.

    Evaluated in float32 by eight gathers from a wrap-padded flat copy of the lattice — the
    values of scipy's ``map_coordinates(order=1, mode="grid-wrap")`` at a fraction of its cost.
    """

    def __init__(self, rng: np.random.Generator, n: int = 64) -> None:
        if n & (n - 1):
            raise ValueError(f"value noise lattice size must be a power of two, got {n}")
        self.n = n
        self.grid = rng.random((n, n, n)).astype(np.float32)
        self._m = n + 1
        self._flat = np.pad(self.grid, ((0, 1), (0, 1), (0, 1)), mode="wrap").ravel()

    def __call__(self, p: np.ndarray, freq: float) -> np.ndarray:
        q = np.asarray(p, dtype=np.float32) * np.float32(freq)
        fl = np.floor(q)
        f = q - fl
        i = fl.astype(np.int32)
        i &= self.n - 1  # periodic lattice: a power of two wraps with a mask (float mod is ~100x slower)
        m, g = self._m, self._flat
        base = (i[:, 0] * m + i[:, 1]) * m + i[:, 2]
        fx, fy, fz = f[:, 0], f[:, 1], np.ascontiguousarray(f[:, 2])

        def edge(off: int) -> np.ndarray:  # lerp along the lattice's third axis
            a = g.take(base + off)
            return a + fz * (g.take(base + (off + 1)) - a)

        c00, c01, c10, c11 = edge(0), edge(m), edge(m * m), edge(m * m + m)
        c0 = c00 + fy * (c01 - c00)
        c1 = c10 + fy * (c11 - c10)
        return c0 + fx * (c1 - c0)

    def fbm(self, p: np.ndarray, base_freq: float, octaves: int = 3) -> np.ndarray:
        p = np.asarray(p, dtype=np.float32)
        total = np.zeros(len(p), dtype=np.float32)
        amp, norm, f = 1.0, 0.0, base_freq
        for k in range(octaves):
            total += np.float32(amp) * self(p + np.float32(17.3 * k), f)
            norm += amp
            amp *= 0.5
            f *= 2.7
        return total / np.float32(norm)


# Albedo palette (linear RGB) and per-class texture contrast: albedo = colour * (a0 + a1 * fine noise).
_COAL, _STONE, _DUST, _DUSTY_FLOOR, _BROKEN_ROCK, _PROP_YELLOW, _WOOD = range(1, 8)
_PALETTE = np.array([[0.0, 0.0, 0.0], [0.045, 0.045, 0.05], [0.30, 0.28, 0.25], [0.55, 0.55, 0.52],
                     [0.24, 0.21, 0.17], [0.20, 0.19, 0.18], [0.65, 0.48, 0.06], [0.36, 0.22, 0.10]],
                    dtype=np.float32)  # fmt: skip
_CLASS_COLOUR = np.zeros(256, dtype=np.intp)
_CLASS_A0 = np.zeros(256, dtype=np.float32)
_CLASS_A1 = np.zeros(256, dtype=np.float32)
for _c, _col, _a0, _a1 in ((_WALL, _COAL, 0.55, 0.9), (_FACE, _COAL, 0.55, 0.9), (_FLOOR, _DUSTY_FLOOR, 0.7, 0.6),
                           (_SUPPORT, _PROP_YELLOW, 0.75, 0.5), (_OBSTACLE, _WOOD, 0.7, 0.0)):  # fmt: skip
    _CLASS_COLOUR[_c], _CLASS_A0[_c], _CLASS_A1[_c] = _col, _a0, _a1

#: Triangles with a longer edge (m) are textured per pixel, not from the corner tables (walls: ~0.12 m, floor ~0.07 m).
_MAX_TABLE_EDGE = 0.3
#: Per (world, texture seed): the smooth texture attributes at every triangle corner (see SurfaceTexture.corner_tables).
_TRI_TABLE_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class SurfaceTexture:
    """The surfaces of ``world`` as textured with ``seed``: smooth terms, albedo, IR reflectance, corner tables."""

    def __init__(self, world: Any, seed: int) -> None:
        self.world = world
        self.seed = seed
        self.noise = ValueNoise(np.random.default_rng([seed, 0x7E7]))

    def smooth_attrs(self, pts: np.ndarray, cls: np.ndarray) -> np.ndarray:
        """(N, 2) float32 texture terms that vary slowly over a triangle.

        Column 0: height above the nominal floor line on walls/faces (1 m in worlds without a
        floor model, e.g. a MeshWorld), debris height on the floor; column 1: the coarse
        noise on walls/faces (strata waviness, stone-dust patches).
        """
        out = np.zeros((len(pts), 2), dtype=np.float32)
        wall = np.flatnonzero((cls == _WALL) | (cls == _FACE))
        floor = np.flatnonzero(cls == _FLOOR)
        f = getattr(self.world, "height_above_floor_level", None)
        if f is None:
            out[wall, 0] = 1.0
        else:
            if len(wall):
                out[wall, 0] = f(pts[wall])[0]
            if len(floor):
                out[floor, 0] = self.world.debris_height(pts[floor, 0], pts[floor, 1])
        if len(wall):
            out[wall, 1] = self.noise(pts[wall] + 101.0, 0.8)
        return out

    def corner_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Per-triangle-corner texture tables, or None.

        Returns (row offset per geometry id, (3, 3, T) float32 planes): for the quantities
        [height / debris term, coarse noise, IR reflectance] the value at corner 0 and its
        steps to corners 1 and 2, each a contiguous column, so that a hit's value is
        ``p[0][row] + u * p[1][row] + v * p[2][row]``, and per triangle whether it is too large
        for that (an edge over :data:`_MAX_TABLE_EDGE`: end faces, long beams, obstacles; their
        hits are textured per pixel). Built once per world and texture seed
        from the world's mesh parts; None when the world does not expose them (then everything
        is evaluated per pixel, more slowly).
        """
        parts = getattr(self.world, "_parts", None)
        gclass = getattr(self.world, "geometry_class", None)
        if not isinstance(parts, Mapping) or not gclass or any(c not in parts for c in gclass.values()):
            return None
        try:
            per_world = _TRI_TABLE_CACHE.setdefault(self.world, {})
        except TypeError:  # not weak-referenceable: no cache
            per_world = {}
        if self.seed in per_world:
            return per_world[self.seed]
        offs = np.zeros(max(gclass) + 2, dtype=np.int64)
        corner_vals, big, off = [], [], 0
        for gid in sorted(gclass):
            cls = gclass[gid]
            v, tri = parts[cls]
            v = np.asarray(v, dtype=np.float32)
            c = np.full(len(v), cls, dtype=np.uint8)
            attrs = self.smooth_attrs(v, c)
            rho = self.ir_reflectance(self.albedo(v, c, attrs[:, 0], attrs[:, 1], octaves=1))
            per_vertex = np.stack([attrs[:, 0], attrs[:, 1], rho])  # (3, V)
            tri = np.asarray(tri, dtype=np.intp)
            corner_vals.append(per_vertex[:, tri])  # (3, T_g, 3)
            e = np.linalg.norm(v[tri] - v[np.roll(tri, 1, axis=1)], axis=2).max(axis=1)
            big.append(e > _MAX_TABLE_EDGE)
            offs[gid] = off
            off += len(tri)
        cv = np.concatenate(corner_vals, axis=1)
        c0 = cv[:, :, 0]
        planes = np.ascontiguousarray(np.stack([c0, cv[:, :, 1] - c0, cv[:, :, 2] - c0], axis=1), dtype=np.float32)
        out = (offs, planes, np.concatenate(big))
        per_world[self.seed] = out
        return out

    @staticmethod
    def ir_reflectance(albedo: np.ndarray) -> np.ndarray:
        """Near-infrared reflectance (N,) from the visible albedo (N, 3): dark coal stays dark, with a floor."""
        return np.clip(np.float32(0.8 / 3) * albedo.sum(axis=1) + np.float32(0.04), 0.0, 1.0)

    def albedo(
        self, pts: np.ndarray, cls: np.ndarray, a: np.ndarray, coarse: np.ndarray, octaves: int = 2
    ) -> np.ndarray:
        """Linear RGB albedo (N, 3) float32 of the hit points by surface class with procedural texture (0: no hit).

        Walls: coal seam with rock strata (floor/roof rock and thin partings) and stone-dust
        patches; floor: dusty, broken rock on the debris piles; props: yellow; obstacles: wood grain.
        """
        f32 = np.float32
        fine = self.noise.fbm(pts, 6.0, octaves=octaves)
        wall = (cls == _WALL) | (cls == _FACE)
        band = np.sin(f32(2 * math.pi / 0.9) * (a + f32(0.15) * coarse))
        rock = (a < 0.5) | (a > 2.3) | (band > 0.85)
        colour = np.where(wall & (coarse > 0.62), _DUST, np.where(wall & rock, _STONE, _CLASS_COLOUR[cls]))
        out = _PALETTE[colour] * (_CLASS_A0[cls] + _CLASS_A1[cls] * fine)[:, None]
        fl = np.flatnonzero(cls == _FLOOR)
        if len(fl):  # debris: broken rock where the pile rises above ~1 cm
            wgt = np.clip((a[fl] - f32(0.01)) / f32(0.04), 0.0, 1.0)[:, None]
            broken = _PALETTE[_BROKEN_ROCK] * (f32(0.2) + f32(1.6) * fine[fl] ** 2)[:, None]
            out[fl] += wgt * (broken - out[fl])
        ob = np.flatnonzero(cls == _OBSTACLE)
        if len(ob):
            grain = 0.5 + 0.5 * np.sin(40.0 * (pts[ob, 0] + pts[ob, 1]) + 6 * fine[ob])
            out[ob] = _PALETTE[_WOOD] * (0.7 + 0.4 * grain).astype(f32)[:, None]
        return out
