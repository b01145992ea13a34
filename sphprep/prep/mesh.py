"""From a mesh file (or arrays) to a clean, closed, oriented triangle mesh (docs/method.md §2).

This module owns loading (any format trimesh reads), welding, removal of
degenerate and duplicate faces, the refusals (empty, non-finite, non-manifold
edges and vertices, non-orientable, open) and orientation: winding made
consistent per body, then each closed body oriented so that its face normals
point into the fluid.  Facets, shared edges and shared vertices are
``sphprep.prep.features``; the Scene that holds everything is ``sphprep.prep.scene``.

Orientation rule (documented in docs/scene-format.md): bodies may be nested.
A body contained in an even number of other bodies bounds solid on its inside
for ``fluid="outside"`` (an obstacle) and fluid on its inside for
``fluid="inside"`` (a container); each level of nesting swaps the role, so a
tank containing an obstacle, or a hollow shell, is oriented correctly.
"""
from __future__ import annotations

import hashlib
import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components
from scipy.spatial import cKDTree

from sphprep.errors import SphprepError
from sphprep.geometry import winding_numbers
from sphprep.h5io import sha256_file
from sphprep.prep.intersect import contact_groups, face_contacts, merge_bodies
from sphprep.scene_file import FLUID_SIDES

#: Default weld tolerance as a fraction of the bounding-box diagonal.  The real
#: meshes in ../shared/meshes need at least 1.3e-15 (CAD STL soups whose copies of
#: a vertex differ by round-off) and their finest genuine feature is 1.2e-5
#: (octagonal_pocket.stl); 1e-7 also covers a one-ulp float32 disagreement.
DEFAULT_WELD_TOL_REL = 1e-7
#: A face is degenerate (zero area) when its height (2 area / longest edge) is at
#: most this fraction of the bounding-box diagonal: round-off, not a length scale,
#: so genuine slivers (a 1e-9-high fan triangle) survive with usable normals.
DEGENERATE_HEIGHT_REL = 1e-12
#: Two faces sharing an edge can fold back onto each other (the surface doubles back, a 0 or 360
#: degree edge) only when their normals are within this many degrees of opposite; they do when that
#: angle is also within what moving their vertices by half the weld tolerance can produce
#: (:func:`_refuse_folds`). A wider angle is a resolved thin wedge, a knife edge or a crevice.
FOLD_TOL_DEG = 1e-2



def format_point(p) -> str:
    """A point as "(x, y, z)" with 6 significant digits, for messages."""
    return "(" + ", ".join(f"{c:.6g}" for c in np.asarray(p, dtype=np.float64)) + ")"


@dataclass
class RawMesh:
    """Triangles as read, before any cleaning, with where they came from."""

    vertices: np.ndarray  # (V,3) f8
    faces: np.ndarray  # (F,3) i8
    source_name: str
    source_sha256: str


