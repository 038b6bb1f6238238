"""The mock autopilot's periodic message streams and its one-shot identity messages.

A :class:`Stream` is one message the core produces at an interval a peer may change with
SET_MESSAGE_INTERVAL (p2 -1 off, 0 the configured default, > 0 that interval in µs).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from sim.mock_autopilot._config import Flavour
from sim.mock_autopilot._mav import MavMsg, MavResult, mav

__all__ = ["Stream", "autopilot_version", "gimbal_heartbeat", "vehicle_heartbeat"]

logger = logging.getLogger("sim.mock_autopilot._core")

DEFAULT_STREAM_US = 1_000_000     # SET_MESSAGE_INTERVAL p2 = 0 for a stream configured off
MIN_STREAM_US = 1_000             # faster than 1 kHz is refused
AP_VERSION = (4 << 24) | (6 << 16) | (0 << 8) | 255     # 4.6.0 official
PX4_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255   # 1.16.0 official


@dataclass(slots=True)
class Stream:
    msg_id: int
    source: tuple[int, int]
    default_interval_us: int | None
    build: Callable[[int], MavMsg | None]          # t_us since boot → message
    interval_us: int | None = None
    next_due_us: int | None = None

    def due(self, now_us: int, boot_us: int) -> MavMsg | None:
        """The message if one is due at ``now_us`` (built for ``boot_us`` since boot), else ``None``."""
        if self.interval_us is None:
            return None
        if self.next_due_us is None:
            self.next_due_us = now_us
        if now_us < self.next_due_us:
            return None
        nxt = self.next_due_us + self.interval_us
        self.next_due_us = nxt if nxt > now_us else now_us + self.interval_us
        return self.build(boot_us)

    def set_interval(self, interval: float) -> MavResult:
        """SET_MESSAGE_INTERVAL's p2 for this stream."""
        if not math.isfinite(interval):
            return MavResult.DENIED
        value = round(interval)
        if value == -1:
            self.interval_us = None
        elif value == 0:
            self.interval_us = self.default_interval_us or DEFAULT_STREAM_US
        elif value >= MIN_STREAM_US:
            self.interval_us = value
        else:
            return MavResult.DENIED
        self.next_due_us = None
        logger.debug("stream %d interval -> %s", self.msg_id, self.interval_us)
        return MavResult.ACCEPTED


def vehicle_heartbeat(flavour: Flavour) -> MavMsg:
    """A quadrotor's HEARTBEAT of ``flavour`` when no vehicle is simulated."""
    ardupilot = flavour is Flavour.ARDUPILOT
    autopilot = mav.MAV_AUTOPILOT_ARDUPILOTMEGA if ardupilot else mav.MAV_AUTOPILOT_PX4
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, autopilot,
                                         mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,
                                         mav.MAV_STATE_STANDBY, 3)


def gimbal_heartbeat(_t_us: int) -> MavMsg:
    """A MAVLink gimbal device's HEARTBEAT."""
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GIMBAL, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mav.MAV_STATE_ACTIVE, 3)


def autopilot_version(flavour: Flavour, system_id: int, *, gimbal: bool) -> MavMsg:
    """AUTOPILOT_VERSION: MAVLink 2, COMMAND_INT, ...; the gimbal-manager capability with a gimbal."""
    caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET)
    if gimbal:
        caps |= mav.MAV_PROTOCOL_CAPABILITY_COMPONENT_IMPLEMENTS_GIMBAL_MANAGER
    version = AP_VERSION if flavour is Flavour.ARDUPILOT else PX4_VERSION
    return mav.MAVLink_autopilot_version_message(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                 0, 0, system_id)
