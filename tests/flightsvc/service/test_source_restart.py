"""A live camera that fails or stalls is restarted with back-off inside the same run; a replay is
not (issue 18, "camera driver failing or stalling")."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from fake_trackers import EchoTracker

from flightsvc.drivers import DriverError, DriverUnavailableError, QueuedSource
from flightsvc.service import ComponentConfig, FlightService
from flightsvc.service.act import Actuator
from flightsvc.service.observe import Intake
from flightsvc.service.records import FrameRecord
from flightsvc.stats import ServiceStats
from perception.types import BoxPx, Frame, Modality, Observation, TrackState


class FlakyCamera(QueuedSource):
    """Delivers ``per_run`` frames per opening, then fails (``"fail"``) or goes silent
    (``"stall"``); reopening fails ``away`` times (unplugged) before it works again. After a
    reopening its clock starts ``rewind_us`` back, so its first frames repeat old timestamps."""

    driver_name = "flaky"

    def __init__(self, *, how: str, per_run: int = 3, runs: int = 3, away: int = 1,
                 rewind_us: int = 0, restartable: bool = True) -> None:
        super().__init__(with_events=False, timeout_s=0.2, event_capacity=1)
        self.how, self.per_run, self.runs, self.away, self.rewind_us = how, per_run, runs, away, rewind_us
        self._restartable, self.opened, self._next_t = restartable, 0, 1_000

    @property
    def restartable(self) -> bool:
        return self._restartable

    async def _open(self) -> None:
        if self.opened and self.away > 0:
            self.away -= 1
            raise DriverUnavailableError(self.driver_name, "no such device")
        self.opened += 1
        if self.opened > 1:
            self._next_t -= self.rewind_us

    async def _produce(self) -> None:
        slot = self._frame_slot
        assert slot is not None
        for _ in range(self.per_run):
            await slot.put(Frame(self._next_t, np.zeros((8, 8, 3), np.uint8), Modality.RGB), wait=True)
            self._next_t += 1_000
        if self.opened >= self.runs:
            return  # the last run ends the stream
        if self.how == "fail":
            raise DriverError(self.driver_name, "read failed (EIO)")
        await asyncio.sleep(3600)  # stalled: the frames() timeout notices


async def _take_all(source: FlakyCamera, downs: list[str]) -> tuple[list[Observation], Intake]:
    intake = Intake(source, ServiceStats(), on_down=downs.append, restart_delays_s=(0.01, 0.04))
    got: list[Observation] = []
    async with source:
        stream = intake.stream()
        try:
            while (obs := await asyncio.wait_for(intake.next(stream), 10.0)) is not None:
                got.append(obs)
        finally:
            await stream.aclose()
            await intake.aclose()
    return got, intake


@pytest.mark.parametrize("how", ["fail", "stall"])
def test_a_live_camera_that_fails_is_restarted_and_delivers_again(how: str) -> None:
    downs: list[str] = []
    cam = FlakyCamera(how=how, away=2)
    got, intake = asyncio.run(_take_all(cam, downs))
    assert [o.t_us for o in got] == [1_000 * (k + 1) for k in range(9)]  # three runs of three
    assert intake.restarts == 2 and intake.down is None and len(downs) == 2
    assert ("read failed (EIO)" if how == "fail" else "nothing received for 0.2 s") in downs[0]
    assert intake._stats.counter("source_failures") == 2
    assert cam.stats.frames_received == 9  # counters carry over the restarts
    assert cam.opened == 3 and cam.away == 0  # the first restart took three tries (away twice)


def test_frames_from_before_the_outage_are_never_taken_as_new() -> None:
    """The camera's clock runs back 2.5 frames after the restart: the two frames not after the
    last one taken are dropped and counted."""
    got, intake = asyncio.run(_take_all(FlakyCamera(how="fail", runs=2, per_run=4, away=0,
                                                    rewind_us=2_500), []))
    times = [o.t_us for o in got]
    assert times == sorted(set(times)) and times[:4] == [1_000, 2_000, 3_000, 4_000]
    assert times[4:] == [4_500, 5_500]  # 2_500, 3_500 dropped; 4_500 is after 4_000
    assert intake._stats.counter("frames_out_of_order") == 2


def test_a_source_that_cannot_restart_ends_the_run() -> None:
    with pytest.raises(DriverError, match="read failed"):
        asyncio.run(_take_all(FlakyCamera(how="fail", restartable=False), []))
    with pytest.raises(DriverError, match="flaky"):
        asyncio.run(_take_all(FlakyCamera(how="stall", restartable=False), []))


class PacedFlakyCamera(FlakyCamera):
    """:class:`FlakyCamera` at about 100 frames per second."""

    async def _produce(self) -> None:
        slot = self._frame_slot
        assert slot is not None
        for _ in range(self.per_run):
            await slot.put(Frame(self._next_t, np.zeros((48, 64, 3), np.uint8), Modality.RGB))
            self._next_t += 10_000
            await asyncio.sleep(0.01)
        if self.opened >= self.runs:
            return
        raise DriverError(self.driver_name, "read failed (EIO)")


def test_the_service_reports_error_while_the_camera_is_away_and_flies_on(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """In the service: the track in progress ends with ERROR when the camera fails (nothing to
    track on), health says the source is away, then frames are processed again (no track until
    the operator commands one) and health counts the restart."""
    failed: list[int] = []
    original = Actuator.track_failed

    def spy(self: Actuator, now_us: int) -> None:
        failed.append(now_us)
        original(self, now_us)

    monkeypatch.setattr(Actuator, "track_failed", spy)

    async def scenario() -> tuple[list[FrameRecord], list[object], dict[str, object]]:
        cam = PacedFlakyCamera(how="fail", per_run=30, runs=2, away=3)
        app = FlightService(ComponentConfig(mavlink_url=None, tracker="echo"), cam,
                            tracker_factory=lambda _n: EchoTracker())
        app.intake._delays = (0.05, 0.05)
        downs: list[object] = []
        async with app:
            app._commands.command(BoxPx(10, 10, 8, 8), now_us=0)
            async with asyncio.timeout(10.0):
                while app.intake.down is None:  # noqa: ASYNC110 - polling the intake
                    await asyncio.sleep(0.005)
                downs.append(app.health()["source"])
                await app.wait()
            return app.records, downs, app.health()["source"]  # type: ignore[return-value]

    records, downs, after = asyncio.run(scenario())
    assert len(failed) == 1
    assert downs[0]["down"] is not None and "EIO" in str(downs[0]["down"])  # type: ignore[index]
    assert after["down"] is None and after["restarts"] == 1
    first_run_end_us = 1_000 + 30 * 10_000  # the camera's clock when it failed
    before = [r.state for r in records if r.t_us < first_run_end_us]
    after_restart = [r.state for r in records if r.t_us >= first_run_end_us]
    assert TrackState.TRACKING in before
    assert after_restart and all(s is TrackState.IDLE for s in after_restart)  # no track until commanded
    assert [r.t_us for r in records] == sorted({r.t_us for r in records})
