"""How ``flightsvc train verifier`` (:mod:`flightsvc.lab.train_verifier`) measures a verifier: ROC
AUC (Mann-Whitney) and the trained head's AUCs on a clip bank (the validation curve), the held-out
protocol that runs the NCC verifier and the net variants (with events and frames-only, with and
without the per-target head fit) online over whole rendered sequences (:func:`verification_scores`,
in worker processes), the held-out suite's specs, and the summary table with each variant's
threshold of best balanced accuracy.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from flightsvc.lab._verifier_bank import ABSENT, HARD, POS, ClipBank, _usable, frame_packets, gray_frames

if TYPE_CHECKING:
    from perception.tracking.longterm.verifier_net import VerifierNet
    from sim.scene import SceneSpec
    from sim.sequence import SimSequence

__all__ = ["VARIANTS", "bank_metrics", "evaluate_specs", "heldout_specs", "summarise", "verification_scores"]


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

