"""Newmark-β integration with the event function of paper §3 (Figs. 9–12).

Average-acceleration Newmark (β = 1/4, γ = 1/2) on the reduced model

    M p̈ + (C + ΩG) ṗ + K p = F(t) + Pᵀ f_crb(P p − x_off, φ_c(t))

The nonlinear CRB force acts on four relative coordinates x = P p, so each implicit step is
a 4×4 Newton problem: x = x_lin + W f(x) with W = P S Pᵀ, S = (K + a₀M + a₁D)⁻¹.

Event function g(x, φ_c) = largest roller-slice interference (sim.bearing): contact begins
when g crosses 0 upward, ends when it crosses downward. With ``event=True`` a step in which
g changes sign is split at the event time τ*, located on the cubic Hermite interpolant of
(x, ẋ) over the trial step ("Contact begins" / "Contact ends"). Part 1 (old state, to τ*)
is read off that interpolant; part 2 (new state, τ* to the step end) is one step of the
regular length h from τ*, read back at the step end on its own interpolant — so a split
needs no refactorisation (two per event, 16 µs each, were a third of the run time).
Interpolation is O(h⁴) against Newmark's O(h³) local error; the convergence study
(bench/bench_convergence.py) shows what it costs. ``event=False`` is classical Newmark.

Ω(t) is piecewise linear in time; the shaft angle θ(t) is its exact integral, so ramps are
exact. The gyroscopic coefficient in the implicit matrix is refreshed when Ω moved by more
than ``omega_tol`` (rad/s) since the last factorisation.
"""

from __future__ import annotations

import types

import numpy as np
from numba import njit

from .bearing import _centrifugal_gap
from .bearing import crb_force_at as _crb

BETA = 0.25
GAMMA = 0.5


@njit(cache=True, error_model="numpy")
def _speed(t, tk, wk, thk):
    """Ω (rad/s), dΩ/dt and θ (rad) at time t on a piecewise-linear speed profile."""
    n = tk.shape[0]
    if t <= tk[0]:
        return wk[0], 0.0, thk[0] + wk[0] * (t - tk[0])
    if t >= tk[n - 1]:
        return wk[n - 1], 0.0, thk[n - 1] + wk[n - 1] * (t - tk[n - 1])
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if tk[mid] <= t:
            lo = mid
        else:
            hi = mid
    dt = t - tk[lo]
    al = (wk[lo + 1] - wk[lo]) / (tk[lo + 1] - tk[lo])
    return wk[lo] + al * dt, al, thk[lo] + wk[lo] * dt + 0.5 * al * dt * dt


@njit(cache=True, error_model="numpy")
def _add_load(t, tk, wk, thk, base, By, Bz, U, ph, LD, out):
    """out = base + Σ_u (F_y,u B_y,u + F_z,u B_z,u) over the load entries u, each at the
    angle α = n_u θ + φ_u (n_u = LD[u, 0], 1 for an unbalance): the unbalance force
    F = U (Ω² cos α + Ω̇ sin α, Ω² sin α − Ω̇ cos α) plus a force of fixed direction
    (LD[u, 1], LD[u, 2]) cos α (N; n_u = 0: static), mapped by the rows B."""
    w, al, th = _speed(t, tk, wk, thk)
    for i in range(out.shape[0]):
        out[i] = base[i]
    for u in range(U.shape[0]):
        ang = LD[u, 0] * th + ph[u]
        c = np.cos(ang)
        s = np.sin(ang)
        fy = U[u] * (w * w * c + al * s)
        fz = U[u] * (w * w * s - al * c)
        if LD[u, 1] != 0.0 or LD[u, 2] != 0.0:
            fy += LD[u, 1] * c
            fz += LD[u, 2] * c
        for i in range(out.shape[0]):
            out[i] += fy * By[u, i] + fz * Bz[u, i]
    return w, th


@njit(cache=True, error_model="numpy")
def _factor(h, M, K, D, P, Fg, By, Bz):
    """S = (K + a₀M + a₁D)⁻¹ and the products the step needs: SPᵀ, W = P S Pᵀ, [SM | SD],
    S·Fg and S·B of each unbalance direction (so the load costs O(n) per step)."""
    a0 = 1.0 / (BETA * h * h)
    a1 = GAMMA / (BETA * h)
    S = np.linalg.inv(K + a0 * M + a1 * D)
    SP = S @ P.T
    W = P @ SP
    # [SM | SD] side by side: the step's predictor is one contiguous row per DOF, which the
    # compiler vectorises (two separate n × n products ran 5× slower)
    SMD = np.empty((S.shape[0], 2 * S.shape[0]))
    SMD[:, :S.shape[0]] = S @ M
    SMD[:, S.shape[0]:] = S @ D
    return (S, SP, W, SMD, S @ Fg, By @ S.T, Bz @ S.T)


@njit(cache=True, error_model="numpy")
def _lerp_factor(lam, fa, fb):
    """(1 − λ) fa + λ fb entry by entry, for two results of :func:`_factor`."""
    return ((1.0 - lam) * fa[0] + lam * fb[0], (1.0 - lam) * fa[1] + lam * fb[1],
            (1.0 - lam) * fa[2] + lam * fb[2], (1.0 - lam) * fa[3] + lam * fb[3],
            (1.0 - lam) * fa[4] + lam * fb[4], (1.0 - lam) * fa[5] + lam * fb[5],
            (1.0 - lam) * fa[6] + lam * fb[6])


