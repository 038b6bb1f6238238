"""Gimbal control as a gimbal-manager client (gimbal protocol v2), sans-IO.

The autopilot is the gimbal manager; we are one of its clients. No sockets, no clock: every entry
point takes ``now_us`` and returns the messages to send (encode them with our camera's source ids).

Rules followed (reference/MAVLINK.md §2, §3):

* **Taking control**: on :meth:`GimbalController.start` send MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE once
  with our *explicit* sysid/compid as primary (PX4 reads ``-2`` as "PX4 itself", not the sender),
  secondary ``-1`` (unchanged), p7 = ``gimbal_device_id``. It is retransmitted (``confirmation`` + 1)
  every ``configure_timeout_us`` until a COMMAND_ACK arrives, at most ``configure_retries`` times —
  never continuously. A GIMBAL_MANAGER_STATUS naming us as primary also counts as success (lost ACK);
  one naming somebody else after we had control is counted as ``control_lost``.
* **Releasing**: :meth:`stop` sends CONFIGURE with primary ``-3/-3`` ("remove control if currently in
  control": it cannot evict someone who took over meanwhile) and secondary ``-1``; retried the same way.
* **Setpoints** (streamed at ``rate_hz``, 20-50 Hz), angles NaN so only the rates apply:

  - ArduPilot: GIMBAL_MANAGER_SET_PITCHYAW, pitch = yaw = NaN, *both* rates set (AP only takes rates
    when pitch_rate and yaw_rate are both finite, and ignores the message if angles and rates are both
    given), ``gimbal_device_id`` 0 = primary mount (AP's ids are mount instances, not compids), flags
    0 (yaw follow / body frame) or YAW_LOCK (16, earth frame) — the two values AP documents.
  - PX4: GIMBAL_MANAGER_SET_ATTITUDE with a NaN quaternion and angular velocities (x roll = 0,
    y pitch up, z yaw right, rad/s), flags ROLL_LOCK | PITCH_LOCK (horizon-stabilised, as MAVSDK sends)
    [| YAW_LOCK]. PX4 has no handler for SET_PITCHYAW and applies SET_ATTITUDE only from the primary.
  - MOUNT_LEGACY (configured fallback only): MAV_CMD_DO_MOUNT_CONTROL carries *angles* in deg in
    MAVLINK_TARGETING mode, not rates. We integrate the rate command into an angle setpoint, seeded
    from the last GIMBAL_DEVICE_ATTITUDE_STATUS (else 0, 0) and clamped to the configured pitch range,
    and send that angle (pitch from the horizon, yaw relative to the vehicle). No CONFIGURE/arbitration
    exists in v1; each command is ACKed by the autopilot and we only count those ACKs.

* **Control law**: normalised image error ``e`` (-0.5..0.5 from the centre, +x right, +y down) is
  turned into an angle with the pinhole model, ``θx = atan(2·ex·tan(hfov/2))`` (vertical with vfov),
  so gains are in (rad/s)/rad, independent of the lens. Yaw rate = PID(θx) (target right → yaw right),
  pitch rate = -PID(θy) (target below → pitch down). Per axis: deadband (inside it the axis outputs 0
  and the integrator is frozen), integral with anti-windup (conditional integration: not integrated
  while the output is saturated in the same direction, plus a clamp of the integral's contribution),
  derivative on the measurement through a first-order low-pass (no kick when a track starts: the
  derivative restarts from the first sample), rate limit and slew (acceleration) limit.
* **Stopping**: when the target is invalid, NaN, or coasting longer than ``max_coast_us`` — or no
  :meth:`step` came for ``input_timeout_us`` — the output is zero rates and the integrator is reset.
  Zero rates are kept streaming while started: ArduPilot holds the last *rate* target otherwise.

The configuration, the PID axis and the gain schedule live in the private ``_gimbal_control`` module
beside this one; import them from here.
"""

from __future__ import annotations

import collections
import enum
import logging
import math
from dataclasses import dataclass, field
from typing import Final

from mav_bridge._gimbal_control import (
    Axis,
    GimbalConfig,
    GimbalFlavour,
    PidGains,
    RateCommand,
    angle_errors_rad,
    flavour_from_autopilot,
    integrate_legacy,
    norm_error_to_angle_rad,
    rate_caps,
    yaw_gain_compensation,
)
from mav_bridge.geo import quat_to_euler_zyx
from mav_bridge.messages import (
    GimbalManagerFlags,
    MavCmd,
    MavMessage,
    MavResult,
    as_command_ack,
    as_gimbal_device_attitude_status,
    as_gimbal_manager_status,
    as_heartbeat,
    do_gimbal_manager_configure,
    do_mount_control,
    gimbal_manager_set_attitude,
    gimbal_manager_set_pitchyaw,
)

