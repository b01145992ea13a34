"""Surfaces that cross: bodies that overlap or touch each other, and a body that crosses itself.

The Fujisawa & Miura evaluator assumes one closed surface between fluid and solid. Two parts of
a scene that overlap (an obstacle pushed into a tank floor) or touch (a lid on a box) break that:
each part alone is closed, but the solid is their union. :func:`face_contacts` finds every pair of
triangles that intersect or touch (a uniform grid over the triangles' boxes, then an exact
separating-axis test on the candidate pairs; vectorised, no loop over faces), and
:func:`merge_bodies` replaces a group of such bodies by the boundary of their union with
manifold3d (a maintained, robust mesh boolean library).
"""
from __future__ import annotations

import manifold3d
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from sphprep.errors import SphprepError

#: a grid of at most this many (cell, triangle) entries per triangle before the cells are coarsened
_MAX_ENTRIES_PER_FACE = 16
#: candidate pairs tested at once (memory: ~ 2 KB per pair)
_CHUNK = 200_000


def _candidate_pairs(lo: np.ndarray, hi: np.ndarray, diag: float) -> np.ndarray:
    """(M,2) pairs i < j of triangles whose boxes share a grid cell (a superset of box overlaps)."""
    n = len(lo)
    ext = np.max(hi - lo, axis=1)
    cell = max(float(np.percentile(ext, 90)) if n else 0.0, diag * 1e-6, 1e-300)
    while True:
        i0 = np.floor(lo / cell).astype(np.int64)
        i1 = np.floor(hi / cell).astype(np.int64)
        span = i1 - i0 + 1
        count = np.prod(span, axis=1)
        if count.sum() <= _MAX_ENTRIES_PER_FACE * n + 1000:
            break
        cell *= 2.0
    face = np.repeat(np.arange(n), count)
    local = np.arange(len(face)) - np.repeat(np.cumsum(count) - count, count)
    sy, sz = span[face, 1], span[face, 2]
    ix = i0[face, 0] + local // (sy * sz)
    iy = i0[face, 1] + (local // sz) % sy
    iz = i0[face, 2] + local % sz
    key = np.stack([ix, iy, iz], axis=1)
    order = np.lexsort(key.T[::-1])
    key, face = key[order], face[order]
    new = np.ones(len(face), dtype=bool)
    new[1:] = np.any(key[1:] != key[:-1], axis=1)
    start = np.flatnonzero(new)
    size = np.diff(np.append(start, len(face)))
    group = np.cumsum(new) - 1
    pos = np.arange(len(face))
    after = size[group] - (pos - start[group]) - 1
    a = np.repeat(pos, after)
    b = a + 1 + (np.arange(len(a)) - np.repeat(np.cumsum(after) - after, after))
    pairs = np.sort(np.stack([face[a], face[b]], axis=1), axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    return np.unique(pairs, axis=0) if len(pairs) else pairs.reshape(0, 2)


def _sat_gap(ta: np.ndarray, tb: np.ndarray) -> np.ndarray:
    """Largest separation of triangle pairs (M,3,3) along the separating-axis candidates.

    Positive: the triangles are that far apart along some axis (disjoint); <= 0: they intersect
    or touch. Axes: both normals, the 9 edge-edge cross products and the 6 in-plane edge normals
    (for coplanar pairs); each normalised, near-zero axes skipped.
    """
    ea = ta[:, [1, 2, 0]] - ta
    eb = tb[:, [1, 2, 0]] - tb
    na = np.cross(ea[:, 0], ea[:, 1])
    nb = np.cross(eb[:, 0], eb[:, 1])
    axes = [na[:, None], nb[:, None],
            np.cross(ea[:, :, None], eb[:, None, :]).reshape(-1, 9, 3),
            np.cross(na[:, None], ea), np.cross(nb[:, None], eb)]
    axes = np.concatenate(axes, axis=1)  # (M,17,3)
    length = np.linalg.norm(axes, axis=2)
    scale = np.maximum(np.max(np.linalg.norm(ea, axis=2), axis=1), np.max(np.linalg.norm(eb, axis=2), axis=1))
    usable = length > 1e-12 * scale[:, None] ** 2
    axes = axes / np.where(usable, length, 1.0)[..., None]
    pa = np.einsum("mkd,mvd->mkv", axes, ta)
    pb = np.einsum("mkd,mvd->mkv", axes, tb)
    gap = np.maximum(pb.min(axis=2) - pa.max(axis=2), pa.min(axis=2) - pb.max(axis=2))
    return np.max(np.where(usable, gap, -np.inf), axis=1)


def face_contacts(vertices: np.ndarray, faces: np.ndarray, face_body: np.ndarray,
                  touch_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of triangles that meet where they should not.

    Returns ``(between, within)``: (M,2) face pairs of different bodies that intersect or come
    within ``touch_tol`` of each other (overlap or contact), and (K,2) face pairs of one body that
    share no vertex and cross each other by more than ``touch_tol`` (a self-intersection; faces
    sharing a vertex are neighbours, their folds are found from the dihedral angles).
    """
    faces = np.asarray(faces, dtype=np.int64)
    tri = vertices[faces]
    lo, hi = tri.min(axis=1) - touch_tol, tri.max(axis=1) + touch_tol
    diag = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    pairs = _candidate_pairs(lo, hi, diag)
    if len(pairs):
        overlap = np.all((lo[pairs[:, 0]] <= hi[pairs[:, 1]]) & (lo[pairs[:, 1]] <= hi[pairs[:, 0]]), axis=1)
        pairs = pairs[overlap]
    same = face_body[pairs[:, 0]] == face_body[pairs[:, 1]]
    fa, fb = faces[pairs[:, 0]], faces[pairs[:, 1]]
    shares = np.any(fa[:, :, None] == fb[:, None, :], axis=(1, 2))
    pairs, same = pairs[~(same & shares)], same[~(same & shares)]
    hit = np.zeros(len(pairs), dtype=bool)
    for s in range(0, len(pairs), _CHUNK):
        p, sm = pairs[s:s + _CHUNK], same[s:s + _CHUNK]
        gap = _sat_gap(tri[p[:, 0]], tri[p[:, 1]])
        hit[s:s + _CHUNK] = np.where(sm, gap < -touch_tol, gap <= touch_tol)
    return pairs[hit & ~same], pairs[hit & same]


def contact_groups(between: np.ndarray, face_body: np.ndarray, n_bodies: int) -> list[np.ndarray]:
    """Groups (sorted body ids, each of two or more bodies) connected through contacts."""
    ba, bb = face_body[between[:, 0]], face_body[between[:, 1]]
    graph = coo_matrix((np.ones(len(ba)), (ba, bb)), shape=(n_bodies, n_bodies))
    _, label = connected_components(graph, directed=False)
    involved = np.unique(np.concatenate([ba, bb]))
    groups = [np.flatnonzero(label == lab) for lab in np.unique(label[involved])]
    return [g for g in groups if len(g) > 1]


def _manifold(vertices, faces):
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.uint64)
    solid = manifold3d.Manifold(manifold3d.Mesh64(vert_properties=v, tri_verts=f))
    status = str(solid.status())
    if "No error" not in status and "NoError" not in status:
        raise SphprepError(f"manifold3d cannot use a body as a solid ({status}); repair the mesh")
    return solid


def merge_bodies(vertices: np.ndarray, faces: np.ndarray, face_body: np.ndarray, groups: list[np.ndarray],
                 fluid: str) -> tuple[np.ndarray, np.ndarray]:
    """Replace each group of touching or overlapping closed bodies by the boundary of one region.

    ``faces`` must be wound consistently per body. For ``fluid="outside"`` the region is the
    union of the bodies (solid parts stuck together); for ``fluid="inside"`` the largest body of a
    group is the container and the region is its inside minus the other bodies (obstacles pushed
    into its walls). Orientation is left to the caller. Returns new (vertices, faces).
    """
    keep = ~np.isin(face_body, np.concatenate(groups))
    out_v, out_f = [vertices], [faces[keep]]
    offset = len(vertices)
    for group in groups:
        solids = []
        for b in group:
            fb = faces[face_body == b]
            solid = _manifold(vertices, fb)
            if solid.volume() < 0 or solid.is_empty():
                solid = _manifold(vertices, fb[:, ::-1])
            solids.append(solid)
        if fluid == "inside":
            big = int(np.argmax([s.volume() for s in solids]))
            region = solids[big]
            for k, s in enumerate(solids):
                if k != big:
                    region = region - s
        else:
            region = solids[0]
            for s in solids[1:]:
                region = region + s
        mesh = region.to_mesh64()
        rv = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
        rf = np.asarray(mesh.tri_verts, dtype=np.int64)
        if len(rf) == 0:
            raise SphprepError(f"bodies {', '.join(map(str, group))} leave nothing of the "
                               f"{'container' if fluid == 'inside' else 'solid'} when combined")
        out_v.append(rv)
        out_f.append(rf + offset)
        offset += len(rv)
    return np.vstack(out_v), np.vstack(out_f)
