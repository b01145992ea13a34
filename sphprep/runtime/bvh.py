"""Bounding-volume hierarchy over axis-aligned boxes, jitted queries, and the solid indicator.

(``sphprep.tools.triangle_index`` wraps these for numpy callers.)

Memory and set-up depend only on the number of boxes (no grid, no h): about 100 bytes per
box with the default ``leaf_size=4`` (measured in tests/test_runtime_index.py).

Layout (:class:`BVH`, a NamedTuple of plain numpy arrays; pickles as arrays):

- ``node_lo``, ``node_hi`` (M,3) f8: node boxes;
- ``node_first`` (M,) i8: for a leaf, the first slot of its items in ``order``; for an
  internal node, the index of its RIGHT child (the left child is always ``node + 1``:
  nodes are stored in depth-first pre-order, node 0 is the root);
- ``node_count`` (M,) i8: number of items of a leaf, 0 for an internal node;
- ``item_lo``, ``item_hi`` (N,3) f8: the item boxes in slot order (``item_lo[s] ==
  lo[order[s]]``), so that leaves read contiguous memory;
- ``order`` (N,) i8: the caller's item index in each slot.

The jitted queries take these arrays explicitly, in this field order, so ``*bvh`` passes them:
``query_ball(*bvh, x, r, out)``; the runtime's loop uses :func:`ball_items` and
:func:`nearest_face`, which take caller-owned traversal stacks.  Build: top-down, split at the median centroid along the
longest axis of the node's centroid box (in-place quickselect, jitted), so the tree is
balanced: depth <= ceil(log2(N)) + 1, and the fixed traversal stacks (64 entries) cannot
overflow for any N < 2**60.

Solid indicator (Baerentzen & Aanaes 2005): x is on the solid side when ``(x - q) . N < 0``
with q the exact nearest surface point and N the pseudo-normal of the feature q lies on --
the face normal in a face, the sum of the two face normals on an edge, the angle-weighted
sum of the incident face normals at a vertex.  Face normals point INTO the fluid, so this
works unchanged for obstacles and containers.  Exact for a closed, edge-manifold, consistently
oriented mesh without self-intersections.  Limits, documented rather than hidden:

- a NON-MANIFOLD VERTEX (several fans touching at one vertex, e.g. two solids touching at a
  corner, or a pinched vertex): the scene's vertex pseudo-normal (``sphprep.geometry``) sums the
  angle-weighted normals of all its fans into one vertex normal, which is not a valid pseudo-normal for each fan; a point
  whose nearest feature is exactly that vertex can get the wrong side (points whose nearest
  feature is a face or an edge are unaffected).  A per-fan (corner) pseudo-normal, as in
  :mod:`sphprep.exact.reference`, would fix it. (Overlapping or touching bodies are merged by
  ``sphprep mesh``, so prepared scenes rarely have one.)
- an open edge (used by one face only) gets the face normal alone as its pseudo-normal, a
  non-manifold edge the sum of two of its faces; neither is a closed surface, so the side is
  only meaningful locally.
- a point exactly on the surface (distance 0) returns False (fluid side).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ..errors import SphprepError
from .distance import closest_on_triangle9
from .jit import fmax, fmin, inlined, inner

STACK = 64


class BVH(NamedTuple):
    node_lo: np.ndarray
    node_hi: np.ndarray
    node_first: np.ndarray
    node_count: np.ndarray
    item_lo: np.ndarray
    item_hi: np.ndarray
    order: np.ndarray

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self))


# ---------------------------------------------------------------------------------------------
# build
# ---------------------------------------------------------------------------------------------
@inner
def _swap(order, cen, i, j):
    t = order[i]
    order[i] = order[j]
    order[j] = t
    for d in range(3):
        s = cen[i, d]
        cen[i, d] = cen[j, d]
        cen[j, d] = s


@inner
def _select(order, cen, axis, lo, hi, kth):
    """Reorder slots [lo, hi] (inclusive) so that slot kth holds its order statistic."""
    while hi > lo:
        mid = (lo + hi) >> 1
        a, b, c = cen[lo, axis], cen[mid, axis], cen[hi, axis]
        if a < b:
            pivot = b if b < c else (c if a < c else a)
        else:
            pivot = a if a < c else (c if b < c else b)
        i, j = lo, hi
        while i <= j:
            while cen[i, axis] < pivot:
                i += 1
            while cen[j, axis] > pivot:
                j -= 1
            if i <= j:
                _swap(order, cen, i, j)
                i += 1
                j -= 1
        if kth <= j:
            hi = j
        elif kth >= i:
            lo = i
        else:
            return


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _build(lo, hi, leaf_size):
    n = lo.shape[0]
    # np.empty and loops, not np.arange and np.zeros: each of those compiles an overload (with an
    # np.empty of its own) on a cold cache
    order = np.empty(n, np.int64)
    cen = np.empty((n, 3))
    for i in range(n):
        order[i] = i
        for d in range(3):
            cen[i, d] = 0.5 * (lo[i, d] + hi[i, d])
    max_nodes = fmax(1, 2 * n - 1)
    node_first = np.empty(max_nodes, np.int64)
    node_count = np.empty(max_nodes, np.int64)
    for i in range(max_nodes):
        node_first[i] = node_count[i] = 0
    st_start = np.empty(STACK, np.int64)
    st_end = np.empty(STACK, np.int64)
    st_parent = np.empty(STACK, np.int64)  # parent whose right child this is, -1 for left/root
    m = 0
    if n > 0:
        sp = 1
        st_start[0], st_end[0], st_parent[0] = 0, n, -1
        while sp > 0:
            sp -= 1
            s, e, par = st_start[sp], st_end[sp], st_parent[sp]
            node = m
            m += 1
            if par >= 0:
                node_first[par] = node
            cnt = e - s
            if cnt <= leaf_size:
                node_first[node] = s
                node_count[node] = cnt
                continue
            cl0, cl1, cl2 = np.inf, np.inf, np.inf
            ch0, ch1, ch2 = -np.inf, -np.inf, -np.inf
            for i in range(s, e):
                cl0 = fmin(cl0, cen[i, 0])
                ch0 = fmax(ch0, cen[i, 0])
                cl1 = fmin(cl1, cen[i, 1])
                ch1 = fmax(ch1, cen[i, 1])
                cl2 = fmin(cl2, cen[i, 2])
                ch2 = fmax(ch2, cen[i, 2])
            ex0, ex1, ex2 = ch0 - cl0, ch1 - cl1, ch2 - cl2
            axis = 0
            if ex1 > ex0 and ex1 >= ex2:
                axis = 1
            elif ex2 > ex0 and ex2 > ex1:
                axis = 2
            mid = s + cnt // 2
            _select(order, cen, axis, s, e - 1, mid)
            # right child first on the stack, so the left child gets the next node index
            st_start[sp], st_end[sp], st_parent[sp] = mid, e, node
            sp += 1
            st_start[sp], st_end[sp], st_parent[sp] = s, mid, -1
            sp += 1
    node_first = node_first[:m].copy()
    node_count = node_count[:m].copy()
    item_lo = np.empty((n, 3))
    item_hi = np.empty((n, 3))
    for i in range(n):
        o = order[i]
        for d in range(3):
            item_lo[i, d] = lo[o, d]
            item_hi[i, d] = hi[o, d]
    node_lo = np.empty((m, 3))
    node_hi = np.empty((m, 3))
    for node in range(m - 1, -1, -1):  # children have larger indices than their parent
        c = node_count[node]
        if c > 0:
            f = node_first[node]
            for d in range(3):
                a = np.inf
                b = -np.inf
                for i in range(f, f + c):
                    a = fmin(a, item_lo[i, d])
                    b = fmax(b, item_hi[i, d])
                node_lo[node, d] = a
                node_hi[node, d] = b
        else:
            l, r = node + 1, node_first[node]
            for d in range(3):
                node_lo[node, d] = fmin(node_lo[l, d], node_lo[r, d])
                node_hi[node, d] = fmax(node_hi[l, d], node_hi[r, d])
    return node_lo, node_hi, node_first, node_count, item_lo, item_hi, order


def build_bvh(lo, hi, leaf_size: int = 4) -> BVH:
    """BVH over the boxes [lo[i], hi[i]] (both (N,3)); ``leaf_size`` >= 1 items per leaf at most."""
    lo = np.ascontiguousarray(lo, dtype=np.float64)
    hi = np.ascontiguousarray(hi, dtype=np.float64)
    if lo.ndim != 2 or lo.shape[1:] != (3,) or hi.shape != lo.shape:
        raise SphprepError(f"build_bvh needs two (N,3) arrays of box corners, got {lo.shape} and {hi.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise SphprepError("build_bvh: box corners must be finite")
    if int(leaf_size) < 1:
        raise SphprepError(f"build_bvh: leaf_size must be >= 1, got {leaf_size}")
    return BVH(*_build(lo, hi, int(leaf_size)))


def triangle_boxes(V, F):
    """(lo, hi), both (F,3): the bounding boxes of the triangles V[F]."""
    t = np.asarray(V, dtype=np.float64)[np.asarray(F, dtype=np.int64)]
    return t.min(axis=1), t.max(axis=1)


# ---------------------------------------------------------------------------------------------
# queries
# ---------------------------------------------------------------------------------------------
@inner
def _box_d2(blo, bhi, i, x0, x1, x2):
    """Squared distance from the point to box i (0 inside). Branch-free (max, not if): box tests
    decide nothing predictable, and mispredicted branches made the bunny's queries 2x slower."""
    t0 = fmax(fmax(blo[i, 0] - x0, x0 - bhi[i, 0]), 0.0)
    t1 = fmax(fmax(blo[i, 1] - x1, x1 - bhi[i, 1]), 0.0)
    t2 = fmax(fmax(blo[i, 2] - x2, x2 - bhi[i, 2]), 0.0)
    return t0 * t0 + t1 * t1 + t2 * t2


