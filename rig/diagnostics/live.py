"""Live diagnostics: sample blocks in, one ``DiagReport`` per channel and hop out.

``LiveAnalyzer`` is pure (messages in, reports out, no bus): it keeps the last window of
each channel in engineering units, the speed readings and the keyphasor pulses, and every
``hop_s`` of data it adds each channel's latest window to the run-level identification of
rig.diagnostics.lines (``RunLines``, the same as `rig diagnose` runs offline, over the last
``history_s``) and reports that window's decision at the run's f_M so far: the rule of
``rig.diagnostics.lines.decide``, with the neighbouring windows before it only.
``rig.cli.nodes.diagnose_live`` is the node loop on zenoh.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from rig import wire_pb2 as pb
from rig.bus import wire
from rig.diagnostics import detect
from rig.diagnostics.detect import DetectParams
from rig.diagnostics.dsp import speed_and_angle
from rig.diagnostics.lines import RunLines
from rig.diagnostics.tracks import SteadyAverage


@dataclass
class _Channel:
    fs: float
    unit: str
    n_win: int
    t0_ns: int = 0                        # time of the first sample held
    buf: deque = field(default_factory=deque)
    n_held: int = 0
    next_due_ns: int | None = None
    sequence: int = 0
    average: SteadyAverage | None = None


# The alarm a channel's terminal line reports, latched over its windows' decisions as
# condition-monitoring systems do (an alarm delay and a reset hold): raised after
# ALARM_ON_WINDOWS detected windows in a row (1 s at the 0.5 s hop: one window's P_FA of
# 2e-6 becomes ~4e-12), cleared after ALARM_OFF_WINDOWS clear windows in a row (3 s). Near
# the threshold the per-window decision flips about once a second over a ramp; the reports
# on the bus keep every window's own decision.
ALARM_ON_WINDOWS = 2
ALARM_OFF_WINDOWS = 6


@dataclass
class Alarm:
    """A latched alarm over a stream of per-window decisions."""
    on_after: int = ALARM_ON_WINDOWS
    off_after: int = ALARM_OFF_WINDOWS
    active: bool = False
    _run: int = 0                          # windows in a row that disagree with ``active``

    def update(self, detected: bool) -> str | None:
        """Feed one window's decision; "raised" or "cleared" when the alarm changes."""
        if detected == self.active:
            self._run = 0
            return None
        self._run += 1
        if self._run < (self.off_after if self.active else self.on_after):
            return None
        self.active, self._run = detected, 0
        return "raised" if detected else "cleared"


MAX_RATE_HZ = 1e7          # a block claiming more is not from a DAQ: skipped
MAX_BLOCK = 1 << 20        # samples per block
MAX_CHANNELS = 32          # channels analysed (the rig has 8): a flood of new names is skipped


