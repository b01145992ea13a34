"""``sphprep info``: describe any file sphprep writes (kind, schema version, provenance, contents)."""
from __future__ import annotations

import click

from sphprep import tables_file
from sphprep.errors import SphprepError
from sphprep.h5io import file_kind
from sphprep.prep.scene import describe as describe_scene


@click.command("info")
@click.argument("path", metavar="FILE.h5", type=click.Path(dir_okay=False))
def command(path):
    """Describe a sphprep file: its kind, schema version, provenance and what it holds."""
    kind, _ = file_kind(path)
    if kind == "scene":
        click.echo(describe_scene(path))
    elif kind == "tables":
        click.echo(tables_file.describe(path))
    else:
        raise SphprepError(f"{path} is a sphprep file of unknown kind {kind!r}; it was written by a newer or "
                           "foreign tool")
