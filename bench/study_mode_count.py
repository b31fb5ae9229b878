"""The paper's mode count (§4.1, Fig. 14a/15: five pairs below 450 Hz, the 3# Frame's the
fifth) against hollow shaft sections, each re-fitted to the linear rows.

    PYTHONPATH=. .venv/bin/python bench/study_mode_count.py --bore 1:0.85 --tube 3:0.95 --nonlinear

``--bore I:K`` bores shaft section I to K times its outer diameter (its outer diameter
kept); ``--tube I:K`` makes section I a tube of inner/outer K with the bending stiffness of
the solid bar it replaces (outer diameter raised to keep EI), which ``sim.calibrate`` then
re-fits (the Disk 1 span, elongated shaft and neck outer diameters, the 3# Frame stiffness;
the bores stay). Prints the mode pairs below 460 Hz at rest before and after the fit, the
linear residuals and the fitted sections; with ``--nonlinear`` the f_M/1X ratios at 5600 rpm
(settles 1.0 and 1.3 s, four 2 s records each: ``sim.calibrate.nonlinear_ratios``) and at
2500 rpm. A fit takes a few minutes.
"""

from __future__ import annotations

import argparse
import copy
import json

import numpy as np

from rig.config import load_config
from sim import calibrate, modal
from sim.model import build_model


def pairs_at_rest(cfg: dict, fmax_hz: float = 460.0) -> list[tuple[float, float]]:
    """(Hz, frame3's energy share) of each mode pair below ``fmax_hz`` at 0 rpm."""
    md = modal.modes(build_model(cfg), 0.0, fmax_hz=fmax_hz)
    o = np.argsort(md.frequencies_hz)[0::2]
    return [(round(float(md.frequencies_hz[i]), 1), round(float(md.frame_share[i]), 2)) for i in o]


def _section(arg: str) -> tuple[int, float]:
    i, k = arg.split(":")
    return int(i), float(k)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bore", type=_section, action="append", default=[], metavar="I:K")
    ap.add_argument("--tube", type=_section, action="append", default=[], metavar="I:K")
    ap.add_argument("--nonlinear", action="store_true")
    args = ap.parse_args()
    cfg = copy.deepcopy(load_config())
    shaft = cfg["rotor"]["shaft"]
    for i, k in args.bore:
        shaft[i]["d_in"] = k * shaft[i]["d_out"]
    for i, k in args.tube:
        d = shaft[i]["d_out"] / (1 - k ** 4) ** 0.25
        shaft[i]["d_out"], shaft[i]["d_in"] = d, k * d
    print("pairs before the fit:", pairs_at_rest(cfg), flush=True)
    print("fitting (a few minutes) ...", flush=True)
    fit = calibrate.calibrate(cfg, verbose=False)
    print("residuals:", np.round(calibrate.residuals(fit), 6).tolist())
    print("pairs after the fit:", pairs_at_rest(fit))
    for s in fit["rotor"]["shaft"]:
        wall = (s["d_out"] - s["d_in"]) / 2
        print(f"  section x {s['x']:.3f} m, {s['length'] * 1e3:.0f} mm: d_out {s['d_out'] * 1e3:.2f} mm, "
              f"d_in {s['d_in'] * 1e3:.2f} mm (wall {wall * 1e3:.2f} mm)")
    print(f"  frame3 stiffness {fit['stator']['frame3']['stiffness']:.6g} N/m")
    if args.nonlinear:
        for rpm, settles, records in ((5600.0, (1.0, 1.3), 4), (2500.0, (1.0,), 1)):
            for settle in settles:
                r = calibrate.nonlinear_ratios(fit, rpm, duration=2.0, settle=settle, records=records)
                print(f"{rpm:.0f} rpm, settle {settle} s: " + ", ".join(
                    f"{st} {100 * r[st]['ratio_f_m']:.2f} %" for st in ("disk1", "disk2", "support3", "frame3"))
                    + f"; support3 sidebands {100 * r['support3']['ratio_lower']:.1f} / "
                      f"{100 * r['support3']['ratio_upper']:.1f} %; contact {100 * r['contact_fraction']:.0f} %",
                    flush=True)
    print(json.dumps({"shaft": fit["rotor"]["shaft"], "frame3_stiffness": fit["stator"]["frame3"]["stiffness"]}))


if __name__ == "__main__":
    main()
