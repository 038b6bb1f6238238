"""The camera target of :mod:`flightsvc.lab.fuzz.mavlink` (private to :mod:`flightsvc.lab.fuzz`).

Owns :func:`camera_target`: one program of operations (hostile commands, heartbeats, other
messages, raw frames, polls, tracker and geolocation updates) run against a
:class:`~mav_bridge.camera.CameraComponent` built from a fuzzer-chosen configuration, with the
expectations kept alongside (:class:`_CameraRun`): every command accounted for once, ACKs to their
senders, accepted track commands yielding trackable operator requests, every output re-parsing.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Final

from flightsvc.lab.fuzz._frames import ByteReader
from flightsvc.lab.fuzz._mav_checks import (
    ATTITUDE,
    COMMAND_ACK,
    COMMAND_INT,
    COMMAND_LONG,
    HEARTBEAT,
    KEY,
    T0,
    check_accounting,
    check_decoded,
    check_message_out,
    require,
)
from flightsvc.lab.fuzz._mav_hostile import (
    MAX_OPS,
    Signer,
    command_payload,
    fuzz_payload,
    heartbeat_payload,
    hostile_frame,
    raw_frames,
)
from mav_bridge import (
    CameraComponent,
    CameraConfig,
    Codec,
    GeoStatusInput,
    MavMessage,
    SigningConfig,
    StopTrackingRequest,
    TrackingMode,
    TrackPointRequest,
    TrackRectangleRequest,
    TrackState,
    TrackStatusInput,
)
from mav_bridge.camera import OperatorRequest

_TRACK_COMMANDS: Final = frozenset({2004, 2005, 2010})
_CAMERA_COMMANDS: Final = (512, 521, 511, 2004, 2005, 2010, 400, 0, 65535, 1001, 2004, 2005)

_RESOLUTIONS: Final = (640, 1, 3, 4096, 65535, 2)


def _camera_config(r: ByteReader) -> tuple[CameraConfig, bool]:
    mode = r.u8()
    res = r.u8()
    cfg = CameraConfig(
        system_id=1 if mode & 1 else None,
        allowed_system_ids=frozenset({255}) if mode & 2 else None,
        stream_on_track=bool(mode & 4), advertise_geo_status=not mode & 8,
        resolution_h_px=_RESOLUTIONS[res % 6], resolution_v_px=_RESOLUTIONS[(res >> 3) % 6],
        min_target_px=(2.0, 1e-9, 50.0)[(mode >> 5) % 3],
    )
    return cfg, bool(mode & 16)


def _trackable(cfg: CameraConfig, req: OperatorRequest) -> str | None:
    """Why an accepted request cannot start a tracker (``None``: it can)."""
    w_img, h_img = cfg.resolution_h_px, cfg.resolution_v_px
    if isinstance(req, TrackRectangleRequest):
        values = (req.top_left_x, req.top_left_y, req.bottom_right_x, req.bottom_right_y)
        if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in values):
            return f"rectangle {values} not finite inside 0..1"
        w_px, h_px = (values[2] - values[0]) * w_img, (values[3] - values[1]) * h_img
    elif isinstance(req, TrackPointRequest):
        if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in (req.x, req.y)):
            return f"point ({req.x}, {req.y}) not finite inside 0..1"
        if req.radius is not None and not (math.isfinite(req.radius) and 0.0 <= req.radius <= 1.0):
            return f"radius {req.radius} not finite inside 0..1"
        r_px = (cfg.default_point_radius if req.radius is None else req.radius) * w_img
        w_px = min(req.x * w_img + r_px, w_img) - max(req.x * w_img - r_px, 0.0)
        h_px = min(req.y * h_img + r_px, h_img) - max(req.y * h_img - r_px, 0.0)
    else:
        return None
    if not (math.isfinite(w_px) and math.isfinite(h_px)) or min(w_px, h_px) < cfg.min_target_px:
        return f"target {w_px} x {h_px} px, need {cfg.min_target_px}"
    return None


def _accounted(comp: CameraComponent) -> int:
    s = comp.stats
    return (s.ignored_no_sysid + s.ignored_own_echo + s.ignored_other_target + s.ignored_not_allowed
            + s.ignored_broadcast + sum(s.acks.values()))


def _track_input(r: ByteReader, now_us: int) -> TrackStatusInput | None:
    """A tracker state from fuzzer bytes; ``None`` when :class:`TrackStatusInput` refuses it (its
    own validation is the application's contract, not something to fuzz past)."""
    sel = r.u8()
    states = tuple(TrackState)
    box = (r.f32(), r.f32(), r.f32(), r.f32()) if sel & 1 else None
    point = (r.f32(), r.f32()) if sel & 2 else None
    radius = r.f32() if sel & 4 else None
    try:
        return TrackStatusInput(now_us, states[((sel >> 3) & 7) % len(states)], box, point, radius,
                                tuple(TrackingMode)[(sel >> 6) % 3])
    except ValueError:
        return None


def _geo_input(r: ByteReader, now_us: int) -> GeoStatusInput | None:
    try:
        return GeoStatusInput(now_us, r.f32(), r.f32(), r.f32(), h_acc_m=r.f32(),
                              vel_ned_m_s=(r.f32(), r.f32(), r.f32()), dist_m=r.f32(), hdg_rad=r.f32())
    except ValueError:
        return None


class _CameraRun:
    """One camera program: the component, its receive codec and the expectations kept alongside."""

    def __init__(self, cfg: CameraConfig, signed: bool) -> None:
        self.cfg = cfg
        self.comp = CameraComponent(cfg)
        signing = SigningConfig(KEY, initial_timestamp=T0) if signed else None
        self.signing = signing
        self.rx = Codec(1, 100, signing=signing)
        self.tx = Codec(1, 100)
        self.expected_requests = 0

    def check_out(self, msgs: Iterable[MavMessage]) -> None:
        for msg in msgs:
            back = check_message_out(self.tx, msg, self.comp.source)
            if msg.get_msgId() == 275:
                values = [back.point_x, back.point_y, back.radius, back.rec_top_x, back.rec_top_y,
                          back.rec_bottom_x, back.rec_bottom_y]
                require(all(math.isnan(v) or 0.0 <= v <= 1.0 for v in values),
                        f"tracking image status outside 0..1: {values}")

    def handle(self, msg: MavMessage, now_us: int) -> None:
        comp = self.comp
        before, acks0 = _accounted(comp), sum(comp.stats.acks.values())
        dup0, denied0 = comp.stats.duplicates, comp.stats.denied_bad_input
        replies = comp.handle(msg, now_us)
        self.check_out(replies)
        acks = [m for m in replies if m.get_msgId() == COMMAND_ACK]
        require(len(acks) == sum(comp.stats.acks.values()) - acks0,
                f"{len(acks)} ACKs sent, {sum(comp.stats.acks.values()) - acks0} counted")
        if msg.get_msgId() not in (COMMAND_LONG, COMMAND_INT):
            require(not acks and _accounted(comp) == before, f"{msg.get_type()} was answered")
            return
        require(_accounted(comp) - before == 1,
                f"a command accounted for {_accounted(comp) - before} times")
        require(len(acks) <= 1, f"{len(acks)} ACKs for one command")
        if not acks:
            return
        ack = acks[0]
        command = int(getattr(msg, "command"))  # noqa: B009 - untyped pymavlink attribute
        require((int(getattr(ack, "command")), int(getattr(ack, "target_system")),  # noqa: B009
                 int(getattr(ack, "target_component")))  # noqa: B009
                == (command, msg.get_srcSystem(), msg.get_srcComponent()), "ACK not to its sender")
        result = int(getattr(ack, "result"))  # noqa: B009
        fresh = comp.stats.duplicates == dup0
        if fresh:
            require(comp.stats.denied_bad_input - denied0 == int(result == 2),
                    "denied_bad_input does not count DENIED ACKs")
            if result == 0 and command in _TRACK_COMMANDS:
                self.expected_requests += 1

    def drain(self) -> None:
        requests = self.comp.drain_requests()
        require(len(requests) == self.expected_requests,
                f"{len(requests)} operator requests for {self.expected_requests} accepted commands")
        self.expected_requests = 0
        for req in requests:
            why = _trackable(self.cfg, req)
            require(why is None, f"accepted untrackable {req}: {why}")
            require(isinstance(req, TrackRectangleRequest | TrackPointRequest | StopTrackingRequest),
                    f"unknown request {req!r}")


def camera_target(data: bytes) -> None:
    """One camera program (see :mod:`flightsvc.lab.fuzz.mavlink`)."""
    r = ByteReader(data)
    cfg, signed = _camera_config(r)
    run = _CameraRun(cfg, signed)
    signer = Signer()
    ours = (1, cfg.component_id)
    now = 1_000_000
    fed, decoded = 0, []
    for _ in range(MAX_OPS):
        if not r.remaining:
            break
        op = r.u8()
        now += r.u16() * (1 if op & 0x80 else 1000)
        kind = op & 7
        frames = b""
        if kind in (0, 1):
            frames = hostile_frame(r, (COMMAND_LONG, COMMAND_INT)[kind],
                                   command_payload(r, (COMMAND_LONG, COMMAND_INT)[kind],
                                                   _CAMERA_COMMANDS, ours), signer)
        elif kind == 2:
            frames = hostile_frame(r, HEARTBEAT, heartbeat_payload(r), signer)
        elif kind == 3:
            other = (ATTITUDE, COMMAND_ACK, 275, 259, 285)[r.u8() % 5]
            frames = hostile_frame(r, other, fuzz_payload(r, other), signer)
        elif kind == 4:
            frames = raw_frames(r, KEY if signed else None)
        elif kind == 5:
            run.check_out(run.comp.poll(now))
        elif kind == 6:
            status = _track_input(r, now)
            if status is not None:
                run.comp.update_track(status)
        else:
            run.comp.update_geo(_geo_input(r, now) if op & 0x40 else None)
        fed += len(frames)
        for msg in run.rx.feed(frames, datagram=True):
            decoded.append(msg)
            if run.signing is not None:
                check_decoded(msg, run.signing)
            run.handle(msg, now)
        run.drain()
    run.check_out(run.comp.poll(now + 10_000_000))
    check_accounting(run.rx, fed, decoded, datagram=True)
