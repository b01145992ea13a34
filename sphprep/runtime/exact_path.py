"""Compiled exact per-triangle path of the runtime: gamma' and grad gamma' from the mesh itself.

This is the numba port of the closed-form per-triangle integral of the exact reference
(``sphprep.exact.reference``, DESIGN §6), for the particles the tables cannot serve.  It
stands alone: it imports only numpy, math, ``sphprep.errors`` and the compile options (``jit``).
Entry points for numpy callers (one triangle, a point over a triangle list, a whole mesh) are in
``sphprep.tools.exact_triangles``.

Definitions (h = support radius; all lengths are scaled by 1/h inside).  For a closed,
consistently oriented mesh whose face normals n_t = unit((b - a) x (c - a)) point into the
fluid (out of the solid), with F(r) = ∫_0^r W(s) s^2 ds,

    gamma'(x)      = ind(x) + sum_t R_t(x),
    R_t(x)         = ∫_{t ∩ ball(x,h)} (F(r) - F(h)) (y - x)·n_t / r^3 dA,
    grad gamma'(x) = - sum_t n_t ∫_{t ∩ ball(x,h)} W(|y - x|) dA      (= - grad gamma),

ind(x) in {0, 1} the solid indicator, supplied by the caller.  Triangles farther than h give
exactly 0.  R_t jumps across the face by 1 (from -1/2 to +1/2 around the two-sided mean).

Per triangle (as in the reference): each triangle is the signed sum of the three sub-triangles
(foot point q of x, a_i, a_{i+1}); in a sub-triangle, with |d| the height, l the distance of q
from the edge line and t the position along it (r^2 = d^2 + l^2 + t^2 on the edge), the radial
integrals are the piecewise polynomials G_R(r) = ∫ (F - F(1))/r^2 dr (plus a 1/r part) and
G_W(r) = ∫ W r dr, and the angular integrals of r^m are closed form through
D_m = l K_{m-2} + d^2 D_{m-2}, K_k = (t r^k + k c^2 K_{k-2})/(k+1), K_0 = t,
K_{-1} = asinh(t/c) and the solid-angle antiderivative
Psi = atan(t/l) - atan(|d| t/(l r)) = atan2(t l (l^2+t^2), (r+|d|)(l^2 r + |d| t^2)).
Differences of antiderivatives over an interval [A, B] of the edge are taken directly
(one atan2 for Delta Psi, one log for Delta K_{-1}, no cancellation).

Cost-saving identities (not in the numpy reference, same mathematics):
- the part of each sub-triangle's wedge outside the ball has a constant radial integral, and its
  coefficient depends on d only: the three sub-triangles' outside angles (those the edge's parts
  beyond the ball subtend at the foot, as in the reference; not 2 pi or 0 less the in-ball angles,
  which loses their digits near the foot's corner) are multiplied as complex numbers and taken
  with one atan2, and are exactly 0 without any when all three corners lie in the ball;
- the kernel pieces' slot sums are folded into one coefficient set per interval;
- for poly6, a triangle wholly inside the ball takes the split F(r) = r^3 g(r^2):
  R_t = ∫_t g(r^2) (y - x)·n dA - F(1) Omega_t, a degree-6 polynomial (12-point rule) plus the
  Van Oosterom-Strackee angle, where that angle keeps its digits (:func:`_in_ball_batch`, over a
  batch of such triangles in one loop that LLVM vectorises);
- every other candidate's frame (normal, edge directions, the foot's place against each edge, the
  distance) is formed in batches too (:func:`_frame_batch`, one vector loop), and then the rest of
  the sub-triangle form (:func:`_interval_batch`: :func:`_core` in its branch-free form, one
  compiled copy per kernel); a batch with few triangles within h, and a triangle whose atan2 or
  log needs libm, go through :func:`_core` one by one;
- atan2 and log are this module's own (:func:`_atan2`, 2 ulp, :func:`_log`, 1 ulp, without libm's
  data-dependent branches, so that the batch loops vectorise);
- the per-triangle pieces are always inlined (``jit.inlined``), so that a triangle is one body;
- no fast-math flag, so LLVM fuses no multiply and add on its own and every copy of a piece rounds
  alike (``jit``); the kernel polynomials and the moment recurrences fuse by name (:func:`_fma`).

Kernels by integer id: 0 = poly6, 1 = cubic, 2 = wendland (DESIGN §1; h = support radius).

``side`` (+1.0 fluid side, -1.0 solid side) is used only when x lies within the rounding of its
own height over the triangle's plane (|d| <= 8 eps |u_k|, u_k the nearest corner relative to x,
units of h; d = 0 exactly included): there the sign of d is taken as ``side``, so that the caller's
ind(x) and the jump of R_t agree for a point on the face.  A reliably computed sign of d is never
overridden: near an edge R_t depends on d / l (l the foot's distance from the edge line), and a
point of the fluid can lie behind the plane of one of an edge's faces.  A per-triangle side cannot give the limit at a point exactly on an edge or a vertex (the
limit there depends on the neighbours); :func:`solid_fraction9` handles points within
``tau`` = 1e-11 h + 16 eps |x|_inf of the surface itself, as the reference does: the mean of the
values at x ± eta N (eta = 100 tau, N the angle-weighted pseudo-normal of the nearest features, or a
fixed generic direction where that step does not clear the surface),
which is the continuous value of gamma' to O(eta^2), whatever ``inside`` says.

Rounding near edges: as in the reference, each edge's quantities come from the point's
perpendicular offset from the edge line taken at the edge's corner nearer to the point (ties
broken by vertex id, or lexicographically by coordinates for a lone triangle), so the two
triangles of an edge see the point at bitwise the same place and their large terms cancel.
"""
from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numpy as np
from numba.core import cgutils, types
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array

from sphprep.errors import SphprepError

from .jit import fmax, fmin, inlined, inlined_unchecked, inner

__all__ = ["KERNEL_IDS", "kernel_id", "kernel_tag", "triangle_sum9", "solid_fraction9"]

#: kernel name -> id used by the compiled functions
KERNEL_IDS = {"poly6": 0, "cubic": 1, "wendland": 2}

_NPOW = 9  # coefficients of r^0 .. r^8
_TWO_PI = 2.0 * math.pi
_INV_TWO_PI = 1.0 / _TWO_PI
_PI8 = math.pi / 8.0
_3PI8 = 3.0 * math.pi / 8.0
_EPS = float(np.finfo(np.float64).eps)
#: the two-sided mean's fallback directions (where the pseudo-normal's step does not clear the surface;
#: generic: no mesh is likely to hold a face parallel to all three), and its largest step (units of
#: h): the mean differs from gamma' by O(eta^2), 1e-10 at 1e-5 h
_GENERIC = np.array([[0.5377, 0.8191, -0.2010], [-0.3187, 0.2213, 0.9216], [0.8417, -0.4903, 0.2262]])
_GENERIC /= np.sqrt((_GENERIC ** 2).sum(axis=1))[:, None]
ETA_MAX = 1e-5


def kernel_id(name) -> int:
    """The integer id of a kernel given by name (or an id already)."""
    if isinstance(name, (int, np.integer)):
        if 0 <= int(name) < 3:
            return int(name)
        raise SphprepError(f"kernel id must be 0 (poly6), 1 (cubic) or 2 (wendland), got {name}")
    key = str(getattr(name, "name", name)).lower()
    if key not in KERNEL_IDS:
        raise SphprepError(f"the exact path has no polynomial form for kernel {key!r}; use one of "
                           f"{', '.join(KERNEL_IDS)}")
    return KERNEL_IDS[key]


def kernel_tag(name) -> np.ndarray:
    """The kernel as a type: an empty float64 array of ``1 + kernel_id(name)`` dimensions, which
    :func:`triangle_sum9` and :func:`solid_fraction9` take for the kernel. numba compiles a caller
    once for each array type and prunes the branches on ``.ndim`` before it types them, so a
    process compiles the interval batch of its own kernel only (each other kernel's vectorised
    copy cost about 1 s of a cold first call, measured). The runtime's C entries
    (``exact_entry``) hold one tag each; the model itself carries the kernel id."""
    return _KERNEL_TAGS[kernel_id(name)]


_KERNEL_TAGS = tuple(np.zeros((0,) * (k + 1)) for k in range(len(KERNEL_IDS)))


def _pv(c, r):
    out = 0.0
    for m in range(len(c) - 1, -1, -1):
        out = out * r + c[m]
    return out


def _build(kid):
    """Radial tables of one kernel (h = 1): breaks, W, G_R (+ its 1/r part) and G_W per piece."""
    pi = math.pi
    if kid == 0:
        c6 = 315.0 / (64.0 * pi)
        breaks = [0.0, 1.0]
        wl = [[c6, 0.0, -3 * c6, 0.0, 3 * c6, 0.0, -c6]]
    elif kid == 1:
        k = 8.0 / pi
        breaks = [0.0, 0.5, 1.0]
        wl = [[k, 0.0, -6 * k, 6 * k], [2 * k, -6 * k, 6 * k, -2 * k]]
    else:
        cw = 21.0 / (2.0 * pi)
        breaks = [0.0, 1.0]
        wl = [[cw, 0.0, -10 * cw, 20 * cw, -15 * cw, 4 * cw]]
    nb = len(wl)
    w = np.zeros((nb, _NPOW))
    for p, cf in enumerate(wl):
        w[p, :len(cf)] = cf
    f = np.zeros((nb, _NPOW + 1))
    gR = np.zeros((nb, _NPOW))
    gW = np.zeros((nb, _NPOW))
    for kk in range(_NPOW - 2):  # W powers r^0..r^6
        f[:, kk + 3] = w[:, kk] / (kk + 3)
        gW[:, kk + 2] = w[:, kk] / (kk + 2)
        gR[:, kk + 2] = w[:, kk] / ((kk + 3) * (kk + 2))
    for p in range(1, nb):  # continuity of F and G_W at the breaks
        b = breaks[p]
        f[p, 0] = _pv(f[p - 1], b) - _pv(f[p], b)
        gW[p, 0] = _pv(gW[p - 1], b) - _pv(gW[p], b)
    F1 = _pv(f[nb - 1], 1.0)
    gRi = F1 - f[:, 0]  # coefficient of 1/r in G_R
    for p in range(1, nb):  # continuity of G_R
        b = breaks[p]
        gR[p, 0] = (_pv(gR[p - 1], b) + gRi[p - 1] / b) - (_pv(gR[p], b) + gRi[p] / b)
    used = np.nonzero((np.abs(gR) + np.abs(gW)).max(axis=0)[1:] > 0)[0] + 1
    maxp = int(used.max())
    odd = bool(np.any(used % 2 == 1))
    return np.asarray(breaks[1:], float), w, gR, gRi, gW, F1, maxp, odd


