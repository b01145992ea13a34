"""The stress suite behind ``sphprep check``: corner cases that make a stiff SPH solver explode.

This module owns the suite's case geometry (built here in code, in units of the support radius
h), the particle sets and fine paths through each case's critical points, the pass criteria, and
the report rows. Every case is evaluated through the public runtime (:class:`sphprep.Boundary`)
with tables baked for the case's scene and with the shipped generic tables, and compared with the
exact per-triangle reference (:mod:`sphprep.exact.reference`).

Pass criteria of a row (E = the largest max error the row's tables recorded at bake, G the
largest recorded gradient error, both in units of h; R = a rounding allowance for world
coordinates far from the origin, 16 eps max|x| / h):

- *finite*: gamma and its gradient finite at every particle, path point and finite-difference
  point; *range*: gamma in [0, 1] (the runtime clamps);
- *accuracy* (exact cases): max |gamma - gamma_ref| <= ERROR_FACTOR * E + R;
- *continuity*: along paths sampled every PATH_STEP h, every step's change of gamma exceeds the
  reference's own change over the same step by at most 2 E + R (exact cases); the largest such
  excess is the row's ``max_jump`` (the continuity figure). For cases labelled
  "approximate by design" (outside the model, docs/method.md §8)
  the error e = gamma - gamma_ref must not jump: |delta e| over a step <= 2 max(|delta e| over
  the neighbouring steps) + 2 E + R, and the accuracy is reported, not gated;
- *gradient*: the runtime's gradient matches central finite differences of its own gamma
  (step FD_STEP h) to (2 G + FD_FLOOR) / h + (E + R) / (FD_STEP h): the interpolants are C1, so
  only a side switch between x - FD_STEP h and x + FD_STEP h (a particle on the surface) can add a
  value mismatch, of at most about 2 E, to the difference quotient.

A case whose evaluation raises is a failing row whose note carries the exception.
"""
from __future__ import annotations

import fnmatch
import json
import math
import time
import traceback
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

import trimesh
from scipy.spatial import cKDTree

from sphprep.bake import bake_tables
from sphprep.errors import SphprepError
from sphprep.exact.kernels import get as get_kernel
from sphprep.exact.reference import Reference
from sphprep.facade import boundary_for, default_tables
from sphprep.geometry import wedge_distances
from sphprep.prep.scene import prepare_mesh
from sphprep.runtime.boundary import path_shares
from sphprep.tools.scenes import box, l_prism, prism_arrays as prism_mesh, triangulate_polygon, union_of_cubes

#: accuracy gate: measured error <= ERROR_FACTOR x the tables' recorded max error (+ rounding)
ERROR_FACTOR = 3.0
#: continuity paths are sampled every PATH_STEP h
PATH_STEP = 1e-3
#: central finite-difference step, units of h
FD_STEP = 1e-3
#: absolute slack of the finite-difference comparison, units of 1/h (FD truncation is ~1e-6 here)
FD_FLOOR = 1e-3
#: the two table scopes a case is run with
SCOPES = ("scene", "generic")

_EPS = np.finfo(np.float64).eps


# ---------------------------------------------------------------------------------------------
# geometry helpers (units of h unless said otherwise)
# ---------------------------------------------------------------------------------------------

