"""Coverage-guided fuzzing of the MAVLink harnesses with atheris (libFuzzer), one process per target.

:func:`run_target` starts ``python -m flightsvc.lab.fuzz.worker TARGET`` on a corpus directory
(seeded from :func:`flightsvc.lab.fuzz.mavlink.seed_corpus` when empty), for a number of runs
(``-runs=N``: the bounded, seeded in-suite run) or of seconds (``-max_total_time``: a campaign),
and reads what libFuzzer reported: executions, edge coverage (``cov``), features (``ft``), corpus
size, executions per second, and the crash files it wrote. :func:`run_campaign` runs every target
in turn for its share of the time (restarting a target after a crash with the time left, so one
finding does not end its run) and :func:`campaign_table` prints the figures.

``flightsvc fuzz mavlink --seconds 600`` is the ten-minute campaign; a crash file replays with
``flightsvc fuzz mavlink --replay FILE --target NAME``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Final

__all__ = [
    "CAMPAIGN_TARGETS",
    "TARGET_NAMES",
    "AtherisResult",
    "campaign_table",
    "parse_libfuzzer",
    "replay",
    "run_campaign",
    "run_target",
    "write_seed_corpus",
]

TARGET_NAMES: Final = ("codec", "camera", "gimbal", "mixed")
"""The targets of :data:`flightsvc.lab.fuzz.mavlink.TARGETS`, without importing it (``mixed``:
the three in one process, for a short run with one start-up)."""
CAMPAIGN_TARGETS: Final = ("codec", "camera", "gimbal")

CAMPAIGN_INSTRUMENT: Final = ("mav_bridge", "pymavlink", "flightsvc.lab.fuzz")
"""What a campaign instruments: the harnesses, ``mav_bridge`` and pymavlink's generated decoder."""

_STATUS = re.compile(r"^#(\d+)\s+(?:INITED|NEW|REDUCE|pulse|DONE|RELOAD)\s+cov: (\d+) ft: (\d+)"
                     r"(?: corp: (\d+)/\S+)?.*?(?:exec/s: (\d+))?", re.MULTILINE)
_DONE = re.compile(r"^Done (\d+) runs in (\d+) second", re.MULTILINE)
_ARTIFACT = re.compile(r"Test unit written to (\S+)")
_UNCAUGHT = re.compile(r"=== Uncaught Python exception: ===\n(.+)")


@dataclass(frozen=True, slots=True)
class AtherisResult:
    """What one atheris process reported (``executions`` from its last status line)."""

    target: str
    returncode: int
    executions: int
    coverage: int
    features: int
    corpus_size: int
    exec_per_s: float
    wall_s: float
    crashes: tuple[str, ...]
    errors: tuple[str, ...]
    """The exception line of each crash (``ValueError: ...``)."""
    log: str

    @property
    def ok(self) -> bool:
        """Ended by its run or time limit, with no crash."""
        return self.returncode == 0 and not self.crashes


def write_seed_corpus(directory: Path, target: str) -> Path:
    """Put the target's seed inputs into ``directory`` (kept as they are if already there)."""
    from flightsvc.lab.fuzz.mavlink import seed_corpus

    directory.mkdir(parents=True, exist_ok=True)
    for i, data in enumerate(seed_corpus()[target]):
        path = directory / f"seed-{i:03d}"
        if not path.exists():
            path.write_bytes(data)
    return directory


def parse_libfuzzer(text: str) -> dict[str, int | float]:
    """Executions, coverage, features, corpus size and exec/s from libFuzzer's output."""
    out: dict[str, int | float] = {"executions": 0, "coverage": 0, "features": 0,
                                   "corpus_size": 0, "exec_per_s": 0.0}
    for m in _STATUS.finditer(text):
        out["executions"] = int(m[1])
        out["coverage"], out["features"] = int(m[2]), int(m[3])
        if m[4] is not None:
            out["corpus_size"] = int(m[4])
        if m[5] is not None:
            out["exec_per_s"] = float(m[5])
    done = list(_DONE.finditer(text))
    if done:
        runs, secs = int(done[-1][1]), int(done[-1][2])
        out["executions"] = max(int(out["executions"]), runs)
        if secs:
            out["exec_per_s"] = runs / secs
    return out


