"""Zenoh plumbing: the only module of the project that imports zenoh.

Default setup (docs/design.md): a peer session on ``tcp/127.0.0.1:7447``, listening there when
the port is free and connecting to it otherwise, multicast scouting off, every other
listener on loopback too, so nodes started in any order on one machine find each other
and nothing is reachable from outside. ``--zenoh-config FILE`` (JSON5) replaces all of it.
Data publishers are reliable with congestion control BLOCK: the default (DROP) would lose
samples under load without a word. Zenoh's shared-memory transport is off for the same
reason (``_base_config``).

Reconnection: zenoh retries a lost link to its ``connect`` endpoints forever (client and
peer alike); ``RECONNECT_RETRY`` makes it retry quickly, also in a user's file that sets
no ``connect/retry``. Samples published while a node is cut off go nowhere: the sequence
numbers show the gap to every subscriber, ``Uplink`` (fed by ``RouterLinks``) tells the
node itself.

A link that stalls without closing (a frozen router, a pulled cable) is closed by zenoh
when its lease runs out (``LEASE_MS``); until then what is published waits in the
socket and is lost with it. ``Sender`` keeps a paced publisher going meanwhile.
"""

from __future__ import annotations

import collections
import json
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from .config import is_loopback

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
# zenoh's own default waits 1 s, then 2 s, then every 4 s between attempts: a router back
# after 5 s of outage is joined up to 4 s later. Ours: 0.1 s, 0.2 s, then every 0.5 s, so a
# node is back within 0.5 s of the router (a refused loopback connect every 0.5 s is cheap).
RECONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
# How long a node whose liveliness token went (its link dropped, or ours did) has to come
# back before it counts as gone: nodes retry on their own period (ours 0.5 s, zenoh's
# default up to 4 s), with room to spare. A killed node is declared gone this much later.
REJOIN_S = 5.0
# A link is closed when nothing came from the other side for the lease the other side
# announced (transport/link/tx/lease); idle, each side sends a keep-alive every lease /
# keep_alive. zenoh's default is 10 s: a frozen router goes unnoticed that long, and the
# rig's blocks written into the stalled link meanwhile (~2.6 MB at 25.6 kHz, which the
# sockets hold without a word) are lost when it closes. Ours: 3 s, 40x the longest pause
# measured in a node (the recorder's GC, before gc.freeze, up to 70 ms; the soak's p99
# publish lag 79 ms). A stalled link whose sockets fill before its lease ends (~20 MB
# here, in 1-2 s at 10-20 MB/s) holds a BLOCK put, and stays open, until zenoh's
# wait_before_close (transport/link/tx/queue/congestion_control/block: 5 s) ends both; that
# one is left at its default, since for a link that is alive but whose consumer takes
# nothing for that long it drops the sample without a word. The router announces its
# own lease: examples/zenoh set the same.
LEASE_MS = 3000
KEEP_ALIVE = 4          # zenoh's default: a keep-alive every 0.75 s on an idle link
# The largest message a session takes from a link (zenoh's default is 1 GiB): the rig's
# largest is its meta answer (~20 kB), a block is ~4 kB. A bigger one is dropped by zenoh.
MAX_MESSAGE_BYTES = 16 << 20
# What one Inbox may hold waiting, besides its item count: 64 MB is ~16 000 blocks
INBOX_BYTES = 64 << 20


class BusError(ValueError):
    """A zenoh configuration or connection problem, one line."""


def _why(e: Exception) -> str:
    """The first line of a zenoh error, without its Rust source path."""
    return str(e).splitlines()[0].split(" at /")[0].strip() if str(e) else type(e).__name__


def _base_config() -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    # zenoh's shared-memory transport (on by default since 1.x) carries a sample larger
    # than 3 kB between processes of one host as a reference into a 16 MB pool; when a
    # consumer falls behind for seconds (the recorder under rig replay --max), such
    # samples were lost although publishers BLOCK (bench/bench_zenoh_shm.py): off, so that
    # back-pressure reaches the publisher through the socket like any other sample
    c.insert_json5("transport/shared_memory/enabled", "false")
    c.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    c.insert_json5("transport/link/tx/keep_alive", str(KEEP_ALIVE))
    c.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
    return _with_retry(c)


def _with_retry(c: zenoh.Config) -> zenoh.Config:
    """``c`` with our reconnect period, unless it sets its own ``connect/retry``."""
    if json.loads(c.get_json("connect/retry")) is None:
        c.insert_json5("connect/retry", json.dumps(RECONNECT_RETRY))
    return c


