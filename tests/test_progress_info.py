"""What a user sees on long work (issue 12): progress as timestamped log lines on stderr when it is
not a terminal (mesh and tables), a projected duration for long steps, and ``sphprep info`` on the
files ``sphprep eval`` writes."""
from __future__ import annotations

import io
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from sphprep.cli import Progress, main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "step_tank.obj"
STAMP = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ sphprep (mesh|tables): ")


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_progress_writes_timestamped_lines_without_a_terminal(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr("sphprep.cli.time.monotonic", clock)
    out = io.StringIO()
    p = Progress("tables", stream=out, delay=2.0, every=10.0)
    p("edge table", 10, 100)  # before the delay: nothing
    assert out.getvalue() == ""
    clock.t = 3.0
    p("edge table", 20, 100)
    clock.t = 4.0
    p("edge table", 30, 100)  # within `every`: nothing new
    clock.t = 20.0
    p("edge table", 60, 100)
    clock.t = 21.5
    p("octant table", 1, 10)  # a new step: a line
    lines = out.getvalue().splitlines()
    assert len(lines) == 3 and all(STAMP.match(l) for l in lines), lines
    assert "edge table: 20/100 (20%)" in lines[0] and "octant table: 1/10" in lines[2]
    assert "\r" not in out.getvalue()  # no bar in a log


def test_a_long_step_says_how_long_it_will_take(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr("sphprep.cli.time.monotonic", clock)
    out = io.StringIO()
    p = Progress("tables", stream=out)
    p("vertex shape 1/3", 0, 1000)
    clock.t = 10.0
    p("vertex shape 1/3", 50, 1000)  # 10 s for 5 %: about 200 s in all
    text = out.getvalue()
    assert "this step will take about 3.3 min" in text and "left" in text


def test_quiet_and_short_work_print_nothing(tmp_path):
    res = CliRunner().invoke(main, ["mesh", str(EXAMPLE), "-o", str(tmp_path / "s.h5"), "--json"])
    assert res.exit_code == 0 and res.stderr == ""  # done in less than the delay
    out = io.StringIO()
    p = Progress("mesh", enabled=False, stream=out, delay=0)
    p("x", 1, 2)
    assert out.getvalue() == ""


def test_mesh_progress_lines_name_each_step(tmp_path, monkeypatch):
    import sphprep.cli as cli

    monkeypatch.setattr(cli.Progress.__init__, "__defaults__", (True, 0.0, 10.0, 60.0, None, 1.0))  # no delay
    res = CliRunner().invoke(main, ["mesh", str(EXAMPLE), "-o", str(tmp_path / "s.h5"), "--h", "0.2", "--json"])
    assert res.exit_code == 0, res.output
    lines = res.stderr.splitlines()
    assert lines and all(STAMP.match(l) for l in lines)
    for step in ("loading the mesh", "facets, shared edges and vertices", "support warnings", "mesh prepared"):
        assert any(step in l for l in lines), lines


@pytest.fixture(scope="module")
def eval_outputs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("eval")
    scene = tmp / "tank.h5"
    assert CliRunner().invoke(main, ["mesh", str(EXAMPLE), "--fluid", "inside", "--h", "0.1", "-o",
                                     str(scene)]).exit_code == 0
    x = np.load(ROOT / "examples" / "step_tank_particles.npy")[:200]
    np.save(tmp / "p.npy", x)
    outs = {}
    for suffix in (".npy", ".csv", ".h5"):
        for grad in (True, False):
            out = tmp / f"g{'-grad' if grad else ''}{suffix}"
            res = CliRunner().invoke(main, ["eval", str(scene), str(tmp / "p.npy"), "-o", str(out)]
                                     + (["--gradient"] if grad else []))
            assert res.exit_code == 0, res.output
            outs[suffix, grad] = out
    return outs


@pytest.mark.parametrize("suffix", [".npy", ".csv", ".h5"])
def test_info_describes_what_eval_writes(eval_outputs, suffix):
    for grad in (True, False):
        res = CliRunner().invoke(main, ["info", str(eval_outputs[suffix, grad])])
        assert res.exit_code == 0, res.output
        first = res.stdout.splitlines()[0]
        assert "sphprep eval result, 200 particles" in first
        cols = "gamma, dgamma/dx, dgamma/dy, dgamma/dz" if grad else "gamma (no --gradient)"
        assert cols in first
        assert "not an HDF5 file" not in res.output


def test_info_refuses_other_arrays_in_one_line(tmp_path):
    np.save(tmp_path / "x.npy", np.zeros((3, 3)))
    res = CliRunner().invoke(main, ["info", str(tmp_path / "x.npy")])
    assert res.exit_code == 2 and "not a `sphprep eval` result" in res.stderr
    (tmp_path / "x.csv").write_text("gamma,b\n1,2\n")
    res = CliRunner().invoke(main, ["info", str(tmp_path / "x.csv")])
    assert res.exit_code == 2 and len(res.stderr.strip().splitlines()) == 1 and "eval" in res.stderr
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = 1
    res = CliRunner().invoke(main, ["info", str(tmp_path / "other.h5")])
    assert res.exit_code == 2 and "not a sphprep file" in res.stderr


def test_tables_info_reports_bytes_on_disk(tmp_path):
    shipped = ROOT / "tables" / "generic-poly6.h5"
    res = CliRunner().invoke(main, ["info", str(shipped)])
    assert res.exit_code == 0
    size = shipped.stat().st_size
    assert f"file {size / 1024:.1f} KiB on disk" in res.stdout
