"""The runtime evaluator (Algorithm 1) against the exact per-triangle reference.

With exact blocks (``integrals.ExactBlocks``) the evaluator's only error is the model's, which
docs/method.md §5 says is zero for one-sheet surfaces once every vertex has its residual, and the
second-sheet rule makes thin plates exact away from their rims. With tables the error is the
tables' interpolation error. Truth is always ``sphprep.exact.reference`` (exact to ~1e-12).
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

import meshgen
from sphprep import SphprepError
from sphprep.exact import reference
from sphprep.exact.core import cone_core, cone_core_active
from sphprep.facade import boundary_for, default_tables
from sphprep.runtime.evaluator import Boundary
from sphprep.exact.integrals import S1, S2, ExactBlocks, dS1, S2_grad
from sphprep.prep.scene import prepare_mesh

H = 0.3


def scene_of(mesh, fluid="outside", h=None):
    v, f = mesh
    return prepare_mesh(trimesh.Trimesh(v, f, process=False), fluid=fluid, h=h)


def band_points(sc, h, n, seed=0, fluid_only=False):
    """Uniform points in the bounding box grown by h, kept when within h of the surface."""
    rng = np.random.default_rng(seed)
    lo = sc.vertices.min(0) - h
    hi = sc.vertices.max(0) + h
    p = rng.uniform(lo, hi, (n * 4, 3))
    ref = reference.Reference(sc.vertices, sc.faces, h)
    g = ref.gamma(p)
    near = (g > 0) & (g < 1)
    if fluid_only:
        near &= g > 0.5
    return p[near][:n]


def exact_boundary(sc, h=H):
    return Boundary(sc, ExactBlocks(sc, "poly6", h))


SHAPES = {
    "box-obstacle": (meshgen.box(), "outside"),
    "box-container": (meshgen.box(), "inside"),
    "l-prism": (meshgen.l_prism(), "outside"),
    "l-prism-container": (meshgen.l_prism(), "inside"),
    "prism-30": (meshgen.triangle_prism(30.0), "outside"),
    "prism-150": (meshgen.triangle_prism(150.0), "outside"),
    "pyramid": (meshgen.pyramid(), "outside"),
    "pyramid-pit": (meshgen.pyramid(), "inside"),
    "octahedron": (meshgen.octahedron(), "outside"),
}


@pytest.mark.parametrize("name", list(SHAPES))
def test_exact_blocks_reproduce_reference(name):
    """Algorithm 1 + vertex residuals with exact blocks equals the exact integral (model error 0)."""
    mesh, fluid = SHAPES[name]
    sc = scene_of(mesh, fluid)
    b = exact_boundary(sc)
    pts = np.vstack([band_points(sc, H, 1500, seed=1), sc.vertex_position,
                     sc.edge_points.mean(axis=1), sc.facet_point])
    got = b.gamma(pts)
    want = reference.gamma(sc, pts, H)
    # 1e-15 from the plane and edge terms; the exact cone integral itself is good to ~2e-8 at
    # points within 1e-9 of one of its rays (measured), which bounds the vertex terms there
    assert np.max(np.abs(got - want)) < 5e-8, pts[np.argmax(np.abs(got - want))]


def test_thin_plate_second_sheet_rule_is_exact_away_from_rim():
    """A plate of thickness h/3: the far face is seen from behind; the rule gives the slab integral."""
    sc = scene_of(meshgen.box(hi=(3.0, 3.0, H / 3)))
    b = exact_boundary(sc)
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(1.0, 2.0, (4000, 2)), rng.uniform(-1.2 * H, H / 3 + 1.2 * H, 4000)]
    got = b.gamma(pts)
    want = reference.gamma(sc, pts, H)
    assert np.max(np.abs(got - want)) < 1e-10
    # and the closed form of the slab for a particle above the plate: S1(d_top) + S1(d_bottom) - 1
    z = np.array([H / 3 + 0.1, H / 3 + 0.25])
    slab = S1(z - H / 3, "poly6", H) + S1(-z, "poly6", H) - 1.0
    got = b.gamma_solid(np.c_[np.full(2, 1.5), np.full(2, 1.5), z])
    assert np.allclose(got, slab, atol=1e-12)


def test_order_independence():
    """Permuting faces (hence facets, edges and vertices in the file) changes nothing beyond 1e-12."""
    v, f = meshgen.l_prism()
    rng = np.random.default_rng(5)
    sc1 = scene_of((v, f))
    perm = rng.permutation(len(f))
    vperm = rng.permutation(len(v))
    inv = np.argsort(vperm)
    sc2 = scene_of((v[vperm], inv[f[perm]]))
    pts = band_points(sc1, H, 3000, seed=6)
    g1 = exact_boundary(sc1).gamma(pts)
    g2 = exact_boundary(sc2).gamma(pts)
    assert np.max(np.abs(g1 - g2)) < 1e-12


def test_pose_invariance():
    """Moving the body and the particles together changes nothing; gradients rotate with the body."""
    sc = scene_of(meshgen.pyramid())
    b = exact_boundary(sc)
    pts = band_points(sc, H, 2000, seed=7)
    r0 = b.evaluate(pts, gradient=True)
    q, _ = np.linalg.qr(np.random.default_rng(8).normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    t = np.array([1e3, -2e3, 5e2])
    b.set_pose(q, t)
    r1 = b.evaluate(pts @ q.T + t, gradient=True)
    assert np.max(np.abs(r1.gamma - r0.gamma)) < 1e-10
    assert np.max(np.abs(r1.gradient - r0.gradient @ q.T)) < 1e-8


def test_gradient_matches_finite_differences_and_reference():
    sc = scene_of(meshgen.l_prism())
    b = exact_boundary(sc)
    pts = band_points(sc, H, 400, seed=9, fluid_only=True)
    g = b.gamma_gradient(pts)
    eps = 1e-6
    fd = np.stack([(b.gamma(pts + eps * e) - b.gamma(pts - eps * e)) / (2 * eps) for e in np.eye(3)], axis=1)
    assert np.max(np.abs(g - fd)) < 1e-6
    ref = reference.gamma_gradient(sc, pts, H)
    assert np.max(np.abs(g - ref)) < 1e-7


def test_continuity_along_paths():
    """No jump when features enter or leave the sphere: the evaluator's largest step change on
    fine paths is no larger than the exact reference's own on the same steps (+ tiny slack)."""
    sc = scene_of(meshgen.pyramid(), "inside")
    b = exact_boundary(sc)
    rng = np.random.default_rng(11)
    starts = band_points(sc, H, 40, seed=12)
    dirs = rng.normal(size=(40, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    step = 1e-3 * H
    s = np.arange(-600, 600) * step
    pts = (starts[:, None, :] + s[None, :, None] * dirs[:, None, :]).reshape(-1, 3)
    got = b.gamma(pts).reshape(40, -1)
    want = reference.gamma(sc, pts, H).reshape(40, -1)
    jump = np.max(np.abs(np.diff(got, axis=1)))
    ref_jump = np.max(np.abs(np.diff(want, axis=1)))
    assert jump <= ref_jump * 1.0001 + 1e-10


def test_penetration_and_surface_points_are_finite_and_flagged():
    sc = scene_of(meshgen.box(lo=(-4.0, -4.0, -4.0), hi=(1.0, 1.0, 1.0)))
    b = exact_boundary(sc)
    pts = np.array([[-1.5, -1.5, -1.5],  # deep inside: no active feature
                    [0.5, 0.5, 1.0], [1.0, 1.0, 0.5], [1.0, 1.0, 1.0],  # on a face, an edge, a vertex
                    [0.5, 0.5, 1.0 - 0.01 * H], [0.5, 0.5, 1.0 - 10 * H],  # behind the wall
                    [0.5, 0.5, 5.0]])  # far outside
    r = b.evaluate(pts, gradient=True, diagnostics=True)
    assert np.all(np.isfinite(r.gamma)) and np.all(np.isfinite(r.gradient))
    assert np.all((r.gamma >= 0) & (r.gamma <= 1))
    assert np.allclose(r.gamma, reference.gamma(sc, pts, H), atol=1e-9)
    assert list(r.diagnostics["inside"]) == [True, False, False, False, True, True, False]
    assert list(r.diagnostics["planes"]) == [0, 1, 2, 3, 1, 0, 0]
    assert list(r.diagnostics["edges"]) == [0, 0, 1, 3, 0, 0, 0]


def test_nan_positions_are_refused():
    sc = scene_of(meshgen.box())
    b = exact_boundary(sc)
    with pytest.raises(SphprepError, match="NaN or inf"):
        b.gamma(np.array([[0.0, 0.0, np.nan]]))


def test_float32_input_accepted():
    sc = scene_of(meshgen.box(), "inside")
    b = exact_boundary(sc)
    pts = band_points(sc, H, 500, seed=13)
    g64 = b.gamma(pts)
    g32 = b.gamma(pts.astype(np.float32))
    assert g32.dtype == np.float64
    assert np.max(np.abs(g32 - b.gamma(pts.astype(np.float32).astype(np.float64)))) == 0.0
    assert np.max(np.abs(g32 - g64)) < 1e-5


def test_cone_core_plus_residual_is_exact_at_a_box_corner():
    """cone_core (the baker's entry point) + C_v reproduces the exact cone integral."""
    from sphprep.exact.cone import cone_solid

    rays = np.array([[0, -1.0, 0], [0, 0, -1.0], [-1.0, 0, 0]])
    normals = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    convex = np.ones(3, bool)
    betas = np.full(3, np.pi / 2)

    def plane(d):
        return S1(d, "poly6", H), dS1(d, "poly6", H)

    def wedge(k, d1, d2):
        g1, g2 = S2_grad(betas[k], d1, d2, "poly6", H)
        return S2(betas[k], d1, d2, "poly6", H), g1, g2

    rng = np.random.default_rng(14)
    x = rng.uniform(-1.5 * H, 1.5 * H, (3000, 3))
    value, _ = cone_core(x, np.zeros(3), rays, normals, convex, betas, H, plane, wedge)
    _, _, active = cone_core_active(x, np.zeros(3), rays, normals, convex, H, plane, wedge)
    exact = cone_solid(x, np.zeros(3), rays, normals, "poly6", H)
    r = np.linalg.norm(x, axis=1)
    # where no cone feature is active the ball misses the cone: exact is 0 or 1 and C_v is 0 by rule
    assert np.all(np.minimum(np.abs(exact[~active]), np.abs(exact[~active] - 1.0)) < 1e-12)
    # outside the ball of radius h around the corner the core alone is exact (docs/method.md §3)
    far = active & (r > H * (1 + 1e-9))
    assert far.sum() > 500
    assert np.max(np.abs((value - exact)[far])) < 1e-9
    # inside it the residual is a genuine correction, not noise
    assert np.max(np.abs((value - exact)[r < 0.5 * H])) > 1e-3


# ---- with tables: the error is the tables' interpolation error ---------------------------
@pytest.fixture(scope="module")
def l_prism_with_tables():
    from sphprep import bake_tables

    sc = scene_of(meshgen.l_prism(), "outside", h=H)
    return sc, bake_tables(H, scene=sc, progress=None)


def test_scene_tables_meet_1e_4_on_the_l_prism(l_prism_with_tables):
    sc, tables = l_prism_with_tables
    pts = np.vstack([band_points(sc, H, 6000, seed=21), sc.vertex_position, sc.edge_points.mean(axis=1)])
    err = np.abs(boundary_for(sc, tables).gamma(pts) - reference.gamma(sc, pts, H))
    assert err.max() < 1e-4


def test_generic_tables_meet_1e_3_on_box_scenes():
    for mesh, fluid in ((meshgen.box(), "inside"), (meshgen.l_prism(), "outside"),
                        (meshgen.l_prism(), "inside")):
        sc = scene_of(mesh, fluid, h=H)
        pts = np.vstack([band_points(sc, H, 4000, seed=22), sc.vertex_position])
        err = np.abs(boundary_for(sc).gamma(pts) - reference.gamma(sc, pts, H))
        assert err.max() < 1e-3, (fluid, err.max())


def test_table_gradient_consistent_with_gamma_and_reference(l_prism_with_tables):
    sc, tables = l_prism_with_tables
    b = boundary_for(sc, tables)
    pts = band_points(sc, H, 500, seed=23, fluid_only=True)
    g = b.gamma_gradient(pts)
    eps = 1e-5 * H
    fd = np.stack([(b.gamma(pts + eps * e) - b.gamma(pts - eps * e)) / (2 * eps) for e in np.eye(3)], axis=1)
    # the interpolants are C2 inside cells; a central difference straddling a feature's entry
    # into the sphere sees the tables' own error divided by the step, so compare robustly
    assert np.quantile(np.abs(g - fd).max(axis=1), 0.99) < 1e-3 / H
    ref = reference.gamma_gradient(sc, pts, H)
    assert np.max(np.abs(g - ref)) < 2e-3 / H


def test_kernel_or_h_mismatch_is_refused():
    sc = scene_of(meshgen.box(), "inside", h=H)
    with pytest.raises(SphprepError, match="h"):
        boundary_for(sc, default_tables("poly6", h=2 * H))


def test_generic_tables_warn_about_vertices_they_cannot_correct():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        boundary_for(scene_of(meshgen.box(), "inside", h=H))  # all corners orthogonal: no warning
    with pytest.warns(UserWarning, match="5 of 5 shared vertices"):
        b = boundary_for(scene_of(meshgen.pyramid(), "outside", h=H), exact_cones=False)
    assert b.uncovered_vertices == 5


def test_generic_tables_with_exact_cones_are_accurate_at_non_orthogonal_vertices():
    """The default: plane and edge terms from the shipped tables, the pyramid's five vertex cones
    integrated exactly; the error is the tables' again."""
    import warnings

    sc = scene_of(meshgen.pyramid(), "outside", h=H)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        b = boundary_for(sc)
    assert b.exact_cone_vertices == 5 and b.uncovered_vertices == 0
    pts = np.vstack([band_points(sc, H, 3000, seed=31), sc.vertex_position])
    err = np.abs(b.gamma(pts) - reference.gamma(sc, pts, H))
    assert err.max() < 1e-4


def test_kernel_mismatch_between_request_and_tables_is_refused():
    sc = scene_of(meshgen.box(), "inside", h=H)
    with pytest.raises(SphprepError, match="cubic"):
        boundary_for(sc, default_tables("poly6", h=H), kernel="cubic")
    assert boundary_for(sc, default_tables("cubic", h=H), kernel="cubic").kernel == "cubic"
