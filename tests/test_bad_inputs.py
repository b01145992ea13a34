"""A corpus of bad inputs (issue 12): each is refused with one line (a SphprepError, exit 2 from
the CLI), never a traceback or a wrong success, and no existing file is harmed."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import meshgen
from sphprep import SphprepError, h5io, prepare_mesh
from sphprep.cli import main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "step_tank.obj"


def _obj(path, v, f):
    path.write_text("".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in v)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    return str(path)


def _self_crossing(tmp):
    v, f = meshgen.box()
    v = v.copy()
    v[7] = [-0.5, 0.5, 0.5]
    return _obj(tmp / "cross.obj", v, f)


def _nan_vertex(tmp):
    v, f = meshgen.box()
    v = v.copy()
    v[3, 1] = np.nan
    return _obj(tmp / "nan.obj", v, f)


def _non_manifold(tmp):
    a = meshgen.box()
    b = meshgen.box((1, 1, 0), (2, 2, 1))  # shares the edge x = y = 1 with a
    return _obj(tmp / "edge.obj", *meshgen.combine(a, b))


def _write(name, data):
    def make(tmp):
        path = tmp / name
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
        return str(path)
    return make


NOISE = np.random.default_rng(12).bytes(5000)
#: (id, mesh file maker, extra arguments, text the one-line error must contain)
MESH_CASES = [
    ("h-huge", lambda t: str(EXAMPLE), ["--h", "1e200"], "does not fit this mesh"),
    ("h-tiny", lambda t: str(EXAMPLE), ["--h", "1e-20"], "does not fit this mesh"),
    ("h-nan", lambda t: str(EXAMPLE), ["--h", "nan"], "positive length"),
    ("h-negative", lambda t: str(EXAMPLE), ["--h", "-1"], "positive length"),
    ("weld-negative", lambda t: str(EXAMPLE), ["--weld-tol", "-1"], "weld tolerance"),
    ("missing-input", lambda t: str(t / "nothing.obj"), [], "does not exist"),
    ("empty-file", _write("empty.obj", b""), [], ""),
    ("noise-obj", _write("noise.obj", NOISE), [], "cannot read"),
    ("noise-stl", _write("noise.stl", NOISE), [], "cannot read"),
    ("noise-ply", _write("noise.ply", NOISE), [], "cannot read"),
    ("noise-off", _write("noise.off", NOISE), [], ""),
    ("zero-based-obj", _write("zero.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 0 2 1\nf 0 1 3\nf 0 3 2\nf 1 2 3\n"),
     [], "face index 0"),
    ("nan-vertex", _nan_vertex, [], "NaN"),
    ("non-manifold-edge", _non_manifold, [], "non-manifold"),
    ("self-crossing", _self_crossing, [], "intersects itself"),
    ("overlap-no-union", lambda t: _obj(t / "two.obj", *meshgen.combine(meshgen.box(), meshgen.box((.5,) * 3, (1.5,) * 3))),
     ["--no-union"], "bodies 0 and 1 overlap or touch"),
    ("open-mesh", lambda t: _obj(t / "open.obj", meshgen.box()[0], meshgen.box()[1][:-1]), [], "open"),
    ("missing-output-dir", lambda t: str(EXAMPLE), ["-o", "{tmp}/no/such/dir/s.h5"], "does not exist"),
    ("output-is-a-file-dir", lambda t: str(EXAMPLE), ["-o", "{tmp}/plain.txt/s.h5"], "not a directory"),
]


@pytest.mark.parametrize("case", MESH_CASES, ids=[c[0] for c in MESH_CASES])
def test_mesh_refuses_in_one_line_and_harms_no_file(tmp_path, case):
    _, make, extra, needle = case
    (tmp_path / "plain.txt").write_text("keep me")
    mesh = make(tmp_path)
    extra = [a.replace("{tmp}", str(tmp_path)) for a in extra]
    out = tmp_path / "existing.h5"
    out.write_bytes(b"precious")
    args = ["mesh", mesh, "--force"] + (extra if "-o" in extra else ["-o", str(out)] + extra)
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2, (res.output, res.exception)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sphprep: error: ") and needle in lines[0], res.stderr
    assert "Traceback" not in res.output
    assert out.read_bytes() == b"precious" and (tmp_path / "plain.txt").read_text() == "keep me"
    assert not list(tmp_path.glob(".*.tmp"))


def test_existing_output_is_never_clobbered_without_force(tmp_path):
    out = tmp_path / "s.h5"
    out.write_bytes(b"precious")
    res = CliRunner().invoke(main, ["mesh", str(EXAMPLE), "-o", str(out)])
    assert res.exit_code == 2 and "already exists" in res.stderr and out.read_bytes() == b"precious"


@pytest.mark.parametrize("h", ["abc", 1e300, -1.0, float("nan"), float("inf"), 1e-300, object()])
def test_prepare_mesh_refuses_bad_h_with_a_sphprep_error(h):
    with pytest.raises(SphprepError):
        prepare_mesh(EXAMPLE, h=h)


def test_read_only_output_directory_is_found_before_the_work(tmp_path, monkeypatch):
    calls = []
    real_access = os.access
    monkeypatch.setattr(h5io.os, "access", lambda p, mode: calls.append(p) or (Path(p) != tmp_path and real_access(p, mode)))
    with pytest.raises(SphprepError, match="is not writable"):
        h5io.check_writable(tmp_path / "s.h5", force=False)
    res = CliRunner().invoke(main, ["tables", "--h", "1", "-o", str(tmp_path / "t.h5")])
    assert res.exit_code == 2 and "is not writable" in res.stderr


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into read-only directories")
def test_read_only_output_directory_really(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    res = CliRunner().invoke(main, ["mesh", str(EXAMPLE), "-o", str(ro / "s.h5")])
    assert res.exit_code == 2 and "is not writable" in res.stderr


def test_sigterm_during_a_write_leaves_no_temporary_file(tmp_path):
    target = tmp_path / "s.h5"
    script = textwrap.dedent(f"""
        import sys, time
        from sphprep.h5io import atomic_h5
        with atomic_h5({str(target)!r}, "scene") as f:
            f.create_dataset("x", data=[1, 2, 3])
            print("writing", flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    assert list(tmp_path.glob(".s.h5.*.tmp"))  # the write is in progress
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 128 + signal.SIGTERM
    assert not list(tmp_path.iterdir())


def test_stale_temporary_files_of_the_same_target_are_removed_on_the_next_write(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".s.h5.{int(dead.stdout)}.tmp"
    stale.write_bytes(b"left by a SIGKILL")
    other = tmp_path / f".other.h5.{int(dead.stdout)}.tmp"
    other.write_bytes(b"another target's")
    live = tmp_path / f".s.h5.{os.getppid()}.tmp"  # a running process's write is left alone
    live.write_bytes(b"in progress")
    res = CliRunner().invoke(main, ["mesh", str(EXAMPLE), "-o", str(tmp_path / "s.h5")])
    assert res.exit_code == 0, res.output
    assert not stale.exists() and other.exists() and live.exists()


def test_unknown_kernel_hint_is_a_valid_command(tmp_path):
    import h5py

    res = CliRunner().invoke(main, ["tables", "--h", "1", "--resolution", "plane=16,edge=6x6,octant=6,slice=6,vertex=6",
                                   "--validation", "100", "-o", str(tmp_path / "t.h5")])
    if res.exit_code != 0:
        pytest.skip(f"cannot bake a small table here: {res.output}")
    with h5py.File(tmp_path / "t.h5", "r+") as f:
        f.attrs["kernel"] = "gauss"
    res = CliRunner().invoke(main, ["info", str(tmp_path / "t.h5")])
    assert res.exit_code == 2 and "unknown kernel 'gauss'" in res.stderr
    hint = res.stderr.split("`")[1]
    assert hint.startswith("sphprep tables ")
    (tmp_path / "t.h5").unlink()
    res = CliRunner().invoke(main, hint.split()[1:])
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize("args, needle", [
    (["eval", "--nope"], "No such option '--nope'"),
    (["mesh"], "Missing argument 'IN'"),
    (["tables", "--h", "abc"], "'abc' is not a valid float"),
    (["nosuch"], "No such command 'nosuch'"),
])
def test_usage_errors_take_one_line_that_names_the_help(args, needle):
    """click's own usage errors (three lines of usage, hint and error by default) are one line too."""
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2, (res.output, res.exception)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sphprep: error: ") and needle in lines[0], res.stderr
    assert "--help" in lines[0] and "Traceback" not in res.output
