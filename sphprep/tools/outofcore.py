"""Particle sets larger than memory: gamma for a chunked HDF5 or zarr file of positions, on a dask cluster.

gamma is a pure function of one particle's position and the read-only runtime model, so a particle
file is evaluated block by block with ``dask.array.map_blocks``:

- the workers read their own blocks of positions from the file (it must be readable at the same
  path on every worker: a local cluster, or a shared file system);
- the :class:`~sphprep.runtime.boundary.Boundary` is sent to every worker once
  (``Client.scatter(..., broadcast=True)``); it pickles as the model's plain arrays
  (``Boundary.nbytes``), not the scene or tables objects;
- this process gathers the finished blocks a few at a time (at most ``window`` blocks in flight)
  and writes each into the output at its offset, so neither the workers nor this process ever
  hold more than a few blocks; progress is reported after each block;
- the output is written to a temporary file (or zarr folder) beside the target and renamed onto
  it only when every block is written: no partial output file is ever left under the target name.

The output has the layout of ``sphprep eval -o OUT.h5``: a dataset ``gamma`` (N,) and, with
``gradient``, ``gradient`` (N, 3) (d gamma / dx, dy, dz, world frame), both float64 and chunked
like the blocks; attributes ``columns``, ``h``, ``kernel`` and ``count``.

Needs the optional extra ``pip install 'sphprep[dask]'`` (dask, distributed and zarr).
"""
from __future__ import annotations

import copy
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Callable

import h5py
import numpy as np

from sphprep.errors import SphprepError
from sphprep.h5io import _temp_name, _terminate_cleanly, check_writable, remove_stale_temps
from sphprep.runtime.boundary import Boundary

#: particles per block: 24 MB of float64 positions in, 32 MB of gamma and gradient out
CHUNK = 1 << 20
#: the output's columns, in order (gamma, then the gradient's datasets)
COLUMNS = ("gamma", "dgamma_dx", "dgamma_dy", "dgamma_dz")
INSTALL_HINT = "pip install 'sphprep[dask]'"

Progress = Callable[[int, int], None]


def _import_dask():
    try:
        import dask.array as da
        import distributed
    except ImportError as exc:
        raise SphprepError(f"out-of-core evaluation needs dask and distributed ({exc}); install the extra: "
                           f"{INSTALL_HINT}") from None
    return da, distributed


def _import_zarr():
    try:
        import zarr
    except ImportError as exc:
        raise SphprepError(f"zarr files need zarr ({exc}); install the extra: {INSTALL_HINT}") from None
    return zarr


def is_zarr_path(path: str | os.PathLike) -> bool:
    """A zarr store: a ``.zarr`` name, or a folder holding zarr metadata."""
    p = Path(path)
    return p.suffix.lower() == ".zarr" or (p.is_dir() and any((p / m).exists() for m in
                                                              ("zarr.json", ".zarray", ".zgroup")))


# ------------------------------------------------------------------------------------------
# reading: a picklable view of the positions that the workers slice
# ------------------------------------------------------------------------------------------
class H5Positions:
    """An (N, 3) HDF5 dataset by file path and name: picklable (a worker opens the file for each
    block it reads), with the ``shape``/``dtype``/``ndim``/``__getitem__`` that ``dask.array.from_array``
    needs."""

    def __init__(self, path: str | os.PathLike, dataset: str):
        self.path = str(path)
        self.dataset = dataset
        with h5py.File(self.path, "r") as f:
            d = f[dataset]
            self.shape, self.dtype, self.chunks = tuple(d.shape), d.dtype, d.chunks
        self.ndim = len(self.shape)

    def __getitem__(self, key):
        with h5py.File(self.path, "r") as f:
            return f[self.dataset][key]


def _pick(path: Path, names: list[str], dataset: str | None) -> str:
    """The named array, or the only one."""
    name = dataset or (names[0] if len(names) == 1 else None)
    if name is None or name not in names:
        raise SphprepError(f"{path}: name the particle dataset with --dataset (found: {', '.join(names) or 'none'})")
    return name


