"""One window of one channel: its spectrum, floor and candidate lines not locked to speed,
the measurements at a given f_M and f_M ± k·f_r (read along the shaft angle during a ramp),
the speed-locked orders present, and the one-window detector :func:`analyse_window`. The
run-level identification that decides f_M over all windows is rig.diagnostics.lines.

How a line is told from speed-locked lines in one window:

- orders n·f_r (and, with ``locked_orders``, the families m + j·o of other speed-locked
  orders, e.g. the roller pass Z·f_c/f_r of a rolling bearing) are never taken as f_M where
  the window sweeps less than 2 bins (:meth:`_Frame.slow`): a line within ``tol_bins`` plus
  the sweep of one is that line; nor is a peak that window leakage of a stronger neighbour
  could make;
- where the window sweeps more, a candidate is compared with the same window resampled at
  equal shaft angles: a speed-locked line is sharper (larger) in the order domain, a
  fixed-frequency line in the frequency domain;
- in a fast sweep the floor is taken between the plateaus of the orders present.

Of a family f_M + j·f_r the carrier is the member whose ± f_r partners both exist
(:func:`carrier`): strong modulation never makes a sideband f_M.

The floor is never taken lower than ``dynamic_range_db`` (100 dB) below the largest line of
the window, as a DAQ's dynamic range would: without it, noise-free simulator output shows
femtometre lines that no transducer would.

False-alarm rate. The floor is the median of the bin powers in blocks of ``floor_bins``
divided by ln 2 (the mean of an exponential variable, which a windowed periodogram bin of
Gaussian noise is: χ² with 2 degrees of freedom). A bin of noise alone exceeds T times the
true floor with probability e^(−T); the line threshold solves M·P(bin > T·floor) = pfa over
the M bins searched, P including the scatter of the block median (:func:`threshold`; for a
floor known exactly T = ln(M/pfa)), so by the union bound P(a noise-only window reports a
line) ≤ ``pfa``. A sideband, searched over 3 bins at its predicted place, must exceed the
threshold of M = 3 and ``pfa_sideband``. So for :func:`analyse_window`
P(detected | noise) ≤ pfa·(1 − (1 − pfa_sideband)²) ≈ 2·pfa·pfa_sideband: 2·10⁻⁶ per window
and channel with the defaults; averages of k windows use :func:`threshold_mean`.
``tests/test_detect.py`` measures the rates on white and on coloured noise. "Noise" means a floor that changes slowly over a block: narrowband noise (a
lightly damped mode excited by broadband forces, as the simulator's 3# Frame mode under
chaotic impacts) stands out of the floor like a line, and is reported as one.
"""

from __future__ import annotations

import math

import numpy as np

from rig.diagnostics import dsp
from rig.diagnostics.frame import DetectParams, _Frame, _leakage, _on_zone, active_orders, leakage, leakage_at, local_maxima, threshold


def _tracked(fr: _Frame, f0_hz: float, k: int) -> tuple[np.ndarray, np.ndarray]:
    """|2/Σw Σ xw e^{-j(2π(f0+δ)t + kθ)}| for δ = −1, −½, 0, ½, 1 bin: a line following
    f0 + k·f_r(t). Returns δ (Hz) and the amplitudes."""
    base = fr.line_phasor(f0_hz) * fr.order_phasor(k)
    h = fr.e_half_bin
    h2 = h * h
    v = [(base * np.conj(h2)).sum(), (base * np.conj(h)).sum(), base.sum(), (base * h).sum(), (base * h2).sum()]
    return np.array([-1.0, -0.5, 0.0, 0.5, 1.0]) * fr.df, np.abs(v) * (2.0 / fr.sw)


