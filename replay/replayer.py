"""The replay node: a log's messages back on zenoh, same keys, same bytes, original timing.

``replay`` is the process loop between ``replay.player.Player`` (when is what due) and
``rig.bus`` (reliable BLOCK publishers): a consumer cannot tell it from the live rig.
Each topic keeps its encoding ``application/protobuf;<schema>``; the message bytes are
the file's, untouched. For every rig id of the log the node declares the liveliness
token ``rig/<id>/node/replay`` (a recorder finishes when it goes), answers
``rig/<id>/meta`` with the log's meta record (a recorder of the replay writes it
again), listens for commands on ``rig/<id>/control/replay`` and reports its own
``RigStatus`` with ``node = "replay"`` on ``rig/<id>/status``: position (``sim_ns``, ns
into the log), ``speed_factor`` (the rate, 0 for ``--max``), state ``starting`` /
``running`` / ``paused`` / ``finished``. Recorded rig status messages are replayed as
they are (``node = "rig"``); the two are told apart by ``node``.
"""

from __future__ import annotations

import gc
import json
import queue
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from rig import bus, wire
from rig import wire_pb2 as pb

from .player import PlayOptions, Player, control
from .reader import LogFiles


SPIN_S = 0.001      # a message due within this is waited for by polling the clock


@dataclass
class ReplaySummary:
    messages: int
    bytes: int
    skipped: int                 # messages not republished (no protobuf encoding)
    passes: int                  # completed passes (--loop)
    wall_s: float
    log_s: float                 # log seconds replayed
    lag_p50_ms: float
    lag_p99_ms: float
    reason: str


def rig_id(topic: str) -> str | None:
    parts = topic.split("/")
    return parts[1] if len(parts) > 2 and parts[0] == "rig" else None


def window(log: LogFiles, opts: PlayOptions) -> tuple[Callable[[str], bool] | None, int, int | None]:
    """(topic filter, first log time, end log time) of the replay; ValueError "input: ..."
    when the options do not fit the log."""
    t0_ns = log.start_ns
    if t0_ns is None:
        raise ValueError(f"input: no messages in {', '.join(str(p) for p in log.paths)}")
    if opts.start_s > 0 and opts.start_s >= log.duration_s:
        raise ValueError(f"input: --start {opts.start_s:g} s is past the end of the log ({log.duration_s:.3f} s)")
    keep = bus.key_filter(opts.keys) if opts.keys else None
    start_ns = t0_ns + int(round(opts.start_s * 1e9))
    end_ns = None if opts.end_s is None else t0_ns + int(round(opts.end_s * 1e9))
    return keep, start_ns, end_ns


class _Node:
    """What the replay declares per rig id: token, meta queryable, control, status."""

    def __init__(self, session, rid: str, meta: dict | None, commands: queue.Queue):
        self.rid = rid
        self.token = bus.token(session, f"rig/{rid}/node/replay")
        self.queryable = None
        if meta:
            payload = json.dumps(meta, sort_keys=True, allow_nan=False).encode()
            self.queryable = bus.serve(session, wire.topic(rid, "meta"), lambda: payload)
        self.control = bus.listen(session, f"rig/{rid}/control/replay",
                                  lambda _k, data: commands.put(data.decode("utf-8", "replace")))
        self.seq = 0

    def close(self) -> None:
        for d in (self.control, self.queryable, self.token):
            if d is not None:
                d.undeclare()


