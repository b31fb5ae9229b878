"""The lines of a run: candidate lines tracked through its windows, each classified by how
its frequency moves against speed; the run's f_M; the decision at it in every window.

A stator mode makes a line whose frequency does not follow speed; a rotor's whirl sits on a
rotor mode and moves with speed (not locked to an order); a speed-locked family (orders
n·f_r, roller-pass combinations m·f_r + n·f_v, their sums with a whirl) moves with f_r. One
window cannot tell these apart; the run can. The rules (docs/diagnostics.md):

- **Tracks.** Each window's candidate lines (rig.diagnostics.detect.window_lines: about one noise bin
  per window passes) are linked from window to window (nearest to the track's predicted
  frequency, gaps of up to ``MAX_GAP`` windows bridged). At steady speed the windows are
  also averaged (Welch: the mean of their SNR spectra, :class:`SteadyAverage`) and the lines
  of the average become tracks too: a line too weak for one window is found in a few.
- **Kinds.** A track's frequency against the shaft frequency is fitted, f = a + b·f_r:
  ``stator line`` when |b| + 2σ_b ≤ ``STATOR_SLOPE``, moving when |b| − 2σ_b > it, else
  ``steady line`` (the speed did not change enough to tell). A moving track is a
  ``sideband`` of a fixed line f0 when f − k·f_r is fixed, ``locked family`` when f/f_r is
  constant (an order; a non-integer one is learned, like an unknown bearing's roller pass)
  or when it is a whirl's sum with m·f_r + n·f_v (f_v a configured or learned order),
  ``rotor whirl`` otherwise (with its own ± m·f_r family).
- **Significance.** A fixed line is a line when its SNRs on the windows of its span,
  averaged (speed-compensated for the sidebands: read along f0 ± f_r(t)), exceed
  ``rig.diagnostics.detect.threshold_mean``: over all bins of the band and all spans of the run, so
  P(a noise-only run shows one) ≤ ``params.pfa``.
- **Carrier.** In a family f0 + j·f_r the carrier is the member whose ± f_r partners both
  exist (rig.diagnostics.detect.carrier); along a ramp only the carrier is fixed in frequency.
- **f_M.** The stator line with f_M ± f_r detected in the most windows (then the strongest).
  In a steady run (speed within ``STEADY_RUN``) no line can be confirmed as a stator line:
  none is named; the carriers of the steady families that are not one another's sums with
  a speed-locked order are listed as candidates.
- **Per window** at the run's f_M (:func:`decide`): the line within ±1 bin of f_M over the
  3-bin threshold and f_M − f_r or f_M + f_r, read along the shaft angle, over the
  sideband threshold; ``ambiguous`` (no decision) where a speed-locked line that is present
  crosses f_M, or both sidebands, in that window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rig.diagnostics import detect, dsp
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
    ``rig.diagnostics.detect.threshold_mean`` (all bins of the band, all spans of the run's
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
        t = detect.threshold_mean(min(k, MAX_AVERAGE), m * _spans(self.n_windows), p.pfa, p.floor_bins, enbw)
        idx = np.nonzero(self.mask & detect.local_maxima(amp) & (s > t))[0]
        idx = idx[np.argsort(s[idx])[::-1]]
        out = []
        for i in idx:
            if detect.leakage(amp, int(i)):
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


# ---------------------------------------------------------------- the decision in one window

def decide(meas: dict, masked: dict[int, bool], t_line: float, t_sb: float) -> tuple[bool, bool, bool]:
    """(detected, ambiguous, line) of one window at a given f_M from its
    rig.diagnostics.detect.measure_at and the masks of its paths (k → a speed-locked line present
    crosses it): the line over ``t_line`` and a k = ±1 sideband over ``t_sb`` on an unmasked
    path; ambiguous when the line's path is masked, when the bin at f_M could be leakage of
    a stronger neighbour, or when every ±1 path there is masked."""
    sides = [k for k in (-1, 1) if k in meas["sb"]]
    ambiguous = masked.get(0, False) or meas["leak"] or all(masked.get(k, False) for k in sides)
    line = meas["line"][2] > t_line and not meas["leak"]
    sb = any(meas["sb"][k][2] > t_sb and not masked.get(k, False) for k in sides)
    return (not ambiguous) and line and sb, bool(ambiguous), bool(line)


def masked_paths(f0: float, ks, windows: dict[int, dict], active: dict[int, np.ndarray], j: int,
                 tol_bins: float, *, look_ahead: bool) -> dict[int, bool]:
    """For each k of ``ks``: does a speed-locked line that is present cross the path
    f0 + k·f_r(t) in window j? ``windows``: index → window (f_r_lo, f_r_hi, df_hz);
    ``active``: index → the orders standing out there (rig.diagnostics.detect.active_orders).

    An order o crosses the path when f0 lies in its zone relative to it, (o − k)·f_r over
    the window ± tol_bins. Whether it is present is not read where it crosses (a line there
    is the order or f_M, or both), but in the neighbouring windows (±NEIGHBOURS; only those
    before j without ``look_ahead``) where it stands ``AWAY_BINS`` or more off the path: a
    third of them must show it. With no such neighbour (steady speed) the window's own
    reading decides: a line on an order is masked, since it cannot be told from it."""
    out = {k: False for k in ks}
    near_j = [i for i in range(j - NEIGHBOURS, j + (NEIGHBOURS if look_ahead else 0) + 1)
              if i in active and i in windows]
    near = np.unique(np.concatenate([active[i] for i in near_j])) if near_j else np.zeros(0)
    if not near.size:
        return out
    df = windows[j]["df_hz"]

    def shows(i: int, o: float) -> bool:
        """Is order o among window i's (to 1.5 order bins: measured orders scatter)?"""
        a = active.get(i)
        if a is None or not a.size:
            return False
        k = int(np.searchsorted(a, o))
        tol = 1.5 * windows[i]["df_hz"] / windows[i]["f_r_hz"]
        return any(abs(a[m] - o) <= tol for m in (k - 1, k) if 0 <= m < len(a))

    others = [i for i in near_j if i != j]
    lo_i = np.array([windows[i]["f_r_lo"] for i in others])
    hi_i = np.array([windows[i]["f_r_hi"] for i in others])

    def crosses(q, lo, hi, half):
        """Is f0 in the zone of relative order q (array) over the speed range lo..hi?"""
        a, b = np.minimum(q * lo, q * hi), np.maximum(q * lo, q * hi)
        return (a - half <= f0) & (f0 <= b + half)

    for k in ks:
        hit = near[crosses(near - k, windows[j]["f_r_lo"], windows[j]["f_r_hi"], tol_bins * df)]
        for o in hit:
            away = ~crosses(o - k, lo_i, hi_i, (tol_bins + AWAY_BINS) * df)
            votes = [shows(i, o) for i, a in zip(others, away) if a]
            if (sum(votes) * 3 >= len(votes)) if votes else shows(j, o):
                out[k] = True
                break
    return out


