"""The replay node: a log's messages back on zenoh, same keys, same bytes, original timing.

``Replayer`` is the process loop between ``replay.player.Player`` (when is what due) and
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

Nothing is published into nowhere without a word. Cut off from its router, the replay
waits (state ``waiting``) until it is back; with no subscriber on any of its keys, it
waits up to ``wait_subscribers_s`` (then goes on, counting what nobody heard). After a
wait it asks the recorders that were there at its start what they received of it
(``rig/*/recorder/received``) and sends again, in order, what they lack (``Sent``): what a
cut destroyed in flight. At the end of the log it waits until they have it all.
"""

from __future__ import annotations

import collections
import contextlib
import gc
import json
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from replay.mcapfile import LogMessage
from replay.player import PlayOptions, Player, control
from replay.reader import LogFiles
from replay.recorder import RECEIVED_KEY
from rig import bus
from rig import wire_pb2 as pb
from rig.bus import wire
from rig.errors import InputError


SPIN_S = 0.001      # a message due within this is waited for by polling the clock
# What the replay keeps of what it sent, to send again what a recorder lacks after a cut:
# more than the sockets and queues between it and a recorder can hold in flight (the
# sockets took ~20 MB under a frozen router here, zenoh's queues 2 x 64 kB per priority),
# so that whatever a cut destroyed is still here.
RESEND_BYTES = 64_000_000
RECEIVED_KEYS = RECEIVED_KEY.format(rid="*")   # every recorder, whatever rig id it records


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
    waits: list[float] = field(default_factory=list)   # seconds spent waiting, per wait
    resent: int = 0              # messages sent again to a recorder that lacked them
    lost: int = 0                # a recorder lacked them, and they were no longer kept
    unheard: int = 0             # published while no subscriber matched (after the wait)
    unconfirmed: int = 0         # a recorder still lacked them when the replay gave up


def rig_id(topic: str) -> str | None:
    parts = topic.split("/")
    return parts[1] if len(parts) > 2 and parts[0] == "rig" else None


def window(log: LogFiles, opts: PlayOptions) -> tuple[Callable[[str], bool] | None, int, int | None]:
    """(topic filter, first log time, end log time) of the replay; InputError
    when the options do not fit the log."""
    t0_ns = log.start_ns
    if t0_ns is None:
        raise InputError(f"no messages in {', '.join(str(p) for p in log.paths)}")
    if opts.start_s > 0 and opts.start_s >= log.duration_s:
        raise InputError(f"--start {opts.start_s:g} s is past the end of the log ({log.duration_s:.3f} s)")
    keep = bus.key_filter(opts.keys) if opts.keys else None
    start_ns = t0_ns + int(round(opts.start_s * 1e9))
    end_ns = None if opts.end_s is None else t0_ns + int(round(opts.end_s * 1e9))
    return keep, start_ns, end_ns


class Sent:
    """What the replay published: a count per topic, and the last ``max_bytes`` of it kept,
    each message with its number on its topic (1, 2, ... in publishing order) and its
    attachment (``wire.replay_mark``: that number and the one in the order of its rig; the
    same when it is sent again)."""

    def __init__(self, replay_id: str = "", max_bytes: int = RESEND_BYTES):
        self.replay_id = replay_id.encode()
        self.count: dict[str, int] = {}
        self.order: dict[str | None, int] = {}     # per rig id (rig_id of the topic)
        self._rig_of: dict[str, str | None] = {}
        self.kept: collections.deque[tuple[LogMessage, int, bytes]] = collections.deque()
        self.max_bytes, self._bytes = max_bytes, 0

    def add(self, m: LogMessage) -> bytes:
        """Count ``m`` in; its attachment."""
        n = self.count[m.topic] = self.count.get(m.topic, 0) + 1
        rid = self._rig_of.get(m.topic, "")
        if rid == "":
            rid = self._rig_of[m.topic] = rig_id(m.topic)
        g = self.order[rid] = self.order.get(rid, 0) + 1
        mark = wire.replay_mark(self.replay_id, g, n)
        self.kept.append((m, n, mark))
        self._bytes += len(m.data)
        while self._bytes > self.max_bytes and len(self.kept) > 1:
            self._bytes -= len(self.kept.popleft()[0].data)
        return mark

    def lacking(self, got: dict[str, int], keep: Callable[[str], bool]) -> tuple[int, int]:
        """For a recorder that has the first ``got[topic]`` of each topic's messages (a link
        delivers in order, so what it has is a prefix): (index into ``kept`` of the first
        message it lacks, how many it lacks of those no longer kept), on the topics it ``keep``s."""
        start, first = len(self.kept), {}
        for i, (m, n, _) in enumerate(self.kept):
            first.setdefault(m.topic, n)
            if start == len(self.kept) and n > got.get(m.topic, 0) and keep(m.topic):
                start = i
        lost = sum(max(0, min(first.get(t, n + 1) - 1, n) - got.get(t, 0))
                   for t, n in self.count.items() if keep(t))
        return start, lost

    def short(self, got: dict[str, int], keep: Callable[[str], bool]) -> int:
        """How many of the messages sent on the topics it ``keep``s a recorder lacks."""
        return sum(max(0, n - got.get(t, 0)) for t, n in self.count.items() if keep(t))


