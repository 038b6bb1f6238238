"""What the mock ground station saw during ``flightsvc bench service``: messages counted, the
camera's heartbeat lateness, the gimbal's turning rate, the setpoints that reached the autopilot.
Read from the mock's message recorder (:class:`sim.mock_autopilot.MockAutopilot`)."""

from __future__ import annotations

import itertools
import math
from typing import Any

from flightsvc.lab.bench_service_report import Quantiles

__all__ = ["CAMERA", "count", "gimbal_rate_deg_s", "heartbeats", "rotation_between", "setpoints"]

CAMERA = (1, 100)
"""The child's camera component: system 1 (outbound link, no --sysid), component 100."""


def count(mock: Any, name: str, direction: Any) -> int:
    return len(mock.recorder.messages(name, direction))


def rotation_between(q0: tuple[float, float, float, float], q1: tuple[float, float, float, float]) -> float:
    """The angle (rad) of the rotation that takes attitude ``q0`` to ``q1`` (unit quaternions, wxyz).
    Unlike a difference of Euler angles it has no singularity: near nadir a small turn can swing
    the Euler yaw by up to 180 degrees."""
    n0, n1 = math.sqrt(sum(v * v for v in q0)), math.sqrt(sum(v * v for v in q1))
    if n0 == 0 or n1 == 0:
        return 0.0
    dot = abs(sum(a * b for a, b in zip(q0, q1, strict=True))) / (n0 * n1)
    return 2.0 * math.acos(min(1.0, dot))


def gimbal_rate_deg_s(mock: Any, w0: float, w1: float) -> float | None:
    """Angle the mock gimbal turned through over the window (the rotation between successive
    attitude-status quaternions, summed), per second."""
    from sim.mock_autopilot import Direction

    msgs = mock.recorder.messages("GIMBAL_DEVICE_ATTITUDE_STATUS", Direction.TX,
                                  since_us=round(w0 * 1e6), until_us=round(w1 * 1e6))
    if len(msgs) < 2:
        return None
    quats: list[tuple[float, float, float, float]] = [
        (float(m.msg.q[0]), float(m.msg.q[1]), float(m.msg.q[2]), float(m.msg.q[3])) for m in msgs]
    turned = sum(rotation_between(a, b) for a, b in itertools.pairwise(quats))
    span_s = (int(msgs[-1].t_us) - int(msgs[0].t_us)) / 1e6
    return math.degrees(turned) / span_s if span_s > 0 else None


def heartbeats(mock: Any, w0: float, w1: float) -> dict[str, Any]:
    """The camera's heartbeats at the GCS in the window, and how late each came (gap - 1 s)."""
    from sim.mock_autopilot import Direction

    t = [m.t_us for m in mock.recorder.messages("HEARTBEAT", Direction.RX, source=CAMERA,
                                               since_us=round(w0 * 1e6), until_us=round(w1 * 1e6))]
    late = [max(0.0, (b - a) / 1e3 - 1000.0) for a, b in itertools.pairwise(t)]
    q = Quantiles.of_values(late)
    return {"heartbeats": len(t), "heartbeat_late_ms": {"p99": q.p99_ms or 0.0, "max": q.max_ms or 0.0}}


def setpoints(mock: Any) -> int:
    from sim.mock_autopilot import Direction

    return sum(count(mock, n, Direction.RX) for n in
               ("GIMBAL_MANAGER_SET_PITCHYAW", "GIMBAL_MANAGER_SET_ATTITUDE"))
