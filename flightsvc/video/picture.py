"""The served picture: the tracker's frame fitted into the stream's frame (:func:`compose`) and the
tracking overlay drawn on it (:func:`render`). Pure: new arrays out, the inputs untouched."""

from __future__ import annotations

from typing import Final

import cv2
import numpy as np
import numpy.typing as npt

from mav_bridge import Placement
from perception.types import BoxPx, TrackState

__all__ = ["STATE_COLOURS_BGR", "box_in_stream_px", "compose", "overlay_thickness_px", "render"]

Image = npt.NDArray[np.uint8]

STATE_COLOURS_BGR: Final[dict[TrackState, tuple[int, int, int]]] = {
    TrackState.TRACKING: (0, 255, 0),        # green: steering on it
    TrackState.REDETECTED: (255, 255, 0),    # cyan: found again this frame
    TrackState.COASTING: (0, 255, 255),      # yellow: a held, predicted box
    TrackState.LOST: (0, 0, 255),            # red (no box: the label only)
    TrackState.IDLE: (200, 200, 200),
}


def compose(image: Image, placement: Placement) -> Image:
    """A fresh ``stream_h x stream_w x 3`` BGR frame: ``image`` (gray or BGR, ``image_h x
    image_w``) scaled to ``placement.w x placement.h`` at ``(placement.x, placement.y)``, cropped
    to the frame, black elsewhere."""
    if image.shape[:2] != (placement.image_h, placement.image_w):
        raise ValueError(f"frame is {image.shape[1]}x{image.shape[0]}, the placement's image "
                         f"{placement.image_w}x{placement.image_h}")
    bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image
    p = placement
    if (p.w, p.h) != (p.image_w, p.image_h):
        shrink = p.w < p.image_w and p.h < p.image_h
        bgr = cv2.resize(bgr, (p.w, p.h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    if p.is_identity:
        return np.array(bgr, dtype=np.uint8, copy=True)
    out = np.zeros((p.stream_h, p.stream_w, 3), np.uint8)
    x0, y0 = max(p.x, 0), max(p.y, 0)
    x1, y1 = min(p.x + p.w, p.stream_w), min(p.y + p.h, p.stream_h)
    out[y0:y1, x0:x1] = bgr[y0 - p.y:y1 - p.y, x0 - p.x:x1 - p.x]
    return out


def overlay_thickness_px(stream_w: int) -> int:
    """Box line width: 3 px at 640 wide (wide enough to keep its colour through 4:2:0 chroma)."""
    return max(2, round(stream_w / 213))


def box_in_stream_px(box: BoxPx, placement: Placement) -> tuple[int, int, int, int]:
    """The integer corners ``(x0, y0, x1, y1)`` (inclusive) of ``box`` (tracker-image pixels) in
    the stream's pixels."""
    ax, ay = placement.image_px_to_stream_px(box.x, box.y)
    bx, by = placement.image_px_to_stream_px(box.x + box.w, box.y + box.h)
    return round(ax), round(ay), max(round(ax), round(bx) - 1), max(round(ay), round(by) - 1)


def render(image: Image, placement: Placement, *, box: BoxPx | None = None,
           state: TrackState = TrackState.IDLE, score: float | None = None,
           frame_no: int | None = None, overlay: bool = True) -> Image:
    """:func:`compose`, then (``overlay``) the box in its state's colour, the state (and score)
    top left and the frame number top right (burned in: a glass-to-glass clock for the viewer)."""
    out = compose(image, placement)
    if not overlay:
        return out
    colour = STATE_COLOURS_BGR[state]
    thick = overlay_thickness_px(placement.stream_w)
    if box is not None and state is not TrackState.LOST:
        x0, y0, x1, y1 = box_in_stream_px(box, placement)
        cv2.rectangle(out, (x0, y0), (x1, y1), colour, thick, lineType=cv2.LINE_8)
    scale = max(0.4, placement.stream_w / 1280)
    label = state.value.upper() + (f" {score:.2f}" if score is not None and box is not None else "")
    _text(out, label, (8, 8 + round(22 * scale)), scale, colour)
    if frame_no is not None:
        text = f"#{frame_no}"
        (tw, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        _text(out, text, (placement.stream_w - tw - 8, 8 + round(22 * scale)), scale, (255, 255, 255))
    return out


def _text(img: Image, text: str, org: tuple[int, int], scale: float, colour: tuple[int, int, int]) -> None:
    """Text with a dark outline, legible on any background (draws on ``img``, ours)."""
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)
