"""Driver roles and the description a plugin registers.

A source is an async context manager: loop-bound state (queues, producer task or SDK thread) is
made in ``__aenter__`` and torn down in ``__aexit__``. Roles:

* :class:`FrameSource`: ``frames()`` is an async iterator of :class:`~perception.types.Frame`
  behind a latest-wins slot (a slow consumer sees the newest frame; overwritten ones are counted).
* :class:`EventSource`: ``events()`` is an async iterator of
  :class:`~perception.events.EventPacket` behind a bounded drop-oldest queue.

A driver that provides both is time-synchronised: the events of ``[t_{k-1}, t_k)`` are queued
before frame ``k`` is offered, so a consumer that takes frame ``k`` and then drains the event
queue has every event up to that frame (:func:`observations` does exactly that).

``frames()`` / ``events()`` end when the source ends; they raise
:class:`~flightsvc.drivers.SourceStalledError` when nothing arrives within the source's
``timeout_s``. Cancellation propagates.

Optional capabilities the service uses when a source has them (all built-ins do where it makes
sense; a third-party driver without them still works):

* :class:`DescribedSource` ``camera_model(first)``: the pinhole intrinsics, nominal rate and
  modality (:func:`camera_model_of` falls back to a 60° horizontal field of view).
* :class:`AnnotatedSource` ``annotation(t_us)``: the box annotated on a frame (a dataset's ground
  truth, a simulated scene's target). The service never acts on it; it only carries it into
  recordings, so that a recording stays an evaluable sequence.
* :class:`GimbalFollower` ``set_gimbal(state)``: a simulated camera that renders from the gimbal
  attitude the autopilot reports (the closed loop in simulation).
* ``has_events``: a two-role driver whose events are switched off says ``False``
  (:func:`event_role`).
* :class:`ArrivalTimedSource` ``frame_arrival_ns``: when the frame just taken arrived (the
  service's ``capture`` latency and the frame-to-output latencies start there).
* :class:`CpuAccountedSource` ``cpu_seconds()``: CPU time the source's own work used (a
  simulated camera's rendering), so the service's health can tell it from its own.
"""

from __future__ import annotations

import asyncio
import enum
import math
from collections.abc import AsyncGenerator, AsyncIterator, Callable, Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Protocol, Self, runtime_checkable

import numpy as np

from flightsvc.errors import FlightsvcError
from mav_bridge.geo import GimbalState
from perception.events import EVENT_DTYPE, EventPacket, slice_by_time
from perception.types import BoxPx, Frame, Modality, Observation
from pinhole import Intrinsics

__all__ = [
    "DEFAULT_HFOV_DEG",
    "AnnotatedSource",
    "ArrivalTimedSource",
    "CameraModel",
    "CpuAccountedSource",
    "DescribedSource",
    "Driver",
    "DriverError",
    "DriverNotFoundError",
    "DriverOptionError",
    "DriverUnavailableError",
    "EventSource",
    "FrameSource",
    "GimbalFollower",
    "RestartableSource",
    "Role",
    "Source",
    "SourceStats",
    "camera_model_of",
    "event_role",
    "observations",
]

DEFAULT_HFOV_DEG = 60.0
"""Horizontal field of view assumed for a camera nobody calibrated (opencv, public datasets)."""


class DriverError(FlightsvcError):
    """A driver could not be found, configured or started; ``driver`` names it."""

    def __init__(self, driver: str, message: str) -> None:
        super().__init__(f"driver {driver!r}: {message}")
        self.driver = driver


class DriverNotFoundError(DriverError):
    """No driver of that name is installed; ``known`` lists the names that are."""

    def __init__(self, driver: str, known: tuple[str, ...]) -> None:
        listing = ", ".join(known) if known else "none"
        super().__init__(driver, f"no such driver (installed drivers: {listing})")
        self.known = known


class DriverOptionError(DriverError):
    """An option the driver does not take, or a bad option value; ``option`` names it."""

    def __init__(self, driver: str, option: str, message: str) -> None:
        super().__init__(driver, f"option {option!r}: {message}")
        self.option = option