def _path(fr: _Frame, f0_hz: float, k: int = 0) -> tuple[float, float, float, tuple[float, float]]:
    """The line on the path f0 + k·f_r(t) (k = 0: fixed at f0): frequency (at the window's
    mean speed), amplitude and SNR (power/floor) of the best point round it, and the SNRs on
    the path (what an average over windows adds up: the two FFT bins that bracket it, or
    twice the value exactly on it). A path that moves less than a bin in the window: the 3
    FFT bins round it, kernel-refined; else the window demodulated along it (5 points half a
    bin apart): speed-compensated."""
    f_c = f0_hz + k * fr.fr
    if abs(k) * (fr.fr_hi - fr.fr_lo) <= fr.df:
        f_out, a_out, snr = _fft_line(fr, f_c)
        i = int(f_c / fr.df)
        return f_out, a_out, snr, (float(fr.snr[i]), float(fr.snr[i + 1]))
    offs, v = _tracked(fr, f0_hz, k)
    i = int(np.argmax(v))
    floor = float(np.interp(f_c / fr.df, np.arange(len(fr.floor)), fr.floor))
    on = float(v[2] ** 2 / floor)
    return float(f_c + offs[i]), float(v[i]), float(v[i] ** 2 / floor), (on, on)


def _fft_line(fr: _Frame, f_hz: float) -> tuple[float, float, float]:
    """The largest of the 3 bins round f_hz, kernel-refined: frequency, amplitude, SNR."""
    i = int(round(f_hz / fr.df))
    j = i - 1 + int(np.argmax(fr.amp[i - 1: i + 2]))
    key = ("bin", j)
    if key not in fr._memo:
        delta, a = dsp._refine(fr.amp, np.array([j]), fr.window, len(fr.xw), len(fr.xw))
        fr._memo[key] = (float((j + delta[0]) * fr.df), float(a[0]), float(fr.snr[j]))
    return fr._memo[key]


def _locked_at(fr: _Frame, f_hz: float) -> bool:
    """A fixed line at f_hz inside a speed-locked zone, in a window too steady to tell the
    two apart (:meth:`_Frame.slow`)."""
    return bool(fr.slow(f_hz)) and _on_zone(f_hz, fr.zones)


def _path_locked(fr: _Frame, f0_hz: float, k: int) -> bool:
    """Does the path f0 + k·f_r(t) start or end on a speed-locked zone in this window?"""
    return _on_zone(f0_hz + k * fr.fr_lo, fr.zones) or _on_zone(f0_hz + k * fr.fr_hi, fr.zones)


def _band(fr: _Frame, p: DetectParams) -> tuple[float, float]:
    lo, hi = p.band_hz
    return lo, 0.45 * fr.fs if hi is None else min(hi, 0.5 * fr.fs)


def _search_mask(fr: _Frame, band: tuple[float, float]) -> np.ndarray:
    """Bins where a line is searched: in ``band``, off the end bins and off the
    speed-locked zones where the window cannot tell a line from the order (there, a peak
    that sweeps 2 bins or more is judged by the order domain instead: :func:`_order_sharper`)."""
    f = fr.freqs
    sel = (f >= band[0]) & (f <= band[1]) & ~(fr.locked_mask & fr.slow(f))
    sel[:3] = False
    sel[-3:] = False
    return sel


def _lines(fr: _Frame, band: tuple[float, float], t_snr: float, max_n: int) -> list[tuple[float, float, float]]:
    """The window's candidate lines, strongest first (frequency kernel-refined, amplitude,
    SNR): local maxima over ``t_snr`` times the floor in the searched bins, not window
    leakage of a stronger neighbour, not sharper in the order domain (lines that follow
    speed)."""
    sel = _search_mask(fr, band)
    snr = fr.snr
    cand = np.nonzero(sel & local_maxima(fr.amp) & (snr > t_snr))[0]
    cand = cand[np.argsort(snr[cand])[::-1]][: 4 * max_n]
    if cand.size == 0:
        return []
    cand = cand[~leakage_at(fr.amp, cand)]
    if cand.size == 0:
        return []
    delta, amps = dsp._refine(fr.amp, cand, fr.window, len(fr.xw), len(fr.xw))
    out = []
    for i, d, a in zip(cand, delta, amps):
        f_c = float((i + d) * fr.df)
        if _locked_at(fr, f_c) or _order_sharper(fr, f_c, float(a)):
            continue
        out.append((f_c, float(a), float(snr[i])))
        if len(out) == max_n:
            break
    return out


