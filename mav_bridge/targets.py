"""Optional target outputs: FOLLOW_TARGET (Follow mode) and LANDING_TARGET (precision landing).

Pure and sans-IO: the caller injects time (``now_us``, one monotonic clock in µs for every call and every
input timestamp), feeds the latest estimates and polls for ``(message, (sysid, compid))`` pairs that it
encodes with ``Codec.encode(msg, source=...)``. Everything is off by default.

What the stacks accept (``shared/reference/MAVLINK.md`` §3.1 "Follow mode / precision landing", §3.2
"Follow / precision landing", summary item 8):

FOLLOW_TARGET
    ArduPilot ``AP_Follow`` takes it only from ``FOLL_SYSID`` and *skips messages whose sysid equals the
    vehicle's own* — a companion that shares the autopilot's sysid must publish the target under a
    second sysid, configured here as ``follow_sysid`` (set the vehicle's ``FOLL_SYSID`` to it). It needs
    ``est_capabilities`` bit 0 (POS), uses ``vel`` only with bit 1 (VEL), treats ``alt`` as AMSL,
    jitter-corrects ``timestamp`` as milliseconds and ignores lat = lon = 0. PX4 copies lat/lon/alt and
    ``vel[0..2]`` from anyone *without* looking at the capability bits — so no NaN may ever be on the
    wire: unknown velocity is sent as the spec's ``(0, 0, 0)`` with the VEL bit clear, unknown
    attitude as ``(1, 0, 0, 0)``, rates and acceleration ``(0, 0, 0)`` (the message's own "unknown"
    values). Our geolocated target lies on the assumed ground, so its down velocity is 0 when the
    horizontal velocity is known but the down one is not. ``timestamp`` is the *fix's* time (``t_us``
    // 1000, boot-relative on our clock), so the autopilot extrapolates from when the target was there.

LANDING_TARGET (always ``position_valid = 0``: we measure a direction, not a position)
    ArduPilot (``AC_PrecLand_MAVLink``, ``PLND_TYPE = 1``): ``frame`` must be ``MAV_FRAME_BODY_FRD``
    (12) or LOCAL_FRD, else the message is dropped; with ``position_valid = 0`` it rebuilds the line of
    sight as ``(-tan(angle_y), tan(angle_x), 1)`` in body FRD, so ``angle_x``/``angle_y`` are radians;
    ``distance`` (or 0) is passed through ``MAX(0, distance)`` — NaN would survive that, so unknown
    distance is sent as 0; a measurement expires after 1 s, hence rates >= 1 Hz.
    PX4 (``mavlink_receiver.cpp``): ``position_valid = 0`` → ``irlock_report`` with ``pos_x = angle_x``,
    ``pos_y = angle_y``, ``size_x/y``, ``signature = target_num``; the frame is not looked at. The
    landing-target estimator builds the ray ``(pos_x, pos_y, 1)`` — irlock units are **tan(angle)**
    ("pos_x # tan(theta) ... camera x-axis") — and rotates it by ``LTEST_SENS_ROT`` (default 2 = yaw
    90°) into the body frame. For PX4 we therefore send ``tan(angle)`` in the angle fields and
    ``2·tan(size/2)`` in the size fields, and still label the frame BODY_FRD.

The angle convention (identical for both stacks with their defaults)
    ``angle_x``/``angle_y`` are the target's offsets in the image of a **downward-looking camera whose
    image top points to the vehicle's nose**: ``angle_x = atan(x/z)`` positive towards the image right
    = the vehicle's **right**, ``angle_y = atan(y/z)`` positive towards the image bottom = the vehicle's
    **rear** (the camera optical frame: x right, y down, z along the optical axis). In body FRD the
    target direction is ``(forward, right, down) ∝ (-tan(angle_y), tan(angle_x), 1)``. This is exactly
    what ArduPilot reconstructs (with ``PLND_ORIENT`` = down, ``PLND_YAW_ALIGN = 0``) and what PX4's
    estimator gets from ``LTEST_SENS_ROT = 2`` (its default). Both stacks then remove the vehicle's own
    roll and pitch, so the angles must be **body-fixed**, not horizon-stabilised: for a camera on a
    gimbal use :func:`landing_angles_from_pixel`, which puts the pixel ray through the gimbal and the
    vehicle attitude into body FRD and converts it (:func:`landing_angles_from_frd`).
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass

from mav_bridge.camera import GeoStatusInput
from mav_bridge.geo import GimbalState, VehicleState, rotation_ned_from_gimbal
from mav_bridge.messages import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    MAV_FRAME_BODY_FRD,
    FollowTargetCaps,
    MavMessage,
    follow_target,
    landing_target,
)
from pinhole import Intrinsics

__all__ = [
    "LandingAngles",
    "LandingFlavour",
    "TargetOutputs",
    "TargetOutputsConfig",
    "TargetStats",
    "landing_angles_from_frd",
    "landing_angles_from_pixel",
    "landing_flavour_from_autopilot",
]

logger = logging.getLogger(__name__)

Source = tuple[int, int]

_MAX_FOLLOW_RATE_HZ = 20.0
_MAX_LANDING_RATE_HZ = 50.0
_MIN_RATE_HZ = 1.0          # AP_Follow times out after 3 s, AC_PrecLand after 1 s
_HALF_PI = math.pi / 2.0


class LandingFlavour(enum.Enum):
    """How LANDING_TARGET's angle fields are encoded (module docstring)."""

    ARDUPILOT = "ardupilot"   # radians, frame BODY_FRD
    PX4 = "px4"               # tan(angle) (irlock units), frame ignored by PX4 (BODY_FRD sent)


