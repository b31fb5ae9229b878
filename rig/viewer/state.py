"""What the viewer holds between messages: its options, each channel's ring, the session's
clock and counts. Plain data in fixed-size buffers; no rerun here."""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.viewer import data as vd

APP_ID = "virtual-rotor-rig"
TIMELINE = "time"                       # the data clock (epoch ns of the samples)
STATIONS = ("disk1", "disk2", "support3", "frame3")


# per-session state an open bus could otherwise grow: channels kept (the rig has 8), samples
# in one channel's ring (40 s at 25.6 kHz), data times from the session's first (30 days)
MAX_CHANNELS = 32
MAX_RING = 1 << 20
MAX_SPAN_S = 30 * 86400.0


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


class ViewState:
    """The session as the viewer has it: meta, channels, keyphasor pulses, speed, diagnostic
    reports, counts and lags, and the values waiting to go out as time series."""

    def __init__(self, cfg: dict, rig_id: str, opt: ViewOptions, live: bool):
        self.cfg, self.rig_id, self.opt, self.live = cfg, rig_id, opt, live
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
        self.lag_window: list[float] = []
        self.lag_line_max_s = 0.0          # largest lag since the last status line (live)
        self.clock_offset: float | None = None
        self.rig_status: dict = {}
        self.rpm_max = 8000.0
        self.map: vd.RpmMap | None = None
        self.map_f: np.ndarray | None = None
        self.t_status = 0.0                 # data time of the last status row
        self.status_counts = dict(self.counts)
        self.rss_start_mb = rss_mb()
        self.rss_max_mb = self.rss_start_mb

    def t(self, ns: int) -> float:
        """Seconds since the session's first data time; ValueError for a time more than
        ``MAX_SPAN_S`` from it (it would overflow the timeline's int64 ns)."""
        if self.origin_ns is None:
            self.origin_ns = int(ns)
        t = (int(ns) - self.origin_ns) / 1e9
        if not abs(t) <= MAX_SPAN_S:
            raise ValueError(f"time {ns} ns is {t:.3g} s from the session's first")
        return t

    def ns(self, t_s: float) -> int:
        return (self.origin_ns or 0) + int(round(t_s * 1e9))

    def stamps(self, t_s: np.ndarray) -> np.ndarray:
        return ((self.origin_ns or 0) + np.rint(np.asarray(t_s) * 1e9).astype(np.int64)).astype("datetime64[ns]")

    def data_end(self) -> float | None:
        """The time up to which every channel (and the keyphasor) has data."""
        ends = [c.ring.t_end for c in self.ch.values() if c.ring.t_end is not None]
        if not ends:
            return None
        T = min(ends)
        return min(T, self.kp_end) if self.kp_end is not None else T

    def window_pulses(self, t0: float, t1: float) -> np.ndarray:
        p = np.fromiter(self.pulses, float, len(self.pulses))
        return p[(p >= t0) & (p <= t1)]

    def station_channels(self, st: str) -> tuple[_Channel, _Channel] | None:
        cs = [c for c in self.ch.values() if c.station == st]
        v = next((c for c in cs if c.direction == "v"), None)
        h = next((c for c in cs if c.direction == "h"), None)
        return (v, h) if v is not None and h is not None else None


def displacement_um(ch: _Channel, x: np.ndarray) -> np.ndarray:
    """µm (probes) or µm from mm/s (velocity pickups, integrated)."""
    if ch.quantity == "velocity":
        return vd.integrate(x, ch.fs) * 1e3
    return x


def vector_um(ch: _Channel, f_r: float) -> complex:
    """The channel's 1X vector as displacement (µm)."""
    if ch.quantity == "velocity":
        return ch.vector / (1j * 2 * np.pi * f_r) * 1e3 if f_r > 0 else complex(np.nan, np.nan)
    return ch.vector
