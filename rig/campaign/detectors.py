"""Detectors as ``rig campaign`` runs them: the interface, and the built-in ones.

The interface (what a user's detector is)::

    def detect(data: RunData, **options) -> Iterable[Detection]

``data`` holds one run as measured — the channels in engineering units, as the DAQ gave
them — and what a monitoring system would know about the machine, never the truth:

- ``channels``: {name: 1-D float array} (m for probes, m/s for pickups; NaN where a block
  was lost), all at ``fs_hz``, sample k at ``t0_s + k / fs_hz`` (s from the run start);
- ``rpm``: the drive's speed reading per sample; ``keyphasor_s``: once-per-turn pulse
  times (s, same clock; pulses may be missing); :meth:`RunData.speed_and_angle` gives f_r
  (Hz) and the shaft angle (rad) per sample from them;
- ``units`` per channel; ``meta``: ``config`` (the rig's nominal configuration: the
  campaign's base rig, without the run's faults), ``calibration`` (per channel),
  ``window_s`` (the campaign's analysis window).

A detector yields :class:`Detection` s — ``t_s`` (the time the decision refers to, s from
the run start: the end of the data it used), ``score`` (larger = more evidence of a fault;
a run's score is its largest), and optionally ``freq_hz`` (the frequency it attributes the
fault to), ``channel``, ``detected`` (its own yes/no). It may yield one per analysis window
(then the campaign can tell when it detected) or one for the run. Options come from the
campaign spec's ``[[detector]]`` table. A detector is named ``"module:function"``,
``"path/to/file.py:function"`` or one of :data:`BUILTIN`.

A detector that is not built in is Python code that the spec names, and it runs with the
user's rights: ``code_file`` says which file a name runs, and ``rig campaign`` runs only
files inside the spec's own folder tree (and this package's modules) unless told
``--allow-code-outside-spec``.

Built-in detectors (per window of ``window_s``, score = largest over ``channels``):

- ``fm_sideband`` — the rig's f_M ± k·f_r detector (rig.diagnostics.detect.analyse_window): the
  score is the margin (dB) of its decision, min(SNR(f_M) − T_line, max SNR(f_M ± f_r) −
  T_sideband): it detects exactly when the score is > 0. Where no line clears T_line the
  strongest unlocked bin of the band stands in for f_M (so every window has a score).
- ``order_2x`` — 2X/1X amplitude ratio (or the 2X amplitude) along the shaft angle
  (misalignment).
- ``envelope`` — the envelope spectrum (Hilbert envelope of ``band_hz``): SNR (dB) of its
  line at ``order`` × f_r (default: the 3# CRB's outer-race pass, BPFO), or of its first
  ``harmonics`` harmonics, over the median of the envelope spectrum (outer-race defect).
- ``vector_1x_change`` — |V₁(t) − V₁(first window)| / |V₁(first window)| of the 1X
  vector (unbalance change, blade loss).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.diagnostics import detect, dsp, frame
from rig.diagnostics.detect import DetectParams
from sim.bearing import defect_orders

STATOR_PICKUPS = ("frame3_v", "frame3_h", "support3_v", "support3_h")
PROBES = ("disk1_v", "disk1_h", "disk2_v", "disk2_h")


@dataclass
class RunData:
    """One run as measured (see the module docstring)."""
    channels: dict[str, np.ndarray]
    fs_hz: float
    t0_s: float
    rpm: np.ndarray
    keyphasor_s: np.ndarray
    units: dict[str, str] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(next(iter(self.channels.values()))) if self.channels else 0

    def times_s(self) -> np.ndarray:
        return self.t0_s + np.arange(self.n) / self.fs_hz

    def speed_and_angle(self) -> tuple[np.ndarray, np.ndarray]:
        """f_r (Hz) and shaft angle (rad) per sample, by rig.diagnostics.dsp.speed_and_angle's
        rule (the keyphasor where it covers the record, else ``rpm``)."""
        if "_speed" not in self.__dict__:
            self._speed = dsp.speed_and_angle(self.times_s(), self.fs_hz, np.asarray(self.rpm, float),
                                              self.keyphasor_s)
        return self._speed

    def windows(self, window_s: float) -> Iterator[tuple[int, int, float]]:
        """Consecutive windows (i0, i1, t_end_s) of ``window_s`` seconds (no overlap)."""
        m = int(round(window_s * self.fs_hz))
        if m < 64:
            raise ValueError(f"window_s = {window_s} s is shorter than 64 samples")
        for i0 in range(0, self.n - m + 1, m):
            yield i0, i0 + m, self.t0_s + (i0 + m) / self.fs_hz

    def channel(self, name: str) -> np.ndarray:
        """A channel with lost samples bridged linearly (NaN-free), as `rig diagnose` does."""
        x = np.asarray(self.channels[name], float)
        bad = np.isnan(x)
        if bad.any():
            if bad.all():
                return np.zeros_like(x)
            k = np.arange(len(x))
            x = x.copy()
            x[bad] = np.interp(k[bad], k[~bad], x[~bad])
        return x


@dataclass(frozen=True)
class Detection:
    """One decision of a detector (see the module docstring)."""
    t_s: float
    score: float
    freq_hz: float | None = None
    channel: str | None = None
    detected: bool | None = None

    def to_dict(self) -> dict:
        return {"t_s": float(self.t_s), "score": _finite(self.score),
                "freq_hz": None if self.freq_hz is None else float(self.freq_hz),
                "channel": self.channel, "detected": self.detected}


def _finite(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else (-1e300 if v < 0 else 1e300)


def _best(cands: list[Detection | None]) -> Detection | None:
    cands = [c for c in cands if c is not None and math.isfinite(c.score)]
    return max(cands, key=lambda c: c.score) if cands else None


def _present(data: RunData, channels) -> list[str]:
    chans = [c for c in channels if c in data.channels]
    if not chans:
        raise ValueError(f"detector: none of the channels {list(channels)} in the run")
    return chans


def _best_per_window(data: RunData, channels, window_s: float | None,
                     detect_one: Callable[[str, slice, float], Detection | None]) -> Iterator[Detection]:
    """The loop every built-in detector shares: for each window in which the shaft turns
    (f_r ≥ 1 Hz throughout), ``detect_one(channel, samples, t_end)`` on each channel
    present; yields the window's best-scoring detection (None and NaN scores left out)."""
    f_r, _ = data.speed_and_angle()
    chans = _present(data, channels)
    for i0, i1, t_end in data.windows(window_s or data.meta.get("window_s", 1.0)):
        if np.min(f_r[i0:i1]) < 1.0:
            continue
        best = _best([detect_one(c, slice(i0, i1), t_end) for c in chans])
        if best is not None:
            yield best


