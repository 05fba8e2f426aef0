"""Reference backend: one Moreau–Jean step in plain numpy and plain Python.

`reference.step` has the signature, in/out arrays and return value of `kernels.step` (layout in
`layout.py`, maths in the `kernels` module docstring); `Simulation(..., backend="reference")`
runs it. The same tests run on both backends (trackpy's wrapper / kernel / reference split).
This is separate code, written for reading and not for speed: not a copy of the numba loops, not
`.py_func`, no switching the JIT off.

How it differs from the kernels, on purpose:

    kinematics, vertex transform, free velocity,   vectorised numpy
    lever arms and Delassus blocks (W = H M⁻¹ Hᵀ)
    broad phase                                    all pairs, O(N²): bounding circles on a numpy
                                                   distance matrix (the kernels use a cell grid)
    narrow phase                                   Python per pair: the same Box2D reference-face
                                                   clipping, feature ids, FLIP_TOL rule and
                                                   midpoint placement as detect.collide_*
    local 2×2 solve                                the four candidates (open, stick, slide+,
                                                   slide−) checked against the complementarity
                                                   conditions, the first valid one taken
    warm start                                     a dict keyed by (A, B, FID)
    NLGS                                           a Python loop over the contacts, same 'Quad'
                                                   norms and the same β / slop shift of the gap

Contact order. Gauss–Seidel results depend on the order of the contacts, so it matters when the
two backends' trajectories are compared. The contact *set* is the backend-independent quantity
(the tests compare it after sorting by (A, B, FID)). This backend puts the contacts in a
canonical order, then sweeps them in that order:

    1. polygon–polygon contacts by unordered pair (lower body index, higher), then FID;
    2. polygon–wall contacts by (wall, grain), then by gap (deepest first), ties by FID.

Within one pair this is also the kernels' order (a pair's points in FID order; a wall's
two closest vertices, closest first) and walls come after polygon pairs in both. Only the order
*between* polygon pairs differs: the kernels follow their cell-grid traversal. The two orders are
the same when all grain centres fall in one grid cell (then the kernels visit pairs in
(lower, higher) order too), so a single grain, or a few grains in a box of about one cell, give
trajectories that agree to round-off; a larger packing agrees only to the NLGS tolerance.

Measured (tests/test_reference.py): the contact sets agree to ~1e-16 m; a square dropped on a
floor and three grains in one cell follow the kernels' trajectories to ~1e-14 m; a settled pile
of 12 grains (several cells, so different sweep orders) agrees to ~3e-8 m over 200 steps at the
default tol = 1.7e-4 and to ~1e-12 m at tol = 1e-8: the difference is the NLGS residual.

Deliberate differences:
  * `solve_local` at the edge of the Coulomb cone, where stick and slide are the same point and
    round-off can fail both exact tests: the kernel then returns its frictionless fallback
    (r_t = 0, which breaks Coulomb's law); this backend accepts the slide candidate within a
    round-off allowance (`SLIDE_TOL`) and returns the edge point. Off the edge they agree.
  * a local problem with no solution (W not positive definite, NaN input) raises
    ArithmeticError here instead of returning the kernel's fallback.
Shared limits: FID packs (edge·8 + vertex), so polygons need at most 8 vertices; wall normals are
world directions.
"""
from __future__ import annotations

import math

import numpy as np

from .layout import (A, B, CNA, CNB, CTA, CTB, FID, GAP, INN, INT, ISM, ISP, ITT, MU, NX, NY, OPEN, P_BETA, P_DRIVEN,
                     P_FAMP, P_FMEAN, P_H, P_MARGIN, P_MAXIT, P_MINIT, P_ETOL, P_OMEGA, P_RELAX, P_SLOP, P_T,
                     P_ANDERSON, P_RTOL, P_CHEB, G0, ST_RES, ST_RES_MAX, ST_COULOMB,
                     P_THETA, P_TOL, PX, PY, QN, QT, RN, RT, SHIFT, SLIDE, SLIDE_TOL, STATUS, STICK_DET,
                     STICK, UN, UT, WNN, WNT, WTT, ST_CONV, ST_ERROR, ST_ITER, ST_MDVOR, ST_NACT,
                     ST_NC, ST_OVERLAP, ST_QDV, ST_QDVR, ERROR_EVERY, CHEB_DELAY, CHEB_SWEEPS, contact_key, split_key)
