"""Fakes shared by the service stage tests (helpers, not tests): an executor that runs jobs
inline, a fake MAVLink link that keeps what was sent, messages as the codec decodes them off the
wire, and an actuator on the fake link that has seen an ArduPilot quadrotor's heartbeat.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from concurrent.futures import Executor, Future
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from flightsvc.drivers import CameraModel, SourceStalledError, SourceStats
from flightsvc.service import ComponentConfig
from flightsvc.service.act import Actuator, Outbox
from mav_bridge import Codec
from mav_bridge.messages import MavMessage
from perception.types import Frame, Modality

W, H = 160, 120
"""The fake camera's image size."""


class InlineExecutor(Executor):
    """Runs each job at once in the caller's thread (no worker thread in these tests)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        fut: Future[Any] = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except Exception as exc:  # a future carries the failure
            fut.set_exception(exc)
        return fut


class FakeLink:
    """Keeps every message sent, with its source ids."""

    def __init__(self) -> None:
        self.sent: list[tuple[MavMessage, tuple[int, int] | None]] = []

    def send(self, msg: MavMessage, *, source: tuple[int, int] | None = None) -> bool:
        self.sent.append((msg, source))
        return True

    def types(self) -> list[str]:
        return [m.get_type() for m, _ in self.sent]


def received(*msgs: Any, src: tuple[int, int] = (1, 1)) -> list[MavMessage]:
    """pymavlink messages as the codec decodes them off the wire (from ``src``)."""
    mav = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    codec = Codec(1, 100)
    return [m for msg in msgs for m in codec.feed(bytes(msg.pack(mav)))]


def fake_actuator(clock_us: Callable[[], int],
                  observe: Callable[[str, float], None] = lambda _stage, _ms: None,
                  **cfg: Any) -> tuple[Actuator, FakeLink]:
    """An actuator on a fake link (clock ``clock_us``, stage timings to ``observe``) that has seen
    an ArduPilot quadrotor's heartbeat from (1, 1)."""
    out = Outbox(observe, clock_ns=lambda: clock_us() * 1000)
    link = FakeLink()
    out.link = link
    model = CameraModel.from_hfov(W, H, 60.0, 20.0, Modality.GRAY)
    act = Actuator(ComponentConfig(system_id=1, **cfg), model, out)
    for msg in received(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)):  # quadrotor, ArduPilot
        act.on_message(msg, clock_us(), clock_us(), live=True)
    return act, link


class FakeSource:
    """A frame source that yields ``frames`` (then stalls, with ``stall``)."""

    name = "fake"

    def __init__(self, frames: list[Frame], arrival_ns: int | None, stall: bool = False) -> None:
        self._frames, self.frame_arrival_ns, self._stall = frames, arrival_ns, stall
        self.stats = SourceStats()

    async def __aenter__(self) -> FakeSource:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    async def frames(self) -> AsyncIterator[Frame]:
        for f in self._frames:
            yield f
        if self._stall:
            raise SourceStalledError("frames", 2.0)
