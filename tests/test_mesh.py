"""Loading, welding, cleaning, refusals and orientation (sphprep.prep.mesh via prepare_mesh).

Truth: generated meshes whose cleaned form is known exactly (tests/meshgen.py),
and for the real meshes of ../shared/meshes the properties measured in SOURCES.md.
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

import meshgen
from sphprep import SphprepError, prepare_mesh
from sphprep.geometry import winding_numbers
from sphprep.prep.mesh import DEFAULT_WELD_TOL_REL, edge_topology, weld_vertices


# --------------------------------------------------------------------------- welding and cleaning


def test_weld_vertices_chains_and_keeps_lowest_index():
    v = np.array([[0, 0, 0], [1e-9, 0, 0], [2e-9, 0, 0], [1, 0, 0], [1, 0, 0]], float)
    rep = weld_vertices(v, 1.5e-9)
    # 0-1 and 1-2 are within tolerance (0-2 is not): chained into one cluster represented by 0
    assert rep.tolist() == [0, 0, 0, 3, 3]
    assert weld_vertices(v, 0.0).tolist() == [0, 1, 2, 3, 3]  # exact duplicates merge even at zero tolerance


def test_soup_box_welds_to_the_box():
    v, f = meshgen.soup(*meshgen.box(), jitter=1e-10)  # below the default 1e-7 x diagonal
    scene = prepare_mesh((v, f))
    s = scene.summary()
    assert (s["vertices"], s["faces"], s["welded_vertices"]) == (8, 12, 36 - 8)
    assert s["facets"] == 6 and s["shared_edges"]["total"] == 12 and s["shared_vertices"]["convex"] == 8


def test_weld_tolerance_is_relative_to_the_diagonal_and_overridable():
    v, f = meshgen.box(hi=(1000.0, 1000.0, 1000.0))
    sv, sf = meshgen.soup(v, f, jitter=1e-5)  # 1e-5 < 1e-7 * 1732: welded by default
    assert prepare_mesh((sv, sf)).summary()["welded_vertices"] == 28
    assert prepare_mesh((sv, sf)).tolerances["weld_tol"] == pytest.approx(DEFAULT_WELD_TOL_REL * 1000 * np.sqrt(3))
    with pytest.raises(SphprepError, match="open"):  # nothing welds at a tiny explicit tolerance
        prepare_mesh((sv, sf), weld_tol=1e-9)
    with pytest.raises(SphprepError, match="weld tolerance"):
        prepare_mesh((v, f), weld_tol=-1.0)


def _box_with_sliver(size, offset, height):
    """A box whose bottom front edge carries a vertex m at its middle, lifted by ``height`` off the
    edge: one face beside the edge is split at m, the other is not, and the sliver (a, m, b) closes
    the gap between them."""
    v, f = meshgen.box()
    a, b = 0, 1
    mid = 0.5 * (v[a] + v[b])
    out = mid - v.mean(axis=0)
    out -= out.dot(v[b] - v[a]) / np.dot(v[b] - v[a], v[b] - v[a]) * (v[b] - v[a])
    m = mid + height / size * out / np.linalg.norm(out)
    v = np.vstack([v, m]) * size + offset
    k = next(i for i, t in enumerate(f) if {a, b} <= set(t.tolist()))
    t = f[k].tolist()
    i = next(i for i in range(3) if {t[i], t[(i + 1) % 3]} == {a, b})
    p, q, o = t[i], t[(i + 1) % 3], t[(i + 2) % 3]
    faces = [row for j, row in enumerate(f.tolist()) if j != k] + [[p, 8, o], [8, q, o], [q, 8, p]]
    return v, np.array(faces)


def test_a_cap_that_float32_rounding_flattened_splits_the_face_across_it(tmp_path):
    # a 1e-5-high sliver on a box of side 40, 400 units from the origin: float32 (an STL file) puts
    # its apex exactly on the edge, a zero-area cap; removing it alone leaves a T-junction (open)
    v, f = _box_with_sliver(40.0, np.array([400.0, -280.0, 140.0]), 1e-5)
    assert prepare_mesh((v, f)).summary()["faces_split_at_caps"] == 0  # float64: a sliver, kept
    path = tmp_path / "box.stl"
    trimesh.Trimesh(v, f, process=False).export(path)
    rounded = trimesh.load(path, process=False)
    assert np.any(np.linalg.norm(np.cross(*(rounded.triangles[:, 1:] - rounded.triangles[:, :1]).transpose(1, 0, 2)),
                                 axis=1) == 0.0)  # the cap is there
    scene = prepare_mesh(path)
    s = scene.summary()
    assert s["watertight"] and s["faces_split_at_caps"] == 1 and s["removed_degenerate_faces"] == 1
    assert s["faces"] == 14 and s["vertices"] == 9
    closed = trimesh.Trimesh(scene.vertices, scene.faces, process=False)
    assert closed.is_watertight and abs(closed.volume) == pytest.approx(40.0 ** 3, rel=1e-9)
    assert "split 1 faces" in scene.report()


def test_degenerate_and_duplicate_faces_are_removed():
    v, f = meshgen.box()
    v = np.vstack([v, [[0.5, 0.0, 0.0]]])  # a vertex on the box's bottom front edge, used only by a sliver
    extra = np.array([[0, 1, 8],  # collinear: zero area
                      [0, 0, 3],  # repeated vertex
                      f[4], f[5][::-1]])  # duplicates (second one in the other winding)
    scene = prepare_mesh((v, np.vstack([f, extra])))
    s = scene.summary()
    assert s["removed_degenerate_faces"] == 2 and s["removed_duplicate_faces"] == 2 and s["removed_faces"] == 4
    assert s["faces"] == 12 and s["vertices"] == 8 and s["watertight"]
    assert scene.stats["unreferenced_vertices"] == 1


def test_genuine_slivers_survive_cleaning():
    # the unit box's top fanned from a vertex 1e-9 inside its front edge: one triangle 1e-9 high
    v, f = meshgen.box()
    top = np.flatnonzero(np.all(np.isclose(v[f][:, :, 2], 1.0), axis=1))
    v = np.vstack([v, [[0.5, 1e-9, 1.0]]])
    ring = [4, 5, 7, 6]  # (0,0,1) (1,0,1) (1,1,1) (0,1,1): counter-clockwise seen from +z
    fan = [(8, ring[k], ring[(k + 1) % 4]) for k in range(4)]
    s = prepare_mesh((v, np.vstack([np.delete(f, top, axis=0), fan])))
    assert s.summary()["removed_faces"] == 0 and len(s.faces) == 14 and s.watertight
    assert s.n_facets == 6 and s.n_edges == 12  # the sliver is part of the top facet


def test_float32_input_is_accepted_and_stored_as_float64():
    v, f = meshgen.l_prism()
    scene = prepare_mesh((v.astype(np.float32), f.astype(np.int32)))
    assert scene.vertices.dtype == np.float64 and scene.faces.dtype == np.int64
    assert scene.n_facets == 8


# --------------------------------------------------------------------------- refusals


def test_refuses_empty_and_nonfinite():
    with pytest.raises(SphprepError, match="empty"):
        prepare_mesh((np.zeros((0, 3)), np.zeros((0, 3), int)))
    v, f = meshgen.box()
    v[3, 1] = np.nan
    with pytest.raises(SphprepError, match="NaN or infinite"):
        prepare_mesh((v, f))
    v[3, 1] = np.inf
    with pytest.raises(SphprepError, match="NaN or infinite"):
        prepare_mesh((v, f))
    with pytest.raises(SphprepError, match="empty after removing degenerate"):
        prepare_mesh((np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float), np.array([[0, 1, 2]])))
    with pytest.raises(SphprepError, match="outside 0..7"):
        prepare_mesh((meshgen.box()[0], np.array([[0, 1, 9]])))


def test_refuses_open_mesh_and_reports_where():
    v, f = meshgen.box()
    top = np.flatnonzero(np.all(v[f][:, :, 2] == 1.0, axis=1))  # the two triangles of z = 1
    with pytest.raises(SphprepError, match=r"open: 4 boundary edges in 1 holes.*\(0\.5, 0\.5, 1\).*--allow-open"):
        prepare_mesh((v, np.delete(f, top, axis=0)))
    scene = prepare_mesh((v, np.delete(f, top[:1], axis=0)), allow_open=True)
    assert len(scene.open_edges) == 3 and not scene.watertight
    assert any(w.startswith("open mesh: 3 boundary edges") for w in scene.warnings)
    # facets and features are still found: 6 facets (the top one a single triangle)
    assert scene.n_facets == 6


def test_refuses_non_manifold_edge():
    a = meshgen.box()
    b = meshgen.box((1, 1, 0), (2, 2, 1))  # shares the edge x = y = 1 with a
    v, f = meshgen.combine(a, b)
    with pytest.raises(SphprepError, match=r"1 non-manifold edges .* at \(1, 1, 0\.5\)"):
        prepare_mesh((v, f))
    # a fin: one extra triangle hanging off an edge of the box
    v, f = meshgen.box()
    v = np.vstack([v, [[0.5, -1.0, 0.5]]])
    f = np.vstack([f, [[0, 1, 8]]])
    with pytest.raises(SphprepError, match=r"1 non-manifold edges .* at \(0\.5, 0, 0\)"):
        prepare_mesh((v, f))


def test_refuses_non_manifold_vertex():
    up = meshgen.pyramid()
    down = (up[0] * np.array([1, 1, -1]) + np.array([0, 0, 2.0]), up[1])  # apex on apex at (0, 0, 1)
    v, f = meshgen.combine(up, down)
    with pytest.raises(SphprepError, match=r"1 non-manifold vertices .* at \(0, 0, 1\)"):
        prepare_mesh((v, f))


def moebius_band(n=24, width=0.3):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    v = []
    for s in (-width, width):
        v.append(np.column_stack([(1 + s * np.cos(t / 2)) * np.cos(t), (1 + s * np.cos(t / 2)) * np.sin(t),
                                  s * np.sin(t / 2)]))
    v = np.vstack(v)
    f = []
    for i in range(n):
        j = (i + 1) % n
        a, b = i, i + n
        c, d = (j, j + n) if j else (j + n, j)  # the half twist swaps the two rims at the seam
        f += [(a, c, b), (b, c, d)]
    return v, np.array(f)


def test_refuses_non_orientable_surface_even_with_allow_open():
    v, f = moebius_band()
    for allow in (False, True):
        with pytest.raises(SphprepError, match="non-orientable"):
            prepare_mesh((v, f), allow_open=allow)


def test_refuses_bad_options():
    with pytest.raises(SphprepError, match="fluid must be"):
        prepare_mesh(meshgen.box(), fluid="both")
    with pytest.raises(SphprepError, match="support radius"):
        prepare_mesh(meshgen.box(), h=0.0)
    with pytest.raises(SphprepError, match="coplanar tolerance"):
        prepare_mesh(meshgen.box(), coplanar_tol_deg=-1)


def test_refuses_unreadable_files(tmp_path):
    with pytest.raises(SphprepError, match="does not exist"):
        prepare_mesh(tmp_path / "missing.obj")
    junk = tmp_path / "junk.stl"
    junk.write_bytes(b"\x00\x01garbage")
    with pytest.raises(SphprepError, match="cannot read|holds no triangles"):
        prepare_mesh(junk)
    unknown = tmp_path / "mesh.xyz123"
    unknown.write_text("1 2 3\n")
    with pytest.raises(SphprepError, match="cannot read"):
        prepare_mesh(unknown)


# --------------------------------------------------------------------------- orientation


@pytest.mark.parametrize("fluid, sign", [("outside", 1.0), ("inside", -1.0)])
def test_flipped_faces_are_fixed_and_oriented_by_fluid_side(fluid, sign):
    v, f = meshgen.l_prism()
    scene = prepare_mesh((v, meshgen.flip_faces(f, [0, 5, 7, 12])), fluid=fluid)
    # independent truth: a point just off each face along its normal is outside the L (obstacle)
    # or inside it (container), by the generalised winding number of the *unmodified* outward mesh
    tri_out = v[f]
    probe = scene.vertices[scene.faces].mean(axis=1) + 1e-6 * scene.face_normals
    inside = np.abs(winding_numbers(probe, tri_out)) > 0.5
    assert np.all(inside == (fluid == "inside"))
    assert scene.signed_volume == pytest.approx(sign * 3.0, rel=1e-12)
    topo = edge_topology(scene.faces, len(scene.vertices))
    pairs = topo.interior
    assert np.all(topo.start[pairs[:, 0]] == topo.end[pairs[:, 1]])  # consistent winding


def test_each_body_is_oriented_on_its_own_and_nesting_is_respected():
    big = meshgen.box((-2, -2, -2), (2, 2, 2))
    small = meshgen.box()
    far = meshgen.box((5, 5, 5), (6, 6, 6))
    v, f = meshgen.combine(big, (small[0], meshgen.flip_faces(small[1], np.arange(12))), far)
    # obstacle: the big box is solid with a cavity (the small box) and the far box is a second solid
    s = prepare_mesh((v, f), fluid="outside")
    assert s.n_bodies == 3 and s.summary()["bodies"] == 3
    assert sorted(s.body_depth.tolist()) == [0, 0, 1]
    assert s.signed_volume == pytest.approx(64 - 1 + 1)
    # container: the big box holds fluid with an obstacle (small box) in it; the far box is another tank
    s = prepare_mesh((v, f), fluid="inside")
    assert s.signed_volume == pytest.approx(-64 + 1 - 1)
    small_body = s.face_body[np.flatnonzero(np.all(np.abs(s.vertices[s.faces]) <= 1, axis=(1, 2)))[0]]
    small_faces = s.faces[s.face_body == small_body]
    # the obstacle's normals point out of it: positive volume for its faces alone
    t = s.vertices[small_faces] - 0.5
    assert np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6 == pytest.approx(1.0)


def test_winding_numbers_of_a_box():
    v, f = meshgen.box()
    w = winding_numbers(np.array([[0.5, 0.5, 0.5], [2.0, 0.5, 0.5], [0.5, 0.5, -3.0]]), v[f])
    assert np.allclose(w, [1.0, 0.0, 0.0], atol=1e-12)


# --------------------------------------------------------------------------- the real meshes

#: outcome per file in ../shared/meshes, from SOURCES.md's measured properties:
#: ("ok", bodies) or ("ok-open", open edges) for --allow-open, or (refusal pattern, None)
REAL = {
    "bunny.off": ("ok", 1),
    "armadillo.obj": ("ok", 1),
    "spot.ply": ("ok", 1),
    "spot_low_resolution.obj": ("ok", 1),  # vt/vn split on load: welding restores 829 vertices
    "fandisk.obj": ("ok", 1),
    "torus.obj": ("ok", 1),
    "quadknot.obj": ("ok", 1),
    "decimated-knight.off": ("ok", 1),
    "BoxOpenedHole.obj": ("ok", 1),  # closed genus-1 thick-walled box after welding
    "UnitBox.obj": ("ok", 1),
    "7_8ths_cube.stl": ("ok", 1),  # STL soups: closed after welding
    "angle_block.STL": ("ok", 1),
    "octagonal_pocket.stl": ("ok", 1),
    "multibody.stl": ("ok", 2),  # two closed solids, inconsistent winding and one inverted
    "capsule.obj": ("ok", 1),  # its 200 collapsed pole triangles (the 202 non-manifold edges) are removed
    "EmitterBox.obj": ("ok", 1),  # every face twice (both windings): the 28 duplicates are removed
    "cube_no_bottom.obj": ("ok-open", 8),  # 8 boundary edges at the open bottom
    "soup.stl": ("ok-open", 300),  # 100 disjoint triangles
    "bun_zipper_res3.ply": ("non-manifold edges", None),
    "Dragon_50k.obj": ("non-manifold edges", None),
    "shared.STL": ("1 non-manifold edges", None),
    "joined_tetrahedra.obj": ("3 non-manifold edges", None),
    "not_convex.obj": ("12 non-manifold edges", None),
    "triple_vierbein.obj": ("20 non-manifold edges", None),
    "hourglass_ico.obj": ("1 non-manifold vertices", None),  # two icosahedra touching at a vertex
    "teapot.obj": ("non-manifold vertices", None),  # open patches that also touch at a vertex
    # fan-triangulated n-gons: their zero-area caps are split away (T-junctions), and then two faces of
    # the wall at x = 10 lie on top of each other across the edge (10, 0, -4)-(10, 0, -6)
    "wallhole.obj": ("folds back on itself", None),
    "moebius.obj": ("non-orientable", None),
}


def test_every_real_mesh_has_an_expectation(shared_meshes):
    files = {p.name for p in shared_meshes.iterdir() if p.suffix.lower() != ".md"}
    assert files == set(REAL), "update REAL when ../shared/meshes changes"


@pytest.mark.parametrize("name", sorted(REAL))
def test_real_mesh(shared_meshes, name):
    outcome, count = REAL[name]
    path = shared_meshes / name
    if outcome == "ok":
        scene = prepare_mesh(path)
        assert scene.watertight and scene.n_bodies == count
        assert scene.source_name == name and len(scene.source_sha256) == 64
        # every body closed and outward (obstacle): total volume positive, each body's too
        tri = scene.vertices[scene.faces]
        six_v = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))
        assert np.all(np.bincount(scene.face_body, weights=six_v) > 0)
        # trimesh's own repair as the independent volume: merge, split into bodies, fix normals
        ref = trimesh.load(path, force="mesh", process=False)
        ref.merge_vertices(merge_tex=True, merge_norm=True)
        ref.update_faces(ref.nondegenerate_faces())
        ref.update_faces(ref.unique_faces())
        parts = ref.split(only_watertight=False)
        for part in parts:
            trimesh.repair.fix_normals(part)
        assert scene.signed_volume == pytest.approx(sum(abs(p.volume) for p in parts), rel=1e-6)
    elif outcome == "ok-open":
        with pytest.raises(SphprepError, match="open"):
            prepare_mesh(path)
        scene = prepare_mesh(path, allow_open=True)
        assert len(scene.open_edges) == count
    else:
        with pytest.raises(SphprepError, match=outcome):
            prepare_mesh(path, allow_open=True)


def test_real_mesh_counts_match_sources_md(shared_meshes):
    # SOURCES.md: merged vertex and face counts of the clean files, and bodies of multibody.stl
    expected = {"bunny.off": (3485, 6966), "spot_low_resolution.obj": (829, 1654), "7_8ths_cube.stl": (14, 24),
                "angle_block.STL": (352, 704), "octagonal_pocket.stl": (1631, 3262), "quadknot.obj": (1440, 2880),
                "UnitBox.obj": (8, 12), "multibody.stl": (20, 32)}
    for name, (nv, nf) in expected.items():
        s = prepare_mesh(shared_meshes / name)
        assert (len(s.vertices), len(s.faces)) == (nv, nf), name
