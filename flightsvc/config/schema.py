"""The configuration's schema: one frozen msgspec struct per TOML section, and :class:`Config`.

Types and ranges are declared here (``msgspec.Meta``); the defaults are the consumers' own
(:class:`~flightsvc.service.ComponentConfig`, the MQTT client's :class:`~flightsvc.mqtt.MqttConfig`).
Decoding, validation and CLI overrides are in :mod:`flightsvc.config.decode`.
"""

from __future__ import annotations

import logging
import math
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

from flightsvc.mqtt import MqttConfig as MqttClientConfig
from flightsvc.service import DEFAULT_TRACKER, ComponentConfig
from mav_bridge.gimbal import GimbalFlavour

__all__ = [
    "REMOVED_KEYS",
    "Config",
    "GimbalConfig",
    "HealthConfig",
    "LogConfig",
    "MavlinkConfig",
    "MetricsConfig",
    "MqttConfig",
    "RecordConfig",
    "SourceConfig",
    "TrackerConfig",
    "VideoConfig",
]

_COMPONENT = ComponentConfig()
"""The component's defaults: the source of this file's ``[mavlink]``, ``[gimbal]``, ``[health]``."""
_MQTT = MqttClientConfig()


def _default_url() -> str:
    if _COMPONENT.mavlink_url is None:  # pragma: no cover - ComponentConfig's default has a link
        raise RuntimeError("ComponentConfig has no default MAVLink URL")
    return _COMPONENT.mavlink_url


SysId = Annotated[int, msgspec.Meta(ge=1, le=255)]
NonNegative = Annotated[float, msgspec.Meta(ge=0)]
Positive = Annotated[float, msgspec.Meta(gt=0)]
LogLevel = Literal["DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"]

REMOVED_KEYS: Mapping[str, str] = types.MappingProxyType({
    "mqtt.tls": "TLS follows the URL scheme: mqtts://HOST[:PORT] (default port 8883) is TLS, "
                "mqtt://HOST[:PORT] is plain",
    "record.events_flush_interval_ms": "it never reached the recorder, which flushes events every "
                                       "200 ms (flightsvc.recording.Recorder)",
})
"""Keys older files may still have: ``dotted key → what replaced it``; any of them is an error."""


