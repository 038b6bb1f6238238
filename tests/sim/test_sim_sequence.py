"""Whole synthetic sequences and the named suites."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from perception.events import EVENT_DTYPE
from perception.types import Modality
from sim import SUITES, SimSequence, Split, render_sequence, suite_specs


@pytest.fixture(scope="module")
def smoke() -> list[SimSequence]:
    return [render_sequence(s) for s in suite_specs("smoke")]


def test_smoke_suite_shapes_and_timestamps(smoke: list[SimSequence]) -> None:
    assert len(smoke) == 2
    for seq in smoke:
        n = len(seq)
        assert n == seq.spec.n_frames
        assert seq.timestamps_us.dtype == np.int64
        assert np.all(np.diff(seq.timestamps_us) > 0)
        shape = (n, seq.height, seq.width) + ((3,) if seq.modality is Modality.RGB else ())
        assert seq.frames.shape == shape and seq.frames.dtype == np.uint8
        assert seq.boxes.shape == (n, 4) and seq.target_ned.shape == (n, 3)
        assert np.array_equal(np.isnan(seq.boxes[:, 0]), ~seq.visible)
        period = 1e6 / seq.fps
        assert seq.events.t0_us == seq.timestamps_us[0]
        assert seq.events.t1_us == seq.timestamps_us[-1] + int(np.ceil(period))
        assert seq.info["split"] == "eval" and seq.info["seed"] == seq.spec.seed
        assert (seq.camera.width, seq.camera.height) == (seq.width, seq.height)


def test_events_exist_sorted_and_inside_window(smoke: list[SimSequence]) -> None:
    for seq in smoke:
        ev = seq.events.events
        assert ev.dtype == EVENT_DTYPE
        assert len(seq.events) > 1000
        assert np.all(np.diff(ev["t"]) >= 0)
        assert set(np.unique(ev["p"]).tolist()) <= {-1, 1}
        # events arrive throughout the sequence, not only at frame times
        assert np.unique(ev["t"]).size > 10 * len(seq)


def test_events_concentrate_on_target_and_edges(smoke: list[SimSequence]) -> None:
    seq = smoke[0]  # normal light: events come from motion over texture, not from the light
    assert seq.info["program"] == "normal"
    ev = seq.events.events
    counts = np.zeros((seq.height, seq.width))
    np.add.at(counts, (ev["y"].astype(np.intp), ev["x"].astype(np.intp)), 1)
    gray = cv2.cvtColor(seq.frames[len(seq) // 2], cv2.COLOR_BGR2GRAY).astype(np.float32)
    grad = np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1))
    edges = grad > np.quantile(grad, 0.9)
    flat = grad < np.quantile(grad, 0.5)
    assert counts[edges].mean() > 1.5 * counts[flat].mean()
    # per frame: events in the target box vs the whole image
    in_box, total_rate = [], []
    for k in range(len(seq) - 1):
        if not seq.visible[k]:
            continue
        pk = seq.events.slice(int(seq.timestamps_us[k]), int(seq.timestamps_us[k + 1])).events
        x, y, w, h = seq.boxes[k]
        inside = ((pk["x"] >= x) & (pk["x"] < x + w) & (pk["y"] >= y) & (pk["y"] < y + h))
        in_box.append(inside.sum() / (w * h))
        total_rate.append(pk.size / (seq.width * seq.height))
    assert np.mean(in_box) > 2.0 * np.mean(total_rate)


def test_same_spec_gives_identical_output() -> None:
    spec = replace(suite_specs("smoke")[1], n_frames=12)
    a, b = render_sequence(spec), render_sequence(spec)
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.events.events, b.events.events)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    np.testing.assert_array_equal(a.target_ned, b.target_ned)
    assert a.info == b.info
    assert a.frames.tobytes() == b.frames.tobytes()


def test_render_without_events_and_progress() -> None:
    spec = replace(suite_specs("smoke")[0], n_frames=5, modality=Modality.IR)
    calls: list[tuple[int, int]] = []
    seq = render_sequence(spec, events=False, progress=lambda k, n: calls.append((k, n)))
    assert len(seq.events) == 0
    assert calls == [(k, 5) for k in range(1, 6)]
    assert seq.frames.shape == (5, spec.height_px, spec.width_px)
    # IR: the hot target is brighter than the background
    k = int(np.flatnonzero(seq.visible)[0])
    x, y, w, h = seq.boxes[k].astype(int)
    patch = seq.frames[k, y:y + h, x:x + w].astype(float)
    assert patch.max() > np.median(seq.frames[k]) + 40


def test_suites_are_well_formed() -> None:
    assert set(SUITES) >= {"smoke", "hdr-dev", "hdr-val", "hdr-check", "hdr-train"}
    dev, val, train = suite_specs("hdr-dev"), suite_specs("hdr-val"), suite_specs("hdr-train")
    check = suite_specs("hdr-check")
    assert len(dev) >= 12 and len(train) >= 24 and len(val) == 2 * len(dev) and len(check) == len(dev)
    assert all(s.split is Split.EVAL for s in dev + val + check)
    assert all(s.split is Split.TRAIN for s in train)
    seeds = [{s.seed for s in suite} for suite in (dev, val, check, train)]
    assert sum(map(len, seeds)) == len(set().union(*seeds))  # disjoint seed sets
    # hdr-val and hdr-check repeat hdr-dev's scenarios (same settings but the seed and the name)
    for d, v, c in zip(dev, val[:len(dev)], check, strict=True):
        assert d.name.removeprefix("dev") == v.name.removeprefix("val") == c.name.removeprefix("check")
        for o in (v, c):
            assert (d.illumination, d.target, d.modality) == (o.illumination, o.target, o.modality)
    assert any(s.modality is Modality.IR for s in dev)
    assert len({s.illumination.program for s in dev}) >= 8
    assert len({s.target for s in dev}) >= 3
    assert all((s.width_px, s.height_px) == (346, 260) for s in dev)
    names = [s.name for s in dev + val + check + train]
    assert len(set(names)) == len(names)
    with pytest.raises(KeyError, match="known"):
        suite_specs("nope")
