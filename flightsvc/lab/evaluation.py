"""Evaluation harness: runs a tracker over sequences, owns I/O and timing, scores with OTB metrics.

Plots (:func:`write_plots`) follow the OTB toolkit's one-pass evaluation figures: per tracker the
success curve (fraction of frames with IoU > t, t = 0..1) and the precision curve (fraction of
frames with centre error <= t px, t = 0..50), each averaged over sequences (so the legend's AUC is
the mean per-sequence success AUC, the number in the table, and the precision legend is the mean
precision at 20 px). Rendered with matplotlib's Agg backend, no display needed.

A result that reports no target (``box`` None, or state ``LOST`` whatever box it carries) is a NaN
row in :attr:`SequenceRun.boxes`, so it is scored as "reported absent" and written as
``nan,nan,nan,nan``; on sequences where the target is absent :attr:`SequenceRun.absence` holds
the long-term counts (:class:`~perception.metrics.AbsenceScores`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from flightsvc.io.sequence import Sequence
from perception.metrics import (
    PRECISION_THRESHOLDS_PX,
    SUCCESS_THRESHOLDS,
    AbsenceScores,
    SequenceScores,
    center_errors,
    ious,
    precision_curve,
    score_absence,
    score_sequence,
    success_curve,
)
from perception.tracking import Tracker
from perception.types import BoxPx, TrackState

__all__ = [
    "MAX_STARTS",
    "SRE_PERTURBATIONS",
    "BestOf",
    "PairedDifference",
    "SequenceRun",
    "best_of",
    "bootstrap_ci",
    "mean_curves",
    "paired_difference",
    "perturbed_box",
    "run_tracker",
    "write_plots",
    "write_predictions",
]

_EMPTY = np.empty(0)


@dataclass(frozen=True, slots=True, eq=False)
class SequenceRun:
    """One tracker on one sequence: per-frame boxes (NaN rows = no target), timings, scores."""

    sequence: str
    tracker: str
    boxes: npt.NDArray[np.float64]
    update_ms: npt.NDArray[np.float64]
    scores: SequenceScores
    success: npt.NDArray[np.float64] = field(default_factory=lambda: _EMPTY)
    """Success curve over :data:`~perception.metrics.SUCCESS_THRESHOLDS` (NaN if nothing scored)."""
    precision: npt.NDArray[np.float64] = field(default_factory=lambda: _EMPTY)
    """Precision curve over :data:`~perception.metrics.PRECISION_THRESHOLDS_PX`."""
    absence: AbsenceScores | None = None
    """Absence / re-acquisition counts; ``None`` when the target is never absent (after frame 0)."""

    @property
    def fps(self) -> float:
        median = float(np.median(self.update_ms)) if self.update_ms.size else float("nan")
        return 1000.0 / median if median > 0 else float("nan")


def _first_box(seq: Sequence) -> tuple[int, BoxPx]:
    rows = np.flatnonzero(~np.isnan(seq.groundtruth).any(axis=1))
    if rows.size == 0 or rows[0] != 0:
        raise ValueError(f"{seq.name}: the first frame has no ground-truth box to initialise from")
    x, y, w, h = (float(v) for v in seq.groundtruth[0])
    return 0, BoxPx(x, y, w, h)


SRE_PERTURBATIONS: tuple[tuple[float, float, float], ...] = (
    (0.1, 0.0, 1.0), (0.0, 0.0, 0.9), (0.0, -0.1, 1.0), (0.0, 0.0, 1.1), (-0.1, 0.0, 1.0),
    (0.0, 0.0, 0.8), (0.0, 0.1, 1.0), (0.0, 0.0, 1.2), (-0.1, -0.1, 1.0), (0.1, -0.1, 1.0),
    (-0.1, 0.1, 1.0), (0.1, 0.1, 1.0),
)
"""OTB's spatial-robustness evaluation (Wu et al., CVPR 2013 / TPAMI 2015): the first box shifted
by 10 % of its size in the eight directions, or scaled by 0.8, 0.9, 1.1, 1.2 about its centre;
``(dx, dy, scale)``, ordered so that any first few mix shifts and scales."""
MAX_STARTS = 1 + len(SRE_PERTURBATIONS)


def perturbed_box(box: BoxPx, start: int) -> BoxPx:
    """Start ``start`` of a spatial-robustness run: 0 is ``box``, ``k`` applies
    ``SRE_PERTURBATIONS[k - 1]``."""
    if not 0 <= start < MAX_STARTS:
        raise ValueError(f"start must be in [0, {MAX_STARTS}), got {start}")
    if start == 0:
        return box
    dx, dy, scale = SRE_PERTURBATIONS[start - 1]
    w, h = box.w * scale, box.h * scale
    return BoxPx(box.cx + dx * box.w - w / 2.0, box.cy + dy * box.h - h / 2.0, w, h)


def run_tracker(
    seq: Sequence, tracker: Tracker, *, progress: Callable[[int], None] | None = None,
    start: int = 0,
) -> SequenceRun:
    """OPE: initialise from frame 0's ground truth (``start`` > 0: perturbed as
    :func:`perturbed_box`), then update on every later frame.

    A frame whose result has no box or the ``LOST`` state is a NaN row ("no target reported").
    """
    _, init_box = _first_box(seq)
    init_box = perturbed_box(init_box, start)
    n = len(seq)
    boxes = np.full((n, 4), np.nan)
    times: list[float] = []
    for i, obs in enumerate(seq.observations()):
        if i == 0:
            tracker.initialize(obs, init_box)
            boxes[0] = init_box.as_tuple()
        else:
            t0 = time.perf_counter()
            result = tracker.update(obs)
            times.append((time.perf_counter() - t0) * 1e3)
            if result.box is not None and result.state is not TrackState.LOST:
                boxes[i] = result.box.as_tuple()
        if progress is not None:
            progress(1)
    scores = score_sequence(boxes, seq.groundtruth, seq.visible)
    vis = seq.visible
    succ = success_curve(ious(boxes, seq.groundtruth, vis))
    prec = precision_curve(center_errors(boxes, seq.groundtruth, vis))
    absence = score_absence(boxes, seq.groundtruth, vis)
    return SequenceRun(seq.name, tracker.name, boxes, np.array(times), scores, succ, prec,
                       absence if absence.absent_frames else None)


@dataclass(frozen=True, slots=True)
class PairedDifference:
    """Per-sequence score differences ``b - a`` over the same sequences: their mean, the standard
    error of that mean (sample std / sqrt(n)), and how many sequences went up / down."""

    mean: float
    se: float
    n: int
    better: int
    worse: int
    ci95: tuple[float, float] = (float("nan"), float("nan"))
    """Percentile bootstrap 95 % interval of the mean difference (sequences resampled with
    replacement, 10,000 times, seeded); NaN with fewer than two pairs."""


BOOTSTRAP_RESAMPLES = 10_000


def bootstrap_ci(d: npt.NDArray[np.float64], resamples: int = BOOTSTRAP_RESAMPLES,
                 seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap 95 % interval of ``d.mean()`` (seeded: the same scores give the same
    interval); NaN for fewer than two values."""
    if d.size < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, d.size, size=(resamples, d.size))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def paired_difference(a: SequenceABC[float], b: SequenceABC[float]) -> PairedDifference:
    """How much ``b`` beats ``a`` on the same sequences, with its sampling noise.

    A few sequences with 4-8 px targets swing by +-0.3 AUC between nearly identical trackers, so a
    difference of means is only worth reading next to its standard error and its bootstrap
    interval (:func:`bootstrap_ci`). Sequences where either score is NaN are left out; fewer than
    two pairs give a NaN standard error and interval.
    """
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"need two equal-length 1-D score lists, got {x.shape} and {y.shape}")
    d = (y - x)[np.isfinite(x) & np.isfinite(y)]
    n = int(d.size)
    mean = float(d.mean()) if n else float("nan")
    se = float(d.std(ddof=1) / np.sqrt(n)) if n >= 2 else float("nan")
    return PairedDifference(mean, se, n, int((d > 0).sum()), int((d < 0).sum()), bootstrap_ci(d))


