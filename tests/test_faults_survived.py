"""Faults the nodes survive: the rig killed mid-run, the disk filling up under the recorder,
the zenoh router restarted or frozen under rig and recorder."""

import errno
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from loopback import free_port, listening_session, until, wait_node
from replay import recorder as rec
from replay import recording
from rig import bus
from rig import wire_pb2 as pb

ROOT = Path(__file__).resolve().parents[1]


def _rig_killed_once(ep: str, cond, timeout_s: float = 60.0) -> None:
    """A rig run on ``ep``, killed without a chance to say goodbye once ``cond()`` holds."""
    rig = subprocess.Popen([sys.executable, "-m", "rig", "run", "--rpm", "3000", "--duration", "60",
                            "--set", "sim.settle=0.2", "--set", f"bus.endpoint={ep}"], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    until(cond, timeout_s, every_s=0.1)
    rig.send_signal(signal.SIGKILL)
    rig.wait()


def test_recorder_notices_a_killed_rig_and_finishes_its_file(tmp_path):
    s, ep = listening_session()
    out = tmp_path / "r.mcap"
    try:
        recorder = subprocess.Popen([sys.executable, "-m", "rig", "record", "--out", str(out),
                                     "--set", f"bus.endpoint={ep}"], cwd=ROOT, stderr=subprocess.PIPE, text=True)
        wait_node(s, "rig/any/node/recorder")
        _rig_killed_once(ep, lambda: out.exists() and out.stat().st_size >= 200_000)   # it publishes
        _, err = recorder.communicate(timeout=30)
    finally:
        s.close()
    assert recorder.returncode == 0, err
    assert "finished: publishers left the network" in err
    with open(out, "rb") as f:                              # a valid, indexed file
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count > 50


class _FullDisk:
    """A writer whose disk fills after ``room`` messages."""

    def __init__(self, room):
        self.room, self.files, self.closed = room, [Path("x.mcap")], False

    def write(self, *a, **k):
        if self.room == 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.room -= 1

    def add_metadata(self, *a):
        pass

    def close(self):
        self.closed = True


def test_a_full_disk_stops_the_recorder_cleanly_and_says_why(monkeypatch):
    fake = _FullDisk(room=5)
    monkeypatch.setattr(recording, "LogWriter", lambda *a, **k: fake)   # the recording opens the file
    a, ep = listening_session()
    b = bus.open_session(endpoint=ep)
    try:
        pub = bus.data_publisher(b, "rig/virtual/speed", "rig.v1.Speed")
        stop = bus.StopFlag()
        import threading

        out = {}
        th = threading.Thread(target=lambda: out.update(s=rec.record(a, Path("x.mcap"), stop=stop,
                                                                      log=lambda m: None)))
        th.start()
        assert bus.wait_for_subscribers(pub, 5.0)
        for i in range(20):
            pub.put(pb.Speed(t_ns=i, rpm=1000.0, sequence=i).SerializeToString())
        th.join(10.0)
        assert not th.is_alive(), "recorder did not stop on a full disk"
    finally:
        b.close()
        a.close()
    s = out["s"]
    assert fake.closed and s.messages == 5
    assert "disk full" in s.reason and "No space left" in s.reason


def test_recorder_killed_and_restarted_continues_into_a_new_file(tmp_path):
    """SIGKILL mid-run: the old file keeps every flushed chunk (read back to the damage);
    restarted on the same --out, the recorder writes beside it, never over it."""
    import warnings

    from replay.reader import load_log

    s, ep = listening_session()
    out = tmp_path / "r.mcap"

    def start():
        return subprocess.Popen([sys.executable, "-m", "rig", "record", "--out", str(out),
                                 "--set", f"bus.endpoint={ep}"], cwd=ROOT, stderr=subprocess.PIPE, text=True)

    def publish(session, pub, seqs):
        for q in seqs:
            m = pb.SampleBlock(channel="disk1_v", t0_ns=10**18 + 40_000_000 * q, sample_rate_hz=25600.0,
                               sequence=q)
            m.counts.extend(range(1024))
            m.calibration.sensitivity_v_per_unit = 1.0
            m.calibration.volts_per_count = 1.0
            pub.put(m.SerializeToString())
            time.sleep(0.01)

    pub = bus.data_publisher(s, "rig/virtual/sensor/disk1_v", "rig.v1.SampleBlock")
    try:
        first = start()
        assert bus.wait_for_subscribers(pub, 20.0)
        publish(s, pub, range(0, 150))
        time.sleep(2.5)                                    # past the recorder's 1 s flush
        first.send_signal(signal.SIGKILL)
        first.wait()
        second = start()
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and not (tmp_path / "r_001.mcap").exists():
            time.sleep(0.1)
        time.sleep(1.0)
        publish(s, pub, range(150, 200))
        time.sleep(0.5)
        second.send_signal(signal.SIGTERM)
        _, err = second.communicate(timeout=30)
    finally:
        s.close()
    assert "r.mcap exists" in err and "r_001.mcap" in err
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        old = load_log(out)                                # unfinished: read to the damage
    assert old.channels["disk1_v"].values.size == 150 * 1024  # every block of the killed run
    new = load_log(tmp_path / "r_001.mcap")
    assert new.channels["disk1_v"].values.size == 50 * 1024


def test_live_diagnostics_end_when_the_rig_vanishes(tmp_path):
    s, ep = listening_session()
    diag = subprocess.Popen([sys.executable, "-m", "rig", "diagnose", "--live", "--set", f"bus.endpoint={ep}"],
                            cwd=ROOT, stderr=subprocess.PIPE, text=True)
    # a monitor yields the CPU to the rig: niced by the default 10 once it has parsed its
    # arguments (a fresh clone's first start compiles and imports for seconds before that)
    want, deadline = min(os.getpriority(os.PRIO_PROCESS, 0) + 10, 19), time.monotonic() + 30.0
    while os.getpriority(os.PRIO_PROCESS, diag.pid) != want and time.monotonic() < deadline and diag.poll() is None:
        time.sleep(0.1)
    assert os.getpriority(os.PRIO_PROCESS, diag.pid) == want
    try:
        wait_node(s, "rig/virtual/node/diag")             # its subscriptions declared
        t_end = time.monotonic() + 8.0
        _rig_killed_once(ep, lambda: time.monotonic() >= t_end)
        _, err = diag.communicate(timeout=30)
    finally:
        s.close()
    assert diag.returncode == 0, err
    assert "publishers left the network" in err and "reports" in err


# --------------------------------------------------------------- router restart / link drop

EXAMPLES = ROOT / "examples" / "zenoh"
GAP_LINE = re.compile(r"record: gap on (\S+): (\d+) message\(s\) missing before sequence \d+(?: \((\d+) samples\))?")


class _Lines:
    """A process's text stream, read line by line on a thread (so it never fills up)."""

    def __init__(self, stream):
        self.lines: list[str] = []
        self.times: list[float] = []               # when each line came (monotonic s)

        def read():
            for ln in iter(stream.readline, ""):
                self.times.append(time.monotonic())
                self.lines.append(ln)

        self._th = threading.Thread(target=read, daemon=True)
        self._th.start()

    def wait_for(self, text: str, timeout_s: float) -> bool:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end and not self.has(text):
            time.sleep(0.05)
        return self.has(text)

    def has(self, text: str) -> bool:
        return any(text in ln for ln in self.lines)

    def text(self) -> str:
        self._th.join(10.0)
        return "".join(self.lines)

    def timed(self, t0: float) -> str:
        """The lines, each after when it came (s since ``t0``): a failure's timeline."""
        self._th.join(10.0)
        return "".join(f"{t - t0:7.2f} {ln}" for t, ln in zip(self.times, self.lines))


def _router(cfg: Path, port: int) -> subprocess.Popen:
    """docs/telemetry.md's router one-liner in its own process; returns once it listens."""
    code = f"import zenoh, time; s = zenoh.open(zenoh.Config.from_file({str(cfg)!r})); time.sleep(1e9)"
    p = subprocess.Popen([sys.executable, "-c", code])
    t_end = time.monotonic() + 20
    while time.monotonic() < t_end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return p
        time.sleep(0.05)
    p.kill()
    raise AssertionError("the router did not come up")


def _log_truth(path: Path):
    """From the file alone: per topic the sequences present, and per sensor topic the
    samples missing (from the blocks' first-sample times, sample rate and sizes)."""
    seqs: dict[str, list[int]] = {}
    blocks: dict[str, list[tuple[int, int, int, float]]] = {}
    notes = set()
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None               # a finished, indexed file
        for _s, ch, m in reader.iter_messages(log_time_order=False):
            seqs.setdefault(ch.topic, []).append(m.sequence)
            if "/sensor/" in ch.topic:
                b = pb.SampleBlock.FromString(m.data)
                blocks.setdefault(ch.topic, []).append((b.sequence, b.t0_ns, len(b.counts), b.sample_rate_hz))
            elif ch.topic.endswith("/status"):
                notes.add(pb.RigStatus.FromString(m.data).message)
    missing = {}
    for k, v in seqs.items():
        assert len(v) == len(set(v)), f"duplicates on {k}"
        if max(v) - min(v) + 1 - len(v):
            missing[k] = max(v) - min(v) + 1 - len(v)
    samples = {}
    for k, v in blocks.items():
        v.sort()
        n = sum(round((b[1] - a[1]) * a[3] / 1e9) - a[2] for a, b in zip(v, v[1:]))
        if n:
            samples[k] = n
    per_block = {n for bl in blocks.values() for _, _, n, _ in bl}
    return seqs, missing, samples, per_block, notes, sum(len(v) for v in seqs.values())


class _Proxy:
    """A TCP forwarder on loopback that can drop every link it carries and refuse new ones
    for a while: a link drop between one node and the router (the others keep theirs)."""

    def __init__(self, target_port: int):
        self.port, self.target = free_port(), target_port
        self._socks: list[socket.socket] = []
        self.links, self.bytes_up = 0, 0          # links carried; bytes from the node to the router
        self._lock = threading.Lock()
        self.restore()

    def restore(self) -> None:
        self._srv = socket.create_server(("127.0.0.1", self.port))
        threading.Thread(target=self._accept, args=(self._srv,), daemon=True).start()

    def cut(self) -> None:
        with self._lock:
            socks, self._socks = [*self._socks, self._srv], []
        for s in socks:
            _shut(s)
            s.close()

    def _accept(self, srv: socket.socket) -> None:
        while True:
            try:
                a, _ = srv.accept()
                b = socket.create_connection(("127.0.0.1", self.target))
            except OSError:
                return
            with self._lock:
                self._socks += [a, b]
                self.links += 1
            for x, y, up in ((a, b, True), (b, a, False)):
                threading.Thread(target=self._pipe, args=(x, y, up), daemon=True).start()

    def _pipe(self, x: socket.socket, y: socket.socket, up: bool) -> None:
        try:
            while data := x.recv(65536):
                y.sendall(data)
                if up:
                    self.bytes_up += len(data)
        except OSError:
            pass
        _shut(x)
        _shut(y)


def _shut(s: socket.socket) -> None:
    try:
        s.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass


STALL_S = 4.5          # a frozen router: past the 3 s lease (rig.bus.LEASE_MS, examples/zenoh)


def _client_cfg(path: Path, port: int) -> Path:
    """examples/zenoh/client.json5 connecting to ``port`` on loopback, written at ``path``."""
    path.write_text((EXAMPLES / "client.json5").read_text().replace("tcp/hostA:7447", f"tcp/127.0.0.1:{port}"))
    return path


def _local_router(tmp_path: Path) -> tuple[int, Path, Path]:
    """examples/zenoh's router and client configs on a free loopback port: (port, router, client)."""
    port = free_port()
    router_cfg = tmp_path / "router.json5"
    router_cfg.write_text((EXAMPLES / "router.json5").read_text().replace("tcp/0.0.0.0:7447", f"tcp/127.0.0.1:{port}"))
    return port, router_cfg, _client_cfg(tmp_path / "client.json5", port)


def _router_outage(procs: list[subprocess.Popen], outage: str, router_cfg: Path, port: int) -> None:
    """``procs[0]``, the router: frozen for ``STALL_S`` and resumed (``stall``), or SIGKILLed
    and restarted on its port 1.5 s later (``restart``: appended to ``procs``)."""
    if outage == "stall":
        procs[0].send_signal(signal.SIGSTOP)
        time.sleep(STALL_S)
        procs[0].send_signal(signal.SIGCONT)
    else:
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait()
        time.sleep(1.5)
        procs.append(_router(router_cfg, port))


def _through_an_outage(tmp_path, *, outage: str):
    """Rig, recorder and live diagnostics as clients of a router (examples/zenoh, ports
    made local). Once the rig publishes: ``restart``, the router SIGKILLed for 1.5 s and
    restarted on its port (every node's link closes); ``link``, only the rig's link, which
    goes through a ``_Proxy``, cut for 1.5 s; ``stall``, the router frozen (SIGSTOP) for
    ``STALL_S`` and resumed: the links stay open, carry nothing, and end with their lease.
    No node is restarted; the rig is stopped (SIGTERM) 3 s after the recorder saw data
    again. Returns the logs and file."""
    port, router_cfg, client_cfg = _local_router(tmp_path)
    out = tmp_path / "r.mcap"
    procs = [_router(router_cfg, port)]
    proxy = _Proxy(port) if outage == "link" else None
    rig_cfg = _client_cfg(tmp_path / "rig_client.json5", proxy.port if proxy else port)

    def node(*args, cfg=client_cfg) -> tuple[subprocess.Popen, _Lines]:
        p = subprocess.Popen([sys.executable, "-m", "rig", *args, "--zenoh-config", str(cfg)], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(p)
        return p, _Lines(p.stderr)

    try:
        recorder, rec_err = node("record", "--out", str(out))
        assert rec_err.wait_for("record: rig/**", 30), rec_err.text()          # its session is open
        diag, diag_err = node("diagnose", "--live")
        assert diag_err.wait_for("diagnose: live on", 30), diag_err.text()
        rig, rig_err = node("run", "--rpm", "3000", "--duration", "60", "--set", "sim.settle=0.2", cfg=rig_cfg)
        rig_stdout = _Lines(rig.stdout)
        t_start = time.monotonic()
        t_end = t_start + 60
        while time.monotonic() < t_end and (not out.exists() or out.stat().st_size < 200_000):
            time.sleep(0.1)
        assert out.exists() and out.stat().st_size >= 200_000, rec_err.text()
        waited = f"the file reached 200 kB {time.monotonic() - t_start:.1f} s after the rig started"
        if proxy:
            assert proxy.bytes_up >= 200_000, f"{waited}, the rig sent {proxy.bytes_up} B through the proxy"
            before = f"{waited}; {proxy.links} link(s), {proxy.bytes_up} B through the proxy before the cut"
            proxy.cut()
            time.sleep(1.5)
            proxy.restore()
        else:
            before = waited
            _router_outage(procs, outage, router_cfg, port)
        assert rec_err.wait_for("record: gap on rig/virtual/sensor/", 20), f"{before}\n{rec_err.text()}{rig_err.text()}"
        size_at_gap = out.stat().st_size
        time.sleep(3.0)                                        # the recording goes on
        diag_alive = diag.poll() is None
        rig.send_signal(signal.SIGTERM)
        for name, p in (("rig", rig), ("recorder", recorder), ("diagnose", diag)):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                raise AssertionError(f"{before}: the {name} did not end 30 s after the rig's SIGTERM\n"
                                     f"recorder:\n{rec_err.text()}\nrig:\n{rig_err.text()}\n"
                                     f"diagnose:\n{diag_err.text()}") from None
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)                          # a frozen router dies too
                p.kill()
                p.wait()
        if proxy:
            proxy.cut()
    err, rig_log, diag_log, rig_out = rec_err.text(), rig_err.text(), diag_err.text(), rig_stdout.text()
    assert recorder.returncode == 0 and rig.returncode == 0, err + rig_log
    assert diag_alive and diag.returncode == 0, diag_log                  # live diagnostics too
    assert "finished: publishers finished" in err, err                    # not "left the network"
    assert "rig: cut off from the router" in rig_log and "rig: back on the router" in rig_log, rig_log
    assert out.stat().st_size > size_at_gap + 200_000                     # data after the gap
    sim_s, wall_s = map(float, re.search(r"([\d.]+) s simulated in ([\d.]+) s wall", rig_out).groups())
    assert wall_s - sim_s < 0.5, rig_out                                  # the rig kept its pace
    return err, rig_log, rig_out, diag_log, out


def _assert_gaps_exact(err: str, out: Path, rig_out: str) -> dict[str, int]:
    """The recorder's gap lines and summary against the file: per topic exactly the blocks
    and samples the file lacks, and every message it received is in the file. The rig's
    own count brackets it: at least the blocks it published cut off (or dropped), at most
    those plus the ones it published in the lease before the cut."""
    seqs, missing, samples, per_block, notes, n_messages = _log_truth(out)
    reported, reported_samples = {}, {}
    for key, blocks, n in GAP_LINE.findall(err):
        reported[key] = reported.get(key, 0) + int(blocks)
        if n:
            reported_samples[key] = reported_samples.get(key, 0) + int(n)
    sensors = [k for k in seqs if "/sensor/" in k]
    assert len(sensors) == 8 and all(missing.get(k, 0) > 0 for k in sensors), missing   # a real gap
    assert reported == missing                                      # exact, per topic
    assert reported_samples == samples                              # exact, from the sample times
    (n_per_block,) = per_block                                      # 40 ms × 25.6 kHz = 1024
    assert all(samples[k] == missing[k] * n_per_block for k in sensors)   # samples = blocks × block size
    m = re.search(r"record: (\d+) messages .* (\d+) missing by sequence \((\d+) samples\)", err)
    assert m and int(m[1]) == n_messages, err                        # nothing received was lost
    assert int(m[2]) == sum(missing.values()) and int(m[3]) == sum(samples.values())
    assert any("blocks published while cut off from the router" in s for s in notes)   # the rig's word, in the file
    cut, risk = map(int, re.search(r"(\d+) blocks published while cut off .* up to (\d+) before", rig_out).groups())
    dropped = int(m[1]) if (m := re.search(r"(\d+) blocks dropped", rig_out)) else 0
    assert all(cut + dropped <= missing[k] <= cut + dropped + risk for k in sensors), (missing, rig_out)
    return missing


def _figures(what: str, err: str, rig_log: str, rig_out: str, missing: dict[str, int]) -> None:
    back = re.findall(r"back on the router after (\S+ s)", err + rig_log)
    line = next(ln for ln in err.splitlines() if "gap on rig/virtual/sensor/disk1_v" in ln)
    print(f"\n{what}: back after {back}; missing blocks {sorted(set(missing.values()))} "
          f"(status {missing.get('rig/virtual/status', 0)}); {rig_out.strip()}\n{line}")


def test_router_restart_nodes_reconnect_and_the_gap_is_counted_exactly(tmp_path):
    """The router SIGKILLed for 1.5 s and restarted: rig, recorder and diagnostics all lose
    their link and reconnect by themselves; the recording goes on after the gap, which the
    recorder reports exactly, and it finishes a valid file when the rig ends."""
    err, rig_log, rig_out, diag_log, out = _through_an_outage(tmp_path, outage="restart")
    assert "record: cut off from the router" in err and "record: back on the router after" in err, err
    assert "diagnose: back on the router" in diag_log, diag_log
    _figures("router restart", err, rig_log, rig_out, _assert_gaps_exact(err, out, rig_out))


def test_the_rigs_link_dropped_the_recorder_waits_for_it_and_counts_the_gap(tmp_path):
    """Only the rig's link cut for 1.5 s (the recorder keeps its router): the recorder sees
    the rig's token vanish, waits for it to rejoin instead of finishing, and counts the gap."""
    err, rig_log, rig_out, diag_log, out = _through_an_outage(tmp_path, outage="link")
    assert "record: cut off" not in err and "diagnose: cut off" not in diag_log   # theirs held
    _figures("link drop", err, rig_log, rig_out, _assert_gaps_exact(err, out, rig_out))


def test_a_link_cut_and_back_between_two_looks_is_still_seen_with_its_times(tmp_path):
    """``bus.RouterLinks`` keeps each change of the router count as zenoh reports it: a
    node that does not look while its link is cut (a loop held up, or one that looks too
    seldom) still sees the cut and the reconnection afterwards, with when they happened."""
    port, router_cfg, _ = _local_router(tmp_path)
    router, proxy = _router(router_cfg, port), _Proxy(port)
    session = bus.open_session(_client_cfg(tmp_path / "c.json5", proxy.port))
    links = bus.RouterLinks(session)
    try:
        assert [n for _, n in links.changes()] == [1] and links.count == 1      # the link it opened with
        t_cut = time.monotonic()
        proxy.cut()
        time.sleep(0.6)
        proxy.restore()
        t_end = time.monotonic() + 10
        while links.count == 0 and time.monotonic() < t_end:
            time.sleep(0.05)
        (t_lost, n_lost), (t_back, n_back) = changes = links.changes()
    finally:
        links.close()
        session.close()
        proxy.cut()
        router.kill()
        router.wait()
    assert (n_lost, n_back) == (0, 1), changes
    assert t_cut <= t_lost < t_cut + 0.3, (t_cut, changes)          # zenoh saw the socket close
    assert 0.6 <= t_back - t_cut < 0.6 + 1.0, (t_cut, changes)         # back within a retry period (0.5 s)


def test_a_frozen_router_ends_with_the_lease_and_the_gap_is_counted_exactly(tmp_path):
    """The router frozen (SIGSTOP) for 4.5 s, then resumed: no link closes, nothing flows.
    After the 3 s lease every node takes its link as lost, reconnects once the router runs
    again, and neither the rig (its pace) nor the recorder (its file) waits on the frozen
    links; the blocks the rig wrote into them are lost, within the rig's bracket and exactly
    as the recorder reports."""
    err, rig_log, rig_out, diag_log, out = _through_an_outage(tmp_path, outage="stall")
    assert "record: cut off from the router" in err and "record: back on the router after" in err, err
    assert "diagnose: back on the router" in diag_log, diag_log
    _figures("frozen router", err, rig_log, rig_out, _assert_gaps_exact(err, out, rig_out))


def test_a_publisher_on_a_frozen_router_never_holds_up_its_caller(tmp_path):
    """A router frozen under 400 kB samples every 20 ms: the sockets fill within 2 s and
    zenoh's put blocks (until its 5 s wait_before_close ends it and the link), but through
    ``bus.Sender`` the caller waits its ``wait_s``, never the put; batches that find the
    put stuck for ``hold_s`` are refused (counted by the caller), and once the link is
    closed the put returns and sends are taken again, the router still frozen."""
    port, router_cfg, client_cfg = _local_router(tmp_path)
    router = _router(router_cfg, port)
    a, b = bus.open_session(client_cfg), bus.open_session(client_cfg)
    links = bus.RouterLinks(a)
    sender = bus.Sender(wait_s=0.02, hold_s=0.5)
    try:
        sub = b.declare_subscriber("rig/t/sensor/x", lambda s: None)
        pub = bus.data_publisher(a, "rig/t/sensor/x", "rig.v1.SampleBlock")
        assert bus.wait_for_subscribers(pub, 5.0)
        router.send_signal(signal.SIGSTOP)
        t0, sends = time.monotonic(), []                     # (since the freeze, took, taken, routers)
        while time.monotonic() - t0 < 9.0:
            t = time.monotonic()
            ok = sender.send([(pub, b"\0" * 400_000)])
            sends.append((t - t0, time.monotonic() - t, ok, links.count))
            time.sleep(max(0.0, 0.02 - (time.monotonic() - t)))
        sub.undeclare()
    finally:
        router.send_signal(signal.SIGCONT)
        sender.close()
        links.close()
        a.close()
        b.close()
        router.kill()
        router.wait()
    took = max(s[1] for s in sends)
    refused = [s[0] for s in sends if not s[2]]
    lost = next((s[0] for s in sends if s[3] == 0), None)                # zenoh closed the link
    # the caller kept its pace: it waits its wait_s (20 ms) plus this VM's wake-up noise (a plain
    # sleeper here wakes up to ~100 ms late at times, once 0.7 s: bench_live_soak's floor), never
    # the seconds the put itself was stuck; the bound is the sender's hold_s
    assert took < sender.hold_s, took
    assert refused and refused[0] < 3.0, refused[:3]                     # the put got stuck
    assert lost is not None and lost < 8.0, lost
    assert all(s[2] for s in sends if s[0] > lost + 0.1)                 # taken again, into no link
    print(f"\nfrozen router: refused from {refused[0]:.2f} s ({len(refused)} batches), link lost at "
          f"{lost:.2f} s, longest send {took * 1e3:.0f} ms")


# --------------------------------------------------------------- replay through a router restart

@pytest.fixture(scope="module")
def log3(tmp_path_factory) -> Path:
    """3 s of the simulated rig: every topic, the rig's final 'finished' status, meta."""
    p = tmp_path_factory.mktemp("log") / "run.mcap"
    r = subprocess.run([sys.executable, "-m", "rig", "simulate", "--rpm", "3000", "--duration", "3.0",
                        "--out", str(p), "--set", "sim.settle=0.2"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return p


def _when(timed: str, text: str) -> float:
    """When the first line holding ``text`` came, in a ``_Lines.timed`` log (-inf if never)."""
    return next((float(ln.split(None, 1)[0]) for ln in timed.splitlines() if text in ln), -math.inf)


def _in_file_order(path: Path) -> list[tuple[str, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.data) for _s, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _replay_through_an_outage(tmp_path, log: Path, *replay_args, outage: str, freeze_recorder: bool = False):
    """A recorder and ``rig replay --paused`` as clients of a router. Once the replay is
    paused (it has asked the recorder what it has), it is resumed over the control key;
    1 s later the router is SIGKILLed and restarted 1.5 s after (``restart``), or frozen
    for ``STALL_S`` (``stall``). ``freeze_recorder``: the recorder is frozen (SIGSTOP) from
    the resume until the router is back, so that what the replay sent is still in flight
    when the router dies. Returns the recorded file's messages, the replay's stdout and
    stderr, the recorder's stderr."""
    port, router_cfg, client_cfg = _local_router(tmp_path)
    out = tmp_path / "rec.mcap"
    procs = [_router(router_cfg, port)]

    def node(*args) -> tuple[subprocess.Popen, _Lines]:
        p = subprocess.Popen([sys.executable, "-m", "rig", *args, "--zenoh-config", str(client_cfg)], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(p)
        return p, _Lines(p.stderr)

    s = bus.open_session(client_cfg)
    paused = threading.Event()
    sub = s.declare_subscriber("rig/virtual/status", lambda smp: (
        (st := pb.RigStatus.FromString(smp.payload.to_bytes())).node == "replay" and st.state == "paused"
        and paused.set()))
    try:
        recorder, rec_err = node("record", "--out", str(out))
        assert rec_err.wait_for("record: rig/**", 30), rec_err.text()
        rp, rp_err = node("replay", str(log), "--paused", *replay_args)
        rp_stdout = _Lines(rp.stdout)
        assert paused.wait(30), rp_err.text()
        if freeze_recorder:
            recorder.send_signal(signal.SIGSTOP)
        bus.put(s, "rig/virtual/control/replay", "resume")
        t_resume = time.monotonic()
        time.sleep(1.0)
        _router_outage(procs, outage, router_cfg, port)
        recorder.send_signal(signal.SIGCONT)
        rp.wait(timeout=60)
        recorder.wait(timeout=30)
    finally:
        sub.undeclare()
        s.close()
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.kill()
                p.wait()
    # the nodes' lines timed from the resume (the outage begins 1 s after it)
    err, rp_log, rp_out = rec_err.timed(t_resume), rp_err.timed(t_resume), rp_stdout.text()
    assert rp.returncode == 0 and recorder.returncode == 0, rp_log + err
    assert "finished: publishers finished" in err and "0 missing by sequence" in err, \
        f"recorder:\n{err}\nreplay:\n{rp_log}{rp_out}"                   # the replay's side of a gap too
    assert "replay: cut off from the router at t = " in rp_log and "replay: going on after" in rp_log, rp_log
    print(f"\n{' '.join(replay_args) or '1x'}: {rp_out.strip()}\n"
          + "\n".join(ln for ln in rp_log.splitlines() if "waiting" in ln or "going on" in ln)
          + "\n" + "\n".join(ln for ln in err.splitlines() if "replayed messages" in ln or "did not send" in ln))
    return _in_file_order(out), rp_out, rp_log, err


@pytest.mark.parametrize("outage", ["restart", "stall"])
def test_a_replay_waits_out_a_router_outage_and_the_recording_is_the_log(log3, tmp_path, outage):
    """1x: 1 s into the replay the router dies for 1.5 s, or freezes for 4.5 s (the log
    ends meanwhile: the replay waits at its end for the recorder to have it all). The
    replay waits for the router (and for its subscriber), asks the recorder what it has
    and sends again what it lacks: the file holds every message of the log, byte for
    byte, in order, none twice."""
    got, rp_out, rp_log, rec_log = _replay_through_an_outage(tmp_path, log3, outage=outage)
    with open(log3, "rb") as f:
        orig = [(c.topic, m.data) for _s, c, m in make_reader(f).iter_messages(log_time_order=True)]
    assert got == orig
    waited = float(re.search(r"waited ([\d.]+) s \(1x\)", rp_out)[1])
    # it waited the outage out (said at the end), and once it and the recorder were back on
    # the router (a frozen router's clients may take seconds more) it went on within 1 s
    timeline = f"{rp_out}\nreplay:\n{rp_log}\nrecorder:\n{rec_log}"
    back = max(_when(rp_log, "replay: back on the router"), _when(rec_log, "record: back on the router"))
    assert waited > 1.0 and _when(rp_log, "replay: going on after") - back < 1.0, timeline


def test_a_max_replay_sends_again_what_a_router_restart_destroyed_in_flight(log3, tmp_path):
    """--max with the recorder frozen: the whole log is in the sockets and the router when
    the router dies, lost with it. Back, the replay learns from the recorder how much it
    has and sends the rest again: the file is the log, byte for byte, in order."""
    got, rp_out, rp_log, _ = _replay_through_an_outage(tmp_path, log3, "--max", "--wait-subscribers", "10",
                                                       outage="restart", freeze_recorder=True)
    with open(log3, "rb") as f:
        orig = [(c.topic, m.data) for _s, c, m in make_reader(f).iter_messages(log_time_order=True)]
    assert got == orig
    resent = int(re.search(r"sent (\d+) again", rp_out)[1])
    assert 0 < resent <= len(orig), rp_out                             # something was lost in flight
