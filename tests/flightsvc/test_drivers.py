"""Driver plugins: registry and entry points, queues, synthetic, replay, tlog, opencv, dv."""

from __future__ import annotations

import asyncio
import itertools
import struct
import sys
import threading
import time
import tomllib
from importlib import metadata
from pathlib import Path

import cv2
import numpy as np
import pytest

from flightsvc.drivers import (
    BUILTIN_DRIVERS,
    ENTRY_POINT_GROUP,
    BoundedEvents,
    DriverError,
    DriverNotFoundError,
    DriverOptionError,
    DriverUnavailableError,
    EndOfStream,
    EventSource,
    FrameSource,
    LatestFrame,
    SourceStalledError,
    driver_names,
    encode_tlog_record,
    get_driver,
    load_driver,
    observations,
    read_tlog,
)
from flightsvc.drivers import registry as registry_mod
from flightsvc.drivers.dv import events_from_dv
from flightsvc.drivers.opencv import InputKind, parse_capture_input
from flightsvc.drivers.replay import ReplaySource
from flightsvc.errors import FileFormatError
from flightsvc.io.sequence import open_sequence, write_sequence
from flightsvc.lab.synthetic_driver import SyntheticSource
from perception.events import EVENT_DTYPE, EventPacket, make_events
from perception.types import Frame, Modality
from sim import GimbalAttitude, SceneSpec, render_sequence

REPO = Path(__file__).resolve().parents[2]
FAKE_PKG = Path(__file__).parent / "fake_driver_pkg"


def run(coro):  # type: ignore[no-untyped-def]
    return asyncio.run(asyncio.wait_for(coro, timeout=20))


# ------------------------------------------------------------------------------ registry


def test_builtins_are_registered_in_pyproject() -> None:
    table = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"]
    assert table[ENTRY_POINT_GROUP] == BUILTIN_DRIVERS
    assert set(BUILTIN_DRIVERS) <= set(driver_names())
    for name in BUILTIN_DRIVERS:
        assert get_driver(name).name == name


def test_unknown_driver_fails_fast_listing_known() -> None:
    with pytest.raises(DriverNotFoundError, match=r"installed drivers: .*opencv.*synthetic") as ei:
        load_driver("nosuch")
    assert ei.value.driver == "nosuch"
    assert "replay" in ei.value.known


def test_unknown_and_missing_options_are_rejected() -> None:
    with pytest.raises(DriverOptionError, match=r"'colour'.*not an option.*realtime"):
        load_driver("synthetic", colour="red")
    with pytest.raises(DriverOptionError, match=r"'path'.*required"):
        load_driver("replay")
    with pytest.raises(DriverOptionError, match="modality"):
        load_driver("opencv", input="x.avi", modality="uv")


def _fake_entry_points(*extra: metadata.EntryPoint):  # type: ignore[no-untyped-def]
    real = metadata.entry_points

    def entry_points(**params):  # type: ignore[no-untyped-def]
        if params.get("group") == ENTRY_POINT_GROUP:
            return metadata.EntryPoints([*real(group=ENTRY_POINT_GROUP), *extra])
        return real(**params)

    return entry_points


def test_third_party_entry_point_by_monkeypatch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(FAKE_PKG))
    monkeypatch.delitem(sys.modules, "fake_flightsvc_driver", raising=False)
    ep = metadata.EntryPoint("fakecam", "fake_flightsvc_driver:DRIVER", ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry_mod.metadata, "entry_points", _fake_entry_points(ep))
    assert "fakecam" in driver_names()
    src = load_driver("fakecam", count=2, value=9)
    assert isinstance(src, FrameSource)

    async def main() -> list[Frame]:
        async with src:
            return [f async for f in src.frames()]

    frames = run(main())
    assert [f.t_us for f in frames] == [0, 1000]
    assert int(frames[1].image[0, 0]) == 9


