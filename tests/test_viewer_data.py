"""The viewer's numerics on analytic signals: a 2 V sine reads 2 V, a 1X vector of known
amplitude and phase comes back from the keyphasor, also while the speed ramps; envelopes
keep every extreme across blocks; orbits, integration, peaks, the map, reports."""

import json

import numpy as np
import pytest

from rig.diagnostics import dsp
from rig.viewer import data as vd
from rig.viewer import model as vm
from rig.viewer.axes import Axes2D, nice_limit, nice_ticks

FS = 25600.0


def test_envelope_keeps_min_and_max_across_blocks_and_restarts_at_a_gap():
    x = np.sin(2 * np.pi * 37.0 * np.arange(25600) / FS)
    env = vd.Envelope(256)
    out = [env.push(x[i:i + 1000], i / FS, FS) for i in range(0, 25600, 1000)]   # blocks not multiples of 256
    t = np.concatenate([o[0] for o in out])
    lo = np.concatenate([o[1] for o in out])
    hi = np.concatenate([o[2] for o in out])
    assert len(t) == 100 and np.allclose(np.diff(t), 256 / FS)
    ref = x.reshape(100, 256)
    assert np.array_equal(lo, ref.min(axis=1)) and np.array_equal(hi, ref.max(axis=1))
    # a lost block: the partial bucket is dropped, the next bucket starts at the new block
    env = vd.Envelope(256)
    env.push(x[:300], 0.0, FS)
    t, lo, hi = env.push(x[1300:1812], 1300 / FS, FS)
    assert np.isclose(t[0], 1300 / FS) and len(t) == 2


@pytest.mark.parametrize("window,tol", [("hann", 1e-9), ("flattop", 1e-9)])
def test_a_2_volt_sine_on_a_bin_reads_2_volts(window, tol):
    n = 16384
    f0 = 100 * FS / n                                   # exactly on bin 100
    x = 0.5 + 2.0 * np.sin(2 * np.pi * f0 * np.arange(n) / FS + 0.3)
    spec = dsp.amplitude_spectrum(x, FS, window=window)
    f, a = spec.f, spec.amplitude
    k = int(np.argmax(a))
    assert f[k] == pytest.approx(f0) and a[k] == pytest.approx(2.0, abs=tol)
    assert a[0] < 1e-9                                  # the mean is removed


def test_off_bin_the_flattop_window_still_reads_2_volts():
    n = 16384
    f0 = 100.5 * FS / n                                 # worst case: half a bin off
    x = 2.0 * np.cos(2 * np.pi * f0 * np.arange(n) / FS)
    a_hann = dsp.amplitude_spectrum(x, FS).amplitude
    a_flat = dsp.amplitude_spectrum(x, FS, window="flattop").amplitude
    assert a_flat.max() == pytest.approx(2.0, rel=2e-3)
    assert 0.84 * 2 < a_hann.max() < 0.86 * 2           # Hann scalloping, −1.42 dB


def test_1x_vector_amplitude_and_phase_lag_from_the_keyphasor():
    f_r, A, lag = 93.0, 12.5, 57.0                      # Hz, µm, degrees from pulse to positive peak
    t = np.arange(16384) / FS
    pulses = np.arange(0, 0.7, 1 / f_r) + 0.004
    theta = 2 * np.pi * f_r * (t - 0.004)
    x = A * np.cos(theta - np.radians(lag)) + 3.0 * np.cos(2 * theta + 1.0) + 7.0
    X = vd.order_vector(x, FS, 0.0, pulses)
    amp, ph = vd.amplitude_phase(X)
    assert amp == pytest.approx(A, rel=1e-3) and ph == pytest.approx(lag, abs=0.1)
    X2 = vd.order_vector(x, FS, 0.0, pulses, order=2)
    assert abs(X2) == pytest.approx(3.0, rel=1e-3)
    # the order-filtered waveform rebuilds the 1X part
    th = dsp.shaft_angle(pulses, t)
    ok = np.isfinite(th)
    assert np.allclose(vd.order_waveform(X, th[ok]), A * np.cos(theta[ok] - np.radians(lag)), atol=0.05)


def test_1x_vector_follows_a_ramp_by_shaft_angle():
    """100 rpm/s up through 3000 rpm (the paper's run-up rate): the angle, not time, is the
    reference, so the vector holds while the frequency sweeps over the record."""
    a = 100.0 / 60.0                                    # Hz/s
    f0 = 50.0
    t = np.arange(16384) / FS
    theta = 2 * np.pi * (f0 * t + 0.5 * a * t ** 2)
    k = np.arange(1, int(theta[-1] / (2 * np.pi)) + 1)
    pulses = (-f0 + np.sqrt(f0 ** 2 + 2 * a * k)) / a   # θ(t_k) = 2πk
    x = 8.0 * np.cos(theta - np.radians(200.0))
    amp, ph = vd.amplitude_phase(vd.order_vector(x, FS, 0.0, np.concatenate([[0.0], pulses])))
    assert amp == pytest.approx(8.0, rel=1e-3) and ph == pytest.approx(200.0, abs=0.2)
    assert vd.speed_from_pulses(pulses) == pytest.approx(f0 + a * t[-1] / 2, rel=2e-2)


def test_no_vector_without_a_whole_revolution():
    x = np.ones(1000)
    assert np.isnan(vd.order_vector(x, FS, 0.0, np.array([0.01])).real)
    assert np.isnan(vd.speed_from_pulses(np.array([1.0])))


def test_integrate_velocity_to_displacement_over_whole_revolutions():
    f, A = 60.0, 5e-6
    t = np.arange(int(4 * FS / f)) / FS                 # 4 revolutions
    v = A * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    d = vd.integrate(v, FS)
    assert np.allclose(d, A * np.sin(2 * np.pi * f * t), atol=0.02 * A)


def test_orbit_from_transducers_at_any_two_angles():
    th = np.linspace(0, 2 * np.pi, 50)
    y, z = 3 * np.cos(th), 1 * np.sin(th)
    for a1, a2 in ((0, 90), (45, 135), (-30, 60)):
        r1 = y * np.cos(np.radians(a1)) + z * np.sin(np.radians(a1))
        r2 = y * np.cos(np.radians(a2)) + z * np.sin(np.radians(a2))
        yy, zz = vd.orbit_yz(r1, r2, a1, a2)
        assert np.allclose(yy, y) and np.allclose(zz, z)
    with pytest.raises(ValueError, match="parallel"):
        vd.orbit_yz(y, z, 10, 190)
    ey, ez = vd.ellipse(2.0 + 0j, -2.0j)                # forward circle, radius 2
    assert np.allclose(np.hypot(ey, ez), 2.0)


def test_markers_and_peaks():
    labels, f = vd.order_markers(50.0, 240.0)
    assert labels == ["1X", "2X", "3X", "4X"] and np.allclose(f, [50, 100, 150, 200])
    labels, f = vd.sideband_markers(337.6, 93.3, 1000.0, k_max=2)
    assert labels[0] == "f_M" and np.allclose(sorted(f), sorted([337.6, 244.3, 430.9, 151.0, 524.2]))
    assert vd.order_markers(float("nan"), 100)[0] == [] and vd.sideband_markers(0.0, 10, 100)[0] == []
    fr = np.arange(0, 1000, 1.5625)
    amp = 1e-3 + 5 * np.exp(-0.5 * ((fr - 93) / 2) ** 2) + 1 * np.exp(-0.5 * ((fr - 337) / 2) ** 2)
    pf, pa = vd.spectral_peaks(fr, amp, n=2)
    assert np.allclose(pf, [93.75, 337.5], atol=1.6) and pa[0] > pa[1]


def test_rpm_map_fills_the_rows_between_spectra_and_colours_them():
    m = vd.RpmMap(rpm_max=1000.0, rpm_step=100.0, n_freq=4)
    m.add(200.0, [1, 2, 3, 4])
    m.add(500.0, [4, 3, 2, 1])
    filled = np.isfinite(m.amp[:, 0])
    assert filled.tolist() == [False, False, True, True, True, True, False, False, False, False, False]
    assert m.amp[3].tolist() == [4, 3, 2, 1]
    img = m.rgb()
    assert img.shape == (11, 4, 3) and img.dtype == np.uint8
    assert tuple(img[-1, 0]) == (24, 24, 28)            # row of 0 rpm (bottom): never seen
    assert tuple(img[-4, 0]) == (253, 231, 37)          # the largest value (row of 300 rpm): top colour