def hull_mesh(points) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of ``points`` as a closed mesh with outward normals."""
    m = trimesh.convex.convex_hull(np.asarray(points, float))
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def box_corners(size, center=(0.0, 0.0, 0.0)) -> np.ndarray:
    half = 0.5 * np.asarray(size, float)
    s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return np.asarray(center, float) + s * half


def box_mesh(size, center=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box (12 triangles), normals outward (the standard scenes' builder)."""
    m = box(tuple(float(s) for s in size), tuple(float(c) for c in center))
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def pyramid_mesh(n_sides: int, base_radius: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Right pyramid over a regular n-gon (base at z = 0, apex at (0, 0, height))."""
    t = 2 * np.pi * np.arange(n_sides) / n_sides
    base = np.column_stack([base_radius * np.cos(t), base_radius * np.sin(t), np.zeros(n_sides)])
    return hull_mesh(np.vstack([base, [[0.0, 0.0, height]]]))


def fan_box_mesh(size, inset: float) -> tuple[np.ndarray, np.ndarray]:
    """Box whose top face is a fan around an extra vertex ``inset`` inside the middle of its front
    top edge (y = +size/2): two coplanar sliver triangles of height ``inset`` along that edge."""
    V, F = box_mesh(size)
    sx, sy, sz = 0.5 * np.asarray(size, float)
    top = [k for k, f in enumerate(F) if np.all(np.isclose(V[f, 2], sz))]
    keep = np.delete(F, top, axis=0)
    c = {key: int(np.flatnonzero(np.all(np.isclose(V, val), axis=1))[0]) for key, val in
         {"mm": (-sx, -sy, sz), "pm": (sx, -sy, sz), "pp": (sx, sy, sz), "mp": (-sx, sy, sz)}.items()}
    p = len(V)
    V = np.vstack([V, [[0.0, sy - inset, sz]]])
    ring = [c["mm"], c["pm"], c["pp"], c["mp"]]  # counter-clockwise seen from +z
    fan = [(p, ring[k], ring[(k + 1) % 4]) for k in range(4)]
    return V, np.vstack([keep, np.asarray(fan, np.int64)])


# ---------------------------------------------------------------------------------------------
# particle sets and paths
# ---------------------------------------------------------------------------------------------

#: radii (units of h) of the shells and rings around critical points: on it, rounding-close,
#: inside, at h exactly and h(1 +- 1e-12), beyond
RADII = (0.0, 1e-12, 1e-9, 1e-6, 1e-3, 0.05, 0.2, 0.4, 0.6, 0.8, 0.95, 1 - 1e-12, 1.0, 1 + 1e-12, 1.05, 1.3)


def ring_points(origin, u, v, radii, angles, offsets=(0.0,), w=None) -> np.ndarray:
    """origin + r (cos a u + sin a v) + z w for every radius, angle and offset (r = 0 once per offset)."""
    origin, u, v = (np.asarray(a, float) for a in (origin, u, v))
    w = np.cross(u, v) if w is None else np.asarray(w, float)
    r = np.asarray([x for x in radii if x > 0], float)
    a = np.asarray(angles, float)
    R, A = np.meshgrid(r, a, indexing="ij")
    disk = R.reshape(-1, 1) * (np.cos(A).reshape(-1, 1) * u + np.sin(A).reshape(-1, 1) * v)
    disk = np.vstack([np.zeros((1, 3)), disk]) if 0.0 in radii else disk
    return np.vstack([origin + disk + z * w for z in offsets])


def fibonacci_sphere(n: int) -> np.ndarray:
    """n nearly uniform unit directions."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    s = np.sqrt(1 - z * z)
    return np.column_stack([s * np.cos(phi), s * np.sin(phi), z])


def shell_points(origin, radii, directions) -> np.ndarray:
    """origin + r d for every radius and direction (r = 0 once)."""
    d = np.asarray(directions, float)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    r = np.asarray([x for x in radii if x > 0], float)
    pts = (r[:, None, None] * d[None]).reshape(-1, 3)
    if 0.0 in radii:
        pts = np.vstack([np.zeros((1, 3)), pts])
    return np.asarray(origin, float) + pts


def line(p0, p1, step: float) -> np.ndarray:
    """Points from p0 to p1 (inclusive) every ``step`` (at most)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(2, int(math.ceil(np.linalg.norm(p1 - p0) / step)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return p0 + t * (p1 - p0)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


# ---------------------------------------------------------------------------------------------
# cases
# ---------------------------------------------------------------------------------------------

@dataclass
class Case:
    """One stress case: a closed mesh (normals out of the solid), the fluid side, the particles to
    check, fine paths through its critical points, and what it is meant to show.

    ``approximate``: empty for a case the method is exact on (up to table error); else the reason
    it is outside the model (docs/method.md §5) and only the stability criteria gate it.
    ``extra_points(scene, tables, h)`` may add particles placed on the tables' own grid nodes.
    """

    name: str
    group: str
    what: str
    vertices: np.ndarray
    faces: np.ndarray
    fluid: str
    h: float
    points: np.ndarray
    paths: list = field(default_factory=list)
    approximate: str = ""
    dtype: type = np.float64
    extra_points: Callable | None = None


def _edge_case_points(h, origin, u, v, w, face_angles, narrow, offsets):
    """Rings around an edge along w at ``origin`` (cross-section axes u, v): uniform angles plus the
    face directions, their bisectors and angles just inside and outside each face."""
    phi1, phi2 = face_angles
    mid = 0.5 * (phi1 + phi2)
    special = [phi1, phi2, mid, mid + np.pi, phi1 + np.pi / 2, phi1 - np.pi / 2, phi2 + np.pi / 2, phi2 - np.pi / 2]
    gap = abs(phi2 - phi1)
    for eps in (1e-9, 1e-3, 0.25 * gap if narrow else 0.05):
        special += [phi1 + eps, phi1 - eps, phi2 + eps, phi2 - eps]
    if narrow:
        special += [mid + 0.25 * (phi2 - phi1), mid - 0.25 * (phi2 - phi1)]
    angles = np.concatenate([np.linspace(0, 2 * np.pi, 48, endpoint=False), special])
    return ring_points(origin, u, v, [r * h for r in RADII], angles, [z * h for z in offsets], w)


def _edge_paths(h, origin, u, v, face_angles):
    """Lines in the cross-section through an edge: along the bisector of its two faces, across it
    through the edge, and across it half an h to either side of the edge."""
    phi1, phi2 = face_angles
    mid = 0.5 * (phi1 + phi2)
    a = np.cos(mid) * u + np.sin(mid) * v  # bisector
    b = -np.sin(mid) * u + np.cos(mid) * v  # across
    o = np.asarray(origin, float)
    s = PATH_STEP * h
    paths = [line(o - 1.5 * h * a, o + 1.5 * h * a, s), line(o - 1.5 * h * b, o + 1.5 * h * b, s)]
    for off in (0.5, -0.5):
        c = o + off * h * a
        paths.append(line(c - 1.5 * h * b, c + 1.5 * h * b, s))
    return paths


DIHEDRAL_DELTAS = (("1e-6rad", 1e-6), ("1e-3rad", 1e-3), ("1deg", np.radians(1.0)), ("5deg", np.radians(5.0)))


def dihedral_cases(h: float) -> list[Case]:
    """Edges whose fluid opening angle is delta from 0 or from 180 degrees, concave and convex:
    a narrow crevice (concave, theta = delta), a knife edge (convex, theta = 360 - delta), a
    nearly flat valley (concave, 180 - delta) and ridge (convex, 180 + delta). Prisms 8h long,
    checked in their middle cross-section, more than 3h from every other feature."""
    out = []
    L, W = 8.0, 4.0
    ex, ey, ez = np.eye(3)
    for label, dl in DIHEDRAL_DELTAS:
        t = math.tan(0.5 * dl)
        c = 3.0
        a = c * t
        shapes = {
            # fluid in a V-notch whose bottom edge is at the origin
            "crevice": ([(-W, -3.0), (W, -3.0), (W, c), (a, c), (0.0, 0.0), (-a, c), (-W, c)],
                        (0.5 * np.pi - 0.5 * dl, 0.5 * np.pi + 0.5 * dl), True, "concave", f"fluid angle {label}"),
            # a solid wedge of angle delta with its edge at the origin
            "knife": ([(0.0, 0.0), (4.0 * math.cos(0.5 * dl), -4.0 * math.sin(0.5 * dl)),
                       (4.0 * math.cos(0.5 * dl), 4.0 * math.sin(0.5 * dl))],
                      (-0.5 * dl, 0.5 * dl), True, "convex", f"solid wedge angle {label}"),
            "valley": ([(0.0, 0.0), (-W, W * t), (-W, -3.0), (W, -3.0), (W, W * t)],
                       (0.5 * dl, np.pi - 0.5 * dl), False, "concave", f"fluid angle 180deg - {label}"),
            "ridge": ([(0.0, 0.0), (-W, -W * t), (-W, -3.0), (W, -3.0), (W, -W * t)],
                      (-0.5 * dl, np.pi + 0.5 * dl), False, "convex", f"fluid angle 180deg + {label}"),
        }
        for kind, (poly, faces_at, narrow, etype, desc) in shapes.items():
            V, F = prism_mesh(poly, L)
            origin = np.array([0.0, 0.0, 0.5 * L]) * h
            pts = _edge_case_points(h, origin, ex, ey, ez, faces_at, narrow, (0.0, 0.3))
            out.append(Case(f"dihedral/{kind}-{label}", "dihedral", f"{etype} edge, {desc}", V * h, F, "outside",
                            h, pts, _edge_paths(h, origin, ex, ey, faces_at)))
    return out


def _box_features(center, size, h):
    """Face centre, edge midpoint and corner of a box (the +z face, its +y edge, the +++ corner),
    with the box's outward unit directions there."""
    c = np.asarray(center, float)
    half = 0.5 * np.asarray(size, float)
    return {"face": (c + [0, 0, half[2]], np.array([0.0, 0, 1])),
            "edge": (c + [0, half[1], half[2]], _unit([0, 1, 1])),
            "vertex": (c + half, _unit([1, 1, 1]))}


def _placement_points(center, size, h):
    """Particles exactly on a face, an edge and a vertex, and at distance exactly h, h (1 +- 1e-12),
    rounding-close and half an h from each, on both sides, along the outward direction and (edge,
    vertex) along a face normal, where the feature is still the nearest."""
    pts = []
    dist = [0.0, 1e-12, 1e-9, 0.5, 1 - 1e-12, 1.0, 1 + 1e-12]
    for name, (p, out) in _box_features(center, size, h).items():
        dirs = [out]
        if name == "edge":
            dirs += [np.array([0.0, 1, 0]), np.array([0.0, 0, 1])]
        if name == "vertex":
            dirs += [np.eye(3)[k] for k in range(3)] + [_unit([1, 1, 0]), _unit([0, 1, 1])]
        for d in dirs:
            for s in dist:
                pts += [p + s * h * d, p - s * h * d]
    return np.asarray(pts)


def _placement_paths(center, size, h):
    s = PATH_STEP * h
    feats = _box_features(center, size, h)
    paths = []
    for name, (p, out) in feats.items():
        paths.append(line(p - 1.3 * h * out, p + 1.5 * h * out, s))
    p, _ = feats["edge"]
    paths.append(line(p + [0, -1.5 * h, 0.5 * h], p + [0, 1.5 * h, 0.5 * h], s))  # over the edge, 0.5h above
    p, _ = feats["vertex"]
    paths.append(line(p + [-1.5 * h, 0.3 * h, 0.3 * h], p + [1.5 * h, 0.3 * h, 0.3 * h], s))  # past the corner
    return paths


def _grid_node_points(feature_points, rng_seed=0, max_nodes=400):
    """extra_points callback: particles exactly on the grid nodes of the row's own tables (plane
    nodes along a face normal, edge nodes in an edge's cross-section, vertex nodes around a corner),
    a seeded subset of at most ``max_nodes`` per table."""

    def extra(scene, tables, h):
        rng = np.random.default_rng(rng_seed)
        pts = []
        fpos, _ = feature_points["face"]
        fdir = feature_points["face"][1]
        fid = int(np.argmin(np.abs(scene.facet_normal @ fpos - scene.facet_offset)
                            + (1.0 - np.abs(scene.facet_normal @ fdir))))
        n = scene.facet_normal[fid]
        plane = tables.entries["plane"]
        u = plane.grid_lo[0] + plane.grid_step[0] * np.arange(plane.shape[0])
        pts.append(fpos + (u * h)[:, None] * n)

        epos, _ = feature_points["edge"]
        E = np.asarray(scene.edge_points).reshape(-1, 2, 3)
        mids = E.mean(axis=1)
        e = int(np.argmin(np.linalg.norm(mids - epos, axis=1)))
        f1, f2 = scene.edge_facets[e]
        n1, n2 = scene.facet_normal[f1], scene.facet_normal[f2]
        tdir = _unit(E[e, 1] - E[e, 0])
        beta = float(scene.edge_beta[e])
        if tables.scope == "scene" and tables.scene_map["edge_slice"][e] >= 0:
            ent = tables.entries[sorted(k for k in tables.entries if k.startswith("edges/"))[
                int(tables.scene_map["edge_slice"][e])]]
            ga = ent.grid_lo[0] + ent.grid_step[0] * np.arange(ent.shape[0])
            gb = ent.grid_lo[1] + ent.grid_step[1] * np.arange(ent.shape[1])
        else:
            ent = tables.entries["edge"]
            ga = ent.grid_lo[1] + ent.grid_step[1] * np.arange(ent.shape[1])
            gb = ent.grid_lo[2] + ent.grid_step[2] * np.arange(ent.shape[2])
        A, B = np.meshgrid(ga, gb, indexing="ij")
        A, B = A.ravel(), B.ravel()
        keep = (np.abs(A) <= 1) & (B >= 0) & (B <= 1)
        A, B = A[keep], B[keep]
        sign = rng.choice([-1.0, 1.0], len(B))
        d1, d2 = wedge_distances(np.full(len(A), beta), A, sign * B)
        M = np.vstack([n1, n2, tdir])
        local = np.linalg.solve(M, np.vstack([d1 * h, d2 * h, np.zeros(len(A))]))
        sel = rng.permutation(len(A))[:max_nodes]
        pts.append(epos + local.T[sel])

        vpos, _ = feature_points["vertex"]
        s = int(np.argmin(np.linalg.norm(np.asarray(scene.vertex_position) - vpos, axis=1)))
        if tables.scope == "scene":
            shape = int(tables.scene_map["vertex_shape"][s])
            if shape >= 0:
                ent = tables.entries[sorted(k for k in tables.entries if k.startswith("vertices/"))[shape]]
                rot = np.asarray(tables.scene_map["vertex_rotation"][s], float)
            else:
                ent = None
        else:
            ent = tables.entries.get("octant")
            o = scene.vertex_offsets
            rot = scene.facet_normal[scene.vertex_facets[o[s]:o[s + 1]]]
            if len(rot) != 3:
                ent = None
        if ent is not None:
            axes = [ent.grid_lo[k] + ent.grid_step[k] * np.arange(ent.shape[k]) for k in range(3)]
            G = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
            G = G[np.linalg.norm(G, axis=1) <= 1.5]
            G = G[rng.permutation(len(G))[:max_nodes]]
            pts.append(scene.vertex_position[s] + h * np.linalg.solve(rot, G.T).T)
        return np.vstack(pts)

    return extra


def placement_cases(h: float) -> list[Case]:
    """Particles exactly on features, at exactly h and h(1 +- 1e-12), and on table grid nodes,
    for a convex box obstacle and a concave box container."""
    out = []
    for name, size, fluid, what in (("box-obstacle", (3.0, 3.0, 3.0), "outside", "convex box (3h)"),
                                    ("box-container", (4.0, 4.0, 3.0), "inside", "concave box container (4h x 4h x 3h)")):
        V, F = box_mesh(size)
        size_h = np.asarray(size) * h
        pts = _placement_points((0, 0, 0), size_h, h)
        out.append(Case(f"placement/{name}", "placement",
                        f"{what}: on face/edge/vertex, at h and h(1+-1e-12), on table grid nodes",
                        V * h, F, fluid, h, pts, _placement_paths((0, 0, 0), size_h, h),
                        extra_points=_grid_node_points(_box_features((0, 0, 0), size_h, h))))
    return out


def penetration_cases(h: float) -> list[Case]:
    """Particles behind a wall by 0.01h, 0.5h, h and 10h (behind a face, an edge and a corner, of a
    container and of a large obstacle), and inside thin plates."""
    out = []
    depths = (0.01, 0.5, 1.0, 10.0)
    for name, size, fluid, sign in (("container", (4.0, 4.0, 3.0), "inside", 1.0),
                                    ("obstacle", (24.0, 24.0, 24.0), "outside", -1.0)):
        V, F = box_mesh(size)
        feats = _box_features((0, 0, 0), np.asarray(size) * h, h)
        pts, paths = [], []
        for fname, (p, outdir) in feats.items():
            into_solid = sign * outdir  # container: solid outside the box; obstacle: inside
            pts += [p + d * h * into_solid + j * 1e-3 * h * np.cross(into_solid, [0.3, 0.5, 0.8])
                    for d in depths for j in (0, 1)]
            paths.append(line(p - 1.4 * h * into_solid, p + 10.5 * h * into_solid, PATH_STEP * h))
        out.append(Case(f"penetration/{name}", "penetration",
                        f"behind the walls of a box {name} by {', '.join(f'{d:g}h' for d in depths)}"
                        " (face, edge, corner)", V * h, F, fluid, h, np.asarray(pts), paths))
    for label, thick in (("h3", 1.0 / 3.0), ("h50", 1.0 / 50.0)):
        V, F = box_mesh((6.0, 6.0, thick))
        zs = np.array([0.0, 0.25, -0.25, 0.5 - 1e-12, -0.5 + 1e-12, 0.5, -0.5]) * thick
        zs = np.concatenate([zs, [0.1, 0.5, 1.0 - 1e-12, 1.0, 1.2, -0.1, -0.5, -1.0, -1.2]])
        xy = [(0.0, 0.0), (0.5, 0.3), (-1.0, 0.7), (0.9, -0.9)]
        pts = np.array([[x, y, z] for x, y in xy for z in zs]) * h
        paths = [line(np.array([x, y, -1.5]) * h, np.array([x, y, 1.5]) * h, PATH_STEP * h) for x, y in xy[:2]]
        paths.append(line(np.array([-1.5, 0.2, 0.0]) * h, np.array([1.5, 0.2, 0.0]) * h, PATH_STEP * h))
        out.append(Case(f"penetration/thin-plate-{label}", "penetration",
                        f"inside and beside a plate of thickness h/{1 / thick:.0f}, more than 2h from its rim",
                        V * h, F, "outside", h, pts, paths))
    V, F = box_mesh((6.0, 6.0, 1.0 / 3.0))
    rim = np.array([3.0, 0.0, 0.0])
    pts = ring_points(rim * h, [1.0, 0, 0], [0, 0, 1.0], [r * h for r in RADII],
                      np.linspace(0, 2 * np.pi, 36, endpoint=False), [0.0, 0.4 * h], [0, 1.0, 0])
    paths = [line((rim + [-1.5, 0, z]) * h, (rim + [1.5, 0, z]) * h, PATH_STEP * h) for z in (0.0, 0.3)]
    paths.append(line((rim + [-0.5, 0, -1.5]) * h, (rim + [-0.5, 0, 1.5]) * h, PATH_STEP * h))
    out.append(Case("penetration/thin-plate-rim", "penetration", "around the rim of a plate of thickness h/3",
                    V * h, F, "outside", h, pts, paths))  # exact: the runtime's exact path serves the rim
    return out


def _vertex_paths(h, apex, dirs):
    s = PATH_STEP * h
    return [line(apex - 1.5 * h * _unit(d), apex + 1.5 * h * _unit(d), s) for d in dirs]


def valence_cases(h: float) -> list[Case]:
    """High-valence cone apices (3, 8, 64 facets; as an obstacle: convex, as a container: concave),
    a saddle vertex (L-shaped prism), features closer than h sharing no vertex: a narrow slot
    (0.5h, 0.1h wide) and a step lower than h (0.5h, 0.1h)."""
    out = []
    for n_sides in (3, 8, 64):
        V, F = pyramid_mesh(n_sides, 3.0, 3.0)
        apex = np.array([0.0, 0.0, 3.0]) * h
        t = 2 * np.pi * (np.arange(n_sides) + 0.5) / n_sides
        ray_dirs = np.column_stack([3 * np.cos(2 * np.pi * np.arange(n_sides) / n_sides),
                                    3 * np.sin(2 * np.pi * np.arange(n_sides) / n_sides), -3 * np.ones(n_sides)])
        face_dirs = np.column_stack([np.cos(t), np.sin(t), np.ones(n_sides)])  # facet normal directions
        dirs = np.vstack([fibonacci_sphere(64), [[0, 0, 1], [0, 0, -1]], ray_dirs[:8], -ray_dirs[:8],
                          face_dirs[:8], -face_dirs[:8]])
        pts = shell_points(apex, [r * h for r in RADII], dirs)
        paths = _vertex_paths(h, apex, [[0, 0, 1], ray_dirs[0], face_dirs[0], [1.0, 0.3, 0.0]])
        paths.append(line(apex + [-1.5 * h, 0.1 * h, -0.5 * h], apex + [1.5 * h, 0.1 * h, -0.5 * h], PATH_STEP * h))
        for fluid, kind in (("outside", "convex"), ("inside", "concave")):
            out.append(Case(f"valence/apex-{n_sides}-{kind}", "valence",
                            f"{kind} apex of a {n_sides}-sided pyramid ({'obstacle' if fluid == 'outside' else 'container'})",
                            V * h, F, fluid, h, pts, paths))
    m = l_prism(2.0, 4.0, 3.0)
    V, F = np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    apex = np.array([2.0, 2.0, 3.0]) * h
    dirs = np.vstack([fibonacci_sphere(64), [[0, 0, 1], [0, 0, -1], [1, 1, 0], [-1, -1, 0], [1, 0, 0], [0, 1, 0]]])
    paths = _vertex_paths(h, apex, [[0, 0, 1], [1, 1, 0], [1, 1, 1], [-1, -1, 1]])
    out.append(Case("valence/saddle-l-prism", "valence", "saddle vertex atop the reflex edge of an L-shaped prism",
                    V * h, F, "outside", h, shell_points(apex, [r * h for r in RADII], dirs), paths))
    L = 8.0
    for w in (0.5, 0.1):
        poly = [(-4.0, -6.0), (4.0, -6.0), (4.0, 0.0), (0.5 * w, 0.0), (0.5 * w, -3.0), (-0.5 * w, -3.0),
                (-0.5 * w, 0.0), (-4.0, 0.0)]
        V, F = prism_mesh(poly, L)
        xs = np.concatenate([np.linspace(-0.5 * w - 0.4, 0.5 * w + 0.4, 17), [0.0, 0.5 * w, -0.5 * w, 0.25 * w]])
        ys = np.concatenate([np.linspace(-3.6, 0.6, 22), [-3.0, -3.0 + 1e-12, -3.0 + w, -2.0, -1.0, 0.0]])
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        pts = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, 0.5 * L)]) * h
        s = PATH_STEP * h
        z = 0.5 * L * h
        paths = [line([-1.5 * h, -1.5 * h, z], [1.5 * h, -1.5 * h, z], s),
                 line([-1.5 * h, -2.6 * h, z], [1.5 * h, -2.6 * h, z], s),
                 line([0.0, 0.8 * h, z], [0.0, -3.8 * h, z], s),
                 line([0.25 * w * h, 0.8 * h, z], [0.25 * w * h, -3.8 * h, z], s)]
        out.append(Case(f"valence/slot-{w:g}h", "valence",
                        f"narrow slot {w:g}h wide, 3h deep: two parallel walls closer than h sharing no vertex",
                        V * h, F, "outside", h, pts, paths))
    for sh in (0.5, 0.1):
        poly = [(-4.0, -3.0), (4.0, -3.0), (4.0, sh), (0.0, sh), (0.0, 0.0), (-4.0, 0.0)]
        V, F = prism_mesh(poly, L)
        origin = np.array([0.0, 0.5 * sh, 0.5 * L]) * h
        ex, ey, ez = np.eye(3)
        angles = np.concatenate([np.linspace(0, 2 * np.pi, 48, endpoint=False), [0.5 * np.pi, -0.5 * np.pi]])
        pts = np.vstack([ring_points(origin, ex, ey, [r * h for r in RADII], angles, [0.0, 0.3 * h], ez),
                         ring_points(origin + [0, -0.5 * sh * h, 0], ex, ey, [r * h for r in RADII[:8]],
                                     angles, [0.0], ez),
                         ring_points(origin + [0, 0.5 * sh * h, 0], ex, ey, [r * h for r in RADII[:8]],
                                     angles, [0.0], ez)])
        s = PATH_STEP * h
        o = origin
        paths = [line(o + [-1.5 * h, 0, 0], o + [1.5 * h, 0, 0], s),
                 line(o + [-1.5 * h, (0.5 + 0.5 * sh) * h, 0], o + [1.5 * h, (0.5 + 0.5 * sh) * h, 0], s),
                 line(o + [0, -1.5 * h, 0], o + [0, 1.5 * h, 0], s),
                 line(o + [-1.0 * h, -1.0 * h, 0], o + [1.0 * h, 1.0 * h, 0], s)]
        out.append(Case(f"valence/step-{sh:g}h", "valence",
                        f"step {sh:g}h high: a concave and a convex edge closer than h sharing no vertex",
                        V * h, F, "outside", h, pts, paths))
    return out


