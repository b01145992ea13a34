"""Facets, shared edges, shared vertices and the support-radius warnings (sphprep.prep.features).

Truth: closed forms for generated solids (box, L-prism, triangular prism,
pyramid, icosphere) and independent geometric checks of every convention
(fluid side, edge direction, cyclic order at vertices).
"""
from __future__ import annotations

import numpy as np
import pytest

import meshgen
from sphprep import prepare_mesh
from sphprep.prep.features import close_edges, segment_segment_distance


def deg(x):
    return np.rad2deg(x)


def cell_union(gx, gy, gz, filled):
    """Conforming boundary of a union of grid cells, from the example generator (outward winding)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "make_example", Path(__file__).resolve().parents[1] / "examples" / "make_example.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.cell_union_surface(gx, gy, gz, filled)


def point_in_facet(scene, facet, points, tol=1e-9):
    """Is each point on one of the facet's triangles (within tol of its plane and inside it)?"""
    tri = scene.vertices[scene.faces[scene.face_facet == facet]]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    out = np.zeros(len(points), dtype=bool)
    for p_i, p in enumerate(points):
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n, axis=1)[:, None]
        on_plane = np.abs(np.einsum("ij,ij->i", p - a, n)) < tol
        inside = np.ones(len(a), dtype=bool)
        for u, v in ((a, b), (b, c), (c, a)):
            inside &= np.einsum("ij,ij->i", np.cross(v - u, p - u), n) >= -tol
        out[p_i] = np.any(on_plane & inside)
    return out


def check_edge_conventions(scene):
    """Independent checks of every shared edge: facet i lies on the left of points[0] -> points[1]
    seen from n_i, facet j on the right seen from n_j, and convex exactly when facet j's side of the
    edge lies behind plane i (solid)."""
    for e in range(scene.n_edges):
        i, j = scene.edge_facets[e]
        assert i < j
        p0, p1 = scene.edge_points[e]
        t = (p1 - p0) / np.linalg.norm(p1 - p0)
        mid = 0.5 * (p0 + p1)
        ni, nj = scene.facet_normal[i], scene.facet_normal[j]
        eps = 1e-6 * np.linalg.norm(p1 - p0)
        into_i = np.cross(ni, t)
        into_j = -np.cross(nj, t)
        assert point_in_facet(scene, i, [mid + eps * into_i])[0], e
        assert point_in_facet(scene, j, [mid + eps * into_j])[0], e
        behind_i = np.dot(ni, mid + eps * into_j - scene.facet_point[i]) < 0
        assert bool(scene.edge_convex[e]) == behind_i, e
        assert np.allclose(scene.vertices[scene.edge_vertices[e]], scene.edge_points[e])


def check_vertex_conventions(scene):
    """Cyclic order at every shared vertex: rotating r_k counter-clockwise about n_{f_k} towards
    r_{k+1} sweeps facet f_k (the bisecting ray lies in f_k), e_k separates f_{k-1} and f_k."""
    for s in range(scene.n_shared_vertices):
        sl = scene.vertex_slice(s)
        facets, edges = scene.vertex_facets[sl], scene.vertex_edges[sl]
        x = scene.vertex_position[s]
        vi = scene.vertex_index[s]
        n = len(facets)
        assert n >= 3
        rays = []
        for e in edges:
            ends = scene.edge_vertices[e]
            assert vi in ends
            other = scene.edge_points[e][1] if ends[0] == vi else scene.edge_points[e][0]
            rays.append((other - x) / np.linalg.norm(other - x))
        for k in range(n):
            nk = scene.facet_normal[facets[k]]
            r0, r1 = rays[k], rays[(k + 1) % n]
            assert abs(np.dot(r0, nk)) < 1e-9 and abs(np.dot(r1, nk)) < 1e-9  # both rays lie in f_k's plane
            sweep = np.arctan2(np.dot(np.cross(r0, r1), nk), np.dot(r0, r1)) % (2 * np.pi)
            half = 0.5 * sweep
            # rotate r0 by half the counter-clockwise sweep about nk (Rodrigues)
            mid = r0 * np.cos(half) + np.cross(nk, r0) * np.sin(half) + nk * np.dot(nk, r0) * (1 - np.cos(half))
            length = min(np.linalg.norm(scene.edge_points[e][1] - scene.edge_points[e][0]) for e in edges)
            assert point_in_facet(scene, facets[k], [x + 1e-4 * length * mid])[0], (s, k)
            assert set(scene.edge_facets[edges[k]]) == {facets[k - 1], facets[k]}


