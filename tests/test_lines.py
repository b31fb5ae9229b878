"""The run-level identification (rig.diagnostics.lines through rig.diagnostics.analysis.analyse_channel) on
synthetic records of known content, drawn with random seeds over wide ranges: speed
1500–6800 rpm, f_M 230–650 Hz, modulation index 0.5–1, line SNR 12–24 dB, ramps up to
750 rpm/s; and the negative controls: harmonics only, an order on the stator band, a rotor
whirl that moves with speed, a roller-pass family, a whirl's sum with the roller pass.
The signals are sums of sines: test inputs, not the product's simulation."""

import numpy as np
import pytest

from rig.diagnostics import dsp
from rig.diagnostics.detect import DetectParams, analyse_window
from rig.diagnostics.analysis import analyse_channel

FS = 8192.0
N = 8192                                  # 1 s windows, 1 Hz bins
HANN_ENBW = 1.5


def amplitude_for(snr_db: float, noise: float, n: int = N) -> float:
    """The sine amplitude that stands snr_db over the floor of one n-sample Hann window of
    white noise of standard deviation ``noise`` (floor 4σ²·ENBW/n in peak² units)."""
    return float(np.sqrt(10 ** (snr_db / 10) * 4 * noise ** 2 * HANN_ENBW / n))


def record(rng, rpm0, rpm1, seconds, *, noise=1e-3, harmonics=(1.0, 0.1, 0.03, 0.02, 0.01), f_m=None,
           a_m=0.0, sb=(), whirl=None, locked=(), on_rpm=None):
    """(x, f_r per sample, shaft angle). f_M: a line fixed at f_m with sidebands sb ((k, a), ...)
    at f_m + k·f_r(t), switched on above ``on_rpm``; whirl: (f0, slope, amplitude, sidebands)
    at f0 + slope·f_r(t); locked: ((order, amplitude), ...)."""
    n = int(seconds * FS)
    t = np.arange(n) / FS
    rpm = np.linspace(rpm0, rpm1, n)
    th = dsp.angle_from_rpm(rpm, FS)
    x = noise * rng.standard_normal(n)
    for k, a in enumerate(harmonics, start=1):
        x += a * np.cos(k * th + rng.uniform(0, 2 * np.pi))
    if f_m is not None:
        gate = 1.0 if on_rpm is None else np.clip((rpm - on_rpm) / 300.0, 0.0, 1.0)
        ph = 2 * np.pi * f_m * t + rng.uniform(0, 2 * np.pi)
        x += gate * (a_m * np.cos(ph) + sum(a * np.cos(ph + k * th) for k, a in sb))
    if whirl is not None:
        f0, slope, a, wsb = whirl
        ph = 2 * np.pi * f0 * t + slope * th
        x += a * np.cos(ph) + sum(b * np.cos(ph + k * th) for k, b in wsb)
    for o, a in locked:
        x += a * np.cos(o * th + rng.uniform(0, 2 * np.pi))
    return x, rpm / 60.0, th


def _off_orders(rng, f_r, lo, hi, clear=8.0, orders=()):
    """A frequency in [lo, hi] at least ``clear`` Hz from every order n·f_r (and from the
    m + j·o families of ``orders``) at the speed f_r."""
    fam = [1.0] + [o + m for o in orders for m in range(-3, 4)]
    while True:
        f = rng.uniform(lo, hi)
        if all(abs(f / (f_r * u) - round(f / (f_r * u))) * f_r * u > clear for u in (1.0,)) and \
                all(abs(f - v * f_r) > clear for v in fam if v > 0):
            return f


def _crossing(w, f0, orders, k_max=1, margin_bins=8.0):
    """Does an order of ``orders`` cross f0 or f0 ± k·f_r (k ≤ k_max) within window w, or
    pass within ``margin_bins`` of it (where its leakage is stronger than a weak line)?"""
    lo, hi = w["f_r_lo"], w["f_r_hi"]
    for o in orders:
        for k in range(-k_max, k_max + 1):
            q = o - k
            a, b = sorted((q * lo, q * hi))
            if a - margin_bins <= f0 <= b + margin_bins:
                return True
    return False


