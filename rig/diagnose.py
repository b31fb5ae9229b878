"""`rig diagnose FILE`: a recording in; the run's f_M, its line families, and 1X and
f_M ± k·f_r per window and channel out.

Layers: :func:`load_channels` (files → arrays; the only place that knows file formats),
:func:`analyse_run` (arrays → the run-level identification of rig.lines in two passes over
the windows, channels in forked workers; :func:`analyse_channel` for one channel), and
:func:`command` (the CLI: summary table, JSON, plots). The rule: docs/diagnostics.md.
"""

from __future__ import annotations

import contextlib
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

from rig import detect, dsp
from rig.detect import DetectParams, line_ratios
from rig.lines import RunLines, SteadyAverage

RESERVED = {"fs", "t", "time", "rpm", "keyphasor", "units", "start_ns"}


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
    model = log.meta.get("model") if isinstance(log.meta.get("model"), dict) else {}
    meta = {"source": "mcap", "samples_bridged": bridged, "model_frame_mode_hz": model.get("frame_mode_hz"),
            "config": log.meta.get("config") if isinstance(log.meta.get("config"), dict) else None,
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
    return chans, fs, rpm, kp, {"format": "npz", "source": source, "skipped": skipped,
                                "units": _npz_units(data, chans, source)}


def _npz_units(data: dict, chans: dict, source: str) -> dict[str, str]:
    """Each channel's unit: the ``units`` JSON of `rig export`, the simulator's layout
    (``<station>_<y|z>`` m, ``..._vel`` m/s), or '' where the file does not say."""
    if "units" in data and data["units"].shape == ():
        try:
            given = json.loads(str(data["units"]))
        except ValueError:
            given = {}
        if isinstance(given, dict):
            return {k: str(given.get(k, "")) for k in chans}
    if source == "rig simulate":
        return {k: "m/s" if k.endswith("_vel") else "m" for k in chans}
    return {k: "" for k in chans}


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
    """One channel analysed on its own (:func:`analyse_channel`): its windows in time order
    (each at the f_M found: ``rig.lines.RunLines.window_result``), the speed-locked orders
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
    """Each window's lines (rig.detect.window_lines) and the lines of its steady stretches
    (rig.lines.SteadyAverage)."""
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
    """Each window measured at the carriers (rig.detect.measure_at), and the orders of the
    ``learned`` families present in it (rig.detect.active_orders; pass 1 read the others)."""
    out = []
    lp = replace(params, locked_orders=tuple(learned))
    for i0, i1 in spans:
        fr = detect.prepare(x[i0:i1], fs, f_r[i0:i1], angle_rad=angle[i0:i1], params=params)
        act = np.zeros(0)
        if learned:
            orders = run_orders(lp, fs, fr.fr_lo)
            orders = orders[np.abs(orders - np.round(orders)) > 1e-9]     # the integers: read in pass 1
            act = detect.active_orders(fr, orders, detect.threshold(3, params.pfa_sideband, params.floor_bins,
                                                                    dsp.enbw_bins(params.window, i1 - i0)))
        out.append(({f0: detect.measure_at(fr, f0, params.k_max) for f0 in carriers}, act))
    return out


def run_orders(params: DetectParams, fs: float, f_r_min: float) -> np.ndarray:
    """The speed-locked orders whose lines can fall below fs/2 at shaft frequency f_r_min:
    the integers and the families of ``params.locked_orders``."""
    return detect._locked(tuple(params.locked_orders), params.locked_combinations, int(0.5 * fs / f_r_min) + 2)


def analyse_run(chans: dict, fs: float, f_r, angle, *, window_s: float = 1.0,
                params: DetectParams = DetectParams(), f_m_hz: float | None = None, workers: int = 1,
                min_f_r_hz: float = 1.0) -> dict:
    """The run-level analysis of channels on one clock (rig.lines): pass 1 finds each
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
    f_r, angle = speed_and_angle(n, fs, rpm, keyphasor_s)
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
        rig_cfg = data[4].get("config") if isinstance(data[4].get("config"), dict) else cfg
        doc = diagnose_arrays(*data, window_s=window_s, params=params, f_m_hz=f_m_hz,
                              bearings=crb_defect_orders(rig_cfg))
    except ValueError as e:
        raise ValueError(f"input: {e}") from None
    print(format_table(doc))
    if json_path is not None:
        json_path.write_text(json.dumps(_clean(doc), indent=1))
        print(f"wrote {json_path}")
    if plot_dir is not None:
        from rig.plots import diagnose_plots

        chans, fs, rpm, kp, _ = data
        f_r, _ = speed_and_angle(len(next(iter(chans.values()))), fs, rpm, kp)
        stem = json_path.stem if json_path is not None else None
        for p in diagnose_plots(doc, chans, fs, f_r * 60.0, plot_dir, stem=stem):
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


def with_unit(v, unit: str) -> str:
    """An amplitude with its unit, scaled as a machinery engineer reads it (µm, mm/s);
    '(no unit)' where the file gave none."""
    if v is None:
        return "—"
    scale = {"m": (1e6, "µm"), "m/s": (1e3, "mm/s")}.get(unit)
    if scale:
        return f"{v * scale[0]:.4g} {scale[1]}"
    return f"{v:.4g} {unit}" if unit else f"{v:.4g} (no unit)"


def _pct(v) -> str:
    return "—" if v is None else f"{100 * v:.1f} %"


def format_ratios(doc: dict) -> list[str]:
    """The table of the lines at the run's f_M and f_M ± f_r, as ratios to 1X (with 1X in
    the channel's unit), per channel: the paper's Fig. 18 figures."""
    f_ref = doc.get("f_m_reference_hz")
    if f_ref is None:
        return ["(no f_M: give --f-m HZ, e.g. the stator mode of `rig modal`, for the ratios at it)"]
    lines: list[str] = []
    used = sorted({(s.get("at_f_m") or {}).get("windows", 0) for s in doc["summary"].values()} - {0})
    n_txt = "–".join(str(v) for v in (used[0], used[-1])) if len(used) > 1 else (str(used[0]) if used else "0")
    where = "where f_M ± f_r was detected" if any(s["windows_detected"] for s in doc["summary"].values()) \
        else "(f_M ± f_r detected in none: all windows)"
    lines += [f"at the run's f_M = {f_ref:.1f} Hz (ratios to 1X, median over {n_txt} windows {where}):",
              f"{'channel':16s} {'1X (peak)':>14s} {'f_M/1X':>9s} {'(f_M−f_r)/1X':>13s} "
              f"{'(f_M+f_r)/1X':>13s}"]
    for name, s in doc["summary"].items():
        a = s.get("at_f_m") or {}
        amp = with_unit(a.get("amp_1x"), s.get("unit", ""))
        lines.append(f"{name:16s} {amp:>14s} {_pct(a.get('ratio_f_m')):>9s} "
                     f"{_pct(a.get('ratio_lower')):>13s} {_pct(a.get('ratio_upper')):>13s}")
    return lines


def format_table(doc: dict) -> str:
    """The terminal report: the run's f_M, one row per channel (the windows where f_M ± f_r
    were detected at it), the line families of the run, the ratios at f_M, precession."""
    fm = doc.get("f_m") or {}
    lines = [f"{doc['file']}: {doc['duration_s']:g} s at {doc['fs_hz']:g} Hz, windows of "
             f"{doc['window_s']:g} s, speed from {doc['speed_from']}"]
    model = fm.get("model_frame_mode_hz")
    beside = f"; the rig's linear model: frame mode {model:.1f} Hz" if model else ""
    if fm.get("f_m_hz") is not None:
        what = {"stator line": "a stator line (fixed while the speed changed)",
                "given": "given with --f-m"}.get(fm.get("kind"), fm.get("kind"))
        lines.append(f"run's f_M = {fm['f_m_hz']:.1f} Hz: {what}{beside}")
    elif fm.get("steady_run"):
        cands = ", ".join(f"{f:.1f}" for f in fm.get("candidates_hz", [])[:6])
        cands = f"{cands} Hz (a speed change decides; or --f-m)" if cands else "none"
        lines.append(f"run's f_M: not named — at one speed a stator line cannot be told from a whirl or an "
                     f"order; fixed lines that could be f_M: {cands}{beside}")
    else:
        lines.append(f"run's f_M: none — no line stayed fixed in frequency while the speed changed{beside}")
    hdr = (f"{'channel':16s} {'windows':>8s} {'detected':>8s} {'line':>5s} {'ambig.':>6s}  "
           f"{'f_M (Hz)':>9s}  {'rpm range':>13s}  at the run's f_M")
    lines += [hdr, "-" * len(hdr)]
    for name, s in doc["summary"].items():
        f_txt = f"{s['f_m_hz']:9.1f}" if s["f_m_hz"] is not None else f"{'—':>9s}"
        sb = [v for v in (s.get("sidebands") or {}).values() if v.get("significant")]
        if fm.get("f_m_hz") is None:
            verdict = "—"
        elif s["windows_detected"]:
            verdict = f"f_M ± f_r detected in {s['windows_detected']} of {s['windows']} windows"
        elif s["f_m_found"] and sb:
            verdict = "f_M and f_M ± f_r stand out averaged over the windows"
        elif s["f_m_found"]:
            verdict = "f_M line, no f_M ± f_r"
        else:
            verdict = "no line at f_M"
        rr = f"{s['rpm_range'][0]:5.0f}–{s['rpm_range'][1]:<5.0f}" if s["rpm_range"] else f"{'—':>13s}"
        lines.append(f"{name:16s} {s['windows']:8d} {s['windows_detected']:8d} {s['windows_line_only']:5d} "
                     f"{s['windows_ambiguous']:6d}  {f_txt}  {rr:>13s}  {verdict}")
    fams = doc.get("families") or []
    if fams:
        lines += ["", f"lines of the run ({len(fams)} families; JSON: families, summary.<channel>.families):",
                  f"{'kind':14s} {'f (Hz)':>8s} {'rpm range':>13s} {'windows':>7s} {'SNR dB':>6s}  relation"]
        for e in fams[:12]:
            rel = e["role"] if e["role"] else (e["relation"] or "")
            lines.append(f"{e['kind']:14s} {e['f_hz']:8.1f} {e['rpm_range'][0]:6.0f}–{e['rpm_range'][1]:<6.0f} "
                         f"{e['windows']:7d} {e['snr_db']:6.1f}  {rel} [{', '.join(e['channels'][:3])}"
                         f"{', …' if len(e['channels']) > 3 else ''}]")
        if len(fams) > 12:
            lines.append(f"… {len(fams) - 12} more in the JSON")
    lines += [""] + format_ratios(doc)
    if doc.get("precession"):
        lines += ["", "precession (full spectrum of each probe pair, reverse/forward):",
                  f"{'pair':30s} {'1X':>8s} {'f_M':>8s}"]
        for pair, pr in doc["precession"].items():
            def rf(a, b):
                return f"{pr[b] / pr[a]:8.2f}" if pr.get(a) and pr.get(b) is not None else f"{'—':>8s}"
            lines.append(f"{pair:30s} {rf('forward_1x', 'reverse_1x')} {rf('forward_f_m', 'reverse_f_m')}")
    env = doc.get("envelope")
    if env and env["channels"]:
        names = list(env["orders"])
        lines += ["", f"envelope spectrum ({env['band_hz'][0]:g}–{env['band_hz'][1]:g} Hz band) at {env['bearing']}'s "
                      f"kinematic orders, dB over the envelope floor (median of the windows; a healthy "
                      f"bearing shows its own lines, e.g. BPFI from a load turning with the shaft):",
                  f"{'channel':16s} " + " ".join(f"{n + ' ' + format(env['orders'][n], '.3f') + 'X':>14s}" for n in names)]
        for ch, r in env["channels"].items():
            cells = [f"{r[n]['snr_db']:.1f} ({r[n]['f_hz']:.0f} Hz)" if n in r
                     else "—" for n in names]
            lines.append(f"{ch:16s} " + " ".join(f"{c:>14s}" for c in cells))
    return "\n".join(lines)
