"""Nearest-triangle, ball and inside/outside queries for numpy callers (peers, tests), on the runtime's BVH.

The runtime itself calls the jitted kernels of :mod:`sphprep.runtime.bvh` from its own loop; this
module bundles them with a mesh's pseudo-normals (from :mod:`sphprep.geometry`, the same ones
scene files carry) for code that holds points in numpy arrays.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from sphprep.geometry import angle_weighted_normals, directed_edge_twins, edge_pseudonormals, face_unit_normals
from sphprep.runtime.bvh import STACK, _inside9, build_bvh, nearest_face, query_ball, triangle_boxes
from sphprep.runtime.jit import drop_stale_cache

# its compiled functions inline the runtime's: their cache goes stale with the runtime's sources
drop_stale_cache(__file__)


def pseudonormals(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(face_normal (F,3), edge_pn (F,3,3), vertex_pn (V,3)) of the oriented mesh (V, F)."""
    fn = face_unit_normals(V, F)
    twin, _ = directed_edge_twins(F, len(V))
    return fn, edge_pseudonormals(fn, twin), angle_weighted_normals(V, F, fn)


@numba.njit(parallel=True, cache=True)
def _solid(points, node_lo, node_hi, node_first, node_count, item_lo, item_hi, order, V, F, face_normal, edge_pn,
           vertex_pn):
    out = np.empty(points.shape[0], np.bool_)
    for i in prange(points.shape[0]):
        stack = np.empty(STACK, np.int64)
        sd2 = np.empty(STACK)
        x0, x1, x2 = points[i, 0], points[i, 1], points[i, 2]
        face, _, region, k, qx, qy, qz = nearest_face(node_lo, node_hi, node_first, node_count, item_lo, item_hi,
                                                      order, V, F, x0, x1, x2, np.inf, stack, sd2)
        out[i] = face >= 0 and _inside9(x0, x1, x2, face, region, k, qx, qy, qz, face_normal, edge_pn, vertex_pn, F)
    return out


@numba.njit(cache=True)
def _nearest(node_lo, node_hi, node_first, node_count, item_lo, item_hi, order, V, F, x, r_start):
    best2 = r_start * r_start if r_start < np.inf else np.inf
    return nearest_face(node_lo, node_hi, node_first, node_count, item_lo, item_hi, order, V, F, x[0], x[1], x[2],
                        best2, np.empty(STACK, np.int64), np.empty(STACK))


class TriangleIndex:
    """A mesh's BVH over its faces and its pseudo-normals, with numpy-facing queries (no h anywhere)."""

    def __init__(self, V, F, leaf_size: int = 4):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.bvh = build_bvh(*triangle_boxes(self.V, self.F), leaf_size=leaf_size)
        self.face_normal, self.edge_pn, self.vertex_pn = pseudonormals(self.V, self.F)

    def nearest(self, x, r_start: float = math.inf):
        """(face, dist2, region, k, qx, qy, qz) of the nearest face within r_start (face -1: none)."""
        return _nearest(*self.bvh, self.V, self.F, np.asarray(x, dtype=np.float64), float(r_start))

    def ball(self, x, r: float, cap: int = 64) -> np.ndarray:
        """Faces whose bounding box comes within r of x."""
        x = np.asarray(x, dtype=np.float64)
        out = np.empty(cap, np.int64)
        n = query_ball(*self.bvh, x, float(r), out)
        if n > cap:
            out = np.empty(n, np.int64)
            n = query_ball(*self.bvh, x, float(r), out)
        return out[:n].copy()

    def solid(self, points) -> np.ndarray:
        """True where a point lies on the solid side of its nearest surface point (pseudo-normal test)."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        return _solid(pts, *self.bvh, self.V, self.F, self.face_normal, self.edge_pn, self.vertex_pn)
