"""The browser preview in a real headless browser (Chromium, driven over the DevTools protocol on a
pipe): the page shows the live view; a click on the target starts tracking there, and a screenshot
then shows the box (green, at the clicked place) and the tracking state.

The service runs in this process on a paced camera with a scripted tracker (it reports the box
it was started on), so every assertion is on pixels and states, not on time. Skips when there is
no Chromium (Debian: ``apt-get install chromium-headless-shell``; ``.ci/run`` installs it).
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import shutil
import subprocess
import tempfile
import threading
import urllib.request
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fake_trackers import EchoTracker

from flightsvc.drivers import SourceStats
from flightsvc.service import ComponentConfig, FlightService
from flightsvc.stats import MetricsEndpoint
from flightsvc.video import VideoConfig, VideoMode
from perception.types import BoxPx, Frame, Modality, TrackState

W, H = 640, 480
CHROMIUM = next((p for n in ("chromium-headless-shell", "chromium", "chromium-browser")
                 if (p := shutil.which(n)) is not None), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary (Debian: apt-get install "
                                                          "chromium-headless-shell)")


class PacedSource:
    """640x480 gray frames at 30 fps with a dark square target in the middle."""

    name = "paced"

    def __init__(self) -> None:
        self.stats = SourceStats()
        self.frame_arrival_ns: int | None = None
        img = np.full((H, W, 3), 150, np.uint8)
        img[210:270, 290:350] = 40
        self._image = img

    async def __aenter__(self) -> PacedSource:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    async def frames(self) -> AsyncIterator[Frame]:
        k = 0
        while True:
            self.stats = SourceStats(frames_received=k + 1)
            yield Frame(k * 33_333, self._image, Modality.RGB)
            k += 1
            await asyncio.sleep(1 / 30)


class Browser:
    """Headless Chromium over ``--remote-debugging-pipe`` (fd 3 in, fd 4 out, NUL-separated JSON)."""

    def __init__(self, binary: str, profile: Path) -> None:
        to_r, self._to_w = os.pipe()
        self._from_r, from_w = os.pipe()
        script = f'exec 3<&{to_r} 4>&{from_w}; exec "$0" "$@"'
        self.proc = subprocess.Popen(
            ["bash", "-c", script, binary, "--headless", "--remote-debugging-pipe", "--no-sandbox",
             "--disable-gpu", "--no-first-run", "--hide-scrollbars", f"--user-data-dir={profile}",
             "--window-size=800,600", "about:blank"],
            pass_fds=(to_r, from_w), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_r)
        os.close(from_w)
        self._buf = b""
        self._next_id = 0
        self._events: list[dict[str, Any]] = []
        self.session: str | None = None

    def _read_message(self) -> dict[str, Any]:
        while b"\0" not in self._buf:
            chunk = os.read(self._from_r, 1 << 16)
            if not chunk:
                raise RuntimeError("chromium closed its DevTools pipe")
            self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        doc: dict[str, Any] = json.loads(raw)
        return doc

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self._next_id += 1
        msg: dict[str, Any] = {"id": self._next_id, "method": method, "params": params}
        if self.session is not None and not method.startswith("Target."):
            msg["sessionId"] = self.session
        os.write(self._to_w, json.dumps(msg).encode() + b"\0")
        while True:
            doc = self._read_message()
            if doc.get("id") == self._next_id:
                if "error" in doc:
                    raise RuntimeError(f"{method}: {doc['error']}")
                result: dict[str, Any] = doc.get("result", {})
                return result
            self._events.append(doc)

    def wait_event(self, method: str, limit: int = 10_000) -> dict[str, Any]:
        for i, ev in enumerate(self._events):
            if ev.get("method") == method:
                return self._events.pop(i)
        for _ in range(limit):
            doc = self._read_message()
            if doc.get("method") == method:
                return doc
            self._events.append(doc)
        raise RuntimeError(f"no {method}")

    def evaluate(self, expression: str) -> Any:
        out = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        return out.get("result", {}).get("value")

    def open(self, url: str) -> None:
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        self.call("Page.enable")
        self.call("Emulation.setDeviceMetricsOverride", width=800, height=600, deviceScaleFactor=1,
                  mobile=False)
        self.call("Page.navigate", url=url)
        self.wait_event("Page.loadEventFired")

    def screenshot(self) -> np.ndarray:
        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None
        return img

    def click(self, x: float, y: float) -> None:
        for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)

    def close(self) -> None:
        """Browser.close (it ends its helper processes and flushes the profile), then the pipes."""
        try:
            self.session = None
            self.call("Browser.close")
            self.proc.wait(20)
        except (RuntimeError, OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait(10)
        finally:
            os.close(self._to_w)
            os.close(self._from_r)


def _poll(fn: Callable[[], Any], ok: Callable[[Any], bool], limit: int = 400) -> Any:
    """``fn()`` until ``ok`` (each try a round trip to the browser or the service: ~25 ms apart)."""
    for _ in range(limit):
        value = fn()
        if ok(value):
            return value
        threading.Event().wait(0.025)
    raise AssertionError(f"gave up waiting; last value {value!r}")


def _green(img: np.ndarray) -> np.ndarray:
    b, g, r = (img[..., i].astype(np.int16) for i in range(3))
    return (g - np.maximum(r, b)) > 120


def _browse(url: str, app: FlightService, shots: dict[str, Any]) -> None:
    """The browser's side (a thread): open the page, look, click the target, look again."""
    assert CHROMIUM is not None
    shots["state"] = _poll(lambda: json.loads(urllib.request.urlopen(url + "state", timeout=10).read()),
                           lambda s: s["frame"] is not None)
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        browser = Browser(CHROMIUM, Path(profile))
        try:
            browser.open(url)
            _poll(lambda: browser.evaluate("document.getElementById('view').naturalWidth"), lambda w: w == W)
            rect = browser.evaluate("JSON.stringify(document.getElementById('view').getBoundingClientRect())")
            r = json.loads(rect)
            shots["rect"] = r
            shots["before"] = browser.screenshot()
            shots["state_before"] = browser.evaluate("document.body.dataset.state || ''")
            browser.click(r["left"] + 320 * r["width"] / W, r["top"] + 240 * r["height"] / H)
            _poll(lambda: browser.evaluate("document.body.dataset.state || ''"), lambda s: s == "tracking")
            shots["state_after"] = "tracking"
            _poll(lambda: app.records[-1].state if app.records else None, lambda s: s is TrackState.TRACKING)
            # the stream's next pictures have the box: wait for a screenshot that shows it
            shots["after"] = _poll(browser.screenshot, lambda img: _green(img).sum() > 200)
            shots["command"] = browser.evaluate("document.body.dataset.lastCommand || ''")
        finally:
            browser.close()


