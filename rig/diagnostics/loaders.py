"""Recordings in, arrays out: MCAP, NPZ and CSV (docs/design.md) to channels, sample rate,
speed and keyphasor. The only place that knows file formats."""

from __future__ import annotations

import csv
import json
import math
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rig.diagnostics import dsp


RESERVED = {"fs", "t", "time", "rpm", "keyphasor", "units", "start_ns"}


def _is_sim_truth(name: str) -> bool:
    """Simulator ground truth in `rig simulate` files (contact state, bearing force)."""
    return name.endswith("_contact") or "_force_" in name


# ---------------------------------------------------------------- loading

def load_channels(path: str | Path, channels: Sequence[str] | None = None
                  ) -> tuple[dict[str, np.ndarray], float, np.ndarray | None, np.ndarray | None, dict]:
    """Read a recording: (channels {name: 1-D array}, fs (Hz), rpm per sample or None,
    keyphasor pulse times (s) or None, meta). Layouts in docs/design.md: NPZ with ``fs``, one
    1-D array per channel and ``rpm`` or ``keyphasor`` (pulse times); CSV with a header,
    ``time`` (s), ``rpm`` (or a ``keyphasor`` tach signal column) and one column per
    channel. Raises ValueError with one line naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix == ".mcap":
        chans, fs, rpm, kp, meta = _load_mcap(p, channels)
    elif suffix == ".npz":
        chans, fs, rpm, kp, meta = _load_npz(p)
    elif suffix == ".csv":
        chans, fs, rpm, kp, meta = _load_csv(p)
    else:
        raise ValueError(f"{p}: not a recording (expected .npz, .csv or .mcap)")
    if not chans:
        raise ValueError(f"{p}: no channel arrays in the file")
    if channels:
        unknown = [c for c in channels if c not in chans]
        if unknown:
            raise ValueError(f"{p}: no channel '{unknown[0]}' (has: {', '.join(chans)})")
        chans = {c: chans[c] for c in channels}
    meta.update(file=str(p), channels=list(chans), fs_hz=fs)
    return chans, fs, rpm, kp, meta


def _load_mcap(p: Path, channels):
    """Our MCAP log: channels in engineering units on one clock, rpm per sample from the speed
    readings, keyphasor pulses; a lost block (NaN) is bridged linearly and counted in meta."""
    from replay.reader import load_log

    log = load_log(p, channels=channels)
    if not log.channels:
        raise ValueError(f"{p}: no sample blocks in the log")
    rates = {c.fs_hz for c in log.channels.values()}
    if len(rates) > 1:
        raise ValueError(f"{p}: channels at different rates {sorted(rates)}; use --channels")
    fs = rates.pop()
    t0 = max(c.t0_s for c in log.channels.values())
    t1 = min(c.t0_s + len(c.values) / fs for c in log.channels.values())
    n = int(round((t1 - t0) * fs))
    chans, bridged = {}, 0
    for name, c in log.channels.items():
        i0 = int(round((t0 - c.t0_s) * fs))
        v = c.values[i0:i0 + n].copy()
        bad = np.isnan(v)
        if bad.any():
            bridged += int(bad.sum())
            k = np.arange(n)
            v[bad] = np.interp(k[bad], k[~bad], v[~bad])
        chans[name] = v
    t = t0 + np.arange(n) / fs
    rpm = log.rpm_at(t)
    kp = log.keyphasor_s - t0 if len(log.keyphasor_s) else None
    model = log.meta.get("model") if isinstance(log.meta.get("model"), dict) else {}
    meta = {"source": "mcap", "samples_bridged": bridged, "model_frame_mode_hz": model.get("frame_mode_hz"),
            "config": log.meta.get("config") if isinstance(log.meta.get("config"), dict) else None,
            "missing_blocks": {k: c.missing_blocks for k, c in log.channels.items() if c.missing_blocks},
            "units": {k: c.unit for k, c in log.channels.items()}}
    return chans, fs, rpm, kp, meta


def _npz_arrays(p: Path) -> dict[str, np.ndarray]:
    """The arrays of an NPZ. Members stored uncompressed (np.savez) are memory-mapped,
    read-only: a 10-minute recording then costs no copy and no CRC pass, and forked
    workers read their channel themselves. Compressed members go through np.load."""
    out = {}
    with zipfile.ZipFile(p) as zf, open(p, "rb") as fh:
        for info in zf.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if info.compress_type == zipfile.ZIP_STORED:
                fh.seek(info.header_offset)
                local = fh.read(30)
                fh.seek(info.header_offset + 30 + int.from_bytes(local[26:28], "little")
                        + int.from_bytes(local[28:30], "little"))
                major, _ = np.lib.format.read_magic(fh)
                read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
                shape, fortran, dtype = read(fh)
                if not dtype.hasobject and not fortran and len(shape) <= 1:
                    if shape == ():
                        out[name] = np.fromfile(fh, dtype=dtype, count=1).reshape(())
                    elif shape[0] == 0:
                        out[name] = np.zeros(shape, dtype)
                    else:
                        out[name] = np.memmap(p, dtype=dtype, mode="r", offset=fh.tell(), shape=shape)
                    continue
            with zf.open(info) as member:
                out[name] = np.lib.format.read_array(member, allow_pickle=False)
    return out


def _load_npz(p: Path):
    try:
        data = _npz_arrays(p)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise ValueError(f"{p}: not a readable NPZ file ({' '.join(str(e).split())})") from None
    fs = _fs_of(p, data.get("fs"), data.get("t", data.get("time")))
    rpm = data.get("rpm")
    kp = data.get("keyphasor")
    lengths = [len(v) for k, v in data.items() if k not in RESERVED and v.ndim == 1]
    n = len(rpm) if rpm is not None else (max(set(lengths), key=lengths.count) if lengths else 0)
    chans, skipped = {}, []
    for k, v in data.items():
        if k in RESERVED:
            continue
        if v.ndim != 1 or len(v) != n or not np.issubdtype(v.dtype, np.number) or _is_sim_truth(k):
            skipped.append(k)
            continue
        chans[k] = v
    rpm, kp = _speed(p, rpm, kp, n)
    source = "rig simulate" if any(_is_sim_truth(k) for k in data) else "npz"
    return chans, fs, rpm, kp, {"format": "npz", "source": source, "skipped": skipped,
                                "units": _npz_units(data, chans, source)}


def _npz_units(data: dict, chans: dict, source: str) -> dict[str, str]:
    """Each channel's unit: the ``units`` JSON of `rig export`, the simulator's layout
    (``<station>_<y|z>`` m, ``..._vel`` m/s), or '' where the file does not say."""
    if "units" in data and data["units"].shape == ():
        try:
            given = json.loads(str(data["units"]))
        except ValueError:
            given = {}
        if isinstance(given, dict):
            return {k: str(given.get(k, "")) for k in chans}
    if source == "rig simulate":
        return {k: "m/s" if k.endswith("_vel") else "m" for k in chans}
    return {k: "" for k in chans}


def _load_csv(p: Path):
    try:
        with p.open(newline="") as fh:
            header = [h.strip() for h in next(csv.reader(fh))]
    except (StopIteration, UnicodeDecodeError, csv.Error) as e:
        raise ValueError(f"{p}: not a CSV file with a header ({e or 'empty'})") from None
    if "time" not in header:
        raise ValueError(f"{p}: CSV has no 'time' column (columns: {', '.join(header)})")
    try:
        a = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as e:
        raise ValueError(f"{p}: bad CSV data ({' '.join(str(e).split())})") from None
    if a.shape[1] != len(header):
        raise ValueError(f"{p}: {a.shape[1]} columns of data under {len(header)} names")
    cols = {h: a[:, i] for i, h in enumerate(header)}
    fs = _fs_of(p, None, cols["time"])
    kp = None
    if "keyphasor" in cols and "rpm" not in cols:
        kp = dsp.tach_pulses(cols["keyphasor"], fs) + cols["time"][0]
    rpm, kp = _speed(p, cols.get("rpm"), kp, a.shape[0])
    chans = {h: v for h, v in cols.items() if h not in RESERVED}
    return chans, fs, rpm, kp, {"format": "csv", "source": "csv", "skipped": []}


def _fs_of(p: Path, fs, t) -> float:
    if fs is not None:
        try:
            v = float(np.asarray(fs).reshape(-1)[0])
        except (ValueError, IndexError):
            v = float("nan")
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{p}: 'fs' must be a sample rate > 0 Hz (got {fs!r})")
        return v
    if t is None or len(t) < 2:
        raise ValueError(f"{p}: no 'fs' and no time column to take the sample rate from")
    dt = np.diff(np.asarray(t, float))
    step = float(np.median(dt))
    if not step > 0 or np.max(np.abs(dt - step)) > 1e-3 * step:
        raise ValueError(f"{p}: time column is not uniformly sampled")
    return 1.0 / step


def _speed(p: Path, rpm, kp, n: int):
    if rpm is not None:
        rpm = np.asarray(rpm)
        if rpm.shape != (n,) or not np.issubdtype(rpm.dtype, np.number) or not np.isfinite(rpm).all():
            raise ValueError(f"{p}: 'rpm' must have one finite value per sample ({n})")
    if kp is not None:
        kp = np.asarray(kp, float).reshape(-1)
        if len(kp) < 2 or np.any(np.diff(kp) <= 0):
            raise ValueError(f"{p}: 'keyphasor' must be increasing pulse times (s), at least two")
    if rpm is None and kp is None:
        raise ValueError(f"{p}: no 'rpm' and no 'keyphasor': the speed is needed for orders")
    return rpm, kp
