"""Facets, shared edges, shared vertices and the support-radius warnings of a clean mesh (docs/method.md §2, §5).

Input is an oriented mesh from ``sphprep.prep.mesh`` (face normals into the fluid)
and its half-edge topology; everything is vectorised over faces and edges.

- A facet is a maximal edge-connected set of faces whose neighbouring normals
  differ by at most the coplanar tolerance; its normal is the area-weighted mean
  of its face normals and its point the area-weighted centroid.  A face tilted
  more than the tolerance from its facet's normal (drift along a gently curved
  surface) is cut loose into its own facet.
- A shared edge is a maximal run of mesh edges between the same two facets,
  connected through vertices where only those two facets meet.  Runs end at
  shared vertices and at open vertices, so two facets meeting twice give two
  runs.  ``edge_facets`` is sorted (i < j) and ``edge_points[e, 0] -> [e, 1]``
  runs the way facet i's faces traverse it (facet i lies on its left seen from
  n_i); then the edge is convex exactly when ``t . (n_i x n_j) > 0``.
- A shared vertex is a closed-fan mesh vertex where three or more facet sectors
  meet.  Its facets f_k and edges e_k are in counter-clockwise order about the
  fluid normals: facet f_k lies between e_k and e_{k+1} and is swept by rotating
  the ray of e_k to the ray of e_{k+1} counter-clockwise about n_{f_k}.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from sphprep.prep.mesh import Topology, format_point

#: Default coplanar tolerance (degrees) between neighbouring face normals of a facet.
#: Measured on ../shared/meshes: round-off in flat regions (float32 STL, 6-digit OBJ text)
#: tilts neighbouring faces by up to ~5e-3 deg (angle_block.STL, capsule.obj), with no
#: genuine fold between 1e-2 and 0.07 deg in the CAD meshes; at 1e-4 deg angle_block keeps 205
#: spurious near-flat edges and the convex capsule 1944 spurious "concave" ones.  A 1.3M-face
#: sphere (0.2 deg between neighbours) never merges.
DEFAULT_COPLANAR_TOL_DEG = 1e-2

VERTEX_TYPE_NAMES = ("concave", "convex", "saddle")


@dataclass
class Features:
    """Facets, shared edges and shared vertices; names and shapes as in docs/architecture.md."""

    face_normals: np.ndarray
    face_area: np.ndarray
    face_facet: np.ndarray
    facet_normal: np.ndarray
    facet_point: np.ndarray
    facet_area: np.ndarray
    facet_offset: np.ndarray
    edge_facets: np.ndarray
    edge_points: np.ndarray
    edge_vertices: np.ndarray
    edge_beta: np.ndarray
    edge_theta_deg: np.ndarray
    edge_convex: np.ndarray
    vertex_index: np.ndarray
    vertex_position: np.ndarray
    vertex_type: np.ndarray
    vertex_offsets: np.ndarray
    vertex_facets: np.ndarray
    vertex_edges: np.ndarray
    mesh_edge_shared: np.ndarray  # (E_mesh,) shared-edge id of each mesh edge, -1 if none
    warnings: list


def _next(h):
    return 3 * (h // 3) + (h + 1) % 3


def _prev(h):
    return 3 * (h // 3) + (h + 2) % 3


def face_normals_and_areas(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (right-hand rule over the face's vertex order) and areas of the faces."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    return cross / norm[:, None], 0.5 * norm


def _angle_between(a, b):
    # atan2 form: accurate for tiny and for near-pi angles, unlike arccos of the dot product.
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("...i,...i", a, b))


def find_features(vertices: np.ndarray, faces: np.ndarray, topo: Topology,
                  coplanar_tol_deg: float = DEFAULT_COPLANAR_TOL_DEG, length_tol: float = 0.0) -> Features:
    """Facets, shared edges and shared vertices of an oriented mesh (see the module docstring).

    ``length_tol`` (world units, typically the weld tolerance) only sets when a
    shared edge counts as bent (a warning); nothing is changed by it.
    """
    n_faces, n_vertices = len(faces), len(vertices)
    normals, area = face_normals_and_areas(vertices, faces)
    warnings: list[str] = []

    # ---- facets: connected components of the "coplanar neighbour" graph
    pairs = topo.interior
    f1, f2 = pairs[:, 0] // 3, pairs[:, 1] // 3
    tol = np.deg2rad(coplanar_tol_deg)
    join = _angle_between(normals[f1], normals[f2]) <= tol
    # Neighbour-to-neighbour merging can drift along a gently curved surface.  A facet with a face
    # tilted more than the tolerance from its mean normal is bisected across the direction of its
    # worst tilt (faces on either side of the mean part company), until every facet is flat.
    for _ in range(16):
        face_facet, facet_normal = _facets(f1[join], f2[join], n_faces, normals, area)
        tilt = normals - facet_normal[face_facet]
        off = _angle_between(normals, facet_normal[face_facet])
        tilted = off > tol * (1 + 1e-9) + 1e-15
        if not tilted.any():
            break
        order = np.lexsort((off, face_facet))
        last = order[np.r_[face_facet[order][1:] != face_facet[order][:-1], True]]  # worst face per facet
        worst_dir = np.zeros((len(facet_normal), 3))
        worst_dir[face_facet[last]] = tilt[last]
        drifting = np.zeros(len(facet_normal), dtype=bool)
        drifting[face_facet[tilted]] = True
        side = np.einsum("ij,ij->i", tilt, worst_dir[face_facet]) > 0
        cut = join & drifting[face_facet[f1]] & (side[f1] != side[f2])
        if not cut.any():
            break
        join &= ~cut
    else:
        face_facet, facet_normal = _facets(f1[join], f2[join], n_faces, normals, area)
    n_facets = len(facet_normal)
    off_angle = _angle_between(normals, facet_normal[face_facet])
    drift = off_angle > tol * (1 + 1e-9) + 1e-15
    if drift.any():
        worst = int(np.argmax(off_angle))
        warnings.append(
            f"non-flat facets: {len(np.unique(face_facet[drift]))} facets contain faces tilted more than the coplanar "
            f"tolerance from the facet plane (worst {np.rad2deg(off_angle[worst]):.3g} deg, facet {face_facet[worst]})")
    centroid = vertices[faces].mean(axis=1)
    facet_area = np.bincount(face_facet, weights=area, minlength=n_facets)
    facet_point = np.stack([np.bincount(face_facet, weights=area * centroid[:, k], minlength=n_facets)
                            for k in range(3)], axis=1) / facet_area[:, None]
    facet_offset = np.einsum("ij,ij->i", facet_normal, facet_point)

    # ---- shared edges
    is_open_v = np.zeros(n_vertices, dtype=bool)
    open_h = np.flatnonzero(topo.twin < 0)
    is_open_v[topo.start[open_h]] = True
    is_open_v[topo.end[open_h]] = True
    pf1, pf2 = face_facet[f1], face_facet[f2]
    feat = np.flatnonzero(pf1 != pf2)
    fh1, fh2 = pairs[feat, 0], pairs[feat, 1]
    # the half-edge on the side of the lower facet id gives the run direction
    lo_side = np.where(pf1[feat] < pf2[feat], fh1, fh2)
    fi = np.minimum(pf1[feat], pf2[feat])
    fj = np.maximum(pf1[feat], pf2[feat])
    fa, fb = topo.start[lo_side], topo.end[lo_side]
    n_feat = len(feat)
    inc_v = np.concatenate([fa, fb])  # (vertex, feature-edge) incidences
    inc_e = np.concatenate([np.arange(n_feat), np.arange(n_feat)])
    feat_count = np.bincount(inc_v, minlength=n_vertices)
    shared_v = (feat_count >= 3) & ~is_open_v
    split = shared_v | is_open_v
    run, is_end = _runs(inc_v, inc_e, feat_count, split, n_feat, fi, fj)
    # A run with no end point would be a closed loop (two facets cannot meet along a closed straight
    # line, so only tolerance drift makes one): cut it at every vertex, i.e. one run per mesh edge.
    n_edges = int(run.max()) + 1 if n_feat else 0
    loops = np.flatnonzero(np.bincount(run[inc_e[is_end]], minlength=n_edges) == 0)
    if len(loops):
        split[inc_v[np.isin(run[inc_e], loops)]] = True
        run, is_end = _runs(inc_v, inc_e, feat_count, split, n_feat, fi, fj)
        n_edges = int(run.max()) + 1
        warnings.append(f"looped shared edges: {len(loops)} closed loops of edges between two facets were cut "
                        "into single mesh edges; their facets are not planar (lower --coplanar-tol)")
    end_run, end_vertex = run[inc_e[is_end]], inc_v[is_end]
    # every run has exactly two end points; sort them along the run's direction
    order = np.argsort(end_run, kind="stable")
    end_run, end_vertex = end_run[order], end_vertex[order]
    if n_edges and (len(end_run) != 2 * n_edges or np.any(np.bincount(end_run, minlength=n_edges) != 2)):
        raise RuntimeError("internal error: a shared-edge run does not have two end points")
    ev = end_vertex.reshape(n_edges, 2)
    direction = np.stack([np.bincount(run, weights=vertices[fb, k] - vertices[fa, k], minlength=n_edges)
                          for k in range(3)], axis=1)
    proj = np.einsum("eij,ej->ei", vertices[ev], direction)
    ev = np.where((proj[:, 0] <= proj[:, 1])[:, None], ev, ev[:, ::-1])
    edge_points = vertices[ev]
    edge_facets = np.zeros((n_edges, 2), dtype=np.int64)
    edge_facets[run, 0] = fi
    edge_facets[run, 1] = fj
    ni, nj = facet_normal[edge_facets[:, 0]], facet_normal[edge_facets[:, 1]]
    seg = edge_points[:, 1] - edge_points[:, 0]
    seg_len = np.linalg.norm(seg, axis=1)
    t = seg / seg_len[:, None]
    phi = _angle_between(ni, nj)
    edge_convex = np.einsum("ij,ij->i", t, np.cross(ni, nj)) > 0
    edge_beta = np.pi - phi
    edge_theta_deg = np.rad2deg(np.where(edge_convex, np.pi + phi, np.pi - phi))
    # straightness: distance of every run vertex from its chord
    rel = vertices[inc_v] - edge_points[run[inc_e], 0]
    off = np.linalg.norm(rel - np.einsum("ij,ij->i", rel, t[run[inc_e]])[:, None] * t[run[inc_e]], axis=1)
    allowed = length_tol + seg_len[run[inc_e]] * np.sin(tol) + 1e-12 * seg_len[run[inc_e]]
    bent = off > allowed
    if bent.any():
        worst = int(np.argmax(off - allowed))
        e_worst = run[inc_e[worst]]
        warnings.append(
            f"bent shared edges: {len(np.unique(run[inc_e[bent]]))} shared edges are not straight (worst: a vertex "
            f"{off[worst]:.3g} off the chord of edge {e_worst}, fluid angle {edge_theta_deg[e_worst]:.4g} deg); "
            "where two facets are nearly parallel their meeting line is ill-defined: a larger --coplanar-tol "
            "merges such folds")
    mesh_edge_shared = np.full(len(topo.edges), -1, dtype=np.int64)
    mesh_edge_shared[topo.edge_of[fh1]] = run

    # ---- shared vertices: walk each closed fan counter-clockwise (succ(h) = twin(prev(h)))
    vertex_index = np.flatnonzero(shared_v)
    n_shared = len(vertex_index)
    h_all = np.arange(len(topo.start))
    face_of = h_all // 3
    is_start = mesh_edge_shared[topo.edge_of] >= 0  # corner whose first ray lies on a shared edge
    cand = h_all[is_start & shared_v[topo.start]]
    # walk from the lowest run-start corner of each shared vertex
    first = np.full(n_vertices, len(h_all), dtype=np.int64)
    np.minimum.at(first, topo.start[cand], cand)
    seeds = first[vertex_index]
    pos = np.full(len(h_all), -1, dtype=np.int64)
    owner = np.full(len(h_all), -1, dtype=np.int64)
    cur = seeds.copy()
    alive = np.arange(n_shared)
    step = 0
    while len(alive):
        pos[cur] = step
        owner[cur] = alive
        cur = topo.twin[_prev(cur)]
        keep = cur != seeds[alive]
        cur, alive = cur[keep], alive[keep]
        step += 1
    corners = np.flatnonzero(is_start & (pos >= 0))
    corners = corners[np.lexsort((pos[corners], owner[corners]))]
    vertex_offsets = np.zeros(n_shared + 1, dtype=np.int64)
    vertex_offsets[1:] = np.cumsum(np.bincount(owner[corners], minlength=n_shared))
    vertex_facets = face_facet[face_of[corners]]
    vertex_edges = mesh_edge_shared[topo.edge_of[corners]]
    convex_at = edge_convex[vertex_edges].astype(np.int64)
    n_convex = np.add.reduceat(convex_at, vertex_offsets[:-1]) if n_shared else np.zeros(0, np.int64)
    valence = np.diff(vertex_offsets)
    vertex_type = np.where(n_convex == 0, 0, np.where(n_convex == valence, 1, 2)).astype(np.int8)

    return Features(
        face_normals=normals, face_area=area, face_facet=face_facet,
        facet_normal=facet_normal, facet_point=facet_point, facet_area=facet_area, facet_offset=facet_offset,
        edge_facets=edge_facets, edge_points=edge_points, edge_vertices=ev.astype(np.int64),
        edge_beta=edge_beta, edge_theta_deg=edge_theta_deg, edge_convex=edge_convex,
        vertex_index=vertex_index.astype(np.int64), vertex_position=vertices[vertex_index],
        vertex_type=vertex_type, vertex_offsets=vertex_offsets,
        vertex_facets=vertex_facets.astype(np.int64), vertex_edges=vertex_edges.astype(np.int64),
        mesh_edge_shared=mesh_edge_shared, warnings=warnings)


def _facets(a, b, n_faces, normals, area):
    """Facet label of each face (components of the graph with edges a-b) and unit area-weighted normals."""
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n_faces, n_faces))
    n_facets, label = connected_components(graph, directed=False)
    label = label.astype(np.int64)
    summed = np.stack([np.bincount(label, weights=area * normals[:, k], minlength=n_facets) for k in range(3)],
                      axis=1)
    return label, summed / np.linalg.norm(summed, axis=1)[:, None]


def _runs(inc_v, inc_e, feat_count, split, n_feat, fi, fj):
    """Label feature mesh edges by run, joining the two feature edges at every non-split vertex.

    Returns (run label per feature edge, mask over incidences that are run end points).
    """
    if n_feat == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
    join_v = (feat_count == 2) & ~split
    sel = np.flatnonzero(join_v[inc_v])
    order = sel[np.argsort(inc_v[sel], kind="stable")].reshape(-1, 2)
    e_pair = inc_e[order]
    same = (fi[e_pair[:, 0]] == fi[e_pair[:, 1]]) & (fj[e_pair[:, 0]] == fj[e_pair[:, 1]])
    joined = np.zeros(len(inc_v), dtype=bool)
    joined[order[same].reshape(-1)] = True
    e_pair = e_pair[same]
    graph = coo_matrix((np.ones(len(e_pair)), (e_pair[:, 0], e_pair[:, 1])), shape=(n_feat, n_feat))
    _, label = connected_components(graph, directed=False)
    return label.astype(np.int64), ~joined


# --------------------------------------------------------------------------- warnings at a support radius


def _size_classes(radius: np.ndarray, max_classes: int = 8) -> list[np.ndarray]:
    """Split items into classes of similar bounding radius (powers of 4), so that one huge item
    does not inflate the neighbour search radius of all the small ones."""
    if len(radius) == 0:
        return []
    r = np.maximum(radius, radius.max() * 1e-12 + 1e-300)
    level = np.floor(np.log(r / r.min()) / np.log(4.0)).astype(np.int64)
    level = np.minimum(level, max_classes - 1)
    return [np.flatnonzero(level == k) for k in np.unique(level)]


def candidate_pairs(centre_a, radius_a, centre_b, radius_b, gap: float, chunk: int = 50_000):
    """All index pairs (i, j) with |centre_a[i] - centre_b[j]| <= radius_a[i] + radius_b[j] + gap
    (a superset of the pairs of balls closer than ``gap``).  Yields (i, j, centre distance) array chunks."""
    classes_a = _size_classes(radius_a)
    classes_b = _size_classes(radius_b)
    trees_b = [(idx, cKDTree(centre_b[idx]), radius_b[idx].max()) for idx in classes_b]
    for idx_a in classes_a:
        ra = radius_a[idx_a].max()
        for s in range(0, len(idx_a), chunk):
            sub = idx_a[s:s + chunk]
            tree_a = cKDTree(centre_a[sub])
            for idx_b, tree_b, rb in trees_b:
                res = tree_a.sparse_distance_matrix(tree_b, ra + rb + gap, output_type="ndarray")
                if len(res):
                    yield sub[res["i"]], idx_b[res["j"]], res["v"]


def ray_triangle(origin, direction, v0, v1, v2):
    """Möller–Trumbore ray parameter t of each (ray, triangle) pair; inf where the ray misses."""
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = origin - v0
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        w = np.einsum("ij,ij->i", direction, q) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        eps = 1e-12
        hit = (np.abs(det) > 1e-300) & (u >= -eps) & (w >= -eps) & (u + w <= 1 + eps)
    return np.where(hit, t, np.inf)


def segment_segment_distance(p0, p1, q0, q1):
    """Distance between segments p0p1 and q0q1, vectorised over rows (clamped closest points)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-14 * a * e, np.clip((b * f - c * e) / denom, 0, 1), 0.0)
        t = (b * s + f) / e
        # t outside [0,1]: clamp it and recompute s for that end of segment q
        t_c = np.clip(t, 0, 1)
        s = np.where(t != t_c, np.clip((b * t_c - c) / a, 0, 1), s)
    t = t_c
    return np.linalg.norm(r + d1 * s[:, None] - d2 * t[:, None], axis=1)


