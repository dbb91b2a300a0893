"""The package's own exceptions, one module for all (as rosbags has).

Every error that bad input can raise is one of these, so that nodes and command-line tools can
tell "the input is wrong" (log, count, go on) from a bug (let it surface).
"""


class ChairPerceptionError(Exception):
    """Base class of every error raised by chair_perception on purpose."""


class ConfigError(ChairPerceptionError, ValueError):
    """A parameter is out of its allowed range; the message names it and the range."""


class CloudFormatError(ChairPerceptionError, ValueError):
    """A PointCloud2 (or a cloud array) that cannot be read as described."""


class OdometryError(ChairPerceptionError, ValueError):
    """An odometry sample that cannot be used (NaN, zero quaternion, ...)."""


class ModelError(ChairPerceptionError, ValueError):
    """A model file that is missing, malformed, or made for another feature layout."""


class BagError(ChairPerceptionError):
    """A recording that cannot be read (missing, truncated, corrupt, without needed topics)."""
