"""What the commands print: paths as a shell would type them, a progress bar, the one-line
summary of an offline run."""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path


def quoted(path: str | Path) -> str:
    """A path as a shell would need it typed (quoted when it holds spaces or the like), so
    that a printed "wrote ..." can be pasted into the next command."""
    return shlex.quote(str(path))


def progress(label: str):
    """A progress bar on stderr: ``show(frac, done_s)`` with the fraction done and, for the
    speed figure, the simulated seconds done (settle included). Its clock starts at the
    first call, when the timed work starts (after any compilation)."""
    t0: list[float] = []
    tty = sys.stderr.isatty()
    last = [-1.0]

    def show(frac: float, done_s: float | None = None) -> None:
        if not t0:
            t0.append(time.perf_counter())
        pct = int(frac * 100)
        if pct == last[0] or (not tty and pct < 100 and pct - last[0] < 10):
            return
        last[0] = pct
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        wall = time.perf_counter() - t0[0]
        extra = f"  {done_s / wall:5.1f}x real time" if done_s and wall > 0 else ""
        end = "\n" if (pct >= 100 or not tty) else ""
        print(f"\r{label} [{bar}] {pct:3d}%{extra}", end=end, file=sys.stderr, flush=True)

    return show


def run_line(duration_s: float, settle_s: float, fs_hz: float, wall_s: float, *, events: int | None = None,
             contact: float | None = None) -> str:
    """The summary of an offline run, the same for every output: what was simulated, at
    which step rate, and how fast (simulated seconds, settle included, per wall second of
    the run, compilation left out: the progress bar's figure)."""
    line = (f"run: {duration_s:g} s + {settle_s:g} s settle simulated at {fs_hz:g} Hz in {wall_s:.2f} s"
            f" ({(duration_s + settle_s) / max(wall_s, 1e-9):.1f}x real time)")
    if events is not None:
        line += f", {events} contact events"
    if contact is not None:
        line += f", contact {100 * contact:.0f} % of the time"
    return line


def say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
