"""``synthetic``: the live sim scene as a camera (frames, optionally events), closed-loop capable.

Frames come from :class:`~flightsvc.lab.synthetic.SyntheticCamera` at the scene's frame times; with
``events=True`` an :class:`~sim.esim.EventSimulator` runs on the scene's luminance between
frames, and the events of ``[t_{k-1}, t_k)`` are queued before frame ``k``. The simulator's
adaptive sub-steps each render the whole view, so they are capped (``esim_substeps``, by default
enough to sample the scene at 120 Hz: 4 at 30 fps); the luminance at the frame itself is the one
the frame's capture rendered. The gimbal attitude
of every frame comes from ``gimbal(t_us)`` or the last :meth:`SyntheticSource.set_gimbal` (the
closed loop: the mock autopilot's reported attitude); between two frames the event luminance is
rendered along a linear blend of the two attitudes. ``None`` = the scene's own gimbal program.

``event_flood_hz`` adds that many events per second, uniform over the sensor
(:class:`~flightsvc.lab.event_flood.EventFlood`, for the overload bench); without ``events`` the
event stream is the flood alone.

The source ends after the scene's ``duration_s`` unless ``endless=True`` (a live ``flightsvc run``):
then frames go on at the same rate, the scene's motion continuing past its duration.

``realtime=True`` paces frames on the loop's monotonic clock (latest-wins when the consumer is
slow; when rendering itself falls behind, frames are skipped to keep the scene on the clock);
``realtime=False`` runs as fast as the consumer takes frames, losing none (deterministic).
``start_monotonic_s`` puts scene time 0 at that ``time.monotonic()`` instant instead of at the
start (another process on the same machine, e.g. ``flightsvc bench service``, then knows the scene
time, hence the ground truth, of every moment). Rendering runs in a worker thread so the loop
never blocks on it; its CPU time is counted (:meth:`SyntheticSource.cpu_seconds`: frames and event
simulation apart). The source describes its camera (:meth:`SyntheticSource.camera_model`: the
scene's intrinsics) and knows the ground truth of its frames: :meth:`SyntheticSource.truth` is
the lab's side channel (box, centre, target offset, the attitude rendered from; the service never
sees it), :meth:`SyntheticSource.annotation` the box alone, which the service records.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import math
import time
from collections.abc import Callable, Mapping

import numpy as np
import numpy.typing as npt

from flightsvc.drivers import CameraModel, Driver, QueuedSource, Role, SourceStats
from flightsvc.lab.event_flood import EventFlood
from flightsvc.lab.synthetic import SyntheticCamera, SyntheticShot, gimbal_attitude_from_state
from mav_bridge.geo import GimbalState
from perception.events import EventPacket, slice_by_time
from perception.types import BoxPx, Frame
from pinhole import Intrinsics
from sim import GimbalAttitude, SceneSpec, spec_rng

__all__ = ["DRIVER", "FrameTruth", "SyntheticSource"]

GimbalProvider = Callable[[int], GimbalAttitude | None]

_SHOTS_KEPT = 64
_TRUTHS_KEPT = 36_000
"""Frame truths kept for the lab to join with the service's records (30 min at 20 fps)."""


@dataclasses.dataclass(frozen=True, slots=True)
class FrameTruth:
    """What the simulated scene knows for certain about one of its frames."""

    box: BoxPx | None
    """The target's box (``None``: not in view)."""
    centre_px: tuple[float, float] | None
    target_offset_ned_m: tuple[float, float, float]
    """Target minus vehicle position, NED metres."""
    gimbal_pitch_yaw_rad: tuple[float, float]
    """The gimbal attitude the frame was rendered from."""


def _blend(a: GimbalAttitude | None, b: GimbalAttitude | None, f: float) -> GimbalAttitude | None:
    if a is None or b is None or a.yaw_in_earth_frame != b.yaw_in_earth_frame:
        return b
    dyaw = math.remainder(b.yaw_rad - a.yaw_rad, math.tau)
    return GimbalAttitude(a.pitch_rad + f * (b.pitch_rad - a.pitch_rad), a.yaw_rad + f * dyaw,
                          a.roll_rad + f * (b.roll_rad - a.roll_rad), b.yaw_in_earth_frame)


LUMINANCE_SAMPLING_HZ = 120.0
"""The event simulator renders the scene at least this often by default (sub-steps per frame)."""