# stage 1 (detection) lives in reference_detect.py; its functions are this backend's too
from .reference_detect import (collide_polygons, collide_wall, detect_contacts,  # noqa: F401
                               transform_vertices)



# ----------------------------------------------------------------------------- kinematics
def predict_positions(q, v, h, theta, qm):
    """q_m = q + (1−θ) h v."""
    qm[:] = q + ((1.0 - theta) * h) * v


def update_positions(qm, v, h, theta, q):
    """q⁺ = q_m + θ h v⁺."""
    q[:] = qm + (theta * h) * v


# ----------------------------------------------------------------------------- local problem
def _jacobians(cflt, nc):
    """H_A, H_B of every contact, shape (nc, 2, 3), from its normal and lever-arm columns:
    u = (u_n, u_t) = H_A v_A + H_B v_B with

        H_B = [[n_x, n_y, r_B×n], [t_x, t_y, r_B×t]],   H_A = −[[n_x, n_y, r_A×n], [t_x, t_y, r_A×t]]

    (t = (−n_y, n_x), r the arm from the body's centre to the contact point)."""
    n = cflt[:nc, [NX, NY]]
    t = np.column_stack([-n[:, 1], n[:, 0]])

    def rows(cross_n, cross_t):
        return np.stack([np.column_stack([n, cross_n]), np.column_stack([t, cross_t])], axis=1)

    return -rows(cflt[:nc, CNA], cflt[:nc, CTA]), rows(cflt[:nc, CNB], cflt[:nc, CTB])


def build_local_problem(qm, invm, cint, cflt, nc):
    """Lever-arm cross products r×n, r×t of both bodies and the Delassus block
    W_αα = H_A M_A⁻¹ H_Aᵀ + H_B M_B⁻¹ H_Bᵀ of every contact."""
    a, b = cint[:nc, A], cint[:nc, B]
    n = cflt[:nc, [NX, NY]]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    p = cflt[:nc, [PX, PY]]
    for body, cn, ct in ((a, CNA, CTA), (b, CNB, CTB)):
        arm = p - qm[body, :2]
        cflt[:nc, cn] = arm[:, 0] * n[:, 1] - arm[:, 1] * n[:, 0]
        cflt[:nc, ct] = arm[:, 0] * t[:, 1] - arm[:, 1] * t[:, 0]
    ha, hb = _jacobians(cflt, nc)
    w = (np.einsum("cik,ck,cjk->cij", ha, invm[a], ha)
         + np.einsum("cik,ck,cjk->cij", hb, invm[b], hb))
    cflt[:nc, WNN], cflt[:nc, WNT], cflt[:nc, WTT] = w[:, 0, 0], w[:, 0, 1], w[:, 1, 1]
    # the inverses the kernels' sweep multiplies by (layout INN … ISM; this backend's own
    # solve_local divides): W⁻¹ where a stick candidate exists, 1/(W_nn ∓ μ W_nt) where positive
    wnn, wnt, wtt, mu = w[:, 0, 0], w[:, 0, 1], w[:, 1, 1], cflt[:nc, MU]
    det = wnn * wtt - wnt * wnt
    ok = det > STICK_DET * wnn * wtt
    safe = np.where(ok, det, 1.0)
    cflt[:nc, INN] = np.where(ok, wtt / safe, 0.0)
    cflt[:nc, INT] = np.where(ok, -wnt / safe, 0.0)
    cflt[:nc, ITT] = np.where(ok, wnn / safe, 0.0)
    for col, den in ((ISP, wnn - mu * wnt), (ISM, wnn + mu * wnt)):
        cflt[:nc, col] = np.where(den > 0.0, 1.0 / np.where(den > 0.0, den, 1.0), 0.0)


def drive_force(t, fmean, famp, omega):
    """f(t) = (fmax+fmin)/2 − (fmax−fmin)/2 · sin(ω t) [N], compressive, on the driven wall."""
    return fmean - famp * math.sin(omega * t)


def free_velocity(v, invm, fext, h, driven, fdrive):
    """v_free = v + h M⁻¹ F; F = fext plus fdrive [N] along +x on body `driven` (none if < 0)."""
    force = fext.copy()
    if driven >= 0:
        force[driven, 0] += fdrive
    v += h * invm * force


