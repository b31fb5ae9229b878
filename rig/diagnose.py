"""`rig diagnose FILE`: a recording in, f_M ± k·f_r and 1X per window and channel out.

Layers: :func:`load_channels` (files → arrays; the only place that knows file formats),
:func:`analyse_channel` (arrays → window results, pure, with the f_M track), and
:func:`command` (the CLI: summary table, JSON, plots). The per-window analysis itself is
``rig.detect.analyse_window``, which a live node calls on each block.
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing as mp
import os
import zipfile
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from . import dsp
from .detect import (DetectParams, analyse_window, follows_speed, learn_locked_orders, line_ratios,
                     on_locked_line, track_f_m)

RESERVED = {"fs", "t", "time", "rpm", "keyphasor"}


def _is_sim_truth(name: str) -> bool:
    """Simulator ground truth in `rig simulate` files (contact state, bearing force)."""
    return name.endswith("_contact") or "_force_" in name


# ---------------------------------------------------------------- loading

def load_channels(path: str | Path, channels: Sequence[str] | None = None
                  ) -> tuple[dict[str, np.ndarray], float, np.ndarray | None, np.ndarray | None, dict]:
    """Read a recording: (channels {name: 1-D array}, fs (Hz), rpm per sample or None,
    keyphasor pulse times (s) or None, meta). Layouts in docs/design.md: NPZ with ``fs``, one
    1-D array per channel and ``rpm`` or ``keyphasor`` (pulse times); CSV with a header,
    ``time`` (s), ``rpm`` (or a ``keyphasor`` tach signal column) and one column per
    channel. Raises ValueError with one line naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix == ".mcap":
        chans, fs, rpm, kp, meta = _load_mcap(p, channels)
    elif suffix == ".npz":
        chans, fs, rpm, kp, meta = _load_npz(p)
    elif suffix == ".csv":
        chans, fs, rpm, kp, meta = _load_csv(p)
    else:
        raise ValueError(f"{p}: not a recording (expected .npz, .csv or .mcap)")
    if not chans:
        raise ValueError(f"{p}: no channel arrays in the file")
    if channels:
        unknown = [c for c in channels if c not in chans]
        if unknown:
            raise ValueError(f"{p}: no channel '{unknown[0]}' (has: {', '.join(chans)})")
        chans = {c: chans[c] for c in channels}
    meta.update(file=str(p), channels=list(chans), fs_hz=fs)
    return chans, fs, rpm, kp, meta


def _load_mcap(p: Path, channels):
    """Our MCAP log: channels in engineering units on one clock, rpm per sample from the speed
    readings, keyphasor pulses; a lost block (NaN) is bridged linearly and counted in meta."""
    from replay.reader import load_log

    log = load_log(p, channels=channels)
    if not log.channels:
        raise ValueError(f"{p}: no sample blocks in the log")
    rates = {c.fs_hz for c in log.channels.values()}
    if len(rates) > 1:
        raise ValueError(f"{p}: channels at different rates {sorted(rates)}; use --channels")
    fs = rates.pop()
    t0 = max(c.t0_s for c in log.channels.values())
    t1 = min(c.t0_s + len(c.values) / fs for c in log.channels.values())
    n = int(round((t1 - t0) * fs))
    chans, bridged = {}, 0
    for name, c in log.channels.items():
        i0 = int(round((t0 - c.t0_s) * fs))
        v = c.values[i0:i0 + n].copy()
        bad = np.isnan(v)
        if bad.any():
            bridged += int(bad.sum())
            k = np.arange(n)
            v[bad] = np.interp(k[bad], k[~bad], v[~bad])
        chans[name] = v
    t = t0 + np.arange(n) / fs
    rpm = log.rpm_at(t)
    kp = log.keyphasor_s - t0 if len(log.keyphasor_s) else None
    meta = {"source": "mcap", "samples_bridged": bridged,
            "missing_blocks": {k: c.missing_blocks for k, c in log.channels.items() if c.missing_blocks},
            "units": {k: c.unit for k, c in log.channels.items()}}
    return chans, fs, rpm, kp, meta


