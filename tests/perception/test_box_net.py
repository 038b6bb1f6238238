"""The box-size net: its input, its training data and loop, its weights file, its use in the tracker."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from flightsvc.cli import main
from flightsvc.io.sequence import write_sequence
from flightsvc.lab.train import read_weights
from flightsvc.lab.train_box import (
    BoxSequence,
    BoxTrainConfig,
    box_train_specs,
    fit_box_net,
    load_real_box_sequences,
    sample_box_batch,
)
from flightsvc.trackers import make_tracker, shipped_box_net
from perception.tracking.box_net import BoxNet, BoxNetConfig, box_input
from perception.tracking.fusion import FusionConfig, FusionTracker
from perception.tracking.fusion_net import FusionNet
from perception.tracking.weights import BOX_FORMAT, WeightsError, dumps_weights, loads_weights
from perception.types import BoxPx, Frame, Modality, Observation, TrackState

S, CTX = 64, 3.0


def _blob_sequence(seed: int, n: int = 40, w: int = 160, h: int = 120) -> BoxSequence:
    """A bright rectangle on a dark noisy background, drifting and changing size frame by frame."""
    rng = np.random.default_rng(seed)
    frames = np.empty((n, h, w), dtype=np.uint8)
    boxes = np.empty((n, 4))
    bw, bh = rng.uniform(8, 20, size=2)
    for k in range(n):
        bw = float(np.clip(bw * math.exp(rng.normal(0, 0.05)), 6, 24))
        bh = float(np.clip(bh * math.exp(rng.normal(0, 0.05)), 6, 24))
        cx, cy = 80 + 15 * math.sin(k / 7 + seed), 60 + 10 * math.cos(k / 9)
        img = rng.normal(40, 6, size=(h, w))
        x0, y0 = round(cx - bw / 2), round(cy - bh / 2)
        x1, y1 = x0 + round(bw), y0 + round(bh)
        img[y0:y1, x0:x1] = 200
        frames[k] = np.clip(img, 0, 255).astype(np.uint8)
        boxes[k] = (x0, y0, x1 - x0, y1 - y0)
    return BoxSequence(frames, boxes, np.arange(n))


def _extent(crop: np.ndarray) -> tuple[float, float]:
    """Width and height (pixels) of the bright part of a crop."""
    mask = crop > 120
    return float(mask.any(axis=0).sum()), float(mask.any(axis=1).sum())


# ------------------------------------------------------------------ the net and its input
def test_box_net_shape_and_seeded_init() -> None:
    x = box_input(np.zeros((3, S, S)), np.ones((3, S, S)))
    assert x.shape == (3, 2, S, S)
    assert BoxNet(seed=1)(x).shape == (3, 4)
    a, b, c = BoxNet(seed=1).state_dict(), BoxNet(seed=1).state_dict(), BoxNet(seed=2).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


@pytest.mark.parametrize(("bad", "message"), [
    ({"crop_px": 40}, "crop_px"), ({"context": 1.0}, "context"), ({"channels": (16, 32, 32)}, "channels"),
    ({"hidden": 0}, "hidden"),
])
def test_box_net_config_rejects_bad_shapes(bad: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        BoxNetConfig(**bad)  # type: ignore[arg-type]


def test_box_input_standardises_each_crop_and_leaves_inputs_alone() -> None:
    rng = np.random.default_rng(0)
    tpl, search = rng.uniform(0, 255, (S, S)), rng.uniform(0, 60, (S, S))
    before = tpl.copy()
    x = box_input(tpl, search)
    assert np.array_equal(tpl, before)
    assert np.allclose(x.mean(dim=(2, 3)).numpy(), 0.0, atol=1e-4)
    # an offset changes nothing; a gain only through the small std floor (harsh light)
    assert torch.allclose(box_input(tpl + 50.0, search), x, atol=1e-5)
    assert torch.allclose(box_input(tpl, 3.0 * search), x, rtol=0.1, atol=1e-4)


# ------------------------------------------------------------------ training data
def test_labels_are_zero_without_jitter() -> None:
    cfg = BoxTrainConfig(template_jitter=0.0, size_jitter=0.0, pos_sd=0.0)
    _, y = sample_box_batch([_blob_sequence(0)], 16, np.random.default_rng(0), cfg, BoxNetConfig())
    assert np.allclose(y, 0.0)


def test_size_labels_match_the_target_extent_in_the_crops() -> None:
    """log(target extent in the search crop / expected extent) equals the label, and the template
    jitter shows up in the template crop the same way."""
    cfg = BoxTrainConfig(template_jitter=0.0, size_jitter=0.4, pos_sd=0.0)
    seqs = [_blob_sequence(1), _blob_sequence(2)]
    x, y = sample_box_batch(seqs, 32, np.random.default_rng(1), cfg, BoxNetConfig())
    measured = []
    for crop in x[:, 1]:
        w, h = _extent(crop)
        measured.append((math.log(w * CTX / S), math.log(h * CTX / S)))
    err = np.abs(np.array(measured) - y[:, 2:])
    assert np.median(err) < 0.08  # a pixel of rounding on a ~20 px extent
    assert np.std(y[:, 2:]) > 0.1  # the jitter really varies the size


def test_template_jitter_enters_the_label() -> None:
    """With only the template jittered, the label is the template's own log scale factor, which
    shrinks or grows the target in the template crop accordingly."""
    cfg = BoxTrainConfig(template_jitter=0.3, size_jitter=0.0, pos_sd=0.0)
    x, y = sample_box_batch([_blob_sequence(3)], 32, np.random.default_rng(2), cfg, BoxNetConfig())
    tpl_scale = []
    for crop in x[:, 0]:
        w, h = _extent(crop)
        tpl_scale.append((math.log(S / (w * CTX)), math.log(S / (h * CTX))))
    # the template box was box*exp(u), so the target fills exp(-u) of it: measured ≈ u = label
    assert np.median(np.abs(np.array(tpl_scale) - y[:, 2:])) < 0.08
    assert np.abs(y[:, 2:]).max() > 0.15


def test_sampling_is_seeded() -> None:
    cfg = BoxTrainConfig()
    seqs = [_blob_sequence(4)]
    a = sample_box_batch(seqs, 8, np.random.default_rng(5), cfg, BoxNetConfig())
    b = sample_box_batch(seqs, 8, np.random.default_rng(5), cfg, BoxNetConfig())
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_training_specs_are_training_seeds_only() -> None:
    specs = box_train_specs(BoxTrainConfig(seed_sets=3))
    assert len(specs) == 72 and len({sp.seed for sp in specs}) == 72
    assert min(sp.seed for sp in specs) >= 1000
    assert len({sp.name for sp in specs}) == 72
    with pytest.raises(ValueError, match="non-training"):
        box_train_specs(BoxTrainConfig(suite="hdr-dev"))
    with pytest.raises(ValueError, match="seed_sets"):
        BoxTrainConfig(seed_sets=1)


def test_fit_learns_the_size_of_a_blob() -> None:
    """A short run on blob sequences beats predicting "no change" on held-out blob sequences."""
    cfg = BoxTrainConfig(steps=250, batch_size=32, val_samples=256)
    train, val = [_blob_sequence(s) for s in range(6)], [_blob_sequence(s) for s in (10, 11)]
    net, facts = fit_box_net(train, val, cfg)
    err, zero = facts["validation_abs_error"], facts["validation_abs_error_zero_prediction"]
    assert err["log_w"] < 0.7 * zero["log_w"] and err["log_h"] < 0.7 * zero["log_h"]
    assert not net.training


# ------------------------------------------------------------------ weights file
def test_box_weights_round_trip_and_kind_check() -> None:
    net = BoxNet(seed=3)
    data = dumps_weights(net, {"command": "test"})
    loaded = loads_weights(data, BoxNet)
    assert loaded.provenance == {"command": "test"}
    assert loaded.net.config == net.config
    assert all(torch.equal(v, loaded.net.state_dict()[k]) for k, v in net.state_dict().items())
    with pytest.raises(WeightsError, match=BOX_FORMAT):
        loads_weights(data)  # a box-net file is not a feature-net file
    with pytest.raises(WeightsError, match="flightsvc-fusionnet"):
        loads_weights(dumps_weights(FusionNet(seed=0), {}), BoxNet)


def test_shipped_box_net_has_its_provenance() -> None:
    ref = Path(__file__).resolve().parents[2] / "perception/tracking/weights/boxnet_v1.npz"
    if not ref.is_file():
        pytest.skip("no shipped box net")
    loaded = loads_weights(ref.read_bytes(), BoxNet)
    prov = loaded.provenance
    assert prov["command"].startswith("flightsvc train boxnet")
    assert prov["data_suite"] == "hdr-train" and all("train-" in n for n in prov["sequences"])
    assert set(prov["validation_sequences"]) <= set(prov["sequences"])
    err, zero = prov["validation_abs_error"], prov["validation_abs_error_zero_prediction"]
    assert err["log_w"] < zero["log_w"] and err["log_h"] < zero["log_h"]
    assert shipped_box_net() is not None


def test_cli_train_boxnet_smoke(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "box.npz"
    assert main(["train", "boxnet", "--steps", "3", "--seed-sets", "2", "--max-sequences", "1",
                 "--out", str(out), "-q"]) == 0
    assert "validation |log size error|" in capsys.readouterr().out
    prov = loads_weights(out.read_bytes(), BoxNet).provenance
    assert prov["command"] == ("flightsvc train boxnet --steps 3 --seed 0 --seed-sets 2 --max-sequences 1 "
                               f"--out {out}")
    assert len(prov["sequences"]) == 2 and len(prov["validation_sequences"]) == 1
    with pytest.raises(WeightsError):
        read_weights(out)  # the feature-net reader refuses it


def test_real_sequences_load_gray_with_their_boxes_and_evaluation_data_is_refused(tmp_path: Path) -> None:
    blob = _blob_sequence(7, n=12)
    colour = [np.repeat(f[..., None], 3, axis=2) for f in blob.frames]
    gt = blob.boxes.copy()
    gt[3] = np.nan  # an unannotated frame is not usable
    write_sequence(tmp_path / "train" / "clip", name="clip", frames=colour,
                   timestamps_us=np.arange(12, dtype=np.int64) * 33_333, modality=Modality.RGB, fps=30.0,
                   groundtruth=gt)
    real = load_real_box_sequences([str(tmp_path / "train")], min_box_px=3.0)
    assert list(real) == ["clip"]
    seq = real["clip"]
    assert seq.frames.shape == (12, 120, 160) and seq.frames.dtype == np.uint8
    np.testing.assert_array_equal(seq.frames[0], blob.frames[0])  # gray of a gray-in-colour frame
    assert 3 not in seq.usable.tolist() and seq.usable.size == 11
    for folder in ("check", "antiuav", "otb_crossing"):
        with pytest.raises(ValueError, match="evaluation-only"):
            BoxTrainConfig(real=(str(tmp_path / folder / "x"),))
    with pytest.raises(ValueError, match="real_fraction"):
        BoxTrainConfig(real_fraction=1.5)


def test_fit_mixes_the_real_sequences_into_every_batch() -> None:
    """With ``real`` given, ``real_fraction`` of each batch comes from it: a run whose simulated
    data is empty of information (constant frames) still learns the blobs from the real share."""
    cfg = BoxTrainConfig(steps=250, batch_size=32, val_samples=256, real_fraction=0.5)
    flat = BoxSequence(np.full((40, 120, 160), 40, np.uint8), _blob_sequence(0).boxes, np.arange(40))
    val = [_blob_sequence(s) for s in (10, 11)]
    _, alone = fit_box_net([flat], val, cfg)
    _, mixed = fit_box_net([flat], val, cfg, real=[_blob_sequence(s) for s in range(6)])
    assert mixed["validation_abs_error"]["log_w"] < 0.8 * alone["validation_abs_error"]["log_w"]


def test_cli_train_boxnet_needs_a_held_out_seed_set(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["train", "boxnet", "--seed-sets", "1"])
    assert "held out" in capsys.readouterr().err


# ------------------------------------------------------------------ in the tracker
def _growing_square(n: int = 30) -> tuple[list[Observation], list[BoxPx]]:
    rng = np.random.default_rng(7)
    bg = rng.normal(60, 8, size=(120, 160))
    obs, boxes = [], []
    for k in range(n):
        side = 12 + 0.4 * k
        cx, cy = 70 + 0.8 * k, 60.0
        img = bg.copy()
        x0, y0 = round(cx - side / 2), round(cy - side / 2)
        img[y0:y0 + round(side), x0:x0 + round(side)] = 210
        frame = Frame(t_us=k * 33_333, image=np.clip(img, 0, 255).astype(np.uint8), modality=Modality.GRAY)
        obs.append(Observation(t_us=k * 33_333, frame=frame))
        boxes.append(BoxPx(x0, y0, round(side), round(side)))
    return obs, boxes


def _turning_rectangle(n: int = 40) -> tuple[list[Observation], list[BoxPx]]:
    """A bright rectangle that goes from 22x11 to 11x22 px at constant area (a car turning)."""
    rng = np.random.default_rng(8)
    bg = rng.normal(50, 8, size=(120, 160))
    obs, boxes = [], []
    for k in range(n):
        a = math.log(2.0) * (0.5 - k / (n - 1))
        w, h = round(15.6 * math.exp(a)), round(15.6 * math.exp(-a))
        x0, y0 = round(80 - w / 2), round(60 - h / 2)
        img = bg.copy()
        img[y0:y0 + h, x0:x0 + w] = 210
        frame = Frame(t_us=k * 33_333, image=np.clip(img, 0, 255).astype(np.uint8), modality=Modality.GRAY)
        obs.append(Observation(t_us=k * 33_333, frame=frame))
        boxes.append(BoxPx(x0, y0, w, h))
    return obs, boxes


def _aspect_error(boxes: list[BoxPx], gt: list[BoxPx]) -> float:
    pairs = zip(boxes, gt, strict=True)
    return float(np.mean([abs(math.log(b.w / b.h) - math.log(g.w / g.h)) for b, g in pairs]))


class _WiderNet(BoxNet):
    """A box net blind to what it sees: it always says "wider", like a net out of its domain."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tensor([[0.0, 0.0, 0.3, -0.3]]).expand(x.shape[0], 4)


