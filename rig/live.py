"""The live rig: a ``RigSource`` paced to the wall clock and published on zenoh.

Each block is due at ``start + t_end / speed_factor``; it is published as soon as it is
due (never before: a consumer sees the rig as it would see real hardware). A block that
goes out later than one block period after it was due is an overrun: counted, reported on
``rig/<id>/status``, never dropped. ``Pacer`` is the pure part (clock injected).

Cut off from its router (a restart, a link drop), the rig goes on at its pace: zenoh has
nowhere to send the blocks, so they are lost to every subscriber (the sequence numbers
show it) while zenoh reconnects. The rig counts them and says so, on its terminal and in
the ``message`` of its next statuses.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from . import bus, wire

if TYPE_CHECKING:
    from .source import RigSource


@dataclass
class Pacer:
    """When a block is due, and how late it went out. ``clock`` returns seconds."""
    speed_factor: float
    block_s: float
    clock: Callable[[], float] = time.monotonic
    t0: float = 0.0
    lags_s: list[float] = field(default_factory=list)
    overruns: int = 0

    def start(self) -> None:
        self.t0 = self.clock()

    def due(self, sim_t_end_s: float) -> float:
        return self.t0 + sim_t_end_s / self.speed_factor

    def wait_s(self, sim_t_end_s: float) -> float:
        """Seconds to wait before the block ending at ``sim_t_end_s`` is due (≥ 0)."""
        return max(0.0, self.due(sim_t_end_s) - self.clock())

    def published(self, sim_t_end_s: float) -> float:
        """Note that the block went out now; return its lag (s)."""
        lag = self.clock() - self.due(sim_t_end_s)
        self.lags_s.append(lag)
        if lag > self.block_s:
            self.overruns += 1
        return lag

    def lag_percentiles_ms(self) -> tuple[float, float]:
        if not self.lags_s:
            return 0.0, 0.0
        a = np.asarray(self.lags_s) * 1e3
        return float(np.percentile(a, 50)), float(np.percentile(a, 99))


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


def run_live(source: "RigSource", session, *, speed_factor: float = 1.0, stop: bus.StopFlag,
             status_period_s: float = 0.5, wait_subscribers_s: float = 0.0,
             progress: Callable[[float, float, float], None] | None = None,
             log: Callable[[str], None] = lambda line: None) -> LiveSummary:
    """Publish ``source`` paced to the wall clock until its end or ``stop``."""
    rid = source.rig_id
    pubs: dict[str, object] = {}

    sent = [0]

    def publish(m: wire.Outgoing) -> None:
        sent[0] += 1
        p = pubs.get(m.topic)
        if p is None:
            p = pubs[m.topic] = bus.data_publisher(session, m.topic, m.schema)
        p.put(m.data)

    first_key = wire.topic(rid, "sensor", wire.CHANNELS[0])
    if wait_subscribers_s > 0:
        pubs[first_key] = bus.data_publisher(session, first_key, "rig.v1.SampleBlock")
        bus.wait_for_subscribers(pubs[first_key], wait_subscribers_s)
    source.prime()                            # the settle run and any compilation: before t = 0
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
    n_blocks = cut_blocks = 0
    uplink = bus.Uplink()
    note = ""                                 # for the statuses, once something was lost
    t_status = 0.0
    sim_s, rpm, lag, reason = 0.0, float(source.profile.rpm[0]), 0.0, "end of profile"
    try:
        for blk in source.blocks():
            if stop.wait(pacer.wait_s(blk.t_end_s)):
                reason = stop.reason or "stopped"
                break
            change = uplink.update(bus.routers(session), pacer.clock())
            if change == "lost":
                log(f"rig: cut off from the router at t = {blk.t_end_s:.2f} s; blocks are lost until zenoh reconnects")
            elif change == "back":
                note = f"{cut_blocks} blocks published while cut off from the router"
                log(f"rig: back on the router after {uplink.outages[-1]:.1f} s; {note}")
            for m in blk.messages:
                publish(m)
            lag = pacer.published(blk.t_end_s)
            n_blocks += 1
            cut_blocks += uplink.cut_off
            sim_s, rpm = blk.t_end_s, blk.rpm
            if pacer.clock() - t_status >= status_period_s:
                t_status = pacer.clock()
                publish(source.status(state="running", wall_ns=time.time_ns(), sim_s=sim_s, lag_s=lag,
                                      overruns=pacer.overruns, blocks=n_blocks, rpm=rpm, message=note,
                                      **status_args))
                if progress is not None:
                    progress(sim_s, rpm, lag)
        p50, p99 = pacer.lag_percentiles_ms()
        publish(source.status(state="finished", wall_ns=time.time_ns(), sim_s=sim_s, lag_s=lag,
                              overruns=pacer.overruns, blocks=n_blocks, rpm=rpm, message=reason,
                              **status_args))
        wall_s = pacer.clock() - pacer.t0
        time.sleep(0.2)   # let the last samples leave before the token goes
    finally:
        queryable.undeclare()
        tok.undeclare()
        for p in pubs.values():
            p.undeclare()
    return LiveSummary(n_blocks, sim_s, wall_s, pacer.overruns, p50, p99,
                       sent[0], reason, cut_blocks, list(uplink.outages))
