"""rig.diagnostics.dsp on analytic inputs: a 2 V sine reads 2 V, orders, tach, vectors, full spectrum."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.diagnostics import dsp

FS = 2560.0


def _t(seconds: float, fs: float = FS) -> np.ndarray:
    return np.arange(int(seconds * fs)) / fs


@pytest.mark.parametrize("f0", [100.0, 100.25, 100.5, 123.37])
def test_2v_sine_reads_2v_on_and_between_bins(f0):
    x = 2.0 * np.sin(2 * np.pi * f0 * _t(1.0) + 0.3)
    sp = dsp.amplitude_spectrum(x, FS)
    pk = dsp.spectral_peak(sp, f0 - 5, f0 + 5)
    assert pk.amplitude == pytest.approx(2.0, rel=1e-4)
    assert pk.freq_hz == pytest.approx(f0, abs=1e-4)
    flat = dsp.amplitude_spectrum(x, FS, window="flattop")
    assert flat.amplitude.max() == pytest.approx(2.0, rel=2e-3)     # flat-top: < 0.02 dB
    assert sp.amplitude.max() <= 2.0 + 1e-9                          # Hann scallops, never overshoots


def test_resolution_is_stated():
    sp = dsp.amplitude_spectrum(np.ones(1000) + _t(1000 / FS), FS)
    assert sp.df_hz == pytest.approx(FS / 1000)
    assert sp.enbw_hz == pytest.approx(1.5 * FS / 1000)
    assert sp.f[1] == pytest.approx(sp.df_hz)
    assert dsp.amplitude_spectrum(np.ones(1000), FS, nfft=4000).df_hz == pytest.approx(FS / 4000)


@settings(max_examples=40, deadline=None)
@given(f0=st.floats(20.0, 1000.0), a=st.floats(1e-3, 1e3), ph=st.floats(0, 6.28),
       n=st.integers(512, 8192), pad=st.sampled_from([1, 2, 4]))
def test_sub_bin_peak_estimate(f0, a, ph, n, pad):
    x = a * np.cos(2 * np.pi * f0 * np.arange(n) / FS + ph)
    sp = dsp.amplitude_spectrum(x, FS, nfft=pad * n)
    pk = dsp.spectral_peak(sp, f0 - 8 * FS / n, f0 + 8 * FS / n)
    assert pk.freq_hz == pytest.approx(f0, abs=0.01 * FS / n)
    assert pk.amplitude == pytest.approx(a, rel=3e-3)


def test_waterfall_and_rpm_map_follow_a_chirp():
    t = _t(8.0)
    rpm = np.linspace(1200.0, 6000.0, len(t))
    x = 2.0 * np.cos(dsp.angle_from_rpm(rpm, FS))               # 1X only
    tt, f, a = dsp.waterfall(x, FS, window="flattop", nperseg=1024)
    assert a.shape == (len(tt), len(f))
    ridge = f[np.argmax(a, axis=1)]
    assert np.allclose(ridge, np.interp(tt, t, rpm) / 60.0, atol=2 * FS / 1024)
    assert np.all(np.abs(a.max(axis=1) - 2.0) < 0.05)
    r, f2, a2 = dsp.rpm_frequency_map(x, FS, rpm, nperseg=1024, rpm_step=200.0)
    assert np.all(np.diff(r) > 0)
    assert np.allclose(f2[np.argmax(a2, axis=1)], r / 60.0, atol=200 / 60 + 2 * FS / 1024)


def _tach(t, angle, width=0.05):
    """A once-per-rev pulse train: 5 V while the shaft is within `width` rev past the mark."""
    return 5.0 * (np.mod(angle / (2 * np.pi), 1.0) < width)


def test_tach_to_rpm_ramp_with_a_missed_and_a_doubled_pulse():
    t = _t(4.0, 25600.0)
    rpm = np.linspace(1500.0, 3000.0, len(t))
    angle = dsp.angle_from_rpm(rpm, 25600.0) + 0.1
    pulses = dsp.tach_pulses(_tach(t, angle), 25600.0)
    marks = 2 * np.pi * np.arange(1, int(angle[-1] / (2 * np.pi)) + 1)
    truth = np.interp(marks, angle, t)                 # the shaft passes the mark
    assert len(pulses) == len(truth) > 100
    assert np.allclose(pulses, truth, atol=2e-5)
    damaged = np.sort(np.concatenate([np.delete(pulses, 40), [0.5 * (pulses[70] + pulses[71]) + 1e-3]]))
    cleaned = dsp.clean_pulses(damaged)
    assert len(cleaned) == len(pulses)
    assert np.allclose(cleaned[:39], pulses[:39]) and np.allclose(cleaned[41:], pulses[41:], atol=1e-9)
    est = dsp.tach_to_rpm(damaged, t[::256])
    inside = (t[::256] > pulses[1]) & (t[::256] < pulses[-2])
    assert np.allclose(est[inside], rpm[::256][inside], rtol=5e-3)
    ang = dsp.shaft_angle(damaged, t)
    ok = (t > pulses[1]) & (t < pulses[-2])
    assert np.allclose(ang[ok], angle[ok] - marks[0], atol=0.02)     # 0 at the first pulse


def test_angle_from_rpm_constant_speed():
    a = dsp.angle_from_rpm(np.full(100, 600.0), 100.0)
    assert np.allclose(a, 2 * np.pi * 10.0 * np.arange(100) / 100.0)


def test_order_spectrum_is_sharp_for_orders_during_a_ramp():
    t = _t(10.0)
    rpm = np.linspace(1800.0, 3600.0, len(t))
    ang = dsp.angle_from_rpm(rpm, FS)
    x = 1.5 * np.cos(3 * ang + 0.4) + 1.0 * np.cos(2 * np.pi * 337.0 * t)
    orders, amp = dsp.order_spectrum(x, FS, ang, samples_per_rev=64)
    k = np.argmin(np.abs(orders - 3.0))
    assert amp[k] == pytest.approx(1.5, rel=0.02)
    # the fixed 337 Hz line smears over orders 5.6..11.2: nowhere near its amplitude
    band = (orders > 5) & (orders < 12)
    assert amp[band].max() < 0.3
    rpm_b, o, a = dsp.rpm_order_map(x, FS, ang, revs_per_seg=32)
    assert np.allclose(a[:, np.argmin(np.abs(o - 3.0))], 1.5, rtol=0.05)
    assert np.all(np.diff(rpm_b) > 0) and 1700 < rpm_b[0] < rpm_b[-1] < 3700


def test_order_vectors_bode_and_polar_data():
    t = _t(6.0)
    rpm = np.linspace(1200.0, 4800.0, len(t))
    ang = dsp.angle_from_rpm(rpm, FS)
    amp_true = 1.0 + rpm / 4800.0
    x = amp_true * np.cos(ang - np.radians(60.0)) + 0.3 * np.cos(2 * ang) + 0.05
    tv, r, a, ph = dsp.order_vectors(x, FS, ang, order=1, revs=8)
    assert np.allclose(r, np.interp(tv, t, rpm), rtol=2e-3)
    assert np.allclose(a, np.interp(tv, t, amp_true), rtol=0.01)
    assert np.allclose(ph, 60.0, atol=0.5)
    _, _, a2, ph2 = dsp.order_vectors(x, FS, ang, order=2, revs=8)
    assert np.allclose(a2, 0.3, rtol=0.01) and np.allclose((ph2 + 180) % 360 - 180, 0.0, atol=0.5)


def test_order_filter_gives_the_1x_orbit():
    t = _t(4.0)
    ang = dsp.angle_from_rpm(np.linspace(3000, 3600, len(t)), FS)
    rng = np.random.default_rng(0)
    v1, h1 = np.cos(ang), 0.5 * np.sin(ang)                      # forward elliptic 1X orbit
    v = v1 + 0.4 * np.cos(2 * np.pi * 337 * t) + 0.1 * rng.standard_normal(len(t))
    h = h1 + 0.4 * np.sin(2 * np.pi * 337 * t) + 0.1 * rng.standard_normal(len(t))
    fv, cv = dsp.order_filter(v, FS, ang)
    fh = dsp.filtered_orbit(v, h, FS, ang)[1]
    mid = slice(len(t) // 4, 3 * len(t) // 4)
    assert np.sqrt(np.mean((fv[mid] - v1[mid]) ** 2)) < 0.02      # noise 0.1 rms, 337 Hz gone
    assert np.sqrt(np.mean((fh[mid] - h1[mid]) ** 2)) < 0.02
    assert np.mean(np.abs(cv[mid])) == pytest.approx(1.0, abs=0.01)


def test_full_spectrum_forward_reverse():
    t = _t(1.0)
    w = 2 * np.pi * 50.0
    f, fwd, rev = dsp.full_spectrum(np.cos(w * t), np.sin(w * t), FS)        # forward circle
    k = np.argmin(np.abs(f - 50))
    assert fwd[k] == pytest.approx(1.0, rel=1e-6) and rev[k] < 1e-6
    f, fwd, rev = dsp.full_spectrum(np.cos(w * t), -np.sin(w * t), FS)       # backward whirl
    assert rev[k] == pytest.approx(1.0, rel=1e-6) and fwd[k] < 1e-6
    f, fwd, rev = dsp.full_spectrum(2 * np.cos(w * t), 0 * t, FS)            # straight line
    assert fwd[k] == pytest.approx(1.0, rel=1e-6) and rev[k] == pytest.approx(1.0, rel=1e-6)
    a, b = 3.0, 1.0                                                        # ellipse: (a±b)/2
    f, fwd, rev = dsp.full_spectrum(a * np.cos(w * t), b * np.sin(w * t), FS)
    assert fwd[k] == pytest.approx(2.0) and rev[k] == pytest.approx(1.0)


@pytest.mark.parametrize("call, name", [
    (lambda: dsp.amplitude_spectrum(np.ones(100), 0.0), "fs"),
    (lambda: dsp.amplitude_spectrum(np.ones(100), 1.0, nfft=10), "nfft"),
    (lambda: dsp.amplitude_spectrum(np.ones(100), 1.0, window="nope"), "window"),
    (lambda: dsp.amplitude_spectrum(np.ones((3, 100)), 1.0), "x"),
    (lambda: dsp.waterfall(np.ones(100), 1.0, nperseg=1000), "nperseg"),
    (lambda: dsp.order_vector(np.ones(100), np.ones(99)), "angle_rad"),
    (lambda: dsp.full_spectrum(np.ones(100), np.ones(99), 1.0), "x_lead"),
    (lambda: dsp.clean_pulses([0.0, 2.0, 1.0]), "pulse_times_s"),
])
def test_value_errors_name_the_parameter(call, name):
    with pytest.raises(ValueError, match=name):
        call()