__all__ = [
    "ControlState",
    "GimbalConfig",
    "GimbalController",
    "GimbalFlavour",
    "GimbalStats",
    "PidGains",
    "RateCommand",
    "flavour_from_autopilot",
    "norm_error_to_angle_rad",
]

logger = logging.getLogger(__name__)

_NAN: Final = math.nan
_RELEASE: Final = -3
_UNCHANGED: Final = -1


class ControlState(enum.Enum):
    IDLE = "idle"                # not started
    WAITING_IDS = "waiting_ids"  # started, sysid/target/flavour not known yet
    REQUESTED = "requested"      # CONFIGURE sent, no ACK yet
    IN_CONTROL = "in_control"    # ACK ACCEPTED (or manager status names us)
    FAILED = "failed"            # refused or never ACKed; setpoints still streamed (harmless)
    RELEASING = "releasing"      # release sent, no ACK yet
    RELEASED = "released"


@dataclass(slots=True)
class GimbalStats:
    configure_sent: int = 0
    configure_retries: int = 0
    configure_acks: collections.Counter[str] = field(default_factory=collections.Counter)
    configure_gave_up: int = 0
    release_sent: int = 0
    control_lost: int = 0
    setpoints_sent: int = 0
    zero_setpoints_sent: int = 0
    steps: int = 0
    stops_lost: int = 0            # steps with the target invalid/NaN
    stops_coasting: int = 0        # steps coasting past max_coast_us
    saturated_steps: int = 0
    mount_acks: collections.Counter[str] = field(default_factory=collections.Counter)
    sent: collections.Counter[str] = field(default_factory=collections.Counter)


@dataclass(slots=True)
class _Pending:
    release: bool
    sent_us: int
    attempts: int
    confirmation: int


