"""Benchmark of sphprep's tables: bake time, size and measured error, and lookup throughput.

Usage (from the repository root)::

    python benchmarks/bench_tables.py generic   [--kernels poly6,cubic,wendland] [--quick]
    python benchmarks/bench_tables.py scene     [--mesh PATH] [--fluid outside|inside] [--h H]
    python benchmarks/bench_tables.py lookup    [--n N]

``generic`` bakes the generic tables at a few resolutions (float32 storage, as
shipped) and prints bake seconds, bytes and max/RMS error of the stored cubic
B-spline coefficients; ``scene`` does the same for the scene tables of one mesh
(default: the bundled 7_8ths_cube); ``lookup`` times the runtime's compiled table blocks
(values and gradients) per million queries. Everything is measured, nothing
is asserted.
"""
from __future__ import annotations

import argparse
import inspect
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sphprep.bake import tables as bake  # noqa: E402
from sphprep.facade import default_tables  # noqa: E402
from sphprep.prep.scene import prepare_mesh  # noqa: E402
from sphprep.runtime import table_blocks as tb  # noqa: E402
from sphprep.runtime.model import build_model  # noqa: E402
from sphprep.tools.scenes import box as box_mesh, l_prism as l_prism_mesh  # noqa: E402


def _rows(tables, seconds, path):
    size = path.stat().st_size
    out = []
    for name, e in tables.entries.items():
        a = e.attrs
        out.append((name, "x".join(map(str, e.shape)), a.get("max_error"), a.get("rms_error"),
                    a.get("max_grad_error")))
    return size, out


def _print_table(label, seconds, size, rows):
    print(f"\n{label}: baked in {seconds:.1f} s, file {size / 1024:.0f} KiB")
    print(f"  {'table':<20s} {'shape':>12s} {'max':>9s} {'rms':>9s} {'grad max':>9s}")
    for name, shape, cm, cr, cg in rows:
        print(f"  {name:<20s} {shape:>12s} {cm:9.2e} {cr:9.2e} {cg:9.2e}")


def generic(args):
    kernels = args.kernels.split(",")
    resolutions = [{"edge": (16, 16), "octant": 16}, {"edge": (32, 32), "octant": 32},
                   {"edge": (48, 48), "octant": 48}]
    if args.quick:
        resolutions = resolutions[:2]
    with tempfile.TemporaryDirectory() as tmp:
        for kernel in kernels:
            for res in resolutions:
                bake._ORTHOGONAL_SUPPORTS.clear()  # time the whole bake, residual supports included
                t0 = time.perf_counter()
                tables = bake.bake_tables(1.0, kernel=kernel, resolution=res, storage="float32")
                seconds = time.perf_counter() - t0
                path = Path(tmp) / f"{kernel}.h5"
                tables.save(path, force=True)
                size, rows = _rows(tables, seconds, path)
                _print_table(f"generic {kernel} {res}", seconds, size, rows)


def scene(args):
    mesh = Path(args.mesh) if args.mesh else ROOT.parent / "shared" / "meshes" / "7_8ths_cube.stl"
    sc = prepare_mesh(mesh, fluid=args.fluid)
    h = args.h if args.h else 0.1 * float(np.linalg.norm(np.ptp(sc.vertices, axis=0)))
    print(f"scene {mesh.name}: {sc.n_facets} facets, {len(sc.edge_beta)} shared edges, "
          f"{len(sc.vertex_position)} shared vertices, h = {h:g}")
    with tempfile.TemporaryDirectory() as tmp:
        for res in ({"slice": 24, "vertex": 16}, {"slice": 32, "vertex": 24}, {"slice": 48, "vertex": 32}):
            t0 = time.perf_counter()
            tables = bake.bake_tables(h, kernel=args.kernel, scene=sc, resolution=res, storage="float32")
            seconds = time.perf_counter() - t0
            path = Path(tmp) / "scene.h5"
            tables.save(path, force=True)
            size, rows = _rows(tables, seconds, path)
            _print_table(f"scene {mesh.name} {res}", seconds, size, rows)
            print("  left out:", *tables.left_out, sep="\n    ")


