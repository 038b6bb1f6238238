"""Why a tracker loses a target: the moment of loss, its named cause, and a picture of it (issue 15).

:func:`trace_run` runs a tracker like :func:`~flightsvc.lab.evaluation.run_tracker` and keeps,
per frame, the IoU and centre error against the truth, the size ratio and aspect error, the
response peak and PSR, the state, and (for the fusion tracker) the window it searched and its
response map. :func:`loss_frame` finds the first frame of the first run of ``hold`` frames with
IoU below ``lost_iou`` (the moment of loss); :func:`loss_cause` names what happened in the frames
before it, by rules in this order:

- ``window``: the target's centre was outside the window searched on the loss frame: it moved
  further between two frames than the search reaches (fast motion, camera shake, a window too
  small for the target);
- ``scale``: the box was already the wrong size (area ratio outside ``[1/1.5², 1.5²]``, or the
  aspect off by more than 1.5x) just before the loss: scale runaway;
- ``coast``: most of the frames since the box last overlapped the truth well (IoU >= 0.5; at most
  ``_LOOKBACK`` frames back) were COASTING (peak or PSR below the gates): the box froze while the
  target moved on;
- ``jump``: the centre was on the target two frames before (error below half the true box's
  diagonal) and off it at the loss: the response peak went to something else inside the window
  (a distractor, a part of the background that matched the model better);
- ``drift``: none of these: the tracker stayed confident while its centre error grew, i.e. the
  model followed the background, a part of the target or a distractor (model drift through the
  update).

:func:`plot_loss` draws the frames before and at the loss (truth red, box green, search window
yellow), the response map and the per-frame IoU, size ratio and PSR; ``flightsvc eval-loss`` is
the command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from flightsvc.io.sequence import Sequence
from perception.metrics import center_errors, ious
from perception.tracking import Tracker
from perception.types import BoxPx, TrackState

__all__ = ["CAUSES", "LossReport", "Trace", "loss_cause", "loss_frame", "plot_loss", "report", "trace_run"]

CAUSES = ("window", "scale", "coast", "jump", "drift")
_SIZE_LIMIT = 1.5
_LOOKBACK = 10


@dataclass(frozen=True, slots=True, eq=False)
class Trace:
    """Per-frame record of one run (frame 0 = initialisation; NaN where undefined)."""

    sequence: str
    tracker: str
    boxes: npt.NDArray[np.float64]
    truth: npt.NDArray[np.float64]
    iou: npt.NDArray[np.float64]
    centre_error: npt.NDArray[np.float64]
    peak: npt.NDArray[np.float64]
    psr: npt.NDArray[np.float64]
    coasting: npt.NDArray[np.bool_]
    windows: npt.NDArray[np.float64]
    """``(n, 4)`` search window ``(x0, y0, w, h)`` of each update (NaN: not a fusion tracker)."""
    responses: list[npt.NDArray[np.float32] | None]

    @property
    def size_ratio(self) -> npt.NDArray[np.float64]:
        """sqrt(box area / true area) per frame."""
        b, t = self.boxes, self.truth
        out: npt.NDArray[np.float64] = np.sqrt(b[:, 2] * b[:, 3] / (t[:, 2] * t[:, 3]))
        return out

    @property
    def aspect_ratio(self) -> npt.NDArray[np.float64]:
        """(box w/h) / (true w/h) per frame."""
        b, t = self.boxes, self.truth
        out: npt.NDArray[np.float64] = (b[:, 2] / b[:, 3]) / (t[:, 2] / t[:, 3])
        return out


@dataclass(frozen=True, slots=True)
class LossReport:
    """The moment of loss of one run and its cause (``frame`` None: never lost)."""

    sequence: str
    tracker: str
    frame: int | None
    cause: str | None
    size_ratio: float
    aspect_ratio: float
    coast_fraction: float
    centre_error_before: float
    """Centre error ``_LOOKBACK`` frames before the loss (px)."""


def trace_run(seq: Sequence, tracker: Tracker, label: str | None = None) -> Trace:
    """Run ``tracker`` over ``seq`` from frame 0's truth, keeping the per-frame record (``label``
    names the tracker in the record, default its ``name``)."""
    n = len(seq)
    truth = np.asarray(seq.groundtruth, dtype=np.float64)
    boxes = np.full((n, 4), np.nan)
    peak, psr = np.full(n, np.nan), np.full(n, np.nan)
    coasting = np.zeros(n, dtype=bool)
    windows = np.full((n, 4), np.nan)
    responses: list[npt.NDArray[np.float32] | None] = [None] * n
    for i, obs in enumerate(seq.observations()):
        if i == 0:
            x, y, w, h = (float(v) for v in truth[0])
            tracker.initialize(obs, BoxPx(x, y, w, h))
            boxes[0] = truth[0]
            continue
        window = getattr(tracker, "search_window", None)
        if window is not None:
            windows[i] = window
        result = tracker.update(obs)
        if result.box is not None and result.state is not TrackState.LOST:
            boxes[i] = result.box.as_tuple()
        coasting[i] = result.state is TrackState.COASTING
        conf = getattr(tracker, "confidence", None)
        if conf is not None:
            peak[i], psr[i] = conf.peak, conf.psr
        else:
            peak[i] = result.score
        response = getattr(tracker, "last_response", None)
        responses[i] = None if response is None else np.array(response, dtype=np.float32)
    vis = seq.visible
    return Trace(seq.name, label or tracker.name, boxes, truth, ious(boxes, truth, vis),
                 center_errors(boxes, truth, vis), peak, psr, coasting, windows, responses)


def loss_frame(trace: Trace, lost_iou: float = 0.1, hold: int = 5) -> int | None:
    """First frame of the first run of ``hold`` scored frames with IoU < ``lost_iou`` (a frame
    with no box counts as lost), ``None`` if there is none."""
    iou = np.where(np.isnan(trace.iou), 0.0, trace.iou)
    scored = np.logical_not(np.isnan(trace.truth).any(axis=1))
    run = 0
    for i in range(1, len(iou)):
        if not scored[i]:
            continue
        run = run + 1 if iou[i] < lost_iou else 0
        if run == hold:
            back, k = hold - 1, i
            while back:
                k -= 1
                back -= int(scored[k])
            return k
    return None


def _outside(window: npt.NDArray[np.float64], truth: npt.NDArray[np.float64]) -> bool:
    if np.isnan(window).any() or np.isnan(truth).any():
        return False
    cx, cy = truth[0] + truth[2] / 2.0, truth[1] + truth[3] / 2.0
    x0, y0, w, h = window
    return not (x0 <= cx <= x0 + w and y0 <= cy <= y0 + h)


def _jumped(trace: Trace, frame: int) -> bool:
    t = trace.truth[frame]
    diag = math.hypot(float(t[2]), float(t[3]))
    err = trace.centre_error
    return bool(frame >= 2 and err[frame - 2] < 0.5 * diag and err[frame] > 0.5 * diag)


def loss_cause(trace: Trace, frame: int) -> LossReport:
    """Name the cause of the loss at ``frame`` (module docstring, first rule that holds)."""
    before = max(0, frame - 1)
    size = float(trace.size_ratio[before])
    aspect = float(trace.aspect_ratio[before])
    on = np.flatnonzero(np.nan_to_num(trace.iou[:frame], nan=0.0) >= 0.5)
    lo = max(1, frame - _LOOKBACK, int(on[-1]) + 1 if on.size else 1)
    coast = float(trace.coasting[lo:frame + 1].mean()) if frame >= 1 else 0.0
    if _outside(trace.windows[frame], trace.truth[frame]):
        cause = "window"
    elif not (1 / _SIZE_LIMIT <= size <= _SIZE_LIMIT) or not (1 / _SIZE_LIMIT <= aspect <= _SIZE_LIMIT):
        cause = "scale"
    elif coast > 0.5:
        cause = "coast"
    elif _jumped(trace, frame):
        cause = "jump"
    else:
        cause = "drift"
    return LossReport(trace.sequence, trace.tracker, frame, cause, size, aspect, coast,
                      float(trace.centre_error[max(0, frame - _LOOKBACK)]))


def report(trace: Trace) -> LossReport:
    """:func:`loss_cause` at :func:`loss_frame`, or a never-lost report."""
    k = loss_frame(trace)
    if k is None:
        return LossReport(trace.sequence, trace.tracker, None, None, math.nan, math.nan, 0.0, math.nan)
    return loss_cause(trace, k)


def _zoom(image: npt.NDArray[np.uint8], trace: Trace, i: int, k: int, side: int = 240,
          ) -> npt.NDArray[np.uint8]:
    """Frame ``i`` cropped around the truth at the loss frame ``k`` (3x the search window, at
    least 4x the target), scaled to ``side`` px, with the window (yellow), truth (red) and box
    (green) of frame ``i``."""
    img = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image
    t = trace.truth[k] if not np.isnan(trace.truth[k]).any() else trace.boxes[i]
    win = trace.windows[k]
    around = 0.0 if np.isnan(win).any() else 1.5 * max(win[2], win[3])
    extent = max(4.0 * max(float(t[2]), float(t[3])), around)
    cx, cy = float(t[0] + t[2] / 2.0), float(t[1] + t[3] / 2.0)
    scale = side / extent
    m = np.array([[scale, 0.0, side / 2.0 - scale * cx], [0.0, scale, side / 2.0 - scale * cy]])
    out = np.asarray(cv2.warpAffine(img, m, (side, side), flags=cv2.INTER_LINEAR), np.uint8)
    drawn = ((trace.windows[i], (0, 220, 255)), (trace.truth[i], (0, 0, 255)), (trace.boxes[i], (0, 220, 0)))
    for box, colour in drawn:
        if not np.isnan(box).any():
            x0, y0 = (box[0] - cx) * scale + side / 2.0, (box[1] - cy) * scale + side / 2.0
            x1, y1 = x0 + box[2] * scale, y0 + box[3] * scale
            cv2.rectangle(out, (round(x0), round(y0)), (round(x1), round(y1)), colour, 1, cv2.LINE_AA)
    return out


def plot_loss(seq: Sequence, trace: Trace, loss: LossReport, path: Path) -> Path:
    """The loss picture (module docstring) as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = loss.frame if loss.frame is not None else len(trace.boxes) - 1
    picks = sorted({max(0, k - _LOOKBACK), max(0, k - 1), k})
    frames = {i: f.image for i, f in enumerate(seq.frames()) if i in picks}
    fig = plt.figure(figsize=(13, 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 12)
    for j, i in enumerate(picks):
        ax = fig.add_subplot(grid[0, 3 * j:3 * j + 3])
        ax.imshow(_zoom(frames[i], trace, i, k)[..., ::-1])
        ax.set_title(f"frame {i}" + (" (loss)" if i == loss.frame else ""), fontsize=9)
        ax.axis("off")
    ax = fig.add_subplot(grid[0, 9:12])
    resp = trace.responses[k]
    if resp is not None:
        ax.imshow(np.fft.fftshift(resp), cmap="magma")
        ax.set_title(f"response at frame {k} (centred)", fontsize=9)
    ax.axis("off")
    t = np.arange(len(trace.boxes))
    series = [("IoU", trace.iou, (0, 1)), ("size ratio", trace.size_ratio, None), ("PSR", trace.psr, None)]
    for j, (label, values, ylim) in enumerate(series):
        ax = fig.add_subplot(grid[1, 4 * j:4 * j + 4])
        ax.plot(t, values, lw=1)
        if label == "size ratio":
            ax.plot(t, trace.aspect_ratio, lw=1, label="aspect ratio")
            ax.axhline(1.0, color="grey", lw=0.5)
            ax.legend(fontsize=7)
        if ylim:
            ax.set_ylim(*ylim)
        if loss.frame is not None:
            ax.axvline(loss.frame, color="red", lw=0.8)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("frame", fontsize=8)
    cause = loss.cause or "never lost"
    fig.suptitle(f"{trace.sequence} / {trace.tracker}: {cause}"
                 + (f" at frame {loss.frame}" if loss.frame is not None else ""), fontsize=11)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
