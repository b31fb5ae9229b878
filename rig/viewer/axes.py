"""Plot axes drawn on a 2D canvas, for the viewer's plots that are not over time (orbits,
Bode, Campbell, rpm–frequency map, full-rate timebase): Rerun's 2D views have no axes of
their own, so a plot is a box with ticks and labels in canvas units. Canvas v points down
(as in Rerun's 2D views); data y points up. Pure geometry, no rerun.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    """About ``n`` round tick values (1, 2, 5 × 10^k steps) covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return np.array([lo])
    raw = (hi - lo) / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(s * mag for s in (1, 2, 2.5, 5, 10) if s * mag >= raw * 0.999)
    first = math.ceil(lo / step - 1e-9) * step
    ticks = np.arange(first, hi + step * 1e-6, step)
    return np.round(ticks / step) * step


def nice_limit(v: float) -> float:
    """The round number (1, 2, 5 × 10^k) at or above |v| (> 0), for symmetric axes."""
    v = abs(float(v))
    if not (v > 0 and math.isfinite(v)):
        return 1.0
    mag = 10 ** math.floor(math.log10(v))
    return next(s * mag for s in (1, 2, 2.5, 5, 10) if s * mag >= v * 0.999)


def fmt(v: float) -> str:
    """A tick label: no trailing zeros, no exponent for the usual plot ranges."""
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e5 or a < 1e-3:
        return f"{v:.0e}"
    s = f"{v:.3f}".rstrip("0").rstrip(".")
    return s


@dataclass(frozen=True)
class Axes2D:
    """A plot box at (u0, v0) of size w × h canvas units showing x in x_range, y in y_range."""
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    u0: float = 0.0
    v0: float = 0.0
    w: float = 1000.0
    h: float = 600.0

    def to_canvas(self, x, y) -> np.ndarray:
        """(n, 2) float32 canvas points of data (x, y); y up in the data is v down on the canvas."""
        x0, x1 = self.x_range
        y0, y1 = self.y_range
        u = self.u0 + (np.asarray(x, float) - x0) / (x1 - x0) * self.w
        v = self.v0 + self.h - (np.asarray(y, float) - y0) / (y1 - y0) * self.h
        return np.column_stack([np.ravel(u), np.ravel(v)]).astype(np.float32)

    def box(self) -> np.ndarray:
        u0, v0, u1, v1 = self.u0, self.v0, self.u0 + self.w, self.v0 + self.h
        return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1], [u0, v0]], np.float32)

    def bounds(self, margin: float = 0.14, right: float = 0.4) -> tuple[list[float], list[float]]:
        """Canvas (u range, v range) around the box with room for the labels (``right``: the
        share of ``margin`` kept on the right, more for a legend there)."""
        mu, mv = max(margin * self.w, 90.0), max(margin * self.h, 50.0)
        return [self.u0 - mu, self.u0 + self.w + mu * right], [self.v0 - mv, self.v0 + self.h + mv + 40.0]

    def grid(self, *, nx: int = 6, ny: int = 5, x_ticks=None, y_ticks=None):
        """Grid lines and tick labels: (strips, label positions (n, 2), label texts)."""
        xt = nice_ticks(*self.x_range, nx) if x_ticks is None else np.asarray(x_ticks, float)
        yt = nice_ticks(*self.y_range, ny) if y_ticks is None else np.asarray(y_ticks, float)
        xt = xt[(xt >= self.x_range[0]) & (xt <= self.x_range[1])]
        yt = yt[(yt >= self.y_range[0]) & (yt <= self.y_range[1])]
        strips, pos, text = [], [], []
        for x in xt:
            strips.append(self.to_canvas([x, x], list(self.y_range)))
            pos.append(self.to_canvas(x, self.y_range[0])[0] + [0.0, 22.0])
            text.append(fmt(x))
        for y in yt:
            strips.append(self.to_canvas(list(self.x_range), [y, y]))
            pos.append(self.to_canvas(self.x_range[0], y)[0] - [0.06 * self.w, 0.0])
            text.append(fmt(y))
        return strips, np.array(pos, np.float32).reshape(-1, 2), text

    def title_positions(self) -> dict[str, np.ndarray]:
        """Where the x-axis title, the y-axis title and the plot title go."""
        return {"x": np.array([self.u0 + 0.5 * self.w, self.v0 + self.h + 58.0], np.float32),
                "y": np.array([self.u0 - 0.02 * self.w, self.v0 - 0.04 * self.h], np.float32),
                "title": np.array([self.u0 + 0.5 * self.w, self.v0 - 0.04 * self.h], np.float32)}


# canvases of the 2D plots (canvas units)
ORBIT_AX = dict(w=600.0, h=600.0)
WIDE_AX = dict(w=1000.0, h=560.0)
BODE_AMP = dict(w=1000.0, h=300.0)
BODE_PHASE = dict(v0=400.0, w=1000.0, h=240.0)
TIMEBASE_AX = dict(w=1000.0, h=380.0)
