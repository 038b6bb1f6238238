"""Verifier training (flightsvc.lab.train_verifier): clips, a tiny seeded run that learns, the
held-out protocol and its metrics, the CLI wiring."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch

import flightsvc.lab._verifier_eval as ve
import flightsvc.lab.train_verifier as tv
from flightsvc.cli import main
from flightsvc.lab.train_verifier import (
    ABSENT,
    HARD,
    POS,
    ClipBank,
    VerifierTrainConfig,
    fit_verifier,
    heldout_specs,
    sample_batch,
    sequence_clips,
    summarise,
    verification_scores,
    verifier_train_specs,
)
from perception.events import EventPacket, concat_packets, make_events
from perception.tracking.longterm.verifier_net import (
    VerifierNet,
    VerifierNetConfig,
    clip_input,
    loads_verifier,
)

W, H, US = 128, 96, 33_333


@dataclasses.dataclass(frozen=True)
class _Seq:
    """The parts of a ``sim.SimSequence`` the training code reads."""

    name: str
    frames: np.ndarray
    boxes: np.ndarray
    visible: np.ndarray
    timestamps_us: np.ndarray
    events: EventPacket


def _sequence(n: int = 16, seed: int = 0, gone: tuple[int, int] = (11, 13)) -> _Seq:
    """A bright 14 px square with a dark cross moving right over blurred clutter (gone during
    ``gone``), two look-alike squares elsewhere, events where frames change."""
    rng = np.random.default_rng(seed)
    bg = cv2.GaussianBlur(rng.normal(110, 40, (H, W)).astype(np.float32), (0, 0), 2.0)
    tpl = np.full((14, 14), 220.0, np.float32)
    tpl[6:8, :] = tpl[:, 6:8] = 40.0
    frames, boxes, visible, packets = [], [], [], []
    for k in range(n):
        img = bg.copy()
        for x, y in ((90, 10), (20, 70)):
            img[y:y + 14, x:x + 14] = 200.0  # look-alikes (no cross)
        x = 20 + 2 * k
        show = not gone[0] <= k < gone[1]
        if show:
            img[30:44, x:x + 14] = tpl
        frames.append(np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8))
        boxes.append([x, 30, 14, 14] if show else [np.nan] * 4)
        visible.append(show)
        t0, t1 = (k - 1) * US, k * US
        if k == 0:
            packets.append(EventPacket(make_events([], [], [], []), W, H, 0, 0))
            continue
        diff = frames[k].astype(np.int16) - frames[k - 1].astype(np.int16)
        yy, xx = np.nonzero(np.abs(diff) > 25)
        t = np.sort(rng.integers(t0, t1, size=xx.size))
        packets.append(EventPacket(make_events(t, xx, yy, np.sign(diff[yy, xx])), W, H, t0, t1))
    return _Seq(f"tiny-{seed}", np.stack(frames), np.asarray(boxes, float), np.asarray(visible),
                np.arange(n, dtype=np.int64) * US, concat_packets(packets))


CFG = VerifierTrainConfig(frames_per_sequence=10, absent_per_sequence=2, steps=20, batch_size=8,
                          lr_max=3e-3, val_every=10, workers=1)


@pytest.fixture(scope="module")
def bank() -> ClipBank:
    torch.set_num_threads(1)
    return sequence_clips(_sequence(), np.random.default_rng(0), CFG, VerifierNetConfig())  # type: ignore[arg-type]


def test_clips_shapes_kinds_and_seeding(bank: ClipBank) -> None:
    cfg = VerifierNetConfig()
    assert bank.frames.shape == (len(bank), cfg.clip_len, cfg.crop_px, cfg.crop_px)
    assert bank.voxels.shape == (len(bank), cfg.clip_len, cfg.num_bins, cfg.crop_px, cfg.crop_px)
    assert bank.frames.dtype == np.uint8 and bank.voxels.dtype == np.float16
    counts = np.bincount(bank.kinds, minlength=4)
    assert counts[POS] == 2 * 10 and counts[ABSENT] == 2 and counts[HARD] > 0
    assert np.abs(bank.voxels.astype(np.float32)).sum() > 0
    again = sequence_clips(_sequence(), np.random.default_rng(0), CFG, cfg)  # type: ignore[arg-type]
    assert np.array_equal(again.frames, bank.frames) and np.array_equal(again.voxels, bank.voxels)


def test_batches_are_balanced_and_seeded(bank: ClipBank) -> None:
    fr, vx, has_ev, y = sample_batch(bank, 16, np.random.default_rng(1), CFG)
    assert fr.shape[0] == vx.shape[0] == has_ev.shape[0] == 16 and y.sum() == 8
    fr2, vx2, has2, _ = sample_batch(bank, 16, np.random.default_rng(1), CFG)
    assert np.array_equal(fr, fr2) and np.array_equal(vx, vx2) and np.array_equal(has_ev, has2)


def _bank_loss(net: VerifierNet, bank: ClipBank) -> float:
    fr, vx = clip_input(bank.frames, bank.voxels)
    y = torch.from_numpy((bank.kinds == POS).astype(np.float32))
    with torch.no_grad():
        return float(torch.nn.functional.binary_cross_entropy_with_logits(net(fr, vx), y))


def test_tiny_run_reduces_the_loss_and_is_deterministic(bank: ClipBank) -> None:
    before = _bank_loss(VerifierNet(seed=CFG.seed), bank)
    net, facts = fit_verifier(bank, bank, CFG)
    assert _bank_loss(net, bank) < before
    assert facts["steps_done"] == 20 and len(facts["loss_curve"]) == 2
    assert facts["validation_bank"]["auc_all_events"] > 0.5
    net2, _ = fit_verifier(bank, bank, CFG)
    assert all(torch.equal(v, net2.state_dict()[k]) for k, v in net.state_dict().items())


def test_protocol_and_summary() -> None:
    net = VerifierNet(seed=0)
    rec = verification_scores(_sequence(seed=2), net, np.random.default_rng(0))  # type: ignore[arg-type]
    kinds = rec["kinds"]
    assert (kinds == POS).sum() > 5 and (kinds == ABSENT).sum() == 2
    for name in tv.VARIANTS:
        assert rec[name].shape == kinds.shape and np.isfinite(rec[name]).all()
    table = summarise([rec])
    assert set(table) <= set(tv.VARIANTS) and "ncc" in table
    row = table["net"]
    assert 0.0 <= row["auc_hard"] <= 1.0 and 0.0 <= row["tpr"] <= 1.0
    fixed = summarise([rec], dict.fromkeys(tv.VARIANTS, 0.5))
    assert fixed["net"]["threshold"] == 0.5


def test_auc_and_threshold() -> None:
    assert ve._auc(np.array([2.0, 3.0]), np.array([0.0, 1.0])) == 1.0
    assert ve._auc(np.array([1.0]), np.array([1.0])) == 0.5
    assert ve._auc(np.array([0.0, 1.0]), np.array([0.5])) == 0.5
    t = ve._best_threshold(np.array([0.6, 0.9]), np.array([0.1, 0.4]))
    assert 0.4 < t <= 0.6


def test_refuses_evaluation_seeds() -> None:
    with pytest.raises(ValueError, match="non-training"):
        verifier_train_specs(VerifierTrainConfig(suite="hdr-dev"))
    with pytest.raises(ValueError, match="held-out"):
        heldout_specs("hdr-train")
    train, val = verifier_train_specs(VerifierTrainConfig(seed_sets=2, val_sequences=2, max_sequences=3))
    assert len(train) == 3 and len(val) == 2 and min(sp.seed for sp in train + val) >= 1000
    assert not {sp.seed for sp in train} & {sp.seed for sp in val}


def test_cli_writes_the_weights_with_the_command(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    seen: dict[str, Any] = {}

    def fake(config: VerifierTrainConfig, *, command: str, heldout: str | None, **_: Any) -> Any:
        seen.update(config=config, heldout=heldout)
        row = {"auc_hard": 0.9, "auc_absent": 0.8, "threshold": 0.5, "tpr": 0.9, "tnr_hard": 0.8,
               "balanced_accuracy_hard": 0.85}
        return VerifierNet(seed=0), {"command": command, "steps_done": 3, "clips": {"target": 4},
                                     "sequences": ["a"], "data_suite": "hdr-train",
                                     "metrics": {"threshold": 0.5, "validation": {"net": row}}}

    monkeypatch.setattr(tv, "train_verifier", fake)
    out = tmp_path / "v.npz"
    assert main(["train", "verifier", "--steps", "3", "--seed-sets", "2", "--max-sequences", "1",
                 "--val-sequences", "1", "--out", str(out), "-q"]) == 0
    assert "threshold 0.500" in capsys.readouterr().out
    assert seen["config"].steps == 3 and seen["config"].max_sequences == 1 and seen["heldout"] is None
    prov = loads_verifier(out.read_bytes()).provenance
    assert prov["command"] == ("flightsvc train verifier --steps 3 --seed 0 --seed-sets 2 --val-sequences 1 "
                               f"--max-sequences 1 --minutes 30 --out {out}")
    with pytest.raises(SystemExit):
        main(["train", "verifier", "--seed-sets", "1"])
    assert "held out" in capsys.readouterr().err
