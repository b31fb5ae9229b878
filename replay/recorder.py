"""The recorder node: zenoh samples on ``rig/**`` → MCAP, nothing lost and gaps said.

This module is the recorder on the bus; what it keeps goes to ``replay.recording`` (the
file, the snapshots, the account of gaps). ``record`` is the process loop: it subscribes,
fetches each rig's ``meta`` for the file's metadata records, admits every message (ours,
one source per topic, a replay's in its order) and hands it to the recording, and finishes
the file when asked (SIGINT/SIGTERM), when the publishers it saw report ``finished``, or
when they vanish from the network (liveliness) — and says which.

A publisher's token also vanishes when its link drops, or the recorder's, or the router
restarts: the recorder keeps its file open while cut off itself and gives vanished
publishers ``rig.bus.REJOIN_S`` to reappear before it says they left (``bus.Uplink``).
The blocks lost meanwhile are reported per topic, in messages and (sample blocks)
samples, from the sequence numbers and sample times.

Publishers are the nodes ``rig`` and ``replay`` (liveliness ``rig/<id>/node/<node>``);
each is done when a ``RigStatus`` from that node (its ``node`` field) says ``finished``.
A replay republishes the recorded rig's own status, "finished" included: that one is
the rig's (``node = "rig"``), not the replay's, so it does not end the recording. The
replay node's own status is not written to the file: a recording of a replay holds the
log's messages and nothing else (and replaying it again cannot stop a recorder early).

The bus is untrusted: a rig's ``meta`` is asked on a thread of its own (``MetaFetcher``),
so rig ids that nobody answers for cannot stall the recording, and at most ``MAX_RIGS``
rigs are asked and ``MAX_TOPICS`` topics recorded (a flood of new keys is counted as
skipped, not kept).

The recorder answers queries on ``rig/<id>/recorder/received`` (``RECEIVED_KEY``) with how
many messages it has received per topic, once everything that arrived before the query is
taken from its inbox: a replay cut off from it asks, and sends again exactly what the
recorder lacks (``replay.replayer``). It counts a replay's messages in the replay's order
(``ReplayOrder``), so that what it has is a prefix of what was sent even when a router
delivered some after the ones it lost.
"""

from __future__ import annotations

import gc
import json
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rig import bus
from rig.bus import wire

from replay.recording import RecordSummary, Recording
from replay.snapshot import alarm_reason

RECEIVED_KEY = "rig/{rid}/recorder/received"
MAX_RIGS = 64            # rigs whose meta is asked for
MAX_TOPICS = 10_000      # topics recorded (a rig has ~12)


class SourceGuard:
    """One source per topic. Two publishers under one rig id (a second ``rig run`` or a
    replay beside the live rig) would interleave their blocks under the same keys: the
    first source heard on a topic keeps it, another one's messages are skipped (counted)
    until the keeper has been silent for ``quiet_s`` (a publisher restarted, or a new run
    after it). Sources as ``wire.source_of`` names them. Pure: a clock (s) is passed in."""

    def __init__(self, quiet_s: float = bus.REJOIN_S):
        self.quiet_s = quiet_s
        self.skipped = 0
        self._keeper: dict[str, list] = {}         # topic → [source, last heard]

    def admit(self, topic: str, source: bytes, now: float) -> tuple[bool, bool]:
        """(write it, the topic changed hands: its sequence starts afresh)."""
        k = self._keeper.get(topic)
        if k is None or k[0] == source:
            self._keeper[topic] = [source, now]
            return True, False
        if now - k[1] >= self.quiet_s:
            self._keeper[topic] = [source, now]
            return True, True
        self.skipped += 1
        return False, False


# How long a replay's messages that came after a hole in its order wait for the replay to
# send the hole again (it does once it is back on the router and has asked what we have,
# within rig.bus.REJOIN_S), and how much of them is held; past either they are written
# with the hole, which the sequence numbers then report as a gap.
HOLD_S = 2 * bus.REJOIN_S
HOLD_BYTES = 64_000_000


