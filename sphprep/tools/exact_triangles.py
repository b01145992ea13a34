"""The runtime's compiled exact per-triangle integral for numpy callers (tests, benchmarks).

The runtime calls :func:`sphprep.runtime.exact_path.solid_fraction9` from its own loop, over the
triangles its index gathers; this module wraps the same compiled code for points held in arrays:
one triangle's term, one point over a list of triangles, and a brute-force batch over a whole mesh,
plus the radial tables the code uses. None of it is on a solver's path.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from sphprep.runtime.exact_path import _build, _tri, kernel_id, kernel_tag, solid_fraction9
from sphprep.runtime.jit import drop_stale_cache, inner

# its compiled functions inline the runtime's: their cache goes stale with the runtime's sources
drop_stale_cache(__file__)

__all__ = ["radial_tables", "triangle_term", "solid_fraction", "solid_fraction_batch"]


def radial_tables(kernel):
    """The arrays the compiled code uses for one kernel (name or id), as a tuple of copies:

    (break radii squared (nb,), G_R coefficients (nb, 9) of r^0..r^8, G_R's 1/r coefficient (nb,),
    G_W coefficients (nb, 9), W coefficients (nb, 9), F(1)).  h = 1; piece p covers
    [sqrt(br2[p-1]), sqrt(br2[p])].
    """
    br, w, gR, gRi, gW, f1, _, _ = _build(kernel_id(kernel))
    return br ** 2, gR.copy(), gRi.copy(), gW.copy(), w.copy(), float(f1)


@inner
def _lexless(p0, p1, p2, q0, q1, q2):
    """p < q lexicographically: the tie-break of equal distances when no vertex ids are known."""
    if p0 != q0:
        return p0 < q0
    if p1 != q1:
        return p1 < q1
    return p2 < q2


@numba.njit(cache=True)
def triangle_term(x, a, b, c, h, kernel_id, side):
    """One triangle's (R_t, gx, gy, gz): R_t(x) and its contribution -n_t ∫_{t ∩ ball} W dA to
    grad gamma' (1/length).  x, a, b, c: length-3 float64 arrays (triangle a, b, c with the fluid
    on the side of (b - a) x (c - a)); h support radius; kernel_id 0 poly6, 1 cubic, 2 wendland;
    side +1.0 (fluid) / -1.0 (solid): the side whose limit is taken when x lies within rounding
    of the triangle's plane.  Exactly (0, 0, 0, 0) for a triangle farther than h.
    """
    invh = 1.0 / h
    R, Wt, n0, n1, n2, _ = _tri(x[0], x[1], x[2], a[0], a[1], a[2], b[0], b[1], b[2], c[0], c[1], c[2], invh,
                                kernel_id, side, _lexless(a[0], a[1], a[2], b[0], b[1], b[2]),
                                _lexless(b[0], b[1], b[2], c[0], c[1], c[2]), _lexless(c[0], c[1], c[2], a[0], a[1], a[2]))
    s = -Wt * invh
    return R, s * n0, s * n1, s * n2


def solid_fraction(x, tri_ids, n_tri, V, F, h, kernel, inside):
    """(gamma', d gamma'/dx, d gamma'/dy, d gamma'/dz) at x (length-3 float64) from the triangles
    F[tri_ids[:n_tri]] (faces (M,3) int64 of vertices V (N,3) float64; a superset of those within
    h is fine) plus the indicator ind = 1 if ``inside`` (x in the solid) else 0; ``kernel`` a name
    or id.  Points within ~1e-11 h of the surface get the continuous two-sided value (``inside``
    is then irrelevant).
    """
    return _solid_fraction(x, tri_ids, n_tri, V, F, h, kernel_tag(kernel), inside)


@numba.njit(cache=True)
def _solid_fraction(x, tri_ids, n_tri, V, F, h, kernel, inside):
    return solid_fraction9(x[0], x[1], x[2], tri_ids, n_tri, V, F, h, kernel, inside)


def solid_fraction_batch(points, V, F, h, kernel, inside_flags):
    """(gamma' (P,), grad gamma' (P,3)) at points (P,3) float64, brute force over all faces (tests,
    bench), with a bounding-sphere rejection; ``inside_flags`` (P,) bool: the solid indicator of
    each point; ``kernel`` a name or id."""
    return _solid_fraction_batch(points, V, F, h, kernel_tag(kernel), inside_flags)


@numba.njit(cache=True, parallel=True)
def _solid_fraction_batch(points, V, F, h, kernel, inside_flags):
    P = points.shape[0]
    M = F.shape[0]
    cen = np.empty((M, 3))
    crad = np.empty(M)
    for t in prange(M):
        r2 = 0.0
        for k in range(3):
            cen[t, k] = (V[F[t, 0], k] + V[F[t, 1], k] + V[F[t, 2], k]) / 3.0
        for c in range(3):
            q = 0.0
            for k in range(3):
                q += (V[F[t, c], k] - cen[t, k]) ** 2
            r2 = max(r2, q)
        crad[t] = math.sqrt(r2) * (1.0 + 1e-12) + 1e-300
    vals = np.empty(P)
    grads = np.empty((P, 3))
    for c in prange((P + 63) // 64):  # 64 points a chunk, each chunk its own list of candidates
        ids = np.empty(M, np.int64)
        for p in range(64 * c, min(P, 64 * c + 64)):
            x0, x1, x2 = points[p, 0], points[p, 1], points[p, 2]
            n = 0
            for t in range(M):
                dx, dy, dz = x0 - cen[t, 0], x1 - cen[t, 1], x2 - cen[t, 2]
                lim = h + crad[t]
                if dx * dx + dy * dy + dz * dz < lim * lim:
                    ids[n] = t
                    n += 1
            v, g0, g1, g2 = solid_fraction9(x0, x1, x2, ids, n, V, F, h, kernel, inside_flags[p])
            vals[p] = v
            grads[p, 0] = g0
            grads[p, 1] = g1
            grads[p, 2] = g2
    return vals, grads
