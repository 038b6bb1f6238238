"""Tracker specs on the command line (``NAME`` or ``NAME:group.key=value,...``) and in the TOML
config (``[tracker.options.GROUP]``): one nested, typed, validated decoder that still reads the flat
keys of before; the registry presets, inside the long-term layer by default."""

from __future__ import annotations

import dataclasses
import math
import re
from typing import get_type_hints

import numpy as np
import pytest

from flightsvc import trackers
from flightsvc.trackers import (
    GROUPS,
    PRESETS,
    TRACKERS,
    TrackerOptionError,
    effective_tracker_options,
    format_tracker_spec,
    make_tracker,
    parse_tracker_spec,
    preset_config,
    tracker_options,
    tracker_settings,
)
from perception.tracking import PhaseTimed, Tracker
from perception.tracking.fusion import FusionConfig, FusionTracker, OptionError, Range
from perception.tracking.fusion_config import OPTION_GROUPS
from perception.tracking.longterm import LongTermConfig, LongTermTracker, NCCVerifier
from perception.tracking.longterm.verifier_net import NetVerifier
from perception.tracking.opencv import OpenCVTracker
from perception.types import BoxPx, Frame, Observation, TrackState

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
    "enhance_method": "off", "enhance_keypoints": "events", "enhance_low_visibility": 0.5,
    "enhance_window": 7, "scale_method": "pyramid", "scale_levels": 33, "scale_ratio": 1.02,
    "scale_lr": 0.025, "scale_aspect_levels": 1, "scale_aspect_ratio": 1.04, "scale_min_margin": 0.0,
    "frame_features": "net", "hog_cell": 4, "hog_weight": 5.0, "colour_weight": 0.0,
}
_FEATURES = {"fusion": "features"}
_NO_BOX = {"box_refine": False}
"""Session 12: the trained presets report the DCF's box (the box net hurt on real video)."""
_COLOUR = {"colour_weight": 2.0}
"""Session 13: chroma channels for colour frames in the response-fusion and frames presets."""
TODAY_PRESETS: dict[str, tuple[dict[str, object], bool]] = {
    # name: (FusionConfig as a dict, whether the built tracker has the box net)
    "fusion": ({**_TODAY_BASE, **_NO_BOX, **_COLOUR}, False),
    "fusion-star": ({**_TODAY_BASE, **_FEATURES, **_NO_BOX, "mode": "combined*"}, False),
    "frames": ({**_TODAY_BASE, **_FEATURES, **_NO_BOX, **_COLOUR, "mode": "frames"}, False),
    "events": ({**_TODAY_BASE, **_FEATURES, **_NO_BOX, "mode": "events"}, False),
    "fusion-random": ({**_TODAY_BASE, **_COLOUR}, False),
    "fusion-star-random": ({**_TODAY_BASE, **_FEATURES, "mode": "combined*"}, False),
    "frames-random": ({**_TODAY_BASE, **_FEATURES, **_COLOUR, "mode": "frames"}, False),
    "events-random": ({**_TODAY_BASE, **_FEATURES, "mode": "events"}, False),
}
TODAY_OPENCV = {"csrt": "opencv-csrt", "kcf": "opencv-kcf", "kcf-paper": "opencv-kcf-paper"}


def _local(tracker: Tracker) -> FusionTracker:
    """The fusion tracker, inside the long-term layer or bare."""
    local = tracker.local if isinstance(tracker, LongTermTracker) else tracker
    assert isinstance(local, FusionTracker)
    return local