# ---------------------------------------------------------------- fm_sideband

def fm_sideband(data: RunData, *, channels=STATOR_PICKUPS, window_s: float | None = None,
                band_hz=(100.0, 1000.0), pfa: float = 1e-3, pfa_sideband: float = 1e-3,
                locked_orders=None, require: str = "sideband") -> Iterator[Detection]:
    """The f_M ± k·f_r detector of rig.diagnostics.detect (module docstring): one detection per window,
    the channel with the largest margin. ``band_hz``: where f_M is searched (default
    100–1000 Hz, the band of the stator's local modes; the full band would also take the
    2–3 kHz journal-on-contact resonance of a tight bearing, which is modulated by f_r too).
    ``require``: "sideband" (the detector's rule: f_M and f_M ± f_r; score = the smaller
    margin, both thresholds moved together along the ROC) or "line" (its first stage alone:
    score = the margin of the f_M line)."""
    if require not in ("sideband", "line"):
        raise ValueError(f"detector fm_sideband: require must be 'sideband' or 'line' (got {require!r})")
    from rig.diagnostics.analysis import bearing_orders

    cfg = data.meta.get("config") or {}
    lo = tuple(bearing_orders(cfg)) if locked_orders is None else tuple(locked_orders)
    p = DetectParams(band_hz=(float(band_hz[0]), float(band_hz[1])), pfa=pfa, pfa_sideband=pfa_sideband,
                     locked_orders=lo)
    f_r, ang = data.speed_and_angle()
    xs = {c: data.channel(c) for c in _present(data, channels)}

    def one(c: str, w: slice, t_end: float) -> Detection:
        m_line, m_sb, f, det = fm_margin(xs[c][w], data.fs_hz, f_r[w], ang[w], p)
        score = m_line if require == "line" else min(m_line, m_sb)
        return Detection(t_end, score, f, c, det if require == "sideband" else m_line > 0)

    yield from _best_per_window(data, channels, window_s, one)


