"""A user's stator as a modal model from an .npz (stator.model = "modal")."""

import subprocess
import sys

import numpy as np
import pytest

from rig.config import load_config
from sim.calibrate import nonlinear_ratios
from sim.modal import modes, stator_mode
from sim.model import build_model

F0_HZ = 337.6


def _stator_npz(path, f_hz=F0_HZ, seat=0.1, **extra):
    """One frame mode per direction (y, z) of 1 kg; the 3# seat moves ``seat`` per unit of
    it, the frame3 station reads it whole."""
    arrays = dict(frequencies_hz=np.array([f_hz, f_hz]), modal_masses=np.ones(2),
                  support3_shape=seat * np.eye(2), frame3_shape=np.eye(2))
    arrays.update(extra)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


def _cfg(path, *sets):
    return load_config(sets=["stator.model=modal", f"stator.modal_file={path}", *sets])


def test_the_modal_stators_mode_is_the_files_joined_to_the_rotor_and_holds_with_speed(tmp_path):
    m = build_model(_cfg(_stator_npz(tmp_path / "s.npz")))
    f0 = stator_mode(m)
    assert f0 == pytest.approx(F0_HZ, rel=0.02)           # a seat moving 0.1 per unit: weakly joined
    assert abs(stator_mode(m, 7000.0) / f0 - 1) < 0.01
    md = modes(m, 5600.0, fmax_hz=450.0)
    k = md.whirl.index("S")
    assert md.frame_share[k] > 0.5
    # joined: the 3# housing takes part in the stator's mode (through K3 on the seat)
    share = np.abs(m.station_rows("support3") @ md.shapes[:, k]).max() / np.abs(
        m.station_rows("frame3") @ md.shapes[:, k]).max()
    assert 0.01 < share < 1.0
    f_up = stator_mode(build_model(_cfg(_stator_npz(tmp_path / "up.npz", f_hz=1.1 * F0_HZ))))
    assert f_up / f0 == pytest.approx(1.1, abs=0.01)
    # the frame3 station reads the modal coordinates' shape
    labels = [s for s in m.stations]
    assert "frame3" in labels and m.station_rows("frame3").shape == (2, m.ndof)


@pytest.mark.slow
def test_the_clearance_contact_rings_a_modal_stator_and_a_closed_bearing_does_not(tmp_path):
    path = _stator_npz(tmp_path / "s.npz")
    f_lin = stator_mode(build_model(_cfg(path)))
    band = (0.95 * f_lin, 1.05 * f_lin)
    r = nonlinear_ratios(_cfg(path), 5600.0, records=2, stations=("frame3", "support3"), f_m_band=band)
    shut = nonlinear_ratios(_cfg(path, "bearing3.clearance=0"), 5600.0, records=2, stations=("frame3",),
                            f_m_band=band)
    assert r["frame3"]["f_m_hz"] == pytest.approx(f_lin, rel=0.015)
    assert r["frame3"]["ratio_f_m"] > 0.5
    assert r["frame3"]["amp_f_m"] > 50 * shut["frame3"]["amp_f_m"]
    assert shut["frame3"]["ratio_f_m"] < 0.02


@pytest.mark.parametrize("arrays, says", [
    (dict(modal_masses=None), "no array 'modal_masses'"),
    (dict(frequencies_hz=np.array([F0_HZ, -1.0])), "frequencies_hz must be finite and > 0"),
    (dict(modal_masses=np.array([1.0, np.nan])), "modal_masses must be finite and > 0"),
    (dict(modal_masses=np.ones(3)), "must be two lists of the same length"),
    (dict(support3_shape=np.ones(3)), "support3_shape must be 2 x 2"),
    (dict(support3_shape=None), "no <support>_shape array"),
    (dict(support9_shape=np.eye(2)), "support9_shape: no such support"),
    (dict(stiffness=np.ones(2)), "unknown array 'stiffness'"),
])
def test_a_bad_modal_file_is_refused_in_one_line_naming_it(tmp_path, arrays, says):
    path = _stator_npz(tmp_path / "bad.npz", **arrays)
    r = subprocess.run([sys.executable, "-m", "rig", "modal", "--set", "stator.model=modal",
                        "--set", f"stator.modal_file={path}"], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip()
    assert "\n" not in line and "stator.modal_file" in line and str(path) in line and says in line, line


def test_a_file_that_is_not_an_archive_is_refused(tmp_path):
    (tmp_path / "s.npz").write_text("frequencies 337.6\n")
    with pytest.raises(ValueError, match=r"stator.modal_file .*s.npz: not an .npz archive"):
        build_model(_cfg(tmp_path / "s.npz"))