def array_sha256(vertices: np.ndarray, faces: np.ndarray) -> str:
    """SHA-256 of in-memory input (vertices as float64, faces as int64, C order)."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    return digest.hexdigest()


def _as_arrays(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    try:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
    except (TypeError, ValueError) as exc:
        raise SphprepError(f"mesh arrays cannot be read as numbers ({exc}); pass vertices (V,3) and faces (F,3)") from None
    if v.size == 0 or f.size == 0:
        raise SphprepError("the mesh is empty (no vertices or no faces); give a mesh with at least one closed surface")
    if v.ndim != 2 or v.shape[1] != 3:
        raise SphprepError(f"vertices must have shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise SphprepError(f"faces must be triangles of shape (F, 3), got {f.shape}; triangulate the mesh first")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise SphprepError("faces must hold integer vertex indices")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise SphprepError(f"faces index vertices outside 0..{len(v) - 1}; the face list does not match the vertex list")
    return v, f


def load_mesh(source) -> RawMesh:
    """Read triangles from a path (any format trimesh reads), a ``trimesh.Trimesh`` or a (vertices, faces) pair.

    A file holding several solids or a scene graph is flattened into one mesh
    (transforms applied).  Nothing is cleaned or merged here.
    """
    if isinstance(source, trimesh.Trimesh):
        v, f = _as_arrays(source.vertices, source.faces)
        return RawMesh(v, f, "<trimesh.Trimesh>", array_sha256(v, f))
    if isinstance(source, tuple) and len(source) == 2:
        v, f = _as_arrays(*source)
        return RawMesh(v, f, "<arrays>", array_sha256(v, f))
    if not isinstance(source, (str, os.PathLike)):
        raise SphprepError(f"cannot prepare a mesh from {type(source).__name__}; give a file path, a trimesh.Trimesh or (vertices, faces)")
    path = Path(source)
    if not path.exists():
        raise SphprepError(f"{path} does not exist")
    if not path.is_file():
        raise SphprepError(f"{path} is not a file")
    try:
        if path.suffix.lower() == ".obj":
            loaded = _load_obj(path)
        else:
            loaded = trimesh.load(str(path), force="mesh", process=False)
    except SphprepError:
        raise
    except Exception as exc:  # trimesh raises many types for unreadable input
        reason = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        if isinstance(exc, ImportError):  # trimesh falls back to guessing a text encoding of bytes that parse as nothing
            reason = f"not a valid {path.suffix.lstrip('.').upper() or 'mesh'} file: neither its binary nor its text form parses"
        raise SphprepError(f"cannot read {path} as a mesh ({reason}); give a valid OBJ, STL, PLY, OFF, GLB or other trimesh format") from None
    faces = getattr(loaded, "faces", None)
    if not isinstance(loaded, trimesh.Trimesh) or faces is None or len(faces) == 0:
        raise SphprepError(f"{path} holds no triangles (empty mesh or point cloud); give a mesh with closed surfaces")
    v, f = _as_arrays(loaded.vertices, loaded.faces)
    return RawMesh(v, f, path.name, sha256_file(path))


def _load_obj(path: Path):
    """An OBJ file through trimesh, after the checks trimesh does not make.

    OBJ is text: a file that is not UTF-8 (a Latin-1 comment) is read as Latin-1, where every byte
    is a character. Face indices are 1-based (negative ones count back from the end); a 0 is
    invalid OBJ (0-based export) and would silently index another vertex, so it is refused.
    """
    data = path.read_bytes()
    if b"\0" in data:
        raise SphprepError(f"cannot read {path} as a mesh (it holds NUL bytes, so it is not an OBJ text file); "
                           "give a valid OBJ, STL, PLY, OFF, GLB or other trimesh format")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    for number, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if parts and parts[0] in ("f", "l") and any(p.split("/")[0] == "0" for p in parts[1:]):
            raise SphprepError(f"{path} line {number}: face index 0 (OBJ indices start at 1; this file looks "
                               "0-based); export it with 1-based indices")
    resolver = trimesh.resolvers.FilePathResolver(str(path.parent))
    return trimesh.load(io.StringIO(text), file_type="obj", force="mesh", process=False, resolver=resolver)


# --------------------------------------------------------------------------- topology


@dataclass
class Topology:
    """Edges of a triangle mesh in half-edge form.

    Half-edge ``h = 3 f + k`` runs from ``faces[f, k]`` to ``faces[f, (k+1) % 3]``;
    it is also the face corner at its start vertex.
    """

    start: np.ndarray  # (3F,) start vertex of each half-edge
    end: np.ndarray  # (3F,) end vertex
    edge_of: np.ndarray  # (3F,) undirected edge id of each half-edge
    edges: np.ndarray  # (E,2) vertex pairs, sorted within the pair
    edge_faces: np.ndarray  # (E,) number of faces using each edge
    twin: np.ndarray  # (3F,) the other half-edge of a two-face edge, -1 otherwise

    @property
    def interior(self) -> np.ndarray:
        """(M,2) half-edge pairs of the edges shared by exactly two faces."""
        h = np.flatnonzero(self.twin >= 0)
        h = h[h < self.twin[h]]
        return np.stack([h, self.twin[h]], axis=1)


def edge_topology(faces: np.ndarray, n_vertices: int) -> Topology:
    """Half-edge topology of ``faces`` (vectorised; no loop over faces)."""
    faces = np.asarray(faces, dtype=np.int64)
    start = faces.reshape(-1)
    end = faces[:, [1, 2, 0]].reshape(-1)
    lo, hi = np.minimum(start, end), np.maximum(start, end)
    key = lo * np.int64(n_vertices) + hi
    order = np.argsort(key, kind="stable")  # one sort serves edge ids, counts and twins
    sk = key[order]
    new_edge = np.ones(len(sk), dtype=bool)
    new_edge[1:] = sk[1:] != sk[:-1]
    first = np.flatnonzero(new_edge)
    counts = np.diff(np.append(first, len(sk)))
    edge_of = np.empty(len(sk), dtype=np.int64)
    edge_of[order] = np.cumsum(new_edge) - 1
    uniq = sk[first]
    edges = np.stack([uniq // n_vertices, uniq % n_vertices], axis=1)
    twin = np.full(len(start), -1, dtype=np.int64)
    pair = np.flatnonzero(counts == 2)
    a, b = order[first[pair]], order[first[pair] + 1]
    twin[a], twin[b] = b, a
    return Topology(start, end, edge_of, edges, counts, twin)


# --------------------------------------------------------------------------- cleaning


def weld_vertices(vertices: np.ndarray, tol: float) -> np.ndarray:
    """Map each vertex to the representative of its cluster (points chained within ``tol``).

    Exact duplicates are merged by sorting, the rest through a k-d tree; the
    representative is the lowest-indexed vertex, so coordinates are never averaged.
    Returns ``rep`` (V,) with ``rep[i] <= i``.
    """
    n = len(vertices)
    order = np.lexsort(vertices.T[::-1])
    sv = vertices[order]
    new_group = np.ones(n, dtype=bool)
    new_group[1:] = np.any(sv[1:] != sv[:-1], axis=1)
    group = np.cumsum(new_group) - 1
    group_of = np.empty(n, dtype=np.int64)
    group_of[order] = group
    n_groups = int(group[-1]) + 1
    first = np.full(n_groups, n, dtype=np.int64)
    np.minimum.at(first, group_of, np.arange(n))
    if tol > 0 and n_groups > 1:
        pts = vertices[first]
        pairs = cKDTree(pts).query_pairs(tol, output_type="ndarray")
        if len(pairs):
            graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n_groups, n_groups))
            _, cluster = connected_components(graph, directed=False)
            rep_of_cluster = np.full(cluster.max() + 1, n, dtype=np.int64)
            np.minimum.at(rep_of_cluster, cluster, first)
            first = rep_of_cluster[cluster]
    return first[group_of]


def _compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Drop unreferenced vertices; return new arrays and how many were dropped."""
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.reshape(-1)] = True
    new_index = np.cumsum(used) - 1
    return vertices[used], new_index[faces], int(len(vertices) - used.sum())


