"""Standard benchmark scenes built in code, sized in units of the support radius h.

Owns the geometry every comparison in sphprep runs on (``sphprep bench`` and the
stress suite): each builder returns a closed ``trimesh.Trimesh`` wound with normals
pointing out of the enclosed volume, and :class:`SceneSpec` adds which side holds
the fluid.  :func:`standard_scenes` lists the standard set; :func:`prepare` turns a
spec into a :class:`sphprep.prep.scene.Scene`.  The real meshes (fandisk, bunny) are read
from ``../shared/meshes`` when present and rescaled so that their bounding-box
diagonal is ``REAL_MESH_DIAGONAL_H`` support radii, so every scene runs at one h.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from sphprep.errors import SphprepError
from sphprep.prep.scene import prepare_mesh

#: Real meshes are scaled so that their bounding-box diagonal is this many h.
REAL_MESH_DIAGONAL_H = 25.0
#: Where the real meshes live, relative to the repository (``../shared/meshes``).
DEFAULT_MESH_DIR = Path(__file__).resolve().parents[3] / "shared" / "meshes"  # sphprep/tools/ -> repo -> ..
#: Real meshes of the standard set: scene name -> file name in the mesh folder.
REAL_MESHES = {"fandisk": "fandisk.obj", "bunny": "bunny.off"}

#: Scene names of the standard set, in report order.
STANDARD_NAMES = (
    "box-container", "box-obstacle", "l-prism", "acute-prism", "pyramid-pit", "thin-plate",
    "icosphere-1", "icosphere-2", "fandisk", "bunny",
)
#: The small subset ``--quick`` runs.
QUICK_NAMES = ("box-obstacle", "l-prism", "thin-plate")


@dataclass
class SceneSpec:
    """A named benchmark geometry: a closed mesh (normals out of the enclosed volume) and its fluid side."""

    name: str
    mesh: trimesh.Trimesh
    fluid: str  # "outside" (obstacle) or "inside" (container)
    description: str
    h: float | None = None  # support radius this scene is meant for (None: the caller's h)


def _trimesh(vertices, faces) -> trimesh.Trimesh:
    mesh = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces, np.int64), process=False)
    # Every builder winds its faces by hand; a wrong winding would silently swap fluid and solid.
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise SphprepError("internal: a scene builder produced a mesh that is not closed and outward-wound")
    return mesh


def box(size=(1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    """Axis-aligned box (12 triangles), normals outward."""
    half = 0.5 * np.asarray(size, float)
    c = np.asarray(center, float)
    corners = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], float)  # x + 2y + 4z
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    faces = [(q[0], q[k], q[k + 1]) for q in quads for k in (1, 2)]
    return _trimesh(c + corners * half, faces)


def _cross2(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def triangulate_polygon(poly) -> list[tuple[int, int, int]]:
    """Triangles of a simple counter-clockwise polygon by ear clipping; of the valid ears the one
    with the largest smallest angle is cut first, so nearly collinear vertices do not end up in
    needless slivers."""
    P = np.asarray(poly, float)
    idx = list(range(len(P)))
    if len(P) < 3 or 0.5 * _cross2(P, np.roll(P, -1, 0)).sum() <= 0:
        raise SphprepError("internal: a prism polygon is not counter-clockwise")
    tris = []
    while len(idx) > 3:
        m = len(idx)
        best = None
        for k in range(m):
            i, j, l = idx[k - 1], idx[k], idx[(k + 1) % m]
            a, b, c = P[i], P[j], P[l]
            if _cross2(b - a, c - b) <= 0:
                continue  # reflex (or straight) corner: not an ear
            others = [q for q in idx if q not in (i, j, l)]
            if others:
                Q = P[others]
                s1, s2, s3 = _cross2(b - a, Q - a), _cross2(c - b, Q - b), _cross2(a - c, Q - c)
                if np.any((s1 >= 0) & (s2 >= 0) & (s3 >= 0)):
                    continue
            sides = [b - a, c - b, a - c]
            ang = []
            for u, v in ((sides[0], -sides[2]), (sides[1], -sides[0]), (sides[2], -sides[1])):
                ang.append(math.atan2(abs(float(_cross2(u, v))), float(np.dot(u, v))))
            q = min(ang)
            if best is None or q > best[0]:
                best = (q, k, (i, j, l))
        if best is None:
            raise SphprepError("internal: a prism polygon could not be triangulated (not simple?)")
        tris.append(best[2])
        idx.pop(best[1])
    tris.append(tuple(idx))
    return tris


def prism_arrays(poly, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed right prism over a simple counter-clockwise polygon (xy), z from 0 to ``length``,
    normals out of the solid; caps by ear clipping."""
    P = np.asarray(poly, float)
    n = len(P)
    V = np.vstack([np.column_stack([P, np.zeros(n)]), np.column_stack([P, np.full(n, float(length))])])
    faces = []
    for a, b, c in triangulate_polygon(P):
        faces += [(a, c, b), (a + n, b + n, c + n)]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, j + n), (i, j + n, i + n)]
    return V, np.asarray(faces, np.int64)


