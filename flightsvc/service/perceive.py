"""perceive: operator commands take effect on a frame, the tracker runs in one worker thread.

:class:`Perceiver` owns the tracker. A track command waits (``pending``) for the next frame,
which initialises a fresh tracker on the commanded box; every later frame updates it. The work
runs in a single worker thread (the ``executor``), so nothing on the event loop waits for it;
its CPU time is counted. At start :meth:`Perceiver.warm_up` builds a tracker and runs it on the
first frame (weights, JIT, FFT plans), and a fresh tracker is always kept ready, so the frame
after a command costs what the others cost.

The pipeline inside the worker: the tracker update; exposure repair of the search region (seed A)
is part of the tracker when its spec asks for it (``enhance.method``: the registry wraps it in a
:class:`~perception.enhance.EnhancedTracker`), and :attr:`Perceiver.seen` is then the frame as the
tracker saw it, with the repaired region (the overlay video shows it). The long-term layer
(re-detection, seed C) belongs inside the tracker behind the same
:class:`~perception.tracking.Tracker` contract: it reports ``LOST`` (no box; a box it sends with
it is dropped here) while the target is gone and ``REDETECTED`` on the frame it finds it again.
The last TRACKING or REDETECTED box is the
*reliable* box a failed tracker restarts from; a LOST result forgets it, so a tracker that fails
while the target is lost is given up (:attr:`Perceiver.gave_up`) rather than restarted on a box
from before the loss.
"""

from __future__ import annotations

import asyncio
import logging
import sys
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TypeVar

from flightsvc.recording import CommandKind, RecordedCommand
from flightsvc.stats import ServiceStats
from perception.tracking import Tracker
from perception.types import BoxPx, Observation, TrackResult, TrackState

__all__ = ["Perceiver", "Seen"]

log = logging.getLogger(__name__)

T = TypeVar("T")

_RELIABLE = frozenset({TrackState.TRACKING, TrackState.REDETECTED})
"""States whose box a failed tracker may restart from (the long-term layer verified a REDETECTED box)."""


@dataclass(frozen=True, slots=True, eq=False)
class Seen:
    """The frame a tracker that repairs its input saw on the last update, and the repaired region
    ``(x, y, w, h)`` pixels (``None``: nothing repaired on that frame)."""

    obs: Observation
    region: tuple[int, int, int, int] | None


