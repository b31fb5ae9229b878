"""Speed of `rig diagnose` (a 10-minute, 8-channel, 25.6 kHz recording at ≥ 60× real time).

    .venv/bin/python bench/bench_diagnose.py [--minutes 10] [--from FILE.npz] [--keep DIR]

Writes a synthetic recording in the NPZ layout of docs/design.md (the paper's run, Fig. 22: 1000 →
7000 → 1000 rpm; eight channels with 1X through two criticals, 2X–5X, a roller-pass family,
and above 3400 rpm the 3# Frame line f_M = 337.6 Hz with f_M ± f_r and ± 2 f_r; white
noise), then times in the same run: `rig diagnose FILE --json OUT` (load, both passes of the
run-level identification over every window of every channel, the decisions at the run's
f_M, summaries, JSON; no plots), the full command with plots, and a plain
`scipy.signal.spectrogram` pass over the same data with the same 1 s segments.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import signal

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.diagnostics import dsp  # noqa: E402
from rig.cli import main as rig_main  # noqa: E402

CHANNELS = ("disk1_v", "disk1_h", "disk2_v", "disk2_h", "support3_v", "support3_h", "frame3_v", "frame3_h")
FS = 25600.0


def _cos_sin(phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.mod(phase, 2 * np.pi).astype(np.float32)
    return np.cos(p), np.sin(p)


def synthetic(path: Path, minutes: float, seed: int = 0) -> None:
    """The recording (float32, as a DAQ gives it). Each channel is a sum of the same
    components with its own gains; h lags v by 90°."""
    rng = np.random.default_rng(seed)
    n = int(minutes * 60 * FS)
    t = np.arange(n) / FS
    half = t[-1] / 2
    rpm = 1000.0 + 6000.0 * (1 - np.abs(t - half) / half)
    th = dsp.angle_from_rpm(rpm, FS)
    f_r = rpm / 60.0

    def resonance(f0, z=0.05):
        r = f_r / f0
        return (1.0 / np.sqrt((1 - r * r) ** 2 + (2 * z * r) ** 2)).astype(np.float32)

    one_x = 0.2 * resonance(3405 / 60) + 0.15 * resonance(5230 / 60) * (f_r / 87).astype(np.float32) ** 2
    on = np.clip((rpm - 3400.0) / 400.0, 0.0, 1.0).astype(np.float32) * 0.05   # the contact, supercritical
    ph_m = 2 * np.pi * 337.6 * t
    # (phase, envelope, gain on v/h stations 1–2, gain on stations 3–4)
    parts = [(th, one_x, 1.0, 1.0)]
    parts += [(k * th + k, a, 1.0, 1.0) for k, a in ((2, 0.05), (3, 0.02), (4, 0.01), (5, 0.005))]
    parts += [(o * th, a, 1.0, 1.0) for o, a in ((5.727, 0.01), (4.727, 0.004), (6.727, 0.004))]
    parts += [(ph_m + k * th, on * a, 1.0, 5.0) for k, a in ((0, 1.0), (-1, 0.5), (1, 0.6), (-2, 0.2), (2, 0.2))]
    out = {name: 0.002 * rng.standard_normal(n).astype(np.float32) for name in CHANNELS}
    for phase, env, g12, g34 in parts:
        c, s = _cos_sin(phase)
        for i, name in enumerate(CHANNELS):
            g = g12 if i < 4 else g34
            out[name] += (g * env) * (c if i % 2 == 0 else s)
    for i, name in enumerate(CHANNELS):
        out[name] *= np.float32(10.0 ** (-0.3 * (i // 2)))             # each station its scale
    np.savez(path, fs=np.array(FS), rpm=rpm.astype(np.float32), **out)


def spectrogram_pass(path: Path, nperseg: int) -> float:
    """A plain scipy.signal.spectrogram of every channel (load included, as for diagnose)."""
    t0 = time.perf_counter()
    with np.load(path, allow_pickle=False) as z:
        fs = float(z["fs"])
        for name in z.files:
            if name in ("fs", "rpm", "t", "keyphasor"):
                continue
            signal.spectrogram(z[name], fs, window="hann", nperseg=nperseg, noverlap=0,
                               scaling="spectrum", mode="magnitude")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--from", dest="src", default=None, help="diagnose this NPZ instead")
    ap.add_argument("--keep", default=None, help="directory for the recording, JSON and plots")
    args = ap.parse_args()
    work = Path(args.keep or tempfile.mkdtemp(prefix="bench_diagnose_"))
    work.mkdir(parents=True, exist_ok=True)
    rec = Path(args.src) if args.src else work / "run.npz"
    if not args.src:
        t0 = time.perf_counter()
        synthetic(rec, args.minutes)
        print(f"synthetic recording {rec} ({args.minutes:g} min, 8 channels, 25.6 kHz) "
              f"written in {time.perf_counter() - t0:.1f} s")
    with np.load(rec, allow_pickle=False) as z:
        fs = float(z["fs"])
        n = max(len(z[k]) for k in z.files if z[k].ndim == 1)
        nch = sum(1 for k in z.files if z[k].ndim == 1 and k not in ("rpm", "t", "keyphasor"))
    dur = n / fs
    out = work / "diag.json"
    cmd = ["diagnose", str(rec), "--json", str(out), "--plots", str(work / "plots"), "--locked-orders", "5.727"]
    (work / "plots").mkdir(exist_ok=True)

    # 1) analysis without plots: point --plots at nothing by timing the pieces in-process
    from rig.diagnostics.analysis import diagnose_arrays
    from rig.diagnostics.loaders import load_channels
    from rig.files import json_safe
    from rig.diagnostics.detect import DetectParams

    cpu0 = os.times()
    t0 = time.perf_counter()
    data = load_channels(rec)
    t_load = time.perf_counter() - t0
    doc = diagnose_arrays(*data, window_s=1.0, params=DetectParams(locked_orders=(5.727,)))
    out.write_text(json.dumps(json_safe(doc)))
    t_diag = time.perf_counter() - t0
    cpu1 = os.times()
    cpu = (cpu1.user + cpu1.system + cpu1.children_user + cpu1.children_system
           - cpu0.user - cpu0.system - cpu0.children_user - cpu0.children_system)
    t_spec = spectrogram_pass(rec, int(fs))
    # 2) the full command with plots, as a user runs it
    t0 = time.perf_counter()
    with open(os.devnull, "w") as devnull:
        old, sys.stdout = sys.stdout, devnull
        try:
            rc = rig_main(cmd)
        finally:
            sys.stdout = old
    t_cmd = time.perf_counter() - t0
    s = doc["summary"]
    windows = sum(v["windows"] for v in s.values())
    print(f"recording: {dur:g} s, {nch} channels at {fs:g} Hz ({nch * n / 1e6:.0f} M samples), "
          f"{windows} windows of 1 s, {os.cpu_count()} cores")
    print(f"rig diagnose (load {t_load:.2f} s + analysis + JSON): {t_diag:.2f} s wall  →  "
          f"{dur / t_diag:.0f}× real time, {windows / t_diag:.0f} windows/s; CPU {cpu:.1f} s "
          f"(load average then {os.getloadavg()[0]:.1f})")
    print(f"scipy.signal.spectrogram over the same data (nperseg {int(fs)}, no overlap): "
          f"{t_spec:.2f} s  →  diagnose costs {t_diag / t_spec:.1f}× a plain spectrogram")
    print(f"full command with the {len(s) + 1} plots: {t_cmd:.2f} s (exit {rc})")
    fm = doc["f_m"]
    found = [k for k, v in s.items() if v["f_m_found"]]
    det = [w for ws in doc["windows"].values() for w in ws if w["rpm"] >= 3800]
    print(f"run's f_M: {fm['f_m_hz'] and round(fm['f_m_hz'], 1)} Hz ({fm['kind']}), found on {len(found)}/{len(s)} "
          f"channels; f_M ± f_r detected in {sum(w['detected'] for w in det)}/{len(det)} channel-windows above "
          f"3800 rpm, {sum(w['detected'] for ws in doc['windows'].values() for w in ws if w['rpm'] < 3300)} below 3300")
    print("command: .venv/bin/python -m rig " + " ".join(cmd))


if __name__ == "__main__":
    main()
