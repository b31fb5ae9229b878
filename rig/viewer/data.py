"""What the viewer computes from the measured channels: pure functions on arrays.

Envelope decimation (min/max per bucket, carried across blocks), amplitude spectra scaled
to peak amplitude, the 1X vector by order tracking on the keyphasor, orbits, velocity →
displacement, spectral peaks, the rpm–frequency map, the linear model's 1X operating
and the tolerant reading of diagnostic reports. No rerun, no sockets: the viewer's
panels call these and log what they return.

Conventions (API 670 / Bently practice): amplitudes are peak (a 2 V sine reads 2 V); a 1X
vector X is the complex amplitude of x(t) = Re(X e^{iθ(t)}), θ the shaft angle counted from
the keyphasor pulse, so the phase lag — degrees from the pulse to the next positive peak —
is −arg X, in [0, 360).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import find_peaks

from rig.diagnostics import dsp

# ---------------------------------------------------------------- display units

_DISPLAY = {"m": (1e6, "µm"), "m/s": (1e3, "mm/s"), "m/s^2": (1.0, "m/s²"), "V": (1.0, "V")}


def display_unit(unit: str) -> tuple[float, str]:
    """(factor, label) turning an SI engineering unit into the one engineers read:
    m → µm, m/s → mm/s; anything else unchanged."""
    return _DISPLAY.get(unit, (1.0, unit))


# ---------------------------------------------------------------- envelope

class Envelope:
    """Min and max of every ``factor`` consecutive samples of a stream, carried across blocks.

    A block that does not follow the previous one (a lost block) starts a new bucket, so
    a bucket never spans a gap.
    """

    def __init__(self, factor: int):
        if factor < 1:
            raise ValueError(f"factor: must be >= 1 sample, got {factor}")
        self.factor = int(factor)
        self._carry = np.zeros(0)
        self._t_next: float | None = None     # time of the sample after the last one pushed (s)
        self._t_carry = 0.0                    # time of the first carried sample

    def push(self, x: np.ndarray, t0_s: float, fs_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Feed samples x[k] at t0_s + k/fs_hz; return (t_s, lo, hi) of the buckets completed,
        t_s the time of each bucket's first sample."""
        x = np.asarray(x, float)
        if self._t_next is None or abs(t0_s - self._t_next) > 0.5 / fs_hz:
            self._carry, self._t_carry = np.zeros(0), t0_s
        if len(self._carry) == 0:
            self._t_carry = t0_s
        self._t_next = t0_s + len(x) / fs_hz
        buf = np.concatenate([self._carry, x]) if len(self._carry) else x
        n = len(buf) // self.factor
        full = buf[:n * self.factor].reshape(n, self.factor)
        t = self._t_carry + np.arange(n) * (self.factor / fs_hz)
        self._carry = buf[n * self.factor:].copy()
        self._t_carry += n * self.factor / fs_hz
        return t, full.min(axis=1), full.max(axis=1)


# ---------------------------------------------------------------- spectra

