"""Runtime evaluator: Algorithm 1 of Fujisawa & Miura (2015) for arrays of particles.

This is the module a solver author reads and ports. It depends on numpy, on the grid index
(``runtime/index.py``) and on the scene and table data through a *Blocks* provider
(``plane``, ``edge``, ``cone``, ``vertex_support``: the :class:`Blocks`
protocol). The scene supplies its vertex cones ready made (``vertex_rays``,
``vertex_sector_angle``); the policy of which tables to use lives in ``sphprep.boundary_for``.

Algorithm 1, line by line, in the order-independent form of docs/method.md §4
------------------------------------------------------------------------
For a particle x with support radius h a feature (facet polygon, shared-edge segment) is
*active* when its distance from x is below h. With ``S1(d)`` the plane table, ``S2(beta, d_i, d_j)``
the edge table and b_p the number of active convex edges on facet p:

1. ``gamma' = 0``.
2. Every active facet p adds ``1 - gamma_p = S1(d_p)`` unless convex edges claim it: the
   supplement's per-edge bookkeeping ("add 1 - gamma_p if the other edges of p are convex or
   unprocessed", "subtract it if another edge of p is concave or unprocessed") sums, over any
   processing order, to ``(1 - b_p) S1(d_p)``.
3. Every active concave edge (solid = B_i ∪ B_j) subtracts ``S2`` (inclusion-exclusion).
4. Every active convex edge (solid = B_i ∩ B_j) adds ``S2``.
5. Every shared vertex v whose residual reaches x adds ``C_v(x) = |cone_v|(x) - core_v(x)``:
   the table value of the vertex's own infinite cone minus this same sum (steps 2-4) taken over
   the cone's own sectors and rays. Formed here, not tabulated, so that its jumps cancel the
   core's jumps exactly (docs/method.md §3). C_v is 0 when none of the cone's features is active.
6. ``gamma = 1 - gamma'``, clamped to [0, 1].

Rules for what the paper does not cover (docs/method.md §5), documented in README:

- *Second sheets (thin walls, slabs, fins, narrow gaps).* The active facets split into
  *sheets*: groups connected through active shared edges. With non-crossing sheets the
  solid indicator changes by one each time a sheet is crossed, which gives exactly
  ``gamma' = sum_k core_k - sum_{k != k*} s_k(x)``, where k* is the sheet nearest to x and
  s_k(x) = 1 when x lies on sheet k's solid side (it sees that sheet from behind). A particle
  above a thin plate thus gets ``S1(d_top) + S1(d_bottom) - 1``, the slab integral, instead of
  counting the back half-space of the bottom face. Where a wall is thin *and* its rim is within
  h (the sheets join), the rule does not apply and the result is approximate (measured).
- *No active feature.* The ball touches no surface, so gamma' is the solid indicator, read from
  the index's flood-filled node grid (exact).
- *Open edges* are outside the model; they are treated as if the mesh were closed there.

Gradients: ``grad gamma' = sum (1 - b_p) S1'(d_p) n_p -/+ sum (dS2/dd_i n_i + dS2/dd_j n_j) + sum grad C_v``,
from the same tables (their interpolants are differentiable), and ``grad gamma = -grad gamma'``.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sphprep.errors import SphprepError
from sphprep.runtime.index import CellGrid, point_segment_distance, ray_distance, sector_distance, triangle_distance
from sphprep.runtime.lookup import TableBlocks
from sphprep.scene_file import is_container
from sphprep.tables_file import Tables

#: Particles are processed in chunks of this many, so memory stays bounded for any N.
CHUNK = 65536

#: Cell classes of the index (see Boundary._classify_cells).
EMPTY, PLANE, GENERAL = 0, 1, 2


# the Blocks protocol: what the evaluator asks of a provider (implemented by runtime.lookup.TableBlocks,
# exact.integrals.ExactBlocks and exact.integrals.ExactConesFor; structural, so they need not import it)
@runtime_checkable
class Blocks(Protocol):
    """A provider bound to one scene, one kernel and one support radius h."""

    kernel: str
    h: float
    #: (S,) radius around each shared vertex beyond which C_v = 0; 0 where the provider has no
    #: residual for that vertex (the evaluator then omits C_v)
    vertex_support: np.ndarray

    def plane(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(S1, dS1/dd) at signed distances d."""
        ...

    def edge(self, edge_ids: np.ndarray, d1: np.ndarray,
             d2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(S2, dS2/dd1, dS2/dd2) of scene edges ``edge_ids`` at plane distances d1, d2."""
        ...

    def cone(self, vertex_ids: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(|cone_v|, gradient (n, 3)) of shared vertices ``vertex_ids`` at points (n, 3)."""
        ...


@dataclass
class Result:
    """What :meth:`Boundary.evaluate` returns (world frame)."""

    gamma: np.ndarray  # (N,) fluid fraction
    gradient: np.ndarray | None  # (N, 3) d gamma / d x, or None
    diagnostics: dict | None  # per-particle counts and flags, or None

    @property
    def gamma_solid(self) -> np.ndarray:
        return 1.0 - self.gamma


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def _apply(v, M):
    """Rows of v mapped by the 3x3 matrix M (v @ M.T), without a BLAS call."""
    return v[:, 0:1] * M[:, 0] + v[:, 1:2] * M[:, 1] + v[:, 2:3] * M[:, 2]


# ------------------------------------------------------------------------------------------
# The core sum (steps 2-4) and the sheet rule, over lists of (point, feature) pairs.
# Facet pairs: fp_*; edge pairs: ep_* with ep_fa / ep_fb the facet ids of the edge's two sides.
# Used for the scene and, with sectors and rays, for each vertex cone.
# ------------------------------------------------------------------------------------------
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


def _unique_pairs(point, feature, dist, n_features):
    """One (point, feature) pair per key, sorted by key: (indices of a representative pair,
    the smallest distance of each key)."""
    key = point * n_features + feature
    order = np.argsort(key, kind="stable")
    key = key[order]
    if len(key) == 0:
        return order, dist[order]
    first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    return order[first], np.minimum.reduceat(dist[order], first)


def _empty_pairs():
    z = np.zeros(0)
    zi = np.zeros(0, np.int64)
    return {"point": zi, "edge": zi, "fa": zi, "fb": zi, "convex": np.zeros(0, bool),
            "d1": z, "d2": z, "n1": np.zeros((0, 3)), "n2": np.zeros((0, 3)), "dist": z}


# ------------------------------------------------------------------------------------------
# Vertex cones (step 5)
# ------------------------------------------------------------------------------------------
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


# ------------------------------------------------------------------------------------------
class Boundary:
    """Gamma (fluid fraction of the kernel support) for particles near a prepared scene.

    ``Boundary(scene, tables_or_blocks)``: ``scene`` is a scene (``sphprep.load_scene``, or the
    runtime's own ``sphprep.scene_file.read_scene``), the second argument either baked
    :class:`~sphprep.tables_file.Tables` (read through :class:`TableBlocks`) or any provider of the
    :class:`Blocks` protocol (e.g. ``sphprep.exact.integrals.ExactBlocks``).
    Which tables to use, and the exact cones for vertices generic tables do not cover, are the
    facade's choice: ``sphprep.boundary_for(scene)`` is the one-call entry.
    """

    def __init__(self, scene: Any, tables_or_blocks: Tables | Blocks, *, threads: int | None = None):
        self.threads = int(threads) if threads else min(os.cpu_count() or 1, 4)
        blocks = TableBlocks(scene, tables_or_blocks) if isinstance(tables_or_blocks, Tables) else tables_or_blocks
        self.blocks = blocks
        self.tables = tables_or_blocks if isinstance(tables_or_blocks, Tables) else getattr(blocks, "tables", None)
        support = np.asarray(blocks.vertex_support)
        self.uncovered_vertices = int(np.count_nonzero(support <= 0))
        self.exact_cone_vertices = int(np.count_nonzero(getattr(blocks, "exact_vertices", ())))
        self.h = float(blocks.h)
        self.kernel = blocks.kernel
        self.scene = scene
        self._rotation = np.eye(3)
        self._translation = np.zeros(3)
        self._prepare(scene)

    # ---- set-up ---------------------------------------------------------------------------
    def _prepare(self, sc):
        h = self.h
        V = np.asarray(sc.vertices, float)
        Fc = np.asarray(sc.faces, np.int64)
        self._tri = V[Fc]  # (F,3,3)
        n_t = np.cross(self._tri[:, 1] - self._tri[:, 0], self._tri[:, 2] - self._tri[:, 0])
        self._face_normal = n_t / np.maximum(np.linalg.norm(n_t, axis=1, keepdims=True), 1e-300)
        self._face_facet = np.asarray(sc.face_facet, np.int64)
        self._fn = np.asarray(sc.facet_normal, float)
        self._foff = np.asarray(sc.facet_offset, float)
        self.n_facets = len(self._fn)
        self._edge_facets = np.asarray(sc.edge_facets, np.int64).reshape(-1, 2)
        self._edge_pts = np.asarray(sc.edge_points, float).reshape(-1, 2, 3)
        self._edge_convex = np.asarray(sc.edge_convex, bool)
        # vertices with a residual
        support = np.asarray(self.blocks.vertex_support, float)
        self._vpos = np.asarray(sc.vertex_position, float).reshape(-1, 3)
        self._vsupport = support
        offs = np.asarray(sc.vertex_offsets, np.int64)
        self._voffsets = offs
        vf = np.asarray(sc.vertex_facets, np.int64)
        ve = np.asarray(sc.vertex_edges, np.int64)
        val = np.diff(offs)
        owner = np.repeat(np.arange(len(val)), val)
        local = np.arange(len(vf)) - offs[owner]
        nxt = offs[owner] + (local + 1) % np.maximum(val[owner], 1)
        prv = offs[owner] + (local - 1) % np.maximum(val[owner], 1)
        # ray k (the line of facets f_{k-1} and f_k through the vertex) and the sector angle of
        # facet f_k come with the scene file
        rays = np.asarray(sc.vertex_rays, float).reshape(-1, 3)
        nk = self._fn[vf]
        self._cone = {"owner": owner, "local": local, "prev": prv, "next": nxt, "ray": rays,
                      "normal": nk, "normal_prev": self._fn[vf[prv]],
                      "angle": np.asarray(sc.vertex_sector_angle, float),
                      "edge": ve, "convex": self._edge_convex[ve] if len(ve) else np.zeros(0, bool),
                      "valence": val}
        self._vmax = int(val.max()) if len(val) else 0

        lo = V.min(axis=0)
        hi = V.max(axis=0)
        reach = max(h, float(support.max()) if len(support) else 0.0)
        grid = CellGrid(lo, hi, 0.5 * h, pad=reach + h)
        tri = self._tri
        grid.register("triangles", tri.min(axis=1), tri.max(axis=1),
                      lambda p, i: triangle_distance(p, tri[i, 0], tri[i, 1], tri[i, 2]), h)
        E = self._edge_pts
        grid.register("edges", E.min(axis=1), E.max(axis=1),
                      lambda p, i: point_segment_distance(p, E[i, 0], E[i, 1]), h)
        has = np.flatnonzero(support > 0)
        self._vertices_with_residual = has
        vp_has = self._vpos[has]
        grid.register("vertices", vp_has, vp_has,
                      lambda p, i: np.linalg.norm(p - vp_has[i], axis=1), support[has])
        outside = 1 if is_container(sc.signed_volume) else 0
        grid.build_far_indicator(tri, h, outside)
        self.grid = grid
        self._classify_cells()

    def _classify_cells(self):
        """Per cell: EMPTY (no surface within h of any point of it: a constant indicator),
        PLANE (one facet and none of its boundary within reach: gamma' = S1(d) exactly, on either
        side) or GENERAL. The first two need no per-feature work at all."""
        grid = self.grid
        tri_off, tri_items = grid.lists["triangles"]
        n_tri = np.diff(tri_off)
        n_edge = np.diff(grid.lists["edges"][0])
        n_vert = np.diff(grid.lists["vertices"][0])
        cls = np.full(grid.n_cells, GENERAL, np.int8)
        cls[n_tri == 0] = EMPTY
        facet = np.full(grid.n_cells, -1, np.int64)
        busy = np.flatnonzero(n_tri > 0)
        if len(busy):
            fac = self._face_facet[tri_items]
            lo = np.minimum.reduceat(fac, tri_off[busy])
            hi = np.maximum.reduceat(fac, tri_off[busy])
            single = (lo == hi) & (n_edge[busy] == 0) & (n_vert[busy] == 0)
            cls[busy[single]] = PLANE
            facet[busy[single]] = lo[single]
        value = np.zeros(grid.n_cells, np.int8)
        empty = np.flatnonzero(cls == EMPTY)
        if len(empty):
            value[empty] = grid.far_indicator(grid.cell_centers(empty))
        self._cell_class, self._cell_facet, self._cell_value = cls, facet, value

    # ---- pose -------------------------------------------------------------------------------
    def set_pose(self, rotation=None, translation=None) -> None:
        """Place the body: world = rotation @ body + translation. Particles are mapped into the
        body frame; gradients come back in the world frame."""
        R = np.eye(3) if rotation is None else np.asarray(rotation, float).reshape(3, 3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise SphprepError("rotation must be a proper orthonormal 3x3 matrix")
        self._rotation = R
        self._translation = np.zeros(3) if translation is None else np.asarray(translation, float).reshape(3)

    # ---- public evaluation -------------------------------------------------------------------
    def gamma(self, points) -> np.ndarray:
        """Fluid fraction gamma (N,) of each particle's kernel support."""
        return self.evaluate(points, gradient=False).gamma

    def gamma_solid(self, points) -> np.ndarray:
        """gamma' = 1 - gamma (N,): the kernel-weighted fraction of the support inside the solid."""
        return 1.0 - self.gamma(points)

    def gamma_gradient(self, points) -> np.ndarray:
        """d gamma / d x (N, 3), world frame."""
        return self.evaluate(points, gradient=True).gradient

    def diagnostics(self, points) -> dict:
        """Per particle: active planes, edges, vertex residuals, and whether it is inside the solid."""
        return self.evaluate(points, gradient=False, diagnostics=True).diagnostics

    def evaluate(self, points, gradient: bool = True, diagnostics: bool = False,
                 dtype=np.float64) -> Result:
        """gamma and (optionally) its gradient in one pass; float32 or float64 input, any N."""
        x = np.asarray(points)
        if x.ndim != 2 or x.shape[1] != 3:
            raise SphprepError(f"particle positions must be an (N, 3) array, got shape {x.shape}")
        x = x.astype(np.float64, copy=False)
        bad = ~np.isfinite(x).all(axis=1)
        if bad.any():
            raise SphprepError(f"{int(bad.sum())} particle positions are NaN or inf (first at index "
                               f"{int(np.flatnonzero(bad)[0])}); remove or fix them before evaluating")
        R, t = self._rotation, self._translation
        moved = not (np.array_equal(R, np.eye(3)) and not t.any())
        # body frame: R^T (x - t); written out because a (N,3)@(3,3) BLAS call is slow here
        xb = _apply(x - t, R.T) if moved else x
        n = len(xb)
        g = np.empty(n)
        gr = np.empty((n, 3)) if gradient else None
        diag = {"planes": np.empty(n, np.int32), "edges": np.empty(n, np.int32),
                "vertices": np.empty(n, np.int32), "inside": np.empty(n, bool)} if diagnostics else None

        def run(start):
            sl = slice(start, min(start + CHUNK, n))
            gs, gg, dd = self._chunk(xb[sl], gradient, diagnostics)
            g[sl] = gs
            if gradient:
                gr[sl] = gg
            if diagnostics:
                for key, value in dd.items():
                    diag[key][sl] = value

        starts = range(0, n, CHUNK)
        if self.threads > 1 and n > CHUNK:
            # numpy releases the GIL in its array kernels, so chunks overlap on several cores
            with ThreadPoolExecutor(self.threads) as pool:
                list(pool.map(run, starts))
        else:
            for start in starts:
                run(start)
        gamma = 1.0 - g
        clamped = (gamma < 0) | (gamma > 1)
        gamma = np.clip(gamma, 0.0, 1.0)
        if gradient:
            gr = -gr
            if moved:
                gr = _apply(gr, R)  # body -> world
        if diagnostics:
            diag["clamped"] = clamped
        return Result(gamma.astype(dtype, copy=False),
                      None if gr is None else gr.astype(dtype, copy=False), diag)

    # ---- one chunk ----------------------------------------------------------------------------
    def _chunk(self, x, want_grad, want_diag):
        """One chunk: cheap cells answered directly, the rest through the full sum."""
        n = len(x)
        cells = self.grid.cell_of(x)
        inside_grid = cells >= 0
        c = np.where(inside_grid, cells, 0)
        cls = np.where(inside_grid, self._cell_class[c], EMPTY)
        gs = np.where(inside_grid, self._cell_value[c], self.grid.outside_value).astype(float)
        grad = np.zeros((n, 3)) if want_grad else None
        diag = None
        if want_diag:
            diag = {"planes": np.zeros(n, np.int32), "edges": np.zeros(n, np.int32),
                    "vertices": np.zeros(n, np.int32), "inside": gs > 0.5}
        plane = np.flatnonzero(cls == PLANE)
        if len(plane):
            f = self._cell_facet[cells[plane]]
            d = _dot(x[plane], self._fn[f]) - self._foff[f]
            s1, ds1 = self.blocks.plane(d)
            gs[plane] = s1
            if want_grad:
                grad[plane] = ds1[:, None] * self._fn[f]
            if want_diag:
                diag["planes"][plane] = np.abs(d) < self.h
                diag["inside"][plane] = d < 0
        general = np.flatnonzero(cls == GENERAL)
        if len(general):
            g2, gr2, dd = self._general(x[general], cells[general], want_grad, want_diag)
            gs[general] = g2
            if want_grad:
                grad[general] = gr2
            if want_diag:
                for key, value in dd.items():
                    diag[key][general] = value
        return gs, grad, diag

    def _general(self, x, cells, want_grad, want_diag):
        """Steps 1-6 with the feature lists of the particles' cells."""
        h = self.h
        n = len(x)
        grid = self.grid

        # active facets: through their triangles
        row, tri = grid.candidates("triangles", cells)
        # cheap rejection first: a triangle whose plane is h away cannot be active
        fn_t = self._face_normal[tri]
        near = np.abs(_dot(x[row] - self._tri[tri, 0], fn_t)) < h
        row, tri = row[near], tri[near]
        T = self._tri
        dist = triangle_distance(x[row], T[tri, 0], T[tri, 1], T[tri, 2]) if len(row) else np.zeros(0)
        keep = dist < h
        row, tri, dist = row[keep], tri[keep], dist[keep]
        fac = self._face_facet[tri]
        sel, fdist = _unique_pairs(row, fac, dist, self.n_facets)
        fpoint, ffacet = row[sel], fac[sel]
        fnorm = self._fn[ffacet]
        fd = _dot(x[fpoint], fnorm) - self._foff[ffacet]
        fp = {"point": fpoint, "facet": ffacet, "d": fd, "normal": fnorm, "dist": fdist}

        # active shared edges
        row, e = grid.candidates("edges", cells)
        if len(row):
            E = self._edge_pts
            de = point_segment_distance(x[row], E[e, 0], E[e, 1])
            keep = de < h
            row, e, de = row[keep], e[keep], de[keep]
            fa, fb = self._edge_facets[e, 0], self._edge_facets[e, 1]
            n1, n2 = self._fn[fa], self._fn[fb]
            ep = {"point": row, "edge": e, "fa": fa, "fb": fb, "convex": self._edge_convex[e],
                  "d1": _dot(x[row], n1) - self._foff[fa], "d2": _dot(x[row], n2) - self._foff[fb],
                  "n1": n1, "n2": n2, "dist": de}
        else:
            ep = _empty_pairs()
        ep = _link(fp, ep, self.n_facets)

        # which side each particle is on (nearest sheet), and the second-sheet bookkeeping
        nf = np.bincount(fpoint, minlength=n)
        inside, n_sheets, s_other = _sides(n, self.n_facets, fp, ep)
        flip = inside
        gs, grad = _core_sum(n, fp, ep, flip, self.blocks.plane, self.blocks.edge, want_grad)
        gs -= _side_correction(flip, n_sheets, s_other)

        # vertex residuals, from the same side
        nv = np.zeros(n, np.int32)
        row, vi = grid.candidates("vertices", cells)
        if len(row):
            s = self._vertices_with_residual[vi]
            dv = np.linalg.norm(x[row] - self._vpos[s], axis=1)
            keep = (dv < self._vsupport[s]) & (nf[row] > 0)
            row, s = row[keep], s[keep]
            if len(row):
                c, cg, act = self._vertex_terms(x, row, s, flip[row], want_grad)
                np.add.at(gs, row, c)
                if want_grad:
                    np.add.at(grad, row, cg)
                nv = np.bincount(row[act], minlength=n).astype(np.int32)

        # back from the particle's side to the solid fraction
        gs = np.where(flip, 1.0 - gs, gs)
        if want_grad:
            grad = np.where(flip[:, None], -grad, grad)

        # no active facet: the ball touches no surface, gamma' is the solid indicator
        far = nf == 0
        if far.any():
            ind = grid.far_indicator(x[far])
            gs[far] = ind
            if want_grad:
                grad[far] = 0.0
            inside[far] = ind.astype(bool)
        diag = None
        if want_diag:
            diag = {"planes": nf.astype(np.int32), "edges": np.bincount(ep["point"], minlength=n).astype(np.int32),
                    "vertices": nv, "inside": inside}
        return gs, grad, diag

    def _vertex_terms(self, x, row, s, flip, want_grad):
        """C_v for (particle, vertex) pairs: table |cone_v| minus the cone's own core sum."""
        cone = self._cone
        offs = self._voffsets
        val = cone["valence"][s]
        n_pairs = len(row)
        pair = np.repeat(np.arange(n_pairs), val)
        first = np.cumsum(val) - val
        j = offs[s][pair] + (np.arange(int(val.sum())) - np.repeat(first, val))
        px = x[row][pair]
        apex = self._vpos[s][pair]
        nxt = cone["next"][j]
        core, cgrad, active, _ = _cone_core_flat(
            px, pair, cone["local"][j], cone["local"][cone["prev"][j]], apex, cone["ray"][j], cone["ray"][nxt],
            cone["normal"][j], cone["normal_prev"][j], cone["angle"][j], cone["convex"][j], n_pairs,
            max(self._vmax, 1), self.h, self.blocks.plane, cone["edge"][j], self.blocks.edge, want_grad,
            flip=flip)
        value, vgrad = self.blocks.cone(s, x[row])
        value = np.where(flip, 1.0 - value, value)  # the cone's fluid fraction, seen from inside
        if want_grad:
            vgrad = np.where(flip[:, None], -vgrad, vgrad)
        c = np.where(active, value - core, 0.0)
        cg = None
        if want_grad:
            cg = np.where(active[:, None], vgrad - cgrad, 0.0)
        return c, cg, active