def default_esim_substeps(fps: float) -> int:
    """Event-simulator sub-steps per frame interval by default: enough to sample the scene at
    :data:`LUMINANCE_SAMPLING_HZ` (2..16; at 30 fps 4: each sub-step renders the whole view, and
    the simulator's own cap of 16 costs a 640x480 scene over 100 ms per frame)."""
    return min(16, max(2, math.ceil(LUMINANCE_SAMPLING_HZ / fps)))


class SyntheticSource(QueuedSource):
    """Live synthetic camera. ``spec`` overrides the closed-loop scene built from ``seed``,
    ``fps``, ``width``, ``height``, ``duration_s``, ``speed_m_s``."""

    driver_name = "synthetic"

    def __init__(self, *, spec: SceneSpec | None = None, seed: int = 7, fps: float = 20.0,
                 width: int = 320, height: int = 240, duration_s: float = 60.0,
                 speed_m_s: float = 4.0, events: bool = False, realtime: bool = True,
                 gimbal: GimbalProvider | None = None, timeout_s: float = 5.0,
                 event_capacity: int = 2_000_000, endless: bool = False,
                 start_monotonic_s: float | None = None, esim_substeps: int | None = None,
                 event_flood_hz: float = 0.0, truths_kept: int = _TRUTHS_KEPT) -> None:
        if spec is None:
            from flightsvc.lab.scenario import closed_loop_spec

            spec = closed_loop_spec(seed=seed, duration_s=duration_s, fps=fps, width=width,
                                    height=height, speed_m_s=speed_m_s)
        flooded = bool(event_flood_hz)
        super().__init__(with_events=events or flooded, timeout_s=timeout_s,
                         event_capacity=event_capacity,
                         sensor_size=(spec.width_px, spec.height_px) if events or flooded else None)
        self._simulate = events
        self._flood = (EventFlood(event_flood_hz, spec.width_px, spec.height_px, seed=spec.seed)
                       if flooded else None)
        if start_monotonic_s is not None and not math.isfinite(start_monotonic_s):
            raise ValueError(f"start_monotonic_s must be finite, got {start_monotonic_s}")
        if esim_substeps is not None and (isinstance(esim_substeps, bool)
                                          or not isinstance(esim_substeps, int) or esim_substeps < 1):
            raise ValueError(f"esim_substeps must be an integer >= 1, got {esim_substeps!r}")
        if isinstance(truths_kept, bool) or not isinstance(truths_kept, int) or truths_kept < 1:
            raise ValueError(f"truths_kept must be an integer >= 1, got {truths_kept!r}")
        self.truths_kept = truths_kept
        self.esim_substeps = (esim_substeps if esim_substeps is not None
                              else default_esim_substeps(spec.fps))
        self.spec = spec
        self.realtime = realtime
        self.endless = endless
        self.start_monotonic_s = start_monotonic_s
        self._skipped = 0
        self._cpu_frames_s = 0.0
        self._cpu_events_s = 0.0
        self._gimbal_fn = gimbal
        self._gimbal: GimbalAttitude | None = None
        self._shots: collections.OrderedDict[int, SyntheticShot] = collections.OrderedDict()
        self._truths: collections.OrderedDict[int, FrameTruth] = collections.OrderedDict()

    def set_gimbal(self, state: GimbalState | None) -> None:
        """The autopilot's reported attitude for the next frames (no ``gimbal`` provider given)."""
        self._gimbal = gimbal_attitude_from_state(state) if state is not None else None

    def cpu_seconds(self) -> Mapping[str, float]:
        """Thread CPU seconds spent rendering frames and simulating events since the start."""
        return {"frames": self._cpu_frames_s, "events": self._cpu_events_s}

    def shot(self, t_us: int) -> SyntheticShot | None:
        """Ground truth of a recent frame (the last 64 are kept)."""
        return self._shots.get(t_us)

    def camera_model(self, first: Frame | None = None) -> CameraModel:  # noqa: ARG002 - protocol
        """The scene camera's intrinsics, rate and modality (``first`` is not needed)."""
        spec = self.spec
        return CameraModel(Intrinsics.from_fov(spec.width_px, spec.height_px, spec.hfov_rad),
                           spec.fps, spec.modality)

    def truth(self, t_us: int) -> FrameTruth | None:
        """The scene's truth of the frame at ``t_us`` (the last ``truths_kept`` frames; ``None``:
        unknown)."""
        return self._truths.get(t_us)

    def annotation(self, t_us: int) -> BoxPx | None:
        """The target's true box on the frame at ``t_us`` (recorded by the service)."""
        truth = self._truths.get(t_us)
        return truth.box if truth is not None else None

    def _attitude(self, t_us: int) -> GimbalAttitude | None:
        return self._gimbal_fn(t_us) if self._gimbal_fn is not None else self._gimbal

    def _frame_time_us(self, k: int) -> int:
        """Frame ``k``'s time, the scene's ``round(k * 1e6 / fps)`` (also past its last frame)."""
        return round(k * self.spec.frame_period_us)

    async def _produce(self) -> None:
        camera = SyntheticCamera(self.spec)
        slot = self._slot()
        esim = None
        if self._simulate:
            from sim.esim import EsimConfig, EventSimulator

            esim = EventSimulator(self.spec.width_px, self.spec.height_px,
                                  EsimConfig(max_substeps=self.esim_substeps),
                                  rng=spec_rng(self.spec, "esim"))
        loop = asyncio.get_running_loop()
        start_s = loop.time()
        if self.start_monotonic_s is not None:  # the loop's clock is time.monotonic()
            start_s += self.start_monotonic_s - time.monotonic()
        prev: tuple[int, GimbalAttitude | None] | None = None  # last rendered frame: time, attitude
        k = 0
        while self.endless or k < self.spec.n_frames:
            if self.realtime:
                # a real camera's frames come at real times: when rendering falls behind, skip
                # to the frame due now (counted) so the scene keeps the autopilot's clock
                due_now = max(0, math.floor((loop.time() - start_s) * self.spec.fps))
                if due_now > k:
                    if prev is not None:  # not the frames due before a late start
                        self._skipped += due_now - k
                    k = due_now
                    if not self.endless and k >= self.spec.n_frames:
                        break
            t_us = self._frame_time_us(k)
            if self.realtime:
                delay = start_s + t_us * 1e-6 - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
            att = self._attitude(t_us)
            if esim is not None and prev is None:  # the simulator starts from the first frame's luminance
                shot, luminance = await asyncio.to_thread(self._capture, camera, t_us, att)
                await asyncio.to_thread(self._events_until, esim, camera, prev, t_us, att, luminance)
            elif esim is None:  # frames only, or the flood alone
                shot, _ = await asyncio.to_thread(self._capture, camera, t_us, att)
                if prev is not None and self._flood is not None:
                    await self._queue_events(None, prev[0], t_us)
            else:  # frame and events in two threads at once (the scene is read-only)
                assert prev is not None  # a simulator's first frame is the first branch
                (shot, _), packet = await asyncio.gather(
                    asyncio.to_thread(self._capture, camera, t_us, att),
                    asyncio.to_thread(self._events_until, esim, camera, prev, t_us, att, None))
                await self._queue_events(packet, prev[0], t_us)
            self._remember(shot)
            prev = (t_us, att)
            await slot.put(shot.frame, wait=not self.realtime)
            k += 1

    def _capture(self, camera: SyntheticCamera, t_us: int, att: GimbalAttitude | None,
                 ) -> tuple[SyntheticShot, npt.NDArray[np.float32]]:
        """Worker thread: render frame ``t_us`` and its event luminance (CPU time counted)."""
        cpu0 = time.thread_time()
        try:
            return camera.capture_with_luminance(t_us, att)
        finally:
            self._cpu_frames_s += time.thread_time() - cpu0

    async def _queue_events(self, packet: EventPacket | None, t0_us: int, t1_us: int) -> None:
        """Queue the events of ``[t0_us, t1_us)`` before the frame at ``t1_us``: the simulated
        ``packet``, or with a flood its events merged in, in packets of at most
        :data:`~flightsvc.lab.event_flood.FLOOD_PACKET_EVENTS` made one at a time in a worker
        thread, as a camera driver delivers them (a window seconds long when rendering fell behind
        is never one packet of tens of millions of events)."""
        queue = self._event_queue
        assert queue is not None
        if self._flood is None:
            if packet is not None:
                queue.put_nowait(packet)
            return
        for a, b in self._flood.windows(t0_us, t1_us):
            part = slice_by_time(packet, a, b) if packet is not None else None
            queue.put_nowait(await asyncio.to_thread(self._flooded, part, a, b))

    def _flooded(self, packet: EventPacket | None, t0_us: int, t1_us: int) -> EventPacket:
        """Worker thread: the flood's events of the window merged into ``packet`` (CPU counted)."""
        assert self._flood is not None
        cpu0 = time.thread_time()
        try:
            return self._flood.add(packet, t0_us, t1_us)
        finally:
            self._cpu_events_s += time.thread_time() - cpu0

    def _events_until(self, esim: object, camera: SyntheticCamera,
                      prev: tuple[int, GimbalAttitude | None] | None, t_us: int,
                      att: GimbalAttitude | None,
                      luminance: npt.NDArray[np.float32] | None) -> EventPacket | None:
        """Worker thread: :meth:`_simulate_events` with its CPU time counted."""
        cpu0 = time.thread_time()
        try:
            return self._simulate_events(esim, camera, prev, t_us, att, luminance)
        finally:
            self._cpu_events_s += time.thread_time() - cpu0

    def _simulate_events(self, esim: object, camera: SyntheticCamera,
                         prev: tuple[int, GimbalAttitude | None] | None, t_us: int,
                         att: GimbalAttitude | None,
                         luminance: npt.NDArray[np.float32] | None) -> EventPacket | None:
        """Worker thread: advance the event simulator from the previous frame ``prev`` (time,
        attitude) to ``t_us`` (reset on the first frame, from its ``luminance``: the one the
        frame's capture rendered, else rendered here); the sub-steps in between render along the
        blended attitude."""
        from sim.esim import EventSimulator, log_radiance

        assert isinstance(esim, EventSimulator)
        scene, eps = camera.scene, esim.config.log_eps
        if prev is None:
            lum = luminance if luminance is not None else scene.luminance_at(t_us, att)
            esim.reset(log_radiance(lum, eps), t_us)
            return None
        t_prev, prev_att = prev

        def log_at(t: int) -> npt.NDArray[np.float32]:
            if t == t_us:  # the frame's own view, not a blend that may differ by rounding
                lum = luminance if luminance is not None else scene.luminance_at(t_us, att)
                return log_radiance(lum, eps)
            f = (t - t_prev) / max(1, t_us - t_prev)
            return log_radiance(scene.luminance_at(t, _blend(prev_att, att, f)), eps)

        ev = esim.advance(log_at, t_us)
        return EventPacket(ev, self.spec.width_px, self.spec.height_px, t_prev, t_us)

    @property
    def stats(self) -> SourceStats:
        """The queues' counters; ``frames_dropped`` also counts frames skipped in real time
        because rendering fell behind."""
        base = super().stats
        return dataclasses.replace(base, frames_dropped=base.frames_dropped + self._skipped)

    def _remember(self, shot: SyntheticShot) -> None:
        t_us = shot.frame.t_us
        self._shots[t_us] = shot
        while len(self._shots) > _SHOTS_KEPT:
            self._shots.popitem(last=False)
        self._truths[t_us] = FrameTruth(shot.truth.box, shot.truth.centre_px, shot.target_offset_ned_m,
                                        (shot.gimbal.pitch_rad, shot.gimbal.yaw_rad))
        while len(self._truths) > self.truths_kept:
            self._truths.popitem(last=False)


