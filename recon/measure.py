"""Numbers an inspection crew wants from the map: floor, axis, cross-sections, debris volumes, clearance.

Input is the reconstructed map as plain numpy points (N, 3) in a world frame whose ``up``
direction is known (REP-103 worlds: +z). Everything is computed from points, so the fused
map, a dense sample of a mesh and a single back-projected depth frame all work.
:func:`measure_tunnel` runs the steps in order, each in its own module:

* floor (:mod:`.floor`): RANSAC plane with its normal near ``up`` and (almost) nothing below it.
* axis (:mod:`.axis`): a smoothed centreline polyline — from the robot path when given,
  otherwise from the centroids of the map cut along its principal horizontal direction.
* cross-sections (:mod:`.sections`) every ``spacing`` metres: area, width, height and
  coverage of a thin slab across the axis.
* debris (:mod:`.debris`): objects on the floor and their volumes over a height map, the
  floor under each kriged from the visible floor around it.
* clearance (:mod:`.clearance`): per station, the lowest overhead point over a driving
  corridor and the nearest structure left and right of the axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .axis import Centerline, centerline, frame_coords
from .clearance import Clearance, clearance
from .debris import FloorObject, debris_piles
from .floor import Plane, canonical_order, fit_floor, map_points
from .sections import Section, cross_sections

__all__ = ["MeasureConfig", "TunnelMeasurements", "measure_tunnel"]


@dataclass(frozen=True, kw_only=True)
class MeasureConfig:
    """Settings of :func:`measure_tunnel`."""

    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    section_spacing: float = 1.0
    section_thickness: float = 0.05
    section_window: float = 0.5  # m along the axis that may bridge a slab's holes
    cell: float = 0.05
    corridor_width: float = 1.0
    body_height: float = 1.2


@dataclass(frozen=True, kw_only=True)
class TunnelMeasurements:
    floor: Plane
    line: Centerline
    sections: list[Section]
    objects: list[FloorObject]
    clearance: Clearance

    def to_dict(self) -> dict:
        return {
            "format": "tunnelbot-measurements/1",
            "units": {"length": "m", "area": "m^2", "volume": "m^3"},
            "floor": self.floor.to_dict(),
            "axis_length_m": self.line.length,
            "sections": [s.to_dict() for s in self.sections],
            "floor_objects": [o.to_dict() for o in self.objects],
            "clearance": {
                **self.clearance.summary(),
                "s_m": np.round(self.clearance.s, 3).tolist(),
                "overhead_m": [None if not np.isfinite(x) else round(float(x), 4) for x in self.clearance.overhead_m],
                "left_m": [None if not np.isfinite(x) else round(float(x), 4) for x in self.clearance.left_m],
                "right_m": [None if not np.isfinite(x) else round(float(x), 4) for x in self.clearance.right_m],
            },
        }


def measure_tunnel(
    points: np.ndarray, *, path: np.ndarray | None = None, config: MeasureConfig | None = None
) -> TunnelMeasurements:
    """Floor, axis, sections, floor objects and clearance of a map (points (N, 3), metres)."""
    cfg = config or MeasureConfig()
    p = canonical_order(map_points(points, "map"))  # the same map in any point order gives the same numbers
    floor = fit_floor(p, cfg.up)
    line = centerline(p, floor, path=path)
    coords = frame_coords(p, floor, line)
    secs = cross_sections(
        p,
        floor,
        line,
        spacing=cfg.section_spacing,
        thickness=cfg.section_thickness,
        window=cfg.section_window,
        coords=coords,
    )
    objs = debris_piles(p, floor, line=line, cell=cfg.cell)
    clr = clearance(p, floor, line, corridor_width=cfg.corridor_width, body_height=cfg.body_height, coords=coords)
    return TunnelMeasurements(floor=floor, line=line, sections=secs, objects=objs, clearance=clr)