def scale_cases(h: float) -> list[Case]:
    """A 3h box obstacle at size 1e-4 and 1e4 (h in proportion, independent of --h), shifted 1e6
    from the origin with h = 1e-3, and evaluated from float32 particles."""
    out = []
    specs = (("box-1e-4", 1e-4 / 3.0, (0.0, 0.0, 0.0), np.float64, "box of size 1e-4, h = size/3"),
             ("box-1e4", 1e4 / 3.0, (0.0, 0.0, 0.0), np.float64, "box of size 1e4, h = size/3"),
             ("box-shifted-1e6", 1e-3, (1e6, 1e6, 1e6), np.float64, "3h box centred at (1e6, 1e6, 1e6), h = 1e-3"),
             ("float32", h, (0.0, 0.0, 0.0), np.float32, "3h box, particles given as float32"))
    for name, hh, center, dtype, what in specs:
        size = np.full(3, 3.0 * hh)
        V, F = box_mesh(size, center)
        pts = _placement_points(center, size, hh)
        pts = np.vstack([pts, shell_points(np.asarray(center) + 0.5 * size, [r * hh for r in RADII],
                                           fibonacci_sphere(24))])
        out.append(Case(f"scale/{name}", "scale", what, V, F, "outside", hh, pts,
                        _placement_paths(center, size, hh), dtype=dtype))
    return out


