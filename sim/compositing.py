"""Compositing of placed sprites (the target, occluders) over a rendered image, and the target's
ground-truth visibility (the rules are in the :mod:`sim.scene` docstring).

:func:`composite` draws the sprites by their height (lowest first) through the camera's plane
homographies, pre-filtering minified sprites, and returns the :class:`TargetVisibility`;
:func:`warp_roi` and :func:`texels_per_px` are the warping helpers the ground rendering shares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from perception.types import BoxPx
from sim.camera import PosedCamera
from sim.world import Placed, Sprite

__all__ = ["TargetVisibility", "composite", "texels_per_px", "warp_roi"]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class TargetVisibility:
    """Details behind the ground truth at one time."""

    box: BoxPx | None
    visible: bool
    in_view: bool
    unoccluded_fraction: float
    target_ned_m: F64
    centre_px: tuple[float, float] | None


def warp_roi(
    layer: F32, h_pix_from_src: F64, width: int, height: int, src_shape: tuple[int, int],
) -> tuple[int, int, F32] | None:
    """Warp a small source image into its bounding box ROI of the ``width x height`` image."""
    h, w = src_shape
    corners = np.array([[-0.5, -0.5, 1], [w - 0.5, -0.5, 1], [w - 0.5, h - 0.5, 1],
                        [-0.5, h - 0.5, 1]], dtype=np.float64).T
    p = h_pix_from_src @ corners
    if np.any(p[2] <= 1e-9):
        return None
    u, v = p[0] / p[2], p[1] / p[2]
    x0, x1 = max(math.floor(float(u.min())) - 1, 0), min(math.ceil(float(u.max())) + 2, width)
    y0, y1 = max(math.floor(float(v.min())) - 1, 0), min(math.ceil(float(v.max())) + 2, height)
    if x1 <= x0 or y1 <= y0:
        return None
    t = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    out = cv2.warpPerspective(layer, t @ h_pix_from_src, (x1 - x0, y1 - y0),
                              flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=0)
    return x0, y0, np.asarray(out, dtype=np.float32)


def texels_per_px(h: F64, u: float, v: float) -> float:
    """Minification of the map ``h`` (source -> pixels) around source point ``(u, v)``."""
    pts = np.array([[u, v, 1.0], [u + 1.0, v, 1.0], [u, v + 1.0, 1.0]]).T
    q = h @ pts
    q = q[:2] / q[2]
    a = q[:, 1] - q[:, 0]
    b = q[:, 2] - q[:, 0]
    area = abs(a[0] * b[1] - a[1] * b[0])
    return 1.0 / math.sqrt(max(area, 1e-12))


def _sprite_layers(sprite: Sprite, channel: str) -> tuple[F32, F32]:
    """The sprite's layer for ``channel`` (``bgr``, ``gray`` or ``thermal``) and its alpha."""
    layer = {"bgr": sprite.bgr, "gray": sprite.gray, "thermal": sprite.thermal}[channel]
    return layer, sprite.alpha


def composite(
    img: F32, cam: PosedCamera, channel: str, target: Placed, occluders: tuple[Placed, ...],
    width: int, height: int,
) -> TargetVisibility:
    """Draw ``target`` and ``occluders`` over the ``width x height`` image ``img`` (in place, lowest
    first) and compute the GT visibility (:mod:`sim.scene` docstring)."""
    w, h = width, height
    items = sorted([(float(-o.position_ned_m[2]), 1, o) for o in occluders]
                   + [(float(-target.position_ned_m[2]), 0, target)], key=lambda x: x[:2])
    t_alpha: tuple[int, int, F32] | None = None
    vis: F32 | None = None
    for _, is_occ, placed in items:
        hmat = cam.plane_homography(float(placed.position_ned_m[2])) @ placed.ned_from_sprite()
        layer, alpha = _sprite_layers(placed.sprite, channel)
        src_h, src_w = alpha.shape
        ratio = texels_per_px(hmat, src_w / 2.0, src_h / 2.0)
        if ratio > 1.5:  # pre-filter minified sprites (area resampling)
            f = 1.0 / ratio
            nw, nh = max(2, round(src_w * f)), max(2, round(src_h * f))
            layer = np.asarray(cv2.resize(layer, (nw, nh), interpolation=cv2.INTER_AREA),
                               np.float32)
            alpha = np.asarray(cv2.resize(alpha, (nw, nh), interpolation=cv2.INTER_AREA),
                               np.float32)
            sx, sy = src_w / nw, src_h / nh
            hmat = hmat @ np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5],
                                    [0.0, 0.0, 1.0]])
            src_h, src_w = alpha.shape
        wa = warp_roi(alpha, hmat, w, h, (src_h, src_w))
        if wa is None:
            continue
        x0, y0, a = wa
        wl = warp_roi(layer, hmat, w, h, (src_h, src_w))
        if wl is None:
            continue
        lay = wl[2]
        roi = img[y0:y0 + a.shape[0], x0:x0 + a.shape[1]]
        a3 = a[..., None] if roi.ndim == 3 else a
        roi *= 1.0 - a3
        roi += a3 * lay
        if not is_occ:
            t_alpha = (x0, y0, a)
            vis = a.copy()
        elif t_alpha is not None and vis is not None:
            tx, ty, ta = t_alpha
            ox0, oy0 = max(tx, x0), max(ty, y0)
            ox1 = min(tx + ta.shape[1], x0 + a.shape[1])
            oy1 = min(ty + ta.shape[0], y0 + a.shape[0])
            if ox1 > ox0 and oy1 > oy0:
                vis[oy0 - ty:oy1 - ty, ox0 - tx:ox1 - tx] *= (
                    1.0 - a[oy0 - y0:oy1 - y0, ox0 - x0:ox1 - x0])
    return _visibility(cam, target, t_alpha, vis, width, height)


def _visibility(
    cam: PosedCamera, target: Placed, t_alpha: tuple[int, int, F32] | None,
    vis: F32 | None, width: int, height: int,
) -> TargetVisibility:
    ned = target.position_ned_m.copy()
    ned.setflags(write=False)
    c = cam.project(ned[None, :])[0]
    centre = None if np.any(np.isnan(c)) else (float(c[0]), float(c[1]))
    in_view = centre is not None and (-0.5 <= centre[0] <= width - 0.5
                                      and -0.5 <= centre[1] <= height - 0.5)
    if t_alpha is None or vis is None or not in_view:
        return TargetVisibility(None, False, in_view, 0.0, ned, centre)
    total = float(t_alpha[2].sum())
    frac = float(vis.sum()) / total if total > 1e-9 else 0.0
    thr = min(0.3, 0.5 * float(vis.max()))
    rows = np.flatnonzero((vis > thr).any(axis=1))
    cols = np.flatnonzero((vis > thr).any(axis=0))
    visible = frac >= 0.5 and rows.size > 0 and thr > 0
    box = None
    if visible:
        x0, y0 = t_alpha[0], t_alpha[1]
        box = BoxPx(float(x0 + cols[0]), float(y0 + rows[0]), float(cols[-1] - cols[0] + 1),
                    float(rows[-1] - rows[0] + 1))
    return TargetVisibility(box, visible, in_view, frac, ned, centre)
