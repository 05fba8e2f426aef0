"""A deterministic sparse LDU and a nested-dissection order of the bodies, as measured for the
direct corrections (docs/performance/direct-correction.md); not used by the package.

    python scripts/direct_factor.py PROBLEMS.npz IDX

times the order, the factorization and a solve on the body-velocity matrix of one captured
problem (scripts/cpg_capture.py), beside one NLGS sweep.

## LDU
Sparse LDU factorization of a matrix with a symmetric nonzero pattern: A = L D U.

The Newton correction solves K Δv = b with K = M + Σ_c (1/α_c) D_cᵀ h_c over the
bodies' velocities: the pattern is symmetric (a contact couples its two bodies both ways), the
values are not when a contact slides (D_c = h_n − s μ h_t, h_c = h_n: Coulomb's law is not
associated). It is factorized without pivoting, in the order a fill-reducing permutation gives:
fine where the stick terms dominate, but a sliding contact whose normal is nearly perpendicular to
a degree of freedom makes K's diagonal negative there (seen on the 950-grain box), and `factor`
then stops at the first pivot that is not positive.

Algorithm: QDLDL's up-looking LDLᵀ (Stellato, Banjac, Goulart et al., the OSQP project: a row of
L per step, found by a sparse triangular solve along the elimination tree), carried over to
unequal upper and lower values: at step k

    L₁₁ z = A[:k, k]        (the column above the diagonal)   U[:k, k] = z / d
    U₁₁ᵀ y = A[k, :k]ᵀ      (the row left of the diagonal)     L[k, :k] = y / d
    d_k = A[k, k] − Σ_j y_j z_j / d_j

with both triangular solves on the same pattern (the reach of row k in the elimination tree).
L is unit lower triangular, stored by columns (Lp, Li, Lx); U is unit upper triangular and has L's
pattern transposed, so it is stored in the same slots (Ux[j] is U[i, Li[j]] for the slot j of
L's column i). With equal upper and lower values U = Lᵀ bit for bit.

Every sum runs in an order fixed by the pattern alone (no BLAS, no supernodes, no fastmath), so
the factors and solutions are the same bits on every machine. The matrix comes as its upper
triangle in compressed columns (Ap, Ai; rows ≤ column, the diagonal included) with two value
arrays: AU[p] = A[Ai[p], j] and AL[p] = A[j, Ai[p]] for the slot p of column j.

## The order
The bodies' graph and its elimination order: the symbolic half of the direct correction.

The Newton correction factorizes a matrix over the velocities of the mobile bodies
(a grain, or a wall with a free degree of freedom), three unknowns each (x, y, θ), with a 3×3
block wherever two bodies share a detected contact. Its fill is set by the order the bodies are
eliminated in. A packing is a planar, roughly uniform graph, for which geometric nested
dissection is the classical good order (George 1973; fill O(n log n), work O(n^1.5)):

    order(S): if S is small, its bodies in place; else cut S at the median of its longer extent,
              the separator is the near half's bodies with a neighbour across the cut, and the
              order is  order(near half − separator), order(far half), separator

(a one-sided vertex separator). Bodies that touch very many others (a wall with a free degree of
freedom touches a whole column of grains) go last, after every grain. Only comparisons of
coordinates and integer work: the same order on every machine.

`body_pattern` then lays out the matrix's upper triangle in compressed columns at the dof level
(body k in the order holds dofs 3k, 3k+1, 3k+2) and returns, for every body, where its blocks
start, so that a contact's 6×6 contribution is added in O(1) per entry.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def etree(n, Ap, Ai, parent, lnz, work):
    """Elimination tree (parent[i], −1 at a root) and the count of L's entries below the
    diagonal in every column (lnz), from the upper triangle's pattern; returns the total, or −1
    when an entry lies below the diagonal."""
    for i in range(n):
        work[i] = -1
        lnz[i] = 0
        parent[i] = -1
    for j in range(n):
        work[j] = j
        for p in range(Ap[j], Ap[j + 1]):
            i = Ai[p]
            if i > j:
                return -1
            while work[i] != j:
                if parent[i] == -1:
                    parent[i] = j
                lnz[i] += 1
                work[i] = j
                i = parent[i]
    total = 0
    for i in range(n):
        total += lnz[i]
    return total


@njit(cache=True)
def factor(n, Ap, Ai, AU, AL, parent, lnz, Lp, Li, Lx, Ux, D, iwork, fwork):
    """Numeric LDU of the matrix (Ap, Ai, AU, AL) with the symbolic data of `etree`; Lp (n+1),
    Li, Lx, Ux (Σ lnz), D (n) are written. iwork: 3n ints, fwork: 2n floats. Returns the number
    of the first pivot that is not a positive number, or −1 when every pivot is positive."""
    mark = iwork[:n]
    reach = iwork[n:2 * n]
    stack = iwork[2 * n:3 * n]
    nextslot = np.empty(n, np.int64)
    z = fwork[:n]
    y = fwork[n:2 * n]
    Lp[0] = 0
    for i in range(n):
        Lp[i + 1] = Lp[i] + lnz[i]
        nextslot[i] = Lp[i]
        mark[i] = -1
        z[i] = 0.0
        y[i] = 0.0
        D[i] = 0.0
    for k in range(n):
        nreach = 0
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            if i == k:
                D[k] = AU[p]
                continue
            z[i] = AU[p]
            y[i] = AL[p]
            # the path from i up the tree to the first node already in the reach
            top = 0
            while i != -1 and i < k and mark[i] != k:
                mark[i] = k
                stack[top] = i
                top += 1
                i = parent[i]
            while top > 0:                    # pushed in reverse: the reach ends topological
                top -= 1
                reach[nreach] = stack[top]
                nreach += 1
        dk = D[k]
        for r in range(nreach - 1, -1, -1):
            c = reach[r]
            zc = z[c]
            yc = y[c]
            end = nextslot[c]
            for j in range(Lp[c], end):
                z[Li[j]] -= Lx[j] * zc
                y[Li[j]] -= Ux[j] * yc
            lkc = yc / D[c]
            Li[end] = k
            Lx[end] = lkc
            Ux[end] = zc / D[c]
            dk -= lkc * zc
            nextslot[c] = end + 1
            z[c] = 0.0
            y[c] = 0.0
        D[k] = dk
        if not dk > 0.0:
            return k
    return -1


@njit(cache=True)
def solve_ldu(n, Lp, Li, Lx, Ux, D, x):
    """x ← (L D U)⁻¹ x in place."""
    for i in range(n):
        xi = x[i]
        for j in range(Lp[i], Lp[i + 1]):
            x[Li[j]] -= Lx[j] * xi
    for i in range(n):
        x[i] /= D[i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for j in range(Lp[i], Lp[i + 1]):
            s -= Ux[j] * x[Li[j]]
        x[i] = s

LEAF = 8             # sets of at most this many bodies are not cut further
HUB_DEGREE = 16      # a body with more neighbours than this is eliminated last


@njit(cache=True)
def mobile_bodies(invm, mob):
    """mob[i] = running index of body i among the bodies with a free dof, −1 for the others;
    returns their number."""
    n = 0
    for i in range(invm.shape[0]):
        if invm[i, 0] > 0.0 or invm[i, 1] > 0.0 or invm[i, 2] > 0.0:
            mob[i] = n
            n += 1
        else:
            mob[i] = -1
    return n


@njit(cache=True)
def body_graph(cint, nc, mob, nm):
    """Adjacency of the mobile bodies (CSR: xadj, adj, sorted, no duplicates, no self loops)
    from the contacts' body pairs."""
    A = 0
    B = 1
    deg = np.zeros(nm + 1, np.int64)
    for c in range(nc):
        a = mob[cint[c, A]]
        b = mob[cint[c, B]]
        if a >= 0 and b >= 0 and a != b:
            deg[a + 1] += 1
            deg[b + 1] += 1
    for i in range(nm):
        deg[i + 1] += deg[i]
    raw = np.empty(deg[nm], np.int64)
    fill = deg[:nm].copy()
    for c in range(nc):
        a = mob[cint[c, A]]
        b = mob[cint[c, B]]
        if a >= 0 and b >= 0 and a != b:
            raw[fill[a]] = b
            fill[a] += 1
            raw[fill[b]] = a
            fill[b] += 1
    xadj = np.zeros(nm + 1, np.int64)
    adj = np.empty(deg[nm], np.int64)
    n = 0
    for i in range(nm):
        seg = np.sort(raw[deg[i]:deg[i + 1]])
        last = -1
        for j in seg:
            if j != last:
                adj[n] = j
                n += 1
                last = j
        xadj[i + 1] = n
    return xadj, adj[:n]


