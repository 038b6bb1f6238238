from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.boxes import clip_px, iou, norm_to_px, px_to_norm, rect_norm_to_px
from perception.events import EVENT_DTYPE, EventPacket, concat_packets, make_events, split_at
from perception.types import BoxNorm, BoxPx, Frame, Modality, Observation


def test_box_validation() -> None:
    with pytest.raises(ValueError, match="finite"):
        BoxPx(math.nan, 0, 1, 1)
    with pytest.raises(ValueError, match="w, h >= 0"):
        BoxPx(0, 0, -1, 1)
    with pytest.raises(ValueError, match="finite"):
        BoxNorm(0, 0, math.inf, 1)


def test_box_conversions_hand_computed() -> None:
    # 640x480 image, box 64..192 x 48..144 → normalised 0.1, 0.1, 0.2, 0.2
    norm = px_to_norm(BoxPx(64, 48, 128, 96), 640, 480)
    assert norm.as_tuple() == pytest.approx((0.1, 0.1, 0.2, 0.2))
    assert norm_to_px(BoxNorm(0, 0, 1, 1), 640, 480).as_tuple() == (0, 0, 640, 480)
    # MAVLink TRACK_RECTANGLE corners (0.25, 0.5)-(0.75, 1.0)
    assert rect_norm_to_px(0.25, 0.5, 0.75, 1.0, 640, 480).as_tuple() == (160, 240, 320, 240)
    with pytest.raises(ValueError, match="positive"):
        px_to_norm(BoxPx(0, 0, 1, 1), 0, 10)


def test_iou_and_clip() -> None:
    a, b = BoxPx(0, 0, 10, 10), BoxPx(5, 0, 10, 10)
    assert iou(a, b) == pytest.approx(50 / 150)
    assert iou(a, BoxPx(20, 20, 5, 5)) == 0.0
    assert clip_px(BoxPx(-5, -5, 10, 10), 100, 100) == BoxPx(0, 0, 5, 5)
    assert clip_px(BoxPx(200, 0, 10, 10), 100, 100) is None


def test_frame_and_observation_validation() -> None:
    with pytest.raises(ValueError, match="uint8"):
        Frame(0, np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="HxWx3"):
        Frame(0, np.zeros((4, 4, 4), np.uint8))
    f = Frame(5, np.zeros((3, 4), np.uint8), Modality.IR)
    assert (f.width, f.height) == (4, 3)
    with pytest.raises(ValueError, match="needs a frame"):
        Observation(0)


def test_make_events_maps_polarity_without_mutating_input() -> None:
    p = np.array([0, 1, 0, 1], dtype=np.uint8)
    ev = make_events([1, 2, 3, 4], [0, 1, 2, 3], [0, 0, 0, 0], p)
    assert ev.dtype == EVENT_DTYPE
    assert ev["p"].tolist() == [-1, 1, -1, 1]
    assert p.tolist() == [0, 1, 0, 1]
    # bool polarity must not turn every event positive (tonic's trap)
    ev_b = make_events([1, 2], [0, 0], [0, 0], np.array([False, True]))
    assert ev_b["p"].tolist() == [-1, 1]


def test_packet_validation() -> None:
    ev = make_events([5, 3], [0, 0], [0, 0], [1, 1])
    with pytest.raises(ValueError, match="sorted"):
        EventPacket(ev, 4, 4, 0, 10)
    ev = make_events([3, 5], [0, 9], [0, 0], [1, 1])
    with pytest.raises(ValueError, match="outside the 4x4"):
        EventPacket(ev, 4, 4, 0, 10)
    with pytest.raises(ValueError, match="outside window"):
        EventPacket(make_events([10], [0], [0], [1]), 4, 4, 0, 10)  # t1 is exclusive


@st.composite
def packets(draw: st.DrawFn) -> EventPacket:
    n = draw(st.integers(0, 200))
    t = np.sort(np.array(draw(st.lists(st.integers(0, 999), min_size=n, max_size=n)), np.int64))
    x = draw(st.lists(st.integers(0, 31), min_size=n, max_size=n))
    y = draw(st.lists(st.integers(0, 23), min_size=n, max_size=n))
    p = draw(st.lists(st.sampled_from([-1, 1]), min_size=n, max_size=n))
    return EventPacket(make_events(t, x, y, p), 32, 24, 0, 1000)


@settings(max_examples=150, deadline=None)
@given(packets(), st.lists(st.integers(-50, 1050), max_size=8))
def test_split_never_loses_or_duplicates(packet: EventPacket, cuts: list[int]) -> None:
    parts = split_at(packet, sorted(cuts))
    assert sum(len(p) for p in parts) == len(packet)
    joined = concat_packets(parts)
    assert np.array_equal(joined.events, packet.events)
    assert (joined.t0_us, joined.t1_us) == (packet.t0_us, packet.t1_us)
    for part in parts:
        if len(part):
            assert part.events["t"].min() >= part.t0_us
            assert part.events["t"].max() < part.t1_us
    # polarity sum is preserved
    assert sum(int(p.events["p"].sum()) for p in parts) == int(packet.events["p"].sum())


def test_event_on_boundary_goes_to_later_slice() -> None:
    packet = EventPacket(make_events([0, 10, 10, 20], [0] * 4, [0] * 4, [1] * 4), 2, 2, 0, 30)
    a, b = split_at(packet, [10])
    assert a.events["t"].tolist() == [0]
    assert b.events["t"].tolist() == [10, 10, 20]
    with pytest.raises(ValueError, match="increasing"):
        split_at(packet, [20, 10])
    with pytest.raises(ValueError, match="adjacent"):
        concat_packets([a, a])
