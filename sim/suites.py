"""Named suites of scene specs (fixed seeds): ``smoke``, ``hdr-dev`` (eval), ``hdr-val`` (the
hdr-dev scenarios at other seeds, for choosing settings), ``hdr-check`` (the same scenarios at a
third seed set, to check a choice made on hdr-val), ``hdr-train``, and the long-term pair
``longterm-dev`` (choose settings here) / ``longterm-check`` (the same scenarios at other seeds,
for reporting only).

``hdr-shift`` is the distribution-shift suite: targets (a lorry, a cyclist), grounds (arid, snow)
and light programs (pulse, cloud shadows) that no training or tuning suite has; report on it,
never choose on it (seeds 5001..5016).

``hdr-dev``, ``hdr-val`` + ``hdr-check`` and ``hdr-train`` use disjoint seed ranges (1..99,
101..299 and 1000+),
346x260 (DAVIS346-like) at 30 fps, 120 frames (4 s) per sequence. ``longterm-dev`` and
``longterm-check`` use seeds 3001..3010 and 3101..3110, 346x260 at 30 fps, 180-300 frames.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from perception.types import Modality
from sim.illumination import IlluminationProgram as P
from sim.illumination import IlluminationSpec
from sim.scene import (
    EgoMotionKind,
    EgoMotionSpec,
    OcclusionSpec,
    SceneSpec,
    Split,
    TrajectorySpec,
    VibrationSpec,
    YawExcursionSpec,
)
from sim.world import GroundStyle, OccluderKind, TargetKind, TrajectoryKind

__all__ = ["SUITES", "suite_names", "suite_specs"]

_W, _H, _N = 346, 260, 120

# (program, gain_start, gain_end, contrast_start, contrast_end): the seed A protocol + ours
_HARSH: dict[str, IlluminationSpec] = {
    "normal": IlluminationSpec(),
    "lin-dark-up": IlluminationSpec(P.LUMINANCE_LINEAR, gain_start=0.02, gain_end=1.0),
    "lin-bright-down": IlluminationSpec(P.LUMINANCE_LINEAR, gain_start=12.0, gain_end=1.0),
    "quad-dusk": IlluminationSpec(P.LUMINANCE_QUADRATIC, gain_start=1.0, gain_end=0.01),
    "exp-dawn": IlluminationSpec(P.LUMINANCE_EXPONENTIAL, gain_start=0.01, gain_end=3.0),
    "exp-overexpose": IlluminationSpec(P.LUMINANCE_EXPONENTIAL, gain_start=1.0, gain_end=30.0),
    "contrast-fade": IlluminationSpec(P.CONTRAST_LINEAR, gain_start=0.1, gain_end=0.6,
                                      contrast_start=1.0, contrast_end=0.3),
    "contrast-boost": IlluminationSpec(P.CONTRAST_LINEAR, gain_start=4.0, gain_end=1.5,
                                       contrast_start=0.4, contrast_end=1.6),
    "tunnel": IlluminationSpec(P.TUNNEL, tunnel_gain=0.01, direction_rad=math.pi / 2),
    "shadows": IlluminationSpec(P.SHADOW_BANDS, shadow_gain=0.06, direction_rad=0.4),
    "glare": IlluminationSpec(P.GLARE, glare_peak=60.0),
    "flicker": IlluminationSpec(P.FLICKER, flicker_hz=100.0, flicker_depth=0.12),
}


_SHIFT_LIGHT: dict[str, IlluminationSpec] = {
    "pulse": IlluminationSpec(P.PULSE, gain_start=0.05, gain_end=2.5, pulse_hz=0.6),
    "pulse-fast": IlluminationSpec(P.PULSE, gain_start=0.1, gain_end=4.0, pulse_hz=1.5),
    "pulse-dark": IlluminationSpec(P.PULSE, gain_start=0.01, gain_end=1.0, pulse_hz=0.4),
    "clouds": IlluminationSpec(P.CLOUD_SHADOWS, shadow_gain=0.12, direction_rad=0.7),
    "clouds-deep": IlluminationSpec(P.CLOUD_SHADOWS, shadow_gain=0.03, direction_rad=2.2),
}
"""Light programs of the ``hdr-shift`` suite only (kept out of ``_HARSH``, which the training
suite cycles through)."""


def _spec(name: str, seed: int, split: Split, program: str, target: TargetKind, *,
          modality: Modality = Modality.RGB, n_frames: int = _N, width: int = _W,
          height: int = _H, **kw: object) -> SceneSpec:
    light = _HARSH[program] if program in _HARSH else _SHIFT_LIGHT[program]
    return SceneSpec(name=name, seed=seed, modality=modality, width_px=width, height_px=height,
                     n_frames=n_frames, target=target, illumination=light,
                     split=split, **kw)  # type: ignore[arg-type]


def _smoke() -> list[SceneSpec]:
    e = Split.EVAL
    return [
        _spec("smoke-normal-car", 7, e, "normal", TargetKind.CAR, n_frames=30, width=160,
              height=120),
        _spec("smoke-expdawn-quad-gray", 8, e, "exp-dawn", TargetKind.QUADROTOR,
              modality=Modality.GRAY, n_frames=30, width=160, height=120),
    ]


_FWD = EgoMotionSpec(EgoMotionKind.FORWARD)
_DRIFT = EgoMotionSpec(EgoMotionKind.DRIFT)
_VIB = VibrationSpec(amplitude_rad=0.0008)


def _dev_like(prefix: str, seed0: int) -> list[SceneSpec]:
    """The 16 hdr-dev scenarios (illumination program x target x modality x motion), seeds
    ``seed0 + 1 .. seed0 + 16``."""
    e = Split.EVAL
    c, p, q, hb = TargetKind.CAR, TargetKind.PERSON, TargetKind.QUADROTOR, TargetKind.HOT_BLOB
    g, ir = Modality.GRAY, Modality.IR
    return [
        _spec(f"{prefix}-01-normal-car", seed0 + 1, e, "normal", c),
        _spec(f"{prefix}-02-lindark-car", seed0 + 2, e, "lin-dark-up", c, ego_motion=_DRIFT),
        _spec(f"{prefix}-03-linbright-person", seed0 + 3, e, "lin-bright-down", p, altitude_m=20.0),
        _spec(f"{prefix}-04-quaddusk-quad", seed0 + 4, e, "quad-dusk", q, vibration=_VIB),
        _spec(f"{prefix}-05-expdawn-car-gray", seed0 + 5, e, "exp-dawn", c, modality=g, occluders=True),
        _spec(f"{prefix}-06-expover-car", seed0 + 6, e, "exp-overexpose", c, ego_motion=_FWD),
        _spec(f"{prefix}-07-contrastfade-person", seed0 + 7, e, "contrast-fade", p, altitude_m=20.0),
        _spec(f"{prefix}-08-contrastboost-quad-gray", seed0 + 8, e, "contrast-boost", q, modality=g),
        _spec(f"{prefix}-09-tunnel-car", seed0 + 9, e, "tunnel", c, ego_motion=_FWD, auto_exposure=True),
        _spec(f"{prefix}-10-shadows-person-gray", seed0 + 10, e, "shadows", p, modality=g, altitude_m=20.0,
              ego_motion=_DRIFT),
        _spec(f"{prefix}-11-glare-quad", seed0 + 11, e, "glare", q, auto_exposure=True, vibration=_VIB),
        _spec(f"{prefix}-12-flicker-car", seed0 + 12, e, "flicker", c,
              trajectory=TrajectorySpec(TrajectoryKind.ELLIPSE)),
        _spec(f"{prefix}-13-ir-hotblob", seed0 + 13, e, "normal", hb, modality=ir, vibration=_VIB,
              altitude_m=25.0),
        _spec(f"{prefix}-14-ir-quad-leaves", seed0 + 14, e, "normal", q, modality=ir, leaves_view=True),
        _spec(f"{prefix}-15-leaves-car-occ", seed0 + 15, e, "lin-dark-up", c, leaves_view=True,
              occluders=True),
        _spec(f"{prefix}-16-ir-car-occ", seed0 + 16, e, "normal", c, modality=ir, occluders=True,
              ego_motion=_DRIFT),
    ]


def _dev() -> list[SceneSpec]:
    return _dev_like("dev", 0)


def _val() -> list[SceneSpec]:
    """Validation: the hdr-dev scenarios at two other seed sets (101-116, 201-216), for choosing
    tracker settings without looking at hdr-dev, whose 16 sequences report the targets."""
    return _dev_like("val", 100) + _dev_like("val2", 200)


def _check() -> list[SceneSpec]:
    """A third seed set of the hdr-dev scenarios (251-266). Render it once a setting has been chosen
    on hdr-val, to see whether the choice holds on seeds nobody looked at; never choose on it."""
    return _dev_like("check", 250)


def _train() -> list[SceneSpec]:
    tr = Split.TRAIN
    targets = [TargetKind.CAR, TargetKind.PERSON, TargetKind.QUADROTOR, TargetKind.CAR]
    programs = list(_HARSH)
    modalities = [Modality.RGB, Modality.RGB, Modality.GRAY, Modality.RGB, Modality.IR]
    egos = [EgoMotionSpec(), _DRIFT, EgoMotionSpec(), _FWD]
    out: list[SceneSpec] = []
    for i in range(24):
        target = targets[i % len(targets)]
        mod = modalities[i % len(modalities)]
        if mod is Modality.IR and i % 2:
            target = TargetKind.HOT_BLOB
        program = programs[i % len(programs)] if mod is not Modality.IR else "normal"
        out.append(_spec(
            f"train-{i:02d}-{program}-{target}-{mod}", 1000 + i, tr, program, target,
            modality=mod, ego_motion=egos[i % len(egos)], occluders=i % 3 == 0,
            leaves_view=i % 7 == 3, vibration=_VIB if i % 4 == 1 else VibrationSpec(),
            auto_exposure=i % 5 == 2,
            altitude_m=20.0 if target is TargetKind.PERSON else 35.0,
        ))
    return out


def _shift() -> list[SceneSpec]:
    """The distribution-shift suite (seeds 5001-5016): every sequence has a target kind and a
    ground or light program that ``hdr-train``, ``hdr-dev``/``-val``/``-check`` and the long-term
    suites never use (a lorry or a cyclist; arid or snowy land; a pulsing or cloud-shadowed sun),
    so a tracker tuned on those suites meets it as new. Report on it; never choose on it."""
    e = Split.EVAL
    t, cy = TargetKind.TRUCK, TargetKind.CYCLIST
    g, ir = Modality.GRAY, Modality.IR
    arid, snow, farm = GroundStyle.ARID, GroundStyle.SNOW, GroundStyle.FARMLAND
    return [
        _spec("shift-01-truck-arid", 5001, e, "normal", t, ground_style=arid),
        _spec("shift-02-truck-snow-pulse", 5002, e, "pulse", t, ground_style=snow),
        _spec("shift-03-cyclist-arid-clouds", 5003, e, "clouds", cy, ground_style=arid, altitude_m=20.0),
        _spec("shift-04-cyclist-snow-gray", 5004, e, "normal", cy, modality=g, ground_style=snow,
              altitude_m=20.0),
        _spec("shift-05-truck-clouds-gray", 5005, e, "clouds", t, modality=g, ground_style=farm,
              ego_motion=_DRIFT),
        _spec("shift-06-cyclist-pulse-lap", 5006, e, "pulse", cy, ground_style=farm, altitude_m=20.0,
              trajectory=TrajectorySpec(TrajectoryKind.ELLIPSE)),
        _spec("shift-07-truck-arid-pulse-fwd", 5007, e, "pulse", t, ground_style=arid, ego_motion=_FWD,
              vibration=_VIB),
        _spec("shift-08-ir-cyclist-arid", 5008, e, "normal", cy, modality=ir, ground_style=arid,
              altitude_m=20.0),
        _spec("shift-09-ir-truck-snow", 5009, e, "clouds", t, modality=ir, ground_style=snow),
        _spec("shift-10-truck-snow-occ", 5010, e, "normal", t, ground_style=snow, occluders=True),
        _spec("shift-11-cyclist-snow-clouds", 5011, e, "clouds", cy, ground_style=snow, altitude_m=20.0,
              ego_motion=_DRIFT),
        _spec("shift-12-truck-pulsefast", 5012, e, "pulse-fast", t, ground_style=farm),
        _spec("shift-13-cyclist-arid-gray-vib", 5013, e, "normal", cy, modality=g, ground_style=arid,
              altitude_m=20.0, vibration=_VIB),
        _spec("shift-14-truck-arid-pulsedark", 5014, e, "pulse-dark", t, ground_style=arid),
        _spec("shift-15-cyclist-cloudsdeep-gray", 5015, e, "clouds-deep", cy, modality=g,
              ground_style=arid, altitude_m=20.0),
        _spec("shift-16-ir-cyclist-snow", 5016, e, "normal", cy, modality=ir, ground_style=snow,
              altitude_m=20.0),
    ]


_ELLIPSE = TrajectorySpec(TrajectoryKind.ELLIPSE)
_JOG = TrajectorySpec(TrajectoryKind.ELLIPSE, speed_m_s=3.0)
"""A person jogging a lap: at walking speed the lap is too small to pass behind anything."""
_SLOW = TrajectorySpec(speed_m_s=3.0)
"""Slower wander, so that in forward flight the target's ground track never turns back."""
_SHAKE = VibrationSpec(amplitude_rad=0.015, min_freq_hz=2.0, max_freq_hz=12.0)
"""Hard camera shake: ~4.5 px RMS per axis at 346 px (an undamped gimbal in gusts)."""
_SWAY = VibrationSpec(amplitude_rad=0.02, min_freq_hz=1.0, max_freq_hz=6.0)
"""Slower, larger sway: ~6 px RMS per axis."""
_MILD = VibrationSpec(amplitude_rad=0.003)