def _facet_adjacency(faces, face_facet, n_facets, n_vertices):
    """Sparse boolean matrix: facets that share at least one mesh vertex."""
    inc = csr_matrix((np.ones(faces.size), (np.repeat(face_facet, 3), faces.reshape(-1))),
                     shape=(n_facets, n_vertices))
    inc.data[:] = 1.0
    return (inc @ inc.T).tocsr()


def _lookup(matrix, rows, cols):
    """matrix[rows, cols] != 0 for CSR ``matrix``, vectorised over the pairs."""
    if len(rows) == 0:
        return np.zeros(0, dtype=bool)
    return np.asarray(matrix[rows, cols]).reshape(-1) != 0


def thin_walls(vertices, faces, face_normals, face_facet, n_facets, h, chunk: int = 50_000):
    """Where another, non-adjacent sheet of the surface lies less than h behind a facet.

    From sample points on every face (centroids of pieces of radius at most h/4,
    made by longest-edge bisection, at most 64 per face) a ray is cast along -n
    (into the solid); the first face it leaves the solid through (its fluid
    normal along the ray) at distance t < h counts when that face's facet shares
    no vertex with the start facet (adjacent facets are handled by shared edges
    and vertex terms).  Returns (thickness per facet (P,), inf where none; the
    sample point of the thinnest wall of each facet (P,3)).
    """
    tri = vertices[faces]
    sample_tri, src = bisect_triangles(tri, 0.25 * h, max_depth=6)
    pts = sample_tri.mean(axis=1)
    direction = -face_normals[src]
    # The index holds pieces of the faces (radius <= h/4) rather than whole faces, so that a long
    # sliver is only a candidate for the rays that pass near it.
    piece_tri, piece_face = bisect_triangles(tri, 0.25 * h, max_depth=10)
    piece_centre = piece_tri.mean(axis=1)
    piece_radius = np.max(np.linalg.norm(piece_tri - piece_centre[:, None, :], axis=2), axis=1)
    face_offset = np.einsum("ij,ij->i", face_normals, tri[:, 0])
    best = np.full(len(pts), np.inf)
    adjacency = _facet_adjacency(faces, face_facet, n_facets, len(vertices))
    for qi, pj in _ray_candidates(pts, direction, h, piece_centre, piece_radius, chunk):
        fj = piece_face[pj]
        # cheap cull first: the ray must cross face fj's plane from its solid side (behind it) to its
        # fluid side within (0, h); then drop the start facet itself
        nf = face_normals[fj]
        s0 = np.einsum("ij,ij->i", nf, pts[qi]) - face_offset[fj]
        rate = np.einsum("ij,ij->i", nf, direction[qi])
        keep = (s0 < 0) & (s0 + h * rate > 0)
        qi, fj = qi[keep], fj[keep]
        keep = face_facet[fj] != face_facet[src[qi]]
        qi, fj = qi[keep], fj[keep]
        t = ray_triangle(pts[qi], direction[qi], tri[fj, 0], tri[fj, 1], tri[fj, 2])
        ok = (t > 1e-9 * h) & (t < h)
        qi, fj, t = qi[ok], fj[ok], t[ok]
        if len(qi) == 0:
            continue
        far = ~_lookup(adjacency, face_facet[src[qi]], face_facet[fj])
        qi, fj, t = qi[far], fj[far], t[far]
        if len(qi) == 0:
            continue
        order = np.lexsort((t, qi))
        qi, fj, t = qi[order], fj[order], t[order]
        firsts = np.r_[True, qi[1:] != qi[:-1]]
        qi, fj, t = qi[firsts], fj[firsts], t[firsts]
        better = t < best[qi]
        best[qi[better]] = t[better]
    facet_of_pt = face_facet[src]
    thickness = np.full(n_facets, np.inf)
    np.minimum.at(thickness, facet_of_pt, best)
    where = np.zeros((n_facets, 3))
    hit = np.isfinite(best)
    is_min = hit & (best == thickness[facet_of_pt])
    where[facet_of_pt[is_min]] = pts[is_min]
    return thickness, where


