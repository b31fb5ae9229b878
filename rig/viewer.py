"""``rig view``: the rig in Rerun, live from zenoh or straight from an MCAP log.

The one module of the project that imports rerun. Messages come in as (key, schema,
payload, receive time) — from ``bus.Inbox`` or from a log, a consumer cannot tell which —
and go out as a Rerun recording laid out by the blueprint of ``blueprint()``:

- time series: a min/max envelope of every channel (``envelope_hz`` buckets per second;
  full rate stays in the MCAP) in a sliding window, with motor and keyphasor speed, and a
  full-rate timebase of the last ``raw_window_s`` seconds;
- spectra per channel with 1X, 2X, ... and f_M ± k·f_r markers (f_M from diagnostic
  reports on ``rig/<id>/diag/**``), an rpm–frequency map, the Campbell diagram of the
  linear model with the measured peaks over it, 1X Bode plots;
- orbits (raw and 1X) at disk1, disk2, support3 and frame3, and the 1X operating
  deflection shape of rotor and casing in 3D;
- alerts and status (lags, rates, drops, memory).

The bus is untrusted: a message the viewer cannot use (bytes that do not decode, a block
whose rate is not a DAQ's, a time more than ``MAX_SPAN_S`` from the session's clock, a
report of the wrong shape) is counted and skipped, and at most ``MAX_CHANNELS`` channels
and diagnostic channels are kept, each ring at most ``MAX_RING`` samples.

Memory: temporal data are bounded by rate (≈ 0.1 MB/s) and the viewer drops its oldest
data at ``--memory-limit``; plots that are not over time (full-rate timebase, map, Bode,
Campbell) are *static* entities overwritten in place, so they cost their size once. This
process keeps fixed-size ring buffers. Numerics are in ``rig.viewer_data``, plot geometry
in ``rig.viewer_axes``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import uuid
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# `--save` streams without the footer and Sink.close writes it (rerun rrd optimize), so the
# file sink's warning that the file has none is off, unless the user sets RUST_LOG (read
# when rerun is imported; "warn" is the level of rerun's Python SDK without it)
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd::file_sink=error")

import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402

from rig import viewer_data as vd  # noqa: E402
from rig.bus import wire  # noqa: E402
from rig import wire_pb2 as pb  # noqa: E402
from rig.viewer_axes import Axes2D, nice_limit  # noqa: E402

APP_ID = "virtual-rotor-rig"
TIMELINE = "time"                       # the data clock (epoch ns of the samples)
STATIONS = ("disk1", "disk2", "support3", "frame3")
COLORS = {  # tab20 pairs: vertical dark, horizontal light
    "disk1_v": (31, 119, 180), "disk1_h": (174, 199, 232), "disk2_v": (255, 127, 14),
    "disk2_h": (255, 187, 120), "support3_v": (44, 160, 44), "support3_h": (152, 223, 138),
    "frame3_v": (214, 39, 40), "frame3_h": (255, 152, 150)}
GREY, WHITE, ORANGE, MAGENTA = (110, 110, 120), (220, 220, 220), (255, 160, 40), (230, 60, 230)
WHIRL_COLORS = {"F": (240, 80, 80), "B": (90, 140, 255), "S": (80, 200, 120)}
LEVELS = {"info": "INFO", "warn": "WARN", "warning": "WARN", "alarm": "ERROR", "error": "ERROR",
          "danger": "CRITICAL", "critical": "CRITICAL", "debug": "DEBUG"}

# per-session state an open bus could otherwise grow: channels kept (the rig has 8), samples
# in one channel's ring (40 s at 25.6 kHz), data times from the session's first (30 days)
MAX_CHANNELS = 32
MAX_RING = 1 << 20
MAX_SPAN_S = 30 * 86400.0

# canvases of the 2D plots (canvas units; see rig.viewer_axes)
ORBIT_AX = dict(w=600.0, h=600.0)
WIDE_AX = dict(w=1000.0, h=560.0)
BODE_AMP = dict(w=1000.0, h=300.0)
BODE_PHASE = dict(v0=400.0, w=1000.0, h=240.0)
TIMEBASE_AX = dict(w=1000.0, h=380.0)


@dataclass
class ViewOptions:
    """What the viewer shows and how often; the defaults suit 8 × 25.6 kHz."""
    fmax_hz: float = 1000.0          # spectra and rpm–frequency map
    nperseg: int = 16384             # samples per spectrum and 1X vector (0.64 s at 25.6 kHz)
    analysis_s: float = 0.5          # data seconds between 1X vectors (Bode), map rows, peaks
    view_s: float = 1.0              # data seconds between spectra, orbits, shape sent out
    envelope_hz: float = 100.0       # min/max buckets per second in the time series
    window_s: float = 60.0           # sliding window of the time series (s)
    raw_window_s: float = 1.0        # full-rate timebase: the last seconds
    orbit_revs: int = 4              # revolutions in the raw orbit
    map_channel: str = "frame3_v"    # channel of the rpm–frequency map and the measured Campbell
    rpm_step: float = 25.0           # rpm bins of the map, Campbell peaks
    ods_rpm_step: float = 100.0      # rpm bins of the model's deflection shape
    campbell_fmax_hz: float = 450.0
    campbell_speeds: int = 15        # speeds of the model's Campbell diagram (when computed)
    campbell_file: Path | None = None   # `rig modal --json` output to use instead
    refresh_s: float = 2.0           # wall seconds between rewrites of the static plots (live):
                                     # ≈ 0.8 MB/s of full-rate timebase to the viewer
    map_every: int = 3               # the rpm–frequency map image (0.6 MB) every 3rd rewrite
    status_s: float = 1.0            # seconds between status rows


# ---------------------------------------------------------------- state

class _Ring:
    """The latest ``capacity`` samples of a channel; ``t_end`` is the time just after the last."""

    def __init__(self, capacity: int, fs_hz: float):
        self.buf = np.zeros(capacity)
        self.cap, self.fs = capacity, fs_hz
        self.total = 0
        self.t_end: float | None = None

    def append(self, x: np.ndarray, t0_s: float) -> bool:
        """Add a block; False (and the ring restarts) when it does not follow the last one."""
        contiguous = self.t_end is None or abs(t0_s - self.t_end) <= 0.5 / self.fs
        if not contiguous:
            self.total = 0
        x = x[-self.cap:]
        self.buf[(self.total + np.arange(len(x))) % self.cap] = x
        self.total += len(x)
        self.t_end = t0_s + len(x) / self.fs
        return contiguous

    def last(self, n: int, t_end: float) -> tuple[np.ndarray, float] | None:
        """(n samples ending at t_end, time of the first), or None when not held."""
        if self.t_end is None or n <= 0:
            return None
        skip = int(round((self.t_end - t_end) * self.fs))
        end = self.total - skip
        if skip < 0 or end - n < max(0, self.total - self.cap):
            return None
        return self.buf[np.arange(end - n, end) % self.cap], self.t_end - (skip + n) / self.fs


@dataclass
class _Channel:
    name: str
    station: str
    direction: str
    angle_deg: float
    quantity: str
    scale: float            # SI → display unit
    unit: str               # display unit
    fs: float
    ring: _Ring
    env: vd.Envelope
    seq_next: int | None = None
    missing: int = 0
    pending: list = field(default_factory=list)
    abscissa_logged: bool = False
    bode: deque = field(default_factory=lambda: deque(maxlen=4000))
    vector: complex = complex(np.nan, np.nan)


class _LagStats:
    """Lag percentiles over a whole session in fixed memory (0.5 ms bins to 10 s)."""

    def __init__(self):
        self.counts = np.zeros(20001, np.int64)
        self.max_s = 0.0
        self.n = 0

    def add(self, lag_s: float) -> None:
        self.counts[min(max(int(lag_s * 2000), 0), len(self.counts) - 1)] += 1
        self.max_s = max(self.max_s, lag_s)
        self.n += 1

    def percentile_ms(self, q: float) -> float:
        if self.n == 0:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self.counts), q / 100 * self.n))
        return (k + 0.5) * 0.5


def rss_mb() -> float:
    """Resident memory of this process (MB)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


# ---------------------------------------------------------------- the viewer

