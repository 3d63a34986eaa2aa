"""Parameters that depend on the scene's scale follow the data: one configuration for every scene.

A voxel of 4 cm, a match distance of 10 cm and a keyframe every 8 cm suit a Kinect v2 looking
down a 4 m roadway, whose surfaces lie 1.5 to 4.5 m away; a desk seen from 0.4 to 1.2 m needs
them four times finer, or the registration has too few points and too coarse a map to hold on
to (its frames come out "degenerate"). KISS-ICP derives its voxel size and threshold from the
range it sees; so does this: the median depth of the first frame is the scene's range, and
every metre-valued setting that is a length *in the scene* (not a property of the sensor, such
as its far limit, nor of the odometry) is multiplied by ``range / reference_range``. The
defaults are written for the reference range, 3.2 m, the median depth of the roadway demo.

:data:`SCALED` lists those settings, in one place.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

__all__ = ["SCALED", "ScaleConfig", "scale_factor", "scaled", "scene_range"]

#: (section of ReconConfig, setting) of every length in the scene that scales with it
SCALED: dict[str, tuple[str, ...]] = {
    "registration": (
        "source_voxel", "map_voxel", "max_correspondence", "final_correspondence", "kernel", "convergence",
        "icp_sigma", "keyframe_distance", "map_radius", "map_focus", "overlap_sigma", "overlap_reach",
        "look_back_reach",
    ),
    "cloud": ("min_depth",),
    "depth_filter": ("min_range",),
    "fusion": ("voxel_size",),
    "pose_graph": ("loop_radius", "max_rmse", "max_correspondence_distance"),
}  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class ScaleConfig:
    """How the scene's scale is found (YAML key ``scale``)."""

    auto: bool = field(default=True, metadata={"doc": "scale the scene lengths by the first frame's median depth"})
    reference_range: float = field(
        default=3.2, metadata={"unit": "m", "gt": 0.0, "le": 100.0, "doc": "the range the defaults are written for"}
    )
    range: float | None = field(
        default=None, metadata={"unit": "m", "gt": 0.0, "le": 100.0, "doc": "the scene's range, when known (not auto)"}
    )
    min_factor: float = field(default=0.05, metadata={"gt": 0.0, "le": 1.0})
    max_factor: float = field(default=4.0, metadata={"ge": 1.0, "le": 100.0})


def scene_range(depth_mm: np.ndarray, min_depth: float, max_depth: float) -> float | None:
    """m: the median depth of the valid pixels within the sensor's limits; None when there are too few."""
    z = np.asarray(depth_mm, dtype=np.float32)[::2, ::2] * np.float32(1e-3)
    z = z[np.isfinite(z) & (z > min_depth) & (z < max_depth)]
    return float(np.median(z)) if len(z) >= 100 else None


def scale_factor(config: ScaleConfig, range_m: float | None) -> float:
    """What the scene lengths are multiplied by: the given or found range over the reference."""
    r = config.range if config.range is not None else (range_m if config.auto else None)
    if r is None:
        return 1.0
    return float(np.clip(r / config.reference_range, config.min_factor, config.max_factor))


def scaled(config: Any, factor: float) -> Any:
    """``config`` (a ReconConfig) with every setting of :data:`SCALED` multiplied by ``factor``."""
    if factor == 1.0:
        return config
    changes = {}
    for section, names in SCALED.items():
        sub = getattr(config, section)
        changes[section] = replace(sub, **{n: getattr(sub, n) * factor for n in names})
    return replace(config, **changes)
