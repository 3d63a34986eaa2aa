"""Which motions the geometry constrains: eigen-analysis of the ICP Hessian.

Point-to-plane ICP's Gauss-Newton matrix ``H = sum w J^T J`` (6x6, body-frame ``(v, w)``)
says how much each motion changes the residuals. In a smooth tunnel the walls' normals
have no component along the axis, so translation along it leaves every residual as it was:
H has a (near) zero eigenvalue there and ICP "slides".

The translation and rotation blocks are analysed separately (as X-ICP, Tuna et al. 2023,
does): a forward-looking camera in a corridor couples lateral shift with yaw (both move
the walls' points alike), and a joint eigen-analysis would report that pair as weak when
each is fine on its own. Eigenvalues are divided by the total weight (rotations also by
the squared RMS range of the points), so each lies in [0, 1] and reads "mean squared
normal component along this direction" (Gelfand et al. 2003).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["DegeneracyConfig", "DegeneracyReport", "analyse"]


@dataclass(frozen=True, kw_only=True)
class DegeneracyConfig:
    """When a direction counts as unconstrained."""

    min_eigenvalue: float = field(
        default=0.005,
        metadata={"ge": 0.0, "le": 1.0, "doc": "normalised eigenvalue below which a direction is unconstrained"},
    )


@dataclass(frozen=True, kw_only=True)
class DegeneracyReport:
    """Eigen-analysis of one registration's Hessian."""

    eigenvalues: np.ndarray  # (6,) normalised: 3 translation (ascending), then 3 rotation (ascending)
    directions: np.ndarray  # (6, 6) columns: unit (v, w) directions, translation ones then rotation ones
    length: float  # m, the rotation scale used
    unconstrained: np.ndarray  # (6,) bool per eigen-direction

    @property
    def degenerate(self) -> bool:
        return bool(self.unconstrained.any())

    @property
    def n_unconstrained(self) -> int:
        return int(self.unconstrained.sum())

    def unconstrained_directions(self) -> np.ndarray:
        """(k, 6) unit (v, w) vectors of the unconstrained directions."""
        return self.directions[:, self.unconstrained].T


def analyse(H: np.ndarray, total_weight: float, length: float, config: DegeneracyConfig = DegeneracyConfig()):
    """:class:`DegeneracyReport` for a Hessian built from ``total_weight`` worth of residuals."""
    length = max(float(length), 1e-3)
    W = max(total_weight, 1e-12)
    Ht = H[:3, :3] / W
    Hr = H[3:, 3:] / (W * length**2)
    vt, et = np.linalg.eigh(0.5 * (Ht + Ht.T))
    vr, er = np.linalg.eigh(0.5 * (Hr + Hr.T))
    vals = np.clip(np.concatenate([vt, vr]), 0.0, None)
    vecs = np.zeros((6, 6))
    vecs[:3, :3] = et
    vecs[3:, 3:] = er
    return DegeneracyReport(
        eigenvalues=vals, directions=vecs, length=length, unconstrained=vals < config.min_eigenvalue
    )
