"""Quasi-static cylindrical roller bearing with radial clearance (paper §2.3, eq. 16–25).

Relative motion of the inner ring with respect to the outer ring, x = (δy, δz, γy, γz)
(m, m, rad, rad) in the rotor DOF convention (γz = slope of y, γy = −slope of z). Roller j
sits at azimuth φ_j = ω_c t + 2π (j−1)/Z + θ0 (eq. 16). Each roller is cut into n_s slices
at axial positions x_k with the logarithmic crown h(x_k) = K_x d_b ln(1 / (1 − (2x_k/L_w)²))
(eq. 20). The interference of slice k of roller j is

    s_jk = δy cos φ_j + δz sin φ_j + x_k (γz cos φ_j − γy sin φ_j) − 2 h(x_k) − c_eff

with c_eff the radial clearance plus the outer-race approach that the roller's centrifugal
load Q_c = ½ m_b d_m ω_c² (eq. 23) already takes up. Inner and outer line contacts of a
roller are equal Hertz springs in series, so each takes s/2 and the roller's force and
moment balance (eq. 23) hold slice by slice:

    q_jk = K H(s_jk) (s_jk / 2)^(10/9) Δl^(8/9)                 (eq. 22)

The bearing returns the generalised force on the inner ring (eq. 24, restoring) and its
Jacobian, the 4×4 bearing stiffness matrix of eq. 25 with the sign of a force.

Outer-race defect (a spall, fault ``outer_race`` of sim.faults): a dip of circumferential
width w and depth h_d in the outer raceway at the fixed azimuth φ_d. A roller whose centre
is at arc length u = R_o·(φ_j − φ_d) from the defect's centre (|u| < w/2, R_o the outer
raceway radius) rests on the nearer edge, so its centre sinks by

    e(u) = min(h_d, r_b − √(r_b² − (w/2 − |u|)²))          (r_b = d_b / 2)

and its interference drops by e(u): the roller loses load on entry and picks it up again
at the exit edge, once per roller pass, i.e. at the outer-race pass frequency
BPFO = Z f_c = (Z/2)(1 − d_b/d_m) f_r (the kinematic path of a roller over a spall, as in
Sawalhi & Randall, MSSP 22 (2008) 1924–1951, with a flat-floored spall of finite depth).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .model import CRBParams


def defect_orders(rollers: int, roller_diameter: float, pitch_diameter: float) -> dict[str, float]:
    """The rolling bearing's kinematic frequencies as orders of the shaft speed (inner race
    turning, outer race fixed, contact angle 0, no slip): the cage FTF = ½(1 − d_b/d_m)
    (eq. 16's ω_c/ω), the outer-race pass BPFO = Z·FTF, the inner-race pass
    BPFI = Z (1 − FTF) and the roller spin BSF = (d_m / 2d_b)(1 − (d_b/d_m)²)."""
    ratio = roller_diameter / pitch_diameter
    ftf = 0.5 * (1.0 - ratio)
    return {"FTF": ftf, "BPFO": rollers * ftf, "BPFI": rollers * (1.0 - ftf),
            "BSF": 0.5 / ratio * (1.0 - ratio * ratio)}


def slice_table(p: CRBParams) -> tuple[np.ndarray, np.ndarray, float]:
    """Slice centres x_k (m), crown drops 2 h(x_k) (m) and the slice factor K Δl^(8/9)."""
    dl = p.roller_length / p.slices
    xk = -0.5 * p.roller_length + (np.arange(p.slices) + 0.5) * dl
    h = p.profile_coefficient * p.roller_diameter * np.log(1.0 / (1.0 - (2.0 * xk / p.roller_length) ** 2))
    return xk, 2.0 * h, p.contact_stiffness * dl ** (8.0 / 9.0)


def centrifugal_gap(p: CRBParams, omega: float) -> float:
    """Outer-race approach (m) under the roller centrifugal load at shaft speed ω (rad/s)."""
    return _centrifugal_gap(omega, p.cage_ratio, p.roller_mass, p.pitch_diameter,
                            p.contact_stiffness * (p.roller_length / p.slices) ** (8.0 / 9.0), p.slices)


@njit(cache=True, error_model="numpy")
def _centrifugal_gap(omega, cage_ratio, roller_mass, pitch_diameter, kslice, nslice):
    wc = cage_ratio * omega
    qc = 0.5 * roller_mass * pitch_diameter * wc * wc
    if qc <= 0.0:
        return 0.0
    # uncrowned estimate: n_s K Δl^(8/9) δ^(10/9) = Q_c
    return (qc / (nslice * kslice)) ** 0.9


@njit(cache=True, error_model="numpy")
def crb_force_at(x, xdot, damp, dxdot_dx, cage_angle, c_eff, nroll, xk, h2, kslice, defect, out_f, out_J):
    """Restoring force/moment on the inner ring (out_f, 4) and ∂f/∂x (out_J, 4×4).

    ``damp`` (s) gives each loaded slice the viscous force damp·(∂q/∂s)·ṡ, the stiffness-
    proportional (Rayleigh β) part of eq. 30 applied to the bearing's own tangent stiffness;
    a slice never pulls (q ≥ 0). ``dxdot_dx`` is ∂ẋ/∂x of the integrator (Newmark a₁).
    ``defect`` = [φ_d (rad), half width w/(2R_o) (rad), depth h_d (m), r_b (m), R_o (m)]:
    the outer-race dip of the module docstring (depth 0: none; see :func:`defect_array`).
    Returns the event function g = max_jk s_jk (m): > 0 in contact, < 0 in the clearance.
    """
    # the force and the Jacobian are summed in registers, each entry in slice order (summing
    # into out_f / out_J in memory waited on a store and a load per term)
    f0 = f1 = f2 = f3 = 0.0
    j00 = j01 = j02 = j03 = 0.0
    j10 = j11 = j12 = j13 = 0.0
    j20 = j21 = j22 = j23 = 0.0
    j30 = j31 = j32 = j33 = 0.0
    half_len = 0.0
    for k in range(xk.shape[0]):
        if abs(xk[k]) > half_len:
            half_len = abs(xk[k])
    g = -1.0e9
    two_pi = 2.0 * np.pi
    # roller azimuths φ_j = cage + 2πj/Z by the angle-addition recurrence: 4 trigonometric
    # calls instead of 2Z (rounding grows by ~Z ulp, 1e-15)
    c = np.cos(cage_angle)
    s = np.sin(cage_angle)
    cz = np.cos(two_pi / nroll)
    sz = np.sin(two_pi / nroll)
    for j in range(nroll):
        if j > 0:
            c, s = c * cz - s * sz, s * cz + c * sz
        d = x[0] * c + x[1] * s - c_eff
        if defect[2] > 0.0:
            # the outer race's dip under the roller (module docstring)
            phi = cage_angle + two_pi * j / nroll
            du = ((phi - defect[0] + np.pi) % two_pi - np.pi)
            if abs(du) < defect[1]:
                e = (defect[1] - abs(du)) * defect[4]        # w/2 − |u| (m)
                rb = defect[3]
                drop = rb - np.sqrt(max(rb * rb - e * e, 0.0))
                d -= min(defect[2], drop)
        psi = x[3] * c - x[2] * s
        bound = d + half_len * abs(psi)
        if bound <= 0.0:
            if bound > g:
                g = bound
            continue
        for k in range(xk.shape[0]):
            sk = d + xk[k] * psi - h2[k]
            if sk > g:
                g = sk
            if sk <= 0.0:
                continue
            half = 0.5 * sk
            p19 = half ** (1.0 / 9.0)
            q = kslice * half * p19               # K (s/2)^(10/9) Δl^(8/9)
            dq = kslice * (10.0 / 9.0) * p19 * 0.5   # dq/ds
            g0 = c
            g1 = s
            g2 = -xk[k] * s
            g3 = xk[k] * c
            if damp > 0.0:
                sdot = g0 * xdot[0] + g1 * xdot[1] + g2 * xdot[2] + g3 * xdot[3]
                qd = damp * dq * sdot
                if q + qd <= 0.0:
                    continue
                q += qd
                dq = dq * (1.0 + damp * dxdot_dx)
            f0 -= q * g0
            f1 -= q * g1
            f2 -= q * g2
            f3 -= q * g3
            d0 = dq * g0
            d1 = dq * g1
            d2 = dq * g2
            d3 = dq * g3
            j00 -= d0 * g0
            j01 -= d0 * g1
            j02 -= d0 * g2
            j03 -= d0 * g3
            j10 -= d1 * g0
            j11 -= d1 * g1
            j12 -= d1 * g2
            j13 -= d1 * g3
            j20 -= d2 * g0
            j21 -= d2 * g1
            j22 -= d2 * g2
            j23 -= d2 * g3
            j30 -= d3 * g0
            j31 -= d3 * g1
            j32 -= d3 * g2
            j33 -= d3 * g3
    out_f[0] = f0
    out_f[1] = f1
    out_f[2] = f2
    out_f[3] = f3
    out_J[0, 0] = j00
    out_J[0, 1] = j01
    out_J[0, 2] = j02
    out_J[0, 3] = j03
    out_J[1, 0] = j10
    out_J[1, 1] = j11
    out_J[1, 2] = j12
    out_J[1, 3] = j13
    out_J[2, 0] = j20
    out_J[2, 1] = j21
    out_J[2, 2] = j22
    out_J[2, 3] = j23
    out_J[3, 0] = j30
    out_J[3, 1] = j31
    out_J[3, 2] = j32
    out_J[3, 3] = j33
    return g


NO_DEFECT = np.zeros(5)


@njit(cache=True, error_model="numpy")
def crb_force(x, xdot, damp, dxdot_dx, cage_angle, c_eff, nroll, xk, h2, kslice, out_f, out_J):
    """:func:`crb_force_at` of the healthy bearing (no defect)."""
    return crb_force_at(x, xdot, damp, dxdot_dx, cage_angle, c_eff, nroll, xk, h2, kslice, NO_DEFECT, out_f,
                        out_J)


def defect_array(p: CRBParams, angle_rad: float, width_m: float, depth_m: float,
                 outer_raceway_diameter_m: float) -> np.ndarray:
    """The ``defect`` argument of :func:`crb_force` for a spall of circumferential width
    ``width_m`` and depth ``depth_m`` at azimuth ``angle_rad`` (from +y toward +z)."""
    r_o = 0.5 * outer_raceway_diameter_m
    return np.array([angle_rad, 0.5 * width_m / r_o, depth_m, 0.5 * p.roller_diameter, r_o])


def bearing_force(p: CRBParams, x, cage_angle: float = 0.0, omega: float = 0.0,
                  xdot=None, damp: float = 0.0, defect=None):
    """Force (4,), stiffness −∂f/∂x (4×4) and event function g at relative motion x (and
    relative velocity xdot, with slice damping ``damp`` s; ``defect`` from
    :func:`defect_array`, default none)."""
    xk, h2, ks = slice_table(p)
    f = np.zeros(4)
    J = np.zeros((4, 4))
    c_eff = p.clearance + centrifugal_gap(p, omega)
    xd = np.zeros(4) if xdot is None else np.asarray(xdot, float)
    dfx = NO_DEFECT if defect is None else np.asarray(defect, float)
    g = crb_force_at(np.asarray(x, float), xd, damp, 0.0, cage_angle + p.initial_cage_angle, c_eff,
                     p.rollers, xk, h2, ks, dfx, f, J)
    return f, -J, g
