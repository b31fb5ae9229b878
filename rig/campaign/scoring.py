"""Scores of a detector over labelled runs: ROC, AUC, probability of detection at a fixed
false-alarm rate, detection delay, frequency error. Pure functions on arrays.

A run's score is the largest score its detector gave (after the fault's onset, for a run
with a fault). Negatives are the runs without a fault, positives those with one. Larger
scores mean "fault"; ties count one half (the Mann–Whitney convention), so a detector that
gives every run the same score has AUC 0.5, one that ranks every positive above every
negative 1.0.

``score`` makes a campaign's scores document of its runs' results (frequency-aware: rig.campaign).

>>> round(auc([3, 4, 5], [0, 1, 2]), 3), round(auc([1, 1], [1, 1]), 3)
(1.0, 0.5)
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from rig.files import json_safe

if TYPE_CHECKING:
    from rig.campaign.spec import CampaignSpec


def _arrays(pos, neg) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pos, float).reshape(-1)
    n = np.asarray(neg, float).reshape(-1)
    if p.size == 0 or n.size == 0:
        raise ValueError(f"scores: need positives and negatives (got {p.size} and {n.size})")
    if np.isnan(p).any() or np.isnan(n).any():
        raise ValueError("scores: NaN among the scores")
    return p, n


def auc(pos, neg) -> float:
    """Area under the ROC curve = P(score of a positive > score of a negative) + ½ P(tie)."""
    p, n = _arrays(pos, neg)
    allv = np.concatenate([p, n])
    order = np.argsort(allv, kind="mergesort")
    ranks = np.empty(len(allv))
    sv = allv[order]
    i = 0
    while i < len(sv):                      # mid-ranks for ties
        j = i
        while j + 1 < len(sv) and sv[j + 1] == sv[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    u = ranks[: len(p)].sum() - len(p) * (len(p) + 1) / 2.0
    return float(u / (len(p) * len(n)))


def roc(pos, neg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The whole ROC curve: false-alarm rates, detection rates and thresholds, from (0, 0)
    at +inf to (1, 1); a run is called a fault when its score is >= the threshold."""
    p, n = _arrays(pos, neg)
    thr = np.unique(np.concatenate([p, n]))[::-1]
    fpr = np.array([0.0] + [float(np.mean(n >= t)) for t in thr])
    tpr = np.array([0.0] + [float(np.mean(p >= t)) for t in thr])
    return fpr, tpr, np.concatenate([[np.inf], thr])


def threshold_at_pfa(neg, pfa: float) -> float:
    """The lowest threshold with at most ``pfa`` of the negatives' scores above it (a run
    is called a fault when its score is > the threshold)."""
    n = np.sort(np.asarray(neg, float).reshape(-1))
    if n.size == 0:
        raise ValueError("scores: no negatives")
    if not 0.0 <= pfa < 1.0:
        raise ValueError(f"pfa must be in [0, 1) (got {pfa})")
    k = int(math.floor(pfa * n.size))          # negatives allowed above
    return float(n[n.size - 1 - k])


def pd_at_pfa(pos, neg, pfa: float) -> dict:
    """Probability of detection at false-alarm rate ``pfa``: the threshold of
    :func:`threshold_at_pfa`, the false-alarm rate it gives on these negatives (≤ pfa), and
    the share of positives above it."""
    p, n = _arrays(pos, neg)
    t = threshold_at_pfa(n, pfa)
    return {"pfa_target": pfa, "threshold": t, "pfa": float(np.mean(n > t)), "pd": float(np.mean(p > t))}


def first_crossing(times_s, scores, threshold: float, after_s: float) -> float | None:
    """The first time (s) after ``after_s`` at which the score exceeds ``threshold``."""
    t = np.asarray(times_s, float)
    s = np.asarray(scores, float)
    hit = np.nonzero((t > after_s) & (s > threshold))[0]
    return float(t[hit[0]]) if hit.size else None


def summary(values) -> dict:
    v = np.asarray([x for x in values if x is not None], float)
    if v.size == 0:
        return {"n": 0, "median": None, "mean": None, "p90": None, "max": None}
    return {"n": int(v.size), "median": float(np.median(v)), "mean": float(v.mean()),
            "p90": float(np.percentile(v, 90)), "max": float(v.max())}


# ---------------------------------------------------------------- a campaign's runs


