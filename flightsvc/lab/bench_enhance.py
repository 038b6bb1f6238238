"""``flightsvc bench enhance``: what the search-region enhancement adds per frame.

The tracker bench's synthetic stream (:mod:`flightsvc.lab.bench_tracker`: 640x480 BGR, ~1 M ev/s,
a textured target on a Lissajous path) with a share of the frames badly exposed: in bursts of
``burst`` frames (linear light times 1/50, 8 bits), placed so that ``degraded`` of all frames are
degraded and the window before each burst holds good frames. The enhancer follows the true box
(the tracker's search region) and is timed alone, one thread, per frame: the visibility check on
every frame, the alignment and repair on the degraded ones. Reported: mean and p50 over all
frames, p50 and p99 over the degraded frames, how many were repaired; medians over ``repeats``
runs.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from flightsvc.lab.bench_tracker import BenchConfig, _Stream
from perception.enhance import EnhanceConfig, RegionEnhancer
from perception.enhance.unet import EnhanceNet
from perception.types import Observation

__all__ = ["EnhanceBench", "run_enhance_bench"]


@dataclass(frozen=True, slots=True)
class EnhanceBench:
    """One method's timings (ms), medians over the repeats."""

    method: str
    frames: int
    degraded: int
    repaired: float
    mean_all_ms: float
    p50_all_ms: float
    p50_degraded_ms: float
    p99_degraded_ms: float

    def line(self) -> str:
        return (f"  {self.method:<10} all frames mean {self.mean_all_ms:5.2f} ms "
                f"p50 {self.p50_all_ms:5.2f} ms | "
                f"degraded p50 {self.p50_degraded_ms:5.2f} ms p99 {self.p99_degraded_ms:5.2f} ms | "
                f"repaired {self.repaired:.0f} of {self.degraded}")


def _darken(obs: Observation) -> Observation:
    assert obs.frame is not None
    lin = (obs.frame.image.astype(np.float32) / 255.0) ** 2.2 / 50.0
    img = np.clip(lin ** (1 / 2.2) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return dataclasses.replace(obs, frame=dataclasses.replace(obs.frame, image=img))


def _schedule(n: int, share: float, burst: int) -> np.ndarray:
    """Degraded frame flags: bursts of ``burst`` spread evenly, ``share`` of ``n`` in all, none in
    the first ten frames (the window fills first)."""
    flags = np.zeros(n, bool)
    period = max(burst + 1, round(burst / share))
    for start in range(10, n - burst, period):
        flags[start:start + burst] = True
    return flags


def _median(values: list[float]) -> float:
    return float(np.median(values))


def run_enhance_bench(methods: dict[str, EnhanceNet | None], *, frames: int = 300, degraded: float = 0.3,
                      burst: int = 3, repeats: int = 3, seed: int = 0) -> list[EnhanceBench]:
    """Time each method (``"classical"`` needs no net, ``"unet"`` its net) as the module says."""
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    cfg = dataclasses.replace(BenchConfig(), seed=seed)
    stream = _Stream(cfg)
    flags = _schedule(frames, degraded, burst)
    steps = []
    for k in range(frames):
        obs, box = stream.step(k)
        steps.append((_darken(obs) if flags[k] else obs, box))
    out = []
    for method, net in methods.items():
        runs = []
        for _ in range(repeats):
            enh = RegionEnhancer(EnhanceConfig(method=method), net)  # type: ignore[arg-type]
            times = np.empty(frames)
            for k, (obs, box) in enumerate(steps):
                t0 = time.perf_counter()
                enh(obs, box)
                times[k] = (time.perf_counter() - t0) * 1e3
            runs.append((times, enh.enhanced_frames))
        timed = [t for t, _ in runs]
        out.append(EnhanceBench(
            method, frames, int(flags.sum()), float(np.median([r for _, r in runs])),
            _median([t[10:].mean() for t in timed]), _median([np.percentile(t[10:], 50) for t in timed]),
            _median([np.percentile(t[flags], 50) for t in timed]),
            _median([np.percentile(t[flags], 99) for t in timed])))
    return out
