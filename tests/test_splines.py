"""The runtime's table interpolation (sphprep.runtime.splines, sphprep.runtime.table_blocks) against
independent truth: scipy, polynomials, the baker's numpy evaluator (sphprep.bake.spline), geometry,
and the exact S1, S2 and vertex cones.

Tables store cubic B-spline coefficients (schema 2): the runtime evaluates them as they are, the
baker's prefilter makes them from node values. The compiled functions are called point by point."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy import ndimage

import meshgen
import runtime_blocks as rb
from sphprep.bake import tables as bake
from sphprep.bake.spline import EdgeLookup, GridStack, PlaneLookup, bspline_prefilter
from sphprep.exact.cone import cone_solid
from sphprep.exact.integrals import S1, S2, dS1
from sphprep.facade import default_tables
from sphprep.geometry import wedge_coords, wedge_distances
from sphprep.prep.scene import prepare_mesh
from sphprep.scene_file import orthogonal_octants
from sphprep.runtime.splines import bspline2, bspline3, hermite
from sphprep.runtime.table_blocks import OCTANT

RNG = np.random.default_rng(20240601)


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _runtime_spline(coef, lo, step, x):
    """(value (n,), gradient (n, ndim)) of the runtime's 2D or 3D B-spline at points x (n, ndim)."""
    inv = 1.0 / np.asarray(step, dtype=np.float64)  # the runtime takes reciprocal steps
    if coef.ndim == 2:
        out = np.array([bspline2(coef, lo[0], inv[0], lo[1], inv[1], *p) for p in x])
    else:
        out = np.array([bspline3(coef, lo, inv, *p) for p in x])
    return out[:, 0], out[:, 1:]


def test_prefilter_without_padding_is_scipy_mirror_filter():
    for shape in [(7,), (12, 9), (20, 15, 8)]:
        v = RNG.random(shape)
        ours = bspline_prefilter(v, tuple(range(len(shape))), pad=0)
        ref = ndimage.spline_filter(v, order=3, mode="mirror")
        assert np.max(np.abs(ours - ref)) < 1e-13


@pytest.mark.parametrize("ndim", [2, 3])
def test_runtime_splines_match_scipy_the_bake_evaluator_and_finite_differences(ndim):
    rng = np.random.default_rng(ndim * 10 + 3)
    shape = tuple(int(n) for n in rng.integers(8, 13, ndim))
    coef = bspline_prefilter(rng.random(shape), tuple(range(ndim)))
    lo = rng.normal(size=ndim)
    step = 0.1 + rng.random(ndim)
    n = 2000
    idx = np.stack([rng.uniform(1, s - 2.001, n) for s in shape], axis=1)
    x = lo + idx * step
    value, grad = _runtime_spline(coef, lo, step, x)
    ref = ndimage.map_coordinates(coef, idx.T, order=3, prefilter=False)
    assert np.max(np.abs(value - ref)) < 1e-12
    bv, bg = GridStack(coef[None], lo[None], step[None])(x)
    assert np.max(np.abs(value - bv)) < 1e-12 and np.max(np.abs(grad - bg)) < 1e-10
    eps = 1e-6
    # away from cell faces central differences are exact to O(eps^2)
    t = idx - np.floor(idx)
    inner = np.all((t > 1e-3) & (t < 1 - 1e-3), axis=1)
    for m in range(ndim):
        dx = np.zeros(ndim)
        dx[m] = eps
        fd = (_runtime_spline(coef, lo, step, x + dx)[0] - _runtime_spline(coef, lo, step, x - dx)[0]) / (2 * eps)
        assert np.max(np.abs(fd - grad[:, m])[inner]) < 1e-6


