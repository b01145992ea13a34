"""Algorithm 1 per particle, compiled, with the choice between the table path and the exact path.

:func:`evaluate_block` runs the whole per-particle computation (docs/runtime.md §2) over a block:

1. the far-field cell: a far cell answers at once, a clean near cell from its one plane, wedge
   or cone (clean_cells.py); otherwise the triangles within h of x, from the near cell's list (or
   the BVH); none: the side of the cell's centre or of the nearest triangle (path FAR);
2. the side of x (solid or fluid) from the nearest of them and its pseudo-normal. A particle that
   a vertex without a table reaches (every near particle of a curved mesh), or two vertices do
   (residuals do not add up in general, docs/method.md §5), is integrated at once instead, and
   takes its side from the sign of the triangle sum when that is sure;
3. the active facets, shared edges and the vertex residual; the TABLE path serves x when at most
   one vertex is in reach and has a residual table, the active facets form one sheet (without a
   vertex term, one whose unjoined facets correct no common region within h), none of them is
   flagged non-planar, and the lists fit the work arrays; otherwise the EXACT path
   integrates the triangles within h in closed form (exact_path.py);
4. TABLE: the net form of docs/method.md §4 from the particle's own side, plus the vertex
   residual C_v = |cone_v| - core_v (§5), its core formed with the same rules, where the cone's
   active sectors and rays are exactly x's active facets and edges (else EXACT).

Its arguments are the :class:`~sphprep.runtime.model.Model`'s fields and a :class:`Work` of
scratch arrays owned by the calling thread (``evaluate.new_work``), all plain arrays. A solver's
own ``@njit`` loop calls it through ``evaluate.gamma_into`` (README, "Calling the runtime from
compiled code").
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from .table_blocks import NO_TABLE, cone, edge, plane
from .bvh import STACK, _box_d2, _inside9, ball_items, nearest_face
from .distance import closest_on_triangle9, cone_features
from .farfield import NEAR_FLUID, NEAR_SOLID, cell_of, near_rank
from .exact_path import surface_tol
from .exact_entry import call_exact
from .clean_cells import PLANE, SEES_ALL, WEDGE, clean_cone, clean_plane, clean_wedge
from .jit import fmax, fmin, inlined, inner

#: paths, as reported per particle in the diagnostics
FAR, TABLE, EXACT = 0, 1, 2
#: returned instead of a path when ``work.tri`` is too small (n_planes then holds the size needed),
#: and when the exact path is wanted but not compiled yet (exact_entry: address 0)
GROW, NEED_EXACT = -1, -2

#: a feature whose squared distance lies within this relative band of h^2 is "at h": rounding could
#: count it active in one sum and not in another (the scene's facets and edges against a vertex
#: cone's sectors and rays), and C_v would not cancel; such particles take the exact path
AT_H = 1e-9

#: a triangle sum farther than this from 0 has a sure sign: n terms of at most ~1 in size, each
#: good to a few eps, round to ~n eps (1e-13 for n = 500); a particle whose sum is closer to 0
#: (gamma' within 1e-9 of 0 or 1) takes its side from the nearest triangle instead
SUM_CLEAR = 1e-9

#: capacity of the per-particle feature lists; a particle that needs more takes the exact path
CAP = 64


class Work(NamedTuple):
    """Scratch arrays for one thread (see :func:`new_work`)."""

    tri: np.ndarray        # candidate triangles from the BVH (grown by the caller when needed)
    kept: np.ndarray       # triangles within h
    kept_d2: np.ndarray    # and their squared distances
    fac: np.ndarray        # active facets (scene ids)
    fac_d: np.ndarray      # signed distance to each active facet's plane
    fac_dist: np.ndarray   # distance to the facet polygon
    weight: np.ndarray     # 1 - b_p
    label: np.ndarray      # sheet label
    edg: np.ndarray        # active shared edges (scene ids)
    edg_a: np.ndarray      # local index of each edge's first facet
    edg_b: np.ndarray      # and second facet
    vsel: np.ndarray       # the vertex whose residual reaches x (one at most: vertices_in_reach)
    # cone scratch, one entry per sector/ray of the vertex being summed
    c_d: np.ndarray
    c_sec: np.ndarray
    c_ray: np.ndarray
    c_w: np.ndarray
    c_lab: np.ndarray
    c_link: np.ndarray
    stack: np.ndarray      # BVH traversal stacks
    stack_d2: np.ndarray
    fac_s1: np.ndarray     # the scene's S1 lookups per active facet, reused by the vertex cores
    fac_ds1: np.ndarray
    edg_s2: np.ndarray     # the scene's S2 lookups per active edge
    edg_gv: np.ndarray     # and their gradient vectors dS2/dd1 n1 + dS2/dd2 n2


@inner
def _index_of(items, n, value):
    """Position of ``value`` among ``items[:n]``, -1 if absent (the per-particle lists are short)."""
    for q in range(n):
        if items[q] == value:
            return q
    return -1


@inner
def _root(label, i):
    while label[i] != i:
        label[i] = label[label[i]]
        i = label[i]
    return i


@inner
def _edge_between(a, b, edg, edg_a, edg_b, ne):
    """Index in edg of the active edge joining active facets a and b, or -1."""
    for j in range(ne):
        if (edg_a[j] == a and edg_b[j] == b) or (edg_a[j] == b and edg_b[j] == a):
            return j
    return -1


@inner
def _inside_all(y0, y1, y2, q0, a0, a1, a2, q1, b0, b1, b2, q2, c0, c1, c2, tol):
    """Offset y from x satisfies q_k + m_k . y >= 0 for the three constraints (to ``tol``)."""
    return (q0 + a0 * y0 + a1 * y1 + a2 * y2 >= -tol and q1 + b0 * y0 + b1 * y1 + b2 * y2 >= -tol
            and q2 + c0 * y0 + c1 * y1 + c2 * y2 >= -tol)


@inner
def _on_two(q0, a0, a1, a2, q1, b0, b1, b2):
    """(ok, y): the offset to the nearest point of the line m_0 . y = -q_0, m_1 . y = -q_1 (not ok:
    parallel planes)."""
    g = a0 * b0 + a1 * b1 + a2 * b2
    det = 1.0 - g * g
    if det < 1e-12:
        return False, 0.0, 0.0, 0.0
    l0 = (-q0 + g * q1) / det
    l1 = (-q1 + g * q0) / det
    return True, l0 * a0 + l1 * b0, l0 * a1 + l1 * b1, l0 * a2 + l1 * b2


@inner
def _near_region(q0, a0, a1, a2, q1, b0, b1, b2, q2, c0, c1, c2, h):
    """Whether the region {q_k + m_k . y >= 0} of three half-spaces (unit normals m_0 = a, m_1 = b,
    m_2 = c; y the offset from x; q_2 = 1, c = 0 for two of them) comes within h of x. The nearest
    point of a convex region is the projection of x on the planes of some subset of its
    constraints that satisfies the rest: every subset is tried."""
    tol = 1e-12 * h
    lim = (h * (1.0 + 4.0 * AT_H)) ** 2
    if _inside_all(0.0, 0.0, 0.0, q0, a0, a1, a2, q1, b0, b1, b2, q2, c0, c1, c2, tol):
        return True
    for k in range(3):
        if k == 0:
            q, m0, m1, m2 = q0, a0, a1, a2
        elif k == 1:
            q, m0, m1, m2 = q1, b0, b1, b2
        else:
            q, m0, m1, m2 = q2, c0, c1, c2
        y0, y1, y2 = -q * m0, -q * m1, -q * m2
        if (m0 != 0.0 or m1 != 0.0 or m2 != 0.0) and q * q < lim and \
                _inside_all(y0, y1, y2, q0, a0, a1, a2, q1, b0, b1, b2, q2, c0, c1, c2, tol):
            return True
    for k in range(3):
        if k == 0:
            ok, y0, y1, y2 = _on_two(q0, a0, a1, a2, q1, b0, b1, b2)
        elif k == 1:
            ok, y0, y1, y2 = _on_two(q0, a0, a1, a2, q2, c0, c1, c2)
        else:
            ok, y0, y1, y2 = _on_two(q1, b0, b1, b2, q2, c0, c1, c2)
        if ok and y0 * y0 + y1 * y1 + y2 * y2 < lim and \
                _inside_all(y0, y1, y2, q0, a0, a1, a2, q1, b0, b1, b2, q2, c0, c1, c2, tol):
            return True
    # the three planes' common point
    det = a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0)
    if abs(det) < 1e-9:
        return False
    r0, r1, r2 = -q0, -q1, -q2
    y0 = (r0 * (b1 * c2 - b2 * c1) - a1 * (r1 * c2 - b2 * r2) + a2 * (r1 * c1 - b1 * r2)) / det
    y1 = (a0 * (r1 * c2 - b2 * r2) - r0 * (b0 * c2 - b2 * c0) + a2 * (b0 * r2 - r1 * c0)) / det
    y2 = (a0 * (b1 * r2 - r1 * c1) - a1 * (b0 * r2 - r1 * c0) + r0 * (b0 * c1 - b1 * c0)) / det
    return y0 * y0 + y1 * y1 + y2 * y2 < lim


@inner
def _unjoined_facets_interact(fac, nf, edg, edg_a, edg_b, ne, edge_convex, flip, facet_normal, fac_d, h):
    """Whether the pairwise net form may miss a part of the ball. For active facets a and b that no
    active edge joins but a facet c joins to both, the net form leaves out the triple term of
    inclusion-exclusion: the measure within the ball of (from x's own side, H the other side of a
    plane, P x's side) H_c, P_a, P_b for two convex edges; H_a, H_b, P_c for two concave ones; and
    for one of each, the region its two corrections share, P_a and H_b (a joined by the convex
    edge). x takes the exact path where that region comes within h of it: a strip 0.74 h wide
    between two converging convex edges (a knife beside a chamfer) was off by 0.18. Without such a
    facet c (a longer chain), or with edges of both kinds at c, it takes the exact path where the
    two facets' own sides (P for a convex edge, H for a concave one) meet within h."""
    sf = -1.0 if flip else 1.0
    for a in range(nf):
        for b in range(a + 1, nf):
            if _edge_between(a, b, edg, edg_a, edg_b, ne) >= 0:
                continue
            c = -1
            ja = jb = -1
            for cc in range(nf):
                if cc == a or cc == b:
                    continue
                ja = _edge_between(a, cc, edg, edg_a, edg_b, ne)
                jb = _edge_between(b, cc, edg, edg_a, edg_b, ne)
                if ja >= 0 and jb >= 0:
                    c = cc
                    break
            # P (x's side) where a facet's edge is convex, H where it is concave: q > 0 inside; the
            # third constraint (q, m) = (1, 0) always holds
            qc, m20, m21, m22 = 1.0, 0.0, 0.0, 0.0
            if c < 0:
                # a and b at either end of a longer chain: each side as its first edge has it
                ka = kb = 0
                for j in range(ne):
                    if ka == 0 and (edg_a[j] == a or edg_b[j] == a):
                        ka = 1 if edge_convex[edg[j]] != flip else -1
                    if kb == 0 and (edg_a[j] == b or edg_b[j] == b):
                        kb = 1 if edge_convex[edg[j]] != flip else -1
                if ka == 0 or kb == 0:
                    return True
            else:
                ka = 1 if edge_convex[edg[ja]] != flip else -1
                kb = 1 if edge_convex[edg[jb]] != flip else -1
                if ka == kb:
                    # H_c for two convex edges, P_c for two concave ones
                    s_c = (-1.0 if ka > 0 else 1.0) * sf
                    nc = facet_normal[fac[c]]
                    qc, m20, m21, m22 = s_c * fac_d[c], s_c * nc[0], s_c * nc[1], s_c * nc[2]
            sa = ka * sf
            sb = kb * sf
            na = facet_normal[fac[a]]
            nb = facet_normal[fac[b]]
            if _near_region(sa * fac_d[a], sa * na[0], sa * na[1], sa * na[2], sb * fac_d[b], sb * nb[0], sb * nb[1],
                            sb * nb[2], qc, m20, m21, m22, h):
                return True
    return False


@inner
def _plane_within(V, faces, face_normal, t, x0, x1, x2, h2):
    """Whether triangle t's plane may lie within h of x: clearly beyond h (never "at h", AT_H)
    rules the triangle out before any closest-point or integral work."""
    f = faces[t]
    dn = ((x0 - V[f[0], 0]) * face_normal[t, 0] + (x1 - V[f[0], 1]) * face_normal[t, 1]
          + (x2 - V[f[0], 2]) * face_normal[t, 2])
    return dn * dn < h2 * (1.0 + 4.0 * AT_H)


@inner
def cone_core(vertex_offsets, vertex_position, facet_normal, vertex_facets, vertex_rays, vertex_sector_reflex,
              vertex_edges, edge_convex, edge_beta, edge_inv_2sin, edge_inv_2cos, edge_slice, edge_generic,
              edge_generic_lo, edge_generic_inv_step, edge_slices, slice_lo, slice_inv_step, plane_values,
              plane_tangents, plane_lo, plane_inv_step, h, inv_h, s, x0, x1, x2, flip,
              c_d, c_sec, c_ray, c_w, c_lab, c_link, fac, nf, fac_s1, fac_ds1, edg, ne, edg_s2, edg_gv, ready):
    """The core sum (net form + sheet rule) of vertex s's own cone, from side ``flip``; ``ready``:
    ``c_d``, ``c_sec``, ``c_ray`` already hold x's :func:`~sphprep.runtime.distance.cone_features`.

    Returns (side value, gradient, some sector active, some feature at distance h (to rounding):
    then nothing else is meaningful and the caller takes the exact path). Mirrors the scene-level sum exactly,
    so that C_v = |cone_v| - core_v cancels the core's jumps (docs/method.md §5). A sector or
    ray that is also an active facet or edge of the scene reuses the scene's table lookup
    (``fac_s1``.., ``edg_s2``..): same value, half the lookups, and an exact cancellation.
    """
    h2 = h * h
    j0 = vertex_offsets[s]
    n = vertex_offsets[s + 1] - j0
    sf = -1.0 if flip else 1.0
    if not ready:
        cone_features(vertex_offsets, vertex_position, facet_normal, vertex_facets, vertex_rays, vertex_sector_reflex,
                      s, x0, x1, x2, c_d, c_sec, c_ray)
    n_act = 0
    behind = False
    for k in range(n):
        c_w[k] = 1.0
        c_lab[k] = k
        if abs(c_sec[k] - h2) <= AT_H * h2 or abs(c_ray[k] - h2) <= AT_H * h2:
            return 0.0, 0.0, 0.0, 0.0, True, True  # at h: the caller takes the exact path
        if c_sec[k] < h2:
            n_act += 1
            if c_d[k] < 0.0:
                behind = True
    if n_act == 0:
        return 0.0, 0.0, 0.0, 0.0, False, False
    value = 0.0
    g0 = 0.0
    g1 = 0.0
    g2 = 0.0
    # rays: ray k lies between sector k-1 and sector k; it counts when both sectors are active
    for k in range(n):
        kp = k - 1 if k > 0 else n - 1
        c_link[k] = c_ray[k] < h2 and c_sec[k] < h2 and c_sec[kp] < h2 and n > 1
        if not c_link[k]:
            continue
        e = vertex_edges[j0 + k]
        convex = edge_convex[e] != flip
        sign = 1.0 if convex else -1.0
        cached = _index_of(edg, ne, e)
        if cached >= 0:
            s2 = edg_s2[cached]
            v0, v1, v2 = edg_gv[cached, 0], edg_gv[cached, 1], edg_gv[cached, 2]
        else:
            s2, d1, d2 = edge(edge_beta, edge_inv_2sin, edge_inv_2cos, edge_slice, edge_generic, edge_generic_lo,
                              edge_generic_inv_step, edge_slices, slice_lo, slice_inv_step, plane_values,
                              plane_tangents, plane_lo, plane_inv_step, inv_h, e, sf * c_d[kp], sf * c_d[k])
            na = facet_normal[vertex_facets[j0 + kp]]
            nb = facet_normal[vertex_facets[j0 + k]]
            v0 = d1 * na[0] + d2 * nb[0]
            v1 = d1 * na[1] + d2 * nb[1]
            v2 = d1 * na[2] + d2 * nb[2]
        value += sign * s2
        c = sign * sf
        g0 += c * v0
        g1 += c * v1
        g2 += c * v2
        if convex:
            c_w[k] -= 1.0
            c_w[kp] -= 1.0
        ra = _root(c_lab, kp)
        rb = _root(c_lab, k)
        if ra != rb:
            c_lab[fmax(ra, rb)] = fmin(ra, rb)
    for k in range(n):
        if c_sec[k] >= h2:
            continue
        f = vertex_facets[j0 + k]
        cached = _index_of(fac, nf, f)
        if cached >= 0:
            s1, ds1 = fac_s1[cached], fac_ds1[cached]
        else:
            s1, ds1 = plane(plane_values, plane_tangents, plane_lo, plane_inv_step, inv_h, sf * c_d[k])
        nrm = facet_normal[f]
        value += c_w[k] * s1
        c = c_w[k] * ds1 * sf
        g0 += c * nrm[0]
        g1 += c * nrm[1]
        g2 += c * nrm[2]
    # the sheet rule: only needed when two or more sectors are active and one sees x from behind
    if n_act >= 2 and behind:
        n_sheets = 0
        s_other = 0.0
        best_dist = np.inf
        best_s = False
        for k in range(n):
            if c_sec[k] >= h2 or _root(c_lab, k) != k:
                continue
            # sheet rooted at k: its nearest sector, and its nearest linked ray for the tie rule
            sd = np.inf
            sk = -1
            for q in range(n):
                if c_sec[q] < h2 and _root(c_lab, q) == k and c_sec[q] < sd:
                    sd = c_sec[q]
                    sk = q
            inside_sheet = c_d[sk] < 0.0
            rd = np.inf
            rk = -1
            for q in range(n):
                if c_link[q] and _root(c_lab, q) == k and c_ray[q] < rd:
                    rd = c_ray[q]
                    rk = q
            if rk >= 0 and math.sqrt(rd) <= math.sqrt(sd) * (1.0 + 1e-9) + 1e-300:
                da = c_d[rk - 1 if rk > 0 else n - 1] < 0.0
                db = c_d[rk] < 0.0
                if edge_convex[vertex_edges[j0 + rk]]:
                    inside_sheet = da and db
                else:
                    inside_sheet = da or db
            n_sheets += 1
            if sd < best_dist:
                if n_sheets > 1 and best_s:
                    s_other += 1.0
                best_dist = sd
                best_s = inside_sheet
            elif inside_sheet:
                s_other += 1.0
        if flip:
            value -= (n_sheets - 1) - s_other
        else:
            value -= s_other
    return value, g0, g1, g2, True, False


@inner
def vertices_in_reach(node_lo, node_hi, node_first, node_count, item_lo, item_hi, order, vertex_position,
                      vertex_reach, vertex_kind, x0, x1, x2, out, stack):
    """The shared vertex whose reach contains x, into ``out[0]`` (returns 0 or 1); -1 as soon as one
    has no table (on a curved mesh that is the first one found) or a second one is found: the
    particle takes the exact path. Two vertex residuals do not add up in general (on a notched body
    at h near its size the sum was off by up to 0.97, docs/method.md §5). A traversal of the vertex
    BVH, whose boxes are the vertices' reach."""
    m = node_lo.shape[0]
    if m == 0:
        return 0
    stack[0] = 0
    sp = 1
    cnt = 0
    while sp > 0:
        sp -= 1
        node = stack[sp]
        if _box_d2(node_lo, node_hi, node, x0, x1, x2) > 0.0:
            continue
        c = node_count[node]
        if c > 0:
            f = node_first[node]
            for q in range(f, f + c):
                if _box_d2(item_lo, item_hi, q, x0, x1, x2) > 0.0:
                    continue
                s = order[q]
                dx = x0 - vertex_position[s, 0]
                dy = x1 - vertex_position[s, 1]
                dz = x2 - vertex_position[s, 2]
                if dx * dx + dy * dy + dz * dz >= vertex_reach[s] ** 2:
                    continue
                if vertex_kind[s] == NO_TABLE or cnt == 1:
                    return -1
                out[cnt] = s
                cnt += 1
        else:
            stack[sp] = node_first[node]
            stack[sp + 1] = node + 1
            sp += 2
    return cnt


@inlined
def _corner_without_table_in_reach(tri, n_cand, faces, corner_reach, x0, x1, x2):
    """A corner of the candidate triangles tri[:n_cand] is a shared vertex without a table whose
    reach holds x (then :func:`vertices_in_reach` answers -1, whatever else is near). On curved
    meshes, where no vertex has a table, nearly every particle finds one among its first
    candidates' corners: without the BVH traversal spot at h = 1 edge takes 0.89 to 0.91 of its time.
    One record per mesh vertex (position and reach squared, -1 with a table): a corner costs two
    dependent loads, not four."""
    for i in range(n_cand):
        t = tri[i]
        for c in range(3):
            v = faces[t, c]
            dx = x0 - corner_reach[v, 0]
            dy = x1 - corner_reach[v, 1]
            dz = x2 - corner_reach[v, 2]
            if dx * dx + dy * dy + dz * dz < corner_reach[v, 3]:
                return True
    return False


@numba.njit(cache=True, nogil=True, _nrt=False, no_cfunc_wrapper=True)
def evaluate_block(h, kernel, exact_cost, vertices, faces, face_facet, face_normal, edge_pseudonormal,
                   vertex_pseudonormal, corner_reach, tri_node_lo, tri_node_hi, tri_node_first, tri_node_count,
                   tri_item_lo, tri_item_hi, tri_order, facet_normal, facet_offset, facet_exact, facet_edge_offsets,
                   facet_edges, edge_facets, edge_points, edge_convex, edge_beta, edge_slice, vertex_position,
                   vertex_offsets, vertex_facets, vertex_edges, vertex_rays, vertex_sector_angle, vertex_reach,
                   vertex_kind, vertex_shape, vertex_rotation, vertex_octants, vtx_node_lo, vtx_node_hi,
                   vtx_node_first, vtx_node_count, vtx_item_lo, vtx_item_hi, vtx_order, plane_values,
                   plane_tangents, plane_lo, plane_inv_step, edge_generic, edge_generic_lo, edge_generic_inv_step,
                   edge_slices, slice_lo, slice_inv_step, octant, octant_lo, octant_inv_step, shapes, shape_lo,
                   shape_inv_step, shape_radius, grid_lo, grid_cell, grid_shape, grid_state, outside,
                   edge_inv_2sin, edge_inv_2cos, vertex_sector_reflex, cell_index, cell_start, cell_slots,
                   cell_clean, tri, kept, kept_d2, fac, fac_d, fac_dist, weight, label, edg, edg_a, edg_b, vsel, c_d,
                   c_sec, c_ray, c_w, c_lab, c_link, stack, stack_d2, fac_s1, fac_ds1, edg_s2, edg_gv,
                   points, rotation, translation, start, stop, chunk, stride, resume, exact_address, out_gamma,
                   out_grad, out_path, out_planes, out_edges, out_vertices, out_inside):
    """The particles of ``points`` (world frame; world = rotation @ body + translation) in the
    chunks of ``chunk`` that begin at start, start + stride, ... (below stop), from ``resume`` on:
    gamma (clamped to [0, 1]) into ``out_gamma``, d gamma/dx into ``out_grad`` if it is (N,3) (not
    (0,3)), and the diagnostics if ``out_path`` is (N,). The model's and the work's arrays are plain
    arguments and reference counting is off (``_nrt=False``), so nothing is unpacked, counted or
    allocated per particle. The exact path is the C entry at ``exact_address``
    (:func:`~sphprep.runtime.exact_entry.entry_address`). Returns -1 when done, the index of the
    first particle whose triangles did not fit in ``tri`` (the caller grows the work arrays and
    resumes there), or -2 - the index of the first that wants the exact path while
    ``exact_address`` is 0 (the caller compiles it and resumes there).

    Python calls it directly (:func:`~sphprep.runtime.evaluate.evaluate_into`, one call per
    thread, nogil): a compiled caller in between would optimise and generate its whole call tree
    once more (3 s of a cold first call, measured).
    """
    n_pts = points.shape[0]
    want_grad = out_grad.shape[0] == n_pts
    want_diag = out_path.shape[0] == n_pts
    RR = rotation
    TT = translation
    inv_h = 1.0 / h
    inv_cell = 1.0 / grid_cell
    # a scene whose vertices all have tables (an empty map) skips the corner test before the vertex
    # query: it could not succeed, and it cost the step and the plate 1.04 and 1.08 of their time
    some_without_table = corner_reach.shape[0] > 0
    for first in range(start, stop, stride):
        for ip in range(fmax(first, resume), fmin(first + chunk, stop)):
            # body frame: R^T (x - t)
            y0 = points[ip, 0] - TT[0]
            y1 = points[ip, 1] - TT[1]
            y2 = points[ip, 2] - TT[2]
            x0 = RR[0, 0] * y0 + RR[1, 0] * y1 + RR[2, 0] * y2
            x1 = RR[0, 1] * y0 + RR[1, 1] * y1 + RR[2, 1] * y2
            x2 = RR[0, 2] * y0 + RR[1, 2] * y1 + RR[2, 2] * y2
            r_v, r_g0, r_g1, r_g2, r_nf, r_ne, r_nv, r_ins = 0.0, 0.0, 0.0, 0.0, 0, 0, 0, False
            while True:  # one pass; each outcome sets the r_* results and breaks
                cell = cell_of(grid_lo, inv_cell, grid_shape, x0, x1, x2)
                st = outside if cell < 0 else grid_state[cell]
                if st >= 0:  # a far cell: no surface within h of any of its points
                    r_v, r_g0, r_g1, r_g2 = float(st), 0.0, 0.0, 0.0
                    r_p, r_nf, r_ne, r_nv, r_ins = FAR, 0, 0, 0, st == 1
                    break

                h2 = h * h
                if cell_index.shape[0] > 0:
                    rank = near_rank(cell_index, cell)
                    code = cell_clean[rank] if cell_clean.shape[0] > 0 else 0
                    if code != 0:
                        # one plane, wedge or cone within h of the whole cell: answered from it alone.
                        # The wedge and the cone are always inlined: a call pushes each of their ~20
                        # arrays as 7-11 words (inlined, the edge band ran 0.87 and the corner band 0.78
                        # of the time); the plane's call (6 arrays) costs little: inlining it gained
                        # nothing
                        kind = code & 3
                        s = code >> 3
                        if kind == PLANE:
                            ok, active, r_v, r_g0, r_g1, r_g2, r_nf, r_ne, r_nv, r_ins = clean_plane(
                                facet_normal, facet_offset, plane_values, plane_tangents, plane_lo, plane_inv_step, h,
                                inv_h, s, x0, x1, x2)
                        elif kind == WEDGE:
                            ok, active, r_v, r_g0, r_g1, r_g2, r_nf, r_ne, r_nv, r_ins = clean_wedge(
                                facet_normal, facet_offset, edge_facets, edge_points, edge_convex, edge_beta,
                                edge_inv_2sin, edge_inv_2cos, edge_slice, edge_generic, edge_generic_lo,
                                edge_generic_inv_step, edge_slices, slice_lo, slice_inv_step, plane_values,
                                plane_tangents, plane_lo, plane_inv_step, h, inv_h, s, x0, x1, x2)
                        else:
                            ok, active, r_v, r_g0, r_g1, r_g2, r_nf, r_ne, r_nv, r_ins = clean_cone(
                                vertex_position, vertex_offsets, vertex_facets, vertex_rays, vertex_sector_angle,
                                vertex_sector_reflex, vertex_kind, vertex_rotation, vertex_octants,
                                facet_normal, octant, octant_lo, octant_inv_step, vertex_shape, shape_radius, shapes,
                                shape_lo, shape_inv_step, h, inv_h, s, x0, x1, x2, c_d, c_sec, c_ray, want_diag,
                                (code & SEES_ALL) != 0)
                        if ok:
                            r_p = TABLE if active else FAR
                            break
                        if active:
                            # a cone cell beyond v's table (a shape table's cube): there C_v = 0, gamma' is v's core
                            core, c0, c1, c2, some, ambiguous = cone_core(
                                vertex_offsets, vertex_position, facet_normal, vertex_facets, vertex_rays,
                                vertex_sector_reflex, vertex_edges, edge_convex, edge_beta, edge_inv_2sin,
                                edge_inv_2cos, edge_slice, edge_generic, edge_generic_lo, edge_generic_inv_step,
                                edge_slices, slice_lo, slice_inv_step, plane_values, plane_tangents, plane_lo,
                                plane_inv_step, h, inv_h, s, x0, x1, x2, r_ins, c_d, c_sec, c_ray, c_w, c_lab, c_link,
                                fac, np.int64(0), fac_s1, fac_ds1, edg, np.int64(0), edg_s2, edg_gv, np.bool_(True))
                            if not ambiguous:
                                if r_ins:
                                    core, c0, c1, c2 = 1.0 - core, -c0, -c1, -c2
                                r_v, r_g0, r_g1, r_g2, r_p, r_nf, r_ne, r_nv = core, c0, c1, c2, TABLE, r_nf, r_ne, 0
                                break
                    # the near cell's list holds every triangle whose box can come within h of its points:
                    # the same box test as the BVH query, over a short contiguous list, without branches
                    # (half the entries would mispredict) and with unsigned indices (no wraparound code)
                    n_cand = 0
                    last = tri.shape[0] - 1
                    for q in range(cell_start[rank], cell_start[rank + 1]):
                        sl = np.uint64(cell_slots[q])
                        tri[fmin(n_cand, last)] = sl  # a slot is its triangle id (model.py)
                        n_cand += _box_d2(tri_item_lo, tri_item_hi, sl, x0, x1, x2) < h2
                else:
                    n_cand = ball_items(tri_node_lo, tri_node_hi, tri_node_first, tri_node_count, tri_item_lo,
                                        tri_item_hi, tri_order, x0, x1, x2, h, tri, stack)
                if n_cand >= tri.shape[0]:  # full (the branch-free writes may have overwritten the last)
                    r_v, r_g0, r_g1, r_g2, r_p, r_nf, r_ne, r_nv, r_ins = 0.0, 0.0, 0.0, 0.0, GROW, n_cand, 0, 0, False
                    break
                # counters start as np.int64, not a literal 0 (and flags as np.bool_): numba would compile
                # the callees they reach (solid_fraction9, cone_core) once more for each literal type
                n_kept = np.int64(0)
                best = np.inf
                bf, br, bk, bqx, bqy, bqz = -1, 0, 0, 0.0, 0.0, 0.0
                V = vertices
                at_h = False
                # the vertex whose residual reaches x; one without a table, or two, send x to the exact path
                if some_without_table and _corner_without_table_in_reach(
                        tri, n_cand, faces, corner_reach, x0, x1, x2):
                    nv = np.int64(-1)  # what the query below would answer, without its traversal
                else:
                    nv = vertices_in_reach(vtx_node_lo, vtx_node_hi, vtx_node_first, vtx_node_count, vtx_item_lo,
                                           vtx_item_hi, vtx_order, vertex_position, vertex_reach, vertex_kind, x0, x1,
                                           x2, vsel, stack)
                skip_closest = False
                if nv < 0 and exact_address == 0:  # (the caller compiles the exact path, and resumes here)
                    r_p = NEED_EXACT
                    break
                if nv < 0:
                    # the exact path over the box test's candidates, without their closest points (every
                    # particle of a curved mesh comes here): the sum's sign gives the side, and a triangle
                    # beyond h adds exactly 0. Near the surface itself, or with a sum too close to 0 for its
                    # sign to be sure, the particle goes the general way below. No plane test first: on
                    # curved meshes it rules out 2 to 4 % of the candidates, for a dependent load each
                    R, g0, g1, g2, best_u = call_exact(exact_address, 0, x0, x1, x2, tri, n_cand, vertices, faces, h,
                                                       False)
                    tau2 = surface_tol(x0, x1, x2, h) ** 2
                    if best_u >= 1.0:  # no triangle within h: "none kept" below
                        skip_closest = True
                    elif best_u >= tau2 and abs(R) > SUM_CLEAR:
                        ins = R < 0.0
                        r_v, r_g0, r_g1, r_g2, r_p, r_nf, r_ne, r_nv, r_ins = (
                            (1.0 if ins else 0.0) + R, g0, g1, g2, EXACT, 0, 0, 0, ins)
                        break
                for i in range(n_cand if not skip_closest else 0):
                    t = tri[i]
                    f = faces[t]
                    # the plane first: a triangle whose plane is clearly beyond h is skipped without the
                    # closest-point test, which branches on every Voronoi region
                    if not _plane_within(V, faces, face_normal, t, x0, x1, x2, h2):
                        continue
                    d2, region, k, qx, qy, qz = closest_on_triangle9(
                        x0, x1, x2, V[f[0], 0], V[f[0], 1], V[f[0], 2], V[f[1], 0], V[f[1], 1], V[f[1], 2],
                        V[f[2], 0], V[f[2], 1], V[f[2], 2])
                    if abs(d2 - h2) <= AT_H * h2:
                        at_h = True
                    if d2 < h2:
                        kept[n_kept] = t
                        kept_d2[n_kept] = d2
                        n_kept += 1
                        if d2 < best:
                            best = d2
                            bf, br, bk, bqx, bqy, bqz = t, region, k, qx, qy, qz
                centre_known = st == NEAR_FLUID or st == NEAR_SOLID
                if n_kept == 0 and not centre_known:
                    # no surface within h, in a cell too coarse to know its centre's side: the side of the
                    # nearest triangle. The cell is a near cell of the far-field grid, so a triangle lies
                    # within h + a cell diagonal: search that ball first
                    bound = h + 1.75 * grid_cell
                    bf, best, br, bk, bqx, bqy, bqz = nearest_face(tri_node_lo, tri_node_hi, tri_node_first,
                                                                   tri_node_count, tri_item_lo, tri_item_hi, tri_order,
                                                                   vertices, faces, x0, x1, x2, bound * bound, stack,
                                                                   stack_d2)
                    if bf < 0:
                        bf, best, br, bk, bqx, bqy, bqz = nearest_face(tri_node_lo, tri_node_hi, tri_node_first,
                                                                       tri_node_count, tri_item_lo, tri_item_hi,
                                                                       tri_order, vertices, faces, x0, x1, x2, np.inf,
                                                                       stack, stack_d2)
                if n_kept == 0 and centre_known:
                    # no surface within h, and the cell's centre lies within h of x: the centre's side
                    inside = st == NEAR_SOLID
                else:
                    inside = _inside9(x0, x1, x2, bf, br, bk, bqx, bqy, bqz, face_normal, edge_pseudonormal,
                                      vertex_pseudonormal, faces)
                if n_kept == 0:
                    r_v, r_g0, r_g1, r_g2, r_p, r_nf, r_ne, r_nv, r_ins = (
                            1.0 if inside else 0.0), 0.0, 0.0, 0.0, FAR, 0, 0, 0, inside
                    break

                exact = False
                nf = np.int64(0)
                if nv < 0:
                    exact = True
                    nv = 0
                # active facets, each with its nearest triangle distance
                cap = fac.shape[0]
                for i in range(n_kept if not exact else 0):
                    p = face_facet[kept[i]]
                    d2 = kept_d2[i]
                    found = _index_of(fac, nf, p)
                    if found >= 0:
                        if d2 < fac_dist[found]:
                            fac_dist[found] = d2
                        continue
                    if nf == cap or facet_exact[p]:
                        exact = True
                        break
                    fac[nf] = p
                    fac_dist[nf] = d2
                    nrm = facet_normal[p]
                    fac_d[nf] = x0 * nrm[0] + x1 * nrm[1] + x2 * nrm[2] - facet_offset[p]
                    weight[nf] = 1.0
                    label[nf] = nf
                    nf += 1

                # active shared edges: both facets active, segment within h
                ne = np.int64(0)
                if not exact:
                    ecap = edg.shape[0]
                    for a in range(nf):
                        p = fac[a]
                        for q in range(facet_edge_offsets[p], facet_edge_offsets[p + 1]):
                            e = facet_edges[q]
                            if edge_facets[e, 0] != p:
                                continue  # each edge once, from its first facet
                            other = edge_facets[e, 1]
                            b = _index_of(fac, nf, other)
                            if b < 0:
                                continue
                            p0 = edge_points[e, 0]
                            p1 = edge_points[e, 1]
                            ux, uy, uz = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
                            L2 = ux * ux + uy * uy + uz * uz
                            tt = ((x0 - p0[0]) * ux + (x1 - p0[1]) * uy + (x2 - p0[2]) * uz) / L2 if L2 > 0 else 0.0
                            tt = fmin(fmax(tt, 0.0), 1.0)
                            dx, dy, dz = x0 - p0[0] - tt * ux, x1 - p0[1] - tt * uy, x2 - p0[2] - tt * uz
                            de2 = dx * dx + dy * dy + dz * dz
                            if abs(de2 - h2) <= AT_H * h2:
                                at_h = True
                            if de2 >= h2:
                                continue
                            if ne == ecap:
                                exact = True
                                break
                            edg[ne] = e
                            edg_a[ne] = a
                            edg_b[ne] = b
                            ne += 1
                            ra = _root(label, a)
                            rb = _root(label, b)
                            if ra != rb:
                                label[fmax(ra, rb)] = fmin(ra, rb)
                        if exact:
                            break
                if not exact:
                    roots = 0
                    for a in range(nf):
                        if _root(label, a) == a:
                            roots += 1
                    sf0 = -1.0 if inside else 1.0
                    if roots > 1:
                        # several sheets within h: exact on the tables only while x sees none of them from
                        # behind (then their back half-spaces are disjoint in the ball); thin walls, plate
                        # rims and gaps seen from behind take the exact path
                        for a in range(nf):
                            if sf0 * fac_d[a] < 0.0:
                                exact = True
                                break
                    else:
                        # one sheet that folds back within h (a plate corner): a facet seen from behind that
                        # is not joined to the nearest facet by an active edge
                        a_near = np.int64(0)  # (a literal 0 would compile _edge_between once more)
                        for a in range(1, nf):
                            if fac_dist[a] < fac_dist[a_near]:
                                a_near = a
                        for a in range(nf):
                            if a == a_near or sf0 * fac_d[a] >= 0.0:
                                continue
                            if _edge_between(a, a_near, edg, edg_a, edg_b, ne) < 0:
                                exact = True
                                break

                if not exact and nv == 0 and nf >= 3:
                    # no vertex term to make a cone exact: two facets the net form does not join must
                    # not correct one region within h
                    exact = _unjoined_facets_interact(fac, nf, edg, edg_a, edg_b, ne, edge_convex, inside,
                                                      facet_normal, fac_d, h)

                if not exact and exact_cost > 0.0:
                    # per-triangle integration beats many vertex terms (curved meshes with scene tables);
                    # costs in units of ~10 ns, measured: a plane lookup 2, an edge 4, a vertex term
                    # 10 + 8 per sector, a triangle of the exact path exact_cost (~30)
                    cost = 2.0 * nf + 4.0 * ne
                    for i in range(nv):
                        s = vsel[i]
                        cost += 10.0 + 8.0 * (vertex_offsets[s + 1] - vertex_offsets[s])
                    exact = cost > exact_cost * n_kept

                if exact or at_h:
                    if exact_address == 0:
                        r_p = NEED_EXACT
                        break
                    v, g0, g1, g2, _ = call_exact(exact_address, 1, x0, x1, x2, kept, n_kept, vertices, faces, h,
                                                  inside)
                    r_v, r_g0, r_g1, r_g2, r_p, r_nf, r_ne, r_nv, r_ins = v, g0, g1, g2, EXACT, nf, ne, 0, inside
                    break

                # TABLE: net form from the particle's own side
                flip = inside
                sf = -1.0 if flip else 1.0
                value = 0.0
                g0 = 0.0
                g1 = 0.0
                g2 = 0.0
                for j in range(ne):
                    e = edg[j]
                    a = edg_a[j]
                    b = edg_b[j]
                    convex = edge_convex[e] != flip
                    sign = 1.0 if convex else -1.0
                    s2, d1, d2 = edge(edge_beta, edge_inv_2sin, edge_inv_2cos, edge_slice, edge_generic,
                                      edge_generic_lo, edge_generic_inv_step, edge_slices, slice_lo, slice_inv_step,
                                      plane_values, plane_tangents, plane_lo, plane_inv_step, inv_h, e, sf * fac_d[a],
                                      sf * fac_d[b])
                    na = facet_normal[fac[a]]
                    nb = facet_normal[fac[b]]
                    edg_s2[j] = s2
                    edg_gv[j, 0] = d1 * na[0] + d2 * nb[0]
                    edg_gv[j, 1] = d1 * na[1] + d2 * nb[1]
                    edg_gv[j, 2] = d1 * na[2] + d2 * nb[2]
                    value += sign * s2
                    c = sign * sf
                    g0 += c * edg_gv[j, 0]
                    g1 += c * edg_gv[j, 1]
                    g2 += c * edg_gv[j, 2]
                    if convex:
                        weight[a] -= 1.0
                        weight[b] -= 1.0
                for a in range(nf):
                    s1, ds1 = plane(plane_values, plane_tangents, plane_lo, plane_inv_step, inv_h, sf * fac_d[a])
                    fac_s1[a] = s1
                    fac_ds1[a] = ds1
                    nrm = facet_normal[fac[a]]
                    value += weight[a] * s1
                    c = weight[a] * ds1 * sf
                    g0 += c * nrm[0]
                    g1 += c * nrm[1]
                    g2 += c * nrm[2]
                n_res = 0
                for i in range(nv):
                    s = vsel[i]
                    core, c0, c1, c2, active, ambiguous = cone_core(
                        vertex_offsets, vertex_position, facet_normal, vertex_facets, vertex_rays, vertex_sector_reflex,
                        vertex_edges, edge_convex, edge_beta, edge_inv_2sin, edge_inv_2cos, edge_slice, edge_generic,
                        edge_generic_lo, edge_generic_inv_step, edge_slices, slice_lo, slice_inv_step, plane_values,
                        plane_tangents, plane_lo, plane_inv_step, h, inv_h, s, x0, x1, x2, flip,
                        c_d, c_sec, c_ray, c_w, c_lab, c_link, fac, nf, fac_s1, fac_ds1, edg, ne, edg_s2, edg_gv,
                        np.bool_(False))
                    if ambiguous:
                        at_h = True
                        break
                    if not active:
                        continue
                    # C_v corrects the sum only where the surface within h is v's cone: the scene's active
                    # facets and edges must be the cone's active sectors and rays. A sharp cone's reach
                    # (up to 3 h) can take in another part of the surface, where its infinite sectors are
                    # not the mesh (off by 0.98 on a union of rotated boxes, scene tables)
                    j0 = vertex_offsets[s]
                    same = True
                    n_sec = 0
                    n_ray = 0
                    for k in range(vertex_offsets[s + 1] - j0):
                        if c_sec[k] < h2:
                            n_sec += 1
                            same = same and _index_of(fac, nf, vertex_facets[j0 + k]) >= 0
                        if c_link[k]:
                            n_ray += 1
                            same = same and _index_of(edg, ne, vertex_edges[j0 + k]) >= 0
                    if not same or n_sec != nf or n_ray != ne:
                        at_h = True  # integrate instead (below)
                        break
                    cv, v0, v1, v2 = cone(vertex_rotation, vertex_position, vertex_kind, vertex_octants, octant,
                                          octant_lo, octant_inv_step, vertex_shape, shape_radius, shapes, shape_lo,
                                          shape_inv_step, inv_h, s, x0, x1, x2)
                    if flip:
                        cv = 1.0 - cv
                        v0, v1, v2 = -v0, -v1, -v2
                    value += cv - core
                    g0 += v0 - c0
                    g1 += v1 - c1
                    g2 += v2 - c2
                    n_res += 1
                if at_h:  # a cone feature at distance h (to rounding), or a cone that is not the surface: integrate
                    if exact_address == 0:
                        r_p = NEED_EXACT
                        break
                    v, g0, g1, g2, _ = call_exact(exact_address, 1, x0, x1, x2, kept, n_kept, vertices, faces, h,
                                                  inside)
                    r_v, r_g0, r_g1, r_g2, r_p, r_nf, r_ne, r_nv, r_ins = v, g0, g1, g2, EXACT, nf, ne, 0, inside
                    break
                if flip:
                    value = 1.0 - value
                    g0, g1, g2 = -g0, -g1, -g2
                r_v, r_g0, r_g1, r_g2, r_p, r_nf, r_ne, r_nv, r_ins = value, g0, g1, g2, TABLE, nf, ne, n_res, inside
                break

            if r_p == GROW:
                return ip
            if r_p == NEED_EXACT:
                return -2 - ip
            out_gamma[ip] = fmin(fmax(1.0 - r_v, 0.0), 1.0)
            if want_grad:
                # grad gamma = -grad gamma', back to the world frame: R g
                out_grad[ip, 0] = -(RR[0, 0] * r_g0 + RR[0, 1] * r_g1 + RR[0, 2] * r_g2)
                out_grad[ip, 1] = -(RR[1, 0] * r_g0 + RR[1, 1] * r_g1 + RR[1, 2] * r_g2)
                out_grad[ip, 2] = -(RR[2, 0] * r_g0 + RR[2, 1] * r_g1 + RR[2, 2] * r_g2)
            if want_diag:
                out_path[ip] = r_p
                out_planes[ip] = r_nf
                out_edges[ip] = r_ne
                out_vertices[ip] = r_nv
                out_inside[ip] = r_ins
    return -1

