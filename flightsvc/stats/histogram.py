"""Latency histograms: the fixed log-spaced buckets (0.05 ms to 5 s), exact and bucket quantiles,
:class:`LatencyHistogram` and its consistent copy :class:`HistogramSnapshot`."""

from __future__ import annotations

import bisect
import math
import threading
from dataclasses import dataclass
from typing import Final

__all__ = [
    "BUCKET_BOUNDS_MS",
    "DEFAULT_WINDOW",
    "HistogramSnapshot",
    "LatencyHistogram",
    "bucket_quantile",
    "nearest_rank_quantile",
]


def _renard_bounds(lo_ms: float, hi_ms: float) -> tuple[tuple[float, str], ...]:
    """R10 preferred numbers (10 per decade, ratio ≤ 1.28) in ``[lo_ms, hi_ms]``: (ms, le label in s).

    Built from decimal strings so that both the millisecond bound and its label in seconds are
    the floats nearest to round decimals (``0.0315`` ms, not ``0.031499999999999993``).
    """
    mantissas = ("1", "1.25", "1.6", "2", "2.5", "3.15", "4", "5", "6.3", "8")
    out = []
    for exp in range(-3, 5):
        for m in mantissas:
            ms = float(f"{m}e{exp}")
            if lo_ms <= ms <= hi_ms:
                out.append((ms, repr(float(f"{m}e{exp - 3}"))))
    return tuple(out)


_BOUNDS: Final = _renard_bounds(0.05, 5000.0)
BUCKET_BOUNDS_MS: Final[tuple[float, ...]] = tuple(ms for ms, _ in _BOUNDS)
"""Upper bounds (inclusive, Prometheus ``le``) of the finite buckets, ms: 0.05, 0.063, 0.08, …, 5000."""
_LE_LABELS: Final[tuple[str, ...]] = (*(label for _, label in _BOUNDS), "+Inf")

DEFAULT_WINDOW: Final = 1024
"""Observations kept per stage for the exact p50/p99 of the health message."""

# ------------------------------------------------------------------------------------------------
# quantiles (pure)


def nearest_rank_quantile(sorted_values: tuple[float, ...] | list[float], q: float) -> float | None:
    """The ``q`` quantile of ascending ``sorted_values`` by the inverse of the empirical CDF
    (numpy's ``method="inverted_cdf"``): the smallest value with at least ``q`` of the data at or
    below it. ``None`` for no values."""
    _check_q(q)
    n = len(sorted_values)
    if n == 0:
        return None
    k = min(max(math.ceil(n * q - 1), 0), n - 1)
    return sorted_values[k]


def bucket_quantile(bucket_counts: tuple[int, ...] | list[int], q: float) -> float | None:
    """The ``q`` quantile estimated from per-bucket (not cumulative) counts over
    :data:`BUCKET_BOUNDS_MS` plus a last ``+Inf`` bucket, in ms; ``None`` for no observations.

    Like Prometheus' ``histogram_quantile``: linear interpolation inside the bucket that holds the
    rank ``q * count`` (the first bucket's lower edge is 0); a rank in the ``+Inf`` bucket gives the
    highest finite bound (5000 ms). The estimate lies in the same bucket as the true quantile.
    """
    _check_q(q)
    if len(bucket_counts) != len(_LE_LABELS):
        raise ValueError(f"expected {len(_LE_LABELS)} bucket counts, got {len(bucket_counts)}")
    total = sum(bucket_counts)
    if total == 0:
        return None
    rank = q * total
    below = 0
    for i, in_bucket in enumerate(bucket_counts):
        if in_bucket and below + in_bucket >= rank:
            if i == len(BUCKET_BOUNDS_MS):
                return BUCKET_BOUNDS_MS[-1]
            lower = BUCKET_BOUNDS_MS[i - 1] if i else 0.0
            upper = BUCKET_BOUNDS_MS[i]
            return lower + (upper - lower) * max(rank - below, 0.0) / in_bucket
        below += in_bucket
    raise AssertionError("unreachable: the last non-empty bucket reaches every rank")


def _check_q(q: float) -> None:
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"quantile must be in [0, 1], got {q!r}")


# ------------------------------------------------------------------------------------------------
# histogram


