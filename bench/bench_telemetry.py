"""Telemetry benchmarks: latency, throughput, producer speed, recorder write rate.

    .venv/bin/python bench/bench_telemetry.py all              # every section, ~3 min
    .venv/bin/python bench/bench_telemetry.py latency   [--seconds 30]
    .venv/bin/python bench/bench_telemetry.py throughput [--rig-seconds 20]
    .venv/bin/python bench/bench_telemetry.py produce   [--seconds 3] [--cprofile]
    .venv/bin/python bench/bench_telemetry.py recorder  [--mb 200] [--dir DIR]

Each section is ours against a floor: a minimal plain-zenoh or plain-mcap script moving the
same bytes (payloads of the same sizes, at the same rate or as fast as possible), and the
ratio ours / floor (for latency: > 1 is slower; for rates: < 1 is slower).

- latency: ``RigSource`` blocks (default rig, 25.6 kHz, ramp 1000 → 7000 rpm), paced like
  ``rig run`` (``rig.live.Pacer``), published with ``rig.bus.data_publisher`` and received
  by ``rig.bus.Inbox`` in another process; latency = receive time − the time the block was
  due (its last sample's end, start_ns + t_end), per sensor block. The floor: plain zenoh
  byte strings of the same 11 sizes per 40 ms block, the due time in the first bytes.
- throughput: 8 channels × 102.4 kHz (blocks of 4096 samples), as fast as possible: our
  encoding (``wire.sample_block``) + ``data_publisher``, an ``Inbox`` subscriber in another
  process decoding and counting every message by sequence; also into a real ``rig record``
  process. The floor: plain zenoh, pre-made payloads of the same sizes, BLOCK + reliable.
  Result in real-time seconds per wall second (the rig needs ≥ 1).
- produce: ``RigSource`` at 102.4 kHz (and 25.6 kHz): simulated seconds per wall second,
  split into simulator, DAQ and encoding (perf_counter sections; --cprofile for functions).
- recorder: ``replay.writer.LogWriter`` writing pre-encoded rig messages vs plain
  ``mcap.writer.Writer`` with the same bytes, chunk size and zstd; also the recorder's
  whole per-message work (decode, stamp, sequence check, write) without zenoh.

Endpoints are loopback on free ports (never 7447). The machine is shared: the load average
is printed with every table; compare ratios, which the load affects less than the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:            # this checkout's modules, not an installed copy
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from _common import free_endpoint, table  # noqa: E402

RATE_102K = ["sim.fs=102400", "daq.sample_rate=102400"]
HEADER = struct.Struct("<qq")            # plain payloads: sequence, due time (ns since epoch)


# ---------------------------------------------------------------------------- helpers


def loadavg() -> str:
    return "load %.2f %.2f %.2f" % os.getloadavg()


def command(args: list[str]) -> str:
    return "PYTHONPATH=. .venv/bin/python bench/bench_telemetry.py " + " ".join(shlex.quote(a) for a in args)


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a, float), q)) if len(a) else float("nan")


def plain_config(*, listen: str | None = None, connect: str | None = None):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps([connect]))
    return c


def plain_publisher(session, key: str, qos: str):
    import zenoh

    if qos == "default":
        return session.declare_publisher(key)
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE, express=True)


def wait_matching(pub, timeout_s: float = 10.0) -> None:
    t_end = time.monotonic() + timeout_s
    while not pub.matching_status.matching:
        if time.monotonic() > t_end:
            raise RuntimeError("no subscriber matched the publisher")
        time.sleep(0.01)


class Subscriber:
    """This script's ``_sub`` subcommand in another process: ready line, then one JSON line."""

    def __init__(self, *args: str):
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.p = subprocess.Popen([sys.executable, __file__, "_sub", *args], stdout=subprocess.PIPE,
                                  text=True, env=env, cwd=ROOT)
        line = self.p.stdout.readline()
        if line.strip() != "ready":
            self.p.kill()
            raise RuntimeError(f"subscriber did not come up: {line!r}")

    def result(self, timeout_s: float = 120.0) -> dict:
        out, _ = self.p.communicate(timeout=timeout_s)
        return json.loads(out.strip().splitlines()[-1])


def rig_source(sets: list[str], profile, *, rig_id: str = "bench", settle_s: float = 0.2):
    from rig.config import load_config
    from rig.source.simulated import RigSource

    cfg = load_config(None, sets)
    return RigSource(cfg, profile, rig_id=rig_id, start_ns=0, settle_s=settle_s,
                     block_s=float(cfg["run"]["block_s"]))


# ---------------------------------------------------------------------------- subscriber process