def landing_flavour_from_autopilot(autopilot: int) -> LandingFlavour | None:
    """HEARTBEAT.autopilot → flavour (ARDUPILOTMEGA 3, PX4 12); ``None`` for anything else."""
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return LandingFlavour.ARDUPILOT
    if autopilot == MAV_AUTOPILOT_PX4:
        return LandingFlavour.PX4
    return None


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


# ------------------------------------------------------------------------------------------------
# configuration


@dataclass(frozen=True, slots=True)
class TargetOutputsConfig:
    """Which target outputs to send, from which ids, how often. Everything is off by default.

    * ``follow_sysid`` — the second MAVLink system id FOLLOW_TARGET is sent from; set the vehicle's
      ``FOLL_SYSID`` to the same value. Required when ``follow_target`` is on; must differ from our own
      (= the autopilot's) sysid, ``system_id``, when that is configured (a learned one is checked by
      :meth:`TargetOutputs.set_identity`). Pick one no GCS or other vehicle on the network uses.
    * ``system_id``/``component_id`` — our own ids, which LANDING_TARGET is sent from (the camera
      component's: ``CameraComponent.source``). ``system_id=None``: not known yet (learned from the
      autopilot's heartbeat, then passed to :meth:`TargetOutputs.set_identity`).
    * ``max_age_us`` — inputs older than this (by their own timestamp, against ``now_us``) are not sent.
    """

    follow_target: bool = False
    follow_sysid: int | None = None
    follow_compid: int = 191            # MAV_COMP_ID_ONBOARD_COMPUTER; AP_Follow does not check it
    follow_rate_hz: float = 5.0
    landing_target: bool = False
    landing_flavour: LandingFlavour = LandingFlavour.ARDUPILOT
    landing_rate_hz: float = 10.0
    target_num: int = 0
    system_id: int | None = None
    component_id: int = 100
    max_age_us: int = 500_000

    def __post_init__(self) -> None:
        if self.follow_sysid is not None and not 1 <= self.follow_sysid <= 255:
            raise ValueError(f"follow_sysid must be 1..255, got {self.follow_sysid}")
        if self.follow_target and self.follow_sysid is None:
            raise ValueError("follow_target needs follow_sysid (the vehicle's FOLL_SYSID)")
        if self.system_id is not None and not 1 <= self.system_id <= 255:
            raise ValueError(f"system_id must be 1..255 or None, got {self.system_id}")
        if self.follow_sysid is not None and self.follow_sysid == self.system_id:
            raise ValueError(f"follow_sysid {self.follow_sysid} equals our own sysid: ArduPilot's "
                             "AP_Follow drops FOLLOW_TARGET from the vehicle's own sysid")
        if not 1 <= self.follow_compid <= 255 or not 1 <= self.component_id <= 255:
            raise ValueError(f"component ids must be 1..255, got follow_compid={self.follow_compid}, "
                             f"component_id={self.component_id}")
        if not _MIN_RATE_HZ <= self.follow_rate_hz <= _MAX_FOLLOW_RATE_HZ:  # NaN fails too
            raise ValueError(f"follow_rate_hz must be {_MIN_RATE_HZ}..{_MAX_FOLLOW_RATE_HZ}, "
                             f"got {self.follow_rate_hz}")
        if not _MIN_RATE_HZ <= self.landing_rate_hz <= _MAX_LANDING_RATE_HZ:
            raise ValueError(f"landing_rate_hz must be {_MIN_RATE_HZ}..{_MAX_LANDING_RATE_HZ} "
                             f"(ArduPilot drops a landing target older than 1 s), got {self.landing_rate_hz}")
        if not 0 <= self.target_num <= 255:
            raise ValueError(f"target_num must be 0..255, got {self.target_num}")
        if self.max_age_us <= 0:
            raise ValueError(f"max_age_us must be > 0, got {self.max_age_us}")

    @property
    def follow_source(self) -> Source | None:
        return None if self.follow_sysid is None else (self.follow_sysid, self.follow_compid)


