"""`robotctl`: a thin command line over the library. Each command group lives in `host/commands/`."""

from __future__ import annotations

import click

from ..core.errors import RobotctlError
from .commands import (
    bodies,
    calibrate,
    calibrate_arena,
    calibrate_camera,
    controller,
    db,
    experiment,
    fitness,
    lab,
    learning,
    refine,
    robot,
    sim,
    steering,
    trial,
    walk,
)

SECTIONS = {  # `robotctl --help` lists the commands in the README's groups, in the order of a lab's work
    "Bodies and controllers": ("robots", "inspect", "body", "controller", "fitness"),
    "Simulation and learning": ("sim", "learn", "steering", "experiment", "report", "db"),
    "Robots": ("status", "stop", "upload", "delete"),
    "Calibration": ("calibrate", "markers"),
    "Trials": ("trial", "score", "refine", "walk"),
    "Without a robot": ("lab",),
}


class _Group(click.Group):
    """The toolkit's own errors (`core.errors`) and file errors that name their file become one line (exit
    1); anything else is a bug and keeps its traceback. The help lists the commands by SECTIONS, each summary
    whole."""

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        listed = [name for names in SECTIONS.values() for name in names]
        unlisted = sorted(set(self.list_commands(ctx)) - set(listed))
        for title, names in (*SECTIONS.items(), ("Other commands", tuple(unlisted))):
            rows = [
                (name, self.commands[name].get_short_help_str(limit=1000)) for name in names if name in self.commands
            ]
            if rows:
                with formatter.section(title):
                    formatter.write_dl(rows)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except RobotctlError as exc:
            raise click.ClickException(str(exc)) from exc
        except OSError as exc:
            if exc.filename is None:
                raise
            raise click.ClickException(f"{exc.filename}: {exc.strerror or exc}") from exc


@click.group(cls=_Group)
@click.version_option(package_name="robotctl")
def cli() -> None:
    """Directed locomotion for modular robots: bodies and CPG controllers, simulation and learning, the robots
    (upload, calibration, camera-scored trials) and a virtual lab to try it all without one."""


cli.add_command(bodies.robots)
cli.add_command(bodies.inspect)
cli.add_command(bodies.body)
cli.add_command(controller.controller)
cli.add_command(fitness.fitness)
cli.add_command(sim.sim)
cli.add_command(learning.learn)
cli.add_command(steering.steering)
cli.add_command(experiment.experiment)
cli.add_command(learning.report)
cli.add_command(db.db)
cli.add_command(robot.status)
cli.add_command(robot.stop)
cli.add_command(robot.upload)
cli.add_command(robot.delete)
cli.add_command(trial.trial)
cli.add_command(trial.score)
cli.add_command(refine.refine)
cli.add_command(walk.walk)
cli.add_command(calibrate.calibrate)
cli.add_command(calibrate_camera.markers)
calibrate.calibrate.add_command(calibrate_camera.camera)
calibrate.calibrate.add_command(calibrate_arena.arena)
learning.report.add_command(trial.report_trials)
cli.add_command(lab.lab)


def main() -> None:
    cli()