def _impulse_velocities(invm, cint, cflt, nc, rn, rt):
    """Δv = M⁻¹ Hᵀ r for impulses (rn, rt) on contacts 0..nc−1, summed per body."""
    a, b = cint[:nc, A], cint[:nc, B]
    # world impulse on B, P = r_n n + r_t t; on A, −P; angular impulse r × P
    nx, ny = cflt[:nc, NX], cflt[:nc, NY]
    imp_b = np.column_stack([nx * rn - ny * rt, ny * rn + nx * rt,
                             cflt[:nc, CNB] * rn + cflt[:nc, CTB] * rt])
    imp_a = -np.column_stack([imp_b[:, 0], imp_b[:, 1],
                              cflt[:nc, CNA] * rn + cflt[:nc, CTA] * rt])
    dv = np.zeros_like(invm)
    np.add.at(dv, a, imp_a)
    np.add.at(dv, b, imp_b)
    return invm * dv


def warm_start(v, invm, cint, cflt, nc, wkeys, wr, nw):
    """r_α ← last step's impulse on the same (A, B, FID), 0 if none; v += M⁻¹ Hᵀ r."""
    nb = v.shape[0]
    a, b, fid = split_key(wkeys[:nw], nb)
    memory = {(int(x), int(y), int(z)): (r[0], r[1]) for x, y, z, r in zip(a, b, fid, wr[:nw])}
    for c in range(nc):
        cflt[c, RN], cflt[c, RT] = memory.get((cint[c, A], cint[c, B], cint[c, FID]), (0.0, 0.0))
    v += _impulse_velocities(invm, cint, cflt, nc, cflt[:nc, RN], cflt[:nc, RT])


# ----------------------------------------------------------------------------- local solve
def solve_local(wnn, wnt, wtt, mu, bn, bt):
    """Exact solution of the 2D Signorini–Coulomb problem u = W r + b,

        0 ≤ r_n ⊥ u_n ≥ 0,   |r_t| ≤ μ r_n,   u_t ≠ 0 ⇒ r_t = −μ r_n sign(u_t),

    by enumeration: each candidate satisfies some of the conditions by construction and is
    checked against the rest; the first valid one is returned as (r_n, r_t, status).

        open    r = 0                   valid if u_n = b_n ≥ 0
        stick   u = 0, r = −W⁻¹ b       valid if r_n > 0 and |r_t| ≤ μ r_n
        slide+  u_n = 0, r_t = −μ r_n   valid if r_n > 0 and u_t ≥ 0
        slide−  u_n = 0, r_t = +μ r_n   valid if r_n > 0 and u_t ≤ 0

    For W symmetric positive definite one of them is valid (at most one slide, unless μ = 0
    when both are the same). The slide test allows SLIDE_TOL of round-off (see module docstring).
    """
    if bn >= 0.0:
        return 0.0, 0.0, OPEN
    det = wnn * wtt - wnt * wnt
    if det > STICK_DET * wnn * wtt:
        rn = (wnt * bt - wtt * bn) / det
        rt = (wnt * bn - wnn * bt) / det
        if rn > 0.0 and abs(rt) <= mu * rn:
            return rn, rt, STICK
    for s in (1.0, -1.0):             # u_t has the sign of s, r_t = −s μ r_n
        den = wnn - s * mu * wnt      # from u_n = W_nn r_n + W_nt r_t + b_n = 0
        if den <= 0.0:
            continue                  # r_n > 0 impossible
        rn = -bn / den
        rt = -s * mu * rn
        ut = wnt * rn + wtt * rt + bt
        if s * ut >= -SLIDE_TOL * (abs(wnt * rn) + abs(wtt * rt) + abs(bt)):
            return rn, rt, SLIDE
    raise ArithmeticError(f"no solution of the local problem: W = [[{wnn}, {wnt}], [{wnt}, {wtt}]],"
                          f" mu = {mu}, b = ({bn}, {bt}); W not positive definite?")


# ----------------------------------------------------------------------------- NLGS
def _gap_shift(g, beta, slop):
    """s(g) [m]: the part of the predicted gap g the step closes (see nlgs)."""
    if g > 0.0:
        return g
    if g > -slop:
        return 0.0
    return beta * (g + slop)