def test_broken_entry_points_name_the_culprit(monkeypatch: pytest.MonkeyPatch) -> None:
    eps = (metadata.EntryPoint("broken", "no_such_module_xyz:DRIVER", ENTRY_POINT_GROUP),
           metadata.EntryPoint("notadriver", "flightsvc.drivers:load_driver", ENTRY_POINT_GROUP),
           metadata.EntryPoint("synthetic", "somewhere.else:DRIVER", ENTRY_POINT_GROUP))
    monkeypatch.setattr(registry_mod.metadata, "entry_points", _fake_entry_points(*eps))
    with pytest.raises(DriverError, match="does not load: ModuleNotFoundError"):
        get_driver("broken")
    with pytest.raises(DriverError, match=r"names a function, not a flightsvc.drivers.Driver"):
        get_driver("notadriver")
    with pytest.raises(DriverError, match="registered more than once"):
        get_driver("synthetic")


def test_third_party_dist_info_on_sys_path(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """A real installed distribution (dist-info with entry_points.txt), found by importlib."""
    dist = tmp_path / "fake_flightsvc_driver-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-flightsvc-driver\n"
                                   "Version: 1.0\n")
    (dist / "entry_points.txt").write_text(
        f"[{ENTRY_POINT_GROUP}]\nfakecam = fake_flightsvc_driver:DRIVER\n")
    monkeypatch.syspath_prepend(str(FAKE_PKG))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "fake_flightsvc_driver", raising=False)
    assert "fakecam" in driver_names()
    assert get_driver("fakecam").summary == "test double"
    assert load_driver("fakecam", count=1).name == "fakecam"


# ------------------------------------------------------------------------------ queues


def test_latest_frame_wins_and_counts_drops() -> None:
    async def main() -> None:
        slot: LatestFrame[int] = LatestFrame()
        slot.put_nowait(1)
        slot.put_nowait(2)
        assert await slot.get(timeout_s=1) == 2
        assert (slot.received, slot.dropped) == (3 - 1, 1)
        with pytest.raises(SourceStalledError, match=r"nothing received for 0.05 s"):
            await slot.get(timeout_s=0.05)
        # a producer thread with back-pressure: nothing lost, order kept
        stop = threading.Event()

        def produce() -> None:
            for i in range(20):
                assert slot.put_threadsafe(i, wait=True, stop=stop)
            slot.close_threadsafe()

        t = threading.Thread(target=produce)
        t.start()
        got = [await slot.get(timeout_s=2) for _ in range(20)]
        with pytest.raises(EndOfStream):
            await slot.get(timeout_s=2)
        t.join(2)
        assert got == list(range(20))
        assert slot.dropped == 1

    run(main())


def test_bounded_events_drop_oldest() -> None:
    async def main() -> None:
        q = BoundedEvents(capacity_events=10)
        for i in range(4):
            ev = make_events(np.arange(4) + 10 * i, np.zeros(4), np.zeros(4), np.ones(4))
            q.put_nowait(EventPacket(ev, 4, 4, 10 * i, 10 * i + 10))
        kept = q.drain()
        assert [p.t0_us for p in kept] == [20, 30]
        assert (q.received, q.dropped, q.dropped_units) == (4, 2, 8)

    run(main())


# ------------------------------------------------------------------------------ synthetic


def _small(**kw: object) -> SyntheticSource:
    options: dict[str, object] = {"width": 64, "height": 48, "fps": 20.0, "duration_s": 0.3, **kw}
    return SyntheticSource(**options)  # type: ignore[arg-type]


def test_synthetic_frames_and_events_in_time_order() -> None:
    src = _small(events=True, realtime=False)
    assert isinstance(src, FrameSource) and isinstance(src, EventSource)

    async def main() -> list:  # type: ignore[type-arg]
        async with src:
            return [obs async for obs in observations(src, src)]

    obs = run(main())
    times = [o.t_us for o in obs]
    assert times == [int(t) for t in src.spec.frame_times_us()]
    assert len(obs) == 6
    total = 0
    for prev, o in itertools.pairwise(obs):
        assert o.events is not None
        assert (o.events.t0_us, o.events.t1_us) == (prev.t_us, o.t_us)
        if len(o.events):
            assert int(o.events.events["t"].min()) >= prev.t_us
            assert int(o.events.events["t"].max()) < o.t_us
        total += len(o.events)
    assert total > 0
    assert src.stats.frames_dropped == 0 and src.stats.event_packets_received == 5


