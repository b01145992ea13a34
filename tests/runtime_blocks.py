"""Test helper: the runtime's compiled table blocks (sphprep.runtime.table_blocks), called from Python
point by point for a model built from a scene and its tables (the fields by name, as the runtime passes them)."""
from __future__ import annotations

import numpy as np

from sphprep.runtime import table_blocks as tb
from sphprep.runtime.model import build_model

_PLANE = ("plane_values", "plane_slopes", "plane_lo", "plane_step", "h")
_EDGE = ("edge_beta", "edge_slice", "edge_generic", "edge_generic_lo", "edge_generic_step", "edge_slices",
         "slice_lo", "slice_step") + _PLANE
_CONE = ("vertex_rotation", "vertex_position", "vertex_kind", "vertex_octants", "octant", "octant_lo",
         "octant_step", "vertex_shape", "shape_radius", "shapes", "shape_lo", "shape_step", "h")


def model_of(scene, tables):
    return build_model(scene, tables)


def plane(model, d):
    """(S1, dS1/dd) at world distances d, from the model's plane table."""
    args = [getattr(model, k) for k in _PLANE]
    out = np.array([tb.plane(*args, float(x)) for x in np.ravel(d)])
    return out[:, 0], out[:, 1]


def edge(model, edge_ids, d1, d2):
    """(S2, dS2/dd1, dS2/dd2) of scene edges at world plane distances."""
    args = [getattr(model, k) for k in _EDGE]
    out = np.array([tb.edge(*args, int(e), float(a), float(b)) for e, a, b in zip(edge_ids, d1, d2)])
    return out[:, 0], out[:, 1], out[:, 2]


def cone(model, vertex_ids, points):
    """(|cone_v|, gradient (n,3)) of shared vertices with a table (vertex_kind != NO_TABLE) at world points."""
    args = [getattr(model, k) for k in _CONE]
    out = np.array([tb.cone(*args, int(s), *map(float, x)) for s, x in zip(vertex_ids, np.asarray(points, float))])
    return out[:, 0], out[:, 1:]


def vertex_support(model):
    """Residual reach of each shared vertex in world units, 0 where it has no table (as the old
    TableBlocks.vertex_support)."""
    return np.where(model.vertex_kind != tb.NO_TABLE, model.vertex_reach, 0.0)
