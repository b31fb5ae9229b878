"""Zenoh plumbing on loopback: listen-or-connect, encodings that name the schema, queries,
liveliness. Each test uses its own port so a running rig on 7447 does not interfere."""

import ast
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from loopback import free_endpoint, listening_session, until

from rig import bus
from rig import wire_pb2 as pb
from rig.bus import wire

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def two_sessions():
    a, ep = listening_session()           # listens (or fails: never joins a stranger's bus)
    b = bus.open_session(endpoint=ep)      # taken: connects
    yield a, b
    b.close()
    a.close()


def test_a_session_told_to_listen_fails_on_a_taken_port_naming_it_and_one_told_nothing_joins():
    a, ep = listening_session()
    try:
        with pytest.raises(bus.BusError) as e:
            bus.open_session(endpoint=ep, listen=True)
        assert str(e.value).startswith(f"zenoh: cannot listen on {ep}: the port is taken") and "\n" not in str(e.value)
        b = bus.open_session(endpoint=ep)                     # the default joins whoever listens there
        assert until(lambda: b.zid() in list(a.info.peers_zid()))
        b.close()
    finally:
        a.close()
    with socket.socket() as other:                            # not zenoh at all: refused the same way
        other.bind(("127.0.0.1", 0))
        other.listen()
        ep = f"tcp/127.0.0.1:{other.getsockname()[1]}"
        with pytest.raises(bus.BusError, match=f"cannot listen on {ep}: the port is taken"):
            bus.open_session(endpoint=ep, listen=True)


@pytest.mark.parametrize("argv", [["record", "--out", "{tmp}/r.mcap"], ["diagnose", "--live"],
                                  ["replay", "{log}"], ["run", "--rpm", "3000", "--duration", "1"],
                                  ["view", "--save", "{tmp}/v.rrd", "--duration", "1"]])
def test_listen_on_a_taken_port_is_one_line_naming_the_endpoint_and_exit_2(argv, tmp_path):
    from replay.writer import LogWriter

    log = tmp_path / "one.mcap"
    with LogWriter(log) as w:
        w.write_outgoing(wire.Outgoing("rig/t/speed", "rig.v1.Speed", pb.Speed(rpm=1.0).SerializeToString(), 1, 0))
    a, ep = listening_session()
    try:
        argv = [x.format(tmp=tmp_path, log=log) for x in argv]
        r = subprocess.run([sys.executable, "-m", "rig", *argv, "--listen", "--set", f"bus.endpoint={ep}"],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
    finally:
        a.close()
    assert r.returncode == 2, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last == (f"rig: error: zenoh: cannot listen on {ep}: the port is taken (another node or program "
                    f"listens there); bus.listen (--listen) says not to join it"), r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "r.mcap").exists()


def test_second_node_joins_the_first_and_a_plain_subscriber_decodes(two_sessions):
    a, b = two_sessions
    got = []
    # a plain zenoh subscriber: the message type comes from the sample's encoding
    sub = a.declare_subscriber("rig/**", lambda s: got.append(
        (str(s.key_expr), str(s.encoding), s.payload.to_bytes())))
    key = wire.topic("t", "speed")
    pub = bus.data_publisher(b, key, "rig.v1.Speed")
    assert bus.wait_for_subscribers(pub, 5.0)
    for i in range(50):
        pub.put(pb.Speed(t_ns=i, rpm=1000.0 + i, sequence=i).SerializeToString())
    assert until(lambda: len(got) == 50)
    assert pub.congestion_control == zenoh.CongestionControl.BLOCK
    k, enc, data = got[-1]
    assert (k, enc) == (key, "application/protobuf;rig.v1.Speed")
    m = wire.BY_SCHEMA[enc.split(";", 1)[1]].FromString(data)
    assert (m.rpm, m.sequence) == (1049.0, 49)
    assert [pb.Speed.FromString(d).sequence for *_, d in got] == list(range(50))   # in order
    sub.undeclare()


def test_inbox_items_carry_the_attachment_a_replay_puts_beside_the_payload(two_sessions):
    a, b = two_sessions
    inbox = bus.Inbox(a, "rig/t/**")
    pub = bus.data_publisher(b, "rig/t/sensor/x", "rig.v1.SampleBlock")
    assert bus.wait_for_subscribers(pub, 5.0)
    payload = pb.SampleBlock(channel="x").SerializeToString()
    pub.put(payload, attachment=wire.replay_mark(b"r", 3, 2))
    pub.put(payload)
    first, second = inbox.get(5.0), inbox.get(5.0)
    assert first[2] == second[2] == payload                  # the payload is the log's bytes either way
    assert wire.replay_number(first[4]) == (b"r", 3, 2) and second[4] is None
    inbox.close()


