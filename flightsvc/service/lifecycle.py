"""Running a service as a task: ``async with svc:`` returns once it has started; ``run()`` to the end."""

from __future__ import annotations

import asyncio
from types import TracebackType
from typing import Self

__all__ = ["Lifecycle"]


class Lifecycle:
    """``await svc.run(duration_s)`` runs :meth:`_run` to its end (or the deadline); ``async with
    svc: await svc.wait()`` runs it in a task and returns once :meth:`_run` called
    :meth:`_set_started` (or failed before). Leaving the block cancels the task."""

    def __init__(self) -> None:
        self._started: asyncio.Event | None = None
        self._runner: asyncio.Task[None] | None = None

    async def _run(self) -> None:
        raise NotImplementedError

    def _set_started(self) -> None:
        if self._started is not None:
            self._started.set()

    async def __aenter__(self) -> Self:
        """Start :meth:`run` in a task and return once the first frame is in (or it failed)."""
        self._started = asyncio.Event()
        self._runner = asyncio.create_task(self.run(), name=type(self).__name__)
        started = asyncio.create_task(self._started.wait(), name=f"{type(self).__name__}-started")
        try:
            await asyncio.wait({self._runner, started}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            started.cancel()
        if self._runner.done():
            self._runner.result()  # raises what stopped it before the first frame
        return self

    async def wait(self) -> None:
        """Until the service ends by itself (its source ended) or fails."""
        if self._runner is None:
            raise RuntimeError("use 'async with' first")
        await asyncio.shield(self._runner)

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        runner, self._runner = self._runner, None
        if runner is None:
            return
        runner.cancel()
        try:
            await runner
        except asyncio.CancelledError:
            current = asyncio.current_task()
            if current is not None and current.cancelling():
                raise

    async def run(self, duration_s: float | None = None) -> None:
        """Run until the source ends, ``duration_s`` has passed, or cancellation; then release the
        gimbal and close the recording. Driver failures raise (``DriverError``...)."""
        deadline = asyncio.timeout(duration_s)
        try:
            async with deadline:
                await self._run()
        except TimeoutError:
            if not deadline.expired():
                raise
