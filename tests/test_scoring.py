"""rig.campaign.scoring and the campaign's scoring of runs: a perfect detector scores 1.0, a random one
about 0.5, one that detects the fault at the wrong line scores as a miss, and P_D at a
false-alarm rate, delays and frequency errors are what they say."""

import math

import numpy as np
import pytest

from rig.campaign import scoring
from rig.campaign.spec import ClassSpec, DetectorSpec, CampaignSpec
from rig.campaign.scoring import score


def test_perfect_and_random_detectors():
    rng = np.random.default_rng(1)
    neg = rng.normal(0.0, 1.0, 2000)
    pos = neg.max() + rng.uniform(0.1, 1.0, 2000)               # every positive above every negative
    assert scoring.auc(pos, neg) == 1.0
    assert scoring.pd_at_pfa(pos, neg, 0.0)["pd"] == 1.0
    r_pos, r_neg = rng.uniform(size=2000), rng.uniform(size=2000)
    assert scoring.auc(r_pos, r_neg) == pytest.approx(0.5, abs=0.03)
    assert scoring.auc(np.ones(10), np.ones(7)) == 0.5          # ties count one half
    assert scoring.auc(neg[:100], pos[:100]) == 0.0


def test_auc_is_the_area_under_roc():
    rng = np.random.default_rng(2)
    pos, neg = rng.normal(1.0, 1.0, 300), rng.normal(0.0, 1.0, 250)
    fpr, tpr, thr = scoring.roc(pos, neg)
    assert (fpr[0], tpr[0], fpr[-1], tpr[-1]) == (0.0, 0.0, 1.0, 1.0)
    assert np.all(np.diff(fpr) >= 0) and np.all(np.diff(tpr) >= 0) and np.all(np.diff(thr) < 0)
    area = np.sum(np.diff(fpr) * 0.5 * (tpr[1:] + tpr[:-1]))   # trapezoids: ties as diagonals
    assert area == pytest.approx(scoring.auc(pos, neg), abs=1e-12)
    # binormal with d' = 1: AUC = Φ(1/√2) = 0.760
    assert scoring.auc(pos, neg) == pytest.approx(0.760, abs=0.05)


def test_pd_at_pfa_holds_the_false_alarm_rate():
    neg = np.arange(100.0)
    op = scoring.pd_at_pfa(np.array([50.5, 94.5, 95.5, 200.0]), neg, 0.05)
    assert op["threshold"] == 94.0 and op["pfa"] == 0.05 and op["pd"] == 0.75
    assert scoring.first_crossing([1, 2, 3], [5, 9, 9], 8.0, after_s=1.5) == 2.0
    assert scoring.first_crossing([1, 2, 3], [5, 9, 9], 8.0, after_s=3.0) is None


def _spec():
    return CampaignSpec(name="t", seed=0, window_s=1.0, pfa=0.1,
                        classes=[ClassSpec("healthy", 1, {}), ClassSpec("fault", 1, {"fault": [{}]})],
                        detectors=[DetectorSpec(n, n) for n in ("perfect", "random", "wrong_line", "random_line")],
                        base=None, text="")


def _results(n=200, seed=3):
    """Synthetic run results: faults from 1.0 s, detections every second to 4 s."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(2 * n):
        pos = i >= n
        perfect = [{"t_s": t, "score": (10.0 if (pos and t > 1.0) else 0.0) + rng.uniform(0, 1),
                    "freq_hz": 338.0 + rng.normal(0, 0.5)} for t in (1.0, 2.0, 3.0, 4.0)]
        rand = [{"t_s": t, "score": rng.uniform(), "freq_hz": None} for t in (1.0, 2.0, 3.0, 4.0)]
        # detects the fault perfectly, for the wrong line (a roller-pass combination, say)
        wrong = [{**d, "freq_hz": 590.0 + rng.normal(0, 0.5)} for d in perfect]
        # random scores at random frequencies in the stator band
        rline = [{"t_s": t, "score": rng.uniform(), "freq_hz": rng.uniform(100.0, 1000.0)} for t in (1.0, 2.0, 3.0, 4.0)]
        out.append({"run_id": str(i), "class": "fault" if pos else "healthy", "positive": pos,
                    "onset_s": 1.0 if pos else None,
                    "faults": [{"label": "clearance", "truth_freq_hz": 338.0}] if pos else [],
                    "detections": {"perfect": perfect, "random": rand, "wrong_line": wrong, "random_line": rline}})
    return out


def test_campaign_scores_of_a_perfect_and_a_random_detector():
    doc = score(_results(), _spec())
    p, r = doc["detectors"]["perfect"]["fault"], doc["detectors"]["random"]["fault"]
    assert p["auc"] == 1.0 and p["pd_at_pfa"] == 1.0 and p["pfa"] <= 0.1
    assert p["delay_s"]["median"] == 1.0                      # the first window ending after onset
    assert p["freq_error_hz"]["median"] == pytest.approx(0.34, abs=0.1)
    assert r["auc"] == pytest.approx(0.5, abs=0.08)
    assert len(p["roc"]["fpr"]) == len(p["roc"]["tpr"])
    # the perfect detector's windows before onset do not count for the positive runs
    assert min(p["scores_pos"]) > 10.0 and max(p["scores_neg"]) < 1.0
    assert not math.isnan(r["pd_at_pfa"])


def test_a_detection_at_the_wrong_line_is_a_miss():
    """Frequency-aware scores: the wrong-line detector separates the runs perfectly (AUC 1
    without the check) but never at the fault's frequency (338 Hz ± 2 %): every faulty run
    ranks below every healthy one, AUC 0, P_D 0, its answer 252 Hz off. Random scores at
    random frequencies: without the check P(max of 3 windows after onset > max of 4) = 3/7;
    with it they hit 338 ± 6.8 Hz in ~4 % of the faulty runs (3 tries of 1.5 % each)."""
    doc = score(_results(), _spec())
    w, rl, p = (doc["detectors"][n]["fault"] for n in ("wrong_line", "random_line", "perfect"))
    assert doc["freq_tolerance"] == 0.02
    assert w["auc_any_frequency"] == 1.0 and w["auc"] == 0.0 and w["pd_at_pfa"] == 0.0
    assert w["freq_error_hz"]["median"] == pytest.approx(252.0, abs=1.0) and w["freq_checked"] == 1.0
    assert rl["auc_any_frequency"] == pytest.approx(3 / 7, abs=0.06)
    assert 0.0 < rl["auc"] < 0.1
    assert p["auc"] == p["auc_any_frequency"] == 1.0 and p["freq_error_hz"]["median"] < 1.0
    assert doc["detectors"]["random"]["fault"]["freq_checked"] == 0.0     # no frequency: not checked


def test_the_tolerance_is_the_campaign_s():
    import dataclasses

    doc = score(_results(), dataclasses.replace(_spec(), freq_tolerance=0.8))    # 68..608 Hz
    assert doc["detectors"]["wrong_line"]["fault"]["auc"] == 1.0