# --------------------------------------------------------------------------- exact counts and angles


@pytest.mark.parametrize("fluid", ["outside", "inside"])
def test_box(fluid):
    s = prepare_mesh(meshgen.box((0, 0, 0), (2, 1, 1)), fluid=fluid)
    sign = 1.0 if fluid == "outside" else -1.0
    assert s.n_facets == 6 and s.n_edges == 12 and s.n_shared_vertices == 8
    normals = {tuple(np.round(n, 12)) for n in s.facet_normal}
    assert normals == {tuple(sign * v) for v in np.vstack([np.eye(3), -np.eye(3)])}
    assert sorted(s.facet_area) == pytest.approx([1, 1, 2, 2, 2, 2])
    assert np.allclose(s.facet_offset, np.einsum("ij,ij->i", s.facet_normal, s.facet_point))
    assert np.allclose(s.edge_beta, np.pi / 2)
    assert np.allclose(s.edge_theta_deg, 270.0 if fluid == "outside" else 90.0)
    assert np.all(s.edge_convex == (fluid == "outside"))
    assert np.all(s.vertex_type == (1 if fluid == "outside" else 0))
    assert np.all(np.diff(s.vertex_offsets) == 3)
    lengths = np.linalg.norm(s.edge_points[:, 1] - s.edge_points[:, 0], axis=1)
    assert sorted(lengths) == pytest.approx([1] * 8 + [2] * 4)
    summary = s.summary()
    key = "270.00" if fluid == "outside" else "90.00"
    assert summary["shared_edges"]["fluid_angles_deg"] == {key: 12}
    check_edge_conventions(s)
    check_vertex_conventions(s)


def vertex_sectors(scene, position):
    """{facet normal: (ray in, ray out)} at the shared vertex at ``position``: facet f_k with its rays
    r_k and r_{k+1}, rounded to integers (axis-aligned test solids)."""
    k = int(np.flatnonzero(np.all(np.isclose(scene.vertex_position, position), axis=1))[0])
    sl = scene.vertex_slice(k)
    normals = np.round(scene.facet_normal[scene.vertex_facets[sl]], 12).astype(int)
    rays = []
    for e in scene.vertex_edges[sl]:
        p = scene.edge_points[e]
        other = p[1] if np.allclose(p[0], position) else p[0]
        rays.append(tuple(np.round((other - position) / np.linalg.norm(other - position), 12).astype(int)))
    n = len(rays)
    return {tuple(normals[m]): (rays[m], rays[(m + 1) % n]) for m in range(n)}, k


def test_box_corner_cyclic_order_explicitly():
    # corner (0,0,0) of the unit box as an obstacle: facets -z, -y, -x; rays +x, +y, +z.
    # About -z a counter-clockwise quarter turn takes +y to +x, so the bottom is swept from +y to +x;
    # about -y it takes +x to +z; about -x it takes +z to +y.
    s = prepare_mesh(meshgen.box())
    table, _ = vertex_sectors(s, [0, 0, 0])
    assert table == {(0, 0, -1): ((0, 1, 0), (1, 0, 0)),
                     (0, -1, 0): ((1, 0, 0), (0, 0, 1)),
                     (-1, 0, 0): ((0, 0, 1), (0, 1, 0))}
    # as a container the normals flip and so does the sense of rotation: same rays, reversed order
    c = prepare_mesh(meshgen.box(), fluid="inside")
    table, _ = vertex_sectors(c, [0, 0, 0])
    assert table == {(0, 0, 1): ((1, 0, 0), (0, 1, 0)),
                     (0, 1, 0): ((0, 0, 1), (1, 0, 0)),
                     (1, 0, 0): ((0, 1, 0), (0, 0, 1))}


