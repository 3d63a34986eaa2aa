"""The reconstruction's suggestions (``recon.suggestions``) worded with this robot's config keys."""

from __future__ import annotations

from ..recon.suggestions import Suggestion

__all__ = ["word"]


def word(s: Suggestion, *, steering_efficiency: float | None = None) -> str:
    """What to change in the robot's config, in one sentence."""
    if s.quantity == "tilt_sensor_bias":
        pitch, roll = s.value
        return (
            f"the tilt sensor reads pitch {pitch:+.4f}, roll {roll:+.4f} rad high ({s.evidence}): add"
            f" [{roll:+.4f}, {pitch:+.4f}, 0] to sensors.tilt.mount.rpy (roll, pitch, yaw) in the robot's config"
            " (a mount with yaw 0; a yawed one takes Ry(pitch) Rx(roll) in front of its rotation), and its live"
            " odometry no longer carries it"
        )
    if s.quantity == "pivot_turn_ratio":
        (k,) = s.value
        how = f"multiply geometry.steering_efficiency by {k:.4f}"
        if steering_efficiency is not None:
            new = steering_efficiency * k
            if new > 1.0:  # no track turns faster than a no-slip one: the gauge is what is off
                how = f"set geometry.steering_efficiency to 1 and divide geometry.track_gauge by {new:.4f}"
            else:
                how += f" ({steering_efficiency:.4f} → {new:.4f})"
        return (
            f"the pivots turned {k:.4f} × what the odometry counted ({s.evidence}): {how} in the robot's config"
            " for its live odometry to count pivots at this rate right (curves, at other rates, slip differently)"
        )
    return f"{s.quantity}: {s.value} {s.unit} ({s.evidence})"
