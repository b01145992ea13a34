"""Algorithm 1's core sum (steps 2-4 and the sheet rule) for one infinite vertex cone, in numpy.

The vertex residual is ``C_v = |cone_v| - core_v``; the baker measures where C_v vanishes (the
residual support a table must cover) with this core and exact blocks, and tests check the
evaluator against it. It is the same sum, over the same (point, feature) pair lists, that the
runtime evaluator forms for each vertex (docs/method.md §4); the runtime keeps its own copy
because it imports nothing from this layer.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from sphprep.geometry import ray_distance, sector_angles, sector_distance

PlaneFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
WedgeFn = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def _core_sum(n, fp, ep, flip, plane, wedge, want_grad):
    """Steps 2-4, summed per point, from the point's own side.

    For a point inside the solid (``flip``) solid and fluid swap roles: normals reversed
    (d -> -d) and convex <-> concave. The sum is then the fluid fraction; the caller converts.
    The same tables serve both sides: S2(beta, -d1, -d2) is the integral over the front wedge.
    """
    gs = np.zeros(n)
    grad = np.zeros((n, 3)) if want_grad else None
    sf = np.where(flip[fp["point"]], -1.0, 1.0)
    s1, ds1 = plane(sf * fp["d"])
    weight = np.ones(len(fp["point"]))
    if len(ep["point"]):
        se = np.where(flip[ep["point"]], -1.0, 1.0)
        s2, g1, g2 = wedge(ep["edge"], se * ep["d1"], se * ep["d2"])
        convex = ep["convex"] ^ flip[ep["point"]]
        sign = np.where(convex, 1.0, -1.0)
        np.add.at(gs, ep["point"], sign * s2)
        # b_p: each active convex edge removes one S1 of each of its two facets
        np.subtract.at(weight, ep["ia"][convex], 1.0)
        np.subtract.at(weight, ep["ib"][convex], 1.0)
        if want_grad:
            g = (sign * se)[:, None] * (g1[:, None] * ep["n1"] + g2[:, None] * ep["n2"])
            np.add.at(grad, ep["point"], g)
    np.add.at(gs, fp["point"], weight * s1)
    if want_grad:
        np.add.at(grad, fp["point"], (weight * ds1 * sf)[:, None] * fp["normal"])
    return gs, grad


def _sides(n, n_facets, fp, ep):
    """Which side each point is on, and the sheet bookkeeping of the second-sheet rule.

    Returns (inside, n_sheets, s_other): inside = the point is on the solid side of its nearest
    sheet (hence inside the solid); n_sheets = number of sheets among its active facets;
    s_other = number of the other sheets that see it from behind.
    """
    nf = np.bincount(fp["point"], minlength=n)
    inside = np.zeros(n, bool)
    single = nf[fp["point"]] == 1
    inside[fp["point"][single]] = fp["d"][single] < 0
    n_sheets = np.minimum(nf, 1)
    s_other = np.zeros(n)
    # a point in front of every active facet is on the fluid side of every sheet (s = 0 for all),
    # so only points with two or more facets, one of them seen from behind, need the analysis
    behind = np.zeros(n, bool)
    behind[fp["point"][fp["d"] < 0]] = True
    multi = (nf >= 2) & behind
    if multi.any():
        ins, k, so = _sheets(n, n_facets, fp, ep, multi)
        inside[multi] = ins[multi]
        n_sheets[multi] = k[multi]
        s_other[multi] = so[multi]
    return inside, n_sheets, s_other


def _side_correction(flip, n_sheets, s_other):
    """Second-sheet term, from the point's own side (the flipped frame sees s' = 1 - s)."""
    return np.where(flip, (n_sheets - 1) - s_other, s_other)


def _link(fp, ep, n_facets):
    """Attach to each edge pair the indices (ia, ib) of its two facet pairs; drop edge pairs whose
    facets are not active (possible only by rounding at distance h: an active segment lies on
    both facets)."""
    keys = fp["point"] * n_facets + fp["facet"]  # sorted, unique
    idx = []
    ok = np.ones(len(ep["point"]), bool)
    for side in ("fa", "fb"):
        k = ep["point"] * n_facets + ep[side]
        i = np.minimum(np.searchsorted(keys, k), max(len(keys) - 1, 0))
        ok &= (keys[i] == k) if len(keys) else False
        idx.append(i)
    ep = {key: v[ok] for key, v in ep.items()}
    ep["ia"], ep["ib"] = idx[0][ok], idx[1][ok]
    return ep


def _sheets(n, n_facets, fp, ep, points_mask):
    """Sheet analysis for the points in ``points_mask``.

    Returns (inside, n_sheets, s_other) as in :func:`_sides`, for the masked points.
    """
    correction = np.zeros(n)
    inside = np.zeros(n, bool)
    n_sheets = np.zeros(n, np.int64)
    fsel = np.flatnonzero(points_mask[fp["point"]])
    if len(fsel) == 0:
        return inside, n_sheets, correction
    fpoint, ffacet, fd, fdist = fp["point"][fsel], fp["facet"][fsel], fp["d"][fsel], fp["dist"][fsel]
    m = len(fsel)
    keys = fpoint * n_facets + ffacet  # sorted (subset of a sorted array)
    esel = np.flatnonzero(points_mask[ep["point"]])
    epoint = ep["point"][esel]
    ia = np.searchsorted(keys, epoint * n_facets + ep["fa"][esel])
    ib = np.searchsorted(keys, epoint * n_facets + ep["fb"][esel])
    # connected components of facets through active edges: min-label propagation + pointer jumping
    label = np.arange(m)
    while len(ia):
        mn = np.minimum(label[ia], label[ib])
        new = label.copy()
        np.minimum.at(new, ia, mn)
        np.minimum.at(new, ib, mn)
        new = new[new]
        if np.array_equal(new, label):
            break
        label = new
    # nearest facet of each sheet, and the edge nearest to it (for the convex/concave side rule)
    order = np.lexsort((fdist, label))
    lab_sorted = label[order]
    first = np.r_[True, lab_sorted[1:] != lab_sorted[:-1]]
    sheet_facet = order[first]  # index (into the subset) of each sheet's nearest facet
    sheet_label = lab_sorted[first]
    sheet_point = fpoint[sheet_facet]
    sheet_dist = fdist[sheet_facet]
    s = fd[sheet_facet] < 0
    if len(esel):
        edist = ep["dist"][esel]
        elabel = label[ia]
        eorder = np.lexsort((edist, elabel))
        el_sorted = elabel[eorder]
        efirst = eorder[np.r_[True, el_sorted[1:] != el_sorted[:-1]]]
        pos = np.searchsorted(sheet_label, elabel[efirst])
        tie = edist[efirst] <= sheet_dist[pos] * (1 + 1e-9) + 1e-300
        d1, d2 = ep["d1"][esel][efirst], ep["d2"][esel][efirst]
        conv = ep["convex"][esel][efirst]
        edge_rule = np.where(conv, (d1 < 0) & (d2 < 0), (d1 < 0) | (d2 < 0))
        s[pos[tie]] = edge_rule[tie]
    # the nearest sheet of each point is the reference side; the others count when seen from behind
    porder = np.lexsort((sheet_dist, sheet_point))
    sp = sheet_point[porder]
    nearest = np.r_[True, sp[1:] != sp[:-1]]
    inside[sp[nearest]] = s[porder][nearest]
    np.add.at(correction, sp[~nearest], s[porder][~nearest].astype(float))
    np.add.at(n_sheets, sp, 1)
    return inside, n_sheets, correction


def _cone_core_flat(px, pair, k_local, prev_local, apex, r_k, r_next, n_k, n_prev, angle,
                    convex, n_pairs, valence_max, h, plane, wedge_ids, wedge, want_grad, flip=None):
    """Core sum of each pair's cone, flat layout: entry (pair, k) describes facet k of the pair's
    cone (between ray k and ray k+1) and ray k (between facet k-1 and facet k).

    ``flip`` (n_pairs,) gives the side to evaluate from (the particle's side in the scene); None
    means the cone's own nearest-sheet side. Returns (side value, side gradient, active, flip):
    the side value is the solid fraction (not flipped) or the fluid fraction (flipped).
    """
    rel = px - apex
    d_k = _dot(rel, n_k)  # signed distance to the plane of facet k (through the apex)
    d_prev = _dot(rel, n_prev)
    sec = sector_distance(px, apex, r_k, r_next, n_k, angle)
    ray = ray_distance(px, apex, r_k)
    fa = sec < h
    ea = ray < h
    fp = {"point": pair[fa], "facet": k_local[fa], "d": d_k[fa], "normal": n_k[fa], "dist": sec[fa]}
    order = np.lexsort((fp["facet"], fp["point"]))
    fp = {key: v[order] for key, v in fp.items()}
    ep = {"point": pair[ea], "edge": wedge_ids[ea], "fa": prev_local[ea], "fb": k_local[ea],
          "convex": convex[ea], "d1": d_prev[ea], "d2": d_k[ea], "n1": n_prev[ea], "n2": n_k[ea],
          "dist": ray[ea]}
    ep = _link(fp, ep, valence_max)
    inside, n_sheets, s_other = _sides(n_pairs, valence_max, fp, ep)
    if flip is None:
        flip = inside
    side, grad = _core_sum(n_pairs, fp, ep, flip, plane, wedge, want_grad)
    side -= _side_correction(flip, n_sheets, s_other)
    active = np.zeros(n_pairs, bool)
    active[fp["point"]] = True
    return side, grad, active, flip


def cone_core(points: np.ndarray, apex: np.ndarray, rays: np.ndarray, normals: np.ndarray, convex: np.ndarray,
              betas: np.ndarray, h: float, plane: PlaneFn, wedge: WedgeFn) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 1's own plane+edge sum (steps 2-4 and the sheet rule) for one infinite cone.

    ``rays`` (k,3) unit edge directions in cyclic order, ``normals`` (k,3) the fluid normal of the
    face between rays[m] and rays[m+1], ``convex`` (k,) edge types, ``betas`` (k,) their beta
    (for the caller's ``wedge``). ``plane(d) -> (S1, dS1)``; ``wedge(k, d1, d2) -> (S2, dS2/dd1,
    dS2/dd2)`` with ``k`` an int array of cone edge indices. Returns (value (N,), gradient (N,3)),
    the approximation of |cone| that the core gives; the vertex residual is ``|cone| - value``
    where some cone feature is active and 0 elsewhere (see :func:`cone_core_active`).
    Used by the table baker to measure residual supports, and by tests.
    """
    value, grad, _ = cone_core_active(points, apex, rays, normals, convex, h, plane, wedge)
    return value, grad


def cone_core_active(points: np.ndarray, apex: np.ndarray, rays: np.ndarray, normals: np.ndarray,
                     convex: np.ndarray, h: float, plane: PlaneFn,
                     wedge: WedgeFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`cone_core` plus the per-point flag "some cone feature is active"."""
    x = np.asarray(points, float).reshape(-1, 3)
    rays = np.asarray(rays, float)
    normals = np.asarray(normals, float)
    k = len(rays)
    n = len(x)
    pair = np.repeat(np.arange(n), k)
    kk = np.tile(np.arange(k), n)
    nxt = (kk + 1) % k
    prv = (kk - 1) % k
    angle = sector_angles(rays, normals)
    side, grad, active, flip = _cone_core_flat(
        x[pair], pair, kk, prv, np.asarray(apex, float)[None, :], rays[kk], rays[nxt], normals[kk],
        normals[prv], angle[kk], np.asarray(convex, bool)[kk], n, k, h, plane, kk, wedge, True)
    value = np.where(flip, 1.0 - side, side)
    grad = np.where(flip[:, None], -grad, grad)
    return value, grad, active
