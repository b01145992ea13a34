"""Scenes made of parts that overlap or touch, surfaces that cross or fold, and OBJ files that
trimesh alone reads wrongly (issue 12)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

import meshgen
from sphprep import Boundary, SphprepError, bake_tables, prepare_mesh
from sphprep.cli import main
from sphprep.exact import reference


def _write_obj(path, v, f):
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_overlapping_boxes_become_their_union_with_the_same_gamma():
    a = meshgen.box()
    b = meshgen.box((0.5, 0.0, 0.0), (1.5, 1.0, 1.0))
    scene = prepare_mesh(meshgen.combine(a, b), h=0.2)
    s = scene.summary()
    assert (s["bodies"], s["merged_bodies"], s["facets"], s["shared_vertices"]["total"]) == (1, 2, 6, 8)
    assert scene.signed_volume == pytest.approx(1.5, abs=1e-12)
    assert "replaced by their union" in scene.warnings[0]
    truth = prepare_mesh(meshgen.box((0.0, 0.0, 0.0), (1.5, 1.0, 1.0)), h=0.2)
    x = np.random.default_rng(1).uniform(-0.3, 1.8, size=(400, 3))
    np.testing.assert_allclose(reference.gamma(scene, x, 0.2), reference.gamma(truth, x, 0.2), atol=1e-12)


def test_no_union_refuses_naming_the_bodies():
    mesh = meshgen.combine(meshgen.box(), meshgen.box((5, 5, 5), (6, 6, 6)), meshgen.box((0.5,) * 3, (1.5,) * 3))
    with pytest.raises(SphprepError, match=r"bodies 0 and 2 overlap or touch .* near \("):
        prepare_mesh(mesh, union=False)


def test_lid_touching_a_box_and_obstacle_pushed_into_a_tank_floor_are_merged():
    lid = prepare_mesh(meshgen.combine(meshgen.box(), meshgen.box((0.2, 0.2, 1.0), (0.8, 0.8, 1.1))))
    assert (lid.n_bodies, lid.summary()["merged_bodies"]) == (1, 2)
    assert lid.signed_volume == pytest.approx(1.0 + 0.036, abs=1e-12)
    tank = meshgen.box((-1, -1, -1), (2, 2, 2))
    floor = prepare_mesh(meshgen.combine(tank, meshgen.box((0, 0, -1.5), (1, 1, 0.5))), fluid="inside")
    # the fluid is the tank's inside less the part of the obstacle in it
    assert (floor.n_bodies, floor.summary()["merged_bodies"]) == (1, 2)
    assert floor.signed_volume == pytest.approx(-(27 - 1.5), abs=1e-12)


def test_nested_bodies_that_do_not_touch_are_kept():
    scene = prepare_mesh(meshgen.combine(meshgen.box((-1, -1, -1), (2, 2, 2)), meshgen.box()), fluid="inside")
    assert (scene.n_bodies, scene.summary()["merged_bodies"]) == (2, 0)


def test_cli_reports_merged_bodies_in_json_and_refuses_with_no_union(tmp_path):
    path = _write_obj(tmp_path / "two.obj", *meshgen.combine(meshgen.box(), meshgen.box((0.5,) * 3, (1.5,) * 3)))
    runner = CliRunner()
    res = runner.invoke(main, ["mesh", str(path), "-o", str(tmp_path / "s.h5"), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["merged_bodies"] == 2
    res = runner.invoke(main, ["mesh", str(path), "-o", str(tmp_path / "t.h5"), "--no-union"])
    assert res.exit_code == 2 and "bodies 0 and 1 overlap or touch" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not (tmp_path / "t.h5").exists()


def test_a_body_that_crosses_itself_is_refused_with_a_location():
    v, f = meshgen.box()
    v = v.copy()
    v[7] = [-0.5, 0.5, 0.5]  # the (1,1,1) corner pushed through the opposite face
    with pytest.raises(SphprepError, match=r"body 0 intersects itself: .* near \(-?[0-9.]+, -?[0-9.]+, -?[0-9.]+\)"):
        prepare_mesh((v, f))


def _folded_l_prism():
    """An L prism whose top cap is a fan from vertex 1: triangle (1, 3, 4) folds back over (1, 2, 3)."""
    poly = np.array([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)], float)
    v, f = meshgen.prism(poly)
    n = len(poly)
    top = [(1 + n, k + n, (k + 1) % n + n) for k in list(range(2, n)) + [0]]
    bottom_and_sides = [t for t in f.tolist() if not all(i >= n for i in t)]
    return v, np.array(bottom_and_sides + top, dtype=np.int64)


def test_a_folded_cap_is_refused_naming_the_edge():
    v, f = _folded_l_prism()
    with pytest.raises(SphprepError, match=r"folds back on itself .* edge from vertex (7|9) \(2, 0, 1\) to vertex (9|7)"):
        prepare_mesh((v, f))


def _knife_prism(delta, length=8.0, leg=4.0):
    """A solid wedge of opening angle ``delta`` (rad), its edge along z through the origin."""
    c, s = leg * np.cos(0.5 * delta), leg * np.sin(0.5 * delta)
    return meshgen.prism([(0.0, 0.0), (c, -s), (c, s)], length)


def test_a_knife_edge_of_1e_6_rad_is_a_wedge_not_a_fold():
    """The knife's faces are 4e-6 apart at their far ends, four times the weld tolerance (1e-7 of the
    diagonal): a resolved wedge, and gamma there is the exact integral."""
    h = 1.0
    sc = prepare_mesh(_knife_prism(1e-6), h=h)
    assert sc.summary()["shared_edges"]["total"] == 9
    pts = np.array([[x, y, 4.0] for x in (-0.5, -1e-3, 1e-7, 0.5, 2.0) for y in (-0.3, 1e-9, 0.2)])
    got = Boundary(sc, bake_tables(h, "poly6", scene=sc)).gamma(pts)
    want = reference.Reference(sc.vertices, sc.faces, h).gamma(pts)
    assert np.abs(got - want).max() < 1e-9


def test_a_fold_tilted_by_rounding_is_still_refused():
    """The folded cap of the L prism with one cap vertex moved 1e-9 off its plane (float32-like
    rounding, far below half the weld tolerance): the faces still lie on top of each other."""
    v, f = _folded_l_prism()
    v = v.copy()
    v[9, 2] += 1e-9  # vertex 9 is in both folded pairs of faces
    with pytest.raises(SphprepError, match=r"folds back on itself"):
        prepare_mesh((v, f))


def test_obj_with_zero_based_indices_is_refused(tmp_path):
    path = tmp_path / "zero.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 0 2 1\nf 0 1 3\nf 0 3 2\nf 1 2 3\n")
    with pytest.raises(SphprepError, match=r"line 5: face index 0 .* 0-based"):
        prepare_mesh(path)


def test_obj_with_a_latin1_comment_loads(tmp_path):
    path = tmp_path / "latin1.obj"
    text = "# mod\xe8le caf\xe9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    path.write_bytes(text.encode("latin-1"))
    scene = prepare_mesh(path)
    assert scene.n_facets == 4 and scene.signed_volume == pytest.approx(1 / 6)


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".off"])
def test_random_bytes_give_a_true_reason(tmp_path, suffix):
    path = tmp_path / f"noise{suffix}"
    path.write_bytes(np.random.default_rng(3).bytes(4000))
    with pytest.raises(SphprepError) as err:
        prepare_mesh(path)
    message = str(err.value)
    assert "charset_normalizer" not in message and "No module" not in message
    assert "cannot read" in message or "holds no triangles" in message
