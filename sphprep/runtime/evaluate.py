"""Arrays of particles through :func:`~sphprep.runtime.algorithm.evaluate_block`, on all threads.

:func:`gamma_into` (compiled, callable from a solver's own ``@numba.njit`` code) fills
caller-owned output arrays for a range of particles: gamma (clamped to [0, 1]), optionally its
gradient (world frame) and the per-particle diagnostics. :func:`evaluate_into` runs it on several
threads over blocks of particles; each call owns its scratch arrays.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from .algorithm import CAP, Work, evaluate_block, needed_triangles
from .model import Model
from .bvh import STACK

#: particles per thread block (scratch arrays are allocated once per block)
BLOCK = 512

# numba indexes heterogeneous tuples by literals only: the positions used in gamma_into, checked here
assert Model._fields[0] == "h" and Model._fields[9:16] == ("tri_node_lo", "tri_node_hi", "tri_node_first",
    "tri_node_count", "tri_item_lo", "tri_item_hi", "tri_order") and Model._fields[27] == "vertex_offsets"
assert Work._fields[18] == "stack"


@numba.njit(cache=True)
def new_work(max_valence, n_tri=256):
    """Scratch arrays for one thread (a plain tuple, fields as :class:`~sphprep.runtime.algorithm.Work`):
    ``n_tri`` triangles near a particle, cones up to ``max_valence``."""
    v = max(max_valence, 1)
    return (np.empty(n_tri, np.int64), np.empty(n_tri, np.int64), np.empty(n_tri), np.empty(CAP, np.int64),
            np.empty(CAP), np.empty(CAP), np.empty(CAP), np.empty(CAP, np.int64), np.empty(4 * CAP, np.int64),
            np.empty(4 * CAP, np.int64), np.empty(4 * CAP, np.int64), np.empty(CAP, np.int64),
            np.empty(v), np.empty(v), np.empty(v), np.empty(v), np.empty(v, np.int64), np.empty(v, np.bool_),
            np.empty(STACK, np.int64), np.empty(STACK), np.empty(CAP), np.empty(CAP), np.empty(4 * CAP),
            np.empty((4 * CAP, 3)))


@numba.njit(cache=True, nogil=True)
def gamma_into(m, points, rotation, translation, gamma, grad, path, n_planes, n_edges, n_vertices, inside,
               start=0, stop=-1):
    """Particles start..stop-1 (stop -1: all) on this thread; ``m`` is ``tuple(model)``.

    Callable from a solver's own ``@njit`` code: it owns its scratch arrays and grows them when a
    particle has more triangles near it than they hold. Outputs as :func:`evaluate_into`.
    """
    if stop < 0:
        stop = points.shape[0]
    max_valence = np.int64(1)  # not literals: one compiled new_work, not two
    offsets = m[27]
    for s in range(offsets.shape[0] - 1):
        max_valence = max(max_valence, offsets[s + 1] - offsets[s])
    w = new_work(max_valence, np.int64(256))
    while start < stop:
        at = evaluate_block(*m, *w, points, rotation, translation, start, stop, gamma, grad, path, n_planes,
                            n_edges, n_vertices, inside)
        if at < 0:
            break
        need = needed_triangles(m[9], m[10], m[11], m[12], m[13], m[14], m[15], m[0], points, rotation, translation,
                                at, w[18])
        w = new_work(max_valence, 2 * need)
        start = at


def evaluate_into(m, points, rotation, translation, gamma, grad, path, n_planes, n_edges, n_vertices, inside,
                  threads: int | None = None) -> None:
    """Evaluate ``points`` (N,3) float64, world frame; world = rotation @ body + translation, on
    ``threads`` threads (default: numba's thread count).

    ``m`` is ``tuple(model)`` (numba unpacks plain tuples into arguments, not NamedTuples);
    ``grad`` is (N,3) or (0,3) (not wanted); the diagnostics arrays are (N,) or (0,).
    Threads run :func:`gamma_into` on blocks of particles; it releases the GIL (``nogil``), so
    they run in parallel. A ``prange`` loop would do the same but compiles the whole call tree a
    second time for the parallel context (measured: 25 s more on a cold cache).
    """
    n = points.shape[0]
    workers = max(1, int(threads or numba.get_num_threads()))
    if workers == 1 or n <= BLOCK:
        # start and stop given as the pool below gives them: one compiled signature, not two
        gamma_into(m, points, rotation, translation, gamma, grad, path, n_planes, n_edges, n_vertices, inside, 0, n)
        return
    # several blocks per thread, so a thread that gets the expensive particles is not the last
    step = max(BLOCK, -(-n // (8 * workers)))
    starts = range(0, n, step)

    def run(start):
        gamma_into(m, points, rotation, translation, gamma, grad, path, n_planes, n_edges, n_vertices, inside,
                   start, min(n, start + step))

    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(run, starts))