def received(session, timeout_s: float = 1.0) -> dict[str, dict]:
    """Each recorder's answer on ``RECEIVED_KEYS`` by its id: ``{"keys", "received"}``."""
    out = {}
    for raw in bus.query_all(session, RECEIVED_KEYS, timeout_s):
        try:
            a = wire.json_value(raw)
            out[str(a["id"])] = {"keys": bus.key_filter(str(a["keys"])),
                                 "received": {str(k): int(v) for k, v in a["received"].items()}}
        except (ValueError, KeyError, TypeError, AttributeError):
            continue                          # not a recorder's answer
    return out


class _Reach:
    """Whom the replay reaches: its router (``bus.Uplink``), the subscribers its publishers
    match (matching listeners), and the recorders that answered at its start (their counts
    then are their baselines); ``sent`` is what it published."""

    def __init__(self, session, clock: Callable[[], float]):
        self.uplink, self.links = bus.Uplink(), bus.RouterLinks(session, clock)
        self.matched: set[str] = set()
        self.sent = Sent(str(session.zid()))
        self.recorders: dict[str, dict] = {}
        self._listeners: list = []

    def watch(self, topic: str, pub) -> None:
        def on(status, topic=topic) -> None:
            (self.matched.add if status.matching else self.matched.discard)(topic)

        self._listeners.append(pub.declare_matching_listener(on))
        if pub.matching_status.matching:
            self.matched.add(topic)

    def poll(self, log_line: Callable[[str], None]) -> None:
        """Take in the router count's changes (``bus.RouterLinks``), saying when it came back."""
        for t_change, n_routers in self.links.changes():
            if self.uplink.update(n_routers, t_change) == "back":
                log_line(f"replay: back on the router after {self.uplink.outages[-1]:.1f} s")

    def got(self, answers: dict[str, dict]) -> dict[str, dict[str, int]]:
        """Per recorder (of those with a baseline) that answered: what it has of ours."""
        return {r: {t: n - self.recorders[r]["received"].get(t, 0) for t, n in a["received"].items()}
                for r, a in answers.items() if r in self.recorders}

    def close(self) -> None:
        for lst in self._listeners:
            lst.undeclare()
        self.links.close()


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


def replay(session, log: LogFiles, opts: PlayOptions, **kw) -> ReplaySummary:
    """Publish ``log`` with ``opts`` (``Replayer``'s keywords); the summary."""
    return Replayer(session, log, opts, **kw).run()


