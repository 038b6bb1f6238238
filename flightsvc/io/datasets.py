"""The layout readers: ground-truth text files, the canonical layout and the public data sets.

Public layouts read directly (all boxes converted to 0-based pixels, top-left origin):

- OTB: ``img/*.jpg`` + ``groundtruth_rect.txt`` (``,``/tab/space separated, 1-based MATLAB x,y).
- UAV123: a frame directory of ``*.jpg`` + its annotation ``<name>.txt`` (beside the directory or
  in ``anno/UAV123/``; 1-based, ``NaN`` rows when the target is absent).
- Anti-UAV: a video (``N.avi``/``IR.mp4``) + whitespace ``N.txt`` boxes or ``IR_label.json``
  (``exist`` + ``gt_rect``); 0-based (the benchmark's Python toolkit uses the boxes as they are).
- VisEvent-style: ``vis_imgs/*`` + ``groundtruth.txt`` (+ ``absent_label.txt``) + an event file.

:func:`flightsvc.io.sequence.open_sequence` detects the layout and calls its reader here.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from flightsvc.errors import SequenceFormatError
from flightsvc.io._sequence_type import (
    CANONICAL_FORMAT,
    EVENT_SUFFIXES,
    IMAGE_SUFFIXES,
    VIDEO_SUFFIXES,
    FloatArray,
    Sequence,
)
from perception.types import Modality
from pinhole import Intrinsics

__all__ = [
    "find_uav123_annotation",
    "image_files",
    "read_antiuav_video",
    "read_boxes",
    "read_canonical",
    "read_otb",
    "read_uav123",
    "read_visevent",
    "write_boxes",
]


# --------------------------------------------------------------------------------------------
# Ground-truth text files


_SPLIT = re.compile(r"[,\s]+")


def read_boxes(path: Path, *, one_based: bool = False) -> FloatArray:
    """Read ``x,y,w,h`` lines (comma, tab or space separated) into an (N, 4) array.

    ``nan`` rows and all-zero rows mean "target absent" and come back as NaN rows. With
    ``one_based`` the MATLAB convention (first pixel = 1) is converted to 0-based.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SequenceFormatError(path, f"cannot read box file: {exc}") from exc
    rows: list[list[float]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        parts = [p for p in _SPLIT.split(stripped) if p]
        if len(parts) != 4:
            raise SequenceFormatError(path, f"expected 4 values, got {len(parts)}", lineno, "line")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise SequenceFormatError(path, f"not a number in {stripped!r}", lineno, "line") from None
        if any(math.isinf(v) for v in values) or (
            all(math.isfinite(v) for v in values) and (values[2] < 0 or values[3] < 0)
        ):
            raise SequenceFormatError(path, f"invalid box {stripped!r}", lineno, "line")
        rows.append(values)
    boxes = np.array(rows, dtype=np.float64).reshape(-1, 4)
    absent = np.isnan(boxes).any(axis=1) | np.all(boxes == 0, axis=1) | (boxes[:, 2:] == 0).any(axis=1)
    boxes[absent] = np.nan
    if one_based:
        boxes[:, :2] -= 1.0
    return boxes


def _present(boxes: FloatArray) -> npt.NDArray[np.bool_]:
    """Rows that hold a box (not NaN)."""
    return np.asarray(~np.isnan(boxes).any(axis=1), dtype=np.bool_)


def write_boxes(path: Path, boxes: FloatArray) -> None:
    lines = []
    for row in np.asarray(boxes, dtype=np.float64).reshape(-1, 4):
        if np.isnan(row).any():
            lines.append("nan,nan,nan,nan")
        else:
            lines.append(",".join(f"{v:.6g}" for v in row))
    path.write_text("\n".join(lines) + ("\n" if lines else ""), encoding="utf-8")


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SequenceFormatError(path, f"cannot read text file: {exc}") from None


def _read_ints(path: Path) -> npt.NDArray[np.int64]:
    values: list[int] = []
    for lineno, line in enumerate(_read_text(path).splitlines(), start=1):
        if not line.strip():
            continue
        try:
            values.append(int(line.strip()))
        except ValueError:
            raise SequenceFormatError(path, f"not an integer: {line.strip()!r}", lineno, "line") from None
        if not -(1 << 63) <= values[-1] < 1 << 63:
            raise SequenceFormatError(path, f"integer {line.strip()[:30]} out of range", lineno, "line")
    return np.array(values, dtype=np.int64)


def _read_ned(path: Path) -> FloatArray:
    """``target_ned.txt``: ``n,e,d`` metres per line."""
    rows = [ln for ln in _read_text(path).splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        return np.empty((0, 3))
    try:
        ned = np.loadtxt(rows, delimiter=",", ndmin=2)
    except ValueError as exc:
        raise SequenceFormatError(path, f"not 'n,e,d' rows of numbers: {exc}") from None
    if ned.size and ned.shape[1] != 3:
        raise SequenceFormatError(path, f"{ned.shape[1]} values per row, expected n,e,d")
    return np.asarray(ned, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Layout readers


def image_files(directory: Path) -> tuple[Path, ...]:
    return tuple(sorted(p for p in directory.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES))


def _image_size(path: Path) -> tuple[int, int]:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise SequenceFormatError(path, "cannot decode image")
    return int(image.shape[1]), int(image.shape[0])


def _video_props(path: Path) -> tuple[int, int, int, float]:
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise SequenceFormatError(path, "cannot open video")
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
    finally:
        cap.release()
    if n <= 0 or width <= 0 or height <= 0:
        raise SequenceFormatError(path, "video reports no frames or no size")
    return n, width, height, fps


def _uniform_timestamps(n: int, fps: float) -> npt.NDArray[np.int64]:
    return np.round(np.arange(n) * (1e6 / fps)).astype(np.int64)


def _match_lengths(path: Path, n_frames: int, boxes: FloatArray) -> FloatArray:
    if boxes.shape[0] != n_frames:
        raise SequenceFormatError(
            path, f"{boxes.shape[0]} ground-truth boxes for {n_frames} frames"
        )
    return boxes


def read_canonical(path: Path) -> Sequence:
    meta_path = path / "meta.json"
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise SequenceFormatError(meta_path, f"cannot parse meta.json: {exc}") from exc
    if not isinstance(meta, dict) or meta.get("format") != CANONICAL_FORMAT:
        raise SequenceFormatError(meta_path, f"not a {CANONICAL_FORMAT} sequence")
    try:
        width, height = int(meta["width"]), int(meta["height"])
        modality = Modality(meta.get("modality", "rgb"))
        fps = float(meta.get("fps", 30.0))
        sensor = meta.get("event_sensor")
        event_sensor = (int(sensor["width"]), int(sensor["height"])) if sensor else None
        info = dict(meta.get("info", {}))
    except (KeyError, ValueError, TypeError, OverflowError) as exc:
        raise SequenceFormatError(meta_path, f"bad or missing field: {exc!r}") from exc
    if width <= 0 or height <= 0 or not (math.isfinite(fps) and fps > 0):
        raise SequenceFormatError(meta_path, f"bad size {width}x{height} or fps {fps}")
    frames_dir = path / "frames"
    frame_files: tuple[Path, ...] = ()
    video = next((path / f"video{s}" for s in VIDEO_SUFFIXES if (path / f"video{s}").exists()), None)
    if frames_dir.is_dir():
        frame_files = image_files(frames_dir)
        n = len(frame_files)
    elif video is not None:
        n = _video_props(video)[0]
    else:
        raise SequenceFormatError(path, "no frames/ directory and no video file")
    ts_path = path / "timestamps.txt"
    timestamps = _read_ints(ts_path) if ts_path.exists() else _uniform_timestamps(n, fps)
    if timestamps.shape[0] != n:
        raise SequenceFormatError(ts_path, f"{timestamps.shape[0]} timestamps for {n} frames")
    if n > 1 and np.any(np.diff(timestamps) <= 0):
        raise SequenceFormatError(ts_path, "timestamps must increase strictly")
    gt_path = path / "groundtruth.txt"
    gt = read_boxes(gt_path) if gt_path.exists() else np.full((n, 4), np.nan)
    gt = _match_lengths(gt_path, n, gt)
    vis_path = path / "visible.txt"
    visible = _present(gt) if not vis_path.exists() else np.asarray(_read_ints(vis_path) != 0)
    if visible.shape[0] != n:
        raise SequenceFormatError(vis_path, f"{visible.shape[0]} flags for {n} frames")
    ned_path = path / "target_ned.txt"
    target_ned = _read_ned(ned_path) if ned_path.exists() else None
    events_file = path / "events.h5" if (path / "events.h5").exists() else None
    if events_file is not None and not events_file.is_file():
        raise SequenceFormatError(events_file, "not a file")
    cam = meta.get("camera")
    return Sequence(
        name=str(meta.get("name", path.name)), path=path, layout="canonical",
        width=width, height=height, modality=modality, fps=fps,
        timestamps_us=timestamps, groundtruth=gt, visible=visible,
        frame_files=frame_files, video_file=None if frame_files else video,
        events_file=events_file, event_sensor=event_sensor,
        camera=_intrinsics(meta_path, cam, width, height) if cam else None,
        info=info, target_ned=target_ned,
    )


def _intrinsics(meta_path: Path, cam: Any, width: int, height: int) -> Intrinsics:
    try:
        return Intrinsics(float(cam["fx"]), float(cam["fy"]), float(cam["cx"]), float(cam["cy"]),
                          width, height)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise SequenceFormatError(meta_path, f"bad camera {cam!r}: {exc}") from exc


def _frames_sequence(
    path: Path, name: str, layout: str, frame_files: tuple[Path, ...], gt: FloatArray,
    gt_path: Path, *, visible: npt.NDArray[np.bool_] | None = None, fps: float = 30.0,
    events_file: Path | None = None, modality: Modality | None = None,
) -> Sequence:
    if not frame_files:
        raise SequenceFormatError(path, "no image frames found")
    gt = _match_lengths(gt_path, len(frame_files), gt)
    width, height = _image_size(frame_files[0])
    if modality is None:
        modality = _guess_modality(frame_files[0])
    return Sequence(
        name=name, path=path, layout=layout, width=width, height=height, modality=modality,
        fps=fps, timestamps_us=_uniform_timestamps(len(frame_files), fps), groundtruth=gt,
        visible=visible if visible is not None else _present(gt),
        frame_files=frame_files, events_file=events_file,
    )


def _guess_modality(image_path: Path) -> Modality:
    image = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
    if image is None or image.ndim == 2:
        return Modality.GRAY
    b, g, r = image[..., 0].astype(np.int16), image[..., 1].astype(np.int16), image[..., 2]
    same = np.abs(b - g).max() <= 2 and np.abs(g - r.astype(np.int16)).max() <= 2
    return Modality.GRAY if same else Modality.RGB


def read_otb(path: Path) -> Sequence:
    gt_path = path / "groundtruth_rect.txt"
    gt = read_boxes(gt_path, one_based=True)
    return _frames_sequence(path, path.name, "otb", image_files(path / "img"), gt, gt_path)


def find_uav123_annotation(path: Path) -> Path | None:
    for cand in (
        path.parent / f"{path.name}.txt",
        path.parent.parent.parent / "anno" / path.parent.name / f"{path.name}.txt",
        path.parent.parent / "anno" / f"{path.name}.txt",
    ):
        if cand.is_file():
            return cand
    return None


def read_uav123(path: Path, anno: Path) -> Sequence:
    gt = read_boxes(anno, one_based=True)
    return _frames_sequence(path, path.name, "uav123", image_files(path), gt, anno)


def read_visevent(path: Path) -> Sequence:
    gt_path = path / "groundtruth.txt"
    gt = read_boxes(gt_path)
    absent_path = path / "absent_label.txt"
    visible = None
    if absent_path.exists():
        flags = _read_ints(absent_path)
        visible = flags != 0  # VisEvent: 1 = target present in the frame
    events_file = next(
        (p for p in sorted(path.iterdir()) if p.suffix.lower() in EVENT_SUFFIXES), None
    )
    return _frames_sequence(
        path, path.name, "visevent", image_files(path / "vis_imgs"), gt, gt_path,
        visible=visible, events_file=events_file,
    )


def read_antiuav_video(video: Path) -> Sequence:
    n, width, height, fps = _video_props(video)
    json_label = video.with_name(f"{video.stem}_label.json")
    txt_label = video.with_suffix(".txt")
    if json_label.exists():
        gt, visible = _read_antiuav_json(json_label)
        gt_path = json_label
    elif txt_label.exists():
        gt = read_boxes(txt_label)
        visible = _present(gt)
        gt_path = txt_label
    else:
        raise SequenceFormatError(video, "no ground truth beside the video (N.txt or *_label.json)")
    gt = _match_lengths(gt_path, n, gt)
    name = video.stem if video.stem not in ("IR", "RGB") else f"{video.parent.name}_{video.stem}"
    return Sequence(
        name=name, path=video, layout="antiuav", width=width, height=height,
        modality=Modality.IR, fps=fps, timestamps_us=_uniform_timestamps(n, fps),
        groundtruth=gt, visible=visible, video_file=video,
    )


def _read_antiuav_json(path: Path) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    try:
        label = json.loads(path.read_text(encoding="utf-8"))
        exist = np.asarray(label["exist"], dtype=bool)
        rects = label["gt_rect"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SequenceFormatError(path, f"bad Anti-UAV label: {exc}") from exc
    gt = np.full((len(rects), 4), np.nan)
    for i, rect in enumerate(rects):
        if isinstance(rect, list) and len(rect) == 4 and exist[i] and rect[2] > 0 and rect[3] > 0:
            gt[i] = rect
    return gt, exist & _present(gt)

