"""docs/roc_clearance.png: the ROC of the built-in f_M ± f_r detector on the clearance
campaign (examples/campaigns/clearance_roc.toml: 40 healthy and 40 faulty runs), with the
ROC of its first stage (the f_M line alone) beside it. A faulty run's detection counts only
at the frame mode (± the campaign's freq_tolerance); the legend gives the AUC without that
check as well.

    python examples/roc_clearance.py [DIR]     # DIR: the campaign's --out (run if missing)
"""

import json
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "campaigns" / "clearance_roc.toml"


def main(out: Path) -> None:
    if not (out / "scores.json").exists():
        subprocess.run([sys.executable, "-m", "rig", "campaign", str(SPEC), "--out", str(out)], check=True, cwd=ROOT)
    doc = json.loads((out / "scores.json").read_text())
    fig, ax = plt.subplots(figsize=(5.6, 5.2), dpi=120)
    labels = {"fm_sideband": "f_M and f_M ± f_r (the rule of rig diagnose)",
              "fm_line": "f_M line alone (its first stage)"}
    for name, style in (("fm_sideband", "-"), ("fm_line", "--")):
        s = doc["detectors"][name]["clearance 0.2 mm"]
        ax.step(s["roc"]["fpr"], s["roc"]["tpr"], style, where="post", lw=1.8,
                label=f"{labels[name]}: AUC {s['auc']:.3f} at f_M ({s['auc_any_frequency']:.3f} at any f)")
        ax.plot([s["pfa"]], [s["pd_at_pfa"]], "o", color=ax.lines[-1].get_color())
        ax.annotate(f"P_D {s['pd_at_pfa']:.2f} at P_FA {s['pfa']:.2f}", (s["pfa"], s["pd_at_pfa"]),
                    textcoords="offset points", xytext=(8, -12), fontsize=7)
    ax.plot([0, 1], [0, 1], ":", color="0.6", lw=1)
    ax.set(xlim=(-0.02, 1.02), ylim=(-0.02, 1.02), xlabel="false-alarm rate (healthy runs)",
           ylabel="probability of detection")
    n = doc["detectors"]["fm_sideband"]["clearance 0.2 mm"]
    ax.set_title(f"0.2 mm clearance vs zero clearance, 5000–6800 rpm\n{n['n_pos']} + {n['n_neg']} runs of 2 s "
                 "through the sensors and DAQ, 1 s windows", fontsize=8)
    ax.legend(loc="center right", fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    dst = ROOT / "docs" / "roc_clearance.png"
    fig.savefig(dst)
    print(f"wrote {dst}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "clearance_roc")
