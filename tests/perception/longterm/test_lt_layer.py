"""The long-term layer around a local tracker: LOST while the target is gone, REDETECTED when it
is back, and the local tracker's results untouched while nothing is lost."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pytest
from lt_synth import FRAME_US, background, blocky, disappearing_target, noisy, observation, paste

from perception.boxes import iou
from perception.events import EventPacket, make_events
from perception.tracking import PhaseTimed, Tracker
from perception.tracking.longterm import (
    GatedLearning,
    LongTermConfig,
    LongTermTracker,
    ReportsConfidence,
    Repositionable,
)
from perception.tracking.longterm.switcher import SwitcherConfig
from perception.tracking.longterm.updater import Sample
from perception.tracking.longterm.verifier import NCCVerifier
from perception.tracking.opencv import OpenCVTracker
from perception.types import BoxPx, Observation, TrackResult, TrackState


# ---------------------------------------------------------------------------- with KCF
def test_lost_while_absent_and_reacquired_after() -> None:
    before, absent = 30, 30
    seq = disappearing_target(seed=0, before=before, absent=absent, after=25)
    lt = LongTermTracker(OpenCVTracker("kcf"))
    lt.initialize(observation(0, seq.frames[0]), seq.truth[0] or BoxPx(0, 0, 1, 1))
    results = [lt.update(observation(i, f)) for i, f in enumerate(seq.frames) if i > 0]
    by_frame = dict(enumerate(results, start=1))
    for r in results:
        assert (r.box is None) == (r.state is TrackState.LOST)
        assert math.isfinite(r.score)
    gone = [by_frame[i] for i in range(before, before + absent)]
    assert sum(r.state is TrackState.LOST for r in gone) >= 0.9 * absent
    assert not any(r.state is TrackState.REDETECTED for r in gone)  # no false re-acquisition
    back = before + absent
    hits = [i for i in range(back, back + 10)
            if (b := by_frame[i].box) is not None and (t := seq.truth[i]) is not None and iou(b, t) >= 0.3]
    assert hits, "not re-acquired within 10 frames"
    assert by_frame[hits[0]].state is TrackState.REDETECTED
    # ... and tracked from there on.
    tail = [iou(b, t) for i in range(hits[0], len(seq.frames))
            if (b := by_frame[i].box) is not None and (t := seq.truth[i]) is not None]
    assert len(tail) == len(seq.frames) - hits[0] and min(tail) >= 0.5
    # Before the loss the layer passed KCF's results through.
    assert all(by_frame[i].state is TrackState.TRACKING for i in range(1, before))


def test_stationary_target_is_the_bare_tracker() -> None:
    rng = np.random.default_rng(3)
    scene = paste(background(320, 240, seed=3), blocky(24, 30), 140, 100)
    frames = [noisy(scene, rng) for _ in range(40)]
    box = BoxPx(140.0, 100.0, 24.0, 24.0)
    bare, lt = OpenCVTracker("kcf"), LongTermTracker(OpenCVTracker("kcf"))
    bare.initialize(observation(0, frames[0]), box)
    lt.initialize(observation(0, frames[0]), box)
    for i in range(1, len(frames)):
        assert lt.update(observation(i, frames[i])) == bare.update(observation(i, frames[i]))
        assert lt.motion is not None and lt.motion.ok and not lt.searching


# ---------------------------------------------------------------------------- scripted local tracker
@dataclass(frozen=True)
class _Conf:
    peak: float
    psr: float


class Scripted:
    """A local tracker that replays boxes; records initialise calls."""

    name = "scripted"

    def __init__(self, boxes: list[BoxPx | None]) -> None:
        self.boxes = boxes
        self.step = 0
        self.inits: list[tuple[int, BoxPx]] = []

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.inits.append((obs.t_us, box))

    def update(self, obs: Observation) -> TrackResult:
        box = self.boxes[min(self.step, len(self.boxes) - 1)]
        self.step += 1
        if box is None:
            return TrackResult(obs.t_us, None, 0.0, TrackState.LOST)
        return TrackResult(obs.t_us, box, 0.9, TrackState.TRACKING)


class ScriptedRepositionable(Scripted):
    def __init__(self, boxes: list[BoxPx | None]) -> None:
        super().__init__(boxes)
        self.priors: list[tuple[int, BoxPx]] = []

    def reposition(self, box: BoxPx) -> None:
        self.priors.append((self.step, box))


class ScriptedPsr(Scripted):
    def __init__(self, boxes: list[BoxPx | None], psr: float) -> None:
        super().__init__(boxes)
        self.confidence = _Conf(0.9, psr)


TEX = blocky(24, 40)
BG = background(400, 300, seed=41)


def _frame(target_xy: tuple[int, int] | None, cam: tuple[int, int] = (0, 0)) -> np.ndarray:
    """A 320x240 view at camera offset ``cam`` of the 400x300 world, the target at world ``xy``."""
    world = BG if target_xy is None else paste(BG, TEX, *target_xy)
    return np.ascontiguousarray(world[cam[1]:cam[1] + 240, cam[0]:cam[0] + 320])


def test_protocols() -> None:
    lt = LongTermTracker(OpenCVTracker("kcf"))
    assert isinstance(lt, Tracker) and isinstance(lt, PhaseTimed)
    assert lt.name == "opencv-kcf+lt"
    assert isinstance(ScriptedRepositionable([]), Repositionable)
    assert not isinstance(Scripted([]), Repositionable)
    assert isinstance(ScriptedPsr([], 1.0), ReportsConfidence)
    assert not isinstance(OpenCVTracker("kcf"), ReportsConfidence | Repositionable)


def test_camera_motion_repositions_the_local_tracker() -> None:
    """The camera pans 4 px/frame; the world-fixed target moves the other way in the image; the
    prior handed to the tracker is the last box moved by the measured camera motion."""
    cams = [(4 * i, 2 * i) for i in range(12)]
    truth = [BoxPx(150.0 - cx, 120.0 - cy, 24.0, 24.0) for cx, cy in cams]
    local = ScriptedRepositionable(list[BoxPx | None](truth[1:]))
    lt = LongTermTracker(local)
    lt.initialize(observation(0, _frame((150, 120), cams[0])), truth[0])
    for i in range(1, len(cams)):
        lt.update(observation(i, _frame((150, 120), cams[i])))
        assert lt.motion is not None and lt.motion.ok
        assert lt.motion.affine[2] == pytest.approx(-4.0, abs=0.3)
        assert lt.motion.affine[5] == pytest.approx(-2.0, abs=0.3)
    assert len(local.priors) == len(cams) - 1
    for step, prior in local.priors:
        assert iou(prior, truth[step + 1]) > 0.85


def test_coasting_then_lost_then_redetected() -> None:
    """The local tracker drifts onto background at frame 1; the target sits elsewhere."""
    cfg = LongTermConfig()
    n_low = cfg.switcher.patience
    drift = BoxPx(250.0, 30.0, 24.0, 24.0)
    local = Scripted([drift] * 20)
    lt = LongTermTracker(local, cfg)
    lt.initialize(observation(0, _frame((100, 100))), BoxPx(100.0, 100.0, 24.0, 24.0))
    states = []
    for i in range(1, n_low + 1):
        r = lt.update(observation(i, _frame(None if i < n_low else (40, 160))))
        states.append(r.state)
        if r.state is TrackState.COASTING:
            assert r.box == drift
    assert states[:cfg.coast_frames] == [TrackState.COASTING] * cfg.coast_frames
    assert states[cfg.coast_frames:n_low - 1] == [TrackState.LOST] * (n_low - 1 - cfg.coast_frames)
    assert states[-1] is TrackState.REDETECTED  # the n-th low frame searches, and finds it
    assert len(local.inits) == 2
    t_us, box = local.inits[-1]
    assert t_us == n_low * FRAME_US and iou(box, BoxPx(40.0, 160.0, 24.0, 24.0)) >= 0.5
    assert not lt.searching


def test_search_keeps_reporting_lost_without_a_target() -> None:
    local = Scripted([None])
    lt = LongTermTracker(local, LongTermConfig(redetect_interval=2))
    lt.initialize(observation(0, _frame((100, 100))), BoxPx(100.0, 100.0, 24.0, 24.0))
    passes = []
    for i in range(1, 15):
        r = lt.update(observation(i, _frame(None)))
        assert r.state is TrackState.LOST and r.box is None  # no box from the tracker: no COASTING
        passes.append("redetect" in lt.last_phase_ms)
    patience = lt.config.switcher.patience
    assert lt.searching and local.step == patience  # the local tracker does not run while searching
    assert passes == [False] * (patience - 1) + [i % 2 == 0 for i in range(patience, 15)]
    assert len(local.inits) == 1


def test_low_psr_counts_as_low_even_when_appearance_agrees() -> None:
    box = BoxPx(100.0, 100.0, 24.0, 24.0)
    lt = LongTermTracker(ScriptedPsr([box] * 5, psr=1.0))
    lt.initialize(observation(0, _frame((100, 100))), box)
    r = lt.update(observation(1, _frame((100, 100))))
    assert lt.evidence is not None and lt.evidence.similarity > 0.9 and lt.evidence.psr == 1.0
    assert r.state is TrackState.COASTING
    ok = LongTermTracker(ScriptedPsr([box] * 5, psr=20.0))
    ok.initialize(observation(0, _frame((100, 100))), box)
    assert ok.update(observation(1, _frame((100, 100)))).state is TrackState.TRACKING


def test_events_only_steps_pass_through() -> None:
    box = BoxPx(100.0, 100.0, 24.0, 24.0)
    local = Scripted([box] * 3)
    lt = LongTermTracker(local)
    lt.initialize(observation(0, _frame((100, 100))), box)
    packet = EventPacket(make_events([1], [2], [3], [1]), 320, 240, 0, 10)
    r = lt.update(Observation(FRAME_US, None, packet))
    assert r == TrackResult(FRAME_US, box, 0.9, TrackState.TRACKING)
    assert lt.motion is None and lt.evidence is None


def test_event_only_init_passes_the_local_tracker_through() -> None:
    """Initialised without a frame (an event camera alone), the layer has nothing to verify
    against: the local tracker's results pass through, also on later frames, until the next
    initialize."""
    box = BoxPx(100.0, 100.0, 24.0, 24.0)
    local = Scripted([box, None, box, box])
    lt = LongTermTracker(local)
    packet = EventPacket(make_events([1], [2], [3], [1]), 320, 240, 0, 10)
    lt.initialize(Observation(0, None, packet), box)
    assert local.inits == [(0, box)]
    results = [lt.update(observation(i, _frame(None))) for i in range(1, 5)]
    assert results == [TrackResult(i * FRAME_US, b, 0.0 if b is None else 0.9,
                                   TrackState.LOST if b is None else TrackState.TRACKING)
                       for i, b in enumerate([box, None, box, box], start=1)]
    assert lt.evidence is None and lt.motion is None and not lt.searching
    lt.initialize(observation(0, _frame((100, 100))), box)  # with a frame: the layer is back
    lt.update(observation(1, _frame((100, 100))))
    assert lt.evidence is not None


class ScriptedGated(ScriptedPsr):
    """A gated local tracker: records the layer's settle calls."""

    def __init__(self, boxes: list[BoxPx | None], psr: float) -> None:
        super().__init__(boxes, psr)
        self.defer_learning = False
        self.settled: list[bool] = []

    def settle(self, learn: bool) -> None:
        self.settled.append(learn)