def sub_main(a) -> None:
    """Subscribe, tell the parent we are ready, collect until ``expect`` messages or idle."""
    import zenoh

    from rig import bus
    from rig.bus import wire

    lat: list[int] = []          # ns, sensor blocks
    last: dict[str, int] = {}
    counts = {"received": 0, "missing": 0, "out_of_order": 0, "bytes": 0}
    t_first, t_last = [0], [0]

    def seen(key: str, seq: int, recv_ns: int, nbytes: int) -> None:
        counts["received"] += 1
        counts["bytes"] += nbytes
        prev = last.get(key, -1)
        if seq > prev + 1:
            counts["missing"] += seq - prev - 1
        elif seq <= prev:
            counts["out_of_order"] += 1
        last[key] = max(seq, prev)
        t_first[0] = t_first[0] or recv_ns
        t_last[0] = recv_ns

    done = threading.Event()
    if a.path == "plain":
        session = zenoh.open(plain_config(listen=a.endpoint))
        lock = threading.Lock()

        def cb(s) -> None:
            recv = time.time_ns()
            b = s.payload.to_bytes()
            seq, due = HEADER.unpack_from(b)
            key = str(s.key_expr)
            with lock:
                seen(key, seq, recv, len(b))
                if "/sensor/" in key:
                    lat.append(recv - due)
                if counts["received"] >= a.expect:
                    done.set()

        sub = session.declare_subscriber(f"{a.prefix}/**", cb)
        print("ready", flush=True)
        t_end = time.monotonic() + a.timeout
        while not done.wait(0.2) and time.monotonic() < t_end:
            if t_last[0] and time.time_ns() - t_last[0] > a.idle * 1e9:
                break
        sub.undeclare()
    else:
        session = bus.open_session(endpoint=a.endpoint)
        inbox = bus.Inbox(session, f"{a.prefix}/**")
        print("ready", flush=True)
        busy = 0.0
        t_end = time.monotonic() + a.timeout
        while counts["received"] < a.expect and time.monotonic() < t_end:
            item = inbox.get(0.2)
            if item is None:
                if t_last[0] and time.time_ns() - t_last[0] > a.idle * 1e9:
                    break
                continue
            t0 = time.perf_counter()
            key, schema, data, recv, _ = item
            msg = wire.decode(wire.BY_SCHEMA[schema], data)
            _, seq = wire.stamp(msg)
            seen(key, seq, recv, len(data))
            if isinstance(msg, wire.pb.SampleBlock):
                n = len(msg.counts)
                lat.append(recv - (msg.t0_ns + round(n * 1e9 / msg.sample_rate_hz) + a.delay_ns))
            busy += time.perf_counter() - t0
            t_last[0] = time.time_ns()           # consumed (the queue holds up to 4096 more)
        counts["consumer_busy_s"] = busy
        inbox.close()
    session.close()
    res = dict(counts, t_first_ns=t_first[0], t_last_ns=t_last[0])
    if a.latency:
        res["latency_ns"] = lat
    print(json.dumps(res), flush=True)


# ---------------------------------------------------------------------------- latency

def _topics(rid: str) -> list[tuple[str, str]]:
    from rig.bus import wire

    return ([(wire.topic(rid, "sensor", ch), "rig.v1.SampleBlock") for ch in wire.CHANNELS]
            + [(wire.topic(rid, "speed"), "rig.v1.Speed"), (wire.topic(rid, "keyphasor"), "rig.v1.Keyphasor"),
               (wire.topic(rid, "truth"), "rig.v1.GroundTruth")])


def _latency_ours(ep: str, seconds: float, rpm: float | None, ramp=(1000.0, 7000.0)) -> dict:
    """``rig run``'s loop (rig.live.run_live without status/meta): prime, t = 0, pace, put."""
    from rig import bus
    from rig.source.pacing import Pacer
    from sim.simulate import Profile

    prof = Profile.constant(rpm, seconds) if rpm else Profile.ramp(*ramp, seconds)
    src = rig_source([], prof)
    sub = Subscriber("--path", "ours", "--endpoint", ep, "--prefix", "rig/bench", "--latency",
                     "--delay-ns", str(round(src.daq.filter_delay_s * 1e9)), "--idle", "3")
    session = bus.open_session(endpoint=ep)
    pubs = {k: bus.data_publisher(session, k, s) for k, s in _topics("bench")}
    try:
        for p in pubs.values():
            wait_matching(p)
        src.prime()
        src.start_ns = time.time_ns()         # t = 0 of the data, and of the pacer: now
        pacer = Pacer(1.0, src.block_s)
        pacer.start()
        sizes, wake = None, []
        for blk in src.blocks():
            time.sleep(pacer.wait_s(blk.t_end_s))
            wake.append((pacer.clock() - pacer.due(blk.t_end_s)) * 1e3)
            for m in blk.messages:
                pubs[m.topic].put(m.data)
            pacer.published(blk.t_end_s)
            sizes = sizes or [len(m.data) for m in blk.messages]
    finally:
        for p in pubs.values():
            p.undeclare()
        session.close()
    res = sub.result()
    res.update(pub_lag_ms=[x * 1e3 for x in pacer.lags_s], overruns=pacer.overruns,
               sent=len(pacer.lags_s) * len(pubs), sizes=sizes, wake_ms=wake)
    return res


