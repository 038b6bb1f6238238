"""A synthetic drone scene: radiance and ground truth rendered from a camera pose at time ``t``.

:class:`Scene` is built from a frozen :class:`SceneSpec`; everything random in it is drawn at
construction from generators seeded by ``spec.seed`` (one independent stream per purpose, see
:func:`spec_rng`), so every method is a pure function of ``t_us`` (and the optional gimbal).

Geometry: the target's trajectory starts at the NED origin; the vehicle hovers ``altitude_m``
above the ground, back from the origin along the seeded view heading so that the nominal gimbal
pitch looks at it. The default gimbal program either points at the target with a 0.5 s lag
(``gimbal_follow``, a loosely tracking operator: camera motion without losing the target) or
stays fixed. ``leaves_view`` adds a smooth yaw excursion of ``2 x hfov/2`` peaking mid-sequence,
so the target leaves the view and comes back; each of ``yaw_excursions`` adds a faster one in a
chosen window (:class:`YawExcursionSpec`). A gimbal passed to :meth:`Scene.render` (e.g. a
mock gimbal's attitude) replaces the program entirely; vibration jitter is always added.

Ground truth (:meth:`Scene.ground_truth_at`): the target silhouette is the warped sprite alpha;
occluders higher than the target (canopies, roofs) hide it; up to two are placed on the
line of sight, one in 20-45 % and one in 60-85 % of the run. Each of ``occlusions``
(:class:`OcclusionSpec`) places one long roof, tree line or cloud bank across the line of sight
so that the target is hidden for a chosen window (see :meth:`Scene._place_occlusion`).
``visible`` means the projected target reference point lies inside the image *and* at least
50 % of the in-image silhouette is unoccluded; the box is the bounding box of the unoccluded
silhouette (alpha > 0.3) clipped to the image, in pixel-index convention (it covers columns
``x .. x + w - 1``), and ``None`` when not visible. ``target_ned_m`` is the centre of the
target's drawn top surface (the roof of a car, the head of a person, the body of a quadrotor),
local NED metres. The sprites are drawn and the visibility measured by
:func:`sim.compositing.composite`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from perception.types import BoxPx, Modality
from pinhole import Intrinsics
from sim.camera import GimbalAttitude, PosedCamera, VehiclePose, Vibration, posed_camera
from sim.compositing import TargetVisibility, composite, texels_per_px
from sim.illumination import Illumination, IlluminationSpec
from sim.world import (
    GroundStyle,
    GroundTexture,
    OccluderKind,
    Placed,
    TargetKind,
    Trajectory,
    TrajectoryKind,
    make_band_occluder,
    make_ground,
    make_occluder,
    make_target,
    make_trajectory,
    nominal_speed_m_s,
)

__all__ = [
    "EgoMotionKind",
    "EgoMotionSpec",
    "GroundTruth",
    "OcclusionSpec",
    "RenderedView",
    "Scene",
    "SceneSpec",
    "Split",
    "TargetVisibility",
    "TrajectorySpec",
    "VibrationSpec",
    "YawExcursionSpec",
    "spec_rng",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

_SKY_VISIBLE = 0.6
_SKY_THERMAL = 0.12


class Split(enum.StrEnum):
    TRAIN = "train"
    EVAL = "eval"
    TEST = "test"


class EgoMotionKind(enum.StrEnum):
    HOVER = "hover"
    """Station keeping: a few decimetres of slow wander."""
    DRIFT = "drift"
    """Wind drift: constant velocity in a seeded direction plus wander."""
    FORWARD = "forward"
    """Forward flight along the view heading; the target moves with the same mean velocity."""


@dataclass(frozen=True, slots=True)
class EgoMotionSpec:
    kind: EgoMotionKind = EgoMotionKind.HOVER
    speed_m_s: float | None = None
    """Drift / forward speed; ``None`` = 1.5 m/s drift, 6 m/s forward."""


@dataclass(frozen=True, slots=True)
class VibrationSpec:
    amplitude_rad: float = 0.0
    """RMS residual attitude jitter per axis (0.001-0.003 rad is a typical damped gimbal)."""
    min_freq_hz: float = 8.0
    max_freq_hz: float = 40.0


@dataclass(frozen=True, slots=True)
class TrajectorySpec:
    kind: TrajectoryKind = TrajectoryKind.WANDER
    speed_m_s: float | None = None
    """Mean speed; ``None`` = the target kind's nominal speed."""
    height_m: float | None = None
    """Height of the drawn top surface above ground; ``None`` = the kind's default."""


