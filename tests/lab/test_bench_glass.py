"""The glass-to-glass bench: its bar code survives lossy coding, and a short run reads back every
decoded picture (what it measures is reported by ``flightsvc bench glass``, not asserted)."""

from __future__ import annotations

import asyncio

import cv2
import numpy as np
import pytest

from flightsvc.lab.bench_glass import BITS, burn_index, read_index


@pytest.mark.parametrize("index", [0, 1, 2, 255, 4097, (1 << BITS) - 1])
def test_the_bar_code_survives_jpeg_at_quality_20(index: int) -> None:
    rng = np.random.default_rng(index)
    img = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    ok, data = cv2.imencode(".jpg", burn_index(img, index), [cv2.IMWRITE_JPEG_QUALITY, 20])
    assert ok
    gray = np.asarray(cv2.imdecode(data, cv2.IMREAD_GRAYSCALE), dtype=np.uint8)
    assert read_index(gray) == index
    assert read_index(burn_index(img, index + (1 << BITS))[:, :, 1]) == index  # modulo 2^16


def test_a_short_run_reads_back_the_served_pictures() -> None:
    from flightsvc.lab.bench_glass import run_glass_bench

    report = asyncio.run(run_glass_bench(seconds=2.5, skip=5))
    assert report.error is None or report.latencies_ms, report.error
    assert report.unreadable == 0 and len(report.latencies_ms) >= 20
    assert all(ms > 0 for ms in report.latencies_ms) and all(ms > 0 for ms in report.sent_ms)
    assert "latency p50" in "\n".join(report.lines())
