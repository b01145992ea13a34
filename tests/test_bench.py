"""The benchmark harness (sphprep.tools.bench), its standard scenes (sphprep.tools.scenes) and ``sphprep bench``.

Truth: closed-form volumes of the built scenes, the closed-form band volume of a box (Minkowski
sum) for the uniformity of the particle sampler (binomial tolerance stated below), the exact
reference for errors.  No timing is asserted.
"""
from __future__ import annotations

import builtins
import csv
import json

import numpy as np
import pytest
from click.testing import CliRunner

from sphprep.tools import bench, peers, scenes
from sphprep.cli import main
from sphprep.errors import SphprepError

H = 1.0


# ---- scenes ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name, volume", [
    ("box-container", 48.0),                      # 4 x 4 x 3
    ("box-obstacle", 27.0),
    ("l-prism", 12.0 * 3.0),                      # (16 - 4) x 3
    ("acute-prism", 0.5 * 25 * np.sin(np.radians(30)) * 3),
    ("pyramid-pit", 6 * 6 * 3 - 3 * 3 * 2 / 3),   # block minus the pyramid (base 3 x 3, depth 2)
    ("thin-plate", 16.0 / 3.0),
])
def test_built_scenes_are_closed_outward_and_sized_in_h(name, volume):
    for h in (1.0, 0.1):
        spec = scenes.build_scene(name, h)
        m = spec.mesh
        assert m.is_watertight and m.is_winding_consistent
        assert m.volume == pytest.approx(volume * h**3, rel=1e-12)
    assert spec.fluid == ("inside" if name == "box-container" else "outside")


def test_icospheres_lie_on_their_sphere():
    for name, faces in (("icosphere-1", 80), ("icosphere-2", 320)):
        m = scenes.build_scene(name, 0.5).mesh
        assert len(m.faces) == faces
        assert np.allclose(np.linalg.norm(m.vertices, axis=1), 1.0)  # radius 2h
        assert m.volume < 4 / 3 * np.pi


def test_missing_real_meshes_are_skipped_with_a_note(tmp_path):
    specs, notes = scenes.standard_scenes(1.0, names=["box-obstacle", "fandisk", "bunny"], mesh_dir=tmp_path)
    assert [s.name for s in specs] == ["box-obstacle"]
    assert len(notes) == 2 and all("skipped" in n and "not found" in n for n in notes)


def test_real_mesh_is_scaled_to_its_diagonal(shared_meshes):
    spec = scenes.build_scene("fandisk", 0.2, mesh_dir=shared_meshes)
    diag = np.linalg.norm(np.ptp(spec.mesh.vertices, axis=0))
    assert diag == pytest.approx(scenes.REAL_MESH_DIAGONAL_H * 0.2, rel=1e-12)
    assert spec.mesh.is_watertight and spec.mesh.volume > 0


def test_unknown_scene_is_refused():
    with pytest.raises(SphprepError, match="unknown standard scene"):
        scenes.build_scene("teapot")


# ---- particles --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cube():
    return scenes.prepare(scenes.build_scene("box-obstacle", H), h=H)


def _box_distance(x, half):
    q = np.abs(x) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1), np.all(q < 0, axis=1)


def test_band_particles_are_uniform_in_the_fluid_band(cube):
    """Outside a cube of side L the band within r has volume 6 L^2 r + 3 pi L r^2 + 4/3 pi r^3, so the
    fraction of band particles closer than h/2 is known; with n = 4000 its binomial standard deviation
    is below 0.008, and the test allows 4 of them."""
    n = 4000
    pts, kind = bench.sample_particles(cube, H, n, seed=3)
    band = pts[kind == 0]
    assert len(band) == n
    dist, inside = _box_distance(band, 1.5 * H)
    assert not inside.any() and np.all(dist < H) and np.all(dist > 0)

    def shell(r, L=3.0 * H):
        return 6 * L**2 * r + 3 * np.pi * L * r**2 + 4 / 3 * np.pi * r**3

    expected = shell(0.5 * H) / shell(H)
    assert abs(np.mean(dist < 0.5 * H) - expected) < 4 * 0.008


def test_surface_particles_lie_on_faces_edges_and_vertices(cube):
    pts, kind = bench.sample_particles(cube, H, 1000, seed=4)
    half = 1.5 * H
    on_bound = np.isclose(np.abs(pts), half, atol=1e-12, rtol=0).sum(axis=1)
    inside_box = np.all(np.abs(pts) <= half + 1e-12, axis=1)
    assert np.all(inside_box[kind > 0])
    assert np.all(on_bound[kind == 1] >= 1)                 # on a face
    assert np.all(on_bound[kind == 2] >= 2)                 # on an edge of the cube
    assert np.all(on_bound[kind == 3] == 3)                 # at a corner
    assert np.count_nonzero(kind == 1) == 100 and np.count_nonzero(kind == 2) == 50
    assert np.count_nonzero(kind == 3) == 8


def test_continuity_paths_have_the_small_step_and_stay_on_the_fluid_side(cube):
    pts, kind = bench.sample_particles(cube, H, 200, seed=1)
    q = peers.surface_query(cube, H)
    path, valid = bench.continuity_paths(pts[kind == 0], H, 3, seed=1, query=q)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert np.allclose(steps[valid], bench.PATH_STEP_H * H)
    _, inside = _box_distance(path, 1.5 * H)
    assert not np.any(inside[:-1][valid]) and not np.any(inside[1:][valid])
    per_path = len(path) // 3
    assert not valid[per_path - 1] and not valid[2 * per_path - 1]  # no pair across two paths
    assert bench.max_jump(np.arange(5.0) ** 2, np.array([True, True, False, False])) == 3.0