@dataclass(frozen=True, slots=True)
class HistogramSnapshot:
    """A consistent copy of one :class:`LatencyHistogram`."""

    bucket_counts: tuple[int, ...]
    """Per bucket, not cumulative: ``len(BUCKET_BOUNDS_MS) + 1`` entries, the last is ``+Inf``."""
    count: int
    """Valid observations since start (``== sum(bucket_counts)``)."""
    sum_ms: float
    invalid: int
    """Observations refused: NaN, negative or infinite."""
    recent_ms: tuple[float, ...]
    """The last (up to) ``window`` valid observations, ascending."""

    def cumulative(self) -> tuple[int, ...]:
        """Cumulative counts per ``le`` bound, the last (``+Inf``) equal to :attr:`count`."""
        out, running = [], 0
        for c in self.bucket_counts:
            running += c
            out.append(running)
        return tuple(out)

    def quantile(self, q: float) -> float | None:
        """Estimate over all observations since start, from the buckets (see :func:`bucket_quantile`)."""
        return bucket_quantile(self.bucket_counts, q)

    def recent_quantile(self, q: float) -> float | None:
        """Exact over the recent window (see :func:`nearest_rank_quantile`)."""
        return nearest_rank_quantile(self.recent_ms, q)

    def since(self, earlier: HistogramSnapshot) -> HistogramSnapshot:
        """The observations made after ``earlier`` (a snapshot of the same histogram): per-bucket
        differences, so :meth:`quantile` estimates a time window (``recent_ms`` is left empty)."""
        if len(earlier.bucket_counts) != len(self.bucket_counts) or earlier.count > self.count:
            raise ValueError("not an earlier snapshot of the same histogram")
        counts = tuple(a - b for a, b in zip(self.bucket_counts, earlier.bucket_counts, strict=True))
        if min(counts) < 0:
            raise ValueError("not an earlier snapshot of the same histogram")
        return HistogramSnapshot(counts, self.count - earlier.count, self.sum_ms - earlier.sum_ms,
                                 self.invalid - earlier.invalid, ())


class LatencyHistogram:
    """Latencies in milliseconds: cumulative-style buckets over :data:`BUCKET_BOUNDS_MS`, count,
    sum, a count of invalid observations and a ring of the last ``window`` valid values.

    :meth:`observe` is constant time (a bisection of the fixed 51-entry bound table and a ring
    write under an uncontended lock) and never raises: NaN, negative and infinite values (and
    non-numbers) are counted in ``invalid`` and otherwise ignored. Values above 5 s land in ``+Inf``.
    Safe for any number of writer and reader threads.
    """

    __slots__ = ("_count", "_counts", "_invalid", "_lock", "_ring", "_ring_next", "_sum_ms")

    def __init__(self, window: int = DEFAULT_WINDOW) -> None:
        if window < 1:
            raise ValueError(f"window must be at least 1, got {window}")
        self._lock = threading.Lock()
        self._counts = [0] * len(_LE_LABELS)
        self._count = 0
        self._sum_ms = 0.0
        self._invalid = 0
        self._ring = [0.0] * window
        self._ring_next = 0  # valid observations written to the ring so far (index = n % window)

    def observe(self, ms: float) -> None:
        """Record one latency in milliseconds (anything that is not a finite ``float() >= 0`` is
        counted as invalid)."""
        try:
            ms = float(ms)
        except (TypeError, ValueError):
            ms = math.nan
        if not 0.0 <= ms < math.inf:  # NaN fails every comparison
            with self._lock:
                self._invalid += 1
            return
        i = bisect.bisect_left(BUCKET_BOUNDS_MS, ms)  # first bound >= ms: Prometheus "le"
        with self._lock:
            self._counts[i] += 1
            self._count += 1
            self._sum_ms += ms
            self._ring[self._ring_next % len(self._ring)] = ms
            self._ring_next += 1

    def snapshot(self) -> HistogramSnapshot:
        with self._lock:
            counts = tuple(self._counts)
            count, sum_ms, invalid = self._count, self._sum_ms, self._invalid
            recent = self._ring[: self._ring_next] if self._ring_next < len(self._ring) else list(self._ring)
        recent.sort()
        return HistogramSnapshot(counts, count, sum_ms, invalid, tuple(recent))

    @property
    def count(self) -> int:
        with self._lock:
            return self._count

    @property
    def invalid(self) -> int:
        with self._lock:
            return self._invalid

    def quantile(self, q: float) -> float | None:
        """Bucket estimate over all observations (ms), ``None`` when empty."""
        with self._lock:
            counts = tuple(self._counts)
        return bucket_quantile(counts, q)

    def recent_quantile(self, q: float) -> float | None:
        """Exact over the last ``window`` observations (ms), ``None`` when empty."""
        return self.snapshot().recent_quantile(q)