class DriverUnavailableError(DriverError):
    """The driver's library, device, file or stream is not there (skip hardware tests on it)."""


class Role(enum.Enum):
    FRAMES = "frames"
    EVENTS = "events"


@dataclass(frozen=True, slots=True)
class SourceStats:
    """Counters of one source since it was entered."""

    frames_received: int = 0
    frames_dropped: int = 0
    """Frames overwritten in the latest-wins slot before the consumer took them (or, for a
    simulated camera, not rendered because rendering fell behind real time)."""
    event_packets_received: int = 0
    event_packets_dropped: int = 0
    events_dropped: int = 0
    """Events in the dropped packets (the queue bound is in events)."""
    events_received: int = 0
    """Events in the received packets: those handed on, plus ``events_dropped``, plus those
    still queued (``events_queued``)."""
    events_queued: int = 0
    """Events in the queue now (a gauge: not carried over a restart)."""


@runtime_checkable
class Source(Protocol):
    """What every driver instance has."""

    @property
    def name(self) -> str: ...

    @property
    def stats(self) -> SourceStats: ...

    async def __aenter__(self) -> Self: ...

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None: ...


@runtime_checkable
class FrameSource(Source, Protocol):
    """A frame camera."""

    def frames(self) -> AsyncIterator[Frame]: ...


@runtime_checkable
class EventSource(Source, Protocol):
    """An event camera; ``sensor_size`` is ``(width, height)`` in pixels."""

    @property
    def sensor_size(self) -> tuple[int, int]: ...

    def events(self) -> AsyncIterator[EventPacket]: ...

    def drain_events(self) -> list[EventPacket]:
        """Every packet queued now, oldest first, without waiting (for per-frame assembly)."""
        ...


@dataclass(frozen=True, slots=True)
class CameraModel:
    """The camera behind a frame source: pinhole intrinsics (px, size included), nominal frame
    rate and modality. Geolocation, gimbal control and recordings use it."""

    intrinsics: Intrinsics
    fps: float
    modality: Modality

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be finite and > 0, got {self.fps}")

    @classmethod
    def from_hfov(cls, width_px: int, height_px: int, hfov_deg: float, fps: float,
                  modality: Modality) -> CameraModel:
        """Square pixels, centred principal point, horizontal field of view ``hfov_deg``."""
        return cls(Intrinsics.from_fov(width_px, height_px, math.radians(hfov_deg)),
                   fps, modality)

    @property
    def width_px(self) -> int:
        return self.intrinsics.width

    @property
    def height_px(self) -> int:
        return self.intrinsics.height


@runtime_checkable
class DescribedSource(Protocol):
    def camera_model(self, first: Frame) -> CameraModel:
        """The camera, given the source's first frame (a live camera learns its size only then)."""
        ...


@runtime_checkable
class AnnotatedSource(Protocol):
    def annotation(self, t_us: int) -> BoxPx | None:
        """The target box annotated on the frame at ``t_us`` (``None``: none, or not in view)."""
        ...


@runtime_checkable
class GimbalFollower(Protocol):
    def set_gimbal(self, state: GimbalState | None) -> None:
        """Render the next frames from the reported ``state`` (``None``: the scene's own program)."""
        ...


@runtime_checkable
class ArrivalTimedSource(Protocol):
    @property
    def frame_arrival_ns(self) -> int | None:
        """``time.monotonic_ns()`` at which the frame ``frames()`` yielded last arrived from the
        camera (``None``: none yet)."""
        ...


@runtime_checkable
class RestartableSource(Protocol):
    """A live source that can close its device and open it again inside its ``async with``
    (``restartable`` false for one that cannot be helped by it: a file replay, a simulation)."""

    @property
    def restartable(self) -> bool: ...

    async def restart(self) -> None:
        """Reopen the device; raises while it is still away. Iterators taken before end."""
        ...