def carrier(members: dict[int, float], partners: dict[int, int]) -> int:
    """The carrier of a family of lines f0 + j·f_r (``members``: j → amplitude): the member
    whose ± f_r partners both exist (``partners``: j → how many of them were found); a
    sideband has one at most, unless f0 ± 2·f_r stand out as well: then the middle one (the
    most members on both sides), then the larger. Where no member has both: the largest of
    those with a partner, else the largest."""
    def side(j: int, step: int) -> int:
        n = 0
        while j + (n + 1) * step in members:
            n += 1
        return n

    both = [j for j in members if partners.get(j, 0) >= 2]
    if both:
        return max(both, key=lambda j: (min(side(j, -1), side(j, 1)), members[j]))
    return max(members, key=lambda j: (partners.get(j, 0) > 0, members[j]))


def _partner(fr: _Frame, f_hz: float, k: int, t_sb: float) -> bool:
    f_c = f_hz + k * fr.fr
    if not 3 * fr.df < f_c < 0.5 * fr.fs - 3 * fr.df:
        return False
    return _path(fr, f_hz, k)[2] > t_sb and not _path_locked(fr, f_hz, k)


def _carrier_of(fr: _Frame, f0: float, a0: float, s0: float, k_max: int, t_sb: float,
                band: tuple[float, float]) -> tuple[float, float, float]:
    """The carrier of the family f0 + j·f_r (:func:`carrier`); members are the fixed lines
    at f0 + j·f_r over ``t_sb``, partners are looked for along f ± f_r(t)."""
    lo, hi = max(3 * fr.df, band[0]), min(0.5 * fr.fs - 3 * fr.df, band[1])
    members = {0: (f0, a0, s0)}
    for j in range(-k_max, k_max + 1):
        f_j = f0 + j * fr.fr
        if j == 0 or not lo < f_j < hi:
            continue
        f, a, snr = _fft_line(fr, f_j)
        if snr > t_sb and not _locked_at(fr, f):
            members[j] = (f, a, snr)
    partners = {j: sum(_partner(fr, m[0], k, t_sb) for k in (-1, 1)) for j, m in members.items()}
    return members[carrier({j: m[1] for j, m in members.items()}, partners)]


def _order_sharper(fr: _Frame, f_hz: float, amp_hz: float) -> bool:
    """During a ramp: is the line at f_hz larger in the order spectrum (the window resampled
    at equal shaft angles) than in the frequency spectrum? Then it follows speed.
    Inconclusive (False) when it sweeps less than 2 bins in the window."""
    if fr.slow(f_hz):
        return False
    orders, amp = fr.order_spectrum
    # the orders the line would be, were it one: its frequency within their sweep
    sel = np.nonzero((orders >= f_hz / fr.fr_hi - orders[1]) & (orders <= f_hz / fr.fr_lo + orders[1]))[0]
    sel = sel[(sel > 0) & (sel < len(amp) - 1)]
    if sel.size == 0:
        return False
    k = sel[np.argmax(amp[sel])]
    if leakage(amp, int(k)):          # the skirt of a stronger order next to it, not this line
        return False
    _, a = dsp._refine(amp, np.array([k]), fr.window, len(fr.xw), len(fr.xw))
    return bool(a[0] > amp_hz)


def _vectors(fr: _Frame) -> tuple[complex, complex]:
    """1X and 2X complex amplitudes, tracked along the shaft angle."""
    return (_rdot(fr.xw, fr.order_phasor(1)) * (2.0 / fr.sw),
            _rdot(fr.xw, fr.order_phasor(2)) * (2.0 / fr.sw))


def _rdot(a: np.ndarray, c: np.ndarray) -> complex:
    """Σ a·c for real a and complex c, without BLAS (its threads stall on a busy machine)."""
    return complex((a * c).sum())


