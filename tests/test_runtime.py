"""The compiled runtime (sphprep.runtime.boundary.Boundary, via sphprep.boundary_for) against the exact
per-triangle reference.

Per particle the runtime takes the TABLE path (Algorithm 1 on the tables, exact up to their
interpolation error) or the EXACT path (the closed-form per-triangle integral, exact up to
rounding) where the tables cannot serve it: vertices without a table (curved meshes), sheets
joining within the support (plate rims and corners), non-planar facets (docs/method.md §7).
Truth is always ``sphprep.exact.reference`` (exact to ~1e-12) or a closed form.
"""
from __future__ import annotations

import pickle

import numba
import numpy as np
import pytest
import trimesh

import meshgen
from sphprep import SphprepError, bake_tables
from sphprep.exact import reference
from sphprep.exact.cone import cone_solid
from sphprep.exact.core import cone_core, cone_core_active
from sphprep.exact.integrals import S1, S2, S2_grad, dS1
from sphprep.facade import boundary_for, default_tables
from sphprep.prep.scene import prepare_mesh
from sphprep.runtime.algorithm import EXACT, FAR, TABLE
from sphprep.runtime.boundary import Boundary, path_shares
from sphprep.runtime.evaluate import gamma_into
from sphprep.runtime.model import MAX_TABLE_ERROR
from sphprep.runtime.table_blocks import OCTANT
from sphprep.tools.scenes import union_of_cubes

H = 0.3
#: the exact path's tolerance (rounding of the closed form; measured below 1e-14)
EXACT_TOL = 1e-9


def scene_of(mesh, fluid="outside", h=H):
    v, f = mesh
    return prepare_mesh(trimesh.Trimesh(v, f, process=False), fluid=fluid, h=h)


def band_points(sc, h, n, seed=0, fluid_only=False):
    """Uniform points in the bounding box grown by h, kept when within h of the surface."""
    rng = np.random.default_rng(seed)
    lo = sc.vertices.min(0) - h
    hi = sc.vertices.max(0) + h
    p = rng.uniform(lo, hi, (n * 6, 3))
    g = reference.Reference(sc.vertices, sc.faces, h).gamma(p)
    near = (g > 0) & (g < 1)
    if fluid_only:
        near &= g > 0.5
    return p[near][:n]


def feature_points(sc):
    """Points exactly on the shared vertices, the middle of the shared edges and the facets."""
    return np.vstack([sc.vertex_position.reshape(-1, 3), sc.edge_points.mean(axis=1).reshape(-1, 3),
                      sc.facet_point.reshape(-1, 3)])


def errors(b, sc, pts, h=H):
    """(gamma error, gradient error x h, result with diagnostics) against the reference."""
    r = b.evaluate(pts, gradient=True, diagnostics=True)
    g, gg = reference.Reference(sc.vertices, sc.faces, h).evaluate(pts)
    return np.abs(r.gamma - g), np.linalg.norm(r.gradient - gg, axis=1) * h, r


def check_both_paths_exact(b, sc, pts, grad_tol):
    """Over 1000 of ``pts`` on each path; the exact path to rounding, all of them to the tables' error
    (gamma 1e-5, the gradient x h ``grad_tol``). Returns the result with diagnostics."""
    err, gerr, r = errors(b, sc, pts)
    path = r.diagnostics["path"]
    exact = path == EXACT
    assert exact.sum() > 1000 and (path == TABLE).sum() > 1000
    assert err[exact].max() <= EXACT_TOL and gerr[exact].max() <= 10 * EXACT_TOL
    assert err.max() <= 1e-5 and gerr.max() <= grad_tol
    return r


# ---- the exact path: what the tables cannot serve -------------------------------------------
CURVED = {
    "icosphere-obstacle": (meshgen.icosphere(2), "outside"),
    "icosphere-container": (meshgen.icosphere(2), "inside"),
    "torus": (meshgen.torus(), "outside"),
}


@pytest.mark.parametrize("name", list(CURVED))
def test_curved_meshes_are_exact_with_generic_tables(name):
    """Every vertex of a curved mesh is its own cone shape (no generic table): band particles take
    the exact path and get the reference's answer to rounding (measured 8e-16, gradient 2e-15/h)."""
    mesh, fluid = CURVED[name]
    sc = scene_of(mesh, fluid)
    b = boundary_for(sc)
    assert b.vertices_without_table == len(sc.vertex_position)
    pts = np.vstack([band_points(sc, H, 1500, seed=1), feature_points(sc)])
    err, gerr, r = errors(b, sc, pts)
    assert err.max() <= EXACT_TOL, pts[np.argmax(err)]
    assert gerr.max() <= 10 * EXACT_TOL
    assert path_shares(r.diagnostics["path"])["exact"] > 0.99


