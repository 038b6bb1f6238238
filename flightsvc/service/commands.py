"""Operator commands, kept out of :class:`~flightsvc.service.service.FlightService`.

:class:`OperatorCommands` takes the track and stop commands of every origin (the MAVLink link's
TRACK_* / STOP_TRACKING requests, MQTT, the preview, a replay's recorded commands), counts them and
hands each to the perceiver (it takes effect on the next frame) and to the outputs (the actuator
starts or stops reporting and steering).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from flightsvc.service.act import Actuator, operator_commands
from flightsvc.service.perceive import Perceiver
from flightsvc.stats import ServiceStats
from mav_bridge import OperatorRequest
from perception.types import BoxPx

__all__ = ["OperatorCommands"]

log = logging.getLogger("flightsvc.service")


class OperatorCommands:
    """Commands to ``perceiver`` and the actuator ``act`` returns (the service's, once it has one)."""

    def __init__(self, perceiver: Perceiver, stats: ServiceStats, act: Callable[[], Actuator]) -> None:
        self._perceiver, self._stats, self._act = perceiver, stats, act

    def requests(self, requests: list[OperatorRequest], now_us: int) -> None:
        """The camera component's operator requests, in the tracker's pixels."""
        act = self._act()
        k = act.model.intrinsics
        radius = act.component.config.default_point_radius
        for box, point in operator_commands(requests, k.width, k.height, default_radius=radius):
            self.command(box, point=point, now_us=now_us)

    def command(self, box: BoxPx | None, *, now_us: int, point: bool = False) -> None:
        """Track ``box`` from the next frame on, or stop (``None``): the perceiver and the outputs."""
        self._stats.inc("commands")
        self._perceiver.command(box, point=point)
        if box is None:
            self._act().track_stopped(now_us)
        else:
            log.info("track %s %s", "point" if point else "rectangle", box)
            self._act().track_started(box, now_us, point=point)
