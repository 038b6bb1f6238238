"""``flightsvc train boxnet``: supervised training of the tracker's box-size regressor on hdr-train.

Unlike the UDT training of the feature net (:mod:`flightsvc.lab.train`), this uses the simulator's
boxes as labels: the net has to learn how large the target is, which the unsupervised
consistency loss cannot say.

Data (training seeds only; frames, no events):

1. The ``hdr-train`` scenarios at ``seed_sets`` seed sets: set ``j`` is the suite with every seed
   moved by ``j x len(suite)`` (set 0 is hdr-train itself; seeds stay ≥ 1000, the training
   range, disjoint from hdr-dev's 1..99 and hdr-val's 101..299). The last set is held out for the
   validation error in the provenance. Each sequence is rendered frames-only, converted to gray
   and kept (about 10 MB per sequence); ``workers`` processes render in parallel.
2. A sample: a frame ``k0`` with the target visible (box ≥ ``min_box_px``) and a later frame
   ``k ≥ k0`` of the same sequence.
   * **Template**: frame ``k0`` around its box, the box scaled per axis by ``exp(u)``,
     ``u`` = a common ``U(±template_jitter)`` plus a per-axis ``U(±template_jitter/2)``. That is
     the annotation convention the net must follow; jittering it keeps the net from learning the
     simulator's.
   * **Search**: frame ``k`` around a perturbed box: the true size times ``exp(-v)`` (same
     common + per-axis draw with ``size_jitter``), the centre moved by ``N(0, pos_sd)`` of that box
     (clipped at ±0.3).
   * **Label**: ``(dx, dy, log(w_k/w_s) + u_x, log(h_k/h_s) + u_y)``: where the target's box in the
     template's convention lies relative to the search box.
   * Augmentation: a gamma change ``exp(U(±0.5))`` on half the searches (illumination), Gaussian
     noise of ``U(0, 4)`` grey levels, joint horizontal and vertical flips (labels mirrored).
3. Crops: ``cv2.warpAffine`` with :func:`perception.events._voxel.patch_affine`, the tracker's
   map, window = box x ``BoxNetConfig.context``.

Real video (``real``, e.g. ``../shared/data/real/train``): labelled real sequences join the
training data (never the validation set): ``real_fraction`` of every batch is sampled from them
the same way (frames made gray, the annotated boxes as the truth), the rest from the simulator.
The simulator alone taught the net boxes that fit simulated targets and hurt on real footage
(session 12: real check split 0.482 → 0.437 with the net). Folders of the evaluation-only real
data (``check``, ``antiuav``, ``otb_crossing``) are refused.

Training: Adam, one-cycle learning rate to ``lr_max`` over ``steps``, smooth-L1 (β 0.05) on all
four outputs, batch ``batch_size``, one torch thread, everything seeded from ``seed`` (sampling
``default_rng([seed, 3])``, validation ``default_rng([seed, 4])``, init ``BoxNet(seed=seed)``).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from perception.tracking.box_net import BoxNetConfig
    from sim.scene import SceneSpec

__all__ = [
    "BoxSequence",
    "BoxTrainConfig",
    "box_train_specs",
    "fit_box_net",
    "load_real_box_sequences",
    "refuse_evaluation_only",
    "render_box_sequences",
    "sample_box_batch",
    "train_box_net",
]



@dataclass(frozen=True, slots=True)
class BoxTrainConfig:
    """Data and schedule of a box-net training run (module docstring)."""

    suite: str = "hdr-train"
    seed_sets: int = 6
    """Seed sets of the suite to render (the last one is the validation set)."""
    max_sequences: int | None = None
    """Only the first N scenarios of each seed set (smoke runs)."""
    steps: int = 8000
    batch_size: int = 64
    lr_max: float = 2e-3
    min_box_px: float = 3.0
    template_jitter: float = 0.3
    size_jitter: float = 0.5
    pos_sd: float = 0.1
    val_samples: int = 1024
    seed: int = 0
    workers: int = 2
    """Processes rendering the sequences (the result does not depend on it)."""
    real: tuple[str, ...] = ()
    """Directories of labelled real sequences to train on as well (module docstring)."""
    real_fraction: float = 0.3
    """Share of each batch drawn from the real sequences (when ``real`` is given)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.real_fraction <= 1.0:
            raise ValueError(f"real_fraction must be in [0, 1], got {self.real_fraction}")
        for d in self.real:
            refuse_evaluation_only(d)
        if self.seed_sets < 2:
            raise ValueError(f"seed_sets must be >= 2 (one is held out for validation), got {self.seed_sets}")
        if self.steps < 1 or self.batch_size < 1 or self.workers < 1 or self.val_samples < 1:
            raise ValueError(f"steps, batch_size, workers and val_samples must be >= 1 in {self}")
        if min(self.template_jitter, self.size_jitter, self.pos_sd) < 0 or not self.lr_max > 0:
            raise ValueError(f"jitters must be >= 0 and lr_max > 0 in {self}")


