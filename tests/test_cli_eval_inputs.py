"""`sphprep eval` on particle inputs a user gets wrong: one-line refusals, and progress in a pipe."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import trimesh

import meshgen
from sphprep.prep.scene import prepare_mesh

H = 0.25


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("eval_inputs")
    v, f = meshgen.box()
    path = d / "box.scene.h5"
    prepare_mesh(trimesh.Trimesh(v, f, process=False), fluid="inside", h=H).save(path)
    return path


def sphprep(*args):
    """The CLI in a subprocess, stderr a pipe (not a terminal), as in a CI log."""
    code = "import sys; from sphprep.cli import main; sys.argv[0] = 'sphprep'; main()"
    r = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True)
    return r.returncode, r.stdout, r.stderr


@pytest.mark.parametrize("make, needle", [
    (lambda: np.zeros((4, 3)) + 1j, "complex128"),
    (lambda: np.zeros((4, 3), bool), "dtype bool"),
    (lambda: np.array([["a", "b", "c"]]), "dtype <U1"),
    (lambda: np.zeros((4, 2)), "shape (4, 2)"),
])
def test_bad_particle_arrays_get_one_line(scene_file, tmp_path, make, needle):
    p = tmp_path / "p.npy"
    np.save(p, make())
    rc, out, err = sphprep("eval", scene_file, p)
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("sphprep: error:") and needle in err, err
    assert "Traceback" not in err


def test_an_empty_particle_file_evaluates_to_nothing(scene_file, tmp_path):
    p = tmp_path / "empty.npy"
    np.save(p, np.zeros((0, 3)))
    out_file = tmp_path / "g.npy"
    rc, out, err = sphprep("eval", scene_file, p, "-o", out_file)
    assert rc == 0, err
    assert "0 particles" in out and "no particles" in out
    assert np.load(out_file).shape == (0,)


def test_h_that_differs_from_the_scene_is_named(scene_file, tmp_path):
    p = tmp_path / "p.npy"
    np.save(p, np.full((3, 3), 0.5))
    rc, out, err = sphprep("eval", scene_file, p, "--h", 0.5)
    assert rc == 2 and "h = 0.5 was asked for, but the scene was prepared for h = 0.25" in err
    assert err.count("\n") == 1


def test_progress_lines_without_a_terminal(scene_file, tmp_path, monkeypatch):
    """In a pipe, eval reports its progress as timestamped lines (here with no start delay)."""
    import functools
    import io

    from click.testing import CliRunner

    import sphprep.cli.evaluate as cli_eval
    from sphprep.cli import Progress, main

    buf = io.StringIO()
    monkeypatch.setattr(cli_eval, "Progress", functools.partial(Progress, delay=0.0, stream=buf))
    p = tmp_path / "many.npy"
    n = 2_500_000  # more than two chunks of the runtime (one progress report per chunk)
    np.save(p, np.random.default_rng(0).uniform(-0.1, 1.1, (n, 3)))
    res = CliRunner().invoke(main, ["eval", str(scene_file), str(p)])
    assert res.exit_code == 0, res.output
    lines = [line for line in buf.getvalue().splitlines() if "sphprep eval: particles:" in line]
    assert lines and all(f"/{n} (" in line for line in lines), buf.getvalue()
