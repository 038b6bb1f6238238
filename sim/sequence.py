"""Render whole synthetic sequences: frames, ground truth and events.

Frame ``k`` is exposed at ``t_k = round(k * 1e6 / fps)`` µs (instantaneous sampling of the
radiance at the frame time; exposure enters as the signal level, not as motion blur). The event
camera is a co-located, pixel-aligned sensor of the same size that sees the log of the
illuminated HDR *luminance* (visible light, also for IR sequences): events between frame ``k``
and ``k + 1`` come from :meth:`sim.esim.EventSimulator.advance` with that luminance rendered
at the simulator's sub-step times. The event packet covers ``[t_0, t_{N-1} + frame period)``.

Deterministic: every random draw comes from a generator seeded by ``spec.seed``, so the same
spec gives byte-identical arrays.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from perception.events import EVENT_DTYPE, EventPacket
from perception.types import BoxPx, Modality
from pinhole import Intrinsics
from sim.scene import Scene, SceneSpec, spec_rng
from sim.sensor import FrameSensor, SensorConfig, next_exposure_factor

if TYPE_CHECKING:
    from sim.esim import EsimConfig

__all__ = ["SimSequence", "render_sequence"]

InfoValue = str | float | int


@dataclass(frozen=True, slots=True, eq=False)
class SimSequence:
    """A rendered sequence. Boxes are ``x, y, w, h`` pixels (NaN rows when the target is absent).

    ``camera`` is the pinhole it was rendered with; ``target_ned`` local NED metres; ``info``
    describes how it was made (program, seed, split, ...).
    """

    name: str
    spec: SceneSpec
    modality: Modality
    fps: float
    width: int
    height: int
    camera: Intrinsics
    timestamps_us: npt.NDArray[np.int64]
    frames: npt.NDArray[np.uint8]
    events: EventPacket
    boxes: npt.NDArray[np.float64]
    visible: npt.NDArray[np.bool_]
    target_ned: npt.NDArray[np.float64]
    info: dict[str, InfoValue]
    well_exposed: npt.NDArray[np.uint8] | None = None
    """Per frame, the noise-free capture with the exposure that puts the mean linear signal around
    the target (:data:`WELL_EXPOSED_CONTEXT` times its box; the whole frame when it is absent) at
    0.18: the truth enhanced frames are scored against (``render_sequence(well_exposed=True)``)."""

    def __len__(self) -> int:
        return int(self.timestamps_us.size)


def _info(spec: SceneSpec, sensor: SensorConfig, n_events: int) -> dict[str, InfoValue]:
    il = spec.illumination
    info: dict[str, InfoValue] = {
        "generator": "flightsvc-sim/1",
        "seed": spec.seed,
        "split": str(spec.split),
        "modality": str(spec.modality),
        "target": str(spec.target),
        "trajectory": str(spec.trajectory.kind),
        "program": str(il.program),
        "gain_start": il.gain_start,
        "gain_end": il.gain_end,
        "contrast_start": il.contrast_start,
        "contrast_end": il.contrast_end,
        "occluders": int(spec.occluders),
        "ego_motion": str(spec.ego_motion.kind),
        "vibration_rad": spec.vibration.amplitude_rad,
        "leaves_view": int(spec.leaves_view),
        "gimbal_follow": int(spec.gimbal_follow),
        "auto_exposure": int(sensor.auto_exposure),
        "altitude_m": spec.altitude_m,
        "hfov_rad": spec.hfov_rad,
        "n_events": n_events,
    }
    # keys for the long-term fields only where set, so older specs describe themselves as before
    if spec.occlusions:
        info["occlusions"] = "; ".join(f"{o.kind}@{o.start_s:g}s+{o.duration_s:g}s"
                                       for o in spec.occlusions)
    if spec.yaw_excursions:
        info["yaw_excursions"] = "; ".join(
            f"{e.amplitude_hfov:+g}hfov@{e.start_s:g}s+{e.duration_s:g}s"
            for e in spec.yaw_excursions)
    if not spec.event_camera:
        info["event_camera"] = 0
    return info


def render_sequence(
    spec: SceneSpec, *, events: bool | None = None, esim_config: EsimConfig | None = None,
    sensor_config: SensorConfig | None = None,
    progress: Callable[[int, int], None] | None = None, well_exposed: bool = False,
) -> SimSequence:
    """Render ``spec`` into a :class:`SimSequence` (``progress(done, total)`` after each frame).

    ``sensor_config`` defaults to :class:`SensorConfig` with ``auto_exposure=spec.auto_exposure``.
    ``events`` defaults to ``spec.event_camera``; with ``events=False`` the packet is empty (same
    window). ``well_exposed`` also renders :attr:`SimSequence.well_exposed`.
    """
    if events is None:
        events = spec.event_camera
    scene = Scene(spec)
    w, h, n = spec.width_px, spec.height_px, spec.n_frames
    ts = spec.frame_times_us()
    period = spec.frame_period_us
    t_end = int(ts[-1]) + math.ceil(period)
    cfg = sensor_config if sensor_config is not None else SensorConfig(
        auto_exposure=spec.auto_exposure)
    sensor = FrameSensor(cfg, spec.modality, w, h, spec_rng(spec, "sensor_fpn"))
    noise_rng = spec_rng(spec, "sensor_noise")
    shape: tuple[int, ...] = (n, h, w, 3) if spec.modality is Modality.RGB else (n, h, w)
    frames = np.empty(shape, dtype=np.uint8)
    boxes = np.full((n, 4), np.nan, dtype=np.float64)
    visible = np.zeros(n, dtype=bool)
    target_ned = np.empty((n, 3), dtype=np.float64)
    chunks: list[npt.NDArray[np.void]] = []
    ideal = np.empty(shape, dtype=np.uint8) if well_exposed else None

    sim = None
    log_at: Callable[[int], npt.NDArray[np.float32]] | None = None
    if events:
        from sim.esim import EsimConfig, EventSimulator, log_radiance

        ecfg = esim_config if esim_config is not None else EsimConfig()
        sim = EventSimulator(w, h, ecfg, rng=spec_rng(spec, "esim"))
        eps = ecfg.log_eps

        def log_at(t_us: int) -> npt.NDArray[np.float32]:
            return log_radiance(scene.luminance_at(int(t_us)), eps)

    exposure = cfg.exposure_factor
    for k in range(n):
        t = int(ts[k])
        view = scene.render(t)
        cap = sensor.capture(view.radiance, exposure, noise_rng)
        exposure = next_exposure_factor(cfg, exposure, cap.mean_linear)
        frames[k] = cap.image
        truth = view.truth
        if ideal is not None:
            ideal[k] = sensor.ideal(view.radiance, _well_exposed_factor(view.radiance, truth.box))
        if truth.box is not None:
            boxes[k] = truth.box.as_tuple()
        visible[k] = truth.visible
        target_ned[k] = truth.target_ned_m
        if sim is not None and log_at is not None:
            if k == 0:
                sim.reset(log_radiance(view.luminance, eps), t)
            t_next = int(ts[k + 1]) if k + 1 < n else t_end
            chunks.append(sim.advance(log_at, t_next))
        if progress is not None:
            progress(k + 1, n)

    ev = np.concatenate(chunks) if chunks else np.empty(0, dtype=EVENT_DTYPE)
    packet = EventPacket(ev, w, h, int(ts[0]), t_end)
    k_i = scene.intrinsics
    for a in (ts, frames, boxes, visible, target_ned):
        a.setflags(write=False)
    return SimSequence(
        name=spec.name, spec=spec, modality=spec.modality, fps=spec.fps, width=w, height=h,
        camera=k_i, timestamps_us=ts, frames=frames,
        events=packet, boxes=boxes, visible=visible, target_ned=target_ned,
        info=_info(spec, cfg, len(packet)), well_exposed=ideal,
    )


WELL_EXPOSED_CONTEXT = 3.5
"""The region (times the target's box per axis) whose mean the well-exposed rendering meters on:
the enhancer's search region (:class:`perception.enhance.EnhanceConfig` ``context``)."""


def _well_exposed_factor(radiance: npt.NDArray[np.float32], box: BoxPx | None) -> float:
    h, w = radiance.shape[:2]
    region = radiance
    if box is not None:
        bx, by, bw, bh = box.as_tuple()
        cx, cy = bx + bw / 2, by + bh / 2
        hw, hh = max(bw * WELL_EXPOSED_CONTEXT, 16) / 2, max(bh * WELL_EXPOSED_CONTEXT, 16) / 2
        x0, x1 = int(max(cx - hw, 0)), int(min(cx + hw, w))
        y0, y1 = int(max(cy - hh, 0)), int(min(cy + hh, h))
        if x1 > x0 and y1 > y0:
            region = radiance[y0:y1, x0:x1]
    return 0.18 / max(float(np.mean(region)), 1e-6)