@njit(cache=True)
def nested_dissection(xy, xadj, adj):
    """perm[k] = the mobile body eliminated k-th (nested dissection on the coordinates xy)."""
    nm = xy.shape[0]
    perm = np.empty(nm, np.int64)
    side = np.zeros(nm, np.int64)          # scratch: 1 near half, 2 far half, 0 elsewhere
    hubs = np.empty(nm, np.int64)
    nh = 0
    work = np.empty(nm, np.int64)
    nw = 0
    for i in range(nm):
        if xadj[i + 1] - xadj[i] > HUB_DEGREE:
            hubs[nh] = i
            nh += 1
        else:
            work[nw] = i
            nw += 1
    # explicit stack of (lo, hi, out): sort work[lo:hi] into perm[out:out + hi − lo]
    stack = np.empty((2 * nm + 8, 3), np.int64)
    top = 0
    stack[0, 0], stack[0, 1], stack[0, 2] = 0, nw, 0
    top = 1
    buf = np.empty(nm, np.int64)
    while top > 0:
        top -= 1
        lo, hi, out = stack[top, 0], stack[top, 1], stack[top, 2]
        m = hi - lo
        if m <= LEAF:
            for k in range(m):
                perm[out + k] = work[lo + k]
            continue
        xmin = np.inf
        xmax = -np.inf
        ymin = np.inf
        ymax = -np.inf
        for k in range(lo, hi):
            i = work[k]
            xmin = min(xmin, xy[i, 0])
            xmax = max(xmax, xy[i, 0])
            ymin = min(ymin, xy[i, 1])
            ymax = max(ymax, xy[i, 1])
        axis = 0 if xmax - xmin >= ymax - ymin else 1
        key = np.empty(m)
        for k in range(m):
            key[k] = xy[work[lo + k], axis]
        o = np.argsort(key, kind="mergesort")
        for k in range(m):
            buf[k] = work[lo + o[k]]
        half = m // 2
        for k in range(m):
            side[buf[k]] = 1 if k < half else 2
        # separator: near-half bodies with a neighbour in the far half
        nnear = 0
        nsep = 0
        sep = np.empty(half, np.int64)
        for k in range(half):
            i = buf[k]
            cut = False
            for p in range(xadj[i], xadj[i + 1]):
                if side[adj[p]] == 2:
                    cut = True
                    break
            if cut:
                sep[nsep] = i
                nsep += 1
            else:
                work[lo + nnear] = i
                nnear += 1
        nfar = m - half
        for k in range(nfar):
            work[lo + nnear + k] = buf[half + k]
        for k in range(m):
            side[buf[k]] = 0
        # the separator last, then the two halves in their own slots
        for k in range(nsep):
            perm[out + nnear + nfar + k] = sep[k]
        stack[top, 0], stack[top, 1], stack[top, 2] = lo + nnear, lo + nnear + nfar, out + nnear
        top += 1
        stack[top, 0], stack[top, 1], stack[top, 2] = lo, lo + nnear, out
        top += 1
    for k in range(nh):
        perm[nw + k] = hubs[k]
    return perm


