"""Hand-computed checks of the long-term absence metrics in :mod:`perception.metrics`."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.metrics import (
    AbsenceScores,
    absence_rate,
    antiuav_accuracy,
    false_reacquisition_frames,
    reacquisition_delays,
    reacquisition_events,
    reacquisition_rate,
    return_frames,
    score_absence,
    score_sequence,
    sum_absence_scores,
)

NAN4 = [np.nan] * 4
GT = [0.0, 0.0, 10.0, 10.0]
HALF = [5.0, 0.0, 10.0, 10.0]  # IoU with GT: 50 / 150 = 1/3 (>= 0.3)
FAR = [50.0, 50.0, 10.0, 10.0]  # IoU 0: a distractor
SLIVER = [8.0, 0.0, 10.0, 10.0]  # IoU 20 / 180 = 0.111 (>= 0.1, < 0.3)


def _a(rows: list[list[float]]) -> np.ndarray:
    return np.array(rows, dtype=np.float64)


def test_absence_rate_counts_absent_frames_without_a_box() -> None:
    # frames 0..5; GT absent on 2, 3, 4; the tracker says "no target" on 3 and 4 only
    gt = _a([GT, GT, NAN4, NAN4, NAN4, GT])
    pred = _a([GT, GT, FAR, NAN4, NAN4, GT])
    assert absence_rate(pred, gt) == pytest.approx(2 / 3)
    # a visible flag makes a frame absent even with a GT box; frame 0 is never scored
    vis = np.array([0, 1, 0, 0, 0, 0])
    gt_all = _a([GT] * 6)
    pred2 = _a([GT, GT, NAN4, NAN4, GT, NAN4])  # absent 2..5: no box on 2, 3, 5
    assert absence_rate(pred2, gt_all, vis) == pytest.approx(3 / 4)
    assert math.isnan(absence_rate(gt_all, gt_all))  # nothing absent: undefined
    gt_zero = _a([GT, [1.0, 1.0, 0.0, 0.0]])  # zero-size GT counts as absent
    assert absence_rate(_a([GT, NAN4]), gt_zero) == 1.0


def test_return_frames_need_an_absent_frame_after_the_init_frame() -> None:
    gt = _a([GT, NAN4, GT, GT, NAN4, NAN4, GT])
    assert return_frames(gt).tolist() == [2, 6]
    # frame 0 absent is the init frame: frame 1 is no return
    assert return_frames(_a([NAN4, GT, GT])).tolist() == []
    # still absent at the end: no return
    assert return_frames(_a([GT, GT, NAN4])).tolist() == []
    vis = np.array([True, True, False, True])
    assert return_frames(_a([GT] * 4), vis).tolist() == [3]


def test_reacquisition_within_ten_frames_from_the_return() -> None:
    n = 30
    gt = _a([GT] * n)
    gt[1:5] = np.nan  # return at 5
    pred = _a([NAN4] * n)
    pred[0] = GT
    pred[14] = HALF  # IoU 1/3 on frame 14 = return + 9: the last frame of the window
    assert reacquisition_delays(pred, gt).tolist() == [9]
    assert reacquisition_rate(pred, gt) == 1.0
    late = pred.copy()
    late[14] = NAN4
    late[15] = GT  # return + 10: too late
    assert reacquisition_delays(late, gt).tolist() == [-1]
    assert reacquisition_rate(late, gt) == 0.0
    assert reacquisition_delays(late, gt, within=11).tolist() == [10]
    # an IoU of 0.111 is not a re-acquisition at 0.3 but is at 0.1
    low = pred.copy()
    low[14] = SLIVER
    assert reacquisition_delays(low, gt).tolist() == [-1]
    assert reacquisition_delays(low, gt, iou_threshold=0.1).tolist() == [9]
    assert math.isnan(reacquisition_rate(pred[:1], gt[:1]))


def test_reacquisition_window_stops_at_the_next_absence_and_the_end() -> None:
    gt = _a([GT, NAN4, GT, GT, NAN4, GT, GT])  # returns at 2 and 5
    pred = _a([GT, NAN4, NAN4, NAN4, GT, GT, NAN4])
    # return 2: frames 2, 3 (4 is absent again, its box there does not count); return 5: IoU 1
    assert reacquisition_delays(pred, gt).tolist() == [-1, 0]
    assert reacquisition_rate(pred, gt) == 0.5
    with pytest.raises(ValueError, match="within"):
        reacquisition_delays(pred, gt, within=0)


def test_false_reacquisitions_are_boxes_after_a_gap_off_the_target() -> None:
    gt = _a([GT, GT, NAN4, NAN4, NAN4, GT, GT, GT, GT, GT])
    pred = _a([
        GT,      # 0 init
        NAN4,    # 1 lost early
        FAR,     # 2 box after a gap while the target is absent: false
        NAN4,    # 3
        NAN4,    # 4
        FAR,     # 5 box after a gap on a distractor (IoU 0): false
        GT,      # 6 continuing, no event
        NAN4,    # 7
        SLIVER,  # 8 box after a gap, IoU 0.111 >= 0.1: a (poor) true re-acquisition
        GT,      # 9
    ])
    assert reacquisition_events(pred).tolist() == [2, 5, 8]
    assert false_reacquisition_frames(pred, gt).tolist() == [2, 5]
    assert false_reacquisition_frames(pred, gt, iou_threshold=0.2).tolist() == [2, 5, 8]
    # frame 1 after the init box is no event even if frame 0 were missing
    assert reacquisition_events(_a([NAN4, GT, GT])).tolist() == []


def test_score_absence_and_pooling() -> None:
    gt = _a([GT, GT, NAN4, NAN4, GT, GT, GT, NAN4, GT, GT])
    pred = _a([GT, GT, NAN4, FAR, NAN4, HALF, GT, GT, NAN4, NAN4])
    s = score_absence(pred, gt)
    # absent 2, 3, 7: no box on 2 only; returns 4 (HALF on 5: re-acquired), 8 (never)
    # events: 3 (FAR, target absent: false), 5 (HALF, IoU 1/3: true)
    assert s == AbsenceScores(absent_frames=3, absent_no_box=1, returns=2, reacquired=1,
                              reacquisition_events=2, false_reacquisitions=1)
    assert s.absence_rate == pytest.approx(1 / 3) and s.reacquisition_rate == 0.5
    gt2 = _a([GT, NAN4, NAN4, NAN4, NAN4, GT, GT])
    clean = score_absence(gt2, gt2)  # the GT itself: says "absent" exactly when it is
    assert (clean.absence_rate, clean.reacquisition_rate) == (1.0, 1.0)
    assert (clean.reacquisition_events, clean.false_reacquisitions) == (1, 0)
    none = score_absence(_a([GT, GT]), _a([GT, GT]))
    assert none.absent_frames == 0 and math.isnan(none.absence_rate)
    assert math.isnan(none.reacquisition_rate)
    pooled = sum_absence_scores([s, clean, none])
    assert (pooled.absent_frames, pooled.absent_no_box) == (7, 5)
    assert (pooled.returns, pooled.reacquired) == (3, 2)
    assert (pooled.reacquisition_events, pooled.false_reacquisitions) == (3, 1)
    assert pooled.absence_rate == pytest.approx(5 / 7)  # pooled, not the mean (1/3 + 1) / 2
    assert sum_absence_scores([]).absent_frames == 0


def test_absence_inputs_are_validated_and_not_written() -> None:
    gt = _a([GT, NAN4, GT])
    pred = _a([GT, NAN4, GT])
    before = pred.copy()
    score_absence(pred, gt)
    assert np.array_equal(pred, before, equal_nan=True)
    with pytest.raises(ValueError, match="all-finite or all-NaN"):
        score_absence(_a([GT, [np.nan, 0.0, 1.0, 1.0], GT]), gt)
    with pytest.raises(ValueError, match="visible"):
        score_absence(pred, gt, np.array([1, 1]))


def test_antiuav_accuracy_rewards_reporting_absence() -> None:
    """A NaN prediction on an absent frame scores 1 ("reported absent"), a box there scores 0."""
    gt = _a([GT, GT, NAN4, NAN4])
    vis = np.array([1, 1, 0, 0])
    says_absent = _a([GT, GT, NAN4, NAN4])
    keeps_box = _a([GT, GT, GT, GT])
    assert antiuav_accuracy(says_absent, gt, vis) == pytest.approx(1.0)
    # (1 + 0 + 0) / 3; no penalty: the tracker never missed a visible frame
    assert antiuav_accuracy(keeps_box, gt, vis) == pytest.approx(1 / 3)
    # through score_sequence, with and without the flags
    assert score_sequence(says_absent, gt, vis).antiuav_acc == pytest.approx(1.0)
    assert score_sequence(says_absent, gt).antiuav_acc == pytest.approx(1.0)
    assert score_sequence(keeps_box, gt).antiuav_acc == pytest.approx(1 / 3)
