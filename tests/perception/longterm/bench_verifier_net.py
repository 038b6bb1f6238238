"""Cost of one verification with the dual-input verifier vs the NCC one (a measurement script, not
a test: pytest does not collect it). Run:
``.venv/bin/python tests/perception/longterm/bench_verifier_net.py [--weights FILE] [--size 640x480]``.

A clutter frame with a 32 px blocky target, ``clip_len`` frames observed with a packet of
``--events`` events per frame (uniform over the sensor, plus the target's edges), the net verifier
initialised on the target (the head fit) and shown one more frame. Timed (median and p90 of
``--repeats`` calls, one torch and one OpenCV thread): ``score`` of 1 box (the per-frame check of
the tracker's box) and of 6 boxes (a re-detection pass: top 5 + the prior), with events and
frames-only; ``initialize`` (sampling, lookalike search, features, head fit) and ``learn``; the NCC
verifier on the same boxes with a full 8-sample memory.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch
from lt_synth import background, blocky, noisy, paste  # the script's folder is on sys.path

from perception.events import EventPacket, make_events
from perception.tracking.longterm.updater import context_box, make_sample
from perception.tracking.longterm.verifier import NCCVerifier
from perception.tracking.longterm.verifier_net import NetVerifier, VerifierNet, loads_verifier
from perception.types import BoxPx

US = 33_333


def _timed(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    return statistics.median(times), times[int(0.9 * (len(times) - 1))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, help="verifier weights (default: the seeded random init)")
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--events", type=int, default=20_000, help="events per frame (default 20000)")
    ap.add_argument("--repeats", type=int, default=100)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    width, height = (int(v) for v in args.size.split("x"))
    net = loads_verifier(args.weights.read_bytes()).net if args.weights else VerifierNet(seed=0)
    rng = np.random.default_rng(0)
    bg, tpl = background(width, height, seed=1), blocky(32, 2)
    frames, packets = [], []
    for k in range(net.config.clip_len + 1):
        frames.append(noisy(paste(bg, tpl, width // 2 + 2 * k, height // 2), rng))
        t = np.sort(rng.integers(k * US, (k + 1) * US, size=args.events))
        ev = make_events(t, rng.integers(0, width, t.size), rng.integers(0, height, t.size),
                         rng.choice([-1, 1], t.size))
        packets.append(EventPacket(ev, width, height, k * US, (k + 1) * US))
    n = len(frames) - 1
    box = BoxPx(width // 2 + 2.0 * n, height // 2, 32.0, 32.0)
    boxes = [context_box(BoxPx(box.x + dx, box.y, box.w, box.h)) for dx in (0, 60, -60, 120, -120, 180)]
    print(f"{width}x{height}, {args.events} events/frame, {sum(p.numel() for p in net.parameters())} "
          f"parameters; ms median / p90 of {args.repeats}")
    for events in (True, False):
        v = NetVerifier(net)
        for k in range(n):
            v.observe(frames[k], packets[k] if events else None)
        init = _timed(lambda v=v: v.initialize(frames[n - 1], box), max(5, args.repeats // 10))
        learn = _timed(lambda v=v: v.learn(frames[n - 1], box), max(5, args.repeats // 10))
        v.observe(frames[n], packets[n] if events else None)
        one = _timed(lambda v=v: v.score(frames[n], boxes[:1], ()), args.repeats)
        six = _timed(lambda v=v: v.score(frames[n], boxes, ()), args.repeats)
        mode = "frames+events" if events else "frames only"
        print(f"net {mode:>13}: score 1 box {one[0]:.2f} / {one[1]:.2f}, "
              f"6 boxes {six[0]:.2f} / {six[1]:.2f}, initialize {init[0]:.1f} / {init[1]:.1f}, "
              f"learn {learn[0]:.1f} / {learn[1]:.1f}")
    ncc = NCCVerifier()
    memory = [s for k in range(8) if (s := make_sample(frames[min(k, n)], box, k * US)) is not None]
    one = _timed(lambda: ncc.score(frames[n], boxes[:1], memory), args.repeats)
    six = _timed(lambda: ncc.score(frames[n], boxes, memory), args.repeats)
    print(f"ncc ({len(memory)} samples): score 1 box {one[0]:.2f} / {one[1]:.2f}, "
          f"6 boxes {six[0]:.2f} / {six[1]:.2f}")


if __name__ == "__main__":
    main()