def test_low_frames_veto_the_local_model_update() -> None:
    """The local tracker drifts onto background from frame 3: its model update is applied on the
    confident frames and dropped on the low ones."""
    box, drift = BoxPx(100.0, 100.0, 24.0, 24.0), BoxPx(250.0, 30.0, 24.0, 24.0)
    local = ScriptedGated([box, box, drift, drift], psr=20.0)
    lt = LongTermTracker(local)
    assert isinstance(local, GatedLearning) and local.defer_learning
    lt.initialize(observation(0, _frame((100, 100))), box)
    states = [lt.update(observation(i, _frame((100, 100)))).state for i in range(1, 5)]
    assert states == [TrackState.TRACKING, TrackState.TRACKING, TrackState.COASTING, TrackState.LOST]
    assert local.settled == [True, True, False, False]
    off = ScriptedGated([box], psr=20.0)
    LongTermTracker(off, LongTermConfig(veto_local=False))
    assert not off.defer_learning


class FooledVerifier(NCCVerifier):
    """Scores every box 0 after initialisation, as the net verifier did under a shadow."""

    def score(self, gray: np.ndarray, boxes: Sequence[BoxPx],
              memory: Sequence[Sample]) -> tuple[float, ...]:
        return tuple(0.0 for _ in boxes)