class ReplayOrder:
    """A replay's messages back in the replay's order, so that what it sends again after a
    cut lands where it belongs. A router that was frozen can deliver messages it held after
    the ones it lost (seen: 21 missing in the middle of each topic); what the recorder has
    is then no prefix of what was sent, and the replay, told how many it has, would send
    again from too late. Each replayed message carries its number in the replay's order of
    its rig and on its topic (``wire.replay_number``). A recorder that takes every topic
    of the rigs it records orders each rig's messages as one stream (``by_rig``: the file
    then keeps the log's order across topics too); one that takes some topics, each topic
    on its own. Messages after a hole in their stream wait for it (up to ``hold_s``,
    ``max_bytes`` in all); copies of messages already taken are dropped and counted.
    Pure: items in, the items to write now out, with a clock (s)."""

    def __init__(self, by_rig: bool, hold_s: float = HOLD_S, max_bytes: int = HOLD_BYTES):
        self.by_rig, self.hold_s, self.max_bytes = by_rig, hold_s, max_bytes
        self.copies = 0                       # messages that came twice (dropped)
        self.given_up = 0                     # holes not filled in time (written past)
        self._next: dict[tuple, int] = {}                 # stream → the number due next
        self._early: dict[tuple, dict[int, tuple]] = {}   # stream → number → item, after a hole
        self._since: dict[tuple, float] = {}              # stream → since when it waits for a hole
        self._streams: dict[tuple, tuple] = {}            # (replay, topic) → its stream
        self._bytes = 0

    def take(self, replay: bytes, order: int, number: int, item: tuple, now: float) -> list[tuple]:
        """``item`` (topic ``item[0]``, payload ``item[2]``), the replay's ``order``-th message
        of its rig and ``number``-th on its topic: what may be written now, in order."""
        stream = self._streams.get((replay, item[0]))
        if stream is None:                        # by rig: rig/<id>/... in the replay's order of rig <id>
            topic = item[0]
            rig = topic.split("/")[1] if self.by_rig and topic.startswith("rig/") else topic
            stream = self._streams[(replay, topic)] = (replay, rig)
        n = order if self.by_rig else number
        due = self._next.get(stream)
        if due == n and stream not in self._early:    # the usual case: next in order, nothing waits
            self._next[stream] = n + 1
            return [item]
        early = self._early.get(stream, {})
        if due is None:                           # its first here: it starts the stream
            self._next[stream] = n + 1
            return [item]
        if n < due or n in early:
            self.copies += 1
            return []
        if n > due:
            self._early.setdefault(stream, {})[n] = item
            self._since.setdefault(stream, now)
            self._bytes += len(item[2])
            return self.release_all() if self._bytes > self.max_bytes else []
        out = [item]
        n += 1
        while n in early:
            out.append(early.pop(n))
            self._bytes -= len(out[-1][2])
            n += 1
        self._next[stream] = n
        if early:
            self._since[stream] = now             # a later hole: waited on from now
        else:
            self._early.pop(stream, None)
            self._since.pop(stream, None)
        return out

    def due(self, now: float) -> list[tuple]:
        """What waited ``hold_s`` for its hole: written past it, in order."""
        return [it for st, t in list(self._since.items()) if now - t >= self.hold_s for it in self._give_up(st)]

    def release_all(self) -> list[tuple]:
        """Everything waiting, past its holes (at the end, or when too much waits)."""
        return [it for st in list(self._early) for it in self._give_up(st)]

    @property
    def waiting(self) -> int:
        return sum(map(len, self._early.values()))

    def _give_up(self, stream: tuple) -> list[tuple]:
        early = self._early.pop(stream, {})
        self._since.pop(stream, None)
        if not early:
            return []
        self.given_up += 1
        self._next[stream] = max(early) + 1
        out = [early[n] for n in sorted(early)]
        self._bytes -= sum(len(it[2]) for it in out)
        return out


