"""``rig export``: a log's channels on one time grid, as the files ``rig diagnose`` reads.

Layouts (docs/design.md, "Files"):

- NPZ: ``fs`` (Hz, 0-d), one 1-D array per channel, ``rpm`` (same length), ``keyphasor``
  (pulse times, s, on the same clock); also 0-d ``start_ns`` (epoch ns of the first
  sample) and ``units`` (JSON text: channel → unit). Nothing else is 1-D, so a reader
  that takes every other 1-D array as a channel gets exactly the channels.
- CSV: a header, ``time`` (s from the first sample), ``rpm``, one column per channel.

Every channel shares one sample clock: sample k of every column is at ``k / fs`` (the
log's blocks placed by their first-sample times, ``replay.reader.load_log``). A block lost
in the log is NaN (``nan`` in CSV), as is a channel before it starts or after it ends.
``rpm`` is the motor speed interpolated at the sample times. Engineering units
(calibration applied) by default, ADC counts with ``engineering=False``.

Parquet is not offered: it needs pyarrow (a large dependency) and ``rig diagnose`` reads
NPZ and CSV; NPZ is numpy's own binary format and loads as fast as it is written.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from replay.reader import Log, grid_problem, load_log
from rig.errors import InputError

FORMATS = ("npz", "csv")


@dataclass
class Grid:
    """Channels on one sample clock: ``values[name][k]`` at ``k / fs_hz`` s."""
    fs_hz: float
    start_ns: int                  # epoch ns of sample 0
    values: dict[str, np.ndarray]
    units: dict[str, str]
    rpm: np.ndarray
    keyphasor_s: np.ndarray        # pulse times, s from sample 0

    @property
    def n(self) -> int:
        return len(self.rpm)


def to_grid(log: Log) -> Grid:
    """The log's channels placed on one grid (they must share a sample rate)."""
    if not log.channels:
        raise InputError("the log holds no sample blocks to export")
    rates = {c.fs_hz for c in log.channels.values()}
    if len(rates) > 1:
        by = ", ".join(f"{c.name} {c.fs_hz:g} Hz" for c in log.channels.values())
        raise InputError(f"the channels have different sample rates ({by}); "
                         f"export them separately with --channels")
    fs = rates.pop()
    t0 = min(c.t0_s for c in log.channels.values())
    k0 = {name: int(round((c.t0_s - t0) * fs)) for name, c in log.channels.items()}
    n = max(k0[name] + len(c.values) for name, c in log.channels.items())
    if why := grid_problem(n, max(len(c.values) for c in log.channels.values()), fs):
        raise InputError(f"the channels do not overlap in time: on one grid {why}")
    values = {}
    for name, c in log.channels.items():
        a = np.full(n, np.nan)
        a[k0[name]:k0[name] + len(c.values)] = c.values
        values[name] = a
    t = t0 + np.arange(n) / fs
    return Grid(fs_hz=fs, start_ns=log.start_ns + int(round(t0 * 1e9)), values=values,
                units={name: c.unit for name, c in log.channels.items()},
                rpm=log.rpm_at(t), keyphasor_s=log.keyphasor_s - t0)


def write_npz(grid: Grid, out: Path) -> None:
    reserved = {"fs", "rpm", "keyphasor", "start_ns", "units", "time"} & set(grid.values)
    if reserved:
        raise InputError(f"channel names clash with the NPZ layout: {', '.join(sorted(reserved))}")
    np.savez(out, fs=np.float64(grid.fs_hz), rpm=grid.rpm, keyphasor=grid.keyphasor_s,
             start_ns=np.int64(grid.start_ns), units=np.str_(json.dumps(grid.units)), **grid.values)


def write_csv(grid: Grid, out: Path, *, rows_per_write: int = 1 << 16) -> None:
    names = list(grid.values)
    raw = all(u == "counts" for u in grid.units.values())
    # time to the picosecond: at 25.6 kHz a step is 39.0625 µs, which 9 decimals round to
    # alternate steps, and the sample rate then reads back as 25599.7 Hz
    fmt = ["%.12f", "%.3f"] + ["%.0f" if raw else "%.9g"] * len(names)
    with open(out, "w", newline="") as f:
        f.write(",".join(["time", "rpm", *names]) + "\n")
        for a in range(0, grid.n, rows_per_write):
            b = min(grid.n, a + rows_per_write)
            block = np.column_stack([np.arange(a, b) / grid.fs_hz, grid.rpm[a:b],
                                     *(grid.values[k][a:b] for k in names)])
            np.savetxt(f, block, fmt=fmt, delimiter=",")


def export(paths: str | Path | Sequence[str | Path], out: str | Path, *, fmt: str,
           channels: Sequence[str] | None = None, engineering: bool = True) -> tuple[Grid, list[str]]:
    """Load the log and write it as ``fmt`` ("npz" or "csv"). Returns the grid written
    and one line per damaged input file (what was recovered, what was lost)."""
    if fmt not in FORMATS:
        raise InputError(f"--to {fmt}: not a format here (npz, csv)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # the caller says it, from log.damaged
        log = load_log(paths, channels=channels, engineering=engineering)
    grid = to_grid(log)
    (write_npz if fmt == "npz" else write_csv)(grid, Path(out))
    return grid, log.damaged