def replay(session, log: LogFiles, opts: PlayOptions, *, stop: bus.StopFlag,
           commands: queue.Queue | None = None, paused: bool = False,
           wait_subscribers_s: float = 2.0, status_period_s: float = 0.5,
           on_status: Callable[[Player, str], None] | None = None,
           log_line: Callable[[str], None] = print,
           clock: Callable[[], float] = time.monotonic) -> ReplaySummary:
    """Publish ``log`` with ``opts`` until its end (every pass, with ``--loop``), a
    ``quit`` command or ``stop``. ``commands`` receives control text from the keyboard
    too; ``on_status(player, state)`` is called with every status published."""
    commands = commands if commands is not None else queue.Queue()
    keep, start_ns, end_ns = window(log, opts)
    t0_ns = log.start_ns

    def messages():
        return prefetch(lambda: log.messages(keep=keep, start_ns=start_ns, end_ns=end_ns))

    player = Player(messages, t0_ns=t0_ns, start_s=opts.start_s, rate=opts.rate,
                    max_speed=opts.max_speed, loop=opts.loop, clock=clock)
    meta = log.rig_meta()
    nodes: dict[str, _Node] = {}
    pubs: dict[str, object] = {}
    express = not opts.max_speed

    def node(rid: str) -> _Node:
        n = nodes.get(rid)
        if n is None:
            n = nodes[rid] = _Node(session, rid, meta if meta.get("rig_id") == rid else None, commands)
        return n

    def publisher(topic: str, schema: str):
        p = pubs.get(topic)
        if p is None:
            p = pubs[topic] = bus.data_publisher(session, topic, schema, express=express)
        return p

    rpm = 0.0
    lags: list[float] = []

    def status(state: str, message: str = "") -> None:
        for n in nodes.values():
            st = pb.RigStatus(node="replay", state=state, wall_ns=time.time_ns(),
                              sim_ns=int(round(player.position_s * 1e9)),
                              lag_s=lags[-1] if lags else 0.0, blocks=player.released, rpm=rpm,
                              speed_factor=0.0 if opts.max_speed else player.rate, sequence=n.seq,
                              message=message)
            n.seq += 1
            publisher(wire.topic(n.rid, "status"), "rig.v1.RigStatus").put(st.SerializeToString())
        if on_status is not None:
            on_status(player, state)

    if meta.get("rig_id"):
        node(str(meta["rig_id"]))
    n_bytes = skipped = 0
    reason = "end of log"
    t_start = clock()
    switch = sys.getswitchinterval()
    sys.setswitchinterval(min(switch, 0.0005))   # a due message waits less for the reader thread
    try:
        # publishers before the clock starts: declaring one costs milliseconds
        for topic, (schema, enc) in log.topics().items():
            if enc == "protobuf" and schema and (keep is None or keep(topic)):
                publisher(topic, schema)
                if (rid := rig_id(topic)) is not None:
                    node(rid)
        first = player.peek()
        if first is not None and (rid := rig_id(first.topic)) is not None:
            node(rid)
            if wait_subscribers_s > 0:
                bus.wait_for_subscribers(publisher(first.topic, first.schema), wait_subscribers_s)
        status("starting", f"{len(log.paths)} file(s), {log.duration_s:.3f} s")
        # the heap of imports (numpy, protobuf, zenoh) out of the collector's way: a full
        # collection walking it took 20-60 ms here, and one came due mid-replay
        gc.collect()
        gc.freeze()
        player.start()
        t_start = clock()
        if paused:
            player.pause()
        state = "paused" if paused else "running"
        status(state)
        t_status = clock()
        while True:
            if stop.is_set():
                reason = stop.reason or "stopped"
                break
            quit_ = False
            while not commands.empty():
                quit_ |= _command(player, commands.get_nowait(), log_line)
            if quit_:
                reason = "quit"
                break
            now = clock()
            st = "paused" if player.paused else "running"
            if st != state or now - t_status >= status_period_s:
                state, t_status = st, now
                status(state)
            due = player.next_due()
            if due is None:
                break
            if due > now:
                if due - now <= SPIN_S:
                    while clock() < due:          # the last stretch: a timed wait wakes late
                        pass
                    continue
                wait = min(due - now - SPIN_S, max(0.0, t_status + status_period_s - now), 0.1)
                try:
                    cmd = commands.get(timeout=wait) if wait > 0 else None
                except queue.Empty:
                    cmd = None
                if cmd is not None and _command(player, cmd, log_line):
                    reason = "quit"
                    break
                continue
            m = player.pop()
            if m.encoding != "protobuf" or not m.schema:
                skipped += 1
                continue
            rid = rig_id(m.topic)
            if rid is not None and rid not in nodes:
                node(rid)
            publisher(m.topic, m.schema).put(m.data)
            n_bytes += len(m.data)
            if not opts.max_speed:
                lags.append(clock() - player.due(m))
            if m.schema == "rig.v1.Speed":
                rpm = pb.Speed.FromString(m.data).rpm
        wall_s = clock() - t_start
        status("finished", reason)
        time.sleep(0.3 if opts.max_speed else 0.2)   # let the last samples leave before the token goes
    finally:
        sys.setswitchinterval(switch)
        player.close()
        for n in nodes.values():
            n.close()
        for p in pubs.values():
            p.undeclare()
    p50, p99 = (np.percentile(np.array(lags) * 1e3, [50, 99]) if lags else (0.0, 0.0))
    return ReplaySummary(messages=player.released - skipped, bytes=n_bytes, skipped=skipped,
                         passes=player.passes + (1 if player.finished and not stop.is_set() else 0),
                         wall_s=wall_s, log_s=player.position_s - opts.start_s,
                         lag_p50_ms=float(p50), lag_p99_ms=float(p99), reason=reason)


def prefetch(make: Callable[[], Iterator], *, batch: int = 256, depth: int = 16) -> Iterator:
    """Iterate ``make()`` in a background thread, ``batch`` items at a time, up to
    ``depth`` batches ahead: decompressing the next chunk (zstd releases the GIL) does not
    hold up a message that is due now. Closing the generator stops the thread."""
    q: queue.Queue = queue.Queue(depth)
    done = threading.Event()
    end = object()

    def put(item) -> bool:
        while not done.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def run() -> None:
        try:
            buf = []
            for m in make():
                buf.append(m)
                if len(buf) >= batch:
                    if not put(buf):
                        return
                    buf = []
            if buf and not put(buf):
                return
            put(end)
        except BaseException as e:      # handed to the consumer, raised there
            put(e)

    th = threading.Thread(target=run, name="replay-read", daemon=True)
    th.start()
    try:
        while True:
            item = q.get()
            if item is end:
                return
            if isinstance(item, BaseException):
                raise item
            yield from item
    finally:
        done.set()
        th.join(1.0)


def _command(player: Player, text: str, log_line) -> bool:
    """Apply one command; True for quit."""
    try:
        what = control(player, text)
    except ValueError as e:
        log_line(f"replay: ignored control: {e}")
        return False
    if what == "quit":
        return True
    log_line(f"replay: {what}")
    return False
