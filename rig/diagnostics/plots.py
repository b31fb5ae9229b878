"""Images an engineer would rather look at than read (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def campbell_plot(camp, critical_rpm, stator_hz: float, path: Path) -> None:
    """Campbell diagram: natural frequencies vs speed, forward/backward whirl, 1X line."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 5.5))
    speeds = np.asarray(camp.speeds_rpm)
    nmax = max(len(f) for f in camp.frequencies_hz)
    colors = {"F": "tab:red", "B": "tab:blue", "S": "tab:green"}
    for k in range(nmax):
        pts = [(s, f[k], w[k]) for s, f, w in zip(speeds, camp.frequencies_hz, camp.whirl) if k < len(f)]
        for w in "FBS":
            xs = [p[0] for p in pts if p[2] == w]
            ys = [p[1] for p in pts if p[2] == w]
            if xs:
                ax.plot(xs, ys, ".", ms=3, color=colors[w])
    ax.plot(speeds, speeds / 60.0, "k-", lw=1, label="1X")
    for c in critical_rpm:
        ax.plot([c], [c / 60.0], "ko", mfc="none", ms=9)
        ax.annotate(f"{c:.0f} rpm", (c, c / 60.0), textcoords="offset points", xytext=(6, -12), fontsize=8)
    ax.axhline(stator_hz, color="tab:green", lw=0.6, ls="--")
    ax.annotate(f"3# Frame local mode {stator_hz:.1f} Hz", (speeds[0], stator_hz), textcoords="offset points",
                xytext=(4, 4), fontsize=8, color="tab:green")
    for w, lab in (("F", "forward whirl"), ("B", "backward whirl"), ("S", "stator")):
        ax.plot([], [], ".", color=colors[w], label=lab)
    ax.set_xlabel("rotor speed (rpm)")
    ax.set_ylabel("natural frequency (Hz)")
    ax.set_xlim(speeds[0], speeds[-1])
    ax.set_ylim(0, 450)
    ax.set_title("Campbell diagram (linear model)")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def channel_units(doc: dict) -> dict[str, str]:
    """Each channel's engineering unit as a `rig diagnose` document gives it (its summary's
    ``unit``, or the document's ``units``); '' where it says none."""
    units = doc.get("units") or {}
    return {name: (doc["summary"].get(name) or {}).get("unit") or units.get(name) or ""
            for name in doc["windows"]}


def plot_names(doc: dict, stem: str | None = None) -> dict[str, str]:
    """The file names of `rig diagnose`'s images (``<stem>_waterfall_<channel>.png``,
    ``<stem>_bode.png``), after ``stem`` (the JSON file's, when one is written) or the
    recording they show: two analyses into one folder stay apart."""
    stem = stem or Path(doc.get("file") or "diagnose").stem
    env = (doc.get("envelope") or {}).get("channels") or {}
    return {**{name: f"{stem}_waterfall_{name}.png" for name in doc["windows"]}, "bode": f"{stem}_bode.png",
            **{f"envelope {name}": f"{stem}_envelope_{name}.png" for name in env}}


