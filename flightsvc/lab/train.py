"""``flightsvc train tracker``: UDT/ED-DCFNet unsupervised training of the fusion net on hdr-train.

Data pipeline (training seeds only — :func:`build_bank` refuses any spec whose split is not
``train``, so hdr-dev can never leak in):

1. Each hdr-train sequence is rendered in memory (:func:`sim.render_sequence`, frames + events),
   turned into ``samples_per_sequence`` triplets and dropped, so memory stays at one sequence plus
   the crop bank (a few hundred MB).
2. A triplet is three frames ``k0 < k1 < k2`` (gaps drawn in ``[1, max_gap]``) where the target is
   visible with a box of at least ``min_box_px``. The template window is the DCFNet window
   ``box·(1 + padding)`` around the template's GT box, scaled by ``exp(U(±ln(1 + scale_jitter)))``;
   each search window is centred on *its* frame's GT box (``search_centre="own"``) or, as in UDT,
   where the template was (``"template"``: the target has really moved inside the search crops),
   moved by ``U(±search_shift)`` of the window, at the template scale times
   ``exp(U(±ln(1 + search_scale_jitter)))``. The ground truth only places the crops: the loss
   never sees a label other than the centred Gaussian (UDT is unsupervised).
3. Frame crops use :func:`perception.tracking.fusion.crop_frame` and voxel crops
   :func:`perception.events._voxel.voxel_patch` with the events of ``[t_{k-1}, t_k)`` and that
   window as the time normalisation — exactly what the online tracker feeds the net.

Real video (``real``, e.g. ``../shared/data/real/train``; issue 15): the labelled real sequences
give triplets the same way (their boxes only place the crops), with empty voxels (no event
camera); ``sim=False`` trains on them alone. ``train_branches="frames"`` trains only the frame
encoder and frame skip, from ``init`` (e.g. the shipped weights, whose event branch and shared
decoder then stay exactly as they are). The evaluation-only real folders are refused.

Training: :func:`perception.tracking.train_udt.train_step` (forward-forward-backward consistency,
0.5/0.3/0.2 domain weights, worst-10 % drop, the ED-DCFNet augmentations) on random batches of
the bank, SGD momentum 0.9, learning rate log-linear from ``lr_start`` to ``lr_end`` over
``steps`` (the reference's ``logspace(-2, -5, epochs)`` per step). Everything is seeded from
``seed`` (bank sampling, batches, augmentations, init) and runs on one thread, so the same command
on the same torch build reproduces the shipped weights. ``minutes`` is a safety cap only: if it
stops the run early the provenance says so (``stopped_early``).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import math
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:  # torch is imported by the functions that need it, not by TrainConfig's users
    from perception.tracking.fusion_net import FusionNet
    from perception.tracking.weights import LoadedWeights
    from sim.scene import SceneSpec

__all__ = [
    "TrainConfig",
    "TrainResult",
    "TripletBank",
    "build_bank",
    "read_weights",
    "sequence_triplets",
    "train_on_bank",
    "train_tracker",
    "training_specs",
    "write_weights",
]

log = logging.getLogger("flightsvc.lab.train")

Window = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class TrainConfig:
    """Data and schedule settings of a training run (module docstring)."""

    suite: str = "hdr-train"
    crop_px: int = 64
    num_bins: int = 5
    padding: float = 2.0
    samples_per_sequence: int = 160
    max_gap: int = 4
    min_box_px: float = 3.0
    scale_jitter: float = 0.1
    search_shift: float = 0.1
    search_scale_jitter: float = 0.05
    search_centre: Literal["own", "template"] = "template"
    """Centre of the search crops: each frame's own GT box, or the template's (module docstring)."""
    bias: bool = False
    """Conv biases in the trained net (:attr:`perception.tracking.fusion_net.NetConfig.bias`)."""
    train_branches: Literal["all", "events", "frames"] = "events"
    """``events``: keep the frame encoder, frame skip and the shared decoder at their seeded random
    init and train only the event encoder and event skip (the random frame features measured
    better than trained ones, docs/TRACKER.md). ``frames``: train only the frame encoder and frame
    skip (the event branch and the decoder as ``init`` has them)."""
    real: tuple[str, ...] = ()
    """Directories of labelled real sequences to take triplets from too (module docstring)."""
    sim: bool = True
    """Take triplets from ``suite`` (``False``: from ``real`` only)."""
    init: str | None = None
    """A weights file to start from (default: the seeded random init)."""
    batch_size: int = 32
    steps: int = 1000
    lr_start: float = 1e-2
    lr_end: float = 1e-4
    log_every: int = 50
    seed: int = 0
    minutes: float = 60.0
    max_sequences: int | None = None
    """Use only the first N training sequences (smoke runs)."""
    feature_window: bool = True
    """Multiply the features by the tracker's cosine window in training too (UDT trains without it).
    With zero-padded convs, unwindowed features can satisfy the consistency loss with
    crop-position patterns near the border that the tracker's window then removes."""

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 2 or self.samples_per_sequence < 1:
            raise ValueError(f"bad sizes in {self}")
        if self.max_gap < 1 or self.crop_px % 8:
            raise ValueError(f"max_gap must be >= 1 and crop_px a multiple of 8: {self}")
        if self.train_branches not in ("all", "events", "frames"):
            raise ValueError("train_branches must be 'all', 'events' or 'frames', "
                             f"got {self.train_branches!r}")
        if not self.sim and not self.real:
            raise ValueError("no training data: give real sequences or keep the simulator")
        from flightsvc.lab.train_box import refuse_evaluation_only

        for d in self.real:
            refuse_evaluation_only(d)
        if self.search_centre not in ("own", "template"):
            raise ValueError(f"search_centre must be 'own' or 'template', got {self.search_centre!r}")
        if not 0 < self.lr_end <= self.lr_start:
            raise ValueError("need 0 < lr_end <= lr_start")


