"""The dual-input verifier net (perception.tracking.longterm.verifier_net): shapes, the frames-only
path, seeding, the weights file and the Verifier protocol."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from lt_synth import background, blocky, disappearing_target, noisy, observation, paste

from perception.events import EventPacket, make_events
from perception.tracking.fusion_net import FusionNet
from perception.tracking.longterm import LongTermTracker
from perception.tracking.longterm.updater import context_box
from perception.tracking.longterm.verifier import NCCVerifier, ObservesFrames, Verifier
from perception.tracking.longterm.verifier_net import (
    VERIFIER_FORMAT,
    NetVerifier,
    NetVerifierConfig,
    VerifierNet,
    VerifierNetConfig,
    clip_input,
    crop_clip,
    dumps_verifier,
    loads_verifier,
    lookalike_boxes,
    negative_boxes,
    positive_boxes,
)
from perception.tracking.opencv import OpenCVTracker
from perception.tracking.weights import WeightsError, dumps_weights
from perception.types import BoxPx, TrackState

W, H, US = 160, 120, 33_333


def _events(prev: np.ndarray, cur: np.ndarray, k: int, rng: np.random.Generator) -> EventPacket:
    """Events where the frame changed by more than 20 grey levels, spread over ``[t_{k-1}, t_k)``."""
    diff = cur.astype(np.int16) - prev.astype(np.int16)
    y, x = np.nonzero(np.abs(diff) > 20)
    t = np.sort(rng.integers((k - 1) * US, k * US, size=x.size))
    return EventPacket(make_events(t, x, y, np.sign(diff[y, x])), W, H, (k - 1) * US, k * US)


def _scene(n: int = 6, seed: int = 0) -> tuple[list[np.ndarray], list[EventPacket], list[BoxPx]]:
    """A 20 px blocky target moving right over clutter, with its events."""
    rng = np.random.default_rng(seed)
    bg, tpl = background(W, H, seed=seed), blocky(20, seed + 1)
    frames, packets, boxes = [], [], []
    for k in range(n):
        x = 40 + 3 * k
        frames.append(noisy(paste(bg, tpl, x, 50), rng))
        boxes.append(BoxPx(float(x), 50.0, 20.0, 20.0))
        packets.append(_events(frames[k - 1], frames[k], k, rng) if k else
                       EventPacket(make_events([], [], [], []), W, H, 0, 0))
    return frames, packets, boxes


@pytest.fixture(scope="module")
def net() -> VerifierNet:
    torch.set_num_threads(1)
    return VerifierNet(seed=0)


# ---------------------------------------------------------------------------- the net
def test_shapes_and_size(net: VerifierNet) -> None:
    cfg = net.config
    assert sum(p.numel() for p in net.parameters()) <= 200_000
    frames = torch.randn(3, 1, cfg.clip_len, cfg.crop_px, cfg.crop_px)
    voxels = torch.randn(3, cfg.num_bins, cfg.clip_len, cfg.crop_px, cfg.crop_px)
    with torch.no_grad():
        assert net(frames, voxels).shape == (3,)
        assert net(frames, None).shape == (3,)
        assert net.features(frames, voxels).shape == (3, cfg.embed)
    assert len(dumps_verifier(net, {})) <= 1_000_000
    with pytest.raises(ValueError, match="multiple of 8"):
        VerifierNetConfig(crop_px=30)


def test_frames_only_path_is_the_learned_no_events_map(net: VerifierNet) -> None:
    cfg = net.config
    frames = torch.randn(2, 1, cfg.clip_len, cfg.crop_px, cfg.crop_px)
    v1 = torch.randn(2, cfg.num_bins, cfg.clip_len, cfg.crop_px, cfg.crop_px)
    with torch.no_grad():
        alone = net(frames, None)
        masked = net(frames, v1, torch.tensor([False, False]))
        other = net(frames, 3.0 * v1, torch.tensor([False, False]))
        mixed = net(frames, v1, torch.tensor([True, False]))
        with_events = net(frames, v1)
    assert torch.allclose(alone, masked, atol=1e-6) and torch.allclose(masked, other, atol=1e-6)
    assert torch.allclose(mixed[0], with_events[0], atol=1e-6)
    assert torch.allclose(mixed[1], alone[1], atol=1e-6)
    assert not torch.allclose(alone, with_events)  # the events matter when they are used


def test_seeded_init() -> None:
    a, b, c = VerifierNet(seed=3), VerifierNet(seed=3), VerifierNet(seed=4)
    assert all(torch.equal(v, b.state_dict()[k]) for k, v in a.state_dict().items())
    assert not torch.equal(a.frame_branch[0].weight, c.frame_branch[0].weight)


# ---------------------------------------------------------------------------- clips
def test_crop_clip_pads_a_short_history_and_reads_events(net: VerifierNet) -> None:
    frames, packets, boxes = _scene()
    cfg = net.config
    box = context_box(boxes[-1])
    full = list(zip(frames, packets, strict=True))
    f, v = crop_clip(full, [box, box], cfg)
    assert f.shape == (2, cfg.clip_len, cfg.crop_px, cfg.crop_px)
    assert v.shape == (2, cfg.clip_len, cfg.num_bins, cfg.crop_px, cfg.crop_px)
    assert np.abs(v).sum() > 0 and f.std() > 5
    short, sv = crop_clip(full[-2:], [box], cfg)  # two frames: the oldest is repeated, no events
    assert np.array_equal(short[0, 0], short[0, 2]) and np.array_equal(short[0, 2:], f[0, 2:])
    assert not sv[0, :2].any() and np.array_equal(sv[0, 2:], v[0, 2:])
    before = [fr.copy() for fr in frames]
    fr_in, vx_in = clip_input(f, v)
    assert fr_in.shape == (2, 1, cfg.clip_len, cfg.crop_px, cfg.crop_px)
    assert vx_in is not None and vx_in.shape == (2, cfg.num_bins, cfg.clip_len, cfg.crop_px, cfg.crop_px)
    assert abs(float(fr_in[0].mean())) < 1e-4
    assert all(np.array_equal(a, b) for a, b in zip(before, frames, strict=True))  # inputs untouched


def test_box_samplers() -> None:
    from perception.boxes import iou

    rng = np.random.default_rng(0)
    box = BoxPx(50, 40, 20, 16)
    pos = positive_boxes(box, 16, rng)
    neg = negative_boxes(box, 16, rng, W, H)
    assert len(pos) == 16 and min(iou(b, box) for b in pos) >= 0.7
    assert len(neg) == 16 and max(iou(b, box) for b in neg) < 0.3
    frames, _, boxes = _scene()
    for b in lookalike_boxes(frames[0], boxes[0], 3):
        assert iou(b, boxes[0]) < 0.3


# ---------------------------------------------------------------------------- the verifier
def test_protocols(net: VerifierNet) -> None:
    v = NetVerifier(net)
    assert isinstance(v, Verifier) and isinstance(v, ObservesFrames)
    assert isinstance(NCCVerifier(), Verifier) and not isinstance(NCCVerifier(), ObservesFrames)


def _scores(net: VerifierNet, events: bool, config: NetVerifierConfig | None = None) -> tuple[float, ...]:
    frames, packets, boxes = _scene()
    v = NetVerifier(net, config)
    for k in range(4):
        v.observe(frames[k], packets[k] if events else None)
    v.initialize(frames[3], boxes[3])
    v.observe(frames[4], packets[4] if events else None)
    v.learn(frames[4], boxes[4])
    v.observe(frames[5], packets[5] if events else None)
    off = BoxPx(110, 10, 20, 20)
    return v.score(frames[5], [context_box(boxes[5]), context_box(off), BoxPx(5, 5, 0, 0)], ())


@pytest.mark.parametrize("events", [True, False])
def test_fitted_head_prefers_the_target_and_is_deterministic(net: VerifierNet, events: bool) -> None:
    target, background_, empty = _scores(net, events)
    assert 0.0 <= background_ < target <= 1.0 and empty == 0.0
    assert _scores(net, events) == (target, background_, empty)  # same seed, same scores


def test_head_fit_reduces_its_loss(net: VerifierNet) -> None:
    frames, packets, boxes = _scene()
    v = NetVerifier(net)
    for k in range(4):
        v.observe(frames[k], packets[k])
    v.initialize(frames[3], boxes[3])
    assert v._first is not None
    x, y = v._first
    w0, b0 = net.head.weight.detach()[0], net.head.bias.detach()

    def loss(w: torch.Tensor, b: torch.Tensor) -> float:
        return float(torch.nn.functional.binary_cross_entropy_with_logits(x @ w + b, y))

    assert loss(v._w, v._b) < loss(w0, b0)


def test_other_sensor_events_are_ignored_and_unobserved_frames_are_taken(net: VerifierNet) -> None:
    frames, _packets, boxes = _scene()
    v = NetVerifier(net)
    v.observe(frames[0], EventPacket(make_events([], [], [], []), 320, 240, 0, 0))
    assert v._history[-1][1] is None
    assert v.score(frames[1], [], ()) == ()
    (s,) = v.score(frames[1], [context_box(boxes[1])], ())  # frame 1 was never observed
    assert len(v._history) == 2 and 0.0 <= s <= 1.0
    v.score(frames[1].copy(), [context_box(boxes[1])], ())  # the same image again: not a new frame
    assert len(v._history) == 2


def test_in_the_long_term_layer_without_observe(net: VerifierNet) -> None:
    seq = disappearing_target(seed=0, before=8, absent=4, after=4)
    lt = LongTermTracker(OpenCVTracker("kcf"), verifier=NetVerifier(net, NetVerifierConfig(finetune_steps=3)))
    first = seq.truth[0]
    assert first is not None
    lt.initialize(observation(0, seq.frames[0]), first)
    for i in range(1, len(seq.frames)):
        r = lt.update(observation(i, seq.frames[i]))
        assert (r.box is None) == (r.state is TrackState.LOST)


# ---------------------------------------------------------------------------- weights
def test_weights_round_trip_with_provenance(net: VerifierNet) -> None:
    prov = {"command": "flightsvc train verifier --steps 1", "seed": 0, "metrics": {"threshold": 0.5}}
    data = dumps_verifier(net, prov)
    loaded = loads_verifier(data)
    assert loaded.provenance == prov and loaded.net.config == net.config and not loaded.net.training
    assert all(torch.equal(v, loaded.net.state_dict()[k]) for k, v in net.state_dict().items())
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        meta = json.loads(np.load(io.BytesIO(zf.read("__meta__.npy"))).tobytes())
    assert meta["format"] == VERIFIER_FORMAT


def test_weights_refuse_bad_files(net: VerifierNet, tmp_path: Path) -> None:
    with pytest.raises(WeightsError, match=VERIFIER_FORMAT):
        loads_verifier(dumps_weights(FusionNet(seed=0), {}))
    data = dumps_verifier(net, {})
    with pytest.raises(WeightsError):
        loads_verifier(data[: len(data) // 2])
    with pytest.raises(WeightsError, match="empty"):
        loads_verifier(b"")
    arrays = dict(np.load(io.BytesIO(data)))
    arrays["param/head.bias"] = arrays["param/head.bias"] + 1.0
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    with pytest.raises(WeightsError, match="checksum"):
        loads_verifier(buf.getvalue())


def test_shipped_verifier_has_its_provenance() -> None:
    ref = Path(__file__).resolve().parents[3] / "perception/tracking/weights/verifier_v1.npz"
    if not ref.is_file():
        pytest.skip("no shipped verifier")
    from flightsvc.trackers import shipped_verifier

    prov = loads_verifier(ref.read_bytes()).provenance
    assert prov["command"].startswith("flightsvc train verifier")
    assert prov["data_suite"] == "hdr-train" and all(n.startswith("train-") for n in prov["sequences"])
    assert all(n.startswith("train-") for n in prov["validation_sequences"])
    assert not set(prov["validation_sequences"]) & set(prov["sequences"])
    assert 0.0 < prov["metrics"]["threshold"] < 1.0
    assert prov["metrics"]["validation"]["net"]["auc_hard"] > prov["metrics"]["validation"]["ncc"]["auc_hard"]
    assert shipped_verifier() is not None
