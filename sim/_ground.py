"""The ground: a procedural, north-up textured map centred on the NED origin (fields with crop
rows, grass and bare soil, roads with dashed centre lines, fine detail), in linear reflectance
(BGR and gray) and thermal IR radiance, each with its image pyramid, plus the affine that maps a
texel of any pyramid level to ground metres (:class:`GroundTexture`, :func:`make_ground`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np

from sim._procedural import F32, F64, _ro, _value_noise, to_gray


class GroundStyle(enum.StrEnum):
    """The kind of land under the drone. Only ``FARMLAND`` is used by the training and tuning
    suites; the others exist for the ``hdr-shift`` suite (scenes nobody trained or tuned on)."""

    FARMLAND = "farmland"
    """Fields with crop rows, grass and bare soil, roads (the default)."""
    ARID = "arid"
    """Sand, rock and scrub in ochre and grey, faint rows, dusty roads."""
    SNOW = "snow"
    """Snow fields with little texture, dark patches of rock and forest, cleared roads."""


_PALETTES = {
    GroundStyle.FARMLAND: [
        [0.10, 0.30, 0.20],  # green crop (BGR)
        [0.08, 0.22, 0.16],  # dark grass
        [0.14, 0.26, 0.32],  # dry grass / straw
        [0.12, 0.18, 0.26],  # bare brown soil
        [0.09, 0.25, 0.22],  # meadow
        [0.18, 0.30, 0.36],  # stubble, bright
    ],
    GroundStyle.ARID: [
        [0.30, 0.42, 0.52],  # sand
        [0.22, 0.30, 0.38],  # ochre soil
        [0.26, 0.27, 0.28],  # grey rock
        [0.12, 0.20, 0.18],  # scrub
        [0.34, 0.46, 0.55],  # pale dune
        [0.18, 0.22, 0.30],  # red-brown gravel
    ],
    GroundStyle.SNOW: [
        [0.80, 0.78, 0.76],  # fresh snow
        [0.70, 0.68, 0.66],  # packed snow
        [0.76, 0.72, 0.70],  # snow in shade
        [0.12, 0.14, 0.13],  # rock
        [0.08, 0.14, 0.10],  # conifers
        [0.66, 0.66, 0.64],  # old snow
    ],
}
_DETAIL = {GroundStyle.FARMLAND: (0.55, 0.6, 0.35), GroundStyle.ARID: (0.7, 0.45, 0.12),
           GroundStyle.SNOW: (0.85, 0.2, 0.05)}
"""Per style: the fine detail's base and amplitude, and the crop rows' depth."""


@dataclass(frozen=True, slots=True, eq=False)
class GroundTexture:
    """Ground reflectance (BGR + gray) and thermal images with their pyramids.

    Texel ``(col, row)`` of level 0 covers ``north = half - row * texel_m``,
    ``east = col * texel_m - half`` with ``half = size_m / 2``: the texture is a north-up map
    centred on the NED origin. Level ``L`` has texels of ``texel_m * 2**L``.
    """

    bgr_levels: tuple[F32, ...]
    gray_levels: tuple[F32, ...]
    thermal_levels: tuple[F32, ...]
    size_m: float
    texel_m: float

    def ground_from_texel(self, level: int) -> F64:
        """3x3 affine: ``[north_m, east_m, 1] = A @ [col, row, 1]`` at pyramid ``level``."""
        s = self.texel_m * (2**level)
        # pyrDown keeps texel centres aligned as x_L = (x_0 - 0.5) / 2**L + ... ; ignore the
        # sub-texel shift (< texel_m * 2**L / 2), far below the rendering accuracy needed.
        half = self.size_m / 2.0
        return np.array([[0.0, -s, half], [s, 0.0, -half], [0.0, 0.0, 1.0]])


def make_ground(
    rng: np.random.Generator, *, size_px: int = 1536, size_m: float = 192.0, n_levels: int = 6,
    style: GroundStyle = GroundStyle.FARMLAND,
) -> GroundTexture:
    """Fields (crop rows, grass, bare soil), roads with lane marks, fine grass/soil detail; the
    ``style`` swaps the palette and the texture's depth (the same random draws for every style)."""
    n = size_px
    texel = size_m / n
    coarse = n // 4
    # fields: Voronoi cells at coarse resolution, warped by low-frequency noise
    n_fields = 36
    seeds = rng.uniform(0, coarse, size=(n_fields, 2)).astype(np.float32)
    yy, xx = np.mgrid[0:coarse, 0:coarse].astype(np.float32)
    warp = _value_noise(rng, coarse, 4, 3) - 0.5
    xw = xx + 18.0 * warp
    yw = yy + 18.0 * warp.T
    d2 = (xw[..., None] - seeds[:, 0]) ** 2 + (yw[..., None] - seeds[:, 1]) ** 2
    field_c = np.argmin(d2, axis=-1).astype(np.int32)
    field = cv2.resize(field_c, (n, n), interpolation=cv2.INTER_NEAREST)

    palette = np.array(_PALETTES[style], dtype=np.float32)
    base, amplitude, rows_depth = _DETAIL[style]
    ftype = rng.integers(0, len(palette), size=n_fields)
    colour = palette[ftype] * rng.uniform(0.8, 1.25, size=(n_fields, 1)).astype(np.float32)
    theta = rng.uniform(0, math.pi, size=n_fields).astype(np.float32)
    period_m = rng.uniform(0.8, 3.0, size=n_fields).astype(np.float32)
    rows_on = (rng.random(n_fields) < 0.6).astype(np.float32)

    xs = (np.arange(n, dtype=np.float32) * np.float32(texel))[None, :]
    ys = (np.arange(n, dtype=np.float32) * np.float32(texel))[:, None]
    cth, sth = np.cos(theta) / period_m, np.sin(theta) / period_m
    phase = xs * cth[field] + ys * sth[field]
    stripes = 1.0 + (rows_depth * rows_on)[field] * np.sin(np.float32(2.0 * math.pi) * phase)
    del phase

    # fine grass/soil detail: a 512-texel (64 m) noise tile repeated, modulated by mid noise
    tile = _value_noise(rng, min(n, 512), 16, 4, persistence=0.6)
    fine = np.tile(tile, (n // tile.shape[0], n // tile.shape[1]))
    mid = cv2.resize(_value_noise(rng, n // 4, 12, 3), (n, n), interpolation=cv2.INTER_LINEAR)
    detail = (base + amplitude * fine) * (0.75 + 0.5 * mid) * stripes
    bgr = colour[field] * detail[..., None]
    del fine, stripes

    # roads: dark asphalt bands with dashed centre lines, drawn as polylines
    road_mask = np.zeros((n, n), dtype=np.uint8)
    marks = np.zeros((n, n), dtype=np.uint8)
    for _ in range(3):
        angle = rng.uniform(0, math.pi)
        off = rng.uniform(-0.3, 0.3) * n
        wiggle_amp = rng.uniform(0, 0.08) * n
        wiggle_f = rng.uniform(0.5, 2.0)
        s = np.linspace(-0.75 * n, 0.75 * n, 400)
        lat = off + wiggle_amp * np.sin(2 * math.pi * wiggle_f * s / n)
        px = n / 2 + s * math.cos(angle) - lat * math.sin(angle)
        py = n / 2 + s * math.sin(angle) + lat * math.cos(angle)
        pts = np.round(np.stack([px, py], axis=1) * 16).astype(np.int32)
        width = max(2, int(rng.uniform(6.0, 9.0) / texel))
        cv2.polylines(road_mask, [pts], False, 255, width, cv2.LINE_AA, shift=4)
        for k in range(0, len(pts) - 1, 4):  # dashes
            cv2.line(marks, tuple(pts[k]), tuple(pts[k + 1]), 255, max(1, int(0.15 / texel)),
                     cv2.LINE_AA, shift=4)
    road = (road_mask.astype(np.float32) / 255.0)[..., None]
    mark = (marks.astype(np.float32) / 255.0)[..., None] * road
    asphalt = np.float32(0.07) * (0.8 + 0.4 * mid[..., None])
    bgr = bgr * (1 - road) + asphalt * road
    bgr = bgr * (1 - mark) + np.float32(0.55) * mark
    bgr = np.clip(bgr, 0.01, 0.9).astype(np.float32)
    gray = to_gray(bgr)
    gain = np.float32(0.18 / float(gray.mean()))
    bgr *= gain
    gray *= gain
    # thermal: low contrast, asphalt warm, vegetation cool
    veg = np.clip((bgr[..., 1] - bgr[..., 2]) * 4.0, 0.0, 1.0)
    thermal = (0.27 + 0.02 * (mid - 0.5) + 0.05 * road[..., 0] - 0.03 * veg).astype(np.float32)

    def pyr(img: F32) -> tuple[F32, ...]:
        levels = [img]
        for _ in range(n_levels - 1):
            levels.append(np.asarray(cv2.pyrDown(levels[-1]), dtype=np.float32))
        for lv in levels:
            _ro(lv)
        return tuple(levels)

    return GroundTexture(pyr(bgr), pyr(gray), pyr(thermal), size_m, texel)
