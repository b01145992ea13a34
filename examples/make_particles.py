"""Write examples/step_tank_particles.npy: fluid particles on a jittered lattice in the step tank.

    python examples/make_particles.py

Particles inside the step block (solid) are dropped with the exact reference.
"""
from pathlib import Path

import numpy as np

from sphprep import prepare_mesh

from sphprep.exact import reference

HERE = Path(__file__).parent
SPACING = 0.04


def main() -> None:
    scene = prepare_mesh(HERE / "step_tank.obj", fluid="inside")
    lo, hi = scene.vertices.min(axis=0), scene.vertices.max(axis=0)
    axes = [np.arange(a + SPACING / 2, b, SPACING) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    rng = np.random.default_rng(2015)
    pts = grid + rng.uniform(-0.3, 0.3, grid.shape) * SPACING
    g = reference.gamma(scene, pts, h=0.1)
    pts = pts[g > 0.0]  # drop particles deep inside the block
    np.save(HERE / "step_tank_particles.npy", pts.astype(np.float32))
    print(f"wrote {len(pts)} particles")


if __name__ == "__main__":
    main()
