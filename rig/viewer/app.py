"""The viewer itself: the rig's messages in, one at a time, the session's state kept
(``ViewState``), drawn by ``Panels``, with the linear model's shape and Campbell diagram
(``LinearModel``) alongside. ``ingest`` from the bus or a log alike, ``poll`` from the loop
(wall-clock work), ``finish`` at the end.

The bus is untrusted: a message the viewer cannot use (bytes that do not decode, a block
whose rate is not a DAQ's, a time more than ``MAX_SPAN_S`` from the session's clock, a
report of the wrong shape) is counted and skipped, and at most ``MAX_CHANNELS`` channels
and diagnostic channels are kept, each ring at most ``MAX_RING`` samples.
"""

from __future__ import annotations

import math
import time

import numpy as np
import rerun as rr

from rig import wire_pb2 as pb
from rig.bus import wire
from rig.diagnostics import dsp
from rig.viewer import data as vd
from rig.viewer.model import LinearModel
from rig.viewer.panels import Panels
from rig.viewer.state import MAX_CHANNELS, MAX_RING, ViewOptions, ViewState, _Channel, _Ring, rss_mb


class RigViewer:
    """Turns the rig's messages into a Rerun recording; ``ingest`` one message at a time,
    ``poll`` from the loop (wall-clock work), ``finish`` at the end."""

    def __init__(self, rec: rr.RecordingStream, cfg: dict, *, rig_id: str = wire.DEFAULT_RIG_ID,
                 options: ViewOptions | None = None, live: bool = True, snapshots: bool = True):
        self.rec = rec
        self.opt = options or ViewOptions()
        self.state = self.s = ViewState(cfg, rig_id, self.opt, live)
        self.panels = Panels(rec, self.s)
        self.model = LinearModel(self.s, self.panels)
        self.snapshots_live = snapshots     # rewrite static plots while running (not for files)
        self._wall_refresh = self._wall_status = self._wall_flush = time.monotonic()
        self._t_view = -1e9
        self.panels.static_layout()

    def set_meta(self, meta: dict) -> None:
        """The rig's ``meta`` (config, calibration, profile, start time)."""
        if not meta:
            return
        first = self.s.meta is None
        m = vd.parse_meta(meta)          # any shape: the bus's answer or a log's record
        self.s.meta = m
        if self.s.origin_ns is None and m["start_ns"]:
            self.s.origin_ns = m["start_ns"]
        old_range, old_cfg = self.s.rpm_max, self.s.cfg
        if m["rpm_top"]:
            self.s.rpm_max = max(1000.0, float(np.ceil(m["rpm_top"] * 1.05 / 500.0) * 500.0))
        if m["config"] is not None:
            self.s.cfg = m["config"]
        if first:
            self.panels.alert("info", f"rig '{m['rig_id'] or self.s.rig_id}': meta received (software {m['software']})")
        if self.s.cfg != old_cfg or self.s.rpm_max != old_range:
            # the rig's own config and speed range (the meta came after the first data): model,
            # map and the plots' axes again
            self.model.reset()
            self.s.map = None
        if first or self.s.rpm_max != old_range:
            self.panels.static_layout()

    def ingest(self, key: str, schema: str | None, payload: bytes, recv_ns: int) -> None:
        """One message from the bus or a log; one the viewer cannot use is counted
        (``undecodable``, ``refused``, ``diag_bad``) and skipped."""
        try:
            self._ingest(key, schema, payload, recv_ns)
        except (ValueError, TypeError, ArithmeticError, IndexError, KeyError, RecursionError) as e:
            self.s.counts["refused"] += 1
            if self.s.counts["refused"] in (1, 10, 100, 1000, 10000):
                self.panels.alert("warn", f"viewer: {self.s.counts['refused']} message(s) refused, the last on "
                                    f"'{key[:vd.MAX_TEXT]}': {type(e).__name__}: {str(e)[:vd.MAX_TEXT]}")

    def _ingest(self, key: str, schema: str | None, payload: bytes, recv_ns: int) -> None:
        self.s.counts["messages"] += 1
        parts = key.split("/")
        if len(parts) < 3 or parts[0] != "rig" or parts[1] != self.s.rig_id:
            self.s.counts["foreign"] += 1
            return
        kind = parts[2]
        if kind == "diag":
            self._diag(key, schema, payload, recv_ns)
            return
        cls = wire.MESSAGES.get(kind)
        if cls is None:
            return                          # meta, control, node tokens: nothing to draw
        if schema is not None and schema != cls.DESCRIPTOR.full_name:
            self.s.counts["undecodable"] += 1
            return
        try:
            msg = wire.decode(cls, payload)
        except ValueError:
            self.s.counts["undecodable"] += 1
            return
        if isinstance(msg, pb.SampleBlock):
            self._block(msg, recv_ns)
        elif isinstance(msg, pb.Speed):
            t = self.s.t(msg.t_ns)
            self.s.rpm = msg.rpm if 0 <= msg.rpm <= vd.MAX_RPM else float("nan")
            self.s.speed_pending.append((t, self.s.rpm))
        elif isinstance(msg, pb.Keyphasor):
            self._keyphasor(msg)
        elif isinstance(msg, pb.RigStatus):
            self._status(msg)
        elif isinstance(msg, pb.GroundTruth):
            self.s.truth_pending.append((self.s.t(msg.t0_ns), msg.contact_fraction))
        self._maybe_analyse()

    def _channel(self, m: pb.SampleBlock) -> _Channel:
        if why := wire.block_problem(m):
            raise ValueError(f"block: {why}")
        if len(self.s.ch) >= MAX_CHANNELS:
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
        self.s.ch[m.channel] = ch
        self.panels.declare_channel(ch)
        return ch

    def _block(self, m: pb.SampleBlock, recv_ns: int) -> None:
        ch = self.s.ch.get(m.channel) or self._channel(m)
        if m.sample_rate_hz != ch.fs or len(m.counts) > ch.ring.cap:
            self.s.counts["undecodable"] += 1          # not the channel's rate, or more than its ring
            return
        try:
            x = wire.block_values(m) * ch.scale
        except ValueError:
            self.s.counts["undecodable"] += 1
            return
        if ch.seq_next is not None and m.sequence != ch.seq_next:
            if m.sequence > ch.seq_next:
                ch.missing += m.sequence - ch.seq_next
                self.s.counts["missing"] += m.sequence - ch.seq_next
            else:
                self.s.counts["restarts"] += 1
                self.panels.alert("info", f"{m.channel}: sequence restarted ({ch.seq_next} → {m.sequence}): a new run")
        ch.seq_next = m.sequence + 1
        t0 = self.s.t(m.t0_ns)
        ch.ring.append(x, t0)
        ch.pending.append(ch.env.push(x, t0, ch.fs))
        self.s.counts["blocks"] += 1
        self.s.counts["samples"] += len(x)
        t_end = t0 + len(x) / ch.fs
        self.s.t_latest = max(self.s.t_latest, t_end)
        if self.s.live:
            # lag: wall time now minus the data time of the block's last sample. A live rig's
            # data clock is the wall clock; a replay's (or another host's) is offset: then the
            # lag counts from the smallest delay seen
            raw = (time.time_ns() - self.s.ns(t_end)) / 1e9
            if self.s.clock_offset is None:
                self.s.clock_offset = 0.0 if 0.0 <= raw < 60.0 else raw
            self.s.clock_offset = min(self.s.clock_offset, raw)
            lag = raw - self.s.clock_offset
            self.s.lag.add(lag)
            self.s.lag_window.append(lag)
            self.s.lag_line_max_s = max(self.s.lag_line_max_s, lag)

    def _keyphasor(self, m: pb.Keyphasor) -> None:
        t = [self.s.t(p) for p in m.pulse_ns]
        prev = self.s.pulses[-1] if self.s.pulses else None
        self.s.pulses.extend(t)
        self.s.kp_end = self.s.t(m.t_end_ns)
        seq = ([prev] if prev is not None and t and t[0] - prev < 1.0 else []) + t
        if len(seq) >= 2:
            f = vd.speed_from_pulses(np.array(seq))
            self.s.kp_pending.append((seq[-1], 60.0 * f))

    def _status(self, m: pb.RigStatus) -> None:
        old = self.s.rig_status.get("state")
        text = vd.MAX_TEXT
        t = self.s.t(self.s.meta["start_ns"] + m.sim_ns) if self.s.meta and self.s.meta["start_ns"] else self.s.t_latest
        self.s.rig_status = {"node": m.node[:text], "state": m.state[:text], "lag_s": m.lag_s, "overruns": m.overruns,
                           "blocks": m.blocks, "rpm": m.rpm, "speed_factor": m.speed_factor,
                           "message": m.message[:text], "sim_s": m.sim_ns / 1e9}
        st = self.s.rig_status
        if st["state"] != old:
            self.panels.alert("info", f"{st['node']}: {st['state']}" + (f" ({st['message']})" if st["message"] else ""))
        self.panels.rig_lag(t, m.lag_s, m.overruns)

    def _diag(self, key: str, schema: str | None, payload: bytes, recv_ns: int) -> None:
        try:
            r = vd.parse_diag(key, schema, payload, wire.BY_SCHEMA)
        except ValueError as e:
            self.s.counts["diag_bad"] += 1
            if self.s.counts["diag_bad"] in (1, 10, 100, 1000):
                self.panels.alert("warn", f"diag: {self.s.counts['diag_bad']} report(s) skipped: {e}")
            return
        if r["channel"] not in self.s.diag and len(self.s.diag) >= MAX_CHANNELS:
            self.s.counts["diag_bad"] += 1
            return
        t = self.s.t(r["t_ns"]) if r["t_ns"] else self.s.t(recv_ns) if self.s.origin_ns is None else self.s.t_latest
        self.s.counts["diag"] += 1
        r["t_s"] = t
        self.s.diag[r["channel"]] = r
        if r["f_m_hz"] > 0:
            rpm = 60 * r["f_r_hz"] if np.isfinite(r["f_r_hz"]) else self.s.rpm
            self.s.fm_points.append((rpm, r["f_m_hz"]))
        for a in r["alerts"]:
            k = (r["channel"], a["code"] or a["message"])
            if t - self.s.alert_seen.get(k, -1e9) < 10.0:
                continue
            self.s.alert_seen[k] = t
            if len(self.s.alert_seen) > 2000:                 # messages that carry numbers: keep it bounded
                self.s.alert_seen = {kk: tt for kk, tt in self.s.alert_seen.items() if t - tt < 10.0}
            self.panels.alert(a["severity"], f"{r['channel']}: {a['message'] or a['code']}", t=t)

    def _maybe_analyse(self) -> None:
        T = self.s.data_end()
        if T is None:
            return
        if self.s.next_analysis is None:           # the first record is full (also when joining mid-run)
            self.s.next_analysis = T + self.opt.nperseg / max(c.fs for c in self.s.ch.values()) - 1e-9
        if T >= self.s.next_analysis:
            self.s.next_analysis = T + self.opt.analysis_s
            self.panels.flush_series()
            self._analyse(T)
            if not self.s.live and T - self.s.t_status >= self.opt.status_s:
                self.panels.status(T)

    def poll(self) -> None:
        """Wall-clock work of a live viewer: series out, status, static plots rewritten."""
        now = time.monotonic()
        if now - self._wall_flush >= 0.2:
            self._wall_flush = now
            self.panels.flush_series()
        if now - self._wall_status >= self.opt.status_s:
            self._wall_status = now
            self.panels.status(self.s.t_latest)
        if self.snapshots_live and now - self._wall_refresh >= self.opt.refresh_s:
            self._wall_refresh = now
            self.refresh(everything=False)
        self.model.ready()

    def finish(self) -> dict:
        """Everything still pending out; the summary of the session."""
        self.panels.flush_series()
        T = self.s.data_end()
        if T is not None and self.s.next_analysis is not None and T > self.s.next_analysis - self.opt.analysis_s + 1e-6:
            self._analyse(T)
        if self.s.live:
            self.model.stop()                         # a live session ends now; the next one computes it
        self.model.ready(wait=True)
        self.refresh()
        self.panels.status(self.s.t_latest)
        return self.summary()

    def summary(self) -> dict:
        return {**self.s.counts, "lag_p50_ms": self.s.lag.percentile_ms(50), "lag_p99_ms": self.s.lag.percentile_ms(99),
                "lag_max_ms": self.s.lag.max_s * 1e3, "rss_start_mb": self.s.rss_start_mb, "rss_mb": rss_mb(),
                "rss_max_mb": self.s.rss_max_mb, "data_s": self.s.t_latest}

    def _analyse(self, T: float) -> None:
        o = self.opt
        chans = list(self.s.ch.values())
        if not chans:
            return
        fs = chans[0].fs
        n = o.nperseg                       # spectra keep one frequency axis: whole records only
        if min(c.ring.total for c in chans) < n:
            return
        pulses = self.s.window_pulses(T - n / fs, T)
        f_r = vd.speed_from_pulses(pulses)
        if not np.isfinite(f_r):
            f_r = self.s.rpm / 60.0 if np.isfinite(self.s.rpm) else float("nan")
        rpm = 60.0 * f_r
        self.panels.at(T)
        # every analysis feeds Bode, map and peaks; spectra, orbits and shape go out every view_s
        show = T - self._t_view >= self.opt.view_s - 1e-6
        spectra = {}
        for ch in chans:
            got = ch.ring.last(n, T)
            if got is None:
                ch.vector = complex(np.nan, np.nan)
                continue
            x, t0 = got
            spec = dsp.amplitude_spectrum(x, ch.fs)
            f, amp = spec.f, spec.amplitude
            k = int(np.searchsorted(f, o.fmax_hz, side="right"))
            spectra[ch.name] = (f[:k], amp[:k])
            if show:
                self.panels.spectrum(ch, f[:k], amp[:k], f_r)
            ch.vector = vd.order_vector(x, ch.fs, t0, pulses)
            if np.isfinite(rpm) and np.isfinite(ch.vector.real):
                a, ph = vd.amplitude_phase(ch.vector)
                ch.bode.append((rpm, a, ph))
        if o.map_channel in spectra and 0 <= rpm <= self.s.rpm_max:
            f, amp = spectra[o.map_channel]
            if self.s.map is None or self.s.map.n_freq != len(f):
                self.s.map = vd.RpmMap(self.s.rpm_max, o.rpm_step, len(f))
                self.s.map_f = f
            self.s.map.add(rpm, amp)
            pk_f, pk_a = vd.spectral_peaks(f, amp, n=8, floor_db=-40.0)
            keep = pk_f <= o.campbell_fmax_hz
            self.s.peaks[int(round(rpm / o.rpm_step))] = (rpm, np.column_stack([pk_f[keep], pk_a[keep]]))
        if show:
            self._t_view = T
            self.panels.orbits(T, pulses, f_r)
            if np.isfinite(rpm) and rpm > 0 and self.model.ensure():
                self.panels.shape(self.model.model, self.model.nodes, self.model.ods, rpm, f_r)

    def refresh(self, *, everything: bool = True) -> None:
        """Rewrite the plots that are not over time (``Panels.refresh``)."""
        self.panels.refresh(everything=everything)