def prism(polygon_xy, height: float) -> trimesh.Trimesh:
    """Right prism (z from 0 to height) over a simple counter-clockwise polygon, normals outward."""
    return _trimesh(*prism_arrays(polygon_xy, height))


def l_prism(arm: float, length: float, height: float) -> trimesh.Trimesh:
    """L-shaped prism: a length x length square minus its (length-arm) x (length-arm) corner; one
    reflex (concave for outside fluid) vertical edge and two saddle vertices."""
    a, s = float(arm), float(length)
    return prism([(0, 0), (s, 0), (s, a), (a, a), (a, s), (0, s)], height)


def acute_prism(apex_deg: float, leg: float, height: float) -> trimesh.Trimesh:
    """Prism over an isosceles triangle with apex angle ``apex_deg``: as an obstacle its apex edge is a
    sharp convex wedge (wedge angle apex_deg)."""
    half = np.radians(apex_deg) / 2.0
    tri = [(0.0, 0.0), (leg * np.cos(half), -leg * np.sin(half)), (leg * np.cos(half), leg * np.sin(half))]
    return prism(tri, height)


def pyramid_pit(width: float, depth: float, pit_half_width: float, pit_depth: float) -> trimesh.Trimesh:
    """Block (width x width x depth, top at z = 0) with a square pyramidal pit in its top face:
    concave pit edges, a four-facet concave apex, convex rim and outer edges."""
    A, D, b, p = 0.5 * float(width), float(depth), float(pit_half_width), float(pit_depth)
    if not (0 < b < A and 0 < p < D):
        raise SphprepError("pyramid pit must fit inside its block (pit_half_width < width/2, pit_depth < depth)")
    sq = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], float)  # counter-clockwise from above
    top_outer = np.column_stack([A * sq, np.zeros(4)])      # 0..3
    top_inner = np.column_stack([b * sq, np.zeros(4)])      # 4..7
    apex = np.array([[0.0, 0.0, -p]])                       # 8
    bottom = np.column_stack([A * sq, np.full(4, -D)])      # 9..12
    v = np.vstack([top_outer, top_inner, apex, bottom])
    faces = []
    for k in range(4):
        m = (k + 1) % 4
        faces += [(k, m, 4 + m), (k, 4 + m, 4 + k)]        # top annulus, +z
        faces += [(4 + k, 4 + m, 8)]                        # pit wall, facing into the pit
        faces += [(9 + k, 9 + m, m), (9 + k, m, k)]         # outer wall
    faces += [(9, 11, 10), (9, 12, 11)]                     # bottom, -z
    return _trimesh(v, faces)


def union_of_cubes(cells, side: float = 1.0) -> trimesh.Trimesh:
    """The union (manifold3d) of the axis-aligned cubes of edge ``side`` at integer grid cells
    ``cells`` ((i, j, k) each): notched bodies whose vertices are orthogonal corners and saddles."""
    boxes = [trimesh.creation.box(bounds=float(side) * np.array([c, np.add(c, 1)], float)) for c in cells]
    m = trimesh.boolean.union(boxes, engine="manifold")
    return _trimesh(m.vertices, m.faces)


def icosphere(subdivisions: int, radius: float) -> trimesh.Trimesh:
    """Geodesic sphere (trimesh's icosphere), normals outward."""
    m = trimesh.creation.icosphere(subdivisions=int(subdivisions), radius=float(radius))
    return _trimesh(m.vertices, m.faces)


def load_real_mesh(path: str | Path, h: float = 1.0, diagonal_h: float = REAL_MESH_DIAGONAL_H) -> trimesh.Trimesh:
    """Read a closed mesh file and scale it (about its bounding-box centre) so that its bounding-box
    diagonal is ``diagonal_h * h``."""
    path = Path(path)
    try:
        m = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise SphprepError(f"cannot read mesh {path}: {exc}") from exc
    m.merge_vertices()
    lo, hi = m.bounds
    diag = float(np.linalg.norm(hi - lo))
    if not diag > 0:
        raise SphprepError(f"mesh {path} has an empty bounding box")
    v = (np.asarray(m.vertices, float) - 0.5 * (lo + hi)) * (diagonal_h * h / diag)
    out = trimesh.Trimesh(v, np.asarray(m.faces, np.int64), process=False)
    if out.volume < 0:
        out.invert()
    return out