@dataclass(slots=True)
class TargetStats:
    """Running counters. ``*_skipped_*`` count send slots (at the configured rate) that sent nothing."""

    follow_sent: int = 0
    landing_sent: int = 0
    geo_rejected: int = 0               # update_geo: non-finite, out of range or lat = lon = 0
    angles_rejected: int = 0            # update_angles: non-finite or |angle| >= 90°
    stale_on_arrival: int = 0           # an input already older than max_age_us when given
    follow_skipped_no_input: int = 0
    follow_skipped_stale: int = 0
    follow_skipped_sysid_conflict: int = 0   # our learned sysid equals follow_sysid
    landing_skipped_no_input: int = 0
    landing_skipped_stale: int = 0
    landing_skipped_no_identity: int = 0     # our own sysid not known yet


@dataclass(frozen=True, slots=True)
class _Angles:
    t_us: int
    angle_x_rad: float
    angle_y_rad: float
    distance_m: float      # 0 = unknown (what ArduPilot expects)
    size_x_rad: float      # 0 = unknown
    size_y_rad: float


class _Schedule:
    """Drift-free fixed-rate slots: due at ``t0, t0 + T, ...``; re-anchored after a gap of > T."""

    __slots__ = ("_next_us", "_period_us")

    def __init__(self, rate_hz: float) -> None:
        self._period_us = round(1e6 / rate_hz)
        self._next_us: int | None = None

    def due(self, now_us: int) -> bool:
        nxt = self._next_us
        if nxt is not None and now_us < nxt:
            return False
        if nxt is None or now_us - nxt >= self._period_us:
            self._next_us = now_us + self._period_us   # first slot, or after a gap: re-anchor
        else:
            self._next_us = nxt + self._period_us      # keep the phase: no drift from poll jitter
        return True


# ------------------------------------------------------------------------------------------------
# the state machine


