"""OTB-style success/precision plots of the evaluation harness (flightsvc eval --plots)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from flightsvc.cli import main
from flightsvc.lab.evaluation import SequenceRun, mean_curves, write_plots
from perception.metrics import PRECISION_THRESHOLDS_PX, SUCCESS_THRESHOLDS, score_sequence

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _run(name: str, tracker: str, succ: float, prec: float) -> SequenceRun:
    gt = np.array([[10.0, 10.0, 20.0, 20.0]] * 5)
    scores = score_sequence(gt, gt)
    return SequenceRun(name, tracker, gt, np.ones(4), scores,
                       np.full(SUCCESS_THRESHOLDS.shape, succ),
                       np.full(PRECISION_THRESHOLDS_PX.shape, prec))


def test_mean_curves_average_sequences_and_skip_nan() -> None:
    runs = [_run("a", "t", 0.2, 0.4), _run("b", "t", 0.6, 0.8), _run("c", "t", np.nan, np.nan)]
    s, p = mean_curves(runs)
    assert s.shape == SUCCESS_THRESHOLDS.shape and p.shape == PRECISION_THRESHOLDS_PX.shape
    assert np.allclose(s, 0.4) and np.allclose(p, 0.6)


def test_write_plots_pngs(tmp_path: Path) -> None:
    runs = {"good": [_run("a", "good", 0.8, 0.9)], "bad": [_run("a", "bad", 0.1, 0.2)]}
    succ, prec = write_plots(runs, tmp_path / "plots")
    for path in (succ, prec):
        assert path.read_bytes()[:8] == PNG_MAGIC
        img = cv2.imread(str(path))
        assert img is not None and img.shape[0] > 200 and img.shape[1] > 300
    assert succ.name == "success.png" and prec.name == "precision.png"


def _otb_sequence(root: Path, n: int = 12) -> Path:
    """A tiny OTB-layout sequence: a textured square drifting over a textured background."""
    rng = np.random.default_rng(0)
    seq = root / "Tiny"
    (seq / "img").mkdir(parents=True)
    bg = cv2.resize(rng.random((15, 20)), (160, 120), interpolation=cv2.INTER_CUBIC)
    tgt = cv2.resize(np.where(rng.random((4, 4)) > 0.5, 0.95, 0.05), (20, 20),
                     interpolation=cv2.INTER_NEAREST)
    lines = []
    for k in range(n):
        img = 0.2 + 0.5 * bg
        x, y = 50 + 2 * k, 40 + k
        img[y:y + 20, x:x + 20] = tgt
        cv2.imwrite(str(seq / "img" / f"{k + 1:04d}.jpg"), (img * 255).astype(np.uint8))
        lines.append(f"{x + 1},{y + 1},20,20")  # OTB is 1-based
    (seq / "groundtruth_rect.txt").write_text("\n".join(lines) + "\n")
    return seq


def test_cli_eval_plots_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    seq = _otb_sequence(tmp_path)
    plots, js = tmp_path / "plots", tmp_path / "r.json"
    rc = main(["eval", str(seq), "--tracker", "frames", "--tracker", "frames-random",
               "--tracker", "kcf", "--plots", str(plots), "--json", str(js), "-q"])
    assert rc == 0
    for name in ("success.png", "precision.png"):
        assert (plots / name).read_bytes()[:8] == PNG_MAGIC
    rows = json.loads(js.read_text())["rows"]
    assert {r["tracker"] for r in rows} == {"frames", "frames-random", "kcf"}
    out = capsys.readouterr().out
    assert "frames-random" in out and "plots" in out


def test_paired_difference_mean_se_and_counts() -> None:
    from flightsvc.lab.evaluation import paired_difference

    d = paired_difference([0.5, 0.2, 0.4, float("nan")], [0.6, 0.1, 0.7, 0.9])
    diffs = np.array([0.1, -0.1, 0.3])
    assert (d.n, d.better, d.worse) == (3, 2, 1)  # the NaN pair is left out
    assert d.mean == pytest.approx(diffs.mean())
    assert d.se == pytest.approx(diffs.std(ddof=1) / np.sqrt(3))
    lo, hi = d.ci95
    assert diffs.min() - 1e-12 <= lo < d.mean < hi <= diffs.max() + 1e-12  # an interval around the mean
    assert paired_difference([0.5, 0.2, 0.4, float("nan")], [0.6, 0.1, 0.7, 0.9]).ci95 == d.ci95  # seeded
    one = paired_difference([0.5], [0.7])
    assert one.mean == pytest.approx(0.2) and np.isnan(one.se) and np.isnan(one.ci95).all()
    with pytest.raises(ValueError, match="equal-length"):
        paired_difference([0.1, 0.2], [0.3])


def test_bootstrap_interval_narrows_with_more_sequences_and_covers_a_known_shift() -> None:
    from flightsvc.lab.evaluation import bootstrap_ci

    rng = np.random.default_rng(0)
    small, large = rng.normal(0.05, 0.1, 8), rng.normal(0.05, 0.1, 200)
    (a, b), (c, e) = bootstrap_ci(small), bootstrap_ci(large)
    assert b - a > e - c
    assert c < 0.05 < e and a < small.mean() < b


def test_best_of_takes_the_per_sequence_maximum() -> None:
    from flightsvc.lab.evaluation import best_of

    b = best_of({"a": [0.5, 0.2, 0.4, 0.3], "b": [0.6, 0.1, 0.4, float("nan")], "c": [0.0, 0.9, 0.1, 0.2]})
    # The NaN sequence is left out; the tie on the third goes to the first listed.
    assert b.mean == pytest.approx((0.6 + 0.9 + 0.4) / 3)
    assert b.wins == {"a": 1, "b": 1, "c": 1}
    with pytest.raises(ValueError, match="one score per sequence"):
        best_of({"a": [0.1, 0.2], "b": [0.3]})