def _names(f_m: dict) -> bool:
    """Does the verdict name an f_M or, in a steady run, list a candidate?"""
    return f_m["f_m_hz"] is not None or bool(f_m["candidates_hz"])


def _windows_with_speed(a, r, fs=FS):
    for w in a.windows:
        i0, i1 = int(w["t_start"] * fs), int(w["t_end"] * fs) - 1
        yield {**w, "f_r_lo": min(r[i0], r[i1]), "f_r_hi": max(r[i0], r[i1])}


# ---------------------------------------------------------------- the stator line in ramps

@pytest.mark.parametrize("seed", range(16))
def test_a_stator_line_in_a_ramp_is_named_and_decided_in_each_window(seed):
    """Ramps of 50–750 rpm/s through 1500–6800 rpm with 1X–5X, the carrier 16–24 dB over
    one window's floor (12 dB lines: integrated at steady speed, the next tests; in a fast
    ramp the orders that cross f_M leave too few windows for them): the line fixed in
    frequency is the run's f_M (a stator line, within 0.15 Hz), its sidebands are read
    along f_M ± f_r(t) (amplitude within 12 % where detected: not smeared over the window),
    every window that is not ambiguous is decided, and a window is ambiguous only where an
    order that is there crosses f_M or f_M ± f_r, or passes a few bins from them."""
    rng = np.random.default_rng(seed)
    rate = rng.uniform(50.0, 750.0)
    r0 = rng.uniform(1500.0, 4000.0)
    seconds = float(np.clip(2500.0 / rate, 6.0, 24.0))
    r1 = min(6800.0, r0 + rate * seconds)
    if seed % 2:
        r0, r1 = r1, r0
    f_m = rng.uniform(230.0, 650.0)
    snr_db = rng.uniform(16.0, 24.0)
    mod = rng.uniform(0.5, 1.0)
    noise = 1e-3
    a_m = amplitude_for(snr_db, noise)                # sidebands (m/2 of the carrier) 6–12 dB under it
    a_sb = 0.5 * mod * a_m
    x, f_r, th = record(rng, r0, r1, seconds, noise=noise, f_m=f_m, a_m=a_m, sb=((-1, a_sb), (1, a_sb)))
    a = analyse_channel(x, FS, f_r, th)
    assert a.f_m["f_m_hz"] == pytest.approx(f_m, abs=0.15), (a.f_m, f_m)
    assert a.f_m["kind"] == "stator line"
    ws = list(_windows_with_speed(a, f_r))
    sb_db = 20 * np.log10(a_sb / amplitude_for(0.0, noise))
    decided = [w for w in ws if not w["ambiguous"]]
    det = [w for w in decided if w["detected"]]
    assert decided and len(decided) >= len(ws) // 2
    for w in ws:
        if w["ambiguous"]:
            assert _crossing(w, f_m, orders=(1, 2, 3, 4, 5)), (w["rpm"], f_m)
    for w in det:
        assert w["f_m_hz"] == pytest.approx(f_m, abs=1.0)     # within the ±1 bin it is decided on
    if sb_db > 15.0:                                  # sidebands well over the 3-bin threshold
        assert len(det) >= 0.8 * len(decided), (len(det), len(decided), sb_db)
        ratio = [s["amplitude"] / a_sb for w in det for s in w["sidebands"] if abs(s["k"]) == 1
                 and not s["on_locked_line"]]
        assert ratio and np.median(ratio) == pytest.approx(1.0, abs=0.12), (np.median(ratio), rate)


