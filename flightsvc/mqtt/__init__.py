"""MQTT side channel: track and health messages out, track/stop commands in (aiomqtt 2.x).

The tracker and the MAVLink link never wait on MQTT: :meth:`MqttPublisher.publish_track` is a
plain, non-blocking call that puts an encoded message in a bounded queue (drop-oldest, counted);
a background task owns the connection, publishes from that queue and reconnects with full-jitter
exponential backoff whenever the broker is down or goes away.

Wire schema, version 1 (:data:`SCHEMA_VERSION`)
===============================================

All payloads are UTF-8 JSON objects, compact, never containing ``NaN``/``Infinity``: a
non-finite number is sent as ``null``. Every outgoing message carries ``"v": 1``; a consumer
should ignore keys it does not know (new keys may be added within a version, a change of meaning
bumps ``v``).

``flightsvc/<vehicle>/track`` (qos 0 by default), one per tracker output::

    {"v": 1,
     "t_us": 1234567,                  # int, tracker timestamp (sensor clock, microseconds)
     "state": "tracking",              # idle | tracking | coasting | lost | redetected
     "score": 0.87,                    # float or null (tracker confidence, non-finite -> null)
     "box_px": [x, y, w, h] | null,    # pixels, top-left origin, x/y = top-left corner
     "box_norm": [x, y, w, h] | null,  # box_px divided by the image width/height (0..1)
     "geo": {"lat_deg": 47.39, "lon_deg": 8.54,  # WGS84 degrees
             "alt_m": 512.3,                    # metres above mean sea level (AMSL)
             "h_acc_m": 3.5 | null} | null}     # horizontal accuracy, metres; null = unknown

``box_px``/``box_norm`` are ``null`` together when the tracker reports no target; ``geo`` is
``null`` when no target position estimate exists.

``flightsvc/<vehicle>/health`` (qos 0, 1 Hz from the service): ``{"v": 1, "t_us": ..., ...}``
where ``t_us`` is the service's wall clock (UNIX microseconds) and the other keys are whatever
the service reports (nested objects and lists allowed); enums are sent as their values,
non-finite floats as ``null``.

``flightsvc/<vehicle>/cmd`` (subscribed with qos 1), from a ground station::

    {"cmd": "track", "box_norm": [x, y, w, h]}   # start tracking this normalised box
    {"cmd": "stop"}                              # stop tracking

``"v": 1`` is optional in commands. Parsing is strict: unknown keys, unknown commands, duplicate
keys, non-finite numbers, a box that is empty or not inside ``[0, 1]``, retained messages and
payloads over :data:`MAX_COMMAND_BYTES` are rejected, logged and counted
(:attr:`MqttStats.bad_commands`); a bad command never raises out of the publisher.

Modules: :mod:`~flightsvc.mqtt.config` (:class:`MqttConfig`, :func:`parse_mqtt_url`),
:mod:`~flightsvc.mqtt.messages` (the track and health encoders), :mod:`~flightsvc.mqtt.commands`
(command parsing), :mod:`~flightsvc.mqtt.counters` (:class:`MqttStats`),
:mod:`~flightsvc.mqtt.connection` (the reconnecting connection) and
:mod:`~flightsvc.mqtt.publisher` (:class:`MqttPublisher`); import the names from here.
"""

from flightsvc.mqtt.commands import (
    MAX_COMMAND_BYTES,
    Command,
    CommandError,
    StopCommand,
    TrackCommand,
    decode_command,
    parse_command,
)
from flightsvc.mqtt.config import MqttConfig, parse_mqtt_url
from flightsvc.mqtt.counters import MqttStats
from flightsvc.mqtt.messages import SCHEMA_VERSION, encode_health, encode_track
from flightsvc.mqtt.publisher import MqttPublisher

__all__ = [
    "MAX_COMMAND_BYTES",
    "SCHEMA_VERSION",
    "Command",
    "CommandError",
    "MqttConfig",
    "MqttPublisher",
    "MqttStats",
    "StopCommand",
    "TrackCommand",
    "decode_command",
    "encode_health",
    "encode_track",
    "parse_command",
    "parse_mqtt_url",
]
