"""Calibration of the values the paper does not give against its linear results (§4.1).

Unknowns: the diameters of the Disk 1 span, of the elongated shaft and of its neck to the 3#
journal, and the 3# Frame local stiffness.
Targets: forward critical speeds 3405 and 5230 rpm, stator local mode 337.6 Hz at 0 rpm, and
the order of the modes (paper Fig. 14b: near the first critical Disk 2 vibrates more than Disk 1,
near the second the reverse). Without the last target the fit lands on the mirror solution
(a 10 mm Disk 1 span whose mode comes first).
Run ``python -m sim.calibrate`` to reproduce the numbers in the default rig file.
"""

from __future__ import annotations

import copy
from fractions import Fraction

import numpy as np
from scipy.optimize import least_squares

from . import modal
from .model import build_model

TARGET_CRITICALS_RPM = (3405.0, 5230.0)
TARGET_STATOR_MODE_HZ = 337.6
# the dominant disk must vibrate at least this much more than the other at its critical
# (chosen: clearly dominant, reachable together with the two critical speeds)
MODE_ORDER_MARGIN = (1.5, 1.15)


def mode_order(m, crit: list[float] | None = None) -> tuple[float, float]:
    """Disk 2 / Disk 1 unbalance response at the 1st critical, Disk 1 / Disk 2 at the 2nd."""
    crit = (list(modal.critical_speeds(m) if crit is None else crit) + [np.nan, np.nan])[:2]
    if not np.isfinite(crit).all():
        return 0.0, 0.0
    _, a = modal.unbalance_response(m, np.array(crit), stations=("disk1", "disk2"))
    return a["disk2"][0] / a["disk1"][0], a["disk1"][1] / a["disk2"][1]


def _apply(cfg: dict, p: np.ndarray) -> dict:
    c = copy.deepcopy(cfg)
    c["rotor"]["shaft"][1]["d_out"] = float(p[0])
    c["rotor"]["shaft"][3]["d_out"] = float(p[1])
    c["rotor"]["shaft"][5]["d_out"] = float(p[2])
    c["stator"]["frame3"]["stiffness"] = float(p[3])
    return c


def residuals(cfg: dict) -> np.ndarray:
    m = build_model(cfg)
    crit = modal.critical_speeds(m)
    crit = (crit + [np.inf, np.inf])[:2]
    s1, s2 = mode_order(m, crit)
    # one-sided: zero once the right disk dominates by the margin
    order = [0.05 * max(0.0, np.log(MODE_ORDER_MARGIN[0] / max(s1, 1e-9))),
             0.05 * max(0.0, np.log(MODE_ORDER_MARGIN[1] / max(s2, 1e-9)))]
    return np.array([crit[0] / TARGET_CRITICALS_RPM[0] - 1, crit[1] / TARGET_CRITICALS_RPM[1] - 1,
                     modal.stator_mode(m) / TARGET_STATOR_MODE_HZ - 1, *order])


def calibrate(cfg: dict, verbose: bool = True) -> dict:
    p0 = np.array([cfg["rotor"]["shaft"][1]["d_out"], cfg["rotor"]["shaft"][3]["d_out"],
                   cfg["rotor"]["shaft"][5]["d_out"], cfg["stator"]["frame3"]["stiffness"]])

    def fun(x):
        r = residuals(_apply(cfg, p0 * x))
        if verbose:
            print("  x =", np.round(p0 * x, 7), "residual =", np.round(r, 5), flush=True)
        return r

    sol = least_squares(fun, np.ones(4), bounds=([0.7] * 4, [1.4] * 4), diff_step=2e-3, xtol=1e-6, ftol=1e-6)
    return _apply(cfg, p0 * sol.x)


if __name__ == "__main__":
    import tomllib
    from pathlib import Path

    base = tomllib.loads((Path(__file__).parents[1] / "rig/configs/paper_rig.toml").read_text())
    out = calibrate(base)
    print("shaft span 1 d_out =", out["rotor"]["shaft"][1]["d_out"])
    print("shaft span 2 d_out =", out["rotor"]["shaft"][3]["d_out"])
    print("neck d_out         =", out["rotor"]["shaft"][5]["d_out"])
    print("frame3 stiffness   =", out["stator"]["frame3"]["stiffness"])
    print("residuals          =", residuals(out))


# ---------------------------------------------------------------- nonlinear targets (§4.2)
PAPER_RATIOS_5600 = {"disk1": 0.025, "disk2": 0.192, "support3": 1.012}
PAPER_SIDEBANDS_SUPPORT3_5600 = (0.522, 0.597)   # f_M − f_r, f_M + f_r relative to 1X


