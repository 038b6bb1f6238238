"""``flightsvc eval --starts K``: OTB's spatial-robustness runs, scores averaged per sequence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flightsvc.cli import main
from flightsvc.cli.evaluate import evaluate
from flightsvc.io.sequence import write_sequence
from flightsvc.lab.evaluation import MAX_STARTS, SRE_PERTURBATIONS, perturbed_box
from perception.types import BoxPx, Modality, Observation, TrackResult, TrackState

N = 10
GT_BOX = (10.0, 8.0, 20.0, 10.0)


class FrozenTracker:
    """Reports its initial box for ever: its score is the overlap of the start with the truth."""

    name = "frozen"

    def __init__(self) -> None:
        self.box = BoxPx(0.0, 0.0, 1.0, 1.0)
        self.starts: list[BoxPx] = []

    def initialize(self, obs: Observation, box: BoxPx) -> None:
        self.box = box
        self.starts.append(box)

    def update(self, obs: Observation) -> TrackResult:
        return TrackResult(obs.t_us, self.box, 1.0, TrackState.TRACKING)


def _write(root: Path) -> Path:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (40, 48), dtype=np.uint8) for _ in range(N)]
    return write_sequence(root / "still", name="still", frames=frames,
                          timestamps_us=np.arange(N, dtype=np.int64) * 33_333, modality=Modality.GRAY,
                          fps=30.0, groundtruth=np.tile(np.array(GT_BOX), (N, 1)))


def test_perturbations_are_otbs_shifts_and_scales() -> None:
    box = BoxPx(*GT_BOX)
    assert perturbed_box(box, 0) == box
    boxes = [perturbed_box(box, k) for k in range(1, MAX_STARTS)]
    shifts = {(round((b.cx - box.cx) / box.w, 6), round((b.cy - box.cy) / box.h, 6)) for b in boxes
              if b.w == box.w}
    assert len(shifts) == 8 and all(max(abs(dx), abs(dy)) == 0.1 for dx, dy in shifts)
    scales = sorted(round(b.w / box.w, 6) for b in boxes if b.w != box.w)
    assert scales == [0.8, 0.9, 1.1, 1.2]
    assert all(b.cx == pytest.approx(box.cx) for b in boxes if b.w != box.w)  # scaled about the centre
    assert {p[2] for p in SRE_PERTURBATIONS[:2]} == {1.0, 0.9}  # the first few mix the two kinds
    with pytest.raises(ValueError, match="start"):
        perturbed_box(box, MAX_STARTS)


def test_eval_averages_the_runs_of_each_sequence(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    import flightsvc.trackers

    made: list[FrozenTracker] = []

    def make(spec: str) -> FrozenTracker:
        made.append(FrozenTracker())
        return made[-1]

    monkeypatch.setattr(flightsvc.trackers, "make_tracker", make)
    seq = _write(tmp_path)
    one = evaluate([seq], ["frozen"], None, progress=False)
    assert len(made) == 1 and made[0].starts == [BoxPx(*GT_BOX)]
    five = evaluate([seq], ["frozen"], tmp_path / "pred", progress=False, starts=5)
    assert len(made) == 6  # a fresh tracker per start
    assert [t.starts[0] for t in made[1:]] == [perturbed_box(BoxPx(*GT_BOX), k) for k in range(5)]
    auc = {r["tracker"]: r["auc"] for r in five["rows"] if r["sequence"] == "still"}  # type: ignore[union-attr,index]
    exact = next(r["auc"] for r in one["rows"] if r["sequence"] == "still")  # type: ignore[union-attr,index]
    assert exact == pytest.approx(20 / 21)  # a perfect box: IoU > t for every t < 1 of the 21
    assert 0.5 < auc["frozen"] < exact  # the perturbed starts overlap the truth less
    pred = (tmp_path / "pred" / "frozen" / "still.txt").read_text().splitlines()
    assert pred[3] == "10.000,8.000,20.000,10.000"  # predictions come from the unperturbed run
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["eval", str(seq), "--starts", str(MAX_STARTS + 1)])
    assert f"at most {MAX_STARTS} starts" in capsys.readouterr().err
