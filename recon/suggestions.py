"""What the data suggests changing in the robot: a quantity and its value, not a config key.

recon knows nothing of the robot's configuration file (it takes plain data); the robot room
words a suggestion with its own keys (``robot/hints.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Suggestion"]


@dataclass(frozen=True, kw_only=True)
class Suggestion:
    """``quantity`` measured as ``value`` (its unit in ``unit``), with the evidence in words.

    Quantities: ``tilt_sensor_bias`` (value: (pitch, roll) rad the tilt sensor reads high) and
    ``pivot_turn_ratio`` (value: true turn per odometry turn of the pivots on the spot).
    """

    quantity: str
    value: tuple[float, ...]
    unit: str
    evidence: str
