"""rig.diagnostics.detect on synthetic signals of known content, one window at a time: f_M and
f_M ± k·f_r found and measured, the carrier told from its sidebands, harmonics and other
speed-locked lines never taken for f_M, the false-alarm rate on noise."""

import numpy as np
import pytest

from rig.diagnostics import dsp
from rig.diagnostics.detect import DetectParams, analyse_window, carrier, line_ratios
from rig.diagnostics.frame import threshold, threshold_mean

FS = 8192.0
N = 8192                                    # 1 s windows, 1 Hz bins


def synth(rng, f_r, *, f_m=None, a_m=0.0, sb=(), harmonics=(1.0,), noise=0.01, n=N, fs=FS,
          locked=()):
    """x = Σ a_n cos(nθ + φ_n) + a_m cos(2πf_m t) + Σ a_k cos(2πf_m t + kθ) + locked orders
    + white noise. f_r: Hz, a number or one per sample; sb: ((k, a_k), ...)."""
    t = np.arange(n) / fs
    fr = np.broadcast_to(np.asarray(f_r, float), (n,))
    th = dsp.angle_from_rpm(60.0 * fr, fs)
    x = noise * rng.standard_normal(n)
    for i, a in enumerate(harmonics, start=1):
        x += a * np.cos(i * th + rng.uniform(0, 2 * np.pi))
    if f_m is not None:
        ph = 2 * np.pi * f_m * t + rng.uniform(0, 2 * np.pi)
        x += a_m * np.cos(ph)
        for k, a in sb:
            x += a * np.cos(ph + k * th)
    for o, a in locked:
        x += a * np.cos(o * th + rng.uniform(0, 2 * np.pi))
    return x, fr, th


def _off_orders(rng, f_r, lo, hi, clear_hz=6.0):
    while True:
        f = rng.uniform(lo, hi)
        if abs(f / f_r - round(f / f_r)) * f_r > clear_hz:
            return f


@pytest.mark.parametrize("seed", range(20))
def test_am_line_at_random_f_m_is_detected_and_measured(seed):
    rng = np.random.default_rng(seed)
    f_r = rng.uniform(40.0, 120.0)
    f_m = _off_orders(rng, f_r, 3 * f_r + 10, 3000.0)
    a_m = rng.uniform(0.05, 3.0)
    lo, hi = rng.uniform(0.2, 1.0, 2) * a_m
    x, _, _ = synth(rng, f_r, f_m=f_m, a_m=a_m, sb=((-1, lo), (1, hi)),
                    harmonics=(1.0, *rng.uniform(0.01, 0.3, 4)), noise=rng.uniform(0.005, 0.03))
    r = analyse_window(x, FS, f_r)
    assert r["detected"]
    assert r["f_m_hz"] == pytest.approx(f_m, abs=0.05)
    assert r["amp_f_m"] == pytest.approx(a_m, rel=0.03)
    assert r["amp_1x"] == pytest.approx(1.0, rel=0.01)
    assert r["ratio_f_m"] == pytest.approx(a_m, rel=0.04)
    sb = {s["k"]: s for s in r["sidebands"]}
    assert sb[-1]["ratio_to_1x"] == pytest.approx(lo, rel=0.05)
    assert sb[1]["ratio_to_1x"] == pytest.approx(hi, rel=0.05)
    assert sb[1]["freq_hz"] == pytest.approx(f_m + f_r, abs=0.05)
    assert sb[-1]["snr_db"] > r["threshold_sideband_db"]
    for k in (-3, -2, 2, 3):                        # not in the signal: near the floor
        assert sb[k]["snr_db"] < r["threshold_sideband_db"]


def test_only_one_sideband_is_enough_and_none_is_not():
    rng = np.random.default_rng(1)
    x, _, _ = synth(rng, 90.0, f_m=338.0, a_m=0.5, sb=((1, 0.2),))
    assert analyse_window(x, FS, 90.0)["detected"]
    x, _, _ = synth(rng, 90.0, f_m=338.0, a_m=0.5)
    r = analyse_window(x, FS, 90.0)
    assert r["f_m_hz"] == pytest.approx(338.0, abs=0.05) and not r["detected"]


