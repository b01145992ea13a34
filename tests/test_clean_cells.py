"""Clean near cells (sphprep.runtime.clean_cells): where one plane, one edge's wedge or one vertex's
cone is all the surface within h of a whole cell, the runtime answers from that feature alone.

Truth: the general path of the same runtime (clean cells switched off), which the other runtime
tests check against the exact reference, and the reference itself.
"""
from __future__ import annotations

import numba
import numpy as np
import pytest
import trimesh

import meshgen
from independent import rotation
from sphprep import bake_tables
from sphprep.exact import reference
from sphprep.facade import default_tables
from sphprep.prep.scene import prepare_mesh
from sphprep.runtime.algorithm import EXACT
from sphprep.runtime.boundary import Boundary
from sphprep.runtime.clean_cells import CONE, NOT_CLEAN, PLANE, WEDGE, _cone_side
from sphprep.runtime.distance import cone_features
from sphprep.runtime.farfield import cell_of, near_rank

H = 0.3


def _rotated_box():
    v, f = meshgen.box(hi=(1.5, 1.2, 1.0))
    return v @ rotation(3).T, f


MESHES = {
    "box-container": (meshgen.box(hi=(2.0, 1.5, 1.2)), "inside"),
    "box-obstacle": (meshgen.box(hi=(2.0, 1.5, 1.2)), "outside"),
    "rotated-box": (_rotated_box(), "outside"),
    "l-prism": (meshgen.l_prism(), "outside"),
    "l-prism-container": (meshgen.l_prism(), "inside"),
    "triangle-prism-30deg": (meshgen.triangle_prism(30.0, leg=1.5), "outside"),
    "pyramid": (meshgen.pyramid(), "outside"),
    "plate-h/3": (meshgen.box(hi=(2.0, 2.0, H / 3)), "outside"),
}


def _without_clean_cells(b: Boundary) -> Boundary:
    state = b.__getstate__()
    state["model"] = state["model"]._replace(cell_clean=np.zeros(0, np.int32))
    general = Boundary.__new__(Boundary)
    general.__setstate__(state)
    return general


@numba.njit
def _cell_and_rank(lo, inv_cell, shape, state, index, x0, x1, x2):
    # cell_of and near_rank are inlined pieces, callable from compiled code only
    c = cell_of(lo, inv_cell, shape, x0, x1, x2)
    return c, (near_rank(index, c) if c >= 0 and state[c] < 0 else -1)


def _cell_kinds(m, pts):
    kinds = np.full(len(pts), NOT_CLEAN)
    for n, x in enumerate(pts):
        c, rank = _cell_and_rank(m.grid_lo, 1.0 / m.grid_cell, m.grid_shape, m.grid_state, m.cell_index, *x)
        if rank >= 0:
            kinds[n] = m.cell_clean[rank] & 3
    return kinds


@pytest.mark.parametrize("tables", ["scene", "generic"])
@pytest.mark.parametrize("name", list(MESHES))
def test_clean_cells_give_the_general_answer(name, tables):
    """In clean cells gamma, its gradient and the side agree with the general path to rounding
    where that path summed the same table terms, to the tables' own error elsewhere (it integrated
    exactly, or used other tables for the same value), and the error against the exact reference
    is no larger than the general path's."""
    (V, F), fluid = MESHES[name]
    sc = prepare_mesh(trimesh.Trimesh(V, F, process=False), fluid=fluid, h=H)
    tabs = bake_tables(H, "poly6", scene=sc) if tables == "scene" else default_tables("poly6", h=H)
    b = Boundary(sc, tabs, threads=1)
    general = _without_clean_cells(b)
    rng = np.random.default_rng(7)
    # uniform within 1.5 h of the bounding box, and concentrated near the shared vertices and edges
    lo, hi = V.min(0) - 1.5 * H, V.max(0) + 1.5 * H
    pts = np.vstack([rng.uniform(lo, hi, (3000, 3)),
                     sc.vertex_position[rng.integers(0, len(sc.vertex_position), 1500)]
                     + rng.uniform(-1.5 * H, 1.5 * H, (1500, 3)),
                     sc.edge_points[rng.integers(0, len(sc.edge_points), 1500)].mean(axis=1)
                     + rng.uniform(-H, H, (1500, 3))])
    kinds = _cell_kinds(b.model, pts)
    clean = kinds != NOT_CLEAN
    a = b.evaluate(pts, gradient=True, diagnostics=True)
    c = general.evaluate(pts, gradient=True, diagnostics=True)
    band = (c.gamma > 0) & (c.gamma < 1)
    if not name.startswith(("plate", "triangle")):  # a plate thinner than h has no clean band cell
        assert (clean & band).sum() > 300
    if name.startswith("box"):
        for kind in (PLANE, WEDGE, CONE):
            assert (band & (kinds == kind)).sum() > 50, kind
    # the same terms where the general path used the tables and, in plane and wedge cells, added
    # no vertex residual (a wedge cell can lie within a vertex's reach: C_v is 0 there up to its
    # table's error), in cone cells added v's (beyond its reach the clean cell takes |cone_v| from
    # the table where the general path sums the core: equal up to the tables' errors)
    with_residual = c.diagnostics["vertices"] > 0
    same_path = (c.diagnostics["path"] != EXACT) & np.where(kinds == CONE, with_residual, ~with_residual)
    dg = np.abs(a.gamma - c.gamma)
    dgrad = np.linalg.norm(a.gradient - c.gradient, axis=1) * H
    assert dg[same_path].max() <= 1e-12 and dgrad[same_path].max() <= 1e-10
    assert dg.max() <= 1e-5 and dgrad.max() <= 1e-3
    assert np.array_equal(a.diagnostics["inside"], c.diagnostics["inside"])
    # without diagnostics a cone cell skips the side where the apex is within h: the same values
    plain = b.evaluate(pts, gradient=True)
    assert np.array_equal(plain.gamma, a.gamma) and np.array_equal(plain.gradient, a.gradient)
    g = reference.Reference(sc.vertices, sc.faces, H).gamma(pts)
    err_clean = np.abs(a.gamma - g)[clean]
    err_general = np.abs(c.gamma - g)[clean]
    # where the general path integrates exactly (near a vertex without a table), a clean cell has
    # the table error of its own terms, a few times an entry's measured error at most
    table_error = max(float(e.max_error) for e in tabs.entries.values())
    assert err_clean.max() <= max(1.5 * err_general.max(), 3.0 * table_error) + 1e-12