def sliver_cases(h: float) -> list[Case]:
    """Sliver and near-degenerate triangles that survive cleaning: coplanar slivers 1e-6h high along
    an edge, a chamfer strip 1e-3h wide along an edge, a corner cut off by a facet 5e-4h across."""
    out = []
    size = (8.0, 3.0, 3.0)
    V, F = fan_box_mesh(size, 1e-6)
    edge = np.array([0.0, 1.5, 1.5])
    ex, ey, ez = np.eye(3)
    pts = _edge_case_points(h, edge * h, ey, ez, ex, (np.pi, -0.5 * np.pi), False, (0.0, 1e-3, 0.4))
    out.append(Case("sliver/coplanar-fan-1e-6h", "sliver", "top face fanned from a vertex 1e-6h inside an edge",
                    V * h, F, "outside", h, pts, _edge_paths(h, edge * h, ey, ez, (np.pi, -0.5 * np.pi))))

    c = 1e-3
    corners = box_corners(size)
    cut = np.all(np.isclose(corners[:, 1:], [1.5, 1.5]), axis=1)
    ends = corners[cut]
    strip = np.vstack([ends + [0, -c, 0], ends + [0, 0, -c]])
    V, F = hull_mesh(np.vstack([corners[~cut], strip]))
    mid = np.array([0.0, 1.5 - 0.5 * c, 1.5 - 0.5 * c])
    pts = _edge_case_points(h, mid * h, ey, ez, ex, (np.pi, -0.5 * np.pi), False, (0.0, 0.4))
    out.append(Case("sliver/chamfer-1e-3h", "sliver", "edge chamfered by a strip 1e-3h wide (two 135deg edges)",
                    V * h, F, "outside", h, pts, _edge_paths(h, mid * h, ey, ez, (np.pi, -0.5 * np.pi))))

    c = 5e-4
    size = (3.0, 3.0, 3.0)
    corners = box_corners(size)
    k = int(np.argmax(corners.sum(axis=1)))
    tip = corners[k]
    cutp = tip - c * np.eye(3)
    V, F = hull_mesh(np.vstack([np.delete(corners, k, axis=0), cutp]))
    dirs = np.vstack([fibonacci_sphere(64), [[1, 1, 1], [-1, -1, -1], [1, 0, 0], [0, 1, 1]]])
    pts = shell_points(tip * h, [r * h for r in RADII], dirs)
    paths = _vertex_paths(h, tip * h, [[1, 1, 1], [1, 0, 0], [1, 1, 0], [1, -0.5, 0.2]])
    out.append(Case("sliver/corner-facet-5e-4h", "sliver", "box corner cut off by a triangle 5e-4h across",
                    V * h, F, "outside", h, pts, paths))
    return out