def _tables():
    nk = 3
    BR2 = np.ones((nk, 2))  # squared outer radius of each piece
    NB = np.zeros(nk, np.int64)
    MAXP = np.zeros(nk, np.int64)
    ODD = np.zeros(nk, np.int64)
    GR = np.zeros((nk, 2, _NPOW + 1))  # G_R polynomial per piece (a last zero: 10 coefficients, as KPR)
    GW = np.zeros((nk, 2, _NPOW + 1))
    GRI = np.zeros((nk, 2))
    GRD = np.zeros((nk, 2, _NPOW))  # slot-folded coefficients: piece p minus piece p+1
    GWD = np.zeros((nk, 2, _NPOW))
    GRID = np.zeros((nk, 2))
    GRSUM = np.zeros(nk)  # G_R polynomial of the last piece at r = 1
    GWSUM = np.zeros(nk)
    F1 = np.zeros(nk)
    KPR = np.zeros((nk, 2, _NPOW + 1))  # Psi coefficient of R as a polynomial in |d| (odd kernels)
    KPW = np.zeros((nk, 2, _NPOW + 1))  # and of ∫ W dA
    for kid in range(nk):
        br, w, gR, gRi, gW, f1, maxp, odd = _build(kid)
        nb = len(br)
        NB[kid], MAXP[kid], ODD[kid], F1[kid] = nb, maxp, int(odd), f1
        BR2[kid, :nb] = br ** 2
        GR[kid, :nb, :_NPOW], GW[kid, :nb, :_NPOW], GRI[kid, :nb] = gR, gW, gRi
        for p in range(nb):
            GRD[kid, p] = gR[p] - (gR[p + 1] if p + 1 < nb else 0.0)
            GWD[kid, p] = gW[p] - (gW[p + 1] if p + 1 < nb else 0.0)
            GRID[kid, p] = gRi[p] - (gRi[p + 1] if p + 1 < nb else 0.0)
            KPR[kid, p, 0] = GRID[kid, p]
            for m in range(1, _NPOW, 2):
                KPR[kid, p, m + 1] = GRD[kid, p, m]
                KPW[kid, p, m] = -GWD[kid, p, m]
        GRSUM[kid] = gR[nb - 1].sum()
        GWSUM[kid] = gW[nb - 1].sum()
    return BR2, NB, MAXP, ODD, GR, GW, GRI, GRD, GWD, GRID, GRSUM, GWSUM, F1, KPR, KPW


(_BR2, _NB, _MAXP, _ODD, _GR, _GW, _GRI, _GRD, _GWD, _GRID, _GRSUM, _GWSUM, _F1, _KPR, _KPW) = _tables()
_BR = np.sqrt(_BR2)
_INV = np.array([0.0] + [1.0 / m for m in range(1, 12)])  # 1/m


def _even_tables():
    """Per kernel: 1 if it is one polynomial piece in r^2 of degree <= 3 (poly6), with the
    coefficients of g(s) = F(r) / r^3 and of W in s = r^2 (``_in_ball_batch``)."""
    even = np.zeros(3, np.int64)
    gc = np.zeros((3, 4))
    wc = np.zeros((3, 4))
    for kid in range(3):
        br, w, _, _, _, _, _, _ = _build(kid)
        if len(br) != 1 or np.any(w[0, 1::2] != 0.0) or np.any(w[0, 7:] != 0.0):
            continue
        even[kid] = 1
        for k in range(4):  # W = sum w_2k r^2k, F = sum w_2k r^(2k+3) / (2k+3)
            wc[kid, k] = w[0, 2 * k]
            gc[kid, k] = w[0, 2 * k] / (2 * k + 3)
    return even, gc, wc


_EVEN, _EVG, _EVW = _even_tables()

# A symmetric 12-point rule on the triangle, exact for polynomials of degree 6 (the degree of W and
# of F(r)/r^3 in the corners for poly6), as (l1, l2, weight) with sum(weight) = 1: two orbits
# (a, a, 1 - 2a) and one (b, c, 1 - b - c). Solved for this project from the moment equations of the
# 28 monomials (Newton, residual 6e-17); tests/test_runtime_exact_path.py checks each monomial against
# i! j! 2 / (i + j + 2)!. QUADRATURE is the rule as a table; _quadrature_moments forms it by orbits.
_QA1, _QW1 = 0.06308901449150736, 0.05084490637021429
_QA2, _QW2 = 0.24928674517088426, 0.11678627572642274
_QB, _QC, _QW3 = 0.053145049844798724, 0.3103524510338045, 0.08285107561834815
_QD = 1.0 - _QB - _QC
QUADRATURE = np.array([
    (_QA1, _QA1, _QW1), (_QA1, 1.0 - 2.0 * _QA1, _QW1), (1.0 - 2.0 * _QA1, _QA1, _QW1),
    (_QA2, _QA2, _QW2), (_QA2, 1.0 - 2.0 * _QA2, _QW2), (1.0 - 2.0 * _QA2, _QA2, _QW2),
    (_QB, _QC, _QW3), (_QC, _QB, _QW3), (_QB, _QD, _QW3), (_QD, _QB, _QW3), (_QC, _QD, _QW3), (_QD, _QC, _QW3)])

#: The exact sum's batches share one stack buffer (:func:`_batch_buffer`), in rows a constant length
#: apart (LLVM vectorises loops over them only when it can tell their loads and stores apart).
#: poly6's triangles wholly inside the ball go BALL at a time through :func:`_in_ball_batch`, in rows
#: of BALL doubles: the corners relative to x (rows _B_U..+8), the edges b - a and c - a (_B_E..+5),
#: the triangle's place in the candidate list (_B_K), the outputs, and the places of the triangles
#: the split cannot take (_B_REDO). Every other candidate goes BATCH at a time through
#: :func:`_frame_batch`, in rows of BATCH doubles after those (from row _T_U of BATCH): its corners
#: relative to x, the tie-break flags, its frame (normal, uu, r, d, umin2, per
#: edge t0, t1, |height|, l, then dist^2), and its R_t, its ∫ W dA and whether those are final
#: (:func:`_interval_batch`; not final where an atan2 or a log needs libm).
#: BATCH is a multiple of every vector width (8 doubles with AVX-512) and small, since a particle with a
#: few triangles pays for a whole batch (the thin-plate case: 1.04 at 8, 1.34 at 16, bench_ab)
BATCH = 8
BALL = 16
_B_U, _B_E, _B_K, _B_OK, _B_RQ, _B_SW, _B_N, _B_X, _B_Y, _B_REDO = 0, 9, 15, 16, 17, 18, 19, 22, 23, 24
_T_U = 25 * BALL // BATCH
_T_LT, _T_N, _T_UU, _T_R, _T_D, _T_UMIN2, _T_EDGE, _T_D2, _T_IV = (_T_U + k for k in (9, 12, 15, 18, 21, 22, 23, 35,
                                                                                     36))
_B_ROWS = _T_IV + 3
#: a frame batch with at most this many triangles within h takes _core one by one instead of the
#: interval batch, which costs about as much as three of them (bench_ab: the thin-plate case 0.81 at
#: 3 against the batch always, bunny and spot at h = 1 edge 0.96 and 0.93, at 4 edges 0.99)
_FEW_LANES = 3

#: a triangle's solid angle from the Van Oosterom-Strackee atan2 is trusted when its error bound is
#: below about 1e-13 (|num, den| against the operands' size, see _in_ball_batch); near an edge it is not
_VOS_CLEAR2 = 1e-5