def _run_score(r: dict, det: str, freq_tolerance: float | None = None) -> tuple[float, list]:
    """A run's score and the detections that count: after the onset for a positive run and,
    with ``freq_tolerance``, only those at the fault's truth frequency (module docstring)."""
    ds = r["detections"].get(det, [])
    if r["positive"] and r.get("onset_s") is not None:
        ds = [d for d in ds if d["t_s"] > r["onset_s"] + 1e-9]
    truth = [f["truth_freq_hz"] for f in r.get("faults", []) if f.get("truth_freq_hz")]
    if r["positive"] and freq_tolerance is not None and truth:
        ds = [d for d in ds if d.get("freq_hz") is None
              or min(abs(d["freq_hz"] - f) / f for f in truth) <= freq_tolerance]
    scores = [d["score"] for d in ds if d["score"] is not None]
    return (max(scores) if scores else -math.inf), ds


def _answer(r: dict, det: str) -> tuple[float | None, bool]:
    """|f − truth| (Hz) of a positive run's strongest detection after onset (None when the
    fault has no frequency or the detection gives none), and whether it gave one."""
    _, ds = _run_score(r, det)
    truth = [f["truth_freq_hz"] for f in r.get("faults", []) if f.get("truth_freq_hz")]
    best = max((d for d in ds if d["score"] is not None), key=lambda d: d["score"], default=None)
    if best is None or best.get("freq_hz") is None or not truth:
        return None, best is not None and best.get("freq_hz") is not None
    return min(abs(best["freq_hz"] - f) for f in truth), True


def score(results: list[dict], spec: CampaignSpec) -> dict:
    """Per detector and fault class (and all faults pooled): AUC (frequency-aware), ROC,
    P_D at spec.pfa with its threshold, delays after onset, the AUC without the frequency
    check and the frequency errors (module docstring)."""
    tol = spec.freq_tolerance
    out = {"campaign": spec.name, "pfa": spec.pfa, "freq_tolerance": tol, "runs": len(results), "detectors": {}}
    neg = [r for r in results if not r["positive"]]
    pos_classes = [c.name for c in spec.classes if c.positive]
    groups = {c: [r for r in results if r["class"] == c] for c in pos_classes}
    if len(pos_classes) > 1:
        groups["all faults"] = [r for r in results if r["positive"]]
    for d in spec.detectors:
        per = {}
        s_neg = np.array([_run_score(r, d.name)[0] for r in neg])
        for g, runs in groups.items():
            if not runs or len(s_neg) == 0:
                continue
            sp = [_run_score(r, d.name, tol) for r in runs]
            s_pos = np.array([s for s, _ in sp])
            s_any = np.array([_run_score(r, d.name)[0] for r in runs])
            fpr, tpr, thr = roc(_clip(s_pos), _clip(s_neg))
            op = pd_at_pfa(_clip(s_pos), _clip(s_neg), spec.pfa)
            delays = []
            for r, (s, ds) in zip(runs, sp):
                if not s > op["threshold"]:
                    continue
                tc = first_crossing([x["t_s"] for x in ds], [x["score"] for x in ds],
                                            op["threshold"], r["onset_s"] if r["onset_s"] is not None else -math.inf)
                if tc is not None:
                    delays.append(tc - (r["onset_s"] or 0.0))
            answers = [_answer(r, d.name) for r in runs]
            per[g] = {"n_pos": len(runs), "n_neg": int(len(s_neg)),
                      "auc": auc(_clip(s_pos), _clip(s_neg)),
                      "auc_any_frequency": auc(_clip(s_any), _clip(s_neg)),
                      "pd_at_pfa": op["pd"], "pfa": op["pfa"], "threshold": op["threshold"],
                      "delay_s": summary(delays),
                      "freq_error_hz": summary([e for e, _ in answers]),
                      "freq_checked": float(np.mean([c for _, c in answers])),
                      "roc": {"fpr": fpr.tolist(), "tpr": tpr.tolist(),
                              "threshold": [float(x) if math.isfinite(x) else None for x in thr]},
                      "scores_pos": s_pos.tolist(), "scores_neg": s_neg.tolist()}
        out["detectors"][d.name] = per
    return json_safe(out)


def _clip(v: np.ndarray) -> np.ndarray:
    """−inf (no detection at all) ranks below every score: a large negative number."""
    return np.where(np.isfinite(v), v, np.where(v > 0, 1e300, -1e300))