def notched_cases(h: float) -> list[Case]:
    """Unions of cubes of side h / 3 seen from outside (a 7/8 cube, an L of three), where every
    vertex is an orthogonal corner or saddle and several vertex residuals overlap in one support:
    their sum was off by up to 0.97 until two vertices in reach sent a particle to the exact path
    (docs/method.md §5)."""
    side = h / 3.0
    specs = (("seven-eighths-cube", [(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1)
                                     if (i, j, k) != (1, 1, 1)]),
             ("three-cube-L", [(0, 0, 0), (1, 0, 0), (1, 1, 0)]))
    out = []
    for name, cells in specs:
        m = union_of_cubes(cells, side)
        V, F = np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
        rng = np.random.default_rng(len(cells))
        pts = np.vstack([rng.uniform(V.min(0) - h, V.max(0) + h, (400, 3)),
                         shell_points(np.full(3, side), [r * h for r in RADII], fibonacci_sphere(24))])
        paths = [line(np.array([-h, 1.5 * side, 2.6 * side]), np.array([2 * side + h, 1.5 * side, 2.6 * side]),
                      1e-3 * h)]
        out.append(Case(f"notched/{name}", "notched", f"{name}, cubes of side h/3, from outside", V, F,
                        "outside", h, pts, paths))
    return out