def _run(tracker: FusionTracker, obs: list[Observation], init: BoxPx) -> list[BoxPx]:
    tracker.initialize(obs[0], init)
    out = [init]
    for o in obs[1:]:
        r = tracker.update(o)
        assert r.box is not None
        out.append(r.box)
    return out


def test_box_net_stays_within_its_authority() -> None:
    obs, gt = _growing_square()
    cfg = FusionConfig(mode="frames")
    plain = _run(FusionTracker(cfg), obs, gt[0])
    refined = _run(FusionTracker(cfg, box_net=BoxNet(seed=0).eval()), obs, gt[0])
    for a, b in zip(plain, refined, strict=True):
        ow, oh = math.log(b.w / a.w), math.log(b.h / a.h)
        assert abs(ow + oh) / 2 <= cfg.box_authority + 1e-9
        assert abs(ow - oh) / 2 <= cfg.box_aspect_authority + 1e-9
        assert abs(b.cx - a.cx) <= cfg.box_centre_authority * b.w + 1e-9
        assert abs(b.cy - a.cy) <= cfg.box_centre_authority * b.h + 1e-9
    assert any(abs(b.w - a.w) > 1e-6 for a, b in zip(plain, refined, strict=True))
    assert any(abs(b.cx - a.cx) > 1e-6 for a, b in zip(plain, refined, strict=True))
    size_only_cfg = dataclasses.replace(cfg, box_centre_authority=0.0)
    size_only = _run(FusionTracker(size_only_cfg, box_net=BoxNet(seed=0)), obs, gt[0])
    assert all(a.cx == pytest.approx(b.cx) and a.cy == pytest.approx(b.cy)
               for a, b in zip(plain, size_only, strict=True))
    off = _run(FusionTracker(dataclasses.replace(cfg, box_refine=False), box_net=BoxNet(seed=0)), obs, gt[0])
    assert off == plain