def load_zenoh_config(path: str | Path) -> zenoh.Config:
    """A user's zenoh JSON5 file (router, several hosts, TLS, access control)."""
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise BusError(f"zenoh config '{path}': {e.strerror}") from None
    try:
        return _with_retry(zenoh.Config.from_json5(text))
    except Exception as e:  # zenoh raises ZError with a multi-line message
        raise BusError(f"zenoh config '{path}': {_why(e)}") from None


def lease_s(zenoh_config: str | Path | None = None) -> float:
    """The link lease (s) a node with this config announces (ours, or the file's)."""
    c = _base_config() if zenoh_config is None else load_zenoh_config(zenoh_config)
    return json.loads(c.get_json("transport/link/tx/lease")) / 1e3


def listens_beyond_loopback(c: zenoh.Config) -> list[str]:
    """The endpoints a session of config ``c`` listens on that other machines can reach
    (zenoh's own default for a peer or a router listens on every interface)."""
    mode = json.loads(c.get_json("mode") or '"peer"') or "peer"
    listen = json.loads(c.get_json("listen/endpoints"))
    if isinstance(listen, dict):
        listen = listen.get(mode) or []
    return [str(e) for e in listen or [] if not is_loopback(str(e))]


def _say_exposure(where: list[str], why: str) -> None:
    if where:
        print(f"zenoh: listening beyond this machine on {', '.join(where)} ({why}); anyone who reaches "
              f"it may publish and subscribe unless the router's access control says otherwise "
              f"(docs/telemetry.md, Security)", file=sys.stderr, flush=True)


def open_session(zenoh_config: str | Path | None = None, *,
                 endpoint: str | None = None) -> zenoh.Session:
    """Open a session: the user's config file, else listen on ``endpoint`` or connect to it.
    A session that listens beyond loopback says so on stderr, once."""
    if zenoh_config is not None:
        c = load_zenoh_config(zenoh_config)
        _say_exposure(listens_beyond_loopback(c), f"as {zenoh_config} says")
        try:
            return zenoh.open(c)
        except zenoh.ZError as e:
            raise BusError(f"zenoh config '{zenoh_config}': {_why(e)}") from None
    endpoint = endpoint or DEFAULT_ENDPOINT
    _say_exposure([] if is_loopback(endpoint) else [endpoint], "bus.endpoint")
    c = _base_config()
    c.insert_json5("listen/endpoints", json.dumps([endpoint]))
    try:
        return zenoh.open(c)
    except zenoh.ZError:
        pass  # someone listens there already: join them
    c = _base_config()
    c.insert_json5("listen/endpoints", json.dumps([_any_port(endpoint)]))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    try:
        return zenoh.open(c)
    except zenoh.ZError as e:
        raise BusError(f"zenoh: cannot open a session on {endpoint}: {_why(e)}") from None


def _any_port(endpoint: str) -> str:
    """The same host with port 0 (the OS picks), so a joining peer listens on loopback too."""
    head, _, _ = endpoint.rpartition(":")
    return f"{head}:0"


def encoding(schema: str) -> zenoh.Encoding:
    """``application/protobuf;<schema>``: the zenoh encoding that names the message type."""
    return zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(schema)


def schema_of(sample: zenoh.Sample) -> str | None:
    """The schema suffix of a sample's encoding, or None when it is not our protobuf."""
    enc = str(sample.encoding)
    prefix = "application/protobuf;"
    return enc[len(prefix):] if enc.startswith(prefix) else None


def data_publisher(session: zenoh.Session, key: str, schema: str, *, express: bool = True):
    """A reliable, blocking publisher for data that is recorded (nothing dropped). Express
    (default): each block leaves at once instead of waiting in zenoh's batch; without it
    zenoh batches small samples, for throughput (``rig replay --max``)."""
    return session.declare_publisher(key, encoding=encoding(schema),
                                     congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE, express=express)


def key_filter(key_expr: str) -> Callable[[str], bool]:
    """A predicate: does the zenoh key expression include this key? (``*`` one chunk,
    ``**`` any number, as a subscriber would match). ValueError "input: ..." when
    ``key_expr`` is not a key expression."""
    try:
        ke = zenoh.KeyExpr(key_expr)
    except zenoh.ZError as e:
        why = _why(e)
        raise ValueError(f"input: '{key_expr}' is not a zenoh key expression ({why})") from None

    def keep(key: str) -> bool:
        try:
            return ke.includes(zenoh.KeyExpr(key))
        except zenoh.ZError:
            return False

    return keep


def listen(session: zenoh.Session, key_expr: str, on_sample: Callable[[str, bytes], None]):
    """A subscriber calling ``on_sample(key, payload)`` on zenoh's thread (for control keys:
    small, rare samples; data goes through ``Inbox``)."""
    return session.declare_subscriber(
        key_expr, lambda s: on_sample(str(s.key_expr), s.payload.to_bytes()))


