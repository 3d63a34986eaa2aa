"""The reconstruction's exception family."""


class ReconError(Exception):
    """Base of every error the reconstruction raises: bad input data, failed registration."""


class InputDataError(ReconError):
    """Input frames, poses or intrinsics are missing, empty or inconsistent."""
