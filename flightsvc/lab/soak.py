"""``flightsvc bench soak``: a long flight of the whole service, watched for leaks.

The service runs as it flies (``flightsvc run`` in a child process: the live synthetic camera, the
configured tracker, ``--record`` and ``--mqtt`` on, its metrics endpoint) against the mock
autopilot and ground station in this process and a real Mosquitto broker started here. The
operator draws the target's true box again every ``retarget_s`` (so commands, tracker restarts and
the gimbal hand-over repeat all flight long; when the target is out of view no command is sent),
an MQTT client counts the messages (tracks, health) that reach the broker. Every ``sample_s`` the
child is sampled from outside (``/proc/PID``: resident memory, native threads, open file
descriptors, CPU) and from its metrics (asyncio tasks, Python threads, frames, MQTT and recorder
counters).

Verdict (:class:`SoakReport`): after the warm-up (``warmup_s``, default a tenth of the flight,
at least 60 s), the RSS growth (median of the last tenth of the samples against the median of the
first tenth after the warm-up, percent) and the range of threads, descriptors and tasks; the
flight's recording is opened again at the end and its frames counted. Plot: the four curves
against time (``soak.png``). Nothing is asserted about speed.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import os
import shutil
import socket
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flightsvc.errors import FlightsvcError
from flightsvc.lab._bench_gcs import CAMERA
from flightsvc.lab._proc import free_port, resources
from flightsvc.stats import scrape_metrics

__all__ = ["SoakConfig", "SoakError", "SoakReport", "SoakSample", "run_soak"]


class SoakError(FlightsvcError):
    """The soak could not run (no broker binary, the service did not start, ...)."""


@dataclass(frozen=True, slots=True)
class SoakConfig:
    out: Path
    """A new directory: the recording, the broker's files, ``soak.json``, ``soak.png``."""
    minutes: float = 60.0
    width: int = 320
    height: int = 240
    fps: float = 15.0
    events: bool = False
    """Event simulation too (an hour of events is tens of GB of recording)."""
    tracker: str = "fusion"
    flavour: str = "ardupilot"
    seed: int = 7
    sample_s: float = 10.0
    retarget_s: float = 60.0
    warmup_s: float | None = None
    mqtt: bool = True
    record: bool = True
    source_options: tuple[tuple[str, str], ...] = ()
    """Extra driver options, e.g. ``(("event_flood_hz", "5e7"),)``: memory under an event flood."""
    tracker_period_ms: float | None = None
    """Fault injection: the tracker slowed to this period (``run --fault-tracker-period-ms``)."""

    def __post_init__(self) -> None:
        for name in ("minutes", "fps", "sample_s", "retarget_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if self.warmup_s is not None and not (math.isfinite(self.warmup_s) and self.warmup_s >= 0):
            raise ValueError(f"warmup_s must be finite and >= 0, got {self.warmup_s}")

    @property
    def seconds(self) -> float:
        return self.minutes * 60.0

    @property
    def warmup(self) -> float:
        return self.warmup_s if self.warmup_s is not None else max(60.0, self.seconds / 10.0)


@dataclass(frozen=True, slots=True)
class SoakSample:
    t_s: float
    """Since the first track command."""
    rss_mb: float
    threads: int
    """Native threads of the process (``/proc``: torch, OpenCV and Python threads)."""
    fds: int
    tasks: int
    python_threads: int
    frames: int
    mqtt_published: int
    mqtt_received: int
    """Track messages the soak's own MQTT client received from the broker so far."""
    recorder_dropped: int
    cpu_s: float
    tracker_state: str | None


@dataclass(frozen=True, slots=True)
class SoakReport:
    config: SoakConfig
    command: list[str]
    samples: list[SoakSample]
    retargets: int
    """Track commands sent (the operator draws only when the target is in view)."""
    retargets_accepted: int
    exit_code: int | None
    recorded_frames: int | None
    recording_error: str | None
    load_avg_end: tuple[float, float, float]
    extra: dict[str, Any] = field(default_factory=dict)

    def _after_warmup(self) -> list[SoakSample]:
        return [s for s in self.samples if s.t_s >= self.config.warmup]

    @property
    def rss_growth_pct(self) -> float | None:
        """Median RSS of the last tenth of the post-warm-up samples over that of the first tenth."""
        import statistics

        rest = self._after_warmup()
        if len(rest) < 4:
            return None
        k = max(2, len(rest) // 10)
        first = statistics.median(s.rss_mb for s in rest[:k])
        last = statistics.median(s.rss_mb for s in rest[-k:])
        return (last / first - 1.0) * 100.0

    def ranges(self) -> dict[str, tuple[int, int]]:
        """After the warm-up: (min, max) of threads, descriptors, tasks and Python threads."""
        rest = self._after_warmup()
        if not rest:
            return {}
        return {name: (min(getattr(s, name) for s in rest), max(getattr(s, name) for s in rest))
                for name in ("threads", "fds", "tasks", "python_threads")}

    def lines(self) -> list[str]:
        c = self.config
        s = self.samples
        out = [f"soak: {c.minutes:g} min, {c.width}x{c.height} @ {c.fps:g} fps, events "
               f"{'on' if c.events else 'off'}, tracker {c.tracker}, recording "
               f"{'on' if c.record else 'off'}, MQTT {'on' if c.mqtt else 'off'}; "
               f"{len(s)} samples every {c.sample_s:g} s, warm-up {c.warmup:g} s"
               + "".join(f", {k}={v}" for k, v in c.source_options)
               + (f", tracker padded to {c.tracker_period_ms:g} ms" if c.tracker_period_ms else "")]
        if not s:
            return [*out, "  no samples"]
        last = s[-1]
        growth = self.rss_growth_pct
        out += [
            f"  flight: {last.t_s / 60:.1f} min after the first track command, {last.frames} frames "
            f"({last.frames / max(last.t_s, 1e-9):.1f} fps), {self.retargets_accepted} of "
            f"{self.retargets} track commands accepted (the target out of view "
            f"{self.extra.get('target_out_of_view', 0)} times: none sent), tracker "
            f"{last.tracker_state} at the end",
            f"  RSS {s[0].rss_mb:.0f} MB at the start, {min(x.rss_mb for x in s):.0f}-"
            f"{max(x.rss_mb for x in s):.0f} MB over the flight; growth after the warm-up "
            + ("-" if growth is None else f"{growth:+.2f} %"),
        ]
        out += [f"  {name} after the warm-up: {lo}-{hi}" for name, (lo, hi) in self.ranges().items()]
        out += [
            f"  MQTT: {last.mqtt_published} messages published (tracks, health), {last.mqtt_received} "
            f"received back from the broker; recorder dropped {last.recorder_dropped}",
            f"  CPU {last.cpu_s / max(last.t_s, 1e-9) * 100:.0f} % of one core on average; "
            f"exit code {self.exit_code}; load average {self.load_avg_end[0]:.2f} at the end; "
            f"{self.extra.get('samples_missed', 0)} samples missed",
            "  recording: " + ("off" if not c.record else f"{self.recorded_frames} frames read back"
                               if self.recording_error is None else f"UNREADABLE: {self.recording_error}"),
        ]
        return out

    def to_json(self) -> dict[str, Any]:
        doc = dataclasses.asdict(self)
        doc["config"] = {k: str(v) if isinstance(v, Path) else v for k, v in doc["config"].items()}
        doc["rss_growth_pct"] = self.rss_growth_pct
        doc["ranges"] = self.ranges()
        return doc

    def write(self, out: Path) -> tuple[Path, Path]:
        """``soak.json`` and ``soak.png`` (RSS, threads, descriptors, tasks against time) in ``out``."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        js = out / "soak.json"
        js.write_text(json.dumps(self.to_json(), indent=2, allow_nan=False) + "\n", encoding="utf-8")
        png = out / "soak.png"
        t = [s.t_s / 60.0 for s in self.samples]
        fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
        panels = [("rss_mb", "RSS (MB)"), ("threads", "native threads"), ("fds", "open descriptors"),
                  ("tasks", "asyncio tasks")]
        for ax, (name, label) in zip(axes, panels, strict=True):
            ax.plot(t, [getattr(s, name) for s in self.samples], lw=1.2)
            ax.axvline(self.config.warmup / 60.0, color="grey", ls="--", lw=0.8)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        growth = self.rss_growth_pct
        axes[0].set_title(f"flightsvc soak: {self.config.minutes:g} min, {self.config.tracker}, "
                          f"RSS growth after warm-up "
                          + ("-" if growth is None else f"{growth:+.2f} %"))
        axes[-1].set_xlabel("minutes since the first track command (dashed: end of warm-up)")
        fig.tight_layout()
        fig.savefig(png, dpi=110)
        plt.close(fig)
        return js, png


# ------------------------------------------------------------------------------------------------
# outside views of the child


@contextlib.contextmanager
def _broker(out: Path) -> Iterator[int]:
    """A loopback Mosquitto on a free port (its config and log in ``out``); yields the port."""
    binary = shutil.which("mosquitto") or ("/usr/sbin/mosquitto" if Path("/usr/sbin/mosquitto").is_file()
                                           else None)
    if binary is None:
        raise SoakError("mosquitto is not installed (apt-get install mosquitto), or run with --no-mqtt")
    port = free_port(socket.SOCK_STREAM)
    conf = out / "mosquitto.conf"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
                    f"log_dest file {out / 'mosquitto.log'}\n", encoding="utf-8")
    proc = subprocess.Popen([binary, "-c", str(conf)], stdout=subprocess.DEVNULL,  # noqa: S603
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 5.0
        while True:
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
                break
            if proc.poll() is not None or time.monotonic() > deadline:
                raise SoakError(f"mosquitto did not start on port {port} (see {out / 'mosquitto.log'})")
            time.sleep(0.05)
        yield port
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


async def _count_messages(port: int, topic: str, counter: list[int]) -> None:
    """Count messages on ``topic`` at the broker (reconnecting while the broker is away)."""
    import aiomqtt

    while True:
        try:
            async with aiomqtt.Client("127.0.0.1", port) as client:
                await client.subscribe(topic)
                async for _ in client.messages:
                    counter[0] += 1
        except aiomqtt.MqttError:
            await asyncio.sleep(1.0)


# ------------------------------------------------------------------------------------------------
# the run


async def run_soak(cfg: SoakConfig, progress: Callable[[str], None] | None = None) -> SoakReport:
    """Run the soak (see the module docstring); ``progress`` gets a line per sample."""
    say = progress or (lambda _line: None)
    try:
        cfg.out.mkdir(parents=True, exist_ok=False)
    except FileExistsError:
        raise SoakError(f"{cfg.out} exists: the soak writes into a new directory") from None
    if not cfg.mqtt:
        return await _fly(cfg, None, say)
    with _broker(cfg.out) as port:
        return await _fly(cfg, port, say)


async def _fly(cfg: SoakConfig, mqtt_port: int | None, say: Callable[[str], None]) -> SoakReport:
    from flightsvc.lab.bench_service import ServiceBenchConfig, service_command
    from flightsvc.lab.scenario import closed_loop_mock_config, closed_loop_spec
    from sim import Scene
    from sim.mock_autopilot import Flavour, MockAutopilot, MockAutopilotRunner

    spec = closed_loop_spec(seed=cfg.seed, fps=cfg.fps, width=cfg.width, height=cfg.height)
    mock = MockAutopilot(closed_loop_mock_config(spec, Flavour.parse(cfg.flavour), gcs=True,
                                                 offset_norm=0.2, aim_time_s=2.0))
    gcs = mock.gcs
    assert gcs is not None
    scene = Scene(spec)
    mav_port, metrics_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    lead_s = 5.0
    start = time.monotonic() + lead_s
    bench = ServiceBenchConfig(width=cfg.width, height=cfg.height, fps=cfg.fps, events=cfg.events,
                               tracker=cfg.tracker, flavour=cfg.flavour, seed=cfg.seed,
                               record=cfg.out / "recording" if cfg.record else None,
                               source_options=cfg.source_options,
                               tracker_period_ms=cfg.tracker_period_ms)
    cmd = service_command(bench, mav_port, metrics_port, start, cfg.seconds + 120.0)
    if mqtt_port is not None:
        cmd += ["--mqtt", f"mqtt://127.0.0.1:{mqtt_port}"]
    received = [0]
    samples: list[SoakSample] = []
    retargets = accepted = missed = out_of_view = 0
    log = tempfile.TemporaryFile(mode="w+", prefix="flightsvc-soak-")  # noqa: SIM115 - closed below
    proc: subprocess.Popen[str] | None = None
    tasks: list[asyncio.Task[None]] = []
    try:
        async with MockAutopilotRunner(mock, f"udpin://127.0.0.1:{mav_port}", tick_s=0.01) as runner:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True)  # noqa: S603, ASYNC220
            say(f"service started (pid {proc.pid}): {' '.join(cmd[1:])}")
            if mqtt_port is not None:
                tasks.append(asyncio.create_task(_count_messages(mqtt_port, "flightsvc/#", received)))

            def alive() -> None:
                if proc is not None and proc.poll() is not None:
                    log.seek(0)
                    raise SoakError(f"the service exited with code {proc.returncode}:\n"
                                    + "".join(log.readlines()[-15:]))

            deadline = time.monotonic() + 120.0
            while not ((cam := gcs.cameras.get(CAMERA)) is not None and cam.discovered
                       and time.monotonic() >= start + 2.0):
                alive()
                if time.monotonic() > deadline:
                    raise SoakError("the camera was not discovered within 120 s")
                await asyncio.sleep(0.2)

            async def retarget() -> str:
                """The operator draws the true box: "accepted", "refused" or "out of view"."""
                vis = scene.visibility_at(round((time.monotonic() - start) * 1e6), mock.gimbal_attitude())
                if vis.box is None:
                    return "out of view"  # the gimbal lost the target: nothing to draw on
                b, W, H = vis.box, cfg.width, cfg.height
                handle = gcs.track_rectangle(CAMERA, b.x / W, b.y / H, (b.x + b.w) / W, (b.y + b.h) / H)
                await runner.wait_command(handle, timeout_s=10.0)
                return "accepted" if handle.result == 0 else "refused"

            t0 = time.monotonic()
            next_retarget = next_sample = t0
            while (now := time.monotonic()) < t0 + cfg.seconds:
                alive()
                if now >= next_retarget:
                    outcome = await retarget()
                    retargets += outcome != "out of view"
                    accepted += outcome == "accepted"
                    out_of_view += outcome == "out of view"
                    next_retarget += cfg.retarget_s
                if now >= next_sample:
                    sample = await _sample(proc.pid, metrics_port, now - t0, received[0])
                    if sample is None:
                        missed += 1
                        say(f"  {(now - t0) / 60:6.1f} min: no sample (the metrics did not answer)")
                    else:
                        samples.append(sample)
                        say(_progress(sample))
                    next_sample += cfg.sample_s
                await asyncio.sleep(max(0.05, min(next_retarget, next_sample) - time.monotonic()))
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            code = _stop(proc)
    finally:
        for task in tasks:
            task.cancel()
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        log.close()
    frames, error = _read_back(cfg.out / "recording") if cfg.record else (None, None)
    return SoakReport(cfg, cmd, samples, retargets, accepted, code, frames, error, os.getloadavg(),
                      extra={"samples_missed": missed, "target_out_of_view": out_of_view})


async def _sample(pid: int, metrics_port: int, t_s: float, mqtt_received: int) -> SoakSample | None:
    outside = resources(pid)
    try:
        m = await scrape_metrics("127.0.0.1", metrics_port, timeout_s=5.0)
    except OSError:
        return None
    if outside is None:
        return None
    rss, threads, fds, cpu = outside
    runtime = m.runtime_objects()
    state = m.tracker_state()
    return SoakSample(t_s, rss, threads, fds, runtime.get("asyncio_tasks", -1),
                      runtime.get("python_threads", -1), m.counter("frames"),
                      m.counter("mqtt_published"), mqtt_received, m.counter("recorder_dropped"), cpu,
                      state.value if state is not None else None)


def _progress(s: SoakSample) -> str:
    return (f"  {s.t_s / 60:6.1f} min: RSS {s.rss_mb:6.1f} MB, {s.threads} threads, {s.fds} fds, "
            f"{s.tasks} tasks, {s.frames} frames, MQTT {s.mqtt_published}/{s.mqtt_received}, "
            f"tracker {s.tracker_state}")


def _stop(proc: subprocess.Popen[str]) -> int | None:
    """SIGTERM (the service shuts down and closes its recording), then its exit code."""
    proc.terminate()
    try:
        return proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)
        return None


def _read_back(path: Path) -> tuple[int | None, str | None]:
    """Frames of the flight's recording, opened as any user would (or why it cannot be)."""
    from flightsvc.errors import SequenceFormatError
    from flightsvc.io.sequence import open_sequence

    try:
        return len(open_sequence(path)), None
    except (SequenceFormatError, OSError) as exc:
        return None, str(exc)