class BoxSequence(NamedTuple):
    """One rendered training sequence: gray frames ``(N, H, W)``, boxes ``(N, 4)`` and the indices
    of the frames whose target is usable."""

    frames: npt.NDArray[np.uint8]
    boxes: npt.NDArray[np.float64]
    usable: npt.NDArray[np.intp]


def box_train_specs(config: BoxTrainConfig) -> list[SceneSpec]:
    """The training specs of every seed set (module docstring, step 1); refuses non-training suites."""
    from flightsvc.lab.train import training_specs
    from sim import suite_specs

    base = training_specs(config.suite, config.max_sequences)
    offset = len(suite_specs(config.suite))
    return [dataclasses.replace(sp, seed=sp.seed + j * offset, name=f"{sp.name}-s{j}")
            for j in range(config.seed_sets) for sp in base]


def _render_gray(spec: SceneSpec, min_box_px: float) -> BoxSequence:
    import cv2

    from sim import render_sequence

    seq = render_sequence(spec, events=False)
    frames = seq.frames
    if frames.ndim == 4:
        frames = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames])
    boxes = np.asarray(seq.boxes, dtype=np.float64)
    ok = seq.visible.astype(bool) & ~np.isnan(boxes).any(axis=1)
    ok &= (boxes[:, 2] >= min_box_px) & (boxes[:, 3] >= min_box_px)
    return BoxSequence(frames, boxes, np.flatnonzero(ok))


def render_box_sequences(specs: Sequence[SceneSpec], config: BoxTrainConfig,
                         progress: Callable[[str], None] | None = None) -> list[BoxSequence]:
    """Render ``specs`` (in ``config.workers`` processes, results in spec order)."""
    out: list[BoxSequence] = []
    with ProcessPoolExecutor(max_workers=config.workers) as pool:
        for spec, seq in zip(specs, pool.map(_render_gray, specs, [config.min_box_px] * len(specs)),
                             strict=True):
            out.append(seq)
            if progress is not None:
                progress(f"{spec.name}: {seq.usable.size} usable frames")
    return out


EVALUATION_ONLY = ("check", "antiuav", "otb_crossing")
"""Folder names of ``../shared/data/real`` that are only ever evaluated on."""


def refuse_evaluation_only(path: str) -> None:
    """``ValueError`` when ``path`` lies in an evaluation-only folder of the real data."""
    from pathlib import Path

    hit = [part for part in Path(path).resolve().parts if part in EVALUATION_ONLY]
    if hit:
        raise ValueError(f"{path}: {hit[0]!r} is evaluation-only real data; "
                         "train on ../shared/data/real/train")


