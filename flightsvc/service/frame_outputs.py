"""publish and record: where a processed frame goes after the MAVLink outputs, kept out of
:class:`~flightsvc.service.service.FlightService`.

:class:`FrameOutputs` hands each frame's result to the screens (:class:`VideoOutputs`), keeps its
:class:`FrameRecord` in the history (:attr:`FlightService.records`), publishes it over MQTT (the
publisher, the commands it receives and its counters after the run are here too), writes it to
the recording (:class:`~flightsvc.service.recorder.RecorderThread`, opened on the first frame) and
gives it to the frame sink.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from flightsvc.drivers import AnnotatedSource, CameraModel, EventSource
from flightsvc.recording import RecordedCommand
from flightsvc.service.act import Actuator
from flightsvc.service.perceive import Seen
from flightsvc.service.publish import mqtt_commands
from flightsvc.service.recorder import FrameItem, RecorderThread, open_recorder
from flightsvc.service.records import FrameRecord, FrameSink
from flightsvc.service.video_outputs import VideoOutputs
from flightsvc.stats import ServiceStats
from mav_bridge import GeoFix
from mav_bridge.geo import quat_to_euler_zyx
from perception.types import BoxNorm, Observation, TrackResult, TrackState

if TYPE_CHECKING:
    from flightsvc.mqtt import MqttConfig, MqttPublisher

__all__ = ["FrameOutputs", "frame_record"]


def frame_record(obs: Observation, result: TrackResult | None, act: Actuator, now: int, t0: int,
                 fix: GeoFix | None, enhanced: tuple[int, int, int, int] | None = None) -> FrameRecord:
    """What the service keeps of a processed frame (:attr:`FlightService.records`)."""
    g = act.geo_state.gimbal()
    pitch, yaw = quat_to_euler_zyx(g.q_wxyz)[1:] if g is not None and g.valid else (math.nan, math.nan)
    return FrameRecord(
        t_us=obs.t_us, track_box=result.box.as_tuple() if result is not None and result.box else None,
        state=result.state if result is not None else TrackState.IDLE,
        gimbal_pitch_rad=pitch, gimbal_yaw_rad=yaw, process_ms=(now - t0) / 1e3,
        geo_lat_lon=(fix.lat_deg, fix.lon_deg) if fix is not None else None, enhanced_region=enhanced)


class FrameOutputs:
    """The history, MQTT, the recording and the frame sink of a service (the screens are given);
    the publisher and the recorder are ``None`` until started."""

    def __init__(self, stats: ServiceStats, screens: VideoOutputs, *, history_frames: int,
                 mqtt: MqttConfig | None, record_dir: Path | None, record_info: Mapping[str, object] | None,
                 frame_sink: FrameSink | None, annotated: AnnotatedSource | None) -> None:
        self._stats, self._screens = stats, screens
        self.history: collections.deque[FrameRecord] = collections.deque(maxlen=history_frames)
        self.mqtt_config = mqtt
        self.mqtt: MqttPublisher | None = None
        """The MQTT publisher while it runs."""
        self.mqtt_last: MqttPublisher | None = None
        """The MQTT publisher, kept after the run for its stats."""
        self._record_dir, self._record_info = record_dir, dict(record_info or {})
        self.recorder: RecorderThread | None = None
        self._frame_sink, self._annotated = frame_sink, annotated

    def open_recorder(self, stack: contextlib.AsyncExitStack, model: CameraModel,
                      events: EventSource | None, source_name: str, tracker: str) -> None:
        """With a record directory: the recorder, closed with ``stack``."""
        if self._record_dir is not None:
            info = {"source": source_name, "tracker": tracker, **self._record_info}
            self.recorder = open_recorder(
                self._record_dir, model, events.sensor_size if events else None, info,
                on_frame_written=lambda ms: self._stats.observe("record_write", ms))
            stack.callback(self.recorder.close)

    async def mqtt_loop(self, health_source: Callable[[], Mapping[str, object]],
                        on_command: Callable[[BoxNorm | None], None]) -> None:
        """Publish over MQTT (health from ``health_source``); its track commands go to ``on_command``."""
        from flightsvc.mqtt import MqttPublisher  # aiomqtt only when MQTT is configured

        assert self.mqtt_config is not None
        async with MqttPublisher(self.mqtt_config, health_source=health_source) as pub:
            self.mqtt = self.mqtt_last = pub
            try:
                async for box_norm in mqtt_commands(pub):
                    on_command(box_norm)
            finally:
                self.mqtt = None

    async def frame(self, obs: Observation, result: TrackResult | None, command: RecordedCommand | None,
                    act: Actuator, now: int, t0: int, state_us: int, fix: GeoFix | None,
                    seen: Seen | None = None) -> None:
        """A processed frame whose MAVLink outputs are out: the screens, the history, MQTT, the
        recording (the frame as it came) and the frame sink (the frame as the tracker saw it, when
        it repaired a region: ``seen``)."""
        assert obs.frame is not None
        self._screens.offer(obs.frame, result)
        region = seen.region if seen is not None else None
        record = frame_record(obs, result, act, now, t0, fix, region)
        self.history.append(record)
        if self.mqtt is not None and result is not None:
            with self._stats.timed("mqtt"):
                self.mqtt.publish_track(result, act.model.width_px, act.model.height_px, act.last_geo)
        if self.recorder is not None:
            with self._stats.timed("record"):
                annotation = self._annotated.annotation(obs.t_us) if self._annotated is not None else None
                self.recorder.frame(FrameItem(obs, annotation, result, command, state_us,
                                              (fix.lat_deg, fix.lon_deg, fix.alt_amsl_m)
                                              if fix is not None else None))
        if self._frame_sink is not None:
            shown = seen.obs.frame if seen is not None and region is not None else None
            await asyncio.to_thread(self._frame_sink, shown if shown is not None else obs.frame, record)