# ---------------------------------------------------------------- what a run reports

def _db(v: float | None) -> float | None:
    return None if v is None else 10.0 * math.log10(max(v, 1e-30))


class _Report:
    """JSON-ready views of a RunLines' verdict (mixed into RunLines)."""

    def window_result(self, channel: str, j: int, f0: float | None, *, look_ahead: bool = True) -> dict:
        """Window j of a channel at the run's f_M (measured at ``f0``): the window's speed
        and 1X/2X, and ``detected`` (f_M ± f_r at the run's f_M: :func:`decide`),
        ``ambiguous``, ``f_m_hz`` (the line found within ±1 bin, None without one),
        ``amp_f_m``, ``ratio_f_m`` (to 1X), ``snr_f_m_db`` (at f_M, line or not),
        ``sidebands`` [{k, freq_hz, amplitude, ratio_to_1x, snr_db, on_locked_line}],
        ``threshold_db``, ``threshold_sideband_db``; ``lines``: the window's candidate
        lines [frequency, SNR dB, index of its family in the channel's list or None]."""
        c = self.ch[channel]
        w = c.windows[j]
        t_line, t_sb = self._thresholds(w)
        out = {k: w[k] for k in ("t_start", "t_end", "rpm", "f_r_hz", "amp_1x", "phase_1x_deg",
                                 "amp_2x", "phase_2x_deg")}
        out.update(f_m_hz=None, amp_f_m=None, ratio_f_m=None, snr_f_m_db=None, sidebands=[],
                   detected=False, ambiguous=False, threshold_db=_db(t_line), threshold_sideband_db=_db(t_sb))
        fam = self._family_index.get(channel, {})
        out["lines"] = [[float(f), _db(s), fam.get(i)] for (f, _, s), i in zip(w["lines"], c.track_of.get(j, []))]
        if f0 is None or f0 not in c.meas.get(j, {}):
            return out
        m = c.meas[j][f0]
        det, amb, line, masks = self.decision(channel, j, f0, look_ahead=look_ahead)
        a1 = w["amp_1x"]
        out.update(detected=bool(det), ambiguous=bool(amb))
        if amb:
            return out
        f, a, snr, _ = m["line"]
        out["snr_f_m_db"] = _db(snr)
        if line:
            out.update(f_m_hz=f, amp_f_m=a, ratio_f_m=a / a1 if a1 > 0 else None)
        out["sidebands"] = [{"k": int(k), "freq_hz": v[0], "amplitude": v[1],
                             "ratio_to_1x": v[1] / a1 if a1 > 0 else None, "snr_db": _db(v[2]),
                             "on_locked_line": bool(masks.get(k, False))}
                            for k, v in sorted(m["sb"].items(), key=lambda kv: (abs(kv[0]), kv[0]))]
        return out

    def families(self, channel: str, verdict: dict) -> list[dict]:
        """Every line family the channel showed (tracks of 2 windows or more; averaged
        lines that no window track holds), with ``kind``, ``f_hz`` (median), ``f_hz_range``,
        ``rpm_range``, ``t_range``, ``windows``, ``snr_db`` (median of its windows),
        ``slope_hz_per_hz``, ``order``, ``relation``, ``of`` (the family it belongs to, an
        index in this list), ``role`` (``f_M``, a sideband of a carrier, a sum with another
        line) and, for fixed lines, the averaged ``line_snr_db`` and ``sidebands``."""
        c = self.ch[channel]
        tracks, infos = c.tracker.tracks, self.infos(channel)
        tol = TOL_BINS * c.tracker.df
        keep: list[int] = []
        for i, tr in enumerate(tracks):
            fixed = infos[i]["kind"] in ("stator line", "steady line")
            if len(tr.j) < min(2 if fixed else 3, len(c.windows)):
                continue
            if tr.averaged and any(not tracks[k].averaged and abs(np.median(tracks[k].f) - tr.f[0]) <= tol
                                   and tracks[k].t[0] <= tr.t[-1] and tracks[k].t[-1] >= tr.t[0] for k in keep):
                continue
            keep.append(i)
        index = {i: n for n, i in enumerate(keep)}
        out = []
        for i in keep:
            tr, inf = tracks[i], infos[i]
            f = float(np.median(tr.f))
            e = {"kind": inf["kind"], "f_hz": f, "f_hz_range": [min(tr.f), max(tr.f)],
                 "rpm_range": [60.0 * min(tr.f_r), 60.0 * max(tr.f_r)], "t_range": [tr.t[0], tr.t[-1]],
                 "windows": len(tr.j), "snr_db": float(np.median([_db(s) for s in tr.snr])),
                 "slope_hz_per_hz": inf["slope"], "order": inf["order"], "relation": inf["relation"],
                 "of": index.get(inf["of"]) if inf["of"] is not None else None, "averaged": tr.averaged,
                 "role": None}
            row = next((r for r in verdict["carriers"] if abs(r["f0"] - f) <= tol), None)
            if row is not None and inf["kind"] in ("stator line", "steady line"):
                st = row["channels"].get(channel, {})
                e.update(role=row["role"], line_snr_db=st.get("line_snr_db"),
                         line_significant=st.get("line"),
                         sidebands={str(k): v for k, v in st.get("sidebands", {}).items()})
            out.append(e)
        self._family_index[channel] = index
        return out

    def summary(self, channel: str, verdict: dict, windows: list[dict]) -> dict:
        """Per channel at the run's f_M: windows, ``windows_detected`` (f_M ± f_r), with the
        line only, ``windows_ambiguous``, ``f_m_found`` (the line at the run's f_M stands out
        averaged over its windows), ``f_m_hz`` (median of the lines found), its range and the
        ``rpm_range`` of the detected windows, the averaged ``line_snr_db`` and
        ``sidebands``."""
        det = [w for w in windows if w["detected"]]
        lines = [w for w in windows if w["f_m_hz"] is not None]
        s = {"windows": len(windows), "windows_detected": len(det),
             "windows_line_only": sum(1 for w in lines if not w["detected"]),
             "windows_ambiguous": sum(1 for w in windows if w["ambiguous"]),
             "f_m_found": False, "f_m_hz": None, "f_m_hz_range": None, "rpm_range": None,
             "line_snr_db": None, "sidebands": {}}
        f0 = verdict.get("f0_hz")
        row = next((r for r in verdict["carriers"] if r["f0"] == f0), None)
        if row is not None:
            st = row["channels"].get(channel, {})
            s.update(f_m_found=bool(st.get("line")), line_snr_db=st.get("line_snr_db"),
                     sidebands={str(k): v for k, v in st.get("sidebands", {}).items()})
        if lines:
            f = [w["f_m_hz"] for w in lines]
            s.update(f_m_hz=float(np.median(f)), f_m_hz_range=[float(min(f)), float(max(f))])
        if det:
            r = [w["rpm"] for w in det]
            s["rpm_range"] = [float(min(r)), float(max(r))]
        return s


