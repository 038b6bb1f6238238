"""What the consumers take, built from a :class:`~flightsvc.config.Config`: the component's
settings (its video stream's included), the MQTT client's, the Prometheus endpoint and the logging
setup."""

from __future__ import annotations

import dataclasses
import logging
import math

from flightsvc.config.schema import _COMPONENT, Config
from flightsvc.errors import ConfigError
from flightsvc.mqtt import MqttConfig as MqttClientConfig
from flightsvc.service import ComponentConfig
from flightsvc.stats import MetricsEndpoint
from flightsvc.video import VideoConfig as VideoSettings
from flightsvc.video import VideoConfigError, VideoMode
from mav_bridge import Fit, VideoStreamEncoding

__all__ = ["component_config", "log_settings", "metrics_endpoint", "mqtt_config", "video_config"]

_ENCODINGS = {"h264": VideoStreamEncoding.H264, "h265": VideoStreamEncoding.H265,
              "unknown": VideoStreamEncoding.UNKNOWN}

# ------------------------------------------------------------------------------ the consumers


def component_config(config: Config) -> ComponentConfig:
    """The runnable component's settings from ``config`` (reads the signing key file, if any)."""
    from flightsvc.signing import load_signing_key

    m, g = config.mavlink, config.gimbal
    gains = dataclasses.replace(_COMPONENT.gimbal.yaw, kp=g.kp, ki=g.ki, kd=g.kd,
                                max_integral_rate_rad_s=g.max_integral_rate_rad_s)
    return dataclasses.replace(
        _COMPONENT,
        mavlink_url=m.url, flavour=m.flavour, component_id=m.compid, system_id=m.sysid,
        tracker=config.tracker.spec,
        gimbal=dataclasses.replace(_COMPONENT.gimbal, rate_hz=g.rate_hz, yaw=gains, pitch=gains,
                                   max_rate_rad_s=math.radians(g.max_rate_deg_s)),
        signing_key=load_signing_key(m.signing_key_file),
        allowed_system_ids=frozenset(m.allow_sysids) if m.allow_sysids else None,
        release_after_lost_s=g.release_after_lost_s,
        health_interval_s=config.health.interval_s,
        video=video_config(config),
    )


def video_config(config: Config) -> VideoSettings:
    """The video stream's settings from ``[video]`` (what one key cannot say, e.g. that
    passthrough needs a ``uri``, is checked by :class:`flightsvc.video.VideoConfig` and named)."""
    v = config.video
    if v.preview and config.metrics.listen is None:
        raise ConfigError("video.preview", "the preview is served beside /metrics: set metrics.listen "
                                           "(e.g. 127.0.0.1:9108, or --metrics)")
    try:
        return VideoSettings(
            mode=VideoMode(v.mode), uri=v.uri, host=v.host, port=v.port, width_px=v.width_px,
            height_px=v.height_px, fit=Fit(v.fit), fps=v.fps, bitrate_kbps=v.bitrate_kbps,
            overlay=v.overlay, name=v.name, encoding=_ENCODINGS[v.encoding], gop_s=v.gop_s,
            preview=v.preview)
    except VideoConfigError as exc:
        raise ConfigError(f"video.{exc.field}", str(exc)) from None


def mqtt_config(config: Config) -> MqttClientConfig | None:
    """The MQTT client's settings (``None``: MQTT off); TLS follows the URL scheme."""
    from flightsvc.mqtt import parse_mqtt_url

    q = config.mqtt
    for key, kwargs in (("mqtt.vehicle", {"vehicle": q.vehicle}),
                        ("mqtt.password", {"username": q.username, "password": q.password})):
        try:
            MqttClientConfig(**kwargs)
        except ValueError as exc:
            raise ConfigError(key, str(exc)) from None
    if q.url is None:
        return None
    try:
        client = parse_mqtt_url(q.url, MqttClientConfig(vehicle=q.vehicle, username=q.username,
                                                        password=q.password))
    except ValueError as exc:
        raise ConfigError("mqtt.url", str(exc)) from None
    if q.ca_file is not None:
        if not client.tls:
            raise ConfigError("mqtt.ca_file", f"a CA file needs TLS: an mqtts:// url, got {q.url!r}")
        client = dataclasses.replace(client, ca_file=q.ca_file)
    return client


def metrics_endpoint(config: Config) -> MetricsEndpoint | None:
    """The Prometheus endpoint to serve (``None``: none)."""
    from flightsvc.stats import parse_metrics_endpoint

    if config.metrics.listen is None:
        return None
    try:
        return parse_metrics_endpoint(config.metrics.listen)
    except ValueError as exc:
        raise ConfigError("metrics.listen", str(exc)) from None


def log_settings(config: Config, *, verbose: bool = False, json: bool = False) -> tuple[int, bool]:
    """``(level, as_json)`` for the logging setup: ``[log]`` with the CLI flags over it
    (``--verbose``: DEBUG; ``--log-json``: JSON lines)."""
    return (logging.DEBUG if verbose else config.log.levelno), (json or config.log.json)
