"""Cost per triangle of the runtime's exact sum on the bunny's band particles, split into the
triangles wholly inside the support sphere (poly6's in-ball split) and those crossing it.

    python benchmarks/bench_exact_triangles.py

One thread; each particle's triangles within h are found beforehand (trimesh), so the figures are
the integral alone plus one call per particle. Best of 7 rounds.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numba
import numpy as np
import trimesh
from trimesh.triangles import closest_point

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_runtime import SHARED, band_points  # noqa: E402
from sphprep.prep.scene import prepare_mesh  # noqa: E402
from sphprep.tools.exact_triangles import solid_fraction  # noqa: E402


@numba.njit
def _run(points, ids, starts, V, F, h, inside):
    s = 0.0
    for i in range(points.shape[0]):
        a, b = starts[i], starts[i + 1]
        s += solid_fraction(points[i], ids[a:b], b - a, V, F, h, 0, inside[i])[0]
    return s


def main():
    path = SHARED / "bunny.off"
    if not path.exists():
        sys.exit("needs ../shared/meshes/bunny.off")
    edge = float(trimesh.load(path, force="mesh").edges_unique_length.mean())
    for mult in (1.0, 4.0):
        h = mult * edge
        sc = prepare_mesh(path, h=h)
        V = np.ascontiguousarray(sc.vertices, float)
        F = np.ascontiguousarray(sc.faces, np.int64)
        p = band_points(trimesh.Trimesh(V, F, process=False), h, 3000)
        tri = V[F]
        cen = tri.mean(1)
        rad = np.linalg.norm(tri - cen[:, None], axis=2).max(1)
        lists = {"inside": ([], [0]), "crossing": ([], [0])}
        for x in p:
            c = np.flatnonzero(np.linalg.norm(cen - x, axis=1) < h + rad)
            q = closest_point(tri[c], np.repeat(x[None], len(c), 0))
            k = c[np.linalg.norm(q - x, axis=1) < h]
            full = np.linalg.norm(tri[k] - x, axis=2).max(1) < h
            for name, sel in (("inside", k[full]), ("crossing", k[~full])):
                lists[name][0].extend(sel)
                lists[name][1].append(len(lists[name][0]))
        inside = np.zeros(len(p), np.bool_)  # the side does not change the cost
        for name, (ids, st) in lists.items():
            ids, st = np.array(ids, np.int64), np.array(st, np.int64)
            _run(p[:2], ids, st, V, F, h, inside)
            best = np.inf
            for _ in range(7):
                t = time.perf_counter()
                _run(p, ids, st, V, F, h, inside)
                best = min(best, time.perf_counter() - t)
            print(f"h = {mult:g} edges, {name}: {len(ids) / len(p):.1f} per particle, "
                  f"{best / max(len(ids), 1) * 1e9:.0f} ns per triangle")


if __name__ == "__main__":
    main()