@pytest.mark.parametrize("fluid", ["outside", "inside"])
def test_l_prism(fluid):
    s = prepare_mesh(meshgen.l_prism(height=1.5), fluid=fluid)
    outside = fluid == "outside"
    assert s.n_facets == 8 and s.n_edges == 18 and s.n_shared_vertices == 12
    # the one edge of the other type: the vertical edge at the reflex corner (1, 1)
    odd = np.flatnonzero(s.edge_convex != outside)
    assert len(odd) == 1
    assert np.allclose(np.sort(s.edge_points[odd[0]][:, 2]), [0, 1.5]) and np.allclose(s.edge_points[odd[0]][:, :2], 1)
    assert s.edge_theta_deg[odd[0]] == pytest.approx(90.0 if outside else 270.0)
    saddles = np.flatnonzero(s.vertex_type == 2)
    assert len(saddles) == 2 and np.allclose(s.vertex_position[saddles][:, :2], 1.0)
    assert np.sum(s.vertex_type == (1 if outside else 0)) == 10
    # the L-shaped caps are single (non-convex) facets of area 3
    caps = np.flatnonzero(np.isclose(np.abs(s.facet_normal[:, 2]), 1.0))
    assert len(caps) == 2 and np.allclose(s.facet_area[caps], 3.0)
    check_edge_conventions(s)
    check_vertex_conventions(s)


def test_l_prism_saddle_cyclic_order_explicitly():
    # saddle (1, 1, 1.5) at the reflex corner of the top cap: its rays run +x (edge with the wall
    # y = 1, normal +y), +y (edge with the wall x = 1, normal +x) and -z (the concave vertical edge).
    # The cap covers 270 degrees: counter-clockwise about +z from +y round to +x (the quarter from
    # +x to +y is the missing one).  The wall y = 1 goes +x -> -z about +y, the wall x = 1 -z -> +y.
    s = prepare_mesh(meshgen.l_prism(height=1.5))
    table, k = vertex_sectors(s, [1, 1, 1.5])
    assert table == {(0, 0, 1): ((0, 1, 0), (1, 0, 0)),
                     (0, 1, 0): ((1, 0, 0), (0, 0, -1)),
                     (1, 0, 0): ((0, 0, -1), (0, 1, 0))}
    assert s.vertex_type[k] == 2


def test_triangular_prism_with_a_30_degree_edge():
    s = prepare_mesh(meshgen.triangle_prism(30.0))
    assert s.n_facets == 5 and s.n_edges == 9 and s.n_shared_vertices == 6
    assert s.summary()["shared_edges"]["fluid_angles_deg"] == {"270.00": 6, "285.00": 2, "330.00": 1}
    apex = np.flatnonzero(np.isclose(s.edge_theta_deg, 330.0))[0]
    assert np.allclose(s.edge_points[apex][:, :2], 0.0)
    assert s.edge_beta[apex] == pytest.approx(np.deg2rad(30.0))  # convex: theta = 360 - beta
    c = prepare_mesh(meshgen.triangle_prism(30.0), fluid="inside")
    assert c.summary()["shared_edges"]["fluid_angles_deg"] == {"90.00": 6, "75.00": 2, "30.00": 1}
    assert np.allclose(np.sort(c.edge_beta), np.sort(s.edge_beta))  # beta is the same wedge either way
    check_edge_conventions(s)
    check_vertex_conventions(c)


def test_pyramid():
    a, height = 1.0, 1.5
    s = prepare_mesh(meshgen.pyramid(a, height))
    assert s.n_facets == 5 and s.n_edges == 8 and s.n_shared_vertices == 5
    base_theta = 360.0 - deg(np.arctan(height / a))  # interior dihedral at the base is atan(H/a)
    side_theta = 180.0 + deg(np.arccos(a * a / (height * height + a * a)))
    base_edges = np.isclose(s.edge_points[:, :, 2], 0).all(axis=1)
    assert np.allclose(s.edge_theta_deg[base_edges], base_theta) and base_edges.sum() == 4
    assert np.allclose(s.edge_theta_deg[~base_edges], side_theta)
    apex = np.flatnonzero(np.isclose(s.vertex_position[:, 2], height))[0]
    assert s.vertex_offsets[apex + 1] - s.vertex_offsets[apex] == 4
    assert np.all(s.vertex_type == 1)
    check_edge_conventions(s)
    check_vertex_conventions(s)