#: case group -> builder, in report order
GROUPS = {"dihedral": dihedral_cases, "placement": placement_cases, "penetration": penetration_cases,
          "valence": valence_cases, "scale": scale_cases, "sliver": sliver_cases, "notched": notched_cases}

#: the fast subset the tests (and ``--quick``) run
QUICK_CASES = ("dihedral/knife-1deg", "dihedral/ridge-1e-3rad", "placement/box-obstacle",
               "penetration/container", "valence/slot-0.5h", "scale/float32")


def build_cases(h: float = 1.0, patterns=None) -> list[Case]:
    """Every case (or those whose name matches one of the glob ``patterns``), sized for support radius h."""
    h = float(h)
    if not (math.isfinite(h) and h > 0):
        raise SphprepError(f"support radius h must be a positive number, got {h}")
    cases = [c for build in GROUPS.values() for c in build(h)]
    if patterns:
        pats = list(patterns)
        cases = [c for c in cases if any(fnmatch.fnmatchcase(c.name, p) or c.name == p for p in pats)]
        if not cases:
            raise SphprepError(f"no stress case matches {', '.join(pats)}; see `sphprep check --list`")
    return cases


# ---------------------------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------------------------

@dataclass
class Row:
    """One report row: a case evaluated with one table scope."""

    name: str
    passed: bool
    max_error: float
    max_jump: float
    gamma_min: float
    gamma_max: float
    note: str
    detail: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        """The row as the ``--json`` record (exactly the documented keys)."""
        def num(v):
            return None if v is None or not math.isfinite(v) else float(v)

        return {"name": self.name, "passed": bool(self.passed), "max_error": num(self.max_error),
                "max_jump": num(self.max_jump), "gamma_min": num(self.gamma_min), "gamma_max": num(self.gamma_max),
                "note": self.note}


