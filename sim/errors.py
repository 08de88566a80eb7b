"""Errors of the simulator package; callers map them to CLI messages or HTTP codes."""


class SimError(Exception):
    """Base class of every error raised by :mod:`sim`."""


class ParamsError(SimError, ValueError):
    """A navigation parameter is malformed or outside the Table I bounds."""


class LayoutError(SimError, ValueError):
    """An unknown layout name, or a layout that cannot host the requested agents."""


class TrajectoryFormatError(SimError, ValueError):
    """A trajectory file is not in a format version this code reads."""