def _npz_arrays(p: Path) -> dict[str, np.ndarray]:
    """The arrays of an NPZ. Members stored uncompressed (np.savez) are memory-mapped,
    read-only: a 10-minute recording then costs no copy and no CRC pass, and forked
    workers read their channel themselves. Compressed members go through np.load."""
    out = {}
    with zipfile.ZipFile(p) as zf, open(p, "rb") as fh:
        for info in zf.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if info.compress_type == zipfile.ZIP_STORED:
                fh.seek(info.header_offset)
                local = fh.read(30)
                fh.seek(info.header_offset + 30 + int.from_bytes(local[26:28], "little")
                        + int.from_bytes(local[28:30], "little"))
                major, _ = np.lib.format.read_magic(fh)
                read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
                shape, fortran, dtype = read(fh)
                if not dtype.hasobject and not fortran and len(shape) <= 1:
                    if shape == ():
                        out[name] = np.fromfile(fh, dtype=dtype, count=1).reshape(())
                    elif shape[0] == 0:
                        out[name] = np.zeros(shape, dtype)
                    else:
                        out[name] = np.memmap(p, dtype=dtype, mode="r", offset=fh.tell(), shape=shape)
                    continue
            with zf.open(info) as member:
                out[name] = np.lib.format.read_array(member, allow_pickle=False)
    return out


def _load_npz(p: Path):
    try:
        data = _npz_arrays(p)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise ValueError(f"{p}: not a readable NPZ file ({' '.join(str(e).split())})") from None
    fs = _fs_of(p, data.get("fs"), data.get("t", data.get("time")))
    rpm = data.get("rpm")
    kp = data.get("keyphasor")
    lengths = [len(v) for k, v in data.items() if k not in RESERVED and v.ndim == 1]
    n = len(rpm) if rpm is not None else (max(set(lengths), key=lengths.count) if lengths else 0)
    chans, skipped = {}, []
    for k, v in data.items():
        if k in RESERVED:
            continue
        if v.ndim != 1 or len(v) != n or not np.issubdtype(v.dtype, np.number) or _is_sim_truth(k):
            skipped.append(k)
            continue
        chans[k] = v
    rpm, kp = _speed(p, rpm, kp, n)
    source = "rig simulate" if any(_is_sim_truth(k) for k in data) else "npz"
    return chans, fs, rpm, kp, {"format": "npz", "source": source, "skipped": skipped}


def _load_csv(p: Path):
    try:
        with p.open(newline="") as fh:
            header = [h.strip() for h in next(csv.reader(fh))]
    except (StopIteration, UnicodeDecodeError, csv.Error) as e:
        raise ValueError(f"{p}: not a CSV file with a header ({e or 'empty'})") from None
    if "time" not in header:
        raise ValueError(f"{p}: CSV has no 'time' column (columns: {', '.join(header)})")
    try:
        a = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as e:
        raise ValueError(f"{p}: bad CSV data ({' '.join(str(e).split())})") from None
    if a.shape[1] != len(header):
        raise ValueError(f"{p}: {a.shape[1]} columns of data under {len(header)} names")
    cols = {h: a[:, i] for i, h in enumerate(header)}
    fs = _fs_of(p, None, cols["time"])
    kp = None
    if "keyphasor" in cols and "rpm" not in cols:
        kp = dsp.tach_pulses(cols["keyphasor"], fs) + cols["time"][0]
    rpm, kp = _speed(p, cols.get("rpm"), kp, a.shape[0])
    chans = {h: v for h, v in cols.items() if h not in RESERVED}
    return chans, fs, rpm, kp, {"format": "csv", "source": "csv", "skipped": []}


def _fs_of(p: Path, fs, t) -> float:
    if fs is not None:
        try:
            v = float(np.asarray(fs).reshape(-1)[0])
        except (ValueError, IndexError):
            v = float("nan")
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{p}: 'fs' must be a sample rate > 0 Hz (got {fs!r})")
        return v
    if t is None or len(t) < 2:
        raise ValueError(f"{p}: no 'fs' and no time column to take the sample rate from")
    dt = np.diff(np.asarray(t, float))
    step = float(np.median(dt))
    if not step > 0 or np.max(np.abs(dt - step)) > 1e-3 * step:
        raise ValueError(f"{p}: time column is not uniformly sampled")
    return 1.0 / step


