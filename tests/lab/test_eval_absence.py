"""``flightsvc eval`` on sequences where the target is absent: LOST frames, absence columns."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flightsvc.cli.evaluate import evaluate
from flightsvc.io.sequence import open_sequence, write_sequence
from flightsvc.lab.evaluation import run_tracker, write_predictions
from perception.metrics import AbsenceScores
from perception.types import BoxPx, Modality, Observation, TrackResult, TrackState

N = 12
GT_BOX = (8.0, 6.0, 10.0, 8.0)
ABSENT = (4, 5, 6)  # the target is away on frames 4-6 and back on 7


def _write(root: Path, name: str, absent: tuple[int, ...] = ABSENT) -> Path:
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 255, (24, 32), dtype=np.uint8) for _ in range(N)]
    gt = np.tile(np.array(GT_BOX), (N, 1))
    visible = np.ones(N, dtype=bool)
    for k in absent:
        gt[k] = np.nan
        visible[k] = False
    return write_sequence(root / name, name=name, frames=frames,
                          timestamps_us=np.arange(N, dtype=np.int64) * 33_333,
                          modality=Modality.GRAY, fps=30.0, groundtruth=gt, visible=visible)


class ScriptedTracker:
    """Reports the GT box, except: LOST with a stale box on frames 4-5 (it must count as no
    target), nothing on 6 and 7, a distractor on 8 (a false re-acquisition, the target being
    back), nothing on 9 and the target again from 10 (re-acquired 3 frames after the return)."""

    name = "scripted"

    def __init__(self) -> None:
        self.k = 0

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.k = 0

    def update(self, obs: Observation) -> TrackResult:
        self.k += 1
        k = self.k
        good = BoxPx(*GT_BOX)
        if k in (4, 5):
            return TrackResult(obs.t_us, good, 0.1, TrackState.LOST)
        if k in (6, 7, 9):
            return TrackResult(obs.t_us, None, 0.0, TrackState.LOST)
        if k == 8:
            return TrackResult(obs.t_us, BoxPx(20.0, 14.0, 10.0, 8.0), 0.4, TrackState.REDETECTED)
        return TrackResult(obs.t_us, good, 0.9, TrackState.TRACKING)


def test_run_tracker_lost_frames_are_nan_and_absence_scored(tmp_path: Path) -> None:
    seq = open_sequence(_write(tmp_path, "away"))
    run = run_tracker(seq, ScriptedTracker())
    no_box = np.flatnonzero(np.isnan(run.boxes).all(axis=1)).tolist()
    assert no_box == [4, 5, 6, 7, 9]  # LOST with a box counts as no target
    assert run.absence == AbsenceScores(absent_frames=3, absent_no_box=3, returns=1,
                                        reacquired=1, reacquisition_events=2,
                                        false_reacquisitions=1)
    out = tmp_path / "pred.txt"
    write_predictions(out, run.boxes)
    lines = out.read_text().splitlines()
    assert len(lines) == N
    assert [i for i, line in enumerate(lines) if line == "nan,nan,nan,nan"] == no_box
    assert lines[0] == "8.000,6.000,10.000,8.000"
    # no absent frame: no absence counts
    assert run_tracker(open_sequence(_write(tmp_path, "here", ())), ScriptedTracker()).absence is None


def test_eval_reports_absence_columns_and_json(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
) -> None:
    import flightsvc.trackers

    monkeypatch.setattr(flightsvc.trackers, "make_tracker", lambda spec: ScriptedTracker())
    away, here = _write(tmp_path, "away"), _write(tmp_path, "here", ())
    result = evaluate([away, here], ["scripted"], tmp_path / "out", progress=False)
    table = capsys.readouterr().out
    head = table.splitlines()[0].split()
    assert head[-4:] == ["Abs%", "Reacq", "FalseRe", "fps"]
    row_away = next(line for line in table.splitlines() if line.startswith("away"))
    assert "100.0" in row_away.split() and "1/1" in row_away.split()
    row_here = next(line for line in table.splitlines() if line.startswith("here")).split()
    assert row_here[-4:-1] == ["-", "-", "-"]
    rows = {r["sequence"]: r for r in json.loads(json.dumps(result))["rows"]}
    assert rows["away"]["absence_rate"] == 1.0 and rows["away"]["reacquisition_rate"] == 1.0
    assert rows["away"]["false_reacquisitions"] == 1 and rows["away"]["returns"] == 1
    assert "absence_rate" not in rows["here"]
    assert rows["MEAN"]["absent_frames"] == 3 and rows["MEAN"]["reacquired"] == 1
    pred = (tmp_path / "out" / "scripted" / "away.txt").read_text().splitlines()
    assert pred[4] == pred[5] == "nan,nan,nan,nan"


def test_eval_without_absences_keeps_the_old_table(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
) -> None:
    import flightsvc.trackers

    monkeypatch.setattr(flightsvc.trackers, "make_tracker", lambda spec: ScriptedTracker())
    result = evaluate([_write(tmp_path, "here", ())], ["scripted"], None, progress=False)
    head = capsys.readouterr().out.splitlines()[0].split()
    assert head == ["sequence", "tracker", "AUC", "P@20", "SR0.5", "AntiUAV", "fps"]
    rows = result["rows"]
    assert isinstance(rows, list) and all("absent_frames" not in r for r in rows)
