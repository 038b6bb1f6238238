"""publish (health and metrics): what the service reports about itself, from the parts that count.

:class:`Vitals` is the read-only view of the parts: the source's, codec's, recorder's and MQTT
publisher's counters, the link's last autopilot heartbeat and the tracker's last result.
:func:`collect_stats` mirrors them into :class:`~flightsvc.stats.ServiceStats` (before each
health snapshot and scrape); :func:`health` is the health message (schema in docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from flightsvc.drivers import CpuAccountedSource, FrameSource, SourceStats
from flightsvc.service.records import FrameRecord
from flightsvc.stats import ServiceStats
from mav_bridge import Codec, GimbalController
from perception.types import BoxNorm, TrackResult, TrackState

if TYPE_CHECKING:
    from flightsvc.mqtt import MqttPublisher
    from flightsvc.service.recorder import RecorderThread
    from flightsvc.service.video import VideoThread
    from mav_bridge.transport import MavlinkTransport

__all__ = ["HEARTBEAT_FRESH_S", "DropWatch", "Vitals", "collect_stats", "health", "mqtt_commands"]

log = logging.getLogger("flightsvc.service")

HEARTBEAT_FRESH_S = 3.0
"""The MAVLink link counts as up while the autopilot's last heartbeat is at most this old."""


@dataclass(slots=True)
class Vitals:
    """What health and metrics read, as of now."""

    source: FrameSource
    codec: Codec
    frame_errors: int
    last: TrackResult | None
    perception_cpu_s: float
    recorder: RecorderThread | None = None
    mqtt: MqttPublisher | None = None
    """The publisher (its counters stay readable after it closed)."""
    mqtt_configured: bool = False
    mqtt_connected: bool = False
    link_configured: bool = False
    autopilot_hb_ns: int | None = None
    gimbal: GimbalController | None = None
    autopilot_seen: bool = False
    tracker_errors: int = 0
    video: VideoThread | None = None
    """The served stream's encoder thread (``[video] mode = "serve"``)."""
    link: MavlinkTransport | None = None
    """The MAVLink transport, once open (its reconnections and link-down drops)."""
    source_down: str | None = None
    """Why the frame source is away while it is being restarted."""
    source_restarts: int = 0

    @property
    def tracker_state(self) -> TrackState:
        return self.last.state if self.last is not None else TrackState.IDLE


def collect_stats(st: ServiceStats, v: Vitals, *, now_ns: int | None = None) -> None:
    """Mirror what other objects count into ``st``."""
    src = v.source.stats
    st.set_counter("frames_received", src.frames_received)
    st.set_counter("frames_dropped", src.frames_dropped)
    st.set_counter("event_packets", src.event_packets_received)
    st.set_counter("event_packets_dropped", src.event_packets_dropped)
    st.set_counter("events_dropped", src.events_dropped)
    st.set_counter("events_received", src.events_received)
    st.set_queue_depth("events", src.events_queued)
    st.set_counter("frame_errors", v.frame_errors)
    st.set_counter("tracker_errors", v.tracker_errors)
    codec = v.codec.stats
    st.set_counter("mavlink_decoded", codec.decoded)
    st.set_counter("mavlink_bad_crc", codec.bad_crc)
    st.set_counter("mavlink_garbage_bytes", codec.garbage_bytes)
    st.set_counter("mavlink_unsigned_refused", codec.unsigned_refused)
    if v.link is not None:
        st.set_counter("mavlink_reconnects", v.link.stats.reconnects)
        st.set_counter("mavlink_link_down_dropped", v.link.stats.tx_dropped_link_down)
    if v.recorder is not None:
        st.set_counter("recorder_dropped", v.recorder.dropped)
        st.set_queue_depth("recorder", v.recorder.depth)
    if v.mqtt is not None:
        mq = v.mqtt.stats
        st.set_counter("mqtt_published", mq.published)
        st.set_counter("mqtt_dropped", mq.dropped)
        st.set_counter("mqtt_reconnects", max(mq.connects - 1, 0))
        st.set_queue_depth("mqtt", v.mqtt.queued)
    if v.mqtt_configured:
        st.set_link("mqtt", v.mqtt_connected)
    if v.link_configured:
        now = time.monotonic_ns() if now_ns is None else now_ns
        hb = v.autopilot_hb_ns
        st.set_link("mavlink", hb is not None and now - hb <= HEARTBEAT_FRESH_S * 1e9)
    st.set_tracker_state(v.tracker_state)
    st.set_runtime_objects("python_threads", threading.active_count())
    with contextlib.suppress(RuntimeError):  # collected off the loop (a test): no task count
        st.set_runtime_objects("asyncio_tasks", len(asyncio.all_tasks()))
    st.set_cpu_seconds("process", time.process_time())
    st.set_cpu_seconds("perception", v.perception_cpu_s)
    if v.video is not None:
        st.set_counter("video_encoded", v.video.encoded)
        st.set_counter("video_dropped", v.video.dropped)
        st.set_counter("video_errors", v.video.errors)
        st.set_cpu_seconds("video", v.video.cpu_s)
    if isinstance(v.source, CpuAccountedSource):
        for part, seconds in v.source.cpu_seconds().items():
            st.set_cpu_seconds(f"source_{part}", seconds)


