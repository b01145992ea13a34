"""``Boundary``: gamma and grad gamma for arrays of particles near one prepared scene.

A thin Python shell around the compiled evaluator: it reads the two files (or takes the objects),
builds the :class:`~sphprep.runtime.model.Model`, checks inputs, places the body (pose) and
hands chunks of particles to :func:`~sphprep.runtime.evaluate.evaluate_into`. Choosing default
tables is the facade's job (``sphprep.boundary_for``); here both inputs are explicit.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..errors import SphprepError
from ..scene_file import read_scene
from ..tables_file import Tables, check_compatible, load_tables
from .algorithm import EXACT, FAR, TABLE
from .evaluate import evaluate_into
from .model import MAX_TABLE_ERROR, Model, build_model, checked_max_table_error

#: particles per call into the compiled loop: bounds the float64 copy of float32 input and the
#: diagnostics, and sets the granularity of progress reports
CHUNK = 1 << 20

PATH_NAMES = {FAR: "far", TABLE: "table", EXACT: "exact"}


@dataclass
class Result:
    """What :meth:`Boundary.evaluate` returns (world frame)."""

    gamma: np.ndarray  # (N,) fluid fraction of the kernel support
    gradient: np.ndarray | None  # (N, 3) d gamma / d x, or None
    diagnostics: dict | None  # per-particle path, feature counts and side, or None

    @property
    def gamma_solid(self) -> np.ndarray:
        return 1.0 - self.gamma


def _as_points(points: Any) -> np.ndarray:
    x = np.asarray(points)
    if x.dtype == np.bool_ or not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
        raise SphprepError(f"particle positions must be real numbers (float32 or float64), got dtype {x.dtype}")
    if x.ndim != 2 or x.shape[1] != 3:
        raise SphprepError(f"particle positions must be an (N, 3) array, got shape {x.shape}")
    return x


class Boundary:
    """Gamma (fluid fraction of each particle's kernel support) for one scene and its tables.

    ``Boundary(scene, tables)``: a scene (``sphprep.load_scene`` result, or a scene file path) and
    tables (``sphprep.load_tables`` result, or a tables file path) for the same kernel and h.
    ``threads``: threads per call (default: numba's thread count, ``NUMBA_NUM_THREADS``).
    ``max_table_error``: vertex residual tables that record a larger max error are not used; the
    particles near those vertices take the exact path (default 1e-5; 0 uses none of them).
    """

    def __init__(self, scene: Any, tables: Tables | str | os.PathLike, *, threads: int | None = None,
                 max_table_error: float = MAX_TABLE_ERROR):
        if isinstance(scene, (str, os.PathLike)):
            scene = read_scene(scene)
        if isinstance(tables, (str, os.PathLike)):
            tables = load_tables(tables)
        check_compatible(scene, tables)
        self.scene = scene
        self.tables = tables
        self.h = float(tables.h)
        self.kernel = str(tables.kernel)
        self.threads = int(threads) if threads else None
        self.model: Model = build_model(scene, tables, checked_max_table_error(max_table_error))
        self._model_tuple = tuple(self.model)
        self._rotation = np.eye(3)
        self._translation = np.zeros(3)

    # ---- what a solver may want to know -------------------------------------------------------
    @property
    def vertices_without_table(self) -> int:
        """Shared vertices with no residual table: particles near them take the exact path."""
        return int(np.count_nonzero(self.model.vertex_kind == 0))

    @property
    def facets_exact(self) -> int:
        """Facets planar only to a tolerance coarser than the tables: they take the exact path."""
        return int(np.count_nonzero(self.model.facet_exact))

    @property
    def nbytes(self) -> int:
        """Bytes of the runtime model (what every thread, rank or worker reads)."""
        return self.model.nbytes

    def __getstate__(self):
        # the model is plain arrays; the scene and tables objects are not needed to evaluate
        return {"model": self.model, "h": self.h, "kernel": self.kernel, "threads": self.threads,
                "_rotation": self._rotation, "_translation": self._translation, "scene": None, "tables": None}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._model_tuple = tuple(self.model)  # the form numba unpacks: derived, not pickled

    # ---- pose ---------------------------------------------------------------------------------
    def set_pose(self, rotation: Any = None, translation: Any = None) -> None:
        """Place the body: world = rotation @ body + translation (gradients come back in the world frame)."""
        try:
            R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64).reshape(3, 3)
            t = np.zeros(3) if translation is None else np.asarray(translation, dtype=np.float64).reshape(3)
        except (ValueError, TypeError):
            raise SphprepError("set_pose needs a 3x3 rotation and a 3-vector translation") from None
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise SphprepError("set_pose: the rotation and translation must be finite (got NaN or inf)")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise SphprepError("rotation must be a proper orthonormal 3x3 matrix")
        self._rotation, self._translation = R, t

    # ---- evaluation ---------------------------------------------------------------------------
    def gamma(self, points: Any) -> np.ndarray:
        """Fluid fraction gamma (N,) of each particle's kernel support."""
        return self.evaluate(points, gradient=False).gamma

    def gamma_solid(self, points: Any) -> np.ndarray:
        """gamma' = 1 - gamma (N,): the kernel-weighted fraction of the support inside the solid."""
        return 1.0 - self.gamma(points)

    def gamma_gradient(self, points: Any) -> np.ndarray:
        """d gamma / d x (N, 3), world frame."""
        return self.evaluate(points, gradient=True).gradient

    def diagnostics(self, points: Any) -> dict:
        """Per particle: the path taken, the active planes, edges and vertex residuals, and the side."""
        return self.evaluate(points, gradient=False, diagnostics=True).diagnostics

    def evaluate(self, points: Any, gradient: bool = True, diagnostics: bool = False, dtype: Any = np.float64,
                 progress: Callable[[int, int], None] | None = None) -> Result:
        """gamma and (optionally) its gradient in one pass; float32 or float64 input, any N.

        ``progress(done, total)`` is called after each chunk of particles."""
        x = _as_points(points)
        n = len(x)
        gamma = np.empty(n, dtype=dtype)
        grad = np.empty((n, 3), dtype=dtype) if gradient else None
        diag = None
        if diagnostics:
            diag = {"path": np.empty(n, np.int8), "planes": np.empty(n, np.int32), "edges": np.empty(n, np.int32),
                    "vertices": np.empty(n, np.int32), "inside": np.empty(n, np.bool_)}
        m = self.model
        R, t = self._rotation, self._translation
        direct = np.dtype(dtype) == np.float64  # outputs written in place, no per-chunk copies
        for start in range(0, n, CHUNK):
            stop = min(n, start + CHUNK)
            xc = np.ascontiguousarray(x[start:stop], dtype=np.float64)
            if not np.isfinite(xc).all():  # the whole-array test is ~10x cheaper than per row
                bad = ~np.isfinite(xc).all(axis=1)
                raise SphprepError(f"{int(bad.sum())} particle positions are NaN or inf (first at index "
                                   f"{start + int(np.flatnonzero(bad)[0])}); remove or fix them before evaluating")
            k = stop - start
            g = gamma[start:stop] if direct else np.empty(k)
            if gradient:
                gg = grad[start:stop] if direct else np.empty((k, 3))
            else:
                gg = np.empty((0, 3))
            if diagnostics:
                dp, dn, de, dv, di = (diag[key][start:stop]
                                      for key in ("path", "planes", "edges", "vertices", "inside"))
            else:
                dp, dn, de, dv, di = (np.empty(0, np.int8), np.empty(0, np.int32), np.empty(0, np.int32),
                                      np.empty(0, np.int32), np.empty(0, np.bool_))
            evaluate_into(self._model_tuple, xc, R, t, g, gg, dp, dn, de, dv, di, threads=self.threads)
            if not direct:
                gamma[start:stop] = g
                if gradient:
                    grad[start:stop] = gg
            if progress is not None:
                progress(stop, n)
        return Result(gamma, grad, diag)


def path_shares(path: np.ndarray) -> dict[str, float]:
    """Fraction of particles on each path, from the ``path`` diagnostics."""
    n = max(len(path), 1)
    return {name: float(np.count_nonzero(path == code)) / n for code, name in PATH_NAMES.items()}
