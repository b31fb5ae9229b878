"""The live rig: a ``RigSource`` paced to the wall clock and published on zenoh.

Each block is due at ``start + t_end / speed_factor``; it is published as soon as it is
due (never before: a consumer sees the rig as it would see real hardware). A block that
goes out later than one block period after it was due is an overrun: counted, reported on
``rig/<id>/status``, never dropped. ``Pacer`` is the pure part (clock injected).

The blocks are computed ahead, in a thread of their own (``Ahead``), up to
``AHEAD_BLOCKS`` before they are due: a burst of computation (contact-heavy speeds, the CPU
shared with the monitors) is absorbed by the queue instead of delaying the publishing
thread, which only waits for the due time and puts. Overruns with that queue empty (the
simulation itself behind) are counted apart.

Cut off from its router (a restart, a link drop), the rig goes on at its pace: zenoh has
nowhere to send the blocks, so they are lost to every subscriber (the sequence numbers
show it) while zenoh reconnects. The rig counts them and says so, on its terminal and in
the ``message`` of its next statuses.

A link that stalls without closing (a frozen router) takes blocks into its socket until
its lease ends, then loses them: the rig cannot tell which arrived, so it counts those
published in the lease before the cut (before the put that got stuck, if one did) as
"up to N before"; the recorder's gap is exact. Publishing goes through ``bus.Sender``:
once a stalled link's queue is full, a put waits there, not the rig; blocks that find the
link stuck for ``HOLD_S`` are dropped, counted.
"""

from __future__ import annotations

import collections
import gc
import json
import os
import queue
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from rig import bus
from rig.bus import wire

if TYPE_CHECKING:
    from rig.source.simulated import Block, RigSource

# Blocks computed and not yet published: the one due next and 4 ready behind it, 160 ms of
# slack. A block takes ~6 ms to compute (p99 20 ms, max 37 ms at 4000–4600 rpm, alone on a
# core), so they are ready ~30 ms after the start, and a stall of the computing thread of
# up to ~160 ms (a garbage collection, a monitor's burst on the shared cores) leaves no block
# late; more would only hold more memory (~50 kB a block) and more discarded work at a stop.
AHEAD_BLOCKS = 5
# How long the rig lets its blocks queue behind a put that does not return before it drops
# new ones: longer than any pause of a consumer that keeps up (the soak's p99 lag was 79
# ms), shorter than the lease (bus.LEASE_MS), so every block still queued when a stalled
# link closes was published within the lease and is counted among those "up to N before".
HOLD_S = 2.0


@dataclass
class Pacer:
    """When a block is due, and how late it went out. ``clock`` returns seconds."""
    speed_factor: float
    block_s: float
    clock: Callable[[], float] = time.monotonic
    t0: float = 0.0
    lags_s: list[float] = field(default_factory=list)
    overruns: int = 0
    overruns_behind: int = 0          # overruns of blocks not computed by their due time

    def start(self) -> None:
        self.t0 = self.clock()

    def due(self, sim_t_end_s: float) -> float:
        return self.t0 + sim_t_end_s / self.speed_factor

    def wait_s(self, sim_t_end_s: float) -> float:
        """Seconds to wait before the block ending at ``sim_t_end_s`` is due (≥ 0)."""
        return max(0.0, self.due(sim_t_end_s) - self.clock())

    def published(self, sim_t_end_s: float, *, computed_late: bool = False) -> float:
        """Note that the block went out now; return its lag (s). ``computed_late``: the
        block was not ready when it was due (the simulation behind)."""
        lag = self.clock() - self.due(sim_t_end_s)
        self.lags_s.append(lag)
        if lag > self.block_s:
            self.overruns += 1
            self.overruns_behind += computed_late
        return lag

    def lag_percentiles_ms(self) -> tuple[float, float]:
        if not self.lags_s:
            return 0.0, 0.0
        a = np.asarray(self.lags_s) * 1e3
        return float(np.percentile(a, 50)), float(np.percentile(a, 99))


class _Failed:
    def __init__(self, exc: BaseException):
        self.exc = exc


