"""``flightsvc train enhancer``: seed A's U-Net (:class:`~perception.enhance.unet.EnhanceNet`),
trained unsupervised on the pairs the online enhancer itself would repair.

Data (training seeds only: :func:`~flightsvc.lab.train.training_specs` refuses other splits):

1. The ``hdr-train`` scenarios (harsh light programs, RGB, gray and IR, with events), at
   ``seed_sets`` seed sets; the last set is held out for validation. Each sequence is rendered on
   the fly and walked frame by frame through a :class:`~perception.enhance.RegionEnhancer` (events
   guide, the shipped window settings) around the true box, jittered.
2. A frame whose region the window would repair (its visibility below ``low_visibility`` of the
   window's best, seed A's selection) gives a **natural** sample: the objective crop, the aligned
   reference, its validity and the key-point map, at the net's size (:func:`net_input`).
3. A well exposed frame is, with probability ``synthetic_p``, also **degraded** (gray, linear
   light times a gain ``logU(1/100, 1/10)`` or ``logU(5, 40)``, over the whole crop or a random
   half-plane band, shot and read noise, 8 bits) and paired with the real window the same way: a
   sample whose truth (the frame before degradation) is kept for validation only. Events are the
   real ones: an event camera sees the same scene whatever the frame camera's exposure.

Training: Adam, cosine learning rate from ``lr``, seed A's loss (MSE to the reference at the key
points + ``alpha`` (0.05) x the structure term elsewhere, :func:`enhancement_loss`), flips and
transposes, batch ``batch_size``, one torch thread, all randomness from ``seed``. Validation: PSNR
of the enhanced crop against the truth on the held-out set's degraded samples, for the net, the
classical repair and no repair.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import numpy.typing as npt
import torch

from perception.enhance import EnhanceConfig, RegionEnhancer, WindowPair
from perception.enhance.classical import classical_enhance
from perception.enhance.region import net_input
from perception.enhance.unet import EnhanceNet, EnhanceNetConfig, enhancement_loss
from perception.enhance.visibility import crop_gray
from perception.events import EventPacket, slice_by_time
from perception.types import BoxPx, Frame, Modality, Observation

if TYPE_CHECKING:
    from sim.scene import SceneSpec
    from sim.sequence import SimSequence

__all__ = ["EnhancerTrainConfig", "PairBank", "degrade", "sequence_samples", "train_enhancer"]

F32 = npt.NDArray[np.float32]


@dataclass(frozen=True, slots=True)
class EnhancerTrainConfig:
    """The recipe's settings (module docstring)."""

    steps: int = 1500
    batch_size: int = 32
    lr: float = 2e-3
    alpha: float = 0.05
    seed: int = 0
    seed_sets: int = 3
    max_sequences: int | None = None
    synthetic_p: float = 0.5
    jitter: float = 0.1
    minutes: float = 25.0
    channels: tuple[int, int, int] = (8, 16, 32)
    size_px: int = 64
    suite: str = "hdr-train"

    def __post_init__(self) -> None:
        if self.seed_sets < 2:
            raise ValueError("seed_sets must be >= 2 (the last is held out for validation)")
        if self.steps < 1 or self.batch_size < 1 or not 0 <= self.synthetic_p <= 1:
            raise ValueError(f"bad training settings {self}")


@dataclass(frozen=True, slots=True, eq=False)
class PairBank:
    """Samples ``(N, 4, S, S)`` (float16) and the truth crop ``(N, S, S)`` (NaN: natural sample)."""

    inputs: npt.NDArray[np.float16]
    truth: npt.NDArray[np.float16]

    def __len__(self) -> int:
        return int(self.inputs.shape[0])

    @staticmethod
    def join(banks: list[PairBank], size: int) -> PairBank:
        if not banks:
            return PairBank(np.empty((0, 4, size, size), np.float16), np.empty((0, size, size), np.float16))
        return PairBank(np.concatenate([b.inputs for b in banks]), np.concatenate([b.truth for b in banks]))