@dataclass(frozen=True, slots=True, eq=False)
class TripletBank:
    """Training triplets: ``frames`` ``(N, 3, S, S)`` uint8, ``voxels`` ``(N, 3, B, S, S)`` float16."""

    frames: npt.NDArray[np.uint8]
    voxels: npt.NDArray[np.float16]
    sequences: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.frames.shape[0])


@dataclass(slots=True)
class TrainResult:
    """What a run produced: the weights bytes, its provenance and the per-step losses."""

    weights: bytes
    provenance: dict[str, Any]
    losses: list[float] = field(default_factory=list)


def _window(cx: float, cy: float, w: float, h: float, pad: float, scale: float) -> Window:
    ww, wh = w * pad * scale, h * pad * scale
    return (cx - ww / 2.0, cy - wh / 2.0, ww, wh)


def sequence_triplets(
    frames: npt.NDArray[np.uint8],
    timestamps_us: npt.NDArray[np.int64],
    events: npt.NDArray[np.void],
    sensor_wh: tuple[int, int],
    boxes: npt.NDArray[np.float64],
    visible: npt.NDArray[np.bool_],
    rng: np.random.Generator,
    config: TrainConfig,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float16]]:
    """Up to ``samples_per_sequence`` triplets of one sequence (module docstring, steps 2-3).

    ``events`` must be sorted by time (an :class:`~perception.events.EventPacket`'s array).
    Returns empty arrays when the sequence has no usable frames.
    """
    from perception.events import voxel_patch
    from perception.tracking.fusion import crop_frame

    cfg = config
    s, nb = cfg.crop_px, cfg.num_bins
    n = int(timestamps_us.size)
    ok = visible.astype(bool) & ~np.isnan(boxes).any(axis=1)
    ok[1:] &= (boxes[1:, 2] >= cfg.min_box_px) & (boxes[1:, 3] >= cfg.min_box_px)
    ok[0] = False  # frame 0 has no preceding event interval
    t = events["t"]
    out_f = np.zeros((cfg.samples_per_sequence, 3, s, s), dtype=np.uint8)
    out_v = np.zeros((cfg.samples_per_sequence, 3, nb, s, s), dtype=np.float16)
    pad = 1.0 + cfg.padding
    kept = 0
    for _ in range(cfg.samples_per_sequence * 4):
        if kept == cfg.samples_per_sequence:
            break
        gaps = rng.integers(1, cfg.max_gap + 1, size=2)
        if n - 1 - int(gaps.sum()) < 1:
            break
        k0 = int(rng.integers(1, n - int(gaps.sum())))
        ks = (k0, k0 + int(gaps[0]), k0 + int(gaps.sum()))
        if not all(ok[k] for k in ks):
            continue
        scale = math.exp(rng.uniform(-1.0, 1.0) * math.log1p(cfg.scale_jitter))
        for j, k in enumerate(ks):
            x, y, w, h = (float(v) for v in boxes[k if cfg.search_centre == "own" else k0])
            cx, cy, sc = x + w / 2.0, y + h / 2.0, scale
            if j > 0:
                sc = scale * math.exp(rng.uniform(-1.0, 1.0) * math.log1p(cfg.search_scale_jitter))
                shift = rng.uniform(-cfg.search_shift, cfg.search_shift, size=2)
                cx += float(shift[0]) * w * pad * sc
                cy += float(shift[1]) * h * pad * sc
            win = _window(cx, cy, w, h, pad, sc)
            out_f[kept, j] = np.clip(crop_frame(frames[k], [win], s)[0, 0], 0, 255).astype(np.uint8)
            t0, t1 = int(timestamps_us[k - 1]), int(timestamps_us[k])
            i0, i1 = np.searchsorted(t, [t0, t1], side="left")
            vox = voxel_patch(events[i0:i1], sensor_wh[0], sensor_wh[1], [win], s, num_bins=nb,
                              t_range=(t0, max(t0, t1 - 1)))
            out_v[kept, j] = vox[0].astype(np.float16)
        kept += 1
    return out_f[:kept], out_v[:kept]


