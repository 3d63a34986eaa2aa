"""The robot room's exception family."""

from ..typed_yaml import SchemaError


class RobotError(Exception):
    """Base of every error the robot layer raises (odometry, safety, control, capture)."""


class ConfigError(SchemaError):
    """The robot configuration file is wrong; the message names file, key and expectation."""


class SafetyStopError(RobotError):
    """A motion was refused or ended by the safety supervisor; the message says why."""


class CaptureError(RobotError):
    """Capture could not go on (no frames, robot lost); the recording so far is closed cleanly."""


class DemoError(RobotError):
    """The demo could not run (twins did not start, output directory unusable, ...)."""