@pytest.mark.parametrize("name", ["icosphere-obstacle", "icosphere-container"])
def test_exact_path_side_at_the_edge_of_the_support(name):
    """Particles whose nearest surface is just under h away, on both sides: there the triangle sum
    is ~0, its sign (which the exact path otherwise takes as the side) is not sure, and the side
    must come from the nearest triangle. Against the reference's gamma and side."""
    mesh, fluid = CURVED[name]
    sc = scene_of(mesh, fluid)
    b = boundary_for(sc)
    rng = np.random.default_rng(23)
    v, f = sc.vertices, sc.faces
    k = rng.integers(0, len(f), 200)
    bary = rng.dirichlet([1, 1, 1], 200)
    q = np.einsum("ij,ijk->ik", bary, v[f[k]])
    nrm = np.cross(v[f[k, 1]] - v[f[k, 0]], v[f[k, 2]] - v[f[k, 0]])
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    frac = 1.0 - 10.0 ** -rng.uniform(2, 12, (200, 1))
    pts = np.vstack([q + nrm * frac * H, q - nrm * frac * H])
    err, gerr, r = errors(b, sc, pts)
    assert err.max() <= EXACT_TOL and gerr.max() <= 10 * EXACT_TOL, pts[np.argmax(err)]
    g = reference.Reference(sc.vertices, sc.faces, H).gamma(pts)
    assert np.array_equal(r.diagnostics["inside"], g < 0.5)


@pytest.mark.parametrize("thickness", [3, 6])
def test_thin_plates_with_rims_and_corners_are_exact_with_generic_tables(thickness):
    """Plates of thickness h/3 and h/6: where the sheets join within the support (rims, corners) or a
    sheet is seen from behind the particle takes the exact path (measured 7e-16); elsewhere the
    table path with the sheet rule holds the tables' error (measured 9e-7)."""
    t = H / thickness
    sc = scene_of(meshgen.box(hi=(2.0, 1.5, t)))
    b = boundary_for(sc)
    rng = np.random.default_rng(thickness)
    # the band, plus particles packed around the rims and corners
    corners = sc.vertex_position[rng.integers(0, 8, 1500)] + rng.uniform(-H, H, (1500, 3))
    pts = np.vstack([band_points(sc, H, 3000, seed=thickness), corners, feature_points(sc)])
    r = check_both_paths_exact(b, sc, pts, grad_tol=1e-4)
    path = r.diagnostics["path"]
    # particles within h of a corner in the plate's xy footprint see all three joined sheets fold back
    near_corner = np.linalg.norm(pts[:, None, :2] - sc.vertex_position[None, :, :2], axis=2).min(axis=1) < 0.5 * t
    assert np.all(path[near_corner & (r.gamma > 0) & (r.gamma < 1)] != FAR)


@pytest.mark.parametrize("tables", ["generic", "scene"])
def test_a_machined_part_mixes_the_table_and_exact_paths_exactly(tables):
    """A box with a cylindrical bore (manifold3d's difference, 24 sides) at h = 0.3, with particles
    packed at the bore's rims and on them: the box's faces, edges and corners take the table path.
    With generic tables the 48 rim vertices (a plane and two facets of the bore, each shape its own)
    have no table and their particles take the exact path; with scene tables they have tables, and
    the particles that see many of the bore's facets take the exact path by cost (measured: 2637
    and 2269 of 4370 exact, errors 5.6e-16 there, 4.7e-7 and 1.2e-6 overall; fuzzed on seven such
    parts, 1.7e-6 at most, the vertex tables' own error 2.7e-6)."""
    import manifold3d

    part = manifold3d.Manifold.cube([2.0, 1.5, 1.0], True) - manifold3d.Manifold.cylinder(2.0, 0.4, 0.4, 24, True)
    m = part.to_mesh()
    sc = prepare_mesh(trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts), process=False),
                      h=H)
    b = boundary_for(sc, bake_tables(H, scene=sc) if tables == "scene" else None)
    rng = np.random.default_rng(7)
    rim = sc.vertices[np.abs(np.linalg.norm(sc.vertices[:, :2], axis=1) - 0.4) < 1e-6]
    assert len(rim) == 48
    near_rim = rim[rng.integers(0, len(rim), 1500)] + rng.normal(0.0, 0.3 * H, (1500, 3))
    on_rim = rim[rng.integers(0, len(rim), 200)] + rng.normal(0.0, 1e-9 * H, (200, 3))
    pts = np.vstack([band_points(sc, H, 2500, seed=7), near_rim, on_rim, feature_points(sc)])
    check_both_paths_exact(b, sc, pts, grad_tol=2e-4)


