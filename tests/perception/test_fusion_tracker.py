"""Fusion tracker (ED-DCFNet-style), its net and the UDT training step, on synthetic sequences."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from perception.boxes import iou
from perception.events import EventPacket, make_events
from perception.tracking.base import Tracker
from perception.tracking.fusion import FusionConfig, FusionTracker, TrackerMode
from perception.tracking.fusion_net import FastLRN, FusionNet
from perception.tracking.train_udt import (
    UDTConfig,
    augment_triplets,
    consistency_loss,
    make_optimizer,
    smoke_train,
    toy_triplets,
    train_step,
)
from perception.types import BoxPx, Frame, Modality, Observation, TrackState

W, H, SIDE, DT_US = 192, 144, 24, 33_333


def _texture(rng: np.random.Generator, h: int, w: int, cell: int) -> np.ndarray:
    return cv2.resize(rng.random((max(2, h // cell), max(2, w // cell))), (w, h),
                      interpolation=cv2.INTER_CUBIC)


def _sequence(n: int = 60, speed: float = 2.0, seed: int = 0, with_events: bool = True,
              ) -> tuple[list[Observation], list[BoxPx]]:
    """Textured square moving ~``speed`` px/frame over a textured background, with events from
    thresholded log-frame differences (a one-step ESIM: ``floor(|ΔL| / C)`` events per pixel at
    random times inside the frame interval)."""
    rng = np.random.default_rng(seed)
    bg = 0.3 + 0.4 * _texture(rng, H, W, 8)
    tgt = np.where(rng.random((8, 8)) > 0.5, 0.9, 0.1)
    tgt = cv2.resize(tgt, (SIDE, SIDE), interpolation=cv2.INTER_NEAREST)
    obs: list[Observation] = []
    boxes: list[BoxPx] = []
    prev_log = None
    for k in range(n):
        x = round(20.0 + speed * k)
        y = round(50.0 + 10.0 * np.sin(k / 10.0))
        img = bg.copy()
        img[y:y + SIDE, x:x + SIDE] = tgt
        boxes.append(BoxPx(x, y, SIDE, SIDE))
        log_img = np.log(img + 1e-3)
        t1 = k * DT_US
        packet = None
        if with_events:
            t0 = max(0, t1 - DT_US)
            if prev_log is None:
                ev = make_events([], [], [], [])
            else:
                diff = log_img - prev_log
                counts = np.floor(np.abs(diff) / 0.15).astype(np.int64)
                ys, xs = np.nonzero(counts)
                reps = counts[ys, xs]
                ys, xs = np.repeat(ys, reps), np.repeat(xs, reps)
                ts = np.sort(rng.integers(t0, t1, ys.size))
                order = rng.permutation(ys.size)
                ev = make_events(ts, xs[order], ys[order], np.sign(diff[ys[order], xs[order]]))
            packet = EventPacket(ev, W, H, t0, t1 if prev_log is not None else t0)
        prev_log = log_img
        frame = Frame(t1, (img * 255).astype(np.uint8), Modality.GRAY)
        obs.append(Observation(t1, frame, packet))
    return obs, boxes


def _run(tracker: Tracker, obs: list[Observation], boxes: list[BoxPx]) -> np.ndarray:
    tracker.initialize(obs[0], boxes[0])
    ious = []
    for o, b in zip(obs[1:], boxes[1:], strict=True):
        res = tracker.update(o)
        ious.append(0.0 if res.box is None else iou(res.box, b))
    return np.array(ious)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.mark.parametrize("mode", ["frames", "combined"])
def test_follows_moving_square(mode: TrackerMode) -> None:
    obs, boxes = _sequence()
    tracker = FusionTracker(FusionConfig(mode=mode))
    ious = _run(tracker, obs, boxes)
    assert (ious > 0.5).mean() >= 0.9
    assert tracker.confidence.psr > 5.0


@pytest.mark.parametrize("mode", ["combined", "combined*"])
def test_frames_only_input_in_combined_mode(mode: TrackerMode) -> None:
    obs, boxes = _sequence(with_events=False)
    tracker = FusionTracker(FusionConfig(mode=mode))
    ious = _run(tracker, obs, boxes)
    assert (ious > 0.5).mean() >= 0.9


def test_results_carry_confidence_and_state() -> None:
    obs, boxes = _sequence(n=12)
    tracker = FusionTracker()
    tracker.initialize(obs[0], boxes[0])
    res = tracker.update(obs[1])
    assert res.state is TrackState.TRACKING
    assert res.score == pytest.approx(tracker.confidence.peak)
    assert res.t_us == obs[1].t_us
    # A frame of pure noise: low confidence -> COASTING, the box stays put.
    noise = np.random.default_rng(9).integers(0, 256, (H, W), dtype=np.uint8)
    frozen = tracker.update(Observation(obs[2].t_us, Frame(obs[2].t_us, noise, Modality.GRAY)))
    assert frozen.state is TrackState.COASTING
    assert frozen.box == res.box


def test_does_not_mutate_observation() -> None:
    obs, boxes = _sequence(n=4)
    for o in obs:
        assert o.frame is not None and o.events is not None
        o.frame.image.flags.writeable = False
        o.events.events.flags.writeable = False
    _run(FusionTracker(), obs, boxes)


def test_update_before_initialize_raises() -> None:
    obs, _ = _sequence(n=2)
    with pytest.raises(RuntimeError, match="before initialize"):
        FusionTracker().update(obs[1])


def test_satisfies_protocol_and_is_deterministic() -> None:
    obs, boxes = _sequence(n=10)
    a, b = FusionTracker(), FusionTracker()
    assert isinstance(a, Tracker)
    np.testing.assert_array_equal(_run(a, obs, boxes), _run(b, obs, boxes))


def test_net_shapes_and_size() -> None:
    net = FusionNet()
    assert net.num_parameters() == 18_816
    with torch.inference_mode():
        out = net(torch.zeros(2, 1, 96, 96), torch.zeros(2, 5, 96, 96))
    assert out.frames is not None and out.events is not None
    assert out.frames.shape == (2, 16, 48, 48)
    assert not out.events.any()  # zero biases at init: no events -> no event features


def test_fast_lrn_matches_torch() -> None:
    x = torch.randn(2, 16, 12, 12, generator=torch.Generator().manual_seed(0)) * 50.0
    ref = torch.nn.LocalResponseNorm(5, alpha=1e-4, beta=0.75, k=1.0)(x)
    torch.testing.assert_close(FastLRN(16)(x), ref, rtol=1e-5, atol=1e-5)


def test_smoke_training_reduces_loss() -> None:
    frames, voxels = toy_triplets(np.random.default_rng(0), 4, size=64)
    net = FusionNet(seed=1)
    before = float(consistency_loss(net, torch.from_numpy(frames), torch.from_numpy(voxels)).total.detach())
    losses = smoke_train(net, frames, voxels, iterations=4, seed=0)
    after = float(consistency_loss(net, torch.from_numpy(frames), torch.from_numpy(voxels)).total.detach())
    assert losses[0] == pytest.approx(before, rel=1e-4)
    assert after < before
    assert smoke_train(FusionNet(seed=1), frames, voxels, iterations=4, seed=0) == losses


def test_batched_forward_matches_per_branch_reference() -> None:
    net = FusionNet(seed=2)
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=gen))  # non-zero biases too
        frames = torch.randn(3, 1, 64, 64, generator=gen)
        voxels = torch.randn(3, 5, 64, 64, generator=gen)
        for f, v in ((frames, voxels), (frames, None), (None, voxels)):
            got = net(f, v, 0.3)
            ref = net.forward_reference(f, v, 0.3)
            for a, b in ((got.frames, ref.frames), (got.events, ref.events)):
                assert (a is None) == (b is None)
                if a is not None and b is not None:
                    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_scale_schedule_is_symmetric() -> None:
    tracker = FusionTracker(FusionConfig(scale_schedule="alternate", scale_interval=3))
    obs, boxes = _sequence(n=2)
    tracker.initialize(obs[0], boxes[0])
    state = tracker._state
    assert state is not None
    searched = []
    for step in range(12):
        state.steps = step
        searched.append(tracker._scale_ids(state))
    assert searched[0] == [0, 1] and searched[3] == [1, 2]  # down, then up
    assert all(ids == [1] for k, ids in enumerate(searched) if k % 3)
    assert tracker._levels[0][0] * tracker._levels[2][0] == pytest.approx(1.0)
    assert tracker._levels[1] == (1.0, 1.0)
    assert all(sx == sy for sx, sy in tracker._levels)
    assert tracker._penalties[0] == tracker._penalties[2] < tracker._penalties[1] == 1.0


def test_events_only_steps_in_combined_mode_fall_back_to_the_event_model() -> None:
    obs, boxes = _sequence(n=30)
    tracker = FusionTracker(FusionConfig(mode="combined"))
    tracker.initialize(obs[0], boxes[0])
    for o in obs[1:20]:
        tracker.update(o)
    ious = []
    for o, b in zip(obs[20:], boxes[20:], strict=True):
        res = tracker.update(Observation(o.t_us, None, o.events))
        assert res.box is not None
        ious.append(iou(res.box, b))
    assert np.mean(ious) > 0.5


def _boxes(config: FusionConfig, obs: list[Observation], first: BoxPx) -> list[tuple[float, ...]]:
    tracker = FusionTracker(config)
    tracker.initialize(obs[0], first)
    out = []
    for o in obs[1:]:
        box = tracker.update(o).box
        assert box is not None
        out.append((box.x, box.y, box.w, box.h))
    return out


def test_thermal_frames_are_not_fused_with_visible_band_events_unless_asked() -> None:
    obs, boxes = _sequence(n=20)
    ir = [Observation(o.t_us, Frame(o.frame.t_us, o.frame.image, Modality.IR), o.events)
          for o in obs if o.frame is not None]
    frames_only = _boxes(FusionConfig(mode="frames"), ir, boxes[0])
    assert _boxes(FusionConfig(mode="combined"), ir, boxes[0]) == frames_only
    assert _boxes(FusionConfig(mode="combined", ir_events=True), ir, boxes[0]) != frames_only
    # Gray (visible) frames are fused with the events as before.
    visible = _boxes(FusionConfig(mode="combined"), obs, boxes[0])
    assert visible != _boxes(FusionConfig(mode="frames"), obs, boxes[0])


@pytest.mark.slow
def test_trained_net_beats_random_net_on_held_out_consistency() -> None:
    train_f, train_v = toy_triplets(np.random.default_rng(0), 32, size=96)
    test_f, test_v = toy_triplets(np.random.default_rng(1), 16, size=96)

    def held_out(net: FusionNet) -> float:
        with torch.no_grad():
            return float(consistency_loss(net, torch.from_numpy(test_f), torch.from_numpy(test_v)).total)

    net = FusionNet(seed=0)
    random_loss = held_out(net)
    opt = make_optimizer(net)
    rng = np.random.default_rng(0)
    for _ in range(40):
        idx = rng.choice(32, 8, replace=False)
        train_step(net, opt, train_f[idx], train_v[idx], rng=rng)
    net.eval()
    assert held_out(net) < 0.8 * random_loss


def test_bench_smoke() -> None:
    from flightsvc.lab.bench_tracker import BenchConfig, format_report, run_tracker_bench

    cfg = BenchConfig(width=320, height=240, n_updates=4, warmup=1, events_per_s=2e5,
                      trackers=("fusion", "kcf"), options={"crop_px": 48})
    report = run_tracker_bench(cfg)
    assert [t.name for t in report.timings] == ["fusion", "kcf"]
    assert all(t.n == 4 and t.p99_ms >= t.p50_ms > 0 for t in report.timings)
    assert report.events_per_s == pytest.approx(2e5, rel=0.05)
    assert "with crop_px=48" in format_report(report)
    with pytest.raises(ValueError, match="crop_px"):  # checked by the registry before any timing
        run_tracker_bench(BenchConfig(trackers=("fusion",), options={"crop_px": 2}))


def test_bench_stream_starts_with_the_motion_an_event_camera_would_have_seen() -> None:
    """The bench's first packet holds the target's edges (not noise alone): an events-only
    tracker initialised on it has something to learn, as after a real tracking command."""
    from flightsvc.lab.bench_tracker import BenchConfig, _Stream

    cfg = BenchConfig(width=320, height=240, events_per_s=0.0)  # signal events only
    obs, box = _Stream(cfg).step(0)
    ev = obs.events
    assert ev is not None and ev.events.size > 0
    inside = ((ev.events["x"] >= box.x - 4) & (ev.events["x"] < box.x + box.w + 4)
              & (ev.events["y"] >= box.y - 4) & (ev.events["y"] < box.y + box.h + 4))
    assert inside.mean() > 0.9


def test_an_empty_event_window_is_not_learned_even_by_a_net_with_biases() -> None:
    """A first packet without events (as in every recorded sequence) gives the event branch no
    template, even where a net's biases would turn zero voxels into features; the events-only
    tracker learns at the first packet with events and then follows the target."""
    from perception.tracking.fusion_net import NetConfig

    net = FusionNet(NetConfig(), seed=0).eval()
    with torch.no_grad():
        for name, param in net.named_parameters():
            if name.endswith(".bias"):
                param.fill_(0.05)
        assert float(net(None, torch.zeros(1, 5, 64, 64)).events.abs().max()) > 0.0  # type: ignore[union-attr]
    obs, boxes = _sequence(n=40)
    assert obs[0].events is not None and obs[0].events.events.size == 0
    tracker = FusionTracker(FusionConfig(mode="events"), net=net)
    tracker.initialize(obs[0], boxes[0])
    assert tracker._state is not None and "events" not in tracker._state.models
    first = tracker.update(obs[1])
    assert first.state is TrackState.COASTING and "events" in tracker._state.models
    ious = [iou(r.box, b) if (r := tracker.update(o)).box is not None else 0.0
            for o, b in zip(obs[2:], boxes[2:], strict=True)]
    assert np.mean(ious) > 0.5


def test_augmentations() -> None:
    frames, voxels = toy_triplets(np.random.default_rng(3), 2, size=32)
    frames.flags.writeable = False
    voxels.flags.writeable = False
    rng = np.random.default_rng(0)
    only = {"p_reverse": 0.0, "p_flip_polarity": 0.0, "p_random_order": 0.0, "p_fast_back": 0.0}
    fr, vx = augment_triplets(frames, voxels, rng, UDTConfig(**{**only, "p_reverse": 1.0}))
    np.testing.assert_array_equal(fr, frames[:, ::-1])
    np.testing.assert_array_equal(vx, -voxels[:, ::-1, ::-1])  # reversed order, time-reversed voxels
    fr, vx = augment_triplets(frames, voxels, rng, UDTConfig(**{**only, "p_flip_polarity": 1.0}))
    np.testing.assert_array_equal(vx, -voxels)
    fr, vx = augment_triplets(frames, voxels, rng, UDTConfig(**{**only, "p_fast_back": 1.0}))
    np.testing.assert_array_equal(fr[:, 2], frames[:, 0])
    np.testing.assert_array_equal(vx[:, 2], voxels[:, 0])
    fr, _ = augment_triplets(frames, voxels, rng, UDTConfig(**{**only, "p_random_order": 1.0}))
    np.testing.assert_array_equal(fr[:, [1, 2]], frames[:, [2, 1]])


def test_response_fusion_follows_and_survives_black_frames() -> None:
    """``fusion="responses"``: with the frames blacked out after a few steps (harsh light), the
    frame branch's flat response gets ~no weight and the events carry the track."""
    obs, boxes = _sequence()
    dark = [o if k < 5 else Observation(o.t_us, Frame(o.t_us, np.zeros((H, W), np.uint8),
                                                      Modality.GRAY), o.events)
            for k, o in enumerate(obs)]
    ious = _run(FusionTracker(FusionConfig(fusion="responses")), dark, boxes)
    assert (ious > 0.5).mean() >= 0.8
    normal = _run(FusionTracker(FusionConfig(fusion="responses")), obs, boxes)
    assert (normal > 0.5).mean() >= 0.9