def _ray_candidates(origin, direction, length, centroid, radius, chunk):
    """(ray, triangle) index pairs whose bounding balls may meet the segments origin + [0, length] direction.

    Per size class of triangles the segment is cut into pieces about as long as
    the class's triangles, so that a finely tessellated surface near the start
    point is not collected whole by one ball of radius length/2.
    """
    for cls in _size_classes(radius):
        r_cls = radius[cls].max()
        tree = cKDTree(centroid[cls])
        n_pieces = int(np.clip(np.ceil(length / (2.0 * r_cls)), 1, 16))
        piece = length / n_pieces
        for s in range(0, len(origin), chunk):
            sl = slice(s, s + chunk)
            for k in range(n_pieces):
                q = cKDTree(origin[sl] + (k + 0.5) * piece * direction[sl])
                res = q.sparse_distance_matrix(tree, 0.5 * piece + r_cls, output_type="ndarray")
                if len(res):
                    yield s + res["i"], cls[res["j"]]


def bisect_triangles(tri: np.ndarray, radius: float, max_depth: int) -> tuple[np.ndarray, np.ndarray]:
    """Split triangles (N,3,3) at the midpoint of their longest edge until every piece's bounding radius
    (about its centroid) is at most ``radius``, or ``max_depth`` splits deep.

    Returns (pieces (K,3,3), index of the original triangle of each piece).  A sliver becomes a row
    of pieces along its length, a fat triangle a patch of about (size / radius)^2 pieces.
    """
    pieces = np.asarray(tri, dtype=np.float64)
    parent = np.arange(len(pieces))
    for _ in range(max_depth):
        c = pieces.mean(axis=1)
        big = np.max(np.linalg.norm(pieces - c[:, None, :], axis=2), axis=1) > radius
        if not big.any():
            break
        t, par = pieces[big], parent[big]
        # rotate each triangle so that its longest edge is (v0, v1), then cut it at that edge's midpoint
        k = np.argmax(np.linalg.norm(t - t[:, [1, 2, 0]], axis=2), axis=1)
        idx = (k[:, None] + np.arange(3)) % 3
        t = np.take_along_axis(t, idx[:, :, None], axis=1)
        m = 0.5 * (t[:, 0] + t[:, 1])
        left = np.stack([t[:, 0], m, t[:, 2]], axis=1)
        right = np.stack([m, t[:, 1], t[:, 2]], axis=1)
        pieces = np.concatenate([pieces[~big], left, right])
        parent = np.concatenate([parent[~big], par, par])
    return pieces, parent