def test_icosphere_no_facets_merge_and_angles_match_face_normals():
    v, f = meshgen.icosphere(2)
    s = prepare_mesh((v, f))
    assert s.n_facets == 320 and s.n_edges == 480 and s.n_shared_vertices == 162
    assert sorted(np.bincount(np.diff(s.vertex_offsets))[5:7]) == [12, 150]
    assert np.all(s.edge_convex) and np.all(s.vertex_type == 1)
    # independent: dihedral angle of each mesh edge from the generator's own face normals
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.linalg.norm(n, axis=1)[:, None]
    edges = {}
    for fi, tri in enumerate(f):
        for k in range(3):
            edges.setdefault(tuple(sorted((tri[k], tri[(k + 1) % 3]))), []).append(fi)
    expected = sorted(180.0 + deg(np.arccos(np.clip(np.dot(n[a], n[b]), -1, 1))) for a, b in edges.values())
    assert np.allclose(np.sort(s.edge_theta_deg), expected, atol=1e-9)
    check_vertex_conventions(s)


def test_facet_merging_follows_the_coplanar_tolerance():
    # lift the corner (1,1,1) of the unit box: its top splits along the diagonal 4-7 into two
    # triangles with normals (0,-dz,1) and (-dz,0,1), at angle ~ sqrt(2) dz = 0.01 degrees
    v, f = meshgen.box()
    v = v.copy()
    dz = np.tan(np.deg2rad(0.01)) / np.sqrt(2)
    v[7, 2] += dz
    n1, n2 = np.array([0, -dz, 1.0]), np.array([-dz, 0, 1.0])
    fold = deg(np.arctan2(np.linalg.norm(np.cross(n1, n2)), np.dot(n1, n2)))
    loose = prepare_mesh((v, f), coplanar_tol_deg=0.1)
    strict = prepare_mesh((v, f), coplanar_tol_deg=1e-4)
    assert loose.n_facets == 6 and strict.n_facets == 7
    assert loose.tolerances["coplanar_tol_deg"] == 0.1 and strict.tolerances["coplanar_tol_deg"] == 1e-4
    assert prepare_mesh((v, f)).tolerances["coplanar_tol_deg"] == 0.01  # the default: 0.01 > the fold? no:
    # the fold is 0.01 deg to within 1e-8, right at the default, so test the default on clear cases below
    assert not any("non-flat" in w for w in loose.warnings)  # each face is within 0.005 deg of the mean
    flat = np.flatnonzero(np.abs(strict.edge_theta_deg - 180.0) < 1)
    assert len(flat) == 1 and strict.edge_convex[flat[0]]  # the lifted corner bulges out: convex
    assert strict.edge_theta_deg[flat[0]] == pytest.approx(180.0 + fold, abs=1e-9)
    assert strict.edge_beta[flat[0]] == pytest.approx(np.pi - np.deg2rad(fold), abs=1e-12)
    assert prepare_mesh((v, f), coplanar_tol_deg=0.004).n_facets == 7  # tolerance below the fold
    # the default 0.01 degrees merges a 0.005-degree fold (round-off size) and keeps a 0.05-degree one
    for fold_deg, facets in ((0.005, 6), (0.05, 7)):
        w = meshgen.box()[0].copy()
        w[7, 2] += np.tan(np.deg2rad(fold_deg)) / np.sqrt(2)
        assert prepare_mesh((w, f)).n_facets == facets, fold_deg


def test_drifting_facets_are_cut_where_faces_tilt_beyond_the_tolerance():
    # a wall of 20 quads (40 triangles) bent by 0.009 degrees per hinge, below the 0.01 default:
    # chained into one facet its ends would tilt 0.09 degrees from the mean; cut loose, every facet
    # stays flat within the tolerance
    n = 20
    ang = np.deg2rad(0.009) * np.arange(n + 1)
    x = np.concatenate([[0.0], np.cumsum(np.cos(ang[:-1]))])
    z = np.concatenate([[0.0], np.cumsum(np.sin(ang[:-1]))])
    poly = np.column_stack([x, z])  # the bent top profile, then close it with a thick bottom
    prof = np.vstack([poly, [[x[-1], -5.0], [0.0, -5.0]]])
    v, f = meshgen.prism(prof[::-1], height=1.0)  # extrude along the third axis
    s = prepare_mesh((v, f))
    assert not any(w.startswith("non-flat") for w in s.warnings)
    assert 2 <= len(np.unique(s.face_facet[np.abs(s.face_normals[:, 2]) < 0.5])) < 40  # merged, but cut
    off = np.rad2deg(np.arctan2(np.linalg.norm(np.cross(s.face_normals, s.facet_normal[s.face_facet]), axis=1),
                                np.einsum("ij,ij->i", s.face_normals, s.facet_normal[s.face_facet])))
    assert off.max() <= 0.01 + 1e-9


