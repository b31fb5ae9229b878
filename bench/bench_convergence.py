"""Convergence study: event-function Newmark vs classical Newmark (paper §3, Fig. 10).

    .venv/bin/python bench/bench_convergence.py

Two cases, each against a fine-step reference (h/32, event method):
1. a free 3 kg journal crossing the clearance at 0.02 m/s and bouncing between rollers
   (exact onset time known: clearance + crown / v);
2. the paper's rig at 5600 rpm, a 100 ms window from the same state: onset times of the
   first contacts and the peak contact force.
Errors: contact-onset time (µs) and peak contact force (%), for steps h = 1/25.6 kHz ·
{1, 1/2, 1/4}, for "frozen" (the classical scheme: state of the step start, Fig. 10a),
"implicit" (contact law inside Newton, no split), "event" (split at the event, Fig. 10b, both
parts read off Newmark steps' interpolants) and "event-exact" (the same split as two true
Newmark steps of τ and h − τ, refactorised; what the unreduced model uses).
"""

from __future__ import annotations

import numpy as np

from rig.config import load_config
from sim import integrate
from sim.simulate import Profile, Simulator

FS = 25600.0
METHODS = {"frozen": integrate.FROZEN, "implicit": integrate.IMPLICIT, "event": integrate.EVENT,
           "event-exact": integrate.EVENT_EXACT}


def free_journal():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
    from test_integrator import _free_journal

    print("1. free journal, 0.02 m/s, clearance 0.1013 mm (exact onset known)")
    ref = _free_journal(integrate.EVENT, h=1 / FS / 32, nsteps=4000 * 32)
    t_ref, f_ref = ref[4][:4], np.max(np.abs(ref[2][:, 0]))
    print(f"   reference: onset {t_ref[0] * 1e3:.6f} ms, peak force {f_ref:.1f} N")
    print(f"   {'method':11s} {'h (µs)':>7s} {'onset err (µs)':>15s} {'peak F err':>11s} {'|v| after/before - 1':>21s}")
    for name, code in METHODS.items():
        for div in (1, 2, 4):
            Y, V, FB, st, ev, _ = _free_journal(code, h=1 / FS / div, nsteps=4000 * div)
            free = (FB[:, 0] == 0) & (np.abs(Y[:, 0]) < 0.5e-4)
            rest = np.max(np.abs(np.abs(V[free, 0]) / 0.02 - 1))
            print(f"   {name:11s} {1e6 / FS / div:7.2f} {abs(ev[0] - t_ref[0]) * 1e6:15.4f} "
                  f"{100 * (np.max(np.abs(FB[:, 0])) / f_ref - 1):10.2f}% {rest:21.2e}")


def rig_window():
    print("2. paper rig, 5600 rpm, 100 ms window from a settled state")
    cfg = load_config()
    sim = Simulator(cfg)
    warm = sim.run(Profile.constant(5600, 0.5), settle=0.5)
    q0, v0 = warm.q_end, warm.v_end
    prof = Profile(np.array([0.0, 0.1]), np.array([5600.0, 5600.0]))

    def one(code_name, div):
        r = sim.run(prof, fs=FS * div, method=code_name, q0=q0, v0=v0)
        return r

    ref = one("event", 32)
    t_ref = ref.event_times
    f_ref = np.max(np.hypot(*ref.bearing_force.T))
    print(f"   reference: {len(t_ref)} events, first at {t_ref[0] * 1e3:.4f} ms, peak force {f_ref:.1f} N")
    print(f"   {'method':11s} {'h (µs)':>7s} {'first onset err (µs)':>21s} {'peak F err':>11s}")
    for name in METHODS:
        for div in (1, 2, 4):
            r = one(name, div)
            n = min(len(r.event_times), len(t_ref), 1)
            err = abs(r.event_times[0] - t_ref[0]) * 1e6 if n else float("nan")
            fpk = np.max(np.hypot(*r.bearing_force.T))
            print(f"   {name:11s} {1e6 / FS / div:7.2f} {err:21.4f} {100 * (fpk / f_ref - 1):10.2f}%")


if __name__ == "__main__":
    free_journal()
    rig_window()