def open_positions(path: str | os.PathLike, dataset: str | None = None) -> Any:
    """The positions of a particle file, unread: an :class:`H5Positions` for ``.h5``/``.hdf5`` or a
    zarr array for a zarr store (an array, or a group with ``dataset`` or a single array).
    Refuses anything that is not an (N, 3) numeric array."""
    p = Path(path)
    if not p.exists():
        raise SphprepError(f"particle file {p} does not exist")
    try:
        if is_zarr_path(p):
            zarr = _import_zarr()
            node = zarr.open(str(p), mode="r")
            if isinstance(node, zarr.Group):
                node = node[_pick(p, sorted(k for k, _ in node.arrays()), dataset)]
            source = node
        elif p.suffix.lower() in (".h5", ".hdf5"):
            if not h5py.is_hdf5(p):
                raise SphprepError(f"{p} is not an HDF5 file")
            with h5py.File(p, "r") as f:
                names = [k for k in f if isinstance(f[k], h5py.Dataset)]
            source = H5Positions(p, _pick(p, names, dataset))
        else:
            raise SphprepError(f"out-of-core evaluation reads chunked .h5/.hdf5 files or zarr stores, not {p.suffix!r}")
    except (OSError, ValueError, KeyError) as exc:
        raise SphprepError(f"cannot read particles from {p}: {exc}") from None
    shape, dtype = tuple(source.shape), np.dtype(source.dtype)
    if len(shape) != 2 or shape[1] != 3 or not (np.issubdtype(dtype, np.floating) or np.issubdtype(dtype, np.integer)):
        raise SphprepError(f"{p}: expected an (N, 3) array of positions, got shape {shape} and dtype {dtype}")
    return source


# ------------------------------------------------------------------------------------------
# the per-block work (runs on the workers)
# ------------------------------------------------------------------------------------------
def evaluate_block(x: np.ndarray, boundary: Boundary, gradient: bool, block_info=None) -> np.ndarray:
    """(n, 4) gamma and gradient columns (or (n, 1) gamma) of one block of positions."""
    start = block_info[0]["array-location"][0][0] if block_info else 0
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():  # named by its index in the file, not in the block
        raise SphprepError(f"{int(bad.sum())} particle positions are NaN or inf in the block of particles {start} to "
                           f"{start + len(x) - 1} (first at index {start + int(np.flatnonzero(bad)[0])}); remove or "
                           "fix them before evaluating")
    result = boundary.evaluate(x, gradient=gradient)
    if gradient:
        return np.column_stack([result.gamma, result.gradient])
    return result.gamma[:, None]


# ------------------------------------------------------------------------------------------
# writing: a temporary HDF5 file or zarr folder, renamed at the end
# ------------------------------------------------------------------------------------------
class _Writer:
    """Blocks of gamma (and gradient) into a temporary output beside ``path``; :meth:`commit`
    renames it onto ``path``, :meth:`discard` removes it."""

    def __init__(self, path: Path, n: int, chunk: int, gradient: bool, attrs: dict):
        self.path = path
        self.zarr = is_zarr_path(path)
        self.tmp = _temp_name(path, os.getpid())
        chunk = max(1, min(chunk, n))
        if self.zarr:
            zarr = _import_zarr()
            _remove_stale_folders(path)
            self.file = zarr.open_group(str(self.tmp), mode="w")
            create = getattr(self.file, "create_array", None) or self.file.create_dataset  # zarr 3, zarr 2
            self.gamma = create("gamma", shape=(n,), chunks=(chunk,), dtype="f8")
            self.grad = create("gradient", shape=(n, 3), chunks=(chunk, 3), dtype="f8") if gradient else None
        else:
            remove_stale_temps(path)
            self.file = h5py.File(self.tmp, "w")
            self.gamma = self.file.create_dataset("gamma", shape=(n,), chunks=(chunk,), dtype="f8")
            self.grad = self.file.create_dataset("gradient", shape=(n, 3), chunks=(chunk, 3), dtype="f8") if gradient else None
        self.file.attrs.update(attrs)

    def write(self, start: int, block: np.ndarray) -> None:
        stop = start + len(block)
        self.gamma[start:stop] = block[:, 0]
        if self.grad is not None:
            self.grad[start:stop] = block[:, 1:4]

    def _close(self):
        if not self.zarr:
            self.file.close()

    def commit(self) -> None:
        self._close()
        if self.zarr and self.path.exists():  # a folder cannot be renamed onto a non-empty folder
            old = self.path.with_name(f".{self.path.name}.{os.getpid()}.old")
            os.replace(self.path, old)
            os.replace(self.tmp, self.path)
            shutil.rmtree(old) if old.is_dir() else old.unlink()
        else:
            os.replace(self.tmp, self.path)

    def discard(self) -> None:
        try:
            self._close()
        finally:
            if self.tmp.is_dir():
                shutil.rmtree(self.tmp, ignore_errors=True)
            else:
                self.tmp.unlink(missing_ok=True)