def test_thin_plate_slab_closed_form():
    """Above, below and inside the middle of a plate of thickness h/3: gamma' = S1(d_top) + S1(d_bottom) - 1,
    to rounding where a sheet is seen from behind (exact path), to the plane table's error elsewhere."""
    sc = scene_of(meshgen.box(hi=(3.0, 3.0, H / 3)))
    b = boundary_for(sc)
    z = np.array([H / 3 + 0.1, H / 3 + 0.25, -0.05, -0.2, 0.05])
    slab = S1(z - H / 3, "poly6", H) + S1(-z, "poly6", H) - 1.0
    r = b.evaluate(np.c_[np.full(5, 1.5), np.full(5, 1.5), z], diagnostics=True)
    path = r.diagnostics["path"]
    assert EXACT in path
    err = np.abs(1.0 - r.gamma - slab)
    assert err[path == EXACT].max() < 1e-12
    assert err.max() <= b.tables.entries["plane"].max_error * 3


def test_fandisk_non_planar_facets_are_exact(shared_meshes):
    """Fandisk's facets merged within the coplanar tolerance are not planar and its vertices are
    not orthogonal: with generic tables band particles take the exact path (measured 4e-15), except
    in clean cells of one planar facet or one edge between two (tests/test_clean_cells.py), which
    get the tables' error."""
    sc0 = prepare_mesh(shared_meshes / "fandisk.obj", fluid="outside")
    V, F = sc0.vertices, sc0.faces
    edge = float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())
    for k in (1.0, 3.0):
        h = k * edge
        sc = prepare_mesh(shared_meshes / "fandisk.obj", fluid="outside", h=h)
        b = boundary_for(sc)
        assert b.facets_exact > 0
        rng = np.random.default_rng(int(k))
        tri = V[F]
        f = rng.integers(0, len(F), 400)
        pts = np.einsum("nk,nkj->nj", rng.dirichlet([1, 1, 1], 400), tri[f]) + rng.normal(size=(400, 3)) * 0.5 * h
        err, gerr, r = errors(b, sc, pts, h)
        band = (r.gamma > 0) & (r.gamma < 1)
        assert band.sum() > 300
        exact = r.diagnostics["path"] == EXACT
        assert (exact & band).sum() > 0.8 * band.sum()
        assert err[exact].max() <= EXACT_TOL and gerr[exact].max() <= 10 * EXACT_TOL
        assert err.max() <= 1e-6 and gerr.max() <= 1e-5


# ---- the table path: polyhedral scenes --------------------------------------------------------
HEX = [(np.cos(a), np.sin(a)) for a in np.arange(6) * np.pi / 3]
POLYHEDRAL = {
    "box-container": (meshgen.box(), "inside"),
    "l-prism": (meshgen.l_prism(), "outside"),
    "l-prism-container": (meshgen.l_prism(), "inside"),
    "hex-prism": (meshgen.prism(HEX), "outside"),
}


@pytest.fixture(scope="module")
def scene_tables():
    out = {}
    for name, (mesh, fluid) in POLYHEDRAL.items():
        sc = scene_of(mesh, fluid)
        out[name] = (sc, bake_tables(H, scene=sc, progress=None))
    return out