def test_synthetic_clock_origin_arrival_times_cpu_account_and_substeps() -> None:
    from flightsvc.drivers import ArrivalTimedSource, CpuAccountedSource
    from flightsvc.lab.synthetic_driver import default_esim_substeps

    assert [default_esim_substeps(f) for f in (5.0, 20.0, 30.0, 60.0, 240.0)] == [16, 6, 4, 2, 2]
    with pytest.raises(ValueError, match="esim_substeps"):
        _small(esim_substeps=0)
    # scene time 0 is due 0.3 s from now: the first frame waits for it
    start = time.monotonic() + 0.3
    # 2 s of scene: a slow first scene build on a loaded machine still finds frames due after it
    src = _small(events=True, realtime=True, start_monotonic_s=start, esim_substeps=2, duration_s=2.0)
    assert isinstance(src, ArrivalTimedSource) and isinstance(src, CpuAccountedSource)
    assert src.frame_arrival_ns is None

    async def main() -> tuple[int, int, int, int]:
        async with src:
            frames = src.frames()
            first = await anext(frames)
            arrived = src.frame_arrival_ns
            taken_ns = time.monotonic_ns()
            await anext(frames)  # the events between frames 0 and 1 were simulated for this one
            await frames.aclose()
        assert arrived is not None
        return first.t_us, arrived, taken_ns, round(start * 1e9)

    t_us, arrived, taken_ns, start_ns = run(main())
    # frame 0, or (a slow first scene build) the frame due when rendering began; never early
    assert start_ns + t_us * 1000 <= arrived <= taken_ns
    cpu = src.cpu_seconds()
    assert set(cpu) == {"frames", "events"} and cpu["frames"] > 0 and cpu["events"] > 0
    assert src.stats.frames_dropped == 0
    # started 0.2 s late: the first frame is the one due now; the ones before are not drops
    late = _small(realtime=True, endless=True, start_monotonic_s=time.monotonic() - 0.2)

    async def first_late() -> int:
        async with late:
            frames = late.frames()
            t = (await anext(frames)).t_us
            await frames.aclose()
            return t

    first_late_t = run(first_late())
    assert first_late_t >= 200_000, first_late_t
    assert late.stats.frames_dropped == 0


def test_synthetic_realtime_pacing_and_injected_gimbal() -> None:
    seen: list[int] = []
    def gimbal(t_us: int) -> GimbalAttitude:
        seen.append(t_us)
        return GimbalAttitude(-0.9, 0.3 if t_us >= 100_000 else 0.0)

    src = _small(realtime=True, gimbal=gimbal)
    free = _small(realtime=False)

    async def frames(s: SyntheticSource) -> tuple[list[Frame], float]:
        t0 = time.monotonic()
        async with s:
            out = [f async for f in s.frames()]
        return out, time.monotonic() - t0

    paced, elapsed = run(frames(src))
    unpaced, _ = run(frames(free))
    assert elapsed >= 0.25 - 0.02  # 6 frames at 20 fps span 0.25 s
    assert seen == [f.t_us for f in paced]
    assert src.shot(paced[3].t_us) is not None
    assert src.shot(paced[3].t_us).gimbal.yaw_rad == 0.3  # type: ignore[union-attr]
    assert not np.array_equal(paced[3].image, unpaced[3].image)


def test_synthetic_cancellation_propagates() -> None:
    async def main() -> None:
        async with _small(realtime=True, duration_s=30.0) as src:
            task = asyncio.create_task(anext(src.frames()))
            await task
            task2 = asyncio.create_task(anext(src.frames()))
            await asyncio.sleep(0)
            task2.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task2

    run(main())


# ------------------------------------------------------------------------------ replay


@pytest.fixture(scope="module")
def canonical_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sim = render_sequence(SceneSpec(name="rp", seed=3, width_px=48, height_px=32, n_frames=5,
                                    fps=20.0))
    out = tmp_path_factory.mktemp("seq") / "rp"
    write_sequence(out, name="rp", frames=sim.frames, timestamps_us=sim.timestamps_us,
                   modality=sim.modality, fps=sim.fps, groundtruth=sim.boxes, events=sim.events)
    return out