class TargetOutputs:
    """Latest target estimates → FOLLOW_TARGET / LANDING_TARGET at their configured rates.

    Call :meth:`update_geo` with each geolocation result (``None`` when there is none this frame),
    :meth:`update_angles` with each landing-target measurement, and :meth:`poll` often (at least as
    often as the highest rate). Nothing is sent for an output that is disabled, has no input, whose
    input is stale, invalid or was cleared, or (LANDING_TARGET) while our own sysid is unknown.
    """

    def __init__(self, config: TargetOutputsConfig | None = None) -> None:
        self.config = config if config is not None else TargetOutputsConfig()
        self.stats = TargetStats()
        self._own: Source | None = (None if self.config.system_id is None
                                    else (self.config.system_id, self.config.component_id))
        self._geo: GeoStatusInput | None = None
        self._angles: _Angles | None = None
        self._follow_slots = _Schedule(self.config.follow_rate_hz)
        self._landing_slots = _Schedule(self.config.landing_rate_hz)
        self._conflict_logged = False

    # -------------------------------------------------------------------------------------------
    @property
    def identity(self) -> Source | None:
        """Our own ``(sysid, compid)`` (LANDING_TARGET's source), ``None`` while unknown."""
        return self._own

    def set_identity(self, system_id: int, component_id: int | None = None) -> None:
        """Our own ids once learned (e.g. ``targets.set_identity(*camera.source)``).

        A learned sysid equal to ``follow_sysid`` is not an error at run time (the autopilot decides
        our sysid): FOLLOW_TARGET is then withheld, counted and logged once, since ArduPilot would
        drop it anyway.
        """
        compid = self.config.component_id if component_id is None else component_id
        if not 1 <= system_id <= 255 or not 0 <= compid <= 255:
            raise ValueError(f"bad MAVLink ids {system_id}/{compid}")
        self._own = (system_id, compid)

    # -------------------------------------------------------------------------------------------
    def update_geo(self, geo: GeoStatusInput | None, now_us: int) -> bool:
        """The latest geolocated target (``GeoTracker.update``'s result); ``None`` clears it.

        ``geo.t_us`` (when the target was there, on the ``now_us`` clock) is the FOLLOW_TARGET
        timestamp and the base of the staleness check. A fix that is invalid (non-finite or
        out-of-range lat/lon/alt, lat = lon = 0) or already stale clears the stored one too: a
        suspicious fix means "no target now". Returns whether the fix was kept. Never raises on bad
        numbers.
        """
        self._geo = None
        if geo is None:
            return False
        if not (_finite(geo.lat_deg, geo.lon_deg, geo.alt_amsl_m) and -90.0 <= geo.lat_deg <= 90.0
                and -180.0 <= geo.lon_deg <= 180.0) or (
                round(geo.lat_deg * 1e7) == 0 and round(geo.lon_deg * 1e7) == 0):
            self.stats.geo_rejected += 1
            return False
        if not self._fresh(geo.t_us, now_us):
            self.stats.stale_on_arrival += 1
            return False
        self._geo = geo
        return True

    def update_angles(self, angle_x_rad: float, angle_y_rad: float, distance_m: float,
                      size_x_rad: float, size_y_rad: float, now_us: int) -> bool:
        """The landing target's direction, measured at ``now_us``, in the convention of the module
        docstring: ``angle_x`` positive to the vehicle's right, ``angle_y`` positive to its rear,
        body-fixed (see :func:`landing_angles_from_pixel`).

        ``distance_m`` is the slant range camera → target (NaN or <= 0: unknown, sent as 0);
        ``size_*`` the target's angular size (NaN or < 0: unknown, sent as 0). Non-finite angles or
        ``|angle| >= 90°`` clear the stored measurement. Returns whether it was kept.
        """
        self._angles = None
        if not (_finite(angle_x_rad, angle_y_rad) and abs(angle_x_rad) < _HALF_PI
                and abs(angle_y_rad) < _HALF_PI):
            self.stats.angles_rejected += 1
            return False

        def _known(value: float, *, positive: bool) -> float:
            ok = math.isfinite(value) and (value > 0.0 if positive else value >= 0.0)
            return float(value) if ok else 0.0

        self._angles = _Angles(
            t_us=now_us, angle_x_rad=float(angle_x_rad), angle_y_rad=float(angle_y_rad),
            distance_m=_known(distance_m, positive=True),
            size_x_rad=min(_known(size_x_rad, positive=False), math.pi * 0.99),
            size_y_rad=min(_known(size_y_rad, positive=False), math.pi * 0.99),
        )
        return True

    def clear(self) -> None:
        """Forget both inputs (e.g. on STOP_TRACKING): nothing is sent until new ones arrive."""
        self._geo = None
        self._angles = None

    # -------------------------------------------------------------------------------------------
    def poll(self, now_us: int) -> list[tuple[MavMessage, Source]]:
        """The messages due at ``now_us``, each with the ``(sysid, compid)`` to encode it from."""
        out: list[tuple[MavMessage, Source]] = []
        cfg = self.config
        if cfg.follow_target and self._follow_slots.due(now_us):
            msg = self._follow_message(now_us)
            source = cfg.follow_source
            if msg is not None and source is not None:
                out.append((msg, source))
                self.stats.follow_sent += 1
        if cfg.landing_target and self._landing_slots.due(now_us):
            lmsg = self._landing_message(now_us)
            if lmsg is not None and self._own is not None:
                out.append((lmsg, self._own))
                self.stats.landing_sent += 1
        return out

    # -------------------------------------------------------------------------------------------
    def _fresh(self, t_us: int, now_us: int) -> bool:
        return abs(now_us - t_us) <= self.config.max_age_us

    def _follow_message(self, now_us: int) -> MavMessage | None:
        st = self.stats
        if self._own is not None and self._own[0] == self.config.follow_sysid:
            st.follow_skipped_sysid_conflict += 1
            if not self._conflict_logged:
                self._conflict_logged = True
                logger.warning("our sysid %d equals follow_sysid: FOLLOW_TARGET withheld (ArduPilot "
                               "drops it from the vehicle's own sysid)", self._own[0])
            return None
        geo = self._geo
        if geo is None:
            st.follow_skipped_no_input += 1
            return None
        if not self._fresh(geo.t_us, now_us):
            st.follow_skipped_stale += 1
            self._geo = None
            return None
        caps = FollowTargetCaps.POS
        vel = (0.0, 0.0, 0.0)
        vn, ve, vd = geo.vel_ned_m_s
        if _finite(vn, ve):
            caps |= FollowTargetCaps.VEL
            vel = (vn, ve, vd if math.isfinite(vd) else 0.0)  # on the assumed ground: no vertical motion
        h_acc = geo.h_acc_m if math.isfinite(geo.h_acc_m) and geo.h_acc_m >= 0 else math.nan
        v_acc = geo.v_acc_m if math.isfinite(geo.v_acc_m) and geo.v_acc_m >= 0 else math.nan
        return follow_target(
            timestamp_ms=geo.t_us // 1000, est_capabilities=int(caps), lat_deg=geo.lat_deg,
            lon_deg=geo.lon_deg, alt_amsl_m=geo.alt_amsl_m, vel_ned_m_s=vel,
            position_cov=(h_acc, v_acc, math.nan),
        )

    def _landing_message(self, now_us: int) -> MavMessage | None:
        st = self.stats
        a = self._angles
        if a is None:
            st.landing_skipped_no_input += 1
            return None
        if not self._fresh(a.t_us, now_us):
            st.landing_skipped_stale += 1
            self._angles = None
            return None
        if self._own is None:
            st.landing_skipped_no_identity += 1
            return None
        if self.config.landing_flavour is LandingFlavour.PX4:   # irlock units: tan(angle)
            ax, ay = math.tan(a.angle_x_rad), math.tan(a.angle_y_rad)
            sx, sy = 2.0 * math.tan(a.size_x_rad / 2.0), 2.0 * math.tan(a.size_y_rad / 2.0)
        else:
            ax, ay, sx, sy = a.angle_x_rad, a.angle_y_rad, a.size_x_rad, a.size_y_rad
        return landing_target(
            time_usec=a.t_us, target_num=self.config.target_num, frame=MAV_FRAME_BODY_FRD,
            angle_x=ax, angle_y=ay, distance_m=a.distance_m, size_x=sx, size_y=sy, position_valid=False,
        )


