"""RGB-D processing and reconstruction.

Imports nothing else of tunnelbot: it takes plain data (depth and color arrays,
intrinsics, timestamped poses with covariance), so any recording or dataset reader can
feed it.
"""

from .errors import InputDataError, ReconError

__all__ = ["InputDataError", "ReconError"]