def test_cubic_reproduces_cubic_polynomials_up_to_the_domain_edge():
    # cubic B-splines reproduce cubics; the padded prefilter keeps that true next to the ends
    n = (14, 11, 9)
    lo, step = np.array([-1.0, 0.0, 2.0]), np.array([0.15, 0.1, 0.2])
    axes = [lo[m] + step[m] * np.arange(n[m]) for m in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    f = lambda x, y, z: 0.3 * x**3 - x * y * z + 2 * y**2 * z - z**3 + 0.5  # noqa: E731
    coef = bspline_prefilter(f(X, Y, Z), (0, 1, 2))
    pts = np.stack([RNG.uniform(a[1], a[-2], 2000) for a in axes], axis=1)
    v, g = _runtime_spline(coef, lo, step, pts)
    x, y, z = pts.T
    assert np.max(np.abs(v - f(x, y, z))) < 1e-9
    exact_grad = np.stack([0.9 * x**2 - y * z, -x * z + 4 * y * z, -x * y + 2 * y**2 - 3 * z**2], axis=1)
    assert np.max(np.abs(g - exact_grad)) < 1e-7


def test_plane_hermite_is_exact_for_cubics_and_clamps_outside():
    u = np.linspace(-1, 1, 17)
    f = lambda x: 0.5 - 0.6 * x + 0.1 * x**3  # noqa: E731  (decreasing on [-1, 1], in [0, 1])
    df = lambda x: -0.6 + 0.3 * x**2  # noqa: E731
    values, slopes, step = f(u), df(u), u[1] - u[0]
    xs = RNG.uniform(-1, 1, 2000)
    out = np.array([hermite(values, slopes * step, -1.0, 1.0 / step, x) for x in xs])
    assert np.max(np.abs(out[:, 0] - f(xs))) < 1e-13
    assert np.max(np.abs(out[:, 1] - df(xs))) < 1e-12
    bv, bg = PlaneLookup(values, slopes, -1.0, step)(xs)  # the baker's evaluator: the same numbers
    assert np.max(np.abs(out[:, 0] - bv)) < 1e-14 and np.max(np.abs(out[:, 1] - bg)) < 1e-12
    for x, want in ((-3.0, f(-1.0)), (2.0, f(1.0))):
        v, g = hermite(values, slopes * step, -1.0, 1.0 / step, x)
        assert v == pytest.approx(want) and g == 0.0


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


def test_edge_block_clamps_exactly_to_the_plane_table():
    # any monotone plane profile: where one plane covers the ball the edge must return the plane lookup itself
    u = np.linspace(-1, 1, 65)
    for h in (1.0, 0.25):
        base = rb.model_of(prepare_mesh(meshgen.box(), fluid="outside", h=h), default_tables("poly6", h=h))
        m = base._replace(plane_values=0.5 * (1 - u), plane_tangents=-0.5 * (u[1] - u[0]) * np.ones_like(u),
                          plane_lo=-1.0, plane_inv_step=1.0 / float(u[1] - u[0]))
        d2 = np.array([-0.4, 0.2, 0.9]) * h
        v, g1, g2 = rb.edge(m, [0, 0, 0], np.full(3, -1.2 * h), d2)
        assert np.allclose(v, 0.5 * (1 - d2 / h)) and np.allclose(g2, -0.5 / h) and np.all(g1 == 0)
        v, g1, g2 = rb.edge(m, [0, 0, 0], d2, np.full(3, -1.0 * h))
        assert np.allclose(v, 0.5 * (1 - d2 / h)) and np.allclose(g1, -0.5 / h) and np.all(g2 == 0)
        v, g1, g2 = rb.edge(m, [0, 0, 0], np.array([1.0, 0.3, 5.0]) * h, np.array([0.0, 1.0, -2.0]) * h)
        assert np.all(v == 0) and np.all(g1 == 0) and np.all(g2 == 0)


@pytest.fixture(scope="module")
def shipped():
    return default_tables("poly6", h=0.5)


@pytest.mark.parametrize("mesh, fluid", [(meshgen.box(), "outside"), (meshgen.triangle_prism(30.0), "outside"),
                                         (meshgen.triangle_prism(150.0), "inside"), (meshgen.pyramid(), "outside")])
def test_plane_and_edge_blocks_of_the_shipped_tables_are_exact_to_their_recorded_error(shipped, mesh, fluid):
    """S1 and S2 of every scene edge, as the runtime reads them from the shipped generic tables, against
    the exact integrals; the baker's numpy evaluator of the same coefficients agrees to rounding."""
    h = float(shipped.h)
    sc = prepare_mesh(mesh, fluid=fluid, h=h)
    model = rb.model_of(sc, shipped)
    d = np.concatenate([RNG.uniform(-1.1, 1.1, 400), [-1.0, 0.0, 1.0]]) * h
    v, g = rb.plane(model, d)
    assert np.max(np.abs(v - S1(d, "poly6", h))) <= shipped.entries["plane"].max_error + 1e-15
    assert np.max(np.abs(g - dS1(d, "poly6", h))) * h <= shipped.entries["plane"].attrs["max_grad_error"] + 1e-12
    p = shipped.entries["plane"]
    plane = PlaneLookup(p.values, p.extra["slope"], float(p.grid_lo[0]), float(p.grid_step[0]))
    bv, _ = plane(d / h)
    assert np.max(np.abs(v - bv)) < 1e-14
    e = shipped.entries["edge"]
    # an edge is active where its line is within h: points of the unit disk of its cross-section
    ids = RNG.integers(0, len(sc.edge_beta), 600)
    rad, phi = np.sqrt(RNG.uniform(0, 1, 600)), RNG.uniform(0, 2 * np.pi, 600)
    d1, d2 = (c * h for c in wedge_distances(sc.edge_beta[ids], rad * np.cos(phi), rad * np.sin(phi)))
    v, g1, g2 = rb.edge(model, ids, d1, d2)
    exact = S2(sc.edge_beta[ids], d1, d2, "poly6", h)
    assert np.max(np.abs(v - exact)) <= e.max_error + 1e-12
    bv, _, _ = EdgeLookup(GridStack(e.values[None], e.grid_lo[None], e.grid_step[None]), plane)(
        sc.edge_beta[ids], d1 / h, d2 / h)
    assert np.max(np.abs(v - np.clip(bv, 0, 1))) < 1e-12


def test_orthogonal_octants_agree_with_exact_cones_in_any_orientation():
    signs = np.array([[1 - 2 * ((o >> (2 - k)) & 1) for k in range(3)] for o in range(8)], float)
    for name, (rays, normals) in bake.ORTHOGONAL_CONES.items():
        for trial in range(3):
            rot = np.eye(3) if trial == 0 else _random_rotation(RNG)
            r, n = rays @ rot.T, normals @ rot.T
            solid = orthogonal_octants(r, n)
            assert solid is not None, name
            # far inside octant s of the normals' frame, |cone| is 0 or 1 exactly
            far = 3.0 * signs @ n
            truth = cone_solid(far, np.zeros(3), r, n, "poly6", 1.0)
            assert np.array_equal(solid, truth > 0.5), name
    # a non-orthogonal trihedral vertex (a 60 degree prism corner) is not one
    rays, normals = _prism_corner(np.radians(60.0))
    assert orthogonal_octants(rays, normals) is None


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
    f8 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    for name, (rays, normals) in bake.ORTHOGONAL_CONES.items():
        rot = _random_rotation(RNG)
        r, n = rays @ rot.T, normals @ rot.T
        solid = orthogonal_octants(r, n)
        apex = RNG.normal(size=3)
        m = SimpleNamespace(vertex_rotation=f8(n[None]), vertex_position=f8(apex[None]),
                            vertex_kind=np.array([OCTANT], np.int8), vertex_octants=solid[None].copy(),
                            octant=f8(e.values), octant_lo=f8(e.grid_lo), octant_inv_step=f8(1.0 / e.grid_step),
                            vertex_shape=np.array([-1]), shape_radius=np.zeros(1), shapes=np.zeros((1, 4, 4, 4)),
                            shape_lo=np.zeros((1, 3)), shape_inv_step=np.ones((1, 3)), inv_h=1.0)
        x = apex + RNG.uniform(-1.4, 1.4, (800, 3))
        v, g = rb.cone(m, np.zeros(len(x), np.int64), x)
        truth = cone_solid(x, apex, r, n, "poly6", 1.0)
        # at most four octant lookups are summed, each within the table's recorded error
        assert np.max(np.abs(v - truth)) <= 4 * e.max_error, name
        # gradient (world frame): central differences of the exact cone (no table involved)
        eps = 1e-5
        fd = np.stack([(cone_solid(x[:200] + eps * ax, apex, r, n, "poly6", 1.0)
                        - cone_solid(x[:200] - eps * ax, apex, r, n, "poly6", 1.0)) / (2 * eps)
                       for ax in np.eye(3)], axis=1)
        assert np.max(np.linalg.norm(g[:200] - fd, axis=1)) <= 4 * e.attrs["max_grad_error"] + 1e-6, name


def test_the_inlined_blocks_do_not_take_over_the_python_callable_ones(tmp_path):
    """The clean cells' always-inlined copies of the edge and cone blocks (no CPython wrapper) are
    made from the same Python functions as the blocks Python calls. numba names a cache file by the
    function's name and line, so a cached inlined copy would be loaded for the Python call and
    crash it. In a fresh cache: compile the inlined copies first, then call the blocks from Python
    (a subprocess, so that a crash fails this test alone), against the plane closed form. The
    blocks' arrays come from this process (a pickle), so that the subprocess compiles only the
    blocks, not the model build."""
    import os
    import pickle
    import subprocess
    import sys

    from sphprep.runtime import table_blocks as tb
    from sphprep.runtime.model import build_model

    m = build_model(prepare_mesh(meshgen.box(), fluid="outside", h=0.5), default_tables("poly6", h=0.5))
    args = tmp_path / "blocks.pkl"
    args.write_bytes(pickle.dumps((rb.fields(tb.edge, m, 3), rb.fields(tb.cone, m, 4))))
    script = f"""
import pickle, numba
from sphprep.exact.integrals import S1
from sphprep.runtime import table_blocks as tb
e_args, c_args = pickle.loads(open({str(args)!r}, "rb").read())
both = numba.njit(lambda e, c: (tb.edge_inlined(*e, 0, -0.6, 0.1), tb.cone_inlined(*c, 0, 0.1, 0.1, 0.1)))
inlined = both(e_args, c_args)
v, g1, g2 = tb.edge(*e_args, 0, -0.6, 0.1)
c = tb.cone(*c_args, 0, 0.1, 0.1, 0.1)
assert (v, g1, g2) == inlined[0] and c == inlined[1], (v, inlined)
assert abs(v - S1(0.1, "poly6", 0.5)) < 1e-6, v
print("ok")
"""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]
