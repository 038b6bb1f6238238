"""The browser preview (``[video] preview = true``): a small page beside ``/metrics`` that shows the
live view with the box and the tracking state, and starts tracking where the user clicks or drags.

:class:`PreviewFeed` is the hand-over from the frames task: :meth:`PreviewFeed.offer` keeps a
reference to the latest frame and result (O(1), never a copy or a wait). :class:`PreviewApp` is a
WSGI app for the metrics server (mounted at ``/preview``); its HTTP threads render and JPEG-encode
the latest frame when a viewer asks (at most ``max_fps`` per viewer), so the preview costs nothing
while nobody looks and never touches the perception path:

* ``GET /preview/`` the page; ``GET /preview/stream.mjpg`` the live view (MJPEG,
  ``multipart/x-mixed-replace``); ``GET /preview/frame.jpg`` one picture; ``GET /preview/state``
  the state as JSON (``{"frame", "t_us", "state", "score", "box_norm", "width", "height"}``);
* ``POST /preview/track`` with JSON ``{"x0", "y0", "x1", "y1"}`` (a rectangle) or ``{"x", "y"}``
  (a click: a box of ``point_size`` of the width around it), normalised to the picture, which is
  the tracker's image; ``POST /preview/stop``. Both answer 202 and hand the command to the service
  through ``on_command`` (which the service makes thread-safe).

The page is served where ``/metrics`` is: loopback unless ``metrics.listen`` says otherwise, and
whoever can reach it can steer the tracker.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Final

import cv2
import numpy as np
import numpy.typing as npt

from flightsvc.video.picture import render
from mav_bridge import Placement
from perception.types import BoxNorm, Frame, TrackResult, TrackState

__all__ = ["PREVIEW_PATH", "PreviewApp", "PreviewFeed", "point_box_norm"]

log = logging.getLogger("flightsvc.video")

PREVIEW_PATH: Final = "/preview"
_BOUNDARY: Final = "flightsvc-frame"
_MAX_BODY: Final = 4096

StartResponse = Callable[..., Any]


@dataclass(frozen=True, slots=True)
class _Latest:
    seq: int
    frame: Frame
    result: TrackResult | None


class PreviewFeed:
    """The latest processed frame and its result, for the preview's HTTP threads."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._latest: _Latest | None = None
        self._closed = False

    def offer(self, frame: Frame, result: TrackResult | None) -> None:
        """The frame just processed (a reference; latest wins)."""
        with self._cond:
            seq = 1 if self._latest is None else self._latest.seq + 1
            self._latest = _Latest(seq, frame, result)
            self._cond.notify_all()

    def latest(self) -> _Latest | None:
        with self._cond:
            return self._latest

    def wait_newer(self, seq: int, timeout_s: float) -> _Latest | None:
        """The latest frame once it is newer than ``seq`` (``None``: none within ``timeout_s``, or
        the feed closed)."""
        with self._cond:
            self._cond.wait_for(lambda: self._closed or (self._latest is not None and self._latest.seq > seq),
                                timeout_s)
            latest = self._latest
            return latest if not self._closed and latest is not None and latest.seq > seq else None

    def close(self) -> None:
        """Wake every viewer and end their streams."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed


def point_box_norm(x: float, y: float, size: float, width: int, height: int) -> BoxNorm:
    """A click at ``(x, y)`` (normalised) as a square box ``size`` of the image width across,
    clipped to the image."""
    half_w = size / 2
    half_h = size * width / height / 2
    x0, y0 = max(0.0, x - half_w), max(0.0, y - half_h)
    x1, y1 = min(1.0, x + half_w), min(1.0, y + half_h)
    return BoxNorm(x0, y0, x1 - x0, y1 - y0)


class PreviewApp:
    """The WSGI app behind ``/preview`` (see the module docstring)."""

    def __init__(self, feed: PreviewFeed, on_command: Callable[[BoxNorm | None], None], *,
                 max_fps: float = 10.0, jpeg_quality: int = 80, point_size: float = 0.1,
                 idle_timeout_s: float = 30.0) -> None:
        if not (max_fps > 0 and 1 <= jpeg_quality <= 100 and 0 < point_size <= 1):
            raise ValueError("need max_fps > 0, jpeg_quality 1..100, point_size in (0, 1]")
        self.feed, self._on_command = feed, on_command
        self._interval_s = 1.0 / max_fps
        self._quality = jpeg_quality
        self._point_size = point_size
        self._idle_timeout_s = idle_timeout_s
        self.commands = 0

    # ------------------------------------------------------------------ WSGI

    def __call__(self, environ: dict[str, Any], start_response: StartResponse) -> Iterable[bytes]:
        path = str(environ.get("PATH_INFO", ""))[len(PREVIEW_PATH):] or "/"
        method = str(environ.get("REQUEST_METHOD", "GET"))
        routes: dict[tuple[str, str], Callable[[dict[str, Any], StartResponse], Iterable[bytes]]] = {
            ("GET", "/"): self._page, ("GET", "/stream.mjpg"): self._stream,
            ("GET", "/frame.jpg"): self._frame, ("GET", "/state"): self._state,
            ("POST", "/track"): self._track, ("POST", "/stop"): self._stop,
        }
        handler = routes.get((method, path))
        if handler is None:
            known = {p for _, p in routes}
            status = "405 Method Not Allowed" if path in known else "404 Not Found"
            return _plain(start_response, status, status)
        return handler(environ, start_response)

    # ------------------------------------------------------------------ pages

    def _page(self, _environ: dict[str, Any], start_response: StartResponse) -> Iterable[bytes]:
        body = _PAGE.encode("utf-8")
        start_response("200 OK", [("Content-Type", "text/html; charset=utf-8"),
                                  ("Content-Length", str(len(body))), ("Cache-Control", "no-store")])
        return [body]

    def _picture(self, latest: _Latest) -> bytes:
        frame, result = latest.frame, latest.result
        placement = Placement.identity(frame.width, frame.height)
        picture = render(frame.image, placement, box=result.box if result is not None else None,
                         state=result.state if result is not None else TrackState.IDLE,
                         score=result.score if result is not None else None, frame_no=latest.seq)
        return _jpeg(picture, self._quality)

    def _frame(self, _environ: dict[str, Any], start_response: StartResponse) -> Iterable[bytes]:
        latest = self.feed.latest()
        if latest is None:
            return _plain(start_response, "503 Service Unavailable", "no frame yet")
        body = self._picture(latest)
        start_response("200 OK", [("Content-Type", "image/jpeg"), ("Content-Length", str(len(body))),
                                  ("Cache-Control", "no-store")])
        return [body]

    def _stream(self, _environ: dict[str, Any], start_response: StartResponse) -> Iterable[bytes]:
        start_response("200 OK", [("Content-Type", f"multipart/x-mixed-replace; boundary={_BOUNDARY}"),
                                  ("Cache-Control", "no-store")])
        return self._parts()

    def _parts(self) -> Iterator[bytes]:
        seq, next_s = 0, 0.0
        while True:
            wait = next_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            latest = self.feed.wait_newer(seq, self._idle_timeout_s)
            if latest is None:  # the service stopped, or no frame for a long time
                return
            seq, next_s = latest.seq, time.monotonic() + self._interval_s
            jpeg = self._picture(latest)
            yield (f"--{_BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
                   .encode("ascii") + jpeg + b"\r\n")

    def _state(self, _environ: dict[str, Any], start_response: StartResponse) -> Iterable[bytes]:
        latest = self.feed.latest()
        doc: dict[str, object] = {"frame": None, "t_us": None, "state": TrackState.IDLE.value,
                                  "score": None, "box_norm": None, "width": None, "height": None,
                                  "commands": self.commands}
        if latest is not None:
            f, r = latest.frame, latest.result
            box = r.box if r is not None else None
            doc |= {"frame": latest.seq, "t_us": f.t_us, "width": f.width, "height": f.height,
                    "state": r.state.value if r is not None else TrackState.IDLE.value,
                    "score": r.score if r is not None and math.isfinite(r.score) else None,
                    "box_norm": [box.x / f.width, box.y / f.height, box.w / f.width, box.h / f.height]
                    if box is not None else None}
        return _json(start_response, "200 OK", doc)

    # ------------------------------------------------------------------ commands

    def _track(self, environ: dict[str, Any], start_response: StartResponse) -> Iterable[bytes]:
        body = _read_json(environ)
        latest = self.feed.latest()
        if body is None or latest is None:
            return _json(start_response, "400 Bad Request",
                         {"error": "no frame yet" if body is not None else "expected a JSON object"})
        try:
            box = self._box_of(body, latest.frame.width, latest.frame.height)
        except ValueError as exc:
            return _json(start_response, "400 Bad Request", {"error": str(exc)})
        self.commands += 1
        log.info("preview: track %s", box)
        self._on_command(box)
        return _json(start_response, "202 Accepted", {"box_norm": list(box.as_tuple())})

    def _stop(self, _environ: dict[str, Any], start_response: StartResponse) -> Iterable[bytes]:
        self.commands += 1
        log.info("preview: stop tracking")
        self._on_command(None)
        return _json(start_response, "202 Accepted", {"stopped": True})

    def _box_of(self, body: dict[str, Any], width: int, height: int) -> BoxNorm:
        def unit(key: str) -> float:
            v = body.get(key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"{key} must be a number in 0..1, got {v!r}")
            return float(v)

        if {"x0", "y0", "x1", "y1"} <= body.keys():
            x0, y0, x1, y1 = (unit(k) for k in ("x0", "y0", "x1", "y1"))
            x0, x1 = min(x0, x1), max(x0, x1)
            y0, y1 = min(y0, y1), max(y0, y1)
            if (x1 - x0) * width < 2 or (y1 - y0) * height < 2:
                raise ValueError("the rectangle is smaller than 2 px")
            return BoxNorm(x0, y0, x1 - x0, y1 - y0)
        if {"x", "y"} <= body.keys():
            return point_box_norm(unit("x"), unit("y"), self._point_size, width, height)
        raise ValueError("expected {x0, y0, x1, y1} or {x, y}")


def _jpeg(picture: npt.NDArray[np.uint8], quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", picture, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:  # pragma: no cover - a uint8 BGR picture always encodes
        raise RuntimeError("JPEG encoding failed")
    return bytes(buf)


def _read_json(environ: dict[str, Any]) -> dict[str, Any] | None:
    try:
        length = int(environ.get("CONTENT_LENGTH") or 0)
    except ValueError:
        return None
    if not 0 < length <= _MAX_BODY:
        return None
    try:
        doc = json.loads(environ["wsgi.input"].read(length))
    except (ValueError, UnicodeDecodeError):
        return None
    return doc if isinstance(doc, dict) else None


def _json(start_response: StartResponse, status: str, doc: dict[str, object]) -> list[bytes]:
    body = json.dumps(doc, allow_nan=False).encode("utf-8")
    start_response(status, [("Content-Type", "application/json"), ("Content-Length", str(len(body))),
                            ("Cache-Control", "no-store")])
    return [body]


def _plain(start_response: StartResponse, status: str, text: str) -> list[bytes]:
    body = text.encode("utf-8")
    start_response(status, [("Content-Type", "text/plain; charset=utf-8"),
                            ("Content-Length", str(len(body)))])
    return [body]


_PAGE: Final = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>flightsvc preview</title>
<style>
body { margin: 0; background: #111; color: #ddd; font: 14px sans-serif; }
#bar { padding: 6px 10px; display: flex; gap: 16px; align-items: center; }
#state { font-weight: bold; } #wrap { position: relative; display: inline-block; }
#view { display: block; cursor: crosshair; user-select: none; -webkit-user-drag: none; }
#drag { position: absolute; border: 2px dashed #0f0; display: none; pointer-events: none; }
</style></head><body>
<div id="bar"><span>flightsvc</span><span id="state">idle</span><span id="info"></span>
<button id="stop">stop tracking</button>
<span>click a target, or drag a box around it</span></div>
<div id="wrap"><img id="view" alt="live view" draggable="false"><div id="drag"></div></div>
<script>
"use strict";
const view = document.getElementById("view"), drag = document.getElementById("drag");
let down = null;
function norm(ev) {
  const r = view.getBoundingClientRect();
  return {x: Math.min(1, Math.max(0, (ev.clientX - r.left) / r.width)),
          y: Math.min(1, Math.max(0, (ev.clientY - r.top) / r.height)), px: ev.clientX - r.left,
          py: ev.clientY - r.top};
}
function post(path, body) {
  return fetch(path, {method: "POST", headers: {"Content-Type": "application/json"},
                      body: JSON.stringify(body || {})}).then(r => r.json());
}
view.addEventListener("mousedown", ev => { ev.preventDefault(); down = norm(ev); });
view.addEventListener("mousemove", ev => {
  if (!down) return;
  const p = norm(ev);
  Object.assign(drag.style, {display: "block", left: Math.min(down.px, p.px) + "px",
    top: Math.min(down.py, p.py) + "px", width: Math.abs(p.px - down.px) + "px",
    height: Math.abs(p.py - down.py) + "px"});
});
view.addEventListener("mouseup", ev => {
  if (!down) return;
  const p = norm(ev), d = down; down = null; drag.style.display = "none";
  const dragged = Math.abs(p.px - d.px) > 4 && Math.abs(p.py - d.py) > 4;
  post("track", dragged ? {x0: d.x, y0: d.y, x1: p.x, y1: p.y} : {x: p.x, y: p.y})
    .then(r => { document.body.dataset.lastCommand = JSON.stringify(r); });
});
document.getElementById("stop").addEventListener("click", () => post("stop"));
function poll() {
  fetch("state").then(r => r.json()).then(s => {
    document.getElementById("state").textContent = s.state;
    document.body.dataset.state = s.state;
    const score = s.score === null ? "" : ", score " + s.score.toFixed(2);
    const info = s.frame === null ? "no frame yet" : "frame " + s.frame + score;
    document.getElementById("info").textContent = info;
  }).catch(() => {}).finally(() => setTimeout(poll, 250));
}
window.addEventListener("load", () => { view.src = "stream.mjpg"; poll(); });
</script></body></html>
"""
