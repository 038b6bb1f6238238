"""Fourier-domain DCF: label, window, sign convention, sub-pixel peak, PSR."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from perception.tracking.dcf import (
    cosine_window,
    dcf_filter,
    dcf_response,
    gaussian_label,
    peak_to_sidelobe,
    response_peak,
    roll_label,
    shift_spectrum,
    signed_shift,
)

S = 48


def _template(seed: int = 0, channels: int = 8) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return torch.from_numpy(rng.standard_normal((channels, S, S)).astype(np.float32))


def _model(z: torch.Tensor, sigma: float = 1.6) -> tuple[torch.Tensor, torch.Tensor]:
    zf = torch.fft.rfft2(z)
    return zf, dcf_filter(zf, torch.fft.rfft2(gaussian_label(S, sigma)))


def test_label_peak_at_origin_and_symmetric() -> None:
    y = gaussian_label(S, 2.0)
    assert float(y[0, 0]) == 1.0
    assert int(torch.argmax(y)) == 0
    torch.testing.assert_close(y[1, 0], y[-1, 0])
    torch.testing.assert_close(y, y.T)


def test_roll_label_moves_both_axes() -> None:
    y = roll_label(gaussian_label(S, 2.0), (10, 3))
    assert divmod(int(torch.argmax(y)), S) == (10, 3)  # not (0, 13) as the flattened roll gave


def test_cosine_window() -> None:
    w = cosine_window(S)
    assert w.shape == (S, S)
    assert float(w[0, 0]) == 0.0
    assert float(w.max()) <= 1.0


@pytest.mark.parametrize("shift", [(0, 0), (3, -5), (-7, 2), (11, 11), (-1, 0)])
def test_shifted_copy_peaks_at_the_shift(shift: tuple[int, int]) -> None:
    z = _template()
    zf, alphaf = _model(z)
    x = torch.roll(z, shifts=shift, dims=(-2, -1))  # x[i] = z[i - d]
    resp = dcf_response(torch.fft.rfft2(x), zf, alphaf, S)
    peak = response_peak(resp)
    assert abs(peak.dy - shift[0]) < 0.1
    assert abs(peak.dx - shift[1]) < 0.1
    assert peak.value == pytest.approx(1.0, abs=1e-3)


def test_subpixel_shift_is_interpolated() -> None:
    z = _template(channels=16)
    zf, alphaf = _model(z, sigma=2.0)
    xf = shift_spectrum(torch.fft.rfft2(z), (2.4, -3.7), S)
    peak = response_peak(dcf_response(xf, zf, alphaf, S))
    assert peak.dy == pytest.approx(2.4, abs=0.25)
    assert peak.dx == pytest.approx(-3.7, abs=0.25)


def test_shift_spectrum_integer_equals_roll() -> None:
    z = _template(channels=2)
    moved = torch.fft.irfft2(shift_spectrum(torch.fft.rfft2(z), (5.0, -2.0), S), s=(S, S))
    torch.testing.assert_close(moved, torch.roll(z, (5, -2), dims=(-2, -1)), atol=1e-4, rtol=0)


def test_signed_shift_wraps() -> None:
    assert signed_shift(3, 48) == 3
    assert signed_shift(24, 48) == 24
    assert signed_shift(25, 48) == -23
    assert signed_shift(47, 48) == -1


def test_psr_higher_for_match_than_noise() -> None:
    z = _template(seed=1)
    zf, alphaf = _model(z)
    match = dcf_response(torch.fft.rfft2(torch.roll(z, (4, 4), dims=(-2, -1))), zf, alphaf, S)
    noise = dcf_response(torch.fft.rfft2(_template(seed=2)), zf, alphaf, S)
    psr_match = peak_to_sidelobe(match, response_peak(match))
    psr_noise = peak_to_sidelobe(noise, response_peak(noise))
    assert psr_match > 20.0
    assert psr_noise < 8.0
    assert psr_match > 3 * psr_noise


def test_batched_response_shape() -> None:
    z = _template()
    zf, alphaf = _model(z)
    xf = torch.fft.rfft2(torch.stack([z, z, z]))
    assert dcf_response(xf, zf[None], alphaf, S).shape == (3, S, S)
