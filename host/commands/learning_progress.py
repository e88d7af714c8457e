"""What `learn` and `experiment` show while they run (`Bar`) and say when Ctrl-C stops them (`interrupted`)."""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path
from typing import NoReturn

import click
from click.core import ParameterSource


class Bar:
    """Progress on stderr: evaluations done, best fitness so far, evaluations per second of the ones this
    command evaluated (`already` were stored before it started and are replayed). A bar on a terminal;
    elsewhere (a log, a batch job) a line at every tenth of the run."""

    def __init__(self, total: int, label: str, already: int = 0) -> None:
        self.started, self.total, self.label, self.already = time.monotonic(), total, label, already
        self.best = float("-inf")
        self.lines = not sys.stderr.isatty()
        self.tenths = 0  # tenths of the run reported so far, off a terminal
        self.bar = click.progressbar(
            length=total, label=label, file=sys.stderr, show_pos=True, item_show_func=self._show
        )

    def _rate(self, done: int) -> float:
        elapsed = time.monotonic() - self.started
        return max(0, done - self.already) / elapsed if elapsed > 0 else 0.0

    def _show(self, _item) -> str:
        return f"best {self.best:.4f}, {self._rate(self.bar.pos):.2f} eval/s" if self.best > float("-inf") else ""

    def __call__(self, progress) -> None:
        self.best = progress.best
        self.bar.update(progress.done - self.bar.pos, current_item=progress.done)
        if self.lines and progress.done * 10 >= (self.tenths + 1) * self.total:
            self.tenths = progress.done * 10 // self.total
            new = max(0, progress.done - self.already)
            click.echo(
                f"{self.label}: {progress.done}/{self.total} evaluations ({new} new), best {self.best:.4f}, "
                f"{self._rate(progress.done):.2f} eval/s",
                err=True,
            )

    def __enter__(self):
        self.bar.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.bar.__exit__(*exc)


def interrupted(db: Path, runs) -> NoReturn:
    """Ctrl-C: how many evaluations are stored and the command that resumes the runs, then exit status 130
    (128 + SIGINT), as shells expect, instead of click's bare "Aborted!"."""
    from ...sim.learning.results import stored_evaluations
    from ...sim.learning.store import Store

    stored = stored_evaluations(Store(db), runs) if db.is_file() else 0
    which = f"run {runs[0].run_id}" if len(runs) == 1 else f"{len(runs)} runs"
    ctx = click.get_current_context()
    click.echo(
        f"interrupted: {stored} of {sum(spec.evaluations for spec in runs)} evaluations stored in {db} ({which}); "
        f"resume with: {_command_line(ctx)}",
        err=True,
    )
    ctx.exit(130)


def _command_line(ctx: click.Context) -> str:
    """The command as it was given (its parameters from the command line, rebuilt from their values): what to
    type again to resume."""
    words = ctx.command_path.split()
    for param in ctx.command.params:
        if ctx.get_parameter_source(param.name) is not ParameterSource.COMMANDLINE:
            continue
        for value in ctx.params[param.name] if param.multiple else [ctx.params[param.name]]:
            if isinstance(param, click.Argument):
                words.append(_word(value))
            elif not param.is_flag:
                words += [max(param.opts, key=len), _word(value)]
            elif value:
                words.append(max(param.opts, key=len))
    return shlex.join(words)


def _word(value) -> str:
    """A parameter's value as typed: -20 for -20.0, a comma-separated list (`experiment._csv`) as one."""
    if isinstance(value, list):
        return ",".join(map(_word, value))
    return repr(value).removesuffix(".0") if isinstance(value, float) else str(value)
