"""``flightsvc train verifier``: the long-term layer's dual-input verifier
(:class:`~perception.tracking.longterm.verifier_net.VerifierNet`) as an RT-MDNet-style
target/background classifier on sim training sequences.

Data (training seeds only: :func:`~flightsvc.lab.train.training_specs` refuses other splits):

1. The ``hdr-train`` scenarios at ``seed_sets`` seed sets (set ``j``: every seed moved by
   ``j x len(suite)``, so seeds stay in the training range ≥ 1000). The first
   ``val_sequences`` scenarios of the last set are held out for validation and the threshold;
   the rest of that set is not used. Each sequence is rendered with events on the fly
   (``workers`` processes; the result does not depend on their number), cut into clips and
   dropped.
2. Per sequence, ``frames_per_sequence`` frames with the target visible (box sides ≥ 2 px), and
   per frame (every box grown to the layer's context box, 12 px, then cut as the verifier cuts
   it, :func:`~perception.tracking.longterm.verifier_net.crop_clip`: the frame and its
   ``clip_len - 1`` predecessors with their events):

   * ``pos_per_frame`` **positives**: the true box jittered (IoU ≥ 0.7);
   * ``neg_per_frame`` **background** boxes (near and uniform, IoU < 0.3);
   * ``hard_per_frame`` **hard negatives**: the re-detector's template-matching candidates for a
     template cut at another visible frame of the sequence (≤ 60 frames away), IoU < 0.3, shape
     filter against that template's box: high correlation with the target, not the target;
   * and ``absent_per_sequence`` **absent** negatives: the last visible box on frames where the
     target is gone (occluded or out of view): what a tracker coasting on background shows.
3. Batches are half positives, half negatives (uniform over the negative kinds as collected),
   augmented: joint flips, a gamma change ``exp(U(±0.5))`` on half the clips, noise of ``U(0, 4)``
   grey levels, polarity flips (p 0.2), a shortened history (p ``short_history_p``: the oldest
   frames replaced by a copy, their events by zeros, as at initialisation) and **modality
   dropout** (p ``frames_only_p``: the learned no-events map instead of the event branch, the
   frames-only path).

Training: AdamW, one-cycle learning rate to ``lr_max`` over ``steps``, binary cross-entropy, batch
``batch_size``, one torch thread, all randomness from ``seed`` (bank ``[seed, 5, spec.seed]``,
batches ``[seed, 6]``, init ``VerifierNet(seed=seed)``). Then the validation protocol
(:func:`verification_scores`) on the held-out sequences chooses
each verifier's threshold (best balanced accuracy); ``heldout`` (e.g. ``hdr-dev``) is reported
with those thresholds and never chooses anything.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import resource
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flightsvc.lab._verifier_bank import (
    ABSENT,
    BACKGROUND,
    HARD,
    KIND_NAMES,
    POS,
    ClipBank,
    VerifierTrainConfig,
    build_clip_banks,
    cached_banks,
    concat_banks,
    frame_packets,
    gray_frames,
    log,
    sample_batch,
    sequence_clips,
    verifier_train_specs,
)
from flightsvc.lab._verifier_eval import (
    VARIANTS,
    bank_metrics,
    evaluate_specs,
    heldout_specs,
    summarise,
    verification_scores,
)

if TYPE_CHECKING:
    from perception.tracking.longterm.verifier_net import VerifierNet, VerifierNetConfig

__all__ = [
    "ABSENT",
    "BACKGROUND",
    "HARD",
    "KIND_NAMES",
    "POS",
    "VARIANTS",
    "ClipBank",
    "VerifierTrainConfig",
    "bank_metrics",
    "build_clip_banks",
    "cached_banks",
    "concat_banks",
    "evaluate_specs",
    "fit_verifier",
    "frame_packets",
    "gray_frames",
    "heldout_specs",
    "sample_batch",
    "sequence_clips",
    "summarise",
    "train_verifier",
    "verification_scores",
    "verifier_train_specs",
]


def fit_verifier(train: ClipBank, val: ClipBank, config: VerifierTrainConfig,
                 net_config: VerifierNetConfig | None = None, *, show_progress: bool = False,
                 progress: Callable[[str], None] | None = None) -> tuple[VerifierNet, dict[str, Any]]:
    """Train a :class:`VerifierNet` on ``train`` (module docstring, "Training") → the net (eval
    mode) and facts for the provenance (loss curve, validation AUCs, steps, time)."""
    import torch
    from tqdm import tqdm

    from perception.tracking.longterm.verifier_net import VerifierNet, clip_input

    torch.set_num_threads(1)
    torch.manual_seed(config.seed)
    net = VerifierNet(net_config, seed=config.seed)
    rng = np.random.default_rng([config.seed, 6])
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr_max / 25.0, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, config.lr_max, total_steps=config.steps, pct_start=0.1)
    curve: list[dict[str, float]] = []
    losses: list[float] = []
    t0 = time.monotonic()
    stopped_early = False
    with tqdm(total=config.steps, desc="train verifier", unit="step", disable=not show_progress) as bar:
        for step in range(config.steps):
            if time.monotonic() - t0 > config.minutes * 60.0:
                stopped_early = True
                log.warning("time cap of %.1f min reached after %d steps", config.minutes, step)
                break
            net.train()
            fr, vx, has_ev, y = sample_batch(train, config.batch_size, rng, config)
            f_in, v_in = clip_input(fr, vx)
            logits = net(f_in, v_in, torch.from_numpy(has_ev))
            loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, torch.from_numpy(y))
            opt.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]
            opt.step()
            sched.step()
            value = float(loss.detach())
            if not math.isfinite(value):
                raise FloatingPointError(f"loss became {value} at step {step}")
            losses.append(value)
            bar.update(1)
            if (step + 1) % config.val_every == 0 or step + 1 == config.steps:
                net.eval()
                point = {"step": step + 1, "loss": round(float(np.mean(losses[-config.val_every:])), 4),
                         **bank_metrics(net, val)}
                curve.append(point)
                bar.set_postfix(loss=f"{point['loss']:.3f}", auc_hard=f"{point['auc_hard_events']:.3f}")
                if progress is not None:
                    progress(" ".join(f"{k} {v}" for k, v in point.items()))
    net.eval()
    facts = {"steps_done": len(losses), "stopped_early": stopped_early,
             "train_seconds": round(time.monotonic() - t0, 1),
             "loss_first": round(losses[0], 4) if losses else None,
             "loss_curve": curve, "validation_bank": bank_metrics(net, val)}
    return net, facts


def train_verifier(config: VerifierTrainConfig, *, command: str = "", heldout: str | None = None,
                   bank_cache: Path | None = None, show_progress: bool = False,
                   progress: Callable[[str], None] | None = None) -> tuple[VerifierNet, dict[str, Any]]:
    """Render the clips, :func:`fit_verifier`, choose thresholds on the validation sequences
    (:func:`evaluate_specs`), report ``heldout`` if given; returns the
    net and its provenance (command, seed, steps, data, date, metrics, wall and CPU time).
    ``bank_cache``: see :func:`cached_banks`."""
    import torch

    from flightsvc.lab.train import _git_commit
    from perception.tracking.longterm.verifier_net import VerifierNetConfig, dumps_verifier

    started, cpu0 = time.monotonic(), _cpu_seconds()
    net_config = VerifierNetConfig()
    train_specs, val_specs = verifier_train_specs(config)
    banks, from_cache = cached_banks(bank_cache, train_specs + val_specs, config, net_config,
                                     progress=progress)
    train_bank, val_bank = concat_banks(banks[:len(train_specs)]), concat_banks(banks[len(train_specs):])
    del banks
    bank_s = time.monotonic() - started
    net, facts = fit_verifier(train_bank, val_bank, config, net_config, show_progress=show_progress,
                              progress=progress)
    weights = dumps_verifier(net, {})
    records = evaluate_specs(val_specs, weights, workers=config.workers, progress=progress)
    validation = summarise(records)
    thresholds = {name: row["threshold"] for name, row in validation.items()}
    metrics: dict[str, Any] = {"validation_bank": facts.pop("validation_bank"), "validation": validation,
                               "threshold": thresholds["net"], "thresholds": thresholds}
    if heldout is not None:
        metrics["heldout_suite"] = heldout
        records = evaluate_specs(heldout_specs(heldout), weights, workers=config.workers, progress=progress)
        metrics["heldout"] = summarise(records, thresholds)
    counts_by_kind = np.bincount(train_bank.kinds, minlength=4)
    provenance = {
        "command": command,
        "seed": config.seed,
        "steps": config.steps,
        "data_suite": config.suite,
        "seed_sets": config.seed_sets,
        "sequences": [sp.name for sp in train_specs],
        "validation_sequences": [sp.name for sp in val_specs],
        "clips": dict(zip(KIND_NAMES, (int(c) for c in counts_by_kind), strict=True)),
        "git_commit": _git_commit(),
        "date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "torch": torch.__version__,
        "config": dataclasses.asdict(config),
        "bank_seconds": round(bank_s, 1),
        **facts,
        "metrics": metrics,
        "wall_seconds": round(time.monotonic() - started, 1),
        "cpu_seconds": round(_cpu_seconds() - cpu0, 1),
        "clips_from_cache": from_cache,
    }
    return net, provenance


def _cpu_seconds() -> float:
    """CPU seconds of this process and its finished children (the rendering workers)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime
