"""`rig diagnose FILE`: the summary table, the JSON document and the plots of an analysis;
bad input raises InputError (one line, exit 2 in rig.cli)."""

from __future__ import annotations

import json
import math

import numpy as np

from rig.diagnostics import dsp
from rig.diagnostics.analysis import bearing_orders, crb_defect_orders, diagnose_arrays
from rig.diagnostics.detect import DetectParams
from rig.diagnostics.loaders import load_channels
from rig.errors import InputError
from rig.files import json_safe, output_dir, output_path


def command(cfg: dict, file: str, *, json_out: str | None = None, window_s: float = 1.0,
            channels: list[str] | None = None, plots_dir: str | None = None,
            band: str | None = None, locked_orders: str | None = None,
            pfa: float | None = None, f_m_hz: float | None = None) -> int:
    """`rig diagnose`: print the summary table, write JSON and plots. Bad input raises
    InputError (one line, exit 2 in rig.cli)."""
    try:
        params = _params(cfg, band, locked_orders, pfa)
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"--window must be > 0 s (got {window_s})")
        if f_m_hz is not None and not (math.isfinite(f_m_hz) and f_m_hz > 0):
            raise ValueError(f"--f-m must be > 0 Hz (got {f_m_hz})")
        json_path = output_path(json_out, "--json")
        plot_dir = output_dir(plots_dir, "--plots") if plots_dir else (json_path.parent if json_path else None)
        data = load_channels(file, channels)
        rig_cfg = data[4].get("config") if isinstance(data[4].get("config"), dict) else cfg
        doc = diagnose_arrays(*data, window_s=window_s, params=params, f_m_hz=f_m_hz,
                              bearings=crb_defect_orders(rig_cfg))
    except ValueError as e:
        raise InputError(f"{e}") from None
    print(format_table(doc))
    if json_path is not None:
        json_path.write_text(json.dumps(json_safe(doc), indent=1))
        print(f"wrote {json_path}")
    if plot_dir is not None:
        from rig.diagnostics.plots import diagnose_plots

        chans, fs, rpm, kp, _ = data
        f_r, _ = dsp.speed_and_angle(np.arange(len(next(iter(chans.values())))) / fs, fs, rpm, kp)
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
