"""The fast scheme (the production default) against the reference scheme (sim.integrate.run
as written, step by step): the same arithmetic where the speed is constant, agreement far
inside the scheme's own discretisation error on a ramp, and the CLI and the live rig on it."""

import copy

import numpy as np
import pytest

from rig.config import load_config
from sim import integrate
from sim.faults import FaultSchedule, OuterRace, Rub
from sim.simulate import Profile, Simulator

STATIONS = ("disk1_y", "disk2_z", "support3_y", "frame3_y")


@pytest.fixture(scope="module")
def sims():
    cfg = load_config()
    fast = Simulator(cfg)
    return fast, Simulator(cfg, scheme="reference", reduced=fast.red)


def _equal(a, b) -> bool:
    return (all(np.array_equal(a.y[k], b.y[k]) and np.array_equal(a.v[k], b.v[k]) for k in a.y)
            and np.array_equal(a.bearing_force, b.bearing_force) and np.array_equal(a.contact, b.contact)
            and np.array_equal(a.event_times, b.event_times))


def test_the_default_scheme_is_the_fast_one_and_a_wrong_one_is_refused(sims):
    assert sims[0].scheme == "fast"
    with pytest.raises(ValueError, match="scheme"):
        Simulator(load_config(), scheme="quick", reduced=sims[0].red)


@pytest.mark.parametrize("rpm, method", [(5600, "event"), (2500, "event"), (5600, "frozen"), (2500, "implicit")])
def test_at_a_constant_speed_fast_and_reference_agree_bit_for_bit(sims, rpm, method):
    """The fast scheme inlines the calls of the reference: the same operations in the same
    order, so even the chaotic 5600 rpm response is the same to the last bit."""
    fast, ref = sims
    prof = Profile.constant(rpm, 0.3)
    a, b = fast.run(prof, settle=0.1, method=method), ref.run(prof, settle=0.1, method=method)
    assert a.stats["events"] > 50
    assert _equal(a, b)


def test_with_faults_in_blocks_fast_and_reference_agree_bit_for_bit(sims):
    """The rub (the step's explicit contact) and the race defect (the bearing law's other
    branch), in the live rig's blocks."""
    fast, ref = sims
    prof = Profile.constant(6600, 0.3)
    faults = [Rub(onset_s=0.05), OuterRace(onset_s=0.1)]
    a = list(fast.stream(prof, block=1024, settle=0.05, faults=FaultSchedule(fast, faults)))
    b = list(ref.stream(prof, block=1024, settle=0.05, faults=FaultSchedule(ref, faults)))
    assert sum(x.stats["rub_steps"] for x in a) > 100
    assert all(_equal(x, y) for x, y in zip(a, b))


def test_on_a_ramp_the_fast_scheme_is_ten_times_closer_to_the_reference_than_its_own_step_error(sims):
    """On a changing speed the fast scheme interpolates its factorisations (3e-10 relative),
    so it parts from the reference by rounding-sized amounts that contact amplifies. In a
    periodic regime (1000 → 1100 rpm, the clearance bouncing once a turn) the difference
    must stay under a tenth of the reference's own discretisation error at the production
    step, measured as the reference against itself at half the step (the convergence study
    of bench/bench_convergence.py), and under a quarter of it for the impulsive bearing
    force. Measured: 1/100–1/170 for the stations, 1/11 for the force."""
    fast, ref = sims
    prof = Profile.ramp(1000, 1100, 1.0)
    a = fast.run(prof, settle=0.5)
    b = ref.run(prof, settle=0.5)
    b2 = ref.run(prof, settle=0.5, fs=51200, decim=2)
    assert a.stats["factorisations"] < b.stats["factorisations"] / 5
    assert not _equal(a, b)
    for k in STATIONS:
        assert np.max(np.abs(a.y[k] - b.y[k])) < 0.1 * np.max(np.abs(b2.y[k] - b.y[k])), k
    assert np.max(np.abs(a.bearing_force - b.bearing_force)) < 0.25 * np.max(np.abs(b2.bearing_force - b.bearing_force))


def test_a_ramp_in_blocks_is_the_same_run_as_in_one_call(sims):
    """The interpolated factorisation depends on the speed alone, not on where a call began:
    the live rig's blocks give the offline run bit for bit."""
    fast, _ = sims
    prof = Profile.ramp(3000, 3600, 0.3)
    one = fast.run(prof, settle=0.05)
    blocks = list(fast.stream(prof, block=1000, settle=0.05))
    for k in STATIONS:
        assert np.array_equal(np.concatenate([b.y[k] for b in blocks]), one.y[k])


@pytest.fixture
def kernel_calls(monkeypatch):
    """Every call of the kernel, recorded with its ``lean`` flag (True: the fast scheme)."""
    calls = []
    real = integrate.run

    def spy(*args):
        calls.append(bool(args[40]))
        return real(*args)

    monkeypatch.setattr(integrate, "run", spy)
    return calls


def test_rig_simulate_runs_the_fast_scheme(kernel_calls, tmp_path, capsys):
    from rig.cli import main

    assert main(["simulate", "--rpm", "3000", "--duration", "0.2", "--set", "sim.settle=0.05",
                 "--out", str(tmp_path / "x.npz")]) == 0
    assert kernel_calls and all(kernel_calls)


def test_the_live_rig_runs_the_fast_scheme(kernel_calls):
    """``rig run`` publishes what RigSource computes (rig.cli.nodes.run)."""
    from rig.source.simulated import RigSource

    cfg = copy.deepcopy(load_config())
    cfg["sim"]["settle"] = 0.05
    src = RigSource(cfg, Profile.ramp(1000, 1100, 0.2))
    next(src.blocks())
    assert kernel_calls and all(kernel_calls)