def test_coplanar_faces_not_sharing_an_edge_are_separate_facets():
    # an arch (three cells in x, the bottom middle one empty): the two feet's soles and the arch's
    # ceiling all face -z; the soles are coplanar but not edge-connected
    filled = np.ones((3, 1, 2), dtype=bool)
    filled[1, 0, 0] = False
    s = prepare_mesh(cell_union((0, 1, 2, 3), (0, 1), (0, 1, 2), filled))
    down = np.flatnonzero(np.all(np.isclose(s.facet_normal, [0, 0, -1]), axis=1))
    assert len(down) == 3
    assert sorted(np.round(s.facet_point[down][:, 2], 12)) == [0, 0, 1]
    front = np.flatnonzero(np.all(np.isclose(s.facet_normal, [0, -1, 0]), axis=1))
    assert len(front) == 1 and s.facet_area[front[0]] == pytest.approx(5.0)  # arch-shaped, one facet
    check_edge_conventions(s)
    check_vertex_conventions(s)


def test_two_facets_meeting_twice_give_two_shared_edges():
    # a 3 x 1 x 1 block with a pocket cut into the middle of its top front edge (x in [1,2],
    # y in [0,0.5], z in [0.5,1]): the top (U-shaped) and the front (notched) are one facet each and
    # meet along two separate collinear runs, x in [0,1] and x in [2,3]
    filled = np.ones((3, 2, 2), dtype=bool)
    filled[1, 0, 1] = False
    s = prepare_mesh(cell_union((0, 1, 2, 3), (0, 0.5, 1), (0, 0.5, 1), filled))
    top = np.flatnonzero(np.all(np.isclose(s.facet_normal, [0, 0, 1]), axis=1) & np.isclose(s.facet_point[:, 2], 1))
    front = np.flatnonzero(np.all(np.isclose(s.facet_normal, [0, -1, 0]), axis=1)
                           & np.isclose(s.facet_point[:, 1], 0))
    assert len(top) == 1 and len(front) == 1
    runs = np.flatnonzero(np.all(np.sort(s.edge_facets, axis=1) == np.sort([top[0], front[0]]), axis=1))
    assert len(runs) == 2
    xs = sorted(tuple(sorted(s.edge_points[e][:, 0])) for e in runs)
    assert np.allclose(xs, [(0, 1), (2, 3)])
    assert np.allclose(s.edge_theta_deg[runs], 270.0)
    check_edge_conventions(s)
    check_vertex_conventions(s)


def test_step_tank_example_counts():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "step_tank.obj"
    s = prepare_mesh(path, fluid="inside")
    summ = s.summary()
    # box tank: 12 concave edges; the block on the floor: 4 concave foot edges, 4 convex top edges,
    # 4 convex vertical edges; vertices: 8 tank corners concave, 4 block top corners convex, 4 feet saddle
    assert summ["facets"] == 11
    assert summ["shared_edges"] == {"total": 24, "concave": 16, "convex": 8,
                                    "fluid_angles_deg": {"90.00": 16, "270.00": 8}}
    assert summ["shared_vertices"] == {"total": 16, "concave": 8, "convex": 4, "saddle": 4}
    check_edge_conventions(s)
    check_vertex_conventions(s)


# --------------------------------------------------------------------------- warnings at h


def test_thin_plate_warnings_measure_the_thickness():
    t = 0.02
    s = prepare_mesh(meshgen.box((0, 0, 0), (1, 1, t)), h=0.1)
    thin = [w for w in s.warnings if w.startswith("thin walls")]
    assert len(thin) == 1
    assert "2 facets" in thin[0] and f"thinnest {t:.4g} = {t / 0.1:.3g} h" in thin[0]
    close = [w for w in s.warnings if w.startswith("close features")]
    # each top edge runs 0.02 above the bottom edge of the same side (no common vertex)
    assert len(close) == 1 and "closest 0.02 = 0.2 h" in close[0]
    # h below the thickness: no thin wall, no close features
    s2 = prepare_mesh(meshgen.box((0, 0, 0), (1, 1, t)), h=0.015)
    assert not any(w.startswith(("thin walls", "close features")) for w in s2.warnings)
    # without h no support-radius warning at all
    assert prepare_mesh(meshgen.box((0, 0, 0), (1, 1, t))).warnings == []