class MetaFetcher:
    """Each rig's ``meta``, asked once per rig on a thread of its own (a query waits up to
    2 s for an answer that may never come); the records come back through ``ready()``."""

    def __init__(self, session, log, max_rigs: int = MAX_RIGS):
        self._session, self._log, self.max_rigs = session, log, max_rigs
        self._todo: queue.Queue = queue.Queue()
        self._done: queue.Queue = queue.Queue()
        self.asked: set[str] = set()
        self._thread = threading.Thread(target=self._run, name="meta", daemon=True)
        self._thread.start()

    def ask(self, rig: str) -> None:
        if rig in self.asked:
            return
        if len(self.asked) >= self.max_rigs:
            if len(self.asked) == self.max_rigs:
                self._log(f"record: more than {self.max_rigs} rig ids on the bus; no meta asked for the others")
                self.asked.add("")                     # said once
            return
        self.asked.add(rig)
        self._todo.put(rig)

    def ready(self) -> list[tuple[str, dict[str, str]]]:
        out = []
        while not self._done.empty():
            out.append(self._done.get_nowait())
        return out

    def close(self, timeout_s: float = 2.5) -> list[tuple[str, dict[str, str]]]:
        """Let a query under way finish (up to ``timeout_s``); what came back meanwhile."""
        self._todo.put(None)
        self._thread.join(timeout_s)
        return self.ready()

    def _run(self) -> None:
        while (rig := self._todo.get()) is not None:
            rec = _fetch_meta(self._session, rig, self._log)
            if rec is not None:
                self._done.put(rec)


def rig_id_of(key_expr: str) -> str:
    """The rig id of ``rig/<id>/**`` when literal, else "any"."""
    parts = key_expr.split("/")
    return parts[1] if len(parts) > 1 and parts[0] == "rig" and "*" not in parts[1] else "any"


def record(session, out: Path, **kw) -> RecordSummary:
    """Record until ``stop`` is set or the publishers are gone (``Recorder``'s keywords);
    the file is always finished."""
    return Recorder(session, out, **kw).run()


