"""Column layout of the flat arrays shared by the numba kernels and the numpy reference.

Bodies (grains first, then walls), indexed by integers into arrays of shape (nb, 3) whose
columns are the degrees of freedom x, y, θ:

    q     (nb, 3)  position of the centre of mass [m, m, rad]; for a wall, a point on its face
    v     (nb, 3)  velocity [m/s, m/s, rad/s]
    invm  (nb, 3)  inverse mass per degree of freedom [1/kg, 1/kg, 1/(kg·m²)]; 0 = not free
                   (fixed, or moved at an imposed velocity that the contacts cannot change)
    fext  (nb, 3)  constant external force [N, N, N·m] (gravity)

Shapes:
    kind   (nb,)    GRAIN (convex polygon) or WALL (half-plane)
    voff   (nb+1,)  grain i's body-frame vertices are vbody[voff[i]:voff[i+1]] (CCW)
    vbody  (nv, 2)  body-frame vertices [m]; walls have none
    radius (nb,)    bounding radius about the centre of mass [m] (0 for walls)
    wnorm  (nb, 2)  a wall's inward unit normal (pointing into the box), world frame: walls
                    translate but never rotate (their θ is always fixed)
    mat    (nb,)    material index into the friction table mu (nmat, nmat)

Contacts, capacity C, one row per contact point:
    cint (C, 4) int64   A, B (normal points from A to B; a wall is always A), FID (feature id),
                        STATUS (OPEN, STICK, SLIDE)
    cflt (C, NCF) f8    the columns below
"""
GRAIN = 0
WALL = 1

# cint columns
A, B, FID, STATUS = 0, 1, 2, 3
OPEN, STICK, SLIDE = 0, 1, 2

# cflt columns
NX, NY = 0, 1            # unit normal, from A to B; the tangent is t = (-NY, NX)
GAP = 2                  # gap at the predicted configuration q_m [m] (negative = overlap)
PX, PY = 3, 4            # contact point (world) [m]
CNA, CTA, CNB, CTB = 5, 6, 7, 8   # lever-arm cross products r_A×n, r_A×t, r_B×n, r_B×t [m]
WNN, WNT, WTT = 9, 10, 11          # Delassus block W = H^T M^-1 H of this contact [1/kg]
MU = 12                  # friction coefficient of the pair
RN, RT = 13, 14          # impulse (normal, tangential) [N·s]
UN, UT = 15, 16          # local relative velocity after the last local solve [m/s]
SHIFT = 17               # gap term s(g)/(θh) of the normal velocity [m/s] (kernels docstring)
QN, QT = 18, 19          # the local problem's free term q = Hᵀ v_free + (SHIFT, 0) [m/s]
INN, INT, ITT = 20, 21, 22   # W⁻¹ of this contact [kg] (the stick solve r = −W⁻¹b); all 0 when
                             # det W ≤ STICK_DET·W_nn·W_tt (no stick candidate)
ISP, ISM = 23, 24        # 1/(W_nn − μ W_nt), 1/(W_nn + μ W_nt) [kg]: the slide solves with
                         # r_t = ∓μ r_n; 0 where that denominator is not positive (no candidate)
NCF = 25

# sweep-table columns (impulse.sweep_table: the fields of a cflt row that the NLGS update reads,
# copied once per solve, 16 a row: two cache lines, against cflt's 25 = 200 bytes). The first
# line holds what an open contact that stays open reads (the normal, the lever arms, the gap
# term) and what the Chebyshev pass's clipping pushes read: those touch one line of the two
(T_NX, T_NY, T_CNA, T_CTA, T_CNB, T_CTB, T_SHIFT, T_MU, T_WNN, T_WNT, T_WTT, T_INN, T_INT, T_ITT,
 T_ISP, T_ISM) = range(16)
NTAB = 16
TAB_LINE = 8             # doubles in a 64-byte cache line: the table's rows start on a line