def _remove_stale_folders(path: Path) -> None:
    """Temporary zarr folders of earlier writes of ``path`` whose process no longer runs."""
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:-len(".tmp")]
        if tmp.is_dir() and pid.isdigit() and int(pid) != os.getpid():
            try:
                os.kill(int(pid), 0)
            except ProcessLookupError:
                shutil.rmtree(tmp, ignore_errors=True)
            except PermissionError:
                pass


def print_progress(stream=None, every: float = 1.0) -> Progress:
    """A ``progress(done, total)`` that prints one line to stderr at most every ``every`` seconds
    (and always at the end)."""
    out = stream or sys.stderr
    t0 = time.perf_counter()
    last = [-np.inf]

    def report(done: int, total: int) -> None:
        now = time.perf_counter()
        if done < total and now - last[0] < every:
            return
        last[0] = now
        rate = done / max(now - t0, 1e-9)
        print(f"evaluated {done}/{total} particles ({100.0 * done / max(total, 1):.1f} %, "
              f"{rate:.3g} particles/s)", file=out, flush=True)

    return report


# ------------------------------------------------------------------------------------------
# the entry point
# ------------------------------------------------------------------------------------------
def evaluate_file(boundary: Boundary, particles_path: str | os.PathLike, out_path: str | os.PathLike, *,
                  chunk: int = CHUNK, client: Any = None, address: str | None = None, gradient: bool = True,
                  progress: bool | Progress = True, dataset: str | None = None, force: bool = False,
                  n_workers: int | None = None, memory_limit: str | int = "auto", threads: int = 1,
                  window: int | None = None) -> dict:
    """gamma (and its gradient) for every particle of a chunked HDF5 or zarr file, written block by block.

    ``boundary``: a :class:`~sphprep.runtime.boundary.Boundary` (``sphprep.boundary_for``), pose
    included. ``particles_path``: ``.h5``/``.hdf5`` (``dataset`` names the (N, 3) dataset when the
    file has several) or a zarr store. ``out_path``: ``.h5``/``.hdf5`` or ``.zarr`` (datasets
    ``gamma`` and ``gradient``, see the module docstring); an existing one is refused unless
    ``force``.

    Where it runs: on ``client`` (a ``distributed.Client``) when given; else on the dask scheduler at
    ``address`` (e.g. ``tcp://10.0.0.1:8786``); else on a new ``distributed.LocalCluster`` of
    ``n_workers`` processes (default: one per core) with one thread each and ``memory_limit`` per
    worker, closed at the end. ``threads``: numba threads per block (dask already runs one block
    per worker thread). ``chunk``: particles per block. ``window``: blocks in flight at once
    (default: twice the workers' threads, at least 2). ``progress``: True prints a line to stderr
    at most once a second, or a callable ``progress(done, total)`` called after every block.

    Returns a summary dict: ``count``, ``blocks``, ``gamma_min``, ``gamma_max``, ``seconds``,
    ``workers``, ``scheduler``, ``output``.
    """
    if not isinstance(boundary, Boundary):
        raise SphprepError(f"evaluate_file needs a sphprep Boundary (sphprep.boundary_for), got {type(boundary).__name__}")
    if int(chunk) < 1:
        raise SphprepError(f"chunk must be a positive number of particles, got {chunk}")
    chunk = int(chunk)
    out = check_writable(out_path, force)
    if not (is_zarr_path(out) or out.suffix.lower() in (".h5", ".hdf5")):
        raise SphprepError(f"out-of-core output must be .h5/.hdf5 or .zarr, not {out.suffix!r}")
    if Path(particles_path).resolve() == out.resolve():
        raise SphprepError("the output would overwrite the particle file it reads; choose another output path")
    da, distributed = _import_dask()
    source = open_positions(particles_path, dataset)
    n = int(source.shape[0])
    report = print_progress() if progress is True else (progress or None)

    own_cluster = None
    if client is None:
        if address is not None:
            try:
                client = distributed.Client(address, timeout="30s")
            except (OSError, TimeoutError) as exc:
                raise SphprepError(f"cannot connect to the dask scheduler at {address}: {exc}") from None
        else:
            own_cluster = distributed.LocalCluster(n_workers=n_workers or os.cpu_count() or 1, threads_per_worker=1,
                                                   memory_limit=memory_limit, processes=True,
                                                   dashboard_address=":0")  # a free port (None binds 8787)
            client = distributed.Client(own_cluster)
    try:
        return _run(client, da, distributed, boundary, source, n, out, chunk, gradient, threads, window, report)
    finally:
        if own_cluster is not None or address is not None:
            client.close()
        if own_cluster is not None:
            own_cluster.close()


