"""Bugs the MAVLink fuzz harnesses found (tests/fuzz, ``flightsvc fuzz mavlink``), pinned through the
public API with an independent pymavlink peer."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from mav_bridge import (
    CameraComponent,
    CameraConfig,
    Codec,
    ControlState,
    GimbalConfig,
    GimbalController,
    GimbalFlavour,
)


def _from(sysid: int, compid: int, msg: mavlink2.MAVLink_message) -> list[object]:
    """``msg`` as peer ``sysid/compid`` sends it, decoded by our codec."""
    frame = bytes(msg.pack(mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)))
    return list(Codec(1, 100).feed(frame))


def _vehicle_heartbeat(sysid: int) -> object:
    (msg,) = _from(sysid, 1, mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
    return msg


def test_camera_does_not_adopt_sysid_0_from_a_heartbeat() -> None:
    """A vehicle-looking HEARTBEAT from sysid 0 (the broadcast address) was adopted as our system
    id; every message we sent afterwards failed to encode (ValueError in the send path)."""
    comp = CameraComponent(CameraConfig())
    assert comp.handle(_vehicle_heartbeat(0), 1_000_000) == []  # type: ignore[arg-type]
    assert comp.system_id is None and comp.source is None and comp.autopilot is None
    assert comp.poll(1_100_000) == []
    comp.handle(_vehicle_heartbeat(7), 1_200_000)  # type: ignore[arg-type]
    assert comp.source == (7, 100)
    codec = Codec(7, 100)
    frames = [codec.encode(m, source=comp.source) for m in comp.poll(1_300_000)]
    assert frames and all(f[5] == 7 for f in frames)  # sysid byte of each MAVLink 2 frame


def test_gimbal_does_not_adopt_sysid_0_from_a_heartbeat() -> None:
    ctrl = GimbalController(GimbalConfig())
    ctrl.start(1_000_000)
    assert ctrl.handle(_vehicle_heartbeat(0), 1_000_000) == []  # type: ignore[arg-type]
    assert ctrl.source is None and ctrl.state is ControlState.WAITING_IDS
    out = ctrl.handle(_vehicle_heartbeat(3), 1_100_000)  # type: ignore[arg-type]
    assert ctrl.source == (3, 100) and ctrl.state is ControlState.REQUESTED
    (configure,) = [mavlink2.MAVLink(None, 0, 0).parse_buffer(Codec(3, 100).encode(m))[0] for m in out]
    assert (configure.command, configure.target_system) == (1001, 3)


def test_legacy_mount_setpoint_is_clamped_to_the_pitch_range() -> None:
    """MOUNT_LEGACY seeds its angle setpoint from the gimbal's reported attitude; a reported pitch
    outside ``legacy_pitch_limits_deg`` (here 90 deg, straight up) went out as it was."""
    cfg = GimbalConfig(flavour=GimbalFlavour.MOUNT_LEGACY, system_id=1, target_system=1)
    ctrl = GimbalController(cfg)
    half = math.sqrt(0.5)
    status = mavlink2.MAVLink_gimbal_device_attitude_status_message(
        1, 100, 1000, 0, [half, 0.0, half, 0.0], 0, 0, 0, 0, math.nan, math.nan, 0)  # pitch +90 deg
    for msg in _from(1, 154, status):
        ctrl.handle(msg, 1_000_000)  # type: ignore[arg-type]
    ctrl.start(1_000_000)
    (mount,) = [mavlink2.MAVLink(None, 0, 0).parse_buffer(Codec(1, 100).encode(m))[0]
                for m in ctrl.poll(1_000_000)]
    assert mount.command == 205
    assert mount.param1 == cfg.legacy_pitch_limits_deg[1]  # 30, not 90
