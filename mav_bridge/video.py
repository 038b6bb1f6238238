"""Video streams the camera component advertises, and where the tracker's image lies in them.

A ground station draws the operator's rectangle on the video it shows and sends it normalised to
*that* picture (0..1, origin top-left); the tracker works on the camera's image. When the served
stream is the camera's image scaled to another size, letterboxed or cropped, the two differ, and a
:class:`Placement` says how: the tracker's image, scaled to ``w x h`` stream pixels, with its
top-left corner at stream pixel ``(x, y)`` (negative, or past the stream's edge, where cropped).
Pixels are continuous (pixel ``i`` spans ``[i, i + 1)``), so the mappings are exact affine maps:

    u_image = (u_stream * stream_w - x) / w        u_stream = (x + u_image * w) / stream_w

:func:`fit_placement` is the one place the integer layout is decided; the encoder that composes the
stream's frames and the component that maps TRACK_* commands and tracking statuses both use it, so
they cannot disagree. Pure: no I/O, no clock.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from mav_bridge.messages import VideoStreamEncoding, VideoStreamType

__all__ = ["Fit", "Placement", "VideoStream", "VideoStreamEncoding", "VideoStreamType", "fit_placement"]

_NAME_BYTES = 32
_URI_BYTES = 160
_U16 = 65_535


class Fit(enum.Enum):
    """How the tracker's image is fitted into a stream of another size."""

    STRETCH = "stretch"       # scaled to the whole frame, each axis on its own (aspect not kept)
    LETTERBOX = "letterbox"   # scaled to fit inside, centred, black bars on two sides
    CROP = "crop"             # scaled to cover the frame, centred, the overhang cut off


@dataclass(frozen=True, slots=True)
class Placement:
    """The tracker's ``image_w x image_h`` image scaled to ``w x h`` stream pixels at ``(x, y)`` in
    a ``stream_w x stream_h`` stream frame (all integers: the pixels the encoder writes)."""

    image_w: int
    image_h: int
    stream_w: int
    stream_h: int
    x: int
    y: int
    w: int
    h: int

    def __post_init__(self) -> None:
        if min(self.image_w, self.image_h, self.stream_w, self.stream_h, self.w, self.h) <= 0:
            raise ValueError(f"placement sizes must be positive: {self}")
        if self.x >= self.stream_w or self.y >= self.stream_h or self.x + self.w <= 0 or self.y + self.h <= 0:
            raise ValueError(f"the image lies outside the stream frame: {self}")

    @classmethod
    def identity(cls, width: int, height: int) -> Placement:
        """The stream is the tracker's image itself."""
        return cls(width, height, width, height, 0, 0, width, height)

    @property
    def is_identity(self) -> bool:
        return (self.x, self.y, self.w, self.h) == (0, 0, self.stream_w, self.stream_h) \
            and (self.image_w, self.image_h) == (self.stream_w, self.stream_h)

    @property
    def visible_image_fraction(self) -> tuple[float, float]:
        """How much of the image's width and height the stream shows (1 unless cropped)."""
        vis_w = min(self.x + self.w, self.stream_w) - max(self.x, 0)
        vis_h = min(self.y + self.h, self.stream_h) - max(self.y, 0)
        return vis_w / self.w, vis_h / self.h

    def stream_norm_to_image_norm(self, u: float, v: float) -> tuple[float, float]:
        """A point normalised to the stream frame → normalised to the tracker's image (outside
        0..1 where it lies on a letterbox bar)."""
        return (u * self.stream_w - self.x) / self.w, (v * self.stream_h - self.y) / self.h

    def image_norm_to_stream_norm(self, u: float, v: float) -> tuple[float, float]:
        """A point normalised to the tracker's image → normalised to the stream frame (outside
        0..1 where it was cropped away)."""
        return (self.x + u * self.w) / self.stream_w, (self.y + v * self.h) / self.stream_h

    def stream_width_to_image_width(self, fraction: float) -> float:
        """A length as a fraction of the stream's width → as a fraction of the image's width."""
        return fraction * self.stream_w / self.w

    def image_width_to_stream_width(self, fraction: float) -> float:
        return fraction * self.w / self.stream_w

    def image_box_norm_to_stream_norm(self, box: tuple[float, float, float, float],
                                      ) -> tuple[float, float, float, float]:
        """``(x, y, w, h)`` normalised to the image → normalised to the stream (not clipped)."""
        bx, by, bw, bh = box
        sx, sy = self.image_norm_to_stream_norm(bx, by)
        return sx, sy, bw * self.w / self.stream_w, bh * self.h / self.stream_h

    def image_px_to_stream_px(self, x: float, y: float) -> tuple[float, float]:
        """A point in the tracker's image pixels → stream pixels (continuous coordinates)."""
        return self.x + x * self.w / self.image_w, self.y + y * self.h / self.image_h