# ---------------------------------------------------------------------------------------
# one sub-triangle's in-ball interval
# ---------------------------------------------------------------------------------------
@inlined  # one call site
def _moments(A, B, rA, rB, c2, ell, d2, dk1, kid, p):
    """sum_m GRD[kid,p,m] Delta D'_m and sum_m GWD[kid,p,m] Delta D'_m over t in [A, B], where D'_m is
    D_m without its Psi part (for odd m, D_m = D'_m - |d|^m Psi; that part is summed per triangle).
    Unrolled: even m = 2..8, odd m = 3..7 (powers the kernels use)."""
    maxp = _MAXP[kid]
    r2A = rA * rA
    r2B = rB * rB
    # even chain
    K = B - A  # Delta K_0
    D = ell * K  # D_2
    sR = _GRD[kid, p, 2] * D
    sW = _GWD[kid, p, 2] * D
    pA = A * r2A
    pB = B * r2B
    K = _fma(2.0 * c2, K, pB - pA) * (1.0 / 3.0)  # K_2
    D = _fma(ell, K, d2 * D)  # D_4
    sR = _fma(_GRD[kid, p, 4], D, sR)
    sW = _fma(_GWD[kid, p, 4], D, sW)
    if maxp >= 6:
        pA *= r2A
        pB *= r2B
        K = _fma(4.0 * c2, K, pB - pA) * 0.2  # K_4
        D = _fma(ell, K, d2 * D)  # D_6
        sR = _fma(_GRD[kid, p, 6], D, sR)
        sW = _fma(_GWD[kid, p, 6], D, sW)
        if maxp >= 8:
            pA *= r2A
            pB *= r2B
            K = _fma(6.0 * c2, K, pB - pA) * (1.0 / 7.0)  # K_6
            D = _fma(ell, K, d2 * D)  # D_8
            sR = _fma(_GRD[kid, p, 8], D, sR)
            sW = _fma(_GWD[kid, p, 8], D, sW)
    if _ODD[kid] != 0:
        K = dk1  # Delta K_{-1}
        D = ell * K  # Delta D'_1 (D_1's own coefficient is 0)
        pA = A * rA
        pB = B * rB
        K = _fma(c2, K, pB - pA) * 0.5  # K_1
        D = _fma(ell, K, d2 * D)  # D'_3
        sR = _fma(_GRD[kid, p, 3], D, sR)
        sW = _fma(_GWD[kid, p, 3], D, sW)
        pA *= r2A
        pB *= r2B
        K = _fma(3.0 * c2, K, pB - pA) * 0.25  # K_3
        D = _fma(ell, K, d2 * D)  # D'_5
        sR = _fma(_GRD[kid, p, 5], D, sR)
        sW = _fma(_GWD[kid, p, 5], D, sW)
        if maxp >= 7:
            pA *= r2A
            pB *= r2B
            K = _fma(5.0 * c2, K, pB - pA) * (1.0 / 6.0)  # K_5
            D = _fma(ell, K, d2 * D)  # D'_7
            sR = _fma(_GRD[kid, p, 7], D, sR)
            sW = _fma(_GWD[kid, p, 7], D, sW)
    return sR, sW


@inlined_unchecked
def _interval(ell_s, adv, t0, t1, uui, uuj, ri, rj, b2, b, kid, p, need_phi, odd, lanes):
    """One sub-triangle (foot, a_i, a_j), signed by ell_s != 0, on the part of its edge inside the
    ball of radius b (b2 = b^2) of kernel piece p.

    Returns (ok, X, Y, PX, PY, eP, mR, sW): X + iY has the argument Delta Psi over the interval (its
    conjugate for a negative sub-triangle); PX + iPY the argument of the in-plane angle the edge's
    parts outside the ball subtend (when need_phi; eP its octant estimate); mR = -sig |d| (G_R moment
    sum), sW = sig (G_W moment sum); ok False when the edge misses that ball (X + iY = 1 then).

    The outside angle is taken from the outside parts themselves, as the reference does, not as
    the triangle's span less the in-ball angles: near the foot's own corner or edge the in-ball
    angles are each about pi/2 and carry the rounding of l and t relative to their size (l, t ~
    1e-12 h with 4e-17 h absolute error on a plate's far sheet), which that difference kept.
    """
    l = abs(ell_s)
    d2 = adv * adv
    l2 = ell_s * ell_s
    c2 = d2 + l2
    PX = 1.0
    PY = 0.0
    eP = 0.0
    ok = True
    A = t0
    rA = ri
    B = t1
    rB = rj
    tb = 0.0
    inA = uui < b2
    inB = uuj < b2
    if c2 >= b2:
        ok = False
    elif not (inA and inB):
        tb = math.sqrt(abs(b2 - c2))  # > 0 here; abs lets LLVM call no libm sqrt (errno), so it vectorises
        if not inA:
            if t0 >= 0.0:
                ok = False
            else:
                A = -tb
                rA = b
        if not inB:
            if t1 <= 0.0:
                ok = False
            else:
                B = tb
                rB = b
        if A >= B:
            ok = False
    if need_phi and not (inA and inB):
        # the edge's parts outside the ball, [t0, lo] and [hi, t1] (empty, or the whole edge when it
        # misses the ball: tb = 0 there); [v, w] subtends arg((l^2 + v w) + i l (w - v)) at the
        # foot. Together they subtend at most pi, so one octant estimate of the product holds
        # (taken with |PY|: a product near pi may round to a slightly negative PY)
        lo = fmin(fmax(-tb, t0), t1)
        hi = fmax(fmin(tb, t1), t0)
        X1 = l2 + t0 * lo
        Y1 = l * (lo - t0)
        X2 = l2 + hi * t1
        Y2 = l * (t1 - hi)
        PX = X1 * X2 - Y1 * Y2
        PY = X1 * Y2 + Y1 * X2
        eP = _octant(PX, abs(PY))
        if ell_s < 0.0:
            PY = -PY
            eP = -eP
    # (computed, and then dropped, when the edge misses the ball: one return, which a vector loop needs)
    # Psi(t) = atan2(t l (l^2 + t^2), (r + |d|)(l^2 r + |d| t^2)); the difference in one argument
    yA = A * l * (l2 + A * A)
    xA = (rA + adv) * (l2 * rA + adv * A * A)
    yB = B * l * (l2 + B * B)
    xB = (rB + adv) * (l2 * rB + adv * B * B)
    X = xA * xB + yA * yB
    Y = yB * xA - yA * xB
    dk1 = 0.0
    if odd:  # Delta asinh(t / c) as the log of a ratio without cancellation (an even kernel folds it away)
        g = (B + rB) / (A + rA) if A >= 0.0 else ((rA - A) / (rB - B) if B <= 0.0 else (B + rB) * (rA - A) / c2)
        dk1 = _log_lanes(g) if lanes else _log(g)
    sR, sW = _moments(A, B, rA, rB, c2, l, d2, dk1, kid, p)
    sig = -1.0 if ell_s < 0.0 else 1.0
    Y = sig * Y
    mR = -sig * adv * sR
    sW = sig * sW
    if not ok:
        X, Y, mR, sW = 1.0, 0.0, 0.0, 0.0
    return ok, X, Y, PX, PY, eP, mR, sW


def _atan_decimal(x):
    """atan(x) to 45 digits (Decimal): halve the angle to |x| <= 0.05, then the series."""
    with localcontext() as ctx:
        ctx.prec = 50
        halvings = 0
        while abs(x) > Decimal("0.05"):
            x = x / (1 + (1 + x * x).sqrt())
            halvings += 1
        total, term, n = Decimal(0), x, 0
        while abs(term) > Decimal(10) ** -46:
            total += term / (2 * n + 1) if n % 2 == 0 else -term / (2 * n + 1)
            term *= x * x
            n += 1
        return +(total * 2 ** halvings)


def _double_double(v):
    hi = float(v)
    with localcontext() as ctx:
        ctx.prec = 50
        return hi, float(v - Decimal(hi))


# atan(k / 64), k = 0..64, and pi / 2, pi, as double-double pairs (hi, lo), for _atan2
_ATAN_TABLE = np.array([_double_double(_atan_decimal(Decimal(k) / 64)) for k in range(65)])
with localcontext() as _ctx:
    _ctx.prec = 50
    (_PI2_HI, _PI2_LO), (_PI_HI, _PI_LO) = (_double_double(m * _atan_decimal(Decimal(1))) for m in (2, 4))


def _ln2_parts():
    """log 2 as hi + lo, hi with its low 32 bits zero (so that e hi is exact for every exponent e)."""
    with localcontext() as ctx:
        ctx.prec = 50
        ln2 = Decimal(2).ln()
        hi = float((np.array([float(ln2)]).view(np.uint64) & np.uint64(0xFFFFFFFF00000000)).view(np.float64)[0])
        return hi, float(ln2 - Decimal(hi))


# 2 / (2k + 3), k = 0..9: log(1 + f) = 2 s + s^3 sum_k 2 s^2k / (2k + 3), for _log_reduced
_LOG_SERIES = np.array([2.0 / (2 * k + 3) for k in range(10)])
_SQRT2 = math.sqrt(2.0)
_LN2_HI, _LN2_LO = _ln2_parts()
#: the positive normal doubles, the arguments :func:`_log_reduced` takes
_NORMAL_MIN, _NORMAL_MAX = float(np.finfo(np.float64).tiny), float(np.finfo(np.float64).max)


@inlined_unchecked
def _atan2_reduced(t, swap, x, y):
    """atan2(y, x) from t = min / max of |x|, |y| (swap: |y| the larger), to 2 ulp of numpy's (4e5
    random pairs and the special values, in the tests), in about 8 ns against libm's 21 ns:
    atan(t) = atan(c) + atan((t - c) / (1 + t c)), c the nearest k / 64 (t - c is exact) and five
    terms of the series for the rest (|.| <= 1/128); then the octant."""
    k = np.int64(t * 64.0 + 0.5)
    c = k * (1.0 / 64.0)
    d = (t - c) / (1.0 + t * c)
    z = d * d
    series = d - d * z * (1.0 / 3.0 - z * (0.2 - z * (1.0 / 7.0 - z * (1.0 / 9.0))))
    a = _ATAN_TABLE[k, 0] + (_ATAN_TABLE[k, 1] + series)
    if swap:
        a = (_PI2_HI - a) + _PI2_LO
    if x < 0.0:
        a = (_PI_HI - a) + _PI_LO
    return math.copysign(a, y)


@inlined_unchecked
def _min_max(x, y):
    """(min, max of |x| and |y|, whether |y| is the larger)."""
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    return (ax if swap else ay), (ay if swap else ax), swap


@inner
def _atan2(y, x):
    """atan2 by :func:`_atan2_reduced`; zeros of both, infinities of both and NaN go to libm."""
    num, den, swap = _min_max(x, y)
    if not (den > 0.0 and num <= 1.7e308):
        return math.atan2(y, x)
    return _atan2_reduced(num / den, swap, x, y)


