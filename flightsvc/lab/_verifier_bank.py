"""The training data of ``flightsvc train verifier`` (:mod:`flightsvc.lab.train_verifier`, whose
docstring gives the recipe): :class:`VerifierTrainConfig`, the training and validation scene specs
(step 1), rendering each sequence with events and mining its target, background, hard and absent
clips into a :class:`ClipBank` (step 2, in worker processes, with an ``.npz`` cache) and the
augmented half-positive batches the optimiser draws from a bank (step 3). The clip kinds
(:data:`POS` ...) and the frame/event helpers are shared with the evaluation protocol.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from perception.tracking.longterm.verifier_net import VerifierNetConfig
    from sim.scene import SceneSpec
    from sim.sequence import SimSequence

__all__ = [
    "ABSENT",
    "BACKGROUND",
    "HARD",
    "KIND_NAMES",
    "POS",
    "ClipBank",
    "VerifierTrainConfig",
    "build_clip_banks",
    "cached_banks",
    "concat_banks",
    "frame_packets",
    "gray_frames",
    "sample_batch",
    "sequence_clips",
    "verifier_train_specs",
]

log = logging.getLogger("flightsvc.lab.train_verifier")
"""The verifier training's logger (the bank cache here, the optimiser in ``train_verifier``)."""

POS, BACKGROUND, HARD, ABSENT = 0, 1, 2, 3
"""Clip kinds (``ClipBank.kinds``); label 1 for :data:`POS` only."""
KIND_NAMES = ("target", "background", "hard", "absent")


@dataclass(frozen=True, slots=True)
class VerifierTrainConfig:
    """Data and schedule of a verifier training run (the recipe)."""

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
    """``(train, validation)`` specs (recipe step 1); refuses non-training suites."""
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
    """The clips of one rendered sequence (recipe step 2)."""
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
    """An augmented batch (recipe step 3): frames ``(n, T, S, S)``, voxels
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

