"""What :func:`sphprep.h5io.probe`'s child process does with a file whose file checksum failed.

It reads the file with sphprep's own reader for its kind, where a libhdf5 crash on damaged bytes
takes down only the child, and answers in one line that :func:`sphprep.h5io.raise_for_verdict` turns
into the parent's refusal. A module of its own, above ``scene_file`` and ``tables_file``, which
import ``h5io``.
"""
from __future__ import annotations

import os

from sphprep.errors import SphprepError
from sphprep.h5io import file_kind
from sphprep.scene_file import read_scene
from sphprep.tables_file import load_tables


def probe_verdict(path: str | os.PathLike, kind: str = "") -> str:
    """Read the file with sphprep's reader for ``kind`` (default: the file's own kind) and say "OK",
    "REFUSED <the one-line refusal>" or "ERROR <the exception>". Run with ``h5io.PROBE_ENV`` set, so
    that the failed file checksum does not send this process to a child of its own."""
    try:
        found, _ = file_kind(path)
        kind = kind or found
        if kind == "scene":
            read_scene(path)
        elif kind == "tables":
            load_tables(path)
    except SphprepError as exc:
        return "REFUSED " + " ".join(str(exc).split())
    except BaseException as exc:  # noqa: BLE001 - the verdict names whatever the damaged file raised
        return "ERROR " + " ".join(f"{type(exc).__name__}: {exc}".split())[:200]
    return "OK"
