"""``flightsvc eval-enhance``: image quality of the search-region enhancement where truth exists.

The simulator renders each sequence of a suite together with its *well-exposed rendering*
(:attr:`sim.sequence.SimSequence.well_exposed`: the same radiance, noise-free, exposed so that the
target's neighbourhood averages 0.18 in linear light). Every variant's
:class:`~perception.enhance.RegionEnhancer` follows the true box; on the frames it repairs, the
repaired search region and the unrepaired one are scored against the well-exposed rendering of the
same pixels (PSNR, SSIM, gray in [0, 1]). The choice of frames does not depend on the variant
(seed A's selection looks at visibility only), so the rows are paired. The frames repaired from
the anchor (the window held no good frame) are tone-matched by every variant alike and counted
apart.

Per sequence, the worst repaired frame (lowest PSNR before repair) is written as a PNG: before,
each variant, truth, side by side.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt

from perception.enhance import EnhanceConfig, RegionEnhancer
from perception.enhance.unet import EnhanceNet
from perception.enhance.visibility import crop_gray
from perception.events import slice_by_time
from perception.metrics import psnr, ssim
from perception.types import BoxPx, Frame, Observation

if TYPE_CHECKING:
    from sim.scene import SceneSpec
    from sim.sequence import SimSequence

__all__ = ["VARIANTS", "QualityRow", "quality_of_sequence", "variant_enhancers", "write_worst_png"]

F32 = npt.NDArray[np.float32]

VARIANTS: Mapping[str, tuple[str, str]] = {
    "classical": ("classical", "events"),
    "unet-events": ("unet", "events"),
    "unet-random": ("unet", "random"),
    "unet-rgb": ("unet", "rgb"),
}
"""Variant → (method, key-point guide): seed A's ablation plus the classical repair."""


@dataclass(slots=True)
class QualityRow:
    """Sums over the repaired frames of one sequence, per variant (``none``: before repair)."""

    sequence: str
    window_frames: int = 0
    anchor_frames: int = 0
    psnr: dict[str, list[float]] = field(default_factory=dict)
    ssim: dict[str, list[float]] = field(default_factory=dict)


def variant_enhancers(net: EnhanceNet | None) -> dict[str, RegionEnhancer]:
    """One enhancer per variant (the ``unet`` ones only with a net)."""
    out = {}
    for name, (method, guide) in VARIANTS.items():
        if method == "unet" and net is None:
            continue
        out[name] = RegionEnhancer(EnhanceConfig(method=method, keypoints=guide), net)  # type: ignore[arg-type]
    return out


def _truth_box(seq: SimSequence, k: int) -> BoxPx | None:
    b = seq.boxes[k]
    if not seq.visible[k] or np.isnan(b).any() or b[2] < 2 or b[3] < 2:
        return None
    return BoxPx(*(float(v) for v in b))


def quality_of_sequence(seq: SimSequence, enhancers: Mapping[str, RegionEnhancer],
                        ) -> tuple[QualityRow, list[F32] | None]:
    """Score every variant on ``seq`` (rendered with ``well_exposed``) → the row and the worst
    frame's crops ``[before, *variants, truth]`` (``None`` when nothing was repaired)."""
    if seq.well_exposed is None:
        raise ValueError(f"{seq.name}: rendered without the well-exposed frames")
    row = QualityRow(seq.name)
    for e in enhancers.values():
        e.reset()
    worst: tuple[float, list[F32]] | None = None
    ts = seq.timestamps_us
    for k in range(len(seq)):
        t = int(ts[k])
        events = slice_by_time(seq.events, int(ts[k - 1]) if k else t, t)
        obs = Observation(t, Frame(t, seq.frames[k], seq.modality), events)
        box = _truth_box(seq, k)
        outs = {name: e(obs, box) for name, e in enhancers.items()}
        done = [name for name, o in outs.items() if o is not obs]
        if not done:
            continue
        first = enhancers[done[0]].last
        assert first is not None
        truth = crop_gray(seq.well_exposed[k], first.region)
        window_start = int(ts[max(k - enhancers[done[0]].config.window, 0)])
        if first.keypoints == 0 and first.reference_t_us < window_start:
            row.anchor_frames += 1
        else:
            row.window_frames += 1
        crops = [first.before]
        _add(row, "none", first.before, truth)
        for name in enhancers:
            last = enhancers[name].last
            after = last.after if name in done and last is not None else first.before
            _add(row, name, after, truth)
            crops.append(after)
        crops.append(truth)
        before_psnr = row.psnr["none"][-1]
        if worst is None or before_psnr < worst[0]:
            worst = (before_psnr, crops)
    return row, None if worst is None else worst[1]


def _add(row: QualityRow, name: str, image: F32, truth: F32) -> None:
    row.psnr.setdefault(name, []).append(psnr(image, truth))
    row.ssim.setdefault(name, []).append(ssim(image, truth))


def write_worst_png(path: Path, crops: list[F32], labels: list[str], scale_to: int = 160) -> None:
    """The crops side by side (each scaled to ``scale_to`` px high, nearest neighbour), labelled."""
    tiles = []
    for crop, label in zip(crops, labels, strict=True):
        h, w = crop.shape
        s = scale_to / h
        u8 = np.clip(crop * 255 + 0.5, 0, 255).astype(np.uint8)
        tile = cv2.resize(u8, (max(1, round(w * s)), scale_to), interpolation=cv2.INTER_NEAREST)
        tile = cv2.copyMakeBorder(tile, 22, 2, 2, 2, cv2.BORDER_CONSTANT, value=0)
        cv2.putText(tile, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, 255, 1, cv2.LINE_AA)
        tiles.append(tile)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.hstack(tiles)):
        raise OSError(f"could not write {path}")


def run_quality(specs: list[SceneSpec], net: EnhanceNet | None, out_dir: Path | None,
                progress: Callable[[str], None] | None = None) -> list[QualityRow]:
    """Render each spec with its well-exposed frames and score the variants (module docstring)."""
    from sim import render_sequence

    enhancers = variant_enhancers(net)
    labels = ["before", *enhancers, "truth"]
    rows = []
    for spec in specs:
        seq = render_sequence(spec, well_exposed=True)
        row, worst = quality_of_sequence(seq, enhancers)
        rows.append(row)
        if out_dir is not None and worst is not None:
            write_worst_png(out_dir / f"{seq.name}.png", worst, labels)
        if progress is not None:
            progress(f"{spec.name}: {row.window_frames} frames repaired from the window, "
                     f"{row.anchor_frames} from the anchor")
    return rows


def summary(rows: list[QualityRow]) -> dict[str, dict[str, float]]:
    """Mean PSNR and SSIM per variant over all repaired frames of all rows, and the frame counts."""
    names = next((list(r.psnr) for r in rows if r.psnr), [])
    out: dict[str, dict[str, float]] = {}
    for name in names:
        p = [v for r in rows for v in r.psnr.get(name, [])]
        s = [v for r in rows for v in r.ssim.get(name, [])]
        out[name] = {"psnr_db": float(np.mean(p)), "ssim": float(np.mean(s)), "frames": float(len(p))}
    return out


def spec_subset(specs: list[SceneSpec], n_frames: int | None) -> list[SceneSpec]:
    """``specs`` cut to ``n_frames`` frames each (``None``: whole)."""
    if n_frames is None:
        return specs
    return [dataclasses.replace(s, n_frames=min(n_frames, s.n_frames)) for s in specs]