def _speed(p: Path, rpm, kp, n: int):
    if rpm is not None:
        rpm = np.asarray(rpm)
        if rpm.shape != (n,) or not np.issubdtype(rpm.dtype, np.number) or not np.isfinite(rpm).all():
            raise ValueError(f"{p}: 'rpm' must have one finite value per sample ({n})")
    if kp is not None:
        kp = np.asarray(kp, float).reshape(-1)
        if len(kp) < 2 or np.any(np.diff(kp) <= 0):
            raise ValueError(f"{p}: 'keyphasor' must be increasing pulse times (s), at least two")
    if rpm is None and kp is None:
        raise ValueError(f"{p}: no 'rpm' and no 'keyphasor': the speed is needed for orders")
    return rpm, kp


# ---------------------------------------------------------------- analysis (pure)

def speed_and_angle(n: int, fs: float, rpm, keyphasor_s) -> tuple[np.ndarray, np.ndarray]:
    """Shaft frequency (Hz) and angle (rad) per sample: from the keyphasor when there is
    one (phase referenced to its pulses), else from the rpm signal."""
    if keyphasor_s is not None:
        t = np.arange(n) / fs
        return dsp.tach_to_rpm(keyphasor_s, t) / 60.0, dsp.shaft_angle(keyphasor_s, t)
    return np.asarray(rpm, np.float32) / np.float32(60.0), dsp.angle_from_rpm(rpm, fs)


class ChannelAnalysis(NamedTuple):
    """The windows of one channel (analyse_window results in time order, with ``t_start``,
    ``t_end`` (s) and ``tracked``) and the speed-locked orders the run revealed."""
    windows: list[dict]
    learned_orders: tuple[float, ...]


def analyse_channel(x, fs: float, f_r, angle_rad, *, window_s: float = 1.0,
                    params: DetectParams = DetectParams(), min_f_r_hz: float = 1.0) -> ChannelAnalysis:
    """analyse_window over consecutive windows of ``window_s`` seconds (no overlap), then:
    lines that kept their order while the speed changed are speed-locked (learned orders,
    e.g. an unknown bearing's roller pass): their windows are analysed again with those
    orders locked; then f_M is tracked (median of the detected f_M within ±5 windows) and
    the undecided windows are searched again round the track (lower threshold) or flagged
    ``ambiguous`` where the track sits on a speed-locked line. Windows where the shaft
    turns slower than ``min_f_r_hz`` are left out."""
    n = int(round(window_s * fs))
    if n < 64 or n > len(x):
        raise ValueError(f"window_s={window_s} s must span 64 samples to the whole record "
                         f"({len(x) / fs:g} s)")
    f_r = np.asarray(f_r)
    spans = [(i, i + n) for i in range(0, len(x) - n + 1, n) if f_r[i: i + n].min() >= min_f_r_hz]

    def run(i0, i1, hint=None):
        r = analyse_window(x[i0:i1], fs, f_r[i0:i1], angle_rad=angle_rad[i0:i1], f_m_hint=hint,
                           params=params)
        r.update(t_start=i0 / fs, t_end=i1 / fs, tracked=hint is not None)
        return r

    out = [run(i0, i1) for i0, i1 in spans]
    learned = learn_locked_orders(out, fs / n)
    if learned:
        params = replace(params, locked_orders=params.locked_orders + learned)
        for j, (i0, i1) in enumerate(spans):
            w = out[j]
            if w["detected"] and on_locked_line(w["f_m_hz"], fs, n, float(f_r[i0:i1].min()),
                                                float(f_r[i0:i1].max()), params):
                out[j] = run(i0, i1)
    for j, hint in enumerate(track_f_m(out)):
        if hint is None or out[j]["detected"]:
            continue
        i0, i1 = spans[j]
        if on_locked_line(hint, fs, n, float(f_r[i0:i1].min()), float(f_r[i0:i1].max()), params):
            out[j] = _ambiguous(out[j])
        else:
            r = run(i0, i1, hint)
            if r["detected"]:
                out[j] = r
    return ChannelAnalysis(out, learned)


def _ambiguous(r: dict) -> dict:
    """A window whose tracked f_M sits on a speed-locked line: no decision."""
    return {**r, "f_m_hz": None, "amp_f_m": None, "ratio_f_m": None, "snr_f_m_db": None,
            "sidebands": [], "detected": False, "ambiguous": True, "tracked": True,
            "threshold_db": None}