def health(st: ServiceStats, v: Vitals, records: Sequence[FrameRecord], frames: int) -> dict[str, object]:
    """The health message: tracker state, frame timing, source/link/recorder drop counters, and
    :meth:`ServiceStats.snapshot` (``latency_ms``, ``counters``, ``links``, ``tracker_state``,
    ``queues``, ``cpu_s``). ``records``: the latest frames; ``frames``: how many were kept."""
    src = v.source.stats
    codec = v.codec.stats
    return {
        "state": v.tracker_state.value,
        "frames": frames,
        "process_ms_p50": float(np.median([r.process_ms for r in records])) if records else None,
        "frame_errors": v.frame_errors,
        "source": {"name": v.source.name, "frames_received": src.frames_received,
                   "frames_dropped": src.frames_dropped,
                   "event_packets_dropped": src.event_packets_dropped,
                   "events_dropped": src.events_dropped, "down": v.source_down,
                   "restarts": v.source_restarts},
        "mavlink": {"decoded": codec.decoded, "bad_crc": codec.bad_crc,
                    "garbage_bytes": codec.garbage_bytes, "unsigned_refused": codec.unsigned_refused,
                    "autopilot_seen": v.autopilot_seen,
                    "link_up": v.link.link_up if v.link is not None else None,
                    "reconnects": v.link.stats.reconnects if v.link is not None else 0},
        "gimbal": ({"state": v.gimbal.state.name, "setpoints": v.gimbal.stats.setpoints_sent}
                   if v.gimbal is not None else None),
        "recorder_dropped": v.recorder.dropped if v.recorder is not None else 0,
        "recorder_error": v.recorder.error if v.recorder is not None else None,
        **st.snapshot(),
    }


class DropWatch:
    """Logs what was dropped since the last check: events and recorder items as warnings (data
    lost), frames at debug level (a tracker slower than the camera is normal)."""

    def __init__(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self._last = (0, 0, 0)

    def check(self, source: SourceStats, recorder_dropped: int) -> None:
        now = (source.frames_dropped, source.events_dropped, recorder_dropped)
        last, self._last = self._last, now
        if now[1] > last[1] or now[2] > last[2]:
            log.warning("dropped in the last %.0f s: %d events (event queue full), %d recorder "
                        "items (disk too slow)", self.interval_s, now[1] - last[1], now[2] - last[2])
        if now[0] > last[0]:
            log.debug("%d frames dropped (tracker slower than the camera)", now[0] - last[0])


async def mqtt_commands(pub: MqttPublisher) -> AsyncIterator[BoxNorm | None]:
    """The MQTT command topic as track boxes (normalised) and stops (``None``)."""
    from flightsvc.mqtt import StopCommand, TrackCommand

    async for cmd in pub.commands():
        if isinstance(cmd, TrackCommand):
            yield cmd.box_norm
        elif isinstance(cmd, StopCommand):
            log.info("stop tracking (MQTT)")
            yield None


class ErrorTally:
    """Failures at a per-item boundary (one bad frame must not stop the service): counted, the
    traceback logged once per kind of error, repeats at DEBUG (the count is in health)."""

    def __init__(self, logger: logging.Logger) -> None:
        self.count = 0
        self._log = logger
        self._kinds: set[str] = set()

    def record(self, exc: Exception, what: str) -> None:
        """One failure of ``what`` (e.g. ``"processing the frame at 5000 us"``)."""
        self.count += 1
        kind = f"{type(exc).__name__}: {exc}"[:200]
        if kind not in self._kinds:
            self._kinds.add(kind)
            self._log.error("%s failed", what, exc_info=exc)
        else:
            self._log.debug("%s failed again: %s", what, kind)
