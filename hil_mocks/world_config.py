"""The parameters of a procedural roadway: what a world YAML file says, checked at load.

Why a module of its own: a world file is read (``tunnelbot sim --world``, the demo, the
benches) long before anything is built from it, and a wrong key must fail there with the
file and the key. :class:`~.world.TunnelWorld` turns a :class:`WorldConfig` into geometry;
the meaning of every parameter is described in :mod:`.world`.

Units: m, rad.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Literal

from ..typed_yaml import from_mapping, load_yaml, param, to_mapping

__all__ = [
    "FEATURELESS_FADE",
    "DebrisPile",
    "Obstacle",
    "WorldConfig",
    "default_world_config",
    "load_world",
    "world_from_mapping",
]

#: m, the roughness fades in/out over this length at the ends of the featureless span
FEATURELESS_FADE = 0.5


@dataclass(frozen=True, kw_only=True)
class DebrisPile:
    """A heap of broken rock on the floor, centred at arc length ``s`` and lateral ``offset``."""

    s: float = param(unit="m", ge=0.0, doc="arc length of the pile centre")
    offset: float = param(default=0.0, unit="m", ge=-10.0, le=10.0, doc="lateral offset of the centre, left +")
    length: float = param(default=1.2, unit="m", gt=0.05, le=10.0, doc="footprint extent along the roadway")
    width: float = param(default=1.0, unit="m", gt=0.05, le=10.0, doc="footprint extent across the roadway")
    height: float = param(default=0.3, unit="m", gt=0.0, le=3.0, doc="peak height above the floor")
    roughness: float = param(default=0.2, ge=0.0, le=0.5, doc="relative relief of the rock surface")


@dataclass(frozen=True, kw_only=True)
class Obstacle:
    """Something standing on the floor: a box (timber chock, crate) or a cylinder (barrel)."""

    s: float = param(unit="m", ge=0.0)
    offset: float = param(default=0.0, unit="m", ge=-10.0, le=10.0)
    kind: Literal["box", "cylinder"] = "box"
    length: float = param(default=0.4, unit="m", gt=0.01, le=10.0, doc="along the roadway (box) or diameter")
    width: float = param(default=0.4, unit="m", gt=0.01, le=10.0, doc="across the roadway (box only)")
    height: float = param(default=0.4, unit="m", gt=0.01, le=5.0)
    yaw: float = param(default=0.0, unit="rad", ge=-math.pi, le=math.pi, doc="rotation from the roadway axis")


@dataclass(frozen=True, kw_only=True)
class WorldConfig:
    """Parameters of a procedural roadway (load with :func:`load_world`)."""

    seed: int = param(default=0, ge=0, le=2**32 - 1)
    length: float = param(default=60.0, unit="m", ge=3.0, le=2000.0)
    curvature: float = param(default=0.0, unit="1/m", ge=-0.2, le=0.2, doc="of the curved part; + turns left")
    curve_start: float = param(default=0.0, unit="m", ge=0.0)
    curve_length: float | None = param(default=None, unit="m", ge=0.0, doc="default: to the end")
    slope: float = param(default=0.0, unit="rad", ge=-0.5, le=0.5, doc="grade along the axis, + climbs")
    cross_slope: float = param(default=0.0, unit="rad", ge=-0.3, le=0.3, doc="floor tilt across, + left side up")
    undulation: float = param(default=0.05, unit="m", ge=0.0, le=1.0, doc="amplitude of long floor waves")
    floor_roughness: float = param(default=0.01, unit="m", ge=0.0, le=0.2, doc="RMS of small floor bumps")
    section: Literal["arch", "rectangular"] = "arch"
    width: float = param(default=4.0, unit="m", ge=1.0, le=20.0)
    height: float = param(default=3.0, unit="m", ge=1.0, le=15.0, doc="floor to roof crown")
    arch_rise: float | None = param(default=None, unit="m", gt=0.0, doc="roof rise of an arch; default width/3")
    wall_roughness: float = param(default=0.04, unit="m", ge=0.0, le=0.5, doc="RMS wall displacement")
    support_kind: Literal["props", "arches", "none"] = "props"
    support_spacing: float = param(default=1.5, unit="m", gt=0.2, le=100.0)
    support_start: float = param(default=2.0, unit="m", ge=0.0)
    support_offset: float | None = param(default=None, unit="m", gt=0.0, doc="|d| of the props; default W/2-0.4")
    prop_radius: float = param(default=0.09, unit="m", gt=0.01, le=0.5)
    debris: tuple[DebrisPile, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    featureless_start: float | None = param(default=None, unit="m", ge=0.0)
    featureless_length: float = param(default=0.0, unit="m", ge=0.0)
    wall_resolution: float = param(default=0.1, unit="m", ge=0.02, le=1.0, doc="mesh spacing of walls and roof")
    floor_resolution: float = param(default=0.05, unit="m", ge=0.01, le=1.0, doc="mesh spacing of the floor")
    station_spacing: float = param(default=1.0, unit="m", gt=0.05, doc="spacing of truth cross-sections")

    # ---- derived ------------------------------------------------------------------------
    @property
    def rise(self) -> float:
        """Roof rise of the arch (0 for a rectangular section)."""
        if self.section == "rectangular":
            return 0.0
        return self.arch_rise if self.arch_rise is not None else self.width / 3.0

    @property
    def curve_end(self) -> float:
        if self.curvature == 0.0:
            return self.curve_start
        end = self.length if self.curve_length is None else self.curve_start + self.curve_length
        return min(end, self.length)

    @property
    def featureless_span(self) -> tuple[float, float] | None:
        if self.featureless_start is None or self.featureless_length <= 0.0:
            return None
        return (self.featureless_start, self.featureless_start + self.featureless_length)

    @property
    def prop_offset(self) -> float:
        return self.support_offset if self.support_offset is not None else self.width / 2 - 0.4

    def validate(self, fail) -> None:
        if self.rise >= self.height - 0.3:
            fail("arch_rise", f"less than height - 0.3 m ({self.height - 0.3:g} m)", f"{self.rise:g} m")
        if self.curvature != 0.0:
            if abs(1.0 / self.curvature) < self.width:
                fail("curvature", f"a radius of at least the width ({self.width:g} m)", f"{1 / self.curvature:g} m")
            turn = abs(self.curvature) * (self.curve_end - self.curve_start)
            if turn > 0.9 * math.pi:
                fail("curve_length", "a total turn below 0.9*pi rad", f"{turn:.3f} rad")
            if self.curve_start >= self.length:
                fail("curve_start", f"less than length ({self.length:g} m)", f"{self.curve_start:g} m")
        span = self.featureless_span
        if span is not None and span[1] > self.length:
            fail("featureless_length", f"a span ending before length ({self.length:g} m)", f"end at {span[1]:g} m")
        if self.support_kind == "props" and not 0.2 < self.prop_offset < self.width / 2 - self.prop_radius:
            fail(
                "support_offset",
                f"between 0.2 m and width/2 - prop_radius ({self.width / 2 - self.prop_radius:g} m)",
                f"{self.prop_offset:g} m",
            )
        half = self.width / 2
        for i, pile in enumerate(self.debris):
            if pile.s - pile.length / 2 < 0.0 or pile.s + pile.length / 2 > self.length:
                fail(f"debris[{i}].s", f"a footprint inside 0..{self.length:g} m", f"{pile.s:g} m")
            if abs(pile.offset) + pile.width / 2 > half - 0.05:
                fail(f"debris[{i}].offset", f"|offset| + width/2 <= {half - 0.05:g} m", f"{pile.offset:g} m")
            if span is not None and _overlaps(pile.s - pile.length / 2, pile.s + pile.length / 2, *span):
                fail(f"debris[{i}].s", f"outside the featureless span {span[0]:g}..{span[1]:g} m", f"{pile.s:g} m")
        for i, ob in enumerate(self.obstacles):
            r = math.hypot(ob.length, ob.width if ob.kind == "box" else ob.length) / 2
            if not r <= ob.s <= self.length - r:
                fail(f"obstacles[{i}].s", f"a footprint inside 0..{self.length:g} m", f"{ob.s:g} m")
            if abs(ob.offset) + r > half:
                fail(f"obstacles[{i}].offset", f"|offset| + half diagonal <= {half:g} m", f"{ob.offset:g} m")
            if ob.height >= self.height - self.rise:
                fail(f"obstacles[{i}].height", f"below the wall height ({self.height - self.rise:g} m)", f"{ob.height}")
            if span is not None and _overlaps(ob.s - r, ob.s + r, *span):
                fail(f"obstacles[{i}].s", f"outside the featureless span {span[0]:g}..{span[1]:g} m", f"{ob.s:g} m")


def _overlaps(a0: float, a1: float, b0: float, b1: float) -> bool:
    return a0 < b1 and b0 < a1


def load_world(path: str | os.PathLike[str]) -> WorldConfig:
    """Load and validate a world YAML file; a bad file raises one-line :class:`SchemaError`."""
    return load_yaml(WorldConfig, path)


def world_from_mapping(data: Any, *, source: str = "<world>") -> WorldConfig:
    """Build a :class:`WorldConfig` from plain data (e.g. a ``world:`` block of another file)."""
    return from_mapping(WorldConfig, data, source=source)


def default_world_config(**overrides: Any) -> WorldConfig:
    """The built-in default world with a few overrides, validated as a YAML file would be."""
    data = {k: to_mapping(v) for k, v in overrides.items()}
    return from_mapping(WorldConfig, data, source="<default world>")