# ---------------------------------------------------------------- the run

@dataclass
class _Channel:
    tracker: Tracker | None = None
    windows: dict = field(default_factory=dict)       # j → window_lines record (+ t_start, t_end)
    track_of: dict = field(default_factory=dict)      # j → the track of each of its lines
    meas: dict = field(default_factory=dict)          # j → {f0: rig.diagnostics.detect.measure_at}
    active: dict = field(default_factory=dict)        # j → sorted array of the orders present
    decided: dict = field(default_factory=dict)       # (j, f0) → (detected, ambiguous, line, masks)
    infos: list | None = None


class RunLines(_Report):
    """The run-level identification of one run, over one or more channels. Pass 1: each
    window's lines (:meth:`add_window`, :meth:`add_average`); then the fixed lines to
    measure in every window (:meth:`carriers`); pass 2: the windows' measurements at them
    (:meth:`add_measurements`); then :meth:`verdict`. A live analyser does both passes on
    each window as it comes (``look_ahead=False``; ``independence`` < 1 for overlapping
    windows: the share of a window's data that is new)."""

    def __init__(self, params: DetectParams, *, independence: float = 1.0):
        self.p = params
        self.independence = float(independence)
        self.ch: dict[str, _Channel] = {}
        self._carriers: list[dict] = []
        self._family_index: dict[str, dict[int, int]] = {}    # channel → track → index in families()

    # ------------------------------------------------------------ pass 1
    def add_window(self, channel: str, j: int, w: dict) -> None:
        c = self.ch.setdefault(channel, _Channel())
        if c.tracker is None:
            c.tracker = Tracker(w["df_hz"])
        c.windows[j] = w
        c.track_of[j] = c.tracker.add(j, 0.5 * (w["t_start"] + w["t_end"]), w["f_r_hz"], w["lines"])
        c.infos = None

    def add_average(self, channel: str, lines: list[dict]) -> None:
        """The lines of a steady stretch (:meth:`SteadyAverage.close`) as tracks."""
        c = self.ch[channel]
        for ln in lines:
            tr = Track(averaged=True)
            for j in range(ln["j0"], ln["j1"] + 1):
                w = c.windows[j]
                tr.add(j, 0.5 * (w["t_start"] + w["t_end"]), ln["f_hz"], w["f_r_hz"], ln["amp"], ln["snr"])
            c.tracker.tracks.append(tr)
        c.infos = None

    def forget_before(self, t: float) -> None:
        """Drop what is older than ``t`` (live: a bounded history)."""
        for c in self.ch.values():
            old = [j for j, w in c.windows.items() if w["t_end"] < t]
            for j in old:
                for d in (c.windows, c.track_of, c.meas, c.active):
                    d.pop(j, None)
            c.decided = {k: v for k, v in c.decided.items() if k[0] in c.windows}
            if c.tracker is not None:
                c.tracker.drop_before(t)
            c.infos = None

    # ------------------------------------------------------------ kinds
    def _locked(self) -> tuple[float, ...]:
        return tuple(o for o in self.p.locked_orders if abs(o - round(o)) > 1e-6)

    def infos(self, channel: str) -> list[dict]:
        c = self.ch[channel]
        if c.infos is None:
            c.infos = classify(c.tracker.tracks, c.tracker.df, locked_orders=self._locked(),
                               k_max=self.p.k_max)
        return c.infos

    def learned(self) -> tuple[float, ...]:
        """Non-integer speed-locked orders revealed by any channel, not configured."""
        out: list[float] = []
        for name, c in self.ch.items():
            for o in learned_orders(self.infos(name), c.tracker.tracks):
                if all(abs(o - x) > 2e-3 * o for x in (*out, *self.p.locked_orders)):
                    out.append(o)
        return tuple(out)

    def _fixed(self, channel: str) -> list[int]:
        """Tracks that may be a stator mode's line: fixed or undetermined, 2 points or more
        (1 in a one-window run)."""
        c = self.ch[channel]
        need = min(2, len(c.windows))
        return [i for i, inf in enumerate(self.infos(channel))
                if inf["kind"] in ("stator line", "steady line") and len(c.tracker.tracks[i].j) >= need]

    def carriers(self, max_n: int = MAX_CARRIERS, extra: tuple[float, ...] = (), keep: tuple[float, ...] = ()
                 ) -> list[float]:
        """The fixed lines (all channels, merged within TOL_BINS) to measure in every window,
        the strongest ``max_n`` by their tracks' evidence, ``extra`` (a given f_M) and
        ``keep`` (measured on as well: a live analyser's f_M so far). Outside a steady run
        only stator lines: nothing else can be named there."""
        cands = []
        steady = self.steady_run()
        for name, c in self.ch.items():
            for i in self._fixed(name):
                if not steady and self.infos(name)[i]["kind"] != "stator line":
                    continue
                tr = c.tracker.tracks[i]
                cands.append({"f0": float(np.median(tr.f)), "evidence": _evidence(tr),
                              "kind": self.infos(name)[i]["kind"], "channel": name,
                              "span": (tr.t[0], tr.t[-1]), "df": c.tracker.df, "averaged": tr.averaged})
        cands.sort(key=lambda d: -d["evidence"])
        out: list[dict] = []
        for d in cands:
            same = next((e for e in out if abs(e["f0"] - d["f0"]) <= TOL_BINS * d["df"]), None)
            if same is None:
                if len(out) < max_n:
                    out.append({"f0": d["f0"], "evidence": d["evidence"], "kinds": {d["channel"]: d["kind"]},
                                "spans": {d["channel"]: d["span"]}, "averaged": d["averaged"]})
                continue
            if d["averaged"] and not same["averaged"]:     # the average measures the frequency better
                same.update(f0=d["f0"], averaged=True)
            same["evidence"] += d["evidence"]
            same["kinds"].setdefault(d["channel"], d["kind"])
            a, b = same["spans"].get(d["channel"], d["span"])
            same["spans"][d["channel"]] = (min(a, d["span"][0]), max(b, d["span"][1]))
        for f in extra:
            if all(abs(e["f0"] - f) > 1e-9 for e in out):
                out.append({"f0": float(f), "evidence": 0.0, "kinds": {}, "spans": {}, "given": True})
        for f in keep:
            if all(abs(e["f0"] - f) > TOL_BINS * cands[0]["df"] for e in out) if cands else True:
                out.append({"f0": float(f), "evidence": 0.0, "kinds": {}, "spans": {}})
        self._carriers = out
        return [e["f0"] for e in out]

    def steady_run(self) -> bool:
        """Does the speed of all windows stay within STEADY_RUN (relative)?"""
        f_r = [w["f_r_hz"] for c in self.ch.values() for w in c.windows.values()]
        return not f_r or max(f_r) <= (1.0 + STEADY_RUN) * min(f_r)

    # ------------------------------------------------------------ pass 2
    def add_measurements(self, channel: str, j: int, meas: dict[float, dict], active) -> None:
        c = self.ch[channel]
        c.meas[j] = meas
        c.active[j] = np.sort(np.asarray(active, float))

    def _thresholds(self, w: dict) -> tuple[float, float]:
        p = self.p
        enbw = w["enbw_bins"]
        return (detect.threshold(3, p.pfa, p.floor_bins, enbw), detect.threshold(3, p.pfa_sideband, p.floor_bins, enbw))

    def decision(self, channel: str, j: int, f0: float, *, look_ahead: bool = True):
        """(detected, ambiguous, line, masks) of window j at f0 (:func:`decide`)."""
        c = self.ch[channel]
        key = (j, f0)
        if key not in c.decided:
            m = c.meas[j][f0]
            ks = [0, *m["sb"]]
            masks = masked_paths(f0, ks, c.windows, c.active, j, self.p.tol_bins, look_ahead=look_ahead)
            t_line, t_sb = self._thresholds(c.windows[j])
            c.decided[key] = (*decide(m, masks, t_line, t_sb), masks)
        return c.decided[key]

    def stats(self, channel: str, f0: float, span: tuple[float, float] | None, *, look_ahead: bool = True) -> dict:
        """On one channel at f0: windows detected / ambiguous / with the line, and the
        averages over the span's windows (SNR on the path, masked windows left out) of the
        line and of f0 ± f_r, each against rig.diagnostics.detect.threshold_mean."""
        c = self.ch[channel]
        p = self.p
        js = [j for j in sorted(c.meas) if f0 in c.meas[j]]
        n_det = n_amb = n_line = 0
        line, sb = [], {-1: [], 1: []}
        for j in js:
            det, amb, ln, masks = self.decision(channel, j, f0, look_ahead=look_ahead)
            n_det += det
            n_amb += amb
            n_line += ln and not amb
            w = c.windows[j]
            if span is not None and not span[0] <= 0.5 * (w["t_start"] + w["t_end"]) <= span[1]:
                continue
            m = c.meas[j][f0]
            if not masks.get(0) and not m["leak"]:
                line.append(m["line"][3])
            for k in (-1, 1):
                if k in m["sb"] and not masks.get(k):
                    sb[k].append(m["sb"][k][3])
        out = {"windows_detected": n_det, "windows_ambiguous": n_amb, "windows_line": n_line}
        if not js:
            return {**out, "line_snr_db": None, "line_windows": 0, "line": False, "sidebands": {}}
        w0 = c.windows[js[0]]
        enbw = w0["enbw_bins"]
        m_bins = max(w["bins_searched"] for w in c.windows.values())
        hyp = m_bins * _spans(len(c.windows))

        def mean_test(v, m, pfa):
            """The better of the two bracketing bins, averaged over the windows (m doubled)."""
            k = len(v)
            if k == 0:
                return None, False
            k_eff = max(1, min(MAX_AVERAGE, int(round(k * self.independence))))
            s = float(np.max(np.mean(v, axis=0)))
            return 10.0 * math.log10(max(s, 1e-30)), s > detect.threshold_mean(k_eff, 2 * m, pfa, p.floor_bins, enbw)

        snr, sig = mean_test(line, hyp, p.pfa)
        sides = {}
        for k, v in sb.items():
            s_k, g_k = mean_test(v, 1.0, p.pfa_sideband)
            sides[k] = {"snr_db": s_k, "significant": g_k, "windows": len(v)}
        return {**out, "line_snr_db": snr, "line_windows": len(line), "line": sig, "sidebands": sides}

    # ------------------------------------------------------------ the verdict
    def verdict(self, *, f_m_hz: float | None = None, look_ahead: bool = True) -> dict:
        """The run's f_M and the lines behind it: ``f_m_hz`` (the stator line named, None if
        none), ``kind``, ``steady_run``, ``candidates_hz`` (in a steady run, where no line can
        be confirmed: the carriers of the fixed families, strongest evidence first), and
        ``carriers`` (every fixed line measured, with its stats per channel and its role).
        ``f_m_hz`` given (e.g. ``--f-m``): taken as the run's f_M (it must have been
        measured)."""
        all_w = [w for c in self.ch.values() for w in c.windows.values()]
        if not all_w:
            return {"f_m_hz": None, "f0_hz": None, "kind": None, "steady_run": True, "candidates_hz": [],
                    "carriers": []}
        f_r = np.array([w["f_r_hz"] for w in all_w])
        steady_run = self.steady_run()
        f_r_run = float(np.median(f_r))
        df = min(c.tracker.df for c in self.ch.values() if c.tracker is not None)
        tol = TOL_BINS * df
        rows = []
        for e in self._carriers:
            per = {}
            for name in self.ch:
                span = e["spans"].get(name)
                if span is None and e["spans"]:
                    span = (min(a for a, _ in e["spans"].values()), max(b for _, b in e["spans"].values()))
                per[name] = self.stats(name, e["f0"], span, look_ahead=look_ahead)
            kinds = set(e["kinds"].values())
            rows.append({"f0": e["f0"], "kind": "stator line" if "stator line" in kinds else "steady line",
                         "given": e.get("given", False), "channels": per,
                         "significant": any(s["line"] for s in per.values()),
                         "detected": sum(s["windows_detected"] for s in per.values()),
                         "partners": max((sum(bool(v["significant"]) for v in s["sidebands"].values())
                                          for s in per.values()), default=0),
                         "snr_db": max((s["line_snr_db"] for s in per.values() if s["line_snr_db"] is not None),
                                       default=None),
                         "role": None})
        if steady_run:
            _steady_families(rows, f_r_run, tol, self.p.k_max, (*self._locked(), *self.learned()))

        def rank(r):
            return (r["detected"], r["partners"] >= 2, r["snr_db"] or -math.inf)

        given = [r for r in rows if r["given"]]
        if given:
            pool = [min(given, key=lambda r: abs(r["f0"] - f_m_hz))]
        else:
            pool = [r for r in rows if r["significant"] and r["kind"] == "stator line" and r["role"] is None]
        best = max(pool, key=rank) if pool else None
        candidates = []
        if best is not None:
            best["role"] = "f_M"
        elif steady_run:
            candidates = sorted((r for r in rows if r["significant"] and r["role"] is None), key=rank, reverse=True)
            for r in candidates:
                r["role"] = "f_M candidate (steady speed)"
        return {"f_m_hz": best["f0"] if best else None, "f0_hz": best["f0"] if best else None,
                "kind": None if best is None else ("given" if best["given"] else best["kind"]),
                "steady_run": steady_run, "candidates_hz": [r["f0"] for r in candidates], "carriers": rows}


