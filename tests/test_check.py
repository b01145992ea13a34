"""Tests of the stress suite (sphprep.tools.check, ``sphprep check``) and the hydrostatic tank example.

A fast subset of the suite's cases must pass; the suite's criteria must catch injected faults
(a jump, a wrong gradient); the case geometry is checked against independent areas and volumes;
the tank runs a few steps without blowing up or losing particles.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from sphprep.cli import main
from sphprep.exact.integrals import S1, dS1
from sphprep.facade import boundary_for
from sphprep.runtime.boundary import Result
from sphprep.tools import check, hydrostatic_tank

REPO = Path(__file__).resolve().parents[1]


def _shoelace(poly):
    p = np.asarray(poly, float)
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


POLYGONS = {
    "notch-1e-6": [(-4, -3), (4, -3), (4, 3), (1.5e-6, 3), (0, 0), (-1.5e-6, 3), (-4, 3)],
    "slot": [(-4, -6), (4, -6), (4, 0), (0.05, 0), (0.05, -3), (-0.05, -3), (-0.05, 0), (-4, 0)],
    "valley": [(0, 0), (-4, 4 * np.tan(5e-4)), (-4, -3), (4, -3), (4, 4 * np.tan(5e-4))],
    "L": [(0, 0), (4, 0), (4, 2), (2, 2), (2, 4), (0, 4)],
}


@pytest.mark.parametrize("name", sorted(POLYGONS))
def test_triangulation_tiles_the_polygon(name):
    poly = np.asarray(POLYGONS[name], float)
    tris = check.triangulate_polygon(poly)
    assert len(tris) == len(poly) - 2
    def area(a, b, c):
        u, v = poly[b] - poly[a], poly[c] - poly[a]
        return 0.5 * float(u[0] * v[1] - u[1] * v[0])

    areas = [area(*t) for t in tris]
    assert min(areas) > 0
    assert sum(areas) == pytest.approx(_shoelace(poly), rel=1e-12)


def test_prism_mesh_is_closed_with_the_right_volume():
    V, F = check.prism_mesh(POLYGONS["slot"], 8.0)
    m = trimesh.Trimesh(V, F, process=False)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume == pytest.approx(8.0 * _shoelace(POLYGONS["slot"]), rel=1e-12)


def test_every_case_builds_a_closed_outward_mesh():
    for case in check.build_cases(1.0):
        m = trimesh.Trimesh(case.vertices, case.faces, process=False)
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0, case.name
        assert np.all(np.isfinite(case.points)) and len(case.points) > 0, case.name
        assert all(len(p) > 100 for p in case.paths), case.name


#: (case, scopes) run by the tests: about 60 s on 2 cores
TEST_CASES = [(name, check.SCOPES) for name in check.QUICK_CASES] + [
    ("valence/apex-3-convex", check.SCOPES),  # generic tables carry no table for this apex: the exact path
    ("placement/box-container", ("generic",)),
]
def _params():
    out = []
    for name, scopes in TEST_CASES:
        for scope in scopes:
            out.append(pytest.param(name, (scope,), id=f"{name}[{scope}]"))
    return out


@pytest.mark.parametrize("name,scopes", _params())
def test_stress_case_passes(name, scopes):
    (case,) = check.build_cases(1.0, [name])
    rows = check.SuiteRunner("poly6").run_case(case, scopes)
    assert len(rows) == len(scopes)
    for row in rows:
        assert row.passed, f"{row.name}: {row.note}"
        assert 0.0 <= row.gamma_min <= row.gamma_max <= 1.0
        assert np.isfinite(row.max_error) and np.isfinite(row.max_jump)


class _FaultyBoundary:
    """A Boundary with a deliberate fault: gamma lowered by ``jump`` beyond the plane x = ``at`` (a step
    across it), or every gradient scaled by ``slope_factor``."""

    def __init__(self, boundary, jump=0.0, at=0.0, slope_factor=1.0):
        self._b, self.jump, self.at, self.slope_factor = boundary, jump, at, slope_factor
        self.h, self.kernel, self.tables = boundary.h, boundary.kernel, boundary.tables

    def evaluate(self, points, gradient=True, diagnostics=False):
        r = self._b.evaluate(points, gradient=gradient, diagnostics=diagnostics)
        x = np.asarray(points, float)
        g = r.gamma - self.jump * (x[:, 0] > self.at)
        return Result(g, None if r.gradient is None else r.gradient * self.slope_factor, r.diagnostics)

    def gamma(self, points):
        return self.evaluate(points, gradient=False).gamma


def _faulty(**kw):
    return lambda scene, tables: _FaultyBoundary(boundary_for(scene, tables), **kw)


def test_suite_catches_a_small_jump():
    (case,) = check.build_cases(1.0, ["scale/float32"])
    # a step across a plane through the middle of the case's particles and paths
    at = float(np.median(np.vstack([case.points] + list(case.paths))[:, 0]))
    (row,) = check.SuiteRunner("poly6", make_boundary=_faulty(jump=2e-4, at=at)).run_case(case, ("generic",))
    assert not row.passed
    assert "jump" in row.note and row.max_jump > 1e-4
    # the injected step is the whole error, up to the tables' own
    assert 0.99 * 2e-4 <= row.max_error <= 2e-4 + 1e-5


def test_suite_catches_a_wrong_gradient():
    (case,) = check.build_cases(1.0, ["scale/float32"])
    (row,) = check.SuiteRunner("poly6", make_boundary=_faulty(slope_factor=1.05)).run_case(case, ("generic",))
    assert not row.passed
    assert "finite differences" in row.note and row.max_error < 1e-5  # values untouched


def test_cli_json_and_refusals():
    runner = CliRunner()
    res = runner.invoke(main, ["check", "--case", "scale/box-1e4", "--tables", "generic", "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert [r["name"] for r in rows] == ["scale/box-1e4 [generic]"]
    assert set(rows[0]) == {"name", "passed", "max_error", "max_jump", "gamma_min", "gamma_max", "note"}
    assert rows[0]["passed"] is True
    res = runner.invoke(main, ["check", "--case", "no-such-case"])
    assert res.exit_code == 2 and "no stress case matches" in res.output
    assert res.output.count("\n") == 1


# ---------------------------------------------------------------------------------------------
# the hydrostatic tank example
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tank():
    return hydrostatic_tank


def test_tank_mesh_volume(tank):
    s = tank.OBSTACLE
    V, F = tank.tank_mesh(s.size, s.obstacle)
    m = trimesh.Trimesh(V, F, process=False)
    assert m.is_watertight and m.is_winding_consistent
    (x0, y0), (x1, y1), hb = s.obstacle
    assert m.volume == pytest.approx(np.prod(s.size) - (x1 - x0) * (y1 - y0) * hb, rel=1e-12)


def test_planes_only_sums_plane_terms(tank):
    """Next to a convex edge of the obstacle, planes only must give S1(d1) + S1(d2) (exact S1), and
    its gradient the sum of the planes' slopes."""
    s = tank.OBSTACLE
    scene = tank.make_scene(s)
    planes = tank.PlanesOnlyBoundary(scene, s.h)
    (x0, y0), (x1, y1), hb = s.obstacle
    # beside the top edge along y at x = x1, both the top and the +x side within h
    d = np.array([[0.3, 0.2], [0.1, 0.5], [0.4, 0.4]]) * s.h
    pts = np.column_stack([x1 + d[:, 0], np.full(3, 0.5 * (y0 + y1)), hb + d[:, 1]])
    expect = S1(d[:, 0], tank.KERNEL, s.h) + S1(d[:, 1], tank.KERNEL, s.h)
    assert np.allclose(planes.gamma_solid(pts), expect, atol=1e-12)
    grad = planes.evaluate(pts).gradient
    slope = -np.column_stack([dS1(d[:, 0], tank.KERNEL, s.h), np.zeros(3), dS1(d[:, 1], tank.KERNEL, s.h)])
    assert np.allclose(grad, slope, atol=1e-9)


def test_tank_smoke(tank):
    """A few steps of both methods: finite, no particle lost by sphprep, report rows complete."""
    results = tank.run_setup(tank.OBSTACLE, steps=6, echo=lambda s: None)
    assert [r.method.split(" (")[0] for r in results] == ["sphprep", "planes only"]
    for r in results:
        assert r.finite and r.steps == 6
        assert np.all(np.isfinite(r.positions)) and np.all(np.isfinite(r.rel_error))
        assert set(r.density) == set(tank.CLASSES)
    assert results[0].penetrated == 0
    assert results[0].max_speed < 0.1 * results[0].c0