class RigViewer:
    """Turns the rig's messages into a Rerun recording; ``ingest`` one message at a time,
    ``poll`` from the loop (wall-clock work), ``finish`` at the end."""

    def __init__(self, rec: rr.RecordingStream, cfg: dict, *, rig_id: str = wire.DEFAULT_RIG_ID,
                 options: ViewOptions | None = None, live: bool = True, snapshots: bool = True):
        self.rec, self.cfg, self.rig_id = rec, cfg, rig_id
        self.opt = options or ViewOptions()
        self.live = live
        self.snapshots_live = snapshots     # rewrite static plots while running (not for files)
        self.meta: dict | None = None
        self.origin_ns: int | None = None
        self.ch: dict[str, _Channel] = {}
        self.pulses: deque = deque(maxlen=20000)
        self.kp_end: float | None = None
        self.rpm = float("nan")
        self.t_latest = 0.0
        self.next_analysis: float | None = None
        self.speed_pending: list = []
        self.kp_pending: list = []
        self.truth_pending: list = []
        self.diag: dict[str, dict] = {}
        self.fm_points: deque = deque(maxlen=4000)
        self.peaks: dict[int, tuple[float, np.ndarray]] = {}
        self.alert_seen: dict[tuple, float] = {}
        self.counts = dict(blocks=0, samples=0, messages=0, undecodable=0, foreign=0, diag=0,
                           diag_bad=0, missing=0, restarts=0, dropped=0, refused=0)
        self.lag = _LagStats()
        self._lag_window: list[float] = []
        self.lag_line_max_s = 0.0          # largest lag since the last status line (live)
        self._clock_offset: float | None = None
        self.rig_status: dict = {}
        self.rpm_max = 8000.0
        self.map: vd.RpmMap | None = None
        self.map_f: np.ndarray | None = None
        self.model = None
        self._nodes = None
        self._ods: tuple[np.ndarray, np.ndarray] | None = None    # (speeds rpm, Q[speed, dof])
        self._ods_scale = None
        self.campbell: dict | None = None
        self._job = None                      # the child process of the linear-model work
        self._job_err = ""
        self._campbell_path: Path | None = None
        self._ods_path: Path | None = None
        self._campbell_logged = False
        self._wall_refresh = self._wall_status = self._wall_flush = time.monotonic()
        self._t_status = 0.0
        self._t_view = -1e9
        self._n_refresh = 0
        self._status_counts = dict(self.counts)
        self.rss_start_mb = rss_mb()
        self.rss_max_mb = self.rss_start_mb
        self._log_static_layout()

    # ------------------------------------------------------------ time
    def _t(self, ns: int) -> float:
        """Seconds since the session's first data time; ValueError for a time more than
        ``MAX_SPAN_S`` from it (it would overflow the timeline's int64 ns)."""
        if self.origin_ns is None:
            self.origin_ns = int(ns)
        t = (int(ns) - self.origin_ns) / 1e9
        if not abs(t) <= MAX_SPAN_S:
            raise ValueError(f"time {ns} ns is {t:.3g} s from the session's first")
        return t

    def _ns(self, t_s: float) -> int:
        return (self.origin_ns or 0) + int(round(t_s * 1e9))

    def _at(self, t_s: float) -> None:
        self.rec.set_time(TIMELINE, timestamp=np.datetime64(self._ns(t_s), "ns"))

    def _stamps(self, t_s: np.ndarray) -> np.ndarray:
        return ((self.origin_ns or 0) + np.rint(np.asarray(t_s) * 1e9).astype(np.int64)).astype("datetime64[ns]")

    # ------------------------------------------------------------ meta
    def set_meta(self, meta: dict) -> None:
        """The rig's ``meta`` (config, calibration, profile, start time)."""
        if not meta:
            return
        first = self.meta is None
        m = vd.parse_meta(meta)          # any shape: the bus's answer or a log's record
        self.meta = m
        if self.origin_ns is None and m["start_ns"]:
            self.origin_ns = m["start_ns"]
        old_range, old_cfg = self.rpm_max, self.cfg
        if m["rpm_top"]:
            self.rpm_max = max(1000.0, float(np.ceil(m["rpm_top"] * 1.05 / 500.0) * 500.0))
        if m["config"] is not None:
            self.cfg = m["config"]
        if first:
            self._alert("info", f"rig '{m['rig_id'] or self.rig_id}': meta received (software {m['software']})")
        if self.cfg != old_cfg or self.rpm_max != old_range:
            # the rig's own config and speed range (the meta came after the first data): model,
            # map and the plots' axes again
            if self._job is not None and self._job.poll() is None:
                self._job.terminate()
            self._job = None
            self.model, self._ods, self.map = None, None, None
            if self.opt.campbell_file is None:
                self.campbell = None
            self._campbell_logged = False
        if first or self.rpm_max != old_range:
            self._log_static_layout()

    # ------------------------------------------------------------ ingest
    def ingest(self, key: str, schema: str | None, payload: bytes, recv_ns: int) -> None:
        """One message from the bus or a log; one the viewer cannot use is counted
        (``undecodable``, ``refused``, ``diag_bad``) and skipped."""
        try:
            self._ingest(key, schema, payload, recv_ns)
        except (ValueError, TypeError, ArithmeticError, IndexError, KeyError, RecursionError) as e:
            self.counts["refused"] += 1
            if self.counts["refused"] in (1, 10, 100, 1000, 10000):
                self._alert("warn", f"viewer: {self.counts['refused']} message(s) refused, the last on "
                                    f"'{key[:vd.MAX_TEXT]}': {type(e).__name__}: {str(e)[:vd.MAX_TEXT]}")

    def _ingest(self, key: str, schema: str | None, payload: bytes, recv_ns: int) -> None:
        self.counts["messages"] += 1
        parts = key.split("/")
        if len(parts) < 3 or parts[0] != "rig" or parts[1] != self.rig_id:
            self.counts["foreign"] += 1
            return
        kind = parts[2]
        if kind == "diag":
            self._diag(key, schema, payload, recv_ns)
            return
        cls = wire.MESSAGES.get(kind)
        if cls is None:
            return                          # meta, control, node tokens: nothing to draw
        if schema is not None and schema != cls.DESCRIPTOR.full_name:
            self.counts["undecodable"] += 1
            return
        try:
            msg = wire.decode(cls, payload)
        except ValueError:
            self.counts["undecodable"] += 1
            return
        if isinstance(msg, pb.SampleBlock):
            self._block(msg, recv_ns)
        elif isinstance(msg, pb.Speed):
            t = self._t(msg.t_ns)
            self.rpm = msg.rpm if 0 <= msg.rpm <= vd.MAX_RPM else float("nan")
            self.speed_pending.append((t, self.rpm))
        elif isinstance(msg, pb.Keyphasor):
            self._keyphasor(msg)
        elif isinstance(msg, pb.RigStatus):
            self._status(msg)
        elif isinstance(msg, pb.GroundTruth):
            self.truth_pending.append((self._t(msg.t0_ns), msg.contact_fraction))
        self._maybe_analyse()

    def _channel(self, m: pb.SampleBlock) -> _Channel:
        if why := wire.block_problem(m):
            raise ValueError(f"block: {why}")
        if len(self.ch) >= MAX_CHANNELS:
            raise ValueError(f"channel '{m.channel[:vd.MAX_TEXT]}': {MAX_CHANNELS} channels are shown already")
        c = m.calibration
        location, _, direction = m.channel.rpartition("_")
        scale, unit = vd.display_unit(m.unit or c.unit)
        cap = min(int(max(self.opt.nperseg, self.opt.raw_window_s * m.sample_rate_hz) + 4 * m.sample_rate_hz),
                  MAX_RING)
        factor = max(1, int(round(m.sample_rate_hz / self.opt.envelope_hz)))
        angle = c.angle_deg if c.location and math.isfinite(c.angle_deg) else (90.0 if direction == "h" else 0.0)
        ch = _Channel(m.channel, c.location or location, c.direction or direction, angle,
                      m.quantity or c.quantity, scale, unit, m.sample_rate_hz,
                      _Ring(cap, m.sample_rate_hz), vd.Envelope(factor))
        self.ch[m.channel] = ch
        color = COLORS.get(m.channel, WHITE)
        base = f"timeseries/{ch.station}/{m.channel}"
        # an envelope: max and min in the channel's colour, each kept by the plot's own
        # aggregation when zoomed out (max of maxima, min of minima)
        self.rec.log(f"{base}/max", rr.SeriesLines(colors=[color], names=[f"{m.channel} max"],
                                                   aggregation_policy="Max"), static=True)
        self.rec.log(f"{base}/min", rr.SeriesLines(colors=[color], names=[f"{m.channel} min"],
                                                   aggregation_policy="Min"), static=True)
        return ch

    def _block(self, m: pb.SampleBlock, recv_ns: int) -> None:
        ch = self.ch.get(m.channel) or self._channel(m)
        if m.sample_rate_hz != ch.fs or len(m.counts) > ch.ring.cap:
            self.counts["undecodable"] += 1          # not the channel's rate, or more than its ring
            return
        try:
            x = wire.block_values(m) * ch.scale
        except ValueError:
            self.counts["undecodable"] += 1
            return
        if ch.seq_next is not None and m.sequence != ch.seq_next:
            if m.sequence > ch.seq_next:
                ch.missing += m.sequence - ch.seq_next
                self.counts["missing"] += m.sequence - ch.seq_next
            else:
                self.counts["restarts"] += 1
                self._alert("info", f"{m.channel}: sequence restarted ({ch.seq_next} → {m.sequence}): a new run")
        ch.seq_next = m.sequence + 1
        t0 = self._t(m.t0_ns)
        ch.ring.append(x, t0)
        ch.pending.append(ch.env.push(x, t0, ch.fs))
        self.counts["blocks"] += 1
        self.counts["samples"] += len(x)
        t_end = t0 + len(x) / ch.fs
        self.t_latest = max(self.t_latest, t_end)
        if self.live:
            # lag: wall time now minus the data time of the block's last sample. A live rig's
            # data clock is the wall clock; a replay's (or another host's) is offset: then the
            # lag counts from the smallest delay seen
            raw = (time.time_ns() - self._ns(t_end)) / 1e9
            if self._clock_offset is None:
                self._clock_offset = 0.0 if 0.0 <= raw < 60.0 else raw
            self._clock_offset = min(self._clock_offset, raw)
            lag = raw - self._clock_offset
            self.lag.add(lag)
            self._lag_window.append(lag)
            self.lag_line_max_s = max(self.lag_line_max_s, lag)

    def _keyphasor(self, m: pb.Keyphasor) -> None:
        t = [self._t(p) for p in m.pulse_ns]
        prev = self.pulses[-1] if self.pulses else None
        self.pulses.extend(t)
        self.kp_end = self._t(m.t_end_ns)
        seq = ([prev] if prev is not None and t and t[0] - prev < 1.0 else []) + t
        if len(seq) >= 2:
            f = vd.speed_from_pulses(np.array(seq))
            self.kp_pending.append((seq[-1], 60.0 * f))

    def _status(self, m: pb.RigStatus) -> None:
        old = self.rig_status.get("state")
        text = vd.MAX_TEXT
        t = self._t(self.meta["start_ns"] + m.sim_ns) if self.meta and self.meta["start_ns"] else self.t_latest
        self.rig_status = {"node": m.node[:text], "state": m.state[:text], "lag_s": m.lag_s, "overruns": m.overruns,
                           "blocks": m.blocks, "rpm": m.rpm, "speed_factor": m.speed_factor,
                           "message": m.message[:text], "sim_s": m.sim_ns / 1e9}
        st = self.rig_status
        if st["state"] != old:
            self._alert("info", f"{st['node']}: {st['state']}" + (f" ({st['message']})" if st["message"] else ""))
        self._at(t)
        self.rec.log("status/rig/lag_ms", rr.Scalars(m.lag_s * 1e3))
        self.rec.log("status/rig/overruns", rr.Scalars(float(m.overruns)))

    def _diag(self, key: str, schema: str | None, payload: bytes, recv_ns: int) -> None:
        try:
            r = vd.parse_diag(key, schema, payload, wire.BY_SCHEMA)
        except ValueError as e:
            self.counts["diag_bad"] += 1
            if self.counts["diag_bad"] in (1, 10, 100, 1000):
                self._alert("warn", f"diag: {self.counts['diag_bad']} report(s) skipped: {e}")
            return
        if r["channel"] not in self.diag and len(self.diag) >= MAX_CHANNELS:
            self.counts["diag_bad"] += 1
            return
        t = self._t(r["t_ns"]) if r["t_ns"] else self._t(recv_ns) if self.origin_ns is None else self.t_latest
        self.counts["diag"] += 1
        r["t_s"] = t
        self.diag[r["channel"]] = r
        if r["f_m_hz"] > 0:
            rpm = 60 * r["f_r_hz"] if np.isfinite(r["f_r_hz"]) else self.rpm
            self.fm_points.append((rpm, r["f_m_hz"]))
        for a in r["alerts"]:
            k = (r["channel"], a["code"] or a["message"])
            if t - self.alert_seen.get(k, -1e9) < 10.0:
                continue
            self.alert_seen[k] = t
            if len(self.alert_seen) > 2000:                 # messages that carry numbers: keep it bounded
                self.alert_seen = {kk: tt for kk, tt in self.alert_seen.items() if t - tt < 10.0}
            self._alert(a["severity"], f"{r['channel']}: {a['message'] or a['code']}", t=t)

    def _alert(self, severity: str, text: str, *, t: float | None = None) -> None:
        self._at(self.t_latest if t is None else t)
        self.rec.log("alerts", rr.TextLog(text, level=LEVELS.get(severity.lower(), "INFO")))

    # ------------------------------------------------------------ periodic
    def _data_end(self) -> float | None:
        ends = [c.ring.t_end for c in self.ch.values() if c.ring.t_end is not None]
        if not ends:
            return None
        T = min(ends)
        return min(T, self.kp_end) if self.kp_end is not None else T

    def _maybe_analyse(self) -> None:
        T = self._data_end()
        if T is None:
            return
        if self.next_analysis is None:           # the first record is full (also when joining mid-run)
            self.next_analysis = T + self.opt.nperseg / max(c.fs for c in self.ch.values()) - 1e-9
        if T >= self.next_analysis:
            self.next_analysis = T + self.opt.analysis_s
            self._flush_series()
            self._analyse(T)
            if not self.live and T - self._t_status >= self.opt.status_s:
                self._log_status(T)

    def poll(self) -> None:
        """Wall-clock work of a live viewer: series out, status, static plots rewritten."""
        now = time.monotonic()
        if now - self._wall_flush >= 0.2:
            self._wall_flush = now
            self._flush_series()
        if now - self._wall_status >= self.opt.status_s:
            self._wall_status = now
            self._log_status(self.t_latest)
        if self.snapshots_live and now - self._wall_refresh >= self.opt.refresh_s:
            self._wall_refresh = now
            self.refresh(everything=False)
        self._model_ready()

    def finish(self) -> dict:
        """Everything still pending out; the summary of the session."""
        self._flush_series()
        T = self._data_end()
        if T is not None and self.next_analysis is not None and T > self.next_analysis - self.opt.analysis_s + 1e-6:
            self._analyse(T)
        if self.live and self._job is not None and self._job.poll() is None:
            self._job.terminate()                     # a live session ends now; the next one computes it
        self._model_ready(wait=True)
        self.refresh()
        self._log_status(self.t_latest)
        return self.summary()

    def summary(self) -> dict:
        return {**self.counts, "lag_p50_ms": self.lag.percentile_ms(50), "lag_p99_ms": self.lag.percentile_ms(99),
                "lag_max_ms": self.lag.max_s * 1e3, "rss_start_mb": self.rss_start_mb, "rss_mb": rss_mb(),
                "rss_max_mb": self.rss_max_mb, "data_s": self.t_latest}

    # ------------------------------------------------------------ time series out
    def _flush_series(self) -> None:
        for ch in self.ch.values():
            if not ch.pending:
                continue
            t = np.concatenate([p[0] for p in ch.pending])
            if len(t):
                base = f"timeseries/{ch.station}/{ch.name}"
                idx = [rr.TimeColumn(TIMELINE, timestamp=self._stamps(t))]
                self.rec.send_columns(f"{base}/max", indexes=idx,
                                      columns=rr.Scalars.columns(scalars=np.concatenate([p[2] for p in ch.pending])))
                self.rec.send_columns(f"{base}/min", indexes=idx,
                                      columns=rr.Scalars.columns(scalars=np.concatenate([p[1] for p in ch.pending])))
            ch.pending.clear()
        for path, buf in (("timeseries/speed/motor_rpm", self.speed_pending),
                          ("timeseries/speed/keyphasor_rpm", self.kp_pending),
                          ("status/truth/contact_fraction", self.truth_pending)):
            if buf:
                a = np.array(buf, float)
                self.rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, timestamp=self._stamps(a[:, 0]))],
                                      columns=rr.Scalars.columns(scalars=a[:, 1]))
                buf.clear()

    def _log_status(self, T: float) -> None:
        dt = max(T - self._t_status, 1e-9) if not self.live else self.opt.status_s
        c, c0 = self.counts, self._status_counts
        self._t_status = T
        rss = rss_mb()
        self.rss_max_mb = max(self.rss_max_mb, rss)
        self._at(T)
        samples_s = (c["samples"] - c0["samples"]) / dt
        self.rec.log("status/viewer/samples_per_s", rr.Scalars(samples_s))
        self.rec.log("status/viewer/rss_mb", rr.Scalars(rss))
        self.rec.log("status/viewer/dropped", rr.Scalars(float(c["dropped"] + c["missing"])))
        lag_ms = float(np.max(self._lag_window) * 1e3) if self._lag_window else 0.0
        if self.live:
            self.rec.log("status/viewer/lag_ms", rr.Scalars(lag_ms))
        self._lag_window = []
        self._status_counts = dict(c)
        st = self.rig_status
        rows = [
            ("rig", f"{self.rig_id} — {st.get('state', '?')}" + (f" ({st['message']})" if st.get("message") else "")),
            ("speed", f"{self.rpm:.0f} rpm" if np.isfinite(self.rpm) else "—"),
            ("rig publish lag", f"{st.get('lag_s', 0) * 1e3:.1f} ms, {st.get('overruns', 0)} overruns"
             if st else "—"),
            ("viewer lag", f"{lag_ms:.0f} ms (p50 {self.lag.percentile_ms(50):.0f}, p99 "
                           f"{self.lag.percentile_ms(99):.0f}, max {self.lag.max_s * 1e3:.0f} ms)"
             if self.live else "from a log"),
            ("rate", f"{samples_s / 1e3:.1f} kS/s, {len(self.ch)} channels"),
            ("dropped / missing / undecodable / refused",
             f"{c['dropped']} / {c['missing']} / {c['undecodable']} / {c['refused']}"),
            ("diag reports (skipped)", f"{c['diag']} ({c['diag_bad']})"),
            ("viewer memory", f"{rss:.0f} MB (start {self.rss_start_mb:.0f} MB)"),
        ]
        doc = "| | |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)
        self.rec.log("status/summary", rr.TextDocument(doc, media_type="text/markdown"), static=True)

    # ------------------------------------------------------------ analysis (every analysis_s of data)
    def _window_pulses(self, t0: float, t1: float) -> np.ndarray:
        p = np.fromiter(self.pulses, float, len(self.pulses))
        return p[(p >= t0) & (p <= t1)]

    def _analyse(self, T: float) -> None:
        o = self.opt
        chans = list(self.ch.values())
        if not chans:
            return
        fs = chans[0].fs
        n = o.nperseg                       # spectra keep one frequency axis: whole records only
        if min(c.ring.total for c in chans) < n:
            return
        pulses = self._window_pulses(T - n / fs, T)
        f_r = vd.speed_from_pulses(pulses)
        if not np.isfinite(f_r):
            f_r = self.rpm / 60.0 if np.isfinite(self.rpm) else float("nan")
        rpm = 60.0 * f_r
        self._at(T)
        # every analysis feeds Bode, map and peaks; spectra, orbits and shape go out every view_s
        show = T - self._t_view >= self.opt.view_s - 1e-6
        spectra = {}
        for ch in chans:
            got = ch.ring.last(n, T)
            if got is None:
                ch.vector = complex(np.nan, np.nan)
                continue
            x, t0 = got
            f, amp = vd.amplitude_spectrum(x, ch.fs)
            k = int(np.searchsorted(f, o.fmax_hz, side="right"))
            spectra[ch.name] = (f[:k], amp[:k])
            if show:
                self._log_spectrum(ch, f[:k], amp[:k], f_r)
            ch.vector = vd.order_vector(x, ch.fs, t0, pulses)
            if np.isfinite(rpm) and np.isfinite(ch.vector.real):
                a, ph = vd.amplitude_phase(ch.vector)
                ch.bode.append((rpm, a, ph))
        if o.map_channel in spectra and 0 <= rpm <= self.rpm_max:
            f, amp = spectra[o.map_channel]
            if self.map is None or self.map.n_freq != len(f):
                self.map = vd.RpmMap(self.rpm_max, o.rpm_step, len(f))
                self.map_f = f
            self.map.add(rpm, amp)
            pk_f, pk_a = vd.spectral_peaks(f, amp, n=8, floor_db=-40.0)
            keep = pk_f <= o.campbell_fmax_hz
            self.peaks[int(round(rpm / o.rpm_step))] = (rpm, np.column_stack([pk_f[keep], pk_a[keep]]))
        if show:
            self._t_view = T
            self._orbits(T, pulses, f_r)
            self._shape(rpm, f_r)

    def _log_spectrum(self, ch: _Channel, f: np.ndarray, amp: np.ndarray, f_r: float) -> None:
        base = f"spectrum/{ch.name}"
        df = f[1] - f[0] if len(f) > 1 else 1.0
        if not ch.abscissa_logged:
            ch.abscissa_logged = True
            # the frequency axis once (static); values alone over time
            self.rec.log(f"{base}/amplitude", [
                rr.components.TensorDataBatch(f.astype(np.float32)).described(rr.BarChart.descriptor_abscissa()),
                rr.components.LengthBatch(np.full(len(f), df, np.float32)).described(rr.BarChart.descriptor_widths()),
                rr.components.ColorBatch([COLORS.get(ch.name, WHITE)]).described(rr.BarChart.descriptor_color()),
            ], static=True)
        self.rec.log(f"{base}/amplitude", rr.BarChart.from_fields(values=amp.astype(np.float32)))
        top = float(amp.max()) if len(amp) else 1.0
        _, fo = vd.order_markers(f_r, self.opt.fmax_hz)
        self.rec.log(f"{base}/orders", rr.BarChart(np.full(len(fo), top, np.float32), abscissa=fo,
                                                   widths=np.full(len(fo), 0.6 * df, np.float32), color=GREY))
        r = self.diag.get(ch.name)
        fresh = r is not None and r["f_m_hz"] > 0 and self.t_latest - r["t_s"] < 10.0
        if fresh or ch.name in self.diag:
            f_rr = r["f_r_hz"] if np.isfinite(r["f_r_hz"]) else f_r
            _, fm = vd.sideband_markers(r["f_m_hz"], f_rr, self.opt.fmax_hz) if fresh else ([], np.zeros(0))
            self.rec.log(f"{base}/fm_sidebands", rr.BarChart(np.full(len(fm), top, np.float32), abscissa=fm,
                                                             widths=np.full(len(fm), 0.6 * df, np.float32),
                                                             color=MAGENTA))

    def _station_channels(self, st: str) -> tuple[_Channel, _Channel] | None:
        cs = [c for c in self.ch.values() if c.station == st]
        v = next((c for c in cs if c.direction == "v"), None)
        h = next((c for c in cs if c.direction == "h"), None)
        return (v, h) if v is not None and h is not None else None

    def _displacement_um(self, ch: _Channel, x: np.ndarray) -> np.ndarray:
        """µm (probes) or µm from mm/s (velocity pickups, integrated)."""
        if ch.quantity == "velocity":
            return vd.integrate(x, ch.fs) * 1e3
        return x

    def _vector_um(self, ch: _Channel, f_r: float) -> complex:
        if ch.quantity == "velocity":
            return ch.vector / (1j * 2 * np.pi * f_r) * 1e3 if f_r > 0 else complex(np.nan, np.nan)
        return ch.vector

    def _orbits(self, T: float, pulses: np.ndarray, f_r: float) -> None:
        for st in STATIONS:
            pair = self._station_channels(st)
            if pair is None:
                continue
            v, h = pair
            p = pulses[-(self.opt.orbit_revs + 1):]
            n = int(round((T - p[0]) * v.fs)) if len(p) >= 2 else int(min(v.fs * 0.1, v.ring.total))
            gv, gh = v.ring.last(n, T), h.ring.last(n, T)
            if gv is None or gh is None or n < 8:
                continue
            (xv, t0), (xh, _) = gv, gh
            y, z = vd.orbit_yz(self._displacement_um(v, xv), self._displacement_um(h, xh), v.angle_deg, h.angle_deg)
            y, z = y - y.mean(), z - z.mean()      # the AC orbit, centred like the 1X ellipse
            step = max(1, len(y) // 800)           # ≤ 800 points: full rate up to 200 samples/rev
            Y, Z = vd.orbit_yz(np.array([self._vector_um(v, f_r)]), np.array([self._vector_um(h, f_r)]),
                               v.angle_deg, h.angle_deg)
            ey, ez = vd.ellipse(Y[0], Z[0])
            lim = nice_limit(max(np.max(np.abs(y)), np.max(np.abs(z)), 1e-3))
            ax = Axes2D((-lim, lim), (-lim, lim), **ORBIT_AX)
            base = f"orbit/{st}"
            self._log_axes(base, ax, "z (µm) →", "↑ y (µm)", "", x_ticks=[-lim, 0, lim], y_ticks=[-lim, 0, lim],
                           static=False)
            self.rec.log(f"{base}/raw", rr.LineStrips2D([ax.to_canvas(z[::step], y[::step])], colors=[COLORS.get(v.name, WHITE)],
                                                        radii=rr.Radius.ui_points(1.0)))
            if np.all(np.isfinite(ey)):
                self.rec.log(f"{base}/1x", rr.LineStrips2D([ax.to_canvas(ez, ey)], colors=[WHITE],
                                                           radii=rr.Radius.ui_points(1.5)))
            ip = np.rint((p - t0) * v.fs).astype(int)
            ip = ip[(ip >= 0) & (ip < len(y))]
            self.rec.log(f"{base}/keyphasor", rr.Points2D(ax.to_canvas(z[ip], y[ip]), colors=[ORANGE],
                                                          radii=rr.Radius.ui_points(4.0)))

    # ------------------------------------------------------------ linear model: shape and Campbell
    def _ensure_model(self) -> bool:
        if self.model is None:
            try:
                from sim.model import build_model

                self.model = build_model(self.cfg)
                self._nodes = vd.node_lines(self.model)
            except Exception as e:  # noqa: BLE001 - a config the model cannot build: no shape, no Campbell
                self.model = False
                self._alert("warn", f"viewer: no linear model for the shape and Campbell ({e})")
            else:
                self._log_shape_static()
                self._start_model_job()
        if self._ods is None and self._job is not None:
            self._model_ready(wait_ods=not self.live)       # a log waits the second it takes
        return bool(self.model)

    def _shape(self, rpm: float, f_r: float) -> None:
        if not (np.isfinite(rpm) and rpm > 0) or not self._ensure_model():
            return
        m = self.model
        if self._ods is None:
            return
        speeds, table = self._ods
        Q = table[int(np.argmin(np.abs(speeds - rpm)))]     # the model's shape at the nearest grid speed
        # measured 1X displacement (m) at the stations, where both channels are there
        model_at, measured, where = [], [], {}
        for st in STATIONS:
            pair = self._station_channels(st)
            if pair is None or st not in m.stations or isinstance(m.stations[st], tuple):
                continue
            v, h = pair
            Y, Z = vd.orbit_yz(np.array([self._vector_um(v, f_r)]), np.array([self._vector_um(h, f_r)]),
                               v.angle_deg, h.angle_deg)
            iy, iz = m.stations[st]
            model_at += [Q[iy], Q[iz]]
            measured += [Y[0] * 1e-6, Z[0] * 1e-6]
            where[st] = (Y[0] * 1e-6, Z[0] * 1e-6)
        alpha = vd.fit_shape(np.array(model_at), np.array(measured))
        Qs = alpha * Q
        x_r, idx_r = self._nodes["rotor"]
        peak = float(np.max(np.abs(Qs[idx_r]))) if len(idx_r) else 0.0
        if not peak > 0:
            return
        # one display scale per order of magnitude, so the picture does not breathe
        S = 0.05 / nice_limit(peak)
        if self._ods_scale != S:
            self._ods_scale = S
        self._at(self.t_latest)
        th = np.linspace(0, 2 * np.pi, 25)
        e = np.exp(1j * th)

        def deflected(idx, x, r0=0.0):
            return np.column_stack([x, r0 + S * np.real(Qs[idx[:, 0]]), S * np.real(Qs[idx[:, 1]])])

        def orbits(idx, x, r0=0.0):
            return [np.column_stack([np.full(len(th), xi), r0 + S * np.real(Qs[iy] * e), S * np.real(Qs[iz] * e)])
                    for xi, (iy, iz) in zip(x, idx)]

        self.rec.log("shape/rotor/deflected", rr.LineStrips3D([deflected(idx_r, x_r)], colors=[ORANGE],
                                                               radii=rr.Radius.ui_points(2.5)))
        self.rec.log("shape/rotor/orbits", rr.LineStrips3D(orbits(idx_r, x_r), colors=[(200, 140, 60)],
                                                            radii=rr.Radius.ui_points(0.7)))
        if "casing" in self._nodes:
            x_c, idx_c = self._nodes["casing"]
            r = self._casing_r
            self.rec.log("shape/casing/deflected", rr.LineStrips3D(
                [deflected(idx_c, x_c, r), deflected(idx_c, x_c, -r)], colors=[(120, 200, 255)],
                radii=rr.Radius.ui_points(2.0)))
        strips, labels = [], []
        for st, (Y, Z) in where.items():
            xs = self._station_x.get(st)
            if xs is None or not (np.isfinite(Y) and np.isfinite(Z)):
                continue
            r0 = self._casing_r if st == "frame3" else 0.0
            strips.append(np.column_stack([np.full(len(th), xs), r0 + S * np.real(Y * e), S * np.real(Z * e)]))
            labels.append(st)
        if strips:
            self.rec.log("shape/stations/measured", rr.LineStrips3D(strips, colors=[WHITE],
                                                                   radii=rr.Radius.ui_points(1.5)))
        self.rec.log("shape/info", rr.TextDocument(
            f"**1X operating deflection shape** at {rpm:.0f} rpm, at the keyphasor instant; "
            f"deflection ×{S:,.0f} (peak {peak * 1e6:.1f} µm on the rotor).\n\n"
            f"Linear model's unbalance response scaled to the {len(measured)} measured 1X vectors "
            f"(|α| = {abs(alpha):.2f}); white: measured 1X orbits.", media_type="text/markdown"))

    def _log_shape_static(self) -> None:
        cfg = self.cfg
        x_r, _ = self._nodes["rotor"]
        self.rec.log("shape", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        self.rec.log("shape/rotor/axis", rr.LineStrips3D([np.column_stack([x_r, 0 * x_r, 0 * x_r])],
                                                         colors=[GREY], radii=rr.Radius.ui_points(1.0)), static=True)
        th = np.linspace(0, 2 * np.pi, 49)
        rings, names = [], []
        for d in cfg.get("rotor", {}).get("disks", []):
            r = float(np.sqrt(2 * d["Ip"] / d["mass"])) if d.get("mass") else 0.08
            rings.append(np.column_stack([np.full(len(th), d["x"]), r * np.cos(th), r * np.sin(th)]))
            names.append(d["name"])
        if rings:
            self.rec.log("shape/rotor/disks", rr.LineStrips3D(rings, colors=[(170, 170, 180)],
                                                              radii=rr.Radius.ui_points(1.0)), static=True)
        cas = cfg.get("stator", {}).get("casing", {})
        self._casing_r = float(cas.get("r_out", 0.12))
        self._station_x = {d["name"]: float(d["x"]) for d in cfg.get("rotor", {}).get("disks", [])}
        sup = [k for k in cfg if k.startswith("support") and isinstance(cfg[k], dict) and "x" in cfg[k]]
        for s in sup:
            self._station_x[s] = float(cfg[s]["x"])
        if "support3" in self._station_x:
            self._station_x["frame3"] = self._station_x["support3"]
        if cas:
            x0, x1, r = float(cas["x"]), float(cas["x"]) + float(cas["length"]), self._casing_r
            xs = [x0, x1] + [self._station_x[s] for s in sup]
            wire_ = [np.column_stack([np.full(len(th), xi), r * np.cos(th), r * np.sin(th)]) for xi in xs]
            for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
                wire_.append(np.array([[x0, r * np.cos(a), r * np.sin(a)], [x1, r * np.cos(a), r * np.sin(a)]]))
            self.rec.log("shape/casing/wireframe", rr.LineStrips3D(wire_, colors=[(70, 80, 95)],
                                                                  radii=rr.Radius.ui_points(0.6)), static=True)
        if sup:
            self.rec.log("shape/supports", rr.Points3D([[self._station_x[s], -self._casing_r, 0] for s in sup],
                                                       labels=[s[len("support"):] + "#" for s in sup],
                                                       colors=[(150, 150, 150)], radii=rr.Radius.ui_points(5.0)),
                         static=True)

    def _start_model_job(self) -> None:
        """The linear model's 1X shapes and Campbell diagram: from ``--campbell`` and the
        cache, else from a child process (niced, one BLAS thread) that writes them there."""
        if self.opt.campbell_file is not None:
            try:
                doc = wire.json_value(Path(self.opt.campbell_file).read_bytes())
                if not isinstance(doc, dict) or not isinstance(doc.get("campbell", {}), dict):
                    raise ValueError("not the JSON of rig modal --json")
                self.campbell = doc
            except (OSError, ValueError) as e:
                self._alert("warn", f"--campbell {self.opt.campbell_file}: {e}")
        ods_speeds = np.arange(0.0, self.rpm_max + 1e-9, self.opt.ods_rpm_step)
        camp_speeds = np.linspace(0.0, self.rpm_max, self.opt.campbell_speeds)
        self._ods_path = _cache_path("ods", self.cfg, ods_speeds, 0.0, ".npz")
        self._campbell_path = _cache_path("campbell", self.cfg, camp_speeds, self.opt.campbell_fmax_hz, ".json")
        self._load_model_files()
        if self._ods is not None and self.campbell is not None:
            return
        job = {"cfg": self.cfg, "ods_speeds_rpm": ods_speeds.tolist(), "ods_path": str(self._ods_path),
               "campbell_speeds_rpm": camp_speeds.tolist(), "fmax_hz": self.opt.campbell_fmax_hz,
               "campbell_path": None if self.campbell is not None else str(self._campbell_path)}
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._job = subprocess.Popen(
            [sys.executable, "-c", "import json, sys; from rig.viewer_data import model_job; "
                                   "model_job(**json.load(sys.stdin))"],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, text=True)
        self._job.stdin.write(json.dumps(job, default=str))
        self._job.stdin.close()
        threading.Thread(target=self._read_job_err, args=(self._job,), daemon=True).start()

    def _read_job_err(self, proc) -> None:
        self._job_err = proc.stderr.read().strip()

    def _load_model_files(self) -> None:
        if self._ods is None and self._ods_path is not None and self._ods_path.exists():
            with contextlib.suppress(OSError, ValueError, KeyError):
                with np.load(self._ods_path, allow_pickle=False) as z:
                    self._ods = (z["speeds_rpm"], z["Q"])
        if self.campbell is None and self._campbell_path is not None and self._campbell_path.exists():
            with contextlib.suppress(OSError, ValueError):
                self.campbell = json.loads(self._campbell_path.read_text())

    def _model_ready(self, wait: bool = False, wait_ods: bool = False) -> None:
        p = self._job
        if p is not None:
            t_end = time.monotonic() + 120.0
            while wait_ods and self._ods is None and p.poll() is None and time.monotonic() < t_end:
                time.sleep(0.05)
                self._load_model_files()
            if wait:
                p.wait()
            self._load_model_files()
            if p.poll() is not None:
                self._job = None
                if p.returncode != 0 and (self._ods is None or self.campbell is None):
                    err = self._job_err.splitlines()[-1] if self._job_err else ""
                    self._alert("warn", f"viewer: linear model work failed (exit code {p.returncode}"
                                        + (f": {err}" if err else "") + ")")
        if self.campbell is not None and not self._campbell_logged:
            self._campbell_logged = True
            self._log_campbell_model()

    # ------------------------------------------------------------ static plots
    def _log_axes(self, base: str, ax: Axes2D, xlabel: str, ylabel: str, title: str, *, static: bool = True,
                  x_ticks=None, y_ticks=None, name: str = "axes") -> None:
        strips, pos, text = ax.grid(x_ticks=x_ticks, y_ticks=y_ticks)
        tp = ax.title_positions()
        self.rec.log(f"{base}/{name}/grid", rr.LineStrips2D(strips, colors=[(55, 55, 62)],
                                                            radii=rr.Radius.ui_points(0.5), draw_order=-10.0),
                     static=static)
        self.rec.log(f"{base}/{name}/box", rr.LineStrips2D([ax.box()], colors=[(150, 150, 160)],
                                                           radii=rr.Radius.ui_points(1.0), draw_order=-9.0),
                     static=static)
        self.rec.log(f"{base}/{name}/ticks", rr.Points2D(pos, labels=text, show_labels=True, colors=[(170, 170, 180)],
                                                         radii=rr.Radius.ui_points(0.1)), static=static)
        pos, text = zip(*((tp[k], t) for k, t in (("x", xlabel), ("y", ylabel), ("title", title)) if t))
        self.rec.log(f"{base}/{name}/titles", rr.Points2D(np.stack(pos), labels=list(text), show_labels=True,
                                                          colors=[(210, 210, 220)], radii=rr.Radius.ui_points(0.1)),
                     static=static)

    def _campbell_axes(self) -> Axes2D:
        return Axes2D((0.0, self.rpm_max), (0.0, self.opt.campbell_fmax_hz), **WIDE_AX)

    def _map_axes(self) -> Axes2D:
        return Axes2D((0.0, self.opt.fmax_hz), (0.0, self.rpm_max), **WIDE_AX)

    def _log_static_layout(self) -> None:
        """Axes of the plots that are not over time (again when the rpm range is known)."""
        ax = self._campbell_axes()
        self._log_axes("campbell", ax, "speed (rpm)", "frequency (Hz)", "")
        legend = [("model: forward whirl", WHIRL_COLORS["F"]), ("model: backward whirl", WHIRL_COLORS["B"]),
                  ("model: stator", WHIRL_COLORS["S"]), (f"measured peaks ({self.opt.map_channel})", ORANGE),
                  ("f_M (diagnostics)", MAGENTA)]
        self.rec.log("campbell/legend", rr.Points2D(
            [[ax.u0 + 1.12 * ax.w, ax.v0 + (0.07 + 0.09 * i) * ax.h] for i in range(len(legend))],
            labels=[t for t, _ in legend], colors=[c for _, c in legend], show_labels=True,
            radii=rr.Radius.ui_points(4.0)), static=True)
        strips, labels = [], []
        for k in (1, 2, 3, 4):
            f_end = min(k * self.rpm_max / 60, self.opt.campbell_fmax_hz)
            strips.append(ax.to_canvas([0, f_end * 60 / k], [0, f_end]))
            labels.append(f"{k}X")
        self.rec.log("campbell/orders", rr.LineStrips2D(strips, colors=[GREY], labels=labels, show_labels=True,
                                                        radii=rr.Radius.ui_points(0.8)), static=True)
        ax = self._map_axes()
        self._log_axes("waterfall", ax, "frequency (Hz)", "speed (rpm)", "")
        strips, labels = [], []
        for k in (1, 2, 3, 4, 5):
            rpm_end = min(self.rpm_max, self.opt.fmax_hz * 60 / k)
            strips.append(ax.to_canvas([0, k * rpm_end / 60], [0, rpm_end]))
            labels.append(f"{k}X")
        self.rec.log("waterfall/orders", rr.LineStrips2D(strips, colors=[(200, 200, 200, 150)],
                                                         radii=rr.Radius.ui_points(0.5), draw_order=5.0), static=True)
        self.rec.log("waterfall/order_labels", rr.Points2D(np.array([st[-1] for st in strips]) + [8.0, -8.0],
                                                           labels=labels, show_labels=True, colors=[(200, 200, 200)],
                                                           radii=rr.Radius.ui_points(0.1)), static=True)
        for group in ("displacement", "velocity"):
            unit = "µm" if group == "displacement" else "mm/s"
            self._log_axes(f"bode/{group}", Axes2D((0.0, self.rpm_max), (0.0, 1.0), **BODE_AMP),
                           "", f"1X ({unit} pk)", "", y_ticks=[], name="amplitude_axes")
            self._log_axes(f"bode/{group}", Axes2D((0.0, self.rpm_max), (0.0, 360.0), **BODE_PHASE),
                           "speed (rpm)", "phase lag (°)", "", y_ticks=[0, 90, 180, 270, 360], name="phase_axes")

    def _log_campbell_model(self) -> None:
        doc = self.campbell
        c = doc.get("campbell", {})
        ax = self._campbell_axes()
        for w, name in (("F", "forward"), ("B", "backward"), ("S", "stator")):
            pts = [(s, f) for s, fs, ws in zip(c.get("speeds_rpm", []), c.get("frequencies_hz", []), c.get("whirl", []))
                   for f, ww in zip(fs, ws) if ww == w and f <= self.opt.campbell_fmax_hz and s <= self.rpm_max]
            if pts:
                a = np.array(pts)
                self.rec.log(f"campbell/model/{name}", rr.Points2D(ax.to_canvas(a[:, 0], a[:, 1]),
                                                                   colors=[WHIRL_COLORS[w]],
                                                                   radii=rr.Radius.ui_points(3.0)), static=True)
        crit = [s for s in doc.get("critical_speeds_rpm", []) if s <= self.rpm_max]
        if crit:
            self.rec.log("campbell/critical", rr.Points2D(ax.to_canvas(crit, np.array(crit) / 60.0),
                                                          labels=[f"{s:.0f} rpm" for s in crit], show_labels=True,
                                                          colors=[WHITE], radii=rr.Radius.ui_points(6.0)),
                         static=True)
        fst = doc.get("stator_mode_hz")
        if fst:
            self.rec.log("campbell/stator_mode", rr.LineStrips2D(
                [ax.to_canvas([0, self.rpm_max], [fst, fst])], colors=[WHIRL_COLORS["S"]],
                labels=[f"3# Frame {fst:.1f} Hz"], show_labels=True, radii=rr.Radius.ui_points(0.8)), static=True)

    def refresh(self, *, everything: bool = True) -> None:
        """Rewrite the plots that are not over time: full-rate timebase, rpm–frequency map,
        measured Campbell peaks, Bode. Static entities, overwritten in place (the viewer
        keeps the last; a gRPC server's buffer keeps them within its memory limit)."""
        self._n_refresh += 1
        self._refresh_timebase()
        if self.map is not None and (everything or self._n_refresh % self.opt.map_every == 0):
            ax = self._map_axes()
            img = self.map.rgb()
            f = self.map_f
            # map pixel (column j, row i) covers f[j] ± df/2, rpm of row (top = highest)
            df = f[1] - f[0] if len(f) > 1 else 1.0
            n_rows = img.shape[0]
            rpm_top = (n_rows - 0.5) * self.opt.rpm_step
            u0, v0 = ax.to_canvas(f[0] - df / 2, rpm_top)[0]
            u1, v1 = ax.to_canvas(f[-1] + df / 2, -0.5 * self.opt.rpm_step)[0]
            self.rec.log("waterfall/map", rr.Image(img, draw_order=-20.0), rr.Transform3D(
                translation=[float(u0), float(v0), 0.0],
                scale=[float(u1 - u0) / img.shape[1], float(v1 - v0) / img.shape[0], 1.0]), static=True)
        if self.peaks:
            ax = self._campbell_axes()
            pts = np.concatenate([np.column_stack([np.full(len(a), r), a[:, 0]]) for r, a in self.peaks.values()
                                  if len(a)] or [np.zeros((0, 2))])
            self.rec.log("campbell/measured", rr.Points2D(ax.to_canvas(pts[:, 0], pts[:, 1]), colors=[ORANGE],
                                                          radii=rr.Radius.ui_points(2.0)), static=True)
        if self.fm_points:
            a = np.array(self.fm_points)
            ax = self._campbell_axes()
            self.rec.log("campbell/fm", rr.Points2D(ax.to_canvas(a[:, 0], a[:, 1]), colors=[MAGENTA],
                                                    radii=rr.Radius.ui_points(3.0)), static=True)
            axm = self._map_axes()
            self.rec.log("waterfall/fm", rr.Points2D(axm.to_canvas(a[:, 1], a[:, 0]), colors=[MAGENTA],
                                                     radii=rr.Radius.ui_points(2.0)), static=True)
        self._refresh_bode()

    def _refresh_bode(self) -> None:
        for group, quantity in (("displacement", "displacement"), ("velocity", "velocity")):
            chans = [c for c in self.ch.values() if c.quantity == quantity and c.bode]
            if not chans:
                continue
            top = nice_limit(max(max(b[1] for b in c.bode) for c in chans))
            ax_a = Axes2D((0.0, self.rpm_max), (0.0, top), **BODE_AMP)
            ax_p = Axes2D((0.0, self.rpm_max), (0.0, 360.0), **BODE_PHASE)
            unit = chans[0].unit
            self._log_axes(f"bode/{group}", ax_a, "", f"1X ({unit} pk)", "", name="amplitude_axes")
            self.rec.log(f"bode/{group}/legend", rr.Points2D(
                [[ax_a.u0 + ax_a.w * 1.1, ax_a.v0 + (0.1 + 0.22 * i) * ax_a.h] for i in range(len(chans))],
                labels=[c.name for c in chans], colors=[COLORS.get(c.name, WHITE) for c in chans],
                show_labels=True, radii=rr.Radius.ui_points(4.0)), static=True)
            for c in chans:
                b = np.array(c.bode)
                self.rec.log(f"bode/{group}/{c.name}/amplitude", rr.LineStrips2D(
                    [ax_a.to_canvas(b[:, 0], b[:, 1])], colors=[COLORS.get(c.name, WHITE)],
                    radii=rr.Radius.ui_points(1.2)), static=True)
                self.rec.log(f"bode/{group}/{c.name}/phase", rr.Points2D(
                    ax_p.to_canvas(b[:, 0], b[:, 2]), colors=[COLORS.get(c.name, WHITE)],
                    radii=rr.Radius.ui_points(1.5)), static=True)

    def _refresh_timebase(self) -> None:
        T = self._data_end()
        if T is None:
            return
        for st in STATIONS:
            chans = [c for c in self.ch.values() if c.station == st]
            if not chans:
                continue
            fs = chans[0].fs
            n = int(min(self.opt.raw_window_s * fs, min(c.ring.total for c in chans), chans[0].ring.cap))
            data = {c.name: c.ring.last(n, T) for c in chans}
            data = {k: v for k, v in data.items() if v is not None}
            if not data or n < 2:
                continue
            lim = nice_limit(max(float(np.max(np.abs(x))) for x, _ in data.values()))
            ax = Axes2D((-n / fs, 0.0), (-lim, lim), **TIMEBASE_AX)
            unit = chans[0].unit
            base = f"timebase/{st}"
            self._log_axes(base, ax, f"time before the latest sample (s), {n} samples at {fs:g} Hz", unit, "",
                           y_ticks=[-lim, -lim / 2, 0, lim / 2, lim])
            t_rel = (np.arange(n) - n) / fs
            names = list(data)
            self.rec.log(f"{base}/legend", rr.Points2D(
                [[ax.u0 + ax.w * 1.07, ax.v0 + (0.15 + 0.2 * i) * ax.h] for i in range(len(names))] +
                [[ax.u0 + ax.w * 1.07, ax.v0 + (0.15 + 0.2 * len(names)) * ax.h]],
                labels=names + ["keyphasor"], colors=[COLORS.get(nm, WHITE) for nm in names] + [ORANGE],
                show_labels=True, radii=rr.Radius.ui_points(4.0)), static=True)
            for name, (x, _) in data.items():
                self.rec.log(f"{base}/{name}", rr.LineStrips2D([ax.to_canvas(t_rel, x)], colors=[COLORS.get(name, WHITE)],
                                                               radii=rr.Radius.ui_points(0.6)), static=True)
            p = self._window_pulses(T - n / fs, T) - T
            strips = [ax.to_canvas([q, q], [lim * 0.85, lim]) for q in p]
            self.rec.log(f"{base}/keyphasor", rr.LineStrips2D(strips, colors=[ORANGE], radii=rr.Radius.ui_points(1.0)),
                         static=True)


def _cache_path(kind: str, cfg: dict, speeds: np.ndarray, fmax: float, suffix: str) -> Path:
    """Where the linear model's results for this config and grid are kept between sessions."""
    key = hashlib.sha256(json.dumps([cfg, list(map(float, speeds)), fmax], sort_keys=True, default=str).encode())
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "virtual-rotor-rig"
    return root / f"{kind}-{key.hexdigest()[:16]}{suffix}"


# ---------------------------------------------------------------- layout

UNITS = {"disk1": "µm", "disk2": "µm", "support3": "mm/s", "frame3": "mm/s"}


def _bounds(*axes: Axes2D) -> rrb.VisualBounds2D:
    us, vs = zip(*(a.bounds() for a in axes))
    return rrb.VisualBounds2D(x_range=[min(u[0] for u in us), max(u[1] for u in us)],
                              y_range=[min(v[0] for v in vs), max(v[1] for v in vs)])


def blueprint(opt: ViewOptions | None = None) -> rrb.Blueprint:
    """The layout at start: an overview tab like a machinery engineer's screen (time series,
    spectra, orbits, Bode, rpm–frequency map, Campbell, deflection shape, alerts, status)
    and a tab per family of plots."""
    opt = opt or ViewOptions()
    window = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-opt.window_s),
                                  end=rrb.TimeRangeBoundary.cursor_relative())
    legend = rrb.PlotLegend("LeftTop")

    def ts(st: str, legend: rrb.PlotLegend = rrb.PlotLegend(visible=False)) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=f"timeseries/{st}", name=f"{st} ({UNITS[st]}, min/max; v dark, h light)",
                                  time_ranges=[window], plot_legend=legend)

    def speed() -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin="timeseries/speed", name="speed (rpm): motor, keyphasor",
                                  time_ranges=[window], plot_legend=legend)

    def spectrum(ch: str, legend: rrb.PlotLegend = rrb.PlotLegend(visible=False)) -> rrb.BarChartView:
        st = ch.rpartition("_")[0]
        return rrb.BarChartView(origin=f"spectrum/{ch}", name=f"spectrum {ch} ({UNITS.get(st, '')} pk): "
                                f"orders grey, f_M ± k·f_r magenta", plot_legend=legend)

    def orbit(st: str) -> rrb.Spatial2DView:
        return rrb.Spatial2DView(origin=f"orbit/{st}", name=f"orbit {st} (µm)",
                                 visual_bounds=_bounds(Axes2D((-1, 1), (-1, 1), **ORBIT_AX)))

    def timebase(st: str) -> rrb.Spatial2DView:
        u, v = Axes2D((0, 1), (0, 1), **TIMEBASE_AX).bounds(right=1.4)
        return rrb.Spatial2DView(origin=f"timebase/{st}", name=f"timebase {st} ({UNITS[st]}, full rate, "
                                 f"last {opt.raw_window_s:g} s)", visual_bounds=rrb.VisualBounds2D(x_range=u, y_range=v))

    def bode(group: str, legend: bool = True) -> rrb.Spatial2DView:
        a, p = Axes2D((0, 1), (0, 1), **BODE_AMP), Axes2D((0, 1), (0, 1), **BODE_PHASE)
        (u0, u1), (v0, _) = a.bounds(right=1.6 if legend else 0.4)
        _, (_, v1) = p.bounds()
        return rrb.Spatial2DView(origin=f"bode/{group}", name=f"1X Bode: {group}",
                                 contents=["$origin/**"] + ([] if legend else ["- $origin/legend"]),
                                 visual_bounds=rrb.VisualBounds2D(x_range=[u0, u1], y_range=[v0, v1]))

    def waterfall() -> rrb.Spatial2DView:
        return rrb.Spatial2DView(origin="waterfall", name=f"rpm–frequency map ({opt.map_channel})",
                                 visual_bounds=_bounds(Axes2D((0, 1), (0, 1), **WIDE_AX)))

    def campbell(legend: bool = True) -> rrb.Spatial2DView:
        u, v = Axes2D((0, 1), (0, 1), **WIDE_AX).bounds(right=2.0 if legend else 0.4)
        name = "Campbell diagram (linear model) + measured" + ("" if legend else
                                                              ": F red, B blue, stator green, peaks orange")
        return rrb.Spatial2DView(origin="campbell", name=name,
                                 contents=["$origin/**"] + ([] if legend else ["- $origin/legend"]),
                                 visual_bounds=rrb.VisualBounds2D(x_range=u, y_range=v))

    def shape() -> rrb.Spatial3DView:
        return rrb.Spatial3DView(origin="shape", name="1X operating deflection shape",
                                 eye_controls=rrb.EyeControls3D(position=[0.3, 0.3, 0.9],
                                                                look_target=[0.56, -0.02, 0.0], eye_up=[0, 1, 0]))

    def alerts() -> rrb.TextLogView:
        return rrb.TextLogView(origin="alerts", name="alerts")

    def summary() -> rrb.TextDocumentView:
        return rrb.TextDocumentView(origin="status/summary", name="status")

    overview = rrb.Vertical(
        rrb.Horizontal(
            rrb.Vertical(speed(), *(ts(s) for s in STATIONS)),
            rrb.Vertical(spectrum("disk2_v"), spectrum("support3_v"), spectrum("frame3_v")),
            rrb.Vertical(rrb.Grid(*(orbit(s) for s in STATIONS), grid_columns=2), bode("displacement", False),
                         row_shares=[2, 1]),
            column_shares=[1.3, 1.2, 1.0]),
        rrb.Horizontal(waterfall(), campbell(False), shape(), rrb.Vertical(summary(), alerts()),
                       column_shares=[1, 1, 1.1, 0.9]),
        row_shares=[2.3, 1], name="Overview")
    tabs = rrb.Tabs(
        overview,
        rrb.Horizontal(rrb.Vertical(speed(), *(ts(s, legend) for s in STATIONS)),
                       rrb.Vertical(*(timebase(s) for s in STATIONS)), name="Time series"),
        rrb.Grid(*(spectrum(c, rrb.PlotLegend("RightTop")) for c in wire.CHANNELS), grid_columns=2,
                 name="Spectra"),
        rrb.Horizontal(rrb.Grid(*(orbit(s) for s in STATIONS), grid_columns=2),
                       rrb.Vertical(shape(), rrb.TextDocumentView(origin="shape/info", name="shape"),
                                    row_shares=[4, 1]), name="Orbits & shape"),
        rrb.Grid(waterfall(), campbell(), bode("displacement"), bode("velocity"), grid_columns=2,
                 name="Run-up"),
        rrb.Horizontal(rrb.Vertical(summary(), alerts()),
                       rrb.Vertical(rrb.TimeSeriesView(origin="status/viewer", name="viewer status"),
                                    rrb.TimeSeriesView(origin="status/rig", name="rig status"),
                                    rrb.TimeSeriesView(origin="status/truth", name="ground truth: CRB contact")),
                       name="Status"),
        active_tab=0)
    return rrb.Blueprint(tabs, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="following"),
                         auto_layout=False, auto_views=False)


