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
import logging
import math
import resource
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from perception.tracking.longterm.verifier_net import VerifierNet, VerifierNetConfig
    from sim.scene import SceneSpec
    from sim.sequence import SimSequence

__all__ = [
    "ClipBank",
    "VerifierTrainConfig",
    "concat_banks",
    "fit_verifier",
    "sample_batch",
    "sequence_clips",
    "train_verifier",
    "verifier_train_specs",
]

log = logging.getLogger("flightsvc.lab.train_verifier")

POS, BACKGROUND, HARD, ABSENT = 0, 1, 2, 3
"""Clip kinds (``ClipBank.kinds``); label 1 for :data:`POS` only."""
KIND_NAMES = ("target", "background", "hard", "absent")


@dataclass(frozen=True, slots=True)
class VerifierTrainConfig:
    """Data and schedule of a verifier training run (module docstring)."""

    suite: str = "hdr-train"
    seed_sets: int = 3
    val_sequences: int = 8
    """Scenarios of the last seed set held out for validation (≥ 1)."""
    max_sequences: int | None = None
    """Only the first N scenarios of each seed set (smoke runs)."""
    frames_per_sequence: int = 40
    pos_per_frame: int = 2
    neg_per_frame: int = 2
    hard_per_frame: int = 2
    absent_per_sequence: int = 12
    steps: int = 2000
    batch_size: int = 64
    lr_max: float = 2e-3
    weight_decay: float = 1e-4
    frames_only_p: float = 0.3
    short_history_p: float = 0.15
    val_every: int = 250
    seed: int = 0
    workers: int = 2
    minutes: float = 30.0
    """Safety cap on the optimisation loop; the provenance says when it stopped the run."""

    def __post_init__(self) -> None:
        if self.seed_sets < 2:
            raise ValueError(f"seed_sets must be >= 2 (one is held out for validation), got {self.seed_sets}")
        sizes = (self.val_sequences, self.frames_per_sequence, self.pos_per_frame, self.steps,
                 self.batch_size, self.val_every, self.workers)
        if min(sizes) < 1 or self.batch_size < 2:
            raise ValueError(f"sizes must be >= 1 (batch_size >= 2) in {self}")
        if min(self.neg_per_frame, self.hard_per_frame, self.absent_per_sequence) < 0:
            raise ValueError(f"negative counts must be >= 0 in {self}")
        if not (0 <= self.frames_only_p <= 1 and 0 <= self.short_history_p <= 1 and self.lr_max > 0
                and self.minutes > 0):
            raise ValueError(f"probabilities must be in [0, 1], lr_max and minutes > 0 in {self}")


class ClipBank(NamedTuple):
    """Training clips: gray ``frames`` ``(N, T, S, S)`` uint8, ``voxels`` ``(N, T, B, S, S)``
    float16, ``kinds`` ``(N,)`` uint8 (:data:`POS` ...) and the source sequence names."""

    frames: npt.NDArray[np.uint8]
    voxels: npt.NDArray[np.float16]
    kinds: npt.NDArray[np.uint8]
    sequences: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.kinds.size)


def concat_banks(banks: Sequence[ClipBank]) -> ClipBank:
    """One bank of all ``banks``' clips, in order."""
    return ClipBank(np.concatenate([b.frames for b in banks]), np.concatenate([b.voxels for b in banks]),
                    np.concatenate([b.kinds for b in banks]), tuple(s for b in banks for s in b.sequences))


def verifier_train_specs(config: VerifierTrainConfig) -> tuple[list[SceneSpec], list[SceneSpec]]:
    """``(train, validation)`` specs (module docstring, step 1); refuses non-training suites."""
    from flightsvc.lab.train import training_specs
    from sim import suite_specs

    base = training_specs(config.suite, config.max_sequences)
    offset = len(suite_specs(config.suite))
    sets = [[dataclasses.replace(sp, seed=sp.seed + j * offset, name=f"{sp.name}-s{j}") for sp in base]
            for j in range(config.seed_sets)]
    return [sp for s in sets[:-1] for sp in s], sets[-1][:config.val_sequences]


