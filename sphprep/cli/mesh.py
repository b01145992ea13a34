"""``sphprep mesh``: prepare a mesh file as a boundary scene and write it as HDF5."""
from __future__ import annotations

import json
from pathlib import Path

import click

from sphprep.cli import Progress
from sphprep.h5io import check_writable
from sphprep.prep.scene import prepare_mesh


@click.command("mesh")
@click.argument("mesh_file", metavar="IN", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False),
              help="Scene file to write [default: IN's name with suffix .scene.h5, in the current directory].")
@click.option("--fluid", type=click.Choice(["outside", "inside"]), default="outside", show_default=True,
              help="Where the fluid is: outside (an obstacle, normals outward) or inside (a container, normals inward).")
@click.option("--weld-tol", type=float, default=None, metavar="T",
              help="Merge vertices closer than T (world units) [default: 1e-7 x bounding-box diagonal].")
@click.option("--coplanar-tol", type=float, default=None, metavar="DEG",
              help="Largest angle between neighbouring faces of one facet, in degrees [default: 0.01].")
@click.option("--h", "h", type=float, default=None, metavar="H",
              help="Support radius: warn about thin walls, close features and small facets at this h.")
@click.option("--allow-open", is_flag=True, help="Keep going on an open mesh; boundary edges are recorded and warned about.")
@click.option("--no-union", is_flag=True,
              help="Refuse bodies that overlap or touch (naming them) instead of replacing them by their union.")
@click.option("--json", "as_json", is_flag=True, help="Print exactly one JSON object on stdout instead of the report.")
@click.option("--force", is_flag=True, help="Overwrite an existing output file.")
@click.option("--quiet", is_flag=True, help="No progress lines on stderr.")
def command(mesh_file, output, fluid, weld_tol, coplanar_tol, h, allow_open, no_union, as_json, force, quiet):
    """Weld, clean, validate and orient the mesh IN, find its facets, shared edges and shared vertices,
    and write the scene file (HDF5; `sphprep info FILE` lists what it holds, the format is
    docs/scene-format.md in the sphprep source repository).

    Bodies that overlap or touch are replaced by their union (--no-union refuses them).
    Refuses (exit 2) empty meshes, NaN coordinates, non-manifold edges or vertices,
    non-orientable and open surfaces (unless --allow-open), surfaces that fold back or
    cross themselves, and unreadable files.
    """
    out = Path(output) if output else Path.cwd() / (Path(mesh_file).stem + ".scene.h5")
    check_writable(out, force)  # refuse an existing file, a missing or read-only folder before any work
    progress = Progress("mesh", enabled=not quiet, step_gap=0.0)  # a few coarse steps: a line for each
    try:
        scene = prepare_mesh(mesh_file, fluid=fluid, weld_tol=weld_tol, coplanar_tol_deg=coplanar_tol, h=h,
                             allow_open=allow_open, union=not no_union, progress=progress)
    finally:
        progress.close()
    scene.save(out, force=force)
    if as_json:
        click.echo(json.dumps(scene.summary()))
    else:
        click.echo(scene.report())
        click.echo(f"wrote {out}")