@dataclass(frozen=True, slots=True)
class BestOf:
    """Per-sequence best of several trackers (:func:`best_of`)."""

    mean: float
    """Mean over sequences of the best tracker's score on each."""
    wins: dict[str, int]
    """How many sequences each tracker was the best on (ties go to the first listed)."""


def best_of(scores: Mapping[str, SequenceABC[float]]) -> BestOf:
    """Mean of the per-sequence maximum over trackers: what choosing the right tracker for each
    sequence, with hindsight, would score.

    It bounds any scheme that picks one of these trackers per sequence (a fusion that falls back
    to whichever branch works), so a target above it needs a tracker that beats all of them on
    some sequences. Sequences where any score is NaN are left out.
    """
    names = list(scores)
    if not names:
        raise ValueError("need at least one tracker")
    if len({len(scores[n]) for n in names}) != 1:
        raise ValueError("every tracker needs one score per sequence, in the same order")
    table = np.asarray([scores[n] for n in names], dtype=np.float64)
    table = table[:, np.isfinite(table).all(axis=0)]
    if table.shape[1] == 0:
        return BestOf(float("nan"), dict.fromkeys(names, 0))
    winner = table.argmax(axis=0)
    return BestOf(float(table.max(axis=0).mean()), {n: int((winner == i).sum()) for i, n in enumerate(names)})


