"""Out-of-core evaluation on a dask cluster (``sphprep.tools.outofcore``, ``sphprep eval --out-of-core``).

The main test writes a particle file larger than the memory a worker of the cluster may use, evaluates
it on a ``distributed.LocalCluster`` of 2 single-threaded workers and checks every block against the
in-memory ``Boundary.evaluate`` (bitwise: the same compiled code on the same float64 positions).
"""
from __future__ import annotations

import json
import os
import pickle
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from sphprep import boundary_for
from sphprep.cli import main
from sphprep.errors import SphprepError
from sphprep.facade import default_tables
from sphprep.prep.scene import prepare_mesh
from sphprep.tools import outofcore

distributed = pytest.importorskip("distributed", reason="the dask extra (pip install 'sphprep[dask]') is missing")

#: the memory each worker may use (its own interpreter, numba and the runtime take about 270 MB)
WORKER_MEMORY = 400_000_000
H = 0.25
SIDE = 10.0


@pytest.fixture(scope="module")
def boundary():
    # a 10 x 10 x 10 tank at h = 0.25: most uniform particles are far from the walls, about 15 % near them
    scene = prepare_mesh(trimesh.creation.box(bounds=[[0, 0, 0], [SIDE, SIDE, SIDE]]), fluid="inside", h=H)
    return boundary_for(scene)


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, memory_limit=WORKER_MEMORY,
                                       processes=True, dashboard_address=":0")
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def write_particles(path, n, chunk, seed=0, dtype=np.float64):
    """n uniform positions in the tank (and 1 % of them on the walls), written chunk by chunk."""
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        d = f.create_dataset("x", shape=(n, 3), dtype=dtype, chunks=(min(chunk, n), 3))
        for s in range(0, n, chunk):
            k = min(chunk, n - s)
            x = rng.uniform(-0.1, SIDE + 0.1, (k, 3))
            wall = rng.random(k) < 0.01
            x[wall, rng.integers(0, 3, int(wall.sum()))] = 0.0
            d[s:s + k] = x
    return path


def test_a_boundary_pickles_as_its_model_arrays(boundary):
    blob = pickle.dumps(boundary)
    assert 0.95 * boundary.nbytes < len(blob) < 1.02 * boundary.nbytes + 65536, (len(blob), boundary.nbytes)
    copy = pickle.loads(blob)
    assert copy.scene is None and copy.tables is None  # the objects it was built from stay behind
    x = np.random.default_rng(1).uniform(-0.1, SIDE + 0.1, (2000, 3))
    a, b = boundary.evaluate(x), copy.evaluate(x)
    assert np.array_equal(a.gamma, b.gamma) and np.array_equal(a.gradient, b.gradient)


