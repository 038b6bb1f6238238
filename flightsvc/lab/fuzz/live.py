"""``flightsvc fuzz live``: hostile MAVLink datagrams thrown at a running service while a ground
station tracks a target, and what the ground station sees before, during and after.

The service runs as it flies, ``flightsvc run --source synthetic ... --metrics`` in a child process
at normal priority (the command line of ``bench service``:
:func:`flightsvc.lab.bench_service.service_command`), its ``udpout`` link to the mock autopilot
(vehicle, gimbal, QGC-like GCS) in this process. The GCS (sysid 250, so that the hostile traffic's
usual 255/190 is a *second*, hostile ground station) draws the target's true box and sends the
track command, asks for CAMERA_TRACKING_IMAGE_STATUS at ``status_hz`` and sends a probe
(REQUEST_MESSAGE(CAMERA_INFORMATION)) at ``probe_hz`` throughout, timing each COMMAND_ACK.

After a quiet window, a flooder process (``python -m flightsvc.lab.fuzz._live_flood``, niced)
sends ``datagrams`` hostile datagrams (:class:`~flightsvc.lab.fuzz._live_flood.HostileDatagrams`)
at ``rate_hz`` from the mock's own UDP socket (a duplicate of its descriptor: the service's
connected ``udpout`` socket hears no other address, and on a radio link the attacker shares the
channel anyway). They reach every handler: no allow-list, no signing, as the service runs by
default, so hostile track and stream commands are obeyed; that is the protocol's nature without
signing, and the figures show what it costs the operator. Then a second quiet window, and the
checks: the service still runs and sends its heartbeat, a fresh track command (the target's true
box where the scene says it is in view, else the image centre) is ACCEPTED and followed by ACTIVE
statuses, the metrics endpoint answers. Finally SIGTERM, and the service's log is read back.

Figures (:class:`LiveFuzzReport`): datagrams sent by kind, crashes (the service ending on its own),
exceptions in its log (tracebacks, ERROR lines), per window the status rate at the GCS, its active
share and longest gap, the camera's heartbeat rate, the probes' ACK latency (p50 / p99 / max, from
the first transmission, retries counted), and the service's frame rate, decoded messages and CPU;
the kernel's drops at the service's socket; the post-flood checks. Nothing is asserted about speed.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, Final

from flightsvc.errors import FlightsvcError
from flightsvc.lab._bench_gcs import CAMERA
from flightsvc.lab._proc import cpu_seconds, free_port
from flightsvc.lab.bench_service_report import Quantiles
from flightsvc.lab.fuzz._live_report import (
    PHASES,
    LiveFuzzConfig,
    LiveFuzzReport,
    LogSummary,
    PhaseFigures,
    PostChecks,
)
from flightsvc.stats import MetricsReading, scrape_metrics

__all__ = ["GCS_IDS", "PHASES", "LiveFuzzConfig", "LiveFuzzError", "LiveFuzzReport", "LogSummary",
           "PhaseFigures", "PostChecks", "run_live_fuzz"]

GCS_IDS: Final = (250, 190)
_REQUEST_MESSAGE, _CAMERA_INFORMATION, _ACTIVE = 512, 259, 1
_COUNTERS: Final = ("frames", "frame_errors", "tracker_errors", "commands", "mavlink_decoded",
                    "mavlink_bad_crc", "mavlink_garbage_bytes", "frames_dropped")


class LiveFuzzError(FlightsvcError):
    """The live fuzz could not run (the service did not start, the flooder failed, ...)."""


def udp_drops(port: int) -> int | None:
    """The kernel's drop count of the IPv4 UDP socket bound to ``port`` (``/proc/net/udp``)."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        fields = line.split()
        if len(fields) > 12 and int(fields[1].rsplit(":", 1)[1], 16) == port:
            return int(fields[-1])
    return None


@dataclasses.dataclass(slots=True)
class _Sample:
    """The service's counters and CPU at one moment."""

    t_s: float
    reading: MetricsReading | None
    cpu_s: float | None