def mean_curves(runs: SequenceABC[SequenceRun]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Success and precision curves averaged over the runs' sequences (NaN-curved ones left out)."""
    succ = [r.success for r in runs if r.success.size and not np.isnan(r.success).all()]
    prec = [r.precision for r in runs if r.precision.size and not np.isnan(r.precision).all()]
    s = np.mean(succ, axis=0) if succ else np.full(SUCCESS_THRESHOLDS.shape, np.nan)
    p = np.mean(prec, axis=0) if prec else np.full(PRECISION_THRESHOLDS_PX.shape, np.nan)
    return np.asarray(s, dtype=np.float64), np.asarray(p, dtype=np.float64)


def write_plots(runs: Mapping[str, SequenceABC[SequenceRun]], out_dir: Path, *,
                title: str = "OPE") -> tuple[Path, Path]:
    """OTB-style ``success.png`` and ``precision.png`` in ``out_dir``: one curve per tracker.

    ``runs`` maps tracker name → its runs (one per sequence). Legends carry the success AUC and
    precision@20 px, trackers sorted best first as in the OTB toolkit.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    curves = {name: mean_curves(rs) for name, rs in runs.items() if rs}
    n_seq = max((len(rs) for rs in runs.values()), default=0)
    paths: list[Path] = []
    specs = (
        ("success", 0, SUCCESS_THRESHOLDS, "Overlap threshold (IoU)", "Success rate",
         "Success plots of " + title, "AUC"),
        ("precision", 1, PRECISION_THRESHOLDS_PX, "Location error threshold (px)", "Precision",
         "Precision plots of " + title, "P@20"),
    )
    for fname, idx, xs, xlabel, ylabel, ttl, key in specs:
        def score(curve: npt.NDArray[np.float64], idx: int = idx) -> float:
            if idx == 0:
                return float(np.mean(curve))
            return float(curve[int(np.searchsorted(PRECISION_THRESHOLDS_PX, 20.0))])

        def rank(name: str, idx: int = idx) -> float:
            value = score(curves[name][idx])
            return -value if np.isfinite(value) else 1.0

        order = sorted(curves, key=rank)
        fig, ax = plt.subplots(figsize=(6.0, 4.5), dpi=100)
        for name in order:
            curve = curves[name][idx]
            ax.plot(xs, curve, linewidth=1.8, label=f"{name} [{score(curve):.3f}]")
        ax.set_xlim(float(xs[0]), float(xs[-1]))
        ax.set_ylim(0.0, 1.0)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(f"{ttl} ({n_seq} sequences)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower left" if idx == 0 else "lower right", fontsize=8,
                  title=key, title_fontsize=8)
        fig.tight_layout()
        path = out_dir / f"{fname}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths[0], paths[1]


def write_predictions(path: Path, boxes: npt.NDArray[np.float64]) -> None:
    """``x,y,w,h`` per frame (pixels, top-left, float); ``nan,nan,nan,nan`` where no target."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [
        "nan,nan,nan,nan" if np.isnan(row).any() else ",".join(f"{v:.3f}" for v in row)
        for row in boxes
    ]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
