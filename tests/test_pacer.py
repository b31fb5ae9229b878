"""Pacing against the wall clock: blocks go out when due, late ones are counted."""

import time

import pytest

from loopback import until
from rig.source.pacing import Pacer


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
    def info(self):                    # a peer without a router: no transport events (rig.bus.RouterLinks)
        return self

    def declare_transport_events_listener(self, cb, history=False):
        return self

    def transports(self):
        return []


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
        from rig.bus import wire
        return wire.Outgoing("rig/t/status", "rig.v1.RigStatus", b"", kw["wall_ns"], 0)

    def blocks(self):
        from rig.bus import wire
        from rig.source.simulated import Block
        for k in range(1, 6):
            end_ns = self.start_ns + round(k * self.block_s * 1e9)     # the block's last sample ends
            yield Block([wire.Outgoing("rig/t/sensor/x", "rig.v1.SampleBlock", str(end_ns).encode(),
                                       end_ns - 40_000_000, k)], k * self.block_s, 1000.0, 0.0)


def test_live_blocks_go_out_when_their_data_time_says_they_end(monkeypatch):
    """The data clock (start_ns) and the pacer's clock start together: a block is published
    at the end of its last sample by its own time stamps, not later by the time it took to
    declare the meta queryable, the liveliness token and the status publisher."""
    from rig import bus
    from rig.source import pacing as live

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


# ---------------------------------------------------------------- computed ahead

def test_blocks_come_out_in_order_computed_at_most_depth_ahead():
    from rig import bus
    from rig.source.pacing import Ahead

    made, asked = [], [0]                     # blocks made, each with how many gets had begun

    def blocks():
        for k in range(20):
            made.append((k, asked[0]))
            yield k

    def get():
        asked[0] += 1
        return ahead.get(stop)

    stop = bus.StopFlag()
    ahead = Ahead(blocks(), depth=3)
    try:
        assert get() == 0
        assert until(lambda: len(made) >= 3)  # the thread fills its places ...
        assert [k for k, _ in made] == [0, 1, 2]   # ... and waits: the one taken (until the next get) and two ready
        assert get() == 1
        assert until(lambda: len(made) >= 4)
        assert [get() for _ in range(18)] == list(range(2, 20))
        assert get() is None and get() is None
    finally:
        ahead.close()
    # never more than depth ahead: block k is made once k - depth + 1 places were freed, one by
    # each get after the first (whenever the thread ran)
    assert all(k <= 3 - 1 + max(n - 1, 0) for k, n in made), made


def test_an_error_of_the_computing_thread_is_raised_by_the_get_of_its_block():
    from rig import bus
    from rig.source.pacing import Ahead

    def blocks():
        yield 1
        yield 2
        raise RuntimeError("integrator diverged")

    stop = bus.StopFlag()
    ahead = Ahead(blocks(), depth=5)
    assert [ahead.get(stop), ahead.get(stop)] == [1, 2]
    with pytest.raises(RuntimeError, match="integrator diverged"):
        ahead.get(stop)
    assert ahead.get(stop) is None
    ahead.close()
    assert not ahead._thread.is_alive()


def test_a_stop_ends_the_computing_thread_even_with_the_queue_full():
    from rig import bus
    from rig.source.pacing import Ahead

    made = []

    def blocks():
        for k in range(10**9):
            made.append(k)
            yield k

    stop = bus.StopFlag()
    ahead = Ahead(blocks(), depth=2)
    assert until(lambda: len(made) >= 2)      # the queue is full
    stop.set("SIGINT")
    assert ahead.get(stop) is None
    ahead.close(timeout_s=2.0)
    assert not ahead._thread.is_alive()


class WallTime:
    """The real clock with FakeTime's interface (for SlowSession)."""

    @property
    def ns(self):
        return time.time_ns()

    def sleep(self, s):
        time.sleep(s)


class TimedSource(FakeSource):
    """``n`` blocks of ``block_s``; making block k takes ``slow[k]`` seconds (wall clock),
    and making block ``fail_at`` raises."""

    def __init__(self, n, block_s, slow=None, fail_at=None, stop_at=None):
        self.n, self.block_s, self.slow, self.fail_at = n, block_s, slow or {}, fail_at
        self.stop_at = stop_at                # (k, StopFlag): making block k sets the flag

    def blocks(self):
        from rig.bus import wire
        from rig.source.simulated import Block
        for k in range(1, self.n + 1):
            time.sleep(self.slow.get(k, 0.0))
            if k == self.fail_at:
                raise RuntimeError(f"block {k} failed")
            if self.stop_at and k == self.stop_at[0]:
                self.stop_at[1].set("SIGINT")
            end_ns = self.start_ns + round(k * self.block_s * 1e9)
            yield Block([wire.Outgoing("rig/t/sensor/x", "rig.v1.SampleBlock", str(end_ns).encode(),
                                       end_ns - round(self.block_s * 1e9), k)], k * self.block_s, 1000.0, 0.0)


