"""`sphprep mesh` and `sphprep info` through the command line (click's CliRunner, in process)."""
from __future__ import annotations

import json
import sys
import types
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

import meshgen
from sphprep import load_scene
from sphprep.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "step_tank.obj"
REQUIRED_KEYS = {"vertices", "faces", "facets", "fluid", "watertight", "welded_vertices", "removed_faces",
                 "shared_edges", "shared_vertices", "warnings"}


def write_obj(path: Path, vertices, faces) -> Path:
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in np.asarray(vertices, float).tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces)]
    path.write_text("\n".join(lines) + "\n")
    return path


def run(args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_json_is_exactly_one_object_with_the_documented_keys(tmp_path):
    out = tmp_path / "tank.h5"
    r = run(["mesh", EXAMPLE, "--fluid", "inside", "--h", "0.1", "-o", out, "--json"])
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)  # the whole of stdout is one JSON document
    assert REQUIRED_KEYS <= set(data)
    assert data["fluid"] == "inside" and data["watertight"] is True
    assert data["shared_edges"]["fluid_angles_deg"] == {"90.00": 16, "270.00": 8}
    assert data["shared_vertices"] == {"total": 16, "concave": 8, "convex": 4, "saddle": 4}
    assert isinstance(data["warnings"], list)
    assert load_scene(out).summary() == data


def test_report_and_default_output_name(tmp_path, monkeypatch):
    cwd = tmp_path / "work"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    r = run(["mesh", EXAMPLE, "--fluid", "inside"])
    assert r.exit_code == 0, r.output
    assert "facets      11" in r.stdout and "16 shared (8 concave, 4 convex, 4 saddle)" in r.stdout
    assert "90.00" in r.stdout and "270.00" in r.stdout
    # the default output: IN's name with .scene.h5, in the current directory, and nothing else
    assert sorted(p.name for p in cwd.iterdir()) == ["step_tank.scene.h5"]
    # a second run refuses to overwrite; --force overwrites
    again = run(["mesh", EXAMPLE, "--fluid", "inside"])
    assert again.exit_code == 2 and "already exists" in again.stderr
    assert run(["mesh", EXAMPLE, "--fluid", "inside", "--force"]).exit_code == 0


def test_missing_output_folder_is_refused_before_the_work_like_tables_and_eval(tmp_path):
    # mesh, tables and eval treat a missing folder the same way: a one-line refusal, nothing created
    for args in (["mesh", EXAMPLE, "--fluid", "inside"], ["tables", "--h", "1"]):
        r = run(args + ["-o", tmp_path / "out" / "x.h5"])
        assert r.exit_code == 2 and "does not exist; create it first" in r.stderr
        assert not (tmp_path / "out").exists()


def open_box():
    v, f = meshgen.box()
    return v, f[2:]


def two_boxes_sharing_an_edge():
    return meshgen.combine(meshgen.box(), meshgen.box((1, 1, 0), (2, 2, 1)))


def apex_to_apex():
    up = meshgen.pyramid()
    return meshgen.combine(up, (up[0] * np.array([1, 1, -1]) + np.array([0, 0, 2.0]), up[1]))


def with_nan():
    v, f = meshgen.box()
    v = v.copy()
    v[2, 0] = np.nan
    return v, f


REFUSALS = {
    "empty": (lambda p: p.write_text("# nothing here\n"), "holds no triangles"),
    "nan": (lambda p: write_obj(p, *with_nan()), "NaN or infinite"),
    "non-manifold-edge": (lambda p: write_obj(p, *two_boxes_sharing_an_edge()), "1 non-manifold edges"),
    "non-manifold-vertex": (lambda p: write_obj(p, *apex_to_apex()), "1 non-manifold vertices"),
    "open": (lambda p: write_obj(p, *open_box()), "open: 4 boundary edges in 1 holes"),
    "unreadable": (lambda p: p.write_bytes(b"\x00\xff not a mesh at all \x01" * 10), "cannot read|holds no triangles"),
}


