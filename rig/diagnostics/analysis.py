"""Arrays in, the run's f_M and line families out: the run-level identification of
``rig.diagnostics.lines`` in two passes over the windows, channels in forked workers
(``analyse_channel`` for one). Pure: no files, no printing. The rule: docs/diagnostics.md."""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from rig.diagnostics import detect, dsp, frame
from rig.diagnostics.detect import DetectParams, line_ratios
from rig.diagnostics.lines import RunLines
from rig.diagnostics.loaders import load_channels
from rig.diagnostics.tracks import SteadyAverage


class ChannelAnalysis(NamedTuple):
    """One channel analysed on its own (:func:`analyse_channel`): its windows in time order
    (each at the f_M found: ``rig.diagnostics.lines.RunLines.window_result``), the speed-locked orders
    the run revealed, its line families and the run-level verdict (``f_m`` as in
    ``doc["f_m"]`` of :func:`diagnose_arrays`)."""
    windows: list[dict]
    learned_orders: tuple[float, ...]
    families: list[dict]
    f_m: dict


def window_spans(n: int, fs: float, window_s: float, f_r, *, min_f_r_hz: float = 1.0) -> list[tuple[int, int]]:
    """Consecutive windows of ``window_s`` (no overlap) as sample ranges, leaving out those
    where the shaft turns slower than ``min_f_r_hz``."""
    m = int(round(window_s * fs))
    if m < 64 or m > n:
        raise ValueError(f"window_s={window_s} s must span 64 samples to the whole record ({n / fs:g} s)")
    f_r = np.asarray(f_r)
    return [(i, i + m) for i in range(0, n - m + 1, m) if f_r[i: i + m].min() >= min_f_r_hz]


def _pass1(x, fs: float, f_r, angle, spans, params: DetectParams) -> tuple[list[dict], list[dict]]:
    """Each window's lines (rig.diagnostics.detect.window_lines) and the lines of its steady stretches
    (rig.diagnostics.tracks.SteadyAverage)."""
    avg = SteadyAverage(params, len(spans))
    out, averaged = [], []
    for j, (i0, i1) in enumerate(spans):
        fr = detect.prepare(x[i0:i1], fs, f_r[i0:i1], angle_rad=angle[i0:i1], params=params)
        w = detect.window_lines(fr, params)
        w.update(t_start=i0 / fs, t_end=i1 / fs)
        out.append(w)
        averaged += avg.add(j, fr)
    return out, averaged + avg.close()


def _pass2(x, fs: float, f_r, angle, spans, params: DetectParams, carriers, learned) -> list[tuple[dict, np.ndarray]]:
    """Each window measured at the carriers (rig.diagnostics.detect.measure_at), and the orders of the
    ``learned`` families present in it (rig.diagnostics.frame.active_orders; pass 1 read the others)."""
    out = []
    lp = replace(params, locked_orders=tuple(learned))
    for i0, i1 in spans:
        fr = detect.prepare(x[i0:i1], fs, f_r[i0:i1], angle_rad=angle[i0:i1], params=params)
        act = np.zeros(0)
        if learned:
            orders = run_orders(lp, fs, fr.fr_lo)
            orders = orders[np.abs(orders - np.round(orders)) > 1e-9]     # the integers: read in pass 1
            act = frame.active_orders(fr, orders, frame.threshold(3, params.pfa_sideband, params.floor_bins,
                                                                    dsp.enbw_bins(params.window, i1 - i0)))
        out.append(({f0: detect.measure_at(fr, f0, params.k_max) for f0 in carriers}, act))
    return out


def run_orders(params: DetectParams, fs: float, f_r_min: float) -> np.ndarray:
    """The speed-locked orders whose lines can fall below fs/2 at shaft frequency f_r_min:
    the integers and the families of ``params.locked_orders``."""
    return frame._locked(tuple(params.locked_orders), params.locked_combinations, int(0.5 * fs / f_r_min) + 2)


