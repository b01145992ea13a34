"""Arrays of particles through :func:`~sphprep.runtime.algorithm.evaluate_block`, on all threads.

:func:`gamma_into` (compiled, callable from a solver's own ``@numba.njit`` code) fills
caller-owned output arrays for a range of particles: gamma (clamped to [0, 1]), optionally its
gradient (world frame) and the per-particle diagnostics. :func:`evaluate_into` does the same from
Python on several threads, one evaluate_block call per thread on interleaved chunks of particles;
each thread owns its scratch arrays.
"""
from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from .algorithm import CAP, Work, evaluate_block
from .exact_entry import entry_address
from .jit import fmax
from .model import Model
from .bvh import STACK

#: particles per chunk of the interleaved split of evaluate_into (each thread takes every workers-th chunk)
BLOCK = 512

# one pool per thread count, kept for the process: a new pool per call took 17 % (4e5 particles) to
# 41 % (1e4) longer on a box band at 2 threads (measured, best of 60 interleaved rounds)
_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _pool(workers: int) -> ThreadPoolExecutor:
    with _POOLS_LOCK:
        if workers not in _POOLS:
            _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="sphprep")
        return _POOLS[workers]

#: positions of ``vertex_offsets`` and ``kernel`` in ``tuple(model)`` and of the triangle list in the scratch
#: tuple: numba indexes a heterogeneous tuple by a compile-time constant only, which a module global is
VERTEX_OFFSETS, KERNEL = Model._fields.index("vertex_offsets"), Model._fields.index("kernel")
TRI = Work._fields.index("tri")


def work_arrays(max_valence, n_tri=256):
    """Scratch arrays for one thread (a plain tuple, fields as :class:`~sphprep.runtime.algorithm.Work`):
    ``n_tri`` triangles near a particle, cones up to ``max_valence``. Plain numpy, for Python;
    :func:`new_work` is the same function compiled, for compiled callers."""
    v = max(max_valence, 1)
    return (np.empty(n_tri, np.int64), np.empty(n_tri, np.int64), np.empty(n_tri), np.empty(CAP, np.int64),
            np.empty(CAP), np.empty(CAP), np.empty(CAP), np.empty(CAP, np.int64), np.empty(4 * CAP, np.int64),
            np.empty(4 * CAP, np.int64), np.empty(4 * CAP, np.int64), np.empty(1, np.int64),
            np.empty(v), np.empty(v), np.empty(v), np.empty(v), np.empty(v, np.int64), np.empty(v, np.bool_),
            np.empty(STACK, np.int64), np.empty(STACK), np.empty(CAP), np.empty(CAP), np.empty(4 * CAP),
            np.empty((4 * CAP, 3)))


new_work = numba.njit(cache=True, no_cfunc_wrapper=True)(work_arrays)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _entry_address(kernel):
    """:func:`~sphprep.runtime.exact_entry.entry_address` from compiled code (with the GIL, in
    Python; its own function: object mode in a ``nogil`` one draws a warning)."""
    with numba.objmode(address="int64"):
        address = entry_address(kernel)
    return address


@numba.njit(cache=True, nogil=True, no_cfunc_wrapper=True)
def gamma_into(m, points, rotation, translation, gamma, grad, path, n_planes, n_edges, n_vertices, inside,
               start=0, stop=-1, chunk=0, stride=0):
    """Particles start..stop-1 (stop -1: all) on this thread; ``m`` is ``tuple(model)``. With
    ``chunk`` > 0, only the chunks of ``chunk`` particles that begin at start, start + stride,
    start + 2 stride, ... (below stop): a thread's share of an interleaved split.

    Callable from a solver's own ``@njit`` code: it owns its scratch arrays and grows them when a
    particle has more triangles near it than they hold, and the first particle that wants the
    exact path has its C entry compiled (or loaded from numba's cache) in Python, once per process.
    Outputs as :func:`evaluate_into`.
    """
    if stop < 0:
        stop = points.shape[0]
    if chunk <= 0:
        chunk = stride = fmax(stop - start, 1)
    max_valence = np.int64(1)  # not literals: one compiled new_work, not two
    offsets = m[VERTEX_OFFSETS]
    for s in range(offsets.shape[0] - 1):
        max_valence = fmax(max_valence, offsets[s + 1] - offsets[s])
    w = new_work(max_valence, np.int64(256))
    at = start
    address = 0
    while True:
        at = evaluate_block(*m, *w, points, rotation, translation, start, stop, chunk, stride, at, address, gamma,
                            grad, path, n_planes, n_edges, n_vertices, inside)
        if at == -1:
            return
        if at >= 0:  # a particle with more triangles near it: resume there
            w = new_work(max_valence, 2 * w[TRI].shape[0])
        else:  # one that wants the exact path: compiled (or loaded) once per process
            address, at = _entry_address(m[KERNEL]), -2 - at


def evaluate_into(m, points, rotation, translation, gamma, grad, path, n_planes, n_edges, n_vertices, inside,
                  threads: int | None = None) -> None:
    """Evaluate ``points`` (N,3) float64, world frame; world = rotation @ body + translation, on
    ``threads`` threads (default: numba's thread count).

    ``m`` is ``tuple(model)``; ``grad`` is (N,3) or (0,3) (not wanted); the diagnostics arrays are
    (N,) or (0,). Each thread makes one :func:`~sphprep.runtime.algorithm.evaluate_block` call on
    every ``workers``-th chunk of BLOCK particles, so that expensive particles are shared out
    evenly; it releases the GIL (``nogil``), so they run in parallel. One call per thread, not one
    per block: each return to Python waits for the GIL, and on this 2-core machine 8 blocks per
    thread cost 6 to 12 % of the box bands' time (measured). It calls evaluate_block itself, not
    :func:`gamma_into`, which would compile the whole call tree once more (3 s of a cold first
    call). A ``prange`` loop would do the same but compiles the whole call tree a second time for
    the parallel context (measured: 25 s more on a cold cache).
    """
    n = points.shape[0]
    workers = max(1, min(int(threads or numba.get_num_threads()), -(-n // BLOCK)))
    max_valence = max(1, int(np.diff(m[VERTEX_OFFSETS]).max(initial=1)))
    step = BLOCK if workers > 1 else max(n, 1)

    def run(k):
        w = work_arrays(max_valence, 256)
        at = 0
        address = entry_address(m[KERNEL], compile=False)
        while True:
            at = evaluate_block(*m, *w, points, rotation, translation, k * step, n, step, workers * step, at, address,
                                gamma, grad, path, n_planes, n_edges, n_vertices, inside)
            if at == -1:
                return
            if at >= 0:  # as in gamma_into
                w = work_arrays(max_valence, 2 * w[TRI].shape[0])
            else:
                address, at = entry_address(m[KERNEL]), -2 - at

    if workers == 1:
        run(0)
        return
    list(_pool(workers).map(run, range(workers)))
