"""The rotor's non-synchronous whirl at 5600 rpm against the paper's f_M ratios (§4.2, Fig. 18).

    PYTHONPATH=. .venv/bin/python bench/study_whirl.py --row 'default:' \\
        --row 'xi 0.05 at 37.5 Hz: damp=0.05@37.5/0.02@337.6' --out study_whirl.csv

Each ``--row 'label: key=value, key=value'`` is the default rig with those ``--set`` values;
``damp=XI_A@F_A/XI_B@F_B`` picks the Rayleigh damping (paper eq. 31) through two points of
ξ(f) = α/(2ω) + βω/2 and writes it as the rig's ``damping.ratio/f1/f2`` (the same α, β).
Every row runs 5600 rpm at two settle times (1.0, 1.3 s), each four power-averaged 2 s records
(the measurement of ``bench/study_nonlinear_calibration.py``), and reports the means of:
disk1/disk2/support3 f_M/1X, the support3 sidebands f_M ∓ f_r, and at disk2 the whirl — the
largest line in 20–80 Hz away from 1X, its amplitude (µm, vertical; and horizontal) and its
direction (F/B: the larger of ± f_w in the spectrum of y + i z; a planar line reads about equal)
— with its partner f_r − f_w; the journal's contact fraction; and
ξ of the damped linear modes at 5600 rpm near 38, 60 and 87 Hz.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time

import numpy as np

from rig.config import load_config
from sim import modal
from sim.calibrate import result_ratios
from sim.model import build_model
from sim.simulate import Profile, Simulator

RPM = 5600.0
SETTLES = (1.0, 1.3)


def rayleigh_sets(spec: str) -> list[str]:
    """'xa@fa/xb@fb' → damping.ratio/f1/f2 giving ξ(fa) = xa and ξ(fb) = xb."""
    (xa, fa), (xb, fb) = [tuple(float(v) for v in p.split("@")) for p in spec.split("/")]
    wa, wb = 2 * math.pi * fa, 2 * math.pi * fb
    # ξ = α/(2ω) + βω/2 at the two points
    A = np.array([[1 / (2 * wa), wa / 2], [1 / (2 * wb), wb / 2]])
    alpha, beta = np.linalg.solve(A, [xa, xb])
    if alpha < 0 or beta <= 0:
        raise SystemExit(f"{spec}: α = {alpha:.3g}, β = {beta:.3g} (need α ≥ 0, β > 0)")
    # the same α, β as equal ratio r at f1 < f2: the roots of β ω² − 2 r ω + α = 0 with r = xb
    w_other = alpha / (beta * wb)
    f1, f2 = sorted((w_other / (2 * math.pi), fb))
    return [f"damping.ratio={xb:.6g}", f"damping.f1={f1:.6g}", f"damping.f2={f2:.6g}"]


def parse_row(text: str) -> tuple[str, list[str]]:
    label, _, rest = text.partition(":")
    sets = []
    for item in (s.strip() for s in rest.split(",")):
        if not item:
            continue
        if item.startswith("damp="):
            sets += rayleigh_sets(item[5:])
        else:
            sets.append(item)
    return label.strip(), sets


def modal_xi(m, rpm=None, near=(38.0, 60.0, 87.0)) -> dict:
    """ξ of the damped rotor modes at ``rpm`` closest to the frequencies ``near``."""
    n = m.ndof
    W = (RPM if rpm is None else rpm) * modal.RPM
    import scipy.linalg as sla
    A = np.zeros((2 * n, 2 * n))
    B = np.eye(2 * n)
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -m.K_crb_linear
    A[n:, n:] = -(m.C + W * m.G)
    B[n:, n:] = m.M
    lam = sla.eigvals(A, B)
    lam = lam[(lam.imag > 1.0) & (-lam.real / np.abs(lam) < 0.5)]   # skip overdamped roots
    xi = -lam.real / np.abs(lam)
    fd = lam.imag / (2 * np.pi)
    out = {}
    for f0 in near:
        k = int(np.argmin(np.abs(fd - f0)))
        out[f"xi_{f0:.0f}"] = float(xi[k])
    return out


def spectrum(x: np.ndarray, fs: float, records: int):
    m = len(x) // records
    x = x[: m * records].reshape(records, m)
    x = x - x.mean(axis=1, keepdims=True)
    w = np.hanning(m)
    X = np.fft.fft(x * w, axis=1)
    P = np.sqrt(np.mean(np.abs(X) ** 2, axis=0)) * 2.0 / w.sum()
    return np.fft.fftfreq(m, 1.0 / fs), P


def whirl(res, fs: float, records: int = 4) -> dict:
    fr = RPM / 60.0
    f, Y = spectrum(res.y["disk2_y"], fs, records)
    pos = f > 0
    sel = pos & (f >= 20.0) & (f <= 80.0) & (np.abs(f - fr) > 3.0)
    i = np.nonzero(sel)[0]
    k = i[np.argmax(Y[i])]
    fw = float(f[k])
    part = np.nonzero(pos & (np.abs(f - (fr - fw)) <= 1.0))[0]
    # direction: y + i z, positive frequencies turn y → z (the spin sense)
    _, C = spectrum(res.y["disk2_y"] + 1j * res.y["disk2_z"], fs, records)
    cp = C[np.argmin(np.abs(f - fw))]
    cm = C[np.argmin(np.abs(f + fw))]
    _, Z = spectrum(res.y["disk2_z"], fs, records)
    return {"f_w_hz": fw, "whirl_um": float(Y[k] * 1e6), "whirl_z_um": float(Z[k] * 1e6),
            "partner_um": float(Y[part].max() * 1e6),
            "whirl_dir": "F" if cp > cm else "B", "fwd_share": float(cp / (cp + cm))}


def measure(sets: list[str], settles=SETTLES, records: int = 4, duration: float = 2.0) -> dict:
    cfg = load_config(sets=sets)
    fs = float(cfg["sim"]["fs"])
    runs = []
    for settle in settles:
        sim = Simulator(cfg)
        res = sim.run(Profile.constant(RPM, duration * records), settle=settle)
        r = result_ratios(sim, res, RPM, fs, records=records)
        row = {"disk1": r["disk1"]["ratio_f_m"], "disk2": r["disk2"]["ratio_f_m"],
               "support3": r["support3"]["ratio_f_m"], "s3_lower": r["support3"]["ratio_lower"],
               "s3_upper": r["support3"]["ratio_upper"], "frame3": r["frame3"]["ratio_f_m"],
               "f_m_hz": r["support3"]["f_m_hz"], "disk2_1x_um": r["disk2"]["amp_1x"] * 1e6,
               "disk2_fm_um": r["disk2"]["amp_f_m"] * 1e6, "contact": float(res.contact.mean())}
        row.update(whirl(res, fs, records))
        runs.append(row)
    out = {}
    for k in runs[0]:
        v = [r[k] for r in runs]
        out[k] = "/".join(v) if isinstance(v[0], str) else float(np.mean(v))
        if k in ("disk2", "support3", "whirl_um"):
            out[k + "_lo"], out[k + "_hi"] = float(min(v)), float(max(v))
    out.update(modal_xi(build_model(cfg)))
    return out


def main(argv=None) -> int:
    global RPM
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--row", action="append", required=True, help="'label: key=value, ...'")
    ap.add_argument("--settles", default="1.0,1.3")
    ap.add_argument("--rpm", type=float, default=5600.0)
    ap.add_argument("--out", default="")
    a = ap.parse_args(argv)
    RPM = a.rpm
    settles = tuple(float(s) for s in a.settles.split(","))
    rows = []
    for text in a.row:
        label, sets = parse_row(text)
        t0 = time.perf_counter()
        r = {"label": label, "sets": " ".join(sets), **measure(sets, settles)}
        rows.append(r)
        print(f"{label:34s} d1 {r['disk1']*100:5.2f} d2 {r['disk2']*100:5.2f} ({r['disk2_lo']*100:.2f}–"
              f"{r['disk2_hi']*100:.2f}) s3 {r['support3']*100:6.1f} ({r['support3_lo']*100:.0f}–"
              f"{r['support3_hi']*100:.0f}) sb {r['s3_lower']*100:5.1f}/{r['s3_upper']*100:5.1f} %  "
              f"whirl {r['f_w_hz']:5.1f} Hz {r['whirl_um']:5.2f} µm (z {r['whirl_z_um']:4.2f}, {r['whirl_dir']}) partner "
              f"{r['partner_um']:4.2f} µm  d2 1X {r['disk2_1x_um']:4.2f} f_M {r['disk2_fm_um']:.3f} µm  "
              f"contact {r['contact']*100:3.0f} %  ξ38/60/87 {r['xi_38']:.3f}/{r['xi_60']:.3f}/"
              f"{r['xi_87']:.3f}  [{time.perf_counter() - t0:.0f} s]", flush=True)
        if a.out:
            with open(a.out, "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(rows[0]))
                w.writeheader()
                for row in rows:
                    w.writerow({k: (f"{v:.5g}" if isinstance(v, float) else v) for k, v in row.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
