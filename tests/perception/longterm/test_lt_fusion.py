"""The fusion tracker's hooks for the long-term layer (reposition, confidence, the gated model
update) and the layer around it: the bare tracker's results where nothing is lost."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lt_synth import FRAME_US, background, blocky, noisy, observation, paste

from perception.boxes import iou
from perception.events import EventPacket, make_events
from perception.tracking import PhaseTimed, Tracker
from perception.tracking.fusion import FusionConfig, FusionTracker
from perception.tracking.longterm import (
    GatedLearning,
    LongTermConfig,
    LongTermTracker,
    ReportsConfidence,
    Repositionable,
)
from perception.tracking.longterm.motion import CameraMotion, relative_motion
from perception.types import BoxPx, Observation, TrackResult, TrackState

SIDE = 24
TEX = blocky(SIDE, 5)
WORLD = background(480, 360, seed=11)


def _view(target_xy: tuple[int, int], cam: tuple[int, int] = (0, 0)) -> np.ndarray:
    """A 320x240 view at camera offset ``cam`` of the world with the target at world ``xy``."""
    world = paste(WORLD, TEX, *target_xy)
    return np.ascontiguousarray(world[cam[1]:cam[1] + 240, cam[0]:cam[0] + 320])


def _moving_target(n: int = 30, seed: int = 0) -> tuple[list[Observation], list[BoxPx]]:
    """A still camera, the target moving ~2 px/frame; sensor noise."""
    rng = np.random.default_rng(seed)
    obs, truth = [], []
    for i in range(n):
        x, y = 100 + 2 * i, 90 + round(6 * math.sin(i / 6))
        obs.append(observation(i, noisy(_view((x, y)), rng)))
        truth.append(BoxPx(float(x), float(y), float(SIDE), float(SIDE)))
    return obs, truth


def _events_only(t_us: int) -> Observation:
    """An observation a ``frames`` tracker has no input in."""
    packet = EventPacket(make_events([t_us - 1], [5], [5], [1]), 320, 240, t_us - 10, t_us)
    return Observation(t_us, None, packet)


def _run(tracker: Tracker, obs: list[Observation], box: BoxPx) -> list[TrackResult]:
    tracker.initialize(obs[0], box)
    return [tracker.update(o) for o in obs[1:]]


def _frames_tracker(crop_px: int = 32) -> FusionTracker:
    """The frames-only fusion tracker with its random net (a small crop by default: fast)."""
    return FusionTracker(FusionConfig(mode="frames", crop_px=crop_px))


def test_fusion_tracker_implements_the_layer_protocols() -> None:
    tracker = _frames_tracker()
    assert isinstance(tracker, Repositionable) and isinstance(tracker, ReportsConfidence)
    assert isinstance(tracker, GatedLearning) and tracker.defer_learning is False
    lt = LongTermTracker(_frames_tracker())
    assert isinstance(lt, Tracker) and isinstance(lt, PhaseTimed)
    assert isinstance(lt.local, FusionTracker) and lt.local.defer_learning is True  # the layer gates it
    no_veto = LongTermTracker(_frames_tracker(), LongTermConfig(veto_local=False))
    assert isinstance(no_veto.local, FusionTracker) and no_veto.local.defer_learning is False


def test_confidence_is_each_steps_peak_and_psr() -> None:
    obs, truth = _moving_target(8)
    tracker = _frames_tracker()
    tracker.initialize(obs[0], truth[0])
    assert tracker.confidence.peak == 1.0 and tracker.confidence.psr == math.inf
    cfg = tracker.config
    for o in obs[1:]:
        r = tracker.update(o)
        assert r.state is TrackState.TRACKING and r.score == tracker.confidence.peak
        assert math.isfinite(tracker.confidence.psr) and tracker.confidence.psr >= cfg.min_psr
    tracker.update(_events_only(obs[-1].t_us + FRAME_US))  # no input it uses: no confidence
    assert (tracker.confidence.peak, tracker.confidence.psr) == (0.0, 0.0)


def test_reposition_moves_the_search_without_relearning() -> None:
    """The camera jumps 36 px between two frames (more than the DCF finds from where it was):
    moved to the camera-shifted box first, it finds the target; the models are not touched."""
    box0 = BoxPx(150.0, 110.0, SIDE, SIDE)
    frame0, frame1 = _view((150, 110)), _view((150, 110), cam=(30, 20))
    truth1 = BoxPx(120.0, 90.0, SIDE, SIDE)
    bare, moved = _frames_tracker(), _frames_tracker()
    for t in (bare, moved):
        t.initialize(observation(0, frame0), box0)
    models = dict(moved._state.models)  # type: ignore[union-attr]
    moved.reposition(BoxPx(120.0, 90.0, SIDE, SIDE))
    assert moved._state is not None and moved._state.models == models  # same model objects
    assert iou(bare.update(observation(1, frame1)).box or box0, truth1) < 0.3
    r = moved.update(observation(1, frame1))
    assert r.state is TrackState.TRACKING and r.box is not None and iou(r.box, truth1) > 0.8
    # nothing before initialize; an empty box changes nothing
    _frames_tracker().reposition(box0)
    moved.reposition(BoxPx(0.0, 0.0, 0.0, 5.0))
    assert moved._state.box() == r.box


def test_repositioned_box_is_the_reported_box() -> None:
    """With the box net's corrections in place, the reported box after a reposition is the one
    given (a step without input reports it)."""
    obs, truth = _moving_target(4)
    tracker = _frames_tracker()
    tracker.initialize(obs[0], truth[0])
    assert tracker._state is not None
    tracker._state.box_log, tracker._state.box_shift = (0.05, -0.03), (0.1, -0.05)  # as after refinement
    target = BoxPx(60.0, 70.0, 30.0, 20.0)
    tracker.reposition(target)
    r = tracker.update(_events_only(FRAME_US))
    assert r.state is TrackState.COASTING and r.box is not None
    assert r.box.as_tuple() == pytest.approx(target.as_tuple(), abs=1e-9)


def test_deferred_learning_is_the_same_unless_vetoed() -> None:
    obs, truth = _moving_target(12)
    reference = _run(_frames_tracker(), obs, truth[0])
    deferred = _frames_tracker()
    deferred.defer_learning = True
    deferred.initialize(obs[0], truth[0])
    settled = []
    for o in obs[1:]:
        settled.append(deferred.update(o))
        deferred.settle(True)
    assert settled == reference
    pending = _frames_tracker()  # pending updates nobody settles are applied by the next update
    pending.defer_learning = True
    assert _run(pending, obs, truth[0]) == reference
    vetoed = _frames_tracker()
    vetoed.defer_learning = True
    vetoed.initialize(obs[0], truth[0])
    assert vetoed._state is not None
    first = dict(vetoed._state.models)
    for o in obs[1:]:
        vetoed.update(o)
        vetoed.settle(False)
    assert vetoed._state.models == first  # never learnt after the first frame


def test_layer_around_fusion_is_the_bare_tracker_on_a_still_camera() -> None:
    """Nothing lost, a still camera: the layer returns the bare tracker's results, bit for bit
    (no reposition below ``reposition_px``, no veto on confident frames), and forwards its phases."""
    obs, truth = _moving_target(20)
    bare = _run(_frames_tracker(64), obs, truth[0])
    lt = LongTermTracker(_frames_tracker(64))
    wrapped = _run(lt, obs, truth[0])
    assert wrapped == bare
    assert all(r.state is TrackState.TRACKING for r in wrapped)
    assert lt.motion is not None and lt.motion.ok and lt.repositioned is None
    assert {"cme", "local", "verify"} <= set(lt.last_phase_ms)
    # initialize starts from scratch: the same tracker runs the same track again
    assert _run(lt, obs, truth[0]) == bare


def test_layer_repositions_fusion_when_the_camera_pans() -> None:
    """The camera pans 9 px/frame over a world-fixed target: the local tracker's search is moved
    by the measured motion before each update, and it stays on the target."""
    cams = [(9 * i, 4 * i) for i in range(14)]
    truth = [BoxPx(200.0 - cx, 150.0 - cy, SIDE, SIDE) for cx, cy in cams]
    rng = np.random.default_rng(2)
    obs = [observation(i, noisy(_view((200, 150), cam), rng)) for i, cam in enumerate(cams)]
    lt = LongTermTracker(_frames_tracker())
    lt.initialize(obs[0], truth[0])
    for i in range(1, len(obs)):
        r = lt.update(obs[i])
        assert r.state is TrackState.TRACKING and r.box is not None and iou(r.box, truth[i]) > 0.7
        assert lt.repositioned is not None  # 9 px > reposition_px
        assert lt.repositioned.x == pytest.approx(truth[i].x, abs=1.5)  # the last box moved by the pan
    off = LongTermTracker(_frames_tracker(), LongTermConfig(reposition=False))
    off.initialize(obs[0], truth[0])
    off.update(obs[1])
    assert off.repositioned is None


def test_relative_motion_composes_two_motions_from_one_reference() -> None:
    to_prev = CameraMotion((1.0, 0.0, 3.0, 0.0, 1.0, -2.0), 50, 60, 50 / 60, ok=True)
    to_cur = CameraMotion((1.0, 0.0, 7.0, 0.0, 1.0, 1.0), 40, 60, 40 / 60, ok=True)
    step = relative_motion(to_cur, to_prev)
    assert step.ok and step.affine == pytest.approx((1.0, 0.0, 4.0, 0.0, 1.0, 3.0))
    assert step.inliers == 40
    assert not relative_motion(to_cur, CameraMotion.failed()).ok
