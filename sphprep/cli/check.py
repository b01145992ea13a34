"""``sphprep check``: the stress suite (sphprep.tools.check) and, with --solver, the stiff hydrostatic tank."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from sphprep.errors import SphprepError
from sphprep.tools import check
from sphprep.tools import hydrostatic_tank


@click.command("check")
@click.option("--h", "h", type=float, default=1.0, show_default=True, metavar="H",
              help="Support radius the cases are built for (geometry is in units of h; the scale cases "
                   "set their own h).")
@click.option("--kernel", type=click.Choice(["poly6", "cubic", "wendland"]), default="poly6", show_default=True)
@click.option("--tables", "scope", type=click.Choice(["both", "scene", "generic"]), default="both",
              show_default=True, help="Evaluate with tables baked per case scene, the shipped generic tables, or both.")
@click.option("--case", "patterns", multiple=True, metavar="GLOB",
              help="Run only cases whose name matches (repeatable), e.g. 'dihedral/*'.")
@click.option("--quick", is_flag=True, help="Run the small fast subset (the one the tests run).")
@click.option("--list", "list_only", is_flag=True, help="List the cases and exit.")
@click.option("--json", "as_json", is_flag=True, help="Print the rows as one JSON list on stdout.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Also write check.txt and check.json (rows with details) here; with --solver the tank's "
                   "report and plots too.")
@click.option("--solver", is_flag=True, help="Also run the stiff hydrostatic tank (sphprep.tools.hydrostatic_tank).")
@click.option("--no-suite", is_flag=True, help="Skip the stress suite (with --solver: only the tank).")
def command(h, kernel, scope, patterns, quick, list_only, as_json, out_dir, solver, no_suite):
    """Stress suite: corner cases evaluated with scene and generic tables against the exact reference.

    Each row says whether gamma stayed finite and in [0, 1], its max error, the continuity figure
    (largest change of gamma over one path step) and whether the gradient matches finite
    differences. Exit code 1 when any row fails.
    """
    if quick and patterns:
        raise SphprepError("give either --quick or --case, not both")
    pats = list(check.QUICK_CASES) if quick else (list(patterns) or None)
    if list_only:
        for c in check.build_cases(h, pats):
            click.echo(f"{c.name:<36s} {c.what}" + (f"  [{c.approximate}]" if c.approximate else ""))
        return
    scopes = check.SCOPES if scope == "both" else (scope,)
    out = Path(out_dir) if out_dir else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    ok = True
    if not no_suite:
        progress = None if as_json else (lambda label: click.echo(f"  running {label}", err=True))
        rows = check.run_suite(h, kernel, pats, scopes, progress)
        table = check.format_rows(rows)
        if as_json:
            click.echo(check.rows_json(rows))
        else:
            click.echo(table)
        if out is not None:
            (out / "check.txt").write_text(table + "\n")
            (out / "check.json").write_text(json.dumps([dict(r.as_json(), detail=r.detail) for r in rows],
                                                       indent=1, default=str))
        ok = all(r.passed for r in rows)
    if solver:
        tank = hydrostatic_tank
        report = tank.run_all(out_dir=out, echo=(lambda s: click.echo(s, err=as_json)))
        ok = ok and report["passed"]
    if not ok:
        sys.exit(1)