class _Run:
    """One live fuzz: the mock and its GCS, the service child, the probes and the samples."""

    def __init__(self, cfg: LiveFuzzConfig, say: Callable[[str], None]) -> None:
        from flightsvc.lab.scenario import closed_loop_mock_config, closed_loop_spec
        from sim import Scene
        from sim.mock_autopilot import Flavour, MockAutopilot

        self.cfg, self.say = cfg, say
        self.spec = closed_loop_spec(seed=cfg.scene_seed, fps=cfg.fps, width=cfg.width, height=cfg.height)
        mock_cfg = closed_loop_mock_config(self.spec, Flavour.parse(cfg.flavour), gcs=True, offset_norm=0.2,
                                           aim_time_s=cfg.command_scene_s)
        assert mock_cfg.gcs is not None
        mock_cfg = dataclasses.replace(mock_cfg, gcs=dataclasses.replace(
            mock_cfg.gcs, system_id=GCS_IDS[0], component_id=GCS_IDS[1],
            tracking_status_interval_us=round(1e6 / cfg.status_hz)))
        self.mock = MockAutopilot(mock_cfg)
        assert self.mock.gcs is not None
        self.gcs = self.mock.gcs
        self.scene = Scene(self.spec)
        self.metrics_port = free_port(socket.SOCK_STREAM)
        self.probes: list[Any] = []
        self.proc: subprocess.Popen[str] | None = None
        self.start_s = 0.0
        self.crashed = False

    # ---------------------------------------------------------------------------- helpers
    def alive(self) -> bool:
        if self.proc is None or self.proc.poll() is None:
            return True
        self.crashed = True
        return False

    async def sample(self) -> _Sample:
        reading: MetricsReading | None = None
        with contextlib.suppress(OSError, TimeoutError, ValueError):
            reading = await scrape_metrics("127.0.0.1", self.metrics_port, timeout_s=5.0)
        assert self.proc is not None
        return _Sample(time.monotonic(), reading, cpu_seconds(self.proc.pid))

    async def wait(self, runner: Any, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if not self.alive():
                code = self.proc.returncode if self.proc is not None else None
                raise LiveFuzzError(f"the service exited with code {code} while waiting for {what}")
            if time.monotonic() > deadline:
                raise LiveFuzzError(f"timed out after {timeout_s:g} s waiting for {what}")
            with contextlib.suppress(TimeoutError):
                await runner.wait_until(predicate, 0.25)

    async def sleep_watching(self, seconds: float) -> None:
        """Sleep, noticing a service that ended (then return early)."""
        end = time.monotonic() + seconds
        while self.alive():
            left = end - time.monotonic()
            if left <= 0:
                return
            await asyncio.sleep(min(0.25, left))

    def truth_box(self) -> tuple[tuple[float, float, float, float], bool]:
        """The target's true box now, normalised (else the image centre), and which it is."""
        t_us = round((time.monotonic() - self.start_s) * 1e6)
        box = self.scene.visibility_at(t_us, self.mock.gimbal_attitude()).box
        if box is None:
            return (0.4, 0.4, 0.6, 0.6), False
        w, h = self.cfg.width, self.cfg.height
        return (box.x / w, box.y / h, (box.x + box.w) / w, (box.y + box.h) / h), True

    async def probe_loop(self) -> None:
        period = 1.0 / self.cfg.probe_hz
        nxt = time.monotonic()
        while True:
            self.probes.append(self.gcs.send_command(CAMERA, _REQUEST_MESSAGE, float(_CAMERA_INFORMATION)))
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))

    # ---------------------------------------------------------------------------- figures
    def phase(self, t0_s: float, t1_s: float, s0: _Sample, s1: _Sample) -> PhaseFigures:
        from sim.mock_autopilot import CommandState, Direction

        rec = self.mock.recorder
        since, until = round(t0_s * 1e6), round(t1_s * 1e6)
        statuses = rec.messages("CAMERA_TRACKING_IMAGE_STATUS", Direction.RX, source=CAMERA,
                                since_us=since, until_us=until)
        stamps = [since, *(m.t_us for m in statuses), until]
        gap = max(b - a for a, b in itertools.pairwise(stamps)) / 1e3
        probes = [h for h in self.probes if h.sent_us and since <= h.sent_us[0] < until]
        answered = [(h.ack_us - h.sent_us[0]) / 1e3 for h in probes
                    if h.state is CommandState.DONE and h.ack_us is not None]
        dt = s1.t_s - s0.t_s

        def rate(name: str) -> float | None:
            if s0.reading is None or s1.reading is None or dt <= 0:
                return None
            return (s1.reading.counter(name) - s0.reading.counter(name)) / dt

        cpu = (100.0 * (s1.cpu_s - s0.cpu_s) / dt if s0.cpu_s is not None and s1.cpu_s is not None
               and dt > 0 else None)
        return PhaseFigures(
            t0_s=t0_s, t1_s=t1_s, status=len(statuses),
            status_active=sum(1 for m in statuses if int(m.msg.tracking_status) & _ACTIVE),
            status_max_gap_ms=gap,
            heartbeats=rec.count("HEARTBEAT", Direction.RX, source=CAMERA, since_us=since, until_us=until),
            ack=Quantiles.of_values(answered), probes=len(probes),
            probes_retried=sum(1 for h in probes if h.attempts > 1),
            probes_unanswered=len(probes) - len(answered), fps=rate("frames"),
            decoded_hz=rate("mavlink_decoded"), cpu_percent=cpu)

    def active_since(self, t_us: int) -> int:
        from sim.mock_autopilot import Direction

        return self.mock.recorder.count(
            "CAMERA_TRACKING_IMAGE_STATUS", Direction.RX, source=CAMERA, since_us=t_us,
            where=lambda m: bool(int(m.msg.tracking_status) & _ACTIVE))