def _message_sizes(sets: list[str], seconds: float = 1.0) -> list[list[int]]:
    """Per block, the byte sizes of its 11 messages (8 sensor blocks, speed, keyphasor,
    truth), from an offline RigSource run of ``seconds`` at 3000 rpm."""
    from sim.simulate import Profile

    src = rig_source(sets, Profile.constant(3000, seconds))
    return [[len(m.data) for m in blk.messages] for blk in src.blocks()]


def _latency_plain(ep: str, seconds: float, sizes: list[list[int]], qos: str) -> dict:
    """Plain zenoh: byte strings of the same sizes every 40 ms, the due time inside."""
    import zenoh

    keys = [k for k, _ in _topics("bench")]
    sub = Subscriber("--path", "plain", "--endpoint", ep, "--prefix", "rig/bench", "--latency", "--idle", "3")
    session = zenoh.open(plain_config(connect=ep))
    pubs = [plain_publisher(session, k, qos) for k in keys]
    block_s = 0.04
    n_blocks = int(round(seconds / block_s))
    lags, wake = [], []
    try:
        for p in pubs:
            wait_matching(p)
        bufs = [[bytearray(max(n, HEADER.size)) for n in blk] for blk in sizes]   # ≥ 16 B: the header
        t0, e0 = time.monotonic(), time.time_ns()
        for k in range(n_blocks):
            due = t0 + (k + 1) * block_s
            time.sleep(max(0.0, due - time.monotonic()))
            wake.append((time.monotonic() - due) * 1e3)
            due_ns = e0 + round((k + 1) * block_s * 1e9)
            for p, b in zip(pubs, bufs[k % len(bufs)]):
                HEADER.pack_into(b, 0, k, due_ns)
                p.put(bytes(b))
            lags.append((time.monotonic() - due) * 1e3)
    finally:
        for p in pubs:
            p.undeclare()
        session.close()
    res = sub.result()
    res.update(pub_lag_ms=lags, overruns=sum(x > block_s * 1e3 for x in lags), sent=n_blocks * len(pubs),
               wake_ms=wake)
    return res


def _merge(runs: list[dict]) -> dict:
    out = {"latency_ns": [], "pub_lag_ms": [], "wake_ms": [], "missing": 0, "overruns": 0}
    for r in runs:
        for k in ("latency_ns", "pub_lag_ms", "wake_ms"):
            out[k] += r[k]
        out["missing"] += r["missing"]
        out["overruns"] += r["overruns"]
    return out


def latency(a) -> None:
    """``--rounds`` rounds of the three paths in turn, ``--seconds`` in all per path; the
    samples of a path pooled over its rounds (so a burst of load from elsewhere hits all)."""
    load0 = loadavg()
    sizes = _message_sizes([], 1.0)
    per = a.seconds / a.rounds
    names = ["ours: RigSource → data_publisher → Inbox", "floor: plain zenoh, BLOCK+reliable+express",
             "plain zenoh, default QoS (DROP, batched)"]
    runs: dict[str, list[dict]] = {n: [] for n in names}
    for i in range(a.rounds):
        lo, hi = 1000 + 6000 * i / a.rounds, 1000 + 6000 * (i + 1) / a.rounds
        runs[names[0]].append(_latency_ours(free_endpoint(), per, a.rpm, (lo, hi)))
        runs[names[1]].append(_latency_plain(free_endpoint(), per, sizes, "block"))
        runs[names[2]].append(_latency_plain(free_endpoint(), per, sizes, "default"))
    merged = {n: _merge(r) for n, r in runs.items()}
    fl = np.asarray(merged[names[1]]["latency_ns"]) / 1e6
    rows = []
    for name in names:
        r = merged[name]
        lm = np.asarray(r["latency_ns"]) / 1e6
        rows.append([name, len(lm), r["missing"], f"{pct(lm, 50):.3f}", f"{pct(lm, 99):.3f}",
                     f"{lm.max():.2f}" if len(lm) else "-",
                     f"{pct(lm, 50) / pct(fl, 50):.2f}", f"{pct(lm, 99) / pct(fl, 99):.2f}",
                     f"{pct(r['wake_ms'], 50):.3f}", f"{pct(r['wake_ms'], 99):.3f}",
                     f"{pct(r['pub_lag_ms'], 50):.3f}", f"{pct(r['pub_lag_ms'], 99):.3f}", r["overruns"]])
    prof = f"{a.rpm:g} rpm" if a.rpm else "ramp 1000 → 7000 rpm over the rounds"
    table(f"latency, sim → subscriber: default rig (25.6 kHz, 40 ms blocks, 11 messages/block, "
          f"{prof}), {a.seconds:g} s per path in {a.rounds} rounds, paced to the wall clock",
          ["path", "sensor blocks", "lost", "p50 ms", "p99 ms", "max ms", "p50/floor", "p99/floor",
           "wake p50", "wake p99", "pub lag p50", "pub lag p99", "overruns"], rows,
          [f"latency = receive time (subscriber process) − time the block was due (start + end of its "
           f"last sample); sizes/block {sizes[0]} B",
           "wake (ms) = when the publisher's sleep returned − due (the scheduler; for ours also a block made late); "
           "pub lag (ms) = when its last put of the block returned − due (what rig run reports)",
           f"{load0} before, {loadavg()} after; nproc {os.cpu_count()}",
           "reproduce: " + command(["latency", "--seconds", f"{a.seconds:g}", "--rounds", str(a.rounds)]
                                   + (["--rpm", f"{a.rpm:g}"] if a.rpm else []))])