def test_presets_are_todays_trackers() -> None:
    """The same trackers with the same settings, bare by default (``LONGTERM_BY_DEFAULT``) and
    inside the long-term layer with ``longterm.enabled=true``."""
    assert set(PRESETS) == set(TODAY_PRESETS) | set(TODAY_OPENCV) == set(TRACKERS)
    for name, (expected, has_box_net) in TODAY_PRESETS.items():
        assert dataclasses.asdict(preset_config(name)) == expected, name
        assert preset_config(name) == FusionConfig(**expected)  # type: ignore[arg-type]
        tracker = make_tracker(name + ":longterm.enabled=true")
        assert isinstance(tracker, LongTermTracker)
        local = _local(tracker)
        # the layer's defaults, with the default (learned) verifier's thresholds
        assert local.config == preset_config(name)
        assert isinstance(tracker.verifier, NetVerifier)
        assert tracker.config == LongTermConfig().with_thresholds(NetVerifier.thresholds)
        assert (local.box_net is not None) == has_box_net, name
        assert tracker.name == local.name + "+lt"
        for bare in (make_tracker(name), make_tracker(name + ":longterm.enabled=false")):
            assert isinstance(bare, FusionTracker) and bare.config == preset_config(name)
            assert (bare.box_net is not None) == has_box_net, name
    for name, label in TODAY_OPENCV.items():
        tracker = make_tracker(name)
        assert isinstance(tracker, OpenCVTracker) and tracker.name == label  # baselines stay bare


def test_every_fusion_field_is_in_one_group() -> None:
    fields = [f for group in OPTION_GROUPS.values() for f in group]
    assert sorted(fields) == sorted(set(get_type_hints(FusionConfig)) - {"mode"})
    assert GROUPS == ("dcf", "net", "fusion", "box", "scale", "enhance", "longterm")
    names = effective_tracker_options("fusion")
    assert list(names) == list(GROUPS)
    assert "refine" in names["box"] and "box_refine" not in names["box"]  # the group's prefix dropped


def test_spec_options_reach_the_fusion_config() -> None:
    assert parse_tracker_spec("csrt") == ("csrt", {})
    name, options = parse_tracker_spec("fusion-random:fusion.fusion=responses,dcf.interp=0.02,dcf.crop_px=96")
    assert (name, options) == ("fusion-random", {"dcf": {"interp": 0.02, "crop_px": 96},
                                                 "fusion": {"fusion": "responses"}})
    tracker = make_tracker("fusion-random:fusion.fusion=responses,dcf.interp=0.02,longterm.enabled=false")
    assert isinstance(tracker, FusionTracker)
    assert tracker.config.fusion == "responses"
    assert tracker.config.interp == 0.02
    assert tracker.config.mode == "combined"
    assert _local(TRACKERS["frames-random"](dcf={"interp": 0.05})).config.interp == 0.05
    assert _local(TRACKERS["frames-random"](interp=0.05)).config.interp == 0.05  # a flat key of before


def test_flat_keys_of_before_still_work() -> None:
    """Every FusionConfig field name is still a key (mapped to its group), ``longterm=false`` too;
    both spellings of one option in one spec are an error naming both."""
    assert parse_tracker_spec("fusion:interp=0.02,box_refine=false,longterm=false") == (
        "fusion", {"dcf": {"interp": 0.02}, "box": {"refine": False}, "longterm": {"enabled": False}})
    assert parse_tracker_spec("fusion:fusion=features") == ("fusion", {"fusion": {"fusion": "features"}})
    old = make_tracker("frames-random:interp=0.02,crop_px=96,box_refine=false,num_bins=3,frame_weight=0.5")
    new = make_tracker("frames-random:dcf.interp=0.02,dcf.crop_px=96,box.refine=false,net.num_bins=3,"
                       "fusion.frame_weight=0.5")
    assert _local(old).config == _local(new).config
    assert (_local(old).config.num_bins, _local(old).config.frame_weight) == (3, 0.5)
    for spec, first, second in (
            ("fusion:interp=0.02,dcf.interp=0.03", "interp", "dcf.interp"),
            ("fusion:box.refine=true,box_refine=false", "box.refine", "box_refine"),
            ("fusion:longterm=false,longterm.enabled=true", "longterm", "longterm.enabled")):
        message = re.escape(f"'{first}' and '{second}' both set option")
        with pytest.raises(TrackerOptionError, match=message) as ei:
            parse_tracker_spec(spec)
        assert ei.value.key == second
    both = re.escape("'dcf.interp' and 'interp' both set option dcf.interp")
    with pytest.raises(TrackerOptionError, match=both):
        tracker_options("fusion", {"dcf": {"interp": 0.1}, "interp": 0.2})  # a TOML file with both
    with pytest.raises(TrackerOptionError, match=re.escape("option 'dcf.interp' given twice")):
        parse_tracker_spec("fusion:dcf.interp=0.1,dcf.interp=0.2")