def local_velocities(v, cint, cflt, nc):
    """(u_n, u_t) of every contact from the body velocities, shape (nc, 2): u = H_A v_A + H_B v_B."""
    ha, hb = _jacobians(cflt, nc)
    return (np.einsum("cik,ck->ci", ha, v[cint[:nc, A]])
            + np.einsum("cik,ck->ci", hb, v[cint[:nc, B]]))


def free_local_velocity(v, cint, cflt, nc, h, theta, beta, slop):
    """q = Hᵀ v_free + (s(g)/(θh), 0) from v = v_free, as solve.free_local_velocity: writes
    SHIFT = s(g)/(θh), QN, QT. The gap shift

        s(g) = g             if g > 0          (stop exactly at contact)
               0             if −slop < g ≤ 0  (round-off overlaps left alone)
               β (g + slop)  if g ≤ −slop      (remove the fraction β of a deeper overlap)"""
    shift = np.array([_gap_shift(g, beta, slop) for g in cflt[:nc, GAP]]) / (theta * h)
    u = local_velocities(v, cint, cflt, nc)
    cflt[:nc, SHIFT] = shift
    cflt[:nc, QN] = u[:, 0] + shift
    cflt[:nc, QT] = u[:, 1]


def natural_map_error(v, cint, cflt, nc):
    """Siconos's fc2d error of the solution r with w = W r + q = Hᵀ v + (SHIFT, 0):
    ‖r − proj_K(r − (w_n + μ|w_t|, w_t))‖ / (‖q‖ + 1), K the Coulomb cones (as
    residual.natural_map_error, vectorised: the projection by the cone's normal and polar parts)."""
    if nc == 0:
        return 0.0
    r = cflt[:nc, [RN, RT]]
    mu = cflt[:nc, MU]
    w = local_velocities(v, cint, cflt, nc)
    w[:, 0] += cflt[:nc, SHIFT]
    proj = project_cone(r - np.column_stack([w[:, 0] + mu * np.abs(w[:, 1]), w[:, 1]]), mu)
    q = cflt[:nc, [QN, QT]]
    return float(np.linalg.norm(r - proj) / (np.linalg.norm(q) + 1.0))


def project_cone(x, mu):
    """Each row of x (nc, 2) projected onto its Coulomb cone K = {|x_t| ≤ μ x_n}: x itself
    inside, 0 in the polar cone, else the nearest point of the edge on x_t's side."""
    inside = np.abs(x[:, 1]) <= mu * x[:, 0]
    polar = mu * np.abs(x[:, 1]) <= -x[:, 0]
    edge_n = (mu * np.abs(x[:, 1]) + x[:, 0]) / (1.0 + mu ** 2)
    proj = np.column_stack([edge_n, mu * edge_n * np.sign(x[:, 1])])
    proj[inside] = x[inside]
    proj[polar & ~inside] = 0.0
    return proj


def residual_velocities(r, w, mu, wnn):
    """e_c of residual.velocity_residual from r (nc, 2) [N·s], w = W r + q (nc, 2) [m/s], μ and
    W_nn per contact: ‖s − proj_K(s − w̃)‖, s = W_nn r, w̃ = (w_n + μ|w_t|, w_t)."""
    s = r * wnn[:, None]
    proj = project_cone(s - np.column_stack([w[:, 0] + mu * np.abs(w[:, 1]), w[:, 1]]), mu)
    return np.hypot(*(s - proj).T)


def velocity_residual(v, cint, cflt, nc):
    """(Σ e_c², max e_c, closed contacts, largest Coulomb excess), as residual.velocity_residual."""
    if nc == 0:
        return 0.0, 0.0, 0, 0.0
    r = cflt[:nc, [RN, RT]]
    mu = cflt[:nc, MU]
    w = local_velocities(v, cint, cflt, nc)
    w[:, 0] += cflt[:nc, SHIFT]
    e = residual_velocities(r, w, mu, cflt[:nc, WNN])
    closed = r[:, 0] > 0.0
    cex = float(((np.abs(r[closed, 1]) - mu[closed] * r[closed, 0]) / r[closed, 0]).max(initial=0.0))
    # math.fsum: exactly rounded, so zeros (open contacts) added anywhere leave it to the bit
    # (numpy's pairwise sum regroups with the length)
    return math.fsum((e * e).tolist()), float(e.max()), int(closed.sum()), max(cex, 0.0)