def analyse_run(chans: dict, fs: float, f_r, angle, *, window_s: float = 1.0,
                params: DetectParams = DetectParams(), f_m_hz: float | None = None, workers: int = 1,
                min_f_r_hz: float = 1.0) -> dict:
    """The run-level analysis of channels on one clock (rig.diagnostics.lines): pass 1 finds each
    window's lines and tracks them, pass 2 measures every window at the fixed lines found,
    then the run's f_M is named. Returns {``windows``: {channel: [window_result]},
    ``families``: {channel: [...]}, ``summary``: {channel: {...}}, ``f_m``: the verdict,
    ``learned_orders``}. Channels run in ``workers`` forked processes."""
    n = len(next(iter(chans.values())))
    spans = window_spans(n, fs, window_s, f_r, min_f_r_hz=min_f_r_hz)
    if not spans:
        raise ValueError(f"no {window_s:g} s window where the shaft turns at {min_f_r_hz:g} Hz or more")
    names = list(chans)
    _SHARED.update(chans=chans, fs=fs, f_r=f_r, angle=angle, spans=spans)
    try:
        with _mapper(workers, len(names), window_s * fs, params) as run_map:
            first = dict(run_map(_job1, [(name, params) for name in names]))
            run = RunLines(params)
            for name in names:
                ws, averaged = first[name]
                for j, w in enumerate(ws):
                    run.add_window(name, j, w)
                run.add_average(name, averaged)
            learned = run.learned()
            p2 = replace(params, locked_orders=tuple(params.locked_orders) + learned)
            carriers = run.carriers(extra=(float(f_m_hz),) if f_m_hz is not None else ())
            second = dict(run_map(_job2, [(name, p2, carriers, learned) for name in names]))
    finally:
        _SHARED.clear()
    for name in names:
        ws = first[name][0]
        for j, (meas, act) in enumerate(second[name]):
            run.add_measurements(name, j, meas, np.concatenate([ws[j]["active_orders"], act]))
    v = run.verdict(f_m_hz=f_m_hz)
    f0 = v["f0_hz"]
    families = {name: run.families(name, v) for name in names}
    windows = {name: [run.window_result(name, j, f0) for j in range(len(spans))] for name in names}
    summary = {name: {**run.summary(name, v, windows[name]), "learned_locked_orders": list(learned),
                      "families": families[name]} for name in names}
    return {"windows": windows, "families": families, "summary": summary, "f_m": v, "learned_orders": learned}


_SHARED: dict = {}     # the arrays a forked worker reads (set by analyse_run)


def _job1(args) -> tuple[str, tuple]:
    name, params = args
    g = _SHARED
    return name, _pass1(g["chans"][name], g["fs"], g["f_r"], g["angle"], g["spans"], params)


def _job2(args) -> tuple[str, list]:
    name, params, carriers, learned = args
    g = _SHARED
    return name, _pass2(g["chans"][name], g["fs"], g["f_r"], g["angle"], g["spans"], params, carriers, learned)


@contextlib.contextmanager
def _mapper(workers: int, jobs: int, n_win: float, params: DetectParams):
    """map() over the channels: in ``workers`` forked processes (they share the arrays
    copy-on-write), or in this one."""
    workers = min(workers, jobs, os.cpu_count() or 1)
    if workers > 1 and "fork" in mp.get_all_start_methods():
        nw = int(round(n_win))
        dsp._kernel(params.window, nw, nw)          # computed once, inherited by the workers
        with mp.get_context("fork").Pool(workers) as pool:
            yield lambda fn, items: pool.map(fn, items, chunksize=1)
    else:
        yield lambda fn, items: list(map(fn, items))


def analyse_channel(x, fs: float, f_r, angle_rad, *, window_s: float = 1.0,
                    params: DetectParams = DetectParams(), min_f_r_hz: float = 1.0,
                    f_m_hz: float | None = None) -> ChannelAnalysis:
    """One channel's run on its own (:func:`analyse_run` with that channel alone)."""
    r = analyse_run({"x": x}, fs, f_r, angle_rad, window_s=window_s, params=params, f_m_hz=f_m_hz,
                    workers=1, min_f_r_hz=min_f_r_hz)
    return ChannelAnalysis(r["windows"]["x"], r["learned_orders"], r["families"]["x"], _f_m_doc(r["f_m"]))


