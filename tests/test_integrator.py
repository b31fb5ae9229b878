"""Event-function Newmark (paper §3) on a free journal bouncing in the clearance."""

import numpy as np
import pytest

from rig.config import load_config
from sim import integrate
from sim.bearing import slice_table
from sim.model import build_model

H = 1.0 / 25600


def _free_journal(method, v0=0.02, clearance=1.013e-4, nsteps=3000, h=H, damp=0.0):
    """A 3 kg journal with no support inside the CRB, moving along +y from the centre."""
    crb = build_model(load_config()).crb
    xk, h2, ks = slice_table(crb)
    m = 3.0
    M = np.diag([m, m, 0.01, 0.01])
    K = np.diag([0.0, 0.0, 1e3, 1e3])
    C = np.zeros((4, 4))
    G = np.zeros((4, 4))
    P = np.eye(4)
    O = np.eye(4)[:2]
    tk = np.array([0.0, 1.0])
    wk = np.zeros(2)
    thk = np.zeros(2)
    ev = np.zeros(64)
    centr = np.array([crb.roller_mass, crb.pitch_diameter, ks, float(crb.slices)])
    Y, V, contact, FB, stats, q, v = integrate.run(
        h, nsteps, 1, np.zeros(4), np.array([v0, 0, 0, 0.0]), M, K, C, G, P, np.zeros(4), O, tk, wk, thk,
        np.zeros(4), np.zeros((0, 4)), np.zeros((0, 4)), np.zeros(0), np.zeros(0), np.zeros((0, 3)),
        crb.rollers, xk, h2, ks, clearance, crb.cage_ratio, 0.0, centr, damp, True, method, 0.05, 0.0,
        np.zeros(0, np.int64), ev, np.zeros(0), np.zeros((2, 4)), np.zeros(6), np.zeros(5))
    return Y, V, FB, stats, ev[: min(int(stats[0]), 64)], m


@pytest.mark.parametrize("split", [integrate.EVENT, integrate.EVENT_EXACT])
def test_event_split_finds_known_onset_time(split):
    clearance, v0 = 1.013e-4, 0.02
    xk, h2, _ = slice_table(build_model(load_config()).crb)
    t_star = (clearance + h2.min()) / v0  # free flight: the crown's centre slice touches here
    assert abs(t_star / H - round(t_star / H)) > 0.2
    _, _, _, stats, ev, _ = _free_journal(split, v0, clearance)
    assert stats[3] >= 1
    assert ev[0] == pytest.approx(t_star, abs=1e-9)
    if split == integrate.EVENT_EXACT:
        assert stats[2] == 1 + 2 * stats[3]          # two factorisations per split step
    _, _, _, _, ev_classic, _ = _free_journal(integrate.FROZEN, v0, clearance)
    assert abs(ev_classic[0] - t_star) > 1e-3 * H  # the classical scheme sees it on the grid only
    assert abs(ev_classic[0] - t_star) <= H


@pytest.mark.parametrize("method", [integrate.EVENT, integrate.EVENT_EXACT, integrate.FROZEN, integrate.IMPLICIT])
def test_energy_balance_without_damping(method):
    """Elastic impacts, no damping: the journal leaves each impact as fast as it came."""
    Y, V, FB, stats, ev, m = _free_journal(method, nsteps=4000)
    vy = V[:, 0]
    free = (FB[:, 0] == 0) & (np.abs(Y[:, 0]) < 0.5e-4)
    speeds = np.abs(vy[free])
    assert stats[0] >= 4  # begins and ends of at least two impacts
    # the classical scheme's error depends on where the impacts fall on the step grid
    # (measured 0.17–0.23 as rounding moved them); the event split's does not
    tol = {integrate.EVENT: 1e-2, integrate.EVENT_EXACT: 1e-2, integrate.IMPLICIT: 2e-2, integrate.FROZEN: 3e-1}[method]
    assert np.max(np.abs(speeds / 0.02 - 1)) < tol


def test_event_split_beats_classical_energy_error():
    errs = {}
    for method in (integrate.EVENT, integrate.FROZEN):
        Y, V, FB, _, _, _ = _free_journal(method, nsteps=4000)
        free = (FB[:, 0] == 0) & (np.abs(Y[:, 0]) < 0.5e-4)
        errs[method] = np.max(np.abs(np.abs(V[free, 0]) / 0.02 - 1))
    assert errs[integrate.EVENT] < 0.2 * errs[integrate.FROZEN]


