"""Which motions the geometry constrains: eigen-analysis of the ICP Hessian.

Point-to-plane ICP's Gauss-Newton matrix ``H = sum w J^T J`` (6x6, body-frame ``(v, w)``)
says how much each motion changes the residuals. In a smooth tunnel the walls' normals
have no component along the axis, so translation along it leaves every residual as it was:
H has a (near) zero eigenvalue there and ICP "slides". Translations (m) and rotations (rad)
are made comparable by scaling rotations with a characteristic length (the points' RMS
range), then eigenvalues are divided by the total weight, so each lies in [0, 1] and means
"average squared normal component along this direction" (Zhang et al. 2016, Gelfand 2003).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["DegeneracyConfig", "DegeneracyReport", "analyse"]


@dataclass(frozen=True, kw_only=True)
class DegeneracyConfig:
    """When a direction counts as unconstrained."""

    min_eigenvalue: float = field(
        default=0.002,
        metadata={"ge": 0.0, "le": 1.0, "doc": "normalised eigenvalue below which a direction is unconstrained"},
    )


@dataclass(frozen=True, kw_only=True)
class DegeneracyReport:
    """Eigen-analysis of one registration's Hessian."""

    eigenvalues: np.ndarray  # (6,) normalised, ascending
    directions: np.ndarray  # (6, 6) columns: unit directions in the scaled (v, w * length) space
    length: float  # m, the rotation scale used
    unconstrained: np.ndarray  # (6,) bool per eigen-direction

    @property
    def degenerate(self) -> bool:
        return bool(self.unconstrained.any())

    @property
    def n_unconstrained(self) -> int:
        return int(self.unconstrained.sum())

    def unconstrained_directions(self) -> np.ndarray:
        """(k, 6) unit vectors in plain (v, w) coordinates of the unconstrained directions."""
        S = np.diag([1.0, 1.0, 1.0, 1.0 / self.length, 1.0 / self.length, 1.0 / self.length])
        D = (S @ self.directions[:, self.unconstrained]).T
        return D / np.linalg.norm(D, axis=1, keepdims=True) if len(D) else D


def analyse(H: np.ndarray, total_weight: float, length: float, config: DegeneracyConfig = DegeneracyConfig()):
    """:class:`DegeneracyReport` for a Hessian built from ``total_weight`` worth of residuals."""
    length = max(float(length), 1e-3)
    S = np.diag([1.0, 1.0, 1.0, 1.0 / length, 1.0 / length, 1.0 / length])
    Hs = S @ H @ S / max(total_weight, 1e-12)
    vals, vecs = np.linalg.eigh(0.5 * (Hs + Hs.T))
    vals = np.clip(vals, 0.0, None)
    return DegeneracyReport(
        eigenvalues=vals, directions=vecs, length=length, unconstrained=vals < config.min_eigenvalue
    )
