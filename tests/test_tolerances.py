"""Grouping tolerances that fit real files (issue 12): a box, an L prism and a hexagonal tank, rotated
at random and written as float32 STL (trimesh export), get exactly their distinct betas and vertex
shapes, with the accuracy of an ungrouped bake against the exact reference; the tolerances follow
from the error budget and are reported; facets' deviation from their planes is recorded."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

import meshgen
from sphprep import Boundary, bake_tables, boundary_for, load_scene, prepare_mesh
from sphprep.bake.tables import GROUPING_SHARE, grouping_tolerances, plane_slope_bound
from sphprep.cli import main
from sphprep.exact import reference
from sphprep.exact.integrals import dS1

H = 0.25
FAST = dict(resolution="slice=24,vertex=12", validation=200)


def _hexagon_tank():
    ang = np.arange(6) * np.pi / 3
    return meshgen.prism(np.c_[np.cos(ang), np.sin(ang)], height=1.2)


#: name, mesh, fluid side, distinct betas (degrees), distinct vertex shapes
CASES = [("box", meshgen.box(), "outside", [90.0], 1),
         ("l_prism", meshgen.l_prism(), "outside", [90.0], 2),
         ("hex_tank", _hexagon_tank(), "inside", [90.0, 120.0], 1)]


def _float32_stl(tmp_path, name, mesh, seed):
    v, f = mesh
    rot = Rotation.random(random_state=seed).as_matrix()
    tm = trimesh.Trimesh((np.asarray(v, float) - np.mean(v, axis=0)) @ rot.T + [0.3, -0.2, 0.1], f, process=False)
    path = tmp_path / f"{name}.stl"
    tm.export(path)
    return path


def _points(scene, rng):
    pts = [e[0] + rng.random((15, 1)) * (e[1] - e[0]) + rng.normal(0, 0.4 * H, (15, 3)) for e in scene.edge_points]
    pts.append(scene.vertex_position[rng.integers(0, len(scene.vertex_position), 300)]
               + rng.normal(0, 0.5 * H, (300, 3)))
    return np.concatenate(pts)


def test_the_tolerances_follow_from_the_error_budget():
    k = plane_slope_bound("poly6")
    u = np.linspace(-1, 1, 20001)
    assert k == pytest.approx(np.abs(dS1(u, "poly6", 1.0)).max(), rel=1e-6)
    tol = grouping_tolerances("poly6", None)
    assert tol["budget"] == pytest.approx(GROUPING_SHARE * 1e-6)
    assert tol["beta_tol"] * k == pytest.approx(tol["budget"])
    assert tol["shape_tol"] * math.sqrt(3) * k == pytest.approx(tol["budget"])  # sector sum 2 pi
    assert grouping_tolerances("poly6", 1e-4)["beta_tol"] == pytest.approx(100 * tol["beta_tol"])


@pytest.mark.parametrize("name, mesh, fluid, betas, shapes", CASES, ids=[c[0] for c in CASES])
def test_float32_stl_gets_its_exact_betas_and_shapes_with_the_same_accuracy(tmp_path, name, mesh, fluid, betas,
                                                                            shapes):
    path = _float32_stl(tmp_path, name, mesh, seed=len(name))
    scene = prepare_mesh(path, fluid=fluid, h=H)
    assert len(np.unique(scene.edge_beta)) > len(betas)  # round-off scatters the betas ...
    grouped = bake_tables(H, scene=scene, **FAST)
    sc = grouped.info["scene"]
    assert np.allclose(sc["edge_betas_deg"], betas, atol=1e-5)  # ... grouping finds the true ones
    assert sc["vertex_shapes"] == shapes
    assert 0 < sc["max_beta_offset"] <= sc["beta_tol"] and sc["grouping_error_bound"] <= sc["grouping_budget"]
    exact = bake_tables(H, scene=scene, beta_tol=0.0, shape_tol=0.0, **FAST)  # one table per round-off value
    assert len(exact.info["scene"]["edge_betas_deg"]) > len(betas)
    x = _points(scene, np.random.default_rng(1))
    ref = reference.gamma(scene, x, H)
    err_grouped = np.abs(Boundary(scene, grouped).gamma(x) - ref).max()
    err_exact = np.abs(Boundary(scene, exact).gamma(x) - ref).max()
    assert err_grouped <= err_exact + sc["grouping_error_bound"] + 1e-9, (err_grouped, err_exact)


def test_tables_cli_reports_the_tolerances(tmp_path):
    path = _float32_stl(tmp_path, "box", meshgen.box(), seed=3)
    scene_path = prepare_mesh(path, h=H).save(tmp_path / "box.scene.h5")
    res = CliRunner().invoke(main, ["tables", "--h", str(H), "--scene", str(scene_path), "-o", str(tmp_path / "t.h5"),
                                    "--json", "--resolution", "slice=8,vertex=6,plane=32", "--validation", "100"])
    assert res.exit_code == 0, res.output
    sc = json.loads(res.stdout)["scene"]
    assert len(sc["edge_betas_deg"]) == 1 and sc["vertex_shapes"] == 1
    assert sc["beta_tol"] == pytest.approx(grouping_tolerances("poly6", None)["beta_tol"])
    assert sc["shape_tol"] > 0 and sc["grouping_error_bound"] > 0


def test_facets_record_their_deviation_and_mesh_reports_non_planar_ones(tmp_path):
    v, f = meshgen.box()
    v = np.asarray(v, float).copy()
    scene = prepare_mesh((v, f), h=1.0)
    assert scene.facet_deviation.shape == (scene.n_facets,) and scene.facet_deviation.max() < 1e-15
    # lift one corner of the top slightly: the top's two triangles still merge (coplanar tolerance)
    top = np.flatnonzero(v[:, 2] == 1.0)[0]
    v[top, 2] += 1e-6
    bent = prepare_mesh((v, f), h=1.0)
    assert bent.facet_deviation.max() == pytest.approx(
        np.abs(bent.vertices[bent.faces] @ bent.facet_normal[bent.face_facet][:, :, None] -
               bent.facet_offset[bent.face_facet][:, None, None]).max(), rel=1e-9)
    from sphprep.prep.scene import PLANAR_TOL
    from sphprep.runtime.model import PLANAR_TOL as RUNTIME_PLANAR_TOL
    assert PLANAR_TOL == RUNTIME_PLANAR_TOL
    assert bent.summary()["facets_exact_path"] == int(np.count_nonzero(bent.facet_deviation > 1e-7 * 1.0)) >= 1
    # the file keeps it, and the runtime's own count agrees
    out = bent.save(tmp_path / "bent.h5")
    again = load_scene(out)
    assert np.array_equal(again.facet_deviation, bent.facet_deviation)
    assert boundary_for(again).facets_exact == bent.summary()["facets_exact_path"]
    res = CliRunner().invoke(main, ["mesh", str(tmp_path / "bent.obj"), "-o", str(tmp_path / "b.h5"), "--h", "1",
                                    "--json"]) if _obj(tmp_path / "bent.obj", v, f) else None
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["facets_exact_path"] >= 1 and summary["facet_deviation_max"] > 1e-7
    res = CliRunner().invoke(main, ["mesh", str(tmp_path / "bent.obj"), "-o", str(tmp_path / "c.h5"), "--h", "1"])
    assert "deviate more than 1e-07 h" in res.stdout


def _obj(path, v, f):
    path.write_text("".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in v)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    return True
