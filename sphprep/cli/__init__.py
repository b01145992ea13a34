"""The ``sphprep`` command line: a click group whose subcommands live one per module here.

Every refusal is a :class:`sphprep.SphprepError`; :class:`SphprepGroup` turns it
(and plain I/O errors) into one line on stderr and exit code 2, never a traceback.
"""
from __future__ import annotations

import datetime as _dt
import importlib
import sys
import time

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


class Progress:
    """Progress of long work on stderr: a one-line bar on a terminal, timestamped log lines otherwise
    (pipes, CI logs, ``--json``), shown once the work has run for ``delay`` seconds; a log line when
    a new step starts (at most one per ``step_gap`` seconds) and every ``every`` seconds within a step. A step whose projected duration
    exceeds ``warn_after`` seconds says how long it will take. Call it as ``progress(label, done, total)``.
    """

    def __init__(self, command: str, enabled: bool = True, delay: float = 2.0, every: float = 10.0,
                 warn_after: float = 60.0, stream=None, step_gap: float = 1.0):
        self.stream = stream if stream is not None else sys.stderr
        self.command = command
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.delay, self.every, self.warn_after, self.step_gap = delay, every, warn_after, step_gap
        self.start = time.monotonic()
        self.drawn = False
        self._last = -1e9
        self._label = None
        self._label_start = self.start
        self._warned: set = set()

    def log(self, message: str) -> None:
        """One timestamped line (closing an open bar first)."""
        if not self.enabled:
            return
        self.close()
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        self.stream.write(f"{stamp} sphprep {self.command}: {message}\n")
        self.stream.flush()

    def __call__(self, label: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        new_step = label != self._label
        if new_step:
            self._label, self._label_start = label, now
        elapsed = now - self.start
        step_elapsed = now - self._label_start
        if 0 < done < total and step_elapsed > 1.0 and label not in self._warned:
            projected = step_elapsed / done * total
            if projected > self.warn_after:
                self._warned.add(label)
                self.log(f"{label}: this step will take about {_duration(projected)} "
                         f"({_duration(projected - step_elapsed)} left)")
        if elapsed < self.delay:
            return
        frac = done / total if total else 1.0
        if self.tty:
            if now - self._last < 0.1 and done < total:
                return
            self._last = now
            width = 30
            bar = "#" * int(round(frac * width))
            self.stream.write(f"\r{label[:38]:<38s} [{bar:<{width}s}] {100 * frac:5.1f}%  {elapsed:6.1f}s")
            self.stream.flush()
            self.drawn = True
        elif (new_step and now - self._last >= self.step_gap) or now - self._last >= self.every:
            self._last = now
            self.log(f"{label}: {done}/{total} ({100 * frac:.0f}%), {elapsed:.1f} s elapsed")

    def close(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
            self.drawn = False


def _duration(seconds: float) -> str:
    return f"{seconds / 60:.1f} min" if seconds >= 90 else f"{seconds:.0f} s"


#: click 8.2 and later raise this usage error for a group called without a command
_NO_ARGS_IS_HELP = getattr(click.exceptions, "NoArgsIsHelpError", ())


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

    def main(self, args=None, prog_name=None, **extra):
        """click's main, with its usage errors (a missing argument, an unknown option, a value of the
        wrong type) on one line as well, saying where the help is; exit status 2, as click's."""
        extra.pop("standalone_mode", None)
        try:
            code = super().main(args, prog_name, standalone_mode=False, **extra)
        except _NO_ARGS_IS_HELP as exc:  # bare ``sphprep``: the help, as click shows it
            exc.show()
            sys.exit(exc.exit_code)
        except click.UsageError as exc:
            where = exc.ctx.command_path if exc.ctx is not None else "sphprep"
            fail(f"{exc.format_message()} (see '{where} --help')")
        except click.ClickException as exc:
            fail(exc.format_message())
        except click.Abort:
            click.echo("sphprep: aborted", err=True)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)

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