async def _scenario() -> tuple[dict[str, Any], BoxPx | None]:
    app = FlightService(ComponentConfig(mavlink_url=None, tracker="echo",
                                        video=VideoConfig(mode=VideoMode.OFF, preview=True)),
                        PacedSource(), tracker_factory=lambda _n: EchoTracker(),
                        metrics=MetricsEndpoint("127.0.0.1", 0))
    shots: dict[str, Any] = {}
    async with app:
        url = f"http://127.0.0.1:{app.metrics_port}/preview/"
        await asyncio.to_thread(_browse, url, app, shots)
        tracker = app.perceiver.tracker
        started = tracker.box if isinstance(tracker, EchoTracker) else None
    return shots, started


@pytest.mark.slow
def test_the_preview_shows_the_overlay_and_a_click_starts_tracking() -> None:
    shots, started = asyncio.run(_scenario())
    assert (shots["state"]["width"], shots["state"]["height"]) == (W, H)
    assert shots["state_before"] == "idle"
    assert not _green(shots["before"]).any()                # nothing tracked, no box
    # the click at the target's centre became a box around it, in the tracker's pixels
    assert started is not None
    assert (started.x + started.w / 2, started.y + started.h / 2) == pytest.approx((320, 240), abs=2)
    assert json.loads(shots["command"])["box_norm"][0] == pytest.approx(started.x / W, abs=1e-6)
    # the screenshot after it shows the green box there, and the state
    r = shots["rect"]
    green = _green(shots["after"])
    assert green[round(r["top"]):round(r["top"]) + 30, round(r["left"]):round(r["left"]) + 120].any()  # label
    green[: round(r["top"]) + 40] = False                  # the box, below the state label
    ys, xs = np.nonzero(green)
    cx, cy = (xs.min() + xs.max()) / 2 - r["left"], (ys.min() + ys.max()) / 2 - r["top"]
    assert (cx, cy) == pytest.approx((320 * r["width"] / W, 240 * r["height"] / H), abs=6)
    assert shots["state_after"] == "tracking"
