"""Linear analyses of the rotor–stator system (paper §4.1): Campbell diagram, critical
speeds, the stator local mode and the unbalance response. The clearance CRB enters here
linearised (``bearing_stiffness`` of its support), as the paper's "linear model".
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.optimize import brentq

from .model import Model

RPM = 2 * np.pi / 60.0  # rad/s per rpm


@dataclass
class Modes:
    """Modes at one speed: frequencies (Hz), whirl ('F', 'B' or 'S' for stator) and the
    share of kinetic energy in the named stator frame."""
    speed_rpm: float
    frequencies_hz: np.ndarray
    whirl: list[str]
    frame_share: np.ndarray
    shapes: np.ndarray  # complex, ndof × nmodes (displacement part)


def modes(model: Model, speed_rpm: float, *, fmax_hz: float = 1000.0, frame: str = "frame3",
          damped: bool = False) -> Modes:
    """Eigenmodes at spin speed Ω from the first-order form of M q̈ + (C + ΩG) q̇ + K q = 0."""
    M = model.M
    n = model.ndof
    lam, vec = sla.eig(_state_matrix(model, speed_rpm, damped))
    keep = (lam.imag > 1e-6) & (lam.imag / (2 * np.pi) < fmax_hz)
    lam, vec = lam[keep], vec[:n, keep]
    order = np.argsort(lam.imag)
    lam, vec = lam[order], vec[:, order]
    f = lam.imag / (2 * np.pi)
    # kinetic-energy shares: rotor translations, frame DOFs
    rot = np.concatenate([model.dofs[nm] for nm in model.rotor_nodes])
    fr = model.frame_dofs.get(frame, np.array([], int))
    Mv = M @ vec
    e_frame = energy_share(vec, Mv, fr) if len(fr) else np.zeros(len(f))
    e_rot = energy_share(vec, Mv, rot)
    whirl = []
    y = np.array([model.dofs[nm][0] for nm in model.rotor_nodes])
    z = y + 1
    for k in range(len(f)):
        if e_rot[k] < 0.2:
            whirl.append("S")
            continue
        # y = Re(Y e^{iωt}), z = Re(Z e^{iωt}); rotation y→z (the spin sense) ⇔ Im(Ȳ Z) < 0
        s = np.sum(np.imag(np.conj(vec[y, k]) * vec[z, k]))
        whirl.append("F" if s < 0 else "B")
    return Modes(speed_rpm, f, whirl, e_frame, vec)


def _state_matrix(model: Model, speed_rpm: float, damped: bool = False) -> np.ndarray:
    """The standard form A = [[0, I], [−M⁻¹K, −M⁻¹D]] of M q̈ + D q̇ + K q = 0, D = (C) + ΩG
    (M is positive definite): the same eigenvalues as the pencil (A, diag(I, M)), to ~1e-8
    relative, in a fifth of the time."""
    n = model.ndof
    W = speed_rpm * RPM
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -model.K_crb_linear
    A[n:, n:] = -((model.C if damped else 0.0) + W * model.G)
    A[n:] = np.linalg.solve(model.M, A[n:])
    return A


def energy_share(vec: np.ndarray, Mv: np.ndarray, dofs: np.ndarray) -> np.ndarray:
    """Kinetic-energy share of ``dofs`` in each mode (the columns of ``vec``, real or
    complex; ``Mv`` = M vec)."""
    e_tot = np.real(np.sum(np.conj(vec) * Mv, axis=0))
    return np.real(np.sum(np.conj(vec[dofs]) * Mv[dofs], axis=0)) / e_tot


@dataclass
class Campbell:
    speeds_rpm: np.ndarray
    frequencies_hz: list[list[float]]
    whirl: list[list[str]]
    frame_share: list[list[float]]


def campbell(model: Model, speeds_rpm, *, fmax_hz: float = 450.0) -> Campbell:
    fs, ws, sh = [], [], []
    for s in speeds_rpm:
        m = modes(model, float(s), fmax_hz=fmax_hz)
        fs.append(m.frequencies_hz.tolist())
        ws.append(m.whirl)
        sh.append(m.frame_share.tolist())
    return Campbell(np.asarray(speeds_rpm, float), fs, ws, sh)


def _forward_freqs(model: Model, speed_rpm: float, n: int = 6) -> np.ndarray:
    m = modes(model, speed_rpm, fmax_hz=2000.0)
    fwd = [f for f, w in zip(m.frequencies_hz, m.whirl) if w == "F"][:n]
    return np.array(fwd + [np.inf] * (n - len(fwd)))


def critical_speeds(model: Model, max_rpm: float = 7000.0, n_grid: int = 15) -> list[float]:
    """Speeds (rpm) where a forward-whirl rotor mode crosses the 1X line.

    The k-th forward frequency is sampled on a grid, the sign change of f_k(Ω) − Ω/60 is
    bracketed and refined by two secant steps on fresh eigen-solutions.
    """
    grid = np.linspace(max_rpm / n_grid, max_rpm, n_grid)
    F = np.array([_forward_freqs(model, s) for s in grid])
    out = []
    for k in range(F.shape[1]):
        h = F[:, k] - grid / 60.0
        idx = np.nonzero(np.isfinite(h[:-1]) & np.isfinite(h[1:]) & (np.sign(h[:-1]) != np.sign(h[1:])))[0]
        if len(idx) == 0:
            continue
        i = idx[0]
        a, b, ha, hb = grid[i], grid[i + 1], h[i], h[i + 1]
        for _ in range(3):
            c = a - ha * (b - a) / (hb - ha)
            hc = _forward_freqs(model, c)[k] - c / 60.0
            if np.sign(hc) == np.sign(ha):
                a, ha = c, hc
            else:
                b, hb = c, hc
            if abs(hc) < 1e-3:
                break
        out.append(float(c))
    return sorted(out)


def stator_mode(model: Model, speed_rpm: float = 0.0, frame: str = "frame3") -> float:
    """Frequency (Hz) of the mode with the largest kinetic-energy share in ``frame``.

    At standstill the undamped problem is symmetric, K φ = ω² M φ: its real modes are those
    of :func:`modes` (whose displacement parts are complex multiples of them), solved with
    ``eigh`` in a tenth of the time of the first-order ``eig``, and kept by model (every run's
    metadata asks for it, a campaign's runs share a handful of models)."""
    if speed_rpm != 0.0:
        return _stator_mode_near_rest(model, speed_rpm, frame)
    key = (hashlib.sha1(model.K_crb_linear.tobytes() + model.M.tobytes()).hexdigest(), frame)
    if key not in _STANDSTILL:
        if len(_STANDSTILL) > 64:
            _STANDSTILL.clear()
        _STANDSTILL[key] = _stator_mode_at_rest(model, frame)
    return _STANDSTILL[key]


_STANDSTILL: dict = {}        # (hash of K and M, frame) → the frame mode at rest (Hz)


# How many modes nearest the frame mode at rest :func:`stator_mode` looks among at speed: the
# gyroscopic terms move a stator mode little and split a veering pair about it, so the mode
# with the largest frame share is among the nearest few (tests/test_calibration_linear.py
# checks it against every mode of :func:`modes` over 1000–7000 rpm: the default rig, zero
# clearance, a softer and more strongly coupled frame)
NEAR_REST_MODES = 8


def _stator_mode_near_rest(model: Model, speed_rpm: float, frame: str) -> float:
    """The frame mode at speed among the NEAR_REST_MODES modes nearest the one at rest, by
    shift-invert Arnoldi on the undamped standard form (a campaign's every faulty run asks
    for it; the full eigenproblem took a tenth of a run). The start vector is fixed, so the
    answer is the same in every process."""
    from scipy.sparse.linalg import eigs

    n = model.ndof
    f0 = stator_mode(model, 0.0, frame)
    A = _state_matrix(model, speed_rpm)
    lam, vec = eigs(A, k=NEAR_REST_MODES, sigma=2j * np.pi * f0, v0=np.ones(2 * n))
    keep = lam.imag > 1e-6
    lam, vec = lam[keep], vec[:n, keep]
    fr = model.frame_dofs.get(frame, np.array([], int))
    if not len(fr) or not len(lam):
        # no frame to share in, or no mode near the one at rest: every mode of the speed
        m = modes(model, speed_rpm, fmax_hz=2000.0, frame=frame)
        return float(m.frequencies_hz[int(np.argmax(m.frame_share))])
    share = energy_share(vec, model.M @ vec, fr)
    return float(lam[int(np.argmax(share))].imag / (2 * np.pi))


def _stator_mode_at_rest(model: Model, frame: str) -> float:
    lam, vec = sla.eigh(model.K_crb_linear, model.M)
    f = np.sqrt(np.maximum(lam, 0.0)) / (2 * np.pi)
    keep = (f > 1e-6 / (2 * np.pi)) & (f < 2000.0)
    f, vec = f[keep], vec[:, keep]
    fr = model.frame_dofs.get(frame, np.array([], int))
    if not len(fr):
        return float(f[0])
    return float(f[int(np.argmax(energy_share(vec, model.M @ vec, fr)))])


def unbalance_shape(model: Model, speed_rpm: float) -> np.ndarray:
    """Complex 1X response (m) of every DOF of the linear model (CRB linearised) to the
    configured unbalance at speed Ω: [K − Ω²M + iΩ(C + ΩG)] Q = U Ω² e^{iφ} (1, −i)."""
    W = speed_rpm * RPM
    F = np.zeros(model.ndof, complex)
    for iy, iz, U, ph in model.unbalance:
        F[iy] += U * W**2 * np.exp(1j * ph)
        F[iz] += -1j * U * W**2 * np.exp(1j * ph)
    Z = model.K_crb_linear - W**2 * model.M + 1j * W * (model.C + W * model.G)
    return np.linalg.solve(Z, F)


def unbalance_response(model: Model, speeds_rpm, stations=("disk1", "disk2", "support3", "frame3")):
    """Steady 1X response to the configured unbalance: semi-major axis (m) per station.

    Solves [K − Ω²M + iΩ(C + ΩG)] Q = U Ω² e^{iφ} (1, −i) at each unbalanced node.
    """
    speeds = np.asarray(speeds_rpm, float)
    out = {s: np.zeros(len(speeds)) for s in stations if s in model.stations}
    for i, s_rpm in enumerate(speeds):
        Q = unbalance_shape(model, s_rpm)
        for s in out:
            Y, Zc = model.station_rows(s) @ Q
            # semi-major axis of the ellipse (Re(Y e^{iωt}), Re(Z e^{iωt}))
            a = 0.5 * (abs(Y + 1j * Zc) + abs(Y - 1j * Zc))
            out[s][i] = a
    return speeds, out