def _usable(visible: npt.NDArray[np.bool_], boxes: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    """Frames whose target is visible with a finite box of sides >= 2 px."""
    big = (np.nan_to_num(boxes[:, 2:]) >= 2).all(axis=1)
    out: npt.NDArray[np.bool_] = visible.astype(bool) & ~np.isnan(boxes).any(axis=1) & big
    return out


def gray_frames(seq: SimSequence) -> npt.NDArray[np.uint8]:
    """The sequence's frames as uint8 gray ``(N, H, W)``."""
    import cv2

    if seq.frames.ndim == 3:
        return seq.frames
    return np.stack([np.asarray(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY), dtype=np.uint8) for f in seq.frames])


def frame_packets(seq: SimSequence) -> list[Any]:
    """Each frame's event packet ``[t_{k-1}, t_k)`` (frame 0: empty), as the service slices them."""
    ts = seq.timestamps_us
    out = [seq.events.slice(int(ts[0]), int(ts[0]))]
    out += [seq.events.slice(int(ts[k - 1]), int(ts[k])) for k in range(1, len(ts))]
    return out


def sequence_clips(seq: SimSequence, rng: np.random.Generator, config: VerifierTrainConfig,
                   net_config: VerifierNetConfig) -> ClipBank:
    """The clips of one rendered sequence (module docstring, step 2)."""
    from perception.tracking.longterm.updater import DEFAULT_MIN_CROP_PX, context_box, make_sample
    from perception.tracking.longterm.verifier_net import (
        crop_clip,
        lookalike_boxes,
        negative_boxes,
        positive_boxes,
    )
    from perception.types import BoxPx

    grays, packets = gray_frames(seq), frame_packets(seq)
    t_len, (height, width) = net_config.clip_len, grays.shape[1:]
    boxes = np.asarray(seq.boxes, dtype=np.float64)
    usable = np.flatnonzero(_usable(seq.visible, boxes))
    frames: list[npt.NDArray[np.float32]] = []
    voxels: list[npt.NDArray[np.float32]] = []
    kinds: list[int] = []

    def add(k: int, group: Sequence[BoxPx], kind: int) -> None:
        if not group:
            return
        ctx = [context_box(b, DEFAULT_MIN_CROP_PX) for b in group]
        hist = [(grays[j], packets[j]) for j in range(max(0, k - t_len + 1), k + 1)]
        f, v = crop_clip(hist, ctx, net_config)
        frames.append(f)
        voxels.append(v)
        kinds.extend([kind] * len(group))

    chosen = np.sort(rng.choice(usable, size=min(config.frames_per_sequence, usable.size), replace=False)) \
        if usable.size else usable
    for k in (int(v) for v in chosen):
        gt = BoxPx(*(float(v) for v in boxes[k]))
        add(k, positive_boxes(gt, config.pos_per_frame, rng), POS)
        add(k, negative_boxes(gt, config.neg_per_frame, rng, width, height), BACKGROUND)
        near = usable[(np.abs(usable - k) <= 60) & (usable != k)]
        if config.hard_per_frame and near.size:
            j = int(near[rng.integers(near.size)])
            ref = BoxPx(*(float(v) for v in boxes[j]))
            sample = make_sample(grays[j], ref, 0, DEFAULT_MIN_CROP_PX)
            if sample is not None:
                add(k, lookalike_boxes(grays[k], gt, config.hard_per_frame, templates=[sample],
                                       shape_ref=ref), HARD)
    gone = [k for k in range(1, len(boxes)) if not seq.visible[k] and usable.size and usable[0] < k]
    for k in (int(v) for v in rng.permutation(np.asarray(gone, dtype=np.intp))[:config.absent_per_sequence]):
        last = int(usable[usable < k][-1])
        add(k, positive_boxes(BoxPx(*(float(v) for v in boxes[last])), 1, rng), ABSENT)
    s, b = net_config.crop_px, net_config.num_bins
    if not kinds:
        return ClipBank(np.zeros((0, t_len, s, s), np.uint8), np.zeros((0, t_len, b, s, s), np.float16),
                        np.zeros(0, np.uint8), (seq.name,))
    return ClipBank(np.clip(np.rint(np.concatenate(frames)), 0, 255).astype(np.uint8),
                    np.concatenate(voxels).astype(np.float16), np.asarray(kinds, dtype=np.uint8), (seq.name,))


