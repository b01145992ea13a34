"""The runtime gives bitwise the same answers in every process: one that compiles it and one that
loads it from numba's disk cache (what a dask worker, an MPI rank or a solver's second run does).

A compiled function has two copies once its caller is compiled: its own library's and the one
linked into the caller's. A process that compiled both calls the first, one that loaded the caller
from the cache the second, and LLVM may round them apart if it is free to fuse multiplies and adds
differently in each (it did: 282 of 20,000 bunny particles differed in the last bit). Truth: the
same function of the same input, run in the test process too.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

#: the bunny at h = 1 mean edge (every band particle on the exact path) and the bundled step tank
#: (tables, and its few exact-path particles), gamma and gradient
_SCRIPT = """
import sys
import numpy as np
import trimesh
import sphprep

def answers(bunny, examples):
    mesh = trimesh.load(bunny, force="mesh")
    h = float(mesh.edges_unique_length.mean())
    scene = sphprep.prepare_mesh(bunny, h=h)
    m = trimesh.Trimesh(scene.vertices, scene.faces, process=False)
    pts, fid = trimesh.sample.sample_surface(m, 3000, seed=0)
    rng = np.random.default_rng(1)
    x = pts + m.face_normals[fid] * rng.uniform(-h, h, len(pts))[:, None]
    r = sphprep.boundary_for(scene).evaluate(x)
    step = sphprep.prepare_mesh(examples + "/step_tank.obj", fluid="inside", h=0.1)
    s = sphprep.boundary_for(step).evaluate(np.load(examples + "/step_tank_particles.npy"))
    return dict(bunny=r.gamma, bunny_gradient=r.gradient, step=s.gamma, step_gradient=s.gradient)

if __name__ == "__main__":
    np.savez(sys.argv[3], **answers(sys.argv[1], sys.argv[2]))
"""


def test_a_compiling_process_and_a_cache_loading_one_agree_bitwise(tmp_path, shared_meshes):
    script = tmp_path / "answers.py"
    script.write_text(_SCRIPT)
    examples = str(Path(__file__).resolve().parents[1] / "examples")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    runs = []
    for name in ("compiled", "loaded"):
        subprocess.run([sys.executable, str(script), str(shared_meshes / "bunny.off"), examples,
                        str(tmp_path / f"{name}.npz")], env=env, check=True, capture_output=True)
        runs.append(np.load(tmp_path / f"{name}.npz"))
        # the first run wrote the runtime's compiled code, which the second then loads
        assert any((tmp_path / "cache").rglob("*evaluate_block*.nbc"))
    sys.path.insert(0, str(tmp_path))
    try:
        import answers  # this process: compiled or loaded, whichever its cache holds
        here = answers.answers(str(shared_meshes / "bunny.off"), examples)
    finally:
        sys.path.remove(str(tmp_path))
    for key in here:
        assert runs[0][key].shape == here[key].shape
        assert np.array_equal(runs[0][key], runs[1][key]), key
        assert np.array_equal(runs[0][key], here[key]), key
