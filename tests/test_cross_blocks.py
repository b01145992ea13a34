"""The exact blocks of sphprep.exact.integrals (S1, S2) against the exact mesh reference.

Near the middle of one face of a large box only that face is within h, so
gamma' = S1(d); near the middle of a long edge only its two faces are, so
gamma' = S2(beta, d1, d2) at a convex edge (solid = B1 ∩ B2) and
gamma' = S1(d1) + S1(d2) - S2(beta, d1, d2) at a concave one (solid = B1 ∪ B2), with
beta = pi - angle(n1, n2) (docs/method.md §2-§3).  Both sides are exact (~1e-14); asserted at 1e-11.
"""
from __future__ import annotations

import numpy as np
import pytest

import meshgen
from sphprep.exact import integrals, reference

KERNELS = ["poly6", "cubic", "wendland"]


def cross_section_points(n, radius, seed):
    """Points of a disk of the given radius (2D), plus its centre: the edge itself."""
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    return np.vstack([np.column_stack([r * np.cos(phi), r * np.sin(phi)]), [[0.0, 0.0]]])


@pytest.mark.parametrize("kernel", KERNELS)
def test_S1_near_the_middle_of_a_large_box_face(kernel):
    h = 0.8
    V, F = meshgen.box((-30.0, -30.0, -30.0), (30.0, 30.0, 0.0))  # face z = 0, fluid normal +z
    d = np.concatenate([np.linspace(-1.2, 1.2, 49), [-1e-10, 0.0, 1e-10, 0.5, -0.5]]) * h
    pts = np.column_stack([0.1 + 0 * d, -0.3 + 0 * d, d])
    got = reference.gamma_solid((V, F), pts, h, kernel)
    assert np.max(np.abs(integrals.S1(d, kernel, h) - got)) < 1e-11


def edge_case(mesh, beta, convex, kernel, h, edge_point, n1, n2, axis, seed):
    """Compare S2 with the reference at points around edge_point in the plane normal to the edge."""
    V, F = mesh
    e1 = np.cross(axis, n1)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    uv = cross_section_points(150, 1.3 * h, seed)
    pts = edge_point + uv[:, :1] * e1 + uv[:, 1:] * e2
    d1 = (pts - edge_point) @ n1
    d2 = (pts - edge_point) @ n2
    got = reference.gamma_solid((V, F), pts, h, kernel)
    wedge = integrals.S2(beta, d1, d2, kernel, h)
    want = wedge if convex else integrals.S1(d1, kernel, h) + integrals.S1(d2, kernel, h) - wedge
    assert np.max(np.abs(want - got)) < 1e-11
    assert np.ptp(got) > 0.5


@pytest.mark.parametrize("kernel", KERNELS)
def test_S2_at_box_edges_convex_and_concave(kernel):
    h = 1.0
    V, F = meshgen.box((0.0, 0.0, 0.0), (6.0, 6.0, 6.0))
    p = np.array([3.0, 0.0, 0.0])  # edge along x between faces y = 0 and z = 0
    ny, nz = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, -1.0])
    edge_case((V, F), np.pi / 2, True, kernel, h, p, ny, nz, np.array([1.0, 0, 0]), seed=1)
    edge_case((V, F[:, ::-1]), np.pi / 2, False, kernel, h, p, -ny, -nz, np.array([1.0, 0, 0]), seed=2)


@pytest.mark.parametrize("apex_deg", [30.0, 120.0])
@pytest.mark.parametrize("kernel", KERNELS)
def test_S2_at_prism_edges_acute_and_obtuse(apex_deg, kernel):
    h = 1.0
    V, F = meshgen.triangle_prism(apex_deg, leg=9.0, height=8.0)  # apex edge on the z axis
    a = np.deg2rad(apex_deg)
    sides = [np.array([np.cos(s * a / 2), np.sin(s * a / 2), 0.0]) for s in (-1.0, 1.0)]
    normals = []
    for u in sides:
        n = np.array([-u[1], u[0], 0.0])
        normals.append(n if n[0] < 0 else -n)  # out of the solid, which lies around +x
    n1, n2 = normals
    assert abs(np.pi - np.arccos(n1 @ n2) - a) < 1e-12  # beta = pi - angle(n1, n2) = the solid angle
    p = np.array([0.0, 0.0, 4.0])
    z = np.array([0.0, 0.0, 1.0])
    # obstacle: a convex edge whose wedge B1 ∩ B2 is the solid, beta = apex angle
    edge_case((V, F), a, True, kernel, h, p, n1, n2, z, seed=3)
    # container: the fluid fills the prism, a concave edge of opening theta = apex angle = beta
    edge_case((V, F[:, ::-1]), a, False, kernel, h, p, -n1, -n2, z, seed=4)
