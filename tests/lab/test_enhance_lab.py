"""The enhancement in the lab: the well-exposed rendering, training samples and training, the
quality report, the registry's ``enhance`` options and ``eval --enhance``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from flightsvc.cli import main as cli_main
from flightsvc.lab import train_enhancer as te
from flightsvc.lab.enhance_quality import quality_of_sequence, variant_enhancers, write_worst_png
from flightsvc.trackers import (
    TrackerOptionError,
    effective_tracker_options,
    make_tracker,
    parse_tracker_spec,
    with_enhance,
)
from perception.enhance import EnhancedTracker
from perception.enhance.unet import EnhanceNet, EnhanceNetConfig
from sim import render_sequence, suite_specs
from sim.illumination import IlluminationProgram, IlluminationSpec


def _tunnel_spec(n_frames: int = 40) -> object:
    """The smoke car (160x120) driving through a tunnel."""
    base = suite_specs("smoke")[0]
    return dataclasses.replace(base, n_frames=n_frames, illumination=IlluminationSpec(
        IlluminationProgram.TUNNEL, tunnel_gain=0.01, direction_rad=np.pi / 2))


DARK = [12, 13, 14, 22, 23, 24]


def _dark_frames(n_frames: int = 30, seed: int | None = None) -> object:
    """The smoke car (160x120, events) with frames :data:`DARK` at 1/50 of the light (display
    gamma 2.2) and the undarkened frames as the well-exposed truth: abrupt dark frames after good
    ones, seen by an event camera that does not care."""
    spec = dataclasses.replace(suite_specs("smoke")[0], n_frames=n_frames)
    if seed is not None:
        spec = dataclasses.replace(spec, seed=seed, name=f"{spec.name}-{seed}")
    seq = render_sequence(spec)
    frames = seq.frames.copy()
    for k in DARK:
        if k < n_frames:
            dark = ((frames[k] / 255.0) ** 2.2 / 50) ** (1 / 2.2)
            frames[k] = np.clip(dark * 255 + 0.5, 0, 255).astype(np.uint8)
    return dataclasses.replace(seq, frames=frames, well_exposed=seq.frames)


@pytest.fixture(scope="module")
def tunnel() -> object:
    return _dark_frames()


def test_well_exposed_rendering_meters_the_target_region() -> None:
    seq = render_sequence(_tunnel_spec(), events=False, well_exposed=True)
    assert seq.well_exposed is not None and seq.well_exposed.shape == seq.frames.shape
    again = render_sequence(_tunnel_spec(), events=False)
    assert again.well_exposed is None and np.array_equal(again.frames, seq.frames)  # no extra draws
    k = int(np.argmin(seq.frames.reshape(len(seq), -1).mean(axis=1)))  # the darkest frame
    assert seq.well_exposed[k].mean() > 2 * seq.frames[k].mean()


def test_training_samples_come_from_the_dark_frames_and_degraded_copies(tunnel: object) -> None:
    cfg = te.EnhancerTrainConfig(synthetic_p=1.0)
    bank, natural = te.sequence_samples(tunnel, cfg, np.random.default_rng(0))
    assert len(bank) > natural > 0
    assert bank.inputs.shape[1:] == (4, 64, 64)
    synthetic = ~np.isnan(bank.truth.reshape(len(bank), -1)).any(axis=1)
    assert synthetic.sum() == len(bank) - natural
    assert float(bank.inputs[:, 3].max()) > 0.9  # key points marked
    psnr = te.validation_psnr(EnhanceNet(EnhanceNetConfig(size_px=64)), bank)
    assert psnr["unet"] == pytest.approx(psnr["none"], abs=1e-3)  # the untrained net is the identity
    assert psnr["classical"] > psnr["none"] + 3


def test_train_enhancer_end_to_end_on_two_tiny_sequences(monkeypatch: pytest.MonkeyPatch) -> None:
    seqs = {f"t{i}": _dark_frames(seed=1000 + i) for i in range(2)}
    monkeypatch.setattr(te, "train_specs", lambda config: ([seqs["t0"].spec], [seqs["t1"].spec]))
    import sim

    monkeypatch.setattr(sim, "render_sequence", lambda spec: seqs[f"t{spec.seed - 1000}"])
    cfg = te.EnhancerTrainConfig(steps=30, batch_size=4, synthetic_p=1.0, channels=(4, 8, 8))
    net, prov = te.train_enhancer(cfg, command="test")
    assert prov["steps_done"] == 30 and prov["samples"]["train"] >= 4
    assert set(prov["validation_psnr_db"]) == {"none", "classical", "unet", "samples"}
    assert not net.training
    again, _ = te.train_enhancer(cfg, command="test")  # seeded: the same weights again
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), again.state_dict().values(),
                                                 strict=True))


def test_quality_rows_are_paired_and_the_worst_frame_is_drawn(tunnel: object, tmp_path: Path) -> None:
    net = EnhanceNet(EnhanceNetConfig(size_px=64))
    row, worst = quality_of_sequence(tunnel, variant_enhancers(net))
    frames = row.window_frames + row.anchor_frames
    assert frames > 0 and worst is not None
    assert {len(v) for v in row.psnr.values()} == {frames}
    assert np.mean(row.psnr["classical"]) > np.mean(row.psnr["none"])
    # the untrained net is the identity
    assert np.mean(row.psnr["unet-events"]) == pytest.approx(np.mean(row.psnr["none"]), abs=0.05)
    labels = ["before", *variant_enhancers(net), "truth"]
    write_worst_png(tmp_path / "w.png", worst, labels)
    assert (tmp_path / "w.png").stat().st_size > 1000


def test_enhance_options_wrap_the_tracker_and_are_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    tracker = make_tracker("frames:enhance.method=classical,enhance.keypoints=rgb")
    assert isinstance(tracker, EnhancedTracker) and tracker.enhancer.config.keypoints == "rgb"
    assert not isinstance(make_tracker("frames"), EnhancedTracker)
    assert effective_tracker_options("fusion")["enhance"]["method"] == "off"
    with pytest.raises(TrackerOptionError, match=r"enhance\.method"):
        parse_tracker_spec("fusion:enhance.method=magic")
    import flightsvc.trackers as registry

    monkeypatch.setattr(registry, "shipped_enhancer", lambda: None)
    with pytest.raises(TrackerOptionError, match="train enhancer"):
        make_tracker("fusion:enhance.method=unet")


def test_with_enhance_leaves_baselines_and_explicit_settings_alone() -> None:
    assert with_enhance("fusion", "classical") == "fusion:enhance.method=classical"
    assert with_enhance("csrt", "classical") == "csrt"
    assert with_enhance("frames:enhance.method=off", "unet") == "frames:enhance.method=off"
    assert with_enhance("fusion", None) == "fusion"


def test_eval_enhance_flag_runs_the_wrapped_tracker(tmp_path: Path, tunnel: object,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from flightsvc.io.sequence import write_sequence

    seq = tunnel
    d = tmp_path / "tunnel"
    write_sequence(d, name="tunnel", frames=seq.frames, timestamps_us=seq.timestamps_us,
                   modality=seq.modality, fps=seq.fps, groundtruth=seq.boxes, visible=seq.visible,
                   events=seq.events)
    out = tmp_path / "r.json"
    assert cli_main(["eval", str(d), "--tracker", "frames", "--tracker", "csrt", "--enhance", "classical",
                     "--json", str(out), "-q"]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert {r["tracker"] for r in rows} == {"frames:enhance.method=classical", "csrt"}


def test_enhance_bench_times_every_frame_and_repairs_the_degraded_ones() -> None:
    from flightsvc.lab.bench_enhance import _schedule, run_enhance_bench

    flags = _schedule(100, 0.3, 3)
    assert not flags[:10].any() and 0.2 < flags.mean() < 0.35
    (row,) = run_enhance_bench({"classical": None}, frames=40, repeats=1)
    assert row.method == "classical" and row.degraded == int(_schedule(40, 0.3, 3).sum())
    assert 0 < row.repaired <= row.degraded
    assert row.p99_degraded_ms >= row.p50_degraded_ms > 0 and row.mean_all_ms > 0
