"""Command plumbing of the camera component: replies, retransmission bookkeeping, rate-limited refusal
logging, and the validation of MAV_CMD_CAMERA_TRACK_POINT / TRACK_RECTANGLE (see :mod:`mav_bridge.camera`).

Pure functions and small records; the :class:`~mav_bridge.camera.CameraComponent` owns the state.
Private: used only by :mod:`mav_bridge.camera`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

from mav_bridge._camera_types import OperatorRequest, TrackPointRequest, TrackRectangleRequest
from mav_bridge.messages import CommandIn, MavCmd, MavMessage, MavResult

if TYPE_CHECKING:
    from mav_bridge.camera import CameraConfig

#: The camera component's logger (records keep the name they had before this module was split off).
logger = logging.getLogger("mav_bridge.camera")


class RefusalLog:
    """One log line per refused command for the first few of each interval, then a count."""

    def __init__(self, burst: int, interval_us: int) -> None:
        self._burst, self._interval_us = burst, interval_us
        self._window_start: int | None = None
        self._in_window = 0
        self.suppressed = 0
        """Refusals not logged one by one since the last summary."""

    def log(self, line: str, now_us: int | None) -> None:
        now = now_us if now_us is not None else 0
        if self._window_start is None or now - self._window_start >= self._interval_us:
            if self.suppressed:
                logger.warning("%d more commands refused in the last %.0f s (not logged one by one)",
                               self.suppressed, self._interval_us / 1e6)
            self._window_start, self._in_window, self.suppressed = now, 0, 0
        self._in_window += 1
        if self._in_window <= self._burst:
            logger.info("%s", line)
        else:
            self.suppressed += 1


@dataclass(slots=True)
class Recent:
    confirmation: int
    params: tuple[float, ...]
    result: MavResult
    t_us: int


@dataclass(frozen=True, slots=True)
class Reply:
    result: MavResult
    after: tuple[MavMessage, ...] = ()
    request: OperatorRequest | None = None
    reason: str = ""


Handler = Callable[[CommandIn, int, bool], "Reply | None"]

#: Commands whose effects are idempotent requests: a retransmission is simply executed again.
IDEMPOTENT: Final = frozenset({MavCmd.REQUEST_MESSAGE, MavCmd.REQUEST_CAMERA_INFORMATION,
                               MavCmd.REQUEST_VIDEO_STREAM_INFORMATION, MavCmd.REQUEST_VIDEO_STREAM_STATUS})


def same_params(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


def as_int(value: float) -> int | None:
    """The integer a float parameter carries, ``None`` if NaN/inf or not integral."""
    if not math.isfinite(value) or value != math.floor(value):
        return None
    return int(value)


def unit(value: float) -> bool:
    return math.isfinite(value) and 0.0 <= value <= 1.0


def clip_unit(value: float) -> float:
    return min(1.0, max(0.0, value))


def camera_id_ok(cfg: CameraConfig, value: float) -> bool:
    """Target Camera ID: NaN (unset, as MAVSDK sends), 0 (all cameras) or our own compid."""
    if math.isnan(value):
        return True
    return as_int(value) in (0, cfg.component_id)


def track_point(cfg: CameraConfig, cmd: CommandIn, now_us: int) -> Reply:
    """MAV_CMD_CAMERA_TRACK_POINT (2004): ACCEPTED with a :class:`TrackPointRequest`, or DENIED and why.

    The point and radius are the stream's (``cfg.tracking_placement``), the request's the image's."""
    x, y, radius, cam = cmd.param(1), cmd.param(2), cmd.param(3), cmd.param(4)
    if not camera_id_ok(cfg, cam):
        return Reply(MavResult.DENIED, reason=f"target camera id {cam} is not ours")
    if not (unit(x) and unit(y)):
        return Reply(MavResult.DENIED, reason=f"point ({x}, {y}) outside 0..1")
    if not (math.isnan(radius) or unit(radius)):
        return Reply(MavResult.DENIED, reason=f"radius {radius} outside 0..1")
    placement = cfg.tracking_placement
    if placement is not None:
        sx, sy = x, y
        x, y = placement.stream_norm_to_image_norm(sx, sy)
        if not (unit(x) and unit(y)):
            return Reply(MavResult.DENIED, reason=f"point ({sx}, {sy}) lies outside the camera's image "
                                                  "(on the stream's letterbox bar)")
        if not math.isnan(radius):
            radius = min(1.0, placement.stream_width_to_image_width(radius))
    r = cfg.default_point_radius if math.isnan(radius) else radius
    w_img, h_img = cfg.resolution_h_px, cfg.resolution_v_px
    r_px = r * w_img
    w_px = min(x * w_img + r_px, w_img) - max(x * w_img - r_px, 0.0)
    h_px = min(y * h_img + r_px, h_img) - max(y * h_img - r_px, 0.0)
    if min(w_px, h_px) < cfg.min_target_px:
        return Reply(MavResult.DENIED, reason=(
            f"point target {w_px:.2f} x {h_px:.2f} px inside the image, need "
            f"{cfg.min_target_px:g} px (radius {radius})"))
    req = TrackPointRequest(now_us, (cmd.src_system, cmd.src_component), x, y,
                            None if math.isnan(radius) else radius)
    return Reply(MavResult.ACCEPTED, request=req, reason=f"track point ({x:.3f}, {y:.3f})")


def track_rectangle(cfg: CameraConfig, cmd: CommandIn, now_us: int) -> Reply:
    """MAV_CMD_CAMERA_TRACK_RECTANGLE (2005): ACCEPTED with a :class:`TrackRectangleRequest`, or DENIED.

    The corners are the stream's (``cfg.tracking_placement``); the request's are the image's, the
    rectangle clipped to the image (a part on a letterbox bar is not in the image)."""
    tlx, tly, brx, bry, cam = cmd.params[:5]
    if not camera_id_ok(cfg, cam):
        return Reply(MavResult.DENIED, reason=f"target camera id {cam} is not ours")
    if not all(unit(v) for v in (tlx, tly, brx, bry)):
        return Reply(MavResult.DENIED, reason=f"rectangle {tlx, tly, brx, bry} outside 0..1")
    placement = cfg.tracking_placement
    if placement is not None:
        tlx, tly = (clip_unit(v) for v in placement.stream_norm_to_image_norm(tlx, tly))
        brx, bry = (clip_unit(v) for v in placement.stream_norm_to_image_norm(brx, bry))
    w_px = (brx - tlx) * cfg.resolution_h_px
    h_px = (bry - tly) * cfg.resolution_v_px
    if min(w_px, h_px) < cfg.min_target_px:
        return Reply(MavResult.DENIED, reason=(
            f"degenerate rectangle ({w_px:.2f} x {h_px:.2f} px, need {cfg.min_target_px:g} px)"))
    req = TrackRectangleRequest(now_us, (cmd.src_system, cmd.src_component), tlx, tly, brx, bry)
    return Reply(MavResult.ACCEPTED, request=req,
                 reason=f"track rectangle ({tlx:.3f}, {tly:.3f})-({brx:.3f}, {bry:.3f})")
