"""What the viewer draws: every plot's entities in the Rerun recording, from the session's
state (``ViewState``) — time series, spectra with order and f_M markers, orbits, the 1X
deflection shape, Campbell diagram, rpm–frequency map, Bode, timebase, alerts and status."""

from __future__ import annotations

import numpy as np
import rerun as rr

from rig.viewer import data as vd
from rig.viewer.axes import BODE_AMP, BODE_PHASE, ORBIT_AX, TIMEBASE_AX, WIDE_AX, Axes2D, nice_limit
from rig.viewer.state import STATIONS, TIMELINE, ViewState, _Channel, displacement_um, rss_mb, vector_um


COLORS = {  # tab20 pairs: vertical dark, horizontal light
    "disk1_v": (31, 119, 180), "disk1_h": (174, 199, 232), "disk2_v": (255, 127, 14),
    "disk2_h": (255, 187, 120), "support3_v": (44, 160, 44), "support3_h": (152, 223, 138),
    "frame3_v": (214, 39, 40), "frame3_h": (255, 152, 150)}
GREY, WHITE, ORANGE, MAGENTA = (110, 110, 120), (220, 220, 220), (255, 160, 40), (230, 60, 230)
WHIRL_COLORS = {"F": (240, 80, 80), "B": (90, 140, 255), "S": (80, 200, 120)}
LEVELS = {"info": "INFO", "warn": "WARN", "warning": "WARN", "alarm": "ERROR", "error": "ERROR",
          "danger": "CRITICAL", "critical": "CRITICAL", "debug": "DEBUG"}


