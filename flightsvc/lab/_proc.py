"""The lab's outside view of a child process (``/proc``) and a free loopback port: what the
service benches, the live fuzz and the soak read of the ``flightsvc run`` they start."""

from __future__ import annotations

import os
import socket
from pathlib import Path

__all__ = ["cpu_seconds", "free_port", "peak_rss_mb", "resources"]


def free_port(kind: int) -> int:
    """A free 127.0.0.1 port for ``kind`` (``socket.SOCK_DGRAM`` / ``SOCK_STREAM``)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process, seconds (``None``: gone, or no /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _status(pid: int) -> dict[str, str] | None:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    return dict(line.split(":", 1) for line in text.splitlines() if ":" in line)


def peak_rss_mb(pid: int) -> float | None:
    """The process's peak resident memory (VmHWM), MB."""
    status = _status(pid)
    return int(status["VmHWM"].split()[0]) / 1024.0 if status is not None else None


def resources(pid: int) -> tuple[float, int, int, float] | None:
    """Resident memory (MB), native threads, open descriptors and CPU seconds of ``pid``."""
    status, cpu = _status(pid), cpu_seconds(pid)
    try:
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None
    if status is None or cpu is None:
        return None
    return int(status["VmRSS"].split()[0]) / 1024.0, int(status["Threads"]), fds, cpu