# feature ids: polygon–polygon, face points: ref edge·8 + incident vertex (< 64); corner point
# (polygons apart, closest beyond the reference face): CORNER_FID + ref feature·8 + incident
# feature; polygon–wall: vertex
FID_BASE = 128           # every feature id is < FID_BASE
CORNER_FID = 64
CORNER_SEP = 0.1         # polygons apart by more than CORNER_SEP·margin, corner facing corner: one
                         # point at the closest points (detect.collide_polygons)

# step statistics returned by the step kernel, one float array; ST_ERROR is the natural-map
# residual of the step's local problem (residual.natural_map_error), independent of the stopping rule;
# ST_THREADED: phases of the coloured order's sweeps that ran on threads (0 in the sequential one);
# ST_RES: the size-free accuracy measure, e_rms / (G0 h) (residual.velocity_residual: the RMS over
# the closed contacts of the natural-map residual in velocity units, over the velocity standard
# gravity gives in one step); ST_RES_MAX: the largest residual velocity of any contact [m/s];
# ST_COULOMB: the largest Coulomb excess (|r_t| − μ r_n)/r_n of a closed contact
(ST_NC, ST_NACT, ST_ITER, ST_CONV, ST_QDV, ST_QDVR, ST_MDVOR, ST_OVERLAP, ST_ERROR, ST_THREADED,
 ST_RES, ST_RES_MAX, ST_COULOMB) = range(13)
NSTAT = 13

# Parameter vector of a step (floats), filled by the Python wrapper (system.Simulation).
(P_H, P_THETA, P_TOL, P_MAXIT, P_MARGIN, P_T, P_FMEAN, P_FAMP, P_OMEGA, P_DRIVEN, P_BETA, P_SLOP,
 P_MINIT, P_ETOL, P_RELAX, P_ORDER, P_STRIPS, P_THREADS, P_ANDERSON, P_RTOL, P_CHEB) = range(21)
NPAR = 21                # P_ANDERSON: depth of accel.anderson_nlgs, 0 = plain solve.nlgs
# P_RTOL: bound on the accuracy measure ST_RES (dimensionless; 0: no bound)
# P_CHEB: ρ of the Chebyshev semi-iteration of NLGS (solve.nlgs; 0: plain sweeps)
# P_THREADS: numba's thread count, set by the wrapper before each step (a runtime setting that
# changes no bits: it only lets the coloured order use threads, see coloured.py)

# NLGS sweep orders (P_ORDER): detection order (solve.nlgs), or strips of the box side by side
# on several threads (coloured.nlgs_coloured, P_STRIPS strips)
NLGS_ORDERS = ("sequential", "coloured")
ORDER_SEQUENTIAL, ORDER_COLOURED = 0, 1

# Constants of the algorithm that both backends must share to find the same contacts.
FLIP_TOL = 1.0e-6    # m: prefer polygon A as reference unless B separates by more (stable ids)
SLIDE_TOL = 1.0e-12  # round-off allowance of the slide test, relative to the terms of u_t
STICK_DET = 1.0e-12  # a stick candidate only when det W > STICK_DET · W_nn W_tt
MAX_VERTICES = 8     # feature ids (ref edge · 8 + incident vertex) need at most 8 vertices
ERROR_EVERY = 5      # NLGS checks its error tolerance at every ERROR_EVERY-th sweep
CHEB_DELAY = 10      # the Chebyshev semi-iteration of NLGS extrapolates from sweep CHEB_DELAY + 1 on
CHEB_SWEEPS = 400    # and a step not converged after CHEB_SWEEPS sweeps goes on with plain sweeps
G0 = 9.81            # m/s², the unit of the accuracy measure is G0·h (the paper's gravity)


# Warm-start keys: one int64 per (pair, feature). Plain arithmetic, so the same function serves
# Python scalars, numpy arrays, and (compiled by numba.njit in the kernels) the step.
def contact_key(a, b, fid, nb):
    """Warm-start key of a contact: (A·nb + B)·FID_BASE + FID (scalars or int arrays)."""
    return (a * nb + b) * FID_BASE + fid


def split_key(key, nb):
    """(A, B, FID) of warm-start keys, the inverse of contact_key."""
    pair, fid = divmod(key, FID_BASE)
    a, b = divmod(pair, nb)
    return a, b, fid