def diagnose_plots(doc: dict, chans: dict, fs: float, rpm: np.ndarray, out_dir: Path,
                   stem: str | None = None) -> list[Path]:
    """`rig diagnose` images: per channel a waterfall (rpm–frequency map, or time–frequency
    at steady speed) with the orders n·f_r and the f_M ± k·f_r found marked, and one Bode
    plot (1X amplitude and phase lag against rpm), one column per unit (m and m/s never
    share an axis). Named by ``plot_names``."""
    from rig.diagnostics.dsp import rpm_frequency_map, waterfall

    plt = _plt()
    out_dir = Path(out_dir)
    names, units = plot_names(doc, stem), channel_units(doc)
    paths = []
    nper = max(64, int(round(doc["window_s"] * fs)))
    steady = np.ptp(rpm) < 100.0
    f_ref = doc.get("f_m_reference_hz")
    for name, x in chans.items():
        ws = doc["windows"][name]
        f_top = min(0.5 * fs, max(12.0 * rpm.max() / 60.0,
                                  1.3 * ((f_ref or 0.0) + 3.0 * rpm.max() / 60.0)))
        fig, ax = plt.subplots(figsize=(9, 6))
        if steady:
            y, f, a = waterfall(np.asarray(x, float), fs, nperseg=nper, noverlap=0)
            ylab, yw = "time (s)", [0.5 * (w["t_start"] + w["t_end"]) for w in ws]
        else:
            y, f, a = rpm_frequency_map(np.asarray(x, float), fs, rpm, nperseg=nper, noverlap=0,
                                        rpm_step=max(10.0, np.ptp(rpm) / 150.0))
            ylab, yw = "speed (rpm)", [w["rpm"] for w in ws]
        k = f <= f_top
        db = 20 * np.log10(np.maximum(a[:, k], 1e-30))
        top = np.nanmax(db)
        if len(y) > 1:
            mesh = ax.pcolormesh(f[k], y, db, shading="nearest", cmap="viridis", vmin=top - 80, vmax=top)
        else:
            mesh = ax.imshow(db, aspect="auto", extent=(0, f_top, y[0] - 0.5, y[0] + 0.5),
                             cmap="viridis", vmin=top - 80, vmax=top)
        fig.colorbar(mesh, ax=ax, label=f"amplitude (dB re 1 {units[name] or 'unit'} peak)")
        yw = np.asarray(yw)
        det = np.array([w["detected"] for w in ws], bool)
        line = np.array([w["f_m_hz"] is not None and not w["detected"] for w in ws], bool)
        amb = np.array([w["ambiguous"] for w in ws], bool)
        fm = np.array([w["f_m_hz"] if w["f_m_hz"] is not None else np.nan for w in ws], float)
        ax.plot(fm[det], yw[det], "x", color="r", ms=6)
        ax.plot(fm[line], yw[line], "+", color="r", ms=6)
        th = [(s["freq_hz"], yy, s["snr_db"] > w["threshold_sideband_db"] and not s["on_locked_line"])
              for w, yy in zip(ws, yw) if w["f_m_hz"] is not None for s in w["sidebands"]]
        if th:
            sf, sy, sig = (np.array(v) for v in zip(*th))
            sig = sig.astype(bool)
            ax.plot(sf[sig], sy[sig], "o", mfc="none", color="m", ms=5)
            ax.plot(sf[~sig], sy[~sig], "o", mfc="none", color="0.8", ms=3)
        if amb.any() and f_ref:
            ax.plot(np.full(amb.sum(), f_ref), yw[amb], "s", mfc="none", color="orange", ms=5,
                    label="ambiguous (f_M on an order)")
        if steady:
            f_r0 = float(np.median(rpm)) / 60.0
            for n_ord in range(1, min(20, int(f_top / max(f_r0, 1e-9))) + 1):
                ax.axvline(n_ord * f_r0, color="w", lw=0.7, ls="--", alpha=0.8)
        else:
            r = np.linspace(rpm.min(), rpm.max(), 50)
            for n_ord in range(1, 21):                  # orders 1..20
                ax.plot(n_ord * r / 60.0, r, color="w", lw=0.7, ls="--", alpha=0.8)
        ax.plot([], [], "x", color="r", label="f_M (detected)")
        ax.plot([], [], "+", color="r", label="line without sidebands")
        ax.plot([], [], "o", mfc="none", color="m", label="f_M ± k·f_r over threshold")
        ax.plot([], [], "o", mfc="none", color="0.8", ms=3, label="f_M ± k·f_r below")
        ax.plot([], [], color="w", lw=0.7, ls="--", label="orders n·f_r (n ≤ 20)")
        ax.set_xlim(0, f_top)
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel(ylab)
        ax.set_title(f"{name}: waterfall" + (f", f_M ≈ {f_ref:.1f} Hz" if f_ref else ""))
        ax.legend(loc="upper right", fontsize=8, facecolor="0.3", labelcolor="w")
        fig.tight_layout()
        p = out_dir / names[name]
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    by_unit: dict[str, list[str]] = {}
    for name in doc["windows"]:
        by_unit.setdefault(units[name], []).append(name)
    fig, axes = plt.subplots(2, len(by_unit), figsize=(9 * len(by_unit), 7), sharex=True, squeeze=False)
    for (unit, group), (a1, a2) in zip(by_unit.items(), axes.T):
        for name in group:
            ws = doc["windows"][name]
            r = np.array([w["rpm"] for w in ws])
            o = np.argsort(r)
            amp = np.array([w["amp_1x"] for w in ws])[o]
            ph = np.array([w["phase_1x_deg"] for w in ws])[o]
            a1.semilogy(r[o], amp, ".-", ms=3, lw=0.8, label=name)
            a2.plot(r[o], ph, ".", ms=3)
        a1.set_ylabel(f"1X amplitude ({unit}, peak)" if unit else "1X amplitude (peak, channel units)")
        a2.set_ylabel("1X phase lag (deg)")
        a2.set_ylim(0, 360)
        a2.set_yticks(range(0, 361, 90))
        a2.set_xlabel("speed (rpm)")
        a1.legend(fontsize=7, ncol=2)
        a1.grid(alpha=0.3)
        a2.grid(alpha=0.3)
        a1.set_title("Bode plot (1X filtered vectors per window)" + (f": {unit}" if unit else ""))
    fig.tight_layout()
    p = out_dir / names["bode"]
    fig.savefig(p, dpi=100)
    plt.close(fig)
    paths.append(p)
    env = doc.get("envelope") or {}
    for name in env.get("channels") or {}:
        paths.append(envelope_plot(np.asarray(chans[name], float), fs, doc["windows"][name], env, name, units[name],
                                   out_dir / names[f"envelope {name}"]))
    return paths


