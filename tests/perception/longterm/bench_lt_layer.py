"""Cost of the long-term layer at 640x480 (a measurement script, not a test: pytest does not
collect it). Run: ``.venv/bin/python tests/perception/longterm/bench_lt_layer.py [--threads N]``.

* per frame when not re-detecting: ``LongTermTracker.update`` around a local tracker that costs
  nothing (it replays the true box), so the time is the layer's own: CME (downscale, GFTT, LK,
  RANSAC) + verification + gating + memory;
* one re-detection pass: ``update`` while searching (after the switcher's patience, with the local
  tracker on background) on frames without the target (every candidate is scored and none is
  accepted: the worst case), memory full, with and without an event packet (20k uniformly spread
  events) for the blob source.

Median (and p90) over repeated runs; OpenCV's thread count is set explicitly (1 by default).
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np
import numpy.typing as npt
from lt_synth import background, blocky, noisy, paste  # the script's folder is on sys.path

from perception.events import EventPacket, make_events
from perception.tracking.longterm import LongTermTracker
from perception.types import BoxPx, Frame, Modality, Observation, TrackResult, TrackState

W, H, SIZE = 640, 480, 32


class Replay:
    """A free local tracker: returns the box it is told."""

    name = "replay"

    def __init__(self) -> None:
        self.box = BoxPx(0.0, 0.0, 1.0, 1.0)
        self.score = 1.0

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.box = box

    def update(self, obs: Observation) -> TrackResult:
        return TrackResult(obs.t_us, self.box, self.score, TrackState.TRACKING)


def _stats(ms: list[float]) -> str:
    q = statistics.quantiles(ms, n=10)
    return f"median {statistics.median(ms):6.2f} ms  p90 {q[-1]:6.2f} ms  (n={len(ms)})"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--passes", type=int, default=40)
    parser.add_argument("--verifier", choices=("ncc", "net"), default="ncc",
                        help="net: the shipped learned verifier (torch on --threads threads)")
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    rng = np.random.default_rng(0)
    world = background(W + 200, H + 200, seed=1)
    tex = blocky(SIZE, 2)

    def view(i: int, with_target: bool) -> tuple[npt.NDArray[np.uint8], BoxPx]:
        cx, cy = 100 + round(3 * np.sin(i / 5)), 100 + round(2 * np.cos(i / 7))  # camera shake
        tx, ty = 300 + i % 100, 240
        img = paste(world, tex, tx, ty) if with_target else world
        return noisy(np.ascontiguousarray(img[cy:cy + H, cx:cx + W]), rng), BoxPx(
            float(tx - cx), float(ty - cy), SIZE, SIZE)

    def obs(i: int, img: npt.NDArray[np.uint8], events: EventPacket | None = None) -> Observation:
        t = i * 33_333
        bgr = np.asarray(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
        return Observation(t, Frame(t, bgr, Modality.RGB), events)

    local = Replay()
    if args.verifier == "net":
        import torch

        from flightsvc.trackers import shipped_verifier
        from perception.tracking.longterm.verifier_net import NetVerifier

        torch.set_num_threads(args.threads)
        net = shipped_verifier()
        assert net is not None, "no shipped verifier weights"
        lt = LongTermTracker(local, verifier=NetVerifier(net))
    else:
        lt = LongTermTracker(local)
    img, box = view(0, True)
    lt.initialize(obs(0, img), box)
    tracking: list[float] = []
    phases: dict[str, list[float]] = {}
    frames = [view(i, True) for i in range(1, args.frames + 1)]
    for i, (img, box) in enumerate(frames, start=1):
        local.box = box
        o = obs(i, img)
        t0 = time.perf_counter()
        r = lt.update(o)
        tracking.append((time.perf_counter() - t0) * 1e3)
        assert r.state is TrackState.TRACKING, (i, r)
        for name, ms in lt.last_phase_ms.items():
            phases.setdefault(name, []).append(ms)
    print(f"verifier {lt.verifier.name}, cv2 threads {cv2.getNumThreads()}, frames {W}x{H} BGR, "
          f"target {SIZE}px, memory {len(lt._memory)}")
    print(f"not re-detecting, whole update (local tracker free): {_stats(tracking[10:])}")
    for name, values in phases.items():
        print(f"    {name:8s} {_stats(values[10:])}")

    empty = [view(i, False)[0] for i in range(args.passes)]
    n_ev = 20_000
    ev = make_events(np.sort(rng.integers(0, 33_333, n_ev)), rng.integers(0, W, n_ev),
                     rng.integers(0, H, n_ev), rng.choice([-1, 1], n_ev))
    packet = EventPacket(ev, W, H, 0, 33_333)
    local.box = BoxPx(20.0, 20.0, SIZE, SIZE)  # the local tracker now sits on background, unsure
    local.score = 0.05
    i = args.frames
    for label, events in (("frames only", None), ("with 20k events", packet)):
        passes: list[float] = []
        search: list[float] = []
        for img in empty:
            i += 1
            t0 = time.perf_counter()
            r = lt.update(obs(i, img, events))
            elapsed = (time.perf_counter() - t0) * 1e3
            assert r.state in (TrackState.COASTING, TrackState.LOST), (i, r)
            if "redetect" in lt.last_phase_ms:  # after the switcher's patience: a pass per frame
                passes.append(elapsed)
                search.append(lt.last_phase_ms["redetect"])
        print(f"re-detection pass ({label}): whole update {_stats(passes)}; redetect phase {_stats(search)}")


if __name__ == "__main__":
    main()