@pytest.mark.parametrize("seed", range(30))
def test_harmonics_only_never_trigger(seed):
    rng = np.random.default_rng(100 + seed)
    f_r = rng.uniform(15.0, 150.0)
    amps = 10.0 ** rng.uniform(-4, 0, 25) * (rng.uniform(size=25) < 0.7)
    amps[0] = 10.0 ** rng.uniform(0, 2)                      # a strong 1X: up to 130 dB over noise
    x, _, _ = synth(rng, f_r, harmonics=amps, noise=10.0 ** rng.uniform(-4, -2))
    r = analyse_window(x, FS, f_r)
    assert r["f_m_hz"] is None and not r["detected"], r["f_m_hz"]


@pytest.mark.parametrize("seed", range(10))
def test_harmonics_only_in_a_ramp_never_trigger(seed):
    rng = np.random.default_rng(200 + seed)
    f0 = rng.uniform(30.0, 120.0)
    f_r = np.linspace(f0, f0 * rng.uniform(1.01, 1.15), N)
    x, _, _ = synth(rng, f_r, harmonics=10.0 ** rng.uniform(-3, 0, 12), noise=1e-3)
    r = analyse_window(x, FS, f_r)
    assert r["f_m_hz"] is None and not r["detected"]


def test_ramp_fixed_line_found_and_sidebands_tracked():
    rng = np.random.default_rng(3)
    f_r = np.linspace(88.0, 93.0, N)                 # 4X sweeps 352..372 Hz, 3X 264..279 Hz
    x, _, _ = synth(rng, f_r, f_m=320.0, a_m=0.5, sb=((-1, 0.26), (1, 0.3), (2, 0.1)))
    r = analyse_window(x, FS, f_r)
    assert r["detected"] and r["f_m_hz"] == pytest.approx(320.0, abs=0.1)
    sb = {s["k"]: s for s in r["sidebands"]}
    assert sb[-1]["amplitude"] == pytest.approx(0.26, rel=0.05)   # swept 5 bins: tracked
    assert sb[1]["amplitude"] == pytest.approx(0.3, rel=0.05)
    assert sb[2]["amplitude"] == pytest.approx(0.1, rel=0.05)     # swept 10 bins
    assert r["amp_1x"] == pytest.approx(1.0, rel=0.01)


def test_on_an_order_the_sidebands_sit_on_orders_too_not_detected():
    """4X sweeps 334..342 Hz across f_M = 338 with 3X and 5X present: f_M ∓ f_r run along
    3X and 5X in this window, so the window cannot say f_M ± f_r (the run-level decision
    calls such a window ambiguous: tests/test_lines.py)."""
    rng = np.random.default_rng(4)
    f_r = np.linspace(83.5, 85.5, N)
    x, _, _ = synth(rng, f_r, f_m=338.0, a_m=0.5, sb=((-1, 0.25), (1, 0.3)), harmonics=(1.0, 0.3, 0.2, 0.2, 0.1))
    r = analyse_window(x, FS, f_r)
    assert not r["detected"]
    assert r["f_m_hz"] is not None and all(s["on_locked_line"] for s in r["sidebands"] if abs(s["k"]) == 1)


@pytest.mark.parametrize("seed", range(20))
def test_carrier_not_a_sideband_under_strong_modulation(seed):
    """Sidebands from half the carrier to one and a half times it, f_M ± 2·f_r visible as
    well in half the cases: the reported f_M is the carrier, the line whose ± f_r partners
    both exist (the largest line is a sideband in about half of these)."""
    rng = np.random.default_rng(700 + seed)
    f_r = rng.uniform(25.0, 113.0)
    f_m = _off_orders(rng, f_r, max(230.0, 3 * f_r + 10), 650.0)
    lo, hi = rng.uniform(0.5, 1.5, 2)
    sb = [(-1, lo), (1, hi)] + ([(-2, 0.3), (2, 0.25)] if seed % 2 else [])
    x, _, _ = synth(rng, f_r, f_m=f_m, a_m=0.2, sb=[(k, 0.2 * a) for k, a in sb], noise=0.003)
    r = analyse_window(x, FS, f_r)
    assert r["detected"] and r["f_m_hz"] == pytest.approx(f_m, abs=0.1), (r["f_m_hz"], f_m, f_r)


