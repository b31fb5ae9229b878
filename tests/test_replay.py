"""rig replay on loopback: a recorder recording a replay writes the log again, byte for
byte and in order; 1× keeps the original timing; split files replay as one; control
over zenoh and the keyboard; a truncated log replays what it holds; bad input exit 2."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import jitter
from loopback import free_endpoint, listening_session, until, wait_node
from rig import bus
from rig.bus import wire
from rig import wire_pb2 as pb
from rig.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _rig(*args, timeout=120, **kw):
    return subprocess.run([sys.executable, "-m", "rig", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, **kw)


def _messages(paths, log_time_order):
    """(topic, data, log_time) with the plain mcap reader, files in the order given."""
    out, meta = [], {}
    for p in paths:
        with open(p, "rb") as f:
            r = make_reader(f)
            out += [(c.topic, m.data, m.log_time)
                    for _s, c, m in r.iter_messages(log_time_order=log_time_order)]
            meta.update({m.name: m.metadata for m in r.iter_metadata()})
    return out, meta


def _recorder(out: Path, ep: str, *extra):
    return subprocess.Popen([sys.executable, "-m", "rig", "record", "--out", str(out),
                             "--set", f"bus.endpoint={ep}", *extra], cwd=ROOT,
                            stderr=subprocess.PIPE, text=True)


def _record_replay(tmp_path, src, *replay_args, record_args=(), name="rec.mcap"):
    """On the test's own bus, start a recorder, replay ``src`` into it, return (recorded
    files, replay, recorder stderr)."""
    s, ep = listening_session()
    out = tmp_path / name
    try:
        rec = _recorder(out, ep, *record_args)
        wait_node(s, "rig/any/node/recorder")                # the recorder subscribes first
        r = _rig("replay", *map(str, src), "--set", f"bus.endpoint={ep}", *replay_args)
        _, err = rec.communicate(timeout=60)
    finally:
        s.close()
    assert rec.returncode == 0, err
    assert r.returncode == 0, r.stderr
    files = sorted(tmp_path.glob(out.stem + "*.mcap"))
    return files, r, err


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """2 s of the simulated rig: every topic, the rig's final 'finished' status, meta."""
    p = tmp_path_factory.mktemp("log") / "run.mcap"
    r = _rig("simulate", "--rpm", "3000", "--duration", "2.0", "--out", str(p), "--set", "sim.settle=0.2")
    assert r.returncode == 0, r.stderr
    return p


def test_what_a_recorder_lacks_is_sent_again_from_the_first_message_it_lacks():
    """Sent: a recorder has a prefix of each topic (a link delivers in order); it is sent
    again from the first message it lacks, and what is no longer kept is counted lost."""
    from replay.mcapfile import LogMessage
    from replay.replayer import Sent

    def msg(topic, i):
        return LogMessage(topic, "s", "protobuf", b"x" * 10, i, i, i)

    order = [msg(t, i) for i in range(4) for t in ("a", "b", "c")]      # a0 b0 c0 a1 b1 c1 ...
    sent = Sent("r", max_bytes=10 * 8)                                  # the last 8 kept
    for m in order:
        sent.add(m)
    assert [m for m, _, _ in sent.kept] == order[4:] and sent.count == {"a": 4, "b": 4, "c": 4}
    assert [wire.replay_number(a) for *_, a in sent.kept][:2] == [(b"r", 5, 2), (b"r", 6, 2)]   # b1, c1
    every = lambda t: True                                             # noqa: E731
    # kept: b1 c1 a2 b2 c2 a3 b3 c3; it has all up to a2 (a0-a2, b0-b1, c0-c1): again from b2
    assert sent.lacking({"a": 3, "b": 2, "c": 2}, every) == (3, 0)
    assert sent.lacking({"a": 4, "b": 4, "c": 4}, every) == (8, 0)        # has it all: nothing again
    assert sent.lacking({"a": 1, "b": 1, "c": 1}, every) == (0, 1)        # a1 is no longer kept
    assert sent.lacking({"a": 2}, lambda t: t == "a") == (2, 0)           # it records only "a": from a2
    assert sent.short({"a": 4, "b": 3}, every) == 1 + 4 and sent.short({"a": 4}, lambda t: t == "a") == 0


