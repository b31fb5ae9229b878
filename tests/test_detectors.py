"""Built-in detectors (rig.campaign.detectors) on runs measured through the sensors and the DAQ."""

from pathlib import Path

import numpy as np
import pytest

from rig.config import load_config
from rig.campaign.detectors import RunData, envelope, fm_sideband, order_2x


def test_outer_race_defect_lines_in_the_envelope_spectrum():
    """Through the sensors and the DAQ: a 1 mm spall at the bottom of the 3# outer race,
    3000 rpm, zero clearance. The envelope spectrum (1–5 kHz band) of the support3 pickups
    shows the outer-race pass BPFO = 5.73 f_r ≈ 30 dB above its level in the healthy rig
    (which has a weak BPFO of its own: the rollers' varying compliance)."""
    from rig.source.scenario import parse_scenario, scenario_plan

    cfg = load_config()
    bpfo = 0.5 * 14 * (1 - 0.011 / 0.0605) * 50.0
    got = {}
    for name, faults in (("healthy", []), ("spall", [{"type": "outer_race", "width_m": 1e-3, "depth_m": 1e-4}])):
        doc = {"scenario": {"seed": 3}, "profile": {"rpm": 3000.0, "duration_s": 1.0, "settle_s": 0.5},
               "config": {"bearing3.clearance": 0.0}, "fault": faults}
        a = scenario_plan(cfg, parse_scenario(doc)).source(rig_id="t", start_ns=0).arrays()
        data = RunData(a["channels"], a["fs_hz"], a["t0_s"], a["rpm"], a["keyphasor_s"],
                       meta={"config": cfg, "window_s": 1.0})
        got[name] = list(envelope(data, band_hz=(1000.0, 5000.0), harmonics=1))[0]
    print(f"BPFO {bpfo:.1f} Hz: envelope line {got['healthy'].score:.1f} dB (healthy) → {got['spall'].score:.1f} dB "
          f"at {got['spall'].freq_hz:.1f} Hz")
    assert got["spall"].freq_hz == pytest.approx(bpfo, abs=1.0)
    assert got["spall"].score > 30.0
    assert got["spall"].score > got["healthy"].score + 20.0


def _synthetic(fs=25600.0, seconds=2.0, f_r=93.3, f_m=338.0, a_m=0.0, a_sb=0.0, a_2x=0.0, seed=0):
    """A pickup-like record: 1X, optional 2X, a line at f_M with f_M ± f_r, white noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * fs)) / fs
    th = 2 * np.pi * f_r * t
    x = 1e-3 * np.cos(th) + a_2x * np.cos(2 * th + 0.3) + a_m * np.cos(2 * np.pi * f_m * t)
    x += a_sb * (np.cos(2 * np.pi * (f_m - f_r) * t) + np.cos(2 * np.pi * (f_m + f_r) * t))
    x += 2e-6 * rng.standard_normal(len(t))
    kp = (np.arange(int(seconds * f_r) + 2)) / f_r
    return RunData({"frame3_v": x, "disk1_v": x}, fs, 0.0, np.full(len(t), 60 * f_r), kp,
                   meta={"config": load_config(), "window_s": 1.0})


def test_fm_sideband_margin_is_positive_exactly_when_it_detects():
    on = list(fm_sideband(_synthetic(a_m=5e-5, a_sb=2e-5), channels=("frame3_v",)))
    off = list(fm_sideband(_synthetic(seed=1), channels=("frame3_v",)))
    line_only = list(fm_sideband(_synthetic(a_m=5e-5, seed=2), channels=("frame3_v",)))
    assert len(on) == len(off) == len(line_only) == 2                  # one per 1 s window
    assert all(d.score > 0 and d.detected and abs(d.freq_hz - 338.0) < 1.0 for d in on)
    assert all(d.score < 0 and not d.detected for d in off)
    assert all(d.score < 0 for d in line_only)                        # no f_M ± f_r: the rule says no
    lo = list(fm_sideband(_synthetic(a_m=5e-5, seed=2), channels=("frame3_v",), require="line"))
    assert len(lo) == 2 and all(d.score > 0 for d in lo)              # the line stage alone says yes
    assert [d.t_s for d in on] == [1.0, 2.0]


def test_order_2x_reads_the_ratio():
    d = list(order_2x(_synthetic(a_2x=4e-4), channels=("disk1_v",)))
    assert d[0].score == pytest.approx(0.4, rel=1e-3) and d[0].freq_hz == pytest.approx(2 * 93.3, rel=1e-3)
    d = list(order_2x(_synthetic(a_2x=4e-4), channels=("disk1_v",), metric="amplitude"))
    assert d[0].score == pytest.approx(4e-4, rel=1e-3)


def test_resolve_names_and_checks():
    from rig.campaign.detectors import BUILTIN, Detection, resolve, run_detector

    assert resolve("fm_sideband") is BUILTIN["fm_sideband"]
    fn = resolve("crest_factor.py:crest_factor", base=Path(__file__).parents[1]
                 / "examples" / "campaigns" / "detectors")
    assert callable(fn)
    with pytest.raises(ValueError, match="no function"):
        resolve("rig.detectors:nothing_here")
    with pytest.raises(ValueError, match="expected a built-in"):
        resolve("fm")
    with pytest.raises(ValueError, match="not a Detection"):
        run_detector(lambda data: [1.0], None, {})
    assert run_detector(lambda data, k=1: [Detection(1.0, k)], None, {"k": 2})[0].score == 2


def test_specs_that_name_rig_detectors_keep_working():
    """Users' specs say ``use = "rig.detectors:fm_sideband"`` and their detector files
    ``from rig.detectors import Detection``: the old name resolves to the same objects."""
    import rig.detectors as old
    from rig.campaign import detectors as new
    from rig.campaign.detectors import resolve

    assert resolve("rig.detectors:fm_sideband") is new.fm_sideband
    assert resolve("rig.detectors:vector_1x_change") is new.vector_1x_change
    assert old.Detection is new.Detection and old.RunData is new.RunData
    assert set(new.BUILTIN) <= set(dir(old))


def test_fm_margin_without_a_line_does_not_score_a_skirt_of_2x():
    """Speed-locked content only (a strong 1X and an off-bin 2X over a weak noise floor): no
    line clears the threshold, and the fallback's stand-in for f_M must not be a bin in the
    skirt of 2X just outside its locked zone (that scored healthy runs +25–42 dB)."""
    from rig.diagnostics.detect import DetectParams
    from rig.campaign.detectors import fm_margin

    fs, n, f_r = 25600.0, 25600, 95.7075          # 1 s window; 2X = 191.4 Hz, 0.4 bin off
    t = np.arange(n) / fs
    rng = np.random.default_rng(1)
    x = np.sin(2 * np.pi * f_r * t) + 0.05 * np.sin(2 * np.pi * 2 * f_r * t + 0.3) + 1e-6 * rng.standard_normal(n)
    m_line, _, f, det = fm_margin(x, fs, f_r, 2 * np.pi * f_r * t, DetectParams(band_hz=(100.0, 1000.0)))
    assert not det
    assert m_line < 0.0, (m_line, f)
    assert abs(f - 2 * f_r) > 5.0
