"""Does the clearance make the 3# Frame line f_M and its combinations f_M ± f_r as lines at
support3 and frame3, supercritically only, at several steady speeds? (docs/calibration.md)

    .venv/bin/python bench/study_frame_lines.py --set stator.frame3.damping_ratio=0.003
    .venv/bin/python bench/study_frame_lines.py --axis bearing3.film_damping=0,300,1000 \\
        --speeds 5000,5600,6200,6800 --sub 2000,2800

Each point (``--set`` on the default rig, ``--axis`` values crossed) runs steady at each speed
(``--settle`` s, then ``--duration`` s recorded) and reads the physics outputs:

- row 1 at support3 and frame3 (the better of y and z, velocities): the strongest spectral
  line in 300–380 Hz that is not locked to speed is at 337.6 Hz ± 1.5 %, and f_M, f_M − f_r
  and f_M + f_r each stand ≥ 10 dB over the median of their ± 20 Hz (± 3 Hz left out) in the
  average of 1 s Hann spectra. "Locked" is any bin within ``--exclude`` Hz of an order or a
  roller-pass combination m·f_r + n·Z·f_c (|n| ≤ 3). A 1 s Hann window's main lobe is ± 2 Hz
  wide, so an exclusion of 1.5 Hz lets the flank of a strong locked line pass for an
  unlocked one: 2.5 Hz is the default. The meter is sim.calibrate.frame_line_row;
- the period of the response: Z·f_c / f_r is rational for the bearing's kinematics
  (63/11 for Table 2), so a response locked to the rotation repeats every P revolutions
  (P = 11) and holds only lines at multiples of f_r / P, every one of them a combination
  m·f_r + n·Z·f_c; ``p`` = spread of Disk 2's y sampled once every P revolutions over its 1X
  amplitude. Below ``PERIODIC`` the response is periodic and row 1 fails whatever the
  prominences: its "f_M" is a combination with |n| > 3 near the frame mode;
- the contact timing: contact onsets per revolution, R = |mean e^{iφ}| of the shaft angle φ
  at each onset (1: every contact starts at the same shaft angle) and the time share in
  contact;
- f_M/1X at disk1, disk2 and support3 (displacements, largest bin within 5 Hz of 337.6 Hz);
- ``--sub`` speeds: row 1 there (it wants no f_M ± f_r), and
  ``bearing3.clearance=0`` at ``--c0`` rpm: support3 f_M/1X (row 1 wants < 1 %).
"""

from __future__ import annotations

import argparse
import itertools
import sys

import numpy as np

from _common import table
from rig.config import ConfigError, load_config
from sim.calibrate import (PERIODIC, TARGET_STATOR_MODE_HZ, fm_over_1x, period_revolutions, revisit_spread,
                           frame_line_row)
from sim.simulate import Profile, Simulator

F_M = TARGET_STATOR_MODE_HZ


def steady(sim: Simulator, rpm: float, duration: float, settle: float, exclude_hz: float) -> dict:
    """One steady run and its measures (module docstring)."""
    fs = float(sim.cfg["sim"]["fs"])
    c = sim.model.crb
    zr = c.rollers * c.cage_ratio
    res = sim.run(Profile.constant(rpm, duration), settle=settle)
    out = {s: frame_line_row(res.v[s + "_y"], res.v[s + "_z"], fs, rpm, zr, exclude_hz)
           for s in ("support3", "frame3")}
    out["ratio"] = {s: fm_over_1x(res.y[s + "_y"], res.y[s + "_z"], fs, rpm)
                    for s in ("disk1", "disk2", "support3")}
    fr = rpm / 60.0
    con = res.contact.astype(int)
    on = np.flatnonzero(np.diff(con) == 1) + 1
    phase = res.shaft_angle[on] % (2 * np.pi)
    out["contacts_per_rev"] = len(on) / (duration * fr)
    out["R"] = float(abs(np.mean(np.exp(1j * phase)))) if len(on) else 0.0
    out["in_contact"] = float(con.mean())
    out["p"] = revisit_spread(res.y["disk2_y"], res.shaft_angle, period_revolutions(zr))
    out["ok"] = out["support3"]["ok"] and out["frame3"]["ok"] and out["p"] >= PERIODIC
    return out