@njit(cache=True, error_model="numpy")
def _node_factor(h, w, dw, j_lo, fac_lo, fac_hi, M, K, C, G, P, Fg, By, Bz, stats):
    """The factorisation at speed w interpolated linearly between exact ones at the nodes
    j·dw ≤ w < (j + 1)·dw (a pure function of w: the same whichever way w was reached).
    (j_lo, fac_lo, fac_hi): the bracket at hand, reused when w is still in it or moved to a
    neighbour. Returns the new bracket and the factorisation. The interpolation error is
    O((a₁ dw ‖S G‖)²): 3e-10 relative at dw = 1 rad/s on the rig, against the 1e-5 of holding
    the factorisation over ``omega_tol`` = 0.05 rad/s, which the reference does."""
    j = np.floor(w / dw)
    if j != j_lo:
        if j == j_lo + 1.0:
            fac_lo = fac_hi
            fac_hi = _factor(h, M, K, C + ((j + 1.0) * dw) * G, P, Fg, By, Bz)
            stats[2] += 1
        elif j == j_lo - 1.0:
            fac_hi = fac_lo
            fac_lo = _factor(h, M, K, C + (j * dw) * G, P, Fg, By, Bz)
            stats[2] += 1
        else:
            fac_lo = _factor(h, M, K, C + (j * dw) * G, P, Fg, By, Bz)
            fac_hi = _factor(h, M, K, C + ((j + 1.0) * dw) * G, P, Fg, By, Bz)
            stats[2] += 2
    return j, fac_lo, fac_hi, _lerp_factor((w - j * dw) / dw, fac_lo, fac_hi)


@njit(cache=True, error_model="numpy")
def _solve4(A, b, out):
    """out = A⁻¹ b for a 4×4 A (Gaussian elimination, partial pivoting; A and b are
    overwritten): the bearing's Newton system, without LAPACK's call overhead."""
    n = 4
    for c in range(n):
        p = c
        for i in range(c + 1, n):
            if abs(A[i, c]) > abs(A[p, c]):
                p = i
        if p != c:
            for k in range(n):
                A[c, k], A[p, k] = A[p, k], A[c, k]
            b[c], b[p] = b[p], b[c]
        inv = 1.0 / A[c, c]
        for i in range(c + 1, n):
            m = A[i, c] * inv
            if m != 0.0:
                for k in range(c, n):
                    A[i, k] -= m * A[c, k]
                b[i] -= m * b[c]
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for k in range(i + 1, n):
            acc -= A[i, k] * out[k]
        out[i] = acc / A[i, i]


