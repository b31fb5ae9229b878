"""Snapshot recording, as condition-monitoring systems capture transients.

The recorder keeps the last ``before_s`` seconds of messages in memory; when a trigger
fires (a diagnostic alarm, or a user's put on ``rig/<id>/control/snapshot``) it writes
the ``before_s`` seconds before the trigger and the ``after_s`` seconds after it to a
file of its own: ``run_snapshot_001.mcap``, ``run_snapshot_002.mcap``, ... next to
``--out run.mcap``, numbered on from the files already there (an earlier session's
snapshots are never overwritten). The memory holds at most ``max_bytes`` of messages
(the oldest go first), whatever rate the bus brings. A trigger while a snapshot is still being written extends it (one
event, one file). Each file stands alone: schemas, the rig's meta records, and a
``rig/snapshot`` metadata record (trigger time, reason, window).

Times are the recorder's receive times (MCAP log_time), the clock the trigger is
stamped with too. ``SnapshotRecorder`` is pure (messages and triggers in, files out;
the writer is injected), so it is tested without a bus; ``replay.recording`` feeds it.
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rig.bus import wire
from rig import wire_pb2 as pb

from replay.writer import LogWriter

SNAPSHOT_META = "rig/snapshot"
MAX_BYTES = 512 << 20        # messages held for the window before a trigger (~12 min of the rig)


def snapshot_name(out: Path, index: int) -> Path:
    """``run.mcap`` → ``run_snapshot_001.mcap`` for the first snapshot (index 1)."""
    return out.with_name(f"{out.stem}_snapshot_{index:03d}{out.suffix}")


def alarm_reason(key: str, payload: bytes) -> str | None:
    """The hook for diagnostic reports on ``rig/<id>/diag/<channel>``: a reason when the
    ``DiagReport`` says ``detected``, else None (a payload that is not one is no alarm)."""
    try:
        report = wire.decode(pb.DiagReport, payload)
    except ValueError:
        return None
    if not report.detected:
        return None
    channel = report.channel or key.rsplit("/", 1)[-1]
    return f"diag {channel}: f_M {report.f_m_hz:.1f} Hz with f_M ± f_r at {report.rpm:.0f} rpm"


@dataclass
class _Open:
    path: Path
    writer: LogWriter
    trigger_ns: int
    end_ns: int
    reasons: list[str]
    messages: int = 0


class SnapshotRecorder:
    """Messages in (receive order), triggers in, one file per event out."""

    def __init__(self, out: str | Path, *, before_s: float, after_s: float,
                 metadata: dict[str, dict[str, str]] | None = None,
                 writer: Callable[..., LogWriter] = LogWriter, log: Callable[[str], None] = print,
                 max_bytes: int = MAX_BYTES):
        if not before_s >= 0 or not after_s >= 0 or before_s + after_s <= 0:
            raise ValueError(f"snapshot: before and after must be >= 0 s and not both 0 "
                             f"(got {before_s}, {after_s})")
        self.out = Path(out)
        self.before_ns, self.after_ns = int(round(before_s * 1e9)), int(round(after_s * 1e9))
        # kept beyond before_s: a trigger is stamped when it arrives but handled after the
        # messages that arrived meanwhile; its window must still be in memory then
        self.slack_ns = int(0.5e9)
        self.metadata = dict(metadata or {})
        self._writer, self._log = writer, log
        self._buf: deque[tuple] = deque()        # (log_ns, topic, schema, data, publish_ns, sequence)
        self._bytes, self.max_bytes, self.trimmed = 0, max_bytes, 0
        self._open: _Open | None = None
        self.files: list[Path] = []
        self._next = 1                           # the number the next snapshot file tries first

    # ------------------------------------------------------------------ inputs
    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.metadata[name] = data
        if self._open is not None:
            self._open.writer.add_metadata(name, data)

    def add(self, topic: str, schema: str, data: bytes, *, log_ns: int, publish_ns: int,
            sequence: int) -> None:
        """One message as the recorder received it."""
        rec = (log_ns, topic, schema, data, publish_ns, sequence)
        self.poll(log_ns)
        if self._open is not None:
            self._write(rec)
        self._buf.append(rec)
        self._bytes += len(data)
        horizon = log_ns - self.before_ns - self.slack_ns
        while self._buf and (self._buf[0][0] < horizon or self._bytes > self.max_bytes):
            if self._buf[0][0] >= horizon:
                self.trimmed += 1                # inside the window, but over the memory bound
            self._bytes -= len(self._buf.popleft()[3])

    def trigger(self, t_ns: int, reason: str = "trigger") -> Path:
        """Capture [t − before, t + after]; returns the file it goes to."""
        self.poll(t_ns)
        o = self._open
        if o is not None:                        # still writing: one event, one longer file
            o.end_ns = max(o.end_ns, t_ns + self.after_ns)
            o.reasons.append(reason)
            self._log(f"record: snapshot {o.path.name} extended to {(o.end_ns - o.trigger_ns) / 1e9:.1f} s "
                      f"after its trigger ({reason})")
            return o.path
        while snapshot_name(self.out, self._next).exists():
            self._next += 1                      # an earlier session's
        w = self._writer(snapshot_name(self.out, self._next), metadata=self.metadata, overwrite=False)
        path = w.files[0]                        # another process may have taken the name meanwhile
        self._next += 1
        o = self._open = _Open(path, w, t_ns, t_ns + self.after_ns, [reason])
        self.files.append(path)
        for rec in self._buf:
            if rec[0] >= t_ns - self.before_ns:
                self._write(rec)
        self._log(f"record: snapshot {path.name}: {reason}; {o.messages} messages from the "
                  f"{self.before_ns / 1e9:g} s before, {self.after_ns / 1e9:g} s after to come")
        return path

    def poll(self, now_ns: int) -> None:
        """Close the open snapshot once ``now_ns`` is past its window (call when idle too)."""
        if self._open is not None and now_ns > self._open.end_ns:
            self._close("complete")

    def close(self) -> None:
        """Finish: an open snapshot is closed as it stands."""
        if self._open is not None:
            self._close("cut short: the recorder finished")

    # ------------------------------------------------------------------ files
    def _write(self, rec: tuple) -> None:
        log_ns, topic, schema, data, publish_ns, seq = rec
        self._open.writer.write(topic, schema, data, log_ns=log_ns, publish_ns=publish_ns, sequence=seq)
        self._open.messages += 1

    def _close(self, how: str) -> None:
        o, self._open = self._open, None
        o.writer.add_metadata(SNAPSHOT_META, {
            "trigger_ns": str(o.trigger_ns), "end_ns": str(o.end_ns), "reasons": json.dumps(o.reasons),
            "before_s": repr(self.before_ns / 1e9), "after_s": repr(self.after_ns / 1e9)})
        o.writer.close()
        self._log(f"record: snapshot {o.path.name} {how}: {o.messages} messages")