class LiveAnalyzer:
    """Windows of ``window_s`` every ``hop_s`` per channel, decided at the run's f_M as
    identified over the last ``history_s`` of all channels (or at ``f_m_hz`` if given: at
    constant speed no stator line can be confirmed, so nothing is decided without it)."""

    def __init__(self, *, window_s: float = 1.0, hop_s: float = 0.5,
                 params: DetectParams = DetectParams(), rig_id: str = wire.DEFAULT_RIG_ID,
                 channels: list[str] | None = None, clock_ns=time.time_ns, history_s: float = 120.0,
                 f_m_hz: float | None = None):
        if not (window_s > 0 and hop_s > 0):
            raise ValueError("window and hop must be > 0 s")
        self.window_s, self.hop_s, self.params, self.rig_id = window_s, hop_s, params, rig_id
        self.history_s = history_s
        self.f_m_hz = f_m_hz                            # given (rig modal): decided there, as offline
        self.clock_ns = clock_ns
        self.channels = set(channels) if channels else None
        self.ch: dict[str, _Channel] = {}
        self.speed: deque = deque(maxlen=4096)          # (t_ns, rpm)
        self.pulses: deque = deque(maxlen=4096)         # ns
        self.skipped = 0
        self.run = RunLines(params, independence=min(1.0, hop_s / window_s))
        self.t0_ns: int | None = None                   # the run's time origin
        self._verdict: tuple[float, dict] | None = None  # (t_end s, verdict) of the last hop

    def feed(self, key: str, schema: str | None, data: bytes) -> list[pb.DiagReport]:
        """Take one bus message; return the reports that became due (maybe none)."""
        cls = wire.BY_SCHEMA.get(schema or "")
        if cls is None or wire.message_class(key) is not cls:
            self.skipped += 1
            return []
        try:
            msg = wire.decode(cls, data)
        except ValueError:
            self.skipped += 1
            return []
        if isinstance(msg, pb.Speed):
            self.speed.append((msg.t_ns, msg.rpm))
        elif isinstance(msg, pb.Keyphasor):
            self.pulses.extend(msg.pulse_ns)
        elif isinstance(msg, pb.SampleBlock):
            return self._block(msg)
        return []

    def _block(self, m: pb.SampleBlock) -> list[pb.DiagReport]:
        if self.channels is not None and m.channel not in self.channels:
            return []
        try:
            if not (1.0 <= m.sample_rate_hz <= MAX_RATE_HZ) or not 1 <= len(m.counts) <= MAX_BLOCK:
                raise ValueError(f"block: rate {m.sample_rate_hz} Hz, {len(m.counts)} samples")
            x = wire.block_values(m)          # refuses a calibration that gives non-finite values
        except ValueError:
            self.skipped += 1
            return []
        c = self.ch.get(m.channel)
        if c is None and len(self.ch) >= MAX_CHANNELS:
            self.skipped += 1
            return []
        if c is None or c.fs != m.sample_rate_hz:
            self.run.ch.pop(m.channel, None)          # a new rate: its lines start afresh
            c = self.ch[m.channel] = _Channel(m.sample_rate_hz, m.unit,
                                              int(round(self.window_s * m.sample_rate_hz)))
            c.t0_ns = m.t0_ns
            # the detector's window kernel costs ~1 s once per length: pay it while the
            # first window fills, not when its report is due
            try:
                detect.window_lines(detect.prepare(np.random.default_rng(0).standard_normal(c.n_win),
                                                   c.fs, 10.0, params=self.params), self.params)
            except ValueError:
                pass
        end_held = c.t0_ns + int(round(c.n_held * 1e9 / c.fs))
        if abs(m.t0_ns - end_held) > 0.5e9 / c.fs:      # a gap: start the window afresh
            c.buf.clear()
            c.n_held, c.t0_ns, c.next_due_ns = 0, m.t0_ns, None
        c.buf.append(x)
        c.n_held += len(x)
        while c.buf and c.n_held - len(c.buf[0]) >= c.n_win:
            drop = c.buf.popleft()
            c.n_held -= len(drop)
            c.t0_ns += int(round(len(drop) * 1e9 / c.fs))
        if c.n_held < c.n_win:
            return []
        t_end_ns = c.t0_ns + int(round(c.n_held * 1e9 / c.fs))
        if c.next_due_ns is None:
            c.next_due_ns = t_end_ns
        if t_end_ns < c.next_due_ns:
            return []
        hop_ns = int(round(self.hop_s * 1e9))
        while c.next_due_ns <= t_end_ns:          # on a fixed grid: the rate does not drift
            c.next_due_ns += hop_ns
        rep = self._analyse(m.channel, c, t_end_ns)
        return [] if rep is None else [rep]

    def _analyse(self, name: str, c: _Channel, t_end_ns: int) -> pb.DiagReport | None:
        x = np.concatenate(list(c.buf))[-c.n_win:]
        t_start_ns = t_end_ns - int(round(c.n_win * 1e9 / c.fs))
        t_ns = t_start_ns + np.arange(c.n_win) * (1e9 / c.fs)
        if len(self.speed) < 1:
            return None
        sp = np.array(self.speed, float)
        rpm = np.interp(t_ns, sp[:, 0], sp[:, 1])
        if not np.all(rpm > 1.0) or np.isnan(x).any():
            return None
        pulses = np.unique([p for p in self.pulses if t_start_ns - 2e9 <= p <= t_end_ns + 2e9])   # sorted, once each
        try:
            f_r, angle = speed_and_angle((t_ns - t_start_ns) / 1e9, c.fs, rpm, (pulses - t_start_ns) / 1e9)
            r = self._window(name, c, x, f_r, angle, t_start_ns, t_end_ns)
        except ValueError:          # a window the detector cannot take (too short, ...)
            self.skipped += 1
            return None
        rep = pb.DiagReport(channel=name, t_start_ns=t_start_ns, t_end_ns=t_end_ns, rpm=r["rpm"],
                            f_r_hz=r["f_r_hz"], unit=c.unit, amp_1x=r["amp_1x"],
                            phase_1x_deg=r["phase_1x_deg"], has_f_m=r["f_m_hz"] is not None,
                            detected=bool(r["detected"]), ambiguous=bool(r["ambiguous"]),
                            sequence=r["sequence"])
        if r["f_m_hz"] is not None:
            rep.f_m_hz, rep.amp_f_m = r["f_m_hz"], r["amp_f_m"]
            rep.snr_f_m_db = r["snr_f_m_db"] if r["snr_f_m_db"] is not None else math.nan
            for s in r["sidebands"]:
                rep.sidebands.add(k=s["k"], freq_hz=s["freq_hz"], amplitude=s["amplitude"],
                                  ratio_to_1x=s["ratio_to_1x"] or 0.0, snr_db=s["snr_db"])
        rep.latency_s = (self.clock_ns() - t_end_ns) / 1e9
        return rep

    def _window(self, name: str, c: _Channel, x, f_r, angle, t_start_ns: int, t_end_ns: int) -> dict:
        """Add the window to the run (both passes), return its result at the run's f_M."""
        if self.t0_ns is None:
            self.t0_ns = t_start_ns
        run = self.run
        learned = run.learned() if run.ch else ()
        p = replace(self.params, locked_orders=tuple(self.params.locked_orders) + learned)
        fr = detect.prepare(x, c.fs, f_r, angle_rad=angle, params=p)
        w = detect.window_lines(fr, p)
        t_end = (t_end_ns - self.t0_ns) / 1e9
        w.update(t_start=(t_start_ns - self.t0_ns) / 1e9, t_end=t_end)
        j = c.sequence
        c.sequence += 1
        run.add_window(name, j, w)
        if c.average is None:
            c.average = SteadyAverage(p, max(1, int(self.history_s / self.hop_s)))
        got = c.average.add(j, fr)
        if got:
            run.add_average(name, got)
        if self._verdict is None or self._verdict[0] != t_end:
            run.forget_before(t_end - self.history_s)
        named = () if self._verdict is None or self._verdict[1]["f0_hz"] is None else (self._verdict[1]["f0_hz"],)
        carriers = run.carriers(keep=named, extra=() if self.f_m_hz is None else (self.f_m_hz,))
        run.add_measurements(name, j, {f0: detect.measure_at(fr, f0, p.k_max) for f0 in carriers},
                             w["active_orders"])
        if self._verdict is None or self._verdict[0] != t_end:
            self._verdict = (t_end, run.verdict(f_m_hz=self.f_m_hz, look_ahead=False))
        f0 = self._verdict[1]["f0_hz"]
        return {**run.window_result(name, j, f0 if f0 in carriers else None, look_ahead=False), "sequence": j}

    def topic(self, channel: str) -> str:
        return wire.topic(self.rig_id, "diag", channel)
