"""How often the run-level identification of `rig diagnose` names an f_M in noise alone
(docs/diagnostics.md, "False alarms").

    .venv/bin/python bench/study_false_alarms.py [--runs 400] [--seed 1]

Noise-only records (white noise and a 1X, 8192 Hz, 1 s windows): half of them 4 s at a
steady speed drawn in 1500–6800 rpm, half 8 s ramps of 300–3000 rpm from there; each is
analysed at pfa = 0.05 (to be measurable) and at the default 1e-3. Prints the share of runs
that name an f_M (or, steady, list a candidate) and the share of windows detected at it, with a 95 % upper bound (Clopper–
Pearson) where none was seen.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.diagnostics import dsp  # noqa: E402
from rig.diagnostics.detect import DetectParams  # noqa: E402
from rig.diagnostics.analysis import analyse_channel  # noqa: E402

FS = 8192.0


def noise_run(rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    steady = rng.uniform() < 0.5
    r0 = rng.uniform(1500.0, 6800.0)
    r1 = r0 if steady else min(6800.0, r0 + rng.uniform(300.0, 3000.0))
    n = int((4.0 if steady else 8.0) * FS)
    rpm = np.linspace(r0, r1, n)
    th = dsp.angle_from_rpm(rpm, FS)
    return np.cos(th) + 1e-3 * rng.standard_normal(n), rpm / 60.0, th


def upper(k: int, n: int) -> float:
    return float(stats.beta.ppf(0.975, k + 1, n - k)) if k < n else 1.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    for label, p in (("pfa = 0.05", DetectParams(pfa=0.05, pfa_sideband=0.05)), ("default pfa = 1e-3", DetectParams())):
        named = windows = detected = 0
        for _ in range(args.runs):
            x, f_r, th = noise_run(rng)
            a = analyse_channel(x, FS, f_r, th, params=p)
            named += a.f_m["f_m_hz"] is not None or bool(a.f_m["candidates_hz"])
            windows += len(a.windows)
            detected += sum(w["detected"] for w in a.windows)
        print(f"{label}: f_M named in {named}/{args.runs} noise-only runs ({named / args.runs:.4f}; "
              f"95 % upper bound {upper(named, args.runs):.4f}); f_M ± f_r detected in {detected}/{windows} windows "
              f"(95 % upper bound {upper(detected, windows):.2e})")


if __name__ == "__main__":
    main()
