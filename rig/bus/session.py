"""Zenoh sessions, publishers, subscribers and queries (the bus room imports zenoh; no other room does).

Default setup (docs/design.md): a peer session on ``tcp/127.0.0.1:7447``, listening there when
the port is free and connecting to it otherwise (with ``listen``: listening there or
failing), multicast scouting off, every other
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
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from rig.config import is_loopback
from rig.errors import InputError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
# zenoh's own default waits 1 s, then 2 s, then every 4 s between attempts: a router back
# after 5 s of outage is joined up to 4 s later. Ours: 0.1 s, 0.2 s, then every 0.5 s, so a
# node is back within 0.5 s of the router (a refused loopback connect every 0.5 s is cheap).
RECONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
# How long a node whose liveliness token went (its link dropped, or ours did) has to come
# back before it counts as gone: nodes retry on their own period (ours 0.5 s, zenoh's
# default up to 4 s), with room to spare. A killed node is declared gone this much later.
REJOIN_S = 5.0
# A link is closed after the lease the other side announced with nothing from it: 3 s,
# not zenoh's 10 s, so a frozen router is noticed before its stalled link swallows much
# (the reasoning and the figures: docs/telemetry.md, "Link lease").
LEASE_MS = 3000
KEEP_ALIVE = 4          # zenoh's default: a keep-alive every 0.75 s on an idle link
# The largest message a session takes from a link (zenoh's default is 1 GiB): the rig's
# largest is its meta answer (~20 kB), a block is ~4 kB. A bigger one is dropped by zenoh.
MAX_MESSAGE_BYTES = 16 << 20
# What one Inbox may hold waiting, besides its item count: 64 MB is ~16 000 blocks
INBOX_BYTES = 64 << 20


class BusError(InputError):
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
                 endpoint: str | None = None, listen: bool = False) -> zenoh.Session:
    """Open a session: the user's config file, else listen on ``endpoint`` or connect to it.
    ``listen``: listen there or fail (BusError naming the endpoint), never join whoever
    holds the port (a port picked free and taken meanwhile would join another network).
    A config file's listen endpoints fail when taken anyway. A session that listens beyond
    loopback says so on stderr, once."""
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
    except zenoh.ZError as e:
        if listen:
            why = _why(e)
            why = "the port is taken (another node or program listens there)" if "in use" in why else why
            raise BusError(f"zenoh: cannot listen on {endpoint}: {why}; bus.listen (--listen) "
                           f"says not to join it") from None
        # someone listens there already: join them
    c = _base_config()
    c.insert_json5("listen/endpoints", json.dumps([_any_port(endpoint)]))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    try:
        return zenoh.open(c)
    except zenoh.ZError as e:
        raise BusError(f"zenoh: cannot open a session on {endpoint}: {_why(e)}") from None


def node_session(cfg: dict, zenoh_config: str | Path | None) -> zenoh.Session:
    """A node's session: the ``zenoh_config`` file if given, else the rig config's ``[bus]``
    (``endpoint``, ``listen``)."""
    return open_session(zenoh_config, endpoint=cfg["bus"]["endpoint"], listen=cfg["bus"]["listen"])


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
    ``**`` any number, as a subscriber would match). InputError when
    ``key_expr`` is not a key expression."""
    try:
        ke = zenoh.KeyExpr(key_expr)
    except zenoh.ZError as e:
        why = _why(e)
        raise InputError(f"'{key_expr}' is not a zenoh key expression ({why})") from None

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