def summarise(windows: list[dict], tol_hz: float = 3.0) -> dict:
    """Per channel: f_M found or not, where, how steady. Found: detected (f_M and a ±1
    sideband) in at least two windows (one if there is only one) at one frequency
    (within ``tol_hz`` of their median), and not a line that follows speed."""
    det = [w for w in windows if w["detected"]]
    lines = [w["f_m_hz"] for w in windows if w["f_m_hz"] is not None and not w["detected"]]
    s = {"windows": len(windows), "windows_detected": len(det), "windows_line_only": len(lines),
         "windows_ambiguous": sum(1 for w in windows if w["ambiguous"]),
         "f_m_found": False, "f_m_hz": None, "f_m_hz_range": None, "rpm_range": None,
         "follows_speed": None, "line_only_hz": float(np.median(lines)) if lines else None}
    if det:
        f = np.array([w["f_m_hz"] for w in det])
        r = np.array([w["rpm"] for w in det])
        s["follows_speed"] = follows_speed(f, r / 60.0)
        f0 = float(np.median(f))
        same = np.abs(f - f0) <= tol_hz
        found = same.sum() >= min(2, len(windows)) and s["follows_speed"] is not True
        s.update(f_m_found=bool(found), f_m_hz=f0, f_m_hz_range=[float(f.min()), float(f.max())],
                 rpm_range=[float(r.min()), float(r.max())])
    return s


def reference_f_m(summary: dict[str, dict]) -> float | None:
    """The rig's f_M: the f_M of the channels where it was found, weighted by their
    detected windows; None if it was found nowhere."""
    found = [(s["f_m_hz"], s["windows_detected"]) for s in summary.values() if s["f_m_found"]]
    if not found:
        return None
    f, wt = (np.array(v, float) for v in zip(*found))
    order = np.argsort(f)
    cum = np.cumsum(wt[order])
    return float(f[order][np.searchsorted(cum, 0.5 * cum[-1])])       # weighted median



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


def bearing_orders(cfg: dict) -> tuple[float, ...]:
    """Roller-pass orders Z·f_c/f_r = Z/2·(1 − d_b/d_m) of the rig's clearance CRBs (the
    speed-locked lines a rolling bearing makes, with their combinations)."""
    out = []
    for key, sup in cfg.items():
        if key.startswith("support") and isinstance(sup, dict) and sup.get("bearing") == "crb":
            b = cfg.get("bearing" + key[len("support"):], {})
            if {"rollers", "roller_diameter", "pitch_diameter"} <= set(b):
                out.append(0.5 * b["rollers"] * (1.0 - b["roller_diameter"] / b["pitch_diameter"]))
    return tuple(out)


_SHARED: dict = {}     # the arrays a forked worker reads (set by diagnose_arrays)


def _channel_job(name: str) -> tuple[str, ChannelAnalysis]:
    g = _SHARED
    return name, analyse_channel(g["chans"][name], g["fs"], g["f_r"], g["angle"], window_s=g["window_s"],
                                 params=g["params"])


def diagnose_file(path, *, channels=None, window_s: float = 1.0,
                  params: DetectParams = DetectParams(), f_m_hz: float | None = None,
                  workers: int = 2) -> dict:
    """Load, analyse every channel, summarise: the JSON document of `rig diagnose`."""
    return diagnose_arrays(*load_channels(path, channels), window_s=window_s, params=params,
                           f_m_hz=f_m_hz, workers=workers)