def test_linear_model_shape_matches_the_unbalance_response_and_fits_measurements():
    from rig.config import load_config
    from sim import modal
    from sim.model import build_model

    model = build_model(load_config(None, []))
    Q = modal.unbalance_shape(model, 3000.0)
    _, semi = modal.unbalance_response(model, [3000.0], stations=("disk1",))
    iy, iz = model.stations["disk1"]
    assert 0.5 * (abs(Q[iy] + 1j * Q[iz]) + abs(Q[iy] - 1j * Q[iz])) == pytest.approx(semi["disk1"][0])
    alpha = 0.7 * np.exp(0.4j)
    assert vd.fit_shape(Q[[iy, iz]], alpha * Q[[iy, iz]]) == pytest.approx(alpha)
    assert vd.fit_shape(Q[[iy, iz]], [np.nan, np.nan]) == 1.0
    lines = vm.node_lines(model)
    assert np.all(np.diff(lines["rotor"][0]) > 0) and lines["casing"][1].shape[1] == 2


def test_critical_speeds_interpolated_on_the_campbell_grid():
    speeds = [0, 1000, 2000, 3000, 4000]
    freqs = [[40.0, 60.0], [41, 59], [42, 58], [43, 57], [44, 56]]
    whirl = [["B", "F"]] * 5
    # forward line 60 − 0.001·rpm crosses rpm/60 at 60/(1/60 + 0.001) = 3396 rpm
    assert vm.critical_from_campbell(speeds, freqs, whirl) == pytest.approx([3396.2], abs=0.5)


def test_diag_reports_json_and_protobuf_and_bad_bytes():
    r = vd.parse_diag("rig/v/diag/frame3_v", None, json.dumps(
        {"t_end_ns": 5_000_000_000, "rpm": 5600, "f_m_hz": 337.6,
         "alerts": [{"severity": "warning", "code": "fm", "message": "f_M ± f_r present"}, "plain"]}).encode())
    assert r["channel"] == "frame3_v" and r["f_r_hz"] == pytest.approx(5600 / 60) and r["t_ns"] == 5_000_000_000
    assert [a["severity"] for a in r["alerts"]] == ["warning", "info"]
    with pytest.raises(ValueError, match="not JSON"):
        vd.parse_diag("rig/v/diag/x", None, b"\x00\x01")
    with pytest.raises(ValueError, match="unknown schema"):
        vd.parse_diag("rig/v/diag/x", "rig.v1.DiagReport", b"", {})
    # a protobuf report is read by field name, whatever else it holds
    from rig import wire_pb2 as pb

    d = vd.parse_diag("rig/v/diag/support3_v", "rig.v1.RigStatus", pb.RigStatus(rpm=3000.0).SerializeToString(),
                      {"rig.v1.RigStatus": pb.RigStatus})
    assert d["f_r_hz"] == pytest.approx(50.0) and d["f_m_hz"] == 0.0 and d["channel"] == "support3_v"
    with pytest.raises(ValueError, match="not a rig.v1.RigStatus"):
        vd.parse_diag("rig/v/diag/x", "rig.v1.RigStatus", b"\xff\xff\xff", {"rig.v1.RigStatus": pb.RigStatus})
    with pytest.raises(ValueError, match="not a number"):
        vd.parse_diag("rig/v/diag/x", None, b'{"f_m_hz": "high"}')


def test_axes_map_data_to_a_canvas_with_y_up_and_round_ticks():
    ax = Axes2D((0.0, 7000.0), (0.0, 450.0), u0=10, v0=20, w=1000, h=500)
    c = ax.to_canvas([0, 7000], [0, 450])
    assert np.allclose(c, [[10, 520], [1010, 20]])
    assert nice_ticks(0, 7000, 7).tolist() == [0, 1000, 2000, 3000, 4000, 5000, 6000, 7000]
    assert nice_limit(3.7) == 5 and nice_limit(0.012) == 0.02 and nice_limit(0) == 1.0
    strips, pos, text = ax.grid(x_ticks=[0, 3500, 7000], y_ticks=[0, 450])
    assert len(strips) == 5 and text == ["0", "3500", "7000", "0", "450"] and pos.shape == (5, 2)