def degrade(image: npt.NDArray[np.uint8], rng: np.random.Generator) -> npt.NDArray[np.uint8]:
    """A badly exposed gray copy of ``image`` (recipe step 3)."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    lin = (gray.astype(np.float32) / 255.0) ** 2.2
    gain = math.exp(rng.uniform(math.log(1 / 100), math.log(1 / 10)) if rng.random() < 0.6
                    else rng.uniform(math.log(5), math.log(40)))
    field = np.full(lin.shape, gain, np.float32)
    if rng.random() < 0.4:  # a band: one side of a random line keeps the light
        h, w = lin.shape
        yy, xx = np.mgrid[0:h, 0:w]
        angle = rng.uniform(0, math.pi)
        d = (xx - rng.uniform(0, w)) * math.cos(angle) + (yy - rng.uniform(0, h)) * math.sin(angle)
        field = np.where(d > 0, np.float32(gain), np.float32(1.0)).astype(np.float32)
    e = lin * field * 10_000.0
    shot = np.sqrt(np.maximum(e, 0)) * rng.standard_normal(e.shape).astype(np.float32)
    e = e + shot + 4.0 * rng.standard_normal(e.shape).astype(np.float32)
    x = np.clip(e / 10_000.0, 0.0, 1.0) ** (1 / 2.2)
    return np.asarray(np.clip(x * 255.0 + 0.5, 0, 255), np.uint8)


def _observations(seq: SimSequence) -> Iterator[tuple[int, Observation]]:
    ts = seq.timestamps_us
    mod = seq.modality
    for k in range(len(seq)):
        t0 = int(ts[k - 1]) if k else seq.events.t0_us
        ev: EventPacket = slice_by_time(seq.events, t0, int(ts[k]) if k else t0)
        yield k, Observation(int(ts[k]), Frame(int(ts[k]), seq.frames[k], mod), ev)


def _box(seq: SimSequence, k: int, rng: np.random.Generator, jitter: float) -> BoxPx | None:
    b = seq.boxes[k]
    if not seq.visible[k] or np.isnan(b).any() or b[2] < 4 or b[3] < 4:
        return None
    j = rng.normal(0.0, jitter, 4)
    return BoxPx(b[0] + j[0] * b[2], b[1] + j[1] * b[3], b[2] * math.exp(j[2]), b[3] * math.exp(j[3]))


def sequence_samples(seq: SimSequence, config: EnhancerTrainConfig, rng: np.random.Generator,
                     enhance: EnhanceConfig | None = None) -> tuple[PairBank, int]:
    """The natural and degraded samples of one rendered sequence (recipe steps 2-3) and the number
    of natural ones."""
    enh = RegionEnhancer(enhance if enhance is not None else EnhanceConfig(method="classical"))
    size = config.size_px
    inputs: list[torch.Tensor] = []
    truth: list[F32] = []
    natural = 0
    for k, obs in _observations(seq):
        box = _box(seq, k, rng, config.jitter)
        if box is not None and k >= 2:
            pair = enh.window_pair(obs, box)
            if pair is not None:
                inputs.append(_sample(pair, size))
                truth.append(np.full((size, size), np.nan, np.float32))
                natural += 1
            elif rng.random() < config.synthetic_p:
                bad_frame = Frame(obs.t_us, degrade(seq.frames[k], rng), Modality.GRAY)
                bad = Observation(obs.t_us, bad_frame, obs.events)
                pair = enh.window_pair(bad, box)
                if pair is not None:
                    inputs.append(_sample(pair, size))
                    real = crop_gray(seq.frames[k], pair.region)
                    small = cv2.resize(real, (size, size), interpolation=cv2.INTER_AREA)
                    truth.append(np.asarray(small, np.float32))
        enh.observe(obs)
    if not inputs:
        return PairBank.join([], size), 0
    return PairBank(torch.cat(inputs).numpy().astype(np.float16), np.stack(truth).astype(np.float16)), natural


def _sample(pair: WindowPair, size: int) -> torch.Tensor:
    return net_input(pair.current, pair.aligned, pair.keypoints, size)


def train_specs(config: EnhancerTrainConfig) -> tuple[list[SceneSpec], list[SceneSpec]]:
    """``(train, validation)`` specs: seed sets of the training suite, the last held out."""
    from flightsvc.lab.train import training_specs
    from sim import suite_specs

    base = training_specs(config.suite, config.max_sequences)
    offset = len(suite_specs(config.suite))
    sets = [[dataclasses.replace(sp, seed=sp.seed + j * offset, name=f"{sp.name}-s{j}") for sp in base]
            for j in range(config.seed_sets)]
    return [sp for s in sets[:-1] for sp in s], sets[-1]


def _bank(specs: list[SceneSpec], config: EnhancerTrainConfig, salt: int,
          progress: Callable[[str], None] | None) -> tuple[PairBank, int]:
    from sim import render_sequence

    banks, natural = [], 0
    for i, spec in enumerate(specs):
        rng = np.random.default_rng([config.seed, salt, spec.seed])
        bank, nat = sequence_samples(render_sequence(spec), config, rng)
        banks.append(bank)
        natural += nat
        if progress is not None:
            progress(f"{i + 1}/{len(specs)} {spec.name}: {len(bank)} samples ({nat} natural)")
    return PairBank.join(banks, config.size_px), natural


def _psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    mse = float(((a - b) ** 2).mean())
    return 10.0 * math.log10(1.0 / max(mse, 1e-10))


def validation_psnr(net: EnhanceNet, bank: PairBank) -> dict[str, float]:
    """Mean PSNR (dB) against the truth on the degraded samples: the net, the classical repair
    (on the same resized inputs) and no repair."""
    from perception.enhance.align import Aligned

    rows = np.flatnonzero(~np.isnan(bank.truth.reshape(len(bank), -1)).any(axis=1))
    out: dict[str, list[float]] = {"none": [], "classical": [], "unet": []}
    eye = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    with torch.inference_mode():
        for r in rows:
            x = torch.from_numpy(bank.inputs[r:r + 1].astype(np.float32))
            t = torch.from_numpy(bank.truth[r].astype(np.float32))
            obj = x[0, 0]
            keyed = int((x[0, 3] > 0.99).sum())
            classical = classical_enhance(obj.numpy(), Aligned(x[0, 1].numpy(), x[0, 2].numpy(), eye, keyed))
            out["none"].append(_psnr(obj, t))
            out["classical"].append(_psnr(torch.from_numpy(classical), t))
            out["unet"].append(_psnr(net(x)[0, 0], t))
    means = {k: float(np.mean(v)) if v else float("nan") for k, v in out.items()}
    return means | {"samples": float(len(rows))}


def _augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    if torch.rand(1, generator=gen).item() < 0.5:
        x = torch.flip(x, dims=[3])
    if torch.rand(1, generator=gen).item() < 0.5:
        x = torch.flip(x, dims=[2])
    if torch.rand(1, generator=gen).item() < 0.5:
        x = x.transpose(2, 3)
    return x


def train_enhancer(config: EnhancerTrainConfig, *, command: str,
                   progress: Callable[[str], None] | None = None) -> tuple[EnhanceNet, dict[str, Any]]:
    """Render, collect, train and validate (module docstring) → ``(net in eval mode, provenance)``."""
    t_start = time.perf_counter()
    torch.set_num_threads(1)
    train, val = train_specs(config)
    bank, natural = _bank(train, config, 1, progress)
    val_bank, val_natural = _bank(val, config, 2, progress)
    if len(bank) < config.batch_size:
        raise ValueError(f"only {len(bank)} training samples: too few to train on")
    t_data = time.perf_counter()
    net = EnhanceNet(EnhanceNetConfig(config.channels, config.size_px), seed=config.seed)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.steps)
    gen = torch.Generator().manual_seed(config.seed)
    data = torch.from_numpy(bank.inputs.astype(np.float32))
    deadline = t_start + config.minutes * 60.0
    losses: list[float] = []
    done = 0
    net.train()
    for step in range(config.steps):
        if time.perf_counter() > deadline:
            break
        idx = torch.randint(0, data.shape[0], (config.batch_size,), generator=gen)
        x = _augment(data[idx], gen)
        loss = enhancement_loss(net(x), x, config.alpha)
        opt.zero_grad()
        loss.backward()  # type: ignore[no-untyped-call]
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        done = step + 1
        if progress is not None and (done % 250 == 0 or done == config.steps):
            progress(f"step {done}/{config.steps} loss {np.mean(losses[-250:]):.5f}")
    net.eval()
    psnr = validation_psnr(net, val_bank)
    prov: dict[str, Any] = {
        "command": command,
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "torch": torch.__version__,
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()},
        "train_sequences": [s.name for s in train],
        "validation_sequences": [s.name for s in val],
        "samples": {"train": len(bank), "train_natural": natural, "validation": len(val_bank),
                    "validation_natural": val_natural},
        "steps_done": done,
        "final_loss": float(np.mean(losses[-100:])) if losses else float("nan"),
        "validation_psnr_db": psnr,
        "seconds": {"data": round(t_data - t_start, 1),
                    "optimisation": round(time.perf_counter() - t_data, 1)},
        "loss": "seed A eq. 2: MSE to the aligned reference at the key points + 0.05 x (1 - SSIM structure "
                "term) to the objective elsewhere (LPIPS replaced: it needs pretrained weights)",
    }
    return net, prov