class GimbalController:
    """Sans-IO gimbal-manager client: :meth:`start`, :meth:`step` per frame, :meth:`handle` per message,
    :meth:`poll` between frames, :meth:`stop`. Every method returns the messages to send."""

    def __init__(self, config: GimbalConfig | None = None) -> None:
        self.config = config if config is not None else GimbalConfig()
        self.stats = GimbalStats()
        self._sysid: int | None = self.config.system_id
        self._target_sysid: int | None = self.config.target_system
        self._flavour: GimbalFlavour | None = self.config.flavour
        self._state = ControlState.IDLE
        self._pending: _Pending | None = None
        self._yaw = Axis(self.config.yaw)
        self._pitch = Axis(self.config.pitch)
        self._last_step_us: int | None = None
        self._recent_dt_s: collections.deque[float] = collections.deque(maxlen=5)
        """The last few update intervals: the rate cap plans for the longest of them."""
        self._coast_since_us: int | None = None
        self._command = RateCommand(0, 0.0, 0.0, moving=False)
        self._next_send_us: int | None = None
        self._primary: tuple[int, int] | None = None
        self._gimbal_angles_deg: tuple[float, float] | None = None  # (pitch, yaw) from device status
        self._legacy_angles_deg: tuple[float, float] | None = None

    # ---------------------------------------------------------------------------- properties
    @property
    def flavour(self) -> GimbalFlavour | None:
        return self._flavour

    @property
    def state(self) -> ControlState:
        return self._state

    @property
    def command(self) -> RateCommand:
        return self._command

    @property
    def primary_control(self) -> tuple[int, int] | None:
        """Primary control (sysid, compid) from the last GIMBAL_MANAGER_STATUS; ``None`` if none seen."""
        return self._primary

    @property
    def source(self) -> tuple[int, int] | None:
        return None if self._sysid is None else (self._sysid, self.config.component_id)

    def _ready(self) -> bool:
        return self._sysid is not None and self._target_sysid is not None and self._flavour is not None

    # ---------------------------------------------------------------------------- lifecycle
    def start(self, now_us: int) -> list[MavMessage]:
        """Begin controlling: take primary control (v2 flavours) and start streaming setpoints."""
        if self._state not in (ControlState.IDLE, ControlState.RELEASED, ControlState.RELEASING):
            return []
        self._reset_control()
        self._next_send_us = now_us
        self._state = ControlState.WAITING_IDS
        return self._maybe_configure(now_us)

    def stop(self, now_us: int) -> list[MavMessage]:
        """Stop: one zero-rate setpoint, then release control (retried until ACKed, bounded)."""
        if self._state in (ControlState.IDLE, ControlState.RELEASED, ControlState.RELEASING):
            return []
        out: list[MavMessage] = []
        self._reset_control()
        if self._ready():
            out.append(self._setpoint_message())
        if self._ready() and self._flavour is not GimbalFlavour.MOUNT_LEGACY:
            self._state = ControlState.RELEASING
            self._pending = _Pending(release=True, sent_us=now_us, attempts=0, confirmation=0)
            out.append(self._configure_message(self._pending))
            self.stats.release_sent += 1
        else:
            self._state = ControlState.RELEASED
            self._pending = None
        return [self._sent(m) for m in out]

    # ---------------------------------------------------------------------------- inputs
    def handle(self, msg: MavMessage, now_us: int) -> list[MavMessage]:
        """HEARTBEAT (ids, flavour), COMMAND_ACK, GIMBAL_MANAGER_STATUS, GIMBAL_DEVICE_ATTITUDE_STATUS."""
        hb = as_heartbeat(msg)
        if hb is not None:
            if hb.probably_vehicle and (self._target_sysid is None or hb.src_system == self._target_sysid):
                if self._target_sysid is None:
                    self._target_sysid = hb.src_system
                if self._sysid is None:
                    self._sysid = hb.src_system
                if self._flavour is None:
                    self._flavour = flavour_from_autopilot(hb.autopilot)
                    if self._flavour is None:
                        logger.warning("autopilot %d: unknown gimbal flavour, configure one", hb.autopilot)
                if self._state is ControlState.WAITING_IDS:
                    return self._maybe_configure(now_us)
            return []
        ack = as_command_ack(msg)
        if ack is not None:
            self._on_ack(ack.command, ack.result, ack.src_system, ack.target_system, ack.target_component)
            return []
        status = as_gimbal_manager_status(msg)
        if status is not None:
            self._on_manager_status(status.primary_control, status.src_system)
            return []
        dev = as_gimbal_device_attitude_status(msg)
        if dev is not None and all(math.isfinite(v) for v in dev.q_wxyz):
            _, pitch, yaw = quat_to_euler_zyx(dev.q_wxyz)
            self._gimbal_angles_deg = (math.degrees(pitch), math.degrees(yaw))
        return []

    def step(self, error_norm_x: float, error_norm_y: float, now_us: int, target_valid: bool,
             *, coasting: bool = False,
             target_size_norm: tuple[float, float] | None = None) -> list[MavMessage]:
        """One tracker update: run the PID and return what is due (setpoint, CONFIGURE retries).

        ``target_size_norm``: the tracked box's (width, height) as fractions of the image; with it
        the rate is capped so that one update interval moves the image by at most
        ``max_shift_boxes_per_update`` boxes (without it, only by ``max_rate_rad_s``)."""
        cfg = self.config
        self.stats.steps += 1
        dt_s = 0.0 if self._last_step_us is None else max(0.0, (now_us - self._last_step_us) * 1e-6)
        self._last_step_us = now_us
        if dt_s > 0:
            self._recent_dt_s.append(dt_s)
        if coasting:
            if self._coast_since_us is None:
                self._coast_since_us = now_us
        else:
            self._coast_since_us = None
        coasted_out = self._coast_since_us is not None and now_us - self._coast_since_us > cfg.max_coast_us
        valid = target_valid and math.isfinite(error_norm_x) and math.isfinite(error_norm_y)
        if not valid or coasted_out:
            if not valid:
                self.stats.stops_lost += 1
            else:
                self.stats.stops_coasting += 1
            self._yaw.reset()
            self._pitch.reset()
            self._command = RateCommand(now_us, 0.0, 0.0, moving=False)
        else:
            comp = yaw_gain_compensation(cfg, self._gimbal_angles_deg)
            yaw_err, pitch_err = angle_errors_rad(cfg, error_norm_x, error_norm_y, comp)
            # plan for the longest recent interval (on a loaded computer the next one can be as
            # long); before any is known, for the longest the controller waits (input_timeout_us)
            planned = max(self._recent_dt_s, default=cfg.input_timeout_us * 1e-6)
            yaw_cap, pitch_cap = rate_caps(cfg, planned, comp, target_size_norm)
            yaw_rate, sat_y = self._yaw.update(yaw_err, dt_s, cfg, yaw_cap)
            pitch_rate, sat_p = self._pitch.update(pitch_err, dt_s, cfg, pitch_cap)
            self.stats.saturated_steps += int(sat_y or sat_p)
            self._command = RateCommand(now_us, yaw_rate, pitch_rate,
                                        moving=yaw_rate != 0.0 or pitch_rate != 0.0)
        if self._flavour is GimbalFlavour.MOUNT_LEGACY:
            self._legacy_angles_deg = integrate_legacy(self._legacy_angles(), self._command, dt_s,
                                                       cfg.legacy_pitch_limits_deg)
        return self.poll(now_us)

    def poll(self, now_us: int) -> list[MavMessage]:
        """Time-driven output: CONFIGURE retries and the setpoint stream (between frames too)."""
        out = self._retries(now_us)
        if self._state in (ControlState.IDLE, ControlState.WAITING_IDS, ControlState.RELEASING,
                           ControlState.RELEASED) or not self._ready():
            return out
        timed_out = self._last_step_us is None or now_us - self._last_step_us > self.config.input_timeout_us
        if timed_out and self._command.moving:
            self._yaw.reset()
            self._pitch.reset()
            self._command = RateCommand(now_us, 0.0, 0.0, moving=False)
        if self._next_send_us is None or now_us >= self._next_send_us:
            out.append(self._sent(self._setpoint_message()))
            self._next_send_us = _advance(self._next_send_us, self.config.interval_us, now_us)
        return out

    # ---------------------------------------------------------------------------- internals
    def _reset_control(self) -> None:
        self._yaw.reset()
        self._pitch.reset()
        self._coast_since_us = None
        self._last_step_us = None
        self._recent_dt_s.clear()
        self._command = RateCommand(0, 0.0, 0.0, moving=False)
        self._legacy_angles_deg = None

    def _sent(self, msg: MavMessage) -> MavMessage:
        self.stats.sent[msg.get_type()] += 1
        return msg

    def _maybe_configure(self, now_us: int) -> list[MavMessage]:
        if not self._ready():
            return []
        if self._flavour is GimbalFlavour.MOUNT_LEGACY:
            self._state = ControlState.IN_CONTROL  # no arbitration in gimbal v1
            return []
        self._state = ControlState.REQUESTED
        self._pending = _Pending(release=False, sent_us=now_us, attempts=0, confirmation=0)
        self.stats.configure_sent += 1
        return [self._sent(self._configure_message(self._pending))]

    def _configure_message(self, p: _Pending) -> MavMessage:
        sysid, target = self._ids()
        return _configure_command(self.config, sysid, target, p)

    def _retries(self, now_us: int) -> list[MavMessage]:
        p = self._pending
        if p is None or now_us - p.sent_us < self.config.configure_timeout_us:
            return []
        if p.attempts >= self.config.configure_retries:
            self._pending = None
            self.stats.configure_gave_up += 1
            if p.release:
                self._state = ControlState.RELEASED
                logger.warning("gimbal release not acknowledged after %d retries", p.attempts)
            else:
                self._state = ControlState.FAILED
                logger.warning("gimbal CONFIGURE not acknowledged after %d retries; streaming anyway",
                               p.attempts)
            return []
        p.attempts += 1
        p.confirmation = min(255, p.confirmation + 1)
        p.sent_us = now_us
        self.stats.configure_retries += 1
        return [self._sent(self._configure_message(p))]

    def _on_ack(self, command: int, result: int, src_system: int, target_system: int,
                target_component: int) -> None:
        if self._sysid is not None and (target_system, target_component) not in (
                (self._sysid, self.config.component_id), (0, 0)):
            return  # somebody else's ACK
        if self._target_sysid is not None and src_system != self._target_sysid:
            return
        name = _result_name(result)
        if command == MavCmd.DO_MOUNT_CONTROL:
            self.stats.mount_acks[name] += 1
            return
        if command != MavCmd.DO_GIMBAL_MANAGER_CONFIGURE or self._pending is None:
            return
        self.stats.configure_acks[name] += 1
        if result in (MavResult.IN_PROGRESS, MavResult.TEMPORARILY_REJECTED):
            return  # keep waiting; TEMPORARILY_REJECTED is retried by the timer
        release = self._pending.release
        self._pending = None
        if release:
            self._state = ControlState.RELEASED
        elif result == MavResult.ACCEPTED:
            self._state = ControlState.IN_CONTROL
            logger.info("gimbal: primary control taken (%s)", self._flavour)
        else:
            self._state = ControlState.FAILED
            logger.warning("gimbal CONFIGURE refused: %s", name)

    def _on_manager_status(self, primary: tuple[int, int], src_system: int) -> None:
        if self._target_sysid is not None and src_system != self._target_sysid:
            return
        self._primary = primary
        me = self.source
        if me is None:
            return
        if primary == me and self._state is ControlState.REQUESTED and self._pending is not None:
            self._pending = None
            self._state = ControlState.IN_CONTROL
            self.stats.configure_acks["STATUS"] += 1
        elif primary != me and self._state is ControlState.IN_CONTROL \
                and self._flavour is not GimbalFlavour.MOUNT_LEGACY:
            self._state = ControlState.FAILED
            self.stats.control_lost += 1
            logger.warning("gimbal: primary control now %d/%d, not us", *primary)

    def _legacy_angles(self) -> tuple[float, float]:
        """MOUNT_LEGACY's angle setpoint (pitch, yaw) in deg, seeded from the last
        GIMBAL_DEVICE_ATTITUDE_STATUS (else 0, 0), its pitch clamped to the configured range."""
        if self._legacy_angles_deg is None:
            pitch, yaw = self._gimbal_angles_deg or (0.0, 0.0)
            lo, hi = self.config.legacy_pitch_limits_deg
            self._legacy_angles_deg = (max(lo, min(hi, pitch)), yaw)
        return self._legacy_angles_deg

    def _ids(self) -> tuple[int, int]:
        """(our sysid, the manager's sysid); only called once :meth:`_ready`."""
        if self._sysid is None or self._target_sysid is None:
            raise RuntimeError("gimbal controller ids not known yet")
        return self._sysid, self._target_sysid

    def _setpoint_message(self) -> MavMessage:
        _, target = self._ids()
        cfg = self.config
        cmd = self._command
        self.stats.setpoints_sent += 1
        if not cmd.moving:
            self.stats.zero_setpoints_sent += 1
        if self._flavour is GimbalFlavour.ARDUPILOT or self._flavour is GimbalFlavour.PX4:
            return _rate_setpoint(cfg, self._flavour, target, cmd)
        pitch, yaw = self._legacy_angles()
        return do_mount_control(target_system=target, target_component=cfg.target_component,
                                pitch_deg=pitch, roll_deg=0.0, yaw_deg=yaw)