@inlined_unchecked
def _atan2_lanes(y, x):
    """:func:`_atan2` without calls, for a batch loop to vectorise: NaN where that one calls libm."""
    num, den, swap = _min_max(x, y)
    ok = den > 0.0 and num <= 1.7e308
    a = _atan2_reduced(num / den if ok else 0.0, swap, x, y)  # (a NaN t: an undefined table index)
    return a if ok else np.nan


@inlined
def _octant(X, Y):
    """The argument of X + iY to within pi/8 (octant centre), without a division."""
    a = _PI8 if abs(Y) <= abs(X) else _3PI8
    if X < 0.0:
        a = math.pi - a
    if Y < 0.0:
        a = -a
    return a


@inlined_unchecked
def _unwrap_lanes(PR, PI, est):
    """:func:`_unwrap` for a batch loop: NaN where :func:`_atan2_lanes` is."""
    g = _atan2_lanes(PI + 0.0, PR)
    return g + _TWO_PI * math.floor((est - g) * _INV_TWO_PI + 0.5)  # est - g: 2 pi k to within 7 pi / 8


@inner
def _unwrap(PR, PI, est):
    """The sum of the arguments of the factors of PR + i PI, given their octant estimates' sum."""
    g = _atan2(PI + 0.0, PR)
    return g + _TWO_PI * math.floor((est - g) * _INV_TWO_PI + 0.5)


@intrinsic
def _float_bits(typingctx, x):
    """The bits of a double, as an int64."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.int64))
    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, i):
    """The double with the bits of an int64."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))
    return types.float64(types.int64), codegen


@inlined_unchecked
def _log_reduced(x):
    """log(x) for a positive normal x, to 1 ulp of numpy's (in the tests), without a call:
    x = 2^e m with m in [sqrt(1/2), sqrt(2)) from its bits, log m = 2 atanh(s), s = (m - 1) / (m + 1)
    (m - 1 is exact, so a ratio near 1 keeps its digits), ten terms of the series (|s| < 0.172),
    and e log 2 in two parts (the first times e exact)."""
    bits = _float_bits(x)
    e = (bits >> 52) - 1023
    m = _bits_float((bits & 0xFFFFFFFFFFFFF) | 0x3FF0000000000000)
    big = m > _SQRT2
    m = 0.5 * m if big else m
    e = e + 1 if big else e
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    series = _LOG_SERIES[9]
    for k in range(8, -1, -1):
        series = _fma(series, z, _LOG_SERIES[k])
    # log(1 + f) = 2 s + s z series = f - (f^2 / 2 - s (f^2 / 2 + z series)): f exact, the rest a
    # correction of half its size, so that the rounding of s costs a fraction of an ulp
    hfsq = 0.5 * f * f
    ef = float(e)
    return _fma(ef, _LN2_HI, f - (hfsq - _fma(s, _fma(z, series, hfsq), ef * _LN2_LO)))


@inner
def _log(x):
    """log by :func:`_log_reduced`; zero, negative, subnormal, infinite and NaN x go to libm."""
    if not (_NORMAL_MIN <= x <= _NORMAL_MAX):
        return math.log(x)
    return _log_reduced(x)


@inlined_unchecked
def _log_lanes(x):
    """:func:`_log` without calls, for a batch loop to vectorise: NaN where that one calls libm."""
    ok = _NORMAL_MIN <= x <= _NORMAL_MAX
    v = _log_reduced(x if ok else 1.0)
    return v if ok else np.nan


@intrinsic
def _fma(typingctx, a, b, c):
    """a * b + c with one rounding (LLVM's fma intrinsic): the same bits in every copy of the code
    that uses it, where letting LLVM fuse on its own would not be."""
    def codegen(context, builder, signature, args):
        return builder.fma(*args)
    return types.float64(types.float64, types.float64, types.float64), codegen


@inlined
def _poly(kid, tab, p, r):
    """sum_m tab[kid, p, m] r^m over the 10 coefficients of a radial table, by Horner, written out
    (LLVM left some such loops rolled inside the interval batch's loop, which then does not vectorise)."""
    out = _fma(tab[kid, p, 9], r, tab[kid, p, 8])
    out = _fma(out, r, tab[kid, p, 7])
    out = _fma(out, r, tab[kid, p, 6])
    out = _fma(out, r, tab[kid, p, 5])
    out = _fma(out, r, tab[kid, p, 4])
    out = _fma(out, r, tab[kid, p, 3])
    out = _fma(out, r, tab[kid, p, 2])
    out = _fma(out, r, tab[kid, p, 1])
    return _fma(out, r, tab[kid, p, 0])


# ---------------------------------------------------------------------------------------
# one triangle
# ---------------------------------------------------------------------------------------
@inlined
def _edge(ui0, ui1, ui2, uj0, uj1, uj2, ta0, ta1, ta2, uui, uuj, lt, n0, n1, n2):
    """(t0, t1, |height|, signed in-plane distance of the foot from the edge line) of edge i -> j
    (unit direction ta), from the point's perpendicular offset taken at the nearer corner."""
    t0 = ta0 * ui0 + ta1 * ui1 + ta2 * ui2
    t1 = ta0 * uj0 + ta1 * uj1 + ta2 * uj2
    if uui < uuj or (uui == uuj and lt):
        w0 = ui0 - t0 * ta0
        w1 = ui1 - t0 * ta1
        w2 = ui2 - t0 * ta2
    else:
        w0 = uj0 - t1 * ta0
        w1 = uj1 - t1 * ta1
        w2 = uj2 - t1 * ta2
    adv = abs(w0 * n0 + w1 * n1 + w2 * n2)
    # mvec = n x tau (in the plane, into the triangle); ell = -mvec . w
    mv0 = n1 * ta2 - n2 * ta1
    mv1 = n2 * ta0 - n0 * ta2
    mv2 = n0 * ta1 - n1 * ta0
    ell = -(mv0 * w0 + mv1 * w1 + mv2 * w2)
    return t0, t1, adv, ell


@inlined_unchecked
def _frame(u00, u01, u02, u10, u11, u12, u20, u21, u22, lt01, lt12, lt20):
    """What every candidate triangle needs, from its corners u relative to the point (units of h):
    (n0, n1, n2, uu0, uu1, uu2, r0, r1, r2, d, umin2, then t0, t1, |height|, l of each edge, dist^2):
    the unit normal, the corners' squared distances and distances, the signed height from the nearest corner and its uu,
    per edge i -> i+1 the foot's position along it and signed in-plane distance from its line
    (:func:`_edge`), and the squared distance to the triangle. No exit and no division check, so
    that :func:`_frame_batch`'s loop vectorises; a degenerate triangle gives NaN, which callers skip.
    ``ltij``: corner i precedes corner j in the global vertex order (used only to break exact ties)."""
    e00 = u10 - u00
    e01 = u11 - u01
    e02 = u12 - u02
    e10 = u20 - u10
    e11 = u21 - u11
    e12 = u22 - u12
    e20 = u00 - u20
    e21 = u01 - u21
    e22 = u02 - u22
    # normal (b - a) x (c - a) = e0 x (-e2)
    n0 = e01 * (-e22) - e02 * (-e21)
    n1 = e02 * (-e20) - e00 * (-e22)
    n2 = e00 * (-e21) - e01 * (-e20)
    inv = 1.0 / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    n0 *= inv
    n1 *= inv
    n2 *= inv
    i0 = 1.0 / math.sqrt(e00 * e00 + e01 * e01 + e02 * e02)
    i1 = 1.0 / math.sqrt(e10 * e10 + e11 * e11 + e12 * e12)
    i2 = 1.0 / math.sqrt(e20 * e20 + e21 * e21 + e22 * e22)
    uu0 = u00 * u00 + u01 * u01 + u02 * u02
    uu1 = u10 * u10 + u11 * u11 + u12 * u12
    uu2 = u20 * u20 + u21 * u21 + u22 * u22
    r0 = math.sqrt(uu0)
    r1 = math.sqrt(uu1)
    r2 = math.sqrt(uu2)
    if uu0 <= uu1 and uu0 <= uu2:
        d = -(u00 * n0 + u01 * n1 + u02 * n2)
        umin2 = uu0
    elif uu1 <= uu2:
        d = -(u10 * n0 + u11 * n1 + u12 * n2)
        umin2 = uu1
    else:
        d = -(u20 * n0 + u21 * n1 + u22 * n2)
        umin2 = uu2
    t0_0, t1_0, ad_0, el_0 = _edge(u00, u01, u02, u10, u11, u12, e00 * i0, e01 * i0, e02 * i0, uu0, uu1, lt01,
                                   n0, n1, n2)
    t0_1, t1_1, ad_1, el_1 = _edge(u10, u11, u12, u20, u21, u22, e10 * i1, e11 * i1, e12 * i1, uu1, uu2, lt12,
                                   n0, n1, n2)
    t0_2, t1_2, ad_2, el_2 = _edge(u20, u21, u22, u00, u01, u02, e20 * i2, e21 * i2, e22 * i2, uu2, uu0, lt20,
                                   n0, n1, n2)
    # distance to the triangle: to its plane when the foot lies inside, else to the nearest edge
    dist2 = fmin(fmin(_seg2(ad_0, el_0, t0_0, t1_0), _seg2(ad_1, el_1, t0_1, t1_1)), _seg2(ad_2, el_2, t0_2, t1_2))
    if el_0 >= 0.0 and el_1 >= 0.0 and el_2 >= 0.0:
        dist2 = d * d
    return (n0, n1, n2, uu0, uu1, uu2, r0, r1, r2, d, umin2, t0_0, t1_0, ad_0, el_0, t0_1, t1_1, ad_1, el_1, t0_2,
            t1_2, ad_2, el_2, dist2)


