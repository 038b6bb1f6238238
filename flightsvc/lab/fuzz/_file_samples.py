"""The valid inputs of the file-reader sweep (private to :mod:`flightsvc.lab.fuzz`).

Owns one ``make_*`` function per input format, each writing a small valid input into a directory
and returning its path: DSEC ``events.h5``, npz and RPG text (the project's own writers), AEDAT4
(dv-processing's writer), EVT2 and EVT3 raw (words built here), a tlog of pymavlink frames, a
config TOML, a sequence directory and a recording directory (written with
:class:`~flightsvc.recording.Recorder`). Every input is deterministic and ``32 x 24`` pixels;
the sweep (:mod:`flightsvc.lab.fuzz.files`) mutates them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

_W, _H = 32, 24  # event sensor and frame size of the generated inputs


def _packet() -> Any:
    from perception.events import EventPacket, make_events

    n = 60
    t = 1_000_000 + np.arange(n, dtype=np.int64) * 997
    x = (np.arange(n) * 7) % _W
    y = (np.arange(n) * 5) % _H
    p = np.where(np.arange(n) % 3 == 0, 1, -1)
    return EventPacket.from_events(make_events(t, x, y, p), _W, _H, 1_000_000, int(t[-1]) + 1)


def _frames(n: int = 3) -> list[npt.NDArray[np.uint8]]:
    rng = np.random.default_rng(7)
    return [rng.integers(0, 256, (_H, _W, 3), dtype=np.uint8) for _ in range(n)]


def make_h5(d: Path) -> Path:
    from flightsvc.io.events import write_dsec_h5

    write_dsec_h5(d / "events.h5", _packet())
    return d / "events.h5"


def make_npz(d: Path) -> Path:
    from flightsvc.io.events import write_npz

    write_npz(d / "events.npz", _packet())
    return d / "events.npz"


def make_rpg(d: Path) -> Path:
    from flightsvc.io.events import write_rpg_txt

    write_rpg_txt(d / "events.txt", _packet())
    return d / "events.txt"


def make_aedat4(d: Path) -> Path:
    import dv_processing as dv

    path = d / "events.aedat4"
    writer = dv.io.MonoCameraWriter(str(path), dv.io.MonoCameraWriter.EventOnlyConfig("cam", (_W, _H)))
    ev = _packet().events
    for lo in (0, 30):  # two packets
        store = dv.EventStore()
        for t, x, y, p in ev[lo:lo + 30].tolist():
            store.push_back(int(t), int(x), int(y), bool(p > 0))
        writer.writeEvents(store)
    del writer  # dv-processing closes the file (and writes its data table) on destruction
    return path


def _evt2_body(ev: Any) -> bytes:
    words, high = [], -1
    for t, x, y, p in ev.tolist():
        if t >> 6 != high:
            high = t >> 6
            words.append((0x8 << 28) | (high & 0x0FFFFFFF))
        words.append(((1 if p > 0 else 0) << 28) | ((t & 0x3F) << 22) | (x << 11) | y)
    return np.asarray(words, dtype="<u4").tobytes()


def make_evt2(d: Path) -> Path:
    path = d / "events_evt2.raw"
    path.write_bytes(f"% evt 2.0\n% geometry {_W}x{_H}\n% end\n".encode() + _evt2_body(_packet().events))
    return path


def _evt3_body(ev: Any) -> bytes:
    words, high, y_now = [], -1, -1
    for t, x, y, p in ev.tolist():
        if t >> 12 != high:
            high = t >> 12
            words.append(0x8000 | (high & 0xFFF))
        words.append(0x6000 | (t & 0xFFF))
        if y != y_now:
            y_now = y
            words.append(0x0000 | y)
        words.append(0x2000 | ((1 if p > 0 else 0) << 11) | x)
    return np.asarray(words, dtype="<u2").tobytes()


def make_evt3(d: Path) -> Path:
    path = d / "events_evt3.raw"
    path.write_bytes(f"% format EVT3;height={_H};width={_W}\n% end\n".encode()
                     + _evt3_body(_packet().events))
    return path


def _tlog_frames() -> list[bytes]:
    from pymavlink.dialects.v20 import common as mav

    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3),
            mav.MAVLink_attitude_message(1000, 0.01, -0.02, 1.5, 0, 0, 0),
            mav.MAVLink_command_long_message(1, 100, 2005, 0, 0.4, 0.4, 0.6, 0.6, 0, 0, 0),
            mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)]
    out = []
    for i, m in enumerate(msgs):
        out.append(bytes(m.pack(link, force_mavlink1=i == 3)))
        link.seq = (link.seq + 1) % 256
    return out


def make_tlog(d: Path) -> Path:
    from flightsvc.drivers.tlog import encode_tlog_record

    path = d / "telemetry.tlog"
    path.write_bytes(b"".join(encode_tlog_record(1_000_000 + 20_000 * i, f)
                              for i, f in enumerate(_tlog_frames())))
    return path


_CONFIG = """\
[mavlink]
url = "udpout://127.0.0.1:14550"
compid = 100
allow_sysids = [255]

