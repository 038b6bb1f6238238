"""The recorder thread runs below the service's priority; the rest of the process does not."""

from __future__ import annotations

import os
import sys
import threading

import pytest

from flightsvc.service.recorder import lower_thread_priority


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread niceness is Linux's")
def test_lower_thread_priority_changes_only_the_calling_thread() -> None:
    main_tid = threading.get_native_id()
    before = os.getpriority(os.PRIO_PROCESS, main_tid)
    seen: list[tuple[bool, int]] = []

    def worker() -> None:
        tid = threading.get_native_id()
        ok = lower_thread_priority(5)
        seen.append((ok, os.getpriority(os.PRIO_PROCESS, tid)))

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    (ok, niceness), = seen
    assert ok
    assert niceness == min(19, before + 5)
    assert os.getpriority(os.PRIO_PROCESS, main_tid) == before
