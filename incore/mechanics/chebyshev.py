"""Chebyshev semi-iteration over NLGS's sweeps (Wang 2015, "A Chebyshev semi-iterative approach
for accelerating projective and position-based dynamics"): after sweep s, whose answer is x̂_s,

    x_s = ω_s (x̂_s − x_{s−2}) + x_{s−2},   ω_s = 1 (s ≤ CHEB_DELAY),  2/(2 − ρ²),  4/(4 − ρ² ω_{s−1}),

each impulse clipped back into its cone (r_n ≥ 0, |r_t| ≤ μ r_n), and the body velocities moved
with them (v = v_free + M⁻¹Hᵀ x is linear in x: the same combination of v̂_s and v_{s−2}, plus
M⁻¹Hᵀ of what the clipping removed). ρ is the spectral radius the sweeps are taken to have: for
a linear Gauss–Seidel iteration of that radius the error after s sweeps falls as the Chebyshev
polynomial does, ~ (ρ/(1 + √(1 − ρ²)))^s instead of ρ^s. NLGS is not linear where statuses
change, so the sequence restarts (two plain sweeps, then ω from its start) when a sweep changed
the impulses more than the one before it (Σ|x̂_s − x_{s−1}|² grew: the extrapolation overshot;
accelerated gradient methods restart their momentum on the same sign, O'Donoghue & Candès 2015),
and a step not converged after CHEB_SWEEPS sweeps goes on with plain sweeps (where many
statuses change the semi-iteration can cycle). The fixed point is NLGS's: where x̂_s = x_{s−1} =
x_{s−2} nothing moves, and nlgs returns a sweep's answer, never an extrapolated one.

Measured (docs/performance/chebyshev.md): ρ = 0.95 reaches in 80 sweeps what 200 plain sweeps
reach on the paper box, in 100 on the 950-grain box; ρ ≥ 0.97 diverges there.

The pass after a sweep works on compact arrays in the sweep table's order, not on the
contacts' rows (cflt: 200 bytes a contact, which in a big box stream from beyond L2 at every
sweep): `hat` holds the current iterate, which the sweep starts from and overwrites with its
answer x̂_s, and which the pass then overwrites with x_s; the pass reads the sweep table's
first line of a contact only where the clipping moves its bodies. The arithmetic and its order
are those of a pass over the rows: the same bits.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .impulse import entry, push_impulse
from .jit import kernel
from .layout import A, B, CHEB_DELAY, CHEB_SWEEPS, MU, T_CNA, T_CNB, T_CTA, T_CTB, T_NX, T_NY


@njit(cache=True)
def chebyshev_buffers(nc, nb, cflt, rho, perm=None):
    """(xh, mu, vh, state) for nlgs: xh (nc, 4) the last two iterates, two slots side by side
    (columns 2k, 2k+1 of slot k); mu (nc,) the friction coefficients; both in the sweep table's
    order (row p for contact perm[p], or contact order); vh (nb, 6) the bodies' velocities of
    both slots (columns 3k … 3k+2); all three empty unless ρ > 0; state = [ω, the sweep the
    sequence counts from, the last sweep's change, the slot of x_{s−1} (the other holds
    x_{s−2})]. The current iterate is the sweeps' hat (impulse.iterate_buffers)."""
    on = rho > 0.0
    n, m = (nc, nb) if on else (0, 0)
    state = np.array([1.0, 0.0, np.inf, 0.0])
    mu = np.empty(n)
    for p in range(n):
        mu[p] = cflt[entry(perm, p), MU]
    return np.zeros((n, 4)), mu, np.zeros((m, 6)), state


@kernel
def chebyshev_omega(it, rho, omega):
    """ω of sweep `it` in Wang's Chebyshev semi-iteration (2015) with spectral radius ρ, from the
    previous sweep's ω: 1 up to sweep CHEB_DELAY, 2/(2 − ρ²) at the next, then 4/(4 − ρ² ω)
    (it tends to 2/(1 + √(1 − ρ²)), 1.52 at ρ = 0.95)."""
    if it <= CHEB_DELAY:
        return 1.0
    if it == CHEB_DELAY + 1:
        return 2.0 / (2.0 - rho * rho)
    return 4.0 / (4.0 - rho * rho * omega)


@kernel
def chebyshev_record(v, hat, nc, xh, vh, a, row=None):
    """The sweep's answer (hat) and the velocities into slot 1 − a, over x_{s−2} (slot a holds
    x_{s−1}); returns Σ|x̂_s − x_{s−1}|² (the sweep's change of the impulses, the restart test),
    summed in contact order (contact c at row[c] of the table's order, or at c)."""
    b = 1 - a
    dsum = 0.0
    for c in range(nc):
        p = entry(row, c)
        hn = hat[p, 0]
        ht = hat[p, 1]
        dn = hn - xh[p, 2 * a]
        dt = ht - xh[p, 2 * a + 1]
        dsum += dn * dn + dt * dt
        xh[p, 2 * b] = hn
        xh[p, 2 * b + 1] = ht
    record_velocities(v, vh, b)
    return dsum