def training_specs(suite: str, max_sequences: int | None = None) -> list[SceneSpec]:
    """The specs of ``suite`` (its first ``max_sequences``); ValueError if any is not a training
    sequence, so an evaluation suite can never be trained on."""
    from sim import suite_specs
    from sim.scene import Split

    specs = suite_specs(suite)[:max_sequences]
    bad = [sp.name for sp in specs if sp.split is not Split.TRAIN]
    if bad:
        raise ValueError(f"suite {suite!r} has non-training sequences {bad}: refusing to train on them")
    return specs


def build_bank(
    config: TrainConfig, *, progress: Callable[[str], None] | None = None,
) -> TripletBank:
    """Render the training suite one sequence at a time and collect its triplets (training seeds only)."""
    from sim import render_sequence

    specs = training_specs(config.suite, config.max_sequences) if config.sim else []
    rng = np.random.default_rng([config.seed, 1])
    frames: list[npt.NDArray[np.uint8]] = []
    voxels: list[npt.NDArray[np.float16]] = []
    names: list[str] = [sp.name for sp in specs]
    for spec in specs:
        seq = render_sequence(spec)
        f, v = sequence_triplets(seq.frames, seq.timestamps_us, seq.events.events,
                                 (seq.width, seq.height), seq.boxes, seq.visible, rng, config)
        frames.append(f)
        voxels.append(v)
        if progress is not None:
            progress(f"{spec.name}: {len(f)} triplets")
        del seq
    if config.real:
        from flightsvc.io.sequence import discover_sequences
        from perception.events import make_events

        no_events = make_events([], [], [], [])
        for real in discover_sequences(config.real):
            imgs = np.stack([fr.image for fr in real.frames()])
            h, w = imgs.shape[1:3]
            boxes = np.asarray(real.groundtruth, dtype=np.float64)
            f, v = sequence_triplets(imgs, np.asarray(real.timestamps_us, dtype=np.int64), no_events, (w, h),
                                     boxes, np.asarray(real.visible, dtype=bool), rng, config)
            frames.append(f)
            voxels.append(v)
            names.append(f"real:{real.name}")
            if progress is not None:
                progress(f"real {real.name}: {len(f)} triplets")
    if not frames or sum(len(f) for f in frames) < config.batch_size:
        raise ValueError("not enough training triplets")
    return TripletBank(np.concatenate(frames), np.concatenate(voxels), tuple(names))


def _windowed_net_class() -> type[Any]:
    from perception.tracking.dcf import cosine_window
    from perception.tracking.fusion_net import BranchFeatures, FusionNet

    class WindowedNet(FusionNet):
        """FusionNet whose features are multiplied by the cosine window (same parameters)."""

        def forward(self, frames: Any, voxels: Any, frame_weight: float = 1.0) -> BranchFeatures:
            feats = super().forward(frames, voxels, frame_weight)
            ref = feats.frames if feats.frames is not None else feats.events
            assert ref is not None
            win = cosine_window(int(ref.shape[-1]))
            return BranchFeatures(None if feats.frames is None else feats.frames * win,
                                  None if feats.events is None else feats.events * win)

    return WindowedNet