@njit(cache=True)
def body_pattern(xadj, adj, perm):
    """The upper triangle at the dof level in compressed columns for the body order perm.

    Returns (pos, Ap, Ai, nbr_off, nbr): pos[i] the place of mobile body i in the order; the
    dofs of the body at place k are 3k + (0, 1, 2); column 3k + d holds, in this order, the
    3 dofs of each neighbour at an earlier place (nbr[nbr_off[k]:nbr_off[k+1]], sorted by place)
    and the dofs 3k … 3k + d of the body itself."""
    nm = perm.shape[0]
    pos = np.empty(nm, np.int64)
    for k in range(nm):
        pos[perm[k]] = k
    nbr_off = np.zeros(nm + 1, np.int64)
    for k in range(nm):
        i = perm[k]
        cnt = 0
        for p in range(xadj[i], xadj[i + 1]):
            if pos[adj[p]] < k:
                cnt += 1
        nbr_off[k + 1] = nbr_off[k] + cnt
    nbr = np.empty(nbr_off[nm], np.int64)
    for k in range(nm):
        i = perm[k]
        n = nbr_off[k]
        for p in range(xadj[i], xadj[i + 1]):
            if pos[adj[p]] < k:
                nbr[n] = pos[adj[p]]
                n += 1
        nbr[nbr_off[k]:nbr_off[k + 1]] = np.sort(nbr[nbr_off[k]:nbr_off[k + 1]])
    n = 3 * nm
    Ap = np.zeros(n + 1, np.int64)
    for k in range(nm):
        nn = nbr_off[k + 1] - nbr_off[k]
        for d in range(3):
            Ap[3 * k + d + 1] = Ap[3 * k + d] + 3 * nn + d + 1
    Ai = np.empty(Ap[n], np.int64)
    for k in range(nm):
        for d in range(3):
            s = Ap[3 * k + d]
            for q in range(nbr_off[k], nbr_off[k + 1]):
                for e in range(3):
                    Ai[s] = 3 * nbr[q] + e
                    s += 1
            for e in range(d + 1):
                Ai[s] = 3 * k + e
                s += 1
    return pos, Ap, Ai, nbr_off, nbr