# ---------------------------------------------------------------------------- throughput

def _pool_102k(seconds: float = 1.0, rpm: float = 3000.0):
    """A second of real 102.4 kHz rig output: per block the DAQ's counts and the 11
    messages as RigSource made them (the small ones decoded, to re-stamp)."""
    from rig.bus import wire
    from sim.simulate import Profile

    src = rig_source(RATE_102K, Profile.constant(rpm, seconds))
    mbs = []
    process = src.daq.process

    def keep(*args, **kw):
        mb = process(*args, **kw)
        mbs.append(mb)
        return mb

    src.daq.process = keep
    pool = []
    for blk in src.blocks():
        mb = mbs[-1]                             # Daq.process ran inside this block's _block
        small = [wire.BY_SCHEMA[m.schema].FromString(m.data) for m in blk.messages[len(wire.CHANNELS):]]
        pool.append((mb, small, [len(m.data) for m in blk.messages]))
    return src, pool


def _encode(src, pool, k: int, block_ns: int) -> list[bytes]:
    """Block k's 11 messages, encoded by the product's functions with sequence k."""
    from rig.bus import wire

    mb, small, _ = pool[k % len(pool)]
    t0_ns = k * block_ns
    out = [wire.sample_block(ch, src._cal[ch], t0_ns, mb.fs_hz, k, counts) for ch, counts in mb.counts.items()]
    for m in small:
        m.sequence = k
        out.append(m.SerializeToString())
    return out


def _throughput_ours(ep: str, src, pool, n_blocks: int, *, pre_encoded: bool) -> dict:
    from rig import bus

    keys = _topics("bench")
    block_ns = round(src.block_s * 1e9)
    pre = [_encode(src, pool, k, block_ns) for k in range(n_blocks)] if pre_encoded else None
    sub = Subscriber("--path", "ours", "--endpoint", ep, "--prefix", "rig/bench",
                     "--expect", str(n_blocks * len(keys)), "--idle", "5")
    session = bus.open_session(endpoint=ep)
    pubs = [bus.data_publisher(session, k, s) for k, s in keys]
    enc = put = 0.0
    try:
        for p in pubs:
            wait_matching(p)
        time.sleep(0.3)
        t_start = time.time_ns()
        for k in range(n_blocks):
            t0 = time.perf_counter()
            datas = pre[k] if pre else _encode(src, pool, k, block_ns)
            t1 = time.perf_counter()
            for p, d in zip(pubs, datas):
                p.put(d)
            enc += t1 - t0
            put += time.perf_counter() - t1
        t_pub = time.time_ns()
    finally:
        for p in pubs:
            p.undeclare()
        session.close()
    res = sub.result()
    res.update(t_start_ns=t_start, t_pub_ns=t_pub, encode_s=enc, put_s=put)
    return res


def _throughput_plain(ep: str, sizes: list[list[int]], n_blocks: int) -> dict:
    import zenoh

    keys = [k for k, _ in _topics("bench")]
    sub = Subscriber("--path", "plain", "--endpoint", ep, "--prefix", "rig/bench",
                     "--expect", str(n_blocks * len(keys)), "--idle", "5")
    session = zenoh.open(plain_config(connect=ep))
    pubs = [plain_publisher(session, k, "block") for k in keys]
    bufs = [[bytearray(max(n, HEADER.size)) for n in blk] for blk in sizes]
    put = 0.0
    try:
        for p in pubs:
            wait_matching(p)
        time.sleep(0.3)
        t_start = time.time_ns()
        for k in range(n_blocks):
            for p, b in zip(pubs, bufs[k % len(bufs)]):
                HEADER.pack_into(b, 0, k, 0)
                t1 = time.perf_counter()
                p.put(bytes(b))
                put += time.perf_counter() - t1
        t_pub = time.time_ns()
    finally:
        for p in pubs:
            p.undeclare()
        session.close()
    res = sub.result()
    res.update(t_start_ns=t_start, t_pub_ns=t_pub, encode_s=0.0, put_s=put)
    return res


