"""The runtime model: every array the compiled algorithm reads, built once from a scene and its tables.

:class:`Model` is a NamedTuple of plain numpy arrays and scalars, so it pickles as arrays (a
dask worker or an MPI rank gets exactly this), and numba passes it to jitted code as one
argument. Its memory grows with the number of triangles, facets, edges and vertices and with the
table sizes; the far-field grid, its near cells' triangle lists and their clean-cell codes are a
cache of bounded size (at most 2^21 cells, a byte and a quarter each, 4 bytes more per near cell,
and 2^23 list entries of 4 bytes), whatever h and the domain.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from ..errors import SphprepError
from ..scene_file import OCTANT_SOLID_KIND, PLANAR_TOL, facet_deviation, orthogonal_octants
from .table_blocks import NO_TABLE, OCTANT, SHAPE
from .bvh import BVH, build_bvh, triangle_boxes
from .exact_path import KERNEL_IDS
from .clean_cells import clean_cells
from .farfield import FAR_FLUID, FAR_SOLID, far_field

#: a vertex without a residual table sends particles within this radius (units of h, at least) to the
#: exact path; sharper cones reach farther (see :func:`_reach_without_table`)
REACH_MIN = 1.5

#: a vertex residual table whose recorded max error (its validation against exact blocks, the
#: tables file's ``max_error``) exceeds this is not used: particles near that vertex take the exact
#: path. Scene bakes at the default resolution record 3e-6 for an orthogonal corner and up to
#: 1.8e-4 for the sharpest CAD vertices, where the exact path costs little more (``Boundary``'s
#: ``max_table_error`` sets it per model)
MAX_TABLE_ERROR = 1e-5


def checked_max_table_error(value: Any, name: str = "max_table_error") -> float:
    """``value`` as a float, or the one-line refusal (NaN, negative or not a number); ``name``
    is how the caller calls it (the CLI checks its option before it reads any file)."""
    if not (isinstance(value, (int, float, np.floating)) and value >= 0):
        raise SphprepError(f"{name} must be a number >= 0 (0: no vertex tables), got {value!r}")
    return float(value)

#: the exact path is taken when the table path's estimated cost exceeds this many units (~10 ns) per
#: triangle within h (algorithm.evaluate_block); 0 disables the choice by cost
EXACT_COST = 30.0


class Model(NamedTuple):
    h: float
    kernel: int  # exact_path.KERNEL_IDS: which C entry of the exact path (exact_entry.entry_address)
    exact_cost: float
    # triangles
    vertices: np.ndarray
    faces: np.ndarray
    face_facet: np.ndarray
    face_normal: np.ndarray
    edge_pseudonormal: np.ndarray
    vertex_pseudonormal: np.ndarray
    # per mesh vertex (V,4): the position and squared reach of its shared vertex when that has no
    # table, else reach^2 = -1; empty when every shared vertex has a table
    # (algorithm._corner_without_table_in_reach)
    corner_reach: np.ndarray
    tri_node_lo: np.ndarray
    tri_node_hi: np.ndarray
    tri_node_first: np.ndarray
    tri_node_count: np.ndarray
    tri_item_lo: np.ndarray
    tri_item_hi: np.ndarray
    tri_order: np.ndarray
    # facets
    facet_normal: np.ndarray
    facet_offset: np.ndarray
    facet_exact: np.ndarray
    facet_edge_offsets: np.ndarray
    facet_edges: np.ndarray
    # shared edges
    edge_facets: np.ndarray
    edge_points: np.ndarray
    edge_convex: np.ndarray
    edge_beta: np.ndarray
    edge_slice: np.ndarray
    # shared vertices and their cones
    vertex_position: np.ndarray
    vertex_offsets: np.ndarray
    vertex_facets: np.ndarray
    vertex_edges: np.ndarray
    vertex_rays: np.ndarray
    vertex_sector_angle: np.ndarray
    vertex_reach: np.ndarray
    vertex_kind: np.ndarray
    vertex_shape: np.ndarray
    vertex_rotation: np.ndarray
    vertex_octants: np.ndarray
    vtx_node_lo: np.ndarray
    vtx_node_hi: np.ndarray
    vtx_node_first: np.ndarray
    vtx_node_count: np.ndarray
    vtx_item_lo: np.ndarray
    vtx_item_hi: np.ndarray
    vtx_order: np.ndarray
    # tables (coefficients; unused ones are 1-node placeholders). Axes are (origin, 1 / step), and the
    # plane table's slopes are Hermite tangents (slope x step): no lookup divides
    plane_values: np.ndarray
    plane_tangents: np.ndarray
    plane_lo: float
    plane_inv_step: float
    edge_generic: np.ndarray
    edge_generic_lo: np.ndarray
    edge_generic_inv_step: np.ndarray
    edge_slices: np.ndarray
    slice_lo: np.ndarray
    slice_inv_step: np.ndarray
    octant: np.ndarray
    octant_lo: np.ndarray
    octant_inv_step: np.ndarray
    shapes: np.ndarray
    shape_lo: np.ndarray
    shape_inv_step: np.ndarray
    shape_radius: np.ndarray
    # far field (farfield.py)
    grid_lo: np.ndarray
    grid_cell: float
    grid_shape: np.ndarray
    grid_state: np.ndarray
    outside: int
    # per shared edge: 1 / (2 sin(beta / 2)) and 1 / (2 cos(beta / 2)) (the edge table's cross-section frame)
    edge_inv_2sin: np.ndarray
    edge_inv_2cos: np.ndarray
    # per vertex-cone entry: the sector's angle exceeds pi
    vertex_sector_reflex: np.ndarray
    # near cells' candidate triangles (farfield._cell_lists): rank index, CSR over near cells, BVH slots
    cell_index: np.ndarray
    cell_start: np.ndarray
    cell_slots: np.ndarray
    # per near cell: a clean cell's code, feature id * 8 + SEES_ALL bit + kind (clean_cells.py), or 0
    cell_clean: np.ndarray

    @property
    def inv_h(self) -> float:
        """1 / h, as the table blocks take it (evaluate_block derives it once per block)."""
        return 1.0 / self.h

    @property
    def nbytes(self) -> int:
        return int(sum(getattr(v, "nbytes", 8) for v in self))

    @property
    def max_valence(self) -> int:
        val = np.diff(self.vertex_offsets)
        return int(val.max()) if len(val) else 0


def _f8(a, shape=None) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    return a.reshape(shape) if shape is not None else a


def _i8(a, shape=None) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.int64)
    return a.reshape(shape) if shape is not None else a


def _stack_entries(entries, ndim: int):
    """Coefficients, lo and reciprocal step of same-shaped table entries, stacked (placeholders when none)."""
    if not entries:
        return (np.zeros((1,) + (4,) * ndim), np.zeros((1, ndim)), np.ones((1, ndim)))
    shapes = {e.values.shape for e in entries}
    if len(shapes) != 1:
        raise SphprepError(f"the tables' {ndim}D entries have different grid shapes {sorted(shapes)}; re-bake them")
    return (_f8(np.stack([e.values for e in entries])), _f8(np.stack([e.grid_lo for e in entries])),
            _f8(1.0 / np.stack([e.grid_step for e in entries])))


def _reach_without_table(rays: np.ndarray, h: float) -> float:
    """Radius around a vertex without a table within which its cone can matter.

    The core sum is exact for a cone unless the ball meets two of its sectors away from their
    common ray or three of them; for rays at angle alpha that can happen up to about
    h / sin(alpha / 2) from the apex. Never less than REACH_MIN h."""
    r = np.asarray(rays, dtype=np.float64)
    if len(r) < 2:
        return REACH_MIN * h
    c = np.clip(r @ r.T, -1.0, 1.0)
    np.fill_diagonal(c, -1.0)
    alpha = math.acos(float(c.max()))
    return max(REACH_MIN, 1.05 / max(math.sin(0.5 * alpha), 1e-3)) * h


def build_model(scene: Any, tables: Any, max_table_error: float = MAX_TABLE_ERROR) -> Model:
    """The runtime model of ``scene`` with ``tables`` (already checked to belong together); vertex
    tables that record a max error above ``max_table_error`` are left unused (exact path there)."""
    h = float(tables.h)
    kernel = str(tables.kernel)
    if kernel not in KERNEL_IDS:
        raise SphprepError(f"unknown kernel {kernel!r} in the tables; re-bake them with sphprep tables")
    V = _f8(scene.vertices, (-1, 3))
    F = _i8(scene.faces, (-1, 3))
    face_facet = _i8(scene.face_facet)
    fn = _f8(scene.facet_normal, (-1, 3))
    foff = _f8(scene.facet_offset)
    n_facets = len(fn)
    face_normal = _f8(scene.face_normals, (-1, 3))

    # facets planar only to a tolerance coarser than the tables take the exact path (scene files
    # record the deviation; a scene object built otherwise gets it computed the same way)
    facet_dev = getattr(scene, "facet_deviation", None)
    if facet_dev is None:
        facet_dev = facet_deviation(V, F, face_facet, fn, foff)
    facet_exact = _f8(facet_dev) > PLANAR_TOL * h

    ef = _i8(scene.edge_facets, (-1, 2))
    n_edges = len(ef)
    owner = np.concatenate([ef[:, 0], ef[:, 1]])
    order = np.argsort(owner, kind="stable")
    facet_edges = _i8(np.concatenate([np.arange(n_edges)] * 2)[order])
    facet_edge_offsets = _i8(np.searchsorted(owner[order], np.arange(n_facets + 1)))

    # tables
    ent = tables.entries
    plane = ent["plane"]
    edge_generic, eg_lo, eg_inv_step = _stack_entries([ent["edge"]] if "edge" in ent else [], 3)
    slices = [ent[k] for k in sorted(k for k in ent if k.startswith("edges/"))]
    edge_slices, slice_lo, slice_inv_step = _stack_entries(slices, 2)
    edge_slice = np.full(n_edges, -1, np.int64)
    if tables.scope == "scene":
        edge_slice = _i8(tables.scene_map["edge_slice"])
        # -1: the edge's own beta in the (beta, a, b) table, which scene tables hold for many angles
        if np.any(edge_slice >= len(slices)) or (np.any(edge_slice < 0) and "edge" not in ent):
            raise SphprepError("an edge of the scene has no slice in these scene tables; re-bake them for this scene")
    elif n_edges and "edge" not in ent:
        raise SphprepError("these tables hold no edge table; bake tables with edges (sphprep tables)")
    shape_entries = [ent[k] for k in sorted(k for k in ent if k.startswith("vertices/"))]
    shapes, shape_lo, shape_inv_step = _stack_entries(shape_entries, 3)
    shape_radius = _f8([e.attrs["radius"] for e in shape_entries] or [0.0])
    octant, oct_lo, oct_inv_step = _stack_entries([ent["octant"]] if "octant" in ent else [], 3)

    # shared vertices: which have a residual table, and how far each matters
    vpos = _f8(scene.vertex_position, (-1, 3))
    offs = _i8(scene.vertex_offsets)
    vfac = _i8(scene.vertex_facets)
    rays = _f8(scene.vertex_rays, (-1, 3))
    n_vertices = len(vpos)
    kind = np.full(n_vertices, NO_TABLE, np.int8)
    shape = np.full(n_vertices, -1, np.int64)
    rotation = np.tile(np.eye(3), (n_vertices, 1, 1))
    octants = np.zeros((n_vertices, 8), np.bool_)
    reach = np.zeros(n_vertices)
    if tables.scope == "scene" and n_vertices:
        smap = tables.scene_map
        shape = _i8(smap["vertex_shape"])
        support = _f8(smap["vertex_support"])
        rotation = _f8(smap["vertex_rotation"], (-1, 3, 3)).copy()  # octant vertices overwrite theirs
        good = np.array([e.max_error <= max_table_error for e in shape_entries] + [False])  # NaN: not good
        has = (shape >= 0) & (support > 0) & good[shape]
        kind[has] = SHAPE
        reach[has] = support[has] * h
    # orthogonal vertices still without a table: the octant table (generic tables, and scene tables
    # whose scene has such vertices)
    if "octant" in ent and n_vertices and ent["octant"].max_error <= max_table_error:
        attrs = ent["octant"].attrs
        support = {n: attrs[f"support_{kind}"] for n, kind in OCTANT_SOLID_KIND.items()}
        for s in np.flatnonzero(kind == NO_TABLE):
            sl = slice(offs[s], offs[s + 1])
            solid = orthogonal_octants(rays[sl], fn[vfac[sl]])
            if solid is None or int(solid.sum()) not in support:
                continue
            kind[s] = OCTANT
            octants[s] = solid
            rotation[s] = fn[vfac[sl]]
            reach[s] = float(support[int(solid.sum())]) * h
    for s in np.flatnonzero(kind == NO_TABLE):
        reach[s] = _reach_without_table(rays[offs[s]:offs[s + 1]], h)

    tri = build_bvh(*triangle_boxes(V, F)) if len(F) else BVH(*[np.zeros((0, 3))] * 2, *[np.zeros(0, np.int64)] * 2,
                                                                 *[np.zeros((0, 3))] * 2, np.zeros(0, np.int64))
    vtx = build_bvh(vpos - reach[:, None], vpos + reach[:, None]) if n_vertices else \
        BVH(*[np.zeros((0, 3))] * 2, *[np.zeros(0, np.int64)] * 2, *[np.zeros((0, 3))] * 2, np.zeros(0, np.int64))
    edge_pn = _f8(scene.edge_pseudonormal, (-1, 3, 3))
    # triangles renumbered in the BVH's slot order: a slot is then its triangle's id (``tri_order``
    # is the identity), and the near-cell scan stores slots without the dependent load of
    # tri_order[slot] (A/B, one thread: curved meshes at h = 1 edge 0.95 and 0.96)
    perm = tri.order
    F, face_facet, face_normal, edge_pn = F[perm], face_facet[perm], face_normal[perm], edge_pn[perm]
    tri = tri._replace(order=np.arange(len(perm), dtype=np.int64))
    vertex_pn = _f8(scene.vertex_pseudonormal, (-1, 3))
    untabled = np.flatnonzero(kind == NO_TABLE)
    corner_reach = np.zeros((len(V) if len(untabled) else 0, 4))
    corner_reach[:, 3] = -1.0
    corner_reach[_i8(scene.vertex_index)[untabled]] = np.column_stack([vpos[untabled], reach[untabled] ** 2])
    grid = far_field(tri, V, F, face_normal, edge_pn, vertex_pn, h)
    outside = FAR_SOLID if float(scene.signed_volume) < 0.0 else FAR_FLUID  # a container's solid is unbounded
    edge_points = _f8(scene.edge_points, (-1, 2, 3))
    vedges = _i8(scene.vertex_edges)
    clean = clean_cells(*grid[:4], grid[5], grid[6], tri.order, V, F, face_facet, facet_exact, facet_edge_offsets,
                        facet_edges, ef, edge_points, vpos, offs, vfac, vedges, kind, h)
    return Model(
        h, KERNEL_IDS[kernel], EXACT_COST,
        V, F, face_facet, face_normal, edge_pn, vertex_pn, corner_reach,
        *tri,
        fn, foff, facet_exact, facet_edge_offsets, facet_edges,
        ef, edge_points, np.ascontiguousarray(scene.edge_convex, dtype=np.bool_),
        _f8(scene.edge_beta), edge_slice,
        vpos, offs, vfac, vedges, rays, _f8(scene.vertex_sector_angle), reach, kind, shape,
        _f8(rotation), octants, *vtx,
        _f8(plane.values), _f8(plane.extra["slope"]) * float(plane.grid_step[0]), float(plane.grid_lo[0]),
        1.0 / float(plane.grid_step[0]),
        edge_generic[0], eg_lo[0], eg_inv_step[0], edge_slices, slice_lo, slice_inv_step,
        octant[0], oct_lo[0], oct_inv_step[0], shapes, shape_lo, shape_inv_step, shape_radius,
        *grid[:4], outside,
        0.5 / np.maximum(np.sin(0.5 * _f8(scene.edge_beta)), 1e-300),
        0.5 / np.maximum(np.cos(0.5 * _f8(scene.edge_beta)), 1e-300),
        _f8(scene.vertex_sector_angle) > math.pi, grid[4], grid[5], grid[6], clean,
    )