@njit(cache=True)
def block_slot(Ap, nbr_off, nbr, p, q, d):
    """Slot of the entry (3p, 3q + d) of the upper triangle, p ≤ q places (the entries
    (3p + e, 3q + d) follow it for e = 0, 1, 2 when p < q; for p = q, e ≤ d)."""
    s = Ap[3 * q + d]
    if p == q:
        return s + 3 * (nbr_off[q + 1] - nbr_off[q])
    lo = nbr_off[q]
    hi = nbr_off[q + 1]
    while lo < hi:                 # binary search of p among q's earlier neighbours
        mid = (lo + hi) // 2
        if nbr[mid] < p:
            lo = mid + 1
        else:
            hi = mid
    return s + 3 * (lo - nbr_off[q])


def _time(fn, *a, repeats=7):
    import time
    fn(*a)
    ts = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn(*a)
        ts.append(time.process_time() - t0)
    return float(np.median(ts))


def main(path, idx):
    from incore.mechanics import layout as L, solve
    z = np.load(path)
    invm, cint, cflt, v = z["invm"], z[f"cint_{idx}"], z[f"cflt_{idx}"], z[f"v_{idx}"].copy()
    nb, nc = invm.shape[0], cint.shape[0]
    mob = np.empty(nb, np.int64)
    nm = mobile_bodies(invm, mob)
    xadj, adj = body_graph(cint, nc, mob, nm)
    xy = np.zeros((nm, 2))             # a body's place: the mean of its contact points
    cnt = np.zeros(nm)
    for c in range(nc):
        for b in cint[c, :2]:
            if mob[b] >= 0:
                xy[mob[b]] += cflt[c, [L.PX, L.PY]]
                cnt[mob[b]] += 1
    xy /= np.maximum(cnt, 1)[:, None]
    t_order = _time(nested_dissection, xy, xadj, adj)
    perm = nested_dissection(xy, xadj, adj)
    pos, Ap, Ai, _, _ = body_pattern(xadj, adj, perm)
    n = 3 * nm
    parent, lnz = np.empty(n, np.int64), np.empty(n, np.int64)
    total = etree(n, Ap, Ai, parent, lnz, np.empty(3 * n, np.int64))
    rng = np.random.default_rng(0)     # values on the pattern: a diagonally dominant matrix
    cols = np.repeat(np.arange(n), np.diff(Ap))
    AU = np.where(Ai == cols, 50.0, 0.1 * rng.normal(size=Ap[n]))
    AL = np.where(Ai == cols, 50.0, 0.1 * rng.normal(size=Ap[n]))
    Lp, Li = np.empty(n + 1, np.int64), np.empty(total, np.int64)
    Lx, Ux, D = np.empty(total), np.empty(total), np.empty(n)
    args = (n, Ap, Ai, AU, AL, parent, lnz, Lp, Li, Lx, Ux, D, np.empty(3 * n, np.int64),
            np.empty(2 * n))
    t_factor = _time(factor, *args)
    assert factor(*args) == -1
    t_solve = _time(solve_ldu, n, Lp, Li, Lx, Ux, D, rng.normal(size=n))
    from incore.mechanics import impulse
    cf = cflt.copy()                   # the sweep as nlgs runs it: on its table and iterate
    tab, (hat, uh, st) = impulse.sweep_table(cf, nc), impulse.iterate_buffers(v, cint, cf, nc)
    t_sweep = _time(solve.sweep_range, v, invm, st, tab, cint, 0, nc, 1.0, False, hat, uh, False)
    print(f"{nc} contacts, {n} dofs, {total} entries of L: order {1e3 * t_order:.2f} ms, "
          f"factorization {1e3 * t_factor:.2f} ms, solve {1e3 * t_solve:.3f} ms, one NLGS sweep "
          f"{1e3 * t_sweep:.3f} ms (CPU; load {open('/proc/loadavg').read().split()[0]})")


if __name__ == "__main__":
    import sys
    main(sys.argv[1], int(sys.argv[2]))
