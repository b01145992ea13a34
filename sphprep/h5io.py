"""HDF5 plumbing shared by every file sphprep writes: atomic writes, provenance, validated opening.

Every file carries root attributes ``sphprep_kind`` ("scene" or "tables"),
``schema_version``, ``sphprep_version`` and ``created`` (UTC ISO 8601).
Writers go through :func:`atomic_h5` so that a failure never leaves a partial
file and an existing file is never clobbered without ``force``; it also seals the file with
``content_sha256``, a digest over the canonical bytes of every dataset and every attribute
(:func:`content_digest`), which readers verify (:func:`verify_digest`): a single flipped byte
anywhere in the data or the attributes is refused instead of read. Below HDF5, the file's first
512 bytes (an HDF5 *user block*, which HDF5 readers skip) hold the SHA-256 of the rest of the file
(:func:`seal_file`): a file whose bytes changed since sphprep wrote it is never parsed by libhdf5 in
this process (a corrupted object header can crash it); a child process reads it instead
(:func:`probe`) and its one-line verdict is raised here.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import os
import signal
import struct
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from ._version import __version__
from .errors import SphprepError

#: Current schema version of each file kind; readers accept exactly these.
SCHEMA_VERSIONS = {"scene": 2, "tables": 2}
#: the command that regenerates each file kind (named in refusals)
REGENERATE_WITH = {"scene": "sphprep mesh", "tables": "sphprep tables"}
#: root attribute holding the content digest (itself excluded from the digest)
DIGEST_ATTR = "content_sha256"
#: the user block at the start of every file sphprep writes: MAGIC, the hex SHA-256 of the bytes after
#: the block, a newline, zero padding
USERBLOCK = 512
MAGIC = b"sphprep file sha256 "
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: set in the child process of :func:`probe` (it reads a file whose file checksum failed)
PROBE_ENV = "SPHPREP_PROBE_DAMAGED"
PROBE_TIMEOUT = 300


def _hash_after_block(fh) -> str:
    digest = hashlib.sha256()
    fh.seek(USERBLOCK)
    for block in iter(lambda: fh.read(1 << 20), b""):
        digest.update(block)
    return digest.hexdigest()


def seal_file(path: str | os.PathLike) -> None:
    """Write the file checksum into the user block of a closed sphprep HDF5 file."""
    with open(path, "r+b") as fh:
        header = MAGIC + _hash_after_block(fh).encode() + b"\n"
        fh.seek(0)
        fh.write(header.ljust(USERBLOCK, b"\0"))


def file_seal(path: str | os.PathLike) -> str:
    """State of a file's checksum: "ok", "changed" (bytes differ from what was sealed), "damaged"
    (a sealed file whose user block is damaged), "unsealed" (HDF5 without it) or "other" (not HDF5)."""
    with open(path, "rb") as fh:
        head = fh.read(USERBLOCK + len(HDF5_SIGNATURE))
        if head.startswith(HDF5_SIGNATURE):
            return "unsealed"
        if head[USERBLOCK:] != HDF5_SIGNATURE:
            return "damaged" if head.startswith(MAGIC) else "other"
        n = len(MAGIC)
        stored, rest = head[n:n + 64], head[n + 64:USERBLOCK]
        if not head.startswith(MAGIC) or not rest.startswith(b"\n") or rest[1:].strip(b"\0") \
                or any(c not in b"0123456789abcdef" for c in stored):
            return "damaged"
        return "ok" if _hash_after_block(fh) == stored.decode() else "changed"


#: what the probe's child process runs (sphprep.probe_child reads the file with sphprep's own readers)
_PROBE = """
import sys
from sphprep.probe_child import probe_verdict
print(probe_verdict(sys.argv[1], sys.argv[2]))
"""


def probe(path: str | os.PathLike, kind: str | None = None) -> None:
    """Read a file whose bytes changed since sphprep sealed it in a child process: raise its refusal
    here (or say that libhdf5 crashed on it); return when it reads cleanly (then its content checksum
    held: only bytes outside the content changed) so that this process may read it. ``kind``: the reader to use (default: the file's own kind)."""
    env = dict(os.environ, **{PROBE_ENV: "1"})
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE, os.fspath(path), kind or ""], capture_output=True, text=True,
                             env=env, timeout=PROBE_TIMEOUT)
    except subprocess.TimeoutExpired:
        raise SphprepError(f"{path} changed since sphprep wrote it and cannot be read within {PROBE_TIMEOUT} s "
                           "(corrupted); regenerate it") from None
    lines = res.stdout.strip().splitlines()
    raise_for_verdict(path, lines[-1] if lines else "", res.returncode)