def test_inbox_applies_back_pressure_instead_of_dropping(two_sessions):
    a, b = two_sessions
    inbox = bus.Inbox(a, "rig/t/**", maxsize=8)
    pub = bus.data_publisher(b, "rig/t/sensor/x", "rig.v1.SampleBlock")
    assert bus.wait_for_subscribers(pub, 5.0)
    blk = pb.SampleBlock(channel="x")
    blk.counts.extend(range(1024))

    def burst():
        for i in range(300):
            blk.sequence = i
            pub.put(blk.SerializeToString())

    th = threading.Thread(target=burst)
    th.start()
    assert until(lambda: inbox.qsize() >= 8)              # the consumer is slow: the queue fills up
    assert inbox.qsize() == 8                              # and no further: the publisher waits
    seqs = []
    while len(seqs) < 300:
        item = inbox.get(5.0)
        assert item is not None, f"lost after {len(seqs)}"
        key, schema, data, recv_ns, attachment = item
        assert schema == "rig.v1.SampleBlock" and recv_ns > 0 and attachment is None
        seqs.append(pb.SampleBlock.FromString(data).sequence)
    th.join()
    assert seqs == list(range(300))
    inbox.close()


def test_inbox_batches_come_in_order_and_hold_the_publisher_back(two_sessions):
    a, b = two_sessions
    inbox = bus.Inbox(a, "rig/t/**", maxsize=16)
    pub = bus.data_publisher(b, "rig/t/sensor/x", "rig.v1.SampleBlock")
    assert bus.wait_for_subscribers(pub, 5.0)
    assert inbox.get_batch(0.05) == []                      # nothing yet: [] after the timeout
    th = threading.Thread(target=lambda: [pub.put(pb.SampleBlock(channel="x", sequence=i).SerializeToString())
                                          for i in range(500)])
    th.start()
    assert until(lambda: inbox.qsize() >= 16)
    assert inbox.qsize() == 16                              # full: the publisher waits
    seqs = []
    while len(seqs) < 500:
        batch = inbox.get_batch(5.0, max_items=7)
        assert batch and len(batch) <= 7, f"lost after {len(seqs)}"
        seqs += [pb.SampleBlock.FromString(d).sequence for _k, _s, d, _t, _a in batch]
    th.join()
    assert seqs == list(range(500))
    inbox.close()


def test_sessions_keep_large_samples_off_zenohs_shared_memory():
    """Zenoh's shared-memory transport (on by default) carries samples over 3 kB between
    processes as references into a 16 MB pool; with a consumer slower than the publisher
    for ~5 s it let the publisher run on and the samples were lost although it BLOCKs
    (the probe channels' 4.2 kB blocks in rig replay --max → rig record;
    bench/bench_zenoh_shm.py shows it with plain zenoh). Our sessions turn it off."""
    import json

    assert json.loads(bus.session._base_config().get_json("transport/shared_memory/enabled")) is False


def test_a_dropping_inbox_never_holds_the_publisher_back_and_counts_what_it_drops(two_sessions):
    """The viewer's inbox: a consumer that must not slow the rig down."""
    a, b = two_sessions
    inbox = bus.Inbox(a, "rig/t/**", maxsize=8, drop_when_full=True)
    pub = bus.data_publisher(b, "rig/t/sensor/x", "rig.v1.SampleBlock")
    assert bus.wait_for_subscribers(pub, 5.0)
    t0 = time.monotonic()
    for i in range(300):                  # nobody reads: the queue is full after 8
        pub.put(pb.SampleBlock(channel="x", sequence=i).SerializeToString())
    assert time.monotonic() - t0 < 5.0
    assert until(lambda: inbox.dropped == 300 - 8)
    got = [pb.SampleBlock.FromString(inbox.get(1.0)[2]).sequence for _ in range(8)]
    assert got == list(range(8)) and inbox.get(0.1) is None
    inbox.close()


