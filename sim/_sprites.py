"""Sprites: targets and occluders as textured, alpha-masked planar patches seen from above. It
owns the target and occluder kinds, :class:`Sprite` (the patch: reflectance, thermal radiance,
alpha, metric size), the seeded generators :func:`make_target`, :func:`make_occluder` and
:func:`make_band_occluder` (long roofs, tree lines, cloud banks that hide a target for a while),
and :class:`Placed`, a sprite put at a NED position and heading.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from sim._procedural import F32, F64, _noise_1d, _noise_image, _ro, _value_noise, to_gray


class TargetKind(enum.StrEnum):
    CAR = "car"
    PERSON = "person"
    QUADROTOR = "quadrotor"
    HOT_BLOB = "hot_blob"
    """A small hot object (e.g. a burning spot or a tiny drone seen in thermal IR)."""
    TRUCK = "truck"
    """A cab-over lorry, 9 x 2.5 m, ribbed box body (the ``hdr-shift`` suite only)."""
    CYCLIST = "cyclist"
    """A rider on a bicycle seen from above, 1.8 x 0.6 m (the ``hdr-shift`` suite only)."""


class OccluderKind(enum.StrEnum):
    TREE = "tree"
    BUILDING = "building"
    TREE_LINE = "tree_line"
    """A long band of canopy (a hedge or the edge of a wood); see :func:`make_band_occluder`."""
    CLOUD = "cloud"
    """A low cloud / smoke bank with soft edges, floating well above the target."""


@dataclass(frozen=True, slots=True, eq=False)
class Sprite:
    """A textured planar patch seen from above. Columns run along the body's forward axis.

    ``alpha`` in [0, 1]; ``bgr``/``gray`` linear reflectance; ``thermal`` IR radiance. The patch
    spans ``length_m`` (forward) by ``width_m`` (right), centred on its reference point.
    """

    bgr: F32
    gray: F32
    thermal: F32
    alpha: F32
    length_m: float
    width_m: float

    def body_from_sprite(self) -> F64:
        """3x3 affine ``[forward_m, right_m, 1] = A @ [col, row, 1]``."""
        h, w = self.alpha.shape
        sx, sy = self.length_m / w, self.width_m / h
        return np.array([[sx, 0.0, -self.length_m / 2 + sx / 2],
                         [0.0, sy, -self.width_m / 2 + sy / 2], [0.0, 0.0, 1.0]])


def _sprite(bgr: F32, alpha: F32, thermal: F32, length_m: float, width_m: float) -> Sprite:
    bgr = np.clip(bgr, 0.005, 0.95).astype(np.float32)
    gray = to_gray(bgr)
    alpha = np.clip(alpha, 0.0, 1.0).astype(np.float32)
    thermal = thermal.astype(np.float32)
    for a in (bgr, gray, alpha, thermal):
        _ro(a)
    return Sprite(bgr, gray, thermal, alpha, length_m, width_m)


def _aa_mask(h: int, w: int, draw: object, ss: int = 4) -> F32:
    """Anti-aliased mask: ``draw(canvas, scale)`` paints 255 on a ``ss``-times canvas."""
    canvas = np.zeros((h * ss, w * ss), dtype=np.uint8)
    draw(canvas, ss)  # type: ignore[operator]
    return cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


_CAR_COLOURS = np.array([
    [0.08, 0.08, 0.55], [0.6, 0.6, 0.6], [0.5, 0.2, 0.05], [0.35, 0.35, 0.36],
    [0.04, 0.04, 0.04], [0.1, 0.45, 0.55], [0.7, 0.7, 0.72],
], dtype=np.float32)


def make_target(kind: TargetKind, rng: np.random.Generator) -> tuple[Sprite, float]:
    """A target sprite and the height (m above ground) of its drawn top surface."""
    if kind is TargetKind.CAR:
        L, W, h, w = 4.5, 1.85, 36, 88
        col = _CAR_COLOURS[rng.integers(0, len(_CAR_COLOURS))]
        alpha = _aa_mask(h, w, lambda c, s: _rounded_rect(c, s, 1, 1, w - 2, h - 2, 7))
        u = (np.arange(w, dtype=np.float32) + 0.5) / w
        v = (np.arange(h, dtype=np.float32) + 0.5) / h
        shade = (0.75 + 0.25 * np.sin(math.pi * v))[:, None] * np.ones((1, w), np.float32)
        bgr = col[None, None, :] * shade[..., None]
        glass = ((u > 0.56) & (u < 0.72))[None, :] | ((u > 0.14) & (u < 0.24))[None, :]
        glass = glass & ((v > 0.12) & (v < 0.88))[:, None]
        bgr[glass] = np.array([0.03, 0.03, 0.035], np.float32)
        roof = ((u > 0.24) & (u < 0.56))[None, :] & ((v > 0.15) & (v < 0.85))[:, None]
        bgr[roof] *= 1.12
        bgr[:, int(0.95 * w):] *= 0.8  # bumper
        bgr += rng.normal(0, 0.01, size=bgr.shape).astype(np.float32)
        thermal = np.full((h, w), 0.42, np.float32)
        thermal[:, int(0.72 * w):] = 0.75  # hot engine bay (front)
        thermal[glass] = 0.33
        return _sprite(bgr, alpha, thermal, L, W), 1.5
    if kind is TargetKind.PERSON:
        L, W, h, w = 0.35, 0.55, 22, 14
        cloth = rng.uniform(0.05, 0.6, size=3).astype(np.float32)

        def draw(c: npt.NDArray[np.uint8], s: int) -> None:
            cv2.ellipse(c, (w * s // 2, h * s // 2), (w * s // 2 - s, h * s // 2 - s), 0, 0,
                        360, 255, -1)

        alpha = _aa_mask(h, w, draw)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - w / 2 + 0.5) / (w / 2)) ** 2 + ((yy - h / 2 + 0.5) / (h / 2)) ** 2
        bgr = cloth[None, None, :] * (1.0 - 0.35 * r2)[..., None]
        head = r2 < 0.18
        bgr[head] = np.array([0.05, 0.07, 0.1], np.float32)
        thermal = np.where(head, 0.8, 0.55).astype(np.float32)
        return _sprite(bgr, alpha, thermal, L, W), 1.7
    if kind is TargetKind.QUADROTOR:
        L = W = 0.6
        h = w = 30

        def draw_arms(c: npt.NDArray[np.uint8], s: int) -> None:
            n = w * s
            cv2.line(c, (3 * s, 3 * s), (n - 3 * s, n - 3 * s), 255, 2 * s)
            cv2.line(c, (n - 3 * s, 3 * s), (3 * s, n - 3 * s), 255, 2 * s)
            cv2.rectangle(c, (n // 2 - 4 * s, n // 2 - 3 * s), (n // 2 + 4 * s, n // 2 + 3 * s),
                          255, -1)

        def draw_rotors(c: npt.NDArray[np.uint8], s: int) -> None:
            n = w * s
            for cx, cy in ((5, 5), (w - 5, 5), (5, w - 5), (w - 5, w - 5)):
                cv2.circle(c, (cx * s, cy * s), 5 * s, 255, -1)
            del n

        arms = _aa_mask(h, w, draw_arms)
        rotors = _aa_mask(h, w, draw_rotors)
        alpha = np.maximum(arms, 0.55 * rotors)
        body_col = np.array([0.05, 0.05, 0.05], np.float32) * rng.uniform(0.8, 3.0)
        rotor_col = np.array([0.3, 0.3, 0.3], np.float32)
        wa = arms / np.maximum(alpha, 1e-6)
        bgr = wa[..., None] * body_col + (1 - wa[..., None]) * rotor_col
        thermal = 0.45 + 0.4 * rotors * (1 - arms) + 0.3 * arms
        return _sprite(bgr, alpha, thermal, L, W), 12.0
    if kind is TargetKind.TRUCK:
        return _truck(rng), 3.2
    if kind is TargetKind.CYCLIST:
        return _cyclist(rng), 1.6
    # HOT_BLOB
    L = W = 0.8
    h = w = 16
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2 + 0.5) / (w / 2)) ** 2 + ((yy - h / 2 + 0.5) / (h / 2)) ** 2
    alpha = np.clip((1.0 - r2) * 4.0, 0.0, 1.0).astype(np.float32)
    bgr = np.full((h, w, 3), 0.3, np.float32) * (1.0 - 0.4 * r2)[..., None]
    thermal = (0.55 + 0.4 * np.exp(-r2 * 2.5)).astype(np.float32)
    return _sprite(bgr, alpha, thermal, L, W), 0.5


def _truck(rng: np.random.Generator) -> Sprite:
    """A lorry: a ribbed box body (light, seeded tint) behind a darker cab with a windscreen."""
    L, W, h, w = 9.0, 2.5, 28, 100
    alpha = _aa_mask(h, w, lambda c, s: _rounded_rect(c, s, 1, 1, w - 2, h - 2, 2))
    u = (np.arange(w, dtype=np.float32) + 0.5) / w
    body = np.float32(rng.uniform(0.45, 0.85)) * rng.uniform(0.8, 1.0, 3).astype(np.float32)
    cab = np.array([0.05, 0.1, 0.5], np.float32) * rng.uniform(0.5, 1.5)
    ribs = (0.85 + 0.15 * np.cos(2.0 * math.pi * u * 24.0)).astype(np.float32)
    bgr = np.ones((h, w, 3), np.float32) * body * ribs[None, :, None]
    front = u > 0.8
    bgr[:, front] = cab
    bgr[:, (u > 0.78) & (u <= 0.8)] = 0.04  # the gap between cab and body
    bgr[3:-3, u > 0.93] = np.array([0.03, 0.03, 0.035], np.float32)  # windscreen
    bgr += rng.normal(0, 0.01, size=bgr.shape).astype(np.float32)
    thermal = np.full((h, w), 0.36, np.float32)
    thermal[:, front] = 0.8  # engine under the cab
    return _sprite(bgr, alpha, thermal, L, W)


def _cyclist(rng: np.random.Generator) -> Sprite:
    """A cyclist: two thin wheels in line, a frame, and the rider's back and helmet over them."""
    L, W, h, w = 1.8, 0.6, 12, 36
    shirt = rng.uniform(0.1, 0.8, size=3).astype(np.float32)

    def bike(c: npt.NDArray[np.uint8], s: int) -> None:
        cv2.line(c, (1 * s, h * s // 2), ((w - 1) * s, h * s // 2), 255, max(1, s))
        cv2.line(c, (w * s // 3, h * s // 2 - 2 * s), (w * s // 3, h * s // 2 + 2 * s), 255, max(1, s))

    def rider(c: npt.NDArray[np.uint8], s: int) -> None:
        cv2.ellipse(c, (w * s // 2, h * s // 2), (8 * s, h * s // 2 - s), 0, 0, 360, 255, -1)
        cv2.circle(c, (w * s // 2 + 7 * s, h * s // 2), 3 * s, 255, -1)

    frame, body = _aa_mask(h, w, bike), _aa_mask(h, w, rider)
    alpha = np.maximum(frame, body)
    wb = body / np.maximum(alpha, 1e-6)
    tyres = np.array([0.04, 0.04, 0.04], np.float32)
    bgr = (wb[..., None] * shirt + (1.0 - wb[..., None]) * tyres).astype(np.float32)
    thermal = (0.3 + 0.45 * body).astype(np.float32)
    return _sprite(bgr, alpha, thermal, L, W)


def _rounded_rect(c: npt.NDArray[np.uint8], s: int, x0: int, y0: int, x1: int, y1: int,
                  r: int) -> None:
    x0, y0, x1, y1, r = x0 * s, y0 * s, x1 * s, y1 * s, r * s
    cv2.rectangle(c, (x0 + r, y0), (x1 - r, y1), 255, -1)
    cv2.rectangle(c, (x0, y0 + r), (x1, y1 - r), 255, -1)
    for cx, cy in ((x0 + r, y0 + r), (x1 - r, y0 + r), (x0 + r, y1 - r), (x1 - r, y1 - r)):
        cv2.circle(c, (cx, cy), r, 255, -1)


def make_occluder(kind: OccluderKind, size_m: float, rng: np.random.Generator) -> Sprite:
    """A tree canopy (irregular disk of foliage) or a building roof, ``size_m`` across.

    The band kinds (``TREE_LINE``, ``CLOUD``) give a ``size_m`` square :func:`make_band_occluder`.
    """
    if kind in (OccluderKind.TREE_LINE, OccluderKind.CLOUD):
        return make_band_occluder(kind, size_m, size_m, rng)
    n = 64
    if kind is OccluderKind.TREE:
        ang = np.linspace(0, 2 * math.pi, 48, endpoint=False)
        rad = 1.0 + 0.12 * np.sin(3 * ang + rng.uniform(0, 6)) + rng.normal(0, 0.04, 48)
        rad = 0.46 * n * rad / rad.max()

        def draw(c: npt.NDArray[np.uint8], s: int) -> None:
            pts = np.stack([n / 2 + rad * np.cos(ang), n / 2 + rad * np.sin(ang)], 1) * s
            cv2.fillPoly(c, [np.round(pts).astype(np.int32)], 255)

        alpha = _aa_mask(n, n, draw)
        leaves = _value_noise(rng, n, 8, 3)
        yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
        r = np.sqrt((xx - n / 2) ** 2 + (yy - n / 2) ** 2) / (n / 2)
        shade = 1.0 - 0.5 * np.clip(r, 0, 1) ** 2
        bgr = np.array([0.04, 0.13, 0.07], np.float32) * ((0.5 + leaves) * shade)[..., None]
        thermal = (0.22 + 0.02 * leaves).astype(np.float32)
        return _sprite(bgr, alpha, thermal, size_m, size_m)
    alpha = np.ones((n, n), np.float32)
    alpha[0, :] = alpha[-1, :] = alpha[:, 0] = alpha[:, -1] = 0.5
    tone = rng.uniform(0.12, 0.35)
    v = (np.arange(n, dtype=np.float32) + 0.5) / n
    ridge = np.where(v < 0.5, 0.8, 1.1).astype(np.float32)[:, None] * np.ones((1, n), np.float32)
    grain = _value_noise(rng, n, 16, 2)
    bgr = np.float32(tone) * (ridge * (0.9 + 0.2 * grain))[..., None] * np.array(
        [1.0, 0.95, 0.9], np.float32)
    thermal = (0.30 + 0.02 * grain).astype(np.float32)
    return _sprite(bgr, alpha, thermal, size_m, size_m * 0.8)


def make_band_occluder(
    kind: OccluderKind, length_m: float, width_m: float, rng: np.random.Generator,
) -> Sprite:
    """An elongated occluder ``length_m`` (along its heading) by ``width_m``: a long building
    roof, a tree line or a cloud bank, big enough to hide a target for a chosen time window.

    Alpha is about 0.5 on the nominal ``length_m x width_m`` outline (a hard edge for
    ``BUILDING``, a ragged one for ``TREE_LINE``, a puffy feathered rim for ``CLOUD``, whose
    sprite is larger than the outline by that rim) and 1 well inside it, so the target counts as
    hidden (:mod:`sim.scene`) while its centre is inside. Thermal: roofs and canopies near
    ambient, clouds cold.
    """
    if length_m <= 0 or width_m <= 0:
        raise ValueError("occluder length_m and width_m must be positive")
    cols = int(np.clip(round(4.0 * length_m), 48, 320))
    rows = int(np.clip(round(4.0 * width_m), 24, 256))
    u = ((np.arange(cols, dtype=np.float32) + 0.5) / cols * 2.0 - 1.0)[None, :]
    v = ((np.arange(rows, dtype=np.float32) + 0.5) / rows * 2.0 - 1.0)[:, None]
    # distance (m) in from the sprite's border, along and across
    du = (1.0 - np.abs(u)) * (length_m / 2.0)
    dv = (1.0 - np.abs(v)) * (width_m / 2.0)
    if kind is OccluderKind.BUILDING:
        alpha = np.ones((rows, cols), np.float32)
        alpha[0, :] = alpha[-1, :] = alpha[:, 0] = alpha[:, -1] = 0.5
        tone = rng.uniform(0.12, 0.35)
        ridge = np.where(v < 0.0, 0.8, 1.1).astype(np.float32) * np.ones((1, cols), np.float32)
        grain = _noise_image(rng, cols, rows, 16, 2)
        shade = ridge * (0.9 + 0.2 * grain)
        for _ in range(int(rng.integers(2, 6))):  # rooftop plant: darker boxes
            cw, rw = int(rng.integers(3, max(4, cols // 8))), int(rng.integers(3, max(4, rows // 4)))
            c0, r0 = int(rng.integers(1, cols - cw - 1)), int(rng.integers(1, rows - rw - 1))
            shade[r0:r0 + rw, c0:c0 + cw] *= 0.6
        bgr = np.float32(tone) * shade[..., None] * np.array([1.0, 0.95, 0.9], np.float32)
        thermal = (0.30 + 0.02 * grain).astype(np.float32)
        return _sprite(bgr, alpha, thermal, length_m, width_m)
    if kind is OccluderKind.TREE_LINE:
        # ragged inwards only (the sprite's border clips nothing); 0.5 on the outermost texels
        ragged_w = 0.06 * width_m * (_noise_1d(rng, cols, max(4, cols // 6)) - 1.0)[None, :]
        ragged_l = 0.04 * min(length_m, width_m) * (
            _noise_1d(rng, rows, max(3, rows // 6)) - 1.0)[:, None]
        px_m = min(length_m / cols, width_m / rows)
        inside = np.minimum(dv + ragged_w, du + ragged_l)
        alpha = np.clip(inside / px_m, 0.0, 1.0).astype(np.float32)
        leaves = _noise_image(rng, cols, rows, max(8, cols // 8), 3)
        clumps = _noise_image(rng, cols, rows, max(4, cols // 24), 2)
        shade = (0.5 + leaves) * (0.7 + 0.5 * clumps)
        bgr = np.array([0.04, 0.13, 0.07], np.float32) * shade[..., None]
        thermal = (0.22 + 0.02 * leaves).astype(np.float32)
        return _sprite(bgr, alpha, thermal, length_m, width_m)
    if kind is OccluderKind.CLOUD:
        # a feathered, puffy rim around the nominal outline (the sprite grows by it) and rounded
        # corners; alpha 0.1-0.9 on the outline, 1 from 0.9 rim inside it
        rim = 0.25 * min(length_m, width_m)
        big_l, big_w = length_m + 2.0 * rim, width_m + 2.0 * rim
        cols = int(np.clip(round(4.0 * big_l), 48, 320))
        rows = int(np.clip(round(4.0 * big_w), 24, 256))
        u = ((np.arange(cols, dtype=np.float32) + 0.5) / cols * 2.0 - 1.0)[None, :]
        v = ((np.arange(rows, dtype=np.float32) + 0.5) / rows * 2.0 - 1.0)[:, None]
        du = (1.0 - np.abs(u)) * (big_l / 2.0) - rim
        dv = (1.0 - np.abs(v)) * (big_w / 2.0) - rim
        corner = np.hypot(np.clip(rim - du, 0.0, None), np.clip(rim - dv, 0.0, None))
        puff = _noise_image(rng, cols, rows, 6, 4)
        inside = rim - corner + 0.8 * rim * (puff - 0.5)
        alpha = np.clip(0.5 + inside / rim, 0.0, 1.0).astype(np.float32)
        dens = _noise_image(rng, cols, rows, 10, 4)
        shade = (0.75 + 0.35 * dens) * (0.85 + 0.15 * alpha)
        bgr = (np.float32(rng.uniform(0.55, 0.8)) * shade[..., None]
               * np.array([1.0, 0.97, 0.95], np.float32))
        thermal = (0.13 + 0.02 * dens).astype(np.float32)
        return _sprite(bgr, alpha, thermal, big_l, big_w)
    raise ValueError(f"no band occluder of kind {kind!r} (use BUILDING, TREE_LINE or CLOUD)")


@dataclass(frozen=True, slots=True, eq=False)
class Placed:
    """A sprite placed in the world: reference point (NED, m; ``z`` = -height) and heading."""

    sprite: Sprite
    position_ned_m: F64
    heading_rad: float

    def ned_from_sprite(self) -> F64:
        """3x3 affine ``[north_m, east_m, 1] = A @ [col, row, 1]`` on the sprite's plane."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        rot = np.array([[c, -s, self.position_ned_m[0]], [s, c, self.position_ned_m[1]],
                        [0.0, 0.0, 1.0]], dtype=np.float64)
        return rot @ self.sprite.body_from_sprite()