@pytest.mark.parametrize("name", list(POLYHEDRAL))
def test_polyhedral_scenes_with_scene_tables_take_the_table_path(scene_tables, name):
    sc, tables = scene_tables[name]
    pts = np.vstack([band_points(sc, H, 3000, seed=21), feature_points(sc)])
    # every vertex table in use: the table path alone, at the shape tables' precision
    b = Boundary(sc, tables, max_table_error=np.inf)
    assert b.vertices_without_table == 0
    err, gerr, r = errors(b, sc, pts)
    assert err.max() <= 1e-4, pts[np.argmax(err)]
    assert gerr.max() <= 1e-3
    assert path_shares(r.diagnostics["path"])["table"] > 0.95
    # the default leaves the vertex tables that record more than MAX_TABLE_ERROR to the exact path
    # (the L's concave saddles, 1.0e-5 and 1.1e-5 at the default resolution)
    rows = {row["name"]: row["max_error"] for row in tables.table_list()}
    worse = [rows[k] > MAX_TABLE_ERROR for k in sorted(k for k in rows if k.startswith("vertices/"))]
    shape = tables.scene_map["vertex_shape"]
    b = boundary_for(sc, tables)
    assert b.vertices_without_table == sum(worse[s] for s in shape if s >= 0)
    err, gerr, r = errors(b, sc, pts)
    assert err.max() <= 5e-6 and gerr.max() <= 2e-4
    assert path_shares(r.diagnostics["path"])["table"] > (0.9 if any(worse) else 0.95)
    if name != "hex-prism":
        # box corners and L saddles: the scene tables' octant table, at generic-table precision
        # (5.0e-7 and 4.7e-7; with shape tables, at c01dbb5, 2.7e-6 and 1.1e-5)
        assert "octant" in tables.entries and np.all(b.model.vertex_kind == OCTANT)
        assert err.max() <= 1e-6 and gerr.max() <= 1e-4
    assert Boundary(sc, tables, max_table_error=0.0).vertices_without_table == len(sc.vertex_position)
    with pytest.raises(SphprepError, match="max_table_error"):
        Boundary(sc, tables, max_table_error=-1.0)


@pytest.mark.parametrize("name", ["box-container", "l-prism", "l-prism-container"])
def test_box_like_scenes_with_generic_tables_take_the_table_path(name):
    """Orthogonal corners and saddles are what generic tables carry: table precision (measured 5e-7)."""
    mesh, fluid = POLYHEDRAL[name]
    sc = scene_of(mesh, fluid)
    b = boundary_for(sc)
    assert b.vertices_without_table == 0
    pts = np.vstack([band_points(sc, H, 3000, seed=22), feature_points(sc)])
    err, gerr, r = errors(b, sc, pts)
    assert err.max() <= 1e-5 and gerr.max() <= 1e-4
    assert path_shares(r.diagnostics["path"])["table"] > 0.95


NOTCHED = {
    "seven-eighths cube": [(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1) if (i, j, k) != (1, 1, 1)],
    "three-cube L": [(0, 0, 0), (1, 0, 0), (1, 1, 0)],
}


@pytest.mark.parametrize("name", list(NOTCHED))
def test_notched_bodies_at_h_near_their_size_are_exact(name):
    """Two vertex residuals do not add up in general: seen from outside these unions of unit cubes,
    with every vertex an orthogonal corner or saddle that generic tables carry, the sum with all the
    residuals in reach was off by up to 0.97 at h = 1.5 and 3 (0.9 was the fluid's share, and the sum
    gave nearly none). A particle with two vertices in reach takes the exact path."""
    cells = NOTCHED[name]
    mesh = union_of_cubes(cells)
    for k, h in enumerate((0.8, 1.5, 3.0)):
        sc = prepare_mesh((mesh.vertices, mesh.faces), fluid="outside", h=h)
        b = boundary_for(sc)
        assert b.vertices_without_table == 0
        rng = np.random.default_rng(40 + k)
        pts = rng.uniform(sc.vertices.min(0) - h, sc.vertices.max(0) + h, (400, 3))
        err, gerr, r = errors(b, sc, pts, h)
        assert err.max() <= 1e-5 and gerr.max() <= 1e-4, (h, pts[np.argmax(err)], err.max())
        if h < 1.0:  # the tables still serve where at most one vertex reaches
            assert (r.diagnostics["path"] == TABLE).sum() > 50


def test_vertices_without_a_table_send_their_particles_to_the_exact_path():
    """The pyramid's five vertices are not orthogonal: with generic tables the particles near them are
    exact, the rest hold the tables' error; no warning is needed."""
    import warnings

    sc = scene_of(meshgen.pyramid(), "outside")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        b = boundary_for(sc)
    assert b.vertices_without_table == 5
    pts = np.vstack([band_points(sc, H, 3000, seed=31), feature_points(sc)])
    err, _, r = errors(b, sc, pts)
    near = np.linalg.norm(pts[:, None] - sc.vertex_position[None], axis=2).min(axis=1) < 0.5 * H
    assert np.all(r.diagnostics["path"][near] == EXACT)
    assert err[near].max() <= EXACT_TOL
    assert err.max() <= 1e-5


