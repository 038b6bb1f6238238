"""Tracker specs on the command line: ``NAME`` or ``NAME:key=value,...``."""

from __future__ import annotations

import pytest

from flightsvc.trackers import make_tracker, parse_tracker_spec
from perception.tracking.fusion import FusionTracker


def test_spec_options_reach_the_fusion_config() -> None:
    assert parse_tracker_spec("csrt") == ("csrt", {})
    name, options = parse_tracker_spec("fusion-random:fusion=responses,interp=0.02,crop_px=96")
    assert (name, options) == ("fusion-random", {"fusion": "responses", "interp": 0.02, "crop_px": 96})
    tracker = make_tracker("fusion-random:fusion=responses,interp=0.02")
    assert isinstance(tracker, FusionTracker)
    assert tracker.config.fusion == "responses"
    assert tracker.config.interp == 0.02
    assert tracker.config.mode == "combined"


def test_boolean_options_are_booleans() -> None:
    """``false`` must turn a flag off (a non-empty string would be truthy)."""
    assert parse_tracker_spec("fusion:ir_events=false,box_refine=True")[1] == {
        "ir_events": False, "box_refine": True}
    tracker = make_tracker("fusion:ir_events=false")
    assert isinstance(tracker, FusionTracker) and tracker.config.ir_events is False


@pytest.mark.parametrize(("spec", "message"), [
    ("nope", "unknown tracker 'nope'"),
    ("csrt:interp=0.1", "takes no options"),
    ("frames:zzz=1", "bad tracker option 'zzz=1'"),
    ("frames:interp", "bad tracker option 'interp'"),
    ("frames:mode=events", "bad tracker option 'mode=events'"),
    ("frames:fusion=bogus", "fusion must be"),
    ("frames:interp=2", "interp must be"),
])
def test_bad_specs_name_the_problem(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_tracker(spec)
