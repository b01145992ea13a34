"""Bake's own cubic B-spline machinery: the interpolation prefilter and a numpy evaluator.

The baker owns table construction: it turns exact node values into the cubic B-spline
coefficients that tables files store (:func:`bspline_prefilter`), and validates the stored
coefficients (after rounding to the storage dtype) with :class:`GridStack`, :class:`PlaneLookup`
and :class:`EdgeLookup`, which evaluate them exactly as docs/tables-format.md specifies (the
runtime has its own evaluator and never imports this module).
"""
from __future__ import annotations

import numpy as np

from sphprep.errors import SphprepError

#: pole of the cubic B-spline interpolation filter (Unser 1999)
_Z = np.sqrt(3.0) - 2.0

#: points per vectorised lookup pass (bounds the (N, 4^D) temporaries)
LOOKUP_CHUNK = 8192


# ---------------------------------------------------------------------------------------------
# B-spline prefilter
# ---------------------------------------------------------------------------------------------

#: nodes of padding added before prefiltering, and the degree of the extrapolation that fills them
PREFILTER_PAD = 24
PREFILTER_DEGREE = 3


def _extrapolation_weights(pad: int, degree: int) -> np.ndarray:
    """(pad, degree+1) Lagrange weights: values at nodes -1..-pad from nodes 0..degree."""
    x = np.arange(degree + 1, dtype=np.float64)
    k = -np.arange(1, pad + 1, dtype=np.float64)
    w = np.ones((pad, degree + 1))
    for j in range(degree + 1):
        for m in range(degree + 1):
            if m != j:
                w[:, j] *= (k - x[m]) / (x[j] - x[m])
    return w


def _mirror_filter(c: np.ndarray) -> np.ndarray:
    """In-place cubic B-spline interpolation filter along axis 0, mirror boundary (scipy's "mirror")."""
    n = c.shape[0]
    c *= (1.0 - _Z) * (1.0 - 1.0 / _Z)  # overall gain 6
    # causal init: mirror-extended sum, truncated where z^k is below rounding
    horizon = min(n, int(np.ceil(np.log(1e-17) / np.log(abs(_Z)))) + 1)
    c0 = np.tensordot(_Z ** np.arange(horizon), c[:horizon], axes=(0, 0))
    if horizon == n:  # short axis: add the mirrored tail exactly
        for k in range(1, n - 1):
            c0 = c0 + _Z ** (2 * (n - 1) - k) * c[k]
        c0 = c0 / (1.0 - _Z ** (2 * (n - 1)))
    c[0] = c0
    for k in range(1, n):
        c[k] += _Z * c[k - 1]
    c[n - 1] = (_Z / (_Z * _Z - 1.0)) * (c[n - 1] + _Z * c[n - 2])
    for k in range(n - 2, -1, -1):
        c[k] = _Z * (c[k + 1] - c[k])
    return c


def bspline_prefilter(values: np.ndarray, axes: tuple[int, ...], pad: int = PREFILTER_PAD) -> np.ndarray:
    """Cubic B-spline coefficients interpolating ``values`` at the nodes along ``axes``.

    Each axis is first extended by ``pad`` nodes filled by cubic extrapolation
    of its last four nodes, filtered with the mirror boundary, then cropped, so
    the end condition sits far outside the data. A plain mirror boundary
    (``pad=0``, scipy's ``spline_filter1d(mode="mirror")``) assumes zero slope at
    the ends; measured on the generic edge table it left errors of 1e-3 next
    to beta = 0, and point reflection still 1e-5 (a curvature jump); cubic
    extrapolation brings smooth test functions to the interior B-spline error.
    The loop runs along each axis (tens of nodes), vectorised over the others.
    """
    c = np.array(values, dtype=np.float64, copy=True)
    for axis in axes:
        c = np.moveaxis(c, axis, 0)
        n = c.shape[0]
        if n < 2:
            c = np.moveaxis(c, 0, axis)
            continue
        degree = min(PREFILTER_DEGREE, n - 1)
        if pad > 0:
            w = _extrapolation_weights(pad, degree)
            head = np.tensordot(w, c[:degree + 1], axes=(1, 0))[::-1]
            tail = np.tensordot(w, c[::-1][:degree + 1], axes=(1, 0))
            c = np.concatenate([head, c, tail], axis=0)
        c = _mirror_filter(c)
        if pad > 0:
            c = c[pad:pad + n]
        c = np.moveaxis(c, 0, axis)
    return np.ascontiguousarray(c)


# ---------------------------------------------------------------------------------------------
# per-axis weights
# ---------------------------------------------------------------------------------------------