class Recorder:
    """The recorder node: ``run`` records until ``stop`` is set or the publishers are gone,
    and always finishes the file.

    With ``snapshot_before_s``/``snapshot_after_s`` the recorder also keeps that much in
    memory and writes a snapshot file per trigger (``replay.snapshot``): a put on
    ``rig/<id>/control/snapshot`` (payload: the reason), a diagnostic report on
    ``rig/<id>/diag/**`` that says detected (``snapshot.alarm_reason``), or an item
    ``(t_ns, reason)`` put on ``triggers`` (the keyboard, a test). ``continuous=False``
    writes the snapshots only."""

    def __init__(self, session, out: Path, *, key_expr: str = "rig/**", stop: bus.StopFlag,
                 split_bytes: int | None = None, split_s: float | None = None, flush_s: float = 1.0,
                 snapshot_before_s: float | None = None, snapshot_after_s: float | None = None,
                 continuous: bool = True, triggers: queue.Queue | None = None, log=print):
        self.session, self.key_expr, self.stop, self.log = session, key_expr, stop, log
        self.triggers = triggers if triggers is not None else queue.Queue()
        self.file = Recording(out, split_bytes=split_bytes, split_s=split_s, flush_s=flush_s,
                              snapshot_before_s=snapshot_before_s, snapshot_after_s=snapshot_after_s,
                              continuous=continuous, log=log)
        self.summary = self.file.summary
        self.guard = SourceGuard()
        self.said_second: set[tuple[str, bytes]] = set()   # (rig, source) already reported
        self.publishers: dict[str, bool] = {}      # liveliness key → alive
        self.finished: set[tuple[str, str]] = set()  # (rig id, node) whose own status said "finished"
        self.metas = MetaFetcher(self.session, self.log)
        self.rid = rig_id_of(self.key_expr)
        self.rig_keys = f"rig/{'*' if self.rid == 'any' else self.rid}"

        self.inbox = bus.Inbox(self.session, self.key_expr)
        self.watch = bus.watch_liveliness(self.session, "rig/*/node/*", self.on_live)
        self.listeners = [bus.listen(self.session, f"{self.rig_keys}/control/snapshot", self.on_control),
                          bus.listen(self.session, f"{self.rig_keys}/diag/**", self.on_diag)] if self.file.snapshots else []
        self.tok = bus.token(self.session, f"rig/{self.rid}/node/recorder")
        self.received: dict[str, int] = {}         # per topic: messages of the publishers (not control, not replay status)
        self.received_key = RECEIVED_KEY.format(rid=self.rid)
        self.asks_queryable, self.asks = bus.serve_later(self.session, self.received_key)
        self.me = {"id": str(self.session.zid()), "keys": self.key_expr}
        self.routes: dict[tuple[str, str | None], _Route | None] = {}
        self.uplink, self.links = bus.Uplink(), bus.RouterLinks(self.session)
        self.t_quiet = None
        # the heap of imports out of the collector's way: a full collection walking it held the
        # GIL for 20-70 ms here, and the receive times are taken under the GIL (bus.Inbox)
        gc.collect()
        gc.freeze()

        # every topic of each rig it records (not a few of them): a rig's replayed messages are one stream
        self.order = ReplayOrder(by_rig=self.key_expr in ("rig/**", "rig/*/**", f"rig/{self.rid}/**"))

    def run(self) -> RecordSummary:
        """Take the inbox in batches and write them until stopped; the summary."""
        restore_switch = bus.quick_gil_handoff()   # zenoh's thread stamps arrivals while this one writes
        try:
            while True:
                self.file.add_metadata(self.metas.ready())
                while self.file.snapshots and not self.triggers.empty():
                    self.file.trigger(*self.triggers.get_nowait())
                batch = self.inbox.get_batch(0.1)
                now = time.monotonic()              # after the wait: a token gone meanwhile is judged afresh
                if line := self.file.gaps_due(now):
                    self.log(line)
                for t_change, n_routers in self.links.changes():
                    change = self.uplink.update(n_routers, t_change)
                    if change == "lost":
                        self.log("record: cut off from the router; the file stays open, waiting for zenoh to reconnect")
                    elif change == "back":
                        self.log(f"record: back on the router after {self.uplink.outages[-1]:.1f} s")
                if late := self.order.due(now):
                    self.log(f"record: a replay did not send again within {self.order.hold_s:g} s what it lost; "
                        f"{len(late)} of its messages that waited for it are written past the hole")
                    if not self._write(late):
                        break
                if not batch:
                    while self.asks:                         # the inbox is empty: everything that came is counted
                        bus.answer(self.asks.popleft(), self.received_key, json.dumps({**self.me, "received": self.received}).encode())
                    self.file.idle(time.time_ns())
                    gone = self.uplink.left(list(self.publishers.values()), now)
                    done = bool(self.publishers) and all(_node_of(k) in self.finished for k in self.publishers)
                    if self.stop.is_set() or gone or done:
                        # drain what is still in flight, then finish
                        self.t_quiet = self.t_quiet or time.monotonic()
                        if self.stop.is_set() or time.monotonic() - self.t_quiet > 0.3:
                            self.summary.reason = self.stop.reason or ("publishers finished" if done else
                                                             "publishers left the network")
                            if rest := self.order.release_all():
                                self.log(f"record: {len(rest)} replayed messages still waited for what the replay "
                                    "lost before them; written past the hole")
                                self._write(rest)
                            break
                    continue
                self.t_quiet = None
                if not self._write(self.in_order(batch, now)):
                    break
        finally:
            restore_switch()
            try:
                self.file.add_metadata(self.metas.close())
            except OSError:
                pass                       # the file is beyond writing: the reason is said below
            self.file.close()
            self.inbox.close()
            self.asks_queryable.undeclare()
            self.watch.undeclare()
            for sub in self.listeners:
                sub.undeclare()
            self.tok.undeclare()
            self.links.close()
        self.file.account()
        self.summary.outages = list(self.uplink.outages)
        self.summary.copies = self.order.copies
        return self.summary

    def on_live(self, key: str, alive: bool) -> None:
        """A node's liveliness token came or went: the publishers' are watched."""
        node = key.rsplit("/", 1)[-1]
        if node in ("rig", "replay"):
            self.publishers[key] = alive

    def on_control(self, key: str, payload: bytes) -> None:
        """A snapshot trigger on the control key (its payload the reason)."""
        self.triggers.put((time.time_ns(), payload.decode("utf-8", "replace").strip() or f"trigger on {key}"))

    def on_diag(self, key: str, payload: bytes) -> None:
        """A diagnostic report that says detected triggers a snapshot."""
        reason = alarm_reason(key, payload)
        if reason is not None:
            self.triggers.put((time.time_ns(), reason))

    def in_order(self, batch: list, now: float) -> list:
        """The batch with replayed messages put in their replay's order (some wait)."""
        if all(item[4] is None for item in batch):      # live: nothing is a replay's
            return batch
        out, mark_of, take = [], wire.replay_number, self.order.take
        for item in batch:
            mark = mark_of(item[4])
            if mark is None:
                out.append(item)
            else:
                out += take(*mark, item, now)
        return out

    def _write(self, batch: list) -> bool:
        """Write a batch of samples; False when writing failed (the reason is said)."""
        now = time.monotonic()
        for key, schema, data, recv_ns, att in batch:
            route = self.routes.get((key, schema), _UNSEEN)
            if route is _UNSEEN:
                route = _route(key, schema)
                if len(self.routes) < 10_000:              # keys are few; a flood of new ones is not kept
                    self.routes[(key, schema)] = route
            if route is _CONTROL:
                continue                              # commands to nodes, not data
            if key not in self.received and len(self.received) >= MAX_TOPICS:
                self.summary.skipped += 1                  # a flood of new topics: not kept
                continue
            self.received[key] = self.received.get(key, 0) + 1
            if route is None:
                self.summary.skipped += 1
                continue
            try:
                msg = route.cls.FromString(data)
            except wire.DECODE_ERRORS:
                self.summary.skipped += 1
                continue
            if route.status and msg.node == "replay":
                self.received[key] -= 1                    # the replay's own word, not the log's
                self.summary.replay_status += 1
                if msg.state == "finished":
                    self.finished.add((route.rig, "replay"))
                continue
            source = wire.source_of(att)
            admitted, handed_over = self.guard.admit(key, source, now)
            if not admitted:                          # a second publisher under this rig id
                self.received[key] -= 1
                self.summary.second_source += 1
                if (route.rig, source) not in self.said_second:
                    self.said_second.add((route.rig, source))
                    self.log(f"record: a second publisher sends as rig/{route.rig}/ (another rig run or replay with the "
                        f"same rig.id); its messages are not recorded, only counted")
                continue
            if handed_over:
                self.file.restart(key)
            self.metas.ask(route.rig)
            publish_ns, seq = route.stamp(msg)
            block = (msg.t0_ns, len(msg.counts), msg.sample_rate_hz) if route.samples else None
            if not self.file.keep(key, schema, data, log_ns=recv_ns, publish_ns=publish_ns, sequence=seq,
                                  block=block, now=now):
                return False
            if route.status and msg.state == "finished":
                self.finished.add((route.rig, msg.node or "rig"))
        return True