def _WindowedNet(config: Any, *, seed: int) -> Any:  # noqa: N802 (a class factory)
    return _windowed_net_class()(config, seed=seed)


def _bank_key(cfg: TrainConfig) -> str:
    keys: tuple[str, ...] = (
        "suite", "crop_px", "num_bins", "padding", "samples_per_sequence", "max_gap", "min_box_px",
        "scale_jitter", "search_shift", "search_scale_jitter", "seed", "max_sequences")
    if cfg.search_centre != "own":  # keeps the key (and caches) of runs made before the option
        keys = (*keys, "search_centre")
    return repr([getattr(cfg, k) for k in keys])


def _save_bank(path: Path, bank: TripletBank, cfg: TrainConfig) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as fh:
        np.savez(fh, frames=bank.frames, voxels=bank.voxels,
                 sequences=np.array(bank.sequences), key=np.array(_bank_key(cfg)))


def _load_bank(path: Path, cfg: TrainConfig) -> TripletBank | None:
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as npz:
        if str(npz["key"]) != _bank_key(cfg):
            log.warning("bank cache %s was made with other settings: rebuilding", path)
            return None
        return TripletBank(npz["frames"], npz["voxels"], tuple(str(s) for s in npz["sequences"]))


def _git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,  # noqa: S607
                             check=True, timeout=10, cwd=Path(__file__).resolve().parent)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],  # noqa: S607
                               capture_output=True, text=True, check=True, timeout=10,
                               cwd=Path(__file__).resolve().parent).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() + ("+dirty" if dirty else "")


def _loss_summary(losses: Sequence[float], every: int) -> list[dict[str, float]]:
    out: list[dict[str, float]] = []
    for i in range(0, len(losses), every):
        chunk = losses[i:i + every]
        out.append({"step": float(i + len(chunk)), "mean_loss": float(np.mean(chunk))})
    return out


def train_on_bank(
    bank: TripletBank,
    config: TrainConfig,
    *,
    show_progress: bool = False,
    on_log: Callable[[int, float, float], None] | None = None,
) -> tuple[Any, list[float], dict[str, Any]]:
    """The training loop (module docstring) → ``(net, per-step losses, run facts)``."""
    import torch
    from tqdm import tqdm

    from perception.tracking.fusion_net import FusionNet, NetConfig
    from perception.tracking.train_udt import UDTConfig, make_optimizer, train_step

    cfg = config
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng([cfg.seed, 2])
    net_cls = _WindowedNet if cfg.feature_window else FusionNet
    net = net_cls(NetConfig(num_bins=cfg.num_bins, bias=cfg.bias), seed=cfg.seed)
    if cfg.init is not None:
        start = read_weights(Path(cfg.init)).net
        if start.config != net.config:
            raise ValueError(f"{cfg.init}: its net config {start.config} is not the training's {net.config}")
        net.load_state_dict(start.state_dict())
    frozen_parts = {"events": (net.enc_f, net.feat_f, net.dec), "frames": (net.enc_e, net.feat_e, net.dec),
                    "all": ()}[cfg.train_branches]
    for frozen in frozen_parts:
        frozen.requires_grad_(False)
    udt = UDTConfig(padding=cfg.padding, lr=cfg.lr_start)
    opt = make_optimizer(net, udt)
    losses: list[float] = []
    t_start = time.perf_counter()
    stopped_early = False
    ratio = cfg.lr_end / cfg.lr_start
    with tqdm(total=cfg.steps, desc="train", unit="step", disable=not show_progress) as bar:
        for step in range(cfg.steps):
            if time.perf_counter() - t_start > cfg.minutes * 60.0:
                stopped_early = True
                log.warning("time cap of %.1f min reached after %d steps", cfg.minutes, step)
                break
            lr = cfg.lr_start * ratio ** (step / max(1, cfg.steps - 1))
            for group in opt.param_groups:
                group["lr"] = lr
            idx = rng.integers(0, len(bank), size=cfg.batch_size)
            fr = bank.frames[idx].astype(np.float32)
            vx = bank.voxels[idx].astype(np.float32)
            parts = train_step(net, opt, fr, vx, rng=rng, config=udt)
            loss = float(parts.total.detach())
            if not math.isfinite(loss):
                raise FloatingPointError(f"loss became {loss} at step {step}")
            losses.append(loss)
            bar.update(1)
            if (step + 1) % cfg.log_every == 0:
                mean = float(np.mean(losses[-cfg.log_every:]))
                bar.set_postfix(loss=f"{mean:.3f}", lr=f"{lr:.1e}")
                if on_log is not None:
                    on_log(step + 1, mean, lr)
    net.eval()
    facts = {"steps_done": len(losses), "stopped_early": stopped_early,
             "train_seconds": round(time.perf_counter() - t_start, 1)}
    return net, losses, facts