def _sidebands(fr: _Frame, f_m: float, ks, amp_1x: float) -> list[dict]:
    out = []
    for k in ks:
        f_c = f_m + k * fr.fr
        if not (3 * fr.df < f_c < 0.5 * fr.fs - 3 * fr.df):
            continue
        f, a, snr, _ = _path(fr, f_m, k)
        out.append({"k": int(k), "freq_hz": f, "amplitude": a,
                    "ratio_to_1x": a / amp_1x if amp_1x > 0 else None,
                    "snr_db": 10.0 * math.log10(max(snr, 1e-30)),
                    "on_locked_line": _path_locked(fr, f_m, k)})
    return out


def _significant(sb: dict, t_sb: float) -> bool:
    return (not sb["on_locked_line"]) and sb["snr_db"] > 10.0 * math.log10(t_sb)


def prepare(x, fs: float, f_r, *, angle_rad=None, params: DetectParams = DetectParams()) -> _Frame:
    """One window made ready for the functions below that take it (spectrum, floor, speed,
    shaft-angle phasors): arguments as :func:`analyse_window`."""
    return _Frame(x, fs, f_r, angle_rad, params)


def _base(fr: _Frame) -> dict:
    """Speed and the 1X, 2X vectors of a window."""
    c1, c2 = _vectors(fr)
    return {"rpm": 60.0 * fr.fr, "f_r_hz": fr.fr,
            "amp_1x": abs(c1), "phase_1x_deg": float(np.degrees(-np.angle(c1)) % 360.0),
            "amp_2x": abs(c2), "phase_2x_deg": float(np.degrees(-np.angle(c2)) % 360.0)}


def analyse_window(x, fs: float, f_r, *, angle_rad=None, params: DetectParams = DetectParams()) -> dict:
    """Analyse one window of one channel on its own: 1X and 2X vectors, the strongest line
    not locked to speed in ``params.band_hz`` that has an f_M ± f_r partner (else the
    strongest), the carrier of its family (:func:`carrier`: never one of its sidebands),
    its sidebands f_M ± k·f_r and the decision.

    x: samples (any unit); fs: Hz; f_r: shaft frequency in Hz, a number or one per sample
    (ramps); angle_rad: shaft angle per sample (keyphasor), else integrated from f_r (the
    phase is then relative to the window start). Returns a JSON-ready dict: ``rpm``,
    ``f_r_hz``, ``amp_1x`` (peak), ``phase_1x_deg`` (lag), ``amp_2x``, ``phase_2x_deg``,
    ``f_m_hz`` (None when no line stands above the threshold), ``amp_f_m``, ``ratio_f_m``,
    ``snr_f_m_db``, ``sidebands`` [{k, freq_hz, amplitude, ratio_to_1x, snr_db,
    on_locked_line}], ``detected`` (f_M and a k = ±1 sideband over their thresholds),
    ``threshold_db``, ``threshold_sideband_db``. A run's f_M is decided over all its
    windows instead (rig.diagnostics.lines); this is the one-window detector (rig.campaign.detectors).
    """
    return _analyse(_Frame(x, fs, f_r, angle_rad, params), params)


def _analyse(fr: _Frame, p: DetectParams) -> dict:
    out = _base(fr)
    amp_1x = out["amp_1x"]
    enbw = dsp.enbw_bins(p.window, len(fr.xw))
    t_sb = threshold(3, p.pfa_sideband, p.floor_bins, enbw)
    out.update({"f_m_hz": None, "amp_f_m": None, "ratio_f_m": None, "snr_f_m_db": None,
                "sidebands": [], "detected": False,
                "threshold_db": None, "threshold_sideband_db": 10.0 * math.log10(t_sb)})
    band = _band(fr, p)
    m = int(_search_mask(fr, band).sum())
    if m == 0:
        return out
    t_line = threshold(m, p.pfa, p.floor_bins, enbw)
    out["threshold_db"] = 10.0 * math.log10(t_line)
    cands = _lines(fr, band, t_line, 5)
    if not cands:
        return out
    chosen = next((c for c in cands
                   if any(_significant(s, t_sb) for s in _sidebands(fr, c[0], (-1, 1), amp_1x))), cands[0])
    f_m, a_m, s_m = _carrier_of(fr, *chosen, p.k_max, t_sb, band)
    ks = [k for j in range(1, p.k_max + 1) for k in (-j, j)]
    sbs = _sidebands(fr, f_m, ks, amp_1x)
    out.update({"f_m_hz": float(f_m), "amp_f_m": float(a_m),
                "ratio_f_m": float(a_m / amp_1x) if amp_1x > 0 else None,
                "snr_f_m_db": 10.0 * math.log10(s_m), "sidebands": sbs,
                "detected": any(abs(s["k"]) == 1 and _significant(s, t_sb) for s in sbs)})
    return out


