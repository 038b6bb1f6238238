"""Tracker specs on the command line (``NAME`` or ``NAME:key=value,...``) and in the TOML config
(``[tracker.options]``): one typed, validated decoder; the registry presets."""

from __future__ import annotations

import dataclasses
import math

import pytest

from flightsvc.trackers import (
    PRESETS,
    TRACKERS,
    TrackerOptionError,
    effective_tracker_options,
    format_tracker_spec,
    make_tracker,
    parse_tracker_spec,
    preset_config,
    tracker_config,
    tracker_options,
)
from perception.tracking.fusion import FusionConfig, FusionTracker, OptionError, Range
from perception.tracking.opencv import OpenCVTracker

# Captured from the registry before the options became typed (commit 5d0cd87:
# ``dataclasses.asdict(TRACKERS[name]().config)`` for every fusion entry): the presets must stay the
# same trackers with the same settings.
_TODAY_BASE = {
    "mode": "combined", "frame_weight": 0.3, "crop_px": 64, "padding": 2.0, "min_window_px": 0.0,
    "sigma_factor": 0.1, "lam": 0.0001, "interp": 0.014, "num_scales": 3, "scale_step": 1.0275,
    "scale_penalty": 0.9925, "scale_interval": 3, "aspect_step": 1.0, "scale_schedule": "alternate",
    "min_peak": 0.15, "min_psr": 4.0, "update_ratio": 0.7, "ir_events": False, "fusion": "responses",
    "box_refine": True, "box_rate": 0.6, "box_max_step": 0.1, "box_max_shift": 0.05,
    "box_centre_authority": 0.2, "box_authority": 0.1, "box_aspect_authority": 0.5,
    "box_aspect_probe": 0.2, "box_aspect_gain": 0.3, "num_bins": 5, "seed": 0,
}
_FEATURES = {"fusion": "features"}
TODAY_PRESETS: dict[str, tuple[dict[str, object], bool]] = {
    # name: (FusionConfig as a dict, whether the built tracker has the box net)
    "fusion": (_TODAY_BASE, True),
    "fusion-star": ({**_TODAY_BASE, **_FEATURES, "mode": "combined*"}, True),
    "frames": ({**_TODAY_BASE, **_FEATURES, "mode": "frames"}, True),
    "events": ({**_TODAY_BASE, **_FEATURES, "mode": "events"}, False),
    "fusion-random": (_TODAY_BASE, False),
    "fusion-star-random": ({**_TODAY_BASE, **_FEATURES, "mode": "combined*"}, False),
    "frames-random": ({**_TODAY_BASE, **_FEATURES, "mode": "frames"}, False),
    "events-random": ({**_TODAY_BASE, **_FEATURES, "mode": "events"}, False),
}
TODAY_OPENCV = {"csrt": "opencv-csrt", "kcf": "opencv-kcf"}


def test_presets_are_todays_trackers() -> None:
    assert set(PRESETS) == set(TODAY_PRESETS) | set(TODAY_OPENCV) == set(TRACKERS)
    for name, (expected, has_box_net) in TODAY_PRESETS.items():
        assert dataclasses.asdict(preset_config(name)) == expected, name
        assert preset_config(name) == FusionConfig(**expected)  # type: ignore[arg-type]
        tracker = make_tracker(name)
        assert isinstance(tracker, FusionTracker) and tracker.config == preset_config(name)
        assert (tracker.box_net is not None) == has_box_net, name
    for name, label in TODAY_OPENCV.items():
        tracker = make_tracker(name)
        assert isinstance(tracker, OpenCVTracker) and tracker.name == label


def test_spec_options_reach_the_fusion_config() -> None:
    assert parse_tracker_spec("csrt") == ("csrt", {})
    name, options = parse_tracker_spec("fusion-random:fusion=responses,interp=0.02,crop_px=96")
    assert (name, options) == ("fusion-random", {"fusion": "responses", "interp": 0.02, "crop_px": 96})
    tracker = make_tracker("fusion-random:fusion=responses,interp=0.02")
    assert isinstance(tracker, FusionTracker)
    assert tracker.config.fusion == "responses"
    assert tracker.config.interp == 0.02
    assert tracker.config.mode == "combined"
    assert TRACKERS["frames-random"](interp=0.05).config.interp == 0.05  # type: ignore[attr-defined]


def test_boolean_options_are_booleans() -> None:
    """``false`` must turn a flag off (a non-empty string would be truthy)."""
    assert parse_tracker_spec("fusion:ir_events=false,box_refine=True")[1] == {
        "ir_events": False, "box_refine": True}
    tracker = make_tracker("fusion:ir_events=false")
    assert isinstance(tracker, FusionTracker) and tracker.config.ir_events is False


