"""The simulated twins' exception family."""


class SimError(Exception):
    """Base of every error the simulators raise (bad world, fault file, port set-up)."""
