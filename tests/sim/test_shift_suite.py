"""The distribution-shift suite (``hdr-shift``): new targets, grounds and light programs, and that
nothing of the training and tuning suites uses them."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from sim import MID_GREY, Illumination, IlluminationProgram, IlluminationSpec, Scene, TargetKind, suite_specs
from sim.world import GroundStyle, make_ground, make_target

NEW_TARGETS = {TargetKind.TRUCK, TargetKind.CYCLIST}
NEW_GROUNDS = {GroundStyle.ARID, GroundStyle.SNOW}
NEW_LIGHT = {IlluminationProgram.PULSE, IlluminationProgram.CLOUD_SHADOWS}
SEEN = ("hdr-train", "hdr-dev", "hdr-val", "hdr-check", "longterm-dev", "longterm-check", "smoke")


def test_training_and_tuning_suites_never_use_the_shift_factors() -> None:
    for name in SEEN:
        for spec in suite_specs(name):
            assert spec.target not in NEW_TARGETS, spec.name
            assert spec.ground_style is GroundStyle.FARMLAND, spec.name
            assert spec.illumination.program not in NEW_LIGHT, spec.name


def test_every_shift_sequence_has_a_new_target_and_a_new_ground_or_light() -> None:
    specs = suite_specs("hdr-shift")
    assert len(specs) == 16 and len({s.seed for s in specs}) == 16
    seen_seeds = {s.seed for name in SEEN for s in suite_specs(name)}
    for s in specs:
        assert s.seed not in seen_seeds
        assert s.target in NEW_TARGETS
        assert s.ground_style in NEW_GROUNDS or s.illumination.program in NEW_LIGHT, s.name
    assert {s.target for s in specs} == NEW_TARGETS
    assert {s.ground_style for s in specs} >= NEW_GROUNDS
    assert {s.illumination.program for s in specs} >= NEW_LIGHT


@pytest.mark.parametrize(("kind", "aspect"), [(TargetKind.TRUCK, 9.0 / 2.5), (TargetKind.CYCLIST, 1.8 / 0.6)])
def test_new_targets_are_long_shapes_with_a_thermal_signature(kind: TargetKind, aspect: float) -> None:
    sprite, height = make_target(kind, np.random.default_rng(0))
    assert sprite.length_m / sprite.width_m == pytest.approx(aspect)
    cover = sprite.alpha > 0.5
    assert 0.3 < cover.mean() <= 1.0
    assert sprite.thermal[cover].max() > sprite.thermal[cover].min() + 0.2  # an engine / a rider
    assert height > 0.0


def test_ground_styles_differ_in_colour_and_texture_with_the_same_layout() -> None:
    grounds = {st: make_ground(np.random.default_rng(3), size_px=256, size_m=64.0, style=st)
               for st in GroundStyle}
    bgr = {st: g.bgr_levels[0] for st, g in grounds.items()}
    for st, img in bgr.items():  # every style is metered to the same mean
        assert float(grounds[st].gray_levels[0].mean()) == pytest.approx(MID_GREY, rel=0.02)
        assert img.shape == (256, 256, 3)
    assert np.abs(bgr[GroundStyle.ARID] - bgr[GroundStyle.FARMLAND]).mean() > 0.02
    # fine texture (median high-pass magnitude relative to the level): snow < arid < farmland
    fine = {}
    for st, g in grounds.items():
        img = g.gray_levels[0]
        fine[st] = float(np.median(np.abs(img - cv2.GaussianBlur(img, (0, 0), 2))) / img.mean())
    assert fine[GroundStyle.SNOW] < fine[GroundStyle.ARID] < fine[GroundStyle.FARMLAND]


def test_pulse_swings_between_its_gains_and_clouds_shade_part_of_the_image() -> None:
    pulse = Illumination(IlluminationSpec(IlluminationProgram.PULSE, gain_start=0.05, gain_end=2.5,
                                          pulse_hz=1.0), 8, 8, 0, 4 * 10**6, np.random.default_rng(0))
    g = np.array([pulse.global_gain(t) for t in range(0, 2_000_000, 10_000)])
    assert g.min() == pytest.approx(0.05, rel=0.05) and g.max() == pytest.approx(2.5, rel=0.05)
    assert np.all(g >= 0.05 - 1e-9) and np.all(g <= 2.5 + 1e-9)
    clouds = Illumination(IlluminationSpec(IlluminationProgram.CLOUD_SHADOWS, shadow_gain=0.1), 96, 64, 0,
                          10**6, np.random.default_rng(1))
    flat = np.full((64, 96), MID_GREY, np.float32)
    a, b = clouds.apply(flat, 0), clouds.apply(flat, 10**6)
    shaded = a < 0.5 * MID_GREY
    assert 0.1 < shaded.mean() < 0.9  # part of the view in shade
    assert a.min() == pytest.approx(0.1 * MID_GREY, rel=0.1) and a.max() == pytest.approx(MID_GREY, rel=0.01)
    assert np.abs(a - b).mean() > 0.01  # the shadows drift


def test_a_shift_scene_renders_its_target() -> None:
    spec = next(s for s in suite_specs("hdr-shift") if s.name == "shift-01-truck-arid")
    scene = Scene(spec)
    v = scene.visibility_at(0)
    assert v.box is not None and max(v.box.w, v.box.h) / min(v.box.w, v.box.h) > 1.5
    assert math.isfinite(float(scene.render(0).luminance.mean()))
