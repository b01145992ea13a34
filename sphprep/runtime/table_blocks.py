"""The three table blocks of docs/method.md §3, compiled: S1 (plane), S2 (edge), |cone_v| (vertex).

Each takes the arrays of the runtime model it reads (:class:`sphprep.runtime.model.Model` fields,
by name) and world-unit inputs,
and returns the value and its derivatives in world units. Coordinate changes (the edge's
cross-section frame, the vertex's local frame) and the exact clamps live here, so the
algorithm never sees table coordinates.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from .splines import bspline2, bspline3, hermite
from .jit import fmax, fmin, inlined, inner

#: the octant {sign(p_k) = s_k} for o = 4 (s_0 < 0) + 2 (s_1 < 0) + (s_2 < 0)
OCTANT_SIGNS = np.array([[1 - 2 * ((o >> (2 - k)) & 1) for k in range(3)] for o in range(8)], dtype=np.float64)

#: vertex table kinds
NO_TABLE, OCTANT, SHAPE = 0, 1, 2


@numba.njit(cache=True, _nrt=False, no_cfunc_wrapper=True)
def plane(plane_values, plane_tangents, plane_lo, plane_inv_step, inv_h, d):
    """(S1, dS1/dd) at signed distance d."""
    v, g = hermite(plane_values, plane_tangents, plane_lo, plane_inv_step, d * inv_h)
    return v, g * inv_h


@numba.njit(cache=True, _nrt=False, no_cfunc_wrapper=True)
def edge(edge_beta, edge_inv_2sin, edge_inv_2cos, edge_slice, edge_generic, edge_generic_lo, edge_generic_inv_step,
         edge_slices, slice_lo, slice_inv_step, plane_values, plane_tangents, plane_lo, plane_inv_step, inv_h, e,
         d1, d2):
    """(S2, dS2/dd1, dS2/dd2) of scene edge e at plane distances d1, d2 (docs/tables-format.md);
    ``edge_inv_2sin``, ``edge_inv_2cos``: 1 / (2 sin(beta/2)) and 1 / (2 cos(beta/2)) per edge."""
    u1 = d1 * inv_h
    u2 = d2 * inv_h
    if u1 >= 1.0 or u2 >= 1.0:
        return 0.0, 0.0, 0.0
    if u1 <= -1.0:  # plane 1 covers the ball: only plane 2 is left
        v, g = plane(plane_values, plane_tangents, plane_lo, plane_inv_step, inv_h, d2)
        return v, 0.0, g
    if u2 <= -1.0:
        v, g = plane(plane_values, plane_tangents, plane_lo, plane_inv_step, inv_h, d1)
        return v, g, 0.0
    beta = edge_beta[e]
    isa = edge_inv_2sin[e]
    icb = edge_inv_2cos[e]
    a = (u1 + u2) * isa
    b = (u1 - u2) * icb
    sign_b = -1.0 if b < 0.0 else 1.0
    ac = fmin(fmax(a, -1.0), 1.0)
    bc = fmin(abs(b), 1.0)
    k = edge_slice[e]
    if k < 0:  # generic (beta, a, b) table
        v, _, ga, gb = bspline3(edge_generic, edge_generic_lo, edge_generic_inv_step,
                                fmin(fmax(beta, 0.0), math.pi), ac, bc)
    else:
        v, ga, gb = bspline2(edge_slices[k], slice_lo[k, 0], slice_inv_step[k, 0],
                             slice_lo[k, 1], slice_inv_step[k, 1], ac, bc)
    if ac != a:
        ga = 0.0
    gb = gb * sign_b if bc == abs(b) else 0.0
    v = fmin(fmax(v, 0.0), 1.0)
    g1 = (ga * isa + gb * icb) * inv_h
    g2 = (ga * isa - gb * icb) * inv_h
    return v, g1, g2


@inlined
def _local(vertex_rotation, vertex_position, inv_h, s, x0, x1, x2):
    """x in vertex s's local frame, in units of h: rotation (x - apex) / h."""
    rot = vertex_rotation[s]
    r0 = (x0 - vertex_position[s, 0]) * inv_h
    r1 = (x1 - vertex_position[s, 1]) * inv_h
    r2 = (x2 - vertex_position[s, 2]) * inv_h
    return (rot[0, 0] * r0 + rot[0, 1] * r1 + rot[0, 2] * r2, rot[1, 0] * r0 + rot[1, 1] * r1 + rot[1, 2] * r2,
            rot[2, 0] * r0 + rot[2, 1] * r1 + rot[2, 2] * r2)


