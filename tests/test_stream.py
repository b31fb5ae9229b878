"""The block-wise run a live rig uses is the offline run, bit for bit."""

import numpy as np
import pytest

from rig.config import load_config
from sim.simulate import RPM, Profile, Simulator


@pytest.fixture(scope="module")
def sim():
    return Simulator(load_config())


@pytest.mark.parametrize("block", [1024, 333])
def test_stream_equals_run_bit_for_bit(sim, block):
    p = Profile.ramp(5000.0, 5600.0, 0.3)          # in the clearance: chaotic, so any
    whole = sim.run(p, settle=0.1)                  # difference at a block edge would grow
    parts = list(sim.stream(p, block=block, settle=0.1))
    assert [len(b.t) for b in parts[:-1]] == [block] * (len(parts) - 1)
    np.testing.assert_array_equal(np.concatenate([b.t for b in parts]), whole.t)
    for lab in whole.y:
        np.testing.assert_array_equal(np.concatenate([b.y[lab] for b in parts]), whole.y[lab])
        np.testing.assert_array_equal(np.concatenate([b.v[lab] for b in parts]), whole.v[lab])
    np.testing.assert_array_equal(np.concatenate([b.contact for b in parts]), whole.contact)
    assert sum(len(b.event_times) for b in parts) == len(whole.event_times)
    assert whole.contact.any() and not whole.contact.all()   # the test runs through contact events


def test_shaft_angle_is_the_integral_of_speed(sim):
    p = Profile.up_down(1000.0, 7000.0, 0.2)
    r = sim.run(p)
    w = np.gradient(r.shaft_angle, r.t)
    np.testing.assert_allclose(w[1:-1], r.rpm[1:-1] * RPM, rtol=1e-3)   # 1e-3: the kink at the top
    w_rad_s = r.rpm * RPM
    integral = np.sum(0.5 * (w_rad_s[1:] + w_rad_s[:-1]) * np.diff(r.t))
    assert r.shaft_angle[-1] - r.shaft_angle[0] == pytest.approx(integral, rel=1e-6)


def test_stream_rejects_an_empty_block(sim):
    with pytest.raises(ValueError, match="block"):
        next(sim.stream(Profile.constant(1000.0, 0.01), block=0))


def test_an_orbit_that_leaves_the_bound_between_block_ends_is_caught_when_it_does(sim):
    """The end state back near rest does not hide a station that went 11 mm out in the
    middle of the block (the unreduced model under the interpolating split did this)."""
    from sim.simulate import Diverged

    rest = sim.O @ sim.q_static
    y = np.tile(rest, (10, 1))
    t = 0.5 + np.arange(10) * 1e-3
    sim.check_bounded(sim.q_static, float(t[-1]), y, t)              # at rest: nothing
    y[6, sim.labels.index("disk2_z")] += 0.011
    y[8, sim.labels.index("frame3_y")] = np.nan
    with pytest.raises(Diverged, match=r"t = 0\.506 s: disk2 is 11 mm"):
        sim.check_bounded(sim.q_static, float(t[-1]), y, t)
    y[6] = rest
    with pytest.raises(Diverged, match=r"t = 0\.508 s: frame3 is nan mm"):
        sim.check_bounded(sim.q_static, float(t[-1]), y, t)


def test_a_live_source_computes_the_next_blocks_physics_while_it_measures_this_one(monkeypatch):
    # RigSource.blocks: the kernel (it releases the GIL) runs on a thread of its own, so the
    # DAQ and the encoding overlap with it; the blocks come out in order, as computed in line,
    # and an exception of the physics reaches the consumer at the block it failed on
    import copy
    import threading

    from rig.source.simulated import RigSource
    from sim import simulate as simulate_mod

    cfg = copy.deepcopy(load_config())
    cfg["sim"]["settle"] = 0.05
    threads, real_stream = [], simulate_mod.Simulator.stream

    def spying_stream(self, *a, **k):
        for r in real_stream(self, *a, **k):
            threads.append(threading.get_ident())
            yield r

    monkeypatch.setattr(simulate_mod.Simulator, "stream", spying_stream)
    prof = Profile.ramp(1000, 1100, 0.4)
    blocks = list(RigSource(cfg, prof).blocks())
    assert len(threads) == len(blocks) >= 8
    assert set(threads[1:]) and threading.get_ident() not in threads[1:]   # the first is primed in line
    monkeypatch.setattr(simulate_mod.Simulator, "stream", real_stream)
    in_line = RigSource(cfg, prof)
    in_line.prime()
    expected = [in_line._block(r) for r in [in_line._pending, *in_line._stream]]
    assert [[(m.topic, m.data) for m in b.messages] for b in blocks] == [[(m.topic, m.data) for m in b.messages] for b in expected]

    def failing_stream(self, *a, **k):
        it = real_stream(self, *a, **k)
        yield next(it)
        yield next(it)
        raise simulate_mod.Diverged("the simulation diverged at t = 0.100 s: test")

    monkeypatch.setattr(simulate_mod.Simulator, "stream", failing_stream)
    got = []
    with pytest.raises(simulate_mod.Diverged, match="test"):
        for b in RigSource(cfg, prof).blocks():
            got.append(b)
    assert len(got) == 2