@kernel
def extrapolate_range(v, invm, tab, ab, lo, hi, omega, hat, xh, mu, b, skip_fixed_a):
    """The pass (chebyshev_extrapolate) over the sweep table's rows lo … hi − 1 (the coloured
    order's groups, or all): each x = ω (x̂_s − x_{s−2}) + x_{s−2} (x_{s−2} in slot b), clipped
    into its cone, what the clipping removed pushed into its bodies (from the table's first line
    and ab, as the sweep reads them; skip_fixed_a: impulse.push_impulse's), x into slot b and
    hat. (One call per range: numba's calls pass arrays with reference counts, which per
    contact cost ten times the arithmetic.)"""
    for p in range(lo, hi):
        q = np.uint64(p)
        hn = hat[q, 0]
        ht = hat[q, 1]
        pn = xh[q, 2 * b]
        pt = xh[q, 2 * b + 1]
        xn = omega * (hn - pn) + pn
        xt = omega * (ht - pt) + pt
        rn = xn if xn > 0.0 else 0.0
        lim = mu[q] * rn
        rt = min(lim, max(-lim, xt))
        if rn != xn or rt != xt:
            push_impulse(v, invm, np.uint64(ab[q, A]), np.uint64(ab[q, B]), tab[q, T_NX],
                         tab[q, T_NY], tab[q, T_CNA], tab[q, T_CTA], tab[q, T_CNB],
                         tab[q, T_CTB], rn - xn, rt - xt, skip_fixed_a)
        xh[q, 2 * b] = rn
        xh[q, 2 * b + 1] = rt
        hat[q, 0] = rn
        hat[q, 1] = rt


@kernel
def combine_velocities(v, vh, order, lo, hi, omega, b):
    """Bodies lo … hi − 1, or order[lo … hi − 1], moved with the impulses: v = ω (v̂_s − v_{s−2})
    + v_{s−2} (v_{s−2} in slot b)."""
    for j in range(lo, hi):
        i = entry(order, j)
        for k in range(3):
            p = vh[i, 3 * b + k]
            v[i, k] = omega * (v[i, k] - p) + p


@kernel
def record_velocities(v, vh, b):
    """The bodies' velocities into slot b."""
    for i in range(v.shape[0]):
        for k in range(3):
            vh[i, 3 * b + k] = v[i, k]


@kernel
def chebyshev_extrapolate(v, invm, tab, ab, nc, omega, hat, xh, mu, vh, a):
    """After a sweep: x_s = ω (x̂_s − x_{s−2}) + x_{s−2} over the impulses (x̂_s the sweep's
    answer, in hat; x_{s−2} in slot 1 − a, x_{s−1} in slot a), each clipped back into its
    cone (r_n ≥ 0, |r_t| ≤ μ r_n), and the bodies' velocities moved to match (v = v_free + M⁻¹Hᵀ
    x, linear in x: the same combination of v̂_s and v_{s−2}, plus M⁻¹Hᵀ of what the clipping
    removed, which alone reads the table's first line); x_s then takes hat, where the next
    sweep starts from, and with its velocities slot 1 − a. The sweep's change Σ|x̂_s − x_{s−1}|²
    (the restart test) comes from the sweep itself (solve.sweep_range's change). (The coloured
    order has its own pass, by strips on threads: coloured.chebyshev_extrapolate_coloured.)

    The fixed point is NLGS's: where x̂_s = x_{s−1} = x_{s−2} nothing moves."""
    b = 1 - a
    combine_velocities(v, vh, None, 0, v.shape[0], omega, b)
    extrapolate_range(v, invm, tab, ab, 0, nc, omega, hat, xh, mu, b, False)
    record_velocities(v, vh, b)


@kernel
def chebyshev_next(it, rho, max_iter, state):
    """ω for the pass after sweep `it` (module docstring), 0 for no pass: nothing before sweep
    CHEB_DELAY − 1 (counted from the last restart), past CHEB_SWEEPS or at the last sweep (nlgs
    then returns a sweep's answer, hat, matching v); 1 records the iterate (the next two)."""
    j = it - int(state[1])
    if not rho > 0.0 or j < CHEB_DELAY - 1 or it >= min(max_iter, CHEB_SWEEPS):
        return 0.0
    omega = chebyshev_omega(j, rho, state[0])
    state[0] = omega
    return omega


@kernel
def chebyshev_done(it, omega, dsum, state):
    """After the pass of ω with the change dsum: a restart when an extrapolation's change grew,
    and the slots swapped."""
    if omega != 1.0 and dsum > state[2]:
        state[1] = it + 2 - CHEB_DELAY
    state[2] = dsum
    state[3] = 1 - state[3]


@kernel
def chebyshev_after_sweep(v, invm, tab, ab, nc, it, omega, change, hat, xh, mu, vh, state):
    """What follows sweep `it` of nlgs when it did not converge (module docstring), with ω =
    chebyshev_next of the sweep (called before it, so that the sweep knows whether to sum its
    change) and the sweep's change: the iterate recorded, or extrapolated (restarting on
    growth), or nothing (ω = 0)."""
    if omega == 0.0:
        return
    a = int(state[3])
    if omega == 1.0:
        change = chebyshev_record(v, hat, nc, xh, vh, a)
    else:
        chebyshev_extrapolate(v, invm, tab, ab, nc, omega, hat, xh, mu, vh, a)
    chebyshev_done(it, omega, change, state)
