"""``sphprep tables``: bake the plane, edge and vertex tables (generic, or what one scene needs) into HDF5."""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import click

from sphprep.errors import SphprepError
from sphprep.bake import CROWDED_VERTEX, DEFAULT_VALIDATION, MAX_VERTEX_SHAPES, bake_tables
from sphprep.cli import Progress
from sphprep.h5io import check_writable


class ProgressBar(Progress):
    """The bake's progress (sphprep.cli.Progress): a bar on a terminal, log lines otherwise."""

    def __init__(self, enabled: bool = True, delay: float = 2.0, stream=None):
        super().__init__("tables", enabled=enabled, delay=delay, stream=stream)


def _finite(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def report(tables, output: Path | None, seconds: float) -> dict:
    """The JSON report of one bake (the schema of the issue, plus a few extras)."""
    rows = []
    for r in tables.table_list():
        row = {k: (_finite(v) if isinstance(v, float) else v) for k, v in r.items()}
        rows.append(row)
    out = {
        "kernel": tables.kernel,
        "h": float(tables.h),
        "scope": tables.scope,
        "storage": tables.storage_dtype,
        "tol": tables.tol,
        "tables": rows,
        "total_bytes": int(tables.file_bytes if tables.file_bytes is not None else tables.memory_bytes),
        "memory_bytes": int(tables.memory_bytes),
        "left_out": list(tables.left_out),
        "seconds": round(float(seconds), 3),
        "output": None if output is None else str(output),
    }
    if tables.scope == "scene":
        sc = tables.info.get("scene", {})
        out["scene"] = {
            "edge_betas_deg": [float(b) for b in sc.get("edge_betas_deg", [])],
            "vertex_shapes": int(sc.get("vertex_shapes", 0)),
            "vertex_shapes_tabulated": int(sc.get("vertex_shapes_tabulated", 0)),
            "vertices_left_out": int(sc.get("vertices_left_out", 0)),
            "vertices_octant": int(sc.get("vertices_octant", 0)),
            "vertices_over_shape_cap": int(sc.get("vertices_over_shape_cap", 0)),
            **{k: _finite(sc[k]) for k in ("beta_tol", "shape_tol", "grouping_budget", "max_beta_offset",
                                           "grouping_error_bound") if k in sc},
            "fingerprint": tables.scene_fingerprint,
            "sha256": tables.scene_sha256,
        }
    return out


@click.command("tables")
@click.option("--h", "h", type=float, required=True, help="Support radius h the tables are made for (recorded; "
              "tables are stored in units of h).")
@click.option("--kernel", type=click.Choice(["poly6", "cubic", "wendland"]), default="poly6", show_default=True)
@click.option("--scene", "scene_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Scene file (from `sphprep mesh`): bake only what this scene needs.")
@click.option("--tol", type=float, default=None, help="Grow resolutions until every table's max error meets TOL; "
              "with --scene also leave out vertex shapes whose residual stays below TOL.")
@click.option("--resolution", multiple=True, metavar="SPEC",
              help="Grid intervals: N (all) or key=N, keys plane, edge (NBETAxNAB), octant, slice, vertex; repeatable.")
@click.option("--storage", type=click.Choice(["float64", "float32"]), default="float64", show_default=True,
              help="On-disk dtype of the B-spline coefficients; validation sees the stored precision.")
@click.option("--validation", type=int, default=None, help="Random off-grid validation points per table.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the validation points.")
@click.option("--beta-tol", type=float, default=None,
              help="With --scene: every edge uses a slice whose beta is within this (radians) of its own "
                   "[default: derived from the error budget, 0.5 x (TOL or 1e-6) / max|dS1/du|; reported].")
@click.option("--shape-tol", type=float, default=None,
              help="With --scene: vertices whose cones (rays and normals in their own frame) agree within this "
                   "share one table [default: derived from the error budget like --beta-tol; reported].")
@click.option("--crowded-vertex", type=float, default=CROWDED_VERTEX, show_default=True, metavar="D",
              help="With --scene: vertices closer than D h to another shared vertex (curved or finely tessellated "
                   "regions) get no table and their particles take the exact path; 0 bakes a table for every shape.")
@click.option("--max-vertex-shapes", type=click.IntRange(min=0), default=MAX_VERTEX_SHAPES, show_default=True,
              metavar="N", help="With --scene: at most N vertex shape tables, for the shapes with the most vertices; "
                                "the other shapes' particles take the exact path.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Output file (default tables-KERNEL.h5, or SCENE-tables.h5 with --scene).")
@click.option("--json", "as_json", is_flag=True, help="Print exactly one JSON object on stdout.")
@click.option("--force", is_flag=True, help="Overwrite an existing output file.")
@click.option("--quiet", is_flag=True, help="No progress (a bar on a terminal, timestamped log lines on stderr otherwise).")
def command(h, kernel, scene_path, tol, resolution, storage, validation, seed, beta_tol, shape_tol,
            crowded_vertex, max_vertex_shapes, output, as_json, force, quiet):
    """Bake the plane, edge and vertex tables into HDF5 and report their measured errors.

    Without --scene: generic tables valid for any geometry (plane S1, edge S2 over
    beta, the octant table for orthogonal box corners and saddles). With --scene:
    one exact edge slice per distinct beta and one |cone| table per distinct vertex
    shape, nothing the scene does not use.
    """
    if output is None:
        output = Path(f"{scene_path.stem}-tables.h5") if scene_path is not None else Path(f"tables-{kernel}.h5")
    check_writable(output, force)  # refuse before a long bake
    if scene_path is not None and not scene_path.exists():
        raise SphprepError(f"scene file {scene_path} does not exist; create it with `sphprep mesh`")
    bar = ProgressBar(enabled=not quiet)
    t0 = time.perf_counter()
    try:
        tables = bake_tables(h, kernel=kernel, scene=scene_path, tol=tol, resolution=list(resolution) or None,
                             storage=storage,
                             validation=DEFAULT_VALIDATION if validation is None else validation, seed=seed,
                             beta_tol=beta_tol, shape_tol=shape_tol, progress=bar, crowded_vertex=crowded_vertex,
                             max_vertex_shapes=max_vertex_shapes)
    finally:
        bar.close()
    tables.save(output, force=force)
    seconds = time.perf_counter() - t0
    if as_json:
        click.echo(json.dumps(report(tables, output, seconds)))
        return
    tables.path = str(output)
    click.echo(tables.describe())
    click.echo(f"baked in {seconds:.1f} s")