# ---------------------------------------------------------------- where it shows

def rerun_executable() -> str:
    """The ``rerun`` binary of the installed rerun-sdk (``RERUN_CLI_PATH`` if set), else the
    ``rerun`` launcher next to the interpreter or on PATH. The binary itself, so that ending
    the process we started ends the viewer (the launcher would leave it running)."""
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
        if binary.is_file() and sys.platform != "darwin":
            return str(binary)
    except ImportError:
        pass
    here = Path(sys.executable).parent / "rerun"
    if here.exists():
        return str(here)
    found = shutil.which("rerun")
    if found is None:
        raise ValueError("input: the 'rerun' executable was not found (pip install rerun-sdk)")
    return found


def viewer_env(env: dict | None = None) -> dict:
    """The environment of the Rerun processes: usage analytics off unless the user turned
    them on (RERUN_ANALYTICS=1)."""
    env = dict(os.environ if env is None else env)
    if not env.get("RERUN_ANALYTICS"):
        env["RERUN_ANALYTICS"] = "0"
    return env


def has_display(env: dict | None = None, platform: str | None = None) -> bool:
    env = os.environ if env is None else env
    platform = platform or sys.platform
    return platform in ("darwin", "win32") or bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def default_mode(from_log: bool, env: dict | None = None, platform: str | None = None) -> str:
    """``spawn`` where a display exists; otherwise ``save`` for a log, ``web`` live."""
    if has_display(env, platform):
        return "spawn"
    return "save" if from_log else "web"