def test_boolean_options_are_booleans() -> None:
    """``false`` must turn a flag off (a non-empty string would be truthy)."""
    assert parse_tracker_spec("fusion:fusion.ir_events=false,box.refine=True")[1] == {
        "fusion": {"ir_events": False}, "box": {"refine": True}}
    tracker = make_tracker("fusion:ir_events=false")
    assert _local(tracker).config.ir_events is False


def test_cli_strings_and_toml_values_go_through_one_decoder() -> None:
    typed = tracker_settings("frames", {"dcf": {"interp": 0.02, "crop_px": 96, "scale_schedule": "full"},
                                        "box": {"refine": False},
                                        "longterm": {"enabled": True, "patience": 7}})
    from_strings = tracker_settings("frames", {"dcf.interp": "0.02", "dcf.crop_px": "96",
                                               "dcf.scale_schedule": "full", "box.refine": "false",
                                               "longterm.enabled": "true", "longterm.patience": "7"},
                                    strings=True)
    spec = make_tracker("frames-random:dcf.interp=0.02,dcf.crop_px=96,dcf.scale_schedule=full,"
                        "box.refine=false,longterm.enabled=true,longterm.patience=7")
    assert isinstance(spec, LongTermTracker)
    assert typed == from_strings
    assert typed.fusion == _local(spec).config and typed.longterm == spec.config
    assert typed.fusion.mode == "frames" and typed.fusion.fusion == "features"  # the preset's, under them
    assert typed.longterm is not None and typed.longterm.switcher.patience == 7
    # a TOML integer is a fine number; the value is stored as the option's type
    assert tracker_options("fusion", {"dcf": {"interp": 1, "min_psr": 5}})["dcf"]["interp"] == 1.0
    assert isinstance(tracker_options("fusion", {"min_psr": 5})["dcf"]["min_psr"], float)
    # options given to make_tracker (a TOML table) go over the spec's, per option
    tracker = make_tracker("fusion-random:dcf.interp=0.02,dcf.crop_px=96",
                           {"dcf": {"interp": 0.03, "min_psr": 3}})
    assert isinstance(tracker, FusionTracker)
    c = tracker.config
    assert (c.interp, c.min_psr, c.crop_px) == (0.03, 3.0, 96)


def test_longterm_options_reach_the_layer() -> None:
    tracker = make_tracker("fusion-random:longterm.enabled=true,longterm.patience=7,longterm.coast_frames=2,"
                           "longterm.accept_similarity=0.7,longterm.redetect_interval=3,longterm.cme=false,"
                           "longterm.reposition=false,longterm.reposition_px=4,longterm.veto_local=false,"
                           "longterm.use_events=false,longterm.agree=true,longterm.unsure_score=0.4,"
                           "longterm.unsure_psr=6,longterm.unsure_both=true,longterm.resume_frames=4")
    assert isinstance(tracker, LongTermTracker)
    base = LongTermConfig().with_thresholds(NetVerifier.thresholds)
    expected = dataclasses.replace(
        base, switcher=dataclasses.replace(base.switcher, patience=7, agree=True, unsure_score=0.4,
                                           unsure_psr=6.0, unsure_both=True), coast_frames=2,
        accept_similarity=0.7, redetect_interval=3, resume_frames=4, cme=False, reposition=False,
        reposition_px=4.0,
        veto_local=False, use_events=False)
    assert tracker.config == expected
    assert not _local(tracker).defer_learning  # veto_local=false leaves the model update alone
    # the defaults are LongTermConfig's, not restated
    effective = effective_tracker_options("fusion")["longterm"]
    for verifier, thresholds in (("net", NetVerifier.thresholds), ("ncc", NCCVerifier.thresholds)):
        d = LongTermConfig().with_thresholds(thresholds)
        shown = effective_tracker_options(f"fusion:longterm.verifier={verifier}")["longterm"]
        assert shown == {"enabled": False, "verifier": verifier, "cme": d.cme, "reposition": d.reposition,
                         "reposition_px": d.reposition_px, "veto_local": d.veto_local,
                         "patience": d.switcher.patience, "coast_frames": d.coast_frames,
                         "low_similarity": d.switcher.min_similarity, "agree": d.switcher.agree,
                         "unsure_score": d.switcher.unsure_score, "unsure_psr": d.switcher.unsure_psr,
                         "unsure_both": d.switcher.unsure_both, "learn_similarity": d.gate.min_similarity,
                         "accept_similarity": d.accept_similarity, "redetect_interval": d.redetect_interval,
                         "resume_frames": d.resume_frames,
                         "use_events": d.use_events}
    assert effective == effective_tracker_options("fusion:longterm.verifier=net")["longterm"]