def _f_m_doc(v: dict, model_hz: float | None = None) -> dict:
    """The verdict as the JSON's ``f_m``: ``f_m_hz``, ``kind`` (stator line, given),
    ``steady_run``, ``candidates_hz`` (steady run: the fixed lines that could be f_M), and
    the model's frame mode beside it."""
    return {"f_m_hz": v["f_m_hz"], "kind": v["kind"], "steady_run": v["steady_run"],
            "candidates_hz": v["candidates_hz"], "model_frame_mode_hz": model_hz}


def run_families(families: dict[str, list[dict]], df_hz: float) -> list[dict]:
    """The channels' families merged: same kind and frequency (within 2 bins), strongest
    first; each with the ``channels`` that show it."""
    rows = sorted(((name, e) for name, es in families.items() for e in es), key=lambda ne: ne[1]["f_hz"])
    out: list[dict] = []
    for name, e in rows:
        same = next((o for o in out if o["kind"] == e["kind"] and abs(o["f_hz"] - e["f_hz"]) <= 2 * df_hz
                     and (o["role"] == e["role"])), None)
        if same is None:
            out.append({k: e[k] for k in ("kind", "f_hz", "rpm_range", "windows", "snr_db", "relation", "role",
                                          "slope_hz_per_hz")} | {"channels": [name]})
            continue
        same["channels"].append(name)
        same["rpm_range"] = [min(same["rpm_range"][0], e["rpm_range"][0]), max(same["rpm_range"][1], e["rpm_range"][1])]
        same["windows"] = max(same["windows"], e["windows"])
        same["snr_db"] = max(same["snr_db"], e["snr_db"])
    order = {"stator line": 0, "steady line": 1, "sideband": 2, "rotor whirl": 3, "locked family": 4}
    out.sort(key=lambda o: (o["role"] != "f_M", order.get(o["kind"], 5), -o["windows"] * o["snr_db"]))
    return out


def _spread_windows(windows: list[dict], fs: float, max_windows: int):
    """(window, i0, i1) of at most ``max_windows`` windows spread evenly over the run."""
    pick = np.unique(np.linspace(0, len(windows) - 1, min(max_windows, len(windows))).round().astype(int))
    for j in pick:
        w = windows[j]
        yield w, int(round(w["t_start"] * fs)), int(round(w["t_end"] * fs))


def ratios_at(x, fs: float, f_r, angle_rad, windows: list[dict], f_m_hz: float,
              params: DetectParams, max_windows: int = 32) -> dict:
    """Median ratios to 1X of the lines at a given f_M and f_M ± f_r over (at most
    ``max_windows`` of) the windows: the paper's Fig. 18 figures for one station.
    (`rig diagnose` passes the windows where f_M was detected on some channel.)"""
    if not windows:
        return {}
    rows = []
    for _, i0, i1 in _spread_windows(windows, fs, max_windows):
        r = line_ratios(x[i0:i1], fs, f_r[i0:i1], f_m_hz, angle_rad=angle_rad[i0:i1], params=params)
        sb = {s["k"]: s["ratio_to_1x"] for s in r["sidebands"]}
        rows.append((r["ratio_f_m"], sb.get(-1), sb.get(1), r["amp_1x"]))

    def med(i):
        v = [row[i] for row in rows if row[i] is not None]
        return float(np.median(v)) if v else None

    return {"f_m_hz": f_m_hz, "ratio_f_m": med(0), "ratio_lower": med(1), "ratio_upper": med(2),
            "amp_1x": med(3), "windows": len(rows)}