def diagnose_arrays(chans: dict, fs: float, rpm, keyphasor_s, meta: dict, *, window_s: float = 1.0,
                    params: DetectParams = DetectParams(), f_m_hz: float | None = None,
                    workers: int = 2) -> dict:
    """The output of load_channels analysed: per-channel windows, summaries, the rig's f_M
    (``f_m_hz`` if given, e.g. the stator mode of `rig modal`, else where it was found)
    and the ratios at it. Channels run in ``workers`` forked processes (they share the
    arrays copy-on-write)."""
    n = len(next(iter(chans.values())))
    if window_s * fs > n:
        raise ValueError(f"{meta.get('file', 'data')}: --window {window_s:g} s is longer than "
                         f"the data ({n / fs:g} s)")
    f_r, angle = speed_and_angle(n, fs, rpm, keyphasor_s)
    _SHARED.update(chans=chans, fs=fs, f_r=f_r, angle=angle, window_s=window_s, params=params)
    try:
        workers = min(workers, len(chans), os.cpu_count() or 1)
        if workers > 1 and "fork" in mp.get_all_start_methods():
            nw = int(round(window_s * fs))
            dsp._kernel(params.window, nw, nw)          # computed once, inherited by the workers
            with mp.get_context("fork").Pool(workers) as pool:
                analysed = dict(pool.map(_channel_job, list(chans), chunksize=1))
        else:
            analysed = dict(map(_channel_job, chans))
    finally:
        _SHARED.clear()
    results = {name: a.windows for name, a in analysed.items()}
    summary = {name: {**summarise(ws), "learned_locked_orders": list(analysed[name].learned_orders)}
               for name, ws in results.items()}
    f_ref = reference_f_m(summary) if f_m_hz is None else float(f_m_hz)
    if f_ref is not None:
        # where f_M was detected on some channel (all windows if nowhere: a given --f-m)
        when = {w["t_start"] for ws in results.values() for w in ws if w["detected"]}
        for name, ws in results.items():
            sel = [w for w in ws if w["t_start"] in when] or ws
            summary[name]["at_f_m"] = ratios_at(chans[name], fs, f_r, angle, sel, f_ref, params)
    precession = {f"{a}/{b}": precession_at(chans[a], chans[b], fs, results[a], f_ref)
                  for a, b in probe_pairs(chans)}
    return {"file": meta.get("file"), "format": meta.get("format"), "source": meta.get("source"),
            "fs_hz": fs, "duration_s": n / fs, "window_s": window_s,
            "speed_from": "keyphasor" if keyphasor_s is not None else "rpm",
            "params": params.as_dict(), "f_m_reference_hz": f_ref,
            "summary": summary, "precession": precession, "windows": results}


# ---------------------------------------------------------------- the command

def command(cfg: dict, file: str, *, json_out: str | None = None, window_s: float = 1.0,
            channels: list[str] | None = None, plots_dir: str | None = None,
            band: str | None = None, locked_orders: str | None = None,
            pfa: float | None = None, f_m_hz: float | None = None) -> int:
    """`rig diagnose`: print the summary table, write JSON and plots. Bad input raises
    ValueError('input: ...') (one line, exit 2 in rig.cli)."""
    try:
        params = _params(cfg, band, locked_orders, pfa)
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"--window must be > 0 s (got {window_s})")
        if f_m_hz is not None and not (math.isfinite(f_m_hz) and f_m_hz > 0):
            raise ValueError(f"--f-m must be > 0 Hz (got {f_m_hz})")
        json_path = _out_file(json_out, "--json")
        plot_dir = _out_dir(plots_dir) if plots_dir else (json_path.parent if json_path else None)
        data = load_channels(file, channels)
        doc = diagnose_arrays(*data, window_s=window_s, params=params, f_m_hz=f_m_hz)
    except ValueError as e:
        raise ValueError(f"input: {e}") from None
    print(format_table(doc))
    if json_path is not None:
        json_path.write_text(json.dumps(_clean(doc), indent=1))
        print(f"wrote {json_path}")
    if plot_dir is not None:
        from .plots import diagnose_plots

        chans, fs, rpm, kp, _ = data
        f_r, _ = speed_and_angle(len(next(iter(chans.values()))), fs, rpm, kp)
        for p in diagnose_plots(doc, chans, fs, f_r * 60.0, plot_dir):
            print(f"wrote {p}")
    elif json_path is None:
        print("(no plots: give --json OUT or --plots DIR)")
    return 0


def _params(cfg: dict, band: str | None, locked: str | None, pfa: float | None) -> DetectParams:
    kw: dict = {}
    if band is not None:
        a, sep, b = band.partition(":")
        try:
            kw["band_hz"] = (float(a), float(b))
        except ValueError:
            sep = ""
        if not sep:
            raise ValueError(f"--band must be LO:HI in Hz, e.g. 20:2000 (got '{band}')")
    if locked is None:
        kw["locked_orders"] = bearing_orders(cfg)
    elif locked.strip().lower() not in ("", "none"):
        try:
            kw["locked_orders"] = tuple(float(v) for v in locked.split(","))
        except ValueError:
            raise ValueError(f"--locked-orders must be orders like 5.727,8.273 or 'none' "
                             f"(got '{locked}')") from None
    if pfa is not None:
        kw["pfa"] = pfa
    try:
        return DetectParams(**kw)
    except ValueError as e:
        flag = {"band_hz": "--band", "pfa": "--pfa", "locked_orders": "--locked-orders"}
        field = str(e).split()[0]
        raise ValueError(f"{flag.get(field, field)}: {e}") from None