def _configure_command(cfg: GimbalConfig, sysid: int, target: int, p: _Pending) -> MavMessage:
    """DO_GIMBAL_MANAGER_CONFIGURE taking primary control for ``sysid`` (our compid), or releasing it
    (``-3/-3``: only if still ours); secondary unchanged."""
    primary = (_RELEASE, _RELEASE) if p.release else (sysid, cfg.component_id)
    return do_gimbal_manager_configure(
        target_system=target, target_component=cfg.target_component,
        primary_sysid=primary[0], primary_compid=primary[1],
        secondary_sysid=_UNCHANGED, secondary_compid=_UNCHANGED,
        gimbal_device_id=cfg.gimbal_device_id, confirmation=p.confirmation,
    )


def _result_name(result: int) -> str:
    """MAV_RESULT name for the counters; the number itself if we do not know it."""
    try:
        return MavResult(result).name
    except ValueError:
        return str(result)


def _rate_setpoint(cfg: GimbalConfig, flavour: GimbalFlavour, target: int, cmd: RateCommand) -> MavMessage:
    """The rate command as the v2 flavour's setpoint: ArduPilot GIMBAL_MANAGER_SET_PITCHYAW, PX4
    GIMBAL_MANAGER_SET_ATTITUDE (angles NaN, so only the rates apply; see the module docstring)."""
    if flavour is GimbalFlavour.ARDUPILOT:
        flags = GimbalManagerFlags.YAW_LOCK if cfg.yaw_lock else GimbalManagerFlags.NONE
        return gimbal_manager_set_pitchyaw(
            target_system=target, target_component=cfg.target_component, flags=flags,
            gimbal_device_id=cfg.gimbal_device_id, pitch_rad=_NAN, yaw_rad=_NAN,
            pitch_rate_rad_s=cmd.pitch_rate_rad_s, yaw_rate_rad_s=cmd.yaw_rate_rad_s,
        )
    flags = GimbalManagerFlags.ROLL_LOCK | GimbalManagerFlags.PITCH_LOCK
    if cfg.yaw_lock:
        flags |= GimbalManagerFlags.YAW_LOCK
    return gimbal_manager_set_attitude(
        target_system=target, target_component=cfg.target_component, flags=flags,
        gimbal_device_id=cfg.gimbal_device_id, q_wxyz=(_NAN, _NAN, _NAN, _NAN),
        angular_velocity_rad_s=(0.0, cmd.pitch_rate_rad_s, cmd.yaw_rate_rad_s),
    )


def _advance(due_us: int | None, interval_us: int, now_us: int) -> int:
    """Next deadline without drift; if we fell more than one interval behind, restart from now."""
    if due_us is None:
        return now_us + interval_us
    nxt = due_us + interval_us
    return nxt if nxt > now_us else now_us + interval_us
