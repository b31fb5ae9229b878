"""Parameter study of the unpublished stator, housing and bearing values against the paper's
nonlinear results at 5600 rpm (§4.2, Fig. 18), the linear calibration held fixed.

    .venv/bin/python bench/study_nonlinear_calibration.py --preset topology --out study/
    .venv/bin/python bench/study_nonlinear_calibration.py --axis stator.frame3.modal_mass=6,8,12 \\
        --axis support3.housing_mass=1,4 --fixed stator.frame3.carries_support=true --out study/
    .venv/bin/python bench/study_nonlinear_calibration.py --plot study/study.csv

Each point of the grid (``--axis`` values crossed, ``--fixed`` on top of the default rig):

1. re-tunes ``stator.frame3.stiffness`` so that the 3# Frame mode (the mode with the largest
   kinetic-energy share in the frame) is at 337.6 Hz (± 0.1 %); a point where no stiffness
   in 10⁵–10¹⁰ N/m puts that mode there is dropped;
2. checks the linear rows: forward criticals 3405 / 5230 rpm ± 3 %, unbalance-response
   peaks 3430 / 5210 rpm ± 3 % and the frame mode within 1 % from 0 to 7000 rpm (points
   outside are kept in the table, marked, and run on only with --run-all);
3. runs 5600 rpm at two settle times (1.0 and 1.3 s), each four power-averaged 2 s records
   (the response is chaotic: a single settle reads tens of percent off), and the rows that pass
   now: 2500 rpm support3 f_M/1X < 10 %, zero clearance f_M/1X < 2 %, and
   ``stator.frame3.stiffness_scale=1.21`` → f_M + 10 ± 2 % (frame3, two 4 s records); and how
   far f_M and f_M ± f_r stand out at support3 (dB over the median of their ± 20 Hz: a
   combination line, or a resonance hump that happens to sit there);
4. scores the distance to the paper: rms of ln(ours / paper) over disk1, disk2, support3 f_M/1X
   and the support3 sidebands f_M ∓ f_r (0 = the paper; ln 2 = a factor two on average).

Results: one CSV row per point (appended as it runs), ``study.json``, and ``study.png``:
each point's ratios against the paper's.
"""

from __future__ import annotations

import argparse
import copy
import csv
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from rig.config import load_config
from sim import modal
from sim.calibrate import PAPER_RATIOS_5600, PAPER_SIDEBANDS_SUPPORT3_5600, nonlinear_ratios
from sim.model import build_model

TARGET_HZ = 337.6
CRITS = (3405.0, 5230.0)
PEAKS = (3430.0, 5210.0)
SETTLES = (1.0, 1.3)
PAPER = {"disk1": PAPER_RATIOS_5600["disk1"], "disk2": PAPER_RATIOS_5600["disk2"],
         "support3": PAPER_RATIOS_5600["support3"], "s3_lower": PAPER_SIDEBANDS_SUPPORT3_5600[0],
         "s3_upper": PAPER_SIDEBANDS_SUPPORT3_5600[1]}

PRESETS = {
    # the frame's one-mode superelement beside the housing (the default topology) against
    # the support standing on it (housing —K3— frame —k— casing)
    "topology": {
        "parallel": ({"stator.frame3.carries_support": [False]},
                     {"stator.frame3.modal_mass": [1.0, 3.0], "stator.frame3.coupling": [0.2, 0.8],
                      "support3.housing_mass": [1.0, 4.0, 10.0]}),
        "series": ({"stator.frame3.carries_support": [True]},
                   {"stator.frame3.modal_mass": [6.0, 8.0, 12.0, 16.0],
                    "stator.frame3.coupling": [0.0, 0.3], "support3.housing_mass": [1.0, 4.0]}),
    },
    # the whole study of docs/calibration.md (≈ 60 points, ≈ 15 min niced on this machine)
    "readme": {
        "parallel": ({}, {"stator.frame3.modal_mass": [1.0, 3.0], "stator.frame3.coupling": [0.2, 0.4, 0.8],
                          "support3.housing_mass": [1.0, 4.0, 7.0, 10.0]}),
        "series": ({"stator.frame3.carries_support": [True]},
                   {"stator.frame3.modal_mass": [8.0, 12.0, 16.0, 24.0],
                    "stator.frame3.coupling": [0.0, 0.3], "support3.housing_mass": [1.0, 4.0]}),
        "contact": ({}, {"damping.bearing": [True, False], "bearing3.static_load": [5.0, 10.0]}),
        "series contact": ({"stator.frame3.carries_support": [True], "stator.frame3.modal_mass": [24.0],
                            "stator.frame3.coupling": [0.3], "support3.housing_mass": [4.0]},
                           {"damping.bearing": [True, False], "bearing3.static_load": [5.0, 10.0]}),
        "film": ({}, {"bearing3.film_damping": [100.0, 200.0, 300.0, 500.0], "damping.bearing": [True, False]}),
        "series film": ({"stator.frame3.carries_support": [True], "stator.frame3.modal_mass": [24.0],
                         "stator.frame3.coupling": [0.3], "support3.housing_mass": [4.0]},
                        {"bearing3.film_damping": [100.0, 300.0, 1000.0]}),
    },
}