def _run(client, da, distributed, boundary, source, n, out, chunk, gradient, threads, window, report) -> dict:
    t0 = time.perf_counter()
    worker = copy.copy(boundary)  # the pickled state (model arrays, pose), with its own thread count
    worker.threads = max(1, int(threads))
    ncol = 4 if gradient else 1
    x = da.from_array(source, chunks=(chunk, 3), lock=False, asarray=True, name=f"sphprep-positions-{id(source)}")
    starts = np.concatenate([[0], np.cumsum(x.chunks[0])]).astype(np.int64)
    nthreads = sum(client.nthreads().values())
    window = max(2, int(window) if window else 2 * nthreads)
    attrs = {"columns": ",".join(COLUMNS[:ncol]), "h": boundary.h, "kernel": boundary.kernel, "count": n}
    lo, hi = np.inf, -np.inf
    done = 0
    with _terminate_cleanly():
        writer = _Writer(out, n, chunk, gradient, attrs)
        futures: list = []
        try:
            remote = client.scatter(worker, broadcast=True, hash=False)
            y = x.map_blocks(evaluate_block, remote, gradient, chunks=(x.chunks[0], (ncol,)), dtype=np.float64,
                             meta=np.empty((0, ncol)))
            blocks = y.to_delayed().ravel()
            order = {}
            pending = distributed.as_completed()
            nxt = 0
            while nxt < len(blocks) and nxt < window:
                f = client.compute(blocks[nxt])
                order[f.key] = nxt
                pending.add(f)
                futures.append(f)
                nxt += 1
            for f in pending:
                i = order.pop(f.key)
                block = f.result()
                f.release()
                writer.write(int(starts[i]), block)
                if len(block):
                    lo, hi = min(lo, float(block[:, 0].min())), max(hi, float(block[:, 0].max()))
                done += len(block)
                if report is not None:
                    report(done, n)
                if nxt < len(blocks):
                    g = client.compute(blocks[nxt])
                    order[g.key] = nxt
                    pending.add(g)
                    futures.append(g)
                    nxt += 1
            if n == 0 and report is not None:
                report(0, 0)
            writer.commit()
        except BaseException:
            client.cancel([f for f in futures if not f.done()])
            writer.discard()
            raise
    return {"count": n, "blocks": int(len(starts) - 1), "gamma_min": lo if n else None, "gamma_max": hi if n else None,
            "seconds": time.perf_counter() - t0, "workers": len(client.nthreads()), "scheduler": client.scheduler.address,
            "output": str(out)}