def build_scene(name: str, h: float = 1.0, mesh_dir: str | Path | None = None) -> SceneSpec:
    """One standard scene by name (see ``STANDARD_NAMES``), sized for support radius h.

    Raises SphprepError for an unknown name, and FileNotFoundError for a real mesh whose file is
    absent (``standard_scenes`` turns that into a skip note).
    """
    h = float(h)
    if name == "box-container":
        return SceneSpec(name, box((4 * h, 4 * h, 3 * h)), "inside", "fluid inside a 4h x 4h x 3h box: concave edges and corners")
    if name == "box-obstacle":
        return SceneSpec(name, box((3 * h, 3 * h, 3 * h)), "outside", "3h cube obstacle: convex edges and corners")
    if name == "l-prism":
        return SceneSpec(name, l_prism(2 * h, 4 * h, 3 * h), "outside",
                         "L-shaped prism obstacle (arms 2h, 4h long, 3h high): a reflex edge, saddle vertices")
    if name == "acute-prism":
        return SceneSpec(name, acute_prism(30.0, 5 * h, 3 * h), "outside",
                         "triangular prism obstacle with a 30 degree wedge edge (legs 5h, 3h high)")
    if name == "pyramid-pit":
        return SceneSpec(name, pyramid_pit(6 * h, 3 * h, 1.5 * h, 2 * h), "outside",
                         "6h x 6h x 3h block with a square pyramidal pit (3h wide, 2h deep) in its top")
    if name == "thin-plate":
        return SceneSpec(name, box((4 * h, 4 * h, h / 3)), "outside",
                         "4h x 4h plate of thickness h/3: both sheets inside one kernel support")
    if name.startswith("icosphere-"):
        sub = int(name.split("-")[1])
        return SceneSpec(name, icosphere(sub, 2 * h), "outside", f"icosphere obstacle, radius 2h, {sub} subdivision(s)")
    if name in REAL_MESHES:
        folder = Path(mesh_dir) if mesh_dir is not None else DEFAULT_MESH_DIR
        path = folder / REAL_MESHES[name]
        if not path.is_file():
            raise FileNotFoundError(str(path))
        return SceneSpec(name, load_real_mesh(path, h), "outside",
                         f"{REAL_MESHES[name]} obstacle scaled to a {REAL_MESH_DIAGONAL_H:g}h bounding-box diagonal")
    raise SphprepError(f"unknown standard scene {name!r}; choose from {', '.join(STANDARD_NAMES)}")


def standard_scenes(h: float = 1.0, names=None, mesh_dir: str | Path | None = None
                    ) -> tuple[list[SceneSpec], list[str]]:
    """The standard scenes (all, or those in ``names``) and one note per scene skipped because its
    mesh file is absent."""
    specs, notes = [], []
    for name in (STANDARD_NAMES if names is None else names):
        try:
            specs.append(build_scene(name, h, mesh_dir))
        except FileNotFoundError as exc:
            notes.append(f"scene {name} skipped: mesh file {exc} not found")
    return specs, notes


def user_scene(path: str | Path, fluid: str = "outside", h: float | None = None) -> SceneSpec:
    """A user's mesh file as a scene, at its own scale; ``h`` defaults to its bounding-box diagonal
    over ``REAL_MESH_DIAGONAL_H``."""
    path = Path(path)
    if not path.is_file():
        raise SphprepError(f"mesh file {path} not found")
    try:
        m = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:
        raise SphprepError(f"cannot read mesh {path}: {exc}") from exc
    if len(m.faces) == 0:
        raise SphprepError(f"mesh {path} has no faces")
    if h is None:
        h = float(np.linalg.norm(np.ptp(m.vertices, axis=0))) / REAL_MESH_DIAGONAL_H
    return SceneSpec(path.stem, m, fluid, f"user mesh {path.name} (fluid {fluid}, h = {h:.4g})", float(h))


def prepare(spec: SceneSpec, h: float | None = None):
    """The spec as a prepared :class:`sphprep.prep.scene.Scene` (welded, oriented, features found)."""
    return prepare_mesh(spec.mesh, fluid=spec.fluid, h=h)