def train_tracker(
    out_path: Path | None,
    *,
    minutes: float = 60.0,
    steps: int = 2000,
    seed: int = 0,
    config: TrainConfig | None = None,
    command: str = "",
    show_progress: bool = False,
    bank: TripletBank | None = None,
    bank_cache: Path | None = None,
) -> TrainResult:
    """Build the bank (unless given), train, write the weights file to ``out_path`` (if given).

    ``bank_cache``: an ``.npz`` holding the crop bank; loaded when it exists and was made with the
    same data settings and seed, else built and written there (saves the ~4 min of rendering on a
    re-run; the bank is a pure function of the config and seed, so results do not change).
    """
    import torch

    base = config if config is not None else TrainConfig()
    cfg = dataclasses.replace(base, minutes=minutes, steps=steps, seed=seed)
    t0 = time.perf_counter()
    torch.set_num_threads(1)
    if bank is None and bank_cache is not None:
        bank = _load_bank(bank_cache, cfg)
    if bank is None:
        bank = build_bank(cfg, progress=lambda msg: log.info("bank %s", msg))
        if bank_cache is not None:
            _save_bank(bank_cache, bank, cfg)
    bank_s = time.perf_counter() - t0
    log.info("bank: %d triplets from %d sequences in %.0f s", len(bank), len(bank.sequences), bank_s)

    def on_log(step: int, loss: float, lr: float) -> None:
        log.info("step %d/%d loss %.4f lr %.2e", step, cfg.steps, loss, lr)

    net, losses, facts = train_on_bank(bank, cfg, show_progress=show_progress, on_log=on_log)
    every = max(1, len(losses) // 20)
    prov: dict[str, Any] = {
        "command": command,
        "seed": cfg.seed,
        "data_suite": cfg.suite,
        "data_sequences": list(bank.sequences),
        "triplets": len(bank),
        "git_commit": _git_commit(),
        "date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "torch": torch.__version__,
        "config": dataclasses.asdict(cfg),
        "bank_seconds": round(bank_s, 1),
        "wall_seconds": round(time.perf_counter() - t0, 1),
        "loss_first": losses[0] if losses else None,
        "loss_last_window": float(np.mean(losses[-every:])) if losses else None,
        "loss_curve": _loss_summary(losses, every),
        **facts,
    }
    from perception.tracking.weights import dumps_weights

    data = dumps_weights(net, prov)
    if out_path is not None:
        write_weights_bytes(out_path, data)
    return TrainResult(data, prov, losses)


def write_weights_bytes(path: Path, data: bytes) -> None:
    """Write a weights file atomically (temp file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def write_weights(path: Path, net: Any, provenance: dict[str, Any]) -> None:
    """Serialise ``net`` with ``provenance`` to ``path`` (``perception.tracking.weights.dumps_weights``)."""
    from perception.tracking.weights import dumps_weights

    write_weights_bytes(path, dumps_weights(net, provenance))


def read_weights(path: Path) -> LoadedWeights[FusionNet]:
    """Read a weights file (the file I/O side; ``perception.tracking.weights.loads_weights`` parses)."""
    from perception.tracking.weights import WeightsError, loads_weights

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise WeightsError(f"cannot read weights file {path}: {exc}") from exc
    try:
        return loads_weights(data)
    except WeightsError as exc:
        raise WeightsError(f"{path}: {exc}") from exc