@pytest.fixture(scope="module")
def blob_net() -> BoxNet:
    """A box net trained briefly on growing/shrinking, drifting bright blobs."""
    net, _ = fit_box_net([_blob_sequence(s) for s in range(6)], [_blob_sequence(9)],
                         BoxTrainConfig(steps=250, batch_size=32, val_samples=64))
    return net


def test_trained_box_net_follows_a_growing_target(blob_net: BoxNet) -> None:
    """The reported box follows a square that grows by 2/3 better than the DCF's pyramid alone."""
    obs, gt = _growing_square()
    cfg = FusionConfig(mode="frames", box_authority=0.5)
    plain = _run(FusionTracker(cfg), obs, gt[0])
    refined = _run(FusionTracker(cfg, box_net=blob_net), obs, gt[0])
    err_plain = np.mean([abs(math.log(b.w / g.w)) for b, g in zip(plain[-10:], gt[-10:], strict=True)])
    err_refined = np.mean([abs(math.log(b.w / g.w)) for b, g in zip(refined[-10:], gt[-10:], strict=True)])
    assert err_refined < err_plain


def test_trained_box_net_follows_a_turning_target(blob_net: BoxNet) -> None:
    """The DCF's pyramid keeps the first box's aspect; the box net turns the reported box with the
    target, and its shape probe lets it (the blob net corrects aspect errors it is shown)."""
    obs, gt = _turning_rectangle()
    cfg = FusionConfig(mode="frames")
    plain = _run(FusionTracker(cfg), obs, gt[0])
    refined = _run(FusionTracker(cfg, box_net=blob_net), obs, gt[0])
    assert _aspect_error(refined[-10:], gt[-10:]) < 0.5 * _aspect_error(plain[-10:], gt[-10:])


