"""The outgoing half of the wire schema (see :mod:`flightsvc.mqtt`): pure track and health encoders."""

from __future__ import annotations

import enum
import json
import math
from collections.abc import Mapping
from typing import Any, Final

from mav_bridge.camera import GeoStatusInput
from perception.boxes import clip_px, px_to_norm
from perception.types import TrackResult, TrackState

__all__ = ["SCHEMA_VERSION", "encode_health", "encode_track"]

SCHEMA_VERSION: Final = 1
"""Version of the JSON schema described in :mod:`flightsvc.mqtt` (the ``"v"`` key)."""


def _num(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _dumps(obj: object) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode()


def encode_track(result: TrackResult, width: int, height: int,
                 geo: GeoStatusInput | None = None) -> bytes:
    """One tracker output → the version-1 track payload (see :mod:`flightsvc.mqtt`).

    ``width``/``height`` are the image size the box is in (for ``box_norm``); ``ValueError``
    when they are not positive. A ``"lost"`` message never carries a box: ``box_px`` and
    ``box_norm`` are ``null`` for it, even where a tracker sent one with its LOST.
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    # Clipped to the image, as the MAVLink tracking status reports it: a tracker's box may reach
    # past the edge while the target leaves the view, and box_norm is documented as 0..1.
    raw = None if result.state is TrackState.LOST else result.box
    box = clip_px(raw, width, height) if raw is not None else None
    msg: dict[str, object] = {
        "v": SCHEMA_VERSION,
        "t_us": int(result.t_us),
        "state": result.state.value,
        "score": _num(result.score),
        "box_px": None if box is None else [float(v) for v in box.as_tuple()],
        "box_norm": None if box is None else [float(v) for v in px_to_norm(box, width, height).as_tuple()],
        "geo": None if geo is None else {
            "lat_deg": _num(geo.lat_deg),
            "lon_deg": _num(geo.lon_deg),
            "alt_m": _num(geo.alt_amsl_m),
            "h_acc_m": _num(geo.h_acc_m),
        },
    }
    return _dumps(msg)


def _json_safe(value: object, path: str) -> object:
    """Plain JSON types out of health values; ``TypeError`` naming the key for anything else."""
    if isinstance(value, enum.Enum):
        value = value.value
    elif not isinstance(value, bool | int | float | str | Mapping | list | tuple) and value is not None:
        # numpy arrays (tolist) and numpy scalars (item) become plain Python values
        convert = getattr(value, "tolist", None) or getattr(value, "item", None)
        if not callable(convert):
            raise TypeError(f"health value {path} has type {type(value).__name__}, which is not JSON")
        value = convert()
    if isinstance(value, float):
        result: object = _num(value)
    elif isinstance(value, Mapping):
        result = _json_safe_mapping(value, path)
    elif isinstance(value, list | tuple):
        result = [_json_safe(item, f"{path}[{i}]") for i, item in enumerate(value)]
    elif value is None or isinstance(value, bool | int | str):
        result = value
    else:
        raise TypeError(f"health value {path} has type {type(value).__name__}, which is not JSON")
    return result


def _json_safe_mapping(value: Mapping[Any, object], path: str) -> dict[str, object]:
    out: dict[str, object] = {}
    for key, item in value.items():
        if not isinstance(key, str):
            raise TypeError(f"health key {path}.{key!r} is not a string")
        out[key] = _json_safe(item, f"{path}.{key}")
    return out


def encode_health(health: Mapping[str, object], t_us: int) -> bytes:
    """The service's health dict → the version-1 health payload (``v`` and ``t_us`` first).

    ``TypeError`` for a value that has no JSON form, ``ValueError`` if ``health`` uses the
    reserved keys ``v`` or ``t_us``.
    """
    reserved = {"v", "t_us"} & set(health)
    if reserved:
        raise ValueError(f"health must not use the reserved keys {sorted(reserved)}")
    return _dumps({"v": SCHEMA_VERSION, "t_us": int(t_us), **_json_safe_mapping(health, "health")})