# ------------------------------------------------------------------------------------------------
# computing the angles


@dataclass(frozen=True, slots=True)
class LandingAngles:
    """Arguments for :meth:`TargetOutputs.update_angles` (radians; 0 size = unknown)."""

    angle_x_rad: float
    angle_y_rad: float
    size_x_rad: float = 0.0
    size_y_rad: float = 0.0


def landing_angles_from_frd(forward: float, right: float, down: float, *,
                            min_down_ratio: float = 0.1) -> tuple[float, float] | None:
    """A direction in body FRD → ``(angle_x, angle_y)``: ``atan2(right, down)``, ``atan2(-forward, down)``.

    The inverse of what ArduPilot rebuilds, ``(-tan(angle_y), tan(angle_x), 1)``. ``None`` unless the
    direction points below the body's x-y plane by at least ``min_down_ratio`` of its length (about
    6° by default): a target beside or above the vehicle is not a landing target.
    """
    if not _finite(forward, right, down):
        return None
    norm = math.sqrt(forward * forward + right * right + down * down)
    if not (norm > 0.0 and down > min_down_ratio * norm):
        return None
    return math.atan2(right, down), math.atan2(-forward, down)


def _r_ned_from_body(roll: float, pitch: float, yaw: float) -> tuple[tuple[float, float, float], ...]:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr))