@pytest.mark.slow
def test_a_file_larger_than_a_workers_memory_matches_the_in_memory_evaluation(boundary, client, tmp_path):
    chunk = 1 << 18
    n = WORKER_MEMORY // 24 + 2 * chunk + 12345  # float64 positions: more bytes than a worker may use
    src = write_particles(tmp_path / "particles.h5", n, chunk)
    assert src.stat().st_size > WORKER_MEMORY
    seen = []
    out = tmp_path / "gamma.h5"
    workers = sorted(client.scheduler_info()["workers"])
    summary = outofcore.evaluate_file(boundary, src, out, chunk=chunk, client=client,
                                      progress=lambda done, total: seen.append((done, total)))
    assert summary["count"] == n and summary["blocks"] == -(-n // chunk) and summary["workers"] == 2
    assert seen[-1] == (n, n) and len(seen) == summary["blocks"]
    assert sorted(client.scheduler_info()["workers"]) == workers  # no worker was restarted for its memory
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gamma.h5", "particles.h5"]  # no temporary left
    near = 0
    with h5py.File(src, "r") as fi, h5py.File(out, "r") as fo:
        assert fo.attrs["columns"] == "gamma,dgamma_dx,dgamma_dy,dgamma_dz" and fo["gradient"].shape == (n, 3)
        for s in range(0, n, 4 * chunk):
            x = fi["x"][s:s + 4 * chunk]
            ref = boundary.evaluate(x, gradient=True)
            assert np.array_equal(fo["gamma"][s:s + len(x)], ref.gamma)
            assert np.array_equal(fo["gradient"][s:s + len(x)], ref.gradient)
            near += int(np.count_nonzero((ref.gamma > 0) & (ref.gamma < 1)))
    assert near > n // 20  # the walls were exercised, not only the far field


def test_zarr_in_and_out_float32_without_gradient(boundary, client, tmp_path):
    zarr = pytest.importorskip("zarr")
    x = np.random.default_rng(2).uniform(-0.1, SIDE + 0.1, (30000, 3)).astype(np.float32)
    src = tmp_path / "particles.zarr"
    zarr.open_array(str(src), mode="w", shape=x.shape, chunks=(7000, 3), dtype="f4")[:] = x
    out = tmp_path / "gamma.zarr"
    summary = outofcore.evaluate_file(boundary, src, out, chunk=8000, client=client, gradient=False, progress=False)
    assert summary["blocks"] == 4
    got = zarr.open_group(str(out), mode="r")
    assert "gradient" not in got and np.array_equal(got["gamma"][:], boundary.gamma(x))
    # overwriting a zarr folder needs force, and then replaces it whole
    with pytest.raises(SphprepError, match="already exists"):
        outofcore.evaluate_file(boundary, src, out, client=client, progress=False)
    outofcore.evaluate_file(boundary, src, out, chunk=30000, client=client, progress=False, force=True)
    got = zarr.open_group(str(out), mode="r")
    assert np.array_equal(got["gradient"][:], boundary.gamma_gradient(x))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gamma.zarr", "particles.zarr"]


def test_a_bad_block_leaves_no_output_and_names_the_particle(boundary, client, tmp_path):
    x = np.random.default_rng(3).uniform(0, SIDE, (5000, 3))
    x[4321, 1] = np.nan
    src = tmp_path / "p.h5"
    with h5py.File(src, "w") as f:
        f.create_dataset("x", data=x, chunks=(1000, 3))
    out = tmp_path / "gamma.h5"
    with pytest.raises(SphprepError, match="first at index 4321"):
        outofcore.evaluate_file(boundary, src, out, chunk=1000, client=client, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.h5"]


def test_refusals_before_any_work(boundary, tmp_path):
    src = write_particles(tmp_path / "p.h5", 10, 10)
    with pytest.raises(SphprepError, match="must be .h5/.hdf5 or .zarr"):
        outofcore.evaluate_file(boundary, src, tmp_path / "g.npy")
    with pytest.raises(SphprepError, match="overwrite the particle file"):
        outofcore.evaluate_file(boundary, src, src, force=True)
    with h5py.File(tmp_path / "bad.h5", "w") as f:
        f["x"] = np.zeros((4, 2))
    with pytest.raises(SphprepError, match=r"expected an \(N, 3\) array"):
        outofcore.evaluate_file(boundary, tmp_path / "bad.h5", tmp_path / "g.h5")


def test_the_cli_runs_on_a_scheduler_given_by_address(boundary, client, tmp_path):
    scene = prepare_mesh(trimesh.creation.box(bounds=[[0, 0, 0], [SIDE, SIDE, SIDE]]), fluid="inside", h=H)
    scene_path = scene.save(tmp_path / "tank.scene.h5")
    src = write_particles(tmp_path / "p.h5", 20000, 5000, seed=4)
    out = tmp_path / "g.h5"
    args = ["eval", str(scene_path), str(src), "--out-of-core", "--chunk", "6000", "--scheduler",
            client.scheduler.address, "--gradient", "-o", str(out), "--json"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output.strip().splitlines()[-1])
    assert summary["count"] == 20000 and summary["blocks"] == 4 and summary["scheduler"] == client.scheduler.address
    with h5py.File(src, "r") as fi, h5py.File(out, "r") as fo:
        ref = boundary.evaluate(fi["x"][()])
        assert np.array_equal(fo["gamma"][()], ref.gamma) and np.array_equal(fo["gradient"][()], ref.gradient)
    # the in-memory command is unchanged, and the out-of-core options refuse what they cannot do
    res = CliRunner().invoke(main, ["eval", str(scene_path), str(src), "--chunk", "10"])
    assert res.exit_code == 2 and "need --out-of-core" in res.output
    res = CliRunner().invoke(main, ["eval", str(scene_path), str(src), "--out-of-core", "--reference", "-o",
                                    str(tmp_path / "r.h5")])
    assert res.exit_code == 2 and "--reference needs every particle in memory" in res.output
    res = CliRunner().invoke(main, ["eval", str(scene_path), str(src), "--out-of-core"])
    assert res.exit_code == 2 and "-o OUT.h5" in res.output


def _readme_block(marker: str) -> str:
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if marker in b]
    assert len(blocks) == 1, f"README has {len(blocks)} Python examples with {marker!r}"
    return blocks[0]


def _exec_in(folder: Path, code: str) -> None:
    """Run a README example in ``folder`` (which sees the checkout's examples/), not in the checkout."""
    (folder / "examples").symlink_to(Path(__file__).resolve().parents[1] / "examples")
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        exec(compile(code, "README.md", "exec"), {"__name__": "readme"})
    finally:
        os.chdir(cwd)


def test_readme_out_of_core_example_runs(tmp_path, capsys):
    _exec_in(tmp_path, _readme_block("evaluate_file("))
    assert capsys.readouterr().out.split() == ["3", "(5625,)", "(5625,", "3)"]  # 5625 particles, blocks of 2048
    with h5py.File(tmp_path / "out" / "gamma.h5", "r") as f:
        x = np.load(tmp_path / "examples" / "step_tank_particles.npy")
        scene = prepare_mesh(str(tmp_path / "examples" / "step_tank.obj"), fluid="inside", h=0.1)
        assert np.array_equal(f["gamma"][()], boundary_for(scene).gamma(x))


def test_readme_many_ranks_example_runs(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    prepare_mesh(str(Path(__file__).resolve().parents[1] / "examples" / "step_tank.obj"), fluid="inside",
                 h=0.1).save(out / "step_tank.scene.h5")
    default_tables("poly6", 0.1).save(out / "step_tank.tables.h5")
    _exec_in(tmp_path, _readme_block("rank, size"))
    rank, count, nbytes = capsys.readouterr().out.split()
    assert (int(rank), int(count)) == (0, 5625)
    assert abs(int(nbytes) - 2.54e6) < 0.01e6  # the README's table
