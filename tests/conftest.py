"""Shared pytest fixtures.  Generated meshes live in tests/meshgen.py (importable as ``meshgen``)."""
from __future__ import annotations

from pathlib import Path

import pytest

#: the real meshes collected in ../shared/meshes (see SOURCES.md there)
SHARED_MESHES = Path(__file__).resolve().parents[2] / "shared" / "meshes"


@pytest.fixture(scope="session")
def shared_meshes() -> Path:
    """Folder of the real test meshes; skips the test when the shared folder is not checked out."""
    if not SHARED_MESHES.is_dir():
        pytest.skip(f"real meshes not available: {SHARED_MESHES} does not exist (it lives beside the repo)")
    return SHARED_MESHES
