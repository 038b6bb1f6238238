"""The dependency rules (import-linter contracts in pyproject.toml) hold, and can fail."""

from __future__ import annotations

import pkgutil
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import flightsvc

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("flightsvc", "perception", "mav_bridge", "sim", "pinhole")
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _contracts() -> list[dict[str, object]]:
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    contracts: list[dict[str, object]] = doc["tool"]["importlinter"]["contracts"]
    return contracts


def _lint(cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(LINT_IMPORTS), "--no-cache"], cwd=cwd, capture_output=True, text=True,
                          timeout=120, check=False)


def test_the_runtime_contract_names_every_runtime_module() -> None:
    (runtime,) = [c for c in _contracts() if str(c["name"]).startswith("the runtime")]
    listed = set(runtime["source_modules"])  # type: ignore[arg-type]
    modules = {f"flightsvc.{m.name}" for m in pkgutil.iter_modules(flightsvc.__path__)}
    lab_or_entry = {"flightsvc.lab", "flightsvc.cli", "flightsvc.__main__"}
    assert modules - lab_or_entry == listed, "add new runtime modules to the contract"


@pytest.mark.skipif(not LINT_IMPORTS.exists(), reason="import-linter is not installed")
def test_the_contracts_hold() -> None:
    done = _lint(ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"Contracts: {len(_contracts())} kept, 0 broken." in done.stdout


@pytest.mark.slow
@pytest.mark.skipif(not LINT_IMPORTS.exists(), reason="import-linter is not installed")
@pytest.mark.parametrize(("module", "source", "contract"), [
    # a runtime module that reaches the simulator through a lab module (an indirect import)
    ("flightsvc/service/bad.py", "import flightsvc.lab.scenario\n", "the runtime (what flies)"),
    ("perception/bad.py", "import flightsvc.errors\n", "perception and mav_bridge import nothing"),
    ("sim/bad.py", "import perception.tracking\n", "sim imports only perception's data types"),
    ("flightsvc/io/bad.py", "from perception.events import _voxel\n", "private modules"),
    ("pinhole/bad.py", "import perception.types\n", "pinhole (the one camera intrinsics type"),
])
def test_a_violation_breaks_its_contract(tmp_path: Path, module: str, source: str, contract: str) -> None:
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg,
                        ignore=shutil.ignore_patterns("__pycache__", "*.npz", "weights"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    assert _lint(tmp_path).returncode == 0  # the copy is as clean as the tree
    (tmp_path / module).write_text(source, encoding="utf-8")
    done = _lint(tmp_path)
    assert done.returncode == 1, done.stdout
    assert "1 broken" in done.stdout
    broken = done.stdout.split("Broken contracts")[1]
    assert contract in broken