def probe_pairs(names) -> list[tuple[str, str]]:
    """Orthogonal pairs by name: <station>_v/_h (sensor channels) or <station>_y/_z
    (simulator stations, also ..._y_vel/_z_vel), vertical first: the rotor turns from y to z."""
    names = list(names)
    out = []
    for a in names:
        for v, h in (("_v", "_h"), ("_y", "_z"), ("_y_vel", "_z_vel")):
            if a.endswith(v) and a[: -len(v)] + h in names:
                out.append((a, a[: -len(v)] + h))
    return out


def precession_at(x_v, x_h, fs: float, windows: list[dict], f_m_hz: float | None,
                  max_windows: int = 16) -> dict:
    """Forward and reverse precession amplitudes (full spectrum, peak units) of a probe
    pair at 1X and at f_M, medians over (at most ``max_windows`` of) the windows. Forward
    ≫ reverse is forward whirl; a reverse f_M points at backward whirl."""
    if not windows:
        return {}
    rows = []
    for w, i0, i1 in _spread_windows(windows, fs, max_windows):
        f, fwd, rev = dsp.full_spectrum(x_v[i0:i1], x_h[i0:i1], fs)
        row = []
        for f0 in (w["f_r_hz"], f_m_hz):
            if f0 is None:
                row += [None, None]
                continue
            k = int(round(f0 / (f[1] - f[0])))
            k = k - 1 + int(np.argmax(fwd[k - 1: k + 2] + rev[k - 1: k + 2]))
            row += [float(fwd[k]), float(rev[k])]
        rows.append(row)

    def med(i):
        v = [r[i] for r in rows if r[i] is not None]
        return float(np.median(v)) if v else None

    return {"forward_1x": med(0), "reverse_1x": med(1), "forward_f_m": med(2), "reverse_f_m": med(3),
            "f_m_hz": f_m_hz, "windows": len(rows)}


ENVELOPE_BAND_HZ = (1000.0, 5000.0)   # chosen: above the rotor's and the 3# Frame's modes, below
                                     # the pickups' 2 kHz-rated upper range's roll-off and fs/2


def envelope_at(x, fs: float, windows: list[dict], orders: dict[str, float], *,
                band_hz: tuple[float, float] = ENVELOPE_BAND_HZ, max_windows: int = 32) -> dict:
    """The envelope spectrum's lines at a bearing's kinematic frequencies (``orders`` × f_r
    of each window): per name the median over (at most ``max_windows`` of) the windows of
    the line's SNR (dB) over the median of the envelope spectrum between half the lowest
    and 1.5 times the highest of them, and of its frequency (Hz)."""
    rows: dict[str, list[tuple[float, float]]] = {k: [] for k in orders}
    for w, i0, i1 in _spread_windows(windows, fs, max_windows):
        f, a = dsp.envelope_spectrum(x[i0:i1], fs, band_hz=band_hz)
        fr = w["f_r_hz"]
        lo, hi = 0.5 * min(orders.values()) * fr, 1.5 * max(orders.values()) * fr
        floor = float(np.median(a[(f > lo) & (f < hi)])) + 1e-300
        df = f[1] - f[0]
        for name, order in orders.items():
            j = int(round(order * fr / df))
            if not 2 <= j < len(a) - 2:
                continue
            j = j - 2 + int(np.argmax(a[j - 2:j + 3]))
            rows[name].append((20.0 * math.log10(a[j] / floor), float(f[j])))
    out = {}
    for name, r in rows.items():
        if r:
            snr = [v[0] for v in r]
            out[name] = {"snr_db": float(np.median(snr)), "f_hz": float(np.median([v[1] for v in r])),
                         "order": orders[name]}
    return out


def crb_defect_orders(cfg: dict) -> dict[str, dict[str, float]]:
    """Each clearance CRB's kinematic orders (FTF, BPFO, BPFI, BSF: sim.bearing.defect_orders)
    by bearing name, from the config."""
    from sim.bearing import defect_orders

    out = {}
    for key, sup in cfg.items():
        if key.startswith("support") and isinstance(sup, dict) and sup.get("bearing") == "crb":
            name = "bearing" + key[len("support"):]
            b = cfg.get(name, {})
            if {"rollers", "roller_diameter", "pitch_diameter"} <= set(b):
                out[name] = defect_orders(int(b["rollers"]), b["roller_diameter"], b["pitch_diameter"])
    return out


