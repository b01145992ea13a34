"""sphprep: triangle meshes to SPH fluid boundaries, after Fujisawa & Miura (Pacific Graphics 2015).

The public API is this small lazy facade (each name loads its layer on first use):

- :func:`prepare_mesh`, :class:`Scene`, :func:`load_scene` — mesh → scene (``sphprep.prep``)
- :func:`bake_tables` — exact integrals → tables (``sphprep.bake``); :func:`load_tables`, :class:`Tables`
- :func:`boundary_for` — the one-call entry: a :class:`Boundary` with shipped or given tables
- :class:`Boundary` — the compiled runtime (``sphprep.runtime``): Algorithm 1 or the exact path per particle, explicit tables
- :func:`default_tables` — the shipped generic tables; :class:`SphprepError` — every refusal

Layers (each imports only those before it): top-level modules, ``prep``, ``exact``, ``bake``,
``runtime``, the facade, ``tools``, ``cli`` (docs/architecture.md).
"""
from __future__ import annotations

import importlib
from typing import Any

from sphprep._version import __version__
from sphprep.errors import SphprepError

_LAZY = {
    "prepare_mesh": "sphprep.prep.scene",
    "Scene": "sphprep.prep.scene",
    "load_scene": "sphprep.prep.scene",
    "bake_tables": "sphprep.bake",
    "Tables": "sphprep.tables_file",
    "load_tables": "sphprep.tables_file",
    "default_tables": "sphprep.facade",
    "boundary_for": "sphprep.facade",
    "Boundary": "sphprep.runtime.boundary",
}

__all__ = ["__version__", "SphprepError", *_LAZY]


def __getattr__(name: str) -> Any:
    # Lazy so that `import sphprep` (and the CLI) stay fast and layers load only when used.
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sphprep' has no attribute {name!r}")
