"""``flightsvc fuzz``: the crash-file replay and a one-reader sweep, in-process."""

from __future__ import annotations

from pathlib import Path

import pytest

from flightsvc.cli import main
from flightsvc.lab.fuzz.mavlink import seed_corpus


def test_replay_of_one_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "input"
    path.write_bytes(seed_corpus()["camera"][0])
    assert main(["fuzz", "mavlink", "--target", "camera", "--replay", str(path)]) == 0
    assert "no invariant broken" in capsys.readouterr().out


def test_replay_needs_one_target(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="--target"):
        main(["fuzz", "mavlink", "--replay", str(tmp_path / "x")])


def test_files_sweep_of_one_reader(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fuzz", "files", "--reader", "tlog", "--variants", "4", "--work", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| tlog |" in out and "| reader | tried |" in out
    assert list(tmp_path.iterdir()) == []  # the generated inputs are removed