async def _flood(run: _Run, runner: Any) -> tuple[dict[str, Any], _Sample, int | None]:
    """Start the flooder on the mock's socket, watch the service while it runs; its account, the
    sample taken as it started, and the kernel drops at the service's socket meanwhile."""
    cfg = run.cfg
    fd, peer = runner.fileno, runner.peer
    if fd is None or peer is None:
        raise LiveFuzzError("the mock autopilot has no socket or has not heard the service")
    cmd = [sys.executable, "-m", "flightsvc.lab.fuzz._live_flood", "--fd", str(fd),
           "--to", f"{peer[0]}:{peer[1]}", "--count", str(cfg.datagrams), "--rate", f"{cfg.rate_hz:g}",
           "--seconds", f"{cfg.seconds:g}", "--seed", str(cfg.seed), "--nice", str(cfg.flood_nice),
           "--ours", f"{CAMERA[0]},{CAMERA[1]}", "--gcs", f"{GCS_IDS[0]},{GCS_IDS[1]}"]
    proc = await asyncio.create_subprocess_exec(*cmd, stdout=asyncio.subprocess.PIPE,
                                                stderr=asyncio.subprocess.PIPE, pass_fds=(fd,))
    assert proc.stdout is not None
    try:
        ready = await asyncio.wait_for(proc.stdout.readline(), 60.0)
        if ready.strip() != b"ready":
            raise LiveFuzzError(f"the flooder did not start: {ready!r}")
        drops0 = udp_drops(int(peer[1]))
        started = await run.sample()
        done = asyncio.ensure_future(proc.communicate())
        last = time.monotonic()
        while not done.done():
            await asyncio.wait([done], timeout=0.5)
            if not run.alive():
                run.say(f"the service exited with code {run.proc.returncode if run.proc else '?'} "
                        "during the flood")
                proc.send_signal(signal.SIGINT)  # the flooder stops and still reports
                break
            if time.monotonic() - last >= 5.0:
                last = time.monotonic()
                run.say(_progress(run, last - started.t_s))
        try:
            out, err = await asyncio.wait_for(done, 10.0)
        except TimeoutError:
            raise LiveFuzzError("the flooder did not stop") from None
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    drops1 = udp_drops(int(peer[1]))
    lines = out.decode().strip().splitlines()
    if (proc.returncode != 0 and not run.crashed) or not lines:
        raise LiveFuzzError(f"the flooder failed (code {proc.returncode}): {err.decode()[-2000:]}")
    result: dict[str, Any] = json.loads(lines[-1])
    drops = drops1 - drops0 if drops0 is not None and drops1 is not None else None
    return result, started, drops


