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
"""

from __future__ import annotations

import collections
import enum
import logging
import math
from dataclasses import dataclass, field
from typing import Final

from mav_bridge.geo import quat_to_euler_zyx
from mav_bridge.messages import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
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


class GimbalFlavour(enum.Enum):
    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    MOUNT_LEGACY = "mount_legacy"


def flavour_from_autopilot(autopilot: int) -> GimbalFlavour | None:
    """HEARTBEAT.autopilot → flavour (ARDUPILOTMEGA 3, PX4 12); ``None`` for anything else."""
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return GimbalFlavour.ARDUPILOT
    if autopilot == MAV_AUTOPILOT_PX4:
        return GimbalFlavour.PX4
    return None


def norm_error_to_angle_rad(error_norm: float, fov_rad: float) -> float:
    """Pinhole: offset from the image centre as a fraction of the image size → angle off the axis."""
    return math.atan(2.0 * error_norm * math.tan(fov_rad / 2.0))


@dataclass(frozen=True, slots=True)
class PidGains:
    """Gains on angle error (rad) → rate (rad/s): kp [1/s], ki [1/s²], kd [1]."""

    kp: float = 2.5
    ki: float = 0.6
    kd: float = 0.08
    derivative_tau_s: float = 0.05      # low-pass on the derivative of the measurement
    max_integral_rate_rad_s: float = 0.3  # clamp on ki·∫e (anti-windup, second line)

    def __post_init__(self) -> None:
        if not (self.kp >= 0 and self.ki >= 0 and self.kd >= 0 and self.derivative_tau_s >= 0
                and self.max_integral_rate_rad_s >= 0):
            raise ValueError(f"PID gains must be >= 0, got {self}")


@dataclass(frozen=True, slots=True)
class GimbalConfig:
    """Everything configurable about gimbal control, defaults in one place.

    ``system_id``/``target_system`` ``None``: learned from the vehicle heartbeat (same rule as the
    camera component). ``flavour`` ``None``: from that heartbeat's autopilot field.
    """

    component_id: int = 100                 # our own compid (the camera's)
    system_id: int | None = None
    target_system: int | None = None        # the gimbal manager = the autopilot
    target_component: int = 1
    flavour: GimbalFlavour | None = None
    gimbal_device_id: int = 0               # 0 = primary / all gimbals of the manager
    hfov_rad: float = math.radians(60.0)
    vfov_rad: float = math.radians(47.0)
    rate_hz: float = 25.0                   # setpoint stream, 20..50 Hz
    yaw: PidGains = field(default_factory=PidGains)
    pitch: PidGains = field(default_factory=PidGains)
    max_rate_rad_s: float = math.radians(90.0)
    max_accel_rad_s2: float = math.radians(720.0)
    deadband_rad: float = math.radians(0.5)
    anti_windup: bool = True                # conditional integration (tests switch it off to compare)
    yaw_lock: bool = False                  # True: yaw rate relative to North (earth frame)
    max_coast_us: int = 1_000_000           # coasting longer than this → stop moving
    input_timeout_us: int = 300_000         # no step() for this long → stop moving
    configure_timeout_us: int = 1_000_000
    configure_retries: int = 3
    legacy_pitch_limits_deg: tuple[float, float] = (-90.0, 30.0)
    max_yaw_compensation: float = 4.0       # cap on 1/cos(pitch) (reached at ~75.5 deg down)
    # Gain schedule on the tracker's update interval: between two tracker updates the commanded
    # rate may move the image by at most this many target boxes (the box floored at
    # min_search_norm of the image). A local tracker searches a region a few boxes wide around its
    # last box; when updates come slowly (a loaded companion computer, a slow tracker, 2 fps) an
    # uncapped slew moves the target out of that region between two frames and the track is lost.
    max_shift_boxes_per_update: float = 0.5
    min_search_norm: float = 0.05

    def __post_init__(self) -> None:
        if not 20.0 <= self.rate_hz <= 50.0:
            raise ValueError(f"gimbal setpoint rate must be 20..50 Hz, got {self.rate_hz}")
        if not (0 < self.hfov_rad < math.pi and 0 < self.vfov_rad < math.pi):
            raise ValueError("hfov_rad and vfov_rad must be in (0, pi)")
        if not (self.max_rate_rad_s > 0 and self.max_accel_rad_s2 > 0 and self.deadband_rad >= 0):
            raise ValueError("max_rate_rad_s, max_accel_rad_s2 must be > 0 and deadband_rad >= 0")
        if not (self.max_shift_boxes_per_update > 0 and 0 < self.min_search_norm <= 1):
            raise ValueError("max_shift_boxes_per_update must be > 0 and min_search_norm in (0, 1], "
                             f"got {self.max_shift_boxes_per_update} and {self.min_search_norm}")
        if self.configure_retries < 0 or self.configure_timeout_us <= 0:
            raise ValueError("configure_retries must be >= 0 and configure_timeout_us > 0")
        if not 0 <= self.gimbal_device_id <= 255 or not 1 <= self.component_id <= 255:
            raise ValueError("gimbal_device_id must be 0..255 and component_id 1..255")

    @property
    def interval_us(self) -> int:
        return round(1e6 / self.rate_hz)


class ControlState(enum.Enum):
    IDLE = "idle"                # not started
    WAITING_IDS = "waiting_ids"  # started, sysid/target/flavour not known yet
    REQUESTED = "requested"      # CONFIGURE sent, no ACK yet
    IN_CONTROL = "in_control"    # ACK ACCEPTED (or manager status names us)
    FAILED = "failed"            # refused or never ACKed; setpoints still streamed (harmless)
    RELEASING = "releasing"      # release sent, no ACK yet
    RELEASED = "released"


@dataclass(frozen=True, slots=True)
class RateCommand:
    """The last rate setpoint computed (rad/s; yaw positive right, pitch positive up)."""

    t_us: int
    yaw_rate_rad_s: float
    pitch_rate_rad_s: float
    moving: bool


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
class _Axis:
    """One PID axis on angle error (rad) → rate (rad/s)."""

    gains: PidGains
    integral: float = 0.0           # ki·∫e dt, in rad/s
    prev_meas: float | None = None
    d_filt: float = 0.0
    output: float = 0.0

    def reset(self) -> None:
        self.integral = 0.0
        self.prev_meas = None
        self.d_filt = 0.0
        self.output = 0.0

    def update(self, err_rad: float, dt_s: float, cfg: GimbalConfig,
               max_rate_rad_s: float) -> tuple[float, bool]:
        g = self.gains
        if self.prev_meas is not None and dt_s > 0:
            raw = (err_rad - self.prev_meas) / dt_s
            a = dt_s / (g.derivative_tau_s + dt_s)
            self.d_filt += a * (raw - self.d_filt)
        self.prev_meas = err_rad
        if abs(err_rad) <= cfg.deadband_rad:
            target = 0.0  # hold still; integrator frozen
            saturated = False
        else:
            p = g.kp * err_rad
            d = g.kd * self.d_filt
            unsat = p + self.integral + d
            saturated = abs(unsat) >= max_rate_rad_s
            pushing_out = saturated and (unsat > 0) == (err_rad > 0)
            if not (cfg.anti_windup and pushing_out):
                self.integral += g.ki * err_rad * dt_s
                if cfg.anti_windup:
                    lim = g.max_integral_rate_rad_s
                    self.integral = max(-lim, min(lim, self.integral))
            target = max(-max_rate_rad_s, min(max_rate_rad_s, p + self.integral + d))
        step = cfg.max_accel_rad_s2 * dt_s if dt_s > 0 else math.inf
        self.output = max(self.output - step, min(self.output + step, target))
        return self.output, saturated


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
        self._yaw = _Axis(self.config.yaw)
        self._pitch = _Axis(self.config.pitch)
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
            ex = max(-0.5, min(0.5, error_norm_x))
            ey = max(-0.5, min(0.5, error_norm_y))
            comp = self._yaw_gain_compensation()
            yaw_err = norm_error_to_angle_rad(ex, cfg.hfov_rad) * comp
            pitch_err = -norm_error_to_angle_rad(ey, cfg.vfov_rad)  # target below → pitch down
            # plan for the longest recent interval (on a loaded computer the next one can be as
            # long); before any is known, for the longest the controller waits (input_timeout_us)
            planned = max(self._recent_dt_s, default=cfg.input_timeout_us * 1e-6)
            yaw_cap, pitch_cap = self._rate_caps(planned, comp, target_size_norm)
            yaw_rate, sat_y = self._yaw.update(yaw_err, dt_s, cfg, yaw_cap)
            pitch_rate, sat_p = self._pitch.update(pitch_err, dt_s, cfg, pitch_cap)
            self.stats.saturated_steps += int(sat_y or sat_p)
            self._command = RateCommand(now_us, yaw_rate, pitch_rate,
                                        moving=yaw_rate != 0.0 or pitch_rate != 0.0)
        self._integrate_legacy(dt_s)
        return self.poll(now_us)

    def _rate_caps(self, dt_s: float, yaw_compensation: float,
                   size_norm: tuple[float, float] | None) -> tuple[float, float]:
        """(yaw, pitch) rate limits for a tracker update interval of ``dt_s``: ``max_rate_rad_s``,
        lowered so that one interval at that rate moves the image by at most
        ``max_shift_boxes_per_update`` boxes of ``size_norm`` (yaw scaled like its error)."""
        cfg = self.config
        if dt_s <= 0 or size_norm is None:
            return cfg.max_rate_rad_s, cfg.max_rate_rad_s
        k = cfg.max_shift_boxes_per_update
        w, h = (max(cfg.min_search_norm, abs(v)) if math.isfinite(v) else 1.0 for v in size_norm)
        yaw = norm_error_to_angle_rad(k * w, cfg.hfov_rad) / dt_s * yaw_compensation
        pitch = norm_error_to_angle_rad(k * h, cfg.vfov_rad) / dt_s
        return min(cfg.max_rate_rad_s, yaw), min(cfg.max_rate_rad_s, pitch)

    def _yaw_gain_compensation(self) -> float:
        """``1 / cos(pitch)``: a yaw turn about the vertical moves the image sideways only by
        ``cos(pitch)`` of its angle, so a steeply pitched gimbal needs proportionally more yaw rate
        for the same image-plane correction (clamped at ``max_yaw_compensation``)."""
        if self._gimbal_angles_deg is None:
            return 1.0
        c = math.cos(math.radians(self._gimbal_angles_deg[0]))
        return min(1.0 / max(c, 1e-6), self.config.max_yaw_compensation)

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
        primary = (_RELEASE, _RELEASE) if p.release else (sysid, self.config.component_id)
        return do_gimbal_manager_configure(
            target_system=target, target_component=self.config.target_component,
            primary_sysid=primary[0], primary_compid=primary[1],
            secondary_sysid=_UNCHANGED, secondary_compid=_UNCHANGED,
            gimbal_device_id=self.config.gimbal_device_id, confirmation=p.confirmation,
        )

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
        try:
            name = MavResult(result).name
        except ValueError:
            name = str(result)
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

    def _integrate_legacy(self, dt_s: float) -> None:
        if self._flavour is not GimbalFlavour.MOUNT_LEGACY:
            return
        if self._legacy_angles_deg is None:
            self._legacy_angles_deg = self._gimbal_angles_deg or (0.0, 0.0)
        pitch, yaw = self._legacy_angles_deg
        lo, hi = self.config.legacy_pitch_limits_deg
        pitch = max(lo, min(hi, pitch + math.degrees(self._command.pitch_rate_rad_s) * dt_s))
        yaw = (yaw + math.degrees(self._command.yaw_rate_rad_s) * dt_s + 180.0) % 360.0 - 180.0
        self._legacy_angles_deg = (pitch, yaw)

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
        if self._flavour is GimbalFlavour.ARDUPILOT:
            flags = GimbalManagerFlags.YAW_LOCK if cfg.yaw_lock else GimbalManagerFlags.NONE
            return gimbal_manager_set_pitchyaw(
                target_system=target, target_component=cfg.target_component, flags=flags,
                gimbal_device_id=cfg.gimbal_device_id, pitch_rad=_NAN, yaw_rad=_NAN,
                pitch_rate_rad_s=cmd.pitch_rate_rad_s, yaw_rate_rad_s=cmd.yaw_rate_rad_s,
            )
        if self._flavour is GimbalFlavour.PX4:
            flags = GimbalManagerFlags.ROLL_LOCK | GimbalManagerFlags.PITCH_LOCK
            if cfg.yaw_lock:
                flags |= GimbalManagerFlags.YAW_LOCK
            return gimbal_manager_set_attitude(
                target_system=target, target_component=cfg.target_component, flags=flags,
                gimbal_device_id=cfg.gimbal_device_id, q_wxyz=(_NAN, _NAN, _NAN, _NAN),
                angular_velocity_rad_s=(0.0, cmd.pitch_rate_rad_s, cmd.yaw_rate_rad_s),
            )
        if self._legacy_angles_deg is None:
            self._legacy_angles_deg = self._gimbal_angles_deg or (0.0, 0.0)
        pitch, yaw = self._legacy_angles_deg
        return do_mount_control(target_system=target, target_component=cfg.target_component,
                                pitch_deg=pitch, roll_deg=0.0, yaw_deg=yaw)


def _advance(due_us: int | None, interval_us: int, now_us: int) -> int:
    """Next deadline without drift; if we fell more than one interval behind, restart from now."""
    if due_us is None:
        return now_us + interval_us
    nxt = due_us + interval_us
    return nxt if nxt > now_us else now_us + interval_us
