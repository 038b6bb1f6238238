"""The sans-IO mock autopilot: vehicle, gimbal manager + device and GCS roles behind ``handle``/``poll``.

No sockets, no clock: every entry point takes ``now_us`` (the caller's monotonic clock, µs) and
returns :class:`Outgoing` messages, each with the (sysid, compid) it must be sent as. Every message
in and out is recorded in :attr:`MockAutopilot.recorder`.

Autopilot rules common to both flavours (reference/MAVLINK.md §1.6, §2, §3):

* Commands (COMMAND_LONG; COMMAND_INT with x/y/z as p5/p6/p7) addressed to the autopilot
  (target_system 0 or ours, target_component 0 or ours) get exactly one COMMAND_ACK, addressed to
  the sender; unknown ones UNSUPPORTED (so a TRACK_* sent to the FC is UNSUPPORTED, as ArduPilot does
  for MAVLink cameras). Commands for other components are not answered.
* SET_MESSAGE_INTERVAL for the streams we produce: p2 -1 off, 0 the configured default, > 0 that
  interval in µs; other message ids FAILED. REQUEST_MESSAGE → ACK ACCEPTED, then the message.
* TIMESYNC with tc1 = 0 is answered (tc1 = our time in ns, ts1 echoed).
* A MAVLink gimbal device (PX4 preset, compid 154) heartbeats as MAV_TYPE_GIMBAL and sends
  GIMBAL_DEVICE_ATTITUDE_STATUS itself; it answers REQUEST_MESSAGE(283) / SET_MESSAGE_INTERVAL(285)
  addressed to it. An integrated device (ArduPilot preset) is the autopilot component itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from sim.camera import GimbalAttitude, VehiclePose
from sim.mock_autopilot._config import MockAutopilotConfig
from sim.mock_autopilot._gcs import GcsRole
from sim.mock_autopilot._gimbal import GimbalManager
from sim.mock_autopilot._mav import MavMsg, MavResult, Outgoing, mav
from sim.mock_autopilot._recorder import Direction, Recorder
from sim.mock_autopilot._streams import Stream, autopilot_version, gimbal_heartbeat, vehicle_heartbeat
from sim.mock_autopilot._vehicle import VehicleSim, VehicleState

__all__ = ["MockAutopilot", "MockStats"]

# message ids
_SYSTEM_TIME, _ATTITUDE, _GLOBAL_POSITION_INT = 2, 30, 33
_AUTOPILOT_VERSION, _HOME_POSITION = 148, 242
_GM_INFORMATION, _GM_STATUS, _GD_INFORMATION, _GD_ATTITUDE_STATUS = 280, 281, 283, 285


@dataclass(slots=True)
class MockStats:
    rx: int = 0
    tx: int = 0
    own_echo: int = 0                   # messages carrying one of our own source ids (ignored)
    commands: int = 0                   # commands answered
    not_for_us: int = 0                 # commands addressed elsewhere (not answered)
    bad_frames: int = 0                 # filled by the I/O runner
    acks: dict[int, int] = field(default_factory=dict)   # MAV_RESULT → count of ACKs we sent


class MockAutopilot:
    """One simulated system (autopilot + optional gimbal) and optionally a GCS, sans-IO."""

    def __init__(self, config: MockAutopilotConfig, *, recorder: Recorder | None = None) -> None:
        self.config = config
        self.flavour = config.flavour
        self.recorder = recorder if recorder is not None else Recorder()
        self.stats = MockStats()
        self.autopilot_ids = (config.system_id, config.component_id)
        self.vehicle = VehicleSim(config.vehicle, config.flavour) if config.vehicle is not None else None
        self.gimbal = (GimbalManager(config.gimbal, config.flavour, self.autopilot_ids)
                       if config.gimbal is not None else None)
        dev = config.gimbal.device_component_id if config.gimbal is not None else None
        self.device_ids = (config.system_id, dev) if dev is not None else None
        self.gcs = GcsRole(config.gcs) if config.gcs is not None else None
        self.peers: dict[tuple[int, int], MavMsg] = {}    # last HEARTBEAT per (sysid, compid)
        self._boot_us: int | None = None
        self._now_us = 0
        self._streams: dict[int, Stream] = {}
        self._device_streams: dict[int, Stream] = {}
        self._build_streams()
        self._pending: list[Outgoing] = []

    # --------------------------------------------------------------------------- state for the scene
    @property
    def now_us(self) -> int:
        """The latest time the core was driven to."""
        return self._now_us

    def time_boot_us(self, now_us: int | None = None) -> int:
        t = self._now_us if now_us is None else now_us
        return 0 if self._boot_us is None else max(0, t - self._boot_us)

    def vehicle_state(self, now_us: int | None = None) -> VehicleState:
        if self.vehicle is None:
            raise RuntimeError("the vehicle role is off in this MockAutopilotConfig")
        return self.vehicle.state(self.time_boot_us(now_us))

    def vehicle_pose(self, now_us: int | None = None) -> VehiclePose:
        """The vehicle's ground truth as the scene renderer wants it (local NED about home)."""
        return self.vehicle_state(now_us).pose()

    def vehicle_lat_lon(self, now_us: int | None = None) -> tuple[float, float]:
        s = self.vehicle_state(now_us)
        return (s.lat_deg, s.lon_deg)

    def gimbal_attitude(self, now_us: int | None = None, *, earth_frame: bool = False) -> GimbalAttitude:
        """The simulated gimbal's attitude (advanced to ``now_us`` when given) as a
        :class:`sim.camera.GimbalAttitude`; yaw relative to the vehicle heading unless ``earth_frame``."""
        if self.gimbal is None:
            raise RuntimeError("the gimbal role is off in this MockAutopilotConfig")
        if now_us is not None:
            self._start(now_us)
            self._advance(now_us)
        att = self.gimbal.device.attitude()
        if not earth_frame:
            return att
        yaw = att.yaw_rad + self._vehicle_yaw(self._now_us)[0]
        return GimbalAttitude(att.pitch_rad, math.atan2(math.sin(yaw), math.cos(yaw)), att.roll_rad, True)

    # --------------------------------------------------------------------------- sans-IO entry points
    def handle(self, msg: MavMsg, now_us: int) -> list[Outgoing]:
        """React to one received message; returns what to send (already recorded)."""
        self._start(now_us)
        self._advance(now_us)
        self.recorder.record(now_us, Direction.RX, msg)
        self.stats.rx += 1
        src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        out: list[Outgoing] = []
        if self._is_own(src):
            self.stats.own_echo += 1
            return out
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.peers[src] = msg
        if self.config.has_autopilot:
            out.extend(self._autopilot_handle(kind, msg, src, now_us))
        if self.gcs is not None:
            out.extend(self.gcs.handle(msg, now_us))
        out.extend(self._flush_control_change())
        return self._emit(out, now_us)

    def poll(self, now_us: int) -> list[Outgoing]:
        """Time-driven output due at ``now_us``: heartbeats, streams, GCS retries."""
        self._start(now_us)
        self._advance(now_us)
        out: list[Outgoing] = list(self._pending)
        self._pending.clear()
        for streams in (self._streams, self._device_streams):
            for stream in streams.values():
                msg = stream.due(now_us, self.time_boot_us(now_us))
                if msg is not None:
                    out.append(Outgoing(msg, stream.source))
        if self.gcs is not None:
            out.extend(self.gcs.poll(now_us))
        return self._emit(out, now_us)

    # --------------------------------------------------------------------------- internals: time
    def _start(self, now_us: int) -> None:
        if self._boot_us is None:
            self._boot_us = now_us
            self._now_us = now_us
            if self.gimbal is not None:
                self._pending.append(Outgoing(self.gimbal.manager_information(0), self.autopilot_ids))
        self._now_us = max(self._now_us, now_us)

    def _vehicle_yaw(self, now_us: int) -> tuple[float, float]:
        if self.vehicle is None:
            return (0.0, 0.0)
        s = self.vehicle.state(self.time_boot_us(now_us))
        return (s.yaw_rad, s.yaw_rate_rad_s)

    def _advance(self, now_us: int) -> None:
        if self.gimbal is None:
            return
        dev = self.gimbal.device
        start = dev.t_us if dev.t_us is not None else now_us
        yaw, rate = self._vehicle_yaw(start)
        dev.step_to(now_us, yaw, rate)

    def _emit(self, out: list[Outgoing], now_us: int) -> list[Outgoing]:
        for o in out:
            self.recorder.record(now_us, Direction.TX, o.msg, source=o.source)
            if o.msg.get_type() == "COMMAND_ACK":
                result = int(o.msg.result)
                self.stats.acks[result] = self.stats.acks.get(result, 0) + 1
        self.stats.tx += len(out)
        return out

    def _is_own(self, src: tuple[int, int]) -> bool:
        if self.config.has_autopilot and src in (self.autopilot_ids, self.device_ids):
            return True
        return self.gcs is not None and src == self.gcs.ids

    # --------------------------------------------------------------------------- internals: streams
    def _build_streams(self) -> None:
        cfg, ap = self.config, self.autopilot_ids
        if not cfg.has_autopilot:
            return

        def add(table: dict[int, Stream], msg_id: int, source: tuple[int, int], interval: int | None,
                build: Callable[[int], MavMsg | None]) -> None:
            table[msg_id] = Stream(msg_id, source, interval, build, interval)

        add(self._streams, 0, ap, cfg.heartbeat_interval_us, self._heartbeat)
        v = cfg.vehicle
        if v is not None and self.vehicle is not None:
            sim = self.vehicle
            add(self._streams, _ATTITUDE, ap, v.attitude_interval_us, lambda t: sim.attitude(sim.state(t)))
            add(self._streams, _GLOBAL_POSITION_INT, ap, v.global_position_interval_us,
                lambda t: sim.global_position_int(sim.state(t)))
            add(self._streams, _HOME_POSITION, ap, v.home_position_interval_us, sim.home_position)
            add(self._streams, _SYSTEM_TIME, ap, v.system_time_interval_us, sim.system_time)
            add(self._streams, 111, ap, v.timesync_interval_us, self._timesync_request)
        g = cfg.gimbal
        if g is not None and self.gimbal is not None:
            gm = self.gimbal
            add(self._streams, _GM_STATUS, ap, g.manager_status_interval_us,
                lambda t: gm.manager_status(t // 1000))
            add(self._streams, _GM_INFORMATION, ap, None, lambda t: gm.manager_information(t // 1000))
            if self.device_ids is None:
                add(self._streams, _GD_ATTITUDE_STATUS, ap, g.attitude_status_interval_us,
                    self._device_status)
            else:
                dev = self.device_ids
                add(self._device_streams, 0, dev, cfg.heartbeat_interval_us, gimbal_heartbeat)
                add(self._device_streams, _GD_ATTITUDE_STATUS, dev, g.attitude_status_interval_us,
                    self._device_status)

    def _heartbeat(self, _t_us: int) -> MavMsg:
        return self.vehicle.heartbeat() if self.vehicle is not None else vehicle_heartbeat(self.flavour)

    def _timesync_request(self, _t_us: int) -> MavMsg:
        return mav.MAVLink_timesync_message(0, self._now_us * 1000)

    def _device_status(self, t_us: int) -> MavMsg | None:
        if self.gimbal is None:
            return None
        yaw, rate = self._vehicle_yaw(self._now_us)
        return self.gimbal.device_attitude_status(t_us // 1000, yaw, rate)

    def _flush_control_change(self) -> list[Outgoing]:
        if self.gimbal is None or not self.gimbal.control_changed:
            return []
        self.gimbal.control_changed = False
        return [Outgoing(self.gimbal.manager_status(self.time_boot_us() // 1000), self.autopilot_ids)]

    # --------------------------------------------------------------------------- internals: autopilot
    def _autopilot_handle(self, kind: str, msg: MavMsg, src: tuple[int, int], now_us: int) -> list[Outgoing]:
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            return self._on_command(kind, msg, src, now_us)
        if kind == "TIMESYNC":
            if int(msg.tc1) == 0:
                reply = mav.MAVLink_timesync_message(now_us * 1000, int(msg.ts1))
                return [Outgoing(reply, self.autopilot_ids)]
            return []
        gm = self.gimbal
        if gm is None or kind not in ("GIMBAL_MANAGER_SET_PITCHYAW", "GIMBAL_MANAGER_SET_ATTITUDE"):
            return []
        if not self._addressed(int(msg.target_system), int(msg.target_component), self.autopilot_ids[1]):
            gm.stats.ignored["not_addressed_to_manager"] += 1
            return []
        if kind == "GIMBAL_MANAGER_SET_PITCHYAW":
            gm.on_set_pitchyaw(msg, src, now_us)
        else:
            gm.on_set_attitude(msg, src, now_us)
        return []

    def _addressed(self, target_system: int, target_component: int, compid: int) -> bool:
        return target_system in (0, self.config.system_id) and target_component in (0, compid)

    def _on_command(self, kind: str, msg: MavMsg, src: tuple[int, int], now_us: int) -> list[Outgoing]:
        ts, tc = int(msg.target_system), int(msg.target_component)
        if kind == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        p = tuple(float(v) for v in params)
        command = int(msg.command)
        if self.device_ids is not None and ts == self.config.system_id and tc == self.device_ids[1]:
            return self._device_command(command, p, src)
        if not self._addressed(ts, tc, self.autopilot_ids[1]):
            self.stats.not_for_us += 1
            return []
        result, extra = self._execute(command, p, src, now_us)
        self.stats.commands += 1
        ack = mav.MAVLink_command_ack_message(command, result, 0, 0, src[0], src[1])
        return [Outgoing(ack, self.autopilot_ids), *(Outgoing(m, self.autopilot_ids) for m in extra)]

    def _device_command(self, command: int, p: tuple[float, ...], src: tuple[int, int]) -> list[Outgoing]:
        dev = self.device_ids
        if dev is None or self.gimbal is None:
            return []
        extra: list[MavMsg] = []
        if command == mav.MAV_CMD_REQUEST_MESSAGE and _as_int(p[0]) == _GD_INFORMATION:
            result = MavResult.ACCEPTED
            extra.append(self.gimbal.device_information(self.time_boot_us() // 1000))
        elif command == mav.MAV_CMD_REQUEST_MESSAGE and _as_int(p[0]) == _GD_ATTITUDE_STATUS:
            result = MavResult.ACCEPTED
            status = self._device_status(self.time_boot_us())
            if status is not None:
                extra.append(status)
        elif command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and _as_int(p[0]) == _GD_ATTITUDE_STATUS:
            result = self._device_streams[_GD_ATTITUDE_STATUS].set_interval(p[1])
        else:
            result = MavResult.UNSUPPORTED
        self.stats.commands += 1
        ack = mav.MAVLink_command_ack_message(command, result, 0, 0, src[0], src[1])
        return [Outgoing(ack, dev), *(Outgoing(m, dev) for m in extra)]

    def _execute(self, command: int, p: tuple[float, ...], src: tuple[int, int],  # noqa: PLR0911
                 now_us: int) -> tuple[MavResult, list[MavMsg]]:
        gm = self.gimbal
        if command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            stream = self._find_stream(_as_int(p[0]))
            if stream is None:
                return MavResult.FAILED, []
            return stream.set_interval(p[1]), []
        if command == mav.MAV_CMD_REQUEST_MESSAGE:
            built = self._one_shot(_as_int(p[0]))
            return (MavResult.FAILED, []) if built is None else (MavResult.ACCEPTED, [built])
        if command == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return MavResult.ACCEPTED, [self._version()]
        if gm is not None:
            if command == mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:
                return gm.cmd_configure(p, src), []
            if command == mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
                return gm.cmd_pitchyaw(p, src, now_us), []
            if command == mav.MAV_CMD_DO_MOUNT_CONTROL:
                return gm.cmd_mount_control(p), []
            if command == mav.MAV_CMD_DO_MOUNT_CONFIGURE:
                return gm.cmd_mount_configure(p), []
        return MavResult.UNSUPPORTED, []

    def _find_stream(self, msg_id: int | None) -> Stream | None:
        if msg_id is None or msg_id == 0:
            return None
        return self._streams.get(msg_id) or self._device_streams.get(msg_id)

    def _version(self) -> MavMsg:
        return autopilot_version(self.flavour, self.config.system_id, gimbal=self.gimbal is not None)

    def _one_shot(self, msg_id: int | None) -> MavMsg | None:
        if msg_id == _AUTOPILOT_VERSION:
            return self._version()
        if msg_id == _GD_INFORMATION and self.gimbal is not None:
            return self.gimbal.device_information(self.time_boot_us() // 1000)
        stream = self._find_stream(msg_id)
        return stream.build(self.time_boot_us()) if stream is not None else None


def _as_int(value: float) -> int | None:
    if not math.isfinite(value) or value != round(value):
        return None
    return round(value)