def _parse_value(s: str):
    low = s.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return float(s)
    except ValueError:
        return s


def _sets(point: dict) -> list[str]:
    return [f"{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in point.items()]


def tune_frame(cfg: dict) -> tuple[float, float] | None:
    """Frame 3 stiffness (N/m) putting its mode at 337.6 Hz, and that frequency; secant on
    log k against log f. None when it cannot be placed."""
    fr = cfg["stator"]["frame3"]

    def f_of(k):
        fr["stiffness"] = k
        return modal.stator_mode(build_model(cfg))

    k0 = fr["stiffness"]
    f0 = f_of(k0)
    k1 = k0 * (TARGET_HZ / f0) ** 2
    for _ in range(8):
        if not 1e5 < k1 < 1e10:
            return None
        f1 = f_of(k1)
        if abs(f1 / TARGET_HZ - 1) < 1e-3:
            return k1, f1
        slope = math.log(f1 / f0) / math.log(k1 / k0) if k1 != k0 and f1 != f0 else 0.5
        slope = slope if 0.05 < slope < 1.0 else 0.5
        k0, f0 = k1, f1
        k1 = k1 * (TARGET_HZ / f1) ** (1.0 / slope)
    return None


def criticals_near(m, targets=CRITS) -> list[float]:
    """Forward criticals by fixed point Ω ← 60 f_k(Ω) from the targets (f_k slowly varying)."""
    out = []
    for k, s in enumerate(targets):
        for _ in range(4):
            s_new = 60.0 * modal._forward_freqs(m, s)[k]
            if abs(s_new - s) < 0.5:
                s = s_new
                break
            s = s_new
        out.append(float(s))
    return out


def unbalance_peaks(m) -> list[float]:
    from scipy.signal import find_peaks
    speeds, amp = modal.unbalance_response(m, np.arange(2000, 6501, 10), stations=("disk1", "disk2"))
    total = amp["disk1"] + amp["disk2"]
    pk, _ = find_peaks(np.log(total), prominence=1.0)
    return sorted(float(s) for s in speeds[pk])


def line_snr(x: np.ndarray, fs: float, f0: float, *, half: float = 2.0, floor: float = 20.0) -> float:
    """How far the line at ``f0`` stands out (dB): the power-averaged Hann spectrum of the
    records ``x`` (records × n), largest bin within ± ``half`` Hz over the median of the bins
    3–``floor`` Hz away. A resonance hump reads a few dB, a combination line tens."""
    x = x - x.mean(axis=1, keepdims=True)
    w = np.hanning(x.shape[1])
    X = np.sqrt(np.mean(np.abs(np.fft.rfft(x * w, axis=1)) ** 2, axis=0))
    f = np.fft.rfftfreq(x.shape[1], 1.0 / fs)
    d = np.abs(f - f0)
    return float(20 * np.log10(X[d <= half].max() / np.median(X[(d > 3.0) & (d <= floor)])))


def run_5600(cfg: dict, settle: float, records: int = 4, duration: float = 2.0) -> dict:
    """``sim.calibrate.nonlinear_ratios`` at 5600 rpm plus, at support3, how far f_M and
    f_M ± f_r stand out of their neighbourhood (``line_snr``)."""
    from sim.calibrate import result_ratios
    from sim.simulate import Profile, Simulator

    rpm, fs = 5600.0, float(cfg["sim"]["fs"])
    sim = Simulator(cfg)
    res = sim.run(Profile.constant(rpm, duration * records), settle=settle)
    out = result_ratios(sim, res, rpm, fs, records=records)
    out["contact_fraction"] = float(res.contact.mean())
    y = res.y["support3_y"]
    m = len(y) // records
    y = y[: m * records].reshape(records, m)
    s3 = out["support3"]
    for q, f0 in (("snr_fm_db", s3["f_m_hz"]), ("snr_lower_db", s3["f_m_hz"] - rpm / 60.0),
                  ("snr_upper_db", s3["f_m_hz"] + rpm / 60.0)):
        s3[q] = line_snr(y, fs, f0)
    return out


def score(r: dict) -> float:
    return float(np.sqrt(np.mean([math.log(max(r[k], 1e-6) / PAPER[k]) ** 2 for k in PAPER])))


def evaluate(point: dict, *, quick: bool = False, run_all: bool = False) -> dict:
    t0 = time.perf_counter()
    row = {k: v for k, v in point.items()}
    cfg = load_config(sets=_sets(point))
    tuned = tune_frame(cfg)
    if tuned is None:
        row.update(status="no 337.6 Hz frame mode", wall_s=time.perf_counter() - t0)
        return row
    row["frame3_stiffness"], row["frame3_mode_hz"] = tuned
    m = build_model(cfg)
    cr = criticals_near(m)
    pk = unbalance_peaks(m)
    row["crit1_rpm"], row["crit2_rpm"] = cr
    row["peaks_rpm"] = " ".join(f"{p:.0f}" for p in pk)
    lin_ok = (all(abs(c / t - 1) <= 0.03 for c, t in zip(cr, CRITS)) and len(pk) == 2
              and all(abs(p / t - 1) <= 0.03 for p, t in zip(pk, PEAKS)))
    # the frame mode "nearly constant" with speed (test_calibration_linear: < 1 % to 7000 rpm)
    row["frame_mode_drift_7000"] = modal.stator_mode(m, 7000.0) / tuned[1] - 1.0
    lin_ok = lin_ok and abs(row["frame_mode_drift_7000"]) < 0.01
    row["linear_ok"] = lin_ok
    if not lin_ok and not run_all:
        row.update(status="linear rows off", wall_s=time.perf_counter() - t0)
        return row
    runs = []
    for settle in SETTLES[:1] if quick else SETTLES:
        runs.append(run_5600(cfg, settle))
    keys = {"disk1": ("disk1", "ratio_f_m"), "disk2": ("disk2", "ratio_f_m"),
            "support3": ("support3", "ratio_f_m"), "frame3": ("frame3", "ratio_f_m"),
            "s3_lower": ("support3", "ratio_lower"), "s3_upper": ("support3", "ratio_upper"),
            "f_m_hz": ("frame3", "f_m_hz")}
    for name, (st, q) in keys.items():
        vals = [r[st][q] for r in runs]
        row[name] = float(np.mean(vals))
        row[name + "_spread"] = float(np.ptp(vals))
    for q in ("snr_fm_db", "snr_lower_db", "snr_upper_db"):
        row["s3_" + q] = float(np.mean([r["support3"][q] for r in runs]))
    row["contact_fraction"] = float(np.mean([r["contact_fraction"] for r in runs]))
    for st in ("disk1", "disk2", "support3", "frame3"):   # µm, first settle: what the ratios divide
        row[f"{st}_1x_um"] = float(runs[0][st]["amp_1x"] * 1e6)
        row[f"{st}_fm_um"] = float(runs[0][st]["amp_f_m"] * 1e6)
    row["score"] = score(row)
    row["sub2500_support3"] = nonlinear_ratios(cfg, 2500.0, stations=("support3",))["support3"]["ratio_f_m"]
    c0 = copy.deepcopy(cfg)
    c0["bearing3"]["clearance"] = 0.0
    z = nonlinear_ratios(c0, 5600.0, records=4)
    row["zero_clearance_max"] = max(z[s]["ratio_f_m"] for s in ("disk1", "disk2", "support3", "frame3"))
    if not quick:
        def f_m(c):
            r = nonlinear_ratios(c, 5600.0, duration=4.0, records=2, stations=("frame3",),
                                 f_m_band=(300.0, 420.0))
            return r["frame3"]["f_m_hz"]
        c1 = copy.deepcopy(cfg)
        c1["stator"]["frame3"]["stiffness_scale"] = 1.21
        row["scale121_shift"] = f_m(c1) / f_m(cfg) - 1.0
    row["passing_rows_ok"] = bool(lin_ok and row["sub2500_support3"] < 0.10 and row["zero_clearance_max"] < 0.02
                                  and (quick or abs(row["scale121_shift"] - 0.10) <= 0.02))
    row.update(status="ok", wall_s=time.perf_counter() - t0)
    return row


def grid(fixed: dict, axes: dict) -> list[dict]:
    names = list(axes)
    out = []
    for combo in itertools.product(*(axes[n] for n in names)):
        p = {k: v[0] if isinstance(v, list) else v for k, v in fixed.items()}
        p.update(zip(names, combo))
        out.append(p)
    return out


COLUMNS = ["group", "stator.frame3.carries_support", "stator.frame3.modal_mass", "stator.frame3.coupling",
           "support3.housing_mass"]


def write_csv(rows: list[dict], path: Path) -> None:
    cols = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def read_csv(path: Path) -> list[dict]:
    with path.open() as fh:
        return [{k: _parse_value(v) if v != "" else None for k, v in r.items()} for r in csv.DictReader(fh)]


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r.get("status") == "ok"]
    if not ok:
        return
    groups = sorted({str(r.get("group")) for r in ok})
    colors = dict(zip(groups, plt.cm.tab10.colors))
    passing = [r for r in ok if r.get("passing_rows_ok") in (True, "True")]
    fig, ax = plt.subplots(2, 2, figsize=(14, 10.5))
    ax = ax.ravel()
    for r in ok:
        c = colors[str(r.get("group"))]
        mk = "o" if r in passing else "x"
        ax[0].errorbar(r["disk2"], r["support3"], xerr=0.5 * r["disk2_spread"], yerr=0.5 * r["support3_spread"],
                       fmt=mk, color=c, ms=5, lw=0.6)
        ax[1].errorbar(r["s3_lower"], r["s3_upper"], xerr=0.5 * r["s3_lower_spread"],
                       yerr=0.5 * r["s3_upper_spread"], fmt=mk, color=c, ms=5, lw=0.6)
        ax[2].plot(min(r["s3_lower"], r["s3_upper"]), min(r["s3_snr_lower_db"], r["s3_snr_upper_db"]), mk,
                   color=c, ms=5)
    ax[0].plot(PAPER["disk2"], PAPER["support3"], "r*", ms=16, label="paper")
    ax[1].plot(PAPER["s3_lower"], PAPER["s3_upper"], "r*", ms=16, label="paper")
    ax[2].plot(min(PAPER["s3_lower"], PAPER["s3_upper"]), 20.0, "r*", ms=16, label="paper: distinct lines (level not stated)")
    ax[2].axhline(12.0, color="k", lw=0.8, ls="--")
    ax[2].text(1.1e-2, 12.5, "12 dB (rig.detect threshold, its own floor estimate)", fontsize=8)
    for a, (xl, yl) in zip(ax[:3], [("disk2 f_M/1X", "support3 f_M/1X"),
                                    ("support3 (f_M − f_r)/1X", "support3 (f_M + f_r)/1X"),
                                    ("weaker support3 sideband / 1X", "weaker sideband over its ± 20 Hz (dB)")]):
        a.set_xscale("log")
        if a is not ax[2]:
            a.set_yscale("log")
        a.set_xlabel(xl)
        a.set_ylabel(yl)
        a.grid(True, which="both", alpha=0.3)
    for g in groups:
        ax[0].plot([], [], "o", color=colors[g], label=g)
    ax[0].plot([], [], "kx", label="a linear or passing row fails")
    ax[0].legend(fontsize=8)
    ax[2].legend(fontsize=8)
    ax[0].set_title("f_M share at 5600 rpm (bars: two settle times)")
    ax[1].set_title("support3 sidebands at 5600 rpm")
    ax[2].set_title("sidebands: lines or a broadband hump?")
    best = sorted(passing, key=lambda r: r["score"])[:5]
    keys = list(PAPER)
    x = np.arange(len(keys))
    wid = 0.8 / (len(best) + 1)
    ax[3].bar(x, [PAPER[k] for k in keys], wid, color="r", label="paper")
    for i, r in enumerate(best):
        lab = f"#{int(r['point'])} {r.get('group')}: score {r['score']:.2f}"
        ax[3].bar(x + (i + 1) * wid, [r[k] for k in keys], wid, label=lab, alpha=0.8)
    ax[3].set_yscale("log")
    ax[3].set_xticks(x + 0.4, keys, rotation=20)
    ax[3].set_ylabel("ratio to 1X")
    ax[3].set_title("best points with every row passing (score: rms ln(ours/paper))")
    ax[3].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"plot: {path}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", choices=sorted(PRESETS))
    ap.add_argument("--axis", action="append", default=[], help="dotted.key=v1,v2,... (crossed)")
    ap.add_argument("--fixed", action="append", default=[], help="dotted.key=value on every point")
    ap.add_argument("--group", default="custom", help="label of an --axis grid in the table/plot")
    ap.add_argument("--quick", action="store_true", help="one settle time, no stiffness_scale row")
    ap.add_argument("--run-all", action="store_true", help="run the nonlinear rows on points whose linear rows are off too")
    ap.add_argument("--out", default="study", help="directory for study.csv/json/png")
    ap.add_argument("--plot", metavar="CSV", help="only redraw the plot from a CSV")
    a = ap.parse_args(argv)
    if a.plot:
        plot(read_csv(Path(a.plot)), Path(a.plot).with_suffix(".png"))
        return 0
    points: list[tuple[str, dict]] = []
    if a.preset:
        for g, (fixed, axes) in PRESETS[a.preset].items():
            points += [(g, p) for p in grid(fixed, axes)]
    if a.axis or a.fixed:
        fixed = {k: _parse_value(v) for k, v in (s.split("=", 1) for s in a.fixed)}
        axes = {k: [_parse_value(x) for x in v.split(",")] for k, v in (s.split("=", 1) for s in a.axis)}
        points += [(a.group, p) for p in grid(fixed, axes)]
    if not points:
        ap.error("give --preset or --axis/--fixed")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "study.csv"
    rows = read_csv(csv_path) if csv_path.exists() else []
    n0 = len(rows)
    t_start = time.perf_counter()
    for i, (g, p) in enumerate(points):
        row = {"point": n0 + i, "group": g, **evaluate(p, quick=a.quick, run_all=a.run_all)}
        rows.append(row)
        write_csv(rows, csv_path)
        eta = (time.perf_counter() - t_start) / (i + 1) * (len(points) - i - 1)
        desc = " ".join(f"{k.split('.')[-1]}={v}" for k, v in p.items())
        if row["status"] == "ok":
            msg = (f"disk1 {row['disk1']:.3f} disk2 {row['disk2']:.3f} s3 {row['support3']:.3f} "
                   f"sb {row['s3_lower']:.3f}/{row['s3_upper']:.3f} fr3 {row['frame3']:.2f} "
                   f"snr {row['s3_snr_fm_db']:.0f}/{row['s3_snr_lower_db']:.0f}/{row['s3_snr_upper_db']:.0f} dB "
                   f"score {row['score']:.2f} rows {'ok' if row['passing_rows_ok'] else 'FAIL'}"
                   f" (drift {row['frame_mode_drift_7000'] * 100:+.1f} %)")
        else:
            msg = row["status"] + (f" crit {row.get('crit1_rpm', 0):.0f}/{row.get('crit2_rpm', 0):.0f}"
                                   f" peaks {row.get('peaks_rpm', '')}" if "crit1_rpm" in row else "")
        print(f"[{i + 1}/{len(points)}] {g} {desc}: {msg} ({row['wall_s']:.0f} s, eta {eta / 60:.1f} min)",
              flush=True)
    (out / "study.json").write_text(json.dumps({"paper": PAPER, "settles_s": SETTLES, "rows": rows}, indent=1,
                                               default=str))
    plot(rows, out / "study.png")
    best = sorted((r for r in rows if r.get("status") == "ok"), key=lambda r: r["score"])[:5]
    for r in best:
        print("best:", {k: r[k] for k in r if not k.endswith("_spread")})
    return 0


if __name__ == "__main__":
    sys.exit(main())
