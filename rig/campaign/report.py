"""A campaign's scores written out: scores.json/csv, runs.csv, one ROC plot per detector, the table."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from rig.campaign.scoring import _run_score
from rig.campaign.spec import CampaignSpec, _safe
from rig.files import write_atomic


def _write_json(path: Path, doc) -> None:
    write_atomic(path, json.dumps(doc, indent=1, allow_nan=False).encode())


def write_outputs(out: Path, results: list[dict], doc: dict, spec: CampaignSpec) -> list[Path]:
    paths = [out / "scores.json", out / "scores.csv", out / "runs.csv"]
    _write_json(paths[0], doc)
    with open(paths[1], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["detector", "class", "n_pos", "n_neg", "auc", "auc_any_frequency", "freq_tolerance",
                    "pfa_target", "pfa", "pd_at_pfa", "threshold", "delay_median_s", "delay_p90_s",
                    "freq_error_median_hz"])
        for dn, per in doc["detectors"].items():
            for g, s in per.items():
                w.writerow([dn, g, s["n_pos"], s["n_neg"], _f(s["auc"]), _f(s["auc_any_frequency"]),
                            spec.freq_tolerance, spec.pfa, _f(s["pfa"]), _f(s["pd_at_pfa"]),
                            _f(s["threshold"]), _f(s["delay_s"]["median"]), _f(s["delay_s"]["p90"]),
                            _f(s["freq_error_hz"]["median"])])
    with open(paths[2], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run_id", "class", "positive", "faults", "severity", "onset_s", "seed", "rpm", "noise_scale",
                    "detector", "score", "score_any_frequency", "t_first_s", "freq_hz", "channel", "truth_freq_hz",
                    "wall_s"])
        for r in results:
            for d in spec.detectors:
                s_any, ds = _run_score(r, d.name)
                s = _run_score(r, d.name, spec.freq_tolerance)[0]
                best = max(ds, key=lambda x: x["score"]) if ds else {}
                w.writerow([r["run_id"], r["class"], int(r["positive"]), ";".join(x["label"] for x in r["faults"]),
                            ";".join(f"{x['severity']:.6g}" for x in r["faults"]), _f(r.get("onset_s")),
                            r["scenario"]["seed"], _f(r["rpm_mean"]), _f(r["scenario"]["noise"]["scale"]), d.name,
                            _f(s), _f(s_any), _f(ds[0]["t_s"] if ds else None), _f(best.get("freq_hz")),
                            best.get("channel"),
                            ";".join(_f(x["truth_freq_hz"]) for x in r["faults"]), _f(r.get("wall_s"))])
    paths += plot_roc(out, doc)
    return paths


def _f(v) -> str:
    if v is None:
        return ""
    v = float(v)
    return f"{v:.6g}" if math.isfinite(v) else ""


def plot_roc(out: Path, doc: dict) -> list[Path]:
    """roc_<detector>.png: the ROC of every fault class, AUC and the operating point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for dn, per in doc["detectors"].items():
        if not per:
            continue
        fig, ax = plt.subplots(figsize=(5.2, 5.0), dpi=110)
        for g, s in per.items():
            ax.step(s["roc"]["fpr"], s["roc"]["tpr"], where="post",
                    label=f"{g}: AUC {s['auc']:.3f} (n {s['n_pos']}/{s['n_neg']})")
            ax.plot([s["pfa"]], [s["pd_at_pfa"]], "o", ms=5, color=ax.lines[-1].get_color())
        ax.plot([0, 1], [0, 1], ":", color="0.6", lw=1)
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("false-alarm rate (healthy runs)")
        ax.set_ylabel("probability of detection")
        ax.set_title(f"{doc['campaign']}: {dn} (● P_D at P_FA ≤ {doc['pfa']:g})", fontsize=9)
        ax.legend(loc="lower right", fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = out / f"roc_{_safe(dn)}.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    return paths


def format_table(doc: dict) -> str:
    lines = [f"AUC: a detection of a fault with a frequency counts within ±{100 * doc.get('freq_tolerance', 0.02):g} % "
             f"of it; AUC any f: without that check; f err: median |f − truth| of each faulty run's strongest detection",
             f"{'detector':18s} {'class':18s} {'runs':>9s} {'AUC':>6s} {'AUC any f':>9s} {'P_D':>6s} {'@P_FA':>6s} "
             f"{'delay (s)':>9s} {'f err (Hz)':>10s}"]
    for dn, per in doc["detectors"].items():
        for g, s in per.items():
            dl = s["delay_s"]["median"]
            fe = s["freq_error_hz"]["median"]
            lines.append(f"{dn:18s} {g:18s} {s['n_pos']:4d}/{s['n_neg']:<4d} {s['auc']:6.3f} "
                         f"{s['auc_any_frequency']:9.3f} {s['pd_at_pfa']:6.2f} "
                         f"{s['pfa']:6.2f} {('—' if dl is None else f'{dl:.2f}'):>9s} "
                         f"{('—' if fe is None else f'{fe:.1f}'):>10s}")
    return "\n".join(lines)