def _run_timed(source, ahead_blocks, stop=None):
    from rig import bus
    from rig.source import pacing as live

    session = SlowSession(WallTime())
    summary = live.run_live(source, session, stop=stop or bus.StopFlag(), ahead_blocks=ahead_blocks)
    sent = [(t, int(d)) for k, t, d in session.puts if k == "rig/t/sensor/x"]
    return summary, [(t - end) / 1e9 for t, end in sent]


def test_a_compute_burst_the_queue_covers_leaves_no_block_late():
    """Block 8 takes 0.3 s to make, due 0.4 s after the start: computed ahead (8 blocks of
    50 ms) it is ready in time; computed one ahead only it goes out ~0.2 s late, an overrun
    of a block that was not ready (the simulation behind). Never early either way. (A busy
    machine may still stall the publishing thread itself: not what this judges.)"""
    summary, lags = _run_timed(TimedSource(12, 0.05, slow={8: 0.3}), ahead_blocks=8)
    assert summary.blocks == len(lags) == 12
    assert all(x >= 0.0 for x in lags), lags
    assert summary.overruns_behind == 0 and lags[7] < 0.15, lags        # the same line as below: 0.15 s
    summary, lags = _run_timed(TimedSource(12, 0.05, slow={8: 0.3}), ahead_blocks=1)
    assert all(x >= 0.0 for x in lags), lags
    assert lags[7] > 0.15 and summary.overruns >= 1 and summary.overruns_behind >= 1


def test_a_stop_or_a_failed_block_ends_the_live_loop_and_its_thread():
    import threading

    from rig import bus

    # the stop comes when block 20 is made (not from a timer: a loaded machine may take
    # longer than any timer to start the loop); blocks up to 5 ahead are then dropped
    stop = bus.StopFlag()
    summary, lags = _run_timed(TimedSource(1000, 0.02, stop_at=(20, stop)), ahead_blocks=5, stop=stop)
    assert summary.reason == "SIGINT" and 14 <= summary.blocks < 20
    with pytest.raises(RuntimeError, match="block 4 failed"):
        _run_timed(TimedSource(10, 0.02, fail_at=4), ahead_blocks=5)
    assert until(lambda: not [t for t in threading.enumerate() if t.name == "rig-compute"], 2.0)


def test_the_link_ledger_counts_what_a_cut_and_a_stalled_link_may_have_lost():
    """Blocks every 0.04 s; the router goes at 1.0 s and is back at 1.4 s. Blocks handed in
    the ``keep_s`` before the cut are at risk, those published while cut off are lost; then
    the sender refuses two blocks (dropped) and takes them again."""
    from rig.source.pacing import LinkLedger

    led = LinkLedger(lease_s=0.2, hold_s=2.0)
    lines = []
    t = 0.0
    for i in range(60):
        t = round(0.04 * (i + 1), 2)
        routers = 0 if 1.0 <= t < 1.4 else 1
        ok = not 2.0 <= t < 2.08                      # refused twice: 2.0, 2.04
        lines += [x for x in (led.link(routers, t, t, keep_s=0.25), led.published(ok, t, t)) if x]
    assert led.at_risk == 6                             # handed at 0.76 < t <= 0.96 (keep_s before 1.0)
    assert led.cut_blocks == 10                         # 1.00, 1.04, ..., 1.36
    assert led.dropped == 2 and led.uplink.outages == [pytest.approx(0.4)]
    assert [x.split(";")[0] for x in lines] == [
        "rig: cut off from the router at t = 1.00 s",
        "rig: back on the router after 0.4 s",
        "rig: the link took nothing for 2 s at t = 2.00 s",
        "rig: the link takes blocks again at t = 2.08 s"]
    assert "up to 6 published in the 0.2 s before" in lines[0]
    assert led.note == ("10 blocks published while cut off from the router, up to 6 before; "
                        "2 blocks dropped: the link took nothing for 2 s")