def test_meta_queryable_and_liveliness(two_sessions):
    a, b = two_sessions
    q = bus.serve(b, "rig/t/meta", lambda: b'{"rig_id": "t"}')
    assert until(lambda: bus.query(a, "rig/t/meta", timeout_s=0.5) is not None)
    assert bus.query(a, "rig/t/meta") == b'{"rig_id": "t"}'
    changes = []
    w = bus.watch_liveliness(a, "rig/*/node/*", lambda k, alive: changes.append((k, alive)))
    tok = bus.token(b, "rig/t/node/rig")
    assert until(lambda: ("rig/t/node/rig", True) in changes)
    tok.undeclare()
    assert until(lambda: ("rig/t/node/rig", False) in changes)
    w.undeclare()
    q.undeclare()


def test_bad_zenoh_config_file_is_one_line(tmp_path):
    p = tmp_path / "z.json5"
    p.write_text("{ mode: 'peer', listen: { endpoints: 42 } ")
    with pytest.raises(bus.BusError) as e:
        bus.open_session(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(bus.BusError, match="No such file"):
        bus.load_zenoh_config(tmp_path / "missing.json5")


def test_documented_two_host_router_setup_works_on_loopback(tmp_path):
    """examples/zenoh: a router and clients that only talk through it (ports made local)."""
    ep = free_endpoint()
    port = ep.rsplit(":", 1)[1]
    ex = Path(__file__).resolve().parents[1] / "examples" / "zenoh"
    router_cfg = tmp_path / "router.json5"
    router_cfg.write_text((ex / "router.json5").read_text().replace("0.0.0.0:7447", f"127.0.0.1:{port}"))
    client_cfg = tmp_path / "client.json5"
    client_cfg.write_text((ex / "client.json5").read_text().replace("hostA:7447", f"127.0.0.1:{port}"))
    router = bus.open_session(router_cfg)
    a, b = bus.open_session(client_cfg), bus.open_session(client_cfg)
    got = []
    sub = a.declare_subscriber("rig/**", lambda s: got.append(s.payload.to_bytes()))
    pub = bus.data_publisher(b, "rig/t/speed", "rig.v1.Speed")
    assert bus.wait_for_subscribers(pub, 5.0)
    pub.put(b"\x10\x01")
    assert until(lambda: got == [b"\x10\x01"])
    sub.undeclare()
    for s in (b, a, router):
        s.close()


def test_uplink_tells_a_cut_off_node_from_one_that_never_had_a_router():
    u = bus.Uplink()
    assert [u.update(0, t) for t in (0.0, 1.0)] == [None, None] and not u.cut_off   # a plain peer
    assert u.update(1, 2.0) is None and not u.cut_off
    assert u.update(0, 3.0) == "lost" and u.cut_off
    assert u.update(0, 4.0) is None and u.cut_off
    assert u.update(1, 4.5) == "back" and not u.cut_off
    assert u.outages == [1.5] and u.back_at == 4.5
    assert not u.settled(4.5 + bus.REJOIN_S - 0.1) and u.settled(4.5 + bus.REJOIN_S)  # others rejoin meanwhile
    assert bus.Uplink().settled(0.0)                               # never cut off: settled from the start


def test_a_vanished_node_has_rejoin_s_to_come_back_counted_from_our_own_reconnection():
    r = bus.REJOIN_S
    u = bus.Uplink()
    assert not u.left([], 0.0) and not u.left([True], 0.0)         # none seen yet; alive
    assert not u.left([False], 1.0) and not u.left([False], 1.0 + r - 0.1)
    assert not u.left([True], 1.0 + r - 0.05)                      # it rejoined (its link came back)
    assert not u.left([False], 2.0 + r) and u.left([False], 2.0 + 2 * r)
    u = bus.Uplink()
    u.update(1, 0.0)
    u.update(0, 1.0)                                               # our router went: every token with it
    assert not u.left([False], 1.0) and not u.left([False], 1.0 + 3 * r)   # cut off: never "left"
    u.update(1, 30.0)
    assert not u.left([False], 30.0 + r - 0.1) and u.left([False], 30.0 + r)


def test_reconnect_retry_is_ours_unless_the_file_sets_one(tmp_path):
    import json

    plain = tmp_path / "client.json5"
    plain.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"] } }')
    assert json.loads(bus.load_zenoh_config(plain).get_json("connect/retry")) == bus.RECONNECT_RETRY
    own = tmp_path / "own.json5"
    own.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"], retry: { period_max_ms: 9000 } } }')
    assert json.loads(bus.load_zenoh_config(own).get_json("connect/retry"))["period_max_ms"] == 9000
    assert json.loads(bus.session._base_config().get_json("connect/retry")) == bus.RECONNECT_RETRY


def test_a_router_that_is_not_there_is_one_line_and_exit_2(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    cfg = tmp_path / "client.json5"
    cfg.write_text(f'{{ mode: "client", connect: {{ endpoints: ["{free_endpoint()}"] }} }}')
    r = subprocess.run([sys.executable, "-m", "rig", "record", "--out", str(tmp_path / "r.mcap"),
                        "--zenoh-config", str(cfg)], cwd=Path(__file__).resolve().parents[1],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith(f"rig: error: zenoh config '{cfg}': Unable to connect"), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and " at /" not in r.stderr and "Traceback" not in r.stderr


def test_sessions_and_the_example_configs_announce_our_lease_and_keep_shared_memory_off():
    """A frozen node is told after the lease its peer announces: ours everywhere. And a
    config file leaves zenoh's shared memory on unless it says otherwise: ours say so."""
    import json
    from pathlib import Path

    assert bus.lease_s() == bus.LEASE_MS / 1e3
    examples = sorted((Path(__file__).resolve().parents[1] / "examples" / "zenoh").glob("*.json5"))
    assert len(examples) >= 8
    for f in examples:
        c = zenoh.Config.from_file(str(f))
        assert json.loads(c.get_json("transport/link/tx/lease")) == bus.LEASE_MS, f
        assert json.loads(c.get_json("transport/shared_memory/enabled")) is False, f


class _StuckPublisher:
    """A publisher whose put blocks until ``free`` is set (a stalled link's full queue)."""

    def __init__(self):
        self.free, self.got = threading.Event(), []

    def put(self, data):
        self.free.wait()
        self.got.append(data)


def test_sender_waits_for_a_put_only_briefly_queues_behind_a_stuck_one_then_refuses():
    pub = _StuckPublisher()
    pub.free.set()
    s = bus.Sender(wait_s=0.1, hold_s=0.3)
    assert s.send([(pub, b"a"), (pub, b"b")]) and pub.got == [b"a", b"b"]   # waited: already out
    pub.free.clear()
    t = time.monotonic()
    assert s.send([(pub, b"c")]) and 0.09 < time.monotonic() - t < 0.25     # stuck: waited wait_s only
    t = time.monotonic()
    assert s.send([(pub, b"d")]) and time.monotonic() - t < 0.05            # queued behind it, no wait
    time.sleep(0.25)
    assert s.stuck_s() > 0.3
    assert not s.send([(pub, b"e")])                                        # stuck past hold_s: refused
    pub.free.set()
    assert s.flush(2.0) and pub.got == [b"a", b"b", b"c", b"d"] and s.stuck_s() == 0.0
    assert s.send([(pub, b"f")]) and pub.got[-1] == b"f"                    # taken again
    pub.free.clear()
    s.send([(pub, b"g")])
    t = time.monotonic()
    s.close(timeout_s=0.2)                                                  # a stuck put does not hold close
    assert time.monotonic() - t < 0.5
    pub.free.set()


def test_quick_gil_handoff_shortens_the_switch_interval_never_lengthens_it_and_restores_it():
    import sys

    before = sys.getswitchinterval()
    try:
        sys.setswitchinterval(0.005)
        restore = bus.quick_gil_handoff()
        assert sys.getswitchinterval() == pytest.approx(bus.GIL_SWITCH_S)
        restore()
        assert sys.getswitchinterval() == pytest.approx(0.005)
        sys.setswitchinterval(0.0001)                     # already shorter: left as it is
        restore = bus.quick_gil_handoff()
        assert sys.getswitchinterval() == pytest.approx(0.0001, rel=0.05)   # held in microseconds
        restore()
    finally:
        sys.setswitchinterval(before)


def test_the_bus_package_names_every_public_name_of_its_modules_and_loads_zenoh_only_when_used():
    """``bus.open_session`` and the like resolve to their modules' objects; ``rig.bus.wire``
    (all an offline command needs) does not import zenoh."""
    import rig.bus as pkg
    from rig.bus import liveliness, sender, session, stop

    for mod_name, names in pkg._NAMES.items():
        mod = {"session": session, "liveliness": liveliness, "sender": sender, "stop": stop}[mod_name]
        tree = ast.parse(Path(mod.__file__).read_text())
        public = {t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets
                  if isinstance(t, ast.Name)} | {n.name for n in tree.body
                                                 if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
        public = {n for n in public if not n.startswith("_")}
        assert public <= set(names), (mod_name, public - set(names))
        assert all(getattr(pkg, n) is getattr(mod, n) for n in names)
    code = "import sys, rig.bus.wire; print('zenoh' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert out.stdout.strip() == "False"