def spectral_peaks(f_hz: np.ndarray, amp: np.ndarray, *, n: int = 8, floor_db: float = -40.0,
                   f_min_hz: float = 2.0, min_spacing_hz: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """The ``n`` most prominent peaks of a spectrum above ``floor_db`` re its largest value,
    above ``f_min_hz`` and at least ``min_spacing_hz`` apart: (f_hz, amplitude), by frequency.
    Prominence ranks a narrow line above the shoulders of a broad hump."""
    f_hz, amp = np.asarray(f_hz, float), np.asarray(amp, float)
    if len(amp) < 3 or not amp.max() > 0:
        return np.zeros(0), np.zeros(0)
    df = f_hz[1] - f_hz[0]
    idx, props = find_peaks(amp, height=amp.max() * 10 ** (floor_db / 20),
                            distance=max(1, int(round(min_spacing_hz / df))), prominence=0.0)
    keep = f_hz[idx] >= f_min_hz
    idx, prom = idx[keep], props["prominences"][keep]
    idx = np.sort(idx[np.argsort(prom)[::-1][:n]])
    return f_hz[idx], amp[idx]


def order_markers(f_r_hz: float, fmax_hz: float, *, max_order: int = 10) -> tuple[list[str], np.ndarray]:
    """Labels ("1X", "2X", ...) and frequencies (Hz) of the running-speed orders below fmax."""
    if not (f_r_hz > 0):
        return [], np.zeros(0)
    k = np.arange(1, max_order + 1)
    k = k[k * f_r_hz <= fmax_hz]
    return [f"{i}X" for i in k], k * f_r_hz


def sideband_markers(f_m_hz: float, f_r_hz: float, fmax_hz: float, *, k_max: int = 3) -> tuple[list[str], np.ndarray]:
    """Labels and frequencies of f_M and its combinations f_M ± k·f_r, k = 1..k_max, in (0, fmax]."""
    if not (f_m_hz > 0):
        return [], np.zeros(0)
    labels, freqs = ["f_M"], [f_m_hz]
    for k in range(1, k_max + 1):
        if f_r_hz > 0:
            for sign, s in ((-1, "−"), (1, "+")):
                labels.append(f"f_M{s}{k}f_r")
                freqs.append(f_m_hz + sign * k * f_r_hz)
    keep = [(lab, f) for lab, f in zip(labels, freqs) if 0 < f <= fmax_hz]
    return [lab for lab, _ in keep], np.array([f for _, f in keep])


# ---------------------------------------------------------------- keyphasor, 1X vector

def speed_from_pulses(pulses_s: np.ndarray) -> float:
    """Mean shaft speed (Hz) over the pulses, NaN with fewer than two."""
    p = np.asarray(pulses_s, float)
    return (len(p) - 1) / (p[-1] - p[0]) if len(p) >= 2 and p[-1] > p[0] else float("nan")


def order_vector(x: np.ndarray, fs_hz: float, t0_s: float, pulses_s: np.ndarray, *,
                 order: int = 1) -> complex:
    """The complex amplitude X of the ``order``-th shaft order, x ≈ Re(X e^{i·order·θ}),
    over the whole revolutions between the first and last keyphasor pulse inside the
    record (x[k] at t0_s + k/fs_hz): ``rig.diagnostics.dsp``'s shaft angle and order
    vector, unwindowed over whole revolutions. NaN when the record holds less than one
    revolution. Follows the speed as it changes: the angle, not time, is the reference."""
    x = np.asarray(x, float)
    t = t0_s + np.arange(len(x)) / fs_hz
    p = np.unique(np.asarray(pulses_s, float))         # sorted, once each (a log played in a loop)
    p = p[(p >= t[0]) & (p <= t[-1])] if len(x) else p[:0]
    if len(p) < 2:
        return complex(np.nan, np.nan)
    sel = (t >= p[0]) & (t < p[-1])
    return dsp.order_vector(x[sel], dsp.shaft_angle(p, t[sel]), order, window="boxcar")


def amplitude_phase(X: complex) -> tuple[float, float]:
    """(peak amplitude, phase lag in degrees in [0, 360)) of a vector X."""
    return abs(X), float(np.degrees(-np.angle(X)) % 360.0)


def order_waveform(X: complex, theta: np.ndarray, *, order: int = 1) -> np.ndarray:
    """The order-filtered signal Re(X e^{i·order·θ})."""
    return np.real(X * np.exp(1j * order * np.asarray(theta)))


# ---------------------------------------------------------------- orbits

def integrate(x: np.ndarray, fs_hz: float) -> np.ndarray:
    """Velocity → displacement over a short record (best over whole revolutions): the
    record's mean removed first (an offset would integrate to a drift), then the trapezoidal
    integral, then its mean (the unknown constant)."""
    x = np.asarray(x, float)
    if len(x) < 2:
        return np.zeros_like(x)
    x = x - x.mean()
    d = np.concatenate([[0.0], np.cumsum(0.5 * (x[1:] + x[:-1]))]) / fs_hz
    return d - d.mean()


def orbit_yz(a: np.ndarray, b: np.ndarray, angle_a_deg: float, angle_b_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Motion (y vertical, z horizontal) from two transducers reading its projections on
    their measuring directions (angles from +y toward +z, as mounted)."""
    ca, sa = math.cos(math.radians(angle_a_deg)), math.sin(math.radians(angle_a_deg))
    cb, sb = math.cos(math.radians(angle_b_deg)), math.sin(math.radians(angle_b_deg))
    det = ca * sb - sa * cb
    if abs(det) < 1e-6:
        raise ValueError(f"angles: {angle_a_deg}° and {angle_b_deg}° are parallel, no orbit")
    a, b = np.asarray(a), np.asarray(b)
    return (sb * a - sa * b) / det, (-cb * a + ca * b) / det


def ellipse(Y: complex, Z: complex, n: int = 73) -> tuple[np.ndarray, np.ndarray]:
    """The 1X orbit y = Re(Y e^{iθ}), z = Re(Z e^{iθ}) over one revolution (closed)."""
    th = np.linspace(0.0, 2 * np.pi, n)
    e = np.exp(1j * th)
    return np.real(Y * e), np.real(Z * e)


# ---------------------------------------------------------------- rpm–frequency map

_VIRIDIS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float)


def colormap(v: np.ndarray) -> np.ndarray:
    """Viridis-like RGB (uint8) of values in [0, 1]; NaN → dark grey."""
    v = np.asarray(v, float)
    out = np.empty(v.shape + (3,), np.uint8)
    nan = ~np.isfinite(v)
    s = np.clip(np.where(nan, 0.0, v), 0, 1) * (len(_VIRIDIS) - 1)
    i = np.minimum(s.astype(int), len(_VIRIDIS) - 2)
    w = (s - i)[..., None]
    out[...] = np.rint(_VIRIDIS[i] * (1 - w) + _VIRIDIS[i + 1] * w)
    out[nan] = (24, 24, 28)
    return out


@dataclass
class RpmMap:
    """rpm–frequency map: one row per rpm bin, holding the latest spectrum seen in that bin
    (so a run-up fills it from the bottom and a coast-down repaints it)."""
    rpm_max: float
    rpm_step: float
    n_freq: int
    amp: np.ndarray = field(init=False)

    max_fill: int = 20                  # rows painted between two spectra at most
    _last_row: int | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        self.amp = np.full((int(math.ceil(self.rpm_max / self.rpm_step)) + 1, self.n_freq), np.nan)

    def add(self, rpm: float, amp: np.ndarray) -> None:
        """Paint the row of ``rpm``, and the rows since the previous spectrum (up to
        ``max_fill``), so a fast ramp leaves no empty stripes."""
        row = int(round(rpm / self.rpm_step))
        if not 0 <= row < self.amp.shape[0]:
            return
        a = np.asarray(amp, float)[:self.n_freq]
        lo = hi = row
        if self._last_row is not None and 0 < abs(row - self._last_row) <= self.max_fill:
            lo, hi = sorted((row, self._last_row + (1 if row > self._last_row else -1)))
        self.amp[lo:hi + 1, :len(a)] = a
        self._last_row = row

    def rgb(self, *, dynamic_range_db: float = 60.0) -> np.ndarray:
        """The map as an image, highest rpm in the top row, dB re the map's largest value."""
        a = self.amp
        top = np.nanmax(a) if np.isfinite(a).any() else 1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            db = 20 * np.log10(np.maximum(a, 1e-30) / top)
        v = np.where(np.isfinite(a), 1.0 + db / dynamic_range_db, np.nan)
        return colormap(v[::-1])


def fit_shape(model_at: np.ndarray, measured: np.ndarray) -> complex:
    """Complex factor α minimising |α·model − measured| over the finite measured values
    (least squares); 1 when nothing is measured."""
    m = np.asarray(model_at, complex)
    y = np.asarray(measured, complex)
    ok = np.isfinite(y) & np.isfinite(m)
    den = np.sum(np.abs(m[ok]) ** 2)
    return complex(np.sum(np.conj(m[ok]) * y[ok]) / den) if ok.any() and den > 0 else 1.0 + 0j


# ---------------------------------------------------------------- diagnostic reports

MAX_ITEMS = 64            # lines or alerts one report may carry into the viewer
MAX_TEXT = 200            # characters of one text field kept
MAX_RPM = 100_000.0       # a speed beyond this is not a rotor's: the plots' rpm axes stop here


def _text(v, limit: int = MAX_TEXT) -> str:
    """A text field, cut at ``limit``; a number as written, anything else by its type."""
    if isinstance(v, str):
        return v[:limit]
    if v is None:
        return ""
    return str(v)[:limit] if isinstance(v, (int, float)) else f"<{type(v).__name__}>"


def _number(v, what: str) -> float:
    """A JSON or protobuf-JSON number (protobuf writes int64 and NaN as strings) as a float;
    ValueError naming ``what`` for anything else (a list, a bool, a word)."""
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ValueError(f"{what} is not a number ({_text(v, 40)})")
    try:
        return float(v)
    except (ValueError, OverflowError):
        raise ValueError(f"{what} is not a number ({_text(v, 40)})") from None


def parse_diag(key: str, schema: str | None, payload: bytes, classes: dict | None = None) -> dict:
    """A diagnostic report (``rig/<id>/diag/<channel>``) as a plain dict with the fields
    the viewer uses; ValueError (one line) when the bytes are not a report it can use.

    Protobuf when ``schema`` names a class in ``classes`` (``wire.BY_SCHEMA``), JSON when
    the sample carries no protobuf schema. Read by field name, all optional:
    ``channel``, ``t_end_ns`` | ``t_ns`` | ``t0_ns``, ``rpm``, ``f_r_hz``, ``f_m_hz``,
    ``lines`` [{``label``, ``freq_hz``, ``amplitude``}], ``alerts`` [{``severity``,
    ``code``, ``message``}]. The bus is untrusted: a field of the wrong type is refused,
    a time must fit int64 ns, a speed or frequency that no rotor has is read as unknown,
    at most ``MAX_ITEMS`` lines and alerts and ``MAX_TEXT`` characters of text are kept.
    """
    from rig.bus.wire import json_value

    where = f"diag report on '{key[:MAX_TEXT]}'"
    if schema is None:
        try:
            d = json_value(payload)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
    else:
        cls = (classes or {}).get(schema)
        if cls is None:
            raise ValueError(f"{where}: unknown schema '{schema[:MAX_TEXT]}'")
        from google.protobuf.json_format import MessageToDict
        from google.protobuf.message import DecodeError

        try:
            d = MessageToDict(cls.FromString(payload), preserving_proto_field_name=True)
        except (DecodeError, RuntimeWarning, ValueError) as e:
            raise ValueError(f"{where}: not a {schema} ({e})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{where}: not an object")

    def num(obj: dict, name: str, default=float("nan")) -> float:
        try:
            return _number(obj.get(name, default), name)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None

    def positive(v: float, top: float) -> float:
        """A speed or frequency: NaN unless finite and in (0, top]."""
        return v if 0 < v <= top else float("nan")

    t_ns = None
    for k in ("t_end_ns", "t_ns", "t0_ns"):
        if k in d:
            t = num(d, k)
            if not abs(t) < 2.0 ** 63:
                raise ValueError(f"{where}: {k} is not a time in ns ({t:g})")
            t_ns = int(t)
            break
    rpm = positive(num(d, "rpm"), MAX_RPM)
    f_r = positive(num(d, "f_r_hz"), MAX_RPM / 60.0)
    if not np.isfinite(f_r) and np.isfinite(rpm):
        f_r = rpm / 60.0
    f_m = num(d, "f_m_hz", 0.0)
    lines = []
    raw_lines = d.get("lines", [])
    for ln in (raw_lines if isinstance(raw_lines, list) else [])[:MAX_ITEMS]:
        if isinstance(ln, dict) and "freq_hz" in ln:
            lines.append({"label": _text(ln.get("label", "")), "freq_hz": num(ln, "freq_hz"),
                          "amplitude": num(ln, "amplitude")})
    alerts = []
    raw_alerts = d.get("alerts", [])
    for a in (raw_alerts if isinstance(raw_alerts, list) else [])[:MAX_ITEMS]:
        if isinstance(a, dict):
            alerts.append({"severity": _text(a.get("severity", a.get("level", "info"))).lower(),
                           "code": _text(a.get("code", "")),
                           "message": _text(a.get("message", a.get("text", "")))})
        elif isinstance(a, str):
            alerts.append({"severity": "info", "code": "", "message": _text(a)})
    return {"channel": _text(d.get("channel")) or key.rsplit("/", 1)[-1][:MAX_TEXT], "t_ns": t_ns, "rpm": rpm,
            "f_r_hz": f_r, "f_m_hz": f_m if 0 < f_m < 1e7 else 0.0, "lines": lines, "alerts": alerts}


def parse_meta(meta) -> dict:
    """What the viewer takes from a rig's ``meta`` (the bus's answer or a log's record), of
    any shape: ``rig_id`` and ``software`` version (text), ``start_ns`` (int64 ns or None),
    ``rpm_top`` (the profile's highest speed when every speed is a number in 0..MAX_RPM,
    else None), ``config`` (a dict or None)."""
    meta = meta if isinstance(meta, dict) else {}
    start = meta.get("start_ns")
    start = int(start) if isinstance(start, (int, float)) and not isinstance(start, bool) \
        and abs(start) < 2.0 ** 63 else None
    prof = meta.get("profile")
    rpm = prof.get("rpm") if isinstance(prof, dict) else None
    ok = isinstance(rpm, list) and rpm and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                               and 0 <= v <= MAX_RPM for v in rpm)
    soft = meta.get("software")
    return {"rig_id": _text(meta.get("rig_id")), "start_ns": start or None,
            "rpm_top": float(max(rpm)) if ok else None,
            "software": _text(soft.get("version", "?")) if isinstance(soft, dict) else "?",
            "config": meta.get("config") if isinstance(meta.get("config"), dict) else None}