def test_cells_of_a_box():
    """At h = 0.05 in a unit box the cells near a face's middle are planes, near an edge's middle
    wedges, at a corner cones; a plate thinner than h has no plane cell over it."""
    h = 0.05
    sc = prepare_mesh(trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]]), fluid="inside", h=h)
    m = Boundary(sc, bake_tables(h, "poly6", scene=sc), threads=1).model
    pts = np.array([[0.5, 0.5, 0.01], [0.5, 0.01, 0.01], [0.01, 0.01, 0.01], [0.5, 0.5, 0.5 * h]])
    assert list(_cell_kinds(m, pts)) == [PLANE, WEDGE, CONE, PLANE]
    plate = prepare_mesh(trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, h / 3]]), fluid="outside", h=h)
    m = Boundary(plate, default_tables("poly6", h=h), threads=1).model
    over = np.c_[np.random.default_rng(0).uniform(0.2, 0.8, (200, 2)), np.linspace(-0.9 * h, 0.9 * h, 200)]
    assert not (_cell_kinds(m, over) == PLANE).any()


@numba.njit
def _cone_sides(m_offsets, m_position, m_facet_normal, m_facets, m_rays, m_reflex, m_angle, s, pts):
    # cone_features and _cone_side are compiled-only pieces
    n = m_offsets[s + 1] - m_offsets[s]
    c_d, c_sec, c_ray = np.empty(n), np.empty(n), np.empty(n)
    sides = np.empty(len(pts), np.bool_)
    tie_ok = True
    for p in range(len(pts)):
        x0, x1, x2 = pts[p, 0], pts[p, 1], pts[p, 2]
        cone_features(m_offsets, m_position, m_facet_normal, m_facets, m_rays, m_reflex, s, x0, x1, x2, c_d, c_sec,
                      c_ray)
        for k in range(n):
            k1 = k + 1 if k + 1 < n else 0
            # off its interior, a sector's distance is its nearer ray's, bitwise (the side test's tie)
            if c_sec[k] != c_d[k] * c_d[k] and c_sec[k] != min(c_ray[k], c_ray[k1]):
                tie_ok = False
        sides[p] = _cone_side(m_offsets, m_position, m_rays, m_facets, m_angle, m_facet_normal, s, x0, x1, x2, c_d,
                              c_sec, c_ray)
    return sides, tie_ok


@pytest.mark.parametrize("height", [3.0, 8.0])
def test_the_cone_side_above_a_sharp_apex_is_the_solid_side(height):
    """Above the apex of a sharp pyramid the nearest point is the apex (or a ray next to it), and
    every sector's plane passes above x: the side must come from the apex's or the ray's normals,
    never from a sector whose distance only ties the ray's. Truth: the pyramid is convex, so x is
    inside exactly when it lies behind every face's plane."""
    V, F = meshgen.pyramid(half_base=1.0, height=height)
    sc = prepare_mesh(trimesh.Trimesh(V, F, process=False), fluid="outside", h=H)
    m = Boundary(sc, default_tables("poly6", h=H), threads=1).model
    s = int(np.argmin(np.linalg.norm(m.vertex_position - [0.0, 0.0, height], axis=1)))
    rng = np.random.default_rng(3)
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    pts = np.array([0.0, 0.0, height]) + d * rng.uniform(0.05, 0.5, (4000, 1))
    t = rng.uniform(0.05, 0.5, 300)  # below the apex, inside: |x|, |y| < half of the section's half-width
    pts = np.vstack([pts, [0.0, 0.0, height] + np.c_[rng.uniform(-1e-3, 1e-3, (500, 2)), rng.uniform(1e-3, 0.5, 500)],
                     np.c_[rng.uniform(-0.5, 0.5, (300, 2)) * (t / height)[:, None], height - t]])
    sides, tie_ok = _cone_sides(m.vertex_offsets, m.vertex_position, m.facet_normal, m.vertex_facets, m.vertex_rays,
                                m.vertex_sector_reflex, m.vertex_sector_angle, s, pts)
    assert tie_ok
    mesh = trimesh.Trimesh(V, F, process=False)
    want = np.all(np.einsum("pfk,fk->pf", pts[:, None, :] - V[F[:, 0]][None], mesh.face_normals) < 0.0, axis=1)
    assert want.sum() > 300 and (~want).sum() > 3500
    np.testing.assert_array_equal(sides, want)
