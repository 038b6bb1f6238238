"""Training pipeline (flightsvc.lab.train) and the weights file (perception.tracking.weights)."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from flightsvc.lab.bench_tracker import BenchConfig, _Stream
from flightsvc.lab.train import (
    TrainConfig,
    TripletBank,
    build_bank,
    read_weights,
    sequence_triplets,
    train_on_bank,
    write_weights,
)
from perception.tracking.fusion_net import FusionNet, NetConfig
from perception.tracking.train_udt import smoke_train
from perception.tracking.weights import FORMAT, WeightsError, dumps_weights, loads_weights

PROV = {"command": "flightsvc train tracker --steps 1", "seed": 0, "data_suite": "hdr-train",
        "git_commit": "deadbeef", "date_utc": "2026-01-01T00:00:00Z", "steps_done": 1,
        "loss_curve": [{"step": 1.0, "mean_loss": 1.0}]}


def _tiny_sequence(n: int = 14) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frames, timestamps, events and boxes of a small moving-square scene (the bench stream)."""
    stream = _Stream(BenchConfig(width=160, height=120, target_px=16, speed_px=2.0,
                                 events_per_s=2e5, seed=3))
    frames, ts, evs, boxes = [], [], [], []
    for k in range(n):
        obs, box = stream.step(k)
        assert obs.frame is not None and obs.events is not None
        frames.append(obs.frame.image)
        ts.append(obs.t_us)
        evs.append(obs.events.events)
        boxes.append(box.as_tuple())
    return np.stack(frames), np.array(ts, dtype=np.int64), np.concatenate(evs), np.array(boxes, float)


@pytest.fixture(scope="module")
def tiny_bank() -> TripletBank:
    frames, ts, events, boxes = _tiny_sequence()
    cfg = TrainConfig(crop_px=32, samples_per_sequence=8, max_gap=2, min_box_px=4, batch_size=8,
                      steps=4, log_every=2)
    f, v = sequence_triplets(frames, ts, events, (160, 120), boxes, np.ones(len(ts), bool),
                             np.random.default_rng(0), cfg)
    return TripletBank(f, v, ("tiny",))


def test_triplets_shapes_and_content(tiny_bank: TripletBank) -> None:
    assert tiny_bank.frames.shape == (8, 3, 32, 32)
    assert tiny_bank.frames.dtype == np.uint8
    assert tiny_bank.voxels.shape == (8, 3, 5, 32, 32)
    assert tiny_bank.voxels.dtype == np.float16
    assert np.abs(tiny_bank.voxels.astype(np.float32)).sum() > 0  # events reached the crops
    assert tiny_bank.frames.std() > 5  # textured crops, not a constant border


def test_triplets_are_seeded(tiny_bank: TripletBank) -> None:
    frames, ts, events, boxes = _tiny_sequence()
    cfg = TrainConfig(crop_px=32, samples_per_sequence=8, max_gap=2, min_box_px=4)
    f, v = sequence_triplets(frames, ts, events, (160, 120), boxes, np.ones(len(ts), bool),
                             np.random.default_rng(0), cfg)
    assert np.array_equal(f, tiny_bank.frames)
    assert np.array_equal(v, tiny_bank.voxels)


def test_refuses_non_training_suite() -> None:
    with pytest.raises(ValueError, match="non-training"):
        build_bank(TrainConfig(suite="hdr-dev"))


def test_loss_decreases_on_fixed_batch(tiny_bank: TripletBank) -> None:
    torch.set_num_threads(1)
    net = FusionNet(NetConfig(), seed=0)
    losses = smoke_train(net, tiny_bank.frames, tiny_bank.voxels.astype(np.float32), iterations=8)
    assert all(np.isfinite(losses))
    assert losses[-1] < losses[0]


