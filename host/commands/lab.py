"""`robotctl lab [start] [BODY...]` and `robotctl lab stop`: the virtual lab (docs/lab.md)."""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import click

from ...core.body import SUITE, load_body
from .common import FOLDER, path_option

DIR_OPTION = path_option(
    "--dir",
    "folder",
    kind=FOLDER,
    help="The lab folder: robots.toml, tokens, each robot's robotd.toml, state and log (default: the "
    "current folder if a lab runs there, else ./lab).",
)


def _folder(given: Path | None) -> Path:
    from ..lab.running import default_folder

    return given if given is not None else default_folder()


class _StartByDefault(click.Group):
    """`robotctl lab [BODY...]` is `robotctl lab start [BODY...]`."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if not args or (args[0] not in self.commands and args[0] not in ctx.help_option_names):
            args = ["start", *args]
        return super().parse_args(ctx, args)


@click.group(cls=_StartByDefault)
def lab() -> None:
    """A virtual lab: simulated robots, each driven by a real robotd, for the robot tools without hardware.

    `robotctl lab [BODY]... [--dir DIR]` is `robotctl lab start`."""


@lab.command()
@click.argument("bodies", nargs=-1, metavar="[BODY]...")
@DIR_OPTION
@click.option(
    "--gap",
    default="default",
    show_default=True,
    help="The robots' hidden hardware truth: default (neutral errors, flipped servos, the servo model's deadband, "
    "backlash, latency and torque-speed line, friction and mass off the spec), none (exactly as the simulator "
    "models them), or a TOML file of those settings (docs/lab.md).",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the hidden servo truth.")
@click.option(
    "--camera-port",
    type=click.IntRange(0, 65535),
    default=8181,
    show_default=True,
    help="The virtual camera's MJPEG stream port on 127.0.0.1 (0: any free port); trials open it with --camera URL.",
)
@click.option(
    "--stand",
    is_flag=True,
    help="Every robot on a stand: its core held in the air, limbs free (to calibrate the servos); "
    "the robots' state, calibration included, stays in --dir for the next lab.",
)
def start(bodies: tuple[str, ...], folder: Path, gap: str, seed: int, camera_port: int, stand: bool) -> None:
    """Start a lab of BODY robots (suite names or body YAML files; default spider9) in --dir, until Ctrl-C or
    `robotctl lab stop`."""
    from ...calibration.charuco import BoardSpec
    from ...sim.as_built import load_gap
    from ..lab.session import Lab

    folder = _folder(folder)
    settings = load_gap(gap)
    loaded = [(load_body(b), b if b in SUITE else str(Path(b).resolve())) for b in bodies or ("spider9",)]
    session = Lab(
        folder, loaded, settings, gap, BoardSpec().board(), seed, camera_port, stand=stand
    )  # the default board
    stop = threading.Event()
    handlers = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1)}
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: session.put_back.set())  # `robotctl lab reset`
    try:
        session.start()
        click.echo(f"lab ready in {session.folder} (gap {gap}, seed {seed}{', robots on stands' if stand else ''}):")
        for name in session.names:
            click.echo(
                f"  {name:<12} robotd pid {session.robotd.processes[name].pid}, link "
                f"socket://127.0.0.1:{session.robotd.ports[name]}, servo socket 127.0.0.1:{session.servo_ports[name]}, "
                f"config {session.folder / name / 'robotd.toml'}"
            )
        click.echo(
            f"  camera       {session.camera_url} (1280x960, {session.fps:g} fps; robot marker ids: "
            + ", ".join(f"{n} {i}" for n, i in session.marker_ids.items())
            + ")"
        )
        click.echo(
            f"  board        {session.board_url} (the ChArUco board at {len(session.board_poses)} poses, 1 s each: "
            f"robotctl calibrate camera --camera URL --interval 1)"
        )
        click.echo(
            "files: robots.toml, arena.toml, camera.toml, <robot>.token, <robot>/robotd.toml, <robot>/robotd.log, "
            "status.json; lab.json (written now: the lab is ready)"
        )
        click.echo(
            f"run robotctl from {session.folder} (cd there): robotctl status {session.names[0]}; robotctl trial "
            f"{session.names[0]} --direction 0 (the lab's camera is the default there); robotctl lab reset (every "
            "robot back to its start place, between trials); robotctl lab stop (or Ctrl-C here)"
        )
        session.serve(stop)
    finally:
        session.close()
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
    click.echo("lab stopped: robotd processes ended (servos relaxed), arena closed")


@lab.command()
@DIR_OPTION
def stop(folder: Path) -> None:
    """Stop the lab running in --dir: its robotd processes (servos to neutral, then relaxed) and its arena."""
    from ..lab.running import stop_lab

    for line in stop_lab(_folder(folder)):
        click.echo(line)


@lab.command()
@DIR_OPTION
def reset(folder: Path) -> None:
    """Carry every robot of the lab running in --dir back to its start place, at rest (between trials)."""
    from ..lab.running import reset_lab

    click.echo(reset_lab(_folder(folder)))