@inlined_unchecked
def _plane_sign(d, umin2, side):
    """The side of the triangle's plane that x is on (+1 the fluid side), ``side`` where x lies
    within the rounding of d itself (a few eps |u_k|)."""
    sgn = 1.0 if d > 0.0 else -1.0
    if abs(d) < 1e-12 and abs(d) <= 8.0 * _EPS * math.sqrt(abs(umin2)):  # (abs: a sqrt LLVM vectorises)
        sgn = 1.0 if side >= 0.0 else -1.0
    return sgn


@inlined_unchecked
def _span(el_0, el_1, el_2):
    """The triangle's whole angle around the foot (2 pi inside, 0 outside; -1: the foot on an edge
    line), the outside angle of a piece whose ball no edge enters."""
    if el_0 > 0.0 and el_1 > 0.0 and el_2 > 0.0:
        return _TWO_PI
    return 0.0 if el_0 < 0.0 or el_1 < 0.0 or el_2 < 0.0 else -1.0


@inlined
def _fold_edge(el, ad, t0, t1, uui, uuj, ri, rj, b2, b, kid, p, need_phi, odd, lanes, PR, PI, eP, QR, QI, eQ, mR, sW,
               entered):
    """Edge i -> j's interval (:func:`_interval`) folded into its triangle's products and sums: X + iY
    into PR + iPI, its octant into eP and its moments into mR and sW where the edge enters the
    ball, PX + iPY into QR + iQI and its octant into eQ where the outside angle is needed; an edge
    whose line holds the foot (el = 0) adds nothing. Selects, not branches, so that a batch loop
    around it stays one vector body."""
    ok, X, Y, PX, PY, eo, rr, ww = _interval(el, ad, t0, t1, uui, uuj, ri, rj, b2, b, kid, p, need_phi, odd, lanes)
    psi = el != 0.0 and ok
    phi = el != 0.0 and need_phi
    QR, QI, eQ = (QR * PX - QI * PY, QR * PY + QI * PX, eQ + eo) if phi else (QR, QI, eQ)
    PR, PI = (PR * X - PI * Y, PR * Y + PI * X) if psi else (PR, PI)
    eP = eP + _octant(X, Y) if psi else eP
    mR = mR + rr if psi else mR
    sW = sW + ww if psi else sW
    return PR, PI, eP, QR, QI, eQ, mR, sW, entered or psi


@inlined_unchecked
def _piece(uu0, uu1, uu2, r0, r1, r2, t0_0, t1_0, ad_0, el_0, t0_1, t1_1, ad_1, el_1, t0_2, t1_2, ad_2, el_2, kid, p,
           need_phi, odd, lanes, sgn, ad, span, R, Wt):
    """Kernel piece p's part of :func:`_core`: its three edges' intervals, the Psi terms added to R and
    Wt, and the angle outside its ball (0 unless ``need_phi``)."""
    bb2 = _BR2[kid, p]
    bb = _BR[kid, p]
    acc = (1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, False)
    acc = _fold_edge(el_0, ad_0, t0_0, t1_0, uu0, uu1, r0, r1, bb2, bb, kid, p, need_phi, odd, lanes, *acc)
    acc = _fold_edge(el_1, ad_1, t0_1, t1_1, uu1, uu2, r1, r2, bb2, bb, kid, p, need_phi, odd, lanes, *acc)
    PR, PI, eP, QR, QI, eQ, mR, sW, entered = _fold_edge(el_2, ad_2, t0_2, t1_2, uu2, uu0, r2, r0, bb2, bb, kid, p,
                                                         need_phi, odd, lanes, *acc)
    if entered:
        psi = _unwrap_lanes(PR, PI, eP) if lanes else _unwrap(PR, PI, eP)  # sum of sig * Delta Psi
        if odd:
            R += sgn * (_poly(kid, _KPR, p, ad) * psi + mR)
            Wt += _poly(kid, _KPW, p, ad) * psi + sW
        else:
            R += sgn * (_GRID[kid, p] * psi + mR)
            Wt += sW
    phi = 0.0
    if need_phi:  # the angle outside this piece's ball, summed over the sub-triangles
        phi = span
        if entered or span < 0.0:
            phi = _unwrap_lanes(QR, QI, eQ) if lanes else _unwrap(QR, QI, eQ)
    return R, Wt, phi


@inlined_unchecked
def _core(uu0, uu1, uu2, r0, r1, r2, d, umin2, t0_0, t1_0, ad_0, el_0, t0_1, t1_1, ad_1, el_1, t0_2, t1_2, ad_2,
          el_2, kid, side, lanes):
    """(R_t, ∫_t W dA in units of h) of a triangle within h, from its :func:`_frame`. ``lanes`` (a
    literal) True: the form that :func:`_interval_batch` vectorises, where the kernel is a constant
    and LLVM turns every branch into a select; its atan2 and log give NaN where those of the
    scalar form call libm, and the same bits elsewhere, so that a triangle rounds alike in both."""
    ad = abs(d)
    sgn = _plane_sign(d, umin2, side)
    d = sgn * ad
    nb = _NB[kid]
    odd = _ODD[kid] != 0
    umax2 = fmax(fmax(uu0, uu1), uu2)
    pt = 1 if nb == 2 and ad >= 0.5 else 0
    # outside angles: needed only where some corner lies outside the piece's ball
    need_last = umax2 >= _BR2[kid, nb - 1]
    need_inner = nb == 2 and pt == 0 and umax2 >= _BR2[kid, 0]
    span = _span(el_0, el_1, el_2)
    # the pieces written out, outer first (a loop over two is one that LLVM would not unroll in the batch)
    R, Wt, phi_last = _piece(uu0, uu1, uu2, r0, r1, r2, t0_0, t1_0, ad_0, el_0, t0_1, t1_1, ad_1, el_1, t0_2, t1_2,
                             ad_2, el_2, kid, nb - 1, need_last, odd, lanes, sgn, ad, span, 0.0, 0.0)
    sphi0 = phi_last
    sphi1 = phi_last
    # the inner piece only where the plane cuts its ball: beyond it (pt = 1) every edge has c2 >= d2 >=
    # 0.25 = b2, so none enters, and need_inner is False: skipping it changes no bit
    if nb == 2 and pt == 0:
        R, Wt, sphi0 = _piece(uu0, uu1, uu2, r0, r1, r2, t0_0, t1_0, ad_0, el_0, t0_1, t1_1, ad_1, el_1, t0_2, t1_2,
                              ad_2, el_2, kid, np.int64(0), need_inner, odd, lanes, sgn, ad, span, R, Wt)
    # constant radial parts over the angles outside the balls
    if nb == 1:
        if need_last:
            R += (-d * (_GRSUM[kid] - _poly(kid, _GR, np.int64(0), ad)) + sgn * _GRI[kid, 0] * (1.0 - ad)) * sphi0
            Wt += (_GWSUM[kid] - _poly(kid, _GW, np.int64(0), ad)) * sphi0
    else:
        O1 = sphi1 if need_last else 0.0
        ndG_pt = -d * _poly(kid, _GR, pt, ad) - sgn * _GRI[kid, pt]
        GW_pt = _poly(kid, _GW, pt, ad)
        if need_last:
            R += (-d * (_GRSUM[kid] + _GRI[kid, nb - 1]) - ndG_pt) * O1
            Wt += (_GWSUM[kid] - GW_pt) * O1
        if pt == 0:
            O0 = sphi0 if need_inner else 0.0
            if O0 != O1:
                ndG_1 = -d * _poly(kid, _GR, np.int64(1), ad) - sgn * _GRI[kid, 1]
                R += (ndG_1 - ndG_pt) * (O0 - O1)
                Wt += (_poly(kid, _GW, np.int64(1), ad) - GW_pt) * (O0 - O1)
    if ad >= 1.0:  # the plane beyond h (a distance within h by rounding only)
        return 0.0, 0.0
    return R, Wt


@inner
def _corners(x0, x1, x2, a0, a1, a2, b0, b1, b2, c0, c1, c2, invh):
    """The corners relative to x, in units of h."""
    return ((a0 - x0) * invh, (a1 - x1) * invh, (a2 - x2) * invh, (b0 - x0) * invh, (b1 - x1) * invh,
            (b2 - x2) * invh, (c0 - x0) * invh, (c1 - x1) * invh, (c2 - x2) * invh)


@inlined
def _tri(x0, x1, x2, a0, a1, a2, b0, b1, b2, c0, c1, c2, invh, kid, side, lt01, lt12, lt20):
    """(R_t, ∫_t W dA in units of h, n0, n1, n2, dist^2 / h^2) of one triangle from raw coordinates:
    :func:`_frame` then :func:`_core`, as triangle_sum9 does over its batches (for numpy callers)."""
    u00, u01, u02, u10, u11, u12, u20, u21, u22 = _corners(x0, x1, x2, a0, a1, a2, b0, b1, b2, c0, c1, c2, invh)
    (n0, n1, n2, uu0, uu1, uu2, r0, r1, r2, d, umin2, t0_0, t1_0, ad_0, el_0, t0_1, t1_1, ad_1, el_1, t0_2, t1_2,
     ad_2, el_2, dist2) = _frame(u00, u01, u02, u10, u11, u12, u20, u21, u22, lt01, lt12, lt20)
    if not dist2 < 1.0:  # beyond h, or degenerate (NaN)
        return 0.0, 0.0, 0.0, 0.0, 0.0, dist2
    R, Wt = _core(uu0, uu1, uu2, r0, r1, r2, d, umin2, t0_0, t1_0, ad_0, el_0, t0_1, t1_1, ad_1, el_1, t0_2, t1_2,
                  ad_2, el_2, kid, side, False)
    return R, Wt, n0, n1, n2, dist2


