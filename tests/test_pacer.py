"""Pacing against the wall clock: blocks go out when due, late ones are counted."""

import pytest

from rig.live import Pacer


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_blocks_are_due_at_their_simulated_end_over_the_speed_factor():
    clk = FakeClock()
    p = Pacer(speed_factor=2.0, block_s=0.04, clock=clk)
    p.start()
    assert p.wait_s(0.04) == pytest.approx(0.02)      # twice as fast as real time
    clk.now += 0.02
    assert p.wait_s(0.04) == 0.0
    assert p.published(0.04) == pytest.approx(0.0)
    assert p.overruns == 0


def test_a_late_block_is_an_overrun_and_its_lag_is_kept():
    clk = FakeClock()
    p = Pacer(speed_factor=1.0, block_s=0.04, clock=clk)
    p.start()
    clk.now += 0.04 + 0.010
    assert p.published(0.04) == pytest.approx(0.010)   # late, but within one block: no overrun
    clk.now += 0.04 + 0.050
    assert p.published(0.08) == pytest.approx(0.060)
    assert p.overruns == 1
    p50, p99 = p.lag_percentiles_ms()
    assert 10.0 <= p50 <= 60.0 and p99 == pytest.approx(59.5, abs=0.6)


class FakeTime:
    """One fake clock behind ``time.time_ns`` and ``time.monotonic``: only the fakes move it."""

    def __init__(self):
        self.ns = 1_000_000_000_000      # 1000 s: exact in the float of monotonic()

    def time_ns(self):
        return self.ns

    def monotonic(self):
        return self.ns / 1e9

    def sleep(self, s):
        self.ns += round(s * 1e9)


class SlowSession:
    """A zenoh session where declaring a queryable or a token takes 10 ms (a queryable
    takes ~10 ms on loopback, a publisher ~0.1 ms); puts are recorded with the fake time."""

    def __init__(self, clock):
        self.clock, self.puts = clock, []

    def _slow(self):
        self.clock.sleep(0.010)
        return self

    def declare_publisher(self, key, **kw):
        session = self

        class Pub:
            def put(self, data):
                session.puts.append((key, session.clock.ns, data))

            def undeclare(self):
                pass
        return Pub()

    def declare_queryable(self, key, cb):
        return self._slow()

    def liveliness(self):
        return self

    def declare_token(self, key):
        return self._slow()

    def undeclare(self):
        pass

    @property
    def info(self):                    # a peer without a router (rig.bus.routers)
        return type("Info", (), {"routers_zid": staticmethod(lambda: [])})()


class FakeSource:
    """Blocks whose data times derive from ``start_ns`` when they are made (as RigSource)."""
    rig_id, block_s, start_ns = "t", 0.04, 0

    class profile:
        rpm = [1000.0]

    def prime(self):
        pass

    def meta(self):
        return {"rig_id": self.rig_id, "start_ns": self.start_ns}

    def status(self, **kw):
        from rig import wire
        return wire.Outgoing("rig/t/status", "rig.v1.RigStatus", b"", kw["wall_ns"], 0)

    def blocks(self):
        from rig import wire
        from rig.source import Block
        for k in range(1, 6):
            end_ns = self.start_ns + round(k * self.block_s * 1e9)     # the block's last sample ends
            yield Block([wire.Outgoing("rig/t/sensor/x", "rig.v1.SampleBlock", str(end_ns).encode(),
                                       end_ns - 40_000_000, k)], k * self.block_s, 1000.0, 0.0)


def test_live_blocks_go_out_when_their_data_time_says_they_end(monkeypatch):
    """The data clock (start_ns) and the pacer's clock start together: a block is published
    at the end of its last sample by its own time stamps, not later by the time it took to
    declare the meta queryable, the liveliness token and the status publisher."""
    from rig import bus, live

    clock = FakeTime()
    monkeypatch.setattr(live, "time", clock)
    monkeypatch.setattr(live, "Pacer", lambda sf, bs: Pacer(sf, bs, clock=clock.monotonic))
    stop = bus.StopFlag()
    monkeypatch.setattr(stop, "wait", lambda s: clock.sleep(s) or False)
    session = SlowSession(clock)
    summary = live.run_live(FakeSource(), session, stop=stop)
    sent = [(t, int(d)) for k, t, d in session.puts if k == "rig/t/sensor/x"]
    assert summary.blocks == len(sent) == 5
    lags_ms = [(t - end) / 1e6 for t, end in sent]
    assert all(-1e-3 <= x < 1.0 for x in lags_ms), lags_ms       # ms; never early, not late