def _replayed(orders, topics=("rig/x/a", "rig/x/b", "rig/x/c")):
    """Replay "r"'s messages of rig x by their order (1, 2, ...) over ``topics`` in turn, as
    a recorder receives them: (order, number on its topic, Inbox item)."""
    return [(g, (g - 1) // len(topics) + 1, (topics[(g - 1) % len(topics)], "s", b"x" * 10, g, None))
            for g in orders]


def _taken(order, orders, now=0.0) -> list[int]:
    return [it[3] for g, n, item in _replayed(orders) for it in order.take(b"r", g, n, item, now)]


def test_a_recorder_writes_a_replay_in_its_order_through_a_hole_and_drops_the_copies():
    """A frozen router lost 4-6 and delivered 7-9 after them; the replay, told what the
    recorder has (1-3: 7-9 wait, they are not counted), sends again from 4. Written: 1-12
    once each, in order; 7-9's second copies dropped. Per topic the same."""
    from replay.recorder import ReplayOrder

    for by_rig in (True, False):
        order = ReplayOrder(by_rig, hold_s=10.0)
        assert _taken(order, [1, 2, 3, 7, 8, 9]) == [1, 2, 3] and order.waiting == 3
        again = _taken(order, range(4, 13), now=1.0)
        assert order.copies == 3 and order.waiting == 0 and order.given_up == 0 and order.due(now=100.0) == []
        # the whole rig in the log's order; per topic, each topic's (a 4 7 10, b 5 8 11, ...)
        assert again == (list(range(4, 13)) if by_rig else [4, 7, 5, 8, 6, 9, 10, 11, 12])


def test_a_topic_without_a_hole_waits_for_its_rigs_others_so_the_file_keeps_the_log_order():
    """Only 4 (topic a) lost: b's and c's 5-9 are in order on their topics, yet wait for
    a's hole when the recorder takes the whole rig (the file keeps the log's order); one
    that takes some topics orders each on its own. Another replay's messages never wait."""
    from replay.recorder import ReplayOrder

    whole, some = ReplayOrder(True, hold_s=10.0), ReplayOrder(False, hold_s=10.0)
    assert _taken(whole, [1, 2, 3, 5, 6, 7, 8, 9]) == [1, 2, 3]
    other = ("rig/x/a", "s", b"y", 0, None)
    assert whole.take(b"q", 1, 1, other, now=0.0) == [other]
    assert _taken(whole, [4]) == list(range(4, 10))
    assert _taken(some, [1, 2, 3, 5, 6, 7, 8, 9]) == [1, 2, 3, 5, 6, 8, 9]    # a's 7 waits for its 4
    assert _taken(some, [4]) == [4, 7]


def test_a_hole_the_replay_never_fills_is_written_past_after_hold_s_and_nothing_is_lost():
    """The replay never sends 4 again (it did not see this recorder at its start): after
    ``hold_s`` what waited is written past the hole (counted), in order; a late 4 is a copy
    now (dropped: it would land out of order); ``release_all`` at the end, and past
    ``max_bytes``, the same."""
    from replay.recorder import ReplayOrder

    order = ReplayOrder(True, hold_s=2.0)
    assert _taken(order, [1, 2, 3, 5, 6]) == [1, 2, 3]
    assert order.due(now=1.9) == [] and order.waiting == 2
    assert [it[3] for it in order.due(now=2.0)] == [5, 6] and order.given_up == 1
    assert _taken(order, [4, 7], now=3.0) == [7] and order.copies == 1
    small = ReplayOrder(True, hold_s=10.0, max_bytes=25)                  # three 10-byte payloads overflow
    assert _taken(small, [1, 3, 5]) == [1] and _taken(small, [6]) == [3, 5, 6] and small.waiting == 0
    rest = ReplayOrder(True)
    assert _taken(rest, [1, 5]) == [1]
    assert [it[3] for it in rest.release_all()] == [5] and rest.waiting == 0


def test_a_recorder_given_a_replay_with_a_hole_counts_only_what_precedes_it_and_files_the_log(log, tmp_path):
    """The bus end of ``ReplayOrder``: a replay's marked messages 1-20, then 31-40 (21-30
    lost, as a frozen router does); asked, the recorder counts 1-20 only, so the replay
    sends again from 21 (21-60, 31-40 a second time): the file holds 1-60 once each, in the
    log's order, and the summary says 10 came twice."""
    from replay.reader import LogFiles
    from replay.replayer import Sent, received

    with LogFiles(log) as lf:
        msgs = [m for m in lf.messages() if m.encoding == "protobuf"][:60]
    sent = Sent("t")
    marks = [sent.add(m) for m in msgs]
    s, ep = listening_session()
    out = tmp_path / "rec.mcap"
    rec = _recorder(out, ep)
    pubs = {}
    try:
        wait_node(s, "rig/any/node/recorder")
        for m in msgs:
            pubs.setdefault(m.topic, bus.data_publisher(s, m.topic, m.schema))
        assert all(bus.wait_for_subscribers(p, 10.0) for p in pubs.values())

        def put(first, last):                                   # by the replay's order, 1-based
            for m, mark in zip(msgs[first - 1:last], marks[first - 1:last]):
                pubs[m.topic].put(m.data, attachment=mark)

        def counts() -> dict[str, int]:
            # asked again when no answer came in time, as the replayer's catch-up does (on a
            # loaded host one query in a few runs went unanswered for 2 s)
            deadline = time.monotonic() + 10.0
            while not (answers := received(s, timeout_s=2.0)) and time.monotonic() < deadline:
                pass
            (answer,) = answers.values()
            return answer["received"]

        put(1, 20)
        put(31, 40)
        prefix = {}
        for m in msgs[:20]:
            prefix[m.topic] = prefix.get(m.topic, 0) + 1
        t_end = time.monotonic() + 10
        while counts() != prefix and time.monotonic() < t_end:
            time.sleep(0.1)
        assert counts() == prefix                               # 31-40 wait, uncounted
        put(21, 60)
        whole = {t: sent.count[t] for t in sent.count}
        while counts() != whole and time.monotonic() < t_end + 10:
            time.sleep(0.1)
        assert counts() == whole
    finally:
        for p in pubs.values():
            p.undeclare()
        s.close()
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=30)
    got, _ = _messages([out], log_time_order=False)
    assert [(t, d) for t, d, _ in got] == [(m.topic, m.data) for m in msgs], err
    assert "10 replayed messages that came twice dropped" in err and "0 missing by sequence" in err, err


