"""Rotating-machinery signal processing: pure functions on arrays (numpy/scipy, no I/O).

Conventions (as scipy.signal): ``x, fs`` first, options keyword-only, plain tuples or
NamedTuples back, a ``ValueError`` naming the parameter. Units: seconds, Hz, radians; rpm
only where a name says so. Amplitudes are **peak** values in the units of ``x`` (a 2 V peak
sine reads 2 V), corrected for the window's coherent gain.

Speed comes in as a shaft angle ``angle_rad`` per sample (from the keyphasor with
:func:`shaft_angle`, or from a speed signal with :func:`angle_from_rpm`); order n at sample
i has phase ``n * angle_rad[i]``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
from scipy import fft as sfft
from scipy import signal
from scipy.interpolate import CubicSpline

TWO_PI = 2.0 * np.pi


class Spectrum(NamedTuple):
    """One-sided amplitude spectrum. ``amplitude`` in peak units of x at frequencies ``f``
    (Hz); ``df_hz`` the bin spacing; ``enbw_hz`` the window's equivalent noise bandwidth
    (the resolution a noise floor is measured in: 1.5 bins for Hann, 3.77 for flat-top)."""
    f: np.ndarray
    amplitude: np.ndarray
    df_hz: float
    enbw_hz: float
    window: str | tuple
    nperseg: int
    nfft: int


class Peak(NamedTuple):
    """A spectral line: frequency (Hz) and peak amplitude (units of x), sub-bin estimated."""
    freq_hz: float
    amplitude: float


# ---------------------------------------------------------------- checks

def _signal(x, name: str = "x") -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or a.size < 8:
        raise ValueError(f"{name} must be a 1-D array of at least 8 samples (got shape {a.shape})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} has NaN or infinite samples")
    return a


def _positive(v: float, name: str) -> float:
    v = float(v)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be > 0 (got {v})")
    return v


def _angle(angle_rad, n: int) -> np.ndarray:
    a = np.asarray(angle_rad, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"angle_rad must have one value per sample ({n}), got shape {a.shape}")
    return a


# ---------------------------------------------------------------- windows and kernels

@functools.lru_cache(maxsize=64)
def window_values(window: str | tuple, n: int) -> np.ndarray:
    """The DFT-even window of length n (``scipy.signal.get_window``), read-only."""
    try:
        w = signal.get_window(window, n, fftbins=True)
    except (ValueError, TypeError) as e:
        raise ValueError(f"window: {e}") from None
    w.setflags(write=False)
    return w


@functools.lru_cache(maxsize=64)
def enbw_bins(window: str | tuple, n: int) -> float:
    """Equivalent noise bandwidth in bins: n Σw² / (Σw)² (1.5 for Hann)."""
    w = window_values(window, n)
    return float(n * np.sum(w * w) / np.sum(w) ** 2)


@functools.lru_cache(maxsize=64)
def _kernel(window: str | tuple, n: int, nfft: int):
    """Normalised window kernel |W(δ)|/W(0) for δ in FFT bins on [0, 1], and the ratio
    r(δ) = |W(1−δ)|/|W(δ)| of the two bins around a line at δ ∈ [0, ½] (monotone)."""
    m = min(n, 1024)                      # the kernel shape in bins barely depends on n
    w = window_values(window, m)
    d = np.linspace(0.0, 1.0, 1025)
    u = d * n / nfft                      # in natural bins of the window
    k = np.abs(np.exp(-2j * np.pi * np.outer(u, np.arange(m)) / m) @ w) / w.sum()
    half = d <= 0.5
    ratio = k[::-1][half] / k[half]
    return d, k, d[half], ratio


def _refine(amp: np.ndarray, idx: np.ndarray, window, n: int, nfft: int):
    """Sub-bin offset (bins) and corrected amplitude of the lines whose largest bin is idx."""
    idx = np.clip(np.asarray(idx), 1, len(amp) - 2)
    a, b, c = amp[idx - 1], amp[idx], amp[idx + 1]
    d, k, dh, ratio = _kernel(window, n, nfft)
    right = c >= a
    r = np.where(right, c, a) / np.maximum(b, np.finfo(float).tiny)
    delta = np.interp(r, ratio, dh)                  # r outside the table: clipped to [0, ½]
    gain = np.interp(delta, d, k)
    return np.where(right, delta, -delta), b / gain


# ---------------------------------------------------------------- spectra

def amplitude_spectrum(x, fs: float, *, window: str | tuple = "hann", nfft: int | None = None,
                       detrend: bool = True) -> Spectrum:
    """One-sided amplitude spectrum of x (peak units), window gain corrected.

    A sine of amplitude A exactly on a bin reads A; between bins it reads A times the
    window's scalloping (Hann −1.42 dB at worst, flat-top < 0.01 dB) unless refined with
    :func:`spectral_peak`. Resolution: bins of fs/nfft Hz, noise bandwidth ``enbw_hz``.
    """
    x = _signal(x)
    fs = _positive(fs, "fs")
    n = len(x)
    nfft = n if nfft is None else int(nfft)
    if nfft < n:
        raise ValueError(f"nfft must be >= len(x) = {n} (got {nfft})")
    w = window_values(window, n)
    xd = x - x.mean() if detrend else x
    amp = np.abs(sfft.rfft(xd * w, nfft)) * (2.0 / w.sum())
    amp[0] *= 0.5
    if nfft % 2 == 0:
        amp[-1] *= 0.5
    f = np.arange(len(amp)) * (fs / nfft)
    return Spectrum(f, amp, fs / nfft, enbw_bins(window, n) * fs / n, window, n, nfft)


def spectral_peak(spec: Spectrum, lo_hz: float, hi_hz: float) -> Peak:
    """The largest line of ``spec`` between lo_hz and hi_hz, frequency and amplitude
    interpolated between bins from the window's kernel (exact for one clean sine)."""
    f, amp = spec.f, spec.amplitude
    i = np.nonzero((f >= lo_hz) & (f <= hi_hz))[0]
    i = i[(i > 0) & (i < len(f) - 1)]
    if i.size == 0:
        raise ValueError(f"no bins between lo_hz={lo_hz} and hi_hz={hi_hz}")
    k = i[np.argmax(amp[i])]
    delta, a = _refine(amp, np.array([k]), spec.window, spec.nperseg, spec.nfft)
    return Peak(float((k + delta[0]) * spec.df_hz), float(a[0]))