def test_headline_count_over_a_60_s_ramp():
    """The count the headline asks for, on a record of known content: a 60 s ramp
    1000 → 7000 rpm, the f_M line and f_M ± f_r switched on above 3400 rpm: detected at the
    run's f_M (windows[i]["detected"]) in ≥ 80 % of the windows at or above 5000 rpm, in
    none below 3000 rpm; the same record without the line: in none at all."""
    rng = np.random.default_rng(60)
    noise = 0.1                               # f_M 4 % of 1X, 24 dB over the floor; 4X at 2 %
    a_m = amplitude_for(24.0, noise)
    kw = dict(noise=noise, f_m=337.6, a_m=a_m, sb=((-1, 0.4 * a_m), (1, 0.45 * a_m)), on_rpm=3400.0)
    x, f_r, th = record(rng, 1000.0, 7000.0, 60.0, **kw)
    a = analyse_channel(x, FS, f_r, th)
    assert a.f_m["f_m_hz"] == pytest.approx(337.6, rel=0.02) and a.f_m["kind"] == "stator line"
    high = [w for w in a.windows if w["rpm"] >= 5000.0]
    low = [w for w in a.windows if w["rpm"] < 3000.0]
    assert len(high) == 20 and len(low) == 20
    assert sum(w["detected"] for w in high) >= 0.8 * len(high)
    assert not any(w["detected"] for w in low)
    x0, _, _ = record(np.random.default_rng(60), 1000.0, 7000.0, 60.0, noise=noise)
    a0 = analyse_channel(x0, FS, f_r, th)
    assert a0.f_m["f_m_hz"] is None and not any(w["detected"] for w in a0.windows)


# ---------------------------------------------------------------- averaging at steady speed

@pytest.mark.parametrize("seed", range(8))
def test_a_line_12_db_over_one_window_is_found_in_a_4_s_steady_record(seed):
    """12 dB over the floor of one 1 s window is under that window's own threshold (≈ 13 dB
    over the band's bins); averaged over the 4 windows (Welch) it stands out: the one f_M
    candidate of the steady run (at one speed none can be named), and f_M ± f_r at 12 dB
    stand out in the average too."""
    rng = np.random.default_rng(300 + seed)
    rpm = rng.uniform(1500.0, 6800.0)
    f_r = rpm / 60.0
    f_m = _off_orders(rng, f_r, 230.0, 650.0)
    noise = 1e-3
    a = amplitude_for(12.0, noise)
    x, fr, th = record(rng, rpm, rpm, 4.0, noise=noise, f_m=f_m, a_m=a, sb=((-1, a), (1, a)))
    one = analyse_window(x[:N], FS, f_r)
    assert one["threshold_db"] > 12.5
    r = analyse_channel(x, FS, fr, th)
    assert r.f_m["f_m_hz"] is None and r.f_m["steady_run"]
    assert len(r.f_m["candidates_hz"]) == 1 and r.f_m["candidates_hz"][0] == pytest.approx(f_m, abs=0.25), r.f_m
    fam = next(f for f in r.families if (f["role"] or "").startswith("f_M candidate"))
    assert fam["line_significant"] and all(v["significant"] for v in fam["sidebands"].values())


def test_false_alarm_rate_of_the_run_on_noise():
    """Noise-only runs (white noise with 1X; 4 s steady and 8 s ramps): the share that names
    an f_M (or, steady, lists a candidate) stays within twice the documented bound ``pfa``
    (here 0.05, to be measurable), and is 0 of 60 at the default 1e-3."""
    rng = np.random.default_rng(77)
    p = DetectParams(pfa=0.05, pfa_sideband=0.05)
    named = named_default = 0
    runs = 120
    for i in range(runs):
        rpm = rng.uniform(1500.0, 6800.0)
        rpm1 = rpm if i % 2 else min(6800.0, rpm + rng.uniform(300.0, 3000.0))
        x, fr, th = record(rng, rpm, rpm1, 4.0 if i % 2 else 8.0, harmonics=(1.0,), noise=1e-3)
        named += _names(analyse_channel(x, FS, fr, th, params=p).f_m)
        if i < 60:
            named_default += _names(analyse_channel(x, FS, fr, th).f_m)
    assert named / runs <= 2 * p.pfa, named
    assert named_default == 0