@numba.njit(cache=True, no_cfunc_wrapper=True)
def query_ball(node_lo, node_hi, node_first, node_count, item_lo, item_hi, order, x, r, out):
    """Items whose box is at distance < r from the point x (length-3); written to ``out`` (int64).

    Returns the TRUE number of such items; only the first ``len(out)`` are written, so a
    return value > len(out) means: retry with a buffer of at least that size.  Item order in
    ``out`` is the traversal order (not sorted).  r <= 0 finds nothing.
    """
    return ball_items(node_lo, node_hi, node_first, node_count, item_lo, item_hi, order, x[0], x[1], x[2], r, out,
                      np.empty(STACK, np.int64))


@inner
def ball_items(node_lo, node_hi, node_first, node_count, item_lo, item_hi, order, x0, x1, x2, r, out, stack):
    """:func:`query_ball` with the point as scalars and a caller-owned traversal ``stack`` (STACK int64),
    so that a per-particle loop allocates nothing."""
    m = node_lo.shape[0]
    cap = out.shape[0]
    if m == 0 or not r > 0.0:
        return 0
    r2 = r * r
    stack[0] = 0
    sp = 1
    cnt = 0
    while sp > 0:
        sp -= 1
        node = stack[sp]
        if _box_d2(node_lo, node_hi, node, x0, x1, x2) >= r2:
            continue
        c = node_count[node]
        if c > 0:
            f = node_first[node]
            for s in range(f, f + c):
                if _box_d2(item_lo, item_hi, s, x0, x1, x2) < r2:
                    if cnt < cap:
                        out[cnt] = order[s]
                    cnt += 1
        else:
            stack[sp] = node_first[node]
            stack[sp + 1] = node + 1
            sp += 2
    return cnt