def residual_rms(v, cint, cflt, nc):
    """e_rms [m/s] of velocity_residual (0 with no contact closed)."""
    s2, _, nclosed, _ = velocity_residual(v, cint, cflt, nc)
    return math.sqrt(s2 / nclosed) if nclosed else 0.0


def chebyshev_omegas(rho, n):
    """ω_s for s = 0 … n of Wang's Chebyshev semi-iteration (as chebyshev.chebyshev_omega): 1 up
    to CHEB_DELAY, 2/(2 − ρ²) at the next sweep, then 4/(4 − ρ² ω_{s−1})."""
    out = [1.0] * (n + 1)
    for s in range(CHEB_DELAY + 1, n + 1):
        out[s] = 2.0 / (2.0 - rho * rho) if s == CHEB_DELAY + 1 else 4.0 / (4.0 - rho * rho * out[s - 1])
    return out


def nlgs(v, invm, cint, cflt, nc, tol, min_iter, max_iter, error_tol, res_tol, relax, stats,
         rho=0.0):
    """Nonlinear Gauss–Seidel over the contacts in their order, at least min_iter and at most
    max_iter sweeps, until 'Quad' convergence (and, when error_tol > 0, natural_map_error ≤
    error_tol, and residual_rms ≤ res_tol [m/s] when res_tol > 0, at a sweep that is a multiple
    of ERROR_EVERY). Over the contacts active in a sweep (r_n > 0, N of them), ΔV the change of
    a contact's local velocity over the sweep and WR = W_αα r:

        QuadDV = √(Σ|ΔV|²/N) / (√(Σ|WR|²/N) · tol),  QuadDVR = √(Σ|ΔV|²|R|²/N) / (Σ WR·R/N · tol),
        MeanDVoR = |Σ R·ΔV| / (Σ WR·R · tol);        converged when all three are below 1
                                                     (or when no contact is active).

    Contact α solves ũ = W_αα r + b_α + (SHIFT_α, 0), with b_α = u_α − W_αα r_α read from the
    current body velocities and SHIFT the gap term of free_local_velocity.

    ρ > 0: after every sweep s > CHEB_DELAY that did not converge (and is not the last one), the
    Chebyshev semi-iteration x_s = ω_s (x̂_s − x_{s−2}) + x_{s−2} of the impulses, each then
    clipped into its cone, and of the body velocities (v is linear in r, so the same combination,
    plus what the clipping removed); ω from `chebyshev_omegas`, restarted (two plain sweeps, then
    ω from its start) when a sweep changed the impulses more than the one before (Σ|x̂_s −
    x_{s−1}|² grew), and not after CHEB_SWEEPS sweeps (as solve.nlgs).
    Writes RN, RT, UN, UT, STATUS and the stats; returns True when converged."""
    ha, hb = (x.tolist() for x in _jacobians(cflt, nc))
    a_of, b_of = cint[:nc, A].tolist(), cint[:nc, B].tolist()
    w = cflt[:nc, [WNN, WNT, WTT]].tolist()
    mu = cflt[:nc, MU].tolist()
    r = cflt[:nc, [RN, RT]].tolist()
    shift = cflt[:nc, SHIFT].tolist()
    vel = v.tolist()                 # body velocities, carry Σ M⁻¹ Hᵀ r
    im = invm.tolist()
    status = [OPEN] * nc

    def local_velocity(c):
        va, vb = vel[a_of[c]], vel[b_of[c]]
        return [sum(ha[c][i][k] * va[k] + hb[c][i][k] * vb[k] for k in range(3)) for i in (0, 1)]

    def push(c, dr):
        for body, hh in ((a_of[c], ha[c]), (b_of[c], hb[c])):
            for k in range(3):
                vel[body][k] += im[body][k] * (hh[0][k] * dr[0] + hh[1][k] * dr[1])

    u = [local_velocity(c) for c in range(nc)]

    def _accurate_now(vel_now, r_now):
        cf = cflt.copy()
        cf[:nc, RN] = [x[0] for x in r_now]
        cf[:nc, RT] = [x[1] for x in r_now]
        vn = np.array(vel_now)
        if error_tol > 0.0 and natural_map_error(vn, cint, cf, nc) > error_tol:
            return False
        return not (res_tol > 0.0 and residual_rms(vn, cint, cf, nc) > res_tol)

    it, converged = 0, nc == 0
    qdv = qdvr = mdvor = 0.0
    nact = 0
    omegas = chebyshev_omegas(rho, max_iter) if rho > 0.0 else None
    hist = []            # (x, v) after the last two sweeps: x_{s−1}, x_{s−2}
    k0, dprev = 0, math.inf   # the sweep ω counts from (a restart moves it), the last change
    while not converged and it < max_iter:
        it += 1
        sum_dv2 = sum_wr2 = sum_dv2r2 = sum_wrr = sum_rdv = 0.0
        nact = 0
        for c in range(nc):
            (wnn, wnt, wtt), r_old = w[c], r[c]
            u_now = local_velocity(c)
            bn = u_now[0] - (wnn * r_old[0] + wnt * r_old[1])
            bt = u_now[1] - (wnt * r_old[0] + wtt * r_old[1])
            rn, rt, status[c] = solve_local(wnn, wnt, wtt, mu[c], bn + shift[c], bt)
            if relax != 1.0:   # over-relaxed step from r_old, then the nearest point of the cone
                rn = max(0.0, r_old[0] + relax * (rn - r_old[0]))
                rt = float(np.clip(r_old[1] + relax * (rt - r_old[1]), -mu[c] * rn, mu[c] * rn))
            push(c, (rn - r_old[0], rt - r_old[1]))
            r[c] = [rn, rt]
            wr = (wnn * rn + wnt * rt, wnt * rn + wtt * rt)
            u_new = [wr[0] + bn, wr[1] + bt]
            dv = (u_new[0] - u[c][0], u_new[1] - u[c][1])
            u[c] = u_new
            if rn > 0.0:
                nact += 1
                dv2 = dv[0] ** 2 + dv[1] ** 2
                sum_dv2 += dv2
                sum_wr2 += wr[0] ** 2 + wr[1] ** 2
                sum_dv2r2 += dv2 * (rn ** 2 + rt ** 2)
                sum_wrr += wr[0] * rn + wr[1] * rt
                sum_rdv += rn * dv[0] + rt * dv[1]
        if nact == 0:
            qdv = qdvr = mdvor = 0.0
            converged = it >= min_iter
        else:
            quad_wr = math.sqrt(sum_wr2 / nact)
            mean_wrr = sum_wrr / nact
            qdv = math.sqrt(sum_dv2 / nact) / (quad_wr * tol) if quad_wr > 0.0 else 0.0
            qdvr = math.sqrt(sum_dv2r2 / nact) / (mean_wrr * tol) if mean_wrr > 0.0 else 0.0
            mdvor = abs(sum_rdv) / (sum_wrr * tol) if sum_wrr > 0.0 else 0.0
            converged = qdv < 1.0 and qdvr < 1.0 and mdvor < 1.0 and it >= min_iter
            if converged and (error_tol > 0.0 or res_tol > 0.0):
                converged = it % ERROR_EVERY == 0 and _accurate_now(vel, r)
        if omegas is not None and not converged and CHEB_DELAY - 1 <= it - k0 \
                and it < min(max_iter, CHEB_SWEEPS):
            omega = omegas[it - k0]
            x1 = hist[-1][0] if hist else [[0.0, 0.0]] * nc
            dsum = sum((r[c][0] - x1[c][0]) ** 2 + (r[c][1] - x1[c][1]) ** 2 for c in range(nc))
            if omega != 1.0:
                (x2, v2) = hist[-2]
                for b in range(len(vel)):
                    vel[b] = [omega * (vel[b][k] - v2[b][k]) + v2[b][k] for k in range(3)]
                for c in range(nc):
                    xn = omega * (r[c][0] - x2[c][0]) + x2[c][0]
                    xt = omega * (r[c][1] - x2[c][1]) + x2[c][1]
                    rn = xn if xn > 0.0 else 0.0
                    rt = min(mu[c] * rn, max(-mu[c] * rn, xt))
                    if rn != xn or rt != xt:
                        push(c, (rn - xn, rt - xt))
                    r[c] = [rn, rt]
                if dsum > dprev:      # the extrapolation overshot: two plain sweeps, ω anew
                    k0 = it + 2 - CHEB_DELAY
            dprev = dsum
            hist = (hist + [([list(x) for x in r], [list(x) for x in vel])])[-2:]

    v[:] = vel
    if nc:
        cflt[:nc, [RN, RT]] = r
        cflt[:nc, [UN, UT]] = u
        if it:
            cint[:nc, STATUS] = status
    stats[ST_ITER], stats[ST_CONV] = it, float(converged)
    stats[ST_QDV], stats[ST_QDVR], stats[ST_MDVOR] = qdv, qdvr, mdvor
    stats[ST_NACT] = nact
    return converged


