"""``flightsvc fuzz live``: the hostile datagrams, the flooder, the log reading, and one bounded run
of the whole path (a service child, the mock GCS tracking, 2,000 hostile datagrams)."""

from __future__ import annotations

import asyncio
import json
import socket
from collections import Counter
from pathlib import Path

import pytest

from flightsvc.cli import main
from flightsvc.lab.fuzz._live_flood import KINDS, HostileDatagrams, candidate_sources, flood
from flightsvc.lab.fuzz.live import GCS_IDS, LiveFuzzConfig, LogSummary, run_live_fuzz


def test_hostile_datagrams_are_seeded_cover_every_kind_and_never_speak_for_the_gcs() -> None:
    a, b = HostileDatagrams(3), HostileDatagrams(3)
    drawn = [a.next() for _ in range(3000)]
    assert drawn == [b.next() for _ in range(3000)]          # the same seed, the same flood
    assert drawn != [HostileDatagrams(4).next() for _ in range(3000)]
    kinds = Counter(kind for kind, _ in drawn)
    assert set(kinds) == set(KINDS)
    assert all(GCS_IDS not in candidate_sources(data) for _, data in drawn)
    assert max(len(data) for _, data in drawn) < 2048      # datagrams, not jumbo blobs


def testcandidate_sources_reads_every_header_that_fits() -> None:
    assert candidate_sources(bytes([0xFD, 1, 0, 0, 0, 250, 190])) == {(250, 190)}
    assert candidate_sources(bytes([0xFD, 1, 0, 0, 0, 250])) == set()   # header cut short
    assert candidate_sources(bytes([7, 0xFE, 1, 0, 250, 190, 0xFD])) == {(250, 190)}


def test_flood_sends_what_it_counts() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(2.0)
        result = flood(tx, rx.getsockname(), HostileDatagrams(0), count=200, rate_hz=5000.0, seconds=10.0)
        got = 0
        try:
            while True:  # until the socket is empty
                rx.recvfrom(4096)
                got += 1
                rx.settimeout(0.2)
        except TimeoutError:
            pass
    assert result["sent"] == 200 == sum(result["by_kind"].values())  # type: ignore[attr-defined]
    assert got == 200  # loopback, well below the socket's buffer
    assert result["t_end"] >= result["t_start"]  # type: ignore[operator]


def test_log_summary_counts_levels_tracebacks_and_masks_numbers() -> None:
    text = "\n".join([
        "2026-12-25 07:38:33,542 INFO    mav_bridge.camera: command 2005 from 255/190 -> ACCEPTED",
        "2026-12-25 07:38:33,543 WARNING mav_bridge.gimbal: gimbal: primary control now 1/1, not us",
        "2026-12-25 07:38:34,543 WARNING mav_bridge.gimbal: gimbal: primary control now 2/7, not us",
        "2026-12-25 07:38:35,000 ERROR   flightsvc.service: processing the frame at 12 us failed",
        "Traceback (most recent call last):",
        '  File "x.py", line 1, in <module>',
        "ValueError: boom",
    ])
    log = LogSummary.of(text)
    assert log.by_level == {"INFO": 1, "WARNING": 2, "ERROR": 1}
    assert log.tracebacks == 1 and log.exceptions == 2
    assert log.messages[0] == ("WARNING mav_bridge.gimbal: gimbal: primary control now N/N, not us", 2)


def test_config_is_checked(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        LiveFuzzConfig(rate_hz=0.0)
    with pytest.raises(ValueError, match="datagrams"):
        LiveFuzzConfig(datagrams=0)
    with pytest.raises(SystemExit, match="fuzz live: rate_hz"):   # the command says so, no traceback
        main(["fuzz", "live", "--rate", "0"])
    with pytest.raises(SystemExit) as exc:  # argparse: usage, the reason, exit code 2
        main(["fuzz", "live", "--size", "big"])
    assert exc.value.code == 2 and "expected WIDTHxHEIGHT" in capsys.readouterr().err


@pytest.mark.slow
def test_a_short_live_flood_leaves_the_service_obeying(tmp_path: Path) -> None:
    """2,000 hostile datagrams at a real service child while the mock GCS tracks: no crash, nothing
    in the log, the service still streams tracking status, sends its heartbeat and ACCEPTs a fresh
    track command afterwards (bounds on counts only: the machine may be loaded)."""
    cfg = LiveFuzzConfig(datagrams=2_000, rate_hz=2_000.0, seconds=20.0, phase_s=2.0, tracker="csrt",
                         lead_s=3.0, command_scene_s=1.0, check_s=5.0, log=tmp_path / "service.log")
    lines: list[str] = []
    report = asyncio.run(run_live_fuzz(cfg, lines.append))
    assert report.flood["sent"] == 2_000 and set(report.flood["by_kind"]) == set(KINDS)
    assert report.crashes == 0 and report.exit_code == 0
    assert report.exceptions == 0, report.log.messages
    assert report.log.lines < 2_000  # the hostile commands are not logged one line each
    post = report.post
    assert post.alive and post.metrics_up and post.heartbeats >= 1
    assert post.track_result == 0 and post.active_after >= 1
    for name, phase in report.phases.items():
        assert phase.status >= 1, name                    # the stream never stopped for a window
        assert phase.probes >= 1, name
    assert report.phases["before"].probes_unanswered == 0
    assert report.counters["mavlink_decoded"] > 100        # the flood reached the service's decoder
    assert report.ok
    assert "service.log" in str(cfg.log) and (tmp_path / "service.log").stat().st_size > 0
    text = "\n".join(report.lines())
    assert "verdict: OK" in text and "during" in text
    out = tmp_path / "live.json"
    report.write_json(out)
    doc = json.loads(out.read_text())
    assert doc["ok"] is True and doc["flood"]["sent"] == 2_000 and set(doc["phases"]) == {
        "before", "during", "after"}
