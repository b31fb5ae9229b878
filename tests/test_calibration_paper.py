"""Nonlinear calibration rows (paper §4.2, Fig. 18): f_M and f_M ± f_r from the contact.

Each row runs the rig for 1 s settle + 2 s at a steady speed (≈ 1 s wall). The response in
the clearance is chaotic, so these are statements about this model as calibrated. The
paper's own magnitudes at the rotor stations are documented deviations (docs/calibration.md),
and whether f_M and f_M ± f_r are lines is the headline's row 1 (tests/test_headline.py).
"""

import numpy as np
import pytest

from rig.config import load_config
from sim.calibrate import nonlinear_ratios
from sim.modal import stator_mode
from sim.model import build_model

pytestmark = pytest.mark.slow
STATIONS = ("disk1", "disk2", "support3", "frame3")


# four consecutive 2 s records, power-averaged: the chaotic response's sideband bins scatter
# like noise (one record reads a sideband ±5 dB); measured over settle 1.0/1.3/1.6 s the
# support3 sidebands then read 4.5–10 % of 1X (zero clearance: < 0.01 %)
RECORDS = 4


@pytest.fixture(scope="module")
def at_5600():
    return nonlinear_ratios(load_config(), 5600.0, records=RECORDS)


@pytest.fixture(scope="module")
def zero_clearance_5600():
    return nonlinear_ratios(load_config(sets=["bearing3.clearance=0"]), 5600.0, records=RECORDS)


def test_f_m_share_grows_from_disk1_to_disk2_to_support3(at_5600):
    r = [at_5600[s]["ratio_f_m"] for s in ("disk1", "disk2", "support3")]
    assert r[0] < r[1] < r[2]


def test_zero_clearance_no_f_m_anywhere(zero_clearance_5600):
    for s in STATIONS:
        assert zero_clearance_5600[s]["ratio_f_m"] < 0.02, s


def test_the_contact_makes_the_line(at_5600, zero_clearance_5600):
    assert at_5600["frame3"]["amp_f_m"] > 50 * zero_clearance_5600["frame3"]["amp_f_m"]


def test_frame3_stiffness_scale_121_moves_f_m_up_10_percent():
    # two 4 s records power-averaged (the peak of a chaotic response wanders by ±1.5 % in a
    # 2 s record, ±0.8 % in one 4 s record), searched within ±7 % of each rig's linear 3#
    # Frame mode, where an engineer looks: the rotor's whirl near its first backward mode
    # (f_w ≈ 37.5 Hz) puts a combination line f_M + f_w at +11 %, in some runs the stronger
    def f_m(sets):
        cfg = load_config(sets=sets)
        f_lin = stator_mode(build_model(cfg))
        r = nonlinear_ratios(cfg, 5600.0, duration=4.0, records=2, stations=("frame3",),
                             f_m_band=(0.93 * f_lin, 1.07 * f_lin))
        return r["frame3"]["f_m_hz"]
    ratio = f_m(["stator.frame3.stiffness_scale=1.21"]) / f_m([])
    assert ratio == pytest.approx(1.10, abs=0.02)


def test_subcritical_2500_f_m_below_10_percent_at_support3():
    r = nonlinear_ratios(load_config(), 2500.0, stations=("support3",))
    assert r["support3"]["ratio_f_m"] < 0.10