def test_replay_canonical_matches_sequence_observations(canonical_dir: Path) -> None:
    seq = open_sequence(canonical_dir)
    expected = list(seq.observations())
    src = load_driver("replay", path=canonical_dir)
    assert isinstance(src, ReplaySource)

    async def main() -> list:  # type: ignore[type-arg]
        async with src:
            return [o async for o in observations(src, src)]

    got = run(main())
    assert [o.t_us for o in got] == [o.t_us for o in expected]
    for a, b in zip(got, expected, strict=True):
        assert a.frame is not None and b.frame is not None
        assert np.array_equal(a.frame.image, b.frame.image)
        assert a.events is not None and b.events is not None
        assert (a.events.t0_us, a.events.t1_us) == (b.events.t0_us, b.events.t1_us)
        assert np.array_equal(a.events.events, b.events.events)


def test_replay_realtime_paces(canonical_dir: Path) -> None:
    async def main() -> float:
        t0 = time.monotonic()
        async with load_driver("replay", path=canonical_dir, realtime=True, speed=2.0) as src:
            assert isinstance(src, ReplaySource)
            n = len([f async for f in src.frames()])
        assert n == 5
        return time.monotonic() - t0

    assert run(main()) >= 0.2 / 2.0 - 0.02


def test_replay_start_time_and_cpu_account(canonical_dir: Path) -> None:
    start = time.monotonic() + 0.3

    async def main() -> tuple[float, dict[str, float]]:
        async with load_driver("replay", path=canonical_dir, realtime=True,
                               start_monotonic_s=start) as src:
            assert isinstance(src, ReplaySource)
            first = None
            async for _ in src.frames():
                first = first if first is not None else time.monotonic()
            assert first is not None
            return first, dict(src.cpu_seconds())

    first, cpu = run(main())
    assert first >= start - 0.01
    assert set(cpu) == {"frames", "events"} and cpu["frames"] > 0 and cpu["events"] > 0


def test_replay_missing_dir_is_clear(tmp_path: Path) -> None:
    with pytest.raises(DriverUnavailableError, match="no such file"):
        load_driver("replay", path=tmp_path / "nope")


@pytest.mark.realdata
def test_replay_real_otb(real_data: Path) -> None:
    async def main() -> list[Frame]:
        async with load_driver("replay", path=real_data / "otb_crossing") as src:
            assert isinstance(src, ReplaySource)
            out = []
            async for f in src.frames():
                out.append(f)
                if len(out) == 3:
                    break
            return out

    frames = run(main())
    assert [f.t_us for f in frames] == sorted({f.t_us for f in frames})
    assert frames[0].width > 0


# ------------------------------------------------------------------------------ tlog


def _mav_frames() -> list[bytes]:
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = common.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav)
    att = common.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)
    signed = bytes([0xFD, 2, 0x01, 0, 5, 1, 1, 0, 0, 0]) + b"\x01\x02" + b"cc" + bytes(13)
    v1 = bytes([0xFE, 3, 0, 1, 1, 0]) + b"abc" + b"cc"
    return [hb, att, signed, v1]


def test_tlog_round_trip_and_truncation(tmp_path: Path) -> None:
    frames = _mav_frames()
    blob = b"".join(encode_tlog_record(1_000 + i, f) for i, f in enumerate(frames))
    path = tmp_path / "telemetry.tlog"
    path.write_bytes(blob)
    recs = list(read_tlog(path))
    assert [r.t_us for r in recs] == [1000, 1001, 1002, 1003]
    assert [r.data for r in recs] == frames
    assert struct.unpack(">Q", blob[:8])[0] == 1000

    path.write_bytes(blob[:-3])
    last = len(blob) - (8 + len(frames[-1]))
    with pytest.raises(FileFormatError, match=rf"at byte {last}: truncated tlog record") as ei:
        list(read_tlog(path))
    assert ei.value.offset == last
    assert len(list(read_tlog(path, strict=False))) == 3
    path.write_bytes(blob[:5])
    with pytest.raises(FileFormatError, match="at byte 0: truncated"):
        list(read_tlog(path))
    path.write_bytes(struct.pack(">Q", 5) + b"\x00garbage")
    with pytest.raises(FileFormatError, match="at byte 8: not a MAVLink frame"):
        list(read_tlog(path))
    with pytest.raises(ValueError, match="exactly one MAVLink frame"):
        encode_tlog_record(1, frames[0] + frames[1])