def test_thin_wall_in_a_container_and_none_at_a_sharp_convex_edge():
    # a 30-degree wedge: its faces meet at an edge, so the thin region near it is not a "thin wall"
    s = prepare_mesh(meshgen.triangle_prism(30.0, leg=1.0), h=0.5)
    assert not any(w.startswith("thin walls") for w in s.warnings)
    # a tank (fluid inside) with a thin solid fin x in [1, 1.05], z in [0, 1] standing on its floor
    filled = np.ones((3, 1, 2), dtype=bool)
    filled[1, 0, 0] = False
    v, f = cell_union((0, 1, 1.05, 2), (0, 1), (0, 1, 2), filled)
    c = prepare_mesh((v, f), fluid="inside", h=0.2)
    thin = [w for w in c.warnings if w.startswith("thin walls")]
    assert len(thin) == 1 and "2 facets" in thin[0] and "thinnest 0.05 = 0.25 h" in thin[0]


def test_small_facets_and_open_edges_warnings():
    s = prepare_mesh(meshgen.box(), h=2.5)  # (h/2)^2 = 1.5625 > every facet area (1)
    small = [w for w in s.warnings if w.startswith("small facets")]
    assert len(small) == 1 and "6 of 6 facets" in small[0]
    assert not any(w.startswith("small facets") for w in prepare_mesh(meshgen.box(), h=1.9).warnings)
    v, f = meshgen.box()
    s = prepare_mesh((v, f[1:]), allow_open=True, h=0.1)
    assert any(w.startswith("open edges: 3 boundary edges") for w in s.warnings)


def test_segment_distance_against_bounded_least_squares():
    from scipy.optimize import lsq_linear

    rng = np.random.default_rng(3)
    p0, p1, q0, q1 = (rng.normal(size=(300, 3)) for _ in range(4))
    p1[:50] = p0[:50] + 1e-3 * rng.normal(size=(50, 3))  # short segments
    q1[50:100] = q0[50:100] + (p1[50:100] - p0[50:100])  # parallel segments
    side = np.cross(p1[100:120] - p0[100:120], rng.normal(size=(20, 3)))
    side *= 0.1 / np.linalg.norm(side, axis=1)[:, None]
    q0[100:120], q1[100:120] = p0[100:120] + side, p1[100:120] + side  # parallel, 0.1 apart
    d = segment_segment_distance(p0, p1, q0, q1)
    # independent: min over s, t in [0, 1] of |p0 + s (p1 - p0) - q0 - t (q1 - q0)|, a bounded
    # linear least-squares problem solved by scipy
    truth = np.array([np.sqrt(2 * lsq_linear(np.column_stack([p1[k] - p0[k], q0[k] - q1[k]]), q0[k] - p0[k],
                                             bounds=(0, 1), tol=1e-14, lsmr_tol="auto").cost)
                      for k in range(len(d))])
    assert np.allclose(d, truth, atol=1e-9, rtol=0)
    assert np.allclose(d[100:120], 0.1, atol=1e-12)


def test_close_edges_counts_pairs_exactly_and_bounds_when_over_budget():
    s = prepare_mesh(meshgen.icosphere(2))
    h = 0.6
    count, exact, closest, pair = close_edges(s.edge_points, s.edge_vertices, h)
    # brute force over all pairs
    i, j = np.triu_indices(s.n_edges, 1)
    ev = s.edge_vertices
    common = (ev[i][:, :1] == ev[j]).any(axis=1) | (ev[i][:, 1:] == ev[j]).any(axis=1)
    d = segment_segment_distance(s.edge_points[i, 0], s.edge_points[i, 1], s.edge_points[j, 0], s.edge_points[j, 1])
    truth = (d < h) & ~common
    assert exact and count == truth.sum() and closest == pytest.approx(d[~common].min(), abs=1e-15)
    low, exact2, closest2, _ = close_edges(s.edge_points, s.edge_vertices, h, budget=10)
    assert not exact2 and 0 < low <= count and closest2 >= closest - 1e-15
