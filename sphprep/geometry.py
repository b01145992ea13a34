"""Pure-numpy geometry shared by mesh preparation, the exact blocks, the baker and the tools (one copy of each).

- :func:`sector_angles`: the angle a vertex-cone facet sweeps (ONE convention for the degenerate case);
- :func:`vertex_rays`, :func:`vertex_cones`, :func:`cone_problem`: the cone of every shared vertex;
- :func:`directed_edge_twins`, :func:`edge_pseudonormals`, :func:`angle_weighted_normals`: pseudo-normals;
- :func:`winding_numbers`, :func:`signed_volume`: inside/outside of a closed oriented mesh;
- :func:`wedge_coords`, :func:`wedge_distances`: the cross-section frame of an edge table;
- :func:`ray_distance`, :func:`sector_distance`: point-feature distances of a vertex cone;
- :func:`closest_point_region`, :func:`triangle_distance`, :func:`point_segment_distance`: exact
  point-triangle and point-segment distances, vectorised over pairs (tools and tests).

The runtime (``sphprep.runtime``) imports none of this: what it needs is stored in the scene file
(``vertex_rays``, ``vertex_sector_angle``, the pseudo-normals; docs/scene-format.md).
"""
from __future__ import annotations

from typing import Any

import numpy as np

TWO_PI = 2.0 * np.pi
#: a sector angle at or below this (rounding of a zero angle) means a full turn: the facet is the
#: only one between its two rays (valence-1 rings) or the rays coincide
SECTOR_FULL_TURN_BELOW = 1e-12
#: planes of two facets meeting at a vertex whose line is farther than this from the edge's own
#: direction are treated as nearly parallel (their line is ill-conditioned); degrees
RAY_TRUST_DEG = 2.0


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


# ---------------------------------------------------------------------------------------------
# vertex cones
# ---------------------------------------------------------------------------------------------

def sector_angles(rays: np.ndarray, normals: np.ndarray, next_rays: np.ndarray | None = None) -> np.ndarray:
    """Angle swept from ray m to ray m+1 counter-clockwise about normal m, in (0, 2 pi].

    ``rays`` and ``normals`` (n, 3) of one cone in cyclic order (``next_rays`` defaults to the
    rays rolled by one), or flat per-entry arrays with ``next_rays`` given. A zero angle (up to
    :data:`SECTOR_FULL_TURN_BELOW`) is a full turn, 2 pi.
    """
    r = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    rn = np.roll(r, -1, axis=0) if next_rays is None else np.asarray(next_rays, dtype=np.float64).reshape(-1, 3)
    ang = np.arctan2(_dot(np.cross(r, rn), n), _dot(r, rn)) % TWO_PI
    return np.where(ang <= SECTOR_FULL_TURN_BELOW, TWO_PI, ang)