def _throughput_recorder(ep: str, src, pool, n_blocks: int, out: Path) -> dict:
    """Our publish path into a real ``rig record`` process; the file read back with the
    plain mcap reader (count by sequence, last log time)."""
    from mcap.reader import make_reader

    from rig import bus
    from rig.bus import wire

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    rec = subprocess.Popen([sys.executable, "-m", "rig", "record", "--out", str(out), "--keys", "rig/bench/**",
                            "--set", f"bus.endpoint={ep}"], cwd=ROOT, env=env,
                           stderr=subprocess.PIPE, text=True)
    keys = _topics("bench")
    block_ns = round(src.block_s * 1e9)
    session = bus.open_session(endpoint=ep)
    seen = threading.Event()
    watch = bus.watch_liveliness(session, "rig/bench/node/recorder", lambda k, alive: alive and seen.set())
    try:
        if not seen.wait(30.0):
            raise RuntimeError("the recorder did not come up")
        meta = json.dumps(src.meta(), sort_keys=True, allow_nan=False).encode()
        q = bus.serve(session, "rig/bench/meta", lambda: meta)
        tok = bus.token(session, "rig/bench/node/rig")
        pubs = [bus.data_publisher(session, k, s) for k, s in keys]
        status = bus.data_publisher(session, wire.topic("bench", "status"), "rig.v1.RigStatus")
        for p in pubs:
            wait_matching(p)
        time.sleep(0.3)
        t_start = time.time_ns()
        for k in range(n_blocks):
            for p, d in zip(pubs, _encode(src, pool, k, block_ns)):
                p.put(d)
        t_pub = time.time_ns()
        st = src.status(state="finished", wall_ns=t_pub, sim_s=n_blocks * src.block_s, lag_s=0.0,
                        overruns=0, blocks=n_blocks, rpm=0.0, speed_factor=0.0)
        status.put(st.data)
        _, err = rec.communicate(timeout=120)
        # the recorder exits 0.1 s (empty-inbox poll) + 0.3 s (quiet) after its last message
        # and after closing the file; log_time is its receive time, up to 4096 queued
        # messages before it wrote them, so the end of its work is taken from its exit
        t_exit = time.time_ns() - 400_000_000
        for p in [*pubs, status]:
            p.undeclare()
        tok.undeclare()
        q.undeclare()
    finally:
        watch.undeclare()
        session.close()
        if rec.poll() is None:
            rec.kill()
    last: dict[str, int] = {}
    res = {"received": 0, "missing": 0, "out_of_order": 0, "bytes": 0, "t_last_ns": 0}
    with open(out, "rb") as f:
        for _sch, ch, msg in make_reader(f).iter_messages(log_time_order=False):
            if ch.topic.endswith("/status"):
                continue
            res["received"] += 1
            res["bytes"] += len(msg.data)
            prev = last.get(ch.topic, -1)
            res["missing"] += max(0, msg.sequence - prev - 1)
            res["out_of_order"] += msg.sequence <= prev
            last[ch.topic] = max(prev, msg.sequence)
            res["t_last_ns"] = max(res["t_last_ns"], msg.log_time)
    res["t_last_log_ns"], res["t_last_ns"] = res["t_last_ns"], max(t_exit, res["t_last_ns"])
    res.update(t_start_ns=t_start, t_pub_ns=t_pub, encode_s=float("nan"), put_s=float("nan"),
               file_mb=out.stat().st_size / 1e6, recorder_log=err.strip().splitlines()[-1:])
    return res