def test_pareto_front():
    t = np.array([1.0, 2.0, 3.0, 0.5, 2.5])
    e = np.array([1e-2, 1e-4, 1e-3, 1.0, 0.0])
    assert bench.pareto_front(t, e).tolist() == [3, 0, 1, 4]


# ---- a tiny run ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_rows():
    spec = scenes.build_scene("box-obstacle", H)
    methods = [peers.ExactReference(), peers.PlanesOnly(), peers.BoundaryParticles(0.5), peers.GridMap(0.5, 1)]
    rows, notes = bench.run_scene(spec, H, "poly6", n_particles=300, methods=methods, repeats=2, n_paths=4, seed=0)
    return {r["method"]: r for r in rows}, notes


def test_run_scene_errors_and_ordering(tiny_rows):
    rows, notes = tiny_rows
    assert set(rows) == {"exact-reference", "planes-only", "boundary-particles", "grid-map"}
    ref = rows["exact-reference"]
    assert ref["max_error"] == 0.0 and ref["rms_error"] == 0.0 and ref["p99_error"] == 0.0
    # the exact reference's own step change is the baseline of the continuity figure
    assert ref["max_jump"] == ref["reference_max_jump"] > 0
    # one step of 1e-3 h changes gamma by at most |grad gamma| 1e-3 h, and |grad gamma| < 2/h here
    assert ref["reference_max_jump"] < 2e-3
    # planes only counts back half-spaces near the cube's edges: both large errors and jumps
    assert rows["planes-only"]["max_error"] > 0.3
    assert rows["planes-only"]["max_jump"] > 100 * ref["max_jump"]
    assert rows["boundary-particles"]["max_error"] < rows["planes-only"]["max_error"]
    for r in rows.values():
        assert r["p99_error"] <= r["max_error"] and r["rms_error"] <= r["max_error"]
        assert r["seconds_per_million_min"] <= r["seconds_per_million"] <= r["seconds_per_million_max"]
        assert r["n_particles"] == 300 + 30 + 15 + 8
    assert rows["boundary-particles"]["memory_bytes"] > 0 and rows["grid-map"]["memory_bytes"] > 0


def test_results_files_have_the_schema(tiny_rows, tmp_path):
    rows, notes = tiny_rows
    paths = bench.write_results(list(rows.values()), tmp_path, notes + ["a note"])
    data = json.loads(paths["json"].read_text())
    assert isinstance(data, list) and len(data) == 4
    for r in data:
        assert set(bench.ROW_KEYS) <= set(r)
        assert r["method"] in peers.METHOD_IDS
        assert isinstance(r["max_error"], float) and isinstance(r["memory_bytes"], int)
    with open(paths["csv"]) as fh:
        table = list(csv.DictReader(fh))
    assert list(table[0])[: len(bench.ROW_KEYS)] == list(bench.ROW_KEYS)
    assert [float(t["max_error"]) for t in table] == [r["max_error"] for r in data]
    assert "a note" in paths["notes"].read_text()
    md = bench.markdown_table(list(rows.values()))
    assert md.count("\n") == 1 + len(rows) and "| box-obstacle | exact-reference |" in md


def test_plot_is_written(tiny_rows, tmp_path):
    pytest.importorskip("matplotlib")
    rows, _ = tiny_rows
    path = bench.plot_error_vs_time(list(rows.values()), tmp_path / "p.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_without_matplotlib_says_how_to_install(tiny_rows, tmp_path, monkeypatch):
    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name.split(".")[0] == "matplotlib":
            raise ImportError("No module named 'matplotlib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    rows, _ = tiny_rows
    with pytest.raises(SphprepError, match=r"pip install 'sphprep\[plot\]'"):
        bench.plot_error_vs_time(list(rows.values()), tmp_path / "p.png")
    assert not (tmp_path / "p.png").exists()


# ---- the command ------------------------------------------------------------------------------
def test_cli_quick_json(tmp_path):
    out = tmp_path / "res"
    result = CliRunner().invoke(main, ["bench", "--scenes", "box-obstacle", "--quick", "--particles", "300",
                                       "--repeats", "1", "--json", "--out", str(out)])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert rows == json.loads((out / "results.json").read_text())
    by = {(r["method"], r["setting"]): r for r in rows}
    methods = {r["method"] for r in rows}
    assert {"exact-reference", "planes-only", "boundary-particles", "akinci", "grid-map",
            "sphprep-scene", "sphprep-generic"} <= methods
    assert by["exact-reference", ""]["max_error"] == 0.0
    # obvious orderings: on a cube the runtime is exact to the tables' error (generic tables cover
    # its orthogonal corners), its cubic tables beat the h/2 lattice, which beats the plane sum;
    # finer lattices and grids do better
    assert by["sphprep-generic", "shipped cubic"]["max_error"] < 1e-5
    cubic = [r for r in rows if r["method"] == "sphprep-scene" and r["setting"].endswith("cubic")][0]
    assert cubic["max_error"] < by["boundary-particles", "h/2"]["max_error"] < by["planes-only", ""]["max_error"]
    assert by["boundary-particles", "h/4"]["max_error"] < by["boundary-particles", "h/2"]["max_error"]
    assert by["grid-map", "h/4 tricubic"]["max_error"] < by["grid-map", "h/4 trilinear"]["max_error"]
    assert (out / "results.csv").is_file()


@pytest.mark.parametrize("args, message", [
    (["--particles", "0"], "--particles must be positive"),
    (["--scenes", "nope"], "unknown scene"),
    (["--h", "-1"], "--h must be a positive"),
    (["missing.obj"], "not found"),
])
def test_cli_refuses_bad_input(args, message, tmp_path):
    result = CliRunner().invoke(main, ["bench", "--out", str(tmp_path), *args])
    assert result.exit_code == 2
    assert message in result.stderr and result.stderr.count("\n") == 1