def _progress(run: _Run, elapsed_s: float) -> str:
    from sim.mock_autopilot import Direction

    now_us = round(time.monotonic() * 1e6)
    n = run.mock.recorder.count("CAMERA_TRACKING_IMAGE_STATUS", Direction.RX, source=CAMERA,
                                since_us=now_us - 5_000_000)
    recent = [h for h in run.probes if h.sent_us and h.sent_us[0] >= now_us - 6_000_000
              and h.sent_us[0] < now_us - 1_000_000]
    answered = sum(1 for h in recent if h.ack_us is not None)
    return (f"  flood {elapsed_s:5.1f} s: tracking status {n / 5.0:.1f}/s, probes answered "
            f"{answered}/{len(recent)}, service alive")


async def run_live_fuzz(cfg: LiveFuzzConfig, progress: Callable[[str], None] | None = None) -> LiveFuzzReport:
    """Run the live fuzz (see the module docstring); ``progress`` gets a status line now and then."""
    from flightsvc.lab.bench_service import ServiceBenchConfig, service_command
    from sim.mock_autopilot import MockAutopilotRunner

    say = progress or (lambda _line: None)
    run = _Run(cfg, say)
    mav_port = free_port(socket.SOCK_DGRAM)
    run.start_s = time.monotonic() + cfg.lead_s
    budget = (cfg.startup_timeout_s + cfg.command_scene_s + 2 * cfg.phase_s + cfg.seconds + cfg.check_s
              + 60.0)
    svc_cfg = ServiceBenchConfig(width=cfg.width, height=cfg.height, fps=cfg.fps, events=cfg.events,
                                 tracker=cfg.tracker, flavour=cfg.flavour, seed=cfg.scene_seed)
    cmd = service_command(svc_cfg, mav_port, run.metrics_port, run.start_s, budget)
    if cfg.allow_list:
        cmd += ["--allow-sysid", str(GCS_IDS[0])]
    load0 = os.getloadavg()[0]
    log_file: IO[str] = (cfg.log.open("w+") if cfg.log is not None else tempfile.TemporaryFile(  # noqa: SIM115
        mode="w+", prefix="flightsvc-fuzz-live-"))
    with log_file as log:
        try:
            async with MockAutopilotRunner(run.mock, f"udpin://127.0.0.1:{mav_port}", tick_s=0.005) as runner:
                # the child's own interpreter and our own arguments; Popen returns at once
                run.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,  # noqa: S603, ASYNC220
                                            text=True)
                say(f"service started (pid {run.proc.pid}): {' '.join(cmd[1:])}")
                return await _session(run, runner, cmd, load0, log)
        finally:
            if run.proc is not None and run.proc.poll() is None:
                run.proc.kill()
                run.proc.wait(timeout=10)