def line_ratios(x, fs: float, f_r, f_m_hz: float, *, angle_rad=None,
                params: DetectParams = DetectParams()) -> dict:
    """Amplitudes at a known f_M (the largest bin within ±1 bin, refined) and at
    f_M ± k·f_r, relative to 1X, whether or not they stand above the noise (the paper's
    Fig. 18 ratios). Keys: ``amp_1x``, ``f_m_hz``, ``amp_f_m``, ``ratio_f_m``,
    ``snr_f_m_db``, ``sidebands`` as in :func:`analyse_window`."""
    fr = _Frame(x, fs, f_r, angle_rad, params)
    amp_1x = abs(_vectors(fr)[0])
    f, a, snr, _ = _path(fr, float(f_m_hz), 0)
    ks = [k for j in range(1, params.k_max + 1) for k in (-j, j)]
    return {"amp_1x": amp_1x, "f_m_hz": f, "amp_f_m": a,
            "ratio_f_m": a / amp_1x if amp_1x > 0 else None,
            "snr_f_m_db": 10.0 * math.log10(max(snr, 1e-30)),
            "sidebands": _sidebands(fr, float(f_m_hz), ks, amp_1x)}


# ---------------------------------------------------------------- what the run-level analysis takes

def window_lines(fr: _Frame, p: DetectParams, *, max_lines: int = 16) -> dict:
    """A window's part of the run-level identification (rig.diagnostics.lines): speed, 1X/2X, and its
    candidate lines (:func:`_lines`) over the threshold that one noise bin of the band
    exceeds per window (:func:`threshold` at pfa = 1): ``lines`` an (n, 3) array of
    frequency (Hz), amplitude and SNR (power/floor), strongest first; ``active_orders``: the
    window's speed-locked orders present (:func:`active_orders`, :func:`unknown_orders`)."""
    out = _base(fr)
    band = _band(fr, p)
    sel = _search_mask(fr, band)
    t = threshold(max(int(sel.sum()), 1), 1.0, p.floor_bins, dsp.enbw_bins(p.window, len(fr.xw)))
    lines = _lines(fr, band, t, max_lines) if sel.any() else []
    enbw = dsp.enbw_bins(p.window, len(fr.xw))
    t_act = threshold(3, p.pfa_sideband, p.floor_bins, enbw)
    act = active_orders(fr, fr.orders, t_act)
    out.update(f_r_lo=fr.fr_lo, f_r_hi=fr.fr_hi, df_hz=fr.df, bins_searched=int(sel.sum()),
               enbw_bins=enbw, lines=np.array(lines, float).reshape(-1, 3),
               active_orders=np.sort(np.concatenate([act, unknown_orders(fr, act, t_act)])))
    return out


def measure_at(fr: _Frame, f0_hz: float, k_max: int) -> dict:
    """Raw measurements for the decision at a given f0 (rig.diagnostics.lines.decide): the line at f0
    and on the paths f0 + k·f_r(t), |k| ≤ k_max, each (frequency, amplitude, SNR, SNR on
    the path) (:func:`_path`), and whether the bin at f0 could be window leakage of a
    stronger neighbour (``leak``)."""
    ks = [0] + [k for j in range(1, k_max + 1) for k in (-j, j)
                if 3 * fr.df < f0_hz + k * fr.fr < 0.5 * fr.fs - 3 * fr.df]
    still = [k for k in ks if abs(k) * (fr.fr_hi - fr.fr_lo) <= fr.df]
    got = dict(zip(still, _fft_paths(fr, f0_hz, still)))
    got.update({k: _path(fr, f0_hz, k) for k in ks if k not in got})
    i = int(round(f0_hz / fr.df))
    top = i - 1 + int(np.argmax(fr.amp[i - 1: i + 2]))
    return {"line": got[0], "leak": _leakage(fr, top), "sb": {k: got[k] for k in ks if k}}


