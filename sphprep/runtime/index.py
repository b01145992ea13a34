"""Spatial index for the evaluator: a uniform grid of cells, features registered by distance,
vectorised point-feature distances, and the solid indicator of points far from the surface.

numpy only, so that the runtime evaluator stays portable.

- :class:`CellGrid` maps points to cells (cell size ``h/2``) and holds, per cell, CSR lists of
  the triangles, shared edges and vertex residuals that can be active for a point in that cell.
- :func:`triangle_distance`, :func:`point_segment_distance`, :func:`ray_distance` and
  :func:`sector_distance` are exact, vectorised over pairs.
- :meth:`CellGrid.far_indicator` answers "is this point inside the solid?" for a point whose
  ball of radius h touches no surface: such a point lies in the same region as its nearest grid
  node, and the nodes far from the surface are labelled by flood fill (one winding number per
  connected region), which is exact.
"""
from __future__ import annotations

import numpy as np

from sphprep.errors import SphprepError

#: The dense node grid is refused beyond this many nodes (memory guard).
MAX_GRID_NODES = 40_000_000


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def closest_point_region(p, a, b, c):
    """Closest point q on triangles (a, b, c) to points p (all (n,3)) and its feature.

    Returns (q, code, k): code 0 = face interior, 1 = edge k (from corner k to corner k+1),
    2 = corner k.  Voronoi-region test of Ericson, Real-Time Collision Detection §5.1.5.
    """
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ca = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        e = (d4 - d3) + (d5 - d6)
        t_bc = np.where(e != 0, (d4 - d3) / e, 0.0)
    q = a + ab * v[:, None] + ac * w[:, None]
    code = np.zeros(len(p), np.int8)
    k = np.zeros(len(p), np.int8)
    # innermost regions first, so that the vertex regions (checked last) win ties
    for mask, point, cc, kk in (
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), lambda: b + (c - b) * t_bc[:, None], 1, 1),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), lambda: a + ac * t_ca[:, None], 1, 2),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), lambda: a + ab * t_ab[:, None], 1, 0),
        ((d6 >= 0) & (d5 <= d6), lambda: c, 2, 2),
        ((d3 >= 0) & (d4 <= d3), lambda: b, 2, 1),
        ((d1 <= 0) & (d2 <= 0), lambda: a, 2, 0),
    ):
        if mask.any():
            q = np.where(mask[:, None], point(), q)
            code[mask] = cc
            k[mask] = kk
    return q, code, k


def triangle_distance(p, a, b, c):
    """Euclidean distance from points p to triangles (a, b, c); all arrays (n, 3)."""
    q, _, _ = closest_point_region(p, a, b, c)
    return np.linalg.norm(p - q, axis=1)


def point_segment_distance(p, a, b):
    """Distance from points p to segments [a, b]; arrays (n, 3)."""
    ab = b - a
    L2 = _dot(ab, ab)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(L2 > 0, _dot(p - a, ab) / L2, 0.0)
    # beyond an end the distance is computed to the end point itself, exactly as the vertex
    # cone's ray_distance does, so that a particle at distance h from a vertex sees the edge
    # active (or not) in both the scene sum and the vertex residual
    q = np.where((t <= 0)[:, None], a, np.where((t >= 1)[:, None], b, a + ab * t[:, None]))
    return np.linalg.norm(p - q, axis=1)


def ray_distance(p, a, u):
    """Distance from points p to the rays a + t u, t >= 0 (u unit); arrays (n, 3)."""
    t = np.maximum(_dot(p - a, u), 0.0)
    return np.linalg.norm(p - a - u * t[:, None], axis=1)


def sector_distance(p, a, r0, r1, n, angle):
    """Distance from points p to infinite planar sectors.

    The sector has apex a, unit normal n and is swept by rotating the unit ray r0
    counter-clockwise about n through ``angle`` (in (0, 2 pi)) to r1.
    """
    rel = p - a
    d = _dot(rel, n)
    e2 = np.cross(n, r0)
    phi = np.arctan2(_dot(rel, e2), _dot(rel, r0)) % (2.0 * np.pi)
    inside = phi <= angle
    edge = np.minimum(ray_distance(p, a, r0), ray_distance(p, a, r1))
    return np.where(inside, np.abs(d), edge)


