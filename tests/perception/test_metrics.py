"""Hand-computed checks of :mod:`perception.metrics` (arithmetic in the comments)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.metrics import (
    NORM_PRECISION_THRESHOLDS,
    PRECISION_THRESHOLDS_PX,
    SUCCESS_THRESHOLDS,
    SequenceScores,
    antiuav_accuracy,
    center_errors,
    iou_matrix,
    ious,
    mean_scores,
    normalized_center_errors,
    normalized_precision,
    normalized_precision_at,
    normalized_precision_curve,
    precision_at,
    precision_curve,
    precision_plot_score,
    score_sequence,
    success_auc,
    success_curve,
    success_plot_score,
    success_rate,
)

NAN4 = [np.nan] * 4
GT10 = [0.0, 0.0, 10.0, 10.0]  # centre (OTB convention) at 0 + (10 - 1) / 2 = 4.5


def _three_frame_case() -> tuple[np.ndarray, np.ndarray]:
    """GT fixed at (0, 0, 10, 10); frame 0 is garbage, frames 1..3 have IoU 1, 1/3, 0."""
    gt = np.array([GT10] * 4)
    pred = np.array(
        [
            [100.0, 100.0, 5.0, 5.0],  # frame 0: init frame, must be ignored
            GT10,  # IoU 1
            [5.0, 0.0, 10.0, 10.0],  # inter 5*10 = 50, union 100 + 100 - 50 = 150 → IoU 1/3
            NAN4,  # no box while the target is present → IoU 0
        ]
    )
    return pred, gt


# ------------------------------------------------------------------------------------------ IoU
def test_iou_matrix_pairwise() -> None:
    a = np.array([GT10, [5.0, 0.0, 10.0, 10.0]])
    b = np.array([GT10, [20.0, 20.0, 5.0, 5.0], NAN4])
    m = iou_matrix(a, b)
    assert m.shape == (2, 3)
    # a0-b0 identical → 1; a1-b0 half overlap → 50 / 150; nothing overlaps b1; NaN b2 → 0
    np.testing.assert_allclose(m, [[1.0, 0.0, 0.0], [1.0 / 3.0, 0.0, 0.0]])


def test_ious_nan_prediction_is_zero_and_absent_gt_is_nan() -> None:
    pred, gt = _three_frame_case()
    gt[2] = np.nan  # target absent on frame 2
    out = ious(pred, gt)
    assert out[1] == 1.0
    assert math.isnan(out[2])
    assert out[3] == 0.0


# ------------------------------------------------------------------------------------- success
def test_success_curve_and_auc_hand_computed() -> None:
    pred, gt = _three_frame_case()
    v = ious(pred, gt)  # frames 1..3 → [1, 1/3, 0]
    curve = success_curve(v)
    # IoU > t for t = 0, 0.05, ..., 1:
    #   t = 0.00 .. 0.30 (7 thresholds): 1 and 1/3 pass → 2/3
    #   t = 0.35 .. 0.95 (13 thresholds): only 1 passes   → 1/3
    #   t = 1.00 (strict >):             nothing passes  → 0
    expected = np.array([2 / 3] * 7 + [1 / 3] * 13 + [0.0])
    np.testing.assert_allclose(curve, expected)
    # AUC = (7 * 2/3 + 13 * 1/3 + 0) / 21 = (14/3 + 13/3) / 21 = 9 / 21 = 3/7
    assert success_auc(v) == pytest.approx(3 / 7)
    assert success_plot_score(v) == pytest.approx(3 / 7)
    # IoU > 0.5: only the IoU-1 frame → 1/3
    assert success_rate(v) == pytest.approx(1 / 3)


def test_perfect_tracking_auc_is_20_over_21() -> None:
    gt = np.array([GT10] * 5)
    # IoU = 1 on every frame: S(t) = 1 for the 20 thresholds t < 1, S(1) = 0 (strict >)
    assert success_auc(ious(gt, gt)) == pytest.approx(20 / 21)
    assert success_rate(ious(gt, gt)) == 1.0


def test_frame_zero_is_excluded() -> None:
    pred, gt = _three_frame_case()
    good0 = pred.copy()
    good0[0] = GT10
    for p in (pred, good0):
        s = score_sequence(p, gt)
        assert s.auc == pytest.approx(3 / 7)
        assert s.n_frames == 3
    # The same numbers with an already-trimmed array and skip_first=False
    assert success_auc(ious(pred, gt)[1:], skip_first=False) == pytest.approx(3 / 7)


def test_gt_absent_frames_are_excluded() -> None:
    pred, gt = _three_frame_case()
    # Append a frame where the target is absent (GT NaN) and the tracker reports a wild box,
    # and one with a zero-size GT box (also "absent"): neither may change the OTB scores.
    pred = np.vstack([pred, [[50.0, 50.0, 3.0, 3.0]], [[0.0, 0.0, 1.0, 1.0]]])
    gt = np.vstack([gt, [NAN4], [[0.0, 0.0, 0.0, 0.0]]])
    s = score_sequence(pred, gt)
    assert s.auc == pytest.approx(3 / 7)
    assert s.n_frames == 3
    # visible=False also marks a frame absent, even when its GT row holds a box
    vis = np.ones(len(gt), dtype=bool)
    vis[1] = False  # drops the IoU-1 frame: remaining [1/3, 0]
    v = ious(pred, gt, vis)
    # IoU > t: t = 0..0.30 (7) → 1/2, the other 14 → 0 ⇒ AUC = 3.5 / 21 = 1/6
    assert success_auc(v) == pytest.approx(1 / 6)


def test_all_absent_sequence_scores_nan() -> None:
    gt = np.array([GT10, NAN4, NAN4])
    pred = np.array([GT10, NAN4, NAN4])
    assert math.isnan(success_auc(ious(pred, gt)))
    assert np.isnan(precision_curve(center_errors(pred, gt))).all()


# ----------------------------------------------------------------------------------- precision
def test_precision_at_exactly_20px_counts_and_20_5_does_not() -> None:
    gt = np.array([GT10] * 4)
    pred = np.array(
        [
            NAN4,  # frame 0 ignored (and NaN is fine there)
            [12.0, 16.0, 10.0, 10.0],  # offset (12, 16) → sqrt(144 + 256) = 20 exactly
            [20.5, 0.0, 10.0, 10.0],  # offset (20.5, 0) → 20.5
            GT10,  # 0
        ]
    )
    err = center_errors(pred, gt)
    np.testing.assert_allclose(err[1:], [20.0, 20.5, 0.0])
    # CLE <= 20: frames with 20 and 0 pass, 20.5 fails → 2/3
    assert precision_at(err, 20.0) == pytest.approx(2 / 3)
    assert precision_plot_score(err) == pytest.approx(2 / 3)
    curve = precision_curve(err)
    assert curve.shape == PRECISION_THRESHOLDS_PX.shape == (51,)
    # d = 0..19: only the 0-px frame → 1/3; d = 20: 2/3; d = 21..50: all → 1
    np.testing.assert_allclose(curve, [1 / 3] * 20 + [2 / 3] + [1.0] * 30)


def test_nan_prediction_has_infinite_error() -> None:
    gt = np.array([GT10] * 3)
    pred = np.array([GT10, NAN4, GT10])
    err = center_errors(pred, gt)
    assert err[1] == np.inf
    # 1 of the 2 scored frames is within any threshold: P(50) = 1/2
    assert precision_at(err, 50.0) == pytest.approx(0.5)


def test_center_convention_differences_match_w_over_2() -> None:
    # Centres at x + (w-1)/2 differ from x + w/2 by the same -0.5 for every box, so the error
    # equals the plain centre distance: pred (2, 3, 6, 4) → (4.5, 4.5); gt (0, 0, 10, 10) → (4.5,
    # 4.5) with (w-1)/2; with w/2: (5, 5) vs (5, 5). Both give 0.
    gt = np.array([GT10, GT10])
    pred = np.array([GT10, [2.0, 3.0, 6.0, 4.0]])
    assert center_errors(pred, gt)[1] == pytest.approx(0.0)


def test_normalized_precision_hand_computed() -> None:
    gt = np.array([[0.0, 0.0, 10.0, 20.0]] * 3)
    pred = np.array(
        [
            [0.0, 0.0, 10.0, 20.0],
            [1.0, 2.0, 10.0, 20.0],  # (1/10, 2/20) = (0.1, 0.1) → sqrt(0.02) ≈ 0.1414
            [2.25, 0.0, 10.0, 20.0],  # (2.25/10, 0) → 0.225
        ]
    )
    e = normalized_center_errors(pred, gt)
    np.testing.assert_allclose(e[1:], [math.sqrt(0.02), 0.225])
    curve = normalized_precision_curve(e)
    assert curve.shape == NORM_PRECISION_THRESHOLDS.shape == (51,)
    # thresholds 0, 0.01, ..., 0.5 with <=:
    #   0.00 .. 0.14 (15 values): neither passes → 0
    #   0.15 .. 0.22 (8 values):  0.1414 passes  → 1/2
    #   0.23 .. 0.50 (28 values): both pass      → 1
    np.testing.assert_allclose(curve, [0.0] * 15 + [0.5] * 8 + [1.0] * 28)
    # mean = (8 * 0.5 + 28 * 1) / 51 = 32 / 51
    assert normalized_precision(e) == pytest.approx(32 / 51)
    assert normalized_precision_at(e, 0.2) == pytest.approx(0.5)


# ------------------------------------------------------------------------------------ Anti-UAV
def _antiuav_case() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    gt = np.array([GT10, GT10, GT10, GT10, NAN4, NAN4])
    visible = np.array([True, True, True, True, False, False])
    pred = np.array(
        [
            [90.0, 90.0, 2.0, 2.0],  # frame 0: init, ignored
            GT10,  # visible, IoU 1
            [5.0, 0.0, 10.0, 10.0],  # visible, IoU 1/3
            NAN4,  # visible, said "absent" → 0, and one miss for the penalty
            NAN4,  # absent, said "absent" → p_t = 1
            [3.0, 3.0, 4.0, 4.0],  # absent, gave a box → 0
        ]
    )
    return pred, gt, visible


def test_antiuav_accuracy_without_penalty() -> None:
    pred, gt, visible = _antiuav_case()
    # T = 5 frames (1..5); sum = 1 + 1/3 + 0 + 1 + 0 = 7/3 → acc = 7/15
    assert antiuav_accuracy(pred, gt, visible, penalty=False) == pytest.approx(7 / 15)


def test_antiuav_accuracy_with_penalty() -> None:
    pred, gt, visible = _antiuav_case()
    # T* = 3 visible frames, 1 of them reported absent → penalty 0.2 * (1/3)^0.3
    # (1/3)^0.3 = exp(-0.3 ln 3) ≈ 0.719223 → penalty ≈ 0.143845 → acc ≈ 0.466667 - 0.143845
    expected = 7 / 15 - 0.2 * (1 / 3) ** 0.3
    assert expected == pytest.approx(0.322822, abs=1e-6)
    assert antiuav_accuracy(pred, gt, visible) == pytest.approx(expected)


def test_antiuav_perfect_and_no_miss_has_no_penalty() -> None:
    gt = np.array([GT10, GT10, NAN4])
    pred = gt.copy()
    visible = np.array([1, 1, 0])
    # frame 1: IoU 1; frame 2: absent and no box → 1. No visible frame missed → no penalty.
    assert antiuav_accuracy(pred, gt, visible) == pytest.approx(1.0)


def test_antiuav_skips_visible_frames_without_gt_and_frame_zero() -> None:
    pred, gt, visible = _antiuav_case()
    pred = np.vstack([pred, [GT10]])
    gt = np.vstack([gt, [NAN4]])
    visible = np.append(visible, True)  # flagged visible but no GT box: skipped
    assert antiuav_accuracy(pred, gt, visible, penalty=False) == pytest.approx(7 / 15)
    assert math.isnan(antiuav_accuracy(pred[:1], gt[:1], visible[:1]))


def test_score_sequence_uses_gt_presence_as_visibility_by_default() -> None:
    pred, gt, visible = _antiuav_case()
    with_flags = score_sequence(pred, gt, visible)
    without = score_sequence(pred, gt)
    assert with_flags == without
    assert without.antiuav_acc == pytest.approx(7 / 15 - 0.2 * (1 / 3) ** 0.3)
    # OTB part: frames 1..3 only (4, 5 absent) → the IoU [1, 1/3, 0] case
    assert without.auc == pytest.approx(3 / 7)
    assert without.n_frames == 3


# ------------------------------------------------------------------------------ aggregation
def test_mean_scores() -> None:
    a = SequenceScores(0.5, 0.6, 0.7, 0.8, 0.9, 10)
    b = SequenceScores(0.3, 0.2, 0.1, 0.0, float("nan"), 5)
    m = mean_scores([a, b])
    assert m.auc == pytest.approx(0.4)
    assert m.precision_20 == pytest.approx(0.4)
    assert m.antiuav_acc == pytest.approx(0.9)  # NaN sequence left out
    assert m.n_frames == 15
    with pytest.raises(ValueError, match="at least one"):
        mean_scores([])


def test_thresholds_are_the_documented_grids() -> None:
    np.testing.assert_allclose(SUCCESS_THRESHOLDS, np.arange(21) * 0.05)
    np.testing.assert_allclose(PRECISION_THRESHOLDS_PX, np.arange(51))
    np.testing.assert_allclose(NORM_PRECISION_THRESHOLDS, np.arange(51) * 0.01)
    with pytest.raises(ValueError, match="read-only"):
        SUCCESS_THRESHOLDS[0] = 1.0


# ------------------------------------------------------------------------------ validation
def test_inputs_are_not_modified() -> None:
    pred, gt, visible = _antiuav_case()
    copies = pred.copy(), gt.copy(), visible.copy()
    score_sequence(pred, gt, visible)
    iou_matrix(pred, gt)
    np.testing.assert_array_equal(pred, copies[0])
    np.testing.assert_array_equal(gt, copies[1])
    np.testing.assert_array_equal(visible, copies[2])


@pytest.mark.parametrize(
    ("pred", "gt", "match"),
    [
        (np.zeros((3, 4)), np.zeros((4, 4)), "same shape"),
        (np.zeros((3, 5)), np.zeros((3, 5)), r"shape \(N, 4\)"),
        (np.zeros(4), np.zeros(4), r"shape \(N, 4\)"),
        (np.array([[0.0, 0.0, np.nan, 1.0]]), np.ones((1, 4)), "all-finite or all-NaN"),
        (np.array([[0.0, 0.0, -1.0, 1.0]]), np.ones((1, 4)), "w, h >= 0"),
        (np.array([[0.0, 0.0, np.inf, 1.0]]), np.ones((1, 4)), "infinite"),
    ],
)
def test_box_validation(pred: np.ndarray, gt: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ious(pred, gt)
    with pytest.raises(ValueError, match=match):
        score_sequence(pred, gt)


def test_visible_validation() -> None:
    gt = np.array([GT10] * 3)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        antiuav_accuracy(gt, gt, np.ones(2, dtype=bool))
    with pytest.raises(ValueError, match="0 and 1"):
        antiuav_accuracy(gt, gt, np.array([0, 1, 2]))


def test_per_frame_and_threshold_validation() -> None:
    with pytest.raises(ValueError, match="1-D"):
        success_curve(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="non-empty"):
        precision_curve(np.zeros(3), thresholds=[])
