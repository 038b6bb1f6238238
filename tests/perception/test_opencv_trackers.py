"""OpenCV CSRT / KCF / MOSSE wrappers on a seeded synthetic scene (320x240)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from perception.boxes import iou
from perception.events import EventPacket, make_events
from perception.tracking import Tracker
from perception.tracking.opencv import OpenCVTracker, available_kinds
from perception.types import BoxPx, Frame, Modality, Observation, TrackState

W, H = 320, 240
SIZE = 32  # target side, px
FRAME_US = 33_333


@dataclass(frozen=True)
class Scene:
    gray: list[npt.NDArray[np.uint8]]
    boxes: list[BoxPx]


def make_scene(n: int = 60, seed: int = 0, *, leave: bool = False) -> Scene:
    """A 32x32 blocky random-texture square over a smooth random background, sensor noise sigma 4.

    Default motion: 2 px/frame to the right plus a vertical sine (amplitude 25 px).
    ``leave=True``: 4 px/frame to the right from x = 200, leaving the image after ~30 frames.
    """
    rng = np.random.default_rng(seed)
    noise = rng.normal(128.0, 60.0, (H, W)).astype(np.float32)
    bg = cv2.normalize(cv2.GaussianBlur(noise, (0, 0), 3), None, 30, 220, cv2.NORM_MINMAX)
    blocks = rng.integers(0, 256, (SIZE // 4, SIZE // 4)).astype(np.float32)
    tex = cv2.resize(blocks, (SIZE, SIZE), interpolation=cv2.INTER_NEAREST)
    frames, boxes = [], []
    for t in range(n):
        if leave:
            x, y = 200.0 + 4.0 * t, 100.0
        else:
            x, y = 60.0 + 2.0 * t, 100.0 + 25.0 * np.sin(t / 10.0)
        xi, yi = round(x), round(y)
        img = bg.copy()
        x0, x1, y0, y1 = max(xi, 0), min(xi + SIZE, W), max(yi, 0), min(yi + SIZE, H)
        if x1 > x0 and y1 > y0:
            img[y0:y1, x0:x1] = tex[y0 - yi : y1 - yi, x0 - xi : x1 - xi]
        img = img + rng.normal(0.0, 4.0, img.shape).astype(np.float32)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
        boxes.append(BoxPx(float(xi), float(yi), float(SIZE), float(SIZE)))
    return Scene(frames, boxes)


def obs(i: int, gray: npt.NDArray[np.uint8], *, as_gray: bool) -> Observation:
    t = i * FRAME_US
    if as_gray:
        return Observation(t, Frame(t, gray, Modality.GRAY))
    return Observation(t, Frame(t, cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR), Modality.RGB))


def run(kind: str, scene: Scene, *, as_gray: bool) -> list[float]:
    tracker = OpenCVTracker(kind)  # type: ignore[arg-type]
    tracker.initialize(obs(0, scene.gray[0], as_gray=as_gray), scene.boxes[0])
    out = []
    for i in range(1, len(scene.gray)):
        r = tracker.update(obs(i, scene.gray[i], as_gray=as_gray))
        assert r.t_us == i * FRAME_US
        assert (r.box is None) == (r.state is TrackState.LOST)
        out.append(0.0 if r.box is None else iou(r.box, scene.boxes[i]))
    return out


@pytest.fixture(scope="module")
def scene() -> Scene:
    return make_scene()


def test_contrib_trackers_available() -> None:
    assert {"csrt", "kcf"} <= set(available_kinds())


@pytest.mark.parametrize("kind", ["csrt", "kcf", "kcf-paper"])
def test_tracks_moving_textured_square(kind: str, scene: Scene) -> None:
    ious = run(kind, scene, as_gray=False)
    assert np.mean(np.array(ious) > 0.5) >= 0.9


@pytest.mark.parametrize("kind", ["csrt", "kcf"])
def test_gray_input(kind: str) -> None:
    short = make_scene(25, seed=1)
    ious = run(kind, short, as_gray=True)
    assert np.mean(np.array(ious) > 0.5) >= 0.9


@pytest.mark.skipif("mosse" not in available_kinds(), reason="cv2.legacy missing")
def test_mosse_runs(scene: Scene) -> None:
    ious = run("mosse", scene, as_gray=True)
    assert np.mean(np.array(ious[:10]) > 0.5) == 1.0


@pytest.mark.parametrize("kind", available_kinds())
def test_target_leaving_the_image(kind: str) -> None:
    sc = make_scene(40, seed=2, leave=True)
    tracker = OpenCVTracker(kind)
    tracker.initialize(obs(0, sc.gray[0], as_gray=True), sc.boxes[0])
    results = [tracker.update(obs(i, sc.gray[i], as_gray=True)) for i in range(1, len(sc.gray))]
    for r in results:
        assert (r.box is None) == (r.state is TrackState.LOST)
        assert r.score == (0.0 if r.box is None else 1.0)
        if r.box is not None:  # reported boxes are clipped to the image
            assert r.box.x >= 0 and r.box.y >= 0
            assert r.box.x + r.box.w <= W and r.box.y + r.box.h <= H
    # The target is gone from frame 30 (x = 320) on.
    if kind == "mosse":
        # MOSSE searches only inside the box, so 4 px/frame may lose it early; only the loss at
        # the end is checked.
        assert results[-1].state is TrackState.LOST
        return
    # While the target is well inside the image, CSRT and KCF keep it.
    assert all(r.state is TrackState.TRACKING for r in results[:10])
    if kind == "kcf":
        assert results[-1].state is TrackState.LOST
    if kind == "kcf-paper":  # no failure test: a box on every frame, as published
        assert all(r.state is TrackState.TRACKING for r in results)
    # CSRT has no real failure test and keeps a (clipped) box at the border: not checked.


def test_satisfies_protocol_and_names() -> None:
    for kind in available_kinds():
        t = OpenCVTracker(kind)
        assert isinstance(t, Tracker)
        assert t.name == f"opencv-{kind}"
    with pytest.raises(ValueError, match="kind must be one of"):
        OpenCVTracker("goturn")  # type: ignore[arg-type]


def test_init_box_validation(scene: Scene) -> None:
    t = OpenCVTracker("kcf")
    o = obs(0, scene.gray[0], as_gray=True)
    with pytest.raises(ValueError, match="degenerate"):
        t.initialize(o, BoxPx(10.0, 10.0, 0.4, 20.0))
    with pytest.raises(ValueError, match="degenerate"):
        t.initialize(o, BoxPx(W - 0.8, 10.0, 20.0, 20.0))  # 0.8 px left after clipping
    with pytest.raises(ValueError, match="does not overlap"):
        t.initialize(o, BoxPx(W + 5.0, 10.0, 20.0, 20.0))
    # Partly outside is fine: clipped to the image and rounded.
    t.initialize(o, BoxPx(-5.3, 100.2, 30.0, 32.0))


def test_update_before_initialize_and_event_only_observation(scene: Scene) -> None:
    t = OpenCVTracker("kcf")
    with pytest.raises(RuntimeError, match="before initialize"):
        t.update(obs(0, scene.gray[0], as_gray=True))
    packet = EventPacket(make_events([], [], [], []), W, H, 0, FRAME_US)
    events_only = Observation(0, events=packet)
    with pytest.raises(ValueError, match="need a frame"):
        t.initialize(events_only, scene.boxes[0])
    t.initialize(obs(0, scene.gray[0], as_gray=True), scene.boxes[0])
    with pytest.raises(ValueError, match="need a frame"):
        t.update(events_only)


def test_frames_are_not_modified(scene: Scene) -> None:
    frames = [cv2.cvtColor(g, cv2.COLOR_GRAY2BGR) for g in scene.gray[:5]]
    copies = [f.copy() for f in frames]
    t = OpenCVTracker("csrt")
    t.initialize(Observation(0, Frame(0, frames[0])), scene.boxes[0])
    for i in range(1, 5):
        t.update(Observation(i, Frame(i, frames[i])))
    for f, c in zip(frames, copies, strict=True):
        np.testing.assert_array_equal(f, c)