def _listening(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.3)
        return s.connect_ex((host, port)) == 0


def _wait_listening(host: str, port: int, proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if _listening(host, port):
            return
        if proc.poll() is not None:
            raise ValueError(f"input: rerun exited with code {proc.returncode} before listening on {host}:{port}")
        time.sleep(0.1)
    raise ValueError(f"input: rerun did not listen on {host}:{port} within {timeout_s:.0f} s")


def _loopback(bind: str) -> str:
    return "127.0.0.1" if bind in ("0.0.0.0", "::", "") else bind


@dataclass
class Sink:
    """Where a recording goes: the stream, what to tell the user, a child process to end."""
    rec: rr.RecordingStream
    mode: str
    where: str
    proc: subprocess.Popen | None = None

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
        if self.mode == "save":
            optimize_rrd(Path(self.where))
        if self.proc is not None and self.mode == "web":
            # the server we started, with anything it started (its own process group)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)


def open_sink(mode: str, *, opt: ViewOptions, save: Path | None = None, bind: str = "127.0.0.1",
              port: int = 9876, web_port: int = 9090, memory_limit: str = "2GB",
              name: str = "rig") -> Sink:
    """A recording stream with the blueprint, sent to a new native viewer (``spawn``, or the
    one already on ``port``), a web viewer served on ``bind`` (``web``) or a file (``save``)."""
    rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
    rec.set_log_tick_enabled(False)
    rec.set_log_time_enabled(False)
    bp = blueprint(opt)
    env = viewer_env()
    proc = None
    if mode == "save":
        # no footer while streaming: its manifest of every chunk stays in memory until the
        # end (rerun #12623; ~200 MB in a 10-minute live session); Sink.close adds it
        rec.set_sinks(rr.FileSink(str(save), write_footer=False), default_blueprint=bp)
        where = str(save)
    elif mode in ("spawn", "web"):
        host = _loopback(bind)
        if mode == "spawn":
            if not _listening(host, port):
                cmd = [rerun_executable(), "--bind", bind, "--port", str(port), "--memory-limit", memory_limit,
                       "--expect-data-soon"]
                proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL, start_new_session=True)
                _wait_listening(host, port, proc)
            where = f"native viewer on {host}:{port}"
        else:
            cmd = [rerun_executable(), "--serve-web", "--bind", bind, "--port", str(port),
                   "--web-viewer-port", str(web_port), "--server-memory-limit", memory_limit]
            proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL, start_new_session=True)
            _wait_listening(host, port, proc)
            _wait_listening(host, web_port, proc)
            grpc = f"rerun+http://{host}:{port}/proxy"
            where = f"http://{host}:{web_port}/?url={urllib.parse.quote(grpc, safe='')}"
        rec.set_sinks(rr.GrpcSink(f"rerun+http://{host}:{port}/proxy"), default_blueprint=bp)
    else:
        raise ValueError(f"mode: unknown '{mode}'")
    rec.send_blueprint(bp, make_active=True, make_default=True)
    rec.send_recording_name(name)
    return Sink(rec, mode, where, proc)