def test_min_window_floor_widens_the_search_for_small_targets() -> None:
    tracker = FusionTracker(FusionConfig(min_window_px=48.0))
    obs, _ = _sequence(n=3)
    tracker.initialize(obs[0], BoxPx(60, 60, 6, 6))
    st = tracker._state
    assert st is not None
    (x0, y0, ww, wh), = tracker._windows(st, [(1.0, 1.0)])
    assert (ww, wh) == (48.0, 48.0)
    assert (x0 + ww / 2, y0 + wh / 2) == (63.0, 63.0)
    res = tracker.update(obs[1])
    assert res.box is not None and res.box.w == pytest.approx(6.0, rel=0.1)  # the box keeps its size


def test_bias_free_net_gives_no_features_without_input() -> None:
    """``NetConfig(bias=False)``: an empty voxel crop gives exactly zero event features, and the
    random init equals the biased net's (its biases start at zero)."""
    from perception.tracking.fusion_net import NetConfig
    from perception.tracking.weights import dumps_weights, loads_weights

    free, biased = FusionNet(NetConfig(bias=False), seed=3), FusionNet(NetConfig(), seed=3)
    assert not any(name.endswith(".bias") for name, _ in free.named_parameters())
    frames = torch.rand(2, 1, 64, 64) - 0.5
    voxels = torch.randn(2, 5, 64, 64)
    with torch.no_grad():
        assert float(free(frames, torch.zeros_like(voxels)).events.abs().max()) == 0.0  # type: ignore[union-attr]
        a, b = free(frames, voxels), biased(frames, voxels)
    assert torch.equal(a.frames, b.frames) and torch.equal(a.events, b.events)  # type: ignore[arg-type]
    assert loads_weights(dumps_weights(free, {})).net.config.bias is False