def test_a_replay_mark_reads_back_and_anything_else_is_none():
    assert wire.replay_number(wire.replay_mark(b"ab12", 7, 3)) == (b"ab12", 7, 3)
    assert wire.replay_number(wire.replay_mark(b"x", 2**64 - 1, 0)) == (b"x", 2**64 - 1, 0)
    numbers = wire.replay_mark(b"", 7, 3)                                # no replay id
    for junk in (None, b"", b"rig.replay/", numbers, numbers[:-3] + b"abc", b"other/" + numbers[6:] + b"id",
                 b"x" * 40):
        assert wire.replay_number(junk) is None, junk


def test_max_replay_recorded_is_the_log_byte_for_byte_in_order(log, tmp_path):
    files, r, err = _record_replay(tmp_path, [log], "--max")
    orig, ometa = _messages([log], log_time_order=True)
    got, gmeta = _messages(files, log_time_order=False)
    assert [(t, d) for t, d, _ in got] == [(t, d) for t, d, _ in orig]     # same bytes, same order
    assert gmeta == ometa                                                  # meta answered from the log
    assert "0 missing by sequence" in err and "finished: publishers finished" in err
    statuses = [pb.RigStatus.FromString(d) for t, d, _ in got if t.endswith("/status")]
    assert {s.node for s in statuses} == {"rig"} and statuses[-1].state == "finished"
    assert f"replay: {len(orig)} messages" in r.stdout