# ---------------------------------------------------------------- sources and loops

def view_log(paths: Iterable[Path], cfg: dict, sink: Sink, *, opt: ViewOptions, rig_id: str | None = None,
             progress=None) -> dict:
    """The recording of a log, as fast as it reads (``rig view --from``)."""
    from replay.reader import iter_messages, read_meta

    paths = [Path(p) for p in paths]
    meta = read_meta(paths)
    rid = rig_id or vd.parse_meta(meta)["rig_id"] or cfg.get("rig", {}).get("id", wire.DEFAULT_RIG_ID)
    v = RigViewer(sink.rec, cfg, rig_id=rid, options=opt, live=False, snapshots=False)
    v.set_meta(meta)
    t0 = time.perf_counter()
    for i, (topic, schema, data, log_ns) in enumerate(iter_messages(paths)):
        v.ingest(topic, schema, data, log_ns)
        if progress is not None and i % 2000 == 0:
            progress(v.t_latest)
    s = v.finish()
    s["wall_s"] = time.perf_counter() - t0
    return s


def view_live(session, cfg: dict, sink: Sink, *, opt: ViewOptions, rig_id: str, stop,
              duration_s: float | None = None, exit_when_finished: bool = False, log=None,
              status_every_s: float = 10.0) -> dict:
    """The live viewer: subscribe to ``rig/<id>/**`` and log until ``stop``, the duration or
    (optionally) the rig's ``finished``. A full inbox drops (and counts) rather than slow the rig."""
    from rig import bus

    inbox = bus.Inbox(session, f"rig/{rig_id}/**", maxsize=8192, drop_when_full=True)
    tok = bus.token(session, f"rig/{rig_id}/node/viewer")     # subscribed: a rig run --view waits for it
    v = RigViewer(sink.rec, cfg, rig_id=rig_id, options=opt, live=True, snapshots=sink.mode != "save")
    if sink.mode == "save":
        v.opt.refresh_s = 30.0
    meta_box: dict = {}
    meta_key = wire.topic(rig_id, "meta")

    def ask_meta():
        while not stop.is_set() and "meta" not in meta_box:
            raw = bus.query(session, meta_key, timeout_s=2.0)
            if raw:
                with contextlib.suppress(ValueError):
                    meta_box["meta"] = wire.json_value(raw)
                    return
            stop.wait(1.0)

    threading.Thread(target=ask_meta, name="meta", daemon=True).start()
    t_start = time.monotonic()
    finished_at = None
    t_line, c_line = t_start, dict(v.counts)
    try:
        while not stop.is_set():
            item = inbox.get(0.05)
            if item is not None:
                v.ingest(*item[:4])
                for _ in range(256):            # drain what is there before the wall-clock work
                    item = inbox.get(0.0) if inbox.qsize() else None
                    if item is None:
                        break
                    v.ingest(*item[:4])
            if "meta" in meta_box and v.meta is None:
                v.set_meta(meta_box["meta"])
            v.counts["dropped"] = inbox.dropped
            v.poll()
            now = time.monotonic()
            if log is not None and now - t_line >= status_every_s:
                dt, c = now - t_line, v.counts
                log(f"view: {now - t_start:6.0f} s  {(c['samples'] - c_line['samples']) / dt / 1e3:6.1f} kS/s  "
                    f"lag p50 {v.lag.percentile_ms(50):.0f} ms, max {v.lag_line_max_s * 1e3:.0f} ms (last "
                    f"{dt:.0f} s)  "
                    f"queue {inbox.qsize()}  dropped {c['dropped']}  missing {c['missing']}  "
                    f"memory {rss_mb():.0f} MB")
                t_line, c_line, v.lag_line_max_s = now, dict(c), 0.0
            if duration_s is not None and now - t_start >= duration_s:
                stop.set("duration")
            if exit_when_finished and v.rig_status.get("state") == "finished":
                finished_at = finished_at or now
                if now - finished_at > 1.0:
                    stop.set("rig finished")
    finally:
        tok.undeclare()
        inbox.close()
    s = v.finish()
    s["wall_s"] = time.monotonic() - t_start
    s["reason"] = stop.reason
    return s


