"""Time simulation of the rig: a speed profile in, physical station responses out.

``Simulator`` holds the reduced model and the precomputed maps; ``run`` integrates a
profile (piecewise-linear rpm in time) and returns a ``Result``. Pure numerics: no I/O.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from . import integrate
from .bearing import NO_DEFECT, bearing_force, slice_table
from .errors import ModelInputError
from .model import STATIONS, Model, build_model, station_matrix
from .reduction import Reduced, craig_bampton, identity

RPM = 2 * np.pi / 60.0
# A station this far from its rest position has left the physics: our clearances are tens
# of µm to 0.2 mm and the orbits they allow are well under 1 mm. A model that gets there is
# unstable (a rub's friction feeding backward whirl, which a penalty contact does not bound)
DIVERGED_M = 0.01


class Diverged(ModelInputError):
    """The integration left any physical bound (``DIVERGED_M``); the message says where and
    when: it is the configuration and its faults that did it."""


@dataclass
class Profile:
    """Piecewise-linear speed profile: knots t (s) and rpm."""
    t: np.ndarray
    rpm: np.ndarray

    @classmethod
    def constant(cls, rpm: float, duration: float) -> "Profile":
        return cls(np.array([0.0, duration]), np.array([rpm, rpm], float))

    @classmethod
    def ramp(cls, rpm_a: float, rpm_b: float, duration: float) -> "Profile":
        return cls(np.array([0.0, duration]), np.array([rpm_a, rpm_b], float))

    @classmethod
    def up_down(cls, rpm_lo: float, rpm_hi: float, duration: float) -> "Profile":
        """The paper's run (Fig. 22): lo → hi → lo, equal halves."""
        return cls(np.array([0.0, duration / 2, duration]), np.array([rpm_lo, rpm_hi, rpm_lo], float))