def test_cli_strings_and_toml_values_go_through_one_decoder() -> None:
    typed = tracker_config("frames", {"interp": 0.02, "crop_px": 96, "scale_schedule": "full",
                                      "box_refine": False})
    from_strings = tracker_config("frames", {"interp": "0.02", "crop_px": "96", "scale_schedule": "full",
                                             "box_refine": "false"}, strings=True)
    assert typed == from_strings == make_tracker("frames-random:interp=0.02,crop_px=96,"
                                                 "scale_schedule=full,box_refine=false").config  # type: ignore[attr-defined]
    assert typed.mode == "frames" and typed.fusion == "features"  # the preset's, under the options
    # a TOML integer is a fine number; the value is stored as the field's type
    assert tracker_options("fusion", {"interp": 1, "min_psr": 5})["interp"] == 1.0
    assert isinstance(tracker_options("fusion", {"min_psr": 5})["min_psr"], float)
    # options given to make_tracker (a TOML table) go over the spec's
    tracker = make_tracker("fusion-random:interp=0.02", {"interp": 0.03, "min_psr": 3})
    assert tracker.config.interp == 0.03 and tracker.config.min_psr == 3.0  # type: ignore[attr-defined]


def test_typed_values_are_strict() -> None:
    for options, message in (({"crop_px": 96.0}, "crop_px=96.0 is not an integer"),
                             ({"interp": True}, "interp=True is not a number"),
                             ({"box_refine": 1}, "box_refine=1 is not true or false"),
                             ({"fusion": 3}, "fusion=3 is not one of 'features', 'responses'")):
        with pytest.raises(TrackerOptionError, match=message) as ei:
            tracker_options("fusion", options)
        assert ei.value.key == next(iter(options))


@pytest.mark.parametrize(("spec", "key", "message"), [
    ("nope", None, "unknown tracker 'nope'"),
    ("csrt:interp=0.1", None, "takes no options"),
    ("frames:zzz=1", "zzz", "frames: unknown option 'zzz'; options: aspect_step, "),
    ("frames:interp", None, "bad tracker option 'interp' in 'frames:interp': expected key=value"),
    ("frames:mode=events", "mode", "unknown option 'mode'"),  # the name sets the mode
    ("frames:fusion=bogus", "fusion", r"frames: fusion='bogus' is not one of 'features', 'responses'"),
    ("frames:interp=2", "interp", r"frames: interp=2 is out of range \(0, 1\]"),
    ("fusion:box_authority=-1", "box_authority", r"fusion: box_authority=-1 is out of range \[0, 1\]"),
    ("fusion:box_rate=0", "box_rate", r"fusion: box_rate=0 is out of range \(0, 1\]"),
    ("fusion:min_psr=abc", "min_psr", "fusion: min_psr='abc' is not a number"),
    ("fusion:crop_px=6.5", "crop_px", "fusion: crop_px='6.5' is not an integer"),
    ("fusion:crop_px=60", "crop_px", "fusion: crop_px=60 must be a multiple of 8"),
    ("fusion:crop_px=4", "crop_px", r"fusion: crop_px=4 is out of range \[8, 1024\]"),
    ("fusion:num_scales=4", "num_scales", "num_scales=4 must be odd"),
    ("fusion:scale_schedule=sometimes", "scale_schedule",
     "scale_schedule='sometimes' is not one of 'full', 'alternate'"),
    ("fusion:ir_events=maybe", "ir_events", "ir_events='maybe' is not true or false"),
    ("fusion:min_window_px=nan", "min_window_px", r"min_window_px=nan is out of range \[0, inf\)"),
    ("fusion:update_ratio=1", "update_ratio", r"update_ratio=1 is out of range \[0, 1\)"),
])
def test_bad_specs_name_the_problem(spec: str, key: str | None, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_tracker(spec)
    with pytest.raises(TrackerOptionError, match=message) as ei:
        parse_tracker_spec(spec)  # the CLI's check (argparse type) catches the same
    assert ei.value.key == key


def test_direct_construction_checks_the_same_ranges() -> None:
    with pytest.raises(OptionError, match=r"box_authority=-1 is out of range \[0, 1\]") as ei:
        FusionConfig(box_authority=-1.0)
    assert ei.value.key == "box_authority"
    with pytest.raises(OptionError, match="scale_schedule='x' is not one of"):
        FusionConfig(scale_schedule="x")  # type: ignore[arg-type]
    assert 0.5 in Range(0, 1) and 0 not in Range(0, 1, lo_open=True) and True not in Range(0, 1)
    assert str(Range(0, 1, hi_open=True)) == "[0, 1)" and str(Range(0, math.inf, lo_open=True)) == "(0, inf)"
    assert math.inf not in Range(0, math.inf)
    nan = math.nan
    assert nan not in Range(-math.inf, math.inf)


def test_effective_options_are_a_plain_dict() -> None:
    opts = effective_tracker_options("fusion:interp=0.02")
    assert opts == {**{k: v for k, v in _TODAY_BASE.items() if k != "mode"}, "interp": 0.02}
    assert effective_tracker_options("frames", {"crop_px": 96})["crop_px"] == 96
    assert effective_tracker_options("frames")["fusion"] == "features"
    assert effective_tracker_options("csrt") == {}
    # the dict is valid options again
    assert tracker_config("frames", effective_tracker_options("frames")) == preset_config("frames")


def test_format_round_trips() -> None:
    options: dict[str, object] = {"interp": 0.1 + 0.2, "crop_px": 96, "box_refine": False,
                                  "fusion": "features"}
    spec = format_tracker_spec("fusion", options)
    assert spec == "fusion:interp=0.30000000000000004,crop_px=96,box_refine=false,fusion=features"
    assert parse_tracker_spec(spec) == ("fusion", options)
    assert format_tracker_spec("csrt", {}) == "csrt"
