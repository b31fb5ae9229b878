"""Who is on the bus: liveliness tokens, the claim to a rig id, and this node's links to routers."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from rig.bus.session import REJOIN_S, BusError


def token(session: zenoh.Session, key: str):
    """A liveliness token: it disappears from the network when this node dies."""
    return session.liveliness().declare_token(key)


def watch_liveliness(session: zenoh.Session, key_expr: str,
                     on_change: Callable[[str, bool], None]):
    """Call ``on_change(key, alive)`` for tokens appearing (with history) and vanishing."""

    def cb(sample: zenoh.Sample) -> None:
        on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    return session.liveliness().declare_subscriber(key_expr, cb, history=True)


# How long a new publisher listens for others that publish as the same rig before it
# starts: a node joining the bus learns the peers beyond the one it connects to by gossip,
# and their tokens once it has linked to them (~0.1 s on one host); room to spare.
CLAIM_WAIT_S = 1.0


class Claim:
    """This node's claim to publish as rig ``rig_id`` (``rig run``, ``rig replay``): a
    liveliness token ``rig/<id>/publisher/<since_ns>-<zid>``. Two publishers under one rig
    id would interleave their blocks under the same keys (a recorder could not tell them
    apart); the older claim keeps the id, so of two nodes started together exactly one goes
    on. ``holder`` says which older one holds it, after ``CLAIM_WAIT_S`` from the claim."""

    def __init__(self, session: zenoh.Session, rig_id: str):
        self.rig_id = rig_id
        self.name = f"{time.time_ns():020d}-{session.zid()}"
        self._t0 = time.monotonic()
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._token = token(session, f"rig/{rig_id}/publisher/{self.name}")
        self._watch = watch_liveliness(session, f"rig/{rig_id}/publisher/*", self._on_change)

    def _on_change(self, key: str, alive: bool) -> None:
        with self._lock:
            (self._alive.add if alive else self._alive.discard)(key.rsplit("/", 1)[-1])

    def holder(self, wait_s: float = CLAIM_WAIT_S) -> str | None:
        """The oldest other claim on the id, once ``wait_s`` have passed since ours; None when ours holds."""
        time.sleep(max(0.0, self._t0 + wait_s - time.monotonic()))
        with self._lock:
            older = sorted(n for n in self._alive if n < self.name)
        return older[0] if older else None

    def check(self, what: str, wait_s: float = CLAIM_WAIT_S) -> None:
        """BusError (one line naming rig.id) when an older publisher holds the id; the claim is then withdrawn."""
        other = self.holder(wait_s)
        if other is None:
            return
        self.close()
        since = int(other.split("-", 1)[0])
        raise BusError(f"rig.id '{self.rig_id}' is taken on this bus: another rig run or replay publishes as "
                       f"rig/{self.rig_id}/ (for {max(0.0, (time.time_ns() - since) / 1e9):.0f} s); {what}")

    def close(self) -> None:
        for d in (self._watch, self._token):
            try:
                d.undeclare()
            except zenoh.ZError:
                pass                          # the session closed first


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
