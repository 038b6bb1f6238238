"""Voxel grid (ED-DCFNet eq. 1, E2VID (B-1) normalisation): invariants and crops."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.events import EVENT_DTYPE, make_events, polarity_frame
from perception.events._voxel import patch_affine, voxel_grid, voxel_patch

W, H = 23, 17


def _events(rng: np.random.Generator, n: int, t_max: int = 10_000) -> np.ndarray:
    t = np.sort(rng.integers(0, t_max, n))
    return make_events(t, rng.integers(0, W, n), rng.integers(0, H, n), rng.choice([-1, 1], n))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 400), bins=st.integers(1, 9),
       explicit=st.booleans())
def test_bins_sum_to_polarity_sum(seed: int, n: int, bins: int, explicit: bool) -> None:
    ev = _events(np.random.default_rng(seed), n)
    t_range = (0, 10_000) if explicit else None
    grid = voxel_grid(ev, W, H, num_bins=bins, t_range=t_range)
    assert grid.shape == (bins, H, W)
    assert grid.dtype == np.float32
    np.testing.assert_allclose(grid.sum(axis=0), polarity_frame(ev, W, H), atol=1e-4)


def test_end_events_go_to_end_bins() -> None:
    ev = make_events([100, 350, 600], [1, 2, 3], [4, 5, 6], [1, -1, 1])
    grid = voxel_grid(ev, W, H, num_bins=5)
    assert grid[0, 4, 1] == 1.0
    assert np.count_nonzero(grid[:, 4, 1]) == 1
    assert grid[4, 6, 3] == 1.0
    assert np.count_nonzero(grid[:, 6, 3]) == 1
    # The middle event sits exactly on bin 2: t* = 4 * 250 / 500 = 2.
    assert grid[2, 5, 2] == -1.0
    assert np.count_nonzero(grid[:, 5, 2]) == 1


def test_bilinear_split_in_time() -> None:
    ev = make_events([0, 125, 1000], [0, 7, 0], [0, 7, 0], [1, 1, 1])
    grid = voxel_grid(ev, W, H, num_bins=5)  # t* = 0.5 for the middle event
    np.testing.assert_allclose(grid[:, 7, 7], [0.5, 0.5, 0.0, 0.0, 0.0])


def test_channels_last_is_a_transpose() -> None:
    ev = _events(np.random.default_rng(3), 300)
    chw = voxel_grid(ev, W, H)
    hwc = voxel_grid(ev, W, H, channels_last=True)
    np.testing.assert_array_equal(hwc, chw.transpose(1, 2, 0))


@pytest.mark.parametrize("region", [(3, 2, 10, 9), (-4, -3, 12, 8), (15, 10, 20, 20), (0, 0, W, H)])
def test_region_equals_crop_of_full(region: tuple[int, int, int, int]) -> None:
    ev = _events(np.random.default_rng(7), 500)
    full = voxel_grid(ev, W, H)
    x0, y0, w, h = region
    padded = np.zeros((5, H + 80, W + 80), dtype=np.float32)
    padded[:, 40:40 + H, 40:40 + W] = full
    expect = padded[:, 40 + y0:40 + y0 + h, 40 + x0:40 + x0 + w]
    np.testing.assert_array_equal(voxel_grid(ev, W, H, region=region), expect)


def test_input_not_mutated() -> None:
    ev = _events(np.random.default_rng(1), 200)
    ev.flags.writeable = False
    before = ev.copy()
    voxel_grid(ev, W, H, region=(2, 2, 8, 8))
    voxel_patch(ev, W, H, [(1.5, 2.5, 10.0, 8.0)], 16)
    np.testing.assert_array_equal(ev, before)


def test_empty_input_gives_zeros() -> None:
    ev = np.empty(0, dtype=EVENT_DTYPE)
    assert not voxel_grid(ev, W, H).any()
    assert voxel_grid(ev, W, H, region=(1, 1, 4, 3)).shape == (5, 3, 4)
    assert not voxel_patch(ev, W, H, [(0.0, 0.0, 8.0, 8.0)], 8).any()


def test_all_events_outside_region_give_zeros() -> None:
    ev = make_events([0, 5], [0, 1], [0, 1], [1, 1])
    assert not voxel_grid(ev, W, H, region=(10, 10, 5, 5)).any()


def test_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="EVENT_DTYPE"):
        voxel_grid(np.zeros(3), W, H)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="outside"):
        voxel_grid(make_events([0], [W], [0], [1]), W, H)


def test_patch_identity_window_is_the_grid() -> None:
    ev = _events(np.random.default_rng(5), 400)
    full = voxel_grid(ev, W, H)
    patch = voxel_patch(ev, W, H, [(4.0, 3.0, 8.0, 8.0)], 8)  # scale 1, integer offset
    np.testing.assert_allclose(patch[0], full[:, 3:11, 4:12], atol=1e-6)


def test_patch_affine_maps_window_corners() -> None:
    m = patch_affine((10.0, 20.0, 40.0, 20.0), 8)
    # Image pixel-centre index i sits at continuous i + 0.5; the window's left edge maps to -0.5.
    assert m[0, 0] * 9.5 + m[0, 2] == pytest.approx(-0.5)
    assert m[1, 1] * 39.5 + m[1, 2] == pytest.approx(7.5)


def test_shrunk_patch_keeps_event_density() -> None:
    rng = np.random.default_rng(11)
    n, w, h = 20_000, 200, 160
    ev = make_events(np.sort(rng.integers(0, 1000, n)), rng.integers(0, w, n), rng.integers(0, h, n),
                     np.ones(n))
    patch = voxel_patch(ev, w, h, [(20.0, 20.0, 120.0, 120.0)], 32)  # 3.75x shrink: box-filtered
    density = n / (w * h)  # events per pixel, all ON
    assert patch.sum(axis=1).mean() == pytest.approx(density, rel=0.1)