def fit_placement(image_w: int, image_h: int, stream_w: int, stream_h: int, fit: Fit) -> Placement:
    """Where an ``image_w x image_h`` image goes in a ``stream_w x stream_h`` frame under ``fit``:
    the scaled size is rounded to whole pixels (at least 1) and centred (an odd margin puts the
    extra pixel right / below). Same size: :meth:`Placement.identity` whatever the fit."""
    if min(image_w, image_h, stream_w, stream_h) <= 0:
        raise ValueError(f"sizes must be positive, got {image_w}x{image_h} into {stream_w}x{stream_h}")
    if fit is Fit.STRETCH or (image_w, image_h) == (stream_w, stream_h):
        return Placement(image_w, image_h, stream_w, stream_h, 0, 0, stream_w, stream_h)
    pick = min if fit is Fit.LETTERBOX else max
    scale = pick(stream_w / image_w, stream_h / image_h)
    w = max(1, round(image_w * scale))
    h = max(1, round(image_h * scale))
    if fit is Fit.LETTERBOX:  # the fitting axis fills the frame exactly (no 1-px rounding gap)
        w, h = min(w, stream_w), min(h, stream_h)
    else:
        w, h = max(w, stream_w), max(h, stream_h)
    return Placement(image_w, image_h, stream_w, stream_h, (stream_w - w) // 2, (stream_h - h) // 2, w, h)


@dataclass(frozen=True, slots=True)
class VideoStream:
    """One stream as VIDEO_STREAM_INFORMATION describes it (ids are positions, from 1).

    ``uri``: for RTSP / TCP the URL the ground station opens; for RTP/UDP and MPEG-TS the UDP
    port it listens on (the spec's "URI gives the port number": QGroundControl builds
    ``udp://0.0.0.0:<uri>`` from it). ``placement``: where the tracker's image lies in the stream
    (``None``: the stream is the tracker's image); TRACK_* commands and tracking statuses are in
    the first stream's coordinates."""

    name: str
    stream_type: VideoStreamType
    uri: str
    width_px: int
    height_px: int
    framerate_hz: float
    bitrate_bps: int = 0              # 0: unknown
    hfov_deg: float = 0.0             # 0: unknown
    rotation_deg: int = 0
    encoding: VideoStreamEncoding = VideoStreamEncoding.H264
    thermal: bool = False
    placement: Placement | None = None

    def __post_init__(self) -> None:
        if len(self.name.encode("utf-8")) > _NAME_BYTES:
            raise ValueError(f"stream name must be at most {_NAME_BYTES} bytes, got {self.name!r}")
        if not self.uri or len(self.uri.encode("utf-8")) > _URI_BYTES:
            raise ValueError(f"stream uri must be 1..{_URI_BYTES} bytes, got {self.uri!r}")
        if self.stream_type in (VideoStreamType.RTPUDP, VideoStreamType.MPEG_TS) and not (
                self.uri.isdigit() and 1 <= int(self.uri) <= _U16):
            raise ValueError(f"a {self.stream_type.name} stream's uri is its UDP port, got {self.uri!r}")
        if not (0 < self.width_px <= _U16 and 0 < self.height_px <= _U16):
            raise ValueError(f"stream resolution must be 1..{_U16}, got {self.width_px}x{self.height_px}")
        if not (math.isfinite(self.framerate_hz) and self.framerate_hz >= 0):
            raise ValueError(f"framerate must be finite and >= 0, got {self.framerate_hz}")
        if not 0 <= self.bitrate_bps <= 0xFFFF_FFFF:
            raise ValueError(f"bitrate must be 0..2^32-1 bit/s, got {self.bitrate_bps}")
        if not (math.isfinite(self.hfov_deg) and 0 <= self.hfov_deg <= 360):
            raise ValueError(f"hfov must be 0..360 deg, got {self.hfov_deg}")
        if not 0 <= self.rotation_deg < 360:
            raise ValueError(f"rotation must be 0..359 deg, got {self.rotation_deg}")
        p = self.placement
        if p is not None and (p.stream_w, p.stream_h) != (self.width_px, self.height_px):
            raise ValueError(f"placement is for a {p.stream_w}x{p.stream_h} stream, the stream is "
                             f"{self.width_px}x{self.height_px}")