def score(sets: list[str], speeds, sub, c0_rpm: float, duration: float, settle: float,
          exclude_hz: float) -> tuple[list[dict], list[dict], float]:
    """Measures at each supercritical and each ``sub`` speed, and support3 f_M/1X with zero
    clearance at ``c0_rpm``."""
    sim = Simulator(load_config(sets=sets))
    sup = [steady(sim, rpm, duration, settle, exclude_hz) for rpm in speeds]
    subs = [steady(sim, rpm, duration, settle, exclude_hz) for rpm in sub]
    sim0 = Simulator(load_config(sets=[*sets, "bearing3.clearance=0"]))
    c0 = steady(sim0, c0_rpm, duration, settle, exclude_hz)["ratio"]["support3"]
    return sup, subs, c0


def _station(r: dict) -> str:
    return f"{r['axis']} {r['f_m']:.0f} Hz {r['dB'][0]:.0f}/{r['dB'][1]:.0f}/{r['dB'][2]:.0f}"


def _verdict(o: dict) -> str:
    if o["ok"]:
        return "pass"
    lines = o["support3"]["ok"] and o["frame3"]["ok"]
    return "periodic" if lines and o["p"] < PERIODIC else "-"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--axis", action="append", default=[], metavar="KEY=V1,V2,...")
    ap.add_argument("--speeds", default="5000,5600,6200,6800")
    ap.add_argument("--sub", default="2000,2800", help="subcritical rpm ('' for none)")
    ap.add_argument("--c0", type=float, default=5600.0, help="rpm of the zero-clearance run")
    ap.add_argument("--duration", type=float, default=4.0, help="s recorded per speed")
    ap.add_argument("--settle", type=float, default=1.0)
    ap.add_argument("--exclude", type=float, default=2.5, help="Hz around a locked line")
    a = ap.parse_args(argv)
    try:
        speeds = [float(s) for s in a.speeds.split(",")]
        sub = [float(s) for s in a.sub.split(",") if s]
        axes = [ax.split("=", 1) for ax in a.axis]
        if any(len(ax) != 2 for ax in axes):
            raise ValueError("--axis: KEY=V1,V2,...")
        load_config(sets=a.set)
    except (ValueError, ConfigError) as e:
        print(f"study_frame_lines: {e}", file=sys.stderr)
        return 2
    keys = [k for k, _ in axes]
    for combo in itertools.product(*[v.split(",") for _, v in axes]):
        sets = [*a.set, *(f"{k}={v}" for k, v in zip(keys, combo))]
        label = " ".join(sets) or "default rig"
        print(f"\n{label}", flush=True)
        sup, subs, c0 = score(sets, speeds, sub, a.c0, a.duration, a.settle, a.exclude)
        rows = [[f"{rpm:.0f}{tag}", _station(o["support3"]), _station(o["frame3"]),
                 f"{o['ratio']['disk1'] * 100:.2g} < {o['ratio']['disk2'] * 100:.2g} < "
                 f"{o['ratio']['support3'] * 100:.3g}",
                 f"{o['contacts_per_rev']:.2f}", f"{o['R']:.2f}", f"{o['in_contact']:.2f}", f"{o['p']:.3f}", _verdict(o)]
                for rpm, o, tag in [*((r, o, "") for r, o in zip(speeds, sup)),
                                    *((r, o, " sub") for r, o in zip(sub, subs))]]
        table(f"row 1 at both stations: {sum(o['ok'] for o in sup)}/{len(sup)} supercritical speeds, "
              f"{sum(o['ok'] for o in subs)}/{len(subs)} subcritical",
              ["rpm", "support3 f_M dB f_M/−/+", "frame3", "f_M/1X % d1<d2<s3", "contacts/rev", "R",
               "in contact", "p", "row 1"], rows,
              notes=[f"periodic: both stations' lines pass but p < {PERIODIC}, every line is locked. "
                     f"Clearance 0 at {a.c0:.0f} rpm: "
                     f"support3 f_M/1X {c0 * 100:.2g} %"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
