"""The ``spf2`` command line: one sub-command per stage, plus artifact inspection and the flow.

Bad input never prints a traceback: every ``InputError``, ``ArtifactError``, pydantic
``ValidationError`` or missing file raised by any command (also one added later) becomes one line
``error: ...`` on stderr and exit code 2, handled once here in :class:`OneLineErrors`. ``--debug``
(or ``SPF2_DEBUG=1``) re-raises it with the traceback.

Ctrl-C prints one line ``interrupted`` (exit code 130) and SIGTERM one line ``terminated`` (exit
code 143), after the command has unwound: its child processes (torchrun and the training workers,
Dask workers, a temporary Prefect server) are stopped (:mod:`stages.core.processes`).
"""

from __future__ import annotations

import logging
import os
import signal
import sys
from typing import Any

import click
import typer
from pydantic import ValidationError
from typer.core import TyperGroup

from flows.commands import (
    artifacts,
    baseline,
    detect,
    evaluate_detections,
    evaluate_scans,
    evaluate_tracking,
    evaluate_trajectories,
    exchange,
    forecast,
    graph,
    ingest,
    presets,
    reproduce,
    simulate,
    track,
    train,
)
from flows.version import version_line
from stages.core.errors import ArtifactError, InputError
from stages.core.processes import EXIT_TERMINATED, Terminated, raise_on_sigterm

USER_ERRORS = (InputError, ArtifactError, ValidationError, FileNotFoundError, NotADirectoryError, IsADirectoryError)
"""Errors caused by what the user gave (files, options, store contents), shown as one line."""
EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130
DEBUG_ENV = "SPF2_DEBUG"


def _option_names(command: click.Command) -> set[str]:
    """Every long option name (``--num-recalls``) of ``command`` and its sub-commands."""
    names = {opt for param in command.params for opt in param.opts if opt.startswith("--")}
    for sub in getattr(command, "commands", {}).values():
        names |= _option_names(sub)
    return names


def _validation_line(exc: ValidationError, options: set[str]) -> str:
    """``invalid Model: field (--field): what is wrong (got value)`` for every failing field."""
    parts = []
    for err in exc.errors():
        field = ".".join(str(part) for part in err["loc"]) or "value"
        flag = f"--{str(err['loc'][0]).replace('_', '-')}" if err["loc"] else ""
        where = f"{field} ({flag})" if flag in options else field
        got = repr(err.get("input"))
        parts.append(f"{where}: {err['msg']} (got {got[:60]})")
    return f"invalid {exc.title}: " + "; ".join(parts)


def error_line(exc: BaseException, options: set[str] = frozenset()) -> str:
    """The one-line message shown for a user error (no newline inside)."""
    if isinstance(exc, ValidationError):
        text = _validation_line(exc, options)
    elif isinstance(exc, OSError) and exc.filename:
        text = f"{exc.filename}: {exc.strerror or exc}"
    else:
        text = str(exc)
    return "error: " + " ".join(text.split())


class OneLineErrors(TyperGroup):
    """The root command group: turns user errors of any sub-command into one line and exit code 2."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except USER_ERRORS as exc:
            if ctx.params.get("debug") or os.environ.get(DEBUG_ENV, "") not in ("", "0"):
                raise
            click.echo(error_line(exc, _option_names(self)), err=True)
            sys.stderr.flush()
            raise typer.Exit(EXIT_USER_ERROR) from None
        except KeyboardInterrupt:
            _stop_quietly("interrupted", EXIT_INTERRUPTED)
        except Terminated:
            _stop_quietly("terminated", EXIT_TERMINATED)


def _stop_quietly(line: str, code: int) -> None:
    """Print `line` on stderr and exit with `code`, ignoring a second Ctrl-C or SIGTERM meanwhile."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    click.echo(line, err=True)
    sys.stderr.flush()
    raise typer.Exit(code) from None


app = typer.Typer(
    cls=OneLineErrors,
    help="SPF2: LiDAR point cloud forecasting and forecast-then-detect trajectories.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
evaluate_app = typer.Typer(help="Score forecasts: scans (CD, EMD), trajectories (AADE, AFDE) and tracks (MOTA, sAMOTA).", no_args_is_help=True)

for module in (artifacts, simulate, ingest, train, forecast, baseline, detect, track, exchange, reproduce, graph,
               presets):
    module.register(app)
for module in (evaluate_scans, evaluate_trajectories, evaluate_tracking, evaluate_detections):
    module.register(evaluate_app)
app.add_typer(evaluate_app, name="evaluate")


def _print_version(value: bool) -> None:
    """``--version``: print the installed package's version (and the git commit of a checkout), then exit."""
    if value:
        typer.echo(version_line())
        raise typer.Exit()


@app.callback()
def main(
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log at INFO level."),
    debug: bool = typer.Option(False, "--debug", help=f"Show the traceback of an error (also {DEBUG_ENV}=1)."),
    version: bool = typer.Option(False, "--version", is_eager=True, callback=_print_version,
                                 help="Print the version (and git commit) and exit."),
) -> None:
    """Log warnings (or everything with -v) to stderr; bad input is one line on stderr and exit code 2."""
    raise_on_sigterm()
    _dask_log_level(verbose)
    handler = logging.StreamHandler()
    handler.setFormatter(RunLineFormatter())
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, handlers=[handler])


class RunLineFormatter(logging.Formatter):
    """``LEVEL logger: message``, with the Prefect task or flow run a record comes from after the logger's name
    (``INFO prefect.task_runs train[tiny-ego on dataset 1a2b3c4d]: Finished in state Completed()``): Prefect's own
    records name their run only in its UI otherwise."""

    def __init__(self) -> None:
        super().__init__("%(levelname)s %(name)s%(run)s: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        run = getattr(record, "task_run_name", None) or getattr(record, "flow_run_name", None)
        record.run = f" {run}" if run else ""
        return super().format(record)


def _dask_log_level(verbose: bool) -> None:
    """Let Dask log at the level this command logs at (its own default is INFO, ~40 lines a cluster).

    Dask reads its logging config from the environment when it is first imported, which is after this
    (stages import it lazily); worker processes inherit it. A level the user set is kept.
    """
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "info" if verbose else "warning")


if __name__ == "__main__":
    app()
