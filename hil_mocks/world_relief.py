"""The roadway's random relief: smooth random fields (wall and floor roughness) and debris piles.

Why apart from the geometry: these are the parts drawn from the seed, and the debris piles
carry the numbers an evaluation checks (their true volume above the floor), so their shape
and their volume live together, next to nothing else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .world_config import DebrisPile

__all__ = ["FourierField", "Pile", "piles_height"]


@dataclass(frozen=True)
class FourierField:
    """A smooth zero-mean random field of unit RMS: sum of random Fourier modes in 2D."""

    k1: np.ndarray
    k2: np.ndarray
    phase: np.ndarray

    @classmethod
    def make(cls, rng: np.random.Generator, n: int, lam_min: float, lam_max: float) -> FourierField:
        lam = np.exp(rng.uniform(math.log(lam_min), math.log(lam_max), n))
        ang = rng.uniform(0, 2 * math.pi, n)
        k = 2 * math.pi / lam
        return cls(k * np.cos(ang), k * np.sin(ang), rng.uniform(0, 2 * math.pi, n))

    def __call__(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        arg = a[..., None] * self.k1 + b[..., None] * self.k2 + self.phase
        return np.cos(arg).sum(axis=-1) * math.sqrt(2.0 / len(self.k1))


@dataclass(frozen=True, kw_only=True)
class Pile:
    """One debris pile as generated: a raised-cosine elliptic mound with a rough surface, in world x, y."""

    index: int
    cfg: DebrisPile
    cx: float
    cy: float
    heading: float
    modes: FourierField
    norm: float  # divides the modes so |relief| <= 1

    @classmethod
    def make(cls, index: int, cfg: DebrisPile, *, seed: int, cx: float, cy: float, heading: float) -> Pile:
        """The ``index``-th pile of a world of ``seed``, centred at world (cx, cy), its length along ``heading``."""
        modes = FourierField.make(np.random.default_rng([seed, 1000 + index]), 12, 0.08, 0.5)
        # normalise the relief to |max| = 1 over the footprint, so heights stay >= 0 for roughness <= 0.5
        ga, gb = np.meshgrid(
            np.linspace(-cfg.length / 2, cfg.length / 2, 121), np.linspace(-cfg.width / 2, cfg.width / 2, 121)
        )
        norm = float(np.abs(modes(ga, gb)).max())
        return cls(index=index, cfg=cfg, cx=cx, cy=cy, heading=heading, modes=modes, norm=norm)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height above the floor (m) at world x, y; zero outside the footprint."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        dx, dy = x - self.cx, y - self.cy
        a = c * dx + s * dy
        b = -s * dx + c * dy
        return self.local_height(a, b)

    def local_height(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        ra, rb = self.cfg.length / 2, self.cfg.width / 2
        r = np.sqrt((a / ra) ** 2 + (b / rb) ** 2)
        inside = r < 1.0
        out = np.zeros(np.shape(a))
        if np.any(inside):
            ai, bi, ri = a[inside], b[inside], r[inside]
            env = 0.5 * self.cfg.height * (1.0 + np.cos(math.pi * ri))
            relief = self.modes(ai, bi) / self.norm if self.cfg.roughness > 0 else 0.0
            out[inside] = env * (1.0 + self.cfg.roughness * relief)
        return out

    @property
    def envelope_volume(self) -> float:
        """Exact volume of the smooth raised-cosine envelope: π·H·a·b·(1/2 − 2/π²)."""
        return math.pi * self.cfg.height * self.cfg.length / 2 * self.cfg.width / 2 * (0.5 - 2.0 / math.pi**2)

    def integrated_volume(self, n: int = 1000) -> float:
        """Volume above the floor by the midpoint rule on an n x n grid over the footprint."""
        ra, rb = self.cfg.length / 2, self.cfg.width / 2
        da, db = 2 * ra / n, 2 * rb / n
        a = -ra + da * (np.arange(n) + 0.5)
        b = -rb + db * (np.arange(n) + 0.5)
        total = 0.0
        for chunk in np.array_split(np.arange(n), 10):  # bounded memory
            A, B = np.meshgrid(a[chunk], b, indexing="ij")
            total += float(self.local_height(A, B).sum())
        return total * da * db


def piles_height(piles: list[Pile], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Summed height (m) of the piles above the floor at world x, y (0 off the piles)."""
    out = np.zeros(np.shape(x))
    for p in piles:
        r = max(p.cfg.length, p.cfg.width) / 2
        near = (np.abs(x - p.cx) < r) & (np.abs(y - p.cy) < r)
        if np.any(near):
            out[near] += p.height(x[near], y[near])
    return out