def raise_for_verdict(path: str | os.PathLike, verdict: str, returncode: int = 0) -> None:
    """Raise the one-line refusal that a probe's verdict (``sphprep.probe_child.probe_verdict``) and its child's exit
    status call for; return when the file read cleanly."""
    if returncode == 0 and verdict == "OK":
        return
    if verdict.startswith("REFUSED "):
        raise SphprepError(verdict[len("REFUSED "):])
    if verdict.startswith("ERROR "):
        raise SphprepError(f"{path} is corrupted (its file checksum fails and reading it fails: "
                           f"{verdict[len('ERROR '):]}); regenerate it")
    raise SphprepError(f"{path} is corrupted: its file checksum fails and reading it crashed the HDF5 library "
                       f"(exit status {returncode}); regenerate it")


def check_file_bytes(path: str | os.PathLike, kind: str | None = None) -> None:
    """Refuse (or probe) a file whose bytes are not those sphprep sealed, before libhdf5 parses it here."""
    if os.environ.get(PROBE_ENV):
        return
    state = file_seal(path)
    if state == "damaged":
        raise SphprepError(f"{path} is corrupted: its checksum block is damaged; regenerate it")
    if state == "changed":
        probe(path, kind)


def _canonical(value) -> bytes:
    """Bytes that identify an attribute value or array exactly: type tag, shape, dtype, little-endian data."""
    if isinstance(value, str):
        data = value.encode("utf-8", "surrogatepass")
        return b"s" + struct.pack("<q", len(data)) + data
    if isinstance(value, bytes):
        return b"b" + struct.pack("<q", len(value)) + value
    arr = np.asarray(value)
    head = struct.pack("<q", arr.ndim) + struct.pack(f"<{arr.ndim}q", *arr.shape)
    if arr.dtype.kind in "OUS":
        return b"a" + head + b"".join(_canonical(v) for v in arr.reshape(-1).tolist())
    arr = np.ascontiguousarray(arr)
    if arr.dtype.byteorder == ">":
        arr = arr.byteswap().view(arr.dtype.newbyteorder("<"))
    dtype = arr.dtype.str.encode()
    return b"n" + struct.pack("<q", len(dtype)) + dtype + head + arr.tobytes()


def content_digest(f: h5py.File) -> str:
    """SHA-256 over every object's name and kind, every dataset's dtype, shape and values, and every
    attribute's name and value (canonical bytes, names in sorted order), except ``content_sha256``."""
    digest = hashlib.sha256()
    names: list[str] = []
    f.visit(names.append)
    for name in [""] + sorted(names):
        obj = f[name] if name else f
        is_data = isinstance(obj, h5py.Dataset)
        digest.update(_canonical(("d:" if is_data else "g:") + name))
        if is_data:
            digest.update(_canonical(obj[()]))
        for key in sorted(obj.attrs.keys()):
            if name == "" and key == DIGEST_ATTR:
                continue
            digest.update(_canonical(key))
            digest.update(_canonical(obj.attrs[key]))
    return digest.hexdigest()


def digest_problem(f: h5py.File, path: str | os.PathLike) -> str | None:
    """Why the file's content digest fails (missing, mismatch, unreadable content), or None when it holds."""
    regen = REGENERATE_WITH.get(attr_str(f.attrs.get("sphprep_kind", "")), "sphprep")
    try:
        stored = f.attrs.get(DIGEST_ATTR)
        if stored is None:
            return (f"{path} has no content checksum (written by an older sphprep or by another tool); "
                    f"regenerate it with `{regen}`")
        if attr_str(stored) != content_digest(f):
            return (f"{path} fails its content checksum (the file is corrupted or was edited); "
                    f"regenerate it with `{regen}`")
    except Exception as exc:  # noqa: BLE001 - any failure to read the content is a damaged file
        return f"{path} is damaged ({_short(exc)}); regenerate it with `{regen}`"
    return None