def throughput(a) -> None:
    """Each path ``--rounds`` times in turn; the row of its median round (by real-time factor)."""
    load0 = loadavg()
    src, pool = _pool_102k()
    n = int(round(a.rig_seconds / src.block_s))
    sizes = [s for _, _, s in pool]
    names = ["ours: encode + data_publisher → Inbox (decode, count)", "ours, pre-encoded: data_publisher → Inbox",
             "floor: plain zenoh put → callback", "ours → `rig record` process → MCAP"]
    runs: dict[str, list[dict]] = {k: [] for k in names}
    with tempfile.TemporaryDirectory(prefix="bench_tp_") as d:
        for _ in range(a.rounds):
            runs[names[0]].append(_throughput_ours(free_endpoint(), src, pool, n, pre_encoded=False))
            runs[names[1]].append(_throughput_ours(free_endpoint(), src, pool, n, pre_encoded=True))
            runs[names[2]].append(_throughput_plain(free_endpoint(), sizes, n))
            runs[names[3]].append(_throughput_recorder(free_endpoint(), src, pool, n, Path(d) / "tp.mcap"))
    for rs in runs.values():
        for r in rs:
            r["wall"] = (r["t_last_ns"] - r["t_start_ns"]) / 1e9
            r["rt"] = n * src.block_s / r["wall"]
    med = {k: sorted(rs, key=lambda r: r["rt"])[(len(rs) - 1) // 2] for k, rs in runs.items()}
    floor_rt = med[names[2]]["rt"]
    rows = []
    for name in names:
        r = med[name]
        rows.append([name, f"{r['received']}/{n * 11}", sum(x["missing"] for x in runs[name]),
                     sum(x["out_of_order"] for x in runs[name]), f"{r['wall']:.2f}",
                     f"{r['received'] / r['wall']:,.0f}", f"{r['bytes'] / r['wall'] / 1e6:.1f}", f"{r['rt']:.1f}",
                     f"{r['rt'] / floor_rt:.2f}", " ".join(f"{x['rt']:.1f}" for x in runs[name]),
                     f"{r['encode_s'] * 1e3 / n:.2f}", f"{r['put_s'] * 1e3 / n:.2f}",
                     f"{r['consumer_busy_s'] * 1e3 / n:.2f}" if "consumer_busy_s" in r else "-"])
    mb_block = sum(sizes[0]) / 1e6
    table(f"throughput, 8 channels × 102.4 kHz (blocks of {src.block_steps} samples, {mb_block * 1e3:.0f} kB and 11 "
          f"messages per 40 ms block), {n} blocks = {a.rig_seconds:g} s of rig data, as fast as possible",
          ["path", "received", "lost", "reordered", "wall s", "msg/s", "MB/s", "× real time", "/floor",
           "rounds ×RT", "encode ms/blk", "put ms/blk", "sub ms/blk"], rows,
          ["wall = publisher's first put → the subscriber's consuming its last message (recorder: its exit − 0.4 s, "
           "file closed); "
           f"real time needs ≥ 1 (25 blocks/s, {mb_block * 25:.2f} MB/s); row = median round; lost/reordered: all rounds",
           "sub ms/blk = the Inbox consumer's decode + sequence bookkeeping per block (11 messages)",
           *(f"recorder: {ln}" for ln in med[names[3]].get("recorder_log", [])),
           f"{load0} before, {loadavg()} after; nproc {os.cpu_count()}",
           "reproduce: " + command(["throughput", "--rig-seconds", f"{a.rig_seconds:g}", "--rounds", str(a.rounds)])])


# ---------------------------------------------------------------------------- produce

def _clock() -> np.ndarray:
    """(wall, this thread's CPU) seconds: CPU time is what the work costs on a core of its
    own; on this shared machine the wall time also holds the waits for a core."""
    return np.array([time.perf_counter(), time.thread_time()])


def _produce_one(sets: list[str], rpm: float, seconds: float, profiler=None) -> dict:
    """RigSource blocks as fast as possible; sections sim / DAQ / encode (wall and CPU)."""
    from sim.simulate import Profile

    src = rig_source(sets, Profile.constant(rpm, seconds))
    src.prime()                                  # settle + first block's physics, not timed
    t = {"sim": np.zeros(2), "daq": np.zeros(2)}
    process, stream = src.daq.process, src._stream

    def daq(*args, **kw):
        t0 = _clock()
        try:
            return process(*args, **kw)
        finally:
            t["daq"] += _clock() - t0

    def timed():
        while True:
            t0 = _clock()
            r = next(stream, None)
            t["sim"] += _clock() - t0
            if r is None:
                return
            yield r

    src.daq.process = daq
    src._stream = timed()
    it = src.blocks()
    next(it)                                     # block 0: physics done in prime; not timed
    t["sim"][:] = t["daq"][:] = 0.0
    n, events = 0, 0
    if profiler is not None:
        profiler.enable()
    t0 = _clock()
    for blk in it:
        n += 1
        events += int(blk.stats.get("events", 0))
    total = _clock() - t0
    if profiler is not None:
        profiler.disable()
    sim_s = n * src.block_s
    return {"blocks": n, "sim_s": sim_s, "total": total, "sim": t["sim"], "daq": t["daq"],
            "encode": total - t["sim"] - t["daq"], "events": events, "fs": src.fs_sim}


def produce(a) -> None:
    """Each rate and speed once after a short untimed warm-up run at that rate."""
    load0 = loadavg()
    rows = []
    for label, sets in [("25.6 kHz (default)", []), ("102.4 kHz", RATE_102K)]:
        _produce_one(sets, a.rpms[0], 0.5)
        for rpm in a.rpms:
            r = _produce_one(sets, rpm, a.seconds)
            nb = r["blocks"]
            ms = lambda x, i: f"{x[i] * 1e3 / nb:.2f}"   # noqa: E731
            tot = r["total"]
            rows.append([label, f"{rpm:g}", nb, f"{r['sim_s'] / tot[0]:.2f}", f"{r['sim_s'] / tot[1]:.2f}",
                         *(f"{ms(r[k], 1)} ({ms(r[k], 0)})" for k in ("sim", "daq", "encode", "total")),
                         f"{r['events'] / r['sim_s']:,.0f}",
                         "/".join(f"{r[k][1] / tot[1]:.0%}" for k in ("sim", "daq", "encode"))])
    table(f"produce: RigSource (simulator + DAQ + encoding) as fast as possible, {a.seconds:g} s per speed, "
          "one 40 ms block = 11 messages",
          ["rate", "rpm", "blocks", "× RT wall", "× RT CPU", "sim ms/blk", "DAQ ms/blk", "encode ms/blk",
           "total ms/blk", "contact ev/s", "sim/DAQ/enc (CPU)"], rows,
          ["ms/blk: CPU time of the rig's thread (wall time in brackets, which holds the waits for a core on "
           "this shared machine); real time needs total ≤ 40 ms/blk in the rig's one thread, before the publish path",
           "encode = RigSource._block minus Daq.process: protobuf building (counts.tolist → repeated sint32) + small messages",
           f"{load0} before, {loadavg()} after; nproc {os.cpu_count()}",
           "reproduce: " + command(["produce", "--seconds", f"{a.seconds:g}", "--rpms", *[f"{x:g}" for x in a.rpms]]
                                   + (["--cprofile"] if a.cprofile else []))])
    if a.cprofile:
        import cProfile
        import pstats

        pr = cProfile.Profile()
        _produce_one(RATE_102K, a.rpms[-1], a.seconds, profiler=pr)
        print(f"\ncProfile of the block loop, 102.4 kHz at {a.rpms[-1]:g} rpm, {a.seconds:g} s (tottime, top 15):")
        pstats.Stats(pr, stream=sys.stdout).sort_stats("tottime").print_stats(15)


# ---------------------------------------------------------------------------- recorder

def _recorder_pool(seconds: float):
    from sim.simulate import Profile

    src = rig_source([], Profile.ramp(1000, 7000, seconds))
    return [m for blk in src.blocks() for m in blk.messages]


def _write_ours(path: Path, pool, n: int, block_ns: int) -> np.ndarray:
    from replay.writer import LogWriter

    t0 = _clock()
    with LogWriter(path) as w:
        for i in range(n):
            m = pool[i % len(pool)]
            t = (i // 11) * block_ns
            w.write(m.topic, m.schema, m.data, log_ns=t + block_ns, publish_ns=t, sequence=i // 11)
    return _clock() - t0


def _write_plain(path: Path, pool, n: int, block_ns: int) -> np.ndarray:
    from mcap.writer import CompressionType, Writer

    from rig.bus import wire

    t0 = _clock()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        w.start(profile="rig.v1", library="bench")
        schemas, channels = {}, {}
        for m in pool:
            if m.schema not in schemas:
                schemas[m.schema] = w.register_schema(m.schema, "protobuf",
                                                      wire.file_descriptor_set(wire.BY_SCHEMA[m.schema]))
            if m.topic not in channels:
                channels[m.topic] = w.register_channel(m.topic, "protobuf", schemas[m.schema])
        for i in range(n):
            m = pool[i % len(pool)]
            t = (i // 11) * block_ns
            w.add_message(channels[m.topic], log_time=t + block_ns, data=m.data, publish_time=t,
                          sequence=i // 11)
        w.finish()
    return _clock() - t0


def _write_recorder_loop(path: Path, pool, n: int, block_ns: int) -> np.ndarray:
    """replay.recorder.record's per-message work (replay.recording), without zenoh: check the schema, decode,
    stamp, sequence tracking, write."""
    from replay.recording import SequenceTracker
    from replay.writer import LogWriter
    from rig.bus import wire

    tracker = SequenceTracker()
    t0 = _clock()
    with LogWriter(path) as w:
        for i in range(n):
            m = pool[i % len(pool)]
            cls = wire.BY_SCHEMA.get(m.schema)
            assert cls is not None and wire.message_class(m.topic) is cls
            msg = wire.decode(cls, m.data)
            publish_ns, seq = wire.stamp(msg)
            block = (msg.t0_ns, len(msg.counts), msg.sample_rate_hz) if isinstance(msg, wire.pb.SampleBlock) else None
            tracker.observe(m.topic, seq, block)
            w.write(m.topic, m.schema, m.data, log_ns=time.time_ns(), publish_ns=publish_ns, sequence=seq)
    return _clock() - t0


def recorder(a) -> None:
    """Each writer ``--rounds`` times in turn (after one untimed warm-up); the best round
    (the work is CPU-bound: the load from elsewhere only adds time)."""
    load0 = loadavg()
    pool = _recorder_pool(a.pool_seconds)
    pool_bytes = sum(len(m.data) for m in pool)
    n = int(a.mb * 1e6 / pool_bytes * len(pool))
    n -= n % 11
    payload = sum(len(pool[i % len(pool)].data) for i in range(n))
    block_ns = 40_000_000
    writers = [("floor: plain mcap.writer.Writer", _write_plain),
               ("ours: replay.writer.LogWriter", _write_ours),
               ("ours: recorder per-message work (decode+stamp+seq+LogWriter)", _write_recorder_loop)]
    walls: dict[str, list[float]] = {k: [] for k, _ in writers}
    sizes = {}
    with tempfile.TemporaryDirectory(prefix="bench_rec_", dir=a.dir) as d:
        p = Path(d) / "out.mcap"
        _write_plain(p, pool, min(n, 11 * 500), block_ns)          # warm-up: imports, page cache
        for _ in range(a.rounds):
            for name, fn in writers:
                walls[name].append(fn(p, pool, n, block_ns))
                sizes[name] = p.stat().st_size
                p.unlink()
    rows = []
    med = {k: np.min(np.array(v), axis=0) for k, v in walls.items()}     # (wall, CPU), best round
    floor = payload / med[writers[0][0]] / 1e6
    for name, _ in [*writers[1:], writers[0]]:
        rate = payload / med[name] / 1e6
        rows.append([name, f"{rate[0]:.1f}", f"{rate[1]:.1f}", f"{n / med[name][1]:,.0f}",
                     f"{rate[0] / floor[0]:.2f}", f"{rate[1] / floor[1]:.2f}",
                     " ".join(f"{payload / w[0] / 1e6:.0f}" for w in walls[name]), f"{sizes[name] / 1e6:.1f}",
                     f"{payload / sizes[name]:.2f}", f"{rate[1] / 2.8:.0f}"])
    table(f"recorder write rate: {n:,} pre-encoded messages, {payload / 1e6:.0f} MB payload (default rig 25.6 kHz, "
          f"ramp pool of {a.pool_seconds:g} s = {len(pool)} messages, cycled), chunk 1 MiB, zstd, "
          f"to {a.dir or tempfile.gettempdir()}",
          ["writer", "MB/s wall", "MB/s CPU", "msg/s CPU", "/floor wall", "/floor CPU", "rounds MB/s wall",
           "file MB", "compression", "× 102.4 kHz need"], rows,
          ["MB/s = payload bytes / time (open → finish, page cache, no fsync), best of the rounds; wall time, "
           "and the writing thread's CPU time (what it costs on a core of its own)",
           "× 102.4 kHz need = MB/s CPU over the 2.8 MB/s the rig makes at 8 × 102.4 kHz",
           f"{load0} before, {loadavg()} after; nproc {os.cpu_count()}",
           "reproduce: " + command(["recorder", "--mb", f"{a.mb:g}", "--rounds", str(a.rounds)]
                                   + (["--dir", a.dir] if a.dir else []))])


def run_all(a) -> None:
    for fn, ns in [(latency, dict(seconds=a.seconds, rpm=None, rounds=3)),
                   (throughput, dict(rig_seconds=a.rig_seconds, rounds=3)),
                   (produce, dict(seconds=3.0, rpms=[1000.0, 3000.0, 5600.0, 7000.0], cprofile=False)),
                   (recorder, dict(mb=a.mb, dir=a.dir, pool_seconds=10.0, rounds=5))]:
        fn(argparse.Namespace(**ns))


# ---------------------------------------------------------------------------- main

def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sp = ap.add_subparsers(dest="cmd", required=True)
    p = sp.add_parser("_sub")
    p.add_argument("--path", choices=["ours", "plain"], required=True)
    p.add_argument("--endpoint", required=True)
    p.add_argument("--prefix", required=True)
    p.add_argument("--expect", type=int, default=1 << 62)
    p.add_argument("--latency", action="store_true")
    p.add_argument("--delay-ns", type=int, default=0)
    p.add_argument("--idle", type=float, default=3.0)
    p.add_argument("--timeout", type=float, default=600.0)
    p.set_defaults(fn=sub_main)
    p = sp.add_parser("latency", help="sim → subscriber latency, ours vs plain zenoh")
    p.add_argument("--seconds", type=float, default=30.0, help="per path, over all rounds (default 30)")
    p.add_argument("--rounds", type=int, default=3, help="the paths take turns this many times (default 3)")
    p.add_argument("--rpm", type=float, default=None, help="constant speed instead of the ramp")
    p.set_defaults(fn=latency)
    p = sp.add_parser("throughput", help="8 × 102.4 kHz as fast as possible, ours vs plain zenoh")
    p.add_argument("--rig-seconds", type=float, default=60.0, help="seconds of rig data to move (default 60)")
    p.add_argument("--rounds", type=int, default=3, help="each path this many times, in turn (default 3)")
    p.set_defaults(fn=throughput)
    p = sp.add_parser("produce", help="simulator + DAQ + encoding speed at 25.6 and 102.4 kHz")
    p.add_argument("--seconds", type=float, default=3.0, help="simulated seconds per speed (default 3)")
    p.add_argument("--rpms", type=float, nargs="+", default=[1000.0, 3000.0, 5600.0, 7000.0])
    p.add_argument("--cprofile", action="store_true", help="also profile 102.4 kHz at the last speed")
    p.set_defaults(fn=produce)
    p = sp.add_parser("recorder", help="LogWriter vs plain mcap Writer")
    p.add_argument("--mb", type=float, default=60.0, help="payload megabytes to write (default 60)")
    p.add_argument("--dir", default=None, help="where to write (default: the temp dir)")
    p.add_argument("--pool-seconds", type=float, default=10.0, help="rig seconds of distinct messages")
    p.add_argument("--rounds", type=int, default=5, help="each writer this many times, in turn (default 5)")
    p.set_defaults(fn=recorder)
    p = sp.add_parser("all", help="every section")
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--rig-seconds", type=float, default=60.0)
    p.add_argument("--mb", type=float, default=60.0)
    p.add_argument("--dir", default=None)
    p.set_defaults(fn=run_all)
    a = ap.parse_args(argv)
    a.fn(a)


if __name__ == "__main__":
    main()