@inlined
def _add_moments(q, w, m1, m2, m3):
    wq = w * q
    return m1 + wq, m2 + wq * q, m3 + wq * q * q


@inlined  # one call site
def _quadrature_moments(G00, G11, G22, G01, G02, G12):
    """Means of r^2, r^4, r^6 over the triangle by the 12-point rule, from the Gram matrix G_ij =
    u_i . u_j of its corners: at barycentric l, r^2 = sum l_i l_j G_ij. Within an orbit (a, a, b)
    the three points share a^2 (tr G + 2 sum_{i<j} G_ij) and differ by two terms (half the work
    of forming the points)."""
    T = G00 + G11 + G22
    U = G01 + G02 + G12
    S0 = G01 + G02
    S1 = G01 + G12
    S2 = G02 + G12
    m1 = 0.0
    m2 = 0.0
    m3 = 0.0
    for a, w in ((_QA1, _QW1), (_QA2, _QW2)):
        b = 1.0 - 2.0 * a
        base = a * a * (T + 2.0 * U)
        c1 = b * b - a * a
        c2 = 2.0 * a * (b - a)
        m1, m2, m3 = _add_moments(base + c1 * G00 + c2 * S0, w, m1, m2, m3)
        m1, m2, m3 = _add_moments(base + c1 * G11 + c2 * S1, w, m1, m2, m3)
        m1, m2, m3 = _add_moments(base + c1 * G22 + c2 * S2, w, m1, m2, m3)
    for p, q, r in ((_QB, _QC, _QD), (_QC, _QB, _QD), (_QB, _QD, _QC), (_QD, _QB, _QC), (_QC, _QD, _QB),
                    (_QD, _QC, _QB)):
        q2 = p * p * G00 + q * q * G11 + r * r * G22 + 2.0 * (p * q * G01 + p * r * G02 + q * r * G12)
        m1, m2, m3 = _add_moments(q2, _QW3, m1, m2, m3)
    return m1, m2, m3


@inner
def _in_ball_batch(buf, n, kid, tau2):
    """The first ``n`` triangles of the batch ``buf`` (rows as :data:`_B_U` .. :data:`_B_Y`), each
    wholly inside the ball, for a kernel that is one even polynomial (poly6): per triangle ok (1.0 or
    0.0), Rq, sw, N, X and Y into its output rows.

    The same R_t and ∫ W dA as :func:`_core`, in the other split of the potential: with F(r) =
    r^3 g(r^2), R_t = ∫_t g(r^2) (y - x)·n dA - F(1) Omega_t. The first part is a polynomial of
    degree 6 over the triangle, exact with the 12-point rule; Omega_t = 2 arg(X + iY), the Van
    Oosterom-Strackee form (Y the triple product, X = r0 r1 r2 + (u0·u1) r2 + (u0·u2) r1 +
    (u1·u2) r0), whose argument the caller sums over triangles with one atan2 per few of them.
    Rq = Y g_mean / 2, and the gradient term is -sw N (N = (b - a) x (c - a), units of h).
    Not ok: x within 10 tau of the triangle's plane (where ``side`` decides), or near an edge or
    corner line where the atan2's operands lose digits (_VOS_CLEAR2); the caller takes those
    through :func:`_core`. One loop without calls or exits over rows of one local buffer: LLVM
    vectorises it (8 triangles a step with AVX-512; 45 -> 20 ns a triangle on the bunny at h = 4
    edges, gathering included)."""
    gc0, gc1, gc2, gc3 = _EVG[kid, 0], _EVG[kid, 1], _EVG[kid, 2], _EVG[kid, 3]
    wc0, wc1, wc2, wc3 = _EVW[kid, 0], _EVW[kid, 1], _EVW[kid, 2], _EVW[kid, 3]
    for q in range(n):
        u00, u01, u02 = buf[q], buf[BALL + q], buf[2 * BALL + q]
        u10, u11, u12 = buf[3 * BALL + q], buf[4 * BALL + q], buf[5 * BALL + q]
        u20, u21, u22 = buf[6 * BALL + q], buf[7 * BALL + q], buf[8 * BALL + q]
        # edges from the world coordinates (exact to the corners' own rounding)
        e10, e11, e12 = buf[9 * BALL + q], buf[10 * BALL + q], buf[11 * BALL + q]
        e20, e21, e22 = buf[12 * BALL + q], buf[13 * BALL + q], buf[14 * BALL + q]
        uu0 = u00 * u00 + u01 * u01 + u02 * u02
        uu1 = u10 * u10 + u11 * u11 + u12 * u12
        uu2 = u20 * u20 + u21 * u21 + u22 * u22
        N0 = e11 * e22 - e12 * e21
        N1 = e12 * e20 - e10 * e22
        N2 = e10 * e21 - e11 * e20
        NN = N0 * N0 + N1 * N1 + N2 * N2
        # the triple product from the nearest corner: its error is eps |u_min| |N|
        first = uu0 <= uu1
        Y = (u00 * N0 + u01 * N1 + u02 * N2) if first else (u10 * N0 + u11 * N1 + u12 * N2)
        umin2 = uu0 if first else uu1
        if uu2 < umin2:
            Y = u20 * N0 + u21 * N1 + u22 * N2
            umin2 = uu2
        r0 = math.sqrt(uu0)
        r1 = math.sqrt(uu1)
        r2 = math.sqrt(uu2)
        P = r0 * r1 * r2
        G01 = u00 * u10 + u01 * u11 + u02 * u12
        G02 = u00 * u20 + u01 * u21 + u02 * u22
        G12 = u10 * u20 + u11 * u21 + u12 * u22
        X = P + G01 * r2 + G02 * r1 + G12 * r0
        # the angle's error is about eps (3 |u_min| |N| + 16 P) / |X + iY|: kept below ~1e-13
        ok = Y * Y > 100.0 * tau2 * NN and X * X + Y * Y >= _VOS_CLEAR2 * (9.0 * umin2 * NN + 256.0 * P * P)
        m1, m2, m3 = _quadrature_moments(uu0, uu1, uu2, G01, G02, G12)
        buf[_B_OK * BALL + q] = 1.0 if ok else 0.0
        buf[_B_RQ * BALL + q] = 0.5 * Y * (gc0 + gc1 * m1 + gc2 * m2 + gc3 * m3)
        buf[_B_SW * BALL + q] = 0.5 * (wc0 + wc1 * m1 + wc2 * m2 + wc3 * m3)
        buf[_B_N * BALL + q] = N0
        buf[(_B_N + 1) * BALL + q] = N1
        buf[(_B_N + 2) * BALL + q] = N2
        buf[_B_X * BALL + q] = X
        buf[_B_Y * BALL + q] = Y


@inlined
def _seg2(adv, ell, t0, t1):
    ts = 0.0
    if t0 > 0.0:
        ts = t0
    elif t1 < 0.0:
        ts = t1
    return adv * adv + ell * ell + ts * ts


# ---------------------------------------------------------------------------------------
# sums over triangles, points on the surface
# ---------------------------------------------------------------------------------------
@inner
def surface_tol(x0, x1, x2, h):
    """tau in units of h: x within tau of a triangle counts as on the surface (1e-11 h, or the
    rounding of x's own coordinates)."""
    return 1e-11 + 16.0 * _EPS * fmax(fmax(abs(x0), abs(x1)), abs(x2)) / h


@inlined
def _triangle_corners(ids, k, V, F):
    """(vertex ids of triangle ids[k] (unsigned: numba emits no negative-index wraparound for them),
    then its corners' 9 coordinates)."""
    t = ids[k]
    i = np.uint64(F[t, 0])
    j = np.uint64(F[t, 1])
    l = np.uint64(F[t, 2])
    return i, j, l, V[i, 0], V[i, 1], V[i, 2], V[j, 0], V[j, 1], V[j, 2], V[l, 0], V[l, 1], V[l, 2]


@inner
def _frame_batch(buf):
    """:func:`_frame` of the BATCH triangles in the batch rows of ``buf``, into their frame rows. Always
    all BATCH lanes (the caller fills the unused ones with a triangle beyond h): a constant trip count,
    which every vector width divides, so that every triangle is framed by the same vector code and
    none by a scalar remainder loop (the two triangles of an edge must round alike for their large
    terms to cancel)."""
    for q in range(BATCH):
        (n0, n1, n2, uu0, uu1, uu2, r0, r1, r2, d, umin2, t0_0, t1_0, ad_0, el_0, t0_1, t1_1, ad_1, el_1, t0_2,
         t1_2, ad_2, el_2, dist2) = _frame(
            buf[_T_U * BATCH + q], buf[(_T_U + 1) * BATCH + q], buf[(_T_U + 2) * BATCH + q],
            buf[(_T_U + 3) * BATCH + q], buf[(_T_U + 4) * BATCH + q], buf[(_T_U + 5) * BATCH + q],
            buf[(_T_U + 6) * BATCH + q], buf[(_T_U + 7) * BATCH + q], buf[(_T_U + 8) * BATCH + q],
            buf[_T_LT * BATCH + q] != 0.0, buf[(_T_LT + 1) * BATCH + q] != 0.0, buf[(_T_LT + 2) * BATCH + q] != 0.0)
        # one store per row (a loop over the tuple would index it through a switch, which stops LLVM)
        buf[_T_N * BATCH + q] = n0
        buf[(_T_N + 1) * BATCH + q] = n1
        buf[(_T_N + 2) * BATCH + q] = n2
        buf[_T_UU * BATCH + q] = uu0
        buf[(_T_UU + 1) * BATCH + q] = uu1
        buf[(_T_UU + 2) * BATCH + q] = uu2
        buf[_T_R * BATCH + q] = r0
        buf[(_T_R + 1) * BATCH + q] = r1
        buf[(_T_R + 2) * BATCH + q] = r2
        buf[_T_D * BATCH + q] = d
        buf[_T_UMIN2 * BATCH + q] = umin2
        buf[_T_EDGE * BATCH + q] = t0_0
        buf[(_T_EDGE + 1) * BATCH + q] = t1_0
        buf[(_T_EDGE + 2) * BATCH + q] = ad_0
        buf[(_T_EDGE + 3) * BATCH + q] = el_0
        buf[(_T_EDGE + 4) * BATCH + q] = t0_1
        buf[(_T_EDGE + 5) * BATCH + q] = t1_1
        buf[(_T_EDGE + 6) * BATCH + q] = ad_1
        buf[(_T_EDGE + 7) * BATCH + q] = el_1
        buf[(_T_EDGE + 8) * BATCH + q] = t0_2
        buf[(_T_EDGE + 9) * BATCH + q] = t1_2
        buf[(_T_EDGE + 10) * BATCH + q] = ad_2
        buf[(_T_EDGE + 11) * BATCH + q] = el_2
        buf[_T_D2 * BATCH + q] = dist2