@pytest.mark.parametrize("psr", [20.0, 2.0])
def test_a_sure_local_tracker_ends_the_search_with_resume_frames(psr: float) -> None:
    """The verifier is fooled on every frame, so the switcher searches and re-detection never
    accepts. With ``resume_frames=3`` the local tracker runs on (its model update dropped) and,
    when sure (PSR 20 >= unsure_psr 8), its box ends the search after three frames, without a
    re-initialisation; an unsure one (PSR 2) stays LOST, as does any tracker with the option off."""
    box = BoxPx(100.0, 100.0, 24.0, 24.0)
    runs = {}
    for resume in (0, 3):
        local = ScriptedGated([box] * 40, psr=psr)
        lt = LongTermTracker(local, LongTermConfig(resume_frames=resume), verifier=FooledVerifier())
        lt.initialize(observation(0, _frame((100, 100))), box)
        runs[resume] = [lt.update(observation(i, _frame((100, 100)))).state for i in range(1, 13)]
        assert local.inits == [(0, box)]  # never re-initialised: no candidate was accepted
        assert True not in local.settled[lt.config.switcher.patience:]  # no learning while searching
    patience = LongTermConfig().switcher.patience
    assert runs[0][patience - 1:] == [TrackState.LOST] * (13 - patience)
    if psr < 8.0:
        assert runs[3] == runs[0]
        return
    # search frames patience, +1, +2 are sure: the third ends the search, then the next round
    assert runs[3][patience - 1:patience + 2] == [TrackState.LOST, TrackState.LOST, TrackState.REDETECTED]
    assert runs[3][:patience - 1] == runs[0][:patience - 1]