def test_contact_damping_dissipates():
    Y, V, FB, _, _, _ = _free_journal(integrate.EVENT, nsteps=4000, damp=2e-5)
    free = (FB[:, 0] == 0) & (np.abs(Y[:, 0]) < 0.5e-4)
    assert np.min(np.abs(V[free, 0][-50:])) < 0.02 * 0.99


@pytest.mark.slow
def test_a_run_compiled_in_the_process_equals_the_same_run_loaded_from_the_cache(tmp_path):
    """The chaotic 5600 rpm response amplifies any last-bit difference: with fastmath the
    kernels' arithmetic depended on how numba inlined them, and a fresh compile differed
    from the cached code. Two processes on one empty cache: the first compiles, the second
    loads; both must give the same bits."""
    import os
    import subprocess
    import sys

    code = ("import numpy as np\n"
            "from rig.config import load_config\n"
            "from sim.simulate import Profile, Simulator\n"
            "r = Simulator(load_config()).run(Profile.constant(5600, 0.3), settle=0.2)\n"
            "print(repr(float(np.sum(r.y['frame3_y']))), r.stats['events'])\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = [subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True,
                          timeout=600, check=True).stdout for _ in range(2)]
    assert out[0] == out[1] and out[0].strip()


def _one_x_um(y: np.ndarray, fs: float, rpm: float) -> float:
    """1X amplitude (µm) of a record of whole revolutions."""
    t = np.arange(len(y)) / fs
    e = np.exp(-2j * np.pi * rpm / 60.0 * t)
    return float(2 * abs(np.mean((y - y.mean()) * e)) * 1e6)


@pytest.mark.slow
def test_the_unreduced_model_splits_exactly_and_agrees_with_the_reduced_one(monkeypatch):
    """What the reduction costs, with the clearance bearing in contact and out of it: the
    unreduced 180-DOF model (ω_max·h = 30) against the 30-DOF Craig–Bampton one at 1000 rpm
    (journal on the rollers 80 % of the time, an event every few milliseconds). With the
    interpolating split the unreduced model runs away, which is why it splits exactly."""
    from sim.simulate import Diverged, Profile, Simulator

    cfg = load_config()
    fs, rpm, dur = 25600.0, 1000.0, 0.36        # six revolutions
    red = Simulator(cfg)
    full = Simulator(cfg, reduction="none")
    assert red.omega_max / fs < integrate.EXACT_SPLIT_OMEGA_H < full.omega_max / fs
    r_red = red.run(Profile.constant(rpm, dur))
    r_full = full.run(Profile.constant(rpm, dur))
    assert r_full.stats["split_steps"] > 20 and r_full.stats["factorisations"] >= 2 * r_full.stats["split_steps"]
    assert r_red.stats["factorisations"] < 5                  # the reduced model's split needs none
    assert abs(r_full.contact.mean() - r_red.contact.mean()) < 0.02
    for st in ("disk1_y", "disk2_y", "support3_y", "frame3_y"):
        a_red, a_full = _one_x_um(r_red.y[st], fs, rpm), _one_x_um(r_full.y[st], fs, rpm)
        assert a_full == pytest.approx(a_red, rel=0.02), st
    monkeypatch.setattr(integrate, "EXACT_SPLIT_OMEGA_H", np.inf)   # the interpolating split
    with pytest.raises(Diverged):
        full.run(Profile.constant(rpm, 0.2))


def test_decimated_outputs_are_every_nth_step_and_a_zero_decimation_is_refused():
    from sim.simulate import Profile, Simulator

    sim = Simulator(load_config())
    full = sim.run(Profile.constant(3000, 0.02))
    every3 = sim.run(Profile.constant(3000, 0.02), decim=3)
    assert len(every3.t) == len(full.t) // 3
    np.testing.assert_array_equal(every3.y["disk2_y"], full.y["disk2_y"][2::3][:len(every3.t)])
    np.testing.assert_allclose(every3.t, full.t[2::3][:len(every3.t)])
    # the kernel runs under numpy's error model, where a modulo by zero would not raise
    for bad in (0, -1, 1.5):
        with pytest.raises(ValueError, match="decim"):
            sim.run(Profile.constant(3000, 0.01), decim=bad)