def test_shape_probe_holds_the_aspect_of_a_net_that_does_not_see_the_shape() -> None:
    """A net whose aspect answer does not depend on the crop fails the probe: the aspect stays the
    DCF's. Without the probe the same net widens the box up to the aspect authority."""
    obs, gt = _growing_square()
    cfg = FusionConfig(mode="frames", box_centre_authority=0.0)
    probed = _run(FusionTracker(cfg, box_net=_WiderNet().eval()), obs, gt[0])
    plain = _run(FusionTracker(cfg), obs, gt[0])
    for a, b in zip(plain, probed, strict=True):
        assert b.w / b.h == pytest.approx(a.w / a.h)
    blind = _run(FusionTracker(dataclasses.replace(cfg, box_aspect_probe=0.0), box_net=_WiderNet().eval()),
                 obs, gt[0])
    a, b = plain[-1], blind[-1]
    assert (math.log(b.w / b.h) - math.log(a.w / a.h)) / 2 == pytest.approx(cfg.box_aspect_authority)


def test_trained_box_net_recentres_an_offset_box(blob_net: BoxNet) -> None:
    """Started with the reported box off the target's centre, the refinement brings it back."""
    obs, gt = _growing_square(1)
    still = [obs[0]] * 31
    tracker = FusionTracker(FusionConfig(mode="frames"), box_net=blob_net)
    tracker.initialize(still[0], gt[0])
    assert tracker._state is not None
    tracker._state.box_shift = (0.15, -0.15)
    boxes = [tracker.update(o).box for o in still[1:]]
    start = abs(0.15 * gt[0].w)
    end = max(abs(boxes[-1].cx - gt[0].cx), abs(boxes[-1].cy - gt[0].cy))  # type: ignore[union-attr]
    assert end < 0.5 * start