async def _session(run: _Run, runner: Any, cmd: list[str], load0: float, log: IO[str]) -> LiveFuzzReport:
    from sim.mock_autopilot import Direction

    cfg, gcs, say = run.cfg, run.gcs, run.say
    proc = run.proc
    assert proc is not None

    def discovered() -> bool:
        cam = gcs.cameras.get(CAMERA)
        return cam is not None and cam.discovered

    await run.wait(runner, discovered, cfg.startup_timeout_s + cfg.lead_s, "the camera's discovery")
    await run.wait(runner, lambda: time.monotonic() - run.start_s >= cfg.command_scene_s,
                   cfg.startup_timeout_s, "the command time")
    box, _ = run.truth_box()
    track = gcs.track_rectangle(CAMERA, *box)
    await run.wait(runner, lambda: track.done, 15.0, "the first track command's ACK")
    if track.result != 0:
        raise LiveFuzzError(f"the service answered the first track command with {track.result}")
    say(f"tracking {tuple(round(v, 3) for v in box)}: ACK {track.result}")
    first = await run.sample()
    prober = asyncio.create_task(run.probe_loop(), name="live-fuzz-probes")
    try:
        await run.sleep_watching(1.0)
        s_before = await run.sample()
        await run.sleep_watching(cfg.phase_s)
        s_flood0 = await run.sample()
        say(f"before: {run.phase(s_before.t_s, s_flood0.t_s, s_before, s_flood0).status_hz:.1f} "
            f"tracking statuses/s; flooding {cfg.datagrams} datagrams at {cfg.rate_hz:g}/s")
        flood, s_started, drops = await _flood(run, runner)
        s_flood1 = await run.sample()
        say(f"flood over: {flood['sent']} sent in {flood['t_end'] - flood['t_start']:.1f} s")
        await run.sleep_watching(cfg.phase_s)
        s_after = await run.sample()
    finally:
        prober.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await prober
    alive = run.alive()
    # the checks: a fresh track command, ACTIVE statuses after it (meanwhile the last probes' ACKs)
    box, on_truth = run.truth_box()
    fresh = gcs.track_rectangle(CAMERA, *box)
    active = 0
    if alive:
        with contextlib.suppress(LiveFuzzError):
            await run.wait(runner, lambda: fresh.done, cfg.check_s + 5.0, "the fresh track command's ACK")
        if fresh.ack_us is not None:
            t_ack = fresh.ack_us
            with contextlib.suppress(LiveFuzzError):
                await run.wait(runner, lambda: run.active_since(t_ack) >= 3, cfg.check_s, "ACTIVE statuses")
            active = run.active_since(t_ack)
    last = await run.sample()
    phases = {"before": run.phase(s_before.t_s, s_flood0.t_s, s_before, s_flood0),
              "during": run.phase(flood["t_start"], flood["t_end"], s_started, s_flood1),
              "after": run.phase(flood["t_end"], s_after.t_s, s_flood1, s_after)}
    post = PostChecks(
        alive=alive, heartbeats=phases["after"].heartbeats, track_result=fresh.result,
        track_ack_ms=(fresh.ack_us - fresh.sent_us[0]) / 1e3 if fresh.ack_us and fresh.sent_us else None,
        track_box=box, track_on_truth=on_truth, active_after=active,
        metrics_up=last.reading is not None and run.alive())
    crashes = int(run.crashed or not run.alive())
    exit_code = _stop(proc) if not crashes else proc.returncode
    log.flush()
    log.seek(0)
    log_text = log.read()
    counters = ({name: last.reading.counter(name) - (first.reading.counter(name) if first.reading else 0)
                 for name in _COUNTERS} if last.reading is not None else {})
    statuses = run.mock.recorder.count("CAMERA_TRACKING_IMAGE_STATUS", Direction.RX, source=CAMERA)
    return LiveFuzzReport(
        config=cfg, command=cmd, flood=flood, phases=phases, crashes=crashes, exit_code=exit_code,
        log=LogSummary.of(log_text), post=post, counters=counters, udp_drops=drops,
        load_avg=(load0, os.getloadavg()[0]),
        extra={"gcs_unmatched_acks": gcs.unmatched_acks, "statuses_total": statuses})


def _stop(proc: subprocess.Popen[str]) -> int | None:
    """SIGTERM (the service shuts down cleanly) and its exit code; killed after 20 s (``None``)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
            return None
    return proc.returncode