def waterfall(x, fs: float, *, window: str | tuple = "hann", nperseg: int,
              noverlap: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Short-time amplitude spectra (peak units): times of segment centres (s), frequencies
    (Hz) and amplitudes, shape (len(t), len(f)). Resolution fs/nperseg Hz."""
    x = _signal(x)
    fs = _positive(fs, "fs")
    nperseg = int(nperseg)
    if not 8 <= nperseg <= len(x):
        raise ValueError(f"nperseg must be in [8, len(x)={len(x)}] (got {nperseg})")
    noverlap = nperseg // 2 if noverlap is None else int(noverlap)
    if not 0 <= noverlap < nperseg:
        raise ValueError(f"noverlap must be in [0, nperseg) (got {noverlap})")
    hop = nperseg - noverlap
    w = window_values(window, nperseg)
    frames = np.lib.stride_tricks.sliding_window_view(x, nperseg)[::hop]
    frames = frames - frames.mean(axis=1, keepdims=True)
    amp = np.abs(sfft.rfft(frames * w, axis=1, workers=-1)) * (2.0 / w.sum())
    amp[:, 0] *= 0.5
    t = (np.arange(len(frames)) * hop + nperseg / 2) / fs
    return t, np.arange(amp.shape[1]) * (fs / nperseg), amp


def rpm_frequency_map(x, fs: float, rpm, *, window: str | tuple = "hann", nperseg: int,
                      noverlap: int | None = None, rpm_step: float = 50.0
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Waterfall against speed: segments binned by their mean rpm (bins of ``rpm_step``),
    peak-hold amplitude per bin. Returns rpm bin centres, frequencies (Hz), amplitudes
    (len(rpm), len(f)); empty rpm bins are left out."""
    x = _signal(x)
    rpm = np.asarray(rpm, float)
    if rpm.shape != x.shape:
        raise ValueError(f"rpm must have one value per sample ({len(x)}), got shape {rpm.shape}")
    _positive(rpm_step, "rpm_step")
    t, f, amp = waterfall(x, fs, window=window, nperseg=nperseg, noverlap=noverlap)
    hop = nperseg - (nperseg // 2 if noverlap is None else int(noverlap))
    seg_rpm = np.lib.stride_tricks.sliding_window_view(rpm, nperseg)[::hop].mean(axis=1)
    b = np.round(seg_rpm / rpm_step).astype(int)
    keys = np.unique(b)
    out = np.array([amp[b == k].max(axis=0) for k in keys])
    return keys * rpm_step, f, out


# ---------------------------------------------------------------- speed from the keyphasor

def tach_pulses(tach, fs: float, *, level: float | None = None) -> np.ndarray:
    """Times (s) of the rising edges of a once-per-rev tach signal, linearly interpolated
    between samples; ``level`` defaults to the mid-point of the signal's range. A hysteresis
    of 10 % of the range keeps noise on an edge from making two pulses."""
    v = _signal(tach, "tach")
    fs = _positive(fs, "fs")
    lo_v, hi_v = np.percentile(v, [1, 99])
    level = 0.5 * (lo_v + hi_v) if level is None else float(level)
    hyst = 0.1 * (hi_v - lo_v)
    above = v > level + hyst / 2
    below = v < level - hyst / 2
    # state machine on the armed/fired levels, vectorised: last definite state before i
    state = np.where(above, 1, np.where(below, -1, 0))
    idx = np.nonzero(state)[0]
    if idx.size < 2:
        return np.zeros(0)
    s = state[idx]
    rise = idx[1:][(s[1:] == 1) & (s[:-1] == -1)]
    # the crossing of `level` just before each rise
    out = []
    for i in rise:
        j = i
        while j > 0 and v[j - 1] > level:
            j -= 1
        j = max(j, 1)
        v0, v1 = v[j - 1], v[j]
        frac = (level - v0) / (v1 - v0) if v1 != v0 else 0.0
        out.append((j - 1 + frac) / fs)
    return np.asarray(out)


def clean_pulses(pulse_times_s, *, tolerance: float = 0.3) -> np.ndarray:
    """Pulse times with missed pulses filled in and doubled pulses removed.

    Each interval is compared with the median of its neighbours' (±4 intervals): an
    interval near m times the median (m ≥ 2, within ``tolerance``) gets m − 1 pulses spaced
    evenly; a pulse splitting an interval into two parts that add up to the median is
    dropped. Works during ramps as long as the speed changes little over ~9 revolutions.
    """
    p = np.asarray(pulse_times_s, float)
    if p.ndim != 1 or np.any(np.diff(p) <= 0):
        raise ValueError("pulse_times_s must be a 1-D increasing array of times (s)")
    if len(p) < 4:
        return p.copy()
    for _ in range(3):
        d = np.diff(p)
        ref = _running_median(d, 9)
        r = d / ref
        # doubled: two short intervals in a row that add up to one
        short = r < 1 - tolerance
        drop = np.zeros(len(p), bool)
        i = 0
        while i < len(d) - 1:
            if short[i] and short[i + 1] and abs(r[i] + r[i + 1] - 1) < tolerance:
                drop[i + 1] = True
                i += 2
            else:
                i += 1
        p = p[~drop]
        d = np.diff(p)
        ref = _running_median(d, 9)
        m = np.round(d / ref).astype(int)
        ok = np.abs(d / ref - m) < tolerance
        fill = np.nonzero((m >= 2) & ok)[0]
        if not drop.any() and fill.size == 0:
            break
        extra = [p[i] + d[i] * np.arange(1, m[i]) / m[i] for i in fill]
        p = np.sort(np.concatenate([p, *extra])) if extra else p
    return p


def _running_median(v: np.ndarray, width: int) -> np.ndarray:
    from scipy.ndimage import median_filter

    return median_filter(v, size=min(width, len(v)), mode="nearest")


def tach_to_rpm(pulse_times_s, t_s, *, pulses_per_rev: int = 1) -> np.ndarray:
    """Speed (rpm) at times t_s from keyphasor pulse times (cleaned with
    :func:`clean_pulses`): 60 / interval, placed at the interval's middle, interpolated."""
    p = clean_pulses(pulse_times_s)
    if len(p) < 2:
        raise ValueError("pulse_times_s needs at least two pulses")
    mid = 0.5 * (p[1:] + p[:-1])
    rpm = 60.0 / (np.diff(p) * pulses_per_rev)
    return np.interp(np.asarray(t_s, float), mid, rpm)


def shaft_angle(pulse_times_s, t_s, *, pulses_per_rev: int = 1) -> np.ndarray:
    """Shaft angle (rad) at times t_s: 2π per revolution, 0 at the first keyphasor pulse,
    interpolated between pulses (piecewise-cubic, so the speed is continuous) and
    extrapolated at the ends at the speed of the nearest revolution."""
    p = clean_pulses(pulse_times_s)
    if len(p) < 2:
        raise ValueError("pulse_times_s needs at least two pulses")
    ang = TWO_PI * np.arange(len(p)) / pulses_per_rev
    t = np.asarray(t_s, float)
    if len(p) >= 4:
        out = CubicSpline(p, ang, extrapolate=False)(t)
    else:
        out = np.interp(t, p, ang)
    lo, hi = t < p[0], t > p[-1]
    out[lo] = ang[0] - (p[0] - t[lo]) * (ang[1] - ang[0]) / (p[1] - p[0])
    out[hi] = ang[-1] + (t[hi] - p[-1]) * (ang[-1] - ang[-2]) / (p[-1] - p[-2])
    return out


def angle_from_rpm(rpm, fs: float) -> np.ndarray:
    """Shaft angle (rad) from a speed signal sampled at fs: trapezoidal integral, 0 at the
    first sample."""
    r = np.asarray(rpm)
    fs = _positive(fs, "fs")
    out = np.cumsum(r, dtype=np.float64)      # trapezoid: S_i − (r_0 + r_i)/2
    out -= 0.5 * float(r[0])
    out -= 0.5 * r
    out *= TWO_PI / (60.0 * fs)
    return out


def speed_and_angle(t_s, fs: float, rpm=None, keyphasor_s=None) -> tuple[np.ndarray, np.ndarray]:
    """Shaft frequency (Hz) and angle (rad) at the sample times ``t_s`` (s, the keyphasor's
    clock): the one rule of the offline analysis, the campaign detectors and the live
    analyser. From the keyphasor when its pulses cover the record (a pulse within one
    revolution of either end; the angle then counts from the pulses), else from the speed
    signal ``rpm`` per sample (its integral, 0 at the first sample); with no speed signal,
    from whatever pulses there are."""
    t = np.asarray(t_s, float)
    kp = None if keyphasor_s is None else np.asarray(keyphasor_s, float).reshape(-1)
    if kp is not None and len(kp) >= 2:
        rev = float(np.median(np.diff(kp)))
        if rpm is None or (len(t) and kp[0] <= t[0] + rev and kp[-1] >= t[-1] - rev):
            return tach_to_rpm(kp, t) / 60.0, shaft_angle(kp, t)
    if rpm is None:
        raise ValueError("speed_and_angle: no speed signal and fewer than two keyphasor pulses")
    return np.asarray(rpm, np.float32) / np.float32(60.0), angle_from_rpm(rpm, fs)


# ---------------------------------------------------------------- orders

def order_track(x, fs: float, angle_rad, *, samples_per_rev: int = 64
                ) -> tuple[np.ndarray, np.ndarray]:
    """Computed order tracking: x resampled at equal shaft-angle steps (cubic spline in
    time). Returns the angle grid in revolutions and the resampled signal; whole
    revolutions only. Orders above samples_per_rev/2 alias: low-pass x first if needed."""
    x = _signal(x)
    fs = _positive(fs, "fs")
    a = _angle(angle_rad, len(x))
    if np.any(np.diff(a) <= 0):
        raise ValueError("angle_rad must increase (the shaft must turn)")
    revs = a / TWO_PI
    grid = np.arange(np.ceil(revs[0]), np.floor(revs[-1]), 1.0 / samples_per_rev)
    if grid.size < 2 * samples_per_rev:
        raise ValueError("x spans fewer than 2 revolutions")
    t = np.arange(len(x)) / fs
    t_grid = np.interp(grid, revs, t)
    return grid, CubicSpline(t, x)(t_grid)


def order_spectrum(x, fs: float, angle_rad, *, samples_per_rev: int = 64,
                   window: str | tuple = "hann") -> tuple[np.ndarray, np.ndarray]:
    """Amplitude (peak units) against order from the angle-resampled signal: orders in
    steps of 1/revolutions, up to samples_per_rev/2."""
    _, xr = order_track(x, fs, angle_rad, samples_per_rev=samples_per_rev)
    sp = amplitude_spectrum(xr, float(samples_per_rev), window=window)
    return sp.f, sp.amplitude


def rpm_order_map(x, fs: float, angle_rad, *, revs_per_seg: int = 32, samples_per_rev: int = 64,
                  window: str | tuple = "hann") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Order spectra of consecutive blocks of ``revs_per_seg`` revolutions (no overlap):
    mean rpm of each block, orders, amplitudes (len(rpm), len(orders))."""
    x = _signal(x)
    a = _angle(angle_rad, len(x))
    grid, xr = order_track(x, fs, a, samples_per_rev=samples_per_rev)
    t = np.arange(len(x)) / fs
    t_grid = np.interp(grid * TWO_PI, a, t)
    seg = revs_per_seg * samples_per_rev
    nseg = len(xr) // seg
    if nseg < 1:
        raise ValueError(f"x spans fewer than revs_per_seg={revs_per_seg} revolutions")
    w = window_values(window, seg)
    blocks = xr[: nseg * seg].reshape(nseg, seg)
    blocks = blocks - blocks.mean(axis=1, keepdims=True)
    amp = np.abs(sfft.rfft(blocks * w, axis=1)) * (2.0 / w.sum())
    tb = t_grid[: nseg * seg].reshape(nseg, seg)
    rpm = 60.0 * revs_per_seg / (tb[:, -1] - tb[:, 0] + (tb[:, 1] - tb[:, 0]))
    return rpm, np.arange(amp.shape[1]) / revs_per_seg, amp


def order_vector(x, angle_rad, order: float = 1.0, *, window: str | tuple = "hann") -> complex:
    """Complex amplitude c of ``order`` over the record: x ≈ |c| cos(order·θ + arg c).

    A windowed DFT along the shaft angle instead of time (a chirp-matched filter), exact
    for a speed-locked component during a ramp. Phase lag (keyphasor convention, degrees
    from the reference mark to the positive peak) is −arg c."""
    x = _signal(x)
    a = _angle(angle_rad, len(x))
    w = window_values(window, len(x))
    return complex(2.0 * (w * (x - x.mean()) * np.exp(-1j * order * a)).sum() / w.sum())


def order_vectors(x, fs: float, angle_rad, *, order: float = 1.0, revs: int = 8,
                  window: str | tuple = "hann"
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Filtered vectors (Bode and polar data): for consecutive blocks of ``revs``
    revolutions, the time (s, block centre), speed (rpm), amplitude (peak units of x) and
    phase lag (degrees, 0–360) of ``order``."""
    x = _signal(x)
    fs = _positive(fs, "fs")
    a = _angle(angle_rad, len(x))
    rev = np.floor((a - a[0]) / (TWO_PI * revs)).astype(int)
    edges = np.searchsorted(rev, np.arange(rev[-1] + 1))
    t_out, rpm, amp, ph = [], [], [], []
    for i0, i1 in zip(edges[:-1], edges[1:]):
        if i1 - i0 < 16:
            continue
        c = order_vector(x[i0:i1], a[i0:i1], order, window=window)
        t_out.append(0.5 * (i0 + i1 - 1) / fs)
        rpm.append(60.0 * fs * (a[i1 - 1] - a[i0]) / (TWO_PI * (i1 - 1 - i0)))
        amp.append(abs(c))
        ph.append(np.degrees(-np.angle(c)) % 360.0)
    return np.array(t_out), np.array(rpm), np.array(amp), np.array(ph)


def order_filter(x, fs: float, angle_rad, *, order: float = 1.0, bandwidth_hz: float | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Tracking filter: the ``order`` component of x as a signal, and its complex envelope
    c(t) (x_n(t) = Re(c(t)·e^{j·order·θ(t)})). Demodulation along the shaft angle and a
    zero-phase 4th-order low-pass of ``bandwidth_hz`` (default a quarter of the lowest
    shaft speed). The 1X orbit of a probe pair is (order_filter(v)[0], order_filter(h)[0])."""
    x = _signal(x)
    fs = _positive(fs, "fs")
    a = _angle(angle_rad, len(x))
    if bandwidth_hz is None:
        f_r = np.gradient(a) * fs / TWO_PI
        bandwidth_hz = 0.25 * max(float(np.min(f_r)), 1e-3) * min(1.0, abs(order) or 1.0)
    bw = _positive(bandwidth_hz, "bandwidth_hz")
    if bw >= 0.5 * fs:
        raise ValueError(f"bandwidth_hz must be < fs/2 (got {bw})")
    base = np.exp(1j * order * a)
    sos = signal.butter(4, bw, fs=fs, output="sos")
    demod = 2.0 * (x - x.mean()) * np.conj(base)
    c = signal.sosfiltfilt(sos, demod.real) + 1j * signal.sosfiltfilt(sos, demod.imag)
    return np.real(c * base), c


def filtered_orbit(x_v, x_h, fs: float, angle_rad, *, order: float = 1.0,
                   bandwidth_hz: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ``order``-filtered orbit of a probe pair (:func:`order_filter` of both): the 1X
    ellipse without the rest. The raw orbit is the pair itself over whole revolutions."""
    return (order_filter(x_v, fs, angle_rad, order=order, bandwidth_hz=bandwidth_hz)[0],
            order_filter(x_h, fs, angle_rad, order=order, bandwidth_hz=bandwidth_hz)[0])


def full_spectrum(x_lead, x_lag, fs: float, *, window: str | tuple = "hann"
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full spectrum of an orthogonal probe pair: frequencies (Hz, ≥ 0), forward and
    reverse precession amplitudes (peak units).

    The rotor turns from the ``x_lead`` probe towards the ``x_lag`` probe (on this rig:
    y vertical then z horizontal). A forward circular orbit of radius R reads R forward,
    0 reverse; a straight-line vibration of amplitude A reads A/2 both ways. Forward
    versus reverse at a line tells forward from backward whirl: the classic test for
    non-synchronous whirl."""
    a = _signal(x_lead, "x_lead")
    b = _signal(x_lag, "x_lag")
    if a.shape != b.shape:
        raise ValueError(f"x_lead and x_lag must have the same length ({len(a)} != {len(b)})")
    fs = _positive(fs, "fs")
    n = len(a)
    w = window_values(window, n)
    z = (a - a.mean()) + 1j * (b - b.mean())
    Z = np.abs(sfft.fft(z * w)) / w.sum()
    m = n // 2
    f = np.arange(m + 1) * fs / n
    k = np.arange(m + 1)
    return f, Z[k], Z[(-k) % n]


# ---------------------------------------------------------------- envelope (demodulation)

def envelope_spectrum(x, fs: float, *, band_hz: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies (Hz) and amplitude spectrum (Hann, peak units of x) of the Hilbert
    envelope of x band-passed to ``band_hz`` (4th-order Butterworth, zero phase): the
    bearing analyst's envelope spectrum, where a defect's impacts show at its pass
    frequency whatever resonance they ring."""
    x = _signal(x)
    lo, hi = float(band_hz[0]), float(band_hz[1])
    if not 0 < lo < hi < 0.5 * fs:
        raise ValueError(f"band_hz must be 0 < lo < hi < fs/2 (got {band_hz})")
    sos = signal.butter(4, [lo, hi], btype="bandpass", fs=fs, output="sos")
    e = np.abs(signal.hilbert(signal.sosfiltfilt(sos, x - x.mean())))
    e = e - e.mean()
    w = np.hanning(len(e))
    return np.fft.rfftfreq(len(e), 1.0 / fs), np.abs(np.fft.rfft(e * w)) * (2.0 / w.sum())