def load_real_box_sequences(dirs: Sequence[str], min_box_px: float) -> dict[str, BoxSequence]:
    """The labelled real sequences under ``dirs`` (frames-only folders are skipped) by name, as
    gray :class:`BoxSequence` s: every frame with a box of at least ``min_box_px`` is usable."""
    import cv2

    from flightsvc.io.sequence import discover_sequences

    out: dict[str, BoxSequence] = {}
    for seq in discover_sequences(dirs):
        frames = np.stack([f.image if f.image.ndim == 2 else cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
                           for f in seq.frames()]).astype(np.uint8, copy=False)
        boxes = np.asarray(seq.groundtruth, dtype=np.float64)
        ok = ~np.isnan(boxes).any(axis=1) & np.asarray(seq.visible, dtype=bool)
        ok &= (boxes[:, 2] >= min_box_px) & (boxes[:, 3] >= min_box_px)
        out[seq.name] = BoxSequence(frames, boxes, np.flatnonzero(ok))
    return out


def _jitter(rng: np.random.Generator, r: float) -> npt.NDArray[np.float64]:
    """Per-axis log factors: a common ``U(±r)`` plus a per-axis ``U(±r/2)``."""
    return rng.uniform(-r, r) + rng.uniform(-r / 2.0, r / 2.0, size=2)


def sample_box_batch(
    seqs: Sequence[BoxSequence], n: int, rng: np.random.Generator, config: BoxTrainConfig,
    net_config: BoxNetConfig,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """``n`` (template, search) gray crop pairs ``(n, 2, S, S)`` (not yet standardised) and their
    labels ``(n, 4)`` (module docstring, step 2); crops by the tracker's
    :func:`~perception.tracking.fusion.box_crop`."""
    from perception.tracking.fusion import box_crop
    from perception.types import BoxPx

    pool = [s for s in seqs if s.usable.size >= 2]
    if not pool:
        raise ValueError("no training sequence has two usable frames")

    def crop(img: npt.NDArray[np.uint8], cx: float, cy: float, w: float, h: float) -> npt.NDArray[np.float32]:
        return box_crop(img, BoxPx(cx - w / 2.0, cy - h / 2.0, w, h), net_config)

    s = net_config.crop_px
    x = np.empty((n, 2, s, s), dtype=np.float32)
    y = np.empty((n, 4), dtype=np.float32)
    for i in range(n):
        seq = pool[int(rng.integers(len(pool)))]
        k0 = int(seq.usable[rng.integers(seq.usable.size)])
        later = seq.usable[seq.usable >= k0]
        k = int(later[rng.integers(later.size)])
        x0, y0, w0, h0 = (float(v) for v in seq.boxes[k0])
        gx, gy, gw, gh = (float(v) for v in seq.boxes[k])
        u = _jitter(rng, config.template_jitter)
        v = _jitter(rng, config.size_jitter)
        sw, sh = max(gw * math.exp(-v[0]), 3.0), max(gh * math.exp(-v[1]), 3.0)
        d = np.clip(rng.normal(0.0, config.pos_sd, size=2), -0.3, 0.3)
        gcx, gcy = gx + gw / 2.0, gy + gh / 2.0
        scx, scy = gcx - float(d[0]) * sw, gcy - float(d[1]) * sh
        tpl = crop(seq.frames[k0], x0 + w0 / 2.0, y0 + h0 / 2.0, w0 * math.exp(u[0]), h0 * math.exp(u[1]))
        search = crop(seq.frames[k], scx, scy, sw, sh)
        if rng.random() < 0.5:
            # float32 scalars: the same float32 arithmetic as Python floats under NEP 50, and typed so
            full = np.float32(255.0)
            search = full * (search / full) ** np.float32(math.exp(rng.uniform(-0.5, 0.5)))
        search = search + rng.normal(0.0, rng.uniform(0.0, 4.0), size=search.shape).astype(np.float32)
        label = [float(d[0]), float(d[1]), math.log(gw / sw) + float(u[0]), math.log(gh / sh) + float(u[1])]
        if rng.random() < 0.5:
            tpl, search, label[0] = tpl[:, ::-1], search[:, ::-1], -label[0]
        if rng.random() < 0.5:
            tpl, search, label[1] = tpl[::-1], search[::-1], -label[1]
        x[i, 0], x[i, 1], y[i] = tpl, search, label
    return x, y


def fit_box_net(
    train: Sequence[BoxSequence], val: Sequence[BoxSequence], config: BoxTrainConfig,
    progress: Callable[[str], None] | None = None, real: Sequence[BoxSequence] = (),
) -> tuple[Any, dict[str, Any]]:
    """Train a :class:`~perception.tracking.box_net.BoxNet` on ``train`` (module docstring,
    "Training"); returns the net (eval mode) and facts for the provenance: the validation error on
    ``val`` and that of predicting no change, the loss curve, the training time."""
    import torch
    from torch import nn

    from perception.tracking.box_net import BoxNet, box_input

    torch.set_num_threads(1)
    net = BoxNet(seed=config.seed)
    vx, vy = sample_box_batch(val, config.val_samples, np.random.default_rng([config.seed, 4]), config,
                              net.config)
    val_x, val_y = box_input(vx[:, 0], vx[:, 1]), torch.from_numpy(vy)
    rng = np.random.default_rng([config.seed, 3])
    opt = torch.optim.Adam(net.parameters(), lr=config.lr_max / 25.0)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, config.lr_max, total_steps=config.steps, pct_start=0.1)
    loss_fn = nn.SmoothL1Loss(beta=0.05)
    curve: list[dict[str, float]] = []

    def val_error() -> list[float]:
        with torch.no_grad():
            err = (net(val_x) - val_y).abs().mean(dim=0)
        return [round(float(e), 4) for e in err]

    n_real = round(config.batch_size * config.real_fraction) if real else 0
    t0 = time.monotonic()
    for step in range(config.steps):
        x, y = sample_box_batch(train, config.batch_size - n_real, rng, config, net.config)
        if n_real:
            xr, yr = sample_box_batch(real, n_real, rng, config, net.config)
            x, y = np.concatenate([x, xr]), np.concatenate([y, yr])
        loss = loss_fn(net(box_input(x[:, 0], x[:, 1])), torch.from_numpy(y))
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % 500 == 0 or step == config.steps - 1:
            err = val_error()
            curve.append({"step": step, "loss": round(loss.item(), 5), "val_abs_err_log_w": err[2],
                          "val_abs_err_log_h": err[3]})
            if progress is not None:
                progress(f"step {step}/{config.steps} loss {loss.item():.4f} validation |error| "
                         f"dx {err[0]:.3f} dy {err[1]:.3f} log w {err[2]:.3f} log h {err[3]:.3f}")
    net.eval()
    names = ("dx", "dy", "log_w", "log_h")
    facts = {
        "validation_abs_error": dict(zip(names, val_error(), strict=True)),
        "validation_abs_error_zero_prediction": dict(
            zip(names, [round(float(e), 4) for e in val_y.abs().mean(dim=0)], strict=True)),
        "train_seconds": round(time.monotonic() - t0, 1),
        "loss_curve": curve,
    }
    return net, facts