def test_carrier_rule():
    assert carrier({-1: 0.5, 0: 1.0, 1: 0.6}, {-1: 1, 0: 2, 1: 1}) == 0
    assert carrier({-1: 1.5, 0: 1.0, 1: 1.4}, {-1: 1, 0: 2, 1: 1}) == 0          # sidebands larger
    assert carrier({-2: 0.3, -1: 0.9, 0: 1.0, 1: 0.8, 2: 0.3}, {-2: 1, -1: 2, 0: 2, 1: 2, 2: 1}) == 0
    assert carrier({0: 1.0, 1: 0.4}, {0: 1, 1: 1}) == 0                           # one partner: the larger
    assert carrier({0: 0.3, 1: 1.0}, {0: 1, 1: 0}) == 0                           # ... of those with one


def test_speed_locked_family_in_a_ramp_is_not_f_m():
    """A roller-pass-like order 3.7 with its ±1 combinations: in a ramp the order spectrum
    is sharper than the frequency spectrum, so it follows speed."""
    rng = np.random.default_rng(6)
    f_r = np.linspace(90.0, 96.0, N)
    x, _, _ = synth(rng, f_r, locked=((3.7, 1.0), (2.7, 0.3), (4.7, 0.3)))
    r = analyse_window(x, FS, f_r)
    assert r["f_m_hz"] is None and not r["detected"]


def test_speed_locked_family_steady_needs_the_bearing_orders():
    rng = np.random.default_rng(7)
    x, _, _ = synth(rng, 90.0, locked=((3.7, 1.0), (2.7, 0.3), (4.7, 0.3)))
    assert analyse_window(x, FS, 90.0)["detected"]          # steady: a fixed line for all we know
    r = analyse_window(x, FS, 90.0, params=DetectParams(locked_orders=(3.7,)))
    assert r["f_m_hz"] is None and not r["detected"]
    # with the bearing orders known f_M is still found between them
    x2 = x + synth(rng, 90.0, f_m=301.0, a_m=0.5, sb=((1, 0.3),), harmonics=())[0]
    r = analyse_window(x2, FS, 90.0, params=DetectParams(locked_orders=(3.7,)))
    assert r["detected"] and r["f_m_hz"] == pytest.approx(301.0, abs=0.05)


def test_search_band_is_a_parameter_and_the_default_is_wide():
    rng = np.random.default_rng(8)
    x, _, _ = synth(rng, 50.0, f_m=2525.0, a_m=0.3, sb=((-1, 0.2),))
    assert analyse_window(x, FS, 50.0)["f_m_hz"] == pytest.approx(2525.0, abs=0.05)
    r = analyse_window(x, FS, 50.0, params=DetectParams(band_hz=(100.0, 2000.0)))
    assert r["f_m_hz"] is None


def test_1x_2x_vectors_phase_from_the_keyphasor_angle():
    t = np.arange(N) / FS
    f_r = np.linspace(60.0, 66.0, N)
    th = dsp.angle_from_rpm(60 * f_r, FS) + 1.0
    x = 2.0 * np.cos(th - np.radians(75.0)) + 0.5 * np.cos(2 * th - np.radians(200.0)) + 0 * t
    r = analyse_window(x, FS, f_r, angle_rad=th)
    assert r["amp_1x"] == pytest.approx(2.0, rel=1e-3) and r["phase_1x_deg"] == pytest.approx(75.0, abs=0.2)
    assert r["amp_2x"] == pytest.approx(0.5, rel=1e-3) and r["phase_2x_deg"] == pytest.approx(200.0, abs=0.2)
    assert r["rpm"] == pytest.approx(60 * 63.0, rel=1e-3)


def test_line_ratios_at_a_known_f_m():
    rng = np.random.default_rng(9)
    x, _, _ = synth(rng, 93.3, f_m=338.5, a_m=1.012, sb=((-1, 0.522), (1, 0.597)))
    r = line_ratios(x, FS, 93.3, 338.0)
    sb = {s["k"]: s for s in r["sidebands"]}
    assert r["ratio_f_m"] == pytest.approx(1.012, rel=0.02)
    assert sb[-1]["ratio_to_1x"] == pytest.approx(0.522, rel=0.03)
    assert sb[1]["ratio_to_1x"] == pytest.approx(0.597, rel=0.03)