def test_a_scene_with_many_edge_angles_gets_one_edge_table_as_exact_as_slices(monkeypatch):
    """A right prism over a convex 70-gon with random corners has 71 distinct betas (70 vertical edges,
    the rims at 90 degrees): more than MAX_EDGE_SLICES, so the scene tables hold the (beta, a, b) edge
    table (edge_slice -1) instead of a slice per angle. Particles near the middle of the vertical edges
    take the table path through it, within its error (3.1e-7 recorded) of the reference, and agree
    with the answer of a slice per angle."""
    import sphprep.bake.tables as bake_module

    n = 70
    phi = np.sort(np.random.default_rng(40).uniform(0, 2 * np.pi, n))
    ring = np.c_[np.cos(phi), np.sin(phi)]
    v = np.vstack([np.c_[ring, np.zeros(n)], np.c_[ring, np.ones(n)]])
    sides = [[i, (i + 1) % n, n + (i + 1) % n] for i in range(n)] + [[i, n + (i + 1) % n, n + i] for i in range(n)]
    caps = [[0, i + 1, i] for i in range(1, n - 1)] + [[n, n + i, n + i + 1] for i in range(1, n - 1)]
    h = 0.03
    sc = prepare_mesh((v, np.array(sides + caps)), fluid="outside", h=h)
    assert len(np.unique(np.round(sc.edge_beta, 9))) > bake_module.MAX_EDGE_SLICES
    # no vertex tables (every vertex counts as crowded): a residual support for each of the 140 corners,
    # each its own shape, would be most of this test's time, and the particles below are beyond their reach
    tables = bake_tables(h, scene=sc, progress=None, crowded_vertex=1e6)
    assert "edge" in tables.entries and not any(k.startswith("edges/") for k in tables.entries)
    assert np.all(tables.scene_map["edge_slice"] == -1)
    rng = np.random.default_rng(41)
    k = rng.integers(0, n, 3000)
    r = rng.uniform(0, h, 3000) ** 0.5 * h ** 0.5
    t = rng.uniform(0, 2 * np.pi, 3000)
    pts = np.c_[ring[k] + r[:, None] * np.c_[np.cos(t), np.sin(t)], rng.uniform(0.3, 0.7, 3000)]
    b = Boundary(sc, tables)
    err, gerr, res = errors(b, sc, pts, h)
    assert (res.diagnostics["path"] == TABLE).mean() > 0.9 and (res.diagnostics["edges"] > 0).mean() > 0.5
    assert err.max() <= 1e-6 and gerr.max() <= 1e-4, (err.max(), gerr.max())
    monkeypatch.setattr(bake_module, "MAX_EDGE_SLICES", 10 ** 6)
    sliced = bake_tables(h, scene=sc, progress=None, crowded_vertex=1e6, resolution="slice=32", validation=200)
    assert sum(k.startswith("edges/") for k in sliced.entries) > 64 and "edge" not in sliced.entries
    assert np.abs(Boundary(sc, sliced).gamma(pts) - res.gamma).max() <= 1e-5


def test_scene_tables_are_exact_to_their_error_on_sharp_shapes():
    for mesh, fluid in ((meshgen.triangle_prism(30.0), "outside"), (meshgen.octahedron(), "outside"),
                        (meshgen.pyramid(), "inside")):
        sc = scene_of(mesh, fluid)
        b = boundary_for(sc, bake_tables(H, scene=sc, progress=None))
        pts = band_points(sc, H, 1500, seed=32)
        err, _, _ = errors(b, sc, pts)
        assert err.max() <= 1e-4, (fluid, err.max())