def _axis_weights(x: np.ndarray, lo: np.ndarray, step: np.ndarray, n: int):
    """Base node index, the 4 uniform cubic B-spline weights and their d/dx along one axis of n nodes.

    Base index ``clip(floor(u), 1, n - 3) - 1`` with ``u = (x - lo) / step`` (docs/tables-format.md).
    """
    u = (x - lo) / step
    i = np.clip(np.floor(u), 1, n - 3).astype(np.intp)
    t = u - i
    t2 = t * t
    t3 = t2 * t
    s = 1.0 - t
    w = (s * s * s / 6.0, (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0,
         (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0, t3 / 6.0)
    inv = 1.0 / step
    dw = (-0.5 * s * s * inv, (1.5 * t2 - 2.0 * t) * inv,
          (-1.5 * t2 + t + 0.5) * inv, 0.5 * t2 * inv)
    return i - 1, w, dw


class GridStack:
    """K tables of one shape on uniform grids (per-table origin and step), interpolated with gradients.

    ``coefficients`` has shape (K, n_1, ..., n_D) and holds cubic B-spline coefficients (what a
    tables file stores; :func:`bspline_prefilter` makes them from node values); table k has
    node j on axis m at ``lo[k, m] + j * step[k, m]``. Calls take points
    (N, D) already clamped to the valid domain and the table index of each point.
    """

    def __init__(self, coefficients: np.ndarray, lo: np.ndarray, step: np.ndarray):
        values = np.asarray(coefficients, dtype=np.float64)
        self.ndim = values.ndim - 1
        self.shape = values.shape[1:]
        self.lo = np.asarray(lo, dtype=np.float64).reshape(values.shape[0], self.ndim)
        self.step = np.asarray(step, dtype=np.float64).reshape(values.shape[0], self.ndim)
        if min(self.shape) < 4:
            raise SphprepError(f"table grid {self.shape} is too small for cubic B-spline interpolation")
        self._flat = np.ascontiguousarray(values).ravel()
        self._strides = np.array([int(np.prod(values.shape[m + 1:])) for m in range(values.ndim)], dtype=np.intp)
        k = 4
        self._windows = np.lib.stride_tricks.sliding_window_view(self._flat, k)
        grids = np.meshgrid(*[np.arange(k)] * (self.ndim - 1), indexing="ij")
        self._rows = np.asarray(sum((g.ravel() * self._strides[m + 1] for m, g in enumerate(grids)),
                                    np.zeros(k ** (self.ndim - 1), dtype=np.intp)), dtype=np.intp)

    def __call__(self, coords: np.ndarray, which: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Values (N,) and gradients (N, D) with respect to the coordinates."""
        coords = np.asarray(coords, dtype=np.float64).reshape(-1, self.ndim)
        npts = coords.shape[0]
        if which is not None:
            which = np.asarray(which, dtype=np.intp).reshape(npts)
        if npts <= LOOKUP_CHUNK:
            return self._eval(coords, which)
        value = np.empty(npts)
        grad = np.empty((npts, self.ndim))
        # chunks keep the (N, k^D) temporaries in cache
        for start in range(0, npts, LOOKUP_CHUNK):
            sl = slice(start, start + LOOKUP_CHUNK)
            value[sl], grad[sl] = self._eval(coords[sl], None if which is None else which[sl])
        return value, grad

    def _eval(self, coords: np.ndarray, which: np.ndarray | None):
        npts = coords.shape[0]
        if which is None:
            lo, step = self.lo[0], self.step[0]
            base = np.zeros(npts, dtype=np.intp)
        else:
            lo, step = self.lo[which], self.step[which]
            base = which * self._strides[0]
        weights = []
        for m in range(self.ndim):
            i, w, dw = _axis_weights(coords[:, m], lo[..., m], step[..., m], self.shape[m])
            base = base + i * self._strides[m + 1]
            weights.append(np.stack([np.stack(w, axis=1), np.stack(dw, axis=1)], axis=2))  # (N, k, 2)
        k = 4
        # the last axis of a stencil is k contiguous coefficients: gather k^(D-1) windows of k
        a = self._windows[base[:, None] + self._rows[None, :]]  # (N, k^(D-1), k)
        # contract axis by axis with [w, dw]; the trailing flags say which axes carry a derivative
        a = a @ weights[-1]
        for m in range(self.ndim - 2, -1, -1):
            rest = k ** m
            a = a.reshape(npts, rest, k, -1)
            a = (np.swapaxes(a, 2, 3) @ weights[m][:, None]).reshape(npts, rest, -1)
        a = a.reshape(npts, -1)
        grad = np.stack([a[:, 1 << m] for m in range(self.ndim)], axis=1)
        return a[:, 0], grad


class PlaneLookup:
    """S1 over u = d/h: cubic Hermite on stored values and slopes (monotone)."""

    def __init__(self, values: np.ndarray, slopes: np.ndarray, lo: float, step: float):
        self.values = np.asarray(values, dtype=np.float64)
        self.slopes = np.asarray(slopes, dtype=np.float64)
        self.lo = float(lo)
        self.step = float(step)
        self.n = self.values.size
        self.hi = self.lo + self.step * (self.n - 1)

    def __call__(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(S1(u), dS1/du); u outside the grid is clamped, which is exact for S1."""
        u = np.asarray(u, dtype=np.float64)
        uc = np.clip(u, self.lo, self.hi)
        x = (uc - self.lo) / self.step
        i = np.clip(np.floor(x), 0, self.n - 2).astype(np.intp)
        t = x - i
        f0, f1 = self.values[i], self.values[i + 1]
        g0, g1 = self.slopes[i] * self.step, self.slopes[i + 1] * self.step
        t2 = t * t
        t3 = t2 * t
        value = ((2 * t3 - 3 * t2 + 1) * f0 + (t3 - 2 * t2 + t) * g0
                 + (-2 * t3 + 3 * t2) * f1 + (t3 - t2) * g1)
        slope = ((6 * t2 - 6 * t) * (f0 - f1) + (3 * t2 - 4 * t + 1) * g0 + (3 * t2 - 2 * t) * g1) / self.step
        slope = np.where((u < self.lo) | (u > self.hi), 0.0, slope)
        return np.clip(value, 0.0, 1.0), slope


# ---------------------------------------------------------------------------------------------
# edges
# ---------------------------------------------------------------------------------------------

class EdgeLookup:
    """S2 in units of h, from generic (beta, a, |b|) tables or per-beta (a, |b|) slices.

    Domain (a, |b|) in [-1, 1] x [0, 1] (the unit disk is what an active edge
    needs); beta in [0, pi] for the generic table. Exact clamps first:
    d >= 1 gives 0, d <= -1 gives S1 of the other plane.
    """

    def __init__(self, grid: GridStack, plane: PlaneLookup, slice_beta: np.ndarray | None = None):
        self.grid = grid
        self.plane = plane
        self.slice_beta = None if slice_beta is None else np.asarray(slice_beta, dtype=np.float64)
        self.generic = slice_beta is None

    def __call__(self, beta: np.ndarray, d1: np.ndarray, d2: np.ndarray,
                 slice_ids: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(S2, dS2/dd1, dS2/dd2) with d1, d2 in units of h; ``slice_ids`` picks the slice (scene tables)."""
        d1 = np.asarray(d1, dtype=np.float64)
        d2 = np.asarray(d2, dtype=np.float64)
        if not self.generic:
            beta = self.slice_beta[slice_ids]
        beta = np.broadcast_to(np.asarray(beta, dtype=np.float64), d1.shape)
        value = np.zeros(d1.shape)
        g1 = np.zeros(d1.shape)
        g2 = np.zeros(d1.shape)
        out1 = d1 >= 1.0
        out2 = d2 >= 1.0
        in1 = (d1 <= -1.0) & ~out2
        in2 = (d2 <= -1.0) & ~out1 & ~in1
        if in1.any():  # plane 1 covers the sphere: only plane 2 matters
            value[in1], g2[in1] = self.plane(d2[in1])
        if in2.any():
            value[in2], g1[in2] = self.plane(d1[in2])
        mid = ~(out1 | out2 | in1 | in2)
        if mid.any():
            bm = beta[mid]
            half = 0.5 * bm
            sa = np.maximum(np.sin(half), 1e-300)
            cb = np.maximum(np.cos(half), 1e-300)
            a = (d1[mid] + d2[mid]) / (2.0 * sa)
            b = (d1[mid] - d2[mid]) / (2.0 * cb)
            sign_b = np.where(b < 0.0, -1.0, 1.0)
            ac = np.clip(a, -1.0, 1.0)
            bc = np.minimum(np.abs(b), 1.0)
            if self.generic:
                coords = np.stack([np.clip(bm, 0.0, np.pi), ac, bc], axis=1)
                v, g = self.grid(coords)
                ga, gb = g[:, 1], g[:, 2]
            else:
                v, g = self.grid(np.stack([ac, bc], axis=1), slice_ids[mid])
                ga, gb = g[:, 0], g[:, 1]
            ga = np.where(ac == a, ga, 0.0)
            gb = np.where(bc == np.abs(b), gb * sign_b, 0.0)
            value[mid] = np.clip(v, 0.0, 1.0)
            g1[mid] = ga / (2.0 * sa) + gb / (2.0 * cb)
            g2[mid] = ga / (2.0 * sa) - gb / (2.0 * cb)
        return value, g1, g2


