"""``flightsvc eval-loss``: the moment of loss, its named cause and its picture."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flightsvc.cli import main
from flightsvc.io.sequence import open_sequence, write_sequence
from flightsvc.lab.loss_moment import Trace, loss_cause, loss_frame, plot_loss, report, trace_run
from perception.types import BoxPx, Modality, Observation, TrackResult, TrackState

N = 30
TRUTH = np.array([40.0, 30.0, 10.0, 10.0])


def _trace(boxes: np.ndarray, *, windows: np.ndarray | None = None, coasting: np.ndarray | None = None,
           truth: np.ndarray | None = None) -> Trace:
    """A trace of ``boxes`` against a truth moving 1 px a frame to the right."""
    n = len(boxes)
    if truth is None:
        truth = np.tile(TRUTH, (n, 1))
        truth[:, 0] += np.arange(n)
    bx0, by0 = np.maximum(boxes[:, 0], truth[:, 0]), np.maximum(boxes[:, 1], truth[:, 1])
    bx1 = np.minimum(boxes[:, 0] + boxes[:, 2], truth[:, 0] + truth[:, 2])
    by1 = np.minimum(boxes[:, 1] + boxes[:, 3], truth[:, 1] + truth[:, 3])
    inter = np.clip(bx1 - bx0, 0, None) * np.clip(by1 - by0, 0, None)
    iou = inter / (boxes[:, 2] * boxes[:, 3] + truth[:, 2] * truth[:, 3] - inter)
    centre = np.hypot(boxes[:, 0] + boxes[:, 2] / 2 - truth[:, 0] - truth[:, 2] / 2,
                      boxes[:, 1] + boxes[:, 3] / 2 - truth[:, 1] - truth[:, 3] / 2)
    if windows is None:  # a generous window around the truth: never the cause
        windows = truth + np.array([-30.0, -30.0, 60.0, 60.0])
    return Trace("s", "t", boxes, truth, iou, centre, np.ones(n), np.full(n, 10.0),
                 np.zeros(n, bool) if coasting is None else coasting, windows, [None] * n)


def _following(n: int = N) -> np.ndarray:
    boxes = np.tile(TRUTH, (n, 1))
    boxes[:, 0] += np.arange(n)
    return boxes


def test_a_tracker_that_follows_is_never_lost() -> None:
    trace = _trace(_following())
    assert loss_frame(trace) is None
    assert report(trace).cause is None


def test_loss_frame_is_the_first_of_a_lasting_run_of_misses() -> None:
    boxes = _following()
    boxes[8, 0] += 30.0  # one bad frame: not a loss
    boxes[15:, 0] = boxes[14, 0]  # stops at frame 14 while the truth moves on 1 px a frame
    trace = _trace(boxes)
    k = loss_frame(trace)
    assert k is not None and 15 < k < 25  # IoU falls below 0.1 once the truth is ~9 px away
    assert np.all(trace.iou[k:k + 5] < 0.1) and trace.iou[k - 1] >= 0.1


def test_causes_follow_their_rules() -> None:
    # window: the truth leaves the searched window at the loss
    boxes = _following()
    boxes[20:, 0] = boxes[19, 0]
    truth = np.tile(TRUTH, (N, 1))
    truth[:, 0] += np.arange(N)
    truth[20:, 0] += 40.0  # a jump of 40 px: the target moved faster than the search reaches
    windows = boxes - np.array([10.0, 10.0, -20.0, -20.0])
    trace = _trace(boxes, windows=windows, truth=truth)
    k = loss_frame(trace)
    assert k == 20 and loss_cause(trace, k).cause == "window"
    # scale: the box had grown to 3x the truth before
    boxes = _following()
    boxes[10:, 2:] *= np.linspace(1.0, 4.0, N - 10)[:, None]
    boxes[10:, :2] -= (boxes[10:, 2:] - 10.0) / 2.0
    trace = _trace(boxes)
    k = loss_frame(trace)
    assert k is not None and loss_cause(trace, k).cause == "scale"
    # coast: the box froze on COASTING steps
    boxes = _following()
    boxes[12:, 0] = boxes[11, 0]
    coasting = np.zeros(N, bool)
    coasting[12:] = True
    trace = _trace(boxes, coasting=coasting)
    k = loss_frame(trace)
    assert k is not None and loss_cause(trace, k).cause == "coast"
    # jump: on the target, then on something else the next frame
    boxes = _following()
    boxes[12:, 1] += 25.0
    trace = _trace(boxes)
    assert loss_frame(trace) == 12 and loss_cause(trace, 12).cause == "jump"
    # drift: confident, the centre sliding off a pixel a frame
    boxes = _following()
    boxes[5:, 1] += np.arange(N - 5) * 0.8
    trace = _trace(boxes)
    k = loss_frame(trace)
    assert k is not None and loss_cause(trace, k).cause == "drift"
    assert loss_cause(trace, k).centre_error_before > 0.0


class _Stopper:
    """Follows the truth for 10 frames, then stays put (and says COASTING)."""

    name = "stopper"

    def __init__(self, truth: np.ndarray) -> None:
        self.truth, self.k = truth, 0
        self.search_window = (0.0, 0.0, 64.0, 48.0)

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.k = 0

    def update(self, obs: Observation) -> TrackResult:
        self.k += 1
        row = self.truth[min(self.k, 10)]
        state = TrackState.TRACKING if self.k <= 10 else TrackState.COASTING
        return TrackResult(obs.t_us, BoxPx(*map(float, row)), 0.5, state)


def test_trace_run_and_the_picture_on_a_written_sequence(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    gt = np.tile(np.array([4.0, 20.0, 8.0, 8.0]), (N, 1))
    gt[:, 0] += 1.5 * np.arange(N)
    frames = [rng.integers(0, 255, (48, 64), dtype=np.uint8) for _ in range(N)]
    path = write_sequence(tmp_path / "seq", name="seq", frames=frames,
                          timestamps_us=np.arange(N, dtype=np.int64) * 33_333, modality=Modality.GRAY,
                          fps=30.0, groundtruth=gt, visible=np.ones(N, bool))
    seq = open_sequence(path)
    trace = trace_run(seq, _Stopper(gt), "label")
    assert trace.tracker == "label" and trace.coasting[11:].all() and not trace.coasting[:11].any()
    # no confidence attribute: no PSR, and the score as the peak
    assert np.isnan(trace.psr[1:]).all() and trace.peak[1:].tolist() == [0.5] * (N - 1)
    loss = report(trace)
    assert loss.frame is not None and 10 < loss.frame < 20 and loss.cause == "coast"
    png = plot_loss(seq, trace, loss, tmp_path / "out" / "seq.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("tracker", ["fusion", "csrt"])
def test_eval_loss_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str], tracker: str) -> None:
    """The command on a real tracker: a table row, the tally, the picture and the JSON."""
    rng = np.random.default_rng(1)
    bg = rng.integers(0, 255, (60, 80), dtype=np.uint8)
    frames, gt = [], []
    for k in range(12):
        img = bg.copy()
        x = 10 + 2 * k
        img[20:32, x:x + 12] = 255
        frames.append(img)
        gt.append([x, 20, 12, 12])
    write_sequence(tmp_path / "sq", name="sq", frames=frames,
                   timestamps_us=np.arange(12, dtype=np.int64) * 33_333, modality=Modality.GRAY, fps=30.0,
                   groundtruth=np.array(gt, float), visible=np.ones(12, bool))
    out, js = tmp_path / "pics", tmp_path / "loss.json"
    argv = ["eval-loss", str(tmp_path / "sq"), "--tracker", tracker, "--out", str(out), "--json", str(js)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "sq" in text and f"{tracker}: window" in text
    data = json.loads(js.read_text())
    assert data["rows"][0]["sequence"] == "sq" and sum(data["causes"][tracker].values()) == 1
    assert (out / tracker / "sq.png").is_file()