class _Section(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A TOML table: unknown keys are errors."""


class MavlinkConfig(_Section, frozen=True):
    url: str = _default_url()
    flavour: GimbalFlavour | None = _COMPONENT.flavour
    """``None`` (TOML ``"auto"``): from the autopilot's heartbeat."""
    sysid: SysId | None = _COMPONENT.system_id
    """``None``: learned from the autopilot's heartbeat."""
    compid: Annotated[int, msgspec.Meta(ge=100, le=105)] = _COMPONENT.component_id
    signing_key_file: Path | None = None
    allow_sysids: tuple[SysId, ...] = ()
    """Only commands from these system ids are obeyed; empty: any."""


def _read_only(options: Mapping[str, Any]) -> Mapping[str, Any]:
    """``options`` as a read-only mapping, nested tables too."""
    if isinstance(options, types.MappingProxyType) and not any(
            isinstance(v, Mapping) and not isinstance(v, types.MappingProxyType) for v in options.values()):
        return options
    return types.MappingProxyType({k: _read_only(v) if isinstance(v, Mapping) else v
                                   for k, v in options.items()})


class SourceConfig(_Section, frozen=True):
    driver: str = "synthetic"
    options: Mapping[str, Any] = {}
    """Keyword options of the driver (read-only mapping)."""

    def __post_init__(self) -> None:
        msgspec.structs.force_setattr(self, "options", _read_only(self.options))


class TrackerConfig(_Section, frozen=True):
    name: str = DEFAULT_TRACKER
    """A :data:`flightsvc.trackers.PRESETS` name; in a file also ``NAME:key=value,...``."""
    options: Mapping[str, Any] = {}
    """Options over the preset, nested by group (``{"dcf": {"interp": 0.02}}``: TOML
    ``[tracker.options.dcf]``; the flat keys of before are read too), typed and in that one form
    once decoded (:func:`flightsvc.trackers.tracker_options`; read-only)."""

    def __post_init__(self) -> None:
        msgspec.structs.force_setattr(self, "options", _read_only(self.options))

    @property
    def spec(self) -> str:
        """``NAME`` or ``NAME:key=value,...``: what :func:`flightsvc.trackers.make_tracker` takes."""
        from flightsvc.trackers import format_tracker_spec

        return format_tracker_spec(self.name, self.options)


class GimbalConfig(_Section, frozen=True):
    """Defaults are :class:`mav_bridge.GimbalConfig`'s (one source); both axes get the same gains."""

    rate_hz: Annotated[float, msgspec.Meta(ge=20, le=50)] = _COMPONENT.gimbal.rate_hz
    """Setpoint stream rate; 20..50 Hz is what :class:`mav_bridge.gimbal.GimbalConfig` accepts."""
    kp: NonNegative = _COMPONENT.gimbal.yaw.kp
    """Proportional gain, rad/s per rad of angle error."""
    ki: NonNegative = _COMPONENT.gimbal.yaw.ki
    kd: NonNegative = _COMPONENT.gimbal.yaw.kd
    max_integral_rate_rad_s: NonNegative = _COMPONENT.gimbal.yaw.max_integral_rate_rad_s
    max_rate_deg_s: Positive = math.degrees(_COMPONENT.gimbal.max_rate_rad_s)
    release_after_lost_s: Positive = _COMPONENT.release_after_lost_s


class MqttConfig(_Section, frozen=True):
    url: str | None = None
    """``None``: no MQTT. ``mqtts://`` is TLS."""
    vehicle: str = _MQTT.vehicle
    username: str | None = _MQTT.username
    password: str | None = _MQTT.password
    ca_file: Path | None = _MQTT.ca_file
    """CA bundle of a TLS (``mqtts://``) broker; ``None``: the system's trusted CAs."""

    def __repr__(self) -> str:
        shown = {f: getattr(self, f) for f in self.__struct_fields__ if f != "password"}
        hidden = ", password=<hidden>" if self.password is not None else ""
        return f"MqttConfig({', '.join(f'{k}={v!r}' for k, v in shown.items())}{hidden})"


class RecordConfig(_Section, frozen=True):
    dir: Path | None = None
    """``None``: not recording."""


class LogConfig(_Section, frozen=True):
    json: bool = False
    """Logs as JSON lines (as ``--log-json``)."""
    level: LogLevel = "INFO"

    @property
    def levelno(self) -> int:
        return int(logging.getLevelName(self.level))


class HealthConfig(_Section, frozen=True):
    interval_s: Positive = _COMPONENT.health_interval_s


class MetricsConfig(_Section, frozen=True):
    listen: str | None = None
    """``HOST:PORT`` of the Prometheus endpoint (``flightsvc.stats.parse_metrics_endpoint``);
    ``None``: none."""


_VIDEO = _COMPONENT.video
VideoSize = Annotated[int, msgspec.Meta(ge=16, le=4096)]


class VideoConfig(_Section, frozen=True):
    """``[video]``: the stream advertised to the ground station (VIDEO_STREAM_INFORMATION) and, in
    ``serve``, sent to it; defaults and the cross-field rules are :class:`flightsvc.video.VideoConfig`'s."""

    mode: Literal["off", "passthrough", "serve"] = "off"
    """``passthrough``: advertise ``uri``, the camera's own stream; ``serve``: H.264 over RTP/UDP of
    the tracker's frames (with the overlay) to ``udp://host:port``."""
    uri: str | None = _VIDEO.uri
    """``passthrough``: ``rtsp://...``, ``tcp://...``, ``udp://HOST:PORT`` (RTP), ``mpegts://HOST:PORT``."""
    host: str = _VIDEO.host
    """``serve``: the ground station's address (QGroundControl listens on ``udp://0.0.0.0:5600``)."""
    port: Annotated[int, msgspec.Meta(ge=1, le=65535)] = _VIDEO.port
    width_px: VideoSize | None = _VIDEO.width_px
    """Stream size (with ``height_px``); ``None``: the camera's frame size."""
    height_px: VideoSize | None = _VIDEO.height_px
    fit: Literal["letterbox", "stretch", "crop"] = "letterbox"
    """How the tracker's frames fit a stream of another size (TRACK_* coordinates follow it)."""
    fps: Annotated[float, msgspec.Meta(gt=0, le=240)] | None = _VIDEO.fps
    """``serve``: at most this rate; ``None``: the camera's."""
    bitrate_kbps: Annotated[int, msgspec.Meta(ge=0, le=1_000_000)] | None = _VIDEO.bitrate_kbps
    """``serve``: the encoder's target (``None``: 2000); ``passthrough``: the camera's, if known."""
    overlay: bool = _VIDEO.overlay
    """``serve``: draw the box, the tracking state and a frame counter."""
    name: str = _VIDEO.name
    encoding: Literal["h264", "h265", "unknown"] = "h264"
    """``passthrough``: the camera stream's encoding."""
    gop_s: Annotated[float, msgspec.Meta(gt=0, le=60)] = _VIDEO.gop_s
    preview: bool = _VIDEO.preview
    """The browser preview at ``http://<metrics.listen>/preview/`` (needs ``metrics.listen``)."""


class Config(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    mavlink: MavlinkConfig = msgspec.field(default_factory=MavlinkConfig)
    source: SourceConfig = msgspec.field(default_factory=SourceConfig)
    tracker: TrackerConfig = msgspec.field(default_factory=TrackerConfig)
    gimbal: GimbalConfig = msgspec.field(default_factory=GimbalConfig)
    mqtt: MqttConfig = msgspec.field(default_factory=MqttConfig)
    record: RecordConfig = msgspec.field(default_factory=RecordConfig)
    log: LogConfig = msgspec.field(default_factory=LogConfig)
    health: HealthConfig = msgspec.field(default_factory=HealthConfig)
    metrics: MetricsConfig = msgspec.field(default_factory=MetricsConfig)
    video: VideoConfig = msgspec.field(default_factory=VideoConfig)


_INFO = msgspec.inspect.type_info(Config)
if not isinstance(_INFO, msgspec.inspect.StructType):  # pragma: no cover - Config is a Struct
    raise TypeError(_INFO)
_SECTIONS: dict[str, msgspec.inspect.StructType] = {
    f.name: f.type for f in _INFO.fields if isinstance(f.type, msgspec.inspect.StructType)}
