"""The local problem of the last step as matrices: H, W = H M⁻¹ Hᵀ (scipy.sparse), q, μ, and
the step's answer (r, u), assembled from a Simulation's flat arrays after `step()`.

For nc contacts (rows of sim.cint/cflt[:sim.nc]) the unknowns are ordered per contact, normal
component first: r = (r_n¹, r_t¹, r_n², r_t², …) [N·s], u likewise [m/s], and

    u = W r + q,   W = H M⁻¹ Hᵀ (2nc × 2nc, 1/kg),   q = Hᵀ v_free + (SHIFT, 0)   (QN, QT)

with H (2nc × 3nb, bodies' dofs x, y, θ in order) the rows of solve.local_velocity: for body B
(+) and A (−), n·v + (r×n) ω and t·v + (r×t) ω, t = (−n_y, n_x), the lever-arm cross products
CNA, CTA, CNB, CTB of build_local_problem; M⁻¹ = sim.invm (0 on fixed dofs, which drop out).
After the step r = (RN, RT) and u is read from the final body velocities, u = H v + (SHIFT, 0),
which equals W r + q to round-off (NLGS pushes M⁻¹ Hᵀ Δr into v at every local solve).

The diagonal 2×2 blocks of the assembled W must equal the kernels' per-contact blocks
(WNN, WNT, WTT): `local_problem` checks it and raises ProblemError otherwise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .layout import A, B, CNA, CNB, CTA, CTB, MU, NX, NY, QN, QT, RN, RT, SHIFT, STATUS, WNN, WNT, WTT

BLOCK_RTOL = 1e-10      # relative agreement of W's diagonal blocks with the kernels' blocks


class ProblemError(RuntimeError):
    """The assembled problem disagrees with what the kernels solved."""


@dataclass
class LocalProblem:
    """One step's frictional contact problem (FCLIB's local problem, spacedim 2) and its answer."""
    W: sp.csc_matrix        # (2nc, 2nc) 1/kg, symmetric positive semi-definite
    q: np.ndarray           # (2nc,) m/s, per contact (normal, tangential)
    mu: np.ndarray          # (nc,)
    r: np.ndarray           # (2nc,) N·s, incore's answer
    u: np.ndarray           # (2nc,) m/s, H v⁺ + (SHIFT, 0) = W r + q
    a: np.ndarray           # (nc,) body A of each contact (the wall for grain–wall contacts)
    b: np.ndarray           # (nc,) body B
    status: np.ndarray      # (nc,) incore's status (layout.OPEN, STICK, SLIDE)
    n_grains: int           # bodies ≥ n_grains are walls
    H: sp.csr_matrix        # (2nc, 3nb)

    @property
    def nc(self) -> int:
        return len(self.mu)


def jacobian(cint, cflt, nc, nb) -> sp.csr_matrix:
    """H (2nc × 3nb): u = H v, rows 2c (normal) and 2c+1 (tangential) of contact c."""
    ci, cf = cint[:nc], cflt[:nc]
    nx, ny = cf[:, NX], cf[:, NY]
    tx, ty = -ny, nx
    rows, cols, vals = [], [], []
    for body, sign, cn, ct in ((ci[:, B], 1.0, cf[:, CNB], cf[:, CTB]),
                               (ci[:, A], -1.0, cf[:, CNA], cf[:, CTA])):
        for row_off, (ex, ey, cross) in enumerate(((nx, ny, cn), (tx, ty, ct))):
            for dof, val in enumerate((ex, ey, cross)):
                rows.append(2 * np.arange(nc) + row_off)
                cols.append(3 * body + dof)
                vals.append(sign * val)
    H = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(2 * nc, 3 * nb)).tocsr()
    H.sum_duplicates()
    return H


def delassus(H: sp.csr_matrix, invm: np.ndarray) -> sp.csc_matrix:
    """W = H M⁻¹ Hᵀ over the free dofs, exactly symmetric, sorted CSC, no stored zeros."""
    m = np.asarray(invm, float).ravel()
    free = np.flatnonzero(m > 0.0)
    Hf = H[:, free]
    W = (Hf @ sp.diags(m[free]) @ Hf.T).tocsc()
    W = (0.5 * (W + W.T)).tocsc()    # a + b == b + a: symmetric to the last bit
    W.eliminate_zeros()
    W.sort_indices()
    return W


def check_blocks(W, cflt, nc):
    """ProblemError unless W's diagonal 2×2 blocks are the kernels' (WNN, WNT, WTT)."""
    d = W.diagonal()
    off = np.asarray(W[np.arange(0, 2 * nc, 2), np.arange(1, 2 * nc, 2)]).ravel() if nc else d[:0]
    mine = np.column_stack([d[0::2], off, d[1::2]])
    theirs = cflt[:nc][:, [WNN, WNT, WTT]]
    scale = np.abs(theirs[:, [0, 2]]).max(axis=1, keepdims=True)
    bad = np.abs(mine - theirs) > BLOCK_RTOL * scale
    if bad.any():
        c = int(np.flatnonzero(bad.any(axis=1))[0])
        raise ProblemError(f"W's diagonal block of contact {c} {mine[c]} differs from the "
                           f"kernels' (WNN, WNT, WTT) = {theirs[c]}")


def interleave(n, t):
    """(n¹, t¹, n², t², …) from the per-contact columns."""
    out = np.empty(2 * len(n))
    out[0::2], out[1::2] = n, t
    return out


def local_problem(sim) -> LocalProblem:
    """The local problem the last step solved, and its answer, from a Simulation after step()."""
    nc, nb = sim.nc, sim.q.shape[0]
    cint, cflt = sim.cint[:nc], sim.cflt[:nc]
    H = jacobian(cint, cflt, nc, nb)
    W = delassus(H, sim.invm)
    check_blocks(W, cflt, nc)
    u = H @ sim.v.ravel()
    u[0::2] += cflt[:, SHIFT]
    return LocalProblem(W=W, q=interleave(cflt[:, QN], cflt[:, QT]), mu=cflt[:, MU].copy(),
                        r=interleave(cflt[:, RN], cflt[:, RT]), u=u, a=cint[:, A].copy(),
                        b=cint[:, B].copy(), status=cint[:, STATUS].copy(),
                        n_grains=int(sim.n_grains), H=H)


def natural_map_error(W, q, mu, r, norm=None):
    """Siconos's fc2d residual of (W, q, μ; r) with W: ‖r − proj_K(r − w̃)‖ / norm, w = W r + q,
    w̃ = (w_n + μ|w_t|, w_t); norm = ‖q‖ + 1 by default (as residual.natural_map_error)."""
    w = W @ r + q
    rn, rt, wn, wt = r[0::2], r[1::2], w[0::2], w[1::2]
    xn = rn - (wn + mu * np.abs(wt))
    xt = rt - wt
    at = np.abs(xt)
    apex = mu * at <= -xn
    edge = ~apex & (at > mu * xn)
    pn = np.where(apex, 0.0, np.where(edge, (mu * at + xn) / (mu * mu + 1.0), xn))
    pt = np.where(apex, 0.0, np.where(edge, mu * pn * np.sign(xt), xt))
    err = np.sqrt(((rn - pn) ** 2 + (rt - pt) ** 2).sum())
    return float(err / (np.linalg.norm(q) + 1.0 if norm is None else norm))


def residual_velocities(W, q, mu, r) -> np.ndarray:
    """e_c [m/s] of every contact (residual.velocity_residual) from the assembled problem: the
    natural-map residual with ρ_c = 1/W_nn of the contact, over ρ_c."""
    from .reference import residual_velocities as per_contact
    w = (W @ r + q).reshape(-1, 2)
    return per_contact(np.asarray(r, float).reshape(-1, 2), w, np.asarray(mu, float),
                       np.asarray(W.diagonal(), float)[0::2])


def res_measure(W, q, mu, r, h) -> float:
    """The step's accuracy measure (layout.ST_RES) of an answer r: e_rms over the closed
    contacts / (G0 h)."""
    from .layout import G0
    e = residual_velocities(W, q, mu, r)
    closed = int((np.asarray(r)[0::2] > 0).sum())
    return float(np.sqrt((e * e).sum() / closed) / (G0 * h)) if closed else 0.0