@dataclass(frozen=True)
class _Route:
    """What the recorder does with a (key, schema): decode as ``cls``, stamp, file under ``rig``."""
    cls: type
    stamp: Callable
    rig: str
    status: bool                      # a RigStatus: its node and state are looked at
    samples: bool                     # a SampleBlock: a gap is counted in samples too


_UNSEEN = object()
_CONTROL = object()


def _route(key: str, schema: str | None):
    """The route of a new (key, schema): ``_CONTROL`` for commands to nodes (not data),
    None for samples that are not our messages (counted, not written)."""
    kind = wire.topic_kind(key)
    if kind == "control":
        return _CONTROL
    cls = wire.BY_SCHEMA.get(schema or "")
    if cls is None or wire.message_class(key) is not cls:
        return None
    return _Route(cls=cls, stamp=wire.STAMPERS[cls], rig=key.split("/")[1], status=cls is wire.pb.RigStatus,
                  samples=cls is wire.pb.SampleBlock)


def _node_of(liveliness_key: str) -> tuple[str, str]:
    """``rig/<id>/node/<node>`` → (id, node)."""
    parts = liveliness_key.split("/")
    return parts[1], parts[-1]


def _fetch_meta(session, rig: str, log) -> tuple[str, dict[str, str]] | None:
    """The rig's config and calibration as an MCAP metadata record (when it answers)."""
    raw = bus.query(session, f"rig/{rig}/meta", timeout_s=2.0)
    if raw is None:
        log(f"record: rig '{rig}' did not answer on rig/{rig}/meta; file has no calibration record")
        return None
    try:
        meta = wire.json_value(raw)
    except ValueError as e:
        log(f"record: rig/{rig}/meta: {e}; skipped")
        return None
    if not isinstance(meta, dict) or "rig_id" not in meta:
        log(f"record: rig/{rig}/meta has no rig_id; skipped")
        return None
    return wire.meta_record(meta)