# ---------------------------------------------------------------- lines, not humps (the headline)
# The meter of the headline rows: a line at the frame mode and its f_M ± f_r partners, each
# standing over the median of its ± 20 Hz (± 3 Hz left out), the line being the strongest
# one in 300–380 Hz that is not locked to speed. A response locked to the rotation repeats
# after period_revolutions() revolutions (Z f_c / f_r = 63/11 for Table 2's bearing) and holds
# only combinations m·f_r + n·Z·f_c, one of them always near the mode: revisit_spread() below
# PERIODIC says so.
PERIODIC = 0.05




def hann_average(x: np.ndarray, fs: float, seg_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies and the power-averaged amplitude spectrum of consecutive ``seg_s`` Hann
    segments of ``x`` (peak units)."""
    n = int(round(seg_s * fs))
    k = len(x) // n
    if k < 1:
        raise ValueError(f"x: shorter than one segment of {seg_s} s")
    X = x[: k * n].reshape(k, n)
    X = X - X.mean(axis=1, keepdims=True)
    w = np.hanning(n)
    A = np.sqrt(np.mean(np.abs(np.fft.rfft(X * w, axis=1)) ** 2, axis=0)) * 2.0 / w.sum()
    return np.fft.rfftfreq(n, 1.0 / fs), A


def line_prominence_db(f: np.ndarray, A: np.ndarray, f0: float, tol: float) -> tuple[float, float]:
    """(frequency, dB) of the largest bin within ``tol`` of ``f0`` over the median of its
    ± 20 Hz, ± 3 Hz left out."""
    j = np.flatnonzero(np.abs(f - f0) <= tol)
    k = j[np.argmax(A[j])]
    nb = (np.abs(f - f[k]) <= 20.0) & (np.abs(f - f[k]) > 3.0)
    return float(f[k]), float(20.0 * np.log10(A[k] / np.median(A[nb])))


def locked_lines(fr: float, zfc_over_fr: float, fmax: float = 1000.0) -> np.ndarray:
    """The lines locked to speed below ``fmax`` (Hz): orders and roller-pass combinations
    m·f_r + n·Z·f_c (|n| ≤ 3). A periodic response's other lines (its comb at f_r/11, the
    subharmonics within it) are what :func:`revisit_spread` catches."""
    comb = [m * fr + n * zfc_over_fr * fr for m in range(-40, 41) for n in range(-3, 4)]
    L = np.array(comb)
    return L[(L > 0) & (L < fmax)]


def frame_line_row(x_y: np.ndarray, x_z: np.ndarray, fs: float, rpm: float, zfc_over_fr: float,
                   exclude_hz: float = 2.5) -> dict:
    """The headline's row at one station (y and z records of a steady run at ``rpm``): the
    better direction's strongest line in 300–380 Hz farther than ``exclude_hz`` from every
    locked line (a 1 s Hann main lobe is ± 2 Hz wide), the prominence (dB) of it and of its
    ± f_r partners, and ``ok`` when it is the frame mode (± 1.5 %) and all three stand
    ≥ 10 dB."""
    fr = rpm / 60.0
    L = locked_lines(fr, zfc_over_fr)
    best = None
    for ax, x in (("y", x_y), ("z", x_z)):
        f, A = hann_average(x, fs)
        free = (f >= 300) & (f <= 380) & (np.min(np.abs(f[:, None] - L[None, :]), axis=1) > exclude_hz)
        j = np.flatnonzero(free)
        fm = float(f[j[np.argmax(A[j])]])
        p = (line_prominence_db(f, A, fm, 0.5)[1], line_prominence_db(f, A, fm - fr, 1.0)[1],
             line_prominence_db(f, A, fm + fr, 1.0)[1])
        r = {"axis": ax, "f_m": fm, "dB": p,
             "ok": abs(fm / TARGET_STATOR_MODE_HZ - 1) <= 0.015 and min(p) >= 10.0}
        if best is None or (r["ok"], min(p)) > (best["ok"], min(best["dB"])):
            best = r
    return best


def fm_over_1x(x_y: np.ndarray, x_z: np.ndarray, fs: float, rpm: float) -> float:
    """Largest bin within 5 Hz of the frame mode (337.6 Hz) over the 1X bin, the better direction."""
    out = 0.0
    for x in (x_y, x_z):
        f, A = hann_average(x, fs)
        a1 = A[np.argmin(np.abs(f - rpm / 60.0))]
        out = max(out, float(A[np.abs(f - TARGET_STATOR_MODE_HZ) <= 5.0].max() / a1))
    return out


def period_revolutions(zfc_over_fr: float) -> int:
    """Revolutions after which the roller set is back in the same place relative to the
    shaft: the denominator of Z·f_c/f_r."""
    return Fraction(zfc_over_fr).limit_denominator(200).denominator


def revisit_spread(y: np.ndarray, shaft_angle: np.ndarray, revolutions: int) -> float:
    """Spread of ``y`` sampled once every ``revolutions`` shaft turns, over y's own spread
    (×√2): 0 for a response that repeats after that many turns, about 1 for one that does
    not."""
    rev = np.flatnonzero(np.diff(np.floor(np.asarray(shaft_angle) / (2 * np.pi))) > 0)[::revolutions]
    y = np.asarray(y, float)
    return float(np.std(y[rev]) / (np.std(y) * np.sqrt(2))) if len(rev) > 2 else float("nan")


def line_ratios(x: np.ndarray, fs: float, rpm: float, *, f_m_band=(327.0, 348.0),
                cage_ratio: float | None = None, rollers: int = 14) -> dict:
    """1X amplitude and the f_M line (largest peak in ``f_m_band``, Hz) with its sidebands
    f_M ± f_r, from a Hann-windowed amplitude spectrum of a steady-speed record (peak units);
    ``x`` of shape (records, n): the power-averaged spectrum of consecutive records (a chaotic
    response's bins scatter like noise: one record's sideband reads ±5 dB).
    Bins within 1.5 Hz of an order n·f_r are not taken as f_M, nor (with ``cage_ratio``)
    bins within 1.5 Hz of a roller-pass combination m·f_r + n·Z·f_c (|m| ≤ 12, |n| ≤ 3):
    those lines are locked to speed, f_M is not."""
    x = np.atleast_2d(np.asarray(x, float))
    x = x - x.mean(axis=1, keepdims=True)
    n = x.shape[1]
    w = np.hanning(n)
    X = np.sqrt(np.mean(np.abs(np.fft.rfft(x * w, axis=1)) ** 2, axis=0)) * 2.0 / w.sum()
    f = np.fft.rfftfreq(n, 1.0 / fs)
    fr = rpm / 60.0

    locked = [k * fr for k in range(1, 40)]
    if cage_ratio is not None:
        fvc = rollers * cage_ratio * fr
        locked += [m * fr + n * fvc for m in range(-12, 13) for n in (-3, -2, -1, 1, 2, 3)]
    locked = np.array([v for v in locked if v > 0])

    def peak(lo, hi, exclude_orders=False):
        sel = (f >= lo) & (f <= hi)
        if exclude_orders:
            sel &= np.min(np.abs(f[:, None] - locked[None, :]), axis=1) > 1.5
        i = np.nonzero(sel)[0]
        k = i[np.argmax(X[i])]
        return f[k], X[k]

    _, a1 = peak(fr - 1.5, fr + 1.5)
    fm, am = peak(*f_m_band, exclude_orders=True)
    _, lo = peak(fm - fr - 2.0, fm - fr + 2.0)
    _, hi = peak(fm + fr - 2.0, fm + fr + 2.0)
    return {"amp_1x": a1, "f_m_hz": fm, "amp_f_m": am, "ratio_f_m": am / a1,
            "ratio_lower": lo / a1, "ratio_upper": hi / a1}


def nonlinear_ratios(cfg: dict, rpm: float, *, duration: float = 2.0, settle: float = 1.0,
                     stations=("disk1", "disk2", "support3", "frame3"), axis: str = "y",
                     f_m_band=(327.0, 348.0), records: int = 1) -> dict:
    """Steady run at ``rpm`` and the f_M line ratios at each station (paper Fig. 18), from
    ``records`` consecutive records of ``duration`` s (power-averaged spectra)."""
    from .simulate import Profile, Simulator

    sim = Simulator(cfg)
    res = sim.run(Profile.constant(rpm, duration * records), settle=settle)
    out = result_ratios(sim, res, rpm, float(cfg["sim"]["fs"]), stations=stations, axis=axis,
                        f_m_band=f_m_band, records=records)
    out["contact_fraction"] = float(res.contact.mean())
    return out


def result_ratios(sim, res, rpm: float, fs: float, *, stations=("disk1", "disk2", "support3", "frame3"),
                  axis: str = "y", f_m_band=(327.0, 348.0), records: int = 1) -> dict:
    """``line_ratios`` of each station of a steady run (split into ``records`` equal
    records), skipping that rig's roller-pass lines."""
    crb = sim.model.crb
    kw = {"cage_ratio": crb.cage_ratio, "rollers": crb.rollers} if crb is not None else {}
    out = {}
    for s in stations:
        if f"{s}_{axis}" in res.y:
            y = res.y[f"{s}_{axis}"]
            m = len(y) // records
            out[s] = line_ratios(y[: m * records].reshape(records, m), fs, rpm, f_m_band=f_m_band, **kw)
    return out
