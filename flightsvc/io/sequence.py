"""Sequence directories: the canonical ``flightsvc-seq/1`` format and the public layouts.

Canonical layout (see docs/ARCHITECTURE.md)::

    meta.json         {"format": "flightsvc-seq/1", "name", "width", "height", "modality", "fps",
                       "event_sensor": {"width", "height"} | null, "camera": {fx,fy,cx,cy} | null,
                       "info": {...}}
    frames/000000.png 8-bit frames (or video.mp4 / video.avi)
    timestamps.txt    one int per frame: µs on the events' clock
    events.h5         DSEC layout (optional)
    groundtruth.txt   "x,y,w,h" per frame, top-left, 0-based px; absent: "nan,nan,nan,nan"
    visible.txt       0/1 per frame (optional; default: GT row present)
    target_ned.txt    "n,e,d" metres per frame (optional; synthetic ground truth)

Public layouts read directly (all boxes converted to 0-based pixels, top-left origin):

- OTB: ``img/*.jpg`` + ``groundtruth_rect.txt`` (``,``/tab/space separated, 1-based MATLAB x,y).
- UAV123: a frame directory of ``*.jpg`` + its annotation ``<name>.txt`` (beside the directory or
  in ``anno/UAV123/``; 1-based, ``NaN`` rows when the target is absent).
- Anti-UAV: a video (``N.avi``/``IR.mp4``) + whitespace ``N.txt`` boxes or ``IR_label.json``
  (``exist`` + ``gt_rect``); 0-based (the benchmark's Python toolkit uses the boxes as they are).
- VisEvent-style: ``vis_imgs/*`` + ``groundtruth.txt`` (+ ``absent_label.txt``) + an event file.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from collections.abc import Sequence as SequenceABC
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from flightsvc.errors import SequenceFormatError
from flightsvc.io._sequence_type import CANONICAL_FORMAT, PNG_PARAMS, VIDEO_SUFFIXES, FloatArray, Sequence
from flightsvc.io.datasets import (
    find_uav123_annotation,
    image_files,
    read_antiuav_video,
    read_boxes,
    read_canonical,
    read_otb,
    read_uav123,
    read_visevent,
    write_boxes,
)
from perception.events import EventPacket
from perception.types import Modality
from pinhole import Intrinsics

__all__ = [
    "CANONICAL_FORMAT",
    "PNG_PARAMS",
    "Sequence",
    "discover_sequences",
    "open_sequence",
    "read_boxes",
    "write_sequence",
]


def open_sequence(path: str | Path) -> Sequence:
    """Open one sequence in any supported layout (detected from its files)."""
    p = Path(path)
    if not p.exists():
        raise SequenceFormatError(p, "no such file or directory")
    if p.is_file():
        if p.suffix.lower() in VIDEO_SUFFIXES:
            return read_antiuav_video(p)
        raise SequenceFormatError(p, "a sequence is a directory or an Anti-UAV video file")
    if (p / "meta.json").exists():
        return read_canonical(p)
    if (p / "img").is_dir() and (p / "groundtruth_rect.txt").exists():
        return read_otb(p)
    if (p / "vis_imgs").is_dir() and (p / "groundtruth.txt").exists():
        return read_visevent(p)
    videos = [v for v in ("IR.mp4", "IR.avi") if (p / v).exists()]
    if videos:
        return read_antiuav_video(p / videos[0])
    anno = find_uav123_annotation(p)
    if anno is not None and image_files(p):
        return read_uav123(p, anno)
    raise SequenceFormatError(p, "not a recognised sequence layout (canonical, OTB, UAV123, "
                                 "Anti-UAV, VisEvent)")


def discover_sequences(paths: Iterable[str | Path]) -> list[Sequence]:
    """Open each path as a sequence, or, when it is a parent directory, every sequence inside it."""
    found: list[Sequence] = []
    for raw in paths:
        p = Path(raw)
        try:
            found.append(open_sequence(p))
            continue
        except SequenceFormatError:
            if not p.is_dir():
                raise
        children = sorted(p.iterdir())
        before = len(found)
        for child in children:
            if child.is_dir() or child.suffix.lower() in VIDEO_SUFFIXES:
                try:
                    found.append(open_sequence(child))
                except SequenceFormatError:
                    if child.is_file():
                        raise
        if len(found) == before:
            raise SequenceFormatError(p, "no sequence found in this directory")
    return found


# --------------------------------------------------------------------------------------------
# Writer


def write_sequence(
    out_dir: str | Path,
    *,
    name: str,
    frames: Iterable[npt.NDArray[np.uint8]],
    timestamps_us: SequenceABC[int] | npt.NDArray[np.int64],
    modality: Modality,
    fps: float,
    groundtruth: FloatArray | None = None,
    visible: npt.NDArray[np.bool_] | None = None,
    events: EventPacket | None = None,
    camera: Intrinsics | None = None,
    target_ned: FloatArray | None = None,
    info: dict[str, Any] | None = None,
) -> Path:
    """Write a canonical sequence directory and return its path. Frames go to lossless PNG."""
    out = Path(out_dir)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    ts = np.asarray(timestamps_us, dtype=np.int64)
    width = height = 0
    count = 0
    for i, image in enumerate(frames):
        if i == 0:
            height, width = int(image.shape[0]), int(image.shape[1])
        elif image.shape[:2] != (height, width):
            raise ValueError(f"frame {i} has shape {image.shape}, expected {(height, width)}")
        if not cv2.imwrite(str(out / "frames" / f"{i:06d}.png"), image, list(PNG_PARAMS)):
            raise OSError(f"cannot write frame {i} to {out / 'frames'}")
        count += 1
    if count != ts.shape[0]:
        raise ValueError(f"{count} frames but {ts.shape[0]} timestamps")
    (out / "timestamps.txt").write_text("".join(f"{int(t)}\n" for t in ts), encoding="utf-8")
    if groundtruth is not None:
        if groundtruth.shape != (count, 4):
            raise ValueError(f"groundtruth shape {groundtruth.shape}, expected {(count, 4)}")
        write_boxes(out / "groundtruth.txt", groundtruth)
    if visible is not None:
        (out / "visible.txt").write_text(
            "".join(f"{int(bool(v))}\n" for v in visible), encoding="utf-8"
        )
    if target_ned is not None:
        np.savetxt(out / "target_ned.txt", np.asarray(target_ned).reshape(-1, 3),
                   delimiter=",", fmt="%.4f")
    if events is not None:
        from flightsvc.io.events import write_dsec_h5

        write_dsec_h5(out / "events.h5", events)
    meta = {
        "format": CANONICAL_FORMAT, "name": name, "width": width, "height": height,
        "modality": modality.value, "fps": fps,
        "event_sensor": {"width": events.width, "height": events.height} if events else None,
        "camera": (
            {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy} if camera else None
        ),
        "info": info or {},
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return out
