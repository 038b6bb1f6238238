from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from flightsvc.cli import main
from flightsvc.io.sequence import open_sequence


@pytest.fixture(scope="module")
def smoke_suite(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("smoke")
    assert main(["sim", "export", "--suite", "smoke", str(out), "--workers", "1", "-q"]) == 0
    return out


def test_sim_export_writes_canonical_sequences(smoke_suite: Path) -> None:
    summary = json.loads((smoke_suite / "suite.json").read_text())
    names = [s["name"] for s in summary["sequences"]]
    assert len(names) == 2
    for entry in summary["sequences"]:
        seq = open_sequence(smoke_suite / entry["name"])
        assert len(seq) == entry["frames"] > 0
        packet = seq.events()
        assert packet is not None
        assert len(packet) == entry["events"] > 0
        assert seq.camera is not None
        assert seq.info.get("split") in {"eval", "train", "smoke"}
        assert np.all(np.diff(seq.timestamps_us) > 0)


def test_sim_export_is_deterministic(smoke_suite: Path, tmp_path: Path) -> None:
    assert main(["sim", "export", "--suite", "smoke", str(tmp_path), "--workers", "1", "-q"]) == 0
    for seq_dir in sorted(p for p in smoke_suite.iterdir() if p.is_dir()):
        for rel in ("groundtruth.txt", "timestamps.txt", "frames/000005.png"):
            assert (seq_dir / rel).read_bytes() == (tmp_path / seq_dir.name / rel).read_bytes(), rel
        a = open_sequence(seq_dir).events()
        b = open_sequence(tmp_path / seq_dir.name).events()
        assert a is not None and b is not None
        assert np.array_equal(a.events, b.events)


def test_preview_png(smoke_suite: Path, tmp_path: Path) -> None:
    seq_dir = next(p for p in sorted(smoke_suite.iterdir()) if p.is_dir())
    out = tmp_path / "p.png"
    assert main(["sim", "preview", str(seq_dir), "--out", str(out), "--columns", "4"]) == 0
    img = cv2.imread(str(out))
    seq = open_sequence(seq_dir)
    assert img is not None
    assert img.shape[1] == 4 * seq.width
    assert img.shape[0] > 2 * seq.height  # frames row + events row + banner


def test_eval_writes_predictions_and_json(smoke_suite: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    js = tmp_path / "r.json"
    rc = main(["eval", str(smoke_suite), "--tracker", "csrt", "--tracker", "kcf",
               "--out", str(tmp_path / "pred"), "--json", str(js), "-q"])
    assert rc == 0
    table = capsys.readouterr().out
    assert "MEAN" in table and "csrt" in table and "kcf" in table
    rows = json.loads(js.read_text())["rows"]
    seq_names = {r["sequence"] for r in rows} - {"MEAN"}
    assert len(seq_names) == 2
    for r in rows:
        assert 0.0 <= r["auc"] <= 1.0
    # kcf against csrt, sequence by sequence, with its standard error
    (pair,) = json.loads(js.read_text())["paired"]
    auc = {(r["sequence"], r["tracker"]): r["auc"] for r in rows}
    diffs = [auc[(s, "kcf")] - auc[(s, "csrt")] for s in sorted(seq_names)]
    assert (pair["tracker"], pair["reference"], pair["n"]) == ("kcf", "csrt", 2)
    assert pair["mean"] == pytest.approx(np.mean(diffs))
    lo, hi = pair["ci95_bootstrap"]
    assert min(diffs) - 1e-12 <= lo <= pair["mean"] <= hi <= max(diffs) + 1e-12
    assert f"AUC kcf - csrt: {pair['mean']:+.3f}" in table
    # the hindsight best of the two, per sequence
    best = json.loads(js.read_text())["best_of"]
    per_seq_max = [max(auc[(s, "kcf")], auc[(s, "csrt")]) for s in sorted(seq_names)]
    assert best["mean"] == pytest.approx(np.mean(per_seq_max))
    assert sum(best["wins"].values()) == 2
    assert f"chosen with hindsight: {best['mean']:.3f}" in table
    for name in seq_names:
        lines = (tmp_path / "pred" / "csrt" / f"{name}.txt").read_text().splitlines()
        assert len(lines) == len(open_sequence(smoke_suite / name))
        assert all(len(line.split(",")) == 4 for line in lines)


def test_bad_input_gives_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "junk").mkdir()
    assert main(["eval", str(tmp_path / "junk"), "-q"]) == 2
    assert "no sequence found" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sim", "export", "--suite"])
    with pytest.raises(SystemExit):
        main(["eval", str(tmp_path / "junk"), "--threads", "0"])
    assert "expected a whole number >= 1" in capsys.readouterr().err


def test_eval_runs_on_the_given_threads(smoke_suite: Path, tmp_path: Path) -> None:
    import torch

    before = torch.get_num_threads(), cv2.getNumThreads()
    try:
        torch.set_num_threads(2)
        assert main(["eval", str(smoke_suite), "--tracker", "kcf", "-q"]) == 0
        assert (torch.get_num_threads(), cv2.getNumThreads()) == (1, 1)  # the one-core default
    finally:
        torch.set_num_threads(before[0])
        cv2.setNumThreads(before[1])


def test_sim_export_help_names_the_suites_that_exist(capsys: pytest.CaptureFixture[str]) -> None:
    from flightsvc.cli.sim import SUITE_NAMES
    from sim import suite_names

    assert sorted(SUITE_NAMES) == sorted(suite_names())
    with pytest.raises(SystemExit):
        main(["sim", "export", "--suite", "hdr-old", "/tmp/nowhere"])
    assert "no suite 'hdr-old'; the suites are" in capsys.readouterr().err