def test_registry_gives_the_frame_trackers_the_box_net_when_asked() -> None:
    """Off by default since session 12 (``box.refine=true`` turns it on)."""
    if shipped_box_net() is None:
        pytest.skip("no shipped box net")
    off = ":longterm.enabled=false"  # the fusion tracker alone, not inside the long-term layer
    on = off + ",box.refine=true"
    for name in ("fusion", "frames", "fusion-star"):
        assert make_tracker(name + off).box_net is None  # type: ignore[attr-defined]
        assert make_tracker(name + on).box_net is not None  # type: ignore[attr-defined]
    assert make_tracker("events" + on).box_net is None  # type: ignore[attr-defined]  (it reads no frames)
    assert FusionTracker(FusionConfig(mode="events"), box_net=BoxNet()).box_net is None
    assert make_tracker("fusion-random" + off).box_net is None  # type: ignore[attr-defined]
    assert make_tracker("fusion:box.refine=false" + off.replace(":", ",")).box_net is None  # type: ignore[attr-defined]


def test_box_net_is_not_used_while_coasting() -> None:
    obs, gt = _growing_square(6)
    tracker = FusionTracker(FusionConfig(mode="frames"), box_net=BoxNet(seed=0).eval())
    tracker.initialize(obs[0], gt[0])
    tracker.update(obs[1])
    before = tracker.update(obs[2]).box
    flat = np.full_like(obs[3].frame.image, 60)  # type: ignore[union-attr]
    r = tracker.update(Observation(t_us=obs[3].t_us, frame=Frame(obs[3].t_us, flat, Modality.GRAY)))
    assert r.state is TrackState.COASTING and r.box == before
