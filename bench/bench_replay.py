"""Replay and log-loading speed, each against a plain ``mcap`` reader loop over the same file.

    .venv/bin/python bench/bench_replay.py [--log run.mcap] [--seconds 600] [--rounds 3] [--skip-load]

The log: ``--log FILE`` (e.g. ``rig simulate --ramp 1000:7000 --duration 600 --out x.mcap``,
~2-4 min of CPU), else a synthetic one written with ``LogWriter``: the rig's layout (8 channels
× 25.6 kHz in 40 ms blocks of 24-bit counts, speed, keyphasor, truth, status, meta) with a
sine plus noise in the counts, ``--seconds`` long (default 600).

- replay: ``rig replay --max`` (``replay.replayer.replay`` in this process) into a consumer in
  another process that counts every message (a plain zenoh subscriber: as fast as consumers
  take), and into a real ``rig record`` (until its file is finished and it has exited; it
  must report every message and none missing by sequence, else the round says LOST).
  Result in log seconds per wall second (the issue: ≥ 100× real time), and the CPU seconds
  of each side. The floors: a plain mcap reader loop reading the file (no bus), that loop
  putting each message on a plain zenoh publisher to the same counting consumer, and the
  same loop into a plain recorder (a zenoh subscriber, a queue, the ``mcap`` package's
  ``Writer`` with its defaults: what a recorder written the obvious way does).
- timing (``--timing-rounds N``): ``rig replay F --end S`` at 1× (the first ``--timing-s``
  seconds of the log) into ``rig record``; the timing error is each message's receive time
  in the recorded file against its log time, about the median (a constant latency is not
  an error), p50 and p99 (the issue: p99 < 5 ms). Alongside, in the same run, this
  machine's own floor (``replay.timing.Floor``: a plain process sleeping to the same
  times and handing each to another through a pipe), over the same wall-clock window;
  and right after, the library's floor (``replay.timing.ZenohFloor``: plain zenoh putting
  the same sizes at the same times to a subscriber in another process).
- load: ``replay.reader.load_log`` (arrays per channel, engineering units) against a plain
  mcap loop that decodes every SampleBlock with protobuf and concatenates counts per channel.

Endpoints are loopback on free ports. The machine is shared: the load average is printed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:            # this checkout's modules, not an installed copy
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from _common import free_endpoint  # noqa: E402

CHANNELS = ("disk1_v", "disk1_h", "disk2_v", "disk2_h", "support3_v", "support3_h", "frame3_v", "frame3_h")


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


# ---------------------------------------------------------------------------- the log

def synthesize(path: Path, seconds: float) -> None:
    """The rig's topics and sizes, offline layout (log_time = publish_time)."""
    from replay.writer import LogWriter
    from rig.bus import wire
    from rig import wire_pb2 as pb

    fs, block = 25600.0, 1024
    start = time.time_ns()
    cal = wire.calibration_message({"sensor": "velocity_pickup", "quantity": "velocity", "unit": "m/s",
                                    "sensitivity_v_per_unit": 20.0, "volts_per_count": 1.19e-6,
                                    "input_range_v": 10.0, "location": "frame3", "direction": "v"})
    rng = np.random.default_rng(0)
    n_blocks = int(round(seconds * fs / block))
    meta = wire.meta_record({"rig_id": "virtual", "start_ns": start, "block_s": block / fs})
    k = np.arange(block)
    with LogWriter(path, metadata={meta[0]: meta[1]}) as w:
        for i in range(n_blocks):
            t0 = start + int(round(i * block / fs * 1e9))
            rpm = 1000.0 + 6000.0 * i / n_blocks
            for j, ch in enumerate(CHANNELS):
                x = 2e5 * np.sin(2 * np.pi * rpm / 60 * (i * block + k) / fs + j) + rng.normal(0, 300, block)
                w.write_outgoing(wire.Outgoing(f"rig/virtual/sensor/{ch}", "rig.v1.SampleBlock",
                                               wire.sample_block(ch, cal, t0, fs, i, x.astype(np.int32)), t0, i))
            t_mid = t0 + int(block / fs / 2 * 1e9)
            w.write_outgoing(wire.Outgoing("rig/virtual/speed", "rig.v1.Speed", pb.Speed(
                t_ns=t_mid, rpm=rpm, sequence=i).SerializeToString(), t_mid, i))
            kp = pb.Keyphasor(t0_ns=t0, t_end_ns=t0 + int(block / fs * 1e9), sequence=i)
            kp.pulse_ns.append(t0 + 1000)
            w.write_outgoing(wire.Outgoing("rig/virtual/keyphasor", "rig.v1.Keyphasor", kp.SerializeToString(), t0, i))
            gt = pb.GroundTruth(t0_ns=t0, t_end_ns=kp.t_end_ns, contact_fraction=0.1, sequence=i)
            w.write_outgoing(wire.Outgoing("rig/virtual/truth", "rig.v1.GroundTruth", gt.SerializeToString(), t0, i))
            if i % 12 == 0:
                st = pb.RigStatus(node="rig", state="running", wall_ns=t0, sequence=i // 12)
                w.write_outgoing(wire.Outgoing("rig/virtual/status", "rig.v1.RigStatus", st.SerializeToString(), t0, i // 12))


def describe(path: Path) -> tuple[int, int, float]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        st = make_reader(f).get_summary().statistics
    return st.message_count, path.stat().st_size, (st.message_end_time - st.message_start_time) / 1e9


# ---------------------------------------------------------------------------- consumer

COUNTER = r"""
import sys, time, json
sys.path.insert(0, {root!r})
from rig import bus
from rig import wire_pb2 as pb
s = bus.open_session(endpoint={ep!r})
n = [0, 0, None, None]
def cb(smp):
    t = time.monotonic()
    if str(smp.key_expr).endswith("/status") and pb.RigStatus.FromString(smp.payload.to_bytes()).node == "replay":
        return                                   # the replay's own status: not log data
    if n[2] is None:
        n[2] = t
    n[0] += 1
    n[1] += len(smp.payload)
    n[3] = t
sub = s.declare_subscriber("rig/**", cb)
tok = bus.token(s, "rig/bench/node/counter")
seen, t_seen = 0, time.monotonic()
while n[0] < {expect} and time.monotonic() - t_seen < 10.0:     # lost ones: say so, do not hang
    time.sleep(0.01)
    if n[0] != seen:
        seen, t_seen = n[0], time.monotonic()
print(json.dumps({{"messages": n[0], "bytes": n[1], "wall_s": n[3] - n[2]}}), flush=True)
sub.undeclare(); tok.undeclare(); s.close()
"""


PLAIN_RECORDER = r"""
import json, queue, sys, time
sys.path.insert(0, {root!r})
from mcap.writer import Writer
from rig import bus, wire
s = bus.open_session(endpoint={ep!r})
q = queue.Queue(4096)
sub = s.declare_subscriber("rig/**", lambda smp: q.put((str(smp.key_expr), bus.schema_of(smp), smp.payload.to_bytes(), time.time_ns())))
tok = bus.token(s, "rig/bench/node/counter")
n = 0
with open({out!r}, "wb") as f:
    w = Writer(f)
    w.start(profile="rig.v1")
    channels, schemas = {{}}, {{}}
    while n < {expect}:
        try:
            key, schema, data, t = q.get(timeout=10.0)
        except queue.Empty:
            break                                 # lost on the way: say so, do not hang

        ch = channels.get(key)
        if ch is None:
            if schema not in schemas:
                schemas[schema] = w.register_schema(schema, "protobuf", wire.file_descriptor_set(wire.BY_SCHEMA[schema]))
            ch = channels[key] = w.register_channel(key, "protobuf", schemas[schema])
        w.add_message(ch, log_time=t, data=data, publish_time=t)
        n += 1
    w.finish()
print(json.dumps({{"messages": n}}), flush=True)
sub.undeclare(); tok.undeclare(); s.close()
"""


def start_counter(ep: str, expect: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", COUNTER.format(root=str(ROOT), ep=ep, expect=expect)],
                            stdout=subprocess.PIPE, text=True)


def wait_token(session, key: str, timeout_s: float = 30.0) -> None:
    from rig import bus

    seen = bus.StopFlag()
    sub = bus.watch_liveliness(session, key, lambda k, alive: alive and seen.set(k))
    try:
        if not seen.wait(timeout_s):
            raise SystemExit(f"bench: {key} did not come up")
    finally:
        sub.undeclare()


# ---------------------------------------------------------------------------- sections

def plain_read(path: Path) -> tuple[int, float]:
    from mcap.reader import make_reader

    t0 = time.perf_counter()
    n = 0
    with open(path, "rb") as f:
        for _s, _c, _m in make_reader(f).iter_messages(log_time_order=True):
            n += 1
    return n, time.perf_counter() - t0


def plain_replay(path: Path, n_expect: int, tmp: Path | None = None) -> tuple[float, float]:
    """A plain mcap reader loop putting every message on plain zenoh publishers (BLOCK,
    batched), into the counting consumer (or, with ``tmp``, the plain recorder). Returns
    (the consumer's wall time, the wall time of the last message received)."""
    import json

    import zenoh
    from mcap.reader import make_reader

    from rig import bus

    ep = free_endpoint()
    s = bus.open_session(endpoint=ep)
    if tmp is None:
        c = start_counter(ep, n_expect)
    else:
        code = PLAIN_RECORDER.format(root=str(ROOT), ep=ep, expect=n_expect, out=str(tmp / "plain.mcap"))
        c = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    wait_token(s, "rig/bench/node/counter")
    pubs = {}
    t0, t0_ns = time.perf_counter(), time.time_ns()
    with open(path, "rb") as f:
        for sc, ch, m in make_reader(f).iter_messages(log_time_order=True):
            p = pubs.get(ch.topic)
            if p is None:
                p = pubs[ch.topic] = s.declare_publisher(
                    ch.topic, encoding=zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(sc.name),
                    congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
            p.put(m.data)
    out = json.loads(c.communicate(timeout=600)[0])
    wall = time.perf_counter() - t0
    s.close()
    if out["messages"] != n_expect:
        print(f"  LOST: the plain consumer got {out['messages']} of {n_expect} messages")
    return wall, wall if tmp is None else (last_log_ns(tmp / "plain.mcap") - t0_ns) / 1e9


def ours_replay(path: Path, n_expect: int, consumer: str, tmp: Path) -> tuple[float, str, float, float, bool, float]:
    """rig replay --max (in this process) into the counter or a rig record process.
    Returns (wall s until the consumer is done, note, CPU s of the replay, CPU s of the
    consumer, nothing lost, wall s until the last message was received: for rig record
    the last log time in its file, its receive time, before the drain, close and exit)."""
    import json
    import re
    import resource

    from replay.player import PlayOptions
    from replay.reader import LogFiles
    from replay.replayer import replay
    from rig import bus

    ep = free_endpoint()
    s = bus.open_session(endpoint=ep)
    if consumer == "counter":
        c = start_counter(ep, n_expect)
        wait_token(s, "rig/bench/node/counter")
    else:
        out = tmp / "rec.mcap"
        for old in tmp.glob("rec*.mcap"):
            old.unlink()
        c = subprocess.Popen([sys.executable, "-m", "rig", "record", "--out", str(out),
                              "--set", f"bus.endpoint={ep}"], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        wait_token(s, "rig/any/node/recorder")
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t0, t0_ns = time.perf_counter(), time.time_ns()
    with LogFiles(path) as log:
        r = replay(s, log, PlayOptions(max_speed=True), stop=bus.StopFlag(), log_line=lambda m: None,
                   wait_subscribers_s=0.0)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    stdout = c.stdout.read()
    stderr = c.stderr.read() if c.stderr else ""
    _, _status, ru = os.wait4(c.pid, 0)
    wall = time.perf_counter() - t0
    s.close()
    cpu_replay = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    cpu_consumer = ru.ru_utime + ru.ru_stime          # the whole process, start-up included
    assert r.messages == n_expect
    if consumer == "counter":
        got = json.loads(stdout)["messages"]
        ok = got == n_expect
        note = f"consumer got {got} messages"
        t_last = wall
    else:
        note = stderr.strip().splitlines()[-1]
        m = re.search(r"record: (\d+) messages .*; (\d+) missing by sequence", note)
        ok = m is not None and int(m.group(1)) == n_expect and int(m.group(2)) == 0
        t_last = (last_log_ns(sorted(tmp.glob("rec*.mcap"))) - t0_ns) / 1e9
    return wall, note, cpu_replay, cpu_consumer, ok, t_last


def last_log_ns(paths) -> int:
    from replay.reader import LogFiles

    with LogFiles(paths) as lf:
        return lf.end_ns


def spread(xs: list[float]) -> str:
    return f"{min(xs):.0f}" if len(xs) == 1 else f"{min(xs):.0f}–{max(xs):.0f}"


def one_x(path: Path, tmp: Path, seconds: float) -> tuple[float, float, float, float, float, float, int]:
    """1× replay of the log's first ``seconds`` into rig record. Returns (error p50, p99,
    pipe floor p50, p99, plain-zenoh floor p50, p99 in ms, messages)."""
    from replay.reader import LogFiles
    from replay.timing import Floor, ZenohFloor, jitter_ms
    from rig import bus

    with LogFiles(path) as lf:
        t0 = lf.start_ns
        orig = [m for m in lf.messages(end_ns=t0 + int(seconds * 1e9)) if m.encoding == "protobuf"]
    due, weight = np.unique([(m.log_ns - t0) / 1e9 for m in orig], return_counts=True)
    span = due[-1] + 0.05
    passes = 2                                    # start-up of both nodes, then the replay
    floor = Floor(np.concatenate([due + k * span for k in range(passes)]), lead_s=0.3)
    ep = free_endpoint()
    out = tmp / "onex.mcap"
    for old in tmp.glob("onex*.mcap"):
        old.unlink()
    rec = subprocess.Popen([sys.executable, "-m", "rig", "record", "--out", str(out), "--set", f"bus.endpoint={ep}"],
                           cwd=ROOT, stderr=subprocess.PIPE, text=True)
    s = bus.open_session(endpoint=ep)
    wait_token(s, "rig/any/node/recorder")
    s.close()
    subprocess.run([sys.executable, "-m", "rig", "replay", str(path), "--end", f"{seconds:g}",
                    "--set", f"bus.endpoint={ep}"], cwd=ROOT, capture_output=True, check=True)
    rec.communicate(timeout=120)
    with LogFiles(sorted(tmp.glob("onex*.mcap"))) as lf:
        got = [m for _, batch in lf.batches() for m in batch]      # file order: as received
    assert [m.data for m in got] == [m.data for m in orig], "the recording is not the log"
    err = jitter_ms((np.array([m.log_ns for m in got], float) - np.array([m.log_ns for m in orig], float)) / 1e9)
    _woke, late, at_ns = floor.result()
    w = np.tile(weight, passes)
    inside = (at_ns >= got[0].log_ns) & (at_ns <= got[-1].log_ns)
    f = jitter_ms(np.repeat(late[inside], w[inside]))
    # the library's floor, right after: plain zenoh putting the same sizes at the same times
    z = jitter_ms(ZenohFloor([(m.log_ns - t0) / 1e9 for m in orig], [len(m.data) for m in orig]).result())
    return (float(np.percentile(err, 50)), float(np.percentile(err, 99)),
            float(np.percentile(f, 50)), float(np.percentile(f, 99)),
            float(np.percentile(z, 50, method="higher")), float(np.percentile(z, 99, method="higher")), len(got))


def plain_load(path: Path) -> tuple[float, int]:
    """A plain mcap loop: decode every SampleBlock, counts per channel concatenated."""
    from mcap.reader import make_reader

    from rig import wire_pb2 as pb

    t0 = time.perf_counter()
    per: dict[str, list] = {}
    with open(path, "rb") as f:
        for sc, _c, m in make_reader(f).iter_messages(log_time_order=False):
            if sc.name == "rig.v1.SampleBlock":
                b = pb.SampleBlock.FromString(m.data)
                per.setdefault(b.channel, []).append(np.array(b.counts, np.int32))
    arrays = {k: np.concatenate(v).astype(np.float64) for k, v in per.items()}
    return time.perf_counter() - t0, sum(len(a) for a in arrays.values())


def ours_load(path: Path) -> tuple[float, int]:
    from replay.reader import load_log

    t0 = time.perf_counter()
    log = load_log(path)
    return time.perf_counter() - t0, sum(len(c.values) for c in log.channels.values())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--log", type=Path, default=None, help="an MCAP log (default: synthesize one)")
    ap.add_argument("--seconds", type=float, default=600.0, help="length of the synthetic log (s)")
    ap.add_argument("--skip-replay", action="store_true")
    ap.add_argument("--skip-load", action="store_true")
    ap.add_argument("--skip-recorder", action="store_true", help="no replay into rig record")
    ap.add_argument("--rounds", type=int, default=3, help="replay rounds (the machine is shared: a range)")
    ap.add_argument("--timing-rounds", type=int, default=0, help="1× timing rounds (rig replay --end S → rig record)")
    ap.add_argument("--timing-s", type=float, default=10.0, help="seconds of the log replayed at 1×")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        path = args.log
        if path is None:
            path = tmp / "synthetic.mcap"
            t0 = time.perf_counter()
            synthesize(path, args.seconds)
            print(f"synthesized {path.name} in {time.perf_counter() - t0:.1f} s")
        n, size, span = describe(path)
        print(f"log: {path} — {n} messages, {size / 1e6:.0f} MB, {span:.1f} s of log; {load()}")
        if not args.skip_load:
            ta, na = plain_load(path)
            tb, nb = ours_load(path)
            print(f"load to numpy ({nb / 1e6:.0f} M samples):  plain mcap loop {ta:.2f} s, "
                  f"load_log {tb:.2f} s (ours/plain {tb / ta:.2f}); {load()}")
        if not args.skip_replay:
            n_read, t_read = plain_read(path)
            print(f"plain mcap read loop (no bus):       {t_read:6.2f} s  {span / t_read:6.0f}× real time")
            res: dict[str, list[float]] = {}
            lost = 0
            for k in range(args.rounds):
                print(f"round {k + 1} of {args.rounds}; {load()}")
                t, _ = plain_replay(path, n)
                res.setdefault("plain", []).append(span / t)
                print(f"  plain mcap + zenoh put → counter:        {t:6.2f} s  {span / t:6.0f}× real time")
                t, note, cpu_a, cpu_b, ok, _ = ours_replay(path, n, "counter", tmp)
                res.setdefault("counter", []).append(span / t)
                print(f"  rig replay --max → counter:              {t:6.2f} s  {span / t:6.0f}× real time "
                      f"(CPU replay {cpu_a:.1f} s, counter {cpu_b:.1f} s; {note})")
                if args.skip_recorder:
                    continue
                t, t_last = plain_replay(path, n, tmp)
                res.setdefault("plain_rec", []).append(span / t)
                res.setdefault("plain_rec_last", []).append(span / t_last)
                print(f"  plain mcap + zenoh put → plain recorder: {t:6.2f} s  {span / t:6.0f}× real time "
                      f"(last message in at {t_last:.2f} s: {span / t_last:.0f}×; zenoh subscriber, queue, mcap Writer)")
                t, note, cpu_a, cpu_b, ok, t_last = ours_replay(path, n, "record", tmp)
                res.setdefault("record", []).append(span / t)
                res.setdefault("record_last", []).append(span / t_last)
                lost += not ok
                print(f"  rig replay --max → rig record:           {t:6.2f} s  {span / t:6.0f}× real time "
                      f"(last message in at {t_last:.2f} s: {span / t_last:.0f}×; "
                      f"CPU replay {cpu_a:.1f} s, recorder {cpu_b:.1f} s){'' if ok else '  LOST MESSAGES'}")
                print(f"    {note}")
            names = {"plain": "plain mcap + zenoh put → counter", "counter": "rig replay --max → counter",
                     "plain_rec_last": "plain mcap + zenoh put → plain recorder, last message in",
                     "plain_rec": "plain mcap + zenoh put → plain recorder, file done",
                     "record_last": "rig replay --max → rig record, last message in",
                     "record": "rig replay --max → rig record, file done, exited"}
            print(f"summary over {args.rounds} round(s), × real time (min–max); {load()}")
            for key, name in names.items():
                if key in res:
                    print(f"  {name:58s} {spread(res[key])}")
            if not args.skip_recorder:
                print(f"  rounds in which rig record lost or missed a message: {lost}")
        if args.timing_rounds:
            print(f"1× timing: the first {args.timing_s:g} s of the log, rig replay → rig record; {load()}")
            rows = []
            for k in range(args.timing_rounds):
                e50, e99, f50, f99, z50, z99, nmsg = one_x(path, tmp, args.timing_s)
                rows.append((e50, e99, f50, f99, z50, z99))
                print(f"  round {k + 1}: error p50 {e50:.2f} ms, p99 {e99:.2f} ms ({nmsg} messages); "
                      f"this machine's floor alongside p50 {f50:.2f} ms, p99 {f99:.2f} ms; plain zenoh "
                      f"right after p50 {z50:.2f} ms, p99 {z99:.2f} ms; {load()}")
            a = np.array(rows)
            ok = (a[:, 3] < 5.0) & (a[:, 5] < 5.0)
            print(f"  error p99 {a[:, 1].min():.1f}–{a[:, 1].max():.1f} ms over {len(a)} rounds, plain zenoh "
                  f"p99 {a[:, 5].min():.1f}–{a[:, 5].max():.1f} ms (ratio {np.min(a[:, 1] / a[:, 5]):.2f}–"
                  f"{np.max(a[:, 1] / a[:, 5]):.2f}); in the {ok.sum()} round(s) whose floors were both under "
                  f"5 ms: " + (f"error p99 {a[ok, 1].min():.1f}–{a[ok, 1].max():.1f} ms" if ok.any() else "none"))

if __name__ == "__main__":
    main()