def test_training_loop_is_deterministic(tiny_bank: TripletBank) -> None:
    torch.set_num_threads(1)
    cfg = TrainConfig(crop_px=32, batch_size=4, steps=3, log_every=1, seed=5)
    logged: list[int] = []
    net_a, losses_a, facts = train_on_bank(tiny_bank, cfg, on_log=lambda s, _l, _r: logged.append(s))
    net_b, losses_b, _ = train_on_bank(tiny_bank, cfg)
    assert losses_a == losses_b
    assert facts["steps_done"] == 3 and not facts["stopped_early"]
    assert logged == [1, 2, 3]
    for (ka, a), (_kb, b) in zip(net_a.state_dict().items(), net_b.state_dict().items(), strict=True):
        assert torch.equal(a, b), ka


def test_events_only_training_keeps_the_frame_branch_at_its_init(tiny_bank: TripletBank) -> None:
    from perception.tracking.fusion_net import FusionNet, NetConfig

    torch.set_num_threads(1)
    cfg = TrainConfig(crop_px=32, batch_size=4, steps=3, seed=5, train_branches="events")
    net, _, _ = train_on_bank(tiny_bank, cfg)
    init = FusionNet(NetConfig(num_bins=cfg.num_bins), seed=cfg.seed).state_dict()
    frozen = ("enc_f.", "feat_f.", "dec.")
    changed = {k for k, v in net.state_dict().items() if not torch.equal(v, init[k])}
    assert changed, "the event branch did not train"
    assert all(k.startswith(("enc_e.", "feat_e.")) for k in changed), sorted(changed)
    assert not any(k.startswith(frozen) for k in changed)
    with pytest.raises(ValueError, match="train_branches"):
        TrainConfig(train_branches="both")  # type: ignore[arg-type]


def test_real_video_bank_and_frame_branch_training_from_given_weights(tmp_path: Path) -> None:
    """``real`` + ``sim=False``: triplets from written real sequences, no events (zero voxels);
    ``train_branches="frames"`` from ``init`` changes the frame encoder and skip only."""
    from flightsvc.io.sequence import write_sequence
    from perception.types import Modality

    frames, ts, _, boxes = _tiny_sequence()
    write_sequence(tmp_path / "train" / "clip", name="clip", frames=list(frames), timestamps_us=ts,
                   modality=Modality.RGB, fps=30.0, groundtruth=boxes)
    cfg = TrainConfig(crop_px=32, samples_per_sequence=8, max_gap=2, min_box_px=4, batch_size=4, steps=3,
                      seed=2, real=(str(tmp_path / "train"),), sim=False, train_branches="frames",
                      init=str(tmp_path / "init.npz"))
    bank = build_bank(cfg)
    assert bank.sequences == ("real:clip",) and len(bank) == 8
    assert bank.frames.shape == (8, 3, 32, 32) and not bank.voxels.any()
    start = FusionNet(NetConfig(num_bins=cfg.num_bins, bias=cfg.bias), seed=9)
    write_weights(Path(cfg.init or ""), start, PROV)
    torch.set_num_threads(1)
    net, _, _ = train_on_bank(bank, cfg)
    init = start.state_dict()
    changed = {k for k, v in net.state_dict().items() if not torch.equal(v, init[k])}
    assert changed and all(k.startswith(("enc_f.", "feat_f.")) for k in changed), sorted(changed)
    with pytest.raises(ValueError, match="evaluation-only"):
        TrainConfig(real=(str(tmp_path / "check"),))
    with pytest.raises(ValueError, match="no training data"):
        TrainConfig(sim=False)