DRIVER = Driver(
    name="synthetic", factory=SyntheticSource, roles=frozenset({Role.FRAMES, Role.EVENTS}),
    summary="live synthetic drone scene (closed-loop capable), frames and optional events",
    options={
        "seed": "scene seed (int)", "fps": "frames per second", "width": "pixels",
        "height": "pixels", "duration_s": "flight length", "speed_m_s": "target speed",
        "events": "also simulate an event camera (bool)",
        "realtime": "pace on the clock (true) or run as fast as the consumer (false)",
        "timeout_s": "longest wait for a frame before SourceStalledError",
        "event_capacity": "event queue bound, in events",
        "endless": "keep going past the scene's duration (true) or end there (false)",
        "start_monotonic_s": "realtime: time.monotonic() at which scene time 0 is due "
                             "(align the scene clock with another process); default: the start",
        "truths_kept": "frame truths kept for the lab (int; default 36000; a live run keeps 64)",
        "event_flood_hz": "overload tests: this many extra events per second, uniform over the "
                          "sensor (float; without events=true the stream is the flood alone)",
        "esim_substeps": "event simulator: most sub-steps (scene renders) per frame interval "
                         "(int; default ceil(120 / fps) in 2..16)",
        "spec": "a sim.SceneSpec (programmatic use)",
        "gimbal": "callable t_us -> GimbalAttitude | None (programmatic use)",
    },
)