def test_the_verifier_choice_and_its_thresholds(monkeypatch: pytest.MonkeyPatch) -> None:
    """``longterm.verifier`` picks the verifier and, with it, the thresholds' defaults; thresholds
    given win over the verifier's; without the shipped net the layer falls back to NCC and its
    thresholds."""
    ncc = make_tracker("fusion-random:longterm.enabled=true,longterm.verifier=ncc")
    assert isinstance(ncc, LongTermTracker) and isinstance(ncc.verifier, NCCVerifier)
    assert ncc.config.thresholds == NCCVerifier.thresholds == LongTermConfig().thresholds
    assert ncc.config == make_tracker("fusion-random:longterm.enabled=true,longterm.agree=false,"
                                      "longterm.low_similarity=0.45,longterm.accept_similarity=0.65").config
    given = make_tracker("fusion-random:longterm.enabled=true,longterm.verifier=net,"
                         "longterm.low_similarity=0.2,longterm.learn_similarity=0.3")
    assert isinstance(given, LongTermTracker) and isinstance(given.verifier, NetVerifier)
    assert given.config.thresholds == dataclasses.replace(NetVerifier.thresholds, low=0.2, learn=0.3)
    monkeypatch.setattr(trackers, "shipped_verifier", lambda: None)  # an install without the file
    fallback = make_tracker("fusion-random:longterm.enabled=true,longterm.verifier=net,"
                            "longterm.accept_similarity=0.9")
    assert isinstance(fallback, LongTermTracker) and isinstance(fallback.verifier, NCCVerifier)
    assert fallback.config.thresholds == dataclasses.replace(NCCVerifier.thresholds, accept=0.9)


def test_typed_values_are_strict() -> None:
    for options, key, message in (
            ({"dcf": {"crop_px": 96.0}}, "dcf.crop_px", "dcf.crop_px=96.0 is not an integer"),
            ({"interp": True}, "interp", "interp=True is not a number"),
            ({"box": {"refine": 1}}, "box.refine", "box.refine=1 is not true or false"),
            ({"fusion": 3}, "fusion", "fusion=3 is not one of 'features', 'responses'"),
            ({"longterm": {"patience": 2.5}}, "longterm.patience",
             "longterm.patience=2.5 is not an integer")):
        with pytest.raises(TrackerOptionError, match=message) as ei:
            tracker_options("fusion", options)
        assert ei.value.key == key


