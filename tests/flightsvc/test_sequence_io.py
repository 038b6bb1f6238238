from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from flightsvc.errors import SequenceFormatError
from flightsvc.io.sequence import (
    discover_sequences,
    open_sequence,
    read_boxes,
    write_sequence,
)
from perception.events import EventPacket, make_events
from perception.types import Modality
from pinhole import Intrinsics


def _frames(n: int, h: int = 24, w: int = 32, color: bool = True) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    shape = (h, w, 3) if color else (h, w)
    return [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(n)]


def test_canonical_round_trip(tmp_path: Path) -> None:
    frames = _frames(4)
    ts = np.array([0, 33_333, 66_667, 100_000])
    gt = np.array([[1, 2, 3, 4], [2, 3, 4, 5], [np.nan] * 4, [4.5, 5.25, 6, 7]])
    visible = np.array([True, True, False, True])
    ned = np.arange(12, dtype=float).reshape(4, 3)
    out = write_sequence(
        tmp_path / "s", name="s", frames=frames, timestamps_us=ts, modality=Modality.RGB,
        fps=30.0, groundtruth=gt, visible=visible, camera=Intrinsics(30, 30, 16, 12, 32, 24),
        target_ned=ned, info={"program": "linear", "seed": 3},
    )
    seq = open_sequence(out)
    assert (seq.layout, seq.name, len(seq), seq.width, seq.height) == ("canonical", "s", 4, 32, 24)
    assert seq.camera == Intrinsics(30, 30, 16, 12, 32, 24)
    assert seq.info == {"program": "linear", "seed": 3}
    np.testing.assert_array_equal(seq.timestamps_us, ts)
    np.testing.assert_array_equal(seq.groundtruth, gt)  # NaN rows compare equal here
    np.testing.assert_array_equal(seq.visible, visible)
    np.testing.assert_allclose(seq.target_ned, ned)
    for a, b in zip(seq.frames(), frames, strict=True):
        np.testing.assert_array_equal(a.image, b)  # PNG is lossless
    assert not seq.has_events and seq.events() is None


def test_canonical_gray_and_events_per_frame(tmp_path: Path) -> None:
    ts = np.array([1000, 2000, 3000])
    rng = np.random.default_rng(1)
    t = np.sort(rng.integers(0, 3000, 500))
    ev = make_events(t, rng.integers(0, 32, 500), rng.integers(0, 24, 500), rng.integers(0, 2, 500))
    packet = EventPacket(ev, 32, 24, 0, 3000)
    out = write_sequence(
        tmp_path / "g", name="g", frames=_frames(3, color=False), timestamps_us=ts,
        modality=Modality.GRAY, fps=1000.0, events=packet,
    )
    seq = open_sequence(out)
    assert seq.event_sensor == (32, 24)
    obs = list(seq.observations())
    assert [o.frame.image.ndim for o in obs if o.frame is not None] == [2, 2, 2]
    windows = [(o.events.t0_us, o.events.t1_us) for o in obs if o.events is not None]
    assert windows == [(0, 1000), (1000, 2000), (2000, 3000)]
    # every event before the last frame lands in exactly one observation
    assert sum(len(o.events) for o in obs if o.events is not None) == int((t < 3000).sum())


def test_read_boxes_conventions(tmp_path: Path) -> None:
    f = tmp_path / "gt.txt"
    f.write_text("1,2,3,4\n5\t6\t7\t8\n0,0,0,0\nnan,nan,nan,nan\n 9 10 11 12 \n\n")
    boxes = read_boxes(f, one_based=True)
    assert boxes.shape == (5, 4)
    np.testing.assert_array_equal(boxes[0], [0, 1, 3, 4])
    np.testing.assert_array_equal(boxes[1], [4, 5, 7, 8])
    assert np.isnan(boxes[2]).all() and np.isnan(boxes[3]).all()
    np.testing.assert_array_equal(boxes[4], [8, 9, 11, 12])


@pytest.mark.parametrize(
    ("text", "match"),
    [("1,2,3\n", "expected 4 values"), ("1,2,3,4\n1,2,x,4\n", "line 2"), ("1,2,-3,4\n", "invalid")],
)
def test_read_boxes_errors(tmp_path: Path, text: str, match: str) -> None:
    f = tmp_path / "gt.txt"
    f.write_text(text)
    with pytest.raises(SequenceFormatError, match=match) as info:
        read_boxes(f)
    assert info.value.path == f