def test_false_alarm_rate_on_white_noise_within_twice_the_documented():
    """Documented: P(line | noise) ≤ pfa; P(detected | noise) ≤ pfa·(1 − (1 − pfa_sb)²)."""
    rng = np.random.default_rng(10)
    p = DetectParams(pfa=0.05, pfa_sideband=0.2)
    runs = 400
    lines = det = 0
    for _ in range(runs):
        r = analyse_window(rng.standard_normal(4096), 4096.0, rng.uniform(20, 100), params=p)
        lines += r["f_m_hz"] is not None
        det += r["detected"]
    assert lines / runs <= 2 * p.pfa
    assert det / runs <= 2 * p.pfa * (1 - (1 - p.pfa_sideband) ** 2)


def test_false_alarm_rate_on_coloured_noise():
    """The floor is local: noise whose spectrum changes over more than a floor block (here a
    low-pass and a broad Q = 1 hump) still obeys the rate. (Narrowband noise, a lightly
    damped mode excited by broadband forces, stands out like a line: that is reported.)"""
    from scipy import signal

    rng = np.random.default_rng(11)
    b, a = signal.iirpeak(300.0, 1.0, fs=4096.0)
    sos = signal.butter(2, 800.0, fs=4096.0, output="sos")
    p = DetectParams(pfa=0.05, pfa_sideband=0.2)
    lines = sum(analyse_window(signal.sosfilt(sos, signal.lfilter(b, a, rng.standard_normal(4096)))
                               + 0.1 * rng.standard_normal(4096), 4096.0, 37.0, params=p)["f_m_hz"] is not None
                for _ in range(300))
    assert lines / 300 <= 2 * p.pfa


def test_threshold_includes_the_floor_scatter():
    t_exact = threshold(1000, 1e-3, 150_000)          # a floor known exactly: T = ln(m/pfa)
    assert t_exact == pytest.approx(np.log(1000 / 1e-3), rel=1e-3)
    assert threshold(1000, 1e-3, 64) > threshold(1000, 1e-3, 256) > t_exact


def test_threshold_of_an_average_falls_with_the_windows_and_holds_its_rate():
    """The mean of k windows' noise SNRs (Gamma(k)/k for an exact floor): the threshold
    falls with k, stays above the exact-floor value, and on noise holds the rate."""
    from scipy import stats

    t = [threshold_mean(k, 1e4, 1e-3, 128) for k in (1, 2, 4, 8, 16)]
    assert all(a > b for a, b in zip(t, t[1:]))
    assert t[0] == pytest.approx(threshold(10_000, 1e-3, 128))
    for k, tk in zip((2, 4, 8, 16), t[1:]):
        exact = stats.gamma.isf(1e-7, k) / k
        assert exact < tk < 1.25 * exact
    rng = np.random.default_rng(12)
    p = DetectParams()
    hits = 0
    for _ in range(40):                      # 40 × 4 windows of white noise, 1 s at 4096 Hz
        snr = np.mean([_snr(rng.standard_normal(4096)) for _ in range(4)], axis=0)
        hits += int(np.sum(snr[3:-3] > threshold_mean(4, len(snr), 0.05, p.floor_bins)))
    assert hits <= 2 * 0.05 * 40


def _snr(x):
    from rig.diagnostics import detect

    return detect.prepare(x, 4096.0, 30.0).snr


@pytest.mark.parametrize("kw, name", [
    ({"band_hz": (500.0, 100.0)}, "band_hz"), ({"pfa": 0.0}, "pfa"),
    ({"pfa_sideband": 1.5}, "pfa_sideband"), ({"k_max": 0}, "k_max"),
    ({"locked_orders": (-1.0,)}, "locked_orders"), ({"floor_bins": 4}, "floor_bins"),
])
def test_params_value_errors_name_the_field(kw, name):
    with pytest.raises(ValueError, match=name):
        DetectParams(**kw)


def test_bad_speed_is_a_value_error():
    with pytest.raises(ValueError, match="f_r"):
        analyse_window(np.ones(1000), 1000.0, 0.0)
    with pytest.raises(ValueError, match="f_r"):
        analyse_window(np.ones(1000), 1000.0, np.ones(10))
