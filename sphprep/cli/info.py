"""``sphprep info``: describe any file sphprep writes (kind, schema version, provenance, contents):
scene and tables files, and the gamma files that ``sphprep eval -o`` writes (.npy, .csv, .h5)."""
from __future__ import annotations

from pathlib import Path

import click
import h5py
import numpy as np

from sphprep import tables_file
from sphprep.errors import SphprepError
from sphprep.h5io import file_kind
from sphprep.prep.scene import describe as describe_scene

#: the columns of an ``eval`` result with --gradient (without it: gamma alone)
EVAL_COLUMNS = ("gamma", "dgamma/dx", "dgamma/dy", "dgamma/dz")
EVAL_SUFFIXES = (".npy", ".csv", ".txt")


def _stats(name: str, col: np.ndarray) -> str:
    if col.size == 0:
        return f"  {name:<10s} (no rows)"
    return f"  {name:<10s} min {np.min(col):.6g}  max {np.max(col):.6g}  mean {np.mean(col):.6g}"


def describe_eval(path: Path) -> str:
    """What an ``eval`` output holds: rows, columns and their ranges (refuses other arrays)."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            table = np.load(path, allow_pickle=False, mmap_mode="r")
        elif suffix in (".csv", ".txt"):
            header = path.open().readline().strip()
            if not header.startswith("gamma"):
                raise SphprepError(f"{path} is not a `sphprep eval` result (its first line is not a gamma header)")
            table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
            if table.shape[1] == 1:
                table = table[:, 0]
        else:
            with h5py.File(path, "r") as f:
                gamma = f["gamma"][()]
                grad = f["gradient"][()] if "gradient" in f else None
            table = gamma if grad is None else np.column_stack([gamma, grad])
    except (OSError, ValueError, KeyError) as exc:
        raise SphprepError(f"cannot read {path} as a `sphprep eval` result: {exc}") from None
    table = np.asarray(table)
    if not np.issubdtype(table.dtype, np.floating) or table.ndim not in (1, 2) or \
            (table.ndim == 2 and table.shape[1] != 4):
        raise SphprepError(f"{path} is not a `sphprep eval` result: expected (N,) gamma or (N, 4) gamma and "
                           f"gradient, got {table.dtype} {table.shape}")
    cols = EVAL_COLUMNS if table.ndim == 2 else EVAL_COLUMNS[:1]
    table = table.reshape(len(table), -1)
    lines = [f"{path}: sphprep eval result, {len(table)} particles, columns {', '.join(cols)}"
             + (" (gradient in 1/length units of the scene)" if len(cols) == 4 else " (no --gradient)")]
    lines += [_stats(name, table[:, k]) for k, name in enumerate(cols)]
    if len(table):
        g = table[:, 0]
        lines.append(f"  {int(np.count_nonzero(g > 0))} particles with gamma > 0 (near or in the solid), "
                     f"{int(np.count_nonzero(g >= 1))} with gamma = 1")
    return "\n".join(lines)


def _is_eval_text(path: Path) -> bool:
    if path.suffix.lower() not in (".csv", ".txt") or path.is_dir():
        return False
    try:
        with path.open("rb") as fh:
            return fh.readline().startswith(b"gamma")
    except OSError:
        return False


def _is_eval_h5(path: Path) -> bool:
    try:
        if not h5py.is_hdf5(path):
            return False
        with h5py.File(path, "r") as f:
            return "sphprep_kind" not in f.attrs and isinstance(f.get("gamma"), h5py.Dataset)
    except Exception:  # noqa: BLE001 - anything unreadable goes to file_kind, which says why
        return False


@click.command("info")
@click.argument("path", metavar="FILE", type=click.Path(dir_okay=False, path_type=Path))
def command(path):
    """Describe a sphprep file: a scene or tables file (kind, schema version, provenance, what it
    holds) or a `sphprep eval` result (.npy, .csv or .h5: columns gamma, dgamma/dx, dgamma/dy, dgamma/dz)."""
    if path.exists() and (path.suffix.lower() == ".npy" or _is_eval_text(path) or _is_eval_h5(path)):
        click.echo(describe_eval(path))
        return
    kind, _ = file_kind(path)
    if kind == "scene":
        click.echo(describe_scene(path))
    elif kind == "tables":
        click.echo(tables_file.describe(path))
    else:
        raise SphprepError(f"{path} is a sphprep file of unknown kind {kind!r}; it was written by a newer or "
                           "foreign tool")
