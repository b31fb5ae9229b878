"""Calibration of the linear model to the paper (§4.1): the rows of docs/calibration.md."""

import numpy as np
import pytest
from scipy.signal import find_peaks

from rig.config import load_config
from sim import modal
from sim.model import build_model
from sim.reduction import craig_bampton
from sim.simulate import Simulator


@pytest.fixture(scope="module")
def model():
    return build_model(load_config())


def test_forward_critical_speeds_3405_5230(model):
    crit = modal.critical_speeds(model)
    assert len(crit) == 2
    assert crit[0] == pytest.approx(3405, rel=0.03)
    assert crit[1] == pytest.approx(5230, rel=0.03)


def test_unbalance_response_peaks_near_3430_and_5210(model):
    speeds, amp = modal.unbalance_response(model, np.arange(1000, 7001, 10), stations=("disk1", "disk2"))
    total = amp["disk1"] + amp["disk2"]
    pk, _ = find_peaks(np.log(total), prominence=1.0)  # peaks standing e× above their flanks
    peaks = sorted(speeds[pk])
    assert len(peaks) == 2
    assert peaks[0] == pytest.approx(3430, rel=0.03)
    assert peaks[1] == pytest.approx(5210, rel=0.03)


def test_disk2_leads_the_first_critical_disk1_the_second(model):
    """Paper Fig. 14b: near the first critical Disk 2 vibrates more than Disk 1, near the
    second the reverse (the fit has a mirror solution with the modes swapped)."""
    from sim.calibrate import mode_order
    disk2_over_disk1_at_1st, disk1_over_disk2_at_2nd = mode_order(model)
    assert disk2_over_disk1_at_1st > 1.3
    assert disk1_over_disk2_at_2nd > 1.1


def test_stator_local_mode_337_6_and_speed_independent(model):
    f0 = modal.stator_mode(model, 0.0)
    assert f0 == pytest.approx(337.6, rel=0.01)
    for rpm in (3500.0, 7000.0):
        assert abs(modal.stator_mode(model, rpm) / f0 - 1) < 0.01


def _pairs_below_450_at_rest(model):
    """(frequency Hz, frame3's share of the kinetic energy) of each y/z mode pair below
    450 Hz at 0 rpm."""
    m = modal.modes(model, 0.0, fmax_hz=450.0)
    order = np.argsort(m.frequencies_hz)
    return [(float(m.frequencies_hz[i]), float(m.frame_share[i])) for i in order[0::2]]


@pytest.mark.parametrize("sets", [[], ["bearing3.clearance=0.0"], ["stator.frame3.stiffness_scale=0.8", "stator.frame3.coupling=0.6"]])
def test_the_frame_mode_at_speed_is_the_one_every_mode_of_the_speed_names(sets):
    # stator_mode looks among the modes nearest the one at rest; modes() solves them all. The
    # frame mode moves 0.02 Hz from 1000 to 7000 rpm: returning the mode at rest would fail
    from rig.config import apply_sets

    m = build_model(apply_sets(load_config(), sets))
    for rpm in (1000.0, 3405.0, 5000.0, 5230.0, 5600.0, 7000.0):
        md = modal.modes(m, rpm, fmax_hz=2000.0)
        assert modal.stator_mode(m, rpm) == pytest.approx(md.frequencies_hz[int(np.argmax(md.frame_share))],
                                                          abs=1e-6)


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="measured: 6 rotor pairs below the stator mode (50, 79, 112, 189, 271, "
                   "279 Hz at rest), the stator mode the 7th: the elongated shaft's own bending (112, 189 Hz) "
                   "and the 1# overhang rocking on the Disk 1 span (271, 279 Hz) are modes the paper's rotor "
                   "does not have below 450 Hz; met only by an elongated shaft of 0.4 mm wall (docs/calibration.md)")
def test_five_mode_pairs_below_450_hz_the_fifth_the_stator_mode(model):
    """Paper §4.1, Fig. 14a and 15: five pairs of resonance lines within 450 Hz, the first
    four mostly rotor, the fifth the 3# Frame's local mode at 337.6 Hz."""
    pairs = _pairs_below_450_at_rest(model)
    assert len(pairs) == 5, pairs
    assert all(share < 0.5 for _, share in pairs[:4]) and pairs[4][1] > 0.5, pairs
    assert pairs[4][0] == pytest.approx(337.6, rel=0.01)


def test_frame3_stiffness_scale_121_moves_mode_up_10_percent(model):
    cfg = load_config(sets=["stator.frame3.stiffness_scale=1.21"])
    ratio = modal.stator_mode(build_model(cfg)) / modal.stator_mode(model)
    assert ratio == pytest.approx(1.10, abs=0.02)


def test_campbell_symmetric_at_zero_speed(model):
    """Without spin the rotor is axisymmetric: every frequency comes as a y/z pair."""
    m = modal.modes(model, 0.0, fmax_hz=450.0)
    f = np.sort(m.frequencies_hz)
    assert len(f) % 2 == 0
    np.testing.assert_allclose(f[0::2], f[1::2], rtol=1e-6)


def test_gyroscopic_split_forward_up_backward_down(model):
    f0 = modal.modes(model, 0.0, fmax_hz=120).frequencies_hz
    m = modal.modes(model, 5000.0, fmax_hz=120)
    fwd = [f for f, w in zip(m.frequencies_hz, m.whirl) if w == "F"]
    bwd = [f for f, w in zip(m.frequencies_hz, m.whirl) if w == "B"]
    assert fwd[0] > f0[0] and bwd[0] < f0[0]


def test_craig_bampton_keeps_linear_modes(model):
    """What the reduction costs: modes below 450 Hz of the reduced model vs the full one."""
    sim = Simulator(load_config())
    red = sim.red
    b = red.boundary
    # linearised CRB added on the physical boundary DOFs of the reduced model
    Kc = red.T.T @ (model.K_crb_linear - model.K) @ red.T
    import scipy.linalg as sla

    w_red = np.sqrt(np.abs(sla.eigvals(red.K + Kc, red.M).real))
    f_red = np.sort(w_red / 2 / np.pi)
    f_full = np.sort(modal.modes(model, 0.0, fmax_hz=1e4).frequencies_hz)
    f_full = f_full[f_full < 450]
    for f in f_full:
        assert np.min(np.abs(f_red - f)) / f < 0.005
    assert len(b) == 6


def test_frame_carrying_the_support_takes_the_housing_into_its_mode(model):
    """``stator.frame3.carries_support``: the support stiffness stands on the frame's modal
    mass (housing —K3— frame —k— casing), so in the 3# Frame mode the housing moves with the
    frame; beside it (the default) the housing moves a few per cent of the frame."""
    from sim.model import station_matrix

    def housing_over_frame(m):
        md = modal.modes(m, 0.0, fmax_hz=2000.0)
        k = int(np.argmax(md.frame_share))
        _, O = station_matrix(m, ("support3", "frame3"))
        a = np.abs(O @ md.shapes[:, k])
        return np.hypot(a[0], a[1]) / np.hypot(a[2], a[3])

    assert housing_over_frame(model) < 0.05
    cfg = load_config(sets=["stator.frame3.carries_support=true", "stator.frame3.modal_mass=24",
                            "stator.frame3.coupling=0.3", "support3.housing_mass=4",
                            "stator.frame3.stiffness=1.897e8"])   # tuned to 337.6 Hz (bench study)
    m = build_model(cfg)
    assert modal.stator_mode(m) == pytest.approx(337.6, rel=0.01)
    assert housing_over_frame(m) > 0.8