def landing_angles_from_pixel(pixel_u: float, pixel_v: float, intr: Intrinsics,
                              vehicle: VehicleState, gimbal: GimbalState | None = None, *,
                              box_w_px: float = math.nan, box_h_px: float = math.nan,
                              now_us: int | None = None, max_age_us: int = 500_000,
                              ) -> LandingAngles | None:
    """Body-fixed landing angles for the target at pixel ``(u, v)`` (box size optional).

    With ``gimbal`` (GIMBAL_DEVICE_ATTITUDE_STATUS, the frames of :mod:`mav_bridge.geo`): the pixel ray
    goes camera → gimbal FRD → NED (``rotation_ned_from_gimbal``) → body FRD (transpose of the vehicle's
    Z-Y-X attitude), so a horizon-stabilised gimbal is handled. ``gimbal=None``: a camera fixed to the
    body looking straight down with the image top to the nose (then the angles are simply
    ``atan((u-cx)/fx)``, ``atan((v-cy)/fy)``). Sizes: the box's angular width/height around its centre
    (``2·atan(w/(2·fx))``; 0 when not given). ``None`` when inputs are invalid or the ray does not
    point below the vehicle (:func:`landing_angles_from_frd`), and — with ``now_us`` — when the
    vehicle or gimbal state is older than ``max_age_us`` (the rule ``geo.geolocate`` applies).
    """
    if not (_finite(pixel_u, pixel_v) and vehicle.valid) or (gimbal is not None and not gimbal.valid):
        return None
    if now_us is not None and (abs(now_us - vehicle.t_us) > max_age_us
                               or (gimbal is not None and abs(now_us - gimbal.t_us) > max_age_us)):
        return None
    x_n, y_n, _ = intr.ray(pixel_u, pixel_v)
    if gimbal is None:
        fwd, right, down = -y_n, x_n, 1.0
    else:
        r_g = rotation_ned_from_gimbal(vehicle.yaw_rad, gimbal)
        ray_g = (1.0, x_n, y_n)  # camera (x, y, 1) in gimbal FRD = (forward 1, right x, down y)
        ned = tuple(sum(r_g[i][k] * ray_g[k] for k in range(3)) for i in range(3))
        r_b = _r_ned_from_body(vehicle.roll_rad, vehicle.pitch_rad, vehicle.yaw_rad)
        fwd, right, down = (sum(r_b[k][i] * ned[k] for k in range(3)) for i in range(3))  # R^T · ned
    angles = landing_angles_from_frd(fwd, right, down)
    if angles is None:
        return None
    size_x = 2.0 * math.atan(box_w_px / (2.0 * intr.fx)) if math.isfinite(box_w_px) and box_w_px > 0 else 0.0
    size_y = 2.0 * math.atan(box_h_px / (2.0 * intr.fy)) if math.isfinite(box_h_px) and box_h_px > 0 else 0.0
    return LandingAngles(angles[0], angles[1], size_x, size_y)