def _render_clips(spec: SceneSpec, config: VerifierTrainConfig, net_config: VerifierNetConfig) -> ClipBank:
    """Worker: render ``spec`` with events and cut its clips (seeded by the spec, not the worker)."""
    from sim import render_sequence

    return sequence_clips(render_sequence(spec), np.random.default_rng([config.seed, 5, spec.seed]),
                          config, net_config)


def build_clip_banks(specs: Sequence[SceneSpec], config: VerifierTrainConfig, net_config: VerifierNetConfig,
                     progress: Callable[[str], None] | None = None) -> list[ClipBank]:
    """Render ``specs`` in ``config.workers`` processes; one bank per spec, in spec order."""
    banks: list[ClipBank] = []
    with ProcessPoolExecutor(max_workers=config.workers) as pool:
        jobs = pool.map(_render_clips, specs, [config] * len(specs), [net_config] * len(specs))
        for spec, bank in zip(specs, jobs, strict=True):
            banks.append(bank)
            if progress is not None:
                counts = np.bincount(bank.kinds, minlength=4)
                parts = (f"{n} {k}" for k, n in zip(KIND_NAMES, counts, strict=True))
                progress(f"{spec.name}: " + ", ".join(parts))
    return banks


def _bank_key(config: VerifierTrainConfig, net_config: VerifierNetConfig) -> str:
    data = ("suite", "seed_sets", "val_sequences", "max_sequences", "frames_per_sequence", "pos_per_frame",
            "neg_per_frame", "hard_per_frame", "absent_per_sequence", "seed")
    geometry = ("clip_len", "crop_px", "num_bins", "context")
    return repr([getattr(config, k) for k in data] + [getattr(net_config, k) for k in geometry])


def cached_banks(path: Path | None, specs: Sequence[SceneSpec], config: VerifierTrainConfig,
                 net_config: VerifierNetConfig, progress: Callable[[str], None] | None = None
                 ) -> tuple[list[ClipBank], bool]:
    """:func:`build_clip_banks` through an ``.npz`` cache at ``path``, reused when it was made with
    the same data settings, seed and clip geometry (the banks are a pure function of them);
    returns the banks and whether they came from the cache."""
    key = _bank_key(config, net_config)
    if path is not None and path.is_file():
        with np.load(path, allow_pickle=False) as npz:
            if str(npz["key"]) == key:
                owner, names = npz["owner"], [str(n) for n in npz["sequences"]]
                frames, voxels, kinds = npz["frames"], npz["voxels"], npz["kinds"]
                return [ClipBank(frames[owner == i], voxels[owner == i], kinds[owner == i], (name,))
                        for i, name in enumerate(names)], True
        log.warning("clip cache %s was made with other settings: rebuilding", path)
    banks = build_clip_banks(specs, config, net_config, progress=progress)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        owner = np.concatenate([np.full(len(b), i, np.int32) for i, b in enumerate(banks)])
        whole = concat_banks(banks)
        with path.open("wb") as fh:
            np.savez(fh, frames=whole.frames, voxels=whole.voxels, kinds=whole.kinds, owner=owner,
                     sequences=np.array([b.sequences[0] for b in banks]), key=np.array(key))
    return banks, False


