"""A minimal third-party FrameSource: ``count`` gray frames of ``value``, ``period_us`` apart."""

from __future__ import annotations

from collections.abc import AsyncIterator
from types import TracebackType
from typing import Self

import numpy as np

from flightsvc.drivers import Driver, Role, SourceStats
from perception.types import Frame, Modality


class FakeCam:
    def __init__(self, *, count: int = 3, value: int = 7, period_us: int = 1000) -> None:
        self.count, self.value, self.period_us = count, value, period_us
        self.entered = False
        self._n = 0

    @property
    def name(self) -> str:
        return "fakecam"

    @property
    def stats(self) -> SourceStats:
        return SourceStats(frames_received=self._n)

    async def __aenter__(self) -> Self:
        self.entered = True
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        self.entered = False

    async def frames(self) -> AsyncIterator[Frame]:
        for i in range(self.count):
            self._n += 1
            yield Frame(i * self.period_us, np.full((4, 6), self.value, np.uint8), Modality.GRAY)


DRIVER = Driver(name="fakecam", factory=FakeCam, roles=frozenset({Role.FRAMES}),
                summary="test double", options={"count": "frames", "value": "pixel value",
                                                "period_us": "frame period"})