def test_a_sharp_vertex_residual_is_added_only_where_the_surface_is_its_cone():
    """A sharp cone's residual reaches up to 3 h. On this union of three rotated boxes (scene
    tables) the sharpest vertex's reach took in particles near other facets, where its infinite
    sectors are not the mesh: adding C_v there was off by up to 0.98. The particle now keeps the
    residual only when its active facets and edges are the cone's active sectors and rays."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(2)
    boxes = []
    for k in range(3):
        b = trimesh.creation.box(extents=rng.uniform(0.5, 1.5, 3))
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=20 + k).as_matrix()
        T[:3, 3] = rng.normal(scale=0.4, size=3)
        boxes.append(b.apply_transform(T))
    mesh = trimesh.boolean.union(boxes, engine="manifold")
    h = 0.15 * float(np.ptp(mesh.vertices, axis=0).max())
    sc = prepare_mesh((mesh.vertices, mesh.faces), fluid="outside", h=h)
    tables = bake_tables(h, scene=sc, progress=None, crowded_vertex=0.0)  # a table for every shape
    b = Boundary(sc, tables, max_table_error=np.inf)  # the sharp tables too (they record up to 1.9e-4)
    m = b.model
    v = int(np.argmax(m.vertex_reach))
    assert m.vertex_reach[v] > 2.5 * h and m.vertex_kind[v] != 0
    d = rng.normal(size=(3000, 3))
    d *= (rng.uniform(0.0, 1.0, 3000) ** (1 / 3) * m.vertex_reach[v] / np.linalg.norm(d, axis=1))[:, None]
    pts = m.vertex_position[v] + d
    err, _, r = errors(b, sc, pts, h)
    assert err.max() <= 1e-4, (pts[np.argmax(err)], err.max())
    assert (r.diagnostics["path"] == TABLE).sum() > 300
    # by default that vertex's table is not used (it records more than 1e-5): exact there
    err, _, r = errors(boundary_for(sc, tables), sc, pts, h)
    assert err.max() <= 1e-5, (pts[np.argmax(err)], err.max())


# ---- properties of the answer -------------------------------------------------------------------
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
    assert np.max(np.abs(boundary_for(sc1).gamma(pts) - boundary_for(sc2).gamma(pts))) < 1e-12


@pytest.mark.parametrize("mesh, fluid", [(meshgen.pyramid(), "outside"), (meshgen.icosphere(1), "inside")])
def test_pose_invariance(mesh, fluid):
    """Moving the body and the particles together changes nothing; gradients rotate with the body."""
    sc = scene_of(mesh, fluid)
    b = boundary_for(sc)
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
    with pytest.raises(SphprepError, match="orthonormal"):
        b.set_pose(2 * np.eye(3))


def test_gradient_matches_finite_differences_and_reference():
    sc = scene_of(meshgen.l_prism())
    b = boundary_for(sc, bake_tables(H, scene=sc, progress=None))
    pts = band_points(sc, H, 500, seed=23, fluid_only=True)
    g = b.gamma_gradient(pts)
    eps = 1e-5 * H
    fd = np.stack([(b.gamma(pts + eps * e) - b.gamma(pts - eps * e)) / (2 * eps) for e in np.eye(3)], axis=1)
    # the interpolants are C2 inside cells; a central difference straddling a feature's entry
    # into the sphere sees the tables' own error divided by the step, so compare robustly
    assert np.quantile(np.abs(g - fd).max(axis=1), 0.99) < 1e-3 / H
    ref = reference.gamma_gradient(sc, pts, H)
    assert np.max(np.abs(g - ref)) < 1e-3 / H


def test_continuity_along_paths():
    """No jump when features enter or leave the sphere or a particle changes path: the largest
    step change on fine paths exceeds the reference's own on the same steps by at most twice the
    tables' error."""
    sc = scene_of(meshgen.pyramid(), "inside")
    b = boundary_for(sc)
    rng = np.random.default_rng(11)
    starts = band_points(sc, H, 40, seed=12)
    dirs = rng.normal(size=(40, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    s = np.arange(-600, 600) * 1e-3 * H
    pts = (starts[:, None, :] + s[None, :, None] * dirs[:, None, :]).reshape(-1, 3)
    r = b.evaluate(pts, gradient=False, diagnostics=True)
    got = r.gamma.reshape(40, -1)
    want = reference.gamma(sc, pts, H).reshape(40, -1)
    switches = np.count_nonzero(np.diff(r.diagnostics["path"].reshape(40, -1), axis=1))
    assert switches > 10  # the paths do cross from one path to the other
    E = max(e.max_error for e in b.tables.entries.values())
    assert np.max(np.abs(np.diff(got, axis=1)) - np.abs(np.diff(want, axis=1))) <= 2 * E + 1e-12


def test_penetration_and_surface_points_are_finite_and_flagged():
    sc = scene_of(meshgen.box(lo=(-4.0, -4.0, -4.0), hi=(1.0, 1.0, 1.0)))
    b = boundary_for(sc)
    pts = np.array([[-1.5, -1.5, -1.5],  # deep inside: no active feature
                    [0.5, 0.5, 1.0], [1.0, 1.0, 0.5], [1.0, 1.0, 1.0],  # on a face, an edge, a vertex
                    [0.5, 0.5, 1.0 - 0.01 * H], [0.5, 0.5, 1.0 - 10 * H],  # behind the wall
                    [0.5, 0.5, 5.0]])  # far outside
    r = b.evaluate(pts, gradient=True, diagnostics=True)
    assert np.all(np.isfinite(r.gamma)) and np.all(np.isfinite(r.gradient))
    assert np.all((r.gamma >= 0) & (r.gamma <= 1))
    assert np.allclose(r.gamma, reference.gamma(sc, pts, H), atol=1e-5)
    d = r.diagnostics
    assert list(d["inside"]) == [True, False, False, False, True, True, False]
    assert list(d["path"]) == [FAR, TABLE, TABLE, TABLE, TABLE, FAR, FAR]
    assert list(d["planes"]) == [0, 1, 2, 3, 1, 0, 0]
    assert list(d["edges"]) == [0, 0, 1, 3, 0, 0, 0]
    assert set(path_shares(d["path"])) == {"far", "table", "exact"}


def test_nan_positions_are_refused():
    b = boundary_for(scene_of(meshgen.box()))
    with pytest.raises(SphprepError, match="NaN or inf"):
        b.gamma(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.nan]]))
    with pytest.raises(SphprepError, match=r"\(N, 3\)"):
        b.gamma(np.zeros((3, 2)))