def sample_batch(bank: ClipBank, n: int, rng: np.random.Generator, config: VerifierTrainConfig
                 ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.bool_],
                            npt.NDArray[np.float32]]:
    """An augmented batch (module docstring, step 3): frames ``(n, T, S, S)``, voxels
    ``(n, T, B, S, S)``, ``has_events`` ``(n,)`` and labels ``(n,)``."""
    pos, neg = np.flatnonzero(bank.kinds == POS), np.flatnonzero(bank.kinds != POS)
    if not pos.size or not neg.size:
        raise ValueError("the bank needs positive and negative clips")
    idx = np.concatenate([rng.choice(pos, n // 2), rng.choice(neg, n - n // 2)])
    labels = (bank.kinds[idx] == POS).astype(np.float32)
    fr = bank.frames[idx].astype(np.float32)
    vx = bank.voxels[idx].astype(np.float32)
    t_len = fr.shape[1]
    for i in range(n):
        if rng.random() < 0.5:
            fr[i], vx[i] = fr[i, ..., ::-1], vx[i, ..., ::-1]
        if rng.random() < 0.5:
            fr[i], vx[i] = fr[i, ..., ::-1, :], vx[i, ..., ::-1, :]
        if rng.random() < 0.5:
            fr[i] = 255.0 * (fr[i] / 255.0) ** np.float32(math.exp(rng.uniform(-0.5, 0.5)))
        if rng.random() < 0.2:
            vx[i] = -vx[i]
        if t_len > 1 and rng.random() < config.short_history_p:
            keep = int(rng.integers(1, t_len))
            fr[i, :t_len - keep] = fr[i, t_len - keep]
            vx[i, :t_len - keep] = 0.0
    fr += (rng.normal(0.0, 1.0, fr.shape) * rng.uniform(0.0, 4.0, (n, 1, 1, 1))).astype(np.float32)
    has_events = rng.random(n) >= config.frames_only_p
    return fr, vx, has_events, labels


def _auc(pos: npt.NDArray[np.floating], neg: npt.NDArray[np.floating]) -> float:
    """ROC AUC = P(score_pos > score_neg) + P(tie)/2 (Mann-Whitney); NaN when a side is empty."""
    if not pos.size or not neg.size:
        return math.nan
    allv = np.concatenate([pos, neg])
    order = np.argsort(allv, kind="mergesort")
    ranks = np.empty(allv.size, dtype=np.float64)
    sorted_v = allv[order]
    i = 0
    while i < allv.size:  # average ranks over ties
        j = i
        while j + 1 < allv.size and sorted_v[j + 1] == sorted_v[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    return float((ranks[:pos.size].sum() - pos.size * (pos.size + 1) / 2.0) / (pos.size * neg.size))


def bank_metrics(net: VerifierNet, bank: ClipBank, batch: int = 256) -> dict[str, float]:
    """The trained head's ROC AUC on ``bank``: target vs hard / absent / all negatives, with the
    events and frames-only."""
    import torch

    from perception.tracking.longterm.verifier_net import clip_input

    out: dict[str, float] = {}
    for mode in ("events", "frames"):
        logits: list[npt.NDArray[np.float32]] = []
        with torch.no_grad():
            for i in range(0, len(bank), batch):
                vox = bank.voxels[i:i + batch] if mode == "events" else None
                fr, vx = clip_input(bank.frames[i:i + batch], vox)
                logits.append(net(fr, vx).numpy())
        z = np.concatenate(logits) if logits else np.zeros(0, np.float32)
        pos = z[bank.kinds == POS]
        groups = (("hard", bank.kinds == HARD), ("absent", bank.kinds == ABSENT), ("all", bank.kinds != POS))
        for name, sel in groups:
            out[f"auc_{name}_{mode}"] = round(_auc(pos, z[sel]), 4)
    return out


# ---------------------------------------------------------------------------- evaluation protocol
VARIANTS = ("ncc", "net", "net-frames", "net-nofit", "net-frames-nofit")
"""Verifiers the protocol scores: the NCC one (with its sample memory), the net with events and
frames-only, each with the per-target head fit (``net``) and with the trained head only (``nofit``)."""


def _variants(net: VerifierNet) -> dict[str, tuple[Any, bool]]:
    from perception.tracking.longterm.verifier import NCCVerifier
    from perception.tracking.longterm.verifier_net import NetVerifier, NetVerifierConfig

    nofit = NetVerifierConfig(finetune_steps=0, learn_steps=0)
    return {"ncc": (NCCVerifier(), False), "net": (NetVerifier(net), True),
            "net-frames": (NetVerifier(net), False), "net-nofit": (NetVerifier(net, nofit), True),
            "net-frames-nofit": (NetVerifier(net, nofit), False)}


def verification_scores(seq: SimSequence, net: VerifierNet, rng: np.random.Generator,
                        learn_every: int = 10) -> dict[str, npt.NDArray[Any]]:
    """The held-out protocol on one sequence → ``{"kinds": (M,), <variant>: scores (M,)}``.

    Every verifier starts on the first frame with a usable target box (the true one) and sees
    every later frame (``observe``, with events unless frames-only). Scored per frame: the true
    box slightly jittered (:data:`POS`, IoU ≥ 0.7) and up to two of the layer's re-detection
    candidates with IoU < 0.3 (:data:`HARD`: templates = the first and the latest memory sample,
    shape filter against the latest), or while the target is gone its last box (:data:`ABSENT`).
    Every ``learn_every`` frames with a usable box the true box enters the NCC memory and the nets'
    ``learn`` (the update gate of a layer that is right). All boxes scored are context boxes.
    """
    from perception.tracking.longterm.updater import (
        DEFAULT_MIN_CROP_PX,
        SampleMemory,
        context_box,
        make_sample,
    )
    from perception.tracking.longterm.verifier_net import lookalike_boxes, positive_boxes
    from perception.types import BoxPx

    grays, packets = gray_frames(seq), frame_packets(seq)
    boxes = np.asarray(seq.boxes, dtype=np.float64)
    ok = _usable(seq.visible, boxes)
    out: dict[str, list[float]] = {name: [] for name in VARIANTS}
    kinds: list[int] = []
    usable = np.flatnonzero(ok)
    first = None if not usable.size else make_sample(grays[usable[0]], BoxPx(*boxes[usable[0]]), 0)
    if first is None:
        return {"kinds": np.zeros(0, np.uint8), **{n: np.zeros(0) for n in VARIANTS}}
    k0 = int(usable[0])
    variants = _variants(net)
    memory = SampleMemory()
    memory.reset(first, k0)
    last = BoxPx(*boxes[k0])
    for k in range(k0, len(grays)):
        gray = grays[k]
        for verifier, events in variants.values():
            if hasattr(verifier, "observe"):
                verifier.observe(gray, packets[k] if events else None)
        if k == k0:
            for verifier, _ in variants.values():
                verifier.initialize(gray, last)
            continue
        group: list[BoxPx] = []
        if ok[k]:
            gt = last = BoxPx(*boxes[k])
            group = positive_boxes(gt, 1, rng, centre_sd=0.05, scale_sd=0.05)
            samples = memory.samples
            latest = memory.latest
            group += lookalike_boxes(gray, gt, 2, templates=samples[:1] + samples[1:][-1:],
                                     shape_ref=latest.box if latest is not None else gt)
            kinds += [POS] + [HARD] * (len(group) - 1)
        elif not seq.visible[k]:
            group = [last]
            kinds.append(ABSENT)
        if group:
            ctx = [context_box(b, DEFAULT_MIN_CROP_PX) for b in group]
            for name, (verifier, _) in variants.items():
                out[name].extend(verifier.score(gray, ctx, memory.samples))
        if ok[k] and (k - k0) % learn_every == 0:
            sample = make_sample(gray, last, k)
            if sample is not None and memory.offer(sample, k):
                for verifier, _ in variants.values():
                    verifier.learn(gray, last)
    return {"kinds": np.asarray(kinds, dtype=np.uint8), **{n: np.asarray(v) for n, v in out.items()}}


def _evaluate_spec(spec: SceneSpec, weights: bytes) -> dict[str, npt.NDArray[Any]]:
    """Worker: render ``spec`` and run :func:`verification_scores` (one torch thread)."""
    import torch

    from perception.tracking.longterm.verifier_net import loads_verifier
    from sim import render_sequence

    torch.set_num_threads(1)
    return verification_scores(render_sequence(spec), loads_verifier(weights).net,
                               np.random.default_rng([17, spec.seed]))


def evaluate_specs(specs: Sequence[SceneSpec], weights: bytes, *, workers: int = 1,
                   progress: Callable[[str], None] | None = None) -> list[dict[str, npt.NDArray[Any]]]:
    """:func:`verification_scores` on each spec with the net in ``weights`` (bytes), in order."""
    out: list[dict[str, npt.NDArray[Any]]] = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for spec, rec in zip(specs, pool.map(_evaluate_spec, specs, [weights] * len(specs)), strict=True):
            out.append(rec)
            if progress is not None:
                progress(f"evaluated {spec.name}: {rec['kinds'].size} clips")
    return out


def heldout_specs(suite: str) -> list[SceneSpec]:
    """The specs of an evaluation suite; refuses a training suite (it would not be held out)."""
    from sim import suite_specs
    from sim.scene import Split

    specs = suite_specs(suite)
    if any(sp.split is Split.TRAIN for sp in specs):
        raise ValueError(f"suite {suite!r} has training sequences: not a held-out suite")
    return specs


def _best_threshold(pos: npt.NDArray[np.floating], neg: npt.NDArray[np.floating]) -> float:
    """The threshold (accept ``score >= t``) of the best balanced accuracy; midpoints between
    neighbouring distinct scores, the lowest on ties."""
    values = np.unique(np.concatenate([pos, neg]))
    cuts = np.concatenate([[values[0] - 1e-6], (values[:-1] + values[1:]) / 2.0, [values[-1] + 1e-6]])
    tpr = 1.0 - np.searchsorted(np.sort(pos), cuts, side="left") / pos.size
    tnr = np.searchsorted(np.sort(neg), cuts, side="left") / neg.size
    return float(cuts[int(np.argmax(tpr + tnr))])


def summarise(records: Sequence[dict[str, npt.NDArray[Any]]],
              thresholds: dict[str, float] | None = None) -> dict[str, dict[str, float]]:
    """Per variant: ROC AUC of target vs hard and vs absent clips, the threshold (``thresholds``'
    or the best balanced accuracy of target vs hard + absent here), and at it the true-positive
    rate, the true-negative rates and the balanced accuracy of target vs hard."""
    kinds = np.concatenate([r["kinds"] for r in records])
    out: dict[str, dict[str, float]] = {}
    for name in VARIANTS:
        z = np.concatenate([r[name] for r in records]).astype(np.float64)
        pos, hard, absent = z[kinds == POS], z[kinds == HARD], z[kinds == ABSENT]
        if not pos.size or not (hard.size + absent.size):
            continue
        neg = np.concatenate([hard, absent])
        t = thresholds[name] if thresholds is not None else _best_threshold(pos, neg)
        tpr = float(np.mean(pos >= t))
        tnr_hard = float(np.mean(hard < t)) if hard.size else math.nan
        out[name] = {"auc_hard": round(_auc(pos, hard), 4), "auc_absent": round(_auc(pos, absent), 4),
                     "threshold": round(t, 4) if thresholds is None else t, "tpr": round(tpr, 4),
                     "tnr_hard": round(tnr_hard, 4),
                     "tnr_absent": round(float(np.mean(absent < t)), 4) if absent.size else math.nan,
                     "balanced_accuracy_hard": round((tpr + tnr_hard) / 2.0, 4),
                     "n_target": int(pos.size), "n_hard": int(hard.size), "n_absent": int(absent.size)}
    return out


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
