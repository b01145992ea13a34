"""Runtime: a scene file and its tables file -> gamma and grad gamma for arrays of particles.

Imports numpy, numba, h5py and the project's errors and file readers only (docs/runtime.md).

- :class:`Boundary` — ``Boundary(scene, tables).evaluate(points)``; pickles as plain arrays;
- :func:`gamma_into` — the same for a solver's own ``@numba.njit`` code: ``gamma_into(tuple(
  boundary.model), points, R, t, gamma, grad, path, planes, edges, vertices, inside)``;
- :func:`evaluate_into` — the same on several threads (one call per thread of a persistent pool,
  on interleaved chunks of particles);
- :func:`path_shares` — the share of particles on each path (far, table, exact).
"""
from .boundary import Boundary, Result, path_shares
from .evaluate import evaluate_into, gamma_into, new_work
from .model import Model, build_model

__all__ = ["Boundary", "Result", "path_shares", "gamma_into", "evaluate_into", "new_work", "Model", "build_model"]
