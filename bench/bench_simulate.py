"""Speed of the offline simulation: the paper's ramp 1000 → 7000 rpm at 25.6 kHz, contact on.

    .venv/bin/python bench/bench_simulate.py [--duration 60] [--rounds 2] [--unreduced]

Reports, in one run: the first call (numba's cache load, or its compile), then per round, in
turn on the same ramp, the production scheme (``Simulator``'s default, "fast"), the scheme as
written step by step ("reference", sim.integrate.run without the inlining), and the floor: a
plain numpy Newmark loop on the reduced linear model with the bearing left open. Each figure
is given against the others of its round (the machine's speed drifts from round to round).
``--unreduced``: the same integrator on the unreduced FE model (2 s of the ramp).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rig.config import load_config
from sim.simulate import Profile, Simulator


def numpy_floor(sim: Simulator, nsteps: int, h: float) -> float:
    """Linear Newmark on the reduced matrices, one matvec per step in numpy (steps/s)."""
    red = sim.red
    a0, a1 = 4 / h**2, 2 / h
    D = red.C + 500.0 * red.G
    S = np.linalg.inv(red.K + a0 * red.M + a1 * D)
    q = sim.q_static.copy()
    v = np.zeros(red.n)
    a = np.zeros(red.n)
    MA = red.M
    t0 = time.perf_counter()
    for _ in range(nsteps):
        R = sim.Fg + MA @ (a0 * q + 4 / h * v + a) + D @ (a1 * q + v)
        qn = S @ R
        an = a0 * (qn - q) - 4 / h * v - a
        v = v + 0.5 * h * (a + an)
        q, a = qn, an
    return nsteps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--unreduced", action="store_true")
    args = ap.parse_args()
    cfg = load_config()
    fs = cfg["sim"]["fs"]
    t0 = time.perf_counter()
    sims = {"fast": Simulator(cfg)}
    t_build = time.perf_counter() - t0
    sims["reference"] = Simulator(cfg, scheme="reference", reduced=sims["fast"].red)
    t0 = time.perf_counter()
    for s in sims.values():
        s.run(Profile.constant(1000, 0.01))
    t_jit = time.perf_counter() - t0
    print(f"model build {t_build:.2f} s; first calls of both schemes (numba cache load or compile) {t_jit:.2f} s")
    prof = Profile.ramp(1000, 7000, args.duration)
    print(f"reduced ({sims['fast'].red.n} DOF), ramp 1000→7000 rpm, {args.duration:g} s at {fs:g} Hz:")
    for k in range(args.rounds):
        res = {name: s.run(prof) for name, s in sims.items()}
        floor = numpy_floor(sims["fast"], 20000, 1 / fs)
        for name, r in res.items():
            st = r.stats
            steps_s = st["steps"] / st["wall_s"]
            print(f"  round {k + 1} {name:9s} wall {st['wall_s']:.2f} s → {args.duration / st['wall_s']:.1f}× real time, "
                  f"{steps_s:,.0f} steps/s ({1e6 / steps_s:.2f} µs a step), {st['events']} events, "
                  f"{st['factorisations']} factorisations, {st['newton_iterations'] / st['steps']:.2f} Newton it/step; "
                  f"{steps_s / floor:.1f}× the numpy floor")
        f, r = res["fast"], res["reference"]
        print(f"  round {k + 1}: fast / reference {r.stats['wall_s'] / f.stats['wall_s']:.2f}× faster; "
              f"numpy floor {floor:,.0f} steps/s; outputs differ by at most "
              f"{max(np.max(np.abs(f.y[c] - r.y[c])) for c in f.y) * 1e6:.3g} µm (a chaotic run: see docs/performance.md)")
    if args.unreduced:
        short = min(2.0, args.duration)
        full = Simulator(cfg, reduction="none")
        full.run(Profile.constant(1000, 0.01))
        rf = full.run(Profile.ramp(1000, 7000, short))
        rr = sims["fast"].run(Profile.ramp(1000, 7000, short))
        full_steps = rf.stats["steps"] / rf.stats["wall_s"]
        print(f"unreduced ({full.red.n} DOF), {short:g} s: {full_steps:,.0f} steps/s "
              f"(the reduction speeds up {rr.stats['steps'] / rr.stats['wall_s'] / full_steps:.1f}×)")


if __name__ == "__main__":
    main()
