"""MCAP logs as data: numpy arrays per channel, time-aligned, raw or in engineering units.

``LogFiles(paths)`` is one log: a file or the files of a split recording (given together
they are one log, in log-time order whatever order they were named in), read with
``replay.mcapfile`` so that an unfinished or truncated file gives back every complete
message and says what was lost. ``LogFiles.messages()`` yields them in log-time order,
filtered by topic and time: what ``rig replay`` and ``rig recover`` consume.

``load_log(paths)`` places every sample block by its first-sample time on one clock, so
channels line up sample for sample and a lost block is a run of NaN where it was, not a
shift of what follows.

A log is untrusted input: a message that does not decode, or a sample block whose rate is
not a DAQ's (``rig.bus.wire.block_problem``), makes the file corrupt (one line naming the
file and the chunk); the arrays are sized from the samples actually read, and a block
whose time would stretch a channel's grid far beyond them (``grid_problem``) is refused
rather than given the memory for the gap.
"""

from __future__ import annotations

import heapq
import warnings
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from replay.mcapfile import FileReport, LogMessage, McapFile
from rig import wire_pb2 as pb
from rig.bus import wire
from rig.errors import InputError


class LogFiles:
    """The files of one log, ordered by their first log time.

    Raises ``InputError`` for a missing file or one that is not MCAP;
    ``check()`` raises for a corrupt one. Truncated files are read up to the damage.
    """

    def __init__(self, paths: str | Path | Sequence[str | Path]):
        paths = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
        if not paths:
            raise InputError("no log file given")
        if len({p.resolve() for p in paths}) != len(paths):
            raise InputError("the same file is given twice")
        files = [McapFile(p) for p in paths]
        inf = float("inf")
        self.files = sorted(files, key=lambda f: (inf if f.start_ns is None else f.start_ns))

    @property
    def paths(self) -> list[Path]:
        return [f.path for f in self.files]

    @property
    def reports(self) -> list[FileReport]:
        return [f.report for f in self.files]

    @property
    def start_ns(self) -> int | None:
        """Log time of the first message (t = 0 of ``--start``/``--end``)."""
        t = [f.start_ns for f in self.files if f.start_ns is not None]
        return min(t) if t else None

    @property
    def end_ns(self) -> int | None:
        t = [f.end_ns for f in self.files if f.end_ns is not None]
        return max(t) if t else None

    @property
    def duration_s(self) -> float:
        a, b = self.start_ns, self.end_ns
        return 0.0 if a is None or b is None else (b - a) / 1e9

    def metadata(self) -> dict[str, dict[str, str]]:
        """MCAP metadata records by name (the first file's when split files repeat them)."""
        out: dict[str, dict[str, str]] = {}
        for f in self.files:
            for m in f.metadata:
                out.setdefault(m.name, dict(m.metadata))
        return out

    def topics(self) -> dict[str, tuple[str, str]]:
        """topic → (schema name, message encoding), as far as known before reading
        (``McapFile.topics``)."""
        out: dict[str, tuple[str, str]] = {}
        for f in self.files:
            for t, v in f.topics().items():
                out.setdefault(t, v)
        return out

    def rig_meta(self) -> dict:
        """The first ``rig/<id>/meta`` record, each value parsed from its JSON text."""
        for name, data in self.metadata().items():
            if name.startswith("rig/") and name.endswith("/meta"):
                try:
                    return {k: wire.json_value(v) for k, v in data.items()}
                except ValueError:
                    continue
        return {}

    def check(self) -> list[str]:
        """Raise ``InputError`` for a corrupt file; return one warning line per
        damaged (truncated or unfinished) file. Call after the messages were read for the
        count of recovered messages, or before for the structure alone."""
        for r in self.reports:
            if r.corrupt:
                d = next(d for d in r.damage if d.kind == "corrupt")
                raise InputError(f"'{r.path}' is corrupt at byte {d.offset} ({d.reason}); "
                                 f"'rig recover' writes what can be read to a new file")
        return [r.describe() for r in self.reports if r.damage or not r.finished]

    def close(self) -> None:
        for f in self.files:
            f.close()

    def __enter__(self) -> "LogFiles":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def batches(self) -> Iterator[tuple[int, list[LogMessage]]]:
        """(first log time, messages) per chunk, file after file, in file order."""
        for f in self.files:
            yield from f.batches()

    def messages(self, *, keep: Callable[[str], bool] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[LogMessage]:
        """Messages in log-time order (ties in file order) with ``start_ns <= log_ns <
        end_ns`` and ``keep(topic)``. Chunks are merged by their announced start times, so
        the order is exact when chunks start in order, as every writer here does."""
        heap: list[tuple[int, int, LogMessage]] = []
        n = 0
        kept: dict[str, bool] = {}
        lo = -1 if start_ns is None else start_ns
        hi = float("inf") if end_ns is None else end_ns
        for start, batch in self.batches():
            while heap and heap[0][0] < start:
                yield heapq.heappop(heap)[2]
            if start >= hi and not heap:
                # chunks start in order: nothing later can fall inside the window
                break
            for m in batch:
                if not (lo <= m.log_ns < hi):
                    continue
                if keep is not None:
                    k = kept.get(m.topic)
                    if k is None:
                        k = kept[m.topic] = bool(keep(m.topic))
                    if not k:
                        continue
                heapq.heappush(heap, (m.log_ns, n, m))
                n += 1
        while heap:
            yield heapq.heappop(heap)[2]


@dataclass
class Channel:
    """One measured channel: ``values[k]`` at ``t0_s + k / fs_hz`` (s since the log start)."""
    name: str
    values: np.ndarray
    fs_hz: float
    t0_s: float
    unit: str                     # "counts" when loaded raw
    calibration: dict
    missing_blocks: int = 0       # blocks absent by sequence (their samples are NaN)

    def times_s(self) -> np.ndarray:
        return self.t0_s + np.arange(len(self.values)) / self.fs_hz


@dataclass
class Log:
    start_ns: int                                  # epoch ns of t = 0 (earliest first sample)
    channels: dict[str, Channel]
    speed_t_s: np.ndarray
    speed_rpm: np.ndarray
    keyphasor_s: np.ndarray
    truth: dict[str, np.ndarray]
    status: list[dict]
    meta: dict
    files: list[Path] = field(default_factory=list)
    reports: list[FileReport] = field(default_factory=list)   # per file: recovered, lost

    @property
    def damaged(self) -> list[str]:
        """One line per file that was truncated or not finished (empty for a clean log)."""
        return [r.describe() for r in self.reports if r.damage or not r.finished]

    def rpm_at(self, t_s: np.ndarray) -> np.ndarray:
        """Motor speed interpolated at times ``t_s`` (s since the log start)."""
        if len(self.speed_t_s) == 0:
            return np.full(np.shape(t_s), np.nan)
        return np.interp(t_s, self.speed_t_s, self.speed_rpm)


def load_log(paths: str | Path | Sequence[str | Path], *, channels: Sequence[str] | None = None,
             engineering: bool = True) -> Log:
    """Load a log (a file, or the files of a split recording) into arrays.

    A truncated or unfinished file is read up to the damage: ``Log.damaged`` (and a
    warning) say how much was recovered and lost. A corrupt file raises ValueError."""
    with LogFiles(paths) as lf:
        lf.check()
        log = _load(lf, channels, engineering)
        log.reports = lf.reports
        lf.check()
    for line in log.damaged:
        warnings.warn(f"load_log: {line}", stacklevel=2)
    return log


# A channel's grid holds its samples and the gaps between them as NaN; the gaps may hold
# up to three times the samples read plus GAP_S seconds (a recorder's outage, split files
# with a pause between them). More is a block whose time is wrong, or two logs.
GAP_S = 600.0
# The first allocation of a channel's grid is the log's announced span (its chunk headers)
# up to this many samples (≈ 10 min at 25.6 kHz); past it the grid grows with what is read.
PREALLOCATE = 1 << 24


def grid_problem(span: int, received: int, fs: float) -> str | None:
    """Why a grid of ``span`` samples is too long for ``received`` samples at ``fs``, or None."""
    allowed = 4 * received + int(fs * GAP_S)
    if span <= allowed:
        return None
    return (f"its samples would span {span / fs:.6g} s holding {received / fs:.6g} s of data "
            f"(gaps of more than 3 × the data + {GAP_S:g} s: a block's time is wrong, or these are "
            f"two logs to read separately)")


class _Track:
    """One channel's samples as they arrive: placed by first-sample time in a float array
    allocated once for the log's announced span (up to ``PREALLOCATE``) and grown only if
    needed, so no per-block arrays are kept (fresh memory is slow to touch on some
    machines)."""

    def __init__(self, m: pb.SampleBlock, span_ns: int):
        self.m0, self.fs, self.origin = m, m.sample_rate_hz, m.t0_ns
        n = min(int(max(span_ns, 0) * self.fs / 1e9), PREALLOCATE) + 2 * len(m.counts) + 1
        self.values = np.full(max(n, len(m.counts)), np.nan)
        self.received = 0
        self.lo, self.hi = len(self.values), 0
        self.shift = 0                                   # index of ``origin`` in ``values``
        self.cals: list[pb.Calibration] = [m.calibration]
        self.placed: list[tuple[int, int, int]] = []     # (index, n, calibration) per block
        self.seqs: list[int] = []

    def add(self, m: pb.SampleBlock) -> None:
        if m.calibration != self.cals[-1]:
            self.cals.append(m.calibration)
        counts = np.array(m.counts, np.float64)
        i = int(round((m.t0_ns - self.origin) * self.fs / 1e9)) + self.shift
        self.received += len(counts)
        if self.placed:
            span = max(self.hi, i + len(counts)) - min(self.lo, i)
            if why := grid_problem(span, self.received, self.fs):
                raise ValueError(f"channel {m.channel}: a block at t0_ns {m.t0_ns}: {why}")
        if i < 0:                                        # earlier than the first block seen
            grow = -i + len(counts)
            self.values = np.concatenate([np.full(grow, np.nan), self.values])
            self.shift += grow
            self.lo, self.hi = self.lo + grow, self.hi + grow
            self.placed = [(j + grow, n, k) for j, n, k in self.placed]
            i += grow
        if i + len(counts) > len(self.values):           # later than the log announced
            self.values = np.concatenate([self.values, np.full(max(len(self.values) // 2, i + len(counts)
                                                                   - len(self.values)), np.nan)])
        self.values[i:i + len(counts)] = counts
        self.lo, self.hi = min(self.lo, i), max(self.hi, i + len(counts))
        self.placed.append((i, len(counts), len(self.cals) - 1))
        self.seqs.append(m.sequence)

    def channel(self, name: str, start_ns: int, engineering: bool) -> Channel:
        values = self.values[self.lo:self.hi]
        if engineering:                                  # gaps stay NaN; samples must stay finite
            try:
                if len(self.cals) == 1:
                    wire.counts_to_units(values, self.cals[0], name)
                else:   # recalibrated during the log: block by block
                    for i, n, k in self.placed:
                        wire.counts_to_units(self.values[i:i + n], self.cals[k], name)
            except ValueError as e:
                raise InputError(f"{e}") from None
        seqs = sorted(set(self.seqs))
        missing = int(sum(b - a - 1 for a, b in zip(seqs, seqs[1:])))
        first_ns = self.origin + int(round((self.lo - self.shift) / self.fs * 1e9))
        i0 = int(round((first_ns - start_ns) * self.fs / 1e9))
        cal = {f.name: v for f, v in self.cals[0].ListFields()}
        return Channel(name, values, self.fs, i0 / self.fs, self.m0.unit if engineering else "counts",
                       cal, missing)

    @property
    def first_ns(self) -> int:
        return self.origin + int(round((self.lo - self.shift) / self.fs * 1e9))


def _load(lf: LogFiles, channels: Sequence[str] | None, engineering: bool) -> Log:
    want = set(channels) if channels is not None else None
    tracks: dict[str, _Track] = {}
    span_ns = (lf.end_ns or 0) - (lf.start_ns or 0)
    speed: list[tuple[int, float]] = []
    pulses: list[int] = []
    truth: list[pb.GroundTruth] = []
    status: list[dict] = []
    for f, m in ((f, m) for f in lf.files for _, batch in f.batches() for m in batch):
        cls = wire.BY_SCHEMA.get(m.schema)
        if cls is None:
            continue
        try:
            msg = wire.decode(cls, m.data)
            if isinstance(msg, pb.SampleBlock):
                if why := wire.block_problem(msg):
                    raise ValueError(f"block: {why}")
                if want is not None and msg.channel not in want:
                    continue
                tr = tracks.get(msg.channel)
                if tr is None:
                    tr = tracks[msg.channel] = _Track(msg, span_ns)
                tr.add(msg)
        except ValueError as e:
            raise InputError(f"'{f.path}' is corrupt in the record at byte {f.at}: {m.topic} at log time "
                             f"{m.log_ns}: {e}") from None
        if isinstance(msg, pb.Speed):
            speed.append((msg.t_ns, msg.rpm))
        elif isinstance(msg, pb.Keyphasor):
            pulses.extend(msg.pulse_ns)
        elif isinstance(msg, pb.GroundTruth):
            truth.append(msg)
        elif isinstance(msg, pb.RigStatus):
            status.append({"node": msg.node, "state": msg.state, "wall_ns": msg.wall_ns,
                           "sim_s": msg.sim_ns / 1e9, "lag_s": msg.lag_s, "overruns": msg.overruns,
                           "blocks": msg.blocks, "message": msg.message})
    if want is not None and (missing := want - set(tracks)):
        raise InputError(f"--channels: not in the log: {', '.join(sorted(missing))}")
    if tracks:
        start_ns = min(t.first_ns for t in tracks.values())
    else:
        start_ns = min(speed)[0] if speed else 0
    out = {ch: t.channel(ch, start_ns, engineering) for ch, t in tracks.items()}
    speed.sort()
    sp = np.array(speed, float).reshape(-1, 2)
    tr = {"t_s": np.array([(m.t0_ns - start_ns) / 1e9 for m in truth]),
          "contact_fraction": np.array([m.contact_fraction for m in truth]),
          "contact_events": np.array([m.contact_events for m in truth]),
          "bearing_force_peak_n": np.array([m.bearing_force_peak_n for m in truth])}
    return Log(start_ns=start_ns, channels=out, speed_t_s=(sp[:, 0] - start_ns) / 1e9,
               speed_rpm=sp[:, 1], keyphasor_s=(np.sort(np.array(pulses, np.int64)) - start_ns) / 1e9,
               truth=tr, status=status, meta=lf.rig_meta(), files=lf.paths)


def iter_messages(paths: str | Path | Sequence[str | Path]):
    """Every message of a log as (topic, schema name, data, log time ns) in log-time order
    (split files given together are one log; a damaged file is read to the damage); the
    schema is None for a channel that is not protobuf."""
    with LogFiles(paths) as lf:
        lf.check()
        for m in lf.messages():
            schema = m.schema if m.schema and m.encoding == "protobuf" else None
            yield m.topic, schema, m.data, m.log_ns
        lf.check()


def read_meta(paths: str | Path | Sequence[str | Path]) -> dict:
    """The rig's ``meta`` record of a log (the first file that has one), or {}."""
    with LogFiles(paths) as lf:
        return lf.rig_meta()
