"""The headline: in the supercritical state the clearance makes a speed-independent line at
the 3# Frame mode f_M and its combinations f_M ± f_r as lines at the stator stations, and
`rig diagnose` finds them on the user's path. Row 1 reads the physics outputs at 5600 rpm,
row 2 the recorded 60 s ramp through the sensors, DAQ and diagnostics.

The meter (sim.calibrate.frame_line_row) is tested first on records of known content: a
line with its sidebands passes, a resonance hump and a comb of locked lines beside the mode
do not. The rows the model does not meet are strict xfails with what was measured
(docs/calibration.md, "The 3# Frame line and f_M ± f_r across the supercritical range").
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from rig.config import load_config
from sim.calibrate import (PERIODIC, TARGET_STATOR_MODE_HZ, frame_line_row, period_revolutions,
                           revisit_spread)
from sim.simulate import Profile, Simulator

ROOT = Path(__file__).resolve().parents[1]
FS = 25600.0
RPM = 5600.0
ZR = 63.0 / 11.0          # Z·f_c / f_r of Table 2's bearing


def _t(seconds: float = 6.0) -> np.ndarray:
    return np.arange(int(seconds * FS)) / FS


def _floor(rng, n: int, level: float) -> np.ndarray:
    return level * rng.standard_normal(n)


def test_the_meter_passes_a_line_with_its_sidebands():
    rng = np.random.default_rng(1)
    t, fr = _t(), RPM / 60.0
    carrier = 1.0 + 0.6 * np.cos(2 * np.pi * fr * t + 0.3)
    x = (1e-7 * np.sin(2 * np.pi * fr * t) + 2e-8 * carrier * np.sin(2 * np.pi * TARGET_STATOR_MODE_HZ * t)
         + _floor(rng, len(t), 2e-10))
    r = frame_line_row(x, _floor(rng, len(t), 1e-10), FS, RPM, ZR)
    assert r["ok"] and r["axis"] == "y", r
    assert r["f_m"] == pytest.approx(TARGET_STATOR_MODE_HZ, abs=1.0)


@pytest.mark.parametrize("xi", [0.02, 0.04])
def test_the_meter_fails_a_resonance_hump(xi):
    """Broadband noise through the frame's resonance with the same modulation, at the
    global Rayleigh damping's ξ 2 % and more: a hump at f_M and humps at f_M ± f_r, not
    lines. (At ξ ≤ 1 % a randomly excited mode is narrower than the ± 3 Hz the meter
    leaves out: a line to an engineer too.)"""
    rng = np.random.default_rng(2)
    t, fr = _t(), RPM / 60.0
    w0 = 2 * np.pi * TARGET_STATOR_MODE_HZ
    b, a = signal.bilinear([w0 ** 2], [1.0, 2 * xi * w0, w0 ** 2], FS)
    hump = signal.lfilter(b, a, rng.standard_normal(len(t)))
    x = 1e-8 * (1.0 + 0.6 * np.cos(2 * np.pi * fr * t)) * hump / hump.std() + _floor(rng, len(t), 1e-10)
    r = frame_line_row(x, x, FS, RPM, ZR)
    assert not r["ok"], r


def test_the_meter_does_not_take_a_locked_line_beside_the_mode_for_f_m():
    """A periodic response of the 11-revolution period holds only combinations
    m·f_r + n·Z·f_c; the strongest near the mode (Z f_c − 2 f_r = 347.8 Hz here) and its
    ± f_r partners are lines, but locked: not f_M; and the revisit spread says periodic."""
    rng = np.random.default_rng(3)
    t, fr = _t(), RPM / 60.0
    x = sum(a * np.sin(2 * np.pi * (m * fr + n * ZR * fr) * t) for a, m, n in
            ((1e-7, 1, 0), (3e-8, -2, 1), (1e-8, -3, 1), (1e-8, -1, 1), (5e-9, 4, 0)))
    r = frame_line_row(x + _floor(rng, len(t), 1e-11), x, FS, RPM, ZR)
    assert not r["ok"], r
    angle = 2 * np.pi * fr * t
    assert revisit_spread(x, angle, period_revolutions(ZR)) < PERIODIC
    assert period_revolutions(ZR) == 11


@pytest.fixture(scope="module")
def steady_5600():
    sim = Simulator(load_config())
    res = sim.run(Profile.constant(RPM, 6.0), settle=1.5)
    return sim, res


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured (1.5 s settle + 6 s): frame3's strongest unlocked line is at 338 Hz, 8.6 dB over "
    "its neighbourhood, f_M ± f_r at −1 dB; support3's is at 328 Hz (4 dB); across 5000–6800 rpm no "
    "setting of the unpublished stator, housing, bearing and damping values made both "
    "stations pass at more than one speed (docs/calibration.md)"))
def test_row1_the_frame_line_and_its_sidebands_are_lines_at_5600_rpm(steady_5600):
    sim, res = steady_5600
    c = sim.model.crb
    zr = c.rollers * c.cage_ratio
    fs = float(sim.cfg["sim"]["fs"])
    rows = {s: frame_line_row(res.v[f"{s}_y"], res.v[f"{s}_z"], fs, RPM, zr) for s in ("support3", "frame3")}
    assert revisit_spread(res.y["disk2_y"], res.shaft_angle, period_revolutions(zr)) >= PERIODIC
    assert rows["support3"]["ok"] and rows["frame3"]["ok"], rows


def _diagnose_ramp(tmp_path: Path, sets: list[str]) -> dict:
    out, js = tmp_path / "ramp.mcap", tmp_path / "ramp.json"
    argv = [sys.executable, "-m", "rig", "simulate", "--ramp", "1000:7000", "--duration", "60", "--out", str(out)]
    for s in sets:
        argv += ["--set", s]
    r = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=1800)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "rig", "diagnose", str(out), "--json", str(js)],
                       capture_output=True, text=True, cwd=ROOT, timeout=1800)
    assert r.returncode == 0, r.stderr
    return json.loads(js.read_text())


def _share(doc: dict, station: str, rpm_from: float, rpm_to: float) -> tuple[float, int]:
    """The better direction's share of the windows in [rpm_from, rpm_to) where f_M ± f_r was
    detected at the run's f_M, and how many windows that was out of."""
    best, n = 0.0, 0
    for ax in "vh":
        ws = [w for w in doc["windows"][f"{station}_{ax}"] if rpm_from <= w["rpm"] < rpm_to]
        assert ws, (station, ax, rpm_from, rpm_to)
        best, n = max(best, sum(w["detected"] for w in ws) / len(ws)), len(ws)
    return best, n


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "measured: rig diagnose of the 60 s ramp names no f_M (no line stays fixed in frequency "
    "while the speed changes); given --f-m 337.6, f_M ± f_r is detected in 0 of the 20 "
    "windows at or above 5000 rpm on support3 and frame3 (frame3 shows the line alone in "
    "9–10 windows, 47–48 of the 60 ambiguous with locked lines crossing the mode)"))
def test_row2_rig_diagnose_finds_the_frame_line_and_its_sidebands_on_the_paper_ramp(tmp_path):
    doc = _diagnose_ramp(tmp_path, [])
    f_m = doc["f_m"]["f_m_hz"]
    assert f_m is not None and f_m == pytest.approx(TARGET_STATOR_MODE_HZ, rel=0.02), doc["f_m"]
    for station in ("support3", "frame3"):
        share, n = _share(doc, station, 5000.0, 1e9)
        assert share >= 0.8, (station, share, n)
        low, _ = _share(doc, station, 0.0, 3000.0)
        assert low == 0.0, (station, low)


@pytest.mark.slow
def test_row2_without_clearance_nothing_is_detected_on_the_paper_ramp(tmp_path):
    doc = _diagnose_ramp(tmp_path, ["bearing3.clearance=0"])
    assert len(doc["windows"]["frame3_v"]) == 60
    assert sum(w["detected"] for ws in doc["windows"].values() for w in ws) == 0