def bearing_orders(cfg: dict) -> tuple[float, ...]:
    """Roller-pass orders Z·f_c/f_r of the rig's clearance CRBs (the speed-locked lines a
    rolling bearing makes, with their combinations)."""
    return tuple(o["BPFO"] for o in crb_defect_orders(cfg).values())


def diagnose_file(path, *, channels=None, window_s: float = 1.0,
                  params: DetectParams = DetectParams(), f_m_hz: float | None = None,
                  workers: int = 2) -> dict:
    """Load, analyse every channel, summarise: the JSON document of `rig diagnose`."""
    return diagnose_arrays(*load_channels(path, channels), window_s=window_s, params=params,
                           f_m_hz=f_m_hz, workers=workers)


def diagnose_arrays(chans: dict, fs: float, rpm, keyphasor_s, meta: dict, *, window_s: float = 1.0,
                    params: DetectParams = DetectParams(), f_m_hz: float | None = None,
                    workers: int = 2, bearings: dict[str, dict[str, float]] | None = None) -> dict:
    """The output of load_channels analysed: per-channel windows, summaries, the rig's f_M
    (``f_m_hz`` if given, e.g. the stator mode of `rig modal`, else where it was found)
    and the ratios at it; with ``bearings`` (name → kinematic orders, :func:`crb_defect_orders`)
    the envelope spectrum of the casing channels (velocity or acceleration; every channel
    when the file gives no units) at those orders. Channels run in ``workers`` forked
    processes (they share the arrays copy-on-write)."""
    n = len(next(iter(chans.values())))
    if window_s * fs > n:
        raise ValueError(f"{meta.get('file', 'data')}: --window {window_s:g} s is longer than "
                         f"the data ({n / fs:g} s)")
    f_r, angle = dsp.speed_and_angle(np.arange(n) / fs, fs, rpm, keyphasor_s)
    r = analyse_run(chans, fs, f_r, angle, window_s=window_s, params=params, f_m_hz=f_m_hz, workers=workers)
    results, summary = r["windows"], r["summary"]
    units = meta.get("units") or {}
    for name in summary:
        summary[name]["unit"] = units.get(name, "")
    f_m = _f_m_doc(r["f_m"], meta.get("model_frame_mode_hz"))
    f_ref = f_m["f_m_hz"]
    if f_ref is not None:
        # where f_M ± f_r was detected on some channel (all windows if nowhere)
        when = {w["t_start"] for ws in results.values() for w in ws if w["detected"]}
        for name, ws in results.items():
            sel = [w for w in ws if w["t_start"] in when] or ws
            summary[name]["at_f_m"] = ratios_at(chans[name], fs, f_r, angle, sel, f_ref, params)
    precession = {f"{a}/{b}": precession_at(chans[a], chans[b], fs, results[a], f_ref)
                  for a, b in probe_pairs(chans)}
    envelope = None
    if bearings and ENVELOPE_BAND_HZ[1] < 0.5 * fs:
        casing = [c for c in chans if units.get(c, "") in ("m/s", "m/s^2", "m/s²")] or \
            ([] if any(units.values()) else list(chans))
        name, orders = next(iter(bearings.items()))
        envelope = {"band_hz": list(ENVELOPE_BAND_HZ), "bearing": name, "orders": orders,
                    "channels": {c: envelope_at(chans[c], fs, results[c], orders) for c in casing}}
    return {"file": meta.get("file"), "format": meta.get("format"), "source": meta.get("source"),
            "fs_hz": fs, "duration_s": n / fs, "window_s": window_s,
            "speed_from": "keyphasor" if keyphasor_s is not None else "rpm",
            "params": params.as_dict(), "f_m": f_m, "f_m_reference_hz": f_ref,
            "families": run_families(r["families"], fs / int(round(window_s * fs))),
            "summary": summary, "precession": precession, "envelope": envelope, "windows": results}
