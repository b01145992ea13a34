"""HDF5 plumbing shared by every file sphprep writes: atomic writes, provenance, validated opening.

Every file carries root attributes ``sphprep_kind`` ("scene" or "tables"),
``schema_version``, ``sphprep_version`` and ``created`` (UTC ISO 8601).
Writers go through :func:`atomic_h5` so that a failure never leaves a partial
file and an existing file is never clobbered without ``force``.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import os
import signal
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import h5py

from ._version import __version__
from .errors import SphprepError

#: Current schema version of each file kind; readers accept exactly these.
SCHEMA_VERSIONS = {"scene": 2, "tables": 2}
#: the command that regenerates each file kind (named in refusals)
REGENERATE_WITH = {"scene": "sphprep mesh", "tables": "sphprep tables"}


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def check_writable(path: str | os.PathLike, force: bool) -> Path:
    """Refuse early (before any work) when ``path`` exists and ``force`` is off."""
    path = Path(path)
    if path.exists() and not force:
        raise SphprepError(f"{path} already exists; pass --force (force=True) to overwrite it")
    if not path.parent.exists():
        raise SphprepError(f"directory {path.parent} does not exist; create it first")
    if not path.parent.is_dir():
        raise SphprepError(f"{path.parent} is not a directory; choose an output path inside a directory")
    if not os.access(path.parent, os.W_OK | os.X_OK):
        raise SphprepError(f"directory {path.parent} is not writable; choose another output directory")
    return path


def _temp_name(path: Path, pid: int) -> Path:
    return path.with_name(f".{path.name}.{pid}.tmp")


def remove_stale_temps(path: Path) -> list[Path]:
    """Remove temporary files of earlier writes of ``path`` whose process no longer runs (killed)."""
    removed = []
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        pid_text = tmp.name[len(path.name) + 2:-len(".tmp")]
        if not pid_text.isdigit():
            continue
        pid = int(pid_text)
        alive = pid == os.getpid()
        if not alive:
            try:
                os.kill(pid, 0)
                alive = True
            except ProcessLookupError:
                alive = False
            except PermissionError:  # a process of another user holds that id
                alive = True
        if not alive:
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


class Terminated(BaseException):
    """SIGTERM arrived during an atomic write (raised so that the temporary file is removed)."""


@contextmanager
def _terminate_cleanly() -> Iterator[None]:
    """Turn SIGTERM into an exception while the block runs (main thread only), then exit 143."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    except Terminated:
        signal.signal(signal.SIGTERM, previous)
        raise SystemExit(128 + signal.SIGTERM) from None
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def atomic_h5(path: str | os.PathLike, kind: str, force: bool = False) -> Iterator[h5py.File]:
    """Open a temporary HDF5 file beside ``path``; rename it onto ``path`` only on success.

    The provenance attributes are written first; the caller adds the rest. SIGTERM during the
    write removes the temporary file (then exits with status 143); temporary files that a killed
    earlier write of the same target left behind (SIGKILL) are removed first.
    """
    path = check_writable(path, force)
    remove_stale_temps(path)
    tmp = _temp_name(path, os.getpid())
    with _terminate_cleanly():
        try:
            with h5py.File(tmp, "w") as f:
                f.attrs["sphprep_kind"] = kind
                f.attrs["schema_version"] = SCHEMA_VERSIONS[kind]
                f.attrs["sphprep_version"] = __version__
                f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
                yield f
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise


def file_kind(path: str | os.PathLike) -> tuple[str, int]:
    """Return (kind, schema_version) of a sphprep file, or raise SphprepError saying why not."""
    path = Path(path)
    if not path.exists():
        raise SphprepError(f"{path} does not exist")
    if not h5py.is_hdf5(path):
        raise SphprepError(f"{path} is not an HDF5 file (corrupted or wrong file?); regenerate it with sphprep")
    try:
        with h5py.File(path, "r") as f:
            kind = f.attrs.get("sphprep_kind")
            version = f.attrs.get("schema_version")
    except OSError as exc:
        raise SphprepError(f"{path} cannot be read as HDF5 ({exc}); the file is truncated or corrupted, regenerate it") from None
    if kind is None or version is None:
        raise SphprepError(f"{path} is HDF5 but not a sphprep file (no sphprep_kind/schema_version attributes)")
    kind = kind.decode() if isinstance(kind, bytes) else str(kind)
    return kind, int(version)


@contextmanager
def open_h5(path: str | os.PathLike, kind: str) -> Iterator[h5py.File]:
    """Open a sphprep file of the given kind for reading, checking kind and schema version.

    Any HDF5 read failure inside the block (truncation, missing dataset) becomes a SphprepError.
    """
    found, version = file_kind(path)
    if found != kind:
        raise SphprepError(f"{path} is a sphprep {found} file, not a {kind} file")
    if version != SCHEMA_VERSIONS[kind]:
        raise SphprepError(
            f"{path} has {kind} schema version {version}, this sphprep reads version "
            f"{SCHEMA_VERSIONS[kind]}; regenerate it with `{REGENERATE_WITH[kind]}` (sphprep {__version__})")
    try:
        with h5py.File(path, "r") as f:
            yield f
    except (OSError, KeyError, ValueError) as exc:
        raise SphprepError(f"{path} is damaged or incomplete ({exc}); regenerate it") from None


def attr_str(value) -> str:
    """h5py returns str or bytes for string attributes depending on how they were written."""
    return value.decode() if isinstance(value, bytes) else str(value)
