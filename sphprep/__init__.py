"""sphprep: triangle meshes to SPH fluid boundaries, after Fujisawa & Miura (Pacific Graphics 2015).

Public API (kept small; everything else is an implementation module):

- :func:`prepare_mesh`, :class:`Scene`, :func:`load_scene` — mesh → boundary scene (``sphprep.scene``)
- :func:`bake_tables`, :class:`Tables`, :func:`load_tables`, :func:`default_tables` — gamma tables
- :class:`Boundary` — the runtime evaluator of Algorithm 1
- :class:`SphprepError` — every refusal
- ``sphprep.kernels``, ``sphprep.integrals``, ``sphprep.reference`` — kernels, exact blocks, exact reference
"""
from __future__ import annotations

from ._version import __version__
from .errors import SphprepError

_LAZY = {
    "prepare_mesh": "scene",
    "Scene": "scene",
    "load_scene": "scene",
    "bake_tables": "tables",
    "Tables": "tables",
    "load_tables": "tables",
    "default_tables": "tables",
    "Boundary": "evaluator",
}

__all__ = ["__version__", "SphprepError", *_LAZY]


def __getattr__(name):
    # Lazy so that `import sphprep` (and the CLI) stay fast and modules load only when used.
    if name in _LAZY:
        import importlib

        module = importlib.import_module(f".{_LAZY[name]}", __name__)
        return getattr(module, name)
    raise AttributeError(f"module 'sphprep' has no attribute {name!r}")