def test_float32_input_accepted():
    sc = scene_of(meshgen.icosphere(1), "inside")
    b = boundary_for(sc)
    pts = band_points(sc, H, 500, seed=13)
    g64 = b.gamma(pts)
    g32 = b.gamma(pts.astype(np.float32))
    assert g32.dtype == np.float64
    assert np.max(np.abs(g32 - b.gamma(pts.astype(np.float32).astype(np.float64)))) == 0.0
    assert np.max(np.abs(g32 - g64)) < 1e-5
    assert b.evaluate(pts, dtype=np.float32).gamma.dtype == np.float32


def test_pickling_round_trip_gives_identical_results():
    for mesh, fluid in ((meshgen.l_prism(), "outside"), (meshgen.icosphere(1), "inside")):
        sc = scene_of(mesh, fluid)
        b = boundary_for(sc)
        b.set_pose(np.eye(3), [0.1, -0.2, 0.3])
        pts = band_points(sc, H, 800, seed=14) + [0.1, -0.2, 0.3]
        b2 = pickle.loads(pickle.dumps(b))
        r1 = b.evaluate(pts, diagnostics=True)
        r2 = b2.evaluate(pts, diagnostics=True)
        assert np.array_equal(r1.gamma, r2.gamma) and np.array_equal(r1.gradient, r2.gradient)
        for k in r1.diagnostics:
            assert np.array_equal(r1.diagnostics[k], r2.diagnostics[k]), k
        assert b2.nbytes == b.nbytes


def test_progress_and_threads():
    sc = scene_of(meshgen.box(), "inside")
    b = boundary_for(sc, threads=1)
    seen = []
    x = np.random.default_rng(15).uniform(0, 1, (1000, 3))
    g = b.evaluate(x, progress=lambda done, total: seen.append((done, total))).gamma
    assert seen[-1] == (1000, 1000)
    assert np.array_equal(g, boundary_for(sc).gamma(x))


@numba.njit
def _solver_loop(m, x, R, t, want_gradient):
    """A solver's own compiled code: gamma and its gradient for its particles, no Python in between,
    then something with them (here the wall term of the density). Without ``want_gradient`` it passes
    a (0, 3) gradient (one compiled function for both calls: each costs a whole call tree's codegen)."""
    n = x.shape[0]
    gamma = np.empty(n)
    grad = np.empty((n if want_gradient else 0, 3))
    gamma_into(m, x, R, t, gamma, grad, np.empty(0, np.int8), np.empty(0, np.int32), np.empty(0, np.int32),
               np.empty(0, np.int32), np.empty(0, np.bool_))
    wall = 0.0
    for i in range(n):
        wall += 1.0 - gamma[i]
    return gamma, grad, wall