@inner
def _interval_batch(buf, kid, side):
    """:func:`_core` (its ``lanes`` form) of each of the BATCH framed triangles in ``buf``, into its
    interval rows: R_t, ∫ W dA, and whether those are final (not NaN, where an atan2 or a log needs
    libm: the caller's scalar _core then takes the lane). One loop that LLVM vectorises, since
    ``kid`` is a literal here (one compiled copy per kernel). All BATCH lanes, as
    :func:`_frame_batch`; lanes whose triangle lies beyond h are computed and ignored."""
    for q in range(BATCH):
        e = _T_EDGE * BATCH + q
        R, Wt = _core(buf[_T_UU * BATCH + q], buf[(_T_UU + 1) * BATCH + q], buf[(_T_UU + 2) * BATCH + q],
                      buf[_T_R * BATCH + q], buf[(_T_R + 1) * BATCH + q], buf[(_T_R + 2) * BATCH + q],
                      buf[_T_D * BATCH + q], buf[_T_UMIN2 * BATCH + q], buf[e], buf[e + BATCH], buf[e + 2 * BATCH],
                      buf[e + 3 * BATCH], buf[e + 4 * BATCH], buf[e + 5 * BATCH], buf[e + 6 * BATCH],
                      buf[e + 7 * BATCH], buf[e + 8 * BATCH], buf[e + 9 * BATCH], buf[e + 10 * BATCH],
                      buf[e + 11 * BATCH], np.int64(kid), side, True)
        w = _T_IV * BATCH + q
        buf[w] = R
        buf[w + BATCH] = Wt
        buf[w + 2 * BATCH] = 1.0 if R == R and Wt == Wt else 0.0


@inner
def _add_batch(buf, nb, kid, tau2, R, g0, g1, g2, PR, PI, est, n_prod, ang, best):
    """The batch's ``nb`` in-ball triangles (:func:`_in_ball_batch`) added to triangle_sum9's running
    sums; the places (in the candidate list) of those the split cannot take go to row _B_REDO, for
    triangle_sum9 to frame with the rest (one copy of the sub-triangle code: both triangles of an
    edge must round alike for their large terms to cancel). Returns the sums and the number of those."""
    _in_ball_batch(buf, nb, kid, tau2)
    n_redo = 0
    for q in range(nb):
        if buf[_B_OK * BALL + q] == 0.0:
            buf[_B_REDO * BALL + n_redo] = buf[_B_K * BALL + q]
            n_redo += 1
            continue
        X = buf[_B_X * BALL + q]
        Y = buf[_B_Y * BALL + q]
        N0 = buf[_B_N * BALL + q]
        N1 = buf[(_B_N + 1) * BALL + q]
        N2 = buf[(_B_N + 2) * BALL + q]
        sw = buf[_B_SW * BALL + q]
        R += buf[_B_RQ * BALL + q]
        g0 -= sw * N0
        g1 -= sw * N1
        g2 -= sw * N2
        # the solid angles' arguments multiplied as complex numbers, one atan2 per 7 (octant
        # estimates, each within pi/8, then unwrap exactly)
        PR, PI = PR * X - PI * Y, PR * Y + PI * X
        est += _octant(X, Y)
        n_prod += 1
        if n_prod == 7:
            ang += _unwrap(PR, PI, est)
            PR, PI, est, n_prod = 1.0, 0.0, 0.0, np.int64(0)
        # |height| <= distance: a lower bound, and the triangle is within h (a division only when lower)
        NN = N0 * N0 + N1 * N1 + N2 * N2
        if Y * Y < best * NN:
            best = Y * Y / NN
    return R, g0, g1, g2, PR, PI, est, n_prod, ang, best, n_redo


@intrinsic
def _batch_buffer(typingctx):
    """An array of BATCH * _B_ROWS doubles on the caller's stack: no allocation (the runtime runs
    without numba's reference counting), and LLVM knows it aliases nothing else."""
    array = types.Array(types.float64, 1, "C")

    def codegen(context, builder, signature, args):
        n = BATCH * _B_ROWS
        data = cgutils.alloca_once(builder, context.get_value_type(types.float64), size=n)
        out = context.make_array(array)(context, builder)
        intp = context.get_value_type(types.intp)
        populate_array(out, data=data, shape=[intp(n)], strides=[intp(8)], itemsize=intp(8), meminfo=None)
        return out._getvalue()
    return array(), codegen


@inner
def triangle_sum9(x0, x1, x2, ids, n_ids, V, F, h, kernel, side):
    """(sum R_t, grad gamma' (3), min dist^2 / h^2) over the triangles F[ids[:n_ids]], without the
    solid indicator: a point on a triangle's plane (to rounding) takes the side ``side``, so the
    sum is the value at x only while min dist^2 >= tau^2 (:func:`surface_tol`: x not on the
    surface itself). Near the surface gamma' = ind + sum lies strictly in (0, 1), so a sum clear
    of 0 by more than its rounding gives the side: ind = 1 exactly when it is negative."""
    if n_ids == 0:
        return 0.0, 0.0, 0.0, 0.0, np.inf
    kid = np.int64(kernel.ndim - 1)  # (``kernel``: :func:`kernel_tag`)
    invh = 1.0 / h
    R = 0.0
    g0 = 0.0
    g1 = 0.0
    g2 = 0.0
    best = np.inf
    # the candidates wholly inside the ball (an even kernel) go to the in-ball split in batches
    # (_add_batch); the others, and the split's rejects, are framed in batches (_frame_batch), then
    # those within h go through _core
    even = _EVEN[kid] != 0
    buf = _batch_buffer()
    # the counters as np.int64: a literal 0 reaching a call would compile its callee once more
    nb = np.int64(0)
    ni = np.int64(0)
    n_redo = np.int64(0)
    q_redo = np.int64(0)
    tau2 = surface_tol(x0, x1, x2, h) ** 2
    PR = 1.0
    PI = 0.0
    est = 0.0
    n_prod = np.int64(0)
    ang = 0.0
    k = np.int64(0)
    while True:
        if nb == BATCH or (nb > 0 and q_redo >= n_redo and k >= n_ids and ni == 0):
            for q in range(nb, BATCH):  # unused lanes: a triangle beyond h
                for r, v in enumerate((4.0, 0.0, 0.0, 5.0, 0.0, 0.0, 4.0, 1.0, 0.0)):
                    buf[(_T_U + r) * BATCH + q] = v
            _frame_batch(buf)
            within = 0  # the rest of the form in the interval batch, unless few lanes would use it
            for q in range(nb):
                within += buf[_T_D2 * BATCH + q] < 1.0
            lanes = within > _FEW_LANES
            if lanes:  # a literal kernel id, for LLVM to fold its tables into the loop; numba keeps
                # the tag's own branch only
                if kernel.ndim == 1:
                    _interval_batch(buf, 0, side)
                elif kernel.ndim == 2:
                    _interval_batch(buf, 1, side)
                else:
                    _interval_batch(buf, 2, side)
            for q in range(nb):
                dist2 = buf[_T_D2 * BATCH + q]
                if dist2 < best:  # (a degenerate triangle's NaN is never taken)
                    best = dist2
                if not dist2 < 1.0:  # beyond h, or degenerate
                    continue
                o = _T_IV * BATCH + q
                e = _T_EDGE * BATCH + q
                if lanes and buf[o + 2 * BATCH] != 0.0:  # the batch's whole answer
                    r, wt = buf[o], buf[o + BATCH]
                else:
                    r, wt = _core(buf[_T_UU * BATCH + q], buf[(_T_UU + 1) * BATCH + q],
                                  buf[(_T_UU + 2) * BATCH + q], buf[_T_R * BATCH + q], buf[(_T_R + 1) * BATCH + q],
                                  buf[(_T_R + 2) * BATCH + q], buf[_T_D * BATCH + q], buf[_T_UMIN2 * BATCH + q],
                                  buf[e], buf[e + BATCH], buf[e + 2 * BATCH], buf[e + 3 * BATCH], buf[e + 4 * BATCH],
                                  buf[e + 5 * BATCH], buf[e + 6 * BATCH], buf[e + 7 * BATCH], buf[e + 8 * BATCH],
                                  buf[e + 9 * BATCH], buf[e + 10 * BATCH], buf[e + 11 * BATCH], kid, side, False)
                R += r
                g0 -= wt * buf[_T_N * BATCH + q]
                g1 -= wt * buf[(_T_N + 1) * BATCH + q]
                g2 -= wt * buf[(_T_N + 2) * BATCH + q]
            nb = np.int64(0)
            continue
        # the in-ball batch's rejects first, then the list, then the last in-ball batch
        if q_redo < n_redo:
            t = np.int64(buf[_B_REDO * BALL + q_redo])
            ci, cj, cl, a0, a1, a2, b0, b1, b2, c0, c1, c2 = _triangle_corners(ids, t, V, F)
            q_redo += 1
            ball = False
        elif k < n_ids:
            ci, cj, cl, a0, a1, a2, b0, b1, b2, c0, c1, c2 = _triangle_corners(ids, k, V, F)
            t = k
            k += 1
            ball = even
        elif ni > 0:
            R, g0, g1, g2, PR, PI, est, n_prod, ang, best, n_redo = _add_batch(
                buf, ni, kid, tau2, R, g0, g1, g2, PR, PI, est, n_prod, ang, best)
            ni = np.int64(0)
            q_redo = np.int64(0)
            continue
        else:
            break
        u00, u01, u02, u10, u11, u12, u20, u21, u22 = _corners(x0, x1, x2, a0, a1, a2, b0, b1, b2, c0, c1, c2, invh)
        if ball and (u00 * u00 + u01 * u01 + u02 * u02 < 1.0 and u10 * u10 + u11 * u11 + u12 * u12 < 1.0
                     and u20 * u20 + u21 * u21 + u22 * u22 < 1.0):
            # edges from the world coordinates (exact to the corners' own rounding)
            for r, v in enumerate((u00, u01, u02, u10, u11, u12, u20, u21, u22, (b0 - a0) * invh, (b1 - a1) * invh,
                                   (b2 - a2) * invh, (c0 - a0) * invh, (c1 - a1) * invh, (c2 - a2) * invh,
                                   float(t))):
                buf[(_B_U + r) * BALL + ni] = v
            ni += 1
            if ni == BALL:
                R, g0, g1, g2, PR, PI, est, n_prod, ang, best, n_redo = _add_batch(
                    buf, ni, kid, tau2, R, g0, g1, g2, PR, PI, est, n_prod, ang, best)
                ni = np.int64(0)
                q_redo = np.int64(0)
            continue
        for r, v in enumerate((u00, u01, u02, u10, u11, u12, u20, u21, u22, 1.0 if ci < cj else 0.0,
                               1.0 if cj < cl else 0.0, 1.0 if cl < ci else 0.0)):
            buf[(_T_U + r) * BATCH + nb] = v
        nb += 1
    if n_prod > 0:
        ang += _unwrap(PR, PI, est)
    R -= 2.0 * _F1[kid] * ang
    return R, g0 * invh, g1 * invh, g2 * invh, best