def _face_geometry(vertices, faces):
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    return tri, cross, double_area


@dataclass
class CleanMesh:
    """A welded, cleaned, validated mesh with face normals pointing into the fluid."""

    vertices: np.ndarray  # (V,3) f8
    faces: np.ndarray  # (F,3) i8, oriented
    topology: Topology
    face_body: np.ndarray  # (F,) i8
    n_bodies: int
    body_closed: np.ndarray  # (B,) bool
    body_depth: np.ndarray  # (B,) i8 nesting depth (closed bodies containing it)
    open_edges: np.ndarray  # (K,2) i8
    fluid: str
    tolerances: dict
    stats: dict
    warnings: list = field(default_factory=list)


def _refuse_nonfinite(v: np.ndarray) -> None:
    bad = ~np.all(np.isfinite(v), axis=1)
    if bad.any():
        raise SphprepError(
            f"{int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex {int(np.flatnonzero(bad)[0])}); "
            "fix or remove them in the mesh")


def _fans_per_vertex(topo: Topology, n_vertices: int) -> np.ndarray:
    """Number of edge-connected face fans around each vertex (1 for a manifold vertex)."""
    n_half = len(topo.start)
    pairs = topo.interior
    h1, h2 = pairs[:, 0], pairs[:, 1]
    nxt = lambda h: 3 * (h // 3) + (h + 1) % 3  # noqa: E731
    # Corner of a face at a vertex = the half-edge starting there.  For the two faces
    # of an interior edge (a, b), link their corners at a and their corners at b.
    same_dir = topo.start[h1] == topo.start[h2]
    a1, b1 = h1, nxt(h1)
    a2 = np.where(same_dir, h2, nxt(h2))
    b2 = np.where(same_dir, nxt(h2), h2)
    rows = np.concatenate([a1, b1])
    cols = np.concatenate([a2, b2])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_half, n_half))
    n_comp, comp = connected_components(graph, directed=False)
    # corners are only ever linked at the same vertex, so each component (fan) has one vertex
    fan_vertex = np.empty(n_comp, dtype=np.int64)
    fan_vertex[comp] = topo.start
    return np.bincount(fan_vertex, minlength=n_vertices)