# ---------------------------------------------------------------- carrier versus sideband

@pytest.mark.parametrize("seed", range(8))
def test_steady_run_takes_the_carrier_not_a_sideband(seed):
    """Strong modulation at steady speed (sidebands 0.5–1.5 × the carrier, ± 2·f_r in half
    the cases): the one f_M candidate is the carrier; f_M ± f_r are its sidebands."""
    rng = np.random.default_rng(400 + seed)
    rpm = rng.uniform(1500.0, 6800.0)
    f_r = rpm / 60.0
    f_m = _off_orders(rng, f_r, max(230.0, 2.5 * f_r), 650.0)
    a = amplitude_for(rng.uniform(18.0, 24.0), 1e-3)
    lo, hi = rng.uniform(0.5, 1.5, 2) * a
    sb = [(-1, lo), (1, hi)] + ([(-2, 0.4 * a), (2, 0.4 * a)] if seed % 2 else [])
    x, fr, th = record(rng, rpm, rpm, 4.0, f_m=f_m, a_m=a, sb=sb)
    r = analyse_channel(x, FS, fr, th)
    assert len(r.f_m["candidates_hz"]) == 1 and r.f_m["candidates_hz"][0] == pytest.approx(f_m, abs=0.1), \
        (r.f_m, f_m, f_r)
    roles = [f["role"] for f in r.families if f["kind"] == "steady line" and f["role"]]
    assert sum(x.startswith("sideband") for x in roles) >= 2, roles


# ---------------------------------------------------------------- negative controls

@pytest.mark.parametrize("seed", range(6))
def test_harmonics_only_name_nothing(seed):
    rng = np.random.default_rng(500 + seed)
    rpm0 = rng.uniform(1500.0, 6800.0)
    rpm1 = rpm0 if seed % 2 else rng.uniform(1500.0, 6800.0)
    amps = 10.0 ** rng.uniform(-4, -1, 12)
    x, fr, th = record(rng, rpm0, rpm1, 8.0, harmonics=(1.0, *amps))
    r = analyse_channel(x, FS, fr, th)
    assert not _names(r.f_m) and not any(w["detected"] for w in r.windows), r.f_m
    assert all(f["kind"] == "locked family" for f in r.families if f["windows"] >= 3), r.families


def test_an_order_on_the_stator_band_is_not_f_m():
    """Steady 5000 rpm, a strong 4X (333.3 Hz) with 3X and 5X: an order, not f_M; and a true
    f_M sitting on 4X cannot be told from it: its windows are ambiguous, no f_M is named."""
    rng = np.random.default_rng(8)
    x, fr, th = record(rng, 5000.0, 5000.0, 4.0, harmonics=(1.0, 0.1, 0.2, 0.3, 0.2))
    r = analyse_channel(x, FS, fr, th)
    assert not _names(r.f_m)
    a = amplitude_for(24.0, 1e-3)
    x, fr, th = record(rng, 5000.0, 5000.0, 4.0, f_m=4 * 5000 / 60, a_m=a, sb=((-1, a), (1, a)))
    r = analyse_channel(x, FS, fr, th)
    assert not _names(r.f_m)
    r = analyse_channel(x, FS, fr, th, f_m_hz=4 * 5000 / 60)        # given: every window ambiguous
    assert all(w["ambiguous"] and not w["detected"] for w in r.windows) and len(r.windows) == 4


