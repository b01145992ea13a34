"""`sphprep eval`: particle file formats, outputs, the JSON summary and refusals."""
from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

import meshgen
from sphprep import boundary_for
from sphprep.exact import reference
from sphprep.cli import main
from sphprep.prep.scene import prepare_mesh

H = 0.25


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("eval")
    v, f = meshgen.box()
    sc = prepare_mesh(trimesh.Trimesh(v, f, process=False), fluid="inside", h=H)
    path = d / "box.scene.h5"
    sc.save(path)
    return sc, path


def points():
    rng = np.random.default_rng(3)
    return rng.uniform(0.0, 1.0, (300, 3))


def run(*args):
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.output


@pytest.mark.parametrize("fmt", ["npy", "csv", "h5"])
def test_formats_round_trip_and_match_the_api(scene_file, tmp_path, fmt):
    sc, path = scene_file
    x = points()
    src = tmp_path / f"p.{fmt}"
    if fmt == "npy":
        np.save(src, x)
    elif fmt == "csv":
        np.savetxt(src, x, delimiter=",")
    else:
        with h5py.File(src, "w") as f:
            f["positions"] = x
    out = tmp_path / f"g.{fmt}"
    code, text = run("eval", path, src, "--gradient", "-o", out)
    assert code == 0, text
    want = boundary_for(sc).evaluate(x, gradient=True)
    if fmt == "npy":
        got = np.load(out)
    elif fmt == "csv":
        got = np.loadtxt(out, delimiter=",", skiprows=1)
    else:
        with h5py.File(out) as f:
            got = np.column_stack([f["gamma"][()], f["gradient"][()]])
    assert got.shape == (len(x), 4)
    assert np.allclose(got[:, 0], want.gamma, atol=1e-15, rtol=0)
    assert np.allclose(got[:, 1:], want.gradient, atol=1e-12, rtol=0)


def test_json_summary_and_reference_error(scene_file, tmp_path):
    sc, path = scene_file
    x = points()
    src = tmp_path / "p.npy"
    np.save(src, x)
    code, text = run("eval", path, src, "--json", "--reference")
    assert code == 0, text
    s = json.loads(text)
    g = boundary_for(sc).gamma(x)
    assert s["count"] == len(x)
    assert s["gamma_min"] == pytest.approx(g.min()) and s["gamma_max"] == pytest.approx(g.max())
    err = np.abs(g - reference.gamma(sc, x, H))
    assert s["max_error"] == pytest.approx(err.max(), rel=1e-9, abs=1e-15)
    assert s["max_error"] < 1e-5
    # a point is near a boundary when some facet is within h
    near = (np.minimum(x, 1 - x).min(axis=1) < H).sum()
    assert s["near_boundary"] == near
    assert s["inside_solid"] == 0
    # the share of particles on each path, from the diagnostics
    d = boundary_for(sc).diagnostics(x)
    assert s["paths"] == pytest.approx({name: float(np.mean(d["path"] == code))
                                        for code, name in ((0, "far"), (1, "table"), (2, "exact"))})
    # no vertex table at all: the particles near the 8 corners take the exact path, and still count
    # as near a boundary (the exact path reports no planes)
    code, text = run("eval", path, src, "--json", "--reference", "--max-table-error", "0")
    assert code == 0, text
    s0 = json.loads(text)
    assert s0["vertices_without_table"] == 8 and s["vertices_without_table"] == 0
    assert s0["paths"]["exact"] > s["paths"]["exact"] and s0["near_boundary"] == near
    assert s0["max_error"] < 1e-5
    code, text = run("eval", path, src, "--max-table-error", "-1")
    assert code == 2 and "--max-table-error must be a number >= 0" in text and "Traceback" not in text
    assert sum(s["paths"].values()) == pytest.approx(1.0) and s["paths"]["table"] > 0.5
    assert s["vertices_without_table"] == 0


def test_text_summary_gives_the_path_shares(scene_file, tmp_path):
    _, path = scene_file
    src = tmp_path / "p.npy"
    np.save(src, points())
    code, text = run("eval", path, src)
    assert code == 0, text
    line = [ln for ln in text.splitlines() if ln.startswith("paths: ")]
    assert len(line) == 1 and all(f"{name} " in line[0] for name in ("far", "table", "exact")), text


def test_nan_particles_refused_without_output(scene_file, tmp_path):
    _, path = scene_file
    x = points()
    x[7, 1] = np.nan
    src = tmp_path / "p.npy"
    np.save(src, x)
    out = tmp_path / "g.npy"
    code, text = run("eval", path, src, "-o", out)
    assert code == 2
    assert "NaN" in text and "index 7" in text and len(text.strip().splitlines()) == 1
    assert not out.exists()
    assert not list(tmp_path.glob(".*tmp*"))


def test_existing_output_untouched_and_wrong_shapes_refused(scene_file, tmp_path):
    _, path = scene_file
    src = tmp_path / "p.npy"
    np.save(src, points())
    out = tmp_path / "g.npy"
    out.write_bytes(b"keep me")
    code, text = run("eval", path, src, "-o", out)
    assert code == 2 and "--force" in text
    assert out.read_bytes() == b"keep me"
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((4, 2)))
    code, text = run("eval", path, bad)
    assert code == 2 and "(N, 3)" in text
    code, text = run("eval", tmp_path / "missing.h5", src)
    assert code == 2 and "does not exist" in text