@dataclass(frozen=True, slots=True)
class OcclusionSpec:
    """Hide the target for a chosen window: one elongated occluder (:func:`~sim.world.make_band_occluder`)
    is laid across the line of sight so that it covers the target from ``start_s`` to
    ``start_s + duration_s`` (see :meth:`Scene._place_occlusion`)."""

    start_s: float
    duration_s: float
    kind: OccluderKind = OccluderKind.BUILDING
    """``BUILDING`` (a long roof 4-8 m above the target), ``TREE_LINE`` (canopy 3-6 m above it)
    or ``CLOUD`` (a soft-edged bank 35-55 % of the way from the target up to the camera)."""

    def __post_init__(self) -> None:
        if not (self.start_s >= 0 and self.duration_s > 0):
            raise ValueError("occlusion needs start_s >= 0 and duration_s > 0")
        if self.kind is OccluderKind.TREE:
            raise ValueError("occlusion kind must be BUILDING, TREE_LINE or CLOUD")


@dataclass(frozen=True, slots=True)
class YawExcursionSpec:
    """A gimbal yaw away from the target and back (an operator's fast look-around or a gust):
    ``amplitude_hfov * hfov * sin(pi u)**2`` added to the yaw for ``u = (t - start_s) / duration_s``
    in ``[0, 1]``. The peak rate is ``pi * amplitude_hfov * hfov / duration_s``."""

    start_s: float
    duration_s: float
    amplitude_hfov: float = 2.0
    """Peak yaw offset in horizontal fields of view; the sign picks the side (+ = right). At 2
    and the default pitch the target is out of the image for about the middle 35-55 % of the
    window (more or less as it sits nearer one side of the image); much below 1.5 it may stay
    in view."""

    def __post_init__(self) -> None:
        if not (self.start_s >= 0 and self.duration_s > 0):
            raise ValueError("yaw excursion needs start_s >= 0 and duration_s > 0")


@dataclass(frozen=True, slots=True)
class SceneSpec:
    """Everything that defines a synthetic sequence. Same spec, same bytes."""

    name: str
    seed: int
    modality: Modality = Modality.RGB
    width_px: int = 346
    height_px: int = 260
    fps: float = 30.0
    n_frames: int = 120
    target: TargetKind = TargetKind.CAR
    trajectory: TrajectorySpec = field(default_factory=TrajectorySpec)
    illumination: IlluminationSpec = field(default_factory=IlluminationSpec)
    occluders: bool = False
    ego_motion: EgoMotionSpec = field(default_factory=EgoMotionSpec)
    vibration: VibrationSpec = field(default_factory=VibrationSpec)
    leaves_view: bool = False
    gimbal_follow: bool = True
    auto_exposure: bool = False
    altitude_m: float = 35.0
    gimbal_pitch_rad: float = -math.radians(55.0)
    hfov_rad: float = math.radians(60.0)
    split: Split = Split.EVAL
    occlusions: tuple[OcclusionSpec, ...] = ()
    """Chosen full-occlusion windows (in addition to the ``occluders`` placed by rule)."""
    yaw_excursions: tuple[YawExcursionSpec, ...] = ()
    """Gimbal yaw excursions (in addition to ``leaves_view``)."""
    event_camera: bool = True
    """Whether the rig has an event camera: ``False`` renders and exports frames only (thermal
    cores usually fly alone). The defaults of the last three fields change nothing."""
    ground_style: GroundStyle = GroundStyle.FARMLAND
    """The land under the drone (:class:`~sim.world.GroundStyle`); the default changes nothing."""

    def __post_init__(self) -> None:
        if self.width_px < 16 or self.height_px < 16:
            raise ValueError("resolution too small")
        if self.n_frames < 2 or not self.fps > 0:
            raise ValueError("need n_frames >= 2 and fps > 0")
        if not -math.pi / 2 <= self.gimbal_pitch_rad < -math.radians(5):
            raise ValueError("gimbal_pitch_rad must look down (between -pi/2 and -5 deg)")
        if self.altitude_m <= 0:
            raise ValueError("altitude_m must be positive")

    @property
    def frame_period_us(self) -> float:
        return 1e6 / self.fps

    @property
    def duration_us(self) -> int:
        """From the first frame to the end of the last frame period."""
        return round(self.n_frames * self.frame_period_us)

    def frame_times_us(self) -> npt.NDArray[np.int64]:
        """Frame timestamps: ``round(k * 1e6 / fps)``, starting at 0, strictly increasing."""
        out: npt.NDArray[np.int64] = np.rint(
            np.arange(self.n_frames) * self.frame_period_us).astype(np.int64)
        return out