def _occ(start_s: float, duration_s: float, kind: OccluderKind) -> tuple[OcclusionSpec]:
    return (OcclusionSpec(start_s, duration_s, kind),)


def _yaw(start_s: float, duration_s: float, amplitude_hfov: float = 2.0) -> tuple[YawExcursionSpec]:
    return (YawExcursionSpec(start_s, duration_s, amplitude_hfov),)


def _longterm(prefix: str, seed0: int) -> list[SceneSpec]:
    """Ten long-term scenarios, seeds ``seed0 + 1 .. seed0 + 10``: every one loses the target at
    least once and gets it back, by (1) the view leaving the target (the slow ``leaves_view``
    sweep, gimbal yaw excursions of 1.5-3 s, up to ~190 deg/s), (2) a full occlusion of 0.5-3 s
    behind a long roof, a tree line or a cloud bank, (3) hard camera shake (``_SHAKE``,
    ``_SWAY``) on top. RGB, gray and thermal IR; three sequences have no event camera. The
    absences last about 0.5-3 s; every sequence starts with the target in view and has at least
    10 frames after its last return (tests check both).

    Static occluders sit on targets whose ground track does not come back under them in the run
    (ellipse laps, forward flight), so each occlusion window is the one asked for.
    """
    e = Split.EVAL
    c, p, q, hb = TargetKind.CAR, TargetKind.PERSON, TargetKind.QUADROTOR, TargetKind.HOT_BLOB
    g, ir = Modality.GRAY, Modality.IR
    b, tl, cl = OccluderKind.BUILDING, OccluderKind.TREE_LINE, OccluderKind.CLOUD
    return [
        _spec(f"{prefix}-01-leaves-car", seed0 + 1, e, "normal", c, n_frames=240,
              leaves_view=True),
        _spec(f"{prefix}-02-building-car", seed0 + 2, e, "shadows", c, n_frames=210,
              trajectory=_ELLIPSE, occlusions=_occ(2.5, 1.5, b), vibration=_MILD),
        _spec(f"{prefix}-03-treeline-person-noev", seed0 + 3, e, "normal", p, n_frames=240,
              altitude_m=20.0, trajectory=_JOG, occlusions=_occ(2.0, 2.5, tl),
              event_camera=False),
        _spec(f"{prefix}-04-cloud-quad-exit", seed0 + 4, e, "normal", q, n_frames=270,
              trajectory=_ELLIPSE, occlusions=_occ(2.0, 1.0, cl),
              yaw_excursions=_yaw(5.5, 1.5, -2.0)),
        _spec(f"{prefix}-05-shake-fastyaw-car", seed0 + 5, e, "normal", c, n_frames=240,
              ego_motion=_DRIFT, vibration=_SHAKE, yaw_excursions=_yaw(3.0, 1.5)),
        _spec(f"{prefix}-06-ir-hotblob-exit-noev", seed0 + 6, e, "normal", hb, modality=ir,
              n_frames=180, altitude_m=25.0, yaw_excursions=_yaw(1.5, 3.0, 2.5), vibration=_MILD,
              event_camera=False),
        _spec(f"{prefix}-07-ir-quad-building-shake", seed0 + 7, e, "normal", q, modality=ir,
              n_frames=240, trajectory=_ELLIPSE, occlusions=_occ(3.0, 2.0, b), vibration=_SHAKE),
        _spec(f"{prefix}-08-ir-car-treeline-exit-noev", seed0 + 8, e, "normal", c, modality=ir,
              n_frames=300, ego_motion=_FWD, trajectory=_SLOW, occlusions=_occ(2.0, 0.7, tl),
              yaw_excursions=_yaw(5.5, 2.5, -2.0), event_camera=False),
        _spec(f"{prefix}-09-gray-person-cloud-sway", seed0 + 9, e, "normal", p, modality=g,
              n_frames=240, altitude_m=20.0, trajectory=_JOG, occlusions=_occ(3.0, 1.5, cl),
              vibration=_SWAY),
        _spec(f"{prefix}-10-car-building-treeline", seed0 + 10, e, "normal", c, n_frames=300,
              ego_motion=_FWD, trajectory=_SLOW, vibration=_MILD,
              occlusions=(OcclusionSpec(2.0, 0.5, b), OcclusionSpec(4.5, 3.0, tl))),
    ]


def _longterm_dev() -> list[SceneSpec]:
    """The long-term scenarios at seeds 3001-3010: choose tracker settings on these."""
    return _longterm("ltdev", 3000)


def _longterm_check() -> list[SceneSpec]:
    """The same scenarios at seeds 3101-3110: render and report once a setting is chosen on
    ``longterm-dev``; never choose on it."""
    return _longterm("ltcheck", 3100)


SUITES: dict[str, Callable[[], list[SceneSpec]]] = {
    "smoke": _smoke,
    "hdr-dev": _dev,
    "hdr-val": _val,
    "hdr-check": _check,
    "hdr-train": _train,
    "hdr-shift": _shift,
    "longterm-dev": _longterm_dev,
    "longterm-check": _longterm_check,
}
"""Suite name -> factory of its specs (built on demand; nothing is rendered here)."""


def suite_names() -> list[str]:
    return sorted(SUITES)


def suite_specs(name: str) -> list[SceneSpec]:
    """The specs of suite ``name``; ``KeyError`` listing the known names otherwise."""
    try:
        factory = SUITES[name]
    except KeyError:
        raise KeyError(f"unknown suite {name!r}; known: {', '.join(suite_names())}") from None
    return factory()
