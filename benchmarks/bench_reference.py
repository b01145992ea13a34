"""Benchmark of the exact reference (sphprep.exact.reference): speed in point-triangle pairs per second, and accuracy.

Run:  python benchmarks/bench_reference.py [--quick] [--out DIR] [--no-plot]

Speed: particles within h of the surface of an icosphere (20480 faces) and, when
../shared/meshes is present, of armadillo.obj (29170 faces), for h = 2, 4, 8 mean edge
lengths; reports the (point, triangle) pairs integrated (triangles within h), wall and
CPU seconds, and pairs per CPU second for gamma' alone and for gamma' + gradient.
Accuracy: against closed forms (plane S1 from F, exact fractions on box faces, edges and
corners), the C^1 continuity across edges and vertices of a rotated box with edges
100 h long down to 1e-13 h from them, invariance under a 1e4 translation, ray casting
(own, Fibonacci directions) on fandisk, and integrals.S2 at a box edge.
Writes ``bench_reference.json`` and ``bench_reference.png`` (matplotlib) into --out.
"""
from __future__ import annotations

import argparse
import sys
import json
import os
import time
from pathlib import Path

import numpy as np

from sphprep.exact import reference
from sphprep.tools import scenes

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from independent import ray_cast_solid, rotation, s1_closed_form  # noqa: E402

MESHES = Path(__file__).resolve().parents[2] / "shared" / "meshes"


# ---- geometry helpers (self-contained) ----------------------------------------------------
def box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = scenes.box(tuple(hi - lo), tuple(0.5 * (lo + hi)))
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def near_surface(V, F, h, n, seed):
    rng = np.random.default_rng(seed)
    f = rng.integers(0, len(F), n)
    w = rng.dirichlet([1, 1, 1], n)
    p = np.einsum("ni,nik->nk", w, V[F[f]])
    nrm = np.cross(V[F[f, 1]] - V[F[f, 0]], V[F[f, 2]] - V[F[f, 0]])
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    return p + rng.uniform(-h, h, (n, 1)) * nrm


def load_real(name):
    path = MESHES / name
    if not path.exists():
        return None
    import trimesh

    m = trimesh.load(path, force="mesh")
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


# ---- speed ---------------------------------------------------------------------------------
def speed(quick):
    import trimesh

    meshes = {}
    m = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    meshes["icosphere5 (20480 faces)"] = (np.asarray(m.vertices, float), np.asarray(m.faces, np.int64))
    arm = load_real("armadillo.obj")
    if arm is not None:
        meshes["armadillo (29170 faces)"] = arm
    n_pts = 5000 if quick else 20000
    rows = []
    for name, (V, F) in meshes.items():
        edge = np.mean(np.linalg.norm(V[F] - V[F][:, [1, 2, 0]], axis=2))
        for mult in (2, 4, 8):
            h = mult * edge
            t = time.perf_counter()
            ref = reference.Reference(V, F, h)
            build = time.perf_counter() - t
            pts = near_surface(V, F, h, n_pts, seed=mult)
            ref.gamma_solid(pts[:200])  # warm-up
            ref.pairs_done = 0
            w0, c0 = time.perf_counter(), time.process_time()
            ref.gamma_solid(pts)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            pairs = ref.pairs_done
            w0, c0 = time.perf_counter(), time.process_time()
            ref.evaluate(pts)
            wall2, cpu2 = time.perf_counter() - w0, time.process_time() - c0
            rows.append(dict(mesh=name, h_over_edge=mult, points=n_pts, pairs=pairs, pairs_per_point=pairs / n_pts,
                             build_s=build, value_wall_s=wall, value_cpu_s=cpu, pairs_per_cpu_s=pairs / cpu,
                             both_wall_s=wall2, both_cpu_s=cpu2, both_pairs_per_cpu_s=pairs / cpu2))
            print(f"  {name:26s} h={mult} edges  pairs/pt {pairs / n_pts:6.1f}  value {pairs / cpu:9.3g} pairs/cpu-s "
                  f"({wall:.2f} s wall)  value+grad {pairs / cpu2:9.3g} pairs/cpu-s  build {build:.3f} s")
    return rows


