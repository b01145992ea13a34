"""The policy that mixes layers, in one place: which tables a Boundary uses.

:func:`boundary_for` is the one-call entry: with no tables it loads the shipped generic tables
for the kernel and h (:func:`default_tables`), refuses tables for another kernel or h, and builds
the compiled runtime's :class:`~sphprep.runtime.boundary.Boundary`. Particles that the tables
cannot serve exactly (a vertex with no residual table, sheets joining within the support,
non-planar facets) take the runtime's exact path, so there is nothing to warn about here. The
:class:`Boundary` itself takes explicit tables.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from sphprep.errors import SphprepError, check_h
from sphprep.runtime.boundary import Boundary
from sphprep.runtime.model import MAX_TABLE_ERROR
from sphprep.tables_file import KERNEL_NAMES, Tables, load_tables

#: where shipped default tables are looked for (besides $SPHPREP_TABLES_DIR)
_PACKAGE_DIR = Path(__file__).resolve().parent


def default_table_path(kernel: str = "poly6") -> Path:
    """Path of the shipped generic tables for ``kernel``.

    Looked up in ``$SPHPREP_TABLES_DIR``, then ``sphprep/data/`` (an installed
    package), then the source checkout's ``tables/``.
    """
    kernel = str(kernel).lower()
    if kernel not in KERNEL_NAMES:
        raise SphprepError(f"unknown kernel {kernel!r}; valid kernels: {', '.join(KERNEL_NAMES)}")
    name = f"generic-{kernel}.h5"
    dirs = []
    if os.environ.get("SPHPREP_TABLES_DIR"):
        dirs.append(Path(os.environ["SPHPREP_TABLES_DIR"]))
    dirs += [_PACKAGE_DIR / "data", _PACKAGE_DIR.parent / "tables"]
    for d in dirs:
        if (d / name).is_file():
            return d / name
    raise SphprepError(f"shipped tables {name} not found (looked in {', '.join(map(str, dirs))}); regenerate them "
                       f"with `sphprep tables --kernel {kernel} --h 1 --storage float32 -o tables/{name} --force`")


def default_tables(kernel: str = "poly6", h: float | None = None) -> Tables:
    """The shipped generic tables for ``kernel`` (baked in units of h), set for support radius ``h``."""
    if h is None:
        raise SphprepError("default_tables needs the support radius: pass h=")
    return load_tables(default_table_path(kernel)).with_h(h)


def boundary_for(scene: Any, tables: Tables | None = None, *, h: float | None = None, kernel: str | None = None,
                 threads: int | None = None, max_table_error: float = MAX_TABLE_ERROR) -> Boundary:
    """A :class:`Boundary` for ``scene``: the one-call entry of the Python API.

    ``tables``: baked tables (scene or generic); None picks the shipped generic tables for
    ``kernel`` (default: the scene's kernel, else poly6) and ``h`` (default: the scene's h).
    Tables for another kernel or h than the ones asked for are refused. With generic tables,
    particles near a vertex that is not an orthogonal corner or saddle take the exact path
    (docs/method.md §7): exact, slower there; scene tables make more of them table particles.
    ``threads``: threads per call (default: numba's thread count). ``max_table_error``: vertex
    tables recording a larger max error are not used (the exact path serves their particles).
    """
    if h is not None:
        h = check_h(h)
        scene_h = getattr(scene, "h", None)
        if scene_h is not None and not np.isclose(h, float(scene_h), rtol=1e-9):
            raise SphprepError(f"h = {h:g} was asked for, but the scene was prepared for h = {float(scene_h):g}; "
                               f"drop --h (h=) to use the scene's, or prepare the scene again with --h {h:g}")
    if tables is None:
        hh = h if h is not None else getattr(scene, "h", None)
        if hh is None:
            raise SphprepError("no support radius: give h= (or prepare the scene with --h)")
        tables = default_tables(kernel or getattr(scene, "kernel", None) or "poly6", h=hh)
    if kernel is not None and str(kernel).lower() != tables.kernel:
        raise SphprepError(f"the tables were baked for the {tables.kernel} kernel, not {kernel}; "
                           f"bake tables for {kernel} (sphprep tables --kernel {kernel})")
    if h is not None and not np.isclose(h, float(tables.h), rtol=1e-9):
        raise SphprepError(f"the tables are set for h = {tables.h:g}, not h = {h:g}; use tables for "
                           f"the same h (tables.with_h or default_tables(kernel, h={h:g}))")
    return Boundary(scene, tables, threads=threads, max_table_error=max_table_error)