@pytest.mark.parametrize("case", sorted(REFUSALS))
def test_refusals_are_one_line_exit_2_and_touch_no_file(tmp_path, case):
    make, pattern = REFUSALS[case]
    src = tmp_path / (f"{case}.obj" if case != "unreadable" else "unreadable.stl")
    make(src)
    out = tmp_path / "new.h5"
    r = run(["mesh", src, "-o", out])
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sphprep: error: ")
    import re

    assert re.search(pattern, lines[0]), lines[0]
    assert r.stdout == ""
    assert not out.exists()
    # an existing output file stays byte-for-byte the same, even with --force
    keep = tmp_path / "keep.h5"
    keep.write_bytes(b"old contents")
    r = run(["mesh", src, "-o", keep, "--force"])
    assert r.exit_code == 2 and keep.read_bytes() == b"old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([src.name, "keep.h5"])


def test_missing_input_file(tmp_path):
    r = run(["mesh", tmp_path / "nope.obj", "-o", tmp_path / "x.h5"])
    assert r.exit_code == 2 and "does not exist" in r.stderr and not (tmp_path / "x.h5").exists()


def test_allow_open_keeps_going_and_warns(tmp_path):
    src = write_obj(tmp_path / "open.obj", *open_box())
    out = tmp_path / "open.h5"
    r = run(["mesh", src, "-o", out, "--allow-open", "--json"])
    assert r.exit_code == 0
    data = json.loads(r.stdout)
    assert data["watertight"] is False and data["open_edges"] == 4
    assert any(w.startswith("open mesh: 4 boundary edges") for w in data["warnings"])
    assert load_scene(out).open_edges.shape == (4, 2)


def test_options_reach_the_scene(tmp_path):
    src = write_obj(tmp_path / "soup.obj", *meshgen.soup(*meshgen.box(), jitter=1e-4))
    out = tmp_path / "s.h5"
    r = run(["mesh", src, "-o", out, "--weld-tol", "1e-3", "--coplanar-tol", "0.5", "--json"])
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["welded_vertices"] == 28 and data["facets"] == 6
    assert data["tolerances"]["weld_tol"] == 1e-3 and data["tolerances"]["coplanar_tol_deg"] == 0.5
    bad = run(["mesh", src, "-o", tmp_path / "t.h5", "--h", "-1"])
    assert bad.exit_code == 2 and "support radius" in bad.stderr


def test_info_describes_a_scene_and_refuses_other_files(tmp_path):
    out = tmp_path / "tank.h5"
    assert run(["mesh", EXAMPLE, "--fluid", "inside", "-o", out]).exit_code == 0
    r = run(["info", out])
    assert r.exit_code == 0
    for text in ("kind        scene (schema version 2)", "step_tank.obj", "fingerprint", "fluid       inside",
                 "11"):
        assert text in r.stdout
    txt = tmp_path / "readme.txt"
    txt.write_text("hi")
    r = run(["info", txt])
    assert r.exit_code == 2 and "not an HDF5 file" in r.stderr
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    r = run(["info", foreign])
    assert r.exit_code == 2 and "not a sphprep file" in r.stderr
    odd = tmp_path / "odd.h5"
    with h5py.File(odd, "w") as f:
        f.attrs["sphprep_kind"] = "weather"
        f.attrs["schema_version"] = 1
    r = run(["info", odd])
    assert r.exit_code == 2 and "unknown kind 'weather'" in r.stderr


def test_info_dispatches_tables_files(tmp_path):
    shipped = Path(__file__).resolve().parents[1] / "tables" / "generic-poly6.h5"
    r = run(["info", shipped])
    assert r.exit_code == 0 and "sphprep tables: generic, kernel poly6" in r.stdout
    old = tmp_path / "tables.h5"
    with h5py.File(old, "w") as f:
        f.attrs["sphprep_kind"] = "tables"
        f.attrs["schema_version"] = 1
    r = run(["info", old])
    assert r.exit_code == 2 and "regenerate it with `sphprep tables`" in r.stderr
