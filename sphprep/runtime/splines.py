"""Table interpolation, compiled: cubic Hermite for the plane table, tensor cubic B-splines for the rest.

The tables file stores B-spline *coefficients* (docs/tables-format.md), so evaluation is a
plain weighted sum of 4 coefficients per axis: no prefilter, no search, the same few lines in
any language. Every function takes coordinates already in table units (distances over h) and
returns the value and its partial derivatives with respect to those coordinates. Axes are given
by their origin and *reciprocal* step, so that nothing per lookup divides (a division costs as much
as a dozen multiplications, and a corner particle made some forty of them).
"""
from __future__ import annotations

import numba
import numpy as np

from .jit import fmax, fmin, inner

_SIXTH = 1.0 / 6.0  # a multiplication: LLVM keeps x / 6.0 a division (1/6 is not exact in binary)


@inner
def _weights(x, lo, inv_step, n):
    """Base index and the 4 cubic B-spline weights (and their x-derivatives) on a uniform axis."""
    u = (x - lo) * inv_step
    i = np.int64(np.floor(u))
    if i < 1:
        i = 1
    elif i > n - 3:
        i = n - 3
    t = u - i
    s = 1.0 - t
    t2 = t * t
    t3 = t2 * t
    inv = inv_step
    w0 = s * s * s * _SIXTH
    w1 = (3.0 * t3 - 6.0 * t2 + 4.0) * _SIXTH
    w2 = (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) * _SIXTH
    w3 = t3 * _SIXTH
    g0 = -0.5 * s * s * inv
    g1 = (1.5 * t2 - 2.0 * t) * inv
    g2 = (-1.5 * t2 + t + 0.5) * inv
    g3 = 0.5 * t2 * inv
    # unsigned: numba emits no negative-index wraparound for the 16 to 64 coefficient loads
    return np.uint64(i - 1), w0, w1, w2, w3, g0, g1, g2, g3


@numba.njit(cache=True, _nrt=False, no_cfunc_wrapper=True)
def hermite(values, tangents, lo, inv_step, u):
    """S1 at u = d/h from node values and tangents (slope x step; cubic Hermite); clamped outside the
    grid (exact)."""
    n = values.shape[0]
    x = (u - lo) * inv_step
    if x <= 0.0:
        return values[0], 0.0
    if x >= n - 1:
        return values[n - 1], 0.0
    i = np.int64(np.floor(x))
    if i > n - 2:
        i = n - 2
    t = x - i
    k = np.uint64(i)  # 0 <= i here: no wraparound code
    f0 = values[k]
    f1 = values[k + np.uint64(1)]
    g0 = tangents[k]
    g1 = tangents[k + np.uint64(1)]
    t2 = t * t
    t3 = t2 * t
    v = (2 * t3 - 3 * t2 + 1) * f0 + (t3 - 2 * t2 + t) * g0 + (-2 * t3 + 3 * t2) * f1 + (t3 - t2) * g1
    dv = ((6 * t2 - 6 * t) * (f0 - f1) + (3 * t2 - 4 * t + 1) * g0 + (3 * t2 - 2 * t) * g1) * inv_step
    return fmin(fmax(v, 0.0), 1.0), dv


@numba.njit(cache=True, _nrt=False, no_cfunc_wrapper=True)
def bspline2(coef, lo0, inv0, lo1, inv1, x0, x1):
    """Value and gradient of a 2D tensor cubic B-spline with coefficients ``coef`` (n0, n1)."""
    i0, a0, a1, a2, a3, da0, da1, da2, da3 = _weights(x0, lo0, inv0, coef.shape[0])
    i1, b0, b1, b2, b3, db0, db1, db2, db3 = _weights(x1, lo1, inv1, coef.shape[1])
    wa = (a0, a1, a2, a3)
    dwa = (da0, da1, da2, da3)
    v = 0.0
    g0 = 0.0
    g1 = 0.0
    for p in range(4):
        row = i0 + np.uint64(p)
        r0 = coef[row, i1]
        r1 = coef[row, i1 + np.uint64(1)]
        r2 = coef[row, i1 + np.uint64(2)]
        r3 = coef[row, i1 + np.uint64(3)]
        r = r0 * b0 + r1 * b1 + r2 * b2 + r3 * b3
        dr = r0 * db0 + r1 * db1 + r2 * db2 + r3 * db3
        v += wa[p] * r
        g0 += dwa[p] * r
        g1 += wa[p] * dr
    return v, g0, g1


@numba.njit(cache=True, _nrt=False, no_cfunc_wrapper=True)
def bspline3(coef, lo, inv_step, x0, x1, x2):
    """Value and gradient of a 3D tensor cubic B-spline; ``lo``, ``inv_step`` of length 3."""
    i0, a0, a1, a2, a3, da0, da1, da2, da3 = _weights(x0, lo[0], inv_step[0], coef.shape[0])
    i1, b0, b1, b2, b3, db0, db1, db2, db3 = _weights(x1, lo[1], inv_step[1], coef.shape[1])
    i2, c0, c1, c2, c3, dc0, dc1, dc2, dc3 = _weights(x2, lo[2], inv_step[2], coef.shape[2])
    wa = (a0, a1, a2, a3)
    dwa = (da0, da1, da2, da3)
    wb = (b0, b1, b2, b3)
    dwb = (db0, db1, db2, db3)
    v = 0.0
    g0 = 0.0
    g1 = 0.0
    g2 = 0.0
    for p in range(4):
        sv = 0.0
        sb = 0.0
        sc = 0.0
        for q in range(4):
            j0 = i0 + np.uint64(p)
            j1 = i1 + np.uint64(q)
            r0 = coef[j0, j1, i2]
            r1 = coef[j0, j1, i2 + np.uint64(1)]
            r2 = coef[j0, j1, i2 + np.uint64(2)]
            r3 = coef[j0, j1, i2 + np.uint64(3)]
            r = r0 * c0 + r1 * c1 + r2 * c2 + r3 * c3
            dr = r0 * dc0 + r1 * dc1 + r2 * dc2 + r3 * dc3
            sv += wb[q] * r
            sb += dwb[q] * r
            sc += wb[q] * dr
        v += wa[p] * sv
        g0 += dwa[p] * sv
        g1 += wa[p] * sb
        g2 += wa[p] * sc
    return v, g0, g1, g2
