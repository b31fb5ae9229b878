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
  ``rig.diagnostics.frame.threshold_mean``: over all bins of the band and all spans of the run, so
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

from rig.diagnostics import detect, frame
from rig.diagnostics.detect import DetectParams
from rig.diagnostics.tracks import AWAY_BINS, MAX_AVERAGE, MAX_CARRIERS, NEIGHBOURS, STEADY_RUN, TOL_BINS, Track, Tracker, _combination, _evidence, _spans, classify, learned_orders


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
    ``active``: index → the orders standing out there (rig.diagnostics.frame.active_orders).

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
        return (frame.threshold(3, p.pfa, p.floor_bins, enbw), frame.threshold(3, p.pfa_sideband, p.floor_bins, enbw))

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
        line and of f0 ± f_r, each against rig.diagnostics.frame.threshold_mean."""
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
            return 10.0 * math.log10(max(s, 1e-30)), s > frame.threshold_mean(k_eff, 2 * m, pfa, p.floor_bins, enbw)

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