def optimize_rrd(path: Path) -> bool:
    """Compact the chunks of an .rrd in place (``rerun rrd optimize``): smaller, loaded fully
    before a viewer's first frames, and with the footer (chunk manifest) the streaming sink
    leaves out. The file is left as it was if that fails."""
    from rig.atomic import temporary_beside

    tmp = temporary_beside(path, ".optimizing")     # ours, made exclusively: rerun writes over it
    try:
        subprocess.run([rerun_executable(), "rrd", "optimize", str(path), "-o", str(tmp)], env=viewer_env(),
                       stdin=subprocess.DEVNULL, capture_output=True, timeout=600, check=True)
        tmp.replace(path)
        return True
    except (OSError, ValueError, subprocess.SubprocessError):
        tmp.unlink(missing_ok=True)
        return False


def screenshot(rrd: Path, png: Path, *, size: str = "1600x1000", timeout_s: float = 180.0) -> Path:
    """A PNG of the native viewer showing ``rrd``, rendered under Xvfb with software Vulkan
    (Debian: xvfb, mesa-vulkan-drivers)."""
    import tempfile

    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        raise ValueError("input: Xvfb not found (apt-get install xvfb mesa-vulkan-drivers)")
    w, h = (int(v) for v in size.split("x"))
    r, wfd = os.pipe()
    # the pointer starts at the centre of the screen: make that lie off the window (drawn at
    # 2x here), so no hover box shows up in the picture
    x = subprocess.Popen([xvfb, "-displayfd", str(wfd), "-screen", "0", f"{4 * w + 200}x{4 * h + 200}x24",
                          "-nolisten", "tcp"],
                         pass_fds=[wfd], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(wfd)
    try:
        with os.fdopen(r) as f:
            display = f.readline().strip()
        if not display:
            raise ValueError("input: Xvfb did not start")
        with tempfile.TemporaryDirectory() as runtime:
            env = viewer_env({**os.environ, "DISPLAY": f":{display}", "XDG_RUNTIME_DIR": runtime})
            env.pop("WAYLAND_DISPLAY", None)
            png = Path(png).resolve()
            subprocess.run([rerun_executable(), "--window-size", size, "--screenshot-to", str(png), str(Path(rrd).resolve())],
                           env=env, cwd=runtime, stdin=subprocess.DEVNULL, capture_output=True, timeout=timeout_s,
                           check=True)
    finally:
        x.terminate()
        x.wait(timeout=10)
    return png


def run_view(cfg: dict, *, from_paths: list[Path] | None, mode: str | None, save: Path | None,
             bind: str, port: int, web_port: int, memory_limit: str, opt: ViewOptions,
             duration_s: float | None, exit_when_finished: bool, zenoh_config: str | None) -> int:
    """``rig view``: pick where it shows, then build the recording from a log or the bus."""
    from rig.nodes import exit_code, stop_on_signals

    mode = mode or default_mode(bool(from_paths))
    if mode == "save" and save is None:
        save = Path(from_paths[0]).with_suffix(".rrd") if from_paths else Path("rig-view.rrd")
    rig_id = cfg.get("rig", {}).get("id", wire.DEFAULT_RIG_ID)
    name = f"{Path(from_paths[0]).name}" if from_paths else f"rig {rig_id} live"
    sink = open_sink(mode, opt=opt, save=save, bind=bind, port=port, web_port=web_port,
                     memory_limit=memory_limit, name=name)
    print(f"view: {'web viewer at ' if mode == 'web' else ''}{sink.where}", file=sys.stderr, flush=True)
    reason = ""
    try:
        if from_paths:
            s = view_log(from_paths, cfg, sink, opt=opt)
            print(f"view: {s['data_s']:.1f} s of data ({s['blocks']} blocks, {s['samples'] / 1e6:.1f} M samples) "
                  f"in {s['wall_s']:.1f} s ({s['data_s'] / max(s['wall_s'], 1e-9):.1f}x real time); "
                  f"{s['missing']} blocks missing, {s['undecodable']} undecodable, {s['refused']} refused, "
                  f"{s['diag']} diag reports ({s['diag_bad']} skipped)", file=sys.stderr)
        else:
            from rig import bus

            session = bus.node_session(cfg, zenoh_config)
            try:
                with stop_on_signals() as stop:
                    print(f"view: rig/{rig_id}/** on zenoh; Ctrl-C ends", file=sys.stderr, flush=True)
                    s = view_live(session, cfg, sink, opt=opt, rig_id=rig_id, stop=stop, duration_s=duration_s,
                                  exit_when_finished=exit_when_finished,
                                  log=lambda m: print(m, file=sys.stderr, flush=True))
            finally:
                session.close()
            print(f"view: {s['blocks']} blocks ({s['samples'] / 1e6:.1f} M samples, {s['data_s']:.1f} s of data) "
                  f"in {s['wall_s']:.1f} s; lag p50 {s['lag_p50_ms']:.0f} ms, p99 {s['lag_p99_ms']:.0f} ms, "
                  f"max {s['lag_max_ms']:.0f} ms; {s['dropped']} dropped, {s['missing']} missing, "
                  f"{s['undecodable']} undecodable, {s['refused']} refused, {s['diag']} diag reports "
                  f"({s['diag_bad']} skipped); "
                  f"memory {s['rss_start_mb']:.0f} → {s['rss_mb']:.0f} MB; finished: {s['reason'] or 'stopped'}",
                  file=sys.stderr)
            reason = s["reason"] or ""
    finally:
        sink.close()
    if mode == "save":
        print(f"wrote {save}", file=sys.stderr)
    return exit_code(reason)
