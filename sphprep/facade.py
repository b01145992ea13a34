"""The policy that mixes layers, in one place: which tables a Boundary uses, and the exact cones.

:func:`boundary_for` is the one-call entry: with no tables it loads the shipped generic tables
for the kernel and h (:func:`default_tables`); with generic tables it integrates the cones of
the vertices those tables do not cover exactly at run time (``exact_cones=True``, from
:mod:`sphprep.exact`) and warns about any vertex left without a residual. The runtime's
:class:`~sphprep.runtime.evaluator.Boundary` itself takes explicit tables or blocks.
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from sphprep.errors import SphprepError, check_h
from sphprep.exact.integrals import ExactConesFor
from sphprep.runtime.evaluator import Boundary
from sphprep.runtime.lookup import TableBlocks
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
                 exact_cones: bool = True, **kw: Any) -> Boundary:
    """A :class:`Boundary` for ``scene``: the one-call entry of the Python API.

    ``tables``: baked tables (scene or generic); None picks the shipped generic tables for
    ``kernel`` (default: the scene's kernel, else poly6) and ``h`` (default: the scene's h).
    With generic tables, vertices that are not orthogonal corners or saddles get their cone
    integrated exactly at run time (``exact_cones=True``: exact, slower within 1.5 h of them) or
    no residual (``exact_cones=False``: up to ~0.5 off near them, with a warning).
    ``kw`` goes to :class:`Boundary` (``threads=``).
    """
    if h is not None:
        h = check_h(h)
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
    blocks: Any = TableBlocks(scene, tables)
    uncovered = int(np.count_nonzero(np.asarray(blocks.vertex_support) <= 0))
    if tables.scope == "generic" and uncovered and exact_cones:
        # generic tables know only orthogonal corners: the other vertices' cones are
        # integrated exactly at run time (slower near them; bake scene tables for speed)
        blocks = ExactConesFor(blocks, scene)
        uncovered = int(np.count_nonzero(np.asarray(blocks.vertex_support) <= 0))
    if tables.scope == "generic" and uncovered:
        warnings.warn(
            f"{uncovered} of {len(blocks.vertex_support)} shared vertices have no residual (the generic "
            "tables cover only orthogonal corners and saddles"
            + (", and exact cones were turned off" if not exact_cones else "; these cones are not planar") +
            "): within about 1.5 h of them gamma can be off by up to ~0.5; bake scene tables "
            "(sphprep tables --scene) for exact results", stacklevel=2)
    boundary = Boundary(scene, blocks, **kw)
    boundary.tables = tables
    return boundary
