"""Faults of the measuring chain (sensors.faults) act in the DAQ and the transport, on top of
the physics, and leave the healthy channels as they were."""

import numpy as np
import pytest

from rig.config import load_config
from rig.source.scenario import parse_scenario, scenario_plan
from sensors.daq import CHANNELS, Daq
from sensors.faults import (Dropout, KeyphasorMiss, NoiseBurst, ProbeSaturation, SensorFaultRuntime,
                            sensor_fault_from_dict)

CFG = load_config()


def _arrays(faults, seed=4, duration=1.0):
    doc = {"scenario": {"seed": seed}, "profile": {"rpm": 3000.0, "duration_s": duration, "settle_s": 0.1},
           "config": {"bearing3.clearance": 0.0}, "fault": faults}
    return scenario_plan(CFG, parse_scenario(doc)).source(rig_id="t", start_ns=0).arrays()


@pytest.fixture(scope="module")
def healthy():
    return _arrays([])


def test_probe_gapped_off_clips_at_the_end_of_its_linear_range(healthy):
    a = _arrays([{"type": "probe_saturation", "channel": "disk1_v", "gap_error_m": 0.9995e-3}])
    x, x0 = a["channels"]["disk1_v"], healthy["channels"]["disk1_v"]
    top = 1.0e-3   # half the 2 mm linear range, from the installed gap
    unclipped = x0 + 0.9995e-3
    assert np.max(unclipped) > top + 2e-6                               # it would go beyond ...
    assert np.max(x) < top + 0.5e-6                                     # ... but is held there (DAQ noise on top)
    assert np.mean(np.abs(x - top) < 0.3e-6) > 0.1                      # for a good share of the time
    low = unclipped < top - 2e-6
    np.testing.assert_allclose(x[low], unclipped[low], atol=0.5e-6)     # below the clip: the reading + gap error
    for c in CHANNELS:
        if c != "disk1_v":
            np.testing.assert_array_equal(a["channels"][c], healthy["channels"][c])


def test_dropouts_lose_whole_blocks(healthy):
    a = _arrays([{"type": "dropout", "channels": ["frame3_v"], "probability": 0.5}], duration=2.0)
    x = a["channels"]["frame3_v"].reshape(-1, 1024)
    lost = np.isnan(x).all(axis=1)
    assert np.isnan(x).any(axis=1).sum() == lost.sum()                  # whole blocks or nothing
    assert 0.25 < lost.mean() < 0.75
    assert not np.isnan(a["channels"]["frame3_h"]).any()


def test_noise_burst_raises_the_noise_in_its_window_only(healthy):
    a = _arrays([{"type": "noise_burst", "channels": ["frame3_h"], "onset_s": 0.4, "duration_s": 0.2,
                  "rms_v": 0.02}])
    d = a["channels"]["frame3_h"] - healthy["channels"]["frame3_h"]
    t = a["t0_s"] + np.arange(len(d)) / a["fs_hz"]
    inside = (t > 0.41) & (t < 0.59)
    outside = (t < 0.35) | (t > 0.65)                                   # whole 40 ms blocks overlapping it
    assert np.std(d[inside]) == pytest.approx(0.02 / 20.0, rel=0.1)     # 20 V/(m/s) pickup
    assert np.all(d[outside] == 0)                                      # same noise elsewhere, bit for bit


def test_missed_keyphasor_pulses_and_the_speed_still_read(healthy):
    from rig.diagnostics import dsp

    a = _arrays([{"type": "keyphasor_miss", "probability": 0.1}], duration=2.0)
    healthy = _arrays([], duration=2.0)
    n0, n1 = len(healthy["keyphasor_s"]), len(a["keyphasor_s"])
    assert 0.8 < n1 / n0 < 0.97
    assert set(np.round(a["keyphasor_s"], 9)) <= set(np.round(healthy["keyphasor_s"], 9))
    rpm = dsp.tach_to_rpm(a["keyphasor_s"], np.array([1.0]))            # the cleaner fills them in
    assert rpm[0] == pytest.approx(3000.0, rel=1e-3)


def test_healthy_daq_unchanged_by_the_fault_inputs():
    daq_a, daq_b = Daq(CFG, 25600.0), Daq(CFG, 25600.0)
    rt = SensorFaultRuntime([ProbeSaturation(onset_s=5.0)], seed=0)
    n = 1024
    th = np.arange(n) * 0.01
    disp = {k: 1e-6 * np.sin(th + i) for i, k in enumerate(("disk1_y", "disk1_z", "disk2_y", "disk2_z"))}
    vel = {k: 1e-4 * np.cos(th + i) for i, k in enumerate(("support3_y", "support3_z", "frame3_y", "frame3_z"))}
    rt.before(daq_b, 0.0, 0.04)                                          # not active yet: zeros
    a = daq_a.process(0.0, np.full(n, 3000.0), th, disp, vel)
    b = daq_b.process(0.0, np.full(n, 3000.0), th, disp, vel)
    for c in CHANNELS:
        np.testing.assert_array_equal(a.counts[c], b.counts[c])


def test_sensor_fault_tables_are_checked():
    with pytest.raises(ValueError, match="channel"):
        ProbeSaturation(channel="frame3_v")
    with pytest.raises(ValueError, match="probability"):
        Dropout(probability=1.5)
    with pytest.raises(ValueError, match="channels"):
        NoiseBurst(channels=("disk9_v",))
    with pytest.raises(ValueError, match="unknown key"):
        sensor_fault_from_dict({"type": "keyphasor_miss", "prob": 0.1})
    assert KeyphasorMiss(onset_s=1.0, duration_s=1.0).active(1.5, 1.54)
    assert not KeyphasorMiss(onset_s=1.0, duration_s=1.0).active(2.0, 2.04)