@numba.njit(cache=True, _nrt=False, no_cfunc_wrapper=True)
def cone(vertex_rotation, vertex_position, vertex_kind, vertex_octants, octant, octant_lo, octant_inv_step,
         vertex_shape, shape_radius, shapes, shape_lo, shape_inv_step, inv_h, s, x0, x1, x2):
    """(|cone_s|, gradient) at world point x of shared vertex s, which must have a table."""
    rot = vertex_rotation[s]
    p0, p1, p2 = _local(vertex_rotation, vertex_position, inv_h, s, x0, x1, x2)
    l0 = 0.0
    l1 = 0.0
    l2 = 0.0
    if vertex_kind[s] == OCTANT:
        solid = vertex_octants[s]
        n_solid = 0
        for o in range(8):
            n_solid += solid[o]
        use_fluid = n_solid > 4  # the 8 octants sum to 1: take the shorter sum
        value = 1.0 if use_fluid else 0.0
        sign = -1.0 if use_fluid else 1.0
        for o in range(8):
            if solid[o] == use_fluid:
                continue
            # the octant {sign(p_k) = s_k} is the reflection of {y < 0} by y -> -s y
            m0 = -OCTANT_SIGNS[o, 0]
            m1 = -OCTANT_SIGNS[o, 1]
            m2 = -OCTANT_SIGNS[o, 2]
            q0, q1, q2 = m0 * p0, m1 * p1, m2 * p2
            c0 = fmin(fmax(q0, -1.0), 1.0)
            c1 = fmin(fmax(q1, -1.0), 1.0)
            c2 = fmin(fmax(q2, -1.0), 1.0)
            v, ga, gb, gc = bspline3(octant, octant_lo, octant_inv_step, c0, c1, c2)
            value += sign * v
            if c0 == q0:
                l0 += sign * ga * m0
            if c1 == q1:
                l1 += sign * gb * m1
            if c2 == q2:
                l2 += sign * gc * m2
    else:
        k = vertex_shape[s]
        rad = shape_radius[k]
        c0 = fmin(fmax(p0, -rad), rad)
        c1 = fmin(fmax(p1, -rad), rad)
        c2 = fmin(fmax(p2, -rad), rad)
        value, ga, gb, gc = bspline3(shapes[k], shape_lo[k], shape_inv_step[k], c0, c1, c2)
        if c0 == p0:
            l0 = ga
        if c1 == p1:
            l1 = gb
        if c2 == p2:
            l2 = gc
    value = fmin(fmax(value, 0.0), 1.0)
    # local -> world: rot^T g, and 1/h for the units
    w0 = (rot[0, 0] * l0 + rot[1, 0] * l1 + rot[2, 0] * l2) * inv_h
    w1 = (rot[0, 1] * l0 + rot[1, 1] * l1 + rot[2, 1] * l2) * inv_h
    w2 = (rot[0, 2] * l0 + rot[1, 2] * l1 + rot[2, 2] * l2) * inv_h
    return value, w0, w1, w2


@inner
def cone_covers(vertex_rotation, vertex_position, vertex_kind, vertex_shape, shape_radius, inv_h, s, x0, x1, x2):
    """Whether :func:`cone` is |cone_s| at x: everywhere for an octant vertex (its clamps are exact),
    within the sampled cube of the local frame for a shape table."""
    if vertex_kind[s] == OCTANT:
        return True
    p0, p1, p2 = _local(vertex_rotation, vertex_position, inv_h, s, x0, x1, x2)
    rad = shape_radius[vertex_shape[s]]
    return abs(p0) <= rad and abs(p1) <= rad and abs(p2) <= rad


# The clean cells' hot path inlines the edge and cone blocks: numba passes every array argument as
# 7-11 words, and pushing the ~15 arrays of a call costs more than half a lookup (1 thread, box
# edge and corner bands: 14 % and 15 %). The general path calls them: one copy of each for LLVM.
# Not cached: numba names a cache file by the function's name and line, so these would share (and
# overwrite) the cache of edge and cone, which Python also calls (with a wrapper these lack). Their
# callers' cached code contains them: a cached process never compiles them.
_always_inline = numba.njit(_nrt=False, forceinline=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
edge_inlined = _always_inline(edge.py_func)
cone_inlined = _always_inline(cone.py_func)