class Replayer:
    """The replay node of one log (module docstring): ``run`` publishes ``log`` with ``opts``
    until its end (every pass, with ``--loop``), a ``quit`` command or ``stop``.
    ``commands`` receives control text from the keyboard too; ``on_status(player, state)``
    is called with every status published. ``wait_subscribers_s``: how long to wait for a
    subscriber, at the start and whenever none is left, before going on without."""

    def __init__(self, session, log: LogFiles, opts: PlayOptions, *, stop: bus.StopFlag,
                 commands: queue.Queue | None = None, paused: bool = False,
                 wait_subscribers_s: float = 2.0, status_period_s: float = 0.5,
                 on_status: Callable[[Player, str], None] | None = None,
                 log_line: Callable[[str], None] = print,
                 clock: Callable[[], float] = time.monotonic):
        self.session, self.log, self.opts, self.stop = session, log, opts, stop
        self.commands = commands if commands is not None else queue.Queue()
        self.paused, self.wait_subscribers_s, self.status_period_s = paused, wait_subscribers_s, status_period_s
        self.on_status, self.log_line, self.clock = on_status, log_line, clock
        self.keep, self.start_ns, self.end_ns = window(log, opts)
        self.player = Player(self.messages, t0_ns=log.start_ns, start_s=opts.start_s, rate=opts.rate,
                             max_speed=opts.max_speed, loop=opts.loop, clock=clock)
        self.meta = log.rig_meta()
        self.nodes: dict[str, _Node] = {}
        self.pubs: dict[str, object] = {}
        self.express = not opts.max_speed
        self.reach = _Reach(session, clock)
        self.out = ReplaySummary(0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, "end of log")
        self.rpm = 0.0
        self.lags: list[float] = []
        self.alone_since: float | None = None     # since when no subscriber matched
        self.told = False                         # ... and that the replay goes on without
        self.quit = False
        self._bytes = self._skipped = 0

    def run(self) -> ReplaySummary:
        """Publish the log; the summary of what went out."""
        if self.meta.get("rig_id"):
            self.node(str(self.meta["rig_id"]))
        t_start = self.clock()
        restore_switch = bus.quick_gil_handoff()   # a due message waits less for the reader thread
        try:
            self._prepare()
            self.player.start()
            t_start = self.clock()
            self._loop()
            if self.stop.is_set() and self.out.reason == "end of log":
                self.out.reason = self.stop.reason or "stopped"
            wall_s = self.clock() - t_start
            self.status("finished", self.out.reason + waits_note(self.out))
            time.sleep(0.3 if self.opts.max_speed else 0.2)   # let the last samples leave before the token goes
        finally:
            restore_switch()
            self.player.close()
            self.reach.close()
            for n in self.nodes.values():
                n.close()
            for p in self.pubs.values():
                p.undeclare()
        p50, p99 = (np.percentile(np.array(self.lags) * 1e3, [50, 99]) if self.lags else (0.0, 0.0))
        self.out.messages = self.player.released - self._skipped
        self.out.bytes, self.out.skipped = self._bytes, self._skipped
        self.out.passes = self.player.passes + (1 if self.player.finished and not self.stop.is_set() else 0)
        self.out.wall_s, self.out.log_s = wall_s, self.player.position_s - self.opts.start_s
        self.out.lag_p50_ms, self.out.lag_p99_ms = float(p50), float(p99)
        return self.out

    def _prepare(self) -> None:
        """Publishers and nodes before the clock starts (declaring one costs milliseconds),
        a subscriber waited for, the recorders of the start asked what they have."""
        for topic, (schema, enc) in self.log.topics().items():
            if enc == "protobuf" and schema and (self.keep is None or self.keep(topic)):
                self.publisher(topic, schema)
                if (rid := rig_id(topic)) is not None:
                    self.node(rid)
        first = self.player.peek()
        if first is not None and (rid := rig_id(first.topic)) is not None:
            self.node(rid)
            if self.wait_subscribers_s > 0:
                bus.wait_for_subscribers(self.publisher(first.topic, first.schema), self.wait_subscribers_s)
            if not self.reach.matched:
                self.alone_since = self.clock() - self.wait_subscribers_s      # waited already
        self.reach.recorders = received(self.session)
        self.status("starting", f"{len(self.log.paths)} file(s), {self.log.duration_s:.3f} s")
        # the heap of imports (numpy, protobuf, zenoh) out of the collector's way: a full
        # collection walking it took 20-60 ms here, and one came due mid-replay
        gc.collect()
        gc.freeze()

    def _loop(self) -> None:
        """Due messages out, commands applied, waits where the replay reaches nobody."""
        if self.paused:
            self.player.pause()
        state = "paused" if self.paused else "running"
        self.status(state)
        t_status = self.clock()
        while True:
            if self.stop.is_set():
                self.out.reason = self.stop.reason or "stopped"
                break
            while not self.commands.empty():
                self.quit |= _command(self.player, self.commands.get_nowait(), self.log_line)
            if self.quit:
                self.out.reason = "quit"
                break
            if why := self.blocked():
                self.hold(why)
                continue
            now = self.clock()
            st = "paused" if self.player.paused else "running"
            if st != state or now - t_status >= self.status_period_s:
                state, t_status = st, now
                self.status(state)
            due = self.player.next_due()
            if due is None:
                self.confirm()
                break
            if due > now:
                if due - now <= SPIN_S:
                    while self.clock() < due:          # the last stretch: a timed wait wakes late
                        pass
                    continue
                wait = min(due - now - SPIN_S, max(0.0, t_status + self.status_period_s - now), 0.1)
                try:
                    cmd = self.commands.get(timeout=wait) if wait > 0 else None
                except queue.Empty:
                    cmd = None
                self.quit |= cmd is not None and _command(self.player, cmd, self.log_line)
                continue
            m = self.player.pop()
            if m.encoding != "protobuf" or not m.schema:
                self._skipped += 1
                continue
            rid = rig_id(m.topic)
            if rid is not None and rid not in self.nodes:
                self.node(rid)
            self.publisher(m.topic, m.schema).put(m.data, attachment=self.reach.sent.add(m))
            self.out.unheard += not self.reach.matched
            self._bytes += len(m.data)
            if not self.opts.max_speed:
                self.lags.append(self.clock() - self.player.due(m))
            if m.schema == "rig.v1.Speed":
                with contextlib.suppress(*wire.DECODE_ERRORS):    # the log's bytes go out as they are
                    self.rpm = pb.Speed.FromString(m.data).rpm

    def messages(self):
        """The log's messages of the replay's window, read ahead on a thread."""
        return prefetch(lambda: self.log.messages(keep=self.keep, start_ns=self.start_ns, end_ns=self.end_ns))

    def node(self, rid: str) -> _Node:
        """What the replay declares for rig ``rid`` (once)."""
        n = self.nodes.get(rid)
        if n is None:
            meta = self.meta if self.meta.get("rig_id") == rid else None
            n = self.nodes[rid] = _Node(self.session, rid, meta, self.commands)
        return n

    def publisher(self, topic: str, schema: str):
        """The publisher of ``topic`` (once), watched for its subscribers."""
        p = self.pubs.get(topic)
        if p is None:
            p = self.pubs[topic] = bus.data_publisher(self.session, topic, schema, express=self.express)
            self.reach.watch(topic, p)
        return p

    def status(self, state: str, message: str = "") -> None:
        for n in self.nodes.values():
            st = pb.RigStatus(node="replay", state=state, wall_ns=time.time_ns(),
                              sim_ns=int(round(self.player.position_s * 1e9)),
                              lag_s=self.lags[-1] if self.lags else 0.0, blocks=self.player.released, rpm=self.rpm,
                              speed_factor=0.0 if self.opts.max_speed else self.player.rate, sequence=n.seq,
                              message=message)
            n.seq += 1
            self.publisher(wire.topic(n.rid, "status"), "rig.v1.RigStatus").put(st.SerializeToString())
        if self.on_status is not None:
            self.on_status(self.player, state)

    def blocked(self) -> str:
        """Why the replay must wait now, '' when it may go on."""
        self.reach.poll(self.log_line)
        if self.reach.uplink.cut_off:
            return "cut off from the router"
        if self.reach.matched:
            self.alone_since = None
            return ""
        now = self.clock()
        if self.alone_since is None:
            self.alone_since, self.told = now, False
        if now - self.alone_since < self.wait_subscribers_s:
            return "no subscriber"
        if not self.told:
            self.told = True
            self.log_line(f"replay: no subscriber for {self.wait_subscribers_s:g} s; going on (what reaches nobody is counted)")
        return ""

    def hold(self, why: str) -> None:
        """Wait while the replay reaches nobody (commands still apply), then catch up."""
        t0, playing = self.clock(), not self.player.paused
        self.player.pause()
        self.log_line(f"replay: {why} at t = {self.player.position_s:.2f} s; waiting")
        self.status("waiting", why)
        t_st = self.clock()
        while (why := self.blocked()) and not (self.stop.is_set() or self.quit):
            try:
                cmd = self.commands.get(timeout=0.05)
            except queue.Empty:
                cmd = None
            self.quit |= cmd is not None and _command(self.player, cmd, self.log_line)
            if self.clock() - t_st >= self.status_period_s:
                t_st = self.clock()
                self.status("waiting", why)
        self.out.waits.append(self.clock() - t0)
        if self.stop.is_set() or self.quit:
            return
        again = self.catch_up()
        if playing:
            self.player.resume()
        self.log_line(f"replay: going on after {self.out.waits[-1]:.1f} s of waiting{again}")

    def catch_up(self) -> str:
        """Ask the recorders of the start what they have of ours; send again what they lack."""
        if not self.reach.recorders:
            return ""
        answers: dict[str, dict] = {}
        t_end = self.clock() + bus.REJOIN_S            # time for them to reconnect too
        while not answers.keys() >= self.reach.recorders.keys() and self.clock() < t_end and not self.stop.is_set():
            answers.update(received(self.session))
            time.sleep(0.0 if answers.keys() >= self.reach.recorders.keys() else 0.1)
        starts, lost = [], 0
        for r, got in self.reach.got(answers).items():
            start, gone = self.reach.sent.lacking(got, answers[r]["keys"])
            starts.append(start)
            lost += gone
        silent = len(self.reach.recorders) - len(starts)
        again = list(self.reach.sent.kept)[min(starts):] if starts else []
        for m, _, mark in again:
            self.publisher(m.topic, m.schema).put(m.data, attachment=mark)
        self.out.resent += len(again)
        self.out.lost += lost
        return (f"; sent again the {len(again)} messages the recorders lacked"
                + (f", {lost} no longer kept are lost" if lost else "")
                + (f"; {silent} recorder(s) did not answer" if silent else ""))

    def confirm(self) -> None:
        """At the end: wait until the recorders of the start have everything (a wait for
        the link meanwhile catches up), or have not progressed for ``REJOIN_S``."""
        if not self.reach.recorders:
            return
        best, t_progress = None, self.clock()
        while not (self.stop.is_set() or self.quit):
            if why := self.blocked():
                self.hold(why)
                best = None                       # what it had before the wait says nothing now
                continue
            answers = received(self.session)
            got = self.reach.got(answers)
            short = sum(self.reach.sent.short(g, answers[r]["keys"]) for r, g in got.items())
            silent = len(self.reach.recorders) - len(got)
            if short == silent == 0:
                return
            if best is None or (short, silent) < best:
                best, t_progress = (short, silent), self.clock()
            elif self.clock() - t_progress > bus.REJOIN_S:
                self.out.unconfirmed = short
                self.log_line(f"replay: after {bus.REJOIN_S:g} s the recorders still lack {short} messages"
                         + (f" and {silent} did not answer" if silent else "") + "; giving up")
                return
            time.sleep(0.1)



def waits_note(s: ReplaySummary) -> str:
    """What the waits and the catching up came to, for the last status and the summary."""
    if not (s.waits or s.unheard or s.unconfirmed):
        return ""
    parts = [f"waited {sum(s.waits):.1f} s ({len(s.waits)}x)"] if s.waits else []
    parts += [f"sent {s.resent} again"] if s.resent else []
    parts += [f"{n} {what}" for n, what in ((s.lost, "lost (no longer kept)"), (s.unheard, "reached nobody"),
                                            (s.unconfirmed, "not confirmed by the recorders")) if n]
    return "; " + ", ".join(parts)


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