@inner
def nearest_face(node_lo, node_hi, node_first, node_count, item_lo, item_hi, order, V, F,
                 x0, x1, x2, best2, stack, sd2):
    """Branch-and-bound nearest face within sqrt(best2), with caller-owned stacks (STACK each)."""
    m = node_lo.shape[0]
    face, region, k = -1, 0, 0
    qx, qy, qz = np.nan, np.nan, np.nan
    if m == 0:
        return face, best2, region, k, qx, qy, qz
    stack[0] = 0
    sd2[0] = _box_d2(node_lo, node_hi, np.int64(0), x0, x1, x2)
    sp = 1
    while sp > 0:
        sp -= 1
        if sd2[sp] > best2:
            continue
        node = stack[sp]
        c = node_count[node]
        if c > 0:
            f = node_first[node]
            for s in range(f, f + c):
                if _box_d2(item_lo, item_hi, s, x0, x1, x2) > best2:
                    continue
                g = order[s]
                ia, ib, ic = F[g, 0], F[g, 1], F[g, 2]
                d2, rg, kk, ax, ay, az = closest_on_triangle9(
                    x0, x1, x2, V[ia, 0], V[ia, 1], V[ia, 2], V[ib, 0], V[ib, 1], V[ib, 2],
                    V[ic, 0], V[ic, 1], V[ic, 2])
                if d2 < best2 or (face < 0 and d2 <= best2):
                    face, best2, region, k, qx, qy, qz = g, d2, rg, kk, ax, ay, az
        else:
            l, r = node + 1, node_first[node]
            dl = _box_d2(node_lo, node_hi, l, x0, x1, x2)
            dr = _box_d2(node_lo, node_hi, r, x0, x1, x2)
            if dl <= dr:  # nearer child on top
                stack[sp], sd2[sp], stack[sp + 1], sd2[sp + 1] = r, dr, l, dl
            else:
                stack[sp], sd2[sp], stack[sp + 1], sd2[sp + 1] = l, dl, r, dr
            sp += 2
    return face, best2, region, k, qx, qy, qz


# ---------------------------------------------------------------------------------------------
# solid indicator
# ---------------------------------------------------------------------------------------------
@inlined
def _inside9(x0, x1, x2, face, region, k, qx, qy, qz, face_normal, edge_pn, vertex_pn, F):
    if face < 0:
        return False
    if region == 0:
        n0, n1, n2 = face_normal[face, 0], face_normal[face, 1], face_normal[face, 2]
    elif region == 1:
        n0, n1, n2 = edge_pn[face, k, 0], edge_pn[face, k, 1], edge_pn[face, k, 2]
    else:
        v = F[face, k]
        n0, n1, n2 = vertex_pn[v, 0], vertex_pn[v, 1], vertex_pn[v, 2]
    return (x0 - qx) * n0 + (x1 - qy) * n1 + (x2 - qz) * n2 < 0.0