[source]
driver = "synthetic"

[tracker]
name = "fusion"

[gimbal]
rate_hz = 25.0
kp = 4.0
ki = 1.5
max_rate_deg_s = 50.0

[mqtt]
vehicle = "drone1"

[record]
dir = "recordings"

[log]
json = false
level = "INFO"

[health]
interval_s = 1.0

[metrics]
listen = "127.0.0.1:9108"
"""


def make_config(d: Path) -> Path:
    path = d / "flightsvc.toml"
    path.write_text(_CONFIG, encoding="utf-8")
    return path


def make_sequence(d: Path) -> Path:
    from flightsvc.io.sequence import write_sequence
    from perception.types import Modality
    from pinhole import Intrinsics

    gt = np.array([[4.0, 5.0, 8.0, 6.0], [5.0, 5.0, 8.0, 6.0], [np.nan] * 4])
    return write_sequence(
        d / "seq", name="fuzz", frames=_frames(), timestamps_us=[1_020_000, 1_040_000, 1_060_000],
        modality=Modality.RGB, fps=50.0, groundtruth=gt, visible=np.array([True, True, False]),
        events=_packet(), camera=Intrinsics(30.0, 30.0, 16.0, 12.0, _W, _H),
        target_ned=np.array([[10.0, 2.0, 30.0]] * 3), info={"suite": "fuzz"})


def make_recording(d: Path) -> Path:
    from flightsvc.recording import CommandKind, RecordedCommand, Recorder
    from perception.events import slice_by_time
    from perception.types import BoxPx, Frame, Modality, TrackResult, TrackState
    from pinhole import Intrinsics

    path = d / "rec"
    packet, frames = _packet(), _tlog_frames()
    with Recorder(path, width=_W, height=_H, modality=Modality.RGB, fps=50.0, event_sensor=(_W, _H),
                  camera=Intrinsics(30.0, 30.0, 16.0, 12.0, _W, _H), events_flush_interval_ms=0,
                  info={"tracker": "fusion"}, clock=lambda: 0.0) as rec:
        prev = packet.t0_us
        for k, image in enumerate(_frames()):
            t = 1_020_000 + 20_000 * k
            rec.write_events(slice_by_time(packet, prev, t))
            prev = t
            rec.write_frame(Frame(t, image, Modality.RGB), truth=BoxPx(4.0 + k, 5.0, 8.0, 6.0))
            if k == 0:
                rec.write_command(RecordedCommand(t, CommandKind.RECTANGLE, BoxPx(4.0, 5.0, 8.0, 6.0)))
            rec.write_track(TrackResult(t, BoxPx(4.0 + k, 5.0, 8.0, 6.0), 0.9, TrackState.TRACKING))
            rec.write_geo(t, t - 5_000, (47.1, 8.5, 400.0) if k else None)
            rec.write_mavlink(t - 1_000, frames[k])
    return path
