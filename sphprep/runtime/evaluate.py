"""Arrays of particles through :func:`~sphprep.runtime.algorithm.point`, on all threads.

One compiled entry point, :func:`evaluate_into`, fills caller-owned output arrays for a chunk of
particles: gamma (clamped to [0, 1]), optionally its gradient (world frame) and the per-particle
diagnostics. Threads take blocks of particles (numba ``prange``); each block owns its scratch.
"""
from __future__ import annotations

import numba
import numpy as np
from numba import prange

from .algorithm import CAP, Work, evaluate_block, needed_triangles
from .model import Model
from .bvh import STACK

#: particles per thread block (scratch arrays are allocated once per block)
BLOCK = 512

# numba indexes heterogeneous tuples by literals only: the positions used in gamma_into, checked here
assert Model._fields[0] == "h" and Model._fields[9:16] == ("tri_node_lo", "tri_node_hi", "tri_node_first",
    "tri_node_count", "tri_item_lo", "tri_item_hi", "tri_order") and Model._fields[27] == "vertex_offsets"
assert Work._fields[19] == "stack"


@numba.njit(cache=True)
def new_work(max_valence, n_tri=256):
    """Scratch arrays for one thread (a plain tuple, fields as :class:`~sphprep.runtime.algorithm.Work`):
    ``n_tri`` triangles near a particle, cones up to ``max_valence``."""
    v = max(max_valence, 1)
    return (np.empty(n_tri, np.int64), np.empty(n_tri, np.int64), np.empty(n_tri), np.empty(CAP, np.int64),
                np.empty(CAP), np.empty(CAP), np.empty(CAP), np.empty(CAP, np.int64), np.empty(4 * CAP, np.int64),
                np.empty(4 * CAP, np.int64), np.empty(4 * CAP, np.int64), np.empty(CAP, np.int64),
                np.empty(CAP, np.int64), np.empty(v), np.empty(v), np.empty(v), np.empty(v),
                np.empty(v, np.int64), np.empty(v, np.bool_), np.empty(STACK, np.int64), np.empty(STACK),
                np.empty(3), np.empty(CAP), np.empty(CAP), np.empty(4 * CAP), np.empty((4 * CAP, 3)))


@numba.njit(cache=True)
def gamma_into(m, points, rotation, translation, gamma, grad, path, n_planes, n_edges, n_vertices, inside,
               start=0, stop=-1):
    """Particles start..stop-1 (stop -1: all) on this thread; ``m`` is ``tuple(model)``.

    Callable from a solver's own ``@njit`` code: it owns its scratch arrays and grows them when a
    particle has more triangles near it than they hold. Outputs as :func:`evaluate_into`.
    """
    if stop < 0:
        stop = points.shape[0]
    max_valence = 1
    offsets = m[27]
    for s in range(offsets.shape[0] - 1):
        max_valence = max(max_valence, offsets[s + 1] - offsets[s])
    w = new_work(max_valence, 256)
    while start < stop:
        at = evaluate_block(*m, *w, points, rotation, translation, start, stop, gamma, grad, path, n_planes,
                            n_edges, n_vertices, inside)
        if at < 0:
            break
        need = needed_triangles(m[9], m[10], m[11], m[12], m[13], m[14], m[15], m[0], points, rotation, translation,
                                at, w[19])
        w = new_work(max_valence, 2 * need)
        start = at


@numba.njit(parallel=True, cache=True)
def evaluate_into(m, points, rotation, translation, gamma, grad, path, n_planes, n_edges,
                  n_vertices, inside):
    """Evaluate ``points`` (N,3) float64, world frame; world = rotation @ body + translation.

    ``m`` is ``tuple(model)`` (numba unpacks plain tuples into arguments, not NamedTuples).

    ``grad`` is (N,3) or (0,3) (not wanted); the diagnostics arrays are (N,) or (0,).
    """
    n = points.shape[0]
    n_blocks = (n + BLOCK - 1) // BLOCK
    for b in prange(n_blocks):
        gamma_into(m, points, rotation, translation, gamma, grad, path, n_planes, n_edges, n_vertices, inside,
                   b * BLOCK, min(n, (b + 1) * BLOCK))