def test_high_confidence_update_keeps_the_frame_model_through_an_occlusion() -> None:
    """``update_ratio`` (response fusion): a step whose frame peak falls well below the frame
    branch's running mean (half the target painted over with the image's mean grey; the events
    still see it) does not learn the frame model; without the gate the occluder is blended in."""
    obs, boxes = _sequence(n=12)
    b = boxes[10]
    img = obs[10].frame.image.copy()
    img[int(b.y):int(b.y + b.h / 2), int(b.x):int(b.x + b.w)] = int(img.mean())
    occluded = Observation(obs[10].t_us, Frame(obs[10].t_us, img, Modality.GRAY), obs[10].events)
    changed = {}
    for ratio in (0.0, 0.7):
        tracker = FusionTracker(FusionConfig(fusion="responses", update_ratio=ratio))
        tracker.initialize(obs[0], boxes[0])
        for o in obs[1:10]:
            tracker.update(o)
        st = tracker._state
        assert st is not None and st.peak_n["frames"] >= 8  # the clean steps learnt
        before = st.models["frames"].zf.clone()
        assert tracker.update(occluded).state is TrackState.TRACKING
        changed[ratio] = not torch.equal(before, st.models["frames"].zf)
    assert changed == {0.0: True, 0.7: False}


def test_aspect_search_follows_a_target_that_changes_shape() -> None:
    """``aspect_step``: a textured target stretched from 24x24 to 36x16 px (constant area, as a
    turning car's box) over 90 frames; the aspect levels follow it, the plain pyramid keeps the
    square box."""
    rng = np.random.default_rng(4)
    bg = 0.3 + 0.4 * _texture(rng, H, W, 8)
    tgt = np.where(rng.random((8, 8)) > 0.5, 0.9, 0.1)
    obs, boxes = [], []
    for k in range(90):
        a = (36 / 16) ** (min(k, 60) / 60)  # width / height, 1 -> 2.25 over 60 frames, then held
        w, h = round(24 * math.sqrt(a)), round(24 / math.sqrt(a))
        x, y = round(96 - w / 2), round(72 - h / 2)
        img = bg.copy()
        img[y:y + h, x:x + w] = cv2.resize(tgt, (w, h), interpolation=cv2.INTER_NEAREST)
        t = k * DT_US
        obs.append(Observation(t, Frame(t, (img * 255).astype(np.uint8), Modality.GRAY), None))
        boxes.append(BoxPx(x, y, w, h))
    aspects = {}
    for step in (1.0, 1.1):
        tracker = FusionTracker(FusionConfig(mode="frames", aspect_step=step))
        ious = _run(tracker, obs, boxes)
        st = tracker._state
        assert st is not None
        aspects[step] = (st.w / st.h, ious[-10:].mean())
    assert aspects[1.0][0] == pytest.approx(1.0, abs=0.05)
    assert aspects[1.1][0] > 1.4  # the true aspect is 2.25; each direction is tried every 12th update
    assert aspects[1.1][1] > aspects[1.0][1] + 0.1
