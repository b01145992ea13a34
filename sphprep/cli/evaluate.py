"""``sphprep eval``: gamma (and its gradient) for a file of particle positions."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import click
import h5py
import numpy as np

from sphprep.cli import Progress
from sphprep.errors import SphprepError
from sphprep.exact import reference
from sphprep.facade import boundary_for
from sphprep.h5io import check_writable
from sphprep.prep.scene import load_scene
from sphprep.runtime.algorithm import FAR
from sphprep.runtime.boundary import path_shares
from sphprep.runtime.model import MAX_TABLE_ERROR, checked_max_table_error
from sphprep.tables_file import load_tables
from sphprep.tools import outofcore


def read_particles(path: str, dataset: str | None) -> np.ndarray:
    """(N, 3) positions from .npy, .csv/.txt (x y z per line, comma or blank separated) or .h5."""
    p = Path(path)
    if not p.exists():
        raise SphprepError(f"particle file {p} does not exist")
    suffix = p.suffix.lower()
    try:
        if suffix == ".npy":
            x = np.load(p, allow_pickle=False)
        elif suffix in (".csv", ".txt", ".xyz"):
            text = p.read_text()
            delim = "," if "," in text.split("\n", 1)[0] else None
            x = np.loadtxt(p, delimiter=delim, ndmin=2, comments="#")
        elif suffix in (".h5", ".hdf5"):
            if not h5py.is_hdf5(p):
                raise SphprepError(f"{p} is not an HDF5 file")
            with h5py.File(p, "r") as f:
                names = [k for k in f if isinstance(f[k], h5py.Dataset)]
                name = dataset or (names[0] if len(names) == 1 else None)
                if name is None or name not in f:
                    raise SphprepError(f"{p}: name the particle dataset with --dataset (found: {', '.join(names) or 'none'})")
                x = f[name][()]
        else:
            raise SphprepError(f"unsupported particle file type {suffix!r}; use .npy, .csv, .txt or .h5")
    except (ValueError, OSError) as exc:
        raise SphprepError(f"cannot read particles from {p}: {exc}") from None
    x = np.asarray(x)
    if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)) or x.dtype == np.bool_:
        raise SphprepError(f"{p}: particle positions must be real numbers (float32 or float64), got dtype {x.dtype}")
    if x.ndim != 2 or x.shape[1] != 3:
        raise SphprepError(f"{p}: expected an (N, 3) array of positions, got shape {x.shape}")
    return x


def write_result(path: Path, gamma: np.ndarray, gradient: np.ndarray | None, force: bool) -> None:
    """gamma (and gradient) to .npy ((N,) or (N, 4): gamma, dgamma/dx, dgamma/dy, dgamma/dz),
    .csv (with a header) or .h5 (datasets gamma, gradient); written atomically."""
    check_writable(path, force)
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".csv", ".txt", ".h5", ".hdf5"):
        raise SphprepError(f"unsupported output type {suffix!r}; use .npy, .csv or .h5")
    table = gamma if gradient is None else np.column_stack([gamma, gradient])
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp{suffix}")
    try:
        if suffix == ".npy":
            np.save(tmp, table)
        elif suffix in (".csv", ".txt"):
            header = "gamma" if gradient is None else "gamma,dgamma_dx,dgamma_dy,dgamma_dz"
            np.savetxt(tmp, table.reshape(len(gamma), -1), delimiter=",", header=header, comments="", fmt="%.17g")
        else:
            with h5py.File(tmp, "w") as f:
                f["gamma"] = gamma
                if gradient is not None:
                    f["gradient"] = gradient
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@click.command("eval")
@click.argument("scene_file", metavar="SCENE.h5", type=click.Path(dir_okay=False))
@click.argument("particles", metavar="PARTICLES", type=click.Path(dir_okay=False))
@click.option("--tables", "tables_file", type=click.Path(dir_okay=False), default=None,
              help="Tables file [default: the shipped generic tables for the scene's h].")
@click.option("--h", "h", type=float, default=None, help="Support radius, when the scene was prepared without --h.")
@click.option("--kernel", default=None, help="Kernel of the default tables [default: poly6].")
@click.option("--dataset", default=None, help="Dataset holding the positions in an .h5 particle file.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
              help="Write gamma (and the gradient) to .npy, .csv or .h5.")
@click.option("--gradient", is_flag=True, help="Also compute d gamma / d x.")
@click.option("--reference", "compare", is_flag=True,
              help="Also evaluate the exact per-triangle reference and print the error.")
@click.option("--max-table-error", "max_table_error", type=float, default=MAX_TABLE_ERROR, show_default=True,
              help="Vertex tables that record a larger max error are not used: the particles near those "
                   "vertices take the exact path (0: use none).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON summary object on stdout.")
@click.option("--force", is_flag=True, help="Overwrite an existing output file.")
@click.option("--out-of-core", "out_of_core", is_flag=True,
              help="Particle files larger than memory: read a chunked .h5 or zarr file block by block on a dask "
                   "cluster and write -o (.h5 or .zarr) block by block (needs pip install 'sphprep[dask]').")
@click.option("--chunk", type=int, default=None, metavar="N",
              help=f"Particles per block with --out-of-core [default: {outofcore.CHUNK}].")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="With --out-of-core: the dask scheduler to run on (e.g. tcp://host:8786) [default: a local "
                   "cluster of one worker process per core].")
@click.option("--workers", type=int, default=None, metavar="N",
              help="With --out-of-core and no --scheduler: worker processes of the local cluster [default: one per core].")
def command(scene_file, particles, tables_file, h, kernel, dataset, output, gradient, compare, max_table_error,
            as_json, force, out_of_core, chunk, scheduler, workers):
    """Evaluate gamma (fluid fraction of each particle's kernel support): Algorithm 1 on the tables,
    or the exact per-triangle integral where the tables cannot serve a particle."""
    checked_max_table_error(max_table_error, "--max-table-error")
    if out_of_core or chunk is not None or scheduler is not None or workers is not None:
        return _out_of_core(scene_file, particles, tables_file, h, kernel, dataset, output, gradient, compare,
                            max_table_error, as_json, force, out_of_core, chunk, scheduler, workers)
    if output:
        check_writable(output, force)
    scene = load_scene(scene_file)
    tables = load_tables(tables_file) if tables_file else None
    x = read_particles(particles, dataset)
    boundary = boundary_for(scene, tables, h=h, kernel=kernel, max_table_error=max_table_error)
    progress = Progress("eval")
    # the first call compiles the runtime (numba; cached on disk afterwards): timed on its own
    t0 = time.perf_counter()
    boundary.evaluate(x[:1], gradient=gradient, diagnostics=True)
    warmup = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = boundary.evaluate(x, gradient=gradient, diagnostics=True,
                               progress=lambda done, total: progress("particles", done, total))
    progress.close()
    seconds = time.perf_counter() - t0
    diag = result.diagnostics
    summary = {
        "count": int(len(x)),
        "gamma_min": float(result.gamma.min()) if len(x) else None,
        "gamma_max": float(result.gamma.max()) if len(x) else None,
        # the exact path counts no planes: a particle is near when it did not take the far path
        "near_boundary": int(np.count_nonzero(diag["path"] != FAR)),
        "inside_solid": int(np.count_nonzero(diag["inside"])),
        "paths": path_shares(diag["path"]),
        "seconds": seconds,
        "first_call_seconds": warmup,
        "h": boundary.h,
        "kernel": boundary.kernel,
        "vertices_without_table": boundary.vertices_without_table,
        "facets_exact": boundary.facets_exact,
    }
    if compare:
        t1 = time.perf_counter()
        exact = reference.gamma(scene, x, boundary.h, boundary.kernel)
        err = np.abs(result.gamma - exact)
        summary.update({"reference_seconds": time.perf_counter() - t1,
                        "max_error": float(err.max()) if len(x) else 0.0,
                        "rms_error": float(np.sqrt(np.mean(err**2))) if len(x) else 0.0,
                        "p99_error": float(np.quantile(err, 0.99)) if len(x) else 0.0})
    if output:
        write_result(Path(output), result.gamma, result.gradient, force)
    if as_json:
        click.echo(json.dumps(summary))
        return
    span = (f"gamma in [{summary['gamma_min']:.6g}, {summary['gamma_max']:.6g}]" if len(x) else "no particles")
    click.echo(f"{summary['count']} particles, h = {summary['h']:g} ({summary['kernel']}): {span}, "
               f"{summary['near_boundary']} near a boundary, {summary['inside_solid']} inside the solid, "
               f"{seconds:.3f} s ({len(x) / max(seconds, 1e-12):.3g} particles/s; the first call, which "
               f"compiles the runtime when its cache is cold, took {warmup:.2f} s)")
    click.echo("paths: " + ", ".join(f"{name} {100 * share:.1f}%" for name, share in summary["paths"].items())
               + f" ({summary['vertices_without_table']} vertices without a table, "
               f"{summary['facets_exact']} non-planar facets)")
    if compare:
        click.echo(f"error against the exact reference: max {summary['max_error']:.3g}, "
                   f"p99 {summary['p99_error']:.3g}, RMS {summary['rms_error']:.3g} "
                   f"(reference took {summary['reference_seconds']:.3f} s)")
    if output:
        click.echo(f"wrote {output}")


def _out_of_core(scene_file, particles, tables_file, h, kernel, dataset, output, gradient, compare, max_table_error,
                 as_json, force, out_of_core, chunk, scheduler, workers):
    """``sphprep eval --out-of-core``: :func:`sphprep.tools.outofcore.evaluate_file` on a dask cluster."""
    if not out_of_core:
        raise SphprepError("--chunk, --scheduler and --workers need --out-of-core")
    if not output:
        raise SphprepError("--out-of-core writes its result block by block: name the output with -o OUT.h5 or -o OUT.zarr")
    if compare:
        raise SphprepError("--reference needs every particle in memory; drop --out-of-core, or drop --reference")
    if chunk is not None and chunk < 1:
        raise SphprepError(f"--chunk must be a positive number of particles, got {chunk}")
    if workers is not None and (workers < 1 or scheduler is not None):
        raise SphprepError("--workers takes a positive number, and only without --scheduler")
    check_writable(output, force)
    outofcore.open_positions(particles, dataset)  # refuse an unreadable particle file before starting a cluster
    scene = load_scene(scene_file)
    tables = load_tables(tables_file) if tables_file else None
    boundary = boundary_for(scene, tables, h=h, kernel=kernel, max_table_error=max_table_error)
    summary = outofcore.evaluate_file(boundary, particles, output, chunk=chunk or outofcore.CHUNK, address=scheduler,
                                      gradient=gradient, progress=True, dataset=dataset, force=force,
                                      n_workers=workers)
    summary.update({"h": boundary.h, "kernel": boundary.kernel})
    if as_json:
        click.echo(json.dumps(summary))
        return
    span = (f"gamma in [{summary['gamma_min']:.6g}, {summary['gamma_max']:.6g}]" if summary["count"] else "no particles")
    click.echo(f"{summary['count']} particles, h = {summary['h']:g} ({summary['kernel']}): {span}, {summary['blocks']} blocks on "
               f"{summary['workers']} workers, {summary['seconds']:.3f} s "
               f"({summary['count'] / max(summary['seconds'], 1e-12):.3g} particles/s)")
    click.echo(f"wrote {output}")