def _table_errors(tables) -> tuple[float, float]:
    """(largest recorded max error, largest recorded gradient error) over the tables' entries."""
    E = [float(e.attrs.get("max_error", np.nan)) for e in tables.entries.values()]
    G = [float(e.attrs.get("max_grad_error", np.nan)) for e in tables.entries.values()]
    E = [x for x in E if math.isfinite(x)]
    G = [x for x in G if math.isfinite(x)]
    if not E:
        raise SphprepError("these tables record no measured error; re-bake them")
    return max(E), (max(G) if G else 0.0)


def _fmt_shares(shares: dict) -> str:
    return " ".join(f"{name} {100 * v:.0f}%" for name, v in shares.items()) or "?"


def _fmt_point(p) -> str:
    return "(" + ", ".join(f"{v:.9g}" for v in p) + ")"


class SuiteRunner:
    """Runs cases with one kernel; caches generic tables across cases and each case's scene tables
    across its scopes."""

    def __init__(self, kernel: str = "poly6", progress: Callable[[str], None] | None = None,
                 make_boundary: Callable | None = None):
        self.kernel = get_kernel(kernel).name
        self.progress = progress
        # make_boundary(scene, tables) -> Boundary; the default is sphprep.boundary_for (tests inject faults)
        self.make_boundary = make_boundary
        self._generic = {}

    def _tables(self, scope, scene, h):
        if scope == "scene":
            return bake_tables(h, self.kernel, scene=scene)
        key = float(h)
        if key not in self._generic:
            self._generic[key] = default_tables(self.kernel, h=h)
        return self._generic[key]

    def run(self, cases, scopes=SCOPES) -> list[Row]:
        """Rows for every case x scope, in order."""
        rows = []
        for case in cases:
            rows += self.run_case(case, scopes)
        return rows

    def run_case(self, case: Case, scopes=SCOPES) -> list[Row]:
        """One row per scope for ``case``; never raises for a failing evaluation (the row says so)."""
        t0 = time.perf_counter()
        try:
            scene = prepare_mesh((case.vertices, case.faces), fluid=case.fluid, h=case.h)
            ref = Reference(scene.vertices, scene.faces, case.h, self.kernel)
        except Exception as exc:  # the case geometry itself was refused: report, do not stop the suite
            return [Row(f"{case.name} [{s}]", False, math.nan, math.nan, math.nan, math.nan,
                        f"setup failed: {exc.__class__.__name__}: {exc}") for s in scopes]
        rows = []
        for scope in scopes:
            if self.progress:
                self.progress(f"{case.name} [{scope}]")
            try:
                rows.append(self._run(case, scope, scene, ref))
            except Exception as exc:
                tb = traceback.extract_tb(exc.__traceback__)[-1]
                rows.append(Row(f"{case.name} [{scope}]", False, math.nan, math.nan, math.nan, math.nan,
                                f"crash: {exc.__class__.__name__}: {exc} (at {tb.filename.split('/')[-1]}:{tb.lineno})"))
            rows[-1].detail["seconds"] = time.perf_counter() - t0
            t0 = time.perf_counter()
        return rows

    def _run(self, case: Case, scope: str, scene, ref) -> Row:
        h = case.h
        tables = self._tables(scope, scene, h)
        boundary = (self.make_boundary or boundary_for)(scene, tables)
        E, G = _table_errors(tables)
        X = np.asarray(case.points, float)
        if case.extra_points is not None:
            X = np.vstack([X, case.extra_points(scene, tables, h)])
        paths = [np.asarray(p, float) for p in case.paths]
        allpts = np.vstack([X] + paths)
        R = 16 * _EPS * float(np.max(np.abs(allpts))) / h  # rounding of world coordinates, units of 1
        approx = case.approximate
        failures = []

        # particles: value, gradient, range, accuracy
        Xin = X.astype(case.dtype)
        Xe = Xin.astype(np.float64)  # the exact positions the runtime sees
        res = boundary.evaluate(Xin, gradient=True)
        g, grad = np.asarray(res.gamma, float), np.asarray(res.gradient, float)
        if case.dtype != np.float64:
            g64 = boundary.gamma(Xe)
            if not np.array_equal(g64, g):
                failures.append(f"float32 input differs from float64 by {np.max(np.abs(g64 - g)):.2e}")
        shares = {}
        try:
            diag = boundary.evaluate(Xe, gradient=False, diagnostics=True).diagnostics
            shares = path_shares(diag["path"])
        except Exception as exc:
            failures.append(f"diagnostics crashed ({exc.__class__.__name__}: {exc})")
        gr, ggr = ref.evaluate(Xe)
        finite = np.isfinite(g) & np.all(np.isfinite(grad), axis=1)
        if not finite.all():
            k = int(np.flatnonzero(~finite)[0])
            failures.append(f"{int((~finite).sum())} non-finite gamma/gradient, first at {_fmt_point(Xe[k])}")
        err = np.abs(np.where(finite, g, np.inf) - gr)
        worst = int(np.argmax(err))
        max_error = float(err[worst])
        tol_err = ERROR_FACTOR * E + R
        gmin = float(np.nanmin(g)) if len(g) else math.nan
        gmax = float(np.nanmax(g)) if len(g) else math.nan
        if not approx and max_error > tol_err:
            failures.append(f"error {max_error:.2e} > {tol_err:.2e} at {_fmt_point(Xe[worst])} "
                            f"(gamma {g[worst]:.9g}, exact {gr[worst]:.9g})")
        grad_ref_err = float(np.max(np.linalg.norm(np.where(finite[:, None], grad, 0) - ggr, axis=1))) * h

        # finite differences of the runtime's own gamma
        dl = FD_STEP * h
        offs = np.vstack([np.eye(3), -np.eye(3)]) * dl
        gfd = boundary.gamma((Xe[None, :, :] + offs[:, None, :]).reshape(-1, 3)).reshape(6, -1)
        fd = ((gfd[:3] - gfd[3:]) / (2 * dl)).T
        fd_ok = np.all(np.isfinite(fd), axis=1)
        fd_err = np.linalg.norm(fd - grad, axis=1)
        fd_err = np.where(fd_ok & finite, fd_err, np.inf)
        wfd = int(np.argmax(fd_err))
        tol_fd = (2 * G + FD_FLOOR) / h + (E + R) / dl
        if fd_err[wfd] > tol_fd:
            failures.append(f"gradient vs finite differences {fd_err[wfd] * h:.2e}/h > {tol_fd * h:.2e}/h at "
                            f"{_fmt_point(Xe[wfd])} (grad {_fmt_point(grad[wfd] * h)}/h, FD {_fmt_point(fd[wfd] * h)}/h)")

        # continuity along the paths
        max_jump, max_excess, raw_step, worst_path = 0.0, -math.inf, 0.0, None
        tol_jump = 2 * E + R
        for P in paths:
            gp = np.asarray(boundary.gamma(P), float)
            rp = ref.gamma(P)
            if not np.all(np.isfinite(gp)):
                k = int(np.flatnonzero(~np.isfinite(gp))[0])
                failures.append(f"non-finite gamma on a path at {_fmt_point(P[k])}")
                continue
            gmin, gmax = min(gmin, float(gp.min())), max(gmax, float(gp.max()))
            de, dr = np.abs(np.diff(gp)), np.abs(np.diff(rp))
            raw_step = max(raw_step, float(de.max()))
            max_jump = max(max_jump, float(np.max(de - dr)))  # the continuity figure
            if not approx:
                excess = de - dr
                limit = np.full(len(excess), tol_jump)
            else:
                # the model error may vary, but must not jump: compare each step with its neighbours
                derr = np.abs(np.diff(gp - rp))
                neigh = np.maximum(np.r_[0.0, derr[:-1]], np.r_[derr[1:], 0.0])
                excess = derr - 2 * neigh
                limit = np.full(len(excess), tol_jump)
            k = int(np.argmax(excess - limit))
            if excess[k] > max_excess:
                max_excess = float(excess[k])
            if excess[k] > limit[k]:
                worst_path = (P[k], P[k + 1], gp[k], gp[k + 1], rp[k], rp[k + 1])
        if not (gmin >= 0.0 and gmax <= 1.0):
            failures.append(f"gamma outside [0, 1]: [{gmin:.3g}, {gmax:.3g}]")
        if worst_path is not None:
            a, b, ga, gb, ra, rb = worst_path
            failures.append(f"jump: gamma {ga:.9g} -> {gb:.9g} between {_fmt_point(a)} and {_fmt_point(b)} "
                            f"(exact {ra:.9g} -> {rb:.9g})")

        passed = not failures
        kind = approx if approx else f"exact: error <= {ERROR_FACTOR:g} x table error {E:.1e}"
        crit = "step change over the exact one" if not approx else "error jump over twice its neighbours'"
        stats = (f"{crit} {max_excess:.1e} (limit {tol_jump:.1e}; largest step change {raw_step:.1e}); "
                 f"grad-FD {fd_err[wfd] * h:.1e}/h (limit {tol_fd * h:.1e}); grad err {grad_ref_err:.1e}/h; "
                 f"paths {_fmt_shares(shares)}; {len(Xe)} particles, {sum(len(p) for p in paths)} path points")
        if passed:
            note = f"{case.what}. {kind}; {stats}; worst at {_fmt_point(Xe[worst])}"
        else:
            note = f"FAIL: {'; '.join(failures)}. {case.what}. {kind}; {stats}"
        detail = {"scope": scope, "table_error": E, "table_grad_error": G, "tol_error": tol_err,
                  "tol_jump": tol_jump, "tol_fd": tol_fd * h, "max_fd_error": float(fd_err[wfd] * h),
                  "grad_error": grad_ref_err, "worst_point": Xe[worst].tolist(), "approximate": approx,
                  "paths": shares, "n_points": int(len(Xe)), "failures": failures,
                  "warnings": list(getattr(scene, "warnings", []))}
        return Row(f"{case.name} [{scope}]", passed, max_error, max_jump, gmin, gmax, note, detail)


