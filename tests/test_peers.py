"""The peer boundary methods of sphprep.tools.peers against independent truth.

Truth used here: the closed form of a flat wall, gamma = 1 - S1(d) with S1 the kernel's
one-dimensional tail integral (kernels.K1_tail, checked against the exact reference first), the
exact reference (sphprep.exact.reference) near corners, and the closed-form distance to a box.
"""
from __future__ import annotations

import numpy as np
import pytest

from sphprep.tools import peers, scenes
from sphprep.errors import SphprepError
from sphprep.exact.kernels import get as get_kernel
from sphprep.exact.reference import Reference

H = 1.0
KERNEL = "poly6"


def _prepared(mesh, fluid="outside"):
    return scenes.prepare(scenes.SceneSpec("t", mesh, fluid, ""))


@pytest.fixture(scope="module")
def wall():
    """An 8h cube: its top face is a flat wall with no edge within h of the points used."""
    return _prepared(scenes.box((8 * H, 8 * H, 8 * H)))


@pytest.fixture(scope="module")
def wall_points():
    """400 points above the middle of the top face (z = 4h) at heights d uniform in [0, h)."""
    rng = np.random.default_rng(5)
    d = rng.uniform(0.0, H, 400)
    pts = np.column_stack([rng.uniform(-1, 1, 400), rng.uniform(-1, 1, 400), 4 * H + d])
    return pts, d


def test_flat_wall_closed_form_matches_reference(wall, wall_points):
    pts, d = wall_points
    exact = 1.0 - get_kernel(KERNEL).K1_tail(d, H)
    ref = Reference(wall.vertices, wall.faces, H, KERNEL).gamma(pts)
    assert np.max(np.abs(ref - exact)) < 1e-12


def test_box_distance_and_side_against_closed_form():
    """SurfaceQuery on a 3h cube: unsigned distance within h and the inside test, vs closed forms."""
    half = 1.5 * H
    scene = _prepared(scenes.box((3 * H, 3 * H, 3 * H)))
    rng = np.random.default_rng(1)
    x = rng.uniform(-half - 1.3 * H, half + 1.3 * H, (6000, 3))
    q = np.abs(x) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside_depth = -np.max(q, axis=1)
    true_dist = np.where(np.all(q < 0, axis=1), inside_depth, outside)
    dist, solid = peers.surface_query(scene, H).query(x)
    near, far = true_dist < H - 1e-9, true_dist > H + 1e-9
    assert np.all(np.isfinite(dist[near])) and not np.any(np.isfinite(dist[far]))
    assert np.max(np.abs(dist[near] - true_dist[near])) < 1e-12
    assert np.array_equal(solid, np.all(q < 0, axis=1))


def test_container_side_is_inverted():
    """As a container the same cube's solid is the outside (the unbounded region)."""
    scene = _prepared(scenes.box((3 * H, 3 * H, 3 * H)), fluid="inside")
    x = np.array([[0.0, 0.0, 0.0], [1.0, 1.2, 0.3], [1.7, 0.0, 0.0], [5.0, 5.0, 5.0], [0.0, 0.0, -3.0]])
    _, solid = peers.surface_query(scene, H).query(x)
    assert solid.tolist() == [False, False, True, True, True]


def test_planes_only_exact_on_flat_wall(wall, wall_points):
    pts, d = wall_points
    m = peers.PlanesOnly()
    m.setup(wall, H, KERNEL)
    assert np.max(np.abs(m.gamma(pts) - (1.0 - get_kernel(KERNEL).K1_tail(d, H)))) < 1e-12


def test_planes_only_wrong_near_box_corner():
    """Outside a convex corner (0.3h from each of three faces) the plane sum counts only three slabs
    where the solid is one octant: measured gamma 0.485 against the exact 0.997."""
    scene = _prepared(scenes.box((3 * H, 3 * H, 3 * H)))
    p = np.array([[1.8, 1.8, 1.8]]) * H
    m = peers.PlanesOnly()
    m.setup(scene, H, KERNEL)
    exact = Reference(scene.vertices, scene.faces, H, KERNEL).gamma(p)
    assert exact[0] > 0.99
    assert abs(m.gamma(p)[0] - exact[0]) > 0.4


