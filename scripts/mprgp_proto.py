"""MPRGP (Dostál's modified proportioning with reduced gradient projections) for the 2D
frictional problem, plain numpy on the assembled W: a second, convergent CPG variant (issue 12).

In 2D the Coulomb cone is polyhedral: y₁ = μ r_n + r_t ≥ 0, y₂ = μ r_n − r_t ≥ 0, so r = T y with
y ≥ 0 (r_n = (y₁ + y₂)/(2μ), r_t = (y₁ − y₂)/2; a frictionless contact keeps y₁ = r_n, y₂ ≡ 0),
and the convex subproblem of De Saxcé's fixed point, min ½ rᵀWr + (q + s)ᵀr over K, becomes a
bound-constrained QP in y with A = TᵀWT, b = Tᵀ(q + s). MPRGP on it: conjugate gradient steps on
the free set while they stay feasible, an expansion step (feasible half-step, then a projected
gradient step of length ᾱ = 1.9/‖A‖) when one would not, a proportioning step along the
chopped gradient when that dominates (Γ = 1). u = W r + q is carried along (W T p is formed for
A p anyway), so a CG step costs one W product (one scatter and one gather per contact, the
passes of one NLGS sweep); an expansion step costs a second. The shift s = μ|u_t| is updated
every `shift_every` steps and the conjugation restarted.
"""
import numpy as np

from incore.mechanics.problem import natural_map_error


class Cone2:
    def __init__(self, mu):
        self.mu = mu
        self.fric = mu > 0.0
        self.m = np.where(self.fric, mu, 1.0)
        self.fixed = np.zeros(2 * len(mu), bool)
        self.fixed[1::2] = ~self.fric          # y₂ of a frictionless contact is 0

    def r(self, y):
        y1, y2 = y[0::2], y[1::2]
        out = np.empty_like(y)
        out[0::2] = np.where(self.fric, (y1 + y2) / (2 * self.m), y1)
        out[1::2] = np.where(self.fric, (y1 - y2) / 2, 0.0)
        return out

    def rT(self, x):                           # Tᵀ x
        xn, xt = x[0::2], x[1::2]
        out = np.empty_like(x)
        out[0::2] = np.where(self.fric, xn / (2 * self.m) + xt / 2, xn)
        out[1::2] = np.where(self.fric, xn / (2 * self.m) - xt / 2, 0.0)
        return out

    def y(self, r):
        rn, rt = r[0::2], r[1::2]
        out = np.empty_like(r)
        out[0::2] = np.where(self.fric, self.mu * rn + rt, rn)
        out[1::2] = np.where(self.fric, self.mu * rn - rt, 0.0)
        return np.maximum(out, 0.0)


def lam_max(W, cone, n, iters=20):
    x = np.ones(n)
    x[cone.fixed] = 0.0
    lam = 1.0
    for _ in range(iters):
        ax = cone.rT(W @ cone.r(x))
        lam = np.linalg.norm(ax) / np.linalg.norm(x)
        x = ax / np.linalg.norm(ax)
    return 1.05 * lam


def mprgp(W, q, mu, r0, max_work, shift_every=10, gamma=1.0, lam=None, record=None, scaled=False):
    """Returns r and a list of (work in W products, natural-map error) after every step."""
    n = len(q)
    cone = ScaledCone2(mu, W) if scaled else Cone2(mu)
    lam = lam_max(W, cone, n) if lam is None else lam
    abar = 1.9 / lam
    qn = np.linalg.norm(q) + 1.0
    y = cone.y(r0)
    r = cone.r(y)
    u = W @ r + q
    work = 1
    s = np.zeros(n)
    hist = [] if record is None else record

    def grads(y, g):
        free = (y > 0.0) & ~cone.fixed
        phi = np.where(free, g, 0.0)
        beta = np.where(~free & ~cone.fixed, np.minimum(g, 0.0), 0.0)
        return phi, beta

    def new_shift():
        s[0::2] = mu * np.abs(u[1::2])

    new_shift()
    g = cone.rT(u + s)
    phi, beta = grads(y, g)
    p = phi.copy()
    since = 0
    while work < max_work:
        if beta @ beta <= gamma ** 2 * (phi @ phi):
            Wp = W @ cone.r(p)
            work += 1
            Ap = cone.rT(Wp)
            pAp = p @ Ap
            if not pAp > 0.0:
                break
            acg = (g @ p) / pAp
            neg = p > 0.0
            af = np.min(y[neg] / p[neg]) if neg.any() else np.inf
            if acg <= af:
                y = y - acg * p
                u = u - acg * Wp
                g = cone.rT(u + s)
                phi, beta = grads(y, g)
                p = phi - ((phi @ Ap) / pAp) * p
            else:
                y = np.maximum(y - af * p, 0.0)
                u = u - af * Wp
                g = cone.rT(u + s)
                phi, _ = grads(y, g)
                y = np.maximum(y - abar * phi, 0.0)
                y[cone.fixed] = 0.0
                u = W @ cone.r(y) + q
                work += 1
                g = cone.rT(u + s)
                phi, beta = grads(y, g)
                p = phi.copy()
        else:
            d = beta
            Wd = W @ cone.r(d)
            work += 1
            Ad = cone.rT(Wd)
            dAd = d @ Ad
            if not dAd > 0.0:
                break
            a = (g @ d) / dAd
            neg = d > 0.0
            if neg.any():
                a = min(a, np.min(y[neg] / d[neg]))
            y = np.maximum(y - a * d, 0.0)
            u = u - a * Wd
            g = cone.rT(u + s)
            phi, beta = grads(y, g)
            p = phi.copy()
        since += 1
        if since >= shift_every:
            since = 0
            new_shift()
            g = cone.rT(u + s)
            phi, beta = grads(y, g)
            p = phi.copy()
        r = cone.r(y)
        hist.append((work, natural_map_error(W, q, mu, r, qn)))
    return cone.r(y), hist


class ScaledCone2(Cone2):
    """Cone2 with y = D z, D = diag(A)^(-1/2) (Jacobi scaling keeps the bounds z ≥ 0)."""

    def __init__(self, mu, W):
        super().__init__(mu)
        self.dsc = np.ones(2 * len(mu))
        base = Cone2(mu)
        for k in range(2):
            e = np.zeros(2 * len(mu))
            e[k::2] = 1.0
            col = base.r(e)                          # T's k-th column of every contact
            # diag of TᵀWT, contact by contact: (Tₖ)ᵀ W_αα Tₖ from the block diagonal of W
            d = W.diagonal()
            off = np.asarray(W[np.arange(0, len(e), 2), np.arange(1, len(e), 2)]).ravel()
            cn, ct = col[0::2], col[1::2]
            a = d[0::2] * cn * cn + 2 * off * cn * ct + d[1::2] * ct * ct
            self.dsc[k::2] = np.where(a > 0.0, 1.0 / np.sqrt(np.where(a > 0.0, a, 1.0)), 1.0)

    def r(self, z):
        return super().r(self.dsc * z)

    def rT(self, x):
        return self.dsc * super().rT(x)

    def y(self, r):
        return super().y(r) / self.dsc