def envelope_plot(x: np.ndarray, fs: float, windows: list[dict], env: dict, name: str, unit: str,
                  path: Path) -> Path:
    """The envelope spectrum of one channel against order (each window's spectrum over its
    own f_r, averaged: a ramp's lines stay sharp), with the bearing's kinematic orders and
    their first three harmonics as cursors."""
    from rig.diagnostics.dsp import envelope_spectrum

    plt = _plt()
    grid = np.linspace(0.0, 3.2 * max(env["orders"].values()), 2000)
    acc, n = np.zeros_like(grid), 0
    for w in windows:
        i0, i1 = int(round(w["t_start"] * fs)), int(round(w["t_end"] * fs))
        f, a = envelope_spectrum(x[i0:i1], fs, band_hz=tuple(env["band_hz"]))
        acc += np.interp(grid, f / w["f_r_hz"], a ** 2, right=0.0)
        n += 1
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.semilogy(grid, np.sqrt(acc / max(n, 1)) + 1e-30, lw=0.8, color="k")
    colors = {"FTF": "tab:gray", "BPFO": "tab:red", "BPFI": "tab:blue", "BSF": "tab:green"}
    for label, order in env["orders"].items():
        for k in (1, 2, 3):
            ax.axvline(k * order, color=colors.get(label, "tab:purple"), lw=0.8, ls="--" if k > 1 else "-",
                       alpha=0.8, label=f"{label} {order:.3f}X" if k == 1 else None)
    ax.set_xlabel("order (frequency / shaft speed)")
    ax.set_ylabel(f"envelope amplitude ({unit}, peak)" if unit else "envelope amplitude (peak)")
    ax.set_title(f"{name}: envelope spectrum ({env['band_hz'][0]:g}–{env['band_hz'][1]:g} Hz band)\n"
                 f"{env['bearing']}'s kinematic orders: — 1st, -- 2nd and 3rd harmonics", fontsize=10)
    ax.set_xlim(0, grid[-1])
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