@inner
def _pseudo_normal(x0, x1, x2, ids, n_ids, V, F, h, tau2):
    """Angle-weighted normal of the features nearest to x over the triangles within sqrt(tau2) h:
    each triangle's normal weighted by its angle at its own nearest point (2 pi face, pi edge,
    the corner angle at a corner). Scalar code: it allocates nothing (the runtime runs it with
    reference counting off)."""
    invh = 1.0 / h
    N0 = 0.0
    N1 = 0.0
    N2 = 0.0
    for k in range(n_ids):
        t = ids[k]
        # corners relative to x, in units of h
        ux = ((V[F[t, 0], 0] - x0) * invh, (V[F[t, 1], 0] - x0) * invh, (V[F[t, 2], 0] - x0) * invh)
        uy = ((V[F[t, 0], 1] - x1) * invh, (V[F[t, 1], 1] - x1) * invh, (V[F[t, 2], 1] - x1) * invh)
        uz = ((V[F[t, 0], 2] - x2) * invh, (V[F[t, 1], 2] - x2) * invh, (V[F[t, 2], 2] - x2) * invh)
        ax, ay, az = ux[1] - ux[0], uy[1] - uy[0], uz[1] - uz[0]
        bx, by, bz = ux[2] - ux[0], uy[2] - uy[0], uz[2] - uz[0]
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        ln = math.sqrt(nx * nx + ny * ny + nz * nz)
        nx, ny, nz = nx / ln, ny / ln, nz / ln
        # nearest feature: face interior, edge interior or a corner, decided with the tolerance tau:
        # a point within tau of an edge (a corner) counts as on it for every triangle there, or
        # the two triangles of an edge could weigh it as face and as edge (a skewed normal that
        # fails to separate the sides at a sharp edge)
        tau = math.sqrt(tau2)
        best = np.inf
        kind = 0
        which = 0
        inside = True
        for c in range(3):
            d = (c + 1) % 3
            ex, ey, ez = ux[d] - ux[c], uy[d] - uy[c], uz[d] - uz[c]
            L2 = ex * ex + ey * ey + ez * ez
            s = -(ux[c] * ex + uy[c] * ey + uz[c] * ez) / L2
            s = fmin(fmax(s, 0.0), 1.0)
            px, py, pz = ux[c] + s * ex, uy[c] + s * ey, uz[c] + s * ez
            q2 = px * px + py * py + pz * pz
            # (edge) x (point - corner) is along +n when x is inside
            sx = ey * -uz[c] - ez * -uy[c]
            sy = ez * -ux[c] - ex * -uz[c]
            sz = ex * -uy[c] - ey * -ux[c]
            if sx * nx + sy * ny + sz * nz < 0.0:
                inside = False
            if q2 < best:
                best = q2
                L = math.sqrt(L2)
                if s * L <= tau:
                    kind, which = 2, c
                elif (1.0 - s) * L <= tau:
                    kind, which = 2, d
                else:
                    kind, which = 1, c
        dn = -(ux[0] * nx + uy[0] * ny + uz[0] * nz)
        # the face interior only where the boundary is clearly farther than the plane
        if inside and math.sqrt(best) - abs(dn) > tau:
            best = dn * dn
            kind = 0
        if best >= tau2:
            continue
        if kind == 0:
            wgt = _TWO_PI
        elif kind == 1:
            wgt = math.pi
        else:
            o, p = (which + 1) % 3, (which + 2) % 3
            ox, oy, oz = ux[o] - ux[which], uy[o] - uy[which], uz[o] - uz[which]
            ix, iy, iz = ux[p] - ux[which], uy[p] - uy[which], uz[p] - uz[which]
            cx, cy, cz = oy * iz - oz * iy, oz * ix - ox * iz, ox * iy - oy * ix
            wgt = math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), ox * ix + oy * iy + oz * iz)
        N0 += wgt * nx
        N1 += wgt * ny
        N2 += wgt * nz
    return N0, N1, N2


@inner
def solid_fraction9(x0, x1, x2, ids, n_ids, V, F, h, kernel, inside):
    """(gamma', d gamma'/dx, d gamma'/dy, d gamma'/dz) at x = (x0, x1, x2) from the triangles
    F[ids[:n_ids]] (a superset of those within h is fine) plus the indicator ind = 1 if ``inside``
    (x in the solid) else 0, for the kernel :func:`kernel_tag`.  Points within ~1e-11 h of the
    surface get the continuous two-sided value (``inside`` is then irrelevant)."""
    ind = 1.0 if inside else 0.0
    side = -1.0 if inside else 1.0
    R, g0, g1, g2, best = triangle_sum9(x0, x1, x2, ids, n_ids, V, F, h, kernel, side)
    tau = surface_tol(x0, x1, x2, h)
    if best >= tau * tau:
        return ind + R, g0, g1, g2
    # on the surface (within rounding): mean of the two sides along the pseudo-normal, or along a
    # fixed generic direction where its step does not clear the surface (a point on one face within
    # a few tau of another face that the step runs parallel to: next to an edge, or at coordinates
    # large against h, where tau is wide)
    N0, N1, N2 = _pseudo_normal(x0, x1, x2, ids, n_ids, V, F, h, tau * tau)
    nn = math.sqrt(N0 * N0 + N1 * N1 + N2 * N2)
    clear = (5.0 * tau) ** 2
    # offsets of 100 tau and up: a sharp edge (a knife of 1 degree) needs a longer step along its
    # bisector before the inner point clears both faces; the mean's error is O(eta^2), so the step
    # stays below ETA_MAX
    eta = 100.0 * tau
    for grow in range(6):
        if grow > 0 and eta > ETA_MAX:
            break
        s = eta * h
        for k in range(4):
            if k == 0:
                if nn == 0.0:
                    continue
                u0, u1, u2 = N0 / nn, N1 / nn, N2 / nn
            else:
                u0, u1, u2 = _GENERIC[k - 1, 0], _GENERIC[k - 1, 1], _GENERIC[k - 1, 2]
            Rp, gp0, gp1, gp2, bp = triangle_sum9(x0 + s * u0, x1 + s * u1, x2 + s * u2, ids, n_ids, V, F, h,
                                                  kernel, 1.0)
            Rm, gm0, gm1, gm2, bm = triangle_sum9(x0 - s * u0, x1 - s * u1, x2 - s * u2, ids, n_ids, V, F, h,
                                                  kernel, -1.0)
            if bp > clear and bm > clear:
                # near the surface gamma' lies strictly in (0, 1), so the sign of R is the side: an
                # offset that crossed a second sheet (a knife thinner than the offset) stays right
                vp = Rp + (1.0 if Rp < 0.0 else 0.0)
                vm = Rm + (1.0 if Rm < 0.0 else 0.0)
                return 0.5 * (vp + vm), 0.5 * (gp0 + gm0), 0.5 * (gp1 + gm1), 0.5 * (gp2 + gm2)
        eta *= 10.0
    # a surface folded onto itself within ETA_MAX: the one-sided value
    return ind + R, g0, g1, g2