def _out_file(path: str | None, flag: str) -> Path | None:
    if path is None:
        return None
    p = Path(path)
    if not p.name or not p.parent.is_dir():
        raise ValueError(f"{flag}: directory does not exist for '{path}'")
    return p


def _out_dir(path: str) -> Path:
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"--plots: '{path}' is not a directory")
    if not p.parent.is_dir():
        raise ValueError(f"--plots: directory does not exist for '{path}'")
    p.mkdir(exist_ok=True)
    return p


def _clean(v):
    """JSON without NaN/inf: non-finite floats become null."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def _pct(v) -> str:
    return "—" if v is None else f"{100 * v:.1f} %"


def format_table(doc: dict) -> str:
    """The terminal report: one row per channel, then the ratios at the rig's f_M."""
    lines = [f"{doc['file']}: {doc['duration_s']:g} s at {doc['fs_hz']:g} Hz, windows of "
             f"{doc['window_s']:g} s, speed from {doc['speed_from']}"]
    hdr = (f"{'channel':16s} {'windows':>8s} {'detected':>8s} {'line':>5s} {'ambig.':>6s}  "
           f"{'f_M (Hz)':>9s}  {'rpm range':>13s}  verdict")
    lines += [hdr, "-" * len(hdr)]
    for name, s in doc["summary"].items():
        fm = f"{s['f_m_hz']:9.1f}" if s["f_m_hz"] is not None else f"{'—':>9s}"
        if s["f_m_found"]:
            verdict = "f_M ± k·f_r present"
        elif s["follows_speed"]:
            verdict = "line follows speed: not f_M"
        elif s["windows_detected"]:
            verdict = f"f_M ± k·f_r in {s['windows_detected']} window(s), not at one frequency"
        elif s["line_only_hz"] is not None and s["windows_line_only"] >= s["windows"] / 2:
            verdict, fm = "a line, no f_M ± k·f_r", f"({s['line_only_hz']:.1f})".rjust(9)
        else:
            verdict = "no f_M"
        rr = f"{s['rpm_range'][0]:5.0f}–{s['rpm_range'][1]:<5.0f}" if s["rpm_range"] else f"{'—':>13s}"
        lines.append(f"{name:16s} {s['windows']:8d} {s['windows_detected']:8d} {s['windows_line_only']:5d} "
                     f"{s['windows_ambiguous']:6d}  {fm}  {rr:>13s}  {verdict}")
    f_ref = doc.get("f_m_reference_hz")
    if f_ref is None:
        lines += ["", "(f_M found nowhere: give --f-m HZ, e.g. the stator mode of `rig modal`, "
                      "for the ratios at it)"]
    else:
        lines += ["", f"at the rig's f_M = {f_ref:.1f} Hz (ratios to 1X, median over up to 32 windows "
                      "where f_M was detected):",
                  f"{'channel':16s} {'1X (peak)':>11s} {'f_M/1X':>9s} {'(f_M−f_r)/1X':>13s} "
                  f"{'(f_M+f_r)/1X':>13s}"]
        for name, s in doc["summary"].items():
            a = s.get("at_f_m") or {}
            amp = f"{a['amp_1x']:11.4g}" if a.get("amp_1x") is not None else f"{'—':>11s}"
            lines.append(f"{name:16s} {amp} {_pct(a.get('ratio_f_m')):>9s} "
                         f"{_pct(a.get('ratio_lower')):>13s} {_pct(a.get('ratio_upper')):>13s}")
    if doc.get("precession"):
        lines += ["", "precession (full spectrum of each probe pair, reverse/forward):",
                  f"{'pair':30s} {'1X':>8s} {'f_M':>8s}"]
        for pair, pr in doc["precession"].items():
            def rf(a, b):
                return f"{pr[b] / pr[a]:8.2f}" if pr.get(a) and pr.get(b) is not None else f"{'—':>8s}"
            lines.append(f"{pair:30s} {rf('forward_1x', 'reverse_1x')} {rf('forward_f_m', 'reverse_f_m')}")
    return "\n".join(lines)