def run_target(target: str, corpus_dir: Path, artifacts_dir: Path, *, seconds: float | None = None,
               runs: int | None = None, seed: int = 1, niceness: int = 0,
               instrument: tuple[str, ...] | None = None, max_len: int = 4096,
               log_path: Path | None = None) -> AtherisResult:
    """One atheris process on ``corpus_dir`` (seeded first); crash files go to ``artifacts_dir``."""
    if target not in TARGET_NAMES:
        raise ValueError(f"unknown fuzz target {target!r} (known: {', '.join(TARGET_NAMES)})")
    if (seconds is None) == (runs is None):
        raise ValueError("give exactly one of seconds and runs")
    write_seed_corpus(corpus_dir, target)
    artifacts_dir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "flightsvc.lab.fuzz.worker", target]
    if instrument is not None:
        cmd.append("--instrument=" + ",".join(instrument))
    cmd += [f"-seed={seed}", f"-max_len={max_len}", "-timeout=20", "-rss_limit_mb=3072",
            f"-artifact_prefix={artifacts_dir}/", "-print_final_stats=1"]
    cmd.append(f"-runs={runs}" if runs is not None else f"-max_total_time={max(1, round(seconds or 0))}")
    cmd.append(str(corpus_dir))
    nice = shutil.which("nice")
    if niceness and nice is not None:
        cmd = [nice, "-n", str(niceness), *cmd]
    limit = (seconds or 0) + 600 if seconds is not None else 1800
    t0 = time.monotonic()
    env = {**os.environ, "PYTHONHASHSEED": "0"}  # with -seed, the same run every time
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=limit, check=False,  # noqa: S603
                          env=env)
    wall = time.monotonic() - t0
    text = done.stdout + done.stderr
    if log_path is not None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        log_path.write_text(text, encoding="utf-8")
    figures = parse_libfuzzer(text)
    return AtherisResult(
        target=target, returncode=done.returncode, executions=int(figures["executions"]),
        coverage=int(figures["coverage"]), features=int(figures["features"]),
        corpus_size=int(figures["corpus_size"]), exec_per_s=float(figures["exec_per_s"]),
        wall_s=wall, crashes=tuple(_ARTIFACT.findall(text)),
        errors=tuple(m.strip() for m in _UNCAUGHT.findall(text)), log=text[-4000:])


def run_campaign(out_dir: Path, *, seconds: float = 600.0, targets: tuple[str, ...] = CAMPAIGN_TARGETS,
                 seed: int = 1, niceness: int = 15, restarts: int = 3,
                 instrument: tuple[str, ...] = CAMPAIGN_INSTRUMENT) -> list[AtherisResult]:
    """Every target in turn for ``seconds / len(targets)``; corpora under ``out_dir/corpus``, crash
    files under ``out_dir/crashes``, logs and ``summary.json`` in ``out_dir``."""
    results: list[AtherisResult] = []
    share = seconds / len(targets)
    for target in targets:
        deadline = time.monotonic() + share
        attempt = 0
        while True:
            left = deadline - time.monotonic()
            if left < 5 and attempt:
                break
            result = run_target(target, out_dir / "corpus" / target, out_dir / "crashes" / target,
                                seconds=max(5.0, left), seed=seed + attempt, niceness=niceness,
                                instrument=instrument, log_path=out_dir / f"{target}-{attempt}.log")
            results.append(result)
            attempt += 1
            if not result.crashes or attempt > restarts:
                break
    (out_dir / "summary.json").write_text(json.dumps(
        [{k: v for k, v in asdict(r).items() if k != "log"} for r in results], indent=2) + "\n",
        encoding="utf-8")
    return results


def campaign_table(results: list[AtherisResult]) -> str:
    """The figures as a Markdown table (one row per atheris process)."""
    rows = ["| target | wall s | executions | exec/s | cov | ft | corpus | crashes | exit |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    rows += [f"| {r.target} | {r.wall_s:.0f} | {r.executions} | {r.exec_per_s:.0f} | {r.coverage} | "
             f"{r.features} | {r.corpus_size} | {len(r.crashes)} | {r.returncode} |" for r in results]
    return "\n".join(rows)


def replay(target: str, path: Path) -> None:
    """Run one input (a crash file) through its target in this process; raises what it raised."""
    from flightsvc.lab.fuzz.mavlink import TARGETS

    TARGETS[target](path.read_bytes())
