"""The hacoll_ros exception hierarchy: every error the core raises derives from HacollError."""


class HacollError(Exception):
    """Root of every error raised by hacoll_ros."""


class ConfigError(HacollError, ValueError):
    """An option, parameter or configuration file holds an invalid value."""


class GridError(HacollError, ValueError):
    """Voxel grids that do not match, or an array of the wrong shape for a grid."""


class SkeletonError(HacollError, ValueError):
    """A skeleton frame cannot be used (NaN, missing joints, impossible bone lengths)."""


class PlanningError(HacollError):
    """A motion cannot be planned (no IK solution, start or goal in collision, no map)."""


class BagError(HacollError):
    """A bag cannot be read or written."""
