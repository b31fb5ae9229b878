"""One window of one channel prepared once for the line detector (rig.diagnostics.detect): its
spectrum and floor, the speed and shaft-angle phasors, the speed-locked orders present, and
the false-alarm thresholds (the rule: rig.diagnostics.detect)."""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import fft as sfft
from scipy.special import gammainccinv, gammaln

from rig.diagnostics import dsp


TWO_PI = 2.0 * np.pi
SWEPT_BINS = 8.0        # a window whose 2X sweeps more bins than this gets its floor between the orders


@dataclass(frozen=True)
class DetectParams:
    """Options of the detector (frequencies in Hz)."""
    band_hz: tuple[float, float | None] = (10.0, None)  # f_M search band; None: 0.45·fs
    pfa: float = 1e-3              # P(noise-only window reports a line), per window
    pfa_sideband: float = 1e-3     # per sideband test
    k_max: int = 3                 # sidebands f_M ± k·f_r, k = 1..k_max
    locked_orders: tuple[float, ...] = ()   # other speed-locked orders (× f_r), e.g. roller pass
    locked_combinations: int = 3   # families m + j·o (|j| ≤ this) and j·o ± m (j ≤ 10, |m| ≤ this)
    window: str = "hann"
    floor_bins: int = 128          # bins per noise-floor block
    tol_bins: float = 1.0          # a line this close (bins) to a locked line is that line
    dynamic_range_db: float = 100.0  # floor no lower than this below the largest line

    def __post_init__(self):
        lo, hi = self.band_hz
        if not (math.isfinite(lo) and lo >= 0 and (hi is None or (math.isfinite(hi) and hi > lo))):
            raise ValueError(f"band_hz must be (lo, hi) with 0 <= lo < hi (got {self.band_hz})")
        for name in ("pfa", "pfa_sideband"):
            v = getattr(self, name)
            if not 0 < v < 1:
                raise ValueError(f"{name} must be in (0, 1) (got {v})")
        if not 1 <= self.k_max <= 10:
            raise ValueError(f"k_max must be in 1..10 (got {self.k_max})")
        if any(not (math.isfinite(o) and o > 0) for o in self.locked_orders):
            raise ValueError(f"locked_orders must be > 0 (got {self.locked_orders})")
        if self.floor_bins < 16:
            raise ValueError(f"floor_bins must be >= 16 (got {self.floor_bins})")
        for name in ("tol_bins", "dynamic_range_db"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0 (got {getattr(self, name)})")

    def as_dict(self) -> dict:
        return asdict(self)


class _Frame:
    """One window prepared once: spectrum, floor, speed, shaft-angle phasors."""

    def __init__(self, x, fs: float, f_r, angle_rad, p: DetectParams):
        x = dsp._signal(x)
        self.fs = fs = dsp._positive(fs, "fs")
        n = len(x)
        fr_arr = np.asarray(f_r, float)
        if fr_arr.ndim == 0:
            fr_arr = np.full(n, float(fr_arr))
        if fr_arr.shape != (n,):
            raise ValueError(f"f_r must be a number or one value per sample ({n}), got shape {fr_arr.shape}")
        self.fr_lo, self.fr_hi = float(fr_arr.min()), float(fr_arr.max())
        if not (math.isfinite(self.fr_hi) and self.fr_lo > 0):
            raise ValueError("f_r must be > 0 Hz (the shaft must turn)")
        self.t = _time_axis(n, fs)
        if angle_rad is None:
            angle = np.concatenate([[0.0], np.cumsum(0.5 * (fr_arr[1:] + fr_arr[:-1]))]) * (TWO_PI / fs)
        else:
            angle = dsp._angle(angle_rad, n)
        self.angle = angle
        self.fr = float((angle[-1] - angle[0]) / (TWO_PI * (n - 1) / fs))   # mean (Hz)
        self.window = p.window
        w = _window32(p.window, n)
        self.sw = float(w.sum(dtype=np.float64))
        # single precision from here: a 100 dB dynamic range needs no more, and it halves the
        # cost of the FFT and of every pass over the window
        self.x = (x - x.mean()).astype(np.float32)
        self.xw = self.x * w
        self.amp = np.abs(sfft.rfft(self.xw)) * np.float32(2.0 / self.sw)
        power = self.amp * self.amp
        self.df = fs / n
        # a recording's dynamic range: noise-free data (a simulator's) gets a floor too
        least = np.float32(power[2:].max(initial=0.0) * 10.0 ** (-p.dynamic_range_db / 10.0))
        self.floor = np.maximum(_floor(power, p.floor_bins), least)
        self.snr = power / self.floor
        self.orders = _locked(p.locked_orders, p.locked_combinations, int(0.5 * fs / self.fr_lo) + 2)
        half = p.tol_bins * self.df
        self.zones = (self.orders * self.fr_lo - half, self.orders * self.fr_hi + half)
        self._memo: dict = {}
        if 2.0 * (self.fr_hi - self.fr_lo) > SWEPT_BINS * self.df:
            # a fast sweep smears each order into a plateau as wide as its sweep; those of
            # the orders present are lines, not noise: the floor is taken between them
            t = threshold(3, p.pfa_sideband, p.floor_bins, dsp.enbw_bins(p.window, n))
            act = active_orders(self, self.orders, t)
            if act.size:
                swept = _in_zones(self.freqs, (act * self.fr_lo - half, act * self.fr_hi + half))
                self.floor = np.maximum(_floor(power, p.floor_bins, exclude=swept), least)
                self.snr = power / self.floor

    @functools.cached_property
    def e1(self) -> np.ndarray:
        """e^{-jθ}: the order phasor."""
        return _phasor(self.angle)

    @functools.cached_property
    def freqs(self) -> np.ndarray:
        return np.arange(len(self.amp)) * self.df

    @functools.cached_property
    def locked_mask(self) -> np.ndarray:
        """Bins inside a speed-locked zone."""
        return _in_zones(self.freqs, self.zones)

    def slow(self, f_hz):
        """Does a fixed line at f_hz move less than 2 bins against the orders in this window?
        Then it is as sharp in the order domain as a speed-locked line there, and the two
        cannot be told apart within the window."""
        return np.asarray(f_hz) * (self.fr_hi - self.fr_lo) < 2.0 * self.df * self.fr

    @functools.cached_property
    def e_half_bin(self) -> np.ndarray:
        """e^{-jπ·df·t}: a shift of half a bin."""
        return _tone(0.5 * self.df, len(self.t), self.fs)

    @functools.cached_property
    def order_spectrum(self) -> tuple[np.ndarray, np.ndarray]:
        """Orders and amplitudes of the window resampled at equal shaft-angle steps."""
        n = len(self.xw)
        grid = np.linspace(self.angle[0], self.angle[-1], n)
        xr = np.interp(grid, self.angle, self.x)
        w = dsp.window_values(self.window, n)
        amp = np.abs(sfft.rfft((xr - xr.mean()) * w)) * (2.0 / w.sum())
        revs = (self.angle[-1] - self.angle[0]) / TWO_PI
        return np.arange(len(amp)) / revs, amp

    def order_phasor(self, k: int) -> np.ndarray:
        """e^{-jkθ} (conjugate powers for k < 0)."""
        key = ("k", k)
        if key not in self._memo:
            if k == 0:
                v = np.ones_like(self.e1)
            elif k < 0:
                v = np.conj(self.order_phasor(-k))
            else:
                v = self.e1 if k == 1 else self.order_phasor(k - 1) * self.e1
            self._memo[key] = v
        return self._memo[key]

    def line_phasor(self, f_hz: float) -> np.ndarray:
        """xw·e^{-j2πft}: the window demodulated at a fixed frequency."""
        key = ("f", f_hz)
        if key not in self._memo:
            self._memo[key] = self.xw * _tone(f_hz, len(self.t), self.fs)
        return self._memo[key]


def _phasor(angle: np.ndarray) -> np.ndarray:
    """e^{-jθ}, single precision: the angle relative to the window start in float32 (an
    error of ~1e-7 of it; float32 trig is vectorised, float64 trig is ten times slower)."""
    a = (angle - angle[0]).astype(np.float32)
    out = np.empty(len(a), np.complex64)
    np.cos(a, out=out.real)
    np.sin(a, out=out.imag)
    np.negative(out.imag, out=out.imag)
    out *= np.complex64(np.exp(-1j * angle[0]))
    return out


def _tone(f_hz: float, n: int, fs: float) -> np.ndarray:
    """e^{-j2πf·i/fs}, i < n, as an outer product of two short exponentials (exact to
    rounding, without n transcendental calls)."""
    m = int(math.ceil(math.sqrt(n)))
    w = -TWO_PI * f_hz / fs
    tone = np.outer(np.exp(1j * w * m * np.arange(m)), np.exp(1j * w * np.arange(m))).reshape(-1)[:n]
    return tone.astype(np.complex64)


@functools.lru_cache(maxsize=8)
def _window32(window: str, n: int) -> np.ndarray:
    w = dsp.window_values(window, n).astype(np.float32)
    w.setflags(write=False)
    return w


@functools.lru_cache(maxsize=8)
def _time_axis(n: int, fs: float) -> np.ndarray:
    t = np.arange(n) / fs
    t.setflags(write=False)
    return t


@functools.lru_cache(maxsize=256)
def _locked(locked_orders: tuple[float, ...], c: int, n_max: int) -> np.ndarray:
    """Speed-locked orders up to n_max: the integers, m + j·o (|j| ≤ c, every m) and the
    harmonics j·o ± m (c < j ≤ 10, |m| ≤ c) of each locked order o."""
    fam = [np.arange(1, n_max + 1, dtype=float)]
    for o in locked_orders:
        for j in range(1, c + 1):
            for s in (j, -j):
                v = np.arange(math.floor(-s * o), n_max - s * o + 1, dtype=float) + s * o
                fam.append(v[v > 0])
        for j in range(c + 1, 11):
            v = j * o + np.arange(-c, c + 1, dtype=float)
            fam.append(v[v > 0])
    out = np.unique(np.concatenate(fam))
    out.setflags(write=False)
    return out


def _floor(power: np.ndarray, bins: int, exclude: np.ndarray | None = None) -> np.ndarray:
    """Mean noise power per bin: the middle order statistic of blocks of ``bins`` bins
    (the median) / ln 2, interpolated between block centres. ``exclude``: bins left out of
    the medians (lines known to be there); a block with fewer than a quarter of its bins
    left takes its neighbours' values."""
    n = len(power)
    b = min(bins, n)
    k = b // 2
    nb = n // b
    starts = np.arange(nb) * b
    if nb * b < n:                               # the tail: the last b bins
        starts = np.append(starts, n - b)
    centres = starts + 0.5 * (b - 1)
    blocks = power[starts[:, None] + np.arange(b)]
    if exclude is None:
        med = np.partition(blocks, k, axis=1)[:, k]
    else:
        keep = ~exclude[starts[:, None] + np.arange(b)]
        srt = np.sort(np.where(keep, blocks, np.inf), axis=1)
        cnt = keep.sum(axis=1)
        ok = cnt >= b // 4
        med = srt[np.arange(len(starts)), np.maximum(cnt // 2, 0).clip(max=b - 1)]
        if not ok.any():
            return _floor(power, bins)
        med, centres = med[ok], centres[ok]
    med = np.maximum(med / math.log(2.0), np.finfo(float).tiny)
    return np.interp(np.arange(n), centres, med)


def _leakage(fr: _Frame, i: int, span: int = 40) -> bool:
    """Could bin i be window leakage of a stronger line within ±span bins? Hann: the
    kernel itself inside its main lobe, the sidelobe envelope 1/(π·δ·(δ² − 1)) beyond; a
    candidate less than twice what the neighbours can leak there is not a line. (Derived
    for the default Hann window; conservative for windows with lower sidelobes.)"""
    return leakage(fr.amp, i, span)


def leakage(amp: np.ndarray, i: int, span: int = 40) -> bool:
    """:func:`_leakage` on an amplitude spectrum (e.g. the root of an averaged power one)."""
    return bool(leakage_at(amp, np.array([i]), span)[0])


def leakage_at(amp: np.ndarray, idx, span: int = 40) -> np.ndarray:
    """:func:`leakage` of each bin of ``idx`` at once."""
    idx = np.asarray(idx, int)
    offs = idx[:, None] + np.arange(-span, span + 1)
    valid = (offs >= 1) & (offs <= len(amp) - 2)
    near = np.where(valid, amp[np.clip(offs, 0, len(amp) - 1)], 0.0)
    return np.max(near * _leak_envelope(span), axis=1) * 2.0 > amp[idx]


@functools.lru_cache(maxsize=4)
def _leak_envelope(span: int) -> np.ndarray:
    """What a line can leak d bins away, relative to it (Hann): ½ next to it, the sidelobe
    envelope 1/(π·d·(d² − 1)) beyond, 0 at d = 0."""
    d = np.abs(np.arange(-span, span + 1)).astype(float)
    with np.errstate(divide="ignore"):
        env = np.where(d >= 2.0, 1.0 / (np.pi * d * np.abs(d * d - 1.0)), 0.0)
    env[d == 1.0] = 0.5
    env.setflags(write=False)
    return env


def local_maxima(amp: np.ndarray) -> np.ndarray:
    """Bins not below either neighbour (the end bins never)."""
    peak = np.zeros(len(amp), bool)
    peak[1:-1] = (amp[1:-1] >= amp[:-2]) & (amp[1:-1] >= amp[2:])
    return peak


def _on_zone(f_hz: float, zones) -> bool:
    """Is the frequency inside a speed-locked zone?"""
    lo, hi = zones
    return bool(np.any((lo <= f_hz) & (f_hz <= hi)))


def _in_zones(f: np.ndarray, zones) -> np.ndarray:
    lo, hi = zones
    i0 = np.searchsorted(f, lo, "left")
    i1 = np.searchsorted(f, hi, "right")
    d = np.bincount(i0, minlength=len(f) + 1) - np.bincount(i1, minlength=len(f) + 1)
    return np.cumsum(d[:-1]) > 0


@functools.lru_cache(maxsize=1024)
def threshold(m: int, pfa: float, floor_bins: int, enbw_bins: float = 1.5) -> float:
    """Power ratio T over the estimated floor that one of m noise bins exceeds with
    probability pfa (union bound), with the floor's own scatter included.

    Bin power / mean ~ Exp(1). The floor is the median of a block: by Rényi's
    representation the k-th of b order statistics of Exp(1) is Σ_{i<k} E_i/(b − i), so
    P(P > T·X_(k)/ln 2) = Π_{i<k} (b − i)/(b − i + T/ln 2) exactly; b is the block size
    divided by the window's noise bandwidth (adjacent bins are correlated). Solved for
    log(pfa/m) on a tabulated log P(T)."""
    t, logp = _logp_table(min(max(int(floor_bins / enbw_bins), 4), 100_000))
    target = math.log(pfa / max(m, 1))
    if target < logp[-1]:
        raise ValueError(f"pfa={pfa} too small for {m} bins")
    return float(np.interp(-target, -logp, t))


@functools.lru_cache(maxsize=256)
def threshold_mean(k: int, m: float, pfa: float, floor_bins: int, enbw_bins: float = 1.5) -> float:
    """Power ratio T over the floor that the mean of k windows' SNRs at one frequency
    exceeds, for one of m such tests, with probability pfa: for a floor known exactly k
    times the mean is Gamma(k, 1) (each window's noise bin is Exp(1), independent from
    window to window); the floor's scatter is taken in as :func:`threshold` does for one
    window with a block k times as large (the k floors average). k = 1 is :func:`threshold`."""
    if k <= 1:
        return threshold(int(min(m, 1e300)), pfa, floor_bins, enbw_bins)
    q = min(pfa / max(m, 1.0), 0.5)
    gamma_t = float(gammainccinv(k, q)) / k
    exact = -math.log(q)
    return gamma_t * threshold(1, q, floor_bins * k, enbw_bins) / exact


@functools.lru_cache(maxsize=16)
def _logp_table(b: int) -> tuple[np.ndarray, np.ndarray]:
    """log P(bin > T·floor) for T on a grid (decreasing in T): the product in closed form,
    Γ(b+1)Γ(b−k+1+s) / (Γ(b−k+1)Γ(b+1+s)) with s = T/ln 2."""
    t = np.concatenate([np.linspace(0.0, 20.0, 4001), np.linspace(20.0, 200.0, 3601)[1:]])
    s = t / math.log(2.0)
    k = (b + 1) // 2
    logp = gammaln(b + 1) - gammaln(b - k + 1) - gammaln(b + 1 + s) + gammaln(b - k + 1 + s)
    return t, logp


def active_orders(fr: _Frame, orders: np.ndarray, t_snr: float) -> np.ndarray:
    """The speed-locked orders (of ``orders``) that stand out in this window: their line
    over ``t_snr`` times the floor, read in the order spectrum (the window resampled at
    equal shaft angles: a speed-locked line is sharp there however fast the speed sweeps)
    when the window's sweep moves some order by 2 bins or more, else in the FFT bins at
    o·f_r. Used to tell whether a speed-locked line that crosses f_M can be the line seen."""
    o = orders[(orders * fr.fr_lo > 3 * fr.df) & (orders * fr.fr_hi < 0.5 * fr.fs - 3 * fr.df)]
    if o.size == 0:
        return o
    floor = np.interp(o * fr.fr / fr.df, np.arange(len(fr.floor)), fr.floor)
    swept = o * (fr.fr_hi - fr.fr_lo) >= 2.0 * fr.df
    out = []
    for sel, (amp, idx) in ((~swept, (fr.amp, o * fr.fr / fr.df)),
                            (swept, (fr.order_spectrum[1], o / fr.order_spectrum[0][1]) if swept.any() else (None, None))):
        if not sel.any():
            continue
        i = np.clip(np.rint(idx[sel]).astype(int), 1, len(amp) - 2)
        three = np.stack([amp[i - 1], amp[i], amp[i + 1]])
        a = three.max(axis=0).astype(float)
        top = i - 1 + three.argmax(axis=0)
        hit = np.nonzero(a * a > t_snr * floor[sel])[0]
        # a skirt of a stronger line (leakage) is not the order's own line
        out += list(o[sel][hit[~leakage_at(amp, top[hit])]])
    return np.sort(np.array(out, float))