def read_verified(f: h5py.File, path: str | os.PathLike, read):
    """``read()`` on an open sphprep file, then the content digest: the reader's own checks speak first
    (specific messages), a digest failure refuses the rest; when the digest fails, any exception the
    reader meets on the damaged content becomes that one-line refusal too."""
    problem = digest_problem(f, path)
    try:
        out = read()
    except SphprepError:
        raise
    except Exception:
        if problem:
            raise SphprepError(problem) from None
        raise
    if problem:
        raise SphprepError(problem)
    return out


def _short(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{exc.__class__.__name__}: {text[:120]}"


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
            with h5py.File(tmp, "w", userblock_size=USERBLOCK) as f:
                f.attrs["sphprep_kind"] = kind
                f.attrs["schema_version"] = SCHEMA_VERSIONS[kind]
                f.attrs["sphprep_version"] = __version__
                f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
                yield f
                f.attrs[DIGEST_ATTR] = content_digest(f)
            seal_file(tmp)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise


def file_kind(path: str | os.PathLike, expected: str | None = None) -> tuple[str, int]:
    """Return (kind, schema_version) of a sphprep file, or raise SphprepError saying why not."""
    path = Path(path)
    if not path.exists():
        raise SphprepError(f"{path} does not exist")
    if path.is_dir():
        raise SphprepError(f"{path} is a directory, not a sphprep file")
    check_file_bytes(path, expected)
    if not h5py.is_hdf5(path):
        raise SphprepError(f"{path} is not an HDF5 file (corrupted or wrong file?); regenerate it with sphprep")
    try:
        with h5py.File(path, "r") as f:
            kind = f.attrs.get("sphprep_kind")
            version = f.attrs.get("schema_version")
    except Exception as exc:  # noqa: BLE001 - h5py raises several types on damaged metadata
        raise SphprepError(f"{path} cannot be read as HDF5 ({_short(exc)}); the file is truncated or corrupted, "
                           "regenerate it") from None
    if kind is None or version is None:
        raise SphprepError(f"{path} is HDF5 but not a sphprep file (no sphprep_kind/schema_version attributes)")
    try:
        kind = attr_str(kind)
        version_number = int(version)
        if version_number != version:
            raise ValueError(version)
    except (TypeError, ValueError, OverflowError):
        raise SphprepError(f"{path} has an unreadable schema_version {version!r}; the file is corrupted, "
                           "regenerate it") from None
    return kind, version_number


@contextmanager
def open_h5(path: str | os.PathLike, kind: str) -> Iterator[h5py.File]:
    """Open a sphprep file of the given kind for reading, checking kind and schema version.

    Any HDF5 read failure inside the block (truncation, missing dataset) becomes a SphprepError.
    """
    found, version = file_kind(path, kind)
    if found != kind:
        raise SphprepError(f"{path} is a sphprep {found} file, not a {kind} file")
    if version != SCHEMA_VERSIONS[kind]:
        raise SphprepError(
            f"{path} has {kind} schema version {version}, this sphprep reads version "
            f"{SCHEMA_VERSIONS[kind]}; regenerate it with `{REGENERATE_WITH[kind]}` (sphprep {__version__})")
    try:
        handle = h5py.File(path, "r")
    except Exception as exc:  # noqa: BLE001
        raise SphprepError(f"{path} cannot be read as HDF5 ({_short(exc)}); the file is corrupted, "
                           "regenerate it") from None
    try:
        with handle as f:
            yield f
    except (OSError, KeyError, ValueError) as exc:
        raise SphprepError(f"{path} is damaged or incomplete ({_short(exc)}); regenerate it") from None


def attr_str(value) -> str:
    """h5py returns str or bytes for string attributes depending on how they were written."""
    return value.decode() if isinstance(value, bytes) else str(value)
