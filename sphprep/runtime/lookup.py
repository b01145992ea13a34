"""Runtime table interpolation (numpy only) and :class:`TableBlocks`, the Blocks provider backed by tables.

This module owns everything the evaluator needs at run time to read baked
tables: uniform-grid interpolation with values and gradients in one pass
(index arithmetic, no search), the coordinate changes that keep each table
smooth, and the assembly of the Blocks protocol of docs/architecture.md:

- plane: ``S1(u)``, u = d/h over [-1, 1], cubic Hermite on stored values and
  slopes (C1, monotone); outside [-1, 1] the clamp is exact.
- edge: ``S2`` stored over the particle's cross-section position (a, b) in the
  frame of the wedge bisector (docs/method.md §3: smooth there, unlike (d1, d2) near
  beta -> pi), b >= 0 by the symmetry d1 <-> d2; generic tables add a beta axis,
  scene tables hold one exact 2D slice per distinct beta.
- vertex: ``|cone_v|`` (never the residual C_v, docs/method.md §3) on a cube around the
  vertex in its local frame (scene tables), or, for generic tables, the octant
  integral O(a, b, c) summed over the solid octants of an orthogonal trihedral
  vertex.

2D/3D tables store cubic B-spline coefficients (tables schema 2), read as they are: the value
at a point is the tensor sum of 4^D coefficients times uniform cubic B-spline weights (C2, no
prefilter at load). Interpolated values are clipped to [0, 1]; every table's stored grid carries
ghost nodes beyond its domain so the stencils never leave the array. Vertex cones come from the
scene file (``vertex_rays``, ``vertex_sector_angle``); this module imports no geometry code.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from sphprep.errors import SphprepError
from sphprep.tables_file import Tables, check_compatible

#: points per vectorised lookup pass (bounds the (N, 4^D) temporaries)
LOOKUP_CHUNK = 8192

#: tolerance on |n_i . n_j| for calling a trihedral vertex orthogonal (generic tables)
ORTHOGONAL_TOL = 1e-6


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
    tables file stores; the baker makes them from node values); table k has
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


# ---------------------------------------------------------------------------------------------
# vertex geometry
# ---------------------------------------------------------------------------------------------

def orthogonal_octants(rays: np.ndarray, normals: np.ndarray, angles: np.ndarray,
                       tol: float = ORTHOGONAL_TOL) -> np.ndarray | None:
    """Solid octants of an orthogonal trihedral vertex, or None if the vertex is not one.

    Returns a bool array (8,) indexed by ``(s_0 < 0) * 4 + (s_1 < 0) * 2 + (s_2 < 0)``
    for the octant ``{x : sign(n_k . x) = s_k}`` (n_k the fluid normals).
    A facet's quadrant separates its two octants (solid behind the fluid
    normal); quadrants not on a facet join octants of the same status.
    """
    rays = np.asarray(rays, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if len(normals) != 3:
        return None
    gram = normals @ normals.T
    if np.max(np.abs(gram - np.eye(3))) > tol:
        return None
    signs = np.array([[1 - 2 * ((o >> (2 - k)) & 1) for k in range(3)] for o in range(8)], dtype=np.float64)
    label = [None] * 8
    parent = list(range(8))

    def find(o):
        while parent[o] != o:
            parent[o] = parent[parent[o]]
            o = parent[o]
        return o

    constraints = []
    for o in range(8):
        for k in range(3):
            # quadrant of plane k bounding octant o; in facet k's sector (r_k -> r_{k+1} CCW about n_k)?
            w = sum(signs[o, j] * normals[j] for j in range(3) if j != k)
            r0, n, span = rays[k], normals[k], angles[k]
            ang = np.arctan2(n @ np.cross(r0, w), r0 @ w) % (2 * np.pi)
            if 0.0 < ang < span:
                constraints.append((o, signs[o, k] < 0))
            else:
                other = o ^ (1 << (2 - k))
                parent[find(o)] = find(other)
    for o, solid in constraints:
        root = find(o)
        if label[root] is None:
            label[root] = solid
        elif label[root] != solid:
            return None
    out = np.zeros(8, dtype=bool)
    for o in range(8):
        lab = label[find(o)]
        if lab is None:
            return None
        out[o] = lab
    return out


_OCTANT_SIGNS = np.array([[1 - 2 * ((o >> (2 - k)) & 1) for k in range(3)] for o in range(8)], dtype=np.float64)


class OctantLookup:
    """|cone| of orthogonal trihedral vertices from the octant table O(a, b, c) over [-1, 1]^3.

    |cone|(p) = sum over the solid octants s of O(-s * p), or 1 minus the sum
    over the fluid octants when those are fewer (the 8 octants sum to 1).
    Clamping each coordinate to [-1, 1] is exact for O.
    """

    def __init__(self, grid: GridStack):
        self.grid = grid

    def __call__(self, local: np.ndarray, solid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """local (N,3) coordinates in units of h (signed distances to the three planes); solid (N,8) bool."""
        local = np.asarray(local, dtype=np.float64)
        solid = np.asarray(solid, dtype=bool)
        use_fluid = solid.sum(axis=1) > 4
        value = np.where(use_fluid, 1.0, 0.0)
        grad = np.zeros_like(local)
        pick = np.where(use_fluid[:, None], ~solid, solid)
        sign = np.where(use_fluid, -1.0, 1.0)
        for o in range(8):
            rows = np.nonzero(pick[:, o])[0]
            if rows.size == 0:
                continue
            # the octant {sign(p_k) = s_k} is the reflection of {y < 0} by y -> -s y
            m = -_OCTANT_SIGNS[o]
            q = local[rows] * m
            qc = np.clip(q, -1.0, 1.0)
            v, g = self.grid(qc)
            g = np.where(qc == q, g, 0.0) * m
            value[rows] += sign[rows] * v
            grad[rows] += sign[rows, None] * g
        return np.clip(value, 0.0, 1.0), grad


class ShapeLookup:
    """|cone| of scene vertex shapes: per-shape cube [-R, R]^3 in the shape's local frame (units of h)."""

    def __init__(self, grid: GridStack, radius: np.ndarray):
        self.grid = grid
        self.radius = np.asarray(radius, dtype=np.float64)

    def __call__(self, local: np.ndarray, shape_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = self.radius[shape_ids][:, None]
        lc = np.clip(local, -r, r)
        v, g = self.grid(lc, shape_ids)
        g = np.where(lc == local, g, 0.0)
        return np.clip(v, 0.0, 1.0), g


# ---------------------------------------------------------------------------------------------
# the Blocks provider
# ---------------------------------------------------------------------------------------------

class TableBlocks:
    """The Blocks protocol (docs/architecture.md) for one scene, by interpolation in baked tables.

    With scene tables (baked for this scene) edges use their exact beta slice
    and vertices their shape's |cone| table; with generic tables edges use the
    (beta, a, b) table and orthogonal trihedral vertices the octant table, other
    vertices get no residual (``vertex_support`` 0).
    """

    def __init__(self, scene: Any, tables: Tables):
        check_compatible(scene, tables)
        self.scene = scene
        self.tables = tables
        self.kernel = tables.kernel
        self.h = float(tables.h)
        plane = tables.entries["plane"]
        self._plane = PlaneLookup(plane.values, plane.extra["slope"], plane.grid_lo[0], plane.grid_step[0])
        self._edge_beta = np.asarray(scene.edge_beta, dtype=np.float64)
        n_vertices = len(np.asarray(scene.vertex_position))
        self._apex = np.asarray(scene.vertex_position, dtype=np.float64).reshape(-1, 3)
        self._rotation = np.tile(np.eye(3), (n_vertices, 1, 1))
        self.vertex_support = np.zeros(n_vertices)
        if tables.scope == "scene":
            self._init_scene(tables, n_vertices)
        else:
            self._init_generic(tables, n_vertices)

    # -- set-up ---------------------------------------------------------------------------------
    def _init_generic(self, tables: Tables, n_vertices: int) -> None:
        edge = tables.entries.get("edge")
        self._edge = None if edge is None else EdgeLookup(
            GridStack(edge.values[None], edge.grid_lo, edge.grid_step), self._plane)
        self._edge_slice = None
        octant = tables.entries.get("octant")
        self._octant = None
        self._solid = np.zeros((n_vertices, 8), dtype=bool)
        if octant is None or n_vertices == 0:
            return
        self._octant = OctantLookup(GridStack(octant.values[None], octant.grid_lo, octant.grid_step))
        # measured at bake: box corners (1 or 7 solid octants) and L/step saddles (3 or 5) differ
        support = {1: float(octant.attrs["support_corner"]), 7: float(octant.attrs["support_corner"]),
                   3: float(octant.attrs["support_saddle"]), 5: float(octant.attrs["support_saddle"])}
        offsets = np.asarray(self.scene.vertex_offsets, dtype=np.int64)
        rays_all = np.asarray(self.scene.vertex_rays, dtype=np.float64).reshape(-1, 3)
        angles_all = np.asarray(self.scene.vertex_sector_angle, dtype=np.float64)
        normals_all = np.asarray(self.scene.facet_normal, dtype=np.float64)[np.asarray(self.scene.vertex_facets)]
        for s in range(n_vertices):
            ring = slice(int(offsets[s]), int(offsets[s + 1]))
            rays, normals = rays_all[ring], normals_all[ring]
            solid = orthogonal_octants(rays, normals, angles_all[ring])
            if solid is None or int(solid.sum()) not in support:
                continue
            self._solid[s] = solid
            self._rotation[s] = normals
            self.vertex_support[s] = support[int(solid.sum())] * self.h

    def _init_scene(self, tables: Tables, n_vertices: int) -> None:
        smap = tables.scene_map
        slices = sorted(k for k in tables.entries if k.startswith("edges/"))
        self._edge = None
        self._edge_slice = np.asarray(smap["edge_slice"], dtype=np.intp)
        if slices:
            ents = [tables.entries[k] for k in slices]
            grid = GridStack(np.stack([e.values for e in ents]), np.stack([e.grid_lo for e in ents]),
                             np.stack([e.grid_step for e in ents]))
            self._edge = EdgeLookup(grid, self._plane, np.array([e.attrs["beta"] for e in ents]))
        shapes = sorted(k for k in tables.entries if k.startswith("vertices/"))
        self._shape = None
        self._vertex_shape = np.asarray(smap["vertex_shape"], dtype=np.intp)
        if shapes and n_vertices:
            ents = [tables.entries[k] for k in shapes]
            grid = GridStack(np.stack([e.values for e in ents]), np.stack([e.grid_lo for e in ents]),
                             np.stack([e.grid_step for e in ents]))
            self._shape = ShapeLookup(grid, np.array([e.attrs["radius"] for e in ents]))
            self._rotation = np.asarray(smap["vertex_rotation"], dtype=np.float64)
            self.vertex_support = np.asarray(smap["vertex_support"], dtype=np.float64) * self.h
            self.vertex_support = np.where(self._vertex_shape >= 0, self.vertex_support, 0.0)

    # -- the protocol ---------------------------------------------------------------------------
    def plane(self, d) -> tuple[np.ndarray, np.ndarray]:
        """(S1, dS1/dd) at signed distances d (world units)."""
        v, g = self._plane(np.asarray(d, dtype=np.float64) / self.h)
        return v, g / self.h

    def edge(self, edge_ids, d1, d2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(S2, dS2/dd1, dS2/dd2) of scene edges ``edge_ids`` at plane distances d1, d2 (world units)."""
        edge_ids = np.asarray(edge_ids, dtype=np.intp)
        u1 = np.asarray(d1, dtype=np.float64) / self.h
        u2 = np.asarray(d2, dtype=np.float64) / self.h
        if self._edge is None:
            if edge_ids.size:
                raise SphprepError("these tables hold no edge table; bake tables for this scene or use generic tables")
            return np.zeros(0), np.zeros(0), np.zeros(0)
        if self._edge_slice is None:
            v, g1, g2 = self._edge(self._edge_beta[edge_ids], u1, u2)
        else:
            slice_ids = self._edge_slice[edge_ids]
            if np.any(slice_ids < 0):
                raise SphprepError("an edge has no slice in these scene tables; re-bake them for this scene")
            v, g1, g2 = self._edge(None, u1, u2, slice_ids)
        return v, g1 / self.h, g2 / self.h

    def cone(self, vertex_ids, points) -> tuple[np.ndarray, np.ndarray]:
        """(|cone_v|, gradient (n,3)) of shared vertices ``vertex_ids`` at world points (n,3)."""
        vertex_ids = np.asarray(vertex_ids, dtype=np.intp)
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        rot = self._rotation[vertex_ids]
        local = np.einsum("nij,nj->ni", rot, points - self._apex[vertex_ids]) / self.h
        if self.tables.scope == "scene":
            shape_ids = self._vertex_shape[vertex_ids]
            if self._shape is None or np.any(shape_ids < 0):
                raise SphprepError("cone() was asked for a vertex without a table (vertex_support is 0 there)")
            v, g = self._shape(local, shape_ids)
        else:
            if self._octant is None or not np.all(self.vertex_support[vertex_ids] > 0):
                raise SphprepError("cone() was asked for a vertex without a table (vertex_support is 0 there)")
            v, g = self._octant(local, self._solid[vertex_ids])
        grad = np.einsum("nji,nj->ni", rot, g) / self.h
        return v, grad
