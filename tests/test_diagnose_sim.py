"""The detector on the simulator: supercritical, subcritical and zero clearance behave as the
physics states (paper §4.2); the paper's own magnitudes are documented deviations
(docs/calibration.md).

Each run is 1 s settle + 2 s at a steady speed (about a second of wall time once numba has
compiled), analysed in 1 s windows by the one-window detector (rig.diagnostics.detect.analyse_window:
at one speed `rig diagnose` names no f_M, a stator line cannot be told from a whirl there).
Displacement, vertical (y), as the paper's Fig. 18. Rows the model does not meet are strict
xfails with the measured values.
"""

import numpy as np
import pytest

from rig.diagnostics import dsp
from rig.config import load_config
from rig.diagnostics.detect import DetectParams, analyse_window, line_ratios
from rig.diagnostics.analysis import bearing_orders
from sim.calibrate import line_ratios as calib_line_ratios

pytestmark = pytest.mark.slow
STATIONS = ("disk1", "disk2", "support3", "frame3")


def _run(rpm: float, sets=()):
    from sim.simulate import Profile, Simulator

    cfg = load_config(sets=list(sets))
    sim = Simulator(cfg)
    res = sim.run(Profile.constant(rpm, 2.0), settle=1.0)
    fs = float(cfg["sim"]["fs"])
    # f_M searched around this rig's 3# Frame mode (200–450 Hz): at 5600 rpm the rotor's own
    # non-synchronous whirl near its first backward mode (f_w ≈ 37.5 Hz) is the other
    # unlocked line, and so are its combinations with the roller pass, Z f_c − f_w ≈ 497 Hz,
    # which in some windows stand above f_M at frame3 in the fm_sideband detector's default
    # 100–1000 Hz
    params = DetectParams(locked_orders=bearing_orders(cfg), band_hz=(200.0, 450.0))
    f_r = res.rpm / 60.0
    ang = dsp.angle_from_rpm(res.rpm, fs)
    out = {"fs": fs, "sim": sim, "res": res, "params": params}
    n = int(fs)
    for s in STATIONS:
        x = res.y[f"{s}_y"]
        out[s] = [analyse_window(x[i:i + n], fs, f_r[i:i + n], angle_rad=ang[i:i + n], params=params)
                  for i in range(0, len(x) - n + 1, n)]
        assert len(out[s]) == 2
    return out


def _ratios(run, f_m_hz: float) -> dict:
    """Median over the two 1 s windows of the ratios at f_m_hz (paper Fig. 18)."""
    res, fs = run["res"], run["fs"]
    n = int(fs)
    out = {}
    for s in STATIONS:
        x = res.y[f"{s}_y"]
        rows = [line_ratios(x[i: i + n], fs, res.rpm[i: i + n] / 60.0, f_m_hz, params=run["params"])
                for i in (0, n)]
        sb = [{d["k"]: d["ratio_to_1x"] for d in r["sidebands"]} for r in rows]
        out[s] = {"ratio_f_m": float(np.median([r["ratio_f_m"] for r in rows])),
                  "lower": float(np.median([b[-1] for b in sb])), "upper": float(np.median([b[1] for b in sb])),
                  "amp_f_m": float(np.median([r["amp_f_m"] for r in rows]))}
    return out


@pytest.fixture(scope="module")
def at_5600():
    return _run(5600.0)


@pytest.fixture(scope="module")
def zero_5600():
    return _run(5600.0, ["bearing3.clearance=0"])


@pytest.fixture(scope="module")
def at_2500():
    return _run(2500.0)


def _f_m(run) -> float:
    f = [w["f_m_hz"] for w in run["frame3"] if w["f_m_hz"] is not None]
    assert f, "no line at frame3"
    return float(np.median(f))


def test_supercritical_the_f_m_line_stands_out_at_frame3(at_5600):
    assert len(at_5600["frame3"]) == 2
    for w in at_5600["frame3"]:
        assert w["f_m_hz"] == pytest.approx(337.6, rel=0.03)          # the 3# Frame local mode
        assert w["ratio_f_m"] > 1.0                                     # dominates the frame
        assert w["snr_f_m_db"] > w["threshold_db"]


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="measured at 5600 rpm, 1 s windows: f_M ± f_r at frame3 "
                   "−7..−2 dB over the floor against an 11.5 dB threshold; at support3 the f_M band is "
                   "broadband (no line in one window, 292 Hz in the other); with a 300 N·s/m "
                   "film f_M ± f_r stand 10–13 dB out but the detector takes a 112 Hz whirl line "
                   "for f_M; see docs/calibration.md (parameter study)")
def test_supercritical_f_m_and_sidebands_detected_at_frame3_and_support3(at_5600):
    for s in ("frame3", "support3"):
        assert len(at_5600[s]) == 2 and all(w["detected"] and abs(w["f_m_hz"] - 337.6) < 10 for w in at_5600[s]), s


def test_zero_clearance_no_f_m(at_5600, zero_5600):
    f_m = _f_m(at_5600)
    zero = _ratios(zero_5600, f_m)
    for s in STATIONS:
        assert zero[s]["ratio_f_m"] < 0.02, s                           # < 2 % of 1X everywhere
    assert _ratios(at_5600, f_m)["frame3"]["amp_f_m"] > 50 * zero["frame3"]["amp_f_m"]


def test_subcritical_2500_f_m_below_10_percent_at_support3(at_2500, at_5600):
    assert _ratios(at_2500, _f_m(at_5600))["support3"]["ratio_f_m"] < 0.10


def test_subcritical_2500_rotor_dominated_by_1x(at_2500, at_5600):
    r = _ratios(at_2500, _f_m(at_5600))
    for s in ("disk1", "disk2"):
        assert r[s]["ratio_f_m"] < 0.10, s


def test_f_m_share_grows_towards_the_3_support(at_5600):
    r = _ratios(at_5600, _f_m(at_5600))
    assert r["disk1"]["ratio_f_m"] < r["disk2"]["ratio_f_m"] < r["support3"]["ratio_f_m"] < r["frame3"]["ratio_f_m"]


def test_consistent_with_sim_calibrate_line_ratios(at_5600):
    """Same record, same station: our f_M and ratio against sim.calibrate's (2 s Hann)."""
    res, sim, fs = at_5600["res"], at_5600["sim"], at_5600["fs"]
    crb = sim.model.crb
    theirs = calib_line_ratios(res.y["frame3_y"], fs, 5600.0, cage_ratio=crb.cage_ratio, rollers=crb.rollers)
    ours = line_ratios(res.y["frame3_y"], fs, 5600.0 / 60.0, theirs["f_m_hz"], params=at_5600["params"])
    assert ours["f_m_hz"] == pytest.approx(theirs["f_m_hz"], abs=0.5)
    # theirs reads the Hann bin nearest 93.33 Hz (1/3 bin off: −7 %), ours tracks the order;
    # frame3's 1X (~30 nm) shares its bins with the chaotic broadband response, which moves
    # the two readings by several per cent more (measured 1.07–1.14);
    # at f_M ours corrects the scalloping (up to +18 %): the ratio may move either way
    assert 1.0 <= ours["amp_1x"] / theirs["amp_1x"] < 1.2
    assert 0.85 < ours["ratio_f_m"] / theirs["ratio_f_m"] < 1.25
