"""The long-term suites (``longterm-dev`` / ``longterm-check``) and the scene features behind them:
chosen occlusion windows, gimbal yaw excursions, rigs without an event camera."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from perception.types import Modality
from sim import SceneSpec, Split, render_sequence, suite_names, suite_specs
from sim.scene import OcclusionSpec, Scene, TrajectorySpec, YawExcursionSpec
from sim.world import OccluderKind, TargetKind, TrajectoryKind, make_band_occluder


def _visible(spec: SceneSpec) -> np.ndarray:
    scene = Scene(spec)
    return np.array([scene.visibility_at(int(t)).visible for t in spec.frame_times_us()])


def _absent_runs(vis: np.ndarray) -> list[tuple[int, int]]:
    """``(first frame, length)`` of each run of absent frames."""
    edges = np.flatnonzero(np.diff(np.r_[1, vis.astype(np.int8), 1]))
    return [(int(a), int(b - a)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def test_longterm_suites_are_well_formed() -> None:
    assert {"longterm-dev", "longterm-check"} <= set(suite_names())
    dev, check = suite_specs("longterm-dev"), suite_specs("longterm-check")
    assert 8 <= len(dev) == len(check) <= 12
    for d, c in zip(dev, check, strict=True):
        assert d.name.removeprefix("ltdev") == c.name.removeprefix("ltcheck")
        assert replace(d, name=c.name, seed=c.seed) == c  # the same scenario, another seed
    for s in dev + check:
        assert 150 <= s.n_frames <= 300 and (s.width_px, s.height_px) == (346, 260)
        assert s.split is Split.EVAL
        assert s.occlusions or s.yaw_excursions or s.leaves_view
    assert {Modality.RGB, Modality.IR} <= {s.modality for s in dev}
    assert {True, False} == {s.event_camera for s in dev}
    assert {Modality.RGB, Modality.IR} <= {s.modality for s in dev if not s.event_camera} | {
        s.modality for s in dev if s.event_camera}
    assert any(s.vibration.amplitude_rad >= 0.01 for s in dev)  # hard shake
    assert {o.kind for s in dev for o in s.occlusions} == {
        OccluderKind.BUILDING, OccluderKind.TREE_LINE, OccluderKind.CLOUD}
    others = [s for n in suite_names() if not n.startswith("longterm") for s in suite_specs(n)]
    lt_seeds = {s.seed for s in dev} | {s.seed for s in check}
    assert len(lt_seeds) == 2 * len(dev) and not lt_seeds & {s.seed for s in others}
    names = [s.name for s in dev + check + others]
    assert len(set(names)) == len(names)


@pytest.mark.parametrize("suite", ["longterm-dev", "longterm-check"])
def test_every_sequence_loses_the_target_and_gets_it_back(suite: str) -> None:
    for spec in suite_specs(suite):
        vis = _visible(spec)
        runs = _absent_runs(vis)
        assert vis[0], spec.name  # the tracker starts from a box
        assert runs, spec.name
        first, length = runs[-1]
        assert first + length + 10 <= spec.n_frames, spec.name  # a return with 10 frames after
        for occ in spec.occlusions:  # each chosen window is (nearly) all absent
            a = round(occ.start_s * spec.fps)
            b = round((occ.start_s + occ.duration_s) * spec.fps)
            m = 2 + (b - a) // 10  # the ends: half-hidden frames, a ragged tree line's inset
            assert (~vis[a + m:b - m]).all(), (spec.name, occ)
            hit = [r for r in runs if r[0] < b and r[0] + r[1] > a]
            assert len(hit) == 1 and 0.4 * spec.fps <= hit[0][1] <= 3.2 * spec.fps, (spec.name, hit)


def test_occlusion_window_is_the_chosen_one() -> None:
    spec = SceneSpec(name="occ", seed=5, n_frames=90, width_px=160, height_px=120,
                     trajectory=TrajectorySpec(TrajectoryKind.ELLIPSE),
                     occlusions=(OcclusionSpec(1.0, 1.0, OccluderKind.BUILDING),))
    runs = _absent_runs(_visible(spec))
    assert len(runs) == 1
    first, length = runs[0]
    assert abs(first - 30) <= 2 and abs(length - 30) <= 3
    assert not _absent_runs(_visible(replace(spec, occlusions=())))


def test_yaw_excursion_moves_the_gimbal_only_in_its_window() -> None:
    base = SceneSpec(name="yaw", seed=2, n_frames=120, width_px=160, height_px=120)
    ex = YawExcursionSpec(1.0, 2.0, 2.0)
    a, b = Scene(base), Scene(replace(base, yaw_excursions=(ex,)))
    for t_s in (0.0, 0.5, 3.1):
        assert a.gimbal_at(round(t_s * 1e6)) == b.gimbal_at(round(t_s * 1e6))
    mid = round(2.0 * 1e6)
    assert b.gimbal_at(mid).yaw_rad - a.gimbal_at(mid).yaw_rad == pytest.approx(
        2.0 * b.intrinsics.hfov_rad)
    runs = _absent_runs(_visible(replace(base, yaw_excursions=(ex,))))
    assert runs and all(f >= 30 and f + n <= 90 for f, n in runs)


def test_specs_validate_windows() -> None:
    with pytest.raises(ValueError, match="start_s"):
        OcclusionSpec(-1.0, 1.0)
    with pytest.raises(ValueError, match="duration_s"):
        OcclusionSpec(1.0, 0.0)
    with pytest.raises(ValueError, match="kind"):
        OcclusionSpec(1.0, 1.0, OccluderKind.TREE)
    with pytest.raises(ValueError, match="duration_s"):
        YawExcursionSpec(0.0, -1.0)


@pytest.mark.parametrize("kind", [OccluderKind.BUILDING, OccluderKind.TREE_LINE,
                                  OccluderKind.CLOUD])
def test_band_occluders(kind: OccluderKind) -> None:
    rng = np.random.default_rng(0)
    s = make_band_occluder(kind, 20.0, 6.0, rng)
    h, w = s.alpha.shape
    assert w > h and s.length_m >= 20.0 and s.width_m >= 6.0
    assert s.alpha.min() >= 0.0 and s.alpha.max() == 1.0
    assert s.alpha[h // 2, w // 2] == 1.0  # opaque core
    assert s.bgr.shape == (h, w, 3) and s.thermal.shape == (h, w)
    # the nominal outline is about half opaque, in the middle of a long side
    row = round((s.width_m - 6.0) / 2.0 / s.width_m * h)
    assert 0.0 <= s.alpha[row, w // 2] <= 0.95
    again = make_band_occluder(kind, 20.0, 6.0, np.random.default_rng(0))
    assert np.array_equal(s.alpha, again.alpha) and np.array_equal(s.bgr, again.bgr)
    with pytest.raises(ValueError, match="no band occluder"):
        make_band_occluder(OccluderKind.TREE, 5.0, 5.0, rng)
    with pytest.raises(ValueError, match="positive"):
        make_band_occluder(kind, 0.0, 5.0, rng)


def test_no_event_camera_renders_and_exports_frames_only(tmp_path: Path) -> None:
    from flightsvc.io.sequence import open_sequence
    from flightsvc.lab.simexport import export_sequence

    spec = SceneSpec(name="noev", seed=4, n_frames=4, width_px=64, height_px=48,
                     modality=Modality.IR, target=TargetKind.HOT_BLOB, event_camera=False)
    seq = render_sequence(spec)
    assert len(seq.events) == 0 and seq.info["event_camera"] == 0
    assert len(render_sequence(spec, events=True).events) > 0  # an explicit request wins
    stat = export_sequence(spec, tmp_path)
    assert stat.events == 0
    opened = open_sequence(tmp_path / "noev")
    assert not opened.has_events and opened.event_sensor is None
    assert not (tmp_path / "noev" / "events.h5").exists()
    assert math.isclose(opened.fps, 30.0)