def _time(fn, repeat=3):
    fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _fields(block, model, n_query, **override):
    """The model fields a table block takes (all but its last ``n_query`` parameters), by name."""
    names = list(inspect.signature(block.py_func).parameters)[:-n_query]
    return tuple(override[k] if k in override else getattr(model, k) for k in names)


@numba.njit(cache=True)
def _plane_loop(args, u):
    acc = 0.0
    for i in range(u.shape[0]):
        v, g = tb.plane(*args, u[i])
        acc += v + g
    return acc


@numba.njit(cache=True)
def _edge_loop(args, d1, d2):
    acc = 0.0
    for i in range(d1.shape[0]):
        v, g1, g2 = tb.edge(*args, i, d1[i], d2[i])
        acc += v + g1 + g2
    return acc


@numba.njit(cache=True)
def _cone_loop(args, s, p):
    acc = 0.0
    for i in range(p.shape[0]):
        v, g0, g1, g2 = tb.cone(*args, s, p[i, 0], p[i, 1], p[i, 2])
        acc += v + g0 + g1 + g2
    return acc


def lookup(args):
    """The runtime's compiled table blocks (sphprep.runtime.table_blocks), one call per query in a
    jitted loop, as Algorithm 1 makes them."""
    n = args.n
    rng = np.random.default_rng(0)
    tables = default_tables(args.kernel, h=1.0)
    # a convex box corner and an L-prism saddle: the generic octant table
    box = build_model(prepare_mesh(box_mesh((2.0, 2.0, 2.0)), fluid="outside"), tables)
    lp = build_model(prepare_mesh(l_prism_mesh(1.0, 2.0, 2.0), fluid="outside"), tables)
    saddle = int(np.flatnonzero(lp.vertex_reach > 1.2)[0])
    u = rng.uniform(-1, 1, n)
    beta = rng.uniform(0.1, 3.0, n)
    a, b = rng.uniform(-0.7, 0.7, (2, n))
    d1 = np.sin(beta / 2) * a + np.cos(beta / 2) * b
    d2 = np.sin(beta / 2) * a - np.cos(beta / 2) * b
    p = rng.uniform(-1, 1, (n, 3))
    # one "edge" per query, each with its own beta, all on the generic (beta, a, b) table
    edges = dict(edge_beta=beta, edge_slice=np.full(n, -1, np.int64), edge_sin_half=np.sin(beta / 2),
                 edge_cos_half=np.cos(beta / 2))
    plane_args, edge_args = _fields(tb.plane, box, 1), _fields(tb.edge, box, 3, **edges)
    box_cone, lp_cone = _fields(tb.cone, box, 4), _fields(tb.cone, lp, 4)
    for label, fn in (("plane S1 + slope", lambda: _plane_loop(plane_args, u)),
                      ("edge S2 + grad (generic)", lambda: _edge_loop(edge_args, d1, d2)),
                      ("octant corner + grad", lambda: _cone_loop(box_cone, 0, box.vertex_position[0] + p)),
                      ("octant L saddle + grad", lambda: _cone_loop(lp_cone, saddle, lp.vertex_position[saddle] + p))):
        fn()  # compile (or load from the cache)
        sec = _time(fn)
        print(f"cubic  {label:<28s} {n / sec / 1e6:7.2f} M lookups/s")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["generic", "scene", "lookup"])
    ap.add_argument("--kernels", default="poly6,cubic,wendland")
    ap.add_argument("--kernel", default="poly6")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--mesh", default=None)
    ap.add_argument("--fluid", default="outside")
    ap.add_argument("--h", type=float, default=None)
    ap.add_argument("--n", type=int, default=1_000_000)
    args = ap.parse_args()
    {"generic": generic, "scene": scene, "lookup": lookup}[args.what](args)


if __name__ == "__main__":
    main()
