"""``sphprep bench``: error against run time of every boundary method, on standard scenes or the user's meshes."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from sphprep.errors import SphprepError
from sphprep.tools import bench, scenes


@click.command("bench")
@click.argument("meshes", nargs=-1, type=click.Path(dir_okay=False))
@click.option("--scenes", "scene_names", default=None, metavar="NAMES",
              help="'standard' (the built-in set) or comma-separated names from it "
                   "[default: standard when no MESH is given].")
@click.option("--h", "h", type=float, default=None, metavar="H",
              help="Support radius [default: 1 for the standard scenes (built in units of h); "
                   "a user mesh's bounding-box diagonal / 25].")
@click.option("--kernel", type=click.Choice(["poly6", "cubic", "wendland"]), default="poly6", show_default=True)
@click.option("--particles", type=int, default=None, metavar="N",
              help="Band particles per scene (plus points on faces, edges, vertices) [default: 10000; 2000 with --quick].")
@click.option("--fluid", type=click.Choice(["outside", "inside"]), default="outside", show_default=True,
              help="Fluid side of the MESH files.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="bench-results", show_default=True,
              help="Folder for results.csv, results.json, notes.txt (and the plot, unless --plot is given).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Where to write the error-vs-time PNG [default: OUT/error_vs_time.png].")
@click.option("--repeats", type=int, default=None, metavar="R",
              help="Timed runs per method (the median is reported) [default: 3].")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the particle sampler.")
@click.option("--quick", is_flag=True, help="Smoke test: three small scenes, few particles and settings (under a minute).")
@click.option("--json", "as_json", is_flag=True, help="Print the result rows as one JSON list instead of the table.")
def command(meshes, scene_names, h, kernel, particles, fluid, out_dir, plot_path, repeats, seed, quick, as_json):
    """Compare sphprep's tables with the exact reference, Algorithm 1 on exact blocks, planes only,
    boundary particles (lattice and Akinci) and grid maps: max / p99 / RMS error against the exact
    reference, time per million particles, set-up time, memory and the continuity figure, for
    every scene x method x setting (docs/bench.md).  Progress and notes go to stderr."""
    if particles is not None and particles < 1:
        raise SphprepError(f"--particles must be positive, got {particles}")
    if repeats is not None and repeats < 1:
        raise SphprepError(f"--repeats must be positive, got {repeats}")
    if h is not None and not h > 0:
        raise SphprepError(f"--h must be a positive support radius, got {h}")
    specs, notes = [], []
    if scene_names is None and not meshes:
        scene_names = "standard"
    if scene_names is not None:
        if scene_names == "standard":
            names = scenes.QUICK_NAMES if quick else scenes.STANDARD_NAMES
        else:
            names = [n.strip() for n in scene_names.split(",") if n.strip()]
            unknown = [n for n in names if n not in scenes.STANDARD_NAMES]
            if unknown:
                raise SphprepError(f"unknown scene(s) {', '.join(unknown)}; choose from standard or "
                                   f"{', '.join(scenes.STANDARD_NAMES)}")
        s, n = scenes.standard_scenes(h if h is not None else 1.0, names)
        specs += s
        notes += n
    for path in meshes:
        specs.append(scenes.user_scene(path, fluid=fluid, h=h))

    def say(msg):
        click.echo(msg, err=True)

    for n in notes:
        say(n)
    rows, run_notes = bench.run_bench(
        specs, h=h if h is not None else 1.0, kernel=kernel,
        n_particles=particles or (2000 if quick else 10000), repeats=repeats or 3,
        n_paths=8 if quick else 16, seed=seed, quick=quick, progress=say)
    notes += run_notes
    if not rows:
        raise SphprepError("no method produced a result; see the notes above")
    paths = bench.write_results(rows, out_dir, notes)
    try:
        paths["plot"] = bench.plot_error_vs_time(rows, Path(plot_path) if plot_path else Path(out_dir) / "error_vs_time.png")
    except SphprepError as exc:
        say(f"note: error_vs_time.png not written: {exc}")
    if as_json:
        click.echo(json.dumps([{k: bench._json_value(r.get(k)) for k in bench.ROW_KEYS + bench.EXTRA_KEYS}
                               for r in rows]))
    else:
        click.echo(bench.markdown_table(rows))
        if notes:
            click.echo("\nNotes:\n" + "\n".join(f"- {n}" for n in notes))
    say("wrote " + ", ".join(str(p) for p in paths.values()))
    sys.stdout.flush()