# ---- accuracy ------------------------------------------------------------------------------
def accuracy(quick):
    out = {}
    # plane, all kernels
    V, F = box((-40, -40, -40), (40, 40, 0))
    ds = np.concatenate([np.linspace(-1.2, 1.2, 241), [-1e-12, 0.0, 1e-12]])
    err = 0.0
    for kern in ("poly6", "cubic", "wendland"):
        g = reference.gamma_solid((V, F), np.column_stack([0.1 + 0 * ds, 0.2 + 0 * ds, ds]), 1.0, kern)
        err = max(err, float(np.max(np.abs(g - [s1_closed_form(d, kern, 1.0) for d in ds]))))
    out["plane_vs_closed_form_max_abs"] = err
    # box faces, edges, corners exactly (obstacle and container)
    V, F = box((0, 0, 0), (3, 3, 3))
    pts = np.array([[1.5, 1.5, 0], [1.5, 0, 0], [0, 0, 0], [3, 1.5, 3], [3, 3, 3]], float)
    frac = np.array([0.5, 0.25, 0.125, 0.25, 0.125])
    e1 = np.abs(reference.gamma_solid((V, F), pts, 1.0) - frac).max()
    e2 = np.abs(reference.gamma_solid((V, F[:, ::-1]), pts, 1.0) - (1 - frac)).max()
    out["box_features_on_surface_max_abs"] = float(max(e1, e2))
    # C^1 continuity near edges and vertices of a rotated box with 100 h edges
    Q = rotation(7)
    V, F = box((-50, -50, -50), (50, 50, 50))
    V = V @ Q.T
    ref = reference.Reference(V, F, 1.0)
    rng = np.random.default_rng(0)
    worst = 0.0
    for p in (0.5 * (V[0] + V[1]) + 0.1234 * (V[1] - V[0]), V[3], V[F[2]].mean(axis=0)):
        g0 = ref.gamma_solid(p[None])[0]
        gr = -ref.gamma_gradient(p[None])[0]
        for _ in range(4):
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            for s in (1e-13, 1e-11, 1e-9, 1e-7):
                for sg in (1.0, -1.0):
                    worst = max(worst, abs(ref.gamma_solid((p + sg * s * u)[None])[0] - (g0 + sg * s * gr @ u)))
    out["near_feature_linearisation_max_abs (1e-13..1e-7 h)"] = float(worst)
    # translation by 1e4
    tm = load_real("fandisk.obj")
    if tm is not None:
        V, F = tm
        h = 0.12
        pts = near_surface(V, F, h, 2000, seed=3)
        shift = np.array([1e4, -1e4, 1e4])
        g0, d0 = reference.Reference(V, F, h).evaluate(pts)
        g1, d1 = reference.Reference(V + shift, F, h).evaluate(pts + shift)
        out["translation_1e4_value_max_abs"] = float(np.abs(g1 - g0).max())
        out["translation_1e4_gradient_max_abs"] = float(np.abs(d1 - d0).max())
        # ray casting (accuracy limited by the direction set: it converges towards the reference)
        nd = 20000 if quick else 80000
        sel = pts[:4] if quick else pts[:8]
        rc = np.array([ray_cast_solid(V, F, x, h, ndir=nd) for x in sel])
        out[f"fandisk_vs_ray_casting_{nd}_dirs_max_abs"] = float(np.abs(rc - (1 - g0[: len(sel)])).max())
    # integrals.S2 at a convex box edge
    try:
        from sphprep.exact import integrals

        V, F = box((0, 0, 0), (6, 6, 6))
        yz = rng.uniform(-1.3, 1.3, (400, 2))
        pts = np.column_stack([np.full(400, 3.0), yz])
        g = reference.gamma_solid((V, F), pts, 1.0)
        out["integrals.S2_box_edge_max_abs"] = float(np.abs(integrals.S2(np.pi / 2, -yz[:, 0], -yz[:, 1]) - g).max())
    except Exception as exc:  # pragma: no cover - integrals not available
        out["integrals.S2_box_edge_max_abs"] = f"not run: {exc}"
    for key, val in out.items():
        print(f"  {key:55s} {val:.2e}" if isinstance(val, float) else f"  {key}: {val}")
    return out


def plot(rows, acc, path):
    try:
        import matplotlib
        import matplotlib.ticker

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception:  # pragma: no cover
        return None
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for name in dict.fromkeys(r["mesh"] for r in rows):
        rr = [r for r in rows if r["mesh"] == name]
        ax[0].plot([r["pairs_per_point"] for r in rr], [r["pairs_per_cpu_s"] for r in rr], "o-", label=f"{name} value")
        ax[0].plot([r["pairs_per_point"] for r in rr], [r["both_pairs_per_cpu_s"] for r in rr], "s--",
                   label=f"{name} value+grad")
    ax[0].set_xscale("log")
    ax[0].xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax[0].set_ylim(bottom=0)
    ax[0].set_xlabel("triangles within h per particle")
    ax[0].set_ylabel("point-triangle pairs per CPU second")
    ax[0].set_title("reference speed (numpy, one thread)")
    ax[0].legend(fontsize=7)
    keys = [k for k, v in acc.items() if isinstance(v, float)]
    ax[1].barh(range(len(keys)), [max(acc[k], 1e-17) for k in keys])
    ax[1].set_yticks(range(len(keys)))
    labels = [k.replace("_", " ") + (" (ray-casting limited)" if "ray_casting" in k else "") for k in keys]
    ax[1].set_yticklabels(labels, fontsize=7)
    ax[1].set_xscale("log")
    ax[1].set_xlabel("max |error|")
    ax[1].set_title("reference accuracy")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return str(path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer points and directions")
    ap.add_argument("--out", default="out/bench_reference", help="output folder")
    ap.add_argument("--no-plot", action="store_true")
    args = ap.parse_args()
    out = Path(args.out)
    os.makedirs(out, exist_ok=True)
    print("speed (pairs = particle-triangle pairs with the triangle within h):")
    rows = speed(args.quick)
    print("accuracy:")
    acc = accuracy(args.quick)
    result = dict(speed=rows, accuracy=acc, numpy=np.__version__, cpu_count=os.cpu_count())
    (out / "bench_reference.json").write_text(json.dumps(result, indent=1))
    if not args.no_plot:
        fig = plot(rows, acc, out / "bench_reference.png")
        if fig:
            print(f"figure: {fig}")
    print(f"results: {out / 'bench_reference.json'}")


if __name__ == "__main__":
    main()