def test_replay_telemetry_stream(canonical_dir: Path, tmp_path: Path) -> None:
    import shutil

    d = tmp_path / "withtlog"
    shutil.copytree(canonical_dir, d)
    frames = _mav_frames()
    (d / "telemetry.tlog").write_bytes(
        b"".join(encode_tlog_record(50_000 * i, f) for i, f in enumerate(frames)))

    async def main() -> list:  # type: ignore[type-arg]
        async with load_driver("replay", path=d) as src:
            assert isinstance(src, ReplaySource)
            return [r async for r in src.telemetry()]

    recs = run(main())
    assert [(r.t_us, r.data) for r in recs] == [(50_000 * i, f) for i, f in enumerate(frames)]


# ------------------------------------------------------------------------------ opencv


def test_parse_capture_input() -> None:
    assert parse_capture_input(0).kind is InputKind.DEVICE
    assert parse_capture_input("2").target == 2
    assert parse_capture_input("rtsp://cam/stream").kind is InputKind.URL
    assert parse_capture_input("http://x/mjpg").kind is InputKind.URL
    assert parse_capture_input("videotestsrc ! appsink").kind is InputKind.GSTREAMER
    assert parse_capture_input("/tmp/a.mp4").kind is InputKind.FILE
    with pytest.raises(ValueError, match="empty"):
        parse_capture_input(" ")


def test_opencv_reads_a_written_video(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48))
    assert writer.isOpened()
    for i in range(8):
        writer.write(np.full((48, 64, 3), 20 * i, np.uint8))
    writer.release()

    async def main() -> list[Frame]:
        async with load_driver("opencv", input=str(path), modality="gray") as src:
            assert isinstance(src, FrameSource)
            return [f async for f in src.frames()]

    frames = run(main())
    assert len(frames) == 8
    assert all(f.image.shape == (48, 64) and f.modality is Modality.GRAY for f in frames)
    ts = [f.t_us for f in frames]
    assert ts[0] == 0 and all(b > a for a, b in itertools.pairwise(ts))
    assert abs(ts[1] - 40_000) <= 1_000
    assert abs(int(frames[5].image.mean()) - 100) <= 3


def test_opencv_missing_inputs_are_clear(tmp_path: Path) -> None:
    async def enter(**options: object) -> None:
        async with load_driver("opencv", **options):
            pass

    with pytest.raises(DriverUnavailableError, match="no such video file"):
        run(enter(input=str(tmp_path / "none.mp4")))
    with pytest.raises(DriverUnavailableError, match=r"cannot open camera device 63 \(/dev/video63\)"):
        run(enter(input=63))


# ------------------------------------------------------------------------------ dv


def test_dv_without_library_is_clear(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "dv_processing", None)

    async def main() -> None:
        async with load_driver("dv"):
            pass

    with pytest.raises(DriverUnavailableError, match=r"dv-processing is not installed.*flightsvc\[dv\]"):
        run(main())


def test_dv_live_camera_or_clean_skip() -> None:
    async def main() -> EventPacket:
        async with load_driver("dv", frames=False) as src:
            assert isinstance(src, EventSource)
            return await anext(src.events())

    try:
        packet = run(main())
    except DriverUnavailableError as exc:
        pytest.skip(f"no iniVation camera/library: {exc}")
    assert packet.events.dtype == EVENT_DTYPE


def test_dv_event_conversion() -> None:
    dt = np.dtype([("timestamp", "<i8"), ("x", "<i2"), ("y", "<i2"), ("polarity", "i1")])
    raw = np.array([(10, 1, 2, 1), (12, 3, 0, 0)], dtype=dt)
    packet = events_from_dv(raw, 4, 4)
    assert packet.events["t"].tolist() == [10, 12]
    assert packet.events["p"].tolist() == [1, -1]
    assert (packet.t0_us, packet.t1_us) == (10, 13)
