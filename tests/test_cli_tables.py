"""`sphprep tables` on the command line: JSON report, files, refusals, progress bar."""
from __future__ import annotations

import io
import json
import re

import numpy as np
from click.testing import CliRunner

import meshgen
from sphprep.cli import main
from sphprep.cli.tables import ProgressBar
from sphprep.h5io import sha256_file
from sphprep.prep.scene import prepare_mesh
from sphprep.tables_file import load_tables

FAST = ["--resolution", "edge=8x8,octant=8,plane=64", "--resolution", "slice=8", "--resolution", "vertex=8",
        "--validation", "200"]


def _run(args):
    # stderr apart from stdout, so that --json's stdout can be parsed as it is
    try:
        runner = CliRunner(mix_stderr=False)
    except TypeError:  # click >= 8.2 always keeps them apart
        runner = CliRunner()
    return runner.invoke(main, args)


def test_generic_json_is_one_object_with_the_documented_fields(tmp_path):
    out = tmp_path / "g.h5"
    res = _run(["tables", "--h", "0.5", "--kernel", "wendland", "-o", str(out), "--json", *FAST])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)  # exactly one JSON document, nothing else on stdout
    assert report["kernel"] == "wendland" and report["h"] == 0.5 and report["left_out"]
    assert isinstance(report["seconds"], float) and report["output"] == str(out)
    names = [t["name"] for t in report["tables"]]
    assert names == ["plane", "edge", "octant"]
    kinds = {t["name"]: t["kind"] for t in report["tables"]}
    assert kinds == {"plane": "plane", "edge": "edge", "octant": "vertex"}
    tables = load_tables(out)
    for row in report["tables"]:
        e = tables.entries[row["name"]]
        assert row["shape"] == list(e.shape) and row["max_error"] == e.max_error
        assert isinstance(row["bytes"], int) and row["bytes"] >= e.values.size * 4
    # sizes are bytes on disk: the file's size in total, each table's stored (compressed) bytes
    assert report["total_bytes"] == out.stat().st_size >= sum(t["bytes"] for t in report["tables"])
    assert report["memory_bytes"] == sum(t["memory_bytes"] for t in report["tables"])
    assert "scene" not in report
    # no bar when stderr is not a terminal: only timestamped progress lines (once the bake runs > 2 s)
    assert "\r" not in res.stderr
    assert all(re.match(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ sphprep tables: ", line)
               for line in res.stderr.splitlines()), res.stderr


def test_scene_json_reports_betas_shapes_and_the_scene_file_hash(tmp_path):
    scene_path = prepare_mesh(meshgen.l_prism(), fluid="outside", h=0.3).save(tmp_path / "l.scene.h5")
    out = tmp_path / "l.tables.h5"
    res = _run(["tables", "--h", "0.3", "--scene", str(scene_path), "-o", str(out), "--json", *FAST])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    sc = report["scene"]
    assert np.allclose(sc["edge_betas_deg"], [90.0]) and sc["vertex_shapes"] == 2 and sc["vertices_left_out"] == 0
    assert sc["sha256"] == sha256_file(scene_path)
    # the L's corners and saddles are orthogonal: one octant table serves both shapes
    assert sc["vertices_octant"] == 12
    assert [(t["name"], t["kind"]) for t in report["tables"]] == [("plane", "plane"), ("edges/slice_000", "edge"),
                                                                  ("octant", "vertex")]
    assert load_tables(out).scene_sha256 == sha256_file(scene_path)


def test_max_vertex_shapes_reaches_the_bake_and_the_report(tmp_path):
    # a square pyramid: two vertex shapes (the four base corners, the apex); room for one table
    scene_path = prepare_mesh(meshgen.pyramid(0.5, 0.6), fluid="outside", h=0.2).save(tmp_path / "p.scene.h5")
    out = tmp_path / "p.tables.h5"
    res = _run(["tables", "--h", "0.2", "--scene", str(scene_path), "-o", str(out), "--json", "--max-vertex-shapes",
                "1", *FAST])
    assert res.exit_code == 0, res.output
    sc = json.loads(res.stdout)["scene"]
    assert sc["vertex_shapes"] == 2 and sc["vertex_shapes_tabulated"] == 1 and sc["vertices_over_shape_cap"] == 1
    assert sorted(load_tables(out).scene_map["vertex_shape"]) == [-1, 0, 0, 0, 0]
    res = _run(["tables", "--h", "0.2", "--scene", str(scene_path), "-o", str(tmp_path / "q.h5"),
                "--max-vertex-shapes", "-1"])
    assert res.exit_code == 2 and "--max-vertex-shapes" in res.stderr and not (tmp_path / "q.h5").exists()


def test_refusals_are_one_line_and_exit_2(tmp_path):
    out = tmp_path / "g.h5"
    assert _run(["tables", "--h", "1", "-o", str(out), *FAST, "--quiet"]).exit_code == 0
    res = _run(["tables", "--h", "1", "-o", str(out), *FAST])
    assert res.exit_code == 2 and "already exists" in res.stderr and res.stderr.count("\n") == 1
    assert _run(["tables", "--h", "1", "-o", str(out), "--force", *FAST]).exit_code == 0
    res = _run(["tables", "--h", "1", "-o", str(tmp_path / "x.h5"), "--resolution", "edge=axb"])
    assert res.exit_code == 2 and "bad resolution" in res.stderr and res.stderr.count("\n") == 1
    res = _run(["tables", "--h", "-1", "-o", str(tmp_path / "y.h5")])
    assert res.exit_code == 2 and "positive" in res.stderr
    res = _run(["tables", "--h", "1", "--scene", str(tmp_path / "none.h5"), "-o", str(tmp_path / "z.h5")])
    assert res.exit_code == 2 and "does not exist" in res.stderr


def test_human_output_prints_the_measured_errors(tmp_path):
    res = _run(["tables", "--h", "2", "-o", str(tmp_path / "g.h5"), *FAST])
    assert res.exit_code == 0
    assert "max err" in res.stdout and "octant" in res.stdout and "baked in" in res.stdout


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_only_on_a_terminal_after_its_delay():
    term = _Terminal()
    bar = ProgressBar(stream=term, delay=0.0)
    bar("edge table", 5, 10)
    bar("edge table", 10, 10)
    bar.close()
    assert "edge table" in term.getvalue() and "100.0%" in term.getvalue() and term.getvalue().endswith("\n")
    slow = _Terminal()
    bar = ProgressBar(stream=slow, delay=60.0)  # a bake shorter than its delay shows nothing
    bar("edge table", 10, 10)
    bar.close()
    assert slow.getvalue() == ""
    quiet = _Terminal()
    bar = ProgressBar(enabled=False, stream=quiet, delay=0.0)
    bar("edge table", 10, 10)
    assert quiet.getvalue() == ""
    pipe = io.StringIO()  # not a terminal: timestamped log lines instead of a bar
    bar = ProgressBar(stream=pipe, delay=0.0)
    bar("edge table", 10, 10)
    assert "\r" not in pipe.getvalue() and "sphprep tables: edge table: 10/10 (100%)" in pipe.getvalue()
