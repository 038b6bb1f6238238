"""Pictures people look at: sequence contact sheets (frames, event frames, GT boxes)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from flightsvc.io.sequence import Sequence
from perception.events import EventPacket, count_frame, slice_by_time
from perception.types import Frame

__all__ = ["contact_sheet", "event_image", "write_contact_sheet"]

Image = npt.NDArray[np.uint8]
GREEN = (0, 220, 0)


def event_image(packet: EventPacket, width: int, height: int) -> Image:
    """ON events red, OFF events blue on grey (BGR), resampled to ``width x height``."""
    counts = count_frame(packet.events, packet.width, packet.height)
    on = np.clip(counts[0] * 80, 0, 255).astype(np.uint8)
    off = np.clip(counts[1] * 80, 0, 255).astype(np.uint8)
    img = np.full((packet.height, packet.width, 3), 40, dtype=np.uint8)
    img[..., 2] = np.maximum(img[..., 2], on)
    img[..., 0] = np.maximum(img[..., 0], off)
    if (packet.width, packet.height) != (width, height):
        img = np.asarray(cv2.resize(img, (width, height), interpolation=cv2.INTER_NEAREST), np.uint8)
    return img


def _bgr(frame: Frame) -> Image:
    img = frame.image
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), np.uint8) if img.ndim == 2 else img.copy()


def _draw_box(img: Image, box: npt.NDArray[np.float64], label: str) -> None:
    if not np.isnan(box).any():
        x, y, w, h = (round(float(v)) for v in box)
        cv2.rectangle(img, (x, y), (x + w, y + h), GREEN, 1)
    cv2.putText(img, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1,
                cv2.LINE_AA)


def contact_sheet(seq: Sequence, columns: int = 6, window_us: int = 33_333) -> Image:
    """A grid: sampled frames with GT boxes on top, the events just before each frame below."""
    n = len(seq)
    picks = sorted({round(i) for i in np.linspace(0, n - 1, min(columns, n))})
    packet = seq.events()
    tiles_top: list[Image] = []
    tiles_bottom: list[Image] = []
    for i, frame in enumerate(seq.frames()):
        if i not in picks:
            continue
        top = _bgr(frame)
        _draw_box(top, seq.groundtruth[i], f"#{i} t={frame.t_us / 1e6:.2f}s")
        tiles_top.append(top)
        if packet is not None:
            window = slice_by_time(packet, frame.t_us - window_us, frame.t_us)
            bottom = event_image(window, seq.width, seq.height)
            _draw_box(bottom, seq.groundtruth[i], f"{len(window)} ev / {window_us // 1000} ms")
            tiles_bottom.append(bottom)
        if len(tiles_top) == len(picks):
            break
    rows = [np.hstack(tiles_top)]
    if tiles_bottom:
        rows.append(np.hstack(tiles_bottom))
    sheet = np.vstack(rows)
    banner = np.zeros((22, sheet.shape[1], 3), dtype=np.uint8)
    title = f"{seq.name}  {seq.width}x{seq.height} {seq.modality.value}  {n} frames"
    if packet is not None:
        title += f"  {len(packet)} events"
    cv2.putText(banner, title, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                cv2.LINE_AA)
    return np.vstack([banner, sheet])


def write_contact_sheet(seq: Sequence, out_png: Path, columns: int = 6) -> Path:
    out_png.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_png), contact_sheet(seq, columns)):
        raise OSError(f"cannot write {out_png}")
    return out_png