@pytest.mark.parametrize("seed", range(8))
def test_a_rotor_whirl_that_moves_with_speed_is_not_f_m(seed):
    """A line at f0 + b·f_r(t) (|b| 0.1–0.6: a forward or backward whirl) with f_r ± partners,
    through a ramp: a rotor whirl (its partners in its family), never the run's f_M."""
    rng = np.random.default_rng(600 + seed)
    r0 = rng.uniform(1500.0, 3500.0)
    r1 = r0 + rng.uniform(1500.0, 3300.0)
    slope = rng.choice([-1, 1]) * rng.uniform(0.1, 0.6)
    f0 = rng.uniform(230.0, 500.0) - slope * r0 / 60.0
    a = amplitude_for(24.0, 1e-3)
    x, fr, th = record(rng, r0, r1, rng.uniform(8.0, 20.0), whirl=(f0, slope, a, ((-1, 0.5 * a), (1, 0.5 * a))))
    r = analyse_channel(x, FS, fr, th)
    assert r.f_m["f_m_hz"] is None and not any(w["detected"] for w in r.windows), r.f_m
    whirl = [f for f in r.families if f["kind"] == "rotor whirl"]
    assert whirl and min(abs(f["slope_hz_per_hz"] - slope) for f in whirl) < 0.05


def test_a_roller_pass_family_is_not_f_m():
    """The 3# CRB's roller-pass order 5.727 with its ± f_r combinations, not configured: in
    a ramp it sweeps and is sharper in the order domain (a slow ramp learns its order:
    tests/test_diagnose.py); at steady speed (where nothing moves) with the order configured
    it is locked; a stator line beside it is still the run's f_M."""
    rng = np.random.default_rng(9)
    fam = ((5.727, 0.05), (4.727, 0.02), (6.727, 0.02))
    x, fr, th = record(rng, 3000.0, 5000.0, 16.0, locked=fam)
    r = analyse_channel(x, FS, fr, th)
    assert r.f_m["f_m_hz"] is None and not any(w["detected"] for w in r.windows)
    x, fr, th = record(rng, 5600.0, 5600.0, 4.0, locked=fam)
    p = DetectParams(locked_orders=(5.727,))
    assert not _names(analyse_channel(x, FS, fr, th, params=p).f_m)
    a = amplitude_for(24.0, 1e-3)
    x2, _, _ = record(rng, 5600.0, 5600.0, 4.0, harmonics=(), f_m=301.0, a_m=a, sb=((-1, a), (1, a)), noise=0.0)
    r = analyse_channel(x + x2, FS, fr, th, params=p)
    assert len(r.f_m["candidates_hz"]) == 1 and r.f_m["candidates_hz"][0] == pytest.approx(301.0, abs=0.1)


def test_a_whirl_sum_with_the_roller_pass_is_not_f_m_at_steady_speed():
    """At 5600 rpm the whirl g at 0.4 f_r, its sum with the roller pass f_v − g and that sum's
    ± f_r partners (the 497/590 Hz lines of the simulator's contact), stronger than the
    stator line at 337.6 Hz: the two families are one another's sums with f_v (at one speed
    neither can be the stator's), the stator line is the one f_M candidate."""
    rng = np.random.default_rng(10)
    f_r = 5600.0 / 60.0
    f_v = 5.727 * f_r
    a = amplitude_for(30.0, 1e-3)
    x, fr, th = record(rng, 5600.0, 5600.0, 4.0, f_m=337.6, a_m=0.5 * a, sb=((-1, 0.25 * a), (1, 0.25 * a)),
                       whirl=(0.4 * f_r, 0.0, a, ((1, 0.5 * a),)))
    t = np.arange(len(x)) / FS
    ph = 2 * np.pi * (f_v - 0.4 * f_r) * t
    x += 2 * a * np.cos(ph) + a * np.cos(ph - th) + a * np.cos(ph + th)
    p = DetectParams(locked_orders=(5.727,))
    r = analyse_channel(x, FS, fr, th, params=p)
    assert len(r.f_m["candidates_hz"]) == 1 and r.f_m["candidates_hz"][0] == pytest.approx(337.6, abs=0.1), r.f_m
    sums = [f["f_hz"] for f in r.families if (f["role"] or "").startswith("sum with")]
    assert any(abs(f - (f_v - 0.4 * f_r)) < 1.0 for f in sums) and any(abs(f - 0.4 * f_r) < 1.0 for f in sums), \
        [(f["f_hz"], f["role"]) for f in r.families]
