"""Exact per-triangle reference for the solid fraction gamma' = |solid|, gamma = 1 - gamma' and grad gamma.

This module owns the semi-analytic "exact reference" of docs/method.md §6 for a closed,
consistently oriented triangle mesh (face normals out of the solid, into the
fluid), and the per-triangle integration engine that :mod:`sphprep.exact.cone` reuses.

Method.  With F(r) = ∫_0^r W s^2 ds (F = F(h) = 1/(4π) beyond h), the field
Phi'(y) = (F(r) - F(h)) (y - x)/r^3, r = |y - x|, has div Phi' = W - delta_x and
vanishes for r >= h, so for every point x

    gamma'(x) = ind(x) + sum over triangles t within h of x of R_t(x),
    R_t(x) = ∫_{t ∩ ball} (F(r) - F(h)) (y - x)·n_t / r^3 dA,

with ind the solid indicator.  Triangles farther than h contribute nothing (the
F(h) part of their flux is what the indicator stands for), so only triangles
within h are integrated, found with a cKDTree over triangle centroids (one tree
per size class, query radius h + the class's largest bounding radius) and kept
by their exact distance.  Each triangle is split into the three sub-triangles
(foot point q, a_i, a_{i+1}) (signed by the side of the edge line q is on).  In
a sub-triangle, with d the signed height of x over the plane, l the distance of
q to the edge line and t the position along the edge (r^2 = d^2 + l^2 + t^2 on
the edge, dphi = l dt/(l^2 + t^2)), the radial integral is closed form (F is a
piecewise polynomial), and so is the remaining angular one:
I_m = ∫ r^m dphi obeys I_m = J_{m-2} + d^2 I_{m-2} with J_k = l ∫ r^k dt
(polynomials, plus asinh for odd k), and I_{-1} = atan(|d| t/(l r))/|d|.  The
F(h) (solid-angle) part enters only as
Psi = atan(t/l) - atan(|d| t/(l r)) = atan(t l (l^2+t^2) / ((r+|d|)(l^2 r + |d| t^2))),
a form without cancellation, computed from the same distances as the rest, so
the two large terms cancel exactly near edges (docs/method.md §6 pitfall).  The result
is exact up to rounding (measured 1e-14, tests/test_reference.py); there is
no quadrature.  The gradient grad gamma = ∮ W n dA over surface ∩ ball uses the
same machinery with ∫ W r dr in place of ∫ (F - F(h))/r^2 dr.

Indicator.  ind(x) is 1 on the back side of the surface sheet nearest to x:
the sign of (x - c)·N with c the nearest surface point and N the angle-weighted
pseudo-normal of the feature c lies on (face normal, sum of the two face
normals at an edge, angle-weighted sum over the incident fan at a vertex).  For
a closed edge-manifold mesh that does not intersect itself this equals the
clipped winding number w(x) + c of docs/architecture.md and is exact
(Baerentzen & Aanaes 2005); a vertex where several fans touch gets one
pseudo-normal per fan.  It needs only the nearest triangle, which for points
within h of the surface is among the triangles integrated anyway (farther points
get an exact nearest-triangle search).  Points within rounding of the surface
(distance < ``tau`` = 1e-11 h + 1e3 eps |coordinates|/h) have no reliable side;
there gamma' is continuous with a Lipschitz gradient, so the mean of the values
at x ± eta N (eta = 100 tau, N the surface's angle-weighted normal at x) is
returned, which differs from gamma'(x) by O(eta^2) (~1e-17 here).  Points on a
face, edge or vertex thus get the limit from both sides (1/2 on a face, the
dihedral or solid-angle fraction at edges and vertices).

Rounding near edges: each sub-triangle's distances come from the point's
perpendicular offset from its edge line, taken at the edge's corner nearer to the
point, so the two triangles of an edge see the point at bitwise the same place
relative to it; with that, the result stays at ~1e-14 down to 1e-13 h from an edge
or vertex of a mesh whose edges are 100 h long (measured).

Accuracy and speed are measured in tests/test_reference.py and
benchmarks/bench_reference.py.  Limits: the mesh must be closed and
edge-manifold with consistent orientation (refused otherwise) and must not
intersect itself (not checked: the indicator would be that of the nearest
sheet); every length is scaled by 1/h internally.
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from sphprep.errors import SphprepError, check_h
from sphprep.exact.kernels import Kernel
from sphprep.geometry import angle_weighted_normals, directed_edge_twins, edge_pseudonormals

__all__ = ["Reference", "gamma", "gamma_solid", "gamma_gradient", "mesh_arrays"]

# ---------------------------------------------------------------------------------------
# kernels as piecewise polynomials in q = r/h (h = 1 inside this module)
# ---------------------------------------------------------------------------------------
_C6 = 315.0 / (64.0 * np.pi)
_KC = 8.0 / np.pi
_CW = 21.0 / (2.0 * np.pi)
#: kernel name -> (piece boundaries in q, W coefficients of q^0, q^1, ... per piece)
_W_PIECES: dict[str, tuple[list[float], list[list[float]]]] = {
    "poly6": ([0.0, 1.0], [[_C6, 0.0, -3 * _C6, 0.0, 3 * _C6, 0.0, -_C6]]),
    "cubic": ([0.0, 0.5, 1.0], [[_KC, 0.0, -6 * _KC, 6 * _KC], [2 * _KC, -6 * _KC, 6 * _KC, -2 * _KC]]),
    "wendland": ([0.0, 1.0], [[_CW, 0.0, -10 * _CW, 20 * _CW, -15 * _CW, 4 * _CW]]),
}
_NPOW = 9  # polynomial coefficients of r^0 .. r^8 are stored
_NEXT = np.array([1, 2, 0])  # corner i -> i + 1


def _polyval(coef: np.ndarray, r: np.ndarray) -> np.ndarray:
    """sum_m coef[m] r^m (Horner), coef broadcast against r on the leading axis."""
    out = np.zeros_like(r)
    for m in range(coef.shape[-1] - 1, -1, -1):
        out = out * r + coef[..., m]
    return out


@dataclass(frozen=True)
class Radial:
    """The radial antiderivatives of one kernel (h = 1) as continuous piecewise polynomials.

    ``gR``: coefficients of G_R(r) = ∫ (F(r) - F(1))/r^2 dr without its 1/r part, whose
    coefficient is ``gR_inv``; ``gW``: G_W(r) = ∫ W(r) r dr.  Piece p covers
    [breaks[p], breaks[p+1]].  ``odd`` says whether odd powers occur (they need asinh).
    """

    name: str
    breaks: np.ndarray  # (n+1,)
    w: np.ndarray  # (n, 9) W coefficients
    f: np.ndarray  # (n, 10) F coefficients (r^0..r^9)
    gR: np.ndarray  # (n, 9)
    gR_inv: np.ndarray  # (n,)
    gW: np.ndarray  # (n, 9)
    F1: float
    max_power: int
    odd: bool

    @property
    def n(self) -> int:
        return len(self.breaks) - 1

    def piece(self, r: np.ndarray) -> np.ndarray:
        """Index of the piece that contains each radius (clamped to the valid range)."""
        return np.clip(np.searchsorted(self.breaks, r, side="right") - 1, 0, self.n - 1)

    def W(self, r) -> np.ndarray:
        """The kernel W(r) for h = 1 (0 beyond 1), from the polynomial pieces."""
        r = np.asarray(r, float)
        return np.where(r < 1.0, _polyval(self.w[self.piece(r)], r), 0.0)

    def F(self, r) -> np.ndarray:
        """F(r) = ∫_0^r W s^2 ds (F(1) beyond 1), from the polynomial pieces."""
        r = np.minimum(np.asarray(r, float), 1.0)
        return _polyval(self.f[self.piece(r)], r)

    def G_R(self, r) -> np.ndarray:
        """∫ (F - F(1))/r^2 dr, continuous, constant beyond 1."""
        r = np.minimum(np.asarray(r, float), 1.0)
        p = self.piece(r)
        return _polyval(self.gR[p], r) + self.gR_inv[p] / r

    def G_W(self, r) -> np.ndarray:
        """∫ W r dr, continuous, constant beyond 1."""
        r = np.minimum(np.asarray(r, float), 1.0)
        return _polyval(self.gW[self.piece(r)], r)


_RADIAL_CACHE: dict[str, Radial] = {}


def radial_for(kernel: str | Kernel) -> Radial:
    """The :class:`Radial` of a kernel given by name or as a :class:`~sphprep.exact.kernels.Kernel`."""
    name = (kernel.name if isinstance(kernel, Kernel) else str(kernel)).lower()
    if name in _RADIAL_CACHE:
        return _RADIAL_CACHE[name]
    if name not in _W_PIECES:
        raise SphprepError(f"the exact reference has no polynomial form for kernel {name!r}; "
                           f"use one of {', '.join(_W_PIECES)}")
    breaks, wlist = _W_PIECES[name]
    n = len(wlist)
    w = np.zeros((n, _NPOW))
    for p, coefs in enumerate(wlist):
        w[p, : len(coefs)] = coefs
    k = np.arange(_NPOW - 2)  # W powers that can occur (r^0..r^6)
    f = np.zeros((n, _NPOW + 1))
    gR = np.zeros((n, _NPOW))
    gW = np.zeros((n, _NPOW))
    f[:, k + 3] = w[:, k] / (k + 3)
    gW[:, k + 2] = w[:, k] / (k + 2)
    gR[:, k + 2] = w[:, k] / ((k + 3) * (k + 2))
    # integration constants: F, G_W and G_R continuous across the piece boundaries
    for p in range(1, n):
        b = breaks[p]
        f[p, 0] = _polyval(f[p - 1], np.float64(b)) - _polyval(f[p], np.float64(b))
        gW[p, 0] = _polyval(gW[p - 1], np.float64(b)) - _polyval(gW[p], np.float64(b))
    F1 = float(_polyval(f[n - 1], np.float64(1.0)))
    gR_inv = F1 - f[:, 0]  # ∫ (f0 - F1) r^-2 dr = (F1 - f0)/r
    for p in range(1, n):
        b = breaks[p]
        left = _polyval(gR[p - 1], np.float64(b)) + gR_inv[p - 1] / b
        right = _polyval(gR[p], np.float64(b)) + gR_inv[p] / b
        gR[p, 0] = left - right
    used = (np.abs(gR[:, 1:]) + np.abs(gW[:, 1:])).max(axis=0) > 0
    powers = np.nonzero(used)[0] + 1
    rad = Radial(name, np.asarray(breaks, float), w, f, gR, gR_inv, gW, F1,
                 int(powers.max()), bool(np.any(powers % 2 == 1)))
    _RADIAL_CACHE[name] = rad
    return rad


# ---------------------------------------------------------------------------------------
# the engine: one sub-triangle (foot point, a, b) ∩ ball, closed form
# ---------------------------------------------------------------------------------------
def _moment_sums(tt, ell, d2, ad, c2, rad: Radial, coef_sets):
    """Sums over m of coef[p, m] D_m(t) at the points tt, for every piece p and coefficient set.

    D_m(t) = ∫^t (r^m - |d|^m) dphi (antiderivative in t, r^2 = c^2 + t^2) obeys
    D_m = l K_{m-2} + d^2 D_{m-2}, D_0 = 0, D_1 = l K_{-1} - |d| Psi, with
    K_k = ∫^t r^k dt = (t r^k + k c^2 K_{k-2})/(k+1), K_0 = t, K_{-1} = asinh(t/c).
    tt (k, E), the rest (E,).  Returns (list of (n, k, E) sums, Psi (k, E)) where
    Psi = atan(t/l) - atan(|d| t/(l r)) is the solid-angle antiderivative.
    """
    r2 = c2 + tt * tt
    r = np.sqrt(r2)
    e2 = ell * ell
    with np.errstate(invalid="ignore", divide="ignore"):
        psi = np.arctan2(tt * ell * (e2 + tt * tt), (r + ad) * (e2 * r + ad * tt * tt))
    sums = [np.zeros((rad.n,) + tt.shape) for _ in coef_sets]

    def add(m, Dm):
        for acc, cf in zip(sums, coef_sets):
            c = cf[:, m]
            if np.any(c != 0.0):
                acc += c[:, None, None] * Dm[None]

    K, rk, Dm = tt, None, None
    for m in range(2, rad.max_power + 1, 2):
        Dm = ell * K if Dm is None else ell * K + d2 * Dm
        add(m, Dm)
        rk = r2 if rk is None else rk * r2
        K = (tt * rk + m * c2 * K) / (m + 1)
    if rad.odd:
        c = np.sqrt(c2)
        with np.errstate(invalid="ignore", divide="ignore"):
            K = np.where(c > 0, np.arcsinh(tt / np.where(c > 0, c, 1.0)), 0.0)  # K_{-1}
        Dm = ell * K - ad * psi
        add(1, Dm)
        rk = 1.0 / np.where(r > 0, r, 1.0)
        for m in range(3, rad.max_power + 1, 2):
            rk = rk * r2  # r^(m-2)
            K = (tt * rk + (m - 2) * c2 * K) / (m - 1)  # K_{m-2}
            Dm = ell * K + d2 * Dm
            add(m, Dm)
    return sums, psi


def sub_triangle_integrals(sgn, ad, ell, t0, t1, rad: Radial, want_R: bool = True, want_W: bool = True):
    """Unsigned integrals over the sub-triangle (foot q, a, b) ∩ unit ball, all arrays (E,).

    The point is at height d = sgn * ad over the plane; q lies at distance ``ell`` >= 0 from
    the edge line, and the edge runs from t0 to t1 > t0 (t measured from q's perpendicular
    foot on the line).  Returns (R, Wint): R = ∫ (F(r) - F(1)) (y - x)·n / r^3 dA and
    Wint = ∫ W(r) dA over the sub-triangle inside the unit ball (n the plane normal, d > 0
    on its side), or None for what was not asked for.

    Along the edge the slots between t0, the points where the edge crosses the spheres
    r = breaks[1:] and t1 are: outside the ball (the radial integral ends at r = 1, so the
    integrand is constant in phi), then kernel pieces n-1 .. 0 .. n-1, then outside again.
    """
    d = sgn * ad
    d2 = ad * ad
    c2 = d2 + ell * ell
    nb = rad.n
    tb = np.sqrt(np.maximum(rad.breaks[1:, None] ** 2 - c2, 0.0))  # (nb, E) where the edge crosses r = b
    P = np.clip(np.concatenate([-tb[::-1], tb], axis=0), t0, t1)  # (2nb, E) increasing along t
    th = tb[-1]
    tt = np.clip(P, -th, th)  # moments are only needed inside the ball; keeps them bounded
    dA = np.diff(np.arctan2(np.concatenate([t0[None], P, t1[None]], axis=0), ell), axis=0)  # (2nb+1, E)
    sets = ([rad.gR] if want_R else []) + ([rad.gW] if want_W else [])
    sums, psi = _moment_sums(tt, ell, d2, ad, c2, rad, sets)
    slots = np.abs(np.arange(1, 2 * nb) - nb)  # piece of each non-constant slot k = 1 .. 2nb-1
    ks = np.arange(1, 2 * nb)

    def slot_diff(S):  # S (nb, 2nb, E) -> sum over non-constant slots of S[p_k, k] - S[p_k, k-1]
        return (S[slots, ks] - S[slots, ks - 1]).sum(axis=0)

    ad1 = np.minimum(ad, 1.0)
    dA_const = dA[0] + dA[-1]
    inball = ad < 1.0
    R = W = None
    if want_R:
        S = sums.pop(0)
        R = -d * slot_diff(S) + sgn * (rad.gR_inv[slots][:, None] * np.diff(psi, axis=0)).sum(axis=0)
        # -d G_p(|d|) per piece (its 1/r part as -sign(d) g_inv, finite as d -> 0)
        negdG = -d * _polyval(rad.gR[:, None, :], ad1[None]) - sgn * rad.gR_inv[:, None]  # (nb, E)
        if nb == 1:
            negdG_true = negdG[0]
        else:  # slots whose polynomial is not the one that holds at |d|
            negdG_true = np.take_along_axis(negdG, rad.piece(ad1)[None], axis=0)[0]
            R = R + ((negdG[slots] - negdG_true) * dA[1:-1]).sum(axis=0)
        negdG_one = -d * (rad.gR[-1].sum() + rad.gR_inv[-1])
        R = np.where(inball, R + (negdG_one - negdG_true) * dA_const, 0.0)
    if want_W:
        W = slot_diff(sums.pop(0))
        GW = _polyval(rad.gW[:, None, :], ad1[None])  # (nb, E)
        if nb == 1:
            GW_true = GW[0]
        else:
            GW_true = np.take_along_axis(GW, rad.piece(ad1)[None], axis=0)[0]
            W = W + ((GW[slots] - GW_true) * dA[1:-1]).sum(axis=0)
        W = np.where(inball, W + (rad.gW[-1].sum() - GW_true) * dA_const, 0.0)
    return R, W


@dataclass
class Local:
    """Local quantities of (point, triangle) pairs, all from the corners relative to the point.

    ``d`` (M,) signed height over the plane (from the corner nearest to the point);
    per edge i (a_i -> a_{i+1}), arrays (M,3): ``ad`` |height|, ``ell_s`` signed in-plane
    distance of the foot point from the edge line (> 0 on the triangle's side), ``t0``,
    ``t1`` the corners' positions along the edge measured from the foot's projection;
    ``w`` (M,3,3) the vector from the point to the edge line.
    """

    d: np.ndarray
    ad: np.ndarray
    ell_s: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    w: np.ndarray | None

    def take(self, mask, with_w: bool = True) -> "Local":
        """The pairs selected by ``mask`` (``w`` left out unless asked for: the integrals do not use it)."""
        return Local(self.d[mask], self.ad[mask], self.ell_s[mask], self.t0[mask], self.t1[mask],
                     self.w[mask] if with_w else None)


def triangle_local(u, n, tau, mvec, vid=None) -> Local:
    """:class:`Local` quantities of pairs: corners ``u`` (M,3,3) relative to the point, unit normal ``n`` (M,3).

    ``tau`` (M,3,3) unit edge directions a_i -> a_{i+1}, ``mvec`` (M,3,3) = n x tau (in the
    plane, into the triangle); ``vid`` (M,3) optional global corner ids.  Each edge's
    quantities come from the perpendicular offset of the point from that edge line taken
    at the edge's corner nearer to the point (ties broken by ``vid``), so two triangles
    sharing an edge see the point at bitwise the same place relative to it: their large
    solid-angle terms then cancel to rounding even 1e-12 h from the edge.
    """
    uu = np.einsum("mik,mik->mi", u, u)
    rows = np.arange(len(u))
    d = -np.einsum("mk,mk->m", u[rows, np.argmin(uu, axis=1)], n)
    uj = u[:, _NEXT]
    uuj = uu[:, _NEXT]
    t0 = np.einsum("mik,mik->mi", tau, u)
    t1 = np.einsum("mik,mik->mi", tau, uj)
    first = uu < uuj
    if vid is not None:
        first |= (uu == uuj) & (vid < vid[:, _NEXT])
    w = np.where(first[..., None], u, uj) - np.where(first, t0, t1)[..., None] * tau
    ad = np.abs(np.einsum("mik,mk->mi", w, n))
    ell_s = -np.einsum("mik,mik->mi", mvec, w)
    return Local(d, ad, ell_s, t0, t1, w)


def triangle_integrals(loc: Local, rad: Radial, want_R: bool = True, want_W: bool = True):
    """Sum the three signed sub-triangles: (R_t, ∫_t W dA) per pair, unit ball, (M,) each."""
    M = len(loc.d)
    sig = np.sign(loc.ell_s).reshape(-1)
    R, W = sub_triangle_integrals(np.repeat(np.sign(loc.d), 3), loc.ad.reshape(-1), np.abs(loc.ell_s).reshape(-1),
                                  loc.t0.reshape(-1), loc.t1.reshape(-1), rad, want_R, want_W)
    R = (sig * R).reshape(M, 3).sum(axis=1) if want_R else None
    W = (sig * W).reshape(M, 3).sum(axis=1) if want_W else None
    return R, W


def triangle_distance2(loc: Local):
    """Squared point-triangle distance and the nearest feature.

    Returns (dist2 (M,), k (M,) index of the nearest edge (-1 when the foot point is
    inside), tstar (M,) nearest position along it, code (M,): 0 face, 1 edge interior,
    2 corner k, 3 corner k+1).
    """
    inside = np.all(loc.ell_s >= 0.0, axis=1)
    tstar = np.clip(0.0, loc.t0, loc.t1)
    seg2 = np.einsum("mik,mik->mi", loc.w, loc.w) + tstar * tstar
    k = np.argmin(seg2, axis=1)
    rows = np.arange(len(loc.d))
    ts = tstar[rows, k]
    dist2 = np.where(inside, loc.d * loc.d, seg2[rows, k])
    code = np.where(ts <= loc.t0[rows, k], 2, np.where(ts >= loc.t1[rows, k], 3, 1))
    code = np.where(inside, 0, code)
    return dist2, np.where(inside, -1, k), ts, code


def _nearest_pair(I, dist2, n_points):
    """Index of one pair of least dist2 for every point index that occurs in I (no sorting)."""
    best = np.full(n_points, np.inf)
    np.minimum.at(best, I, dist2)
    cand = np.nonzero(dist2 == best[I])[0]
    pick = np.full(n_points, -1)
    pick[I[cand]] = cand  # ties: any of them (equally near features agree on the side)
    return pick[pick >= 0]


# ---------------------------------------------------------------------------------------
# mesh input
# ---------------------------------------------------------------------------------------
def mesh_arrays(scene_or_mesh: Any) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V,3) float64, faces (F,3) int64) of a Scene, a trimesh.Trimesh or a (vertices, faces) pair."""
    obj = scene_or_mesh
    if isinstance(obj, (tuple, list)) and len(obj) == 2:
        v, f = obj
    elif hasattr(obj, "vertices") and hasattr(obj, "faces"):
        v, f = obj.vertices, obj.faces
    else:
        raise SphprepError("expected a Scene, a trimesh.Trimesh or a (vertices, faces) pair for the mesh")
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or not np.all(np.isfinite(v)):
        raise SphprepError(f"mesh vertices must be a finite (V,3) array, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.issubdtype(f.dtype, np.integer):
        raise SphprepError(f"mesh faces must be a non-empty (F,3) integer array, got shape {f.shape} ({f.dtype})")
    if f.min() < 0 or f.max() >= len(v):
        raise SphprepError("mesh faces reference vertices that do not exist; check the (vertices, faces) pair")
    return v, f.astype(np.int64)


def _points(points) -> tuple[np.ndarray, tuple]:
    p = np.asarray(points, dtype=np.float64)
    shape = p.shape[:-1]
    if p.ndim == 0 or p.shape[-1] != 3:
        raise SphprepError(f"points must have shape (..., 3), got {p.shape}")
    p = p.reshape(-1, 3)
    if not np.all(np.isfinite(p)):
        raise SphprepError("points contain NaN or infinite coordinates")
    return p, shape


#: target number of (point, triangle) pairs per vectorised chunk (bounds temporary memory)
PAIR_CHUNK = 20000
#: relative size of the "on the surface" band (units of h) and of the two-sided step
TAU_REL = 1e-11
ETA_FACTOR = 100.0
#: the largest two-sided step (units of h), where no smaller one clears the surface
ETA_MAX = 1e-5
_GENERIC_DIRS = [np.array(v) / np.linalg.norm(v) for v in ([0.5377, 0.8191, -0.2010], [-0.3187, 0.2213, 0.9216],
                                                            [0.8417, -0.4903, 0.2262])]


def two_sided_mean(evaluate, Xa, first_dir, tau, failure: str):
    """Value at points on a surface as the mean of the values a small step ``ETA_FACTOR * tau``
    to either side, along ``first_dir`` (the pseudo-normal) or, where that step does not clear the
    surface, along fixed generic directions; where none of them clears it, the same with the step
    grown tenfold, up to ``ETA_MAX`` (as the runtime does). ``evaluate(X, True, False,
    resolve=False)`` returns (values, _, distance to the surface). Shared by the mesh reference
    and the exact cone.

    Why the growth: a point within a few tau of an edge or vertex and nearest to one face gets
    that face's normal, whose step runs along the other faces; a generic direction nearly parallel
    to one of the (randomly turned) faces fails too. Rotated boxes and steps had points 1e-11 h off
    an edge or vertex that no direction cleared at 100 tau. The mean's error is O(eta^2) (1e-10 at
    the cap, reached only where nothing smaller clears the surface)."""
    eta = ETA_FACTOR * tau
    clear = 0.05 * eta  # both points farther than 5 tau from the surface: their sides are reliable
    out = np.full(len(Xa), np.nan)
    todo = np.arange(len(Xa))
    while len(todo):
        for u_dir in [first_dir] + [np.broadcast_to(g, first_dir.shape) for g in _GENERIC_DIRS]:
            u = u_dir[todo]
            nrm = np.linalg.norm(u, axis=1)
            ok_dir = nrm > 0
            u = u / np.where(ok_dir, nrm, 1.0)[:, None]
            Xs = np.concatenate([Xa[todo] + eta * u, Xa[todo] - eta * u])
            v2, _, b2 = evaluate(Xs, True, False, resolve=False)
            m = len(todo)
            ok = ok_dir & (b2[:m] > clear) & (b2[m:] > clear)
            out[todo[ok]] = 0.5 * (v2[:m] + v2[m:])[ok]
            todo = todo[~ok]
            if len(todo) == 0:
                break
        if eta >= ETA_MAX:
            break
        eta = min(10.0 * eta, ETA_MAX)  # only reached while eta < ETA_MAX
    if len(todo):  # pragma: no cover - needs a surface folded within 1e-5 h of itself
        raise SphprepError(failure)
    return out


class Reference:
    """The exact reference bound to one mesh, one h and one kernel (builds the spatial index once).

    ``vertices`` (V,3), ``faces`` (F,3): a closed, edge-manifold, consistently oriented
    mesh whose face normals (right-hand rule) point out of the solid, into the fluid.
    ``pairs_done`` counts the (point, triangle) pairs integrated so far (for benchmarks).
    """

    def __init__(self, vertices, faces, h: float, kernel: str | Kernel = "poly6"):
        V, Fc = mesh_arrays((vertices, faces))
        self.h = check_h(h)
        self.rad = radial_for(kernel)
        self.kernel = self.rad.name
        self.origin = 0.5 * (V.min(axis=0) + V.max(axis=0))
        self.V = (V - self.origin) / self.h  # units of h
        self.faces = Fc
        a = self.V[Fc]  # (F,3,3)
        e = np.roll(a, -1, axis=1) - a  # e_i = a_{i+1} - a_i
        cr = np.cross(e[:, 0], -e[:, 2])
        area2 = np.linalg.norm(cr, axis=1)
        L = np.linalg.norm(e, axis=2)
        bad = ~(area2 > 1e-12 * np.max(L, axis=1) ** 2)
        if np.any(bad):
            raise SphprepError(f"mesh has {int(bad.sum())} degenerate (zero-area) faces, e.g. face "
                               f"{int(np.argmax(bad))}; clean it first (sphprep.prepare_mesh)")
        self.n = cr / area2[:, None]
        self.tau = e / L[:, :, None]
        self.mvec = np.cross(self.n[:, None, :], self.tau)
        self._topology()
        self._index(a)
        self.pairs_done = 0

    @classmethod
    def from_mesh(cls, scene_or_mesh, h: float, kernel: str | Kernel = "poly6") -> "Reference":
        """Build from a Scene, a trimesh.Trimesh or a (vertices, faces) pair."""
        return cls(*mesh_arrays(scene_or_mesh), h, kernel)

    # ---- construction -------------------------------------------------------------
    def _topology(self):
        """Closedness/orientation check, edge pseudo-normals and per-fan vertex pseudo-normals."""
        Fc, nV, nF = self.faces, len(self.V), len(self.faces)
        twin, dup = directed_edge_twins(Fc, nV)
        if dup:
            raise SphprepError(f"mesh has {dup} edges used twice in the same direction (inconsistent winding or "
                               "non-manifold edges); the exact reference needs a closed, consistently oriented, "
                               "edge-manifold mesh (see sphprep.prepare_mesh)")
        if np.any(twin < 0):
            raise SphprepError(f"mesh is not closed: {int(np.count_nonzero(twin < 0))} boundary edges; "
                               "the exact reference needs a closed mesh")
        self.edge_pn = edge_pseudonormals(self.n, twin)
        # corners (f, i) around one vertex, linked through the reverse of their outgoing edge;
        # one angle-weighted pseudo-normal per fan (a vertex where two sheets touch has two)
        nxt = 3 * (twin // 3) + (twin % 3 + 1) % 3
        g = coo_matrix((np.ones(3 * nF), (np.arange(3 * nF), nxt)), shape=(3 * nF, 3 * nF))
        n_fans, fan = connected_components(g, directed=False)
        fan_pn = angle_weighted_normals(self.V, Fc, self.n, groups=fan, n_groups=n_fans)
        self.corner_pn = fan_pn[fan].reshape(nF, 3, 3)

    def _index(self, a):
        """Centroid trees, one per size class of the triangles' bounding radius."""
        self.centroid = a.mean(axis=1)
        self.bound = np.linalg.norm(a - self.centroid[:, None, :], axis=2).max(axis=1)
        lo = self.bound.min()
        cls = np.minimum(np.floor(np.log2(self.bound / lo)).astype(int), 10)
        self.classes = []
        for c in np.unique(cls):
            ids = np.nonzero(cls == c)[0]
            self.classes.append((ids, float(self.bound[ids].max()), cKDTree(self.centroid[ids])))
        self.scale = float(np.abs(self.V).max())
        area = 0.5 * np.linalg.norm(np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0]), axis=1)
        self._pairs_estimate = float(np.pi * (1.0 + np.mean(self.bound)) ** 2 / np.mean(area)) + 1.0

    # ---- pair machinery ------------------------------------------------------------
    def _candidates(self, X):
        """(point index, face index) of every triangle whose bounding sphere meets the unit ball around a point."""
        pt = cKDTree(X)
        I, J = [], []
        for ids, rb, tree in self.classes:
            res = pt.sparse_distance_matrix(tree, 1.0 + rb, output_type="ndarray")
            j = ids[res["j"]]
            keep = res["v"] < 1.0 + self.bound[j]
            I.append(res["i"][keep].astype(np.int64))
            J.append(j[keep])
        return np.concatenate(I), np.concatenate(J)

    def _local(self, X, I, J):
        fj = self.faces[J]
        u = self.V[fj] - X[I][:, None, :]
        return u, triangle_local(u, self.n[J], self.tau[J], self.mvec[J], fj)

    def _side(self, u, J, loc, k, ts, code):
        """(x - c)·N with c the nearest point and N the pseudo-normal of its feature; and N."""
        rows = np.arange(len(J))
        kk = np.maximum(k, 0)
        N = np.where((code == 0)[:, None], self.n[J],
                     np.where((code == 1)[:, None], self.edge_pn[J, kk],
                              np.where((code == 2)[:, None], self.corner_pn[J, kk], self.corner_pn[J, (kk + 1) % 3])))
        xc = np.where((code == 1)[:, None], -(loc.w[rows, kk] + ts[:, None] * self.tau[J, kk]),
                      np.where((code == 2)[:, None], -u[rows, kk], -u[rows, (kk + 1) % 3]))
        s = np.where(code == 0, loc.d, np.einsum("mk,mk->m", xc, N))
        return s, N

    def _far_side(self, X):
        """Indicator and distance for points with no triangle within h: exact nearest triangle search."""
        U = np.full(len(X), np.inf)
        for ids, rb, tree in self.classes:
            _, j = tree.query(X, k=1)
            J = ids[j]
            _, loc = self._local(X, np.arange(len(X)), J)
            U = np.minimum(U, np.sqrt(triangle_distance2(loc)[0]))
        best = np.full(len(X), np.inf)
        inside = np.zeros(len(X), bool)
        for ids, rb, tree in self.classes:
            r = U * (1 + 1e-12) + rb + 1e-12
            counts = tree.query_ball_point(X, r, return_length=True)
            start = 0
            while start < len(X):  # chunks bounded by the candidate count
                csum = np.cumsum(counts[start:])
                stop = start + max(1, int(np.searchsorted(csum, 4 * PAIR_CHUNK)))
                lists = tree.query_ball_point(X[start:stop], r[start:stop])
                lens = np.fromiter(map(len, lists), dtype=np.int64, count=len(lists))
                if lens.sum():
                    I = np.repeat(np.arange(start, stop), lens)
                    J = ids[np.concatenate([np.asarray(li, dtype=np.int64) for li in lists if li])]
                    u, loc = self._local(X, I, J)
                    dist2, k, ts, code = triangle_distance2(loc)
                    first = _nearest_pair(I, dist2, stop)
                    s, _ = self._side(u[first], J[first], loc.take(first), k[first], ts[first], code[first])
                    pi = I[first]
                    dist = np.sqrt(dist2[first])
                    better = dist < best[pi]
                    best[pi[better]] = dist[better]
                    inside[pi[better]] = s[better] < 0
                start = stop
        return inside, best

    def _tau(self, X) -> float:
        """Width (units of h) of the band around the surface where the side of a point is not reliable."""
        return TAU_REL + 1e3 * np.finfo(float).eps * max(self.scale, float(np.abs(X).max(initial=0.0)))

    def _evaluate(self, X, want_val: bool, want_grad: bool, resolve: bool = True):
        """(gamma' (N,), grad gamma' (N,3), distance to the surface (N,)), units of h, at points X in units of h.

        The distance is exact below 1 (h) and for far points; values for points on the
        surface (within ``tau``) are resolved by the two-sided mean unless ``resolve`` is False.
        """
        N = len(X)
        val = np.zeros(N)
        grad = np.zeros((N, 3))
        best = np.full(N, np.inf)
        inside = np.zeros(N, bool)
        tau = self._tau(X)
        pn = np.zeros((N, 3))  # angle-weighted normal of the surface through points on it
        # first chunk sized for a point on the surface: candidates ~ pi (1 + bound)^2 / area
        chunk = int(np.clip(PAIR_CHUNK / self._pairs_estimate, 8, 65536))
        start = 0
        while start < N:
            stop = min(N, start + chunk)
            Xc = X[start:stop]
            I, J = self._candidates(Xc)
            if len(I):
                u, loc = self._local(Xc, I, J)
                dist2, k, ts, code = triangle_distance2(loc)
                if want_val:
                    first = _nearest_pair(I, dist2, stop - start)
                    s, _ = self._side(u[first], J[first], loc.take(first), k[first], ts[first], code[first])
                    pi = I[first] + start
                    best[pi] = np.sqrt(dist2[first])
                    inside[pi] = s < 0
                    on = dist2 < tau * tau
                    if np.any(on):
                        # weight = the angle the triangle spans around the point (2pi, pi, corner angle)
                        # an edge line within tau of the point passes through it: its term is 0, so
                        # each triangle of the edge spans pi (its corner angle at a vertex). By the
                        # rounded sign of ell, one would span 2 pi and the other 0, and the
                        # pseudo-normal would be one face's normal, along the other face's plane
                        ea = np.abs(loc.ell_s[on])
                        sg = np.where(ea <= tau, 0.0, np.sign(loc.ell_s[on]))
                        span = (sg * (np.arctan2(loc.t1[on], ea) - np.arctan2(loc.t0[on], ea))).sum(axis=1)
                        for c in range(3):
                            pn[start:stop, c] += np.bincount(I[on], span * self.n[J[on], c], minlength=stop - start)
                near = dist2 < 1.0
                if np.any(near):
                    In, Jn = I[near], J[near]
                    R, Wi = triangle_integrals(loc.take(near, False), self.rad, want_val, want_grad)
                    if want_val:
                        val[start:stop] += np.bincount(In, R, minlength=stop - start)
                    if want_grad:
                        for c in range(3):
                            grad[start:stop, c] -= np.bincount(In, Wi * self.n[Jn, c], minlength=stop - start)
                    self.pairs_done += int(np.count_nonzero(near))
                per_point = len(I) / (stop - start)
                chunk = int(np.clip(PAIR_CHUNK / max(per_point, 1.0), 8, 65536))
            else:
                chunk = min(65536, 2 * chunk)
            start = stop
        if not want_val:
            return None, grad, None
        far = ~(best < 1.0)
        if np.any(far):
            fi = np.nonzero(far)[0]
            ins, dist = self._far_side(X[fi])
            inside[fi] = ins
            best[fi] = dist
        val += inside
        amb = np.nonzero(best < tau)[0] if resolve else np.zeros(0, np.int64)
        if len(amb):
            val[amb] = self._two_sided(X[amb], pn[amb], tau)
        return val, grad, best

    def _two_sided(self, Xa, pn, tau):
        """gamma' at points on the surface: mean over x ± eta u, u the surface's normal there.

        gamma' is C^1 with a Lipschitz gradient, so the mean differs from gamma'(x) by
        O(eta^2 |W'| area) (~1e-17 for eta = 1e-9 h).  A direction whose two points are not
        clearly off the surface (a sharp spike) is replaced by a generic one.
        """
        return two_sided_mean(self._evaluate, Xa, pn, tau,
                              "cannot resolve points lying on the surface where it folds onto itself within 1e-5 h")

    # ---- public ---------------------------------------------------------------------
    def _scaled(self, points):
        p, shape = _points(points)
        return (p - self.origin) / self.h, shape

    def gamma_solid(self, points) -> np.ndarray:
        """gamma'(x) = ∫ W over the solid part of the ball of radius h around each point; shape (...,)."""
        X, shape = self._scaled(points)
        val, _, _ = self._evaluate(X, True, False)
        return val.reshape(shape)

    def gamma(self, points) -> np.ndarray:
        """gamma(x) = 1 - gamma'(x), the fluid fraction; shape (...,)."""
        return 1.0 - self.gamma_solid(points)

    def gamma_gradient(self, points) -> np.ndarray:
        """grad_x gamma = ∮ W(|y - x|) n dA over the surface inside the ball (1/length); shape (..., 3)."""
        X, shape = self._scaled(points)
        _, g, _ = self._evaluate(X, False, True)
        return (-g / self.h).reshape(shape + (3,))

    def evaluate(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(gamma, grad gamma) in one pass over the pairs."""
        X, shape = self._scaled(points)
        val, g, _ = self._evaluate(X, True, True)
        return (1.0 - val).reshape(shape), (-g / self.h).reshape(shape + (3,))


# ---------------------------------------------------------------------------------------
# module functions (a small cache keyed by the mesh content, h and kernel)
# ---------------------------------------------------------------------------------------
_CACHE: "OrderedDict[tuple, Reference]" = OrderedDict()
_CACHE_SIZE = 4


def _reference_for(scene_or_mesh, h, kernel) -> Reference:
    if isinstance(scene_or_mesh, Reference):
        return scene_or_mesh
    V, Fc = mesh_arrays(scene_or_mesh)
    h = check_h(h)
    name = radial_for(kernel).name
    digest = hashlib.sha1(np.ascontiguousarray(V).tobytes() + np.ascontiguousarray(Fc).tobytes()).hexdigest()
    key = (digest, V.shape, Fc.shape, h, name)
    ref = _CACHE.get(key)
    if ref is None:
        ref = Reference(V, Fc, h, name)
        _CACHE[key] = ref
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return ref


def gamma_solid(scene_or_mesh, points, h: float, kernel: str | Kernel = "poly6") -> np.ndarray:
    """Exact gamma' (solid fraction of the kernel ball) at ``points`` (..., 3) for a closed oriented mesh.

    ``scene_or_mesh``: a sphprep Scene, a trimesh.Trimesh (used as is, assumed oriented with
    normals out of the solid) or a (vertices, faces) pair.  Accurate to ~1e-14 absolute.
    """
    return _reference_for(scene_or_mesh, h, kernel).gamma_solid(points)


def gamma(scene_or_mesh, points, h: float, kernel: str | Kernel = "poly6") -> np.ndarray:
    """Exact fluid fraction gamma = 1 - gamma' at ``points`` (..., 3); see :func:`gamma_solid`."""
    return _reference_for(scene_or_mesh, h, kernel).gamma(points)


def gamma_gradient(scene_or_mesh, points, h: float, kernel: str | Kernel = "poly6") -> np.ndarray:
    """Exact gradient of gamma with respect to the particle position, shape (..., 3), in 1/length."""
    return _reference_for(scene_or_mesh, h, kernel).gamma_gradient(points)
