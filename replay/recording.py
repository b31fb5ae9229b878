"""What a recorder keeps of the messages it takes off the bus: the MCAP file
(``replay.writer.LogWriter``: chunks, splits, and a finish that leaves a readable file, or
chunks on disk that ``rig recover`` mends), the snapshots (``replay.snapshot``), and the
account of gaps: sequence numbers and sample times in, the messages and samples missing per
topic out, said on the terminal without a line per block.

No bus here: ``replay.recorder`` subscribes, admits each message and hands it to a
``Recording``. ``SequenceTracker`` and ``GapLog`` are pure (a clock is passed in), so they
are tested without a bus or a file.
"""

from __future__ import annotations

import errno
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from replay.snapshot import SnapshotRecorder
from replay.writer import LogWriter


def samples_between(prev: tuple[int, int, float], t0_ns: int) -> int:
    """Samples missing between a block ``prev`` = (t0_ns, samples, sample_rate_hz) and the
    next one received, which starts at ``t0_ns``: the rig's sample times are exact
    (``t0 + i / fs``), so the count is exact too (0 when the blocks follow on)."""
    t0_prev, n_prev, fs = prev
    n = (t0_ns - t0_prev) * fs / 1e9
    return max(0, round(n) - n_prev) if math.isfinite(n) else 0   # a bad block's rate: no count


class SequenceTracker:
    """Per-topic sequence continuity: counts samples missing between received ones."""

    def __init__(self):
        self.last: dict[str, int] = {}
        self.missing: dict[str, int] = {}
        self.missing_samples: dict[str, int] = {}   # sample blocks: samples in the missing blocks
        self.gap_samples = 0                         # of the last gap that observe() found
        self._block: dict[str, tuple[int, int, float]] = {}

    def observe(self, topic: str, seq: int, block: tuple[int, int, float] | None = None) -> int:
        """Record ``seq`` on ``topic``; return how many were skipped before it (0 normally).
        A sequence that restarts below the last one (a publisher restarted) counts no gap.
        ``block`` = (t0_ns, samples, sample_rate_hz) of a sample block: a gap's samples are
        counted too (``gap_samples``, ``missing_samples``)."""
        prev = self.last.get(topic)
        prev_block = self._block.pop(topic, None)
        self.last[topic] = seq
        if block is not None:
            self._block[topic] = block
        self.gap_samples = 0
        if prev is None or seq <= prev:
            return 0
        gap = seq - prev - 1
        if gap:
            self.missing[topic] = self.missing.get(topic, 0) + gap
            if block is not None and prev_block is not None:
                self.gap_samples = samples_between(prev_block, block[0])
                self.missing_samples[topic] = self.missing_samples.get(topic, 0) + self.gap_samples
        return gap

    def restart(self, topic: str) -> None:
        """Forget ``topic``'s last sequence: a new publisher's count starts afresh (no gap)."""
        self.last.pop(topic, None)
        self._block.pop(topic, None)

    @property
    def total_missing(self) -> int:
        return sum(self.missing.values())


class GapLog:
    """What the terminal says of sequence gaps: each topic's first gap in full (an outage:
    one line per topic), then at most one line per ``period_s`` summing up the gaps since
    (a lossy link, or a publisher in trouble, would otherwise print a line per block).
    Pure: a clock (s) is passed in."""

    def __init__(self, period_s: float = 5.0):
        self.period_s = period_s
        self._said: set[str] = set()
        self._since = 0.0                         # start of the period summed up next
        self._gaps = self._messages = self._samples = 0
        self._topics: set[str] = set()

    def note(self, topic: str, gap: int, seq: int, samples: int | None, now: float) -> str:
        """A gap of ``gap`` messages before ``seq`` on ``topic``: the line to say now, or ''."""
        if topic not in self._said:
            self._said.add(topic)
            extra = f" ({samples} samples)" if samples is not None else ""
            return f"record: gap on {topic}: {gap} message(s) missing before sequence {seq}{extra}"
        if not self._gaps:
            self._since = now
        self._gaps += 1
        self._messages += gap
        self._samples += samples or 0
        self._topics.add(topic)
        return self.due(now)

    def due(self, now: float, *, final: bool = False) -> str:
        """The summary of the gaps not yet said once ``period_s`` has passed since the first
        of them (or ``final``), else ''."""
        if not self._gaps or (not final and now - self._since < self.period_s):
            return ""
        samples = f" ({self._samples} samples)" if self._samples else ""
        line = (f"record: {self._gaps} more gap(s) in {max(now - self._since, 0.0):.0f} s on {len(self._topics)} "
                f"topic(s): {self._messages} message(s) missing{samples}")
        self._gaps, self._messages, self._samples = 0, 0, 0
        self._topics.clear()
        return line