@pytest.mark.parametrize(("spec", "key", "message"), [
    ("nope", None, "unknown tracker 'nope'"),
    ("csrt:interp=0.1", None, "takes no options"),
    ("frames:zzz=1", "zzz", r"frames: unknown option 'zzz'; the options are grouped: dcf\.\*, net\.\*"),
    ("frames:dcf.zzz=1", "dcf.zzz", "frames: unknown option 'dcf.zzz'; dcf options: crop_px, padding, "),
    ("frames:nope.interp=1", "nope.interp", "frames: unknown option 'nope.interp'; the options are grouped"),
    ("frames:box.box_refine=1", "box.box_refine", "unknown option 'box.box_refine'; box options: refine, "),
    ("frames:dcf=1", "dcf", "'dcf' is a group of options: give dcf.NAME=VALUE"),
    ("frames:interp", None, "bad tracker option 'interp' in 'frames:interp': expected key=value"),
    ("frames:mode=events", "mode", "unknown option 'mode'"),  # the name sets the mode
    ("frames:fusion.mode=events", "fusion.mode", "unknown option 'fusion.mode'"),
    ("frames:fusion.fusion=bogus", "fusion.fusion",
     r"frames: fusion.fusion='bogus' is not one of 'features', 'responses'"),
    ("frames:fusion=bogus", "fusion", r"frames: fusion='bogus' is not one of 'features', 'responses'"),
    ("frames:dcf.interp=2", "dcf.interp", r"frames: dcf.interp=2 is out of range \(0, 1\]"),
    ("frames:interp=2", "interp", r"frames: interp=2 is out of range \(0, 1\]"),  # as given
    ("fusion:box.authority=-1", "box.authority", r"fusion: box.authority=-1 is out of range \[0, 1\]"),
    ("fusion:box_rate=0", "box_rate", r"fusion: box_rate=0 is out of range \(0, 1\]"),
    ("fusion:dcf.min_psr=abc", "dcf.min_psr", "fusion: dcf.min_psr='abc' is not a number"),
    ("fusion:dcf.crop_px=6.5", "dcf.crop_px", "fusion: dcf.crop_px='6.5' is not an integer"),
    ("fusion:dcf.crop_px=60", "dcf.crop_px", "fusion: dcf.crop_px=60 must be a multiple of 8"),
    ("fusion:dcf.crop_px=4", "dcf.crop_px", r"fusion: dcf.crop_px=4 is out of range \[8, 1024\]"),
    ("fusion:dcf.num_scales=4", "dcf.num_scales", "dcf.num_scales=4 must be odd"),
    ("fusion:dcf.scale_schedule=sometimes", "dcf.scale_schedule",
     "dcf.scale_schedule='sometimes' is not one of 'full', 'alternate'"),
    ("fusion:fusion.ir_events=maybe", "fusion.ir_events", "fusion.ir_events='maybe' is not true or false"),
    ("fusion:dcf.min_window_px=nan", "dcf.min_window_px",
     r"dcf.min_window_px=nan is out of range \[0, inf\)"),
    ("fusion:fusion.update_ratio=1", "fusion.update_ratio",
     r"fusion.update_ratio=1 is out of range \[0, 1\)"),
    ("fusion:net.num_bins=0", "net.num_bins", r"net.num_bins=0 is out of range \[1, 64\]"),
    ("fusion:longterm.enabled=maybe", "longterm.enabled", "longterm.enabled='maybe' is not true or false"),
    ("fusion:longterm.patience=0", "longterm.patience", r"longterm.patience=0 is out of range \[1, 10000\]"),
    ("fusion:longterm.accept_similarity=2", "longterm.accept_similarity",
     r"longterm.accept_similarity=2 is out of range \[-1, 1\]"),
    ("fusion:longterm.coast_frames=5", "longterm.coast_frames",
     r"fusion: longterm.coast_frames \(5\) must be below longterm.patience \(5\)"),
    ("fusion:longterm.verifier=mdnet", "longterm.verifier",
     "longterm.verifier='mdnet' is not one of 'net', 'ncc'"),
    ("fusion:longterm.verify=ncc", "longterm.verify", "unknown option 'longterm.verify'; longterm options: "),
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
    with pytest.raises(OptionError, match="crop_px=60 must be a multiple of 8"):
        FusionConfig(crop_px=60)
    assert 0.5 in Range(0, 1) and 0 not in Range(0, 1, lo_open=True) and True not in Range(0, 1)
    assert str(Range(0, 1, hi_open=True)) == "[0, 1)" and str(Range(0, math.inf, lo_open=True)) == "(0, inf)"
    assert math.inf not in Range(0, math.inf)
    nan = math.nan
    assert nan not in Range(-math.inf, math.inf)


def test_effective_options_are_nested_and_valid_again() -> None:
    opts = effective_tracker_options("fusion:dcf.interp=0.02")
    flat = {f"{g}.{k}": v for g, group in opts.items() for k, v in group.items()}
    expected = {k: v for k, v in _TODAY_BASE.items() if k != "mode"}
    by_field = {f: flat[f"{g}.{f.removeprefix(g + '_')}"]
                for g, fields in OPTION_GROUPS.items() for f in fields}
    assert by_field == {**expected, **_NO_BOX, **_COLOUR, "interp": 0.02}
    assert opts["longterm"]["enabled"] is False  # LONGTERM_BY_DEFAULT
    assert effective_tracker_options("frames:longterm.enabled=true")["longterm"]["enabled"] is True
    assert effective_tracker_options("frames", {"crop_px": 96})["dcf"]["crop_px"] == 96
    assert effective_tracker_options("frames")["fusion"]["fusion"] == "features"
    assert effective_tracker_options("frames:longterm.enabled=false")["longterm"]["enabled"] is False
    assert effective_tracker_options("csrt") == {}
    # the dict is valid options again
    assert tracker_settings("frames", effective_tracker_options("frames")) == tracker_settings("frames")
    off = effective_tracker_options("frames:longterm=false")
    assert tracker_settings("frames", off) == tracker_settings("frames", {"longterm": {"enabled": False}})


def test_format_round_trips() -> None:
    options: dict[str, dict[str, object]] = {"dcf": {"interp": 0.1 + 0.2, "crop_px": 96},
                                             "fusion": {"fusion": "features"}, "box": {"refine": False},
                                             "longterm": {"enabled": False}}
    spec = format_tracker_spec("fusion", options)
    assert spec == ("fusion:dcf.interp=0.30000000000000004,dcf.crop_px=96,fusion.fusion=features,"
                    "box.refine=false,longterm.enabled=false")
    assert parse_tracker_spec(spec) == ("fusion", options)
    assert format_tracker_spec("csrt", {}) == "csrt"


def _sim_observations(n_frames: int = 16) -> tuple[list[Observation], BoxPx]:
    """The smoke suite's visible car (160x120, events; its first ``n_frames``), as the service
    sees it."""
    from sim.sequence import render_sequence
    from sim.suites import suite_specs

    seq = render_sequence(dataclasses.replace(suite_specs("smoke")[0], n_frames=n_frames))
    ts = seq.timestamps_us
    obs = []
    for k in range(len(seq)):
        t0 = int(ts[k - 1]) if k else seq.events.t0_us
        obs.append(Observation(int(ts[k]), Frame(int(ts[k]), seq.frames[k], seq.modality),
                               seq.events.slice(t0, int(ts[k]))))
    assert np.isfinite(seq.boxes).all()  # visible throughout
    return obs, BoxPx(*seq.boxes[0])


def test_the_layer_keeps_the_shipped_trackers_boxes_on_a_visible_target() -> None:
    """``fusion`` with the layer gives the boxes of ``fusion`` without it, bit for
    bit, on a short sim sequence where the target stays visible; the wrapper forwards the fusion
    tracker's ``voxelise`` phase (the service reads it) and restarts from scratch on initialize."""
    obs, box = _sim_observations()
    wrapped, bare = make_tracker("fusion:longterm.enabled=true"), make_tracker("fusion")
    assert isinstance(wrapped, LongTermTracker) and isinstance(wrapped, PhaseTimed)
    runs = {}
    for name, tracker in (("wrapped", wrapped), ("bare", bare)):
        tracker.initialize(obs[0], box)
        runs[name] = [tracker.update(o) for o in obs[1:]]
    assert runs["wrapped"] == runs["bare"]
    assert all(r.state is TrackState.TRACKING for r in runs["wrapped"])
    assert wrapped.last_phase_ms["voxelise"] > 0.0 and "cme" in wrapped.last_phase_ms
    wrapped.initialize(obs[0], box)  # a reused tracker starts afresh
    assert [wrapped.update(o) for o in obs[1:]] == runs["bare"]