def _fft_paths(fr: _Frame, f0_hz: float, ks) -> list[tuple[float, float, float, tuple[float, float]]]:
    """:func:`_path` of the paths f0 + k·f_r that move less than a bin, all at once."""
    if not ks:
        return []
    f_c = f0_hz + np.asarray(ks, float) * fr.fr
    i = np.rint(f_c / fr.df).astype(int)
    three = np.stack([fr.amp[i - 1], fr.amp[i], fr.amp[i + 1]])
    j = i - 1 + three.argmax(axis=0)
    delta, a = dsp._refine(fr.amp, j, fr.window, len(fr.xw), len(fr.xw))
    lo = (f_c / fr.df).astype(int)
    snr = fr.snr
    return [(float((jj + d) * fr.df), float(aa), float(snr[jj]), (float(snr[b]), float(snr[b + 1])))
            for jj, d, aa, b in zip(j, delta, a, lo)]


def unknown_orders(fr: _Frame, known: np.ndarray, t_snr: float) -> np.ndarray:
    """Speed-locked lines at orders nobody configured, read where the window sweeps them by 2
    bins or more: local maxima of the order spectrum over ``t_snr`` times the floor, not
    leakage, larger there than anywhere on their sweep (and as far again) in the frequency
    spectrum (sharper in the order domain: they follow speed) while their sweep shows there
    as a plateau of their power, off the ``known`` orders. None in a window too steady to
    tell."""
    sweep = fr.fr_hi - fr.fr_lo
    o_min = 2.0 * fr.df / sweep if sweep > 0 else math.inf
    o_max = (0.5 * fr.fs - 3 * fr.df) / fr.fr_hi
    if o_min >= o_max:
        return np.zeros(0)
    grid, amp = fr.order_spectrum
    step = grid[1]
    i0, i1 = max(int(o_min / step), 1), min(int(o_max / step), len(amp) - 2)
    if i1 <= i0:
        return np.zeros(0)
    idx = np.arange(i0, i1)
    floor = np.interp(grid[idx] * fr.fr / fr.df, np.arange(len(fr.floor)), fr.floor)
    seg = amp[i0 - 1:i1 + 1]
    peak = (seg[1:-1] >= seg[:-2]) & (seg[1:-1] >= seg[2:]) & (amp[idx].astype(float) ** 2 > t_snr * floor)
    cand = idx[peak]
    if cand.size == 0:
        return np.zeros(0)
    cand = cand[~leakage_at(amp, cand)]
    if known.size:
        near = np.abs(grid[cand][:, None] - known[None, :]).min(axis=1) <= 1.5 * step
        cand = cand[~near]
    out = []
    for k in cand:
        o = grid[k]
        # a fixed line within its sweep (and as far again: the smear of a fixed line in the
        # order domain ripples that far) larger than it would explain it
        reach = o * sweep + 3 * fr.df
        a0, a1 = int((o * fr.fr_lo - reach) / fr.df), int((o * fr.fr_hi + reach) / fr.df) + 1
        if amp[k] <= fr.amp[max(a0, 0):a1].max(initial=0.0):
            continue
        # and its sweep must show in the frequency spectrum: a plateau of its power spread
        # over the bins it crossed (a ripple of some other line's smear has none)
        b0, b1 = int(o * fr.fr_lo / fr.df), int(o * fr.fr_hi / fr.df) + 1
        plateau = float(np.mean(fr.amp[b0:b1].astype(float) ** 2)) if b1 > b0 else 0.0
        if plateau >= max(0.25 * float(amp[k]) ** 2 / max(b1 - b0, 1), 2.0 * float(fr.floor[b0])):
            out.append(o)
    return np.array(out, float)