def test_split_recording_given_together_replays_as_one(log, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    split, _, _ = _record_replay(tmp_path / "a", [log], "--max", record_args=("--split-mb", "0.5"))
    assert len(split) >= 2
    again, _, _ = _record_replay(tmp_path / "b", split[::-1], "--max")   # named in any order
    orig, _ = _messages([log], log_time_order=True)
    got, _ = _messages(again, log_time_order=False)
    assert [(t, d) for t, d, _ in got] == [(t, d) for t, d, _ in orig]


TIMING_TARGET_MS = 5.0      # timing error of a paced replay, p99 about the median


class _FloorAlongside:
    """This machine's own timing floor over the same schedule, measured while the replay
    runs (``replay.timing.Floor``: a plain sleeping process handing each of the log's
    times to another through a pipe), per message as the replay's error is: a due time
    counts once for each of its messages. It repeats the schedule for ~6 s from before the
    recorder starts; what counts is what it measured while the replay's messages arrived."""

    def __init__(self, msgs, rate=1.0):
        from replay.timing import Floor

        t0 = msgs[0][2]
        due, self.weight = np.unique([(m[2] - t0) / 1e9 / rate for m in msgs], return_counts=True)
        span = due[-1] + 0.05
        self.passes = max(3, int(np.ceil(6.0 / span)))
        self.floor = Floor(np.concatenate([due + k * span for k in range(self.passes)]), lead_s=0.3)

    def p99_ms(self, got) -> float:
        """p99 of the floor while ``got`` (the recorded messages) arrived."""
        from replay.timing import jitter_ms

        _woke, late, at_ns = self.floor.result()
        w = np.tile(self.weight, self.passes)
        inside = (at_ns >= got[0][2]) & (at_ns <= got[-1][2])
        if inside.sum() >= 10:
            late, w = late[inside], w[inside]
        return float(np.percentile(jitter_ms(np.repeat(late, w)), 99))


def _zenoh_floor_p99(msgs, rate=1.0) -> float:
    """p99 timing error (ms, about the median) of plain zenoh putting messages of the
    log's sizes at the log's times (÷ ``rate``) to a subscriber in another process
    (``ZenohFloor``); a lost message counts as infinitely late."""
    from replay.timing import ZenohFloor, jitter_ms

    t0 = msgs[0][2]
    late = ZenohFloor([(m[2] - t0) / 1e9 / rate for m in msgs], [len(m[1]) for m in msgs]).result()
    return float(np.percentile(jitter_ms(late), 99, method="higher"))   # "higher": a lost (inf) stays inf, not nan


def _judge_timing(what: str, late_s: np.ndarray, msgs, floor: _FloorAlongside, got, rate=1.0) -> None:
    """The jitter check of a paced replay, last in its test: each message's lateness
    (``late_s``) about the median, p99 within the target, judged against this machine's
    floor (``jitter.judge``): the pipe floor measured alongside and, when the replay misses
    with that floor quiet, plain zenoh on the same schedule right after (on some days
    zenoh's put itself blocked 8-50 ms here with the pipe floor quiet: if plain zenoh
    cannot keep the target now, no replay on it can)."""
    from replay.timing import jitter_ms

    err = jitter_ms(late_s)
    p99 = float(np.percentile(err, 99))
    floor_ms, how = floor.p99_ms(got), "a process sleeping to the log's times, handing each on through a pipe"
    if p99 >= TIMING_TARGET_MS and floor_ms < TIMING_TARGET_MS:
        floor_ms, how = _zenoh_floor_p99(msgs, rate), "plain zenoh on the log's schedule and sizes, right after"
    jitter.judge(what, p99, TIMING_TARGET_MS, floor_ms, floor=how,
                 detail=f"p50 {np.percentile(err, 50):.2f} ms, max {err.max():.1f} ms")


def test_plain_zenohs_floor_puts_each_message_at_its_time_and_loses_none():
    """The floor the 1x test falls back on: every message arrives, none before its due
    time (the publisher waits for it), and the arrivals follow the schedule."""
    from replay.timing import ZenohFloor

    offsets = np.repeat(np.arange(20) * 0.02, 3)                 # 3 messages every 20 ms
    late = ZenohFloor(offsets, [100, 2400, 20_000] * 20).result()
    assert late.shape == (60,) and not np.isnan(late).any()
    assert (late >= 0).all() and np.median(late) < 0.05, late


def test_one_x_keeps_the_original_timing(log, tmp_path):
    """1×: every message reaches the recorder, in order, and the run lasts as long as the
    log within 0.02 s, on any machine; each message when the log says, within 5 ms at p99
    (about the median: a constant latency is not a timing error), is the jitter check:
    skipped only when this machine's own floor misses that too (``_judge_timing``)."""
    orig, _ = _messages([log], log_time_order=True)
    floor = _FloorAlongside(orig)
    files, r, _ = _record_replay(tmp_path, [log])
    got, _ = _messages(files, log_time_order=False)
    assert [d for _, d, _ in got] == [d for _, d, _ in orig]
    late_s = (np.array([g[2] for g in got], float) - np.array([o[2] for o in orig], float)) / 1e9
    # the run's length against the log's: how much later its last tenth of messages came
    # than its first tenth, each by its median (one message held up by the host, first or
    # last, does not decide it; a replay off its pace or paused on the way does)
    tenth = len(late_s) // 10
    longer_s = float(np.median(late_s[-tenth:]) - np.median(late_s[:tenth]))
    first_to_last = (got[-1][2] - got[0][2]) / 1e9
    assert abs(longer_s) < 0.02, (longer_s, first_to_last, (orig[-1][2] - orig[0][2]) / 1e9)
    _judge_timing("1x replay timing error", late_s, orig, floor, got)


def test_rate_scales_the_timing(log, tmp_path):
    """×4 over 1 s of the log: every message of the window, in order; the arrival times
    against the log's a line of slope 1/4 within 2 %, on any machine; each message's time
    on that schedule within 5 ms at p99 is the jitter check, as at 1×."""
    orig, _ = _messages([log], log_time_order=True)
    t0 = orig[0][2]
    window = [o for o in orig if 0.5e9 <= o[2] - t0 < 1.5e9]
    floor = _FloorAlongside(window, rate=4.0)
    files, r, _ = _record_replay(tmp_path, [log], "--rate", "4", "--start", "0.5", "--end", "1.5")
    got, _ = _messages(files, log_time_order=False)
    assert [d for _, d, _ in got] == [d for _, d, _ in window]
    # fitted over every message, so that one late instant (a host stall, once the first
    # message 30 ms late in a fresh clone) does not decide it, while a wrong rate would
    log_s = (np.array([w[2] for w in window], float) - window[0][2]) / 1e9
    got_s = (np.array([g[2] for g in got], float) - got[0][2]) / 1e9
    slope = float(np.polyfit(log_s, got_s, 1)[0])
    assert slope == pytest.approx(1 / 4, rel=0.02), (slope, got_s[-1], log_s[-1] / 4)
    _judge_timing("x4 replay timing error", got_s - log_s / 4, window, floor, got, rate=4.0)


def test_topics_filter_and_loop(log, tmp_path):
    """--loop replays the rig's 'finished' status every pass: the recorder must not stop
    on it; the replay ends on a 'quit' over the control key."""
    s, ep = listening_session()
    out = tmp_path / "loop.mcap"
    rec = _recorder(out, ep)
    try:
        wait_node(s, "rig/any/node/recorder")
        statuses = []
        sub = s.declare_subscriber("rig/virtual/status",
                                   lambda smp: statuses.append(pb.RigStatus.FromString(smp.payload.to_bytes())))
        rp = subprocess.Popen([sys.executable, "-m", "rig", "replay", str(log), "--loop", "--max",
                               "--topics", "rig/*/s$*/**", "--set", f"bus.endpoint={ep}"],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # a bad key expression is refused before anything is published
        r = _rig("replay", str(log), "--topics", "rig/*/s*", "--set", f"bus.endpoint={free_endpoint()}")
        assert r.returncode == 2 and "not a zenoh key expression" in r.stderr
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and sum(1 for x in statuses if x.node == "rig" and x.state == "finished") < 3:
            time.sleep(0.05)
        bus.put(s, "rig/virtual/control/replay", "quit")
        rout, rerr = rp.communicate(timeout=30)
        _, err = rec.communicate(timeout=30)
        sub.undeclare()
    finally:
        s.close()
        for p in (rp, rec):
            if p.poll() is None:
                p.kill()
    assert rp.returncode == 0, rerr
    assert rec.returncode == 0 and "finished: publishers" in err
    got, _ = _messages([out], log_time_order=False)
    orig, _ = _messages([log], log_time_order=True)
    one = [(t, d) for t, d, _ in orig if t.split("/")[2] in ("sensor", "speed", "status")]  # s$*
    assert {t.split("/")[2] for t, _, _ in got} == {"sensor", "speed", "status"}
    n = len(one)
    passes = len(got) // n
    assert passes >= 3 and [(t, d) for t, d, _ in got] == (one * (passes + 1))[:len(got)]
    replay_status = [x for x in statuses if x.node == "replay"]
    assert replay_status[0].state == "starting" and replay_status[-1].state == "finished"
    assert replay_status[-1].message == "quit" and "(quit)" in rout


def _paused(statuses) -> bool:
    return any(x.node == "replay" and x.state == "paused" for x in statuses)


def test_pause_step_resume_over_the_control_key(log, tmp_path):
    s, ep = listening_session()
    inbox = bus.Inbox(s, "rig/virtual/sensor/**")
    statuses = []
    sub = s.declare_subscriber("rig/virtual/status",
                               lambda smp: statuses.append(pb.RigStatus.FromString(smp.payload.to_bytes())))
    rp = subprocess.Popen([sys.executable, "-m", "rig", "replay", str(log), "--paused", "--keys",
                           "rig/virtual/sensor/**", "--set", f"bus.endpoint={ep}"],
                          cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_node(s, "rig/virtual/node/replay")
        assert until(lambda: _paused(statuses), 30.0)
        assert inbox.get(0.5) is None                                  # paused: nothing
        for _ in range(3):
            bus.put(s, "rig/virtual/control/replay", "step")
        got = [inbox.get(5.0) for _ in range(3)]
        assert all(g is not None for g in got) and inbox.get(0.5) is None
        assert [pb.SampleBlock.FromString(g[2]).channel for g in got] == ["disk1_v", "disk1_h", "disk2_v"]
        bus.put(s, "rig/virtual/control/replay", "rate=50")
        bus.put(s, "rig/virtual/control/replay", "resume")
        out, err = rp.communicate(timeout=60)
        n = 3
        while inbox.get(1.0) is not None:
            n += 1
    finally:
        inbox.close()
        sub.undeclare()
        s.close()
    assert rp.returncode == 0, err
    assert n == 8 * 50                                    # 2 s of 40 ms blocks, 8 channels
    mine = [x for x in statuses if x.node == "replay"]
    assert {x.state for x in mine} >= {"starting", "paused", "running", "finished"}
    assert max(x.speed_factor for x in mine) == 50.0
    assert mine[-1].sim_ns == pytest.approx(2.0e9, abs=0.05e9)       # position: seconds into the log
    assert "replay: rate 50" in err and "replay: step 1" in err


def test_keyboard_on_a_terminal(log, tmp_path):
    """Space, s and q from a terminal (a pty here); the terminal is restored afterwards."""
    import pty
    import termios

    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)
    s, ep = listening_session()
    inbox = bus.Inbox(s, "rig/virtual/sensor/**")
    statuses = []
    sub = s.declare_subscriber("rig/virtual/status",
                               lambda smp: statuses.append(pb.RigStatus.FromString(smp.payload.to_bytes())))

    def controlling_tty():
        os.setsid()
        import fcntl
        fcntl.ioctl(0, termios.TIOCSCTTY, 0)

    rp = subprocess.Popen([sys.executable, "-m", "rig", "replay", str(log), "--paused", "--keys",
                           "rig/virtual/sensor/**", "--set", f"bus.endpoint={ep}"],
                          cwd=ROOT, stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True, preexec_fn=controlling_tty)
    try:
        wait_node(s, "rig/virtual/node/replay")
        assert until(lambda: _paused(statuses), 30.0)        # its terminal in cbreak mode, read from now on
        os.write(master, b"ss")
        got = [inbox.get(5.0) for _ in range(2)]
        assert all(g is not None for g in got) and inbox.get(0.5) is None
        os.write(master, b" ")                      # resume at 1×: blocks come
        assert inbox.get(5.0) is not None
        os.write(master, b"q")
        out, err = rp.communicate(timeout=30)
    finally:
        inbox.close()
        sub.undeclare()
        s.close()
    assert rp.returncode == 0, err
    assert "(quit)" in out and "keys: space pause/resume" in err
    assert termios.tcgetattr(slave) == before
    os.close(master)
    os.close(slave)


def test_with_nobody_listening_a_replay_waits_then_counts_what_reached_nobody(log):
    r = _rig("replay", str(log), "--max", "--wait-subscribers", "0.5", "--listen",
             "--set", f"bus.endpoint={free_endpoint()}")
    assert r.returncode == 0, r.stderr
    assert "replay: no subscriber for 0.5 s; going on" in r.stderr
    n = int(re.search(r"replay: (\d+) messages", r.stdout)[1])
    assert n > 0 and f"{n} reached nobody" in r.stdout


def test_a_replay_waits_for_its_subscribers_to_come_back(log):
    """1x: its only subscriber leaves 0.5 s in and another comes 1 s later. The replay
    waits meanwhile instead of publishing into nowhere: the newcomer gets the rest of the
    log, in order, none missing; the replay says how long it waited."""
    s, ep = listening_session()
    first = bus.Inbox(s, "rig/virtual/**")
    rp = subprocess.Popen([sys.executable, "-m", "rig", "replay", str(log), "--wait-subscribers", "10",
                           "--set", f"bus.endpoint={ep}"], cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    try:
        assert first.get(30.0) is not None                           # it publishes
        time.sleep(0.5)
        first.close()
        time.sleep(1.0)
        second = bus.Inbox(s, "rig/virtual/**")
        out, err = rp.communicate(timeout=60)
        got = []
        while (item := second.get(1.0)) is not None:
            got.append(item)
        second.close()
    finally:
        s.close()
        if rp.poll() is None:
            rp.kill()
    assert rp.returncode == 0, err
    ours = [d for k, _, d, *_ in got if not (k.endswith("/status") and pb.RigStatus.FromString(d).node == "replay")]
    orig, _ = _messages([log], log_time_order=True)
    assert len(ours) > len(orig) // 2 and ours == [d for _, d, _ in orig[-len(ours):]]   # the rest, whole
    assert "replay: no subscriber at t = " in err and "replay: going on after" in err, err
    assert 0.8 < float(re.search(r"waited ([\d.]+) s \(1x\)", out)[1]) < 3.0, out


def test_truncated_log_replays_what_it_holds(log, tmp_path):
    raw = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[:len(raw) * 3 // 5])
    files, r, err = _record_replay(tmp_path, [cut], "--max")
    got, _ = _messages(files, log_time_order=False)
    orig, _ = _messages([log], log_time_order=True)
    assert 0 < len(got) < len(orig)
    assert f"recovered {len(got)} messages" in r.stderr and "lost the tail" in r.stderr
    assert "truncated at byte" in r.stderr                     # said before the replay starts too
    ours = {d for _, d, _ in got}
    assert ours <= {d for _, d, _ in orig}


@pytest.mark.parametrize("argv, needle", [
    (["replay", "missing.mcap"], "cannot read 'missing.mcap'"),
    (["replay", "README.md"], "is not an MCAP file"),
    (["replay", "X", "--rate", "0.01"], "--rate must be in 0.1..100"),
    (["replay", "X", "--rate", "500"], "--rate must be in 0.1..100"),
    (["replay", "X", "--start", "3", "--end", "1"], "--start (3 s) must come before --end (1 s)"),
    (["replay", "X", "--start", "-1"], "--start must be >= 0"),
    (["replay", "X", "--start", "99"], "past the end of the log"),
    (["replay", "X", "--keys", "foo/**"], "--keys must be a key expression under rig/"),
    (["replay", "X", "X"], "the same file is given twice"),
])
def test_bad_input_is_one_line_exit_2(argv, needle, log, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    argv = [str(log) if a == "X" else a for a in argv]
    assert main([*argv, "--set", f"bus.endpoint={free_endpoint()}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and err.count("\n") == 1 and needle in err, err


def test_corrupt_log_is_refused(log, tmp_path, capsys):
    """Garbage where a record should be: refused before anything is published. A chunk
    whose CRC fails shows only when it is read: the rest is replayed, then exit 2."""
    raw = log.read_bytes()
    with open(log, "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[0]
    bad = tmp_path / "bad.mcap"
    at = ci.chunk_start_offset
    bad.write_bytes(raw[:at] + b"\x42" * 64 + raw[at:])
    assert main(["replay", str(bad), "--set", f"bus.endpoint={free_endpoint()}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and err.count("\n") == 1 and f"is corrupt at byte {at}" in err
    flipped = bytearray(raw)
    flipped[ci.chunk_start_offset + ci.chunk_length - 100] ^= 0xFF
    bad.write_bytes(bytes(flipped))
    r = _rig("replay", str(bad), "--max", "--wait-subscribers", "0", "--set", f"bus.endpoint={free_endpoint()}")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("rig: error: ") and "is corrupt at byte" in last and "chunk" in last


def test_jitter_counts_a_lost_message_as_infinitely_late_and_the_median_is_the_others():
    from replay.timing import jitter_ms

    late_s = np.r_[np.full(97, 0.010), 0.012, np.nan, np.nan]       # a 10 ms latency, one 2 ms late, two lost
    j = jitter_ms(late_s)
    assert np.allclose(j[:97], 0.0) and j[97] == pytest.approx(2.0)
    assert np.isinf(j[98:]).all()
    assert np.isinf(np.percentile(j, 99, method="higher"))           # 2 % lost: the p99 is not met
    assert np.isinf(jitter_ms(np.array([np.nan, np.nan]))).all()