_END = object()


class Ahead:
    """The blocks of ``blocks`` computed in a thread, at most ``depth`` ahead. ``get``
    returns them in order, None at the end; an exception of the computing thread is raised
    by the ``get`` that would have returned the block it failed on.

    A block's place is freed by the next ``get``, once the consumer is done with it: the
    thread computes while the consumer waits for the next due time, not while it publishes
    (both would contend for the GIL, and the puts would be slow)."""

    def __init__(self, blocks: Iterable["Block"], depth: int = AHEAD_BLOCKS):
        if depth < 1:
            raise ValueError(f"depth: must be >= 1 block, got {depth}")
        self._blocks = blocks
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._room = threading.Semaphore(depth)
        self._closed = threading.Event()
        self._taken = self._done = False
        self._thread = threading.Thread(target=self._run, name="rig-compute", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        it = iter(self._blocks)
        try:
            while True:
                while not self._room.acquire(timeout=0.1):
                    if self._closed.is_set():
                        return
                if self._closed.is_set():
                    return
                blk = next(it, _END)
                self._q.put(blk)
                if blk is _END:
                    return
        except BaseException as e:  # noqa: BLE001 - handed to the consumer, raised there
            self._q.put(_Failed(e))

    def ready(self) -> bool:
        """A block (or the end) waits to be taken."""
        return not self._q.empty()

    def get(self, stop: "bus.StopFlag | None" = None) -> "Block | None":
        """The next block (the previous one's place freed); None at the end or once
        ``stop`` is set."""
        if self._taken:
            self._taken = False
            self._room.release()
        while not self._done:
            if stop is not None and stop.is_set():
                return None
            try:
                item = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            if isinstance(item, _Failed):
                self._done = True
                raise item.exc
            if item is _END:
                self._done = True
                return None
            self._taken = True
            return item
        return None

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop computing; wait for the thread (it finishes the block it is on)."""
        self._closed.set()
        self._thread.join(timeout_s)


@dataclass
class LiveSummary:
    blocks: int
    sim_s: float
    wall_s: float
    overruns: int
    lag_p50_ms: float
    lag_p99_ms: float
    messages: int
    reason: str
    cut_off_blocks: int = 0               # blocks published while cut off from the router
    outages: list[float] = field(default_factory=list)   # their durations (s)
    overruns_behind: int = 0              # overruns of blocks not computed by their due time
    at_risk_blocks: int = 0               # published in the lease before a cut: maybe lost
    dropped_blocks: int = 0               # not published: the link took nothing for HOLD_S


# SCHED_RR priority of `rig run --realtime` (run.realtime): above every normally scheduled
# process, so the pacing thread wakes when due even with both cores busy with the recorder,
# diagnostics and viewer; well below the kernel's own real-time threads (50). Chosen.
RT_PRIORITY = 10


def realtime_scheduling(priority: int = RT_PRIORITY, *, probe: bool = False) -> str:
    """Put every thread of this process (those started at import too: BLAS's workers),
    and every thread started from now on (zenoh's, the sender's, the computing one), under
    SCHED_RR at ``priority``; ``probe``: only try on the calling thread, and go back to
    normal scheduling. Returns '' or why it cannot (one line)."""
    if not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling is not available on this system (Linux only)"
    try:
        for tid in [0] if probe else map(int, os.listdir("/proc/self/task")):   # 0: the calling thread
            try:
                os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(priority))
            except ProcessLookupError:
                pass                           # ended meanwhile
    except PermissionError:
        return (f"SCHED_RR priority {priority} is not permitted to this user "
                f"(needs CAP_SYS_NICE or an rtprio limit >= {priority}: ulimit -r)")
    except OSError as e:
        return f"SCHED_RR priority {priority}: {e.strerror}"
    if probe:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return ""


@dataclass
class LinkLedger:
    """What a paced publisher knows of the blocks its link may have lost: those published
    while cut off from the router (lost), those handed in the lease before a cut (perhaps
    lost: a stalled link's sockets held them when it closed) and those the sender refused
    (dropped: the link took nothing for ``hold_s``). Pure: fed the router count's changes
    (``bus.RouterLinks``) and each block's outcome with a clock (s); each call returns the
    line to log, or ''."""
    lease_s: float
    hold_s: float
    uplink: bus.Uplink = field(default_factory=bus.Uplink)
    cut_blocks: int = 0
    at_risk: int = 0
    dropped: int = 0
    notes: dict[str, str] = field(default_factory=dict)      # for the statuses, once something was lost
    handed: collections.deque = field(default_factory=collections.deque)   # when the recent blocks went
    dropping: bool = False

    @property
    def note(self) -> str:
        return "; ".join(self.notes.values())

    def link(self, n_routers: int, now: float, t_s: float, *, keep_s: float) -> str:
        """A change of the router count, at ``now``, seen before the block of simulated time
        ``t_s``. A block handed more than ``keep_s`` before it had left (or was refused)."""
        while self.handed and self.handed[0] < now - keep_s:
            self.handed.popleft()
        change = self.uplink.update(n_routers, now)
        if change == "lost":
            self.at_risk += len(self.handed)
            line = (f"rig: cut off from the router at t = {t_s:.2f} s; blocks are lost until zenoh reconnects,"
                    f" and up to {len(self.handed)} published in the {self.lease_s:g} s before (a stalled link's lease)")
            self.handed.clear()
            return line
        if change == "back":
            self.notes["cut"] = f"{self.cut_blocks} blocks published while cut off from the router, up to {self.at_risk} before"
            return f"rig: back on the router after {self.uplink.outages[-1]:.1f} s; {self.notes['cut']}"
        return ""

    def published(self, ok: bool, now: float, t_s: float) -> str:
        """The block of ``t_s`` handed to the sender (``ok``) or refused by it."""
        if not ok:
            self.dropped += 1
            self.notes["dropped"] = f"{self.dropped} blocks dropped: the link took nothing for {self.hold_s:g} s"
            if not self.dropping:
                self.dropping = True
                return (f"rig: the link took nothing for {self.hold_s:g} s at t = {t_s:.2f} s; "
                        "blocks are dropped (counted) until it does")
            return ""
        if self.uplink.cut_off:
            self.cut_blocks += 1
        else:
            self.handed.append(now)
        if self.dropping:
            self.dropping = False
            return f"rig: the link takes blocks again at t = {t_s:.2f} s; {self.notes['dropped']}"
        return ""


def run_live(source: "RigSource", session, *, speed_factor: float = 1.0, stop: bus.StopFlag,
             status_period_s: float = 0.5, wait_subscribers_s: float = 0.0, lease_s: float = bus.LEASE_MS / 1e3,
             progress: Callable[[float, float, float], None] | None = None,
             log: Callable[[str], None] = lambda line: None,
             ahead_blocks: int = AHEAD_BLOCKS, source_id: str | None = None) -> LiveSummary:
    """Publish ``source`` paced to the wall clock until its end or ``stop``; the blocks are
    computed up to ``ahead_blocks`` ahead in a thread of their own. ``lease_s``: the link's
    lease, how far back a stalled link may have lost blocks. ``source_id`` (the session's
    id) goes with every sample (``wire.source_mark``), so that a recorder tells publishers apart."""
    rid = source.rig_id
    pubs: dict[str, object] = {}
    sender = bus.Sender(wait_s=source.block_s / 2, hold_s=HOLD_S,
                        attachment=None if source_id is None else wire.source_mark(source_id))
    sent = [0]

    def publish(*msgs: wire.Outgoing) -> bool:
        """Hand ``msgs`` to the sender as one batch; False when it refused them."""
        batch = []
        for m in msgs:
            p = pubs.get(m.topic)
            if p is None:
                p = pubs[m.topic] = bus.data_publisher(session, m.topic, m.schema)
            batch.append((p, m.data))
        ok = sender.send(batch)
        sent[0] += len(msgs) if ok else 0
        return ok

    first_key = wire.topic(rid, "sensor", wire.CHANNELS[0])
    if wait_subscribers_s > 0:
        pubs[first_key] = bus.data_publisher(session, first_key, "rig.v1.SampleBlock")
        bus.wait_for_subscribers(pubs[first_key], wait_subscribers_s)
    source.prime()                            # the settle run and any compilation: before t = 0
    # the heap of imports and compiled kernels out of the collector's way: a full collection
    # walking it holds the GIL for tens of milliseconds (replay.replayer measured 20-60 ms)
    gc.collect()
    gc.freeze()
    # t = 0 of the data and of the pacer: one instant. The declarations below take time (a
    # queryable ~10 ms); made between the two, every block would leave that much after the
    # end its time stamps say, unseen by the pacer's lag. The primed first block has room.
    pacer = Pacer(speed_factor, source.block_s)
    source.start_ns = time.time_ns()
    pacer.start()
    meta_json = json.dumps(source.meta(), sort_keys=True, allow_nan=False).encode()
    queryable = bus.serve(session, wire.topic(rid, "meta"), lambda: meta_json)
    tok = bus.token(session, f"rig/{rid}/node/rig")
    status_args = dict(speed_factor=speed_factor)
    publish(source.status(state="starting", wall_ns=time.time_ns(), sim_s=0.0, lag_s=0.0, overruns=0,
                          blocks=0, rpm=float(source.profile.rpm[0]), **status_args))
    n_blocks = 0
    ledger = LinkLedger(lease_s=lease_s, hold_s=HOLD_S)
    links = bus.RouterLinks(session, clock=pacer.clock)
    t_status = 0.0
    sim_s, rpm, lag, reason = 0.0, float(source.profile.rpm[0]), 0.0, "end of profile"
    ahead = Ahead(source.blocks(), ahead_blocks)    # after start_ns: the blocks' times derive from it
    restore_switch = bus.quick_gil_handoff()   # a due block waits less for the computing thread's GIL
    try:
        while True:
            waited = not ahead.ready()
            blk = ahead.get(stop)
            if blk is None:
                if stop.is_set():
                    reason = stop.reason or "stopped"
                break
            computed_late = waited and pacer.wait_s(blk.t_end_s) == 0.0
            if stop.wait(pacer.wait_s(blk.t_end_s)):
                reason = stop.reason or "stopped"
                break
            for t_change, n_routers in links.changes():      # each as it happened, none missed
                if line := ledger.link(n_routers, t_change, blk.t_end_s,
                                       keep_s=sender.stuck_s() + lease_s + source.block_s):
                    log(line)
            now = pacer.clock()
            if line := ledger.published(publish(*blk.messages), now, blk.t_end_s):
                log(line)
            lag = pacer.published(blk.t_end_s, computed_late=computed_late)
            n_blocks += 1
            sim_s, rpm = blk.t_end_s, blk.rpm
            if pacer.clock() - t_status >= status_period_s:
                t_status = pacer.clock()
                publish(source.status(state="running", wall_ns=time.time_ns(), sim_s=sim_s, lag_s=lag,
                                      overruns=pacer.overruns, blocks=n_blocks, rpm=rpm, message=ledger.note,
                                      **status_args))
                if progress is not None:
                    progress(sim_s, rpm, lag)
        p50, p99 = pacer.lag_percentiles_ms()
        publish(source.status(state="finished", wall_ns=time.time_ns(), sim_s=sim_s, lag_s=lag,
                              overruns=pacer.overruns, blocks=n_blocks, rpm=rpm, message=reason,
                              **status_args))
        wall_s = pacer.clock() - pacer.t0
        sender.flush(HOLD_S)
        time.sleep(0.2)   # let the last samples leave before the token goes
    finally:
        restore_switch()
        gc.unfreeze()
        ahead.close()
        sender.close()
        links.close()
        queryable.undeclare()
        tok.undeclare()
        for p in pubs.values():
            p.undeclare()
    return LiveSummary(n_blocks, sim_s, wall_s, pacer.overruns, p50, p99, sent[0], reason, ledger.cut_blocks,
                       list(ledger.uplink.outages), pacer.overruns_behind, ledger.at_risk, ledger.dropped)