def put(session: zenoh.Session, key: str, payload: bytes | str) -> None:
    """One sample on ``key`` (a control command, say)."""
    session.put(key, payload.encode() if isinstance(payload, str) else payload)


def wait_for_subscribers(publisher, timeout_s: float) -> bool:
    """Block until someone subscribes to the publisher's key (or the timeout passes)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if publisher.matching_status.matching:
            return True
        time.sleep(0.02)
    return publisher.matching_status.matching


class Inbox:
    """A subscriber whose samples wait in a bounded queue: when the consumer falls behind,
    zenoh's thread waits (back-pressure through BLOCK publishers), nothing is dropped.

    ``drop_when_full=True`` is for consumers that must never slow the rig down (the
    viewer): a sample that finds the queue full is dropped and counted in ``dropped``.
    Full means ``maxsize`` items or ``max_bytes`` of payload waiting, whichever comes first
    (a publisher of large messages cannot make it hold more than ``max_bytes``); the bytes
    are counted in and out by the one thread on each side, so no lock is taken.

    The queue is a deque and two events, not a ``queue.Queue``: at ``rig replay --max``
    ~30 k samples a second pass through here, and ``get_batch`` takes all that waits at
    once. The deque's append and popleft are atomic; each side sets a flag before it
    re-checks the deque and sleeps, and the other side wakes it only when that flag is up,
    so no wake-up is lost and none is paid for while both are busy.
    """

    def __init__(self, session: zenoh.Session, key_expr: str, maxsize: int = 4096, *,
                 drop_when_full: bool = False, max_bytes: int = INBOX_BYTES):
        self.maxsize, self.max_bytes = maxsize, max_bytes
        self.dropped = 0
        self._bytes_in = self._bytes_out = 0     # written by zenoh's thread / by the consumer
        self._items: collections.deque = collections.deque()
        self._drop = drop_when_full
        self._closed = threading.Event()
        self._ready = threading.Event()          # set by the producer for a waiting consumer
        self._room = threading.Event()           # set by the consumer for a waiting producer
        self._consumer_waits = False
        self._producer_waits = False
        self._sub = session.declare_subscriber(key_expr, self._put)

    def _put(self, sample: zenoh.Sample) -> None:
        att = sample.attachment
        item = (str(sample.key_expr), schema_of(sample), sample.payload.to_bytes(), time.time_ns(),
                None if att is None else att.to_bytes())
        items = self._items
        if self._full():
            if self._drop:
                self.dropped += 1
                return
            # wait for room (back-pressure), but not past close(): a consumer that has
            # stopped reading must not leave zenoh's thread blocked forever
            while self._full():
                if self._closed.is_set():
                    return
                self._room.clear()
                self._producer_waits = True
                if self._full():
                    self._room.wait(0.1)
                self._producer_waits = False
        self._bytes_in += len(item[2])
        items.append(item)
        if self._consumer_waits:
            self._ready.set()

    def _full(self) -> bool:
        n = len(self._items)
        return n >= self.maxsize or (n > 0 and self.queued_bytes >= self.max_bytes)

    @property
    def queued_bytes(self) -> int:
        """Payload bytes waiting (an item taken is counted out when taken)."""
        return self._bytes_in - self._bytes_out

    def _wait(self, timeout_s: float) -> bool:
        """Wait until something is queued (or the timeout passes); True when it is."""
        items = self._items
        if items:
            return True
        if timeout_s <= 0:
            return False
        self._ready.clear()
        self._consumer_waits = True
        if not items:
            self._ready.wait(timeout_s)
        self._consumer_waits = False
        return bool(items)

    def _taken(self) -> None:
        if self._producer_waits:
            self._room.set()

    def get(self, timeout_s: float):
        """(key, schema, payload, receive time ns, attachment or None), or None after the timeout."""
        if not self._wait(timeout_s):
            return None
        item = self._items.popleft()
        self._bytes_out += len(item[2])
        self._taken()
        return item

    def get_batch(self, timeout_s: float, max_items: int = 1024) -> list:
        """Every item waiting (up to ``max_items``), in order; [] after the timeout."""
        if not self._wait(timeout_s):
            return []
        items = self._items
        pop = items.popleft
        out = [pop() for _ in range(min(len(items), max_items))]
        self._bytes_out += sum(len(it[2]) for it in out)
        self._taken()
        return out

    def qsize(self) -> int:
        return len(self._items)

    def close(self) -> None:
        self._closed.set()
        self._room.set()
        self._sub.undeclare()


def serve(session: zenoh.Session, key: str, answer: Callable[[], bytes], schema: str = "application/json"):
    """A queryable on ``key`` that replies with ``answer()`` (JSON text by default)."""
    enc = zenoh.Encoding.APPLICATION_JSON if schema == "application/json" else encoding(schema)

    def on_query(query: zenoh.Query) -> None:
        query.reply(key, answer(), encoding=enc)

    return session.declare_queryable(key, on_query)


def serve_later(session: zenoh.Session, key: str) -> tuple[object, collections.deque]:
    """A queryable on ``key`` whose queries wait in the deque returned beside it, for the
    owner's loop to ``answer`` when it can say something true (not on zenoh's thread)."""
    asks: collections.deque = collections.deque()
    return session.declare_queryable(key, asks.append), asks


def answer(query: zenoh.Query, key: str, payload: bytes) -> None:
    """Reply to a query kept by ``serve_later`` with JSON text, and finish it."""
    try:
        query.reply(key, payload, encoding=zenoh.Encoding.APPLICATION_JSON)
    except zenoh.ZError:
        pass                                  # the querier gave up (its timeout) or went
    query.drop()


def query(session: zenoh.Session, key: str, timeout_s: float = 2.0) -> bytes | None:
    """The first reply to a query on ``key``, or None."""
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
    return None


def query_all(session: zenoh.Session, key_expr: str, timeout_s: float = 2.0) -> list[bytes]:
    """Every reply to a query on ``key_expr`` within the timeout."""
    return [r.ok.payload.to_bytes() for r in session.get(key_expr, timeout=timeout_s) if r.ok is not None]


def token(session: zenoh.Session, key: str):
    """A liveliness token: it disappears from the network when this node dies."""
    return session.liveliness().declare_token(key)


def watch_liveliness(session: zenoh.Session, key_expr: str,
                     on_change: Callable[[str, bool], None]):
    """Call ``on_change(key, alive)`` for tokens appearing (with history) and vanishing."""

    def cb(sample: zenoh.Sample) -> None:
        on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    return session.liveliness().declare_subscriber(key_expr, cb, history=True)


class RouterLinks:
    """This session's links to routers as zenoh reports them opening and closing (its
    transport events), each change kept with when it happened. Polling the router count
    instead misses an outage that ends between two polls, or while the poller is held up
    (seen: a rig whose count never read 0 through a 1.5 s link cut). ``clock`` in seconds."""

    def __init__(self, session: zenoh.Session, clock: Callable[[], float] = time.monotonic):
        self._clock, self._lock = clock, threading.Lock()
        self._open: set[str] = set()
        self._changes: list[tuple[float, int]] = []
        # the links open now read here, not as the listener's history: that comes later, on
        # zenoh's thread, and the count would read 0 until then
        self._listener = session.info.declare_transport_events_listener(self._on_event)
        with self._lock:
            self._open |= {str(t.zid) for t in session.info.transports() if t.whatami == zenoh.WhatAmI.ROUTER}
            if self._open:
                self._changes.append((self._clock(), len(self._open)))

    def _on_event(self, event: zenoh.TransportEvent) -> None:
        if event.transport.whatami != zenoh.WhatAmI.ROUTER:
            return
        zid = str(event.transport.zid)
        with self._lock:
            (self._open.add if event.kind == zenoh.SampleKind.PUT else self._open.discard)(zid)
            self._changes.append((self._clock(), len(self._open)))

    @property
    def count(self) -> int:
        """How many routers this session has a link to now (0 for a peer without one)."""
        with self._lock:
            return len(self._open)

    def changes(self) -> list[tuple[float, int]]:
        """Since the last call, in order: (when, the router count after the change)."""
        with self._lock:
            out, self._changes = self._changes, []
        return out

    def close(self) -> None:
        self._listener.undeclare()


@dataclass
class Uplink:
    """Is this node cut off from its router, and have the nodes it listens to left? Pure:
    fed the router count, their liveliness and a clock (s). A node that never had a router
    (the default peers) is never cut off."""
    had_router: bool = False
    lost_at: float | None = None          # when the last router went, while cut off
    back_at: float = -math.inf            # when a router came back last
    outages: list[float] = field(default_factory=list)   # durations of past outages (s)
    left_at: float | None = None          # since when none of the watched nodes is alive

    @property
    def cut_off(self) -> bool:
        return self.lost_at is not None

    def settled(self, now: float, rejoin_s: float = REJOIN_S) -> bool:
        """Connected, and for ``rejoin_s`` since the last reconnection: a node whose token
        is missing now has gone, it is not still reconnecting (nor are we cut off)."""
        return not self.cut_off and now - self.back_at >= rejoin_s

    def left(self, alive: list[bool], now: float, rejoin_s: float = REJOIN_S) -> bool:
        """Have the watched nodes (``alive``: their tokens, once seen) left for good? None
        alive for ``rejoin_s`` (a dropped link is back by then) while we were ``settled``."""
        if not alive or any(alive):
            self.left_at = None
            return False
        self.left_at = now if self.left_at is None else self.left_at
        return now - self.left_at >= rejoin_s and self.settled(now, rejoin_s)

    def update(self, n_routers: int, now: float) -> str | None:
        """Note the router count; return "lost" or "back" when that changed, else None."""
        if n_routers and self.lost_at is not None:
            self.outages.append(now - self.lost_at)
            self.lost_at, self.back_at = None, now
            return "back"
        if n_routers:
            self.had_router = True
        elif self.had_router and self.lost_at is None:
            self.lost_at = now
            return "lost"
        return None


class Sender:
    """Puts on a thread of its own, so that a put that blocks (a stalled link whose queue
    is full: zenoh holds a BLOCK put until there is room or the link closes) never holds up
    a paced caller. ``send`` hands a batch of (publisher, payload) and waits up to ``wait_s``
    for it to leave (so that, normally, the caller's next computation does not compete with
    the puts for the GIL); batches handed meanwhile queue behind it, and once the oldest one has
    waited ``hold_s`` new ones are refused (``send`` returns False, the caller counts them)."""

    def __init__(self, *, wait_s: float, hold_s: float, clock: Callable[[], float] = time.monotonic):
        self.wait_s, self.hold_s, self._clock = wait_s, hold_s, clock
        self._queue: collections.deque = collections.deque()      # (handed at, batch)
        self._cv = threading.Condition()
        self._handed = self._done = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="bus-sender", daemon=True)
        self._thread.start()

    def stuck_s(self) -> float:
        """How long the oldest batch not yet sent has waited (0 when none waits)."""
        with self._cv:
            return self._clock() - self._queue[0][0] if self._queue else 0.0

    def send(self, batch: list) -> bool:
        """Hand ``batch``; False when refused (the link took nothing for ``hold_s``)."""
        with self._cv:
            now = self._clock()
            if self._queue and now - self._queue[0][0] > self.hold_s:
                return False
            self._queue.append((now, batch))
            self._handed += 1
            mine = self._handed
            self._cv.notify_all()
            if len(self._queue) == 1:         # behind a stuck batch, waiting would only cost the pace
                self._cv.wait_for(lambda: self._done >= mine, self.wait_s)
        return True

    def flush(self, timeout_s: float) -> bool:
        """Wait until everything handed has left (up to ``timeout_s``); True when it has."""
        with self._cv:
            return self._cv.wait_for(lambda: self._done >= self._handed, timeout_s)

    def close(self, timeout_s: float = 1.0) -> None:
        """Send what is queued (up to ``timeout_s``), then stop the thread (never waits
        longer: a put stuck in a stalled link is left to zenoh)."""
        self.flush(timeout_s)
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join(0.1)

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._queue or self._closed)
                if not self._queue:
                    return
                _, batch = self._queue[0]
            for pub, payload in batch:
                try:
                    pub.put(payload)
                except zenoh.ZError:
                    pass                      # undeclared or closed meanwhile: nowhere to go
            with self._cv:
                self._queue.popleft()
                self._done += 1
                self._cv.notify_all()


# Python hands the GIL to a waiting thread every 5 ms by default; zenoh's callback thread
# (stamping a message's arrival) and a paced sender (due now) waited that long behind a
# decoding or computing thread: the 1x replay's p99 was 6-11 ms on a loaded machine (3 of 4
# runs), 0 of 6 at 0.5 ms.
GIL_SWITCH_S = 0.0005


def quick_gil_handoff(interval_s: float = GIL_SWITCH_S) -> Callable[[], None]:
    """Shorten the interpreter's GIL switch interval to ``interval_s`` (never lengthen it);
    returns the function that restores it (call it in a ``finally``)."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(min(before, interval_s))
    return lambda: sys.setswitchinterval(before)


class StopFlag:
    """Set from a signal handler or another thread; waited on by loops."""

    def __init__(self):
        self._ev = threading.Event()
        self.reason = ""

    def set(self, reason: str = "") -> None:
        self.reason = self.reason or reason
        self._ev.set()

    def is_set(self) -> bool:
        return self._ev.is_set()

    def wait(self, timeout_s: float) -> bool:
        return self._ev.wait(timeout_s)