def winding_number(points, tri):
    """Generalised winding number of closed oriented triangles ``tri`` (T,3,3) at points (n,3).

    Van Oosterom-Strackee solid angles; used only at points far (>= h/2) from the surface,
    where it is exact to rounding and only its nearest integer is used.
    """
    out = np.zeros(len(points))
    for start in range(0, len(tri), 4096):
        t = tri[start:start + 4096]
        a = t[None, :, 0, :] - points[:, None, :]
        b = t[None, :, 1, :] - points[:, None, :]
        c = t[None, :, 2, :] - points[:, None, :]
        la, lb, lc = (np.linalg.norm(v, axis=2) for v in (a, b, c))
        num = np.einsum("ptk,ptk->pt", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ptk,ptk->pt", a, b) * lc
               + np.einsum("ptk,ptk->pt", b, c) * la + np.einsum("ptk,ptk->pt", c, a) * lb)
        out += 2.0 * np.arctan2(num, den).sum(axis=1)
    return out / (4.0 * np.pi)


def label_regions(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """6-connected regions of a boolean grid: (labels, first) with labels 1..n in the order of each
    region's first node (C order) and 0 off the mask, and ``first`` the flat index of that node.

    Min-label propagation along each axis plus pointer jumping: every node's label is the smallest
    flat index in its region once nothing changes.
    """
    shape = mask.shape
    flat = mask.ravel()
    idx = np.flatnonzero(flat)
    lab = np.arange(flat.size, dtype=np.int64)
    strides = [int(np.prod(shape[m + 1:])) for m in range(len(shape))]
    links = []
    for m, stride in enumerate(strides):
        grid = np.arange(flat.size).reshape(shape)
        a = grid[(slice(None),) * m + (slice(0, shape[m] - 1),)].ravel()
        a = a[flat[a] & flat[a + stride]]
        links.append((a, a + stride))
    while True:
        before = lab[idx].copy()
        for a, b in links:  # within one axis every node is at most once an `a` and once a `b`
            low = np.minimum(lab[a], lab[b])
            lab[a] = np.minimum(lab[a], low)
            lab[b] = np.minimum(lab[b], low)
        while True:  # pointer jumping
            jumped = lab[lab[idx]]
            if np.array_equal(jumped, lab[idx]):
                break
            lab[idx] = jumped
        if np.array_equal(before, lab[idx]):
            break
    first, dense = np.unique(lab[idx], return_inverse=True)
    labels = np.zeros(flat.size, np.int64)
    labels[idx] = dense + 1
    return labels.reshape(shape), first


def expand_csr(offsets, items, keys):
    """For each key (a cell id, -1 for none), all items of that CSR row.

    Returns (row, item): the position in ``keys`` and the item, for every pair.
    """
    valid = keys >= 0
    k = np.where(valid, keys, 0)
    start = offsets[k]
    count = np.where(valid, offsets[k + 1] - start, 0)
    total = int(count.sum())
    row = np.repeat(np.arange(len(keys)), count)
    # position within the row: global index minus the row's first global index
    first = np.cumsum(count) - count
    pos = np.arange(total) - np.repeat(first, count)
    return row, items[np.repeat(start, count) + pos]


class CellGrid:
    """Uniform grid over the scene's bounding box grown by ``pad``, cell size ``cell``."""

    def __init__(self, lo, hi, cell, pad):
        self.cell = float(cell)
        self.lo = np.asarray(lo, float) - pad
        span = np.asarray(hi, float) + pad - self.lo
        self.shape = np.maximum(np.ceil(span / self.cell).astype(np.int64), 1)
        if np.prod(self.shape + 1, dtype=float) > MAX_GRID_NODES:
            raise SphprepError(
                f"the scene is {span.max():.3g} wide but h is {2 * cell:.3g}: the evaluator's grid would need "
                f"{np.prod(self.shape + 1, dtype=float):.3g} nodes; use a larger h or split the scene")
        self.n_cells = int(np.prod(self.shape))
        self.lists: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    # ---- cells -------------------------------------------------------------------------
    def cell_index(self, points):
        """(n,3) integer cell coordinates (unclipped)."""
        return np.floor((points - self.lo) / self.cell).astype(np.int64)

    def cell_of(self, points):
        """Flat cell id of each point, -1 outside the grid."""
        ijk = self.cell_index(points)
        inside = np.all((ijk >= 0) & (ijk < self.shape), axis=1)
        flat = np.ravel_multi_index(tuple(np.clip(ijk, 0, self.shape - 1).T), tuple(self.shape))
        return np.where(inside, flat, -1)

    def cell_centers(self, flat):
        ijk = np.stack(np.unravel_index(flat, tuple(self.shape)), axis=1)
        return self.lo + (ijk + 0.5) * self.cell

    # ---- registration ---------------------------------------------------------------------
    def register(self, name, box_lo, box_hi, distance_fn, radius):
        """Register items in every cell whose centre is within ``radius`` + half a cell
        diagonal of the item; ``distance_fn(points, item_ids)`` gives point-item distances.

        ``box_lo``/``box_hi`` (m,3) bound each item; ``radius`` is a scalar or (m,).
        """
        m = len(box_lo)
        radius = np.broadcast_to(np.asarray(radius, float), (m,))
        reach = radius + 0.5 * np.sqrt(3.0) * self.cell
        lo = np.clip(np.floor((box_lo - reach[:, None] - self.lo) / self.cell).astype(np.int64), 0, self.shape - 1)
        hi = np.clip(np.floor((box_hi + reach[:, None] - self.lo) / self.cell).astype(np.int64), 0, self.shape - 1)
        ext = hi - lo + 1
        count = np.prod(ext, axis=1)
        item_parts, cell_parts = [], []
        # chunk so that the candidate (item, cell) list stays bounded
        order_start = 0
        csum = np.cumsum(count)
        while order_start < m:
            stop = int(np.searchsorted(csum, (csum[order_start - 1] if order_start else 0) + 4_000_000, "right"))
            stop = max(stop, order_start + 1)
            idx = np.arange(order_start, stop)
            cnt = count[idx]
            item = np.repeat(idx, cnt)
            first = np.cumsum(cnt) - cnt
            local = np.arange(int(cnt.sum())) - np.repeat(first, cnt)
            e = ext[item]
            i = local % e[:, 0]
            j = (local // e[:, 0]) % e[:, 1]
            k = local // (e[:, 0] * e[:, 1])
            ijk = lo[item] + np.stack([i, j, k], axis=1)
            centers = self.lo + (ijk + 0.5) * self.cell
            keep = distance_fn(centers, item) <= reach[item]
            item_parts.append(item[keep])
            cell_parts.append(np.ravel_multi_index(tuple(ijk[keep].T), tuple(self.shape)))
            order_start = stop
        items = np.concatenate(item_parts) if item_parts else np.zeros(0, np.int64)
        cells = np.concatenate(cell_parts) if cell_parts else np.zeros(0, np.int64)
        order = np.argsort(cells, kind="stable")
        offsets = np.zeros(self.n_cells + 1, np.int64)
        np.add.at(offsets, cells + 1, 1)
        self.lists[name] = (np.cumsum(offsets), items[order].astype(np.int64))

    def candidates(self, name, cells):
        """(row, item) pairs of the items registered under ``name`` in the given cells."""
        offsets, items = self.lists[name]
        return expand_csr(offsets, items, cells)

    # ---- solid indicator far from the surface --------------------------------------------
    def build_far_indicator(self, triangles, h, outside_value):
        """Label grid nodes that have no surface within h - (half a cell diagonal) by flood fill.

        A point whose ball of radius h touches no surface lies in the same region as its
        nearest node (closer than half a cell diagonal), and that node is one of these.
        """
        node_shape = tuple(self.shape + 1)
        n_nodes = int(np.prod(node_shape))
        clearance = h - 0.5 * np.sqrt(3.0) * self.cell
        near = np.zeros(n_nodes, bool)
        if len(triangles):
            # a node is near when a triangle is within `clearance`: candidates from the cells around it
            nodes = np.arange(n_nodes)
            ijk = np.stack(np.unravel_index(nodes, node_shape), axis=1)
            cell = np.ravel_multi_index(tuple(np.clip(ijk, 0, self.shape - 1).T), tuple(self.shape))
            for start in range(0, n_nodes, 500_000):
                sl = slice(start, start + 500_000)
                pts = self.lo + ijk[sl] * self.cell
                row, tri = self.candidates("triangles", cell[sl])
                if len(row) == 0:
                    continue
                dist = triangle_distance(pts[row], triangles[tri, 0], triangles[tri, 1], triangles[tri, 2])
                hit = row[dist < clearance]
                near[start + np.unique(hit)] = True
        far = ~near.reshape(node_shape)
        labels, first = label_regions(far)
        n_labels = len(first)
        value = np.zeros(n_labels + 1, np.int8)
        if n_labels:
            # one representative node per region (its first node); regions on the grid boundary are outside the mesh box
            reps = np.stack(np.unravel_index(first, node_shape), axis=1)
            pts = self.lo + reps * self.cell
            w = winding_number(pts, triangles) if len(triangles) else np.zeros(len(pts))
            value[1:] = np.clip(np.rint(w) + outside_value, 0, 1).astype(np.int8)
        self.node_labels = labels
        self.node_value = value
        self.outside_value = int(outside_value)

    def far_indicator(self, points):
        """Solid indicator (0/1) for points whose ball of radius h touches no surface."""
        ijk = np.rint((points - self.lo) / self.cell).astype(np.int64)
        node_shape = np.asarray(self.node_labels.shape)
        inside = np.all((ijk >= 0) & (ijk < node_shape), axis=1)
        out = np.full(len(points), self.outside_value, np.int8)
        if inside.any():
            lab = self.node_labels[tuple(ijk[inside].T)]
            out[inside] = self.node_value[lab]
        return out