def test_errors_and_config_validation() -> None:
    lt = LongTermTracker(Scripted([None]))
    with pytest.raises(RuntimeError, match="before initialize"):
        lt.update(observation(0, _frame(None)))
    with pytest.raises(ValueError, match="empty or outside"):
        lt.initialize(observation(0, _frame(None)), BoxPx(400.0, 0.0, 10.0, 10.0))
    border = LongTermTracker(Scripted([BoxPx(300.0, 100.0, 20.0, 24.0)]))  # reports the clipped box
    border.initialize(observation(0, _frame((300, 100))), BoxPx(300.0, 100.0, 40.0, 24.0))  # over the edge
    assert border.update(observation(1, _frame((300, 100)))).state is TrackState.TRACKING
    with pytest.raises(ValueError, match="coast_frames"):
        LongTermConfig(coast_frames=5)
    with pytest.raises(ValueError, match="coast_frames"):
        LongTermConfig(switcher=SwitcherConfig(patience=2), coast_frames=2)
    with pytest.raises(ValueError, match="redetect_interval"):
        LongTermConfig(redetect_interval=0)
    with pytest.raises(ValueError, match="accept_similarity"):
        LongTermConfig(accept_similarity=math.nan)
    with pytest.raises(ValueError, match="reposition_px"):
        LongTermConfig(reposition_px=-1.0)
