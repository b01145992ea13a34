"""sphprep.exact.cone (the infinite polyhedral cone |cone|) against the exact mesh reference and closed forms.

Near a mesh vertex v, inside Ball(x, h) the mesh equals the cone of v's incident faces
whenever |x - v| + h is below the distance from v to every feature not incident to v,
so there cone_solid must equal reference.gamma_solid (both exact to ~1e-14; asserted at
1e-12).  Cones are built from the mesh's one-ring (coplanar neighbours included) and,
where the geometry is simple, written down directly (sectors beyond 180° included).
"""
from __future__ import annotations

import numpy as np
import pytest

import meshgen
from sphprep.exact import cone, reference
from sphprep.errors import SphprepError


def one_ring_cone(V, F, v):
    """(rays, normals) of vertex v's cone from an oriented closed mesh, in the cone's cyclic order."""
    nxt = {}
    for f in F[np.any(F == v, axis=1)]:
        k = int(np.nonzero(f == v)[0][0])
        a, b = int(f[(k + 1) % 3]), int(f[(k + 2) % 3])
        n = np.cross(V[a] - V[v], V[b] - V[v])
        nxt[a] = (b, n / np.linalg.norm(n))
    start = next(iter(nxt))
    rays, normals, a = [], [], start
    while True:
        b, n = nxt[a]
        rays.append((V[a] - V[v]) / np.linalg.norm(V[a] - V[v]))
        normals.append(n)
        a = b
        if a == start:
            break
    assert len(rays) == len(nxt)
    return np.array(rays), np.array(normals)


def ball_points(center, radius, n, seed):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    pts = center + d * radius * rng.uniform(0, 1, (n, 1)) ** (1 / 3)
    return np.vstack([pts, center[None]])  # the apex itself too


def distance_to_other_faces(V, F, v):
    """Distance from v to the nearest face that is neither incident to v nor coplanar with an incident face.

    (Dense barycentric sampling, minus the sample spacing: a lower bound.)
    """
    def planes(faces):
        n = np.cross(V[faces[:, 1]] - V[faces[:, 0]], V[faces[:, 2]] - V[faces[:, 0]])
        n /= np.linalg.norm(n, axis=1)[:, None]
        return n, np.einsum("fk,fk->f", n, V[faces[:, 0]])

    incident = np.any(F == v, axis=1)
    n_in, o_in = planes(F[incident])
    n_ot, o_ot = planes(F[~incident])
    coplanar = np.any((np.abs(n_ot @ n_in.T - 1.0) < 1e-12) & (np.abs(o_ot[:, None] - o_in[None]) < 1e-12), axis=1)
    others = F[~incident][~coplanar]
    s = np.linspace(0.0, 1.0, 41)
    a, b = np.meshgrid(s, s)
    keep = a + b <= 1.0
    w = np.column_stack([1 - a[keep] - b[keep], a[keep], b[keep]])
    pts = np.einsum("sj,fjk->fsk", w, V[others])
    spacing = np.max(np.linalg.norm(V[others] - np.roll(V[others], 1, axis=1), axis=2)) / 40
    return np.min(np.linalg.norm(pts - V[v], axis=2)) - spacing


def check_against_mesh(V, F, v, radius, h, kernel="poly6", rays=None, normals=None, n=120, seed=0):
    assert radius + h < distance_to_other_faces(V, F, v), "the ball would reach past the vertex's own faces"
    if rays is None:
        rays, normals = one_ring_cone(V, F, v)
    pts = ball_points(V[v], radius, n, seed)
    c = cone.Cone(V[v], rays, normals, kernel, h)
    val, grad = c.evaluate(pts)
    ref = reference.Reference(V, F, h, kernel)
    want, want_grad = ref.evaluate(pts)
    assert np.max(np.abs(val - (1.0 - want))) < 1e-12
    assert np.max(np.abs(grad + want_grad)) < 1e-12
    assert np.ptp(val) > 0.3  # the points see very different parts of the cone
    return c


OCTANT_RAYS = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
OCTANT_NORMALS = np.eye(3)


@pytest.mark.parametrize("kernel", ["poly6", "cubic", "wendland"])
def test_box_corner_both_orientations(kernel):
    V, F = meshgen.box((-4.0, -4.0, -4.0), (0.0, 0.0, 0.0))
    v = int(np.argmin(np.linalg.norm(V, axis=1)))  # the corner at the origin
    # obstacle (convex corner, solid {x, y, z < 0}), points in the fluid and in the solid
    c = check_against_mesh(V, F, v, 2.8, 1.0, kernel, OCTANT_RAYS, OCTANT_NORMALS)
    assert abs(c.omega - np.pi / 2) < 1e-14
    check_against_mesh(V, F, v, 2.8, 1.0, kernel)  # the same corner from the triangulated one-ring
    # container (concave corner): reversed cyclic order, flipped normals
    Fi = F[:, ::-1]
    c = check_against_mesh(V, Fi, v, 2.8, 1.0, kernel, OCTANT_RAYS[::-1], -OCTANT_NORMALS[[1, 0, 2]])
    assert abs(c.omega - 3.5 * np.pi) < 1e-14
    check_against_mesh(V, Fi, v, 2.8, 1.0, kernel)