def test_boundary_particles_converge_on_flat_wall(wall, wall_points):
    """Lattice dummy particles: measured max error 0.033 at h/2 and 0.0063 at h/4 (about 5x)."""
    pts, d = wall_points
    exact = 1.0 - get_kernel(KERNEL).K1_tail(d, H)
    err = {}
    for frac in (0.5, 0.25):
        m = peers.BoundaryParticles(frac)
        m.setup(wall, H, KERNEL)
        err[frac] = np.max(np.abs(m.gamma(pts) - exact))
        # the lattice fills the solid to depth h: particle count = layers x the face lattice
        assert m.memory_bytes() == m.particles.nbytes + m.volumes.nbytes
    assert err[0.25] < err[0.5] / 3
    assert err[0.25] < 0.01


def test_boundary_particles_volume_is_spacing_cubed(wall):
    m = peers.BoundaryParticles(0.5)
    m.setup(wall, H, KERNEL)
    assert np.allclose(m.volumes, 0.125 * H**3)
    dist, solid = peers.surface_query(wall, H).query(m.particles)
    assert solid.all() and np.all(dist < H)
    # 8h cube at spacing h/2: the particles within depth h form a shell 2 layers thick
    n_side = 16
    assert len(m.particles) == n_side**3 - (n_side - 4) ** 3


def test_grid_map_reproduces_reference_at_nodes_and_converges(wall, wall_points):
    pts, d = wall_points
    exact = 1.0 - get_kernel(KERNEL).K1_tail(d, H)
    ref = Reference(wall.vertices, wall.faces, H, KERNEL)
    err = {}
    for frac in (0.5, 0.25):
        for order in (1, 3):
            m = peers.GridMap(frac, order)
            m.setup(wall, H, KERNEL)
            err[frac, order] = np.max(np.abs(m.gamma(pts) - exact))
            # grid nodes near the top face are interpolated exactly
            nodes = m.lo + m.s * np.array([[i, j, k] for i in (30, 31) for j in (30, 32)
                                           for k in range(int(round((4 * H - m.lo[2]) / m.s)) - 2,
                                                          int(round((4 * H - m.lo[2]) / m.s)) + 3)], float)
            assert np.max(np.abs(m.gamma(nodes) - ref.gamma(nodes))) < 1e-12
    # measured: trilinear 0.058 -> 0.018, tricubic 0.034 -> 0.0031
    assert err[0.25, 1] < err[0.5, 1] / 2
    assert err[0.25, 3] < err[0.5, 3] / 5
    assert err[0.25, 3] < err[0.25, 1]


def test_grid_map_is_sparse_and_exact_far_from_surface(wall):
    m = peers.GridMap(0.25, 1)
    m.setup(wall, H, KERNEL)
    assert m.info["stored_blocks"] < m.info["blocks"]
    far = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 6.0], [100.0, 0.0, 0.0]])
    assert m.gamma(far).tolist() == [0.0, 1.0, 1.0]


def test_akinci_is_calibrated_to_a_full_support_on_the_wall(wall):
    """Akinci volumes make the boundary sum ~1 at the wall (rest density there), so gamma ~0 where the
    exact fluid fraction is 0.5 (measured -0.015..0.022 at h/4)."""
    rng = np.random.default_rng(2)
    on_wall = np.column_stack([rng.uniform(-1, 1, 60), rng.uniform(-1, 1, 60), np.full(60, 4 * H)])
    m = peers.Akinci(0.25)
    m.setup(wall, H, KERNEL)
    g = m.gamma(on_wall)
    assert np.all(np.abs(g) < 0.06)
    # one sample per h/4 cell of the 8h x 8h top face (32^2) plus 4 x 32 on its rim edges
    on_top = np.count_nonzero(np.abs(m.particles[:, 2] - 4 * H) < 1e-9)
    assert 0.9 * (32**2 + 128) < on_top < 1.1 * (32**2 + 128)


def test_exact_reference_method_equals_reference(wall, wall_points):
    pts, _ = wall_points
    m = peers.ExactReference()
    m.setup(wall, H, KERNEL)
    assert np.array_equal(m.gamma(pts), Reference(wall.vertices, wall.faces, H, KERNEL).gamma(pts))


def test_bad_points_are_refused(wall):
    m = peers.PlanesOnly()
    m.setup(wall, H, KERNEL)
    with pytest.raises(SphprepError, match="N, 3"):
        m.gamma(np.zeros((4, 2)))
    with pytest.raises(SphprepError, match="NaN"):
        m.gamma(np.array([[np.nan, 0.0, 0.0]]))
    with pytest.raises(SphprepError, match="order"):
        peers.GridMap(0.25, 2)
