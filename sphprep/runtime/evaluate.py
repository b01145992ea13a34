"""Arrays of particles through :func:`~sphprep.runtime.algorithm.evaluate_block`, on all threads.

:func:`gamma_into` (compiled, callable from a solver's own ``@numba.njit`` code) fills
caller-owned output arrays for a range of particles: gamma (clamped to [0, 1]), optionally its
gradient (world frame) and the per-particle diagnostics. :func:`evaluate_into` runs it on several
threads over blocks of particles; each call owns its scratch arrays. Where most of the scene's near
cells take the general path (curved meshes), it first orders the particles by grid cell
(:func:`cell_order`), so that consecutive particles read the same cell lists and triangles.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from .algorithm import CAP, Work, evaluate_block, needed_triangles
from .farfield import cell_of
from .model import Model
from .bvh import STACK

#: particles per thread block (scratch arrays are allocated once per block)
BLOCK = 512

# numba indexes heterogeneous tuples by literals only: the positions used in gamma_into, checked here
assert Model._fields[0] == "h" and Model._fields[9:16] == ("tri_node_lo", "tri_node_hi", "tri_node_first",
    "tri_node_count", "tri_item_lo", "tri_item_hi", "tri_order") and Model._fields[27] == "vertex_offsets"
assert Work._fields[18] == "stack"
_GRID = tuple(Model._fields.index(k) for k in ("grid_lo", "grid_cell", "grid_shape"))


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


@numba.njit(cache=True)
def cell_order(grid_lo, grid_cell, grid_shape, points, rotation, translation):
    """A permutation of the particles that groups them by far-field grid cell: a counting sort on
    the cell index (shifted right until there are no more bins than particles; outside the grid
    first). O(N), about 10 ns a particle."""
    n = points.shape[0]
    n_cells = grid_shape[0] * grid_shape[1] * grid_shape[2]
    shift = 0
    while (n_cells >> shift) > max(n, 1):
        shift += 1
    key = np.empty(n, np.int64)
    start = np.zeros((n_cells >> shift) + 3, np.int64)
    for i in range(n):
        # body frame, as in evaluate_block
        y0 = points[i, 0] - translation[0]
        y1 = points[i, 1] - translation[1]
        y2 = points[i, 2] - translation[2]
        c = cell_of(grid_lo, grid_cell, grid_shape, rotation[0, 0] * y0 + rotation[1, 0] * y1 + rotation[2, 0] * y2,
                    rotation[0, 1] * y0 + rotation[1, 1] * y1 + rotation[2, 1] * y2,
                    rotation[0, 2] * y0 + rotation[1, 2] * y1 + rotation[2, 2] * y2)
        b = (c >> shift) + 1 if c >= 0 else 0
        key[i] = b
        start[b + 1] += 1
    for b in range(start.shape[0] - 1):
        start[b + 1] += start[b]
    order = np.empty(n, np.int64)
    for i in range(n):
        order[start[key[i]]] = i
        start[key[i]] += 1
    return order


def evaluate_into(m, points, rotation, translation, gamma, grad, path, n_planes, n_edges, n_vertices, inside,
                  threads: int | None = None, by_cell: bool = False) -> None:
    """Evaluate ``points`` (N,3) float64, world frame; world = rotation @ body + translation, on
    ``threads`` threads (default: numba's thread count).

    ``m`` is ``tuple(model)`` (numba unpacks plain tuples into arguments, not NamedTuples);
    ``grad`` is (N,3) or (0,3) (not wanted); the diagnostics arrays are (N,) or (0,).
    Threads run :func:`gamma_into` on blocks of particles; it releases the GIL (``nogil``), so
    they run in parallel. A ``prange`` loop would do the same but compiles the whole call tree a
    second time for the parallel context (measured: 25 s more on a cold cache).
    ``by_cell``: evaluate in :func:`cell_order` (copies of the points and outputs, in that order).
    """
    n = points.shape[0]
    if by_cell and n > 1:
        order = cell_order(m[_GRID[0]], m[_GRID[1]], m[_GRID[2]], points, rotation, translation)
        outs = [np.empty_like(a) if a.shape[0] == n else a for a in (gamma, grad, path, n_planes, n_edges, n_vertices, inside)]
        evaluate_into(m, points[order], rotation, translation, *outs, threads=threads)
        for a, sorted_a in zip((gamma, grad, path, n_planes, n_edges, n_vertices, inside), outs):
            if a.shape[0] == n:
                a[order] = sorted_a
        return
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
