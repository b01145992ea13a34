"""Baking: every table against exact blocks off the grid, supports, tol control and scene leave-outs."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

import meshgen
from sphprep import SphprepError
from sphprep.bake import tables as bake
from sphprep.exact import kernels
from sphprep.exact.cone import cone_solid, cone_solid_grad
from sphprep.exact.integrals import S2, S2_and_grad
from sphprep.bake.spline import EdgeLookup, GridStack, PlaneLookup
from sphprep.exact.integrals import ExactBlocks
from sphprep.geometry import wedge_distances
from sphprep.prep.scene import prepare_mesh
import runtime_blocks as rb

SMALL = {"plane": 128, "edge": (12, 16), "octant": 12, "slice": 16, "vertex": 10}
H = 0.2


@pytest.fixture(scope="module")
def generic():
    return bake.bake_tables(H, kernel="poly6", resolution=SMALL, validation=1500, seed=1)


def _plane_lookup(tables):
    p = tables.entries["plane"]
    return PlaneLookup(p.values, p.extra["slope"], p.grid_lo[0], p.grid_step[0])


def _s1_quadrature(kernel, d):
    """S1 by independent quadrature: the slab at height z carries 2 pi int_|z|^1 W(r) r dr."""
    k = kernels.get(kernel)
    slab = lambda z: 2 * np.pi * integrate.quad(lambda r: float(k.W(r)) * r, abs(z), 1.0, epsabs=1e-14)[0]  # noqa
    return np.array([integrate.quad(slab, x, 1.0, epsabs=1e-13, limit=200)[0] for x in d])


@pytest.mark.parametrize("kernel", ["poly6", "wendland"])
def test_plane_table_against_independent_quadrature_and_monotone(kernel):
    ctx = bake._Context(kernel, "float64", 500, np.random.default_rng(2), None)
    plane = bake.bake_plane(ctx, 64)
    lookup = PlaneLookup(plane.values, plane.extra["slope"], -1.0, plane.grid_step[0])
    u = np.random.default_rng(5).uniform(-1, 1, 60)
    truth = _s1_quadrature(kernel, u)
    if kernel == "poly6":  # closed form: 315/256 int_u^1 (1 - z^2)^4 dz
        closed = 315 / 256 * (128 / 315 - (u - 4 * u**3 / 3 + 6 * u**5 / 5 - 4 * u**7 / 7 + u**9 / 9))
        assert np.max(np.abs(closed - truth)) < 1e-12
    assert np.max(np.abs(lookup(u)[0] - truth)) <= 1.5 * plane.max_error
    # cubic Hermite with exact slopes is fourth order: doubling the resolution divides the error by ~16
    finer = bake.bake_plane(ctx, 128)
    assert finer.max_error < plane.max_error / 10
    fine = np.linspace(-1.2, 1.2, 20001)
    v, g = lookup(fine)
    assert np.all(np.diff(v) <= 0) and np.all(g <= 0) and v[0] == 1.0 and v[-1] == 0.0
    assert plane.attrs["monotone"]


def test_generic_edge_table_against_exact_s2_off_grid(generic):
    e = generic.entries["edge"]
    rng = np.random.default_rng(11)
    n = 1200
    # uniform betas plus the two hard ends, positions in the unit disk (what an active edge needs)
    beta = np.concatenate([rng.uniform(0, np.pi, n // 2), 10 ** rng.uniform(-5, -1, n // 4),
                           np.pi - 10 ** rng.uniform(-5, -1, n // 4)])
    r, t = np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
    d1, d2 = wedge_distances(beta, r * np.cos(t), r * np.sin(t))
    lookup = EdgeLookup(GridStack(e.values[None], e.grid_lo, e.grid_step), _plane_lookup(generic))
    v, g1, g2 = lookup(beta, d1, d2)
    ev, eg1, eg2 = S2_and_grad(beta, d1, d2, "poly6", 1.0)
    assert np.max(np.abs(v - ev)) <= 1.5 * e.max_error
    assert np.sqrt(np.mean((v - ev) ** 2)) <= 1.5 * e.rms_error
    # gradients as cross-section vectors (the d-space partials grow like 1/cos(beta/2), the vector does not)
    s, c = np.sin(beta / 2), np.cos(beta / 2)
    gerr = np.hypot((g1 - eg1 + g2 - eg2) * s, (g1 - eg1 - g2 + eg2) * c)
    assert np.max(gerr) <= 1.5 * e.attrs["max_grad_error"]
    # near-flat folds stay accurate in value: pi - beta = 1e-5
    near_pi = beta > np.pi - 1e-4
    assert np.max(np.abs(v - ev)[near_pi]) <= e.max_error


def test_edge_table_stores_validated_bspline_coefficients(generic):
    e = generic.entries["edge"]
    assert e.stored == "bspline3_coefficients" and e.attrs["n_validation"] == 1500
    assert not any(k.endswith(("_linear", "_cubic")) for k in e.attrs)
    # the stored array is the coefficients, not the node values: they differ where S2 curves
    lo, step = e.grid_lo, e.grid_step
    j = np.array([e.shape[0] // 2, e.shape[1] // 2, 3])
    node = lo + j * step
    d1, d2 = wedge_distances(node[0], node[1], node[2])
    value = S2(node[0], d1, d2, "poly6", 1.0)
    v, _ = GridStack(e.values[None], lo, step)(node[None])
    assert abs(v[0] - value) <= 1.5 * e.max_error and e.values[tuple(j)] != pytest.approx(value, abs=1e-9)


def test_octant_table_against_exact_cone(generic):
    e = generic.entries["octant"]
    x = np.random.default_rng(12).uniform(-1, 1, (1500, 3))
    v, g = GridStack(e.values[None], e.grid_lo, e.grid_step)(x)
    truth = cone_solid(x, np.zeros(3), bake.OCTANT_RAYS, bake.OCTANT_NORMALS, "poly6", 1.0)
    grad = cone_solid_grad(x, np.zeros(3), bake.OCTANT_RAYS, bake.OCTANT_NORMALS, "poly6", 1.0)
    assert np.max(np.abs(v - truth)) <= 1.5 * e.max_error
    assert np.max(np.linalg.norm(g - grad, axis=1)) <= 1.5 * e.attrs["max_grad_error"]
    # clamping a coordinate to [-1, 1] is exact: beyond -1 the ball lies inside that half-space
    y = x.copy()
    y[:, 0] = -1.0 - np.abs(x[:, 0])
    z = y.copy()
    z[:, 0] = -1.0
    yt = cone_solid(y[:50], np.zeros(3), bake.OCTANT_RAYS, bake.OCTANT_NORMALS, "poly6", 1.0)
    zt = cone_solid(z[:50], np.zeros(3), bake.OCTANT_RAYS, bake.OCTANT_NORMALS, "poly6", 1.0)
    assert np.max(np.abs(yt - zt)) < 1e-12


def test_orthogonal_supports_measured_corners_h_saddles_sqrt2(generic):
    e = generic.entries["octant"]
    # box corners: C_v vanishes beyond h (margin 0.01); L saddles reach sqrt(2) h
    assert e.attrs["support_corner"] == pytest.approx(1.01)
    assert e.attrs["residual_extent"]["convex corner"] <= 1.0 + 1e-9
    assert np.sqrt(2) - 2e-3 <= e.attrs["residual_extent"]["L saddle"] <= np.sqrt(2) + 1e-9
    assert np.sqrt(2) < e.attrs["support_saddle"] <= 1.45
    rays, normals = bake.ORTHOGONAL_CONES["L saddle"]
    convex, betas = bake.cone_edges(rays, normals)
    # beyond h at the saddle: inside the fluid column x, y > 0 below the top face both top edges are within h,
    # the vertical edge is not, and the plane/edge sum alone is far off (C_v ~ 0.6)
    inside = np.array([[0.9, 0.9, -0.3], [0.97, 0.97, -0.1]])
    c_in = bake.residual_samples("poly6", rays, normals, convex, betas, inside)
    assert np.all(np.linalg.norm(inside, axis=1) > 1.2) and np.all(np.abs(c_in) > 0.3)
    # and zero on random points beyond the recorded support
    rng = np.random.default_rng(13)
    v = rng.normal(size=(3000, 3))
    far = v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(e.attrs["support_saddle"], 2.5, 3000)[:, None]
    for name in ("L saddle", "convex corner", "concave corner"):
        rays, normals = bake.ORTHOGONAL_CONES[name]
        convex, betas = bake.cone_edges(rays, normals)
        assert np.max(np.abs(bake.residual_samples("poly6", rays, normals, convex, betas, far))) < 1e-10


def test_generic_tables_cover_box_and_l_prism_through_table_blocks(generic):
    for mesh, n_saddles in ((meshgen.box(), 0), (meshgen.l_prism(), 2)):
        sc = prepare_mesh(mesh, fluid="outside")
        model = rb.model_of(sc, generic.with_h(H))
        support = rb.vertex_support(model)
        assert np.all(support > 0)  # every vertex of an axis-aligned polyhedron is covered
        assert np.sum(support > 1.2 * H) == n_saddles
        rng = np.random.default_rng(14)
        vid = rng.integers(0, len(sc.vertex_position), 600)
        pts = sc.vertex_position[vid] + rng.uniform(-1, 1, (600, 3)) * H
        v, g = rb.cone(model, vid, pts)
        ve, ge = ExactBlocks(sc, "poly6", H).cone(vid, pts)
        assert np.max(np.abs(v - ve)) <= 4 * generic.entries["octant"].max_error


def test_tol_grows_resolution_until_met_and_says_when_it_cannot(monkeypatch):
    # a single open triangle needs only the plane table, which makes this quick
    plate = prepare_mesh((np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]])), allow_open=True)
    t = bake.bake_tables(1.0, kernel="poly6", scene=plate, tol=1e-11, validation=400)
    p = t.entries["plane"]
    assert p.max_error <= 1e-11 and p.attrs["tol_met"] and p.attrs["resolution"][0] > 256
    monkeypatch.setattr(bake, "MAX_TABLE_NODES", 5000)
    t = bake.bake_tables(1.0, kernel="poly6", scene=plate, tol=1e-17, validation=400)
    p = t.entries["plane"]
    assert not p.attrs["tol_met"] and p.shape[0] <= 5000 and p.max_error > 1e-17
    assert any("plane table: tol 1e-17 not met" in note and f"{p.max_error:.3g}" in note for note in t.left_out)


def _scene_bake(mesh, fluid="outside", tol=None, **kw):
    sc = prepare_mesh(mesh, fluid=fluid, **kw)
    return sc, bake.bake_tables(H, kernel="poly6", scene=sc, resolution=SMALL, validation=300, tol=tol)


def test_box_needs_one_beta_and_the_octant_table():
    sc, t = _scene_bake(meshgen.box())
    info = t.info["scene"]
    assert info["edge_betas_deg"] == pytest.approx([90.0]) and info["vertex_shapes"] == 1
    # box corners are orthogonal: the octant table serves them (finer than a shape table), no shape table
    assert sorted(k for k in t.entries if k != "plane") == ["edges/slice_000", "octant"]
    assert info["vertices_octant"] == 8 and info["vertex_shapes_tabulated"] == 0
    assert np.all(t.scene_map["vertex_shape"] == -1) and np.all(t.scene_map["edge_slice"] == 0)
    assert any("the octant table serves them" in n for n in t.left_out)
    _check_scene_blocks(sc, t)


def test_hex_prism_needs_two_betas_and_one_vertex_shape():
    sc, t = _scene_bake(meshgen.prism([(np.cos(a), np.sin(a)) for a in np.arange(6) * np.pi / 3]))
    info = t.info["scene"]
    assert info["edge_betas_deg"] == pytest.approx([90.0, 120.0]) and info["vertex_shapes"] == 1
    assert [k for k in t.entries if k.startswith("vertices/")] == ["vertices/shape_000"]
    assert "octant" not in t.entries and info["vertices_octant"] == 0
    assert np.all(t.scene_map["vertex_shape"] == 0)
    assert t.entries["vertices/shape_000"].attrs["vertices"] == 12
    # every vertex's rotation is proper and maps its cone onto the shared shape's
    rot = t.scene_map["vertex_rotation"]
    assert np.allclose(np.linalg.det(rot), 1.0) and np.allclose(rot @ rot.transpose(0, 2, 1), np.eye(3))
    _check_scene_blocks(sc, t)


def test_l_prism_tri_prism_and_leave_out_reports():
    sc, t = _scene_bake(meshgen.l_prism(), fluid="inside")
    assert t.info["scene"]["edge_betas_deg"] == pytest.approx([90.0])
    assert t.info["scene"]["vertex_shapes"] == 2  # box-like corners and the two saddles
    assert t.info["scene"]["vertices_octant"] == 12 and not any(k.startswith("vertices/") for k in t.entries)
    octant = t.entries["octant"].attrs  # both served by the octant table, each with its own support
    assert octant["support_corner"] == pytest.approx(1.01) and np.sqrt(2) < octant["support_saddle"] <= 1.45
    _check_scene_blocks(sc, t)
    sc, t = _scene_bake(meshgen.triangle_prism(30.0))
    # isosceles apex 30 deg, base angles 75 deg, caps at 90 deg: three slices, exact at their beta
    assert t.info["scene"]["edge_betas_deg"] == pytest.approx([30.0, 75.0, 90.0])
    assert t.info["scene"]["vertex_shapes"] == 2
    for k in ("edges/slice_000", "edges/slice_001", "edges/slice_002"):
        e = t.entries[k]
        lookup = EdgeLookup(GridStack(e.values[None], e.grid_lo[None], e.grid_step[None]),
                            _plane_lookup(t), np.array([e.attrs["beta"]]))
        rng = np.random.default_rng(15)
        r, th = np.sqrt(rng.uniform(0, 1, 400)), rng.uniform(0, 2 * np.pi, 400)
        d1, d2 = wedge_distances(e.attrs["beta"], r * np.cos(th), r * np.sin(th))
        v, _, _ = lookup(None, d1, d2, np.zeros(400, dtype=int))
        assert np.max(np.abs(v - S2(e.attrs["beta"], d1, d2, "poly6", 1.0))) <= 1.5 * e.max_error
    assert any("generic edge table: not needed" in n for n in t.left_out)


def test_icosphere_what_is_left_out_at_a_given_tol():
    # the residuals of an icosphere's vertices are not small (docs/method.md §5): nothing is left out at tol 1e-2 ...
    sc, t = _scene_bake(meshgen.icosphere(1), tol=1e-2)
    assert t.info["scene"]["vertex_shapes"] == 2 and t.info["scene"]["vertices_left_out"] == 0
    residuals = [t.entries[k].attrs["max_residual"] for k in t.entries if k.startswith("vertices/")]
    assert min(residuals) > 0.5
    # ... and everything is at a tol above every residual, with a reason per shape
    sc, t = _scene_bake(meshgen.icosphere(1), tol=1.5)
    assert t.info["scene"]["vertices_left_out"] == len(sc.vertex_position) == 42
    assert not any(k.startswith("vertices/") for k in t.entries)
    assert np.all(t.scene_map["vertex_shape"] == -1) and np.all(t.scene_map["vertex_support"] == 0)
    notes = [n for n in t.left_out if n.startswith("vertex shape")]
    assert len(notes) == 2 and all("stays below tol 1.5" in n for n in notes)
    assert rb.vertex_support(rb.model_of(sc, t)).max() == 0.0


def test_crowded_vertices_get_no_table_and_their_particles_stay_exact():
    """An icosphere whose edges (0.16 to 0.19) are shorter than h = 0.2: every vertex has another within
    h, so a scene bake leaves all 42 to the exact path, with a note, and the runtime stays exact. At
    0.75 h none is crowded (tests/test_runtime.py bakes every shape with crowded_vertex=0)."""
    from sphprep.exact import reference
    from sphprep.facade import boundary_for

    sc, t = _scene_bake(meshgen.icosphere(1, radius=0.3))
    assert t.info["scene"]["vertices_left_out"] == t.info["scene"]["vertices_crowded"] == 42
    assert not any(k.startswith("vertices/") for k in t.entries)
    assert np.all(t.scene_map["vertex_shape"] == -1)
    assert any(n.startswith("vertex shape tables for 42 vertices closer than 1 h") for n in t.left_out)
    rng = np.random.default_rng(3)
    d = rng.normal(size=(1500, 3))
    x = d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(0.3 - H, 0.3 + H, (1500, 1))
    r = boundary_for(sc, t).evaluate(x, diagnostics=True)
    assert np.all(r.diagnostics["path"][(r.gamma > 0) & (r.gamma < 1)] == 2)
    assert np.abs(r.gamma - reference.gamma(sc, x, H)).max() < 1e-9
    # the spacing is 0.8 to 0.95 h: at 0.75 h no vertex is crowded
    assert not bake._crowded_vertices(np.asarray(sc.vertex_position).reshape(-1, 3), 0.75 * H).any()
    assert bake._crowded_vertices(np.asarray(sc.vertex_position).reshape(-1, 3), 1.0 * H).all()


def test_vertex_shape_cap_goes_to_the_shapes_with_most_vertices_and_the_rest_stay_exact(monkeypatch):
    """A square pyramid has two vertex shapes: its four base corners (one shape) and its apex. With room
    for one table the base corners get it; the apex's particles take the exact path and match the
    exact reference. With room for none, no residual search runs at all."""
    from sphprep.exact import reference
    from sphprep.facade import boundary_for

    sc = prepare_mesh(meshgen.pyramid(half_base=0.5, height=0.6), fluid="outside")
    t = bake.bake_tables(H, kernel="poly6", scene=sc, resolution=SMALL, validation=300, max_vertex_shapes=1)
    info = t.info["scene"]
    assert info["vertex_shapes"] == 2 and info["vertex_shapes_tabulated"] == 1
    assert info["vertices_over_shape_cap"] == 1 and info["max_vertex_shapes"] == 1
    vpos = np.asarray(sc.vertex_position).reshape(-1, 3)
    apex = int(np.argmax(vpos[:, 2]))
    shape = t.scene_map["vertex_shape"]
    assert shape[apex] == -1 and np.all(np.delete(shape, apex) == 0)
    assert t.entries["vertices/shape_000"].attrs["vertices"] == 4
    assert any("1 shapes (1 vertices): not baked" in n and "more than 1" in n for n in t.left_out)
    rng = np.random.default_rng(5)
    near_apex = vpos[apex] + rng.uniform(-0.6 * H, 0.6 * H, (400, 3))
    near_base = vpos[np.delete(np.arange(len(vpos)), apex)][rng.integers(0, 4, 400)] + \
        rng.uniform(-0.6 * H, 0.6 * H, (400, 3))
    b = boundary_for(sc, t, max_table_error=1.0)  # the small tables' coarse vertex table is read
    r = b.evaluate(near_apex, diagnostics=True)
    mixed = (r.gamma > 1e-9) & (r.gamma < 1 - 1e-9)
    assert mixed.sum() > 200 and np.all(r.diagnostics["path"][mixed] == 2)
    assert np.abs(r.gamma - reference.gamma(sc, near_apex, H)).max() < 1e-9
    r = b.evaluate(near_base, diagnostics=True)
    assert np.mean(r.diagnostics["path"] == 1) > 0.5  # the base corners' table serves them
    err = np.abs(r.gamma - reference.gamma(sc, near_base, H)).max()
    assert err < 2 * t.entries["vertices/shape_000"].max_error  # its recorded error (1e-3 at this resolution)
    calls = []
    real = bake.measure_residual
    monkeypatch.setattr(bake, "measure_residual", lambda *a, **k: calls.append(1) or real(*a, **k))
    t0 = bake.bake_tables(H, kernel="poly6", scene=sc, resolution=SMALL, validation=300, max_vertex_shapes=0)
    assert not calls and np.all(t0.scene_map["vertex_shape"] == -1)
    assert t0.info["scene"]["vertices_over_shape_cap"] == 5
    for bad in (-1, 1.5, True, None):
        with pytest.raises(SphprepError, match="max_vertex_shapes must be a whole number >= 0"):
            bake.bake_tables(1.0, max_vertex_shapes=bad)


def test_scenes_without_shared_vertices_or_edges():
    # an open square tube: four shared edges, no vertex where three facets meet
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    quads = [(0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    sc, t = _scene_bake((v, f), allow_open=True)
    assert list(t.entries) == ["plane", "edges/slice_000"]
    assert "vertex tables: the scene has no shared vertices" in t.left_out
    sc, t = _scene_bake((v[:4], np.array([[0, 1, 2], [0, 2, 3]])), allow_open=True)
    assert list(t.entries) == ["plane"]
    assert "edge tables: the scene has no shared edges" in t.left_out


def test_bad_arguments_are_refused():
    with pytest.raises(SphprepError, match="positive"):
        bake.bake_tables(0.0)
    with pytest.raises(SphprepError, match="unknown kernel"):
        bake.bake_tables(1.0, kernel="gauss")
    with pytest.raises(SphprepError, match="unknown table"):
        bake.bake_tables(1.0, resolution="wedge=12")
    with pytest.raises(SphprepError, match="out of range"):
        bake.parse_resolution("octant=2")
    for bad in (None, -1.0, float("nan")):
        with pytest.raises(SphprepError, match="crowded_vertex must be a finite number >= 0"):
            bake.bake_tables(1.0, crowded_vertex=bad)
    assert bake.parse_resolution(["edge=24x32", "octant=20,vertex=12"]) == {"edge": (24, 32), "octant": 20,
                                                                          "vertex": 12}
    sc = prepare_mesh(meshgen.box(), h=0.3)
    with pytest.raises(SphprepError, match="prepared for h = 0.3"):
        bake.bake_tables(0.2, scene=sc)


def test_shape_grouping_is_rotation_not_reflection():
    rays, normals = bake.ORTHOGONAL_CONES["L saddle"]
    rng = np.random.default_rng(16)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    rotated = (np.zeros(3), rays @ q.T, normals @ q.T)
    shifted = (np.zeros(3), np.roll(rays, 1, axis=0), np.roll(normals, 1, axis=0))
    # a chiral cone (skewed corner) and its mirror image must not share a table
    skew_r = np.array([[1.0, 0, 0], [0.3, 1.0, 0], [0.2, 0.4, 1.0]])
    skew_r /= np.linalg.norm(skew_r, axis=1, keepdims=True)
    skew_n = np.array([np.cross(skew_r[k], skew_r[(k + 1) % 3]) for k in range(3)])
    skew_n /= np.linalg.norm(skew_n, axis=1, keepdims=True)
    mirror = np.diag([1.0, 1.0, -1.0])
    m_r, m_n = (skew_r @ mirror)[::-1], None
    # the mirrored cone's cyclic order reverses; recompute its facet normals the same way
    m_n = np.array([np.cross(m_r[k], m_r[(k + 1) % 3]) for k in range(3)])
    m_n /= np.linalg.norm(m_n, axis=1, keepdims=True)
    cones = [(np.zeros(3), rays, normals), rotated, shifted, (np.zeros(3), skew_r, skew_n), (np.zeros(3), m_r, m_n)]
    shape_of, rotation, reps = bake.group_vertex_shapes(cones)
    assert shape_of[0] == shape_of[1] == shape_of[2]
    assert len({shape_of[0], shape_of[3], shape_of[4]}) == 3
    # the rotation maps each member's cone onto its representative
    for s in (1, 2):
        r_local = cones[s][1] @ rotation[s].T
        assert min(np.max(np.abs(np.roll(r_local, -j, axis=0) - reps[0][0])) for j in range(3)) < 1e-9


def _check_scene_blocks(sc, tables):
    """The runtime's vertex tables for a scene table set agree with the exact cones within the recorded errors."""
    model = rb.model_of(sc, tables)
    support = rb.vertex_support(model)
    ex = ExactBlocks(sc, "poly6", H)
    rng = np.random.default_rng(17)
    ids = np.flatnonzero(support > 0)
    vid = rng.choice(ids, 500)
    rad = support[vid]
    u = rng.normal(size=(500, 3))
    pts = sc.vertex_position[vid] + u / np.linalg.norm(u, axis=1, keepdims=True) * (
        rad * np.cbrt(rng.uniform(0, 1, 500)))[:, None]
    v, g = rb.cone(model, vid, pts)
    ve, ge = ex.cone(vid, pts)
    # a shape is one lookup; an orthogonal vertex sums up to three octant lookups (as in the generic test)
    bound = max([1.5 * tables.entries[k].max_error for k in tables.entries if k.startswith("vertices/")]
                + ([4 * tables.entries["octant"].max_error] if "octant" in tables.entries else []))
    assert np.max(np.abs(v - ve)) <= bound
