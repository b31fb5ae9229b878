"""The `rig` commands: parse nothing, print a summary, write files. Numerics live in sim/."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def _progress(label: str):
    t0 = time.perf_counter()
    tty = sys.stderr.isatty()
    last = [-1.0]

    def show(frac: float, sim_s: float | None = None) -> None:
        pct = int(frac * 100)
        if pct == last[0] or (not tty and pct < 100 and pct - last[0] < 10):
            return
        last[0] = pct
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        wall = time.perf_counter() - t0
        extra = f"  {sim_s * frac / wall:5.1f}x real time" if sim_s and wall > 0 and frac > 0 else ""
        end = "\n" if (pct >= 100 or not tty) else ""
        print(f"\r{label} [{bar}] {pct:3d}%{extra}", end=end, file=sys.stderr, flush=True)

    return show


def modal(cfg: dict, *, json_path: Path | None = None, plot_path: Path | None = None,
          max_rpm: float = 7000.0, n_speeds: int = 29) -> int:
    """Campbell diagram, critical speeds and the stator local mode of the linear model."""
    from sim import modal as md
    from sim.model import build_model

    model = build_model(cfg)
    speeds = np.linspace(0.0, max_rpm, n_speeds)
    camp = md.campbell(model, speeds, fmax_hz=450.0)
    crit = md.critical_speeds(model, max_rpm=max_rpm)
    f_st0 = md.stator_mode(model, 0.0)
    f_st1 = md.stator_mode(model, max_rpm)
    print(f"critical speeds (forward whirl × 1X): {', '.join(f'{c:.0f} rpm' for c in crit) or 'none'}")
    print(f"stator local mode (3# Frame): {f_st0:.1f} Hz at 0 rpm, {f_st1:.1f} Hz at {max_rpm:.0f} rpm "
          f"({100 * (f_st1 / f_st0 - 1):+.2f} %)")
    print("modes at 0 rpm below 450 Hz:", ", ".join(f"{f:.1f}" for f in camp.frequencies_hz[0][::2]), "Hz")
    doc = {
        "critical_speeds_rpm": crit,
        "stator_mode_hz": f_st0,
        "stator_mode_hz_at_max_rpm": f_st1,
        "campbell": {"speeds_rpm": speeds.tolist(), "frequencies_hz": camp.frequencies_hz,
                     "whirl": camp.whirl},
    }
    if json_path is not None:
        Path(json_path).write_text(json.dumps(doc, indent=1))
        print(f"wrote {json_path}")
    plot_path = Path("campbell.png") if plot_path is None else Path(plot_path)
    from rig.plots import campbell_plot

    campbell_plot(camp, crit, f_st0, plot_path)
    print(f"wrote {plot_path}")
    return 0


def simulate(cfg: dict, *, rpm: float | None = None, ramp: tuple[float, float] | None = None,
             duration: float, fs: float | None = None, out: Path, rig_id: str = "virtual") -> int:
    """Offline run as fast as possible: NPZ with the keys of docs/design.md, or the MCAP file
    the live rig's recorder would write."""
    from sim.calibrate import result_ratios
    from sim.simulate import Profile, Simulator

    out = Path(out)
    if out.suffix.lower() not in (".npz", ".mcap"):
        raise ValueError(f"input: --out {out}: expected a .npz or .mcap file")
    profile = Profile.constant(rpm, duration) if ramp is None else Profile.ramp(ramp[0], ramp[1], duration)
    if out.suffix.lower() == ".mcap":
        from rig.nodes import simulate_to_mcap

        show = _progress("simulate")
        r = simulate_to_mcap(cfg, profile, out, rig_id=rig_id, progress=show)
        show(1.0)
        sim_s = r["sim_s"] + float(cfg["sim"]["settle"])
        print(f"run: {r['sim_s']:g} s (+{cfg['sim']['settle']:g} s settle) in {r['wall_s']:.2f} s "
              f"({sim_s / r['wall_s']:.1f}x real time), {r['events']} contact events, "
              f"contact {100 * r['contact']:.0f} % of the time")
        print(f"wrote {out}: {r['messages']} messages in {r['blocks']} blocks")
        return 0
    t0 = time.perf_counter()
    sim = Simulator(cfg)
    t_build = time.perf_counter() - t0
    show = _progress("simulate")
    res = sim.run(profile, fs=fs, settle=float(cfg["sim"]["settle"]),
                  progress=lambda f: show(f, duration))
    data = res.to_npz_dict()
    np.savez(out, **data)
    st = res.stats
    fs_used = float(fs or cfg["sim"]["fs"])
    print(f"model: {sim.model.ndof} DOF → {st['reduced_dofs']} (Craig–Bampton, modes to {st['cutoff_hz']:.0f} Hz),"
          f" built in {t_build:.1f} s")
    sim_s = duration + float(cfg["sim"]["settle"])
    print(f"run: {sim_s:g} s simulated ({cfg['sim']['settle']:g} s settle) at {fs_used:g} Hz in {st['wall_s']:.2f} s"
          f" ({sim_s / st['wall_s']:.1f}x real time), {st['events']} contact events,"
          f" contact {100 * res.contact.mean():.0f} % of the time")
    if ramp is None:
        print(f"{'station':10s} {'1X (µm)':>9s} {'f_M (Hz)':>9s} {'f_M/1X':>8s} {'(f_M−f_r)/1X':>13s} {'(f_M+f_r)/1X':>13s}")
        for s, r in result_ratios(sim, res, rpm, fs_used).items():
            print(f"{s:10s} {r['amp_1x'] * 1e6:9.3f} {r['f_m_hz']:9.1f} {100 * r['ratio_f_m']:7.1f}% "
                  f"{100 * r['ratio_lower']:12.1f}% {100 * r['ratio_upper']:12.1f}%")
    else:
        for s in ("disk1", "disk2", "support3", "frame3"):
            key = f"{s}_y"
            if key in res.y:
                print(f"{s:10s} peak |y| {np.max(np.abs(res.y[key] - res.y[key].mean())) * 1e6:8.2f} µm")
    print(f"wrote {out}")
    return 0
