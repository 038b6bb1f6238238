"""Tests for the ESIM/v2e event simulator (sim.esim) and the dense event frames."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.events import (
    EVENT_DTYPE,
    EventPacket,
    concat_packets,
    count_frame,
    make_events,
    polarity_frame,
    slice_by_time,
    split_at,
)
from sim.esim import EsimConfig, EventSimulator, log_radiance

NOISE_FREE = EsimConfig(sigma_c=0.0, shot_noise_hz=0.0, leak_hz=0.0)
NOISY = EsimConfig(shot_noise_hz=200.0, leak_hz=100.0)  # many noise events in short tests
FAST = settings(max_examples=40, deadline=None)

Image = npt.NDArray[np.float32]
Seq = tuple[list[Image], list[int], int]  # log images, their times (µs), seed


def random_logs(rng: np.random.Generator, n: int, h: int, w: int, eps: float = 1e-3) -> list[Image]:
    """Log images of a random, strongly changing radiance sequence."""
    return [log_radiance(rng.uniform(0.0, 2.0, size=(h, w)), eps) for _ in range(n)]


def simulate(
    images: list[Image], times: list[int], config: EsimConfig, seed: int,
) -> tuple[EventSimulator, list[npt.NDArray[np.void]]]:
    h, w = images[0].shape
    sim = EventSimulator(w, h, config, rng=np.random.default_rng(seed))
    sim.reset(images[0], times[0])
    return sim, [sim.step(img, t) for img, t in zip(images[1:], times[1:], strict=True)]


@st.composite
def sequences(draw: st.DrawFn, max_side: int = 10) -> Seq:
    seed = draw(st.integers(0, 2**32 - 1))
    w = draw(st.integers(1, max_side))
    h = draw(st.integers(1, max_side))
    n = draw(st.integers(2, 5))
    t0 = draw(st.integers(-10**6, 10**12))
    dts = draw(st.lists(st.integers(1, 70_000), min_size=n - 1, max_size=n - 1))
    times = [t0, *(t0 + int(s) for s in np.cumsum(dts))]
    return random_logs(np.random.default_rng(seed), n, h, w), times, seed


def pixel_sequences_ok(events: npt.NDArray[np.void], width: int, refractory_us: int) -> bool:
    pix = events["y"].astype(np.int64) * width + events["x"]
    order = np.lexsort((events["t"], pix))
    same = pix[order][1:] == pix[order][:-1]
    gaps = np.diff(events["t"][order])[same]
    return bool(np.all(gaps >= refractory_us))


# ----------------------------------------------------------------- configuration and purity


@pytest.mark.parametrize(
    "kwargs",
    [
        {"c_pos": 0.0}, {"c_neg": -0.1}, {"c_pos": 0.005}, {"c_pos": math.nan},
        {"sigma_c": -0.01}, {"refractory_us": -1}, {"log_eps": 0.0}, {"shot_noise_hz": -1.0},
        {"leak_hz": math.inf}, {"max_log_step": 0.0}, {"max_substeps": 0},
    ],
)
def test_config_rejects_nonsense(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):  # noqa: PT011 - one message per field
        EsimConfig(**kwargs)  # type: ignore[arg-type]


def test_config_rejects_wrong_types() -> None:
    with pytest.raises(TypeError):
        EsimConfig(refractory_us=1.5)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        EsimConfig(max_substeps=True)


def test_log_radiance_is_pure_float32() -> None:
    rad = np.array([[0.0, 0.5], [2.0, -0.1]])
    before = rad.copy()
    out = log_radiance(rad, eps=1e-3)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(rad, before)
    np.testing.assert_allclose(out, np.log(1e-3 + np.maximum(before, 0.0)), rtol=1e-6)
    with pytest.raises(ValueError, match="eps"):
        log_radiance(rad, eps=0.0)


def test_simulator_never_writes_to_inputs_and_is_deterministic() -> None:
    rng = np.random.default_rng(3)
    images = random_logs(rng, 4, 6, 8)
    copies = [im.copy() for im in images]
    times = [0, 1000, 30_000, 100_000]
    _, a = simulate(images, times, NOISY, seed=11)
    _, b = simulate(images, times, NOISY, seed=11)
    _, c = simulate(images, times, NOISY, seed=12)
    for im, cp in zip(images, copies, strict=True):
        np.testing.assert_array_equal(im, cp)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


def test_usage_errors() -> None:
    sim = EventSimulator(4, 3, rng=np.random.default_rng(0))
    img = np.zeros((3, 4), np.float32)
    with pytest.raises(RuntimeError):
        sim.step(img, 10)
    with pytest.raises(RuntimeError):
        _ = sim.t_us
    sim.reset(img, 100)
    assert sim.t_us == 100
    with pytest.raises(ValueError, match="after"):
        sim.step(img, 100)
    with pytest.raises(ValueError, match="shape"):
        sim.step(np.zeros((4, 3), np.float32), 200)
    with pytest.raises(ValueError, match="NaN"):
        sim.step(np.full((3, 4), np.nan, np.float32), 200)
    with pytest.raises(ValueError, match="before"):
        sim.advance(lambda _t: img, 50)
    assert sim.advance(lambda _t: img, 100).size == 0
    assert sim.t_us == 100


# ----------------------------------------------------------------- stream invariants


@FAST
@given(sequences())
def test_events_sorted_within_step_window_and_on_sensor(seq: Seq) -> None:
    images, times, seed = seq
    h, w = images[0].shape
    _, chunks = simulate(images, times, NOISY, seed)
    for ev, t0, t1 in zip(chunks, times[:-1], times[1:], strict=True):
        assert ev.dtype == EVENT_DTYPE
        assert np.all(np.diff(ev["t"]) >= 0)
        assert ev.size == 0 or (ev["t"][0] >= t0 and ev["t"][-1] < t1)
        assert np.all(np.isin(ev["p"], [-1, 1]))
        EventPacket(ev, w, h, t0, t1)  # validates sortedness, window and coordinates


@FAST
@given(sequences(), st.data())
def test_split_and_concatenate_lose_and_duplicate_nothing(
    seq: Seq, data: st.DataObject,
) -> None:
    images, times, seed = seq
    h, w = images[0].shape
    _, chunks = simulate(images, times, NOISY, seed)
    windows = zip(chunks, times[:-1], times[1:], strict=True)
    packets = [EventPacket(ev, w, h, a, b) for ev, a, b in windows]
    whole = concat_packets(packets)
    assert whole.t0_us == times[0] and whole.t1_us == times[-1]
    bounds = sorted(data.draw(st.lists(st.integers(times[0] - 5, times[-1] + 5), max_size=6)))
    pieces = split_at(whole, bounds)
    assert np.array_equal(np.concatenate([p.events for p in pieces]), whole.events)
    assert sum(len(p) for p in pieces) == len(whole)
    cut = data.draw(st.integers(times[0], times[-1]))
    left, right = slice_by_time(whole, times[0], cut), slice_by_time(whole, cut, times[-1])
    assert np.array_equal(concat_packets([left, right]).events, whole.events)


@FAST
@given(sequences(), st.floats(0.05, 0.5))
def test_polarity_sum_tracks_net_log_change(seq: Seq, c: float) -> None:
    """Noise-free, no refractory, equal thresholds: r = L0 + C·(polarity sum) stays near L."""
    images, times, seed = seq
    cfg = EsimConfig(c_pos=c, c_neg=c, sigma_c=0.0, shot_noise_hz=0.0, leak_hz=0.0, refractory_us=0)
    h, w = images[0].shape
    _, chunks = simulate(images, times, cfg, seed)
    first = polarity_frame(chunks[0], w, h)
    d_first = images[1].astype(np.float64) - images[0]
    assert np.all((first == 0) | (np.sign(first) == np.sign(d_first)))
    total = polarity_frame(np.concatenate(chunks), w, h)
    net = images[-1].astype(np.float64) - images[0]
    assert np.all(np.abs(net - c * total) <= c + 1e-5)


@pytest.mark.parametrize("n", [0, 1, 2, 3, 5, 8])
@pytest.mark.parametrize("sign", [1, -1])
def test_change_of_exactly_n_thresholds_gives_n_events(n: int, sign: int) -> None:
    rng = np.random.default_rng(n)
    c = 0.2
    cfg = EsimConfig(c_pos=c, c_neg=c, sigma_c=0.0, shot_noise_hz=0.0, leak_hz=0.0, refractory_us=0)
    l0 = rng.uniform(-3.0, 0.0, size=(5, 7)).astype(np.float32)
    l1 = (l0.astype(np.float64) + sign * n * c).astype(np.float32)
    _, (ev,) = simulate([l0, l1], [0, 10_000], cfg, seed=0)
    assert ev.size == n * l0.size
    assert np.all(ev["p"] == sign)
    EventPacket(ev, 7, 5, 0, 10_000)
    if n:  # the last crossing sits exactly at the end level, i.e. at the end of the step
        assert int(ev["t"].max()) == 9_999
    np.testing.assert_array_equal(count_frame(ev, 7, 5)[0 if sign > 0 else 1], n)


@FAST
@given(sequences(max_side=6), st.integers(1, 3000))
def test_refractory_period_respected(seq: Seq, refractory: int) -> None:
    images, times, seed = seq
    cfg = EsimConfig(c_pos=0.05, c_neg=0.05, refractory_us=refractory,
                     shot_noise_hz=500.0, leak_hz=500.0)
    w = images[0].shape[1]
    _, chunks = simulate(images, times, cfg, seed)
    assert pixel_sequences_ok(np.concatenate(chunks), w, refractory)


# ----------------------------------------------------------------- against the ESIM loop


def esim_loop(
    images: list[Image], times: list[int], c_pos: float, c_neg: float, refractory_us: int,
) -> npt.NDArray[np.void]:
    """Direct per-pixel transcription of rpg_esim ``EventSimulator::imageCallback``.

    Same time stamping as the simulator: ``ceil(t) - 1`` for a crossing at continuous time t.
    """
    h, w = images[0].shape
    last = images[0].astype(np.float64)
    ref = last.copy()
    tlast: dict[tuple[int, int], int] = {}
    rows: list[tuple[int, int, int, int]] = []
    for img, tp, tn in zip(images[1:], times[:-1], times[1:], strict=True):
        new = img.astype(np.float64)
        dt = tn - tp
        step: list[tuple[int, int, int, int]] = []
        for y in range(h):
            for x in range(w):
                itdt, it = float(new[y, x]), float(last[y, x])
                if abs(it - itdt) <= 1e-6:
                    continue
                pol = 1 if itdt >= it else -1
                c = c_pos if pol > 0 else c_neg
                curr = float(ref[y, x])
                k = 0
                while True:
                    k += 1
                    curr = float(ref[y, x]) + k * pol * c if k == 1 else curr + pol * c
                    if (pol > 0 and it < curr <= itdt) or (pol < 0 and itdt <= curr < it):
                        off = min(max(math.ceil((curr - it) / (itdt - it) * dt) - 1, 0), dt - 1)
                        t = tp + off
                        prev = tlast.get((y, x))
                        if prev is None or t - prev >= refractory_us:
                            step.append((t, x, y, pol))
                            tlast[(y, x)] = t
                        ref[y, x] = curr
                    else:
                        break
        step.sort(key=lambda e: e[0])
        rows.extend(step)
        last = new
    cols: list[Any] = list(zip(*rows, strict=True)) if rows else [[], [], [], []]
    return make_events(*cols)


@pytest.mark.parametrize(("refractory", "dt"), [(0, 40_000), (100, 700), (1000, 5000)])
def test_matches_per_pixel_esim_transcription(refractory: int, dt: int) -> None:
    rng = np.random.default_rng(refractory + dt)
    images = random_logs(rng, 6, 6, 8)
    times = [1_000_000 + i * dt for i in range(6)]
    cfg = EsimConfig(c_pos=0.2, c_neg=0.15, sigma_c=0.0, shot_noise_hz=0.0, leak_hz=0.0,
                     refractory_us=refractory)
    _, chunks = simulate(images, times, cfg, seed=5)
    got = np.concatenate(chunks)
    want = esim_loop(images, times, 0.2, 0.15, refractory)
    assert got.size > 200
    assert np.array_equal(got, want)


# ----------------------------------------------------------------- step() versus advance()


@FAST
@given(sequences(max_side=6), st.integers(1, 16))
def test_advance_equals_steps_at_the_rendered_times(
    seq: Seq, max_substeps: int,
) -> None:
    images, times, seed = seq
    h, w = images[0].shape
    cfg = EsimConfig(shot_noise_hz=50.0, leak_hz=50.0, max_substeps=max_substeps)
    a, b = images[0].astype(np.float64), images[-1].astype(np.float64)
    t0, t1 = times[0], times[-1]

    def render(t: int) -> npt.NDArray[np.float32]:
        s = (t - t0) / (t1 - t0)
        return ((1 - s) * a + s * b + 0.3 * math.sin(7 * s)).astype(np.float32)

    calls: list[int] = []

    def recording(t: int) -> npt.NDArray[np.float32]:
        calls.append(t)
        return render(t)

    sim = EventSimulator(w, h, cfg, rng=np.random.default_rng(seed))
    sim.reset(render(t0), t0)
    got = sim.advance(recording, t1)
    assert sim.t_us == t1
    assert t1 in calls and t0 not in calls
    assert len(calls) <= max_substeps and len(set(calls)) == len(calls)
    EventPacket(got, w, h, t0, t1)

    twin = EventSimulator(w, h, cfg, rng=np.random.default_rng(seed))
    twin.reset(render(t0), t0)
    want = np.concatenate([twin.step(render(t), t) for t in sorted(calls)])
    assert np.array_equal(got, want)


def test_advance_with_small_changes_is_one_step() -> None:
    rng = np.random.default_rng(1)
    l0 = random_logs(rng, 1, 5, 9)[0]
    l1 = (l0 + 0.05).astype(np.float32)  # below 0.5 * min(c)
    s1 = EventSimulator(9, 5, NOISY, rng=np.random.default_rng(2))
    s2 = EventSimulator(9, 5, NOISY, rng=np.random.default_rng(2))
    s1.reset(l0, 0)
    s2.reset(l0, 0)
    calls: list[int] = []

    def once(t: int) -> Image:
        calls.append(t)
        return l1

    assert np.array_equal(s1.advance(once, 33_333), s2.step(l1, 33_333))
    assert calls == [33_333]


# ----------------------------------------------------------------- noise statistics


def run_static(
    cfg: EsimConfig, radiance: float, seed: int, steps: int = 200, dt: int = 10_000,
) -> npt.NDArray[np.void]:
    img = log_radiance(np.full((30, 40), radiance), cfg.log_eps)
    sim = EventSimulator(40, 30, cfg, rng=np.random.default_rng(seed))
    sim.reset(img, 0)
    return np.concatenate([sim.step(img, (i + 1) * dt) for i in range(steps)])


def test_static_scene_without_noise_is_silent() -> None:
    assert run_static(NOISE_FREE, 0.5, seed=0).size == 0


def test_static_scene_shot_noise_rate_and_dark_dependence() -> None:
    cfg = EsimConfig(sigma_c=0.0, shot_noise_hz=20.0, leak_hz=0.0)
    mid = run_static(cfg, 0.5, seed=1)
    expected = 1200 * 20.0 * (1 - 0.75 * 0.5) * 2.0  # pixels * rate * dark factor * seconds
    assert abs(mid.size / expected - 1) < 0.05
    assert abs(np.mean(mid["p"] > 0) - 0.5) < 0.03
    dark = run_static(cfg, 0.0, seed=2).size
    bright = run_static(cfg, 1.0, seed=3).size
    assert 3.4 < dark / bright < 4.6  # v2e: 4x more shot noise in the dark than at full scale
    assert pixel_sequences_ok(mid, 40, cfg.refractory_us)


def test_static_scene_leak_rate() -> None:
    cfg = EsimConfig(shot_noise_hz=0.0, leak_hz=5.0)
    ev = run_static(cfg, 0.3, seed=4)
    mean_factor = math.exp((0.1 * math.log(10)) ** 2 / 2)  # E[10**(0.1 N(0,1))]
    expected = 1200 * 5.0 * mean_factor * 2.0
    assert abs(ev.size / expected - 1) < 0.08
    assert np.all(ev["p"] == 1)
    # noise times are spread uniformly inside the steps, not stacked at step boundaries
    quarters = np.bincount(ev["t"] % 10_000 // 2_500, minlength=4) / ev.size
    assert np.all(np.abs(quarters - 0.25) < 0.03)
    # stationary from the start (random initial leak phase), not a synchronous burst later
    early = np.sum(ev["t"] < 100_000) / (expected * 100_000 / 2_000_000)
    assert 0.8 < early < 1.2


# ----------------------------------------------------------------- a moving square


SQ_W, SQ_H, SQ_SIDE, SQ_Y0, SQ_X0 = 64, 48, 12, 18, 10.0
SQ_SPEED = 300.0  # px/s: 3 px per 10 ms frame


def square_scene() -> Callable[[int], Image]:
    yy, xx = np.mgrid[0:SQ_H, 0:SQ_W].astype(np.float64)
    background = 0.15 + 0.08 * np.sin(xx / 2.3) * np.cos(yy / 3.1) + 0.02 * np.sin(xx + yy)
    cols = np.arange(SQ_W, dtype=np.float64)
    rows = (np.arange(SQ_H) >= SQ_Y0) & (np.arange(SQ_H) < SQ_Y0 + SQ_SIDE)

    def render(t_us: int) -> Image:
        left = SQ_X0 + SQ_SPEED * t_us * 1e-6
        cover_x = np.clip(np.minimum(cols + 1, left + SQ_SIDE) - np.maximum(cols, left), 0.0, 1.0)
        cover = rows[:, None] * cover_x[None, :]
        return log_radiance(background * (1 - cover) + 1.0 * cover)

    return render


def square_events(substeps: int) -> npt.NDArray[np.void]:
    render = square_scene()
    cfg = EsimConfig(shot_noise_hz=0.0, leak_hz=0.0, max_substeps=substeps)
    sim = EventSimulator(SQ_W, SQ_H, cfg, rng=np.random.default_rng(7))
    sim.reset(render(0), 0)
    return np.concatenate([sim.advance(render, (i + 1) * 10_000) for i in range(8)])


def test_moving_square_events_concentrate_on_its_edges() -> None:
    ev = square_events(substeps=16)
    assert ev.size > 500
    t = ev["t"] * 1e-6
    left = SQ_X0 + SQ_SPEED * t
    cx = ev["x"] + 0.5
    to_edge = np.minimum(np.abs(cx - left), np.abs(cx - (left + SQ_SIDE)))
    in_rows = (ev["y"] >= SQ_Y0 - 2) & (ev["y"] < SQ_Y0 + SQ_SIDE + 2)
    assert np.mean(in_rows & (to_edge <= 2.0)) >= 0.9
    lead = ev["p"] > 0  # a bright square brightens pixels at its leading (right) edge
    assert np.mean(cx[lead] > left[lead] + SQ_SIDE / 2) > 0.95
    assert np.mean(cx[~lead] < left[~lead] + SQ_SIDE / 2) > 0.95


def test_substeps_give_more_accurate_timestamps() -> None:
    def timing_error(ev: npt.NDArray[np.void]) -> tuple[float, float]:
        on = ev[ev["p"] > 0]
        t_cross = (on["x"] + 0.5 - SQ_X0 - SQ_SIDE) / SQ_SPEED * 1e6  # leading edge at pixel centre
        err = on["t"] - t_cross
        return float(np.median(np.abs(err))), float(np.corrcoef(on["t"], t_cross)[0, 1])

    fine_err, fine_corr = timing_error(square_events(substeps=16))
    coarse_err, coarse_corr = timing_error(square_events(substeps=1))
    assert fine_err < 0.5 * coarse_err
    assert fine_err < 1e6 / SQ_SPEED  # within one pixel's transit time
    assert fine_corr > 0.99 and fine_corr >= coarse_corr


# ----------------------------------------------------------------- event frames


@FAST
@given(st.integers(1, 9), st.integers(1, 9), st.integers(0, 200), st.integers(0, 2**32 - 1))
def test_count_and_polarity_frames(w: int, h: int, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    ev = make_events(np.sort(rng.integers(0, 1000, n)), rng.integers(0, w, n),
                     rng.integers(0, h, n), rng.integers(0, 2, n))
    before = ev.copy()
    counts = count_frame(ev, w, h)
    assert counts.shape == (2, h, w) and counts.dtype == np.int32
    assert int(counts[0].sum()) == int(np.sum(ev["p"] > 0))
    assert int(counts.sum()) == n
    pol = polarity_frame(ev, w, h)
    assert pol.dtype == np.int32 and int(pol.sum()) == int(ev["p"].astype(np.int64).sum())
    if n:
        assert counts[0 if ev["p"][0] > 0 else 1, ev["y"][0], ev["x"][0]] >= 1
    assert np.array_equal(ev, before)


def test_frames_reject_bad_input() -> None:
    ev = make_events([0], [5], [0], [1])
    with pytest.raises(ValueError, match="outside"):
        count_frame(ev, 5, 1)
    with pytest.raises(ValueError, match="EVENT_DTYPE"):
        count_frame(np.zeros(3), 5, 1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="positive"):
        polarity_frame(ev, 0, 1)