def close_edges(edge_points, edge_vertices, h, budget: int = 5_000_000):
    """Pairs of shared edges without a common end vertex whose segments are closer than h.

    Returns (count, exact, closest distance, closest pair).  When more than
    ``budget`` pairs have midpoints within h (a finely tessellated surface) the
    pairs are not enumerated: ``count`` is then a lower bound (pairs with
    midpoints within h, less every pair that could share a vertex) and the
    closest pair is searched among each edge's 16 nearest midpoints only.
    """
    n = len(edge_points)
    if n < 2:
        return 0, True, np.inf, (-1, -1)
    mid = edge_points.mean(axis=1)
    half = 0.5 * np.linalg.norm(edge_points[:, 1] - edge_points[:, 0], axis=1)
    tree = cKDTree(mid)
    within = int(tree.count_neighbors(tree, h) - n) // 2  # unordered pairs, midpoints within h
    if within > budget:
        per_vertex = np.bincount(edge_vertices.reshape(-1)).astype(np.int64)
        count = max(0, within - int((per_vertex * (per_vertex - 1) // 2).sum()))
        _, nb = tree.query(mid, k=min(17, n))
        i = np.repeat(np.arange(n), nb.shape[1] - 1)
        j = nb[:, 1:].reshape(-1)
        pairs_iter = [(i, j, np.linalg.norm(mid[i] - mid[j], axis=1))]
        exact_count = False
    else:
        pairs_iter = candidate_pairs(mid, half, mid, half, h)
        count, exact_count = 0, True
    best, best_pair = np.inf, (-1, -1)
    for i, j, v in pairs_iter:
        keep = i < j if exact_count else i != j
        i, j, v = i[keep], j[keep], v[keep]
        ev_i, ev_j = edge_vertices[i], edge_vertices[j]
        common = (ev_i[:, :1] == ev_j).any(axis=1) | (ev_i[:, 1:] == ev_j).any(axis=1)
        i, j, v = i[~common], j[~common], v[~common]
        if len(i) == 0:
            continue
        # Segments are no farther apart than their midpoints and no closer than that distance less
        # both half lengths: the exact distance is needed only where that decides something.
        lower = v - half[i] - half[j]
        need = (v >= h) | (lower <= v.min())
        d = v.copy()
        d[need] = segment_segment_distance(edge_points[i[need], 0], edge_points[i[need], 1],
                                   edge_points[j[need], 0], edge_points[j[need], 1])
        close = d < h
        if exact_count:
            count += int(close.sum())
        d_exact = np.where(need & close, d, np.inf)
        k = int(np.argmin(d_exact))
        if d_exact[k] < best:
            best, best_pair = float(d_exact[k]), (int(i[k]), int(j[k]))
    return count, exact_count, best, best_pair


def support_warnings(vertices, faces, features: Features, open_edges, h: float) -> list[str]:
    """Where the runtime needs its slower exact path at support radius h, or the mesh is outside the model
    (open edges); one line each (docs/method.md §5, §7, §8).

    Rules: thin walls (see :func:`thin_walls`); shared edges closer than h that
    share no vertex; facets with area below (h/2)^2 (curved or finely
    tessellated surfaces); open edges.
    """
    out: list[str] = []
    n_facets = len(features.facet_area)
    thickness, where = thin_walls(vertices, faces, features.face_normals, features.face_facet, n_facets, h)
    thin = np.flatnonzero(np.isfinite(thickness))
    if len(thin):
        k = thin[np.argmin(thickness[thin])]
        out.append(
            f"thin walls: {len(thin)} facets have another sheet of the surface less than h = {h:g} behind them "
            f"(thinnest {thickness[k]:.4g} = {thickness[k] / h:.3g} h, facet {k} at {format_point(where[k])}); "
            "the runtime stays exact there (the sheet rule), and particles that see the second sheet from behind take "
            "its slower exact path (docs/method.md §5, §7)")
    count, exact, closest, (a, b) = close_edges(features.edge_points, features.edge_vertices, h)
    if count > 0 or (not exact and np.isfinite(closest)):
        how_many = f"{count}" if exact else f"at least {max(count, 1)} (not all enumerated)"
        found = "closest" if exact else "closest found"
        out.append(
            f"close features: {how_many} pairs of shared edges without a common vertex are closer than h = {h:g} "
            f"({found} {closest:.4g} = {closest / h:.3g} h: edges {a} and {b} near "
            f"{format_point(features.edge_points[a].mean(axis=0))}); particles that reach both stay exact through the "
            "sheet rule, or take the runtime's slower exact path with two vertices in reach or a sheet seen from "
            "behind (docs/method.md §5, §7)")
    small_limit = (0.5 * h) ** 2
    small = np.flatnonzero(features.facet_area < small_limit)
    if len(small):
        k = small[np.argmin(features.facet_area[small])]
        out.append(
            f"small facets: {len(small)} of {n_facets} facets have area below (h/2)^2 = {small_limit:.4g} "
            f"(smallest {features.facet_area[k]:.4g}, facet {k}); a curved or finely tessellated surface: many "
            "vertices inside one sphere, each with a shape of its own: generic tables have none for them, and those "
            "particles take the runtime's slower exact path (docs/method.md §7)")
    if len(open_edges):
        length = np.linalg.norm(vertices[open_edges[:, 0]] - vertices[open_edges[:, 1]], axis=1)
        k = int(np.argmax(length))
        out.append(
            f"open edges: {len(open_edges)} boundary edges (longest {length[k]:.4g} at "
            f"{format_point(vertices[open_edges[k]].mean(axis=0))}) are outside the model at any h (docs/method.md §8)")
    return out
