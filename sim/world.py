"""The synthetic world: a procedural textured ground, targets, occluders and trajectories.

World frame: local NED metres (``x`` north, ``y`` east, ``z`` down, ground at ``z = 0``), as in
:mod:`sim.camera`. Every generator takes an injected, seeded ``np.random.Generator``; nothing is
downloaded and nothing is cached between calls.

Reflectances are linear (a mid-grey surface is ~0.18); thermal images are "IR radiance" in the
same linear units with low background contrast (~0.22-0.32) and hot targets (0.5-0.9).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

__all__ = [
    "GroundTexture",
    "OccluderKind",
    "Placed",
    "Sprite",
    "TargetKind",
    "Trajectory",
    "TrajectoryKind",
    "make_band_occluder",
    "make_ground",
    "make_occluder",
    "make_target",
    "make_trajectory",
    "nominal_speed_m_s",
    "to_gray",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

_GRAY_BGR = np.array([0.114, 0.587, 0.299], dtype=np.float32)


def to_gray(bgr: F32) -> F32:
    """Luminance of a linear BGR image (Rec. 601 weights)."""
    return (bgr @ _GRAY_BGR).astype(np.float32)


def _ro(a: npt.NDArray[np.generic]) -> None:
    a.setflags(write=False)


class TargetKind(enum.StrEnum):
    CAR = "car"
    PERSON = "person"
    QUADROTOR = "quadrotor"
    HOT_BLOB = "hot_blob"
    """A small hot object (e.g. a burning spot or a tiny drone seen in thermal IR)."""


class OccluderKind(enum.StrEnum):
    TREE = "tree"
    BUILDING = "building"
    TREE_LINE = "tree_line"
    """A long band of canopy (a hedge or the edge of a wood); see :func:`make_band_occluder`."""
    CLOUD = "cloud"
    """A low cloud / smoke bank with soft edges, floating well above the target."""


class TrajectoryKind(enum.StrEnum):
    WANDER = "wander"
    """Seeded sum of sinusoids per axis (smooth, curvy)."""
    ELLIPSE = "ellipse"
    """Constant-speed ellipse around the scene centre."""


# --------------------------------------------------------------------------------------------
# Procedural noise and the ground texture


def _value_noise(
    rng: np.random.Generator, size: int, base_cells: int, octaves: int, persistence: float = 0.5,
) -> F32:
    """Multi-octave value noise in [0, 1] (``size x size``), cubic-interpolated seeded grids."""
    acc = np.zeros((size, size), dtype=np.float32)
    amp, total = 1.0, 0.0
    cells = base_cells
    for _ in range(octaves):
        grid = rng.random((cells + 1, cells + 1), dtype=np.float32)
        up = cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
        acc += np.float32(amp) * up
        total += amp
        amp *= persistence
        cells = min(cells * 2, size)
    acc /= np.float32(total)
    lo, hi = float(acc.min()), float(acc.max())
    return ((acc - lo) / max(hi - lo, 1e-6)).astype(np.float32)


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
) -> GroundTexture:
    """Fields (crop rows, grass, bare soil), roads with lane marks, fine grass/soil detail."""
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

    palette = np.array([
        [0.10, 0.30, 0.20],  # green crop (BGR)
        [0.08, 0.22, 0.16],  # dark grass
        [0.14, 0.26, 0.32],  # dry grass / straw
        [0.12, 0.18, 0.26],  # bare brown soil
        [0.09, 0.25, 0.22],  # meadow
        [0.18, 0.30, 0.36],  # stubble, bright
    ], dtype=np.float32)
    ftype = rng.integers(0, len(palette), size=n_fields)
    colour = palette[ftype] * rng.uniform(0.8, 1.25, size=(n_fields, 1)).astype(np.float32)
    theta = rng.uniform(0, math.pi, size=n_fields).astype(np.float32)
    period_m = rng.uniform(0.8, 3.0, size=n_fields).astype(np.float32)
    rows_on = (rng.random(n_fields) < 0.6).astype(np.float32)

    xs = (np.arange(n, dtype=np.float32) * np.float32(texel))[None, :]
    ys = (np.arange(n, dtype=np.float32) * np.float32(texel))[:, None]
    cth, sth = np.cos(theta) / period_m, np.sin(theta) / period_m
    phase = xs * cth[field] + ys * sth[field]
    stripes = 1.0 + (0.35 * rows_on)[field] * np.sin(np.float32(2.0 * math.pi) * phase)
    del phase

    # fine grass/soil detail: a 512-texel (64 m) noise tile repeated, modulated by mid noise
    tile = _value_noise(rng, min(n, 512), 16, 4, persistence=0.6)
    fine = np.tile(tile, (n // tile.shape[0], n // tile.shape[1]))
    mid = cv2.resize(_value_noise(rng, n // 4, 12, 3), (n, n), interpolation=cv2.INTER_LINEAR)
    detail = (0.55 + 0.6 * fine) * (0.75 + 0.5 * mid) * stripes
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


# --------------------------------------------------------------------------------------------
# Sprites: targets and occluders as textured, alpha-masked planar patches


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
    # HOT_BLOB
    L = W = 0.8
    h = w = 16
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2 + 0.5) / (w / 2)) ** 2 + ((yy - h / 2 + 0.5) / (h / 2)) ** 2
    alpha = np.clip((1.0 - r2) * 4.0, 0.0, 1.0).astype(np.float32)
    bgr = np.full((h, w, 3), 0.3, np.float32) * (1.0 - 0.4 * r2)[..., None]
    thermal = (0.55 + 0.4 * np.exp(-r2 * 2.5)).astype(np.float32)
    return _sprite(bgr, alpha, thermal, L, W), 0.5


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


def _noise_image(rng: np.random.Generator, cols: int, rows: int, base_cells: int,
                 octaves: int) -> F32:
    """Value noise in [0, 1] resampled to ``rows x cols``."""
    n = max(cols, rows)
    sq = _value_noise(rng, n, base_cells, octaves)
    return np.asarray(cv2.resize(sq, (cols, rows), interpolation=cv2.INTER_LINEAR), np.float32)


def _noise_1d(rng: np.random.Generator, n: int, cells: int) -> F32:
    """Smooth seeded 1-D noise in [-1, 1] of length ``n`` (cubic through ``cells + 1`` knots)."""
    knots = rng.uniform(-1.0, 1.0, size=(1, cells + 1)).astype(np.float32)
    out = cv2.resize(knots, (n, 1), interpolation=cv2.INTER_CUBIC)[0]
    return np.asarray(np.clip(out, -1.0, 1.0), np.float32)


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


# --------------------------------------------------------------------------------------------
# Trajectories


def nominal_speed_m_s(kind: TargetKind) -> float:
    """Typical speed: car 8 m/s (~30 km/h), person 1.4 m/s, quadrotor 5 m/s, hot blob 2 m/s."""
    return {TargetKind.CAR: 8.0, TargetKind.PERSON: 1.4, TargetKind.QUADROTOR: 5.0,
            TargetKind.HOT_BLOB: 2.0}[kind]


@dataclass(frozen=True, slots=True, eq=False)
class Trajectory:
    """Smooth horizontal path: ``p(t) = centre + v0 t + sum_k a_k sin(2 pi f_k t + phi_k)``.

    Arrays have shape ``(2, K)`` for (north, east). Height above ground ``height_m`` with a small
    sinusoidal bob for flying targets. Times in seconds, positions NED metres.
    """

    centre_ne_m: F64
    velocity_ne_m_s: F64
    amplitudes_m: F64
    frequencies_hz: F64
    phases_rad: F64
    height_m: float
    bob_m: float = 0.0
    bob_hz: float = 0.3

    def position_ned_m(self, t_s: float) -> F64:
        w = 2.0 * math.pi * self.frequencies_hz
        ne = self.centre_ne_m + self.velocity_ne_m_s * t_s + (
            self.amplitudes_m * np.sin(w * t_s + self.phases_rad)).sum(axis=1)
        z = -self.height_m - self.bob_m * math.sin(2.0 * math.pi * self.bob_hz * t_s)
        return np.array([ne[0], ne[1], z])

    def velocity_ned_m_s(self, t_s: float) -> F64:
        w = 2.0 * math.pi * self.frequencies_hz
        vne = self.velocity_ne_m_s + (self.amplitudes_m * w * np.cos(w * t_s + self.phases_rad)
                                      ).sum(axis=1)
        vz = -self.bob_m * 2.0 * math.pi * self.bob_hz * math.cos(2.0 * math.pi * self.bob_hz * t_s)
        return np.array([vne[0], vne[1], vz])

    def heading_rad(self, t_s: float) -> float:
        """Direction of horizontal motion (from north towards east)."""
        v = self.velocity_ned_m_s(t_s)
        return math.atan2(v[1], v[0])


def make_trajectory(
    kind: TrajectoryKind, rng: np.random.Generator, *, speed_m_s: float, duration_s: float,
    height_m: float, velocity_ne_m_s: tuple[float, float] = (0.0, 0.0), bob_m: float = 0.0,
) -> Trajectory:
    """A seeded path whose mean speed over ``[0, duration_s]`` (relative to ``velocity_ne_m_s``)
    is ``speed_m_s``."""
    v0 = np.asarray(velocity_ne_m_s, dtype=np.float64)
    if kind is TrajectoryKind.ELLIPSE:
        r = speed_m_s * max(duration_s, 4.0) / (2 * math.pi)  # about one lap per duration
        f = speed_m_s / (2 * math.pi * r)
        ph = rng.uniform(0, 2 * math.pi)
        amp = np.array([[r], [0.7 * r]])
        freq = np.array([[f], [f]])
        phase = np.array([[ph + math.pi / 2], [ph]])
    else:
        k = 3
        freq = rng.uniform(0.04, 0.2, size=(2, k))
        phase = rng.uniform(0, 2 * math.pi, size=(2, k))
        amp = rng.uniform(0.3, 1.0, size=(2, k)) / freq
    traj = Trajectory(np.zeros(2), np.zeros(2), amp, freq, phase, height_m, bob_m)
    ts = np.linspace(0.0, max(duration_s, 1e-3), 64)
    mean_speed = float(np.mean([np.linalg.norm(traj.velocity_ned_m_s(t)[:2]) for t in ts]))
    amp = amp * (speed_m_s / max(mean_speed, 1e-9))
    centre = -(amp * np.sin(phase)).sum(axis=1)  # start at the origin
    return Trajectory(centre, v0, amp, freq, phase, height_m, bob_m)