@dataclass
class RecordSummary:
    files: list[Path]
    messages: int = 0
    bytes: int = 0
    skipped: int = 0                  # samples that were not our messages (counted, not written)
    second_source: int = 0            # messages of a second publisher on a topic (SourceGuard: not written)
    replay_status: int = 0            # status of a replay node (seen, not written)
    copies: int = 0                   # replayed messages that came twice (dropped: ReplayOrder)
    snapshots: list[Path] = field(default_factory=list)
    missing: dict[str, int] = field(default_factory=dict)          # blocks/messages, per topic
    missing_samples: dict[str, int] = field(default_factory=dict)  # samples, per sensor topic
    outages: list[float] = field(default_factory=list)             # seconds cut off from the router
    reason: str = ""


class Recording:
    """The files of one recording and its account (``summary``): ``keep`` each message the
    recorder admits, ``close`` once at the end. With ``snapshot_before_s``/
    ``snapshot_after_s`` a ``SnapshotRecorder`` keeps that much in memory and writes a file
    per ``trigger``; ``continuous=False`` writes the snapshots only."""

    def __init__(self, out: Path, *, split_bytes: int | None = None, split_s: float | None = None,
                 flush_s: float = 1.0, snapshot_before_s: float | None = None,
                 snapshot_after_s: float | None = None, continuous: bool = True, log=print):
        self.log = log
        self.snap = None
        if snapshot_before_s is not None or snapshot_after_s is not None:
            self.snap = SnapshotRecorder(out, before_s=snapshot_before_s or 0.0, after_s=snapshot_after_s or 0.0,
                                         log=log)
        self.writer = (LogWriter(out, split_bytes=split_bytes, split_s=split_s, flush_s=flush_s, overwrite=False)
                       if continuous else None)
        if self.writer is not None and self.writer.files[0] != Path(out):
            self.log(f"record: {out} exists (an earlier run); recording into {self.writer.files[0]}")
        self.summary = RecordSummary(files=self.writer.files if self.writer else [],
                                     snapshots=self.snap.files if self.snap else [])
        self.tracker, self.gaps = SequenceTracker(), GapLog()

    def keep(self, key: str, schema: str, data: bytes, *, log_ns: int, publish_ns: int, sequence: int,
             block: tuple[int, int, float] | None, now: float) -> bool:
        """One admitted message into the file and the snapshots, its sequence accounted for
        (``block``: a sample block's (t0_ns, samples, sample_rate_hz)); False when the file
        cannot take it (the reason is in ``summary.reason`` and said)."""
        gap = self.tracker.observe(key, sequence, block)
        if gap and (line := self.gaps.note(key, gap, sequence, self.tracker.gap_samples if block else None, now)):
            self.log(line)
        if self.writer is not None:
            try:
                self.writer.write(key, schema, data, log_ns=log_ns, publish_ns=publish_ns, sequence=sequence)
            except OSError as e:
                what = "disk full" if e.errno in (errno.ENOSPC, errno.EDQUOT) else "write failed"
                self.summary.reason = f"{what}: {e.strerror or e} after {self.summary.messages} messages"
                self.log(f"record: {self.summary.reason}; stopping, the file keeps what was written")
                return False
        if self.snap is not None:
            self.snap.add(key, schema, data, log_ns=log_ns, publish_ns=publish_ns, sequence=sequence)
        self.summary.messages += 1
        self.summary.bytes += len(data)
        return True

    @property
    def snapshots(self) -> bool:
        return self.snap is not None

    def trigger(self, t_ns: int, reason: str) -> None:
        """A snapshot around ``t_ns`` (``reason`` in its file)."""
        self.snap.trigger(t_ns, reason)

    def gaps_due(self, now: float) -> str:
        """The line that sums up the gaps since the last one, when it is due (else '')."""
        return self.gaps.due(now)

    def restart(self, key: str) -> None:
        """``key`` has a new publisher: its sequence starts afresh (no gap)."""
        self.tracker.restart(key)

    def add_metadata(self, records) -> None:
        """The rigs' meta records into the file and the snapshots."""
        for record_ in records:
            for w in (self.writer, self.snap):
                if w is not None:
                    w.add_metadata(*record_)

    def idle(self, now_ns: int) -> None:
        """Nothing came: close a chunk that is due, write a snapshot whose time is up."""
        if self.writer is not None:
            self.writer.tick()
        if self.snap is not None:
            self.snap.poll(now_ns)

    def close(self) -> None:
        """Finish the file and the snapshots. A file that cannot take its summary (no room)
        keeps its chunks on disk, and ``summary.reason`` says to use ``rig recover``."""
        try:
            if self.writer is not None:
                try:
                    self.writer.close()
                except OSError as e:
                    self.summary.reason += f"; could not finish the file ({e.strerror or e}): use rig recover"
        finally:
            if self.snap is not None:
                self.snap.close()

    def account(self) -> None:
        """The gaps not yet said, and the missing counts into ``summary``."""
        if line := self.gaps.due(time.monotonic(), final=True):
            self.log(line)
        self.summary.missing = dict(self.tracker.missing)
        self.summary.missing_samples = dict(self.tracker.missing_samples)
