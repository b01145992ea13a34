"""A/B timing of the runtime: a git revision against the working tree, interleaved in one process.

    python benchmarks/bench_ab.py [--rev HEAD] [--cases wall,edge,corner,tank,bunny1,bunny4] [--threads 1]
                                  [--kernel poly6]

The development machine's speed drifts by 20 % or more from hour to hour, so two benchmark runs
minutes apart cannot tell a 10 % change. This script exports ``sphprep`` at ``--rev`` into a
temporary package (``git archive``, renamed ``sph_ab_base``; its numba cache is its own), builds
a Boundary of each for the same scene and tables, checks that they agree, and times them
alternately (five rounds, best of each). It prints the ratio B/A (working tree over revision)
and the largest difference in gamma and in the gradient times h.

Cases: ``wall``, ``edge``, ``corner`` (particles within h of a face, an edge, a corner of the unit
box container, h = 0.05, scene tables), ``tank`` (10^6 uniform particles in it), ``plate`` (within
h of both faces of a plate of thickness h/3: no clean cell, the general path), ``step`` (the
bundled step tank's particles, 40 jittered copies), ``bunny1``,
``bunny4``, ``spot1``, ``spot4`` (band particles of ../shared/meshes at h = 1 or 4 mean edges,
generic tables). ``--kernel``: the kernel of every case's tables (poly6, cubic or wendland).
"""
from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

import sphprep
from sphprep.prep.scene import prepare_mesh
from sphprep.runtime.boundary import Boundary

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_runtime import box_band  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "meshes"
BASE = "sph_ab_base"


def export_revision(rev: str, into: Path):
    """Import sphprep as it was at ``rev`` under the name BASE (its runtime imports are relative)."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "sphprep"], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    (into / "sphprep").rename(into / BASE)
    sys.path.insert(0, str(into))
    return importlib.import_module(BASE + ".runtime.boundary").Boundary


def case(name: str, rng, kernel: str = "poly6"):
    """(h, scene, tables, points) of one case."""
    if name in ("wall", "edge", "corner", "tank"):
        h = 0.05
        sc = prepare_mesh(trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]]), fluid="inside", h=h)
        n = 200_000
        p = rng.uniform(0, 1, (10**6, 3)) if name == "tank" else box_band(name, h, n, rng)
        return h, sc, sphprep.bake_tables(h, kernel, scene=sc), p
    if name == "plate":  # the general path: both faces of a plate of thickness h/3 within h
        h = 0.05
        sc = prepare_mesh(trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, h / 3]]), fluid="outside", h=h)
        n = 200_000
        p = np.c_[rng.uniform(0.1, 0.9, (n, 2)), rng.uniform(-h, 4 * h / 3, n)]
        return h, sc, sphprep.bake_tables(h, kernel, scene=sc), p
    if name == "step":  # the bundled step tank's particles (40 jittered copies), scene tables
        h = 0.1
        sc = prepare_mesh(str(ROOT / "examples" / "step_tank.obj"), fluid="inside", h=h)
        x = np.load(ROOT / "examples" / "step_tank_particles.npy")
        p = np.concatenate([x + rng.normal(scale=0.1 * h, size=x.shape) for _ in range(40)])
        return h, sc, sphprep.bake_tables(h, kernel, scene=sc), p
    path = SHARED / {"bunny": "bunny.off", "spot": "spot.ply"}[name[:-1]]
    mesh = trimesh.load(path, force="mesh")
    h = float(name[-1]) * float(mesh.edges_unique_length.mean())
    sc = prepare_mesh(path, h=h)
    m = trimesh.Trimesh(sc.vertices, sc.faces, process=False)
    pts, fid = trimesh.sample.sample_surface(m, 8000, seed=0)
    return h, sc, sphprep.default_tables(kernel, h=h), pts + m.face_normals[fid] * rng.uniform(-h, h, 8000)[:, None]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rev", default="HEAD")
    ap.add_argument("--cases", default="wall,edge,corner,tank,bunny1,bunny4")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--kernel", default="poly6", choices=["poly6", "cubic", "wendland"])
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        BaseBoundary = export_revision(args.rev, Path(tmp))
        print(f"A = sphprep at {args.rev}, B = the working tree; {args.kernel}, {args.threads} thread(s), "
              f"best of {args.rounds}")
        for name in args.cases.split(","):
            h, sc, tabs, p = case(name, rng, args.kernel)
            p = np.ascontiguousarray(p)
            a, b = BaseBoundary(sc, tabs, threads=args.threads), Boundary(sc, tabs, threads=args.threads)
            ra, rb = a.evaluate(p), b.evaluate(p)
            diff = max(float(np.abs(ra.gamma - rb.gamma).max()), float(np.abs(ra.gradient - rb.gradient).max()) * h)
            best = {"A": np.inf, "B": np.inf}
            for _ in range(args.rounds):
                for key, bb in (("A", a), ("B", b)):
                    t = time.perf_counter()
                    bb.evaluate(p)
                    best[key] = min(best[key], time.perf_counter() - t)
            ta, tb = best["A"] / len(p) * 1e9, best["B"] / len(p) * 1e9
            print(f"{name:8s} A {ta:9.0f} ns  B {tb:9.0f} ns  B/A {tb / ta:5.2f}  max |A - B| {diff:.1e}", flush=True)


if __name__ == "__main__":
    main()