@njit(cache=True, error_model="numpy", inline="always")
def _project(PT, q, out):
    """out = P q for the 4 bearing coordinates (PT = Pᵀ, one row per DOF), each lane summed
    in k order as a row-by-row dot product would; the sums run in registers (summing into
    ``out`` in memory waited on a store and a load per term)."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    for k in range(q.shape[0]):
        qk = q[k]
        s0 += PT[k, 0] * qk
        s1 += PT[k, 1] * qk
        s2 += PT[k, 2] * qk
        s3 += PT[k, 3] * qk
    out[0] = s0
    out[1] = s1
    out[2] = s2
    out[3] = s3


@njit(cache=True, error_model="numpy", inline="always")
def _outputs(OT, q, v, Y, V, row):
    """Y[row] = O q and V[row] = O v (OT = Oᵀ), each lane summed in k order, four lanes at a
    time in registers, the rest one at a time."""
    n = q.shape[0]
    no = OT.shape[1]
    i0 = 0
    while i0 + 4 <= no:
        y0 = y1 = y2 = y3 = 0.0
        v0 = v1 = v2 = v3 = 0.0
        for k in range(n):
            qk = q[k]
            vk = v[k]
            y0 += OT[k, i0] * qk
            y1 += OT[k, i0 + 1] * qk
            y2 += OT[k, i0 + 2] * qk
            y3 += OT[k, i0 + 3] * qk
            v0 += OT[k, i0] * vk
            v1 += OT[k, i0 + 1] * vk
            v2 += OT[k, i0 + 2] * vk
            v3 += OT[k, i0 + 3] * vk
        Y[row, i0] = y0
        Y[row, i0 + 1] = y1
        Y[row, i0 + 2] = y2
        Y[row, i0 + 3] = y3
        V[row, i0] = v0
        V[row, i0 + 1] = v1
        V[row, i0 + 2] = v2
        V[row, i0 + 3] = v3
        i0 += 4
    for i in range(i0, no):
        y0 = 0.0
        v0 = 0.0
        for k in range(n):
            y0 += OT[k, i] * q[k]
            v0 += OT[k, i] * v[k]
        Y[row, i] = y0
        V[row, i] = v0


@njit(cache=True, error_model="numpy")
def _step(h, q, v, a, t1, fac, PT, xoff, tk, wk, thk, U, ph, LD, crbp, use_crb,
          Br, rub, defect, qn, vn, an, f, J, FR, PR, fg):
    """One Newmark step of length h to time t1, with the CRB law if ``use_crb`` (else the
    bearing is open) and the rub contact when ``rub[0]`` > 0 (:func:`_rub_load`).
    ``J`` (17 × 4): the CRB Jacobian in rows 0–3, the rest scratch. ``fg``: a guess of the
    bearing force (the previous step's) to start Newton from x_lin + W fg.
    ``crbp``: the CRB's arguments (nroll, xk, h2, kslice, clearance, cage_ratio, cage0, centr,
    damp) as one tuple, so that a call has fewer than 30 arguments (CPython passes more as
    one tuple, which numba cannot inline: see ``_step_inline``).
    Returns (g, newton iterations, θ, rub contact 0/1); g = −1 when the law is off."""
    nroll, xk, h2, kslice, clearance, cage_ratio, cage0, centr, damp = crbp
    n = q.shape[0]
    a0 = 1.0 / (BETA * h * h)
    a2 = 1.0 / (BETA * h)
    a3 = 1.0 / (2.0 * BETA) - 1.0
    a1 = GAMMA / (BETA * h)
    a4 = GAMMA / BETA - 1.0
    a5 = h * (GAMMA / (2.0 * BETA) - 1.0)
    S, SP, W, SMD, SFg, SBy, SBz = fac
    # q_lin = S F(t1) + [SM | SD] [a0 q + a2 v + a3 a ; a1 q + a4 v + a5 a]
    w, th = _add_load(t1, tk, wk, thk, SFg, SBy, SBz, U, ph, LD, qn)
    for i in range(n):
        FR[i] = a0 * q[i] + a2 * v[i] + a3 * a[i]      # FR: scratch for the stacked predictor
        FR[n + i] = a1 * q[i] + a4 * v[i] + a5 * a[i]
    np.dot(SMD, FR, PR)             # BLAS: vectorised, and the same sums however inlined
    for i in range(n):
        qn[i] += PR[i]
    in_rub = 0
    if rub[0] > 0.0:
        in_rub = _rub_load(h, q, v, a, w, S, Br, rub, qn, FR)
    g = -1.0
    iters = 0
    for i in range(4):
        f[i] = 0.0
    if use_crb:
        # scratch rows of J below its 4×4 Jacobian (no allocation in the hot loop)
        A = J[4:8]
        xlin, x, rel, xd, x0, xv0, xa0, dx, r = J[8], J[9], J[10], J[11], J[12], J[13], J[14], J[15], J[16]
        # Newmark: ẋ₁ = a₁(x₁ − x₀) − a₄ẋ₀ − a₅ẍ₀, linear in x₁
        _project(PT, qn, xlin)
        _project(PT, q, x0)
        _project(PT, v, xv0)
        _project(PT, a, xa0)
        for i in range(4):
            dx[i] = 0.0
        guessed = fg[0] != 0.0 or fg[1] != 0.0 or fg[2] != 0.0 or fg[3] != 0.0
        for i in range(4):
            acc = xlin[i]
            for k in range(4):
                acc += W[i, k] * fg[k]
            x[i] = acc
        c_eff = _c_eff(w, clearance, cage_ratio, centr)
        cage = cage0 + cage_ratio * th
        lam = 1.0
        # Newton on r(x) = x − x_lin − W f(x) with backtracking on |r|; once a step is
        # below tolerance the loop evaluates f at the final x and stops
        rnorm = 0.0
        converged = False
        for it in range(80):
            if not converged:
                iters += 1
            for i in range(4):
                rel[i] = x[i] - xoff[i]
                xd[i] = a1 * (x[i] - x0[i]) - a4 * xv0[i] - a5 * xa0[i]
            g = _crb(rel, xd, damp, a1, cage, c_eff, nroll, xk, h2, kslice, defect, f, J)
            if converged:
                break
            rn = 0.0
            for i in range(4):
                acc = x[i] - xlin[i]
                for k in range(4):
                    acc -= W[i, k] * f[k]
                r[i] = acc
                if abs(acc) > rn:
                    rn = abs(acc)
            if it == 0:
                # from x_lin out of contact the answer is f = 0 (from a guess, Newton finds it)
                if g <= 0.0 and not guessed:
                    break
                rnorm = rn
            elif rn > rnorm:
                # overshoot: halve the last step and try again
                lam *= 0.5
                for i in range(4):
                    x[i] += lam * dx[i]
                if lam > 1e-6:
                    continue
            rnorm = rn
            if rn < 1e-14:
                break
            for i in range(4):
                for k in range(4):
                    acc = -W[i, 0] * J[0, k] - W[i, 1] * J[1, k] - W[i, 2] * J[2, k] - W[i, 3] * J[3, k]
                    A[i, k] = acc + (1.0 if i == k else 0.0)
            _solve4(A, r, dx)
            lam = 1.0
            step = 0.0
            for i in range(4):
                x[i] -= dx[i]
                if abs(dx[i]) > step:
                    step = abs(dx[i])
            converged = step < 1e-14
        for i in range(n):
            acc = 0.0
            for k in range(4):
                acc += SP[i, k] * f[k]
            qn[i] += acc
    for i in range(n):
        an[i] = a0 * (qn[i] - q[i]) - a2 * v[i] - a3 * a[i]
        vn[i] = v[i] + h * ((1.0 - GAMMA) * a[i] + GAMMA * an[i])
    return g, iters, th, in_rub


@njit(cache=True, error_model="numpy")
def _rub_load(h, q, v, a, w, S, Br, rub, qn, F):
    """Rotor–stator rub as a penalty contact with Coulomb friction, added to the step's
    linear solution qn as the response S Brᵀ f of its force. ``Br`` (2 × n) reads the radial
    position of the rotor relative to the stator at the contact (y, z); ``rub`` = [k (N/m),
    radial clearance c (m), μ, r0_y, r0_z (m, the position of the seal's centre in those
    coordinates), contact damping (N·s/m)]. With r the relative position from the centre
    and δ = |r| − c > 0 the normal force is N = k δ + d δ̇ (≥ 0), and friction μN opposes the
    rotor's surface speed ΩR, which dwarfs the whirl speed (Muszynska, Rotordynamics, 2005,
    §5.3; Choy & Padovan 1987): f = −N (n + μ sgn(Ω) t), t = (−n_z, n_y). Explicit in the
    contact: the force is taken at the Newmark predictor of the step end
    (q + h v + h²/2 a, v + h a), an O(h³) error in position, stable while
    h √(k/m) ≪ 1 (0.04 at k = 10⁷ N/m, 10 kg, 25.6 kHz). F: scratch (length n).
    Returns 1 while in contact."""
    n = q.shape[0]
    if _rub_force(q, v, a, h, w, Br, rub, F) == 0:
        return 0
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += S[i, k] * F[k]
        qn[i] += acc
    return 1


@njit(cache=True, error_model="numpy")
def _rub_force(q, v, a, h, w, Br, rub, F):
    """The rub's generalised force (into F, length n) at the state q + h v + h²/2 a,
    v + h a (h = 0: at q, v); returns 1 in contact, else 0 (F untouched)."""
    n = q.shape[0]
    ry = -rub[3]
    rz = -rub[4]
    vy = 0.0
    vz = 0.0
    for i in range(n):
        qp = q[i] + h * v[i] + 0.5 * h * h * a[i]
        vp = v[i] + h * a[i]
        ry += Br[0, i] * qp
        rz += Br[1, i] * qp
        vy += Br[0, i] * vp
        vz += Br[1, i] * vp
    r = np.sqrt(ry * ry + rz * rz)
    if r <= rub[1]:
        return 0
    ny = ry / r
    nz = rz / r
    fn = rub[0] * (r - rub[1]) + rub[5] * (ny * vy + nz * vz)
    if fn <= 0.0:
        return 0
    sg = 1.0 if w >= 0.0 else -1.0
    fy = -fn * (ny - sg * rub[2] * nz)
    fz = -fn * (nz + sg * rub[2] * ny)
    for i in range(n):
        F[i] = Br[0, i] * fy + Br[1, i] * fz
    return 1


@njit(cache=True, error_model="numpy")
def _hermite(sm, h, y0, d0, y1, d1, out):
    """out = the cubic Hermite interpolant of (y, dy/dt) over a step of length h at the
    fraction sm."""
    s2 = sm * sm
    s3 = s2 * sm
    h00 = 2 * s3 - 3 * s2 + 1
    h10 = (s3 - 2 * s2 + sm) * h
    h01 = -2 * s3 + 3 * s2
    h11 = (s3 - s2) * h
    for i in range(out.shape[0]):
        out[i] = h00 * y0[i] + h10 * d0[i] + h01 * y1[i] + h11 * d1[i]


@njit(cache=True, error_model="numpy")
def _eom_acc(t, q, v, f, Minv, K, D, P, Fg, By, Bz, tk, wk, thk, U, ph, LD, Br, rub, F, R, out):
    """The acceleration the equation of motion gives at (t, q, v) with the bearing force f:
    out = M⁻¹ (F(t) + Pᵀ f + f_rub(q, v) − D v − K q). F, R: scratch (length n)."""
    n = q.shape[0]
    w, _ = _add_load(t, tk, wk, thk, Fg, By, Bz, U, ph, LD, F)
    if rub[0] > 0.0 and _rub_force(q, v, v, 0.0, w, Br, rub, R) == 1:
        for i in range(n):
            F[i] += R[i]
    for i in range(n):
        acc = F[i]
        for k in range(4):
            acc += P[k, i] * f[k]
        for k in range(n):
            acc -= D[i, k] * v[k] + K[i, k] * q[k]
        R[i] = acc
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += Minv[i, k] * R[k]
        out[i] = acc


@njit(cache=True, error_model="numpy")
def _c_eff(w, clearance, cage_ratio, centr):
    """Clearance plus the centrifugal gap; centr = (roller mass, d_m, K Δl^(8/9), slices)."""
    return clearance + _centrifugal_gap(w, cage_ratio, centr[0], centr[1], centr[2], centr[3])


@njit(cache=True, error_model="numpy")
def _g_hermite(sm, h, t, x0, xd0, x1, xd1, xoff, tk, wk, thk, cage0, cage_ratio, clearance, centr,
               nroll, xk, h2, kslice, defect, f, J, xs, zero4):
    """The event function at the fraction sm of a trial step, on the cubic Hermite
    interpolant of the bearing coordinates (xs: scratch; zero4: zeros, the velocity)."""
    _hermite(sm, h, x0, xd0, x1, xd1, xs)
    for i in range(4):
        xs[i] -= xoff[i]
    ws, _, ths = _speed(t + sm * h, tk, wk, thk)
    return _crb(xs, zero4, 0.0, 0.0, cage0 + cage_ratio * ths, _c_eff(ws, clearance, cage_ratio, centr),
                nroll, xk, h2, kslice, defect, f, J)


@njit(cache=True, error_model="numpy")
def _law_at(qv, vv, damp, t, PT, xoff, tk, wk, thk, nroll, xk, h2, kslice, clearance, cage_ratio, cage0,
            centr, defect, f, J, rel, xd):
    """The bearing law at the reduced state (qv, vv) at time t: force into f (slice damping
    ``damp``, 0 for the event function alone), returns g. rel, xd: scratch (4)."""
    w, _, th = _speed(t, tk, wk, thk)
    _project(PT, qv, rel)
    if damp > 0.0:                  # the law reads the velocity only for its slice damping
        _project(PT, vv, xd)
    for i in range(4):
        rel[i] -= xoff[i]
    return _crb(rel, xd, damp, 0.0, cage0 + cage_ratio * th, _c_eff(w, clearance, cage_ratio, centr),
                nroll, xk, h2, kslice, defect, f, J)


@njit(cache=True, error_model="numpy")
def _open_bound(qv, PT, xoff, clearance, half_len, h2min, rel):
    """An upper bound of the event function g at the reduced state qv that needs no roller:
    every slice's interference s_jk (sim.bearing) is at most |(δy, δz)| + half_len·|(γy, γz)|
    − clearance − min_k 2h(x_k), since the centrifugal gap and a defect's dip only take
    interference away. rel: scratch (4)."""
    _project(PT, qv, rel)
    for i in range(4):
        rel[i] -= xoff[i]
    return (np.sqrt(rel[0] * rel[0] + rel[1] * rel[1]) + half_len * np.sqrt(rel[2] * rel[2] + rel[3] * rel[3])
            - clearance - h2min)


# The same functions inlined into the caller (numba's IR inlining): a call of _step passes
# ~30 arrays, and that costs more than the step's own arithmetic outside contact (0.9 µs
# against 0.6 µs). The arithmetic is that of the called functions, operation for operation.
# What they call per step is inlined into them too (the bearing law passes 7 arrays, the
# load 11): the same code objects with those names bound to inlining copies.
_INLINE: dict = {}


def _inlining(fn):
    """An inlining copy of the njit function ``fn``: its code with the globals of this module
    but the functions of ``_INLINE`` (filled below) in place of their originals."""
    py = fn.py_func
    return njit(error_model="numpy", inline="always")(
        types.FunctionType(py.__code__, _INLINE, py.__name__ + "_inline", py.__defaults__, py.__closure__))


_INLINE.update(globals())
_INLINE["_crb"] = njit(error_model="numpy", inline="always")(_crb.py_func)
for _f in (_speed, _add_load, _c_eff, _hermite):
    _INLINE[_f.__name__] = _inlining(_f)
_step_inline = _inlining(_step)
_law_at_inline = _inlining(_law_at)
_open_bound_inline = _inlining(_open_bound)
_g_hermite_inline = _inlining(_g_hermite)

FROZEN, EVENT, IMPLICIT, EVENT_EXACT = 0, 1, 2, 3   # contact-state handling within a step
# The node spacing (rad/s) of the fast scheme's interpolated factorisations (``fact_dw``)
FACTOR_NODE_RAD_S = 1.0
# EVENT's split reads both parts off cubic Hermite interpolants of Newmark steps; a mode
# with ω·h well above 1 is not resolved by the step, its interpolant overshoots, and
# average-acceleration Newmark never damps what the read-back puts there: the unreduced
# rig (ω_max·h = 30 at 25.6 kHz) ran away within 0.1 s at 1000 rpm, the reduced one
# (ω_max·h = 0.97) does not. Above this bound the split refactorises (EVENT_EXACT: a
# Newmark step of τ, then one of h − τ; two factorisations per event, each step a true
# Newmark step, so nothing is interpolated). Chosen: a period of the stiffest mode then
# spans fewer than π steps.
EXACT_SPLIT_OMEGA_H = 2.0
# A step that ends with the bound of :func:`_open_bound` below −OPEN_MARGIN (m) is out of
# contact for certain: the law is not evaluated for its g, which only its sign is needed of
# there (the bound is kept in its place; the exact g is computed when an event needs it, so
# the results are those of evaluating the law at every step, bit for bit). The margin covers
# the rounding of the bound's few operations (~1e-20 m) many times over.
OPEN_MARGIN = 1e-12
# Events closer than MIN_SPLIT·h to a step boundary are taken at the boundary: the split's
# look-ahead step would buy an onset-time shift ≤ MIN_SPLIT·h = 0.4 µs at 25.6 kHz.
MIN_SPLIT = 1e-2


@njit(cache=True, nogil=True, error_model="numpy")
def run(h, nsteps, decim, q0, v0, M, K, C, G, P, xoff, O, tk, wk, thk, Fg, By, Bz, U, ph, LD,
        nroll, xk, h2, kslice, clearance, cage_ratio, cage0, centr, damp, use_crb, method, omega_tol,
        t0, progress, ev_t, resume, Br, rub, defect, lean=False, fact_dw=0.0):
    """Integrate nsteps of length h from t0. Outputs every ``decim`` steps: Y (station
    displacements), V (velocities), contact flag, journal force (Fy, Fz).

    method: FROZEN — the contact state of the step start holds for the whole step (the
    classical scheme of paper Fig. 10a); EVENT — a step whose end state differs is split at
    the event time (Fig. 10b), EVENT_EXACT the same with both parts true Newmark steps (of τ
    and h − τ, refactorised: see EXACT_SPLIT_OMEGA_H); IMPLICIT — the full contact law inside the Newton iteration,
    no split. ev_t receives the event times (s) up to its length. ``resume`` (length n + 7, or
    empty) holds [a, ω of the factorisation, contact gap, steps done since t0, the last
    bearing force (4)] to continue a
    previous call bit for bit (same t0): read when resume[n] ≥ 0 (else computed from q, v),
    written back at the end.

    Faults (sim.faults): LD — order and fixed-direction force of each load entry (see
    :func:`_add_load`; rows (1, 0, 0) for the unbalance); Br, rub — the rub contact of
    :func:`_rub_load` (off when rub[0] = 0); defect — the outer-race dip of
    ``sim.bearing.crb_force`` (off when its depth is 0). With all of them off the arithmetic
    is that of the healthy rig, operation for operation.
    ``lean``: the regular step inlined here (``_step_inline``) instead of called: the same
    result bit for bit, faster; False runs the scheme as written, the reference. ``fact_dw``
    > 0 (rad/s): each refactorisation interpolated between exact ones at multiples of it
    (:func:`_node_factor`) instead of computed (a ramp refactorises every few ms).
    stats = [events, newton iterations, factorisations, split steps, steps in rub contact]."""
    n = M.shape[0]
    crbp = (nroll, xk, h2, kslice, clearance, cage_ratio, cage0, centr, damp)
    nout = nsteps // decim
    no = O.shape[0]
    Y = np.zeros((nout, no))
    V = np.zeros((nout, no))
    contact = np.zeros(nout, np.int8)
    FB = np.zeros((nout, 2))
    stats = np.zeros(5, np.int64)
    q = q0.copy()
    v = v0.copy()
    qn = np.zeros(n)
    vn = np.zeros(n)
    an = np.zeros(n)
    q1 = np.zeros(n)
    v1 = np.zeros(n)
    acc1 = np.zeros(n)
    f = np.zeros(4)
    J = np.zeros((17, 4))   # the CRB's 4×4 Jacobian, then _step's scratch
    q2 = np.zeros(n)        # the look-ahead step of a split (see the event branch below)
    v2 = np.zeros(n)
    acc2 = np.zeros(n)
    xs4 = np.zeros(4)
    zero4 = np.zeros(4)     # never written: the zero velocity and force of the event function
    rel4 = np.zeros(4)
    xd4 = np.zeros(4)
    fprev = np.zeros(4)     # the last step's bearing force: Newton's starting guess
    F = np.zeros(n)
    R = np.zeros(n)
    FR = np.zeros(2 * n)    # the step's scratch
    PR = np.zeros(n)
    Minv = np.linalg.inv(M)
    PT = np.ascontiguousarray(P.T)   # the projections of the hot loop, one row per DOF
    OT = np.ascontiguousarray(O.T)
    half_len = np.max(np.abs(xk))
    h2min = np.min(h2)
    g_exact = True          # g_prev is the law's own value (else the bound of _open_bound)
    t_prev = t0
    w0, _, th0 = _speed(t0, tk, wk, thk)
    w_fact = w0
    step0 = 0
    if resume.shape[0] == n + 7 and resume[n] >= 0.0:
        a = resume[:n].copy()
        w_fact = resume[n]
        g_prev = resume[n + 1]
        step0 = int(resume[n + 2])
        for i in range(4):
            fprev[i] = resume[n + 3 + i]
        D = C + w_fact * G
    else:
        D = C + w0 * G
        g_prev = -1.0
        if use_crb:
            g_prev = _law_at(q, v, 0.0, t0, PT, xoff, tk, wk, thk, nroll, xk, h2, kslice, clearance,
                             cage_ratio, cage0, centr, defect, f, J, rel4, xd4)
        a = np.zeros(n)
        _eom_acc(t0, q, v, f, Minv, K, D, P, Fg, By, Bz, tk, wk, thk, U, ph, LD, Br, rub, F, R, a)
    fac = _factor(h, M, K, D, P, Fg, By, Bz)
    stats[2] += 1
    fac_lo, fac_hi, j_lo = fac, fac, np.nan
    if fact_dw > 0.0:
        j_lo, fac_lo, fac_hi, fac = _node_factor(h, w_fact, fact_dw, j_lo, fac_lo, fac_hi, M, K, C, G, P, Fg,
                                                 By, Bz, stats)
    k_out = 0
    n_ev = 0
    for step in range(nsteps):
        t = t0 + (step0 + step) * h
        t1 = t + h
        w1, _, _ = _speed(t1, tk, wk, thk)
        if abs(w1 - w_fact) > omega_tol:
            w_fact = w1
            D = C + w1 * G
            if fact_dw > 0.0:
                j_lo, fac_lo, fac_hi, fac = _node_factor(h, w1, fact_dw, j_lo, fac_lo, fac_hi, M, K, C, G, P,
                                                         Fg, By, Bz, stats)
            else:
                fac = _factor(h, M, K, D, P, Fg, By, Bz)
                stats[2] += 1
        in0 = g_prev > 0.0
        law0 = use_crb and (in0 or method == IMPLICIT)
        g_now = True
        if lean:
            g, it, _, rb = _step_inline(h, q, v, a, t1, fac, PT, xoff, tk, wk, thk, U, ph, LD, crbp, law0,
                                        Br, rub, defect, qn, vn, an, f, J, FR, PR, fprev)
            if use_crb and not law0:
                g = _open_bound_inline(qn, PT, xoff, clearance, half_len, h2min, rel4)
                g_now = g > -OPEN_MARGIN
                if g_now:
                    g = _law_at_inline(qn, qn, 0.0, t1, PT, xoff, tk, wk, thk, nroll, xk, h2, kslice, clearance,
                                       cage_ratio, cage0, centr, defect, f, J, rel4, xd4)
        else:
            g, it, _, rb = _step(h, q, v, a, t1, fac, PT, xoff, tk, wk, thk, U, ph, LD, crbp, law0,
                                 Br, rub, defect, qn, vn, an, f, J, FR, PR, fprev)
            if use_crb and not law0:
                g = _open_bound(qn, PT, xoff, clearance, half_len, h2min, rel4)
                g_now = g > -OPEN_MARGIN
                if g_now:
                    g = _law_at(qn, qn, 0.0, t1, PT, xoff, tk, wk, thk, nroll, xk, h2, kslice, clearance,
                                cage_ratio, cage0, centr, defect, f, J, rel4, xd4)
        stats[1] += it
        if use_crb and not law0:
            for i in range(4):
                f[i] = 0.0
        if use_crb and (g > 0.0) != in0:
            stats[0] += 1
            t_ev = t1
            if method == EVENT or method == EVENT_EXACT:
                # locate τ* on the cubic Hermite interpolant of x over the trial step
                x0 = P @ q
                xd0 = P @ v
                x1 = P @ qn
                xd1 = P @ vn
                # Illinois (regula falsi with halving) on g(s), bracketed by the step's ends;
                # the same bracket test as bisection, in 5–10 evaluations instead of 30
                lo = 0.0
                hi = 1.0
                if not g_exact:
                    # the last step kept the bound: the law's g there, as it would have given it
                    g_prev = _law_at(q, q, 0.0, t_prev, PT, xoff, tk, wk, thk, nroll, xk, h2, kslice, clearance,
                                     cage_ratio, cage0, centr, defect, f, J, rel4, xd4)
                    for i in range(4):
                        f[i] = 0.0
                glo = g_prev
                ghi = g
                side = 0
                for _ in range(60):
                    if (glo > 0.0) == in0 and (ghi > 0.0) != in0 and ghi != glo:
                        sm = (lo * ghi - hi * glo) / (ghi - glo)
                        if not (lo < sm < hi):
                            sm = 0.5 * (lo + hi)
                    else:
                        sm = 0.5 * (lo + hi)
                    if lean:
                        gs = _g_hermite_inline(sm, h, t, x0, xd0, x1, xd1, xoff, tk, wk, thk, cage0, cage_ratio,
                                               clearance, centr, nroll, xk, h2, kslice, defect, f, J, xs4, zero4)
                    else:
                        gs = _g_hermite(sm, h, t, x0, xd0, x1, xd1, xoff, tk, wk, thk, cage0, cage_ratio,
                                        clearance, centr, nroll, xk, h2, kslice, defect, f, J, xs4, zero4)
                    if (gs > 0.0) == in0:
                        lo = sm
                        glo = gs
                        if side == -1:
                            ghi *= 0.5
                        side = -1
                    else:
                        hi = sm
                        ghi = gs
                        if side == 1:
                            glo *= 0.5
                        side = 1
                    if hi - lo < 1e-9:
                        break
                tau = 0.5 * (lo + hi) * h
                t_ev = t + tau
                if tau <= (1.0 - MIN_SPLIT) * h:
                    if tau > MIN_SPLIT * h and method == EVENT_EXACT:
                        # part 1: a Newmark step of τ in the old state; part 2: one of h − τ
                        # in the new state, each with its own factorisation
                        stats[3] += 1
                        fac1 = _factor(tau, M, K, D, P, Fg, By, Bz)
                        fac2 = _factor(h - tau, M, K, D, P, Fg, By, Bz)
                        stats[2] += 2
                        _, it2, _, rb = _step(tau, q, v, a, t + tau, fac1, PT, xoff, tk, wk, thk, U, ph, LD,
                                              crbp, in0, Br, rub, defect, q1, v1, acc1, f, J, FR, PR, fprev)
                        stats[1] += it2
                        law = not in0
                        for _ in range(2):
                            g, it2, _, rb = _step(h - tau, q1, v1, acc1, t1, fac2, PT, xoff, tk, wk, thk, U,
                                                  ph, LD, crbp, law, Br, rub, defect, qn, vn, an, f, J, FR,
                                                  PR, fprev)
                            stats[1] += it2
                            if law:
                                break
                            g = _law_at(qn, qn, 0.0, t1, PT, xoff, tk, wk, thk, nroll, xk, h2, kslice,
                                        clearance, cage_ratio, cage0, centr, defect, f, J, rel4, xd4)
                            for i in range(4):
                                f[i] = 0.0
                            if g <= 0.0:
                                break
                            law = True      # contact ended and began again before t1
                    elif tau > MIN_SPLIT * h:
                        # part 1, to the event in the old state: the trial step's own cubic
                        # Hermite interpolant (the one τ* was found on); g = 0 there, so the
                        # bearing carries no force and the equation of motion gives ẍ
                        stats[3] += 1
                        _hermite(tau / h, h, q, v, qn, vn, q1)
                        _hermite(tau / h, h, v, a, vn, an, v1)
                        _eom_acc(t + tau, q1, v1, zero4, Minv, K, D, P, Fg, By, Bz, tk, wk, thk, U, ph, LD,
                                 Br, rub, F, R, acc1)
                        # part 2, in the new state: a whole step h from the event, with the
                        # factorisation at hand, read back at t1 on its interpolant (a step of
                        # h − τ would need its own factorisation, ~16 µs, at every event)
                        law = not in0
                        for _ in range(2):
                            _, it2, _, rb = _step(h, q1, v1, acc1, t + tau + h, fac, PT, xoff, tk, wk, thk, U,
                                                  ph, LD, crbp, law, Br, rub, defect, q2, v2, acc2, f, J, FR,
                                                  PR, fprev)
                            stats[1] += it2
                            _hermite(1.0 - tau / h, h, q1, v1, q2, v2, qn)
                            _hermite(1.0 - tau / h, h, v1, acc1, v2, acc2, vn)
                            g = _law_at(qn, vn, damp, t1, PT, xoff, tk, wk, thk, nroll, xk, h2, kslice,
                                        clearance, cage_ratio, cage0, centr, defect, f, J, rel4, xd4)
                            if law or g <= 0.0:
                                break
                            # contact ended and began again before t1 (a roller passing): part 2
                            # with the full law, never an unresisted penetration
                            law = True
                        if not law:
                            for i in range(4):
                                f[i] = 0.0
                        _eom_acc(t1, qn, vn, f, Minv, K, D, P, Fg, By, Bz, tk, wk, thk, U, ph, LD, Br, rub, F,
                                 R, an)
                    else:
                        # the state changed right at the step start: the whole step in the new state
                        g, it2, _, rb = _step(h, q, v, a, t1, fac, PT, xoff, tk, wk, thk, U, ph, LD,
                                              crbp,
                                              not in0, Br, rub, defect, qn, vn, an, f, J, FR, PR, fprev)
                        stats[1] += it2
                        if in0:
                            g = _law_at(qn, qn, 0.0, t1, PT, xoff, tk, wk, thk, nroll, xk, h2, kslice, clearance,
                                        cage_ratio, cage0, centr, defect, f, J, rel4, xd4)
                            for i in range(4):
                                f[i] = 0.0
                            if g > 0.0:
                                g, it3, _, rb = _step(h, q, v, a, t1, fac, PT, xoff, tk, wk, thk, U, ph, LD,
                                                      crbp, True, Br, rub, defect, qn, vn, an, f, J,
                                                      FR, PR, fprev)
                                stats[1] += it3
                # else: the event sits at the step end; the next step starts in the new state
            if n_ev < ev_t.shape[0]:
                ev_t[n_ev] = t_ev
                n_ev += 1
        stats[4] += rb
        q, qn = qn, q
        v, vn = vn, v
        a, an = an, a
        g_prev = g
        g_exact = g_now
        t_prev = t1
        for i in range(4):
            fprev[i] = f[i]
        if (step + 1) % decim == 0 and k_out < nout:
            _outputs(OT, q, v, Y, V, k_out)
            contact[k_out] = 1 if g > 0.0 else 0
            FB[k_out, 0] = f[0]
            FB[k_out, 1] = f[1]
            k_out += 1
        if progress.shape[0] > 0 and (step & 4095) == 0:
            progress[0] = step
    if progress.shape[0] > 0:
        progress[0] = nsteps
    if resume.shape[0] == n + 7:
        if not g_exact:
            g_prev = _law_at(q, q, 0.0, t_prev, PT, xoff, tk, wk, thk, nroll, xk, h2, kslice, clearance,
                             cage_ratio, cage0, centr, defect, f, J, rel4, xd4)
        resume[:n] = a
        resume[n] = w_fact
        resume[n + 1] = g_prev
        resume[n + 2] = step0 + nsteps
        for i in range(4):
            resume[n + 3 + i] = fprev[i]
    return Y, V, contact, FB, stats, q, v