class Panels:
    """Draws the state ``s`` into the recording ``rec``; one method per plot or family."""

    def __init__(self, rec: rr.RecordingStream, state: ViewState):
        self.rec, self.s, self.opt = rec, state, state.opt
        self._n_refresh = 0
        self._ods_scale = None
        self._casing_r = 0.12
        self._station_x: dict[str, float] = {}

    def declare_channel(self, ch: _Channel) -> None:
        """A new channel's time series: an envelope, max and min in the channel's colour, each
        kept by the plot's own aggregation when zoomed out (max of maxima, min of minima)."""
        color = COLORS.get(ch.name, WHITE)
        base = f"timeseries/{ch.station}/{ch.name}"
        self.rec.log(f"{base}/max", rr.SeriesLines(colors=[color], names=[f"{ch.name} max"],
                                                   aggregation_policy="Max"), static=True)
        self.rec.log(f"{base}/min", rr.SeriesLines(colors=[color], names=[f"{ch.name} min"],
                                                   aggregation_policy="Min"), static=True)

    def rig_lag(self, t: float, lag_s: float, overruns: int) -> None:
        self.at(t)
        self.rec.log("status/rig/lag_ms", rr.Scalars(lag_s * 1e3))
        self.rec.log("status/rig/overruns", rr.Scalars(float(overruns)))

    def alert(self, severity: str, text: str, *, t: float | None = None) -> None:
        self.at(self.s.t_latest if t is None else t)
        self.rec.log("alerts", rr.TextLog(text, level=LEVELS.get(severity.lower(), "INFO")))

    def at(self, t_s: float) -> None:
        self.rec.set_time(TIMELINE, timestamp=np.datetime64(self.s.ns(t_s), "ns"))

    def flush_series(self) -> None:
        for ch in self.s.ch.values():
            if not ch.pending:
                continue
            t = np.concatenate([p[0] for p in ch.pending])
            if len(t):
                base = f"timeseries/{ch.station}/{ch.name}"
                idx = [rr.TimeColumn(TIMELINE, timestamp=self.s.stamps(t))]
                self.rec.send_columns(f"{base}/max", indexes=idx,
                                      columns=rr.Scalars.columns(scalars=np.concatenate([p[2] for p in ch.pending])))
                self.rec.send_columns(f"{base}/min", indexes=idx,
                                      columns=rr.Scalars.columns(scalars=np.concatenate([p[1] for p in ch.pending])))
            ch.pending.clear()
        for path, buf in (("timeseries/speed/motor_rpm", self.s.speed_pending),
                          ("timeseries/speed/keyphasor_rpm", self.s.kp_pending),
                          ("status/truth/contact_fraction", self.s.truth_pending)):
            if buf:
                a = np.array(buf, float)
                self.rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, timestamp=self.s.stamps(a[:, 0]))],
                                      columns=rr.Scalars.columns(scalars=a[:, 1]))
                buf.clear()

    def status(self, T: float) -> None:
        dt = max(T - self.s.t_status, 1e-9) if not self.s.live else self.opt.status_s
        c, c0 = self.s.counts, self.s.status_counts
        self.s.t_status = T
        rss = rss_mb()
        self.s.rss_max_mb = max(self.s.rss_max_mb, rss)
        self.at(T)
        samples_s = (c["samples"] - c0["samples"]) / dt
        self.rec.log("status/viewer/samples_per_s", rr.Scalars(samples_s))
        self.rec.log("status/viewer/rss_mb", rr.Scalars(rss))
        self.rec.log("status/viewer/dropped", rr.Scalars(float(c["dropped"] + c["missing"])))
        lag_ms = float(np.max(self.s.lag_window) * 1e3) if self.s.lag_window else 0.0
        if self.s.live:
            self.rec.log("status/viewer/lag_ms", rr.Scalars(lag_ms))
        self.s.lag_window = []
        self.s.status_counts = dict(c)
        st = self.s.rig_status
        rows = [
            ("rig", f"{self.s.rig_id} — {st.get('state', '?')}" + (f" ({st['message']})" if st.get("message") else "")),
            ("speed", f"{self.s.rpm:.0f} rpm" if np.isfinite(self.s.rpm) else "—"),
            ("rig publish lag", f"{st.get('lag_s', 0) * 1e3:.1f} ms, {st.get('overruns', 0)} overruns"
             if st else "—"),
            ("viewer lag", f"{lag_ms:.0f} ms (p50 {self.s.lag.percentile_ms(50):.0f}, p99 "
                           f"{self.s.lag.percentile_ms(99):.0f}, max {self.s.lag.max_s * 1e3:.0f} ms)"
             if self.s.live else "from a log"),
            ("rate", f"{samples_s / 1e3:.1f} kS/s, {len(self.s.ch)} channels"),
            ("dropped / missing / undecodable / refused",
             f"{c['dropped']} / {c['missing']} / {c['undecodable']} / {c['refused']}"),
            ("diag reports (skipped)", f"{c['diag']} ({c['diag_bad']})"),
            ("viewer memory", f"{rss:.0f} MB (start {self.s.rss_start_mb:.0f} MB)"),
        ]
        doc = "| | |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)
        self.rec.log("status/summary", rr.TextDocument(doc, media_type="text/markdown"), static=True)

    def spectrum(self, ch: _Channel, f: np.ndarray, amp: np.ndarray, f_r: float) -> None:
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
        r = self.s.diag.get(ch.name)
        fresh = r is not None and r["f_m_hz"] > 0 and self.s.t_latest - r["t_s"] < 10.0
        if fresh or ch.name in self.s.diag:
            f_rr = r["f_r_hz"] if np.isfinite(r["f_r_hz"]) else f_r
            _, fm = vd.sideband_markers(r["f_m_hz"], f_rr, self.opt.fmax_hz) if fresh else ([], np.zeros(0))
            self.rec.log(f"{base}/fm_sidebands", rr.BarChart(np.full(len(fm), top, np.float32), abscissa=fm,
                                                             widths=np.full(len(fm), 0.6 * df, np.float32),
                                                             color=MAGENTA))

    def orbits(self, T: float, pulses: np.ndarray, f_r: float) -> None:
        for st in STATIONS:
            pair = self.s.station_channels(st)
            if pair is None:
                continue
            v, h = pair
            p = pulses[-(self.opt.orbit_revs + 1):]
            n = int(round((T - p[0]) * v.fs)) if len(p) >= 2 else int(min(v.fs * 0.1, v.ring.total))
            gv, gh = v.ring.last(n, T), h.ring.last(n, T)
            if gv is None or gh is None or n < 8:
                continue
            (xv, t0), (xh, _) = gv, gh
            y, z = vd.orbit_yz(displacement_um(v, xv), displacement_um(h, xh), v.angle_deg, h.angle_deg)
            y, z = y - y.mean(), z - z.mean()      # the AC orbit, centred like the 1X ellipse
            step = max(1, len(y) // 800)           # ≤ 800 points: full rate up to 200 samples/rev
            Y, Z = vd.orbit_yz(np.array([vector_um(v, f_r)]), np.array([vector_um(h, f_r)]),
                               v.angle_deg, h.angle_deg)
            ey, ez = vd.ellipse(Y[0], Z[0])
            lim = nice_limit(max(np.max(np.abs(y)), np.max(np.abs(z)), 1e-3))
            ax = Axes2D((-lim, lim), (-lim, lim), **ORBIT_AX)
            base = f"orbit/{st}"
            self.axes(base, ax, "z (µm) →", "↑ y (µm)", "", x_ticks=[-lim, 0, lim], y_ticks=[-lim, 0, lim],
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

    def shape(self, m, nodes: dict, ods: tuple[np.ndarray, np.ndarray] | None, rpm: float, f_r: float) -> None:
        """The model ``m``'s 1X shape (``ods``: speeds, shapes) at the nearest grid speed,
        scaled to the measured 1X vectors."""
        if ods is None:
            return
        speeds, table = ods
        Q = table[int(np.argmin(np.abs(speeds - rpm)))]     # the model's shape at the nearest grid speed
        # measured 1X displacement (m) at the stations, where both channels are there
        model_at, measured, where = [], [], {}
        for st in STATIONS:
            pair = self.s.station_channels(st)
            if pair is None or st not in m.stations or isinstance(m.stations[st], tuple):
                continue
            v, h = pair
            Y, Z = vd.orbit_yz(np.array([vector_um(v, f_r)]), np.array([vector_um(h, f_r)]),
                               v.angle_deg, h.angle_deg)
            iy, iz = m.stations[st]
            model_at += [Q[iy], Q[iz]]
            measured += [Y[0] * 1e-6, Z[0] * 1e-6]
            where[st] = (Y[0] * 1e-6, Z[0] * 1e-6)
        alpha = vd.fit_shape(np.array(model_at), np.array(measured))
        Qs = alpha * Q
        x_r, idx_r = nodes["rotor"]
        peak = float(np.max(np.abs(Qs[idx_r]))) if len(idx_r) else 0.0
        if not peak > 0:
            return
        # one display scale per order of magnitude, so the picture does not breathe
        S = 0.05 / nice_limit(peak)
        if self._ods_scale != S:
            self._ods_scale = S
        self.at(self.s.t_latest)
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
        if "casing" in nodes:
            x_c, idx_c = nodes["casing"]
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

    def shape_static(self, cfg: dict, nodes: dict) -> None:
        """The rotor's axis and disks, the casing's wireframe and the supports: drawn once."""
        x_r, _ = nodes["rotor"]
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

    def axes(self, base: str, ax: Axes2D, xlabel: str, ylabel: str, title: str, *, static: bool = True,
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

    def campbell_axes(self) -> Axes2D:
        return Axes2D((0.0, self.s.rpm_max), (0.0, self.opt.campbell_fmax_hz), **WIDE_AX)

    def map_axes(self) -> Axes2D:
        return Axes2D((0.0, self.opt.fmax_hz), (0.0, self.s.rpm_max), **WIDE_AX)

    def static_layout(self) -> None:
        """Axes of the plots that are not over time (again when the rpm range is known)."""
        ax = self.campbell_axes()
        self.axes("campbell", ax, "speed (rpm)", "frequency (Hz)", "")
        legend = [("model: forward whirl", WHIRL_COLORS["F"]), ("model: backward whirl", WHIRL_COLORS["B"]),
                  ("model: stator", WHIRL_COLORS["S"]), (f"measured peaks ({self.opt.map_channel})", ORANGE),
                  ("f_M (diagnostics)", MAGENTA)]
        self.rec.log("campbell/legend", rr.Points2D(
            [[ax.u0 + 1.12 * ax.w, ax.v0 + (0.07 + 0.09 * i) * ax.h] for i in range(len(legend))],
            labels=[t for t, _ in legend], colors=[c for _, c in legend], show_labels=True,
            radii=rr.Radius.ui_points(4.0)), static=True)
        strips, labels = [], []
        for k in (1, 2, 3, 4):
            f_end = min(k * self.s.rpm_max / 60, self.opt.campbell_fmax_hz)
            strips.append(ax.to_canvas([0, f_end * 60 / k], [0, f_end]))
            labels.append(f"{k}X")
        self.rec.log("campbell/orders", rr.LineStrips2D(strips, colors=[GREY], labels=labels, show_labels=True,
                                                        radii=rr.Radius.ui_points(0.8)), static=True)
        ax = self.map_axes()
        self.axes("waterfall", ax, "frequency (Hz)", "speed (rpm)", "")
        strips, labels = [], []
        for k in (1, 2, 3, 4, 5):
            rpm_end = min(self.s.rpm_max, self.opt.fmax_hz * 60 / k)
            strips.append(ax.to_canvas([0, k * rpm_end / 60], [0, rpm_end]))
            labels.append(f"{k}X")
        self.rec.log("waterfall/orders", rr.LineStrips2D(strips, colors=[(200, 200, 200, 150)],
                                                         radii=rr.Radius.ui_points(0.5), draw_order=5.0), static=True)
        self.rec.log("waterfall/order_labels", rr.Points2D(np.array([st[-1] for st in strips]) + [8.0, -8.0],
                                                           labels=labels, show_labels=True, colors=[(200, 200, 200)],
                                                           radii=rr.Radius.ui_points(0.1)), static=True)
        for group in ("displacement", "velocity"):
            unit = "µm" if group == "displacement" else "mm/s"
            self.axes(f"bode/{group}", Axes2D((0.0, self.s.rpm_max), (0.0, 1.0), **BODE_AMP),
                           "", f"1X ({unit} pk)", "", y_ticks=[], name="amplitude_axes")
            self.axes(f"bode/{group}", Axes2D((0.0, self.s.rpm_max), (0.0, 360.0), **BODE_PHASE),
                           "speed (rpm)", "phase lag (°)", "", y_ticks=[0, 90, 180, 270, 360], name="phase_axes")

    def campbell_model(self, doc: dict) -> None:
        """The model's Campbell diagram (``rig modal --json``'s document), critical speeds, stator mode."""
        c = doc.get("campbell", {})
        ax = self.campbell_axes()
        for w, name in (("F", "forward"), ("B", "backward"), ("S", "stator")):
            pts = [(s, f) for s, fs, ws in zip(c.get("speeds_rpm", []), c.get("frequencies_hz", []), c.get("whirl", []))
                   for f, ww in zip(fs, ws) if ww == w and f <= self.opt.campbell_fmax_hz and s <= self.s.rpm_max]
            if pts:
                a = np.array(pts)
                self.rec.log(f"campbell/model/{name}", rr.Points2D(ax.to_canvas(a[:, 0], a[:, 1]),
                                                                   colors=[WHIRL_COLORS[w]],
                                                                   radii=rr.Radius.ui_points(3.0)), static=True)
        crit = [s for s in doc.get("critical_speeds_rpm", []) if s <= self.s.rpm_max]
        if crit:
            self.rec.log("campbell/critical", rr.Points2D(ax.to_canvas(crit, np.array(crit) / 60.0),
                                                          labels=[f"{s:.0f} rpm" for s in crit], show_labels=True,
                                                          colors=[WHITE], radii=rr.Radius.ui_points(6.0)),
                         static=True)
        fst = doc.get("stator_mode_hz")
        if fst:
            self.rec.log("campbell/stator_mode", rr.LineStrips2D(
                [ax.to_canvas([0, self.s.rpm_max], [fst, fst])], colors=[WHIRL_COLORS["S"]],
                labels=[f"3# Frame {fst:.1f} Hz"], show_labels=True, radii=rr.Radius.ui_points(0.8)), static=True)

    def refresh(self, *, everything: bool = True) -> None:
        """Rewrite the plots that are not over time: full-rate timebase, rpm–frequency map,
        measured Campbell peaks, Bode. Static entities, overwritten in place (the viewer
        keeps the last; a gRPC server's buffer keeps them within its memory limit)."""
        self._n_refresh += 1
        self.refresh_timebase()
        if self.s.map is not None and (everything or self._n_refresh % self.opt.map_every == 0):
            ax = self.map_axes()
            img = self.s.map.rgb()
            f = self.s.map_f
            # map pixel (column j, row i) covers f[j] ± df/2, rpm of row (top = highest)
            df = f[1] - f[0] if len(f) > 1 else 1.0
            n_rows = img.shape[0]
            rpm_top = (n_rows - 0.5) * self.opt.rpm_step
            u0, v0 = ax.to_canvas(f[0] - df / 2, rpm_top)[0]
            u1, v1 = ax.to_canvas(f[-1] + df / 2, -0.5 * self.opt.rpm_step)[0]
            self.rec.log("waterfall/map", rr.Image(img, draw_order=-20.0), rr.Transform3D(
                translation=[float(u0), float(v0), 0.0],
                scale=[float(u1 - u0) / img.shape[1], float(v1 - v0) / img.shape[0], 1.0]), static=True)
        if self.s.peaks:
            ax = self.campbell_axes()
            pts = np.concatenate([np.column_stack([np.full(len(a), r), a[:, 0]]) for r, a in self.s.peaks.values()
                                  if len(a)] or [np.zeros((0, 2))])
            self.rec.log("campbell/measured", rr.Points2D(ax.to_canvas(pts[:, 0], pts[:, 1]), colors=[ORANGE],
                                                          radii=rr.Radius.ui_points(2.0)), static=True)
        if self.s.fm_points:
            a = np.array(self.s.fm_points)
            ax = self.campbell_axes()
            self.rec.log("campbell/fm", rr.Points2D(ax.to_canvas(a[:, 0], a[:, 1]), colors=[MAGENTA],
                                                    radii=rr.Radius.ui_points(3.0)), static=True)
            axm = self.map_axes()
            self.rec.log("waterfall/fm", rr.Points2D(axm.to_canvas(a[:, 1], a[:, 0]), colors=[MAGENTA],
                                                     radii=rr.Radius.ui_points(2.0)), static=True)
        self.refresh_bode()

    def refresh_bode(self) -> None:
        for group, quantity in (("displacement", "displacement"), ("velocity", "velocity")):
            chans = [c for c in self.s.ch.values() if c.quantity == quantity and c.bode]
            if not chans:
                continue
            top = nice_limit(max(max(b[1] for b in c.bode) for c in chans))
            ax_a = Axes2D((0.0, self.s.rpm_max), (0.0, top), **BODE_AMP)
            ax_p = Axes2D((0.0, self.s.rpm_max), (0.0, 360.0), **BODE_PHASE)
            unit = chans[0].unit
            self.axes(f"bode/{group}", ax_a, "", f"1X ({unit} pk)", "", name="amplitude_axes")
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

    def refresh_timebase(self) -> None:
        T = self.s.data_end()
        if T is None:
            return
        for st in STATIONS:
            chans = [c for c in self.s.ch.values() if c.station == st]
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
            self.axes(base, ax, f"time before the latest sample (s), {n} samples at {fs:g} Hz", unit, "",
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
            p = self.s.window_pulses(T - n / fs, T) - T
            strips = [ax.to_canvas([q, q], [lim * 0.85, lim]) for q in p]
            self.rec.log(f"{base}/keyphasor", rr.LineStrips2D(strips, colors=[ORANGE], radii=rr.Radius.ui_points(1.0)),
                         static=True)
