"""The viewer's layout (Rerun blueprint): an overview tab like a machinery engineer's screen and
a tab per family of plots, each 2D view bounded to its canvas."""

from __future__ import annotations

import rerun.blueprint as rrb

from rig.bus import wire
from rig.viewer.axes import Axes2D
from rig.viewer.axes import BODE_AMP, BODE_PHASE, ORBIT_AX, TIMEBASE_AX, WIDE_AX
from rig.viewer.state import STATIONS, TIMELINE, ViewOptions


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
