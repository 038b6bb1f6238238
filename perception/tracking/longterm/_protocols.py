"""The capabilities the long-term layer looks for on its local tracker (structural protocols,
checked with ``isinstance``): a movable search, a vetoable model update, a reported PSR."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from perception.types import BoxPx

__all__ = ["GatedLearning", "ReportsConfidence", "Repositionable"]


@runtime_checkable
class Repositionable(Protocol):
    """A local tracker that accepts a search prior before its next ``update``: move the search
    centre (and size) to ``box`` without touching the learnt model (seed C's CME "resets the
    search region of the local tracker")."""

    def reposition(self, box: BoxPx) -> None:
        """Search around ``box`` (pixels) on the next ``update``."""


@runtime_checkable
class GatedLearning(Protocol):
    """A local tracker whose model update can be vetoed: with ``defer_learning`` set, ``update``
    keeps its model update pending, and ``settle(learn)`` applies it (``True``) or drops it; a
    pending update not settled is applied by the next ``update``."""

    defer_learning: bool

    def settle(self, learn: bool) -> None:
        """Apply or drop the last update's pending model update."""


class _HasPsr(Protocol):
    @property
    def psr(self) -> float: ...


@runtime_checkable
class ReportsConfidence(Protocol):
    """A local tracker that exposes its last step's PSR (``FusionTracker.confidence``)."""

    @property
    def confidence(self) -> _HasPsr: ...
