"""Named suites of scene specs (fixed seeds): ``smoke``, ``hdr-dev`` (eval), ``hdr-val`` (the
hdr-dev scenarios at other seeds, for choosing settings), ``hdr-check`` (the same scenarios at a
third seed set, to check a choice made on hdr-val) and ``hdr-train``.

``hdr-dev``, ``hdr-val`` + ``hdr-check`` and ``hdr-train`` use disjoint seed ranges (1..99,
101..299 and 1000+),
346x260 (DAVIS346-like) at 30 fps, 120 frames (4 s) per sequence.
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
    SceneSpec,
    Split,
    TrajectorySpec,
    VibrationSpec,
)
from sim.world import TargetKind, TrajectoryKind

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


def _spec(name: str, seed: int, split: Split, program: str, target: TargetKind, *,
          modality: Modality = Modality.RGB, n_frames: int = _N, width: int = _W,
          height: int = _H, **kw: object) -> SceneSpec:
    return SceneSpec(name=name, seed=seed, modality=modality, width_px=width, height_px=height,
                     n_frames=n_frames, target=target, illumination=_HARSH[program],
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


SUITES: dict[str, Callable[[], list[SceneSpec]]] = {
    "smoke": _smoke,
    "hdr-dev": _dev,
    "hdr-val": _val,
    "hdr-check": _check,
    "hdr-train": _train,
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