def _steady_families(rows: list[dict], f_r: float, tol: float, k_max: int, orders: tuple[float, ...]) -> None:
    """At steady speed: the significant fixed lines spaced by multiples of f_r are one
    family; its carrier (rig.diagnostics.detect.carrier) keeps ``role`` None, the others become
    ``sideband k of f`` of it; two families whose lines are shifted by m·f_r + n·f_v
    (n ≠ 0: a whirl and its sum with a speed-locked order) are both marked ``sum with``."""
    sig = [r for r in rows if r["significant"] and not r["given"]]

    def related(a: float, b: float) -> bool:
        """b = a + k·f_r, or b = k·f_r − a (a member folded from below 0 Hz), 0 < |k| ≤ 2·k_max."""
        for v in (b - a, b + a):
            k = round(v / f_r)
            if 0 < abs(k) <= 2 * k_max and abs(v - k * f_r) <= tol:
                return True
        return False

    groups: list[list[dict]] = []
    for r in sorted(sig, key=lambda r: r["f0"]):
        g = next((g for g in groups if any(related(x["f0"], r["f0"]) for x in g)), None)
        if g is None:
            groups.append([r])
        else:
            g.append(r)
    carriers = []
    for g in groups:
        base = g[0]["f0"]

        def position(f: float) -> int:
            """Index j of f as the member base + j·f_r, a folded one at −f."""
            j = round((f - base) / f_r)
            return j if abs(f - base - j * f_r) <= tol else round((-f - base) / f_r)

        idx = {position(r["f0"]): r for r in g}
        c = detect.carrier({j: 10 ** ((r["snr_db"] or -300) / 10) for j, r in idx.items()},
                           {j: r["partners"] for j, r in idx.items()})
        for j, r in idx.items():
            if j != c:
                r["role"] = f"sideband {j - c:+d}·f_r of {idx[c]['f0']:.1f} Hz"
        carriers.append((idx[c], g))
    if not orders:
        return
    for i, (cb, _) in enumerate(carriers):
        for ca, ga in carriers[:i]:
            hit = next((x for x in ga for s in (1, -1)
                        if (comb := _combination((cb["f0"] - s * x["f0"]) / f_r, orders, f_r, tol)) is not None
                        and comb[1] != 0), None)
            if hit is None:
                continue
            # one is the other's sum with a speed-locked order (a whirl's with the roller pass,
            # say): at one speed neither can be the stator line's family
            for r, other in ((cb, hit), (ca, cb)):
                if r["role"] is None:
                    r["role"] = f"sum with the line at {other['f0']:.1f} Hz and a speed-locked order"
