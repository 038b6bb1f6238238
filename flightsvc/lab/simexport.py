"""``flightsvc sim export``: render a named synthetic suite into canonical sequence directories;
``flightsvc sim record``: a synthetic flight recorded as ``flightsvc run --record`` would, with every
frame (:func:`record_synthetic_flight`)."""

from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from flightsvc.io.sequence import write_sequence

__all__ = ["ExportStat", "RecordStat", "export_sequence", "export_suite", "record_synthetic_flight"]


@dataclass(frozen=True, slots=True)
class ExportStat:
    name: str
    frames: int
    events: int
    seconds: float


def export_sequence(spec: object, out_dir: Path, well_exposed: bool = False) -> ExportStat:
    """Render one scene spec and write it as ``out_dir/<name>`` (no ``events.h5`` for a spec
    without an event camera). ``well_exposed``: write the well-exposed rendering as the frames
    (the same events and truth): what a perfect enhancement would show the tracker."""
    from sim import render_sequence

    t0 = time.perf_counter()
    seq = render_sequence(spec, well_exposed=well_exposed)  # type: ignore[arg-type]
    frames = seq.well_exposed if seq.well_exposed is not None else seq.frames
    write_sequence(
        out_dir / seq.name, name=seq.name, frames=frames, timestamps_us=seq.timestamps_us,
        modality=seq.modality, fps=seq.fps, groundtruth=seq.boxes, visible=seq.visible,
        events=seq.events if seq.spec.event_camera else None, camera=seq.camera,
        target_ned=seq.target_ned, info=dict(seq.info),
    )
    return ExportStat(seq.name, len(seq.timestamps_us), len(seq.events), time.perf_counter() - t0)


def export_suite(name: str, out_dir: Path, *, workers: int = 2, progress: bool = True,
                 well_exposed: bool = False) -> list[ExportStat]:
    """Render every sequence of suite ``name`` into ``out_dir`` (in parallel), with a summary file."""
    from tqdm import tqdm

    from sim import suite_specs

    specs = suite_specs(name)
    out_dir.mkdir(parents=True, exist_ok=True)
    stats: list[ExportStat] = []
    t0 = time.perf_counter()
    bar = tqdm(total=len(specs), desc=f"sim export {name}", unit="seq", disable=not progress)
    if workers <= 1:
        for spec in specs:
            stats.append(export_sequence(spec, out_dir, well_exposed))
            bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(export_sequence, spec, out_dir, well_exposed) for spec in specs]
            for fut in futures:
                stats.append(fut.result())
                bar.update(1)
    bar.close()
    summary = {
        "suite": name, "seconds": round(time.perf_counter() - t0, 2), "well_exposed": well_exposed,
        "sequences": [{"name": s.name, "frames": s.frames, "events": s.events,
                       "seconds": round(s.seconds, 2)} for s in stats],
    }
    (out_dir / "suite.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return stats


@dataclass(frozen=True, slots=True)
class RecordStat:
    path: Path
    frames: int
    events: int
    visible_frames: int
    """Frames whose ground truth has the target in view (``groundtruth.txt`` rows with a box)."""
    seconds: float


def record_synthetic_flight(out_dir: Path, *, width: int = 640, height: int = 480,
                            fps: float = 30.0, duration_s: float = 28.0, events: bool = True,
                            seed: int = 7, speed_m_s: float = 4.0, esim_substeps: int | None = None,
                            progress: bool = True) -> RecordStat:
    """Fly the closed-loop scene (:func:`flightsvc.lab.scenario.closed_loop_spec`) for ``duration_s``
    with the scene's own gimbal program following the target (``gimbal_follow``: a loosely
    tracking operator, so the view slews as it does while the service tracks) and record it
    through the service's recorder: the ``flightsvc run --record`` layout (frames, timestamps,
    ``events.h5``, ground truth, camera) with no tracker output, commands or telemetry.

    Unlike ``flightsvc run --source synthetic``, rendering is not paced on the clock
    (``realtime=False``): every frame and every event of ``[0, duration_s)`` is in the recording
    however slow rendering is, so ``run --source replay`` (``bench service --source replay``) can
    play a 640x480, 30 fps flight with events back in real time without its renderer."""
    import asyncio
    import dataclasses

    import numpy as np
    from tqdm import tqdm

    from flightsvc.io.sequence import open_sequence
    from flightsvc.lab.scenario import closed_loop_spec
    from flightsvc.lab.synthetic_driver import SyntheticSource
    from flightsvc.service import ComponentConfig, FlightService, FrameRecord
    from perception.types import Frame

    spec = dataclasses.replace(
        closed_loop_spec(seed=seed, duration_s=duration_s, fps=fps, width=width, height=height,
                         speed_m_s=speed_m_s), gimbal_follow=True)
    source = SyntheticSource(spec=spec, events=events, realtime=False, endless=False,
                             esim_substeps=esim_substeps)
    bar = tqdm(total=spec.n_frames, desc="sim record", unit="frame", disable=not progress)

    def tick(_frame: Frame, _record: FrameRecord) -> None:
        bar.update(1)

    svc = FlightService(
        ComponentConfig(mavlink_url=None, gimbal_control=False), source, frame_sink=tick,
        record_dir=out_dir,
        record_info={"tracker": None, "scene": spec.name, "seed": seed, "speed_m_s": speed_m_s,
                     "gimbal": "scene program (follows the target)",
                     "esim_substeps": source.esim_substeps if events else None})
    t0 = time.perf_counter()
    try:
        asyncio.run(svc.run())
    finally:
        bar.close()
    seq = open_sequence(out_dir)
    counts = seq.info.get("recording", {})
    visible = int(np.isfinite(seq.groundtruth).all(axis=1).sum())
    return RecordStat(out_dir, len(seq), int(counts.get("events", 0)), visible,
                      time.perf_counter() - t0)
