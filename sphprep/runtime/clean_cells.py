"""Clean near cells: cells where the surface within h of every point is one plane, one edge's
wedge or one vertex's cone, so that a particle's answer follows from that feature alone.

For a near cell of the far-field grid, the ball D about its centre of radius h + half the cell
diagonal holds the support of every particle in the cell. :func:`classify_cells` marks a cell

- PLANE when every triangle within D belongs to one planar facet and no shared edge enters D;
- WEDGE when they belong to the two facets of the only shared edge in D, whose ends lie outside D;
- CONE when a shared vertex v with a residual table lies in D and every facet and shared edge
  within D is v's own.

Inside D the surface then is that plane, half-plane pair or cone exactly (a facet's boundary
within D runs only along the feature's edges), so :func:`clean_plane`, :func:`clean_wedge` and
:func:`clean_cone` need no triangle search: S1 of one plane, the net form of one edge, or
|cone_v| from its table wherever the table holds it (the scene's sum equals v's core there, so
gamma' = core_v + C_v = |cone_v|; docs/method.md §7 gives the accuracy this trades beyond v's
reach). The side comes from the same feature's pseudo-normal. Anything the feature alone cannot
settle goes back to the general path.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from .distance import _seg9, closest_on_triangle9, cone_features
from .table_blocks import NO_TABLE, cone_covers, plane
from .table_blocks import cone_inlined as cone
from .table_blocks import edge_inlined as edge
from .jit import fmax, fmin, inlined, inner

#: cell kinds, in the low two bits of a near cell's code; bit 2 (SEES_ALL): every point of the cell
#: lies within h of the surface; the feature id is code >> 3
NOT_CLEAN, PLANE, WEDGE, CONE = 0, 1, 2, 3
SEES_ALL = 4

#: the facets and edges a cell may meet and still be clean (more: not clean)
MAX_LOCAL = 16


@inner
def _has(items, n, value):
    for q in range(n):
        if items[q] == value:
            return True
    return False


@numba.njit(cache=True, no_cfunc_wrapper=True)
def classify_cells(lo, cell, shape, state, start, slots, order, V, F, face_facet, facet_exact, facet_edge_offsets,
                   facet_edges, edge_facets, edge_points, edge_vertices, vertex_position, vertex_offsets,
                   vertex_facets, vertex_edges, vertex_kind, h):
    """(near cells,) int32 codes ``id * 8 + (SEES_ALL or 0) + kind`` (module docstring), from the
    near cells' triangle lists (farfield._cell_lists, whose boxes reach h + half a cell diagonal
    from each centre)."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    out = np.empty(fmax(start.shape[0] - 1, 0), np.int32)  # (np.empty and a loop: see bvh._build)
    for q in range(out.shape[0]):
        out[q] = 0
    # the margin covers the rounding of a particle's cell index and of the distances below
    inner = h + 0.5 * math.sqrt(3.0) * cell
    rho2 = (inner * (1.0 + 1e-7)) ** 2
    fac = np.empty(MAX_LOCAL, np.int64)
    edg = np.empty(MAX_LOCAL, np.int64)
    r = -1
    for c in range(nx * ny * nz):
        if state[c] >= 0:
            continue
        r += 1
        if start.shape[0] == 0:
            break
        k = c % nz
        j = (c // nz) % ny
        i = c // (ny * nz)
        c0, c1, c2 = lo[0] + (i + 0.5) * cell, lo[1] + (j + 0.5) * cell, lo[2] + (k + 0.5) * cell
        nf = np.int64(0)  # not a literal 0: _has would compile once more for it
        nearest2 = np.inf
        for q in range(start[r], start[r + 1]):
            t = order[slots[q]]
            f = F[t]
            d2 = closest_on_triangle9(c0, c1, c2, V[f[0], 0], V[f[0], 1], V[f[0], 2], V[f[1], 0], V[f[1], 1],
                                      V[f[1], 2], V[f[2], 0], V[f[2], 1], V[f[2], 2])[0]
            nearest2 = fmin(nearest2, d2)
            p = face_facet[t]
            if d2 >= rho2 or _has(fac, nf, p):
                continue
            if nf == MAX_LOCAL or facet_exact[p]:
                nf = -1
                break
            fac[nf] = p
            nf += 1
        if nf <= 0:
            continue
        sees = SEES_ALL if math.sqrt(nearest2) + (inner - h) < h * (1.0 - 1e-7) else 0
        # a shared edge within D borders two facets with triangles within D: it is in their lists
        ne = np.int64(0)
        for a in range(nf):
            for q in range(facet_edge_offsets[fac[a]], facet_edge_offsets[fac[a] + 1]):
                e = facet_edges[q]
                p0, p1 = edge_points[e, 0], edge_points[e, 1]
                if _has(edg, ne, e) or _seg9(c0, c1, c2, p0[0], p0[1], p0[2], p1[0], p1[1], p1[2])[0] >= rho2:
                    continue
                if ne == MAX_LOCAL:
                    ne = -1
                    break
                edg[ne] = e
                ne += 1
            if ne < 0:
                break
        if ne < 0:
            continue
        if ne == 0:
            if nf == 1:
                out[r] = fac[0] * 8 + sees + PLANE
            continue
        e = edg[0]
        if ne == 1 and nf == 2 and _has(fac, nf, edge_facets[e, 0]) and _has(fac, nf, edge_facets[e, 1]):
            p0, p1 = edge_points[e, 0], edge_points[e, 1]
            if ((c0 - p0[0]) ** 2 + (c1 - p0[1]) ** 2 + (c2 - p0[2]) ** 2 >= rho2
                    and (c0 - p1[0]) ** 2 + (c1 - p1[1]) ** 2 + (c2 - p1[2]) ** 2 >= rho2):
                out[r] = e * 8 + sees + WEDGE
            continue
        for end in range(2):
            s = edge_vertices[e, end]
            if s < 0 or vertex_kind[s] == NO_TABLE:
                continue
            vx, vy, vz = vertex_position[s, 0], vertex_position[s, 1], vertex_position[s, 2]
            if (c0 - vx) ** 2 + (c1 - vy) ** 2 + (c2 - vz) ** 2 >= (inner * (1.0 - 1e-7)) ** 2:  # v inside D
                continue
            own = vertex_offsets[s + 1] - vertex_offsets[s] >= 2
            for a in range(nf):
                own = own and _has(vertex_facets[vertex_offsets[s]:], vertex_offsets[s + 1] - vertex_offsets[s],
                                   fac[a])
            for b in range(ne):
                own = own and _has(vertex_edges[vertex_offsets[s]:], vertex_offsets[s + 1] - vertex_offsets[s],
                                   edg[b])
            if own:
                out[r] = s * 8 + sees + CONE
                break
    return out


def clean_cells(lo, cell, shape, state, start, slots, bvh_order, V, F, face_facet, facet_exact, facet_edge_offsets,
                facet_edges, edge_facets, edge_points, vertex_position, vertex_offsets, vertex_facets, vertex_edges,
                vertex_kind, h) -> np.ndarray:
    """The near cells' codes (:func:`classify_cells`); empty when the cells have no triangle lists."""
    if len(start) == 0 or max(len(edge_facets), len(facet_edge_offsets), len(vertex_position)) >= 1 << 28:
        return np.zeros(0, np.int32)
    # each shared edge's end vertices (-1 where an end is no shared vertex): every cone entry names
    # its vertex and an edge, whose nearer end point is that vertex
    edge_vertices = np.full((len(edge_facets), 2), -1, np.int64)
    owner = np.repeat(np.arange(len(vertex_position)), np.diff(vertex_offsets))
    e = np.asarray(vertex_edges)
    ok = e >= 0
    owner, e = owner[ok], e[ok]
    d = np.linalg.norm(edge_points[e] - vertex_position[owner][:, None, :], axis=2)
    edge_vertices[e, (d[:, 1] < d[:, 0]).astype(np.int64)] = owner
    return classify_cells(lo, cell, shape, state, start, slots, bvh_order, V, F, face_facet, facet_exact,
                          facet_edge_offsets, facet_edges, edge_facets, edge_points, edge_vertices, vertex_position,
                          vertex_offsets, vertex_facets, vertex_edges, vertex_kind, h)


@inlined  # one call site
def _cone_side(vertex_offsets, vertex_position, vertex_rays, vertex_facets, vertex_sector_angle, facet_normal, s,
               x0, x1, x2, c_d, c_sec, c_ray):
    """Solid side of x from vertex s's cone alone: the pseudo-normal of its nearest feature (a
    sector's facet normal, a ray's two normals, or the apex's angle-weighted normals)."""
    j0 = vertex_offsets[s]
    n = vertex_offsets[s + 1] - j0
    ks = 0
    kr = 0
    for k in range(1, n):
        if c_sec[k] < c_sec[ks]:
            ks = k
        if c_ray[k] < c_ray[kr]:
            kr = k
    if c_sec[ks] < c_ray[kr]:  # the nearest point lies inside sector ks
        return c_d[ks] < 0.0
    rx = x0 - vertex_position[s, 0]
    ry = x1 - vertex_position[s, 1]
    rz = x2 - vertex_position[s, 2]
    u = vertex_rays[j0 + kr]
    t = rx * u[0] + ry * u[1] + rz * u[2]
    if t > 0.0:  # on ray kr, between sectors kr - 1 and kr: x - q is orthogonal to the ray
        na = facet_normal[vertex_facets[j0 + (kr - 1 if kr > 0 else n - 1)]]
        nb = facet_normal[vertex_facets[j0 + kr]]
        return ((rx - t * u[0]) * (na[0] + nb[0]) + (ry - t * u[1]) * (na[1] + nb[1])
                + (rz - t * u[2]) * (na[2] + nb[2])) < 0.0
    p0 = 0.0
    p1 = 0.0
    p2 = 0.0
    for k in range(n):
        w = vertex_sector_angle[j0 + k]
        nrm = facet_normal[vertex_facets[j0 + k]]
        p0 += w * nrm[0]
        p1 += w * nrm[1]
        p2 += w * nrm[2]
    return rx * p0 + ry * p1 + rz * p2 < 0.0


@inner
def clean_plane(facet_normal, facet_offset, plane_values, plane_tangents, plane_lo, plane_inv_step, h, inv_h, i,
                x0, x1, x2):
    """(settled, some feature within h, gamma', gradient (3), planes, edges and vertices used, inside)
    of x in a PLANE cell of facet i: S1 of its plane. Always settled."""
    h2 = h * h
    nrm = facet_normal[i]
    d = x0 * nrm[0] + x1 * nrm[1] + x2 * nrm[2] - facet_offset[i]
    inside = d < 0.0
    if d * d >= h2:
        return True, False, 1.0 if inside else 0.0, 0.0, 0.0, 0.0, 0, 0, 0, inside
    sf = -1.0 if inside else 1.0
    s1, ds1 = plane(plane_values, plane_tangents, plane_lo, plane_inv_step, inv_h, sf * d)
    c = ds1 * sf
    if inside:
        return True, True, 1.0 - s1, -c * nrm[0], -c * nrm[1], -c * nrm[2], 1, 0, 0, inside
    return True, True, s1, c * nrm[0], c * nrm[1], c * nrm[2], 1, 0, 0, inside


@inlined  # one call site (evaluate_block)
def clean_wedge(facet_normal, facet_offset, edge_facets, edge_points, edge_convex, edge_beta, edge_inv_2sin,
                edge_inv_2cos, edge_slice, edge_generic, edge_generic_lo, edge_generic_inv_step, edge_slices, slice_lo,
                slice_inv_step, plane_values, plane_tangents, plane_lo, plane_inv_step, h, inv_h, i, x0, x1, x2):
    """As :func:`clean_plane`, in a WEDGE cell of shared edge i: the net form of that edge alone.
    Where both facets are within h and the edge is not, two sheets: their sum while x sees both from
    the front (their back half-spaces are disjoint in the ball), else not settled (the general
    path integrates)."""
    h2 = h * h
    a = edge_facets[i, 0]
    b = edge_facets[i, 1]
    na = facet_normal[a]
    nb = facet_normal[b]
    da = x0 * na[0] + x1 * na[1] + x2 * na[2] - facet_offset[a]
    db = x0 * nb[0] + x1 * nb[1] + x2 * nb[2] - facet_offset[b]
    solid_convex = edge_convex[i]
    inside = (da < 0.0 and db < 0.0) if solid_convex else (da < 0.0 or db < 0.0)
    p0 = edge_points[i, 0]
    p1 = edge_points[i, 1]
    ux, uy, uz = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    wx, wy, wz = x0 - p0[0], x1 - p0[1], x2 - p0[2]
    L2 = ux * ux + uy * uy + uz * uz
    tt = fmin(fmax((wx * ux + wy * uy + wz * uz) / L2, 0.0), 1.0)
    ex, ey, ez = wx - tt * ux, wy - tt * uy, wz - tt * uz
    de2 = ex * ex + ey * ey + ez * ez
    # facet a lies on the side of the edge where plane b is behind it (convex) or ahead (concave):
    # in-plane directions n_a x u and n_b x u, oriented by that rule
    ma0, ma1, ma2 = na[1] * uz - na[2] * uy, na[2] * ux - na[0] * uz, na[0] * uy - na[1] * ux
    mb0, mb1, mb2 = nb[1] * uz - nb[2] * uy, nb[2] * ux - nb[0] * uz, nb[0] * uy - nb[1] * ux
    sa = (wx * ma0 + wy * ma1 + wz * ma2) * (ma0 * nb[0] + ma1 * nb[1] + ma2 * nb[2])
    sb = (wx * mb0 + wy * mb1 + wz * mb2) * (mb0 * na[0] + mb1 * na[1] + mb2 * na[2])
    if solid_convex:
        sa, sb = -sa, -sb
    act_a = (da * da if sa >= 0.0 else de2) < h2
    act_b = (db * db if sb >= 0.0 else de2) < h2
    act_e = de2 < h2
    if act_e:  # a facet is never farther than the edge (rounding aside)
        act_a = act_b = True
    if not (act_a or act_b):
        return True, False, 1.0 if inside else 0.0, 0.0, 0.0, 0.0, 0, 0, 0, inside
    sf = -1.0 if inside else 1.0
    if act_a and act_b and not act_e and (sf * da < 0.0 or sf * db < 0.0):
        # two sheets within h, one seen from behind (an acute wedge): the general path integrates
        return False, False, 0.0, 0.0, 0.0, 0.0, 0, 0, 0, inside
    value = 0.0
    g0 = 0.0
    g1 = 0.0
    g2 = 0.0
    wa = 1.0
    if act_e:  # the net form of docs/method.md §4 for one edge, from x's own side
        convex = solid_convex != inside
        sign = 1.0 if convex else -1.0
        s2, d1, d2 = edge(edge_beta, edge_inv_2sin, edge_inv_2cos, edge_slice, edge_generic, edge_generic_lo,
                          edge_generic_inv_step, edge_slices, slice_lo, slice_inv_step, plane_values,
                          plane_tangents, plane_lo, plane_inv_step, inv_h, i, sf * da, sf * db)
        value = sign * s2
        c = sign * sf
        g0 = c * (d1 * na[0] + d2 * nb[0])
        g1 = c * (d1 * na[1] + d2 * nb[1])
        g2 = c * (d1 * na[2] + d2 * nb[2])
        if convex:
            wa = 0.0
    for side in range(2):
        if wa == 0.0 or not (act_a if side == 0 else act_b):
            continue
        nrm = na if side == 0 else nb
        s1, ds1 = plane(plane_values, plane_tangents, plane_lo, plane_inv_step, inv_h,
                        sf * (da if side == 0 else db))
        value += s1
        c = ds1 * sf
        g0 += c * nrm[0]
        g1 += c * nrm[1]
        g2 += c * nrm[2]
    if inside:
        value, g0, g1, g2 = 1.0 - value, -g0, -g1, -g2
    return True, True, value, g0, g1, g2, np.int64(act_a) + np.int64(act_b), np.int64(act_e), 0, inside


@inlined  # one call site (evaluate_block)
def clean_cone(vertex_position, vertex_offsets, vertex_facets, vertex_rays, vertex_sector_angle, vertex_sector_reflex,
               vertex_kind, vertex_rotation, vertex_octants, facet_normal, octant, octant_lo,
               octant_inv_step, vertex_shape, shape_radius, shapes, shape_lo, shape_inv_step, h, inv_h, i, x0, x1, x2,
               c_d, c_sec, c_ray, need_side, sees_all):
    """As :func:`clean_plane`, in a CONE cell of shared vertex i: |cone_i| from its table. Not
    settled beyond the table's cube (a shape table), where gamma' is the vertex's core sum (C_v = 0
    beyond the reach, which the cube contains): "some feature within h" is then set and the caller
    sums the core from side ``inside``, with ``c_d``, ``c_sec`` and ``c_ray`` holding x's cone
    features. ``need_side`` False: where x surely sees the cone (``sees_all``: its cell does, or
    the apex lies within h) the side (diagnostics only) is not computed, and the counts of planes
    and edges are 0."""
    h2 = h * h
    j0 = vertex_offsets[i]
    n = vertex_offsets[i + 1] - j0
    a0, a1, a2 = vertex_position[i, 0], vertex_position[i, 1], vertex_position[i, 2]
    rx, ry, rz = x0 - a0, x1 - a1, x2 - a2
    # gamma' = |cone_i| wherever its table holds it, also beyond the vertex's reach (where the
    # general path sums the core instead: the same value, up to the tables' errors)
    in_table = cone_covers(vertex_rotation, vertex_position, vertex_kind, vertex_shape, shape_radius, inv_h, i, x0, x1,
                           x2)
    n_act = 0
    n_rays = 0
    inside = False
    if need_side or not in_table or not (sees_all or rx * rx + ry * ry + rz * rz < h2):
        # (else x sees the cone, its cell all does or the apex lies within h, and only the side, for
        # diagnostics, needs more)
        cone_features(vertex_offsets, vertex_position, facet_normal, vertex_facets, vertex_rays, vertex_sector_reflex,
                      i, x0, x1, x2, c_d, c_sec, c_ray)
        for k in range(n):
            if c_sec[k] < h2:
                n_act += 1
            if c_ray[k] < h2 and c_sec[k] < h2 and c_sec[k - 1 if k > 0 else n - 1] < h2:
                n_rays += 1
        inside = _cone_side(vertex_offsets, vertex_position, vertex_rays, vertex_facets, vertex_sector_angle,
                            facet_normal, i, x0, x1, x2, c_d, c_sec, c_ray)
        if n_act == 0:
            return True, False, 1.0 if inside else 0.0, 0.0, 0.0, 0.0, 0, 0, 0, inside
        if not in_table:  # C_v = 0 here: gamma' is v's core (the caller sums it, from this side)
            return False, True, 0.0, 0.0, 0.0, 0.0, n_act, n_rays, 0, inside
    value, g0, g1, g2 = cone(vertex_rotation, vertex_position, vertex_kind, vertex_octants, octant, octant_lo,
                             octant_inv_step, vertex_shape, shape_radius, shapes, shape_lo, shape_inv_step, inv_h, i,
                             x0, x1, x2)
    return True, True, value, g0, g1, g2, n_act, n_rays, 1, inside