def test_a_solvers_njit_code_calls_the_runtime_directly():
    sc = scene_of(meshgen.pyramid(), "outside")  # table and exact particles both
    b = boundary_for(sc)
    pts = band_points(sc, H, 1000, seed=16)
    R, t = np.eye(3), np.zeros(3)
    gamma, grad, wall = _solver_loop(tuple(b.model), pts, R, t, True)
    r = b.evaluate(pts, gradient=True)
    assert np.array_equal(gamma, r.gamma) and np.array_equal(grad, r.gradient)
    assert wall == pytest.approx(np.sum(1.0 - r.gamma))
    gamma_only, no_grad, _ = _solver_loop(tuple(b.model), pts, R, t, False)
    assert np.array_equal(gamma_only, r.gamma) and no_grad.shape == (0, 3)


# ---- Algorithm 1's core for one cone (sphprep.exact.core, the baker's entry point) -------------
def test_cone_core_plus_residual_is_exact_at_a_box_corner():
    """cone_core + C_v reproduces the exact cone integral."""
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


# ---- the facade's refusals -------------------------------------------------------------------
def test_kernel_or_h_mismatch_is_refused():
    sc = scene_of(meshgen.box(), "inside")
    with pytest.raises(SphprepError, match="h"):
        boundary_for(sc, default_tables("poly6", h=2 * H))
    with pytest.raises(SphprepError, match="h = 0.6"):
        boundary_for(sc, default_tables("poly6", h=H), h=2 * H)


def test_kernel_mismatch_between_request_and_tables_is_refused():
    sc = scene_of(meshgen.box(), "inside")
    with pytest.raises(SphprepError, match="cubic"):
        boundary_for(sc, default_tables("poly6", h=H), kernel="cubic")
    assert boundary_for(sc, default_tables("cubic", h=H), kernel="cubic").kernel == "cubic"


def test_boundary_takes_file_paths(tmp_path):
    sc = scene_of(meshgen.box(), "inside")
    path = sc.save(tmp_path / "box.scene.h5")
    tables = default_tables("poly6", h=H)
    tpath = tables.save(tmp_path / "t.h5")
    x = np.random.default_rng(17).uniform(0, 1, (200, 3))
    assert np.array_equal(Boundary(path, tpath).gamma(x), boundary_for(sc, tables).gamma(x))


def test_two_threads_and_a_solvers_loop_grow_the_scratch_too():
    """A fine sphere (20,480 faces) at h = 0.5 r: a particle near it has about 1,300 triangles
    within h, more than the 256 the scratch arrays start with. test_runtime_index covers one
    thread; here each of two threads grows its own, and so does gamma_into in a solver's loop.
    Against the reference."""
    from sphprep.runtime.evaluate import BLOCK

    sc = scene_of(meshgen.icosphere(5, 1.0), "outside", h=0.5)
    rng = np.random.default_rng(23)
    d = rng.normal(size=(60, 3))
    pts = d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(0.85, 1.15, (60, 1))
    want, want_g = reference.Reference(sc.vertices, sc.faces, 0.5).evaluate(pts)
    # the count that forces the growth, from the triangles' centroids (independent of the runtime)
    t = sc.vertices[sc.faces]
    assert (np.linalg.norm(t.mean(axis=1)[None] - pts[:, None], axis=2) < 0.45).sum(axis=1).min() > 256
    # 20 copies: more than one BLOCK, so that evaluate_into runs both threads (each takes every
    # other block), and each starts with its own 256-triangle scratch
    many = np.tile(pts, (20, 1))
    assert len(many) > 2 * BLOCK
    b = boundary_for(sc, threads=2)
    r = b.evaluate(many, gradient=True)
    gamma, grad, _ = _solver_loop(tuple(b.model), pts, np.eye(3), np.zeros(3), True)
    for g, gg in ((r.gamma, r.gradient), (np.tile(gamma, 20), np.tile(grad, (20, 1)))):
        assert np.abs(g - np.tile(want, 20)).max() < 1e-12
        assert np.abs(gg - np.tile(want_g, (20, 1))).max() * 0.5 < 1e-12