def run_suite(h: float = 1.0, kernel: str = "poly6", patterns=None, scopes=SCOPES,
              progress: Callable[[str], None] | None = None) -> list[Row]:
    """Build and run the stress suite; one :class:`Row` per case and table scope."""
    for s in scopes:
        if s not in SCOPES:
            raise SphprepError(f"unknown table scope {s!r}; choose from {', '.join(SCOPES)}")
    return SuiteRunner(kernel, progress).run(build_cases(h, patterns), scopes)


def format_rows(rows: list[Row]) -> str:
    """The report table: one line per row, then the notes of failing rows."""
    lines = [f"{'case':<44s} {'result':<6s} {'max_error':>10s} {'max_jump':>10s} {'gamma_min':>10s} "
             f"{'gamma_max':>10s}  kind"]
    for r in rows:
        kind = "approx" if r.detail.get("approximate") else "exact"
        lines.append(f"{r.name:<44s} {'pass' if r.passed else 'FAIL':<6s} {r.max_error:10.2e} {r.max_jump:10.2e} "
                     f"{r.gamma_min:10.3g} {r.gamma_max:10.3g}  {kind}")
    n_fail = sum(not r.passed for r in rows)
    lines.append(f"{len(rows) - n_fail} of {len(rows)} rows pass")
    for r in rows:
        if not r.passed:
            lines.append(f"  {r.name}: {r.note}")
    return "\n".join(lines)


def rows_json(rows: list[Row]) -> str:
    """The ``--json`` output: one JSON list of row records."""
    return json.dumps([r.as_json() for r in rows])
