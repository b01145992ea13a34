"""Runtime accuracy against the exact reference, and speed (issue 5's figures, on the compiled runtime).

    python benchmarks/bench_evaluator.py accuracy [--points 100000]   # scene + generic tables, 9 scenes x 2 poses
    python benchmarks/bench_evaluator.py real                          # fandisk, bunny, spot at 2 values of h
    python benchmarks/bench_evaluator.py speed [--particles 1000000]   # unit box container, h = 0.05

Prints one JSON line per row; writes out/bench_evaluator/*.json. Not a test: the numbers go into
the README and the closing note. benchmarks/bench_runtime.py measures issue 11's targets.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import meshgen  # noqa: E402

from sphprep import bake_tables, boundary_for, prepare_mesh  # noqa: E402
from sphprep.exact import reference  # noqa: E402
from sphprep.runtime.boundary import path_shares  # noqa: E402
from sphprep.runtime.table_blocks import NO_TABLE  # noqa: E402

OUT = ROOT / "out" / "bench_evaluator"
SHAPES = {
    "box container": (meshgen.box, "inside"),
    "box obstacle": (meshgen.box, "outside"),
    "L-prism": (meshgen.l_prism, "outside"),
    "L-prism container": (meshgen.l_prism, "inside"),
    "prism 30 deg": (lambda: meshgen.triangle_prism(30.0), "outside"),
    "prism 150 deg": (lambda: meshgen.triangle_prism(150.0), "outside"),
    "pyramid": (meshgen.pyramid, "outside"),
    "pyramid pit": (meshgen.pyramid, "inside"),
    "octahedron": (meshgen.octahedron, "outside"),
}
BOX_LIKE = {"box container", "box obstacle", "L-prism", "L-prism container"}


def random_rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def sample_points(scene, h, n, rng):
    """n points uniform in the band within h of the surface (both sides), plus points exactly on
    faces (random barycentric), on edges (random along them) and at every shared vertex."""
    ref = reference.Reference(scene.vertices, scene.faces, h)
    lo, hi = scene.vertices.min(0) - h, scene.vertices.max(0) + h
    kept = []
    total = 0
    while total < n:
        p = rng.uniform(lo, hi, (4 * n, 3))
        g = ref.gamma(p)
        p = p[(g > 0) & (g < 1)]
        kept.append(p)
        total += len(p)
    band = np.vstack(kept)[:n]
    tri = scene.vertices[scene.faces]
    w = rng.dirichlet(np.ones(3), 2000)
    faces = np.einsum("nk,nkd->nd", w, tri[rng.integers(0, len(tri), 2000)])
    e = scene.edge_points[rng.integers(0, len(scene.edge_points), 2000)]
    t = rng.uniform(0, 1, (2000, 1))
    edges = e[:, 0] + t * (e[:, 1] - e[:, 0])
    return np.vstack([band, faces, edges, scene.vertex_position]), ref


def min_vertex_distance(points, vertices):
    d = np.full(len(points), np.inf)
    for v in vertices:
        d = np.minimum(d, np.linalg.norm(points - v, axis=1))
    return d


def accuracy(n_points: int) -> list[dict]:
    rng = np.random.default_rng(5)
    h = 0.25
    rows = []
    for name, (make, fluid) in SHAPES.items():
        for posed in (False, True):
            v, f = make()
            if posed:
                v = v @ random_rotation(rng).T + np.array([1.0e3, -2.0e3, 7.0e2])
            scene = prepare_mesh(trimesh.Trimesh(v, f, process=False), fluid=fluid, h=h)
            pts, ref = sample_points(scene, h, n_points, rng)
            exact = ref.gamma(pts)
            t0 = time.perf_counter()
            tables = bake_tables(h, scene=scene, progress=None)
            bake_s = time.perf_counter() - t0
            err_scene = np.abs(boundary_for(scene, tables).gamma(pts) - exact)
            generic = boundary_for(scene, h=h)
            t0 = time.perf_counter()
            res = generic.evaluate(pts, gradient=False, diagnostics=True)
            gen_s = time.perf_counter() - t0
            err_gen = np.abs(res.gamma - exact)
            # generic tables carry residual tables for orthogonal vertices only: the particles near the
            # others take the exact path
            other = scene.vertex_position[generic.model.vertex_kind == NO_TABLE]
            far = min_vertex_distance(pts, other) > 1.5 * h if len(other) else np.ones(len(pts), bool)
            row = {"scene": name, "posed": posed, "points": int(len(pts)), "bake_seconds": bake_s,
                   "scene_max": float(err_scene.max()), "scene_p99": float(np.quantile(err_scene, 0.99)),
                   "scene_rms": float(np.sqrt(np.mean(err_scene**2))),
                   "generic_max": float(err_gen.max()),
                   "generic_max_far": float(err_gen[far].max()) if far.any() else None,
                   "generic_max_near": float(err_gen[~far].max()) if (~far).any() else None,
                   "generic_paths": path_shares(res.diagnostics["path"]), "generic_seconds": gen_s,
                   "box_like": name in BOX_LIKE}
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def real_meshes() -> list[dict]:
    meshes = ROOT.parent / "shared" / "meshes"
    rng = np.random.default_rng(7)
    rows = []
    for name in ("fandisk.obj", "bunny.off", "spot.ply"):
        path = meshes / name
        if not path.exists():
            print(f"skip {name}: not found")
            continue
        scene = prepare_mesh(path)
        edges = np.linalg.norm(scene.vertices[scene.faces[:, 1]] - scene.vertices[scene.faces[:, 0]], axis=1)
        mean_edge = float(edges.mean())
        for factor in (1.0, 4.0):
            h = factor * mean_edge
            pts, ref = sample_points(scene, h, 5000, rng)
            exact = ref.gamma(pts)
            # scene tables would need one |cone| table per vertex (every vertex of a curved mesh is
            # its own shape, 2-3 s each to bake): with generic tables their particles take the exact path
            t0 = time.perf_counter()
            b = boundary_for(scene, h=h)
            setup = time.perf_counter() - t0
            t0 = time.perf_counter()
            res = b.evaluate(pts, gradient=False, diagnostics=True)
            run_s = time.perf_counter() - t0
            err = np.abs(res.gamma - exact)
            rows.append({"mesh": name, "h_over_mean_edge": factor, "h": h, "method": "generic tables",
                         "setup_seconds": setup, "seconds": run_s, "points": int(len(pts)),
                         "paths": path_shares(res.diagnostics["path"]),
                         "max": float(err.max()), "p99": float(np.quantile(err, 0.99)),
                         "rms": float(np.sqrt(np.mean(err**2)))})
            print(json.dumps(rows[-1]), flush=True)
    return rows


def speed(n: int) -> dict:
    h = 0.05
    v, f = meshgen.box()
    scene = prepare_mesh(trimesh.Trimesh(v, f, process=False), fluid="inside", h=h)
    t0 = time.perf_counter()
    b = boundary_for(scene)
    setup = time.perf_counter() - t0
    x = np.random.default_rng(0).uniform(0, 1, (n, 3))
    runs = {}
    for label, grad in (("gamma", False), ("gamma+gradient", True)):
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            b.evaluate(x, gradient=grad)
            times.append(time.perf_counter() - t0)
        runs[label] = {"median_s": float(np.median(times)), "min_s": float(min(times)), "max_s": float(max(times)),
                       "particles_per_s": n / float(np.median(times))}
    ref = reference.Reference(scene.vertices, scene.faces, h)
    m = min(n, 100_000)
    t0 = time.perf_counter()
    ref.gamma(x[:m])
    ref_s = (time.perf_counter() - t0) * n / m
    out = {"particles": n, "setup_s": setup, "runs": runs, "reference_s_per_n": ref_s,
           "reference_particles_per_s": n / ref_s,
           "ratio_gamma": ref_s / runs["gamma"]["median_s"],
           "ratio_gamma_gradient": ref_s / runs["gamma+gradient"]["median_s"]}
    print(json.dumps(out, indent=1))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["accuracy", "real", "speed"])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--particles", type=int, default=1_000_000)
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    result = {"accuracy": lambda: accuracy(a.points), "real": real_meshes, "speed": lambda: speed(a.particles)}[a.what]()
    (OUT / f"{a.what}.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