def test_pyramid_apex_valence_4():
    a, H = 2.0, 3.0
    V, F = meshgen.pyramid(a, H)
    c = check_against_mesh(V, F, 4, 1.8, 1.0)
    assert abs(c.omega - 4 * np.arcsin(a * a / (a * a + H * H))) < 1e-14
    assert abs(c.solid(V[4]) - c.omega / (4 * np.pi)) < 1e-13


def test_octahedron_vertex_valence_4_both_orientations():
    V, F = meshgen.octahedron(4.0)
    check_against_mesh(V, F, 0, 2.5, 1.0, seed=1)
    check_against_mesh(V, F[:, ::-1], 0, 2.5, 1.0, seed=2)


def test_l_prism_saddle_with_a_270_degree_sector():
    V, F = meshgen.l_prism(height=2.0)
    V = V * 3.0
    v = int(np.argmin(np.linalg.norm(V - [3.0, 3.0, 6.0], axis=1)))
    # the geometric cone: top face sweeps 270° from +y to +x about +z; walls y = 3 and x = 3
    rays = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    c = check_against_mesh(V, F, v, 1.7, 1.0, rays=rays, normals=normals)
    assert abs(c.alpha[0] - 1.5 * np.pi) < 1e-14
    assert abs(c.omega / (4 * np.pi) - 3.0 / 8.0) < 1e-14
    check_against_mesh(V, F, v, 1.7, 1.0, seed=3)
    check_against_mesh(V, F[:, ::-1], v, 1.7, 1.0, seed=4)  # the same saddle with fluid inside


def test_curved_mesh_vertices_convex_and_saddle():
    trimesh = pytest.importorskip("trimesh")
    V, F = meshgen.icosphere(1, 3.0)
    check_against_mesh(V, F, 0, 0.35, 0.4, seed=5)
    m = trimesh.creation.torus(major_radius=2.0, minor_radius=1.0, major_sections=12, minor_sections=8)
    V, F = np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    v = int(np.argmin(np.linalg.norm(V[:, :2], axis=1)))  # inner equator: a saddle, valence 6
    rays, normals = one_ring_cone(V, F, v)
    assert len(rays) == 6
    check_against_mesh(V, F, v, 0.1, 0.22, rays=rays, normals=normals, seed=6)


def test_far_from_the_apex_and_invariances():
    c = cone.Cone(np.zeros(3), OCTANT_RAYS, OCTANT_NORMALS, "poly6", 0.5)
    assert np.all(c.solid([[-5.0, -6.0, -7.0], [-100.0, -100.0, -100.0]]) == 1.0)
    assert np.all(c.solid([[5.0, 6.0, 7.0], [3.0, -2.0, -2.0], [-1e3, -1e3, 1.0]]) == 0.0)
    pts = ball_points(np.zeros(3), 1.0, 50, 9)
    base = c.solid(pts)
    # the starting ray of the cyclic order does not matter
    shifted = cone.cone_solid(pts, np.zeros(3), np.roll(OCTANT_RAYS, 1, 0), np.roll(OCTANT_NORMALS, 1, 0), "poly6", 0.5)
    assert np.max(np.abs(shifted - base)) < 1e-14
    # scaling: |cone|(x; h) = |cone|(x/h; 1)
    assert np.max(np.abs(cone.cone_solid(pts / 0.5, np.zeros(3), OCTANT_RAYS, OCTANT_NORMALS) - base)) < 1e-14
    # gradient against central differences
    step = 1e-6
    fd = np.stack([(c.solid(pts + step * e) - c.solid(pts - step * e)) / (2 * step) for e in np.eye(3)], axis=1)
    g = cone.cone_solid_grad(pts, np.zeros(3), OCTANT_RAYS, OCTANT_NORMALS, "poly6", 0.5)
    assert np.max(np.abs(g - fd)) < 1e-7
    assert abs(cone.cone_solid_angle(OCTANT_RAYS, OCTANT_NORMALS) - np.pi / 2) < 1e-14


def test_refusals():
    with pytest.raises(SphprepError, match="k >= 3"):
        cone.cone_solid(np.zeros((1, 3)), np.zeros(3), OCTANT_RAYS[:2], OCTANT_NORMALS[:2])
    with pytest.raises(SphprepError, match="perpendicular"):
        cone.cone_solid(np.zeros((1, 3)), np.zeros(3), OCTANT_RAYS, OCTANT_NORMALS[[1, 0, 2]])
    with pytest.raises(SphprepError, match="non-zero"):
        cone.cone_solid(np.zeros((1, 3)), np.zeros(3), np.zeros((3, 3)), OCTANT_NORMALS)
    with pytest.raises(SphprepError, match="valid cone"):  # normals pointing into the solid
        cone.cone_solid(np.zeros((1, 3)), np.zeros(3), OCTANT_RAYS, -OCTANT_NORMALS)