# ----------------------------------------------------------------------------- bookkeeping
def store_impulses(cint, cflt, nc, nb, wkeys, wr):
    """Keep key(A, B, FID) → (r_n, r_t) of this step, sorted by key; returns their number."""
    keys = contact_key(cint[:nc, A], cint[:nc, B], cint[:nc, FID], nb)
    order = np.argsort(keys)
    wkeys[:nc] = keys[order]
    wr[:nc] = cflt[:nc, [RN, RT]][order]
    return nc


def contact_reactions(cint, cflt, nc, react):
    """react[i] = Σ of the contact impulses (x, y) on body i over the step [N·s]."""
    n = cflt[:nc, [NX, NY]]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    p = cflt[:nc, RN, None] * n + cflt[:nc, RT, None] * t      # impulse on B
    react[:] = 0.0
    np.add.at(react, cint[:nc, B], p)
    np.add.at(react, cint[:nc, A], -p)


# ----------------------------------------------------------------------------- the step
def step(q, v, invm, fext, kind, mat, voff, vbody, radius, wnorm, mutab, par,
         qm, vworld, cint, cflt, wkeys, wr, wcount, react, stats):
    """One Moreau–Jean step from t = par[P_T], as kernels.step; returns the number of contacts,
    or −n when the contact arrays (capacity) were too small for the n contacts (nothing is
    advanced then)."""
    h, theta, margin = par[P_H], par[P_THETA], par[P_MARGIN]
    predict_positions(q, v, h, theta, qm)
    transform_vertices(qm, kind, voff, vbody, vworld)
    nc = detect_contacts(qm, kind, voff, vworld, radius, wnorm, mat, mutab, margin, cint, cflt)
    if nc > cint.shape[0]:
        return -nc
    build_local_problem(qm, invm, cint, cflt, nc)
    fdrive = -drive_force(par[P_T] + theta * h, par[P_FMEAN], par[P_FAMP], par[P_OMEGA])
    free_velocity(v, invm, fext, h, int(par[P_DRIVEN]), fdrive)
    free_local_velocity(v, cint, cflt, nc, h, theta, par[P_BETA], par[P_SLOP])
    warm_start(v, invm, cint, cflt, nc, wkeys, wr, int(wcount[0]))
    if par[P_ANDERSON] > 0.0:
        from .reference_accel import anderson_nlgs   # it imports this module
        anderson_nlgs(v, invm, cint, cflt, nc, par[P_TOL], int(par[P_MINIT]), int(par[P_MAXIT]),
                      par[P_ETOL], par[P_RTOL] * G0 * h, par[P_RELAX], int(par[P_ANDERSON]),
                      stats)
    else:
        nlgs(v, invm, cint, cflt, nc, par[P_TOL], int(par[P_MINIT]), int(par[P_MAXIT]),
             par[P_ETOL], par[P_RTOL] * G0 * h, par[P_RELAX], stats, par[P_CHEB])
    stats[ST_ERROR] = natural_map_error(v, cint, cflt, nc)
    s2, emax, nclosed, cex = velocity_residual(v, cint, cflt, nc)
    stats[ST_RES] = math.sqrt(s2 / nclosed) / (G0 * h) if nclosed else 0.0
    stats[ST_RES_MAX], stats[ST_COULOMB] = emax, cex
    update_positions(qm, v, h, theta, q)
    wcount[0] = store_impulses(cint, cflt, nc, q.shape[0], wkeys, wr)
    contact_reactions(cint, cflt, nc, react)
    stats[ST_NC] = nc
    stats[ST_OVERLAP] = float((-cflt[:nc, GAP]).max(initial=0.0))
    par[P_T] += h
    return nc
