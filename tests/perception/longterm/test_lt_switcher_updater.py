"""Switcher, update gate, sample memory and the NCC verifier: each rule and its edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lt_synth import background, blocky, paste

from perception.tracking.longterm.switcher import Evidence, SwitcherConfig, SwitcherState, advance, is_low
from perception.tracking.longterm.updater import (
    Sample,
    SampleMemory,
    UpdateGate,
    context_box,
    crop_box,
    make_sample,
    should_update,
)
from perception.tracking.longterm.verifier import NCCVerifier, Verifier
from perception.types import BoxPx

SW = SwitcherConfig()
GOOD = Evidence(score=0.8, psr=10.0, similarity=0.9)
LOW = Evidence(score=0.8, psr=10.0, similarity=0.1)


# ---------------------------------------------------------------------------- switcher
@pytest.mark.parametrize(("evidence", "low"), [
    (GOOD, False),
    (Evidence(0.8, None, 0.9), False),              # no PSR reported: not checked
    (Evidence(0.05, 10.0, 0.9), True),              # score below min_score
    (Evidence(0.8, 2.0, 0.9), True),                # PSR below min_psr
    (Evidence(0.8, 10.0, 0.3), True),               # similarity below min_similarity
    (Evidence(math.nan, 10.0, 0.9), True),          # NaN counts as low, each field
    (Evidence(0.8, math.nan, 0.9), True),
    (Evidence(0.8, 10.0, math.nan), True),
    (Evidence(0.8, None, 0.9, has_box=False), True),  # no box
    (Evidence(SW.min_score, SW.min_psr, SW.min_similarity), False),  # thresholds are inclusive
    (Evidence(math.inf, math.inf, 0.9), False),
])
def test_is_low(evidence: Evidence, low: bool) -> None:
    assert is_low(evidence, SW) is low


AGREE = SwitcherConfig(agree=True)


@pytest.mark.parametrize(("evidence", "low"), [
    (Evidence(0.8, 10.0, 0.1), False),              # a low similarity alone: the DCF is sure
    (Evidence(0.8, None, 0.1), False),              # ... and reports no PSR
    (Evidence(0.2, 10.0, 0.1), True),               # ... but the score is unsure (< 0.3)
    (Evidence(0.8, 5.0, 0.1), True),                # ... or the PSR is (< 8)
    (Evidence(0.8, 10.0, math.nan), False),         # a NaN similarity is low, the DCF still sure
    (Evidence(0.05, 10.0, 0.9), True),              # the DCF alone still makes a low frame
    (Evidence(0.8, 2.0, 0.9), True),
    (Evidence(0.2, 5.0, 0.9), False),               # unsure but the verifier is content
    (Evidence(0.8, None, 0.9, has_box=False), True),
    (Evidence(AGREE.unsure_score, AGREE.unsure_psr, 0.1), False),  # inclusive
])
def test_agree_needs_the_verifier_and_an_unsure_local_tracker(evidence: Evidence, low: bool) -> None:
    assert is_low(evidence, AGREE) is low
    if low:  # what agree calls low, the verifier alone calls low too
        assert is_low(evidence, SW)


BOTH = SwitcherConfig(agree=True, unsure_both=True)


@pytest.mark.parametrize(("evidence", "low"), [
    (Evidence(0.6, 5.0, 0.0), False),               # the DCF still scores well: a shadow fooled the verifier
    (Evidence(0.25, 11.0, 0.0), False),             # the DCF's response is still sharp
    (Evidence(0.25, 5.0, 0.0), True),               # both unsure, and the verifier agrees
    (Evidence(0.25, None, 0.0), True),              # no PSR: the score alone decides
    (Evidence(0.6, None, 0.0), False),
    (Evidence(0.05, 20.0, 0.9), True),              # the DCF alone still makes a low frame
])
def test_unsure_both_needs_a_low_score_and_a_low_psr(evidence: Evidence, low: bool) -> None:
    assert is_low(evidence, BOTH) is low
    if low:  # stricter than agree: what it calls low, agree calls low too
        assert is_low(evidence, AGREE)


def test_uncertain_after_patience_consecutive_low_frames() -> None:
    state = SwitcherState()
    for n in range(1, SW.patience):
        state = advance(state, LOW, SW)
        assert state == SwitcherState(low_run=n, uncertain=False)
    state = advance(state, LOW, SW)
    assert state.uncertain and state.low_run == SW.patience
    state = advance(state, LOW, SW)
    assert state.uncertain and state.low_run == SW.patience + 1
    assert advance(state, GOOD, SW) == SwitcherState()


def test_a_confident_frame_resets_the_run() -> None:
    state = SwitcherState()
    for ev in [LOW] * 4 + [GOOD] + [LOW] * 4:
        state = advance(state, ev, SW)
    assert state == SwitcherState(low_run=4, uncertain=False)


def test_advance_is_pure() -> None:
    state = SwitcherState(low_run=2)
    assert advance(state, LOW, SW) == advance(state, LOW, SW) == SwitcherState(3, False)
    assert state == SwitcherState(low_run=2)


def test_custom_patience_and_validation() -> None:
    one = SwitcherConfig(patience=1)
    assert advance(SwitcherState(), LOW, one).uncertain
    for bad in ({"patience": 0}, {"patience": True}, {"patience": 2.5}, {"min_psr": math.nan},
                {"min_similarity": math.inf}, {"unsure_score": math.nan}, {"unsure_psr": math.inf}):
        with pytest.raises(ValueError):  # noqa: PT011 - per-field messages
            SwitcherConfig(**bad)


# ---------------------------------------------------------------------------- update gate
GATE = UpdateGate()


@pytest.mark.parametrize(("evidence", "update"), [
    (Evidence(0.8, 10.0, 0.9), True),
    (Evidence(0.8, None, 0.9), True),                # no PSR: not checked
    (Evidence(0.1, 10.0, 0.9), False),               # confidence
    (Evidence(0.8, 4.0, 0.9), False),                # PSR
    (Evidence(0.8, 10.0, 0.5), False),               # appearance
    (Evidence(math.nan, 10.0, 0.9), False),
    (Evidence(0.8, math.nan, 0.9), False),
    (Evidence(0.8, 10.0, math.nan), False),
    (Evidence(0.8, 10.0, 0.9, has_box=False), False),
    (Evidence(GATE.min_score, GATE.min_psr, GATE.min_similarity), True),
])
def test_should_update_needs_all_three(evidence: Evidence, update: bool) -> None:
    assert should_update(evidence, GATE) is update


def test_gate_is_stricter_than_switcher_by_default() -> None:
    assert GATE.min_score >= SW.min_score and GATE.min_psr >= SW.min_psr
    assert GATE.min_similarity >= SW.min_similarity
    with pytest.raises(ValueError, match="min_psr"):
        UpdateGate(min_psr=math.nan)


# ---------------------------------------------------------------------------- samples, memory
def _sample(i: int) -> Sample:
    box = BoxPx(float(i), 0.0, 4.0, 4.0)
    return Sample(i, box, np.full((4, 4), i, np.uint8), box)


def test_memory_pins_first_and_bounds_the_rest() -> None:
    mem = SampleMemory(capacity=4, min_interval=1)
    mem.reset(_sample(0), 0)
    for i in range(1, 10):
        assert mem.offer(_sample(i), i)
    assert len(mem) == 4
    assert [s.t_us for s in mem.samples] == [0, 7, 8, 9]
    assert mem.first is not None and mem.first.t_us == 0
    assert mem.latest is not None and mem.latest.t_us == 9


def test_memory_interval_and_edge_cases() -> None:
    mem = SampleMemory(capacity=8, min_interval=5)
    assert len(mem) == 0 and mem.latest is None and not mem.samples
    assert mem.offer(_sample(0), 0)       # an empty memory pins its first offer
    assert not mem.offer(_sample(1), 4)   # too soon
    assert mem.offer(_sample(2), 5)
    assert not mem.offer(_sample(3), 9)
    assert [s.t_us for s in mem.samples] == [0, 2]
    mem.reset(_sample(7), 20)
    assert [s.t_us for s in mem.samples] == [7] and mem.latest is mem.first
    only = SampleMemory(capacity=1, min_interval=1)
    only.reset(_sample(0))
    assert only.offer(_sample(1), 1) and [s.t_us for s in only.samples] == [0]
    with pytest.raises(ValueError, match="capacity"):
        SampleMemory(capacity=0)
    with pytest.raises(ValueError, match="min_interval"):
        SampleMemory(min_interval=0)


def test_crops_and_context() -> None:
    img = np.arange(100 * 80, dtype=np.uint32).reshape(80, 100).astype(np.uint8)
    crop = crop_box(img, BoxPx(10.4, 20.6, 5.2, 4.0))
    assert crop is not None and crop.shape == (4, 6) and not crop.flags.writeable
    assert np.array_equal(crop, img[21:25, 10:16])
    assert crop_box(img, BoxPx(95.0, 10.0, 10.0, 10.0)) is None   # half outside
    assert crop_box(img, BoxPx(10.0, 10.0, 2.0, 10.0)) is None    # too thin
    assert context_box(BoxPx(10.0, 10.0, 4.0, 30.0), 12.0) == BoxPx(6.0, 10.0, 12.0, 30.0)
    s = make_sample(img, BoxPx(50.0, 40.0, 4.0, 4.0), 123)
    assert s is not None and s.crop.shape == (12, 12)
    assert s.target_frac == pytest.approx((1 / 3, 1 / 3))
    assert make_sample(img, BoxPx(50.0, 40.0, 0.0, 4.0), 0) is None
    assert make_sample(img, BoxPx(-20.0, 40.0, 10.0, 10.0), 0) is None


# ---------------------------------------------------------------------------- NCC verifier
def _scene() -> tuple[np.ndarray, Sample]:
    img = paste(background(320, 240, seed=11), blocky(24, 12), 100, 80)
    box = BoxPx(100.0, 80.0, 24.0, 24.0)
    sample = make_sample(img, box, 0)
    assert sample is not None
    return img, sample


def test_ncc_verifier_scores() -> None:
    img, sample = _scene()
    v = NCCVerifier()
    assert isinstance(v, Verifier)
    same, shifted, other, outside = v.score(img, [
        BoxPx(100.0, 80.0, 24.0, 24.0), BoxPx(102.0, 79.0, 24.0, 24.0),
        BoxPx(200.0, 150.0, 24.0, 24.0), BoxPx(400.0, 10.0, 24.0, 24.0)], [sample])
    assert same > 0.95
    assert shifted > 0.8        # the margin search absorbs a couple of pixels
    assert other < 0.5
    assert outside == 0.0
    assert v.score(img, [BoxPx(100.0, 80.0, 24.0, 24.0)], []) == (0.0,)
    assert v.score(img, [], [sample]) == ()


def test_ncc_verifier_flat_and_large_boxes_are_finite() -> None:
    img, sample = _scene()
    v = NCCVerifier()
    flat = np.full_like(img, 90)
    assert v.score(flat, [BoxPx(100.0, 80.0, 24.0, 24.0)], [sample]) == (0.0,)
    flat_sample = Sample(0, sample.box, np.full((24, 24), 9, np.uint8), sample.box)
    assert v.score(img, [BoxPx(100.0, 80.0, 24.0, 24.0)], [flat_sample]) == (0.0,)
    scores = v.score(img, [BoxPx(0.0, 0.0, 320.0, 240.0), BoxPx(-10.0, -10.0, 30.0, 30.0)], [sample])
    assert all(math.isfinite(s) and -1.0 <= s <= 1.0 for s in scores)
    with pytest.raises(ValueError, match="size_px"):
        NCCVerifier(size_px=2)
