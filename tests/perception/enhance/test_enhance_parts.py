"""The enhancement's pure parts: visibility, selection, event-Harris key points, alignment, repair."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception.enhance.align import align_reference, keypoint_map
from perception.enhance.classical import classical_enhance, match_histogram, smooth_planes
from perception.enhance.keypoints import KeyPoints, event_harris, events_in, random_events, rgb_harris
from perception.enhance.region import paste_luma
from perception.enhance.visibility import Region, crop_gray, select_pairs, visibility
from perception.events import make_events


def _texture(h: int = 96, w: int = 96, seed: int = 0) -> np.ndarray:
    """A blocky gray texture in [0.2, 0.8] with corners (float32)."""
    rng = np.random.default_rng(seed)
    small = rng.uniform(0.2, 0.8, size=(h // 8, w // 8)).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST)


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(1.0 / max(np.mean((a - b) ** 2), 1e-12)))


def _moving_square_events(shift_px_per_ms: tuple[float, float], t0: int, t1: int,
                          size: tuple[int, int] = (96, 96)) -> np.ndarray:
    """Events on the outline of three squares translating at the given velocity (every 250 µs)."""
    xs, ys, ts, ps = [], [], [], []
    squares = [(20, 20, 16), (55, 30, 12), (30, 60, 14)]
    for t in range(t0, t1, 250):
        dx = shift_px_per_ms[0] * (t - t0) / 1000.0
        dy = shift_px_per_ms[1] * (t - t0) / 1000.0
        for x0, y0, s in squares:
            for k in range(s):
                for px, py in ((x0 + k, y0), (x0 + k, y0 + s), (x0, y0 + k), (x0 + s, y0 + k)):
                    xs.append(px + dx)
                    ys.append(py + dy)
                    ts.append(t)
                    ps.append(1)
    x = np.clip(np.rint(xs), 0, size[1] - 1)
    y = np.clip(np.rint(ys), 0, size[0] - 1)
    return make_events(np.asarray(ts), x, y, np.asarray(ps))


def test_visibility_is_low_for_flat_dark_and_clipped_regions() -> None:
    tex = _texture()
    good = visibility(tex)
    assert good > 1e-3
    assert visibility(tex * 0.05) < good * 0.01          # under-exposed: detail scaled away
    assert visibility(np.clip(tex * 8.0, 0, 1)) < good * 0.05  # over-exposed: clipped white
    assert visibility(np.full((40, 40), 0.5, np.float32)) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="non-empty 2-D"):
        visibility(np.zeros((0, 4), np.float32))


def test_region_around_is_clipped_and_never_empty() -> None:
    r = Region.around(2.0, 3.0, 50.0, 40.0, 100, 80)
    assert (r.x0, r.y0, r.w, r.h) == (0, 0, 50, 40)
    r = Region.around(99.0, 79.0, 10.0, 10.0, 100, 80, min_side=16)
    assert r.x0 + r.w == 100 and r.y0 + r.h == 80 and r.w == 16
    r = Region.around(50.0, 40.0, 500.0, 500.0, 100, 80)
    assert (r.w, r.h) == (100, 80)
    with pytest.raises(ValueError, match="non-finite"):
        Region.around(float("nan"), 1.0, 5.0, 5.0, 100, 80)


def test_crop_gray_of_bgr_uses_opencv_weights() -> None:
    img = np.zeros((10, 10, 3), np.uint8)
    img[..., 2] = 255  # red
    g = crop_gray(img, Region(2, 2, 4, 4))
    assert g.shape == (4, 4) and g.dtype == np.float32
    assert g[0, 0] == pytest.approx(76 / 255, abs=1 / 255)


def test_selection_pairs_worst_with_best_until_eta_or_p() -> None:
    pairs = select_pairs([1.0, 0.2, 0.95, 0.5])
    assert [(p.objective, p.reference) for p in pairs] == [(1, 0), (3, 0)]  # 0.95 is within eta
    assert len(select_pairs([1.0, 0.1, 0.2, 0.3, 0.4], max_iterations=2)) == 2
    assert select_pairs([0.5, 0.49]) == []
    assert select_pairs([0.0, 0.0]) == []
    with pytest.raises(ValueError, match="finite non-negative"):
        select_pairs([1.0, float("nan")])


def test_event_harris_follows_the_motion_between_the_frames() -> None:
    v = (6.0, -3.0)  # px per ms
    ev = _moving_square_events(v, 0, 3000)
    region = Region(0, 0, 96, 96)
    kp = event_harris(ev, region, 0, 3000, groups=6, radius=6.0, min_events=10)
    assert len(kp) >= 4
    shift = np.median(kp.obj - kp.ref, axis=0)
    # the chain starts in the first group (centre ~0.25 ms) and ends in the last (~2.75 ms); a corner
    # of an event frame is smeared over one group's motion (3 px in x), the tolerance
    assert shift == pytest.approx(np.array(v) * 2.5, abs=3.5)
    back = event_harris(ev, region, 3000, 0, groups=6, radius=6.0, min_events=10)
    assert np.median(back.obj - back.ref, axis=0) == pytest.approx(-np.array(v) * 2.5, abs=3.5)


def test_event_harris_on_binned_events_follows_the_same_motion() -> None:
    v = (6.0, -3.0)
    ev = _moving_square_events(v, 0, 3000)
    region = Region(0, 0, 96, 96)
    kp = event_harris(ev, region, 0, 3000, groups=6, radius=6.0, min_events=10, scale=2)
    assert len(kp) >= 4
    assert kp.ref.min() >= 0 and kp.ref.max() < 96  # region pixels, not cells
    assert np.median(kp.obj - kp.ref, axis=0) == pytest.approx(np.array(v) * 2.5, abs=3.5)
    with pytest.raises(ValueError, match="scale"):
        event_harris(ev, region, 0, 3000, scale=0)


def test_events_given_in_chunks_are_the_events_given_joined() -> None:
    ev = _moving_square_events((2.0, 1.0), 0, 3000)
    chunks = np.array_split(ev, 5)
    region = Region(10, 15, 50, 40)
    joined = events_in(ev, region, 400, 2600)
    split = events_in(chunks, region, 400, 2600)
    for a, b in zip(joined, split, strict=True):
        assert np.array_equal(a, b)
    x, y, t = joined
    assert x.size > 0 and x.min() >= 0 and x.max() < 50 and y.min() >= 0 and y.max() < 40
    assert t.min() >= 400 and t.max() < 2600 and np.all(np.diff(t) >= 0)
    assert events_in([], region, 0, 10)[0].size == 0
    kp1 = event_harris(ev, Region(0, 0, 96, 96), 0, 3000, groups=6, radius=6.0, min_events=10)
    kp2 = event_harris(chunks, Region(0, 0, 96, 96), 0, 3000, groups=6, radius=6.0, min_events=10)
    assert np.array_equal(kp1.ref, kp2.ref) and np.array_equal(kp1.obj, kp2.obj)


def test_smoothing_at_low_resolution_matches_the_full_blur() -> None:
    rng = np.random.default_rng(3)
    planes = cv2.GaussianBlur(rng.random((200, 160, 3)).astype(np.float32), (0, 0), 3)
    planes[40:120, 30:90] += 0.5
    sigma = 50.0
    full = cv2.GaussianBlur(planes, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    fast = smooth_planes(planes, sigma)
    assert fast.shape == planes.shape and fast.dtype == np.float32
    step = float(full.max() - full.min())
    assert float(np.abs(fast - full)[20:-20, 20:-20].max()) < 0.05 * step
    small = smooth_planes(planes[:20, :20], 5.0)  # too small to shrink: the plain blur
    plain = cv2.GaussianBlur(planes[:20, :20], (0, 0), 5.0, borderType=cv2.BORDER_REPLICATE)
    assert np.allclose(small, plain)


def test_event_harris_without_events_gives_no_points() -> None:
    ev = _moving_square_events((1.0, 0.0), 0, 3000)
    assert len(event_harris(ev, Region(0, 0, 96, 96), 5000, 9000)) == 0  # none in that time
    assert len(event_harris(ev, Region(80, 80, 16, 16), 0, 3000)) == 0    # none in that place


def test_random_guide_keeps_positions_and_rgb_guide_matches_corners() -> None:
    ev = _moving_square_events((1.0, 0.0), 0, 3000)
    kp = random_events(ev, Region(10, 10, 60, 60), 0, 3000, count=20, seed=1)
    assert len(kp) == 20 and np.array_equal(kp.ref, kp.obj)
    assert kp.ref.min() >= 0 and kp.ref.max() < 60
    tex = _texture()
    shifted = np.roll(tex, (2, 3), axis=(0, 1))
    rkp = rgb_harris(tex, shifted, radius=5.0)
    assert len(rkp) >= 5
    assert np.median(rkp.obj - rkp.ref, axis=0) == pytest.approx([3.0, 2.0], abs=1.0)


def test_alignment_warps_the_reference_onto_the_objective() -> None:
    tex = _texture()
    ref_pts = np.array([[20, 20], [60, 25], [30, 70], [70, 70]], np.float32)
    kp = KeyPoints(ref_pts, ref_pts + np.float32([4, -2]))
    aligned = align_reference(tex, kp)
    expected = np.roll(tex, (-2, 4), axis=(0, 1))
    inner = (slice(8, -8), slice(8, -8))
    assert np.abs(aligned.image[inner] - expected[inner]).max() < 1e-4
    assert aligned.valid[:, :4].max() == 0.0 and aligned.valid[inner].min() == 1.0
    ident = align_reference(tex, KeyPoints.empty())
    assert np.array_equal(ident.image, tex) and ident.inliers == 0
    kmap = keypoint_map(kp, tex.shape)
    assert kmap.max() == pytest.approx(1.0) and kmap[18, 24] == pytest.approx(1.0)


def test_histogram_matching_undoes_a_monotone_exposure_change() -> None:
    tex = _texture()
    dark = (tex**2.2 * 0.1) ** (1 / 2.2)
    out = match_histogram(dark, tex)
    assert _psnr(out, tex) > _psnr(dark, tex) + 10


def test_classical_repair_brings_a_dark_crop_to_the_reference_and_fills_clipped_pixels() -> None:
    tex = _texture()
    dark = np.floor((tex**2.2 * 0.02) ** (1 / 2.2) * 255) / 255  # 1/50 of the light, quantised
    aligned = align_reference(tex, KeyPoints.empty())
    out = classical_enhance(dark, aligned)
    assert _psnr(out, tex) > _psnr(dark, tex) + 10
    # half the crop in a shadow band 1/30 as bright: the local gain lifts it, the far side stays
    # (the gain field is a quarter of the crop wide, so the band's edge gets a halo)
    shadow = tex.copy()
    shadow[:, :48] = (tex[:, :48] ** 2.2 / 30) ** (1 / 2.2)
    lifted = classical_enhance(shadow, aligned)
    err = lambda a: float(np.abs(a - tex)[:, :24].mean())  # noqa: E731
    assert err(lifted) < 0.6 * err(shadow)
    assert np.abs(lifted - tex)[:, 80:].mean() < 0.05
    white = np.ones_like(tex)
    assert visibility(classical_enhance(white, aligned)) < 1e-4  # an unconfident alignment fills nothing
    grid = np.stack(np.meshgrid(np.arange(10, 90, 16), np.arange(10, 90, 16)), -1).reshape(-1, 2)
    pts = grid.astype(np.float32)
    confident = align_reference(tex, KeyPoints(pts, pts.copy()))
    assert confident.inliers >= 6
    assert _psnr(classical_enhance(white, confident), tex) > 25  # clipped white: the reference fills it
    fallback = classical_enhance(dark, None)  # no reference: CLAHE
    assert visibility(fallback) > visibility(dark)


def test_a_repaired_region_keeps_the_colour_of_a_colour_frame() -> None:
    rng = np.random.default_rng(5)
    image = rng.integers(40, 200, (60, 80, 3), dtype=np.uint8)
    region = Region(10, 20, 30, 25)
    crop = rng.uniform(0.2, 0.8, (25, 30)).astype(np.float32)
    out = paste_luma(image, region, crop)
    assert np.array_equal(out[:20], image[:20]) and np.array_equal(out[:, 40:], image[:, 40:])
    luma = cv2.cvtColor(out, cv2.COLOR_BGR2GRAY)[region.slices].astype(np.float32) / 255.0
    err = np.abs(luma - crop)
    assert float(np.median(err)) < 1.5 / 255  # the repaired brightness (where the colour's gamut
    assert float(err.mean()) < 3.0 / 255  # allows it: saturated colours clip)
    before = cv2.cvtColor(image, cv2.COLOR_BGR2YCrCb)[region.slices][..., 1:].astype(np.int16)
    after = cv2.cvtColor(out, cv2.COLOR_BGR2YCrCb)[region.slices][..., 1:].astype(np.int16)
    inside = (luma > 0.3) & (luma < 0.7)  # away from the gamut's clipping
    assert np.abs(after - before)[inside].mean() < 2.0  # ... and the frame's chroma
    gray = paste_luma(image[..., 0].copy(), region, crop)
    assert np.array_equal(gray[region.slices], np.clip(crop * 255 + 0.5, 0, 255).astype(np.uint8))