class Perceiver:
    """The tracker of one service: commands in, one :class:`TrackResult` per frame out."""

    def __init__(self, tracker: str, factory: Callable[[str], Tracker], stats: ServiceStats, *,
                 threads: int | None = 1, executor: Executor | None = None) -> None:
        """``executor``: where tracker work runs (default: one ``perception`` thread, made by
        :meth:`start`); ``threads``: the tracker's numerical library's intra-op threads."""
        self.tracker_name = tracker
        self._factory = factory
        self._stats = stats
        self._threads = threads
        self._executor = executor
        self._own_executor = executor is None
        self.seen: Seen | None = None
        """What the tracker saw on the last update when it repairs its input (else ``None``)."""
        self.tracker: Tracker | None = None
        self.pending: tuple[CommandKind, BoxPx | None] | None = None
        """The last operator command since the previous frame; applied (and recorded) on the next."""
        self.generation = 0
        """Bumped by every command, so a tracker started before a stop is not installed after it."""
        self.point_mode = False
        self.last: TrackResult | None = None
        self._spare: Future[Tracker] | None = None
        self._reliable_box: BoxPx | None = None
        """The last box the tracker reported as TRACKING or REDETECTED since it last reported
        LOST (what a restart starts from; ``None``: nothing to restart from)."""
        self._restart_box: BoxPx | None = None
        self.failures = 0
        """Tracker updates (and restarts) that raised."""
        self.gave_up = False
        """The tracker failed with nothing to restart from and was dropped (until the next command)."""
        self._failure_kinds: set[str] = set()
        self.cpu_s = 0.0
        """CPU seconds the worker spent on perception."""

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        if self._executor is None:
            self._executor = ThreadPoolExecutor(1, thread_name_prefix="perception")

    def close(self) -> None:
        if self._own_executor and self._executor is not None:  # a caller's executor is the caller's
            self._executor.shutdown(wait=False, cancel_futures=True)

    def preload(self) -> None:
        """In the worker, at once: build a tracker (imports its libraries, loads its weights; a
        second or more the first time), before the first frame is in."""
        self._spare = self._submit(self._build)

    def warm_up(self, first: Observation) -> None:
        """In the worker: run the preloaded tracker on ``first`` (a box at the image centre) so
        that FFT plans and lazy initialisations are done; it is then the spare the first command
        starts (``initialize`` restarts a tracker from scratch)."""
        preloaded, self._spare = self._spare, None
        self._spare = self._submit(self._warm, first, preloaded)

    @property
    def ready(self) -> bool:
        """The tracker is built and warmed up: a command now starts without waiting for either."""
        return (self._spare is not None and self._spare.done()) or self.tracker is not None

    # ------------------------------------------------------------------ commands

    def command(self, box: BoxPx | None, *, point: bool = False) -> None:
        """Track ``box`` from the next frame on (``None``: stop tracking now)."""
        self.generation += 1
        self._restart_box = None
        self.gave_up = False
        if box is None:
            self.tracker = None
            self.last = None
            self._reliable_box = None
            self.pending = (CommandKind.STOP, None)
        else:
            self.pending = (CommandKind.POINT if point else CommandKind.RECTANGLE, box)
            self.point_mode = point

    def take_command(self, t_us: int) -> RecordedCommand | None:
        pending, self.pending = self.pending, None
        return RecordedCommand(t_us, *pending) if pending is not None else None

    # ------------------------------------------------------------------ frames

    async def process(self, obs: Observation) -> tuple[TrackResult | None, RecordedCommand | None]:
        """The frame's tracker output (``None``: not tracking) and the command applied on it."""
        command = self.take_command(obs.t_us)
        self.seen = None
        result: TrackResult | None = None
        if command is not None and command.box is not None:
            generation = self.generation
            tracker = await self._run(self._start, obs, command.box)
            if self.generation == generation:  # no stop/new target while it was starting
                self.tracker = tracker
            self._reliable_box = command.box
            result = TrackResult(obs.t_us, command.box, 1.0, TrackState.TRACKING)
        elif self.tracker is not None and self._restart_box is not None:
            result = await self._restart(obs, self._restart_box)
        elif self.tracker is not None:
            try:
                result = await self._run(self._update, self.tracker, obs)
            except Exception as exc:  # the tracker failed on this frame: coast, restart on the next
                result = self._failed(obs, exc)
        result = self._note(result)
        self.last = result
        return result, command

    def _note(self, result: TrackResult | None) -> TrackResult | None:
        """Keep the reliable box up to date with ``result``; a LOST result loses its box (if the
        tracker sent one) and the reliable box with it (the target is gone: that box is stale)."""
        if result is None:
            return None
        if result.state is TrackState.LOST:
            self._reliable_box = None
            return result if result.box is None else TrackResult(result.t_us, None, result.score,
                                                                 TrackState.LOST)
        if result.state in _RELIABLE and result.box is not None:
            self._reliable_box = result.box
        return result

    def _failed(self, obs: Observation, exc: Exception) -> TrackResult:
        """A tracker update raised: counted and logged; the tracker is started afresh on the next
        frame from the last box it tracked for sure (COASTING on it meanwhile), or, when the target
        was lost since then, given up (LOST, :attr:`gave_up`): a box from before the loss is stale."""
        self.failures += 1
        self._restart_box = self._reliable_box
        self._log_failure(obs, exc, "restarting it on its last reliable box" if self._restart_box
                          is not None else "the target was lost: nothing to restart from, given up")
        if self._restart_box is None:
            self.tracker = None
            self.gave_up = True
            return TrackResult(obs.t_us, None, 0.0, TrackState.LOST)
        return TrackResult(obs.t_us, self._restart_box, 0.0, TrackState.COASTING)

    def _log_failure(self, obs: Observation, exc: Exception, action: str) -> None:
        """The traceback once per kind of failure, then a debug line each."""
        kind = f"{type(exc).__name__}: {exc}"[:200]
        if kind not in self._failure_kinds:
            self._failure_kinds.add(kind)
            log.error("tracker %r failed on the frame at %d us; %s", self.tracker_name, obs.t_us,
                      action, exc_info=exc)
        else:
            log.debug("tracker %r failed again (%s), %d failures", self.tracker_name, kind, self.failures)

    async def _restart(self, obs: Observation, box: BoxPx) -> TrackResult:
        self._restart_box = None
        generation = self.generation
        try:
            tracker = await self._run(self._start, obs, box)
        except Exception:  # the restart failed too: give the target up
            self.failures += 1
            log.exception("restarting tracker %r failed; target lost", self.tracker_name)
            self.tracker = None
            self.gave_up = self.generation == generation  # a command since then starts afresh
            return TrackResult(obs.t_us, None, 0.0, TrackState.LOST)
        if self.generation == generation:
            self.tracker = tracker
        return TrackResult(obs.t_us, box, 0.5, TrackState.COASTING)

    # ------------------------------------------------------------------ in the worker

    def _build(self) -> Tracker:
        tracker = self._factory(self.tracker_name)
        torch = sys.modules.get("torch")
        if torch is not None and self._threads is not None:
            torch.set_num_threads(self._threads)
        return tracker

    def _warm(self, obs: Observation, preloaded: Future[Tracker] | None = None) -> Tracker:
        ok = preloaded is not None and preloaded.done() and preloaded.exception() is None
        tracker = preloaded.result() if preloaded is not None and ok else self._build()
        if obs.frame is not None:
            h, w = obs.frame.image.shape[:2]
            box = BoxPx(w * 7 / 16, h * 7 / 16, w / 8, h / 8)
            try:
                tracker.initialize(obs, box)
                for _ in range(2):
                    tracker.update(obs)
            except Exception:  # the first command reports it; its own initialize starts afresh
                log.warning("warming the tracker %r up failed", self.tracker_name, exc_info=True)
        return tracker

    def _start(self, obs: Observation, box: BoxPx) -> Tracker:
        spare, self._spare = self._spare, None
        # the worker is FIFO: a spare queued before this job is built by now
        ready = spare is not None and spare.done() and spare.exception() is None
        tracker = spare.result() if spare is not None and ready else self._build()
        tracker.initialize(obs, box)
        self._spare = self._submit(self._build)  # queued behind this frame: ready for the next command
        return tracker

    def _update(self, tracker: Tracker, obs: Observation) -> TrackResult:
        with self._stats.timed("track"):
            result = tracker.update(obs)
        # duck-typed (PhaseTimed, EnhancedTracker): a runtime Protocol check on every frame costs
        # more than this
        phases: Mapping[str, float] | None = getattr(tracker, "last_phase_ms", None)
        if phases is not None and "voxelise" in phases:
            self._stats.observe("voxelise", phases["voxelise"])
        if phases is not None and "enhance" in phases:
            self._stats.observe("enhance", phases["enhance"])
        seen: Observation | None = getattr(tracker, "last_input", None)
        region: tuple[int, int, int, int] | None = getattr(tracker, "last_region", None)
        self.seen = None if seen is None else Seen(seen, region)
        return result

    def _timed(self, fn: Callable[..., T], *args: object) -> T:
        cpu0 = time.thread_time()
        try:
            return fn(*args)
        finally:
            self.cpu_s += time.thread_time() - cpu0

    def _submit(self, fn: Callable[..., T], *args: object) -> Future[T]:
        if self._executor is None:
            raise RuntimeError("Perceiver.start() first")
        return self._executor.submit(self._timed, fn, *args)

    async def _run(self, fn: Callable[..., T], *args: object) -> T:
        if self._executor is None:
            raise RuntimeError("Perceiver.start() first")
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, self._timed, fn, *args)