def fm_margin(x, fs: float, f_r, angle_rad, params: DetectParams
              ) -> tuple[float, float, float | None, bool]:
    """(margin of the f_M line dB, margin of the better f_M ± f_r dB, f_M Hz, detected) of
    one window: see the module docstring."""
    fr = detect.prepare(x, fs, f_r, angle_rad=angle_rad, params=params)
    r = detect._analyse(fr, params)
    if r["f_m_hz"] is not None:
        sb = [s for s in r["sidebands"] if abs(s["k"]) == 1 and not s["on_locked_line"]]
        m_sb = max((s["snr_db"] for s in sb), default=-60.0) - r["threshold_sideband_db"]
        return r["snr_f_m_db"] - r["threshold_db"], m_sb, r["f_m_hz"], bool(r["detected"])
    # no line over T_line: the strongest unlocked bin of the band, with its sidebands
    sel = detect._search_mask(fr, detect._band(fr, params))
    if not sel.any():
        return -math.inf, -math.inf, None, False
    enbw = dsp.enbw_bins(params.window, len(fr.xw))
    t_line = frame.threshold(int(sel.sum()), params.pfa, params.floor_bins, enbw)
    t_sb = frame.threshold(3, params.pfa_sideband, params.floor_bins, enbw)
    # the strongest unlocked local maximum that is not window leakage of a stronger line (a
    # skirt bin of a strong 2X is no evidence of a line; the main path rejects it too)
    peak = frame.local_maxima(fr.amp)
    idx = np.nonzero(sel & peak)[0] if (sel & peak).any() else np.nonzero(sel)[0]
    ranked = idx[np.argsort(fr.snr[idx])[::-1]][:64]
    i = next((int(j) for j in ranked if not frame._leakage(fr, int(j))), int(ranked[-1]))
    f_c = float(i * fr.df)
    amp_1x = abs(detect._vectors(fr)[0])
    sbs = detect._sidebands(fr, f_c, (-1, 1), amp_1x)
    m_sb = max((s["snr_db"] for s in sbs if not s["on_locked_line"]), default=-60.0) - 10 * math.log10(t_sb)
    return 10 * math.log10(max(fr.snr[i], 1e-30) / t_line), m_sb, f_c, False


# ---------------------------------------------------------------- order_2x

def order_2x(data: RunData, *, channels=PROBES, window_s: float | None = None,
             metric: str = "ratio") -> Iterator[Detection]:
    """2X per window (tracked along the shaft angle), largest channel: ``metric`` "ratio"
    (2X/1X, the textbook indicator of misalignment) or "amplitude" (2X in the channel's unit;
    it does not move with the 1X response across speeds, but carries the probes' 2X runout)."""
    if metric not in ("ratio", "amplitude"):
        raise ValueError(f"detector order_2x: metric must be 'ratio' or 'amplitude' (got {metric!r})")
    f_r, ang = data.speed_and_angle()
    xs = {c: data.channel(c) for c in _present(data, channels)}

    def one(c: str, w: slice, t_end: float) -> Detection:
        a1 = abs(dsp.order_vector(xs[c][w], ang[w], 1.0))
        a2 = abs(dsp.order_vector(xs[c][w], ang[w], 2.0))
        v = a2 if metric == "amplitude" else (a2 / a1 if a1 > 0 else 0.0)
        return Detection(t_end, v, 2.0 * float(np.mean(f_r[w])), c)

    yield from _best_per_window(data, channels, window_s, one)


# ---------------------------------------------------------------- envelope

def envelope(data: RunData, *, channels=("support3_v", "support3_h"), window_s: float | None = None,
             band_hz=(1000.0, 5000.0), order: float | None = None, harmonics: int = 3
             ) -> Iterator[Detection]:
    """Per window: the envelope spectrum's lines at k·order·f_r (k = 1..harmonics; ``order``
    default: the 3# CRB's outer-race pass Z/2 (1 − d_b/d_m)), largest SNR (dB) over the
    median of the envelope spectrum between 0.5 and 6 times the first line."""
    cfg = data.meta.get("config") or {}
    if order is None:
        b = cfg.get("bearing3")
        if not b:
            raise ValueError("detector envelope: give order (no bearing3 in the config)")
        order = defect_orders(int(b["rollers"]), b["roller_diameter"], b["pitch_diameter"])["BPFO"]
    f_r, _ = data.speed_and_angle()
    xs = {c: data.channel(c) for c in _present(data, channels)}

    def one(c: str, w: slice, t_end: float) -> Detection:
        f0 = float(order * np.mean(f_r[w]))
        f, a = dsp.envelope_spectrum(xs[c][w], data.fs_hz, band_hz=band_hz)
        df = f[1]
        floor = np.median(a[(f > 0.5 * f0) & (f < 6 * f0)]) + 1e-300
        best, fb = -math.inf, None
        for k in range(1, harmonics + 1):
            j = int(round(k * f0 / df))
            if j + 2 >= len(a):
                break
            jj = j - 2 + int(np.argmax(a[j - 2:j + 3]))
            s = 20 * math.log10(a[jj] / floor)
            if s > best:
                best, fb = s, float(f[jj] / k)
        return Detection(t_end, best, fb, c)

    yield from _best_per_window(data, channels, window_s, one)


# ---------------------------------------------------------------- vector_1x_change

