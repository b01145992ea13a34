"""Runtime interpolation (sphprep.runtime.lookup) against independent truth: scipy, polynomials, geometry, exact cones.

Tables store cubic B-spline coefficients (schema 2): the runtime's GridStack evaluates them as they are,
the baker's prefilter (sphprep.bake.spline) makes them from node values."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from sphprep.bake import tables as bake
from sphprep.bake.spline import bspline_prefilter
from sphprep.exact.cone import cone_solid
from sphprep.geometry import sector_angles, wedge_coords, wedge_distances
from sphprep.runtime.lookup import EdgeLookup, GridStack, OctantLookup, PlaneLookup, orthogonal_octants

RNG = np.random.default_rng(20240601)


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def test_prefilter_without_padding_is_scipy_mirror_filter():
    for shape in [(7,), (12, 9), (20, 15, 8)]:
        v = RNG.random(shape)
        ours = bspline_prefilter(v, tuple(range(len(shape))), pad=0)
        ref = ndimage.spline_filter(v, order=3, mode="mirror")
        assert np.max(np.abs(ours - ref)) < 1e-13


@pytest.mark.parametrize("ndim", [1, 2, 3])
def test_gridstack_matches_scipy_and_finite_differences(ndim):
    order = 3
    rng = np.random.default_rng(ndim * 10 + order)
    shape = (2,) + tuple(int(n) for n in rng.integers(8, 13, ndim))
    values = rng.random(shape)
    lo = rng.normal(size=(2, ndim))
    step = 0.1 + rng.random((2, ndim))
    coefs = np.stack([bspline_prefilter(values[k], tuple(range(ndim))) for k in range(2)])
    grid = GridStack(coefs, lo, step)
    n = 3000
    which = rng.integers(0, 2, n)
    idx = np.stack([rng.uniform(1, s - 2.001, n) for s in shape[1:]], axis=1)
    x = lo[which] + idx * step[which]
    value, grad = grid(x, which)
    ref = np.empty(n)
    for k in range(2):
        m = which == k
        ref[m] = ndimage.map_coordinates(coefs[k], idx[m].T, order=order, prefilter=False)
    assert np.max(np.abs(value - ref)) < 1e-12
    eps = 1e-6
    # away from cell faces central differences are exact to O(eps^2)
    t = idx - np.floor(idx)
    inner = np.all((t > 1e-3) & (t < 1 - 1e-3), axis=1)
    for m in range(ndim):
        dx = np.zeros(ndim)
        dx[m] = eps
        vp, _ = grid(x + dx, which)
        vm, _ = grid(x - dx, which)
        fd = (vp - vm) / (2 * eps)
        assert np.max(np.abs(fd - grad[:, m])[inner]) < 1e-6


def test_cubic_reproduces_cubic_polynomials_up_to_the_domain_edge():
    # cubic B-splines reproduce cubics; the padded prefilter keeps that true next to the ends
    n = (14, 11, 9)
    lo, step = np.array([-1.0, 0.0, 2.0]), np.array([0.15, 0.1, 0.2])
    axes = [lo[m] + step[m] * np.arange(n[m]) for m in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    f = lambda x, y, z: 0.3 * x**3 - x * y * z + 2 * y**2 * z - z**3 + 0.5  # noqa: E731
    grid = GridStack(bspline_prefilter(f(X, Y, Z), (0, 1, 2))[None], lo, step)
    pts = np.stack([RNG.uniform(a[1], a[-2], 4000) for a in axes], axis=1)
    v, g = grid(pts)
    x, y, z = pts.T
    assert np.max(np.abs(v - f(x, y, z))) < 1e-9
    exact_grad = np.stack([0.9 * x**2 - y * z, -x * z + 4 * y * z, -x * y + 2 * y**2 - 3 * z**2], axis=1)
    assert np.max(np.abs(g - exact_grad)) < 1e-7


def test_plane_hermite_is_exact_for_cubics_and_clamps_outside():
    u = np.linspace(-1, 1, 17)
    f = lambda x: 0.5 - 0.6 * x + 0.1 * x**3  # noqa: E731  (decreasing on [-1, 1])
    df = lambda x: -0.6 + 0.3 * x**2  # noqa: E731
    plane = PlaneLookup(f(u), df(u), -1.0, u[1] - u[0])
    xs = RNG.uniform(-1, 1, 2000)
    v, g = plane(xs)
    assert np.max(np.abs(v - f(xs))) < 1e-13
    assert np.max(np.abs(g - df(xs))) < 1e-12
    v, g = plane(np.array([-3.0, 2.0]))
    assert v[0] == pytest.approx(f(-1.0)) and v[1] == pytest.approx(f(1.0)) and np.all(g == 0.0)


def test_wedge_coordinates_are_the_cross_section_position():
    # independent geometry: two unit normals at angle pi - beta, symmetric about the bisector m = (1, 0)
    for beta in [1e-4, 0.3, np.pi / 2, 2.5, np.pi - 1e-5]:
        half = 0.5 * (np.pi - beta)
        n1 = np.array([np.cos(half), np.sin(half)])
        n2 = np.array([np.cos(half), -np.sin(half)])
        p = RNG.uniform(-1, 1, (500, 2))
        d1, d2 = p @ n1, p @ n2
        a, b = wedge_coords(beta, d1, d2)
        # rounding of d1 +- d2 is amplified by 1 / sin(beta/2) and 1 / cos(beta/2), nothing else
        assert np.max(np.abs(a - p[:, 0])) < 1e-15 / np.sin(beta / 2) + 1e-15
        assert np.max(np.abs(b - p[:, 1])) < 1e-15 / np.cos(beta / 2) + 1e-15
        e1, e2 = wedge_distances(beta, a, b)
        assert np.max(np.abs(e1 - d1)) < 1e-14 and np.max(np.abs(e2 - d2)) < 1e-14


def test_edge_lookup_clamps_exactly_to_the_plane_table():
    u = np.linspace(-1, 1, 65)
    s1 = 0.5 * (1 - u)  # any monotone profile: the clamp must return the plane lookup itself
    plane = PlaneLookup(s1, -0.5 * np.ones_like(u), -1.0, u[1] - u[0])
    grid = GridStack(np.full((1, 9, 9, 6), 0.3), np.array([0, -1.5, -0.5]), np.array([np.pi / 4, 0.375, 0.3]))
    edge = EdgeLookup(grid, plane)
    d2 = np.array([-0.4, 0.2, 0.9])
    v, g1, g2 = edge(np.full(3, 1.0), np.full(3, -1.2), d2)
    assert np.allclose(v, 0.5 * (1 - d2)) and np.allclose(g2, -0.5) and np.all(g1 == 0)
    v, g1, g2 = edge(np.full(3, 1.0), d2, np.full(3, -1.0))
    assert np.allclose(v, 0.5 * (1 - d2)) and np.allclose(g1, -0.5) and np.all(g2 == 0)
    v, g1, g2 = edge(np.full(3, 1.0), np.array([1.0, 0.3, 5.0]), np.array([0.0, 1.0, -2.0]))
    assert np.all(v == 0) and np.all(g1 == 0) and np.all(g2 == 0)


def test_orthogonal_octants_agree_with_exact_cones_in_any_orientation():
    signs = np.array([[1 - 2 * ((o >> (2 - k)) & 1) for k in range(3)] for o in range(8)], float)
    for name, (rays, normals) in bake.ORTHOGONAL_CONES.items():
        for trial in range(3):
            rot = np.eye(3) if trial == 0 else _random_rotation(RNG)
            r, n = rays @ rot.T, normals @ rot.T
            solid = orthogonal_octants(r, n, sector_angles(r, n))
            assert solid is not None, name
            # far inside octant s of the normals' frame, |cone| is 0 or 1 exactly
            far = 3.0 * signs @ n
            truth = cone_solid(far, np.zeros(3), r, n, "poly6", 1.0)
            assert np.array_equal(solid, truth > 0.5), name
    # a non-orthogonal trihedral vertex (a 60 degree prism corner) is not one
    rays, normals = _prism_corner(np.radians(60.0))
    assert orthogonal_octants(rays, normals, sector_angles(rays, normals)) is None


def _prism_corner(angle):
    """Bottom corner of a right prism (solid above z = 0, inside the wedge from e to f of the given angle)."""
    e = np.array([1.0, 0.0, 0.0])
    f = np.array([np.cos(angle), np.sin(angle), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    rays = np.array([f, e, up])
    normals = np.array([-up, np.cross(e, up), np.cross(up, f)])
    # each facet k is swept counter-clockwise about its normal from ray k to ray k + 1
    assert all(np.dot(np.cross(rays[k], rays[(k + 1) % 3]), normals[k]) > 0 for k in range(3))
    return rays, normals


@pytest.fixture(scope="module")
def octant_table():
    ctx = bake._Context("poly6", "float64", 600, np.random.default_rng(3), None)
    return bake.bake_octant(ctx, 12, 1.0, 1.43)


def test_octant_sums_give_every_orthogonal_cone(octant_table):
    e = octant_table
    lookup = OctantLookup(GridStack(e.values[None], e.grid_lo, e.grid_step))
    for name, (rays, normals) in bake.ORTHOGONAL_CONES.items():
        rot = _random_rotation(RNG)
        r, n = rays @ rot.T, normals @ rot.T
        solid = orthogonal_octants(r, n, sector_angles(r, n))
        x = RNG.uniform(-1.4, 1.4, (1500, 3))
        local = x @ n.T  # signed distances to the three planes
        v, g = lookup(local, np.tile(solid, (len(x), 1)))
        truth = cone_solid(x, np.zeros(3), r, n, "poly6", 1.0)
        # at most four octant lookups are summed, each within the table's recorded error
        assert np.max(np.abs(v - truth)) <= 4 * e.max_error, name
        # gradient: central differences of the exact cone (no table involved)
        eps = 1e-5
        fd = np.stack([(cone_solid(x[:200] + eps * ax, np.zeros(3), r, n, "poly6", 1.0)
                        - cone_solid(x[:200] - eps * ax, np.zeros(3), r, n, "poly6", 1.0)) / (2 * eps)
                       for ax in np.eye(3)], axis=1)
        world = g[:200] @ n  # d/dx of p = n x
        assert np.max(np.linalg.norm(world - fd, axis=1)) <= 4 * e.attrs["max_grad_error"] + 1e-6, name