@dataclass
class Result:
    """Station responses at the output rate. ``y[label]`` displacement (m), ``v`` velocity."""
    t: np.ndarray
    rpm: np.ndarray
    y: dict[str, np.ndarray]
    v: dict[str, np.ndarray]
    contact: np.ndarray           # 1 while any roller of the clearance CRB is loaded
    bearing_force: np.ndarray     # (n, 2) force of the CRB on the journal (N), y and z
    event_times: np.ndarray = field(default_factory=lambda: np.zeros(0))  # contact begins/ends (s)
    q_end: np.ndarray | None = None   # reduced state at the end (to continue a run)
    v_end: np.ndarray | None = None
    stats: dict[str, float] = field(default_factory=dict)
    shaft_angle: np.ndarray | None = None   # rad, integrated from speed (keyphasor, runout)

    @classmethod
    def joined(cls, parts: list["Result"]) -> "Result":
        """The blocks of ``Simulator.stream``, in order, as one run: the arrays end to end,
        the end state of the last block, the counts in ``stats`` summed."""
        def cat(get):
            return np.concatenate([get(p) for p in parts])

        last = parts[-1]
        return cls(t=cat(lambda p: p.t), rpm=cat(lambda p: p.rpm),
                   y={k: cat(lambda p: p.y[k]) for k in parts[0].y},
                   v={k: cat(lambda p: p.v[k]) for k in parts[0].v},
                   contact=cat(lambda p: p.contact), bearing_force=cat(lambda p: p.bearing_force),
                   event_times=cat(lambda p: p.event_times), q_end=last.q_end, v_end=last.v_end,
                   stats={k: sum(p.stats.get(k, 0) for p in parts) for k in {k for p in parts for k in p.stats}},
                   shaft_angle=None if last.shaft_angle is None else cat(lambda p: p.shaft_angle))

    def to_npz_dict(self, fs: float | None = None) -> dict[str, np.ndarray]:
        """The NPZ layout of docs/design.md: t, rpm, <station>_<y|z>, <station>_<y|z>_vel, ...;
        ``fs`` the step rate of the run (default: from the first two times)."""
        out = {"t": self.t, "rpm": self.rpm}
        for k, a in self.y.items():
            out[k] = a
        for k, a in self.v.items():
            out[k + "_vel"] = a
        out["bearing3_contact"] = self.contact
        out["bearing3_force_y"] = self.bearing_force[:, 0]
        out["bearing3_force_z"] = self.bearing_force[:, 1]
        if fs is None:
            fs = 1.0 / (self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0
        out["fs"] = np.array(float(fs))
        return out


@dataclass
class KernelParams:
    """The arguments of the kernel (sim.integrate.run) that a fault may change between
    blocks, in reduced coordinates: stiffness and damping K, C; the load entries (rows
    By, Bz; unbalance U (kg·m), phase ph (rad), LD = [order, F_y, F_z] per entry); the 3#
    CRB's clearance (m), housing offset xoff and outer-race defect; the rub contact Br, rub.
    ``Simulator.params`` holds those of the healthy rig (sim.faults changes copies)."""
    K: np.ndarray
    C: np.ndarray
    By: np.ndarray
    Bz: np.ndarray
    U: np.ndarray
    ph: np.ndarray
    LD: np.ndarray
    clearance: float
    xoff: np.ndarray
    defect: np.ndarray
    Br: np.ndarray
    rub: np.ndarray

    def copy(self) -> "KernelParams":
        return KernelParams(**{k: (v.copy() if isinstance(v, np.ndarray) else v)
                               for k, v in self.__dict__.items()})


# How the kernel steps (sim.integrate.run): "fast", the production path, or "reference",
# the scheme as written step by step in _step, kept to check the fast path against
SCHEMES = ("fast", "reference")


class Simulator:
    """The reduced rig model ready to integrate. ``reduced``: a Craig–Bampton reduction of
    the same linear model to reuse (it depends on M, K and the CRB's DOFs only, not on the
    bearing's clearance or load, the unbalance or the sensors). ``scheme``: one of
    ``SCHEMES``."""

    def __init__(self, cfg: dict, *, model: Model | None = None, reduction: str | None = None,
                 n_modes: int | None = None, reduced: Reduced | None = None, scheme: str = "fast"):
        if scheme not in SCHEMES:
            raise ValueError(f"scheme: expected one of {', '.join(SCHEMES)} (got {scheme!r})")
        self.scheme = scheme
        self.cfg = cfg
        self.model = model or build_model(cfg)
        m = self.model
        reduction = reduction or cfg["sim"]["reduction"]
        n_modes = n_modes if n_modes is not None else int(cfg["sim"]["modes"])
        if m.crb is not None:
            boundary = np.concatenate([m.crb_journal, m.crb_housing])
        else:
            boundary = np.arange(0)
        if reduced is not None:
            self.red = reduced
        else:
            self.red = craig_bampton(m, boundary, n_modes) if reduction == "craig-bampton" else identity(m)
        T = self.red.T
        # the stiffest mode of the linear part (bearing open): decides how a step is split
        self.omega_max = float(np.sqrt(max(sla.eigh(self.red.K, self.red.M, eigvals_only=True)[-1], 0.0)))
        self.labels, Ofull = station_matrix(m, STATIONS)
        self.O = Ofull @ T
        self.By = np.array([T[iy] for iy, _, _, _ in m.unbalance]).reshape(-1, self.red.n)
        self.Bz = np.array([T[iz] for _, iz, _, _ in m.unbalance]).reshape(-1, self.red.n)
        self.U = np.array([u for _, _, u, _ in m.unbalance], float)
        self.ph = np.array([p for _, _, _, p in m.unbalance], float)
        self.Fg = T.T @ m.gravity
        self.P = np.zeros((4, self.red.n))
        if m.crb is not None:
            jy, jz, jby, jbz = m.crb_journal
            hy, hz = m.crb_housing
            self.P[0] = T[jy] - T[hy]
            self.P[1] = T[jz] - T[hz]
            self.P[2] = T[jby]
            self.P[3] = T[jbz]
            self.xk, self.h2, self.kslice = slice_table(m.crb)
        else:
            self.xk, self.h2, self.kslice = np.zeros(1), np.zeros(1), 0.0
        # Rayleigh β of eq. 30 on the bearing's tangent stiffness too (K of eq. 29 holds K_b)
        self.contact_damping = m.rayleigh[1] if cfg["damping"].get("bearing", True) else 0.0
        self.xoff = np.zeros(4)
        self.q_static = np.zeros(self.red.n)
        self._align_and_static()
        red = self.red
        # check_bounded's rows: every station's (y, z) from the reduced state, and the rest
        # position of the outputs (every block of a stream is checked)
        names = list(m.stations)
        self._bound_rows = (names, station_matrix(m, names)[1] @ red.T, self.O @ self.q_static)
        self.params = KernelParams(
            K=red.K, C=red.C, By=self.By, Bz=self.Bz, U=self.U, ph=self.ph,
            LD=np.column_stack([np.ones(len(self.U)), np.zeros((len(self.U), 2))]),
            clearance=m.crb.clearance if m.crb is not None else 0.0, xoff=self.xoff,
            defect=NO_DEFECT.copy(), Br=np.zeros((2, red.n)), rub=np.zeros(6))

    # ------------------------------------------------------------------ statics
    def _align_and_static(self) -> None:
        """Place the 3# housing so that the CRB carries ``static_load`` under gravity, then
        solve the nonlinear static equilibrium (the initial state of every run)."""
        red, c = self.red, self.model.crb
        if c is None:
            self.q_static = np.linalg.solve(red.K, self.Fg)
            return
        load = c.static_load
        # linear statics with the CRB replaced by the target force on the journal (+y)
        fb = np.array([load, 0.0, 0.0, 0.0])
        q_lin = np.linalg.solve(red.K, self.Fg + self.P.T @ fb)
        x_geo = self.P @ q_lin
        # housing bore square to the journal's static slope (bearing3.align_tilt): a CRB
        # tolerates only minutes of arc; left out, the sagging rotor meets the rollers at
        # one edge (1–2° of tilt at a few newtons of load)
        tilt = x_geo[2:4] if c.align_tilt else np.zeros(2)
        if load > 0:
            # relative approach dy (< 0, journal below the ring centre) that carries `load`
            lo, hi = -(c.clearance + 1e-4), -c.clearance + 1e-4
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                f, _, _ = bearing_force(c, [mid, 0.0, x_geo[2] - tilt[0], x_geo[3] - tilt[1]], 0.0)
                if f[0] > load:
                    lo = mid
                else:
                    hi = mid
            self.xoff = np.array([x_geo[0] - 0.5 * (lo + hi), 0.0, tilt[0], tilt[1]])
        else:
            self.xoff = np.array([x_geo[0], x_geo[1], tilt[0], tilt[1]])
        # nonlinear static Newton: K q = Fg + Pᵀ f(P q − x_off)
        q = q_lin.copy()
        for _ in range(50):
            f, Kb, _ = bearing_force(c, self.P @ q - self.xoff, 0.0)
            r = red.K @ q - self.Fg - self.P.T @ f
            A = red.K + self.P.T @ Kb @ self.P
            dq = np.linalg.solve(A, r)
            q -= dq
            if np.max(np.abs(self.P @ dq)) < 1e-14:
                break
        self.q_static = q

    def static_bearing_load(self) -> np.ndarray:
        c = self.model.crb
        f, _, _ = bearing_force(c, self.P @ self.q_static - self.xoff, 0.0)
        return f

    # ------------------------------------------------------------------ dynamics
    def _setup(self, profile: Profile, fs: float | None, method: str | None, settle: float):
        """Step, profile knots (settle prepended), shaft-angle knots and the kernel's arguments."""
        fs = float(fs or self.cfg["sim"]["fs"])
        if method is None:
            method = "event" if self.cfg["sim"]["event_function"] else "frozen"
        code = {"frozen": integrate.FROZEN, "event": integrate.EVENT, "implicit": integrate.IMPLICIT,
                "event-exact": integrate.EVENT_EXACT}[method]
        if code == integrate.EVENT and self.omega_max / fs > integrate.EXACT_SPLIT_OMEGA_H:
            code = integrate.EVENT_EXACT     # modes the step does not resolve (the unreduced model)
        tk = np.asarray(profile.t, float) + settle
        wk = np.asarray(profile.rpm, float) * RPM
        if settle > 0:
            tk = np.concatenate([[0.0], tk])
            wk = np.concatenate([[wk[0]], wk])
        thk = np.concatenate([[0.0], np.cumsum(0.5 * (wk[1:] + wk[:-1]) * np.diff(tk))])
        c = self.model.crb
        if c is not None:
            # centrifugal-gap inputs of sim.bearing._centrifugal_gap after ω and the cage ratio
            centr = np.array([c.roller_mass, c.pitch_diameter, self.kslice, float(c.slices)])
            crb = (c.rollers, self.xk, self.h2, self.kslice)
            crb2 = (c.cage_ratio, c.initial_cage_angle, centr, self.contact_damping, True)
        else:
            crb = (0, self.xk, self.h2, 0.0)
            crb2 = (0.0, 0.0, np.zeros(4), 0.0, False)
        red = self.red
        fast = self.scheme == "fast"
        # a speed that changes refactorises every omega_tol: the fast scheme interpolates
        fact_dw = integrate.FACTOR_NODE_RAD_S if fast and np.ptp(wk) > 0 else 0.0

        def call(nsteps, t0, q, v, dec, prog, evt, omega_tol, resume=np.zeros(0),
                 kp: KernelParams | None = None):
            p = self.params if kp is None else kp
            return integrate.run(1.0 / fs, nsteps, dec, q, v, red.M, p.K, p.C, red.G, self.P,
                                 p.xoff, self.O, tk, wk, thk, self.Fg, p.By, p.Bz, p.U, p.ph, p.LD,
                                 *crb, p.clearance, *crb2, code, omega_tol, t0, prog, evt, resume,
                                 p.Br, p.rub, p.defect, fast, fact_dw)

        return fs, tk, wk, thk, call

    def _result(self, t, tk, wk, thk, settle, r, ev_t, stats) -> Result:
        Y, V, contact, FB, _, q_end, v_end = r
        return Result(
            t=t, rpm=np.interp(t + settle, tk, wk) / RPM,
            y={lab: Y[:, i].copy() for i, lab in enumerate(self.labels)},
            v={lab: V[:, i].copy() for i, lab in enumerate(self.labels)},
            contact=contact, bearing_force=FB, event_times=ev_t, q_end=q_end, v_end=v_end,
            stats=stats, shaft_angle=shaft_angle(t + settle, tk, wk, thk))

    def run(self, profile: Profile, *, fs: float | None = None, method: str | None = None,
            settle: float = 0.0, decim: int = 1, omega_tol: float = 0.05,
            q0: np.ndarray | None = None, v0: np.ndarray | None = None,
            max_events: int = 100_000, progress=None) -> Result:
        """Integrate the profile with step 1/fs; ``settle`` s at the first speed run first
        (not returned) so the start-up transient has died away. ``method``: "event" (paper
        §3; split by interpolation, or refactorised as "event-exact" when the model holds modes
        the step does not resolve: ``integrate.EXACT_SPLIT_OMEGA_H``), "frozen" (classical:
        contact state of the step start) or "implicit" (contact law in the Newton loop, no
        split); default from ``sim.event_function``. ``q0``/``v0``:
        reduced initial state (default: static equilibrium at rest). ``progress(frac)`` is
        called from the caller's thread while the integration runs."""
        if int(decim) != decim or decim < 1:
            # the kernel runs under numpy's error model: a zero would not raise there
            raise ValueError(f"decim must be an integer >= 1 (got {decim!r})")
        fs, tk, wk, thk, call = self._setup(profile, fs, method, settle)
        h = 1.0 / fs
        duration = float(profile.t[-1] - profile.t[0])
        n_settle = int(round(settle * fs))
        n_run = int(round(duration * fs))
        q0 = self.q_static.copy() if q0 is None else np.asarray(q0, float).copy()
        v0 = np.zeros(self.red.n) if v0 is None else np.asarray(v0, float).copy()
        ev_t = np.zeros(max_events)
        stats = np.zeros(5, np.int64)
        t_wall = time.perf_counter()
        if n_settle:
            _, _, _, _, st, q0, v0 = call(n_settle, 0.0, q0, v0, max(n_settle, 1), np.zeros(0, np.int64),
                                          np.zeros(0), omega_tol)
            stats += st
        prog = np.zeros(1, np.int64)
        out: dict = {}

        def work():
            out["r"] = call(n_run, settle, q0, v0, decim, prog, ev_t, omega_tol)

        th = threading.Thread(target=work)
        th.start()
        while th.is_alive():
            th.join(0.25)
            if progress is not None:
                progress(prog[0] / max(n_run, 1))
        if progress is not None:
            progress(1.0)
        stats += out["r"][4]
        wall = time.perf_counter() - t_wall
        t = profile.t[0] + (np.arange(out["r"][0].shape[0]) + 1) * h * decim
        self.check_bounded(out["r"][5], float(profile.t[-1]), out["r"][0], t)
        events = ev_t[:min(int(out["r"][4][0]), max_events)] - settle + profile.t[0]
        return self._result(t, tk, wk, thk, settle, out["r"], events, {
            "events": int(stats[0]), "newton_iterations": int(stats[1]),
            "factorisations": int(stats[2]), "split_steps": int(stats[3]), "rub_steps": int(stats[4]),
            "steps": n_run + n_settle, "wall_s": wall, "reduced_dofs": self.red.n,
            "cutoff_hz": self.red.cutoff_hz})

    def check_bounded(self, q: np.ndarray, t_s: float, y: np.ndarray | None = None,
                      t_y: np.ndarray | None = None) -> None:
        """Raise ``Diverged`` if a station is more than ``DIVERGED_M`` from its static
        position (or not finite): in the outputs ``y`` (rows at times ``t_y``, columns
        ``self.labels``), the first such sample, so an orbit that only passes through the
        bound between block ends is caught; then in the reduced end state ``q`` at ``t_s``
        (every station, not only the sensed ones)."""
        names, rows, rest = self._bound_rows
        if y is not None and len(y):
            first = None                                    # (sample, station column pair, r)
            for k in range(0, len(self.labels), 2):         # a pair at a time: no copy of y
                r_m = np.hypot(y[:, k] - rest[k], y[:, k + 1] - rest[k + 1])
                out = np.flatnonzero(~(r_m <= DIVERGED_M))  # NaN too
                if out.size and (first is None or out[0] < first[0]):
                    first = (out[0], k, r_m[out[0]])
            if first is not None:
                i, k, r = first
                self._diverged(self.labels[k].rsplit("_", 1)[0], float(r), float(t_y[i]))
        d = rows @ (np.asarray(q, float) - self.q_static)
        r_m = np.hypot(d[0::2], d[1::2])
        k = int(np.argmax(np.nan_to_num(r_m, nan=np.inf)))
        if not r_m[k] <= DIVERGED_M:                 # NaN too
            self._diverged(names[k], float(r_m[k]), t_s)

    @staticmethod
    def _diverged(station: str, r_m: float, t_s: float) -> None:
        raise Diverged(f"the simulation diverged at t = {t_s:.3f} s: {station} is {r_m * 1e3:.3g} mm from "
                       f"its rest position (limit {DIVERGED_M * 1e3:g} mm); the model is unstable with this "
                       f"configuration and faults (a rub's friction, say: lower it or raise its damping)")

    def stream(self, profile: Profile, *, block: int, fs: float | None = None,
               method: str | None = None, settle: float = 0.0, omega_tol: float = 0.05,
               max_events: int = 10_000, faults=None):
        """The run of ``run`` in blocks of ``block`` steps: yields one ``Result`` per block
        (the last may be shorter), the state carried from block to block, so a live rig can
        pace and publish each block as it comes. Times are those of the profile.

        ``faults``: a callable t_s → KernelParams (sim.faults.FaultSchedule) giving the
        parameters of each block from its start time t_s (profile time), and of the settle
        from the profile's start: a fault acts from the first block that starts at or after
        its onset (onsets are quantized to the block). None: the healthy rig, bit for bit
        the run of ``run``. The first block's ``stats`` hold the settle's contact events
        (``settle_events``), which ``run`` counts in its ``events``."""
        if block < 1:
            raise ValueError(f"block: must be ≥ 1 step, got {block}")
        fs, tk, wk, thk, call = self._setup(profile, fs, method, settle)
        h = 1.0 / fs
        n_run = int(round(float(profile.t[-1] - profile.t[0]) * fs))
        q, v = self.q_static.copy(), np.zeros(self.red.n)
        n_settle = int(round(settle * fs))
        # the kernel's carried state: run() = settle call + one call, so stream the same way
        resume = np.full(self.red.n + 7, -1.0)
        t_start = float(profile.t[0])
        settle_events = 0
        if n_settle:
            kp = None if faults is None else faults(t_start)
            r = call(n_settle, 0.0, q, v, n_settle, np.zeros(0, np.int64), np.zeros(0), omega_tol,
                     kp=kp)
            q, v = r[5], r[6]
            settle_events = int(r[4][0])
        ev_t = np.zeros(max_events)
        for k0 in range(0, n_run, block):
            n = min(block, n_run - k0)
            kp = None if faults is None else faults(t_start + k0 * h)
            r = call(n, settle, q, v, 1, np.zeros(0, np.int64), ev_t, omega_tol, resume, kp=kp)
            q, v = r[5], r[6]
            st = r[4]
            t = profile.t[0] + (k0 + np.arange(n) + 1) * h
            self.check_bounded(q, t_start + (k0 + n) * h, r[0], t)
            events = ev_t[:min(int(st[0]), max_events)] - settle + profile.t[0]
            yield self._result(t, tk, wk, thk, settle, r, events.copy(), {
                "events": int(st[0]), "newton_iterations": int(st[1]), "steps": n,
                "rub_steps": int(st[4]), **({"settle_events": settle_events} if k0 == 0 else {})})


def shaft_angle(t: np.ndarray, tk: np.ndarray, wk: np.ndarray, thk: np.ndarray) -> np.ndarray:
    """Shaft angle (rad) at times t for the piecewise-linear speed wk (rad/s) at knots tk,
    with the angle thk at the knots: the exact integral, as the integrator uses it."""
    t = np.asarray(t, float)
    i = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(tk) - 1)
    dt = t - tk[i]
    nxt = np.minimum(i + 1, len(tk) - 1)
    span = tk[nxt] - tk[i]
    al = np.where(span > 0, (wk[nxt] - wk[i]) / np.where(span > 0, span, 1.0), 0.0)
    al = np.where(t < tk[-1], al, 0.0)
    al = np.where(t < tk[0], 0.0, al)
    return thk[i] + wk[i] * dt + 0.5 * al * dt * dt