def vector_1x_change(data: RunData, *, channels=PROBES, window_s: float | None = None) -> Iterator[Detection]:
    """|V₁ − V₁,ref| / |V₁,ref| per window, the reference the first window's 1X vector."""
    f_r, ang = data.speed_and_angle()
    xs = {c: data.channel(c) for c in _present(data, channels)}
    ref: dict[str, complex] = {}

    def one(c: str, w: slice, t_end: float) -> Detection | None:
        v = dsp.order_vector(xs[c][w], ang[w], 1.0)
        if c not in ref:
            ref[c] = v
            return None
        return Detection(t_end, abs(v - ref[c]) / max(abs(ref[c]), 1e-300), float(np.mean(f_r[w])), c)

    yield from _best_per_window(data, channels, window_s, one)


BUILTIN: dict[str, Callable[..., Iterable[Detection]]] = {
    "fm_sideband": fm_sideband, "order_2x": order_2x, "envelope": envelope,
    "vector_1x_change": vector_1x_change}


class _SourceLoader(importlib.abc.SourceLoader):
    """Imports a detector module from its file's text (given, for a remote worker)."""

    def __init__(self, path: Path, source: str):
        self.path, self.source = path, source

    def get_filename(self, fullname: str) -> str:
        return str(self.path)

    def get_data(self, path: str) -> bytes:
        return self.source.encode()


def _split(spec: str) -> tuple[str, str]:
    mod_name, sep, func = spec.rpartition(":")
    if not sep or not mod_name or not func:
        raise ValueError(f"detector {spec!r}: expected a built-in ({', '.join(BUILTIN)}), "
                         f"'module:function' or 'file.py:function'")
    return mod_name, func


def code_file(spec: str, *, base: Path | None = None) -> tuple[Path | None, bool]:
    """(the Python file the detector ``spec`` runs, whether it is inside ``base``'s folder
    tree or this package): (None, True) for a built-in. Nothing is imported or run to
    find out; for ``module:function`` the file is the top-level package's."""
    if spec in BUILTIN:
        return None, True
    mod_name, _ = _split(spec)
    if mod_name.endswith(".py"):
        path = Path(mod_name)
        if base is not None and not path.is_absolute():
            path = base / path
        path = path.resolve()
        return path, base is not None and path.is_relative_to(Path(base).resolve())
    top = mod_name.split(".")[0]
    try:
        found = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        found = None
    if found is None:
        raise ValueError(f"detector {spec!r}: no module named {top!r}")
    origin = Path(found.origin).resolve() if found.origin and found.has_location else None
    return origin, top == __name__.split(".")[0]


def resolve(spec: str, *, base: Path | None = None, source: str | None = None) -> Callable:
    """The detector function named by ``spec``: a built-in name, ``module:function`` or
    ``path/file.py:function`` (relative to ``base``). ``source``: the file's text, given
    instead of reading it (a remote worker of a campaign receives it so)."""
    if spec in BUILTIN:
        return BUILTIN[spec]
    mod_name, func = _split(spec)
    if mod_name.endswith(".py"):
        path = Path(mod_name)
        if base is not None and not path.is_absolute():
            path = base / path
        if source is None:
            try:
                source = path.read_text()
            except OSError as e:
                raise ValueError(f"detector {spec!r}: cannot read {path} ({e.strerror})") from None
        # A user detector is Python code the user names in the campaign spec (the plugin
        # interface, like a module name): it is imported as a module, never read as data.
        loader = _SourceLoader(path, source)
        mspec = importlib.util.spec_from_loader(f"rig_user_detector_{abs(hash(str(path)))}", loader,
                                                origin=str(path))
        mod = importlib.util.module_from_spec(mspec)
        try:
            loader.exec_module(mod)
        except Exception as e:  # noqa: BLE001 - a user's file: say which and why
            raise ValueError(f"detector {spec!r}: {type(e).__name__}: {e}") from None
    else:
        try:
            mod = importlib.import_module(mod_name)
        except ImportError as e:
            raise ValueError(f"detector {spec!r}: {e}") from None
    fn = getattr(mod, func, None)
    if not callable(fn):
        raise ValueError(f"detector {spec!r}: no function {func!r} in {mod_name}")
    return fn


def run_detector(fn: Callable, data: RunData, options: dict) -> list[Detection]:
    """Call a detector and check what it yields (one line naming the problem)."""
    out = []
    for d in fn(data, **options) or ():
        if not isinstance(d, Detection):
            raise ValueError(f"detector {getattr(fn, '__name__', fn)!r} yielded {type(d).__name__}, "
                             f"not a Detection")
        if not (math.isfinite(d.t_s) and not math.isnan(d.score)):
            raise ValueError(f"detector {getattr(fn, '__name__', fn)!r}: a Detection needs a finite t_s "
                             f"and a score (got t_s={d.t_s}, score={d.score})")
        out.append(d)
    return out

