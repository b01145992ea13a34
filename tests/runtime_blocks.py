"""Test helper: the runtime's compiled table blocks (sphprep.runtime.table_blocks), called from Python
point by point for a runtime model (sphprep.runtime.model.Model, or a stand-in with the same field
names). Each block's leading parameters are model fields, passed by name as the runtime passes them;
the trailing ones are the query."""
from __future__ import annotations

import inspect

import numpy as np

from sphprep.runtime import table_blocks as tb
from sphprep.runtime.model import build_model


def model_of(scene, tables):
    """Every vertex table in use, whatever its recorded error: these tests check the table blocks
    themselves, often on coarse tables (the runtime's default leaves tables above 1e-5 unused)."""
    return build_model(scene, tables, max_table_error=float("inf"))


def fields(block, model, n_query: int, **override) -> tuple:
    """The model fields ``block`` takes (all but its last ``n_query`` parameters), in order."""
    names = list(inspect.signature(block.py_func).parameters)[:-n_query]
    return tuple(override[k] if k in override else getattr(model, k) for k in names)


def plane(model, d):
    """(S1, dS1/dd) at world distances d, from the model's plane table."""
    args = fields(tb.plane, model, 1)
    out = np.array([tb.plane(*args, float(x)) for x in np.ravel(d)])
    return out[:, 0], out[:, 1]


def edge(model, edge_ids, d1, d2):
    """(S2, dS2/dd1, dS2/dd2) of scene edges at world plane distances."""
    args = fields(tb.edge, model, 3)
    out = np.array([tb.edge(*args, int(e), float(a), float(b)) for e, a, b in zip(edge_ids, d1, d2)])
    return out[:, 0], out[:, 1], out[:, 2]


def cone(model, vertex_ids, points):
    """(|cone_v|, gradient (n,3)) of shared vertices with a table (vertex_kind != NO_TABLE) at world points."""
    args = fields(tb.cone, model, 4)
    out = np.array([tb.cone(*args, int(s), *map(float, x)) for s, x in zip(vertex_ids, np.asarray(points, float))])
    return out[:, 0], out[:, 1:]


def vertex_support(model):
    """Residual reach of each shared vertex in world units, 0 where it has no table (as the old
    TableBlocks.vertex_support)."""
    return np.where(model.vertex_kind != tb.NO_TABLE, model.vertex_reach, 0.0)
