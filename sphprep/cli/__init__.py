"""The ``sphprep`` command line: a click group whose subcommands live one per module here.

Every refusal is a :class:`sphprep.SphprepError`; :class:`SphprepGroup` turns it
(and plain I/O errors) into one line on stderr and exit code 2, never a traceback.
"""
from __future__ import annotations

import importlib
import sys

import click

from sphprep._version import __version__
from sphprep.errors import SphprepError

#: subcommand name -> module (inside sphprep.cli) defining a click command called ``command``
SUBCOMMANDS = {
    "mesh": "mesh",
    "info": "info",
    "tables": "tables",
    "eval": "evaluate",
    "bench": "bench",
    "check": "check",
}


def fail(message: str) -> None:
    """Print the one-line error and exit 2."""
    click.echo(f"sphprep: error: {message}", err=True)
    sys.exit(2)


class SphprepGroup(click.Group):
    """Loads subcommands lazily (fast start-up) and converts refusals into one-line errors."""

    def list_commands(self, ctx):
        return list(SUBCOMMANDS)

    def get_command(self, ctx, name):
        return self._load(name)

    @staticmethod
    def _load(name):
        mod = SUBCOMMANDS.get(name)
        if mod is None:
            return None
        return importlib.import_module(f"{__name__}.{mod}").command

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except SphprepError as exc:
            fail(str(exc))
        except (OSError, MemoryError) as exc:
            fail(f"{exc.__class__.__name__}: {exc}")


@click.group(cls=SphprepGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="sphprep")
def main():
    """Prepare triangle meshes as SPH boundaries (Fujisawa & Miura 2015) and evaluate gamma."""


if __name__ == "__main__":  # pragma: no cover
    main()