def _winding_flips(topo: Topology, n_faces: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Which faces to reverse so that every body is consistently wound.

    Returns (flip (F,) bool, body label per face (F,), number of bodies).
    A spanning forest (breadth-first from one face per body) fixes the relative
    orientation; the parity along each tree path is accumulated by pointer
    jumping, so there is no loop over faces.
    """
    pairs = topo.interior
    f1, f2 = pairs[:, 0] // 3, pairs[:, 1] // 3
    inconsistent = topo.start[pairs[:, 0]] == topo.start[pairs[:, 1]]
    graph = coo_matrix((np.ones(len(f1)), (f1, f2)), shape=(n_faces, n_faces))
    n_bodies, body = connected_components(graph, directed=False)
    root = n_faces
    seeds = np.unique(body, return_index=True)[1]
    rows = np.concatenate([f1, np.full(len(seeds), root)])
    cols = np.concatenate([f2, seeds])
    forest = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_faces + 1, n_faces + 1)).tocsr()
    _, pred = breadth_first_order(forest, root, directed=False, return_predecessors=True)
    pred = pred.astype(np.int64)
    pred[root] = root
    # Parity of each tree edge (pred[f], f): 1 when the two faces are wound inconsistently.
    n = n_faces + 1
    keys = np.concatenate([np.minimum(f1, f2) * n + np.maximum(f1, f2)])
    order = np.argsort(keys)
    keys, inc = keys[order], inconsistent[order]
    child = np.arange(n_faces)
    parent = pred[:n_faces]
    acc = np.zeros(n, dtype=bool)
    real = parent != root
    k = np.minimum(parent[real], child[real]) * n + np.maximum(parent[real], child[real])
    acc[child[real]] = inc[np.searchsorted(keys, k)]
    anc = pred.copy()
    while np.any(anc != root):
        acc = acc ^ acc[anc]
        anc = anc[anc]
    return acc[:n_faces], body.astype(np.int64), int(n_bodies)


def _signed_volumes(vertices, faces, body, n_bodies):
    tri = vertices[faces]
    # Volumes about each body's own centroid keep round-off small for bodies far from the origin.
    centre = np.zeros((n_bodies, 3))
    counts = np.bincount(body, minlength=n_bodies).astype(np.float64)
    for k in range(3):
        centre[:, k] = np.bincount(body, weights=tri[:, :, k].mean(axis=1), minlength=n_bodies) / counts
    t = tri - centre[body][:, None, :]
    six_v = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2]))
    return np.bincount(body, weights=six_v, minlength=n_bodies) / 6.0


def _nesting_depth(vertices, faces, body, n_bodies, body_closed, double_area):
    """How many other closed bodies contain each body (tested at its largest face's centroid)."""
    depth = np.zeros(n_bodies, dtype=np.int64)
    if n_bodies < 2:
        return depth
    big = np.full(n_bodies, -1, dtype=np.int64)
    order = np.lexsort((double_area, body))  # last face of each body in this order is its largest
    last = np.flatnonzero(np.r_[body[order][1:] != body[order][:-1], True])
    big[body[order][last]] = order[last]
    probe = vertices[faces[big]].mean(axis=1)
    tri_all = vertices[faces]
    lo = np.full((n_bodies, 3), np.inf)
    hi = np.full((n_bodies, 3), -np.inf)
    for k in range(3):
        np.minimum.at(lo[:, k], body, tri_all[:, :, k].min(axis=1))
        np.maximum.at(hi[:, k], body, tri_all[:, :, k].max(axis=1))
    by_body = np.argsort(body, kind="stable")
    bounds = np.searchsorted(body[by_body], np.arange(n_bodies + 1))
    for b in np.flatnonzero(body_closed):  # loop over bodies (few), vectorised over their faces
        inside_box = np.all((probe >= lo[b]) & (probe <= hi[b]), axis=1)
        inside_box[b] = False
        cand = np.flatnonzero(inside_box)
        if len(cand) == 0:
            continue
        tri = tri_all[by_body[bounds[b]:bounds[b + 1]]]
        w = winding_numbers(probe[cand], tri)
        depth[cand[np.abs(w) > 0.5]] += 1
    return depth


def clean_mesh(raw: RawMesh, fluid: str = "outside", weld_tol: float | None = None,
               allow_open: bool = False, union: bool = True) -> CleanMesh:
    """Weld, clean, validate and orient ``raw`` so that face normals point into the fluid.

    Raises SphprepError for anything that cannot be a closed boundary (see the
    module docstring); with ``allow_open`` an open mesh is kept and its
    boundary edges are recorded and warned about. Closed bodies that overlap or touch are
    replaced by the boundary of their union (``union=True``, reported as ``merged_bodies``
    in the stats) or refused (``union=False``).
    """
    if fluid not in FLUID_SIDES:
        raise SphprepError(f"fluid must be 'outside' (an obstacle) or 'inside' (a container), not {fluid!r}")
    v, f = raw.vertices, raw.faces
    _refuse_nonfinite(v)
    n_in_vertices, n_in_faces = len(v), len(f)
    v, f, unreferenced_in = _compact(v, f)
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    if weld_tol is None:
        tol = DEFAULT_WELD_TOL_REL * diag
        tol_rel = DEFAULT_WELD_TOL_REL
    else:
        tol = float(weld_tol)
        if not np.isfinite(tol) or tol < 0:
            raise SphprepError(f"weld tolerance must be a finite length >= 0, got {weld_tol}")
        tol_rel = None
    height_tol = DEGENERATE_HEIGHT_REL * diag

    rep = weld_vertices(v, tol)
    f = rep[f]
    n_before_weld = len(v)
    v, f, _ = _compact(v, f)
    welded = n_before_weld - len(v)

    # Degenerate faces: a repeated vertex after welding, or height below tolerance (collinear).
    _, cross, double_area = _face_geometry(v, f)
    tri = v[f]
    longest = np.max(np.linalg.norm(tri - tri[:, [1, 2, 0]], axis=2), axis=1)
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        degenerate = repeated | ~(double_area > height_tol * longest)
    f, n_split = _split_across_caps(v, f, degenerate, degenerate & ~repeated)
    n_degenerate = int(degenerate.sum())
    if len(f) == 0:
        raise SphprepError("the mesh is empty after removing degenerate (zero-area) faces; it has no surface to use")
    # Duplicate faces (same three vertices, either winding): keep the first.
    sf = np.sort(f, axis=1)
    order = np.lexsort(sf.T[::-1])
    same = np.all(sf[order[1:]] == sf[order[:-1]], axis=1)
    keep = np.ones(len(f), dtype=bool)
    keep[order[1:][same]] = False  # lexsort is stable: the first occurrence stays
    n_duplicate = int(len(f) - keep.sum())
    f = f[keep]
    v, f, unreferenced_clean = _compact(v, f)

    topo = edge_topology(f, len(v))
    over = np.flatnonzero(topo.edge_faces > 2)
    if len(over):
        where = v[topo.edges[over[0]]].mean(axis=0)
        raise SphprepError(
            f"{len(over)} non-manifold edges (shared by more than two faces), e.g. at {format_point(where)}; "
            "bodies touch or overlap along edges there: separate them or repair the mesh")
    fans = _fans_per_vertex(topo, len(v))
    bad_v = np.flatnonzero(fans > 1)
    if len(bad_v):
        raise SphprepError(
            f"{len(bad_v)} non-manifold vertices (two sheets touching at one vertex), e.g. at {format_point(v[bad_v[0]])}; "
            "separate the touching parts or repair the mesh")

    flip, body, n_bodies = _winding_flips(topo, len(f))
    f = np.where(flip[:, None], f[:, [0, 2, 1]], f)
    topo = edge_topology(f, len(v))
    pairs = topo.interior
    clash = topo.start[pairs[:, 0]] == topo.start[pairs[:, 1]]
    if clash.any():
        where = v[topo.edges[topo.edge_of[pairs[clash][0, 0]]]].mean(axis=0)
        raise SphprepError(
            f"the surface is non-orientable (like a Moebius strip): {int(clash.sum())} edges cannot be wound "
            f"consistently, e.g. at {format_point(where)}; such a surface cannot separate fluid from solid")

    _refuse_folds(v, f, topo, max(tol, height_tol))
    contact_warning = None
    between, within = face_contacts(v, f, body, touch_tol=max(tol, 1e-12 * diag))
    if len(within):
        fa, fb = within[0]
        where = np.vstack([v[f[fa]], v[f[fb]]]).mean(axis=0)
        raise SphprepError(
            f"body {int(body[fa])} intersects itself: {len(within)} pairs of its faces cross, e.g. faces {int(fa)} and "
            f"{int(fb)} near {format_point(where)}; repair the mesh so that its surface does not cross itself")
    if len(between):
        groups = contact_groups(between, body, n_bodies)
        names = _name_groups(groups)
        where = format_point(v[f[between[0]]].reshape(-1, 3).mean(axis=0))
        open_groups = [g for g in groups if not all(_closed_body(topo, body, b) for b in g)]
        if open_groups and allow_open:  # open sheets have no inside to unite: kept as they are, with a warning
            contact_warning = (f"bodies {_name_groups(open_groups)} cross or touch and some are open, so they are kept "
                               f"as they are (e.g. near {where}); gamma is not exact there")
            groups = [g for g in groups if all(_closed_body(topo, body, b) for b in g)]
            between = between[np.isin(body[between[:, 0]], np.concatenate(groups))] if groups else between[:0]
            names = _name_groups(groups)
    if len(between):
        if not union:
            raise SphprepError(
                f"bodies {names} overlap or touch ({len(between)} pairs of faces meet, e.g. near {where}); the "
                "solid must be bounded by one surface: drop --no-union (union=True) to replace them by their union, "
                "or separate them")
        bad = [int(b) for g in groups for b in g if not _closed_body(topo, body, b)]
        if bad:
            raise SphprepError(f"bodies {names} overlap or touch (e.g. near {where}) and body {bad[0]} is open, so "
                               "their union is undefined; close it or separate the bodies")
        mv, mf = merge_bodies(v, f, body, groups, fluid)
        merged = clean_mesh(RawMesh(mv, mf, raw.source_name, raw.source_sha256), fluid=fluid,
                            weld_tol=tol, allow_open=allow_open, union=False)
        n_merged = int(sum(len(g) for g in groups))
        merged.stats.update(input_vertices=int(n_in_vertices), input_faces=int(n_in_faces),
                            merged_bodies=n_merged + int(merged.stats.get("merged_bodies", 0)))
        merged.tolerances["weld_tol_rel_diagonal"] = tol_rel
        merged.warnings.insert(0, f"{n_merged} bodies that overlap or touch ({names}) were replaced by their "
                               f"union ({len(groups)} bod{'y' if len(groups) == 1 else 'ies'}; --no-union refuses instead)")
        return merged

    open_ids = np.flatnonzero(topo.edge_faces == 1)
    open_edges = topo.edges[open_ids]
    warnings: list[str] = [contact_warning] if contact_warning else []
    if len(open_edges):
        n_holes, _, largest, centre = _holes(v, open_edges)
        where = f"{n_holes} holes, the largest ({largest} edges) around {format_point(centre)}"
        if not allow_open:
            raise SphprepError(
                f"the mesh is open: {len(open_edges)} boundary edges in {where}; close the holes, or pass "
                "--allow-open (allow_open=True) to keep them as open edges")
        warnings.append(
            f"open mesh: {len(open_edges)} boundary edges in {where}; open edges are outside the model "
            "(docs/method.md §8) and bodies with holes are oriented by their signed volume, which may be wrong")

    body_open = np.zeros(n_bodies, dtype=bool)
    if len(open_ids):
        h_open = np.flatnonzero(topo.edge_faces[topo.edge_of] == 1)
        body_open[np.unique(body[h_open // 3])] = True
    body_closed = ~body_open
    _, _, double_area = _face_geometry(v, f)
    volume = _signed_volumes(v, f, body, n_bodies)
    depth = _nesting_depth(v, f, body, n_bodies, body_closed, double_area)
    # Normals out of the bodies (positive volume) where the inside of the body is solid.
    solid_inside = (depth % 2 == 0) if fluid == "outside" else (depth % 2 == 1)
    want_sign = np.where(solid_inside, 1.0, -1.0)
    reverse = np.sign(volume) != want_sign
    if reverse.any():
        rf = reverse[body]
        f = np.where(rf[:, None], f[:, [0, 2, 1]], f)
        topo = edge_topology(f, len(v))
    flat = np.flatnonzero(np.abs(volume) <= 1e-12 * diag ** 3)
    if len(flat):
        warnings.append(f"{len(flat)} bodies enclose (almost) no volume, so their orientation is arbitrary "
                        f"(first: body {int(flat[0])})")

    stats = {
        "input_vertices": int(n_in_vertices),
        "input_faces": int(n_in_faces),
        "unreferenced_vertices": int(unreferenced_in + unreferenced_clean),
        "welded_vertices": int(welded),
        "degenerate_faces": n_degenerate,
        "duplicate_faces": n_duplicate,
        "removed_faces": n_degenerate + n_duplicate,
        "faces_split_at_caps": int(n_split),
        "bbox_diagonal": diag,
        "merged_bodies": 0,
    }
    tolerances = {
        "weld_tol": tol,
        "weld_tol_rel_diagonal": tol_rel,
        "degenerate_height_tol": height_tol,
    }
    return CleanMesh(v, f, topo, body, n_bodies, body_closed, depth, open_edges, fluid, tolerances, stats, warnings)


def _split_across_caps(v: np.ndarray, f: np.ndarray, degenerate: np.ndarray,
                       cap: np.ndarray) -> tuple[np.ndarray, int]:
    """The faces without the ``degenerate`` ones, where each cap (three distinct collinear vertices
    a, m, b, with m on the segment ab) has split the face across its long edge ab at m.

    Removing a cap alone leaves a T-junction: ab on one side, am and mb on the other, so the mesh
    reads as open. Caps are what a float32 STL makes of thin slivers far from the origin (the 7/8
    cube of ../shared moved 400 units away). Faces with a repeated vertex need nothing: their
    neighbours already share the remaining edge. Returns (faces, number of splits)."""
    kept = f[~degenerate]
    caps = np.flatnonzero(cap).tolist()
    if not caps:
        return kept, 0
    faces = kept.tolist()
    n_v = len(v)

    def key(x, y):  # an undirected edge as one integer
        return min(x, y) * n_v + max(x, y)

    # the owners of the caps' own edges only (a split makes no other edge a cap's): no Python loop
    # over the whole mesh
    owners: dict[int, set[int]] = {key(x, y): set() for c in caps
                                   for x, y in zip(f[c].tolist(), f[c][[1, 2, 0]].tolist())}

    def add(k):
        t = faces[k]
        for i in range(3):
            if (e := key(t[i], t[i - 1])) in owners:
                owners[e].add(k)

    def drop(k):
        t = faces[k]
        for i in range(3):
            owners.get(key(t[i], t[i - 1]), set()).discard(k)

    ends = np.sort(np.stack([kept, kept[:, [1, 2, 0]]], axis=2), axis=2).astype(np.int64)
    touching = np.isin(ends[..., 0] * n_v + ends[..., 1], np.fromiter(owners, np.int64)).any(axis=1)
    for k in np.flatnonzero(touching).tolist():
        add(k)
    splits = 0
    pending = caps
    while pending:  # a cap whose long edge another cap's split creates is taken on the next round
        waiting = []
        for c in pending:
            tri = v[f[c]]
            m = int(np.argmax(np.linalg.norm(tri[[1, 2, 0]] - tri[[2, 0, 1]], axis=1)))  # opposite the long edge
            a, b, mid = int(f[c][(m + 1) % 3]), int(f[c][(m + 2) % 3]), int(f[c][m])
            across = owners[key(a, b)]
            # a T-junction: ab has one face left, am and mb one each on the other side. Otherwise the
            # cap was an extra face (a dirty mesh), and removing it is all there is to do
            beside = [owners[key(a, mid)], owners[key(mid, b)]]
            if len(across) != 1 or any(len(o) != 1 or o == across for o in beside):
                waiting.append(c)
                continue
            k = next(iter(across))
            t = faces[k]
            i = next(i for i in range(3) if {t[i], t[(i + 1) % 3]} == {a, b})
            p, q, o = t[i], t[(i + 1) % 3], t[(i + 2) % 3]
            drop(k)
            faces[k] = [p, mid, o]
            faces.append([mid, q, o])
            add(k)
            add(len(faces) - 1)
            splits += 1
        if len(waiting) == len(pending):
            break  # the rest have no single face across their long edge: removed as they are
        pending = waiting
    return np.asarray(faces, dtype=f.dtype).reshape(-1, 3), splits


def _name_groups(groups: list[np.ndarray], most: int = 6) -> str:
    """"0 and 1; 2, 3, 4" with at most ``most`` bodies named per group."""
    def one(g):
        ids = [str(int(b)) for b in g[:most]] + ([f"{len(g) - most} more"] if len(g) > most else [])
        return " and ".join(ids) if len(ids) == 2 else ", ".join(ids)
    return "; ".join(one(g) for g in groups)


def _closed_body(topo: Topology, body: np.ndarray, b: int) -> bool:
    """True when body ``b`` has no boundary (one-face) edge."""
    h_open = np.flatnonzero(topo.edge_faces[topo.edge_of] == 1)
    return not np.any(body[h_open // 3] == b)


def _refuse_folds(vertices: np.ndarray, faces: np.ndarray, topo: Topology, tol: float) -> None:
    """Refuse two consistently wound faces sharing an edge that lie on top of each other: their
    normals are opposite to within what moving each vertex by tol / 2 (half the weld tolerance)
    can tilt them, about tol / 2 over each face's height from the edge. There the surface doubles
    back on itself (a 0 or 360 degree edge) and bounds no volume. A wedge whose angle is resolved
    by the coordinates (a 1e-6 rad knife 4 units long, welded to 1e-6) is kept."""
    pairs = topo.interior
    if not len(pairs):
        return
    _, cross, double_area = _face_geometry(vertices, faces)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = cross / double_area[:, None]
        fa, fb = pairs[:, 0] // 3, pairs[:, 1] // 3
        # |n_a + n_b| = 2 sin(angle / 2), with the angle measured from exactly opposite normals
        gap = np.linalg.norm(n[fa] + n[fb], axis=1)
        ends = topo.edges[topo.edge_of[pairs[:, 0]]]
        length = np.linalg.norm(vertices[ends[:, 1]] - vertices[ends[:, 0]], axis=1)
        resolved = 0.5 * tol * length * (1.0 / double_area[fa] + 1.0 / double_area[fb])
    fold = np.flatnonzero((gap < 2.0 * np.sin(np.radians(0.5 * FOLD_TOL_DEG))) & (gap <= resolved))
    if len(fold):
        a, b = ends[fold[0]]
        raise SphprepError(
            f"the surface folds back on itself at {len(fold)} edges (faces on both sides lie on top of each other, a "
            f"0 or 360 degree edge), e.g. the edge from vertex {int(a)} {format_point(vertices[a])} to vertex {int(b)} "
            f"{format_point(vertices[b])}; re-triangulate that part of the mesh")


def _holes(vertices, open_edges):
    """Boundary loops of an open mesh: (count, loop of each edge, size of the largest, its centre)."""
    nv = len(vertices)
    graph = coo_matrix((np.ones(len(open_edges)), (open_edges[:, 0], open_edges[:, 1])), shape=(nv, nv))
    _, comp = connected_components(graph, directed=False)
    loop = comp[open_edges[:, 0]]
    labels, loop, sizes = np.unique(loop, return_inverse=True, return_counts=True)
    big = int(np.argmax(sizes))
    centre = vertices[open_edges[loop == big].reshape(-1)].mean(axis=0)
    return len(labels), loop, int(sizes[big]), centre
