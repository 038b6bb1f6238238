"""``flightsvc bench``: repeatable throughput/latency measurements, reported as medians.

Timing lives here (the application layer), never in ``perception`` or ``sim``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["EsimBench", "bench_esim"]


@dataclass(frozen=True, slots=True)
class EsimBench:
    """Event-simulator throughput on rendered scene luminance (medians over repeats)."""

    scene: str
    width: int
    height: int
    frames: int
    repeats: int
    events_per_frame: float
    step_ms_per_frame: float       # one ESIM step per frame on pre-rendered images
    step_mev_s: float
    advance_ms_per_frame: float    # adaptive sub-frame stepping, scene re-rendering included
    advance_render_ms_per_frame: float
    advance_mev_s: float           # events / (advance time - render time): simulator alone

    def lines(self) -> list[str]:
        return [
            f"esim on {self.scene} {self.width}x{self.height}, {self.frames} frames, "
            f"median of {self.repeats} runs",
            f"  one step/frame : {self.step_ms_per_frame:7.1f} ms/frame  "
            f"{self.step_mev_s:5.2f} M ev/s",
            f"  adaptive steps : {self.advance_ms_per_frame:7.1f} ms/frame "
            f"(of which rendering {self.advance_render_ms_per_frame:.1f})  "
            f"{self.advance_mev_s:5.2f} M ev/s simulator-only, "
            f"{self.events_per_frame:,.0f} ev/frame",
        ]


class _TimedRender:
    """Log-luminance callback for ``EventSimulator.advance`` that accumulates its own time."""

    def __init__(self, scene: Any, eps: float) -> None:
        self.scene = scene
        self.eps = eps
        self.seconds = 0.0

    def __call__(self, t_us: int) -> npt.NDArray[np.float32]:
        from sim.esim import log_radiance

        t0 = time.perf_counter()
        out = log_radiance(self.scene.luminance_at(int(t_us)), self.eps)
        self.seconds += time.perf_counter() - t0
        return out


def bench_esim(scene_name: str = "dev-01-normal-car", *, width: int = 346, height: int = 260,
               frames: int = 30, repeats: int = 5) -> EsimBench:
    """Time the ESIM on a hdr-dev scene (resolution overridden), excluding file I/O."""
    from sim import Scene, suite_specs
    from sim.esim import EsimConfig, EventSimulator, log_radiance

    spec = next((s for s in suite_specs("hdr-dev") if s.name == scene_name), None)
    if spec is None:
        raise ValueError(f"no hdr-dev scene named {scene_name!r}")
    spec = dataclasses.replace(spec, width_px=width, height_px=height, n_frames=frames + 1)
    scene = Scene(spec)
    cfg = EsimConfig()
    ts = spec.frame_times_us()
    logs = [log_radiance(scene.luminance_at(int(t)), cfg.log_eps) for t in ts]

    step_s: list[float] = []
    adv_s: list[float] = []
    render_s: list[float] = []
    n_step: list[int] = []
    n_adv: list[int] = []
    for r in range(repeats):
        sim = EventSimulator(width, height, cfg, rng=np.random.default_rng(r))
        sim.reset(logs[0], int(ts[0]))
        t0 = time.perf_counter()
        count = sum(len(sim.step(logs[k], int(ts[k]))) for k in range(1, len(ts)))
        step_s.append(time.perf_counter() - t0)
        n_step.append(count)

        sim = EventSimulator(width, height, cfg, rng=np.random.default_rng(r))
        sim.reset(logs[0], int(ts[0]))
        renderer = _TimedRender(scene, cfg.log_eps)
        t0 = time.perf_counter()
        count = sum(len(sim.advance(renderer, int(ts[k]))) for k in range(1, len(ts)))
        adv_s.append(time.perf_counter() - t0)
        render_s.append(renderer.seconds)
        n_adv.append(count)

    med = float(np.median(step_s))
    med_adv = float(np.median(adv_s))
    med_render = float(np.median(render_s))
    ev_step = float(np.median(n_step))
    ev_adv = float(np.median(n_adv))
    return EsimBench(
        scene=scene_name, width=width, height=height, frames=frames, repeats=repeats,
        events_per_frame=ev_adv / frames,
        step_ms_per_frame=med / frames * 1e3, step_mev_s=ev_step / med / 1e6,
        advance_ms_per_frame=med_adv / frames * 1e3,
        advance_render_ms_per_frame=med_render / frames * 1e3,
        advance_mev_s=ev_adv / max(med_adv - med_render, 1e-9) / 1e6,
    )
