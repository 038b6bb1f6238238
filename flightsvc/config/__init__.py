"""The service configuration: one TOML file decoded once (msgspec) into frozen, typed structs.

Sections and keys (a missing section or key takes its default; no file at all gives
:class:`Config()`, which runs the synthetic closed loop against the mock autopilot)::

    [mavlink]   url = "udpout://127.0.0.1:14550", flavour = "auto" | "ardupilot" | "px4" |
                "mount_legacy", sysid (1..255, default: learned), compid = 100 (100..105),
                signing_key_file (path), allow_sysids = [] (empty: any)
    [source]    driver = "synthetic", [source.options] (passed to the driver as keywords)
    [tracker]   name = "fusion" (a registry name, or NAME:key=value,...),
                [tracker.options.dcf|net|fusion|box|longterm] (typed tracker options by group,
                :mod:`flightsvc.trackers.options`; the flat [tracker.options] keys of before too)
    [gimbal]    rate_hz = 25.0 (20..50), kp = 4.0, ki = 1.5, kd = 0.1, max_integral_rate_rad_s = 0.8,
                max_rate_deg_s = 50.0, release_after_lost_s = 3.0
    [mqtt]      url ("mqtt://host:1883" | "mqtts://host:8883" (TLS); default: MQTT off),
                vehicle = "drone1", username, password, ca_file (mqtts only)
    [record]    dir (default: not recording)
    [log]       json = false, level = "INFO"
    [health]    interval_s = 1.0 (health snapshot period: MQTT ``.../health``, logs)
    [metrics]   listen ("HOST:PORT", e.g. "127.0.0.1:9108": Prometheus text on
                ``http://HOST:PORT/metrics``; default: no endpoint)

The defaults are the consumers' own (:class:`~flightsvc.service.ComponentConfig`, the MQTT
client's :class:`~flightsvc.mqtt.MqttConfig`), read from them, not repeated here; the tracker
default is ``fusion`` (the project's best measured tracker). Types and ranges are declared on the
structs (``msgspec.Meta``) and checked by msgspec on decoding, strictly (no string for a number,
no bool for an integer, no float for an integer, non-finite numbers refused); what a range cannot
say (URLs, driver and tracker names, tracker options) is checked by the consumer's own parser.

Relative paths in a file are relative to the file's directory. Every field can be overridden by
its dotted key (:func:`apply_overrides`, e.g. from ``--set mavlink.url=...``); CLI strings are
converted to the field's type. Any unknown or removed key, wrong type or out-of-range value
raises :class:`~flightsvc.errors.ConfigError` naming the full dotted key, the value and what is
allowed. :func:`dump_toml` prints the effective configuration (``flightsvc config show``), with
the tracker's effective options as comments; it parses back to an equal ``Config``.
:func:`component_config`, :func:`mqtt_config`, :func:`metrics_endpoint`, :func:`video_config` and
:func:`log_settings` build what the consumers take.

The package: :mod:`~flightsvc.config.schema` (the section structs and :class:`Config`),
:mod:`~flightsvc.config.decode` (TOML, validation, error messages, overrides, :func:`dump_toml`),
:mod:`~flightsvc.config.runtime` (the consumers' settings); every name is re-exported here.
"""

from __future__ import annotations

from flightsvc.config.decode import apply_overrides, dump_toml, load_config, parse_config
from flightsvc.config.runtime import (
    component_config,
    log_settings,
    metrics_endpoint,
    mqtt_config,
    video_config,
)
from flightsvc.config.schema import (
    REMOVED_KEYS,
    Config,
    GimbalConfig,
    HealthConfig,
    LogConfig,
    MavlinkConfig,
    MetricsConfig,
    MqttConfig,
    RecordConfig,
    SourceConfig,
    TrackerConfig,
    VideoConfig,
)
from flightsvc.errors import ConfigError

__all__ = [
    "REMOVED_KEYS",
    "Config",
    "ConfigError",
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
    "apply_overrides",
    "component_config",
    "dump_toml",
    "load_config",
    "log_settings",
    "metrics_endpoint",
    "mqtt_config",
    "parse_config",
    "video_config",
]