_STREAMS = {"ground": 0, "target": 1, "trajectory": 2, "occluders": 3, "illumination": 4,
            "vibration": 5, "ego": 6, "sensor_fpn": 7, "sensor_noise": 8, "esim": 9, "view": 10,
            "occlusions": 11}


def spec_rng(spec: SceneSpec, stream: str) -> np.random.Generator:
    """Independent generator for one purpose (``ground``, ``sensor_noise``, ``esim``, ...)."""
    return np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(_STREAMS[stream],)))


class GroundTruth(NamedTuple):
    box: BoxPx | None
    visible: bool
    target_ned_m: F64

@dataclass(frozen=True, slots=True, eq=False)
class RenderedView:
    """One rendered instant: modality radiance, event-camera luminance, camera and GT."""

    t_us: int
    radiance: F32
    luminance: F32
    camera: PosedCamera
    truth: TargetVisibility


class Scene:
    """Renders a :class:`SceneSpec`: radiance (HDR, linear), luminance and GT at any time."""

    def __init__(self, spec: SceneSpec) -> None:
        self.spec = spec
        self.intrinsics = Intrinsics.from_fov(spec.width_px, spec.height_px, spec.hfov_rad)
        self.ground: GroundTexture = make_ground(spec_rng(spec, "ground"), style=spec.ground_style)
        self.target_sprite, default_height = make_target(spec.target, spec_rng(spec, "target"))
        traj = spec.trajectory
        height = default_height if traj.height_m is None else traj.height_m
        speed = nominal_speed_m_s(spec.target) if traj.speed_m_s is None else traj.speed_m_s
        view_rng = spec_rng(spec, "view")
        self.view_heading_rad = float(view_rng.uniform(-math.pi, math.pi))
        ego_rng = spec_rng(spec, "ego")
        ego = spec.ego_motion
        if ego.kind is EgoMotionKind.FORWARD:
            v = 6.0 if ego.speed_m_s is None else ego.speed_m_s
            self._ego_velocity = v * np.array([math.cos(self.view_heading_rad),
                                               math.sin(self.view_heading_rad), 0.0])
        elif ego.kind is EgoMotionKind.DRIFT:
            v = 1.5 if ego.speed_m_s is None else ego.speed_m_s
            a = float(ego_rng.uniform(-math.pi, math.pi))
            self._ego_velocity = v * np.array([math.cos(a), math.sin(a), 0.0])
        else:
            self._ego_velocity = np.zeros(3)
        self._wander_amp = ego_rng.uniform(0.1, 0.35, size=3) * np.array([1.0, 1.0, 0.5])
        self._wander_f = ego_rng.uniform(0.1, 0.4, size=3)
        self._wander_ph = ego_rng.uniform(0, 2 * math.pi, size=3)
        duration_s = spec.duration_us * 1e-6
        self.trajectory: Trajectory = make_trajectory(
            traj.kind, spec_rng(spec, "trajectory"), speed_m_s=speed, duration_s=duration_s,
            height_m=height, velocity_ne_m_s=(float(self._ego_velocity[0]),
                                              float(self._ego_velocity[1])),
            bob_m=0.3 if spec.target is TargetKind.QUADROTOR else 0.0,
        )
        d = spec.altitude_m / math.tan(-spec.gimbal_pitch_rad)
        self._vehicle_base = np.array([-d * math.cos(self.view_heading_rad),
                                       -d * math.sin(self.view_heading_rad), -spec.altitude_m])
        vib = spec.vibration
        self.vibration = (Vibration.random(spec_rng(spec, "vibration"), vib.amplitude_rad,
                                           vib.min_freq_hz, vib.max_freq_hz)
                          if vib.amplitude_rad > 0 else Vibration.none())
        self.illumination = Illumination(spec.illumination, spec.width_px, spec.height_px, 0,
                                         spec.duration_us, spec_rng(spec, "illumination"))
        self.occluders: tuple[Placed, ...] = (
            self._place_occluders(spec_rng(spec, "occluders")) if spec.occluders else ())
        if spec.occlusions:
            occ_rng = spec_rng(spec, "occlusions")
            self.occluders += tuple(self._place_occlusion(o, occ_rng) for o in spec.occlusions)

    # ---------------------------------------------------------------- poses

    def vehicle_pose_at(self, t_us: int) -> VehiclePose:
        t = t_us * 1e-6
        wander = self._wander_amp * np.sin(2 * math.pi * self._wander_f * t + self._wander_ph)
        p = self._vehicle_base + self._ego_velocity * t + wander
        pitch = -0.08 if self.spec.ego_motion.kind is EgoMotionKind.FORWARD else 0.0
        return VehiclePose(float(p[0]), float(p[1]), float(p[2]), self.view_heading_rad, pitch,
                           0.0)

    def gimbal_at(self, t_us: int) -> GimbalAttitude:
        """The default gimbal program (see the module docstring)."""
        spec = self.spec
        vehicle = self.vehicle_pose_at(t_us)
        if spec.gimbal_follow:
            aim = self.trajectory.position_ned_m(t_us * 1e-6 - 0.5)
            d = aim - vehicle.position_ned_m
            yaw = math.atan2(d[1], d[0]) - vehicle.yaw_rad
            pitch = -math.atan2(d[2], math.hypot(d[0], d[1]))
            pitch = min(pitch, -math.radians(20.0))
        else:
            yaw, pitch = 0.0, spec.gimbal_pitch_rad
        if spec.leaves_view:
            s = t_us / spec.duration_us
            yaw += 2.0 * (self.intrinsics.hfov_rad / 2.0) * math.sin(math.pi * s) ** 2
        for ex in spec.yaw_excursions:
            u = (t_us * 1e-6 - ex.start_s) / ex.duration_s
            if 0.0 < u < 1.0:
                yaw += ex.amplitude_hfov * self.intrinsics.hfov_rad * math.sin(math.pi * u) ** 2
        return GimbalAttitude(pitch, yaw, 0.0)

    def camera_at(self, t_us: int, gimbal: GimbalAttitude | None = None) -> PosedCamera:
        g = self.gimbal_at(t_us) if gimbal is None else gimbal
        return posed_camera(self.intrinsics, self.vehicle_pose_at(t_us), g,
                            self.vibration.at(t_us * 1e-6))

    def target_placed_at(self, t_us: int) -> Placed:
        t = t_us * 1e-6
        return Placed(self.target_sprite, self.trajectory.position_ned_m(t),
                      self.trajectory.heading_rad(t))

    def _place_occluders(self, rng: np.random.Generator) -> tuple[Placed, ...]:
        """Put canopies/roofs on the line of sight to the target where it moves fastest in
        20-45 % of the run, then in 60-85 % if the target is then well clear of the first."""
        spec = self.spec
        tgt_h = -float(self.trajectory.position_ned_m(0.0)[2])
        tall = spec.target is TargetKind.QUADROTOR or tgt_h > 5.0
        size = (1.3 * self.target_sprite.length_m + 1.0) * float(rng.uniform(1.0, 1.2))
        if tall:
            size = max(size, 4.0)
        out: list[Placed] = []

        def rel_speed(frac: float) -> float:
            v = self.trajectory.velocity_ned_m_s(frac * spec.duration_us * 1e-6)
            return float(np.linalg.norm(v[:2] - self._ego_velocity[:2]))

        # where the target moves fastest within each window (short, clean occlusions)
        first = max(np.linspace(0.2, 0.45, 6), key=rel_speed)
        later = sorted(np.linspace(0.6, 0.85, 6), key=rel_speed, reverse=True)
        for frac in (first, *later):
            t_us = round(float(frac) * spec.duration_us)
            p = self.trajectory.position_ned_m(t_us * 1e-6)
            if out and (len(out) == 2 or np.linalg.norm(p[:2] - out[0].position_ned_m[:2])
                        < 2.5 * size):
                continue
            c = self.camera_at(t_us).position_ned_m
            kind = OccluderKind.BUILDING if tall or rng.random() < 0.3 else OccluderKind.TREE
            h_occ = tgt_h + float(rng.uniform(4.0, 8.0) if not tall else rng.uniform(3.0, 6.0))
            lam = (-h_occ - c[2]) / (p[2] - c[2])
            q = c + lam * (p - c)
            sprite = make_occluder(kind, size, rng)
            out.append(Placed(sprite, np.array([q[0], q[1], -h_occ]),
                              float(rng.uniform(-math.pi, math.pi))))
        return tuple(out)

    def _place_occlusion(self, occ: OcclusionSpec, rng: np.random.Generator) -> Placed:
        """An elongated occluder that hides the target during ``occ``'s window.

        The occluder lies in a horizontal plane at a height drawn for its kind. The line of sight
        from the camera centre to the target's reference point meets that plane in a curve
        ``q(t)``; the occluder runs along the chord ``q(start) -> q(end)`` (so the target's centre
        crosses its ends at about the window's ends, when half of it is hidden) and is wide
        enough to hold the curve's deviation from the chord plus the target's silhouette scaled
        onto the plane, with a seeded margin (a cloud bank 2.5 times that). A target too slow to
        cross its own size in the window gets an occluder of at least 1.2 silhouettes: the window
        then grows accordingly. The track must not pass under the occluder again outside the
        window (choose trajectories that do not turn back: an ellipse lap, forward flight).
        """
        ts = np.linspace(occ.start_s, occ.start_s + occ.duration_s, 25)
        p = np.array([self.trajectory.position_ned_m(float(t)) for t in ts])
        c = np.array([self.vehicle_pose_at(round(float(t) * 1e6)).position_ned_m for t in ts])
        tgt_h = float(-p[:, 2].min())
        cam_h = float(-c[:, 2].max())
        if occ.kind is OccluderKind.CLOUD:
            h_occ = tgt_h + float(rng.uniform(0.35, 0.55)) * (cam_h - tgt_h)
        elif occ.kind is OccluderKind.TREE_LINE:
            h_occ = tgt_h + float(rng.uniform(3.0, 6.0))
        else:
            h_occ = tgt_h + float(rng.uniform(4.0, 8.0))
        h_occ = min(h_occ, tgt_h + 0.7 * (cam_h - tgt_h))
        lam = (-h_occ - c[:, 2]) / (p[:, 2] - c[:, 2])
        q = (c + lam[:, None] * (p - c))[:, :2]
        chord = q[-1] - q[0]
        length = float(np.linalg.norm(chord))
        d = chord / length if length > 1e-6 else np.array([1.0, 0.0])
        n = np.array([-d[1], d[0]])
        dev = (q - q[0]) @ n
        sprite = self.target_sprite
        silhouette = float(lam.max()) * math.hypot(sprite.length_m, sprite.width_m)
        length = max(length, 1.2 * silhouette)
        width = 2.0 * float(np.abs(dev - dev.mean()).max()) + silhouette + float(
            lam.max() * rng.uniform(0.5, 1.5))
        if occ.kind is OccluderKind.CLOUD:
            width *= 2.5  # a bank, wide across the track (its length still sets the window)
        centre = (q[0] + q[-1]) / 2.0 + n * float(dev.mean())
        placed_sprite = make_band_occluder(occ.kind, length, width, rng)
        return Placed(placed_sprite, np.array([centre[0], centre[1], -h_occ]),
                      math.atan2(d[1], d[0]))

    # ---------------------------------------------------------------- rendering

    def _ground(self, cam: PosedCamera, channel: str) -> F32:
        spec = self.spec
        w, h = spec.width_px, spec.height_px
        g = self.ground
        h_pix_from_ground = cam.ground_homography()
        h0 = h_pix_from_ground @ g.ground_from_texel(0)
        centre = np.linalg.inv(h0) @ np.array([self.intrinsics.cx, self.intrinsics.cy, 1.0])
        ratio = texels_per_px(h0, centre[0] / centre[2], centre[1] / centre[2])
        levels = {"bgr": g.bgr_levels, "gray": g.gray_levels, "thermal": g.thermal_levels}[channel]
        lv = int(min(max(math.floor(math.log2(max(ratio, 1e-9)) + 0.5), 0), len(levels) - 1))
        hl = h_pix_from_ground @ g.ground_from_texel(lv)
        img = np.asarray(cv2.warpPerspective(levels[lv], hl, (w, h), flags=cv2.INTER_LINEAR,
                                             borderMode=cv2.BORDER_REFLECT_101),
                         dtype=np.float32)
        # sky where the pixel ray does not point down
        k_inv = np.linalg.inv(self.intrinsics.matrix)
        row_z = (cam.rotation_ned_from_cam @ k_inv)[2]  # ray_z(u, v) = a u + b v + c
        corners = [row_z @ np.array([u, v, 1.0]) for u in (0, w - 1) for v in (0, h - 1)]
        if min(corners) < 0.05:
            uu = np.arange(w, dtype=np.float32)[None, :]
            vv = np.arange(h, dtype=np.float32)[:, None]
            rz = row_z[0] * uu + row_z[1] * vv + row_z[2]
            sky = rz < 0.05
            img[sky] = _SKY_THERMAL if channel == "thermal" else _SKY_VISIBLE
        return img

    def _composite(
        self, img: F32, cam: PosedCamera, channel: str, t_us: int,
    ) -> TargetVisibility:
        """Draw target and occluders over ``img`` (in place) and compute the GT visibility."""
        spec = self.spec
        return composite(img, cam, channel, self.target_placed_at(t_us), self.occluders,
                         spec.width_px, spec.height_px)
    def _channel(self) -> str:
        return {Modality.RGB: "bgr", Modality.GRAY: "gray", Modality.IR: "thermal"}[
            self.spec.modality]

    def _render_channel(
        self, t_us: int, gimbal: GimbalAttitude | None, channel: str,
    ) -> tuple[F32, PosedCamera, TargetVisibility]:
        cam = self.camera_at(t_us, gimbal)
        img = self._ground(cam, channel)
        truth = self._composite(img, cam, channel, t_us)
        if channel != "thermal":
            img = self.illumination.apply(img, t_us)
        return img, cam, truth

    def luminance_at(self, t_us: int, gimbal: GimbalAttitude | None = None) -> F32:
        """Illuminated HDR luminance (HxW float32) that the event camera sees (all modalities)."""
        return self._render_channel(t_us, gimbal, "gray")[0]

    def radiance_at(self, t_us: int, gimbal: GimbalAttitude | None = None) -> F32:
        """HDR radiance for the frame camera: HxWx3 BGR (RGB), HxW (gray, IR thermal)."""
        return self._render_channel(t_us, gimbal, self._channel())[0]

    def visibility_at(self, t_us: int, gimbal: GimbalAttitude | None = None) -> TargetVisibility:
        """Ground-truth details (cheap: only the sprites are warped)."""
        spec = self.spec
        cam = self.camera_at(t_us, gimbal)
        scratch = np.zeros((spec.height_px, spec.width_px), np.float32)
        return self._composite(scratch, cam, "gray", t_us)

    def ground_truth_at(self, t_us: int, gimbal: GimbalAttitude | None = None) -> GroundTruth:
        """``(box | None, visible, target_ned_m)`` at ``t_us`` (see the module docstring)."""
        v = self.visibility_at(t_us, gimbal)
        return GroundTruth(v.box, v.visible, v.target_ned_m)

    def render(self, t_us: int, gimbal: GimbalAttitude | None = None) -> RenderedView:
        """Radiance, event luminance, camera and GT at ``t_us`` in one call."""
        rad, cam, truth = self._render_channel(t_us, gimbal, self._channel())
        gray = self.spec.modality is Modality.GRAY
        lum = rad if gray else self._render_channel(t_us, gimbal, "gray")[0]
        return RenderedView(t_us, rad, lum, cam, truth)