def test_canonical_errors(tmp_path: Path) -> None:
    out = write_sequence(tmp_path / "s", name="s", frames=_frames(3), timestamps_us=[0, 1, 2],
                         modality=Modality.RGB, fps=30.0, groundtruth=np.zeros((3, 4)) + 1)
    (out / "groundtruth.txt").write_text("1,1,1,1\n")
    with pytest.raises(SequenceFormatError, match="1 ground-truth boxes for 3 frames"):
        open_sequence(out)
    (out / "groundtruth.txt").unlink()
    (out / "timestamps.txt").write_text("0\n5\n5\n")
    with pytest.raises(SequenceFormatError, match="increase strictly"):
        open_sequence(out)
    (out / "meta.json").write_text("{not json")
    with pytest.raises(SequenceFormatError, match=r"meta\.json"):
        open_sequence(out)
    (out / "meta.json").write_text(json.dumps({"format": "other/9"}))
    with pytest.raises(SequenceFormatError, match="not a flightsvc-seq/1"):
        open_sequence(out)
    with pytest.raises(SequenceFormatError, match="no such file"):
        open_sequence(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SequenceFormatError, match="not a recognised"):
        open_sequence(tmp_path / "empty")


def test_uav123_layout(tmp_path: Path) -> None:
    seq_dir = tmp_path / "data_seq" / "UAV123" / "car1"
    seq_dir.mkdir(parents=True)
    for i, img in enumerate(_frames(3)):
        cv2.imwrite(str(seq_dir / f"{i + 1:06d}.jpg"), img)
    anno = tmp_path / "anno" / "UAV123"
    anno.mkdir(parents=True)
    (anno / "car1.txt").write_text("11,21,5,6\nNaN,NaN,NaN,NaN\n13,23,5,6\n")
    seq = open_sequence(seq_dir)
    assert seq.layout == "uav123" and len(seq) == 3 and seq.modality is Modality.RGB
    np.testing.assert_array_equal(seq.groundtruth[0], [10, 20, 5, 6])
    assert seq.visible.tolist() == [True, False, True]


def test_visevent_layout_with_events(tmp_path: Path) -> None:
    from flightsvc.io.events import write_npz

    d = tmp_path / "dvSave-2021_02_04"
    (d / "vis_imgs").mkdir(parents=True)
    for i, img in enumerate(_frames(2)):
        cv2.imwrite(str(d / "vis_imgs" / f"frame{i:04d}.bmp"), img)
    (d / "groundtruth.txt").write_text("1,2,3,4\n2,3,4,5\n")
    (d / "absent_label.txt").write_text("1\n0\n")
    ev = make_events([0, 10], [1, 2], [1, 2], [1, 0])
    write_npz(d / "events.npz", EventPacket(ev, 32, 24, 0, 11))
    seq = open_sequence(d)
    assert seq.layout == "visevent" and seq.visible.tolist() == [True, False]
    packet = seq.events()
    assert packet is not None and len(packet) == 2


@pytest.mark.realdata
def test_otb_crossing_loads(real_data: Path) -> None:
    seq = open_sequence(real_data / "otb_crossing")
    assert (seq.layout, len(seq), seq.width, seq.height) == ("otb", 120, 360, 240)
    np.testing.assert_array_equal(seq.groundtruth[0], [204, 150, 17, 50])  # file: 205,151 (1-based)
    first = next(seq.frames())
    assert first.image.shape == (240, 360, 3) and seq.modality is Modality.RGB


@pytest.mark.realdata
def test_antiuav_videos_load(real_data: Path) -> None:
    seqs = discover_sequences([real_data / "antiuav"])
    assert sorted(s.name for s in seqs) == ["18", "4", "5", "7"]
    seq = next(s for s in seqs if s.name == "4")
    assert (len(seq), seq.width, seq.height, seq.modality) == (501, 640, 512, Modality.IR)
    np.testing.assert_allclose(seq.groundtruth[0], [227.16, 185.16, 13.68, 6.01])
    assert seq.visible.all()
    frames = seq.frames()
    f0 = next(frames)
    assert f0.image.shape == (512, 640) and f0.t_us == 0
    assert next(frames).t_us == 40_000  # 25 fps


def test_video_shorter_than_labels_is_an_error(tmp_path: Path) -> None:
    video = tmp_path / "9.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25, (32, 24))
    for img in _frames(3):
        writer.write(img)
    writer.release()
    (tmp_path / "9.txt").write_text("1 2 3 4\n" * 4)
    with pytest.raises(SequenceFormatError, match="4 ground-truth boxes for 3 frames"):
        open_sequence(video)