@runtime_checkable
class CpuAccountedSource(Protocol):
    def cpu_seconds(self) -> Mapping[str, float]:
        """CPU seconds the source's own work has used since it was entered, by part (e.g.
        ``{"frames": ..., "events": ...}`` for rendering and event simulation); monotonic."""
        ...


def camera_model_of(source: Source, first: Frame, *, fps: float = 30.0) -> CameraModel:
    """``source``'s own :class:`CameraModel`, or one from ``first`` with
    :data:`DEFAULT_HFOV_DEG` and ``fps`` for a source that does not describe itself."""
    if isinstance(source, DescribedSource):
        return source.camera_model(first)
    return CameraModel.from_hfov(first.width, first.height, DEFAULT_HFOV_DEG, fps, first.modality)


def event_role(source: Source) -> EventSource | None:
    """``source`` as an :class:`EventSource` when it delivers events (``has_events`` not false)."""
    if getattr(source, "has_events", True) is False:  # before isinstance: sensor_size would raise
        return None
    return source if isinstance(source, EventSource) else None


@dataclass(frozen=True, slots=True)
class Driver:
    """What an entry point in group ``flightsvc.drivers`` names: a factory and its description.

    ``factory(**options)`` builds a source (not entered). ``options`` documents the option names
    with one line each; the registry rejects any other option before calling the factory.
    """

    name: str
    factory: Callable[..., Source]
    roles: frozenset[Role]
    summary: str
    options: Mapping[str, str] = field(default_factory=dict)


JOIN_INLINE_EVENTS = 100_000
"""Event packets of a frame joined on the event loop below this many events, in a worker thread
above (an event flood: tens of ms of copying that would delay heartbeats and ACKs)."""


def _join(packets: list[EventPacket], t0_us: int, t1_us: int) -> EventPacket:
    """Events of ``packets`` (in time order, possibly with gaps from drops) in ``[t0_us, t1_us)``."""
    first = packets[0]
    if len(packets) == 1 and (first.t0_us, first.t1_us) == (t0_us, max(t0_us, t1_us)):
        return first  # the common case, one packet per frame interval: no copy, no re-check
    parts = [slice_by_time(p, t0_us, t1_us).events for p in packets]
    events = np.concatenate(parts) if len(parts) > 1 else parts[0]
    return EventPacket(events, first.width, first.height, t0_us, max(t0_us, t1_us))


async def observations(frames: FrameSource, events: EventSource | None = None, *,
                       on_frame: Callable[[Frame], None] | None = None,
                       ) -> AsyncGenerator[Observation, None]:
    """Per frame ``k``: the frame and the events of ``[t_{k-1}, t_k)`` from a time-synchronised
    source (see the module docstring); events at or after ``t_k`` wait for the next frame.
    Frame 0 gets everything queued before ``t_0``. ``on_frame(frame)`` is called as each frame
    is taken, before its events are assembled (the service times the two apart)."""
    carry: list[EventPacket] = []
    prev_t: int | None = None
    async for frame in frames.frames():
        if on_frame is not None:
            on_frame(frame)
        ev: EventPacket | None = None
        if events is not None:
            carry.extend(events.drain_events())
            if carry:
                t0 = carry[0].t0_us if prev_t is None else prev_t
                t0 = min(t0, frame.t_us)
                if sum(len(p) for p in carry) < JOIN_INLINE_EVENTS:
                    ev = _join(carry, t0, frame.t_us)
                else:  # copying and checking millions of events would stall the event loop
                    ev = await asyncio.to_thread(_join, carry, t0, frame.t_us)
                carry = [p for p in carry if p.t1_us > frame.t_us]
            else:
                sensor_w, sensor_h = events.sensor_size
                t0 = frame.t_us if prev_t is None else min(prev_t, frame.t_us)
                ev = EventPacket(np.empty(0, dtype=EVENT_DTYPE), sensor_w, sensor_h, t0, frame.t_us)
        prev_t = frame.t_us
        yield Observation(frame.t_us, frame, ev)
