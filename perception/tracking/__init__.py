"""Single-target trackers behind one two-method contract (see :class:`Tracker`)."""

from perception.tracking.base import PhaseTimed, Tracker

__all__ = ["PhaseTimed", "Tracker"]