def test_weights_round_trip_bit_exact(tmp_path: Path) -> None:
    net = FusionNet(NetConfig(channels=8, enc_channels=16), seed=7)
    data = dumps_weights(net, PROV)
    assert len(data) < 1_000_000
    loaded = loads_weights(data)
    assert loaded.net.config == net.config
    assert not loaded.net.training
    for (k, a), (_, b) in zip(net.state_dict().items(), loaded.net.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    assert loaded.provenance == PROV
    path = tmp_path / "w" / "fusion.npz"
    write_weights(path, net, PROV)
    again = read_weights(path)
    assert again.provenance["command"] == PROV["command"]
    assert dumps_weights(again.net, again.provenance) == path.read_bytes()


@pytest.mark.parametrize("damage", ["empty", "truncated", "garbage", "flipped"])
def test_corrupt_weights_raise_clear_error(damage: str) -> None:
    data = dumps_weights(FusionNet(seed=1), PROV)
    bad = {"empty": b"", "truncated": data[: len(data) // 2], "garbage": b"not a weights file" * 9,
           "flipped": data[:200] + bytes([data[200] ^ 0xFF]) + data[201:]}[damage]
    with pytest.raises(WeightsError):
        loads_weights(bad)


def _rezip(data: bytes, edit: dict[str, np.ndarray]) -> bytes:
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        members = {k: np.asarray(npz[k]) for k in npz.files}
    members.update(edit)
    buf = io.BytesIO()
    np.savez(buf, **members)  # type: ignore[arg-type]
    return buf.getvalue()


def test_edited_parameters_fail_checksum() -> None:
    data = dumps_weights(FusionNet(seed=1), PROV)
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        name = next(n for n in zf.namelist() if n.startswith("param/")).removesuffix(".npy")
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        arr = np.asarray(npz[name]) + 1.0
    with pytest.raises(WeightsError, match="checksum"):
        loads_weights(_rezip(data, {name: arr}))


def test_wrong_format_tag() -> None:
    data = dumps_weights(FusionNet(seed=1), PROV)
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        meta = json.loads(npz["__meta__"].tobytes())
    assert meta["format"] == FORMAT
    meta["format"] = "other/9"
    edited = _rezip(data, {"__meta__": np.frombuffer(json.dumps(meta).encode(), np.uint8)})
    with pytest.raises(WeightsError, match="format"):
        loads_weights(edited)


def test_read_weights_missing_file(tmp_path: Path) -> None:
    with pytest.raises(WeightsError, match="cannot read"):
        read_weights(tmp_path / "none.npz")


def test_shipped_weights_load_with_provenance() -> None:
    from flightsvc.trackers import SHIPPED_WEIGHTS, make_tracker

    path = Path(__file__).resolve().parents[2] / "perception" / "tracking" / "weights" / SHIPPED_WEIGHTS
    if not path.is_file():
        pytest.skip("no shipped weights")
    assert path.stat().st_size < 1_000_000
    loaded = read_weights(path)
    for key in ("command", "seed", "data_suite", "git_commit", "date_utc", "steps_done", "loss_curve"):
        assert key in loaded.provenance, key
    assert loaded.provenance["data_suite"] == "hdr-train"
    trained = make_tracker("fusion:longterm.enabled=false").net  # type: ignore[attr-defined]
    random = make_tracker("fusion-random:longterm.enabled=false").net  # type: ignore[attr-defined]
    assert torch.equal(trained.feat_e.conv1.weight, loaded.net.feat_e.conv1.weight)
    assert not torch.equal(trained.feat_e.conv1.weight, random.feat_e.conv1.weight)
    # the shipped recipe trains the event branch only: the frame branch is the seeded init
    assert loaded.provenance["config"]["train_branches"] == "events"
    assert torch.equal(trained.feat_f.conv1.weight, random.feat_f.conv1.weight)


@pytest.mark.slow
def test_cli_train_tracker_smoke(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from flightsvc.cli import main

    out = tmp_path / "w.npz"
    assert main(["train", "tracker", "--steps", "2", "--max-sequences", "1", "--out", str(out),
                 "-q"]) == 0
    loaded = read_weights(out)
    assert loaded.provenance["steps_done"] == 2
    assert "--max-sequences 1" in loaded.provenance["command"]
    assert "trained 2 steps" in capsys.readouterr().out