def train_box_net(
    config: BoxTrainConfig, *, command: str = "", progress: Callable[[str], None] | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Render the data (:func:`box_train_specs`), :func:`fit_box_net` on all seed sets but the last,
    and return the net with its provenance (command, seed, suite and seed sets, git commit, config,
    validation errors on the held-out set)."""
    import torch

    from flightsvc.lab.train import _git_commit

    started = time.monotonic()
    specs = box_train_specs(config)
    seqs = render_box_sequences(specs, config, progress=progress)
    n_val = len(specs) // config.seed_sets
    real = load_real_box_sequences(config.real, config.min_box_px) if config.real else {}
    net, facts = fit_box_net(seqs[:-n_val], seqs[-n_val:], config, progress=progress,
                             real=list(real.values()))
    provenance = {
        "command": command,
        "seed": config.seed,
        "data_suite": config.suite,
        "seed_sets": config.seed_sets,
        "sequences": [sp.name for sp in specs],
        "validation_sequences": [sp.name for sp in specs[-n_val:]],
        "real_sequences": {name: int(r.usable.size) for name, r in real.items()},
        "git_commit": _git_commit(),
        "created_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "torch": torch.__version__,
        "config": dataclasses.asdict(config),
        **facts,
        "wall_seconds": round(time.monotonic() - started, 1),
    }
    return net, provenance
