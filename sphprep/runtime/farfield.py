"""The far field: a coarse grid of cells that no particle in them can see the surface from.

Most particles of a tank touch no wall. For them gamma' is the solid indicator, which the
nearest-triangle search gives at ~0.3-150 us a particle depending on the mesh. This module
labels, once, the cells of a coarse grid over the scene whose every point is farther than h from
every triangle (one BVH ball query per cell), and gives each connected group of such cells its
indicator (one nearest-triangle search per group: a surface-free connected region has one side).
A particle in a far cell is then answered by one lookup.

The grid is a cache, bounded whatever h and the domain: at most MAX_CELLS cells (one byte each),
with cells no smaller than h/2. Points outside it are beyond h of the whole mesh (the grid
covers the bounding box grown by h): their indicator is the value at infinity.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from .bvh import STACK, _inside9, ball_items, nearest_face
from .jit import fmax, inlined

#: upper bound on the number of grid cells (a byte of state each, plus the near-cell index)
MAX_CELLS = 1 << 21

#: upper bound on the entries of the near cells' triangle lists (4 bytes each); a scene that would
#: need more has no lists and every near particle queries the BVH
MAX_LIST_ENTRIES = 1 << 23

#: cell states: far cells hold the indicator; a near cell holds the side of its centre when every
#: point of the cell lies within h of it (cell diagonal / 2 < h), else NEAR
NEAR, NEAR_FLUID, NEAR_SOLID, FAR_FLUID, FAR_SOLID = -3, -2, -1, 0, 1


def grid_for(lo: np.ndarray, hi: np.ndarray, h: float) -> tuple[np.ndarray, float, np.ndarray]:
    """(origin, cell size, shape) of the far-field grid over the box [lo - h, hi + h]."""
    lo = np.asarray(lo, dtype=np.float64) - h
    hi = np.asarray(hi, dtype=np.float64) + h
    ext = np.maximum(hi - lo, 1e-300)
    cell = max(0.5 * h, float(np.prod(ext) / MAX_CELLS) ** (1.0 / 3.0))
    shape = np.maximum(np.ceil(ext / cell).astype(np.int64), 1)
    while int(np.prod(shape)) > MAX_CELLS:  # rounding up can overshoot the cap
        cell *= 1.01
        shape = np.maximum(np.ceil(ext / cell).astype(np.int64), 1)
    return lo, cell, shape


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _near_counts(node_lo, node_hi, node_first, node_count, item_lo, item_hi, order, lo, cell, shape, h):
    """Per cell, how many triangle boxes come within h + half a cell diagonal of its centre (near
    cells: > 0; the counts size the near cells' lists)."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    count = np.empty(nx * ny * nz, np.int64)  # (np.empty and loops: see bvh._build)
    for c in range(count.shape[0]):
        count[c] = 0
    reach = h + 0.5 * math.sqrt(3.0) * cell
    none = np.empty(0, np.int64)
    stack = np.empty(STACK, np.int64)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                c0 = lo[0] + (i + 0.5) * cell
                c1 = lo[1] + (j + 0.5) * cell
                c2 = lo[2] + (k + 0.5) * cell
                count[(i * ny + j) * nz + k] = ball_items(node_lo, node_hi, node_first, node_count, item_lo,
                                                          item_hi, order, c0, c1, c2, reach, none, stack)
    return count


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _label_far(near, shape, lo, cell, node_lo, node_hi, node_first, node_count, item_lo, item_hi, order, V, F,
               face_normal, edge_pn, vertex_pn, h):
    """Cell states: the indicator of each far cell's connected surface-free region, and for a near
    cell the side of its centre (or NEAR when the cell is too coarse for that to help)."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    n = nx * ny * nz
    state = np.empty(n, np.int8)
    for c in range(n):
        state[c] = NEAR
    seen = near.copy()
    queue = np.empty(n, np.int64)
    stack = np.empty(STACK, np.int64)
    sd2 = np.empty(STACK)
    # a particle with no surface within h shares the side of every point within h of it: of its
    # cell's centre too, when the half diagonal is shorter than h (algorithm.evaluate_block)
    centre_side = 0.5 * math.sqrt(3.0) * cell < 0.99 * h  # margin for the rounding of the cell index
    for seed in range(n):
        if seen[seed] and not (centre_side and near[seed]):
            continue
        k = seed % nz
        j = (seed // nz) % ny
        i = seed // (ny * nz)
        x0 = lo[0] + (i + 0.5) * cell
        x1 = lo[1] + (j + 0.5) * cell
        x2 = lo[2] + (k + 0.5) * cell
        face, _, region, kk, qx, qy, qz = nearest_face(node_lo, node_hi, node_first, node_count, item_lo, item_hi,
                                                       order, V, F, x0, x1, x2, np.inf, stack, sd2)
        solid = _inside9(x0, x1, x2, face, region, kk, qx, qy, qz, face_normal, edge_pn, vertex_pn, F)
        if near[seed]:
            state[seed] = NEAR_SOLID if solid else NEAR_FLUID
            continue
        value = FAR_SOLID if solid else FAR_FLUID
        # flood the surface-free region (6-connected) with that value
        head = 0
        tail = 1
        queue[0] = seed
        seen[seed] = 1
        while head < tail:
            c = queue[head]
            head += 1
            state[c] = value
            ck = c % nz
            cj = (c // nz) % ny
            ci = c // (ny * nz)
            for d in range(6):
                ai, aj, ak = ci, cj, ck
                if d == 0:
                    ai -= 1
                elif d == 1:
                    ai += 1
                elif d == 2:
                    aj -= 1
                elif d == 3:
                    aj += 1
                elif d == 4:
                    ak -= 1
                else:
                    ak += 1
                if ai < 0 or aj < 0 or ak < 0 or ai >= nx or aj >= ny or ak >= nz:
                    continue
                a = (ai * ny + aj) * nz + ak
                if not seen[a]:
                    seen[a] = 1
                    queue[tail] = a
                    tail += 1
    return state


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _cell_lists(node_lo, node_hi, node_first, node_count, item_lo, item_hi, order, lo, cell, shape, h, state,
                count, max_entries):
    """(index (ceil(cells / 32),) int64, start (near cells + 1,) int32, slots int32): for each near
    cell the BVH slots of the ``count[c]`` triangles whose box comes within h + half a cell diagonal
    of its centre, a superset of those within h of any point of the cell; empty arrays when that
    takes more than ``max_entries``. ``index`` packs, per 32 cells, the rank of their first near
    cell (high 32 bits) and a bit per near cell (low 32 bits): :func:`near_rank`."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    n = nx * ny * nz
    reach = h + 0.5 * math.sqrt(3.0) * cell
    stack = np.empty(STACK, np.int64)
    # the sum and the largest count in one loop: numba's count.max() compiles np.max and two np.take
    # for it (0.55 s of a cold first Boundary, measured), count.sum() another 0.07 s
    total = 0
    most = 0
    for c in range(count.shape[0]):
        total += count[c]
        most = fmax(most, count[c])
    if total > max_entries:
        return np.empty(0, np.int64), np.empty(0, np.int32), np.empty(0, np.int32)
    index = np.empty((n + 31) // 32, np.int64)  # every entry written below
    rank = 0
    for c in range(n):
        if c % 32 == 0:
            index[c // 32] = rank << 32
        if state[c] < 0:
            index[c // 32] |= 1 << (c % 32)
            rank += 1
    start = np.empty(rank + 1, np.int32)
    start[0] = 0
    r = 0
    for c in range(n):
        if state[c] < 0:
            start[r + 1] = start[r] + count[c]
            r += 1
    slot_of = np.empty(order.shape[0], np.int64)
    for s in range(order.shape[0]):
        slot_of[order[s]] = s
    slots = np.empty(total, np.int32)
    tri = np.empty(most, np.int64)
    r = -1
    for c in range(n):
        if state[c] < 0:
            r += 1
        if count[c] == 0:
            continue
        k = c % nz
        j = (c // nz) % ny
        i = c // (ny * nz)
        m = ball_items(node_lo, node_hi, node_first, node_count, item_lo, item_hi, order,
                       lo[0] + (i + 0.5) * cell, lo[1] + (j + 0.5) * cell, lo[2] + (k + 0.5) * cell, reach, tri, stack)
        for q in range(m):
            slots[start[r] + q] = slot_of[tri[q]]
    return index, start, slots


@inlined
def near_rank(index, cell):
    """Rank of near cell ``cell`` among the near cells (its list is start[rank]:start[rank + 1])."""
    word = index[cell >> 5]
    x = word & ((1 << (cell & 31)) - 1)  # the near cells before it in its block of 32
    x = x - ((x >> 1) & 0x55555555)  # popcount of a 32-bit value (no sign bits involved)
    x = (x & 0x33333333) + ((x >> 2) & 0x33333333)
    x = (x + (x >> 4)) & 0x0F0F0F0F
    return (word >> 32) + (((x * 0x01010101) & 0xFFFFFFFF) >> 24)


def far_field(bvh, V, F, face_normal, edge_pn, vertex_pn, h: float):
    """(origin (3,), cell size, shape (3,) int64, state (cells,) int8, and the near cells' lists:
    rank index, starts, slots (:func:`_cell_lists`)) of the far-field grid; a near cell's triangle
    list replaces the BVH query of a particle in it (no lists when over MAX_LIST_ENTRIES)."""
    V = np.asarray(V, dtype=np.float64)
    if len(F) == 0:
        return (np.zeros(3), 1.0, np.ones(3, np.int64), np.full(1, NEAR, np.int8), np.zeros(0, np.int64),
                np.zeros(0, np.int32), np.zeros(0, np.int32))
    lo, cell, shape = grid_for(V.min(axis=0), V.max(axis=0), h)
    count = _near_counts(*bvh, lo, cell, shape, h)
    state = _label_far((count > 0).astype(np.int8), shape, lo, cell, *bvh, V, F, face_normal, edge_pn, vertex_pn, h)
    index, start, slots = _cell_lists(*bvh, lo, cell, shape, h, state, count, MAX_LIST_ENTRIES)
    return lo, float(cell), shape, state, index, start, slots


@inlined
def cell_of(grid_lo, inv_cell, grid_shape, x0, x1, x2):
    """Index of the point's grid cell, -1 outside the grid; ``inv_cell`` is 1 / the cell size (a
    multiplication, not three divisions per particle: the uniform tank, three quarters far, ran
    0.98 of the time; the rounding this adds to the cell index is of the kind the cells' margins
    already cover)."""
    i = math.floor((x0 - grid_lo[0]) * inv_cell)
    j = math.floor((x1 - grid_lo[1]) * inv_cell)
    k = math.floor((x2 - grid_lo[2]) * inv_cell)
    if i < 0 or j < 0 or k < 0 or i >= grid_shape[0] or j >= grid_shape[1] or k >= grid_shape[2]:
        return -1
    return (i * grid_shape[1] + j) * grid_shape[2] + k
