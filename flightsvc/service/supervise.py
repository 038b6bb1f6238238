"""Supervision of the service's tasks, kept out of :class:`~flightsvc.service.service.FlightService`.

:func:`supervise` runs the service's loops as the named tasks of one ``asyncio.TaskGroup`` until
one of them ends it: the frame loop raising :class:`SourceEnded` (the source delivered its last
frame) ends the run normally; any other failure cancels the rest and is raised, the failure itself
when it is the only one, else the group. :func:`every_tick` is the loop behind the periodic tasks
(``mavlink-tick``, ``gimbal``).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Coroutine, Sequence
from typing import Any

from flightsvc.drivers import FrameSource

__all__ = ["Loop", "SourceEnded", "every_tick", "supervise"]

log = logging.getLogger("flightsvc.service")

Loop = tuple[str, Callable[[], Coroutine[Any, Any, None]]]
"""A task's name and the coroutine function it runs."""


class SourceEnded(Exception):  # noqa: N818 - a signal that ends the TaskGroup, not an error
    """The frame source delivered its last frame."""


async def supervise(loops: Sequence[Loop], source: FrameSource) -> None:
    """Run ``loops`` in one TaskGroup, in order, until ``source`` ends or one of them fails."""
    try:
        async with asyncio.TaskGroup() as tg:
            for name, loop in loops:
                tg.create_task(loop(), name=name)
    except ExceptionGroup as group:
        _, rest = group.split(SourceEnded)
        if rest is None:
            log.info("source %s ended after %d frames", source.name, source.stats.frames_received)
            return
        leaves = _leaves(rest)
        if len(leaves) == 1:
            raise leaves[0] from None
        raise rest from None


async def every_tick(tick: Callable[[int], None], clock: Callable[[], int], tick_s: float) -> None:
    """``tick(clock())`` every ``tick_s`` seconds, for ever."""
    while True:
        tick(clock())
        await asyncio.sleep(tick_s)


def _leaves(group: BaseExceptionGroup[BaseException]) -> list[BaseException]:
    out: list[BaseException] = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out
