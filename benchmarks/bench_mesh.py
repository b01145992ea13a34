"""Time `prepare_mesh` on a large mesh: a subdivided icosphere (default 8 subdivisions, 1,310,720 faces).

Not a test: prints the figures.  Usage:
    python benchmarks/bench_mesh.py [--subdivisions 8] [--h H] [--save]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import trimesh

from sphprep import prepare_mesh


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subdivisions", type=int, default=8)
    parser.add_argument("--h", type=float, default=None, help="also compute the support-radius warnings")
    parser.add_argument("--save", action="store_true", help="also time writing the scene file")
    args = parser.parse_args()
    sphere = trimesh.creation.icosphere(subdivisions=args.subdivisions)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sphere.ply"
        sphere.export(path)
        t0 = time.perf_counter()
        scene = prepare_mesh(path, h=args.h)
        t1 = time.perf_counter()
        print(f"icosphere({args.subdivisions}): {len(scene.faces)} faces, {scene.n_facets} facets, "
              f"{scene.n_edges} shared edges, {scene.n_shared_vertices} shared vertices")
        print(f"prepare_mesh from PLY{' with h = %g' % args.h if args.h else ''}: {t1 - t0:.2f} s "
              f"({len(scene.faces) / (t1 - t0) / 1e3:.0f} k faces/s)")
        if args.save:
            t2 = time.perf_counter()
            scene.save(Path(tmp) / "sphere.scene.h5")
            print(f"Scene.save: {time.perf_counter() - t2:.2f} s")


if __name__ == "__main__":
    main()
