"""``sphprep info``: describe any file sphprep writes (kind, schema version, provenance, contents)."""
from __future__ import annotations

import importlib

import click

from ..errors import SphprepError
from ..h5io import file_kind


@click.command("info")
@click.argument("path", metavar="FILE.h5", type=click.Path(dir_okay=False))
def command(path):
    """Describe a sphprep file: its kind, schema version, provenance and what it holds."""
    kind, _ = file_kind(path)
    if kind == "scene":
        from ..scene import describe

        click.echo(describe(path))
    elif kind == "tables":
        try:
            tables = importlib.import_module("sphprep.tables")
        except ModuleNotFoundError as exc:
            if exc.name != "sphprep.tables":
                raise
            tables = None
        if tables is None or not hasattr(tables, "describe"):
            raise SphprepError(f"{path} is a tables file; this sphprep build cannot describe tables yet")
        click.echo(tables.describe(path))
    else:
        raise SphprepError(f"{path} is a sphprep file of unknown kind {kind!r}; it was written by a newer or "
                           "foreign tool")
