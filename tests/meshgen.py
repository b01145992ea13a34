"""Generated test meshes whose facets, edges and vertices are known exactly.

Every generator returns ``(vertices (V,3) float64, faces (F,3) int64)`` of a
closed triangle mesh wound with normals pointing OUT of the enclosed volume
(an obstacle's fluid normals).  Other test modules may import these. The box and prism
builders are the project's own (``sphprep.tools.scenes``), returned as arrays.
"""
from __future__ import annotations

import numpy as np

from sphprep.tools import scenes


def box(lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 1.0)):
    """Axis-aligned box, 8 vertices (index = x + 2y + 4z) and 12 triangles (tools.scenes.box)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = scenes.box(tuple(hi - lo), tuple(0.5 * (lo + hi)))
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def prism(polygon_xy, height=1.0):
    """Right prism over a simple polygon given counter-clockwise in the xy plane (z from 0 to height);
    caps by ear clipping (tools.scenes.prism_arrays), so non-convex polygons (an L) work."""
    return scenes.prism_arrays(polygon_xy, height)


def l_prism(height=1.0):
    """L-shaped prism: the unit-2 square minus its [1,2]x[1,2] quarter; the reflex corner is at (1, 1)."""
    return prism([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)], height)


def triangle_prism(apex_angle_deg=30.0, leg=1.0, height=1.0):
    """Prism over an isosceles triangle whose apex (at the origin) has the given angle."""
    a = np.deg2rad(apex_angle_deg)
    pts = [(0.0, 0.0), (leg * np.cos(-a / 2), leg * np.sin(-a / 2)), (leg * np.cos(a / 2), leg * np.sin(a / 2))]
    return prism(pts, height)


def pyramid(half_base=1.0, height=1.0):
    """Square pyramid: base [-a, a]^2 at z = 0, apex (0, 0, height)."""
    a = half_base
    v = np.array([[-a, -a, 0], [a, -a, 0], [a, a, 0], [-a, a, 0], [0, 0, height]], float)
    f = [(0, 2, 1), (0, 3, 2), (0, 1, 4), (1, 2, 4), (2, 3, 4), (3, 0, 4)]
    return v, np.array(f, dtype=np.int64)


def octahedron(r=1.0):
    """Regular octahedron with vertices on the axes at distance r (valence-4 vertices)."""
    v = r * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)]
    return v, np.array(f, dtype=np.int64)


def icosphere(subdivisions=1, radius=1.0):
    """Geodesic sphere (trimesh's icosphere), outward winding."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def torus(major=1.0, minor=0.35, n_major=32, n_minor=16):
    """Torus about the z axis (a curved surface of genus 1: every vertex its own cone shape)."""
    u = np.arange(n_major) * 2 * np.pi / n_major
    w = np.arange(n_minor) * 2 * np.pi / n_minor
    U, W = np.meshgrid(u, w, indexing="ij")
    ring = major + minor * np.cos(W)
    v = np.stack([ring * np.cos(U), ring * np.sin(U), minor * np.sin(W)], axis=-1).reshape(-1, 3)
    f = []
    for i in range(n_major):
        for j in range(n_minor):
            a, b = i * n_minor + j, ((i + 1) % n_major) * n_minor + j
            c, d = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor, i * n_minor + (j + 1) % n_minor
            f += [(a, b, c), (a, c, d)]  # counter-clockwise seen from outside: normals out of the tube
    return v, np.array(f, dtype=np.int64)


def soup(vertices, faces, jitter=0.0, seed=0):
    """The same triangles with every corner its own vertex (an STL-like soup), optionally jittered."""
    rng = np.random.default_rng(seed)
    v = np.asarray(vertices, float)[np.asarray(faces).reshape(-1)]
    v = v + jitter * rng.uniform(-1, 1, v.shape)
    return v, np.arange(len(v), dtype=np.int64).reshape(-1, 3)


def flip_faces(faces, which):
    """Reverse the winding of the faces listed in ``which``."""
    f = np.array(faces, dtype=np.int64)
    f[which] = f[which][:, ::-1]
    return f


def combine(*meshes):
    """Disjoint union of meshes."""
    vs, fs, off = [], [], 0
    for v, f in meshes:
        vs.append(np.asarray(v, float))
        fs.append(np.asarray(f, np.int64) + off)
        off += len(v)
    return np.vstack(vs), np.vstack(fs)


def to_trimesh(vertices, faces):
    """A trimesh.Trimesh of the arrays without any processing."""
    import trimesh

    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