def cone_ring(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For the CSR vertex rings: (owner, local index, previous entry, next entry) of every entry."""
    offsets = np.asarray(offsets, dtype=np.int64)
    valence = np.diff(offsets)
    owner = np.repeat(np.arange(len(valence)), valence)
    local = np.arange(int(offsets[-1]) if len(offsets) else 0) - offsets[owner]
    ring = np.maximum(valence[owner], 1)
    return owner, local, offsets[owner] + (local - 1) % ring, offsets[owner] + (local + 1) % ring


def vertex_rays(scene: Any) -> np.ndarray:
    """Unit ray of every (shared vertex, incident edge e_k), flat in the scene's CSR order.

    The ray is the intersection line of the planes of facets f_{k-1} and f_k (oriented along the
    edge, away from the vertex), not the edge segment's own direction: facets merged within the
    coplanar tolerance are not exactly planar, and the cone must be built from the same planes
    the plane and edge terms use, or its sectors would not be planar. Falls back to the segment
    direction where the two planes are nearly parallel (their line more than RAY_TRUST_DEG off
    the edge); such a cone is then not planar and gets no residual (:func:`cone_problem`).
    ``scene`` needs vertex_offsets, vertex_facets, vertex_edges, vertex_position, edge_points and
    facet_normal.
    """
    facets = np.asarray(scene.vertex_facets, dtype=np.int64)
    edges = np.asarray(scene.vertex_edges, dtype=np.int64)
    positions = np.asarray(scene.vertex_position, dtype=np.float64).reshape(-1, 3)
    if len(edges) == 0:
        return np.zeros((0, 3))
    owner, _, prev, _ = cone_ring(scene.vertex_offsets)
    ends = np.asarray(scene.edge_points, dtype=np.float64).reshape(-1, 2, 3)[edges]
    apex = positions[owner]
    d0 = np.linalg.norm(ends[:, 0] - apex, axis=1)
    d1 = np.linalg.norm(ends[:, 1] - apex, axis=1)
    along = np.where((d0 < d1)[:, None], ends[:, 1], ends[:, 0]) - apex
    along /= np.linalg.norm(along, axis=1, keepdims=True)
    fn = np.asarray(scene.facet_normal, dtype=np.float64)
    line = np.cross(fn[facets[prev]], fn[facets])
    norm = np.linalg.norm(line, axis=1)
    ok = norm > 1e-12
    line[ok] /= norm[ok, None]
    line[ok] *= np.sign(_dot(line[ok], along[ok]))[:, None]
    # nearly parallel planes meet in an ill-conditioned line: trust it only near the edge itself
    ok &= _dot(line, along) > np.cos(np.radians(RAY_TRUST_DEG))
    return np.where(ok[:, None], line, along)


def vertex_sector_angles(scene: Any, rays: np.ndarray | None = None) -> np.ndarray:
    """Sector angle of every vertex-cone entry (facet f_k between rays k and k+1), CSR order."""
    rays = vertex_rays(scene) if rays is None else np.asarray(rays, dtype=np.float64)
    if len(rays) == 0:
        return np.zeros(0)
    _, _, _, nxt = cone_ring(scene.vertex_offsets)
    normals = np.asarray(scene.facet_normal, dtype=np.float64)[np.asarray(scene.vertex_facets, dtype=np.int64)]
    return sector_angles(rays, normals, rays[nxt])


def vertex_cones(scene: Any) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(apex (3,), rays (n,3), normals (n,3)) of every shared vertex, in the cyclic order of the scene
    (the input of ``exact.cone.cone_solid``; rays from the scene's ``vertex_rays`` when it has them)."""
    offsets = np.asarray(scene.vertex_offsets)
    facets = np.asarray(scene.vertex_facets)
    positions = np.asarray(scene.vertex_position, dtype=np.float64).reshape(-1, 3)
    facet_normal = np.asarray(scene.facet_normal, dtype=np.float64)
    rays = getattr(scene, "vertex_rays", None)
    rays = vertex_rays(scene) if rays is None else np.asarray(rays, dtype=np.float64)
    return [(positions[s], rays[offsets[s]:offsets[s + 1]], facet_normal[facets[offsets[s]:offsets[s + 1]]])
            for s in range(len(positions))]


def cone_problem(rays: np.ndarray, normals: np.ndarray) -> str | None:
    """Why a vertex cone cannot be integrated exactly (its sectors are not planar or are degenerate),
    or None. Happens where facets merged within the coplanar tolerance do not meet in a line."""
    r = np.asarray(rays, float)
    n = np.asarray(normals, float)
    rn = np.roll(r, -1, axis=0)
    off = np.maximum(np.abs(_dot(n, r)), np.abs(_dot(n, rn)))
    if np.any(off > 1e-7):
        return f"its facets do not meet in straight lines (|n.r| up to {off.max():.1e})"
    alpha = sector_angles(r, n)
    if np.any(alpha < 1e-7) or np.any(alpha > TWO_PI - 1e-7):
        return "one of its sectors has a zero angle"
    return None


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


def ray_distance(p: np.ndarray, a: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Distance from points p to the rays a + t u, t >= 0 (u unit); arrays (n, 3)."""
    t = np.maximum(_dot(p - a, u), 0.0)
    return np.linalg.norm(p - a - u * t[:, None], axis=1)


def sector_distance(p: np.ndarray, a: np.ndarray, r0: np.ndarray, r1: np.ndarray, n: np.ndarray,
                    angle: np.ndarray) -> np.ndarray:
    """Distance from points p to infinite planar sectors (apex a, unit normal n, swept by rotating
    the unit ray r0 counter-clockwise about n through ``angle`` to r1)."""
    rel = p - a
    d = _dot(rel, n)
    e2 = np.cross(n, r0)
    phi = np.arctan2(_dot(rel, e2), _dot(rel, r0)) % TWO_PI
    inside = phi <= angle
    edge = np.minimum(ray_distance(p, a, r0), ray_distance(p, a, r1))
    return np.where(inside, np.abs(d), edge)


# ---------------------------------------------------------------------------------------------
# pseudo-normals (Baerentzen & Aanaes 2005)
# ---------------------------------------------------------------------------------------------

def face_unit_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Right-hand unit normal of each triangle (F, 3); zero for a zero-area triangle."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def directed_edge_twins(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, int]:
    """(twin, repeated): for every directed edge 3f + k (corner k to k+1 of face f) the index of
    the reverse directed edge, -1 where there is none (an open edge); ``repeated`` counts
    directed edges used twice in the same direction (inconsistent winding or non-manifold)."""
    F = np.asarray(faces, dtype=np.int64)
    src = F.reshape(-1)
    dst = np.roll(F, -1, axis=1).reshape(-1)
    key = src * n_vertices + dst
    order = np.argsort(key, kind="stable")
    sk = key[order]
    repeated = int(np.count_nonzero(sk[1:] == sk[:-1]))
    if len(sk) == 0:
        return np.zeros(0, np.int64), 0
    rkey = dst * n_vertices + src
    pos = np.minimum(np.searchsorted(sk, rkey), len(sk) - 1)
    return np.where(sk[pos] == rkey, order[pos], -1), repeated


def _unit_rows(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(norm > 0, norm, 1.0)


def edge_pseudonormals(face_normals: np.ndarray, twin: np.ndarray) -> np.ndarray:
    """(F, 3, 3): for face f and its edge k (corner k to k+1) the normalised sum of the unit
    normals of the two faces at that edge (the face's own normal where the edge is open)."""
    n = np.asarray(face_normals, dtype=np.float64)
    own = np.repeat(n, 3, axis=0)
    across = np.where((twin >= 0)[:, None], n[np.maximum(twin, 0) // 3], own)
    return _unit_rows(own + across).reshape(-1, 3, 3)


def corner_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) interior angle of each triangle at each corner."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    e_out = np.roll(tri, -1, axis=1) - tri
    e_in = np.roll(tri, 1, axis=1) - tri
    return np.arctan2(np.linalg.norm(np.cross(e_out, e_in), axis=2), np.einsum("fik,fik->fi", e_out, e_in))


def angle_weighted_normals(vertices: np.ndarray, faces: np.ndarray, face_normals: np.ndarray,
                           groups: np.ndarray | None = None, n_groups: int | None = None) -> np.ndarray:
    """Angle-weighted vertex pseudo-normals, normalised: the sum over the corners of each group of
    corner angle times face normal. ``groups`` (3F,) labels corners (default: their mesh vertex,
    giving (V, 3)); the exact reference groups corners by vertex fan."""
    F = np.asarray(faces, dtype=np.int64)
    if groups is None:
        groups, n_groups = F.reshape(-1), len(vertices)
    contrib = (corner_angles(vertices, F)[:, :, None] * np.asarray(face_normals)[:, None, :]).reshape(-1, 3)
    out = np.stack([np.bincount(groups, contrib[:, k], minlength=n_groups or 0) for k in range(3)], axis=1)
    return _unit_rows(out)


# ---------------------------------------------------------------------------------------------
# inside / outside
# ---------------------------------------------------------------------------------------------

def winding_numbers(points: np.ndarray, triangles: np.ndarray, chunk: int = 2_000_000) -> np.ndarray:
    """Generalised winding number of each point with respect to oriented triangles (M,3,3).

    Sum of signed solid angles (Van Oosterom & Strackee) over 4 pi; vectorised
    over (point, triangle) pairs in bounded chunks.
    """
    points = np.asarray(points, dtype=np.float64)
    out = np.zeros(len(points))
    if len(points) == 0 or len(triangles) == 0:
        return out
    step = max(1, chunk // len(triangles))
    for s in range(0, len(points), step):
        p = points[s:s + step, None, None, :]
        r = triangles[None, :, :, :] - p  # (n, M, 3, 3)
        a, b, c = r[..., 0, :], r[..., 1, :], r[..., 2, :]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        num = np.einsum("...i,...i", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("...i,...i", a, b) * lc + np.einsum("...i,...i", a, c) * lb \
            + np.einsum("...i,...i", b, c) * la
        out[s:s + step] = (2.0 * np.arctan2(num, den)).sum(axis=1) / (4.0 * np.pi)
    return out


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of an oriented closed mesh (about its vertex centroid, to keep round-off small):
    positive when the normals point out of the enclosed region (an obstacle), negative for a container."""
    V = np.asarray(vertices, dtype=np.float64)
    if len(V) == 0:
        return 0.0
    t = V[np.asarray(faces, dtype=np.int64)] - V.mean(axis=0)
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


# ---------------------------------------------------------------------------------------------
# the edge tables' cross-section frame
# ---------------------------------------------------------------------------------------------

def wedge_coords(beta: np.ndarray, d1: np.ndarray, d2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cross-section position (a, b) of a particle relative to a wedge edge, from its plane distances.

    a is along the bisector of the two fluid normals (positive towards the
    fluid), b across it, so that ``d1 = sin(beta/2) a + cos(beta/2) b`` and
    ``d2 = sin(beta/2) a - cos(beta/2) b`` (the normals make angle pi - beta).
    """
    half = 0.5 * np.asarray(beta, dtype=np.float64)
    sa = np.maximum(np.sin(half), 1e-300)
    cb = np.maximum(np.cos(half), 1e-300)
    return (d1 + d2) / (2.0 * sa), (d1 - d2) / (2.0 * cb)


def wedge_distances(beta: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`wedge_coords`: the two signed plane distances (d1, d2)."""
    half = 0.5 * np.asarray(beta, dtype=np.float64)
    s, c = np.sin(half), np.cos(half)
    return s * a + c * b, s * a - c * b
