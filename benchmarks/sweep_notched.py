"""Accuracy sweep over notched bodies at h near their size: random unions of unit cubes against the
exact reference, with the shipped generic tables (every vertex an orthogonal corner or saddle, so
the table path serves wherever the runtime lets it).

    python benchmarks/sweep_notched.py [--seeds 0:12] [--kernel poly6] [--points 600]

Per body (3 to 8 cubes grown from one, every third a container) and h in 0.3, 0.8, 1.5, 3: the
max |gamma - reference| over uniform points in the box grown by h and points within h of the
surface, and the shares of the table and exact paths. Bodies whose union is not edge-manifold
(two cubes touching along an edge) are refused by prepare_mesh and listed as such. This sweep
found the table path off by up to 0.97 where two vertex residuals overlapped (docs/method.md §5);
the runtime now sends those particles to the exact path.
"""
from __future__ import annotations

import argparse

import numpy as np
import trimesh

import sphprep
from sphprep.errors import SphprepError
from sphprep.exact.reference import Reference
from sphprep.prep.scene import prepare_mesh
from sphprep.tools.scenes import union_of_cubes


def random_body(seed: int):
    rng = np.random.default_rng(seed)
    n, cells = int(rng.integers(3, 9)), {(1, 1, 1)}
    while len(cells) < n:  # grow from a random cube by a random face, inside a 3 x 3 x 3 block
        c = list(list(cells)[rng.integers(len(cells))])
        axis = int(rng.integers(3))
        c[axis] = min(max(c[axis] + int(rng.choice([-1, 1])), 0), 2)
        cells.add(tuple(c))
    return union_of_cubes(cells), len(cells)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0:12", help="first:last (exclusive)")
    ap.add_argument("--kernel", default="poly6", choices=["poly6", "cubic", "wendland"])
    ap.add_argument("--points", type=int, default=600)
    a = ap.parse_args()
    first, last = (int(v) for v in a.seeds.split(":"))
    worst = 0.0
    print("| body | cubes | fluid | h | max error | table | exact |\n| --- | --- | --- | --- | --- | --- | --- |")
    for seed in range(first, last):
        mesh, n = random_body(seed)
        fluid = "inside" if seed % 3 == 0 else "outside"
        rng = np.random.default_rng(1000 + seed)
        for h in (0.3, 0.8, 1.5, 3.0):
            try:
                sc = prepare_mesh((mesh.vertices, mesh.faces), fluid=fluid, h=h)
            except SphprepError as e:
                print(f"| {seed} | {n} | {fluid} | | refused: {str(e)[:60]} | | |")
                break
            b = sphprep.Boundary(sc, sphprep.default_tables(a.kernel, h=h))
            tm = trimesh.Trimesh(sc.vertices, sc.faces, process=False)
            s, fid = trimesh.sample.sample_surface(tm, a.points // 3, seed=seed)
            pts = np.vstack([rng.uniform(sc.vertices.min(0) - h, sc.vertices.max(0) + h, (a.points - len(s), 3)),
                             s + tm.face_normals[fid] * rng.uniform(-h, h, len(s))[:, None]])
            r = b.evaluate(pts, gradient=False, diagnostics=True)
            err = float(np.abs(r.gamma - Reference(sc.vertices, sc.faces, h, kernel=a.kernel).gamma(pts)).max())
            worst = max(worst, err)
            path = r.diagnostics["path"]
            print(f"| {seed} | {n} | {fluid} | {h} | {err:.1e} | {np.mean(path == 1):.2f} | {np.mean(path == 2):.2f} |",
                  flush=True)
    print(f"\nworst {worst:.2e}")


if __name__ == "__main__":
    main()
