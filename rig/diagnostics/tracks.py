"""Candidate lines tracked through a run's windows and classified by how their frequency
moves against speed (stator line, sideband, locked family, rotor whirl), and the Welch
average of the windows at steady speed; the numbers of the rule. The rules: rig.diagnostics.lines."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rig.diagnostics import detect, dsp, frame
from rig.diagnostics.detect import DetectParams


STATOR_SLOPE = 0.05     # Hz of line per Hz of shaft speed: a stator line moves less
TOL_BINS = 1.5          # frequencies this close (bins) are the same line
MAX_GAP = 4             # windows a track may miss (an order crossing, a weak window)
NEIGHBOURS = 5          # windows each side that tell whether a speed-locked line is present
AWAY_BINS = 3           # ... where it stands this far (bins, beyond TOL) from the path
STEADY_SPEED = 0.002    # relative speed change within which windows are averaged (Welch)
STEADY_RUN = 0.02       # a run whose speed stays within this (relative) is steady: f_M not confirmable
MAX_AVERAGE = 32        # the threshold of an average never falls below that of this many windows
MAX_CARRIERS = 8        # fixed lines measured in every window (pass 2), run-wide


# ---------------------------------------------------------------- tracks

@dataclass
class Track:
    """A line followed through windows: window indices, frequency (Hz), the window's mean
    shaft frequency (Hz), amplitude and SNR (power/floor) of each point."""
    j: list[int] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    f: list[float] = field(default_factory=list)
    f_r: list[float] = field(default_factory=list)
    amp: list[float] = field(default_factory=list)
    snr: list[float] = field(default_factory=list)
    averaged: bool = False            # a line of a steady average (Welch), not of windows

    def add(self, j: int, t: float, f: float, f_r: float, amp: float, snr: float) -> None:
        self.j.append(j)
        self.t.append(t)
        self.f.append(f)
        self.f_r.append(f_r)
        self.amp.append(amp)
        self.snr.append(snr)

    def predict(self, f_r_hz: float, df: float) -> tuple[float, float]:
        """Predicted frequency at shaft frequency ``f_r_hz`` and the gate round it: a new
        track may move by up to 1.1 Hz per Hz of f_r (a whirl, a sideband; a line that moves
        faster is sharper in the order domain and no candidate, unless it moves less than 2
        bins a window) and a bin; a longer one moves by its slope."""
        df_r = abs(f_r_hz - self.f_r[-1])
        if len(self.f) >= 2:
            x, y = self.f_r[-6:], self.f[-6:]
            mx, my = sum(x) / len(x), sum(y) / len(y)
            sxx = sum((a - mx) ** 2 for a in x)
            if sxx > 1e-18:
                b = sum((a - mx) * (c - my) for a, c in zip(x, y)) / sxx
                return self.f[-1] + b * (f_r_hz - self.f_r[-1]), TOL_BINS * df + (0.2 + 0.2 * abs(b)) * df_r
        return self.f[-1], (TOL_BINS + 1.0) * df + 1.1 * df_r


class Tracker:
    """Links each window's lines to the open tracks (the strongest line first, to the track
    whose prediction is nearest within its gate); a track closes after ``max_gap`` windows
    without a line."""

    def __init__(self, df_hz: float, *, max_gap: int = MAX_GAP):
        self.df = float(df_hz)
        self.max_gap = max_gap
        self.tracks: list[Track] = []
        self._open: list[int] = []

    def add(self, j: int, t: float, f_r_hz: float, lines: np.ndarray) -> list[int]:
        """Window j's lines ((n, 3): frequency, amplitude, SNR; strongest first): the index
        of the track each joined."""
        self._open = [i for i in self._open if j - self.tracks[i].j[-1] <= self.max_gap + 1]
        open_now = list(self._open)
        if open_now and len(lines):
            pred = np.array([self.tracks[i].predict(f_r_hz, self.df) for i in open_now])
            d = np.abs(lines[:, :1] - pred[None, :, 0])
            d[d > pred[None, :, 1]] = np.inf
        taken = np.zeros(len(open_now), bool)
        out = []
        for li, (f, a, s) in enumerate(lines):
            c = -1
            if open_now:
                row = np.where(taken, np.inf, d[li])
                c = int(np.argmin(row))
                c = c if np.isfinite(row[c]) else -1
            if c >= 0:
                taken[c] = True
                i = open_now[c]
            else:
                i = len(self.tracks)
                self.tracks.append(Track())
                self._open.append(i)
            self.tracks[i].add(j, t, float(f), f_r_hz, float(a), float(s))
            out.append(i)
        return out

    def drop_before(self, t: float) -> None:
        """Forget points older than ``t`` (a live analyser's bounded history)."""
        keep = []
        for i, tr in enumerate(self.tracks):
            n = int(np.searchsorted(tr.t, t))
            if n:
                for name in ("j", "t", "f", "f_r", "amp", "snr"):
                    del getattr(tr, name)[:n]
            keep.append(bool(tr.j))
        index = np.cumsum(keep) - 1
        self._open = [int(index[i]) for i in self._open if keep[i]]
        self.tracks = [tr for tr, k in zip(self.tracks, keep) if k]


def motion(tr: Track, df: float) -> tuple[float, float]:
    """Slope b = df/df_r of a track (Hz per Hz of shaft frequency) and its standard error:
    the least-squares line through its points (with 4 points or more, those more than 3
    robust deviations off the Theil–Sen line left out), the frequency scatter taken no
    smaller than a tenth of a bin (a third with three points or fewer)."""
    f, fr = np.asarray(tr.f), np.asarray(tr.f_r)
    if len(f) < 2 or np.ptp(fr) < 1e-9:
        return 0.0, math.inf
    if len(f) >= 4:                     # a point taken from a crossing order's skirt: left out
        i, j = np.triu_indices(len(f), 1)
        ok = fr[j] != fr[i]
        b0 = float(np.median((f[j] - f[i])[ok] / (fr[j] - fr[i])[ok])) if ok.any() else 0.0   # Theil–Sen
        r0 = f - b0 * fr
        r0 = r0 - np.median(r0)
        keep = np.abs(r0) <= max(3.0 * 1.4826 * float(np.median(np.abs(r0))), TOL_BINS * df)
        if 2 <= keep.sum() < len(f) and np.ptp(fr[keep]) > 1e-9:
            f, fr = f[keep], fr[keep]
    b, a = np.polyfit(fr, f, 1)
    res = f - (a + b * fr)
    n = len(f)
    s_f = max(float(np.sqrt(np.sum(res * res) / (n - 2))) if n > 2 else 0.0, (0.1 if n > 3 else 0.3) * df)
    return float(b), s_f / (float(np.std(fr)) * math.sqrt(n))


def _mad(v: np.ndarray) -> float:
    return float(np.median(np.abs(v - np.median(v))))


def _combination(q: float, orders: tuple[float, ...], f_r: float, tol: float, *, m_max: int = 3
                 ) -> tuple[int, int, float] | None:
    """The nearest m + n·o (|m| ≤ m_max, |n| ≤ 2, o a non-integer locked order, n = 0 for
    plain integers) to the order q, within tol Hz at shaft frequency f_r: (m, n, o)."""
    best = None
    for o in (0.0, *orders):
        for n in ((0,) if o == 0.0 else (-2, -1, 1, 2)):
            m = int(round(q - n * o))
            if abs(m) > m_max and n != 0:
                continue
            err = abs(q - (m + n * o)) * f_r
            if err <= tol and (best is None or err < best[0]):
                best = (err, m, n, o)
    return None if best is None else best[1:]


def _name(m: int, n: int, o: float, whirl: str | None = None) -> str:
    parts = []
    if n:
        parts.append(f"{n:+d}·f_v" if abs(n) > 1 else ("+f_v" if n > 0 else "−f_v"))
    if m:
        parts.append(f"{m:+d}·f_r" if abs(m) > 1 else ("+f_r" if m > 0 else "−f_r"))
    text = " ".join(parts).lstrip("+")
    if whirl is not None:
        text = f"{whirl} {text}".strip()
    return f"{text} (f_v = {o:.4g} f_r)" if n else (text or "f_r")


def classify(tracks: list[Track], df_hz: float, *, locked_orders: tuple[float, ...] = (), k_max: int = 3
             ) -> list[dict]:
    """Kind and relation of every track (module docstring), in the tracks' order:
    ``kind``, ``slope`` (Hz/Hz) and ``slope_err``, ``order`` (median f/f_r), ``relation``
    (text), ``of`` (index of the track it is a member of, or None), ``learned`` (a
    non-integer order it reveals, or None)."""
    tol = TOL_BINS * df_hz
    out: list[dict] = []
    for tr in tracks:
        b, sb = motion(tr, df_hz)
        f, fr = np.asarray(tr.f), np.asarray(tr.f_r)
        kind = ("stator line" if abs(b) + 2 * sb <= STATOR_SLOPE else
                "moving" if abs(b) - 2 * sb > STATOR_SLOPE else "steady line")
        out.append({"kind": kind, "slope": b if math.isfinite(sb) else None,
                    "slope_err": sb if math.isfinite(sb) else None, "order": float(np.median(f / fr)),
                    "relation": None, "of": None, "learned": None})
    fixed = [i for i, c in enumerate(out) if c["kind"] != "moving"]
    fixed_f = np.array([float(np.median(tracks[i].f)) for i in fixed])
    whirls: list[int] = []
    moving = [i for i, c in enumerate(out) if c["kind"] == "moving"]
    moving.sort(key=lambda i: -_evidence(tracks[i]))
    for i in moving:
        tr, c = tracks[i], out[i]
        f, fr = np.asarray(tr.f), np.asarray(tr.f_r)
        b, sb = c["slope"], c["slope_err"]
        k = next((k for j in range(1, k_max + 1) for k in (-j, j) if abs(b - k) + 2 * sb <= STATOR_SLOPE), None)
        if k is not None:
            f0 = float(np.median(f - k * fr))
            near = np.nonzero(np.abs(fixed_f - f0) <= tol)[0] if fixed else []
            c.update(kind="sideband", relation=f"{f0:.1f} Hz {k:+d}·f_r",
                     of=fixed[int(near[np.argmin(np.abs(fixed_f[near] - f0))])] if len(near) else None)
            continue
        q = f / fr
        if _mad(q) * float(np.median(fr)) <= tol:
            qm = float(np.median(q))
            comb = _combination(qm, locked_orders, float(np.median(fr)), tol)
            c["kind"] = "locked family"
            if comb is None:
                c.update(relation=f"order {qm:.4g} (learned)", learned=qm)
            else:
                c["relation"] = _name(comb[0], comb[1], comb[2]) if comb != (0, 0, 0.0) else f"order {qm:.4g}"
                if comb[1] == 0:
                    c["relation"] = f"{comb[0]}·f_r" if comb[0] > 1 else "f_r"
            continue
        rel = _whirl_relation(tr, [tracks[w] for w in whirls], locked_orders, tol)
        if rel is None:
            c.update(kind="rotor whirl", relation=f"whirl, {b:+.3f} Hz per Hz of f_r")
            whirls.append(i)
        else:
            w, s, m, n, o = rel
            root = f"{'−' if s < 0 else ''}whirl {np.median(tracks[whirls[w]].f):.1f} Hz"
            c.update(kind="locked family" if n else "rotor whirl", of=whirls[w], relation=_name(m, n, o, root))
    accepted: list[float] = []     # learned orders, strongest first; the others their combinations
    for i in sorted((i for i in moving if out[i]["learned"] is not None), key=lambda i: -_evidence(tracks[i])):
        c = out[i]
        comb = _combination(c["learned"], tuple(accepted), float(np.median(tracks[i].f_r)), tol)
        if comb is not None and comb[1] != 0:
            c.update(relation=_name(*comb), learned=None)
        elif all(abs(c["learned"] - o) > 2e-3 * o for o in accepted):
            accepted.append(c["learned"])
    return out


def _whirl_relation(tr: Track, whirls: list[Track], orders: tuple[float, ...], tol: float):
    """(whirl index, sign, m, n, o) when the track is s·whirl + (m + n·o)·f_r on the windows
    both hold, else None."""
    jj = {j: i for i, j in enumerate(tr.j)}
    for w, g in enumerate(whirls):
        common = [(jj[j], i) for i, j in enumerate(g.j) if j in jj]
        if len(common) < max(2, len(tr.j) // 2):
            continue
        a = np.array([tr.f[i] for i, _ in common])
        fr = np.array([tr.f_r[i] for i, _ in common])
        gf = np.array([g.f[i] for _, i in common])
        for s in (1, -1):
            q = (a - s * gf) / fr
            comb = _combination(float(np.median(q)), orders, float(np.median(fr)), tol)
            if comb is None or (s == 1 and comb[:2] == (0, 0)):
                continue
            m, n, o = comb
            if _mad(a - s * gf - (m + n * o) * fr) <= tol:
                return w, s, m, n, o
    return None


def _evidence(tr: Track) -> float:
    """How much a track says: the sum of its points' SNRs in dB over 0 dB."""
    return float(np.sum(np.maximum(10.0 * np.log10(np.maximum(tr.snr, 1e-30)), 0.0)))


def learned_orders(infos: list[dict], tracks: list[Track], *, min_points: int = 5) -> tuple[float, ...]:
    """The non-integer orders the run revealed (classify's ``learned``), on tracks of at
    least ``min_points`` windows, strongest first."""
    got = sorted(((_evidence(tracks[i]), c["learned"]) for i, c in enumerate(infos)
                  if c["learned"] is not None and len(tracks[i].j) >= min_points), reverse=True)
    out: list[float] = []
    for _, o in got:
        if all(abs(o - x) > 1e-3 * o for x in out):
            out.append(float(o))
    return tuple(out)


# ---------------------------------------------------------------- averaging at steady speed

class SteadyAverage:
    """Welch at steady speed: consecutive windows whose speed stays within
    ``STEADY_SPEED`` (relative) are averaged (the mean of their SNR spectra, each window
    against its own floor) and the lines of the average returned when the stretch ends
    (at least ``min_windows`` windows): local maxima of the mean over
    ``rig.diagnostics.frame.threshold_mean`` (all bins of the band, all spans of the run's
    ``n_windows``), searched where every window of the stretch could search, not leakage
    of a stronger neighbour in the averaged spectrum."""

    def __init__(self, params: DetectParams, n_windows: int, *, min_windows: int = 3, max_lines: int = 16):
        self.p, self.n_windows, self.min_windows, self.max_lines = params, n_windows, min_windows, max_lines
        self._reset()

    def _reset(self) -> None:
        self.k = 0
        self.j0 = self.j1 = None
        self.f_r = None

    def add(self, j: int, fr) -> list[dict]:
        """Window j (a rig.diagnostics.detect.prepare'd window); the lines of the stretch it ended."""
        steady = fr.fr_hi - fr.fr_lo <= STEADY_SPEED * fr.fr
        out = []
        if self.k and (not steady or abs(fr.fr - self.f_r) > STEADY_SPEED * self.f_r
                       or len(fr.snr) != len(self.snr)):
            out = self.close()
        if not steady:
            return out
        mask = detect._search_mask(fr, detect._band(fr, self.p))
        if self.k == 0:
            self.f_r, self.j0, self.df = fr.fr, j, fr.df
            self.snr = np.zeros(len(fr.snr))
            self.power = np.zeros(len(fr.snr))
            self.mask = mask.copy()
            self.meta = (fr.window, len(fr.xw))
        self.snr += fr.snr
        self.power += fr.amp.astype(float) ** 2
        self.mask &= mask
        self.k += 1
        self.j1 = j
        return out

    def close(self) -> list[dict]:
        """The lines of the stretch being averaged ({j0, j1, f_hz, amp, snr}), and start anew."""
        if self.k < self.min_windows:
            self._reset()
            return []
        p, k = self.p, self.k
        s = self.snr / k
        amp = np.sqrt(self.power / k)
        window, n = self.meta
        enbw = dsp.enbw_bins(window, n)
        m = max(int(self.mask.sum()), 1)
        t = frame.threshold_mean(min(k, MAX_AVERAGE), m * _spans(self.n_windows), p.pfa, p.floor_bins, enbw)
        idx = np.nonzero(self.mask & frame.local_maxima(amp) & (s > t))[0]
        idx = idx[np.argsort(s[idx])[::-1]]
        out = []
        for i in idx:
            if frame.leakage(amp, int(i)):
                continue
            delta, a = dsp._refine(amp, np.array([i]), window, n, n)
            out.append({"j0": self.j0, "j1": self.j1, "f_hz": float((i + delta[0]) * self.df),
                        "amp": float(a[0]), "snr": float(s[i])})
            if len(out) == self.max_lines:
                break
        self._reset()
        return out


def _spans(n: int) -> float:
    """Contiguous spans of n windows: the union bound of a run-level test."""
    return max(n * (n + 1) / 2.0, 1.0)
